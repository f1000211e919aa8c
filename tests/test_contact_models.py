"""Soft (contact-implicit) and hybrid contact models: hand-solved cases and derivatives."""

import numpy as np
import pytest
from derivative_checks import (
    assert_matches_finite_differences,
    central_differences,
    random_states,
)
from pydrake.math import RigidTransform, RollPitchYaw

from wallbounce.contact import clearance, hybrid, soft
from wallbounce.contact.geometry import BoxFootprint, ContactShape, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.derivatives import complex_step_jacobian
from wallbounce.model.layout import ContactImplicitInput, HybridInput
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS

PARAMS = ContactParams()
DT = 0.05  # the transcription's interval


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def _wall_at(x_face, thickness=0.1):
    """A wall whose near face is the plane x = x_face, facing -x."""
    centre = x_face + thickness / 2
    return Environment([BoxFootprint.from_segment((centre, -2.0), (centre, 2.0), thickness, 2.0)])


def _upright(q_j=NOMINAL_ARM_POSITIONS):
    x = np.zeros(layout.STATE_SIZE)
    x[layout.ARM_POSITIONS] = q_j
    return x


def test_activation_shape_and_derivatives():
    f = lambda d: soft.activation(d, PARAMS)  # noqa: E731
    deep = -PARAMS.beta - 3.0 / PARAMS.alpha
    assert f(deep) > 0.997 * PARAMS.f_max and f(deep - 0.5) > 0.9999 * PARAMS.f_max
    assert f(-PARAMS.beta) == pytest.approx(0.5 * PARAMS.f_max)
    beyond = np.linspace(PARAMS.beta, 1.0, 200)
    assert np.all(f(beyond) < 0.03 * PARAMS.f_max)
    assert np.all(f(beyond + 3.0 / PARAMS.alpha) < 1e-4 * PARAMS.f_max)
    d = np.linspace(-0.1, 0.1, 401)
    assert np.all(np.diff(f(d)) < 0)
    first, second = soft.activation_derivatives(d, PARAMS)
    h = 1e-6
    np.testing.assert_allclose(first, (f(d + h) - f(d - h)) / (2 * h), rtol=1e-6, atol=1e-6)
    f1 = lambda d: soft.activation_derivatives(d, PARAMS)[0]  # noqa: E731
    np.testing.assert_allclose(second, (f1(d + h) - f1(d - h)) / (2 * h), rtol=1e-6, atol=1e-3)
    assert np.all(np.isfinite(second))  # twice differentiable everywhere, bounded


def test_soft_force_hand_solved(model):
    """Left hand 2 mm into a wall ahead: lambda = f(-0.002) along -x, tangential parts alpha * lambda."""
    x = _upright()
    hand = srb.hand_positions(model, x[None])[0, 0]
    environment = _wall_at(hand[0] + model.arms.hand_radius - 0.002)
    alpha = np.array([[0.3, -0.2, 0.0, 0.0]])
    forces, normal = soft.contact_forces(model, PARAMS, environment, x[None], alpha)
    expected = soft.activation(-0.002, PARAMS)
    assert normal[0, 0] == pytest.approx(expected)
    # e_n = -x (the wall pushes back), e_t = e_n x e_z = (0, 1, 0), e_z up.
    np.testing.assert_allclose(forces[0, 0], expected * np.array([-1.0, 0.3, -0.2]), atol=1e-9)
    gap, *_ = soft.hand_gaps(model, environment, x[None])
    assert gap[0, 0] == pytest.approx(-0.002)


def test_soft_forces_lie_in_the_friction_pyramid(model):
    rng = np.random.default_rng(7)
    x = random_states(rng, 50)
    environment = _wall_at(0.3)
    alpha = rng.uniform(-PARAMS.mu, PARAMS.mu, (50, 4))
    forces, normal = soft.contact_forces(model, PARAMS, environment, x, alpha)
    gap, e_n, e_t, e_b, _ = soft.hand_gaps(model, environment, x)
    f_n = np.sum(forces * e_n, -1)
    np.testing.assert_allclose(f_n, normal, atol=1e-9)
    assert np.all(normal >= 0)
    assert np.all(np.abs(np.sum(forces * e_t, -1)) <= PARAMS.mu * f_n + 1e-9)
    assert np.all(np.abs(np.sum(forces * e_b, -1)) <= PARAMS.mu * f_n + 1e-9)
    assert normal.max() > 1.0  # some hands did touch


