"""What a signed-distance query does not give, for one point, compiled with numba: the turn of the
distance field's gradient (its derivative, the surface's curvature seen from the point) and the contact
frame at any angle with its derivative.

SceneGraph's point query (`QueryObject.ComputeSignedDistanceToPoint`) gives the distance D, the unit
gradient g = grad_W and the nearest geometry; the closest point is p - D g. From the shape's kind and
size (`Environment.shape_table`, `Environment.planes`) and that point, `gradient_derivative` gives
dg/dp, the sum over the surface's principal directions t_i of k_i / (1 + D k_i) t_i t_i^T (k_i the
principal curvature at the closest point; inf on an edge or corner, where the term is 1 / D):
 - polytope (box, convex mesh): 0 on a face, (I - g g^T - e e^T) / D beside an edge along e,
   (I - g g^T) / D beside a corner; 0 inside (each face region's gradient is constant);
 - sphere of radius r: (I - g g^T) / (D + r);
 - cylinder of radius r: (I - g g^T - a a^T) / (D + r) beside its side (a the axis), 0 beside a cap,
   b b^T / D + (g . e_r) / rho c c^T beside a rim (the circle's distance: b the direction across the
   rim in the plane of g and a, c = a x e_r along it, rho the point's distance from the axis);
 - capsule of radius r: as a cylinder's side beside its side, as a sphere's beside its caps.
`frame` is the contact frame of a surface at any angle (`geometry.frame_from_gradient`).
tests/test_environment.py holds these against central differences of the query itself."""

import numba
import numpy as np

# error_model="numpy": a division by zero gives inf or NaN, as in the numpy model, instead of raising.
_jit = numba.njit(cache=True, error_model="numpy")

# Shape kinds in `Environment.shape_table`'s first column.
POLYTOPE, SPHERE, CYLINDER, CAPSULE = 0, 1, 2, 3
# Layout of a shape table row: kind, R_WG (9, row-major), p_WG (3), radius (m), half length (m),
# first plane row, plane count (polytopes: `Environment.planes`, rows [n_W (3), offset (m)]).
KIND, ROTATION, TRANSLATION, RADIUS, HALF_LENGTH, FIRST_PLANE, PLANE_COUNT = 0, 1, 10, 13, 14, 15, 16
TABLE_COLUMNS = 17
# A closest point within this distance (m) of a face plane, rim or cap lies on it.
ON_SURFACE = 1e-9
# Below this horizontal norm of the normal the surface is taken as horizontal (geometry.HORIZONTAL).
HORIZONTAL = 1e-9


@_jit
def gradient_derivative(p, distance, gradient, shape, planes, out):
    """dg/dp (3, 3) at the point p (3,) of the query's (distance (m), unit gradient (3,)) to the shape
    with table row `shape` (TABLE_COLUMNS,), into `out` (see the module); zero on the surface."""
    out[:] = 0.0
    if distance == 0.0 or not np.isfinite(distance):
        return
    kind = int(shape[KIND])
    if kind == SPHERE:
        _project_out(gradient, 1.0 / (distance + shape[RADIUS]), out)
        return
    if kind == POLYTOPE:
        if distance < 0.0:
            return
        n_closest = 0.0
        on = 0
        e0, e1, e2 = 0.0, 0.0, 0.0
        first = int(shape[FIRST_PLANE])
        # The closest point p - D g against each face plane n . x = offset.
        for f in range(first, first + int(shape[PLANE_COUNT])):
            n_closest = (planes[f, 0] * (p[0] - distance * gradient[0]) + planes[f, 1] * (p[1] - distance * gradient[1])
                         + planes[f, 2] * (p[2] - distance * gradient[2]))
            if abs(n_closest - planes[f, 3]) <= ON_SURFACE * (1.0 + abs(planes[f, 3])):
                if on == 0:
                    e0, e1, e2 = planes[f, 0], planes[f, 1], planes[f, 2]
                elif on == 1:  # the edge's direction, n1 x n2
                    a0, a1, a2 = e0, e1, e2
                    e0 = a1 * planes[f, 2] - a2 * planes[f, 1]
                    e1 = a2 * planes[f, 0] - a0 * planes[f, 2]
                    e2 = a0 * planes[f, 1] - a1 * planes[f, 0]
                    norm = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                    e0, e1, e2 = e0 / norm, e1 / norm, e2 / norm
                on += 1
        if on <= 1:
            return
        _project_out(gradient, 1.0 / distance, out)
        if on == 2:
            edge = np.array([e0, e1, e2])
            _project_out_more(edge, 1.0 / distance, out)
        return
    # Cylinder and capsule: the point in the shape's frame, its axis the shape's z.
    R = shape[ROTATION:ROTATION + 9]
    d0, d1, d2 = p[0] - shape[TRANSLATION], p[1] - shape[TRANSLATION + 1], p[2] - shape[TRANSLATION + 2]
    z = R[2] * d0 + R[5] * d1 + R[8] * d2  # R_GW (p - p_WG), its z
    axis = np.array([R[2], R[5], R[8]])
    radius, half = shape[RADIUS], shape[HALF_LENGTH]
    radial = np.empty(3)
    for i in range(3):
        radial[i] = p[i] - shape[TRANSLATION + i] - z * axis[i]
    rho = np.sqrt(radial[0] * radial[0] + radial[1] * radial[1] + radial[2] * radial[2])
    if kind == CAPSULE:
        _project_out(gradient, 1.0 / (distance + radius), out)
        if abs(z) < half:
            _project_out_more(axis, 1.0 / (distance + radius), out)
        return
    # Cylinder: the closest point's axial coordinate and distance from the axis.
    z_closest = z - distance * (axis[0] * gradient[0] + axis[1] * gradient[1] + axis[2] * gradient[2])
    rho_closest = 0.0
    for i in range(3):
        c = radial[i] - distance * (gradient[i] - (axis[0] * gradient[0] + axis[1] * gradient[1]
                                                   + axis[2] * gradient[2]) * axis[i])
        rho_closest += c * c
    rho_closest = np.sqrt(rho_closest)
    on_side = abs(rho_closest - radius) <= ON_SURFACE * (1.0 + radius)
    on_cap = abs(abs(z_closest) - half) <= ON_SURFACE * (1.0 + half)
    if not on_side:  # beside a cap (or inside, nearest a cap): flat
        return
    if not on_cap or distance < 0.0:  # beside the side: the circle's turn only
        _project_out(gradient, 1.0 / (distance + radius), out)
        _project_out_more(axis, 1.0 / (distance + radius), out)
        return
    # Beside the rim: across it 1 / D, along it (g . e_r) / rho.
    e_r = radial / rho
    along = np.array([axis[1] * e_r[2] - axis[2] * e_r[1], axis[2] * e_r[0] - axis[0] * e_r[2],
                      axis[0] * e_r[1] - axis[1] * e_r[0]])
    cos_beta = gradient[0] * e_r[0] + gradient[1] * e_r[1] + gradient[2] * e_r[2]
    _project_out(gradient, 1.0 / distance, out)
    _project_out_more(along, 1.0 / distance - cos_beta / rho, out)


