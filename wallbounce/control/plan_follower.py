"""From the hybrid MPC's plan to the low-level controllers' desired values (paper Fig. 4)."""

import math

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.control.arm_controller import ArmControllerParams
from wallbounce.control.body_controller import (
    D_LEAN,
    D_LEAN_RATE,
    D_POSITION,
    D_VELOCITY,
    D_YAW,
    D_YAW_RATE,
    DESIRED_SIZE,
    heading_frame_lean,
    standing_still,
    to_heading,
)
from wallbounce.control.cache import declare_cached_vector_output, declare_object_cache
from wallbounce.model import layout, srb, srb_compiled
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.mpc.plan import Plan, knot_before, linear_at
from wallbounce.optim import compiled_algebra


@numba.njit(cache=True)
def com_lean(euler: np.ndarray, com_B: np.ndarray) -> tuple[float, float]:
    """The CoM's lean (forward, right) in the heading frame, rad, for ZYX angles (3,): BodyController's
    lean, from a body orientation instead of a plant state."""
    x, y, z = compiled_algebra.matrix_vector(srb_compiled.rotation_zyx_one(euler), com_B)
    forward, left = to_heading(math.cos(euler[0]), math.sin(euler[0]), x, y)
    return heading_frame_lean(forward, left, z)


@numba.njit(cache=True)
def desired_values(times, states, inputs, contact_forces, com_B, inertia_B, effective_mass, upper_mass, t,
                   arm_lead_time, axes, shoulder, elbow, wrist):
    """PlanFollower's outputs from a plan's arrays (times (K,), states (K, 16), inputs (K, m),
    contact_forces (K, 6)) at time t, for the SRB model with these SrbParameters fields and its arms'
    srb.ArmKinematics arrays: (desired_state (10), desired_arm_positions (6), contact_force (6),
    drive_force (3)), as its ports document them (an arm pushing into its contact read arm_lead_time
    ahead: `PlanFollower`).
    Compiled: in numpy, per-call overhead on these few maps of one state dominates at the plant's rate."""
    x = linear_at(times, states, t)
    qdot = srb_compiled.base_velocity_compiled(com_B, inertia_B, effective_mass, upper_mass, x)
    desired = np.empty(DESIRED_SIZE)
    desired[_D_POSITION], desired[_D_POSITION + 1] = x[_POSITION], x[_POSITION + 1]
    desired[_D_VELOCITY], desired[_D_VELOCITY + 1] = qdot[0], qdot[1]
    desired[_D_LEAN], desired[_D_LEAN + 1] = com_lean(x[_EULER:_EULER + 3], com_B)
    desired[_D_LEAN_RATE], desired[_D_LEAN_RATE + 1] = qdot[3], qdot[4]
    desired[D_YAW], desired[D_YAW_RATE] = x[_EULER], qdot[2]
    k = knot_before(times, t)  # the input and the force are held over each stage
    force = contact_forces[k].copy()
    arms = x[_ARMS:_ARMS + 6].copy()
    if arm_lead_time > 0.0:
        ahead = linear_at(times, states, t + arm_lead_time)
        R_T = srb_compiled.rotation_zyx_one(x[_EULER:_EULER + 3]).T
        for arm in range(2):
            j = 3 * arm
            force_B = compiled_algebra.matrix_vector(R_T, force[j:j + 3])
            now, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], arms[j:j + 3])
            later, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm],
                                                ahead[_ARMS + j:_ARMS + j + 3])
            if np.sum((later - now) * force_B) < 0.0:  # the hand moving against its contact force
                arms[j:j + 3] = ahead[_ARMS + j:_ARMS + j + 3]
    return desired, arms, force, inputs[k, _IMBD:_IMBD + 3].copy()


# Slices' starts as ints, which numba compiles in as constants.
_D_POSITION, _D_VELOCITY, _D_LEAN, _D_LEAN_RATE = D_POSITION.start, D_VELOCITY.start, D_LEAN.start, D_LEAN_RATE.start


_POSITION, _EULER, _ARMS = layout.POSITION.start, layout.EULER.start, layout.ARM_POSITIONS.start


_IMBD = layout.HybridInput.IMBD.start  # both MPCs' inputs start with f_IMBD


