"""The paper's VII-D (Fig. 7), in simulation: goal 3 m ahead beside a wall, a box appears in the path at
T = 2 s (wallbounce/diagrams/obstacle_avoidance.yaml); the bi-level controller against the same controller
without arm contacts (ball drive only), both given the same rerouted reference.

Per run it records the ball's path, the commanded hand forces and the clearance between the robot's
collision geometry and the box, and prints and saves: whether the robot reached the goal (within
10 cm) and when, whether it fell, its closest approach to the box, whether the box or the wall was
touched by the body, the largest wall force asked of the arms (did it push the wall?) and how far
it ran on after the box appeared before it was 0.3 m aside (the distance the swerve needed). Writes
docs/figures/fig7_obstacle_avoidance.png (paths over the walls and the box) and .json; with
--record, also a Meshcat recording of the bi-level run (runs/fig7/recording.html).
`--scenario` draws another configuration (its first obstacle is the box), saved as `--name`.
Usage: python3 scripts/fig7_obstacle_avoidance.py [--output-dir DIR] [--record] [--scenario FILE --name NAME]
"""

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from wallbounce.sim.builder import scene_of  # noqa: E402
from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario  # noqa: E402
from wallbounce.sim.simulation import ScenarioRun  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figure_common import ROOT, both_ways, record, save  # noqa: E402

GOAL_RADIUS = 0.10
SWERVE = 0.3  # m aside, for the distance a swerve needs


def _box_clearance(run: ScenarioRun, box, robot) -> float:
    """Signed distance (m) between the `box` GeometryId and the `robot` GeometryIds now (SceneGraph)."""
    scene_graph = run.system.world.scene_graph
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(run.context))
    return min(query.ComputeSignedDistancePairClosestPoints(box, g).distance for g in robot)


def simulate(scenario):
    run = ScenarioRun(scenario)
    box, _ = run.system.world.obstacle_geometries[scenario.obstacles[0].name]
    robot = run.system.world.robot_collision_geometries()
    clearances = []

    def observe():
        if run.context.get_time() >= scenario.obstacles[0].appear_time:
            clearances.append(_box_clearance(run, box, robot))

    run.observers.append(observe)
    summary = run.run()
    signals = run.signals()
    times, path = signals["time"], signals["base_position"][:, :2]
    forces = np.linalg.norm(signals["commanded_hand_force"], axis=2)
    goal = scenario.goal_position()
    at_goal = np.linalg.norm(path - goal, axis=1) < GOAL_RADIUS
    # How far the robot ran on towards the box, after it appeared, before it was SWERVE m aside.
    appear = np.argmax(times >= scenario.obstacles[0].appear_time)
    aside = np.flatnonzero(np.abs(path[appear:, 1] - path[appear, 1]) >= SWERVE)
    swerve_distance = float(path[appear + aside[0], 0] - path[appear, 0]) if len(aside) else None
    numbers = {
        "arm_contacts": scenario.arm_contacts,
        "fell": summary.fell, "stopped_at": summary.stopped_at,
        "reached_goal": bool(at_goal.any()) and not summary.fell,
        "reached_goal_at_s": float(times[np.argmax(at_goal)]) if at_goal.any() else None,
        "min_box_clearance_m": float(min(clearances)) if clearances else None,
        "touched_box": bool(clearances) and min(clearances) <= 0.0,
        "largest_contact_pair": summary.max_contact_force_pair,
        "max_commanded_hand_force_N": summary.max_commanded_hand_force,
        "min_lateral_position_m": float(path[:, 1].min()),
        f"forward_distance_to_swerve_{SWERVE}_m": swerve_distance,
        "mpc": summary.mpc,
    }
    return numbers, (times, path, forces)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output-dir", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument("--record", action="store_true", help="also record the bi-level run in Meshcat (HTML)")
    parser.add_argument("--scenario", type=Path, default=DIAGRAMS_DIR / "obstacle_avoidance.yaml",
                        help="another configuration with a box (e.g. docs/figures/fig7_example.yaml)")
    parser.add_argument("--name", default="fig7_obstacle_avoidance", help="the figure's file name")
    args = parser.parse_args()
    base = load_scenario(args.scenario)
    base.visualization.meshcat = False
    results, curves = both_ways(base, simulate)
    if args.record:
        results["bi_level"]["recording"] = record(base, args.name.removesuffix("_obstacle_avoidance"))
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 7), gridspec_kw={"height_ratios": [2, 1]})
    scene = scene_of(base)  # the geometry the runs' plants and planners were given
    for wall in scene.walls:
        top.add_patch(Polygon(wall.footprint.corners(), color="0.6", label=wall.name))
    for obstacle in scene.obstacles:
        top.add_patch(Polygon(obstacle.footprint.corners(), color="tab:red", alpha=0.6,
                              label=f"{obstacle.name} (appears at {obstacle.appear_time} s)"))
    for label, style in (("bi_level", "-"), ("ball_drive_only", "--")):
        times, path, forces = curves[label]
        top.plot(path[:, 0], path[:, 1], style, label=label.replace("_", " "))
        bottom.plot(times, forces.max(axis=1), style, label=f"{label.replace('_', ' ')}: largest hand force")
    goal = base.goal_position()
    top.plot(*goal, "r*", markersize=12, label="goal")
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(fontsize=7)
    top.set_title(f"Fig. 7: an obstacle appears at T = {base.obstacles[0].appear_time:.2f} s beside a wall")
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("commanded hand force (N)")
    bottom.legend(fontsize=7)
    for axis in (top, bottom):
        axis.grid(True, alpha=0.3)
    save(figure, results, args.output_dir, args.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
