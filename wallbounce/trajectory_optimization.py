"""One optimal control problem, two ways to solve it (DESIGN: "one SQP engine, two problems").

A `TrajectoryProblem` states a multiple-shooting optimal control problem over N intervals once:
discrete dynamics x_{k+1} = F(x_k, u_k), stage residuals r_k(x_k, u_k) and terminal residuals r_N(x_N)
whose squared norms (halved) are the cost, path constraints lb_k <= g(x_k, u_k) <= ub_k, and bounds.
Both MPCs are such problems (contact_implicit_mpc, hybrid_mpc).

 - `RealTimeSqp` is the real-time path: Gauss-Newton SQP steps, each a QP built once as a
   MathematicalProgram (one quadratic cost per knot, one linear equality per interval, one linear
   constraint per knot for the path constraints, bounding boxes) and updated in place
   (UpdateCoefficients / set_bounds), over variables scaled to order one, with a proximal term that
   keeps the Gauss-Newton steps from oscillating, solved by OSQP (default) or Clarabel.
 - `solve_exact` is the exact path: the same nonlinear program to convergence by Ipopt or SNOPT,
   chosen by name, with derivatives handed to the solver through AutoDiffXd.
"""

import dataclasses
import time

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (ClarabelSolver, IpoptSolver, MathematicalProgram, OsqpSolver, SnoptSolver,
                             SolverOptions)


class TrajectoryProblem:
    """Interface of an optimal control problem; all arrays batched over the N stages.

    Attributes: num_intervals (N), num_states (nx), num_inputs (nu), num_stage_residuals,
    num_terminal_residuals, num_path_constraints, state_scale (nx,), input_scale (nu,) (typical
    magnitudes; the QP's variables are x / state_scale, u / input_scale).
    Stage functions take the states and inputs of `stages` (indices into 0..N-1; None: all N, in
    order), since stages differ (reference, duration, contact mode).
    """

    num_intervals: int
    num_states: int
    num_inputs: int
    num_stage_residuals: int
    num_terminal_residuals: int
    num_path_constraints: int = 0
    state_scale: np.ndarray
    input_scale: np.ndarray
    path_scale: np.ndarray | None = None  # (ng,) typical magnitude of each path-constraint row

    def dynamics(self, x, u, stages=None):
        """(F (N, nx), dF/dx (N, nx, nx), dF/du (N, nx, nu))."""
        raise NotImplementedError

    def stage_residuals(self, x, u, stages=None):
        """(r (N, nr), dr/dx (N, nr, nx), dr/du (N, nr, nu)) for stages 0..N-1."""
        raise NotImplementedError

    def terminal_residuals(self, x):
        """(r (nrT,), dr/dx (nrT, nx)) at x_N."""
        raise NotImplementedError

    def path_constraints(self, x, u, stages=None):
        """(g (N, ng), dg/dx, dg/du); only called when num_path_constraints > 0."""
        raise NotImplementedError

    def path_bounds(self):
        """(lower (N, ng), upper (N, ng))."""
        raise NotImplementedError

    def input_bounds(self):
        """(lower (nu,), upper (nu,))."""
        raise NotImplementedError

    def state_bounds(self):
        """(lower (nx,), upper (nx,)), applied to x_1..x_N."""
        raise NotImplementedError

    def linearize(self, x, u, stages=None):
        """(dynamics(x, u), stage_residuals(x, u)); override to share work between the two."""
        return self.dynamics(x, u, stages), self.stage_residuals(x, u, stages)

    def evaluate(self, x, u, stages=None):
        """(F (N, nx), r (N, nr)) without derivatives; override with a cheaper value-only path."""
        return self.dynamics(x, u, stages)[0], self.stage_residuals(x, u, stages)[0]

    def cost_and_defect(self, x, u) -> tuple[float, float]:
        """The cost 0.5 (sum_k |r_k|^2 + |r_N|^2) and the max dynamics defect |x_{k+1} - F(x_k, u_k)|
        at states x (N+1, nx) and inputs u (N, nu)."""
        F, r = self.evaluate(x[:-1], u)
        r_terminal, _ = self.terminal_residuals(x[-1])
        cost = 0.5 * (float(np.sum(r * r)) + float(r_terminal @ r_terminal))
        return cost, float(np.abs(x[1:] - F).max())

    @staticmethod
    def stage_rows(stages, n: int):
        """Index of `stages` into per-stage arrays (all of the first n when None)."""
        return slice(0, n) if stages is None else np.asarray(stages)


