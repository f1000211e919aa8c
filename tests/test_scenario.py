"""Tests of wallbounce.scenario: shipped files load, typed round trip, and every failure kind.

Every failure must be a ScenarioError naming the source file, the dotted key path and a reason.
The clearance cases ask the real plant geometry (built by wallbounce.builder): with the default
initial state the ball (r 0.076) and column (r 0.12) sit on the origin, and the hand spheres
(r 0.03) hang at x = 0.359 m, so a 0.1 m thick wall whose face is 0.25 m ahead touches only the hands.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlantConfig

from wallbounce.sim.builder import scene_of
from wallbounce.sim.scenario import DIAGRAMS_DIR, Obstacle, Scenario, ScenarioError, Wall, load_scenario

# wallbounce/diagrams/hardware.yaml is the hardware configuration, not a scenario (tests/test_lcm_hardware.py loads it).
SHIPPED = sorted(p for p in DIAGRAMS_DIR.glob("*.yaml") if p.name != "hardware.yaml")
# Scenarios the docs record (a figure's or a family's example, `wallbounce run FILE` to replay it).
REPOSITORY = Path(__file__).resolve().parents[1]
DOCUMENTED = sorted((REPOSITORY / "docs").rglob("*.yaml"))


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def wall_ahead(face_x: float, thickness: float = 0.1) -> str:
    """A wall across the robot's +x side whose near face is `face_x` m from the ball centre."""
    x = face_x + thickness / 2
    return f"walls: [{{start: [{x}, -1.5], end: [{x}, 1.5], thickness: {thickness}}}]\n"


def test_there_are_shipped_scenarios():
    assert SHIPPED, f"no scenarios in {DIAGRAMS_DIR}"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenario_loads(path):
    scenario = load_scenario(path)
    assert isinstance(scenario, Scenario)
    assert scenario.duration > 0


@pytest.mark.parametrize("path", DOCUMENTED, ids=lambda p: p.relative_to(REPOSITORY).as_posix())
def test_documented_scenario_still_loads(path):
    """An example the docs point to must run on the code as it is: a key the code renamed or removed
    fails here, not for the reader."""
    assert DOCUMENTED
    assert isinstance(load_scenario(path), Scenario)


ROUND_TRIP = """\
name: round_trip
description: every section once
duration: 3.5
plant:
  time_step: 2e-3      # no dot: PyYAML reads a string, Drake a float
walls:
  - name: north
    start: [-1.0, 2.0]
    end: [1.0, 2.0]
    thickness: 0.2
    height: 1.5
  - start: [2.0, -1.0]
    end: [2.0, 1.0]
obstacles:
  - center: [1.0, 1.0]
    size: [0.3, 0.5, 0.7]
    yaw_deg: 30
    appear_time: 1.25
pushes:
  - start: 0.5
    duration: 0.1
    magnitude: 25
    direction_deg: 90.0
    height: 0.6
  - start: 2.0
goal:
  position: [0.5, -0.25]
  yaw_deg: 45.0
initial:
  position: [0.1, -0.2]
  yaw_deg: 10.0
  lean_deg: [2.0, -3.0]
  velocity: [0.05, 0.0]
  yaw_rate_deg: 5
visualization:
  meshcat: false
  record_html: false
  publish_rate: 60
  target_realtime_rate: 1.0
"""


