"""Cell softening (regularization "cell"): the crack band applied per cell, as Taichi
functions; the numpy twin is ``ti_swdvib.reference.cell_kappa`` / ``softening_factor``.

A cell softens as a whole once its equivalent strain kappa (the largest principal stress of
the elastic response to its strain, over E') passes kappa0: all its
bond forces and corner torques are scaled by 1 - D(kappa), with D chosen so that a
homogeneous uniaxial test sees the stress fall linearly from f_t to 0 at kappa_f, and
kappa_f so that a band one cell wide across the crack dissipates G_F (docs/physics.md).
"""
import taichi as ti


@ti.func
def green_strain(Xr, ur):
    """Green strain (E00, E11, E01) [-] of a triangle from its reference positions and
    displacements relative to node 0 (rows 1, 2 of NV x 2 matrices): E = (H + H^T +
    H^T H) / 2 with H = grad u = [du1 du2] [X1 X2]^-1 (zero under rigid rotations)."""
    a0, a1 = Xr[1, 0], Xr[1, 1]
    b0, b1 = Xr[2, 0], Xr[2, 1]
    inv_det = 1.0 / (a0 * b1 - a1 * b0)
    p0, p1 = ur[1, 0], ur[1, 1]
    q0, q1 = ur[2, 0], ur[2, 1]
    H00 = (p0 * b1 - q0 * a1) * inv_det
    H10 = (p1 * b1 - q1 * a1) * inv_det
    H01 = (q0 * a0 - p0 * b0) * inv_det
    H11 = (q1 * a0 - p1 * b0) * inv_det
    return (H00 + 0.5 * (H00 * H00 + H10 * H10), H11 + 0.5 * (H01 * H01 + H11 * H11),
            0.5 * (H01 + H10 + H00 * H01 + H10 * H11))


@ti.func
def rankine_strain(E00, E11, E01, c_tr, c_1):
    """(rankine's equivalent strain [-], the largest principal strain E1 [-]), to the same
    bits, without the eigenvector (one square root and a division fewer)."""
    half = 0.5 * (E00 - E11)
    r = ti.sqrt(half * half + E01 * E01)
    tr = E00 + E11
    E1 = 0.5 * tr + r
    return c_tr * tr + c_1 * E1, E1


@ti.func
def rankine(E00, E11, E01, c_tr, c_1):
    """The equivalent strain c_tr tr(E) + c_1 E1 [-] of a symmetric 2 x 2 strain and the
    unit eigenvector of E1: the largest principal stress of the isotropic elastic response
    to E, over E' (Rankine in strain units), with c_tr = (K2 - mu) / E', c_1 = 2 mu / E'.
    Uniaxial tension gives the axial strain; compression with free or constrained sides
    gives <= 0. Of the cell's Green strain (green_strain): the onset of its softening."""
    kappa, E1 = rankine_strain(E00, E11, E01, c_tr, c_1)
    # eigenvector of E1: the larger of (E1 - E11, E01) and (E01, E1 - E00)
    v = ti.Vector([E1 - E11, E01])
    w = ti.Vector([E01, E1 - E00])
    if w.norm_sqr() > v.norm_sqr():
        v = w
    n = ti.Vector([1.0 + 0.0 * E00, 0.0 * E00])
    nn = v.norm_sqr()
    if nn > 0.0:
        n = v / ti.sqrt(nn)
    return kappa, n


@ti.func
def width_across(Xr, n, NV: ti.template()):
    """Width [m] of the cell along n: the extent of its reference nodes projected on n
    (node 0 at the origin), i.e. the band a crack normal to n cuts through."""
    lo = 0.0 * n[0]
    hi = lo
    for a in ti.static(range(1, NV)):
        p = Xr[a, :].dot(n)
        lo = ti.min(lo, p)
        hi = ti.max(hi, p)
    return hi - lo


@ti.func
def softening_factor(kappa, kappa_f, kappa0, s0):
    """1 - D [-] of a cell at principal strain kappa past kappa0 (0 at and past kappa_f):
    s0 (kappa_f - kappa) / ((kappa_f - kappa0)(s0 + kappa - kappa0)), which makes the
    stress f_t (kappa_f - kappa) / (kappa_f - kappa0) in a uniaxial test, the effective
    (undamaged) stress being f_t + E' (kappa - kappa0) about the frozen plastic strains."""
    r = 1.0 + 0.0 * kappa
    if kappa <= kappa0:
        r = 1.0 + 0.0 * kappa
    elif kappa < kappa_f:
        r = s0 * (kappa_f - kappa) / ((kappa_f - kappa0) * (s0 + kappa - kappa0))
    else:
        r = 0.0 * kappa
    return r


@ti.func
def closure(el, delta):
    """The compression-only response of a cracked bond: (force c [strain units], energy C
    [strain^2 units]) at elastic strain el, smooth in its stiffness: with x = -el, c = 0 and
    C = 0 for x <= 0, c = -x^2 / (2 delta), C = x^3 / (6 delta) up to x = delta, then c =
    -(x - delta / 2), C = x^2 / 2 - delta x / 2 + delta^2 / 6. A bond of a softening cell
    acts with om el + (1 - om) c (energy om el^2 / 2 + (1 - om) C): tension fades with the
    cell, compression stays, and no kink in the stiffness at el = 0, which the leapfrog
    would turn into energy when cracked cells chatter."""
    x = -el
    c = 0.0 * el
    C = 0.0 * el
    if x > 0.0:
        if x < delta:
            c = -x * x / (2.0 * delta)
            C = x * x * x / (6.0 * delta)
        else:
            c = -(x - 0.5 * delta)
            C = 0.5 * x * x - 0.5 * delta * x + delta * delta / 6.0
    return c, C


