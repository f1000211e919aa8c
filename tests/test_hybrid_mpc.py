"""The hybrid MPC: hard contact constraints on a fixed schedule, real-time vs exact, the LeafSystem."""

import pickle
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from wallbounce.contact import hybrid
from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import HybridInput
from wallbounce.mpc.hybrid_mpc import HybridMemory, HybridMpc, HybridProblem, knots_with_events, make_hybrid_plan
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.reference import Reference, hold_position
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.system import STAT_REJECTED, STAT_STATUS, STATUS_REJECTED, STATUS_SOLVED, TickInputs
from wallbounce.mpc.tracking import MpcParams, TrackingWeights, hybrid_mpc_params, reference_states, warm_start
from wallbounce.optim.active_set_qp import ActiveSetQp
from wallbounce.optim.exact import solve_exact
from wallbounce.optim.program_qp import ProgramQp
from wallbounce.optim.sqp import RealTimeSqp
from wallbounce.sim.model_plant import model_in_the_loop, srb_model_plant

CONTACT = ContactParams()
FIG6_SCHEDULE = ContactSchedule((((0.35, 1.7),), ()))  # the paper's Fig. 6: left arm closed 0.35-1.7 s
WALL = Environment([BoxFootprint.from_segment((0.75, -1.5), (0.75, 1.5), 0.1, 2.0)])  # face at x = 0.7
REFERENCE = hold_position([0.2, 0.0])


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def moving_state(model, velocity_x=1.0):
    return srb.upright_states(model, [0.0, 0.0], [velocity_x, 0.0])[0]


def fig6_problem(model, params=None):
    params = params or hybrid_mpc_params()
    problem = HybridProblem(model, WALL, CONTACT, params)
    times = params.dt * np.arange(params.num_intervals + 1)
    problem.set_reference(reference_states(REFERENCE, times, 0.0))
    problem.set_schedule(FIG6_SCHEDULE, times)
    return problem, times, params


@pytest.fixture(scope="module")
def fig6(model):
    problem, times, params = fig6_problem(model)
    x0 = moving_state(model)
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, u, info = RealTimeSqp(problem, params.sqp, params.solver).solve_to_convergence(x0, *guess, tolerance=1e-5,
                                                                      max_iterations=400)
    return problem, times, x0, x, u, info


def test_events_are_put_on_knots_and_the_others_spread_evenly():
    uniform = 10.0 + 0.05 * np.arange(21)
    times = knots_with_events(uniform, [10.33, 10.9, 12.0, 9.0])  # two inside, two outside the horizon
    assert len(times) == 21 and times[0] == 10.0 and times[-1] == 11.0 and np.all(np.diff(times) > 0)
    assert times[7] == pytest.approx(10.33) and times[18] == pytest.approx(10.9)  # round(0.33 / 0.05) = 7
    for a, b in ((0, 7), (7, 18), (18, 20)):  # even spacing between anchors
        np.testing.assert_allclose(np.diff(times[a:b + 1]), (times[b] - times[a]) / (b - a))
    # An event less than half a stage ahead goes to knot 1; one sharing a knot with an earlier event
    # is left off the grid.
    assert knots_with_events(uniform, [10.005])[1] == pytest.approx(10.005)
    shared = knots_with_events(uniform, [10.30, 10.31])
    assert shared[6] == pytest.approx(10.30) and 10.31 not in shared
    np.testing.assert_allclose(knots_with_events(uniform, []), uniform)