@_jit
def _project_out(u, scale, out):
    """out = scale (I - u u^T) for a unit u."""
    for i in range(3):
        for k in range(3):
            out[i, k] = scale * ((1.0 if i == k else 0.0) - u[i] * u[k])


@_jit
def _project_out_more(u, scale, out):
    """out -= scale u u^T."""
    for i in range(3):
        for k in range(3):
            out[i, k] -= scale * u[i] * u[k]


@_jit
def frame(gradient, derivative, e_n, de_n, e_t, de_t, e_b, de_b):
    """The contact frame (e_n, e_t, e_b) and its derivatives d/dp (3, 3) from the field's unit gradient
    and the gradient's derivative, into the arrays given: geometry.frame_from_gradient and
    geometry.frame_derivatives. All zero with no gradient (no walls)."""
    gx, gy, gz = gradient[0], gradient[1], gradient[2]
    if gx == 0.0 and gy == 0.0 and gz == 0.0:
        e_n[:] = e_t[:] = e_b[:] = 0.0
        de_n[:] = de_t[:] = de_b[:] = 0.0
        return
    for i in range(3):
        e_n[i] = gradient[i]
        for k in range(3):
            de_n[i, k] = derivative[i, k]
    horizontal = np.sqrt(gx * gx + gy * gy)
    if horizontal > HORIZONTAL:  # h = g x e_z
        h0, h1, h2 = gy, -gx, 0.0
        for k in range(3):
            de_t[0, k], de_t[1, k], de_t[2, k] = derivative[1, k], -derivative[0, k], 0.0
    else:  # a horizontal surface: h = g x e_x
        h0, h1, h2 = 0.0, gz, -gy
        for k in range(3):
            de_t[0, k], de_t[1, k], de_t[2, k] = 0.0, derivative[2, k], -derivative[1, k]
    norm = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    e_t[0], e_t[1], e_t[2] = h0 / norm, h1 / norm, h2 / norm
    # de_t = (I - e_t e_t^T) dh / |h|.
    for k in range(3):
        along = e_t[0] * de_t[0, k] + e_t[1] * de_t[1, k] + e_t[2] * de_t[2, k]
        for i in range(3):
            de_t[i, k] = (de_t[i, k] - along * e_t[i]) / norm
    # e_b = e_t x e_n, de_b = de_t x e_n + e_t x de_n (column by column).
    e_b[0] = e_t[1] * e_n[2] - e_t[2] * e_n[1]
    e_b[1] = e_t[2] * e_n[0] - e_t[0] * e_n[2]
    e_b[2] = e_t[0] * e_n[1] - e_t[1] * e_n[0]
    for k in range(3):
        de_b[0, k] = de_t[1, k] * e_n[2] - de_t[2, k] * e_n[1] + e_t[1] * de_n[2, k] - e_t[2] * de_n[1, k]
        de_b[1, k] = de_t[2, k] * e_n[0] - de_t[0, k] * e_n[2] + e_t[2] * de_n[0, k] - e_t[0] * de_n[2, k]
        de_b[2, k] = de_t[0, k] * e_n[1] - de_t[1, k] * e_n[0] + e_t[0] * de_n[1, k] - e_t[1] * de_n[0, k]


@_jit
def gradient_derivatives(points, distance, gradient, index, table, planes, out):
    """`gradient_derivative` for points (n, 3) with the query's distance (n,), gradient (n, 3) and
    nearest shape's row in `table` (n,; -1: none, zero), into out (n, 3, 3)."""
    for k in range(points.shape[0]):
        if index[k] < 0:
            out[k] = 0.0
        else:
            gradient_derivative(points[k], distance[k], gradient[k], table[index[k]], planes, out[k])


@_jit
def frames(gradients, derivatives, e_n, de_n, e_t, de_t, e_b, de_b):
    """`frame` for n points: gradients (n, 3), derivatives (n, 3, 3), into the (n, 3) and (n, 3, 3) arrays."""
    for k in range(gradients.shape[0]):
        frame(gradients[k], derivatives[k], e_n[k], de_n[k], e_t[k], de_t[k], e_b[k], de_b[k])
