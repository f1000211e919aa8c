"""Running a scenario: simulate its diagram, record it in Meshcat, and write what happened to disk.

`run_scenario` writes into its output directory:
  signals.npz      the run's signals every 5 ms: pose, lean, hands, forces, modes, MPCs (wallbounce.sim.signals),
  summary.json     what the run did and whether it failed, computed from them (wallbounce.sim.summary),
  recording.html   the self-contained Meshcat recording (opens offline in a browser),
  diagram.dot      the diagram's Graphviz source down to the controller's systems, and diagram.svg where
                   Graphviz's `dot` is installed.
"""

import logging
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from wallbounce.model.robot import END_EFFECTOR_BODIES
from wallbounce.mpc.executors import AsyncExecutor
from wallbounce.mpc.system import STAT_SOLVE_TIME
from wallbounce.sim.builder import (
    SimulationDiagram,
    build_simulation_diagram,
    hide_obstacles_until_they_appear,
    reveal_obstacle,
    set_initial_state,
)
from wallbounce.sim.contact_monitor import ContactMonitor
from wallbounce.sim.scenario import Scenario
from wallbounce.sim.signals import SAMPLE_PERIOD, SIGNALS_FILE, SignalRecorder, lean_angle, save_signals
from wallbounce.sim.summary import CONTACT_FORCE_LIMIT, RunSummary, summarize, write_summary

_log = logging.getLogger("wallbounce.simulation")

# A robot leaning this far is on the floor; going on would only reach the body's pitch singularity
# (ZYX angles at 90 degrees) and blow the simulation up, so the run stops there.
STOP_LEAN = math.radians(60.0)
# How deep diagram.dot draws nested diagrams: 2 opens the controller's diagram (estimator, MPCs,
# planner, followers) beside the plant, so the bi-level stack is not one opaque box.
DIAGRAM_DEPTH = 2


