"""The MPC LeafSystem base both MPCs derive from: its tick (a periodic unrestricted update), the rules
for failed solves and rejected inputs, and its statistics. Where a tick is solved is its executor's
business (wallbounce.mpc.executors)."""

import dataclasses
import itertools
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, InputPort, LeafSystem, OutputPort

from wallbounce.model import layout
from wallbounce.mpc.executors import InlineExecutor, MpcExecutor
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.reference import Reference
from wallbounce.mpc.tracking import MpcParams, reference_states, warm_start
from wallbounce.optim.exact import EXACT_SOLVERS, solve_exact
from wallbounce.optim.problem import StepInfo
from wallbounce.optim.sqp import QP_SOLVERS, RealTimeSqp

_log = logging.getLogger("wallbounce.mpc")


# Layout of the statistics output port.
STATISTICS_SIZE = 8


STAT_TICK, STAT_SOLVE_TIME, STAT_ITERATIONS, STAT_QP_ITERATIONS, STAT_STATUS, STAT_COST, STAT_FAILURES, \
    STAT_REJECTED = range(STATISTICS_SIZE)


# STATUS_RELAXED: solved with rows relaxed (an elastic solve, whose plan carries Plan.relaxation or
# Plan.clearance_relaxation).
STATUS_SOLVED, STATUS_FAILED, STATUS_REJECTED, STATUS_RELAXED = 0, 1, 2, 3


@dataclasses.dataclass
class MpcMemory:
    """The MPC system's abstract state: the current plan and the counters. A tick replaces fields of
    its own copy and never changes an array or plan in place, so copies may share them. An MPC that
    keeps more from tick to tick subclasses it (`MpcSystem.initial_memory`)."""

    plan: Plan | None = None
    status: int = STATUS_SOLVED  # of the last tick
    ticks: int = 0
    total_solve_time: float = 0.0  # wall time of all solves so far, s
    failures: int = 0
    rejected: int = 0
    relaxed: int = 0  # ticks whose plan relaxed its rows (Plan.relaxation, clearance_relaxation), solved nonetheless
    max_relaxation: float = 0.0  # the largest |relaxation| of any such plan so far (the rows' units)
    last_info: StepInfo | None = None
    last_x0: np.ndarray | None = None  # the state the last solve started from

    @property
    def statistics(self) -> np.ndarray:
        """The statistics output's values (see MpcSystem); zeros before the first tick."""
        info = self.last_info
        if not self.ticks:
            return np.zeros(STATISTICS_SIZE)
        return np.array([self.ticks, info.solve_time if info else 0.0, info.iterations if info else 0,
                         info.qp_iterations if info else 0, self.status, info.cost if info else np.nan,
                         self.failures, self.rejected])

    def __deepcopy__(self, memo) -> "MpcMemory":
        # Drake clones a Python abstract state by deep copy around every unrestricted update; a deep
        # copy of the plan (and a subclass's schedule and guesses) is costly, and sharing them is safe.
        return dataclasses.replace(self)


@dataclasses.dataclass(frozen=True)
class TickInputs:
    """What a tick reads from the MPC's input ports: the time (s), x (16), the reference (None when
    unconnected), and a subclass's own inputs by name. Values, so that a worker process can be sent them."""

    time: float
    x0: np.ndarray
    reference: Reference | None
    ports: dict = dataclasses.field(default_factory=dict)


