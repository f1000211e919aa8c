"""The controllers' distance field (contact.geometry.Environment: SceneGraph's point query, the shape's
curvature from contact.compiled_geometry, the contact frame at any angle) on every shape kind.

References: hand-written analytic signed distances per shape (below, in the shape's own frame through
Drake's RigidTransform), central differences of the query itself for the gradient, the gradient's
derivative and the frame's derivatives, and the plant's own SceneGraph for a Scene's shapes.
"""

import dataclasses
import pickle

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wallbounce.contact import hybrid, soft
from wallbounce.contact.geometry import ContactShape, Environment, frame_derivatives
from wallbounce.contact.params import ContactParams
from wallbounce.contact.scene import Scene, SceneShape
from wallbounce.model import srb

POSE = RigidTransform(RollPitchYaw(0.3, -0.25, 0.6), [0.4, -0.2, 0.9])
CUBE_OBJ = """v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1
f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"""


def _box_distance(p_G, half):
    q = np.abs(p_G) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _analytic_distance(shape: ContactShape, points_W):
    """The exact signed distance, hand-written per kind in the shape's frame."""
    p = np.array([shape.pose().inverse().multiply(x) for x in points_W])
    if shape.kind == "box":
        return _box_distance(p, 0.5 * np.asarray(shape.size))
    if shape.kind == "convex":  # the test's cube mesh: a box of half size `scale`
        return _box_distance(p, np.full(3, shape.size[0]))
    radius = shape.size[0]
    if shape.kind == "sphere":
        return np.linalg.norm(p, axis=1) - radius
    half = 0.5 * shape.size[1]
    if shape.kind == "capsule":
        core = np.column_stack([np.zeros((len(p), 2)), np.clip(p[:, 2], -half, half)])
        return np.linalg.norm(p - core, axis=1) - radius
    q = np.column_stack([np.hypot(p[:, 0], p[:, 1]) - radius, np.abs(p[:, 2]) - half])  # cylinder
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    mesh = tmp_path_factory.mktemp("mesh") / "cube.obj"
    mesh.write_text(CUBE_OBJ)
    return {kind: ContactShape.at(kind, size, POSE, mesh=str(mesh) if kind == "convex" else "")
            for kind, size in [("box", (0.6, 0.4, 1.0)), ("sphere", (0.3,)), ("cylinder", (0.25, 0.8)),
                               ("capsule", (0.2, 0.7)), ("convex", (0.3,))]}


