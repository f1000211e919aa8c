"""The controller on the robot's computer: the controller diagram with the plant replaced by the LCM
interface, driven by the robot's state messages (`wallbounce hardware wallbounce/diagrams/hardware.yaml`).

    state message ──► MessageFilter ──► RobotStateDecoder ──► controller (build_controller) ──►
      (LCM, raw)      (loop: reject,     (state_message →      command (control.command)
                       count, log)        plant_state)               │
                                                                     ▼
      command message ◄── loop publishes ◄── CommandEncoder ◄── CommandLimiter (torque and rate limits)
         (LCM)                               (command_t)

Drake's LcmDrivenLoop is not bound in Python, so `MessageDrivenLoop` is its equivalent: wait (with a
timeout) for a state message, advance the diagram to the message's time, set the message as the
diagram's input, publish the command, then hand the MPCs' ticks over and latch it. It receives and publishes through one
`LcmConnection` (the `lcm` module, whose subscription queues can be made to keep every message;
DrakeLcm's keep one, so a busy loop would step on a stale state). The controller sees each state
held until the next one, as a zero-order hold would give it; the MPCs' clocks (15 and 200 Hz) and
the plan age guard's tick at their rates in between, while the state-to-command chain (estimator,
guard, follower, body and arm controllers, limiter, encoder) is evaluated once per state: the body
controller's integrators advance with each published command (its `per_command` clock) by the
robot time since the previous one. A watchdog publishes SAFE commands while no state arrives.

A controller slower than real time (the bi-level MPC today) would fall further behind with each
message if it ran every tick between the messages it steps on; when the newest state is more than
`max_catch_up` ahead of the diagram, the loop jumps the diagram's clock to it instead (the ticks it
could not afford are skipped and counted). Lockstep never lags (scripts/bench_lcm.py measures both).
"""

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, DiagramBuilder, InputPort, LeafSystem, OutputPort

from wallbounce.hardware.config import HardwareConfig, controller_scenario
from wallbounce.hardware.messages import (
    ARM_TORQUE,
    BALL_TORQUE,
    COMMAND_SIZE,
    MODES,
    YAW_TORQUE,
    StateCodec,
    command_message,
)
from wallbounce.hardware.plausibility import StatePlausibility
from wallbounce.lcmtypes import command_t, robot_state_t
from wallbounce.model.robot import RobotIndices, add_shmoobot
from wallbounce.sim.builder import build_controller, scene_of, set_initial_state
from wallbounce.sim.scenario import Scenario


class RobotStateDecoder(LeafSystem):
    """A robot_state_t (already checked by the loop's MessageFilter) as the plant state vector.

    Input port: state_message (abstract robot_state_t). Output port: plant_state (nq + nv): the
    shmoobot's positions then velocities in the plant's order (StateCodec), for the estimator.
    Unconnected input: the plant's default state.
    """

    def __init__(self, plant, instance):
        super().__init__()
        self.codec = StateCodec(plant, instance)
        self._default = plant.GetPositionsAndVelocities(plant.CreateDefaultContext())
        self._message = self.DeclareAbstractInputPort("state_message", AbstractValue.Make(robot_state_t()))
        # A function of the message only: not recomputed at each of the controller's clock ticks between
        # two messages (five a state at 200 Hz).
        self.DeclareVectorOutputPort("plant_state", self.codec.size, self._calc_plant_state,
                                     {self.input_port_ticket(self._message.get_index())})

    def get_state_message_input_port(self) -> InputPort:
        """The `state_message` input port: the latest accepted robot_state_t (abstract)."""
        return self.GetInputPort("state_message")

    def get_plant_state_output_port(self) -> OutputPort:
        """The `plant_state` output port: the plant state [q; v] it describes."""
        return self.GetOutputPort("plant_state")

    def _calc_plant_state(self, context, output: BasicVector):
        if not self._message.HasValue(context):
            output.SetFromVector(self._default)
            return
        output.SetFromVector(self.codec.plant_state(self._message.Eval(context)))


class CommandLimiter(LeafSystem):
    """Torque and torque-rate limits on every command.

    Input port: torque (COMMAND_SIZE, N m). Output port: limited_torque (COMMAND_SIZE, N m): the input
    clamped to +-max_torque, then to within max_torque_rate * (t - t_published) of the last published
    command. Discrete state (COMMAND_SIZE + 2): [last published command, its time (s), 1 if there is
    one]; a forced discrete update latches the current output as published (the loop does it on each
    publication); `forget` clears it (a new session). A non-finite input gives zero torque.
    """

    def __init__(self, max_torque: np.ndarray, max_torque_rate: np.ndarray):
        super().__init__()
        self._max = np.asarray(max_torque, float)
        self._rate = np.asarray(max_torque_rate, float)
        self._torque = self.DeclareVectorInputPort("torque", COMMAND_SIZE)
        self._last = self.DeclareDiscreteState(COMMAND_SIZE + 2)
        self._output = self.DeclareVectorOutputPort("limited_torque", COMMAND_SIZE, self._calc_limited,
                                                    {self.all_sources_ticket()})
        self.DeclareForcedDiscreteUpdateEvent(self._latch)

    def get_torque_input_port(self) -> InputPort:
        """The `torque` input port: the controller's command (control.command layout, N m)."""
        return self.GetInputPort("torque")

    def get_limited_torque_output_port(self) -> OutputPort:
        """The `limited_torque` output port: the command within the torque and torque-rate limits (N m)."""
        return self.GetOutputPort("limited_torque")

    def _limited(self, context) -> np.ndarray:
        torque = self._torque.Eval(context)
        if not np.all(np.isfinite(torque)):
            return np.zeros(COMMAND_SIZE)
        out = np.clip(torque, -self._max, self._max)
        last = context.get_discrete_state(self._last).get_value()
        if last[-1] > 0:
            step = self._rate * max(0.0, context.get_time() - last[COMMAND_SIZE])
            out = np.clip(out, last[:COMMAND_SIZE] - step, last[:COMMAND_SIZE] + step)
        return out

    def _calc_limited(self, context, output: BasicVector):
        output.SetFromVector(self._limited(context))

    def _latch(self, context, discrete_state):
        out = self._output.Eval(context)  # the command just published: its cached value
        discrete_state.get_mutable_vector(self._last).SetFromVector([*out, context.get_time(), 1.0])

    def forget(self, context) -> None:
        context.get_mutable_discrete_state(self._last).SetFromVector(np.zeros(COMMAND_SIZE + 2))


