"""A compiled (numba) active-set solver for the multistage QP of `QpData`, warm started from the
active set of the QP before it.

Each iteration solves the QP with its active set held as equalities: the active rows and bounds enter
the stage costs as a penalty 1/delta with multipliers (the method of multipliers; the penalised problem
is then an unconstrained LQ problem, factored once by a Riccati recursion and solved again for each
multiplier update, which converge at a rate of about delta, and by conjugate gradients where the
active rows are nearly dependent: `_multiplier_steps`). The dynamics and the initial state are
kept exactly by the recursion. The active set is then updated by the primal-dual active-set rule
(Hintermueller, Ito and Kunisch 2002): a bound becomes active where its multiplier plus its violation
points outwards. A point whose active rows hold, whose other rows are inside their bounds and whose
multipliers have the signs of their bounds (all within `eps`) is the QP's minimiser; it is returned.

Sign convention of the multipliers: the Lagrangian adds lambda' (row - bound), so a multiplier is
positive at an upper bound, negative at a lower one, free on an equality row, zero off the active set.
Status codes of a row or bound: INACTIVE, UPPER, LOWER, EQUALITY (path rows with lower = upper).
"""

import numba
import numpy as np

from wallbounce.optim.compiled_algebra import matrix_matrix_into

INACTIVE, UPPER, LOWER, EQUALITY = 0, 1, -1, 2
# Outcomes of `solve`.
SOLVED, NOT_CONVERGED, NOT_POSITIVE = 0, 1, 2
OUTCOMES = ("solved", "not converged", "not positive definite")
# The weight c of a row's violation against its multiplier in the active-set rule. On the hybrid MPC's
# closed-loop QPs 10 took a quarter fewer factorisations than 1 and converged on all but one.
RULE_WEIGHT = 10.0
# An eigenvalue of the multipliers' system below this times delta is taken for dependent active rows
# (`_multiplier_steps`): the nearly dependent rows at a touch-down had about 4e-4.
DEPENDENT = 1e-8


# Reassociation and contraction let LLVM vectorise the small dense loops; no flag assumes finite values.
_FAST = {"contract", "reassoc", "nsz", "arcp"}


@numba.njit(cache=True, fastmath=_FAST)
def _cholesky_solve(L, b):
    """Overwrites b (n, m) with x, L L' x = b, for a lower-triangular L (n, n)."""
    n, m = b.shape
    for i in range(n):
        for j in range(i):
            a = L[i, j]
            for c in range(m):
                b[i, c] -= a * b[j, c]
        d = 1.0 / L[i, i]
        for c in range(m):
            b[i, c] *= d
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            a = L[j, i]
            for c in range(m):
                b[i, c] -= a * b[j, c]
        d = 1.0 / L[i, i]
        for c in range(m):
            b[i, c] *= d


@numba.njit(cache=True, fastmath=_FAST)
def _cholesky_solve_vector(L, b, x):
    """x with L L' x = b, for a lower-triangular L."""
    n = b.shape[0]
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= L[i, j] * x[j]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, n):
            s -= L[j, i] * x[j]
        x[i] = s / L[i, i]


@numba.njit(cache=True, fastmath=_FAST)
def _cholesky(A, L):
    """L (lower triangle; the rest left as it is) with L L' = A; False when A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@numba.njit(cache=True, fastmath=_FAST)
def _add_gram_lower(V, W, Q, rows):
    """The lower triangle of Q += V[:rows]' W[:rows]."""
    for r in range(rows):
        for i in range(Q.shape[0]):
            a = V[r, i]
            if a != 0.0:
                for j in range(i + 1):
                    Q[i, j] += a * W[r, j]


