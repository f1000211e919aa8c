"""Single-rigid-body model of the shmoobot for the MPCs: dynamics xdot = f(x, u) (paper eq. 17 with
eq. 6-7), the momentum matrix A_b(q_b), and forward kinematics of both hands (eq. 18).

The robot above the ball (body and arms, the arms locked at their nominal pose: "arms massless" of
IV-B) is one rigid body pivoting about the ball centre P; its parameters are read from the
MultibodyPlant. With h_b = [m v; l] as in wallbounce.layout:

  d(m v)/dt = f_IMBD,xy + sum_i f_c,i,xy                                              (eq. 6)
  dl/dt     = sum_i (p_i - P) x f_c,i + r_com x m_a g + tau_z n_yaw - v_P x m_a (omega x r_com)  (eq. 7)
  dq_b/dt   = A_b(q_b)^-1 h_b,   dq_j/dt = v_j                                          (eq. 17)

`l` is the angular momentum about the moving ball centre with absolute velocities, so the coupling
between the ball's acceleration and the lean, which eq. 7 writes as r_com x m vdot, sits in A_b
instead, and the equations hold without the small-rate approximation (the last term of dl/dt is the
only second-order one, kept). n_yaw is the direction in which the yaw actuator's torque reaches the
body (`yaw_torque_axis`), e_z when upright. They are exact for the plant with its arms locked: see
tests/test_srb.py. All functions are vectorised over a leading knot axis and complex-step safe.
"""

import dataclasses
import functools

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from wallbounce.model import layout
from wallbounce.model.layout import HybridInput
from wallbounce.model.robot import (
    ARM_JOINTS,
    ARMS,
    NOMINAL_ARM_POSITIONS,
    RobotIndices,
    add_shmoobot,
    collision_sphere_radius,
    column_collision,
)


@dataclasses.dataclass(frozen=True)
class ArmKinematics:
    """Both arms' kinematic parameters (body frame B at the ball centre, metres).

    Arm i: hand centre a_i = shoulder_i + R(axis_0, q0) R(axis_1, q1) (elbow_i + R(axis_2, q2) wrist_i),
    each R a rotation about a unit axis in the rotated frame. Arrays are indexed [arm, ...].
    mass_moments (2, 2, 3): the arm's links' first mass moment sum_l m_l c_l (kg m) as the same chain,
    [arm, 0] in place of the elbow (the upper arm's m c plus the elbow carrying the forearm and the
    hand), [arm, 1] in place of the wrist (the forearm's and the hand's m c in the forearm frame): the
    arm's gravity torques are those of a "hand" at that chain pushed by g (`arm_joint_torques`).
    """

    shoulder: np.ndarray  # (2, 3) shoulder joint position
    axes: np.ndarray  # (2, 3, 3) joint axes, [arm, joint, xyz]
    elbow: np.ndarray  # (2, 3) elbow position in the upper-arm frame
    wrist: np.ndarray  # (2, 3) hand centre in the forearm frame
    hand_radius: float  # radius of the hand sphere
    mass_moments: np.ndarray  # (2, 2, 3), kg m: see above

    @staticmethod
    def from_plant(plant: MultibodyPlant, instance: ModelInstanceIndex) -> "ArmKinematics":
        """Both arms' joints and hand centre, read from the plant's joint frames, and the links' mass
        moments from their default masses and centres of mass."""
        shoulder, axes, elbow, wrist, moments = [], [], [], [], []
        for arm in ARMS:
            joints = [plant.GetJointByName(n, instance) for n in ARM_JOINTS if n.startswith(arm)]
            offsets = []
            for joint in joints + [plant.GetJointByName(f"{arm}_wrist_fixed", instance)]:
                X = joint.frame_on_parent().GetFixedPoseInBodyFrame()
                X_child = joint.frame_on_child().GetFixedPoseInBodyFrame()
                if not (np.allclose(X.rotation().matrix(), np.eye(3)) and np.allclose(X_child.GetAsMatrix4(), np.eye(4))):
                    raise ValueError(f"{joint.name()}: the SRB kinematics assume untwisted joint frames")
                offsets.append(X.translation())
            if np.linalg.norm(offsets[1]) > 0:
                raise ValueError(f"{arm}: the shoulder's two joints must share an origin")
            shoulder.append(offsets[0])
            elbow.append(offsets[2])
            wrist.append(offsets[3])
            axes.append([j.revolute_axis() for j in joints])
            links = [j.child_body() for j in joints] + [plant.GetBodyByName(f"{arm}_end_effector", instance)]
            (_, c_s), (m_u, c_u), (m_f, c_f), (m_h, c_h) = ((b.default_mass(), b.default_com()) for b in links)
            if np.linalg.norm(c_s) > 0:
                raise ValueError(f"{arm}: the shoulder link's centre of mass must lie on its joints' origin")
            moments.append([m_u * c_u + (m_f + m_h) * offsets[2], m_f * c_f + m_h * (offsets[3] + c_h)])
        radius = collision_sphere_radius("left_end_effector")
        return ArmKinematics(np.array(shoulder), np.array(axes), np.array(elbow), np.array(wrist), radius,
                             np.array(moments))

    @functools.cached_property
    def skews(self) -> np.ndarray:
        """[axis]x of every joint, (2, 3, 3, 3)."""
        return _skew(self.axes)

    @functools.cached_property
    def skews_squared(self) -> np.ndarray:
        return self.skews @ self.skews


