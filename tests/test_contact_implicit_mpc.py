"""The contact-implicit MPC: its plans (pushing walls), real-time vs exact path, and the LeafSystem."""

import dataclasses

import numpy as np
import pytest
from derivative_checks import random_states
from pydrake.common.value import AbstractValue
from pydrake.solvers import OsqpSolver
from pydrake.systems.analysis import Simulator

from wallbounce.contact import soft
from wallbounce.contact.geometry import BoxFootprint, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.derivatives import complex_step_jacobian
from wallbounce.model.layout import ContactImplicitInput
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc, ContactImplicitProblem, make_ci_plan
from wallbounce.mpc.reference import hold_position
from wallbounce.mpc.schedule import ScheduleParams, extract_schedule
from wallbounce.mpc.system import (
    STAT_FAILURES,
    STAT_REJECTED,
    STAT_SOLVE_TIME,
    STAT_STATUS,
    STAT_TICK,
    STATISTICS_SIZE,
    STATUS_FAILED,
    STATUS_REJECTED,
    STATUS_SOLVED,
    TickInputs,
)
from wallbounce.mpc.tracking import MpcParams, reference_states, warm_start
from wallbounce.optim.exact import solve_exact
from wallbounce.optim.options import SqpOptions
from wallbounce.optim.sqp import RealTimeSqp
from wallbounce.sim.model_plant import model_in_the_loop, soft_contact_model_plant

CONTACT = ContactParams()


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def wall_ahead(face_x):
    return Environment([BoxFootprint.from_segment((face_x + 0.05, -1.5), (face_x + 0.05, 1.5), 0.1, 2.0)])


def moving_state(model, velocity_x):
    return srb.upright_states(model, [0.0, 0.0], [velocity_x, 0.0])[0]


def converged_plan(model, environment, x0, hold_at, params=None):
    params = params or MpcParams()
    problem = ContactImplicitProblem(model, environment, CONTACT, params)
    times = params.dt * np.arange(params.num_intervals + 1)
    problem.set_reference(reference_states(hold_position(hold_at), times, 0.0))
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, u, info = RealTimeSqp(problem, params.sqp).solve_to_convergence(x0, *guess, tolerance=1e-5, max_iterations=300)
    assert info.success and info.step < 1e-5, info
    return problem, make_ci_plan(problem, times, x, u), (x, u, info, guess)


def stopping_time(model, plan):
    """First knot time at which the planned ball speed is below 0.1 m/s."""
    speed = srb.base_velocity(model, plan.states)[:, 0]
    return plan.times[np.argmax(speed < 0.1)]


def test_stopping_near_a_wall_pushes_it(model):
    """At 1 m/s towards a wall 0.7 m ahead, asked to stop: an arm pushes the wall (> 5 N for 0.5 s or
    more), and the robot stops sooner than the same problem without the wall."""
    x0 = moving_state(model, 1.0)
    _, plan, _ = converged_plan(model, wall_ahead(0.7), x0, [0.2, 0.0])
    schedule = extract_schedule(plan, ScheduleParams(force_threshold=5.0, min_duration=0.5))
    longest = max(end - start for spans in schedule.intervals for start, end in spans)
    assert longest >= 0.5, schedule
    assert plan.normal_forces.max() < CONTACT.f_max
    # The wall pushes the robot back: the force's x component is negative.
    assert plan.contact_forces[..., 0].min() < -5.0
    _, free_plan, _ = converged_plan(model, Environment([]), x0, [0.2, 0.0])
    assert stopping_time(model, plan) < stopping_time(model, free_plan)


@pytest.mark.parametrize("environment", [Environment([]), wall_ahead(3.0)], ids=["no wall", "wall 3 m away"])
def test_no_contact_without_a_wall_in_reach(model, environment):
    _, plan, _ = converged_plan(model, environment, moving_state(model, 0.5), [0.3, 0.0])
    assert plan.normal_forces.max() < 1.0


