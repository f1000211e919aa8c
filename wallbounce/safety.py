"""The last guard before an actuator: a command is computed from finite numbers, or it is zero."""

from __future__ import annotations

import logging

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
        bad = [name for name, value in inputs.items() if not np.isfinite(value).all()]
        if not bad:
            if self._in_fault:
                _log.warning("%s: inputs finite again after %d rejected evaluations", self.owner, self.count)
            self._in_fault = False
            return True
        self.count += 1
        if not self._in_fault:
            _log.error("%s: non-finite input on %s; commanding zero torque", self.owner, ", ".join(bad))
        self._in_fault = True
        return False
