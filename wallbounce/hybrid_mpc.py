"""The hybrid MPC (paper VI-A): with the contact schedule fixed, refines the draft into a plan that
satisfies hard contact constraints.

Over N intervals of dt = horizon / N:
    min  sum_k 0.5 |W_x (x_k - x_ref,k)|^2 + 0.5 |W_u u_k|^2 + 0.5 |c W_x (x_N - x_ref,N)|^2
    s.t. x_0 = x(t), x_{k+1} = x_k + dt f(x_k, u_k)               (SRB dynamics, eq. 17)
         for each arm and knot k < N, the rows of hybrid_contact in the knot's mode:
           closed (eq. 14): hand still and on the wall, pushing, inside the friction pyramid;
           open (eq. 15): no force, not inside the wall;
         input limits, arm joint limits.
At knot 0 the state is the measurement, so its hand-gap and hand-velocity rows are left free (a
contact the schedule opens now cannot be asked to have begun already). A schedule change only
rewrites bounds: the program is never rebuilt.
"""

import numpy as np
from pydrake.common.value import AbstractValue

from wallbounce import hybrid_contact, layout, srb
from wallbounce.contact_params import ContactParams
from wallbounce.derivatives import complex_step_jacobian
from wallbounce.environment import Environment
from wallbounce.layout import ContactImplicitInput, HybridInput
from wallbounce.mpc_common import MpcParams, MpcSystem
from wallbounce.plan import Plan
from wallbounce.schedule import ContactSchedule
from wallbounce.trajectory_optimization import TrajectoryProblem

STATE_SCALE = np.array([10, 10, 3, 3, 3, 0.5, 0.5, 0.5, 0.1, 0.1, *[0.5] * 6], float)
INPUT_SCALE = np.array([50, 50, 3, *[20.0] * 6, *[2.0] * 6], float)
ROWS = hybrid_contact.CONSTRAINT_ROWS


class HybridProblem(TrajectoryProblem):
    """The hybrid MPC's optimal control problem (see the module docstring)."""

    num_states = layout.STATE_SIZE
    num_inputs = HybridInput.SIZE
    num_stage_residuals = layout.STATE_SIZE + HybridInput.SIZE
    num_terminal_residuals = layout.STATE_SIZE
    num_path_constraints = layout.NUM_ARMS * ROWS
    state_scale = STATE_SCALE
    input_scale = INPUT_SCALE

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams,
                 params: MpcParams):
        self.model, self.environment, self.contact, self.params = model, environment, contact, params
        self.num_intervals = N = params.num_intervals
        self.dt = params.dt
        w = params.weights
        self._state_weights = w.state_weights()
        self._input_weights = np.empty(self.num_inputs)
        self._input_weights[0:2] = 1 / w.imbd_force
        self._input_weights[2] = 1 / w.yaw_torque
        self._input_weights[HybridInput.CONTACT_FORCE] = 1 / contact.max_normal_force
        self._input_weights[HybridInput.JOINT_VELOCITY] = 1 / w.joint_velocity
        self._reference = np.zeros((N + 1, self.num_states))
        self._input_bounds = hybrid_contact.input_bounds(model)
        lower_x = np.full(self.num_states, -np.inf)
        upper_x = np.full(self.num_states, np.inf)
        lower_x[layout.ARM_POSITIONS], upper_x[layout.ARM_POSITIONS] = model.arm_position_limits.T
        self._state_bounds = (lower_x, upper_x)
        self._mode_bounds = {closed: hybrid_contact.bounds(closed, contact) for closed in (False, True)}
        self.modes = np.zeros((N, layout.NUM_ARMS), bool)
        # Constant Jacobians of the (linear) tracking residuals.
        nx, nu = self.num_states, self.num_inputs
        self._rx = np.concatenate([np.diag(self._state_weights), np.zeros((nu, nx))])
        self._ru = np.concatenate([np.zeros((nx, nu)), np.diag(self._input_weights)])

    def set_reference(self, states: np.ndarray) -> None:
        self._reference = np.asarray(states, float)

    def set_schedule(self, schedule: ContactSchedule, knot_times: np.ndarray) -> None:
        """Modes of the N stage knots from the schedule (closed where an interval covers the knot)."""
        self.modes = schedule.modes_at(knot_times[:-1])

    def dynamics(self, x, u):
        f, (A, B) = complex_step_jacobian(lambda xx, uu: srb.dynamics(self.model, xx, uu), x, u)
        return x + self.dt * f, np.eye(self.num_states) + self.dt * A, self.dt * B

    def stage_residuals(self, x, u):
        n = x.shape[0]
        r = np.concatenate([(x - self._reference[:n]) * self._state_weights, u * self._input_weights], axis=1)
        return r, np.broadcast_to(self._rx, (n, *self._rx.shape)), np.broadcast_to(self._ru, (n, *self._ru.shape))

    def evaluate(self, x, u):
        n = x.shape[0]
        r = np.concatenate([(x - self._reference[:n]) * self._state_weights, u * self._input_weights], axis=1)
        return x + self.dt * srb.dynamics(self.model, x, u), r

    def terminal_residuals(self, x):
        weights = self.params.weights.terminal_factor * self._state_weights
        return (x - self._reference[-1]) * weights, np.diag(weights)

    def _rows(self, x, u):
        return hybrid_contact.constraint_values(self.model, self.contact, self.environment, x, u).reshape(
            x.shape[0], -1)

    def path_constraints(self, x, u):
        g, (Gx, Gu) = complex_step_jacobian(self._rows, x, u)
        return g, Gx, Gu

    def path_bounds(self):
        lower = np.empty((self.num_intervals, self.num_path_constraints))
        upper = np.empty_like(lower)
        for arm in range(layout.NUM_ARMS):
            columns = slice(arm * ROWS, (arm + 1) * ROWS)
            for closed in (False, True):
                knots = self.modes[:, arm] == closed
                lower[knots, columns], upper[knots, columns] = self._mode_bounds[closed]
        # Knot 0 is the measured state: its hands are where they are.
        for arm in range(layout.NUM_ARMS):
            for row in (*range(hybrid_contact.VELOCITY.start, hybrid_contact.VELOCITY.stop), hybrid_contact.GAP):
                lower[0, arm * ROWS + row], upper[0, arm * ROWS + row] = -np.inf, np.inf
        return lower, upper

    def input_bounds(self):
        return self._input_bounds

    def state_bounds(self):
        return self._state_bounds

    def violations(self, x, u) -> np.ndarray:
        """How far each knot's contact rows are outside their bounds, (N, 2, ROWS)."""
        lower, upper = self.path_bounds()
        return hybrid_contact.violation(self._rows(x[:-1], u), lower, upper).reshape(-1, layout.NUM_ARMS, ROWS)


