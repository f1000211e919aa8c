"""The hybrid MPC (paper VI-A): with the contact schedule fixed, refines the draft into a plan that
satisfies hard contact constraints.

Over N intervals of about horizon / N, with the schedule's event times inserted into the grid (as
OCS2 does: a contact then begins and ends on a knot, and its timing does not jitter by a knot as the
horizon slides), dt_k = t_{k+1} - t_k:
    min  sum_k 0.5 |W_x (x_k - x_ref,k)|^2 + 0.5 |W_u u_k|^2 + 0.5 |c W_x (x_N - x_ref,N)|^2
    s.t. x_0 = x(t), x_{k+1} = x_k + dt_k f(x_k, u_k)             (SRB dynamics, eq. 17)
         for each arm and knot k < N, the rows of hybrid_contact in the knot's mode:
           closed (eq. 14): hand still and on the wall, pushing, inside the friction pyramid (the
             gap row at the touch-down stage only: held still from there, the hand stays on the wall),
             with no more normal force than ContactParams.max_normal_force, and the arm's joint
             torques for the force and the arm's weight, J(q_k)^T R_WB(x_k)^T f_k + tau_g(x_k),
             within their effort limits (srb.arm_joint_torques), linearised in q_k and the
             orientation like the other rows: the plan can carry more force by bracing (a posture
             whose joints hold it, or the force tilted along the arm inside the friction pyramid);
           open (eq. 15): no force, not inside the wall;
         open before a touch-down: the hand's normal speed bounded (hybrid.approach_speeds);
         the ball's and the column's spheres at x_{k+1} at least ContactParams.body_clearance from
           every shape present at the tick's time, the hands ContactParams.hand_clearance from the
           obstacles present (contact.clearance; free at stage 0, whose end x_1 the inputs cannot
           move; free where a row sees no shape at the tick's time); a sphere the measurement x(t)
           finds nearer than its clearance is asked instead to come no nearer than its approach
           carries it braked at ContactParams.clearance_deceleration (clearance.recovering_margins
           at t_{k+1} - t, its first stage the delay), not to be at the clearance one stage later,
           which no input reaches: a shove that put the column against a wall does not make the
           rows impossible (the tick relaxed, its plan lunging away and tipping the robot over);
         input limits, arm joint limits.
A tick whose QP has no solution is solved by the problem's elastic twin (hybrid_slack: the rows that
can conflict relaxed with an exact penalty), so that no tick fails for infeasibility; its plan carries
its relaxation (Plan.relaxation, Plan.clearance_relaxation), and the tick is counted as relaxed
(MpcMemory.relaxed, status 3).
With the touch-down bound on, a tick first moves the start of each contact that the measured hand
cannot reach in time under the bound to the earliest time it can (`reachable_schedule`): the
schedule, drafted by the soft-contact MPC, may close a contact while the hand is still centimetres
off the wall, and a plan that puts it there in one stage has it slam into the wall.
Knot 0 is the measurement, so its hand-velocity rows are left free (a contact the schedule closes now
cannot be asked to have begun already; the gap row of stage 0 is already that of knot 1). A schedule
change only rewrites bounds: the program is never rebuilt.
"""

import dataclasses
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPort

from wallbounce.contact import clearance, hybrid
from wallbounce.contact.compiled_geometry import PRESENT, PRESENT_OBSTACLES
from wallbounce.contact.geometry import Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import ContactImplicitInput, HybridInput
from wallbounce.mpc import hybrid_linearization, hybrid_slack
from wallbounce.mpc.executors import MpcExecutor
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.schedule import ContactSchedule
from wallbounce.mpc.system import MpcMemory, MpcSystem
from wallbounce.mpc.tracking import MpcParams, TrackingProblem, hybrid_mpc_params
from wallbounce.optim.sqp import RealTimeSqp

_log = logging.getLogger("wallbounce.mpc")


