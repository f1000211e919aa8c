"""ReferencePlanner: a goal to a full-state reference trajectory, rerouted when an obstacle appears or
the robot falls behind or off it.

The paper used an external planner (VII-D); this one is simple but real: the shortest path from the
robot to the goal on the visibility graph of the obstacles' footprints grown by a clearance margin,
walked at the commanded speed with a trapezoidal speed profile, as full SRB states (balanced: the
centre of mass above the ball; arms at their nominal pose; momenta of the balanced robot moving at the
planned velocity).
"""

import dataclasses
import heapq

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.contact.geometry import BoxFootprint
from wallbounce.model import layout, srb
from wallbounce.model.bounds import bounded, non_negative, positive
from wallbounce.mpc.reference import Reference


@dataclasses.dataclass
class PlannerParams:
    """Commanded speed (m/s) and acceleration (m/s^2), clearance from obstacles' and from walls'
    footprints (m), sampling of the reference (s), how often to look for new obstacles and for lag (Hz),
    and when the robot lags: farther than `replan_distance` (m) from the reference's position now, at
    most once every `replan_interval` (s).

    Obstacles' clearance covers the body and the hands (nominally 0.37 m ahead of the ball centre
    and 0.29 m to its sides) plus a margin; walls' only the body, since the robot is to drive within
    arm's reach of a wall to push off it (paper VII-D).

    `replan_distance` is what the obstacles' clearance keeps beyond the hands to the side (0.45 - 0.29
    = 0.16 m) less the robot's tracking error on a straight drive (about 5 cm while accelerating):
    a robot farther than that from where its path is has spent the margin a detour was planned with,
    and its hand beside a box no longer clears it. `replan_interval` keeps a robot that cannot follow
    any path (held against a box) from re-planning every tick: a new reference is given one MPC
    horizon (`MpcParams.horizon`, 1 s) to be followed before the next.
    """

    speed: float = positive(0.5)
    acceleration: float = positive(0.5)
    # The hands plus about 8 cm: with 0.3 the hands met obstacle_avoidance.yaml's box's corner.
    clearance: float = non_negative(0.45)
    # Within arm's reach: obstacle_avoidance.yaml drives its left hand 4 cm off the wall's face.
    wall_clearance: float = non_negative(0.2)
    sample_period: float = bounded(0.05, low=1e-3, high=1.0, note="a resource limit: reference samples")
    rate: float = positive(15.0, high=1000.0, note="a resource limit")
    replan_distance: float = positive(0.1)
    replan_interval: float = non_negative(1.0)


def _in_box_frame(point, footprint: BoxFootprint) -> np.ndarray:
    """`point` (2,), world x-y (m), in the footprint's frame: from its centre, along its yawed axes."""
    c, s = np.cos(footprint.yaw), np.sin(footprint.yaw)
    return np.array([[c, s], [-s, c]]) @ (np.asarray(point, float) - footprint.center_xy)


def _segment_hits_box(a, b, footprint: BoxFootprint, grow: float) -> bool:
    """Whether the segment a-b passes through the open interior of the grown footprint (slab test)."""
    p, q = _in_box_frame(a, footprint), _in_box_frame(b, footprint)
    half = np.array(footprint.half_extents[:2]) + grow - 1e-9
    t0, t1 = 0.0, 1.0
    d = q - p
    for axis in range(2):
        if abs(d[axis]) < 1e-12:
            if abs(p[axis]) >= half[axis]:
                return False
            continue
        lo, hi = sorted(((-half[axis] - p[axis]) / d[axis], (half[axis] - p[axis]) / d[axis]))
        t0, t1 = max(t0, lo), min(t1, hi)
        if t0 >= t1:
            return False
    return True


def _outside_distance(point, footprint: BoxFootprint) -> float:
    """How far (m) `point` is outside the footprint's rectangle in the metric `_segment_hits_box` grows
    it by: the largest of its distances beyond the two half extents, in the box frame (negative
    inside)."""
    return float(np.max(np.abs(_in_box_frame(point, footprint)) - np.array(footprint.half_extents[:2])))


