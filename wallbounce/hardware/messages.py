"""The hardware interface's LCM messages: plant state <-> robot_state_t, torques <-> command_t, and the
checks every received payload passes before anything uses it.

The message types are defined in `lcmtypes/*.lcm` and generated into `wallbounce/lcmtypes/` with
`lcm-gen -p --ppath . --package-prefix wallbounce lcmtypes/*.lcm` (checked in; a test regenerates
them and compares). A command's torque vector, here and in the systems that carry it, is the
controller's command (control.command, re-exported here): COMMAND_SIZE = 9 numbers, [ball drive torque
about world x, y (2), yaw torque (1), arm torques (6)], N m.
"""


import dataclasses
import functools
import io
import itertools
import logging
import os
import struct
import time

import lcm
import numpy as np

# The command's layout, re-exported for the hardware modules that encode and limit it.
from wallbounce.control.command import ARM_TORQUE, BALL_TORQUE, YAW_TORQUE
from wallbounce.control.command import COMMAND_SIZE as COMMAND_SIZE
from wallbounce.lcmtypes import command_t, controller_status_t, robot_state_t
from wallbounce.model.bounds import bounded
from wallbounce.model.robot import RobotIndices

_log = logging.getLogger("wallbounce.lcm")

# Loopback multicast with ttl=0: messages never leave this machine (FINDINGS: memq:// is one-process only).
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"

MODES = {"safe": command_t.MODE_SAFE, "balance": command_t.MODE_BALANCE, "bilevel": command_t.MODE_BILEVEL,
         "contact_implicit": command_t.MODE_CONTACT_IMPLICIT}

# Why a received message was not used, in the order the status message lists them.
# utime_jump: a lone state far ahead of the clock (MessageFilter); unknown_state_utime: a command
# answering a state the robot never published; implausible: a finite state the robot cannot be in
# (hardware.plausibility).
REJECT_REASONS = ("malformed", "truncated", "non_finite", "duplicate_utime", "out_of_order_utime", "utime_jump",
                  "unknown_state_utime", "implausible")


@dataclasses.dataclass
class LcmBus:
    """Where the hardware interface talks: the LCM URL and its three channels."""

    url: str = bounded(DEFAULT_LCM_URL, pattern=r"(udpm|memq|tcpq|file)://.*", note="an LCM URL")
    state_channel: str = "WALLBOUNCE_STATE"
    command_channel: str = "WALLBOUNCE_COMMAND"
    status_channel: str = "WALLBOUNCE_STATUS"


class LcmConnection:
    """One LCM instance (the `lcm` module's) whose subscriptions keep every message of a busy spell.

    LCM drops the *newest* message when a subscription's queue is full (30 messages by default;
    DrakeLcm's subscriptions keep one), so a receiver busy for a while would see stale messages and
    miss newer ones; here each queue holds QUEUE_CAPACITY messages (10 s at 200 Hz).
    """

    QUEUE_CAPACITY = 2000

    def __init__(self, url: str = DEFAULT_LCM_URL):
        self.url = url
        before = _thread_ids()
        self._lcm = lcm.LCM(url)
        self._threads = _thread_ids() - before

    def subscribe(self, channel: str, handler) -> None:
        """Calls `handler(data: bytes)` for each message on `channel`, from within `handle`."""
        before = _thread_ids()
        subscription = self._lcm.subscribe(channel, lambda _channel, data: handler(data))
        subscription.set_queue_capacity(self.QUEUE_CAPACITY)
        self._threads |= _thread_ids() - before

    def receive_threads(self) -> frozenset[int]:
        """The ids of the threads LCM started for this connection (udpm:// reads its socket in a
        thread of its own, started at the first subscription, through which every message passes
        before `handle` sees it): a loop at real-time priority raises them with it
        (wallbounce.hardware.scheduling). Linux only (empty elsewhere)."""
        return frozenset(self._threads)

    def publish(self, channel: str, data: bytes) -> None:
        self._lcm.publish(channel, data)

    def handle(self, timeout: float) -> bool:
        """Handles one waiting message, waiting up to `timeout` s for it; False when none came."""
        try:
            return self._lcm.handle_timeout(max(0, int(timeout * 1000))) > 0
        except OSError as error:
            # A signal (Ctrl-C, SIGTERM) interrupts LCM's wait: the caller's stop flag is set by now.
            # Anything else is the bus failing; waiting out the timeout keeps a caller's loop from
            # spinning while it notices (its watchdog does).
            _log.debug("LCM handle: %s", error)
            time.sleep(max(0.0, min(timeout, 0.01)))
            return False

    def drain(self) -> int:
        """Handles every message already waiting; returns how many."""
        n = 0
        while self.handle(0.0):
            n += 1
        return n