@numba.njit(cache=True)
def _factor(H, H_N, D, C, path_status, u_status, x_status, inv_delta, P, L, K, Qxu, top):
    """The Riccati recursion of the penalised LQ problem with this active set: P[k] the value
    function's Hessian at x_k (k >= 1), L[k] the Cholesky factor of the input block, K[k] the feedback,
    Qxu[k] the state-input block. From stage `top` down (N: all, with P[N]); the stages after it keep
    what they hold, which must be this active set's. False when an input block was not positive
    definite."""
    N, ns = H.shape[0], H.shape[1]
    nx = H_N.shape[0]
    nu = ns - nx
    ng = C.shape[1]
    if top >= N:
        P[N] = H_N
        for i in range(nx):
            if x_status[N - 1, i] != INACTIVE:
                P[N, i, i] += inv_delta
    Q = np.empty((ns, ns))
    V = np.empty((nx + ng, ns))  # the dynamics' rows, then the active path rows
    W = np.empty((nx + ng, ns))  # P_{k+1} times the dynamics' rows, then the active rows / delta
    for k in range(min(top, N - 1), -1, -1):
        V[:nx] = D[k]
        matrix_matrix_into(P[k + 1], V[:nx], W[:nx], False)
        rows = nx
        for r in range(ng):
            if path_status[k, r] != INACTIVE:
                for j in range(ns):
                    V[rows, j] = C[k, r, j]
                    W[rows, j] = C[k, r, j] * inv_delta
                rows += 1
        Q[:] = H[k]
        _add_gram_lower(V, W, Q, rows)
        for j in range(nu):
            if u_status[k, j] != INACTIVE:
                Q[nx + j, nx + j] += inv_delta
        if k > 0:
            for i in range(nx):
                if x_status[k - 1, i] != INACTIVE:
                    Q[i, i] += inv_delta
        if not _cholesky(Q[nx:, nx:], L[k]):
            return False
        for i in range(nx):
            for j in range(nu):
                Qxu[k, i, j] = Q[nx + j, i]
                K[k, j, i] = -Q[nx + j, i]
        _cholesky_solve(L[k], K[k])
        Pk = P[k]
        for i in range(nx):
            for j in range(i + 1):
                Pk[i, j] = Q[i, j]
        for i in range(nx):
            for m in range(nu):
                a = Qxu[k, i, m]
                for j in range(i + 1):
                    Pk[i, j] += a * K[k, m, j]
        for i in range(nx):
            for j in range(i):
                Pk[j, i] = Pk[i, j]
    return True


@numba.njit(cache=True)
def _solve_lq(D, rhs, initial, g, g_N, P, L, K, Qxu, x, u):
    """The minimiser of the factored LQ problem with linear terms (g, g_N), into x (N+1, nx) and u."""
    N, nx = D.shape[0], D.shape[1]
    nu = u.shape[1]
    feedforward = np.empty_like(u)
    p = g_N.copy()
    z = np.empty(nx + nu)
    for k in range(N - 1, -1, -1):
        q = g[k] + D[k].T @ (p - P[k + 1] @ rhs[k])
        _cholesky_solve_vector(L[k], q[nx:], feedforward[k])
        for j in range(nu):
            feedforward[k, j] = -feedforward[k, j]
        p = q[:nx] + Qxu[k] @ feedforward[k]
    x[0] = initial
    for k in range(N):
        u[k] = K[k] @ x[k] + feedforward[k]
        z[:nx] = x[k]
        z[nx:] = u[k]
        x[k + 1] = D[k] @ z - rhs[k]


@numba.njit(cache=True)
def _bound(status, lower, upper):
    return upper if status == UPPER else lower


@numba.njit(cache=True)
def _penalised_gradient(g, g_N, C, path_status, path_lower, path_upper, path_multiplier, u_status,
                        u_lower, u_upper, u_multiplier, x_status, x_lower, x_upper, x_multiplier, inv_delta):
    """The linear terms of the penalised problem: g + sum over active rows of row (lambda - bound / delta)."""
    N, ns = g.shape
    nx = g_N.shape[0]
    gt = g.copy()
    gt_N = g_N.copy()
    for k in range(N):
        for r in range(C.shape[1]):
            s = path_status[k, r]
            if s != INACTIVE:
                gt[k] += C[k, r] * (path_multiplier[k, r] - _bound(s, path_lower[k, r], path_upper[k, r]) * inv_delta)
        for j in range(ns - nx):
            s = u_status[k, j]
            if s != INACTIVE:
                gt[k, nx + j] += u_multiplier[k, j] - _bound(s, u_lower[k, j], u_upper[k, j]) * inv_delta
        for i in range(nx):
            s = x_status[k, i]
            if s != INACTIVE:
                term = x_multiplier[k, i] - _bound(s, x_lower[k, i], x_upper[k, i]) * inv_delta
                if k + 1 < N:
                    gt[k + 1, i] += term
                else:
                    gt_N[i] += term
    return gt, gt_N


@numba.njit(cache=True)
def _path_values(C, x, u):
    N, ng, ns = C.shape
    nx = x.shape[1]
    values = np.empty((N, ng))
    z = np.empty(ns)
    for k in range(N):
        z[:nx] = x[k]
        z[nx:] = u[k]
        values[k] = C[k] @ z
    return values