@dataclasses.dataclass(frozen=True)
class SrbParameters:
    """The MPC's model of the robot, read from the MultibodyPlant (never typed twice).

    effective_mass: the ball joints' mass-matrix entry (robot mass plus ball spin inertia / r^2), kg.
    upper_mass: mass of body and arms, kg. com_B: their CoM from the ball centre, body frame, m.
    inertia_B: their rotational inertia about the ball centre, body frame, kg m^2.
    gravity: signed z acceleration of gravity (negative), m/s^2.
    body_spheres: (NUM_BODY_SPHERES, 4) the ball and the column as spheres for their clearance from
    the walls (wallbounce.contact.clearance), rows [centre from the ball centre, body frame (3), radius],
    m (`body_spheres`).
    """

    effective_mass: float
    upper_mass: float
    com_B: np.ndarray
    inertia_B: np.ndarray
    ball_radius: float
    gravity: float
    arms: ArmKinematics
    imbd_limit: np.ndarray  # (3,) |f_x|, |f_y| (N), |tau_z| (N m): the ball and yaw actuators' effort limits
    arm_velocity_limit: np.ndarray  # (6,) |v_j|, rad/s
    arm_effort_limit: np.ndarray  # (6,) |tau_j|, N m: the arm actuators' effort limits, ARM_JOINTS order
    arm_position_limits: np.ndarray  # (6, 2) lower, upper q_j, rad
    body_spheres: np.ndarray

    @staticmethod
    def from_plant(plant: MultibodyPlant, instance: ModelInstanceIndex) -> "SrbParameters":
        """Composite body + arms at the nominal arm pose, upright; arm geometry from the joints."""
        indices = RobotIndices.from_plant(plant, instance)
        context = plant.CreateDefaultContext()
        q = np.zeros(indices.nq)
        q[indices.arm_q] = NOMINAL_ARM_POSITIONS
        plant.SetPositions(context, q)
        body = plant.GetBodyByName("body", instance)
        upper = [b for b in plant.GetBodyIndices(instance)
                 if b != plant.GetBodyByName("ball", instance).index()]
        inertia = plant.CalcSpatialInertia(context, body.body_frame(), upper)
        M = plant.CalcMassMatrix(context)
        return SrbParameters(
            effective_mass=float(M[indices.base_v[0], indices.base_v[0]]),
            upper_mass=float(inertia.get_mass()),
            com_B=np.array(inertia.get_com()),
            inertia_B=np.array(inertia.CalcRotationalInertia().CopyToFullMatrix3()),
            ball_radius=indices.ball_radius,
            gravity=float(plant.gravity_field().gravity_vector()[2]),
            arms=ArmKinematics.from_plant(plant, instance),
            imbd_limit=np.array([plant.GetJointActuatorByName(n, instance).effort_limit()
                                 for n in ("ball_x", "ball_y", "yaw")]),
            arm_velocity_limit=np.array([plant.GetJointByName(n, instance).velocity_upper_limits()[0]
                                         for n in ARM_JOINTS]),
            arm_effort_limit=np.array([plant.get_joint_actuator(i).effort_limit()
                                       for i in plant.GetJointActuatorIndices(instance)])[indices.arm_actuators],
            arm_position_limits=np.array([[plant.GetJointByName(n, instance).position_lower_limits()[0],
                                           plant.GetJointByName(n, instance).position_upper_limits()[0]]
                                          for n in ARM_JOINTS]),
            body_spheres=body_spheres(indices.ball_radius, *column_collision()),
        )

    @staticmethod
    def from_model() -> "SrbParameters":
        """Parameters of the shipped model file."""
        plant = MultibodyPlant(0.0)
        instance = add_shmoobot(plant)
        plant.Finalize()
        return SrbParameters.from_plant(plant, instance)


# The column's spheres: the first just above the column's bottom, the last just below its top.
COLUMN_SPHERES = 3
NUM_BODY_SPHERES = 1 + COLUMN_SPHERES


def body_spheres(ball_radius: float, column_radius: float, bottom: float, top: float) -> np.ndarray:
    """(NUM_BODY_SPHERES, 4) rows [c_B (3), radius] (m, body frame from the ball centre): the ball, then
    COLUMN_SPHERES spheres of the column's radius evenly along its axis from `bottom` + radius to
    `top` - radius (the capsule inscribed in the column, which a flat surface at any angle meets at
    the end spheres first: the distance of a plane is affine along the axis). They leave out the
    column's rims: against a face toward which the body leans by theta, the top rim lies
    radius (sin theta + cos theta - 1) nearer than the top sphere (2.7 cm for the shipped column at
    15 degrees, within ContactParams.body_clearance), up to (sqrt(2) - 1) radius at 45 degrees or
    where an edge meets a rim head on."""
    if not (0.0 < column_radius and bottom + column_radius < top - column_radius):
        raise ValueError(f"a column of radius {column_radius} m from {bottom} to {top} m holds no sphere")
    heights = np.linspace(bottom + column_radius, top - column_radius, COLUMN_SPHERES)
    spheres = np.zeros((NUM_BODY_SPHERES, 4))
    spheres[0, 3] = ball_radius
    spheres[1:, 2], spheres[1:, 3] = heights, column_radius
    spheres.setflags(write=False)
    return spheres


