"""An SDFormat or URDF world file's fixed collision geometry, as the Scene's shapes.

`read_world_file` parses the file with Drake's `Parser` into a MultibodyPlant and SceneGraph of its
own (used only here, then dropped) and takes every proximity (collision) geometry of the parsed
models, at its pose in world, as a `SceneShape`: a Box, Sphere, Cylinder or Capsule as the
closed-form primitive of that kind (`ContactShape`), a Convex or a convex Mesh as a convex mesh on
the SceneGraph query path. A Mesh must be convex (its volume its hull's, to 1e-9): Drake's point
distance to a Mesh is to the mesh itself, which `Environment`'s convex field would not give for a
concave one (declare such a mesh convex, `<drake:declare_convex/>`, to take its hull). The consumers
then read these shapes from the one `contact.scene.Scene` like any scenario surface: the simulated
plant registers them again, and the controllers' `Environment` builds its own SceneGraph of them (it
needs no plant).

Every geometry must be fixed in world: on the world body or on a body welded to it (a static model,
or a link with a fixed joint to the world). A free or jointed body, any other shape (HalfSpace,
Ellipsoid, ...), a concave Mesh, an in-memory mesh, a non-uniformly scaled mesh or a file Drake
cannot parse raises `WorldFileError`, whose message names the geometry and the reason. Visual
geometry is not read: the drawing shows the collision shapes, as it does for every surface.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, CalcVolume, Capsule, Convex, Cylinder, Mesh, Role, Sphere
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from wallbounce.contact.geometry import ContactShape
from wallbounce.contact.scene import SceneShape

WORLD_FILE_SUFFIXES = (".sdf", ".urdf")
# A SceneShape's name: the geometry's scoped Drake name (model::link::collision), other characters as _.
_NAME_CHARACTERS = re.compile(r"[^A-Za-z0-9_.:-]")


class WorldFileError(ValueError):
    """A world file that cannot be used; the message says why."""


def read_world_file(path: str | Path) -> tuple[SceneShape, ...]:
    """The collision geometries of the world file at `path` (.sdf or .urdf; relative URIs inside it are
    the file's), each as a SceneShape present from the start, named `model::link::geometry` (on the
    world link itself `world::geometry`), the models' bodies' in the order Drake registered them, then
    the world link's. Raises WorldFileError (see the module doc)."""
    path = Path(path)
    if path.suffix.lower() not in WORLD_FILE_SUFFIXES:
        raise WorldFileError(f"a world file is SDFormat (.sdf) or URDF (.urdf), got '{path.name}'")
    if not path.is_file():
        raise WorldFileError(f"no such file: {path}")
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    try:
        models = Parser(plant).AddModels(str(path))
        plant.Finalize()
    except RuntimeError as error:  # Drake's parse and Finalize errors
        raise WorldFileError(f"Drake cannot parse it: {error}") from None
    inspector = scene_graph.model_inspector()
    context = plant.CreateDefaultContext()
    shapes = []
    for model in models:
        for body_index in plant.GetBodyIndices(model):
            body = plant.get_body(body_index)
            geometries = plant.GetCollisionGeometriesForBody(body)
            if geometries and not plant.IsAnchored(body):
                raise WorldFileError(
                    f"body '{body.name()}' of model '{plant.GetModelInstanceName(model)}' has collision "
                    "geometry but is not welded to the world (a free or jointed body; make the model "
                    "static or weld the link to the world)")
            X_WB = plant.EvalBodyPoseInWorld(context, body)
            for geometry in geometries:
                model_name = plant.GetModelInstanceName(model)
                # Drake scopes a parsed geometry's name by its model's: model::geometry.
                geometry_name = inspector.GetName(geometry).removeprefix(model_name + "::")
                name = _NAME_CHARACTERS.sub("_", f"{model_name}::{body.name()}::{geometry_name}")
                X_WG = X_WB @ inspector.GetPoseInFrame(geometry)
                shapes.append(SceneShape(name, _contact_shape(inspector.GetShape(geometry), X_WG, name)))
    # The world body's own geometry (registered on the world frame) belongs to no model's bodies above.
    for geometry in inspector.GetGeometries(inspector.world_frame_id(), Role.kProximity):
        name = _NAME_CHARACTERS.sub("_", f"world::{inspector.GetName(geometry)}")
        shapes.append(SceneShape(name, _contact_shape(inspector.GetShape(geometry),
                                                      inspector.GetPoseInFrame(geometry), name)))
    return tuple(shapes)


def _contact_shape(shape, X_WG, name: str) -> ContactShape:
    """The ContactShape of one Drake shape at X_WG; WorldFileError for a shape it cannot take."""
    try:
        return _primitive_or_mesh(shape, X_WG, name)
    except ValueError as error:  # ContactShape's own checks (a mirrored mesh's negative scale)
        if isinstance(error, WorldFileError):
            raise
        raise WorldFileError(f"geometry '{name}': {error}") from None


def _primitive_or_mesh(shape, X_WG, name: str) -> ContactShape:
    if isinstance(shape, Box):
        return ContactShape.at("box", (shape.width(), shape.depth(), shape.height()), X_WG)
    if isinstance(shape, Sphere):
        return ContactShape.at("sphere", (shape.radius(),), X_WG)
    if isinstance(shape, Cylinder):
        return ContactShape.at("cylinder", (shape.radius(), shape.length()), X_WG)
    if isinstance(shape, Capsule):
        return ContactShape.at("capsule", (shape.radius(), shape.length()), X_WG)
    if isinstance(shape, (Convex, Mesh)):
        source = shape.source()
        if not source.is_path():
            raise WorldFileError(f"geometry '{name}': an in-memory mesh cannot be taken, only a mesh file")
        scale = np.asarray(shape.scale3())
        if not np.allclose(scale, scale[0], rtol=0.0, atol=1e-12 * abs(scale[0])):
            raise WorldFileError(f"geometry '{name}': a mesh's scale must be uniform, got {scale.tolist()}")
        if isinstance(shape, Mesh):
            _check_convex(shape, Convex(source.path(), float(scale[0])), name)
        return ContactShape.at("convex", (float(scale[0]),), X_WG, str(source.path()))
    raise WorldFileError(f"geometry '{name}': a {type(shape).__name__} cannot be a surface (only Box, Sphere, "
                         "Cylinder, Capsule, Convex and Mesh)")


def _check_convex(mesh: Mesh, hull: Convex, name: str) -> None:
    """WorldFileError unless the mesh is its hull: a closed mesh is convex when their volumes agree."""
    try:
        volume, hull_volume = CalcVolume(mesh), CalcVolume(hull)
    except RuntimeError as error:  # an open or degenerate mesh
        raise WorldFileError(f"geometry '{name}': its mesh's volume cannot be computed: {error}") from None
    if not abs(volume - hull_volume) <= 1e-9 * hull_volume:
        raise WorldFileError(
            f"geometry '{name}': a Mesh that is not convex (volume {volume:.6g} m^3, its hull's {hull_volume:.6g}); "
            "declare it convex (<drake:declare_convex/>) to take its hull")
