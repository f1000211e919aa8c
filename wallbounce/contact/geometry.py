"""The geometry of the world the robot pushes against, as Drake shapes, and its distance field from SceneGraph.

`ContactShape` is one convex Drake shape at any pose in world: a box (a wall standing on the floor, a
tilted wall, a table top), a sphere, a cylinder (a pillar), a capsule or a convex mesh. `Environment`
is the controllers' model of the world made of such shapes: a standalone SceneGraph it owns (on the
robot the controller has no plant), whose signed-distance queries
(`QueryObject.ComputeSignedDistanceToPoint`) give `D(p)`, its gradient (the outward surface normal,
paper eq. 8) and the nearest shape; with the shape's kind and size, `compiled_geometry` gives the
gradient's turn, and `frame_from_gradient` the contact frame at any angle (eq. 9 generalised). Both
the soft (contact-implicit) and the hard (hybrid) contact models read it; `contact.scene.Scene`
builds it, with the plant's geometry of the same shapes.

A wall standing on the floor is a `BoxFootprint`: its centre line runs from `start` to `end` in the
plane (any orientation), it has a `thickness` across that line and a `height` above the floor. All
units are metres, all coordinates world frame (z up, floor at z = 0).
"""

from __future__ import annotations

import dataclasses
import math
import operator

import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    Convex,
    Cylinder,
    GeometryInstance,
    ProximityProperties,
    SceneGraph,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix

from wallbounce.contact import compiled_geometry

E_Z = np.array([0.0, 0.0, 1.0])
E_X = np.array([1.0, 0.0, 0.0])
SHAPE_KINDS = ("box", "sphere", "cylinder", "capsule", "convex")
_BY_DISTANCE = operator.attrgetter("distance")


@dataclasses.dataclass(frozen=True)
class BoxFootprint:
    """A box standing on the floor: centre (x, y), yaw (rad), half extents (hx, hy, hz) with hz = height/2."""

    center_xy: tuple[float, float]
    yaw: float
    half_extents: tuple[float, float, float]

    @staticmethod
    def from_segment(start, end, thickness: float, height: float) -> "BoxFootprint":
        start, end = np.asarray(start, float), np.asarray(end, float)
        delta = end - start
        length = float(np.hypot(*delta))
        if not length > 0.0:  # also rejects NaN
            raise ValueError("a wall needs start != end")
        # Drake's Box aborts the whole process (not a Python exception) on a zero, negative or
        # non-finite size, so reject such walls here, where it is catchable.
        if not (np.isfinite(length) and np.isfinite(thickness) and np.isfinite(height)
                and thickness > 0.0 and height > 0.0):
            raise ValueError("a wall needs finite start/end and positive thickness and height")
        center = 0.5 * (start + end)
        return BoxFootprint(
            center_xy=(float(center[0]), float(center[1])),
            yaw=float(np.arctan2(delta[1], delta[0])),
            half_extents=(0.5 * length, 0.5 * thickness, 0.5 * height),
        )

    def corners(self, grow: float = 0.0) -> np.ndarray:
        """The footprint's corners grown by `grow` along both of its axes, (4, 2), world."""
        hx, hy = self.half_extents[0] + grow, self.half_extents[1] + grow
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.array(self.center_xy)

    def pose(self) -> RigidTransform:
        """X_WB: box frame at the box centre, x along the wall."""
        return RigidTransform(
            RotationMatrix.MakeZRotation(self.yaw),
            [self.center_xy[0], self.center_xy[1], self.half_extents[2]],
        )




