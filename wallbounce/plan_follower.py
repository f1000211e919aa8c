"""From the hybrid MPC's plan to the low-level controllers' desired values (paper Fig. 4), with the
plan's solve latency modelled."""

import dataclasses
import fractions
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from wallbounce import layout, srb
from wallbounce.body_controller import (D_LEAN, D_LEAN_RATE, D_POSITION, D_VELOCITY, D_YAW, D_YAW_RATE,
                                        DESIRED_SIZE, heading_frame_lean, standing_still, to_heading)
from wallbounce.cache import declare_cached_vector_output, declare_object_cache
from wallbounce.mpc_common import STAT_SOLVE_TIME
from wallbounce.mpc_worker import PendingPlan
from wallbounce.plan import Plan
from wallbounce.robot import NOMINAL_ARM_POSITIONS


def com_lean(euler: np.ndarray, com_B: np.ndarray) -> np.ndarray:
    """The CoM's lean (forward, right) in the heading frame, rad, for ZYX angles (3,): BodyController's
    lean, from a body orientation instead of a plant state."""
    x, y, z = (srb.rotation_zyx_one(euler) @ com_B).tolist()
    return np.array(heading_frame_lean(*to_heading(math.cos(euler[0]), math.sin(euler[0]), x, y), z))


class PlanFollower(LeafSystem):
    """Reads the plan at the current time into desired values for BodyController and ArmController.

    Input ports:
      plan (abstract Plan): an MPC's plan: the hybrid MPC's, or the contact-implicit MPC's alone.
      x (16): the MPC state, for the fallback.
    Output ports:
      desired_state (10): BodyController's desired_state (position, velocity, CoM lean and its rate,
        yaw, yaw rate) from the plan's state at t.
      desired_arm_positions (6): the plan's q_j at t, rad.
      contact_force (6): the plan's wall force on each hand at t, held over each stage (world, N).
      drive_force (3): the plan's f_IMBD at t (its input's drive force on the ball, world N, and yaw
        torque, N m), held over each stage.
    With no plan covering t (none yet, or one that ended more than `stale_after` s ago), or a
    non-finite one, the outputs are the safe fallback: stand where x is, arms nominal, no force.
    """

    def __init__(self, model: srb.SrbParameters, stale_after: float = 0.1):
        super().__init__()
        self._model = model
        self._stale_after = stale_after
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(Plan.empty()))
        self._x = self.DeclareVectorInputPort("x", layout.STATE_SIZE)
        # One evaluation of the plan per time step, shared by the three outputs.
        self._values = declare_object_cache(self, "desired values", _Desired, self._calc_values,
                                            {self.all_input_ports_ticket(), self.time_ticket()})
        declare_cached_vector_output(self, "desired_state", DESIRED_SIZE, self._values, "state")
        declare_cached_vector_output(self, "desired_arm_positions", 6, self._values, "arm_positions")
        declare_cached_vector_output(self, "contact_force", 6, self._values, "contact_force")
        declare_cached_vector_output(self, "drive_force", 3, self._values, "drive_force")

    def _usable_plan(self, context) -> Plan | None:
        plan = self._plan.Eval(context) if self._plan.HasValue(context) else None
        t = context.get_time()
        if plan is None or plan.num_knots == 0 or t > plan.end_time + self._stale_after:
            return None
        if not plan.is_finite:
            return None
        return plan

    def _calc_values(self, context, values):
        plan = self._usable_plan(context)
        if plan is None:
            x = self._x.Eval(context)
            position = x[layout.POSITION] if np.all(np.isfinite(x)) else np.zeros(2)
            yaw = x[layout.YAW] if np.isfinite(x[layout.YAW]) else 0.0
            values.state = standing_still(position, yaw)
            values.arm_positions = NOMINAL_ARM_POSITIONS.copy()
            values.contact_force = np.zeros(6)
            values.drive_force = np.zeros(3)
            return
        t = context.get_time()
        x = plan.state_at(t)
        qdot = srb.base_velocity_one(self._model, x)
        desired = np.zeros(DESIRED_SIZE)
        desired[D_POSITION] = x[layout.POSITION]
        desired[D_VELOCITY] = qdot[:2]
        desired[D_LEAN] = com_lean(x[layout.EULER], self._model.com_B)
        desired[D_LEAN_RATE] = qdot[3:5]
        desired[D_YAW] = x[layout.YAW]
        desired[D_YAW_RATE] = qdot[2]
        values.state = desired
        values.arm_positions = x[layout.ARM_POSITIONS]
        values.contact_force = plan.held_contact_force_at(t).ravel()
        values.drive_force = plan.input_at(t)[layout.HybridInput.IMBD]  # both MPCs' inputs start with it


