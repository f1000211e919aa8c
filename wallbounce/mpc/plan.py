"""Plans are values: what an MPC hands on, evaluable at any time."""

import dataclasses
import functools
from typing import ClassVar

import numba
import numpy as np


def interpolate(knot_times: np.ndarray, values: np.ndarray, times) -> np.ndarray:
    """Rows of `values` (K, ...) at knot_times (K,) interpolated linearly at `times` (n,), held beyond
    the ends: (n, ...)."""
    times = np.clip(np.asarray(times, float), knot_times[0], knot_times[-1])
    if len(knot_times) == 1:
        return np.repeat(values[:1], len(times), axis=0)
    k = np.clip(np.searchsorted(knot_times, times, side="right") - 1, 0, len(knot_times) - 2)
    weight = ((times - knot_times[k]) / (knot_times[k + 1] - knot_times[k])).reshape(-1, *[1] * (values.ndim - 1))
    return values[k] + weight * (values[k + 1] - values[k])


@numba.njit(cache=True)
def knot_before(times: np.ndarray, t: float) -> int:
    """Index of the last of the knot times (K,) at or before t, clamped to the knots."""
    return max(np.searchsorted(times, t, side="right") - 1, 0)


@numba.njit(cache=True)
def linear_at(times: np.ndarray, rows: np.ndarray, t: float) -> np.ndarray:
    """The rows (K, n) at knot times (K,) interpolated linearly at t, held beyond the ends: (n,), new.
    `interpolate` for one time, compiled: the plan follower evaluates a plan every step."""
    if t <= times[0] or len(times) == 1:
        return rows[0].copy()
    if t >= times[-1]:
        return rows[-1].copy()
    k = knot_before(times, t)
    weight = (t - times[k]) / (times[k + 1] - times[k])
    return rows[k] + weight * (rows[k + 1] - rows[k])


_DERIVED = ("normal_forces", "hand_positions")
_ARRAYS = ("times", "states", "inputs", "contact_forces", *_DERIVED)


