"""Contact schedules (which arm touches a wall when) and their extraction from a draft plan (VI-C)."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPort, LeafSystem, OutputPort

from wallbounce.model import layout
from wallbounce.model.bounds import bounded, non_negative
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
    """Schedule extraction (VI-C, see extract_schedule): a contact is a normal force above
    `force_threshold` (N) lasting at least `min_duration` (s); with `start_threshold` (N) set, also a
    draft's light brace: a force rising above `start_threshold` to a peak below `force_threshold`,
    from its crossing of `start_threshold` to its peak.

    The draft's force is its soft contact model's (eq. 11) of the hand's distance to the wall: with
    the default f_max 50 N, alpha 30 /m, beta 3 cm, 5 N is the hand 6.6 mm off the wall, 2 N 2.3 cm
    off it, 7.4 N at it.
    """

    force_threshold: float = non_negative(5.0)
    # null: force_threshold, no braces (the paper's rule). Why braces: a shove's first draft with a
    # force asks for one rising to 2.4-4.8 N (the hands 1-2 cm off the wall), the next, 67 ms later,
    # for 6-15 N; 2 N closed it, cut the lean of the push campaign's 74-78 N shoves from 10 to 4
    # degrees and saved a 93 N one. Why off: with it the 10 % heavier body with its CoM 2 cm forward
    # held the wall until 2.9 s (2.0 s without), 5.5 cm from its start 3 s after the shove against
    # issue 19's 3 cm (0.9 cm without). CHANGELOG.md.
    start_threshold: float | None = bounded(None, low=0.0, note="N; null: force_threshold (no braces)")
    # Not the paper's 0.5 s: a swerve's push off a wall is short, obstacle_avoidance.yaml's draft asks
    # for it over about 0.15 s, which 0.5 s dropped.
    min_duration: float = non_negative(0.1)

    def problems(self):
        if self.start_threshold is not None and self.start_threshold > self.force_threshold:
            yield "start_threshold", f"must not exceed force_threshold ({self.force_threshold})"


def extract_schedule(plan: Plan, params: ScheduleParams) -> ContactSchedule:
    """Each arm's planned normal force as closed intervals (absolute time).

    The rule, per arm, on the knots' forces (crossings located by linear interpolation between
    knots; "above" is strictly above):
      * A contact is a run of knots above `force_threshold`, from where the force crosses it upwards
        to where it falls back below it. A force that only touches the threshold at a knot does not
        split a contact in two.
      * With `start_threshold` set (None: equal to `force_threshold`, no braces), a run above
        `start_threshold` that never passes `force_threshold` is a light brace: a contact from where
        the force crossed `start_threshold` (or from the knot where its rise to the peak began, if it
        dipped on the way, or the horizon's start) to its peak, if the force rises to
        that peak (the peak is not the horizon's first knot). Past the peak the draft lets the hand
        go, and a force falling from the horizon's start is a withdrawal: neither is a contact, so a
        tail of small forces never keeps a hand on the wall. Why: a draft asks for a first light
        brace before it knows how hard the shove is (4 N in the push campaign's trial 26, 15 N in
        the draft 67 ms later); the next draft's schedule replaces it.
      * Contacts shorter than `min_duration` are dropped, except those whose length is not known: a
        contact above `force_threshold` at either end of the horizon (an ongoing contact, or one that
        continues past the horizon), or a brace still rising at the horizon's end.
    The extractor keeps no state: a contact closed at the horizon's start stays closed only where the
    draft's first knot is above `force_threshold`. With `start_threshold` None (the default) or equal
    to `force_threshold` this is the paper's one-threshold rule. An empty plan gives an empty
    schedule; NaN or infinite forces raise ValueError.
    """
    if plan.num_knots == 0:
        return ContactSchedule()
    forces = np.asarray(plan.normal_forces, float)
    if not np.all(np.isfinite(forces)):
        raise ValueError("extract_schedule: the plan's normal forces are not finite")
    times = np.asarray(plan.times, float)
    return ContactSchedule(tuple(_arm_contacts(times, forces[:, arm], params) for arm in range(layout.NUM_ARMS)))


def _arm_contacts(times, f, params: ScheduleParams) -> tuple[Interval, ...]:
    """One arm's contacts by extract_schedule's rule: `times` (K,) s, `f` (K,) N."""
    high, last_knot = params.force_threshold, len(f) - 1
    low = high if params.start_threshold is None else params.start_threshold
    runs = []  # [start, end, length unknown]
    for first, last in _runs(f > low):
        cores = [(a + first, b + first) for a, b in _runs(f[first:last + 1] > high)]
        if not cores:
            peak = first + int(np.argmax(f[first:last + 1]))
            if peak > 0:
                runs.append([_rise_start(times, f, first, peak, low), times[peak], peak == last_knot])
        for core_first, core_last in cores:
            start = times[0] if core_first == 0 else _crossing(times, f, core_first - 1, high)
            end = times[-1] if core_last == last_knot else _crossing(times, f, core_last, high)
            unknown = core_first == 0 or core_last == last_knot
            if runs and start <= runs[-1][1]:
                # The force only touched the threshold at one knot: one contact, not two touching ones.
                runs[-1][1:] = [end, runs[-1][2] or unknown]
            else:
                runs.append([start, end, unknown])
    return tuple((float(start), float(end)) for start, end, unknown in runs
                 if end - start >= params.min_duration or unknown)


def _runs(mask) -> list[tuple[int, int]]:
    """(first, last) knot of each maximal run of True in `mask`."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def _rise_start(times, f, first, k, low):
    """Where the rise to knot k began: back from k, within the run above `low` that starts at knot
    `first`, over the knots where the force kept rising; at the `low` crossing before `first` (the
    horizon's start when `first` is 0), else at the knot where the rise began."""
    while k > first and f[k - 1] < f[k]:
        k -= 1
    if k > first:
        return times[k]
    return times[0] if first == 0 else _crossing(times, f, first - 1, low)


def _crossing(times, f, k, threshold):
    """Time where the force crosses `threshold` between knots k and k + 1."""
    return times[k] + (threshold - f[k]) / (f[k + 1] - f[k]) * (times[k + 1] - times[k])


class ContactScheduleExtractor(LeafSystem):
    """Draft plan in, contact schedule out (paper VI-C).

    Input port:
      draft_plan (abstract Plan): the contact-implicit MPC's plan. Unconnected: an empty schedule.
    Output port:
      contact_schedule (abstract ContactSchedule): closed intervals per arm, absolute time, by
      extract_schedule's rule (forces above `force_threshold`, and with `start_threshold` set light
      braces rising above it). A function of the current draft alone: an ongoing contact stays closed
      from the horizon's start only where the draft's first knot is above `force_threshold`.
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
