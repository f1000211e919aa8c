"""The controller on the wall clock: the asynchronous executor solves from the newest inputs and never
holds up the state-to-command path (its worker stopped for a second, commands keep flowing), a stale
plan degrades to holding position and a fresh one recovers, and a real-time simulation runs.

No timing thresholds a loaded host could break: where a bound on wall time appears it is a hundred
times what the behaviour needs, and what it rules out (a loop waiting for a stopped worker) would
wait forever."""

import math
import os
import signal
import time

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.control.offset_observer import corrected_state
from wallbounce.control.plan_age import DEGRADATIONS, DEGRADED, PlanAgeGuard
from wallbounce.hardware.config import HardwareConfig
from wallbounce.hardware.loop import MessageDrivenLoop
from wallbounce.hardware.messages import LcmConnection, command_torque
from wallbounce.hardware.robot_sim import RobotSimulation
from wallbounce.lcmtypes import command_t
from wallbounce.model import srb
from wallbounce.mpc.async_worker import without_deferred_cost
from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc
from wallbounce.mpc.executors import AsyncExecutor, AsyncValue
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.reference import hold_position
from wallbounce.mpc.system import MpcMemory, TickInputs
from wallbounce.mpc.tracking import MpcParams
from wallbounce.optim.problem import StepInfo
from wallbounce.sim.scenario import DIAGRAMS_DIR, load_scenario, parse_scenario
from wallbounce.sim.simulation import ScenarioRun

WALL = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])


def still_plan(start: float) -> Plan:
    """Two knots of standing still from `start` (s), 1 s long."""
    return Plan(times=np.array([start, start + 1.0]), states=np.zeros((2, 16)), inputs=np.zeros((2, 15)),
                contact_forces=np.zeros((2, 2, 3)), normal_forces=np.zeros((2, 2)), hand_positions=np.zeros((2, 2, 3)))


def test_plan_age_guard_degrades_a_stale_plan_and_recovers_with_a_fresh_one():
    """Checked every millisecond: each phase below holds its inputs from the previous time to its own."""
    guard = PlanAgeGuard(max_plan_age=0.05, max_draft_age=0.25)
    simulator = Simulator(guard)
    context = simulator.get_mutable_context()
    plan_port, draft_port = guard.get_plan_input_port(), guard.get_draft_plan_input_port()

    def at(t, plan, draft):
        plan_port.FixValue(context, AbstractValue.Make(plan))
        draft_port.FixValue(context, AbstractValue.Make(draft))
        simulator.AdvanceTo(t)
        return (guard.get_plan_output_port().Eval(context), guard.get_plan_age_output_port().Eval(context),
                guard.get_degradation_output_port().Eval(context))

    plan, draft = still_plan(1.0), still_plan(0.9)
    out, ages, degradation = at(0.5, Plan.empty(), Plan.empty())  # before any plan: degraded, not counted
    assert out.num_knots == 0 and list(ages) == [-1.0, -1.0] and list(degradation) == [1.0, 0.0]
    out, ages, degradation = at(1.02, plan, draft)
    assert out is plan and np.allclose(ages, [0.02, 0.12]) and list(degradation) == [0.0, 0.0]
    out, ages, degradation = at(1.06, plan, draft)  # the plan 60 ms old: hold
    assert out.num_knots == 0 and degradation[DEGRADED] == 1.0 and degradation[DEGRADATIONS] == 1.0
    out, _, degradation = at(1.07, plan, draft)  # still stale: the same degradation
    assert out.num_knots == 0 and list(degradation) == [1.0, 1.0]
    fresh = still_plan(1.06)
    out, _, degradation = at(1.08, fresh, draft)
    assert out is fresh and list(degradation) == [0.0, 1.0]
    out, _, degradation = at(1.2, still_plan(1.19), draft)  # a fresh plan refined from a 300 ms old draft
    assert out.num_knots == 0 and list(degradation) == [1.0, 2.0]
    out, _, degradation = at(1.21, still_plan(1.2), still_plan(1.2))
    assert out.num_knots == 2 and list(degradation) == [0.0, 2.0]


