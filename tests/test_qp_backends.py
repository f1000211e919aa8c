"""The real-time SQP's QP backends solve the same QpData to the same point."""

import numpy as np
import pytest

from wallbounce.optim.active_set_qp import ActiveSetQp
from wallbounce.optim.multistage_qp import MultistageQp
from wallbounce.optim.options import SqpOptions
from wallbounce.optim.program_qp import ProgramQp
from wallbounce.optim.qp_data import QpData, scaled_columns

N, NX, NU, NG = 6, 3, 2, 4
# Tighter than the real-time default (3e-5 on the MPCs' scaled rows), to compare minimisers to 1e-5.
OPTIONS = SqpOptions(piqp_eps_abs=1e-7, piqp_eps_rel=1e-8)


def _random_qp(seed: int, unused_input: int | None = None, order: np.ndarray | None = None) -> QpData:
    """A strictly convex QP built around a feasible point, with every kind of path row; with
    `unused_input`, that input enters no dynamics row; with `order`, stage k made of the random stage
    `order[k]` (its Hessian, gradient, dynamics, rows and its point's stage values)."""
    rng = np.random.default_rng(seed)
    ns = NX + NU
    M = rng.normal(size=(N, ns, ns))
    dx = rng.uniform(-1, 1, (N + 1, NX))
    du = rng.uniform(-0.4, 0.4, (N, NU))
    dynamics = rng.normal(size=(N, NX, ns)) * 0.5
    if unused_input is not None:
        dynamics[:, :, NX + unused_input] = 0.0
    path = rng.normal(size=(N, NG, ns))
    g = rng.normal(size=(N, ns)) * 3
    if order is not None:
        M, du, dynamics, path, g = M[order], du[order], dynamics[order], path[order], g[order]
        dx = np.concatenate([dx[:-1][order], dx[-1:]])
    z = np.concatenate([dx[:-1], du], axis=1)
    rows = np.einsum("kij,kj->ki", path, z)
    path_lower = np.full((N, NG), -np.inf)
    path_upper = np.full((N, NG), np.inf)
    path_lower[:, 0] = path_upper[:, 0] = rows[:, 0]  # an equality (closed contact rows)
    path_upper[:, 1] = rows[:, 1] + 0.05  # one-sided
    path_lower[:, 2], path_upper[:, 2] = rows[:, 2] - 0.2, rows[:, 2] + 0.2  # two-sided; row 3 free
    return QpData(
        H=M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(ns), g=g,
        H_N=np.eye(NX) * 2.0, g_N=rng.normal(size=NX),
        initial=dx[0], dynamics=dynamics, dynamics_rhs=np.einsum("kij,kj->ki", dynamics, z) - dx[1:],
        path=path, path_lower=path_lower, path_upper=path_upper,
        u_lower=np.full((N, NU), -0.5), u_upper=np.full((N, NU), 0.5),
        x_lower=np.full((N, NX), -3.0), x_upper=np.full((N, NX), 3.0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_piqp_and_clarabel_find_the_same_minimiser(seed):
    qp = _random_qp(seed)
    options = OPTIONS
    dx_c, du_c, status_c, _ = ProgramQp(N, NX, NU, NG, "clarabel", options).solve(qp)
    dx_p, du_p, status_p, iterations = MultistageQp(N, NX, NU, NG, options).solve(qp)
    assert dx_c is not None and dx_p is not None, (status_c, status_p)
    np.testing.assert_allclose(dx_p, dx_c, atol=1e-5)
    np.testing.assert_allclose(du_p, du_c, atol=1e-5)
    assert 0 < iterations < options.piqp_max_iter
    # And the point is feasible: the initial state, the dynamics, the rows and the bounds hold.
    z = np.concatenate([dx_p[:-1], du_p], axis=1)
    np.testing.assert_allclose(dx_p[0], qp.initial, atol=1e-7)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", qp.dynamics, z) - dx_p[1:], qp.dynamics_rhs, atol=1e-7)
    rows = np.einsum("kij,kj->ki", qp.path, z)
    assert np.all(rows >= qp.path_lower - 1e-7) and np.all(rows <= qp.path_upper + 1e-7)
    assert np.all(np.abs(du_p) <= 0.5 + 1e-7)
    # Not a trivial case: some input bound or inequality row is active at the minimiser.
    active = np.isclose(np.abs(du_p), 0.5, atol=1e-6).sum() + np.isclose(rows[:, 1], qp.path_upper[:, 1], atol=1e-6).sum()
    assert active > 0


def test_updates_reuse_the_solver_and_follow_new_data():
    backend = MultistageQp(N, NX, NU, NG, OPTIONS)
    first = backend.solve(_random_qp(3))
    solver = backend.slot_layout.solver
    second = backend.solve(_random_qp(4))
    assert backend.slot_layout.solver is solver
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(_random_qp(4))
    np.testing.assert_allclose(second[1], expected[1], atol=1e-5)
    assert np.abs(first[1] - second[1]).max() > 1e-3


def test_an_infeasible_qp_is_reported_not_returned():
    qp = _random_qp(5)
    qp.u_lower[:] = 1.0  # above the upper bound 0.5
    dx, du, status, _ = MultistageQp(N, NX, NU, NG, OPTIONS).solve(qp)
    assert dx is None and du is None
    assert status != "PIQP_SOLVED"


def test_a_nonzero_outside_the_pattern_grows_it_and_sets_the_solver_up_again():
    sparse = _random_qp(6, unused_input=NU - 1)
    backend = MultistageQp(N, NX, NU, NG, OPTIONS)
    assert backend.solve(sparse)[0] is not None
    solver = backend.slot_layout.solver
    assert backend.solve(sparse)[0] is not None and backend.slot_layout.solver is solver  # same pattern: updated
    dense = _random_qp(7)
    dx, du, _, _ = backend.solve(dense)
    assert backend.slot_layout.solver is not solver
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(dense)
    np.testing.assert_allclose(dx, expected[0], atol=1e-5)
    np.testing.assert_allclose(du, expected[1], atol=1e-5)


def test_binding_rows_fill_as_many_slots_as_the_stage_that_needs_most_each_count_its_own_solver():
    qp = _random_qp(8)  # per stage: one equality row, two inequality rows, one free row
    qp.path_lower[2:, 1], qp.path_upper[2:, 1] = -np.inf, np.inf  # stages 2.. have one inequality
    backend = MultistageQp(N, NX, NU, NG, OPTIONS)
    dx, du, _, _ = backend.solve(qp)
    assert backend.slot_layout.slots == (1, 2)
    assert backend.slot_layout.G[0].shape[0] == 2 * N and backend.slot_layout.A[0].shape[0] == (N + 1) * NX + N
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(qp)
    np.testing.assert_allclose(dx, expected[0], atol=1e-5)
    np.testing.assert_allclose(du, expected[1], atol=1e-5)
    # Fewer binding rows on a later step: a smaller layout and a solver of its own; the first comes back.
    two_rows = backend.slot_layout
    looser = _random_qp(8)
    looser.path_lower[:, 2], looser.path_upper[:, 2] = -np.inf, np.inf
    dx, du, _, _ = backend.solve(looser)
    assert backend.slot_layout.slots == (1, 1) and backend.slot_layout.solver is not two_rows.solver
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(looser)
    np.testing.assert_allclose(du, expected[1], atol=1e-4)
    backend.solve(qp)
    assert backend.slot_layout is two_rows


def test_the_same_read_only_hessians_are_neither_passed_on_nor_searched_for_nonzeros_again():
    qp = _random_qp(9, unused_input=NU - 1)
    qp.H.setflags(write=False)
    qp.H_N.setflags(write=False)
    backend = MultistageQp(N, NX, NU, NG, OPTIONS)
    backend.solve(qp)
    masks = dict(backend._masks)
    assert backend._seen_hessians == (qp.H, qp.H_N)
    # On the same pattern, the solver keeps the Hessians it has: only g and the rest are passed on.
    solver = backend.slot_layout.solver
    same_pattern = _random_qp(12, unused_input=NU - 1)
    same_pattern.H, same_pattern.H_N = qp.H, qp.H_N
    dx, du, _, _ = backend.solve(same_pattern)
    assert backend.slot_layout.solver is solver and backend.slot_layout.hessians == (qp.H, qp.H_N)
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(same_pattern)
    np.testing.assert_allclose(du, expected[1], atol=1e-5)
    # The same arrays again are trusted to hold no new nonzeros; new arrays are searched.
    dense = _random_qp(10)
    dense.H, dense.H_N = qp.H, qp.H_N
    backend.solve(dense)
    assert backend._masks["H"] is masks["H"]
    writeable = _random_qp(11)
    dx, du, _, _ = backend.solve(writeable)
    assert backend._seen_hessians is None  # a writeable H is not remembered
    np.testing.assert_array_equal(backend._masks["H"], np.triu(np.ones((NX + NU, NX + NU), bool)))
    expected = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(writeable)
    np.testing.assert_allclose(du, expected[1], atol=1e-5)


@pytest.mark.parametrize("seed", [0, 2, 5])
def test_the_active_set_solver_from_a_nearby_qps_active_set_finds_clarabels_minimiser(seed):
    """As the real-time SQP uses it: each QP starts from the active set of the one before, here a QP
    with another gradient (its active set differs from this one's in these seeds)."""
    import dataclasses

    qp = _random_qp(seed)
    nearby = dataclasses.replace(qp, g=qp.g + np.random.default_rng(seed + 100).normal(size=qp.g.shape))
    backend = ActiveSetQp(N, NX, NU, NG, OPTIONS)
    backend.solve(nearby)
    fallbacks = backend.fallbacks
    dx, du, status, iterations = backend.solve(qp)
    assert status == "SOLVED" and backend.fallbacks == fallbacks and iterations > 1, status
    dx_c, du_c, status_c, _ = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(qp)
    np.testing.assert_allclose(dx, dx_c, atol=1e-6)
    np.testing.assert_allclose(du, du_c, atol=1e-6)
    # Exact to its tolerance: the initial state, the dynamics, the bounds and the equality rows.
    z = np.concatenate([dx[:-1], du], axis=1)
    np.testing.assert_allclose(dx[0], qp.initial, atol=1e-12)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", qp.dynamics, z) - dx[1:], qp.dynamics_rhs, atol=1e-10)
    rows = np.einsum("kij,kj->ki", qp.path, z)
    np.testing.assert_allclose(rows[:, 0], qp.path_lower[:, 0], atol=1e-7)
    assert np.all(rows >= qp.path_lower - 1e-7) and np.all(rows <= qp.path_upper + 1e-7)
    assert np.all(np.abs(du) <= 0.5 + 1e-7)
    # From the minimiser's own active set, the same QP takes one factorisation.
    assert backend.solve(qp)[2:] == ("SOLVED", 1)


def _scalar_qp(u_upper=np.inf, equality=None):
    """min 0.5 u^2 - 2 u + 0.5 x_1^2 + 0.5 x_0^2 with x_0 = 0, x_1 = x_0 + u (minimiser u = 1), an upper
    bound on u and, if given, the path row u = equality."""
    path = np.array([[[0.0, 1.0]]])
    bound = np.array([[np.inf if equality is None else equality]])
    return QpData(H=np.eye(2)[None], g=np.array([[0.0, -2.0]]), H_N=np.eye(1), g_N=np.zeros(1),
                  initial=np.zeros(1), dynamics=np.array([[[1.0, 1.0]]]), dynamics_rhs=np.zeros((1, 1)),
                  path=path, path_lower=-bound if equality is None else bound, path_upper=bound,
                  u_lower=np.full((1, 1), -np.inf), u_upper=np.full((1, 1), u_upper),
                  x_lower=np.full((1, 1), -np.inf), x_upper=np.full((1, 1), np.inf))


@pytest.mark.parametrize("u_upper, equality, expected", [(np.inf, None, 1.0), (0.5, None, 0.5), (np.inf, 0.25, 0.25),
                                                          (0.5, -1.0, -1.0)])
def test_the_active_set_solver_on_hand_solved_qps(u_upper, equality, expected):
    dx, du, status, _ = ActiveSetQp(1, 1, 1, 1, OPTIONS).solve(_scalar_qp(u_upper, equality))
    assert status == "SOLVED"
    np.testing.assert_allclose(du, [[expected]], atol=1e-9)
    np.testing.assert_allclose(dx, [[0.0], [expected]], atol=1e-9)


@pytest.mark.parametrize("epsilon", [1e-4, 1e-5])
def test_the_active_set_solver_on_a_hand_solved_qp_with_nearly_dependent_rows(epsilon):
    """min 0.5 |u|^2 (x_0 = x_1 = 0) with the rows u_1 = 0 and u_1 + epsilon u_2 >= epsilon: the second,
    nearly the first, binds (u = (0, 1)) with the multipliers (1, -1) / epsilon. Its multipliers' system
    has the eigenvalue epsilon^2 / 2, which the plain updates lambda += r / delta (delta = 1e-6) contract
    by 1 / (1 + epsilon^2 / 2 delta) a step: by 0.995 and 0.99995 at these epsilon, so that they did not
    converge and PIQP took over (as at a touch-down, where the last open stage's gap row is nearly the
    first closed stage's velocity and gap rows)."""
    path = np.array([[[0.0, 1.0, 0.0], [0.0, 1.0, epsilon]]])
    qp = QpData(H=np.eye(3)[None], g=np.zeros((1, 3)), H_N=np.eye(1), g_N=np.zeros(1), initial=np.zeros(1),
                dynamics=np.array([[[1.0, 0.0, 0.0]]]), dynamics_rhs=np.zeros((1, 1)), path=path,
                path_lower=np.array([[0.0, epsilon]]), path_upper=np.array([[0.0, np.inf]]),
                u_lower=np.full((1, 2), -np.inf), u_upper=np.full((1, 2), np.inf),
                x_lower=np.full((1, 1), -np.inf), x_upper=np.full((1, 1), np.inf))
    backend = ActiveSetQp(1, 1, 2, 2, OPTIONS)
    dx, du, status, _ = backend.solve(qp)
    assert status == "SOLVED" and backend.fallbacks == 0, status
    np.testing.assert_allclose(du, [[0.0, 1.0]], atol=1e-9)
    np.testing.assert_allclose(dx, [[0.0], [0.0]], atol=1e-12)
    np.testing.assert_allclose(backend._multiplier["path"], [[1.0 / epsilon, -1.0 / epsilon]], rtol=1e-6)


def test_the_active_set_solver_hands_an_infeasible_qp_to_piqp_which_reports_it():
    qp = _random_qp(5)
    qp.u_lower[:] = 1.0  # above the upper bound 0.5
    backend = ActiveSetQp(N, NX, NU, NG, OPTIONS)
    dx, du, status, _ = backend.solve(qp)
    assert dx is None and du is None and backend.fallbacks == 1
    assert status.startswith("PIQP_PRIMAL_INFEASIBLE") and "PIQP" in status, status
    # The next, feasible QP is solved, from no active set.
    assert not any(status.any() for status in backend._status.values())
    dx, du, status, _ = backend.solve(_random_qp(0))
    assert dx is not None


@pytest.mark.parametrize("seed", [1, 2, 7])
def test_an_active_set_carried_over_to_a_slid_grid_finds_clarabels_minimiser_in_fewer_factorisations(seed):
    """carry_over(stages) starts the next QP from the last one's active set at the stages given: on a
    QP whose stages slid by one (stage k is the last QP's stage k + 1, as a grid one stage on), from
    the set slid with them, it finds the same minimiser (Clarabel's) as from the set left where it
    was, in fewer Riccati factorisations. (These random QPs' dynamics couple the stages strongly, so
    the set does not slide exactly: an iteration cap that lets both starts converge.)"""
    import dataclasses

    options = dataclasses.replace(OPTIONS, active_set_max_iter=100)
    slide = np.concatenate([np.arange(1, N), [N - 1]])
    qp, slid = _random_qp(seed), _random_qp(seed, order=slide)
    loose = np.arange(N) % 2 == 0  # a pattern of bounds that slides with the stages
    qp.u_upper[loose], slid.u_upper[loose[slide]] = np.inf, np.inf
    results = {}
    for carried in (False, True):
        backend = ActiveSetQp(N, NX, NU, NG, options)
        assert backend.solve(qp)[2] == "SOLVED"
        if carried:
            backend.carry_over(slide)
        before = backend.counts.copy()
        dx, du, status, _ = backend.solve(slid)
        assert status == "SOLVED" and backend.fallbacks == 0, status
        results[carried] = dx, du, backend.counts[1] - before[1]
    dx_c, du_c, _, _ = ProgramQp(N, NX, NU, NG, "clarabel", OPTIONS).solve(slid)
    for dx, du, _ in results.values():
        np.testing.assert_allclose(dx, dx_c, atol=1e-6)
        np.testing.assert_allclose(du, du_c, atol=1e-6)
    assert results[True][2] < results[False][2], (results[True][2], results[False][2])


def test_the_stages_under_a_slid_or_warped_grid_are_those_its_midpoints_lie_in():
    from wallbounce.optim.sqp import stages_under

    previous = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(stages_under(previous, previous), [0, 1, 2, 3])
    np.testing.assert_array_equal(stages_under(previous, previous + 0.4), [0, 1, 2, 3])  # less than half a stage
    np.testing.assert_array_equal(stages_under(previous, previous + 0.6), [1, 2, 3, 3])  # the last past the end
    # An event moved from knot 2 (t = 2) to knot 1: the stages before it stretch, those after shrink.
    np.testing.assert_array_equal(stages_under(previous, np.array([0.2, 2.0, 2.8, 3.6, 4.2])), [1, 2, 3, 3])
    np.testing.assert_array_equal(stages_under(previous, np.array([-1.0, 0.5, 1.5, 2.5, 3.5])), [0, 1, 2, 3])


def test_scaled_columns_are_numpys_joined_and_scaled_columns_to_the_bit():
    rng = np.random.default_rng(3)
    by_state, by_input, scale = rng.normal(size=(5, 4, 6)), rng.normal(size=(5, 4, 3)), rng.normal(size=(4, 9))
    expected = np.concatenate([by_state, by_input], axis=2) * scale
    np.testing.assert_array_equal(scaled_columns(by_state, by_input, scale), expected)
    # A strided view as well as arrays of their own (numba compiles each layout).
    wide = rng.normal(size=(5, 4, 8))
    np.testing.assert_array_equal(scaled_columns(by_state, wide[..., :3], scale),
                                  np.concatenate([by_state, wide[..., :3]], axis=2) * scale)
