"""ComOffsetObserver: offset-free balance under a centre-of-mass error (a disturbance observer).

The controllers' model puts the robot's CoM at `SrbParameters.com_B`; a real body's sits elsewhere
(a payload, a heavier battery). A ball-balancer whose model CoM is off by delta balances the wrong
point: at rest the true CoM is above the ball, so the model sees a steady lean that the controllers
fight with a steady position error (the integrators saturate first: a 2 cm error needs 2.5 degrees).

The observer estimates that offset as a constant disturbance on the robot's angular momentum about
the ball's contact point with the floor, h = l + r_ball e_z x (m v) (l about the ball centre, m v
the momentum; horizontal components, world), the one balance a CoM error enters at rest. The
floor's force on the ball, which the drive calls up, acts at that point and adds no torque about it
(about the ball centre it adds -r_ball e_z x f, as much as a CoM error's on a hard start), so:

    dh/dt = r x m g - m v_ball x (omega x r) + tau_b,   tau_b = delta_W x m g

(wallbounce.model.srb.dynamics's torque with no input) with r the model's CoM offset and
delta_W = R_z(yaw) (delta_H, 0) the CoM error, constant in the heading frame H (so the estimate is
valid at any yaw and turns with the robot). The observer integrates its own h_hat with the model and
the current estimate, and corrects both from the innovation e = h - h_hat:

    dh_hat/dt  = (model) + tau_b(delta_hat) + L1 e
    dtau_b/dt  = L2 e                 (delta_hat from tau_b_hat: the map above inverted)

so a constant error decays with s^2 + L1 s + L2: L1 = 2 w, L2 = w^2 (a critically damped pair at
`bandwidth` w). A constant offset is estimated without steady-state error, at any pose.

What a CoM offset cannot explain, the observer must not learn: a shove, a shape's force on the
robot, the model's errors on the move. The estimate holds, and h_hat restarts from the measurement,
while any of these lasts and for `hold_time` after it:
 - the ball is faster than `max_speed` (a drive's model errors linger in the momentum as the ball
   slows down, so the hold outlasts the move);
 - the innovation exceeds `gate` two updates in a row (a shove; a single one is an outlier, skipped);
 - a sphere of the robot (either hand's, the ball's or the column's, `srb.SrbParameters.body_spheres`)
   is within `contact_margin` of a shape of the scene present at that time (walls, surfaces,
   obstacles from their appear time; the floor is no shape of the scene): that shape's force,
   unmeasured, balances any torque, so a hand resting on a wall or the column on a box would teach
   it that force.
A reset on a shove: once h_hat has restarted, a shove's innovation grows from zero again and would
pass below the gate until it trips it anew; what it learnt while a shove's innovation built up to
the gate stays (a few millimetres for the default shove). The estimate is bounded by `max_offset`
per axis (anti-windup: a bound on the plausible CoM error, beyond which an estimate is a symptom of
something else).

How the controllers use it (offset-free in the standard sense: the estimate enters the model):
`com_offset` feeds BodyController, which adds it to the CoM it balances; `corrected_x` is x with the
body's pitch and roll shifted by the lean that offset adds, so the MPCs' model, planning with the
nominal CoM, sees the CoM where the estimate puts it (first order in the lean: the same lean as the
body controller's).
"""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.contact import clearance
from wallbounce.contact.compiled_geometry import PRESENT
from wallbounce.contact.scene import Scene
from wallbounce.control.body_controller import heading_frame_lean, to_heading
from wallbounce.control.safety import NonFiniteGuard
from wallbounce.model import layout, srb
from wallbounce.model.bounds import bounded, non_negative, positive

_ZERO_INPUT = np.zeros((1, layout.HybridInput.SIZE))
_NOT_ESTIMATED = np.full(layout.STATE_SIZE, np.nan)