def test_shove_towards_a_wall_from_standstill(model):
    """The paper's VII-C set-up: 0.5 m from a wall, shoved towards it (0.8 m/s), commanded to stay:
    the plan touches the wall and pushes the robot back towards its start."""
    _, plan, _ = converged_plan(model, wall_ahead(0.5), moving_state(model, 0.8), [0.0, 0.0])
    assert plan.normal_forces.max() > 5.0
    velocity = srb.base_velocity(model, plan.states)[:, 0]
    assert velocity.min() < -0.05  # it is pushed back
    positions = plan.states[:, layout.POSITION.start]
    peak = int(np.argmax(positions))
    assert positions[peak] < 0.5 - 0.1  # stopped well short of the wall (hands reach ~0.39 m ahead)
    assert positions[peak:].min() < positions[peak] - 0.02  # and moved back towards the start
    gaps = plan.hand_positions[..., 0]  # the hands reached the wall's face (less their radius)
    assert gaps.max() > 0.5 - 0.03 - 0.02


@pytest.mark.slow
def test_real_time_path_converges_to_the_exact_optimum(model):
    """The real-time path iterated to convergence reaches an optimum of the exact nonlinear program:
    SNOPT started there stops there (cost within 1 %, the same contact intervals within one knot).

    The problem is non-convex: from the cold start SNOPT itself may settle in another local optimum
    (scripts/bench_ci_mpc.py reports both), so the test compares at the real-time solution."""
    x0 = moving_state(model, 1.0)
    problem, plan, (x, u, info, _) = converged_plan(model, wall_ahead(0.7), x0, [0.2, 0.0])
    x_exact, u_exact, exact = solve_exact(problem, x0, x, u, solver="snopt")
    assert exact.success or "info 41" in exact.status, exact  # 41: "current point cannot be improved"
    assert info.cost == pytest.approx(exact.cost, rel=0.01)
    assert exact.defect < 1e-6
    exact_plan = make_ci_plan(problem, plan.times, x_exact, u_exact)
    schedules = [extract_schedule(p, ScheduleParams()) for p in (plan, exact_plan)]
    assert schedules[0].intervals[0], "the plan pushes the wall"
    dt = problem.dt
    for arm in range(layout.NUM_ARMS):
        assert len(schedules[0].intervals[arm]) == len(schedules[1].intervals[arm])
        for a, b in zip(schedules[0].intervals[arm], schedules[1].intervals[arm]):
            assert abs(a[0] - b[0]) <= dt and abs(a[1] - b[1]) <= dt


def _closed_loop(model, environment, x0, hold_at, params):
    """(simulator, mpc, mpc context): the MPC closing the loop through its own model."""
    mpc = ContactImplicitMpc(model, environment, CONTACT, params)
    simulator, context = model_in_the_loop(mpc, soft_contact_model_plant(model, environment, CONTACT, x0),
                                           hold_position(hold_at))
    return simulator, mpc, context


@pytest.mark.slow
def test_one_step_per_tick_stays_near_the_exact_optimum(model):
    """In closed loop with its own model, the real-time path's cost at each checked tick is within 10 %
    of the exact optimum from the same state (SNOPT, warm-started from the real-time plan)."""
    environment = wall_ahead(0.7)
    params = MpcParams()
    simulator, mpc, mpc_context = _closed_loop(model, environment, moving_state(model, 1.0), [0.2, 0.0], params)
    simulator.Initialize()
    checked = 0
    for tick_time in (3 / 15, 6 / 15, 10 / 15):
        simulator.AdvanceTo(tick_time + 1e-6)
        memory = mpc.memory(mpc_context)
        plan, x0 = memory.plan, memory.last_x0
        problem = ContactImplicitProblem(model, environment, CONTACT, params)
        problem.set_reference(reference_states(hold_position([0.2, 0.0]), plan.times, x0[layout.YAW]))
        _, _, exact = solve_exact(problem, x0, plan.states, plan.inputs[:-1], solver="snopt")
        assert exact.success or "info 41" in exact.status, exact
        assert memory.last_info.cost <= 1.10 * exact.cost, (tick_time, memory.last_info.cost, exact.cost)
        checked += 1
    assert checked == 3


