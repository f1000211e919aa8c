"""Issue 19's robustness checks of the bi-level MPC, measured in closed loop.

For each case, one simulation, read from its summary.json values: from the run's contact monitor
(every plant step, 1 ms; sim.contact_monitor) the largest hand contact force of any step (N), the
hands' fastest normal speed at touch-down (m/s), the largest body (ball or column) contact force
against a wall or an obstacle (N); the hybrid MPC's failed ticks, the ticks it solved with relaxed
rows (the elastic twin) and their largest relaxation; where the robot ends, how far a shove moved it,
and how close the body's column and the hands came to an obstacle.

Cases: every shipped scenario (the bi-level controller); the default scenario with a 10 % heavier body
whose centre of mass is 2 cm off (its distance from the start 3 s after the shove); an obstacle that
appears earlier and nearer than in obstacle_avoidance.yaml, driving a little faster, with arm contacts
and with the ball drive alone (arm_contacts: false).

Prints one JSON row a case and adds them, under --label, to docs/benchmarks/robust_mpc_checks.json.
Usage: python3 scripts/robust_mpc_checks.py [--cases NAME ...] [--label NAME] [--output FILE]
"""

import argparse
import copy
import json
import math
import sys
from pathlib import Path

import numpy as np

from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sim.simulation import ScenarioRun

ROOT = Path(__file__).resolve().parents[1]
BODY_NAMES = ("ball_collision", "column_collision")
# The column's collision cylinder (the widest part of the body) and the hands' spheres: radii, m.
COLUMN_RADIUS, HAND_RADIUS = 0.12, 0.03


def _shipped(name):
    return lambda: load_scenario(DIAGRAMS_DIR / f"{name}.yaml")


def _heavy():
    s = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    s.plant_error.body_mass_offset = 0.1
    s.plant_error.body_com_offset = [0.02, 0.0, 0.0]
    return s


def _heavy_lateral():
    s = _heavy()
    s.plant_error.body_com_offset = [0.0, 0.02, 0.0]
    return s


def _early_obstacle(arm_contacts):
    def make():
        s = load_scenario(DIAGRAMS_DIR / "obstacle_avoidance.yaml")
        s.obstacles[0].center = [1.3, 0.0]
        s.obstacles[0].appear_time = 1.5
        s.planner.speed = 0.6
        s.duration = 8.0
        s.arm_contacts = arm_contacts
        return s
    return make


CASES = {
    "disturbance_rejection": _shipped("disturbance_rejection"),
    "contact_model": _shipped("contact_model"),
    "obstacle_avoidance": _shipped("obstacle_avoidance"),
    "pillar_turn": _shipped("pillar_turn"),
    "leaning_wall": _shipped("leaning_wall"),
    "table_edge": _shipped("table_edge"),
    "heavy_com_forward": _heavy,
    "heavy_com_sideways": _heavy_lateral,
    "early_obstacle_arms": _early_obstacle(True),
    "early_obstacle_ball_only": _early_obstacle(False),
}


def measure(name, scenario) -> dict:
    scenario = copy.deepcopy(scenario)
    scenario.visualization.meshcat = False
    run = ScenarioRun(scenario)
    summary = run.run()
    signals = run.signals()
    times, positions = signals["time"], signals["base_position"][:, :2]
    start = np.asarray(scenario.initial.position, float)
    body = {pair: f for pair, f in summary.max_step_contact_force.items()
            if any(b in pair for b in BODY_NAMES) and "floor" not in pair}
    hybrid = summary.mpc.get("hybrid_mpc", {})
    row = {
        "case": name,
        "fell": summary.fell,
        "final_position": summary.final_position,
        "max_lean_deg": summary.max_lean_deg,
        "final_lean_deg": summary.final_lean_deg,
        "max_hand_force_per_step_N": summary.max_step_hand_force,
        "max_body_contact_force_N": max(body.values(), default=0.0),
        "max_touch_down_speed_m_s": summary.max_touch_down_speed,
        "touch_downs": len(summary.touch_downs),
        "hybrid_failures": hybrid.get("failures"),
        "hybrid_relaxed_ticks": hybrid.get("relaxed"),
        "hybrid_ticks": hybrid.get("ticks"),
        "hybrid_mean_solve_ms": 1e3 * hybrid.get("mean_solve_time", math.nan),
        "max_relaxation": hybrid.get("max_relaxation"),  # of the relaxed ticks' plans (m/s or m)
        "min_wall_distance": summary.min_wall_distance,
    }
    if scenario.pushes:
        push = scenario.pushes[0]
        after = np.flatnonzero(times >= push.start + 3.0)
        if len(after):
            row["distance_from_start_3s_after_push_m"] = float(np.linalg.norm(positions[after[0]] - start))
        row["max_distance_from_start_m"] = float(np.linalg.norm(positions - start, axis=1).max())
        row["final_distance_from_start_m"] = float(np.linalg.norm(positions[-1] - start))
    if scenario.goal.position:
        row["distance_to_goal_m"] = float(np.linalg.norm(positions[-1] - np.asarray(scenario.goal.position)))
    if scenario.obstacles:
        row["min_obstacle_clearance_m"] = _obstacle_clearance(scenario, signals)
    return row


def _obstacle_clearance(scenario, signals) -> float:
    """The least horizontal distance, after the box appears, from its footprint to the column (a
    cylinder of COLUMN_RADIUS about the ball centre: upright, leaning moves its top by up to 10 cm)
    and to the hands' spheres, at the samples (m; negative: inside)."""
    best = math.inf
    for obstacle in scenario.obstacles:
        late = signals["time"] >= obstacle.appear_time
        half = np.asarray(obstacle.size[:2], float) / 2
        centre = np.asarray(obstacle.center, float)
        points = [(signals["base_position"][late, :2], COLUMN_RADIUS)]
        points += [(signals["hand_position"][late, arm, :2], HAND_RADIUS) for arm in range(2)]
        for xy, radius in points:
            q = np.abs(xy - centre) - half
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
            best = min(best, float(outside.min() - radius))
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    parser.add_argument("--output", type=Path, default=ROOT / "docs" / "benchmarks" / "robust_mpc_checks.json")
    parser.add_argument("--label", default="current", help="the key the rows go under (e.g. the commit measured)")
    args = parser.parse_args()
    rows = []
    for name in args.cases:
        row = measure(name, CASES[name]())
        rows.append(row)
        print(json.dumps(row), flush=True)
    existing = json.loads(args.output.read_text()) if args.output.exists() else {}
    existing.setdefault(args.label, {}).update({row["case"]: row for row in rows})
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(existing, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