def shortest_path(start, goal, obstacles: list[BoxFootprint], clearance) -> np.ndarray:
    """Waypoints (k, 2) from start to goal around the obstacles grown by `clearance` (m: one for all,
    or one per obstacle) (visibility graph, Dijkstra). Corners are grown a little more than the
    obstacles are tested, so that paths through them are clear.

    A start already within an obstacle's clearance (an obstacle appearing close ahead) leaves it: the
    start's own edges are tested against that obstacle grown by the distance the start has (less
    1 um), so the first leg may not come closer to it than the robot already is, and the rest keeps
    the full clearance. Without this every edge from such a start crossed the grown box and the path
    was the straight line through the obstacle. With no clear path (a start inside an obstacle's
    footprint itself), the straight line (the MPC will have to cope)."""
    grown = list(zip(obstacles, np.broadcast_to(np.asarray(clearance, float), (len(obstacles),))))
    nodes = [np.asarray(start, float), np.asarray(goal, float)]
    for footprint, margin in grown:
        nodes.extend(footprint.corners(margin * 1.05))
    leaving = [(f, min(margin, max(_outside_distance(nodes[0], f) - 1e-6, 0.0))) for f, margin in grown]

    def clear(i, j):
        margins = leaving if 0 in (i, j) else grown
        return not any(_segment_hits_box(nodes[i], nodes[j], f, margin) for f, margin in margins)

    distances = {0: 0.0}
    previous = {}
    queue = [(0.0, 0)]
    done = set()
    while queue:
        distance, i = heapq.heappop(queue)
        if i in done:
            continue
        done.add(i)
        if i == 1:
            break
        for j in range(len(nodes)):
            if j in done or j == i or not clear(i, j):
                continue
            candidate = distance + float(np.linalg.norm(nodes[j] - nodes[i]))
            if candidate < distances.get(j, np.inf):
                distances[j], previous[j] = candidate, i
                heapq.heappush(queue, (candidate, j))
    if 1 not in previous:
        return np.array([nodes[0], nodes[1]])
    path, i = [1], 1
    while i != 0:
        i = previous[i]
        path.append(i)
    return np.array([nodes[i] for i in reversed(path)])


def time_parametrize(waypoints: np.ndarray, speed: float, acceleration: float, start_speed: float,
                     sample_period: float):
    """(times from 0 (n,), positions (n, 2), velocities (n, 2)) along the polyline with a trapezoidal
    speed profile from `start_speed` to rest at the end."""
    segments = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    total = float(lengths.sum())
    if total < 1e-9:
        return np.zeros(1), waypoints[:1].copy(), np.zeros((1, 2))
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    # Speed as a function of arc length: up from start_speed, capped, down to zero at the end.
    ds = min(0.01, total / 50)
    s = np.linspace(0.0, total, max(2, int(np.ceil(total / ds)) + 1))
    v = np.minimum.reduce([np.full_like(s, speed), np.sqrt(start_speed**2 + 2 * acceleration * s),
                           np.sqrt(2 * acceleration * (total - s))])
    v = np.maximum(v, 1e-3)
    t = np.concatenate([[0.0], np.cumsum(2 * np.diff(s) / (v[1:] + v[:-1]))])
    times = np.arange(0.0, t[-1] + sample_period, sample_period)
    arc = np.interp(times, t, s)
    speeds = np.interp(times, t, v)
    speeds[-1] = 0.0
    segment = np.clip(np.searchsorted(cumulative, arc, side="right") - 1, 0, len(lengths) - 1)
    direction = segments[segment] / np.maximum(lengths[segment], 1e-12)[:, None]
    positions = waypoints[segment] + direction * (arc - cumulative[segment])[:, None]
    return times, positions, direction * speeds[:, None]


def balanced_lean(model: srb.SrbParameters) -> tuple[float, float]:
    """Body pitch and roll (rad) that put the SRB's centre of mass (arms nominal) above the ball centre.

    The arms' nominal pose puts the CoM 1.7 cm ahead of the body axis, so the upright body is not an
    equilibrium: a reference at zero pitch asks the MPCs for a lean that gravity turns into a push
    towards +x, and they trade it against the position error (the robot crept 4 cm forwards standing
    still and took seconds to come back after a shove).
    """
    cx, cy, cz = model.com_B
    roll = float(np.arctan2(cy, cz))  # Rx(roll) takes the CoM onto the x-z plane ...
    pitch = float(np.arctan2(-cx, np.hypot(cy, cz)))  # ... and Ry(pitch) onto the vertical
    return pitch, roll


