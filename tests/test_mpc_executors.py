"""The MPC executors: inline and in a worker process the same ticks give the same memories, a failed
worker's ticks are solved inline, a pending plan is opened by PlanLatency only when it is due, and an
MPC system is rebuilt for its worker from its own recipe."""

import dataclasses
import logging

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import srb
from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc
from wallbounce.mpc.executors import InlineExecutor, WorkerExecutor
from wallbounce.mpc.hybrid_mpc import HybridMemory, HybridMpc
from wallbounce.mpc.latency import PlanLatency
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.reference import hold_position
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.system import STATISTICS_SIZE, MpcMemory, TickInputs
from wallbounce.mpc.tracking import MpcParams
from wallbounce.mpc.worker import MemoryFuture
from wallbounce.sim.model_plant import model_in_the_loop, srb_model_plant

CONTACT = ContactParams()
WALL = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])  # face at x = 0.7
SCHEDULE = ContactSchedule((((0.35, 1.7),), ()))  # the left arm closed 0.35-1.7 s
REFERENCE = hold_position([0.2, 0.0])
HYBRID = MpcParams(rate=200.0, solver="piqp", num_intervals=10)


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def moving_state(model, velocity_x=1.0):
    return srb.upright_states(model, [0.0, 0.0], [velocity_x, 0.0])[0]


def hybrid_inputs(model, time):
    return TickInputs(time, moving_state(model), REFERENCE, {"schedule": SCHEDULE, "draft": None})


def test_inline_and_worker_executors_give_the_same_memories_in_closed_loop(model):
    """The hybrid MPC through the SRB model past its touch-down at 0.35 s (the plant reads each plan
    at once, so every tick is waited for)."""
    results = {}
    for executor in (InlineExecutor(), WorkerExecutor()):
        mpc = HybridMpc(model, WALL, CONTACT, HYBRID, executor)
        simulator, context = model_in_the_loop(mpc, srb_model_plant(model, moving_state(model)), REFERENCE,
                                               SCHEDULE)
        simulator.AdvanceTo(0.4)
        results[type(executor)] = mpc.memory(context), mpc.GetOutputPort("statistics").Eval(context), \
            context.get_abstract_state(0).get_value()
    (inline, inline_statistics, inline_state), (worker, worker_statistics, worker_state) = results.values()
    assert isinstance(inline_state, HybridMemory) and isinstance(worker_state, MemoryFuture)
    assert type(worker) is HybridMemory
    # The initialization and 79 periodic ticks (AdvanceTo(0.4) stops before the events at 0.4 s).
    assert worker.ticks == inline.ticks == 80 and worker.plan == inline.plan
    assert worker.schedule == inline.schedule == SCHEDULE
    np.testing.assert_array_equal(worker.leading_modes, inline.leading_modes)
    np.testing.assert_array_equal(worker.last_x0, inline.last_x0)
    # All but the solve time, measured in another process.
    keep = np.arange(STATISTICS_SIZE) != 1
    np.testing.assert_array_equal(worker_statistics[keep], inline_statistics[keep])


def test_the_executors_read_and_continue_the_same_chain_of_ticks(model):
    """The contact-implicit MPC's ticks submitted to each executor directly: equal memories, plain
    MpcMemory (the base knows no hybrid fields); the worker's plan is pending until waited for."""
    params = MpcParams(num_intervals=10)
    inline = ContactImplicitMpc(model, WALL, CONTACT, params).executor()
    worker = WorkerExecutor()
    system = ContactImplicitMpc(model, WALL, CONTACT, params, worker)
    memory = value = system.initial_memory()
    assert type(memory) is MpcMemory
    assert not {"schedule", "leading_modes", "fallback_guess"} & {f.name for f in dataclasses.fields(memory)}
    for k in range(4):
        inputs = TickInputs(k / params.rate, moving_state(model, 0.5), REFERENCE)
        memory = inline.submit(memory, inputs, k == 0)
        value = worker.submit(value, inputs, k == 0)
    assert inline.memory(memory) is inline.solved_memory(memory) is memory and inline.plan(memory) is memory.plan
    pending = worker.plan(value)
    assert pending.pending and pending.start_time == 3 / params.rate and not value.done()
    assert worker.memory(value).plan == memory.plan and worker.memory(value).ticks == memory.ticks == 4
    assert worker.solved_memory(value) is worker.memory(value)
    assert worker.plan(value) is worker.memory(value).plan and not worker.plan(value).pending
    assert worker.worker().alive
    worker.worker().close()


