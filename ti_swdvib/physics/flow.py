"""Cell plastic flow (plastic_flow "cell", with regularization "cell"; triangles and
tetrahedra): one plastic strain tensor per cell instead of one plastic strain per bond, as
Taichi functions; the numpy twin is ``ti_swdvib.reference.cell_flow``.

The cell yields as a whole: Rankine in strain units with linear hardening, the yield
function c_tr tr(Ee) + c_1 Ee_1 - (eps_y + h_p gamma) of the elastic strain Ee = E - Ep
(the largest principal stress of the isotropic response to Ee, over E'), associated flow
dEp = dgamma n n along its principal direction n. Each bond then acts about the plastic
strain n_e . Ep . n_e of its direction, each corner about the angle change Ep gives it
(docs/physics.md). Why: with one plastic strain per bond, a cell's plastic stiffness
depends on how its three bonds lie to the load, so under a uniform load the cells yield
unlike each other and the most yielded ones reach the peak first.

Triangles carry the tensor as its three components (P00, P11, P01), tetrahedra as a 3 x 3
matrix. A tetrahedron's six bond directions span the symmetric 3 x 3 tensors, and the
tensor with the bond projections p_e is P = sum_e p_e D_e with the dual tensors
D_e = -|d_e|^2 sym(g_i (x) g_j) of its edges e = (i, j), g_a = grad N_a the gradients of
its linear shape functions (g_a . d_e = delta_aj - delta_ai, so d_e . D_f . d_e / |d_e|^2
is 1 for f = e and 0 otherwise): no 6 x 6 solve.
"""
import taichi as ti


@ti.func
def yield_step(kappa_e, gam, eps_y, h_p, c_tr, c_1):
    """dgamma [-] of one return-mapping step of a cell whose elastic strain has the
    equivalent strain kappa_e (``softening.rankine`` of E - P) and hardening variable gam:
    the flow dgamma n n lowers the yield function kappa_e - eps_y - h_p gam by
    dgamma (c_tr + c_1 + h_p), so the step is exact; 0 inside the yield surface."""
    f = kappa_e - (eps_y + h_p * gam)
    dg = 0.0 * f
    if f > 0.0:
        dg = f / (c_tr + c_1 + h_p)
    return dg


@ti.func
def tensor_of(Xr, p, bond_nodes: ti.template()):
    """The plastic strain tensor (P00, P11, P01) [-] of a triangle whose bonds have the
    plastic strains p (3,): the three bond directions of a cell with area span the
    symmetric 2 x 2 tensors, d_e . P . d_e / |d_e|^2 = p_e."""
    i0, j0 = ti.static(bond_nodes[0])
    i1, j1 = ti.static(bond_nodes[1])
    i2, j2 = ti.static(bond_nodes[2])
    d0, d1, d2 = Xr[j0, :] - Xr[i0, :], Xr[j1, :] - Xr[i1, :], Xr[j2, :] - Xr[i2, :]
    A = ti.Matrix([[d0[0] * d0[0], d0[1] * d0[1], 2.0 * d0[0] * d0[1]],
                   [d1[0] * d1[0], d1[1] * d1[1], 2.0 * d1[0] * d1[1]],
                   [d2[0] * d2[0], d2[1] * d2[1], 2.0 * d2[0] * d2[1]]])
    q = ti.Vector([p[0] * d0.norm_sqr(), p[1] * d1.norm_sqr(), p[2] * d2.norm_sqr()])
    P = A.inverse() @ q
    return P[0], P[1], P[2]


@ti.func
def along(d, P00, P11, P01):
    """Strain d . P . d / |d|^2 [-] of the symmetric tensor P along the vector d."""
    return (d[0] * d[0] * P00 + d[1] * d[1] * P11 + 2.0 * d[0] * d[1] * P01) / d.norm_sqr()


@ti.func
def rotation(d, P00, P11, P01):
    """Rotation [rad] of the vector d under the strain P: (d x P d) / |d|^2 (the skew part
    of a displacement gradient turns all edges alike and leaves the angles)."""
    return (d[0] * (P01 * d[0] + P11 * d[1]) - d[1] * (P00 * d[0] + P01 * d[1])) / d.norm_sqr()


@ti.func
def tensor_of_3d(Xr, Gi, p, bond_nodes: ti.template()):
    """The plastic strain tensor (3 x 3) [-] of a tetrahedron (reference positions Xr
    relative to node 0, NV x 3; Gi = [X1 X2 X3]^-1, row a - 1: grad N_a, a = 1..3) whose six
    bonds have the plastic strains p: sum_e p_e D_e (module docstring)."""
    g = ti.Matrix.rows([-(Gi[0, :] + Gi[1, :] + Gi[2, :]), Gi[0, :], Gi[1, :], Gi[2, :]])
    P = 0.0 * Gi
    for e in ti.static(range(6)):
        i, j = ti.static(bond_nodes[e])
        d = Xr[j, :] - Xr[i, :]
        gi, gj = g[i, :], g[j, :]
        P += (-0.5 * p[e] * d.norm_sqr()) * (gi.outer_product(gj) + gj.outer_product(gi))
    return P


@ti.func
def along_3d(d, P):
    """Strain d . P . d / |d|^2 [-] of the symmetric 3 x 3 tensor P along the vector d."""
    return d.dot(P @ d) / d.norm_sqr()


@ti.func
def corner_change_3d(a, b, P):
    """Change [rad] of the (unsigned) angle between the edges a and b under the small strain
    P: the linearised change of acos(a . b / |a| |b|),
    -(2 a.P.b - a.b (a.P.a / |a|^2 + b.P.b / |b|^2)) / |a x b|."""
    Pa, Pb = P @ a, P @ b
    return -(2.0 * a.dot(Pb) - a.dot(b) * (a.dot(Pa) / a.norm_sqr() + b.dot(Pb) / b.norm_sqr())) \
        / a.cross(b).norm()