class HybridMpc(MpcSystem):
    """The hybrid MPC as a LeafSystem, updated at `params.rate` (200 Hz by default in the bi-level
    controller; MpcParams' own default rate is the contact-implicit one, so pass rate=200).

    Input ports:
      x (16): the MPC state (wallbounce.layout).
      reference (abstract Reference): full-state reference trajectory.
      contact_schedule (abstract ContactSchedule): closed intervals per arm (ContactScheduleExtractor).
      draft_plan (abstract Plan): the contact-implicit MPC's plan, the warm start when the schedule
        changes. Unconnected: the shifted previous plan is always the warm start.
    Output ports:
      plan (abstract Plan): knot times, states, inputs u (15, layout.HybridInput), the contact force
        on each hand (world, N), its normal part, the hand positions.
      statistics (8): see MpcSystem.
    """

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams | None = None,
                 params: MpcParams | None = None):
        params = params or MpcParams(rate=200.0)
        self.contact = contact or ContactParams()
        super().__init__(HybridProblem(model, environment, self.contact, params), params, "plan")
        self.set_name("hybrid_mpc")
        self._schedule = self.DeclareAbstractInputPort("contact_schedule", AbstractValue.Make(ContactSchedule()))
        self._draft = self.DeclareAbstractInputPort("draft_plan", AbstractValue.Make(Plan.empty()))

    def prepare(self, context, x0, times):
        schedule = self._schedule.Eval(context) if self._schedule.HasValue(context) else ContactSchedule()
        self.problem.set_schedule(schedule, times)

    def warm_start(self, context, memory, times, x0):
        """The draft plan when the schedule changed (or at the first solve), else the previous plan."""
        schedule = self._schedule.Eval(context) if self._schedule.HasValue(context) else ContactSchedule()
        changed = memory.schedule is None or schedule != memory.schedule
        memory.schedule = schedule
        draft = self._draft.Eval(context) if self._draft.HasValue(context) else None
        if changed and draft is not None and draft.num_knots:
            return draft_as_hybrid_guess(draft, times)
        return super().warm_start(context, memory, times, x0)

    def make_plan(self, times, states, inputs) -> Plan:
        return make_hybrid_plan(self.problem, times, states, inputs)


def draft_as_hybrid_guess(draft: Plan, times: np.ndarray):
    """(states, inputs) from a contact-implicit plan: its states, and hybrid inputs made of its drive
    force, joint rates and soft contact forces."""
    states = np.array([draft.state_at(t) for t in times])
    inputs = np.zeros((len(times) - 1, HybridInput.SIZE))
    for k, t in enumerate(times[:-1]):
        u_ci = draft.input_at(t)
        inputs[k, HybridInput.IMBD] = u_ci[ContactImplicitInput.IMBD]
        inputs[k, HybridInput.JOINT_VELOCITY] = u_ci[ContactImplicitInput.JOINT_VELOCITY]
        inputs[k, HybridInput.CONTACT_FORCE] = draft.contact_force_at(t).ravel()
    return states, inputs


def make_hybrid_plan(problem: HybridProblem, times, states, inputs) -> Plan:
    held = np.vstack([inputs, inputs[-1:]])
    forces = held[:, HybridInput.CONTACT_FORCE].reshape(-1, layout.NUM_ARMS, 3)
    hands = srb.hand_positions(problem.model, states)
    _, e_n, _ = problem.environment.contact_frame(hands.reshape(-1, 3))
    e_n = np.nan_to_num(e_n.reshape(-1, layout.NUM_ARMS, 3))
    return Plan(times=times, states=states, inputs=held, contact_forces=forces,
                normal_forces=np.sum(forces * e_n, axis=-1), hand_positions=hands)
