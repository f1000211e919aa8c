"""Sweep files: a base scenario plus distributions over what varies, and the sampling of one trial.

A sweep file (wallbounce/diagrams/sweeps/*.yaml) is loaded into `SweepSpec` by `wallbounce.sim.schema`, as
scenario files are (each bound stated beside its field, the range a varied parameter may take beside
its `Vary` field), so a bad key or value fails with `FILE: KEY: REASON` before any trial runs.
Trial i draws every varied parameter from its own generator,
`numpy.random.default_rng([seed, d, crc32(parameter name)])` with d = i (d = i // 2 in a paired
sweep): a trial's inputs depend only on the seed, its draw index and that parameter's distribution,
not on the executor, the order trials run in, or which other parameters vary. A paired sweep runs
each draw twice: trial 2k with arm contacts, trial 2k + 1 without (ball drive only), both with every
varied parameter (and the estimate-noise seed) of draw k; their rows carry `pair: k`.
"""


import dataclasses
import hashlib
import typing
import zlib
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from wallbounce.model.bounds import bounded, non_negative, positive
from wallbounce.sim.scenario import (
    MAX_DURATION,
    PATH_NAME,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
)
from wallbounce.sim.schema import parse_typed, read_input

KINDS = ("value", "uniform", "normal", "choice", "cycle")
# A normal distribution's draws must stay inside its parameter's range within this many std.
NORMAL_SPAN = 6.0


class SweepError(ScenarioError):
    """A sweep file that cannot be used; the message reads `FILE: KEY: REASON`."""


@dataclasses.dataclass
class Distribution:
    """Exactly one of: `value` (fixed); `uniform: [low, high]`; `normal: [mean, std]`; `choice: [...]`
    (each equally likely); `cycle: [...]` (trial i takes entry i % n: balanced, not random)."""

    value: typing.Optional[float] = None
    uniform: list[float] = dataclasses.field(default_factory=list)
    normal: list[float] = dataclasses.field(default_factory=list)
    choice: list[float] = dataclasses.field(default_factory=list)
    cycle: list[float] = dataclasses.field(default_factory=list)

    def kind(self) -> str:
        (kind,) = self._kinds()
        return kind

    def _kinds(self) -> list[str]:
        return [k for k in KINDS if (self.value is not None if k == "value" else bool(getattr(self, k)))]

    def problems(self):
        kinds = self._kinds()
        if len(kinds) != 1:
            yield "", f"needs exactly one of {', '.join(KINDS)}; got {kinds or 'none'}"
            return
        kind = kinds[0]
        numbers = getattr(self, kind)
        if kind in ("uniform", "normal") and len(numbers) != 2:
            yield kind, f"needs 2 numbers, got {len(numbers)}"
        elif kind == "uniform" and numbers[0] > numbers[1]:
            yield kind, f"needs low <= high, got {numbers}"
        elif kind == "normal" and numbers[1] <= 0:
            yield kind, f"needs a positive std, got {numbers[1]}"

    def bounded_values(self):
        """The numbers its parameter's range must hold: those it can draw (a normal one: mean +- 6 std)."""
        if list(self.problems()):
            return
        kind = self.kind()
        if kind == "value":
            yield kind, self.value, ""
        elif kind == "normal":
            mean, std = self.normal
            yield kind, mean - NORMAL_SPAN * std, f"mean - {NORMAL_SPAN:g} std"
            yield kind, mean + NORMAL_SPAN * std, f"mean + {NORMAL_SPAN:g} std"
        else:
            for x in getattr(self, kind):
                yield kind, x, ""

    def sample(self, rng: np.random.Generator, trial: int) -> float:
        kind = self.kind()
        if kind == "value":
            return float(self.value)
        if kind == "uniform":
            return float(rng.uniform(*self.uniform))
        if kind == "normal":
            return float(rng.normal(*self.normal))
        if kind == "choice":
            return float(self.choice[rng.integers(len(self.choice))])
        return float(self.cycle[trial % len(self.cycle)])


