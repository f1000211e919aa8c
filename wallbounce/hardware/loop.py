"""`MessageDrivenLoop`: the controller diagram advanced by the robot's state messages (see
wallbounce.hardware.diagram for the data flow), with its watchdog and counters."""

import dataclasses
import logging
import math
import signal
import threading
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import InitializeParams, Simulator

from wallbounce.hardware.config import HardwareConfig
from wallbounce.hardware.diagram import build_hardware_diagram
from wallbounce.hardware.messages import (
    COMMAND_SIZE,
    LcmConnection,
    MessageFilter,
    command_message,
    status_message,
)
from wallbounce.hardware.scheduling import real_time_priority
from wallbounce.lcmtypes import command_t, robot_state_t
from wallbounce.mpc.executors import WORKER_TIMEOUT
from wallbounce.sim.scenario import Scenario

_log = logging.getLogger("wallbounce.hardware")

# A state rejected for these reasons says the robot is somewhere the controller cannot act on: it is
# answered with a SAFE command at once, rather than leaving the robot on its last command until the
# command goes stale.
SAFE_ANSWERED = ("non_finite", "implausible")

# s: an event this close to a state message's time is at that time (MessageDrivenLoop._command); far
# below the utime's microsecond.
EVENT_TIME_TOLERANCE = 1e-8

