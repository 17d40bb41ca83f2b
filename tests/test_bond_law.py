"""The two-body bond law in the Taichi kernels, driven through a whole strain history."""
import math

import numpy as np
import pytest
import taichi as ti

from ti_swdvib import Material, reference as ref, runtime
from ti_swdvib.material import calibrate
from ti_swdvib.physics.bond import bond_dissipation, bond_update

EPS_Y, EPS_B, ALPHA = 1e-3, 3e-3, 0.2


def drive(path, eps_f, plasticity=True, fracture=True, eps_y=EPS_Y, eps_b=EPS_B, alpha=ALPHA):
    """Run the Taichi bond law through a strain path: g, eps_p, alive, (plastic, fracture)."""
    runtime.ensure("cpu", "f64")
    n = len(path)
    eps = ti.field(ti.f64, n)
    out = ti.Vector.field(5, ti.f64, n)
    eps.from_numpy(np.asarray(path, float))

    @ti.kernel
    def run():
        ti.loop_config(serialize=True)
        ep = 0.0
        al = True
        for s in range(n):
            g, ep1, al1 = bond_update(eps[s], ep, al, eps_f, eps_y, eps_b, alpha,
                                      plasticity, fracture, True)
            ep = ep1
            al = al1
            p, fr = bond_dissipation(ep, al, eps_f, eps_y, eps_b, alpha, fracture)
            out[s] = ti.Vector([g, ep, ti.cast(al, ti.f64), p, fr])

    run()
    o = out.to_numpy()
    return o[:, 0], o[:, 1], o[:, 2] > 0.5, o[:, 3], o[:, 4]


def segments(*points, n=2000):
    """A strain path through the given points, each leg sampled with its end points."""
    legs = [np.linspace(a, b, n) for a, b in zip(points[:-1], points[1:])]
    return np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])


def test_load_unload_reload_soften_break():
    eps_f = 6e-3
    e_hat = EPS_Y + ALPHA * (EPS_B - EPS_Y)
    # load into hardening, unload to zero force, reload, soften, unload, reload, break
    path = segments(0.0, 2e-3, 0.0, 2.5e-3, 4e-3, 2e-3, 7e-3)
    g, ep, alive, _, _ = drive(path, eps_f)
    # the analytic piecewise-linear response, written independently of the code
    exp_g = np.empty_like(path)
    p, broken = 0.0, False
    for i, e in enumerate(path):
        if broken or e >= eps_f:
            broken = True
            exp_g[i] = 0.0
            continue
        env = e if e <= EPS_Y else (EPS_Y + ALPHA * (e - EPS_Y) if e <= EPS_B
                                    else e_hat * (eps_f - e) / (eps_f - EPS_B))
        if e - p > env:
            p = e - env
        exp_g[i] = min(e - p, env)
    assert np.abs(g - exp_g).max() < 1e-15
    # unloading from eps = 2e-3 reaches zero force at eps_p = (1 - alpha)(2e-3 - eps_y)
    i_unload = 2 * 1999
    assert ep[i_unload] == pytest.approx((1 - ALPHA) * (2e-3 - EPS_Y), rel=1e-12)
    assert g[i_unload] < 0  # compression below eps_p, elastic
    assert not alive[-1] and alive[np.searchsorted(path[-1999:], eps_f) - 1999 - 2]
    # compression is elastic with slope 1 about eps_p: no plastic change under compression
    g2, ep2, *_ = drive(segments(0.0, -5e-3, 0.0), eps_f)
    assert np.abs(ep2).max() == 0.0 and np.abs(g2 - segments(0.0, -5e-3, 0.0)).max() < 1e-18


