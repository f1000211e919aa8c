"""NonFiniteGuard's verdicts, and the controllers sharing one plant context (PlantKinematics): their
outputs are those of the straightforward computation, each from a context of its own."""

import logging

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from wallbounce.control.arm_controller import ArmController, ArmControllerParams
from wallbounce.control.body_controller import BodyController, _Command
from wallbounce.control.cache import PlantKinematics
from wallbounce.control.estimator import SrbStateEstimator
from wallbounce.control.safety import NonFiniteGuard
from wallbounce.model.robot import END_EFFECTOR_BODIES

# --- NonFiniteGuard -------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["first", "second", "third"])
def test_guard_catches_any_non_finite_entry_of_any_input_and_names_it(caplog, bad, where):
    rng = np.random.default_rng(0)
    inputs = {"first": rng.normal(size=22), "second": rng.normal(size=6), "third": rng.normal(size=(2, 3))}
    for index in range(inputs[where].size):
        guard = NonFiniteGuard("Test")
        values = {name: value.copy() for name, value in inputs.items()}
        values[where].flat[index] = bad
        caplog.clear()
        with caplog.at_level(logging.ERROR, logger="wallbounce.safety"):
            assert not guard.check(**values)
        assert guard.count == 1
        assert f"non-finite input on {where};" in caplog.text


def test_guard_names_every_bad_input():
    guard = NonFiniteGuard("Test")
    assert not guard.check(a=np.array([np.nan]), b=np.zeros(2), c=np.array([0.0, np.inf]))


def test_guard_names_every_bad_input_in_its_log(caplog):
    with caplog.at_level(logging.ERROR, logger="wallbounce.safety"):
        NonFiniteGuard("Test").check(a=np.array([np.nan]), b=np.zeros(2), c=np.array([0.0, np.inf]))
    assert "non-finite input on a, c;" in caplog.text


def test_guard_passes_finite_values_however_large_and_scalars():
    guard = NonFiniteGuard("Test")
    largest = np.finfo(float).max
    assert guard.check(huge=np.full(30, largest), mixed=np.array([-largest, 5e-324, -0.0, largest]))
    assert guard.check(scalar=np.float64(3.0), zero_d=np.array(2.0), one=np.ones(1), integers=np.arange(4))
    assert guard.count == 0


def test_guard_agrees_with_isfinite_on_random_inputs():
    rng = np.random.default_rng(1)
    specials = np.array([np.nan, np.inf, -np.inf, np.finfo(float).max, -np.finfo(float).max, 0.0, -0.0])
    for _ in range(500):
        inputs = {}
        for name in ("a", "b", "c"):
            value = rng.normal(size=int(rng.integers(1, 25))) * 10.0 ** rng.integers(-300, 300)
            if rng.random() < 0.3:
                value[rng.integers(value.size)] = rng.choice(specials)
            inputs[name] = value
        expected = all(np.isfinite(v).all() for v in inputs.values())
        assert NonFiniteGuard("Test").check(**inputs) == expected


# --- PlantKinematics ------------------------------------------------------------------------------


def _random_states(indices, count, seed=2):
    rng = np.random.default_rng(seed)
    states = rng.uniform(-0.6, 0.6, size=(count, indices.nq + indices.nv))
    states[:, indices.nq:] *= 3.0
    return states


def test_build_controller_gives_its_three_plant_readers_one_context(shmoobot):
    from wallbounce.sim.builder import build_controller
    from wallbounce.sim.scenario import parse_scenario

    plant, instance, _ = shmoobot
    controller = build_controller(plant, instance, parse_scenario("{duration: 1.0}"))
    systems = (controller.estimator, controller.body_controller, controller.arm_controller)
    assert len({id(system._kinematics) for system in systems}) == 1
    assert ArmController(plant, instance)._kinematics is not controller.arm_controller._kinematics


def test_plant_kinematics_follows_the_state(shmoobot):
    plant, instance, indices = shmoobot
    kinematics = PlantKinematics(plant)
    reference = plant.CreateDefaultContext()
    for state in _random_states(indices, 5):
        plant.SetPositionsAndVelocities(reference, state)
        context = kinematics.at(state)
        np.testing.assert_array_equal(plant.GetPositionsAndVelocities(context), state)
        np.testing.assert_array_equal(plant.CalcCenterOfMassPositionInWorld(context, [instance]),
                                      plant.CalcCenterOfMassPositionInWorld(reference, [instance]))
        assert kinematics.at(state.copy()) is context


