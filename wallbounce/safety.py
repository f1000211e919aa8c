"""The last guard before an actuator: a command is computed from finite numbers, or it is zero."""

from __future__ import annotations

import logging
import math

import numpy as np

_log = logging.getLogger("wallbounce.safety")


class NonFiniteGuard:
    """Counts non-finite inputs of one controller and logs the first of each run of them.

    `check(name, values...)` returns True when every value is finite; otherwise the caller outputs
    its safe command (zero torque) instead of anything computed from the inputs.
    """

    def __init__(self, owner: str):
        self.owner = owner
        self.count = 0
        self._in_fault = False

    def check(self, **inputs: np.ndarray) -> bool:
        if _all_finite(inputs.values()):
            if self._in_fault:
                _log.warning("%s: inputs finite again after %d rejected evaluations", self.owner, self.count)
            self._in_fault = False
            return True
        self.count += 1
        if not self._in_fault:
            bad = [name for name, value in inputs.items() if not np.isfinite(value).all()]
            _log.error("%s: non-finite input on %s; commanding zero torque", self.owner, ", ".join(bad))
        self._in_fault = True
        return False


def _all_finite(values) -> bool:
    """Whether every entry of every array is finite. First one Python sum of all the entries: a sum
    holding an inf or a NaN is not finite, so a finite sum proves them all finite, without numpy's
    per-input calls (the guards run six times a step). A sum that overflowed is settled entry by entry."""
    values = list(values)
    if math.isfinite(sum(np.concatenate(values, axis=None).tolist())):
        return True
    return all(np.isfinite(value).all() for value in values)
