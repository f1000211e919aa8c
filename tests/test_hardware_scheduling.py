"""The loops that answer the robot run at real-time priority (wallbounce.hardware.scheduling): the
controller's MessageDrivenLoop and robot-sim's loop under SCHED_FIFO while they run, restored after,
the processes they start at normal priority; an OS that refuses gets one warning and normal priority.

Whether this host grants SCHED_FIFO is the kernel's business: the tests hold the loops to what the
kernel then reports (granted: the policy and priority asked for; refused, simulated by a patched
os call: unchanged)."""

import errno
import logging
import os
import subprocess
import sys

import pytest

from wallbounce.hardware import scheduling
from wallbounce.hardware.config import HardwareConfig
from wallbounce.hardware.loop import MessageDrivenLoop, StopFlag
from wallbounce.hardware.messages import LcmConnection
from wallbounce.hardware.robot_sim import RobotProcess, RobotSimOptions, RobotSimulation
from wallbounce.hardware.scheduling import DEFAULT_REAL_TIME_PRIORITY, real_time_priority
from wallbounce.sim.scenario import parse_scenario

BALANCE = parse_scenario("{controller: balance, duration: 0.02, visualization: {meshcat: false}}")


def scheduling_now() -> tuple[int, int]:
    """(policy without the reset-on-fork flag, priority) of the calling thread."""
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(0).sched_priority


def test_the_block_runs_fifo_at_the_priority_and_restores_the_scheduling_it_found():
    before = scheduling_now()
    with real_time_priority(7, "test") as granted:
        inside = scheduling_now()
        child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True, check=True)
    assert scheduling_now() == before
    assert granted == (inside == (os.SCHED_FIFO, 7))
    if granted:  # what the loop starts (an MPC worker) does not inherit the policy
        assert int(child.stdout) == os.SCHED_OTHER
    else:
        assert inside == before


def test_priority_zero_leaves_the_scheduling_alone_and_a_bad_one_is_refused(monkeypatch):
    def fail(*args):
        raise AssertionError("sched_setscheduler called")

    monkeypatch.setattr(os, "sched_setscheduler", fail)
    with real_time_priority(0, "test") as granted:
        assert not granted
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="0, 99"), real_time_priority(bad, "test"):
            pass


def _refuse(monkeypatch) -> list:
    calls = []

    def refuse(pid, policy, param):
        calls.append((policy, param.sched_priority))
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(scheduling, "_refusal_logged", False)
    return calls


def thread_scheduling(tid: int) -> tuple[int, int]:
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(tid).sched_priority


def _run_loop(priority: int, seen: list, url: str = "memq://") -> MessageDrivenLoop:
    """The balance loop run briefly at `priority`; `seen`: the scheduling at each spin, of the loop's
    thread and of its LCM receive threads."""
    loop = MessageDrivenLoop(HardwareConfig(real_time_priority=priority, poll_timeout=0.001), BALANCE,
                             lcm=LcmConnection(url))
    spin = loop.spin_once

    def recorded(timeout=None):
        seen.append(scheduling_now())
        seen.extend(thread_scheduling(tid) for tid in loop.lcm.receive_threads())
        return spin(timeout)

    loop.spin_once = recorded
    loop.run(duration=0.02)
    return loop


def test_the_hardware_loop_answers_at_its_configured_priority():
    assert HardwareConfig().real_time_priority == DEFAULT_REAL_TIME_PRIORITY == 50
    before, seen = scheduling_now(), []
    with real_time_priority(9, "probe") as granted:
        pass
    loop = _run_loop(9, seen, f"udpm://239.255.76.67:{7700 + os.getpid() % 100}?ttl=0")
    assert loop.lcm.receive_threads() and seen and scheduling_now() == before
    assert set(seen) == ({(os.SCHED_FIFO, 9)} if granted else {before})


def test_a_refused_priority_logs_one_warning_and_the_loop_runs_at_normal_priority(monkeypatch, caplog):
    calls = _refuse(monkeypatch)
    before, seen = scheduling_now(), []
    with caplog.at_level(logging.WARNING, logger="wallbounce.hardware"):
        _run_loop(20, seen)
        loop = _run_loop(20, seen)
    assert calls == [(os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, 20)] * 2
    assert set(seen) == {before}
    warnings = [r.getMessage() for r in caplog.records if "real-time priority" in r.getMessage()]
    assert len(warnings) == 1 and "refused" in warnings[0] and "normal priority" in warnings[0]
    assert loop.counters.commands_published == 1  # its SAFE command on the way out: it ran


def test_robot_sim_runs_at_its_priority_and_a_refusal_does_not_stop_it(monkeypatch):
    seen = []

    def run(options):
        sim = RobotSimulation(BALANCE)
        advance = sim.advance

        def recorded(dt, steps):
            seen.append(scheduling_now())
            advance(dt, steps)

        sim.advance = recorded
        return RobotProcess(sim, options, lcm=LcmConnection("memq://")).run(StopFlag())

    before = scheduling_now()
    with real_time_priority(11, "probe") as granted:
        pass
    run_ = run(RobotSimOptions(real_time_priority=11))
    assert run_.states_published == 4 and set(seen) == ({(os.SCHED_FIFO, 11)} if granted else {before})
    assert RobotSimOptions().real_time_priority == DEFAULT_REAL_TIME_PRIORITY
    calls, seen[:] = _refuse(monkeypatch), []
    run_ = run(RobotSimOptions(real_time_priority=11))
    assert calls and run_.states_published == 4 and set(seen) == {before}
    assert scheduling_now() == before


def test_the_lcm_receive_thread_runs_at_the_loops_priority():
    """udpm:// reads its socket in a thread LCM starts at the first subscription: every state passes
    through it, so it runs at the loop's priority with the loop, and as it was after."""
    lcm = LcmConnection(f"udpm://239.255.76.67:{7600 + os.getpid() % 100}?ttl=0")
    assert not lcm.receive_threads()
    lcm.subscribe("TEST_CHANNEL", lambda data: None)
    threads = lcm.receive_threads()
    assert len(threads) == 1
    (tid,) = threads
    before = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
    with real_time_priority(13, "test", threads) as granted:
        inside = (os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(tid).sched_priority)
    assert (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority) == before
    assert inside == ((os.SCHED_FIFO, 13) if granted else before)
    assert not LcmConnection("memq://").receive_threads()
