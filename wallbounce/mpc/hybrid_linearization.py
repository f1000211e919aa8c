"""The hybrid MPC's linearisation, compiled: dynamics, contact rows and their Jacobians in one pass.

`HybridProblem.linearize` was the hybrid tick's largest cost after the QP: the numpy model (srb,
hybrid_contact, environment) evaluates it with several hundred array operations on 20-knot batches,
each costing about the same whatever its size. This module evaluates the same maps knot by knot in
numba-compiled scalar code. It is not a second model: every function names the numpy function
whose formulas it repeats, tests/test_hybrid_linearization.py holds the two equal to rounding, and
the numpy model stays the one tested against the MultibodyPlant and the complex step, and the one
the contact-implicit MPC, the transcriptions and the figures use.

The compiled functions write into arrays their caller allocates (numba allocates every array a
function returns, and on these 3-vectors the allocations, not the arithmetic, were most of the
time). They are compiled on first use and cached beside this file (numba's `cache=True`), so a new
process, such as an MPC worker, loads them instead of compiling.
"""

from __future__ import annotations

import collections
import dataclasses
import functools

import numba
import numpy as np

from wallbounce.contact import clearance, compiled_geometry
from wallbounce.contact.compiled_geometry import PRESENT, PRESENT_OBSTACLES, SURFACES
from wallbounce.contact.geometry import Environment
from wallbounce.contact.hybrid import CONSTRAINT_ROWS, HAND_ROWS
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb, srb_compiled
from wallbounce.model.layout import HybridInput
from wallbounce.optim import compiled_algebra

# error_model="numpy": a division by zero gives inf or NaN, as in the numpy model, instead of raising.
_jit = numba.njit(cache=True, error_model="numpy")

NX, NU, ROWS = layout.STATE_SIZE, HybridInput.SIZE, CONSTRAINT_ROWS
BODY = srb.NUM_BODY_SPHERES  # the body's clearance rows, after both arms' ROWS each
CLEARANCE = clearance.NUM_SPHERES  # the clearance rows: the body's BODY, then the hands'
PATH_ROWS = 2 * ROWS + CLEARANCE
FAR = clearance.FAR
# The layout's offsets as plain ints, which numba folds as constants.
_EULER = layout.EULER.start
_POSITION = layout.POSITION.start
_ARM_Q = layout.ARM_POSITIONS.start
_FORCE = HybridInput.CONTACT_FORCE.start
_JOINT_RATE = HybridInput.JOINT_VELOCITY.start
_floats = functools.partial(np.ascontiguousarray, dtype=float)

# The kernels' scratch, allocated once per `_linearize` call (not at every knot: allocations cost more
# than the arithmetic on these 3-vectors) and passed down by name. Numba compiles a namedtuple of
# arrays as a record of typed fields. Every field is a 3-vector or a 3 x 3 matrix unless noted.
HandsWork = collections.namedtuple("HandsWork", ["y1", "y2", "a", "t", "t2", "joint_rotations", "R01"])
HandsWork.__doc__ = "`_hands`' scratch: joint_rotations (3, 3, 3), one per joint of the arm."
RowsWork = collections.namedtuple("RowsWork", ["e_n", "e_t", "e_b", "velocity", "hand_next", "derivative", "de_n",
                                               "de_t", "de_b"])
RowsWork.__doc__ = "`_arm_rows`' scratch (hand_next: the hand at the stage's end, set by the caller)."
DynamicsWork = collections.namedtuple("DynamicsWork", [
    "r", "omega", "v_ball", "t", "t2", "s", "gravity", "N", "axis", "I_omega", "omega_j", "r_j", "dN",
    "W", "I_P", "temp", "R_T", "explicit", "dW_T", "qd", "dA_v", "A_b", "A_inv", "dv", "D_v"])
DynamicsWork.__doc__ = ("`_dynamics`' scratch: dW_T (3, 3, 3); qd, dA_v (5,); A_b, A_inv (5, 5); dv (5, 16); "
                        "D_v (3, 5).")


@dataclasses.dataclass(frozen=True)
class CompiledModel:
    """What the compiled code reads, as arrays: the SRB parameters, the friction coefficient, and the
    environment (its shapes' table, from which the compiled code evaluates a scene of primitives'
    field; a scene with a convex mesh is queried through its SceneGraph, outside the compiled code).

    constants: [effective_mass (kg), upper_mass (kg), ball_radius (m), gravity (m/s^2), hand_radius (m), mu].
    com_B (3,), inertia_B (3, 3), shoulder (2, 3), axes (2, 3, 3), elbow (2, 3), wrist (2, 3): as in
    srb.SrbParameters and srb.ArmKinematics.
    shape_table, planes: `Environment.shape_table` and `Environment.planes` (compiled_geometry's view
    of the shapes, for the primitives' distance and every shape's gradient turn).
    body_spheres (NUM_BODY_SPHERES, 4): srb.SrbParameters.body_spheres.
    moments (2, 2, 3): srb.ArmKinematics.mass_moments.
    """

    constants: np.ndarray
    com_B: np.ndarray
    inertia_B: np.ndarray
    shoulder: np.ndarray
    axes: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray
    environment: Environment
    shape_table: np.ndarray
    planes: np.ndarray
    body_spheres: np.ndarray
    moments: np.ndarray

    @staticmethod
    def build(model: srb.SrbParameters, environment: Environment, contact: ContactParams) -> "CompiledModel":
        arms = model.arms
        compiled = CompiledModel(
            constants=np.array([model.effective_mass, model.upper_mass, model.ball_radius, model.gravity,
                                arms.hand_radius, contact.mu], float),
            com_B=_floats(model.com_B), inertia_B=_floats(model.inertia_B), shoulder=_floats(arms.shoulder),
            axes=_floats(arms.axes), elbow=_floats(arms.elbow), wrist=_floats(arms.wrist),
            environment=environment, shape_table=_floats(environment.shape_table), planes=_floats(environment.planes),
            body_spheres=_floats(model.body_spheres), moments=_floats(arms.mass_moments))
        # Compiled (or loaded from numba's cache) here, where the MPC is built, not at its first tick.
        linearize(compiled, np.zeros((1, NX)), np.zeros((1, NU)), np.ones(1))
        return compiled