@numba.njit(cache=True)
def _active_residuals(values, status, lower, upper, out):
    """out = values - bound on the active entries, 0 elsewhere; returns the sum of the squares of out."""
    total = 0.0
    for k in range(values.shape[0]):
        for r in range(values.shape[1]):
            s = status[k, r]
            v = 0.0
            if s != INACTIVE:
                v = values[k, r] - _bound(s, lower[k, r], upper[k, r])
            out[k, r] = v
            total += v * v
    return total


@numba.njit(cache=True)
def _all_active_residuals(values, u, x, path_status, path_lower, path_upper, u_status, u_lower, u_upper,
                          x_status, x_lower, x_upper, r_path, r_u, r_x):
    """`_active_residuals` of the path rows' values (N, ng), the inputs u (N, nu) and the states x[1:]
    into r_path, r_u, r_x; returns the sum of all their squares."""
    return (_active_residuals(values, path_status, path_lower, path_upper, r_path)
            + _active_residuals(u, u_status, u_lower, u_upper, r_u)
            + _active_residuals(x[1:], x_status, x_lower, x_upper, r_x))


@numba.njit(cache=True)
def _kkt_errors(values, status, lower, upper, multiplier, residual, inv_delta):
    """The largest |row - bound| on the active entries, the worst violation of a bound (inactive
    entries) or of the sign of a stationary multiplier, multiplier + residual / delta (active ones;
    `residual` the active rows' row - bound), and the largest |stationary multiplier * residual| (what
    the residual is worth in the objective)."""
    residual_error = kkt_error = gap = 0.0
    for k in range(values.shape[0]):
        for r in range(values.shape[1]):
            s = status[k, r]
            if s == INACTIVE:
                kkt_error = max(kkt_error, values[k, r] - upper[k, r], lower[k, r] - values[k, r])
                continue
            residual_error = max(residual_error, abs(residual[k, r]))
            stationary = multiplier[k, r] + residual[k, r] * inv_delta
            gap = max(gap, abs(stationary * residual[k, r]))
            if s == UPPER:
                kkt_error = max(kkt_error, -stationary)
            elif s == LOWER:
                kkt_error = max(kkt_error, stationary)
    return residual_error, kkt_error, gap


@numba.njit(cache=True)
def _next_active_set(values, status, lower, upper, multiplier, c):
    """The primal-dual active-set rule on the inequality entries; returns how many changed and the
    last stage (row index k) with a change (-1: none)."""
    changed = 0
    last = -1
    for k in range(values.shape[0]):
        for r in range(values.shape[1]):
            s = status[k, r]
            if s == EQUALITY:
                continue
            new = INACTIVE
            if multiplier[k, r] + c * (values[k, r] - upper[k, r]) > 0.0:
                new = UPPER
            elif multiplier[k, r] + c * (values[k, r] - lower[k, r]) < 0.0:
                new = LOWER
            if new == -s:
                # From one bound straight to the other only through inactive: the multiplier that
                # says so is large only where the active rows were inconsistent.
                new = INACTIVE
            if new != s:
                changed += 1
                last = k
                status[k, r] = new
                if new == INACTIVE:
                    multiplier[k, r] = 0.0
    return changed, last


@numba.njit(cache=True)
def prepare_status(status, multiplier, lower, upper, equality_rows):
    """Makes a kept active set fit new bounds: equality rows (when `equality_rows`) EQUALITY, an entry
    active on a bound that is now infinite or that was an equality row INACTIVE (multiplier 0)."""
    for k in range(status.shape[0]):
        for r in range(status.shape[1]):
            s = status[k, r]
            if equality_rows and lower[k, r] == upper[k, r]:
                status[k, r] = EQUALITY
            elif s == EQUALITY or (s == UPPER and np.isinf(upper[k, r])) or (s == LOWER and np.isinf(lower[k, r])):
                status[k, r] = INACTIVE
                multiplier[k, r] = 0.0