def cross(a, b):
    """a x b over the last axis (3), broadcast: numpy's cross, without its axis handling, which costs
    more than the arithmetic on the MPCs' small batches."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    first = a1 * b2 - a2 * b1
    out = np.empty((*first.shape, 3), dtype=first.dtype)
    out[..., 0] = first
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew(v):
    """[v]x for v (..., 3)."""
    out = np.zeros((*v.shape, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def rotation_zyx(euler: np.ndarray) -> np.ndarray:
    """R_WB (n, 3, 3) = Rz(psi) Ry(theta) Rx(phi) for euler (n, 3) = [psi, theta, phi]."""
    c, s = np.cos(euler), np.sin(euler)
    cz, cy, cx, sz, sy, sx = c[:, 0], c[:, 1], c[:, 2], s[:, 0], s[:, 1], s[:, 2]
    R = np.empty((euler.shape[0], 3, 3), dtype=c.dtype)
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sy, cy * sx, cy * cx
    return R


def euler_rate_map(euler: np.ndarray) -> np.ndarray:
    """W (n, 3, 3) with omega_W = W [psi_dot, theta_dot, phi_dot] for ZYX Euler angles."""
    psi, theta = euler[:, 0], euler[:, 1]
    c_psi, s_psi, c_th, s_th = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    # Columns: e_z; Rz e_y; Rz Ry e_x.
    W = np.zeros((euler.shape[0], 3, 3), dtype=c_psi.dtype)
    W[:, 2, 0] = 1.0
    W[:, 0, 1], W[:, 1, 1] = -s_psi, c_psi
    W[:, 0, 2], W[:, 1, 2], W[:, 2, 2] = c_psi * c_th, s_psi * c_th, -s_th
    return W


def _momentum_matrix(params: SrbParameters, R, W) -> np.ndarray:
    r = R @ params.com_B  # (n, 3)
    I_P = R @ params.inertia_B @ np.swapaxes(R, -1, -2)
    A = np.zeros((R.shape[0], 5, 5), dtype=R.dtype)
    A[:, 0, 0] = A[:, 1, 1] = params.effective_mass
    r_cross = _skew(r)
    A[:, 0:2, 2:5] = -params.upper_mass * (r_cross @ W)[:, 0:2, :]  # m_a (omega x r)
    A[:, 2:5, 0:2] = params.upper_mass * r_cross[:, :, 0:2]  # m_a r x v
    A[:, 2:5, 2:5] = I_P @ W
    return A


def momentum_matrix(params: SrbParameters, euler: np.ndarray) -> np.ndarray:
    """A_b (n, 5, 5): h_b = A_b [v_xy; psi_dot, theta_dot, phi_dot] (the centroidal momentum map)."""
    return _momentum_matrix(params, rotation_zyx(euler), euler_rate_map(euler))


class Kinematics:
    """Everything the model functions share for one batch of states x (n, 16), each part computed
    once on demand: R (rotation), W (Euler-rate map), base_velocity, omega, ball_centre, hand_offsets,
    hand_velocities(v_j), and the derivatives the analytic Jacobians share. Pass one to several model
    functions to evaluate the kinematics once."""

    def __init__(self, params: SrbParameters, x: np.ndarray):
        self.params, self.x = params, x
        euler = x[:, layout.EULER]
        self.R = rotation_zyx(euler)
        self.W = euler_rate_map(euler)

    @functools.cached_property
    def momentum_matrix(self):
        """A_b (n, 5, 5), see `momentum_matrix`."""
        return _momentum_matrix(self.params, self.R, self.W)

    @functools.cached_property
    def base_velocity(self):
        return np.linalg.solve(self.momentum_matrix, self.x[:, layout.BASE_MOMENTUM][..., None])[..., 0]

    @functools.cached_property
    def omega(self):
        return (self.W @ self.base_velocity[:, 2:5, None])[..., 0]

    @functools.cached_property
    def ball_velocity(self):
        v = self.base_velocity
        return np.concatenate([v[:, 0:2], np.zeros_like(v[:, :1])], 1)

    @property
    def ball_centre(self):
        p = self.x[:, layout.POSITION]
        return np.concatenate([p, np.full_like(p[:, :1], self.params.ball_radius)], 1)

    @functools.cached_property
    def _joint_rotations(self):
        """R(axis, q) of every joint (n, 2, 3, 3, 3), [knot, arm, joint]: Rodrigues, I + s K + (1 - c) K^2."""
        k = self.params.arms
        q = self.x[:, layout.ARM_POSITIONS].reshape(-1, layout.NUM_ARMS, 3)[..., None, None]
        return np.eye(3) + np.sin(q) * k.skews + (1.0 - np.cos(q)) * k.skews_squared

    @functools.cached_property
    def _arms(self):
        """(a, y1, y2, R0, R01) for both arms: hand centres a (n, 2, 3) in body frame, the partial chains
        below the shoulder y1 = R1 (e + R2 w), y2 = e + R2 w, and the shoulder's rotations R0, R0 R1."""
        k = self.params.arms
        R = self._joint_rotations
        R0, R1, R2 = R[:, :, 0], R[:, :, 1], R[:, :, 2]
        y2 = k.elbow + (R2 @ k.wrist[..., None])[..., 0]
        y1 = (R1 @ y2[..., None])[..., 0]
        return k.shoulder + (R0 @ y1[..., None])[..., 0], y1, y2, R0, R0 @ R1

    @functools.cached_property
    def arm_jacobians(self):
        """da/dq (n, 2, 3, 3) in body frame, [knot, arm, xyz, joint]."""
        k = self.params.arms
        _, y1, y2, R0, R01 = self._arms
        axes = k.axes  # (2, 3 joints, 3)
        d0 = (R0 @ cross(axes[:, 0], y1)[..., None])[..., 0]
        d1 = (R01 @ cross(axes[:, 1], y2)[..., None])[..., 0]
        d2 = (R01 @ (self._joint_rotations[:, :, 2] @ cross(axes[:, 2], k.wrist)[..., None]))[..., 0]
        return np.stack([d0, d1, d2], -1)

    @functools.cached_property
    def yaw_torque_normal(self):
        """N = W_1 x W_2 (n, 3), normal to the pitch and roll axes: the yaw torque's axis is N / N_z."""
        return cross(self.W[:, :, 1], self.W[:, :, 2])

    @functools.cached_property
    def yaw_torque_axis(self):
        """World torque (n, 3) on the body per N m of the yaw actuator (`yaw_torque_axis`)."""
        return _unit_z(self.yaw_torque_normal)

    @functools.cached_property
    def arm_jacobians_world(self):
        """R da/dq (n, 2, 3, 3): `arm_jacobians` in world axes."""
        return self.R[:, None] @ self.arm_jacobians

    @functools.cached_property
    def _hand_offsets(self):
        return (self.R[:, None] @ self._arms[0][..., None])[..., 0]

    def hand_offsets(self):
        """Hand centres relative to the ball centre, world, (n, 2, 3)."""
        return self._hand_offsets

    def hand_velocities(self, v_j):
        offsets = self.hand_offsets()
        adot = (self.arm_jacobians @ v_j.reshape(-1, layout.NUM_ARMS, 3, 1))[..., 0]
        adot_W = (self.R[:, None] @ adot[..., None])[..., 0]
        return self.ball_velocity[:, None] + cross(self.omega[:, None], offsets) + adot_W

    def arm_jacobian_derivative(self, v_j):
        """d(da/dq v_j)/dq (n, 2, 3, 3) in body frame, [knot, arm, xyz, joint], for joint rates v_j (n, 6).

        Column i of `arm_jacobians` is d_i = z_i x (a - p_i), z_i and p_i joint i's axis and origin in
        body frame. Joint j turns joint i's axis, origin and the hand together when j <= i, so
        dd_i/dq_j = z_j x d_i, and moves only the hand when j > i: dd_i/dq_j = z_i x d_j.
        """
        axes = self.params.arms.axes
        _, _, _, R0, R01 = self._arms
        z = np.stack([np.broadcast_to(axes[:, 0], R0.shape[:-1]), (R0 @ axes[:, 1, :, None])[..., 0],
                      (R01 @ axes[:, 2, :, None])[..., 0]], -2)  # [knot, arm, joint, xyz]
        d = np.swapaxes(self.arm_jacobians, -1, -2)
        v = v_j.reshape(-1, layout.NUM_ARMS, 3, 1)
        return np.stack([cross(z[:, :, j], (v[:, :, j:] * d[:, :, j:]).sum(2))
                         + cross((v[:, :, :j] * z[:, :, :j]).sum(2), d[:, :, j]) for j in range(3)], -1)

    @functools.cached_property
    def hand_jacobian(self):
        """dFK/dx (n, 2, 3, 16), see `hand_jacobians`."""
        offsets = self.hand_offsets()
        J = np.zeros((self.x.shape[0], layout.NUM_ARMS, 3, layout.STATE_SIZE))
        J[:, :, 0, layout.POSITION.start] = J[:, :, 1, layout.POSITION.start + 1] = 1.0
        W_columns = np.swapaxes(self.W, 1, 2)  # [knot, j, xyz]
        J[:, :, :, layout.EULER] = np.swapaxes(cross(W_columns[:, None, :, :], offsets[:, :, None, :]), 2, 3)
        arm_jacobians_W = self.arm_jacobians_world
        for arm in range(layout.NUM_ARMS):
            J[:, arm, :, _arm_columns(arm)] = arm_jacobians_W[:, arm]
        return J

    @functools.cached_property
    def euler_derivatives(self):
        """(W_j (n, 3, 3), dW/de_j (n, 3, 3, 3), omega_j (n, 3, 3), r_j (n, 3, 3)), [knot, j, ...]: per
        Euler angle e_j the column W_j of W (dR/de_j = [W_j]x R), dW/de_j, the change of omega = W edot
        at fixed rates (dW/de_j edot) and that of the CoM offset r = R com_B (W_j x r)."""
        W_j = np.swapaxes(self.W, 1, 2)
        dW = _euler_rate_map_derivatives(self.x[:, layout.EULER])
        omega_j = (dW @ self.base_velocity[:, None, 2:5, None])[..., 0]
        r_j = cross(W_j, (self.R @ self.params.com_B)[:, None])
        return W_j, dW, omega_j, r_j

    @functools.cached_property
    def base_velocity_jacobian(self):
        """d qdot_b / dx (n, 5, 16) of `base_velocity` = A_b^-1 h_b: A_b^-1 on the momenta,
        -A_b^-1 (dA_b/de_j) qdot_b on the Euler angles, zero elsewhere."""
        m = self.params.upper_mass
        R, omega, v_ball = self.R, self.omega, self.ball_velocity
        W_j, _, omega_j, r_j = self.euler_derivatives
        r = R @ self.params.com_B
        I_P = R @ self.params.inertia_B @ np.swapaxes(R, 1, 2)
        I_omega = (I_P @ omega[..., None])[..., 0]
        # (dA_b/de_j) v, with A_b v = [M v_xy + m (omega x r)_xy; m r x v_ball + I_P omega].
        dA_v = np.empty((R.shape[0], 3, 5))
        dA_v[:, :, 0:2] = m * (cross(omega_j, r[:, None]) + cross(omega[:, None], r_j))[:, :, 0:2]
        dA_v[:, :, 2:5] = (m * cross(r_j, v_ball[:, None]) + cross(W_j, I_omega[:, None])
                           - (I_P[:, None] @ cross(W_j, omega[:, None])[..., None])[..., 0]
                           + (I_P[:, None] @ omega_j[..., None])[..., 0])
        A_inv = np.linalg.inv(self.momentum_matrix)
        J = np.zeros((R.shape[0], 5, layout.STATE_SIZE))
        J[:, :, layout.BASE_MOMENTUM] = A_inv
        J[:, :, layout.EULER] = -A_inv @ np.swapaxes(dA_v, 1, 2)
        return J


