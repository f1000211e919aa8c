"""Scenario to Diagram: the simulated robot in its world, and the balance-only controller around it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    GeometrySet,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
    SceneGraph,
)
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer

from wallbounce.contact.geometry import Environment
from wallbounce.contact.scene import Scene, SceneBox, SceneGeometry, SceneShape
from wallbounce.contact.world_file import read_world_file
from wallbounce.control.arm_controller import ArmController
from wallbounce.control.body_controller import BodyController, standing_still
from wallbounce.control.cache import PlantKinematics
from wallbounce.control.command import ARM_TORQUE, BALL_TORQUE, YAW_TORQUE
from wallbounce.control.estimator import SrbStateEstimator
from wallbounce.control.offset_observer import ComOffsetObserver
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS, RobotIndices, add_shmoobot
from wallbounce.model.srb import SrbParameters
from wallbounce.sim.disturbance import PushDisturbance
from wallbounce.sim.drive import MouseBallDrive, add_drive
from wallbounce.sim.estimate_noise import StateNoise
from wallbounce.sim.scenario import Scenario


def scene_of(scenario: Scenario) -> Scene:
    """The scenario's walls, surfaces, world file's shapes (contact.world_file, read again here) and
    obstacles as the diagram's one Scene (contact.scene), to be built once per diagram and handed to
    everything that needs the world's geometry."""
    surfaces = tuple(SceneShape(s.name, s.contact_shape()) for s in scenario.surfaces)
    if scenario.world_file:
        surfaces += read_world_file(scenario.world_file)
    return Scene(walls=tuple(SceneBox(w.name, w.footprint()) for w in scenario.walls) + surfaces,
                 obstacles=tuple(SceneBox(o.name, o.footprint(), o.appear_time) for o in scenario.obstacles))


@dataclasses.dataclass
class World:
    """The plant with the robot and the scene's walls and obstacles, as added to a builder by `add_world`.

    `scene` is the geometry the plant's was registered from (and the controllers' SDF, `environment`,
    is derived from); `geometry` its GeometryIds: (collision, visual) per wall or obstacle name, for
    switching an obstacle on at its appear time, and the name of each collision geometry.
    """

    plant: MultibodyPlant
    scene_graph: SceneGraph
    instance: ModelInstanceIndex
    scene: Scene
    geometry: SceneGeometry

    @property
    def environment(self) -> Environment:
        """The controllers' SDF of the scene's walls."""
        return self.scene.environment

    @property
    def obstacle_geometries(self) -> dict[str, tuple]:
        """(collision, visual) GeometryIds of each obstacle, by name."""
        return {o.name: self.geometry.ids[o.name] for o in self.scene.obstacles}

    @property
    def environment_names(self) -> dict:
        """Collision GeometryId -> wall or obstacle name."""
        return self.geometry.names

    def robot_collision_geometries(self) -> list:
        """The GeometryIds of every collision geometry on the robot's bodies."""
        return [g for b in self.plant.GetBodyIndices(self.instance)
                for g in self.plant.GetCollisionGeometriesForBody(self.plant.get_body(b))]


def add_world(builder: DiagramBuilder, scenario: Scenario, scene: Scene | None = None) -> World:
    """Adds the plant (scenario.plant config), the shmoobot and `scene` (default: the scenario's,
    `scene_of`) with a visual floor; finalizes."""
    scene = scene_of(scenario) if scene is None else scene
    plant, scene_graph = AddMultibodyPlant(scenario.plant, builder)
    instance = add_shmoobot(plant)
    geometry = scene.register(plant)
    plant.Finalize()
    return World(plant, scene_graph, instance, scene, geometry)


def build_robot_plant(scenario: Scenario):
    """A diagram of just the world (for geometric checks): (plant, scene_graph, diagram, instance, names)."""
    builder = DiagramBuilder()
    world = add_world(builder, scenario)
    return world.plant, world.scene_graph, builder.Build(), world.instance, world.environment_names


def set_initial_state(plant: MultibodyPlant, plant_context: Context, instance: ModelInstanceIndex,
                      scenario: Scenario) -> None:
    """Writes the scenario's initial pose and velocity, arms at their nominal pose, into the plant context."""
    idx = RobotIndices.from_plant(plant, instance)
    initial = scenario.initial
    q = plant.GetPositions(plant_context).copy()
    v = np.zeros(plant.num_velocities())
    q[idx.base_q] = [*initial.position, math.radians(initial.yaw_deg),
                     *np.radians(initial.lean_deg)]
    q[idx.arm_q] = NOMINAL_ARM_POSITIONS
    v[idx.base_v[:3]] = [*initial.velocity, math.radians(initial.yaw_rate_deg)]
    plant.SetPositions(plant_context, q)
    plant.SetVelocities(plant_context, v)
    set_plant_error(plant, plant_context, instance, scenario.plant_error)