@numba.njit(cache=True)
def _multiplier_steps(H, g, H_N, g_N, initial, D, rhs, C, path_lower, path_upper, u_lower, u_upper, x_lower,
                      x_upper, path_status, path_multiplier, u_status, u_multiplier, x_status, x_multiplier,
                      inv_delta, eps, max_solves, conjugate, P, L, K, Qxu, x, u, counts):
    """The multipliers of the active set held (factored in P, L, K, Qxu), in at most `max_solves` LQ
    solves; x, u the penalised minimiser at them. Returns the largest residual of an active row, the
    worst KKT error otherwise (`_kkt_errors`) and the path rows' values (N, ng).

    The active rows' residual r(lambda) = A z(lambda) - b of the penalised minimiser z(lambda) is
    affine in the multipliers, with Jacobian -M, M = A H_delta^-1 A' symmetric positive semidefinite
    (H_delta the Hessian with the penalty, the dynamics eliminated by the recursion): the multipliers
    solve M dlambda = r. An eigenvalue of M is delta s / (delta + s) for an eigenvalue s of A H^-1 A',
    so the plain update lambda += r / delta contracts each direction by delta / (delta + s): fast where
    the rows are well apart, by as little as 1 - 4e-4 a step along rows that are nearly dependent, as
    the last open stage's gap row is on the first closed stage's velocity and gap rows at a
    touch-down (the same hand position through the dynamics, linearised at two knots). Conjugate
    gradients take each such direction in a step or two; they run where the set is the active-set
    rule's fixed point already (`conjugate`) or once the plain updates have met the tolerance. Not
    from the start of a new set: the rule's intermediate sets are often inconsistent (more rows than
    freedom), and on their residual, which no multiplier meets, the conjugate steps were unbounded
    (multipliers of 1e10 and more), where the plain updates grow them by r / delta a step. A step's M p is the penalised problem's response to the linear term A'p
    (zero initial state and dynamics offsets), one LQ solve with the same factorisation, as a plain
    update is. The minimiser is stationary with the multipliers lambda + r / delta, which are the ones
    checked and returned."""
    N, ns = H.shape[0], H.shape[1]
    nx = H_N.shape[0]
    nu = ns - nx
    ng = C.shape[1]
    r_path, r_u, r_x = np.empty((N, ng)), np.empty((N, nu)), np.empty((N, nx))
    x_h, u_h = np.empty((N + 1, nx)), np.empty((N, nu))
    no_g, no_g_N, no_rhs, no_initial = np.zeros((N, ns)), np.zeros(nx), np.zeros((N, nx)), np.zeros(nx)
    counts[0] += 1
    gt, gt_N = _penalised_gradient(g, g_N, C, path_status, path_lower, path_upper, path_multiplier, u_status,
                                   u_lower, u_upper, u_multiplier, x_status, x_lower, x_upper, x_multiplier,
                                   inv_delta)
    _solve_lq(D, rhs, initial, gt, gt_N, P, L, K, Qxu, x, u)
    values = _path_values(C, x, u)
    rr = _all_active_residuals(values, u, x, path_status, path_lower, path_upper, u_status, u_lower, u_upper,
                               x_status, x_lower, x_upper, r_path, r_u, r_x)
    p_path, p_u, p_x = r_path.copy(), r_u.copy(), r_x.copy()
    for solves in range(1, max_solves + 1):
        worst = error = gap = 0.0
        for entries in ((values, path_status, path_lower, path_upper, path_multiplier, r_path),
                        (u, u_status, u_lower, u_upper, u_multiplier, r_u),
                        (x[1:], x_status, x_lower, x_upper, x_multiplier, r_x)):
            residual_error, kkt_error, entries_gap = _kkt_errors(*entries, inv_delta)
            worst, error, gap = max(worst, residual_error), max(error, kkt_error), max(gap, entries_gap)
        if not np.isfinite(rr):
            worst = np.inf  # not a solution (max() above passes NaN over)
        # A KKT point to eps stops the steps only where its residuals are worth at most eps in the
        # objective too (else on to a residual of eps / 100): along nearly dependent rows a
        # multiplier far off moves the rows by little, and a residual within eps with multipliers
        # of 1e4 left the minimiser 1e-2 off Clarabel's on the hybrid MPC's QPs after a touch-down.
        if worst <= 0.01 * eps or (worst <= eps and error <= eps and gap <= eps) or solves == max_solves:
            break
        counts[0] += 1
        gp, gp_N = _penalised_gradient(no_g, no_g_N, C, path_status, path_lower, path_upper, p_path, u_status,
                                       u_lower, u_upper, p_u, x_status, x_lower, x_upper, p_x, 0.0)
        _solve_lq(D, no_rhs, no_initial, gp, gp_N, P, L, K, Qxu, x_h, u_h)
        values_h = _path_values(C, x_h, u_h)
        curvature = -(np.sum(values_h * p_path) + np.sum(u_h * p_u) + np.sum(x_h[1:] * p_x))  # p' M p
        length = np.sum(p_path * p_path) + np.sum(p_u * p_u) + np.sum(p_x * p_x)
        if not curvature > DEPENDENT * length / inv_delta:
            # Along dependent active rows (an eigenvalue below DEPENDENT delta): the residual there
            # is where they are inconsistent, which no multiplier meets.
            break
        conjugate = conjugate or (worst <= eps and error <= eps)
        alpha = rr / curvature if conjugate else inv_delta
        path_multiplier += alpha * p_path
        u_multiplier += alpha * p_u
        x_multiplier += alpha * p_x
        x += alpha * x_h
        u += alpha * u_h
        values += alpha * values_h
        rr_next = _all_active_residuals(values, u, x, path_status, path_lower, path_upper, u_status, u_lower,
                                        u_upper, x_status, x_lower, x_upper, r_path, r_u, r_x)
        beta = rr_next / rr if conjugate else 0.0
        rr = rr_next
        p_path[:] = r_path + beta * p_path
        p_u[:] = r_u + beta * p_u
        p_x[:] = r_x + beta * p_x
    path_multiplier += inv_delta * r_path
    u_multiplier += inv_delta * r_u
    x_multiplier += inv_delta * r_x
    return worst, error, values