STATE_SCALE = np.array([10, 10, 3, 3, 3, 0.5, 0.5, 0.5, 0.1, 0.1, *[0.5] * 6], float)
ROWS = hybrid.CONSTRAINT_ROWS
# Typical magnitudes of the contact rows: hand velocity (m/s), gap (m), force combinations (N), joint
# torques (N m).
ROW_SCALE = np.array([0.1, 0.1, 0.1, 0.01, 20, 20, 20, 20, 20, 20, 20, 20, 10, 10, 10], float)
CLEARANCE_SCALE = 0.01  # of a clearance sphere's gap row (m)
INPUT_SCALE = np.array([50, 50, 3, *[20.0] * 6, *[2.0] * 6], float)
SLACK_SCALE = hybrid_slack.slack_scale(ROW_SCALE, CLEARANCE_SCALE)
# The path rows: both arms' contact rows (ROWS each), then the clearance spheres' gaps (contact.clearance:
# the body's, then the hands').
BODY_ROWS = slice(layout.NUM_ARMS * ROWS, hybrid_slack.NUM_ROWS)
BODY_SPHERE_ROWS = slice(BODY_ROWS.start, BODY_ROWS.start + srb.NUM_BODY_SPHERES)
HAND_ROWS = slice(BODY_SPHERE_ROWS.stop, BODY_ROWS.stop)