# MessageDrivenLoop.warm_up: the throwaway session's state period (s, the robot's 200 Hz); it may take
# as long as a worker's first tick may (mpc.executors.WORKER_TIMEOUT).
WARM_UP_PERIOD = 0.005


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

    Each accepted state message (MessageFilter: malformed, truncated, non-finite, implausible,
    duplicated, out-of-order and jumping utimes are counted and dropped; a non-finite or implausible
    one is answered SAFE, SAFE_ANSWERED) is stepped on: the diagram is advanced to
    the message's time with the previous state held, the new state is set as its input, and the
    limited command is published, then the MPCs' ticks of that state are handed to their workers and
    the command is latched (`step`). Time is the message's utime less the utime of the session's first
    message, so a session starts at t = 0 whatever the robot's clock reads. When several accepted
    messages wait, only the newest is stepped on (the others are `superseded`). Before the first
    state the MPCs are warmed up (`warm_up`); `run` answers at real-time priority
    (`config.real_time_priority`, wallbounce.hardware.scheduling).

    Watchdog: no state for `state_timeout` (counted from the later of the last state's arrival and the
    end of the last step, so a long solve is not mistaken for a silent robot) logs once and publishes
    SAFE commands at `safe_command_rate`; the next state starts a new session (fresh controller
    state, filter and rate limiter: the robot has been on its own controller meanwhile).
    Every `1 / status_rate` s of wall time a controller_status_t goes out.
    """

    def __init__(self, config: HardwareConfig, scenario: Scenario, lcm: LcmConnection | None = None, clock=time.monotonic):
        self.config, self.scenario = config, scenario
        self.lcm = lcm if lcm is not None else LcmConnection(config.lcm.url)
        self.clock = clock
        self.system = build_hardware_diagram(config, scenario)
        self.diagram = self.system.diagram
        self.filter = MessageFilter(robot_state_t, "utime", "hardware", config.max_utime_jump,
                                    validate=self.system.plausibility.check)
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
        self._message_input = None  # the diagram's fixed state_message input (FixedInputPortValue)
        self._latched = None  # the discrete state the forced updates compute (allocated per session)
        self.lcm.subscribe(config.lcm.state_channel, self.receive)
        self._async_executors = [system.executor() for system in self._async_mpcs()]
        self.start_mpcs()

    # -- messages in ---------------------------------------------------------------------------------

    def receive(self, data: bytes) -> None:
        """The state channel's handler: filter, count, keep the newest accepted message."""
        message = self.filter.accept(data)
        if message is None:
            if self.filter.last_rejected is not None and self.filter.last_rejected.reason in SAFE_ANSWERED:
                self._pending = None  # older than the state the robot reports now
                self._publish_safe(self.clock())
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
        self._message_input = self.diagram.get_input_port(0).FixValue(context, AbstractValue.Make(message))
        self.system.limiter.forget(self.system.limiter.GetMyMutableContextFromRoot(context))
        self._latched = self.diagram.AllocateDiscreteVariables()
        self.simulator.Initialize()

    def step(self, message: robot_state_t) -> command_t:
        """Advances the controller to the message's time (the events before it see the previous state),
        sets the message as input, handles the events at its time (the MPCs' ticks solve from it, as
        in simulation, where the updates at t see the plant's state at t), then evaluates the command
        once, publishes it and latches it (the forced discrete updates: the limiter's last command,
        the body controller's integrators); returns the command.

        The asynchronous MPCs' hand-overs are held until the command is out (AsyncExecutor.hold): their
        ticks take this state's inputs when they happen, but the inputs are pickled to the workers
        only after the publication, so the command does not wait for them."""
        for executor in self._async_executors:
            executor.hold()
        try:
            command = self._command(message)
            self.lcm.publish(self.config.lcm.command_channel, command.encode())
        finally:
            for executor in self._async_executors:
                executor.release()
        # After the publication: its cached evaluation is what the forced updates latch.
        context = self.simulator.get_mutable_context()
        self.diagram.CalcForcedDiscreteVariableUpdate(context, self._latched)
        context.SetDiscreteState(self._latched)
        self.counters.states_stepped += 1
        self.counters.commands_published += 1
        self._last_state_utime = message.utime
        self._last_mode = command.mode
        return command

    def _command(self, message: robot_state_t) -> command_t:
        """The diagram advanced to the message (`step`) and its command evaluated, not published.

        The events at the message's time are those within EVENT_TIME_TOLERANCE of it: Drake places a
        periodic event at offset + k period, which can lie an ulp after the message's time (5 ms x 5
        is 0.025, 25000 us x 1e-6 is 0.024999999999999998), and such a tick would otherwise wait for
        the next message and solve from the state before. The diagram goes to the message's time less
        the tolerance with the previous state held, then past it by the tolerance with the new one."""
        if self.simulator is None or self._session_utime0 is None:
            self._start_session(message)
            t = 0.0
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
                context.SetTime(t - EVENT_TIME_TOLERANCE)
                # Re-schedule the periodic events from the new time; the MPCs keep their plans.
                self.simulator.Initialize(InitializeParams(suppress_initialization_events=True))
            else:
                self.simulator.AdvanceTo(t - EVENT_TIME_TOLERANCE)
            # The new message in place of the last (FixValue would deep-copy it: a third of a
            # millisecond a state); messages are never changed once decoded.
            self._message_input.GetMutableData().set_value(message)
        self.simulator.AdvanceTo(t + EVENT_TIME_TOLERANCE)  # the updates due at the message's time, from it
        return self.diagram.get_output_port(0).Eval(self.simulator.get_context())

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
        publishes one SAFE command so that the robot need not wait for its timeout. Runs at the
        configuration's `real_time_priority` (SCHED_FIFO; wallbounce.hardware.scheduling): each spin
        blocks on the bus for up to `poll_timeout`, so the loop never holds a core it does not use."""
        stop = stop if stop is not None else StopFlag()
        start = self.clock()
        self._last_activity = start
        try:
            with real_time_priority(self.config.real_time_priority, "hardware loop", self.lcm.receive_threads()):
                while not stop and (duration is None or self.clock() - start < duration):
                    self.spin_once()
                self._publish_safe(self.clock())
                self.publish_status(self.clock())
        finally:
            self.close()
        return self.counters

    # -- monitoring ----------------------------------------------------------------------------------

    def status(self):
        """The controller_status_t of now. The fields of a part the controller does not have keep
        their defaults: solve time -1 ms and no failures for an MPC it lacks (the hybrid MPC of a
        `contact_implicit` controller), no contact intervals without a schedule extractor, no plan
        ages without MPCs (`balance`)."""
        stats = {"hybrid_solve_ms": -1.0, "contact_implicit_solve_ms": -1.0,
                 "hybrid_failures": 0, "contact_implicit_failures": 0, "contact_intervals": ()}
        stack = self.system.controller.stack
        if stack and self.simulator is not None:
            from wallbounce.mpc.system import STAT_FAILURES, STAT_SOLVE_TIME

            root = self.simulator.get_context()
            for key, name in (("hybrid", "hybrid_mpc"), ("contact_implicit", "contact_implicit_mpc")):
                system = stack.get(name)
                if system is None:
                    continue
                # The latest tick solved: a status report never waits for an MPC's worker.
                values = system.solved_memory(system.GetMyContextFromRoot(root)).statistics
                stats[f"{key}_solve_ms"] = 1e3 * float(values[STAT_SOLVE_TIME])
                stats[f"{key}_failures"] = int(values[STAT_FAILURES])
            extractor = stack.get("schedule_extractor")
            if extractor is not None:
                schedule = extractor.get_contact_schedule_output_port().Eval(extractor.GetMyContextFromRoot(root))
                stats["contact_intervals"] = [(arm, s, e) for arm, spans in enumerate(schedule.intervals)
                                              for s, e in spans]
            stats.update(plan_ages(stack["plan_age_guard"], root))
        return status_message(
            utime=time.time_ns() // 1000, last_state_utime=self._last_state_utime, mode=self._last_mode,
            watchdog_active=self._watchdog_active, states_accepted=self.counters.states_accepted,
            commands_published=self.counters.commands_published, watchdog_trips=self.counters.watchdog_trips,
            rejects=dict(self.filter.rejects.counts), **stats)

    def start_mpcs(self) -> None:
        """Starts the MPCs' asynchronous worker processes (when the scenario's controller has them),
        waits until they are up (a new interpreter takes seconds, which the first state must not wait
        for), then warms them up (`warm_up`). The constructor calls it."""
        for executor in self._async_executors:
            if not executor.start():
                _log.error("%s: its asynchronous worker did not start; it gives no plans",
                           executor.system().get_name())
        self.warm_up()

    def warm_up(self, timeout: float | None = None) -> bool:
        """The asynchronous MPCs' first solves, before any state is answered: a worker's first tick
        loads (or compiles) its compiled code and iterates to convergence, which took seconds, and
        until the plans come the controller holds the robot (control.plan_age). A throwaway session
        on the scenario's initial state (HardwareDiagram.start_state, at rest where the robot
        starts), stepped every WARM_UP_PERIOD of wall time with nothing published, until the
        controller would follow fresh plans (its plan age guard not degraded) and the workers are
        idle, or `timeout` s (default WORKER_TIMEOUT; a warning: the robot is then held until the
        plans come). Counters and session are then reset: the first state starts the real session,
        each MPC a new chain from its initial memory (the workers keep only their compiled code and
        solver warm starts).
        Returns whether the plans came in time (True without asynchronous MPCs)."""
        if not self._async_executors:
            return True
        timeout = WORKER_TIMEOUT if timeout is None else timeout
        start = self.clock()
        codec, state = self.system.decoder.codec, self.system.start_state
        guard = self.system.controller.stack["plan_age_guard"]
        self._start_session(codec.message(state, 0))
        workers = [executor.worker() for executor in self._async_executors]
        k = 0
        try:
            while not self._plans_fresh(guard):
                if self.clock() - start > timeout or not all(w is not None and w.alive for w in workers):
                    _log.warning("warm-up: no fresh plans after %.1f s; the robot is held until they come",
                                 self.clock() - start)
                    return False
                time.sleep(WARM_UP_PERIOD)
                k += 1
                self._command(codec.message(state, round(k * WARM_UP_PERIOD * 1e6)))
            # The ticks still in flight would delay the real session's first ones: their results are dropped.
            for w in workers:
                w.wait_idle(max(0.0, timeout - (self.clock() - start)))
            _log.info("warm-up: the MPCs' plans after %.2f s", self.clock() - start)
            return True
        finally:
            self.simulator = self._session_utime0 = self._message_input = None
            self.counters = LoopCounters()

    def _plans_fresh(self, guard) -> bool:
        return not plan_ages(guard, self.simulator.get_context())["plan_degraded"]

    def close(self) -> None:
        """Stops the MPCs' asynchronous worker processes (`run` does it on its way out)."""
        for executor in self._async_executors:
            executor.close()

    def _async_mpcs(self) -> list:
        from wallbounce.mpc.executors import AsyncExecutor

        stack = self.system.controller.stack
        return [stack[name] for name in ("contact_implicit_mpc", "hybrid_mpc")
                if stack.get(name) is not None and isinstance(stack[name].executor(), AsyncExecutor)]

    def publish_status(self, now: float) -> None:
        self.lcm.publish(self.config.lcm.status_channel, self.status().encode())
        self._last_status = now


def plan_ages(guard, root_context) -> dict:
    """controller_status_t's plan age fields from a PlanAgeGuard (control.plan_age) in this context."""
    context = guard.GetMyContextFromRoot(root_context)
    plan_age, draft_age = guard.get_plan_age_output_port().Eval(context)
    degraded, degradations = guard.get_degradation_output_port().Eval(context)
    return {"plan_age_ms": 1e3 * plan_age if plan_age >= 0 else -1.0,
            "draft_age_ms": 1e3 * draft_age if draft_age >= 0 else -1.0,
            "plan_degraded": bool(degraded), "plan_degradations": int(degradations)}
