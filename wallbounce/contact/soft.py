"""The contact-implicit MPC's soft contact model (paper V-B, VI-B): force as a function of distance.

lambda_n = f(D(FK_i(q)) - r_hand)                                      (eq. 10, 18)
f(d)     = 0.5 f_max tanh(-alpha (d + beta)) + 0.5 f_max              (eq. 11)
f_c,i    = lambda_n (e_normal + alpha_t e_tangent + alpha_z e_b)      (eq. 19-21)

`d` is the gap between the hand sphere and the nearest wall (the SDF at the hand centre minus the
hand radius). The frame (e_n, e_t, e_b) follows the surface at any angle (geometry.frame_from_gradient):
on a vertical wall e_b = e_z, the paper's eq. 21. The constraints of VI-B.2 become penalty residuals
r, costed as 0.5 |r|^2 (so a Gauss-Newton step can use their Jacobians): penetration min(d, 0), slip lambda_n * pdot (eq. 13) and
the friction pyramid max(|alpha| - mu, 0). All functions are batched over knots and complex-step
safe; `dynamics_and_penalty_jacobians` differentiates them analytically (tests/test_contact_implicit_mpc.py
checks it against the complex step).
"""

import numpy as np

from wallbounce.contact.geometry import Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import ContactImplicitInput, HybridInput


def activation(d, params: ContactParams):
    """f(d) of eq. 11: near f_max deep inside, f_max / 2 at d = -beta, near 0 beyond."""
    return 0.5 * params.f_max * (np.tanh(-params.alpha * (d + params.beta)) + 1.0)


def activation_derivatives(d, params: ContactParams):
    """(f'(d), f''(d)) of eq. 11, analytically."""
    t = np.tanh(-params.alpha * (d + params.beta))
    first = -0.5 * params.f_max * params.alpha * (1.0 - t * t)
    second = -params.f_max * params.alpha**2 * t * (1.0 - t * t)
    return first, second


def hand_gaps(model: srb.SrbParameters, environment: Environment, x: np.ndarray,
              kinematics: srb.Kinematics | None = None):
    """(gap (n, 2), e_normal, e_tangent, e_b (n, 2, 3), hands (n, 2, 3)) for states x (n, 16):
    `Environment.sphere_frames` of the hand spheres.

    gap: distance from each hand sphere to the nearest wall, m (inf with no walls). Where there is no
    contact frame (no walls, or straight above a wall) the frame is zero, so no force can arise.
    """
    hands = srb.hand_positions(model, x, kinematics)
    return (*environment.sphere_frames(hands, model.arms.hand_radius), hands)


def contact_forces(model, params: ContactParams, environment, x, alpha, kinematics=None):
    """(f_c (n, 2, 3) world N, lambda_n (n, 2) N) for states x (n, 16) and alpha (n, 4)."""
    return _forces(params, hand_gaps(model, environment, x, kinematics), alpha)


def _finite(gap):
    """The gap with inf (no walls) as 1 km: there the activation, its slope and every branch are exact."""
    return np.where(np.isinf(gap.real), 1e3, gap)


def _direction(e_n, e_t, e_b, alpha):
    """e_n + alpha_t e_t + alpha_z e_b (n, 2, 3) of eq. 21, per newton of normal force."""
    a = alpha.reshape(-1, layout.NUM_ARMS, 2)
    return e_n + a[..., 0:1] * e_t + a[..., 1:2] * e_b


def _forces(params, gaps, alpha):
    gap, e_n, e_t, e_b, _ = gaps
    normal = activation(_finite(gap), params)
    return normal[..., None] * _direction(e_n, e_t, e_b, alpha), normal


def to_hybrid_input(model, params, environment, x, u_ci, kinematics=None):
    """The hybrid input u (n, 15) that the CI input u~ (n, 13) produces at states x: the soft forces."""
    forces, _ = contact_forces(model, params, environment, x, u_ci[:, ContactImplicitInput.ALPHA], kinematics)
    return _hybrid_input(u_ci, forces)


def _hybrid_input(u_ci, forces):
    u = np.zeros((u_ci.shape[0], HybridInput.SIZE), dtype=np.result_type(forces, u_ci, float))
    u[:, HybridInput.IMBD] = u_ci[:, ContactImplicitInput.IMBD]
    u[:, HybridInput.CONTACT_FORCE] = forces.reshape(-1, 6)
    u[:, HybridInput.JOINT_VELOCITY] = u_ci[:, ContactImplicitInput.JOINT_VELOCITY]
    return u


def dynamics(model, params, environment, x, u_ci):
    """xdot (n, 16) of the contact-implicit model: SRB dynamics with the soft forces substituted."""
    kinematics = srb.Kinematics(model, x)
    return srb.dynamics(model, x, to_hybrid_input(model, params, environment, x, u_ci, kinematics), kinematics)


PENALTY_SIZE = 2 + 6 + 4  # penetration per arm, slip per arm and axis, friction per alpha
PENETRATION, SLIP, FRICTION = slice(0, 2), slice(2, 8), slice(8, 12)


def penalty_residuals(model, params: ContactParams, environment, x, u_ci):
    """Residuals r (n, 12) of VI-B.2, cost 0.5 |r|^2: [penetration (2), slip (2 x 3), friction (4)]."""
    kinematics = srb.Kinematics(model, x)
    gaps = hand_gaps(model, environment, x, kinematics)
    _, normal = _forces(params, gaps, u_ci[:, ContactImplicitInput.ALPHA])
    velocity = kinematics.hand_velocities(u_ci[:, ContactImplicitInput.JOINT_VELOCITY])
    return _penalties(params, gaps[0], normal, velocity, u_ci[:, ContactImplicitInput.ALPHA])


