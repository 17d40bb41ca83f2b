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


@ti.func
def corner_delta(a, b, theta0):
    """theta - theta0 wrapped to (-pi, pi], theta = atan2(a x b, a . b) [rad]."""
    return wrap_angle(ti.atan2(a[0] * b[1] - a[1] * b[0], a.dot(b)) - theta0)


@ti.func
def edge_rotation(D, du):
    """Rotation [rad] of an edge from its reference vector D to D + du, atan2(D x du,
    D.D + D.du): it takes no difference of nearly equal angles, so f32 resolves the
    rotation to its own relative precision (corner changes are differences of these)."""
    return ti.atan2(D[0] * du[1] - D[1] * du[0], D.dot(D) + D.dot(du))


@ti.func
def corner_forces(a, b, torque):
    """Forces on the far ends J (of a) and K (of b) of a corner carrying lambda dtheta.

    d theta/d x_J = (a_y, -a_x)/|a|^2, d theta/d x_K = (-b_y, b_x)/|b|^2; the corner
    node I takes minus their sum.
    """
    fJ = -torque / a.dot(a) * ti.Vector([a[1], -a[0]])
    fK = -torque / b.dot(b) * ti.Vector([-b[1], b[0]])
    return fJ, fK