def _arm_columns(arm: int) -> slice:
    """The columns of arm `arm`'s joints in the state."""
    return slice(layout.ARM_POSITIONS.start + 3 * arm, layout.ARM_POSITIONS.start + 3 * arm + 3)


def base_velocity(params: SrbParameters, x: np.ndarray) -> np.ndarray:
    """qdot_b (n, 5) = A_b^-1 h_b: [v_x, v_y, psi_dot, theta_dot, phi_dot]."""
    return Kinematics(params, x).base_velocity


def hand_positions(params: SrbParameters, x: np.ndarray, kinematics: Kinematics | None = None) -> np.ndarray:
    """FK_i(q_b, q_j) (eq. 18): hand-sphere centres in world, (n, 2, 3)."""
    kinematics = kinematics or Kinematics(params, x)
    return kinematics.ball_centre[:, None, :] + kinematics.hand_offsets()


def hand_velocities(params: SrbParameters, x: np.ndarray, v_j: np.ndarray) -> np.ndarray:
    """Hand-centre velocities in world (n, 2, 3), from the state's momenta and joint rates v_j (n, 6)."""
    return Kinematics(params, x).hand_velocities(v_j)


def dynamics(params: SrbParameters, x: np.ndarray, u: np.ndarray,
             kinematics: Kinematics | None = None) -> np.ndarray:
    """xdot (n, 16) = f(x, u) for states (n, 16) and hybrid inputs u (n, 15) (layout.HybridInput)."""
    k = kinematics or Kinematics(params, x)
    r = k.R @ params.com_B
    f_imbd = u[:, HybridInput.IMBD]
    forces = u[:, HybridInput.CONTACT_FORCE].reshape(-1, layout.NUM_ARMS, 3)
    xdot = np.zeros_like(x, dtype=np.result_type(x, u, float))
    xdot[:, layout.MOMENTUM] = f_imbd[:, 0:2] + forces[:, :, 0:2].sum(1)
    gravity = np.array([0.0, 0.0, params.upper_mass * params.gravity])
    xdot[:, layout.ANGULAR_MOMENTUM] = (
        cross(k.hand_offsets(), forces).sum(1) + cross(r, gravity)
        + f_imbd[:, 2:3] * k.yaw_torque_axis
        - params.upper_mass * cross(k.ball_velocity, cross(k.omega, r)))
    xdot[:, layout.BASE_POSE] = k.base_velocity
    xdot[:, layout.ARM_POSITIONS] = u[:, HybridInput.JOINT_VELOCITY]
    return xdot


