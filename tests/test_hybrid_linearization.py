"""The compiled hybrid linearisation against the numpy model it repeats (srb, hybrid_contact,
environment: the model the other tests hold to the MultibodyPlant and the complex step)."""

import numpy as np
import pytest
from derivative_checks import random_states
from pydrake.math import RigidTransform, RollPitchYaw

from wallbounce.contact import compiled_geometry, hybrid
from wallbounce.contact.geometry import BoxFootprint, ContactShape, Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import HybridInput
from wallbounce.model.robot import NOMINAL_ARM_POSITIONS
from wallbounce.mpc import hybrid_linearization, hybrid_slack
from wallbounce.mpc.hybrid_mpc import HybridProblem
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.tracking import MpcParams

NAMES = ("F", "dF/dx", "dF/du", "rows", "d rows/dx", "d rows/du")


@pytest.fixture(scope="module")
def model():
    return srb.SrbParameters.from_model()


def _numpy_linearization(problem: HybridProblem, x, u):
    """HybridProblem's numpy path: `dynamics` and the rows chained through it, relaxed by the slacks
    (`path_constraints`)."""
    kinematics = srb.Kinematics(problem.model, x)
    return problem.dynamics(x, u, None, kinematics), problem.path_constraints(x, u)


def _assert_same(problem, x, u):
    """The elastic `problem`'s compiled linearisation equals its numpy one at inputs u with slacks, and
    so does that of its hard twin at u without them; returns the elastic one."""
    hard = HybridProblem(problem.model, problem.environment, problem.contact, problem.params)
    hard.set_up_as(problem)
    for p, inputs in ((hard, u[:, :HybridInput.SIZE]), (problem, u)):
        compiled, expected = p.linearize(x, inputs)[::2], _numpy_linearization(p, x, inputs)
        for name, a, b in zip(NAMES, (*compiled[0], *compiled[1]), (*expected[0], *expected[1])):
            assert a.shape == b.shape, name
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()), err_msg=name)
    return compiled


def _hands_at(model, rng, n, targets):
    """States whose left hand sits at one of `targets` (world xy) plus a few cm, the right arm free."""
    x = random_states(rng, n)
    x[:, layout.EULER] = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-0.2, 0.2, (n, 2))])
    x[:, layout.ARM_POSITIONS] = NOMINAL_ARM_POSITIONS + rng.uniform(-0.4, 0.4, (n, 6))
    hands = srb.hand_positions(model, x)
    goal = np.asarray(targets)[rng.integers(len(targets), size=n)] + rng.uniform(-0.06, 0.06, (n, 2))
    x[:, layout.POSITION] += goal - hands[:, 0, :2]
    return x


def _inputs(rng, n):
    """Random hybrid inputs: drive and contact forces up to 30 N, joint rates up to 1 rad/s; the
    rows' slacks up to 5 cm/s or 5 cm (hybrid_slack)."""
    u = rng.uniform(-30, 30, (n, HybridInput.SIZE))
    u[:, HybridInput.JOINT_VELOCITY] /= 30.0
    return np.concatenate([u, rng.uniform(0.0, 0.05, (n, hybrid_slack.NUM_SLACKS))], axis=1)


def _problem(model, environment, contact=None, dts=None):
    """An elastic hybrid problem, its stages `dts` (s) long when given (set through its schedule's knot
    times)."""
    problem = HybridProblem(model, environment, contact or ContactParams(), MpcParams(rate=200.0), elastic=True)
    if dts is not None:
        problem.set_schedule(ContactSchedule(), np.concatenate([[0.0], np.cumsum(dts)]))
    # Either arm closed on some stages, open on others (as a schedule would set them), so that the
    # torque rows are compared where they are computed and where they are left zero.
    problem.modes = np.random.default_rng(3).random(problem.modes.shape) < 0.5
    return problem


