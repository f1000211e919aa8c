"""One optimal control problem, two ways to solve it (DESIGN: "one SQP engine, two problems").

A `TrajectoryProblem` states a multiple-shooting optimal control problem over N intervals once:
discrete dynamics x_{k+1} = F(x_k, u_k), stage residuals r_k(x_k, u_k) and terminal residuals r_N(x_N)
whose squared norms (halved) are the cost, path constraints lb_k <= g(x_k, u_k) <= ub_k, and bounds.
Both MPCs are such problems (contact_implicit_mpc, hybrid_mpc).

 - `RealTimeSqp` is the real-time path: Gauss-Newton SQP steps over variables scaled to order one,
   with a proximal term that keeps the steps from oscillating. Each step's QP (`QpData`) goes to one
   of two backends built once and updated in place: `ProgramQp`, a MathematicalProgram solved by
   Drake's OSQP (default) or Clarabel, or `MultistageQp`, PIQP with its multistage KKT solver.
 - `solve_exact` is the exact path: the same nonlinear program to convergence by Ipopt or SNOPT,
   chosen by name, with derivatives handed to the solver through AutoDiffXd.
"""

import copy
import dataclasses
import functools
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

    def linearize(self, x, u):
        """(dynamics(x, u), stage_residuals(x, u), path_constraints(x, u) or None without path rows)
        over all stages; override to share work between them."""
        path = self.path_constraints(x, u) if self.num_path_constraints else None
        return self.dynamics(x, u), self.stage_residuals(x, u), path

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
    steps per call; OSQP's rho, tolerance and iteration cap; PIQP's tolerances and iteration cap."""

    iterations: int = 1
    proximal_weight: float = 1e-2
    osqp_rho: float = 0.01
    osqp_eps: float = 1e-4
    osqp_max_iter: int = 4000
    # 3e-5 in scaled units is 3e-7 m on a gap row and 6e-4 N on a force row, far below what one SQP
    # step a tick leaves (millimetres): on a closed loop's hybrid QPs it took 6.6 PIQP iterations a QP
    # against 7.5 at 1e-6, with the same failures and contact violations. At 1e-7 PIQP stalled on a
    # few contact QPs with the primal residual at 1.3e-7 that Clarabel solved.
    piqp_eps_abs: float = 3e-5
    piqp_eps_rel: float = 3e-6
    # At PIQP's default 1e-4 it declared feasible contact QPs infeasible (Clarabel solved them, and
    # PIQP itself at 1e-8 in 11 iterations): most of the failed ticks of a bi-level closed loop.
    piqp_eps_infeasible: float = 1e-8
    piqp_max_iter: int = 100


@dataclasses.dataclass
class StepInfo:
    """What an SQP call did: success, QP solver status, SQP steps, QP iterations (sum), cost and
    dynamics defect (max abs) at the returned point, step size (max abs, scaled), wall time (s).

    `evaluate`, given with cost and defect None: a picklable function that returns them, called on
    their first use. The real-time step defers them so: they cost the hybrid MPC's tick a tenth of it
    (a dynamics evaluation), and only its statistics read them."""

    success: bool
    status: str
    iterations: int
    qp_iterations: int
    cost: float | None
    defect: float | None
    step: float
    solve_time: float
    evaluate: object = None

    def __post_init__(self):
        if self.cost is None and self.defect is None and self.evaluate is not None:
            del self.cost, self.defect  # __getattr__ evaluates them when first read

    def __getattr__(self, name):
        # Only reached for attributes not set: the deferred cost and defect.
        if name not in ("cost", "defect") or self.__dict__.get("evaluate") is None:
            raise AttributeError(name)
        self.cost, self.defect = self.evaluate()
        self.evaluate = None
        return self.__dict__[name]


@dataclasses.dataclass
class QpData:
    """One SQP step's QP in scaled variables (dx_k = step / state_scale, du_k = step / input_scale),
    stage by stage. With z_k = [dx_k; du_k]:
        min  sum_k 0.5 z_k' H_k z_k + g_k' z_k + 0.5 dx_N' H_N dx_N + g_N' dx_N
        s.t. dx_0 = initial,   dynamics_k z_k - dx_{k+1} = dynamics_rhs_k,
             path_lower_k <= path_k z_k <= path_upper_k,
             u_lower_k <= du_k <= u_upper_k,   x_lower_k <= dx_{k+1} <= x_upper_k.
    Every dynamics and path row is divided by its typical magnitude, so that all are of order one."""

    H: np.ndarray  # (N, nx + nu, nx + nu)
    g: np.ndarray  # (N, nx + nu)
    H_N: np.ndarray  # (nx, nx)
    g_N: np.ndarray  # (nx,)
    initial: np.ndarray  # (nx,)
    dynamics: np.ndarray  # (N, nx, nx + nu)
    dynamics_rhs: np.ndarray  # (N, nx)
    path: np.ndarray | None  # (N, ng, nx + nu)
    path_lower: np.ndarray | None  # (N, ng)
    path_upper: np.ndarray | None
    u_lower: np.ndarray  # (N, nu)
    u_upper: np.ndarray
    x_lower: np.ndarray  # (N, nx), on dx_1..dx_N
    x_upper: np.ndarray


class ProgramQp:
    """The QP as one MathematicalProgram, built once (one quadratic cost per knot, one linear equality
    per interval, one linear constraint per knot, bounding boxes) and updated in place
    (UpdateCoefficients / set_bounds), solved by Drake's OSQP or Clarabel."""

    SOLVERS = {"osqp": OsqpSolver, "clarabel": ClarabelSolver}

    def __init__(self, N: int, nx: int, nu: int, ng: int, solver: str, options: SqpOptions):
        self._solver = self.SOLVERS[solver]()
        self._solver_options = SolverOptions()
        if solver == "osqp":
            for name, value in (("rho", options.osqp_rho), ("max_iter", options.osqp_max_iter), ("polishing", 0),
                                ("eps_abs", options.osqp_eps), ("eps_rel", options.osqp_eps)):
                self._solver_options.SetOption(OsqpSolver.id(), name, value)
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
        self._path = [prog.AddLinearConstraint(np.zeros((ng, nx + nu)), -np.inf * np.ones(ng),
                                               np.inf * np.ones(ng), np.concatenate([self._dx[k], self._du[k]]))
                      for k in range(N)] if ng else []
        self._initial = prog.AddBoundingBoxConstraint(np.zeros(nx), np.zeros(nx), self._dx[0])
        self._input_bounds = [prog.AddBoundingBoxConstraint(-np.inf * np.ones(nu), np.inf * np.ones(nu), self._du[k])
                              for k in range(N)]
        self._state_bounds = [prog.AddBoundingBoxConstraint(-np.inf * np.ones(nx), np.inf * np.ones(nx), self._dx[k])
                              for k in range(1, N + 1)]
        self._minus_identity = -np.eye(nx)

    def solve(self, qp: QpData):
        """(dx (N+1, nx), du (N, nu), status, iterations); dx, du None on failure."""
        for k in range(len(qp.H)):
            self._stage_costs[k].evaluator().UpdateCoefficients(qp.H[k], qp.g[k])
            self._dynamics[k].evaluator().UpdateCoefficients(np.hstack([qp.dynamics[k], self._minus_identity]),
                                                             qp.dynamics_rhs[k])
            if self._path:
                self._path[k].evaluator().UpdateCoefficients(qp.path[k], qp.path_lower[k], qp.path_upper[k])
            self._input_bounds[k].evaluator().set_bounds(qp.u_lower[k], qp.u_upper[k])
            self._state_bounds[k].evaluator().set_bounds(qp.x_lower[k], qp.x_upper[k])
        self._terminal_cost.evaluator().UpdateCoefficients(qp.H_N, qp.g_N)
        self._initial.evaluator().set_bounds(qp.initial, qp.initial)
        result = self._solver.Solve(self.program, None, self._solver_options)
        details = result.get_solver_details()
        iterations = int(getattr(details, "iter", getattr(details, "iterations", 0)))
        status = result.get_solution_result().name
        if not result.is_success():
            return None, None, status, iterations
        return result.GetSolution(self._dx), result.GetSolution(self._du), status, iterations


