"""What a run did, computed from its signals (wallbounce.sim.signals), and when it counts as failed.

`summarize` turns a run's signal arrays into a RunSummary; `write_summary` writes it as
`summary.json`, strict JSON: a number that is not finite (a distance to walls that do not exist, a
blown-up simulation) is written as null, never as the bare `Infinity` or `NaN` that strict parsers
reject.

A run fails when the robot falls (leans beyond FALL_LEAN) or when a contact is physically impossible
(`impossible_contact`): deeper than PENETRATION_LIMIT or stronger than CONTACT_FORCE_LIMIT, the
bounds and their reasons below. Such a run shows what the contact model does with geometry inside
geometry, not what the robot would live through, so it is never counted as a survival.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

FALL_LEAN = math.radians(20.0)

# 20 kN: about 90 times the robot's weight (22.3 kg, 219 N). The heaviest part, the 17.5 kg column,
# meeting a wall at 1 m/s carries 8.8 J; stopped within 1 mm, about the least a real cover and wall
# give, it sees 8.8 kN. A larger force is the stiff point contact answering an overlap; a real
# structure of tube and covers would have broken before bearing it.
CONTACT_FORCE_LIMIT = 20e3  # N
# 2 cm: two thirds of the hands' 3 cm radius. Real surfaces yield millimetres, and so does the point
# contact under any force the robot can make; this deep is one body inside another.
PENETRATION_LIMIT = 0.02  # m


@dataclasses.dataclass
class RunSummary:
    """What a run did, in SI units and degrees; written as summary.json (null for a non-finite value)."""

    scenario: str
    duration: float
    final_position: list[float]
    final_yaw_deg: float
    final_lean_deg: float
    max_lean_deg: float
    # The plant's largest contact force at the samples, N, and its geometry pair (see signals: an
    # impact between samples is missed).
    max_contact_force: float
    max_contact_force_pair: list[str]
    max_commanded_hand_force: float  # the largest hand force the controller asked of a wall, N
    # Per probe (ball, left and right end effector): the least signed distance to the walls, m;
    # None without walls.
    min_wall_distance: dict[str, float | None]
    wall_time: float
    realtime_factor: float
    fell: bool
    # The first physically impossible contact (see the module's docstring): time (s), pair (geometry
    # names), force (N), penetration (m) and which bound it broke; None when there was none.
    impossible_contact: dict | None = None
    failed: bool = False  # fell, or an impossible contact
    stopped_at: float | None = None  # simulated time at which a fallen robot's run was stopped, s
    # Per MPC of a bi-level controller: ticks, failed solves (previous plan kept), rejected inputs,
    # ticks solved with relaxed rows and their largest relaxation (m/s or m), mean solve time (s).
    mpc: dict[str, dict] = dataclasses.field(default_factory=dict)
    # Every plant step's contacts (sim.contact_monitor; empty without one): the largest force of any
    # step per geometry pair ("A|B"), N; of those on a hand; each hand touch-down (time s, hand,
    # pair, normal_speed m/s: the speed at which it met the wall) and the fastest of them.
    max_step_contact_force: dict[str, float] = dataclasses.field(default_factory=dict)
    max_step_hand_force: float = 0.0
    touch_downs: list[dict] = dataclasses.field(default_factory=list)
    max_touch_down_speed: float = 0.0
    html: str = ""


def first_impossible_contact(signals: dict[str, np.ndarray], contacts=None) -> dict | None:
    """The first contact beyond PENETRATION_LIMIT or CONTACT_FORCE_LIMIT, or None: of the sampled
    signals, and of every plant step when `contacts` (a ContactMonitor made with CONTACT_FORCE_LIMIT
    as its force_limit) is given; an impact of a step or two between samples is caught only there.
    A step's contact carries no penetration (nan)."""
    too_deep = signals["max_penetration"] > PENETRATION_LIMIT
    too_strong = signals["max_contact_force"] > CONTACT_FORCE_LIMIT
    bad = np.flatnonzero(too_deep | too_strong)
    sampled = None
    if len(bad):
        k = int(bad[0])
        pair_index = signals["deepest_pair"][k] if too_deep[k] else signals["max_force_pair"][k]
        bound = (f"penetration above {PENETRATION_LIMIT} m" if too_deep[k] else
                 f"contact force above {CONTACT_FORCE_LIMIT:.0f} N")
        sampled = {"time": float(signals["time"][k]), "pair": _pair(signals, pair_index),
                   "force": float(signals["max_contact_force"][k]),
                   "penetration": float(signals["max_penetration"][k]), "bound": bound}
    step = None if contacts is None else contacts.first_over_limit
    if step is None or (sampled is not None and sampled["time"] <= step["time"]):
        return sampled
    return {"time": float(step["time"]), "pair": step["pair"].split("|"), "force": float(step["force"]),
            "penetration": math.nan, "bound": f"contact force above {CONTACT_FORCE_LIMIT:.0f} N"}


