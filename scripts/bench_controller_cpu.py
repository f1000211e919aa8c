"""The hardware controller's own work per state message: CPU time, and instructions counted by callgrind.

What `wallbounce hardware` spends on each robot_state_t (MessageDrivenLoop.receive and step_pending:
the filter, the MPCs' ticks at that time handing over inputs and taking the newest plans, the
state-to-command chain, the limiter, the encoder, the publication), with the bi-level controller of
the disturbance-rejection scenario and its MPCs on the wall clock in their worker processes (the
hardware file's real_time), whose solves are not counted: they are other processes.
  CPU: the controller and the simulated robot (RobotSimulation) in this process on memq://, paced at
    real time (one state every 5 ms of wall time, so the MPCs' plans arrive as they would), CPU time
    of this thread (time.thread_time) and of the process around each state's work, and of the thread
    from the state's arrival to its command's publication (what the robot waits for), median and p99
    after the first `--warmup` s. Wall-clock figures on a shared host drift; CPU time drifts less.
  instructions (`--instructions`): the states of that run replayed into a new controller under
    valgrind's callgrind, instrumented around the replay after the same warm-up: instructions per
    state, independent of the host's load (the MPC workers, untraced, are then far ahead of the
    controller, so each tick has its plan).
`--baseline TREE`: the same measurements of the wallbounce in TREE (e.g. a worktree of main), on the
same recorded states, in the same run: before and after side by side.
Each tree is measured in a process of its own (`--tree`). Prints the figures and writes
docs/benchmarks/controller_cpu.json.
Usage: python3 scripts/bench_controller_cpu.py [--seconds 3] [--warmup 0.2] [--instructions]
       [--baseline TREE] [--output FILE]
"""

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RATE = 200.0  # Hz, the robot's state messages


def _use_tree(tree: Path) -> None:
    sys.path[:0] = [str(Path(__file__).resolve().parent), str(tree)]


def _controller(lcm_url: str = "memq://"):
    from wallbounce.hardware.config import HardwareConfig
    from wallbounce.hardware.loop import MessageDrivenLoop
    from wallbounce.hardware.messages import LcmConnection
    from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario

    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.visualization.meshcat = False
    return scenario, MessageDrivenLoop(HardwareConfig(), scenario, lcm=LcmConnection(lcm_url))


def measure_cpu(seconds: float, warmup: float, record: Path | None) -> dict:
    """The paced closed-loop run in this process: per-state CPU time (ms) of the controller's work."""
    import numpy as np
    from bench_common import summarize

    from wallbounce.hardware.messages import command_torque
    from wallbounce.hardware.robot_sim import RobotSimulation

    scenario, loop = _controller()
    sim = RobotSimulation(scenario)
    period = 1.0 / RATE
    steps, skip = int(round(seconds * RATE)), int(round(warmup * RATE))
    thread_ms, process_ms, messages, command_ms = [], [], [], []
    published = []  # thread CPU time at each command's publication (the command channel's only)
    publish = loop.lcm.publish

    def timed_publish(channel, data):
        if channel == loop.config.lcm.command_channel:
            published.append(time.thread_time_ns())
        publish(channel, data)

    loop.lcm.publish = timed_publish
    next_tick = time.monotonic()
    try:
        for k in range(1, steps + 1):
            data = sim.state_message().encode()
            messages.append(data)
            thread0, process0 = time.thread_time_ns(), time.process_time_ns()
            loop.receive(data)
            command = loop.step_pending()
            thread1, process1 = time.thread_time_ns(), time.process_time_ns()
            if k > skip:
                thread_ms.append(1e-6 * (thread1 - thread0))
                process_ms.append(1e-6 * (process1 - process0))
                command_ms.append(1e-6 * (published[-1] - thread0))
            sim.use_remote(command_torque(command))
            sim.advance(period, k)
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
        status = loop.status()
        stack = loop.system.controller.stack
        results = {name: stack[name].executor().worker().results for name in ("contact_implicit_mpc", "hybrid_mpc")}
    finally:
        loop.close()
    if record is not None:
        record.write_bytes(pickle.dumps(messages))
    x, y, yaw, lean = sim.pose()
    return {"states": len(thread_ms), "thread_cpu_ms": summarize(thread_ms), "process_cpu_ms": summarize(process_ms),
            "to_command_cpu_ms": summarize(command_ms),
            "thread_cpu_ms_mean": float(np.mean(thread_ms)), "final_pose": [float(x), float(y), float(yaw), float(lean)],
            "fell": bool(sim.fallen), "plan_degradations": int(status.plan_degradations),
            "plans_received": results}