class HybridProblem(TrackingProblem):
    """The hybrid MPC's optimal control problem (see the module docstring). `elastic`: its relaxed
    twin, the stage's inputs [u (15), slacks] (hybrid_slack)."""

    num_path_constraints = hybrid_slack.NUM_ROWS
    state_scale = STATE_SCALE
    path_scale = np.concatenate([np.tile(ROW_SCALE, layout.NUM_ARMS), np.full(clearance.NUM_SPHERES, CLEARANCE_SCALE)])

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams,
                 params: MpcParams, elastic: bool = False):
        self.elastic = elastic
        slacks = hybrid_slack.NUM_SLACKS if elastic else 0
        self.num_inputs = HybridInput.SIZE + slacks
        self.num_stage_residuals = layout.STATE_SIZE + self.num_inputs
        self.input_scale = np.concatenate([INPUT_SCALE, SLACK_SCALE[:slacks]])
        super().__init__(model, environment, contact, params)
        N = self.num_intervals
        self._input_weights[HybridInput.CONTACT_FORCE] = 1 / contact.force_scale
        self._input_weights[HybridInput.JOINT_VELOCITY] = 1 / params.weights.joint_velocity
        # The slacks' residuals P + s / scale (hybrid_slack): weights 1 / scale, offsets P.
        self._input_weights[HybridInput.SIZE:] = 1 / SLACK_SCALE[:slacks]
        self._residual_offset = np.zeros(self.num_stage_residuals)
        self._residual_offset[layout.STATE_SIZE + HybridInput.SIZE:] = contact.slack_penalty
        self._slack_matrix = hybrid_slack.slack_matrix()
        lower_u, upper_u = hybrid.input_bounds(model)
        self._input_bounds = (np.concatenate([lower_u, np.zeros(slacks)]),
                              np.concatenate([upper_u, np.full(slacks, np.inf)]))
        self._mode_bounds = {(arm, closed): hybrid.bounds(closed, contact, model.arm_effort_limit[3 * arm:3 * arm + 3])
                             for arm in range(layout.NUM_ARMS) for closed in (False, True)}
        self.modes = np.zeros((N, layout.NUM_ARMS), bool)
        self.approach_speed = np.full((N, layout.NUM_ARMS), np.inf)  # the normal-speed bound, m/s
        self._path_bounds = None  # (the modes' bytes, (lower, upper)) of the last path_bounds
        # The clearance rows' lower bounds (N, clearance.NUM_SPHERES) when the measured state has a
        # sphere nearer than its clearance (`set_start`), else None: the margins.
        self._recovering = None
        self._margins = clearance.margins(contact)
        self._no_input, self._no_time = np.zeros((1, HybridInput.SIZE)), np.zeros(1)  # set_start's stage
        self._no_contact = np.zeros((1, layout.NUM_ARMS), bool)  # (no torque rows: set_start reads gaps)
        self._seen = self._rows_seen()  # whether the body's and the hands' clearance rows see a shape
        self._dts = np.full((N, 1), self.dt)
        self.geometry = HybridPlanGeometry(model, environment)
        self._compiled = hybrid_linearization.CompiledModel.build(model, environment, contact)
        # Constant Jacobians of the (linear) tracking residuals.
        nx, nu = self.num_states, self.num_inputs
        self._rx = np.concatenate([np.diag(self._state_weights), np.zeros((nu, nx))])
        self._ru = np.concatenate([np.zeros((nx, nu)), np.diag(self._input_weights)])
        # Over all N stages as the same read-only arrays every call: RealTimeSqp then knows its
        # Gauss-Newton Hessian unchanged without comparing them. Made here, they are among the
        # values a worker shares (MpcSystem.shared_values), which its messages do not copy.
        self._stage_jacobians = tuple(np.repeat(J[None], N, axis=0) for J in (self._rx, self._ru))
        for J in self._stage_jacobians:
            J.setflags(write=False)

    def set_schedule(self, schedule: ContactSchedule, knot_times: np.ndarray) -> None:
        """The stages' durations and modes: a stage is closed when the schedule holds it closed at its
        midpoint (with event times on knots, a stage lies wholly inside or outside a contact)."""
        self._dts = np.diff(knot_times)[:, None]
        self.modes = schedule.modes_at(0.5 * (knot_times[:-1] + knot_times[1:]))
        self.approach_speed = hybrid.approach_speeds(self.modes, knot_times, self.contact)

    def set_time(self, time: float) -> None:
        super().set_time(time)
        self._seen = self._rows_seen()

    def set_start(self, x0: np.ndarray) -> None:
        """The measured state x0 (16,) the clearance rows start from, after `set_time` and
        `set_schedule` (the stages' ends at t_{k+1} - t): a sphere nearer than its clearance is asked
        clearance.recovering_margins (see the module docstring); none nearer, the margins. The gaps
        at x0 are the compiled rows' at a stage of no duration (the numpy model's, every tick, were a
        large share of a tick's work: scripts/bench_hybrid_instructions.py); the rates and margins,
        only with a sphere inside, clearance.start_margins's."""
        _, (rows, _, _) = hybrid_linearization.linearize(self._compiled, x0[None], self._no_input, self._no_time,
                                                         self.time, self._no_contact)
        self._recovering = None if np.all(rows[0, BODY_ROWS] >= self._margins) else clearance.start_margins(
            self.model, self.environment, self.contact, x0, self.time, np.cumsum(self._dts[:, 0]), self._dts[0, 0])

    def _rows_seen(self) -> tuple[bool, bool]:
        """(any shape present at the tick's time, any obstacle present): whether the body's and the
        hands' clearance rows see anything."""
        return (bool(self.environment.selection(PRESENT, self.time).any()),
                bool(self.environment.selection(PRESENT_OBSTACLES, self.time).any()))

    def set_up_as(self, other: "HybridProblem") -> None:
        """This tick's reference, time, stage durations, modes, speed bounds and clearance start from
        `other` (the elastic twin takes the hard problem's)."""
        self._reference, self._dts, self.modes, self.approach_speed, self._recovering = \
            other._reference, other._dts, other.modes, other.approach_speed, other._recovering
        self.set_time(other.time)

    def dynamics(self, x, u, stages=None, kinematics=None):
        f, A, B = srb.dynamics_jacobians(self.model, x, u, kinematics)
        dt = self._dts[self.stage_rows(stages, x.shape[0])]
        B_full = np.zeros((*B.shape[:2], self.num_inputs))  # any slacks do not move the robot
        B_full[..., :HybridInput.SIZE] = dt[..., None] * B
        return x + dt * f, np.eye(self.num_states) + dt[..., None] * A, B_full

    def _tracking(self, x, u, stages):
        reference = self._reference[self.stage_rows(stages, x.shape[0])]
        return np.concatenate([(x - reference) * self._state_weights, u * self._input_weights],
                              axis=1) + self._residual_offset

    def cost_and_defect(self, x, u):
        """The cost without the slacks' constant P^2 / 2 each (see hybrid_slack), and the defect."""
        cost, defect = super().cost_and_defect(x, u)
        slacks = self.num_inputs - HybridInput.SIZE
        return cost - 0.5 * self.contact.slack_penalty ** 2 * slacks * u.shape[0], defect

    def stage_residuals(self, x, u, stages=None):
        n = x.shape[0]
        jacobians = self._stage_jacobians if n == self.num_intervals else \
            tuple(np.broadcast_to(J, (n, *J.shape)) for J in (self._rx, self._ru))
        return self._tracking(x, u, stages), *jacobians

    def evaluate(self, x, u, stages=None):
        dt = self._dts[self.stage_rows(stages, x.shape[0])]
        return x + dt * srb.dynamics(self.model, x, u), self._tracking(x, u, stages)

    def _rows(self, x, u, dt):
        """The hard rows (without the slacks) of the stages: the arms', then the body's."""
        arms = hybrid.constraint_values(self.model, self.contact, self.environment, x, u, dt).reshape(x.shape[0], -1)
        return np.concatenate([arms, clearance.stage_gaps(self.model, self.environment, x, u, dt, self.time)], axis=1)

    def path_constraints(self, x, u, stages=None):
        """The contact rows; the elastic twin's relaxed by the slacks, g + S s (hybrid_slack)."""
        kinematics = srb.Kinematics(self.model, x)
        g, G_x, G_u = self._chained_rows(x, u, self.dynamics(x, u, stages, kinematics), stages, kinematics)
        if not self.elastic:
            return g, G_x, G_u
        G_u[..., hybrid_slack.SLACKS] = self._slack_matrix
        return g + u[:, hybrid_slack.SLACKS] @ self._slack_matrix.T, G_x, G_u

    def linearize(self, x, u):
        """Dynamics, tracking residuals and relaxed contact rows; the first and the last by the compiled
        hybrid_linearization (equal to `dynamics` and `path_constraints` to rounding)."""
        dynamics, rows = hybrid_linearization.linearize(self._compiled, x, u[:, :HybridInput.SIZE],
                                                        self._dts[:, 0], self.time, self.modes[:x.shape[0]])
        if self.elastic:
            dynamics, rows = hybrid_slack.with_slacks(dynamics, rows, u[:, hybrid_slack.SLACKS], self._slack_matrix)
        return dynamics, self.stage_residuals(x, u), rows

    def _chained_rows(self, x, u, dynamics, stages, kinematics):
        """The contact rows: the hand's g(FK(x), FK(F(x, u)), f_c) and the joint torques tau(x, f_c);
        then the body's clearance rows g(F(x, u)), and their Jacobians by the chain rule through the
        forward kinematics' and the dynamics' (F, dF/dx, dF/du), all analytic (srb.hand_jacobians,
        hybrid.rows_and_jacobians, srb.arm_joint_torques, clearance.gaps_and_jacobians): the dynamics
        are not evaluated again."""
        F, A, B = dynamics
        n = x.shape[0]
        dt = self._dts[self.stage_rows(stages, n)]
        forces = u[:, HybridInput.CONTACT_FORCE]
        P, P_x = srb.hand_jacobians(self.model, x, kinematics)
        P_next, P_next_x = srb.hand_jacobians(self.model, F)
        g_hand, R_p, R_next, R_f = hybrid.rows_and_jacobians(self.model, self.contact, self.environment, P, P_next,
                                                             forces, dt)
        tau, T_q, T_e, T_f = srb.arm_joint_torques(self.model, x, forces, kinematics)
        # An open stage's torque rows are free: zero, as the compiled linearisation leaves them.
        open_stages = ~self.modes[self.stage_rows(stages, n)]
        for a in (tau, T_q, T_e, T_f):
            a[open_stages] = 0.0
        hand, torque = slice(0, hybrid.HAND_ROWS), hybrid.TORQUE
        g = np.concatenate([g_hand, tau], axis=-1)
        through_next = R_next @ P_next_x  # d hand rows / d x_{k+1}, (n, 2, HAND_ROWS, 16)
        G_x = np.zeros((n, layout.NUM_ARMS, ROWS, self.num_states))
        G_u = np.zeros((n, layout.NUM_ARMS, ROWS, B.shape[-1]))
        G_x[:, :, hand] = R_p @ P_x + through_next @ A[:, None]
        G_u[:, :, hand] = through_next @ B[:, None]
        for arm in range(layout.NUM_ARMS):
            force = HybridInput.contact_force(arm)
            G_u[:, arm, hand, force] += R_f[:, arm]
            G_u[:, arm, torque, force] = T_f[:, arm]
            G_x[:, arm, torque, layout.ARM_POSITIONS.start + 3 * arm:layout.ARM_POSITIONS.start + 3 * arm + 3] = \
                T_q[:, arm]
            G_x[:, arm, torque, layout.EULER] = T_e[:, arm]
        rows = layout.NUM_ARMS * ROWS
        body, body_next = clearance.gaps_and_jacobians(self.model, self.environment, F, self.time)
        return (np.concatenate([g.reshape(n, rows), body], axis=1),
                np.concatenate([G_x.reshape(n, rows, -1), body_next @ A], axis=1),
                np.concatenate([G_u.reshape(n, rows, -1), body_next @ B], axis=1))

    def __getstate__(self):
        # Copies (a tick's deferred cost, which goes to and from a worker) go without the kept path bounds.
        return {**self.__dict__, "_path_bounds": None}

    def path_bounds(self):
        # A function of the modes, the touch-down speed bounds, which clearance rows see a shape and
        # the clearance rows' start (`set_start`: nothing to add while no sphere is inside its
        # clearance): kept for the last of them (read-only, so that no caller changes the kept arrays).
        key = self.modes.tobytes() + self.approach_speed.tobytes() + bytes(self._seen)
        if self._recovering is not None:
            key += self._recovering.tobytes()
        if self._path_bounds is None or self._path_bounds[0] != key:
            self._path_bounds = key, self._mode_path_bounds()
        return self._path_bounds[1]

    def _mode_path_bounds(self):
        lower = np.empty((self.num_intervals, self.num_path_constraints))
        upper = np.empty_like(lower)
        for arm in range(layout.NUM_ARMS):
            columns = slice(arm * ROWS, (arm + 1) * ROWS)
            for closed in (False, True):
                knots = self.modes[:, arm] == closed
                lower[knots, columns], upper[knots, columns] = self._mode_bounds[arm, closed]
        for arm in range(layout.NUM_ARMS):
            # Held still (velocity rows) from touch-down on, the hand stays where it touched: the gap
            # row is needed at the touch-down stage only, and repeating it would make the equality
            # constraints rank-deficient (the QP solvers then stall).
            closed = self.modes[:, arm]
            held = closed & np.concatenate([[False], closed[:-1]])
            gap = arm * ROWS + hybrid.GAP
            lower[held, gap], upper[held, gap] = -np.inf, np.inf
            # The touch-down speed bounds (after stage 0; see below).
            normal_speed = arm * ROWS + hybrid.VELOCITY.start
            lower[:, normal_speed], upper[:, normal_speed] = hybrid.approach_bounds(
                lower[:, normal_speed], upper[:, normal_speed], self.approach_speed[:, arm])
            # Knot 0 is the measured state: its hands are where they are and may still be arriving.
            for row in range(hybrid.VELOCITY.start, hybrid.VELOCITY.stop):
                lower[0, arm * ROWS + row], upper[0, arm * ROWS + row] = -np.inf, np.inf
        # The body's clearance, recovering from a start inside it (`set_start`); stage 0's end
        # x_1 = x_0 + dt f(x_0, u_0) has x_0's pose whatever u_0.
        lower[:, BODY_ROWS] = self._margins if self._recovering is None else self._recovering
        upper[:, BODY_ROWS] = np.inf
        lower[0, BODY_ROWS] = -np.inf
        # A row that sees no shape at this tick's time (its gap FAR, its Jacobian zero) is left free:
        # bounded, such rows made PIQP's real-time minimisers worse by far and the active-set
        # solver fall back to it on most QPs (tests/test_hybrid_mpc.py).
        for rows, seen in zip((BODY_SPHERE_ROWS, HAND_ROWS), self._seen):
            if not seen:
                lower[:, rows] = -np.inf
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    def input_bounds(self):
        return self._input_bounds

    def violations(self, x, u) -> np.ndarray:
        """How far each knot's hard contact rows (without the slacks) are outside their bounds,
        (N, 2, ROWS), from inputs u with or without slacks."""
        return self._violations(x, u)[:, :BODY_ROWS.start].reshape(-1, layout.NUM_ARMS, ROWS)

    def clearance_violations(self, x, u) -> np.ndarray:
        """How far each stage's clearance spheres (the body's, then the hands) are nearer than the
        clearance (without the slacks), (N, clearance.NUM_SPHERES) m, from inputs u with or without slacks."""
        return self._violations(x, u)[:, BODY_ROWS]

    def _violations(self, x, u):
        lower, upper = self.path_bounds()
        return hybrid.violation(self._rows(x[:-1], u[:, :HybridInput.SIZE], self._dts), lower, upper)


