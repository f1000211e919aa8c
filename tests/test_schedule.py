"""Contact schedules and their extraction from a draft plan (paper VI-C), and the Plan value type.

Force profiles are hand-made; knot times are multiples of powers of two so the expected threshold
crossings (linear interpolation) are exact in floating point.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType
from pydrake.systems.primitives import ConstantValueSource

from wallbounce.mpc.plan import Plan
from wallbounce.mpc.schedule import ContactSchedule, ContactScheduleExtractor, ScheduleParams, extract_schedule

# The paper's (VI-C): one threshold, 5 N, and 0.5 s; the extraction tests up to the light braces' are
# written for it.
DEFAULT = ScheduleParams(min_duration=0.5)


def make_plan(times, left=None, right=None, *, states=None, inputs=None, contact_forces=None,
              hand_positions=None):
    """A Plan with the given per-arm normal forces (zeros when omitted) and zero everything else."""
    times = np.asarray(times, float)
    k = len(times)
    left = np.zeros(k) if left is None else np.asarray(left, float)
    right = np.zeros(k) if right is None else np.asarray(right, float)
    return Plan(times=times,
                states=np.zeros((k, 16)) if states is None else np.asarray(states, float),
                inputs=np.zeros((k, 15)) if inputs is None else np.asarray(inputs, float),
                contact_forces=np.zeros((k, 2, 3)) if contact_forces is None else contact_forces,
                normal_forces=np.column_stack([left, right]).reshape(k, 2),
                hand_positions=np.zeros((k, 2, 3)) if hand_positions is None else hand_positions)


def quarter_times(n, t0=0.0):
    """n knots 0.25 s apart from t0."""
    return t0 + 0.25 * np.arange(n)


# ---------------------------------------------------------------- extraction


def test_defaults_are_the_papers_but_a_shorter_contact():
    # The paper's threshold; its 0.5 s minimum dropped obstacle_avoidance.yaml's 0.15 s push (one
    # parameter set for every shipped scenario: 0.1 s).
    assert ScheduleParams().force_threshold == 5.0
    assert ScheduleParams().min_duration == 0.1
    # Light braces (the tests below) are off: they cost issue 19's heavy-body check (CHANGELOG.md).
    assert ScheduleParams().start_threshold is None


def test_crossings_are_linearly_interpolated():
    # Left: 2 -> 8 crosses 5 at 0 + 3/6 = 0.5; 6 -> 1 crosses 5 at 3 + 1/5 = 3.2.
    plan = make_plan([0, 1, 2, 3, 4], left=[2, 8, 20, 6, 1])
    (interval,), right = extract_schedule(plan, DEFAULT).intervals
    assert interval == pytest.approx((0.5, 3.2), abs=1e-12)
    assert right == ()


def test_crossings_with_uneven_knot_spacing():
    # 0 -> 20 over [0, 0.5] crosses 5 at 0.125; 20 -> 0 over [2, 3] crosses 5 at 2.75.
    plan = make_plan([0, 0.5, 2, 3], left=[0, 20, 20, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((0.125, 2.75),), ())


def test_times_are_absolute():
    plan = make_plan([10, 11, 12, 13], right=[0, 10, 10, 0])
    assert extract_schedule(plan, DEFAULT).intervals == ((), ((10.5, 12.5),))


def test_blip_shorter_than_min_duration_is_dropped():
    left = np.zeros(13)
    left[4] = 10.0  # above threshold on (0.875, 1.125): 0.25 s
    assert extract_schedule(make_plan(quarter_times(13), left), DEFAULT) == ContactSchedule()


def test_contact_of_exactly_min_duration_is_kept():
    left = np.zeros(13)
    left[4:6] = 10.0  # above threshold on (0.875, 1.375): exactly 0.5 s
    schedule = extract_schedule(make_plan(quarter_times(13), left), DEFAULT)
    assert schedule.intervals == (((0.875, 1.375),), ())


def test_force_equal_to_threshold_is_not_contact():
    k = 6
    assert extract_schedule(make_plan(np.arange(k), np.full(k, 5.0), np.full(k, 5.0)),
                            DEFAULT) == ContactSchedule()
    assert extract_schedule(make_plan(np.arange(4), [0, 5, 5, 0]), DEFAULT) == ContactSchedule()
    # At the threshold then above: the contact starts exactly at the knot at the threshold.
    plan = make_plan(np.arange(6), [0, 5, 10, 10, 5, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((1.0, 4.0),), ())
    # Just above counts.
    assert extract_schedule(make_plan(np.arange(3), np.full(3, 5.0 + 1e-9)),
                            DEFAULT).intervals == (((0.0, 2.0),), ())


def test_force_touching_threshold_at_one_knot_does_not_split_the_contact():
    assert extract_schedule(make_plan([0, 1, 2], [10, 5, 10]), DEFAULT).intervals == (((0.0, 2.0),), ())
    # Each half alone (0.375 s) is too short; together (0.75 s) the contact is long enough.
    plan = make_plan(quarter_times(5), [0, 10, 5, 10, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((0.125, 0.875),), ())


def test_arms_are_independent():
    # Right: 0 -> 20 over [3, 4] crosses 5 at 3.25; 20 -> 0 over [6, 7] at 6.75.
    times = np.arange(8)
    plan = make_plan(times, left=[0, 10, 10, 0, 0, 0, 0, 0], right=[0, 0, 0, 0, 20, 20, 20, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((0.5, 2.5),), ((3.25, 6.75),))
    only_right = make_plan(times, right=[0, 0, 0, 0, 20, 20, 20, 0])
    assert extract_schedule(only_right, DEFAULT).intervals == ((), ((3.25, 6.75),))
    only_left = make_plan(times, left=[0, 10, 10, 0, 0, 0, 0, 0])
    assert extract_schedule(only_left, DEFAULT).intervals == (((0.5, 2.5),), ())


def test_short_contacts_at_the_horizon_ends_are_kept():
    left = np.zeros(13)
    left[:2] = 10.0  # ongoing at the start, released at 10.375: 0.375 s long
    right = np.zeros(13)
    right[-1] = 10.0  # made at 12.875, still on at the horizon end 13.0: 0.125 s long
    plan = make_plan(quarter_times(13, t0=10.0), left, right)
    assert extract_schedule(plan, DEFAULT).intervals == (((10.0, 10.375),), ((12.875, 13.0),))


def test_contact_over_the_whole_horizon():
    plan = make_plan([1, 2, 3], [10, 10, 10], [0, 0, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((1.0, 3.0),), ())


def test_several_contacts_on_one_arm():
    left = [0, 10, 10, 0, 0, 10, 10, 10, 0, 0, 10, 0]
    (spans, right) = extract_schedule(make_plan(np.arange(12), left), DEFAULT).intervals
    assert spans == ((0.5, 2.5), (4.5, 7.5), (9.5, 10.5))
    assert right == ()


def test_empty_plan_gives_empty_schedule():
    plan = make_plan(np.zeros(0))
    assert plan.num_knots == 0
    assert extract_schedule(plan, DEFAULT) == ContactSchedule()
    assert extract_schedule(plan, DEFAULT).intervals == ((), ())


def test_all_zero_forces_give_empty_schedule():
    assert extract_schedule(make_plan(np.arange(20)), DEFAULT) == ContactSchedule()


def test_single_knot_plan():
    assert extract_schedule(make_plan([2.0], [10.0], [0.0]), DEFAULT).intervals == (((2.0, 2.0),), ())
    assert extract_schedule(make_plan([2.0], [0.0], [0.0]), DEFAULT) == ContactSchedule()


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_forces_raise(bad):
    plan = make_plan(np.arange(4), [0, 10, bad, 0])
    with pytest.raises(ValueError, match="normal forces are not finite"):
        extract_schedule(plan, DEFAULT)


def test_threshold_is_configurable():
    plan = make_plan(np.arange(6), [0, 10, 20, 20, 10, 0])
    assert extract_schedule(plan, DEFAULT).intervals == (((0.5, 4.5),), ())
    # 10 -> 20 crosses 15 at 1.5; 20 -> 10 crosses 15 at 3.5.
    narrow = ScheduleParams(force_threshold=15.0, start_threshold=15.0)
    assert extract_schedule(plan, narrow).intervals == (((1.5, 3.5),), ())
    assert extract_schedule(plan, ScheduleParams(force_threshold=20.0, start_threshold=20.0)) == ContactSchedule()


def test_min_duration_is_configurable():
    plan = make_plan(np.arange(5), [0, 0, 10, 0, 0])  # above threshold on (1.5, 2.5): 1.0 s
    assert extract_schedule(plan, DEFAULT).intervals == (((1.5, 2.5),), ())
    assert extract_schedule(plan, dataclasses.replace(DEFAULT, min_duration=1.0)).intervals == (((1.5, 2.5),), ())
    assert extract_schedule(plan, dataclasses.replace(DEFAULT, min_duration=1.5)) == ContactSchedule()
    assert extract_schedule(plan, dataclasses.replace(DEFAULT, min_duration=0.0)).intervals == (((1.5, 2.5),), ())


# ---------------------------------------------------------------- light braces
# With a 2 N start threshold, a draft's force rising above 2 N to a peak below 5 N is a contact from
# the 2 N crossing to the peak.

BRACES = ScheduleParams(start_threshold=2.0)


def braces(**changes):
    return dataclasses.replace(BRACES, **changes)


def test_a_rising_brace_below_the_force_threshold_is_a_contact_to_its_peak():
    # 1 -> 3 crosses 2 N at 0.375; the peak, 4 N at 0.75, ends it. The one-threshold rule has none.
    plan = make_plan(quarter_times(9), left=[0, 1, 3, 4, 3, 1, 0, 0, 0])
    assert extract_schedule(plan, BRACES).intervals == (((0.375, 0.75),), ())
    assert extract_schedule(plan, ScheduleParams()) == ContactSchedule()
    # As short as min_duration is kept, shorter is dropped.
    assert extract_schedule(plan, braces(min_duration=0.375)).intervals == (((0.375, 0.75),), ())
    assert extract_schedule(plan, braces(min_duration=0.5)) == ContactSchedule()
    # Below the start threshold nothing: the same shape at half the force.
    assert extract_schedule(make_plan(quarter_times(9), left=[0, 0.5, 1.5, 2, 1.5, 0.5, 0, 0, 0]),
                            BRACES) == ContactSchedule()


def test_a_brace_rising_into_the_horizons_end_is_kept_however_short():
    # 0 -> 4 crosses 2 N at 0.625 and is still rising at the end, 1.0: its length is not known.
    rising = make_plan(quarter_times(5), left=[0, 0, 0, 4, 4.5])
    assert extract_schedule(rising, braces(min_duration=0.5)).intervals == (((0.625, 1.0),), ())
    # The same 0.375 s peaking inside the horizon is dropped.
    inside = make_plan(quarter_times(6), left=[0, 0, 0, 4, 4.5, 0])
    assert extract_schedule(inside, braces(min_duration=0.5)) == ContactSchedule()


def test_a_brace_that_dips_on_its_way_starts_where_its_rise_to_the_peak_began():
    # Above 2 N from 0.0625; 3.5 -> 3 -> 4.5: the rise to the peak (1.0) began at the 3 N knot, 0.75.
    plan = make_plan(quarter_times(7), left=[0, 8 / 3, 3.5, 3, 4.5, 1, 0])
    assert extract_schedule(plan, BRACES).intervals == (((0.75, 1.0),), ())


def test_a_tail_of_small_forces_does_not_keep_a_hand_on_the_wall():
    # A draft withdrawing a hand from the wall (the soft force 7.4 N at the wall, as in the push
    # campaign's trial 26 after its push): the contact ends below 5 N, 1 + 0.75 0.25 = 1.1875, not where
    # the force falls below 2 N (2.2 -> 1.8 over [1.75, 2.0]: at 1.875, where a 2 N threshold ends it).
    tail = [12, 12, 12, 12, 11, 3, 2.9, 2.2, 1.8, 1.2, 0.5, 0.2]
    plan = make_plan(quarter_times(12), left=tail)
    assert extract_schedule(plan, BRACES).intervals == (((0.0, 1.1875),), ())
    assert extract_schedule(plan, braces(force_threshold=2.0)).intervals == (((0.0, 1.875),), ())
    # The tail alone from the horizon's start: the force only falls, no contact (a 2 N threshold
    # holds the hand at the wall until 0.5 + 0.2/0.4 0.25 = 0.625).
    plan = make_plan(quarter_times(7), left=[3, 2.9, 2.2, 1.8, 1.2, 0.5, 0.2])
    assert extract_schedule(plan, BRACES) == ContactSchedule()
    assert extract_schedule(plan, braces(force_threshold=2.0)).intervals == (((0.0, 0.625),), ())


def test_a_contact_above_the_force_threshold_starts_and_ends_where_it_did():
    # The rise to it and a brace-like bump before it (above 2 N all along) are not added: 3 -> 11
    # crosses 5 N at 0.75 + 0.25 0.25 = 0.8125, 11 -> 3 at 1.25 + 0.75 0.25 = 1.4375.
    plan = make_plan(quarter_times(8), left=[0, 3, 4, 3, 11, 11, 3, 0])
    expected = (((0.8125, 1.4375),), ())
    assert extract_schedule(plan, BRACES).intervals == expected
    assert extract_schedule(plan, ScheduleParams()).intervals == expected


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_forces_raise_with_braces(bad):
    with pytest.raises(ValueError, match="normal forces are not finite"):
        extract_schedule(make_plan(np.arange(4), [0, 3, 4, 0], [0, 0, bad, 0]), BRACES)


def test_the_start_threshold_may_not_exceed_the_end_threshold():
    assert list(ScheduleParams(start_threshold=6.0).problems()) == [
        ("start_threshold", "must not exceed force_threshold (5.0)")]
    assert not list(ScheduleParams().problems()) and not list(BRACES.problems())
    assert not list(ScheduleParams(start_threshold=5.0).problems())
    assert not list(ScheduleParams(force_threshold=2.0).problems())  # unset: follows force_threshold


# ---------------------------------------------------------------- ContactSchedule


SCHEDULE = ContactSchedule((((0.0, 1.0), (2.0, 3.0)), ((0.5, 2.5),)))


def test_is_closed_on_closed_intervals():
    for t in (0.0, 0.5, 1.0, 2.0, 3.0):
        assert SCHEDULE.is_closed(0, t), t
    for t in (-0.1, 1.0 + 1e-9, 1.5, 2.0 - 1e-9, 3.0 + 1e-9, 10.0):
        assert not SCHEDULE.is_closed(0, t), t
    assert SCHEDULE.is_closed(1, 0.5) and SCHEDULE.is_closed(1, 2.5)
    assert not SCHEDULE.is_closed(1, 0.4) and not SCHEDULE.is_closed(1, 2.6)
    assert not ContactSchedule().is_closed(0, 0.0)


def test_has_contact_after_counts_contacts_under_way_or_to_come():
    for t in (-1.0, 2.5, 3.0):
        assert SCHEDULE.has_contact_after(t), t
    assert not SCHEDULE.has_contact_after(3.0 + 1e-9)
    assert ContactSchedule(((), ((0.5, 2.5),))).has_contact_after(2.5)
    assert not ContactSchedule().has_contact_after(0.0)


def test_modes_at():
    modes = SCHEDULE.modes_at([-1.0, 0.0, 0.75, 1.5, 2.5, 3.0, 4.0])
    assert modes.shape == (7, 2) and modes.dtype == bool
    np.testing.assert_array_equal(modes, [[False, False], [True, False], [True, True], [False, True],
                                          [True, True], [True, False], [False, False]])
    assert SCHEDULE.modes_at([]).shape == (0, 2)


def test_event_times_sorted_and_unique():
    assert SCHEDULE.event_times() == [0.0, 0.5, 1.0, 2.0, 2.5, 3.0]
    shared = ContactSchedule((((0.0, 1.0),), ((1.0, 2.0),)))
    assert shared.event_times() == [0.0, 1.0, 2.0]
    assert ContactSchedule().event_times() == []


def test_mode_sequence_ocs2_semantics():
    events, modes = SCHEDULE.mode_sequence()
    assert events == [0.0, 0.5, 1.0, 2.0, 2.5, 3.0]
    assert len(modes) == len(events) + 1
    assert modes == [(False, False),  # before 0
                     (True, False),  # (0, 0.5)
                     (True, True),  # (0.5, 1)
                     (False, True),  # (1, 2)
                     (True, True),  # (2, 2.5)
                     (True, False),  # (2.5, 3)
                     (False, False)]  # after 3
    assert all(isinstance(flag, bool) for mode in modes for flag in mode)


def test_mode_sequence_shared_event_and_empty():
    events, modes = ContactSchedule((((0.0, 1.0),), ((1.0, 2.0),))).mode_sequence()
    assert events == [0.0, 1.0, 2.0]
    assert modes == [(False, False), (True, False), (False, True), (False, False)]
    events, modes = ContactSchedule().mode_sequence()
    assert events == [] and modes == [(False, False)]


@pytest.mark.parametrize("intervals, match", [
    ((((2.0, 3.0), (0.0, 1.0)), ()), "sorted and disjoint"),
    ((((0.0, 2.0), (1.0, 3.0)), ()), "sorted and disjoint"),
    (((), ((0.0, 1.0), (1.0, 2.0))), "sorted and disjoint"),  # closed intervals that touch overlap
    ((((2.0, 1.0),), ()), "bad interval"),
    ((((math.nan, 1.0),), ()), "bad interval"),
    (((), ((0.0, math.nan),)), "bad interval"),
    ((((0.0, math.inf),), ()), "bad interval"),
    (((),), "needs 2 arms"),
    (((), (), ()), "needs 2 arms"),
])
def test_validation(intervals, match):
    with pytest.raises(ValueError, match=match):
        ContactSchedule(intervals)


def test_zero_length_interval_is_valid():
    assert ContactSchedule((((1.0, 1.0),), ())).is_closed(0, 1.0)


def test_equality():
    same = ContactSchedule((((0.0, 1.0), (2.0, 3.0)), ((0.5, 2.5),)))
    assert same == SCHEDULE and hash(same) == hash(SCHEDULE)
    assert SCHEDULE != ContactSchedule((((0.0, 1.0),), ((0.5, 2.5),)))
    assert ContactSchedule() == ContactSchedule(((), ()))
    plan = make_plan(np.arange(4), [0, 10, 10, 0])
    assert extract_schedule(plan, DEFAULT) == extract_schedule(make_plan(np.arange(4), [0, 10, 10, 0]),
                                                               DEFAULT)


def test_str_mentions_both_arms():
    text = str(SCHEDULE)
    assert "left" in text and "right" in text
    assert "[0.000, 1.000]" in text and "[0.500, 2.500]" in text
    assert str(ContactSchedule()).count("never") == 2


def test_is_immutable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SCHEDULE.intervals = ((), ())


# ---------------------------------------------------------------- ContactScheduleExtractor


def test_extractor_ports():
    system = ContactScheduleExtractor()
    assert system.num_input_ports() == 1 and system.num_output_ports() == 1
    assert system.get_input_port(0).get_name() == "draft_plan"
    assert system.get_input_port(0).get_data_type() == PortDataType.kAbstractValued
    assert system.get_output_port(0).get_name() == "contact_schedule"
    assert system.get_output_port(0).get_data_type() == PortDataType.kAbstractValued
    assert system.params == ScheduleParams()


def test_extractor_unconnected_gives_empty_schedule():
    system = ContactScheduleExtractor()
    context = system.CreateDefaultContext()
    assert system.GetOutputPort("contact_schedule").Eval(context) == ContactSchedule()


@pytest.mark.parametrize("params", [ScheduleParams(), ScheduleParams(force_threshold=15.0, min_duration=1.5)])
def test_extractor_fixed_input_matches_extract_schedule(params):
    plan = make_plan(np.arange(10), [0, 10, 20, 20, 10, 0, 10, 0, 0, 0], [20, 20, 0, 0, 0, 0, 0, 0, 10, 10])
    system = ContactScheduleExtractor(params)
    context = system.CreateDefaultContext()
    system.GetInputPort("draft_plan").FixValue(context, AbstractValue.Make(plan))
    got = system.GetOutputPort("contact_schedule").Eval(context)
    assert isinstance(got, ContactSchedule)
    assert got == extract_schedule(plan, params)
    assert got != ContactSchedule()


def test_extractor_reuses_the_schedule_of_the_same_draft_and_extracts_a_new_one():
    plan = make_plan(np.arange(4), [0, 10, 10, 0])
    system = ContactScheduleExtractor()
    context = system.CreateDefaultContext()
    system.GetInputPort("draft_plan").FixValue(context, AbstractValue.Make(plan))
    first = system.GetOutputPort("contact_schedule").Eval(context)
    context.SetTime(0.5)  # invalidates the output: it is computed again, from the same draft
    assert system.GetOutputPort("contact_schedule").Eval(context) is first
    later = make_plan(np.arange(4) + 1.0, [0, 10, 10, 0])
    system.GetInputPort("draft_plan").FixValue(context, AbstractValue.Make(later))
    expected = extract_schedule(later, ScheduleParams())
    assert system.GetOutputPort("contact_schedule").Eval(context) == expected != first


def test_extractor_nan_plan_raises_on_eval():
    system = ContactScheduleExtractor()
    context = system.CreateDefaultContext()
    system.GetInputPort("draft_plan").FixValue(context, AbstractValue.Make(make_plan(np.arange(3), [0, math.nan, 0])))
    with pytest.raises(Exception):
        system.GetOutputPort("contact_schedule").Eval(context)


def test_extractor_in_simulated_diagram():
    plan = make_plan(np.arange(4), [0, 10, 10, 0])
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(plan)))
    extractor = builder.AddSystem(ContactScheduleExtractor())
    builder.Connect(source.get_output_port(0), extractor.GetInputPort("draft_plan"))
    builder.ExportOutput(extractor.GetOutputPort("contact_schedule"), "contact_schedule")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    context = simulator.get_context()
    expected = ContactSchedule((((0.5, 2.5),), ()))
    assert diagram.GetOutputPort("contact_schedule").Eval(context) == expected
    sub = extractor.GetMyContextFromRoot(context)
    assert extractor.GetOutputPort("contact_schedule").Eval(sub) == expected


# ---------------------------------------------------------------- Plan


def test_plan_shape_validation():
    with pytest.raises(ValueError, match="states"):
        make_plan(np.arange(3), states=np.zeros((3, 15)))
    with pytest.raises(ValueError, match="states"):
        make_plan(np.arange(3), states=np.zeros((2, 16)))
    with pytest.raises(ValueError, match="normal_forces"):
        Plan(times=np.arange(3.0), states=np.zeros((3, 16)), inputs=np.zeros((3, 15)),
             contact_forces=np.zeros((3, 2, 3)), normal_forces=np.zeros((3, 3)),
             hand_positions=np.zeros((3, 2, 3)))
    with pytest.raises(ValueError, match="contact_forces"):
        make_plan(np.arange(3), contact_forces=np.zeros((3, 6)))
    with pytest.raises(ValueError, match="hand_positions"):
        make_plan(np.arange(3), hand_positions=np.zeros((3, 3, 2)))
    with pytest.raises(ValueError, match="inputs"):
        make_plan(np.arange(3), inputs=np.zeros((2, 15)))


@pytest.mark.parametrize("times", [[0.0, 1.0, 1.0], [0.0, 2.0, 1.0], [3.0, 2.0, 1.0]])
def test_plan_times_must_increase_strictly(times):
    with pytest.raises(ValueError, match="increase strictly"):
        make_plan(times)


def _ramp_plan():
    """Two knots at t = 1 and 3, every quantity ramping linearly from a to b."""
    states = np.array([np.arange(16.0), np.arange(16.0) + 2.0])
    contact_forces = np.array([np.zeros((2, 3)), np.arange(6.0).reshape(2, 3) * 4.0])
    hand_positions = np.array([np.ones((2, 3)), np.full((2, 3), 3.0)])
    return make_plan([1.0, 3.0], [0.0, 10.0], [20.0, 0.0], states=states, contact_forces=contact_forces,
                     hand_positions=hand_positions)


def test_plan_linear_interpolation_and_clamping():
    plan = _ramp_plan()
    np.testing.assert_allclose(plan.state_at(2.0), np.arange(16.0) + 1.0)
    np.testing.assert_allclose(plan.state_at(1.5), np.arange(16.0) + 0.5)
    np.testing.assert_allclose(plan.state_at(-5.0), np.arange(16.0))
    np.testing.assert_allclose(plan.state_at(99.0), np.arange(16.0) + 2.0)
    assert plan.state_at(2.0).shape == (16,)

    force = plan.contact_force_at(2.5)
    assert force.shape == (2, 3)
    np.testing.assert_allclose(force, np.arange(6.0).reshape(2, 3) * 3.0)
    np.testing.assert_allclose(plan.contact_force_at(0.0), np.zeros((2, 3)))
    np.testing.assert_allclose(plan.contact_force_at(4.0), np.arange(6.0).reshape(2, 3) * 4.0)

    np.testing.assert_allclose(plan.normal_force_at(2.0), [5.0, 10.0])
    np.testing.assert_allclose(plan.normal_force_at(0.0), [0.0, 20.0])
    np.testing.assert_allclose(plan.normal_force_at(9.0), [10.0, 0.0])

    hands = plan.hand_position_at(1.5)
    assert hands.shape == (2, 3)
    np.testing.assert_allclose(hands, np.full((2, 3), 1.5))
    np.testing.assert_allclose(plan.hand_position_at(0.0), np.ones((2, 3)))
    np.testing.assert_allclose(plan.hand_position_at(3.5), np.full((2, 3), 3.0))


def test_plan_states_at_many_times_is_state_at_each():
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0.0, 1.0, 9))
    plan = make_plan(times, states=rng.normal(size=(9, 16)))
    queries = np.concatenate([times, rng.uniform(-0.5, 1.5, 40)])  # knots, between, beyond both ends
    np.testing.assert_allclose(plan.states_at(queries), [plan.state_at(t) for t in queries], rtol=0, atol=1e-14)
    single = make_plan([2.0], states=np.arange(16.0)[None])
    np.testing.assert_array_equal(single.states_at([0.0, 2.0, 5.0]), np.repeat(np.arange(16.0)[None], 3, axis=0))


def test_plan_input_is_zero_order_hold():
    inputs = np.arange(3.0)[:, None] * np.ones((3, 15)) + 1.0  # rows 1, 2, 3
    plan = make_plan([0.0, 1.0, 2.0], inputs=inputs)
    for t, row in [(-1.0, 1.0), (0.0, 1.0), (0.5, 1.0), (1.0 - 1e-9, 1.0), (1.0, 2.0), (1.5, 2.0),
                   (2.0, 3.0), (7.0, 3.0)]:
        np.testing.assert_array_equal(plan.input_at(t), np.full(15, row), err_msg=f"t = {t}")
    assert plan.input_at(0.5).shape == (15,)


def test_single_knot_plan_evaluates_constantly():
    states = np.arange(16.0)[None]
    plan = make_plan([2.0], [7.0], [0.0], states=states, inputs=np.ones((1, 15)))
    for t in (0.0, 2.0, 5.0):
        np.testing.assert_array_equal(plan.state_at(t), np.arange(16.0))
        np.testing.assert_array_equal(plan.input_at(t), np.ones(15))
        np.testing.assert_array_equal(plan.normal_force_at(t), [7.0, 0.0])
        assert plan.contact_force_at(t).shape == (2, 3) and plan.hand_position_at(t).shape == (2, 3)
    assert plan.start_time == plan.end_time == 2.0


def test_plan_equality():
    assert _ramp_plan() == _ramp_plan()
    other = _ramp_plan()
    moved = dataclasses.replace(other, hand_positions=other.hand_positions + 1e-6)
    assert moved != other
    assert make_plan([0.0, 1.0]) != make_plan([0.0, 2.0])
    assert make_plan(np.zeros(0)) == make_plan(np.zeros(0))
    assert (_ramp_plan() == "not a plan") is False


def test_plan_repr_and_properties():
    plan = _ramp_plan()
    assert plan.num_knots == 2 and plan.start_time == 1.0 and plan.end_time == 3.0
    text = repr(plan)
    assert "2 knots" in text and "1.000" in text and "3.000" in text
    assert "[10.0, 20.0]" in text  # peak normal force per arm
    assert "0 knots" in repr(make_plan(np.zeros(0)))


def test_plan_is_immutable():
    plan = _ramp_plan()
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.times = np.zeros(2)