class CommandEncoder(LeafSystem):
    """Torques and the state they answer, as a command_t.

    Input ports: torque (COMMAND_SIZE, N m); state_message (abstract robot_state_t: its utime is the
    command's state_utime). Output port: command (abstract command_t) in `mode` (command_t.MODE_*),
    its utime the wall clock at evaluation (µs, for latency logs only).
    """

    def __init__(self, mode: int):
        super().__init__()
        self._mode = int(mode)
        self._torque = self.DeclareVectorInputPort("torque", COMMAND_SIZE)
        self._message = self.DeclareAbstractInputPort("state_message", AbstractValue.Make(robot_state_t()))
        self.DeclareAbstractOutputPort("command", lambda: AbstractValue.Make(command_t()), self._calc_command)

    def get_torque_input_port(self) -> InputPort:
        """The `torque` input port: the limited command (N m)."""
        return self.GetInputPort("torque")

    def get_state_message_input_port(self) -> InputPort:
        """The `state_message` input port: the state it answers (abstract robot_state_t)."""
        return self.GetInputPort("state_message")

    def get_command_output_port(self) -> OutputPort:
        """The `command` output port: the command_t to publish (abstract)."""
        return self.GetOutputPort("command")

    def _calc_command(self, context, output):
        utime = self._message.Eval(context).utime if self._message.HasValue(context) else 0
        output.set_value(command_message(self._torque.Eval(context), self._mode, utime, time.time_ns() // 1000))


def model_torque_limits(plant, instance) -> np.ndarray:
    """The model's effort limits as COMMAND_SIZE torque limits (N m)."""
    idx = RobotIndices.from_plant(plant, instance)
    effort = np.array([plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices(instance)])
    limits = np.zeros(COMMAND_SIZE)
    # The ball actuators carry the drive torque as a force at the ball centre (MouseBallDrive).
    limits[BALL_TORQUE] = effort[idx.ball_actuators] * idx.ball_radius
    limits[YAW_TORQUE] = effort[idx.yaw_actuator]
    limits[ARM_TORQUE] = effort[idx.arm_actuators]
    return limits


@dataclasses.dataclass
class HardwareDiagram:
    """The hardware diagram and its parts. Exported input: state_message (abstract robot_state_t);
    exported output: command (abstract command_t)."""

    diagram: object
    controller: object  # builder.Controller
    decoder: RobotStateDecoder
    limiter: CommandLimiter
    encoder: CommandEncoder
    mode: int
    plausibility: StatePlausibility  # the check of each state message, for the robot's model
    start_state: np.ndarray  # the scenario's initial plant state [q; v]: the MPCs' warm-up state (loop)


def build_hardware_diagram(config: HardwareConfig, scenario: Scenario) -> HardwareDiagram:
    """The controller of `scenario` (build_controller on the controller's own model of the robot)
    between the state decoder and the limited command encoder; its MPCs on the wall clock with
    `config.real_time` (controller_scenario)."""
    scenario = controller_scenario(config, scenario)
    plant = MultibodyPlant(scenario.plant.time_step)
    instance = add_shmoobot(plant)
    plant.Finalize()
    builder = DiagramBuilder()
    decoder = builder.AddNamedSystem("state_decoder", RobotStateDecoder(plant, instance))
    # The robot's controller has no plant of the world: the scene is its only geometry.
    # Evaluated once per state message (MessageDrivenLoop.step): the integrators advance with each
    # published command, by the robot time since the last one, rather than at their own 1 kHz clock,
    # which would re-evaluate the whole state-to-command chain at each of its ticks.
    controller = build_controller(plant, instance, scenario, scene_of(scenario), per_command=True)
    builder.AddNamedSystem("controller", controller.diagram)
    max_torque = np.array(config.limits.max_torque) if config.limits.max_torque else model_torque_limits(plant, instance)
    limiter = builder.AddNamedSystem("command_limiter", CommandLimiter(max_torque, config.limits.max_torque_rate))
    mode = MODES[scenario.controller]
    encoder = builder.AddNamedSystem("command_encoder", CommandEncoder(mode))
    message = builder.ExportInput(decoder.GetInputPort("state_message"), "state_message")
    builder.ConnectInput(message, encoder.GetInputPort("state_message"))
    builder.Connect(decoder.GetOutputPort("plant_state"), controller.diagram.GetInputPort("plant_state"))
    builder.Connect(controller.diagram.GetOutputPort("command"), limiter.GetInputPort("torque"))
    builder.Connect(limiter.GetOutputPort("limited_torque"), encoder.GetInputPort("torque"))
    builder.ExportOutput(encoder.GetOutputPort("command"), "command")
    diagram = builder.Build()
    diagram.set_name("shmoobot_hardware")
    plant_context = plant.CreateDefaultContext()
    set_initial_state(plant, plant_context, instance, scenario)
    return HardwareDiagram(diagram, controller, decoder, limiter, encoder, mode,
                           StatePlausibility(config.plausibility, plant, instance),
                           plant.GetPositionsAndVelocities(plant_context))
