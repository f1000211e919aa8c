"""An MPC's ticks solved in a worker process while the simulation goes on.

A plan that takes effect a fixed latency after its tick is not needed before then, and the next tick
needs only the previous tick's memory (its warm start), which the worker keeps. So `MpcWorker` runs
the ticks of one MpcSystem in order in a process of its own, and (through the system's
WorkerExecutor, wallbounce.mpc.executors) the system's state holds a `MemoryFuture` per tick: the
simulation blocks on a tick only when something reads its result (the latency system when the plan
is due, or `MpcSystem.memory`). The worker holds the same system, rebuilt from its
`MpcSystem.worker_recipe()`, and solves the same ticks in the same order from the same memories, so a
run gives the results it gives with every tick solved in this process.

If the worker dies or stops answering, the ticks it had are solved again in this process and every
later one too, with an error logged: the simulation goes on, only slower.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import io
import itertools
import logging
import os
import pickle
import select
import socket
import struct
import subprocess
import sys
import time
import traceback
import weakref
from multiprocessing.connection import Connection
from pathlib import Path

from wallbounce.mpc.plan import Plan

_log = logging.getLogger("wallbounce.mpc")

# A tick's result not received after this long (s) means the worker hangs: its ticks are solved here.
RESULT_TIMEOUT = 120.0


# What a process's messages may refer to instead of copying (see `SharingChannel`), by channel key:
# in each process, that process's own objects.
_SHARED: dict[str, list] = {}


def _shared_value(key: str, index: int):
    return _SHARED[key][index]


class _SharingPickler(pickle.Pickler):
    def __init__(self, file, key: str, index: dict):
        super().__init__(file, pickle.HIGHEST_PROTOCOL)
        self._key, self._index = key, index

    def reducer_override(self, obj):
        # Called for every object but a few builtin types (ints, floats, strings, tuples, lists, dicts).
        i = self._index.get(id(obj))
        return NotImplemented if i is None else (_shared_value, (self._key, i))


class SharingChannel:
    """A connection between an MPC system and its worker whose messages refer to the objects both
    processes hold (`MpcSystem.shared_values`: its model, walls, parameters, its problem's constants),
    equal and never changed, by their index instead of copying them: a tick's memory holds a plan and
    a shallow copy of the problem, whose constants would otherwise be pickled and unpickled at every
    tick."""

    def __init__(self, connection: Connection, key: str, shared):
        self._connection, self._key = connection, key
        _SHARED[key] = list(shared)
        self._index = {id(value): i for i, value in enumerate(_SHARED[key])}
        # One poll object for the channel's life: Connection.poll builds a selector at every call,
        # which cost more than the rest of a loop's check for a plan (tens of microseconds).
        self._poller = select.poll()
        self._poller.register(connection.fileno(), select.POLLIN)

    def send(self, message) -> None:
        buffer = io.BytesIO()
        buffer.write(bytes(4))  # room for the length
        _SharingPickler(buffer, self._key, self._index).dump(message)
        # Connection's framing (a big-endian length, then the bytes), written at once: its send_bytes
        # writes the two apart above 16 KB (a hybrid memory is), and a reader that saw the length
        # would wait in recv for the writer to be scheduled again.
        frame = buffer.getbuffer()
        frame[:4] = struct.pack("!i", len(frame) - 4)
        while len(frame):
            frame = frame[os.write(self._connection.fileno(), frame):]

    def recv(self):
        return pickle.loads(self._connection.recv_bytes())

    def poll(self, timeout: float | None) -> bool:
        """Whether a message (or the end of the connection) can be read, waiting up to `timeout` s
        (None: until one can)."""
        return bool(self._poller.poll(None if timeout is None else 1e3 * timeout))

    def close(self) -> None:
        _SHARED.pop(self._key, None)
        self._connection.close()


class SAME:
    """In a tick sent to a worker, an input value it already has (a class: pickled by reference, so
    it is itself again on the other side)."""


class WorkerError(RuntimeError):
    """A tick raised an exception in the worker; its message holds the worker's traceback."""


class MemoryFuture:
    """The MpcMemory of a tick being solved by an MpcWorker. `time` (s) is the tick's time; `result()`
    waits for the memory. Shared, not copied, by Drake's copies of the state that holds it."""

    def __init__(self, worker: MpcWorker, job: int, time_now: float, parent, inputs, converge: bool):
        self.worker, self.job, self.time = worker, job, time_now
        # What the tick needs to be solved again here if the worker fails; dropped once it has a result,
        # so that futures do not keep the whole chain of their predecessors alive.
        self.parent, self.inputs, self.converge = parent, inputs, converge
        self._memory = None
        self._error: str | None = None

    def done(self) -> bool:
        return self._memory is not None or self._error is not None

    def result(self):
        if not self.done():
            self.worker.wait(self)
        if self._error is not None:
            raise WorkerError(f"the MPC tick at t = {self.time:.4f} s failed in its worker:\n{self._error}")
        return self._memory

    def _set(self, memory=None, error: str | None = None) -> None:
        self._memory, self._error = memory, error
        self.parent = self.inputs = None

    def __deepcopy__(self, memo) -> MemoryFuture:
        return self


def resolved(value):
    """The MpcMemory of a state value: the value itself, or its future's result."""
    return value.result() if isinstance(value, MemoryFuture) else value


class PendingPlan:
    """The plan of a tick still being solved, in an MPC's plan output (the stand-in of Plan's contract):
    `pending` is True and its `start_time` (the tick's time, s) is known now; `result()` waits for the
    Plan, and any other attribute is the Plan's. An empty Plan when the tick left the MPC with no plan
    (its first solves failed)."""

    pending = True

    def __init__(self, future: MemoryFuture):
        self._future = future
        self.start_time = future.time

    def result(self):
        plan = self._future.result().plan
        return plan if plan is not None else Plan.empty()

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.result(), name)

    def __deepcopy__(self, memo) -> PendingPlan:
        return self


