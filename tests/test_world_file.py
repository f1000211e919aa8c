"""A scenario's SDFormat or URDF world file (contact.world_file): its fixed collision geometry becomes the
Scene's surfaces, the same field as the same shapes written as `surfaces:`, and what it cannot take is
refused with `FILE: world_file: REASON`."""

import numpy as np
import pytest

from wallbounce.contact.world_file import WorldFileError, read_world_file
from wallbounce.sim.builder import build_robot_plant, scene_of
from wallbounce.sim.scenario import DIAGRAMS_DIR, ScenarioError, load_scenario

# An L-shaped prism, 1 m high: concave (volume 3 m^3, its hull's 3.5).
L_OBJ = ("v 0 0 0\nv 2 0 0\nv 2 1 0\nv 1 1 0\nv 1 2 0\nv 0 2 0\nv 0 0 1\nv 2 0 1\nv 2 1 1\nv 1 1 1\nv 1 2 1\n"
         "v 0 2 1\nf 1 3 2\nf 1 4 3\nf 1 5 4\nf 1 6 5\nf 7 8 9\nf 7 9 10\nf 7 10 11\nf 7 11 12\n"
         + "".join(f"f {i + 1} {(i + 1) % 6 + 1} {(i + 1) % 6 + 7}\nf {i + 1} {(i + 1) % 6 + 7} {i + 7}\n" for i in range(6)))
CUBE_OBJ = ("v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n"
            "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")


def _sdf(models: str) -> str:
    return f'<?xml version="1.0"?>\n<sdf version="1.9"><world name="w">{models}</world></sdf>\n'


def _static_model(collisions: str, name: str = "room", link: str = "walls") -> str:
    return f'<model name="{name}"><static>true</static><link name="{link}">{collisions}</link></model>'


def _collision(name: str, pose: str, geometry: str) -> str:
    return f'<collision name="{name}"><pose>{pose}</pose><geometry>{geometry}</geometry></collision>'


# Every kind the file may hold, at poses with all three angles (SDFormat poses: x y z roll pitch yaw, rad),
# and the same shapes as a scenario's `surfaces:` (degrees).
SHAPES = [
    ("wall", "2.0 1.2 1.0 0.1 0.2 0.3", "<box><size>3 0.1 2</size></box>",
     "{kind: box, size: [3.0, 0.1, 2.0]}"),
    ("pillar", "1.5 -1.0 1.0 0.0 0.05 0.0", "<cylinder><radius>0.12</radius><length>2</length></cylinder>",
     "{kind: cylinder, size: [0.12, 2.0]}"),
    ("ball", "-1.5 0.5 0.8 0 0 0", "<sphere><radius>0.2</radius></sphere>", "{kind: sphere, size: [0.2]}"),
    ("rail", "0.0 -1.5 0.9 1.5707963267948966 0.0 0.4",
     "<capsule><radius>0.05</radius><length>1.5</length></capsule>", "{kind: capsule, size: [0.05, 1.5]}"),
    ("block", "-1.5 -1.5 0.2 0.0 0.0 0.7", "<mesh><uri>cube.obj</uri><scale>0.2 0.2 0.2</scale></mesh>",
     "{kind: convex, size: [0.2], mesh: cube.obj}"),
]


def _write_world(tmp_path, text: str, name: str = "world.sdf"):
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "l.obj").write_text(L_OBJ)
    (tmp_path / name).write_text(text)
    return tmp_path / name


def _surfaces_yaml() -> str:
    lines = []
    for name, pose, _, surface in SHAPES:
        values = [float(v) for v in pose.split()]
        lines.append(f"  - {{name: {name}, {surface[1:-1]}, position: {values[:3]}, "
                     f"rpy_deg: {np.degrees(values[3:]).tolist()}}}")
    return "surfaces:\n" + "\n".join(lines) + "\n"


def _random_points(count: int, seed: int = 21) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-3.0, -3.0, 0.0], [3.5, 3.0, 2.0], (count, 3))


