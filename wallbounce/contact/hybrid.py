"""The hybrid MPC's contact model (paper V-C): hard constraints gated by each arm's contact mode.

Every knot and arm carries the same CONSTRAINT_ROWS rows; the mode only changes their bounds
(`bounds`), so a program built once switches an arm between open and closed by updating
bounds, never by adding or removing constraints (OCS2 gates its mode constraints the same way).

Rows, for hand i with contact frame (e_n, e_t, e_b) at its centre (geometry.frame_from_gradient: the
surface's normal, a horizontal tangent and the tangent across it, e_z on a vertical wall) and force
f = f_c,i:
  0-2  v_i in (e_n, e_t, e_b) (m/s) closed: = 0 (eq. 14)           open: free; |v_i . e_n| bounded
                                                                      before a touch-down
                                                                      (`approach_bounds`)
  3    gap_i at the next knot (m)  closed: = 0 (eq. 14)            open: >= 0 (eq. 15)
  4    f . e_n (N)                 closed: [min_normal, max_normal] open: free (f = 0 below)
  5-6  +-f . e_t - mu f . e_n      closed: <= 0 (friction pyramid)  open: free
  7-8  +-f . e_b - mu f . e_n      closed: <= 0                     open: free
  9-11 f (N, world)                closed: free                     open: = 0 (eq. 15)
  12-14 tau_j (N m), the arm's     closed: |tau_j| <= tau_max,j     open: free
        joints' torque for f
Rows 0-11 are the hand's (`rows_from_hands`); rows 12-14 are the torques the arm's joints hold at the
stage's start x_k, tau = J(q_k)^T R_WB(x_k)^T f + tau_g(x_k) (srb.arm_joint_torques: the arm
controller's feed-forward and its gravity compensation), within the actuators' effort limits
(model.arm_effort_limit): a plan can only ask for a force the arm can hold, and it can raise that
force by moving the arm into a posture that carries it (held along the normal, the force runs
through the joints, or with friction, by tilting the force along the arm). The bound follows the
planned posture, not the measured one, and counts the whole force, its friction share included.
With no force (which meets rows 4-8 for a min_normal_force of 0) the arm holds only its own weight,
3.2 N m at most at the shoulder, so the rows themselves do not conflict with the others unless
min_normal_force asks for more than a posture holds; their linearisation can (hybrid_slack, which
relaxes them).
Both velocity and gap are taken where the transcription moves the hand, p+ = FK(x_k + dt f(x_k, u_k)):
v_i = (p+ - FK(x_k)) / dt, and the gap of p+. Rows of one stage then depend on that stage alone, so
"still" and "on the wall" are linearised at one point; with the instantaneous pdot and the gap at the
knot itself they disagree by the discretisation's curvature term, and the linearised QP of a long
closed interval has no solution.
Functions are batched over knots and complex-step safe.
"""

import functools

import numpy as np

from wallbounce.contact.geometry import Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import HybridInput

HAND_ROWS = 12  # rows 0-11, the hand's (`rows_from_hands`)
CONSTRAINT_ROWS = HAND_ROWS + 3
VELOCITY, GAP, NORMAL, TANGENT_PYRAMID, VERTICAL_PYRAMID, FORCE, TORQUE = (
    slice(0, 3), 3, 4, slice(5, 7), slice(7, 9), slice(9, 12), slice(12, 15))