def test_a_hybrid_plan_derives_its_normal_forces_and_hands_when_first_read(fig6):
    problem, times, _, x, u, _ = fig6
    plan = make_hybrid_plan(problem, times, x, u)
    assert "hand_positions" not in vars(plan) and "normal_forces" not in vars(plan)
    copy = pickle.loads(pickle.dumps(plan))  # sent by a worker: still not derived
    assert "hand_positions" not in vars(copy)
    hands = srb.hand_positions(problem.model, x)
    np.testing.assert_array_equal(plan.hand_positions, hands)
    # The left hand is held on the wall (face x = 0.7, normal -x) in contact: its normal force is -f_x.
    closed = np.nonzero(problem.modes[:, 0])[0]
    np.testing.assert_allclose(plan.normal_forces[closed, 0], -plan.contact_forces[closed, 0, 0], atol=1e-9)
    assert plan.normal_forces[closed, 0].max() > 10.0
    assert copy == plan and not plan.hand_positions.flags.writeable
    # An open arm's force is zero by its rows, to the QP's tolerance: the plan's is exactly zero.
    noisy = u.copy()
    noisy[:, HybridInput.CONTACT_FORCE] += 1e-3
    noisy_plan = make_hybrid_plan(problem, times, x, noisy)
    open_knots = ~np.vstack([problem.modes, problem.modes[-1:]])
    assert open_knots.any() and not np.any(noisy_plan.contact_forces[open_knots])
    np.testing.assert_array_equal(noisy_plan.contact_forces[~open_knots], plan.contact_forces[~open_knots] + 1e-3)
    with pytest.raises(ValueError, match="geometry"):
        Plan(times=times, states=x, inputs=plan.inputs, contact_forces=plan.contact_forces, normal_forces=None,
             hand_positions=None)


def test_a_steps_cost_and_defect_are_evaluated_when_read_on_the_problem_as_it_was(model, fig6):
    _, times, x0, x, u, _ = fig6
    problem, _, params = fig6_problem(model)
    sqp = RealTimeSqp(problem, params.sqp, params.solver)
    x_step, u_step, info = sqp.step(x0, x, u)
    sent = pickle.loads(pickle.dumps(info))  # as a worker sends it: still deferred
    assert "cost" not in vars(info) and "cost" not in vars(sent)
    expected = problem.cost_and_defect(x_step, u_step)
    problem.set_reference(reference_states(hold_position([1.0, 0.0]), times, 0.0))  # the next tick's
    assert (info.cost, info.defect) == expected == (sent.cost, sent.defect)
    assert problem.cost_and_defect(x_step, u_step)[0] != expected[0]  # the reference does matter
    assert info.evaluate is None  # evaluated once, the problem's copy let go


def test_a_steps_hessians_are_reused_while_the_residual_jacobians_do_not_change(model, fig6):
    _, _, x0, x, u, _ = fig6
    problem, _, params = fig6_problem(model)
    sqp = RealTimeSqp(problem, params.sqp, params.solver)
    first = sqp.qp_data(x0, x, u, 0.01)
    again = sqp.qp_data(x0, x + 0.01, u + 0.1, 0.01)  # the hybrid MPC's tracking residuals are linear
    assert again.H is first.H and again.H_N is first.H_N and not first.H.flags.writeable
    assert not np.array_equal(again.g, first.g)
    # A different proximal weight, or residuals that change, give new Hessians, as computed afresh.
    other = sqp.qp_data(x0, x, u, 0.02)
    assert other.H is not first.H
    np.testing.assert_allclose(other.H - first.H, 0.01 * np.broadcast_to(np.eye(first.H.shape[1]), first.H.shape),
                               atol=1e-12)
    sqp.qp_data(x0, x, u, 0.01)
    problem._state_weights = 2.0 * problem._state_weights
    problem._rx = 2.0 * problem._rx
    changed = sqp.qp_data(x0, x, u, 0.01)
    fresh = RealTimeSqp(problem, params.sqp, params.solver).qp_data(x0, x, u, 0.01)
    assert changed.H is not first.H
    np.testing.assert_array_equal(changed.H, fresh.H)


def test_fig6_schedule_gives_modes(fig6):
    problem, times, *_ = fig6
    closed = problem.modes[:, 0]
    np.testing.assert_array_equal(closed, (times[:-1] >= 0.35) & (times[:-1] <= 1.7))
    assert not problem.modes[:, 1].any()


