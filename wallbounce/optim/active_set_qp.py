"""The QP back end that starts from the previous QP's active set: the compiled Riccati active-set
solver (`riccati_active_set`), with PIQP's multistage solver (`MultistageQp`) on the same QP when it
does not converge."""

import numpy as np

from wallbounce.optim import riccati_active_set as ras
from wallbounce.optim.multistage_qp import MultistageQp
from wallbounce.optim.options import SqpOptions
from wallbounce.optim.qp_data import QpData


class ActiveSetQp:
    """Solves each QP by `riccati_active_set.solve` from the active set and multipliers of the QP
    solved before it (consecutive real-time SQP steps' QPs differ little, so that set is mostly
    right: one or two Riccati factorisations a QP). The solution is exact to `active_set_eps` in
    scaled units (PIQP's own stops at a residual of `piqp_eps_abs`). A QP not solved in
    `active_set_max_iter` active-set iterations (a cycling set, an infeasible QP) goes to PIQP, whose
    minimiser then gives the active set the next QP starts from; `fallbacks` counts them."""

    # Where a PIQP minimiser lies within this of a bound (scaled units), the bound starts active.
    _ACTIVE_TOLERANCE = 1e-6

    def __init__(self, N: int, nx: int, nu: int, ng: int, options: SqpOptions):
        self.N, self.nx, self.nu, self.ng = N, nx, nu, ng
        self._options = options
        self._fallback = None  # a MultistageQp, made on the first QP that needs it
        self.fallbacks = 0
        # Over all QPs: multiplier updates (LQ solves), Riccati factorisations, stages factored.
        self.counts = np.zeros(3, np.int64)
        self._status = {"path": np.zeros((N, ng), np.int64), "u": np.zeros((N, nu), np.int64),
                        "x": np.zeros((N, nx), np.int64)}
        self._multiplier = {name: np.zeros(status.shape) for name, status in self._status.items()}
        self._no_path = np.zeros((N, 0, nx + nu)), np.zeros((N, 0)), np.zeros((N, 0))

    def carry_over(self, stages: np.ndarray) -> None:
        """The next QP starts from the active set and multipliers of stage `stages[k]` of the last one
        at its stage k (and likewise for the state bounds on x_{k+1}): a warm start for a QP on a new
        grid whose stage k lies over the last grid's stage `stages[k]` (N indices in [0, N))."""
        for name, status in self._status.items():
            self._status[name] = status[stages]
            self._multiplier[name] = self._multiplier[name][stages]

    def _arrays(self, qp: QpData):
        path, path_lower, path_upper = (qp.path, qp.path_lower, qp.path_upper) if self.ng else \
            self._no_path
        return {"path": (path_lower, path_upper), "u": (qp.u_lower, qp.u_upper), "x": (qp.x_lower, qp.x_upper)}, path

    def solve(self, qp: QpData):
        """(dx (N+1, nx), du (N, nu), status, iterations) as `MultistageQp.solve`; iterations counts
        active-set iterations (Riccati factorisations), and PIQP's after a fallback."""
        bounds, path = self._arrays(qp)
        for name, (lower, upper) in bounds.items():
            ras.prepare_status(self._status[name], self._multiplier[name], lower, upper, name == "path")
        o = self._options
        dx, du = np.empty((self.N + 1, self.nx)), np.empty((self.N, self.nu))
        outcome, iterations = ras.solve(
            qp.H, qp.g, qp.H_N, qp.g_N, qp.initial, qp.dynamics, qp.dynamics_rhs, path, *bounds["path"],
            *bounds["u"], *bounds["x"], self._status["path"], self._multiplier["path"], self._status["u"],
            self._multiplier["u"], self._status["x"], self._multiplier["x"], o.active_set_delta, o.active_set_eps,
            ras.RULE_WEIGHT, o.active_set_max_iter, o.active_set_multiplier_updates, dx, du, self.counts)
        if outcome == ras.SOLVED:
            return dx, du, "SOLVED", iterations
        self.fallbacks += 1
        if self._fallback is None:
            self._fallback = MultistageQp(self.N, self.nx, self.nu, self.ng, o)
        dx, du, status, piqp_iterations = self._fallback.solve(qp)
        self._restart(qp, dx, du, bounds, path)
        return dx, du, f"{status} (PIQP; active set: {ras.OUTCOMES[outcome]})", iterations + piqp_iterations

    def _restart(self, qp, dx, du, bounds, path):
        """The active set the next QP starts from: the bounds the PIQP minimiser lies on (none when
        PIQP failed too), with zero multipliers."""
        for name in self._status:
            self._status[name][:] = ras.INACTIVE
            self._multiplier[name][:] = 0.0
        if dx is None:
            return
        values = {"path": np.einsum("kij,kj->ki", path, np.concatenate([dx[:-1], du], axis=1)), "u": du, "x": dx[1:]}
        for name, (lower, upper) in bounds.items():
            status = self._status[name]
            status[np.abs(values[name] - lower) < self._ACTIVE_TOLERANCE] = ras.LOWER
            status[np.abs(values[name] - upper) < self._ACTIVE_TOLERANCE] = ras.UPPER