def _ci_inputs(model, t):
    x = srb.upright_states(model, [0.0, 0.0], [0.2, 0.0])[0]
    return TickInputs(t, x, hold_position([0.2, 0.0]), {})


def _poll_until(executor, value, condition, timeout=300.0):
    deadline = time.monotonic() + timeout
    while not condition(value) and time.monotonic() < deadline:
        time.sleep(0.01)
        value = executor.poll(value)
    assert condition(value), "no result from the asynchronous worker"
    return value


def test_async_executor_solves_from_the_newest_inputs_and_starts_a_chain_per_context():
    model = srb.SrbParameters.from_model()
    executor = AsyncExecutor(niceness=7)
    system = ContactImplicitMpc(model, WALL, ContactParams(), MpcParams(num_intervals=10), executor)
    try:
        assert executor.start()
        worker = executor.worker()
        # The worker runs below this process, as a robot's planners run below its control loop.
        assert os.getpriority(os.PRIO_PROCESS, worker.pid) == min(os.nice(0) + 7, 19)
        initial = system.initial_memory()
        value = executor.submit(initial, _ci_inputs(model, 0.0), converge=True)
        # Handed over without waiting: nothing solved yet, the plan output has no plan.
        assert isinstance(value, AsyncValue) and value.memory is initial and executor.plan(value) is None
        for k in range(1, 20):  # far faster than it solves: all but the newest waiting tick are dropped
            value = executor.submit(value, _ci_inputs(model, 0.01 * k), converge=False)
        assert worker.ticks_dropped >= 17
        value = _poll_until(executor, value, lambda v: v.memory.plan is not None and v.memory.plan.start_time > 0.1)
        # The newest state's tick was solved; its plan starts at that state's time.
        assert executor.plan(value).start_time == pytest.approx(0.19)
        assert value.memory.ticks == 2 and worker.results == 2
        # Another context (its initial memory): a new chain, from that memory, not the old chain's.
        second = executor.submit(initial, _ci_inputs(model, 5.0), converge=False)
        assert second.chain == value.chain + 1 and second.memory is initial
        assert executor.poll(value) is value  # the old chain's value is no longer served
        second = _poll_until(executor, second, lambda v: v.memory.ticks > 0)
        assert second.memory.ticks == 1 and executor.plan(second).start_time == pytest.approx(5.0)
    finally:
        executor.close()


def test_an_async_executor_refuses_a_niceness_outside_0_to_19():
    for niceness in (-1, 20):
        with pytest.raises(ValueError, match="niceness"):
            AsyncExecutor(niceness=niceness)


def test_results_go_back_without_the_deferred_cost_evaluation():
    """What a worker sends back: the plan and the counters as they are, the cost and defect NaN
    instead of the function that evaluates them; its own memory keeps that function."""
    evaluated = []

    def evaluate():
        evaluated.append(True)
        return 3.0, 0.5

    plan = still_plan(0.0)
    info = StepInfo(True, "solved", 1, 4, None, None, 0.01, 0.002, evaluate)
    memory = MpcMemory(plan=plan, ticks=7, failures=1, last_info=info)
    sent = without_deferred_cost(memory)
    assert sent.plan is plan and sent.ticks == 7 and sent.failures == 1
    assert (sent.last_info.success, sent.last_info.status, sent.last_info.iterations, sent.last_info.qp_iterations,
            sent.last_info.step, sent.last_info.solve_time) == (True, "solved", 1, 4, 0.01, 0.002)
    assert math.isnan(sent.last_info.cost) and math.isnan(sent.last_info.defect) and not evaluated
    assert memory.last_info.cost == 3.0 and evaluated  # the worker's own copy still evaluates them
    assert without_deferred_cost(memory) is memory  # evaluated now: nothing left to drop


def _step(loop, sim, k):
    loop.receive(sim.state_message().encode())
    command = loop.step_pending()
    sim.use_remote(command_torque(command))
    sim.advance(0.005, k)
    return command