def test_refined_plan_satisfies_the_hard_contact_constraints(model, fig6):
    """Closed knots: |D| < 1 mm, hand speed < 1 cm/s, forces in the pyramid; open knots: no force, D >= 0."""
    problem, times, x0, x, u, info = fig6
    assert info.success and info.step < 1e-4, info
    closed = problem.modes
    rows = hybrid.constraint_values(model, CONTACT, WALL, x[:-1], u, problem.dt)
    gaps = rows[..., hybrid.GAP]
    stage = np.arange(problem.num_intervals)
    later = stage >= 1  # knot 0 is the measured state
    assert np.abs(gaps[closed[:, 0] & later, 0]).max() < 1e-3
    # The plan's hand moves between knots as FK of its knot states: its speed over each interval.
    hands = srb.hand_positions(model, x)
    speeds = np.linalg.norm(np.diff(hands, axis=0), axis=-1) / problem.dt
    assert speeds[closed[:, 0] & later, 0].max() < 0.01
    forces = u[:, 3:9].reshape(-1, 2, 3)
    normal = rows[..., hybrid.NORMAL]
    tangent = rows[..., hybrid.TANGENT_PYRAMID]
    vertical = rows[..., hybrid.VERTICAL_PYRAMID]
    assert np.all(normal[closed] >= -1e-6)
    assert np.all(tangent[closed] <= 1e-6) and np.all(vertical[closed] <= 1e-6)
    assert np.abs(forces[~closed]).max() < 1e-6
    assert gaps[~closed].min() >= -1e-6
    assert normal[closed].max() > 5.0  # the closed arm does push
    assert problem.violations(x, u).max() < 1e-6


def test_real_time_converged_matches_exact(model, fig6):
    """SNOPT started at the converged real-time plan stays there: cost within 1 %."""
    problem, times, x0, x, u, info = fig6
    _, _, exact = solve_exact(problem, x0, x, u, solver="snopt", max_iterations=300)
    assert exact.success or "info 41" in exact.status, exact
    assert info.cost == pytest.approx(exact.cost, rel=0.01)


@pytest.mark.parametrize("solver", ["piqp", "clarabel"])
def test_mode_switch_rewrites_bounds_only(model, solver):
    problem, times, params = fig6_problem(model)
    sqp = RealTimeSqp(problem, params.sqp, solver)

    def structure():
        if solver == "clarabel":
            return len(sqp.qp.program.GetAllConstraints())
        layout = sqp.qp.slot_layout  # PIQP: each count of binding rows has its layout, set up once
        return [(m.indptr.tobytes(), m.indices.tobytes()) for m, _ in (layout.P, layout.A, layout.G)], \
            layout.solver

    x0 = moving_state(model)
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    sqp.step(x0, *guess)
    before = structure()
    problem.set_schedule(ContactSchedule(((), ((0.5, 0.8),))), times)
    lower, upper = problem.path_bounds()
    right_gap = hybrid.CONSTRAINT_ROWS + hybrid.GAP
    assert lower[10, right_gap] == upper[10, right_gap] == 0.0  # the right arm touches down at 0.5 s
    assert lower[12, hybrid.CONSTRAINT_ROWS] == upper[12, hybrid.CONSTRAINT_ROWS] == 0.0  # held
    assert lower[9, right_gap] == 0.0 and upper[9, right_gap] == np.inf  # open before
    _, _, info = sqp.step(x0, *guess)
    assert info.success
    assert structure() == before  # the other arm's contact binds as many rows: the same layout


def _closed_loop(model, params, schedule, contact=CONTACT):
    """(simulator, mpc, mpc context): the hybrid MPC closing the loop through the SRB model."""
    mpc = HybridMpc(model, WALL, contact, params)
    simulator, context = model_in_the_loop(mpc, srb_model_plant(model, moving_state(model)), REFERENCE, schedule)
    return simulator, mpc, context


def test_one_step_per_tick_keeps_contact_constraints_in_closed_loop(model):
    """Along a closed-loop run through the touch-down, every tick's plan violates the contact rows by
    less than 2 mm and 2 cm/s. A tick takes one SQP step; two only where the contact begins within
    the first two stages (the touch-down reaching the horizon's start)."""
    params = hybrid_mpc_params()
    simulator, mpc, context = _closed_loop(model, params, FIG6_SCHEDULE)
    simulator.Initialize()
    worst_gap = worst_speed = 0.0
    double_steps = []
    for k in range(1, 161):  # 0.8 s: the contact closes at 0.35 s
        simulator.AdvanceTo((k + 0.5) / params.rate)
        memory = mpc.memory(context)
        assert memory.last_info.iterations in (1, 2)
        if memory.last_info.iterations == 2:
            double_steps.append(context.get_time())
        assert memory.statistics[STAT_STATUS] == STATUS_SOLVED
        plan = memory.plan
        violation = mpc.problem.violations(plan.states, plan.inputs[:-1])
        worst_gap = max(worst_gap, violation[..., hybrid.GAP].max())
        worst_speed = max(worst_speed, violation[..., hybrid.VELOCITY].max())
    assert worst_gap < 2e-3 and worst_speed < 2e-2, (worst_gap, worst_speed)
    assert 1 <= len(double_steps) <= 3 and all(0.25 <= t <= 0.36 for t in double_steps), double_steps


