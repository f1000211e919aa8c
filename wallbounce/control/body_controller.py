"""BodyController: balance (PID on the ball's motion cascaded with PD on the lean) and yaw (PID).

Paper VI-D. The outer PID turns the ball's position and velocity error into a lean command, the inner
PD turns the lean and lean-rate error into the drive torque on the ball; a PID on yaw gives the yaw
torque. Everything is computed in the heading frame H (world rotated by the body's yaw), where pitch
leans the body forward (+x_H) and roll leans it right (-y_H).

"Lean" is the lean of the robot's centre of mass about the ball centre, not of the body's axis: when
an arm reaches out the CoM moves, and balancing the CoM keeps the ball under it without a position
offset for the integrator to work off. Lean rates are the body's pitch and roll rates.
"""


import dataclasses
import math

import numpy as np
from numba.extending import register_jitable
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.control.cache import PlantKinematics, declare_cached_vector_output, declare_object_cache
from wallbounce.control.safety import NonFiniteGuard
from wallbounce.model.bounds import bounded, non_negative, positive
from wallbounce.model.robot import RobotIndices

# Layout of the `desired_state` input port.
DESIRED_SIZE = 10
D_POSITION, D_VELOCITY, D_LEAN, D_LEAN_RATE, D_YAW, D_YAW_RATE = (
    slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 8), 8, 9)