def test_hardware_loop_keeps_commanding_while_its_mpcs_are_stopped_then_recovers():
    """The bi-level controller on the wall clock, clocked by the robot's states in this process: both
    MPC workers stopped (SIGSTOP) for 1 s of robot time, every state is still answered with a bi-level
    command; the plans age past their bounds, the controller holds position (counted, reported), and
    follows plans again once the workers go on."""
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    scenario.pushes = []
    sim = RobotSimulation(scenario)
    loop = MessageDrivenLoop(HardwareConfig(), scenario, lcm=LcmConnection("memq://"))
    stack = loop.system.controller.stack
    workers = [stack[name].executor().worker() for name in ("contact_implicit_mpc", "hybrid_mpc")]
    try:
        assert all(w is not None and w.ready and w.results >= 1 for w in workers)  # warmed up
        k = 0
        deadline = time.monotonic() + 300
        while True:  # paced at the robot's rate, until the followed plans are fresh
            k += 1
            _step(loop, sim, k)
            time.sleep(0.005)
            status = loop.status()
            if (k > 40 and not status.plan_degraded) or time.monotonic() > deadline:
                break
        assert not status.plan_degraded and 0 <= status.plan_age_ms <= 50.0
        results = [w.results for w in workers]
        for w in workers:
            os.kill(w.pid, signal.SIGSTOP)
        start = time.monotonic()
        commands = [_step(loop, sim, k + j) for j in range(1, 201)]
        elapsed = time.monotonic() - start
        status = loop.status()
        for w in workers:
            os.kill(w.pid, signal.SIGCONT)
        # Every state answered with a bi-level command; a loop waiting for a stopped worker never ends.
        assert elapsed < 60.0
        assert len(commands) == 200 and all(c.mode == command_t.MODE_BILEVEL for c in commands)
        # Nothing came from them meanwhile but a result already sent when they stopped.
        assert all(w.results <= r + 1 for w, r in zip(workers, results))
        assert status.plan_degraded and status.plan_degradations >= 1 and status.plan_age_ms > 900.0
        k += 200
        deadline = time.monotonic() + 300
        while loop.status().plan_degraded and time.monotonic() < deadline:
            k += 1
            _step(loop, sim, k)
            time.sleep(0.005)
        status = loop.status()
        assert not status.plan_degraded and all(w.results > r + 1 for w, r in zip(workers, results))
        assert not sim.fallen
    finally:
        for w in workers:
            if w is not None and w.alive:
                os.kill(w.pid, signal.SIGCONT)
        loop.close()


def test_real_time_run_paces_the_simulation_and_solves_on_the_wall_clock():
    scenario = parse_scenario("{name: rt, duration: 1.0, controller: bilevel, visualization: {meshcat: false}, "
                              "latency: {real_time: true}, walls: [{start: [0.7, -1.5], end: [0.7, 1.5]}]}")
    run = ScenarioRun(scenario)
    assert isinstance(run.system.hybrid_mpc.executor(), AsyncExecutor)
    assert run.system.hybrid_mpc.executor().niceness == scenario.latency.worker_niceness == 10
    names = {run.system.diagram.GetSubsystemByName("controller").GetSystems()[i].get_name()
             for i in range(len(run.system.diagram.GetSubsystemByName("controller").GetSystems()))}
    assert "plan_latency" not in names and "plan_age_guard" in names
    summary = run.run()
    assert not summary.fell
    # Paced: never faster than real time (it may be slower on a loaded host).
    assert summary.realtime_factor <= 1.05
    counters = summary.mpc
    assert counters["hybrid_mpc"]["ticks"] > 0 and counters["contact_implicit_mpc"]["ticks"] > 0
    assert run.system.hybrid_mpc.executor().worker() is None  # closed at the end of the run
    assert math.isfinite(summary.final_position[0])


