"""Scenarios: one YAML file (wallbounce/diagrams/*.yaml) describes one simulated experiment and builds one Diagram.

The file is loaded into the typed dataclasses below by `wallbounce.sim.schema` (limited in size and
structure, checked against the schema with the full key path, `walls[1].thickness`, every float
finite and every field within the bound stated beside it, in these dataclasses and the parameter
dataclasses of the layers they hold). What no one field states is checked here: unique names, the
plant options Drake checks only when building, and a robot that does not start inside a wall.
Every failure is a `ScenarioError` whose message reads `FILE: KEY: REASON`.
"""


import dataclasses
import importlib.resources
import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlantConfig

from wallbounce.contact.geometry import SHAPE_KINDS, BoxFootprint, ContactShape
from wallbounce.contact.params import ContactParams
from wallbounce.contact.world_file import WorldFileError, read_world_file
from wallbounce.control.arm_controller import ArmControllerParams
from wallbounce.control.body_controller import BodyControllerParams
from wallbounce.control.offset_observer import ObserverParams
from wallbounce.model.bounds import POSITIVE, Bound, bounded, non_negative, positive
from wallbounce.mpc.reference_planner import PlannerParams
from wallbounce.mpc.schedule import ScheduleParams
from wallbounce.mpc.tracking import MpcParams, contact_implicit_mpc_params, hybrid_mpc_params
from wallbounce.sim.schema import MAX_FILE_BYTES, InputError, parse_typed, read_input

CONTROLLERS = ("balance", "bilevel", "contact_implicit")
# A name that becomes a file or directory name (the run's output folder): no separators, no "..".
PATH_NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}"
# Resource limits: a simulation longer, or finer, than these would not finish in useful time.
MAX_DURATION = 3600.0  # s simulated
MIN_TIME_STEP = 1e-5  # s
MAX_ITEMS = 100  # walls, obstacles, pushes
# The starting lean (tilt of the body's axis from the vertical) from which the robot has already fallen.
FALLEN_LEAN_DEG = 20.0

# The shipped scenarios, sweeps and hardware configuration: package data found through
# importlib.resources, so the installed copies wherever the package is installed.
DIAGRAMS_DIR = Path(str(importlib.resources.files("wallbounce") / "diagrams"))
DEFAULT_SCENARIO = DIAGRAMS_DIR / "disturbance_rejection.yaml"


class ScenarioError(InputError):
    """A scenario file that cannot be used; the message names the file, the key and the reason."""


@dataclasses.dataclass
class Wall:
    """A vertical wall standing on the floor; its centre line runs from `start` to `end` (world x, y, m)."""

    name: str = bounded("", pattern=f"({PATH_NAME})?")
    start: list[float] = bounded(default_factory=lambda: [0.0, 0.0], lengths=(2,))
    end: list[float] = bounded(default_factory=lambda: [1.0, 0.0], lengths=(2,))
    thickness: float = positive(0.1)  # m
    height: float = positive(2.0)  # m

    def problems(self):
        if np.allclose(self.start, self.end):
            yield "end", "a wall needs start != end"

    def footprint(self) -> BoxFootprint:
        return BoxFootprint.from_segment(self.start, self.end, self.thickness, self.height)


