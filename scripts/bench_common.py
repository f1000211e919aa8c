"""Shared by the benchmark scripts: a machine description and the JSON they write."""

import contextlib
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

RESULTS_DIR = Path(__file__).resolve().parent.parent / "docs" / "benchmarks"


NO_SAMPLES = "no samples"


def summarize(samples: list[float]) -> dict:
    """Median, p90, p99, max, min and count of a list of samples; of an empty list, count 0, the
    statistics None and a note saying "no samples" (a benchmark asked to time nothing)."""
    ordered = sorted(samples)
    if not ordered:
        return {"median": None, "p90": None, "p99": None, "max": None, "min": None, "count": 0,
                "note": NO_SAMPLES}

    def percentile(p):
        return ordered[min(len(ordered) - 1, int(round(p / 100 * (len(ordered) - 1))))]

    return {"median": statistics.median(ordered), "p90": percentile(90), "p99": percentile(99),
            "max": ordered[-1], "min": ordered[0], "count": len(ordered)}


def plan_age_summary(statuses) -> dict:
    """Plan ages per MPC (ms: `summarize`, None without samples) from controller_status_t messages of a
    session (those after the first state), with the share of samples degraded and the degradations.
    Start-up apart: `startup_ms`, from the session's first sample to its first not degraded (the
    robot held until the first plans; None if none was), and the share degraded after it."""
    session = [s for s in statuses if s.last_state_utime > 0]
    ages = {}
    for key, field in (("hybrid", "plan_age_ms"), ("contact_implicit", "draft_age_ms")):
        samples = [getattr(s, field) for s in session if getattr(s, field) >= 0]  # -1: no plan yet
        ages[key] = summarize(samples) if samples else None
    first = next((i for i, s in enumerate(session) if not s.plan_degraded), None)
    after = session[first:] if first is not None else []
    return {"plan_age_ms": ages, "status_samples": len(session),
            "degraded_samples_share": sum(s.plan_degraded for s in session) / max(len(session), 1),
            "startup_ms": 1e-3 * (session[first].utime - session[0].utime) if first is not None else None,
            "degraded_after_startup_share": sum(s.plan_degraded for s in after) / len(after) if after else None,
            "plan_degradations": max((s.plan_degradations for s in session), default=0)}


def age_line(row: dict) -> str:
    """`plan_age_summary`'s figures in a line."""
    def figure(key, stat):
        ages = row["plan_age_ms"][key]
        return ages[stat] if ages else float("nan")

    startup = row.get("startup_ms")
    after = ("never fresh" if startup is None else
             f"{startup:.0f} ms, then {100 * row['degraded_after_startup_share']:.1f} % of samples degraded")
    return (f"plan age hybrid {figure('hybrid', 'median'):.1f} ms median, p99 {figure('hybrid', 'p99'):.1f}; draft "
            f"{figure('contact_implicit', 'median'):.1f} / {figure('contact_implicit', 'p99'):.1f} ms; "
            f"{row['plan_degradations']} degradations; start-up {after}")


def host_probe_ms(repeats: int = 5) -> float:
    """Milliseconds this host takes now for a fixed mix of pure-Python arithmetic and numpy calls on
    arrays of the MPCs' size (median of `repeats`). This shared host's speed drifts by a factor of two
    or more within an hour: a probe taken beside each timed run says how fast the host was then."""
    a, b = np.linspace(0.0, 1.0, 60).reshape(20, 3), np.linspace(1.0, 2.0, 60).reshape(20, 3)
    samples = []
    for _ in range(repeats + 1):  # the first is a warm-up
        start = time.perf_counter()
        total = 0.0
        for i in range(2000):
            total += (a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]).sum() + float(i) * 0.5
        samples.append(1e3 * (time.perf_counter() - start))
    return statistics.median(samples[1:])


def write_results(name: str, results: dict, output: Path | None = None) -> Path:
    """Writes results plus the machine they were measured on to docs/benchmarks/NAME.json (or output)."""
    from importlib.metadata import version

    path = Path(output) if output else RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "machine": platform.machine(),
               "drake": version("drake")}
    path.write_text(json.dumps({"benchmark": name, "machine": machine, **results}, indent=2))
    return path