@numba.njit(cache=True)
def solve(H, g, H_N, g_N, initial, D, rhs, C, path_lower, path_upper, u_lower, u_upper, x_lower, x_upper,
          path_status, path_multiplier, u_status, u_multiplier, x_status, x_multiplier,
          delta, eps, c, max_iterations, max_multiplier_updates, x, u, counts):
    """Solves the QP (QpData's arrays, C = path) from the active set and multipliers given, which it
    updates in place, into x (N+1, nx) and u (N, nu). Returns (outcome, active-set iterations); adds
    the multiplier updates (LQ solves) to counts[0], the Riccati factorisations to counts[1] and the
    stages they factored to counts[2]."""
    N, ns = H.shape[0], H.shape[1]
    nx = H_N.shape[0]
    nu = ns - nx
    inv_delta = 1.0 / delta
    P = np.empty((N + 1, nx, nx))
    L = np.zeros((N, nu, nu))
    K = np.empty((N, nu, nx))
    Qxu = np.empty((N, nx, nu))
    unchanged = 0  # iterations in a row that left the active set as it was
    top = N  # the last stage whose factorisation the set's change touched (N: P[N] too)
    for iteration in range(1, max_iterations + 1):
        # An unchanged set has the factorisation it had: its iteration only goes on with the
        # multipliers, by conjugate gradients.
        # A changed one is factored again from the last stage it touched down (the recursion runs
        # backwards, so the stages after it keep theirs).
        if unchanged == 0:
            counts[1] += 1
            counts[2] += min(top, N - 1) + 1
            if not _factor(H, H_N, D, C, path_status, u_status, x_status, inv_delta, P, L, K, Qxu, top):
                return NOT_POSITIVE, iteration
        worst, error, values = _multiplier_steps(
            H, g, H_N, g_N, initial, D, rhs, C, path_lower, path_upper, u_lower, u_upper, x_lower, x_upper,
            path_status, path_multiplier, u_status, u_multiplier, x_status, x_multiplier, inv_delta, eps,
            max_multiplier_updates, unchanged > 0, P, L, K, Qxu, x, u, counts)
        if worst <= eps and error <= eps:
            return SOLVED, iteration
        path_changed, path_last = _next_active_set(values, path_status, path_lower, path_upper, path_multiplier, c)
        u_changed, u_last = _next_active_set(u, u_status, u_lower, u_upper, u_multiplier, c)
        x_changed, x_last = _next_active_set(x[1:], x_status, x_lower, x_upper, x_multiplier, c)
        changed = path_changed + u_changed + x_changed
        # A bound on x_{k+1} enters stage k + 1's factorisation (P[N] for k + 1 = N).
        top = max(path_last, u_last, x_last + 1 if x_changed else -1)
        unchanged = unchanged + 1 if not changed else 0
        if unchanged == 2:
            # The set is the rule's fixed point but its rows are not met, even by conjugate
            # gradients: they are inconsistent as equalities.
            return NOT_CONVERGED, iteration
    return NOT_CONVERGED, max_iterations
