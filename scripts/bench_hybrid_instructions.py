"""Instructions per hybrid MPC tick, counted by valgrind (callgrind): a measure of a tick's work that,
unlike its time, does not depend on how busy this shared host is (the same code and inputs count the
same to a few parts in ten thousand, whatever else the machine does).

Records the hybrid MPC's ticks (its memory before and its inputs) over the first seconds of the
default scenario solved inline, then replays --ticks of them in a process under callgrind with the
instrumentation switched on for the replay only (`callgrind_control -i on`), and divides the count
by the ticks. Each replayed tick starts from the recorded memory, so code that changes what a tick
solves is compared on the same inputs. Needs valgrind (Debian's package). Prints the count and writes
docs/benchmarks/bench_hybrid_instructions.json.
With --solver, the replay solves the ticks' QPs with that QP solver instead of the scenario's (the
ticks are recorded with the scenario's). With --mpc contact_implicit it counts the contact-implicit
MPC's ticks instead (15 Hz: record at least 7 s for 100 ticks), written to bench_ci_instructions.json.

With --per-tick it counts each tick on its own (callgrind dumps its counters after each tick) and
reports their distribution (median, p90, p99, max, the p99 / median ratio) and the worst ticks with
what they did: SQP steps, active-set iterations, Riccati factorisations, multiplier updates, PIQP
fallbacks. Each count includes the instrumentation's switching, measured on empty ticks and taken
off. --source wall records the ticks of scripts/bench_hybrid_mpc.py's closed loop (N = 20: the run
its p99 comes from) instead of the default scenario. Written to bench_hybrid_tick_costs.json.
Usage: python3 scripts/bench_hybrid_instructions.py [--ticks 100] [--seconds 2] [--solver NAME]
       [--mpc hybrid|contact_implicit] [--per-tick] [--source scenario|wall] [--output FILE]
"""

import argparse
import glob
import json
import logging
import os
import pickle
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import (  # noqa: E402
    default_scenario,
    instrumented,
    run_under_callgrind,
    summarize,
    wall_ahead_world,
    write_results,
)

from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc  # noqa: E402
from wallbounce.mpc.hybrid_mpc import HybridMpc  # noqa: E402
from wallbounce.mpc.tracking import MpcParams  # noqa: E402
from wallbounce.optim.sqp import QP_SOLVERS  # noqa: E402
from wallbounce.sim.scenario import DEFAULT_SCENARIO  # noqa: E402
from wallbounce.sim.simulation import ScenarioRun  # noqa: E402

WARM_UP = 5  # ticks replayed before counting: the QP solvers' first set-ups


MPCS = {"hybrid": HybridMpc, "contact_implicit": ContactImplicitMpc}


# The closed loop of bench_hybrid_mpc.py at N = 20 (--source wall).
WALL_PARAMS = MpcParams(num_intervals=20, rate=200.0)
EMPTY_TICKS = 5  # instrumented regions with nothing in them: the switching's own count


def record(seconds: float, mpc: str = "hybrid", source: str = "scenario") -> list:
    """(memory before, TickInputs) of every periodic tick of the MPC (a key of MPCS) in the default
    scenario's first seconds, or (source "wall", the hybrid MPC) of bench_hybrid_mpc.py's closed loop."""
    records = []
    system = MPCS[mpc]
    advance = system.advance

    def recording(self, previous, inputs, converge=False):
        if not converge:
            records.append((previous, inputs))
        return advance(self, previous, inputs, converge)

    system.advance = recording
    try:
        if source == "wall":
            from bench_hybrid_mpc import closed_loop

            closed_loop(*wall_ahead_world(), WALL_PARAMS, int(round(seconds * WALL_PARAMS.rate)))
        else:
            run = ScenarioRun(default_scenario(seconds, False))
            run.simulator.Initialize()
            run.simulator.AdvanceTo(seconds)
    finally:
        system.advance = advance
    return records


