"""What both MPCs share as an optimal control problem: horizon and tracking parameters, the tracking
residuals (paper VI-A.3) and warm starts."""

import dataclasses

import numpy as np

from wallbounce.contact import clearance, soft
from wallbounce.model import layout, srb
from wallbounce.model.bounds import bounded, non_negative, positive
from wallbounce.mpc.plan import Plan, interpolate
from wallbounce.mpc.reference import Reference
from wallbounce.optim.exact import EXACT_SOLVERS
from wallbounce.optim.options import SqpOptions
from wallbounce.optim.problem import TrajectoryProblem
from wallbounce.optim.sqp import QP_SOLVERS

MPC_SOLVERS = (*QP_SOLVERS, *EXACT_SOLVERS)


@dataclasses.dataclass
class TrackingWeights:
    """Quadratic tracking cost (VI-A.3) as tolerances: an error of one tolerance costs 0.5.
    Units: kg m/s, kg m^2/s, m, rad, rad, rad; N, N m, rad/s, 1."""

    momentum: float = positive(3.0)
    angular_momentum: float = positive(3.0)
    position: float = positive(0.1)
    yaw: float = positive(0.3)
    lean: float = positive(0.05)  # tight: with 0.1 the bi-level plans leaned the robot off balance after a push-off
    arm: float = positive(0.6)  # the MPCs' controller defaults hold the arms closer (CONTROLLER_ARM_WEIGHT)
    imbd_force: float = positive(60.0)
    yaw_torque: float = positive(5.0)
    joint_velocity: float = positive(3.0)
    alpha: float = positive(1.0)  # contact-implicit MPC only
    terminal_factor: float = non_negative(3.0)  # terminal state weight relative to a stage

    def state_weights(self) -> np.ndarray:
        w = np.empty(layout.STATE_SIZE)
        w[layout.MOMENTUM] = 1 / self.momentum
        w[layout.ANGULAR_MOMENTUM] = 1 / self.angular_momentum
        w[layout.POSITION] = 1 / self.position
        w[layout.YAW] = 1 / self.yaw
        w[layout.PITCH] = w[layout.ROLL] = 1 / self.lean
        w[layout.ARM_POSITIONS] = 1 / self.arm
        return w


@dataclasses.dataclass
class MpcParams:
    """Horizon (s), intervals N, update rate (Hz), the solver ("active_set", "osqp", "piqp" or "clarabel":
    real-time SQP; "ipopt" or "snopt": solved to convergence every tick), SQP settings and tracking weights.
    The default, the active-set solver warm started from the previous QP, solved the contact-implicit
    MPC's QPs (box bounds only) in one factorisation each where OSQP took about 125 iterations, and
    to Clarabel's minimiser where OSQP's stopped up to 1e-2 (scaled) from it."""

    horizon: float = positive(1.0, high=10.0, note="a resource limit")
    num_intervals: int = bounded(20, low=2, high=200, note="a resource limit: knots a tick")
    rate: float = positive(15.0, high=1000.0, note="a resource limit")
    solver: str = bounded("active_set", choices=MPC_SOLVERS)
    # SQP steps of the first solve (initialization), which has no warm start.
    initial_iterations: int = bounded(50, low=1, high=1000, note="a resource limit")
    sqp: SqpOptions = dataclasses.field(default_factory=SqpOptions)
    weights: TrackingWeights = dataclasses.field(default_factory=TrackingWeights)

    @property
    def dt(self) -> float:
        return self.horizon / self.num_intervals


# Both MPCs' arm weight in the controller (rad): with TrackingWeights' 0.6 the hands of
# obstacle_avoidance.yaml passed the box 4.5 mm clear, 2.0 cm with 0.3 (scripts/robust_mpc_checks.py's
# clearance at the samples).
CONTROLLER_ARM_WEIGHT = 0.3


def contact_implicit_mpc_params() -> MpcParams:
    """The contact-implicit MPC's defaults in the controller: `MpcParams()` with three SQP steps a tick
    and the arms weighted by CONTROLLER_ARM_WEIGHT. With one step, the draft of obstacle_avoidance.yaml's
    swerve never pushed on the wall harder than 2 N (the push is short, about 0.15 s, and one step a
    tick did not find the wall within it); three take about 55 ms on a 2-core machine, within the
    66 ms of a 15 Hz tick."""
    return MpcParams(sqp=SqpOptions(iterations=3), weights=TrackingWeights(arm=CONTROLLER_ARM_WEIGHT))


