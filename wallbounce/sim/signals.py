"""A run's signals: what the robot and its controllers did, one row per sample, in one file.

`wallbounce run` writes them as `signals.npz` (numpy's zip of arrays: `numpy.load(path)` or `load_signals`).
A run samples every SAMPLE_PERIOD (5 ms) of simulated time and at t = 0; n samples, arms ordered
(left, right), m MPCs (none, one or two), SI units, vectors in the world frame:

  time                  (n,)        simulated time, s
  base_position         (n, 5)      ball centre x, y (m); body yaw, pitch, roll (rad, ZYX angles)
  base_velocity         (n, 5)      their rates: m/s, rad/s
  lean                  (n,)        angle between the body's z axis and the vertical, rad
  push_force            (n, 3)      the disturbance pushing the body, N
  hand_position         (n, 2, 3)   the end-effector spheres' centres, m
  commanded_hand_force  (n, 2, 3)   the force the followed plan asks each hand to push on a wall with, N
                                    (zeros without a plan: the balance controller)
  hand_contact_force    (n, 2, 3)   the plant's contact force on each hand (sum over its contacts), N
  contact_mode          (n, 2)      the contact schedule's mode of each arm at the sample (true: in
                                    contact); false without a schedule
  wall_distance         (n, 3)      signed distance of the ball's and the hands' centres to the walls, m;
                                    inf without walls
  max_contact_force     (n,)        the largest point-contact force of any pair at the sample, N (0: none)
  max_force_pair        (n,)        int: that pair's index in `contact_pairs`, -1 with no contact
  max_penetration       (n,)        the deepest point-contact penetration of any pair at the sample, m
  deepest_pair          (n,)        int: that pair's index in `contact_pairs`, -1 with no contact
  contact_pairs         (k,)        str: the geometry pairs in contact at some sample, "A|B" (names sorted)
  mpc_names             (m,)        str: "contact_implicit_mpc", "hybrid_mpc"
  mpc_ticks             (n, m)      int: ticks the MPC has solved so far (a tick solving in a worker
                                    process counts once solved; the last sample holds them all)
  mpc_failures          (n, m)      int: failed solves so far (the previous plan kept)
  mpc_rejected          (n, m)      int: ticks whose inputs were rejected so far
  mpc_relaxed           (n, m)      int: ticks solved with relaxed rows so far (an elastic solve)
  mpc_max_relaxation    (n, m)      the largest relaxation of those ticks' rows so far (m/s or m)
  mpc_solve_time        (n, m)      the newest tick's solve time, s (0 before the first tick)
  mpc_total_solve_time  (n, m)      all ticks' solve time so far, s

A contact force is read at the sample only: an impact, a spike of one plant step between two
samples, is caught or missed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

SIGNALS_FILE = "signals.npz"
# How often a run samples the robot (s of simulated time).
SAMPLE_PERIOD = 0.005
# The per-sample arrays, in the order the docstring lists them.
SAMPLED = ("time", "base_position", "base_velocity", "lean", "push_force", "hand_position",
           "commanded_hand_force", "hand_contact_force", "contact_mode", "wall_distance",
           "max_contact_force", "max_force_pair", "max_penetration", "deepest_pair",
           "mpc_ticks", "mpc_failures", "mpc_rejected", "mpc_relaxed", "mpc_max_relaxation",
           "mpc_solve_time", "mpc_total_solve_time")
_INTEGER = {"max_force_pair", "deepest_pair", "mpc_ticks", "mpc_failures", "mpc_rejected", "mpc_relaxed"}


def lean_angle(pitch: float, roll: float) -> float:
    """Angle (rad) between the body's z axis and the vertical, for ZYX pitch and roll."""
    return math.acos(max(-1.0, min(1.0, math.cos(pitch) * math.cos(roll))))


class SignalRecorder:
    """Collects a run's samples (`append`, one call a sample) and hands them out as the arrays above."""

    def __init__(self, mpc_names):
        self.mpc_names = list(mpc_names)
        self._rows: dict[str, list] = {name: [] for name in SAMPLED}
        self._pairs: dict[str, int] = {}

    def pair_index(self, name_a: str, name_b: str) -> int:
        """The index of the geometry pair (A, B) in `contact_pairs` (order of the names irrelevant)."""
        key = "|".join(sorted((name_a, name_b)))
        return self._pairs.setdefault(key, len(self._pairs))

    def append(self, **row) -> None:
        """One sample: every name in SAMPLED, each a value of the documented shape without the first axis."""
        for name in SAMPLED:
            self._rows[name].append(row[name])

    def __len__(self) -> int:
        return len(self._rows["time"])

    def arrays(self) -> dict[str, np.ndarray]:
        """The samples so far as the file's arrays (copies)."""
        out = {}
        for name in SAMPLED:
            dtype = np.int64 if name in _INTEGER else (bool if name == "contact_mode" else float)
            out[name] = np.array(self._rows[name], dtype=dtype)
        out["contact_pairs"] = np.array(list(self._pairs), dtype=str)
        out["mpc_names"] = np.array(self.mpc_names, dtype=str)
        return out


def save_signals(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Writes `arrays` (SignalRecorder.arrays) to `path`, compressed."""
    np.savez_compressed(path, **arrays)


def load_signals(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a signals file, or of a run directory's `signals.npz`. Raises FileNotFoundError
    naming the file when it is missing (a run of an older version, or not a run directory)."""
    path = Path(path)
    if path.is_dir():
        path = path / SIGNALS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such signals file (written by `wallbounce run`)")
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}
