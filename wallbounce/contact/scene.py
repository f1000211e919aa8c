"""The world's geometry, built once per diagram: every shape the robot may push on or must go round.

A `Scene` is the one description of the world that all consumers derive theirs from, so that they
cannot disagree:
 - the MultibodyPlant's collision and visual geometry (`Scene.register`: walls, obstacles, the floor),
 - the controllers' signed distance field `D(p)` (`Scene.environment`: the walls as the contact
   surfaces, since the hands push on walls and never on obstacles, and the obstacles with their
   appear times, which the body and the hands are kept clear of from then on; a SceneGraph of their
   shapes that the environment owns, queried by both MPCs and the compiled linearisation;
   `Scene.drive_environment` for the ball drive alone: every shape an obstacle, no contact surface),
 - the reference planner's footprints (`Scene.wall_footprints`, `Scene.timed_obstacles`).
It depends on no plant: on the robot the controllers take it without a MultibodyPlant of the world.

Each element is a `SceneBox` (a name, a box standing on the floor (`BoxFootprint`) and the time it
appears) or a `SceneShape` (a name, any convex Drake shape at any pose (`ContactShape`) and its
appear time). Every consumer reads an element's Drake `shape()` and `pose()`, or its `wall()` (what
the Environment is built from); the planner reads its `footprint` (for a SceneShape, the box of
its horizontal extent).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pydrake.geometry import Box, GeometryId, Rgba, Shape
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant

from wallbounce.contact.geometry import BoxFootprint, ContactShape, Environment

WALL_COLOR = Rgba(0.75, 0.72, 0.68, 1.0)
OBSTACLE_COLOR = Rgba(0.85, 0.25, 0.2, 1.0)
# Rubber hand and ball on painted walls.
ENVIRONMENT_FRICTION = CoulombFriction(static_friction=0.8, dynamic_friction=0.7)


@dataclasses.dataclass(frozen=True)
class SceneBox:
    """A named box standing on the floor, present from `appear_time` (s; 0: from the start)."""

    name: str
    footprint: BoxFootprint
    appear_time: float = 0.0

    def shape(self) -> Shape:
        """The Drake shape of the box (full extents, m)."""
        return Box(*(2.0 * np.asarray(self.footprint.half_extents)))

    def pose(self) -> RigidTransform:
        """X_WG: the shape's frame in world (BoxFootprint.pose)."""
        return self.footprint.pose()

    def wall(self) -> BoxFootprint:
        """What the Environment is built from: the footprint."""
        return self.footprint


@dataclasses.dataclass(frozen=True)
class SceneShape:
    """A named convex shape at any pose (a tilted wall, a table top, a pillar, a ball, a convex mesh),
    present from `appear_time` (s)."""

    name: str
    contact_shape: ContactShape
    appear_time: float = 0.0

    def shape(self) -> Shape:
        """The Drake shape (ContactShape.shape)."""
        return self.contact_shape.shape()

    def pose(self) -> RigidTransform:
        """X_WG: the shape's frame in world."""
        return self.contact_shape.pose()

    def wall(self) -> ContactShape:
        """What the Environment is built from: the shape."""
        return self.contact_shape

    @functools.cached_property
    def footprint(self) -> BoxFootprint:
        """For the planner: the box, yaw 0, standing on the floor, that holds the shape's horizontal
        extent (its axis-aligned bounding box in world, from the shape's corners or its radius)."""
        low, high = horizontal_extent(self.contact_shape)
        centre, half = 0.5 * (low + high), 0.5 * (high - low)
        top = max(float(high[2]), 1e-3)
        return BoxFootprint((float(centre[0]), float(centre[1])), 0.0, (float(half[0]), float(half[1]), 0.5 * top))


