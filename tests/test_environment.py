"""Tests of the walls' SDF (contact.geometry.Environment) and the Scene it is derived from, against
independent references.

References used:
 - Drake's SceneGraph (`QueryObject.ComputeSignedDistanceToPoint`) on the very boxes that
   `Scene.register` puts into a MultibodyPlant: distance and gradient, of the Scene's `environment`;
 - central finite differences of `signed_distance` for its gradient;
 - hand-solved geometry for one axis-aligned wall.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wallbounce.contact.geometry import BoxFootprint, Environment, frame_derivatives
from wallbounce.contact.scene import Scene, SceneBox

# Walls of three different yaws (0.245 rad, 90 deg, 135 deg); the first two meet at an L junction
# (they overlap near (2, 0.5)), so the random points also probe overlapping boxes.
WALL_SEGMENTS = [
    ((0.0, 0.0), (2.0, 0.5), 0.10, 1.0),
    ((2.0, 0.5), (2.0, 2.5), 0.20, 1.5),
    ((-0.5, 2.0), (-2.0, 0.5), 0.15, 0.8),
]


def make_walls() -> list[BoxFootprint]:
    return [BoxFootprint.from_segment(s, e, t, h) for s, e, t, h in WALL_SEGMENTS]


def box_frame_coords(footprint: BoxFootprint, points: np.ndarray) -> np.ndarray:
    """Points in the box frame, computed through Drake's RigidTransform (independent of the library)."""
    X_BW = footprint.pose().inverse()
    return np.array([X_BW.multiply(p) for p in points])


def random_points(rng: np.random.Generator, walls: list[BoxFootprint], n_per_kind: int) -> np.ndarray:
    """A mix of points: inside the walls, just outside, above the tops, near corners, and far away."""
    pts = []
    for wall in walls:
        half = np.asarray(wall.half_extents)
        X_WB = wall.pose()
        # inside the box
        inside = rng.uniform(-0.95, 0.95, size=(n_per_kind, 3)) * half
        # around the box (within a margin of ~0.3 m on every side)
        around = rng.uniform(-1.0, 1.0, size=(n_per_kind, 3)) * (half + 0.3)
        # above the top face (inside the footprint, over the top)
        above = np.column_stack([
            rng.uniform(-0.9, 0.9, n_per_kind) * half[0],
            rng.uniform(-0.9, 0.9, n_per_kind) * half[1],
            half[2] + rng.uniform(0.01, 0.5, n_per_kind),
        ])
        # near the 8 corners (both inside and outside)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        near_corner = corners[rng.integers(0, 8, n_per_kind)] + rng.normal(0.0, 0.03, (n_per_kind, 3))
        for group in (inside, around, above, near_corner):
            pts.extend(X_WB.multiply(p) for p in group)
    # far points across the whole scene
    pts.extend(rng.uniform([-4.0, -3.0, -1.0], [5.0, 5.0, 3.0], size=(n_per_kind, 3)))
    return np.array(pts)


@pytest.fixture(scope="module")
def drake_scene():
    walls = make_walls()
    scene = Scene(walls=tuple(SceneBox(f"wall_{i}", wall) for i, wall in enumerate(walls)))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    geometry = scene.register(plant)
    assert sorted(geometry.names.values()) == ["wall_0", "wall_1", "wall_2"]
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sg_context = scene_graph.GetMyContextFromRoot(context)
    query_object = scene_graph.get_query_output_port().Eval(sg_context)
    # The QueryObject points into the context: keep diagram and context alive with it (else segfault).
    yield scene, query_object
    del query_object, sg_context, context, diagram


def drake_distance_and_gradient(query_object, points):
    """min over geometries of Drake's signed distance, its grad_W, and the gap to the second-nearest."""
    d_out, g_out, gap_out = [], [], []
    for p in points:
        results = query_object.ComputeSignedDistanceToPoint(p)
        dists = np.array([r.distance for r in results])
        order = np.argsort(dists)
        best = results[order[0]]
        d_out.append(best.distance)
        g_out.append(np.asarray(best.grad_W).ravel())
        gap_out.append(dists[order[1]] - dists[order[0]] if len(dists) > 1 else np.inf)
    return np.array(d_out), np.array(g_out), np.array(gap_out)


