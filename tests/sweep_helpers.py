"""Shared by the sweep tests: sweep files written next to a test, and trial functions for workers."""

import os
import textwrap
import time
from pathlib import Path

from wallbounce.sim.scenario import DIAGRAMS_DIR

BASE = DIAGRAMS_DIR / "disturbance_rejection.yaml"

# Short balance-controller trials of the disturbance scenario (about 0.5 s of wall time each) that
# exercise a push, the wall, the plant error, the estimate noise and both arm_contacts settings.
SHORT_SWEEP = f"""\
name: short
scenario: {BASE}
trials: 4
seed: 11
overrides: {{controller: balance, duration: 1.0}}
vary:
  push_magnitude: {{uniform: [20.0, 200.0]}}
  push_start: {{uniform: [0.1, 0.3]}}
  wall_distance: {{uniform: [0.4, 0.6]}}
  body_mass_offset: {{normal: [0.0, 0.03]}}
  body_com_offset_x: {{uniform: [-0.01, 0.01]}}
  estimate_position_noise: {{value: 0.001}}
  estimate_velocity_noise: {{value: 0.01}}
  arm_contacts: [true, false]
success: {{return_delay: 0.5}}
trial_timeout: 120
"""


def write_sweep(directory: Path, text: str, name: str = "sweep.yaml") -> Path:
    path = Path(directory) / name
    path.write_text(textwrap.dedent(text))
    return path


def sleeping_trial(task):
    """A trial that never finishes in a test's patience (for the timeout test)."""
    time.sleep(600)


def announced_sleeping_trial(task):
    """A sleeping trial that first leaves a file named by its process id in $WALLBOUNCE_TEST_MARKS."""
    (Path(os.environ["WALLBOUNCE_TEST_MARKS"]) / str(os.getpid())).touch()
    time.sleep(600)


def scripted_obstacle_trial(task):
    """An obstacle-family row without simulating: arm contacts always get by; the ball drive alone hits
    the box when it appears less than 0.6 m ahead (for the success-region figure's test)."""
    arms = task.params["arm_contacts"]
    success = arms or task.params["obstacle_distance"] > 0.6
    return {"trial": task.trial, "params": task.params, "success": success, "failure": None if success else "hit_wall",
            "max_lean_deg": 4.0, "max_commanded_hand_force": 40.0 + task.params["pair"] if arms else 0.0,
            "max_body_penetration": 0.0 if success else 0.02, "traceback": None,
            "run": {"started_at": 0.0, "finished_at": 1.0, "wall_time": 1.0}}