def test_held_ticks_go_to_the_worker_only_when_released():
    model = srb.SrbParameters.from_model()
    executor = AsyncExecutor()
    system = ContactImplicitMpc(model, WALL, ContactParams(), MpcParams(num_intervals=10), executor)
    try:
        assert executor.start()
        worker = executor.worker()
        executor.hold()
        value = executor.submit(system.initial_memory(), _ci_inputs(model, 0.0), converge=True)
        value = executor.poll(value)
        assert worker.ticks_sent == 0 and not worker.idle
        executor.release()
        assert worker.ticks_sent == 1
        value = _poll_until(executor, value, lambda v: v.memory.ticks == 1)
        assert worker.idle and executor.plan(value).start_time == 0.0
    finally:
        executor.close()


def test_an_async_executor_warms_its_worker_up_in_a_chain_of_its_own():
    model = srb.SrbParameters.from_model()
    executor = AsyncExecutor()
    system = ContactImplicitMpc(model, WALL, ContactParams(), MpcParams(num_intervals=10), executor)
    try:
        assert executor.warm_up(_ci_inputs(model, 0.0))
        worker = executor.worker()
        assert worker.results == 1 and worker.idle and worker.ticks_sent == 1
        warm_chain = worker.chain
        value = executor.submit(system.initial_memory(), _ci_inputs(model, 2.0), converge=True)
        assert value.chain == warm_chain + 1 and value.memory.ticks == 0
        value = _poll_until(executor, value, lambda v: v.memory.ticks == 1)  # from the initial memory
        assert executor.plan(value).start_time == 2.0
    finally:
        executor.close()


class InlineAsyncWorker:
    """AsyncWorker's interface, solving each tick in this process when it is handed over, and
    recording each hand-over (("hand-over", MPC name, tick time, x0)) in the shared `events`."""

    events: list = []

    def __init__(self, recipe, name, shared, niceness=0):
        cls, arguments = recipe
        self.system, self.name = cls(*arguments), name
        self.ready = self.alive = True
        self.chain = self.results = self.ticks_sent = 0
        self._memory = self._result = self._waiting = None
        self._held = False

    @property
    def idle(self):
        return self._waiting is None

    def wait_ready(self, timeout):
        return True

    def wait_idle(self, timeout):
        return self.idle

    def hold(self):
        self._held = True

    def release(self):
        self._held = False
        self._send()

    def submit(self, inputs, converge, restart=None):
        if restart is not None:
            self.chain += 1
            self._memory = restart
        self._waiting = (inputs, converge)
        self._send()

    def _send(self):
        if self._held or self._waiting is None:
            return
        (inputs, converge), self._waiting = self._waiting, None
        self.events.append(("hand-over", self.name, inputs.time, inputs.x0.copy()))
        self.ticks_sent += 1
        self._memory = self._result = self.system.advance(self._memory, inputs, converge)

    def receive(self):
        result, self._result = self._result, None
        self.results += result is not None
        return result

    def close(self):
        self.alive = False