def replay(messages: Path, warmup: float) -> None:
    """Under callgrind: the recorded states into a new controller, instrumented after the warm-up."""
    from bench_common import instrumented

    states = pickle.loads(messages.read_bytes())
    skip = int(round(warmup * RATE))
    _, loop = _controller()
    try:
        for data in states[:skip]:
            loop.receive(data)
            loop.step_pending()
        with instrumented():
            for data in states[skip:]:
                loop.receive(data)
                loop.step_pending()
    finally:
        loop.close()


def measure_tree(tree: Path, args, record: Path | None, messages: Path | None) -> dict:
    """One tree's figures, each measured in a new process importing that tree's wallbounce."""
    with tempfile.TemporaryDirectory() as directory:
        out = Path(directory) / "cpu.json"
        command = [sys.executable, __file__, "--tree", str(tree), "--measure-cpu", str(out),
                   "--seconds", str(args.seconds), "--warmup", str(args.warmup)]
        if record is not None:
            command += ["--record", str(record)]
        subprocess.run(command, check=True, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)))
        row = json.loads(out.read_text())
        if messages is not None:
            sys.path.insert(0, str(Path(__file__).resolve().parent))
            from bench_common import run_under_callgrind

            count = len(pickle.loads(messages.read_bytes())) - int(round(args.warmup * RATE))
            collected = run_under_callgrind([__file__, "--tree", str(tree), "--replay", str(messages),
                                             "--warmup", str(args.warmup)], directory)
            row["instructions_per_state"] = collected / count
            row["replayed_states"] = count
    row["tree"] = str(tree)
    return row


def line(label: str, row: dict) -> str:
    cpu, proc = row["thread_cpu_ms"], row["process_cpu_ms"]
    first = row["to_command_cpu_ms"]
    text = (f"{label}: thread CPU {cpu['median']:.3f} ms median, p99 {cpu['p99']:.3f} (process {proc['median']:.3f} / "
            f"{proc['p99']:.3f}; to the command's publication {first['median']:.3f} / {first['p99']:.3f}) per state "
            f"over {row['states']} states; {row['plan_degradations']} plan degradations; plans received "
            f"{row['plans_received']}")
    if "instructions_per_state" in row:
        text += f"; {row['instructions_per_state'] / 1e6:.2f} M instructions per state (callgrind)"
    return text


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--warmup", type=float, default=0.2)
    parser.add_argument("--instructions", action="store_true", help="also count instructions (callgrind)")
    parser.add_argument("--baseline", type=Path, help="a tree to measure the same way (before)")
    parser.add_argument("--output", type=Path)
    # Internal: one tree's measurement in its own process.
    parser.add_argument("--tree", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--measure-cpu", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--record", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--replay", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.tree is not None:
        _use_tree(args.tree)
        import logging

        logging.getLogger("wallbounce").setLevel(logging.ERROR)  # failed ticks, degradations: counted
        if args.replay is not None:
            replay(args.replay, args.warmup)
        else:
            args.measure_cpu.write_text(json.dumps(measure_cpu(args.seconds, args.warmup, args.record)))
        return
    _use_tree(ROOT)
    from bench_common import write_results

    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as directory:
        messages = Path(directory) / "states.pickle"
        results = {"this_tree": measure_tree(ROOT, args, messages, messages if args.instructions else None)}
        print(line("this tree", results["this_tree"]), flush=True)
        if args.baseline is not None:
            results["baseline"] = measure_tree(args.baseline.resolve(), args, None,
                                               messages if args.instructions else None)
            print(line("baseline", results["baseline"]), flush=True)
    results["load_average_1min"] = [load[0], os.getloadavg()[0]]
    print(f"load average (1 min) {load[0]:.2f} before, {os.getloadavg()[0]:.2f} after", flush=True)
    path = write_results("controller_cpu", {
        "controller": "wallbounce hardware, bi-level (disturbance_rejection), MPCs on the wall clock",
        "measured": "MessageDrivenLoop.receive + step_pending per state message, MPC worker processes excluded",
        "seconds": args.seconds, "warmup_s": args.warmup, "results": results}, args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