class ScenarioRun:
    """One simulation of a scenario, stepped in SAMPLE_PERIOD increments so the run can be observed;
    `signals()` is what it recorded (the arrays of wallbounce.sim.signals)."""

    def __init__(self, scenario: Scenario, meshcat: Meshcat | None = None):
        self.scenario = scenario
        self.meshcat = meshcat
        self.system: SimulationDiagram = build_simulation_diagram(scenario, meshcat)
        self.simulator = Simulator(self.system.diagram)
        # In real time (latency.real_time) the MPCs solve on the wall clock: the simulation keeps pace with it.
        self.simulator.set_target_realtime_rate(
            1.0 if scenario.latency.real_time else scenario.visualization.target_realtime_rate)
        self.context = self.simulator.get_mutable_context()
        world = self.system.world
        self.plant, self.instance = world.plant, world.instance
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        set_initial_state(self.plant, self.plant_context, self.instance, scenario)
        self._hidden = hide_obstacles_until_they_appear(world, self.context)
        self._appear = sorted((o.appear_time, o.name) for o in world.scene.obstacles if o.name in self._hidden)
        self._contact_port = self.plant.get_contact_results_output_port()
        self._inspector = world.scene_graph.model_inspector()
        self.probe_names = ["ball", *END_EFFECTOR_BODIES]
        self._probes = [self.plant.GetBodyByName(n, self.instance) for n in self.probe_names]
        # Collision geometry -> arm (0 left, 1 right), to sum each hand's contact force.
        self._hand_of = {g: arm for arm, body in enumerate(self._probes[1:])
                         for g in self.plant.GetCollisionGeometriesForBody(body)}
        self._pair_index: dict = {}  # (GeometryId, GeometryId) -> index in the recorder's contact_pairs
        # Every plant step's contacts (the largest force of each pair, the hands' touch-downs), for the summary.
        self.contact_monitor = ContactMonitor(
            self.plant, {g: (END_EFFECTOR_BODIES[arm], self._probes[1 + arm]) for g, arm in self._hand_of.items()},
            self._inspector.GetName, CONTACT_FORCE_LIMIT)
        self._mpcs = [(name, getattr(self.system, name)) for name in ("contact_implicit_mpc", "hybrid_mpc")
                      if getattr(self.system, name) is not None]
        self.recorder = SignalRecorder(name for name, _ in self._mpcs)
        self.stopped_at: float | None = None
        self._lean = 0.0  # at the newest sample, rad
        # Called with no arguments after each sample (every SAMPLE_PERIOD, and at the start): what a
        # script records beyond `signals()`, read from `self.context` there.
        self.observers: list = []

    def signals(self) -> dict[str, np.ndarray]:
        """The samples so far as the arrays of a signals file (wallbounce.sim.signals)."""
        return self.recorder.arrays()

    def _set_obstacle_visible(self, name: str, visible: bool, time_in_recording: float) -> None:
        if self.meshcat is not None:
            self.meshcat.SetProperty(f"visualizer/{name}", "visible", visible, time_in_recording)

    def _sample(self, last: bool = False) -> None:
        """Records one sample. The MPCs' counters are those of the ticks solved so far, without waiting
        for a worker process (which would stall the simulation); the run's last sample, at its end
        (`last`) or at the fall that stops it, waits, so that it holds every tick of the run."""
        t = self.context.get_time()
        q = self.plant.GetPositions(self.plant_context, self.instance)
        self._lean = lean_angle(q[3], q[4])
        wait = last or self._lean > STOP_LEAN
        v = self.plant.GetVelocities(self.plant_context, self.instance)
        results = self._contact_port.Eval(self.plant_context)
        hand_contact = np.zeros((2, 3))
        max_force, max_pair, max_depth, deepest = 0.0, -1, 0.0, -1
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            pair = info.point_pair()
            force_on_b = info.contact_force()
            force = float(np.linalg.norm(force_on_b))
            for geometry, sign in ((pair.id_A, -1.0), (pair.id_B, 1.0)):
                if geometry in self._hand_of:
                    hand_contact[self._hand_of[geometry]] += sign * force_on_b
            if force > max_force or pair.depth > max_depth:
                index = self._pair(pair.id_A, pair.id_B)
                if force > max_force:
                    max_force, max_pair = force, index
                if pair.depth > max_depth:
                    max_depth, deepest = float(pair.depth), index
        follower = self.system.plan_follower
        commanded, modes = np.zeros((2, 3)), np.zeros(2, bool)
        if follower is not None:
            commanded = follower.GetOutputPort("contact_force").Eval(
                follower.GetMyContextFromRoot(self.context)).reshape(2, 3)
            extractor = self.system.schedule_extractor
            if extractor is not None:  # none when the contact-implicit MPC's plan is followed directly
                schedule = extractor.GetOutputPort("contact_schedule").Eval(extractor.GetMyContextFromRoot(self.context))
                modes = schedule.modes_at([t])[0]
        positions = np.array([self.plant.EvalBodyPoseInWorld(self.plant_context, body).translation()
                              for body in self._probes])
        env = self.system.world.environment
        distance = (np.asarray(env.signed_distance(positions), float) if env.walls else
                    np.full(len(self._probes), math.inf))
        memories = [(mpc.memory if wait else mpc.solved_memory)(mpc.GetMyContextFromRoot(self.context))
                    for _, mpc in self._mpcs]
        self.recorder.append(
            time=t, base_position=q[:5].copy(), base_velocity=v[:5].copy(), lean=self._lean,
            push_force=self.system.push.force_at(t), hand_position=positions[1:],
            commanded_hand_force=commanded, hand_contact_force=hand_contact, contact_mode=modes,
            wall_distance=distance, max_contact_force=max_force, max_force_pair=max_pair,
            max_penetration=max_depth, deepest_pair=deepest,
            mpc_ticks=[m.ticks for m in memories], mpc_failures=[m.failures for m in memories],
            mpc_rejected=[m.rejected for m in memories], mpc_relaxed=[m.relaxed for m in memories],
            mpc_max_relaxation=[m.max_relaxation for m in memories],
            mpc_solve_time=[m.statistics[STAT_SOLVE_TIME] for m in memories],
            mpc_total_solve_time=[m.total_solve_time for m in memories])
        for observer in self.observers:
            observer()

    def _pair(self, id_a, id_b) -> int:
        key = (id_a, id_b)
        if key not in self._pair_index:
            self._pair_index[key] = self.recorder.pair_index(self._inspector.GetName(id_a),
                                                             self._inspector.GetName(id_b))
        return self._pair_index[key]

    def run(self, progress: bool = False) -> RunSummary:
        for name in self._hidden:
            self._set_obstacle_visible(name, False, 0.0)
        mpcs = [mpc for mpc in (self.system.contact_implicit_mpc, self.system.hybrid_mpc)
                if mpc is not None and isinstance(mpc.executor(), AsyncExecutor)]
        executors = [mpc.executor() for mpc in mpcs]
        root = self.simulator.get_context()
        # The asynchronous workers up, and through their first solve from the initial state, before
        # the clock starts (seconds: see AsyncExecutor.warm_up).
        for mpc in mpcs:
            mpc.executor().warm_up(mpc.tick_inputs(mpc.GetMyContextFromRoot(root)))
        try:
            return self._run(progress)
        finally:
            for executor in executors:
                executor.close()

    def _install_contact_monitor(self) -> None:
        """The contact monitor as the simulator's monitor, calling first any monitor a caller set."""
        other, contacts = self.simulator.get_monitor(), self.contact_monitor
        if other is None:
            self.simulator.set_monitor(contacts)
            return

        def both(root_context):
            status = other(root_context)
            contacts(root_context)
            return status
        self.simulator.set_monitor(both)

    def _run(self, progress: bool) -> RunSummary:
        s = self.scenario
        self._install_contact_monitor()
        self.simulator.Initialize()
        start = time.perf_counter()
        last_report = start
        self._sample()
        steps = int(round(s.duration / SAMPLE_PERIOD))
        for k in range(1, steps + 1):
            t = k * SAMPLE_PERIOD
            while self._appear and self._appear[0][0] <= t:
                appear_time, name = self._appear.pop(0)
                self.simulator.AdvanceTo(appear_time)
                reveal_obstacle(self.system.world, self.context, self._hidden[name])
                self._set_obstacle_visible(name, True, appear_time)
                _log.info("obstacle %s appears at t = %.3f s", name, appear_time)
            self.simulator.AdvanceTo(t)
            self._sample(last=k == steps)
            if self._lean > STOP_LEAN:
                self.stopped_at = t
                _log.warning("the robot fell (lean above %.0f deg) at t = %.3f s; run stopped",
                             math.degrees(STOP_LEAN), t)
                break
            now = time.perf_counter()
            if progress and now - last_report > 2.0:
                last_report = now
                print(f"  t = {t:5.2f} / {s.duration:.2f} s  ({t / (now - start):.2f}x real time)",
                      file=sys.stderr, flush=True)
        return summarize(s, self.signals(), time.perf_counter() - start, self.stopped_at, self.probe_names,
                         self.contact_monitor)


