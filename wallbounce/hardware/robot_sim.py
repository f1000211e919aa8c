"""The robot side, simulated: `wallbounce robot-sim SCENARIO.yaml` runs the scenario's MultibodyPlant
(walls, pushes), publishes robot_state_t at `rate` (200 Hz by default) and applies the latest command
it received; without a fresh one it balances on its own.

Two ways to pace it:
  real time (default): one state every 1/rate s of wall time; each step applies the latest fresh
    command received by then, so the answer to a state normally drives the step after it (one period
    of latency, as on the robot, where a command takes effect when it arrives). With `command_wait`
    > 0 the robot first waits that long for the answer to the state it just sent. A command answering
    a state older than `command_timeout`, one beyond the plant's effort limits or the robot's torque-rate
    limit (hardware.actuator_guard), a SAFE command, or none at all hands control to the onboard
    controller. A controller slower than the rate (the bi-level MPC runs at ~0.16x real time today)
    therefore drives the robot only part of the time: that is what the real robot would get.
  lockstep (`--lockstep`): publish a state, wait (up to `lockstep_timeout`) for the command answering
    exactly that utime, apply it for one period, go on. Deterministic whatever the controller's speed;
    the equivalence test uses it. It first waits (up to `startup_timeout`) for the controller's status
    message, so that no state is published before the controller listens.
In lockstep, a command computed from the state at t applies on [t, t + 1/rate), as in
`run_in_one_process`.

The onboard controller is `build_controller` with `controller: balance`: on each hand-over it is set
to hold the position and yaw the robot has then, arms at their nominal (retracted) pose, integrators
reset. Every hand-over is logged and kept in the run's transitions.
"""

import dataclasses
import logging
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import PortSwitch

from wallbounce.control.body_controller import standing_still
from wallbounce.hardware.actuator_guard import ActuatorGuard, ActuatorLimits
from wallbounce.hardware.diagram import model_torque_limits
from wallbounce.hardware.loop import StopFlag
from wallbounce.hardware.messages import (
    COMMAND_SIZE,
    LcmBus,
    LcmConnection,
    MessageFilter,
    Rejected,
    StateCodec,
    check_command_mode,
    command_torque,
)
from wallbounce.hardware.scheduling import DEFAULT_REAL_TIME_PRIORITY, real_time_priority
from wallbounce.lcmtypes import command_t, controller_status_t, robot_state_t
from wallbounce.model.robot import END_EFFECTOR_BODIES
from wallbounce.sim.builder import add_world, build_controller, set_initial_state
from wallbounce.sim.disturbance import PushDisturbance
from wallbounce.sim.drive import add_drive
from wallbounce.sim.scenario import Scenario
from wallbounce.sim.simulation import STOP_LEAN, lean_angle

_log = logging.getLogger("wallbounce.robot_sim")

REMOTE, ONBOARD = "remote", "onboard"  # the control sources: the PortSwitch's input port names


@dataclasses.dataclass
class RobotSimOptions:
    """How robot-sim runs (module docstring). Times in s, rate in Hz; duration None: the scenario's."""

    rate: float = 200.0
    command_timeout: float = 0.02
    command_wait: float = 0.0
    lockstep: bool = False
    lockstep_timeout: float = 30.0
    startup_timeout: float = 60.0
    duration: float | None = None
    bus: LcmBus = dataclasses.field(default_factory=LcmBus)
    actuators: ActuatorLimits = dataclasses.field(default_factory=ActuatorLimits)
    # SCHED_FIFO priority of the loop (1-99; 0: normal), as on the robot's own computer
    # (wallbounce.hardware.scheduling; refused by the OS: a warning and normal priority).
    real_time_priority: int = DEFAULT_REAL_TIME_PRIORITY


@dataclasses.dataclass
class RobotDiagram:
    """robot-sim's diagram: the world, pushes, the onboard controller and a switch between it and the
    remote command. Exported inputs: command (COMMAND_SIZE torques, N m: the remote command) and
    source (abstract InputPortIndex of the switch's REMOTE or ONBOARD port: `source_index`)."""

    diagram: object
    world: object
    onboard: object  # builder.Controller
    push: PushDisturbance
    source_index: dict


