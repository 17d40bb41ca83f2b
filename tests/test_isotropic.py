"""Calibration "isotropic": per-bond and per-corner stiffnesses fitted per cell
(ti_swdvib.isotropic), checked against the stiffness of the numpy reference and against
linear elasticity of the lattice."""
import numpy as np
import pytest

from ti_swdvib import reference as ref
from ti_swdvib.geometry import rectangle
from ti_swdvib.isotropic import (BOND_FLOOR, calibrated, isotropic_stiffness,
                                 strain_directions)
from ti_swdvib.material import Material, calibrate, onset_coefficients

MAT = Material(E=5.17e9, nu=0.2, eps_y=0.00051, eps_b=0.000867, G_F=20.0)
S2 = np.sqrt(2.0)


def _cst_B(x):
    """(m, 3, 6) Mandel strain of each constant-strain triangle from its nodal displacements
    (node-major: u0x, u0y, u1x, ...)."""
    x0, x1, x2 = x[:, 0], x[:, 1], x[:, 2]
    det = (x1[:, 0] - x0[:, 0]) * (x2[:, 1] - x0[:, 1]) - (x2[:, 0] - x0[:, 0]) * (x1[:, 1] - x0[:, 1])
    b = np.stack([x1[:, 1] - x2[:, 1], x2[:, 1] - x0[:, 1], x0[:, 1] - x1[:, 1]], 1) / det[:, None]
    c = np.stack([x2[:, 0] - x1[:, 0], x0[:, 0] - x2[:, 0], x1[:, 0] - x0[:, 0]], 1) / det[:, None]
    B = np.zeros((len(x), 3, 6))
    B[:, 0, 0::2], B[:, 1, 1::2] = b, c
    B[:, 2, 0::2], B[:, 2, 1::2] = c / S2, b / S2
    return B


def _cell_stiffness(x, cal):
    """(m, 3, 3) Mandel stiffness [Pa] of each cell at rest, from the reference's Hessian of
    the cell energy: K_cell = A t B^T C B, so C = (B B^T)^-1 B K B^T (B B^T)^-1 / (A t)."""
    K = ref.rest_stiffness(x, cal.k, cal.lam)
    B = _cst_B(x)
    P = np.linalg.inv(B @ B.transpose(0, 2, 1)) @ B
    return P @ K @ P.transpose(0, 2, 1) / (cal.area * MAT.thickness)[:, None, None]


def test_equilateral_cell_is_the_cauchy_born_one():
    """An equilateral triangle is isotropic with equal bonds and corners: the fit finds
    exactly the Cauchy-Born k and lambda (docs/physics.md, section 2)."""
    X = np.array([[0.0, 0.0], [1e-3, 0.0], [0.5e-3, 0.5e-3 * np.sqrt(3)]])
    cells = np.array([[0, 1, 2]])
    iso = calibrate(MAT, X, cells)
    cb = calibrate(MAT.replace(calibration="cauchy-born"), X, cells)
    assert iso.lam.shape == (1, 3) and cb.lam.shape == (1,)
    np.testing.assert_allclose(iso.k, cb.k, rtol=1e-12)
    np.testing.assert_allclose(iso.lam[0], cb.lam[0], rtol=1e-12)


def test_fitted_cells_are_isotropic_where_they_can_be_and_the_nearest_elsewhere():
    """On a gmsh mesh: the fitted stiffnesses are >= 0; the cells the fit calls exact have
    exactly the isotropic stiffness (through the reference's Hessian, not the fit's own
    algebra); the others satisfy the optimality (KKT) conditions of the non-negative least
    squares fit, and each is closer to isotropy than its Cauchy-Born calibration."""
    mesh = rectangle(0.05, 0.1, 4e-3)
    X, cells = mesh.points[:, :2], mesh.cells
    x = X[cells]
    iso = calibrate(MAT, X, cells)
    cb = calibrate(MAT.replace(calibration="cauchy-born"), X, cells)
    assert np.all(iso.k >= BOND_FLOOR * cb.k * (1 - 1e-12)) and np.all(iso.lam >= 0)
    w, err, (Ks, mus) = calibrated(x, cb.area, MAT.K2, MAT.mu)
    exact = err < 1e-10
    # the fit's target: raised a little above (K2, mu) so the mean over cells is (K2, mu)
    assert Ks / MAT.K2 - 1 == pytest.approx(0.0086, abs=0.002)
    assert mus / MAT.mu - 1 == pytest.approx(-0.0081, abs=0.002)
    C = isotropic_stiffness(Ks, mus)
    Ci, Cc = _cell_stiffness(x, iso), _cell_stiffness(x, cb)
    dist_i = np.linalg.norm(Ci - C, axis=(1, 2)) / np.linalg.norm(C)
    dist_c = np.linalg.norm(Cc - C, axis=(1, 2)) / np.linalg.norm(C)
    # measured: 75 % of this mesh's cells are exactly isotropic, the worst fit 16 % off
    assert 0.7 < exact.mean() < 0.8
    assert dist_i[exact].max() < 1e-10
    assert np.all(dist_i[~exact] <= dist_c[~exact] + 1e-12)
    np.testing.assert_allclose(dist_i, err, atol=1e-10)  # the fit's error is the real one
    # KKT of min |M w - c| s.t. w >= floor (bonds BOND_FLOOR of Cauchy-Born, corners 0), in
    # the fit's own (Frobenius) metric: the gradient is >= 0 on the floor and 0 above it
    V = strain_directions(x[~exact])
    Cw = np.einsum("mq,mqa,mqb->mab", w[~exact], V, V)
    grad = np.einsum("mab,mqa,mqb->mq", Cw - C, V, V)
    scale = np.linalg.norm(C) * np.abs(V).max() ** 2
    floor = np.r_[np.full(3, BOND_FLOOR * 4.0 * Ks / 3.0), np.zeros(3)]
    assert np.all(w >= floor * (1 - 1e-12))
    active = np.isclose(w[~exact], floor, rtol=1e-12, atol=0.0)
    assert active.any(1).all()
    assert np.all(grad[active] > -1e-9 * scale)
    assert np.all(np.abs(grad[~active]) < 1e-9 * scale)


