"""Fig. 7 as the paper claims it: the obstacle family's success region with and without arm contacts.

Reads a run of the paired obstacle family (wallbounce/diagrams/sweeps/obstacle_appearing.yaml, by
default its table in docs/sweeps/obstacle_appearing/) and plots each trial's outcome against the
commanded speed and the time the robot has once the box appears: when the planner's original speed
profile would bring the ball centre to the box's near face, less the appear time. One panel per
configuration; pairs where only one configuration survived are ringed in both. Writes
docs/figures/fig7_success_region.png and .json (counts, the paired test, the discordant pairs).

Among the pairs where only the bi-level controller with arm contacts survived and the ball drive alone
struck the box or the wall, the one whose arms asked most of the wall is the example: its scenario is
written to docs/figures/fig7_example.yaml, to run (`wallbounce run`) or draw with
`scripts/fig7_obstacle_avoidance.py --scenario docs/figures/fig7_example.yaml --name fig7_example`.
With no such pair none is written, and the JSON says so.
Usage: python3 scripts/fig7_success_region.py [--table DIR] [--sweep FILE] [--output-dir DIR]
"""

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from pydrake.common.yaml import yaml_dump_typed  # noqa: E402

from wallbounce.mpc.reference_planner import time_parametrize  # noqa: E402
from wallbounce.sim.scenario import DIAGRAMS_DIR, Scenario  # noqa: E402
from wallbounce.sweep import apply_parameters, load_sweep, read_rows, summarize  # noqa: E402
from wallbounce.sweep.report import is_exception  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figure_common import ROOT, save  # noqa: E402

CONFIGURATIONS = ((True, "arm contacts (bi-level)"), (False, "ball drive only"))
MARKERS = {None: ("o", "tab:green", "survived"), "hit_wall": ("x", "tab:red", "hit box or wall"),
           "fell": ("v", "black", "fell"), "impossible_contact": ("s", "tab:purple", "impossible contact")}


def time_to_obstacle(scenario: Scenario) -> float:
    """s from the box's appearing to when the planner's profile from rest along the start-goal line
    (the plan before the box) brings the ball centre to the box's near face."""
    start, goal = np.asarray(scenario.initial.position, float), scenario.goal_position()
    ahead = (goal - start) / np.linalg.norm(goal - start)
    box = scenario.obstacles[0]
    face = float((np.asarray(box.center) - start) @ ahead) - 0.5 * box.size[0]
    planner = scenario.planner
    times, positions, _ = time_parametrize(np.array([start, goal]), planner.speed, planner.acceleration, 0.0,
                                           planner.sample_period)
    return float(np.interp(face, (positions - start) @ ahead, times)) - box.appear_time


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--table", type=Path, default=ROOT / "docs" / "sweeps" / "obstacle_appearing")
    parser.add_argument("--sweep", type=Path, default=DIAGRAMS_DIR / "sweeps" / "obstacle_appearing.yaml")
    parser.add_argument("--output-dir", type=Path, default=ROOT / "docs" / "figures")
    args = parser.parse_args()
    sweep = load_sweep(args.sweep)
    held = json.loads((args.table / "sweep.json").read_text())["fingerprint"]
    if held != sweep.fingerprint():
        sys.exit(f"{args.table} holds another sweep ({held}) than {args.sweep} ({sweep.fingerprint()})")
    base = sweep.base_scenario()
    rows = [r for r in read_rows(args.table) if not is_exception(r)]
    paired = summarize(rows)["paired"]
    discordant = set(paired["pairs_only_arm_contacts_survived"] + paired["pairs_only_ball_drive_survived"])
    points = {}
    for r in rows:
        scenario = apply_parameters(base, r["params"])
        points[r["trial"]] = (scenario.planner.speed, time_to_obstacle(scenario))

    figure, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True, sharey=True)
    for axis, (arm_contacts, title) in zip(axes, CONFIGURATIONS):
        mine = [r for r in rows if r["params"]["arm_contacts"] is arm_contacts]
        for failure, (marker, colour, label) in MARKERS.items():
            chosen = [points[r["trial"]] for r in mine if r["failure"] == failure]
            if chosen:
                axis.scatter(*np.array(chosen).T, marker=marker, color=colour, label=f"{label} ({len(chosen)})")
        rings = [points[r["trial"]] for r in mine if r["params"]["pair"] in discordant]
        if rings:
            axis.scatter(*np.array(rings).T, s=160, facecolors="none", edgecolors="tab:orange",
                         label="only one configuration survived")
        axis.set_title(f"{title}: {sum(r['success'] for r in mine)}/{len(mine)} survived")
        axis.set_xlabel("commanded speed (m/s)")
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    axes[0].set_ylabel("time to the box once it appears (s)")
    figure.suptitle(f"Obstacle family, {paired['complete_pairs']} pairs: exact McNemar p = "
                    f"{paired['mcnemar_exact_p']:.3g}", fontsize=10)

    by_trial = {r["trial"]: r for r in rows}
    candidates = [k for k in paired["pairs_only_arm_contacts_survived"]
                  if by_trial[2 * k + 1]["failure"] == "hit_wall"]
    example = max(candidates, key=lambda k: by_trial[2 * k]["max_commanded_hand_force"], default=None)
    numbers = {"table": str(args.table), "sweep": str(args.sweep), "paired": paired,
               "trials": {str(t): {"speed": points[t][0], "time_to_obstacle": points[t][1],
                                   "arm_contacts": by_trial[t]["params"]["arm_contacts"],
                                   "failure": by_trial[t]["failure"]} for t in sorted(points)},
               "example_pair": example}
    if example is None:
        numbers["example_note"] = "no pair in this table where only arm contacts survived and the ball drive hit"
    else:
        arms, ball = by_trial[2 * example], by_trial[2 * example + 1]
        scenario = apply_parameters(base, arms["params"])
        scenario.name, scenario.visualization.meshcat = "fig7_example", True
        scenario.description = f"Pair {example} of {sweep.spec.name}: only the arm contacts avoided the box."
        args.output_dir.mkdir(parents=True, exist_ok=True)
        (args.output_dir / "fig7_example.yaml").write_text(
            f"# Written by scripts/fig7_success_region.py from {args.table.name}'s pair {example}; "
            "arm_contacts: false for the ball drive alone.\n" + yaml_dump_typed(scenario, schema=Scenario))
        numbers["example"] = {"params": arms["params"], "time_to_obstacle": points[2 * example][1],
                              "arm_contacts_max_commanded_hand_force": arms["max_commanded_hand_force"],
                              "ball_drive_only_failure": ball["failure"],
                              "ball_drive_only_max_body_penetration": ball["max_body_penetration"]}
    save(figure, numbers, args.output_dir, "fig7_success_region")
    print(json.dumps({k: paired[k] for k in ("complete_pairs", "both_survived", "only_arm_contacts_survived",
                                              "only_ball_drive_survived", "neither_survived", "mcnemar_exact_p")}))
    print(f"example pair: {example}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
