"""The single-rigid-body model against the MultibodyPlant, and its derivatives against finite differences."""

import numpy as np
import pytest
from derivative_checks import (
    assert_matches_finite_differences,
    central_differences,
    random_states,
)
from pydrake.multibody.tree import JacobianWrtVariable

from wallbounce.model import layout, srb, srb_compiled
from wallbounce.model.derivatives import complex_step_jacobian
from wallbounce.model.layout import HybridInput
from wallbounce.model.robot import END_EFFECTOR_BODIES, NOMINAL_ARM_POSITIONS


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


class LockedArmPlant:
    """The plant with its arm joints held still: base accelerations and momenta, computed by Drake."""

    def __init__(self, plant, instance, indices):
        self.plant, self.instance, self.idx = plant, instance, indices
        self.context = plant.CreateDefaultContext()
        self.hands = [plant.GetBodyByName(n, instance).body_frame() for n in END_EFFECTOR_BODIES]

    def _set(self, q_b, v_b, q_j):
        q, v = np.zeros(self.idx.nq), np.zeros(self.idx.nv)
        q[self.idx.base_q], q[self.idx.arm_q], v[self.idx.base_v] = q_b, q_j, v_b
        self.plant.SetPositionsAndVelocities(self.context, np.concatenate([q, v]))
        return v

    def base_acceleration(self, q_b, v_b, q_j, f_imbd, hand_forces):
        plant, b = self.plant, self.idx.base_v
        self._set(q_b, v_b, q_j)
        Q = plant.CalcGravityGeneralizedForces(self.context) - plant.CalcBiasTerm(self.context)
        Q[b[:3]] += f_imbd  # ball_x, ball_y forces and the yaw torque
        world = plant.world_frame()
        for frame, force in zip(self.hands, hand_forces):
            J = plant.CalcJacobianTranslationalVelocity(self.context, JacobianWrtVariable.kV, frame,
                                                        np.zeros(3), world, world)
            Q += J.T @ force
        M = plant.CalcMassMatrix(self.context)
        return np.linalg.solve(M[np.ix_(b, b)], Q[b])

    def momentum(self, q_b, v_b, q_j):
        """h_b = [generalized momentum of the ball joints; angular momentum about the ball centre]."""
        v = self._set(q_b, v_b, q_j)
        P = (self.plant.CalcMassMatrix(self.context) @ v)[self.idx.base_v[:2]]
        centre = np.array([q_b[0], q_b[1], self.idx.ball_radius])
        L = self.plant.CalcSpatialMomentumInWorldAboutPoint(self.context, [self.instance], centre).rotational()
        return np.concatenate([P, L])

    def hand_positions(self, q_b, q_j):
        self._set(q_b, np.zeros(5), q_j)
        return np.array([f.CalcPoseInWorld(self.context).translation() for f in self.hands])


@pytest.fixture(scope="module")
def locked(shmoobot):
    return LockedArmPlant(*shmoobot)


def _random_base(rng, speed=1.0):
    q_b = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi), *rng.uniform(-0.3, 0.3, 2)])
    return q_b, rng.uniform(-speed, speed, 5)


def _srb_state(q_b, h, q_j):
    x = np.zeros(layout.STATE_SIZE)
    x[layout.BASE_MOMENTUM], x[layout.BASE_POSE], x[layout.ARM_POSITIONS] = h, q_b, q_j
    return x


def test_parameters_come_from_the_plant(model, shmoobot):
    plant, instance, indices = shmoobot
    assert model.upper_mass == pytest.approx(19.8)
    assert model.effective_mass == pytest.approx(21.0 + 0.5 * 1.2)
    assert model.ball_radius == indices.ball_radius
    assert model.arms.hand_radius == pytest.approx(0.03)
    np.testing.assert_allclose(model.arms.shoulder, [[0, 0.17, 0.8], [0, -0.17, 0.8]])
    assert model.gravity == pytest.approx(-9.81)
    np.testing.assert_allclose(model.inertia_B, model.inertia_B.T)