@dataclasses.dataclass
class Vary:
    """What varies from trial to trial; an absent entry keeps the base scenario's value.

    Pushes act on the base scenario's first push, walls on its first wall. `wall_distance` is from the
    robot's start (ball centre) to the wall's near face, m, the wall moved along its normal;
    `wall_angle_deg` then turns the wall about the robot's start (distance kept), so a push along the
    same direction meets it obliquely. `body_*` set the plant's `PlantError` (the controllers keep
    the model file: model mismatch); `estimate_*_noise` the `EstimateNoise` standard deviations.
    `initial_speed` scales the base's (non-zero) initial velocity to this speed, its direction kept;
    `planner_speed` is the reference planner's commanded speed. `obstacle_*` place the base's first
    obstacle on the straight line from the robot's start to its goal, turned to face along it: its
    near face `obstacle_distance` m ahead of where the planner's speed profile (from rest, along the
    line) puts the robot at `obstacle_appear_time` (when it appears), so distance over speed is the
    time the robot has; its centre `obstacle_lateral` m to the line's left; `obstacle_length`
    (along) by `obstacle_width` (across).
    `other_wall_distance` moves the base's second wall as `wall_distance` moves the first (a corridor).
    `robot_yaw_deg` is added to the robot's initial and goal yaw. `scene_yaw_deg`, applied after every
    other parameter, turns the whole scene about the robot's start: walls, obstacles, goal, initial
    velocity and yaw, and the pushes' directions, so a trial differs from its base only by where
    "world x" points. `arm_contacts`: trial i uses entry i % n (a paired sweep sets it itself). Each
    field's bound is the range its parameter may take: every number its distribution can draw must
    lie inside.
    """

    push_magnitude: typing.Optional[Distribution] = non_negative(None)  # N
    push_direction_deg: typing.Optional[Distribution] = None
    push_start: typing.Optional[Distribution] = non_negative(None)  # s
    push_duration: typing.Optional[Distribution] = positive(None)  # s
    wall_distance: typing.Optional[Distribution] = positive(None)  # m
    wall_angle_deg: typing.Optional[Distribution] = bounded(None, low=-90.0, high=90.0)
    contact_f_max: typing.Optional[Distribution] = positive(None)  # N
    contact_alpha: typing.Optional[Distribution] = positive(None)  # 1/m
    contact_beta: typing.Optional[Distribution] = non_negative(None)  # m
    contact_mu: typing.Optional[Distribution] = positive(None)
    body_mass_offset: typing.Optional[Distribution] = bounded(None, low=-0.9)  # fraction of the body's mass
    body_com_offset_x: typing.Optional[Distribution] = None  # m, body frame
    body_com_offset_y: typing.Optional[Distribution] = None
    body_com_offset_z: typing.Optional[Distribution] = None
    estimate_position_noise: typing.Optional[Distribution] = non_negative(None)  # std, m or rad
    estimate_velocity_noise: typing.Optional[Distribution] = non_negative(None)  # std, m/s or rad/s
    initial_speed: typing.Optional[Distribution] = non_negative(None)  # m/s
    planner_speed: typing.Optional[Distribution] = positive(None)  # m/s
    obstacle_appear_time: typing.Optional[Distribution] = non_negative(None)  # s
    obstacle_distance: typing.Optional[Distribution] = positive(None)  # m
    obstacle_lateral: typing.Optional[Distribution] = None  # m
    obstacle_length: typing.Optional[Distribution] = positive(None)  # m
    obstacle_width: typing.Optional[Distribution] = positive(None)  # m
    other_wall_distance: typing.Optional[Distribution] = positive(None)  # m
    robot_yaw_deg: typing.Optional[Distribution] = None
    scene_yaw_deg: typing.Optional[Distribution] = None
    arm_contacts: list[bool] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Overrides:
    """Base-scenario values every trial replaces: the controller ("balance" or "bilevel"), the simulated
    duration (s), and a fixed plan latency (s) for both MPCs. A bi-level sweep needs a fixed latency:
    a latency measured from solve times would make trials depend on the machine."""

    controller: typing.Optional[str] = bounded(None, choices=("balance", "bilevel"))
    duration: typing.Optional[float] = positive(None, high=MAX_DURATION, note="a resource limit")
    latency: typing.Optional[float] = non_negative(None, note="a fixed delay, s")