def linearize(compiled: CompiledModel, x: np.ndarray, u: np.ndarray, dt: np.ndarray, time: float = 0.0,
              closed: np.ndarray | None = None):
    """((F, dF/dx, dF/du), (g, dg/dx, dg/du)) of the stages from states x (n, 16), inputs u (n, 15)
    and durations dt (n,) s: F = x + dt f(x, u) (n, 16) with its Jacobians (n, 16, 16), (n, 16, 15),
    and the path rows g (n, PATH_ROWS), both arms' contact rows (the hand's, then the joint torques
    at x_k: srb.arm_joint_torques), then the clearance rows at F (the
    body spheres' gaps to the shapes present at `time` (s), the hands' to the obstacles present),
    with theirs (n, PATH_ROWS, 16), (n, PATH_ROWS, 15): what `HybridProblem.dynamics` and
    `HybridProblem._chained_rows` give. `closed` (n, 2) bool, each stage's arm modes (None: all
    closed): an open arm's torque rows, which no bound holds, are left zero with their Jacobians
    (the chains' second derivatives were a tenth of a tick's instructions).

    The compiled stages (dynamics, and the hands at x_k and at F with FK's Jacobians, the body's
    spheres at F with theirs), the environment's field at those 4 n hand centres (the contact
    surfaces'; at F also the obstacles') and n BODY sphere centres (distance, gradient, nearest
    shape), and the compiled rows. For a scene of primitives
    (`Environment.primitive`) the field is compiled_geometry's closed form and all run in one
    compiled call, with no Python call per point (the SceneGraph query through the bindings cost
    about 1.9 us a point, 80 points a tick at N = 20 for the hands alone); with a convex mesh the
    field is the SceneGraph query between two compiled passes."""
    n = x.shape[0]
    dynamics = np.empty((n, NX)), np.empty((n, NX, NX)), np.empty((n, NX, NU))
    rows = np.empty((n, PATH_ROWS)), np.empty((n, PATH_ROWS, NX)), np.empty((n, PATH_ROWS, NU))
    hands, P_x = np.empty((2, n, 2, 3)), np.zeros((2, n, 2, 3, NX))  # [0]: at x_k, [1]: at F(x_k, u_k)
    centres, C_x = np.empty((n, BODY, 3)), np.zeros((n, BODY, 3, NX))  # the body's spheres at F(x_k, u_k)
    c = compiled
    x, u, dt, time = _floats(x), _floats(u), _floats(dt).reshape(-1), float(time)
    closed = np.ones((n, 2), np.bool_) if closed is None else np.ascontiguousarray(closed, dtype=np.bool_)
    if c.environment.primitive:
        _linearize_primitive(x, u, dt, time, c.constants, c.com_B, c.inertia_B, c.shoulder, c.axes, c.elbow,
                             c.wrist, c.shape_table, c.planes, c.body_spheres, *dynamics, hands, P_x, centres, C_x,
                             *rows)
        _torque_rows(x, u, closed, c.constants[3], c.axes, c.elbow, c.wrist, c.moments, *rows)
        return dynamics, rows
    _stages(x, u, dt, c.constants, c.com_B, c.inertia_B, c.shoulder, c.axes, c.elbow, c.wrist, *dynamics, hands, P_x)
    _body_centres(dynamics[0], c.constants[2], c.body_spheres, centres, C_x)
    query = c.environment.scene_graph_query
    distance, gradient, index = query(hands.reshape(-1, 3), SURFACES)
    _all_rows(u, dt, c.constants, c.shape_table, c.planes, hands, P_x, distance.reshape(2, n, 2),
              gradient.reshape(2, n, 2, 3), index.reshape(2, n, 2), dynamics[1], dynamics[2], *rows)
    distance, gradient, _ = query(centres.reshape(-1, 3), PRESENT, time)
    hand_distance, hand_gradient, _ = query(hands[1].reshape(-1, 3), PRESENT_OBSTACLES, time)
    _clearance_rows(c.body_spheres, c.constants[4], distance.reshape(n, BODY), gradient.reshape(n, BODY, 3), C_x,
                    hand_distance.reshape(n, 2), hand_gradient.reshape(n, 2, 3), P_x[1], dynamics[1], dynamics[2],
                    *rows)
    _torque_rows(x, u, closed, c.constants[3], c.axes, c.elbow, c.wrist, c.moments, *rows)
    return dynamics, rows


# --- small linear algebra, into `out` -----------------------------------------------------------------

# --- kinematics (srb.Kinematics) ------------------------------------------------------------------------

@_jit
def _rotation(psi, theta, phi, R, W_T):
    """R_WB (srb.rotation_zyx) and the Euler-rate map's columns W_T[j] = W[:, j] (srb.euler_rate_map)."""
    srb_compiled.rotation_zyx_into(psi, theta, phi, R)
    cz, sz, cy, sy = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    W_T[0, 0], W_T[0, 1], W_T[0, 2] = 0.0, 0.0, 1.0
    W_T[1, 0], W_T[1, 1], W_T[1, 2] = -sz, cz, 0.0
    W_T[2, 0], W_T[2, 1], W_T[2, 2] = cz * cy, sz * cy, -sy


