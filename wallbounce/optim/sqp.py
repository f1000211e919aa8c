"""The real-time path: Gauss-Newton SQP steps over variables scaled to order one, with a proximal
term that keeps the steps from oscillating. Each step's QP (`QpData`) goes to one of two back ends
built once and updated in place: `ProgramQp` (Drake's OSQP, the default, or Clarabel),
`MultistageQp` (PIQP) or `ActiveSetQp` (a compiled Riccati active-set solver warm started from the
previous QP, with PIQP behind it)."""

import copy
import functools
import time

import numpy as np

from wallbounce.optim.active_set_qp import ActiveSetQp
from wallbounce.optim.multistage_qp import MultistageQp
from wallbounce.optim.options import SqpOptions
from wallbounce.optim.problem import StepInfo, TrajectoryProblem
from wallbounce.optim.program_qp import ProgramQp
from wallbounce.optim.qp_data import QpData, scaled_columns


def _kept(value):
    """What a cache keeps of a key's value: the value itself when it cannot change (a number, a
    read-only array that owns its data), else a copy."""
    if isinstance(value, float) or isinstance(value, np.ndarray) and value.flags.owndata and not value.flags.writeable:
        return value
    return np.array(value)


QP_SOLVERS = ("osqp", "clarabel", "piqp", "active_set")


def stages_under(previous: np.ndarray, times: np.ndarray) -> np.ndarray:
    """For each stage of the grid `times` (knot times, increasing), the stage of the grid `previous`
    that its midpoint lies in: the first before that grid's start, the last past its end."""
    midpoints = 0.5 * (times[:-1] + times[1:])
    return np.clip(np.searchsorted(previous, midpoints, side="right") - 1, 0, len(previous) - 2)