def build_robot_diagram(scenario: Scenario) -> RobotDiagram:
    builder = DiagramBuilder()
    world = add_world(builder, scenario)
    plant, instance = world.plant, world.instance
    onboard = build_controller(plant, instance, dataclasses.replace(scenario, controller="balance"), world.scene)
    builder.AddNamedSystem("onboard_controller", onboard.diagram)
    push = builder.AddNamedSystem("push_disturbance", PushDisturbance(plant, instance, scenario.pushes))
    switch = builder.AddNamedSystem("command_switch", PortSwitch(COMMAND_SIZE))
    for name in (REMOTE, ONBOARD):
        switch.DeclareInputPort(name)
    builder.Connect(plant.get_state_output_port(), onboard.diagram.GetInputPort("plant_state"))
    builder.Connect(onboard.diagram.GetOutputPort("command"), switch.GetInputPort(ONBOARD))
    builder.ExportInput(switch.GetInputPort(REMOTE), "command")
    builder.ExportInput(switch.get_port_selector_input_port(), "source")
    # The robot's drive turns the commanded ball torque into the ball's force and the body's reaction.
    add_drive(builder, plant, instance, switch.get_output_port())
    builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    diagram = builder.Build()
    diagram.set_name(f"robot_sim_{scenario.name}")
    return RobotDiagram(diagram, world, onboard, push,
                        {name: switch.GetInputPort(name).get_index() for name in (REMOTE, ONBOARD)})


