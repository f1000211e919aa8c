"""The hybrid MPC's touch-down speed bounds and its elastic twin (hybrid_slack): relaxed rows against
the complex step, the exact penalty on a feasible problem, a solution where the hard QP has none."""

import numpy as np
import pytest
from derivative_checks import complex_step_jacobian

from wallbounce.contact import clearance, hybrid
from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import HybridInput
from wallbounce.mpc import hybrid_slack
from wallbounce.mpc.hybrid_mpc import (
    INPUT_SCALE,
    STATE_SCALE,
    HybridMpc,
    HybridProblem,
    arrival_time,
    reachable_schedule,
)
from wallbounce.mpc.reference import hold_position
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.system import STAT_STATUS, STATUS_RELAXED, STATUS_SOLVED, TickInputs
from wallbounce.mpc.tracking import hybrid_mpc_params, reference_states, warm_start
from wallbounce.optim.sqp import RealTimeSqp

CONTACT = ContactParams(touch_down_speed=0.2)  # the touch-down bound on (0.1 m/s by default)
WALL = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])  # face at x = 0.7
REFERENCE = hold_position([0.2, 0.0])


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def _problems(model, schedule, x0_velocity=1.0):
    """(hard problem, its elastic twin, times, x0) on `schedule`, the robot heading for the wall."""
    params = hybrid_mpc_params()
    times = params.dt * np.arange(params.num_intervals + 1)
    hard = HybridProblem(model, WALL, CONTACT, params)
    hard.set_reference(reference_states(REFERENCE, times, 0.0))
    hard.set_schedule(schedule, times)
    elastic = HybridProblem(model, WALL, CONTACT, params, elastic=True)
    elastic.set_up_as(hard)
    return hard, elastic, times, srb.upright_states(model, [0.0, 0.0], [x0_velocity, 0.0])[0]


def test_touch_down_speed_bounds_by_hand():
    # Arm 0 touches down at stage 3 (t = 0.3) and again at stage 8 after a lift-off at stage 6; arm 1
    # is closed from the start (no approach) and never touches down again.
    times = 0.1 * np.arange(11)
    modes = np.zeros((10, 2), bool)
    modes[3:6, 0] = modes[8:, 0] = True
    modes[:4, 1] = True
    params = ContactParams(touch_down_speed=0.2, touch_down_deceleration=4.0)
    speeds = hybrid.approach_speeds(modes, times, params)
    # Stage k's midpoint is 0.1 k + 0.05; v = 0.2 + 4 (t_touch - t_mid), the profile's mean over the stage.
    np.testing.assert_allclose(speeds[:3, 0], [1.2, 0.8, 0.4])
    np.testing.assert_allclose(speeds[6:8, 0], [0.8, 0.4])
    assert np.all(np.isinf(speeds[3:6, 0])) and np.all(np.isinf(speeds[8:, 0])) and np.all(np.isinf(speeds[:, 1]))
    lower, upper = hybrid.approach_bounds(np.array([-np.inf, 0.0]), np.array([np.inf, 0.0]), np.array([0.5, 0.5]))
    np.testing.assert_array_equal(lower, [-0.5, 0.0])  # tightens, never loosens (closed: = 0 stays)
    np.testing.assert_array_equal(upper, [0.5, 0.0])


def test_the_hybrid_problem_bounds_the_normal_speed_before_a_touch_down(model):
    hard, _, times, _ = _problems(model, ContactSchedule((((0.35, 1.7),), ())))
    lower, upper = hard.path_bounds()
    row = hybrid.VELOCITY.start
    touch_down = int(np.flatnonzero(hard.modes[:, 0])[0])
    midpoints = 0.5 * (times[:touch_down] + times[1:touch_down + 1])
    expected = CONTACT.touch_down_speed + CONTACT.touch_down_deceleration * (times[touch_down] - midpoints)
    np.testing.assert_allclose(upper[1:touch_down, row], expected[1:])
    np.testing.assert_allclose(lower[1:touch_down, row], -expected[1:])
    assert lower[0, row] == -np.inf and upper[0, row] == np.inf  # knot 0 is the measurement: free
    assert np.all(np.isinf(upper[:, hybrid.CONSTRAINT_ROWS + row]))  # the right arm touches down nowhere