def _points(shape, n, rng):
    """Points around the shape (in its frame, half within 0.9 m of its centre, half within 0.3 m)."""
    local = rng.uniform(-0.9, 0.9, (n, 3)) * np.where(np.arange(n) < n // 2, 1.0, 1.0 / 3.0)[:, None]
    return shape.pose().multiply(local.T).T


def _differences(function, points, h):
    """Central differences (n, ..., 3) of function(points (n, 3)) -> (n, ...)."""
    return np.stack([(function(points + h * e) - function(points - h * e)) / (2 * h) for e in np.eye(3)], -1)


KINDS = ["box", "sphere", "cylinder", "capsule", "convex"]


@pytest.mark.parametrize("kind", KINDS)
def test_distance_and_gradient_against_the_analytic_distance_and_its_differences(shapes, kind):
    shape = shapes[kind]
    environment = Environment([shape])
    points = _points(shape, 300, np.random.default_rng(1))
    distance, gradient, derivative = environment.distance_derivatives(points)
    np.testing.assert_allclose(distance, _analytic_distance(shape, points), rtol=0, atol=1e-12)
    assert (distance < 0).sum() > 10 and (distance > 0.1).sum() > 10  # inside and well outside
    np.testing.assert_allclose(np.linalg.norm(gradient, axis=1), 1.0, atol=1e-12)
    # Central differences of the analytic distance, off the medial surfaces (where two steps agree).
    fd = _differences(lambda p: _analytic_distance(shape, p), points, 1e-6)
    smooth = np.abs(fd - _differences(lambda p: _analytic_distance(shape, p), points, 2e-6)).max(axis=1) < 1e-7
    assert smooth.mean() > 0.9
    np.testing.assert_allclose(gradient[smooth], fd[smooth], rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", KINDS)
def test_gradient_turn_and_frame_turn_against_differences_of_the_query(shapes, kind):
    """The gradient's derivative (curvature from the shape's kind and size) and the contact frame's
    derivatives against central differences of SceneGraph's own gradient, outside the shape: faces
    and caps (flat), edges and rims, round sides."""
    shape = shapes[kind]
    environment = Environment([shape])
    points = _points(shape, 400, np.random.default_rng(2))
    distance, gradient, derivative = environment.distance_derivatives(points)
    points, gradient, derivative = points[distance > 0.02], gradient[distance > 0.02], derivative[distance > 0.02]

    def queried(i):
        return lambda p: environment.contact_frames(p)[i] if i else environment.query(p)[1]

    h = 1e-6
    fd = _differences(queried(0), points, h)
    smooth = np.abs(fd - _differences(queried(0), points, 2 * h)).max(axis=(1, 2)) < 1e-5
    assert smooth.mean() > 0.85
    np.testing.assert_allclose(derivative[smooth], fd[smooth], rtol=0, atol=2e-5)
    assert np.abs(derivative[smooth]).max() > 0.5  # the gradient does turn somewhere
    frames = frame_derivatives(gradient, derivative)
    off_vertical = np.abs(gradient[:, 2]) < 0.99  # the horizontal surfaces' tangent switches there
    for i, turn in enumerate(frames[1::2]):
        np.testing.assert_allclose(frames[2 * i], environment.contact_frames(points)[1 + i], rtol=0, atol=1e-15)
        kept = smooth & off_vertical
        np.testing.assert_allclose(turn[kept], _differences(queried(1 + i), points[kept], h), rtol=0, atol=2e-5)


PRIMITIVES = ["box", "sphere", "cylinder", "capsule"]


def _near_features(shape, n, rng):
    """Points (n, 3), world, within 2 cm of the shape's edges, corners, rims and caps (its frame's
    features, on both sides of the surface) and of the box's faces."""
    if shape.kind == "box":
        half = 0.5 * np.asarray(shape.size)
        # A corner, then some coordinates moved along its edges or faces.
        features = rng.choice([-1.0, 1.0], (n, 3)) * half
        free = rng.random((n, 3)) < 0.4
        features[free] = (rng.uniform(-1, 1, (n, 3)) * half)[free]
    else:
        radius = shape.size[0]
        half = 0.5 * shape.size[1] if len(shape.size) > 1 else 0.0
        angle = rng.uniform(0, 2 * np.pi, n)
        z = np.where(rng.random(n) < 0.5, rng.choice([-1.0, 1.0], n) * half, rng.uniform(-half, half, n))
        features = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), z])
    local = features + rng.uniform(-0.02, 0.02, (n, 3))
    return shape.pose().multiply(local.T).T