def binding_rows(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which path rows with these bounds are equalities and which are (finite) inequalities; the
    others are free on both sides."""
    equality = lower == upper
    return equality, ~equality & ~(np.isinf(lower) & np.isinf(upper))


@dataclasses.dataclass
class _SlotLayout:
    """One row-slot count's patterns (each a CSC matrix and the permutation into its data) and the
    PIQP solver set up on them (None until its first QP)."""

    slots: tuple[int, int]
    P: tuple
    A: tuple
    G: tuple | None
    solver: object = None
    hessians: tuple | None = None  # the read-only (H, H_N) the solver holds, if they were read-only
    sources: tuple | None = None  # `MultistageQp._sources` of the last binding rows, after their key


class MultistageQp:
    """The QP handed to PIQP with its multistage KKT solver, which factors the stage-banded KKT system
    in one block recursion over the knots (as HPIPM does for OCS2) instead of as a general sparse
    matrix. Variables are interleaved [dx_0, du_0, dx_1, du_1, ..., dx_N].

    The sparsity pattern is the union of the nonzeros seen so far in each kind of stage block (cost,
    dynamics, path rows; the cost's upper triangle, which is all PIQP reads). The path rows that
    bind, equalities and inequalities apart, fill as many row slots per stage as the stage that needs
    the most (a row free on both sides takes none; other stages' unused slots are zero rows). Each
    such count has a solver of its own, set up on its first QP and updated with new values after:
    the hybrid MPC's QPs need 6 + 2 slots without a contact in the horizon, 7 + 6 with one arm's and
    8 + 10 with both, and the smaller layouts solve in about 10 % less time. Hessians that come again
    as the same read-only arrays (RealTimeSqp's, while the residual Jacobians do not change) are not
    passed on again. Only a QP with a nonzero outside the pattern sets the solvers up again, on the
    grown pattern. The models' Jacobians are analytic, so their structural zeros are exact and the
    pattern settles within the first contact switches.
    Measured on the hybrid MPC's QPs (N = 20): unused rows, even zeroed, cost PIQP time, and posing
    all 24 contact rows of a stage twice took twice the time of the slots."""

    def __init__(self, N: int, nx: int, nu: int, ng: int, options: SqpOptions):
        import piqp  # the real-time path's QP solver; Drake does not wrap it

        self._piqp = piqp
        self.N, self.nx, self.nu, self.ng = N, nx, nu, ng
        ns = nx + nu
        self.num_variables = N * ns + nx
        self._layouts: dict[tuple[int, int], _SlotLayout] = {}
        self.slot_layout: _SlotLayout | None = None  # of the last QP solved
        self._seen_hessians = None  # the last read-only (H, H_N) whose nonzeros are in the masks
        self._options = options
        # The diagonals always: PIQP's proximal terms live there.
        self._masks = {"H": np.eye(ns, dtype=bool), "H_N": np.eye(nx, dtype=bool),
                       "dynamics": np.zeros((nx, ns), bool), "path": np.zeros(ns, bool)}
        self._entries = None  # the masks' nonzeros, for the layouts in use
        self._x_lower = np.full(self.num_variables, -np.inf)
        self._x_upper = np.full(self.num_variables, np.inf)
        self._u_index = (np.arange(N)[:, None] * ns + nx + np.arange(nu)).ravel()
        self._x_index = ((np.arange(N)[:, None] + 1) * ns + np.arange(nx)).ravel()

    def _grow(self, qp: QpData, hessians) -> bool:
        """Adds the QP's nonzeros to the masks; True when any grew. `hessians`: `_read_only_hessians(qp)`."""
        grew = False
        blocks = {"dynamics": qp.dynamics.any(axis=0)}
        if not _same_hessians(self._seen_hessians, qp):
            blocks.update(H=np.triu(qp.H.any(axis=0)), H_N=np.triu(qp.H_N != 0))
            self._seen_hessians = hessians
        # The columns any path row touches; looked for only when a column outside the mask has a nonzero
        # (a reduction over the stages and rows took several times as long as that test).
        if self.ng and qp.path[:, :, ~self._masks["path"]].any():
            blocks["path"] = qp.path.any(axis=(0, 1))
        for name, nonzero in blocks.items():
            if np.any(nonzero & ~self._masks[name]):
                self._masks[name] = self._masks[name] | nonzero
                grew = True
        return grew

    def _layout(self, slots: tuple[int, int]) -> _SlotLayout:
        N, nx, ns = self.N, self.nx, self.nx + self.nu
        (hr, hc), (tr, tc) = self._entries["H"], self._entries["H_N"]
        dr, dc = self._entries["dynamics"]
        (pc,) = self._entries["path"]
        stages = np.arange(N)[:, None]
        P = self._pattern(np.concatenate([(stages * ns + hr).ravel(), N * ns + tr]),
                          np.concatenate([(stages * ns + hc).ravel(), N * ns + tc]), self.num_variables)

        def slot_rows(first_row, count):
            """(rows, cols) of `count` dense path rows per stage from `first_row` on."""
            rows = first_row + stages[:, :, None] * count + np.arange(count)[None, :, None] + 0 * pc
            return rows.ravel(), np.broadcast_to(stages[:, :, None] * ns + pc, rows.shape).ravel()

        # A: the initial state, per interval [dynamics_k | -I], then the binding equality path rows.
        equalities, inequalities = slots
        diagonal = np.arange(nx)
        a_rows = [diagonal, np.concatenate([nx * (stages + 1) + dr, nx * (stages + 1) + diagonal], 1).ravel()]
        a_cols = [diagonal, np.concatenate([stages * ns + dc, (stages + 1) * ns + diagonal], 1).ravel()]
        rows, cols = slot_rows((N + 1) * nx, equalities)
        A = self._pattern(np.concatenate([*a_rows, rows]), np.concatenate([*a_cols, cols]),
                          (N + 1) * nx + N * equalities)
        G = self._pattern(*slot_rows(0, inequalities), N * inequalities) if inequalities else None
        return _SlotLayout(slots, P, A, G)

    def _pattern(self, rows, cols, num_rows):
        """A CSC matrix holding the pattern, and the permutation from values listed in (rows, cols)
        order to its data array."""
        from scipy.sparse import csc_matrix

        order = np.arange(len(rows), dtype=float)
        matrix = csc_matrix((order, (rows, cols)), shape=(num_rows, self.num_variables))
        matrix.sort_indices()
        return matrix, matrix.data.astype(int)

    @staticmethod
    def _filled(pattern, values):
        """The pattern's matrix with new values, in place (PIQP copies what it is given)."""
        matrix, permutation = pattern
        matrix.data[:] = values[permutation]
        return matrix

    def _sources(self, layout: _SlotLayout, equality, inequality):
        """Where the entries of A's and G's data come from in `_values`, and those of b, h_l and h_u in
        `_bounds`, with these binding rows: each stage's binding rows packed into its slots (unused
        slots: zero rows with bounds [-1, 1], always met, and no unbounded rows). The binding rows
        change only with the contact modes; one gather a QP then replaces sorting and packing them."""
        N, nx, ng, ns = self.N, self.nx, self.ng, self.nx + self.nu
        dr, dc = self._entries["dynamics"]
        (pc,) = self._entries["path"]
        path_start = N * nx * ns
        one, minus_one, zero = path_start + N * ng * ns + np.arange(3)  # _VALUE_CONSTANTS
        lower_start = nx + N * nx
        upper_start = lower_start + N * ng
        bound_zero, bound_minus_one, bound_one = upper_start + N * ng + np.arange(3)  # _BOUND_CONSTANTS
        stages = np.arange(N)[:, None]

        def slots(binding, count):
            """The binding rows of each stage in `count` slots: their entries' sources (N, count,
            len(pc)), their rows (N, count) and which slots hold one."""
            order = np.argsort(~binding, axis=1, kind="stable")[:, :count]
            used = binding[stages, order]
            rows = stages * ng + order
            entries = path_start + rows[:, :, None] * ns + pc
            entries[~used] = zero
            return entries, rows, used

        equalities, inequalities = layout.slots
        a_sources = [np.full(nx, one), np.concatenate([(stages * nx + dr) * ns + dc, np.full((N, nx), minus_one)],
                                                      axis=1).ravel()]
        b_sources = [np.arange(lower_start)]
        if equalities:
            entries, rows, used = slots(equality, equalities)
            a_sources.append(entries.ravel())
            b_sources.append(np.where(used, lower_start + rows, bound_zero).ravel())
        g_index = lower_index = upper_index = None
        if inequalities:
            entries, rows, used = slots(inequality, inequalities)
            g_index = entries.ravel()[layout.G[1]]
            lower_index = np.where(used, lower_start + rows, bound_minus_one).ravel()
            upper_index = np.where(used, upper_start + rows, bound_one).ravel()
        return np.concatenate(a_sources)[layout.A[1]], g_index, np.concatenate(b_sources), lower_index, upper_index

    _VALUE_CONSTANTS = np.array([1.0, -1.0, 0.0])
    _BOUND_CONSTANTS = np.array([0.0, -1.0, 1.0])

    def _values(self, qp: QpData):
        """The dynamics' and path rows' entries, then _VALUE_CONSTANTS: what A and G are gathered from."""
        path = [qp.path.ravel()] if self.ng else []
        return np.concatenate([qp.dynamics.ravel(), *path, self._VALUE_CONSTANTS])

    def _bounds(self, qp: QpData):
        """The initial state, the dynamics' right-hand sides, the path rows' bounds, then
        _BOUND_CONSTANTS: what b, h_l and h_u are gathered from."""
        path = [qp.path_lower.ravel(), qp.path_upper.ravel()] if self.ng else []
        return np.concatenate([qp.initial, qp.dynamics_rhs.ravel(), *path, self._BOUND_CONSTANTS])

    def solve(self, qp: QpData):
        equality = inequality = None
        slots = (0, 0)
        key = b""
        if self.ng:
            # Equalities are posed in A: an interior-point method converges poorly on l = g = u.
            equality, inequality = binding_rows(qp.path_lower, qp.path_upper)
            slots = (int(equality.sum(axis=1).max()), int(inequality.sum(axis=1).max()))
            key = equality.tobytes() + inequality.tobytes()
        hessians = _read_only_hessians(qp)
        if self._grow(qp, hessians) or self._entries is None:
            self._entries = {name: np.nonzero(mask) for name, mask in self._masks.items()}
            self._layouts.clear()
        if slots not in self._layouts:
            self._layouts[slots] = self._layout(slots)
        layout = self.slot_layout = self._layouts[slots]
        if layout.sources is None or layout.sources[0] != key:
            layout.sources = key, *self._sources(layout, equality, inequality)
        _, a_index, g_index, b_index, lower_index, upper_index = layout.sources
        data = {"c": np.concatenate([qp.g.ravel(), qp.g_N])}
        if layout.solver is None or not _same_hessians(layout.hessians, qp):
            (hr, hc), (tr, tc) = self._entries["H"], self._entries["H_N"]
            data["P"] = self._filled(layout.P, np.concatenate([qp.H[:, hr, hc].ravel(), qp.H_N[tr, tc]]))
            layout.hessians = hessians  # the same read-only arrays next time: the solver has them
        values, bounds = self._values(qp), self._bounds(qp)
        if g_index is not None:
            data.update(G=self._filled((layout.G[0], g_index), values), h_l=bounds[lower_index],
                        h_u=bounds[upper_index])
        data.update(A=self._filled((layout.A[0], a_index), values), b=bounds[b_index])
        self._x_lower[self._u_index], self._x_upper[self._u_index] = qp.u_lower.ravel(), qp.u_upper.ravel()
        self._x_lower[self._x_index], self._x_upper[self._x_index] = qp.x_lower.ravel(), qp.x_upper.ravel()
        data.update(x_l=self._x_lower, x_u=self._x_upper)
        if layout.solver is None:
            layout.solver = self._new_solver()
            layout.solver.setup(**data)
        else:
            layout.solver.update(**data)
        return self._result(layout.solver)

    def _new_solver(self):
        solver = self._piqp.SparseSolver()
        settings = solver.settings
        settings.kkt_solver = self._piqp.sparse_multistage
        settings.eps_abs = self._options.piqp_eps_abs
        settings.eps_rel = self._options.piqp_eps_rel
        settings.max_iter = self._options.piqp_max_iter
        settings.eps_primal_inf = settings.eps_dual_inf = self._options.piqp_eps_infeasible
        # Near the SQP's fixed point the steps and their objective go to zero and PIQP's
        # duality-gap test stalls (gap 1e-5..1e-8 with residuals at 1e-10): residuals decide.
        settings.check_duality_gap = False
        # The variables and rows are scaled to order one already; the equilibration of the first
        # QP serves the later ones (recomputing it took a third of a step).
        settings.preconditioner_reuse_on_update = True
        settings.verbose = False
        # One thread: each MPC has a process (and a core) of its own already.
        settings.num_threads = 1
        return solver

    def _result(self, solver):
        """(dx (N+1, nx), du (N, nu), status, iterations) of the solve; dx, du None on failure."""
        nx, nu, N = self.nx, self.nu, self.N
        status = solver.solve()
        result = solver.result
        iterations = int(result.info.iter)
        z = result.x
        if status != self._piqp.PIQP_SOLVED or not np.isfinite(z).all():
            return None, None, status.name, iterations
        ns = nx + nu
        stages = z[:N * ns].reshape(N, ns)
        dx = np.vstack([stages[:, :nx], z[N * ns:][None]])
        return dx, stages[:, nx:].copy(), status.name, iterations


def _read_only_hessians(qp: QpData) -> tuple | None:
    """(H, H_N) when both are read-only (RealTimeSqp's, which come again as the same arrays while they
    do not change), else None."""
    return None if qp.H.flags.writeable or qp.H_N.flags.writeable else (qp.H, qp.H_N)


def _same_hessians(seen: tuple | None, qp: QpData) -> bool:
    """Whether the QP's Hessians are the very read-only arrays `seen` (from `_read_only_hessians`)."""
    return seen is not None and seen[0] is qp.H and seen[1] is qp.H_N


def _kept(value):
    """What a cache keeps of a key's value: the value itself when it cannot change (a number, a
    read-only array that owns its data), else a copy."""
    if isinstance(value, float) or isinstance(value, np.ndarray) and value.flags.owndata and not value.flags.writeable:
        return value
    return np.array(value)


QP_SOLVERS = ("osqp", "clarabel", "piqp")


class RealTimeSqp:
    """Gauss-Newton SQP on a TrajectoryProblem with one QP, built once and updated in place."""

    def __init__(self, problem: TrajectoryProblem, options: SqpOptions | None = None, solver: str = "osqp"):
        """`solver`: the QP solver: "osqp" or "clarabel" (Drake's, through one MathematicalProgram) or
        "piqp" (PIQP's multistage solver)."""
        self.problem = p = problem
        self.options = o = options or SqpOptions()
        if solver not in QP_SOLVERS:
            raise ValueError(f"unknown QP solver '{solver}' (known: {sorted(QP_SOLVERS)})")
        self.solver_name = solver
        N, nx, nu, ng = p.num_intervals, p.num_states, p.num_inputs, p.num_path_constraints
        self._sx, self._su = np.asarray(p.state_scale, float), np.asarray(p.input_scale, float)
        self.qp = MultistageQp(N, nx, nu, ng, o) if solver == "piqp" else \
            ProgramQp(N, nx, nu, ng, solver, o)
        self._gauss_newton_cache = {}  # name: (the arrays it was computed from, (J, H))
        # x_{k+1} + S dx_{k+1} = F + A S dx_k + B S du_k, each row divided by its state's scale so that
        # every constraint row is of order one (the QP solvers converge in far fewer iterations); each
        # path row divided by its typical magnitude.
        columns = np.concatenate([self._sx, self._su])
        self._dynamics_scale = columns[None, :] / self._sx[:, None]  # (nx, nx + nu)
        if ng:
            w = 1.0 / (p.path_scale if p.path_scale is not None else np.ones(ng))
            self._path_weights = w
            self._path_scale = w[:, None] * columns[None, :]  # (ng, nx + nu)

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
        # matmul, not einsum: einsum's unoptimised contraction took 0.8 ms of a 1 ms qp_data here.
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
            path = np.concatenate([Gx, Gu], axis=2) * self._path_scale
            path_lower, path_upper = (lower - G) * w, (upper - G) * w
        u_lower, u_upper = p.input_bounds()
        x_lower, x_upper = p.state_bounds()
        return QpData(
            H=H, g=(r[:, None, :] @ J)[:, 0], H_N=H_N, g_N=J_terminal.T @ r_terminal,
            initial=(x0 - x[0]) / sx,
            dynamics=np.concatenate([A, B], axis=2) * self._dynamics_scale, dynamics_rhs=(x[1:] - F) / sx,
            path=path, path_lower=path_lower, path_upper=path_upper,
            u_lower=(u_lower - u) / su, u_upper=(u_upper - u) / su,
            x_lower=(x_lower - x[1:]) / sx, x_upper=(x_upper - x[1:]) / sx)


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