def yaw_torque_axis(euler: np.ndarray) -> np.ndarray:
    """World torque (n, 3) on the body per N m of the yaw actuator: W^-T e_1.

    The yaw joint turns the body through the pitch and roll joints, which carry no torque about their
    own axes, so the torque reaching the body is orthogonal to both and has unit e_z component:
    e_z upright, tilted with the body when it leans (the paper's tau_yaw e_z is its upright limit).
    """
    W = euler_rate_map(euler)
    return _unit_z(cross(W[:, :, 1], W[:, :, 2]))


def _unit_z(normal):
    """normal (n, 3) scaled to a unit z component."""
    return normal / normal[:, 2:3]


def discrete_dynamics(params: SrbParameters, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """x_{k+1} = x_k + dt f(x_k, u_k): the transcription's explicit-Euler step."""
    return x + dt * dynamics(params, x, u)


def input_matrix(params: SrbParameters, x: np.ndarray, kinematics: Kinematics | None = None) -> np.ndarray:
    """df/du (n, 16, 15): the dynamics are affine in the hybrid input, f = f(x, 0) + B(x) u. Forces
    enter Newton's rows directly and the angular-momentum rows through their moment arms (the hand
    offsets from the ball centre), the yaw torque along W^-T e1, joint rates the joint angles."""
    k = kinematics or Kinematics(params, x)
    B = np.repeat(_CONSTANT_INPUT_MATRIX[None], x.shape[0], axis=0)
    angular = layout.ANGULAR_MOMENTUM
    B[:, angular, HybridInput.IMBD.start + 2] = k.yaw_torque_axis.real
    arms = _skew(k.hand_offsets().real)  # d(a x f)/df
    for arm in range(layout.NUM_ARMS):
        B[:, angular, HybridInput.contact_force(arm)] = arms[:, arm]
    return B


def _constant_input_matrix() -> np.ndarray:
    """The state-independent entries of `input_matrix` (16, 15): forces and the drive force into the
    momentum rows, joint rates into the joint angles."""
    B = np.zeros((layout.STATE_SIZE, HybridInput.SIZE))
    B[layout.MOMENTUM, HybridInput.IMBD.start:HybridInput.IMBD.start + 2] = np.eye(2)
    for arm in range(layout.NUM_ARMS):
        force = HybridInput.contact_force(arm)
        B[layout.MOMENTUM, force.start:force.start + 2] = np.eye(2)
    B[layout.ARM_POSITIONS, HybridInput.JOINT_VELOCITY] = np.eye(6)
    return B


_CONSTANT_INPUT_MATRIX = _constant_input_matrix()


def _euler_rate_map_derivatives(euler: np.ndarray) -> np.ndarray:
    """dW/de_j (n, 3, 3, 3), [knot, j, row, column]: W depends on yaw and pitch only."""
    psi, theta = euler[:, 0], euler[:, 1]
    c_psi, s_psi, c_th, s_th = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    dW = np.zeros((euler.shape[0], 3, 3, 3))
    dW[:, 0, 0, 1], dW[:, 0, 1, 1] = -c_psi, -s_psi
    dW[:, 0, 0, 2], dW[:, 0, 1, 2] = -s_psi * c_th, c_psi * c_th
    dW[:, 1, 0, 2], dW[:, 1, 1, 2], dW[:, 1, 2, 2] = -c_psi * s_th, -s_psi * s_th, -c_th
    return dW


def hand_jacobians(params: SrbParameters, x: np.ndarray, kinematics: Kinematics | None = None):
    """(FK (n, 2, 3), dFK/dx (n, 2, 3, 16)) of `hand_positions`, analytically: a hand is the ball
    centre plus R a_i(q_i); dR/de_j = [W_j]x R (W_j the j-th column of the Euler-rate map, since
    Rdot = [omega]x R with omega = W edot), so the Euler columns are W_j x (R a_i)."""
    k = kinematics or Kinematics(params, x)
    return k.ball_centre[:, None, :] + k.hand_offsets(), k.hand_jacobian


def _chain_derivatives(k: ArmKinematics, R_joints, elbow, wrist):
    """The chain a(q) = R0 R1 (elbow + R2 wrist) of both arms (without the shoulder, which does not move)
    differentiated once and twice by the joint angles, in body axes: (J (n, 2, 3 joints, 3) with
    J[..., j, :] = da/dq_j, H (n, 2, 3, 3, 3) with H[..., i, j, :] = d^2 a / dq_i dq_j), for the joint
    rotations R_joints (n, 2, 3, 3, 3) and elbow, wrist (2, 3). dR_j/dq_j = R_j [k_j]x (k_j the joint's
    axis in its rotated frame), so J_0 = R0 (k0 x y1), J_1 = R0 R1 (k1 x y2), J_2 = R0 R1 R2 (k2 x w)
    with y2 = e + R2 w, y1 = R1 y2, and each second derivative puts one more [k_i]x in."""
    def turn(R, v):
        return (R @ v[..., None])[..., 0]

    R0, R1, R2 = R_joints[:, :, 0], R_joints[:, :, 1], R_joints[:, :, 2]
    k0, k1, k2 = k.axes[:, 0], k.axes[:, 1], k.axes[:, 2]
    y2 = elbow + turn(R2, wrist)
    y1 = turn(R1, y2)
    u1, w2 = cross(k1, y2), turn(R2, cross(k2, wrist))  # k1 x y2, R2 (k2 x w)
    R01 = R0 @ R1
    J = np.stack([turn(R0, cross(k0, y1)), turn(R01, u1), turn(R01, w2)], -2)
    H = np.empty((*J.shape[:-2], 3, 3, 3), dtype=J.dtype)
    H[..., 0, 0, :] = turn(R0, cross(k0, cross(k0, y1)))
    H[..., 0, 1, :] = H[..., 1, 0, :] = turn(R0, cross(k0, turn(R1, u1)))
    H[..., 0, 2, :] = H[..., 2, 0, :] = turn(R0, cross(k0, turn(R1, w2)))
    H[..., 1, 1, :] = turn(R01, cross(k1, u1))
    H[..., 1, 2, :] = H[..., 2, 1, :] = turn(R01, cross(k1, w2))
    H[..., 2, 2, :] = turn(R01, turn(R2, cross(k2, cross(k2, wrist))))
    return J, H


def arm_joint_torques(params: SrbParameters, x: np.ndarray, forces: np.ndarray, kinematics: Kinematics | None = None):
    """The torques (N m) each arm's joints hold against the wall's force on its hand and the arm's own
    weight: tau = J(q)^T R_WB^T f + tau_g(q, R_WB), (n, 2, 3) for states x (n, 16) and the walls' forces
    on the hands f (n, 6; world, N), with their Jacobians by the arm's own joint angles, the Euler
    angles and the arm's own force: (tau, T_q, T_e, T_f), each Jacobian (n, 2, 3, 3) [.., joint, by].
    The arm controller commands -tau (its feed-forward -J^T R_WB^T f and its gravity compensation,
    control.arm_controller), so |tau_j| within the effort limit is what the arm can hold.
    tau_g = J_m^T R_WB^T g (g = (0, 0, gravity)) is the plant's generalized gravity force at the arm's
    joints, J_m the Jacobian of the arm's mass moment (ArmKinematics.mass_moments: the same chain).
    Euler columns: dR/de_l = [W_l]x R, so d(R^T f)/de_l = R^T (f x W_l). Complex-step safe."""
    k = kinematics or Kinematics(params, x)
    arms = params.arms
    n = x.shape[0]
    R_joints = k._joint_rotations
    f_W = forces.reshape(n, layout.NUM_ARMS, 3)
    g_W = np.broadcast_to(np.array([0.0, 0.0, params.gravity]), f_W.shape)
    tau = np.zeros(f_W.shape, dtype=np.result_type(x, forces))
    T_q, T_e = np.zeros((*tau.shape, 3), tau.dtype), np.zeros((*tau.shape, 3), tau.dtype)
    R_T = np.swapaxes(k.R, -1, -2)[:, None]  # (n, 1, 3, 3)
    W = np.swapaxes(k.W, -1, -2)[:, None]  # rows W_l, (n, 1, 3, 3)
    for (elbow, wrist), push in (((arms.elbow, arms.wrist), f_W),
                                 ((arms.mass_moments[:, 0], arms.mass_moments[:, 1]), g_W)):
        J, H = _chain_derivatives(arms, R_joints, elbow, wrist)
        body = (R_T @ push[..., None])[..., 0]  # R^T f (n, 2, 3)
        tau = tau + np.einsum("najx,nax->naj", J, body)
        T_q = T_q + np.einsum("naijx,nax->naji", H, body)
        turned = (R_T[:, :, None] @ cross(push[:, :, None], W)[..., None])[..., 0]  # R^T (f x W_l), (n, 2, 3 l, 3)
        T_e = T_e + np.einsum("najx,nalx->najl", J, turned)
        if push is f_W:
            T_f = (k.R[:, None] @ np.swapaxes(J, -1, -2)).swapaxes(-1, -2)  # rows R J_j
    return tau, T_q, T_e, T_f


def hand_velocity_jacobians(params: SrbParameters, x: np.ndarray, v_j: np.ndarray,
                            kinematics: Kinematics | None = None):
    """(pdot (n, 2, 3), dpdot/dx (n, 2, 3, 16), dpdot/dv_j (n, 2, 3, 6)) of `hand_velocities`,
    analytically: pdot_i = v_ball + omega x o_i + R adot_i, o_i = R a_i the hand's offset and
    adot_i = (da_i/dq_i) v_i, through qdot_b = A_b^-1 h_b (`Kinematics.base_velocity_jacobian`), the
    Euler angles in omega = W edot and in R (dR/de_j = [W_j]x R) and the arm joints in o_i and in the
    arm Jacobian (`Kinematics.arm_jacobian_derivative`)."""
    k = kinematics or Kinematics(params, x)
    n = x.shape[0]
    dv = k.base_velocity_jacobian
    W_j, _, omega_j, _ = k.euler_derivatives
    d_omega = k.W @ dv[:, 2:5]
    d_omega[:, :, layout.EULER] += np.swapaxes(omega_j, 1, 2)
    d_offsets = k.hand_jacobian.copy()
    d_offsets[..., layout.POSITION] = 0.0  # the ball's position moves the hands, not their offsets
    J = _skew(k.omega)[:, None] @ d_offsets - _skew(k.hand_offsets()) @ d_omega[:, None]
    J[:, :, 0:2] += dv[:, None, 0:2]
    arm_jacobians_W = k.arm_jacobians_world
    adot_W = (arm_jacobians_W @ v_j.reshape(n, layout.NUM_ARMS, 3, 1))[..., 0]
    J[..., layout.EULER] += np.swapaxes(cross(W_j[:, None], adot_W[:, :, None]), 2, 3)
    dadot_W = k.R[:, None] @ k.arm_jacobian_derivative(v_j)
    J_v = np.zeros((n, layout.NUM_ARMS, 3, 2 * 3))
    for arm in range(layout.NUM_ARMS):
        J[:, arm, :, _arm_columns(arm)] += dadot_W[:, arm]
        J_v[:, arm, :, 3 * arm:3 * arm + 3] = arm_jacobians_W[:, arm]
    return k.hand_velocities(v_j), J, J_v


def dynamics_jacobians(params: SrbParameters, x: np.ndarray, u: np.ndarray, kinematics: Kinematics | None = None):
    """(f (n, 16), df/dx (n, 16, 16), df/du (n, 16, 15)), analytically (tests/test_srb.py checks them
    against the complex step of `dynamics`).

    df/du is `input_matrix` (f is affine in u). Of df/dx only the angular-momentum rows l_dot and the
    base-pose rows qdot_b = v = A_b^-1 h_b are nonzero, through h_b (dv/dh = A_b^-1), the Euler angles
    (dv/de_j = -A_b^-1 (dA_b/de_j) v, `Kinematics.base_velocity_jacobian`, and R, W, r_com in l_dot:
    dR/de_j = [W_j]x R) and the arm joints (the moment arms of the hand forces).
    """
    k = kinematics or Kinematics(params, x)
    n = x.shape[0]
    m = params.upper_mass
    f = dynamics(params, x, u, k)
    R, W = k.R, k.W
    omega, v_ball, offsets = k.omega, k.ball_velocity, k.hand_offsets()
    r = R @ params.com_B
    forces = u[:, HybridInput.CONTACT_FORCE].reshape(n, layout.NUM_ARMS, 3)
    gravity = np.array([0.0, 0.0, m * params.gravity])
    # d l_dot / d v (v held in the Coriolis term -m v_ball x (omega x r), omega = W edot).
    D_v = np.empty((n, 3, 5))
    D_v[:, :, 0:2] = m * _skew(cross(omega, r))[:, :, 0:2]
    D_v[:, :, 2:5] = m * (_skew(v_ball) @ _skew(r) @ W)
    W_j, dW, omega_j, r_j = k.euler_derivatives
    # The yaw-torque axis n = N / N_z with N = W_1 x W_2.
    N, axis = k.yaw_torque_normal, k.yaw_torque_axis
    dN = cross(dW[:, :, :, 1], W[:, None, :, 2]) + cross(W[:, None, :, 1], dW[:, :, :, 2])
    d_axis = (dN - axis[:, None] * dN[:, :, 2:3]) / N[:, None, 2:3]
    explicit = (cross(cross(W_j[:, :, None], offsets[:, None]), forces[:, None]).sum(2)
                + cross(r_j, gravity) + u[:, None, HybridInput.IMBD.start + 2, None] * d_axis
                - m * cross(v_ball[:, None], cross(omega_j, r[:, None]) + cross(omega[:, None], r_j)))
    dv = k.base_velocity_jacobian
    A = np.zeros((n, layout.STATE_SIZE, layout.STATE_SIZE))
    angular, pose = layout.ANGULAR_MOMENTUM, layout.BASE_POSE
    A[:, angular] = D_v @ dv
    A[:, angular, layout.EULER] += np.swapaxes(explicit, 1, 2)
    A[:, pose] = dv
    moment_arms = -_skew(forces) @ k.arm_jacobians_world  # d(a x f)/da = -[f]x
    for arm in range(layout.NUM_ARMS):
        A[:, angular, _arm_columns(arm)] = moment_arms[:, arm]
    return f, A, input_matrix(params, x, k)


def discrete_dynamics_jacobians(params: SrbParameters, x: np.ndarray, u: np.ndarray, dt: float):
    """(x_{k+1}, dx_{k+1}/dx_k, dx_{k+1}/du_k) of discrete_dynamics."""
    f, A, B = dynamics_jacobians(params, x, u)
    return x + dt * f, np.eye(x.shape[1]) + dt * A, dt * B


def upright_states(params: SrbParameters, positions_xy, velocities_xy, yaw=0.0, arm_positions=None) -> np.ndarray:
    """MPC states (n, 16) of the robot upright at `positions_xy` (n, 2), moving at `velocities_xy` (n, 2,
    m/s) without turning, at `yaw` (rad), arms at `arm_positions` (default nominal): its momenta are
    A_b(q_b) [v, 0, 0, 0]."""
    from wallbounce.model.robot import NOMINAL_ARM_POSITIONS

    positions_xy, velocities_xy = np.atleast_2d(positions_xy), np.atleast_2d(velocities_xy)
    n = max(len(positions_xy), len(velocities_xy))
    x = np.zeros((n, layout.STATE_SIZE))
    x[:, layout.POSITION] = positions_xy
    x[:, layout.YAW] = yaw
    x[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS if arm_positions is None else arm_positions
    qdot = np.zeros((n, 5))
    qdot[:, :2] = velocities_xy
    x[:, layout.BASE_MOMENTUM] = np.einsum("kij,kj->ki", momentum_matrix(params, x[:, layout.EULER]), qdot)
    return x
