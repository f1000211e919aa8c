"""Whole-body clearance: the ball, the column and the hands kept a margin from the shapes they must not touch.

The hands have contact rows against the contact surfaces (contact.hybrid, contact.soft); the rest of
the robot is the ball and the column, as spheres (srb.SrbParameters.body_spheres, rows [c_B (3),
radius]: the ball and spheres along the column's axis). Sphere j of state x is centred at
    c_j(x) = [p_x, p_y, r_ball] + R_WB(psi, theta, phi) c_B,j          (world, m)
and its gap is D(c_j) - radius_j, D the environment's signed distance to every shape present at the
time (geometry.Environment, select PRESENT: the walls and the obstacles that have appeared; the floor
is not one of them, the ball rolls on it by its joints). The hands, spheres of the arms' hand_radius
at FK(x), are kept clear the same way of the obstacles present (select PRESENT_OBSTACLES: they push on
the walls, so a wall is no obstacle to them). The clearance spheres are the body's NUM_BODY_SPHERES,
then the NUM_ARMS hands: NUM_SPHERES gaps a state. In a scenario the environment is
`Scene.environment` (with arm contacts off `Scene.drive_environment`, whose walls are obstacles too),
and the time is the MPC tick's: an obstacle is seen from the tick at which it has appeared, as the
reference planner sees it. Both MPCs ask gap_j >= ContactParams.body_clearance (hand_clearance for a
hand; `margins`): the hybrid MPC as
linearised rows at the end of each stage, x_{k+1} = x_k + dt f(x_k, u_k) (where its gap row is
taken), relaxed only by its elastic twin (mpc.hybrid_slack); the contact-implicit MPC as a penalty on
the gaps below the clearance (`shortfall`). Those margins start from the measured state: a sphere
the tick's measurement finds nearer than its margin (a shove put the column against the wall) is
asked `recovering_margins` instead: no nearer than its approach carries it braked at
ContactParams.clearance_deceleration, and not to be clear one stage later, which no input can do
and which made the hybrid MPC's relaxed plans lunge away from the wall and tip the robot over. With no shapes a gap is inf, which only ever meets ">=":
it is reported as 1 km, which is exact there.
All functions are batched over states (n, 16); those that say so are complex-step safe.
"""

import numpy as np

from wallbounce.contact.compiled_geometry import PRESENT, PRESENT_OBSTACLES
from wallbounce.contact.geometry import Environment
from wallbounce.model import layout, srb

# A gap with no shape in the scene (inf) as a finite value: it only ever meets ">= clearance".
FAR = 1e3
# The clearance spheres: the body's, then the hands.
NUM_SPHERES = srb.NUM_BODY_SPHERES + layout.NUM_ARMS
BODY, HANDS = slice(0, srb.NUM_BODY_SPHERES), slice(srb.NUM_BODY_SPHERES, NUM_SPHERES)


def sphere_centres(model: srb.SrbParameters, x: np.ndarray, kinematics: srb.Kinematics | None = None) -> np.ndarray:
    """c_j (n, NUM_BODY_SPHERES, 3), world, m, for states x (n, 16); complex safe."""
    k = kinematics or srb.Kinematics(model, x)
    return k.ball_centre[:, None, :] + np.einsum("nij,bj->nbi", k.R, model.body_spheres[:, :3])


