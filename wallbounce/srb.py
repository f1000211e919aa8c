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
import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from wallbounce import layout
from wallbounce.layout import HybridInput
from wallbounce.robot import (
    ARM_JOINTS,
    ARMS,
    NOMINAL_ARM_POSITIONS,
    RobotIndices,
    add_shmoobot,
    collision_sphere_radius,
)


@dataclasses.dataclass(frozen=True)
class ArmKinematics:
    """Both arms' kinematic parameters (body frame B at the ball centre, metres).

    Arm i: hand centre a_i = shoulder_i + R(axis_0, q0) R(axis_1, q1) (elbow_i + R(axis_2, q2) wrist_i),
    each R a rotation about a unit axis in the rotated frame. Arrays are indexed [arm, ...].
    """

    shoulder: np.ndarray  # (2, 3) shoulder joint position
    axes: np.ndarray  # (2, 3, 3) joint axes, [arm, joint, xyz]
    elbow: np.ndarray  # (2, 3) elbow position in the upper-arm frame
    wrist: np.ndarray  # (2, 3) hand centre in the forearm frame
    hand_radius: float  # radius of the hand sphere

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
    arm_position_limits: np.ndarray  # (6, 2) lower, upper q_j, rad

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
            arms=_arm_kinematics(plant, instance),
            imbd_limit=np.array([plant.GetJointActuatorByName(n, instance).effort_limit()
                                 for n in ("ball_x", "ball_y", "yaw")]),
            arm_velocity_limit=np.array([plant.GetJointByName(n, instance).velocity_upper_limits()[0]
                                         for n in ARM_JOINTS]),
            arm_position_limits=np.array([[plant.GetJointByName(n, instance).position_lower_limits()[0],
                                           plant.GetJointByName(n, instance).position_upper_limits()[0]]
                                          for n in ARM_JOINTS]),
        )

    @staticmethod
    def from_model() -> "SrbParameters":
        """Parameters of the shipped model file."""
        plant = MultibodyPlant(0.0)
        instance = add_shmoobot(plant)
        plant.Finalize()
        return SrbParameters.from_plant(plant, instance)


def _arm_kinematics(plant, instance) -> ArmKinematics:
    shoulder, axes, elbow, wrist = [], [], [], []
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
    radius = collision_sphere_radius("left_end_effector")
    return ArmKinematics(np.array(shoulder), np.array(axes), np.array(elbow), np.array(wrist), radius)


# --- rotations (batched, complex safe) --------------------------------------------------------------