def test_the_active_set_qp_finds_tight_minimisers_on_closed_loop_qps(model):
    """The QPs of a closed-loop run through the touch-down (PIQP closing the loop), solved in their
    order by the active-set solver, each warm started from the one before: where it converges its
    minimisers are Clarabel's at 1e-11 to 5e-3 in scaled units and in the median to 2e-5 (nearer than
    PIQP at the real-time tolerance gets), and it converges on all but 5 of the 118 (PIQP's, at the
    real-time tolerance up to 0.028 off). With TrackingWeights' arm weight (0.6), not the controller's
    0.3 (CONTROLLER_ARM_WEIGHT), and the shipped force cap (60 N) under the arms' joint-torque rows.
    After the touch-down the last open stage's gap row binds with the first closed stage's velocity
    and gap rows, which it nearly repeats (multipliers of 1e4): the conjugate multiplier steps solve
    those (before them, at the bound the measured arm delivers, 3 of 119 fell back, one 0.057 off;
    measured with them and that bound: none, the largest difference 1.2e-3, the median 5e-9). The 5
    fallbacks, the run's first two QPs and three at the touch-down's stage, cycle through the torque,
    normal-force and pyramid rows of one stage (measured: the same 5 at 10 and 30 iterations)."""
    import dataclasses

    from pydrake.solvers import ClarabelSolver

    params = dataclasses.replace(hybrid_mpc_params(), solver="piqp", weights=TrackingWeights())
    simulator, mpc, _ = _closed_loop(model, params, FIG6_SCHEDULE)
    sqp, qps, real_time = mpc._sqp, [], []

    def recording(x0, x, u, rho):
        qps.append(sqp.qp_data(x0, x, u, rho))
        real_time.append(sqp.qp.solve(qps[-1]))
        return real_time[-1]

    sqp._solve_qp = recording
    simulator.Initialize()
    simulator.AdvanceTo(0.45)  # the contact closes at 0.35 s
    sizes = (params.num_intervals, sqp.problem.num_states, sqp.problem.num_inputs, sqp.problem.num_path_constraints)
    active_set = ActiveSetQp(*sizes, params.sqp)
    tight = ProgramQp(*sizes, "clarabel", params.sqp)
    for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
        tight._solver_options.SetOption(ClarabelSolver.id(), name, 1e-11)
    assert len(qps) > 90
    differences, real_time_differences = [], []
    for qp, (dx_piqp, du_piqp, _, _) in zip(qps, real_time):
        fallbacks = active_set.fallbacks
        dx, du, _, _ = active_set.solve(qp)
        dx_tight, du_tight, status, _ = tight.solve(qp)
        assert status == "kSolutionFound"
        if active_set.fallbacks == fallbacks:  # its own minimiser
            differences.append(max(np.abs(dx - dx_tight).max(), np.abs(du - du_tight).max()))
        real_time_differences.append(max(np.abs(dx_piqp - dx_tight).max(), np.abs(du_piqp - du_tight).max()))
    assert max(differences) < 5e-3 and np.median(differences) < 2e-5, (max(differences), np.median(differences))
    assert np.median(differences) < np.median(real_time_differences)
    assert active_set.fallbacks <= 5


def test_leaf_system_ports_and_draft_warm_start(model):
    mpc = HybridMpc(model, WALL)
    assert [mpc.get_input_port(i).get_name() for i in range(mpc.num_input_ports())] == \
        ["x", "reference", "contact_schedule", "draft_plan"]
    assert [mpc.get_output_port(i).get_name() for i in range(mpc.num_output_ports())] == ["plan", "statistics"]
    assert mpc.params.rate == 200.0