class RobotSimulation:
    """The simulated robot, stepped one command period at a time from its scenario's initial state.

    Starts on its onboard controller; `use_remote(torque)` applies a command's torques until changed,
    `use_onboard(reason)` hands control back (holding the current position). `transitions` lists
    (time, "remote" | "onboard", reason) for every hand-over.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.system = build_robot_diagram(scenario)
        self.simulator = Simulator(self.system.diagram)
        self.context = self.simulator.get_mutable_context()
        world = self.system.world
        self.plant, self.instance = world.plant, world.instance
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        set_initial_state(self.plant, self.plant_context, self.instance, scenario)
        self.codec = StateCodec(self.plant, self.instance)
        diagram = self.system.diagram
        self._command = diagram.GetInputPort("command")
        self._source = diagram.GetInputPort("source")
        # Written in place at each step (a new FixValue allocates a value and a port ticket each time).
        self._command_value = self._command.FixValue(self.context, np.zeros(COMMAND_SIZE))
        self._source.FixValue(self.context, AbstractValue.Make(self.system.source_index[ONBOARD]))
        self.source = ONBOARD
        self.transitions: list[tuple[float, str, str]] = []
        self._hands = {self.plant.GetBodyByName(n, self.instance).index(): i for i, n in enumerate(END_EFFECTOR_BODIES)}
        self.max_lean = 0.0
        self.simulator.Initialize()

    @property
    def time(self) -> float:
        return self.context.get_time()

    def utime(self) -> int:
        return int(round(self.time * 1e6))

    def pose(self) -> np.ndarray:
        """[x, y (m), yaw (rad), lean (rad)] of the body now."""
        q = self.plant.GetPositions(self.plant_context, self.instance)
        return np.array([q[0], q[1], q[2], lean_angle(q[3], q[4])])

    def hand_forces(self) -> np.ndarray:
        """Contact forces on the left then right hand (world, N), as a force sensor would read them."""
        forces = np.zeros(6)
        results = self.plant.get_contact_results_output_port().Eval(self.plant_context)
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            for body, sign in ((info.bodyB_index(), 1.0), (info.bodyA_index(), -1.0)):
                if body in self._hands:
                    k = self._hands[body]
                    forces[3 * k:3 * k + 3] += sign * info.contact_force()
        return forces

    def state_message(self) -> robot_state_t:
        state = self.plant.GetPositionsAndVelocities(self.plant_context)
        return self.codec.message(state, self.utime(), self.hand_forces())

    def _switch(self, source: str, reason: str) -> None:
        if source == self.source:
            return
        self.transitions.append((self.time, source, reason))
        log = _log.info if source == REMOTE else _log.warning
        log("t = %.3f s: control %s (%s)", self.time, source, reason)
        self.source = source
        self._source.FixValue(self.context, AbstractValue.Make(self.system.source_index[source]))

    def use_remote(self, torque: np.ndarray, reason: str = "fresh command") -> None:
        self._command_value.GetMutableData().get_mutable_value().SetFromVector(np.asarray(torque, float))
        self._switch(REMOTE, reason)

    def use_onboard(self, reason: str) -> None:
        if self.source == ONBOARD:
            return
        # Hold where the robot is now: the onboard goal and integrators restart from here.
        x, y, yaw, _ = self.pose()
        onboard = self.system.onboard
        desired = onboard.desired_state
        desired.get_mutable_source_value(desired.GetMyMutableContextFromRoot(self.context)).set_value(
            standing_still((x, y), yaw))
        body_context = onboard.body_controller.GetMyMutableContextFromRoot(self.context)
        body_context.get_mutable_discrete_state(0).SetFromVector(np.zeros(3))
        self._switch(ONBOARD, reason)

    def advance(self, dt: float, steps: int) -> None:
        """Advances to `steps * dt` (exact multiples, so that times do not drift)."""
        self.simulator.AdvanceTo(steps * dt)
        self.max_lean = max(self.max_lean, self.pose()[3])

    @property
    def fallen(self) -> bool:
        return self.max_lean > STOP_LEAN


@dataclasses.dataclass
class RobotRun:
    """What a robot-sim run did (written as its --summary JSON)."""

    scenario: str
    mode: str
    duration: float
    final_pose: list[float]  # x, y (m), yaw, lean (deg)
    max_lean_deg: float
    fell: bool
    states_published: int
    commands_accepted: int
    commands_applied: int
    max_applied_command_age: float  # s between a state and the step its command was applied to
    onboard_steps: int
    answered: int
    answered_in_time: int
    round_trip_ms: dict
    command_rejects: dict
    command_refusals: dict  # fresh commands not applied (ActuatorGuard), by reason: steps on onboard control
    lockstep_timeouts: int
    overruns: int
    transitions: list
    wall_time: float
    stopped_by: str | None = None


def _percentiles(samples: list[float]) -> dict:
    if not samples:
        return {"count": 0}
    a = np.asarray(samples)
    return {"count": len(a), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class RobotProcess:
    """robot-sim's loop around a RobotSimulation: publish states, take commands, pace, hand over."""

    def __init__(self, sim: RobotSimulation, options: RobotSimOptions, lcm: LcmConnection | None = None,
                 clock=time.monotonic):
        self.sim, self.options = sim, options
        self.lcm = lcm if lcm is not None else LcmConnection(options.bus.url)
        self.clock = clock
        self.period = 1.0 / options.rate
        self.filter = MessageFilter(command_t, "utime", "robot-sim", None, validate=self._validate)
        self.guard = ActuatorGuard(model_torque_limits(sim.plant, sim.instance), options.actuators)
        self.latest: command_t | None = None
        self._published: dict[int, float] = {}  # utime -> wall time of publication (recent ones)
        self._answered: set[int] = set()
        self.round_trips: list[float] = []
        self.heard_controller = False
        self.lcm.subscribe(options.bus.command_channel, self._receive)
        self.lcm.subscribe(options.bus.status_channel, self._heartbeat)

    def _validate(self, msg: command_t) -> None:
        check_command_mode(msg)
        if msg.state_utime > self.sim.utime() or (msg.mode != command_t.MODE_SAFE and msg.state_utime not in self._published):
            raise Rejected("unknown_state_utime", f"answers utime {msg.state_utime}, never published")

    def _receive(self, data: bytes) -> None:
        msg = self.filter.accept(data)
        if msg is None:
            return
        now = self.clock()
        if msg.mode != command_t.MODE_SAFE and msg.state_utime not in self._answered:
            self._answered.add(msg.state_utime)
            self.round_trips.append(1e3 * (now - self._published[msg.state_utime]))
        if self.latest is None or msg.state_utime >= self.latest.state_utime:
            self.latest = msg

    def _heartbeat(self, data: bytes) -> None:
        try:
            controller_status_t.decode(data)
        except Exception:
            return
        self.heard_controller = True

    def publish_state(self) -> int:
        """Publishes the robot's state now; returns its utime."""
        utime = self.sim.utime()
        self._published[utime] = self.clock()
        self.lcm.publish(self.options.bus.state_channel, self.sim.state_message().encode())
        return utime

    def _handle_until(self, deadline: float, until=lambda: False) -> None:
        while not until():
            remaining = deadline - self.clock()
            if remaining <= 0:
                return
            if self.lcm.handle(max(0.001, min(remaining, 0.05))):
                self.lcm.drain()

    def fresh_command(self, utime: int | None = None) -> tuple[command_t | None, str]:
        """The command to apply at `utime` (default now), or None and why the onboard controller must
        take over: none yet, a SAFE one, or one answering a state older than command_timeout."""
        utime = self.sim.utime() if utime is None else utime
        cmd = self.latest
        if cmd is None:
            return None, "no command received"
        if cmd.mode == command_t.MODE_SAFE:
            return None, "SAFE command from the controller"
        age = (utime - cmd.state_utime) * 1e-6
        if age > self.options.command_timeout:
            return None, f"command stale: answers a state {age:.3f} s old (timeout {self.options.command_timeout} s)"
        return cmd, "fresh command"

    def run(self, stop=None) -> RobotRun:
        """Publishes, steps and paces until the scenario's duration, a fall or `stop`, at the options'
        `real_time_priority`; every wait blocks on the bus (`_handle_until`)."""
        with real_time_priority(self.options.real_time_priority, "robot-sim", self.lcm.receive_threads()):
            return self._run(stop)

    def _run(self, stop) -> RobotRun:
        opts, sim = self.options, self.sim
        stop = stop if stop is not None else StopFlag()
        duration = opts.duration if opts.duration is not None else sim.scenario.duration
        counts = {"published": 0, "applied": 0, "onboard": 0, "in_time": 0, "timeouts": 0, "overruns": 0}
        start = self.clock()
        if opts.lockstep:
            _log.info("lockstep: waiting up to %.0f s for the controller's status", opts.startup_timeout)
            self._handle_until(start + opts.startup_timeout, lambda: self.heard_controller or bool(stop))
            if not self.heard_controller:
                _log.error("no controller status within %.0f s; running on the onboard controller", opts.startup_timeout)
        steps = int(round(duration * opts.rate))
        next_tick = self.clock()
        k = 0
        max_age = 0.0
        while k < steps and not stop and not sim.fallen:
            utime = self.publish_state()
            counts["published"] += 1

            def answered(u=utime):
                return u in self._answered or bool(stop)

            if opts.lockstep:
                self._handle_until(self.clock() + opts.lockstep_timeout, answered)
                if utime not in self._answered and not stop:
                    counts["timeouts"] += 1
                    _log.warning("lockstep: no command for utime %d within %.1f s", utime, opts.lockstep_timeout)
            elif opts.command_wait > 0:
                self._handle_until(next_tick + opts.command_wait, answered)
            cmd, reason = self.fresh_command(utime)
            refused = cmd is not None and self.guard.refusal(command_torque(cmd), cmd.state_utime)
            if refused:  # stale, as far as the actuators go
                cmd, reason = None, refused
            if cmd is not None:
                sim.use_remote(self.guard.applied(command_torque(cmd), cmd.state_utime), reason)
                counts["applied"] += 1
                max_age = max(max_age, (utime - cmd.state_utime) * 1e-6)
            else:
                sim.use_onboard(reason)
                counts["onboard"] += 1
            k += 1
            sim.advance(self.period, k)
            if not opts.lockstep:
                next_tick += self.period
                if self.clock() > next_tick:
                    counts["overruns"] += 1
                    next_tick = self.clock()  # late: go on from now rather than burst to catch up
                self._handle_until(next_tick)
            if utime in self._answered:
                counts["in_time"] += 1
            self._published = {u: w for u, w in self._published.items() if utime - u <= 2_000_000}
        if sim.fallen:
            _log.error("the robot fell (lean above %.0f deg) at t = %.3f s", math.degrees(STOP_LEAN), sim.time)
        wall = self.clock() - start
        x, y, yaw, lean = sim.pose()
        return RobotRun(
            scenario=sim.scenario.name, mode="lockstep" if opts.lockstep else "real time", duration=sim.time,
            final_pose=[float(x), float(y), math.degrees(yaw), math.degrees(lean)],
            max_lean_deg=math.degrees(sim.max_lean), fell=bool(sim.max_lean > math.radians(20.0)),
            states_published=counts["published"], commands_accepted=self.filter.accepted,
            commands_applied=counts["applied"], max_applied_command_age=max_age, onboard_steps=counts["onboard"], answered=len(self.round_trips),
            answered_in_time=counts["in_time"], round_trip_ms=_percentiles(self.round_trips),
            command_rejects={r: n for r, n in self.filter.rejects.counts.items() if n},
            command_refusals={r: n for r, n in self.guard.refusals.items() if n},
            lockstep_timeouts=counts["timeouts"], overruns=counts["overruns"],
            transitions=[[float(t), s, r] for t, s, r in sim.transitions], wall_time=wall,
            stopped_by=getattr(stop, "signal_name", None))


def run_in_one_process(scenario: Scenario, config, controller_scenario: Scenario, duration: float | None = None,
                       rate: float = 200.0):
    """The reference for the two-process run: the same robot and the same controller loop stepped in
    one process, each state handed over as its encoded bytes (no bus, so no loss and no timing).
    Returns the RobotSimulation at the end."""
    from wallbounce.hardware.loop import MessageDrivenLoop

    sim = RobotSimulation(scenario)
    loop = MessageDrivenLoop(config, controller_scenario, lcm=LcmConnection("memq://"))
    steps = int(round((duration if duration is not None else scenario.duration) * rate))
    for k in range(1, steps + 1):
        loop.receive(sim.state_message().encode())
        command = loop.step_pending()
        sim.use_remote(command_torque(command))
        sim.advance(1.0 / rate, k)
        if sim.fallen:
            break
    return sim