def test_round_trip_typed_values(tmp_path):
    s = load_scenario(write(tmp_path, "round_trip.yaml", ROUND_TRIP))
    assert (s.name, s.description, s.duration) == ("round_trip", "every section once", 3.5)

    assert isinstance(s.plant, MultibodyPlantConfig)
    assert s.plant.time_step == pytest.approx(0.002)
    # A partial `plant:` mapping keeps the scenario's other plant defaults.
    assert s.plant.contact_model == "point"
    assert s.plant.discrete_contact_approximation == "lagged"

    assert [type(w) for w in s.walls] == [Wall, Wall]
    assert [w.name for w in s.walls] == ["north", "wall_1"]
    assert s.walls[0].start == [-1.0, 2.0] and s.walls[0].end == [1.0, 2.0]
    assert (s.walls[0].thickness, s.walls[0].height) == (0.2, 1.5)
    assert (s.walls[1].thickness, s.walls[1].height) == (Wall().thickness, Wall().height)

    (obstacle,) = s.obstacles
    assert isinstance(obstacle, Obstacle)
    assert obstacle.name == "obstacle_0"
    assert obstacle.center == [1.0, 1.0] and obstacle.size == [0.3, 0.5, 0.7]
    assert (obstacle.yaw_deg, obstacle.appear_time) == (30.0, 1.25)

    assert len(s.pushes) == 2
    assert (s.pushes[0].start, s.pushes[0].duration, s.pushes[0].magnitude) == (0.5, 0.1, 25.0)
    assert (s.pushes[0].direction_deg, s.pushes[0].height) == (90.0, 0.6)
    assert isinstance(s.pushes[0].magnitude, float)
    assert s.pushes[1].start == 2.0 and s.pushes[1].duration == 0.2  # defaults filled

    assert s.goal.position == [0.5, -0.25] and s.goal.yaw_deg == 45.0
    assert list(s.goal_position()) == [0.5, -0.25]

    assert s.initial.position == [0.1, -0.2] and s.initial.lean_deg == [2.0, -3.0]
    assert s.initial.velocity == [0.05, 0.0]
    assert (s.initial.yaw_deg, s.initial.yaw_rate_deg) == (10.0, 5.0)

    v = s.visualization
    assert (v.meshcat, v.record_html, v.publish_rate, v.target_realtime_rate) == (False, False, 60.0, 1.0)


@pytest.mark.parametrize("text", ["", "# only a comment\n"], ids=["empty", "comment_only"])
def test_empty_file_gives_defaults(tmp_path, text):
    s = load_scenario(write(tmp_path, "empty.yaml", text))
    assert (s.name, s.walls, s.obstacles, s.pushes, s.duration) == ("scenario", [], [], [], 5.0)
    assert s.plant.time_step == 0.001
    assert list(s.goal_position()) == [0.0, 0.0]  # no goal: stay at the start


FAR_WALL = "walls: [{start: [1.0, -1.0], end: [1.0, 1.0]}]\n"
FAR_OBSTACLE = "obstacles: [{center: [2.0, 2.0]}]\n"

