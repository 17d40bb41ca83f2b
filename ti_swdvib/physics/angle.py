"""Three-body corner term 1/2 lambda (theta - theta0)^2 (Eq. 5) as Taichi functions."""
import math

import taichi as ti


@ti.func
def wrap_angle(d):
    """d wrapped to (-pi, pi] [rad]: keeps the term smooth when a corner opens past pi or
    a cell inverts."""
    if d > math.pi:
        d -= 2.0 * math.pi
    elif d < -math.pi:
        d += 2.0 * math.pi
    return d


#: |y| / x below which small_atan2 uses its series: the first term left out,
#: t^15 / 15, is below 1e-18 t there, under f64 rounding
SERIES_LIMIT = 0.0625


@ti.func
def series_applies(y, x):
    """Whether small_atan2(y, x) takes its series: x > 0 and |y| <= x / 16."""
    return x > 0.0 and ti.abs(y) <= SERIES_LIMIT * x


@ti.func
def atan_series(y, x):
    """atan(y / x) [rad] by its odd Taylor series to t^13, exact to rounding where
    series_applies(y, x); branch-free, so a block of cells vectorises it (forces.py)."""
    t = y / x
    t2 = t * t
    p = 1.0 / 13.0
    p = ((((((p * t2 - 1.0 / 11.0) * t2 + 1.0 / 9.0) * t2 - 1.0 / 7.0) * t2 + 1.0 / 5.0)
          * t2 - 1.0 / 3.0) * t2 + 1.0)
    return t * p


@ti.func
def small_atan2(y, x):
    """atan2(y, x) [rad], by an odd Taylor series when the angle is small (|y| <= x / 16):
    corner changes and edge rotations of a lattice under load are almost always small,
    and the series costs a division and a few multiply-adds where atan2 is a library
    call. Exact to rounding (f64 and f32) in either branch."""
    r = 0.0 * y
    if series_applies(y, x):
        r = atan_series(y, x)
    else:
        r = ti.atan2(y, x)
    return r


@ti.func
def corner_turn(a, b, a0, b0):
    """(y, x) of the rotation taking a corner with reference edges a0, b0 to current edges
    a, b: (a x b)(a0 . b0) - (a . b)(a0 x b0) and (a . b)(a0 . b0) + (a x b)(a0 x b0); its
    angle atan2(y, x) is the corner's change (corner_delta)."""
    cr = a[0] * b[1] - a[1] * b[0]
    dt = a.dot(b)
    cr0 = a0[0] * b0[1] - a0[1] * b0[0]
    dt0 = a0.dot(b0)
    return cr * dt0 - dt * cr0, dt * dt0 + cr * cr0


@ti.func
def corner_delta(a, b, a0, b0):
    """theta - theta0 [rad] in (-pi, pi] of a corner with current edges a, b and reference
    edges a0, b0: the angle of the rotation taking the reference corner to the current
    one (corner_turn), so it needs no stored theta0 and no wrapping."""
    y, x = corner_turn(a, b, a0, b0)
    return small_atan2(y, x)


@ti.func
def edge_turn(D, du):
    """(y, x) of the rotation of an edge from its reference vector D to D + du: D x du and
    D.D + D.du, its angle atan2(y, x). It takes no difference of nearly equal angles, so
    f32 resolves the rotation to its own relative precision (an f32 triangle's corner
    changes are differences of these, forces.py)."""
    return D[0] * du[1] - D[1] * du[0], D.dot(D) + D.dot(du)


@ti.func
def corner_forces(a, b, torque, inv_a2, inv_b2):
    """Forces on the far ends J (of a) and K (of b) of a corner carrying lambda dtheta;
    inv_a2 = 1/|a|^2 and inv_b2 = 1/|b|^2 [1/m^2] come from the cell's bond lengths.

    d theta/d x_J = (a_y, -a_x)/|a|^2, d theta/d x_K = (-b_y, b_x)/|b|^2; the corner
    node I takes minus their sum.
    """
    fJ = (-torque * inv_a2) * ti.Vector([a[1], -a[0]])
    fK = (-torque * inv_b2) * ti.Vector([-b[1], b[0]])
    return fJ, fK


@ti.func
def corner_forces_3d(a, b, n, torque, inv_a2, inv_b2):
    """Forces on the far ends J (of a) and K (of b) of a 3D corner carrying lambda dtheta,
    with n the unit normal of a x b (corner_delta_3d) and inv_a2 = 1/|a|^2, inv_b2 =
    1/|b|^2 [1/m^2]: d theta/d x_J = (a x n)/|a|^2, d theta/d x_K = (n x b)/|b|^2 (no
    1/sin theta); the corner node I takes minus their sum. Collinear edges (n = 0) carry
    no torque: the unsigned angle has a kink there."""
    fJ = (-torque * inv_a2) * a.cross(n)
    fK = (-torque * inv_b2) * n.cross(b)
    return fJ, fK


@ti.func
def corner_delta_3d(a, b, a0, b0):
    """(theta - theta0 [rad], unit normal (a x b) / |a x b|) of a tetrahedron's corner
    (current edges a, b; reference a0, b0), with theta = atan2(|a x b|, a . b) in [0, pi]
    (accurate at every angle, unlike acos): atan2 of s d0 - d s0 over d d0 + s s0
    (s = |a x b|, d = a . b), one atan2 and no stored theta0, like corner_delta in 2D. The
    normal (zero for collinear edges) is what the corner's forces need (corner_forces_3d),
    so its cross product is taken once."""
    c = a.cross(b)
    s = c.norm()
    n = c * 0.0
    if s > 0.0:
        n = c / s
    d = a.dot(b)
    s0 = a0.cross(b0).norm()
    d0 = a0.dot(b0)
    return small_atan2(s * d0 - d * s0, d * d0 + s * s0), n
