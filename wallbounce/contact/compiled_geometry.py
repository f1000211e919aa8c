"""The distance field of the primitive shapes, and what a signed-distance query does not give, for one
point, compiled with numba: the signed distance and its gradient (box at any pose, sphere, cylinder,
capsule), the turn of the gradient (its derivative, the surface's curvature seen from the point) and
the contact frame at any angle with its derivative.

SceneGraph's point query (`QueryObject.ComputeSignedDistanceToPoint`) gives the distance D, the unit
gradient g = grad_W and the nearest geometry; the closest point is p - D g. It costs about 1.9 us a
point through the Python bindings, which at the hybrid tick's 80 hand centres was a third of the
tick, so for the primitive kinds `signed_distance` repeats it in closed form (Drake's own formulas,
distance_to_point_callback.h, the same conventions: a box's gradient inside is its nearest face's
normal, the first axis of equals) and `nearest` takes the minimum over shapes (the first of equals),
callable from compiled code with no Python call per point. The query stays the reference (tests/
test_shapes.py holds the two equal at random points inside, outside and beside edges and corners)
and the only path for a convex mesh, which has no closed form here: a scene with one uses the query
for every point (`Environment.primitive`). From the shape's kind and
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

# Shape kinds in `Environment.shape_table`'s first column: POLYTOPE a convex mesh (planes only, no
# closed-form distance here), BOX a box (planes for the gradient's turn, half extents for the distance).
POLYTOPE, SPHERE, CYLINDER, CAPSULE, BOX = 0, 1, 2, 3, 4
# Layout of a shape table row: kind, R_WG (9, row-major), p_WG (3), radius (m), half length (m),
# first plane row, plane count (polytopes: `Environment.planes`, rows [n_W (3), offset (m)]), a box's
# half extents (3, m), the time the shape appears (s), 1 for a contact surface (the hands push on it)
# and 0 for an obstacle (kept clear of only).
KIND, ROTATION, TRANSLATION, RADIUS, HALF_LENGTH, FIRST_PLANE, PLANE_COUNT, HALF_EXTENTS = 0, 1, 10, 13, 14, 15, 16, 17
APPEAR_TIME, SURFACE = 20, 21
TABLE_COLUMNS = 22
# Which shapes a query sees (`nearest`'s `select`): SURFACES the contact surfaces (the hands' contact
# rows; all of them, whatever the time), PRESENT every shape that has appeared by the query's time (the
# body's clearance), PRESENT_OBSTACLES the obstacles among those (the hands' clearance).
SURFACES, PRESENT, PRESENT_OBSTACLES = 0, 1, 2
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
    if kind == POLYTOPE or kind == BOX:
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


# --- the primitives' signed distance (Drake's ComputeSignedDistanceToPoint in closed form) -----------------

@_jit
def signed_distance(p, shape, gradient):
    """The signed distance (m, negative inside) from the point p (3,) to the primitive shape with table
    row `shape` (BOX, SPHERE, CYLINDER or CAPSULE), its unit gradient (world) into `gradient` (3,), as
    SceneGraph's point query gives them; NaN for a POLYTOPE (a convex mesh: use the query)."""
    kind = int(shape[KIND])
    R = shape[ROTATION:ROTATION + 9]
    d0, d1, d2 = p[0] - shape[TRANSLATION], p[1] - shape[TRANSLATION + 1], p[2] - shape[TRANSLATION + 2]
    # The point in the shape's frame, q = R_WG^T (p - p_WG).
    q0 = R[0] * d0 + R[3] * d1 + R[6] * d2
    q1 = R[1] * d0 + R[4] * d1 + R[7] * d2
    q2 = R[2] * d0 + R[5] * d1 + R[8] * d2
    g0, g1, g2 = 1.0, 0.0, 0.0  # the gradient in the shape's frame; +x where it is undefined (Drake's choice)
    if kind == SPHERE:
        norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        distance = norm - shape[RADIUS]
        if norm > 0.0:
            g0, g1, g2 = q0 / norm, q1 / norm, q2 / norm
    elif kind == CAPSULE:
        half = shape[HALF_LENGTH]
        z = min(max(q2, -half), half)  # the closest point of the axis segment
        e2 = q2 - z
        norm = np.sqrt(q0 * q0 + q1 * q1 + e2 * e2)
        distance = norm - shape[RADIUS]
        if norm > 0.0:
            g0, g1, g2 = q0 / norm, q1 / norm, e2 / norm
    elif kind == CYLINDER:
        radius, half = shape[RADIUS], shape[HALF_LENGTH]
        rho = np.sqrt(q0 * q0 + q1 * q1)
        u0, u1 = 1.0, 0.0  # the radial direction
        if rho > 0.0:
            u0, u1 = q0 / rho, q1 / rho
        side, cap = rho - radius, abs(q2) - half  # > 0: outside that surface's slab
        sign_z = 1.0 if q2 >= 0.0 else -1.0
        if side <= 0.0 and cap <= 0.0:  # inside: the nearer of the side and the caps
            if cap > side:
                distance, g0, g1, g2 = cap, 0.0, 0.0, sign_z
            else:
                distance, g0, g1, g2 = side, u0, u1, 0.0
        elif side <= 0.0:  # above or below a cap
            distance, g0, g1, g2 = cap, 0.0, 0.0, sign_z
        elif cap <= 0.0:  # beside the side
            distance, g0, g1, g2 = side, u0, u1, 0.0
        else:  # beside the rim
            distance = np.sqrt(side * side + cap * cap)
            g0, g1, g2 = side / distance * u0, side / distance * u1, cap / distance * sign_z
    elif kind == BOX:
        h0, h1, h2 = shape[HALF_EXTENTS], shape[HALF_EXTENTS + 1], shape[HALF_EXTENTS + 2]
        o0, o1, o2 = abs(q0) - h0, abs(q1) - h1, abs(q2) - h2  # > 0: outside that pair of faces
        s0 = 1.0 if q0 >= 0.0 else -1.0
        s1 = 1.0 if q1 >= 0.0 else -1.0
        s2 = 1.0 if q2 >= 0.0 else -1.0
        if o0 <= 0.0 and o1 <= 0.0 and o2 <= 0.0:  # inside: the nearest face (the first of equals)
            if o0 >= o1 and o0 >= o2:
                distance, g0, g1, g2 = o0, s0, 0.0, 0.0
            elif o1 >= o2:
                distance, g0, g1, g2 = o1, 0.0, s1, 0.0
            else:
                distance, g0, g1, g2 = o2, 0.0, 0.0, s2
        else:  # outside: towards the box's closest point
            c0, c1, c2 = max(o0, 0.0) * s0, max(o1, 0.0) * s1, max(o2, 0.0) * s2
            distance = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            g0, g1, g2 = c0 / distance, c1 / distance, c2 / distance
    else:
        gradient[:] = np.nan
        return np.nan
    for i in range(3):  # R_WG g
        gradient[i] = R[3 * i] * g0 + R[3 * i + 1] * g1 + R[3 * i + 2] * g2
    return distance