@dataclasses.dataclass(frozen=True)
class ContactShape:
    """One convex shape at a pose in world, as a Drake shape.

    kind: one of SHAPE_KINDS. size (m): a box's full extents (x, y, z); a sphere's (radius,); a
    cylinder's or capsule's (radius, length), its axis the shape frame's z; a convex mesh's (scale,).
    translation (3,) m and rotation (9,) row-major: X_WG, the shape's frame in world. mesh: a convex
    mesh's file (OBJ; Drake takes its convex hull).
    """

    kind: str
    size: tuple[float, ...]
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    mesh: str = ""

    def __post_init__(self):
        # Drake aborts the whole process (not a Python exception) on a zero, negative or non-finite
        # size, so reject such shapes here, where it is catchable.
        sizes = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2, "convex": 1}
        if self.kind not in sizes:
            raise ValueError(f"a shape's kind is one of {', '.join(SHAPE_KINDS)}, got '{self.kind}'")
        if len(self.size) != sizes[self.kind] or not all(math.isfinite(s) and s > 0.0 for s in self.size):
            raise ValueError(f"a {self.kind} needs {sizes[self.kind]} finite positive sizes, got {list(self.size)}")
        if self.kind == "convex" and not self.mesh:
            raise ValueError("a convex shape needs its mesh file")

    @staticmethod
    def at(kind: str, size, X_WG: RigidTransform, mesh: str = "") -> "ContactShape":
        """The shape of `kind` and `size` at the pose X_WG."""
        return ContactShape(kind, tuple(float(s) for s in size), tuple(float(t) for t in X_WG.translation()),
                            tuple(float(r) for r in X_WG.rotation().matrix().ravel()), mesh)

    @staticmethod
    def from_footprint(footprint: BoxFootprint) -> "ContactShape":
        """The box of a footprint (a wall standing on the floor) at its pose."""
        return ContactShape.at("box", 2.0 * np.asarray(footprint.half_extents), footprint.pose())

    def pose(self) -> RigidTransform:
        """X_WG: the shape's frame in world."""
        return RigidTransform(RotationMatrix(np.reshape(self.rotation, (3, 3))), np.asarray(self.translation))

    def shape(self) -> Shape:
        """The Drake shape (in its own frame G)."""
        s = self.size
        if self.kind == "box":
            return Box(*s)
        if self.kind == "sphere":
            return Sphere(s[0])
        if self.kind == "cylinder":
            return Cylinder(s[0], s[1])
        if self.kind == "capsule":
            return Capsule(s[0], s[1])
        return Convex(self.mesh, s[0])


def as_shape(wall: "BoxFootprint | ContactShape") -> ContactShape:
    """A wall given as a footprint or a shape, as a ContactShape."""
    return wall if isinstance(wall, ContactShape) else ContactShape.from_footprint(wall)