@_jit
def _rate_map_derivatives(psi, theta, dW_T):
    """dW_T[j, c] = d W[:, c] / d e_j (srb._euler_rate_map_derivatives, columns as rows)."""
    cz, sz, cy, sy = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    dW_T[:] = 0.0
    dW_T[0, 1, 0], dW_T[0, 1, 1] = -cz, -sz
    dW_T[0, 2, 0], dW_T[0, 2, 1] = -sz * cy, cz * cy
    dW_T[1, 2, 0], dW_T[1, 2, 1], dW_T[1, 2, 2] = -cz * sy, -sz * sy, -cy


@_jit
def _hands(xk, R, W_T, ball_radius, shoulder, axes, elbow, wrist, hands, offsets, J_world, P_x, work):
    """At state xk, into the arrays given: hand centres (2, 3, world), their offsets o = R a from the
    ball centre (2, 3), the arm Jacobians in world R da/dq as rows per joint (2, 3 joints, 3), and
    dFK/dx (2, 3, 16), whose entries outside its position, Euler and own-arm columns are left as
    they are (zero). srb.hand_jacobians and srb.Kinematics.arm_jacobians_world.
    `work`: a HandsWork."""
    y1, y2, a, t, t2, Rj, R01 = work.y1, work.y2, work.a, work.t, work.t2, work.joint_rotations, work.R01
    for arm in range(2):
        for j in range(3):
            srb_compiled.joint_rotation(axes[arm, j], xk[_ARM_Q + 3 * arm + j], Rj[j])
        # a = shoulder + R0 R1 (elbow + R2 wrist), and the joints' columns of da/dq (srb._arms).
        compiled_algebra.matrix_vector_into(Rj[2], wrist[arm], y2)
        y2 += elbow[arm]
        compiled_algebra.matrix_vector_into(Rj[1], y2, y1)
        compiled_algebra.matrix_matrix_into(Rj[0], Rj[1], R01, False)
        compiled_algebra.matrix_vector_into(Rj[0], y1, a)
        a += shoulder[arm]
        compiled_algebra.matrix_vector_into(R, a, offsets[arm])
        hands[arm, 0] = xk[_POSITION] + offsets[arm, 0]
        hands[arm, 1] = xk[_POSITION + 1] + offsets[arm, 1]
        hands[arm, 2] = ball_radius + offsets[arm, 2]
        compiled_algebra.cross_into(axes[arm, 0], y1, t)
        compiled_algebra.matrix_vector_into(Rj[0], t, t2)
        compiled_algebra.matrix_vector_into(R, t2, J_world[arm, 0])
        compiled_algebra.cross_into(axes[arm, 1], y2, t)
        compiled_algebra.matrix_vector_into(R01, t, t2)
        compiled_algebra.matrix_vector_into(R, t2, J_world[arm, 1])
        compiled_algebra.cross_into(axes[arm, 2], wrist[arm], t)
        compiled_algebra.matrix_vector_into(Rj[2], t, t2)
        compiled_algebra.matrix_vector_into(R01, t2, t)
        compiled_algebra.matrix_vector_into(R, t, J_world[arm, 2])
        P_x[arm, 0, _POSITION] = P_x[arm, 1, _POSITION + 1] = 1.0
        for j in range(3):
            compiled_algebra.cross_into(W_T[j], offsets[arm], t)
            for i in range(3):
                P_x[arm, i, _EULER + j] = t[i]
                P_x[arm, i, _ARM_Q + 3 * arm + j] = J_world[arm, j, i]


@_jit
def _hands_work():
    v = np.empty
    return HandsWork(v(3), v(3), v(3), v(3), v(3), v((3, 3, 3)), v((3, 3)))


# --- dynamics (srb.dynamics_jacobians) ------------------------------------------------------------------

