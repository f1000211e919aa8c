"""Whole-body clearance (contact.clearance): the body's spheres against the plant's collision geometry
and SceneGraph's distances, their gaps' Jacobians against the complex step, and both MPCs keeping the
column clear of a wall they are asked to drive it into."""

import numpy as np
import pytest
from derivative_checks import random_states
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, CoulombFriction
from pydrake.systems.framework import DiagramBuilder

from wallbounce.contact import clearance
from wallbounce.contact.geometry import BoxFootprint, ContactShape, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.derivatives import complex_step_jacobian
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS, RobotIndices, add_shmoobot
from wallbounce.mpc.contact_implicit_mpc import ContactImplicitProblem
from wallbounce.mpc.hybrid_mpc import BODY_SPHERE_ROWS, HAND_ROWS, HybridMpc
from wallbounce.mpc.reference import hold_position
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.system import STATUS_RELAXED, STATUS_SOLVED, TickInputs
from wallbounce.mpc.tracking import contact_implicit_mpc_params, reference_states, warm_start
from wallbounce.optim.sqp import RealTimeSqp

FACE_X = 0.5  # the wall's face, x = 0.5 (a box 0.1 thick behind it)
WALL_BOX = BoxFootprint.from_segment((FACE_X + 0.05, -1.5), (FACE_X + 0.05, 1.5), 0.1, 2.0)
WALL = Environment([WALL_BOX])


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