class Environment:
    """Signed distance `D(p)`, normal `∇D(p)` and contact frame (paper eq. 8-9) of a set of convex
    shapes, from signed-distance queries on a SceneGraph of them that this object owns.

    `walls`: the contact surfaces as given (BoxFootprint or ContactShape; the hands push on them,
    always present); `obstacles`: (shape as given, appear time (s)) pairs, shapes the robot is kept
    clear of but never pushes on, each present from its appear time on (a controller does not know of
    one before it appears). `shapes`: the walls', then the obstacles' shapes, as ContactShapes;
    `appear_times` (m,) s (0 for a wall) and `surface` (m,) bool their roles. A query sees the shapes
    its `select` names (compiled_geometry.SURFACES, the default: the walls; PRESENT: every shape
    present at `time`, s; PRESENT_OBSTACLES: the obstacles present then). `D` is the minimum over
    those shapes of SceneGraph's signed distance (negative inside); its gradient is that shape's
    `grad_W`; the gradient's derivative comes from the shape's kind and size (`compiled_geometry`).
    With no shapes seen `D` is +inf and the normal undefined (NaN), which every caller must treat as
    "no contact possible". The functions accept one point (3,) or many (n, 3) and return matching shapes;
    those that say so accept complex points (the complex step): the query is made at the real part
    and extended to first order, D(p + i h) = D(p) + i ∇D h and ∇D(p + i h) = ∇D(p) + i (d∇D/dp) h,
    which is what a complex step of an analytic field gives.
    Pickled as its walls and obstacles (the SceneGraph is built again).
    """

    def __init__(self, walls, obstacles=()):
        self.walls = list(walls)
        self.obstacles = [(shape, float(appear_time)) for shape, appear_time in obstacles]
        if not all(math.isfinite(t) and t >= 0.0 for _, t in self.obstacles):
            raise ValueError(f"an obstacle's appear time is finite and >= 0 s, got {[t for _, t in self.obstacles]}")
        self.shapes = [as_shape(w) for w in self.walls] + [as_shape(o) for o, _ in self.obstacles]
        self.appear_times = np.array([0.0] * len(self.walls) + [t for _, t in self.obstacles])
        self.surface = np.arange(len(self.shapes)) < len(self.walls)
        self._scene_graph = SceneGraph()
        source = self._scene_graph.RegisterSource("environment")
        self._index = {}
        for i, shape in enumerate(self.shapes):
            instance = GeometryInstance(shape.pose(), shape.shape(), f"shape_{i}")
            instance.set_proximity_properties(ProximityProperties())
            self._index[self._scene_graph.RegisterAnchoredGeometry(source, instance)] = i
        self._context = self._scene_graph.CreateDefaultContext()
        # Anchored geometry never moves: one QueryObject serves every query (it reads _context).
        self._query = self._scene_graph.get_query_output_port().Eval(self._context)
        self.shape_table, self.planes = shape_tables(self.shapes)
        cg = compiled_geometry
        self.shape_table[:, cg.APPEAR_TIME], self.shape_table[:, cg.SURFACE] = self.appear_times, self.surface
        # Every shape has a closed form (no convex mesh): `query` is compiled_geometry's, the SceneGraph's
        # query its reference (`scene_graph_query`).
        self.primitive = all(shape.kind != "convex" for shape in self.shapes)

    def __getstate__(self):
        return {"walls": self.walls, "obstacles": self.obstacles}

    def __setstate__(self, state):
        self.__init__(state["walls"], state["obstacles"])

    def selection(self, select: int = compiled_geometry.SURFACES, time: float = 0.0) -> np.ndarray:
        """Which shapes (m,) bool a query with `select` sees at `time` (s): compiled_geometry.selected."""
        if select == compiled_geometry.SURFACES:
            return self.surface.copy()
        present = self.appear_times <= time
        return present if select == compiled_geometry.PRESENT else present & ~self.surface

    def query(self, points_W, select: int = compiled_geometry.SURFACES,
              time: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D (n,) m, ∇D (n, 3), nearest shape's index (n,) int) at real points (n, 3): the signed
        distance and gradient of the nearest shape that `select` sees at `time` (s) (the first of
        equals); inf, zero and -1 with none. For a scene of primitives (`primitive`: boxes, spheres,
        cylinders, capsules) the closed forms of compiled_geometry.nearest_all, which give what
        `scene_graph_query` gives to rounding without its binding call a point (about 1.9 us each);
        with a convex mesh, `scene_graph_query`."""
        if not self.primitive:
            return self.scene_graph_query(points_W, select, time)
        points = np.ascontiguousarray(np.asarray(points_W, float).reshape(-1, 3))
        n = len(points)
        distance, gradient, index = np.empty(n), np.empty((n, 3)), np.empty(n, np.int64)
        compiled_geometry.nearest_all(points, self.shape_table, select, float(time), distance, gradient, index)
        return distance, gradient, index

    def scene_graph_query(self, points_W, select: int = compiled_geometry.SURFACES,
                          time: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`query` from the SceneGraph this object owns: the nearest of its `ComputeSignedDistanceToPoint`
        results among the shapes `select` sees at `time` (the first of equals). The reference for the
        compiled closed forms and the path for convex meshes; inf, zero and -1 with none."""
        points = np.asarray(points_W, float).reshape(-1, 3)
        n = len(points)
        seen = self.selection(select, time)
        if not seen.any():
            return np.full(n, np.inf), np.zeros((n, 3)), np.full(n, -1, np.int64)
        # One binding call a point, and every field read once: the bindings' overhead is the cost.
        compute = self._query.ComputeSignedDistanceToPoint
        if len(self.shapes) == 1:
            nearest = [compute(p)[0] for p in points]
            index = np.zeros(n, np.int64)
        elif seen.all():
            nearest = [min(compute(p), key=_BY_DISTANCE) for p in points]
            index = np.array([self._index[result.id_G] for result in nearest], np.int64)
        else:
            nearest = [min((r for r in compute(p) if seen[self._index[r.id_G]]), key=_BY_DISTANCE) for p in points]
            index = np.array([self._index[result.id_G] for result in nearest], np.int64)
        return (np.array([result.distance for result in nearest], float).reshape(n),
                np.array([result.grad_W for result in nearest], float).reshape(n, 3), index)

    def distance_derivatives(self, points_W, select: int = compiled_geometry.SURFACES,
                             time: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D (n,), ∇D (n, 3), d∇D / d point (n, 3, 3)) at real points (n, 3): `query` (of the shapes
        `select` sees at `time`) and compiled_geometry.gradient_derivatives; with no shapes D is inf
        and both derivatives zero."""
        points = np.ascontiguousarray(np.atleast_2d(np.asarray(points_W, float)))
        distance, gradient, index = self.query(points, select, time)
        derivative = np.empty((len(points), 3, 3))
        compiled_geometry.gradient_derivatives(points, distance, gradient, index, self.shape_table, self.planes,
                                               derivative)
        return distance, gradient, derivative

    def _field(self, points_W, select=compiled_geometry.SURFACES, time=0.0):
        """(D (n,), ∇D (n, 3)) at points (n, 3), real or complex (the first-order extension above), of
        the shapes `select` sees at `time`."""
        points = np.atleast_2d(np.asarray(points_W))
        if not np.iscomplexobj(points):
            distance, gradient, _ = self.query(points, select, time)
            return distance, gradient
        distance, gradient, derivative = self.distance_derivatives(points.real, select, time)
        step = points.imag
        return (distance + 1j * np.sum(gradient * step, axis=1),
                gradient + 1j * (derivative @ step[..., None])[..., 0])

    def signed_distance_and_normal(self, points_W) -> tuple[np.ndarray, np.ndarray]:
        """(D (n,), ∇D (n, 3)) for points (n, 3), the normal NaN where D is inf; complex safe."""
        distance, gradient = self._field(points_W)
        return distance, np.where(np.isinf(distance.real)[:, None], np.nan, gradient)

    def signed_distance(self, points_W, select: int = compiled_geometry.SURFACES,
                        time: float = 0.0) -> np.ndarray | float:
        """D(p) in metres of the shapes `select` sees at `time` (s) (default: the walls); shape () for
        one point, (n,) for many; complex safe."""
        distance, _ = self._field(points_W, select, time)
        return distance[0] if np.ndim(points_W) == 1 else distance

    def normal(self, points_W) -> np.ndarray:
        """∇D(p) (eq. 8), the unit outward normal of the nearest shape; (3,) or (n, 3); complex safe."""
        _, normal = self.signed_distance_and_normal(points_W)
        return normal[0] if np.ndim(points_W) == 1 else normal

    def contact_frame(self, points_W) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D, e_normal, e_tangent): `contact_frames` without e_b; complex safe."""
        distance, e_n, e_t, _ = self.contact_frames(points_W)
        return distance, e_n, e_t

    def contact_frames(self, points_W):
        """(D, e_n, e_t, e_b) at points (3,) or (n, 3): `frame_from_gradient` of ∇D, NaN with no
        shapes; complex safe."""
        distance, gradient = self.signed_distance_and_normal(points_W)
        e_n, e_t, e_b = frame_from_gradient(gradient)
        if np.ndim(points_W) == 1:
            return distance[0], e_n[0], e_t[0], e_b[0]
        return distance, e_n, e_t, e_b

    def sphere_frames(self, centres_W: np.ndarray, radius: float):
        """(gap (...,) m, e_n, e_t, e_b (..., 3)) of spheres of `radius` (m) centred at `centres_W`
        (..., 3), world: the distance from each sphere to the nearest shape (inf with none) and
        `contact_frames` at its centre, zero with no shapes, so that no force can arise. Complex safe."""
        centres_W = np.asarray(centres_W)
        shape = centres_W.shape[:-1]
        distance, *frame = self.contact_frames(centres_W.reshape(-1, 3))
        missing = np.isnan(frame[0].real)
        return (distance.reshape(shape) - radius,
                *(np.where(missing, 0.0, e).reshape(*shape, 3) for e in frame))

    def sphere_contact(self, centres_W: np.ndarray, radius: float):
        """(gap, e_n, e_t) of `sphere_frames`."""
        gap, e_n, e_t, _ = self.sphere_frames(centres_W, radius)
        return gap, e_n, e_t

    def sphere_frames_derivatives(self, centres_W: np.ndarray, radius: float):
        """(gap (...,) m, d gap / d centre (..., 3), e_n, de_n/dp, e_t, de_t/dp, e_b, de_b/dp) of
        `sphere_frames` at real centres (..., 3), the derivatives (..., 3, 3) [..., xyz, p], from one
        query a centre: all derivatives zero with no shapes (where the gap is inf); the frame turns
        with the centre where the surface curves (edges, cylinders, spheres)."""
        centres_W = np.asarray(centres_W, float)
        shape = centres_W.shape[:-1]
        distance, gradient, derivative = self.distance_derivatives(centres_W.reshape(-1, 3))
        frames = frame_derivatives(gradient, derivative)
        return (distance.reshape(shape) - radius, gradient.reshape(*shape, 3),
                *(f.reshape(*shape, *f.shape[1:]) for f in frames))


def shape_tables(shapes: list[ContactShape]) -> tuple[np.ndarray, np.ndarray]:
    """(table (m, compiled_geometry.TABLE_COLUMNS), planes (k, 4)): what compiled_geometry reads of each
    shape: kind, X_WG, radius and half length, a box's half extents; a polytope's (box, convex mesh) face planes in world,
    rows [unit outward normal (3), offset (m)], n . x <= offset inside."""
    cg = compiled_geometry
    table = np.zeros((len(shapes), cg.TABLE_COLUMNS))
    planes = []
    for i, shape in enumerate(shapes):
        X = shape.pose()
        R, p = X.rotation().matrix(), X.translation()
        row = table[i]
        row[cg.ROTATION:cg.ROTATION + 9], row[cg.TRANSLATION:cg.TRANSLATION + 3] = R.ravel(), p
        if shape.kind in ("box", "convex"):
            row[cg.KIND] = cg.BOX if shape.kind == "box" else cg.POLYTOPE
            if shape.kind == "box":
                row[cg.HALF_EXTENTS:cg.HALF_EXTENTS + 3] = 0.5 * np.asarray(shape.size)
            row[cg.FIRST_PLANE] = len(planes)
            if shape.kind == "box":
                local = [(sign * np.eye(3)[a], 0.5 * shape.size[a]) for a in range(3) for sign in (1.0, -1.0)]
            else:
                local = _hull_planes(shape.shape())
            for n_G, offset_G in local:
                n_W = R @ n_G
                planes.append([*n_W, n_W @ p + offset_G])
            row[cg.PLANE_COUNT] = len(planes) - row[cg.FIRST_PLANE]
        else:
            row[cg.KIND] = {"sphere": cg.SPHERE, "cylinder": cg.CYLINDER, "capsule": cg.CAPSULE}[shape.kind]
            row[cg.RADIUS] = shape.size[0]
            row[cg.HALF_LENGTH] = 0.5 * shape.size[1] if len(shape.size) > 1 else 0.0
    return table, np.ascontiguousarray(np.array(planes, float).reshape(-1, 4))


def _hull_planes(convex: Convex) -> list[tuple[np.ndarray, float]]:
    """The face planes (unit normal, offset) of a convex shape's hull in its own frame, coplanar faces once."""
    hull = convex.GetConvexHull()
    planes = []
    for f in range(hull.num_faces()):
        n = np.asarray(hull.face_normal(f))
        offset = float(n @ hull.vertex(hull.element(f).vertex(0)))
        if not any(np.allclose(n, m, atol=1e-9) and abs(offset - o) < 1e-9 for m, o in planes):
            planes.append((n, offset))
    return planes


def frame_from_gradient(gradient: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The contact frame (e_n, e_t, e_b), each (n, 3), of a surface at any angle from the field's unit
    gradient (n, 3): e_n = ∇D; e_t = ∇D x e_z normalised, horizontal (for a vertical wall the paper's
    eq. 9 tangent), or ∇D x e_x on a horizontal surface (a table top seen from above); e_b = e_t x e_n,
    e_z on a vertical wall and e_z's part in the surface's plane otherwise. NaN stays NaN; complex safe."""
    g = gradient
    horizontal = np.sqrt(g[:, 0].real ** 2 + g[:, 1].real ** 2)
    zero = 0.0 * g[:, 0]
    h = np.where((horizontal > compiled_geometry.HORIZONTAL)[:, None],
                 np.stack([g[:, 1], -g[:, 0], zero], -1), np.stack([zero, g[:, 2], -g[:, 1]], -1))
    with np.errstate(invalid="ignore"):  # no shapes: the NaN normal gives a NaN frame
        e_t = h / np.sqrt(np.sum(h * h, axis=1, keepdims=True))
    return g, e_t, np.cross(e_t, g)


def frame_derivatives(gradient: np.ndarray, derivative: np.ndarray):
    """(e_n, de_n, e_t, de_t, e_b, de_b) at real points from the field's gradient (n, 3) and its
    derivative (n, 3, 3): `frame_from_gradient` and its derivatives d/dp (n, 3, 3), by the compiled
    compiled_geometry.frame; all zero where the gradient is (no shapes)."""
    n = len(gradient)
    out = [np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3)),
           np.empty((n, 3, 3))]
    compiled_geometry.frames(np.ascontiguousarray(gradient, float), np.ascontiguousarray(derivative, float), *out)
    return tuple(out)