@_jit
def _dynamics(xk, uk, R, W_T, offsets, J_world, constants, com_B, inertia_B, f, A, B, work):
    """f (16,), df/dx (16, 16) and df/du (16, 15) at one knot, into the arrays given; A's rows other
    than the angular momentum's and the base pose's, and B's state-independent entries, are left as
    they are (srb.dynamics_jacobians sets the first zero, `_input_matrix_template` the second).
    `work`: a DynamicsWork."""
    M, m, g = constants[0], constants[1], constants[3]
    tau_z = uk[2]
    force = (uk[_FORCE:_FORCE + 3], uk[_FORCE + 3:_FORCE + 6])
    w = work
    r, omega, v_ball, t, t2, s = w.r, w.omega, w.v_ball, w.t, w.t2, w.s
    gravity, N, axis, I_omega, omega_j, r_j, dN = w.gravity, w.N, w.axis, w.I_omega, w.omega_j, w.r_j, w.dN
    W, I_P, temp, R_T, explicit, dW_T = w.W, w.I_P, w.temp, w.R_T, w.explicit, w.dW_T
    qd, dA_v, A_b, A_inv, dv, D_v = w.qd, w.dA_v, w.A_b, w.A_inv, w.dv, w.D_v
    W[:] = W_T.T
    compiled_algebra.matrix_vector_into(R, com_B, r)
    compiled_algebra.matrix_matrix_into(R, inertia_B, temp, False)
    R_T[:] = R.T
    compiled_algebra.matrix_matrix_into(temp, R_T, I_P, False)
    # The momentum matrix A_b (srb._momentum_matrix) and qdot_b = A_b^-1 h_b.
    A_b[:] = 0.0
    A_b[0, 0] = A_b[1, 1] = M
    for j in range(3):
        compiled_algebra.cross_into(W_T[j], r, t)  # [r]x W = -(W_j x r) column by column
        A_b[0, 2 + j], A_b[1, 2 + j] = m * t[0], m * t[1]
        for i in range(3):
            A_b[2 + i, 2 + j] = I_P[i, 0] * W[0, j] + I_P[i, 1] * W[1, j] + I_P[i, 2] * W[2, j]
    A_b[2, 1], A_b[3, 0] = -m * r[2], m * r[2]  # m_a [r]x, its columns x and y
    A_b[4, 0], A_b[4, 1] = -m * r[1], m * r[0]
    compiled_algebra.inverse_into(A_b, A_inv)
    compiled_algebra.matrix_vector_into(A_inv, xk[0:5], qd)
    compiled_algebra.matrix_vector_into(W, qd[2:5], omega)
    v_ball[0], v_ball[1], v_ball[2] = qd[0], qd[1], 0.0
    gravity[0], gravity[1], gravity[2] = 0.0, 0.0, m * g
    compiled_algebra.cross_into(W_T[1], W_T[2], N)
    for i in range(3):
        axis[i] = N[i] / N[2]

    f[0] = uk[0] + force[0][0] + force[1][0]
    f[1] = uk[1] + force[0][1] + force[1][1]
    angular = f[2:5]
    for i in range(3):
        angular[i] = tau_z * axis[i]
    compiled_algebra.add_cross_into(offsets[0], force[0], 1.0, angular)
    compiled_algebra.add_cross_into(offsets[1], force[1], 1.0, angular)
    compiled_algebra.add_cross_into(r, gravity, 1.0, angular)
    compiled_algebra.cross_into(omega, r, t)
    compiled_algebra.add_cross_into(v_ball, t, -m, angular)
    f[5:10] = qd
    f[10:16] = uk[_JOINT_RATE:_JOINT_RATE + 6]

    # d qdot_b / dx (srb.Kinematics.base_velocity_jacobian) and the explicit d l_dot / d e_j.
    _rate_map_derivatives(xk[_EULER], xk[_EULER + 1], dW_T)
    compiled_algebra.matrix_vector_into(I_P, omega, I_omega)
    dv[:] = 0.0
    dv[:, 0:5] = A_inv
    explicit[:] = 0.0  # [j, xyz]
    for j in range(3):
        W_j = W_T[j]
        omega_j[:] = 0.0
        for c in range(3):
            for i in range(3):
                omega_j[i] += dW_T[j, c, i] * qd[2 + c]
        compiled_algebra.cross_into(W_j, r, r_j)
        s[:] = 0.0  # omega_j x r + omega x r_j: the change of omega x r
        compiled_algebra.add_cross_into(omega_j, r, 1.0, s)
        compiled_algebra.add_cross_into(omega, r_j, 1.0, s)
        dA_v[0], dA_v[1] = m * s[0], m * s[1]
        compiled_algebra.cross_into(W_j, omega, t)
        for i in range(3):
            t2[i] = omega_j[i] - t[i]
        compiled_algebra.matrix_vector_into(I_P, t2, t)
        t2[:] = 0.0
        compiled_algebra.add_cross_into(r_j, v_ball, m, t2)
        compiled_algebra.add_cross_into(W_j, I_omega, 1.0, t2)
        for i in range(3):
            dA_v[2 + i] = t2[i] + t[i]
        for i in range(5):
            total = 0.0
            for c in range(5):
                total += A_inv[i, c] * dA_v[c]
            dv[i, _EULER + j] = -total
        # The yaw-torque axis n = N / N_z, N = W_1 x W_2.
        dN[:] = 0.0
        compiled_algebra.add_cross_into(dW_T[j, 1], W_T[2], 1.0, dN)
        compiled_algebra.add_cross_into(W_T[1], dW_T[j, 2], 1.0, dN)
        e = explicit[j]
        for i in range(3):
            e[i] = tau_z * (dN[i] - axis[i] * dN[2]) / N[2]
        for arm in range(2):
            compiled_algebra.cross_into(W_j, offsets[arm], t)
            compiled_algebra.add_cross_into(t, force[arm], 1.0, e)
        compiled_algebra.add_cross_into(r_j, gravity, 1.0, e)
        compiled_algebra.add_cross_into(v_ball, s, -m, e)

    # d l_dot / d qdot_b with qdot_b in the Coriolis term: m [omega x r]x on v_xy, m [v]x [r]x W on
    # the Euler rates ([v]x [r]x = r v^T - (v . r) I).
    compiled_algebra.cross_into(omega, r, t)
    D_v[0, 0], D_v[1, 0], D_v[2, 0] = 0.0, m * t[2], -m * t[1]
    D_v[0, 1], D_v[1, 1], D_v[2, 1] = -m * t[2], 0.0, m * t[0]
    vr = compiled_algebra.dot3(v_ball, r)
    for i in range(3):
        for k in range(3):
            temp[i, k] = m * (r[i] * v_ball[k] - (vr if i == k else 0.0))
    for i in range(3):
        for j in range(3):
            D_v[i, 2 + j] = temp[i, 0] * W[0, j] + temp[i, 1] * W[1, j] + temp[i, 2] * W[2, j]
    compiled_algebra.matrix_matrix_into(D_v, dv, A[2:5], False)
    for j in range(3):
        for i in range(3):
            A[2 + i, _EULER + j] += explicit[j, i]
    A[5:10] = dv
    for arm in range(2):
        for j in range(3):  # d(o x f)/dq_j = (R da/dq_j) x f
            compiled_algebra.cross_into(J_world[arm, j], force[arm], t)
            for i in range(3):
                A[2 + i, _ARM_Q + 3 * arm + j] = t[i]

    # srb.input_matrix: the yaw torque along n, each force through its moment arm [o]x.
    for arm in range(2):
        o = offsets[arm]
        column = _FORCE + 3 * arm
        B[2, column + 1], B[2, column + 2] = -o[2], o[1]
        B[3, column], B[3, column + 2] = o[2], -o[0]
        B[4, column], B[4, column + 1] = -o[1], o[0]
    for i in range(3):
        B[2 + i, 2] = axis[i]