@dataclasses.dataclass
class Surface:
    """A convex shape the hands may push on, at any pose: a tilted wall, a table top, a pillar.

    kind: box, sphere, cylinder, capsule or convex. size (m): a box's full extents [x, y, z]; a
    sphere's [radius]; a cylinder's or capsule's [radius, length], along the shape's z; a convex
    mesh's [scale]. position: the shape's centre (world, m); rpy_deg: its frame's roll, pitch and yaw
    (deg, Drake's RollPitchYaw: R = Rz(yaw) Ry(pitch) Rx(roll)). mesh: a convex mesh's OBJ file, relative
    to the scenario file's folder (made absolute when the file is read; Drake takes its convex hull).
    """

    name: str = bounded("", pattern=f"({PATH_NAME})?")
    kind: str = bounded("box", choices=SHAPE_KINDS)
    size: list[float] = positive(default_factory=lambda: [0.1, 2.0, 2.0], lengths=(1, 2, 3))
    position: list[float] = bounded(default_factory=lambda: [1.0, 0.0, 1.0], lengths=(3,))
    rpy_deg: list[float] = bounded(default_factory=lambda: [0.0, 0.0, 0.0], lengths=(3,))
    mesh: str = ""

    def problems(self):
        wanted = {"box": 3, "sphere": 1, "cylinder": 2, "capsule": 2, "convex": 1}[self.kind]
        if len(self.size) != wanted:
            yield "size", f"a {self.kind} has {wanted} sizes, got {len(self.size)}"
        if self.kind == "convex" and not self.mesh:
            yield "mesh", "a convex surface needs its mesh file"
        if self.kind != "convex" and self.mesh:
            yield "mesh", f"only a convex surface has a mesh file, not a {self.kind}"

    def contact_shape(self) -> ContactShape:
        """The ContactShape."""
        X_WG = RigidTransform(RollPitchYaw(np.radians(self.rpy_deg)), np.asarray(self.position, float))
        return ContactShape.at(self.kind, self.size, X_WG, self.mesh)


@dataclasses.dataclass
class Obstacle:
    """A box on the floor: centre (x, y), size (length along its yaw, width, height), all m.

    It takes part in contact and is drawn from `appear_time` (s) on; before that it does not exist
    for the robot (a box pushed into the robot's path, paper VII-D).
    """

    name: str = bounded("", pattern=f"({PATH_NAME})?")
    center: list[float] = bounded(default_factory=lambda: [1.0, 0.0], lengths=(2,))
    size: list[float] = positive(default_factory=lambda: [0.4, 0.4, 0.6], lengths=(3,))
    yaw_deg: float = 0.0
    appear_time: float = non_negative(0.0)

    def footprint(self) -> BoxFootprint:
        return BoxFootprint(center_xy=(self.center[0], self.center[1]), yaw=math.radians(self.yaw_deg),
                            half_extents=tuple(0.5 * s for s in self.size))


@dataclasses.dataclass
class InitialState:
    """The robot at t = 0: ball centre position (m), yaw, lean as body pitch/roll (deg), velocities."""

    position: list[float] = bounded(default_factory=lambda: [0.0, 0.0], lengths=(2,))
    yaw_deg: float = 0.0
    lean_deg: list[float] = bounded(default_factory=lambda: [0.0, 0.0], lengths=(2,))  # pitch, roll
    velocity: list[float] = bounded(default_factory=lambda: [0.0, 0.0], lengths=(2,))  # m/s, world
    yaw_rate_deg: float = 0.0  # deg/s

    def tilt_deg(self) -> float:
        """The body axis's angle from the vertical: pitch and roll together (the (2, 2) entry of the
        rotation Ry(pitch) Rx(roll), in either order, is cos(pitch) cos(roll))."""
        pitch, roll = np.radians(self.lean_deg)
        return math.degrees(math.acos(min(1.0, math.cos(pitch) * math.cos(roll))))

    def problems(self):
        if self.tilt_deg() >= FALLEN_LEAN_DEG - 1e-9:  # acos rounds 20 degrees of pitch alone to 19.999...
            yield "lean_deg", (f"a lean of {FALLEN_LEAN_DEG:g} degrees or more has already fallen, got "
                               f"{self.lean_deg} ({self.tilt_deg():.1f} degrees from the vertical)")


@dataclasses.dataclass
class Push:
    """A shove: horizontal force `magnitude` (N) towards `direction_deg` (world, 0 = +x) on the body's
    axis `height` m above the ball centre, from `start` for `duration` seconds."""

    start: float = non_negative(1.0)
    duration: float = positive(0.2)
    magnitude: float = non_negative(40.0, note="use direction_deg for the other way")
    direction_deg: float = 0.0
    height: float = 0.7


