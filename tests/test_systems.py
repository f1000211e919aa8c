"""Unit tests of each LeafSystem: its ports, and its law on hand-solved cases."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.control.arm_controller import ArmController, ArmControllerParams
from wallbounce.control.body_controller import DESIRED_SIZE, BodyController, BodyControllerParams, standing_still
from wallbounce.control.command import ARM_TORQUE, BALL_TORQUE, COMMAND_SIZE, YAW_TORQUE
from wallbounce.control.estimator import SrbStateEstimator
from wallbounce.model import layout
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.sim.disturbance import PushDisturbance
from wallbounce.sim.drive import MouseBallDrive


def _port_sizes(system):
    inputs = {system.get_input_port(i).get_name(): system.get_input_port(i).size()
              for i in range(system.num_input_ports())}
    outputs = {system.get_output_port(i).get_name(): system.get_output_port(i).size()
               for i in range(system.num_output_ports())}
    return inputs, outputs


def _state(indices, base_q=(0, 0, 0, 0, 0), arm_q=NOMINAL_ARM_POSITIONS, base_v=(0, 0, 0, 0, 0), arm_v=None):
    q, v = np.zeros(indices.nq), np.zeros(indices.nv)
    q[indices.base_q], q[indices.arm_q] = base_q, arm_q
    v[indices.base_v] = base_v
    if arm_v is not None:
        v[indices.arm_v] = arm_v
    return np.concatenate([q, v])


# --- MouseBallDrive -------------------------------------------------------------------------------

def _command(ball=(0.0, 0.0), yaw=0.0, arms=np.zeros(6)):
    command = np.zeros(COMMAND_SIZE)
    command[BALL_TORQUE], command[YAW_TORQUE], command[ARM_TORQUE] = ball, yaw, arms
    return command


def test_drive_ports(shmoobot):
    plant, instance, indices = shmoobot
    drive = MouseBallDrive(plant, instance)
    inputs, outputs = _port_sizes(drive)
    assert inputs == {"command": COMMAND_SIZE, "plant_state": indices.nq + indices.nv}
    assert outputs == {"actuation": plant.num_actuators(), "generalized_force": indices.nv}
    assert drive.get_command_input_port().get_name() == "command"
    assert drive.get_plant_state_input_port().get_name() == "plant_state"
    assert drive.get_actuation_output_port().get_name() == "actuation"
    assert drive.get_generalized_force_output_port().get_name() == "generalized_force"


def test_drive_upright_hand_solved(shmoobot):
    """Ball torque (1, 2) N m: forces (2, -1) / r on ball_x, ball_y; yaw and arm torques at their own
    actuators unchanged; the reaction on pitch and roll."""
    plant, instance, indices = shmoobot
    drive = MouseBallDrive(plant, instance)
    context = drive.CreateDefaultContext()
    arms = np.arange(1.0, 7.0)
    drive.get_command_input_port().FixValue(context, _command((1.0, 2.0), 0.5, arms))
    drive.get_plant_state_input_port().FixValue(context, _state(indices))
    r = indices.ball_radius
    actuation = drive.get_actuation_output_port().Eval(context)
    np.testing.assert_allclose(actuation[indices.ball_actuators], [2.0 / r, -1.0 / r])
    assert actuation[indices.yaw_actuator] == 0.5
    np.testing.assert_array_equal(actuation[indices.arm_actuators], arms)
    reaction = drive.get_generalized_force_output_port().Eval(context)
    expected = np.zeros(indices.nv)
    expected[indices.base_v[3]] = -2.0  # pitch axis is world y when upright at yaw 0
    expected[indices.base_v[4]] = -1.0  # roll axis is world x
    np.testing.assert_allclose(reaction, expected, atol=1e-12)


def test_drive_zeroes_both_outputs_on_a_non_finite_command(shmoobot):
    plant, instance, indices = shmoobot
    drive = MouseBallDrive(plant, instance)
    context = drive.CreateDefaultContext()
    drive.get_command_input_port().FixValue(context, _command((1.0, 2.0), np.nan, np.ones(6)))
    drive.get_plant_state_input_port().FixValue(context, _state(indices))
    np.testing.assert_array_equal(drive.get_actuation_output_port().Eval(context), np.zeros(plant.num_actuators()))
    np.testing.assert_array_equal(drive.get_generalized_force_output_port().Eval(context), np.zeros(indices.nv))
    assert drive.guard.count == 2


def test_drive_does_the_virtual_work_of_the_torque_pair(shmoobot):
    """Power of the ball drive's outputs equals tau . (omega_ball - omega_body), omega_ball = (-vy, vx, 0) / r."""
    plant, instance, indices = shmoobot
    drive = MouseBallDrive(plant, instance)
    context = drive.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for _ in range(10):
        state = _state(indices, rng.uniform(-1, 1, 5), NOMINAL_ARM_POSITIONS, rng.uniform(-1, 1, 5),
                       rng.uniform(-1, 1, 6))
        tau = rng.uniform(-5, 5, 2)
        drive.get_command_input_port().FixValue(context, _command(tau))
        drive.get_plant_state_input_port().FixValue(context, state)
        v = state[indices.nq:]
        actuation = drive.get_actuation_output_port().Eval(context)
        power = (actuation[indices.ball_actuators] @ v[indices.base_v[:2]]
                 + drive.get_generalized_force_output_port().Eval(context) @ v)
        plant.SetPositionsAndVelocities(plant_context, state)
        omega_body = plant.GetBodyByName("body", instance).EvalSpatialVelocityInWorld(plant_context).rotational()
        vx, vy = v[indices.base_v[:2]]
        omega_ball = np.array([-vy, vx, 0.0]) / indices.ball_radius
        assert power == pytest.approx(np.append(tau, 0.0) @ (omega_ball - omega_body), rel=1e-12)