def _reference_arm_torque(plant, instance, params, state, desired, force_W, effort_limits, indices):
    """The arm controller's law as it was written with contexts of its own."""
    context, reference = plant.CreateDefaultContext(), plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, state)
    reference_q = state[: indices.nq].copy()
    reference_q[indices.arm_q] = desired
    plant.SetPositions(reference, reference_q)
    body = plant.GetBodyByName("body", instance).body_frame()
    hands = [plant.GetBodyByName(n, instance).body_frame() for n in END_EFFECTOR_BODIES]
    R_WB = body.CalcPoseInWorld(context).rotation().matrix()
    p = np.array([h.CalcPose(context, body).translation() for h in hands])
    p_ref = np.array([h.CalcPose(reference, body).translation() for h in hands])
    J = np.array([plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, h, np.zeros(3), body, body)
                  for h in hands])
    f_imp = np.asarray(params.stiffness) * (p_ref - p) - np.asarray(params.damping) * (J @ state[indices.nq:])
    f_c = np.reshape(force_W, (2, 3)) @ R_WB
    torque = (f_imp - f_c).ravel() @ J.reshape(6, indices.nv)
    if params.compensate_gravity:
        torque -= plant.CalcGravityGeneralizedForces(context)
    return np.clip(torque[indices.arm_v], -effort_limits, effort_limits)


@pytest.mark.parametrize("gravity", [False, True])
def test_controllers_sharing_the_context_match_the_reference_computation(shmoobot, gravity):
    """The three systems evaluated in turn on random states, interleaved so that each finds the shared
    context holding another system's state or its own: each output is what a context of its own gives."""
    plant, instance, indices = shmoobot
    params = ArmControllerParams(compensate_gravity=gravity, stiffness=[400.0, 300.0, 200.0])
    shared = PlantKinematics(plant)
    arms, body = ArmController(plant, instance, params, shared), BodyController(plant, instance, None, shared)
    estimator = SrbStateEstimator(plant, instance, shared)
    contexts = {s: s.CreateDefaultContext() for s in (arms, body, estimator)}
    rng = np.random.default_rng(3)
    own = plant.CreateDefaultContext()
    states = _random_states(indices, 12)
    within_limits = 0
    for k, state in enumerate(states):
        other = states[(k + 1) % len(states)]
        # Desired angles near the state's and moderate forces: most torques stay within the effort
        # limits, so the arm law itself is compared, not only its clipping.
        desired = state[indices.arm_q] + rng.uniform(-0.1, 0.1, 6)
        force_W = rng.normal(0, 5, 6)
        arms.GetInputPort("plant_state").FixValue(contexts[arms], state)
        arms.GetInputPort("desired_arm_positions").FixValue(contexts[arms], desired)
        arms.GetInputPort("contact_force").FixValue(contexts[arms], force_W)
        estimator.GetInputPort("plant_state").FixValue(contexts[estimator], other)
        body.GetInputPort("plant_state").FixValue(contexts[body], state)

        x = estimator.GetOutputPort("x").Eval(contexts[estimator]).copy()
        torque = arms.GetOutputPort("arm_torque").Eval(contexts[arms]).copy()
        lean = body._lean(state, 1.0, 0.0, state[indices.base_q[0]], state[indices.base_q[1]], (0.0, 0.0))
        command = _Command()
        body._calc_command(contexts[body], command)

        expected = _reference_arm_torque(plant, instance, params, state, desired, force_W,
                                         arms._effort_limits, indices)
        np.testing.assert_allclose(torque, expected, rtol=1e-12, atol=1e-12)
        within_limits += np.sum(np.abs(expected) < arms._effort_limits)
        fresh = SrbStateEstimator(plant, instance)  # a context of its own
        fresh_context = fresh.CreateDefaultContext()
        fresh.GetInputPort("plant_state").FixValue(fresh_context, other)
        np.testing.assert_array_equal(x, fresh.GetOutputPort("x").Eval(fresh_context))
        plant.SetPositionsAndVelocities(own, state)
        com = plant.CalcCenterOfMassPositionInWorld(own, [instance]) - [*state[indices.base_q[:2]], indices.ball_radius]
        np.testing.assert_allclose(lean, [np.arctan2(com[0], com[2]), -np.arctan2(com[1], com[2])], rtol=1e-12)
        assert command.errors is not None
    assert within_limits > 50  # of 72 arm torques


def test_guard_is_not_fooled_by_sums_that_overflow_or_cancel():
    largest = np.finfo(float).max
    guard = NonFiniteGuard("Test")
    assert guard.check(a=np.array([largest, largest]), b=np.array([-largest]))
    assert not guard.check(a=np.array([np.inf, 1.0]), b=np.array([-np.inf]))
    assert not guard.check(a=np.array([largest, largest, np.nan]))
    assert guard.count == 2
