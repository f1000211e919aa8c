"""Real-time priority for the loops that answer the robot: the controller's MessageDrivenLoop and
robot-sim's loop (which stands for the robot's own computer), as a robot runs its control loop.

`real_time_priority(priority, who, threads)` runs the calling thread and the given threads (the
loop's LCM receive threads) under SCHED_FIFO at `priority` (1-99; 0 leaves the scheduling as it
is) for the duration of a `with` block and restores the scheduling it found afterwards. A FIFO thread runs whenever it is ready, ahead of every normal process, so the
loops using it block between their messages (LCM's `handle` with a timeout: `poll_timeout`,
robot-sim's wait for its next step) instead of polling; the kernel's real-time throttling
(`/proc/sys/kernel/sched_rt_runtime_us`, 95 % of each second by default) caps a runaway loop. The
MPC workers run below them, at SCHED_BATCH and a higher nice value (wallbounce.mpc.worker), and do
not inherit the loop's policy (SCHED_RESET_ON_FORK): any process the loop starts runs normally.

Where the OS refuses (EPERM: no CAP_SYS_NICE and no RLIMIT_RTPRIO for it, e.g. an unprivileged user
or a container without the capability) one warning is logged per process and the loop goes on at
normal priority.
"""

import contextlib
import logging
import os

_log = logging.getLogger("wallbounce.hardware")

# The shipped default (hardware.yaml's real_time_priority, robot-sim's): mid-range, as ros2_control's
# controller manager uses, below the kernel's own real-time threads (99) and above nothing else here.
DEFAULT_REAL_TIME_PRIORITY = 50

_refusal_logged = False


@contextlib.contextmanager
def real_time_priority(priority: int, who: str, threads=()):
    """Within the block the calling thread and `threads` (thread ids of this process: the loop's LCM
    receive threads, `LcmConnection.receive_threads`, which every message passes through and which
    at normal priority waited behind the host's other work for up to tens of milliseconds) run
    SCHED_FIFO at `priority` (1-99), or as before with `priority` 0 or when the OS refuses (one
    warning per process); yields whether it was set. Raises ValueError for a priority outside 0-99."""
    global _refusal_logged
    if not 0 <= priority <= 99:
        raise ValueError(f"real-time priority must be in [0, 99] (0: normal scheduling), got {priority}")
    if priority == 0:
        yield False
        return
    restore = []  # (thread id, policy, parameters) as found, for those raised
    try:
        for tid in (0, *threads):
            try:
                found = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid))
                os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
            except ProcessLookupError:  # a thread that has ended
                continue
            restore.append(found)
    except PermissionError as error:
        _restore(restore)
        if not _refusal_logged:
            _log.warning("%s: real-time priority %d refused (%s); running at normal priority, so its answers "
                         "wait whenever the host is busy (grant CAP_SYS_NICE or an RLIMIT_RTPRIO of %d, or set "
                         "real_time_priority: 0)", who, priority, error.strerror, priority)
            _refusal_logged = True
        yield False
        return
    try:
        yield True
    finally:
        _restore(restore)


def _restore(found) -> None:
    for tid, policy, param in found:
        try:
            os.sched_setscheduler(tid, policy, param)
        except ProcessLookupError:
            pass