def test_equals_numpy_beside_a_wall_its_faces_and_its_edge_and_inside_it(model):
    rng = np.random.default_rng(1)
    wall = BoxFootprint.from_segment((0.6, -1.0), (0.6, 1.0), 0.3, 2.5)  # faces x = 0.45 and 0.75, ends y = +-1
    problem = _problem(model, Environment([wall]))
    n = problem.num_intervals
    turns = {}
    for case, target in {"face": (0.42, 0.0), "end face": (0.6, 1.03), "vertical edge": (0.42, 1.03),
                         "inside": (0.6, 0.0)}.items():
        x = _hands_at(model, rng, n, [target])
        (_, _, _), (g, G_x, _) = _assert_same(problem, x, _inputs(rng, n))
        # The normal-force row depends on the hand's position only through the frame's turn.
        turns[case] = np.abs(G_x[:, 4]).max()
        if case == "inside":  # most hands end the stage inside the box (the rest moved out of it)
            assert np.mean(g[:, 3] < 0.0) > 0.7
    assert max(turns["face"], turns["end face"]) < 1e-12 and turns["vertical edge"] > 1.0


def test_equals_numpy_among_several_walls_at_any_yaw(model):
    rng = np.random.default_rng(2)
    walls = [BoxFootprint.from_segment((0.5, -1.0), (0.5, 1.0), 0.1, 1.2),
             BoxFootprint.from_segment((-0.3, 0.6), (0.4, 0.2), 0.05, 0.4),  # an oblique low box
             BoxFootprint.from_segment((-0.6, -0.6), (-0.6, -0.1), 0.2, 2.0)]
    problem = _problem(model, Environment(walls))
    n = problem.num_intervals
    x = _hands_at(model, rng, n, [(0.42, 0.3), (0.05, 0.45), (-0.45, -0.3), (0.0, 0.0)])
    _assert_same(problem, x, _inputs(rng, n))


def test_equals_numpy_with_no_walls_and_far_from_them(model):
    rng = np.random.default_rng(3)
    for environment in (Environment([]), Environment([BoxFootprint.from_segment((5, -1), (5, 1), 0.1, 1.0)])):
        problem = _problem(model, environment)
        n = problem.num_intervals
        x, u = random_states(rng, n), _inputs(rng, n)
        (_, _, _), (g, G_x, G_u) = _assert_same(problem, x, u)
        if not environment.walls:
            gap = g[:, 3] - hybrid_slack.net_relaxation(u[:, hybrid_slack.SLACKS])[:, 0, 3]  # less its slack
            assert np.allclose(gap, 1e3, rtol=0, atol=1e-12) and np.all(G_x[:, 3] == 0.0)  # no wall: inert


def test_equals_numpy_with_obstacles_before_and_after_they_appear(model):
    """A wall and two obstacles (a box at the hands' height, a pillar), appearing at 1 s and 2 s: at
    each tick time the compiled rows equal the numpy ones, in one compiled call and with the
    SceneGraph's query between the passes; the clearance rows see an obstacle from its appear time
    (the hands' only the obstacles), the contact rows only ever the wall."""
    rng = np.random.default_rng(6)
    wall = BoxFootprint.from_segment((0.6, -1.0), (0.6, 1.0), 0.2, 2.0)
    box = ContactShape.at("box", (0.3, 0.3, 0.4), RigidTransform([0.0, 0.5, 0.5]))
    pillar = ContactShape.at("cylinder", (0.1, 2.0), RigidTransform([-0.35, 0.0, 1.0]))
    environment = Environment([wall], [(box, 1.0), (pillar, 2.0)])
    problem = _problem(model, environment)
    n = problem.num_intervals
    x = _hands_at(model, rng, n, [(0.42, 0.0), (0.0, 0.4), (-0.2, 0.0)])
    u = _inputs(rng, n)
    body, hands = slice(2 * hybrid_linearization.ROWS, 2 * hybrid_linearization.ROWS + srb.NUM_BODY_SPHERES), \
        slice(2 * hybrid_linearization.ROWS + srb.NUM_BODY_SPHERES, hybrid_linearization.PATH_ROWS)
    rows = {}
    for time in (0.0, 1.0, 1.5, 2.5):
        problem.set_time(time)
        (_, _, _), rows[time] = _assert_same(problem, x, u)
        environment.primitive = False  # the query's path
        try:
            queried = hybrid_linearization.linearize(problem._compiled, x, u[:, :HybridInput.SIZE], problem._dts[:, 0],
                                                     time)
        finally:
            environment.primitive = True
        hard = hybrid_linearization.linearize(problem._compiled, x, u[:, :HybridInput.SIZE], problem._dts[:, 0], time)
        for name, a, b in zip(NAMES[3:], hard[1], queried[1]):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * max(1.0, np.abs(b).max()), err_msg=name)
    slacks = u[:, hybrid_slack.SLACKS] @ hybrid_slack.slack_matrix().T
    gaps = {time: g - slacks for time, (g, _, _) in rows.items()}
    np.testing.assert_array_equal(gaps[0.0][:, :body.start], gaps[2.5][:, :body.start])  # the contact rows
    assert np.all(gaps[0.0][:, hands] == 1e3)  # no obstacle yet, and the wall is none to a hand
    assert np.all(gaps[1.0][:, body] <= gaps[0.0][:, body]) and np.any(gaps[1.0][:, body] < gaps[0.0][:, body])
    assert np.all(gaps[1.0][:, hands] < 1e3) and np.any(gaps[1.0][:, hands] < 0.05)
    np.testing.assert_array_equal(gaps[1.5], gaps[1.0])
    assert np.any(gaps[2.5][:, body] < gaps[1.0][:, body])