def replayed_system(solver: str | None, mpc: str, source: str):
    """The MPC system the ticks were recorded from, anew (with `solver`, if given, for its QPs)."""
    if source == "wall":
        import dataclasses

        params = dataclasses.replace(WALL_PARAMS, solver=solver) if solver else WALL_PARAMS
        return HybridMpc(*wall_ahead_world(), params)
    scenario = default_scenario(0.01, False)
    if solver:
        getattr(scenario, f"{mpc}_mpc").solver = solver
    return getattr(ScenarioRun(scenario).system, f"{mpc}_mpc")


def tick_kind(system, memory, before: dict) -> dict:
    """What a tick did: its SQP steps and QP iterations, and the QP back end's factorisations,
    multiplier updates and fallbacks since `before` (`qp_counters` before the tick)."""
    info, now = memory.last_info, qp_counters(system)
    return {"sqp_steps": info.iterations if info else 0, "qp_iterations": info.qp_iterations if info else 0,
            **{key: now[key] - before[key] for key in now}}


def qp_counters(system) -> dict:
    """The active-set back end's running counts (zeros for the other back ends)."""
    qp = system._sqp.qp if system._sqp is not None else None
    counts = getattr(qp, "counts", None)
    return {"multiplier_updates": int(counts[0]) if counts is not None else 0,
            "factorisations": int(counts[1]) if counts is not None else 0,
            "fallbacks": int(getattr(qp, "fallbacks", 0))}


def replay(path: str, ticks: int, solver: str | None, mpc: str, source: str, per_tick: str | None) -> None:
    """Under callgrind: the recorded ticks, instrumented from the first counted one to the last; with
    `per_tick` (a file for the ticks' kinds), each tick instrumented and dumped on its own."""
    with open(path, "rb") as file:
        records = pickle.load(file)
    system = replayed_system(solver, mpc, source)
    for previous, inputs in records[:WARM_UP]:
        system.advance(previous, inputs)
    counted = records[WARM_UP:WARM_UP + ticks]
    if not per_tick:
        with instrumented():
            for previous, inputs in counted:
                system.advance(previous, inputs)
        return
    control = ["callgrind_control", "-d", str(os.getpid())]
    for _ in range(EMPTY_TICKS):
        with instrumented():
            pass
        subprocess.run(control, check=True, capture_output=True)
    kinds = []
    for previous, inputs in counted:
        before = qp_counters(system)
        with instrumented():
            memory = system.advance(previous, inputs)
        subprocess.run(control, check=True, capture_output=True)
        kinds.append(tick_kind(system, memory, before))
    with open(per_tick, "w") as file:
        json.dump(kinds, file)


def dumped_counts(directory: str) -> list[int]:
    """The instruction totals of callgrind's numbered dumps in `directory`, in dump order."""
    def number(path):
        return int(path.rsplit(".", 1)[1])

    counts = []
    for path in sorted(glob.glob(os.path.join(directory, "callgrind.out.*")), key=number):
        with open(path) as file:
            counts.append(int(re.search(r"^totals: (\d+)", file.read(), re.M).group(1)))
    return counts


