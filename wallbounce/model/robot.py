"""The shmoobot model in a MultibodyPlant: where it is, how to add it, and how to find its parts.

The model file (`wallbounce/models/shmoobot.urdf`, package data) is the one source of truth for masses,
inertias, link lengths and the arms' mounting; everything else reads them through the plant (see its
header for the values and the reasons behind them).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

# The installed copy of the model, package data found through importlib.resources wherever the package
# is installed (a wheel installs unpacked, so this is a file Drake's parser can open).
MODEL_PATH = Path(str(importlib.resources.files("wallbounce") / "models" / "shmoobot.urdf"))

BASE_JOINTS = ("ball_x", "ball_y", "yaw", "pitch", "roll")
ARM_JOINTS = (
    "left_shoulder_pitch", "left_shoulder_roll", "left_elbow",
    "right_shoulder_pitch", "right_shoulder_roll", "right_elbow",
)
ARMS = ("left", "right")
END_EFFECTOR_BODIES = ("left_end_effector", "right_end_effector")
# Arms hang slightly forward and outward, elbows bent: clear of the column, quick to reach out.
NOMINAL_ARM_POSITIONS = np.array([-0.35, 0.20, -0.90, -0.35, -0.20, -0.90])


def add_shmoobot(plant: MultibodyPlant) -> ModelInstanceIndex:
    """Parses the shmoobot into `plant` (not yet finalized) and returns its model instance."""
    (instance,) = Parser(plant).AddModels(str(MODEL_PATH))
    return instance


@dataclasses.dataclass(frozen=True)
class RobotIndices:
    """Where the shmoobot's coordinates live in a finalized plant's state and actuation vectors.

    `base_q` / `base_v`: indices of [ball_x, ball_y, yaw, pitch, roll]; `arm_q` / `arm_v`: indices of the
    six arm joints in ARM_JOINTS order; `ball_actuators`, `yaw_actuator`, `arm_actuators`: indices in
    the plant's actuation input; `ball_radius` (m) from the ball's collision sphere.
    """

    nq: int
    nv: int
    base_q: np.ndarray
    base_v: np.ndarray
    arm_q: np.ndarray
    arm_v: np.ndarray
    ball_actuators: np.ndarray
    yaw_actuator: int
    arm_actuators: np.ndarray
    ball_radius: float

    @staticmethod
    def from_plant(plant: MultibodyPlant, instance: ModelInstanceIndex) -> "RobotIndices":
        def joint(name):
            return plant.GetJointByName(name, instance)

        def actuator_index(name):
            return plant.GetJointActuatorByName(name, instance).input_start()

        return RobotIndices(
            nq=plant.num_positions(),
            nv=plant.num_velocities(),
            base_q=np.array([joint(n).position_start() for n in BASE_JOINTS]),
            base_v=np.array([joint(n).velocity_start() for n in BASE_JOINTS]),
            arm_q=np.array([joint(n).position_start() for n in ARM_JOINTS]),
            arm_v=np.array([joint(n).velocity_start() for n in ARM_JOINTS]),
            ball_actuators=np.array([actuator_index("ball_x"), actuator_index("ball_y")]),
            yaw_actuator=actuator_index("yaw"),
            arm_actuators=np.array([actuator_index(n) for n in ARM_JOINTS]),
            ball_radius=ball_radius(plant, instance),
        )


def ball_radius(plant: MultibodyPlant, instance: ModelInstanceIndex) -> float:
    """Ball radius (m): the height of the ball centre, fixed by the `ball_x` joint's offset above the floor.

    Rolling without leaving the floor is built into the joints, so this offset is the radius; a test
    checks it against the ball's collision sphere.
    """
    X_WJ = plant.GetJointByName("ball_x", instance).frame_on_parent().GetFixedPoseInBodyFrame()
    return float(X_WJ.translation()[2])


def collision_sphere_radius(body_name: str) -> float:
    """Radius (m) of the collision sphere of `body_name` in the model file (the ball, a hand)."""
    from pydrake.geometry import SceneGraph

    scene_graph = SceneGraph()
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    instance = add_shmoobot(plant)
    plant.Finalize()
    (geometry,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName(body_name, instance))
    return float(scene_graph.model_inspector().GetShape(geometry).radius())


def column_collision() -> tuple[float, float, float]:
    """(radius, bottom, top) (m) of the body's collision cylinder in the model file: its axis the body
    frame's z through the ball centre (the body frame's origin), its ends `bottom` and `top` above the
    ball centre along that axis. A cylinder whose axis is not the body's z is an error."""
    from pydrake.geometry import Cylinder, SceneGraph

    scene_graph = SceneGraph()
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    instance = add_shmoobot(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    (geometry,) = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("body", instance))
    shape, X_BG = inspector.GetShape(geometry), inspector.GetPoseInFrame(geometry)
    p = X_BG.translation()
    if not (isinstance(shape, Cylinder) and np.allclose(X_BG.rotation().matrix(), np.eye(3)) and np.allclose(p[:2], 0)):
        raise ValueError("the body's collision geometry must be a cylinder along the body's z axis")
    half = 0.5 * shape.length()
    return float(shape.radius()), float(p[2] - half), float(p[2] + half)