# (id, file text, expected key, a piece of the reason)
FAILURES = [
    ("unknown_top_level", "duration: 1.0\nspeed: 2.0\n", "speed", "unknown key"),
    ("unknown_nested", "walls: [{start: [1, -1], end: [1, 1], colour: red}]\n", "walls[0].colour",
     "unknown key"),
    ("unknown_plant_key", "plant: {timestep: 0.001}\n", "plant.timestep", "unknown key"),
    ("top_level_list", "- 1\n- 2\n", "", "expected a mapping"),
    ("string_for_float", "duration: five\n", "duration", "expected float"),
    ("mapping_for_list", "walls: {start: [1, -1], end: [1, 1]}\n", "walls", "expected a list"),
    ("list_for_float", FAR_WALL.replace("end:", "thickness: [0.1], end:"), "walls[0].thickness",
     "expected float"),
    ("bool_for_float", "duration: true\n", "duration", "expected float"),
    ("scalar_for_mapping", "initial: 3\n", "initial", "expected a mapping"),
    ("invalid_yaml", "walls: [{start: [1, -1]\nduration: 1\n", "", "not valid yaml"),
    ("negative_duration", "duration: -1.0\n", "duration", "positive"),
    ("zero_time_step", "plant: {time_step: 0.0}\n", "plant.time_step", "in [1e-05, 0.01]"),
    ("wall_start_is_end", "walls: [{start: [1.0, 1.0], end: [1.0, 1.0]}]\n", "walls[0].end",
     "start != end"),
    ("wall_negative_thickness", "walls: [{start: [1, -1], end: [1, 1], thickness: -0.1}]\n",
     "walls[0].thickness", "positive"),
    ("wall_start_wrong_length", "walls: [{start: [1, -1, 0], end: [1, 1]}]\n", "walls[0].start",
     "needs 2"),
    ("obstacle_zero_size", FAR_WALL + "obstacles: [{center: [2, 2]}, {center: [3, 3], size: [0.4, 0.0, 0.6]}]\n",
     "obstacles[1].size", "positive"),
    ("obstacle_negative_size", "obstacles: [{center: [2, 2], size: [0.4, 0.4, -0.6]}]\n",
     "obstacles[0].size", "positive"),
    ("obstacle_size_wrong_length", "obstacles: [{center: [2, 2], size: [0.4, 0.4]}]\n",
     "obstacles[0].size", "needs 3"),
    ("negative_push_duration", "pushes: [{start: 1.0}, {start: 2.0, duration: -0.2}]\n",
     "pushes[1].duration", "positive"),
    ("negative_appear_time", "obstacles: [{center: [2, 2], appear_time: -1.0}]\n",
     "obstacles[0].appear_time", "not be negative"),
    ("start_above_end_threshold", "schedule: {force_threshold: 5.0, start_threshold: 6.0}\n",
     "schedule.start_threshold", "must not exceed force_threshold"),
    ("lean_20_pitch", "initial: {lean_deg: [20.0, 0.0]}\n", "initial.lean_deg", "20 degrees"),
    ("lean_25_roll", "initial: {lean_deg: [0.0, -25.0]}\n", "initial.lean_deg", "20 degrees"),
    # Each axis under 20 degrees, the body 28 degrees from the vertical.
    ("lean_as_a_whole", "initial: {lean_deg: [19.9, 19.9]}\n", "initial.lean_deg", "27.9 degrees"),
    ("nan_duration", "duration: .nan\n", "duration", "finite"),
    ("nan_wall_thickness", "walls: [{start: [1, -1], end: [1, 1], thickness: .nan}]\n",
     "walls[0].thickness", "finite"),
    ("nan_position", "initial: {position: [.nan, 0.0]}\n", "initial.position", "finite"),
    ("nan_lean", "initial: {lean_deg: [0.0, .nan]}\n", "initial.lean_deg", "finite"),
    ("nan_appear_time", "obstacles: [{center: [2, 2], appear_time: .nan}]\n",
     "obstacles[0].appear_time", "finite"),
    ("duplicate_wall_names", "walls: [{name: a, start: [1, -1], end: [1, 1]},"
     " {name: a, start: [2, -1], end: [2, 1]}]\n", "walls/obstacles", "unique"),
    ("duplicate_wall_obstacle_names", FAR_WALL.replace("start:", "name: box, start:")
     + "obstacles: [{name: box, center: [2, 2]}]\n", "walls/obstacles", "unique"),
    ("surface_unknown_kind", "surfaces: [{kind: cone}]\n", "surfaces[0].kind", "one of"),
    ("surface_sizes_of_another_kind", "surfaces: [{kind: cylinder, size: [0.1, 1.0, 2.0]}]\n",
     "surfaces[0].size", "2 sizes"),
    ("surface_zero_radius", "surfaces: [{kind: sphere, size: [0.0]}]\n", "surfaces[0].size", "positive"),
    ("convex_surface_without_mesh", "surfaces: [{kind: convex, size: [1.0]}]\n", "surfaces[0].mesh", "mesh"),
    ("convex_surface_mesh_missing", "surfaces: [{kind: convex, size: [1.0], mesh: none.obj}]\n",
     "surfaces[0].mesh", "no such file"),
    ("surface_wall_names", FAR_WALL.replace("start:", "name: a, start:")
     + "surfaces: [{name: a, position: [3, 3, 1]}]\n", "walls/obstacles", "unique"),
    ("pillar_through_origin", "surfaces: [{kind: cylinder, size: [0.2, 2.0], position: [0.1, 0.0, 1.0]}]\n",
     "initial.position", "ball_collision"),
    ("mass_offset_minus_one", "plant_error: {body_mass_offset: -1.0}\n", "plant_error.body_mass_offset",
     "above -1"),
    ("com_offset_wrong_length", "plant_error: {body_com_offset: [0.01, 0.0]}\n", "plant_error.body_com_offset",
     "needs 3"),
    ("negative_noise_std", "estimate_noise: {velocity_std: -0.1}\n", "estimate_noise.velocity_std",
     "not be negative"),
    ("zero_noise_period", "estimate_noise: {position_std: 0.01, period: 0.0}\n", "estimate_noise.period",
     "at least 1e-05"),
    # Plant options Drake checks only when the plant is built (or aborts the process on).
    ("unknown_contact_model", "plant: {contact_model: bogus}\n", "plant.contact_model", "bogus"),
    ("negative_stiction_tolerance", FAR_WALL + "plant: {stiction_tolerance: -1.0}\n",
     "plant.stiction_tolerance", "positive"),
    # The robot starting inside something (checked against the plant's collision geometry).
    ("wall_through_origin", "walls: [{start: [0.0, -1.0], end: [0.0, 1.0]}]\n", "initial.position",
     "ball_collision"),
    ("hand_in_wall", wall_ahead(0.25), "initial.position", "end_effector"),
    ("present_obstacle_on_robot", "obstacles: [{center: [0.0, 0.0], appear_time: 0.0}]\n",
     "initial.position", "obstacle_0"),
    ("robot_moved_into_wall", FAR_WALL + "initial: {position: [0.95, 0.0]}\n", "initial.position",
     "wall_0"),
]


