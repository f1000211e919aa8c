"""ArmController: task-space impedance plus contact-force feed-forward (paper VI-E, eq. 22-24)."""


import dataclasses

import numba
import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import BasicVector, InputPort, LeafSystem, OutputPort

from wallbounce.contact.geometry import Environment
from wallbounce.control.cache import PlantKinematics
from wallbounce.control.safety import NonFiniteGuard
from wallbounce.model import srb, srb_compiled
from wallbounce.model.bounds import bounded, non_negative, positive
from wallbounce.model.robot import END_EFFECTOR_BODIES, NOMINAL_ARM_POSITIONS, RobotIndices
from wallbounce.optim import compiled_algebra


@dataclasses.dataclass
class ArmControllerParams:
    """Impedance gains (body frame, the same for both arms)."""

    stiffness: list[float] = non_negative(default_factory=lambda: [400.0, 400.0, 400.0], lengths=(3,))  # N/m
    damping: list[float] = non_negative(default_factory=lambda: [25.0, 25.0, 25.0], lengths=(3,))  # N s/m
    # The paper's law has no gravity term; with 1.15 kg arms and these gains the hands would sag by
    # about 3 cm, so the arms' own weight is compensated (from the plant) on top of eq. 24.
    compensate_gravity: bool = True
    # Soft touch-downs (with walls given): the planned contact force is fed forward in full only once
    # the hand touches (its sphere's gap to the nearest wall at most 0), none while it is engage_distance
    # or further off, linearly between, so that the arm does not push the hand into the wall before it
    # has arrived. None (the default): always in full (the paper's eq. 24); on, the hands met the walls
    # more slowly, but later, and obstacle_avoidance.yaml's swerve then took a hand into the box
    # (docs/benchmarks/robust_mpc_checks.json).
    engage_distance: float | None = bounded(None, low=0.0, note="m; null: force fed forward always")
    # Within approach_distance of a wall (m), a hand moving towards it faster than approach_speed
    # (m/s) is held back along the normal by approach_damping (N s/m) times the excess; 0: off.
    approach_distance: float = non_negative(0.05)
    approach_speed: float = positive(0.1)
    approach_damping: float = non_negative(0.0)


