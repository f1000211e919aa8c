"""ArmController: task-space impedance plus contact-force feed-forward (paper VI-E, eq. 22-24)."""


import dataclasses

import numba
import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import BasicVector, InputPort, LeafSystem, OutputPort

from wallbounce.contact import compiled_geometry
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
    # Obstacle keep-out (with obstacles given; walls are not obstacles): the impedance's reference hand
    # is held obstacle_margin (m) off every obstacle present, as both MPCs plan the hands
    # (contact.hand_clearance), a hand within obstacle_margin of one is not pushed towards it, and a
    # hand closing on one faster than the braking profile above is braked as on a wall, with the same
    # braking_* (ArmController.keep_out).
    obstacle_margin: float = non_negative(0.01)  # m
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
    (`touch_down_forces`); else eq. 24 as written. The builder gives it under both MPC controllers, with
    and without arm contacts: with the ball drive alone the planned force is zero and the braking alone
    acts, on a hand that a shove or a swerve carries into a wall.
    `obstacles`: an Environment whose obstacles the hands are kept out of, each from its appear time
    (compiled_geometry.PRESENT_OBSTACLES at the context's time: the obstacles only, never its walls,
    which are what the hands push on). The builder gives it in every configuration, with arm contacts
    or the ball drive alone, so that both are compared with the same arms. Given (`keep_out`), at a
    torque evaluation with an obstacle present:
     - the reference hand B p~ is moved out of every obstacle grown by the hand's radius r plus
       `obstacle_margin` m: with the reference's world centre at signed distance D < r + m, by
       (r + m - D) along the obstacle's normal (the query's gradient: out of its nearest face from
       inside), the hand sphere's nearest point off the obstacle with the MPCs' margin
       (contact.hand_clearance). The plan's joint angles put the reference inside a box that the body
       carries its hand past; the impedance then presses the hand into the box's face, and the box
       holds the robot back through the arm while the ball rolls on (what failed the near obstacle
       family, docs/sweeps/README.md). With the reference outside, the same stiffness pulls the
       hand off the face or, once the reference is nearer another face, round the box's edge;
     - a hand closing on its nearest obstacle faster than the walls' braking profile at its
       sphere's gap g (braking_speed + sqrt(2 braking_deceleration g), `braking_excess`) is braked as
       a hand on a wall is: the arm pulls it back along n with braking_damping times the excess. The
       closing speed is the hand centre's world velocity along n (`hand_velocities_in_world`): the
       body carrying it (ball, lean, yaw) and the arm swinging it alike, so that a body rolling or
       swerving a hand into a box that appeared just ahead of it has the arm draw the hand back
       against the motion (the pull's reaction acts on the body, over ten times the arm's mass);
     - a hand whose sphere is within m of an obstacle, or braking towards one, has its impedance's
       component towards it dropped (f_imp . n < 0, n the obstacle's normal at the hand's centre), as
       a braking hand's towards its wall: the arm yields along n, so that the obstacle stops only the
       hand's own inertia, not the body through the arm. The impedance's damping -D J v still acts
       where it points away from the obstacle.
    The planned force's feed-forward and the soft touch-downs (walls only) are those above. The
    keep-out is one compiled call (`keep_out_compiled`) and the braking law on its two gaps, made only
    once an obstacle has appeared; its distances are compiled_geometry's closed forms, so an obstacle
    with a convex mesh raises ValueError here.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex,
                 params: ArmControllerParams | None = None, kinematics: PlantKinematics | None = None,
                 environment: Environment | None = None, per_command: bool = False,
                 obstacles: Environment | None = None):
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
        # No reference shift, keep-out normal or braking pull: zeros of the writable type `keep_out`
        # returns, so that `impedance_torques` is compiled for one type of each (never written).
        self._no_shift = np.zeros(6)
        # The gains as arrays once, not converted from lists at every call.
        self._stiffness = np.array(self.params.stiffness, float)
        self._damping = np.array(self.params.damping, float)
        # Plant-state indices of the arm joints' positions and velocities and of the body's ZYX angles.
        self._arm_q, self._arm_v, self._euler = idx.arm_q, idx.nq + idx.arm_v, idx.base_q[2:5]
        self._euler_rate, self._ball_v = idx.nq + idx.base_v[2:5], idx.nq + idx.base_v[:2]
        self._environment = environment if environment is not None and environment.walls else None
        # The obstacles' shape table (None without obstacles) and the first appear time (inf without):
        # before it there is nothing to keep out of, and nothing is computed.
        self._obstacle_table, self._first_appear_time = None, np.inf
        if obstacles is not None and obstacles.obstacles:
            cg = compiled_geometry
            table = obstacles.shape_table
            if np.any((table[:, cg.SURFACE] == 0.0) & (table[:, cg.KIND] == cg.POLYTOPE)):
                raise ValueError("ArmController: an obstacle with a convex mesh has no compiled distance; "
                                 "the keep-out needs boxes, spheres, cylinders or capsules")
            self._obstacle_table = table
            self._first_appear_time = min(t for _, t in obstacles.obstacles)
        self._ball_xy, self._ball_height = idx.base_q[:2], idx.ball_radius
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
        if self._obstacle_table is not None:
            self.keep_out(np.zeros(plant.num_multibody_states()), NOMINAL_ARM_POSITIONS, 0.0)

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

    def _impedance_torques(self, state, desired, force_W, braking_W=None, shift_W=None, keep_out_W=None) -> np.ndarray:
        k = self._arms
        return impedance_torques(state[self._arm_q], state[self._arm_v], desired, state[self._euler], force_W,
                                 self._zeros if braking_W is None else braking_W,
                                 self._no_shift if shift_W is None else shift_W,
                                 self._no_shift if keep_out_W is None else keep_out_W,
                                 self._stiffness, self._damping, k.axes, k.shoulder, k.elbow, k.wrist)

    def keep_out(self, state: np.ndarray, desired: np.ndarray,
                 time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(reference shifts (6, world, m), keep-out normals (6, world), braking pulls (6, world, N)) of
        both hands (left, then right) at plant state `state`, desired joint angles `desired` (6, rad)
        and `time` (s), against the obstacles present then (see the class): each reference hand's move
        out of the obstacles grown by the hand radius plus obstacle_margin (zero outside them); for
        each hand within obstacle_margin of an obstacle, or braking towards one, its normal n there,
        along which its impedance does not push it towards the obstacle (zero for the others); and
        for each hand whose world velocity towards its nearest obstacle exceeds the braking profile at
        its sphere's gap g (`braking_excess`, the walls' law) the pull braking_damping times the
        excess along n, out of the obstacle, that the arm applies to it (zero for the others).
        Geometry and velocities are `keep_out_compiled`'s, one compiled call."""
        k = self._arms
        shift, keep_out, normal, gap, normal_velocity = np.empty(6), np.empty(6), np.empty(6), np.empty(2), np.empty(2)
        keep_out_compiled(state[self._arm_q], state[self._arm_v], desired, state[self._euler],
                          state[self._euler_rate], state[self._ball_xy], state[self._ball_v], self._ball_height,
                          k.axes, k.shoulder, k.elbow, k.wrist, self._obstacle_table, float(time), k.hand_radius,
                          self.params.obstacle_margin, shift, keep_out, gap, normal, normal_velocity)
        excess = self.braking_excess(gap, normal_velocity)
        braking = (excess > 0.0) & (self.params.braking_damping > 0.0)
        if not braking.any():  # the usual case: no braking, no pull
            return shift, keep_out, self._no_shift
        normal = normal.reshape(2, 3)
        keep_out = np.where(braking[:, None], normal, keep_out.reshape(2, 3)).ravel()
        return shift, keep_out, ((self.params.braking_damping * excess)[:, None] * normal).ravel()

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

    def braking_excess(self, gap: np.ndarray, normal_velocity: np.ndarray) -> np.ndarray:
        """How much faster (m/s, >= 0) than the braking profile at sphere gaps `gap` (m) hands moving
        at `normal_velocity` (m/s, negative: closing) close on a surface: max(-v_n - braking_speed(gap),
        0); zero at an infinite gap (nothing there)."""
        return np.maximum(-normal_velocity - self.braking_speed(gap), 0.0)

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
        excess = self.braking_excess(gap, v_n)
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
        braking_W = shift_W = keep_out_W = None
        time = context.get_time()
        if self._environment is not None:
            force_W, braking_W = self.touch_down_forces(state, force_W, time, self.get_touch_down_time(context))
        if time >= self._first_appear_time:
            shift_W, keep_out_W, pull_W = self.keep_out(state, desired, time)
            force_W = force_W - pull_W  # the arm acts against f_c: it applies the pull
        torque = self._impedance_torques(state, desired, force_W, braking_W, shift_W, keep_out_W)
        if self.params.compensate_gravity:
            torque -= self._plant.CalcGravityGeneralizedForces(self._kinematics.at(state))[self._indices.arm_v]
        # np.minimum/np.maximum rather than np.clip: the same values (NaN included), np.clip's Python-level
        # dispatch cost several times more on a 6-vector.
        arm_torque = np.minimum(np.maximum(torque, self._negative_effort_limits), self._effort_limits)
        if not self.guard.check(arm_torque=arm_torque):  # finite inputs can still overflow
            arm_torque = self._zeros
        output.SetFromVector(arm_torque)