def set_plant_error(plant: MultibodyPlant, plant_context: Context, instance: ModelInstanceIndex,
                    error) -> None:
    """Gives the body of the plant in this context the scenario's mass and CoM error (`PlantError`).

    Only this context changes: every controller evaluates the plant in a default context of its own,
    so it keeps the model file's values, which is the model mismatch.
    """
    if error.body_mass_offset == 0.0 and not any(error.body_com_offset):
        return
    body = plant.GetBodyByName("body", instance)
    nominal = body.default_spatial_inertia()
    scale = 1.0 + error.body_mass_offset
    body.SetSpatialInertiaInBodyFrame(plant_context, SpatialInertia.MakeFromCentralInertia(
        nominal.get_mass() * scale, nominal.get_com() + np.asarray(error.body_com_offset),
        nominal.Shift(nominal.get_com()).CalcRotationalInertia() * scale))


@dataclasses.dataclass
class SimulationDiagram:
    """The built diagram and the named subsystems a caller (or a test) needs to reach.

    `controller` says which diagram it is: "balance" (desired values constant: stand at the goal) or
    "bilevel" (the paper's Fig. 4: planner, contact-implicit MPC, schedule extractor, hybrid MPC, plan
    follower); the MPC stack's systems are None in a balance diagram.
    """

    diagram: Diagram
    world: World
    estimator: SrbStateEstimator
    body_controller: BodyController
    arm_controller: ArmController
    drive: MouseBallDrive
    push: PushDisturbance
    desired_state: ConstantVectorSource | None
    visualizer: MeshcatVisualizer | None
    controller: str = "balance"
    planner: object = None
    contact_implicit_mpc: object = None
    schedule_extractor: object = None
    hybrid_mpc: object = None
    plan_age_guard: object = None
    plan_follower: object = None
    observer: ComOffsetObserver | None = None


@dataclasses.dataclass
class Controller:
    """The controller Diagram of `build_controller` and the systems inside it, by role."""

    diagram: Diagram
    estimator: SrbStateEstimator
    body_controller: BodyController
    arm_controller: ArmController
    desired_state: ConstantVectorSource | None
    stack: dict
    observer: ComOffsetObserver