def _penalties(params: ContactParams, gap, normal, velocity, alpha):
    """The residuals of `penalty_residuals` from the gaps and normal forces (n, 2), the hands'
    velocities (n, 2, 3) and alpha (n, 4)."""
    finite_gap = _finite(gap)
    excess = np.where(alpha.real >= 0.0, alpha, -alpha) - params.mu
    return np.concatenate([
        np.sqrt(params.penetration_weight) * np.where(finite_gap.real < 0.0, finite_gap, 0.0),
        np.sqrt(params.slip_weight) * (normal[..., None] * velocity).reshape(-1, 6),
        np.sqrt(params.friction_weight) * np.where(excess.real > 0.0, excess, 0.0),
    ], axis=1)


def dynamics_and_penalty_jacobians(model: srb.SrbParameters, params: ContactParams, environment: Environment,
                                   x: np.ndarray, u_ci: np.ndarray):
    """[xdot (16) of `dynamics`, `penalty_residuals` (12)] (n, 28) for states x (n, 16) and CI inputs
    u~ (n, 13), with its Jacobians with respect to x (n, 28, 16) and u~ (n, 28, 13), analytically.

    The chain rule through the hybrid input: xdot = f(x, u(x, u~)) with f's own Jacobians
    (srb.dynamics_jacobians), where the forces lambda_n (e_n + alpha_t e_t + alpha_z e_z) move with x
    through lambda_n = f(gap) (f'(gap) times the SDF's gradient times dFK/dx) and through the frame's
    turn where the surface curves (`Environment.sphere_frames_derivatives`). The penalties' branches are taken as in the values:
    penetration where the gap is negative, friction where |alpha| > mu; with no walls the gap is inf and
    force and gradients are zero.
    """
    n = x.shape[0]
    k = srb.Kinematics(model, x)
    alpha, v_j = u_ci[:, ContactImplicitInput.ALPHA], u_ci[:, ContactImplicitInput.JOINT_VELOCITY]
    hands, hands_x = srb.hand_jacobians(model, x, k)
    gap, gradient, e_n, de_n, e_t, de_t, e_b, de_b = environment.sphere_frames_derivatives(
        hands, model.arms.hand_radius)
    forces, normal = _forces(params, (gap, e_n, e_t, e_b, hands), alpha)
    slope, _ = activation_derivatives(_finite(gap), params)
    gap_x = (gradient[..., None, :] @ hands_x)[..., 0, :]  # (n, 2, 16)
    normal_x = slope[..., None] * gap_x
    a = alpha.reshape(n, layout.NUM_ARMS, 2)
    turn = de_n + a[..., 0:1, None] * de_t + a[..., 1:2, None] * de_b  # d direction / d hand centre
    forces_x = (_direction(e_n, e_t, e_b, alpha)[..., None] * normal_x[:, :, None]
                + normal[..., None, None] * (turn @ hands_x))
    forces_alpha = np.zeros((n, layout.NUM_ARMS, 3, 4))
    for arm in range(layout.NUM_ARMS):
        forces_alpha[:, arm, :, 2 * arm] = normal[:, arm, None] * e_t[:, arm]
        forces_alpha[:, arm, :, 2 * arm + 1] = normal[:, arm, None] * e_b[:, arm]

    f, A, B = srb.dynamics_jacobians(model, x, _hybrid_input(u_ci, forces), k)
    B_f = B[:, :, HybridInput.CONTACT_FORCE]
    velocity, velocity_x, velocity_v = srb.hand_velocity_jacobians(model, x, v_j, k)
    nx = layout.STATE_SIZE
    value = np.concatenate([f, _penalties(params, gap, normal, velocity, alpha)], axis=1)
    Jx = np.zeros((n, nx + PENALTY_SIZE, nx))
    Ju = np.zeros((n, nx + PENALTY_SIZE, ContactImplicitInput.SIZE))
    Jx[:, :nx] = A + B_f @ forces_x.reshape(n, 6, nx)
    Ju[:, :nx, ContactImplicitInput.IMBD] = B[:, :, HybridInput.IMBD]
    Ju[:, :nx, ContactImplicitInput.JOINT_VELOCITY] = B[:, :, HybridInput.JOINT_VELOCITY]
    Ju[:, :nx, ContactImplicitInput.ALPHA] = B_f @ forces_alpha.reshape(n, 6, 4)
    penalty_x, penalty_u = Jx[:, nx:], Ju[:, nx:]  # views
    penetrating = _finite(gap) < 0.0
    penalty_x[:, PENETRATION] = np.sqrt(params.penetration_weight) * penetrating[..., None] * gap_x
    slip_weight = np.sqrt(params.slip_weight)
    penalty_x[:, SLIP] = slip_weight * (velocity[..., None] * normal_x[:, :, None]
                                        + normal[..., None, None] * velocity_x).reshape(n, 6, nx)
    penalty_u[:, SLIP, ContactImplicitInput.JOINT_VELOCITY] = slip_weight * (
        normal[..., None, None] * velocity_v).reshape(n, 6, 6)
    beyond = np.abs(alpha) - params.mu > 0.0
    penalty_u[:, FRICTION, ContactImplicitInput.ALPHA] = (
        np.sqrt(params.friction_weight) * np.where(beyond, np.sign(alpha), 0.0)[..., None] * np.eye(4))
    return value, Jx, Ju