def test_drive_refuses_a_plant_where_its_closed_form_is_not_the_plants_jacobian(shmoobot, monkeypatch):
    plant, instance, indices = shmoobot
    monkeypatch.setattr(MouseBallDrive, "_reaction", lambda self, tau, state: np.zeros(indices.nv))
    with pytest.raises(ValueError, match="Euler rates"):
        MouseBallDrive(plant, instance)


# --- SrbStateEstimator ----------------------------------------------------------------------------

def test_estimator_ports(shmoobot):
    plant, instance, indices = shmoobot
    inputs, outputs = _port_sizes(SrbStateEstimator(plant, instance))
    assert inputs == {"plant_state": indices.nq + indices.nv}
    assert outputs == {"x": layout.STATE_SIZE, "end_effector_positions": 6, "end_effector_velocities": 6}


def test_estimator_translating_robot_hand_solved(shmoobot):
    plant, instance, indices = shmoobot
    estimator = SrbStateEstimator(plant, instance)
    context = estimator.CreateDefaultContext()
    state = _state(indices, base_q=(1.0, 2.0, 0.3, 0.0, 0.0), base_v=(0.5, -0.2, 0, 0, 0))
    estimator.GetInputPort("plant_state").FixValue(context, state)
    x = estimator.GetOutputPort("x").Eval(context)
    m = 21.0
    rolling_mass = m + 0.5 * 1.2  # the ball's spin inertia I / r^2 = 0.5 m_ball rolls along
    np.testing.assert_allclose(x[layout.MOMENTUM], [rolling_mass * 0.5, -rolling_mass * 0.2])
    np.testing.assert_allclose(x[layout.POSITION], [1.0, 2.0])
    np.testing.assert_allclose(x[layout.EULER], [0.3, 0.0, 0.0])
    np.testing.assert_allclose(x[layout.ARM_POSITIONS], NOMINAL_ARM_POSITIONS)
    # A translating rigid assembly has l = m r_com x v about the ball centre.
    plant_context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant_context, state)
    r_com = plant.CalcCenterOfMassPositionInWorld(plant_context, [instance]) - [1.0, 2.0, indices.ball_radius]
    np.testing.assert_allclose(x[layout.ANGULAR_MOMENTUM], m * np.cross(r_com, [0.5, -0.2, 0.0]), atol=1e-12)


def test_estimator_momentum_is_the_plants_generalized_momentum_of_the_ball_joints(shmoobot):
    """Leaning, turning, arms swinging: m v is (M(q) v) at ball_x, ball_y, M the plant's mass matrix."""
    plant, instance, indices = shmoobot
    estimator = SrbStateEstimator(plant, instance)
    context, plant_context = estimator.CreateDefaultContext(), plant.CreateDefaultContext()
    rng = np.random.default_rng(11)
    for _ in range(10):
        state = _state(indices, rng.uniform(-0.4, 0.4, 5) * [5, 5, 8, 1, 1], rng.uniform(-1.5, 1.5, 6),
                       rng.uniform(-1, 1, 5), rng.uniform(-2, 2, 6))
        estimator.GetInputPort("plant_state").FixValue(context, state)
        plant.SetPositionsAndVelocities(plant_context, state)
        expected = (plant.CalcMassMatrix(plant_context) @ state[indices.nq:])[indices.base_v[:2]]
        np.testing.assert_allclose(estimator.GetOutputPort("x").Eval(context)[layout.MOMENTUM], expected,
                                   rtol=1e-12, atol=1e-12)


def test_estimator_spinning_robot_angular_momentum(shmoobot):
    """Yaw spin with arms straight down: l_z = omega * sum of the bodies' inertia about the vertical axis."""
    plant, instance, indices = shmoobot
    estimator = SrbStateEstimator(plant, instance)
    context = estimator.CreateDefaultContext()
    estimator.GetInputPort("plant_state").FixValue(
        context, _state(indices, arm_q=np.zeros(6), base_v=(0, 0, 2.0, 0, 0)))
    x = estimator.GetOutputPort("x").Eval(context)
    # body 0.15; each arm: link Izz + m d^2 with d = 0.17 m from the axis (0.05 + 0.55 + 0.45 + 0.1 kg).
    # The ball sits below the yaw joint and does not turn.
    arm = (1e-5 + 0.0002 + 0.0001 + 3.6e-5) + 1.15 * 0.17**2
    np.testing.assert_allclose(x[layout.ANGULAR_MOMENTUM], [0, 0, 2.0 * (0.15 + 2 * arm)], atol=1e-12)