class MpcSystem(LeafSystem):
    """Base of both MPC LeafSystems: a periodic (and initialization) unrestricted update that solves the
    problem from the current state and reference and stores the plan in abstract state.

    Input ports: x (16, layout.STATE_SIZE); reference (abstract Reference); subclasses add more.
    Output ports: `plan_port_name` (abstract Plan); statistics (8): [tick index, solve time (s),
    SQP iterations, QP iterations, status (0 solved, 1 failed: previous plan kept, 2 input rejected,
    3 solved with relaxed rows), cost, failures so far, rejected inputs so far].
    A solve that fails from its warm start (the previous plan, or a subclass's) is retried once from a
    cold start from x0 (`tracking.warm_start` without a plan); one that fails from that too keeps
    the previous plan (plans are in absolute time, so it is shifted by being read later) and is
    counted; a non-finite state is rejected the same way and never solved from.

    Each tick (`advance`) is solved by the system's executor (wallbounce.mpc.executors; default
    InlineExecutor: here, at the tick), which decides what the abstract state holds: the MpcMemory, or
    a stand-in for it while the tick is being solved elsewhere (the plan output is then a pending
    stand-in, see Plan). `memory()` and the statistics output wait for the latest tick. An executor
    solving in a worker process rebuilds the system there from `worker_recipe()`; the worker's
    problem, not `problem`, is then the one each tick sets up.

    Subclasses implement `make_plan` and `rebuild_arguments`, and may override the hooks of a tick
    (`read_ports`, `knot_times`, `prepare`, `warm_start`, `solve`) and `initial_memory`.
    """

    def __init__(self, problem, params: MpcParams, plan_port_name: str, executor: MpcExecutor | None = None):
        super().__init__()
        self.params = params
        self.problem = problem
        if params.solver not in (*QP_SOLVERS, *EXACT_SOLVERS):
            raise ValueError(f"unknown MPC solver '{params.solver}'")
        self._sqp = RealTimeSqp(problem, params.sqp, params.solver) if params.solver in QP_SOLVERS else None
        # Taken now, before any tick replaces a member of the problem: a worker's system, built from
        # `worker_recipe()`, has equal values in the same order.
        self._shared_values = _members(self.rebuild_arguments(), vars(problem).values())
        self._executor = executor if executor is not None else InlineExecutor()
        self._executor.bind(self)
        self._x = self.DeclareVectorInputPort("x", layout.STATE_SIZE)
        self._reference = self.DeclareAbstractInputPort("reference", AbstractValue.Make(_NO_REFERENCE))
        self._memory = self.DeclareAbstractState(AbstractValue.Make(self.initial_memory()))
        period = 1.0 / params.rate
        # The first periodic tick one period after the initialization solve, not at the same instant.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, period, self._tick)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        if self._executor.poll_period:  # results that arrive between ticks are taken this often
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._executor.poll_period, 0.0, self._poll)
        state_only = {self.abstract_state_ticket(self._memory)}
        self._plan_port_name = plan_port_name
        self.DeclareAbstractOutputPort(plan_port_name, lambda: AbstractValue.Make(_EMPTY_PLAN), self._output_plan,
                                       prerequisites_of_calc=state_only)
        self.DeclareVectorOutputPort("statistics", STATISTICS_SIZE, self._output_statistics,
                                     prerequisites_of_calc=state_only)

    def get_x_input_port(self) -> InputPort:
        """The `x` input port: the MPC state x (16, model.layout) a tick starts from."""
        return self.GetInputPort("x")

    def get_reference_input_port(self) -> InputPort:
        """The `reference` input port: the full-state reference (abstract Reference)."""
        return self.GetInputPort("reference")

    def get_plan_output_port(self) -> OutputPort:
        """The plan output port (named by the subclass: `plan`, `draft_plan`): the plan of the latest
        solved tick (abstract Plan; a pending one while an executor solves it elsewhere)."""
        return self.GetOutputPort(self._plan_port_name)

    def get_statistics_output_port(self) -> OutputPort:
        """The `statistics` output port: [tick, solve time (s), SQP iterations, QP iterations, status, cost, failures, rejected] (8)."""
        return self.GetOutputPort("statistics")

    def executor(self) -> MpcExecutor:
        """The executor that solves this system's ticks."""
        return self._executor

    def rebuild_arguments(self) -> tuple:
        """Subclasses: the constructor arguments that build this system again (with the default
        executor), e.g. in a worker process; called by the base constructor, after `problem` and
        `params` are set."""
        raise NotImplementedError

    def worker_recipe(self) -> tuple:
        """(class, constructor arguments) that build this system again, for a worker process."""
        return type(self), self.rebuild_arguments()

    def initial_memory(self) -> MpcMemory:
        """The abstract state before the first tick; a subclass keeping more returns its MpcMemory subclass."""
        return MpcMemory()

    def memory(self, context) -> MpcMemory:
        """The MpcMemory after the latest tick (waiting for its executor to solve it)."""
        return self._executor.memory(self._state_value(context))

    def solved_memory(self, context) -> MpcMemory:
        """The MpcMemory of the latest tick solved so far, never waiting (for monitoring)."""
        return self._executor.solved_memory(self._state_value(context))

    def _state_value(self, context):
        return context.get_abstract_state(self._memory).get_value()

    def _output_plan(self, context, output):
        plan = self._executor.plan(self._state_value(context))
        output.set_value(plan if plan is not None else _EMPTY_PLAN)

    def _output_statistics(self, context, output: BasicVector):
        output.SetFromVector(self.memory(context).statistics)

    def tick_inputs(self, context) -> TickInputs:
        reference = self._reference.Eval(context) if self._reference.HasValue(context) else None
        return TickInputs(context.get_time(), np.array(self._x.Eval(context)), reference, self.read_ports(context))

    def read_ports(self, context) -> dict:
        """Subclasses: their own input ports' values for TickInputs.ports."""
        return {}

    def knot_times(self, inputs: TickInputs) -> np.ndarray:
        """The N+1 knot times of this tick's solve: uniform over the horizon by default."""
        return inputs.time + self.params.dt * np.arange(self.params.num_intervals + 1)

    def prepare(self, inputs: TickInputs, times: np.ndarray) -> None:
        """Subclasses: set their own inputs into the problem before a solve (e.g. the schedule)."""

    def warm_start(self, inputs: TickInputs, memory: MpcMemory, times):
        """(states, inputs) to start this tick's solve from; may note what it used in `memory` (this
        tick's copy). Default: the previous plan at the new knots, or x0 coasting."""
        return warm_start(memory.plan, times, inputs.x0, self.problem.num_inputs, self.problem)

    def make_plan(self, times, states, inputs) -> Plan:
        raise NotImplementedError

    def solve(self, x0, states, inputs, memory: MpcMemory, converge: bool = False,
              iterations: int | None = None):
        """This tick's solve: the exact path, or SQP steps (`iterations`, default the configured number;
        to convergence with `converge`)."""
        if self._sqp is None:
            return solve_exact(self.problem, x0, states, inputs, self.params.solver)
        if converge:
            return self._sqp.solve_to_convergence(x0, states, inputs, tolerance=1e-4,
                                                  max_iterations=self.params.initial_iterations)
        return self._sqp.step(x0, states, inputs, iterations=iterations)

    def _initialize(self, context, state):
        # No previous plan to start from: iterate to convergence once, then one step per tick.
        self._tick(context, state, converge=True)

    def _tick(self, context, state, converge: bool = False):
        value = self._executor.submit(self._state_value(context), self.tick_inputs(context), converge)
        state.get_mutable_abstract_state(self._memory).set_value(value)

    def _poll(self, context, state):
        # From the state being updated, not the context's: a tick at the same instant may have set it.
        held = state.get_mutable_abstract_state(self._memory)
        held.set_value(self._executor.poll(held.get_value()))

    def shared_values(self) -> list:
        """What this system and one rebuilt from `worker_recipe()` both hold, equal, and never change
        (the rebuild arguments and the problem's members as constructed), which messages between them
        refer to."""
        return self._shared_values

    def advance(self, previous: MpcMemory, inputs: TickInputs, converge: bool = False) -> MpcMemory:
        """One tick: the memory after solving from `inputs`, continuing from `previous` (not changed)."""
        memory = dataclasses.replace(previous)
        memory.ticks += 1
        x0 = inputs.x0
        status, info = STATUS_SOLVED, None
        if not np.all(np.isfinite(x0)) or inputs.reference is None:
            memory.rejected += 1
            status = STATUS_REJECTED
            _log.error("%s: rejected tick at t = %.3f s (non-finite state or no reference); plan kept",
                       self.get_name(), inputs.time)
        else:
            times = self.knot_times(inputs)
            self.problem.set_reference(reference_states(inputs.reference, times, x0[layout.YAW]))
            self.problem.set_time(inputs.time)
            self.prepare(inputs, times)
            guess_x, guess_u = self.warm_start(inputs, memory, times)
            x, u, info = self.solve(x0, guess_x, guess_u, memory, converge)
            if not _solved(info, x, u) and memory.plan is not None and memory.plan.num_knots:
                # The warm start can be what fails: a plan whose states ran away (full real-time
                # steps on a falling robot's QPs) linearises into dynamics too large for any QP
                # solver in double precision; a plan made before a strike moved the robot no longer
                # fits the state. Every later tick would start from the same plan again (it is kept).
                # A cold start from x0 linearises where the robot is; the tick's time counts both.
                _log.warning("%s: solve failed at t = %.3f s (%s); retried from a cold start",
                             self.get_name(), inputs.time, info.status)
                cold_x, cold_u = warm_start(None, times, x0, self.problem.num_inputs, self.problem)
                spent = info.solve_time
                x, u, info = self.solve(x0, cold_x, cold_u, memory, converge)
                info.solve_time += spent
            if _solved(info, x, u):
                memory.plan = self.make_plan(times, x, u)
                relaxations = [r for r in (memory.plan.relaxation, memory.plan.clearance_relaxation)
                               if r is not None and np.any(r)]
                if relaxations:
                    memory.relaxed += 1
                    memory.max_relaxation = max(memory.max_relaxation, *(float(np.abs(r).max()) for r in relaxations))
                    status = STATUS_RELAXED
            else:
                memory.failures += 1
                status = STATUS_FAILED
                _log.warning("%s: solve failed at t = %.3f s (%s); previous plan kept",
                             self.get_name(), inputs.time, info.status)
        memory.last_info, memory.last_x0, memory.status = info, x0.copy(), status
        memory.total_solve_time += info.solve_time if info else 0.0
        return memory


def _solved(info, x, u) -> bool:
    """A solve that succeeded with a finite trajectory."""
    return bool(info.success and np.all(np.isfinite(x)) and np.all(np.isfinite(u)))


def _members(*groups) -> list:
    """The values of the groups, and of the tuples among them, each object once, in order."""
    values, seen = [], set()
    for value in itertools.chain(*groups):
        for member in (value, *(value if type(value) is tuple else ())):
            if id(member) not in seen:
                seen.add(id(member))
                values.append(member)
    return values


_NO_REFERENCE = Reference(np.zeros(1), np.zeros((1, layout.STATE_SIZE)))


_EMPTY_PLAN = Plan.empty()