@dataclasses.dataclass
class SqpOptions:
    """Real-time path settings. `proximal_weight`: weight of |dz|^2 in scaled units; `iterations`: SQP
    steps per call; OSQP tolerances and iteration cap."""

    iterations: int = 1
    proximal_weight: float = 1e-2
    osqp_rho: float = 0.01
    osqp_eps: float = 1e-4
    osqp_max_iter: int = 4000


@dataclasses.dataclass
class StepInfo:
    """What an SQP call did: success, QP solver status, SQP steps, QP iterations (sum), cost and
    dynamics defect (max abs) at the returned point, step size (max abs, scaled), wall time (s)."""

    success: bool
    status: str
    iterations: int
    qp_iterations: int
    cost: float
    defect: float
    step: float
    solve_time: float


QP_SOLVERS = {"osqp": OsqpSolver, "clarabel": ClarabelSolver}


class RealTimeSqp:
    """Gauss-Newton SQP on a TrajectoryProblem with one QP program, built once and updated in place."""

    def __init__(self, problem: TrajectoryProblem, options: SqpOptions | None = None, solver: str = "osqp"):
        """`solver`: the QP solver, "osqp" or "clarabel"."""
        self.problem = p = problem
        self.options = o = options or SqpOptions()
        if solver not in QP_SOLVERS:
            raise ValueError(f"unknown QP solver '{solver}' (known: {sorted(QP_SOLVERS)})")
        self.solver_name = solver
        self._solver = QP_SOLVERS[solver]()
        self._solver_options = SolverOptions()
        if solver == "osqp":
            for name, value in (("rho", o.osqp_rho), ("max_iter", o.osqp_max_iter), ("polishing", 0)):
                self._solver_options.SetOption(OsqpSolver.id(), name, value)
        self._set_qp_tolerance(o.osqp_eps)
        N, nx, nu = p.num_intervals, p.num_states, p.num_inputs
        self._sx, self._su = np.asarray(p.state_scale, float), np.asarray(p.input_scale, float)
        prog = self.program = MathematicalProgram()
        self._dx = prog.NewContinuousVariables(N + 1, nx, "dx")
        self._du = prog.NewContinuousVariables(N, nu, "du")
        self._stage_costs = [prog.AddQuadraticCost(np.eye(nx + nu), np.zeros(nx + nu),
                                                   np.concatenate([self._dx[k], self._du[k]]))
                             for k in range(N)]
        self._terminal_cost = prog.AddQuadraticCost(np.eye(nx), np.zeros(nx), self._dx[N])
        self._dynamics = [prog.AddLinearEqualityConstraint(
            np.zeros((nx, 2 * nx + nu)), np.zeros(nx),
            np.concatenate([self._dx[k], self._du[k], self._dx[k + 1]])) for k in range(N)]
        ng = p.num_path_constraints
        self._path = [prog.AddLinearConstraint(np.zeros((ng, nx + nu)), -np.inf * np.ones(ng),
                                               np.inf * np.ones(ng), np.concatenate([self._dx[k], self._du[k]]))
                      for k in range(N)] if ng else []
        self._initial = prog.AddBoundingBoxConstraint(np.zeros(nx), np.zeros(nx), self._dx[0])
        self._input_bounds = [prog.AddBoundingBoxConstraint(-np.inf * np.ones(nu), np.inf * np.ones(nu), self._du[k])
                              for k in range(N)]
        self._state_bounds = [prog.AddBoundingBoxConstraint(-np.inf * np.ones(nx), np.inf * np.ones(nx), self._dx[k])
                              for k in range(1, N + 1)]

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
        cost, defect = self.problem.cost_and_defect(x, u)
        info = StepInfo(success=success, status=status, iterations=done, qp_iterations=qp_iterations,
                        cost=cost, defect=defect, step=step, solve_time=time.perf_counter() - start)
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

    def _set_qp_tolerance(self, eps: float) -> None:
        if self.solver_name == "osqp":
            for name in ("eps_abs", "eps_rel"):
                self._solver_options.SetOption(OsqpSolver.id(), name, eps)

    def _merit(self, x, u) -> float:
        F, r = self.problem.evaluate(x[:-1], u)
        r_terminal, _ = self.problem.terminal_residuals(x[-1])
        cost = 0.5 * (float(np.sum(r * r)) + float(r_terminal @ r_terminal))
        return cost + self.DEFECT_PENALTY * float(np.abs((x[1:] - F) / self._sx).sum())

    def _solve_qp(self, x0, x, u, rho):
        p = self.problem
        sx, su = self._sx, self._su
        N, nx, nu = p.num_intervals, p.num_states, p.num_inputs
        (F, A, B), (r, Jx, Ju) = p.linearize(x[:-1], u)
        J = np.concatenate([Jx * sx, Ju * su], axis=2)  # (N, nr, nx + nu), scaled columns
        H = np.einsum("kri,krj->kij", J, J) + rho * np.eye(nx + nu)
        g = np.einsum("kri,kr->ki", J, r)
        for k in range(N):
            self._stage_costs[k].evaluator().UpdateCoefficients(H[k], g[k])
        r_terminal, J_terminal = p.terminal_residuals(x[-1])
        J_terminal = J_terminal * sx
        self._terminal_cost.evaluator().UpdateCoefficients(J_terminal.T @ J_terminal + rho * np.eye(nx),
                                                           J_terminal.T @ r_terminal)
        # x_{k+1} + S dx_{k+1} = F + A S dx_k + B S du_k, each row divided by its state's scale so
        # that every constraint row is of order one (OSQP converges in far fewer iterations).
        row = 1.0 / sx[:, None]
        for k in range(N):
            self._dynamics[k].evaluator().UpdateCoefficients(
                np.hstack([A[k] * sx * row, B[k] * su * row, -np.eye(nx)]), (x[k + 1] - F[k]) / sx)
        if self._path:
            G, Gx, Gu = p.path_constraints(x[:-1], u)
            lower, upper = p.path_bounds()
            w = 1.0 / (p.path_scale if p.path_scale is not None else np.ones(p.num_path_constraints))
            Gs = np.concatenate([Gx * sx, Gu * su], axis=2) * w[:, None]
            for k in range(N):
                self._path[k].evaluator().UpdateCoefficients(Gs[k], (lower[k] - G[k]) * w, (upper[k] - G[k]) * w)
        initial = (x0 - x[0]) / sx
        self._initial.evaluator().set_bounds(initial, initial)
        u_lower, u_upper = p.input_bounds()
        x_lower, x_upper = p.state_bounds()
        for k in range(N):
            self._input_bounds[k].evaluator().set_bounds((u_lower - u[k]) / su, (u_upper - u[k]) / su)
            self._state_bounds[k].evaluator().set_bounds((x_lower - x[k + 1]) / sx, (x_upper - x[k + 1]) / sx)
        result = self._solver.Solve(self.program, None, self._solver_options)
        details = result.get_solver_details()
        iterations = int(getattr(details, "iter", getattr(details, "iterations", 0)))
        status = result.get_solution_result().name
        if not result.is_success():
            return None, None, status, iterations
        return result.GetSolution(self._dx), result.GetSolution(self._du), status, iterations