def build_controller(plant: MultibodyPlant, instance: ModelInstanceIndex, scenario: Scenario,
                     scene: Scene | None = None, per_command: bool = False) -> Controller:
    """The shmoobot's whole controller as one Diagram, for this plant or any plant holding the model
    (the plant is the controller's model of the robot: it needs none of the world's geometry).

    Input port: plant_state (nq + nv). Output ports: command (COMMAND_SIZE, control.command: ball
    drive torque about world x, y, yaw torque, arm torques, N m: what the robot takes; a simulated
    plant takes it through a MouseBallDrive beside it, `sim.drive.add_drive`), x (16: the MPC state).
    `scenario.controller` picks the desired values: "balance" stands at the goal; "bilevel" adds the
    MPC stack (`add_bilevel_controller`; "contact_implicit": the same without the hybrid MPC),
    planning against `scene` (default: the scenario's, `scene_of`); in every configuration the arm
    controller keeps the hands out of the scene's obstacles (ArmController's `obstacles`). `per_command`: the body
    controller's integrators advance at each forced discrete update by the time since the last one
    (BodyController's `per_command` clock: a driver evaluating the command once per state, as the
    hardware loop does) instead of every `update_period`, and so does the ComOffsetObserver's estimate of
    the CoM error, which the body controller balances with and whose `corrected_x` the MPC stack
    reads (offset-free holding under a CoM error; the exported `x` is the estimator's). In a user's
    diagram:

        controller = builder.AddSystem(build_controller(plant, instance, scenario).diagram)
        builder.Connect(plant.get_state_output_port(), controller.GetInputPort("plant_state"))
        add_drive(builder, plant, instance, controller.GetOutputPort("command"))
    """
    builder = DiagramBuilder()
    # One plant context for the three that read the plant: each step's kinematics are computed once.
    kinematics = PlantKinematics(plant)
    estimator = builder.AddNamedSystem("estimator", SrbStateEstimator(plant, instance, kinematics))
    body = builder.AddNamedSystem("body_controller", BodyController(plant, instance, scenario.body_controller,
                                                                     kinematics, per_command))
    scene = scene_of(scenario) if scene is None else scene
    observer = builder.AddNamedSystem("com_offset_observer", ComOffsetObserver(
        SrbParameters.from_plant(plant, instance), scenario.observer, per_command, scene))
    builder.Connect(estimator.get_x_output_port(), observer.get_x_input_port())
    builder.Connect(estimator.get_end_effector_positions_output_port(),
                    observer.get_end_effector_positions_input_port())
    builder.Connect(observer.get_com_offset_output_port(), body.get_com_offset_input_port())
    # The walls' soft touch-downs and the obstacle keep-out under both MPC controllers, with and without
    # arm contacts: the same arms either way (a fair comparison), and a hand that a shove or a swerve
    # carries into a wall it was never planned to touch is braked as a planned touch-down is. The
    # balance controller (paper VII-A, no plan) keeps eq. 24 as written.
    arms = builder.AddNamedSystem("arm_controller", ArmController(
        plant, instance, scenario.arm_controller, kinematics,
        scene.environment if scenario.controller != "balance" else None, per_command,
        obstacles=scene.environment))
    sizes = [BALL_TORQUE.stop - BALL_TORQUE.start, YAW_TORQUE.stop - YAW_TORQUE.start,
             ARM_TORQUE.stop - ARM_TORQUE.start]
    command = builder.AddNamedSystem("command", Multiplexer(sizes))  # the control.command layout
    plant_state = builder.ExportInput(estimator.GetInputPort("plant_state"), "plant_state")
    for system in (body, arms):
        builder.ConnectInput(plant_state, system.GetInputPort("plant_state"))
    builder.Connect(body.get_ball_torque_output_port(), command.get_input_port(0))
    builder.Connect(body.get_yaw_torque_output_port(), command.get_input_port(1))
    builder.Connect(arms.get_arm_torque_output_port(), command.get_input_port(2))
    builder.ExportOutput(command.get_output_port(), "command")
    builder.ExportOutput(estimator.GetOutputPort("x"), "x")
    desired, stack = None, {}
    if scenario.controller == "balance":
        desired = builder.AddNamedSystem("desired_body_state", ConstantVectorSource(
            standing_still(scenario.goal_position(), math.radians(scenario.goal.yaw_deg))))
        builder.Connect(desired.get_output_port(), body.GetInputPort("desired_state"))
    else:
        stack = add_bilevel_controller(builder, plant, instance, scenario, observer.get_corrected_x_output_port(),
                                       body, arms, scene)
    diagram = builder.Build()
    diagram.set_name("shmoobot_controller")
    return Controller(diagram, estimator, body, arms, desired, stack, observer)


def build_simulation_diagram(scenario: Scenario, meshcat: Meshcat | None = None) -> SimulationDiagram:
    """The scenario's diagram: the world (plant, walls, obstacles: one Scene for the plant and the
    controller), the drive beside the plant, pushes, and the controller of `build_controller` (its
    desired values from `scenario.controller`). Meshcat drawing when given.
    Exported outputs: `plant_state`, `x` (MPC state).
    """
    builder = DiagramBuilder()
    world = add_world(builder, scenario)
    plant, instance = world.plant, world.instance
    controller = build_controller(plant, instance, scenario, world.scene)
    builder.AddNamedSystem("controller", controller.diagram)
    drive = add_drive(builder, plant, instance, controller.diagram.GetOutputPort("command"))
    push = builder.AddNamedSystem("push_disturbance", PushDisturbance(plant, instance, scenario.pushes))
    state = plant.get_state_output_port()
    builder.Connect(add_estimate_noise(builder, plant, state, scenario.estimate_noise),
                    controller.diagram.GetInputPort("plant_state"))
    builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    builder.ExportOutput(state, "plant_state")
    builder.ExportOutput(controller.diagram.GetOutputPort("x"), "x")

    visualizer = None
    if meshcat is not None:
        period = 1.0 / scenario.visualization.publish_rate
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, world.scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=period, role=Role.kIllustration))
        ContactVisualizer.AddToBuilder(
            builder, plant, meshcat,
            ContactVisualizerParams(publish_period=period, newtons_per_meter=100.0))
    diagram = builder.Build()
    diagram.set_name(f"wallbounce_{scenario.name}")
    return SimulationDiagram(diagram, world, controller.estimator, controller.body_controller,
                          controller.arm_controller, drive, push, controller.desired_state,
                          visualizer, scenario.controller, **controller.stack, observer=controller.observer)