def test_estimator_hands_match_plant(shmoobot):
    plant, instance, indices = shmoobot
    estimator = SrbStateEstimator(plant, instance)
    context = estimator.CreateDefaultContext()
    state = _state(indices, base_q=(0.2, -0.1, 1.0, 0.05, -0.02), base_v=(0.3, 0.1, 0.2, 0.1, 0.0),
                   arm_v=np.linspace(-1, 1, 6))
    estimator.GetInputPort("plant_state").FixValue(context, state)
    plant_context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant_context, state)
    for k, name in enumerate(["left_end_effector", "right_end_effector"]):
        body = plant.GetBodyByName(name, instance)
        np.testing.assert_allclose(estimator.GetOutputPort("end_effector_positions").Eval(context)[3 * k:3 * k + 3],
                                   body.EvalPoseInWorld(plant_context).translation())
        np.testing.assert_allclose(estimator.GetOutputPort("end_effector_velocities").Eval(context)[3 * k:3 * k + 3],
                                   body.EvalSpatialVelocityInWorld(plant_context).translational())


def test_estimator_rejects_nan(shmoobot):
    plant, instance, indices = shmoobot
    estimator = SrbStateEstimator(plant, instance)
    context = estimator.CreateDefaultContext()
    state = _state(indices)
    state[indices.nq + 3] = np.nan
    estimator.GetInputPort("plant_state").FixValue(context, state)
    with pytest.raises(RuntimeError, match="non-finite plant state"):
        estimator.GetOutputPort("x").Eval(context)


# --- BodyController -------------------------------------------------------------------------------

SIMPLE_GAINS = BodyControllerParams(position_gain=1.0, velocity_gain=0.5, position_integral_gain=2.0,
                                    lean_gain=10.0, lean_rate_gain=3.0, yaw_gain=4.0, yaw_integral_gain=1.0,
                                    yaw_rate_gain=0.5, max_lean_command=1.0, max_ball_torque=100.0,
                                    max_yaw_torque=100.0)


def _body_controller(shmoobot, params=SIMPLE_GAINS):
    plant, instance, _ = shmoobot
    controller = BodyController(plant, instance, params)
    return controller, controller.CreateDefaultContext()


def test_body_controller_ports(shmoobot):
    controller, _ = _body_controller(shmoobot)
    _, _, indices = shmoobot
    inputs, outputs = _port_sizes(controller)
    assert inputs == {"plant_state": indices.nq + indices.nv, "desired_state": DESIRED_SIZE, "drive_force": 3,
                      "com_offset": 2}
    assert outputs == {"ball_torque": 2, "yaw_torque": 1}


def test_body_controller_upright_at_target_commands_nothing(shmoobot):
    controller, context = _body_controller(shmoobot)
    _, _, indices = shmoobot
    # Arms straight down put the CoM on the body axis: upright is balanced.
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, arm_q=np.zeros(6)))
    np.testing.assert_allclose(controller.GetOutputPort("ball_torque").Eval(context), [0, 0], atol=1e-12)
    np.testing.assert_allclose(controller.GetOutputPort("yaw_torque").Eval(context), [0], atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_body_controller_cascade_hand_solved(shmoobot, yaw):
    """Target 0.1 m ahead in world x: lean command 0.1 rad towards +x; the inner PD first rolls the
    ball backwards (-1 N m about world y) so that the body tips towards the target."""
    controller, context = _body_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, base_q=(0, 0, yaw, 0, 0),
                                                                     arm_q=np.zeros(6)))
    controller.GetInputPort("desired_state").FixValue(context, standing_still((0.1, 0.0), yaw))
    np.testing.assert_allclose(controller.GetOutputPort("ball_torque").Eval(context), [0.0, -1.0], atol=1e-12)


def test_body_controller_lean_and_rate_terms(shmoobot):
    """Leaning forward by 0.05 rad with pitch rate 0.2 rad/s: tau_y = 10 * lean_com + 3 * 0.2."""
    controller, context = _body_controller(shmoobot)
    plant, instance, indices = shmoobot
    state = _state(indices, base_q=(0, 0, 0, 0.05, 0), arm_q=np.zeros(6), base_v=(0, 0, 0, 0.2, 0))
    controller.GetInputPort("plant_state").FixValue(context, state)
    # Arms straight down: the CoM is on the body axis, so its lean is the body's pitch.
    expected = 10.0 * 0.05 + 3.0 * 0.2
    # The position loop also sees the velocity error 0 and position 0: no correction.
    np.testing.assert_allclose(controller.GetOutputPort("ball_torque").Eval(context), [0.0, expected], atol=1e-9)