def test_a_world_file_gives_the_field_of_the_same_shapes_written_as_surfaces(tmp_path):
    world = _write_world(tmp_path, _sdf(_static_model("".join(_collision(n, p, g) for n, p, g, _ in SHAPES))))
    (tmp_path / "from_file.yaml").write_text("world_file: world.sdf\n")
    (tmp_path / "as_surfaces.yaml").write_text(_surfaces_yaml())
    from_file, as_surfaces = (load_scenario(tmp_path / f) for f in ("from_file.yaml", "as_surfaces.yaml"))
    assert from_file.world_file == str(world)
    file_scene, surface_scene = scene_of(from_file), scene_of(as_surfaces)
    assert [w.name for w in file_scene.walls] == [f"room::walls::{n}" for n, *_ in SHAPES]
    assert [w.contact_shape.kind for w in file_scene.walls] == [w.contact_shape.kind for w in surface_scene.walls]
    points = _random_points(400)
    for query in ("query", "scene_graph_query"):
        d_file, g_file, i_file = getattr(file_scene.environment, query)(points)
        d_surf, g_surf, i_surf = getattr(surface_scene.environment, query)(points)
        np.testing.assert_allclose(d_file, d_surf, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(g_file, g_surf, rtol=0.0, atol=1e-12)
        np.testing.assert_array_equal(i_file, i_surf)
    # The controllers' field is the SceneGraph's (a mesh on the query path: the scene is not primitive).
    assert not file_scene.environment.primitive
    # The planner's footprints and the simulated plant's geometry come from the same scene.
    for a, b in zip(file_scene.wall_footprints(), surface_scene.wall_footprints()):
        np.testing.assert_allclose(a.center_xy + a.half_extents, b.center_xy + b.half_extents, atol=1e-12)
    _, _, _, _, names = build_robot_plant(from_file)
    assert sorted(names.values()) == sorted(w.name for w in file_scene.walls)


def test_a_urdf_world_welded_to_the_world_gives_the_same_shapes(tmp_path):
    urdf = """<?xml version="1.0"?>
<robot name="room">
  <link name="world">
    <collision name="kerb">
      <origin xyz="2 2 0.05"/>
      <geometry><box size="1 0.2 0.1"/></geometry>
    </collision>
  </link>
  <link name="walls">
    <collision name="pillar">
      <origin xyz="1.5 -1.0 1.0" rpy="0 0.05 0"/>
      <geometry><cylinder radius="0.12" length="2"/></geometry>
    </collision>
  </link>
  <joint name="weld" type="fixed"><parent link="world"/><child link="walls"/>
    <origin xyz="0 0 0"/></joint>
</robot>
"""
    shapes = read_world_file(_write_world(tmp_path, urdf, "room.urdf"))
    sdf = read_world_file(_write_world(tmp_path, _sdf(_static_model(_collision(*SHAPES[1][:3]))), "room.sdf"))
    # The world link's own geometry too, after the models' bodies.
    assert [s.name for s in shapes] == ["room::walls::pillar", "world::kerb"]
    assert [s.contact_shape.kind for s in shapes] == ["cylinder", "box"]
    assert shapes[1].contact_shape.translation == (2.0, 2.0, 0.05)
    np.testing.assert_allclose(shapes[0].contact_shape.translation, sdf[0].contact_shape.translation, atol=1e-12)
    np.testing.assert_allclose(shapes[0].contact_shape.rotation, sdf[0].contact_shape.rotation, atol=1e-12)


def test_a_convex_element_and_a_link_posed_in_its_model_are_placed_in_world(tmp_path):
    text = _sdf('<model name="m"><static>true</static><pose>1.0 0.0 0.0 0 0 1.5707963267948966</pose>'
                '<link name="l"><pose>0.5 0 0 0 0 0</pose>'
                + _collision("c", "0 0 0.2 0 0 0", "<mesh><uri>cube.obj</uri><scale>0.2 0.2 0.2</scale>"
                                                   "<drake:declare_convex/></mesh>")
                + "</link></model>").replace("<sdf ", '<sdf xmlns:drake="http://drake.mit.edu" ')
    (shape,) = read_world_file(_write_world(tmp_path, text))
    assert shape.contact_shape.kind == "convex" and shape.contact_shape.mesh == str(tmp_path / "cube.obj")
    # Model yaw 90 degrees at (1, 0): the link's 0.5 m along the model's x is 0.5 m along world y.
    np.testing.assert_allclose(shape.contact_shape.translation, [1.0, 0.5, 0.2], atol=1e-12)


@pytest.mark.parametrize("name, text, reason", [
    ("free_body", _sdf('<model name="crate"><link name="box">'
                       + _collision("c", "2 0 0.5 0 0 0", "<box><size>0.2 0.2 0.2</size></box>")
                       + "</link></model>"), "body 'box' of model 'crate' has collision geometry but is not welded"),
    ("jointed_body", _sdf('<model name="door"><link name="leaf">'
                          + _collision("c", "2 0 1 0 0 0", "<box><size>0.05 0.8 2</size></box>")
                          + '</link><joint name="hinge" type="revolute"><parent>world</parent><child>leaf</child>'
                          "<axis><xyz>0 0 1</xyz></axis></joint></model>"), "is not welded to the world"),
    ("ellipsoid", _sdf(_static_model(_collision("egg", "2 0 1 0 0 0", "<ellipsoid><radii>0.1 0.2 0.3</radii>"
                                                "</ellipsoid>"))), "a Ellipsoid cannot be a surface"),
    ("plane", _sdf(_static_model(_collision("ground", "0 0 0 0 0 0", "<plane><normal>0 0 1</normal></plane>"))),
     "a HalfSpace cannot be a surface"),
    ("stretched_mesh", _sdf(_static_model(_collision("m", "2 0 1 0 0 0", "<mesh><uri>cube.obj</uri>"
                                                     "<scale>0.1 0.2 0.1</scale></mesh>"))),
     "a mesh's scale must be uniform"),
    ("concave_mesh", _sdf(_static_model(_collision("l", "2 0 0 0 0 0", "<mesh><uri>l.obj</uri></mesh>"))),
     "a Mesh that is not convex \\(volume 3 m\\^3, its hull's 3.5\\); declare it convex"),
    ("malformed", "<sdf version='1.9'><world name='w'><model", "Drake cannot parse it"),
])
def test_a_world_file_it_cannot_take_is_refused_clearly(tmp_path, name, text, reason):
    _write_world(tmp_path, text)
    (tmp_path / "s.yaml").write_text("world_file: world.sdf\n")
    with pytest.raises(ScenarioError, match=f"s.yaml: world_file: .*{reason}"):
        load_scenario(tmp_path / "s.yaml")


@pytest.mark.parametrize("file, reason", [("none.sdf", "no such file"), ("room.obj", "a world file is SDFormat .*or URDF")])
def test_a_missing_or_foreign_world_file_is_refused(tmp_path, file, reason):
    (tmp_path / "room.obj").write_text(CUBE_OBJ)
    (tmp_path / "s.yaml").write_text(f"world_file: {file}\n")
    with pytest.raises(ScenarioError, match=f"s.yaml: world_file: {reason}"):
        load_scenario(tmp_path / "s.yaml")
    with pytest.raises(WorldFileError):
        read_world_file(tmp_path / file)


def test_a_world_file_larger_than_the_input_limit_is_refused(tmp_path):
    from wallbounce.sim.schema import MAX_FILE_BYTES

    _write_world(tmp_path, _sdf(_static_model(_collision(*SHAPES[1][:3]))) + " " * MAX_FILE_BYTES)
    (tmp_path / "s.yaml").write_text("world_file: world.sdf\n")
    with pytest.raises(ScenarioError, match="s.yaml: world_file: is larger than"):
        load_scenario(tmp_path / "s.yaml")


def test_world_file_names_that_clash_once_made_names_are_refused(tmp_path):
    # Drake keeps 'a b' and 'a_b' apart; as scene names (other characters as _) they are one.
    sphere = "<sphere><radius>0.1</radius></sphere>"
    _write_world(tmp_path, _sdf(_static_model(_collision("a b", "2 2 1 0 0 0", sphere)
                                              + _collision("a_b", "2 -2 1 0 0 0", sphere))))
    (tmp_path / "s.yaml").write_text("world_file: world.sdf\n")
    with pytest.raises(ScenarioError, match="s.yaml: walls/obstacles: names must be unique"):
        load_scenario(tmp_path / "s.yaml")


def test_the_robot_may_not_start_inside_a_world_file_shape(tmp_path):
    _write_world(tmp_path, _sdf(_static_model(_collision("post", "0.1 0 1 0 0 0", "<cylinder><radius>0.1</radius>"
                                                         "<length>2</length></cylinder>"))))
    (tmp_path / "s.yaml").write_text("world_file: world.sdf\n")
    with pytest.raises(ScenarioError, match="initial.position: the robot starts inside or touching 'room::walls::post'"):
        load_scenario(tmp_path / "s.yaml")


# The shipped world (diagrams/corridor_corner.sdf) written as a scenario's surfaces.
SHIPPED_AS_SURFACES = """
surfaces:
  - {name: left_wall, kind: box, size: [3.0, 0.1, 2.0], position: [-0.5, 0.9, 1.0]}
  - {name: right_wall, kind: box, size: [1.5, 0.1, 2.0], position: [-1.25, -0.6, 1.0]}
  - {name: pillar, kind: cylinder, size: [0.1, 2.0], position: [0.75, 0.3, 1.0]}
"""


def test_the_shipped_world_is_the_field_of_its_shapes_written_as_surfaces(tmp_path):
    scenario = load_scenario(DIAGRAMS_DIR / "pillar_turn.yaml")
    assert scenario.world_file == str(DIAGRAMS_DIR / "corridor_corner.sdf") and not scenario.surfaces
    (tmp_path / "twin.yaml").write_text(SHIPPED_AS_SURFACES)
    shipped, twin = scene_of(scenario), scene_of(load_scenario(tmp_path / "twin.yaml"))
    assert [w.name for w in shipped.walls] == [f"corridor::walls::{w.name}" for w in twin.walls]
    points = _random_points(1000, seed=5)
    for query in ("query", "scene_graph_query"):
        for a, b in zip(getattr(shipped.environment, query)(points), getattr(twin.environment, query)(points)):
            np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12)


def test_a_dumped_scenario_keeps_its_world_file_wherever_it_is_read_again(tmp_path, monkeypatch):
    # A sweep's trial is the base scenario dumped and parsed again, from another folder.
    from pydrake.common.yaml import yaml_dump_typed

    from wallbounce.sim.scenario import Scenario, parse_scenario

    scenario = load_scenario(DIAGRAMS_DIR / "pillar_turn.yaml")
    monkeypatch.chdir(tmp_path)
    again = parse_scenario(yaml_dump_typed(scenario, schema=Scenario), source="trial 3")
    assert again.world_file == scenario.world_file
    assert [w.name for w in scene_of(again).walls] == [w.name for w in scene_of(scenario).walls]