def constraint_values(model: srb.SrbParameters, params: ContactParams, environment: Environment,
                      x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """The rows above for both arms: (n, 2, CONSTRAINT_ROWS), for states x (n, 16), inputs u (n, 15)
    and the transcription's interval dt (s; a number, or (n, 1) per stage)."""
    kinematics = srb.Kinematics(model, x)
    x_next = x + dt * srb.dynamics(model, x, u, kinematics)
    forces = u[:, HybridInput.CONTACT_FORCE]
    hand = rows_from_hands(model, params, environment, srb.hand_positions(model, x, kinematics),
                           srb.hand_positions(model, x_next), forces, dt)
    return np.concatenate([hand, srb.arm_joint_torques(model, x, forces, kinematics)[0]], axis=-1)


def rows_from_hands(model: srb.SrbParameters, params: ContactParams, environment: Environment,
                    hands: np.ndarray, hands_next: np.ndarray, forces: np.ndarray, dt) -> np.ndarray:
    """The hand's rows 0-11 (n, 2, HAND_ROWS) from the hand centres at both ends of the stage (n, 2, 3;
    world, m) and the contact forces (n, 6; world, N): all that they depend on, so that a caller can
    chain their Jacobians through the forward kinematics' and the dynamics'."""
    _, e_n, e_t, e_b = environment.sphere_frames(hands, model.arms.hand_radius)
    gap = environment.sphere_frames(hands_next, model.arms.hand_radius)[0]
    return _rows(params, e_n, e_t, e_b, gap, (hands_next - hands) * _per_stage(1.0 / np.asarray(dt), 3),
                 forces.reshape(-1, layout.NUM_ARMS, 3))


def _per_stage(a, ndim):
    """A number, or per-stage values (n, 1), shaped to broadcast against (n, 2, ...) of `ndim` dims."""
    return np.reshape(a, (-1,) + (1,) * (ndim - 1)) if np.ndim(a) else a


def _rows(params: ContactParams, e_n, e_t, e_b, gap, velocity, force):
    """The hand's HAND_ROWS rows (n, 2, 12) from the contact frame (n, 2, 3 each) at the hands, the gap at
    the next knot (n, 2), the hands' velocity over the stage and their forces (n, 2, 3)."""
    velocity_frame = np.stack([np.sum(velocity * e_n, -1), np.sum(velocity * e_t, -1),
                               np.sum(velocity * e_b, -1)], -1)
    normal = np.sum(force * e_n, axis=-1)
    tangent = np.sum(force * e_t, axis=-1)
    vertical = np.sum(force * e_b, axis=-1)
    mu_normal = params.mu * normal
    # Far from any wall the gap is inf: it only ever meets ">= 0", so a large finite value is exact.
    finite_gap = np.where(np.isinf(gap.real), 1e3, gap)
    return np.concatenate([
        velocity_frame,
        finite_gap[..., None],
        normal[..., None],
        np.stack([tangent - mu_normal, -tangent - mu_normal], -1),
        np.stack([vertical - mu_normal, -vertical - mu_normal], -1),
        force,
    ], axis=-1)


def rows_and_jacobians(model: srb.SrbParameters, params: ContactParams, environment: Environment,
                       hands: np.ndarray, hands_next: np.ndarray, forces: np.ndarray, dt):
    """`rows_from_hands` (n, 2, HAND_ROWS) and its Jacobians, each (n, 2, HAND_ROWS, 3): with respect to the arm's own
    hand centre, its hand centre at the next knot and its force (an arm's rows depend on nothing of
    the other arm's). The rows are bilinear in the contact frame and the velocity or force; the
    frame's own derivative (nonzero where the surface curves: edges, cylinders, spheres) and the gap's
    (the field's gradient) come from the field's query (Environment.sphere_frames_derivatives)."""
    n = hands.shape[0]
    # One query for both ends of the stage: the frame at this knot, the gap at the next.
    both = environment.sphere_frames_derivatives(np.concatenate([hands, hands_next]), model.arms.hand_radius)
    gap, gradient = both[0][n:], both[1][n:]
    e_n, de_n, e_t, de_t, e_b, de_b = (value[:n] for value in both[2:])
    inverse = 1.0 / np.asarray(dt, float)
    inverse_dt = _per_stage(inverse, 4)
    velocity = (hands_next - hands) * _per_stage(inverse, 3)
    force = forces.reshape(n, layout.NUM_ARMS, 3)
    values = _rows(params, e_n, e_t, e_b, gap, velocity, force)

    frame_dt = np.stack([e_n, e_t, e_b], -2) * inverse_dt  # rows e_n, e_t, e_b
    # d/dp of the rows through the frame's turn: (v, f) . d(e_n, e_t, e_b)/dp.
    motion = np.stack([velocity, force], -2)  # (n, 2, 2, 3)
    turns = np.concatenate([motion @ de_n, motion @ de_t, motion @ de_b], -2)  # v de_n, f de_n, v de_t, ...
    by_position, by_force = _coefficients(params.mu)
    R_p = by_position @ np.concatenate([-frame_dt, turns], -2)
    R_next = np.zeros_like(R_p)
    R_next[..., VELOCITY, :] = frame_dt
    R_next[..., GAP, :] = gradient  # zero with no shapes (gap inf, no normal)
    R_f = by_force @ np.stack([e_n, e_t, e_b], -2)
    R_f[..., FORCE, :] += np.eye(3)
    return values, R_p, R_next, R_f


@functools.lru_cache(maxsize=8)
def _coefficients(mu: float):
    """(read-only; made once per friction coefficient) The hand rows' Jacobians as combinations: with respect
    to the hand centre (12, 9) of [-e_n / dt, -e_t / dt, -e_b / dt, v de_n, f de_n, v de_t, f de_t,
    v de_b, f de_b], and with respect to the force (12, 3) of [e_n, e_t, e_b] (the identity part added
    apart)."""
    by_position = np.zeros((HAND_ROWS, 9))
    by_position[VELOCITY, 0:3] = np.eye(3)
    by_position[0, 3] = by_position[1, 5] = by_position[2, 7] = 1.0  # v . e_n, v . e_t, v . e_b turn
    by_position[NORMAL, 4] = 1.0
    by_position[5, 4:7:2], by_position[6, 4:7:2] = (-mu, 1.0), (-mu, -1.0)
    by_position[7, 4:9:4], by_position[8, 4:9:4] = (-mu, 1.0), (-mu, -1.0)
    by_force = np.zeros((HAND_ROWS, 3))
    by_force[NORMAL] = (1.0, 0.0, 0.0)
    by_force[5], by_force[6] = (-mu, 1.0, 0.0), (-mu, -1.0, 0.0)
    by_force[7], by_force[8] = (-mu, 0.0, 1.0), (-mu, 0.0, -1.0)
    by_position.setflags(write=False)
    by_force.setflags(write=False)
    return by_position, by_force


def bounds(closed: bool, params: ContactParams, effort_limit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the CONSTRAINT_ROWS rows for one arm in the given mode, its joints' effort
    limits effort_limit (3,) N m bounding a closed stage's torque rows."""
    lower = np.full(CONSTRAINT_ROWS, -np.inf)
    upper = np.full(CONSTRAINT_ROWS, np.inf)
    if closed:
        lower[VELOCITY] = upper[VELOCITY] = 0.0
        lower[GAP] = upper[GAP] = 0.0
        lower[NORMAL], upper[NORMAL] = params.min_normal_force, params.max_normal_force
        upper[TANGENT_PYRAMID] = upper[VERTICAL_PYRAMID] = 0.0
        lower[TORQUE], upper[TORQUE] = -np.asarray(effort_limit, float), effort_limit
    else:
        lower[GAP] = 0.0
        lower[FORCE] = upper[FORCE] = 0.0
    return lower, upper


def approach_bounds(lower: np.ndarray, upper: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The normal-velocity row's bounds (lower, upper) (n,) of an arm's stages, limited to |v . e_n| <=
    speed (n,) m/s (inf: no limit): the open stages before a touch-down, so that the hand meets the
    wall softly (the arm controller only starts pushing once the plan's contact begins)."""
    return np.maximum(lower, -speed), np.minimum(upper, speed)


def approach_speeds(modes: np.ndarray, knot_times: np.ndarray, params: ContactParams) -> np.ndarray:
    """(N, arms): the bound on each stage's hand normal speed (m/s), inf where none. An open stage
    before a touch-down (a closed stage after an open one; a contact the schedule closes at the
    horizon's start is no longer being approached), whose midpoint is dt_touch (s) before it, gets
    touch_down_speed + touch_down_deceleration dt_touch: the mean over the stage of the speed
    profile v + a s (s: the time to touch-down), so that the stages together let the hand cover
    exactly what the profile covers (mpc.hybrid_mpc.arrival_time); the hand can arrive from anywhere,
    and the bound of a stage changes continuously as the horizon slides, never stepping onto a plan
    that had the hand arrive fast (one SQP step a tick would not undo that). modes (N, arms) bool,
    knot_times (N + 1,) s."""
    speeds = np.full(modes.shape, np.inf)
    if params.touch_down_speed is None:  # no bound
        return speeds
    for arm in range(modes.shape[1]):
        closed = modes[:, arm]
        start = 0
        for j in np.flatnonzero(closed[1:] & ~closed[:-1]) + 1:  # stage j is a touch-down stage
            before = np.arange(start, j)
            before = before[~closed[before]]
            speeds[before, arm] = params.touch_down_speed + params.touch_down_deceleration * (
                knot_times[j] - 0.5 * (knot_times[before] + knot_times[before + 1]))
            start = j
    return speeds


def violation(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """How far each row lies outside its bounds (0 inside), same shape as values."""
    return np.maximum(lower - values, 0.0) + np.maximum(values - upper, 0.0)


def input_bounds(model: srb.SrbParameters) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the hybrid input u (15): actuator effort and joint-rate limits; forces free
    (the contact rows bound them)."""
    upper = np.full(HybridInput.SIZE, np.inf)
    upper[HybridInput.IMBD] = model.imbd_limit
    upper[HybridInput.JOINT_VELOCITY] = model.arm_velocity_limit
    return -upper, upper
