"""The balance-only diagram in closed loop against the MultibodyPlant."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from wallbounce.control.command import COMMAND_SIZE
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS, RobotIndices
from wallbounce.sim.builder import build_controller
from wallbounce.sim.drive import MouseBallDrive
from wallbounce.sim.scenario import parse_scenario
from wallbounce.sim.simulation import ScenarioRun, lean_angle


def _simulate(text, until=None, setup=None, sample=0.01):
    """Runs the balance diagram of a scenario; returns times, base coordinates (n, 5) and the run."""
    run = ScenarioRun(parse_scenario(text))
    if setup:
        setup(run)
    run.simulator.Initialize()
    times = np.arange(sample, (until or run.scenario.duration) + 1e-9, sample)
    base = []
    for t in times:
        run.simulator.AdvanceTo(t)
        base.append(run.plant.GetPositions(run.plant_context, run.instance)[:5].copy())
    return times, np.array(base), run


def test_recovers_from_a_three_degree_lean_and_holds_position():
    times, base, _ = _simulate("{duration: 12.0, initial: {lean_deg: [3.0, 0.0]}}")
    lean = np.array([lean_angle(p, r) for p, r in base[:, 3:5]])
    assert lean.max() < math.radians(6.0)
    held = times >= 2.0  # recovery takes the ball ~10 cm out and back; from then on it holds
    assert times[held][-1] - times[held][0] >= 9.99
    drift = np.linalg.norm(base[held, :2], axis=1)
    assert drift.max() < 0.05, f"drifted {drift.max():.3f} m"


def test_sideways_lean_recovers_too():
    times, base, _ = _simulate("{duration: 6.0, initial: {lean_deg: [0.0, -3.0], yaw_deg: 40}}")
    held = times >= 2.0
    assert np.linalg.norm(base[held, :2], axis=1).max() < 0.05


def test_absorbs_a_forty_newton_shove():
    times, base, run = _simulate(
        "{duration: 5.0, pushes: [{start: 0.5, duration: 0.2, magnitude: 40.0, direction_deg: 30.0}]}")
    lean = np.array([lean_angle(p, r) for p, r in base[:, 3:5]])
    assert lean.max() < math.radians(20.0)
    excursion = np.linalg.norm(base[:, :2], axis=1)
    assert excursion.max() > 0.1  # the shove did move it
    assert excursion[-1] < 0.05  # and it came back
    # The shove pushed in its direction, 30 degrees from +x.
    peak = base[np.argmax(excursion), :2]
    assert math.degrees(math.atan2(peak[1], peak[0])) == pytest.approx(30.0, abs=10.0)


def test_yaw_follows_a_ninety_degree_turn():
    times, base, _ = _simulate("{duration: 6.0, goal: {yaw_deg: 90.0}}")
    yaw = np.degrees(base[:, 2])
    assert yaw[times >= 3.0].min() > 85.0 and yaw[times >= 3.0].max() < 95.0
    assert abs(yaw[-1] - 90.0) < 2.0
    assert np.linalg.norm(base[:, :2], axis=1).max() < 0.05  # turning on the spot


def test_hand_pressed_against_a_wall():
    """Reaching forward into a wall 0.45 m ahead: the plant reports a hand-wall contact force, and the
    controllers' SDF is zero at the contact point."""
    text = """
    duration: 1.5
    walls: [{name: wall, start: [0.45, -1.0], end: [0.45, 1.0], thickness: 0.1}]
    """
    reach = NOMINAL_ARM_POSITIONS.copy()
    reach[0] = -1.5  # left shoulder pitch: the arm forward at shoulder height, hand past the wall face

    def press(run):
        arms = run.system.arm_controller
        arms.GetInputPort("desired_arm_positions").FixValue(
            arms.GetMyMutableContextFromRoot(run.context), reach)

    _, base, run = _simulate(text, setup=press)
    results = run.plant.get_contact_results_output_port().Eval(run.plant_context)
    inspector = run.system.world.scene_graph.model_inspector()
    hand_contacts = []
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        names = {inspector.GetName(info.point_pair().id_A), inspector.GetName(info.point_pair().id_B)}
        if "shmoobot::left_end_effector_collision" in names:
            hand_contacts.append(info)
    assert len(hand_contacts) == 1
    info = hand_contacts[0]
    assert np.linalg.norm(info.contact_force()) > 2.0
    environment = run.system.world.environment
    assert abs(environment.signed_distance(info.contact_point())) < 1e-3
    _, normal, _ = environment.contact_frame(info.contact_point())
    np.testing.assert_allclose(normal, [-1, 0, 0], atol=1e-9)
    assert max(lean_angle(p, r) for p, r in base[:, 3:5]) < math.radians(20.0)


