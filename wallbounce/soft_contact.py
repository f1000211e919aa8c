"""The contact-implicit MPC's soft contact model (paper V-B, VI-B): force as a function of distance.

lambda_n = f(D(FK_i(q)) - r_hand)                                      (eq. 10, 18)
f(d)     = 0.5 f_max tanh(-alpha (d + beta)) + 0.5 f_max              (eq. 11)
f_c,i    = lambda_n (e_normal + alpha_t e_tangent + alpha_z e_z)      (eq. 19-21)

`d` is the gap between the hand sphere and the nearest wall (the SDF at the hand centre minus the
hand radius). The constraints of VI-B.2 become penalty residuals r, costed as 0.5 |r|^2 (so a
Gauss-Newton step can use their Jacobians): penetration min(d, 0), slip lambda_n * pdot (eq. 13) and
the friction pyramid max(|alpha| - mu, 0). All functions are batched over knots and complex-step
safe; their Jacobians come from wallbounce.derivatives.
"""

import numpy as np

from wallbounce import layout, srb
from wallbounce.contact_params import ContactParams
from wallbounce.environment import E_Z, Environment
from wallbounce.layout import ContactImplicitInput, HybridInput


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
    """(gap (n, 2), e_normal (n, 2, 3), e_tangent (n, 2, 3), hands (n, 2, 3)) for states x (n, 16).

    gap: distance from each hand sphere to the nearest wall, m (inf with no walls). Where there is no
    contact frame (no walls, or straight above a wall) the frame is zero, so no force can arise.
    """
    hands = srb.hand_positions(model, x, kinematics)
    return (*gaps_at(model, environment, hands), hands)


def gaps_at(model: srb.SrbParameters, environment: Environment, hands: np.ndarray):
    """(gap (n, 2), e_normal (n, 2, 3), e_tangent (n, 2, 3)) of `hand_gaps` for hand-sphere centres
    (n, 2, 3) in world."""
    n = hands.shape[0]
    distance, e_n, e_t = environment.contact_frame(hands.reshape(-1, 3))
    missing = np.isnan(e_n.real)
    e_n, e_t = np.where(missing, 0.0, e_n), np.where(missing, 0.0, e_t)
    gap = distance.reshape(n, layout.NUM_ARMS) - model.arms.hand_radius
    return gap, e_n.reshape(n, layout.NUM_ARMS, 3), e_t.reshape(n, layout.NUM_ARMS, 3)


def contact_forces(model, params: ContactParams, environment, x, alpha, kinematics=None):
    """(f_c (n, 2, 3) world N, lambda_n (n, 2) N) for states x (n, 16) and alpha (n, 4)."""
    return _forces(params, hand_gaps(model, environment, x, kinematics), alpha)


def _forces(params, gaps, alpha):
    gap, e_n, e_t, _ = gaps
    normal = activation(np.where(np.isinf(gap.real), 1e3, gap), params)  # inf -> far away
    a = alpha.reshape(-1, layout.NUM_ARMS, 2)
    direction = e_n + a[..., 0:1] * e_t + a[..., 1:2] * E_Z
    return normal[..., None] * direction, normal


def to_hybrid_input(model, params, environment, x, u_ci, kinematics=None):
    """The hybrid input u (n, 15) that the CI input u~ (n, 13) produces at states x: the soft forces."""
    forces, _ = contact_forces(model, params, environment, x, u_ci[:, ContactImplicitInput.ALPHA], kinematics)
    u = np.zeros((x.shape[0], HybridInput.SIZE), dtype=np.result_type(x, u_ci, float))
    u[:, HybridInput.IMBD] = u_ci[:, ContactImplicitInput.IMBD]
    u[:, HybridInput.CONTACT_FORCE] = forces.reshape(-1, 6)
    u[:, HybridInput.JOINT_VELOCITY] = u_ci[:, ContactImplicitInput.JOINT_VELOCITY]
    return u


def dynamics(model, params, environment, x, u_ci):
    """xdot (n, 16) of the contact-implicit model: SRB dynamics with the soft forces substituted."""
    kinematics = srb.Kinematics(model, x)
    return srb.dynamics(model, x, to_hybrid_input(model, params, environment, x, u_ci, kinematics), kinematics)


PENALTY_SIZE = 2 + 6 + 4  # penetration per arm, slip per arm and axis, friction per alpha


def penalty_residuals(model, params: ContactParams, environment, x, u_ci):
    """Residuals r (n, 12) of VI-B.2, cost 0.5 |r|^2: [penetration (2), slip (2 x 3), friction (4)]."""
    kinematics = srb.Kinematics(model, x)
    gaps = hand_gaps(model, environment, x, kinematics)
    finite_gap = np.where(np.isinf(gaps[0].real), 1e3, gaps[0])
    _, normal = _forces(params, gaps, u_ci[:, ContactImplicitInput.ALPHA])
    velocity = kinematics.hand_velocities(u_ci[:, ContactImplicitInput.JOINT_VELOCITY])
    alpha = u_ci[:, ContactImplicitInput.ALPHA]
    excess = np.where(alpha.real >= 0.0, alpha, -alpha) - params.mu
    return np.concatenate([
        np.sqrt(params.penetration_weight) * np.where(finite_gap.real < 0.0, finite_gap, 0.0),
        np.sqrt(params.slip_weight) * (normal[..., None] * velocity).reshape(-1, 6),
        np.sqrt(params.friction_weight) * np.where(excess.real > 0.0, excess, 0.0),
    ], axis=1)