def test_body_controller_feeds_the_plans_drive_force_forward(shmoobot):
    """Balanced at the target, a plan's drive force (12, -5) N on the ball becomes the drive torque
    r (5, 12) N m (MouseBallDrive's map), and its yaw torque 2 N m the yaw torque; unconnected, none."""
    _, _, indices = shmoobot
    controller, context = _body_controller(shmoobot)
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, arm_q=np.zeros(6)))
    np.testing.assert_allclose(controller.GetOutputPort("ball_torque").Eval(context), [0.0, 0.0], atol=1e-12)
    controller.GetInputPort("drive_force").FixValue(context, [12.0, -5.0, 2.0])
    r = indices.ball_radius
    np.testing.assert_allclose(controller.GetOutputPort("ball_torque").Eval(context),
                               r * np.array([5.0, 12.0]), atol=1e-12)
    np.testing.assert_allclose(controller.GetOutputPort("yaw_torque").Eval(context), [2.0], atol=1e-12)


def test_body_controller_yaw_pid_wraps(shmoobot):
    controller, context = _body_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, base_q=(0, 0, -3.0, 0, 0),
                                                                     arm_q=np.zeros(6),
                                                                     base_v=(0, 0, 0.1, 0, 0)))
    desired = standing_still((0, 0), 3.0)
    controller.GetInputPort("desired_state").FixValue(context, desired)
    error = 6.0 - 2 * math.pi  # the short way round
    np.testing.assert_allclose(controller.GetOutputPort("yaw_torque").Eval(context),
                               [4.0 * error + 0.5 * (0 - 0.1)], atol=1e-12)


def test_body_controller_integrators_and_limits(shmoobot):
    controller, context = _body_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, arm_q=np.zeros(6)))
    controller.GetInputPort("desired_state").FixValue(context, standing_still((0.1, -0.2), 0.3))
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(0.5 * SIMPLE_GAINS.update_period)  # the update at t = 0
    dt = SIMPLE_GAINS.update_period
    np.testing.assert_allclose(context.get_discrete_state_vector().get_value(), [0.1 * dt, -0.2 * dt, 0.3 * dt])
    # Saturation: a huge yaw error stays within the yaw torque limit.
    limited, limited_context = _body_controller(shmoobot, BodyControllerParams(max_yaw_torque=1.5))
    limited.GetInputPort("plant_state").FixValue(limited_context, _state(indices))
    limited.GetInputPort("desired_state").FixValue(limited_context, standing_still((0, 0), 3.0))
    assert limited.GetOutputPort("yaw_torque").Eval(limited_context)[0] == pytest.approx(1.5)


def test_body_controller_per_command_ports_and_state(shmoobot):
    plant, instance, indices = shmoobot
    controller = BodyController(plant, instance, SIMPLE_GAINS, per_command=True)
    assert _port_sizes(controller) == _port_sizes(_body_controller(shmoobot)[0])
    context = controller.CreateDefaultContext()
    assert [context.get_discrete_state(i).size() for i in range(context.num_discrete_state_groups())] == [3, 4]


def _latch(system, context):
    """What the hardware loop does after each publication: the forced discrete updates."""
    values = system.AllocateDiscreteVariables()
    system.CalcForcedDiscreteVariableUpdate(context, values)
    context.SetDiscreteState(values)


def test_body_controller_per_command_integrates_what_the_periodic_clock_does(shmoobot):
    """States 5 ms apart, the desired state moving at each: latched once per command, the integrals
    (and so the torques) are those of a controller integrating at a 5 ms period."""
    plant, instance, indices = shmoobot
    dt = 0.005
    periodic = BodyController(plant, instance, dataclasses.replace(SIMPLE_GAINS, update_period=dt))
    per_command = BodyController(plant, instance, SIMPLE_GAINS, per_command=True)
    simulator = Simulator(periodic)
    periodic_context, context = simulator.get_mutable_context(), per_command.CreateDefaultContext()
    state = _state(indices, base_q=(0.01, 0, 0.05, 0.02, 0), arm_q=np.zeros(6))
    for system, c in ((periodic, periodic_context), (per_command, context)):
        system.get_plant_state_input_port().FixValue(c, state)
    torques = []
    simulator.Initialize()
    for k in range(6):
        desired = standing_still((0.1 + 0.02 * k, -0.2), 0.3 - 0.01 * k)
        if k:
            simulator.AdvanceTo(k * dt)  # the updates before k dt, each from the inputs held since the one before
        context.SetTime(k * dt)
        for system, c in ((periodic, periodic_context), (per_command, context)):
            system.get_desired_state_input_port().FixValue(c, desired)
        expected = periodic.get_ball_torque_output_port().Eval(periodic_context)
        got = per_command.get_ball_torque_output_port().Eval(context)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(per_command.get_yaw_torque_output_port().Eval(context),
                                   periodic.get_yaw_torque_output_port().Eval(periodic_context), rtol=0, atol=1e-12)
        torques.append(got)
        _latch(per_command, context)
    assert np.abs(np.diff(torques, axis=0)).min() > 1e-3  # the integrals act at every step