def _thread_ids() -> set[int]:
    """The ids of this process's threads now (Linux: /proc/self/task; elsewhere none)."""
    try:
        return {int(tid) for tid in os.listdir("/proc/self/task")}
    except OSError:
        return set()


class Rejected(Exception):
    """A payload that must not be used; `reason` is one of REJECT_REASONS."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@functools.cache
def _float_fields(message_type) -> tuple[str, ...]:
    return tuple(name for name, kind in zip(message_type.__slots__, message_type.__typenames__) if kind == "double")


def decode_checked(message_type, data: bytes):
    """Decodes `data` as `message_type`, or raises Rejected: truncated (shorter than the message),
    malformed (wrong type fingerprint, trailing bytes, undecodable) or non_finite (a NaN or inf in any
    floating-point field). Runs on every message: it decodes from a buffer and checks that the
    buffer is used up (rather than encoding the message again to compare lengths), and checks all
    floating-point numbers in one array, naming the fields only for a message that fails."""
    if len(data) < 8:  # not even the type's fingerprint
        raise Rejected("truncated", f"{len(data)} bytes")
    buffer = io.BytesIO(data)
    try:
        message = message_type.decode(buffer)
    except struct.error as error:
        raise Rejected("truncated", f"{len(data)} bytes: {error}") from None
    except Exception as error:  # a wrong fingerprint is ValueError; anything else is as bad
        raise Rejected("malformed", f"{len(data)} bytes: {error}") from None
    if buffer.tell() != len(data):
        raise Rejected("malformed", f"{len(data)} bytes, of which {buffer.tell()} decode")
    fields = _float_fields(message_type)
    values = [getattr(message, name) for name in fields]
    if not np.isfinite(_flat(values)).all():
        bad = [name for name, value in zip(fields, values) if not np.all(np.isfinite(value))]
        raise Rejected("non_finite", ", ".join(bad))
    return message


def _flat(values) -> np.ndarray:
    """The numbers of scalar and sequence fields, in one array."""
    return np.fromiter(itertools.chain.from_iterable(v if isinstance(v, (list, tuple)) else (v,) for v in values), float)


class RejectCounter:
    """Rejections of one receiver, counted per reason; each reason is logged when it first occurs and
    then at every power of ten, so a flood of bad messages cannot flood the log."""

    def __init__(self, owner: str):
        self.owner = owner
        self.counts = {reason: 0 for reason in REJECT_REASONS}

    def add(self, rejected: Rejected) -> None:
        n = self.counts.get(rejected.reason, 0) + 1
        self.counts[rejected.reason] = n
        if str(n).rstrip("0") == "1":  # 1, 10, 100, ...
            _log.warning("%s: rejected message #%d for %s (%s)", self.owner, n, rejected.reason, rejected.detail)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class MessageFilter:
    """Decodes and checks one channel's payloads in arrival order (`decode_checked`), then orders them
    by a utime field: a utime equal to the last accepted one is a duplicate, a smaller one out of order;
    `validate(message)` may raise Rejected for more. Rejections are counted in `rejects` and logged
    (`last_rejected`: the last call's, or None); `accept` returns the message or None.

    A message more than `max_utime_jump` (s; None: no limit) ahead of the last accepted one is held
    back, not adopted as the new clock (a lone corrupt utime would otherwise make every genuine message
    after it look out of order). The next message decides: one that continues from the held message
    (after it, within `max_utime_jump`) shows that the sender's clock really moved, and is accepted
    (`clock_moves` counts these); any other drops the held message (counted as utime_jump) and is
    checked as usual.
    """

    def __init__(self, message_type, utime_field: str, owner: str, max_utime_jump: float | None,
                 validate=None):
        self.message_type, self.utime_field = message_type, utime_field
        self.max_jump_us = None if max_utime_jump is None else int(max_utime_jump * 1e6)
        self.validate = validate
        self.rejects = RejectCounter(owner)
        self.last_rejected: Rejected | None = None
        self.accepted = 0
        self.clock_moves = 0
        self.last_utime: int | None = None
        self._held: int | None = None  # the utime of the message held back, if any

    def check(self, data: bytes, after: int | None = None):
        """The decoded message, or raises Rejected; ordered against utime `after` (default the last
        accepted one). Does not count or remember anything."""
        message = decode_checked(self.message_type, data)
        utime = getattr(message, self.utime_field)
        last = self.last_utime if after is None else after
        if last is not None:
            if utime == last:
                raise Rejected("duplicate_utime", f"{self.utime_field} {utime} again")
            if utime < last:
                raise Rejected("out_of_order_utime", f"{self.utime_field} {utime} after {last}")
            if self.max_jump_us is not None and utime - last > self.max_jump_us:
                raise Rejected("utime_jump", f"{self.utime_field} {utime} is {(utime - last) / 1e6:.3f} s after {last}")
        if self.validate is not None:
            self.validate(message)
        return message

    def accept(self, data: bytes):
        self.last_rejected = None
        held, self._held = self._held, None
        try:
            if held is not None:
                try:
                    message = self.check(data, after=held)
                    self.clock_moves += 1
                    _log.warning("%s: %s jumped from %d to %d and went on from there: following it",
                                 self.rejects.owner, self.utime_field, self.last_utime, held)
                    return self._accepted(message)
                except Rejected:
                    self._reject(Rejected("utime_jump", f"{self.utime_field} {held} was {(held - self.last_utime) / 1e6:.3f} "
                                                        f"s after {self.last_utime}, and the next did not go on from it"))
            return self._accepted(self.check(data))
        except Rejected as rejected:
            if rejected.reason == "utime_jump":
                self._held = getattr(self.message_type.decode(data), self.utime_field)  # decided by the next one
                return None
            self._reject(rejected)
            return None

    def _accepted(self, message):
        self.last_utime = getattr(message, self.utime_field)
        self.accepted += 1
        return message

    def _reject(self, rejected: Rejected) -> None:
        self.rejects.add(rejected)
        self.last_rejected = rejected

    def restart(self) -> None:
        """Forgets the last utime (a new session: after a watchdog period any later utime is fine) and
        any message held back."""
        self.last_utime = None
        self._held = None


class StateCodec:
    """robot_state_t <-> the plant state vector (nq + nv) of a plant holding the shmoobot."""

    def __init__(self, plant, instance):
        self.indices = RobotIndices.from_plant(plant, instance)
        self.size = plant.num_multibody_states()
        idx, nq = self.indices, self.indices.nq
        # The plant-state index of each number of a message, in the order `plant_state` reads them.
        self._order = np.concatenate([idx.base_q[:2], idx.base_q[2:], idx.arm_q, nq + np.asarray(idx.base_v[:2]),
                                      nq + np.asarray(idx.base_v[2:]), nq + np.asarray(idx.arm_v)])

    def message(self, plant_state: np.ndarray, utime: int, end_effector_force=None) -> robot_state_t:
        """The state message of `plant_state` measured at `utime` (µs); forces (6, N) are optional."""
        idx = self.indices
        q, v = plant_state[: idx.nq], plant_state[idx.nq:]
        msg = robot_state_t()
        msg.utime = int(utime)
        msg.ball_position = [float(a) for a in q[idx.base_q[:2]]]
        msg.body_ypr = [float(a) for a in q[idx.base_q[2:]]]
        msg.ball_velocity = [float(a) for a in v[idx.base_v[:2]]]
        msg.body_ypr_rate = [float(a) for a in v[idx.base_v[2:]]]
        msg.arm_position = [float(a) for a in q[idx.arm_q]]
        msg.arm_velocity = [float(a) for a in v[idx.arm_v]]
        msg.has_end_effector_force = end_effector_force is not None
        msg.end_effector_force = [float(a) for a in (end_effector_force if end_effector_force is not None
                                                     else np.zeros(6))]
        return msg

    def plant_state(self, msg: robot_state_t) -> np.ndarray:
        """The plant state [q; v] (nq + nv) a message describes; entries it does not carry are 0."""
        x = np.zeros(self.size)
        # One conversion and one assignment (the message's sequences joined): this runs for every state.
        x[self._order] = [*msg.ball_position, *msg.body_ypr, *msg.arm_position, *msg.ball_velocity,
                          *msg.body_ypr_rate, *msg.arm_velocity]
        return x


def command_message(torque: np.ndarray, mode: int, state_utime: int, utime: int) -> command_t:
    """A command of the torque vector (COMMAND_SIZE, module docstring) in `mode` (command_t.MODE_*)."""
    msg = command_t()
    msg.utime, msg.state_utime, msg.mode = int(utime), int(state_utime), int(mode)
    msg.ball_torque = [float(a) for a in torque[BALL_TORQUE]]
    msg.yaw_torque = float(torque[YAW_TORQUE][0])
    msg.arm_torque = [float(a) for a in torque[ARM_TORQUE]]
    return msg


def command_torque(msg: command_t) -> np.ndarray:
    """The torque vector (COMMAND_SIZE) of a command."""
    return np.array([*msg.ball_torque, msg.yaw_torque, *msg.arm_torque])


def check_command_mode(msg: command_t) -> command_t:
    """Raises Rejected (malformed) for a mode that is none of command_t.MODE_*."""
    if msg.mode not in MODES.values():
        raise Rejected("malformed", f"unknown mode {msg.mode}")
    return msg


def status_message(*, utime: int, last_state_utime: int, mode: int, watchdog_active: bool,
                   states_accepted: int, commands_published: int, watchdog_trips: int,
                   rejects: dict[str, int], hybrid_solve_ms: float = -1.0, contact_implicit_solve_ms: float = -1.0,
                   hybrid_failures: int = 0, contact_implicit_failures: int = 0,
                   contact_intervals=(), plan_age_ms: float = -1.0, draft_age_ms: float = -1.0,
                   plan_degraded: bool = False, plan_degradations: int = 0) -> controller_status_t:
    """The monitoring message; `contact_intervals` are (arm, start, end) triples in controller time (s)."""
    msg = controller_status_t()
    msg.utime, msg.last_state_utime, msg.mode = int(utime), int(last_state_utime), int(mode)
    msg.watchdog_active = bool(watchdog_active)
    msg.states_accepted, msg.commands_published = int(states_accepted), int(commands_published)
    msg.watchdog_trips = int(watchdog_trips)
    msg.num_reject_reasons = len(rejects)
    msg.reject_reason = list(rejects)
    msg.reject_count = [int(n) for n in rejects.values()]
    msg.hybrid_solve_ms, msg.contact_implicit_solve_ms = float(hybrid_solve_ms), float(contact_implicit_solve_ms)
    msg.hybrid_failures, msg.contact_implicit_failures = int(hybrid_failures), int(contact_implicit_failures)
    msg.plan_age_ms, msg.draft_age_ms = float(plan_age_ms), float(draft_age_ms)
    msg.plan_degraded, msg.plan_degradations = bool(plan_degraded), int(plan_degradations)
    intervals = list(contact_intervals)
    msg.num_contact_intervals = len(intervals)
    msg.contact_arm = [int(a) for a, _, _ in intervals]
    msg.contact_start = [float(s) for _, s, _ in intervals]
    msg.contact_end = [float(e) for _, _, e in intervals]
    return msg