class MpcWorker:
    """A process that solves one MpcSystem's ticks in order (see the module docstring); it ends when
    this object is deleted, or on `close`.

    `recipe` (class, constructor arguments: `MpcSystem.worker_recipe()`) rebuilds the system there
    (with the default, inline executor); `advance(memory, inputs, converge)` (a WeakMethod) is the
    system's own tick, the fallback here.
    """

    def __init__(self, recipe, advance, name: str, shared):
        """`shared`: the system's `shared_values()`, which the worker's rebuilt system must give again
        (its first message says what it holds; a mismatch fails the worker)."""
        self._advance = advance
        self._name = name
        self._process, self._connection = start_worker_process(recipe, shared, ORDERED)
        self._shared_types = type_names(shared)
        # The process lives as long as this object: as long as a context's state holds a future of it
        # (pydrake keeps LeafSystems alive, so their deletion cannot end it).
        self._finalizer = weakref.finalize(self, close_worker_process, self._process, self._connection)
        self._jobs = itertools.count(1)
        self._pending: collections.OrderedDict[int, MemoryFuture] = collections.OrderedDict()
        # Jobs whose futures are gone, so the worker may drop their memories (appended by finalizers).
        self._forget: collections.deque[int] = collections.deque()
        self.alive = True
        self.wait_time = 0.0  # s spent here blocked on results
        self._sent: dict = {}  # the reference and port values of the last tick sent, by name

    def submit(self, previous, inputs, converge: bool):
        """This tick, continuing from the state value `previous` (an MpcMemory or a MemoryFuture of this
        worker's): a MemoryFuture, or the memory itself once the worker has failed."""
        if not self.alive:
            return self._advance()(resolved(previous), inputs, converge)
        # The worker keeps the memory of every tick whose future is still alive, as `previous` is.
        known = isinstance(previous, MemoryFuture) and previous.worker is self
        job = next(self._jobs)
        future = MemoryFuture(self, job, inputs.time, previous, inputs, converge)
        forget = [self._forget.popleft() for _ in range(len(self._forget))]
        message = (job, previous.job if known else 0, None if known else resolved(previous), compact(inputs, self._sent),
                   converge, forget)
        try:
            self._connection.send(message)
        except (OSError, ValueError) as error:
            self._fail(f"sending a tick failed: {error}")
            return self._advance()(resolved(previous), inputs, converge)
        self._pending[job] = future
        weakref.finalize(future, self._forget.append, job)
        return future


    @property
    def pid(self) -> int:
        return self._process.pid

    def wait(self, future: MemoryFuture) -> None:
        """Receives results, in the order the ticks were sent, until `future` has one."""
        start = time.monotonic()
        deadline = start + RESULT_TIMEOUT
        try:
            self._receive_until(future, deadline)
        finally:
            self.wait_time += time.monotonic() - start

    def _receive_until(self, future: MemoryFuture, deadline: float) -> None:
        while not future.done():
            if not self.alive:  # the fallback solved every pending tick
                raise RuntimeError(f"{self._name}: tick {future.job} was not sent to a live worker")
            if self._connection.poll(0.1):
                try:
                    job, ok, payload = self._connection.recv()
                except (EOFError, OSError) as error:
                    self._fail(f"its connection closed ({error!r})")
                    continue
                if job == 0:  # the worker's first message: what its shared values are
                    if payload != self._shared_types:
                        self._fail(f"its system's shared values differ from this one's: {payload}")
                    continue
                received = self._pending.pop(job)
                received._set(payload, None) if ok else received._set(None, payload)
            elif self._process.poll() is not None:
                self._fail(f"it exited with code {self._process.returncode}")
            elif time.monotonic() > deadline:
                self._fail(f"no result for {RESULT_TIMEOUT:g} s")

    def _fail(self, reason: str) -> None:
        _log.error("%s: the MPC worker failed (%s); its %d pending ticks and all later ones are solved "
                   "in this process", self._name, reason, len(self._pending))
        self.alive = False
        if self._process.poll() is None:
            self._process.kill()
        pending, self._pending = self._pending, collections.OrderedDict()
        for future in pending.values():  # oldest first: each one's parent is solved before it
            future._set(self._advance()(resolved(future.parent), future.inputs, future.converge))

    def close(self) -> None:
        """Stops the process (pending ticks are dropped)."""
        self.alive = False
        self._finalizer()