def test_body_controller_per_command_integrates_over_the_time_a_state_was_held(shmoobot):
    """Irregular intervals (a state lost in between): each error integrates over the time until the
    next command, bounded by max_integral; a non-finite input integrates nothing from then on."""
    plant, instance, indices = shmoobot
    params = dataclasses.replace(SIMPLE_GAINS, max_integral=0.004)
    controller = BodyController(plant, instance, params, per_command=True)
    context = controller.CreateDefaultContext()
    controller.get_plant_state_input_port().FixValue(context, _state(indices, arm_q=np.zeros(6)))
    controller.get_desired_state_input_port().FixValue(context, standing_still((0.1, -0.2), 0.3))
    errors = np.array([0.1, -0.2, 0.3])  # heading frame at yaw 0: the world errors
    # Latched at each time: the integrals of the errors held since the latch before.
    for t in (0.0, 0.005, 0.015, 0.016):
        context.SetTime(t)
        controller.get_ball_torque_output_port().Eval(context)
        _latch(controller, context)
        np.testing.assert_allclose(context.get_discrete_state(0).get_value(), np.clip(t * errors, -0.004, 0.004),
                                   rtol=0, atol=1e-15)
    assert context.get_discrete_state(0).get_value()[2] == 0.004  # bounded
    bad = standing_still((0.1, -0.2), 0.3)
    bad[0] = np.nan
    controller.get_desired_state_input_port().FixValue(context, bad)
    context.SetTime(0.02)
    np.testing.assert_array_equal(controller.get_ball_torque_output_port().Eval(context), [0, 0])
    _latch(controller, context)
    held = context.get_discrete_state(0).get_value().copy()
    context.SetTime(0.1)
    controller.get_desired_state_input_port().FixValue(context, standing_still((0.1, -0.2), 0.3))
    controller.get_ball_torque_output_port().Eval(context)
    _latch(controller, context)
    np.testing.assert_array_equal(context.get_discrete_state(0).get_value(), held)


def test_body_controller_nan_gives_zero_torque(shmoobot):
    controller, context = _body_controller(shmoobot)
    _, _, indices = shmoobot
    state = _state(indices, base_q=(0, 0, 0, 0.1, 0))
    state[0] = np.nan
    controller.GetInputPort("plant_state").FixValue(context, state)
    np.testing.assert_array_equal(controller.GetOutputPort("ball_torque").Eval(context), [0, 0])
    np.testing.assert_array_equal(controller.GetOutputPort("yaw_torque").Eval(context), [0])
    desired = standing_still()
    desired[3] = np.inf
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, base_q=(0, 0, 0, 0.1, 0)))
    controller.GetInputPort("desired_state").FixValue(context, desired)
    np.testing.assert_array_equal(controller.GetOutputPort("ball_torque").Eval(context), [0, 0])
    assert controller.guard.count == 2


# --- ArmController --------------------------------------------------------------------------------

NO_GRAVITY = ArmControllerParams(compensate_gravity=False)


def _arm_controller(shmoobot, params=NO_GRAVITY):
    plant, instance, _ = shmoobot
    controller = ArmController(plant, instance, params)
    return controller, controller.CreateDefaultContext()


def test_arm_controller_ports(shmoobot):
    controller, _ = _arm_controller(shmoobot)
    _, _, indices = shmoobot
    inputs, outputs = _port_sizes(controller)
    assert inputs == {"plant_state": indices.nq + indices.nv, "desired_arm_positions": 6, "contact_force": 6}
    assert outputs == {"arm_torque": 6}


def test_arm_controller_holds_nominal_by_default(shmoobot):
    controller, context = _arm_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices))
    np.testing.assert_allclose(controller.GetOutputPort("arm_torque").Eval(context), np.zeros(6), atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_arm_controller_contact_force_feed_forward_hand_solved(shmoobot, yaw):
    """Arms straight down, a wall ahead is to push the left hand back with 20 N: the hand pushes
    forward, tau = J^T (20, 0, 0)_B = (-0.56 * 20, 0, -0.28 * 20) on the left arm."""
    controller, context = _arm_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, base_q=(0, 0, yaw, 0, 0),
                                                                     arm_q=np.zeros(6)))
    controller.GetInputPort("desired_arm_positions").FixValue(context, np.zeros(6))
    backwards_in_world = -20.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    controller.GetInputPort("contact_force").FixValue(context, np.concatenate([backwards_in_world, np.zeros(3)]))
    np.testing.assert_allclose(controller.GetOutputPort("arm_torque").Eval(context),
                               [-11.2, 0.0, -5.6, 0, 0, 0], atol=1e-9)


def test_arm_controller_impedance(shmoobot):
    """Elbow 0.1 rad off its reference: f = K (p~ - p) with the hand positions solved by hand."""
    controller, context = _arm_controller(shmoobot)
    plant, instance, indices = shmoobot
    arm_q = np.zeros(6)
    arm_q[2] = -0.1
    state = _state(indices, arm_q=arm_q, arm_v=[0, 0, 0.5, 0, 0, 0])
    controller.GetInputPort("plant_state").FixValue(context, state)
    controller.GetInputPort("desired_arm_positions").FixValue(context, np.zeros(6))
    # Forearm of 0.28 m rotated by -0.1 about y: the hand is 0.28 (sin 0.1, 0, -cos 0.1) below the elbow.
    delta = np.array([0, 0, -0.28]) - 0.28 * np.array([math.sin(0.1), 0, -math.cos(0.1)])
    plant_context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant_context, state)
    body, hand = (plant.GetBodyByName(n, instance).body_frame() for n in ("body", "left_end_effector"))
    J = plant.CalcJacobianTranslationalVelocity(plant_context, JacobianWrtVariable.kV, hand, np.zeros(3), body, body)
    hand_velocity = J @ state[indices.nq:]
    force = 400.0 * delta - 25.0 * hand_velocity
    expected = (J.T @ force)[indices.arm_v]
    np.testing.assert_allclose(controller.GetOutputPort("arm_torque").Eval(context), expected, atol=1e-9)
    assert np.all(expected[3:] == 0) and abs(expected[2]) > 1.0