@dataclasses.dataclass
class HybridMemory(MpcMemory):
    """The hybrid MPC's abstract state: MpcMemory and what its warm start and SQP steps compare with
    the previous tick (replaced, never changed in place, as MpcMemory's fields are)."""

    schedule: ContactSchedule | None = None  # the contact schedule of the last solve
    leading_modes: np.ndarray | None = None  # the first TOUCH_DOWN_STAGES stages' modes (closed per arm)
    # Within a tick warm-started from the draft: the (states, inputs) to retry from if that solve fails.
    fallback_guess: tuple | None = None


class HybridMpc(MpcSystem):
    """The hybrid MPC as a LeafSystem, updated at `params.rate` (default: `tracking.hybrid_mpc_params()`).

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
    Abstract state: a HybridMemory (or its executor's stand-in for one, see MpcSystem).
    `executor` solves the ticks (default: inline, wallbounce.mpc.executors).
    """

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams | None = None,
                 params: MpcParams | None = None, executor: MpcExecutor | None = None):
        params = params or hybrid_mpc_params()
        self.contact = contact or ContactParams()
        super().__init__(HybridProblem(model, environment, self.contact, params), params, "plan", executor)
        self.set_name("hybrid_mpc")
        self._schedule = self.DeclareAbstractInputPort("contact_schedule", AbstractValue.Make(ContactSchedule()))
        self._draft = self.DeclareAbstractInputPort("draft_plan", AbstractValue.Make(Plan.empty()))

    def get_contact_schedule_input_port(self) -> InputPort:
        """The `contact_schedule` input port: the contact schedule to plan with (abstract ContactSchedule)."""
        return self.GetInputPort("contact_schedule")

    def get_draft_plan_input_port(self) -> InputPort:
        """The `draft_plan` input port: the contact-implicit MPC's plan, the warm start when the schedule changes (abstract Plan)."""
        return self.GetInputPort("draft_plan")

    def rebuild_arguments(self):
        return self.problem.model, self.problem.environment, self.contact, self.params

    def initial_memory(self) -> HybridMemory:
        return HybridMemory()

    def read_ports(self, context):
        schedule = self._schedule.Eval(context) if self._schedule.HasValue(context) else ContactSchedule()
        return {"schedule": schedule, "draft": self._draft.Eval(context) if self._draft.HasValue(context) else None}

    def advance(self, previous, inputs, converge=False):
        """MpcSystem.advance, on the schedule made reachable from the measured state
        (`reachable_schedule`); the extracted schedule stays in the ports as "extracted_schedule".
        Inputs that are not a schedule and a finite state pass unchanged, for MpcSystem.advance to
        reject (counted, the plan kept)."""
        schedule = inputs.ports["schedule"]
        # The hands' gaps only for a schedule with a contact still to come or under way: most ticks
        # (standing, driving in open space) have none, and the numpy query cost them 12 % of a tick.
        if (self.contact.touch_down_speed is not None and isinstance(schedule, ContactSchedule)
                and schedule.has_contact_after(inputs.time) and np.all(np.isfinite(inputs.x0))):
            hands = srb.hand_positions(self.problem.model, inputs.x0[None])[0]
            gaps, _, _ = self.problem.environment.sphere_contact(hands, self.problem.model.arms.hand_radius)
            reachable = reachable_schedule(schedule, inputs.time, gaps, self.contact)
            if reachable != schedule:
                inputs = dataclasses.replace(inputs, ports={**inputs.ports, "schedule": reachable,
                                                            "extracted_schedule": schedule})
        return super().advance(previous, inputs, converge)

    def knot_times(self, inputs):
        return knots_with_events(super().knot_times(inputs), inputs.ports["schedule"].event_times())

    def prepare(self, inputs, times):
        self.problem.set_schedule(inputs.ports["schedule"], times)
        self.problem.set_start(inputs.x0)
        if self._sqp is not None:
            self._sqp.set_grid(times)

    def warm_start(self, inputs, memory: HybridMemory, times):
        """The draft plan when the schedule changed (or at the first solve), else the previous plan."""
        # Changed: the extracted schedule (a postponed touch-down moves on every tick until the hand arrives).
        schedule, draft = inputs.ports.get("extracted_schedule", inputs.ports["schedule"]), inputs.ports["draft"]
        changed = memory.schedule is None or schedule != memory.schedule
        memory.schedule = schedule
        fallback = super().warm_start(inputs, memory, times)
        if changed and draft is not None and draft.num_knots:
            memory.fallback_guess = fallback
            return draft_as_hybrid_guess(draft, times)
        return fallback

    def solve(self, x0, states, inputs, memory: HybridMemory, converge=False, iterations=None):
        """One SQP step per tick; one more on a tick where a contact begins or ends within the first
        TOUCH_DOWN_STAGES stages, where a single step left the hand millimetres off the wall. A failed
        solve from the draft is retried from the fallback guess, and a failed solve from that by the
        elastic twin (`elastic_solve`), whose QPs always have a solution."""
        leading = self.problem.modes[:TOUCH_DOWN_STAGES]
        changed = memory.leading_modes is not None and not np.array_equal(memory.leading_modes, leading)
        memory.leading_modes = leading.copy()
        fallback, memory.fallback_guess = memory.fallback_guess, None
        if changed and self._sqp is not None and iterations is None:
            iterations = self._sqp.options.iterations + 1
        x, u, info = super().solve(x0, states, inputs, memory, converge, iterations)
        if not info.success and fallback is not None:
            # The draft, interpolated onto this grid, can be too inconsistent for a feasible first
            # linearisation; the shifted previous plan (or the cold start) then serves.
            states, inputs = fallback
            x, u, info = super().solve(x0, states, inputs, memory, converge, iterations)
        if not info.success and self._sqp is not None:
            x, u, info = self.elastic_solve(x0, states, inputs, converge, iterations)
        return x, u, info

    def elastic_solve(self, x0, states, inputs, converge=False, iterations=None):
        """The tick solved by the problem's elastic twin (hybrid_slack) from the guess (inputs with or
        without slacks): where the hard QP has no solution (a touch-down the hand cannot reach in time,
        a hand found inside the wall), the plan that violates the rows least. As SNOPT's elastic mode,
        entered only then: the slacks add half to a QP's variables (measured: a third to a tick), and
        where the hard rows can be met the exact penalty gives the same plan. Built on first use."""
        if (sqp := getattr(self, "_elastic_sqp", None)) is None:
            p = self.problem
            sqp = self._elastic_sqp = RealTimeSqp(HybridProblem(p.model, p.environment, p.contact, p.params, True),
                                                  self.params.sqp, self.params.solver)
        sqp.problem.set_up_as(self.problem)
        inputs = hybrid_slack.padded(inputs)
        if converge:
            x, u, info = sqp.solve_to_convergence(x0, states, inputs, tolerance=1e-4,
                                                  max_iterations=self.params.initial_iterations)
        else:
            x, u, info = sqp.step(x0, states, inputs, iterations=iterations)
        if info.success:
            slacks = u[:, hybrid_slack.SLACKS]
            _log.info("hybrid_mpc: rows infeasible; elastic solve relaxed the arms' by up to %.3g, the body's "
                      "clearance by up to %.3g m", np.abs(hybrid_slack.net_relaxation(slacks)).max(),
                      hybrid_slack.clearance_relaxation(slacks).max())
        return x, u, info

    def make_plan(self, times, states, inputs) -> Plan:
        return make_hybrid_plan(self.problem, times, states, inputs)