@numba.njit(cache=True)
def impedance_torques(arm_q, arm_v, desired, euler, force_W, braking_W, shift_W, keep_out_W, stiffness, damping, axes,
                      shoulder, elbow, wrist):
    """Both arms' joint torques (6,) J^T (f_imp - R_WB^T f_c), without gravity, f_imp = K (FK(q~) + R_WB^T s
    - FK(q)) - D J v: joint angles q, velocities v and desired angles q~ (6, ARM_JOINTS order), the
    body's ZYX angles (3,), the wall's force on each hand f_c (6, world, N), each hand's braking normal
    n (6, world: a unit vector, or zero for none), each reference hand's shift s (6, world, m) and
    keep-out normal n_o (6, world: unit, or zero), the body-frame gains (3,) and the arms'
    srb.ArmKinematics arrays. A braking hand's f_imp loses its component along -n (f_imp . n < 0 is
    dropped): the impedance does not push a hand that is braking towards its wall; then, the same
    along -n_o: nor one within the keep-out margin towards its obstacle. FK and J = dFK/dq are
    srb_compiled.arm_in_body's: the hand centre in the body frame and its Jacobian, which the plant's
    give too (tests/test_shared_kinematics.py compares them)."""
    R_T = srb_compiled.rotation_zyx_one(euler).T
    torques = np.empty(6)
    for arm in range(2):
        joints = slice(3 * arm, 3 * arm + 3)
        p, J = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], arm_q[joints])
        p_reference, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], desired[joints])
        p_reference = p_reference + compiled_algebra.matrix_vector(R_T, shift_W[joints])
        force_B = stiffness * (p_reference - p) - damping * compiled_algebra.matrix_vector(J, arm_v[joints])
        force_B = _without_push_along(force_B, compiled_algebra.matrix_vector(R_T, braking_W[joints]))
        force_B = _without_push_along(force_B, compiled_algebra.matrix_vector(R_T, keep_out_W[joints]))
        force_B = force_B - compiled_algebra.matrix_vector(R_T, force_W[joints])
        torques[joints] = compiled_algebra.matrix_vector(J.T, force_B)
    return torques


