"""The bi-level controller and the robot on the robot's clock: two processes over UDP multicast on loopback.

Runs `wallbounce hardware` (the disturbance-rejection scenario's bi-level controller, its MPCs on the
wall clock: diagrams/hardware.yaml's real_time) and `wallbounce robot-sim` in real time (no lockstep:
the robot steps at 200 Hz whatever the controller does, and a command answering a state older than
20 ms is stale: onboard control), listening to controller_status_t at 50 Hz here; then the same with
a process burning one of the two cores beside them (`taskset -c 0`). Per run: states answered within
one period, plant steps on remote commands, whether it fell, the end state against the deterministic
in-process run (the same robot and controller with fixed 20 ms latencies, run_in_one_process), and
plan ages per MPC (median, p99 of the status samples) with the degradations. The Must-hold of issue
18: at least 99 % answered and on remote commands, no fall, within 5 cm and 2 degrees; with the
burner at least 95 % answered, no fall. Writes docs/benchmarks/realtime.json.
Usage: python3 scripts/bench_realtime.py [--no-burn] [--output FILE]
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "scripts"), str(ROOT)]
from bench_common import age_line, plan_age_summary, write_results  # noqa: E402

STATUS_RATE = 50.0  # Hz: enough samples of the plan ages over a 4 s run


def scenario_text() -> str:
    from wallbounce.sim.scenario import DIAGRAMS_DIR

    return (DIAGRAMS_DIR / "disturbance_rejection.yaml").read_text() + "visualization: {meshcat: false}\n"


def reference_pose(path: Path) -> list[float]:
    """The in-process run's end pose (x, y, yaw deg, lean deg): fixed latencies, every state answered."""
    from wallbounce.hardware.config import HardwareConfig
    from wallbounce.hardware.robot_sim import run_in_one_process
    from wallbounce.sim.scenario import load_scenario

    scenario = load_scenario(path)
    x, y, yaw, lean = run_in_one_process(scenario, HardwareConfig(real_time=False), scenario).pose()
    return [float(x), float(y), math.degrees(yaw), math.degrees(lean)]


def wait_for_line(child: subprocess.Popen, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = child.stdout.readline()
        if not line:
            raise RuntimeError(f"the controller exited ({child.poll()}) before printing '{text}'")
        if text in line:
            return
    raise RuntimeError(f"no '{text}' from the controller within {timeout} s")


def two_process_run(scenario_path: Path, directory: Path, url: str, burn: bool) -> dict:
    from wallbounce.hardware.messages import LcmBus, LcmConnection
    from wallbounce.lcmtypes import controller_status_t

    config = directory / "hardware.yaml"
    config.write_text(f"scenario: {scenario_path}\nlcm: {{url: '{url}'}}\nstatus_rate: {STATUS_RATE}\n")
    summary_path = directory / "robot.json"
    children = []
    statuses = []
    lcm = LcmConnection(url)
    lcm.subscribe(LcmBus().status_channel, lambda data: statuses.append(controller_status_t.decode(data)))
    load_before = os.getloadavg()[0]
    try:
        if burn:
            children.append(subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"]))
        controller = subprocess.Popen([sys.executable, "-m", "wallbounce.cli", "hardware", str(config)], cwd=ROOT,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        children.append(controller)
        wait_for_line(controller, "hardware: controller", 600)  # printed once its MPC workers are up
        robot = subprocess.Popen([sys.executable, "-m", "wallbounce.cli", "robot-sim", str(scenario_path),
                                  "--lcm-url", url, "--summary", str(summary_path)], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        children.append(robot)
        while robot.poll() is None:
            lcm.handle(0.05)
        if robot.returncode not in (0, 1):  # 1: it fell, which the summary says
            raise RuntimeError(f"robot-sim failed with code {robot.returncode}")
    finally:
        for child in children:
            if child.poll() is None:
                child.terminate()
        for child in children:
            try:
                child.wait(timeout=30)
            except subprocess.TimeoutExpired:
                child.kill()
    run = json.loads(summary_path.read_text())
    published = run["states_published"]
    return {"burner_on_one_core": burn, "load_average_1min_before": load_before,
            "load_average_1min_after": os.getloadavg()[0], "states_published": published,
            "answered_in_time_share": run["answered_in_time"] / published,
            "answered_share": run["answered"] / published,
            "remote_command_share": run["commands_applied"] / published, "fell": run["fell"],
            "final_pose": run["final_pose"], "round_trip_ms": run["round_trip_ms"], "overruns": run["overruns"],
            **plan_age_summary(statuses)}


def compare(row: dict, reference: list[float]) -> dict:
    x, y, yaw, lean = row["final_pose"]
    return {"position_error_m": math.hypot(x - reference[0], y - reference[1]),
            "yaw_error_deg": abs(yaw - reference[2]), "lean_error_deg": abs(lean - reference[3])}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--no-burn", action="store_true", help="skip the run with a core burnt")
    parser.add_argument("--output", type=Path)
    args = parser.parse_args()
    url = f"udpm://239.255.76.67:{7900 + os.getpid() % 200}?ttl=0"
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        scenario_path = directory / "scenario.yaml"
        scenario_path.write_text(scenario_text())
        reference = reference_pose(scenario_path)
        print(f"in-process reference (fixed 20 ms latencies): final pose {reference}", flush=True)
        for burn in [False] + ([] if args.no_burn else [True]):
            row = two_process_run(scenario_path, directory, url, burn)
            row.update(compare(row, reference))
            label = "burner" if burn else "quiet"
            results[label] = row
            print(f"{label}: answered in time {100 * row['answered_in_time_share']:.1f} %, on remote commands "
                  f"{100 * row['remote_command_share']:.1f} %, fell {row['fell']}, end state "
                  f"{100 * row['position_error_m']:.1f} cm / {row['yaw_error_deg']:.2f} deg yaw / "
                  f"{row['lean_error_deg']:.2f} deg lean from the reference; round trip "
                  f"{row['round_trip_ms'].get('median', float('nan')):.2f} ms median, p99 "
                  f"{row['round_trip_ms'].get('p99', float('nan')):.2f}, {row['overruns']} robot overruns; {age_line(row)} "
                  f"(load {row['load_average_1min_before']:.1f})", flush=True)
    path = write_results("realtime", {"transport": "udpm loopback, ttl=0", "scenario": "disturbance_rejection",
                                      "robot": "robot-sim in real time at 200 Hz, command timeout 20 ms",
                                      "controller": "wallbounce hardware, bi-level, MPCs on the wall clock",
                                      "reference_final_pose": reference, "results": results}, args.output)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