# ---------------------------------------------------------------------------------------------- 1
def test_matches_drake_scene_graph(drake_scene):
    scene, query_object = drake_scene
    walls = [w.footprint for w in scene.walls]
    rng = np.random.default_rng(20240611)
    points = random_points(rng, walls, n_per_kind=12)  # 3 walls * 4 kinds * 12 + 12 = 156
    points = np.vstack([points, random_points(rng, walls, n_per_kind=4)])  # ~208 points in total
    assert len(points) >= 200
    # The collision geometry really contains only our walls.
    assert len(query_object.ComputeSignedDistanceToPoint(points[0])) == len(walls)

    env = scene.environment
    assert env.walls == walls
    d_ref, g_ref, gap = drake_distance_and_gradient(query_object, points)
    d = env.signed_distance(points)
    n = env.normal(points)

    np.testing.assert_allclose(d, d_ref, rtol=0.0, atol=1e-9)
    # Where two walls are (nearly) equally close, the point lies on the medial surface between them;
    # there D is not differentiable and "the" nearest wall (hence the normal) is a tie-break choice
    # that legitimately differs between implementations. Only those points are skipped.
    ok = gap > 1e-6
    assert ok.sum() >= 0.95 * len(points)
    np.testing.assert_allclose(n[ok], g_ref[ok], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------- 2
def medial_margin(walls: list[BoxFootprint], points: np.ndarray) -> np.ndarray:
    """Distance-like margin of each point from the non-smooth set of D = min_i D_i.

    Two sources of kinks: the medial surface between walls (two walls equally near), and, inside a
    box, its internal medial planes (two faces equally near). Outside a convex box its distance is
    C^1, so nothing else is needed.
    """
    per_wall = []
    inside_margin = []
    for wall in walls:
        q = np.abs(box_frame_coords(wall, points)) - np.asarray(wall.half_extents)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        per_wall.append(outside + np.minimum(q.max(axis=1), 0.0))
        q_sorted = np.sort(q, axis=1)
        inside_margin.append(np.where(q_sorted[:, 2] < 0.0, q_sorted[:, 2] - q_sorted[:, 1], np.inf))
    per_wall = np.array(per_wall)  # (walls, n)
    order = np.argsort(per_wall, axis=0)
    cols = np.arange(points.shape[0])
    between = per_wall[order[1], cols] - per_wall[order[0], cols]
    within = np.array(inside_margin)[order[0], cols]
    return np.minimum(between, within)


def points_off_the_medial_surfaces(seed: int):
    """(environment, random points near its walls, each off the kinks of the SDF by at least 0.1 mm)."""
    walls = make_walls()
    points = random_points(np.random.default_rng(seed), walls, n_per_kind=10)
    return Environment(walls), points[medial_margin(walls, points) > 1e-4]


def test_gradient_matches_central_differences():
    env, points = points_off_the_medial_surfaces(7)
    assert len(points) > 100
    h = 1e-6
    fd = np.zeros_like(points)
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        fd[:, k] = (env.signed_distance(points + step) - env.signed_distance(points - step)) / (2 * h)
    np.testing.assert_allclose(env.normal(points), fd, rtol=0.0, atol=1e-6)


def test_contact_frame_derivatives_match_central_differences():
    """Beside faces (zero), beside edges and corners (the frame turns), above tops (a tilted frame)."""
    env, points = points_off_the_medial_surfaces(11)
    _, gradient, derivative = env.distance_derivatives(points)
    frames = frame_derivatives(gradient, derivative)
    h = 1e-7
    for value, turn in zip(frames[0::2], frames[1::2]):
        np.testing.assert_allclose(np.sum(value * value, axis=1), 1.0, rtol=0, atol=1e-12)
    for i, (value, turn) in enumerate(zip(frames[0::2], frames[1::2])):
        np.testing.assert_allclose(value, env.contact_frames(points)[1 + i], rtol=0.0, atol=1e-15)
        fd = np.stack([(env.contact_frames(points + h * axis)[1 + i] - env.contact_frames(points - h * axis)[1 + i])
                       / (2 * h) for axis in np.eye(3)], -1)
        # The horizontal surfaces' tangent switches where the normal turns vertical: off those points.
        kept = np.abs(gradient[:, 2]) < 0.999
        np.testing.assert_allclose(turn[kept], fd[kept], rtol=0.0, atol=1e-5)
    turning = np.abs(frames[1]).max(axis=(1, 2)) > 0.1
    assert 20 < turning.sum() < len(points) - 20  # both kinds of points were tried
    none = frame_derivatives(np.zeros((4, 3)), np.zeros((4, 3, 3)))
    assert not any(np.any(f) for f in none)


def test_distance_derivatives_match_the_sdf_and_central_differences_of_its_gradient():
    env, points = points_off_the_medial_surfaces(12)
    distance, gradient, derivative = env.distance_derivatives(points)
    reference_distance, reference_gradient = env.signed_distance_and_normal(points)
    np.testing.assert_allclose(distance, reference_distance, rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(gradient, reference_gradient, rtol=0.0, atol=1e-15)
    h = 1e-7
    fd = np.stack([(env.normal(points + h * axis) - env.normal(points - h * axis)) / (2 * h) for axis in np.eye(3)], -1)
    np.testing.assert_allclose(derivative, fd, rtol=0.0, atol=1e-5)
    assert np.abs(derivative).max() > 0.1  # some points lie beside an edge or corner
    none = Environment([]).distance_derivatives(points[:3])
    assert np.all(np.isinf(none[0])) and not np.any(none[1]) and not np.any(none[2])


# ---------------------------------------------------------------------------------------------- 3
@pytest.fixture
def single_wall():
    # Centre (1, 0), yaw 90 deg, faces at x = 0.95 and x = 1.05, y in [-1, 1], z in [0, 2].
    return Environment([BoxFootprint.from_segment((1.0, -1.0), (1.0, 1.0), 0.1, 2.0)])


def test_footprint_by_hand():
    fp = BoxFootprint.from_segment((1.0, -1.0), (1.0, 1.0), 0.1, 2.0)
    assert fp.center_xy == pytest.approx((1.0, 0.0))
    assert fp.yaw == pytest.approx(np.pi / 2)
    assert fp.half_extents == pytest.approx((1.0, 0.05, 1.0))
    np.testing.assert_allclose(fp.pose().translation(), [1.0, 0.0, 1.0], atol=1e-15)


def test_hand_solved_beside_face(single_wall):
    p = np.array([0.0, 0.0, 1.0])
    assert single_wall.signed_distance(p) == pytest.approx(0.95, abs=1e-12)
    np.testing.assert_allclose(single_wall.normal(p), [-1.0, 0.0, 0.0], atol=1e-12)
    d, e_n, e_t = single_wall.contact_frame(p)
    assert d == pytest.approx(0.95, abs=1e-12)
    np.testing.assert_allclose(e_n, [-1.0, 0.0, 0.0], atol=1e-12)
    # e_t = e_n x e_z = (-1, 0, 0) x (0, 0, 1) = (0*1 - 0*0, 0*0 - (-1)*1, 0) = (0, 1, 0)
    np.testing.assert_allclose(e_t, [0.0, 1.0, 0.0], atol=1e-12)

    # Other side of the wall: D = 2 - 1.05 = 0.95, normal +x, tangent (1,0,0) x e_z = (0,-1,0).
    d, e_n, e_t = single_wall.contact_frame([2.0, 0.5, 0.3])
    assert d == pytest.approx(0.95, abs=1e-12)
    np.testing.assert_allclose(e_n, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(e_t, [0.0, -1.0, 0.0], atol=1e-12)

    # Inside, 0.02 from the -x face (x = 0.97): D = -0.02, normal still -x.
    assert single_wall.signed_distance([0.97, 0.3, 1.5]) == pytest.approx(-0.02, abs=1e-12)
    np.testing.assert_allclose(single_wall.normal([0.97, 0.3, 1.5]), [-1.0, 0.0, 0.0], atol=1e-12)

    # Beyond the wall's end (y > 1) and beside it: nearest point is the vertical edge (0.95, 1, z).
    p = np.array([0.0, 2.0, 1.0])
    expected_dir = np.array([-0.95, 1.0, 0.0]) / np.hypot(0.95, 1.0)
    assert single_wall.signed_distance(p) == pytest.approx(np.hypot(0.95, 1.0), abs=1e-12)
    np.testing.assert_allclose(single_wall.normal(p), expected_dir, atol=1e-12)
    _, e_n, e_t = single_wall.contact_frame(p)
    np.testing.assert_allclose(e_n, expected_dir, atol=1e-12)
    np.testing.assert_allclose(e_t, np.cross(expected_dir, [0.0, 0.0, 1.0]), atol=1e-12)


def test_hand_solved_above_wall(single_wall):
    # Directly above the top face (z = 2): D is the height above it, gradient +z. A horizontal surface:
    # e_n = e_z, e_t = e_z x e_x = e_y, e_b = e_t x e_n = e_x.
    p = np.array([1.01, 0.2, 2.3])
    assert single_wall.signed_distance(p) == pytest.approx(0.3, abs=1e-12)
    np.testing.assert_allclose(single_wall.normal(p), [0.0, 0.0, 1.0], atol=1e-12)
    d, e_n, e_t, e_b = single_wall.contact_frames(p)
    assert d == pytest.approx(0.3, abs=1e-12)
    np.testing.assert_allclose([e_n, e_t, e_b], [[0, 0, 1], [0, 1, 0], [1, 0, 0]], atol=1e-12)

    # Above and beside the top edge (x < 0.95, z > 2): nearest point is the edge (0.95, y, 2).
    # D = hypot(0.3, 0.4) = 0.5; gradient (-0.3, 0, 0.4)/0.5 is the normal; the tangent along the edge
    # is g x e_z normalised = (0, 1, 0); e_b = e_t x e_n = (0.8, 0, 0.6), e_z's part across the edge.
    p = np.array([0.65, 0.2, 2.4])
    assert single_wall.signed_distance(p) == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(single_wall.normal(p), [-0.6, 0.0, 0.8], atol=1e-12)
    d, e_n, e_t, e_b = single_wall.contact_frames(p)
    assert d == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose([e_n, e_t, e_b], [[-0.6, 0, 0.8], [0, 1, 0], [0.8, 0, 0.6]], atol=1e-12)


def test_contact_frame_properties():
    env = Environment(make_walls())
    rng = np.random.default_rng(3)
    pts = rng.uniform([-3, -2, 0.0], [4, 4, 0.7], size=(100, 3))  # below every wall top
    d, e_n, e_t = env.contact_frame(pts)
    np.testing.assert_array_equal(d, env.signed_distance(pts))
    ok = ~np.isnan(e_n[:, 0])
    assert ok.all()
    np.testing.assert_allclose(e_n[:, 2], 0.0, atol=0.0)
    np.testing.assert_allclose(np.linalg.norm(e_n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(e_t, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(e_n * e_t, axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(e_t, np.cross(e_n, [0.0, 0.0, 1.0]), atol=1e-15)


# ---------------------------------------------------------------------------------------------- 4
def test_vectorised_matches_single_point_and_shapes():
    env = Environment(make_walls())
    rng = np.random.default_rng(11)
    pts = random_points(rng, env.walls, n_per_kind=2)
    n = len(pts)

    d = env.signed_distance(pts)
    g = env.normal(pts)
    fd, fn, ft = env.contact_frame(pts)
    assert d.shape == (n,) and g.shape == (n, 3)
    assert fd.shape == (n,) and fn.shape == (n, 3) and ft.shape == (n, 3)

    # "Identical" up to one rounding: numpy's matmul (BLAS) may take a different kernel for a (1, 3)
    # than for an (n, 3) operand, which changes the last bit of the rotated coordinates. Anything
    # beyond ~1e-15 would be a real discrepancy (e.g. a different nearest wall or face).
    tol = dict(rtol=0.0, atol=1e-14)
    for i, p in enumerate(pts):
        di, gi = env.signed_distance(p), env.normal(p)
        ci = env.contact_frame(p)
        assert np.shape(di) == () and np.shape(gi) == (3,)
        assert np.shape(ci[0]) == () and ci[1].shape == (3,) and ci[2].shape == (3,)
        np.testing.assert_allclose(di, d[i], **tol)
        np.testing.assert_allclose(gi, g[i], **tol)
        np.testing.assert_allclose(ci[0], fd[i], **tol)
        np.testing.assert_allclose(ci[1], fn[i], **tol)
        np.testing.assert_allclose(ci[2], ft[i], **tol)

    # A list input behaves like an array; a (1, 3) array stays "many".
    np.testing.assert_allclose(env.signed_distance(list(pts[0])), d[0], **tol)
    assert env.signed_distance(pts[:1]).shape == (1,)
    assert env.normal(pts[:1]).shape == (1, 3)


# ---------------------------------------------------------------------------------------------- 5
def test_no_walls():
    env = Environment([])
    p = np.array([0.3, -0.2, 0.5])
    assert env.signed_distance(p) == np.inf
    assert np.all(np.isnan(env.normal(p)))
    d, e_n, e_t = env.contact_frame(p)
    assert d == np.inf and np.all(np.isnan(e_n)) and np.all(np.isnan(e_t))

    pts = np.zeros((4, 3))
    assert np.all(env.signed_distance(pts) == np.inf) and env.signed_distance(pts).shape == (4,)
    assert np.all(np.isnan(env.normal(pts))) and env.normal(pts).shape == (4, 3)


# ---------------------------------------------------------------------------------------------- 6
def test_from_segment_rejects_degenerate_segment():
    with pytest.raises(ValueError):
        BoxFootprint.from_segment((1.0, 2.0), (1.0, 2.0), 0.1, 1.0)
    with pytest.raises(ValueError):
        BoxFootprint.from_segment(np.zeros(2), np.zeros(2), 0.1, 1.0)


def test_from_segment_rejects_sizes_drake_cannot_build():
    # Drake's Box aborts the process on a zero/negative/non-finite size; from_segment must raise first.
    for thickness, height in [(0.0, 1.0), (-0.1, 1.0), (0.1, 0.0), (0.1, -1.0), (np.nan, 1.0),
                              (0.1, np.inf)]:
        with pytest.raises(ValueError):
            BoxFootprint.from_segment((0.0, 0.0), (1.0, 0.0), thickness, height)
    with pytest.raises(ValueError):
        BoxFootprint.from_segment((0.0, 0.0), (np.nan, 0.0), 0.1, 1.0)
    with pytest.raises(ValueError):
        BoxFootprint.from_segment((0.0, 0.0), (np.inf, 0.0), 0.1, 1.0)


# --- the Scene and what is derived from it --------------------------------------------------------

def _scene() -> Scene:
    walls = tuple(SceneBox(f"wall_{i}", wall) for i, wall in enumerate(make_walls()))
    box = SceneBox("box", BoxFootprint((0.5, 1.0), 0.3, (0.2, 0.3, 0.4)), appear_time=1.5)
    return Scene(walls=walls, obstacles=(box,))


def test_scene_gives_each_consumer_its_view_of_the_same_boxes():
    scene = _scene()
    assert scene.environment is scene.environment  # one SDF per scene, shared by every MPC
    assert scene.environment.walls == make_walls() == scene.wall_footprints()
    assert scene.timed_obstacles() == [("box", scene.obstacles[0].footprint, 1.5)]
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.001)
    geometry = scene.register(plant)
    plant.Finalize()
    assert set(geometry.ids) == {"wall_0", "wall_1", "wall_2", "box"}
    assert {geometry.names[collision] for collision, _ in geometry.ids.values()} == set(geometry.ids)
    inspector = scene_graph.model_inspector()
    for element in (*scene.walls, *scene.obstacles):
        collision, visual = geometry.ids[element.name]
        assert inspector.GetPoseInFrame(collision).IsExactlyEqualTo(element.footprint.pose())
        assert inspector.GetName(visual).endswith(element.name + "_visual")
        np.testing.assert_array_equal(inspector.GetShape(collision).size(), 2.0 * np.asarray(element.footprint.half_extents))
