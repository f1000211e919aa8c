"""One SQP step's QP, stage by stage, as both QP back ends take it."""

import dataclasses

import numba
import numpy as np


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


def binding_rows(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which path rows with these bounds are equalities and which are (finite) inequalities; the
    others are free on both sides."""
    equality = lower == upper
    return equality, ~equality & ~(np.isinf(lower) & np.isinf(upper))


def _read_only_hessians(qp: QpData) -> tuple | None:
    """(H, H_N) when both are read-only (RealTimeSqp's, which come again as the same arrays while they
    do not change), else None."""
    return None if qp.H.flags.writeable or qp.H_N.flags.writeable else (qp.H, qp.H_N)


def _same_hessians(seen: tuple | None, qp: QpData) -> bool:
    """Whether the QP's Hessians are the very read-only arrays `seen` (from `_read_only_hessians`)."""
    return seen is not None and seen[0] is qp.H and seen[1] is qp.H_N


@numba.njit(cache=True)
def scaled_columns(by_state: np.ndarray, by_input: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """[by_state, by_input] * scale, new (n, m, nx + nu): a stage's Jacobian by state (n, m, nx) and by
    input (n, m, nu) joined along the columns, each entry times scale's (m, nx + nu), as the QP takes
    its dynamics and path rows (`QpData`). The same products as numpy's concatenate-then-multiply,
    to the bit, in one compiled pass: numpy joins the halves with a copy call per row and half, which
    at the hybrid MPC's sizes costs more than the products (CHANGELOG)."""
    n, m, nx = by_state.shape
    nu = by_input.shape[2]
    out = np.empty((n, m, nx + nu))
    for k in range(n):
        for i in range(m):
            for j in range(nx):
                out[k, i, j] = by_state[k, i, j] * scale[i, j]
            for j in range(nu):
                out[k, i, nx + j] = by_input[k, i, j] * scale[i, nx + j]
    return out
