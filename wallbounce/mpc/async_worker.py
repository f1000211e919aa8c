"""An MPC solving on the wall clock in a process of its own, from the newest inputs it has when free.

On the robot nothing on the state-to-command path may wait for an MPC. `AsyncWorker` (behind the
AsyncExecutor, wallbounce.mpc.executors) hands each tick's inputs to a worker process without waiting:
at most one tick is in flight; a tick submitted while the worker is busy replaces the one waiting
to be sent (the MPC solves from the newest state when free, older states are dropped). The worker
continues from its own latest memory (its warm start), so nothing but the inputs goes out; each
result comes back as the MpcMemory, its plan stamped with the time of the state it started from (the
tick's `TickInputs.time`: robot time on the robot), without the deferred cost evaluation of its
statistics (`without_deferred_cost`).

Between `hold()` and `release()` a tick is kept, not sent (the hardware loop holds its MPCs' hand-overs
while it computes and publishes a state's command, then releases them: the command goes out before the
inputs are pickled to the workers, and the ticks still solve from that state).

A chain is one run of ticks from one starting memory (a session of the hardware loop, a simulator's
context): `submit(..., restart=memory)` starts a new one, and results of an older chain are dropped.

A worker that dies, hangs or fails its ticks gives no more plans, with an error logged: the plans
then age and the controller degrades to holding position (wallbounce.control.plan_age). Nothing is
solved in this process instead, since that would stall the loop it protects.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import traceback
import weakref

from wallbounce.mpc.worker import (
    NEWEST,
    SharingChannel,
    close_worker_process,
    compact,
    expand,
    start_worker_process,
    type_names,
)
from wallbounce.optim.problem import StepInfo

_log = logging.getLogger("wallbounce.mpc")


class AsyncWorker:
    """The parent's side: one MpcSystem's worker process (rebuilt from `recipe`, (class, constructor
    arguments), with `shared`, its `shared_values()`, checked on start), fed the newest inputs;
    the process runs `niceness` (0-19) below this one. Never waits, but in `wait_ready`. The process
    ends on `close`, or when this object is deleted."""

    def __init__(self, recipe, name: str, shared, niceness: int = 0):
        self.name = name
        self._process, self._channel = start_worker_process(recipe, shared, NEWEST, niceness)
        self._finalizer = weakref.finalize(self, close_worker_process, self._process, self._channel)
        self._shared_types = type_names(shared)
        self.ready = False  # its system is built and its shared values checked
        self.alive = True
        self.chain = 0  # the current chain (see the module docstring)
        self._next_job = 1
        self._chain_of: dict[int, int] = {}  # job in flight -> its chain
        self._in_flight: int | None = None
        self._waiting = None  # (restart memory or None, inputs, converge) not sent yet
        self._held = False  # hold(): keep the waiting tick until release()
        self._sent: dict = {}  # the reference and port values sent last, by name (worker.compact)
        self.ticks_sent = self.ticks_dropped = self.results = self.errors = 0

    @property
    def pid(self) -> int:
        return self._process.pid

    def submit(self, inputs, converge: bool, restart=None) -> None:
        """Hands over a tick (TickInputs): sent at once when the worker is free, else kept in place of
        the one waiting (`ticks_dropped` counts those replaced). `restart` (an MpcMemory): start a new
        chain from it; `converge`: solve to convergence (kept until a tick of its chain is sent)."""
        if restart is not None:
            self.chain += 1
        elif self._waiting is not None:
            self.ticks_dropped += 1
            restart, _, waiting_converge = self._waiting
            converge = converge or waiting_converge
        self._waiting = (restart, inputs, converge)
        self._send_waiting()

    @property
    def idle(self) -> bool:
        """No tick in flight or waiting to be sent."""
        return self._in_flight is None and self._waiting is None

    def hold(self) -> None:
        """Keeps any tick submitted from now on (and one already waiting) from being sent until
        `release`; results are still received."""
        self._held = True

    def release(self) -> None:
        """Ends a `hold`: sends the waiting tick now if the worker is free (else once it is)."""
        self._held = False
        self._send_waiting()

    def receive(self):
        """The newest MpcMemory of the current chain arrived since the last call, or None; never waits.
        Sends the waiting tick once the worker is free."""
        newest = None
        while self.alive and self._channel.poll(0):
            try:
                job, ok, payload = self._channel.recv()
            except (EOFError, OSError) as error:
                self._fail(f"its connection closed ({error!r})")
                break
            if job == 0:  # its first message: what its shared values are
                self.ready = payload == self._shared_types
                if not self.ready:
                    self._fail(f"its system's shared values differ from this one's: {payload}")
                continue
            if job == self._in_flight:
                self._in_flight = None
            chain = self._chain_of.pop(job, None)
            if not ok:
                self.errors += 1
                _log.error("%s: a tick failed in its asynchronous worker (no plan from it):\n%s", self.name, payload)
            elif chain == self.chain:
                newest = payload
                self.results += 1
        if self.alive and self._process.poll() is not None:
            self._fail(f"it exited with code {self._process.returncode}")
        self._send_waiting()
        return newest

    def wait_ready(self, timeout: float) -> bool:
        """Waits until the worker has built its system (up to `timeout` s); whether it has."""
        self._poll_until(lambda: self.ready, timeout)
        return self.ready

    def wait_idle(self, timeout: float) -> bool:
        """Receives (and drops) results until no tick is in flight or waiting (up to `timeout` s);
        whether it is idle."""
        self._poll_until(lambda: self.idle, timeout)
        return self.alive and self.idle

    def _poll_until(self, done, timeout: float) -> None:
        """Receives while the worker is alive, `done()` is false and `timeout` s have not passed."""
        deadline = time.monotonic() + timeout
        while self.alive and not done() and time.monotonic() < deadline:
            self._channel.poll(0.05)
            self.receive()

    def _send_waiting(self) -> None:
        if self._held or not self.alive or self._in_flight is not None or self._waiting is None:
            return
        restart, inputs, converge = self._waiting
        self._waiting = None
        job, self._next_job = self._next_job, self._next_job + 1
        try:
            self._channel.send((job, restart, compact(inputs, self._sent), converge))
        except (OSError, ValueError) as error:
            self._fail(f"sending a tick failed: {error}")
            return
        self._in_flight, self._chain_of[job] = job, self.chain
        self.ticks_sent += 1

    def _fail(self, reason: str) -> None:
        _log.error("%s: the asynchronous MPC worker failed (%s); no more plans from it: they age, and the "
                   "controller degrades to holding position", self.name, reason)
        self.alive = False
        if self._process.poll() is None:
            self._process.kill()

    def close(self) -> None:
        """Stops the process (a tick in flight is dropped)."""
        self.alive = False
        self._finalizer()


def serve_newest(connection: SharingChannel, system) -> None:
    """The worker's loop in NEWEST mode: (job, restart memory or None, inputs (with SAME for values
    unchanged since the previous message), converge) in; each tick solved from the worker's latest
    memory (or the restart memory), (job, True, memory) or (job, False, traceback) out. The parent
    sends one tick at a time; any that queued up are all read and only the newest solved. None or a
    closed connection ends it."""
    memory, received = None, {}
    while True:
        try:
            batch = [connection.recv()]
            while batch[-1] is not None and connection.poll(0):
                batch.append(connection.recv())
        except (EOFError, OSError):
            return
        job, inputs, converge = 0, None, False
        for message in batch:
            if message is None:
                return
            job, restart, tick_inputs, tick_converge = message
            if restart is not None:
                memory, converge = restart, False
            inputs = expand(tick_inputs, received)
            converge = converge or tick_converge
        if memory is None:
            connection.send((job, False, "a tick before any chain started"))
            continue
        try:
            memory = system.advance(memory, inputs, converge)
        except Exception:
            connection.send((job, False, traceback.format_exc()))
            continue
        connection.send((job, True, without_deferred_cost(memory)))


def without_deferred_cost(memory):
    """The memory as it goes back to the parent: its last StepInfo without the deferred cost and
    defect (NaN instead), whose evaluation function (the problem's state at the solution) was most
    of a result's bytes and of its unpickling in the loop; the plan, the counters, the solve time,
    iterations and status are all there. The worker keeps its own memory whole."""
    info = memory.last_info
    if info is None or info.__dict__.get("evaluate") is None:
        return memory
    fields = info.__dict__
    slim = StepInfo(fields["success"], fields["status"], fields["iterations"], fields["qp_iterations"],
                    math.nan, math.nan, fields["step"], fields["solve_time"])
    return dataclasses.replace(memory, last_info=slim)
