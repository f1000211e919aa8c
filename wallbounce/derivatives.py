"""Jacobians by complex-step differentiation, for all knots at once.

Every model function of the MPCs (SRB dynamics, forward kinematics, the walls' SDF, the soft contact
model) is written to accept complex arrays and to pick its branches (abs, max, nearest wall) on the
real part, so f(x + i h e_k) = f(x) + i h df/dx e_k to machine precision for h = 1e-30: exact
derivatives with no step-size trade-off. All perturbations of all knots are stacked into one batch
and evaluated in a single vectorised call. Chosen by measured speed (scripts/bench_models.py, N = 20
knots, this 2-core machine): the hands' FK with Jacobians 0.50 ms against 0.99 ms for AutoDiffXd
through the MultibodyPlant knot by knot and 4.0 ms for central differences; SRB dynamics 2.6 ms
against 20 ms for central differences (AutoDiffXd cannot run the numpy model).
"""

import numpy as np

STEP = 1e-30


def complex_step_jacobian(function, *arguments: np.ndarray, columns=None):
    """Value and Jacobians of a batched function of several batched arguments.

    `function(*arguments)` maps arrays of shape (n, k_1), ..., (n, k_m) to an array (n, ...); it must be
    complex-step safe. `columns` (optional, one entry per argument): the indices of the argument's
    columns the function depends on, or None for all; the others are not perturbed and get zero
    Jacobian columns, which shrinks the batch where a model is known not to depend on an input.
    Returns (value (n, ...), [J_1 (n, ..., k_1), ..., J_m (n, ..., k_m)]).
    """
    arguments = [np.atleast_2d(np.asarray(a, dtype=float)) for a in arguments]
    n = arguments[0].shape[0]
    sizes = [a.shape[1] for a in arguments]
    columns = [np.arange(k) if c is None else np.asarray(c, int)
               for k, c in zip(sizes, columns or [None] * len(arguments))]
    total = sum(len(c) for c in columns)
    # Batch row (knot i, perturbation j): argument values of knot i with i*STEP on one perturbed column.
    batched = []
    offset = 0
    for a, c in zip(arguments, columns):
        b = np.repeat(a[:, None, :], total + 1, axis=1).astype(complex)
        b[:, 1 + offset + np.arange(len(c)), c] += 1j * STEP
        batched.append(b.reshape(n * (total + 1), a.shape[1]))
        offset += len(c)
    out = np.asarray(function(*batched))
    out = out.reshape(n, total + 1, *out.shape[1:])
    value = out[:, 0].real
    derivative = np.moveaxis(out[:, 1:].imag / STEP, 1, -1)  # (n, ..., total)
    jacobians, offset = [], 0
    for k, c in zip(sizes, columns):
        jacobian = np.zeros((*derivative.shape[:-1], k))
        jacobian[..., c] = derivative[..., offset:offset + len(c)]
        jacobians.append(jacobian)
        offset += len(c)
    return value, jacobians


def held_over_batch(a: np.ndarray, batch: np.ndarray) -> np.ndarray:
    """Per-knot values `a` (n, ...) repeated to match a complex-step batch (n * r, ...) built from n
    knots (knot-major): for an argument that is held fixed while others are perturbed."""
    return np.repeat(a, batch.shape[0] // a.shape[0], axis=0)
