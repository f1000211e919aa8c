"""Paper VII-D (Fig. 7) in closed loop: a box appears in the path beside a wall (issue 6). The bi-level
controller pushes off the wall to swerve round it and reaches the goal without touching it; the ball
drive alone, given the same reference, touches the box or needs a longer run-up to swerve."""

import numpy as np
import pytest

from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sim.simulation import ScenarioRun

pytestmark = pytest.mark.slow  # two 2 s runs of the bi-level loop

GOAL_RADIUS = 0.1
SWERVE = 0.3  # m aside, as scripts/fig7_obstacle_avoidance.py


def _avoid(arm_contacts: bool):
    scenario = load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml")
    scenario.visualization.meshcat = False
    scenario.arm_contacts = arm_contacts
    run = ScenarioRun(scenario)
    world = run.system.world
    box, _ = world.obstacle_geometries["box"]
    robot = world.robot_collision_geometries()
    clearances = []

    def observe():
        if run.context.get_time() >= scenario.obstacles[0].appear_time:
            query = world.scene_graph.get_query_output_port().Eval(world.scene_graph.GetMyContextFromRoot(run.context))
            clearances.append(min(query.ComputeSignedDistancePairClosestPoints(box, g).distance for g in robot))

    run.observers.append(observe)
    summary = run.run()
    signals = run.signals()
    times, path = signals["time"], signals["base_position"][:, :2]
    appear = np.argmax(times >= scenario.obstacles[0].appear_time)
    aside = np.flatnonzero(np.abs(path[appear:, 1] - path[appear, 1]) >= SWERVE)
    assert len(aside), "never swerved"
    swerve_distance = path[appear + aside[0], 0] - path[appear, 0]
    return summary, path, min(clearances), swerve_distance


@pytest.fixture(scope="module")
def with_arms():
    return _avoid(arm_contacts=True)


def test_reaches_the_goal_round_the_box_pushing_off_the_wall(with_arms):
    summary, path, clearance, _ = with_arms
    assert not summary.fell
    assert np.linalg.norm(path[-1] - load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml").goal_position()) < GOAL_RADIUS
    assert clearance > 0.0  # never touched the box
    assert summary.max_contact_force_pair[0] == "shmoobot::left_end_effector_collision"
    assert "side_wall" in summary.max_contact_force_pair  # the hand met the wall ...
    assert 10.0 < summary.max_commanded_hand_force < 100.0  # ... and pushed it
    assert summary.mpc["hybrid_mpc"]["failures"] <= 0.05 * summary.mpc["hybrid_mpc"]["ticks"]


def test_ball_drive_alone_touches_the_box_or_needs_a_longer_run_up(with_arms):
    _, _, _, arms_distance = with_arms
    baseline, _, clearance, distance = _avoid(arm_contacts=False)
    assert baseline.max_commanded_hand_force < 1.0
    assert clearance <= 0.0 or distance > arms_distance + 0.03, (clearance, distance, arms_distance)


def test_braking_round_an_early_box_teaches_the_com_observer_nothing():
    """scripts/robust_mpc_checks.py's early_obstacle_ball_only for its first 4 s: the box nearer and
    sooner, the drive faster, the ball drive alone. Rounding the box's corner the ball brakes below
    the observer's max_speed far from any shape; the drive's model errors are no CoM error, so the
    estimate stays within a few millimetres of the model's CoM (the plant's is the model's)."""
    scenario = load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml")
    scenario.visualization.meshcat = False
    scenario.obstacles[0].center, scenario.obstacles[0].appear_time = [1.3, 0.0], 1.5
    scenario.planner.speed, scenario.duration, scenario.arm_contacts = 0.6, 4.0, False
    run = ScenarioRun(scenario)
    observer = run.system.observer
    estimates = []
    run.observers.append(lambda: estimates.append(observer.estimate(observer.GetMyContextFromRoot(run.context))))
    summary = run.run()
    assert not summary.fell and summary.mpc["hybrid_mpc"]["failures"] == 0
    assert np.abs(estimates).max() < 0.003


def test_a_robot_lagging_its_swerve_is_re_planned_round_the_box():
    """obstacle_appearing_near.yaml's trial 9 (pair 4, the ball drive alone; 17 s of wall time): the box
    appears 0.46 m ahead at 1.2 s. The robot overshoots the swerve's start and stays 0.26-0.39 m from
    its reference; held to that reference's timing it stayed 13-16 cm inside the path, its hand
    caught the box's near face and its column touched the box (the family's committed row). Re-planned
    from where it is once it lags by more than the bound, it goes round at the path's clearance and
    reaches the goal without touching the box or the wall."""
    from wallbounce.sweep import load_sweep, run_trial, trial_tasks
    from wallbounce.sweep.trial import trial_scenario

    sweep = load_sweep(DIAGRAMS_DIR / "sweeps" / "obstacle_appearing_near.yaml")
    (task,) = trial_tasks(sweep, [9])
    assert not task.params["arm_contacts"]
    row = run_trial(task)
    assert row["success"], row["failure"]
    assert row["max_body_penetration"] == 0.0
    assert np.linalg.norm(np.array(row["final_position"]) - trial_scenario(task).goal_position()) < GOAL_RADIUS