def test_equals_numpy_with_uneven_stages_and_another_friction(model):
    # The hybrid MPC warps its knots onto the schedule's events: stages differ in length.
    rng = np.random.default_rng(4)
    environment = Environment([BoxFootprint.from_segment((0.5, -1.0), (0.5, 1.0), 0.1, 1.2)])
    n = _problem(model, environment).num_intervals
    problem = _problem(model, environment, ContactParams(mu=0.9), rng.uniform(0.001, 0.02, n))
    x = _hands_at(model, rng, n, [(0.43, 0.0)])
    _assert_same(problem, x, _inputs(rng, n))


def test_compiled_model_carries_the_walls_and_parameters(model):
    wall = BoxFootprint.from_segment((1.0, 0.0), (1.0, 2.0), 0.2, 1.5)
    environment = Environment([wall])
    compiled = hybrid_linearization.CompiledModel.build(model, environment, ContactParams(mu=0.7))
    assert compiled.environment is environment
    # The wall's box: at (1, 1, 0.75), turned 90 degrees; its six face planes x = 0.9, 1.1, y = 0, 2, z = 0, 1.5.
    np.testing.assert_allclose(compiled.shape_table[0, 10:13], [1.0, 1.0, 0.75], atol=1e-15)
    np.testing.assert_allclose(sorted(map(tuple, np.round(compiled.planes, 12))), sorted([
        (1.0, 0.0, 0.0, 1.1), (-1.0, 0.0, 0.0, -0.9), (0.0, 1.0, 0.0, 2.0), (0.0, -1.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 1.5), (0.0, 0.0, -1.0, 0.0)]), atol=1e-12)
    assert compiled.constants.tolist() == [model.effective_mass, model.upper_mass, model.ball_radius,
                                           model.gravity, model.arms.hand_radius, 0.7]
    empty = hybrid_linearization.CompiledModel.build(model, Environment([]), ContactParams())
    assert empty.shape_table.shape == (0, compiled_geometry.TABLE_COLUMNS) and empty.planes.shape == (0, 4)