def cross(a, b):
    """a x b over the last axis (3), broadcast: numpy's cross, without its axis handling, which costs
    more than the arithmetic on the MPCs' small batches."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew(v):
    """[v]x for v (..., 3)."""
    zero = np.zeros_like(v[..., 0])
    return np.stack([np.stack([zero, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], zero, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], zero], -1)], -2)


def rotation_zyx(euler: np.ndarray) -> np.ndarray:
    """R_WB (n, 3, 3) = Rz(psi) Ry(theta) Rx(phi) for euler (n, 3) = [psi, theta, phi]."""
    c, s = np.cos(euler), np.sin(euler)
    cz, cy, cx, sz, sy, sx = c[:, 0], c[:, 1], c[:, 2], s[:, 0], s[:, 1], s[:, 2]
    return np.stack([
        np.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx], -1),
        np.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx], -1),
        np.stack([-sy, cy * sx, cy * cx], -1)], -2)


def euler_rate_map(euler: np.ndarray) -> np.ndarray:
    """W (n, 3, 3) with omega_W = W [psi_dot, theta_dot, phi_dot] for ZYX Euler angles."""
    psi, theta = euler[:, 0], euler[:, 1]
    c_psi, s_psi, c_th, s_th = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    zero, one = np.zeros_like(psi), np.ones_like(psi)
    # Columns: e_z; Rz e_y; Rz Ry e_x.
    return np.stack([np.stack([zero, -s_psi, c_psi * c_th], -1),
                     np.stack([zero, c_psi, s_psi * c_th], -1),
                     np.stack([one, zero, -s_th], -1)], -2)


# --- kinematics ---------------------------------------------------------------------------------------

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
    hand_velocities(v_j). Pass one to several model functions to evaluate the kinematics once."""

    def __init__(self, params: SrbParameters, x: np.ndarray):
        self.params, self.x = params, x
        euler = x[:, layout.EULER]
        self.R = rotation_zyx(euler)
        self.W = euler_rate_map(euler)
        self._base_velocity = None
        self._arms = {}

    @property
    def base_velocity(self):
        if self._base_velocity is None:
            A = _momentum_matrix(self.params, self.R, self.W)
            self._base_velocity = np.linalg.solve(A, self.x[:, layout.BASE_MOMENTUM][..., None])[..., 0]
        return self._base_velocity

    @property
    def omega(self):
        return (self.W @ self.base_velocity[:, 2:5, None])[..., 0]

    @property
    def ball_velocity(self):
        v = self.base_velocity
        return np.concatenate([v[:, 0:2], np.zeros_like(v[:, :1])], 1)

    @property
    def ball_centre(self):
        p = self.x[:, layout.POSITION]
        return np.concatenate([p, np.full_like(p[:, :1], self.params.ball_radius)], 1)

    def _rotate(self, arm: int, joint: int, v):
        """R(axis, q) v for the batch (Rodrigues on vectors: two constant matrix products)."""
        k = self.params.arms
        angle = self.x[:, layout.ARM_POSITIONS.start + 3 * arm + joint][:, None]
        return (v + np.sin(angle) * (v @ k.skews[arm, joint].T)
                + (1.0 - np.cos(angle)) * (v @ k.skews_squared[arm, joint].T))

    def arm(self, arm: int):
        """(a, y1, y2): hand centre a (n, 3) in body frame, and the partial chains below the shoulder
        y1 = R1 (e + R2 w), y2 = e + R2 w that its derivatives reuse."""
        if arm not in self._arms:
            k = self.params.arms
            n = self.x.shape[0]
            y2 = k.elbow[arm] + self._rotate(arm, 2, np.broadcast_to(k.wrist[arm], (n, 3)))
            y1 = self._rotate(arm, 1, y2)
            self._arms[arm] = (k.shoulder[arm] + self._rotate(arm, 0, y1), y1, y2)
        return self._arms[arm]

    def arm_jacobian(self, arm: int):
        """da/dq (n, 3, 3) in body frame, columns: the arm's three joints."""
        k = self.params.arms
        _, y1, y2 = self.arm(arm)
        K = k.skews[arm]
        n = self.x.shape[0]
        d0 = self._rotate(arm, 0, y1 @ K[0].T)
        d1 = self._rotate(arm, 0, self._rotate(arm, 1, y2 @ K[1].T))
        d2 = self._rotate(arm, 0, self._rotate(arm, 1, self._rotate(arm, 2, np.broadcast_to(K[2] @ k.wrist[arm], (n, 3)))))
        return np.stack([d0, d1, d2], -1)

    @functools.cached_property
    def _hand_offsets(self):
        return np.stack([(self.R @ self.arm(i)[0][..., None])[..., 0] for i in range(layout.NUM_ARMS)], 1)

    def hand_offsets(self):
        """Hand centres relative to the ball centre, world, (n, 2, 3)."""
        return self._hand_offsets

    def hand_velocities(self, v_j):
        offsets = self.hand_offsets()
        out = []
        for i in range(layout.NUM_ARMS):
            adot_W = (self.R @ (self.arm_jacobian(i) @ v_j[:, 3 * i: 3 * i + 3, None]))[..., 0]
            out.append(self.ball_velocity + cross(self.omega, offsets[:, i]) + adot_W)
        return np.stack(out, 1)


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


# --- dynamics -----------------------------------------------------------------------------------------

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
        + f_imbd[:, 2:3] * _yaw_torque_axis(k.W)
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
    return _yaw_torque_axis(euler_rate_map(euler))


def _yaw_torque_axis(W):
    normal = cross(W[:, :, 1], W[:, :, 2])
    return normal / normal[:, 2:3]


