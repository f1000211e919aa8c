"""Jacobians by complex-step differentiation, for all knots at once.

Every model function of the MPCs (SRB dynamics, forward kinematics, the walls' SDF, the soft contact
model) is written to accept complex arrays and to pick its branches (abs, max, nearest wall) on the
real part, so f(x + i h e_k) = f(x) + i h df/dx e_k to machine precision for h = 1e-30: exact
derivatives with no step-size trade-off. All perturbations of all knots are stacked into one batch
and evaluated in a single vectorised call. Both MPCs use analytic Jacobians (srb, hybrid_contact,
soft.dynamics_and_penalty_jacobians), which the tests check against this and which cost a
fraction as much (scripts/bench_models.py); the contact frame's turn where a surface curves included
(Environment.sphere_frames_derivatives).
"""

import numpy as np

STEP = 1e-30


def complex_step_jacobian(function, *arguments: np.ndarray):
    """Value and Jacobians of a batched function of several batched arguments.

    `function(*arguments)` maps arrays of shape (n, k_1), ..., (n, k_m) to an array (n, ...); it must be
    complex-step safe. Returns (value (n, ...), [J_1 (n, ..., k_1), ..., J_m (n, ..., k_m)]).
    """
    arguments = [np.atleast_2d(np.asarray(a, dtype=float)) for a in arguments]
    n = arguments[0].shape[0]
    sizes = [a.shape[1] for a in arguments]
    total = sum(sizes)
    # Batch row (knot i, perturbation j): argument values of knot i with i*STEP on one column.
    batched = []
    offset = 0
    for a, k in zip(arguments, sizes):
        b = np.repeat(a[:, None, :], total + 1, axis=1).astype(complex)
        b[:, 1 + offset + np.arange(k), np.arange(k)] += 1j * STEP
        batched.append(b.reshape(n * (total + 1), k))
        offset += k
    out = np.asarray(function(*batched))
    out = out.reshape(n, total + 1, *out.shape[1:])
    value = out[:, 0].real
    derivative = np.moveaxis(out[:, 1:].imag / STEP, 1, -1)  # (n, ..., total)
    return value, np.split(derivative, np.cumsum(sizes)[:-1], axis=-1)
