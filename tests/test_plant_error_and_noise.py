"""The scenario hooks the sweeps vary: the plant's mass and CoM error (model mismatch) and the noise on
the state the controller reads (wallbounce.estimate_noise)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from wallbounce.sim.estimate_noise import StateNoise
from wallbounce.sim.scenario import parse_scenario
from wallbounce.sim.simulation import ScenarioRun


def test_plant_error_changes_the_simulated_body_only():
    run = ScenarioRun(parse_scenario("{duration: 0.1, visualization: {meshcat: false},"
                                     " plant_error: {body_mass_offset: 0.05, body_com_offset: [0.02, -0.01, 0.0]}}"))
    body = run.plant.GetBodyByName("body", run.instance)
    simulated = body.CalcSpatialInertiaInBodyFrame(run.plant_context)
    nominal = body.default_spatial_inertia()
    assert simulated.get_mass() == pytest.approx(1.05 * nominal.get_mass())
    np.testing.assert_allclose(simulated.get_com(), nominal.get_com() + [0.02, -0.01, 0.0])
    # The central inertia scales with the mass (a uniformly denser body).
    np.testing.assert_allclose(
        simulated.Shift(simulated.get_com()).CalcRotationalInertia().CopyToFullMatrix3(),
        1.05 * nominal.Shift(nominal.get_com()).CalcRotationalInertia().CopyToFullMatrix3())
    # The controllers' model is the model file's: their (shared) plant context is nominal.
    controller_context = run.system.body_controller._kinematics.context
    assert body.CalcSpatialInertiaInBodyFrame(controller_context).get_mass() == nominal.get_mass()


@pytest.mark.parametrize("yaw_deg, com_offset", [(0.0, [0.02, 0.0]), (130.0, [-0.012, 0.016])])
def test_a_heavier_body_with_its_com_off_holds_its_spot(yaw_deg, com_offset):
    """Offset-free holding (control.offset_observer): 10 % heavier, the CoM 2 cm off in any direction of
    the body, at any heading. The controllers balance the CoM they believe in, so the true one drags
    the ball away at first; the observer's estimate then brings it back to the spot it holds (without
    it the position integrator saturates and the robot settles 10 cm off)."""
    text = (f"{{duration: 3.0, visualization: {{meshcat: false}}, initial: {{position: [0.3, -0.2], yaw_deg: {yaw_deg}}},"
            f" plant_error: {{body_mass_offset: 0.1, body_com_offset: [{com_offset[0]}, {com_offset[1]}, 0.0]}}}}")
    run = ScenarioRun(parse_scenario(text))
    run.run()
    signals = run.signals()
    error = np.linalg.norm(signals["base_position"][:, :2] - [0.3, -0.2], axis=1)
    late = signals["time"] >= 2.5
    assert error.max() > 0.03  # the mismatch is felt
    assert error[late].max() < 0.02  # without the observer: 9 and 12 cm
    assert error[-1] < 0.2 * error.max()


def test_a_noise_system_sits_before_the_controller_only_when_asked_for():
    def has_noise(text):
        diagram = ScenarioRun(parse_scenario(text)).system.diagram
        return diagram.HasSubsystemNamed("estimate_noise")

    assert not has_noise("{duration: 0.1, visualization: {meshcat: false}}")
    assert has_noise("{duration: 0.1, visualization: {meshcat: false}, estimate_noise: {velocity_std: 0.01}}")


def _noise_samples(seed, times, period=0.01):
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.array([1.0, 2.0, 3.0, 4.0, 5.0])))
    noise = builder.AddSystem(StateNoise(3, 2, position_std=0.1, velocity_std=2.0, period=period, seed=seed))
    builder.Connect(source.get_output_port(), noise.GetInputPort("state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    samples = []
    for t in times:
        simulator.AdvanceTo(t)
        context = noise.GetMyContextFromRoot(simulator.get_context())
        samples.append(noise.GetOutputPort("noisy_state").Eval(context) - [1, 2, 3, 4, 5])
    return np.array(samples)


def test_state_noise_is_seeded_held_and_scaled():
    times = np.arange(0.0, 4.0, 0.005)
    first, again, other = _noise_samples(7, times), _noise_samples(7, times), _noise_samples(8, times)
    np.testing.assert_array_equal(first, again)  # bit for bit from the seed
    assert not np.allclose(first, other)
    # A draw at k * period shows from the step after it (Drake's discrete update semantics), so
    # samples in (k p, (k + 1) p] share one draw.
    held = np.maximum(np.ceil(times / 0.01 - 1e-9) - 1, 0)
    same_period = held[1:] == held[:-1]
    np.testing.assert_array_equal(first[1:][same_period], first[:-1][same_period])
    assert not np.allclose(first[1:][~same_period], first[:-1][~same_period])
    per_period = first[1::2]  # one sample per 0.01 s period: 400 independent draws
    np.testing.assert_allclose(per_period.std(axis=0), [0.1, 0.1, 0.1, 2.0, 2.0], rtol=0.15)
    assert np.all(np.abs(per_period.mean(axis=0)) < [0.02, 0.02, 0.02, 0.4, 0.4])  # 4 standard errors


def test_noise_reaches_the_controller_and_the_run_is_reproducible():
    text = ("{duration: 1.0, visualization: {meshcat: false}, pushes: [{start: 0.2, magnitude: 30}],"
            " estimate_noise: {position_std: 0.002, velocity_std: 0.02, seed: SEED}}")
    clean = ScenarioRun(parse_scenario(text.replace(", estimate_noise: {position_std: 0.002, velocity_std: 0.02, seed: SEED}", "")))
    clean.run()
    runs = []
    for seed in (1, 1, 2):
        run = ScenarioRun(parse_scenario(text.replace("SEED", str(seed))))
        run.run()
        runs.append(run.signals()["base_position"])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    assert not np.array_equal(runs[0], clean.signals()["base_position"])