@dataclasses.dataclass
class Goal:
    """Where the robot is to go: ball-centre position (m) and yaw (deg); the speed and acceleration on
    the way are the planner's (`Scenario.planner`). An empty `position` means "stay where you start"."""

    position: list[float] = bounded(default_factory=list, lengths=(0, 2))
    yaw_deg: float = 0.0


@dataclasses.dataclass
class Visualization:
    """Meshcat on/off, HTML recording of the run, drawing rate (Hz) and pacing (0 = as fast as possible)."""

    meshcat: bool = True
    record_html: bool = True
    publish_rate: float = positive(30.0, high=1000.0)
    target_realtime_rate: float = non_negative(0.0)


def _default_plant_config() -> MultibodyPlantConfig:
    # Point contact: a hand on a wall is a sphere-box point pair. SAP's "lagged" approximation, since
    # TAMSI is deprecated in this Drake and pure "sap" adds rolling resistance to round contacts.
    # Unsampled output ports: the plant steps in a discrete update rather than an unrestricted one.
    # After each unrestricted update the simulator asks every system for its witness functions again
    # (a sixteenth of a closed-loop step's work, in the Python systems' trampolines), so stepping the
    # plant in one made that happen every step.
    return MultibodyPlantConfig(time_step=0.001, contact_model="point",
                                discrete_contact_approximation="lagged", use_sampled_output_ports=False)


@dataclasses.dataclass
class Latency:
    """When each MPC's plan takes effect after its tick (s): negative for the solve time measured on the
    tick (realistic, but timing-dependent), else this fixed delay (reproducible).

    With a fixed delay and `worker_processes`, each MPC solves its ticks in a process of its own while
    the simulation runs on to the time the plan is due (wallbounce.mpc.executors.WorkerExecutor): the same results,
    on another core. Sweeps turn it off, as their trials already use every core.

    `real_time` (the robot; `wallbounce run --real-time`): each MPC solves on the wall clock in a
    process of its own (AsyncExecutor) from the newest state whenever it is free, its plans applied
    from the first step after they arrive (the two latencies above are then unused), and a
    simulation is paced at real time. Not reproducible: the results depend on the solve times.
    `max_plan_age` and `max_draft_age` (s, positive and finite) bound how old the followed plan and
    the contact-implicit draft may be (plan age: now less the time of the state the plan started
    from) before the controller holds position with its arms retracted (control.plan_age). With
    the fixed 20 ms latencies the plans are at most 25 ms (hybrid) and 87 ms (draft) old.
    `worker_niceness` (0-19, with `real_time`): how far below the state-to-command loop the MPC
    worker processes run (added to this process's nice value), as a robot's planners run below its
    control loop: the loop then has a core whenever a state arrives, and a late plan only ages (and
    degrades, above) instead of delaying the command."""

    contact_implicit: float = -1.0
    hybrid: float = -1.0
    worker_processes: bool = True
    real_time: bool = False
    max_plan_age: float = positive(0.05)
    max_draft_age: float = positive(0.25)
    worker_niceness: int = bounded(10, low=0, high=19)


@dataclasses.dataclass
class PlantError:
    """How the simulated robot differs from its model file, which the controllers keep using (model
    mismatch): the body's mass is scaled by 1 + `body_mass_offset` (its rotational inertia with it) and
    its centre of mass moved by `body_com_offset` (m, body frame). Zero: the plant is the model."""

    body_mass_offset: float = bounded(0.0, low=-1.0, low_open=True, note="a positive mass")
    body_com_offset: list[float] = bounded(default_factory=lambda: [0.0, 0.0, 0.0], lengths=(3,))


@dataclasses.dataclass
class EstimateNoise:
    """Gaussian white noise on the plant state the controller reads (state-estimate error): standard
    deviations on every position (m or rad) and every velocity (m/s or rad/s), a new draw every
    `period` s, a function of `seed` and the time only (reproducible). Zero: no noise system."""

    position_std: float = non_negative(0.0)
    velocity_std: float = non_negative(0.0)
    period: float = bounded(0.001, low=MIN_TIME_STEP, note="a resource limit")
    seed: int = bounded(0, low=0, high=2**31 - 1)