def centre_jacobians(model: srb.SrbParameters, x: np.ndarray, kinematics: srb.Kinematics | None = None) -> np.ndarray:
    """dc_j/dx (n, NUM_BODY_SPHERES, 3, 16): the ball position's columns the identity in x and y, each
    Euler angle's e_j the column W_j x (R c_B,j) (dR/de_j = [W_j]x R, W the Euler-rate map), the
    rest zero (a sphere moves with the base pose only)."""
    k = kinematics or srb.Kinematics(model, x)
    offsets = np.einsum("nij,bj->nbi", k.R, model.body_spheres[:, :3])  # (n, B, 3)
    J = np.zeros((x.shape[0], offsets.shape[1], 3, layout.STATE_SIZE), dtype=offsets.dtype)
    J[:, :, 0, layout.POSITION.start] = J[:, :, 1, layout.POSITION.start + 1] = 1.0
    W_columns = np.swapaxes(k.W, 1, 2)  # [knot, j, xyz]
    J[..., layout.EULER] = np.swapaxes(srb.cross(W_columns[:, None, :, :], offsets[:, :, None, :]), 2, 3)
    return J


def _gap(distance, radius):
    """D - radius, FAR where D is inf (no shape seen)."""
    return np.where(np.isinf(distance.real), FAR, distance - radius)


def gaps(model: srb.SrbParameters, environment: Environment, x: np.ndarray, time: float) -> np.ndarray:
    """(n, NUM_SPHERES) m: the body spheres' gaps D(c_j) - radius_j to every shape present at `time`
    (s), then the hands' to the obstacles present then; FAR with none; complex safe."""
    kinematics = srb.Kinematics(model, x)
    centres = sphere_centres(model, x, kinematics)
    hands = srb.hand_positions(model, x, kinematics)
    n, count = centres.shape[:2]
    body = np.reshape(environment.signed_distance(centres.reshape(-1, 3), PRESENT, time), (n, count))
    hand = np.reshape(environment.signed_distance(hands.reshape(-1, 3), PRESENT_OBSTACLES, time), (n, -1))
    return np.concatenate([_gap(body, model.body_spheres[:, 3]), _gap(hand, model.arms.hand_radius)], axis=1)


def gaps_and_jacobians(model: srb.SrbParameters, environment: Environment, x: np.ndarray, time: float):
    """(`gaps` (n, NUM_SPHERES), d gaps / dx (n, NUM_SPHERES, 16)) at real states: the field's gradient
    at each centre (its unit normal, zero with no shapes) through `centre_jacobians` and the hands'
    (srb.hand_jacobians)."""
    kinematics = srb.Kinematics(model, x)
    centres = sphere_centres(model, x, kinematics)
    hands, hands_x = srb.hand_jacobians(model, x, kinematics)
    n, count = centres.shape[:2]
    distance, gradient, _ = environment.query(centres.reshape(-1, 3), PRESENT, time)
    hand_distance, hand_gradient, _ = environment.query(hands.reshape(-1, 3), PRESENT_OBSTACLES, time)
    values = np.concatenate([_gap(distance.reshape(n, count), model.body_spheres[:, 3]),
                             _gap(hand_distance.reshape(n, -1), model.arms.hand_radius)], axis=1)
    jacobians = np.concatenate([
        np.einsum("nbi,nbix->nbx", gradient.reshape(n, count, 3), centre_jacobians(model, x, kinematics)),
        np.einsum("nbi,nbix->nbx", hand_gradient.reshape(n, -1, 3), hands_x)], axis=1)
    return values, jacobians


def stage_gaps(model: srb.SrbParameters, environment: Environment, x: np.ndarray, u: np.ndarray, dt,
               time: float) -> np.ndarray:
    """`gaps` (n, NUM_SPHERES) at the stages' ends x + dt f(x, u), for states x (n, 16), hybrid inputs
    u (n, 15), the interval dt (s; a number, or (n, 1)) and the shapes present at `time` (s); complex
    safe (the hybrid rows' reference)."""
    return gaps(model, environment, x + dt * srb.dynamics(model, x, u), time)


def margins(contact) -> np.ndarray:
    """(NUM_SPHERES,) m: each clearance sphere's margin, ContactParams.body_clearance for the body's
    and hand_clearance for the hands."""
    return np.concatenate([np.full(srb.NUM_BODY_SPHERES, contact.body_clearance),
                           np.full(layout.NUM_ARMS, contact.hand_clearance)])