def _uniaxial_cell_strains(mesh, cal):
    """Equivalent strain of each cell over the mean axial strain, for the linear lattice in
    uniaxial tension (bottom held in y, one corner in x, top moved in y, sides free)."""
    X, cells = mesh.points[:, :2], mesh.cells
    x = X[cells]
    n = len(X)
    K = ref.rest_stiffness(x, cal.k, cal.lam)
    dof = np.stack([2 * cells, 2 * cells + 1], -1).reshape(len(cells), 6)
    Kg = np.zeros((2 * n, 2 * n))
    for c in range(len(cells)):
        Kg[np.ix_(dof[c], dof[c])] += K[c]
    y = X[:, 1]
    bottom, top = np.nonzero(y <= y.min() + 1e-9)[0], np.nonzero(y >= y.max() - 1e-9)[0]
    e0, H = 1e-4, y.max() - y.min()
    fixed = {2 * i + 1: 0.0 for i in bottom}
    fixed[2 * bottom[np.argmin(X[bottom, 0])]] = 0.0
    fixed.update({2 * i + 1: e0 * H for i in top})
    fd = np.array(sorted(fixed))
    fv = np.array([fixed[d] for d in fd])
    free = np.setdiff1d(np.arange(2 * n), fd)
    u = np.zeros(2 * n)
    u[fd] = fv
    u[free] = np.linalg.solve(Kg[np.ix_(free, free)], -Kg[np.ix_(free, fd)] @ fv)
    e = np.einsum("mij,mj->mi", _cst_B(x), u[dof])
    E = np.stack([np.stack([e[:, 0], e[:, 2] / S2], -1), np.stack([e[:, 2] / S2, e[:, 1]], -1)], 1)
    c_tr, c_1 = onset_coefficients(MAT)
    kap = c_tr * (e[:, 0] + e[:, 1]) + c_1 * np.linalg.eigvalsh(E)[:, -1]
    return kap / e0


def test_cells_strain_alike_under_a_uniform_load():
    """The linear lattice of a 50 x 100 mm plate (h 4 mm) in uniaxial tension: with the
    Cauchy-Born calibration single cells reach 1.17 x the mean equivalent strain (3.1 %
    scatter), which is why the first cells soften early; fitted, 1.05 (0.7 %)."""
    mesh = rectangle(0.05, 0.1, 4e-3)
    X, cells = mesh.points[:, :2], mesh.cells
    r_cb = _uniaxial_cell_strains(mesh, calibrate(MAT.replace(calibration="cauchy-born"), X, cells))
    r_iso = _uniaxial_cell_strains(mesh, calibrate(MAT, X, cells))
    # measured: Cauchy-Born max 1.170, std 0.031; isotropic max 1.048, std 0.0068
    assert r_cb.max() == pytest.approx(1.170, abs=0.01) and r_cb.std() > 0.025
    assert r_iso.max() < 1.06 and r_iso.std() < 0.009
    assert r_iso.mean() == pytest.approx(1.0, abs=0.005)


def test_calibration_choice_is_checked():
    with pytest.raises(Exception, match="calibration"):
        Material(E=1e9, calibration="exact")
    assert Material(E=1e9).stiffness_fit == "isotropic"
    assert Material(E=1e9, regularization="paper").stiffness_fit == "cauchy-born"
    assert Material(E=1e9, regularization="paper", calibration="isotropic").stiffness_fit == "isotropic"