EXACT_SOLVERS = {"ipopt": IpoptSolver, "snopt": SnoptSolver}


def _with_autodiff(value_and_jacobian, scalar: bool = False):
    """Wraps z -> (value, dvalue/dz) as a MathematicalProgram evaluator for floats and AutoDiffXd
    (a constraint's vector, or with `scalar` a cost's value)."""
    def evaluate(z):
        if z.dtype == object:
            value, jacobian = value_and_jacobian(ExtractValue(z).ravel())
            result = InitializeAutoDiff(np.atleast_1d(value), np.atleast_2d(jacobian) @ ExtractGradient(z))
            return result[0, 0] if scalar else result[:, 0]
        value = value_and_jacobian(z)[0]
        return float(value) if scalar else np.atleast_1d(value)
    return evaluate


def solve_exact(problem: TrajectoryProblem, x0, x_guess, u_guess, solver: str = "ipopt",
                max_iterations: int = 500, tolerance: float = 1e-8):
    """Solves the problem's nonlinear program to convergence with Ipopt or SNOPT.

    Returns (x (N+1, nx), u (N, nu), StepInfo). The program is built per call: this is the offline
    reference, not the real-time path.
    """
    if solver not in EXACT_SOLVERS:
        raise ValueError(f"unknown NLP solver '{solver}' (known: {sorted(EXACT_SOLVERS)})")
    p = problem
    N, nx, nu = p.num_intervals, p.num_states, p.num_inputs
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(N + 1, nx, "x")
    u = prog.NewContinuousVariables(N, nu, "u")
    for k in range(N + 1):
        for i in range(nx):
            prog.SetVariableScaling(x[k, i], float(p.state_scale[i]))
    for k in range(N):
        for i in range(nu):
            prog.SetVariableScaling(u[k, i], float(p.input_scale[i]))
    prog.AddBoundingBoxConstraint(x0, x0, x[0])
    u_lower, u_upper = p.input_bounds()
    x_lower, x_upper = p.state_bounds()
    for k in range(N):
        prog.AddBoundingBoxConstraint(u_lower, u_upper, u[k])
        prog.AddBoundingBoxConstraint(x_lower, x_upper, x[k + 1])
    path_lower, path_upper = p.path_bounds() if p.num_path_constraints else (None, None)

    def one_stage(z):
        return z[:nx][None], z[nx:nx + nu][None]

    def defect(k):
        def evaluate(z):
            F, A, B = p.dynamics(*one_stage(z), stages=[k])
            return z[nx + nu:] - F[0], np.hstack([-A[0], -B[0], np.eye(nx)])
        return evaluate

    def stage_cost(k):
        def evaluate(z):
            r, Jx, Ju = p.stage_residuals(*one_stage(z), stages=[k])
            return 0.5 * float(r[0] @ r[0]), r[0] @ np.hstack([Jx[0], Ju[0]])
        return evaluate

    def path(k):
        def evaluate(z):
            G, Gx, Gu = p.path_constraints(*one_stage(z), stages=[k])
            return G[0], np.hstack([Gx[0], Gu[0]])
        return evaluate

    def terminal_cost(z):
        r, J = p.terminal_residuals(z)
        return 0.5 * float(r @ r), r @ J

    for k in range(N):
        stage = np.concatenate([x[k], u[k]])
        prog.AddConstraint(_with_autodiff(defect(k)), np.zeros(nx), np.zeros(nx), np.concatenate([stage, x[k + 1]]))
        prog.AddCost(_with_autodiff(stage_cost(k), scalar=True), stage)
        if p.num_path_constraints:
            prog.AddConstraint(_with_autodiff(path(k)), path_lower[k], path_upper[k], stage)
    prog.AddCost(_with_autodiff(terminal_cost, scalar=True), x[N])
    prog.SetInitialGuess(x, x_guess)
    prog.SetInitialGuess(u, u_guess)
    options = SolverOptions()
    if solver == "ipopt":
        options.SetOption(IpoptSolver.id(), "max_iter", max_iterations)
        options.SetOption(IpoptSolver.id(), "tol", tolerance)
        options.SetOption(IpoptSolver.id(), "print_level", 0)
    else:
        options.SetOption(SnoptSolver.id(), "Major iterations limit", max_iterations)
        options.SetOption(SnoptSolver.id(), "Major optimality tolerance", max(tolerance, 1e-7))
        options.SetOption(SnoptSolver.id(), "Major feasibility tolerance", 1e-9)
    start = time.perf_counter()
    result = EXACT_SOLVERS[solver]().Solve(prog, None, options)
    elapsed = time.perf_counter() - start
    xs, us = result.GetSolution(x), result.GetSolution(u)
    details = result.get_solver_details()
    iterations = int(getattr(details, "iterations", 0) or 0)
    status = result.get_solution_result().name
    if hasattr(details, "info"):
        status += f" (SNOPT info {details.info})"
    cost, defect = p.cost_and_defect(xs, us)
    info = StepInfo(success=result.is_success(), status=status, iterations=iterations,
                    qp_iterations=0, cost=cost, defect=defect, step=0.0, solve_time=elapsed)
    return xs, us, info