@dataclasses.dataclass
class ObserverParams:
    """The observer's error dynamics, its gate and its bound."""

    # rad/s. A CoM error drags the robot away at once (and the default scenario shoves it at 0.5 s):
    # from a fresh start (1 + w t) e^(-w t) of the offset is left, 4 % after 0.5 s at 10 rad/s.
    bandwidth: float = positive(10.0, high=50.0)
    # kg m^2/s: the innovation beyond which the estimate holds (a shove). A 2 cm CoM error on the 20 kg
    # robot is a 4 N m torque; its largest innovation while the estimate converges is 4 / (e w) = 0.15
    # (e: Euler's number, w: bandwidth). The default shove, 37 N m about the ball centre, passes
    # 0.4 about 11 ms after it starts. It trips on two updates in a row past it: noise on the state
    # estimate passes it in single samples (skipped), a shove's innovation grows for its whole length.
    gate: float = positive(0.4)
    # m: a sphere of the robot (hand, ball, column) this close to a shape of the scene holds the
    # estimate (see the module docstring).
    contact_margin: float = non_negative(0.03)
    # m/s: the estimate learns only while the ball is slower than this (|m v| / effective mass), and
    # from `hold_time` after it was last faster. A CoM error shows at rest and at a walk; on the move
    # the SRB model's own errors (its arms at their nominal pose, no yaw torque here) enter the
    # innovation too, and a drive would teach them.
    max_speed: float = positive(0.3)
    # s: how long the estimate holds after the gate trips, the robot leaves a shape's margin or the ball
    # slows below max_speed: longer than the default shove (0.3 s).
    hold_time: float = non_negative(0.4)
    max_offset: float = non_negative(0.05)  # m, bound on each heading-frame component (anti-windup)
    update_period: float = bounded(0.005, low=1e-4, high=0.05, note="s; the periodic clock's step")


# Layout of the discrete state: h_hat (world x, y; kg m^2/s), delta_hat (heading forward, left; m),
# the time the estimate still holds (s), 1 when the last update's innovation passed the gate (else 0).
_H_HAT, _DELTA, _HOLD, _OVER = slice(0, 2), slice(2, 4), 4, 5
STATE_SIZE = 6
# per_command: the longest interval integrated; over a longer gap the estimate holds and h_hat restarts.
MAX_GAP = 0.5  # s


