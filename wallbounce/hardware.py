"""The controller on the robot's computer: the controller diagram with the plant replaced by the LCM
interface, driven by the robot's state messages (`wallbounce hardware diagrams/hardware.yaml`).

    state message ──► MessageFilter ──► RobotStateDecoder ──► controller (build_controller) ──►
      (LCM, raw)      (loop: reject,     (state_message →      ball_torque, actuation
                       count, log)        plant_state)               │
                                                                     ▼
      command message ◄── loop publishes ◄── CommandEncoder ◄── CommandLimiter (torque and rate limits)
         (LCM)                               (command_t)

Drake's LcmDrivenLoop is not bound in Python, so `MessageDrivenLoop` is its equivalent: wait (with a
timeout) for a state message, advance the diagram to the message's time, set the message as the
diagram's input, latch and publish the command. It receives and publishes through one
`LcmConnection` (the `lcm` module, whose subscription queues can be made to keep every message;
DrakeLcm's keep one, so a busy loop would step on a stale state). The controller sees each state
held until the next one, as a zero-order hold would give it; its own clocks (the integrators, the MPCs at 15 and 200 Hz) tick at
their rates in between. A watchdog publishes SAFE commands while no state arrives.

A controller slower than real time (the bi-level MPC today) would fall further behind with each
message if it ran every tick between the messages it steps on; when the newest state is more than
`max_catch_up` ahead of the diagram, the loop jumps the diagram's clock to it instead (the ticks it
could not afford are skipped and counted). Lockstep never lags (scripts/bench_lcm.py measures both).
"""

import dataclasses
import logging
import math
import signal
import threading
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, Multiplexer

from wallbounce.builder import build_controller
from wallbounce.lcm_messages import (
    ARM_TORQUE,
    BALL_TORQUE,
    COMMAND_SIZE,
    MODES,
    YAW_TORQUE,
    LcmBus,
    LcmConnection,
    MessageFilter,
    StateCodec,
    command_message,
    status_message,
)
from wallbounce.lcmtypes import command_t, robot_state_t
from wallbounce.robot import RobotIndices, add_shmoobot
from wallbounce.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario, parse_typed

_log = logging.getLogger("wallbounce.hardware")


@dataclasses.dataclass
class CommandLimits:
    """Limits every command passes (COMMAND_SIZE numbers each, lcm_messages' order; N m and N m/s).

    `max_torque` empty: the model's actuator effort limits (the ball's drive force limit times the
    ball radius for the drive torques). The rate limit holds between consecutive published commands;
    the first command of a session (nothing published before it to be near) is only clamped.
    """

    max_torque: list[float] = dataclasses.field(default_factory=list)
    max_torque_rate: list[float] = dataclasses.field(
        default_factory=lambda: [2000.0, 2000.0, 1500.0] + [5000.0] * 6)


@dataclasses.dataclass
class HardwareConfig:
    """diagrams/hardware.yaml: the controller's scenario, the bus, the watchdog and the limits.

    `scenario` is a scenario file (its controller, gains, walls and goal; its plant, pushes and
    duration are the robot's business), relative to this file's directory.
    """

    scenario: str = "disturbance_rejection.yaml"
    lcm: LcmBus = dataclasses.field(default_factory=LcmBus)
    state_timeout: float = 0.1  # s without a state message before the watchdog publishes SAFE commands
    safe_command_rate: float = 20.0  # Hz, SAFE commands while the watchdog is active
    status_rate: float = 10.0  # Hz, controller_status_t
    poll_timeout: float = 0.02  # s, longest wait for a message (how quickly a stop request is seen)
    max_utime_jump: float = 1.0  # s, a state further ahead of the last one is rejected (utime_jump)
    # s: a state further ahead of the controller's clock is jumped to, skipping the ticks in between.
    max_catch_up: float = 0.015
    limits: CommandLimits = dataclasses.field(default_factory=CommandLimits)