def balanced_states(model: srb.SrbParameters, positions_xy, velocities_xy, yaw: float) -> np.ndarray:
    """As `srb.upright_states`, at the `balanced_lean` and with the momenta of that lean."""
    states = srb.upright_states(model, positions_xy, velocities_xy, yaw)
    states[:, layout.PITCH], states[:, layout.ROLL] = balanced_lean(model)
    qdot = np.zeros((len(states), 5))
    qdot[:, :2] = velocities_xy
    states[:, layout.BASE_MOMENTUM] = np.einsum(
        "kij,kj->ki", srb.momentum_matrix(model, states[:, layout.EULER]), qdot)
    return states


class ReferencePlanner(LeafSystem):
    """Goal to full-state reference trajectory (paper Fig. 4 "path planner"), replanned from the
    robot's state whenever the set of obstacles present changes (an obstacle appearing, VII-D) and
    whenever the robot lags its reference.

    Lag: at a periodic update at least `replan_interval` after the newest plan, the robot's position is
    more than `replan_distance` from the reference's position at that time, and either
      - the reference still moves (its last knot is later): the robot has fallen behind or off the
        path, and the path's timing, fixed when it was planned, would pull it towards where it should
        have been (after a swerve round a box: across the box's corner); or
      - the reference has come to rest (it holds the goal) and the straight way from the robot to the
        goal is blocked: the shortest path round the obstacles and walls has a corner.
    A robot standing at its goal and shoved away keeps its reference: the held goal is a set point the
    MPCs return it to directly, and a new path would walk it back at the commanded speed and
    acceleration instead. Every new plan starts at the robot's position and keeps its speed along the
    new path (`plan`); a state that is not finite never plans (the reference is kept).

    Input port:
      x (16): the MPC state (wallbounce.layout): where the robot is when (re)planning.
    Output port:
      reference (abstract Reference): states at `sample_period` along the path, absolute time; balanced
        (`balanced_lean`), at the goal yaw, arms nominal, momenta those of the balanced robot at the
        planned velocity.
    Updates: periodic at `params.rate` (obstacles and lag), and for each obstacle appearing at t_a > 0
    periodic at the same rate from t_a on (obstacles only): a new path from the instant it appears.
    Abstract state: the current Reference, the names of the obstacles it avoids, when it was planned
    (s) and how many plans so far (`plans_made`).
    `obstacles` are (name, BoxFootprint, appear_time); walls (BoxFootprints) are always avoided.
    """

    def __init__(self, model: srb.SrbParameters, goal_xy, goal_yaw: float, walls=(), obstacles=(),
                 params: PlannerParams | None = None):
        super().__init__()
        self.params = params or PlannerParams()
        self._model = model
        self._goal, self._yaw = np.asarray(goal_xy, float), float(goal_yaw)
        self._walls = list(walls)
        self._obstacles = list(obstacles)
        self._x = self.DeclareVectorInputPort("x", layout.STATE_SIZE)
        self._plan = self.DeclareAbstractState(AbstractValue.Make(_Planned(None, (), 0, -np.inf)))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / self.params.rate, 0.0, self._update)
        # Each obstacle that appears later is also looked for at the instant it appears, on a grid of
        # its own (`_look_for_obstacles`): on the periodic grid alone the new path came up to a period
        # later, and an MPC ticking at that same instant (the contact-implicit MPC's 15 Hz ticks fall
        # on the planner's) read the old reference then, so that its first plan round the obstacle
        # came one more tick later.
        for appear in sorted({float(appear) for _, _, appear in self._obstacles if appear > 0.0}):
            self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / self.params.rate, appear, self._look_for_obstacles)
        self.DeclareAbstractOutputPort(
            "reference", lambda: AbstractValue.Make(Reference(np.zeros(1), np.zeros((1, layout.STATE_SIZE)))),
            self._output)

    def get_x_input_port(self) -> InputPort:
        """The `x` input port: the MPC state x (16)."""
        return self.GetInputPort("x")

    def get_reference_output_port(self) -> OutputPort:
        """The `reference` output port: the full-state reference trajectory (abstract Reference)."""
        return self.GetOutputPort("reference")

    def present_obstacles(self, time: float) -> tuple[str, ...]:
        return tuple(name for name, _, appear in self._obstacles if appear <= time)

    def _footprints(self, present: tuple[str, ...]) -> tuple[list[BoxFootprint], list[float]]:
        """The walls and the present obstacles, with their clearances (m)."""
        obstacles = [f for name, f, _ in self._obstacles if name in present]
        return (self._walls + obstacles,
                [self.params.wall_clearance] * len(self._walls) + [self.params.clearance] * len(obstacles))

    def plan(self, x: np.ndarray, time: float, present: tuple[str, ...]) -> Reference:
        """A reference from state x at `time` avoiding the walls and the present obstacles."""
        start = x[layout.POSITION]
        velocity = srb.base_velocity(self._model, x[None])[0, :2]
        waypoints = shortest_path(start, self._goal, *self._footprints(present))
        heading = waypoints[1] - waypoints[0] if len(waypoints) > 1 else np.zeros(2)
        heading_norm = np.linalg.norm(heading)
        # A detour keeps the robot's speed (up to the commanded one) and turns it onto the new path:
        # a sudden obstacle asks for a swerve, not a stop and restart. Only a path back the way it came
        # (heading more than 90 degrees off) starts from rest.
        forward = heading_norm > 1e-9 and velocity @ heading > 0.0
        start_speed = float(min(np.linalg.norm(velocity), self.params.speed)) if forward else 0.0
        times, positions, velocities = time_parametrize(waypoints, self.params.speed, self.params.acceleration,
                                                        start_speed, self.params.sample_period)
        states = balanced_states(self._model, positions, velocities, self._yaw)
        if len(times) == 1:
            return Reference(np.array([time]), states)
        return Reference(time + times, states)

    def lags(self, x: np.ndarray, time: float, reference: Reference, present: tuple[str, ...]) -> bool:
        """Whether the robot at state x lags `reference` at `time` (the class docstring's rule, without
        the minimum interval): farther than `replan_distance` from the reference's position now, with
        the reference still moving or the straight way to its goal blocked."""
        position = x[layout.POSITION]
        if np.linalg.norm(position - reference.states_at([time])[0, layout.POSITION]) <= self.params.replan_distance:
            return False
        if time < reference.times[-1]:
            return True
        return len(shortest_path(position, self._goal, *self._footprints(present))) > 2

    def _look_for_obstacles(self, context, state):
        """`_update` for a change of the obstacles present only (no lag check)."""
        self._update(context, state, lag=False)

    def _update(self, context, state, lag: bool = True):
        planned = context.get_abstract_state(self._plan).get_value()
        time = context.get_time()
        present = self.present_obstacles(time)
        replan = planned.reference is None or present != planned.obstacles
        due = lag and time >= planned.planned_at + self.params.replan_interval
        if not replan and not due:
            return
        x = self._x.Eval(context)
        if not np.all(np.isfinite(x)):
            return  # never plan from garbage; keep the current reference
        if replan or self.lags(x, time, planned.reference, present):
            state.get_mutable_abstract_state(self._plan).set_value(
                _Planned(self.plan(x, time, present), present, planned.plans + 1, time))

    def plans_made(self, context) -> int:
        """How many times this planner has (re)planned in `context`."""
        return context.get_abstract_state(self._plan).get_value().plans

    def _output(self, context, output):
        planned = context.get_abstract_state(self._plan).get_value()
        if planned.reference is not None:
            output.set_value(planned.reference)
            return
        # Before the first stored plan (initialization events all see the state from before any of
        # them), the plan the first update will store.
        x = self._x.Eval(context)
        if not np.all(np.isfinite(x)):
            raise RuntimeError("ReferencePlanner: no reference yet and no finite state to plan from")
        output.set_value(self.plan(x, context.get_time(), self.present_obstacles(context.get_time())))


@dataclasses.dataclass(frozen=True)
class _Planned:
    """The planner's abstract state: its reference, the obstacles it avoids, how many plans so far and
    when the newest was made (s; -inf before the first)."""

    reference: Reference | None
    obstacles: tuple
    plans: int
    planned_at: float

    def __deepcopy__(self, memo) -> "_Planned":
        return self  # a value of values (see Reference.__deepcopy__)