def hybrid_mpc_params() -> MpcParams:
    """The hybrid MPC's defaults (the contact-implicit MPC's: `contact_implicit_mpc_params`): 200 Hz, the active-set
    solver (PIQP behind it). Not OSQP: on the hybrid QP's equality-heavy contact rows it needed hundreds
    of iterations or hit its limit; the active-set solver, started from the previous QP's active set,
    needs one or two factorisations (scripts/bench_hybrid_instructions.py --solver). The arms weighted
    by CONTROLLER_ARM_WEIGHT."""
    return MpcParams(rate=200.0, solver="active_set", weights=TrackingWeights(arm=CONTROLLER_ARM_WEIGHT))


class TrackingProblem(TrajectoryProblem):
    """What both MPCs' problems share: the SRB model, the walls, the contact parameters, N intervals of
    about horizon / N, the full-state tracking cost (VI-A.3) and the arm joint limits as state bounds.
    Subclasses set num_inputs and fill the input weights of their own input layout."""

    num_states = layout.STATE_SIZE
    num_terminal_residuals = layout.STATE_SIZE

    def __init__(self, model, environment, contact, params: MpcParams):
        self.model, self.environment, self.contact, self.params = model, environment, contact, params
        self.num_intervals = params.num_intervals
        self.dt = params.dt
        w = params.weights
        self._state_weights = w.state_weights()
        self._input_weights = np.empty(self.num_inputs)
        self._input_weights[0:2] = 1 / w.imbd_force  # both layouts start with f_IMBD
        self._input_weights[2] = 1 / w.yaw_torque
        self._reference = np.zeros((self.num_intervals + 1, self.num_states))
        self.time = 0.0  # the tick's (s): the environment's shapes present then are the ones kept clear of
        lower_x = np.full(self.num_states, -np.inf)
        upper_x = np.full(self.num_states, np.inf)
        lower_x[layout.ARM_POSITIONS], upper_x[layout.ARM_POSITIONS] = model.arm_position_limits.T
        self._state_bounds = (lower_x, upper_x)

    def set_reference(self, states: np.ndarray) -> None:
        """Reference states (N+1, 16) at the knots."""
        self._reference = np.asarray(states, float)

    def set_time(self, time: float) -> None:
        """The tick's time (s): the clearance rows keep clear of the shapes present then (an obstacle
        that appears later is not known yet; geometry.Environment)."""
        self.time = float(time)

    def terminal_residuals(self, x):
        weights = self.params.weights.terminal_factor * self._state_weights
        return (x - self._reference[-1]) * weights, np.diag(weights)

    def state_bounds(self):
        return self._state_bounds


def reference_states(reference: Reference, times: np.ndarray, current_yaw: float) -> np.ndarray:
    """The reference at the knot times, its yaw unwrapped to within pi of the current yaw."""
    states = reference.states_at(times)
    turns = np.round((states[:, layout.YAW] - current_yaw) / (2 * np.pi))
    states[:, layout.YAW] -= 2 * np.pi * turns
    return states


def warm_start(previous: Plan | None, times: np.ndarray, x0: np.ndarray, num_inputs: int,
               problem=None):
    """(states (N+1, 16), inputs (N, nu)): the previous plan at the new knot times or, with none, a
    cold start from x0: given the `problem` (its model, environment and contact parameters), x0
    coasting at its ball velocity until a hand would meet a wall or the body come nearer one than its
    clearance (contact.clearance; a cold start that already sees where the robot is heading, without
    passing through anything: linearised inside a shape, the clearance rows can point out of its far
    side), else x0 held; inputs zero."""
    if previous is not None and previous.num_knots:
        # Inputs interpolated linearly, not held: on a shifted grid a held input applies one stage's
        # joint rates over another stage's body motion, and a hand held on a wall would slip.
        return previous.states_at(times), interpolate(previous.times, previous.inputs, times[:-1])
    states = np.repeat(x0[None], len(times), axis=0)
    if problem is not None:
        velocity = srb.base_velocity(problem.model, x0[None])[0, :2]
        coasting = states.copy()
        coasting[:, layout.POSITION] += np.outer(times - times[0], velocity)
        gaps, *_ = soft.hand_gaps(problem.model, problem.environment, coasting)
        body = clearance.gaps(problem.model, problem.environment, coasting, problem.time)
        clear = np.all(gaps > 0.0, axis=1) & np.all(body > clearance.margins(problem.contact), axis=1)
        last_clear = len(times) - 1 if clear.all() else max(int(np.argmin(clear)) - 1, 0)
        states[:, layout.POSITION] = coasting[np.minimum(np.arange(len(times)), last_clear), layout.POSITION]
    return states, np.zeros((len(times) - 1, num_inputs))