def test_the_command_goes_out_before_the_mpcs_hand_overs_which_take_the_state_just_received(monkeypatch):
    """Each state's command is published before any MPC tick is handed to its worker; the hybrid MPC's
    tick at the state's time is handed over after that command, solving from that state."""
    from wallbounce.mpc import executors

    monkeypatch.setattr(executors, "AsyncWorker", InlineAsyncWorker)
    events = InlineAsyncWorker.events = []
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    lcm = LcmConnection("memq://")
    loop = MessageDrivenLoop(HardwareConfig(), scenario, lcm=lcm)
    publish = lcm.publish
    monkeypatch.setattr(lcm, "publish", lambda channel, data: (
        events.append(("publish", channel, command_t.decode(data).state_utime)), publish(channel, data)))
    assert events and all(kind == "hand-over" for kind, *_ in events)  # the warm-up's, published nothing
    del events[:]
    sim = RobotSimulation(scenario)
    estimator, observer = loop.system.controller.estimator, loop.system.controller.observer
    try:
        for k in range(1, 31):
            utime = sim.utime()
            # The MPCs' x: the state corrected by the observer's estimate before its update at this time.
            offset = np.zeros(2) if loop.simulator is None else (  # a session starts at no offset
                observer.estimate(observer.GetMyContextFromRoot(loop.simulator.get_context())))
            _step(loop, sim, k)
            x = corrected_state(observer.model, estimator.get_x_output_port().Eval(
                estimator.GetMyContextFromRoot(loop.simulator.get_context())), offset)
            published = [i for i, e in enumerate(events) if e[0] == "publish" and e[2] == utime]
            assert len(published) == 1
            before, after = events[:published[0]], events[published[0] + 1:]
            # Nothing of this state handed over before its command; the hybrid tick at its time after it.
            assert not [e for e in before if e[0] == "hand-over" and e[2] >= utime * 1e-6 - 1e-9]
            ticks = [e for e in after if e[0] == "hand-over" and e[1] == "hybrid_mpc"]
            assert len(ticks) == 1 and ticks[0][2] == pytest.approx(utime * 1e-6), (k, [e[:3] for e in events])
            np.testing.assert_array_equal(ticks[0][3], x)
            del events[:]
        assert not loop.status().plan_degraded  # the plans solved at the hand-overs are followed
    finally:
        loop.close()


def test_the_loop_warms_its_mpcs_up_before_answering_and_counts_nothing_of_it(monkeypatch):
    """Before the first state: each MPC has solved (in a throwaway session on the scenario's initial
    state) until the controller would follow its plans; nothing was published, nothing counted, and
    the first state starts a session and a chain of its own."""
    from wallbounce.mpc import executors

    monkeypatch.setattr(executors, "AsyncWorker", InlineAsyncWorker)
    events = InlineAsyncWorker.events = []
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    lcm = LcmConnection("memq://")
    published = []
    lcm.subscribe(HardwareConfig().lcm.command_channel, published.append)
    loop = MessageDrivenLoop(HardwareConfig(), scenario, lcm=lcm)
    try:
        lcm.drain()
        workers = {w.name: w for w in (e.worker() for e in loop._async_executors)}
        assert set(workers) == {"contact_implicit_mpc", "hybrid_mpc"}
        assert all(w.results >= 1 and w.idle for w in workers.values())
        # From the scenario's initial state, at rest.
        x0 = {name: [x for kind, n, t, x in events if n == name][0] for name in workers}
        initial = scenario.initial
        assert x0["hybrid_mpc"][:2] == pytest.approx(initial.position)
        assert published == [] and loop.counters == type(loop.counters)() and loop.simulator is None
        chains = {name: w.chain for name, w in workers.items()}
        sim = RobotSimulation(scenario)
        _step(loop, sim, 1)
        assert loop.counters.sessions == 1 and loop.counters.commands_published == 1
        assert {name: w.chain for name, w in workers.items()} == {n: c + 1 for n, c in chains.items()}
    finally:
        loop.close()


class SilentAsyncWorker(InlineAsyncWorker):
    """A worker that takes ticks and never answers."""

    def _send(self):
        if not self._held and self._waiting is not None:
            self._waiting = None


def test_a_warm_up_without_plans_gives_up_with_a_warning_and_the_robot_is_held(monkeypatch, caplog):
    from wallbounce.hardware import loop as loop_module
    from wallbounce.mpc import executors

    monkeypatch.setattr(executors, "AsyncWorker", SilentAsyncWorker)
    monkeypatch.setattr(loop_module, "WORKER_TIMEOUT", 0.2)
    scenario = load_scenario(DIAGRAMS_DIR / "disturbance_rejection.yaml")
    loop = MessageDrivenLoop(HardwareConfig(), scenario, lcm=LcmConnection("memq://"))
    try:
        assert "warm-up: no fresh plans" in caplog.text
        assert loop.counters == type(loop.counters)()
        sim = RobotSimulation(scenario)
        command = _step(loop, sim, 1)
        assert command.mode == command_t.MODE_BILEVEL and loop.status().plan_degraded
    finally:
        loop.close()
