"""Real-time factor of the whole bi-level closed loop, and where its wall time goes.

Simulates the disturbance-rejection scenario (diagrams/disturbance_rejection.yaml: plant, estimator,
ReferencePlanner, ContactImplicitMpc at 15 Hz, ContactScheduleExtractor, HybridMpc at 200 Hz,
PlanFollower, body and arm controllers, drive; Meshcat off) several times and prints the median
real-time factor, the share of the wall time spent in each MPC's solves (their own accumulated solve
times), and, from one further run with every other Python system's callbacks timed, a breakdown of its
wall time: both MPCs, each of those systems (its callbacks' time less that of the other systems'
callbacks they trigger by evaluating their inputs, so that the shares do not overlap; and its mean
time per call), and the rest (the plant, the framework, the timing itself).
Writes docs/benchmarks/bench_closed_loop.json.
Usage: python3 scripts/bench_closed_loop.py [--runs 3] [--seconds 4] [--output FILE]
"""

import argparse
import contextlib
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import summarize, write_results  # noqa: E402

from wallbounce import mpc_common  # noqa: E402
from wallbounce.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402
from wallbounce.simulation import ScenarioRun  # noqa: E402

# The Python systems other than the MPCs, by the callbacks the simulator calls (module of wallbounce,
# prefix of the names of the methods of its classes).
SYSTEM_CALLBACKS = {
    "estimator": [("estimator", "_calc")],
    "body_controller": [("body_controller", "_calc_command"), ("body_controller", "_integrate")],
    "arm_controller": [("arm_controller", "_calc")],
    "mouse_ball_drive": [("drive", "_calc")],
    "reference_planner": [("reference_planner", "_update"), ("reference_planner", "_output")],
    "schedule_extractor": [("schedule", "_calc")],
    "plan_follower": [("plan_follower", "_calc")],
    "plan_latency": [("plan_follower", "_update"), ("plan_follower", "_output")],
    "push_disturbance": [("disturbance", "_calc")],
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


class CallbackTimer:
    """Wall time and calls per system of SYSTEM_CALLBACKS, each call's time less the time of the other
    timed callbacks it triggers (an output evaluating an upstream system's output through an input)."""

    def __init__(self):
        self.seconds = dict.fromkeys(SYSTEM_CALLBACKS, 0.0)
        self.calls = dict.fromkeys(SYSTEM_CALLBACKS, 0)
        self._nested = []  # per active call, the time of the timed calls it made

    def _timed(self, system, callback):
        def timed(*args):
            self._nested.append(0.0)
            start = time.perf_counter()
            try:
                return callback(*args)
            finally:
                elapsed = time.perf_counter() - start
                self.seconds[system] += elapsed - self._nested.pop()
                self.calls[system] += 1
                if self._nested:
                    self._nested[-1] += elapsed
        return timed

    @contextlib.contextmanager
    def installed(self):
        """Wraps the callbacks of the classes while active: systems built meanwhile are timed."""
        originals = []
        for system, callbacks in SYSTEM_CALLBACKS.items():
            for module_name, prefix in callbacks:
                module = importlib.import_module(f"wallbounce.{module_name}")
                for cls in [c for c in vars(module).values() if isinstance(c, type) and c.__module__ == module.__name__]:
                    for name, function in list(vars(cls).items()):
                        if name.startswith(prefix) and callable(function):
                            originals.append((cls, name, function))
                            setattr(cls, name, self._timed(system, function))
        try:
            yield self
        finally:
            for cls, name, function in originals:
                setattr(cls, name, function)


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
    # One more run with the other systems' callbacks timed; every share of this breakdown (the MPCs'
    # too) is taken from that run itself.
    with CallbackTimer().installed() as timer:
        timed, timed_wall = _run(args.seconds)
    breakdown = {name: getattr(timed.system, name).memory(
        getattr(timed.system, name).GetMyContextFromRoot(timed.context)).total_solve_time / timed_wall
        for name in shares}
    breakdown.update({name: seconds / timed_wall for name, seconds in timer.seconds.items()})
    breakdown["plant_and_framework"] = 1.0 - sum(breakdown.values())
    per_call = {name: 1e6 * timer.seconds[name] / max(timer.calls[name], 1) for name in SYSTEM_CALLBACKS}
    median_shares = {name: summarize(values)["median"] for name, values in shares.items()}
    result = {"scenario": str(DEFAULT_SCENARIO.name), "simulated_seconds": args.seconds,
              "realtime_factor": summarize(factors), "mpc_share_of_wall_time": median_shares,
              "share_of_wall_time": breakdown, "microseconds_per_call": per_call,
              "calls_per_simulated_second": {name: calls / args.seconds for name, calls in timer.calls.items()},
              "counters": failures}
    path = write_results("bench_closed_loop", result, args.output)
    print(f"median real-time factor {result['realtime_factor']['median']:.3f}x; MPC solves "
          + ", ".join(f"{n} {100 * v:.1f} %" for n, v in median_shares.items()) + " of the wall time; in the timed run: "
          + ", ".join(f"{n} {100 * v:.1f} %" for n, v in breakdown.items()) + "; us per call: "
          + ", ".join(f"{n} {v:.0f}" for n, v in per_call.items()) + f"; wrote {path}")


if __name__ == "__main__":
    main()