@_jit
def _dynamics_work():
    v = np.empty
    return DynamicsWork(v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3), v(3),
                        v((3, 3)), v((3, 3)), v((3, 3)), v((3, 3)), v((3, 3)), v((3, 3, 3)),
                        v(5), v(5), v((5, 5)), v((5, 5)), v((5, NX)), v((3, 5)))


# --- contact rows (hybrid.rows_and_jacobians) -----------------------------------------------------

@_jit
def _arm_rows(hand, gradient_here, distance_here, index_here, gap, gradient, force, dt, table, planes, mu,
              rows, R_p, R_next, R_f, work):
    """One arm's rows (12,) over a stage and their Jacobians (12, 3) with respect to its hand at both
    ends and its force, into the arrays given (R_p and R_next zero outside the rows written, R_f
    zero outside rows 4-8 and the identity of rows 9-11): hybrid.rows_and_jacobians. The hand's
    query (gradient (3,), distance, nearest shape's index) at this knot gives the frame; the gap (m)
    and gradient (3,) at the next knot's hand, the gap row. `work`: a RowsWork."""
    e_n, e_t, e_b, velocity = work.e_n, work.e_t, work.e_b, work.velocity
    derivative, de_n, de_t, de_b = work.derivative, work.de_n, work.de_t, work.de_b
    if index_here < 0:
        derivative[:] = 0.0
    else:
        compiled_geometry.gradient_derivative(hand, distance_here, gradient_here, table[index_here], planes,
                                              derivative)
    compiled_geometry.frame(gradient_here, derivative, e_n, de_n, e_t, de_t, e_b, de_b)
    hand_next = work.hand_next
    for i in range(3):
        velocity[i] = (hand_next[i] - hand[i]) / dt
    normal, tangent = compiled_algebra.dot3(force, e_n), compiled_algebra.dot3(force, e_t)
    across = compiled_algebra.dot3(force, e_b)
    mu_normal = mu * normal
    rows[0], rows[1] = compiled_algebra.dot3(velocity, e_n), compiled_algebra.dot3(velocity, e_t)
    rows[2] = compiled_algebra.dot3(velocity, e_b)
    rows[3] = 1e3 if np.isinf(gap) else gap  # far from any wall: it only ever meets ">= 0"
    rows[4] = normal
    rows[5], rows[6] = tangent - mu_normal, -tangent - mu_normal
    rows[7], rows[8] = across - mu_normal, -across - mu_normal
    rows[9], rows[10], rows[11] = force[0], force[1], force[2]
    for k in range(3):
        # (v, f) . d(e_n, e_t, e_b)/dp: the frame turns with the hand where the surface curves.
        v_de_n = velocity[0] * de_n[0, k] + velocity[1] * de_n[1, k] + velocity[2] * de_n[2, k]
        v_de_t = velocity[0] * de_t[0, k] + velocity[1] * de_t[1, k] + velocity[2] * de_t[2, k]
        v_de_b = velocity[0] * de_b[0, k] + velocity[1] * de_b[1, k] + velocity[2] * de_b[2, k]
        f_de_n = force[0] * de_n[0, k] + force[1] * de_n[1, k] + force[2] * de_n[2, k]
        f_de_t = force[0] * de_t[0, k] + force[1] * de_t[1, k] + force[2] * de_t[2, k]
        f_de_b = force[0] * de_b[0, k] + force[1] * de_b[1, k] + force[2] * de_b[2, k]
        R_p[0, k] = -e_n[k] / dt + v_de_n
        R_p[1, k] = -e_t[k] / dt + v_de_t
        R_p[2, k] = -e_b[k] / dt + v_de_b
        R_p[4, k] = f_de_n
        R_p[5, k], R_p[6, k] = -mu * f_de_n + f_de_t, -mu * f_de_n - f_de_t
        R_p[7, k], R_p[8, k] = -mu * f_de_n + f_de_b, -mu * f_de_n - f_de_b
        R_next[0, k], R_next[1, k], R_next[2, k] = e_n[k] / dt, e_t[k] / dt, e_b[k] / dt
        R_next[3, k] = gradient[k]
        R_f[4, k] = e_n[k]
        R_f[5, k], R_f[6, k] = -mu * e_n[k] + e_t[k], -mu * e_n[k] - e_t[k]
        R_f[7, k], R_f[8, k] = -mu * e_n[k] + e_b[k], -mu * e_n[k] - e_b[k]


@_jit
def _arm_rows_work():
    v = np.empty
    return RowsWork(v(3), v(3), v(3), v(3), v(3), v((3, 3)), v((3, 3)), v((3, 3)), v((3, 3)))


# --- joint torque rows (srb.arm_joint_torques) ----------------------------------------------------

@_jit
def _triple(b, k, v):
    """b . (k x v) of 3-vectors."""
    return b[0] * (k[1] * v[2] - k[2] * v[1]) + b[1] * (k[2] * v[0] - k[0] * v[2]) + b[2] * (k[0] * v[1] - k[1] * v[0])