def tick_statistics(infos) -> dict:
    """Per-tick timing and iteration statistics of an MPC's StepInfos (times in ms)."""
    return {"ticks": len(infos), "tick_ms": summarize([1e3 * i.solve_time for i in infos]),
            "sqp_iterations": summarize([i.iterations for i in infos]),
            "qp_iterations": summarize([i.qp_iterations for i in infos]),
            "success_rate": sum(bool(i.success) for i in infos) / len(infos)}


def tick_line(n: int, row: dict) -> str:
    t = row["tick_ms"]
    return (f"N = {n}: tick {t['median']:.1f} ms median, p90 {t['p90']:.1f}, p99 {t['p99']:.1f}, "
            f"max {t['max']:.1f}; success {row['success_rate']:.2f}; QP iterations {row['qp_iterations']['median']:.0f}")


def exact_on_states(records, make_problem, count: int, max_iterations: int) -> dict:
    """SNOPT and Ipopt on `count` of the recorded ticks (x0, plan, info, ...), warm-started from the
    real-time plan; `make_problem(x0, plan)` returns the problem set up for that tick. With `count` 0
    (or no records), prints and returns "no samples" and solves nothing."""
    import numpy as np

    from wallbounce.optim.exact import solve_exact

    if count < 1 or not records:
        print(f"  exact solvers: {NO_SAMPLES} (--exact-states {count})", flush=True)
        return {"note": NO_SAMPLES}
    results = {}
    for solver in ("snopt", "ipopt"):
        entries = []
        for k in np.linspace(0, len(records) - 1, count).astype(int):
            x0, plan, info = records[k][:3]
            _, _, exact = solve_exact(make_problem(x0, plan), x0, plan.states, plan.inputs[:-1], solver,
                                      max_iterations=max_iterations)
            entries.append({"tick": int(k), "seconds": exact.solve_time, "status": exact.status,
                            "cost": exact.cost, "real_time_cost": info.cost})
            print(f"  {solver} at tick {k}: {exact.solve_time:.1f} s, {exact.status}, cost {exact.cost:.2f} "
                  f"(real-time {info.cost:.2f})", flush=True)
        results[solver] = {"warm_started": entries, "seconds": summarize([e["seconds"] for e in entries])}
    return results


def default_scenario(seconds: float, worker_processes: bool):
    """The default scenario (wallbounce/diagrams/disturbance_rejection.yaml) for `seconds`, Meshcat off, each MPC
    in a worker process or not."""
    from wallbounce.sim.scenario import DEFAULT_SCENARIO, load_scenario

    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.duration = seconds
    scenario.visualization.meshcat = False
    scenario.latency.worker_processes = worker_processes
    return scenario


def wall_ahead_world():
    """The benchmarks' set-up: the shmoobot's SRB model, a wall whose face is 0.7 m ahead of the ball
    centre (x = 0.7, facing -x), default contact parameters. Returns (model, environment, contact)."""
    from wallbounce.contact.geometry import BoxFootprint, Environment
    from wallbounce.contact.params import ContactParams
    from wallbounce.model import srb

    environment = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])
    return srb.SrbParameters.from_model(), environment, ContactParams()


def run_under_callgrind(arguments: list[str], directory: str) -> int:
    """Runs `python3 arguments...` under valgrind's callgrind (its output file in `directory`) with
    instrumentation off until the process switches it on (`instrumented`); child processes it starts
    are not traced. Returns the instructions collected; raises SystemExit when the run fails."""
    import re
    import subprocess
    import sys

    out_file = os.path.join(directory, "callgrind.out")
    command = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out_file}",
               sys.executable, *arguments]
    # Hash randomisation changes dict layouts and so the count in its last digits.
    done = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    counts = re.findall(r"Collected : (\d+)", done.stderr)
    if done.returncode != 0 or not counts:
        raise SystemExit(f"the run under callgrind failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return int(counts[-1])


@contextlib.contextmanager
def instrumented():
    """Callgrind's instrumentation of this process on while active (the process runs under
    `run_under_callgrind`)."""
    import subprocess

    control = ["callgrind_control", "-i"]
    subprocess.run([*control, "on", str(os.getpid())], check=True, capture_output=True)
    try:
        yield
    finally:
        subprocess.run([*control, "off", str(os.getpid())], check=True, capture_output=True)