class ComOffsetObserver(LeafSystem):
    """Estimates the CoM's offset from the model's (heading frame, m) from the MPC state x.

    Input ports:
      x (16): the MPC state (wallbounce.layout), from SrbStateEstimator.
      end_effector_positions (6): both hands' sphere centres, world, m (SrbStateEstimator's); read
        only with a `scene` that has shapes. Unconnected: the hands are near no shape.
    `scene`: the world (contact.scene.Scene); at time t (the context's, s) the shapes present then
    (walls, surfaces, obstacles with appear time <= t: `Scene.environment`'s PRESENT selection, the
    field the MPCs share) hold the estimate while a hand's sphere, or the ball's or the column's (from
    x), is within `contact_margin` of one. None: nothing holds it but the gate and the speed.
    Output ports:
      com_offset (2): the estimated CoM error, forward and left in the heading frame, m (BodyController's
        `com_offset`).
      corrected_x (16): x with pitch and roll shifted by the lean the estimate adds (the MPCs' x).
    Discrete state (6): h_hat (world x, y, kg m^2/s), the estimate (2, m), the time it still holds (s),
    whether the last update's innovation passed the gate (1 or 0).
    Initial: zero (the model's CoM; h_hat zero: a robot starting at rest).
    Two clocks, as BodyController's: periodic (every `update_period`, the simulation's), or
    `per_command` (the hardware loop's): a forced discrete update advances the state by the robot time
    since the last one (its time is a seventh state entry), in steps of at most `update_period`; over a
    gap longer than MAX_GAP the estimate holds and h_hat restarts from the measurement.
    A non-finite x, or none (the estimator refuses a non-finite plant state): the state holds (logged,
    counted in `guard.count`); `corrected_x` is a non-finite x unchanged (the MPCs refuse it).
    """

    def __init__(self, model: srb.SrbParameters, params: ObserverParams | None = None, per_command: bool = False,
                 scene: Scene | None = None):
        super().__init__()
        self.params = params or ObserverParams()
        if self.params.bandwidth * self.params.update_period > 0.1:
            raise ValueError(f"ObserverParams: bandwidth {self.params.bandwidth} rad/s is too fast for "
                             f"update_period {self.params.update_period} s (their product must be at most 0.1)")
        self._model = model
        self.per_command = per_command
        self.guard = NonFiniteGuard("ComOffsetObserver")
        w = self.params.bandwidth
        self._l1, self._l2 = 2.0 * w, w * w
        self._weight = model.upper_mass * -model.gravity  # N: m g (SrbParameters.gravity is negative: along -z)
        # Every shape of the scene with its appear time (the MPCs' field, queried for all present shapes);
        # the spheres' radii: the body's, then the hands'.
        self._shapes = scene.environment if scene is not None and scene.environment.shapes else None
        self._radii = np.concatenate([model.body_spheres[:, 3], np.full(layout.NUM_ARMS, model.arms.hand_radius)])
        self._x = self.DeclareVectorInputPort("x", layout.STATE_SIZE)
        self._hands = self.DeclareVectorInputPort("end_effector_positions", 6)
        self._state = self.DeclareDiscreteState(STATE_SIZE + (1 if per_command else 0))
        if per_command:
            self.DeclareForcedDiscreteUpdateEvent(self._advance_per_command)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(self.params.update_period, 0.0, self._advance_periodic)
        self.DeclareVectorOutputPort("com_offset", 2, self._calc_offset, {self.xd_ticket()})
        self.DeclareVectorOutputPort("corrected_x", layout.STATE_SIZE, self._calc_corrected_x,
                                     {self.xd_ticket(), self.input_port_ticket(self._x.get_index())})

    def get_x_input_port(self) -> InputPort:
        """The `x` input port: the MPC state x (16)."""
        return self.GetInputPort("x")

    def get_end_effector_positions_input_port(self) -> InputPort:
        """The `end_effector_positions` input port: both hands' centres (2 x 3, world, m)."""
        return self.GetInputPort("end_effector_positions")

    def get_com_offset_output_port(self) -> OutputPort:
        """The `com_offset` output port: the estimated CoM error (forward, left; heading frame, m)."""
        return self.GetOutputPort("com_offset")

    def get_corrected_x_output_port(self) -> OutputPort:
        """The `corrected_x` output port: x with the estimate's lean in its pitch and roll (16)."""
        return self.GetOutputPort("corrected_x")

    @property
    def model(self) -> srb.SrbParameters:
        """The SRB model whose CoM the estimate corrects (`corrected_state`'s model)."""
        return self._model

    def estimate(self, context) -> np.ndarray:
        """The current estimate (forward, left; heading frame, m)."""
        return context.get_discrete_state(self._state).get_value()[_DELTA].copy()

    def _calc_offset(self, context, output):
        output.SetFromVector(self.estimate(context))

    def _calc_corrected_x(self, context, output):
        x = self._x.Eval(context)
        if not np.all(np.isfinite(x)):
            output.SetFromVector(x)  # the MPCs' own checks refuse it
            return
        output.SetFromVector(corrected_state(self._model, x, self.estimate(context)))

    def _measurement(self, context) -> np.ndarray | None:
        """x, or None (logged and counted) when it is not finite or the estimator refused to make it
        (it raises on a non-finite plant state)."""
        try:
            x = self._x.Eval(context)
        except RuntimeError:
            x = _NOT_ESTIMATED
        return x if self.guard.check(x=x) else None

    def _advance_periodic(self, context, discrete_state):
        x = self._measurement(context)
        if x is not None:
            value = discrete_state.get_mutable_value(self._state)
            value[:] = self.step(x, value, self.params.update_period, self._near_shape(context, x))

    def _advance_per_command(self, context, discrete_state):
        value = discrete_state.get_mutable_value(self._state)
        now = context.get_time()
        dt, value[STATE_SIZE] = now - value[STATE_SIZE], now
        x = self._measurement(context)
        if x is None or dt <= 0.0:
            return
        state = value[:STATE_SIZE].copy()
        hold = dt > MAX_GAP or self._near_shape(context, x)
        steps = 1 if hold else math.ceil(dt / self.params.update_period - 1e-9)
        for _ in range(steps):
            state = self.step(x, state, dt / steps, hold)
        value[:STATE_SIZE] = state

    def _near_shape(self, context, x: np.ndarray) -> bool:
        """Whether a sphere of the robot at x (finite), or a hand's (when connected), is within
        `contact_margin` of a shape present at the context's time."""
        now = context.get_time()
        if self._shapes is None or not self._shapes.selection(PRESENT, now).any():
            return False
        centres = clearance.sphere_centres(self._model, x[None])[0]
        radii = self._radii[:len(centres)]
        if self._hands.HasValue(context):
            hands = self._hands.Eval(context).reshape(layout.NUM_ARMS, 3)
            if not np.all(np.isfinite(hands)):
                return True  # nothing known about the hands: learn nothing
            centres, radii = np.vstack([centres, hands]), self._radii
        margin = self.params.contact_margin
        return bool(np.min(self._shapes.signed_distance(centres, PRESENT, now) - radii) < margin)

    def step(self, x: np.ndarray, state: np.ndarray, dt: float, hold: bool = False) -> np.ndarray:
        """The state (STATE_SIZE) after `dt` s (forward Euler) from `state` with the measurement x (16);
        `hold`: something other than a CoM error acts (the robot at a shape), as when the innovation
        passes the gate or the ball is faster than `max_speed`: the estimate holds for `hold_time` from
        now and h_hat restarts from the measurement."""
        p = self.params
        h_hat, delta, held = state[_H_HAT], state[_DELTA], state[_HOLD]
        momentum = x[layout.MOMENTUM]
        measured = contact_point_momentum(self._model, x)
        innovation = measured - h_hat
        moving = math.hypot(momentum[0], momentum[1]) > p.max_speed * self._model.effective_mass
        over = bool(np.hypot(*innovation) > p.gate)
        # Not a CoM offset: on the move, at a shape, or past the gate twice in a row.
        if moving or hold or (over and state[_OVER] > 0.0):
            return np.concatenate([measured, delta, [p.hold_time, 0.0]])
        if held > 0.0:
            return np.concatenate([measured, delta, [max(held - dt, 0.0), 0.0]])
        if over:  # once: an outlier sample, not learnt from; h_hat waits for the next
            return np.concatenate([h_hat, delta, [0.0, 1.0]])
        c, s = math.cos(x[layout.YAW]), math.sin(x[layout.YAW])
        l_dot = srb.dynamics(self._model, x[None], _ZERO_INPUT)[0, layout.ANGULAR_MOMENTUM][:2]
        tau_b = self._torque(c, s, delta)
        h_hat = h_hat + dt * (l_dot + tau_b + self._l1 * innovation)
        # dtau_b = L2 e dt, as an increment of delta: tau_b = m g (-delta_y, delta_x) in world, so
        # d(delta_W) = (dtau_y, -dtau_x) / (m g), then into the heading frame.
        d_tau = dt * self._l2 * innovation
        d_forward, d_left = to_heading(c, s, d_tau[1] / self._weight, -d_tau[0] / self._weight)
        bound = p.max_offset
        delta = np.clip(delta + (d_forward, d_left), -bound, bound)
        return np.concatenate([h_hat, delta, [0.0, 0.0]])

    def _torque(self, c, s, delta):
        """tau_b (world x, y; N m) of a CoM error delta (heading frame, m): delta_W x m g."""
        dx, dy = c * delta[0] - s * delta[1], s * delta[0] + c * delta[1]
        return np.array([-dy * self._weight, dx * self._weight])