class PlanFollower(LeafSystem):
    """Reads the plan at the current time into desired values for BodyController and ArmController.

    Input ports:
      plan (abstract Plan): an MPC's plan: the hybrid MPC's, or the contact-implicit MPC's alone.
      x (16): the MPC state, for the fallback.
    Output ports:
      desired_state (10): BodyController's desired_state (position, velocity, CoM lean and its rate,
        yaw, yaw rate) from the plan's state at t.
      desired_arm_positions (6): the plan's q_j at t, rad; an arm whose hand the plan moves (in the body
        frame) against its contact force, pushing into its contact, the plan's at t + arm_lead_time.
      contact_force (6): the plan's wall force on each hand at t, held over each stage (world, N).
      drive_force (3): the plan's f_IMBD at t (its input's drive force on the ball, world N, and yaw
        torque, N m), held over each stage.
    With no plan covering t (none yet, or one that ended more than `stale_after` s ago), or a
    non-finite one, the outputs are the safe fallback: stand where x is, arms nominal, no force.

    `arm_lead_time` (s, >= 0; a negative or non-finite one raises ValueError): how far ahead of t a
    pushing arm's angles are read. ArmController's impedance damps the hand towards zero velocity in
    the body frame (eq. 23): a hand held on a wall while the body moves away from it (the arm
    extending into its push) pushes with damping x v less than planned, and reading the plan
    damping / stiffness ahead cancels that to first order (`impedance_lead_time`; the builder passes
    it). Measured on obstacle_avoidance.yaml: the swerve's push delivered 3-12 N of its planned
    25-30 N without it. Only then: an arm moving with its force (the body approaching the wall: a
    brace) keeps the damping's help, and leading every arm let the leaning wall's column strike the
    wall (CHANGELOG.md); a free arm is followed as planned.
    """

    def __init__(self, model: srb.SrbParameters, stale_after: float = 0.1, arm_lead_time: float = 0.0):
        super().__init__()
        if not (np.isfinite(arm_lead_time) and arm_lead_time >= 0.0):
            raise ValueError(f"PlanFollower: arm_lead_time must be finite and non-negative, got {arm_lead_time}")
        self._model = model
        self._stale_after = stale_after
        self.arm_lead_time = float(arm_lead_time)
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(Plan.empty()))
        self._x = self.DeclareVectorInputPort("x", layout.STATE_SIZE)
        self._desired_values(_STILL_PLAN, 0.0)  # compiles it (or loads it from numba's cache) now, not mid-run
        # One evaluation of the plan per time step, shared by the four outputs.
        self._values = declare_object_cache(self, "desired values", _Desired, self._calc_values,
                                            {self.all_input_ports_ticket(), self.time_ticket()})
        declare_cached_vector_output(self, "desired_state", DESIRED_SIZE, self._values, "state")
        declare_cached_vector_output(self, "desired_arm_positions", 6, self._values, "arm_positions")
        declare_cached_vector_output(self, "contact_force", 6, self._values, "contact_force")
        declare_cached_vector_output(self, "drive_force", 3, self._values, "drive_force")

    def get_plan_input_port(self) -> InputPort:
        """The `plan` input port: the plan to follow (abstract Plan)."""
        return self.GetInputPort("plan")

    def get_x_input_port(self) -> InputPort:
        """The `x` input port: the MPC state x (16)."""
        return self.GetInputPort("x")

    def get_desired_state_output_port(self) -> OutputPort:
        """The `desired_state` output port: the body controller's desired values."""
        return self.GetOutputPort("desired_state")

    def get_desired_arm_positions_output_port(self) -> OutputPort:
        """The `desired_arm_positions` output port: q_j desired (6, rad)."""
        return self.GetOutputPort("desired_arm_positions")

    def get_contact_force_output_port(self) -> OutputPort:
        """The `contact_force` output port: the hands' planned contact forces (2 x 3, world, N)."""
        return self.GetOutputPort("contact_force")

    def get_drive_force_output_port(self) -> OutputPort:
        """The `drive_force` output port: the plan's drive force and yaw torque (3)."""
        return self.GetOutputPort("drive_force")

    def _usable_plan(self, context) -> Plan | None:
        plan = self._plan.Eval(context) if self._plan.HasValue(context) else None
        t = context.get_time()
        if plan is None or plan.num_knots == 0 or t > plan.end_time + self._stale_after:
            return None
        if not plan.is_finite:
            return None
        return plan

    def _desired_values(self, plan: Plan, t: float) -> tuple:
        model = self._model
        return desired_values(plan.times, plan.states, plan.inputs, plan.contact_forces.reshape(-1, 6),
                              model.com_B, model.inertia_B, model.effective_mass, model.upper_mass, t,
                              self.arm_lead_time, model.arms.axes, model.arms.shoulder, model.arms.elbow,
                              model.arms.wrist)

    def _calc_values(self, context, values):
        plan = self._usable_plan(context)
        if plan is None:
            x = self._x.Eval(context)
            position = x[layout.POSITION] if np.all(np.isfinite(x)) else np.zeros(2)
            yaw = x[layout.YAW] if np.isfinite(x[layout.YAW]) else 0.0
            values.state = standing_still(position, yaw)
            values.arm_positions = NOMINAL_ARM_POSITIONS.copy()
            values.contact_force = np.zeros(6)
            values.drive_force = np.zeros(3)
            return
        values.state, values.arm_positions, values.contact_force, values.drive_force = self._desired_values(
            plan, context.get_time())


def impedance_lead_time(params: ArmControllerParams) -> float:
    """The lag (s) with which ArmController's impedance follows a steadily moving reference: damping /
    stiffness (K (p~ - p) = D v in the steady state), the mean over the body axes with a stiffness;
    0 with none."""
    stiffness, damping = np.asarray(params.stiffness, float), np.asarray(params.damping, float)
    stiff = stiffness > 0.0
    return float(np.mean(damping[stiff] / stiffness[stiff])) if stiff.any() else 0.0


# Two knots of standing still, with a hybrid plan's input size: the types the compiled code sees.
_STILL_PLAN = Plan(times=np.array([0.0, 1.0]), states=np.zeros((2, layout.STATE_SIZE)),
                   inputs=np.zeros((2, layout.HybridInput.SIZE)), contact_forces=np.zeros((2, 2, 3)),
                   normal_forces=np.zeros((2, 2)), hand_positions=np.zeros((2, 2, 3)))


class _Desired:
    """Cached outputs of one PlanFollower evaluation."""

    def __init__(self):
        self.state = np.zeros(DESIRED_SIZE)
        self.arm_positions = NOMINAL_ARM_POSITIONS.copy()
        self.contact_force = np.zeros(6)
        self.drive_force = np.zeros(3)
