"""Small dense linear algebra compiled with numba, for the compiled one-state maps (wallbounce.model.
srb_compiled, the arm law, the plan follower), the compiled hybrid linearisation and the active-set QP
solver: 3-vectors, 3 x 3 and
5 x 5 matrices in scalar loops, writing into arrays the caller allocates (`*_into`) or wrapping such a
function. Scalar loops, not numpy's `@`: numba's matrix products call BLAS, whose call costs more than a
3 x 3 product, and allocations cost more than the arithmetic on these sizes."""

import numba
import numpy as np

# error_model="numpy": a division by zero gives inf or NaN, as numpy does, instead of raising.
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def matrix_vector(A, x) -> np.ndarray:
    """A x, new."""
    out = np.empty(A.shape[0])
    matrix_vector_into(A, x, out)
    return out


@_jit
def matrix_vector_into(A, x, out) -> None:
    """out = A x."""
    for i in range(A.shape[0]):
        total = 0.0
        for j in range(A.shape[1]):
            total += A[i, j] * x[j]
        out[i] = total


@_jit
def transposed_matrix_vector_into(A, x, out) -> None:
    """out = A^T x."""
    for i in range(A.shape[1]):
        total = 0.0
        for j in range(A.shape[0]):
            total += A[j, i] * x[j]
        out[i] = total


@_jit
def cross3(a, b) -> np.ndarray:
    """a x b for two 3-vectors, new."""
    out = np.empty(3)
    cross_into(a, b, out)
    return out


@_jit
def cross_into(a, b, out) -> None:
    """out = a x b (3,)."""
    out[0], out[1], out[2] = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]



@_jit
def add_cross_into(a, b, scale, out):
    """out += scale (a x b)."""
    out[0] += scale * (a[1] * b[2] - a[2] * b[1])
    out[1] += scale * (a[2] * b[0] - a[0] * b[2])
    out[2] += scale * (a[0] * b[1] - a[1] * b[0])


@_jit
def dot3(a, b):
    """a . b of two 3-vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_jit
def matrix_matrix_into(a, b, out, accumulate):
    """out = a b, or out += a b; zero entries of a skipped (the rows' Jacobians are mostly zeros)."""
    if not accumulate:
        out[:] = 0.0
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            aik = a[i, k]
            if aik != 0.0:
                for j in range(b.shape[1]):
                    out[i, j] += aik * b[k, j]


@_jit
def inverse_into(m, out):
    """out = m^-1 by Gauss-Jordan elimination with partial pivoting (the 5 x 5 momentum matrix); m is
    reduced to the identity."""
    n = m.shape[0]
    out[:] = 0.0
    for i in range(n):
        out[i, i] = 1.0
    for c in range(n):
        pivot = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[pivot, c]):
                pivot = r
        for j in range(n):
            m[c, j], m[pivot, j] = m[pivot, j], m[c, j]
            out[c, j], out[pivot, j] = out[pivot, j], out[c, j]
        scale = 1.0 / m[c, c]
        for j in range(n):
            m[c, j] *= scale
            out[c, j] *= scale
        for r in range(n):
            factor = m[r, c]
            if r != c and factor != 0.0:
                for j in range(n):
                    m[r, j] -= factor * m[c, j]
                    out[r, j] -= factor * out[c, j]