@pytest.fixture(scope="module")
def plant_with_wall():
    """(plant, scene graph, context, indices, column geometry, ball geometry, wall geometry): the robot's
    own collision geometry and WALL_BOX's box in one SceneGraph."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    instance = add_shmoobot(plant)
    wall = plant.RegisterCollisionGeometry(plant.world_body(), WALL_BOX.pose(),
                                           Box(*(2 * np.array(WALL_BOX.half_extents))), "wall",
                                           CoulombFriction(0.6, 0.6))
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    (column,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("body", instance))
    (ball,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("ball", instance))
    return (plant, scene_graph, diagram, context, RobotIndices.from_plant(plant, instance), column, ball, wall)


def _set_pose(plant_with_wall, x):
    plant, scene_graph, diagram, context, indices, *_ = plant_with_wall
    q = np.zeros(indices.nq)
    q[indices.base_q], q[indices.arm_q] = x[layout.BASE_POSE], x[layout.ARM_POSITIONS]
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q)
    return scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))


def _states(rng, n, lean):
    """States at random yaw, leaning up to `lean` rad, the arms nominal."""
    x = random_states(rng, n)
    x[:, layout.EULER] = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-lean, lean, (n, 2))])
    x[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS
    return x


def test_the_spheres_are_the_ball_and_the_capsule_inscribed_in_the_plants_column(model, plant_with_wall):
    _, scene_graph, _, _, _, column, ball, _ = plant_with_wall
    inspector = scene_graph.model_inspector()
    cylinder = inspector.GetShape(column)
    assert model.body_spheres.shape == (srb.NUM_BODY_SPHERES, 4)
    assert model.body_spheres[0, 3] == inspector.GetShape(ball).radius() == model.ball_radius
    assert np.all(model.body_spheres[1:, 3] == cylinder.radius())
    rng = np.random.default_rng(1)
    for x in _states(rng, 10, 0.4):
        query = _set_pose(plant_with_wall, x)
        centres = clearance.sphere_centres(model, x[None])[0]
        np.testing.assert_allclose(centres[0], query.GetPoseInWorld(ball).translation(), rtol=0, atol=1e-12)
        # The column's spheres on the cylinder's axis, their ends at its ends less its radius.
        X_WG = query.GetPoseInWorld(column)
        local = X_WG.inverse() @ centres[1:].T
        np.testing.assert_allclose(local[:2], 0.0, rtol=0, atol=1e-12)
        half = 0.5 * cylinder.length() - cylinder.radius()
        np.testing.assert_allclose(local[2], np.linspace(-half, half, srb.COLUMN_SPHERES), rtol=0, atol=1e-12)


def test_gaps_are_scene_graphs_distances_upright_and_bound_them_leaning(model, plant_with_wall):
    # Upright beside a vertical face the column's distance is its spheres' least gap, exactly; leaning
    # by theta toward it, the top rim comes nearer by at most radius (sin theta + cos theta - 1)
    # (srb.body_spheres).
    *_, column, ball, wall = plant_with_wall
    rng = np.random.default_rng(2)
    radius = model.body_spheres[1, 3]
    for lean in (0.0, 0.15, 0.3):
        x = _states(rng, 20, 0.0)
        # The ball centre 0.45 to 0.7 m from the face: clear of it at any of these leans.
        x[:, layout.POSITION] = np.column_stack([rng.uniform(-0.2, 0.05, 20), rng.uniform(-1, 1, 20)])
        x[:, layout.PITCH] = lean  # about the body's y: toward +x (the wall) at yaw 0
        x[:, layout.YAW] = 0.0
        gaps = clearance.gaps(model, WALL, x, 0.0)[:, clearance.BODY]
        for xk, gap in zip(x, gaps):
            query = _set_pose(plant_with_wall, xk)
            column_distance = query.ComputeSignedDistancePairClosestPoints(column, wall).distance
            ball_distance = query.ComputeSignedDistancePairClosestPoints(ball, wall).distance
            assert gap[0] == pytest.approx(ball_distance, abs=1e-9)
            if lean == 0.0:
                assert gap[1:].min() == pytest.approx(column_distance, abs=1e-4)  # FCL's cylinder-box: GJK's
            else:
                excess = radius * (np.sin(lean) + np.cos(lean) - 1.0)
                assert gap[1:].min() - excess - 1e-4 <= column_distance < gap[1:].min()


def _cases(model, rng):
    """(name, environment, states): the body beside a box's face and its vertical edge, a pillar, a
    sphere and a capsule at the column's height, a box at any pose, and no shapes."""
    tilted = RigidTransform(RotationMatrix.MakeXRotation(0.4) @ RotationMatrix.MakeZRotation(0.3), [0.0, 0.4, 0.9])
    scenes = {
        "face": (Environment([WALL_BOX]), (0.3, 0.0)),
        "edge": (Environment([BoxFootprint.from_segment((0.55, -1.5), (0.55, 0.0), 0.1, 2.0)]), (0.3, 0.12)),
        "pillar": (Environment([ContactShape.at("cylinder", (0.1, 2.0), RigidTransform([0.3, 0.0, 1.0]))]),
                   (0.0, 0.0)),
        "sphere": (Environment([ContactShape.at("sphere", (0.1,), RigidTransform([0.3, 0.0, 0.9]))]), (0.0, 0.0)),
        "capsule": (Environment([ContactShape.at("capsule", (0.05, 0.6), RigidTransform(
            RotationMatrix.MakeYRotation(1.2), [0.3, 0.0, 0.6]))]), (0.0, 0.0)),
        "tilted box": (Environment([ContactShape.at("box", (0.6, 0.1, 0.4), tilted)]), (0.0, 0.0)),
        "no shapes": (Environment([]), (0.0, 0.0)),
    }
    for name, (environment, centre) in scenes.items():
        x = _states(rng, 30, 0.3)
        x[:, layout.POSITION] = np.asarray(centre) + rng.uniform(-0.08, 0.08, (30, 2))
        yield name, environment, x