@numba.njit(cache=True)
def _without_push_along(force, normal):
    """`force` (3,) less its component along -`normal` (a unit vector, or zero: unchanged) if it has one."""
    towards = force[0] * normal[0] + force[1] * normal[1] + force[2] * normal[2]
    return force - towards * normal if towards < 0.0 else force


@numba.njit(cache=True)
def hand_and_reference_in_world(arm_q, desired, euler, ball_xy, ball_height, axes, shoulder, elbow, wrist):
    """(4, 3) world points, m: the left then right hand centre at joint angles q, then the left then
    right reference hand at the desired angles q~ (6 each, ARM_JOINTS order): p_W = (x, y, ball_height)
    + R_WB FK(q), the body frame B at the ball centre (ball_xy (2,), ball_height its radius), R_WB from
    the body's ZYX angles (3,), FK srb_compiled.arm_in_body's."""
    R = srb_compiled.rotation_zyx_one(euler)
    points = np.empty((4, 3))
    for arm in range(2):
        joints = slice(3 * arm, 3 * arm + 3)
        for row, angles in ((arm, arm_q), (2 + arm, desired)):
            p, _ = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], angles[joints])
            p_W = compiled_algebra.matrix_vector(R, p)
            points[row, 0], points[row, 1], points[row, 2] = p_W[0] + ball_xy[0], p_W[1] + ball_xy[1], p_W[2] + ball_height
    return points