@_jit
def _lever(A, k, e, w, b, tau, H, J, work):
    """One arm's chain a = R0 R1 (e + R2 w) (srb._chain_derivatives) pushed by b (3,, body axes), into
    the arrays given: its Jacobian's columns J[j] = da/dq_j (3, 3; body axes), tau_j = b . J[j] (3,)
    and H[j, i] = b . d^2a / dq_i dq_j (3, 3). With b_0 = R0^T b, b_1 = R1^T b_0, b_2 = R2^T b_1 every
    second derivative is b_i . (k_i x v) for a vector v of the chain. A (3, 3, 3): the joint
    rotations; k (3, 3): the axes. `work`: (9, 3) scratch."""
    b0, b1, b2, y1, y2, u1, w2, t, v = work[0], work[1], work[2], work[3], work[4], work[5], work[6], work[7], work[8]
    compiled_algebra.transposed_matrix_vector_into(A[0], b, b0)
    compiled_algebra.transposed_matrix_vector_into(A[1], b0, b1)
    compiled_algebra.transposed_matrix_vector_into(A[2], b1, b2)
    compiled_algebra.matrix_vector_into(A[2], w, y2)
    for i in range(3):
        y2[i] += e[i]
    compiled_algebra.matrix_vector_into(A[1], y2, y1)
    compiled_algebra.cross_into(k[0], y1, t)
    compiled_algebra.matrix_vector_into(A[0], t, J[0])  # R0 (k0 x y1)
    H[0, 0] = _triple(b0, k[0], t)
    compiled_algebra.cross_into(k[1], y2, t)
    compiled_algebra.matrix_vector_into(A[1], t, u1)  # R1 (k1 x y2)
    compiled_algebra.matrix_vector_into(A[0], u1, J[1])
    H[0, 1] = H[1, 0] = _triple(b0, k[0], u1)
    H[1, 1] = _triple(b1, k[1], t)
    compiled_algebra.cross_into(k[2], w, t)
    H[2, 2] = _triple(b2, k[2], t)
    compiled_algebra.matrix_vector_into(A[2], t, w2)  # R2 (k2 x w)
    H[1, 2] = H[2, 1] = _triple(b1, k[1], w2)
    compiled_algebra.matrix_vector_into(A[1], w2, v)  # R1 R2 (k2 x w)
    compiled_algebra.matrix_vector_into(A[0], v, J[2])
    H[0, 2] = H[2, 0] = _triple(b0, k[0], v)
    for j in range(3):
        tau[j] = compiled_algebra.dot3(b, J[j])


@_jit
def _torque_rows(x, u, closed, gravity, axes, elbow, wrist, moments, g, G_x, G_u):
    """Each closed arm's (closed (n, 2) bool) joint torques tau = J^T R^T f + tau_g at the stages' starts x
    (n, 16) for the forces of u (n, 15) (srb.arm_joint_torques), added into its rows HAND_ROWS to ROWS
    of g, G_x (their arm-angle and Euler columns) and G_u (their force columns), which `_all_rows` left
    zero: the wall's force through the hand, then the arm's weight through its mass moments. The force
    columns are R J_j."""
    R, W_T, A = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3, 3))
    push, b, tau, H, J, T = np.empty(3), np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    work = np.empty((9, 3))
    g_W = np.zeros(3)
    g_W[2] = gravity
    for k in range(x.shape[0]):
        xk = x[k]
        _rotation(xk[_EULER], xk[_EULER + 1], xk[_EULER + 2], R, W_T)
        for arm in range(2):
            if not closed[k, arm]:
                continue
            for j in range(3):
                srb_compiled.joint_rotation(axes[arm, j], xk[_ARM_Q + 3 * arm + j], A[j])
            first = arm * ROWS + HAND_ROWS
            q_column, force_column = _ARM_Q + 3 * arm, _FORCE + 3 * arm
            for i in range(3):
                push[i] = u[k, force_column + i]
            _lever_from(A, axes[arm], elbow[arm], wrist[arm], push, R, b, tau, H, J, work)
            _add_lever_rows(g[k], G_x[k], first, q_column, push, R, W_T, tau, H, J, b, T)
            for j in range(3):
                for i in range(3):
                    G_u[k, first + j, force_column + i] = R[i, 0] * J[j, 0] + R[i, 1] * J[j, 1] + R[i, 2] * J[j, 2]
            _lever_from(A, axes[arm], moments[arm, 0], moments[arm, 1], g_W, R, b, tau, H, J, work)
            _add_lever_rows(g[k], G_x[k], first, q_column, g_W, R, W_T, tau, H, J, b, T)


@_jit
def _add_lever_rows(g, G_x, first, q_column, push, R, W_T, tau, H, J, b, T):
    """Adds one push's (3,, world) torques tau (3,) and their derivatives (`_lever`: H by the arm
    angles, J for the Euler columns d tau_j / d e_c = J_j . R^T (push x W_c)) into one stage's rows
    first to first + 3 of g and G_x (its arm angles from q_column). b, T: (3,) scratch."""
    for j in range(3):
        g[first + j] += tau[j]
        for i in range(3):
            G_x[first + j, q_column + i] += H[j, i]
    for c in range(3):
        compiled_algebra.cross_into(push, W_T[c], T)
        compiled_algebra.transposed_matrix_vector_into(R, T, b)
        for j in range(3):
            G_x[first + j, _EULER + c] += compiled_algebra.dot3(b, J[j])


@_jit
def _lever_from(A, k, e, w, push, R, b, tau, H, J, work):
    """`_lever` for a world-axes push (3,): b = R^T push, into b and the rest."""
    compiled_algebra.transposed_matrix_vector_into(R, push, b)
    _lever(A, k, e, w, b, tau, H, J, work)