def start_gaps_and_rates(model: srb.SrbParameters, environment: Environment, x0: np.ndarray,
                         time: float) -> tuple[np.ndarray, np.ndarray]:
    """(gaps (NUM_SPHERES,) m, their rates (NUM_SPHERES,) m/s) at the measured state x0 (16,): `gaps`
    at the shapes present at `time` (s), and d gap / dt as the base moves them, the gaps' Jacobian on
    the base pose times its velocity (srb.base_velocity; a hand's joint rates, inputs of the MPCs
    that they are free to choose, are left out). A sphere that sees no shape: FAR, rate 0."""
    x0 = np.asarray(x0, float)[None]
    values, jacobians = gaps_and_jacobians(model, environment, x0, time)
    rates = jacobians[0, :, layout.BASE_POSE] @ srb.base_velocity(model, x0)[0]
    return values[0], np.where(values[0] >= FAR, 0.0, rates)


def recovering_margins(margins: np.ndarray, start_gaps: np.ndarray, start_rates: np.ndarray,
                       elapsed: np.ndarray, deceleration: float, delay: float = 0.0) -> np.ndarray:
    """(len(elapsed), NUM_SPHERES) m: the clearance asked of each sphere `elapsed` (s, >= 0) after
    the measurement. A sphere whose start gap g_0 (`start_gaps`) is at least its margin c (`margins`)
    is asked c throughout; one nearer than c is asked min(c, g(t)), g the gap it keeps if it goes on
    at its measured rate gdot = min(gdot_0, 0) (`start_rates`; one moving away is not asked to go on)
    for the first d (`delay`, s: what the inputs cannot change, a first stage's end having its
    start's pose), then stops at the `deceleration` a (m/s^2) and stays:

        g(t) = g_0 + gdot (min(t, d) + s) + a s^2 / 2,    s = min(max(t - d, 0), -gdot / a),

    at least g_0 + gdot d - gdot^2 / 2a. A sphere standing still is asked to come no nearer. Nor is it
    asked to get clear: the robot recovers as its tracking cost takes it, each tick's measurement
    starting the rows from where that left it, up to c (a row asking a recovery had no solution: to
    move its column away a ball-balancing robot must lean, and to start a lean it rolls its ball one
    way, which brings the column's foot or its top nearer the wall). Never more than c, so a sphere
    clear of its margin is asked exactly what it was."""
    start_gaps, start_rates = np.asarray(start_gaps, float), np.asarray(start_rates, float)
    t = np.asarray(elapsed, float)[:, None]
    rate = np.minimum(start_rates, 0.0)
    braking = np.clip(t - delay, 0.0, -rate / deceleration)
    reach = start_gaps + rate * (np.minimum(t, delay) + braking) + 0.5 * deceleration * braking * braking
    return np.where(start_gaps < margins, np.minimum(margins, reach), margins)


def start_margins(model: srb.SrbParameters, environment: Environment, contact, x0: np.ndarray, time: float,
                  elapsed: np.ndarray, delay: float) -> np.ndarray | None:
    """`recovering_margins` (len(elapsed), NUM_SPHERES) m from the measured state x0 (16,) at `time`
    (s; `start_gaps_and_rates`), braked at contact.clearance_deceleration, at `elapsed` (s) after it;
    None where no sphere is nearer than its margin: the MPCs then keep their margins' bounds."""
    gaps, rates = start_gaps_and_rates(model, environment, x0, time)
    margin = margins(contact)
    if np.all(gaps >= margin):
        return None
    return recovering_margins(margin, gaps, rates, elapsed, contact.clearance_deceleration, delay)


def shortfall(gap: np.ndarray, clearance) -> np.ndarray:
    """min(gap - clearance, 0) (m): how far each sphere is nearer than its clearance (a number, or
    `margins`), 0 beyond it."""
    return np.minimum(gap - clearance, 0.0)