def add_estimate_noise(builder: DiagramBuilder, plant: MultibodyPlant, state, noise):
    """The port the controller reads the plant state from: `state` itself, or with the scenario's
    `EstimateNoise` through a StateNoise system when it has any."""
    if noise.position_std == 0.0 and noise.velocity_std == 0.0:
        return state
    system = builder.AddNamedSystem("estimate_noise", StateNoise(
        plant.num_positions(), plant.num_velocities(), noise.position_std, noise.velocity_std,
        noise.period, noise.seed))
    builder.Connect(state, system.GetInputPort("state"))
    return system.GetOutputPort("noisy_state")


def add_bilevel_controller(builder: DiagramBuilder, plant: MultibodyPlant, instance: ModelInstanceIndex, scenario: Scenario,
                           x, body, arms, scene: Scene) -> dict:
    """The paper's Fig. 4 between the state `x` (an output port of the MPC state: the
    ComOffsetObserver's `corrected_x`) and the low-level controllers: ReferencePlanner ->
    ContactImplicitMpc (15 Hz) -> ContactScheduleExtractor -> HybridMpc (200 Hz) -> PlanFollower, each
    MPC's plan delayed by its measured solve time or the scenario's fixed latency (PlanLatency), each MPC
    solving in a worker process of its own with a fixed latency (`scenario.latency.worker_processes`);
    with `scenario.latency.real_time` each MPC solves asynchronously on the wall clock (AsyncExecutor)
    and its plans go on as they arrive, without PlanLatency. A PlanAgeGuard before the PlanFollower
    bounds the plans' ages (`latency.max_plan_age`, `max_draft_age`). With `scenario.controller` set to
    "contact_implicit" the contact-implicit MPC's plan drives the PlanFollower itself (no extractor, no
    hybrid MPC): the paper's VII-B comparison. The MPCs' model comes from the plant, their SDF from the
    scene (`scene.environment`: the walls to push on, the obstacles to keep clear of from their appear
    times; with `arm_contacts` off, ball drive only, `scene.drive_environment`: nothing to push on), the
    planner's footprints from the scene's walls and obstacles. Returns the added systems by role (None for those
    left out)."""
    from wallbounce.control.plan_age import PlanAgeGuard
    from wallbounce.control.plan_follower import PlanFollower, impedance_lead_time
    from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc
    from wallbounce.mpc.executors import AsyncExecutor, InlineExecutor, WorkerExecutor
    from wallbounce.mpc.hybrid_mpc import HybridMpc
    from wallbounce.mpc.latency import PlanLatency, latency_poll_period
    from wallbounce.mpc.reference_planner import ReferencePlanner
    from wallbounce.mpc.schedule import ContactScheduleExtractor

    def fixed(latency):
        return None if latency < 0 else latency

    real_time = scenario.latency.real_time
    hybrid_period = 1.0 / scenario.hybrid_mpc.rate

    def executor(latency, poll_period=None):
        if real_time:
            return AsyncExecutor(poll_period, scenario.latency.worker_niceness)
        # A worker only with a fixed latency: a measured one is the solve time, known once solved.
        return WorkerExecutor() if scenario.latency.worker_processes and latency >= 0 else InlineExecutor()

    def delayed(name, mpc, plan_port, mpc_params, latency):
        """The MPC's plan as the controller sees it: through a PlanLatency; in real time, as it arrives."""
        if real_time:
            return mpc.GetOutputPort(plan_port)
        delay = builder.AddNamedSystem(name, PlanLatency(latency_poll_period(1.0 / mpc_params.rate, latency),
                                                         fixed_latency=fixed(latency)))
        builder.Connect(mpc.GetOutputPort(plan_port), delay.GetInputPort("plan"))
        builder.Connect(mpc.GetOutputPort("statistics"), delay.GetInputPort("statistics"))
        return delay.GetOutputPort("delayed_plan")

    model = SrbParameters.from_plant(plant, instance)
    environment = scene.environment if scenario.arm_contacts else scene.drive_environment
    planner = builder.AddNamedSystem("reference_planner", ReferencePlanner(
        model, scenario.goal_position(), math.radians(scenario.goal.yaw_deg),
        walls=scene.wall_footprints(), obstacles=scene.timed_obstacles(), params=scenario.planner))
    ci = builder.AddNamedSystem("contact_implicit_mpc", ContactImplicitMpc(
        model, environment, scenario.contact, scenario.contact_implicit_mpc,
        # On the wall clock its drafts are taken at the hybrid MPC's rate, which reads them at its ticks;
        # the hybrid MPC's own plans are taken at its ticks.
        executor=executor(scenario.latency.contact_implicit, poll_period=hybrid_period)))
    draft = delayed("draft_latency", ci, "draft_plan", scenario.contact_implicit_mpc, scenario.latency.contact_implicit)
    follower = builder.AddNamedSystem("plan_follower", PlanFollower(
        model, arm_lead_time=impedance_lead_time(scenario.arm_controller)))
    for system in (planner, ci, follower):
        builder.Connect(x, system.GetInputPort("x"))
    builder.Connect(planner.GetOutputPort("reference"), ci.GetInputPort("reference"))
    extractor = hybrid = None
    ages = scenario.latency
    if scenario.controller == "contact_implicit":
        guard = builder.AddNamedSystem("plan_age_guard", PlanAgeGuard(ages.max_draft_age, ages.max_draft_age,
                                                                         hybrid_period))
        builder.Connect(draft, guard.get_plan_input_port())
    else:
        extractor = builder.AddNamedSystem("schedule_extractor", ContactScheduleExtractor(scenario.schedule))
        hybrid = builder.AddNamedSystem("hybrid_mpc", HybridMpc(
            model, environment, scenario.contact, scenario.hybrid_mpc,
            executor=executor(scenario.latency.hybrid)))
        builder.Connect(x, hybrid.GetInputPort("x"))
        builder.Connect(planner.GetOutputPort("reference"), hybrid.GetInputPort("reference"))
        builder.Connect(draft, extractor.GetInputPort("draft_plan"))
        builder.Connect(draft, hybrid.GetInputPort("draft_plan"))
        builder.Connect(extractor.GetOutputPort("contact_schedule"), hybrid.GetInputPort("contact_schedule"))
        guard = builder.AddNamedSystem("plan_age_guard", PlanAgeGuard(ages.max_plan_age, ages.max_draft_age,
                                                                         hybrid_period))
        builder.Connect(delayed("plan_latency", hybrid, "plan", scenario.hybrid_mpc, scenario.latency.hybrid),
                        guard.get_plan_input_port())
        builder.Connect(draft, guard.get_draft_plan_input_port())
    builder.Connect(guard.get_plan_output_port(), follower.GetInputPort("plan"))
    builder.Connect(follower.GetOutputPort("desired_state"), body.GetInputPort("desired_state"))
    builder.Connect(follower.GetOutputPort("desired_arm_positions"), arms.GetInputPort("desired_arm_positions"))
    builder.Connect(follower.GetOutputPort("contact_force"), arms.GetInputPort("contact_force"))
    builder.Connect(follower.GetOutputPort("drive_force"), body.GetInputPort("drive_force"))
    return {"planner": planner, "contact_implicit_mpc": ci, "schedule_extractor": extractor,
            "hybrid_mpc": hybrid, "plan_age_guard": guard, "plan_follower": follower}


def hide_obstacles_until_they_appear(world: World, root_context: Context) -> dict[str, object]:
    """Filters every not-yet-present obstacle out of contact in this context; returns the filter ids.

    The caller removes an obstacle's filter (`reveal_obstacle`) when the simulation reaches its
    appear time.
    """
    scene_graph = world.scene_graph
    sg_context = scene_graph.GetMyMutableContextFromRoot(root_context)
    manager = scene_graph.collision_filter_manager(sg_context)
    robot = GeometrySet(world.robot_collision_geometries())
    filters = {}
    for obstacle in world.scene.obstacles:
        if obstacle.appear_time > 0:
            collision, _ = world.obstacle_geometries[obstacle.name]
            filters[obstacle.name] = manager.ApplyTransient(
                CollisionFilterDeclaration().ExcludeBetween(GeometrySet(collision), robot))
    return filters


def reveal_obstacle(world: World, root_context: Context, filter_id) -> None:
    """Lets an obstacle hidden by `hide_obstacles_until_they_appear` take part in contact from now on."""
    sg_context = world.scene_graph.GetMyMutableContextFromRoot(root_context)
    world.scene_graph.collision_filter_manager(sg_context).RemoveDeclaration(filter_id)