def test_nan_state_never_reaches_an_actuator(shmoobot):
    """The controller chain of the balance diagram fed a plant state with a NaN: every actuator-bound
    output is zero, never NaN, and the estimator refuses to estimate."""
    plant, instance, indices = shmoobot
    builder = DiagramBuilder()
    state = np.zeros(indices.nq + indices.nv)
    state[indices.arm_q] = NOMINAL_ARM_POSITIONS
    state[indices.base_q[3]] = 0.1  # leaning: a finite state would command torque
    state[indices.nq + indices.base_v[0]] = np.nan
    source = builder.AddSystem(ConstantVectorSource(state))
    controller = build_controller(plant, instance, parse_scenario("{duration: 1.0}"))
    builder.AddSystem(controller.diagram)
    estimator, body, arms = controller.estimator, controller.body_controller, controller.arm_controller
    drive = builder.AddSystem(MouseBallDrive(plant, instance))
    builder.Connect(source.get_output_port(), controller.diagram.GetInputPort("plant_state"))
    builder.Connect(source.get_output_port(), drive.get_plant_state_input_port())
    builder.Connect(controller.diagram.GetOutputPort("command"), drive.get_command_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()

    def evaluate(system, port):
        return system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))

    np.testing.assert_array_equal(evaluate(body, "yaw_torque"), [0.0])
    np.testing.assert_array_equal(evaluate(arms, "arm_torque"), np.zeros(6))
    np.testing.assert_array_equal(evaluate(controller.diagram, "command"), np.zeros(COMMAND_SIZE))
    np.testing.assert_array_equal(evaluate(drive, "actuation"), np.zeros(plant.num_actuators()))
    np.testing.assert_array_equal(evaluate(drive, "generalized_force"), np.zeros(indices.nv))
    assert body.guard.count >= 1 and arms.guard.count == 1 and drive.guard.count >= 1
    with pytest.raises(RuntimeError, match="non-finite"):
        evaluate(estimator, "x")
    # The integrators' periodic updates leave them untouched.
    body_context = body.GetMyContextFromRoot(context)
    Simulator(diagram, context).AdvanceTo(2.5 * body.params.update_period)
    np.testing.assert_array_equal(body_context.get_discrete_state_vector().get_value(), np.zeros(3))
    # So do the CoM-offset observer's (the estimator refuses the state: the observer learns nothing).
    observer = controller.observer
    np.testing.assert_array_equal(
        observer.GetMyContextFromRoot(context).get_discrete_state_vector().get_value(), np.zeros(6))
    assert observer.guard.count >= 1


def test_simulator_directly_on_the_diagram():
    """The diagram is an ordinary Drake Diagram: a plain Simulator runs it from its default context."""
    run = ScenarioRun(parse_scenario("{duration: 0.5}"))
    simulator = Simulator(run.system.diagram)
    simulator.AdvanceTo(0.2)
    assert simulator.get_context().get_time() == pytest.approx(0.2)


@pytest.mark.parametrize("appear_time, touches", [(0.3, True), (50.0, False)])
def test_obstacle_takes_part_in_contact_only_after_it_appears(appear_time, touches):
    """A shove towards a box whose near face is 0.45 m ahead of the ball centre: the hands reach it
    only if the box has appeared by then."""
    text = f"""
    duration: 1.5
    obstacles: [{{name: box, center: [0.65, 0.0], size: [0.4, 1.0, 1.2], appear_time: {appear_time}}}]
    pushes: [{{start: 0.4, duration: 0.2, magnitude: 40.0, direction_deg: 0.0}}]
    """
    run = ScenarioRun(parse_scenario(text))
    summary = run.run()
    if touches:
        assert summary.max_contact_force > 1.0 and "box" in summary.max_contact_force_pair
    else:
        assert summary.max_contact_force == 0.0


def test_a_fallen_robot_stops_the_run_cleanly():
    """A robot tipped past recovery: the run stops once it lies down, and says so, instead of
    integrating into the body's pitch singularity."""
    run = ScenarioRun(parse_scenario(
        "{duration: 5.0, pushes: [{start: 0.2, duration: 0.5, magnitude: 400.0, direction_deg: 0.0}]}"))
    summary = run.run()
    assert summary.fell and summary.stopped_at is not None and summary.stopped_at < 5.0
    assert summary.max_lean_deg > 60.0