def test_momentum_matrix_matches_plant(model, locked):
    rng = np.random.default_rng(0)
    for _ in range(20):
        q_b, v_b = _random_base(rng)
        A = srb.momentum_matrix(model, q_b[None, 2:5])[0]
        np.testing.assert_allclose(A @ v_b, locked.momentum(q_b, v_b, NOMINAL_ARM_POSITIONS), atol=1e-10)


def test_one_state_functions_match_the_batched_ones_and_the_plant(model, locked):
    rng = np.random.default_rng(17)
    x = random_states(rng, 20)
    qdot = srb.base_velocity(model, x)
    for i in range(len(x)):
        np.testing.assert_allclose(srb_compiled.rotation_zyx_one(x[i, layout.EULER]),
                                   srb.rotation_zyx(x[i:i + 1, layout.EULER])[0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(srb_compiled.base_velocity_one(model, x[i]), qdot[i], rtol=0, atol=1e-12)
    kinematics, arms = srb.Kinematics(model, x), model.arms
    for i in range(len(x)):
        for arm in range(layout.NUM_ARMS):
            q = x[i, layout.ARM_POSITIONS][3 * arm:3 * arm + 3]
            a, J = srb_compiled.arm_in_body(arms.axes[arm], arms.shoulder[arm], arms.elbow[arm], arms.wrist[arm], q)
            np.testing.assert_allclose(a, kinematics._arms[0][i, arm], rtol=0, atol=1e-15)
            np.testing.assert_allclose(J, kinematics.arm_jacobians[i, arm], rtol=0, atol=1e-15)
    for _ in range(10):  # the plant's momenta of a known base velocity give that velocity back
        q_b, v_b = _random_base(rng)
        h = locked.momentum(q_b, v_b, NOMINAL_ARM_POSITIONS)
        np.testing.assert_allclose(srb_compiled.base_velocity_one(model, _srb_state(q_b, h, NOMINAL_ARM_POSITIONS)), v_b,
                                   rtol=0, atol=1e-10)


def test_momentum_rates_match_plant(model, locked):
    """With arms locked at the nominal pose, d h_b / dt of the SRB equals the plant's, for random
    states, drive forces and hand forces (the plant's rate by central differences along its own
    trajectory, step 1e-5 s: O(1e-8) error)."""
    rng = np.random.default_rng(1)
    q_j = NOMINAL_ARM_POSITIONS
    for _ in range(20):
        q_b, v_b = _random_base(rng)
        f_imbd = rng.uniform(-50, 50, 3)
        hand_forces = rng.uniform(-30, 30, (2, 3))
        vdot_b = locked.base_acceleration(q_b, v_b, q_j, f_imbd, hand_forces)
        eps = 1e-5
        h_plus = locked.momentum(q_b + eps * v_b + 0.5 * eps**2 * vdot_b, v_b + eps * vdot_b, q_j)
        h_minus = locked.momentum(q_b - eps * v_b + 0.5 * eps**2 * vdot_b, v_b - eps * vdot_b, q_j)
        hdot_plant = (h_plus - h_minus) / (2 * eps)
        x = _srb_state(q_b, locked.momentum(q_b, v_b, q_j), q_j)
        u = np.zeros(HybridInput.SIZE)
        u[HybridInput.IMBD], u[HybridInput.CONTACT_FORCE] = f_imbd, hand_forces.ravel()
        xdot = srb.dynamics(model, x[None], u[None])[0]
        np.testing.assert_allclose(xdot[layout.BASE_MOMENTUM], hdot_plant, rtol=0, atol=1e-6 * max(1, np.abs(hdot_plant).max()))
        np.testing.assert_allclose(xdot[layout.BASE_POSE], v_b, atol=1e-10)


def _rk4(f, y, dt):
    k1 = f(y)
    k2 = f(y + 0.5 * dt * k1)
    k3 = f(y + 0.5 * dt * k2)
    k4 = f(y + dt * k3)
    return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_free_fall_of_the_leaning_body_matches_plant(model, locked):
    """No drive, no contact, arms locked: the leaning robot falls the same way in both models (0.5 s)."""
    q_j = NOMINAL_ARM_POSITIONS
    q_b = np.array([0.3, -0.2, 0.4, np.radians(5.0), np.radians(-3.0)])
    v_b = np.array([0.1, 0.0, 0.2, 0.0, 0.1])
    zero_forces = np.zeros((2, 3))

    def plant_rate(y):
        return np.concatenate([y[5:], locked.base_acceleration(y[:5], y[5:], q_j, np.zeros(3), zero_forces)])

    def srb_rate(x):
        return srb.dynamics(model, x[None], np.zeros((1, HybridInput.SIZE)))[0]

    y = np.concatenate([q_b, v_b])
    x = _srb_state(q_b, locked.momentum(q_b, v_b, q_j), q_j)
    dt = 1e-3
    for _ in range(500):
        y = _rk4(plant_rate, y, dt)
        x = _rk4(srb_rate, x, dt)
    assert np.degrees(abs(y[3])) > 10.0  # it did fall
    np.testing.assert_allclose(x[layout.BASE_POSE], y[:5], atol=1e-7)
    np.testing.assert_allclose(x[layout.BASE_MOMENTUM], locked.momentum(y[:5], y[5:], q_j), atol=1e-6)


def test_forward_kinematics_matches_plant(model, locked):
    rng = np.random.default_rng(2)
    states = []
    expected = []
    for _ in range(50):
        q_b, _ = _random_base(rng)
        q_j = NOMINAL_ARM_POSITIONS + rng.uniform(-1.0, 1.0, 6)
        states.append(_srb_state(q_b, np.zeros(5), q_j))
        expected.append(locked.hand_positions(q_b, q_j))
    np.testing.assert_allclose(srb.hand_positions(model, np.array(states)), np.array(expected), atol=1e-9)


def test_hand_velocities_match_plant(model, shmoobot):
    plant, instance, idx = shmoobot
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_b, v_b = _random_base(rng)
        q_j, v_j = NOMINAL_ARM_POSITIONS + rng.uniform(-1, 1, 6), rng.uniform(-2, 2, 6)
        q, v = np.zeros(idx.nq), np.zeros(idx.nv)
        q[idx.base_q], q[idx.arm_q], v[idx.base_v], v[idx.arm_v] = q_b, q_j, v_b, v_j
        plant.SetPositionsAndVelocities(context, np.concatenate([q, v]))
        # The state's momenta as the SRB maps the base velocity (the arms' own momentum is not in it).
        x = _srb_state(q_b, srb.momentum_matrix(model, q_b[None, 2:5])[0] @ v_b, q_j)
        velocity = srb.hand_velocities(model, x[None], v_j[None])[0]
        for arm, name in enumerate(END_EFFECTOR_BODIES):
            expected = plant.GetBodyByName(name, instance).EvalSpatialVelocityInWorld(context).translational()
            np.testing.assert_allclose(velocity[arm], expected, atol=1e-9)


def test_dynamics_derivatives_match_finite_differences(model):
    rng = np.random.default_rng(4)
    x, u = random_states(rng, 20), rng.uniform(-20, 20, (20, HybridInput.SIZE))
    assert_matches_finite_differences(lambda xx, uu: srb.dynamics(model, xx, uu), [x, u])
    dt = 0.05
    _, A, B = srb.discrete_dynamics_jacobians(model, x, u, dt)
    J_x = central_differences(lambda xx, uu: srb.discrete_dynamics(model, xx, uu, dt), [x, u], 0)
    assert np.abs(A - J_x).max() <= 1e-6 * np.abs(A).max()
    J_u = central_differences(lambda xx, uu: srb.discrete_dynamics(model, xx, uu, dt), [x, u], 1)
    assert np.abs(B - J_u).max() <= 1e-6 * max(1.0, np.abs(B).max())


def test_dynamics_jacobians_use_the_structure_exactly(model):
    # Affine in u (input_matrix) and independent of the ball position: the structured Jacobians equal
    # the full complex step over every column, and the finite differences.
    rng = np.random.default_rng(14)
    x, u = random_states(rng, 20), rng.uniform(-20, 20, (20, HybridInput.SIZE))
    f, A, B = srb.dynamics_jacobians(model, x, u)
    f_full, (A_full, B_full) = complex_step_jacobian(lambda xx, uu: srb.dynamics(model, xx, uu), x, u)
    np.testing.assert_allclose(f, f_full, rtol=0, atol=1e-12)
    np.testing.assert_allclose(A, A_full, rtol=0, atol=1e-10)
    np.testing.assert_allclose(B, B_full, rtol=0, atol=1e-12)
    np.testing.assert_allclose(B, central_differences(lambda xx, uu: srb.dynamics(model, xx, uu), [x, u], 1),
                               rtol=0, atol=1e-6)
    assert np.abs(A_full[:, :, layout.POSITION]).max() == 0.0
    assert np.abs(B).max() > 0.1


def test_kinematics_derivatives_match_finite_differences(model):
    rng = np.random.default_rng(5)
    x, v_j = random_states(rng, 20), rng.uniform(-2, 2, (20, 6))
    assert_matches_finite_differences(lambda xx: srb.hand_positions(model, xx), [x])
    assert_matches_finite_differences(lambda xx, vv: srb.hand_velocities(model, xx, vv), [x, v_j])
    assert_matches_finite_differences(lambda xx: srb.base_velocity(model, xx), [x])


def test_analytic_hand_jacobians_match_the_complex_step(model):
    rng = np.random.default_rng(17)
    x = random_states(rng, 20)
    hands, J = srb.hand_jacobians(model, x)
    hands_cs, (J_cs,) = complex_step_jacobian(lambda xx: srb.hand_positions(model, xx).reshape(len(xx), -1), x)
    np.testing.assert_allclose(hands.reshape(20, -1), hands_cs, rtol=0, atol=1e-14)
    np.testing.assert_allclose(J.reshape(20, 6, -1), J_cs, rtol=0, atol=1e-12)
    assert np.abs(J[:, :, :, layout.EULER]).max() > 0.1 and np.abs(J[:, :, :, layout.ARM_POSITIONS]).max() > 0.1


def test_arm_joint_torques_are_the_plants_j_transpose_f_and_gravity_forces(model, shmoobot):
    # tau = J^T f + tau_g: the plant's hand Jacobian (world, at the end effector's origin, the hand
    # centre) against the arm's velocities, and its generalized gravity forces at the arm joints.
    plant, instance, idx = shmoobot
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(31)
    hands = [plant.GetBodyByName(n, instance).body_frame() for n in END_EFFECTOR_BODIES]
    world = plant.world_frame()
    for _ in range(20):
        q_b, _ = _random_base(rng)
        q_j, forces = NOMINAL_ARM_POSITIONS + rng.uniform(-1.5, 1.5, 6), rng.uniform(-80, 80, 6)
        q = np.zeros(idx.nq)
        q[idx.base_q], q[idx.arm_q] = q_b, q_j
        plant.SetPositions(context, q)
        expected = plant.CalcGravityGeneralizedForces(context)[idx.arm_v]
        for frame, force in zip(hands, forces.reshape(2, 3)):
            J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), world,
                                                        world)
            expected = expected + J[:, idx.arm_v].T @ force
        tau = srb.arm_joint_torques(model, _srb_state(q_b, np.zeros(5), q_j)[None], forces[None])[0][0]
        np.testing.assert_allclose(tau.ravel(), expected, rtol=0, atol=1e-10)
        assert np.abs(plant.CalcGravityGeneralizedForces(context)[idx.arm_v]).max() > 0.1  # the weight counts