def per_tick_results(counts: list[int], kinds: list[dict]) -> dict:
    """The ticks' counts (less the switching's, the median of the empty ticks) summarised overall and
    by SQP steps, with the ten dearest ticks and what they did."""
    overhead = float(np.median(counts[:EMPTY_TICKS]))
    ticks = [count - overhead for count in counts[EMPTY_TICKS:]]
    assert len(ticks) == len(kinds), (len(ticks), len(kinds))
    overall = summarize(ticks)
    by_steps = {f"{steps}_sqp_steps": summarize([t for t, k in zip(ticks, kinds) if k["sqp_steps"] == steps])
                for steps in sorted({k["sqp_steps"] for k in kinds})}
    worst = sorted(range(len(ticks)), key=lambda i: -ticks[i])[:10]
    return {"switching_overhead": overhead, "instructions": overall,
            "p99_over_median": overall["p99"] / overall["median"], "by_sqp_steps": by_steps,
            "worst_ticks": [{"tick": i, "instructions": ticks[i], **kinds[i]} for i in worst],
            "totals": {key: int(sum(k[key] for k in kinds)) for key in kinds[0]}}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--solver", choices=QP_SOLVERS, help="the MPC's QP solver in the replay")
    parser.add_argument("--mpc", choices=sorted(MPCS), default="hybrid")
    parser.add_argument("--per-tick", action="store_true", help="count each tick on its own")
    parser.add_argument("--source", choices=["scenario", "wall"], default="scenario",
                        help="the ticks: the default scenario's, or bench_hybrid_mpc.py's closed loop at N = 20")
    parser.add_argument("--output", type=Path)
    parser.add_argument("--replay", help=argparse.SUPPRESS)  # internal: the process under callgrind
    parser.add_argument("--kinds", help=argparse.SUPPRESS)  # internal: where the replay writes the kinds
    args = parser.parse_args()
    logging.getLogger("wallbounce").setLevel(logging.ERROR)  # the scenario's few failed ticks
    if args.source == "wall" and args.mpc != "hybrid":
        raise SystemExit("--source wall records the hybrid MPC")
    if args.replay:
        replay(args.replay, args.ticks, args.solver, args.mpc, args.source, args.kinds)
        return
    records = record(args.seconds, args.mpc, args.source)
    if len(records) < WARM_UP + args.ticks:
        raise SystemExit(f"{len(records)} ticks recorded in {args.seconds} s, fewer than {WARM_UP + args.ticks}")
    with tempfile.TemporaryDirectory() as directory:
        ticks_file = os.path.join(directory, "ticks.pkl")
        kinds_file = os.path.join(directory, "kinds.json")
        with open(ticks_file, "wb") as file:
            pickle.dump(records, file)
        solver = ["--solver", args.solver] if args.solver else []
        per_tick_arguments = ["--kinds", kinds_file] if args.per_tick else []
        collected = run_under_callgrind([__file__, "--replay", ticks_file, "--ticks", str(args.ticks), *solver,
                                         "--mpc", args.mpc, "--source", args.source, *per_tick_arguments],
                                        directory)
        if args.per_tick:
            with open(kinds_file) as file:
                results = per_tick_results(dumped_counts(directory), json.load(file))
    if args.per_tick:
        i = results["instructions"]
        print(f"{args.mpc} MPC ({args.source}): per tick {i['median'] / 1e6:.2f} M instructions median, p90 "
              f"{i['p90'] / 1e6:.2f}, p99 {i['p99'] / 1e6:.2f}, max {i['max'] / 1e6:.2f}; p99 / median "
              f"{results['p99_over_median']:.2f}; over {args.ticks} ticks")
        for steps, row in results["by_sqp_steps"].items():
            print(f"  {steps}: {row['count']} ticks, median {row['median'] / 1e6:.2f} M, max {row['max'] / 1e6:.2f} M")
        for row in results["worst_ticks"][:5]:
            print(f"  tick {row['tick']}: {row['instructions'] / 1e6:.2f} M; {row['sqp_steps']} SQP steps, "
                  f"{row['factorisations']} factorisations, {row['multiplier_updates']} multiplier updates, "
                  f"{row['fallbacks']} fallbacks")
        path = write_results("bench_hybrid_tick_costs", {
            "mpc": args.mpc, "source": args.source, "solver": args.solver, "ticks": args.ticks,
            "recorded_seconds": args.seconds, **results}, args.output)
        print(f"wrote {path}")
        return
    per_tick = collected / args.ticks
    print(f"{args.mpc} MPC: {per_tick / 1e6:.2f} M instructions a tick, over {args.ticks} recorded ticks "
          f"of the default scenario")
    name = "bench_hybrid_instructions" if args.mpc == "hybrid" else "bench_ci_instructions"
    path = write_results(name, {
        "scenario": str(DEFAULT_SCENARIO.name), "ticks": args.ticks, "recorded_seconds": args.seconds,
        "instructions_per_tick": per_tick}, args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