def summarize(scenario, signals: dict[str, np.ndarray], wall_time: float, stopped_at: float | None,
              probe_names, contacts=None) -> RunSummary:
    """The summary of a run of `scenario` from its signal arrays; `probe_names` name wall_distance's
    columns; `contacts`, the run's sim.contact_monitor.ContactMonitor (None: no per-step values)."""
    base = signals["base_position"][-1]
    k = int(np.argmax(signals["max_contact_force"]))
    distances = signals["wall_distance"].min(axis=0)
    fell = bool(signals["lean"].max() > FALL_LEAN)
    impossible = first_impossible_contact(signals, contacts)
    mpc = {}
    for j, name in enumerate(signals["mpc_names"]):
        ticks = int(signals["mpc_ticks"][-1, j])
        mpc[str(name)] = {"ticks": ticks, "failures": int(signals["mpc_failures"][-1, j]),
                          "rejected": int(signals["mpc_rejected"][-1, j]),
                          "relaxed": int(signals["mpc_relaxed"][-1, j]),
                          "max_relaxation": float(signals["mpc_max_relaxation"][-1, j]),
                          "mean_solve_time": float(signals["mpc_total_solve_time"][-1, j]) / max(ticks, 1)}
    return RunSummary(
        scenario=scenario.name, duration=scenario.duration,
        final_position=[float(base[0]), float(base[1])],
        final_yaw_deg=math.degrees(base[2]),
        final_lean_deg=math.degrees(signals["lean"][-1]),
        max_lean_deg=math.degrees(signals["lean"].max()),
        max_contact_force=float(signals["max_contact_force"][k]),
        max_contact_force_pair=_pair(signals, signals["max_force_pair"][k]),
        max_commanded_hand_force=float(np.linalg.norm(signals["commanded_hand_force"], axis=2).max()),
        min_wall_distance={name: _finite(d) for name, d in zip(probe_names, distances)},
        wall_time=wall_time, realtime_factor=(stopped_at or scenario.duration) / wall_time,
        fell=fell, impossible_contact=impossible, failed=fell or impossible is not None,
        stopped_at=stopped_at, mpc=mpc,
        **({} if contacts is None else dict(
            max_step_contact_force=dict(sorted(contacts.max_forces.items())),
            max_step_hand_force=contacts.max_hand_force(), touch_downs=list(contacts.touch_downs),
            max_touch_down_speed=contacts.max_touch_down_speed())))


def write_summary(path: Path, summary: RunSummary) -> None:
    """`summary` as strict JSON at `path`: non-finite numbers as null."""
    Path(path).write_text(json.dumps(_strict(dataclasses.asdict(summary)), indent=2, allow_nan=False))


def _pair(signals, index) -> list[str]:
    return signals["contact_pairs"][index].split("|") if index >= 0 else []


def _finite(value) -> float | None:
    return float(value) if math.isfinite(value) else None


def _strict(value):
    if isinstance(value, dict):
        return {key: _strict(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, float):
        return _finite(value)
    return value