def test_equals_numpy_beside_round_and_tilted_shapes(model):
    """A pillar, a ball, a capsule and a leaning box: the frame turns with the hand round them (the
    shapes' curvature, tests/test_shapes.py) and the compiled rows follow the numpy ones."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from wallbounce.contact.geometry import ContactShape

    rng = np.random.default_rng(5)
    shapes = [ContactShape.at("cylinder", (0.15, 2.0), RigidTransform([0.6, 0.0, 1.0])),
              ContactShape.at("sphere", (0.2,), RigidTransform([-0.2, 0.7, 1.0])),
              ContactShape.at("capsule", (0.1, 0.8), RigidTransform(RollPitchYaw(1.2, 0.0, 0.3), [-0.6, -0.5, 0.9])),
              ContactShape.at("box", (0.1, 2.0, 2.0), RigidTransform(RollPitchYaw(0.0, 0.35, 0.0), [0.1, -0.9, 1.0]))]
    problem = _problem(model, Environment(shapes))
    n = problem.num_intervals
    turns = []
    for target in [(0.42, 0.05), (-0.2, 0.48), (-0.6, -0.3), (0.1, -0.8)]:
        x = _hands_at(model, rng, n, [target])
        (_, _, _), (g, G_x, _) = _assert_same(problem, x, _inputs(rng, n))
        turns.append(np.abs(G_x[:, 4]).max())  # the normal-force row moves with the hand only as the frame turns
    assert min(turns[:3]) > 1.0


def test_the_one_call_primitive_pass_equals_the_scene_graph_pass(model):
    """A scene of primitives is linearised in one compiled call with the closed-form field; with the
    SceneGraph's query between the passes instead (the path a scene with a convex mesh takes) the
    result is the same to rounding."""
    rng = np.random.default_rng(5)
    tilted = RigidTransform(RollPitchYaw(0.0, -0.35, 0.2), [0.55, 0.0, 0.8])
    environment = Environment([ContactShape.at("box", (0.1, 2.0, 1.6), tilted),
                               ContactShape.at("cylinder", (0.15, 2.0), RigidTransform([-0.2, 0.6, 1.0])),
                               ContactShape.at("capsule", (0.1, 0.6), RigidTransform([-0.5, -0.5, 0.9])),
                               ContactShape.at("sphere", (0.2,), RigidTransform([0.1, -0.7, 0.9]))])
    compiled = hybrid_linearization.CompiledModel.build(model, environment, ContactParams())
    n = 20
    x = _hands_at(model, rng, n, [(0.42, 0.0), (-0.2, 0.42), (-0.45, -0.3), (0.1, -0.45)])
    u, dt = _inputs(rng, n)[:, :HybridInput.SIZE], np.full(n, 0.01)
    one_call = hybrid_linearization.linearize(compiled, x, u, dt)
    environment.primitive = False  # the query's path
    try:
        queried = hybrid_linearization.linearize(compiled, x, u, dt)
    finally:
        environment.primitive = True
    for name, a, b in zip(NAMES, (*one_call[0], *one_call[1]), (*queried[0], *queried[1])):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * max(1.0, np.abs(b).max()), err_msg=name)
    assert np.mean(one_call[1][0][:, 3] < 0.1) > 0.2  # many hands near a surface


def test_an_open_arms_torque_rows_are_left_zero_and_a_closed_ones_are_computed(model):
    """With the stages' modes given, the rows of an open arm's joint torques (free: no bound holds
    them) are zero with their Jacobians, and every other row is the one computed with all arms
    closed; the rows are the torques srb.arm_joint_torques gives."""
    rng = np.random.default_rng(11)
    environment = Environment([ContactShape.at("box", (0.1, 2.0, 1.6), RigidTransform([0.65, 0.0, 0.8]))])
    compiled = hybrid_linearization.CompiledModel.build(model, environment, ContactParams())
    n = 12
    x = _hands_at(model, rng, n, [(0.6, 0.0)])
    u, dt = _inputs(rng, n)[:, :HybridInput.SIZE], np.full(n, 0.01)
    closed = rng.random((n, layout.NUM_ARMS)) < 0.5
    closed[0] = (True, False)
    closed[1] = (False, True)
    every = hybrid_linearization.linearize(compiled, x, u, dt)[1]
    some = hybrid_linearization.linearize(compiled, x, u, dt, 0.0, closed)[1]
    rows = hybrid_linearization.ROWS
    tau = srb.arm_joint_torques(model, x, u[:, HybridInput.CONTACT_FORCE])[0]
    for arm in range(layout.NUM_ARMS):
        torque = slice(arm * rows + hybrid.TORQUE.start, arm * rows + hybrid.TORQUE.stop)
        for a, b in zip(every, some):
            np.testing.assert_array_equal(b[~closed[:, arm], torque], 0.0)
            np.testing.assert_array_equal(b[closed[:, arm], torque], a[closed[:, arm], torque])
        np.testing.assert_allclose(every[0][:, torque], tau[:, arm], rtol=0, atol=1e-10)
    others = np.ones(every[0].shape[1], bool)
    for arm in range(layout.NUM_ARMS):
        others[arm * rows + hybrid.TORQUE.start:arm * rows + hybrid.TORQUE.stop] = False
    for a, b in zip(every, some):
        np.testing.assert_array_equal(a[:, others], b[:, others])