# A hand whose sphere is at most this far off a wall (m) has arrived: its contact is not postponed.
ARRIVED_GAP = 0.005


def arrival_time(gap: float, contact: ContactParams) -> float:
    """The least time (s) in which a hand `gap` (m) off the wall reaches it under the touch-down bound:
    its normal speed s before touch-down at most v + a s (touch_down_speed, touch_down_deceleration),
    so it covers v T + a T^2 / 2 in T."""
    v, a = contact.touch_down_speed, contact.touch_down_deceleration
    gap = max(gap, 0.0)
    if a <= 0.0:
        return gap / v if v > 0.0 else np.inf
    return (np.sqrt(v * v + 2.0 * a * gap) - v) / a


def reachable_schedule(schedule: ContactSchedule, t: float, gaps, contact: ContactParams) -> ContactSchedule:
    """`schedule` with each arm's contacts that have not ended by time t (s) starting no earlier than
    its hand can arrive: a hand more than ARRIVED_GAP off the wall (its sphere's gap, m, `gaps` (2,))
    reaches it `arrival_time(gap - ARRIVED_GAP)` after t at the soonest; a contact starting before
    then is moved to start then, keeping what was left of it at t (end - max(start, t)), and merged
    with a later contact it then overlaps. Why the length is kept: the draft's push is the impulse
    it asked for; cutting only the start shortened it, and dropped a short one that would end
    before the hand arrived (obstacle_avoidance.yaml's first swerve push, drafted over 0.13 s from
    a hand 3 cm off the wall, was lost on three ticks: CHANGELOG.md). A hand with no wall (gap inf)
    keeps its contacts. The schedule itself when no start moves."""
    intervals, moved = [], False
    for arm, spans in enumerate(schedule.intervals):
        gap = float(gaps[arm])
        if not ARRIVED_GAP < gap < np.inf:  # arrived, or no wall to arrive at (its rows say so)
            intervals.append(spans)
            continue
        earliest = t + arrival_time(gap - ARRIVED_GAP, contact)
        kept = []
        for start, end in spans:
            if end >= t and start < earliest:
                moved = True
                start, end = earliest, earliest + end - max(start, t)
            if kept and start <= kept[-1][1]:  # a postponed contact runs into the next one: one contact
                previous_start, previous_end = kept.pop()
                start, end = previous_start, max(previous_end, end)
            kept.append((start, end))
        intervals.append(tuple(kept))
    return ContactSchedule(tuple(intervals)) if moved else schedule


