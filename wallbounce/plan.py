"""Plans are values: what an MPC hands on, evaluable at any time."""

import dataclasses
import functools

import numpy as np
from pydrake.trajectories import PiecewisePolynomial


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """A planned trajectory over knots at absolute times.

    times (K,) s; states (K, 16) (layout of wallbounce.layout); inputs (K, m) applied from each knot to
    the next (the last row repeats for holding); contact_forces (K, 2, 3) world N, per arm;
    normal_forces (K, 2) N, per arm; hand_positions (K, 2, 3) world m.
    States, forces and hand positions interpolate linearly between knots, inputs hold.
    A plan is never changed once made: it keeps read-only copies of the arrays it is given, so a deep
    copy of it can be the plan itself.
    """

    times: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    contact_forces: np.ndarray
    normal_forces: np.ndarray
    hand_positions: np.ndarray

    def __post_init__(self):
        for field in dataclasses.fields(self):
            array = np.array(getattr(self, field.name))
            array.setflags(write=False)
            object.__setattr__(self, field.name, array)
        k = len(self.times)
        shapes = {"states": (k, 16), "contact_forces": (k, 2, 3), "normal_forces": (k, 2),
                  "hand_positions": (k, 2, 3)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"Plan.{name} has shape {np.shape(getattr(self, name))}, expected {shape}")
        if np.shape(self.inputs)[0] != k:
            raise ValueError(f"Plan.inputs has {np.shape(self.inputs)[0]} rows for {k} knots")
        if k > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError("Plan.times must increase strictly")

    @staticmethod
    def empty() -> "Plan":
        """A plan with no knots: what a planner outputs before its first solve."""
        return Plan(times=np.zeros(0), states=np.zeros((0, 16)), inputs=np.zeros((0, 0)),
                    contact_forces=np.zeros((0, 2, 3)), normal_forces=np.zeros((0, 2)),
                    hand_positions=np.zeros((0, 2, 3)))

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
    def _linear(self) -> PiecewisePolynomial:
        samples = np.hstack([self.states, self.contact_forces.reshape(-1, 6), self.normal_forces,
                             self.hand_positions.reshape(-1, 6)]).T
        if self.num_knots == 1:  # FirstOrderHold needs two knots; one knot is a constant
            return PiecewisePolynomial(samples)
        return PiecewisePolynomial.FirstOrderHold(self.times, samples)

    @functools.cached_property
    def is_finite(self) -> bool:
        """Whether all its states and inputs are finite."""
        return bool(np.all(np.isfinite(self.states)) and np.all(np.isfinite(self.inputs)))

    def _clamp(self, t: float) -> float:
        return min(max(t, self.start_time), self.end_time)

    def state_at(self, t: float) -> np.ndarray:
        """State (16,) at time t (held at the ends)."""
        return self._linear.value(self._clamp(t))[:16, 0]

    def input_at(self, t: float) -> np.ndarray:
        """Input (m,) of the last knot at or before t (zero-order hold; held at the ends)."""
        k = np.searchsorted(self.times, self._clamp(t), side="right") - 1
        return np.array(self.inputs[max(k, 0)], float)

    def held_contact_force_at(self, t: float) -> np.ndarray:
        """(2, 3) world force on each hand at the last knot at or before t, N: held over a stage as the
        inputs are (for a hybrid plan, the input's f_c)."""
        k = np.searchsorted(self.times, self._clamp(t), side="right") - 1
        return np.array(self.contact_forces[max(k, 0)], float)

    def contact_force_at(self, t: float) -> np.ndarray:
        """(2, 3) world force on each hand, N."""
        return self._linear.value(self._clamp(t))[16:22, 0].reshape(2, 3)

    def normal_force_at(self, t: float) -> np.ndarray:
        return self._linear.value(self._clamp(t))[22:24, 0]

    def hand_position_at(self, t: float) -> np.ndarray:
        return self._linear.value(self._clamp(t))[24:30, 0].reshape(2, 3)

    def __deepcopy__(self, memo) -> "Plan":
        # Drake clones a Python abstract state by deep copy, before and after every unrestricted update
        # of its system: PlanLatency's state holds plans and updates every step, and copying their
        # arrays and interpolant cost about 0.3 ms a step. Sharing the immutable value costs nothing and
        # keeps the interpolant built once per plan.
        return self

    def __eq__(self, other) -> bool:
        if not isinstance(other, Plan):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
                   for f in dataclasses.fields(self))

    def __repr__(self) -> str:
        if not self.num_knots:
            return "Plan(0 knots)"
        peak = np.max(self.normal_forces, axis=0)
        return (f"Plan({self.num_knots} knots, t = [{self.start_time:.3f}, {self.end_time:.3f}] s, "
                f"peak normal force {np.round(peak, 1).tolist()} N)")