def test_controller_diagram_drives_a_users_own_plant():
    """build_controller's Diagram on a plant the user built, the drive beside it (`add_drive`, the
    README's wiring): it balances the robot from a 3 degree lean."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    from wallbounce.model.robot import add_shmoobot
    from wallbounce.sim.drive import add_drive

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.001)
    instance = add_shmoobot(plant)
    plant.Finalize()
    controller = builder.AddSystem(build_controller(plant, instance, parse_scenario("{duration: 2.0}")).diagram)
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("plant_state"))
    add_drive(builder, plant, instance, controller.GetOutputPort("command"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    idx = RobotIndices.from_plant(plant, instance)
    q = plant.GetPositions(context).copy()
    q[idx.base_q[3]] = math.radians(3.0)  # pitch
    q[idx.arm_q] = NOMINAL_ARM_POSITIONS
    plant.SetPositions(context, q)
    simulator.AdvanceTo(2.0)
    q = plant.GetPositions(context)
    assert abs(q[idx.base_q[3]]) < math.radians(3.0) and np.hypot(*q[idx.base_q[:2]]) < 0.15
    assert controller.GetOutputPort("x").size() == 16


def _leaning_state(indices, yaw=0.4, pitch=0.05, roll=-0.03):
    state = np.zeros(indices.nq + indices.nv)
    state[indices.base_q] = [0.1, -0.2, yaw, pitch, roll]
    state[indices.arm_q] = NOMINAL_ARM_POSITIONS + 0.1
    state[indices.nq + indices.base_v[0]] = 0.3
    return state


def test_controller_exports_one_command_in_the_command_layout(shmoobot):
    """build_controller's outputs are the command (control.command) and x; the command is the body
    controller's ball and yaw torques and the arm controller's torques, in that order."""
    from wallbounce.control.command import ARM_TORQUE, BALL_TORQUE, YAW_TORQUE

    plant, instance, indices = shmoobot
    controller = build_controller(plant, instance, parse_scenario("{duration: 1.0}"))
    diagram = controller.diagram
    assert [diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())] == ["plant_state"]
    outputs = {diagram.get_output_port(i).get_name(): diagram.get_output_port(i).size()
               for i in range(diagram.num_output_ports())}
    assert outputs == {"command": COMMAND_SIZE, "x": 16}
    context = diagram.CreateDefaultContext()
    diagram.GetInputPort("plant_state").FixValue(context, _leaning_state(indices))
    command = diagram.GetOutputPort("command").Eval(context)

    def evaluate(system, port):
        return system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(context))

    body, arms = controller.body_controller, controller.arm_controller
    np.testing.assert_array_equal(command[BALL_TORQUE], evaluate(body, "ball_torque"))
    np.testing.assert_array_equal(command[YAW_TORQUE], evaluate(body, "yaw_torque"))
    np.testing.assert_array_equal(command[ARM_TORQUE], evaluate(arms, "arm_torque"))
    assert np.all(command[BALL_TORQUE] != 0.0) and np.all(command[ARM_TORQUE] != 0.0)


def test_the_drive_beside_the_plant_gives_it_the_commanded_inputs():
    """In the simulation diagram the plant's actuation is the command's ball torque tau as forces
    (tau_y, -tau_x) / r on the ball actuators, its yaw and arm torques at theirs; its applied
    generalized force is the reaction -J_w^T (tau, 0) of the plant's own body Jacobian."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from wallbounce.control.command import ARM_TORQUE, BALL_TORQUE, YAW_TORQUE
    from wallbounce.sim.builder import build_simulation_diagram

    system = build_simulation_diagram(parse_scenario("{duration: 1.0}"))
    plant, instance = system.world.plant, system.world.instance
    indices = RobotIndices.from_plant(plant, instance)
    context = system.diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    state = _leaning_state(indices)
    plant.SetPositionsAndVelocities(plant_context, state)
    controller = system.diagram.GetSubsystemByName("controller")
    command = controller.GetOutputPort("command").Eval(controller.GetMyContextFromRoot(context))
    tau = command[BALL_TORQUE]
    expected = np.zeros(plant.num_actuators())
    expected[indices.ball_actuators] = np.array([tau[1], -tau[0]]) / indices.ball_radius
    expected[indices.yaw_actuator] = command[YAW_TORQUE][0]
    expected[indices.arm_actuators] = command[ARM_TORQUE]
    np.testing.assert_allclose(plant.get_actuation_input_port().Eval(plant_context), expected, rtol=1e-15)
    body, world = plant.GetBodyByName("body", instance).body_frame(), plant.world_frame()
    J_w = plant.CalcJacobianAngularVelocity(plant_context, JacobianWrtVariable.kV, body, world, world)
    np.testing.assert_allclose(plant.get_applied_generalized_force_input_port().Eval(plant_context),
                               -J_w.T @ np.append(tau, 0.0), rtol=1e-12, atol=1e-12)
    assert np.all(tau != 0.0)