class ArmController(LeafSystem):
    """Joint torques tau_i = J_i^T (f_imp,i - f_c,i) (+ the arm's gravity torques), for both arms.

    f_imp = K_p (B p~ - B p) + K_d (0 - B pdot) is eq. 23 in the body frame B, with the reference hand
    position B p~ = FK(q~_j) from the desired joint angles (eq. 22). `f_c` is the force the wall is to
    exert on the hand (the MPC's convention, eq. 17): to receive it the hand pushes with -f_c, hence
    the minus sign where the paper's eq. 24, which writes the force the arm applies, has a plus.
    The hands' kinematics are the plant's arm joints (srb.ArmKinematics, read from the plant) in one
    compiled function (`impedance_torques`); the gravity torques are the plant's.

    Input ports:
      plant_state (nq + nv): the plant's positions and velocities.
      desired_arm_positions (6): q~_j, rad, ARM_JOINTS order. Unconnected: NOMINAL_ARM_POSITIONS.
      contact_force (6): desired wall force on the left then right hand, world frame, N.
        Unconnected: zero.
    Output port:
      arm_torque (6): joint torques, N m, ARM_JOINTS order, within the actuators' effort limits.
    Non-finite inputs (or a non-finite result) give zero torque (logged and counted in `guard.count`).
    `kinematics`: the plant context it computes the gravity torques in, shared with the other systems of
    the controller (cache.PlantKinematics); default: one of its own.
    `environment`: the walls the hands touch. Given, with soft touch-downs on in `params`, the planned
    force of a hand is fed forward by its gap (`touch_down_forces`: only once the hand has arrived) and
    a hand approaching a wall fast is damped along the normal (engage_distance, approach_*); else
    eq. 24 as written.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex,
                 params: ArmControllerParams | None = None, kinematics: PlantKinematics | None = None,
                 environment: Environment | None = None):
        super().__init__()
        self.params = params or ArmControllerParams()
        self._plant = plant
        self._kinematics = kinematics or PlantKinematics(plant)
        idx = self._indices = RobotIndices.from_plant(plant, instance)
        self._arms = srb.ArmKinematics.from_plant(plant, instance)
        self.guard = NonFiniteGuard("ArmController")
        self._effort_limits = np.array([plant.get_joint_actuator(i).effort_limit()
                                        for i in plant.GetJointActuatorIndices(instance)])[idx.arm_actuators]
        self._negative_effort_limits = -self._effort_limits
        self._zeros = np.zeros(6)
        self._zeros.setflags(write=False)
        # The gains as arrays once, not converted from lists at every call.
        self._stiffness = np.array(self.params.stiffness, float)
        self._damping = np.array(self.params.damping, float)
        # Plant-state indices of the arm joints' positions and velocities and of the body's ZYX angles.
        self._arm_q, self._arm_v, self._euler = idx.arm_q, idx.nq + idx.arm_v, idx.base_q[2:5]
        soft = self.params.engage_distance is not None or self.params.approach_damping > 0.0
        self._environment = environment if soft and environment is not None and environment.walls else None
        self._hands = [plant.GetBodyByName(name, instance) for name in END_EFFECTOR_BODIES]
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._desired = self.DeclareVectorInputPort("desired_arm_positions", 6)
        self._force = self.DeclareVectorInputPort("contact_force", 6)
        self.DeclareVectorOutputPort("arm_torque", 6, self._calc_torque)
        # Compiled (or loaded from numba's cache) now, not mid-run: for a port's force, and for none.
        for force_W in (np.zeros(6), self._zeros):
            self._impedance_torques(np.zeros(plant.num_multibody_states()), NOMINAL_ARM_POSITIONS, force_W)

    def get_plant_state_input_port(self) -> InputPort:
        """The `plant_state` input port: the plant's state [q; v]."""
        return self.GetInputPort("plant_state")

    def get_desired_arm_positions_input_port(self) -> InputPort:
        """The `desired_arm_positions` input port: q_j desired (6, rad)."""
        return self.GetInputPort("desired_arm_positions")

    def get_contact_force_input_port(self) -> InputPort:
        """The `contact_force` input port: the hands' planned contact forces (2 x 3, world, N)."""
        return self.GetInputPort("contact_force")

    def get_arm_torque_output_port(self) -> OutputPort:
        """The `arm_torque` output port: the arm joints' torques (6, N m)."""
        return self.GetOutputPort("arm_torque")

    def _impedance_torques(self, state, desired, force_W) -> np.ndarray:
        k = self._arms
        return impedance_torques(state[self._arm_q], state[self._arm_v], desired, state[self._euler], force_W,
                                 self._stiffness, self._damping, k.axes, k.shoulder, k.elbow, k.wrist)

    def hand_gaps(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gap (2,), e_n (2, 3), normal velocity (2,)) of each hand's sphere against the environment at
        plant state `state`: the gap to the nearest wall (m), its normal (world) and the hand centre's
        velocity along it (m/s; negative: towards the wall)."""
        context = self._kinematics.at(state)
        centres = np.array([self._plant.EvalBodyPoseInWorld(context, b).translation() for b in self._hands])
        velocity = np.array([self._plant.EvalBodySpatialVelocityInWorld(context, b).translational()
                             for b in self._hands])
        gap, e_n, _ = self._environment.sphere_contact(centres, self._arms.hand_radius)
        return gap, e_n, np.sum(velocity * e_n, axis=1)

    def touch_down_forces(self, state: np.ndarray, force_W: np.ndarray) -> np.ndarray:
        """The wall forces (6, world, N) the arms act on at `state` in place of the planned `force_W`:
        each hand's planned force times its engagement, clip((engage_distance - gap) / engage_distance,
        0, 1) (1 with no engage_distance), less approach_damping (v_in - approach_speed) e_n for a hand
        within approach_distance moving towards the wall at v_in > approach_speed (the arm then pulls
        it back: it acts against the force it is given)."""
        p = self.params
        gap, e_n, v_n = self.hand_gaps(state)
        forces = np.array(force_W, float).reshape(2, 3)
        if p.engage_distance is not None:
            engaged = 1.0 - gap / p.engage_distance if p.engage_distance > 0 else (gap <= 0.0).astype(float)
            forces *= np.clip(engaged, 0.0, 1.0)[:, None]
        excess = np.where(gap < p.approach_distance, np.maximum(-v_n - p.approach_speed, 0.0), 0.0)
        forces -= (p.approach_damping * excess)[:, None] * e_n
        return forces.ravel()

    def _calc_torque(self, context, output: BasicVector):
        state = self._state.Eval(context)
        desired = self._desired.Eval(context) if self._desired.HasValue(context) else NOMINAL_ARM_POSITIONS
        force_W = self._force.Eval(context) if self._force.HasValue(context) else self._zeros
        if not self.guard.check(plant_state=state, desired_arm_positions=desired, contact_force=force_W):
            output.SetFromVector(self._zeros)
            return
        if self._environment is not None:
            force_W = self.touch_down_forces(state, force_W)
        torque = self._impedance_torques(state, desired, force_W)
        if self.params.compensate_gravity:
            torque -= self._plant.CalcGravityGeneralizedForces(self._kinematics.at(state))[self._indices.arm_v]
        # np.minimum/np.maximum rather than np.clip: the same values (NaN included), np.clip's Python-level
        # dispatch cost several times more on a 6-vector.
        arm_torque = np.minimum(np.maximum(torque, self._negative_effort_limits), self._effort_limits)
        if not self.guard.check(arm_torque=arm_torque):  # finite inputs can still overflow
            arm_torque = self._zeros
        output.SetFromVector(arm_torque)


@numba.njit(cache=True)
def impedance_torques(arm_q, arm_v, desired, euler, force_W, stiffness, damping, axes, shoulder, elbow, wrist):
    """Both arms' joint torques (6,) J^T (K (FK(q~) - FK(q)) - D J v - R_WB^T f_c), without gravity:
    joint angles q, velocities v and desired angles q~ (6, ARM_JOINTS order), the body's ZYX angles
    (3,), the wall's force on each hand f_c (6, world, N), the body-frame gains (3,) and the arms'
    srb.ArmKinematics arrays. FK and J = dFK/dq are srb_compiled.arm_in_body's: the hand centre in the body
    frame and its Jacobian, which the plant's give too (tests/test_shared_kinematics.py compares them)."""
    R_T = srb_compiled.rotation_zyx_one(euler).T
    torques = np.empty(6)
    for arm in range(2):
        joints = slice(3 * arm, 3 * arm + 3)
        p, J = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], arm_q[joints])
        p_reference, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], desired[joints])
        force_B = (stiffness * (p_reference - p) - damping * compiled_algebra.matrix_vector(J, arm_v[joints])
                   - compiled_algebra.matrix_vector(R_T, force_W[joints]))
        torques[joints] = compiled_algebra.matrix_vector(J.T, force_B)
    return torques