def test_arm_joint_torques_hand_solved_hanging_and_held_forward(model):
    # Upright, arms hanging straight (q = 0): no gravity torque; a force along x needs 0.56 f at the
    # shoulder's pitch (the hand 0.56 m below it), none at its roll (axis x), 0.28 f at the elbow.
    f = np.array([[-50.0, 0.0, 0.0, -50.0, 0.0, 0.0]])
    tau = srb.arm_joint_torques(model, _srb_state(np.zeros(5), np.zeros(5), np.zeros(6))[None], f)[0][0]
    np.testing.assert_allclose(np.abs(tau), [[28.0, 0.0, 14.0]] * 2, atol=1e-12)
    # Held straight forward (shoulder pitch -90 deg): the same force runs through the joints; what is
    # left is the arm's weight, 9.81 (0.55 0.14 + 0.45 0.42 + 0.1 0.56) N m at the shoulder's pitch
    # and 9.81 (0.45 0.14 + 0.1 0.28) N m at the elbow.
    forward = _srb_state(np.zeros(5), np.zeros(5), np.array([-np.pi / 2, 0.0, 0.0] * 2))
    tau = srb.arm_joint_torques(model, forward[None], f)[0][0]
    np.testing.assert_allclose(np.abs(tau), [[9.81 * 0.322, 0.0, 9.81 * 0.091]] * 2, atol=1e-9)