def test_leaf_system_ticks_at_its_rate_with_continuous_plans(model):
    environment = wall_ahead(0.7)
    params = MpcParams()
    simulator, mpc, mpc_context = _closed_loop(model, environment, moving_state(model, 1.0), [0.2, 0.0], params)
    simulator.Initialize()
    samples, statistics = [], []
    period = 1.0 / params.rate
    for t in np.arange(0.0, 1.0 + 1e-9, 0.005):
        simulator.AdvanceTo(t)
        samples.append(mpc.GetOutputPort("draft_plan").Eval(mpc_context).state_at(t))
        if abs((t / period) % 1.0 - 0.5) < 0.04:  # mid-way between ticks
            statistics.append(mpc.GetOutputPort("statistics").Eval(mpc_context).copy())
    statistics = np.array(statistics).T
    ticks = statistics[STAT_TICK]
    # The initialization solve, then one tick every 1/15 s: one more tick per period, never two.
    np.testing.assert_array_equal(ticks, 1 + np.arange(len(ticks)))
    assert len(ticks) == 15
    assert np.all(statistics[STAT_STATUS] == STATUS_SOLVED)
    assert np.all(statistics[STAT_SOLVE_TIME] > 0)
    # Each plan is continuous in time, at its knots too (no steps).
    plan = mpc.GetOutputPort("draft_plan").Eval(mpc_context)
    probes = np.concatenate([plan.times, np.linspace(plan.start_time, plan.end_time, 97)])
    for t in probes:
        assert np.abs(plan.state_at(t + 1e-7) - plan.state_at(t - 1e-7)).max() < 1e-4
    # And the output moves on at a tick by what the previous plan mispredicted over one period
    # (Euler knots of 50 ms against the 1 ms model plant): centimetres, not a jump to elsewhere.
    times = np.arange(0.0, 1.0 + 1e-9, 0.005)
    jumps = np.abs(np.diff(np.array(samples), axis=0))
    assert jumps[:, layout.POSITION].max() < 0.05
    assert jumps[:, layout.EULER].max() < 0.05
    assert len(times) == len(samples)


def test_leaf_system_ports(model):
    mpc = ContactImplicitMpc(model, Environment([]))
    assert [mpc.get_input_port(i).get_name() for i in range(mpc.num_input_ports())] == ["x", "reference"]
    assert mpc.GetInputPort("x").size() == layout.STATE_SIZE
    assert [mpc.get_output_port(i).get_name() for i in range(mpc.num_output_ports())] == \
        ["draft_plan", "statistics"]
    assert mpc.GetOutputPort("statistics").size() == STATISTICS_SIZE


def _fixed_inputs(mpc, x):
    context = mpc.CreateDefaultContext()
    mpc.GetInputPort("x").FixValue(context, x)
    mpc.GetInputPort("reference").FixValue(context, AbstractValue.Make(hold_position([0.0, 0.0])))
    return context


def test_nan_state_is_rejected_and_failures_are_counted(model):
    mpc = ContactImplicitMpc(model, Environment([]), params=MpcParams(num_intervals=10, solver="osqp"))
    x = moving_state(model, 0.2)
    context = _fixed_inputs(mpc, x)
    simulator = Simulator(mpc, context)
    simulator.Initialize()  # the initialization solve
    plan = mpc.memory(context).plan
    assert plan.num_knots == 11
    bad = x.copy()
    bad[layout.PITCH] = np.nan
    mpc.GetInputPort("x").FixValue(context, bad)
    simulator.AdvanceTo(1 / 15 + 1e-9)
    statistics = mpc.GetOutputPort("statistics").Eval(context)
    assert statistics[STAT_STATUS] == STATUS_REJECTED
    assert statistics[STAT_REJECTED] == 1
    assert mpc.memory(context).plan == plan  # kept, never solved from the NaN
    # A solver that fails (OSQP allowed a single iteration) keeps the plan and is counted.
    mpc.GetInputPort("x").FixValue(context, moving_state(model, 0.6))
    mpc._sqp.qp._solver_options.SetOption(OsqpSolver.id(), "max_iter", 1)
    simulator.AdvanceTo(2 / 15 + 1e-9)
    statistics = mpc.GetOutputPort("statistics").Eval(context)
    assert statistics[STAT_STATUS] == STATUS_FAILED
    assert statistics[STAT_FAILURES] == 1
    assert mpc.memory(context).plan == plan