@_jit
def selected(shape, select, time):
    """Whether a query with `select` (SURFACES, PRESENT, PRESENT_OBSTACLES) at `time` (s) sees the shape
    with table row `shape`: a surface always for SURFACES; for the others, a shape that has appeared by
    `time` (an obstacle only, for PRESENT_OBSTACLES)."""
    surface = shape[SURFACE] != 0.0
    if select == SURFACES:
        return surface
    return shape[APPEAR_TIME] <= time and (select == PRESENT or not surface)


@_jit
def nearest(p, table, select, time, gradient, scratch):
    """(distance (m), index) of the nearest shape of `table` (primitives only) that `select` sees at
    `time` (s; `selected`) at the point p (3,), its gradient into `gradient` (3,): the minimum of
    `signed_distance` over those shapes, the first of equals; (inf, -1) and a zero gradient with
    none. `scratch`: a 3-vector."""
    best, index = np.inf, -1
    gradient[:] = 0.0
    for s in range(table.shape[0]):
        if not selected(table[s], select, time):
            continue
        distance = signed_distance(p, table[s], scratch)
        if distance < best:
            best, index = distance, s
            gradient[:] = scratch
    return best, index


@_jit
def nearest_all(points, table, select, time, distance, gradient, index):
    """`nearest` for points (n, 3), into distance (n,), gradient (n, 3), index (n,) int."""
    scratch = np.empty(3)
    for k in range(points.shape[0]):
        distance[k], index[k] = nearest(points[k], table, select, time, gradient[k], scratch)
