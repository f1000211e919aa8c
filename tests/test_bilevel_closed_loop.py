"""The bi-level controller (paper Fig. 4) against the MultibodyPlant: the disturbance-rejection set-up."""

import math

import numpy as np
import pytest

from wallbounce import mpc_common
from wallbounce.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.simulation import ScenarioRun

DURATION = 4.0


def _shove(arm_contacts: bool):
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.duration = DURATION
    scenario.visualization.meshcat = False
    scenario.arm_contacts = arm_contacts
    # Plans take effect a fixed 20 ms after their tick (about the measured solve times), so that the
    # run does not depend on how busy the machine is.
    scenario.latency.contact_implicit = scenario.latency.hybrid = 0.02
    run = ScenarioRun(scenario)
    summary = run.run()
    return run, summary


@pytest.fixture(scope="module")
def shoved():
    return _shove(arm_contacts=True)


def test_pushes_off_the_wall_without_falling_or_penetrating(shoved):
    run, summary = shoved
    assert not summary.fell and summary.max_lean_deg < 20.0
    assert "front_wall" in summary.max_contact_force_pair and any("end_effector" in n for n in summary.max_contact_force_pair)
    # The force the arms are asked for peaks in the tens of newtons, as the paper saw (about 20 N); the
    # plant's own contact force also holds the impact of the hand arriving, a brief spike.
    assert 10.0 < summary.max_commanded_hand_force < 100.0
    hand_radius = 0.03
    for hand in ("left_end_effector", "right_end_effector"):
        assert summary.min_wall_distance[hand] - hand_radius > -0.01  # never 1 cm into the wall
    assert summary.min_wall_distance["ball"] > 0.076


def test_returns_towards_its_start(shoved):
    run, summary = shoved
    positions = np.array([base[0] for _, base, _ in run.samples])
    assert positions.max() > 0.15  # the shove moved it towards the wall
    assert abs(summary.final_position[0]) < 0.1  # back within 10 cm of its start, 3 s after the push


def test_both_mpcs_run_at_their_rates(shoved):
    run, summary = shoved
    system = run.system
    for mpc, rate in ((system.contact_implicit_mpc, 15.0), (system.hybrid_mpc, 200.0)):
        statistics = mpc.GetOutputPort("statistics").Eval(mpc.GetMyContextFromRoot(run.context))
        ticks = statistics[mpc_common.STAT_TICK]
        assert ticks == pytest.approx(1 + math.floor(DURATION * rate), abs=1)
        # The run's summary reports the same counters.
        reported = summary.mpc[mpc.get_name()]
        assert reported["ticks"] == ticks and reported["failures"] == statistics[mpc_common.STAT_FAILURES]
        assert 0.0 < reported["mean_solve_time"] < 1.0
        # Failures are counted, and rare.
        assert statistics[mpc_common.STAT_FAILURES] <= 0.05 * ticks
        assert statistics[mpc_common.STAT_REJECTED] == 0


def test_without_arm_contacts_the_same_shove_ends_against_the_wall(shoved):
    """The baseline (the same controller planning without walls: ball drive only) meets the wall with
    its body, or at least goes further, where the arms pushed off."""
    _, with_arms = shoved
    run, baseline = _shove(arm_contacts=False)
    body_hit = "shmoobot::column_collision" in baseline.max_contact_force_pair
    with_arms_peak = max(base[0] for _, base, _ in shoved[0].samples)
    baseline_peak = max(base[0] for _, base, _ in run.samples)
    assert body_hit or baseline_peak > with_arms_peak + 0.02, (baseline, baseline_peak, with_arms_peak)
    assert baseline.max_commanded_hand_force < 1.0  # it never asked the arms for anything


def test_contact_implicit_controller_follows_the_draft_without_the_hybrid_mpc():
    """`controller: contact_implicit` (paper VII-B's comparison): the CI-MPC's plan drives the
    PlanFollower directly; no schedule extractor or hybrid MPC is built, and the loop runs."""
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.controller = "contact_implicit"
    scenario.duration = 0.3
    scenario.visualization.meshcat = False
    run = ScenarioRun(scenario)
    assert run.system.hybrid_mpc is None and run.system.schedule_extractor is None
    controller = run.system.diagram.GetSubsystemByName("controller")
    names = {controller.GetSystems()[i].get_name() for i in range(len(controller.GetSystems()))}
    assert {"contact_implicit_mpc", "draft_latency", "plan_follower"} <= names
    assert not names & {"hybrid_mpc", "schedule_extractor", "plan_latency"}
    summary = run.run()
    assert not summary.fell
    ci = run.system.contact_implicit_mpc
    statistics = ci.GetOutputPort("statistics").Eval(ci.GetMyContextFromRoot(run.context))
    assert statistics[mpc_common.STAT_TICK] == pytest.approx(1 + math.floor(0.3 * 15), abs=1)
    follower = run.system.plan_follower
    assert np.all(np.isfinite(follower.GetOutputPort("desired_state").Eval(follower.GetMyContextFromRoot(run.context))))