def _set_array(plan, name: str, value) -> None:
    array = np.array(value)
    array.setflags(write=False)
    object.__setattr__(plan, name, array)


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """A planned trajectory over knots at absolute times.

    times (K,) s; states (K, 16) (layout of wallbounce.layout); inputs (K, m) applied from each knot to
    the next (the last row repeats for holding); contact_forces (K, 2, 3) world N, per arm;
    normal_forces (K, 2) N, per arm; hand_positions (K, 2, 3) world m.
    States, forces and hand positions interpolate linearly between knots, inputs hold.
    A plan is never changed once made: it keeps read-only copies of the arrays it is given, so a deep
    copy of it can be the plan itself.

    `geometry`, given with normal_forces and hand_positions None: a picklable function (states,
    contact_forces) -> (normal_forces, hand_positions) that derives them on their first use. The
    hybrid MPC makes 200 plans a second and a controller following them never reads them.

    An MPC's plan output carries a Plan, or a stand-in for the plan of a tick still being solved
    elsewhere (wallbounce.mpc.worker.PendingPlan). Both answer `pending` (False for a Plan) and
    `start_time` (the tick's time) at once, and `result()`: the Plan itself, or the stand-in's once its
    tick is solved, waiting for it (an empty Plan when the tick left its MPC with none). Any other
    attribute of a stand-in is its Plan's, waited for: a reader that must not wait looks at
    `pending` and `start_time` only.

    `relaxation` (K - 1, 2, n) or None: a hybrid plan's per-stage relaxation of its contact rows that
    can conflict (wallbounce.mpc.hybrid_slack: hand velocity m/s, gap m, joint torques N m), zero where
    the hard rows held;
    `clearance_relaxation` (K - 1, clearance.NUM_SPHERES) or None: how far (m) it let each clearance
    sphere (the body's, then the hands) nearer a shape than the clearance (wallbounce.contact.clearance),
    zero where the clearance held.
    """

    pending: ClassVar[bool] = False

    times: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    contact_forces: np.ndarray
    normal_forces: np.ndarray | None
    hand_positions: np.ndarray | None
    geometry: object = None
    relaxation: np.ndarray | None = None
    clearance_relaxation: np.ndarray | None = None

    def __post_init__(self):
        derived = self.normal_forces is None and self.hand_positions is None
        if derived and self.geometry is None:
            raise ValueError("a Plan needs normal_forces and hand_positions, or a geometry to derive them")
        for name in _DERIVED if derived else ():
            object.__delattr__(self, name)  # __getattr__ derives them when first read
        for name in _ARRAYS:
            if name in self.__dict__:
                _set_array(self, name, getattr(self, name))
        k = len(self.times)
        if np.shape(self.states) != (k, 16) or np.shape(self.contact_forces) != (k, 2, 3):
            raise ValueError(f"Plan.states and contact_forces have shapes {np.shape(self.states)}, "
                             f"{np.shape(self.contact_forces)}, expected ({k}, 16), ({k}, 2, 3)")
        if not derived:
            self._check_derived()
        if np.shape(self.inputs)[0] != k:
            raise ValueError(f"Plan.inputs has {np.shape(self.inputs)[0]} rows for {k} knots")
        if k > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError("Plan.times must increase strictly")

    def _check_derived(self):
        k = len(self.times)
        for name, shape in (("normal_forces", (k, 2)), ("hand_positions", (k, 2, 3))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"Plan.{name} has shape {np.shape(getattr(self, name))}, expected {shape}")

    def __getattr__(self, name):
        # Only reached for attributes not set: the derived ones of a plan with a geometry.
        if name not in _DERIVED or "geometry" not in self.__dict__:
            raise AttributeError(name)
        for field, value in zip(_DERIVED, self.geometry(self.states, self.contact_forces)):
            _set_array(self, field, value)
        self._check_derived()
        return self.__dict__[name]

    @staticmethod
    def empty() -> "Plan":
        """A plan with no knots: what a planner outputs before its first solve."""
        return Plan(times=np.zeros(0), states=np.zeros((0, 16)), inputs=np.zeros((0, 0)),
                    contact_forces=np.zeros((0, 2, 3)), normal_forces=np.zeros((0, 2)),
                    hand_positions=np.zeros((0, 2, 3)))

    def result(self) -> "Plan":
        """The plan itself (see the class docstring: a pending stand-in's waits for its tick)."""
        return self

    @property
    def num_knots(self) -> int:
        return len(self.times)

    @property
    def start_time(self) -> float:
        return float(self.times[0])

    @property
    def end_time(self) -> float:
        return float(self.times[-1])

    @functools.cached_property
    def is_finite(self) -> bool:
        """Whether all its states and inputs are finite."""
        return bool(np.all(np.isfinite(self.states)) and np.all(np.isfinite(self.inputs)))

    def _before(self, t: float) -> int:
        return knot_before(self.times, t)

    def _linear(self, values: np.ndarray, t: float) -> np.ndarray:
        """Rows of `values` (K, ...) interpolated linearly at t, held beyond the ends: a copy."""
        if not len(values):  # the compiled code does not check bounds
            raise IndexError("a plan with no knots has no values")
        return linear_at(self.times, values.reshape(len(values), -1), t).reshape(values.shape[1:])

    def state_at(self, t: float) -> np.ndarray:
        """State (16,) at time t (held at the ends)."""
        return self._linear(self.states, t)

    def states_at(self, times) -> np.ndarray:
        """States (n, 16) at the given times (held at the ends): `state_at` for many times at once."""
        return interpolate(self.times, self.states, times)

    def input_at(self, t: float) -> np.ndarray:
        """Input (m,) of the last knot at or before t (zero-order hold; held at the ends)."""
        return np.array(self.inputs[self._before(t)], float)

    def held_contact_force_at(self, t: float) -> np.ndarray:
        """(2, 3) world force on each hand at the last knot at or before t, N: held over a stage as the
        inputs are (for a hybrid plan, the input's f_c)."""
        return np.array(self.contact_forces[self._before(t)], float)

    def contact_force_at(self, t: float) -> np.ndarray:
        """(2, 3) world force on each hand, N."""
        return self._linear(self.contact_forces, t)

    def normal_force_at(self, t: float) -> np.ndarray:
        return self._linear(self.normal_forces, t)

    def hand_position_at(self, t: float) -> np.ndarray:
        return self._linear(self.hand_positions, t)

    def __deepcopy__(self, memo) -> "Plan":
        # Drake clones a Python abstract state by deep copy, before and after every unrestricted update
        # of its system: PlanLatency's state holds plans and updates every step, so copying their
        # arrays would cost every step. Sharing the immutable value costs nothing.
        return self

    def __reduce__(self):
        # Rebuilt through the constructor (checked, read-only, no caches, derived fields not derived
        # here): plans go to and from MPC worker processes.
        return Plan, tuple(self.__dict__.get(f.name) for f in dataclasses.fields(self))

    def __eq__(self, other) -> bool:
        if not isinstance(other, Plan):
            return NotImplemented
        return all(np.array_equal(getattr(self, name), getattr(other, name)) for name in _ARRAYS)

    def __repr__(self) -> str:
        if not self.num_knots:
            return "Plan(0 knots)"
        peak = np.max(self.normal_forces, axis=0)
        return (f"Plan({self.num_knots} knots, t = [{self.start_time:.3f}, {self.end_time:.3f}] s, "
                f"peak normal force {np.round(peak, 1).tolist()} N)")