def test_arm_joint_torque_jacobians_match_the_complex_step(model):
    rng = np.random.default_rng(32)
    x, forces = random_states(rng, 20), rng.uniform(-60, 60, (20, 6))
    tau, T_q, T_e, T_f = srb.arm_joint_torques(model, x, forces)
    expected, (by_x, by_f) = complex_step_jacobian(
        lambda xx, ff: srb.arm_joint_torques(model, xx, ff)[0].reshape(len(xx), -1), x, forces)
    np.testing.assert_allclose(tau.reshape(20, -1), expected, rtol=0, atol=1e-12)
    by_x, by_f = by_x.reshape(20, 2, 3, -1), by_f.reshape(20, 2, 3, 2, 3)
    for arm in range(2):
        joints = slice(layout.ARM_POSITIONS.start + 3 * arm, layout.ARM_POSITIONS.start + 3 * arm + 3)
        np.testing.assert_allclose(T_q[:, arm], by_x[:, arm][..., joints], rtol=0, atol=1e-11)
        np.testing.assert_allclose(T_e[:, arm], by_x[:, arm][..., layout.EULER], rtol=0, atol=1e-11)
        np.testing.assert_allclose(T_f[:, arm], by_f[:, arm, :, arm], rtol=0, atol=1e-12)
        others = np.ones(layout.STATE_SIZE, bool)
        others[joints] = others[layout.EULER] = False
        assert np.abs(by_x[:, arm][..., others]).max() == 0.0 and np.abs(by_f[:, arm, :, 1 - arm]).max() == 0.0
    assert min(np.abs(T_q).max(), np.abs(T_e).max()) > 1.0  # posture and lean both move the torques