def test_relaxed_rows_and_their_jacobians_match_the_complex_step(model):
    rng = np.random.default_rng(7)
    _, elastic, _, x0 = _problems(model, ContactSchedule((((0.35, 1.7),), ())))
    n = elastic.num_intervals
    x = np.repeat(x0[None], n, axis=0)
    x[:, layout.POSITION.start] = rng.uniform(0.2, 0.45, n)  # hands a few cm off the wall
    x[:, layout.ARM_POSITIONS] += rng.uniform(-0.2, 0.2, (n, 6))
    u = np.concatenate([rng.uniform(-20, 20, (n, HybridInput.SIZE)),
                        rng.uniform(0.0, 0.05, (n, hybrid_slack.NUM_SLACKS))], axis=1)
    u[:, HybridInput.JOINT_VELOCITY] /= 20.0
    g, G_x, G_u = elastic.linearize(x, u)[2]
    S = hybrid_slack.slack_matrix()

    def relaxed(xx, uu):
        u_hybrid = uu[:, :HybridInput.SIZE]
        rows = hybrid.constraint_values(model, CONTACT, WALL, xx, u_hybrid, elastic.dt)
        # An open stage's torque rows are free: left zero (the batch holds each knot's rows in a block).
        closed = np.repeat(elastic.modes, len(xx) // n, axis=0)[:, :, None]
        rows = rows * (closed | (np.arange(hybrid.CONSTRAINT_ROWS) < hybrid.TORQUE.start))
        rows = rows.reshape(len(xx), -1)
        body = clearance.stage_gaps(model, WALL, xx, u_hybrid, elastic.dt, 0.0)
        return np.concatenate([rows, body], axis=1) + uu[:, hybrid_slack.SLACKS] @ S.T

    expected, (E_x, E_u) = complex_step_jacobian(relaxed, x, u)
    np.testing.assert_allclose(g, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(G_x, E_x, rtol=0, atol=1e-9 * np.abs(E_x).max())
    np.testing.assert_allclose(G_u, E_u, rtol=0, atol=1e-9 * np.abs(E_u).max())
    # Each slack pair moves one row of one arm by +-1 (the gap of the left arm: s+ and s- of its row 3).
    gap_plus = 2 * hybrid_slack.RELAXED_ROWS.index(hybrid.GAP)
    np.testing.assert_array_equal(G_u[:, hybrid.GAP, HybridInput.SIZE + gap_plus:HybridInput.SIZE + gap_plus + 2],
                                  np.tile([1.0, -1.0], (n, 1)))
    # ... and each body slack one clearance row by +1 (one-sided: the slacks are non-negative).
    body_rows = slice(hybrid_slack.NUM_ROWS - clearance.NUM_SPHERES, hybrid_slack.NUM_ROWS)
    np.testing.assert_array_equal(G_u[:, body_rows, HybridInput.SIZE + hybrid_slack.NUM_ARM_SLACKS:],
                                  np.broadcast_to(np.eye(clearance.NUM_SPHERES), (n, clearance.NUM_SPHERES,
                                                                                  clearance.NUM_SPHERES)))


def test_where_the_hard_rows_can_be_met_the_elastic_twin_gives_the_same_plan(model):
    hard, elastic, times, x0 = _problems(model, ContactSchedule((((0.35, 1.7),), ())))
    guess = warm_start(None, times, x0, hard.num_inputs, hard)
    params = hybrid_mpc_params()
    x, u, info = RealTimeSqp(hard, params.sqp, params.solver).solve_to_convergence(x0, *guess, 1e-6, 400)
    x_e, u_e, info_e = RealTimeSqp(elastic, params.sqp, params.solver).solve_to_convergence(
        x0, guess[0], hybrid_slack.padded(guess[1]), 1e-6, 400)
    assert info.success and info_e.success, (info.status, info_e.status)
    assert np.abs(hybrid_slack.net_relaxation(u_e[:, hybrid_slack.SLACKS])).max() < 1e-6  # exact penalty
    # Equal to the QPs' tolerance, within 2e-3 of each state's typical magnitude (the largest
    # difference, 1 mrad, is of an arm joint, along which the cost is flattest).
    np.testing.assert_allclose(x_e / STATE_SCALE, x / STATE_SCALE, rtol=0, atol=2e-3)
    # The inputs within 1e-2 of theirs: the touch-down stage's joint rates differ by 0.01 rad/s.
    np.testing.assert_allclose(u_e[:, :HybridInput.SIZE] / INPUT_SCALE, u / INPUT_SCALE, rtol=0, atol=1e-2)
    # The reported cost leaves out the slacks' constant: the same cost.
    assert info_e.cost == pytest.approx(info.cost, rel=1e-4)


def test_a_touch_down_the_hand_cannot_reach_is_solved_elastically(model):
    # Standing still 0.5 m from the wall and told to touch it one stage from now: the hand is 12 cm
    # away and its joints can move it about a centimetre in a stage. The hard QP has no solution; the
    # elastic twin's plan leaves the gap open by what it cannot close.
    mpc = HybridMpc(model, WALL, CONTACT)
    schedule = ContactSchedule((((0.04, 1.0),), ()))
    times = mpc.problem.params.dt * np.arange(mpc.problem.num_intervals + 1)
    times = np.concatenate([[0.0], 0.04 + (times[1:] - 0.05) * (0.96 / 0.95)])
    x0 = srb.upright_states(model, [0.1, 0.0], [0.0, 0.0])[0]
    mpc.problem.set_reference(reference_states(hold_position([0.1, 0.0]), times, 0.0))
    mpc.problem.set_schedule(schedule, times)
    guess = warm_start(None, times, x0, mpc.problem.num_inputs, mpc.problem)
    hard = RealTimeSqp(mpc.problem, mpc.params.sqp, mpc.params.solver).step(x0, *guess)
    assert not hard[2].success
    x, u, info = mpc.elastic_solve(x0, *guess, converge=True)
    assert info.success and u.shape[1] == HybridInput.SIZE + hybrid_slack.NUM_SLACKS
    plan = mpc.make_plan(times, x, u)
    assert plan.inputs.shape[1] == HybridInput.SIZE  # the plan keeps the hybrid inputs, ...
    relaxation = plan.relaxation[:, 0, hybrid_slack.RELAXED_ROWS.index(hybrid.GAP)]
    # ... and the relaxation: the gap it could not close, in the gap row of the touch-down stage
    # (stage 1, the gap at knot 2), and no other; to a centimetre, as the initialisation's 50 SQP
    # steps leave the iterate short of convergence.
    reached = WALL.sphere_contact(plan.hand_positions[2, 0], model.arms.hand_radius)[0]
    assert relaxation[1] == pytest.approx(-reached, abs=1e-2) and reached > 0.05
    stage_1_gap = 1 * 2 * hybrid_slack.NUM_RELAXED + hybrid_slack.RELAXED_ROWS.index(hybrid.GAP)
    assert np.abs(np.delete(plan.relaxation, stage_1_gap)).max() < 1e-4


def test_a_tick_whose_hard_qp_has_no_solution_is_solved_and_reports_its_slack(model):
    # The same unreachable touch-down as above, now as a tick (advance): not a failure (the previous
    # plan kept) but a plan, its status RELAXED, its relaxation counted in the memory. Without the
    # touch-down bound: with it, the tick would first postpone the contact until the hand can reach
    # it (the test below), and the QP would have a solution.
    mpc = HybridMpc(model, WALL, ContactParams(touch_down_speed=None))
    x0 = srb.upright_states(model, [0.1, 0.0], [0.0, 0.0])[0]
    inputs = TickInputs(0.0, x0, hold_position([0.1, 0.0]),
                        {"schedule": ContactSchedule((((0.04, 1.0),), ())), "draft": None})
    memory = mpc.advance(mpc.initial_memory(), inputs)
    assert (memory.status, memory.failures, memory.relaxed) == (STATUS_RELAXED, 0, 1)
    assert memory.statistics[STAT_STATUS] == STATUS_RELAXED
    gap = memory.plan.relaxation[:, 0, hybrid_slack.RELAXED_ROWS.index(hybrid.GAP)]
    assert memory.max_relaxation == pytest.approx(np.abs(memory.plan.relaxation).max())
    # The gap it could not close (reported in m; one SQP step from the cold start, so not yet the
    # converged 12 cm above), in the touch-down stage's gap row.
    assert gap[1] < -0.01
    # A feasible tick after it (no contact scheduled) is solved hard: no slack, status SOLVED.
    inputs = TickInputs(0.005, x0, hold_position([0.1, 0.0]), {"schedule": ContactSchedule(), "draft": None})
    memory = mpc.advance(memory, inputs)
    assert (memory.status, memory.relaxed, memory.plan.relaxation) == (STATUS_SOLVED, 1, None)


def test_a_contact_the_hand_cannot_reach_in_time_is_postponed_until_it_can_keeping_its_length():
    params = ContactParams(touch_down_speed=0.2, touch_down_deceleration=4.0)
    # 0.2 T + 2 T^2 = 0.075 m: T = 0.15 s (hand-solved), after ARRIVED_GAP (5 mm) of an 80 mm gap;
    # without the deceleration term, 0.075 / 0.2.
    assert arrival_time(0.075, params) == pytest.approx(0.15)
    assert arrival_time(0.075, ContactParams(touch_down_speed=0.2, touch_down_deceleration=0.0)) == pytest.approx(0.375)
    schedule = ContactSchedule((((0.95, 1.5), (2.0, 2.5)), ((1.02, 1.1), (1.4, 1.6))))
    gaps = np.array([0.08, 0.08])
    moved = reachable_schedule(schedule, 1.0, gaps, params)
    # Left: begun (0.95) with the hand 80 mm off: from 1.15, for the 0.5 s left of it at 1.0; its
    # next contact, later, unchanged.
    assert moved.intervals[0] == ((pytest.approx(1.15), pytest.approx(1.65)), (2.0, 2.5))
    # Right: a short push that would end (1.1) before the hand can arrive keeps its 0.08 s from
    # 1.15 (it was dropped, and with it a swerve's first push); the one after it is reachable.
    assert moved.intervals[1] == ((pytest.approx(1.15), pytest.approx(1.23)), (1.4, 1.6))
    # Moved into the next contact, the two are one.
    merged = reachable_schedule(ContactSchedule(((), ((1.02, 1.1), (1.2, 1.3)))), 1.0, gaps, params)
    assert merged.intervals[1] == ((pytest.approx(1.15), 1.3),)
    # A contact ended before t is not moved.
    assert reachable_schedule(ContactSchedule((((0.5, 0.9),), ())), 1.0, gaps, params).intervals[0] == ((0.5, 0.9),)
    # A hand on the wall (within ARRIVED_GAP), or no wall at all (inf), keeps its schedule as it is.
    assert reachable_schedule(schedule, 1.0, np.array([0.004, np.inf]), params) is schedule


def test_a_force_the_measured_arm_cannot_hold_is_solved_by_relaxing_its_joint_torques(model):
    # A hanging arm (q = 0) touching the wall, closed from now on, asked for at least 40 N: at the
    # measured posture that needs 0.56 * 40 = 22.4 N m at the shoulder's pitch, over its 20 N m
    # whatever the friction (a force along the arm has no lever), and stage 0's posture is the
    # measurement's. The hard QP has no solution; the elastic twin's relaxes the shoulder's torque row
    # of stage 0 by the 2.4 N m and keeps the hand's rows.
    contact = ContactParams(min_normal_force=40.0, touch_down_speed=None)
    mpc = HybridMpc(model, WALL, contact)
    x0 = srb.upright_states(model, [0.0, 0.0], [0.0, 0.0], arm_positions=np.zeros(6))[0]
    x0[layout.POSITION.start] += 0.7 - model.arms.hand_radius - srb.hand_positions(model, x0[None])[0, 0, 0]
    times = mpc.problem.params.dt * np.arange(mpc.problem.num_intervals + 1)
    mpc.problem.set_reference(reference_states(hold_position(x0[layout.POSITION]), times, 0.0))
    mpc.problem.set_schedule(ContactSchedule((((0.0, 2.0),), ())), times)
    mpc.problem.set_start(x0)
    guess = warm_start(None, times, x0, mpc.problem.num_inputs, mpc.problem)
    assert not RealTimeSqp(mpc.problem, mpc.params.sqp, mpc.params.solver).step(x0, *guess)[2].success
    x, u, info = mpc.elastic_solve(x0, *guess, converge=True)
    assert info.success
    relaxation = mpc.make_plan(times, x, u).relaxation[:, 0]
    pitch = hybrid_slack.RELAXED_ROWS.index(hybrid.TORQUE.start)
    assert abs(relaxation[0, pitch]) == pytest.approx(0.56 * 40.0 - 20.0, abs=0.05)
    hand = [hybrid_slack.RELAXED_ROWS.index(row) for row in (*range(hybrid.VELOCITY.start, hybrid.VELOCITY.stop),
                                                             hybrid.GAP)]
    assert np.abs(relaxation[:, hand]).max() < 1e-3
