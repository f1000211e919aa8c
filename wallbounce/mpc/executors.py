"""Where and when an MPC's ticks are solved: the executors behind MpcSystem.

The MPC system decides when a tick happens and what it is given (its TickInputs); its executor decides
where and when the tick is solved, and so what the system's abstract state holds after the tick:
  - `InlineExecutor`: solved in the simulating process at the tick; the state holds the MpcMemory
    (the reference behaviour; tests);
  - `WorkerExecutor`: solved in a worker process of its own (wallbounce.mpc.worker) while the
    simulation goes on; the state holds a MemoryFuture, and the plan output is a PendingPlan until
    something waits for it (PlanLatency, when the plan is due after its fixed latency).
  - `AsyncExecutor`: solved on the wall clock in a worker process of its own (wallbounce.mpc.async_worker)
    from the newest state whenever the worker is free; the state holds an AsyncValue, the newest
    memory received so far, and nothing ever waits for a tick (the robot, real-time simulation).

One executor serves one system, which binds it in its constructor (`MpcSystem(executor=...)`).
"""

from __future__ import annotations

import dataclasses
import weakref

from wallbounce.mpc.async_worker import AsyncWorker
from wallbounce.mpc.worker import MemoryFuture, MpcWorker, PendingPlan, check_niceness, resolved

# s: how long an asynchronous worker may take to start (a new interpreter builds its system) or to
# solve its first tick (it loads, or on a cold cache compiles, the compiled code: tens of seconds on a
# busy host).
WORKER_TIMEOUT = 300.0


class MpcExecutor:
    """The interface: a tick submitted with the state value it continues from gives the state value
    after it; `memory`, `solved_memory` and `plan` read a state value. A state value is whatever
    `submit` returned (or the system's initial MpcMemory). The base class's readers serve executors
    whose state values are MpcMemory.

    `poll_period` (s), when set: the system also calls `poll` on its state value that often (an
    executor whose results arrive between ticks)."""

    poll_period: float | None = None

    def __init__(self):
        self._system = None  # weakref to the bound MpcSystem (pydrake keeps LeafSystems alive)

    def bind(self, system) -> None:
        """Called by `system`'s constructor; an executor serves one system only."""
        if self._system is not None:
            raise ValueError(f"this {type(self).__name__} already serves another MPC system")
        self._system = weakref.ref(system)

    def system(self):
        """The bound MpcSystem."""
        if self._system is None or self._system() is None:
            raise RuntimeError(f"this {type(self).__name__} serves no MPC system")
        return self._system()

    def submit(self, previous, inputs, converge: bool):
        """The state value after the tick of `inputs` (TickInputs), continuing from the state value
        `previous` (not changed); `converge`: solve to convergence (the initialization tick)."""
        raise NotImplementedError

    def poll(self, value):
        """The state value with the results arrived since (for executors with a `poll_period`)."""
        return value

    def memory(self, value):
        """The MpcMemory of a state value, waiting for its tick to be solved if need be."""
        return value

    def solved_memory(self, value):
        """The MpcMemory of the latest tick solved so far in the chain ending at `value`, never waiting
        (for monitoring)."""
        return value

    def plan(self, value):
        """The plan output's value for a state value: its Plan (None when it has none yet), or a
        pending stand-in (`pending` True, see Plan) for the plan of a tick still being solved."""
        return value.plan


class InlineExecutor(MpcExecutor):
    """Each tick solved in this process when it happens (MpcSystem.advance): the state holds its
    MpcMemory. The default."""

    def submit(self, previous, inputs, converge: bool):
        return self.system().advance(previous, inputs, converge)


class WorkerExecutor(MpcExecutor):
    """Each tick solved, in order, by an MpcWorker: a process of its own holding the same system,
    rebuilt from `MpcSystem.worker_recipe()`, with equal `shared_values()` (checked on its start).

    The state holds a MemoryFuture per tick (the memory itself once the worker has failed: its ticks
    and all later ones are then solved in this process, with an error logged). A plan is waited for
    only when something reads it: `memory`, or a PendingPlan's `result()`. For reproducible runs the
    plans must take effect a fixed latency after their ticks (PlanLatency with `fixed_latency`), not
    after the measured solve time, which a worker's statistics give only once the tick is solved.
    """

    def __init__(self):
        super().__init__()
        self._worker = None  # weakref to the newest MpcWorker: the futures in the contexts keep it alive

    def worker(self) -> MpcWorker | None:
        """The newest worker process of this executor (None before its first tick)."""
        return self._worker() if self._worker is not None else None

    def submit(self, previous, inputs, converge: bool):
        return self._worker_for(previous).submit(previous, inputs, converge)

    def _worker_for(self, previous) -> MpcWorker:
        """The worker of the state's chain of futures, else the newest one still alive, else a new one."""
        if isinstance(previous, MemoryFuture):
            return previous.worker
        worker = self.worker()
        if worker is None:
            system = self.system()
            worker = MpcWorker(system.worker_recipe(), weakref.WeakMethod(system.advance), system.get_name(),
                               system.shared_values())
            self._worker = weakref.ref(worker)
        return worker

    def memory(self, value):
        return resolved(value)

    def solved_memory(self, value):
        while isinstance(value, MemoryFuture) and not value.done():
            value = value.parent  # a pending tick keeps the value it continues from
        return resolved(value)

    def plan(self, value):
        if isinstance(value, MemoryFuture) and not value.done():
            return PendingPlan(value)
        return resolved(value).plan


