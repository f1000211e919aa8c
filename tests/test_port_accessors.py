"""Every port of the systems that other code wires has a typed accessor, `get_NAME_input_port()` or
`get_NAME_output_port()` (as pydrake's own systems have), returning that very port."""

import re

import numpy as np
import pytest

from wallbounce.contact.geometry import Environment
from wallbounce.control.arm_controller import ArmController
from wallbounce.control.body_controller import BodyController
from wallbounce.control.estimator import SrbStateEstimator
from wallbounce.control.offset_observer import ComOffsetObserver
from wallbounce.control.plan_follower import PlanFollower
from wallbounce.hardware.diagram import CommandEncoder, CommandLimiter, RobotStateDecoder
from wallbounce.model import layout
from wallbounce.model.srb import SrbParameters
from wallbounce.mpc.contact_implicit_mpc import ContactImplicitMpc
from wallbounce.mpc.hybrid_mpc import HybridMpc
from wallbounce.mpc.latency import PlanLatency
from wallbounce.mpc.reference_planner import ReferencePlanner
from wallbounce.mpc.schedule import ContactScheduleExtractor
from wallbounce.mpc.tracking import MpcParams
from wallbounce.sim.disturbance import PushDisturbance
from wallbounce.sim.drive import MouseBallDrive
from wallbounce.sim.estimate_noise import StateNoise
from wallbounce.sim.model_plant import ModelPlant

FACTORIES = {
    "ArmController": lambda plant, instance: ArmController(plant, instance),
    "BodyController": lambda plant, instance: BodyController(plant, instance),
    "SrbStateEstimator": lambda plant, instance: SrbStateEstimator(plant, instance),
    "ComOffsetObserver": lambda plant, instance: ComOffsetObserver(SrbParameters.from_plant(plant, instance)),
    "PlanFollower": lambda plant, instance: PlanFollower(SrbParameters.from_plant(plant, instance)),
    "ContactScheduleExtractor": lambda plant, instance: ContactScheduleExtractor(),
    "PushDisturbance": lambda plant, instance: PushDisturbance(plant, instance, []),
    "MouseBallDrive": lambda plant, instance: MouseBallDrive(plant, instance),
    "StateNoise": lambda plant, instance: StateNoise(plant.num_positions(), plant.num_velocities(), 0.0, 0.0,
                                                  period=1e-3, seed=0),
    "ContactImplicitMpc": lambda plant, instance: ContactImplicitMpc(
        SrbParameters.from_plant(plant, instance), Environment([]), params=MpcParams(num_intervals=4)),
    "HybridMpc": lambda plant, instance: HybridMpc(
        SrbParameters.from_plant(plant, instance), Environment([]), params=MpcParams(rate=200.0, num_intervals=4)),
    "PlanLatency": lambda plant, instance: PlanLatency(),
    "ReferencePlanner": lambda plant, instance: ReferencePlanner(SrbParameters.from_plant(plant, instance), [0, 0], 0.0),
    "ModelPlant": lambda plant, instance: ModelPlant(lambda x, u: x, layout.HybridInput.SIZE, np.zeros(layout.STATE_SIZE)),
    "RobotStateDecoder": lambda plant, instance: RobotStateDecoder(plant, instance),
    "CommandLimiter": lambda plant, instance: CommandLimiter(np.ones(9), np.ones(9)),
    "CommandEncoder": lambda plant, instance: CommandEncoder(mode=0),
}
# An MPC's plan output is named by its role in the diagram (`draft_plan`, `plan`); `get_plan_output_port()`
# is the accessor of either.
ROLE_ACCESSORS = {("output", "draft_plan"): "get_plan_output_port"}


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_every_port_has_an_accessor_returning_it(shmoobot, name):
    plant, instance, _ = shmoobot
    system = FACTORIES[name](plant, instance)
    ports = [("input", system.get_input_port(i)) for i in range(system.num_input_ports())]
    ports += [("output", system.get_output_port(i)) for i in range(system.num_output_ports())]
    assert ports
    for kind, port in ports:
        named = f"get_{port.get_name()}_{kind}_port"
        accessor = getattr(system, named, None) or getattr(system, ROLE_ACCESSORS.get((kind, port.get_name()), named), None)
        assert accessor is not None, f"{name} has no get_{port.get_name()}_{kind}_port()"
        got = accessor()
        assert got.get_name() == port.get_name() and got.get_index() == port.get_index()
    # And no accessor names a port the system does not have.
    accessors = [m for m in dir(system) if re.fullmatch(r"get_\w+_(input|output)_port", m)]
    assert len(accessors) == len(ports)