def horizontal_extent(shape: ContactShape) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (3,) of a ContactShape's axis-aligned bounding box in world, m (a convex mesh's from
    its hull's vertices, a box's from its corners, the round shapes' from their axis and radius)."""
    X = shape.pose()
    if shape.kind == "convex":
        hull = shape.shape().GetConvexHull()
        points = np.array([X.multiply(hull.vertex(v)) for v in range(hull.num_vertices())])
        return points.min(axis=0), points.max(axis=0)
    if shape.kind == "box":
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * 0.5 * np.asarray(
            shape.size)
        points = np.array([X.multiply(c) for c in corners])
        return points.min(axis=0), points.max(axis=0)
    # Round shapes about the axis a (the shape's z): |a_i| L + r, a cylinder's discs r sqrt(1 - a_i^2).
    radius = shape.size[0]
    half = 0.5 * shape.size[1] if shape.kind in ("cylinder", "capsule") else 0.0
    axis = np.abs(X.rotation().matrix()[:, 2])
    disc = np.sqrt(np.maximum(1.0 - axis * axis, 0.0)) if shape.kind == "cylinder" else 1.0
    extent = axis * half + radius * disc
    return X.translation() - extent, X.translation() + extent


@dataclasses.dataclass(frozen=True)
class SceneGeometry:
    """The GeometryIds `Scene.register` gave: (collision, visual) per element name, and the name of
    each collision geometry (to name contacts)."""

    ids: dict[str, tuple[GeometryId, GeometryId]]
    names: dict[GeometryId, str]


@dataclasses.dataclass(frozen=True)
class Scene:
    """The walls (always present; the hands may push on them) and the obstacles (shapes that may appear
    later; the robot goes round them), world frame, metres."""

    walls: tuple[SceneBox | SceneShape, ...] = ()
    obstacles: tuple[SceneBox | SceneShape, ...] = ()

    @functools.cached_property
    def environment(self) -> Environment:
        """The controllers' distance field: the walls as contact surfaces, the obstacles from their
        appear times (one object per scene: every MPC of a diagram shares it)."""
        return Environment([w.wall() for w in self.walls], [(o.wall(), o.appear_time) for o in self.obstacles])

    @functools.cached_property
    def drive_environment(self) -> Environment:
        """The distance field of MPCs without arm contacts (the ball drive alone): no contact surface,
        the walls and the obstacles all shapes to keep the body and the hands clear of, each from its
        appear time."""
        return Environment([], [(e.wall(), e.appear_time) for e in (*self.walls, *self.obstacles)])

    def wall_footprints(self) -> list[BoxFootprint]:
        """The walls' footprints, for the planner (always avoided)."""
        return [w.footprint for w in self.walls]

    def timed_obstacles(self) -> list[tuple[str, BoxFootprint, float]]:
        """(name, footprint, appear time (s)) of each obstacle, for the planner."""
        return [(o.name, o.footprint, o.appear_time) for o in self.obstacles]

    def register(self, plant: MultibodyPlant) -> SceneGeometry:
        """Welds every wall and obstacle to the plant's world body with collision and illustration
        geometry (ENVIRONMENT_FRICTION), and adds a visual floor; before Finalize."""
        ids, names = {}, {}
        for elements, color in ((self.walls, WALL_COLOR), (self.obstacles, OBSTACLE_COLOR)):
            for element in elements:
                ids[element.name] = register_shape(plant, element.name, element.shape(), element.pose(), color)
                names[ids[element.name][0]] = element.name
        register_floor(plant)
        return SceneGeometry(ids, names)


def register_shape(plant: MultibodyPlant, name: str, shape: Shape, X_WG: RigidTransform, color: Rgba,
                   friction: CoulombFriction = ENVIRONMENT_FRICTION) -> tuple[GeometryId, GeometryId]:
    """Welds a shape to the world with collision and illustration geometry; returns their GeometryIds."""
    world = plant.world_body()
    collision = plant.RegisterCollisionGeometry(world, X_WG, shape, name, friction)
    visual = plant.RegisterVisualGeometry(world, X_WG, shape, name + "_visual", color.rgba)
    return collision, visual


def register_floor(plant: MultibodyPlant) -> None:
    """A thin visual floor only: the ball's height is a joint constraint, not a contact (see robot.py)."""
    plant.RegisterVisualGeometry(
        plant.world_body(), RigidTransform([0.0, 0.0, -0.005]), Box(20.0, 20.0, 0.01), "floor_visual",
        np.array([0.55, 0.6, 0.55, 1.0]))
