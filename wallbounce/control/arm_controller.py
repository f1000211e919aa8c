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
    # Soft touch-downs (with walls given; each part off on its own). Braking: a hand whose normal speed
    # towards a wall exceeds the braking profile v_b(g) = braking_speed + sqrt(2 braking_deceleration g)
    # at its sphere's gap g is held back along the normal by braking_damping times the excess, so that
    # it slows at about braking_deceleration to meet the wall at braking_speed, and its impedance's
    # push towards the wall is dropped meanwhile (the plan's hand, which the impedance pulls towards,
    # reaches the wall at the contact's start wherever the measured hand is). The deceleration matches
    # the hybrid MPC's (contact.touch_down_deceleration), so that the arm does not slow a hand the plan
    # lets arrive. The damping sets how closely the hand follows the profile: it lags by about its
    # deceleration times m / braking_damping (m: the hand's effective mass, a few kg against a wall),
    # and a touch-down's one-step force grows steeply with the speed left (CHANGELOG.md). It acts one
    # way only: it pulls a hand back while it is faster than the profile, never pushes it. 0: off.
    braking_speed: float = non_negative(0.02)  # m/s
    braking_deceleration: float = positive(20.0)  # m/s^2
    braking_damping: float = non_negative(1200.0)  # N s/m
    # Force ramp: the planned contact force is fed forward only while the hand touches (from its
    # sphere's gap at most touch_gap until it is more than release_gap), ramped in linearly over
    # force_ramp_time from the touch-down, so that the arm neither pushes the hand into the wall before
    # it arrives nor strikes it with the full force at once. None: always in full (eq. 24 as written).
    force_ramp_time: float | None = bounded(0.03, low=0.0, note="s; null: the force always in full")
    touch_gap: float = non_negative(0.003)  # m
    release_gap: float = non_negative(0.01)  # m
    # s, the period at which touch-downs are detected (the plant's step)
    update_period: float = bounded(0.001, low=1e-5, high=0.1, note="at most 10^5 updates a simulated second")

    def problems(self):
        if self.release_gap < self.touch_gap:
            yield "release_gap", f"must not be less than touch_gap ({self.touch_gap})"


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
    Discrete state: touch_down_time (2): the time (s) each hand's current touch began (it touches from
    its sphere's gap at most `touch_gap` until more than `release_gap`), inf while it does not; the
    force ramp reads it. Two clocks, as BodyController's: updated every `update_period` (default, the
    simulation's), or `per_command` (the hardware loop's) at each forced discrete update, from the
    state of the command it latches.
    Non-finite inputs (or a non-finite result) give zero torque (logged and counted in `guard.count`);
    a non-finite state leaves the touch-down times as they were.
    `kinematics`: the plant context it computes the gravity torques in, shared with the other systems of
    the controller (cache.PlantKinematics); default: one of its own.
    `environment`: the walls the hands touch. Given (with walls), the soft touch-downs of `params` act:
    a hand approaching a wall faster than the braking profile is damped along the normal, and the
    planned force of a hand is fed forward only while it touches, ramped in from its touch-down
    (`touch_down_forces`); else eq. 24 as written.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex,
                 params: ArmControllerParams | None = None, kinematics: PlantKinematics | None = None,
                 environment: Environment | None = None, per_command: bool = False):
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
        self._environment = environment if environment is not None and environment.walls else None
        self._hands = [plant.GetBodyByName(name, instance) for name in END_EFFECTOR_BODIES]
        self._state = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._desired = self.DeclareVectorInputPort("desired_arm_positions", 6)
        self._force = self.DeclareVectorInputPort("contact_force", 6)
        self._touch_down = self.DeclareDiscreteState(np.full(2, np.inf))
        self.per_command = per_command
        if self._environment is not None and self.params.force_ramp_time is not None:
            if per_command:
                self.DeclareForcedDiscreteUpdateEvent(self._track_touch_downs)
            else:
                self.DeclarePeriodicDiscreteUpdateEvent(self.params.update_period, 0.0, self._track_touch_downs)
        self.DeclareVectorOutputPort("arm_torque", 6, self._calc_torque)
        # Compiled (or loaded from numba's cache) now, not mid-run: for a port's force and braking
        # normals (writable arrays), and for none (the read-only zeros).
        for force_W, braking_W in ((np.zeros(6), np.zeros(6)), (self._zeros, None)):
            self._impedance_torques(np.zeros(plant.num_multibody_states()), NOMINAL_ARM_POSITIONS, force_W, braking_W)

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

    def _impedance_torques(self, state, desired, force_W, braking_W=None) -> np.ndarray:
        k = self._arms
        return impedance_torques(state[self._arm_q], state[self._arm_v], desired, state[self._euler], force_W,
                                 self._zeros if braking_W is None else braking_W,
                                 self._stiffness, self._damping, k.axes, k.shoulder, k.elbow, k.wrist)

    def hand_gaps(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gap (2,), e_n (2, 3), normal velocity (2,)) of each hand's sphere against the environment at
        plant state `state`: the gap to the nearest wall (m), its normal (world, out of the wall) and
        the hand centre's world velocity along it (m/s; negative: towards the wall)."""
        context = self._kinematics.at(state)
        centres = np.array([self._plant.EvalBodyPoseInWorld(context, b).translation() for b in self._hands])
        velocity = np.array([self._plant.EvalBodySpatialVelocityInWorld(context, b).translational()
                             for b in self._hands])
        gap, e_n, _ = self._environment.sphere_contact(centres, self._arms.hand_radius)
        return gap, e_n, np.sum(velocity * e_n, axis=1)

    def get_touch_down_time(self, context) -> np.ndarray:
        """The touch-down times (2, s; inf: not touching) held in `context` (see the class)."""
        return context.get_discrete_state(self._touch_down).get_value()

    def touch_down_times(self, gap: np.ndarray, previous: np.ndarray, time: float) -> np.ndarray:
        """The touch-down times (2, s) at `time` of hands at `gap` (2, m) that held `previous`: a hand
        at most touch_gap off the wall keeps its time, or starts one now if it had none (inf); one more
        than release_gap off has none; one between keeps what it had."""
        p = self.params
        return np.where(gap <= p.touch_gap, np.where(np.isinf(previous), time, previous),
                        np.where(gap > p.release_gap, np.inf, previous))

    def _track_touch_downs(self, context, discrete_state):
        state = self._state.Eval(context)
        if not np.all(np.isfinite(state)):  # the torque's guard logs it; the times hold
            return
        gap, _, _ = self.hand_gaps(state)
        discrete_state.get_mutable_vector(self._touch_down).SetFromVector(
            self.touch_down_times(gap, self.get_touch_down_time(context), context.get_time()))

    def braking_speed(self, gap: np.ndarray) -> np.ndarray:
        """The braking profile (m/s) at sphere gaps `gap` (m): braking_speed + sqrt(2 braking_deceleration
        max(gap, 0)), the speed from which a hand braking at braking_deceleration meets the wall at
        braking_speed."""
        p = self.params
        return p.braking_speed + np.sqrt(2.0 * p.braking_deceleration * np.maximum(gap, 0.0))

    def force_ramp(self, touch_down_time: np.ndarray, time: float) -> np.ndarray:
        """The share (2,) of each hand's planned force fed forward at `time` (s) after its touch-down at
        `touch_down_time` (2, s; inf: none): (time - touch_down_time) / force_ramp_time in [0, 1] (a
        step at the touch-down for a ramp time of 0); 1 with no ramp (force_ramp_time None)."""
        ramp = self.params.force_ramp_time
        if ramp is None:
            return np.ones(2)
        elapsed = time - np.asarray(touch_down_time, float)
        if ramp <= 0.0:
            return (elapsed >= 0.0).astype(float)
        return np.clip(elapsed / ramp, 0.0, 1.0)

    def touch_down_forces(self, state: np.ndarray, force_W: np.ndarray, time: float,
                          touch_down_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(forces (6, world, N), braking normals (6, world)) at `state` and `time` (s): the wall
        forces the arms act on in place of the planned `force_W` (each hand's planned force times its
        `force_ramp` from `touch_down_time`, 2, s, less braking_damping (v_in - braking_speed(gap)) e_n
        for a hand moving towards the wall at v_in faster than the braking profile: the arm then pulls
        it back, as it acts against the force it is given), and for each such braking hand its wall's
        normal e_n (zero for the others), along which its impedance does not push it towards the wall
        (`impedance_torques`)."""
        gap, e_n, v_n = self.hand_gaps(state)
        forces = np.array(force_W, float).reshape(2, 3) * self.force_ramp(touch_down_time, time)[:, None]
        excess = np.maximum(-v_n - self.braking_speed(gap), 0.0)
        forces -= (self.params.braking_damping * excess)[:, None] * e_n
        braking = (excess > 0.0) & (self.params.braking_damping > 0.0)
        return forces.ravel(), np.where(braking[:, None], e_n, 0.0).ravel()

    def _calc_torque(self, context, output: BasicVector):
        state = self._state.Eval(context)
        desired = self._desired.Eval(context) if self._desired.HasValue(context) else NOMINAL_ARM_POSITIONS
        force_W = self._force.Eval(context) if self._force.HasValue(context) else self._zeros
        if not self.guard.check(plant_state=state, desired_arm_positions=desired, contact_force=force_W):
            output.SetFromVector(self._zeros)
            return
        braking_W = None
        if self._environment is not None:
            force_W, braking_W = self.touch_down_forces(state, force_W, context.get_time(),
                                                        self.get_touch_down_time(context))
        torque = self._impedance_torques(state, desired, force_W, braking_W)
        if self.params.compensate_gravity:
            torque -= self._plant.CalcGravityGeneralizedForces(self._kinematics.at(state))[self._indices.arm_v]
        # np.minimum/np.maximum rather than np.clip: the same values (NaN included), np.clip's Python-level
        # dispatch cost several times more on a 6-vector.
        arm_torque = np.minimum(np.maximum(torque, self._negative_effort_limits), self._effort_limits)
        if not self.guard.check(arm_torque=arm_torque):  # finite inputs can still overflow
            arm_torque = self._zeros
        output.SetFromVector(arm_torque)


@numba.njit(cache=True)
def impedance_torques(arm_q, arm_v, desired, euler, force_W, braking_W, stiffness, damping, axes, shoulder, elbow,
                      wrist):
    """Both arms' joint torques (6,) J^T (f_imp - R_WB^T f_c), without gravity, f_imp = K (FK(q~) - FK(q))
    - D J v: joint angles q, velocities v and desired angles q~ (6, ARM_JOINTS order), the body's ZYX
    angles (3,), the wall's force on each hand f_c (6, world, N), each hand's braking normal n (6,
    world: a unit vector, or zero for none), the body-frame gains (3,) and the arms' srb.ArmKinematics
    arrays. A braking hand's f_imp loses its component along -n (f_imp . n < 0 is dropped): the
    impedance does not push a hand that is braking towards its wall. FK and J = dFK/dq are
    srb_compiled.arm_in_body's: the hand centre in the body frame and its Jacobian, which the plant's
    give too (tests/test_shared_kinematics.py compares them)."""
    R_T = srb_compiled.rotation_zyx_one(euler).T
    torques = np.empty(6)
    for arm in range(2):
        joints = slice(3 * arm, 3 * arm + 3)
        p, J = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], arm_q[joints])
        p_reference, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], desired[joints])
        force_B = stiffness * (p_reference - p) - damping * compiled_algebra.matrix_vector(J, arm_v[joints])
        normal_B = compiled_algebra.matrix_vector(R_T, braking_W[joints])
        towards = force_B[0] * normal_B[0] + force_B[1] * normal_B[1] + force_B[2] * normal_B[2]
        if towards < 0.0:
            force_B = force_B - towards * normal_B
        force_B = force_B - compiled_algebra.matrix_vector(R_T, force_W[joints])
        torques[joints] = compiled_algebra.matrix_vector(J.T, force_B)
    return torques