def test_a_plan_that_no_longer_fits_the_state_is_replaced_by_the_cold_start(model):
    # A strike moved the robot: the plan kept from before it (a robot leaning 0.06 rad more and 3 m/s
    # faster, at another place) is this tick's warm start. Linearised there the QP is infeasible
    # (measured without the retry: PIQP primal infeasible, the tick failed); the tick is solved again
    # from the cold start at the measured state.
    mpc = ContactImplicitMpc(model, wall_ahead(0.7))
    reference = hold_position([0.1, 0.0])
    x0 = srb.upright_states(model, [0.1, 0.0], [0.0, 0.0])[0]
    memory = mpc.advance(mpc.initial_memory(), TickInputs(0.0, x0, reference, {}), converge=True)
    assert memory.status == STATUS_SOLVED
    states = memory.plan.states.copy()
    states[:, layout.MOMENTUM] += 3.0 * model.effective_mass
    states[:, layout.PITCH] += 0.06
    stale = dataclasses.replace(memory, plan=dataclasses.replace(memory.plan, states=states))
    x1 = x0.copy()
    x1[layout.POSITION] = [0.3, 0.2]
    after = mpc.advance(stale, TickInputs(0.005, x1, reference, {}))
    assert (after.status, after.failures) == (STATUS_SOLVED, 0), after.last_info.status
    np.testing.assert_allclose(after.plan.states[0], x1)


@pytest.mark.parametrize("solver", ["osqp", "clarabel", "piqp"])
def test_other_qp_solvers_are_selectable(model, solver):
    x0 = moving_state(model, 0.5)
    params = MpcParams(num_intervals=10, solver=solver)
    mpc = ContactImplicitMpc(model, wall_ahead(0.7), params=params)
    context = _fixed_inputs(mpc, x0)
    Simulator(mpc, context).Initialize()
    assert mpc.memory(context).last_info.success
    assert mpc.memory(context).plan.num_knots == 11
    with pytest.raises(ValueError, match="unknown MPC solver"):
        ContactImplicitMpc(model, Environment([]), params=MpcParams(solver="gurobi"))
    with pytest.raises(ValueError, match="unknown QP solver"):
        RealTimeSqp(ContactImplicitProblem(model, Environment([]), CONTACT, MpcParams()), SqpOptions(), "x")


# --- the model's analytic Jacobians -------------------------------------------------------------------

BOX = BoxFootprint(center_xy=(1.0, 0.5), yaw=0.4, half_extents=(0.3, 0.2, 1.0))


def _in_box_frame(local_xy):
    """Box-frame points (n, 2) of BOX in world."""
    c, s = np.cos(BOX.yaw), np.sin(BOX.yaw)
    return local_xy @ np.array([[c, s], [-s, c]]) + np.array(BOX.center_xy)