@ti.func
def reference_inverse_3d(Xr):
    """[X1 X2 X3]^-1 [1/m] of a tetrahedron (rows 1-3 of the NV x 3 reference positions
    relative to node 0): its row a - 1 is grad N_a, a = 1..3. Computed once per cell and
    step, shared by the Green strain and the plastic strain tensor."""
    return ti.Matrix.cols([Xr[1, :], Xr[2, :], Xr[3, :]]).inverse()


@ti.func
def green_strain_3d(Gi, ur):
    """Green strain (3 x 3) [-] of a tetrahedron from H = [du1 du2 du3] [X1 X2 X3]^-1 (Gi:
    reference_inverse_3d; rows 1-3 of the NV x 3 displacements relative to node 0), zero
    under rigid rotations."""
    Du = ti.Matrix.cols([ur[1, :], ur[2, :], ur[3, :]])
    H = Du @ Gi
    return 0.5 * (H + H.transpose() + H.transpose() @ H)


@ti.func
def rankine_3d(E, c_tr, c_1):
    """c_tr tr(E) + c_1 E1 [-] of a symmetric 3 x 3 strain and the unit eigenvector of E1."""
    E1, n = largest_eigenpair_3(E)
    return c_tr * (E[0, 0] + E[1, 1] + E[2, 2]) + c_1 * E1, n


@ti.func
def rankine_bound_3d(E, c_tr, c_1):
    """An upper bound [-] of rankine_3d's equivalent strain (c_1 >= 0), from
    E1 <= q + 2 p (largest_eigenpair_3's E1 is q + 2 p cos(phi)), with the same q and p
    rounded alike: a cell whose bound is below a threshold is below it, and the eigen
    solve (an acos and a cos) is left out for it."""
    q, p = _mean_and_spread(E)
    return c_tr * (E[0, 0] + E[1, 1] + E[2, 2]) + c_1 * (q + 2.0 * p)


@ti.func
def _mean_and_spread(E):
    """q = tr(E) / 3 and p = sqrt(|E - q I|^2 / 6) of a symmetric 3 x 3 matrix."""
    q = (E[0, 0] + E[1, 1] + E[2, 2]) / 3.0
    p1 = E[0, 1] * E[0, 1] + E[0, 2] * E[0, 2] + E[1, 2] * E[1, 2]
    d0, d1, d2 = E[0, 0] - q, E[1, 1] - q, E[2, 2] - q
    return q, ti.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1) / 6.0)


@ti.func
def largest_eigenpair_3(E):
    """Largest eigenvalue of a symmetric 3 x 3 matrix and a unit eigenvector, in closed form
    (the trigonometric solution of the characteristic cubic; the vector as the longest
    cross product of two rows of E - E1 I). A fraction of ti.sym_eig's code and time; where
    the largest eigenvalue is (nearly) double any vector of its plane is returned."""
    q, p = _mean_and_spread(E)
    d0, d1, d2 = E[0, 0] - q, E[1, 1] - q, E[2, 2] - q
    E1 = q
    one = 1.0 + 0.0 * q
    n = ti.Vector([one, 0.0 * q, 0.0 * q])
    if p > 0.0:
        # det((E - q I) / p) / 2 = cos(3 phi)
        b00, b11, b22 = d0 / p, d1 / p, d2 / p
        b01, b02, b12 = E[0, 1] / p, E[0, 2] / p, E[1, 2] / p
        r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
                   + b02 * (b01 * b12 - b11 * b02))
        r = ti.min(ti.max(r, -one), one)
        E1 = q + 2.0 * p * ti.cos(ti.acos(r) / 3.0)
        r0 = ti.Vector([E[0, 0] - E1, E[0, 1], E[0, 2]])
        r1 = ti.Vector([E[0, 1], E[1, 1] - E1, E[1, 2]])
        r2 = ti.Vector([E[0, 2], E[1, 2], E[2, 2] - E1])
        v = r0.cross(r1)
        w = r0.cross(r2)
        if w.norm_sqr() > v.norm_sqr():
            v = w
        w = r1.cross(r2)
        if w.norm_sqr() > v.norm_sqr():
            v = w
        nn = v.norm_sqr()
        if nn > 0.0:
            n = v / ti.sqrt(nn)
        else:  # a double largest eigenvalue: any vector normal to the single one
            v = r0
            if r1.norm_sqr() > v.norm_sqr():
                v = r1
            if r2.norm_sqr() > v.norm_sqr():
                v = r2
            # the single eigenvector is along the largest row; take a normal to it
            a = ti.Vector([0.0 * q, 0.0 * q, one])
            if ti.abs(v[2]) > ti.abs(v[0]):
                a = ti.Vector([one, 0.0 * q, 0.0 * q])
            u = v.cross(a)
            if u.norm_sqr() > 0.0:
                n = u / u.norm()
    return E1, n