# --- the stages ------------------------------------------------------------------------------------------

@_jit
def _stages(x, u, dt, constants, com_B, inertia_B, shoulder, axes, elbow, wrist, F, F_x, F_u, hands, P_x):
    """The dynamics of `linearize` into F, F_x, F_u, and the hand centres hands[0, k] = FK(x_k),
    hands[1, k] = FK(F_k) (2, n, 2, 3) with their Jacobians P_x (2, n, 2, 3, 16) (zero where FK does
    not depend on the state)."""
    ball_radius = constants[2]
    R, W_T = np.empty((3, 3)), np.empty((3, 3))
    offsets, J_world = np.empty((2, 3)), np.empty((2, 3, 3))
    f, A, B = np.zeros(NX), np.zeros((NX, NX)), np.zeros((NX, NU))
    _input_matrix_template(B)
    hands_work, dynamics_work = _hands_work(), _dynamics_work()
    for k in range(x.shape[0]):
        xk, uk, h = x[k], u[k], dt[k]
        _rotation(xk[_EULER], xk[_EULER + 1], xk[_EULER + 2], R, W_T)
        _hands(xk, R, W_T, ball_radius, shoulder, axes, elbow, wrist, hands[0, k], offsets, J_world, P_x[0, k],
               hands_work)
        _dynamics(xk, uk, R, W_T, offsets, J_world, constants, com_B, inertia_B, f, A, B, dynamics_work)
        for i in range(NX):
            F[k, i] = xk[i] + h * f[i]
            for j in range(NX):
                F_x[k, i, j] = h * A[i, j] + (1.0 if i == j else 0.0)
            for j in range(NU):
                F_u[k, i, j] = h * B[i, j]
        Fk = F[k]
        _rotation(Fk[_EULER], Fk[_EULER + 1], Fk[_EULER + 2], R, W_T)
        _hands(Fk, R, W_T, ball_radius, shoulder, axes, elbow, wrist, hands[1, k], offsets, J_world, P_x[1, k],
               hands_work)


@_jit
def _all_rows(u, dt, constants, table, planes, hands, P_x, distance, gradient, index, F_x, F_u, g, G_x, G_u):
    """The rows of `linearize` at the hands of `_stages` (hands, P_x) and the query there (distance
    (2, n, 2), gradient (2, n, 2, 3), index (2, n, 2)), chained through FK's and the step's Jacobians
    (HybridProblem._chained_rows), into g, G_x, G_u."""
    hand_radius, mu = constants[4], constants[5]
    # Rows HAND_ROWS on (the torques) stay zero here, with zero Jacobians: `_torque_rows` writes them.
    rows, R_p, R_next, R_f = np.zeros(ROWS), np.zeros((ROWS, 3)), np.zeros((ROWS, 3)), np.zeros((ROWS, 3))
    for i in range(3):
        R_f[9 + i, i] = 1.0
    through_next = np.empty((ROWS, NX))
    work = _arm_rows_work()
    for k in range(u.shape[0]):
        uk, h = u[k], dt[k]
        for arm in range(2):
            force = uk[_FORCE + 3 * arm:_FORCE + 3 * arm + 3]
            work.hand_next[:] = hands[1, k, arm]
            _arm_rows(hands[0, k, arm], gradient[0, k, arm], distance[0, k, arm], index[0, k, arm],
                      distance[1, k, arm] - hand_radius, gradient[1, k, arm], force, h, table, planes, mu,
                      rows, R_p, R_next, R_f, work)
            first = arm * ROWS
            g[k, first:first + ROWS] = rows
            compiled_algebra.matrix_matrix_into(R_next, P_x[1, k, arm], through_next, False)  # d rows / d x_{k+1}
            G_x_arm, G_u_arm = G_x[k, first:first + ROWS], G_u[k, first:first + ROWS]
            compiled_algebra.matrix_matrix_into(R_p, P_x[0, k, arm], G_x_arm, False)
            compiled_algebra.matrix_matrix_into(through_next, F_x[k], G_x_arm, True)
            compiled_algebra.matrix_matrix_into(through_next, F_u[k], G_u_arm, False)
            for i in range(ROWS):
                for j in range(3):
                    G_u_arm[i, _FORCE + 3 * arm + j] += R_f[i, j]


# --- the body's clearance (contact.clearance) --------------------------------------------------------

@_jit
def _body_centres(F, ball_radius, spheres, centres, C_x):
    """The body spheres' centres (n, BODY, 3) at the stages' ends F (n, 16) and their Jacobians dc/dx
    (n, BODY, 3, 16) (clearance.sphere_centres and centre_jacobians), into the arrays given; C_x's
    entries outside the position and Euler columns are left as they are (zero)."""
    R, W_T, offset, t = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)
    for k in range(F.shape[0]):
        Fk = F[k]
        _rotation(Fk[_EULER], Fk[_EULER + 1], Fk[_EULER + 2], R, W_T)
        for b in range(spheres.shape[0]):
            compiled_algebra.matrix_vector_into(R, spheres[b, 0:3], offset)
            centres[k, b, 0] = Fk[_POSITION] + offset[0]
            centres[k, b, 1] = Fk[_POSITION + 1] + offset[1]
            centres[k, b, 2] = ball_radius + offset[2]
            C_x[k, b, 0, _POSITION] = C_x[k, b, 1, _POSITION + 1] = 1.0
            for j in range(3):
                compiled_algebra.cross_into(W_T[j], offset, t)
                for i in range(3):
                    C_x[k, b, i, _EULER + j] = t[i]


