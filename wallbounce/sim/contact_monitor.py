"""ContactMonitor: what every plant step's contacts did, read from the plant's contact results.

A run's signals sample every 5 ms, so an impact, a spike of one or two plant steps, is caught or
missed; this monitor, a Simulator monitor called after every simulator step (each plant step, 1 ms),
misses none. It keeps the largest contact force of each geometry pair, and every touch-down of a
hand: a pair holding one of the hand's geometries that was not in contact at the step before,
with the speed at which the hand met the other geometry: the hand's velocity in the state of the
pair's first step (the velocity it arrived with: no contact has acted on it yet) along the pair's
normal, towards the other geometry (taken as still: a wall, an obstacle, the floor). Not the
pair's separation_speed, which the discrete contact solver gives after the step's contact impulse.
The plant must not sample its output ports (MultibodyPlantConfig.use_sampled_output_ports false,
as the scenarios' plants): its contact results are then those of the step from the state it holds,
whose velocities are the arrival's; sampled, they would be the last step's, after the impulse.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import EventStatus


class ContactMonitor:
    """Call with the root context after each simulator step (Simulator.set_monitor, or from a monitor
    of one's own). `hands`: {collision GeometryId: (the hand's name, its Body)}; `names`: a
    GeometryId's name (SceneGraphInspector.GetName).

    After a run: `max_forces` {"A|B" (the pair's geometry names, sorted): the largest force of any
    step, N}, `touch_downs` [{"time" (s), "hand", "pair", "normal_speed" (m/s)}], in time order, and
    `first_over_limit`: the first step's contact whose force exceeded `force_limit` (N),
    {"time" (s), "pair" ("A|B"), "force" (N)}, or None."""

    def __init__(self, plant: MultibodyPlant, hands: dict, names, force_limit: float = np.inf):
        if plant.has_sampled_output_ports():
            raise ValueError("ContactMonitor needs a plant without sampled output ports (see the module docstring)")
        self._plant = plant
        self._port = plant.get_contact_results_output_port()
        self._hand_of = dict(hands)
        self._names = names
        self._pair_names: dict = {}
        self._touching: set = set()  # the hand pairs (GeometryId, GeometryId) in contact at the last step
        self.max_forces: dict[str, float] = {}
        self.touch_downs: list[dict] = []
        self._force_limit = float(force_limit)
        self.first_over_limit: dict | None = None

    def _name(self, a, b) -> str:
        key = (a, b)
        if key not in self._pair_names:
            self._pair_names[key] = "|".join(sorted((self._names(a), self._names(b))))
        return self._pair_names[key]

    def __call__(self, root_context) -> EventStatus:
        context = self._plant.GetMyContextFromRoot(root_context)
        results = self._port.Eval(context)
        touching = set()
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            pair = info.point_pair()
            a, b = pair.id_A, pair.id_B
            name = self._name(a, b)
            force = float(np.linalg.norm(info.contact_force()))
            if force > self.max_forces.get(name, -1.0):
                self.max_forces[name] = force
            if force > self._force_limit and self.first_over_limit is None:
                self.first_over_limit = {"time": root_context.get_time(), "pair": name, "force": force}
            hand = self._hand_of.get(a, self._hand_of.get(b))
            if hand is not None:
                touching.add((a, b))
                if (a, b) not in self._touching:
                    name_of_hand, body = hand
                    velocity = self._plant.EvalBodySpatialVelocityInWorld(context, body).translational()
                    # nhat_BA_W points from B into A: towards the other geometry when the hand is B.
                    towards = pair.nhat_BA_W if b in self._hand_of else -pair.nhat_BA_W
                    self.touch_downs.append({"time": root_context.get_time(), "hand": name_of_hand, "pair": name,
                                             "normal_speed": float(velocity @ towards)})
        self._touching = touching
        return EventStatus.Succeeded()

    def max_hand_force(self) -> float:
        """The largest force of any step on a hand, N (0 with none)."""
        hands = {self._names(g) for g in self._hand_of}  # geometry names
        return max((f for pair, f in self.max_forces.items() if hands & set(pair.split("|"))), default=0.0)

    def max_touch_down_speed(self) -> float:
        """The largest normal speed of any touch-down, m/s (0 with none)."""
        return max((t["normal_speed"] for t in self.touch_downs), default=0.0)