def test_arm_controller_gravity_compensation_hand_solved(shmoobot):
    """Left arm held straight forward: gravity pulls it down with 9.81 * (0.55*0.14 + 0.45*0.42 + 0.1*0.56)
    N m about the shoulder and 9.81 * (0.45*0.14 + 0.1*0.28) about the elbow; the controller cancels it."""
    controller, context = _arm_controller(shmoobot, ArmControllerParams(compensate_gravity=True))
    _, _, indices = shmoobot
    arm_q = np.array([-math.pi / 2, 0, 0, 0, 0, 0])
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, arm_q=arm_q))
    controller.GetInputPort("desired_arm_positions").FixValue(context, arm_q)
    shoulder = 9.81 * (0.55 * 0.14 + 0.45 * 0.42 + 0.1 * 0.56)
    elbow = 9.81 * (0.45 * 0.14 + 0.1 * 0.28)
    np.testing.assert_allclose(controller.GetOutputPort("arm_torque").Eval(context),
                               [-shoulder, 0, -elbow, 0, 0, 0], atol=1e-9)


def test_arm_controller_nan_gives_zero_torque(shmoobot):
    controller, context = _arm_controller(shmoobot)
    _, _, indices = shmoobot
    controller.GetInputPort("plant_state").FixValue(context, _state(indices, arm_q=np.ones(6) * 0.3))
    controller.GetInputPort("contact_force").FixValue(context, [np.nan, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(controller.GetOutputPort("arm_torque").Eval(context), np.zeros(6))
    assert controller.guard.count == 1


# Soft touch-downs, the hand-solved cases' own values (not the defaults): braking to 0.02 m/s at the
# wall at 4 m/s^2 (300 N s/m), 30 ms ramp.
SOFT = ArmControllerParams(compensate_gravity=False, braking_speed=0.02, braking_deceleration=4.0,
                           braking_damping=300.0, force_ramp_time=0.03)
# The hand-solved torques of a 20 N feed-forward on the left hand, arms straight down (above).
FULL_FEED_FORWARD = np.array([-11.2, 0.0, -5.6, 0, 0, 0])


def _wall_ahead_of_left_hand(shmoobot, gap):
    """An environment with a wall whose face is `gap` (m) ahead of the left hand's sphere, arms straight
    down at the origin (the hand-solved case above)."""
    plant, instance, indices = shmoobot
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, _state(indices, arm_q=np.zeros(6)))
    hand = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("left_end_effector", instance)).translation()
    face = hand[0] + 0.03 + gap  # the hand sphere's radius, 3 cm
    return Environment([BoxFootprint.from_segment((face + 0.05, -2.0), (face + 0.05, 2.0), 0.1, 2.0)])


def _soft_arm_controller(shmoobot, gap, per_command=False, base_v=(0, 0, 0, 0, 0), params=SOFT):
    """A soft-touch-down ArmController (`params`) with the wall `gap` ahead of the left hand, arms straight
    down, the robot moving at `base_v`, the left hand's planned wall force -20 N along x; with its context."""
    plant, instance, indices = shmoobot
    controller = ArmController(plant, instance, params, environment=_wall_ahead_of_left_hand(shmoobot, gap),
                               per_command=per_command)
    context = controller.CreateDefaultContext()
    controller.get_plant_state_input_port().FixValue(context, _state(indices, arm_q=np.zeros(6), base_v=base_v))
    controller.get_desired_arm_positions_input_port().FixValue(context, np.zeros(6))
    controller.get_contact_force_input_port().FixValue(context, [-20.0, 0, 0, 0, 0, 0])
    return controller, context


def test_arm_controller_touch_down_state(shmoobot):
    """Soft touch-downs declare the hands' touch-down times (2, s) as discrete state, inf (no touch) by
    default, updated by a periodic event (per_command: a forced one); the ports are the same."""
    periodic, context = _soft_arm_controller(shmoobot, 0.02)
    per_command, command_context = _soft_arm_controller(shmoobot, 0.02, per_command=True)
    for system, c in ((periodic, context), (per_command, command_context)):
        assert _port_sizes(system) == _port_sizes(_arm_controller(shmoobot)[0])
        assert c.num_discrete_state_groups() == 1
        np.testing.assert_array_equal(system.get_touch_down_time(c), [np.inf, np.inf])
    event = periodic.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (event.period_sec(), event.offset_sec()) == (0.001, 0.0)
    assert per_command.GetUniquePeriodicDiscreteUpdateAttribute() is None


