"""Whole-body clearance: the ball and the column kept a margin from every shape of the environment.

The hands have contact rows (contact.hybrid, contact.soft); the rest of the robot is the ball and the
column, as spheres (srb.SrbParameters.body_spheres, rows [c_B (3), radius]: the ball and spheres along
the column's axis). Sphere j of state x is centred at
    c_j(x) = [p_x, p_y, r_ball] + R_WB(psi, theta, phi) c_B,j          (world, m)
and its gap is D(c_j) - radius_j (geometry.Environment's signed distance to every shape it holds; the
floor is not one of them, the ball rolls on it by its joints). In a scenario that is the MPCs'
environment, `Scene.environment`: the walls and surfaces, none with arm contacts off; obstacles that
appear later reach only the reference planner, whose footprints route the path round them. Both MPCs ask
gap_j >= ContactParams.body_clearance: the hybrid MPC as linearised rows at the end of each stage,
x_{k+1} = x_k + dt f(x_k, u_k) (where its gap row is taken), relaxed only by its elastic twin
(mpc.hybrid_slack); the contact-implicit MPC as a penalty on the gaps below the clearance
(`shortfall`). With no shapes a gap is inf, which only ever meets ">=": it is reported as 1 km, which
is exact there.
All functions are batched over states (n, 16); those that say so are complex-step safe.
"""

import numpy as np

from wallbounce.contact.geometry import Environment
from wallbounce.model import layout, srb

# A gap with no shape in the scene (inf) as a finite value: it only ever meets ">= clearance".
FAR = 1e3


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


def gaps(model: srb.SrbParameters, environment: Environment, x: np.ndarray) -> np.ndarray:
    """gap_j = D(c_j) - radius_j (n, NUM_BODY_SPHERES), m, FAR with no shapes; complex safe."""
    centres = sphere_centres(model, x)
    n, count = centres.shape[:2]
    distance = np.reshape(environment.signed_distance(centres.reshape(-1, 3)), (n, count))
    return np.where(np.isinf(distance.real), FAR, distance - model.body_spheres[:, 3])


def gaps_and_jacobians(model: srb.SrbParameters, environment: Environment, x: np.ndarray):
    """(`gaps` (n, B), d gaps / dx (n, B, 16)) at real states: the field's gradient at each centre
    (its unit normal, zero with no shapes) through `centre_jacobians`."""
    kinematics = srb.Kinematics(model, x)
    centres = sphere_centres(model, x, kinematics)
    n, count = centres.shape[:2]
    distance, gradient, _ = environment.query(centres.reshape(-1, 3))
    distance, gradient = distance.reshape(n, count), gradient.reshape(n, count, 3)
    values = np.where(np.isinf(distance), FAR, distance - model.body_spheres[:, 3])
    return values, np.einsum("nbi,nbix->nbx", gradient, centre_jacobians(model, x, kinematics))


def stage_gaps(model: srb.SrbParameters, environment: Environment, x: np.ndarray, u: np.ndarray, dt) -> np.ndarray:
    """`gaps` (n, B) at the stages' ends x + dt f(x, u), for states x (n, 16), hybrid inputs u (n, 15)
    and the interval dt (s; a number, or (n, 1)); complex safe (the hybrid rows' reference)."""
    return gaps(model, environment, x + dt * srb.dynamics(model, x, u))


def shortfall(gap: np.ndarray, clearance: float) -> np.ndarray:
    """min(gap - clearance, 0) (m): how far each sphere is nearer than the clearance, 0 beyond it."""
    return np.minimum(gap - clearance, 0.0)