def test_fit_is_made_once_per_geometry_and_scaled_with_the_moduli():
    """The fit is homogeneous of degree one in (K2, mu): it is made once per mesh and nu
    (ti_swdvib.isotropic.calibrated) and scaled, so the same bits whichever material asked
    first, and what a caller gets is its own copy."""
    import ti_swdvib.isotropic as iso

    mesh = rectangle(0.02, 0.03, 3e-3)
    X, cells = mesh.points[:, :2], mesh.cells
    x = X[cells]
    area = calibrate(MAT, X, cells).area
    iso._fits.clear()
    soft = MAT.replace(E=1.0)
    w1, e1, (K1, m1) = calibrated(x, area, soft.K2, soft.mu)
    w2, e2, (K2_, m2) = calibrated(x, area, MAT.K2, MAT.mu)
    assert len(iso._fits) == 1  # one fit for both (same nu)
    np.testing.assert_allclose(w2, w1 / soft.K2 * MAT.K2, rtol=1e-14)
    assert K2_ / MAT.K2 == pytest.approx(K1 / soft.K2, rel=1e-14)
    iso._fits.clear()  # the other order: the same bits
    w3, _, _ = calibrated(x, area, MAT.K2, MAT.mu)
    np.testing.assert_array_equal(w3, w2)
    w3[:] = -1.0
    e2[:] = -1.0
    w4, e4, _ = calibrated(x, area, MAT.K2, MAT.mu)
    np.testing.assert_array_equal(w4, w3 * 0 + w2)  # the cache did not see the caller's edits
    assert (e4 >= 0).all()
    # the fit made without the cache: the same bits at the ratio rounded to 14 digits,
    # and the unrounded ratio moves it by round-off only
    w5, _, _ = iso._calibrated_unit(x, area, float(f"{MAT.mu / MAT.K2:.14g}"))
    np.testing.assert_array_equal(w4, w5 * MAT.K2)
    w6, _, _ = iso._calibrated_unit(x, area, MAT.mu / MAT.K2)
    np.testing.assert_allclose(w4, w6 * MAT.K2, rtol=1e-11)
    # another nu is another fit
    other = MAT.replace(nu=0.1)
    calibrated(x, area, other.K2, other.mu)
    assert len(iso._fits) == 2


def _nonnegative_by_search(M, c):
    """The non-negative least squares of ``isotropic._nonnegative`` the plain way: every
    active set in order, the first of the smallest feasible residuals kept."""
    import itertools

    best = np.zeros((len(M), 6))
    best_r = np.linalg.norm(c, axis=1)
    for r_ in range(1, 7):
        for s in map(np.array, itertools.combinations(range(6), r_)):
            Ms = M[:, :, s]
            ws = np.linalg.solve(np.einsum("mrq,mrp->mqp", Ms, Ms),
                                 np.einsum("mrq,mr->mq", Ms, c)[..., None])[..., 0]
            r = np.linalg.norm(np.einsum("mrq,mq->mr", Ms, ws) - c, axis=1)
            ok = (ws >= 0.0).all(1) & (r < best_r * (1.0 - 1e-12))
            best[ok] = 0.0
            best[np.ix_(ok, s)] = ws[ok]
            best_r[ok] = r[ok]
    return best


def test_nonnegative_fit_is_the_optimum_whatever_the_first_guess():
    """The fit's non-negative least squares tries a guessed active set first (the positive
    entries of the unconstrained solution, or the set of the previous fit) and searches
    only the rows where the guess fails the optimality conditions: the same bits as the
    search over all sets, and the optimum (w >= 0, gradient >= 0 where w = 0, zero where
    w > 0)."""
    import ti_swdvib.isotropic as iso

    from ti_swdvib.geometry import slit_specimen

    mesh = slit_specimen(0.02, 0.04, 0.008, 45.0, 2e-3, h_tip=1e-3)  # unstructured
    x = mesh.points[:, :2][mesh.cells]
    M = iso._system(strain_directions(x))
    C = isotropic_stiffness(1.0, 0.6)  # nu' = 0.25: most cells cannot be isotropic
    c = np.array([C[a, b] for a, b in iso._ENTRIES]) * iso._WEIGHT
    w_free = np.linalg.solve(M, np.broadcast_to(c, M.shape[:2])[..., None])[..., 0]
    bad = np.nonzero((w_free < 0).any(1))[0]
    assert len(bad) > 50
    Mb, cb = M[bad], np.broadcast_to(c, (len(bad), 6)).copy()
    w, sets = iso._nonnegative(Mb, cb)
    np.testing.assert_array_equal(w, _nonnegative_by_search(Mb, cb))
    assert (sets >= 0).all() and (w >= 0).all()
    g = np.einsum("mrq,mr->mq", Mb, np.einsum("mrq,mq->mr", Mb, w) - cb)
    scale = np.abs(cb).max()
    assert (g[w == 0] >= -1e-12 * scale).all()
    assert np.abs(g[w > 0]).max() < 1e-10 * scale
    # a wrong guess for every row: all searched again, the same bits
    wrong = (sets + 1) % len(iso._SUBSETS)
    w2, sets2 = iso._nonnegative(Mb, cb, wrong)
    np.testing.assert_array_equal(w2, w)
    np.testing.assert_array_equal(sets2, sets)
    # the right guess: nothing searched, the same bits
    w3, _ = iso._nonnegative(Mb, cb, sets)
    np.testing.assert_array_equal(w3, w)
