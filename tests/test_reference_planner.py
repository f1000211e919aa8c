"""ReferencePlanner: straight runs at the commanded speed, detours around obstacles that appear."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from wallbounce.contact.geometry import BoxFootprint
from wallbounce.model import layout, srb
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.mpc.reference_planner import (
    PlannerParams,
    ReferencePlanner,
    _segment_hits_box,
    shortest_path,
    time_parametrize,
)


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def at_rest(x=0.0, y=0.0):
    state = np.zeros(layout.STATE_SIZE)
    state[layout.POSITION] = x, y
    state[layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS
    return state


def test_straight_line_without_obstacles():
    path = shortest_path([0, 0], [3, 0], [], 0.3)
    np.testing.assert_allclose(path, [[0, 0], [3, 0]])


def test_time_parametrization_hand_solved():
    """3 m at 0.5 m/s with 1 m/s^2: 0.5 s up (0.125 m), 2.75 m cruising (5.5 s), 0.5 s down: 6.5 s."""
    times, positions, velocities = time_parametrize(np.array([[0.0, 0], [3, 0]]), 0.5, 1.0, 0.0, 0.05)
    assert times[-1] == pytest.approx(6.5, abs=0.06)
    np.testing.assert_allclose(positions[-1], [3, 0], atol=1e-3)
    assert np.abs(velocities[:, 0]).max() == pytest.approx(0.5, abs=1e-3)
    assert velocities[-1, 0] == 0.0
    middle = len(times) // 2
    assert velocities[middle, 0] == pytest.approx(0.5, abs=1e-3)


def test_detour_around_a_box_keeps_the_clearance():
    box = BoxFootprint(center_xy=(1.5, 0.0), yaw=0.3, half_extents=(0.2, 0.3, 0.3))
    path = shortest_path([0, 0], [3, 0], [box], 0.3)
    assert len(path) > 2
    for a, b in zip(path, path[1:]):
        assert not _segment_hits_box(a, b, box, 0.3)
    # and the straight line would have hit it
    assert _segment_hits_box([0, 0], [3, 0], box, 0.3)


def test_walls_and_obstacles_have_their_own_clearances():
    """Driving 0.35 m from a wall (within arm's reach) with a box ahead that meets the wall: the path
    keeps the wall's small clearance and goes round the box on the far side with the obstacles' larger
    one. With the obstacles' clearance for the wall too, the goal is inside it: no clear path."""
    wall = BoxFootprint.from_segment([-1.0, 0.4], [5.0, 0.4], 0.1, 2.0)
    box = BoxFootprint(center_xy=(1.6, 0.0), yaw=0.0, half_extents=(0.15, 0.35, 0.4))
    path = shortest_path([0, 0], [3, 0], [wall, box], [0.2, 0.45])
    assert len(path) > 2
    for a, b in zip(path, path[1:]):
        assert not _segment_hits_box(a, b, box, 0.45) and not _segment_hits_box(a, b, wall, 0.2)
    assert path[:, 1].min() < -0.35 - 0.45
    np.testing.assert_allclose(shortest_path([0, 0], [3, 0], [wall, box], 0.45), [[0, 0], [3, 0]])


def test_a_start_within_the_clearance_leaves_it_instead_of_crossing_the_box():
    """A box appearing 0.40 m ahead, inside the 0.45 m clearance: the path turns aside from where the
    robot is, its first leg never nearer the box than the start (0.40 m) and the rest at the full
    clearance; it used to be the straight line through the box. A start inside the box itself still
    has no clear path."""
    wall = BoxFootprint.from_segment([-1.0, 0.38], [5.0, 0.38], 0.1, 2.0)
    box = BoxFootprint(center_xy=(1.0, -0.1), yaw=0.0, half_extents=(0.2, 0.33, 0.4))
    start = [0.4, 0.0]  # 0.40 m before the near face at x = 0.8
    path = shortest_path(start, [3, 0], [wall, box], [0.2, 0.45])
    assert len(path) > 2
    assert not _segment_hits_box(path[0], path[1], box, 0.399)
    for a, b in zip(path[1:], path[2:]):
        assert not _segment_hits_box(a, b, box, 0.45) and not _segment_hits_box(a, b, wall, 0.2)
    assert path[1:-1, 1].max() < -0.43 - 0.45  # round the far side, away from the wall
    np.testing.assert_allclose(shortest_path([0.9, 0.0], [3, 0], [wall, box], [0.2, 0.45]), [[0.9, 0], [3, 0]])


def test_segment_box_test_hand_solved():
    box = BoxFootprint(center_xy=(0.0, 0.0), yaw=0.0, half_extents=(1.0, 1.0, 1.0))
    assert _segment_hits_box([-3, 0], [3, 0], box, 0.0)
    assert not _segment_hits_box([-3, 1.5], [3, 1.5], box, 0.0)
    assert _segment_hits_box([-3, 1.5], [3, 1.5], box, 0.6)
    assert not _segment_hits_box([2, 2], [3, 3], box, 0.5)


def test_planner_system_plans_and_replans_when_an_obstacle_appears(model):
    box = BoxFootprint(center_xy=(1.5, 0.0), yaw=0.0, half_extents=(0.2, 0.4, 0.3))
    planner = ReferencePlanner(model, [3.0, 0.0], 0.0, obstacles=[("box", box, 1.0)],
                               params=PlannerParams(speed=0.5))
    assert planner.get_input_port().get_name() == "x" and planner.get_output_port().get_name() == "reference"
    context = planner.CreateDefaultContext()
    planner.get_input_port().FixValue(context, at_rest())
    before = planner.get_output_port().Eval(context)  # before the first update: planned on the fly
    simulator = Simulator(planner, context)
    simulator.Initialize()
    first = planner.get_output_port().Eval(context)
    np.testing.assert_array_equal(first.states, before.states)
    np.testing.assert_allclose(first.states[:, layout.POSITION.start + 1], 0.0, atol=1e-9)  # straight
    np.testing.assert_allclose(first.states[-1, layout.POSITION], [3, 0], atol=1e-3)
    # Balanced (the CoM above the ball, so standing still is an equilibrium of the MPCs' model), with
    # the momentum of that pose at the planned speed.
    com = srb.rotation_zyx(first.states[:, layout.EULER]) @ model.com_B
    np.testing.assert_allclose(com[:, :2], 0.0, atol=1e-12)
    assert first.states[0, layout.PITCH] < -0.03  # the arms' nominal pose puts the CoM ahead of the axis
    qdot = srb.base_velocity(model, first.states)
    np.testing.assert_allclose(qdot[:, 2:], 0.0, atol=1e-12)
    v = np.diff(first.states[:, layout.POSITION.start]) / np.diff(first.times)
    assert np.abs(v).max() == pytest.approx(0.5, abs=0.02)
    np.testing.assert_allclose(first.states[:, layout.ARM_POSITIONS], np.tile(NOMINAL_ARM_POSITIONS, (len(first.times), 1)))
    assert planner.plans_made(context) == 1
    simulator.AdvanceTo(0.9)
    assert planner.plans_made(context) == 1  # nothing new: no replanning
    planner.get_input_port().FixValue(context, at_rest(0.5, 0.0))
    simulator.AdvanceTo(1.1)
    assert planner.plans_made(context) == 2
    second = planner.get_output_port().Eval(context)
    assert second.times[0] >= 1.0
    xy = second.states[:, layout.POSITION]
    np.testing.assert_allclose(xy[0], [0.5, 0.0])
    inside = (np.abs(xy[:, 0] - 1.5) < 0.2 + 0.3 - 1e-6) & (np.abs(xy[:, 1]) < 0.4 + 0.3 - 1e-6)
    assert not inside.any()  # clear of the box by the clearance
    np.testing.assert_allclose(xy[-1], [3, 0], atol=1e-3)


def test_planner_replans_at_the_instant_an_obstacle_appears(model):
    """An obstacle appearing between two of the planner's 15 Hz updates (at 1.03 s; they are at 1.0 and
    1.0667 s) has its path from the instant it appears, not from the next update: an MPC ticking at
    the next update's instant (the contact-implicit MPC's ticks fall on them) then already reads it.
    (No re-plan for lag here: the robot stands still while its path moves on.)"""
    box = BoxFootprint(center_xy=(1.5, 0.0), yaw=0.0, half_extents=(0.2, 0.4, 0.3))
    planner = ReferencePlanner(model, [3.0, 0.0], 0.0, obstacles=[("box", box, 1.03)],
                               params=PlannerParams(replan_interval=100.0))
    context = planner.CreateDefaultContext()
    planner.get_input_port().FixValue(context, at_rest())
    simulator = Simulator(planner, context)
    simulator.Initialize()
    simulator.AdvanceTo(1.0299)
    assert planner.plans_made(context) == 1
    planner.get_input_port().FixValue(context, at_rest(0.5, 0.0))
    simulator.AdvanceTo(1.031)
    assert planner.plans_made(context) == 2
    assert planner.get_output_port().Eval(context).times[0] == pytest.approx(1.03)
    simulator.AdvanceTo(1.03 + 3.5 / 15)  # the appearance's later updates, a period apart: nothing new
    assert planner.plans_made(context) == 2


def test_planner_ignores_a_nan_state(model):
    planner = ReferencePlanner(model, [1.0, 0.0], 0.0)
    context = planner.CreateDefaultContext()
    bad = at_rest()
    bad[5] = np.nan
    planner.get_input_port().FixValue(context, bad)
    Simulator(planner, context).Initialize()
    assert planner.plans_made(context) == 0
    with pytest.raises(RuntimeError):
        planner.get_output_port().Eval(context)


def moving(x, y, vx, vy, model):
    """A balanced state at (x, y) (m) with ball velocity (vx, vy) (m/s)."""
    from wallbounce.mpc.reference_planner import balanced_states

    state = balanced_states(model, [[x, y]], [[vx, vy]], 0.0)[0]
    state[layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS
    return state


def _driving_planner(model, **params):
    """A planner 3 m from its goal at 0.5 m/s, its first plan made from rest at the origin; its
    context and simulator."""
    planner = ReferencePlanner(model, [3.0, 0.0], 0.0, params=PlannerParams(speed=0.5, **params))
    context = planner.CreateDefaultContext()
    planner.get_input_port().FixValue(context, at_rest())
    simulator = Simulator(planner, context)
    simulator.Initialize()
    return planner, context, simulator


def test_a_robot_lagging_its_path_gets_a_new_reference_from_where_it_is(model):
    """At 2 s the first reference is at x = 0.75 m (1 s up to 0.5 m/s, 0.25 m, then cruising); a robot at
    x = 0.5, y = -0.1, 0.27 m from it (more than the 0.1 m bound), driving at 0.4 m/s, gets a new path
    from its own position at its own speed at the next update; on the reference until then, it kept
    the first."""
    planner, context, simulator = _driving_planner(model)
    first = planner.get_output_port().Eval(context)
    assert first.states_at([2.0])[0, layout.POSITION.start] == pytest.approx(0.75, abs=0.01)
    for t in np.arange(1 / 15, 1.9, 1 / 15):  # on the reference until then
        planner.get_input_port().FixValue(context, first.states_at([t])[0])
        simulator.AdvanceTo(t)
    assert planner.plans_made(context) == 1
    planner.get_input_port().FixValue(context, moving(0.5, -0.1, 0.4, 0.0, model))
    simulator.AdvanceTo(2.01)
    assert planner.plans_made(context) == 2
    second = planner.get_output_port().Eval(context)
    assert 1.85 < second.times[0] < 1.95  # the update after the lag began
    np.testing.assert_allclose(second.states[0, layout.POSITION], [0.5, -0.1])
    # its speed kept, turned onto the new path (straight to the goal)
    velocity = srb.base_velocity(model, second.states[:1])[0, :2]
    assert np.linalg.norm(velocity) == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(velocity / 0.4, np.array([2.5, 0.1]) / np.hypot(2.5, 0.1), atol=1e-6)
    np.testing.assert_allclose(second.states[-1, layout.POSITION], [3, 0], atol=1e-3)


def test_a_robot_within_the_bound_keeps_its_reference(model):
    """0.08 m behind the reference (under the 0.1 m bound) at every update from 1 s to 4 s: the
    same reference object throughout, one plan."""
    planner, context, simulator = _driving_planner(model)
    first = planner.get_output_port().Eval(context)
    for t in np.arange(1.0, 4.0, 1 / 15):
        x_ref = first.states_at([t])[0, layout.POSITION.start]
        planner.get_input_port().FixValue(context, moving(x_ref - 0.08, 0.0, 0.5, 0.0, model))
        simulator.AdvanceTo(t)
    assert planner.plans_made(context) == 1
    assert planner.get_output_port().Eval(context) is first


def test_re_plans_for_lag_are_at_least_the_interval_apart(model):
    """A robot that cannot follow (standing at the origin while each reference accelerates away from
    it, 0.1 m off after 0.63 s): it re-plans at the first update at least the interval after the
    previous plan, not at every 15 Hz update."""
    for interval in (1.0, 2.0):
        planner, context, simulator = _driving_planner(model, replan_interval=interval)
        made = [0.0]
        for t in np.arange(1 / 15, 6.5, 1 / 15):
            simulator.AdvanceTo(t)
            if planner.plans_made(context) > len(made):
                made.append(planner.get_output_port().Eval(context).times[0])
        assert planner.plans_made(context) == len(made) >= 4
        assert np.all(np.diff(made) >= interval) and np.all(np.diff(made) <= interval + 1 / 15 + 1e-9)


def test_a_shoved_robot_standing_at_its_goal_keeps_its_reference(model):
    """Goal = start (disturbance_rejection.yaml): the reference holds the goal; a shove 1.6 m away
    does not re-plan (the held goal is the MPCs' set point) at any update from 1 s (the interval) to
    1.5 s, but the same robot behind a box, the straight way back blocked, gets a path round it."""
    box = BoxFootprint(center_xy=(0.9, 0.0), yaw=0.0, half_extents=(0.1, 0.3, 0.3))
    for obstacles, plans in (((), 1), ((("box", box, 0.0),), 2)):
        planner = ReferencePlanner(model, [0.0, 0.0], 0.0, obstacles=obstacles)
        context = planner.CreateDefaultContext()
        planner.get_input_port().FixValue(context, at_rest())
        simulator = Simulator(planner, context)
        simulator.Initialize()
        first = planner.get_output_port().Eval(context)
        assert len(first.times) == 1
        planner.get_input_port().FixValue(context, moving(1.6, 0.0, 0.2, 0.0, model))
        simulator.AdvanceTo(1.5)
        assert planner.plans_made(context) == plans
        if plans == 1:
            assert planner.get_output_port().Eval(context) is first
        else:
            xy = planner.get_output_port().Eval(context).states[:, layout.POSITION]
            np.testing.assert_allclose(xy[0], [1.6, 0.0])
            assert np.abs(xy[:, 1]).max() > 0.3 + 0.45  # round the box


def test_a_non_finite_state_never_re_plans_for_lag(model):
    planner, context, simulator = _driving_planner(model)
    first = planner.get_output_port().Eval(context)
    bad = moving(0.0, -0.5, 0.0, 0.0, model)
    bad[layout.POSITION.start] = np.nan
    planner.get_input_port().FixValue(context, bad)
    simulator.AdvanceTo(3.0)
    assert planner.plans_made(context) == 1
    assert planner.get_output_port().Eval(context) is first