class RealTimeSqp:
    """Gauss-Newton SQP on a TrajectoryProblem with one QP, built once and updated in place."""

    def __init__(self, problem: TrajectoryProblem, options: SqpOptions | None = None, solver: str = "osqp"):
        """`solver`: the QP solver: "osqp" or "clarabel" (Drake's, through one MathematicalProgram) or
        "piqp" (PIQP's multistage solver) or "active_set" (`ActiveSetQp`)."""
        self.problem = p = problem
        self.options = o = options or SqpOptions()
        if solver not in QP_SOLVERS:
            raise ValueError(f"unknown QP solver '{solver}' (known: {sorted(QP_SOLVERS)})")
        self.solver_name = solver
        N, nx, nu, ng = p.num_intervals, p.num_states, p.num_inputs, p.num_path_constraints
        self._sx, self._su = np.asarray(p.state_scale, float), np.asarray(p.input_scale, float)
        backends = {"piqp": MultistageQp, "active_set": ActiveSetQp}
        self.qp = backends[solver](N, nx, nu, ng, o) if solver in backends else ProgramQp(N, nx, nu, ng, solver, o)
        self._gauss_newton_cache = {}  # name: (the arrays it was computed from, (J, H))
        # Compiled (or loaded from numba's cache) here, where the solver is built, not at its first step.
        scaled_columns(np.zeros((1, 1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 2)))
        self._grid = None  # the knot times of the last set_grid
        # x_{k+1} + S dx_{k+1} = F + A S dx_k + B S du_k, each row divided by its state's scale so that
        # every constraint row is of order one (the QP solvers converge in far fewer iterations); each
        # path row divided by its typical magnitude.
        columns = np.concatenate([self._sx, self._su])
        self._dynamics_scale = columns[None, :] / self._sx[:, None]  # (nx, nx + nu)
        if ng:
            w = 1.0 / (p.path_scale if p.path_scale is not None else np.ones(ng))
            self._path_weights = w
            self._path_scale = w[:, None] * columns[None, :]  # (ng, nx + nu)

    def set_grid(self, times: np.ndarray) -> None:
        """The knot times (N + 1, increasing) of the steps that follow. Where they differ from the last
        grid's and overlap them, a QP back end that starts from the last QP's active set (`ActiveSetQp`)
        carries it over by time: each new stage starts from the last grid's stage that its midpoint lies
        in (the last one past that grid's end), so a stage keeps its constraints' set as the grid slides
        or warps.
        Only the QP's start changes: its solution is the same to the solver's tolerance."""
        times = np.array(times, float)
        previous, self._grid = self._grid, times
        carry_over = getattr(self.qp, "carry_over", None)
        # A grid wholly after the last one (a process that solves a chain's ticks again after others
        # solved the ones between) shares no stage with it: its set stays where it is.
        if previous is None or carry_over is None or np.array_equal(previous, times) or times[0] >= previous[-1]:
            return
        carry_over(stages_under(previous, times))

    def step(self, x0: np.ndarray, x_guess: np.ndarray, u_guess: np.ndarray, proximal_weight: float | None = None,
             iterations: int | None = None):
        """Runs `iterations` (default `options.iterations`) SQP steps from the guess; returns
        (x (N+1, nx), u (N, nu), StepInfo).

        On a QP failure the last good iterate (possibly the guess itself) is returned with success False.
        """
        start = time.perf_counter()
        rho = self.options.proximal_weight if proximal_weight is None else proximal_weight
        x, u = np.array(x_guess, float), np.array(u_guess, float)
        status, qp_iterations, step, success, done = "not run", 0, 0.0, True, 0
        for _ in range(self.options.iterations if iterations is None else iterations):
            dx, du, status, qp_count = self._solve_qp(x0, x, u, rho)
            qp_iterations += qp_count
            done += 1
            if dx is None:
                success = False
                break
            x, u = x + dx * self._sx, u + du * self._su
            step = float(max(np.abs(dx).max(), np.abs(du).max()))
        # Evaluated when read, on a copy of the problem as this tick set it up (its reference and stages
        # are replaced, never changed in place, by the next tick).
        evaluate = functools.partial(type(self.problem).cost_and_defect, copy.copy(self.problem), x, u)
        info = StepInfo(success=success, status=status, iterations=done, qp_iterations=qp_iterations,
                        cost=None, defect=None, step=step, solve_time=time.perf_counter() - start, evaluate=evaluate)
        return x, u, info

    def solve_to_convergence(self, x0, x_guess, u_guess, tolerance=1e-6, max_iterations=200):
        """SQP steps until the scaled step is below `tolerance`; returns (x, u, StepInfo).

        Globalised by a backtracking line search along each QP step on the merit cost +
        DEFECT_PENALTY * sum |defect / scale| (full Gauss-Newton steps cycle on the stiff soft contact).
        The first step is always taken in full: it moves x_0 to x0.
        """
        total = 0
        start = time.perf_counter()
        x, u = np.array(x_guess, float), np.array(u_guess, float)
        qp_iterations, info = 0, None
        for total in range(1, max_iterations + 1):
            x_full, u_full, info = self.step(x0, x, u, iterations=1)
            qp_iterations += info.qp_iterations
            if not info.success:
                break
            if total == 1:
                x, u = x_full, u_full
                continue
            merit = self._merit(x, u)
            for fraction in (1.0, 0.5, 0.25, 0.125, 0.0625):
                x_try, u_try = x + fraction * (x_full - x), u + fraction * (u_full - u)
                if self._merit(x_try, u_try) < merit:
                    break
            x, u = x_try, u_try
            if info.step < tolerance:
                break
        cost, defect = self.problem.cost_and_defect(x, u)
        converged = info is not None and info.success and info.step < tolerance
        return x, u, StepInfo(success=info is not None and info.success, status=info.status if converged
                              else "not converged", iterations=total, qp_iterations=qp_iterations, cost=cost,
                              defect=defect, step=info.step if info else np.inf,
                              solve_time=time.perf_counter() - start)

    DEFECT_PENALTY = 1e2

    def _merit(self, x, u) -> float:
        F, r = self.problem.evaluate(x[:-1], u)
        r_terminal, _ = self.problem.terminal_residuals(x[-1])
        cost = 0.5 * (float(np.sum(r * r)) + float(r_terminal @ r_terminal))
        return cost + self.DEFECT_PENALTY * float(np.abs((x[1:] - F) / self._sx).sum())

    def _gauss_newton(self, name: str, key: tuple, compute):
        """compute() -> (scaled residual Jacobian, Gauss-Newton Hessian), or the read-only arrays it gave
        last time when the arrays of `key` equal last time's: the hybrid MPC's tracking residuals are
        linear, so both are the same every step (and the QP backend skips searching H for nonzeros).
        A key's read-only array that owns its data, or number, that comes again as the same object is
        taken as unchanged without comparing it (as the QP backend takes read-only Hessians)."""
        cached = self._gauss_newton_cache.get(name)
        if cached is not None and all(a is b or np.array_equal(a, b) for a, b in zip(cached[0], key)):
            return cached[1]
        value = compute()
        for array in value:
            array.setflags(write=False)
        self._gauss_newton_cache[name] = (tuple(_kept(a) for a in key), value)
        return value

    def _stage_hessian(self, Jx, Ju, rho):
        J = np.concatenate([Jx * self._sx, Ju * self._su], axis=2)  # (N, nr, nx + nu), scaled columns
        # matmul, not einsum: einsum's unoptimised contraction is most of qp_data's time on these shapes.
        return J, np.swapaxes(J, 1, 2) @ J + rho * np.eye(J.shape[2])

    def _terminal_hessian(self, J_terminal, rho):
        J = J_terminal * self._sx
        return J, J.T @ J + rho * np.eye(J.shape[1])

    def _solve_qp(self, x0, x, u, rho):
        return self.qp.solve(self.qp_data(x0, x, u, rho))

    def qp_data(self, x0, x, u, rho) -> QpData:
        """The QP of one Gauss-Newton step from (x, u) with proximal weight rho (scaled units)."""
        p = self.problem
        sx, su = self._sx, self._su
        dynamics, (r, Jx, Ju), path_rows = p.linearize(x[:-1], u)
        F, A, B = dynamics
        J, H = self._gauss_newton("stage", (Jx, Ju, rho), lambda: self._stage_hessian(Jx, Ju, rho))
        r_terminal, J_terminal = p.terminal_residuals(x[-1])
        J_terminal, H_N = self._gauss_newton("terminal", (J_terminal, rho),
                                             lambda: self._terminal_hessian(J_terminal, rho))
        path = path_lower = path_upper = None
        if p.num_path_constraints:
            G, Gx, Gu = path_rows
            lower, upper = p.path_bounds()
            w = self._path_weights
            path = scaled_columns(Gx, Gu, self._path_scale)
            path_lower, path_upper = (lower - G) * w, (upper - G) * w
        u_lower, u_upper = p.input_bounds()
        x_lower, x_upper = p.state_bounds()
        return QpData(
            H=H, g=(r[:, None, :] @ J)[:, 0], H_N=H_N, g_N=J_terminal.T @ r_terminal,
            initial=(x0 - x[0]) / sx,
            dynamics=scaled_columns(A, B, self._dynamics_scale), dynamics_rhs=(x[1:] - F) / sx,
            path=path, path_lower=path_lower, path_upper=path_upper,
            u_lower=(u_lower - u) / su, u_upper=(u_upper - u) / su,
            x_lower=(x_lower - x[1:]) / sx, x_upper=(x_upper - x[1:]) / sx)
