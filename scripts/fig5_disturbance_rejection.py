"""The paper's Fig. 5(b), in simulation: three consecutive shoves towards a wall, the bi-level controller
against the same controller without arm contacts (ball drive only).

Plots, over time: the commanded hand force, the magnitude of the robot's acceleration, the contact
mode sequence; and prints and saves per push the peak deceleration, the closest approach to the wall,
whether the robot fell or met the wall with its body, and how far from its start it is 3 s after the
push. Writes docs/figures/fig5_disturbance_rejection.png and .json; with
--record, also a Meshcat recording of the bi-level run (runs/fig5/recording.html).
Usage: python3 scripts/fig5_disturbance_rejection.py [--output-dir DIR] [--latency 0.02] [--record]
"""

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wallbounce.sim.scenario import DIAGRAMS_DIR, Push, load_scenario  # noqa: E402
from wallbounce.sim.simulation import ScenarioRun  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figure_common import ROOT, both_ways, record, save  # noqa: E402

PUSH_TIMES = (0.5, 4.0, 7.5)


def simulate(scenario):
    run = ScenarioRun(scenario)
    summary = run.run()
    signals = run.signals()
    times, x, velocity = signals["time"], signals["base_position"][:, 0], signals["base_velocity"][:, :2]
    forces = np.linalg.norm(signals["commanded_hand_force"], axis=2)
    modes = signals["contact_mode"]
    acceleration = np.linalg.norm(np.gradient(velocity, times, axis=0), axis=1)
    per_push = []
    for start in PUSH_TIMES:
        window = (times >= start) & (times <= start + 3.0)
        after = np.flatnonzero(times >= start + 3.0)
        per_push.append({
            "push_at": start,
            "peak_acceleration_m_s2": float(acceleration[window].max()) if window.any() else None,
            "max_excursion_towards_wall_m": float(x[window].max()) if window.any() else None,
            "distance_from_start_3s_later_m": float(abs(x[after[0]])) if len(after) else None,
            "peak_commanded_hand_force_N": float(forces[window].max()) if window.any() else None,
        })
    return {"summary": {"fell": summary.fell, "stopped_at": summary.stopped_at,
                        "max_lean_deg": summary.max_lean_deg, "max_contact_force": summary.max_contact_force,
                        "max_contact_force_pair": summary.max_contact_force_pair,
                        "min_wall_distance": summary.min_wall_distance},
            "per_push": per_push}, (times, forces, acceleration, modes)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output-dir", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument("--latency", type=float, default=0.02, help="fixed plan latency, s (negative: measured)")
    parser.add_argument("--record", action="store_true", help="also record the bi-level run in Meshcat (HTML)")
    args = parser.parse_args()
    base = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    base.duration = PUSH_TIMES[-1] + 3.5
    base.visualization.meshcat = False
    base.pushes = [Push(start=t, duration=base.pushes[0].duration, magnitude=base.pushes[0].magnitude,
                        direction_deg=base.pushes[0].direction_deg, height=base.pushes[0].height)
                   for t in PUSH_TIMES]
    base.latency.contact_implicit = base.latency.hybrid = args.latency
    results, curves = both_ways(base, simulate)
    if args.record:
        results["bi_level"]["recording"] = record(base, "fig5")
    figure, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    times, forces, acceleration, modes = curves["bi_level"]
    axes[0].plot(times, forces[:, 0], label="left arm")
    axes[0].plot(times, forces[:, 1], label="right arm", linestyle="--")
    axes[0].set_ylabel("commanded hand force (N)")
    axes[0].legend()
    axes[1].plot(times, acceleration, label="bi-level")
    t_base, _, a_base, _ = curves["ball_drive_only"]
    axes[1].plot(t_base, a_base, label="ball drive only", alpha=0.6)
    axes[1].set_ylabel("|acceleration| (m/s²)")
    axes[1].legend()
    axes[2].step(times, modes[:, 0] + 0.05, where="post", label="left closed")
    axes[2].step(times, modes[:, 1] - 0.05, where="post", label="right closed", linestyle="--")
    axes[2].set_yticks([0, 1], ["open", "closed"])
    axes[2].set_xlabel("time (s); shoves at " + ", ".join(f"{t} s" for t in PUSH_TIMES))
    axes[2].legend()
    for axis in axes:
        for t in PUSH_TIMES:
            axis.axvline(t, color="r", alpha=0.3)
        axis.grid(True, alpha=0.3)
    axes[0].set_title("Fig. 5(b): three shoves towards a wall")
    save(figure, results, args.output_dir, "fig5_disturbance_rejection")
    return 0


if __name__ == "__main__":
    sys.exit(main())