def _states_with_left_hand_at(model, rng, targets_xy):
    """Random, nearly upright states whose left hand's centre is at targets_xy (n, 2), world."""
    n = len(targets_xy)
    x = random_states(rng, n)
    x[:, layout.PITCH:layout.ROLL + 1] = rng.uniform(-0.1, 0.1, (n, 2))
    x[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS + rng.uniform(-0.3, 0.3, (n, 6))
    x[:, layout.POSITION] += targets_xy - srb.hand_positions(model, x)[:, 0, :2]
    return x


def _jacobian_cases(model, rng, n=16):
    """(name, environment, states) with the left hand in contact beside BOX's face (penetrating or
    not), beside its vertical edge (the frame turns with the hand), above its top (inside the footprint:
    no frame; past the top edge: a tilted gradient), 2 m away, and with no walls."""
    radius = model.arms.hand_radius
    hx, hy, _ = BOX.half_extents
    face = np.column_stack([rng.uniform(-hx, hx, n), hy + radius + rng.uniform(-0.02, 0.04, n)])
    angle = rng.uniform(0.1, np.pi / 2 - 0.1, n)
    reach = radius + rng.uniform(-0.01, 0.05, n)
    edge = np.array([hx, hy]) + reach[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    x_face = _states_with_left_hand_at(model, rng, _in_box_frame(face))
    x_edge = _states_with_left_hand_at(model, rng, _in_box_frame(edge))
    top = np.concatenate([rng.uniform(-0.8, 0.8, (n // 2, 2)) * [hx, hy],
                          np.column_stack([rng.uniform(-hx, hx, n - n // 2), hy + rng.uniform(0.0, 0.03, n - n // 2)])])
    x_top = _states_with_left_hand_at(model, rng, _in_box_frame(top))
    # A box whose top lies amid the left hands' heights: some hands above it, some just inside.
    height = np.median(srb.hand_positions(model, x_top)[:, 0, 2]) - radius - 0.01
    low_box = BoxFootprint(BOX.center_xy, BOX.yaw, (hx, hy, height / 2))
    x_far = _states_with_left_hand_at(model, rng, _in_box_frame(face + [0.0, 2.0]))
    return [("face", Environment([BOX]), x_face), ("edge", Environment([BOX]), x_edge),
            ("top", Environment([low_box]), x_top), ("far", Environment([BOX]), x_far),
            ("no walls", Environment([]), x_face)]


def _random_inputs(rng, n):
    """CI inputs with alpha both inside and beyond the friction pyramid (|alpha| > mu)."""
    u = np.empty((n, ContactImplicitInput.SIZE))
    u[:, ContactImplicitInput.IMBD] = rng.uniform(-50, 50, (n, 3))
    u[:, ContactImplicitInput.JOINT_VELOCITY] = rng.uniform(-2, 2, (n, 6))
    u[:, ContactImplicitInput.ALPHA] = rng.uniform(-1.2, 1.2, (n, 4))
    return u


def _assert_rows_close(analytic, reference, rtol=1e-9):
    """Each output row (axis 1) agrees to rtol of that row's largest entry over the batch."""
    scale = np.maximum(np.abs(reference).max(axis=(0, 2), keepdims=True), 1e-12)
    error = np.abs(analytic - reference) / scale
    assert error.max() <= rtol, (np.unravel_index(error.argmax(), error.shape), error.max())


def test_analytic_model_jacobians_match_the_complex_step(model):
    """The CI-MPC's analytic Jacobians equal the complex step of its model to 1e-9 of each row's scale,
    wherever the hands are, with the penetration, friction and body clearance branches active on some
    knots."""
    rng = np.random.default_rng(20)
    params = MpcParams()
    active = {"penetrating": 0, "beyond friction": 0, "force slope": 0.0, "body too near": 0}
    for name, environment, x in _jacobian_cases(model, rng):
        problem = ContactImplicitProblem(model, environment, CONTACT, params)
        u = _random_inputs(rng, len(x))
        value, Jx, Ju = problem._linearize(x, u)
        expected, (Ex, Eu) = complex_step_jacobian(problem._model, x, u)
        np.testing.assert_allclose(value, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
        _assert_rows_close(Jx, Ex)
        _assert_rows_close(Ju, Eu)
        gap, *_ = soft.hand_gaps(model, environment, x)
        nx = layout.STATE_SIZE
        penalties = value[:, nx:]
        active["penetrating"] += int(np.sum(penalties[:, soft.PENETRATION] < 0.0))
        active["beyond friction"] += int(np.sum(penalties[:, soft.FRICTION] > 0.0))
        active["body too near"] += int(np.sum(penalties[:, soft.PENALTY_SIZE:] < 0.0))
        if name == "no walls":
            assert np.all(np.isinf(gap)) and np.abs(penalties[:, :soft.FRICTION.start]).max() == 0.0
            assert np.abs(Jx[:, nx:]).max() == 0.0  # no force, no gradient
        elif name != "far":
            # The normal force's slope reaches the momenta (d l_dot / d q_j through lambda_n).
            active["force slope"] = max(active["force slope"], np.abs(Jx[:, layout.MOMENTUM, layout.POSITION]).max())
    assert active["penetrating"] >= 5 and active["beyond friction"] >= 20 and active["body too near"] >= 5, active
    assert active["force slope"] > 10.0, active