def contact_point_momentum(model: srb.SrbParameters, x: np.ndarray) -> np.ndarray:
    """h (2): the horizontal angular momentum about the ball's contact point, l + r_ball e_z x (m v)
    (world x, y; kg m^2/s) of the MPC state x (16)."""
    about_centre, p, r = x[layout.ANGULAR_MOMENTUM], x[layout.MOMENTUM], model.ball_radius
    return np.array([about_centre[0] - r * p[1], about_centre[1] + r * p[0]])


def corrected_state(model: srb.SrbParameters, x: np.ndarray, com_offset) -> np.ndarray:
    """x (16) with pitch and roll shifted so that the model's CoM lean is that of its CoM moved by
    `com_offset` (forward, left; heading frame, m): pitch += forward lean added, roll += right lean
    added (exact for the lean of the CoM in the heading frame to first order in the shift)."""
    euler = x[layout.EULER]
    r = srb.rotation_zyx(euler[None])[0] @ model.com_B
    c, s = math.cos(euler[0]), math.sin(euler[0])
    forward, left = to_heading(c, s, r[0], r[1])
    lean = heading_frame_lean(forward, left, r[2])
    shifted = heading_frame_lean(forward + com_offset[0], left + com_offset[1], r[2])
    corrected = x.copy()
    corrected[layout.PITCH] += shifted[0] - lean[0]
    corrected[layout.ROLL] += shifted[1] - lean[1]
    return corrected