def test_failure_rules_match_the_contact_implicit_mpc(model):
    """A NaN state is rejected (plan kept, counted); the draft warm start is used on a schedule change."""
    mpc = HybridMpc(model, WALL, CONTACT, MpcParams(rate=200.0, solver="piqp", num_intervals=10))
    context = mpc.CreateDefaultContext()
    x = moving_state(model, 0.3)
    mpc.GetInputPort("x").FixValue(context, x)
    mpc.GetInputPort("reference").FixValue(context, AbstractValue.Make(REFERENCE))
    mpc.GetInputPort("contact_schedule").FixValue(context, AbstractValue.Make(ContactSchedule()))
    simulator = Simulator(mpc, context)
    simulator.Initialize()
    plan = mpc.memory(context).plan
    assert plan.num_knots == 11 and mpc.memory(context).last_info.success
    bad = x.copy()
    bad[0] = np.inf
    mpc.GetInputPort("x").FixValue(context, bad)
    simulator.AdvanceTo(1 / 200 + 1e-9)
    statistics = mpc.GetOutputPort("statistics").Eval(context)
    assert statistics[STAT_STATUS] == STATUS_REJECTED
    assert statistics[STAT_REJECTED] == 1
    assert mpc.memory(context).plan == plan
    # The plan output carries hybrid inputs and the forces of its knots.
    output = mpc.GetOutputPort("plan").Eval(context)
    assert output.inputs.shape == (11, 15)
    np.testing.assert_array_equal(output.contact_forces.reshape(11, 6), output.inputs[:, 3:9])


def test_memory_copies_share_values_and_a_tick_leaves_earlier_copies_alone(model):
    import copy

    mpc = HybridMpc(model, WALL, CONTACT, MpcParams(rate=200.0, solver="piqp", num_intervals=10))
    context = mpc.CreateDefaultContext()
    mpc.GetInputPort("x").FixValue(context, moving_state(model, 0.3))
    mpc.GetInputPort("reference").FixValue(context, AbstractValue.Make(REFERENCE))
    simulator = Simulator(mpc, context)
    simulator.Initialize()
    before = mpc.memory(context)
    clone = context.Clone()
    assert mpc.memory(clone).plan is before.plan  # shared, not copied
    statistics, plan = before.statistics.copy(), before.plan
    simulator.AdvanceTo(2.5 / 200)
    after = mpc.memory(context)
    assert after.ticks == before.ticks + 2 and after.plan is not plan
    assert mpc.memory(clone).ticks == before.ticks and mpc.memory(clone).plan is plan
    np.testing.assert_array_equal(before.statistics, statistics)
    assert copy.deepcopy(after) is not after and copy.deepcopy(after).plan is after.plan


def test_a_tick_whose_warm_start_ran_away_is_solved_from_a_cold_start(model):
    """A tick recorded in closed loop (the ball drive alone, no shapes: the robot falling, its plans'
    real-time steps growing tick by tick): the previous plan's states ran away (Euler angles of tens
    to a hundred radians), and the QP linearised about it has dynamics of order 1e4 per stage, on
    which the Riccati recursion loses positive definiteness and PIQP its iteration limit. Every later
    tick would start from it again; a cold start from x0 solves the tick."""
    data = np.load(Path(__file__).parent / "data" / "runaway_hybrid_warm_start.npz")
    mpc = HybridMpc(model, Environment([]))
    stages = len(data["plan_times"]) - 1
    previous = HybridMemory(plan=mpc.make_plan(data["plan_times"], data["plan_states"], data["plan_inputs"][:stages]),
                            schedule=ContactSchedule())
    assert np.abs(previous.plan.states[:, layout.EULER]).max() > 50.0  # ran away
    inputs = TickInputs(float(data["time"]), data["x0"], Reference(data["reference_times"], data["reference_states"]),
                        {"schedule": ContactSchedule(), "draft": None})
    memory = mpc.advance(previous, inputs)
    assert memory.failures == 0 and memory.last_info.success
    plan = memory.plan
    np.testing.assert_allclose(plan.states[0], data["x0"], atol=1e-9)
    # A plan, not a runaway: its lean stays below 0.5 rad (x0's roll is 0.26 rad; the runaway's 109).
    assert np.abs(plan.states[:, [layout.PITCH, layout.ROLL]]).max() < 0.5