# A contact beginning or ending within this many stages of the horizon's start gets a second SQP step.
TOUCH_DOWN_STAGES = 2


def knots_with_events(times: np.ndarray, events) -> np.ndarray:
    """Uniform knot `times` warped so that each event inside the horizon falls on a knot.

    Event i goes to knot j_i = round((e_i - t_0) / dt) (kept interior and increasing; an event that
    would share a knot with an earlier one is left off the grid), and the knots between are spread
    evenly, so stage lengths change smoothly as the horizon slides past an event. An event less than
    dt / 2 ahead goes to knot 1: left off the grid, the first stage would take one mode for all of it,
    and a contact force would be planned before the hand reaches the wall (measured: the bi-level
    disturbance run then fell).
    """
    times = np.asarray(times, float)
    n = len(times) - 1
    dt = (times[-1] - times[0]) / n
    anchors_index, anchors_time = [0], [times[0]]
    for event in sorted(events):
        if not times[0] < event < times[-1]:
            continue
        j = min(max(round((event - times[0]) / dt), 1), n - 1)  # builtins: np.clip on a number is slow
        if j <= anchors_index[-1]:
            continue
        anchors_index.append(j)
        anchors_time.append(event)
    if anchors_index[-1] >= n:
        anchors_index.pop()
        anchors_time.pop()
    anchors_index.append(n)
    anchors_time.append(times[-1])
    return np.interp(np.arange(n + 1), anchors_index, anchors_time)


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