@pytest.mark.parametrize("role", ["wall", "obstacle"])
def test_gap_jacobians_match_the_complex_step(model, role):
    """Each case's shapes as contact surfaces (walls: the hands' gaps FAR, they push on walls) and as
    obstacles (present from 0 s: the hands kept clear of them too)."""
    rng = np.random.default_rng(3)
    near = near_hands = 0
    for name, environment, x in _cases(model, rng):
        if role == "obstacle":
            environment = Environment([], [(shape, 0.0) for shape in environment.walls])
        gaps, jacobian = clearance.gaps_and_jacobians(model, environment, x, 1.0)
        expected, (E_x,) = complex_step_jacobian(lambda xx: clearance.gaps(model, environment, xx, 1.0), x)
        np.testing.assert_allclose(gaps, expected, rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(jacobian, E_x, rtol=0, atol=1e-9, err_msg=name)
        body, hands = jacobian[:, clearance.BODY], jacobian[:, clearance.HANDS]
        if name == "no shapes" or role == "wall":
            assert np.all(gaps[:, clearance.HANDS] == clearance.FAR) and np.all(hands == 0.0)
        else:
            # A hand moves with the pose and its own arm's joints.
            assert np.abs(hands[:, 0, layout.ARM_POSITIONS][:, :3]).max() > 0.1, name
            assert np.all(hands[:, 0, layout.ARM_POSITIONS][:, 3:] == 0.0)
            near_hands += int(np.sum(gaps[:, clearance.HANDS] < 0.1))
        if name == "no shapes":
            assert np.all(gaps == clearance.FAR) and np.all(jacobian == 0.0)
        else:
            # Only the pose moves a body sphere; the column's spheres turn with the lean.
            assert np.all(np.delete(body, np.r_[layout.POSITION, layout.EULER], axis=2) == 0.0)
            assert np.abs(body[:, 1:, layout.PITCH]).max() > 0.1, name
            near += int(np.sum(gaps[:, clearance.BODY] < 0.03))
    assert near >= 20  # many spheres within the clearance or inside a shape
    assert role == "wall" or near_hands >= 10


def _heading_for_the_wall(model):
    """The robot 0.25 m from the wall's face (its column 0.13 m clear), at 0.1 m/s toward it, asked to
    hold 0.1 m from the face, where the column would be 2 cm inside the wall. Without the clearance
    both MPCs' plans end with the column less than the clearance from the wall."""
    return srb.upright_states(model, [FACE_X - 0.25, 0.0], [0.1, 0.0])[0], hold_position([FACE_X - 0.1, 0.0])


def test_the_hybrid_plan_keeps_the_column_clear_of_the_wall(model):
    x0, reference = _heading_for_the_wall(model)
    mpc = HybridMpc(model, WALL, ContactParams())
    problem = mpc.problem
    times = problem.params.dt * np.arange(problem.num_intervals + 1)
    problem.set_reference(reference_states(reference, times, 0.0))
    problem.set_schedule(ContactSchedule(), times)
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, u, info = RealTimeSqp(problem, mpc.params.sqp, mpc.params.solver).solve_to_convergence(x0, *guess, 1e-6, 200)
    assert info.success, info.status
    gaps = clearance.gaps(model, WALL, x, 0.0)
    clear = ContactParams().body_clearance
    assert gaps[1:].min() >= clear - 1e-6  # every knot after the measurement
    assert gaps[-1].min() < clear + 0.01  # it drove up to the clearance: the row is what stopped it
    assert problem.clearance_violations(x, u).max() < 1e-6
    assert np.all(np.isfinite(problem.violations(x, u)))


def test_a_tick_already_too_near_is_solved_elastically(model):
    # 4 cm from the wall (clear of the clearance, so asked it), backing into it at 15 cm/s (its
    # hands away from the wall): the first stage's end, 7.5 mm nearer, is the measurement's, and no
    # drive force stops the column within the next, so the hard QP has no solution. The tick is
    # solved by the elastic twin and reports how far it let the body in. (Found inside the
    # clearance, a sphere is asked no more than its braked approach: the tests below.)
    clear = ContactParams().body_clearance
    x0 = srb.upright_states(model, [FACE_X - model.body_spheres[1, 3] - 0.04, 0.0], [0.15, 0.0], yaw=np.pi)[0]
    mpc = HybridMpc(model, WALL, ContactParams())
    inputs = TickInputs(0.0, x0, hold_position([FACE_X - 0.3, 0.0], yaw=np.pi),
                        {"schedule": ContactSchedule(), "draft": None})
    memory = mpc.advance(mpc.initial_memory(), inputs, converge=True)  # as the first tick of a run
    assert (memory.status, memory.failures, memory.relaxed) == (STATUS_RELAXED, 0, 1)
    relaxation = memory.plan.clearance_relaxation
    assert relaxation.shape == (mpc.problem.num_intervals, clearance.NUM_SPHERES) and relaxation.min() > -1e-9
    assert memory.max_relaxation == pytest.approx(relaxation.max()) and relaxation.max() > 0.01
    assert np.abs(memory.plan.relaxation).max() < 1e-6  # the arms' rows held
    # The relaxation is what the plan's gaps lack: the gap plus its slack meets the clearance.
    gaps = clearance.gaps(model, WALL, memory.plan.states[1:], 0.0)
    assert np.all(gaps[1:] + relaxation[1:] >= clear - 1e-4)
    # Standing still 10 cm clear, the next tick is solved hard.
    still = srb.upright_states(model, [FACE_X - model.body_spheres[1, 3] - 0.1, 0.0], [0.0, 0.0], yaw=np.pi)[0]
    memory = mpc.advance(memory, TickInputs(0.005, still, hold_position([FACE_X - 0.3, 0.0], yaw=np.pi),
                                            {"schedule": ContactSchedule(), "draft": None}))
    assert (memory.status, memory.plan.clearance_relaxation) == (STATUS_SOLVED, None)


def test_the_contact_implicit_draft_keeps_the_column_clear_by_its_penalty(model):
    x0, reference = _heading_for_the_wall(model)
    params = contact_implicit_mpc_params()
    times = params.dt * np.arange(params.num_intervals + 1)
    least = {}
    for weight in (0.0, ContactParams().clearance_weight):
        problem = ContactImplicitProblem(model, WALL, ContactParams(clearance_weight=weight), params)
        problem.set_reference(reference_states(reference, times, 0.0))
        guess = warm_start(None, times, x0, problem.num_inputs, problem)
        x, u, info = RealTimeSqp(problem, params.sqp, params.solver).solve_to_convergence(x0, *guess, 1e-5, 300)
        assert info.success, info.status
        least[weight] = clearance.gaps(model, WALL, x, 0.0)[:, 1:].min()
    clear = ContactParams().body_clearance
    assert least[0.0] < 0.0  # unpenalised, the draft drives the column into the wall, ...
    assert least[ContactParams().clearance_weight] > clear - 0.015  # ... penalised, it stops short


# The robot upright at the origin, its hands 0.36 m ahead and 0.26 m to the sides, asked to hold 0.3 m
# ahead: over the horizon its plans move it about 0.13 m on. PILLAR, between the hands, is 0.10 m from
# its column, HAND_BOX (at the left hand's height and side only: the column and the ball pass it 0.06 m
# clear or more) 0.07 m from its left hand.
PILLAR = ContactShape.at("cylinder", (0.08, 2.0), RigidTransform([0.30, 0.0, 1.0]))
HAND_BOX = ContactShape.at("box", (0.2, 0.22, 0.3), RigidTransform([0.56, 0.29, 0.55]))
APPEARS = 1.0  # s: the obstacles of the tests below appear then


def _solve(problem, x0, reference, tick_time, tolerance, iterations):
    """A tick at `tick_time` (s) solved to convergence from the cold start: the plan's states."""
    times = tick_time + problem.params.dt * np.arange(problem.num_intervals + 1)
    problem.set_reference(reference_states(reference, times, 0.0))
    problem.set_time(tick_time)
    if hasattr(problem, "set_schedule"):
        problem.set_schedule(ContactSchedule(), times)
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, _, info = RealTimeSqp(problem, problem.params.sqp, problem.params.solver).solve_to_convergence(
        x0, *guess, tolerance, iterations)
    assert info.success, info.status
    return x


def _obstacle_cases():
    """(name, environment, the clearance spheres watched): PILLAR as an obstacle (the ball drive
    alone's environment: no contact surface), the column watched; HAND_BOX beside the wall WALL_BOX,
    the left hand watched; both appearing at APPEARS."""
    yield "body", Environment([], [(PILLAR, APPEARS)]), clearance.BODY
    yield "hand", Environment([WALL_BOX], [(HAND_BOX, APPEARS)]), slice(srb.NUM_BODY_SPHERES, srb.NUM_BODY_SPHERES + 1)


@pytest.mark.parametrize("mpc", ["hybrid", "contact_implicit"])
def test_the_plans_keep_clear_of_an_obstacle_once_it_is_present_and_not_before(model, mpc):
    """A tick after the obstacle appeared plans the column (the left hand) short of it: the hybrid MPC
    by its rows (to the clearance, knots 1 to N), the contact-implicit MPC by its penalty (a stage
    cost: within 1.5 cm of it at knots 1 to N - 1); a tick before does not know of it, and its plan
    goes into it."""
    x0, reference = srb.upright_states(model, [0.0, 0.0], [0.0, 0.0])[0], hold_position([0.3, 0.0])
    for name, environment, watched in _obstacle_cases():
        clear = clearance.margins(ContactParams())[watched].min()  # the body's 3 cm, a hand's 1 cm
        least = {}
        for tick_time in (APPEARS - 0.5, APPEARS + 0.5):
            if mpc == "hybrid":
                problem = HybridMpc(model, environment, ContactParams()).problem
                x = _solve(problem, x0, reference, tick_time, 1e-6, 200)
            else:
                problem = ContactImplicitProblem(model, environment, ContactParams(), contact_implicit_mpc_params())
                x = _solve(problem, x0, reference, tick_time, 1e-5, 300)
            knots = slice(1, None) if mpc == "hybrid" else slice(1, -1)
            least[tick_time] = clearance.gaps(model, environment, x, APPEARS)[knots, watched].min()
        assert least[APPEARS - 0.5] < 0.0, name  # not known yet: planned through it
        if mpc == "hybrid":
            assert clear - 1e-6 <= least[APPEARS + 0.5] < clear + 0.01, name  # stopped at the clearance
        else:
            assert least[APPEARS + 0.5] > clear - 0.015, name


def test_a_clearance_row_that_sees_no_shape_is_left_free(model):
    """The hybrid rows of the body (walls present) are bounded from stage 1 on; the hands' only once an
    obstacle is present (before, their gap is FAR with a zero Jacobian: a bounded row of zeros, which
    made the QP solvers' answers worse, tests/test_hybrid_mpc.py); with no shape at all neither."""
    clear, hand = ContactParams().body_clearance, ContactParams().hand_clearance
    for environment, time, body, hands in ((Environment([WALL_BOX], [(HAND_BOX, APPEARS)]), 0.5, clear, -np.inf),
                                           (Environment([WALL_BOX], [(HAND_BOX, APPEARS)]), 1.5, clear, hand),
                                           (Environment([]), 0.0, -np.inf, -np.inf)):
        problem = HybridMpc(model, environment, ContactParams()).problem
        problem.set_time(time)
        lower, upper = problem.path_bounds()
        assert np.all(lower[1:, BODY_SPHERE_ROWS] == body) and np.all(lower[1:, HAND_ROWS] == hands), time
        assert np.all(lower[0, BODY_SPHERE_ROWS.start:HAND_ROWS.stop] == -np.inf)
        assert np.all(upper[:, BODY_SPHERE_ROWS.start:HAND_ROWS.stop] == np.inf)


# The robot upright, backed up to 1 cm of the wall (its column's spheres 1 cm from the face: 2 cm
# inside the clearance, the ball 5.4 cm from it), standing still or still backing in at 5 cm/s.
INSIDE = 0.01


def _inside_the_clearance(model, speed):
    return srb.upright_states(model, [FACE_X - model.body_spheres[1, 3] - INSIDE, 0.0], [speed, 0.0], yaw=np.pi)[0]


def _asked(t, speed, delay):
    """The hand-solved recovering margin of a column sphere t (s) after the measurement: carried by
    its speed (m/s toward the wall) for the first `delay` (s), then braked at 0.5 m/s^2 to a stop
    (after speed / 0.5 s, speed^2 / 1 m nearer) and held there."""
    braking = min(max(t - delay, 0.0), speed / 0.5)
    return min(0.03, INSIDE - speed * (min(t, delay) + braking) + 0.25 * braking ** 2)


def test_starting_inside_the_clearance_the_recovering_margins_are_the_hand_solved_ones(model):
    gaps, rates = clearance.start_gaps_and_rates(model, WALL, _inside_the_clearance(model, 0.05), 0.0)
    np.testing.assert_allclose(gaps[1:4], INSIDE, atol=1e-12)
    np.testing.assert_allclose(rates[1:4], -0.05, atol=1e-12)  # backing in at the ball's speed, upright
    assert gaps[0] > 0.03 and np.all(gaps[4:] == clearance.FAR) and np.all(rates[4:] == 0.0)
    margins = clearance.margins(ContactParams())
    elapsed = np.array([0.0, 0.1, 0.3, 0.7])
    asked = clearance.recovering_margins(margins, gaps, rates, elapsed, 0.5, delay=0.05)
    np.testing.assert_allclose(asked[:, 1], [_asked(t, 0.05, 0.05) for t in elapsed], atol=1e-12)
    np.testing.assert_allclose(asked[:, 1], [0.01, 0.005625, 0.005, 0.005], atol=1e-12)  # 2.5 + 2.5 mm nearer
    assert np.all(asked[:, [0, 4, 5]] == margins[[0, 4, 5]])  # the ball and the hands: clear, asked their margins


@pytest.mark.parametrize("speed", [0.0, 0.05])
def test_a_hybrid_tick_starting_inside_the_clearance_is_feasible_and_comes_no_nearer(model, speed):
    """The column 1 cm from the wall: the rows ask each stage's end for the recovering margins from
    there (`_asked`, the first stage's 50 ms the delay), not the clearance one stage later, which no
    drive force reaches (there the tick was relaxed, its plan lunging from the wall). The hard QPs
    have a solution: the plan, solved to convergence, meets the rows; standing still it never comes
    nearer than it stood; its tracking cost takes its column's foot away from the wall."""
    x0 = _inside_the_clearance(model, speed)
    mpc = HybridMpc(model, WALL, ContactParams())
    problem = mpc.problem
    times = problem.params.dt * np.arange(problem.num_intervals + 1)
    problem.set_reference(reference_states(hold_position([FACE_X - 0.3, 0.0], yaw=np.pi), times, np.pi))
    problem.set_time(0.0)
    problem.set_schedule(ContactSchedule(), times)
    problem.set_start(x0)
    lower, _ = problem.path_bounds()
    expected = [_asked(t, speed, problem.params.dt) for t in times[2:]]
    np.testing.assert_allclose(lower[1:, BODY_SPHERE_ROWS.start + 1], expected, atol=1e-12)
    assert np.all(lower[1:, BODY_SPHERE_ROWS.start] == ContactParams().body_clearance)  # the ball is clear
    guess = warm_start(None, times, x0, problem.num_inputs, problem)
    x, u, info = RealTimeSqp(problem, mpc.params.sqp, mpc.params.solver).solve_to_convergence(x0, *guess, 1e-6, 200)
    assert info.success, info.status
    assert problem.clearance_violations(x, u).max() < 1e-6
    gaps = clearance.gaps(model, WALL, x, 0.0)
    if speed == 0.0:
        assert gaps[:, 1:4].min() >= INSIDE - 1e-6
    assert gaps[-1, 1] > INSIDE + 0.01  # the column's foot has left the wall


def test_the_contact_implicit_penalty_starts_from_a_measurement_inside_the_clearance(model):
    """The draft's clearance residuals sqrt(w) min(gap - c_k, 0) with c_k the recovering margins at
    the knots (the hand-solved `_asked`, the first interval the delay): a column backing in at 5 cm/s
    from 1 cm and coasting on is penalised only where it comes nearer than braking would have
    kept it (from 0.1 s on), not at once for the 2 cm it already lacked."""
    params = contact_implicit_mpc_params()
    problem = ContactImplicitProblem(model, WALL, ContactParams(), params)
    x0 = _inside_the_clearance(model, 0.05)
    problem.set_time(0.0)
    problem.set_start(x0)
    times = params.dt * np.arange(params.num_intervals + 1)
    states = np.repeat(x0[None], len(times), axis=0)
    states[:, layout.POSITION.start] += 0.05 * times  # coasting into the wall
    u = np.zeros((params.num_intervals, problem.num_inputs))
    _, residuals = problem.evaluate(states[:-1], u)
    body = residuals[:, -clearance.NUM_SPHERES:]
    gaps = INSIDE - 0.05 * times[:-1]
    expected = np.sqrt(ContactParams().clearance_weight) * np.minimum(
        gaps - np.array([_asked(t, 0.05, params.dt) for t in times[:-1]]), 0.0)
    np.testing.assert_allclose(body[:, 1], expected, atol=1e-9)
    assert np.abs(body[:2]).max() < 1e-12 and body[2, 1] < -0.1  # 0.625 mm short at 0.1 s
    # The linearisation's values are the same residuals (its branch: nonzero only nearer than c_k).
    value, _, _ = problem._linearize(states[:-1], u)
    np.testing.assert_allclose(value[:, -clearance.NUM_SPHERES:], body, atol=1e-12)