def _deliverable(model, x, arm=0):
    """The normal force (N) along the wall's normal -x that arm `arm` holds within its effort limits
    at state x with its joint torques' lever alone (the weight left out): min_j tau_max,j / |lever_j|."""
    _, _, _, T_f = srb.arm_joint_torques(model, x[None], np.zeros((1, 6)))
    lever = np.abs(T_f[0, arm] @ [-1.0, 0.0, 0.0])
    return float(np.min(model.arm_effort_limit[3 * arm:3 * arm + 3] / lever))


def test_a_closed_contacts_joint_torques_are_bounded_by_the_effort_limits(model):
    # The left arm closed (Fig. 6's schedule): its closed stages' torque rows within the effort limits,
    # its normal force under the cap; the open stages' and the open arm's rows free. The force weight
    # stays 1 / force_scale.
    problem, _, _ = fig6_problem(model)
    problem.set_start(moving_state(model))
    lower, upper = problem.path_bounds()
    closed = problem.modes[:, 0]
    assert closed.any() and (~closed).any()
    torque = hybrid.TORQUE
    np.testing.assert_array_equal(upper[closed, torque], np.tile(model.arm_effort_limit[:3], (closed.sum(), 1)))
    np.testing.assert_array_equal(lower[closed, torque], -upper[closed, torque])
    right = slice(hybrid.CONSTRAINT_ROWS + hybrid.TORQUE.start, hybrid.CONSTRAINT_ROWS + hybrid.TORQUE.stop)
    assert np.all(np.isinf(upper[~closed, torque])) and np.all(np.isinf(upper[:, right]))
    np.testing.assert_allclose(upper[closed, hybrid.NORMAL], CONTACT.max_normal_force)
    np.testing.assert_allclose(problem._input_weights[HybridInput.CONTACT_FORCE], 1 / CONTACT.force_scale)


def test_the_plan_braces_the_arm_to_carry_more_than_its_measured_posture_delivers(model):
    # Fig. 6 at 1 m/s towards the wall with a cap of 150 N and next to no friction (mu = 0.05), so that
    # the force is nearly all along the normal and only the arm's posture can carry more of it (with
    # mu = 0.6 the plan also tilts the force along the arm). The measured (nominal) posture holds about
    # 58 N along the normal; the plan touches down in a posture that holds more, the shoulder at its
    # 20 N m and no joint beyond its limit, a force the measured posture could not hold.
    import dataclasses

    contact = dataclasses.replace(CONTACT, max_normal_force=150.0, mu=0.05)
    params = hybrid_mpc_params()
    problem = HybridProblem(model, WALL, contact, params)
    times = params.dt * np.arange(params.num_intervals + 1)
    problem.set_reference(reference_states(REFERENCE, times, 0.0))
    problem.set_schedule(FIG6_SCHEDULE, times)
    x0 = moving_state(model)
    problem.set_start(x0)
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, u, info = RealTimeSqp(problem, params.sqp, params.solver).solve_to_convergence(x0, *guess, tolerance=1e-5,
                                                                                      max_iterations=400)
    assert info.success and problem.violations(x, u).max() < 1e-6
    measured = _deliverable(model, x0)
    assert 50.0 < measured < 65.0
    rows = hybrid.constraint_values(model, contact, WALL, x[:-1], u, problem._dts)
    peak = int(np.argmax(rows[:, 0, hybrid.NORMAL]))
    assert rows[peak, 0, hybrid.NORMAL] > measured + 8.0
    assert _deliverable(model, x[peak]) > measured + 8.0  # the arm's posture carries it
    assert np.abs(rows[peak, 0, hybrid.TORQUE]).max() == pytest.approx(20.0, abs=1e-4)  # the shoulder saturated
    at_measured = srb.arm_joint_torques(model, x0[None], u[peak:peak + 1, HybridInput.CONTACT_FORCE])[0][0, 0]
    assert np.abs(at_measured).max() > 22.0
