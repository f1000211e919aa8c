"""The hybrid MPC's elastic rows: the contact rows that can conflict, relaxed with an exact (L1) penalty.

Which rows can conflict: the hand-velocity rows (0-2: held still on a closed stage, the touch-down
speed limit before one) and the gap row (3: on the wall at touch-down, outside it when open) ask
the hand to be somewhere by some time, which the joint-rate and joint-position limits, or the
measured state at knot 0, can make impossible (a touch-down one stage ahead of a hand 5 cm off the
wall; a hand the measurement finds inside the wall). The force rows (4-11) can always be met by the
force, which is free. The joint-torque rows (12-14) can too with ContactParams.min_normal_force 0
(no force leaves the arm its own weight, within its effort limits), but not always as the QP's
linearisation: their curvature in the arm angles, the planned force times d^2 FK / dq^2, moves
them with a step in q that the hand's rows ask for (a posture the hand must take to stay on the
wall), and no step of the force undoes that part; and a least normal force can need more torque
than stage 0's measured posture has. They are relaxed too. Each relaxed row j of arm i has two non-negative slacks,
appended to the stage's inputs after the hybrid input u (15):
    g_j(x_k, u_k) + s+_j - s-_j  within the row's bounds,   s+, s- >= 0,
and the cost gains P (s+_j + s-_j) / scale_j: P (ContactParams.slack_penalty) per typical magnitude
of the row (hybrid_mpc.ROW_SCALE). With P above the rows' multipliers the penalty is exact: the
slacks are zero wherever the hard rows have a solution, and the QP has a solution always.

The penalty as a least-squares residual (TrajectoryProblem's costs are halved squared residuals):
r = P + s / scale, whose half square is P^2 / 2 + P s / scale + (s / scale)^2 / 2, the L1 penalty
plus a constant and a quadratic term of one per scale, small beside P on any slack the solver uses.
`COST_OFFSET_PER_SLACK` (P^2 / 2 per slack and stage) is subtracted from the cost the MPC reports.

The clearance rows (contact.clearance: the body's and the hands' gap_j >= clearance, after both arms'
rows) can conflict too (a measured state already nearer a wall than the clearance and moving toward
it; an obstacle appearing closer than the robot can stop): each has one slack s_j >= 0, g_j + s_j >=
clearance, costed as the arms' are, after the arms' slacks.
"""

import numpy as np

from wallbounce.contact import clearance, hybrid
from wallbounce.model import layout
from wallbounce.model.layout import HybridInput

RELAXED_ROWS = (hybrid.VELOCITY.start, hybrid.VELOCITY.start + 1, hybrid.VELOCITY.start + 2, hybrid.GAP,
                *range(hybrid.TORQUE.start, hybrid.TORQUE.stop))
NUM_RELAXED = len(RELAXED_ROWS)
NUM_ARM_SLACKS = 2 * layout.NUM_ARMS * NUM_RELAXED  # per arm, row: s+ then s-
NUM_BODY_SLACKS = clearance.NUM_SPHERES  # one per clearance row (the body's spheres, the hands)
NUM_SLACKS = NUM_ARM_SLACKS + NUM_BODY_SLACKS
SLACKS = slice(HybridInput.SIZE, HybridInput.SIZE + NUM_SLACKS)  # their columns in the stage's inputs
NUM_ROWS = layout.NUM_ARMS * hybrid.CONSTRAINT_ROWS + clearance.NUM_SPHERES  # the hybrid problem's path rows


def slack_matrix() -> np.ndarray:
    """S (NUM_ROWS, NUM_SLACKS): the rows' change with the slacks (g + S s)."""
    S = np.zeros((NUM_ROWS, NUM_SLACKS))
    for arm in range(layout.NUM_ARMS):
        for j, row in enumerate(RELAXED_ROWS):
            column = 2 * (arm * NUM_RELAXED + j)
            S[arm * hybrid.CONSTRAINT_ROWS + row, column:column + 2] = (1.0, -1.0)
    first_body = layout.NUM_ARMS * hybrid.CONSTRAINT_ROWS
    S[first_body:, NUM_ARM_SLACKS:] = np.eye(NUM_BODY_SLACKS)
    S.setflags(write=False)
    return S


def slack_scale(row_scale: np.ndarray, clearance_scale: float) -> np.ndarray:
    """(NUM_SLACKS,) each slack's typical magnitude: its row's (row_scale: one arm's, (CONSTRAINT_ROWS,);
    clearance_scale: a clearance row's, m)."""
    return np.concatenate([np.repeat(np.tile(row_scale[list(RELAXED_ROWS)], layout.NUM_ARMS), 2),
                           np.full(NUM_BODY_SLACKS, clearance_scale)])


def net_relaxation(slacks: np.ndarray) -> np.ndarray:
    """How far each relaxed arm row was moved, s+ - s-: (n, NUM_ARMS, NUM_RELAXED) from slacks (n,
    NUM_SLACKS) (m/s for the velocity rows, m for the gap row, N m for the torque rows)."""
    pairs = np.asarray(slacks)[:, :NUM_ARM_SLACKS].reshape(-1, layout.NUM_ARMS, NUM_RELAXED, 2)
    return pairs[..., 0] - pairs[..., 1]


def clearance_relaxation(slacks: np.ndarray) -> np.ndarray:
    """How far each clearance sphere (the body's, then the hands) was let nearer than the clearance
    (m): (n, NUM_BODY_SLACKS) from slacks
    (n, NUM_SLACKS)."""
    return np.asarray(slacks)[:, NUM_ARM_SLACKS:]


def with_slacks(dynamics, rows, slacks: np.ndarray, S: np.ndarray):
    """The stages' linearisation over the hybrid input u (15), extended to the inputs [u, s]: the
    dynamics do not depend on the slacks (zero columns), the rows by S. dynamics (F, A, B), rows
    (g, G_x, G_u) as HybridProblem.dynamics and path_constraints give them; slacks (n, NUM_SLACKS)."""
    F, A, B = dynamics
    g, G_x, G_u = rows
    n = B.shape[0]
    B_full = np.zeros((n, B.shape[1], HybridInput.SIZE + NUM_SLACKS))
    B_full[..., :HybridInput.SIZE] = B
    G_u_full = np.empty((n, G_u.shape[1], HybridInput.SIZE + NUM_SLACKS))
    G_u_full[..., :HybridInput.SIZE] = G_u
    G_u_full[..., HybridInput.SIZE:] = S
    return (F, A, B_full), (g + slacks @ S.T, G_x, G_u_full)


def padded(inputs: np.ndarray) -> np.ndarray:
    """Hybrid inputs (n, 15), or (n, 15 + NUM_SLACKS), with zero slacks appended where they have none."""
    inputs = np.asarray(inputs, float)
    if inputs.shape[1] == HybridInput.SIZE + NUM_SLACKS:
        return inputs
    return np.concatenate([inputs[:, :HybridInput.SIZE], np.zeros((inputs.shape[0], NUM_SLACKS))], axis=1)