def load_hardware_config(path: str | Path) -> tuple[HardwareConfig, object]:
    """Reads a hardware configuration and its scenario: (config, scenario). Raises ScenarioError
    (`FILE: KEY: REASON`) for an unreadable or invalid file."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ScenarioError(source, "", f"cannot be read ({error.strerror})") from None
    # The scenario loader's parsing: unknown keys and wrong types are named by their key path.
    config = parse_typed(text, HardwareConfig, source)
    for key in ("state_timeout", "safe_command_rate", "status_rate", "poll_timeout", "max_utime_jump",
                "max_catch_up"):
        value = getattr(config, key)
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(source, key, f"must be positive and finite, got {value}")
    for key in ("max_torque", "max_torque_rate"):
        values = getattr(config.limits, key)
        if values and (len(values) != COMMAND_SIZE or not all(math.isfinite(v) and v > 0 for v in values)):
            raise ScenarioError(source, f"limits.{key}",
                                f"needs {COMMAND_SIZE} positive numbers (ball x, y, yaw, 6 arm joints), got {values}")
    if not config.limits.max_torque_rate:
        raise ScenarioError(source, "limits.max_torque_rate", "must not be empty")
    if not config.lcm.url.startswith(("udpm://", "memq://", "tcpq://", "file://")):
        raise ScenarioError(source, "lcm.url", f"not an LCM URL: '{config.lcm.url}'")
    scenario_path = (path.parent / config.scenario) if not Path(config.scenario).is_absolute() else Path(config.scenario)
    return config, load_scenario(scenario_path)


DEFAULT_HARDWARE_CONFIG = DIAGRAMS_DIR / "hardware.yaml"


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
        self.DeclareVectorOutputPort("plant_state", self.codec.size, self._calc_plant_state)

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
        out = self._limited(context)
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


def add_command_torque(builder: DiagramBuilder, controller_diagram, prefix: str):
    """The torque vector of a command (COMMAND_SIZE) from a `build_controller` diagram in `builder`:
    its ball_torque output, then the yaw and arm entries of its actuation output (whose ball entries
    are the drive's forces, the drive being the robot's business). Returns the output port."""
    split = builder.AddNamedSystem(f"{prefix}_actuation_split", Demultiplexer([2, 1, 6]))
    torque = builder.AddNamedSystem(f"{prefix}_command_torque", Multiplexer([2, 1, 6]))
    builder.Connect(controller_diagram.GetOutputPort("actuation"), split.get_input_port())
    builder.Connect(controller_diagram.GetOutputPort("ball_torque"), torque.get_input_port(0))
    builder.Connect(split.get_output_port(1), torque.get_input_port(1))
    builder.Connect(split.get_output_port(2), torque.get_input_port(2))
    return torque.get_output_port()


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


def build_hardware_diagram(config: HardwareConfig, scenario) -> HardwareDiagram:
    """The controller of `scenario` (build_controller on the controller's own model of the robot)
    between the state decoder and the limited command encoder."""
    plant = MultibodyPlant(scenario.plant.time_step)
    instance = add_shmoobot(plant)
    plant.Finalize()
    builder = DiagramBuilder()
    decoder = builder.AddNamedSystem("state_decoder", RobotStateDecoder(plant, instance))
    controller = build_controller(plant, instance, scenario)
    builder.AddNamedSystem("controller", controller.diagram)
    max_torque = np.array(config.limits.max_torque) if config.limits.max_torque else model_torque_limits(plant, instance)
    limiter = builder.AddNamedSystem("command_limiter", CommandLimiter(max_torque, config.limits.max_torque_rate))
    mode = MODES[scenario.controller]
    encoder = builder.AddNamedSystem("command_encoder", CommandEncoder(mode))
    message = builder.ExportInput(decoder.GetInputPort("state_message"), "state_message")
    builder.ConnectInput(message, encoder.GetInputPort("state_message"))
    builder.Connect(decoder.GetOutputPort("plant_state"), controller.diagram.GetInputPort("plant_state"))
    builder.Connect(add_command_torque(builder, controller.diagram, "controller"), limiter.GetInputPort("torque"))
    builder.Connect(limiter.GetOutputPort("limited_torque"), encoder.GetInputPort("torque"))
    builder.ExportOutput(encoder.GetOutputPort("command"), "command")
    diagram = builder.Build()
    diagram.set_name("shmoobot_hardware")
    return HardwareDiagram(diagram, controller, decoder, limiter, encoder, mode)


class StopFlag:
    """Set by SIGINT or SIGTERM (once installed) or by `set()`; loops poll it between waits."""

    def __init__(self):
        self._event = threading.Event()
        self.signal_name: str | None = None

    def install(self) -> None:
        """Handles SIGINT and SIGTERM by setting the flag (main thread only)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


@dataclasses.dataclass
class LoopCounters:
    """What the loop did: states accepted and stepped on, superseded (accepted but a newer one was
    already waiting), commands published (SAFE ones included), watchdog trips, sessions started,
    clock jumps (a lagging controller skipping ticks: `max_catch_up`) and the time they skipped (s)."""

    states_accepted: int = 0
    states_stepped: int = 0
    superseded: int = 0
    commands_published: int = 0
    safe_commands: int = 0
    watchdog_trips: int = 0
    sessions: int = 0
    clock_jumps: int = 0
    skipped_time: float = 0.0


class MessageDrivenLoop:
    """Drives the hardware diagram from robot_state_t messages on config.lcm (LcmDrivenLoop's job).

    Each accepted state message (MessageFilter: malformed, truncated, non-finite, duplicated,
    out-of-order and jumping utimes are counted and dropped) is stepped on: the diagram is advanced to
    the message's time with the previous state held, the new state is set as its input, and the
    limited command is latched and published. Time is the message's utime less the utime of the
    session's first message, so a session starts at t = 0 whatever the robot's clock reads. When
    several accepted messages wait, only the newest is stepped on (the others are `superseded`).

    Watchdog: no state for `state_timeout` (counted from the later of the last state's arrival and the
    end of the last step, so a long solve is not mistaken for a silent robot) logs once and publishes
    SAFE commands at `safe_command_rate`; the next state starts a new session (fresh controller
    state, filter and rate limiter: the robot has been on its own controller meanwhile).
    Every `1 / status_rate` s of wall time a controller_status_t goes out.
    """

    def __init__(self, config: HardwareConfig, scenario, lcm: LcmConnection | None = None, clock=time.monotonic):
        self.config, self.scenario = config, scenario
        self.lcm = lcm if lcm is not None else LcmConnection(config.lcm.url)
        self.clock = clock
        self.system = build_hardware_diagram(config, scenario)
        self.diagram = self.system.diagram
        self.filter = MessageFilter(robot_state_t, "utime", "hardware", config.max_utime_jump)
        self.counters = LoopCounters()
        self._pending = None
        self._session_utime0: int | None = None
        self._last_state_utime = 0
        self._last_mode = self.system.mode
        self._watchdog_active = False
        self._last_activity = clock()
        self._last_safe = -math.inf
        self._last_status = -math.inf
        self.simulator: Simulator | None = None
        self.lcm.subscribe(config.lcm.state_channel, self.receive)

    # -- messages in ---------------------------------------------------------------------------------

    def receive(self, data: bytes) -> None:
        """The state channel's handler: filter, count, keep the newest accepted message."""
        message = self.filter.accept(data)
        if message is None:
            return
        self.counters.states_accepted += 1
        if self._pending is not None:
            self.counters.superseded += 1
        self._pending = message
        self._last_activity = self.clock()

    # -- one step ------------------------------------------------------------------------------------

    def _start_session(self, message: robot_state_t) -> None:
        self.counters.sessions += 1
        self._session_utime0 = message.utime
        self.simulator = Simulator(self.diagram)
        context = self.simulator.get_mutable_context()
        context.SetTime(0.0)
        self.diagram.get_input_port(0).FixValue(context, AbstractValue.Make(message))
        self.system.limiter.forget(self.system.limiter.GetMyMutableContextFromRoot(context))
        self.simulator.Initialize()

    def step(self, message: robot_state_t) -> command_t:
        """Advances the controller to the message's time, sets it as input, publishes; returns the command."""
        if self.simulator is None or self._session_utime0 is None:
            self._start_session(message)
        else:
            context = self.simulator.get_mutable_context()
            t = (message.utime - self._session_utime0) * 1e-6
            lag = t - context.get_time()
            if lag > self.config.max_catch_up:
                if self.counters.clock_jumps == 0:
                    _log.warning("the controller lags %.3f s behind the robot: skipping the ticks in between "
                                 "(logged once; counted in clock_jumps)", lag)
                self.counters.clock_jumps += 1
                self.counters.skipped_time += lag
                context.SetTime(t)
                # Re-schedule the periodic events from the new time; the MPCs keep their plans.
                self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
            else:
                self.simulator.AdvanceTo(t)
            self.diagram.get_input_port(0).FixValue(context, AbstractValue.Make(message))
        context = self.simulator.get_mutable_context()
        command = self.diagram.get_output_port(0).Eval(context)
        discrete = self.diagram.AllocateDiscreteVariables()
        self.diagram.CalcForcedDiscreteVariableUpdate(context, discrete)
        context.SetDiscreteState(discrete)
        self.lcm.publish(self.config.lcm.command_channel, command.encode())
        self.counters.states_stepped += 1
        self.counters.commands_published += 1
        self._last_state_utime = message.utime
        self._last_mode = command.mode
        return command

    def step_pending(self) -> command_t | None:
        """Steps on the newest accepted state not yet stepped on (a new session after a watchdog
        period); returns the command, or None when there was none."""
        if self._pending is None:
            return None
        message, self._pending = self._pending, None
        if self._watchdog_active:
            _log.warning("watchdog: state messages are back (utime %d); restarting the controller", message.utime)
            self._watchdog_active = False
            self._session_utime0 = None
        command = self.step(message)
        self._last_activity = self.clock()
        return command

    # -- the loop ------------------------------------------------------------------------------------

    def _publish_safe(self, now: float) -> None:
        msg = command_message(np.zeros(COMMAND_SIZE), command_t.MODE_SAFE, self._last_state_utime,
                              time.time_ns() // 1000)
        self.lcm.publish(self.config.lcm.command_channel, msg.encode())
        self.counters.commands_published += 1
        self.counters.safe_commands += 1
        self._last_safe = now
        self._last_mode = command_t.MODE_SAFE

    def _watchdog(self, now: float) -> None:
        silent = now - self._last_activity
        if not self._watchdog_active and silent > self.config.state_timeout:
            self._watchdog_active = True
            self.counters.watchdog_trips += 1
            self.filter.restart()  # the robot may come back with any clock (a restarted robot: from zero)
            _log.error("watchdog: no state message for %.3f s; publishing SAFE commands (robot: balance "
                       "only, arms retracted)", silent)
        if self._watchdog_active and now - self._last_safe >= 1.0 / self.config.safe_command_rate:
            self._publish_safe(now)

    def spin_once(self, timeout: float | None = None) -> bool:
        """Waits up to `timeout` (default poll_timeout) for messages; steps on the newest accepted state,
        runs the watchdog and the status. Returns True when it stepped."""
        timeout = self.config.poll_timeout if timeout is None else timeout
        if self.lcm.handle(timeout):
            self.lcm.drain()  # all that waits goes through the filter; the newest is stepped on
        stepped = self.step_pending() is not None
        now = self.clock()
        self._watchdog(now)
        if now - self._last_status >= 1.0 / self.config.status_rate:
            self.publish_status(now)
        return stepped

    def run(self, stop=None, duration: float | None = None) -> LoopCounters:
        """Spins until `stop` is truthy (a StopFlag) or `duration` s of wall time; on the way out
        publishes one SAFE command so that the robot need not wait for its timeout."""
        stop = stop if stop is not None else StopFlag()
        start = self.clock()
        self._last_activity = start
        while not stop and (duration is None or self.clock() - start < duration):
            self.spin_once()
        self._publish_safe(self.clock())
        self.publish_status(self.clock())
        return self.counters

    # -- monitoring ----------------------------------------------------------------------------------

    def status(self):
        """The controller_status_t of now."""
        stats = {"hybrid_solve_ms": -1.0, "contact_implicit_solve_ms": -1.0,
                 "hybrid_failures": 0, "contact_implicit_failures": 0, "contact_intervals": ()}
        stack = self.system.controller.stack
        if stack and self.simulator is not None:
            from wallbounce.mpc_common import STAT_FAILURES, STAT_SOLVE_TIME

            root = self.simulator.get_context()
            for key, name in (("hybrid", "hybrid_mpc"), ("contact_implicit", "contact_implicit_mpc")):
                system = stack[name]
                # The latest tick solved: a status report never waits for an MPC's worker.
                values = system.solved_memory(system.GetMyContextFromRoot(root)).statistics
                stats[f"{key}_solve_ms"] = 1e3 * float(values[STAT_SOLVE_TIME])
                stats[f"{key}_failures"] = int(values[STAT_FAILURES])
            extractor = stack["schedule_extractor"]
            schedule = extractor.GetOutputPort("contact_schedule").Eval(extractor.GetMyContextFromRoot(root))
            stats["contact_intervals"] = [(arm, s, e) for arm, spans in enumerate(schedule.intervals)
                                          for s, e in spans]
        return status_message(
            utime=time.time_ns() // 1000, last_state_utime=self._last_state_utime, mode=self._last_mode,
            watchdog_active=self._watchdog_active, states_accepted=self.counters.states_accepted,
            commands_published=self.counters.commands_published, watchdog_trips=self.counters.watchdog_trips,
            rejects=dict(self.filter.rejects.counts), **stats)

    def publish_status(self, now: float) -> None:
        self.lcm.publish(self.config.lcm.status_channel, self.status().encode())
        self._last_status = now
