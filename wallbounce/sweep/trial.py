"""One trial: a base scenario and sampled parameters in, one result row out.

`run_trial` is what every executor runs, in a worker process. It is pure in its inputs: the row,
apart from its `run` section (wall time, solve times, which worker: facts of the machine), is the
same bit for bit wherever and whenever the trial runs. It never raises: an exception (an invalid
sampled scenario, a solver or simulator error) becomes a row with failure "exception: ..." and the
traceback.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import os
import socket
import time
import traceback
import typing

import numpy as np

from wallbounce.sweep.spec import SuccessCriteria

if typing.TYPE_CHECKING:  # the simulation is imported where a trial runs, not where a sweep is planned
    from wallbounce.sim.scenario import Scenario

# Failure reasons of a row, the first to happen; an exception's is "exception: TYPE: MESSAGE". An
# impossible contact is one deeper or stronger than the robot could bear (wallbounce.sim.summary).
FELL, HIT_WALL, IMPOSSIBLE_CONTACT, EXCEPTION = "fell", "hit_wall", "impossible_contact", "exception"
# How often the trial checks the ball's and column's contacts with walls and obstacles (s simulated).
CONTACT_CHECK_PERIOD = 0.005


@dataclasses.dataclass
class TrialTask:
    """What a worker needs for one trial: plain values, so it pickles to any process or machine."""

    trial: int
    base_yaml: str  # the base scenario (sweep overrides applied) as YAML
    source: str  # names the base scenario in errors
    params: dict
    success: SuccessCriteria


def apply_parameters(base, params: dict):
    """A copy of Scenario `base` with the sampled `params` (names of spec.Vary) applied."""
    s = copy.deepcopy(base)
    robot = np.asarray(s.initial.position, float)
    if s.pushes:
        push = s.pushes[0]
        push.magnitude = params.get("push_magnitude", push.magnitude)
        push.direction_deg = params.get("push_direction_deg", push.direction_deg)
        push.start = params.get("push_start", push.start)
        push.duration = params.get("push_duration", push.duration)
    if s.walls:
        wall = s.walls[0]
        if "wall_distance" in params:
            _move_wall(wall, robot, params["wall_distance"])
        if "wall_angle_deg" in params:
            wall.start, wall.end = (_turn(p, robot, params["wall_angle_deg"]) for p in (wall.start, wall.end))
    if len(s.walls) > 1 and "other_wall_distance" in params:
        _move_wall(s.walls[1], robot, params["other_wall_distance"])
    s.planner.speed = params.get("planner_speed", s.planner.speed)
    if s.obstacles:
        _place_obstacle(s, robot, params)
    if "initial_speed" in params:
        velocity = np.asarray(s.initial.velocity, float)
        s.initial.velocity = (params["initial_speed"] * velocity / np.linalg.norm(velocity)).tolist()
    for key in ("f_max", "alpha", "beta", "mu"):
        setattr(s.contact, key, params.get(f"contact_{key}", getattr(s.contact, key)))
    error = s.plant_error
    error.body_mass_offset = params.get("body_mass_offset", error.body_mass_offset)
    error.body_com_offset = [params.get(f"body_com_offset_{axis}", value)
                             for axis, value in zip("xyz", error.body_com_offset)]
    noise = s.estimate_noise
    noise.position_std = params.get("estimate_position_noise", noise.position_std)
    noise.velocity_std = params.get("estimate_velocity_noise", noise.velocity_std)
    noise.seed = params.get("estimate_noise_seed", noise.seed)
    s.arm_contacts = params.get("arm_contacts", s.arm_contacts)
    if "robot_yaw_deg" in params:
        s.initial.yaw_deg += params["robot_yaw_deg"]
        s.goal.yaw_deg += params["robot_yaw_deg"]
    if "scene_yaw_deg" in params:
        _turn_scene(s, robot, params["scene_yaw_deg"])
    return s


def _turn(point, centre: np.ndarray, angle_deg: float) -> list[float]:
    """`point` (x, y) turned by `angle_deg` about `centre`."""
    a = math.radians(angle_deg)
    rotation = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return (centre + rotation @ (np.asarray(point, float) - centre)).tolist()


def _move_wall(wall, robot: np.ndarray, distance: float) -> None:
    """Moves `wall` along its normal so that its near face is `distance` m from `robot`."""
    start, end = np.asarray(wall.start, float), np.asarray(wall.end, float)
    along = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-along[1], along[0]])
    offset = float((start - robot) @ normal)  # robot to centre line, along the normal
    normal, offset = (normal, offset) if offset >= 0 else (-normal, -offset)
    shift = (distance + 0.5 * wall.thickness - offset) * normal
    wall.start, wall.end = (start + shift).tolist(), (end + shift).tolist()


def _place_obstacle(s, robot: np.ndarray, params: dict) -> None:
    """The first obstacle placed on the start-to-goal line (spec.Vary's `obstacle_*`): its near face
    `obstacle_distance` m ahead of where the planner's profile from rest along that line puts the
    robot at the appear time, its centre `obstacle_lateral` m to the line's left."""
    from wallbounce.mpc.reference_planner import time_parametrize

    box = s.obstacles[0]
    box.appear_time = params.get("obstacle_appear_time", box.appear_time)
    box.size = [params.get("obstacle_length", box.size[0]), params.get("obstacle_width", box.size[1]), box.size[2]]
    if not {"obstacle_distance", "obstacle_lateral", "obstacle_length", "obstacle_width"} & params.keys():
        return
    goal = s.goal_position()
    ahead = (goal - robot) / np.linalg.norm(goal - robot)
    left = np.array([-ahead[1], ahead[0]])
    centre = np.asarray(box.center, float)
    if "obstacle_distance" in params:
        times, positions, _ = time_parametrize(np.array([robot, goal]), s.planner.speed, s.planner.acceleration,
                                               0.0, s.planner.sample_period)
        travelled = float(np.interp(box.appear_time, times, (positions - robot) @ ahead))
        along = travelled + params["obstacle_distance"] + 0.5 * box.size[0]
    else:
        along = float((centre - robot) @ ahead)
    lateral = params.get("obstacle_lateral", float((centre - robot) @ left))
    box.center = (robot + along * ahead + lateral * left).tolist()
    box.yaw_deg = math.degrees(math.atan2(ahead[1], ahead[0]))


def _turn_scene(s, robot: np.ndarray, angle_deg: float) -> None:
    """Turns every wall, obstacle, the goal, the initial velocity and yaw and the pushes about `robot`."""
    for wall in s.walls:
        wall.start, wall.end = _turn(wall.start, robot, angle_deg), _turn(wall.end, robot, angle_deg)
    for box in s.obstacles:
        box.center = _turn(box.center, robot, angle_deg)
        box.yaw_deg += angle_deg
    if s.goal.position:
        s.goal.position = _turn(s.goal.position, robot, angle_deg)
    s.goal.yaw_deg += angle_deg
    s.initial.yaw_deg += angle_deg
    s.initial.velocity = _turn(s.initial.velocity, np.zeros(2), angle_deg)
    for push in s.pushes:
        push.direction_deg += angle_deg


def trial_scenario(task: TrialTask):
    """The trial's scenario, validated as a scenario file is (it is written out and parsed again, so an
    impossible sample, e.g. a wall moved into the robot, raises ScenarioError naming the key)."""
    from pydrake.common.yaml import yaml_dump_typed

    from wallbounce.sim.scenario import Scenario, parse_scenario

    base = parse_scenario(task.base_yaml, source=task.source)
    scenario = apply_parameters(base, task.params)
    scenario.latency.worker_processes = False  # the sweep's trials already fill the cores
    return parse_scenario(yaml_dump_typed(scenario, schema=Scenario), source=f"trial {task.trial}")


def run_trial(task: TrialTask) -> dict:
    """Simulates one trial and returns its row (see `results` for the columns). Never raises."""
    import wallbounce

    start = time.perf_counter()
    row = {"trial": task.trial, "params": task.params}
    run_info = {"worker": f"{socket.gethostname()}:{os.getpid()}", "package": wallbounce.__file__,
                "started_at": time.time()}
    # A fall or a failed MPC tick is in the row; per-tick warnings (ours, and the solvers' through
    # Drake's logger) would flood the sweep's terminal.
    quiet = {logging.getLogger("wallbounce"): logging.ERROR, logging.getLogger("drake"): logging.WARNING}
    levels = {log: log.level for log in quiet}
    for log, level in quiet.items():
        log.setLevel(level)
    try:
        row.update(_simulate(trial_scenario(task), task.success, run_info))
    except Exception as error:  # the row records it; the sweep goes on
        message = str(error).strip().splitlines()[0] if str(error).strip() else ""
        row.update(success=False, failure=f"{EXCEPTION}: {type(error).__name__}: {message}"[:300],
                   traceback=traceback.format_exc())
    finally:
        for log, level in levels.items():
            log.setLevel(level)
    run_info.update(wall_time=time.perf_counter() - start, finished_at=time.time())
    row["run"] = run_info
    return _plain(row)


def _plain(value):
    """The row as plain JSON values: numpy scalars to Python ones, a non-finite number (a blown-up
    simulation) to None, so that writing the row can never fail."""
    if isinstance(value, dict):
        return {key: _plain(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _simulate(scenario: Scenario, success: SuccessCriteria, run_info: dict) -> dict:
    from wallbounce.sim.simulation import ScenarioRun

    run = ScenarioRun(scenario)
    observer = _Observer(run)
    run.simulator.set_monitor(observer)
    summary = run.run()
    signals = run.signals()
    times, base, lean = signals["time"], signals["base_position"], np.degrees(signals["lean"])
    fell_at = _first(times, lean > success.max_lean_deg)
    hit_at = observer.first_penetration_time(success.max_wall_penetration)
    impossible_at = summary.impossible_contact["time"] if summary.impossible_contact else None
    # The first event is the failure (at one time: impossible contact, then the wall, then the fall).
    events = [(at, rank, reason) for rank, (at, reason) in
              enumerate(((impossible_at, IMPOSSIBLE_CONTACT), (hit_at, HIT_WALL), (fell_at, FELL))) if at is not None]
    failure = min(events)[2] if events else None
    return_distance, not_returned = _return_check(scenario, success, times, base, fell_at is not None)
    run_info.update(realtime_factor=summary.realtime_factor, solve_time=observer.solve_time_statistics())
    return {
        "success": failure is None, "failure": failure,
        "fell": fell_at is not None, "fell_at": fell_at,
        "hit_wall": hit_at is not None, "hit_wall_at": hit_at,
        "body_touched_wall": observer.max_penetration > 0.0,
        "not_returned": not_returned, "return_distance": return_distance,
        "max_lean_deg": float(lean.max()),
        "max_body_penetration": observer.max_penetration,
        "min_wall_distance": summary.min_wall_distance,  # None without walls
        "max_commanded_hand_force": summary.max_commanded_hand_force,
        "max_contact_force": summary.max_contact_force,
        # every plant step's (sim.contact_monitor), not the 5 ms samples'
        "max_step_hand_force": summary.max_step_hand_force,
        "max_touch_down_speed": summary.max_touch_down_speed,
        "impossible_contact": summary.impossible_contact,  # time, pair, force, penetration, bound; or None
        "final_position": summary.final_position,
        "stopped_at": summary.stopped_at,
        "mpc": observer.counters(),
        "traceback": None,
    }


def _first(times: np.ndarray, mask: np.ndarray) -> float | None:
    return float(times[np.argmax(mask)]) if mask.any() else None


def _return_check(scenario: Scenario, success: SuccessCriteria, times, base, fell: bool):
    """(distance from the goal at the check time, not_returned): the check is `return_delay` s after the
    last push ends (after the start with no push); (None, None) when the run ended earlier upright."""
    last_push_end = max((p.start + p.duration for p in scenario.pushes), default=0.0)
    after = np.flatnonzero(times >= last_push_end + success.return_delay - 1e-9)
    if not len(after):
        return None, (True if fell else None)
    distance = float(np.linalg.norm(base[after[0], :2] - scenario.goal_position()))
    return distance, fell or distance > success.return_radius


class _Observer:
    """A simulator monitor: every MPC tick's solve time and counters, and the deepest penetration of
    the ball or column into a wall or obstacle (with when it first passed each depth)."""

    def __init__(self, run):
        from pydrake.systems.framework import EventStatus

        from wallbounce.mpc.system import STAT_SOLVE_TIME

        self._succeeded, self._solve_time_index = EventStatus.Succeeded, STAT_SOLVE_TIME
        system = run.system
        self._mpcs = [(name, getattr(system, name)) for name in ("contact_implicit_mpc", "hybrid_mpc")
                      if getattr(system, name) is not None]
        self._ticks = {name: 0 for name, _ in self._mpcs}
        self._solve_times = {name: [] for name, _ in self._mpcs}
        self._memories = {}
        world = system.world
        plant = world.plant
        self._plant, self._plant_context = plant, run.plant_context
        self._robot = {g for name in ("ball", "body")
                       for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, world.instance))}
        self._environment = set(world.environment_names)
        self._next_check = 0.0
        self.max_penetration = 0.0
        self._depth_times: list[tuple[float, float]] = []  # (depth, time), depth increasing

    def __call__(self, context):
        for name, mpc in self._mpcs:
            memory = mpc.memory(mpc.GetMyContextFromRoot(context))
            self._memories[name] = memory
            if memory.ticks > self._ticks[name]:
                self._ticks[name] = memory.ticks
                self._solve_times[name].append(float(memory.statistics[self._solve_time_index]))
        t = context.get_time()
        if self._environment and t >= self._next_check - 1e-9:
            self._next_check = t + CONTACT_CHECK_PERIOD
            self._check_contacts(t)
        return self._succeeded()

    def _check_contacts(self, t: float) -> None:
        results = self._plant.get_contact_results_output_port().Eval(self._plant_context)
        for i in range(results.num_point_pair_contacts()):
            pair = results.point_pair_contact_info(i).point_pair()
            ids = {pair.id_A, pair.id_B}
            if ids & self._robot and ids & self._environment and pair.depth > self.max_penetration:
                self.max_penetration = float(pair.depth)
                self._depth_times.append((self.max_penetration, t))

    def first_penetration_time(self, depth: float) -> float | None:
        return next((t for d, t in self._depth_times if d > depth), None)

    def counters(self) -> dict:
        return {name: {"ticks": int(m.ticks), "failures": int(m.failures), "rejected": int(m.rejected),
                       "relaxed": int(m.relaxed)}
                for name, m in self._memories.items()}

    def solve_time_statistics(self) -> dict:
        stats = {}
        for name, times in self._solve_times.items():
            if times:
                t = np.array(times)
                stats[name] = {"median": float(np.median(t)), "p90": float(np.percentile(t, 90)),
                               "max": float(t.max()), "mean": float(t.mean()), "count": len(times)}
        return stats
