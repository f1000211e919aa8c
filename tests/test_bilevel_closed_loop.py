"""The bi-level controller (paper Fig. 4) against the MultibodyPlant: the disturbance-rejection set-up,
shoved three times in a row as in the paper's Fig. 5 (issue 6)."""

import dataclasses
import math

import numpy as np
import pytest

from wallbounce.mpc.system import STAT_FAILURES, STAT_REJECTED, STAT_TICK
from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sim.simulation import ScenarioRun

pytestmark = pytest.mark.slow  # tens of seconds of the bi-level loop

PUSH_TIMES = (0.5, 4.0, 7.5)  # as scripts/fig5_disturbance_rejection.py
SETTLE = 3.0  # s after each shove by which the robot is to be back near its start
DURATION = PUSH_TIMES[-1] + SETTLE + 0.05


def _shove(arm_contacts: bool, push_times=PUSH_TIMES):
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.duration = push_times[-1] + SETTLE + 0.05
    scenario.visualization.meshcat = False
    scenario.arm_contacts = arm_contacts
    scenario.pushes = [dataclasses.replace(scenario.pushes[0], start=t) for t in push_times]
    # Plans take effect a fixed 20 ms after their tick (about the measured solve times), so that the
    # run does not depend on how busy the machine is.
    scenario.latency.contact_implicit = scenario.latency.hybrid = 0.02
    run = ScenarioRun(scenario)
    summary = run.run()
    return run, summary


@pytest.fixture(scope="module")
def shoved():
    return _shove(arm_contacts=True)


def _window(run, start, end):
    times = run.signals()["time"]
    return (times >= start) & (times <= end)


def test_pushes_off_the_wall_without_falling_or_penetrating(shoved):
    run, summary = shoved
    assert not summary.fell and summary.max_lean_deg < 20.0
    assert "front_wall" in summary.max_contact_force_pair and any("end_effector" in n for n in summary.max_contact_force_pair)
    # The force the arms are asked for peaks in the tens of newtons after every shove, as the paper saw
    # (about 20 N); the plant's own contact force also holds the impact of the hand arriving, a spike.
    forces = np.linalg.norm(run.signals()["commanded_hand_force"], axis=2).max(axis=1)
    for start in PUSH_TIMES:
        assert 10.0 < forces[_window(run, start, start + SETTLE)].max() < 100.0, start
    hand_radius = 0.03
    for hand in ("left_end_effector", "right_end_effector"):
        assert summary.min_wall_distance[hand] - hand_radius > -0.01  # never 1 cm into the wall
    assert summary.min_wall_distance["ball"] > 0.076


def test_returns_towards_its_start_after_each_shove(shoved):
    run, _ = shoved
    signals = run.signals()
    times, positions = signals["time"], signals["base_position"][:, :2]
    start = np.array(run.scenario.initial.position)
    for push in PUSH_TIMES:
        assert positions[_window(run, push, push + SETTLE), 0].max() > 0.15  # it moved towards the wall
        later = np.argmax(times >= push + SETTLE)
        assert np.linalg.norm(positions[later] - start) < 0.1, push  # back within 10 cm, 3 s after


def test_both_mpcs_run_at_their_rates(shoved):
    run, summary = shoved
    system = run.system
    for mpc, rate in ((system.contact_implicit_mpc, 15.0), (system.hybrid_mpc, 200.0)):
        statistics = mpc.GetOutputPort("statistics").Eval(mpc.GetMyContextFromRoot(run.context))
        ticks = statistics[STAT_TICK]
        assert ticks == pytest.approx(1 + math.floor(DURATION * rate), abs=1)
        # The run's summary reports the same counters.
        reported = summary.mpc[mpc.get_name()]
        assert reported["ticks"] == ticks and reported["failures"] == statistics[STAT_FAILURES]
        assert 0.0 < reported["mean_solve_time"] < 1.0
        # Failures are counted, and rare.
        assert statistics[STAT_FAILURES] <= 0.05 * ticks
        assert statistics[STAT_REJECTED] == 0


def test_without_arm_contacts_the_same_shove_ends_against_the_wall(shoved):
    """The baseline (the same controller planning without walls: ball drive only) meets the wall with
    its body, or at least goes further, where the arms pushed off (the first shove)."""
    with_arms, _ = shoved
    run, baseline = _shove(arm_contacts=False, push_times=PUSH_TIMES[:1])
    body_hit = "shmoobot::column_collision" in baseline.max_contact_force_pair
    first = _window(with_arms, PUSH_TIMES[0], PUSH_TIMES[0] + SETTLE)
    with_arms_peak = with_arms.signals()["base_position"][first, 0].max()
    baseline_peak = run.signals()["base_position"][:, 0].max()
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
    assert statistics[STAT_TICK] == pytest.approx(1 + math.floor(0.3 * 15), abs=1)
    follower = run.system.plan_follower
    assert np.all(np.isfinite(follower.GetOutputPort("desired_state").Eval(follower.GetMyContextFromRoot(run.context))))


