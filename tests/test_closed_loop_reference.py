"""The closed loop's behaviour is pinned: a 2 s bi-level run of the default scenario ends in the plant
state recorded in `tests/data/default_scenario_2s_state.json`, to ATOL. A change meant to keep behaviour (a
restructuring, a kernel giving the same floating-point results) keeps this test green; a change meant
to alter behaviour re-records the file (`python3 tests/test_closed_loop_reference.py --record`) and
says why in its commit.

Why ATOL is 1e-6 (m, rad, m/s, rad/s) and not bitwise: the same code on two machines of this project's
kind ended 2.7e-7 apart (OpenBLAS picks its kernels by CPU and numba compiles for the host CPU, and
their roundings differ), so a tighter bound fails on a fresh machine with nothing changed. On one
machine the run is still bitwise repeatable (the worker processes give the same state as inline)."""

import json
import sys
from pathlib import Path

import numpy as np

from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario
from wallbounce.sim.simulation import ScenarioRun

REFERENCE = Path(__file__).parent / "data" / "default_scenario_2s_state.json"
DURATION = 2.0
ATOL = 1e-6  # see the module docstring


def final_state() -> tuple[float, np.ndarray]:
    """(time, [q; v] of the whole plant) after DURATION s of the default scenario, every MPC tick solved
    in this process (the worker processes give the same state bit for bit; inline is cheaper here)."""
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.duration = DURATION
    scenario.visualization.meshcat = False
    scenario.latency.worker_processes = False
    run = ScenarioRun(scenario)
    run.run()
    return run.context.get_time(), run.plant.GetPositionsAndVelocities(run.plant_context)


def test_default_scenario_ends_in_the_recorded_state():
    recorded = json.loads(REFERENCE.read_text())
    time, state = final_state()
    assert time == recorded["time"]
    np.testing.assert_allclose(state, recorded["state"], rtol=0.0, atol=ATOL)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit(f"usage: python3 {sys.argv[0]} --record")
    time, state = final_state()
    REFERENCE.write_text(json.dumps({"time": time, "state": [float(v) for v in state]}, indent=1) + "\n")
    print(f"recorded the state at t = {time} s in {REFERENCE}")
