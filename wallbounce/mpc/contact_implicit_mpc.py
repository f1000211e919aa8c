"""The contact-implicit MPC (paper VI-B): drafts, without a given contact sequence, when and where an
arm should push a wall.

Over a horizon of N intervals of dt = horizon / N, the problem is
    min  sum_k 0.5 |W_x (x_k - x_ref,k)|^2 + 0.5 |W_u u_k|^2 + 0.5 |r_pen(x_k, u_k)|^2 + 0.5 |r_body(x_k)|^2
         + 0.5 |c W_x (x_N - x_ref,N)|^2
    s.t. x_0 = x(t), x_{k+1} = x_k + dt f~(x_k, u_k), input bounds, arm joint limits,
with f~ the SRB dynamics with the soft contact forces (soft.dynamics), r_pen the penalties
for penetration, slip and the friction pyramid (VI-B.2), and r_body = sqrt(w) min(gap_j - c, 0) the
body's clearance (contact.clearance: the ball's and column's spheres at least c =
ContactParams.body_clearance from every shape present at the tick's time, the hands hand_clearance
from the obstacles present: clearance.margins; w its clearance_weight), the hybrid MPC's clearance rows as a penalty, so that a
draft does not plan the column through a wall, or a hand through an obstacle, the hybrid MPC will not.
As the hybrid rows, a sphere the measurement x(t) finds nearer than its clearance has c at knot k
replaced by clearance.recovering_margins at t_k - t (no nearer than its approach carries it braked
at ContactParams.clearance_deceleration; `ContactImplicitProblem.set_start`): the penalty does not
pull a draft that starts against a wall away from it harder than the robot can go.
"""

import numpy as np

from wallbounce.contact import clearance, soft
from wallbounce.contact.geometry import Environment
from wallbounce.contact.params import ContactParams
from wallbounce.model import layout, srb
from wallbounce.model.layout import ContactImplicitInput
from wallbounce.mpc.executors import MpcExecutor
from wallbounce.mpc.plan import Plan
from wallbounce.mpc.system import MpcSystem
from wallbounce.mpc.tracking import MpcParams, TrackingProblem, contact_implicit_mpc_params

STATE_SCALE = np.array([10, 10, 3, 3, 3, 0.5, 0.5, 0.5, 0.1, 0.1, *[0.5] * 6], float)
INPUT_SCALE = np.array([50, 50, 3, *[2.0] * 6, *[0.5] * 4], float)
ALPHA_BOUND = 1.5  # |alpha| is penalised beyond mu; this bound only keeps the problem bounded