@numba.njit(cache=True)
def hand_velocities_in_world(arm_q, arm_v, euler, euler_rate, ball_v, axes, shoulder, elbow, wrist):
    """(2, 3) world velocities, m/s, of the left then right hand centre: the time derivative of
    `hand_and_reference_in_world`'s p_W = (x, y, ball_height) + R_WB FK(q), v_W = (xdot, ydot, 0) +
    omega_W x R_WB FK(q) + R_WB J qdot, with the arm joints' angles q and rates qdot (6 each, ARM_JOINTS
    order), the body's ZYX angles and their rates (3 each: the plant's yaw, pitch and roll joints),
    omega_W = psi_dot e_z + theta_dot Rz e_y + phi_dot Rz Ry e_x (srb.euler_rate_map), and the ball
    centre's velocity ball_v (2,): what the body carries the hand with, and the arm adds."""
    R = srb_compiled.rotation_zyx_one(euler)
    c_psi, s_psi = np.cos(euler[0]), np.sin(euler[0])
    c_th, s_th = np.cos(euler[1]), np.sin(euler[1])
    psi_dot, theta_dot, phi_dot = euler_rate[0], euler_rate[1], euler_rate[2]
    omega = np.array([-s_psi * theta_dot + c_psi * c_th * phi_dot, c_psi * theta_dot + s_psi * c_th * phi_dot,
                      psi_dot - s_th * phi_dot])
    velocities = np.empty((2, 3))
    for arm in range(2):
        joints = slice(3 * arm, 3 * arm + 3)
        p, J = srb_compiled.arm_in_body(axes[arm], shoulder[arm], elbow[arm], wrist[arm], arm_q[joints])
        carried = compiled_algebra.cross3(omega, compiled_algebra.matrix_vector(R, p))
        swung = compiled_algebra.matrix_vector(R, compiled_algebra.matrix_vector(J, arm_v[joints]))
        velocities[arm, 0] = ball_v[0] + carried[0] + swung[0]
        velocities[arm, 1] = ball_v[1] + carried[1] + swung[1]
        velocities[arm, 2] = carried[2] + swung[2]
    return velocities


@numba.njit(cache=True)
def keep_out_compiled(arm_q, arm_v, desired, euler, euler_rate, ball_xy, ball_v, ball_height, axes, shoulder, elbow,
                      wrist, table, time, radius, margin, shift, keep_out, gap, normal, normal_velocity):
    """ArmController.keep_out into shift (6, world, m), keep_out (6, world), gap (2, m), normal (6,
    world) and normal_velocity (2, m/s): with the hands and the reference hands in world
    (`hand_and_reference_in_world`), the hands' velocities (`hand_velocities_in_world`) and the
    nearest obstacle of the shape `table` (geometry.Environment.shape_table, primitives) present at
    `time` (s) to each (compiled_geometry.nearest, PRESENT_OBSTACLES: distance D, normal n), a
    reference at D < clear = `radius` + `margin` (the hand sphere's radius and the keep-out margin, m)
    moves by (clear - D) n; each hand's sphere gap D - radius (inf with no obstacle present), its n
    (zero with none) and its velocity along n (negative: closing) are written, and a hand at
    D < clear gets n as its keep-out normal (zeros otherwise)."""
    points = hand_and_reference_in_world(arm_q, desired, euler, ball_xy, ball_height, axes, shoulder, elbow, wrist)
    velocities = hand_velocities_in_world(arm_q, arm_v, euler, euler_rate, ball_v, axes, shoulder, elbow, wrist)
    clear = radius + margin
    n, scratch = np.empty(3), np.empty(3)
    for arm in range(2):
        distance, _ = compiled_geometry.nearest(points[arm], table, compiled_geometry.PRESENT_OBSTACLES, time, n,
                                                scratch)
        near = distance < clear
        gap[arm] = distance - radius
        normal_velocity[arm] = velocities[arm, 0] * n[0] + velocities[arm, 1] * n[1] + velocities[arm, 2] * n[2]
        for i in range(3):
            normal[3 * arm + i] = n[i]
            keep_out[3 * arm + i] = n[i] if near else 0.0
        distance, _ = compiled_geometry.nearest(points[2 + arm], table, compiled_geometry.PRESENT_OBSTACLES, time,
                                                n, scratch)
        deficit = clear - distance if distance < clear else 0.0
        for i in range(3):
            shift[3 * arm + i] = deficit * n[i]