@_jit
def _gap_row(d, radius, gradient, C, arm, F_x, F_u, by_pose, g, G_x, G_u):
    """One clearance row at a stage's end: its gap g = D - radius (FAR with no shape), and d g / d x_k,
    d g / d u_k (G_x (16,), G_u (15,)) through the centre's Jacobian C (3, 16) and the step's (F_x, F_u
    of the stage), into the arrays given. C is nonzero only in the pose's columns and, for a hand
    (`arm` >= 0), its arm's joints' (clearance.gaps_and_jacobians chained as HybridProblem._chained_rows).
    `by_pose`: a 16-vector of scratch."""
    g[0] = FAR if np.isinf(d) else d - radius
    arm_start = _ARM_Q + 3 * arm if arm >= 0 else _ARM_Q
    arm_stop = arm_start + 3 if arm >= 0 else _ARM_Q
    for c in range(_POSITION, arm_stop):  # d gap / d x_{k+1}
        if _EULER + 3 <= c < arm_start:
            continue
        by_pose[c] = gradient[0] * C[0, c] + gradient[1] * C[1, c] + gradient[2] * C[2, c]
    _through_columns(by_pose, F_x, arm_start, arm_stop, G_x)
    _through_columns(by_pose, F_u, arm_start, arm_stop, G_u)


@_jit
def _through_columns(row, M, arm_start, arm_stop, out):
    """out[j] = sum_c row[c] M[c, j] over the pose's columns and [arm_start, arm_stop) (`_gap_row`'s)."""
    for j in range(M.shape[1]):
        total = 0.0
        for c in range(_POSITION, arm_stop):
            if _EULER + 3 <= c < arm_start:
                continue
            total += row[c] * M[c, j]
        out[j] = total


@_jit
def _clearance_rows(spheres, hand_radius, distance, gradient, C_x, hand_distance, hand_gradient, P_x, F_x, F_u,
                    g, G_x, G_u):
    """The clearance rows at the stages' ends, into g, G_x, G_u's last CLEARANCE rows: the body spheres'
    gaps from the field at their centres (distance (n, BODY), gradient (n, BODY, 3)) with the centres'
    Jacobians C_x (n, BODY, 3, 16), then the hands' from the field at the hands (hand_distance (n, 2),
    hand_gradient (n, 2, 3)) with FK's Jacobians P_x (n, 2, 3, 16): clearance.gaps_and_jacobians
    chained through the step, as HybridProblem._chained_rows."""
    first = 2 * ROWS
    body = spheres.shape[0]
    by_pose = np.zeros(NX)
    for k in range(distance.shape[0]):
        for b in range(body):
            row = first + b
            _gap_row(distance[k, b], spheres[b, 3], gradient[k, b], C_x[k, b], -1, F_x[k], F_u[k], by_pose,
                     g[k, row:row + 1], G_x[k, row], G_u[k, row])
        for arm in range(2):
            row = first + body + arm
            _gap_row(hand_distance[k, arm], hand_radius, hand_gradient[k, arm], P_x[k, arm], arm, F_x[k], F_u[k],
                     by_pose, g[k, row:row + 1], G_x[k, row], G_u[k, row])


@_jit
def _linearize_primitive(x, u, dt, time, constants, com_B, inertia_B, shoulder, axes, elbow, wrist, table, planes,
                         spheres, F, F_x, F_u, hands, P_x, centres, C_x, g, G_x, G_u):
    """`linearize` for a scene of primitives, in one compiled call: `_stages`, `_body_centres`, the
    closed-form field (compiled_geometry.nearest_all) at the hands (the contact surfaces'; at the
    stages' ends also the obstacles present at `time`) and the body's spheres (the shapes present),
    `_all_rows` and `_clearance_rows`."""
    n = x.shape[0]
    _stages(x, u, dt, constants, com_B, inertia_B, shoulder, axes, elbow, wrist, F, F_x, F_u, hands, P_x)
    distance, gradient, index = np.empty(4 * n), np.empty((4 * n, 3)), np.empty(4 * n, np.int64)
    compiled_geometry.nearest_all(hands.reshape(4 * n, 3), table, SURFACES, time, distance, gradient, index)
    _all_rows(u, dt, constants, table, planes, hands, P_x, distance.reshape(2, n, 2), gradient.reshape(2, n, 2, 3),
              index.reshape(2, n, 2), F_x, F_u, g, G_x, G_u)
    body = spheres.shape[0]
    _body_centres(F, constants[2], spheres, centres, C_x)
    distance, gradient, index = np.empty(n * body), np.empty((n * body, 3)), np.empty(n * body, np.int64)
    compiled_geometry.nearest_all(centres.reshape(n * body, 3), table, PRESENT, time, distance, gradient, index)
    hand_distance, hand_gradient, hand_index = np.empty(2 * n), np.empty((2 * n, 3)), np.empty(2 * n, np.int64)
    compiled_geometry.nearest_all(hands[1].reshape(2 * n, 3), table, PRESENT_OBSTACLES, time, hand_distance,
                                  hand_gradient, hand_index)
    _clearance_rows(spheres, constants[4], distance.reshape(n, body), gradient.reshape(n, body, 3), C_x,
                    hand_distance.reshape(n, 2), hand_gradient.reshape(n, 2, 3), P_x[1], F_x, F_u, g, G_x, G_u)


@_jit
def _input_matrix_template(B):
    """The state-independent entries of df/du (srb._constant_input_matrix)."""
    B[0, 0] = B[1, 1] = 1.0
    for arm in range(2):
        B[0, _FORCE + 3 * arm] = B[1, _FORCE + 3 * arm + 1] = 1.0
    for i in range(6):
        B[_ARM_Q + i, _JOINT_RATE + i] = 1.0