@pytest.mark.parametrize("kind", PRIMITIVES)
def test_the_compiled_field_is_scene_graphs_on_every_primitive(shapes, kind):
    """The closed forms (compiled_geometry.signed_distance) against the reference, SceneGraph's
    ComputeSignedDistanceToPoint on the same SceneGraph: distance, gradient and nearest point, at
    random points inside and outside and beside edges, corners, rims and caps."""
    shape = shapes[kind]
    environment = Environment([shape])
    assert environment.primitive
    rng = np.random.default_rng(11)
    points = np.vstack([_points(shape, 1000, rng), _near_features(shape, 1000, rng)])
    distance, gradient, index = environment.query(points)
    reference, reference_gradient, reference_index = environment.scene_graph_query(points)
    assert (distance < 0).sum() > 100 and (distance > 0).sum() > 100 and (np.abs(distance) < 0.02).sum() > 300
    np.testing.assert_allclose(distance, reference, rtol=0, atol=1e-14)
    np.testing.assert_allclose(gradient, reference_gradient, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(index, reference_index)
    X_WG = shape.pose()
    compute = environment._query.ComputeSignedDistanceToPoint
    nearest_W = np.array([X_WG.multiply(compute(p)[0].p_GN) for p in points])
    np.testing.assert_allclose(points - distance[:, None] * gradient, nearest_W, rtol=0, atol=1e-12)


def test_the_compiled_nearest_of_several_shapes_is_scene_graphs_and_a_mesh_uses_the_query(shapes):
    primitives = Environment([shapes[kind] for kind in PRIMITIVES])
    points = np.random.default_rng(12).uniform(-1.0, 2.0, (2000, 3))
    for got, want in zip(primitives.query(points), primitives.scene_graph_query(points)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    with_mesh = Environment(list(shapes.values()))
    assert not with_mesh.primitive
    for got, want in zip(with_mesh.query(points[:50]), with_mesh.scene_graph_query(points[:50])):
        np.testing.assert_array_equal(got, want)


def test_the_frame_is_orthonormal_and_right_handed_at_any_angle(shapes):
    environment = Environment(list(shapes.values())[:4])
    points = np.random.default_rng(3).uniform(-1.5, 2.0, (300, 3))
    _, e_n, e_t, e_b = environment.contact_frames(points)
    frames = np.stack([e_n, e_t, e_b], -1)
    np.testing.assert_allclose(frames.transpose(0, 2, 1) @ frames, np.broadcast_to(np.eye(3), frames.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), -1.0, atol=1e-12)  # e_b = e_t x e_n
    np.testing.assert_allclose(e_t[:, 2], 0.0, atol=1e-15)  # the tangent stays horizontal


def test_the_nearest_of_several_shapes_and_no_shapes(shapes):
    environment = Environment(list(shapes.values())[:4])
    points = np.random.default_rng(4).uniform(-1.5, 2.0, (100, 3))
    distance, _, index = environment.query(points)
    each = np.array([_analytic_distance(s, points) for s in list(shapes.values())[:4]])
    np.testing.assert_allclose(distance, each.min(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(index, each.argmin(axis=0))
    distance, gradient, index = Environment([]).query(points[:3])
    assert np.all(np.isinf(distance)) and not gradient.any() and np.all(index == -1)


def test_complex_points_extend_the_query_to_first_order(shapes):
    environment = Environment([shapes["cylinder"]])
    p = _points(shapes["cylinder"], 20, np.random.default_rng(5))
    step = np.random.default_rng(6).normal(size=p.shape)
    distance, gradient, derivative = environment.distance_derivatives(p)
    value, normal = environment.signed_distance_and_normal(p + 1e-30j * step)
    np.testing.assert_array_equal(value.real, distance)
    np.testing.assert_allclose(value.imag / 1e-30, np.sum(gradient * step, 1), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(normal.imag / 1e-30, (derivative @ step[..., None])[..., 0], rtol=1e-14, atol=1e-14)


def test_pickled_environment_is_rebuilt_with_the_same_field(shapes):
    environment = Environment(list(shapes.values()))
    copy = pickle.loads(pickle.dumps(environment))
    points = np.random.default_rng(7).uniform(-1.5, 2.0, (50, 3))
    for a, b in zip(environment.distance_derivatives(points), copy.distance_derivatives(points)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind, size", [("box", (0.0, 1.0, 1.0)), ("sphere", (np.nan,)), ("cylinder", (0.2,)),
                                        ("cone", (1.0,)), ("convex", (1.0,))])
def test_shapes_drake_cannot_build_are_refused(kind, size):
    with pytest.raises(ValueError):
        ContactShape(kind, size)


def test_a_scene_gives_the_plant_the_shapes_the_controllers_query(shapes):
    scene = Scene(walls=tuple(SceneShape(kind, shape) for kind, shape in shapes.items() if kind != "convex"))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    geometry = scene.register(plant)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    points = np.random.default_rng(8).uniform(-1.5, 2.0, (60, 3))
    distance, gradient, index = scene.environment.query(points)
    for p, d, g, i in zip(points, distance, gradient, index):
        nearest = min(query.ComputeSignedDistanceToPoint(p), key=lambda r: r.distance)
        assert geometry.names[nearest.id_G] == scene.walls[i].name
        assert nearest.distance == pytest.approx(d, abs=1e-12)
        np.testing.assert_allclose(nearest.grad_W, g, atol=1e-12)
    # The planner's footprint holds the shape: every point of it lies inside the footprint's box.
    for wall in scene.walls:
        inside = _points(wall.contact_shape, 500, np.random.default_rng(9))
        inside = inside[_analytic_distance(wall.contact_shape, inside) < 0]
        box = ContactShape.from_footprint(wall.footprint)
        assert np.all(_analytic_distance(box, inside) <= 1e-12)


def test_a_scenes_obstacles_are_seen_from_their_appear_times(shapes):
    """Every query of a Scene's field against the plant's SceneGraph (all of the scene's shapes
    registered): the nearest of the geometries the query sees, at times before, between and after the
    obstacles' appear times; through the closed forms, through the environment's own SceneGraph, and
    in the ball drive's field (every shape an obstacle)."""
    from wallbounce.contact.compiled_geometry import PRESENT, PRESENT_OBSTACLES, SURFACES

    def at(kind, xyz):
        return dataclasses.replace(shapes[kind], translation=xyz)

    scene = Scene(walls=(SceneShape("wall", at("box", (1.0, 0.0, 0.5))),
                         SceneShape("pillar", at("cylinder", (-1.0, 0.0, 0.5)))),
                  obstacles=(SceneShape("ball", at("sphere", (0.0, 1.0, 0.5)), 0.5),
                             SceneShape("capsule", at("capsule", (0.0, -1.0, 0.5)), 1.5)))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    names = scene.register(plant).names
    plant.Finalize()
    diagram = builder.Build()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(diagram.CreateDefaultContext()))
    points = np.random.default_rng(10).uniform(-1.8, 1.8, (80, 3))
    appear = {"wall": 0.0, "pillar": 0.0, "ball": 0.5, "capsule": 1.5}
    walls = {"wall", "pillar"}
    seen_by = {(SURFACES, True): lambda name, t: name in walls,
               (PRESENT, True): lambda name, t: appear[name] <= t,
               (PRESENT_OBSTACLES, True): lambda name, t: appear[name] <= t and name not in walls,
               (SURFACES, False): lambda name, t: False,
               (PRESENT, False): lambda name, t: appear[name] <= t,
               (PRESENT_OBSTACLES, False): lambda name, t: appear[name] <= t}
    order = ["wall", "pillar", "ball", "capsule"]  # the environments' shape order
    for contacts, environment in ((True, scene.environment), (False, scene.drive_environment)):
        for (select, with_walls), sees in seen_by.items():
            if with_walls != contacts:
                continue
            for t in (0.0, 0.49, 0.5, 1.0, 1.5, 3.0):
                seen = [n for n in order if sees(n, t)]
                assert environment.selection(select, t).tolist() == [n in seen for n in order]
                for path in (environment.query, environment.scene_graph_query):
                    distance, gradient, index = path(points, select, t)
                    if not seen:
                        assert np.all(np.isinf(distance)) and np.all(index == -1)
                        continue
                    for p, d, g, i in zip(points, distance, gradient, index):
                        nearest = min((r for r in query.ComputeSignedDistanceToPoint(p) if names[r.id_G] in seen),
                                      key=lambda r: r.distance)
                        assert (order[i], d) == (names[nearest.id_G], pytest.approx(nearest.distance, abs=1e-12))
                        np.testing.assert_allclose(g, nearest.grad_W, atol=1e-12)
    # Pickled (as a worker gets it) with its obstacles and their appear times.
    copy = pickle.loads(pickle.dumps(scene.environment))
    assert copy.obstacles == scene.environment.obstacles
    np.testing.assert_array_equal(copy.shape_table, scene.environment.shape_table)
    for a, b in zip(copy.query(points, PRESENT, 1.0), scene.environment.query(points, PRESENT, 1.0)):
        np.testing.assert_array_equal(a, b)


# --- surfaces at any angle -------------------------------------------------------------------------

LEAN = np.radians(20.0)


def _leaning_wall():
    """A wall 3 m long along world y, 0.1 m thick, its face towards -x leaning 20 degrees back (its
    top further from the robot): the box's frame turned about y by LEAN, so its -x face's normal is
    (-cos LEAN, 0, sin LEAN)."""
    X_WG = RigidTransform(RollPitchYaw(0.0, LEAN, 0.0), [1.0, 0.0, 1.0])
    return ContactShape.at("box", (0.1, 3.0, 2.5), X_WG), X_WG


def test_a_leaning_wall_has_its_frame_along_its_face():
    shape, X_WG = _leaning_wall()
    environment = Environment([shape])
    R = X_WG.rotation().matrix()
    # A point 0.2 m in front of the face's centre, along its normal.
    normal = -R[:, 0]
    np.testing.assert_allclose(normal, [-np.cos(LEAN), 0.0, np.sin(LEAN)], atol=1e-15)
    p = X_WG.translation() + 0.05 * normal + 0.2 * normal
    d, e_n, e_t, e_b = environment.contact_frames(p)
    assert d == pytest.approx(0.2, abs=1e-12)
    np.testing.assert_allclose(e_n, normal, atol=1e-12)
    np.testing.assert_allclose(e_t, [0.0, 1.0, 0.0], atol=1e-12)  # along the wall, horizontal: g x e_z
    np.testing.assert_allclose(e_b, R[:, 2], atol=1e-12)  # up the face


def test_hybrid_rows_on_a_leaning_wall_bound_the_force_in_the_cone_about_its_normal():
    shape, X_WG = _leaning_wall()
    environment = Environment([shape])
    model, params = srb.SrbParameters.from_model(), ContactParams(mu=0.6)
    R = X_WG.rotation().matrix()
    normal, up = -R[:, 0], R[:, 2]
    radius = model.arms.hand_radius
    hand = X_WG.translation() + (0.05 + radius) * normal  # touching the face
    hands = np.broadcast_to(hand, (200, 2, 3)).copy()
    rng = np.random.default_rng(10)
    # Forces in the wall's own axes: normal push n, along the wall s, up the face u.
    n, s, u = rng.uniform(0.0, 50.0, 200), rng.uniform(-40, 40, 200), rng.uniform(-40, 40, 200)
    force = n[:, None] * normal + s[:, None] * [0.0, 1.0, 0.0] + u[:, None] * up
    forces = np.concatenate([force, force], axis=1)
    rows = hybrid.rows_from_hands(model, params, environment, hands, hands, forces, 0.01)[:, 0]
    assert np.abs(rows[:, hybrid.GAP]).max() < 1e-12  # the hand touches the leaning face
    np.testing.assert_allclose(rows[:, hybrid.NORMAL], n, atol=1e-12)  # the normal force along its normal
    in_pyramid = (np.abs(s) <= params.mu * n) & (np.abs(u) <= params.mu * n)
    rows_hold = np.all(rows[:, 5:9] <= 1e-12, axis=1)
    np.testing.assert_array_equal(rows_hold, in_pyramid)
    assert 20 < in_pyramid.sum() < 180
    # The soft contact's force leans with the face: lambda (e_n + alpha_t e_t + alpha_z e_b).
    _, e_n, e_t, e_b = environment.sphere_frames(hands[:1], radius)
    direction = soft._direction(e_n, e_t, e_b, np.array([[0.3, -0.2, 0.0, 0.0]]))[0, 0]
    np.testing.assert_allclose(direction, normal + 0.3 * np.array([0.0, 1.0, 0.0]) - 0.2 * up, atol=1e-12)
