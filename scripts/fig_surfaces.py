"""Beyond the paper (issue 21): the scenarios with shapes at any angle, each against its ball-drive baseline.

For one of the shipped scenarios pillar_turn.yaml (arriving at 1 m/s, turn right out of a corridor
round a pillar ahead; its world an SDFormat file),
leaning_wall.yaml (shoved towards a wall leaning 20 degrees back) and table_edge.yaml (shoved towards a
table's top edge), runs the bi-level controller and the same controller without arm contacts, and
prints and saves per run: fall, deepest penetration (mm) of any contact, largest lean, largest hand
force, how far the ball went along +x (the turn's overshoot past the pillar, or the shove's
excursion), and, for the turn, when the ball was 1 m to the side and when it reached the goal (within
10 cm). Writes docs/figures/surfaces_NAME.png (paths over the shapes' footprints, side view with the
hands' heights, hand forces) and .json.
Usage: python3 scripts/fig_surfaces.py NAME [--output-dir DIR]   (NAME: pillar_turn, leaning_wall, table_edge)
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
from figure_common import ROOT, both_ways, save  # noqa: E402

GOAL_RADIUS = 0.10
ASIDE = 1.0  # m to the side: when the turn has been made
NAMES = ("pillar_turn", "leaning_wall", "table_edge")


def _first_time(times, mask):
    return float(times[np.argmax(mask)]) if mask.any() else None


def simulate(scenario):
    run = ScenarioRun(scenario)
    summary = run.run()
    signals = run.signals()
    times, path = signals["time"], signals["base_position"][:, :2]
    start = np.asarray(scenario.initial.position, float)
    goal = scenario.goal_position()
    numbers = {
        "arm_contacts": scenario.arm_contacts,
        "fell": summary.fell,
        "max_penetration_mm": 1e3 * float(np.nanmax(signals["max_penetration"])),
        "max_lean_deg": summary.max_lean_deg,
        "max_contact_force_N": summary.max_contact_force,
        "max_contact_force_pair": summary.max_contact_force_pair,
        "max_commanded_hand_force_N": summary.max_commanded_hand_force,
        "max_x_m": float(path[:, 0].max()),
        "time_aside_s": _first_time(times, np.abs(path[:, 1] - start[1]) >= ASIDE),
        "time_to_goal_s": _first_time(times, np.linalg.norm(path - goal, axis=1) < GOAL_RADIUS),
        "mpc": summary.mpc,
    }
    return numbers, (times, path, signals["hand_position"], np.linalg.norm(signals["hand_contact_force"], axis=2))


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("name", choices=NAMES)
    parser.add_argument("--output-dir", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    base = load_scenario(DIAGRAMS_DIR / f"{args.name}.yaml")
    base.visualization.meshcat = False
    results, curves = both_ways(base, simulate)
    figure, (top, side, force) = plt.subplots(3, 1, figsize=(8, 10), gridspec_kw={"height_ratios": [2, 1, 1]})
    scene = scene_of(base)
    for wall in scene.walls:
        top.add_patch(Polygon(wall.footprint.corners(), color="0.6", label=f"{wall.name} (footprint)"))
    for label, style in (("bi_level", "-"), ("ball_drive_only", "--")):
        times, path, hands, forces = curves[label]
        name = label.replace("_", " ")
        top.plot(path[:, 0], path[:, 1], style, label=f"{name}: ball")
        side.plot(hands[:, 0, 0], hands[:, 0, 2], style, label=f"{name}: left hand")
        side.plot(hands[:, 1, 0], hands[:, 1, 2], style, label=f"{name}: right hand")
        force.plot(times, forces.max(axis=1), style, label=f"{name}: largest hand contact force")
    # The shapes in the side view: their surface in the plane y = 0, sampled from the controllers' field.
    x, z = np.meshgrid(np.linspace(-0.2, 1.6, 181), np.linspace(0.0, 1.4, 141))
    distance = scene.environment.signed_distance(np.column_stack([x.ravel(), 0 * x.ravel(), z.ravel()]))
    side.contourf(x, z, distance.reshape(x.shape), levels=[-10.0, 0.0], colors=["0.6"])
    if base.goal.position:
        top.plot(*base.goal_position(), "r*", markersize=12, label="goal")
    top.set_aspect("equal")
    top.set(xlabel="x (m)", ylabel="y (m)", title=f"{args.name}: bi-level against the ball drive alone")
    side.set_aspect("equal")
    side.set(xlabel="x (m)", ylabel="z (m)", title="side view (the shapes cut at y = 0)")
    force.set(xlabel="time (s)", ylabel="hand contact force (N)")
    for axis in (top, side, force):
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    save(figure, results, args.output_dir, f"surfaces_{args.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