def standing_still(position_xy=(0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    """The `desired_state` of a robot holding `position_xy` (m) upright at `yaw` (rad)."""
    desired = np.zeros(DESIRED_SIZE)
    desired[D_POSITION] = position_xy
    desired[D_YAW] = yaw
    return desired


@dataclasses.dataclass
class BodyControllerParams:
    """Gains and limits. Defaults: LQR on the linearised plant, recast as the cascade
    (scripts/design_balance_gains.py prints them), with a small position integral added."""

    # Outer loop: lean command (rad) per metre of position error, per m/s of velocity error, per m s.
    position_gain: float = non_negative(0.3129)
    velocity_gain: float = non_negative(0.2642)
    position_integral_gain: float = non_negative(0.05)
    # Inner loop: drive torque (N m) per rad of lean error and per rad/s of lean-rate error.
    lean_gain: float = non_negative(127.85)
    lean_rate_gain: float = non_negative(30.20)
    # Yaw PID: N m per rad, per rad s, per rad/s.
    yaw_gain: float = non_negative(4.0)
    yaw_integral_gain: float = non_negative(0.3)
    yaw_rate_gain: float = non_negative(1.6)
    max_lean_command: float = positive(0.2)  # rad
    max_ball_torque: float = positive(8.0)  # N m, per axis
    max_yaw_torque: float = positive(6.0)  # N m
    max_integral: float = non_negative(0.5)  # bound on each integrated error (m s or rad s): anti-windup
    # s, the integrators' update period
    update_period: float = bounded(0.001, low=1e-5, high=0.1, note="at most 10^5 updates a simulated second")


class BodyController(LeafSystem):
    """Balance and yaw control of the shmoobot.

    Input ports:
      plant_state (nq + nv): the plant's positions and velocities.
      desired_state (10): [p_xy (m, world), v_xy (m/s, world), CoM lean forward (pitch sense) and
        right (roll sense) in the heading frame (rad), their rates (rad/s), yaw (rad), yaw rate (rad/s)]. Unconnected: stand still at the origin,
        upright, yaw 0 (use `standing_still` for another spot).
      drive_force (3): a plan's f_IMBD: horizontal drive force on the ball (world, N) and yaw torque
        (N m), added to the feedback (without it the loop only sees how far the robot is from a plan
        that started where it was a solve ago, and barely follows a plan's hard brake). Unconnected:
        none.
      com_offset (2): the estimated error of the model's CoM, forward and left in the heading frame, m
        (ComOffsetObserver), added to the CoM it balances. Unconnected: none.
    Output ports:
      ball_torque (2): drive torque on the ball about world x, y, N m (feeds MouseBallDrive).
      yaw_torque (1): torque of the yaw actuator, N m.
    Discrete state: integrals (3) of the forward and lateral position error (heading frame, m s) and
    of the yaw error (rad s), each bounded by +-max_integral. Two clocks for them:
      periodic (default, the simulation's): updated every `update_period` (a discrete update, from the
        errors of the command output at that time).
      `per_command` (the hardware loop's, which evaluates the controller once per state message and
        then runs the forced discrete updates): no periodic event; a second group (4) holds the errors
        of the command last latched and its time t_l (s). A command at time t reads the integrals
        advanced by (t - t_l) times those errors (forward Euler over the interval the state was held,
        whatever its length: the same physical time as the periodic clock integrates), and a forced
        discrete update latches them with the errors and time of the command it evaluates (no new
        evaluation: the cached one). Over a clock jump the held errors integrate over the skipped time.
    Non-finite inputs give zero torque (logged and counted in `guard.count`).
    `kinematics`: the plant context it computes kinematics in, shared with the other systems of the
    controller (cache.PlantKinematics); default: one of its own.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex,
                 params: BodyControllerParams | None = None, kinematics: PlantKinematics | None = None,
                 per_command: bool = False):
        super().__init__()
        self.params = params or BodyControllerParams()
        self._plant = plant
        self._instance = instance
        self._kinematics = kinematics or PlantKinematics(plant)
        self._indices = RobotIndices.from_plant(plant, instance)
        self.guard = NonFiniteGuard("BodyController")
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._desired = self.DeclareVectorInputPort("desired_state", DESIRED_SIZE)
        self._drive_force = self.DeclareVectorInputPort("drive_force", 3)
        self._com_offset = self.DeclareVectorInputPort("com_offset", 2)
        self._base_q = self._indices.base_q
        self._base_v = self._indices.nq + self._indices.base_v  # in the plant state
        self._integral = self.DeclareDiscreteState(3)
        self.per_command = per_command
        prerequisites = {self.all_input_ports_ticket(), self.xd_ticket()}
        if per_command:
            self._held = self.DeclareDiscreteState(4)  # errors of the latched command (3), its time (s)
            self.DeclareForcedDiscreteUpdateEvent(self._latch)
            prerequisites.add(self.time_ticket())
        else:
            # A discrete update, as the plant's own step is: both read the same pre-step context, and the
            # integrators reuse the errors of the command that the step applies.
            self.DeclarePeriodicDiscreteUpdateEvent(self.params.update_period, 0.0, self._integrate)
        self._command = declare_object_cache(self, "command", _Command, self._calc_command, prerequisites)
        declare_cached_vector_output(self, "ball_torque", 2, self._command, "ball_torque")
        declare_cached_vector_output(self, "yaw_torque", 1, self._command, "yaw_torque")

    def get_plant_state_input_port(self) -> InputPort:
        """The `plant_state` input port: the plant's state [q; v]."""
        return self.GetInputPort("plant_state")

    def get_desired_state_input_port(self) -> InputPort:
        """The `desired_state` input port: the desired values (DESIRED_SIZE)."""
        return self.GetInputPort("desired_state")

    def get_drive_force_input_port(self) -> InputPort:
        """The `drive_force` input port: the plan's drive force and yaw torque, fed forward (3)."""
        return self.GetInputPort("drive_force")

    def get_com_offset_input_port(self) -> InputPort:
        """The `com_offset` input port: the estimated CoM error (forward, left; heading frame, m)."""
        return self.GetInputPort("com_offset")

    def get_ball_torque_output_port(self) -> OutputPort:
        """The `ball_torque` output port: the ball drive's torque pair (2, N m)."""
        return self.GetOutputPort("ball_torque")

    def get_yaw_torque_output_port(self) -> OutputPort:
        """The `yaw_torque` output port: the yaw actuator's torque (1, N m)."""
        return self.GetOutputPort("yaw_torque")

    def _desired_value(self, context):
        if self._desired.HasValue(context):
            return self._desired.Eval(context)
        return standing_still()

    def _finite_inputs(self, context):
        """(plant state, desired state, CoM offset), or None when any is not finite."""
        state, desired = self._state.Eval(context), self._desired_value(context)
        offset = self._com_offset.Eval(context) if self._com_offset.HasValue(context) else _NO_OFFSET
        return ((state, desired, offset.tolist())
                if self.guard.check(plant_state=state, desired=desired, com_offset=offset) else None)

    # Floats rather than numpy below: on 2-vectors numpy's per-call overhead would be most of this
    # controller's cost.
    def _tracking_errors(self, q_b, desired):
        """(cos yaw, sin yaw, heading-frame position error (forward, left; m), wrapped yaw error (rad))."""
        x, y, yaw = q_b[:3]
        c, s = math.cos(yaw), math.sin(yaw)
        yaw_error = desired[D_YAW] - yaw
        return (c, s, to_heading(c, s, desired[D_POSITION.start] - x, desired[D_POSITION.start + 1] - y),
                math.atan2(math.sin(yaw_error), math.cos(yaw_error)))

    def _lean(self, state, c, s, x, y, offset):
        """The lean (forward, right; rad) about the ball centre, in the heading frame, of the model's CoM
        moved by `offset` (forward, left; heading frame, m)."""
        com_x, com_y, com_z = self._plant.CalcCenterOfMassPositionInWorld(
            self._kinematics.at(state), [self._instance]).tolist()
        forward, left = to_heading(c, s, com_x - x, com_y - y)
        return heading_frame_lean(forward + offset[0], left + offset[1], com_z - self._indices.ball_radius)

    def _integrate(self, context, discrete_state):
        errors = self._command.Eval(context).errors
        if errors is None:  # non-finite inputs: the integrals hold
            return
        p = self.params
        integral = discrete_state.get_mutable_value(self._integral)  # holds the current values
        integral += p.update_period * errors
        # In place, and np.minimum/np.maximum rather than np.clip (the same values), whose Python-level
        # dispatch cost more than the rest of the update.
        np.minimum(np.maximum(integral, -p.max_integral, out=integral), p.max_integral, out=integral)

    def _latch(self, context, discrete_state):
        """per_command: the integrals as the command at this time read them, and its errors, from now."""
        command = self._command.Eval(context)
        discrete_state.get_mutable_vector(self._integral).SetFromVector(command.integral)
        errors = command.errors if command.errors is not None else (0.0, 0.0, 0.0)  # non-finite: they hold
        discrete_state.get_mutable_vector(self._held).SetFromVector([*errors, context.get_time()])

    def _integrals_now(self, context) -> list[float]:
        """The integrals the command at this time uses (see the class: the two clocks)."""
        integral = context.get_discrete_state(self._integral).get_value().tolist()
        if not self.per_command:
            return integral
        *errors, latched = context.get_discrete_state(self._held).get_value().tolist()
        dt, bound = max(0.0, context.get_time() - latched), self.params.max_integral
        return [_clip(i + dt * e, bound) for i, e in zip(integral, errors)]

    def _calc_command(self, context, command):
        command.ball_torque = np.zeros(2)
        command.yaw_torque = np.zeros(1)
        command.errors = None
        command.integral = integral = self._integrals_now(context)
        inputs = self._finite_inputs(context)
        if inputs is None:
            return
        p = self.params
        state, desired, offset = inputs
        q_b, desired = state[self._base_q].tolist(), desired.tolist()
        v_x, v_y, yaw_rate, pitch_rate, roll_rate = state[self._base_v].tolist()
        c, s, (forward_error, left_error), yaw_error = self._tracking_errors(q_b, desired)
        command.errors = np.array([forward_error, left_error, yaw_error])
        forward_velocity_error, left_velocity_error = to_heading(
            c, s, desired[D_VELOCITY.start] - v_x, desired[D_VELOCITY.start + 1] - v_y)
        lean_forward, lean_right = self._lean(state, c, s, q_b[0], q_b[1], offset)
        # Outer PID: forward lean (pitch) drives the ball forward; leaning left (-roll) drives it left.
        correction_forward = (p.position_gain * forward_error + p.velocity_gain * forward_velocity_error
                              + p.position_integral_gain * integral[0])
        correction_left = (p.position_gain * left_error + p.velocity_gain * left_velocity_error
                           + p.position_integral_gain * integral[1])
        command_forward = desired[D_LEAN.start] + _clip(correction_forward, p.max_lean_command)
        command_right = desired[D_LEAN.start + 1] + _clip(-correction_left, p.max_lean_command)
        # Inner PD: torque about +y_H rolls the ball forward, about +x_H rolls it to the right.
        tau_y = (p.lean_gain * (lean_forward - command_forward)
                 + p.lean_rate_gain * (pitch_rate - desired[D_LEAN_RATE.start]))
        tau_x = (p.lean_gain * (lean_right - command_right)
                 + p.lean_rate_gain * (roll_rate - desired[D_LEAN_RATE.start + 1]))
        torque_x, torque_y = c * tau_x - s * tau_y, s * tau_x + c * tau_y  # R_WH (tau_x, tau_y)
        yaw = (p.yaw_gain * yaw_error + p.yaw_integral_gain * integral[2]
               + p.yaw_rate_gain * (desired[D_YAW_RATE] - yaw_rate))
        if self._drive_force.HasValue(context):
            # The drive's force (fx, fy) on the ball is the torque r (-fy, fx) (MouseBallDrive).
            fx, fy, tau_z = self._drive_force.Eval(context)
            radius = self._indices.ball_radius
            torque_x -= radius * fy
            torque_y += radius * fx
            yaw += tau_z
        ball_torque = np.array([_clip(torque_x, p.max_ball_torque), _clip(torque_y, p.max_ball_torque)])
        yaw_torque = np.array([_clip(yaw, p.max_yaw_torque)])
        if self.guard.check(ball_torque=ball_torque, yaw_torque=yaw_torque):  # finite inputs can overflow
            command.ball_torque, command.yaw_torque = ball_torque, yaw_torque


@register_jitable  # a Python function here, and callable from compiled code (the plan follower's)
def heading_frame_lean(forward: float, left: float, up: float) -> tuple[float, float]:
    """The lean (forward in the pitch sense, right in the roll sense; rad) of a CoM at (forward, left,
    up) from the ball centre, heading frame, m."""
    return math.atan2(forward, up), -math.atan2(left, up)


@register_jitable
def to_heading(c: float, s: float, x: float, y: float) -> tuple[float, float]:
    """World (x, y) in the heading frame of the yaw with cosine c and sine s: R_WH^T (x, y)."""
    return c * x + s * y, -s * x + c * y


_NO_OFFSET = np.zeros(2)


def _clip(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


class _Command:
    """The cached command, and the tracking errors the integrators integrate (None: inputs not finite)."""

    def __init__(self):
        self.ball_torque = np.zeros(2)
        self.yaw_torque = np.zeros(1)
        self.errors: np.ndarray | None = None  # forward, left position error (m), yaw error (rad)
        self.integral: list[float] = [0.0, 0.0, 0.0]  # the integrals it used (m s, m s, rad s)