@pytest.mark.parametrize("case, text, key, reason", FAILURES, ids=[f[0] for f in FAILURES])
def test_failure_names_file_key_and_reason(tmp_path, case, text, key, reason):
    path = write(tmp_path, f"bad_{case}.yaml", text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.key == key, str(err)
    assert path.name in str(err) and err.source == str(path)
    assert reason.lower() in err.reason.lower(), str(err)
    assert str(err).startswith(f"{path}: {key or '<top level>'}: ")


def test_missing_file(tmp_path):
    path = tmp_path / "no_such_scenario.yaml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.key == "" and "no_such_scenario.yaml" in str(err)
    assert "cannot be read" in err.reason


@pytest.mark.parametrize("text", [
    wall_ahead(0.5),  # the default scenario's set-up
    wall_ahead(0.45),  # the hands (to x = 0.389) are clear
    "obstacles: [{center: [0.0, 0.0], appear_time: 0.5}]\n",  # on the robot, but only later
    "plant: {time_step: 1e-3}\n",  # exponent without a dot is still a float
    "duration: 2\ninitial: {lean_deg: [19.9, 0.0]}\n",  # ints for floats; just under 20 degrees
    "initial: {lean_deg: [14.0, -14.0]}\n",  # 19.7 degrees from the vertical
], ids=["wall_0.5m", "wall_0.45m", "late_obstacle_on_robot", "exponent_float", "edge_values", "edge_lean"])
def test_valid_edge_cases_load(tmp_path, text):
    load_scenario(write(tmp_path, "ok.yaml", text))


def test_the_scene_of_a_scenario_holds_its_walls_and_obstacles(tmp_path):
    """scene_of: the one Scene a diagram builds from the scenario, each box as the scenario's footprint."""
    from wallbounce.sim.builder import scene_of

    s = load_scenario(write(tmp_path, "round_trip.yaml", ROUND_TRIP))
    scene = scene_of(s)
    assert [(w.name, w.footprint, w.appear_time) for w in scene.walls] == [
        ("north", s.walls[0].footprint(), 0.0), ("wall_1", s.walls[1].footprint(), 0.0)]
    assert scene.timed_obstacles() == [("obstacle_0", s.obstacles[0].footprint(), 1.25)]
    assert scene.environment.walls == [s.walls[0].footprint(), s.walls[1].footprint()]


def test_surfaces_of_every_kind_reach_the_scene(tmp_path):
    (tmp_path / "cube.obj").write_text("v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\n"
                                       "v 1 1 1\nv -1 1 1\nf 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
    path = write(tmp_path, "surfaces.yaml", """
surfaces:
  - {name: leaning, kind: box, size: [0.1, 3.0, 2.5], position: [1.5, 0.0, 1.2], rpy_deg: [0.0, 20.0, 0.0]}
  - {kind: cylinder, size: [0.12, 2.0], position: [0.0, 1.5, 1.0]}
  - {kind: sphere, size: [0.2], position: [-1.5, 0.0, 1.0]}
  - {kind: capsule, size: [0.1, 1.0], position: [0.0, -1.5, 1.0], rpy_deg: [90.0, 0.0, 0.0]}
  - {kind: convex, size: [0.2], mesh: cube.obj, position: [-1.5, -1.5, 0.2]}
""")
    s = load_scenario(path)
    assert [x.name for x in s.surfaces] == ["leaning", "surface_1", "surface_2", "surface_3", "surface_4"]
    assert s.surfaces[4].mesh == str(tmp_path / "cube.obj")
    scene = scene_of(s)
    assert [w.name for w in scene.walls] == [x.name for x in s.surfaces]
    # The leaning face's normal, from the environment the controllers query: 20 degrees from the horizontal.
    _, normal = scene.environment.signed_distance_and_normal(np.array([[1.0, 0.0, 1.2]]))
    np.testing.assert_allclose(normal[0], [-np.cos(np.radians(20.0)), 0.0, np.sin(np.radians(20.0))], atol=1e-12)
    # The pillar's planner footprint: its horizontal extent.
    pillar = scene.walls[1].footprint
    assert pillar.center_xy == pytest.approx((0.0, 1.5)) and pillar.half_extents == pytest.approx((0.12, 0.12, 1.0))
