"""Cell plastic flow (plastic_flow "cell", with regularization "cell", triangles): one
plastic strain tensor per cell instead of one plastic strain per bond, as Taichi functions;
the numpy twin is ``ti_swdvib.reference.cell_flow``.

The cell yields as a whole: Rankine in strain units with linear hardening, the yield
function c_tr tr(Ee) + c_1 Ee_1 - (eps_y + h_p gamma) of the elastic strain Ee = E - Ep
(the largest principal stress of the isotropic response to Ee, over E'), associated flow
dEp = dgamma n n along its principal direction n. Each bond then acts about the plastic
strain n_e . Ep . n_e of its direction, each corner about the angle change Ep gives it
(docs/physics.md). Why: with one plastic strain per bond, a cell's plastic stiffness
depends on how its three bonds lie to the load, so under a uniform load the cells yield
unlike each other and the most yielded ones reach the peak first.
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
