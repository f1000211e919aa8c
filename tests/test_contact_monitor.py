"""ContactMonitor (sim.contact_monitor) against hand-solved cases and a step-by-step reference: a
sphere meeting a wall at a known speed (its touch-down speed and time), and a sphere resting on a box
(its weight); the largest force of any step against the plant's contact results read after every
single step by the test itself."""


import numpy as np
import pytest
from pydrake.geometry import AddContactMaterial, Box, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from wallbounce.sim.contact_monitor import ContactMonitor

MASS, RADIUS, STIFFNESS = 0.5, 0.03, 1.0e4  # kg, m, N/m


def _world(gravity: bool, wall_face_x: float | None = None, floor_top_z: float | None = None,
           dissipation: float = 0.0, force_limit: float = np.inf):
    """A free sphere ("hand") and a welded box, point contact of STIFFNESS (Hunt-Crossley
    `dissipation`, s/m) without friction."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=1e-3, contact_model="point", discrete_contact_approximation="lagged",
        use_sampled_output_ports=False), builder)
    if not gravity:
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    body = plant.AddRigidBody("hand", SpatialInertia(MASS, np.zeros(3), UnitInertia.SolidSphere(RADIUS)))
    properties = ProximityProperties()
    AddContactMaterial(dissipation, STIFFNESS, CoulombFriction(0.0, 0.0), properties)
    hand = plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(RADIUS), "hand_collision", properties)
    if wall_face_x is not None:
        pose = RigidTransform([wall_face_x + 0.05, 0.0, 0.0])
    else:
        pose = RigidTransform([0.0, 0.0, floor_top_z - 0.05])
    plant.RegisterCollisionGeometry(plant.world_body(), pose, Box(0.1, 2.0, 2.0) if wall_face_x is not None
                                    else Box(2.0, 2.0, 0.1), "box", properties)
    plant.Finalize()
    diagram = builder.Build()
    simulator = Simulator(diagram)
    inspector = scene_graph.model_inspector()
    monitor = ContactMonitor(plant, {hand: ("hand", body)}, inspector.GetName, force_limit)
    simulator.set_monitor(monitor)
    return plant, body, simulator, monitor


def _launch(plant, body, simulator, start: float, speed: float) -> None:
    """Puts the sphere at x = start (m) moving along +x at speed (m/s)."""
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetFreeBodyPose(context, body, RigidTransform([start, 0.0, 0.0]))
    plant.SetFreeBodySpatialVelocity(context, body, SpatialVelocity(np.zeros(3), np.array([speed, 0.0, 0.0])))


def test_a_sphere_meeting_a_wall_reports_its_speed_and_the_spring_s_peak_force():
    speed, start, face = 0.15, 0.3, 0.5
    plant, body, simulator, monitor = _world(gravity=False, wall_face_x=face)
    _launch(plant, body, simulator, start, speed)
    forces = _step_by_step(plant, simulator, 1.5)
    (touch_down,) = monitor.touch_downs
    # No force before the contact: it arrives at exactly its speed, when its centre reaches face - R.
    assert touch_down["normal_speed"] == pytest.approx(speed, rel=1e-9)
    assert touch_down["hand"] == "hand" and touch_down["pair"] == "box|hand_collision"
    assert abs(touch_down["time"] - (face - RADIUS - start) / speed) <= 1e-3
    # The impact's peak, a spike of a few steps, is the largest of every step's force.
    assert monitor.max_forces["box|hand_collision"] == max(forces) > 1.0
    assert monitor.max_hand_force() == monitor.max_forces["box|hand_collision"]
    assert monitor.max_touch_down_speed() == touch_down["normal_speed"]


def test_the_first_step_over_the_force_limit_is_recorded_once():
    speed, start, face = 0.15, 0.3, 0.5
    plant, body, simulator, monitor = _world(gravity=False, wall_face_x=face)
    _launch(plant, body, simulator, start, speed)
    forces = _step_by_step(plant, simulator, 1.5)
    limit = 0.5 * max(forces)
    first = next(k for k, f in enumerate(forces) if f > limit)  # forces[k]: after the step to k ms
    plant, body, simulator, monitor = _world(gravity=False, wall_face_x=face, force_limit=limit)
    _launch(plant, body, simulator, start, speed)
    _step_by_step(plant, simulator, 1.5)
    over = monitor.first_over_limit
    assert over["pair"] == "box|hand_collision" and over["force"] == forces[first]
    assert over["time"] == pytest.approx(first * 1e-3)
    _, _, simulator, unlimited = _world(gravity=False, wall_face_x=face)
    assert unlimited.first_over_limit is None


def test_a_sphere_resting_at_its_static_penetration_reports_its_weight():
    # Damped: the force settles on the weight (a time-stepping scheme's equilibrium is not exactly
    # the continuous one, so it starts a little off it).
    plant, body, simulator, monitor = _world(gravity=True, floor_top_z=0.0, dissipation=50.0)
    weight = MASS * 9.81
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetFreeBodyPose(context, body, RigidTransform([0.0, 0.0, RADIUS - weight / STIFFNESS]))
    forces = _step_by_step(plant, simulator, 0.5)
    assert forces[-1] == pytest.approx(weight, rel=1e-6)
    assert monitor.max_forces["box|hand_collision"] == max(forces) == pytest.approx(weight, rel=0.1)
    # In contact from the first step: one touch-down, at rest.
    (touch_down,) = monitor.touch_downs
    assert touch_down["time"] == 0.0 and abs(touch_down["normal_speed"]) < 1e-9


def _step_by_step(plant, simulator, end: float) -> list[float]:
    """Advances to `end` one plant step at a time; the contact force (N) after each step, from the
    plant's contact results (its one pair, or 0)."""
    forces = [0.0]
    for k in range(1, int(round(end / 1e-3)) + 1):
        simulator.AdvanceTo(k * 1e-3)
        results = plant.get_contact_results_output_port().Eval(plant.GetMyContextFromRoot(simulator.get_context()))
        forces.append(max((float(np.linalg.norm(results.point_pair_contact_info(i).contact_force()))
                           for i in range(results.num_point_pair_contacts())), default=0.0))
    return forces