@dataclasses.dataclass
class SuccessCriteria:
    """A trial succeeds when the robot never leans past `max_lean_deg` (it fell) and neither ball nor
    column penetrates a wall or obstacle by more than `max_wall_penetration` m (it hit the wall; 0: any
    touch fails; with the default point contact a body slamming a wall sinks in only mm). It is
    flagged `not_returned` (not a failure) when `return_delay` s after the last push ends its ball is
    more than `return_radius` m from the goal (its start, for a standing scenario)."""

    max_lean_deg: float = non_negative(20.0)
    max_wall_penetration: float = non_negative(0.01)
    return_radius: float = non_negative(0.10)
    return_delay: float = non_negative(3.0)


MAX_TRIALS = 100_000


@dataclasses.dataclass
class SweepSpec:
    """A sweep: `scenario` (the base scenario file, relative to the sweep file), `trials`, `seed`,
    `overrides`, `vary`, `success`, and `trial_timeout` (s of wall time one trial may take before the
    sweep gives up waiting; it stops, and a rerun resumes). `paired`: trials 2k and 2k + 1 are one draw
    with and without arm contacts (see the module doc); `trials` then counts both, and is even."""

    name: str = bounded("sweep", pattern=PATH_NAME, note="it names the sweep's output folder")
    description: str = ""
    scenario: str = bounded("", pattern=r".+\.ya?ml", note="the base scenario file")
    trials: int = bounded(1, low=1, high=MAX_TRIALS, note="a resource limit")
    seed: int = bounded(0, low=0, high=2**63 - 1)
    overrides: Overrides = dataclasses.field(default_factory=Overrides)
    vary: Vary = dataclasses.field(default_factory=Vary)
    success: SuccessCriteria = dataclasses.field(default_factory=SuccessCriteria)
    trial_timeout: float = positive(1800.0, high=86400.0, note="at most a day")
    paired: bool = False

    def problems(self):
        if self.paired and self.vary.arm_contacts:
            yield "vary.arm_contacts", "a paired sweep runs every draw with and without arm contacts itself; leave it out"
        if self.paired and self.trials % 2:
            yield "trials", f"a paired sweep runs two trials a draw: needs an even count, got {self.trials}"


@dataclasses.dataclass
class Sweep:
    """A loaded sweep: its spec, the base scenario (overrides applied) as YAML text, and where from."""

    spec: SweepSpec
    base_yaml: str
    source: str

    def base_scenario(self) -> Scenario:
        return parse_scenario(self.base_yaml, source=self.source)

    def parameters(self, trial: int) -> dict:
        """Trial `trial`'s sampled inputs, by parameter name (only the varied ones)."""
        return sample_parameters(self.spec, trial)

    def fingerprint(self) -> str:
        """A hash of everything that decides the trials' inputs and outcomes (spec and base scenario):
        a result table only resumes the sweep it was started with. Not the trial count (trial i does
        not depend on it: a sweep can be extended), nor the timeout or description."""
        decisive = dataclasses.replace(self.spec, trials=1, trial_timeout=1.0, description="")
        spec = yaml_dump_typed(decisive, schema=SweepSpec)
        return hashlib.sha256((spec + "\n---\n" + self.base_yaml).encode()).hexdigest()[:16]


