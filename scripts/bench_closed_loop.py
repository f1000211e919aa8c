"""Real-time factor of the whole bi-level closed loop, and where its wall time goes.

Simulates the disturbance-rejection scenario (diagrams/disturbance_rejection.yaml: plant, estimator,
ReferencePlanner, ContactImplicitMpc at 15 Hz, ContactScheduleExtractor, HybridMpc at 200 Hz,
PlanFollower, body and arm controllers, drive; Meshcat off) several times and prints the median
real-time factor, the share of the wall time spent in each MPC's solves (their own accumulated solve
times), and, from one further run under cProfile, a breakdown of its wall time: both MPCs, every
other Python system's callbacks, and the rest (the plant's and the framework's C++ time). Writes docs/benchmarks/bench_closed_loop.json.
Usage: python3 scripts/bench_closed_loop.py [--runs 3] [--seconds 4] [--output FILE]
"""

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import summarize, write_results  # noqa: E402

from wallbounce import mpc_common  # noqa: E402
from wallbounce.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402
from wallbounce.simulation import ScenarioRun  # noqa: E402

# The Python systems other than the MPCs, by the callbacks the simulator calls (module, function).
SYSTEM_CALLBACKS = {
    "estimator": [("estimator.py", "_calc")],
    "body_controller": [("body_controller.py", "_calc_command"), ("body_controller.py", "_integrate")],
    "arm_controller": [("arm_controller.py", "_calc")],
    "mouse_ball_drive": [("drive.py", "_calc")],
    "reference_planner": [("reference_planner.py", "_update"), ("reference_planner.py", "_output")],
    "schedule_extractor": [("schedule.py", "_calc")],
    "plan_follower": [("plan_follower.py", "_calc")],
    "plan_latency": [("plan_follower.py", "_update"), ("plan_follower.py", "_output")],
    "push_disturbance": [("disturbance.py", "_calc")],
}


def _scenario(seconds):
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.duration = seconds
    scenario.visualization.meshcat = False
    return scenario


def _run(seconds):
    run = ScenarioRun(_scenario(seconds))
    run.simulator.Initialize()
    start = time.perf_counter()
    run.simulator.AdvanceTo(seconds)
    return run, time.perf_counter() - start


def _callback_times(profile: pstats.Stats) -> dict[str, float]:
    """Cumulative seconds per system, summing the callbacks whose (file, function-name prefix) match."""
    totals = dict.fromkeys(SYSTEM_CALLBACKS, 0.0)
    for (filename, _, function), (_, _, _, cumulative, _) in profile.stats.items():
        for system, callbacks in SYSTEM_CALLBACKS.items():
            if any(filename.endswith(module) and function.startswith(prefix) for module, prefix in callbacks):
                totals[system] += cumulative
    return totals


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    factors, shares, failures = [], {"contact_implicit_mpc": [], "hybrid_mpc": []}, []
    for index in range(args.runs):
        run, wall = _run(args.seconds)
        factors.append(args.seconds / wall)
        counters = {}
        for name in shares:
            mpc = getattr(run.system, name)
            memory = mpc.memory(mpc.GetMyContextFromRoot(run.context))
            shares[name].append(memory.total_solve_time / wall)
            statistics = memory.statistics
            counters[name] = {"ticks": int(statistics[mpc_common.STAT_TICK]),
                              "failures": int(statistics[mpc_common.STAT_FAILURES]),
                              "rejected": int(statistics[mpc_common.STAT_REJECTED])}
        failures.append(counters)
        print(f"run {index + 1}: {args.seconds:.1f} s simulated in {wall:.1f} s ({factors[-1]:.2f}x real time); "
              + "; ".join(f"{n} {100 * shares[n][-1]:.0f} % of the wall time, {c['failures']} failed of "
                          f"{c['ticks']} ticks" for n, c in counters.items()), flush=True)
    # One more run under cProfile for the other systems' callbacks. Profiling slows Python code more
    # than C++, so every share of this breakdown (the MPCs' too) is taken from the profiled run itself.
    profiler = cProfile.Profile()
    profiler.enable()
    profiled, profiled_wall = _run(args.seconds)
    profiler.disable()
    breakdown = {name: getattr(profiled.system, name).memory(
        getattr(profiled.system, name).GetMyContextFromRoot(profiled.context)).total_solve_time / profiled_wall
        for name in shares}
    breakdown.update({name: seconds / profiled_wall
                      for name, seconds in _callback_times(pstats.Stats(profiler)).items()})
    breakdown["plant_and_framework"] = 1.0 - sum(breakdown.values())
    median_shares = {name: summarize(values)["median"] for name, values in shares.items()}
    result = {"scenario": str(DEFAULT_SCENARIO.name), "simulated_seconds": args.seconds,
              "realtime_factor": summarize(factors), "mpc_share_of_wall_time": median_shares,
              "profiled_share_of_wall_time": breakdown, "counters": failures}
    path = write_results("bench_closed_loop", result, args.output)
    print(f"median real-time factor {result['realtime_factor']['median']:.3f}x; MPC solves "
          + ", ".join(f"{n} {100 * v:.1f} %" for n, v in median_shares.items()) + " of the wall time; under cProfile: "
          + ", ".join(f"{n} {100 * v:.1f} %" for n, v in breakdown.items()) + f"; wrote {path}")


if __name__ == "__main__":
    main()