_channels = itertools.count()


# How a worker process serves its ticks: in order, each from the memory it names (MpcWorker); or from
# its own latest memory, the newest inputs only (wallbounce.mpc.async_worker).
ORDERED, NEWEST = "ordered", "newest"


def start_worker_process(recipe, shared, mode: str, niceness: int = 0) -> tuple[subprocess.Popen, SharingChannel]:
    """A worker process serving `mode` for the system of `recipe` ((class, constructor arguments)),
    and the channel to it, whose messages refer to `shared` (the system's `shared_values()`). The
    worker's first message is (0, True, `type_names` of its own shared values). `niceness` (0-19) is
    added to this process's nice value in the worker (a lower priority; SCHED_BATCH in any case)."""
    check_niceness(niceness)
    # A new interpreter running this module, not multiprocessing: its spawn and forkserver methods
    # would run the user's main script again in the worker, and fork would copy threads' locks.
    ours, theirs = socket.socketpair()
    package_root = str(Path(__file__).resolve().parents[2])  # the folder holding wallbounce/
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [package_root, *filter(None, [os.environ.get("PYTHONPATH")])]))
    level = logging.getLogger("wallbounce").getEffectiveLevel()
    process = subprocess.Popen(
        [sys.executable, "-m", "wallbounce.mpc.worker", str(theirs.fileno()), str(level)],
        pass_fds=[theirs.fileno()], env=environment, stdin=subprocess.DEVNULL,
        preexec_fn=functools.partial(_lower_priority, niceness))
    theirs.close()
    connection = Connection(ours.detach())
    key = f"{os.getpid()}.{next(_channels)}"
    connection.send((recipe, key, mode))
    return process, SharingChannel(connection, key, shared)