class ContactImplicitProblem(TrackingProblem):
    """The contact-implicit MPC's optimal control problem (see the module docstring)."""

    num_inputs = ContactImplicitInput.SIZE
    num_stage_residuals = layout.STATE_SIZE + ContactImplicitInput.SIZE + soft.PENALTY_SIZE + clearance.NUM_SPHERES
    state_scale = STATE_SCALE
    input_scale = INPUT_SCALE

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams,
                 params: MpcParams):
        super().__init__(model, environment, contact, params)
        w = params.weights
        self._input_weights[ContactImplicitInput.JOINT_VELOCITY] = 1 / w.joint_velocity
        self._input_weights[ContactImplicitInput.ALPHA] = 1 / w.alpha
        upper = np.empty(self.num_inputs)
        upper[ContactImplicitInput.IMBD] = model.imbd_limit
        upper[ContactImplicitInput.JOINT_VELOCITY] = model.arm_velocity_limit
        upper[ContactImplicitInput.ALPHA] = ALPHA_BOUND
        self._input_bounds = (-upper, upper)
        # The clearance residuals' thresholds (N, clearance.NUM_SPHERES) when the measured state has
        # a sphere nearer than its clearance (`set_start`), else None: the margins.
        self._recovering = None
        self._margins = clearance.margins(contact)

    def set_start(self, x0: np.ndarray) -> None:
        """The measured state x0 (16,) the clearance penalty starts from, after `set_time`: a sphere
        nearer than its clearance has the threshold clearance.recovering_margins at knot k (k dt after
        the tick), as the hybrid rows (HybridProblem.set_start); none nearer, the margins."""
        self._recovering = clearance.start_margins(self.model, self.environment, self.contact, x0, self.time,
                                                   self.dt * np.arange(self.num_intervals), self.dt)

    def _thresholds(self, stages, n: int) -> np.ndarray:
        """The clearance residuals' thresholds of the stages (`set_start`), broadcastable to (n, NUM_SPHERES)."""
        return self._margins if self._recovering is None else self._recovering[self.stage_rows(stages, n)]

    def _model(self, x, u, stages=None):
        """Stacked [xdot (16), penalty residuals (12), clearance residuals (clearance.NUM_SPHERES)] with one
        kinematics evaluation: the values of `_linearize` (whose Jacobians the tests check against this
        function's complex step); complex safe."""
        kinematics = srb.Kinematics(self.model, x)
        u_hybrid = soft.to_hybrid_input(self.model, self.contact, self.environment, x, u, kinematics)
        xdot = srb.dynamics(self.model, x, u_hybrid, kinematics)
        body = clearance.shortfall(clearance.gaps(self.model, self.environment, x, self.time),
                                   self._thresholds(stages, x.shape[0]))
        return np.concatenate([xdot, soft.penalty_residuals(self.model, self.contact, self.environment, x, u),
                               np.sqrt(self.contact.clearance_weight) * body], axis=1)

    def _linearize(self, x, u, stages=None):
        """`_model` (n, 28 + clearance.NUM_SPHERES) and its Jacobians with respect to x and u, analytically
        (soft.dynamics_and_penalty_jacobians; the clearance residuals through the spheres' gaps, on
        the branch the values take: nonzero only nearer than the clearance, independent of u)."""
        value, Jx, Ju = soft.dynamics_and_penalty_jacobians(self.model, self.contact, self.environment, x, u)
        gaps, gaps_x = clearance.gaps_and_jacobians(self.model, self.environment, x, self.time)
        weight, c = np.sqrt(self.contact.clearance_weight), self._thresholds(stages, x.shape[0])
        body_x = weight * (gaps < c)[..., None] * gaps_x
        return (np.concatenate([value, weight * clearance.shortfall(gaps, c)], axis=1),
                np.concatenate([Jx, body_x], axis=1),
                np.concatenate([Ju, np.zeros((*body_x.shape[:2], Ju.shape[2]))], axis=1))

    def dynamics(self, x, u, stages=None):
        value, Jx, Ju = self._linearize(x, u, stages)
        nx = self.num_states
        return x + self.dt * value[:, :nx], np.eye(nx) + self.dt * Jx[:, :nx], self.dt * Ju[:, :nx]

    def stage_residuals(self, x, u, stages=None):
        value, Jx, Ju = self._linearize(x, u, stages)
        return self._stage(x, u, value, Jx, Ju, stages)

    def _stage(self, x, u, value, Jx, Ju, stages):
        n, nx, nu = x.shape[0], self.num_states, self.num_inputs
        reference = self._reference[self.stage_rows(stages, n)]
        r = np.concatenate([(x - reference) * self._state_weights, u * self._input_weights,
                            value[:, nx:]], axis=1)
        rx = np.concatenate([np.broadcast_to(np.diag(self._state_weights), (n, nx, nx)),
                             np.zeros((n, nu, nx)), Jx[:, nx:]], axis=1)
        ru = np.concatenate([np.zeros((n, nx, nu)), np.broadcast_to(np.diag(self._input_weights), (n, nu, nu)),
                             Ju[:, nx:]], axis=1)
        return r, rx, ru

    def linearize(self, x, u):
        """Dynamics and stage residuals with their Jacobians from one evaluation of the model (no path rows)."""
        value, Jx, Ju = self._linearize(x, u)
        nx = self.num_states
        dynamics = (x + self.dt * value[:, :nx], np.eye(nx) + self.dt * Jx[:, :nx], self.dt * Ju[:, :nx])
        return dynamics, self._stage(x, u, value, Jx, Ju, None), None

    def evaluate(self, x, u, stages=None):
        value = self._model(x, u, stages)
        nx, n = self.num_states, x.shape[0]
        reference = self._reference[self.stage_rows(stages, n)]
        r = np.concatenate([(x - reference) * self._state_weights, u * self._input_weights,
                            value[:, nx:]], axis=1)
        return x + self.dt * value[:, :nx], r

    def input_bounds(self):
        return self._input_bounds


class ContactImplicitMpc(MpcSystem):
    """The contact-implicit MPC as a LeafSystem, updated at `params.rate` (15 Hz by default).

    Input ports:
      x (16): the MPC state (wallbounce.layout), e.g. from SrbStateEstimator.
      reference (abstract wallbounce.reference.Reference): full-state reference trajectory.
    Output ports:
      draft_plan (abstract wallbounce.plan.Plan): knot times (absolute), states, inputs u~ (13,
        layout.ContactImplicitInput), the soft contact force on each hand (world, N), its normal
        part, and the hand positions.
      statistics (8): see MpcSystem.
    Abstract state: an MpcMemory (or its executor's stand-in for one, see MpcSystem).
    `executor` solves the ticks (default: inline, wallbounce.mpc.executors).
    """

    def __init__(self, model: srb.SrbParameters, environment: Environment, contact: ContactParams | None = None,
                 params: MpcParams | None = None, executor: MpcExecutor | None = None):
        params = params or contact_implicit_mpc_params()
        self.contact = contact or ContactParams()
        super().__init__(ContactImplicitProblem(model, environment, self.contact, params), params, "draft_plan",
                         executor)
        self.set_name("contact_implicit_mpc")

    def rebuild_arguments(self):
        return self.problem.model, self.problem.environment, self.contact, self.params

    def prepare(self, inputs, times):
        self.problem.set_start(inputs.x0)

    def make_plan(self, times, states, inputs) -> Plan:
        return make_ci_plan(self.problem, times, states, inputs)


def make_ci_plan(problem: ContactImplicitProblem, times, states, inputs) -> Plan:
    """A Plan of a contact-implicit solution: the soft forces and hands evaluated at every knot."""
    held = np.vstack([inputs, inputs[-1:]])
    forces, normal = soft.contact_forces(problem.model, problem.contact, problem.environment, states,
                                                 held[:, ContactImplicitInput.ALPHA])
    return Plan(times=times, states=states, inputs=held, contact_forces=forces, normal_forces=normal,
                hand_positions=srb.hand_positions(problem.model, states))