class _Desired:
    """Cached outputs of one PlanFollower evaluation."""

    def __init__(self):
        self.state = np.zeros(DESIRED_SIZE)
        self.arm_positions = NOMINAL_ARM_POSITIONS.copy()
        self.contact_force = np.zeros(6)
        self.drive_force = np.zeros(3)


def latency_poll_period(mpc_period: float, latency: float, finest: float = 1e-3) -> float:
    """How often a PlanLatency must look at an MPC's plans to release each one exactly `latency` s after
    its tick: the longest period dividing both the MPC's period and the latency (1/150 s for 15 Hz and
    20 ms, 5 ms for 200 Hz and 20 ms). `finest` (s) when that would be shorter, or the latency is not
    fixed (negative)."""
    if latency <= 0:
        return finest
    a, b = (fractions.Fraction(v).limit_denominator(1_000_000) for v in (mpc_period, latency))
    common = fractions.Fraction(math.gcd(a.numerator * b.denominator, b.numerator * a.denominator),
                                a.denominator * b.denominator)
    return float(common) if common >= finest else finest


class PlanLatency(LeafSystem):
    """Passes each new plan on only once its solve time has elapsed after the tick that made it, so a
    simulation sees plans as late as the solver delivers them.

    Input ports:
      plan (abstract Plan): an MPC's plan output (a PendingPlan too, from an MPC solving in a worker).
      statistics (8): that MPC's statistics (the solve time, s, of its latest tick; read only when
        the latency is measured).
    Output port:
      delayed_plan (abstract Plan): the newest plan whose release time has passed.
    Abstract state: a _Released (plans waiting with their release times, the plan released, the newest
    plan's start time: a plan is new when it starts later). Checked every `period`
    (`latency_poll_period` gives the longest exact one for a fixed latency).
    `fixed_latency` (s), when set, replaces the measured solve time.
    """

    def __init__(self, period: float = 1e-3, fixed_latency: float | None = None):
        super().__init__()
        self._fixed = fixed_latency
        self._plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(Plan.empty()))
        self._statistics = self.DeclareVectorInputPort("statistics", 8)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Released()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        # The output changes with the state only: not recomputed as time advances between updates.
        self.DeclareAbstractOutputPort("delayed_plan", lambda: AbstractValue.Make(Plan.empty()), self._output,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        previous = context.get_abstract_state(self._state).get_value()
        waiting, released, newest = previous.waiting, previous.released, previous.newest
        plan = self._plan.Eval(context)
        # A PendingPlan (an MPC solving in a worker) is queued by its tick's time, unopened: it is
        # waited for only when due.
        pending = isinstance(plan, PendingPlan)
        if (pending or plan.num_knots) and plan.start_time > newest:
            newest = plan.start_time
            latency = self._fixed if self._fixed is not None else float(self._statistics.Eval(context)[STAT_SOLVE_TIME])
            waiting = waiting + ((plan.start_time + latency, plan),)
        now = context.get_time()
        due = [p for release, p in waiting if release <= now + 1e-12]
        if due:
            newest_due = due[-1].result() if isinstance(due[-1], PendingPlan) else due[-1]
            if newest_due.num_knots:  # a pending tick can end with no plan: its MPC had none yet
                released = newest_due
        waiting = tuple((release, p) for release, p in waiting if release > now + 1e-12)
        state.get_mutable_abstract_state(self._state).set_value(_Released(waiting, released, newest))

    def _output(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().released)


@dataclasses.dataclass(frozen=True)
class _Released:
    """PlanLatency's abstract state. A value, as its plans are: Drake's copies of it around every
    update share it instead of deep-copying the plans' tuples (11 us a copy, four copies a step)."""

    waiting: tuple = ()  # ((release time (s), plan), ...), oldest first
    released: Plan = dataclasses.field(default_factory=Plan.empty)
    newest: float = -np.inf  # start time of the newest plan seen, s

    def __deepcopy__(self, memo) -> "_Released":
        return self