def discrete_dynamics(params: SrbParameters, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """x_{k+1} = x_k + dt f(x_k, u_k): the transcription's explicit-Euler step."""
    return x + dt * dynamics(params, x, u)


def input_matrix(params: SrbParameters, x: np.ndarray, kinematics: Kinematics | None = None) -> np.ndarray:
    """df/du (n, 16, 15): the dynamics are affine in the hybrid input, f = f(x, 0) + B(x) u. Forces
    enter Newton's rows directly and the angular-momentum rows through their moment arms (the hand
    offsets from the ball centre), the yaw torque along W^-T e1, joint rates the joint angles."""
    k = kinematics or Kinematics(params, x)
    n = x.shape[0]
    B = np.zeros((n, layout.STATE_SIZE, HybridInput.SIZE))
    momentum, angular = layout.MOMENTUM, layout.ANGULAR_MOMENTUM
    B[:, momentum, HybridInput.IMBD.start:HybridInput.IMBD.start + 2] = np.eye(2)
    B[:, angular, HybridInput.IMBD.start + 2] = _yaw_torque_axis(k.W).real
    offsets = k.hand_offsets().real
    for arm in range(layout.NUM_ARMS):
        force = HybridInput.contact_force(arm)
        B[:, momentum, force.start:force.start + 2] = np.eye(2)
        B[:, angular, force] = _skew(offsets[:, arm])  # d(a x f)/df
    B[:, layout.ARM_POSITIONS, HybridInput.JOINT_VELOCITY] = np.eye(6)
    return B


# The dynamics do not depend on where the ball is (translation invariance): no perturbation there.
_DYNAMICS_STATE_COLUMNS = np.setdiff1d(np.arange(layout.STATE_SIZE), np.arange(layout.STATE_SIZE)[layout.POSITION])


def dynamics_jacobians(params: SrbParameters, x: np.ndarray, u: np.ndarray):
    """(f (n, 16), df/dx (n, 16, 16), df/du (n, 16, 15)): df/dx by complex step (wallbounce.derivatives)
    over the columns f depends on, df/du exactly from `input_matrix`."""
    from wallbounce.derivatives import complex_step_jacobian, held_over_batch

    value, (A,) = complex_step_jacobian(lambda xx: dynamics(params, xx, held_over_batch(u, xx)), x,
                                        columns=[_DYNAMICS_STATE_COLUMNS])
    return value, A, input_matrix(params, x)


def discrete_dynamics_jacobians(params: SrbParameters, x: np.ndarray, u: np.ndarray, dt: float):
    """(x_{k+1}, dx_{k+1}/dx_k, dx_{k+1}/du_k) of discrete_dynamics."""
    f, A, B = dynamics_jacobians(params, x, u)
    return x + dt * f, np.eye(x.shape[1]) + dt * A, dt * B


def upright_states(params: SrbParameters, positions_xy, velocities_xy, yaw=0.0, arm_positions=None) -> np.ndarray:
    """MPC states (n, 16) of the robot upright at `positions_xy` (n, 2), moving at `velocities_xy` (n, 2,
    m/s) without turning, at `yaw` (rad), arms at `arm_positions` (default nominal): its momenta are
    A_b(q_b) [v, 0, 0, 0]."""
    from wallbounce.robot import NOMINAL_ARM_POSITIONS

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


# --- one state at a time (the 1 kHz systems) -----------------------------------------------------------
# The batched functions above cost tens of µs per call on one state in numpy's per-call overhead; these
# evaluate the same maps for a single state in float arithmetic (tests/test_srb.py compares them).

def rotation_zyx_one(euler) -> np.ndarray:
    """R_WB (3, 3) for one euler (3,) = [psi, theta, phi]: rotation_zyx of a single state."""
    psi, theta, phi = euler
    cz, sz, cy, sy = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    cx, sx = math.cos(phi), math.sin(phi)
    return np.array([[cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
                     [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
                     [-sy, cy * sx, cy * cx]])


def base_velocity_one(params: SrbParameters, x: np.ndarray) -> np.ndarray:
    """qdot_b (5,) = A_b^-1 h_b for one state x (16,): base_velocity of a single state.

    With omega = W [psi_dot, theta_dot, phi_dot] and r = R com_B, A_b says m v = h - m_a (omega x r)_xy
    and l = I_P omega + m_a r x (v, 0); eliminating v leaves the symmetric 3 x 3 system
    (I_P + m_a^2 / m [r]x P [r]x) omega = l - m_a / m r x (h, 0), P = diag(1, 1, 0), solved by
    cofactors; the ZYX Euler rates follow from omega in closed form.
    """
    R = rotation_zyx_one(x[layout.EULER])
    r0, r1, r2 = (R @ params.com_B).tolist()
    I_P = (R @ params.inertia_B @ R.T).tolist()
    h0, h1, l0, l1, l2 = x[layout.BASE_MOMENTUM].tolist()
    m, m_a = params.effective_mass, params.upper_mass
    k, q = m_a * m_a / m, m_a / m
    a, b, c = I_P[0][0] - k * r2 * r2, I_P[0][1], I_P[0][2] + k * r2 * r0
    d, e, f = I_P[1][1] - k * r2 * r2, I_P[1][2] + k * r2 * r1, I_P[2][2] - k * (r0 * r0 + r1 * r1)
    b0, b1, b2 = l0 + q * r2 * h1, l1 - q * r2 * h0, l2 - q * (r0 * h1 - r1 * h0)
    C00, C01, C02 = d * f - e * e, c * e - b * f, b * e - c * d
    C11, C12, C22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * C00 + b * C01 + c * C02
    w0 = (C00 * b0 + C01 * b1 + C02 * b2) / det
    w1 = (C01 * b0 + C11 * b1 + C12 * b2) / det
    w2 = (C02 * b0 + C12 * b1 + C22 * b2) / det
    v0, v1 = (h0 + m_a * (r1 * w2 - r2 * w1)) / m, (h1 + m_a * (r2 * w0 - r0 * w2)) / m
    # omega in the yawed frame is (phi_dot cos(theta), theta_dot, psi_dot - phi_dot sin(theta)).
    psi, theta = float(x[layout.YAW]), float(x[layout.PITCH])
    cz, sz = math.cos(psi), math.sin(psi)
    phi_dot = (cz * w0 + sz * w1) / math.cos(theta)
    return np.array([v0, v1, w2 + phi_dot * math.sin(theta), -sz * w0 + cz * w1, phi_dot])