def test_analytic_hand_velocity_jacobians_match_the_complex_step(model):
    rng = np.random.default_rng(19)
    x, v_j = random_states(rng, 20), rng.uniform(-2, 2, (20, 6))
    velocity, J_x, J_v = srb.hand_velocity_jacobians(model, x, v_j)
    expected, (E_x, E_v) = complex_step_jacobian(
        lambda xx, vv: srb.hand_velocities(model, xx, vv).reshape(len(xx), -1), x, v_j)
    np.testing.assert_allclose(velocity.reshape(20, -1), expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(J_x.reshape(20, 6, -1), E_x, rtol=0, atol=1e-11)
    np.testing.assert_allclose(J_v.reshape(20, 6, -1), E_v, rtol=0, atol=1e-13)
    # The arm joints reach the velocity through the arm Jacobian itself (its derivative), not only
    # through the offsets: with the body still, d pdot / d q_j is that derivative alone.
    still = x.copy()
    still[:, layout.BASE_MOMENTUM] = 0.0
    _, J_still, _ = srb.hand_velocity_jacobians(model, still, v_j)
    assert np.abs(J_still[..., layout.ARM_POSITIONS]).max() > 0.1


def test_cross_matches_numpy_with_broadcasting_and_complex_values():
    rng = np.random.default_rng(16)
    a = rng.normal(size=(7, 2, 3)) + 1j * rng.normal(size=(7, 2, 3))
    b = rng.normal(size=(7, 1, 3))
    np.testing.assert_allclose(srb.cross(a, b), np.cross(a, b), rtol=0, atol=1e-14)
    np.testing.assert_allclose(srb.cross(b[:, 0], np.array([0.0, 0.0, 9.81])), np.cross(b[:, 0], [0, 0, 9.81]),
                               rtol=0, atol=1e-14)