def run_scenario(scenario: Scenario, output_dir: Path, meshcat: Meshcat | None = None,
                 progress: bool = True) -> RunSummary:
    """Simulates `scenario`, records it (when Meshcat is on) and writes the files listed above."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    vis = scenario.visualization
    if meshcat is None and vis.meshcat:
        meshcat = Meshcat()
    if meshcat is not None:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
        # From behind and to the side of the start, so a wall ahead and the arms both show.
        start = np.array([*scenario.initial.position, 0.6])
        meshcat.SetCameraPose(camera_in_world=start + [-1.8, -2.2, 1.0], target_in_world=start + [0.4, 0.0, 0.0])
    run = ScenarioRun(scenario, meshcat)
    recording = meshcat is not None and vis.record_html
    if recording:
        run.system.visualizer.StartRecording(False)
    summary = run.run(progress=progress)
    save_signals(output_dir / SIGNALS_FILE, run.signals())
    write_diagram(run.system.diagram, output_dir)
    if recording:
        run.system.visualizer.StopRecording()
        run.system.visualizer.PublishRecording()
        html = output_dir / "recording.html"
        html.write_text(meshcat.StaticHtml())
        summary.html = str(html)
    write_summary(output_dir / "summary.json", summary)
    return summary


def write_diagram(diagram, output_dir: Path) -> None:
    """diagram.dot always (nested diagrams to DIAGRAM_DEPTH); diagram.svg when Graphviz's `dot` is on the PATH."""
    dot = output_dir / "diagram.dot"
    dot.write_text(diagram.GetGraphvizString(max_depth=DIAGRAM_DEPTH))
    if shutil.which("dot"):
        subprocess.run(["dot", "-Tsvg", str(dot), "-o", str(output_dir / "diagram.svg")],
                       check=False, timeout=60)