@dataclasses.dataclass
class Scenario:
    """One experiment. Lengths in metres, times in seconds, angles in degrees where the key says so."""

    name: str = bounded("scenario", pattern=PATH_NAME, note="it names the run's output folder")
    description: str = ""
    duration: float = positive(5.0, high=MAX_DURATION, note="a resource limit")
    # Drake aborts the process (not an exception) on a non-positive stiction tolerance or a negative
    # SAP threshold. The plant's steps: the contacts and the 1 kHz controllers need 10 ms or less.
    plant: MultibodyPlantConfig = bounded(default_factory=_default_plant_config, members={
        "time_step": Bound(low=MIN_TIME_STEP, high=0.01, note="a stated limit: at most 10 ms, at least 10 us"),
        "penetration_allowance": POSITIVE, "stiction_tolerance": POSITIVE,
        "sap_near_rigid_threshold": Bound(low=0.0)})
    walls: list[Wall] = bounded(default_factory=list, max_items=MAX_ITEMS)
    # Shapes at any pose the hands may push on too (walls, in the scene: Scene.walls).
    surfaces: list[Surface] = bounded(default_factory=list, max_items=MAX_ITEMS)
    # An SDFormat (.sdf) or URDF (.urdf) file whose collision geometries, all welded to the world, are
    # surfaces too (contact.world_file), named model::link::geometry; relative to the scenario file's
    # folder (made absolute when the file is read). "": none.
    world_file: str = ""
    obstacles: list[Obstacle] = bounded(default_factory=list, max_items=MAX_ITEMS)
    initial: InitialState = dataclasses.field(default_factory=InitialState)
    pushes: list[Push] = bounded(default_factory=list, max_items=MAX_ITEMS)
    goal: Goal = dataclasses.field(default_factory=Goal)
    body_controller: BodyControllerParams = dataclasses.field(default_factory=BodyControllerParams)
    observer: ObserverParams = dataclasses.field(default_factory=ObserverParams)
    arm_controller: ArmControllerParams = dataclasses.field(default_factory=ArmControllerParams)
    contact: ContactParams = dataclasses.field(default_factory=ContactParams)
    schedule: ScheduleParams = dataclasses.field(default_factory=ScheduleParams)
    # "balance": stand at the goal with the low-level controllers only; "bilevel": the paper's Fig. 4;
    # "contact_implicit": Fig. 4 without the hybrid MPC, the CI-MPC's plan followed (paper VII-B).
    controller: str = bounded("balance", choices=CONTROLLERS)
    # False: the bi-level controller plans without walls (ball drive only): the paper's comparison.
    arm_contacts: bool = True
    planner: PlannerParams = dataclasses.field(default_factory=PlannerParams)
    contact_implicit_mpc: MpcParams = dataclasses.field(default_factory=contact_implicit_mpc_params)
    hybrid_mpc: MpcParams = dataclasses.field(default_factory=hybrid_mpc_params)
    latency: Latency = dataclasses.field(default_factory=Latency)
    plant_error: PlantError = dataclasses.field(default_factory=PlantError)
    estimate_noise: EstimateNoise = dataclasses.field(default_factory=EstimateNoise)
    visualization: Visualization = dataclasses.field(default_factory=Visualization)

    def goal_position(self) -> np.ndarray:
        return np.array(self.goal.position if self.goal.position else self.initial.position, float)