def test_a_failed_worker_hands_its_ticks_to_the_inline_solve(model, caplog):
    inline = HybridMpc(model, WALL, CONTACT, HYBRID)
    executor = WorkerExecutor()
    system = HybridMpc(model, WALL, CONTACT, HYBRID, executor)  # kept: its executor refers to it weakly
    expected = value = HybridMemory()
    for k in range(3):
        expected = inline.advance(expected, hybrid_inputs(model, k / HYBRID.rate), k == 0)
        value = executor.submit(value, hybrid_inputs(model, k / HYBRID.rate), k == 0)
    executor.memory(value)
    worker = executor.worker()
    worker._process.kill()
    worker._process.wait()
    with caplog.at_level(logging.ERROR, logger="wallbounce.mpc"):
        for k in range(3, 6):
            expected = inline.advance(expected, hybrid_inputs(model, k / HYBRID.rate))
            value = executor.submit(value, hybrid_inputs(model, k / HYBRID.rate), False)
            executor.memory(value)  # the first one finds the worker gone
    assert "the MPC worker failed" in caplog.text and not worker.alive and system.executor() is executor
    assert type(value) is HybridMemory  # solved here since
    assert (value.ticks, value.failures, value.rejected) == (expected.ticks, expected.failures, expected.rejected)
    # Not bit for bit: this process's QP solver has not seen the worker's earlier QPs, and with one SQP
    # step a tick the difference persists (a few g m/s on momenta of 10 kg m/s).
    np.testing.assert_allclose(value.plan.states, expected.plan.states, atol=2e-2)


def test_plan_latency_opens_a_pending_plan_from_a_worker_only_when_due(model):
    mpc = HybridMpc(model, WALL, CONTACT, HYBRID, WorkerExecutor())
    executor = mpc.executor()
    future = executor.submit(mpc.initial_memory(), hybrid_inputs(model, 0.0), True)
    pending = executor.plan(future)
    assert pending.pending and pending.start_time == 0.0
    latency = PlanLatency(1e-3, fixed_latency=0.02)
    context = latency.CreateDefaultContext()
    latency.GetInputPort("statistics").FixValue(context, np.zeros(STATISTICS_SIZE))
    latency.GetInputPort("plan").FixValue(context, AbstractValue.Make(pending))
    simulator = Simulator(latency, context)
    simulator.AdvanceTo(0.0195)
    assert latency.get_output_port().Eval(context).num_knots == 0
    assert not future.done()  # queued unopened: nothing waited for the worker
    simulator.AdvanceTo(0.0205)
    released = latency.get_output_port().Eval(context)
    assert future.done() and type(released) is Plan and not released.pending
    assert released == future.result().plan and released.num_knots == 11


def test_a_plan_is_its_own_result():
    plan = Plan.empty()
    assert not plan.pending and plan.result() is plan


def test_a_system_is_rebuilt_for_its_worker_from_its_recipe(model):
    mpc = HybridMpc(model, WALL, CONTACT, HYBRID, WorkerExecutor())
    cls, arguments = mpc.worker_recipe()
    assert cls is HybridMpc and all(a is b for a, b in zip(arguments, (mpc.problem.model, WALL, CONTACT, HYBRID)))
    rebuilt = cls(*arguments)
    assert isinstance(rebuilt.executor(), InlineExecutor)
    assert [type(v) for v in rebuilt.shared_values()] == [type(v) for v in mpc.shared_values()]
    assert all(a is b for a, b in zip(arguments, mpc.shared_values()))  # the arguments first, themselves


@pytest.mark.parametrize("cls", [HybridMpc, ContactImplicitMpc])
def test_a_system_rebuilt_from_its_pickled_recipe_sees_its_obstacles_from_their_appear_times(model, cls):
    """The recipe as a worker gets it (pickled): the rebuilt MPC's environment has the obstacle and its
    appear time, and its ticks before and after that time give the same plans as the original's;
    after it they differ from those of an MPC without the obstacle (the plan keeps clear of it)."""
    import pickle

    from pydrake.math import RigidTransform

    from wallbounce.contact.geometry import ContactShape

    pillar = ContactShape.at("cylinder", (0.08, 2.0), RigidTransform([0.3, 0.0, 1.0]))  # 0.1 m ahead of the column
    environment = Environment(WALL.walls, [(pillar, 0.05)])
    params = HYBRID if cls is HybridMpc else None
    original = cls(model, environment, CONTACT, params, WorkerExecutor())
    rebuilt_cls, arguments = pickle.loads(pickle.dumps(original.worker_recipe()))
    rebuilt = rebuilt_cls(*arguments)
    assert rebuilt.problem.environment.obstacles == [(pillar, 0.05)]
    without = cls(model, WALL, CONTACT, params)
    x0 = srb.upright_states(model, [0.0, 0.0], [0.5, 0.0])[0]
    reference = hold_position([0.3, 0.0])
    ports = {"schedule": ContactSchedule(), "draft": None} if cls is HybridMpc else {}
    for time, differs in ((0.0, False), (0.1, True)):
        inputs = TickInputs(time, x0, reference, ports)
        plans = [system.advance(system.initial_memory(), inputs, converge=True).plan for system in
                 (original, rebuilt, without)]
        np.testing.assert_array_equal(plans[0].states, plans[1].states)
        assert (not np.array_equal(plans[0].states, plans[2].states)) == differs, time


def test_an_executor_serves_one_system(model):
    executor = InlineExecutor()
    system = HybridMpc(model, WALL, executor=executor)
    assert system.executor() is executor and executor.system() is system
    with pytest.raises(ValueError, match="already serves"):
        ContactImplicitMpc(model, WALL, executor=executor)
    with pytest.raises(RuntimeError, match="serves no MPC system"):
        WorkerExecutor().submit(HybridMemory(), None, False)
