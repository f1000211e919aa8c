"""State-to-command round trip of `wallbounce hardware` over UDP multicast on loopback.

Starts the controller as its own process (`python3 -m wallbounce.cli hardware --scenario ...`), then
publishes robot_state_t at 200 Hz (the disturbance-rejection robot standing at its start, utime
advancing 5 ms a message; at the robot side's real-time priority, as robot-sim) and listens for the
commands in between. Per controller (balance, and the
bi-level MPC stack with `--bilevel`, its MPCs on the wall clock as diagrams/hardware.yaml says):
round-trip latency from publishing a state to receiving the command answering it (median, p90, p99),
the share of states answered at all and answered before the next state went out, and for the
bi-level stack the plan ages per MPC from its controller_status_t (10 Hz). Prints and writes
docs/benchmarks/lcm.json; scripts/bench_realtime.py runs the robot side in real time instead.
Usage: python3 scripts/bench_lcm.py [--messages 1000] [--rate 200] [--bilevel] [--output FILE]
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# This tree's wallbounce, as for the controller process it starts (cwd=ROOT), whatever is installed.
sys.path[:0] = [str(ROOT / "scripts"), str(ROOT)]
from bench_common import age_line, plan_age_summary, summarize, write_results  # noqa: E402


def measure(controller: str, messages: int, rate: float, url: str) -> dict:
    
    from wallbounce.hardware.messages import LcmBus, LcmConnection
    from wallbounce.hardware.robot_sim import RobotSimulation
    from wallbounce.hardware.scheduling import DEFAULT_REAL_TIME_PRIORITY, real_time_priority
    from wallbounce.lcmtypes import command_t, controller_status_t
    from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario

    source = DIAGRAMS_DIR / "disturbance_rejection.yaml"
    scenario = load_scenario(source)
    # The shipped file has its latencies (unused with the MPCs on the wall clock); a key given twice fails.
    text = source.read_text().replace(f"controller: {scenario.controller}", f"controller: {controller}") + \
        "visualization: {meshcat: false}\n"
    bus = LcmBus(url=url)
    state = RobotSimulation(scenario).state_message()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.yaml"
        path.write_text(text)
        child = subprocess.Popen([sys.executable, "-m", "wallbounce.cli", "hardware", "--scenario", str(path),
                                  "--lcm-url", url, "--state-timeout", "5"], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            lcm = LcmConnection(url)
            sent, answered, in_time, trips = {}, set(), 0, []
            heard = []  # controller_status_t: the plan ages
            lcm.subscribe(bus.status_channel, lambda data: heard.append(controller_status_t.decode(data)))

            def on_command(data):
                now = time.perf_counter()
                msg = command_t.decode(data)
                if msg.mode != command_t.MODE_SAFE and msg.state_utime in sent and msg.state_utime not in answered:
                    answered.add(msg.state_utime)
                    trips.append(1e3 * (now - sent[msg.state_utime]))

            lcm.subscribe(bus.command_channel, on_command)
            deadline = time.perf_counter() + 180
            while not heard and time.perf_counter() < deadline and child.poll() is None:
                lcm.handle(0.05)
            if not heard:
                raise RuntimeError("the controller did not come up within 180 s")
            # A first state starts the session (the contact-implicit MPC's first solve iterates to
            # convergence); its answer is not timed.
            period = 1.0 / rate
            state.utime = 0
            sent[0] = time.perf_counter()
            lcm.publish(bus.state_channel, state.encode())
            while 0 not in answered and time.perf_counter() < deadline:
                lcm.handle(0.05)
            answered.clear()
            trips.clear()
            tick = time.perf_counter()
            # The robot's side at the robot's priority, as robot-sim runs (hardware.scheduling).
            with real_time_priority(DEFAULT_REAL_TIME_PRIORITY, "bench_lcm", lcm.receive_threads()):
                for k in range(1, messages + 1):
                    state.utime = int(k * period * 1e6)
                    sent[state.utime] = time.perf_counter()
                    lcm.publish(bus.state_channel, state.encode())
                    tick += period
                    while (remaining := tick - time.perf_counter()) > 0:
                        lcm.handle(remaining)
                    in_time += state.utime in answered
            end = time.perf_counter() + 1.0
            while time.perf_counter() < end:  # late answers still count as answered
                lcm.handle(0.05)
        finally:
            child.terminate()
            try:
                child.wait(timeout=30)
            except subprocess.TimeoutExpired:
                child.kill()
    return {"messages": messages, "rate_hz": rate, "round_trip_ms": summarize(trips) if trips else None,
            "answered_share": len(answered) / messages, "answered_in_time_share": in_time / messages,
            **(plan_age_summary(heard) if controller == "bilevel" else {})}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--messages", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--bilevel", action="store_true", help="also measure the bi-level controller")
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    url = f"udpm://239.255.76.67:{7700 + os.getpid() % 200}?ttl=0"
    load = os.getloadavg()[0]  # the machine is shared: latency tails depend on what else runs
    results = {}
    for controller in ["balance"] + (["bilevel"] if args.bilevel else []):
        row = measure(controller, args.messages, args.rate, url)
        results[controller] = row
        trip = row["round_trip_ms"] or {"median": float("nan"), "p99": float("nan")}
        print(f"{controller}: round trip {trip['median']:.2f} ms median, p99 {trip['p99']:.2f} ms; answered "
              f"{100 * row['answered_share']:.1f} % ({100 * row['answered_in_time_share']:.1f} % before the next "
              f"state) of {row['messages']} at {row['rate_hz']:g} Hz" + (f"; {age_line(row)}" if "plan_age_ms" in row else ""),
              flush=True)
    path = write_results("lcm", {"transport": "udpm loopback, ttl=0", "state": "standing at the start",
                                 "load_average_1min": load, "results": results}, args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