def test_arm_controller_params_refuse_a_release_nearer_than_the_touch():
    assert list(ArmControllerParams(touch_gap=0.01, release_gap=0.01).problems()) == []
    ((key, _),) = ArmControllerParams(touch_gap=0.02, release_gap=0.01).problems()
    assert key == "release_gap"


def test_arm_controller_touch_down_times_hand_solved(shmoobot):
    """A hand within touch_gap (3 mm) starts a touch-down now, or keeps the one it has; beyond
    release_gap (1 cm) it has none; between, it keeps what it had."""
    controller, _ = _soft_arm_controller(shmoobot, 0.02)
    gap = np.array([0.002, 0.002, 0.005, 0.005, 0.02, 0.02])
    previous = np.array([np.inf, 0.3, np.inf, 0.3, np.inf, 0.3])
    np.testing.assert_array_equal(controller.touch_down_times(gap, previous, 0.5),
                                  [0.5, 0.3, np.inf, 0.3, np.inf, np.inf])


def test_arm_controller_ramps_the_force_in_from_the_touch_down(shmoobot):
    """The hand touching (1 mm in) and at rest: the simulator's first update (t = 0) records its
    touch-down at 0 (the right hand's too, as far ahead of the body; its planned force is zero);
    the hand-solved 20 N feed-forward is then fed forward by (t - 0) / 30 ms: a third at 10 ms, two
    thirds at 20 ms, in full from 30 ms. Before any update (a touch-down time of inf) none of it."""
    controller, context = _soft_arm_controller(shmoobot, -0.001)
    torque = controller.get_arm_torque_output_port()
    np.testing.assert_allclose(torque.Eval(context), np.zeros(6), atol=1e-9)
    simulator = Simulator(controller, context)
    for t, share in ((0.01, 1 / 3), (0.02, 2 / 3), (0.03, 1.0), (0.05, 1.0)):
        simulator.AdvanceTo(t)
        np.testing.assert_array_equal(controller.get_touch_down_time(context), [0.0, 0.0])
        np.testing.assert_allclose(torque.Eval(context), share * FULL_FEED_FORWARD, atol=1e-9)


def test_arm_controller_feeds_no_force_before_the_hand_touches(shmoobot):
    """2 cm off the wall (per_command clock: a latched command records no touch-down) the planned force
    is not fed forward, however late; touching, the latch records the touch-down at its time (0.2 s)
    and 15 ms later half of it is."""
    controller, context = _soft_arm_controller(shmoobot, 0.02, per_command=True)
    context.SetTime(0.2)
    _latch(controller, context)
    np.testing.assert_array_equal(controller.get_touch_down_time(context), [np.inf, np.inf])
    np.testing.assert_allclose(controller.get_arm_torque_output_port().Eval(context), np.zeros(6), atol=1e-9)
    touching, touching_context = _soft_arm_controller(shmoobot, -0.001, per_command=True)
    touching_context.SetTime(0.2)
    _latch(touching, touching_context)
    np.testing.assert_array_equal(touching.get_touch_down_time(touching_context), [0.2, 0.2])
    touching_context.SetTime(0.215)
    np.testing.assert_allclose(touching.get_arm_torque_output_port().Eval(touching_context),
                               0.5 * FULL_FEED_FORWARD, atol=1e-9)