def sample_parameters(spec: SweepSpec, trial: int) -> dict:
    """Trial `trial`'s varied inputs: each parameter from its own generator (see the module doc)."""
    draw = trial // 2 if spec.paired else trial
    params = {}
    for field in dataclasses.fields(Vary):
        name = field.name
        distribution = getattr(spec.vary, name)
        if name == "arm_contacts":
            if distribution:
                params[name] = bool(distribution[trial % len(distribution)])
        elif distribution is not None:
            params[name] = distribution.sample(_rng(spec.seed, draw, name), draw)
    if params.get("estimate_position_noise") or params.get("estimate_velocity_noise"):
        params["estimate_noise_seed"] = int(_rng(spec.seed, draw, "estimate_noise_seed").integers(2**31))
    if spec.paired:
        params.update(pair=draw, arm_contacts=trial % 2 == 0)
    return params


def _rng(seed: int, trial: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, trial, zlib.crc32(name.encode())])


def load_sweep(path: str | Path) -> Sweep:
    """Reads and validates a sweep file and its base scenario. Raises SweepError (or the base
    scenario's ScenarioError) naming the key; nothing is simulated."""
    path = Path(path)
    return parse_sweep(read_input(path, SweepError), source=str(path), directory=path.parent)


def parse_sweep(text: str, source: str = "<string>", directory: Path = Path(".")) -> Sweep:
    """As load_sweep, for YAML text; the base scenario's path is relative to `directory`."""
    spec = parse_typed(text, SweepSpec, source, SweepError)
    base_path = Path(directory) / spec.scenario
    if not base_path.is_file():
        raise SweepError(source, "scenario", f"no scenario file at {base_path}")
    base = load_scenario(base_path)
    _apply_overrides(base, spec.overrides)
    _check_against_base(spec, base, source)
    return Sweep(spec, yaml_dump_typed(base, schema=Scenario), str(base_path))


def _apply_overrides(base: Scenario, overrides: Overrides) -> None:
    if overrides.controller is not None:
        base.controller = overrides.controller
    if overrides.duration is not None:
        base.duration = overrides.duration
    if overrides.latency is not None:
        base.latency.contact_implicit = base.latency.hybrid = overrides.latency
    # Trials never draw: Meshcat would only cost time (and a port per process).
    base.visualization.meshcat = base.visualization.record_html = False


def _check_against_base(spec: SweepSpec, base: Scenario, source: str) -> None:
    def varied(prefix):
        return [f.name for f in dataclasses.fields(Vary)
                if f.name.startswith(prefix) and getattr(spec.vary, f.name) is not None]

    if varied("push_") and not base.pushes:
        raise SweepError(source, f"vary.{varied('push_')[0]}", "the base scenario has no push to vary")
    if varied("wall_") and not base.walls:
        raise SweepError(source, f"vary.{varied('wall_')[0]}", "the base scenario has no wall to move")
    if varied("other_wall_") and len(base.walls) < 2:
        raise SweepError(source, "vary.other_wall_distance", "the base scenario has no second wall to move")
    if varied("obstacle_") and not base.obstacles:
        raise SweepError(source, f"vary.{varied('obstacle_')[0]}", "the base scenario has no obstacle to move")
    placed = [name for name in varied("obstacle_") if name != "obstacle_appear_time"]
    if placed and not base.goal.position:
        raise SweepError(source, f"vary.{placed[0]}",
                         "obstacles are placed along the start-to-goal line; the base scenario has no goal position")
    if varied("initial_speed") and not np.any(base.initial.velocity):
        raise SweepError(source, "vary.initial_speed", "the base scenario's initial velocity is zero: no direction to keep")
    if spec.paired and base.controller == "balance":
        raise SweepError(source, "paired", "the balance controller makes no contact plans: pairing with and "
                         "without arm contacts compares a controller with itself")
    if base.controller == "bilevel" and min(base.latency.contact_implicit, base.latency.hybrid) < 0:
        raise SweepError(source, "overrides.latency",
                         "the bi-level base scenario uses measured solve-time latency, which makes trials "
                         "depend on the machine; set a fixed latency (s)")