def load_scenario(path: str | Path) -> Scenario:
    """Reads, type-checks and validates a scenario file. Raises ScenarioError."""
    return parse_scenario(read_input(path, ScenarioError), source=str(path))


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """As load_scenario, for YAML text; `source` names it in errors."""
    scenario = parse_typed(text, Scenario, source, ScenarioError)
    for i, wall in enumerate(scenario.walls):
        wall.name = wall.name or f"wall_{i}"
    for i, surface in enumerate(scenario.surfaces):
        surface.name = surface.name or f"surface_{i}"
    for i, obstacle in enumerate(scenario.obstacles):
        obstacle.name = obstacle.name or f"obstacle_{i}"
    folder = Path(source).resolve().parent if source != "<string>" else Path.cwd()
    names = ([w.name for w in scenario.walls] + [s.name for s in scenario.surfaces]
             + [o.name for o in scenario.obstacles] + [s.name for s in _world_file_shapes(scenario, folder, source)])
    if len(names) != len(set(names)):
        raise ScenarioError(source, "walls/obstacles", f"names must be unique, got {names}")
    for i, surface in enumerate(scenario.surfaces):  # a relative mesh path is the scenario file's
        if surface.mesh:
            surface.mesh = str(folder / surface.mesh)
            if not Path(surface.mesh).is_file():
                raise ScenarioError(source, f"surfaces[{i}].mesh", f"no such file: {surface.mesh}")
    _check_plant_config(scenario.plant, source)
    _check_initial_clearance(scenario, source)
    return scenario


def _world_file_shapes(scenario: Scenario, folder: Path, source: str) -> tuple:
    """Makes `scenario.world_file` absolute (relative: to `folder`) and returns its shapes
    (contact.world_file.read_world_file; none without a file). Raises ScenarioError at `world_file`."""
    if not scenario.world_file:
        return ()
    scenario.world_file = str(folder / scenario.world_file)
    path = Path(scenario.world_file)
    if path.is_file() and path.stat().st_size > MAX_FILE_BYTES:
        raise ScenarioError(source, "world_file", f"is larger than {MAX_FILE_BYTES} bytes (an input-size limit)")
    try:
        return read_world_file(scenario.world_file)
    except WorldFileError as error:
        raise ScenarioError(source, "world_file", str(error)) from None


def _check_plant_config(config: MultibodyPlantConfig, source: str) -> None:
    """Drake rejects an unknown contact-model string only when the plant is built: build an empty one."""
    from pydrake.multibody.plant import AddMultibodyPlant
    from pydrake.systems.framework import DiagramBuilder

    def build_error(candidate: MultibodyPlantConfig) -> str | None:
        try:
            AddMultibodyPlant(candidate, DiagramBuilder())
        except Exception as error:
            return str(error)
        return None

    error = build_error(config)
    if error is None:
        return
    for name in ("contact_model", "discrete_contact_approximation", "contact_surface_representation"):
        if build_error(MultibodyPlantConfig(time_step=config.time_step, **{name: getattr(config, name)})):
            raise ScenarioError(source, f"plant.{name}", error)
    raise ScenarioError(source, "plant", error)


def _check_initial_clearance(s: Scenario, source: str) -> None:
    """Rejects a robot that starts touching or inside a wall or a present obstacle.

    Asks the plant's own collision geometry (built as the simulation builds it), so the check and the
    simulation cannot disagree about the robot's shape.
    """
    from wallbounce.sim.builder import build_robot_plant, set_initial_state

    if not s.walls and not s.surfaces and not s.obstacles and not s.world_file:
        return
    plant, scene_graph, diagram, instance, geometry_names = build_robot_plant(s)
    context = diagram.CreateDefaultContext()
    set_initial_state(plant, plant.GetMyMutableContextFromRoot(context), instance, s)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.0):
        names = {inspector.GetName(pair.id_A), inspector.GetName(pair.id_B)}
        obstacle = next((geometry_names[g] for g in (pair.id_A, pair.id_B) if g in geometry_names), None)
        if obstacle is not None and not _appears_later(s, obstacle):
            raise ScenarioError(source, "initial.position",
                                f"the robot starts inside or touching '{obstacle}' ({sorted(names)})")


def _appears_later(s: Scenario, name: str) -> bool:
    return any(o.name == name and o.appear_time > 0 for o in s.obstacles)
