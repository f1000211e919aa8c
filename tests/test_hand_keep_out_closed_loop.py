"""The arm controller's obstacle keep-out in closed loop: the near obstacle family's pair 4 of its first
run with the ball drive alone (trial 9 of wallbounce/diagrams/sweeps/obstacle_appearing_near.yaml
with the parameters drawn then, PARAMS), the run in which the wall-side hand caught the box's near
face (docs/sweeps/README.md). Without the keep-out the left hand stays pressed on the box from 2 s
on (4-7 N at 2.5-3.5 s, and growing) while the ball, held back through the arm, stays at
y = -0.62..-0.66; with it the hand comes off the box by 2.3 s and the ball steps round the box's side
(y = -0.83 by 3.5 s).

And its braking: the family's pair 3 with arm contacts (trial 6, BRAKED_PARAMS), whose hands the body
carries into the box's near face as it swerves: without the braking the right hand meets it at
0.20 m/s (343 N in one plant step, 1.32 s) and the left at 0.33 m/s (1063 N, 2.05 s); braked, at
0.08 and 0.02 m/s (50 and 20 N)."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.framework import EventStatus

from wallbounce.sim.scenario import DIAGRAMS_DIR
from wallbounce.sim.simulation import ScenarioRun
from wallbounce.sweep.runner import trial_tasks
from wallbounce.sweep.spec import load_sweep
from wallbounce.sweep.trial import trial_scenario

pytestmark = pytest.mark.slow  # 3.5 s of the bi-level loop

FAMILY = DIAGRAMS_DIR / "sweeps" / "obstacle_appearing_near.yaml"
TRIAL = 9  # pair 4, ball drive only
# Its draw in the first run (the family's distance range then began at 0.30 m, so the file now draws
# trial 9 elsewhere): the box 0.458 m ahead at 1.196 s, the drive at 0.454 m/s.
PARAMS = {"planner_speed": 0.4536106460746722, "obstacle_appear_time": 1.196371789729033,
          "obstacle_distance": 0.4578855440985693, "obstacle_lateral": -0.12639389901932302,
          "obstacle_length": 0.30181395700805586, "obstacle_width": 0.5327533522354865, "pair": 4,
          "arm_contacts": False}
DURATION = 3.5  # s: the box appears at 1.20 s, the hand caught it from 2 s on
AFTER = 2.5  # s: from when a caught hand is held on the box (the touch-downs as the box appears are over)
TOUCH = 1.0  # N: a hand-box contact of a step counted as a touch


def _family_run(trial, params, duration) -> ScenarioRun:
    """The family's `trial` with the parameters `params`, for its first `duration` s, no meshcat."""
    (task,) = trial_tasks(load_sweep(FAMILY), [trial])
    scenario = trial_scenario(dataclasses.replace(task, params=params))
    scenario.duration = duration
    scenario.visualization.meshcat = False
    return ScenarioRun(scenario)


def test_a_hand_beside_the_box_is_not_held_on_it():
    run = _family_run(TRIAL, PARAMS, DURATION)
    plant = run.plant
    names = run.system.world.scene_graph.model_inspector().GetName
    box, _ = run.system.world.obstacle_geometries["box"]
    port = plant.get_contact_results_output_port()
    touching = set()  # the times of the simulator's steps after AFTER with a hand on the box

    def monitor(root_context):
        if root_context.get_time() >= AFTER:
            results = port.Eval(plant.GetMyContextFromRoot(root_context))
            for i in range(results.num_point_pair_contacts()):
                info = results.point_pair_contact_info(i)
                pair = info.point_pair()
                ids = {pair.id_A, pair.id_B}
                if box in ids and any("end_effector" in names(g) for g in ids) and \
                        np.linalg.norm(info.contact_force()) > TOUCH:
                    touching.add(root_context.get_time())
        return EventStatus.Succeeded()

    run.simulator.set_monitor(monitor)
    summary = run.run()
    assert not summary.fell
    # Without the keep-out every step (1171 of them: the plant's 1 ms steps, some split at the MPCs' events).
    assert len(touching) < 50, f"a hand on the box in {len(touching)} steps after {AFTER} s"
    ball_y = run.signals()["base_position"][-1, 1]
    assert ball_y < -0.75, ball_y  # round the box's side (its edge at y = -0.39), not held beside it


# Trial 6 as the file draws it now (the box 0.454 m ahead at 1.020 s, the drive at 0.490 m/s).
BRAKED_TRIAL = 6
BRAKED_PARAMS = {"planner_speed": 0.4896619776344904, "obstacle_appear_time": 1.020325464044168,
                 "obstacle_distance": 0.45390735768613405, "obstacle_lateral": -0.08781226030623032,
                 "obstacle_length": 0.37038891714718636, "obstacle_width": 0.5031761976522507, "pair": 3,
                 "arm_contacts": True}
BRAKED_DURATION = 2.3  # s: both hands' touch-downs on the box (1.32 and 2.05 s)
FORCE_LIMIT, SPEED_LIMIT = 250.0, 0.2  # issue 19's must-hold: N in one plant step, m/s at a touch-down


def test_hands_the_body_carries_into_the_box_meet_it_softly():
    run = _family_run(BRAKED_TRIAL, BRAKED_PARAMS, BRAKED_DURATION)
    summary = run.run()
    assert not summary.fell
    monitor = run.contact_monitor
    on_box = {pair: force for pair, force in monitor.max_forces.items()
              if "box" in pair.split("|") and "end_effector" in pair}
    touch_downs = [t for t in monitor.touch_downs if "box" in t["pair"].split("|")]
    assert {t["hand"] for t in touch_downs} == {"left_end_effector", "right_end_effector"}  # both met it
    assert max(on_box.values()) <= FORCE_LIMIT, on_box
    assert max(t["normal_speed"] for t in touch_downs) <= SPEED_LIMIT, touch_downs