@dataclasses.dataclass(frozen=True)
class AsyncValue:
    """An AsyncExecutor's state value: the newest MpcMemory received in its worker's chain `chain`
    (or the memory the chain started from). A value: Drake's copies of the state share it."""

    memory: object
    chain: int

    def __deepcopy__(self, memo) -> "AsyncValue":
        return self


class AsyncExecutor(MpcExecutor):
    """Each tick handed to an AsyncWorker (a process of its own, rebuilt from `worker_recipe()`)
    without waiting; the state holds the newest memory received so far (an AsyncValue), so the plan
    output is the newest plan that has arrived, stamped with the time of the state it started from.
    Results are taken at each tick and, with `poll_period` (s), that often in between, so a plan is
    applied from the first tick or poll after it arrives. PlanLatency has no place after it: its plans are as late as the
    wall clock makes them, which is the point (their age is bounded by control.plan_age).

    Not reproducible: what a run does depends on how fast the worker solves. A context whose state
    value is not of the worker's current chain (a new simulator or session: its initial MpcMemory)
    starts a new chain from that value; contexts are served one at a time. Call `start` before the
    first tick (a new interpreter takes seconds) and `close` at the end (else: at exit). The worker
    runs `niceness` (0-19) below this process (scenario `latency.worker_niceness`).
    """

    def __init__(self, poll_period: float | None = None, niceness: int = 0):
        super().__init__()
        if poll_period is not None and not poll_period > 0:
            raise ValueError(f"AsyncExecutor: poll_period must be positive, got {poll_period}")
        check_niceness(niceness)  # here, not when the worker starts at the first tick
        self.poll_period = poll_period
        self.niceness = niceness
        self._worker: AsyncWorker | None = None
        self._newest: AsyncValue | None = None  # the newest value of the worker's current chain
        self._held = False  # between hold() and release()

    def worker(self) -> AsyncWorker | None:
        """The worker (None before `start` or the first tick)."""
        return self._worker

    def start(self, timeout: float = WORKER_TIMEOUT) -> bool:
        """Starts the worker process and waits (up to `timeout` s) until it has built its system;
        whether it has."""
        return self._live_worker().wait_ready(timeout)

    def warm_up(self, inputs, timeout: float = WORKER_TIMEOUT) -> bool:
        """Solves one tick of `inputs` (TickInputs: a representative state) to convergence from the
        system's initial memory, in a chain of its own, and waits (up to `timeout` s) for it: a
        worker's first tick loads or compiles its compiled code (seconds), which a run's first
        ticks then need not wait for. The next tick of any context starts a new chain. Whether it
        was solved in time."""
        worker = self._live_worker()
        if not worker.wait_ready(timeout):
            return False
        worker.submit(inputs, True, restart=self.system().initial_memory())
        return worker.wait_idle(timeout)

    def close(self) -> None:
        """Stops the worker process; a later tick starts a new one."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def _live_worker(self) -> AsyncWorker:
        if self._worker is None:
            system = self.system()
            self._worker = AsyncWorker(system.worker_recipe(), system.get_name(), system.shared_values(),
                                       self.niceness)
            if self._held:
                self._worker.hold()
        return self._worker

    def hold(self) -> None:
        """Ticks submitted from now on are kept, not handed to the worker, until `release` (the
        hardware loop: its command is published first, AsyncWorker.hold)."""
        self._held = True
        if self._worker is not None:
            self._worker.hold()

    def release(self) -> None:
        """Hands the tick kept since `hold` to the worker (if it is free; else when it is)."""
        self._held = False
        if self._worker is not None:
            self._worker.release()

    def submit(self, previous, inputs, converge: bool):
        worker = self._live_worker()
        if isinstance(previous, AsyncValue) and previous.chain == worker.chain:
            worker.submit(inputs, converge)
        else:
            memory = self.memory(previous)
            worker.submit(inputs, converge, restart=memory)
            self._newest = AsyncValue(memory, worker.chain)
        return self.poll(self._newest)

    def poll(self, value):
        worker = self._worker
        if worker is None or not isinstance(value, AsyncValue) or value.chain != worker.chain:
            return value  # not the chain being served: nothing of it arrives
        memory = worker.receive()
        if memory is not None:
            self._newest = AsyncValue(memory, worker.chain)
        return self._newest

    def memory(self, value):
        return value.memory if isinstance(value, AsyncValue) else value

    def solved_memory(self, value):
        return self.memory(value)

    def plan(self, value):
        return self.memory(value).plan