def test_no_walls_no_force_and_finite_everything(model):
    rng = np.random.default_rng(8)
    x, u = random_states(rng, 10), rng.uniform(-1, 1, (10, ContactImplicitInput.SIZE))
    empty = Environment([])
    forces, normal = soft.contact_forces(model, PARAMS, empty, x, u[:, ContactImplicitInput.ALPHA])
    assert np.all(forces == 0) and np.all(normal == 0)
    assert np.all(np.isfinite(soft.dynamics(model, PARAMS, empty, x, u)))
    residuals = soft.penalty_residuals(model, PARAMS, empty, x, u)
    assert residuals.shape == (10, soft.PENALTY_SIZE) and np.all(np.isfinite(residuals))


def test_ci_dynamics_is_srb_with_soft_forces(model):
    rng = np.random.default_rng(9)
    x, u_ci = random_states(rng, 10), rng.uniform(-1, 1, (10, ContactImplicitInput.SIZE))
    environment = _wall_at(0.3)
    u = soft.to_hybrid_input(model, PARAMS, environment, x, u_ci)
    forces, _ = soft.contact_forces(model, PARAMS, environment, x, u_ci[:, ContactImplicitInput.ALPHA])
    np.testing.assert_array_equal(u[:, HybridInput.IMBD], u_ci[:, ContactImplicitInput.IMBD])
    np.testing.assert_array_equal(u[:, HybridInput.JOINT_VELOCITY], u_ci[:, ContactImplicitInput.JOINT_VELOCITY])
    np.testing.assert_allclose(u[:, HybridInput.CONTACT_FORCE], forces.reshape(-1, 6))
    np.testing.assert_allclose(soft.dynamics(model, PARAMS, environment, x, u_ci), srb.dynamics(model, x, u))


def test_penalty_residuals_hand_solved(model):
    q_j = NOMINAL_ARM_POSITIONS.copy()
    q_j[3] = 0.3  # the right arm swung back, clear of the wall
    x = _upright(q_j)
    hand = srb.hand_positions(model, x[None])[0, 0]
    environment = _wall_at(hand[0] + model.arms.hand_radius - 0.01)  # 1 cm penetration
    u_ci = np.zeros(ContactImplicitInput.SIZE)
    u_ci[ContactImplicitInput.JOINT_VELOCITY][2] = 1.0  # left elbow moving: the hand slides
    u_ci[ContactImplicitInput.ALPHA] = [0.9, 0.0, -0.1, 0.0]  # left alpha_t beyond mu = 0.6
    r = soft.penalty_residuals(model, PARAMS, environment, x[None], u_ci[None])[0]
    assert r[0] == pytest.approx(np.sqrt(PARAMS.penetration_weight) * -0.01)
    assert r[1] == 0.0  # the right hand is clear
    lam = soft.activation(-0.01, PARAMS)
    velocity = srb.hand_velocities(model, x[None], u_ci[None, ContactImplicitInput.JOINT_VELOCITY])[0, 0]
    np.testing.assert_allclose(r[2:5], np.sqrt(PARAMS.slip_weight) * lam * velocity)
    np.testing.assert_allclose(r[8:12], np.sqrt(PARAMS.friction_weight) * np.array([0.3, 0, 0, 0]), atol=1e-12)


