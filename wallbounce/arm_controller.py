"""ArmController: task-space impedance plus contact-force feed-forward (paper VI-E, eq. 22-24)."""


import dataclasses

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, LeafSystem

from wallbounce.cache import PlantKinematics
from wallbounce.robot import END_EFFECTOR_BODIES, NOMINAL_ARM_POSITIONS, RobotIndices
from wallbounce.safety import NonFiniteGuard


@dataclasses.dataclass
class ArmControllerParams:
    """Impedance gains (body frame, the same for both arms)."""

    stiffness: list[float] = dataclasses.field(default_factory=lambda: [400.0, 400.0, 400.0])  # N/m
    damping: list[float] = dataclasses.field(default_factory=lambda: [25.0, 25.0, 25.0])  # N s/m
    # The paper's law has no gravity term; with 1.15 kg arms and these gains the hands would sag by
    # about 3 cm, so the arms' own weight is compensated (from the plant) on top of eq. 24.
    compensate_gravity: bool = True


class ArmController(LeafSystem):
    """Joint torques tau_i = J_i^T (f_imp,i - f_c,i) (+ the arm's gravity torques), for both arms.

    f_imp = K_p (B p~ - B p) + K_d (0 - B pdot) is eq. 23 in the body frame B, with the reference hand
    position B p~ = FK(q~_j) from the desired joint angles (eq. 22). `f_c` is the force the wall is to
    exert on the hand (the MPC's convention, eq. 17): to receive it the hand pushes with -f_c, hence
    the minus sign where the paper's eq. 24, which writes the force the arm applies, has a plus.

    Input ports:
      plant_state (nq + nv): the plant's positions and velocities.
      desired_arm_positions (6): q~_j, rad, ARM_JOINTS order. Unconnected: NOMINAL_ARM_POSITIONS.
      contact_force (6): desired wall force on the left then right hand, world frame, N.
        Unconnected: zero.
    Output port:
      arm_torque (6): joint torques, N m, ARM_JOINTS order, within the actuators' effort limits.
    Non-finite inputs (or a non-finite result) give zero torque (logged and counted in `guard.count`).
    `kinematics`: the plant context it computes kinematics in, shared with the other systems of the
    controller (cache.PlantKinematics); default: one of its own.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex,
                 params: ArmControllerParams | None = None, kinematics: PlantKinematics | None = None):
        super().__init__()
        self.params = params or ArmControllerParams()
        self._plant = plant
        self._kinematics = kinematics or PlantKinematics(plant)
        self._reference_context = plant.CreateDefaultContext()
        self._indices = RobotIndices.from_plant(plant, instance)
        self._body_frame = plant.GetBodyByName("body", instance).body_frame()
        self._hand_frames = [plant.GetBodyByName(n, instance).body_frame() for n in END_EFFECTOR_BODIES]
        self.guard = NonFiniteGuard("ArmController")
        self._effort_limits = np.array([plant.get_joint_actuator(i).effort_limit()
                                        for i in plant.GetJointActuatorIndices(instance)])[self._indices.arm_actuators]
        self._negative_effort_limits = -self._effort_limits
        self._zeros = np.zeros(6)
        self._zeros.setflags(write=False)
        self._origin = self._zeros[:3]  # of each hand's frame: the point whose Jacobian is taken
        # The gains as arrays once: converting the lists took a tenth of a call.
        self._stiffness = np.array(self.params.stiffness, float)
        self._damping = np.array(self.params.damping, float)
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._desired = self.DeclareVectorInputPort("desired_arm_positions", 6)
        self._force = self.DeclareVectorInputPort("contact_force", 6)
        self.DeclareVectorOutputPort("arm_torque", 6, self._calc_torque)

    def _calc_torque(self, context, output: BasicVector):
        state = self._state.Eval(context)
        desired = self._desired.Eval(context) if self._desired.HasValue(context) else NOMINAL_ARM_POSITIONS
        force_W = self._force.Eval(context) if self._force.HasValue(context) else self._zeros
        if not self.guard.check(plant_state=state, desired_arm_positions=desired, contact_force=force_W):
            output.SetFromVector(self._zeros)
            return
        plant, idx, body = self._plant, self._indices, self._body_frame
        plant_context = self._kinematics.at(state)
        reference_q = state[: idx.nq].copy()
        reference_q[idx.arm_q] = desired
        plant.SetPositions(self._reference_context, reference_q)
        R_WB = body.CalcPoseInWorld(plant_context).rotation().matrix()
        # Both arms at once, arm-major: p (2, 3), J (6, nv), body frame.
        left, right = self._hand_frames
        p_BH = np.array([left.CalcPose(plant_context, body).translation(),
                         right.CalcPose(plant_context, body).translation()])
        p_BH_ref = np.array([left.CalcPose(self._reference_context, body).translation(),
                             right.CalcPose(self._reference_context, body).translation()])
        J_BH = np.concatenate([plant.CalcJacobianTranslationalVelocity(
            plant_context, JacobianWrtVariable.kV, hand, self._origin, body, body) for hand in self._hand_frames])
        f_imp = self._stiffness * (p_BH_ref - p_BH) - self._damping * (J_BH @ state[idx.nq:]).reshape(2, 3)
        f_c = force_W.reshape(2, 3) @ R_WB  # each row R_WB^T f_W
        torque = (f_imp - f_c).reshape(6) @ J_BH
        if self.params.compensate_gravity:
            torque -= plant.CalcGravityGeneralizedForces(plant_context)
        # np.minimum/np.maximum rather than np.clip: the same values (NaN included), np.clip's Python-level
        # dispatch cost several times more on a 6-vector.
        arm_torque = np.minimum(np.maximum(torque[idx.arm_v], self._negative_effort_limits), self._effort_limits)
        if not self.guard.check(arm_torque=arm_torque):  # finite inputs can still overflow
            arm_torque = self._zeros
        output.SetFromVector(arm_torque)
