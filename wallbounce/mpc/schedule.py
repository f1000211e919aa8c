"""Contact schedules (which arm touches a wall when) and their extraction from a draft plan (VI-C)."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.model import layout
from wallbounce.model.bounds import non_negative
from wallbounce.mpc.plan import Plan

Interval = tuple[float, float]


@dataclasses.dataclass(frozen=True)
class ContactSchedule:
    """Per arm (left, right), the closed-contact intervals [start, end] in absolute time, sorted and
    disjoint. An arm is closed at t when some interval holds start <= t <= end, open otherwise.

    `mode_sequence()` gives OCS2's ModeSchedule view: event times and one mode (a tuple of per-arm
    closed flags) before, between and after them.
    """

    intervals: tuple[tuple[Interval, ...], ...] = ((), ())

    def __post_init__(self):
        if len(self.intervals) != layout.NUM_ARMS:
            raise ValueError(f"a schedule needs {layout.NUM_ARMS} arms, got {len(self.intervals)}")
        for arm, spans in enumerate(self.intervals):
            for start, end in spans:
                if not (np.isfinite(start) and np.isfinite(end) and start <= end):
                    raise ValueError(f"arm {arm}: bad interval [{start}, {end}]")
            for (_, end), (start, _) in zip(spans, spans[1:]):
                if start <= end:
                    raise ValueError(f"arm {arm}: intervals must be sorted and disjoint, got {spans}")

    def has_contact_after(self, t: float) -> bool:
        """Whether any arm has a contact that has not ended by time `t` (s)."""
        return any(end >= t for spans in self.intervals for _, end in spans)

    def is_closed(self, arm: int, t: float) -> bool:
        return any(start <= t <= end for start, end in self.intervals[arm])

    def modes_at(self, times) -> np.ndarray:
        """(n, 2) bool: closed flags of both arms at each time."""
        times = np.asarray(times, float)
        modes = np.zeros((len(times), layout.NUM_ARMS), bool)
        for arm, spans in enumerate(self.intervals):
            for start, end in spans:
                modes[:, arm] |= (times >= start) & (times <= end)
        return modes

    def event_times(self) -> list[float]:
        return sorted({t for spans in self.intervals for span in spans for t in span})

    def mode_sequence(self) -> tuple[list[float], list[tuple[bool, ...]]]:
        """(event times, modes): modes[0] before the first event, modes[k] after event k-1."""
        events = self.event_times()
        probes = ([events[0] - 1.0] if events else [0.0]) + [
            0.5 * (a + b) for a, b in zip(events, events[1:])] + ([events[-1] + 1.0] if events else [])
        return events, [tuple(bool(m) for m in row) for row in self.modes_at(probes)]

    def __str__(self) -> str:
        def arm(spans):
            return ", ".join(f"[{s:.3f}, {e:.3f}]" for s, e in spans) or "never"
        return f"ContactSchedule(left: {arm(self.intervals[0])}; right: {arm(self.intervals[1])})"


@dataclasses.dataclass
class ScheduleParams:
    """Schedule extraction (VI-C): a contact is a normal force above `force_threshold` (N) lasting at
    least `min_duration` (s)."""

    force_threshold: float = non_negative(5.0)
    # Not the paper's 0.5 s: a swerve's push off a wall is short, obstacle_avoidance.yaml's draft asks
    # for it over about 0.15 s, which 0.5 s dropped.
    min_duration: float = non_negative(0.1)


def extract_schedule(plan: Plan, params: ScheduleParams) -> ContactSchedule:
    """Thresholds each arm's planned normal force into closed intervals.

    Crossings are located by linear interpolation between knots. Contacts shorter than `min_duration`
    are dropped, except those running into either end of the horizon: their true length is not known
    (an ongoing contact, or one that continues past the horizon), so they are kept. A force that
    only touches the threshold at a knot does not split a contact in two. NaN forces raise.
    """
    if plan.num_knots == 0:
        return ContactSchedule()
    forces = np.asarray(plan.normal_forces, float)
    if not np.all(np.isfinite(forces)):
        raise ValueError("extract_schedule: the plan's normal forces are not finite")
    times = np.asarray(plan.times, float)
    threshold = params.force_threshold
    arms = []
    for arm in range(layout.NUM_ARMS):
        f = forces[:, arm]
        above = f > threshold
        runs = []  # [start, end, at_horizon_edge]
        k = 0
        while k < len(f):
            if not above[k]:
                k += 1
                continue
            first = k
            while k + 1 < len(f) and above[k + 1]:
                k += 1
            last = k
            start = times[0] if first == 0 else _crossing(times, f, first - 1, threshold)
            end = times[-1] if last == len(f) - 1 else _crossing(times, f, last, threshold)
            at_horizon_edge = first == 0 or last == len(f) - 1
            if runs and start <= runs[-1][1]:
                # The force only touched the threshold at one knot: one contact, not two touching ones.
                runs[-1][1:] = [end, runs[-1][2] or at_horizon_edge]
            else:
                runs.append([start, end, at_horizon_edge])
            k += 1
        arms.append(tuple((float(start), float(end)) for start, end, at_horizon_edge in runs
                          if end - start >= params.min_duration or at_horizon_edge))
    return ContactSchedule(tuple(arms))


def _crossing(times, f, k, threshold):
    """Time where the force crosses `threshold` between knots k and k + 1."""
    return times[k] + (threshold - f[k]) / (f[k + 1] - f[k]) * (times[k + 1] - times[k])


class ContactScheduleExtractor(LeafSystem):
    """Draft plan in, contact schedule out (paper VI-C).

    Input port:
      draft_plan (abstract Plan): the contact-implicit MPC's plan. Unconnected: an empty schedule.
    Output port:
      contact_schedule (abstract ContactSchedule): closed intervals per arm, absolute time.
    A plan with non-finite normal forces raises (no schedule is made of it).
    """

    def __init__(self, params: ScheduleParams | None = None):
        super().__init__()
        self.params = params or ScheduleParams()
        self._last = (None, None)  # (plan, its schedule): a memo of a pure function, not state
        self._plan = self.DeclareAbstractInputPort("draft_plan", AbstractValue.Make(_EMPTY_PLAN))
        self.DeclareAbstractOutputPort("contact_schedule", lambda: AbstractValue.Make(ContactSchedule()),
                                       self._calc_schedule)

    def get_draft_plan_input_port(self) -> InputPort:
        """The `draft_plan` input port: the contact-implicit MPC's plan (abstract Plan)."""
        return self.GetInputPort("draft_plan")

    def get_contact_schedule_output_port(self) -> OutputPort:
        """The `contact_schedule` output port: the extracted schedule (abstract ContactSchedule)."""
        return self.GetOutputPort("contact_schedule")

    def _calc_schedule(self, context, output):
        plan = self._plan.Eval(context) if self._plan.HasValue(context) else _EMPTY_PLAN
        # Drake recomputes the output whenever time or state changes (the hybrid MPC reads it at
        # 200 Hz) while the draft changes at 15 Hz: a plan is an immutable value, so the schedule of
        # the one seen last is reused, the very same object (which a worker then need not be sent).
        if plan is not self._last[0]:
            self._last = (plan, extract_schedule(plan, self.params))
        output.set_value(self._last[1])


_EMPTY_PLAN = Plan.empty()
