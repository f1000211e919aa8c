"""The inverse mouse-ball drive (IMBD): drive torques on the ball, and their reaction on the body."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import BasicVector, LeafSystem

from wallbounce.cache import PlantKinematics
from wallbounce.robot import RobotIndices
from wallbounce.safety import NonFiniteGuard


class MouseBallDrive(LeafSystem):
    """Maps the IMBD's torque on the ball to the plant's ball actuators and the body's reaction.

    The drive's rollers, fixed to the body, turn the ball with a torque `tau_b` and feel `-tau_b`
    themselves. The ball rolls without slip (omega_ball = (-vy, vx) / r), so by virtual work `tau_b`
    is a force (tau_y / r, -tau_x / r) on the ball_x / ball_y joints, which the model's ball actuators
    carry; the reaction `-tau_b` on the body maps through the body's angular-velocity Jacobian to
    generalized forces, applied through the plant's applied-generalized-force input.

    Input ports:
      ball_torque (2): drive torque on the ball about world x and y, N m.
      plant_state (nq + nv): the plant's state.
    Output ports:
      ball_actuation (2): forces on the ball_x, ball_y actuators, N (= tau / r).
      body_reaction (nv): generalized forces of -tau_b on the body.
    A non-finite torque or state gives zero on both outputs (logged and counted in `guard.count`).
    `kinematics`: the plant context it computes kinematics in, shared with the other systems of the
    controller (cache.PlantKinematics); default: one of its own.
    """

    def __init__(self, plant: MultibodyPlant, instance: ModelInstanceIndex, kinematics: PlantKinematics | None = None):
        super().__init__()
        self._plant = plant
        self._kinematics = kinematics or PlantKinematics(plant)
        self._body_frame = plant.GetBodyByName("body", instance).body_frame()
        self._world_frame = plant.world_frame()
        self._indices = RobotIndices.from_plant(plant, instance)
        self.guard = NonFiniteGuard("MouseBallDrive")
        nx = plant.num_multibody_states()
        self._ball_torque = self.DeclareVectorInputPort("ball_torque", 2)
        self._state = self.DeclareVectorInputPort("plant_state", nx)
        self.DeclareVectorOutputPort("ball_actuation", 2, self._calc_ball_actuation)
        self.DeclareVectorOutputPort("body_reaction", plant.num_velocities(), self._calc_body_reaction)

    def _calc_ball_actuation(self, context, output: BasicVector):
        tau = self._ball_torque.Eval(context)
        if not self.guard.check(ball_torque=tau):
            output.SetFromVector(np.zeros(2))
            return
        r = self._indices.ball_radius
        output.SetFromVector(np.array([tau[1] / r, -tau[0] / r]))

    def _calc_body_reaction(self, context, output: BasicVector):
        tau = np.zeros(3)
        tau[:2] = self._ball_torque.Eval(context)
        state = self._state.Eval(context)
        if not self.guard.check(ball_torque=tau, plant_state=state):
            output.SetFromVector(np.zeros(self._plant.num_velocities()))
            return
        world = self._world_frame
        J_w = self._plant.CalcJacobianAngularVelocity(
            self._kinematics.at(state), JacobianWrtVariable.kV, self._body_frame, world, world)
        output.SetFromVector(-J_w.T @ tau)