def test_post_peak_dissipation_equals_G_F_share():
    mat = Material(E=42.41e9, nu=0.2, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=45.0,
                   regularization="paper")
    # one small equilateral cell (side 0.5 mm) below the crack-band limit
    s = 5e-4
    pts = np.array([[0, 0], [s, 0], [s / 2, s * math.sqrt(3) / 2]])
    cal = calibrate(mat, pts, np.array([[0, 1, 2]]))
    k, l0, eps_f, V = cal.k[0, 0], cal.l0[0, 0], cal.eps_f[0, 0], cal.area[0]
    assert eps_f > mat.eps_b
    path = segments(0.0, mat.eps_y, mat.eps_b, eps_f, 1.2 * eps_f, n=20001)
    g, ep, alive, plastic, frac = drive(path, eps_f, eps_y=mat.eps_y, eps_b=mat.eps_b,
                                        alpha=mat.alpha)
    force = k * l0 * g
    dl = l0 * np.diff(path)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * dl)])
    i_peak = 2 * 20000
    stored_peak = 0.5 * force[i_peak] ** 2 / k
    after_peak = work[-1] - work[i_peak] + stored_peak
    share = mat.gamma_N * mat.G_F * math.sqrt(V) * mat.thickness
    assert after_peak == pytest.approx(share, rel=1e-9)
    # the bookkeeping of the kernels gives the same split
    assert k * l0 ** 2 * frac[-1] == pytest.approx(share, rel=1e-9)
    assert k * l0 ** 2 * plastic[i_peak] == pytest.approx(work[i_peak] - stored_peak, rel=1e-9)
    assert not alive[-1]


def test_case_I_drops_at_peak_and_cell_size_limit():
    mat = Material(E=5.17e9, nu=0.2, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2, G_F=None,
                   regularization="paper")
    pts = np.array([[0, 0], [1e-3, 0], [0, 1e-3]])
    cal = calibrate(mat, pts, np.array([[0, 1, 2]]))
    assert np.all(cal.eps_f == mat.eps_b)
    g, ep, alive, _, _ = drive(segments(0.0, 8.66e-4, 8.68e-4, n=11), cal.eps_f[0, 0],
                               eps_y=mat.eps_y, eps_b=mat.eps_b)
    assert alive[10] and not alive[-1] and g[-1] == 0.0
    # crack-band limit of docs/physics.md: sqrt(V) <= (gamma/N) 3 G_F / (2 K2 eps_hat^2)
    bend = Material(E=42.41e9, nu=0.2, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=45.0,
                    regularization="paper")
    lim = bend.max_cell_size()
    side = lambda sv: sv * math.sqrt(4 / math.sqrt(3))  # equilateral side of sqrt(area) sv
    assert 0.8e-3 < side(lim) < 1.0e-3  # "cells of side below about 0.9 mm"
    for f, expect_warn in ((0.9, False), (1.1, True)):
        a = side(lim * f)
        tri = np.array([[0, 0], [a, 0], [a / 2, a * math.sqrt(3) / 2]])
        if expect_warn:
            with pytest.warns(UserWarning, match="crack-band limit"):
                c = calibrate(bend, tri, np.array([[0, 1, 2]]))
            assert np.all(c.eps_f == bend.eps_b) and len(c.snapback_cells) == 1
        else:
            c = calibrate(bend, tri, np.array([[0, 1, 2]]))
            assert np.all(c.eps_f > bend.eps_b)


def test_reference_bond_law_matches_kernel():
    path = segments(0.0, 2e-3, -1e-3, 4.5e-3, 1e-3, 8e-3, n=500)
    eps_f = 6e-3
    for plas, frac in ((True, True), (False, True), (True, False), (False, False)):
        ey = EPS_Y if plas else EPS_B
        eb = EPS_B if frac else math.inf
        ef = eps_f if frac else math.inf
        g, ep, alive, pl, fr = drive(path, ef, plas, frac, eps_y=ey, eps_b=eb)
        law = ref.BondLaw(ey, eb, ALPHA, plas, frac)
        p, a = 0.0, True
        for i, e in enumerate(path):
            gr, p, a = ref.bond_update(np.array([e]), np.array([p]), np.array([a]),
                                       np.array([ef]), law)
            p, a = float(p[0]), bool(a[0])
            assert gr[0] == pytest.approx(g[i], rel=1e-12, abs=1e-18)
            assert p == pytest.approx(ep[i], rel=1e-12, abs=1e-18) and a == alive[i]
            rp, rf = ref.bond_dissipation(np.array([p]), np.array([a]), np.array([ef]), law)
            assert rp[0] == pytest.approx(pl[i], rel=1e-12, abs=1e-18)
            assert rf[0] == pytest.approx(fr[i], rel=1e-12, abs=1e-18)