def _states_near_a_wall(model, rng, n):
    """Random states with the hands within a few cm of a wall, away from the model's kinks."""
    x = random_states(rng, n)
    x[:, layout.EULER] = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.1, 0.1, (n, 2))])
    x[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS + rng.uniform(-0.3, 0.3, (n, 6))
    x[:, layout.ARM_POSITIONS.start] = -1.4 + rng.uniform(-0.2, 0.2, n)  # left arm reaching forward
    hands = srb.hand_positions(model, x)
    x[:, layout.POSITION.start] += 0.5 - model.arms.hand_radius - hands[:, 0, 0] + rng.uniform(-0.02, 0.03, n)
    return x, _wall_at(0.5)


def test_soft_contact_derivatives_match_finite_differences(model):
    rng = np.random.default_rng(10)
    x, environment = _states_near_a_wall(model, rng, 20)
    u_ci = rng.uniform(-0.5, 0.5, (20, ContactImplicitInput.SIZE))
    gap, *_ = soft.hand_gaps(model, environment, x)
    keep = np.all(np.abs(gap) > 1e-4, axis=1)  # the penetration penalty's kink at gap = 0
    x, u_ci = x[keep], u_ci[keep]
    assert len(x) >= 10
    assert_matches_finite_differences(lambda xx: soft.hand_gaps(model, environment, xx)[0], [x])
    assert_matches_finite_differences(
        lambda xx, aa: soft.contact_forces(model, PARAMS, environment, xx, aa)[0],
        [x, u_ci[:, ContactImplicitInput.ALPHA]])
    assert_matches_finite_differences(lambda xx, uu: soft.dynamics(model, PARAMS, environment, xx, uu),
                                      [x, u_ci])
    assert_matches_finite_differences(
        lambda xx, uu: soft.penalty_residuals(model, PARAMS, environment, xx, uu), [x, u_ci])


def test_sdf_derivatives_match_finite_differences():
    environment = Environment([BoxFootprint.from_segment((0.5, -1.0), (0.5, 1.0), 0.1, 1.5),
                               BoxFootprint.from_segment((-1.0, 0.8), (1.0, 1.2), 0.1, 1.5)])
    rng = np.random.default_rng(11)
    points = rng.uniform([-0.5, -0.5, 0.2], [0.4, 0.7, 1.3], (40, 3))
    assert_matches_finite_differences(lambda p: environment.signed_distance(p), [points])
    assert_matches_finite_differences(lambda p: environment.contact_frame(p)[1], [points])


# --- hybrid model ---------------------------------------------------------------------------------

def _touching(model):
    """Upright at rest, the left hand touching a wall ahead (gap 0)."""
    x = _upright()
    hand = srb.hand_positions(model, x[None])[0, 0]
    return x, _wall_at(hand[0] + model.arms.hand_radius)


def _input(left_force=(0, 0, 0), v_j=np.zeros(6)):
    u = np.zeros(HybridInput.SIZE)
    u[HybridInput.contact_force(0)] = left_force
    u[HybridInput.JOINT_VELOCITY] = v_j
    return u


def _violation(model, environment, x, u, closed):
    values = hybrid.constraint_values(model, PARAMS, environment, x[None], u[None], DT)[0, 0]
    return hybrid.violation(values, *hybrid.bounds(closed, PARAMS, model.arm_effort_limit[:3]))


def test_hybrid_closed_contact_hand_solved(model):
    x, environment = _touching(model)
    good = _input(left_force=(-20.0, 5.0, 3.0))  # pushes the robot back, inside mu = 0.6
    assert _violation(model, environment, x, good, closed=True).max() < 1e-12
    values = hybrid.constraint_values(model, PARAMS, environment, x[None], good[None], DT)[0, 0]
    assert values[hybrid.NORMAL] == pytest.approx(20.0)
    np.testing.assert_allclose(values[hybrid.TANGENT_PYRAMID], [5 - 12, -5 - 12])
    # The same force is not allowed open; a pulling force, a slipping force or a moving hand not closed.
    assert _violation(model, environment, x, good, closed=False)[hybrid.FORCE].max() == pytest.approx(20.0)
    pulling = _violation(model, environment, x, _input(left_force=(5.0, 0, 0)), closed=True)
    assert pulling[hybrid.NORMAL] == pytest.approx(5.0)
    slipping = _violation(model, environment, x, _input(left_force=(-10.0, 8.0, 0)), closed=True)
    assert slipping[hybrid.TANGENT_PYRAMID].max() == pytest.approx(2.0)
    # A hand sliding along the wall (shoulder roll moves it sideways) slips: not closed.
    sliding_input = _input(left_force=(-10, 0, 0), v_j=[0, 0.5, 0, 0, 0, 0])
    sliding = _violation(model, environment, x, sliding_input, closed=True)
    assert sliding[hybrid.VELOCITY].max() > 0.05
    # The velocity rows are the hand's motion over the interval, in the contact frame (-x, y, z).
    values = hybrid.constraint_values(model, PARAMS, environment, x[None], sliding_input[None], DT)[0, 0]
    x_next = x + DT * srb.dynamics(model, x[None], sliding_input[None])[0]
    velocity = (srb.hand_positions(model, x_next[None]) - srb.hand_positions(model, x[None]))[0, 0] / DT
    np.testing.assert_allclose(values[hybrid.VELOCITY], [-velocity[0], velocity[1], velocity[2]], atol=1e-12)


def test_hybrid_open_contact_hand_solved(model):
    x, environment = _touching(model)
    assert _violation(model, environment, x, _input(), closed=False).max() < 1e-12
    x_in = x.copy()
    x_in[layout.POSITION.start] += 0.01  # 1 cm through the wall
    assert _violation(model, environment, x_in, _input(), closed=False)[hybrid.GAP] == pytest.approx(0.01)
    x_away = x.copy()
    x_away[layout.POSITION.start] -= 0.1
    assert _violation(model, environment, x_away, _input(), closed=True)[hybrid.GAP] == pytest.approx(0.1)


def test_hybrid_rows_are_the_same_in_both_modes(model):
    limit = model.arm_effort_limit[:3]
    for closed in (True, False):
        lower, upper = hybrid.bounds(closed, PARAMS, limit)
        assert lower.shape == upper.shape == (hybrid.CONSTRAINT_ROWS,)
        assert np.all(lower <= upper)
    # The joint torques within the effort limits when closed, free when open (no force then).
    np.testing.assert_array_equal(hybrid.bounds(True, PARAMS, limit)[1][hybrid.TORQUE], limit)
    np.testing.assert_array_equal(hybrid.bounds(True, PARAMS, limit)[0][hybrid.TORQUE], -limit)
    assert np.all(np.isinf(hybrid.bounds(False, PARAMS, limit)[1][hybrid.TORQUE]))


def test_hybrid_input_bounds_come_from_the_plant(model):
    lower, upper = hybrid.input_bounds(model)
    np.testing.assert_allclose(upper[HybridInput.IMBD], [105, 105, 6])
    np.testing.assert_allclose(upper[HybridInput.JOINT_VELOCITY], 10)
    np.testing.assert_array_equal(lower, -upper)


def test_hybrid_derivatives_match_finite_differences(model):
    rng = np.random.default_rng(12)
    x, environment = _states_near_a_wall(model, rng, 20)
    u = rng.uniform(-20, 20, (20, HybridInput.SIZE))
    assert_matches_finite_differences(
        lambda xx, uu: hybrid.constraint_values(model, PARAMS, environment, xx, uu, DT), [x, u])
    # And the derivatives are not trivially zero where they matter: at rest, the gap moves with the ball.
    at_rest = x.copy()
    at_rest[:, layout.BASE_MOMENTUM] = 0.0
    J = central_differences(lambda xx: hybrid.constraint_values(
        model, PARAMS, environment, xx, np.zeros_like(u), DT), [at_rest], 0)
    np.testing.assert_allclose(J[:, 0, hybrid.GAP, layout.POSITION.start], -1.0, atol=1e-6)


def test_hybrid_row_jacobians_match_the_complex_step_beside_faces_edges_and_far_away(model):
    # Hands beside a rotated box's face, past its vertical edge (where the contact frame turns with
    # the hand) and above it (a horizontal surface), round a tilted pillar, and with no walls at all.
    rng = np.random.default_rng(18)
    box = BoxFootprint(center_xy=(1.0, 0.5), yaw=0.4, half_extents=(0.3, 0.2, 0.5))
    corner = np.array(box.corners(0.0)[0])
    n = 24
    hands = np.concatenate([
        np.column_stack([corner + rng.uniform(-0.15, 0.15, (n // 2, 2)), rng.uniform(0.2, 0.9, n // 2)]),
        np.column_stack([rng.uniform(0.5, 1.5, (n // 2, 2)), rng.uniform(0.2, 1.3, n // 2)])]).reshape(-1, 2, 3)
    hands_next = hands + rng.uniform(-0.02, 0.02, hands.shape)
    forces = rng.uniform(-20, 20, (len(hands), 6))
    dt = rng.uniform(0.02, 0.06, (len(hands), 1))
    pillar = ContactShape.at("cylinder", (0.1, 1.0), RigidTransform(RollPitchYaw(0.2, 0.1, 0.0), [*corner, 0.5]))
    for environment in (Environment([box]), Environment([pillar]), Environment([])):
        values, R_p, R_next, R_f = hybrid.rows_and_jacobians(model, PARAMS, environment, hands, hands_next,
                                                                   forces, dt)

        def rows(p, p_next, f):
            r = len(p) // len(dt)
            return hybrid.rows_from_hands(model, PARAMS, environment, p.reshape(-1, 2, 3), p_next.reshape(-1, 2, 3),
                                                  f, np.repeat(dt, r, axis=0)).reshape(len(p), -1)

        expected, (E_p, E_next, E_f) = complex_step_jacobian(rows, hands.reshape(-1, 6), hands_next.reshape(-1, 6), forces)
        np.testing.assert_allclose(values.reshape(len(hands), -1), expected, rtol=0, atol=1e-12)
        for analytic, reference in ((R_p, E_p), (R_next, E_next), (R_f, E_f)):
            blocks = reference.reshape(len(hands), 2, hybrid.HAND_ROWS, 2, 3)
            np.testing.assert_allclose(analytic, blocks[:, [0, 1], :, [0, 1]].transpose(1, 0, 2, 3), rtol=0, atol=1e-9)
            assert np.abs(blocks[:, 0, :, 1]).max() == np.abs(blocks[:, 1, :, 0]).max() == 0.0  # arms apart
    assert np.abs(R_p[..., hybrid.NORMAL, :]).max() == 0.0  # no walls: no frame
    _, R_p, *_ = hybrid.rows_and_jacobians(model, PARAMS, Environment([box]), hands, hands_next, forces, dt)
    assert np.abs(R_p[..., hybrid.NORMAL, :]).max() > 1.0  # past the edge, the normal turns with the hand


def test_hybrid_rows_chained_through_the_dynamics_match_the_direct_jacobian(model):
    # HybridProblem perturbs only the configuration of both ends and the forces and chains through
    # the dynamics' Jacobians; that must equal differentiating constraint_values (and the body's
    # clearance rows after them) as a whole.
    from wallbounce.mpc.hybrid_mpc import HybridProblem
    from wallbounce.mpc.tracking import MpcParams

    rng = np.random.default_rng(15)
    x, environment = _states_near_a_wall(model, rng, 20)
    u = rng.uniform(-20, 20, (20, HybridInput.SIZE))
    problem = HybridProblem(model, environment, PARAMS, MpcParams(rate=200.0))
    problem.modes[:] = True  # both arms closed on every stage: their torque rows computed everywhere
    _, _, (g, Gx, Gu) = problem.linearize(x, u)
    dt = problem.dt
    g_direct, (Gx_direct, Gu_direct) = complex_step_jacobian(
        lambda xx, uu: np.concatenate([hybrid.constraint_values(model, PARAMS, environment, xx, uu, dt).reshape(
            len(xx), -1), clearance.stage_gaps(model, environment, xx, uu, dt, 0.0)], axis=1),
        x, u)
    np.testing.assert_allclose(g, g_direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Gx, Gx_direct, rtol=0, atol=1e-9 * np.abs(Gx_direct).max())
    np.testing.assert_allclose(Gu, Gu_direct, rtol=0, atol=1e-9 * np.abs(Gu_direct).max())
    assert np.abs(Gx[:, :, layout.BASE_MOMENTUM]).max() > 0.1  # the momenta reach the rows via the dynamics
    body = slice(-clearance.NUM_SPHERES, -clearance.NUM_SPHERES + srb.NUM_BODY_SPHERES)
    assert np.abs(Gx[:, body, layout.EULER]).min() > 0.0  # the body's gaps turn with it
    stage = [3]
    g_stage, Gx_stage, _ = problem.path_constraints(x[stage], u[stage], stages=stage)
    np.testing.assert_allclose(Gx_stage[0], Gx[3], rtol=0, atol=1e-12)


def test_a_closed_contact_holds_the_force_a_straight_arm_carries_and_a_hanging_one_does_not(model):
    # The same 50 N push on a wall ahead (the wall's force on the hand along -x). Arms hanging straight
    # (q = 0): it needs 0.56 * 50 = 28 N m at the shoulder's pitch, 8 N m over its 20 N m, and 14 N m
    # at the elbow, 2 N m over its 12 N m; every other row holds. Arms held straight forward (shoulder
    # pitch -90 deg), the hand on the same wall: the force runs through the joints and the rows hold.
    push = _input(left_force=(-50.0, 0.0, 0.0))
    for arms, excess in ((np.zeros(6), [8.0, 0.0, 2.0]), (np.array([-np.pi / 2, 0.0, 0.0] * 2), [0.0, 0.0, 0.0])):
        x = _upright(arms)
        hand = srb.hand_positions(model, x[None])[0, 0]
        x[layout.POSITION] -= hand[:2] - [0.7 - model.arms.hand_radius, 0.0]  # touching the face x = 0.7
        violation = _violation(model, _wall_at(0.7), x, push, closed=True)
        np.testing.assert_allclose(violation[hybrid.TORQUE], excess, atol=1e-9)
        assert violation[:hybrid.HAND_ROWS].max() < 1e-9