@dataclasses.dataclass(frozen=True)
class HybridPlanGeometry:
    """A hybrid plan's normal forces (K, 2) and hand positions (K, 2, 3) from its states and contact
    forces (its Plan.geometry): FK, and each force along the nearest wall's normal."""

    model: srb.SrbParameters
    environment: Environment

    def __call__(self, states, contact_forces):
        hands = srb.hand_positions(self.model, states)
        _, e_n, _ = self.environment.sphere_contact(hands, self.model.arms.hand_radius)
        return np.sum(contact_forces * e_n, axis=-1), hands


def make_hybrid_plan(problem: HybridProblem, times, states, inputs) -> Plan:
    """The plan of a hybrid solution: an open arm's force, zero by its rows (eq. 15) only to the QP's
    tolerance (a few mN), made exactly zero; its normal forces and hand positions derived when first read;
    the hybrid inputs (15) without the slacks, which it keeps as its rows' relaxation (the arms' and
    the body's clearance)."""
    elastic = inputs.shape[1] > HybridInput.SIZE
    relaxation = hybrid_slack.net_relaxation(inputs[:, hybrid_slack.SLACKS]) if elastic else None
    clearance_relaxation = hybrid_slack.clearance_relaxation(inputs[:, hybrid_slack.SLACKS]) if elastic else None
    inputs = inputs[:, :HybridInput.SIZE]
    held = np.vstack([inputs, inputs[-1:]])
    forces = held[:, HybridInput.CONTACT_FORCE].reshape(-1, layout.NUM_ARMS, 3)  # a view into held
    forces[~np.vstack([problem.modes, problem.modes[-1:]])] = 0.0
    return Plan(times=times, states=states, inputs=held, contact_forces=forces, normal_forces=None,
                hand_positions=None, geometry=problem.geometry, relaxation=relaxation,
                clearance_relaxation=clearance_relaxation)