def test_arm_controller_force_ramp_of_none_is_eq_24(shmoobot):
    """force_ramp_time None: the planned force in full with the hand 2 cm off the wall (no touch)."""
    plant, instance, indices = shmoobot
    params = dataclasses.replace(SOFT, force_ramp_time=None)
    controller = ArmController(plant, instance, params, environment=_wall_ahead_of_left_hand(shmoobot, 0.02))
    context = controller.CreateDefaultContext()
    controller.get_plant_state_input_port().FixValue(context, _state(indices, arm_q=np.zeros(6)))
    controller.get_desired_arm_positions_input_port().FixValue(context, np.zeros(6))
    controller.get_contact_force_input_port().FixValue(context, [-20.0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(controller.get_arm_torque_output_port().Eval(context), FULL_FEED_FORWARD, atol=1e-9)


@pytest.mark.parametrize("gap, speed, brake", [(0.005, 0.3, 24.0), (0.02, 0.5, 24.0), (0.045, 0.7, 24.0),
                                               (0.02, 0.3, 0.0), (-0.001, 0.12, 30.0)])
def test_arm_controller_brakes_a_hand_faster_than_the_profile(shmoobot, gap, speed, brake):
    """The robot rolling at `speed` towards a wall `gap` ahead of the left hand: the braking profile
    allows 0.02 + sqrt(2 * 4 * max(gap, 0)) m/s (0.22 at 5 mm, 0.42 at 2 cm, 0.62 at 4.5 cm, 0.02 in
    contact), and the arm pulls the hand back with 300 N s/m times the excess: 24 N (0.3 at 5 mm, 0.5
    at 2 cm, 0.7 at 4.5 cm), none (0.3 at 2 cm), 30 N (0.12 in contact); the hand-solved J^T (-F, 0, 0)
    = F (0.56, 0, 0.28), within the effort limits. The right hand, as far ahead of the body, the same.
    No touch-down recorded: no force fed forward."""
    controller, context = _soft_arm_controller(shmoobot, gap, base_v=(speed, 0, 0, 0, 0))
    state = controller.get_plant_state_input_port().Eval(context)
    got_gap, e_n, v_n = controller.hand_gaps(state)
    np.testing.assert_allclose(got_gap, gap, atol=1e-12)
    np.testing.assert_allclose(e_n[0], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(v_n, -speed, atol=1e-12)
    np.testing.assert_allclose(controller.get_arm_torque_output_port().Eval(context),
                               [0.56 * brake, 0.0, 0.28 * brake] * 2, atol=1e-9)


@pytest.mark.parametrize("gap, speed, brake", [(0.05, 1.0, 0.0), (0.025, 1.0, 0.0), (0.025, 1.04, 24.0)])
def test_arm_controller_soft_touch_downs_keep_a_fast_reach(shmoobot, gap, speed, brake):
    """The soft touch-downs as they are by default (compensate_gravity off, for the hand-solved
    torques): braking at 20 m/s^2 with 1200 N s/m. A hand reaching at
    1 m/s is not slowed 5 cm or 2.5 cm off the wall (the profile allows 0.02 + sqrt(2 * 20 * gap):
    1.43 and 1.02 m/s; at 4 m/s^2 it allowed 0.65 and 0.47, and slowed the pillar turn's hand 12 cm
    out); at 1.04 m/s 2.5 cm off it is pulled back with 1200 x 0.02 = 24 N, the hand-solved J^T (-F, 0,
    0) = F (0.56, 0, 0.28) on both arms (the right hand as far ahead)."""
    params = ArmControllerParams(compensate_gravity=False)
    assert (params.braking_damping, params.braking_deceleration, params.force_ramp_time) == (1200.0, 20.0, 0.03)
    # The arm brakes no earlier than the hybrid MPC's touch-down bound lets the plan's hand arrive.
    assert params.braking_deceleration == ContactParams().touch_down_deceleration
    controller, context = _soft_arm_controller(shmoobot, gap, base_v=(speed, 0, 0, 0, 0), params=params)
    np.testing.assert_allclose(controller.get_arm_torque_output_port().Eval(context),
                               [0.56 * brake, 0.0, 0.28 * brake] * 2, atol=1e-9)


def test_arm_controller_impedance_does_not_push_a_braking_hand_towards_the_wall(shmoobot):
    """The left hand's reference 0.28 sin 0.1 = 2.8 cm nearer the wall (elbow -0.1 rad, the hand-solved
    case above): at rest its impedance pulls it there, J^T K delta; moving at 0.3 m/s 5 mm off the
    wall (braking) the impedance's component towards the wall is dropped and what is left of it
    (0.28 (1 - cos 0.1) upwards, 0.56 N) gives no torque on the straight arm: the torque is the
    braking alone, 24 N (the case above), on both arms."""
    delta = np.array([0.28 * math.sin(0.1), 0.0, 0.28 * (1 - math.cos(0.1))])
    desired = np.zeros(6)
    desired[2] = -0.1
    for speed, expected in ((0.0, np.concatenate([400.0 * delta[0] * np.array([-0.56, 0.0, -0.28]), np.zeros(3)])),
                            (0.3, np.array([0.56 * 24.0, 0.0, 0.28 * 24.0] * 2))):
        controller, context = _soft_arm_controller(shmoobot, 0.005, base_v=(speed, 0, 0, 0, 0))
        controller.get_desired_arm_positions_input_port().FixValue(context, desired)
        controller.get_contact_force_input_port().FixValue(context, np.zeros(6))
        np.testing.assert_allclose(controller.get_arm_torque_output_port().Eval(context), expected, atol=1e-9)


# --- PushDisturbance ------------------------------------------------------------------------------

def test_push_disturbance(shmoobot):
    plant, instance, _ = shmoobot
    pushes = [SimpleNamespace(start=1.0, duration=0.2, magnitude=40.0, direction_deg=90.0, height=0.7),
              SimpleNamespace(start=1.1, duration=0.5, magnitude=10.0, direction_deg=0.0, height=0.5)]
    push = PushDisturbance(plant, instance, pushes)
    assert push.num_input_ports() == 0
    assert push.get_output_port().get_name() == "spatial_forces"
    context = push.CreateDefaultContext()
    context.SetTime(0.5)
    assert push.get_output_port().Eval(context) == []
    context.SetTime(1.05)
    (force,) = push.get_output_port().Eval(context)
    assert force.body_index == plant.GetBodyByName("body", instance).index()
    np.testing.assert_allclose(force.F_Bq_W.translational(), [0, 40, 0], atol=1e-12)
    np.testing.assert_allclose(force.F_Bq_W.rotational(), [0, 0, 0])
    np.testing.assert_allclose(force.p_BoBq_B, [0, 0, 0.7])
    context.SetTime(1.15)
    assert len(push.get_output_port().Eval(context)) == 2
    np.testing.assert_allclose(push.force_at(1.15), [10, 40, 0], atol=1e-12)
    context.SetTime(1.2)  # the first push has ended (half-open interval)
    assert len(push.get_output_port().Eval(context)) == 1