def test_brakes_on_the_wall_ahead_without_falling():
    """The paper's VII-B set-up in closed loop (wallbounce/diagrams/contact_model.yaml): at 0.6 m/s towards a wall
    0.7 m ahead, the bi-level controller stops on it with a push in the tens of newtons, its hands
    never 1 cm into the wall; ball drive alone stops too, but closer to the wall (measured: 3.5 cm)."""
    results = {}
    for arm_contacts in (True, False):
        scenario = load_scenario(DIAGRAMS_DIR / "contact_model.yaml")
        scenario.visualization.meshcat = False
        scenario.arm_contacts = arm_contacts
        results[arm_contacts] = ScenarioRun(scenario).run()
    summary = results[True]
    assert not summary.fell and summary.max_lean_deg < 20.0, summary
    assert 10.0 < summary.max_commanded_hand_force < 100.0
    for hand in ("left_end_effector", "right_end_effector"):
        assert summary.min_wall_distance[hand] - 0.03 > -0.01
    assert summary.mpc["hybrid_mpc"]["failures"] <= 0.02 * summary.mpc["hybrid_mpc"]["ticks"], summary.mpc
    baseline = results[False]
    assert baseline.fell or baseline.min_wall_distance["ball"] < summary.min_wall_distance["ball"] - 0.01, baseline


def test_the_ball_drive_shoved_into_the_wall_stays_up_without_a_storm_of_relaxed_ticks():
    """push_survival.yaml's trial 49, its first 2.5 s: shoved at 146 N for 0.3 s (stronger than the
    drive's 105 N), the ball drive alone strikes the wall with its column. Its MPCs then start their
    clearance rows from the measured state (contact.clearance.recovering_margins): asked the
    clearance one stage later instead, every hybrid tick against the wall was relaxed, its plans
    lunged (at the drive's limit), and the robot fell (measured: 137 of 400 ticks relaxed by 2 s,
    leaning 40 deg). The relaxed ticks are the push (0.5-0.8 s) and the column's time against the
    wall after it: with the walls' braking on the ball drive's hands (they meet the wall braked, not
    struck) they run to 1.15 s, 82 of 500 (measured; 60, to 0.93 s, with the hands struck)."""
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.controller, scenario.duration, scenario.arm_contacts = "bilevel", 2.5, False
    scenario.visualization.meshcat = False
    scenario.latency.contact_implicit = scenario.latency.hybrid = 0.02
    scenario.latency.worker_processes = False
    scenario.pushes = [dataclasses.replace(scenario.pushes[0], magnitude=146.09847427989232)]  # trial 49's draw
    summary = ScenarioRun(scenario).run()
    assert not summary.fell and summary.max_lean_deg < 20.0, summary.max_lean_deg
    assert "shmoobot::column_collision" in summary.max_contact_force_pair  # it did strike the wall
    hybrid, ci = summary.mpc["hybrid_mpc"], summary.mpc["contact_implicit_mpc"]
    assert hybrid["failures"] == 0 and ci["failures"] == 0, summary.mpc
    # The push (0.3 s: 60 ticks at 200 Hz), which no plan brakes, and at most 40 more (0.2 s of ticks)
    # while the column recovers from the wall: a storm runs on while the robot tips (137 by 2 s).
    assert hybrid["relaxed"] <= 100, summary.mpc


def test_the_ball_drive_brakes_a_hand_the_shove_carries_into_the_wall():
    """push_survival.yaml's trial 7 (the ball drive alone, shoved at 55 N): the shove carries both
    hands into the wall, which the plan never asked them to touch. The arm controller brakes them as
    it brakes a planned touch-down (the walls' braking is wired with and without arm contacts), so
    that they meet the wall within issue 19's 0.2 m/s and 250 N a step (measured without it: 0.74
    m/s and 960 N a step)."""
    from wallbounce.sweep.runner import trial_tasks
    from wallbounce.sweep.spec import load_sweep
    from wallbounce.sweep.trial import trial_scenario

    task, = trial_tasks(load_sweep(DIAGRAMS_DIR / "sweeps" / "push_survival.yaml"), [7])
    assert task.params["arm_contacts"] is False
    scenario = trial_scenario(task)
    scenario.visualization.meshcat = False
    summary = ScenarioRun(scenario).run()
    assert not summary.fell and summary.impossible_contact is None, summary
    assert summary.max_commanded_hand_force < 1.0  # no planned contact: the braking alone acts
    assert 0.0 < summary.max_touch_down_speed <= 0.2 and summary.max_step_hand_force <= 250.0, summary