def check_niceness(niceness: int) -> None:
    """Raises ValueError unless `niceness` (the nice levels a worker runs below its parent) is in [0, 19]."""
    if not 0 <= niceness <= 19:
        raise ValueError(f"worker niceness must be in [0, 19], got {niceness}")


def compact(inputs, sent: dict):
    """The inputs with the reference and port values sent last time (`sent`, by name; updated) replaced
    by SAME: they change at the planner's and the contact-implicit MPC's rates, not every tick."""
    ports = {}
    for name, value in (("reference", inputs.reference), *inputs.ports.items()):
        ports[name] = SAME if name in sent and value is sent[name] else value
        sent[name] = value
    return dataclasses.replace(inputs, reference=ports.pop("reference"), ports=ports)


def expand(inputs, received: dict):
    """`compact`'s inverse on the worker's side: SAME replaced by the values received last (`received`,
    by name; updated)."""
    values = {"reference": inputs.reference, **inputs.ports}
    for name, value in values.items():
        values[name] = received[name] if value is SAME else value
    received.update(values)
    return dataclasses.replace(inputs, reference=values.pop("reference"), ports=values)


def type_names(values) -> list[str]:
    return [type(value).__qualname__ for value in values]


def _lower_priority(niceness: int) -> None:
    # A batch process does not preempt the process that wakes it: woken by each tick sent, a worker
    # of the usual policy preempted the simulation in the middle of its send (measured: 1 ms a send).
    os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    os.nice(niceness)


def close_worker_process(process: subprocess.Popen, connection: SharingChannel) -> None:
    """Asks the worker to end, waits a second, then kills it; closes the channel."""
    try:
        connection.send(None)
        process.wait(timeout=1.0)
    except (OSError, ValueError, subprocess.TimeoutExpired):
        pass
    if process.poll() is None:
        process.kill()
        process.wait()
    connection.close()


def _serve(connection: Connection) -> None:
    """The worker process: first the recipe, the channel's key and the mode (start_worker_process);
    then it serves that mode through a SharingChannel."""
    (cls, arguments), key, mode = connection.recv()
    system = cls(*arguments)
    shared = system.shared_values()
    connection = SharingChannel(connection, key, shared)
    connection.send((0, True, type_names(shared)))
    if mode == NEWEST:
        from wallbounce.mpc.async_worker import serve_newest

        serve_newest(connection, system)
    else:
        _serve_ordered(connection, system)


def _serve_ordered(connection: SharingChannel, system) -> None:
    """(job, parent job, parent memory or None, inputs (with SAME for values unchanged since the
    previous tick), converge, jobs to forget) in, (job, True, memory) or (job, False, traceback) out;
    None or a closed connection ends it."""
    memories = {}
    received = {}  # the latest reference and port values, by name: what SAME stands for
    while True:
        try:
            message = connection.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        job, parent, parent_memory, inputs, converge, forget = message
        for done in forget:
            memories.pop(done, None)
        try:
            inputs = expand(inputs, received)
            memory = system.advance(memories[parent] if parent_memory is None else parent_memory, inputs, converge)
        except Exception:
            connection.send((job, False, traceback.format_exc()))
            continue
        memories[job] = memory
        connection.send((job, True, memory))


if __name__ == "__main__":
    # python -m wallbounce.mpc.worker FD LOG_LEVEL: serve on the socket FD, logging at the parent's level.
    # Through the imported module, not this __main__ copy of it: what the parent pickles refers to that.
    from wallbounce.mpc import worker

    logging.getLogger("wallbounce").setLevel(int(sys.argv[2]))
    worker._serve(Connection(int(sys.argv[1])))
