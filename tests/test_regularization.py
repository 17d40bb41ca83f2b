"""Regularization "cell" (one softening onset per cell, crack band per cell) against theory
and the numpy reference, and the paper's bond-level Eq. (7) one parameter away."""
import math

import numpy as np
import pytest

from ti_swdvib import InputError, Material, load_scene, reference as ref
from ti_swdvib.material import calibrate, uniaxial_peak, uniaxial_response, uniaxial_strength
from ti_swdvib.simulation import Simulation
from ti_swdvib.state import onset_applied

ROCK = dict(E=5.17e9, nu=0.2, rho=2700.0, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2, G_F=20.0)


@pytest.mark.parametrize("plane", ["stress", "strain"])
def test_orientation_average_is_the_calibrated_elastic_lattice(plane):
    """Below eps_y the homogeneous response is the input E and nu of the plane condition."""
    m = Material(E=5e9, nu=0.2, plane=plane, eps_y=1.0, eps_b=2.0)
    sig, lat = uniaxial_response(m, [1e-4, 3e-4])
    assert np.allclose(sig / np.array([1e-4, 3e-4]), m.E_plane, rtol=1e-12)
    assert np.allclose(-lat / np.array([1e-4, 3e-4]), m.nu_plane, rtol=1e-9)


def test_strength_and_f_t_scaling():
    m = Material(**ROCK)
    # elastic to eps_y, then the yielding bonds soften the response: below E eps_b
    assert 0.7 * m.E * m.eps_b < m.strength < m.E * m.eps_b
    assert m.strength == pytest.approx(3.6008e6, rel=1e-4)
    g = Material(**ROCK, f_t=3.0e6)
    assert g.strength == pytest.approx(3.0e6, rel=1e-12)
    assert g.eps_b / g.eps_y == pytest.approx(m.eps_b / m.eps_y, rel=1e-12)
    assert g.replace(nu=0.2).eps_b == g.eps_b  # the scaling is idempotent
    with pytest.raises(InputError, match="^f_t: needs regularization 'cell'"):
        Material(**ROCK, f_t=3e6, regularization="paper")
    with pytest.raises(InputError, match="^regularization: must be one of cell, paper"):
        Material(**ROCK, regularization="bond")
    with pytest.raises(InputError, match="^f_t: must be > 0"):
        Material(**ROCK, f_t=-1.0)


def test_calibration_constants_and_crack_band_limit():
    m = Material(**ROCK)
    pts = np.array([[0.0, 0.0], [1e-3, 0.0], [0.5e-3, 0.9e-3]])
    cal = calibrate(m, pts, np.array([[0, 1, 2]]))
    assert cal.cell_softening and math.isinf(cal.eps_b) and np.isinf(cal.eps_f).all()
    assert cal.f_t == pytest.approx(m.strength, rel=1e-12)
    # cell flow (the default): yield at eps_y, linear hardening to f_t at the bond law's
    # peak strain, softening from the total equivalent strain there
    f_t, eps_pk = uniaxial_peak(m)
    s0 = f_t / m.E
    assert cal.cell_flow and cal.eps_y == m.eps_y
    assert cal.h_p == pytest.approx((s0 - m.eps_y) / (eps_pk - s0), rel=1e-12)
    assert cal.kappa0 == pytest.approx(cal.c_tr * (eps_pk - m.nu * s0) + cal.c_1 * eps_pk,
                                       rel=1e-12)
    bond = calibrate(m.replace(plastic_flow="bond"), pts, np.array([[0, 1, 2]]))
    assert not bond.cell_flow and bond.kappa0 == m.eps_b
    assert cal.s0 == pytest.approx(m.strength / m.E, rel=1e-12)
    assert cal.band == pytest.approx(2 * 20.0 / m.strength, rel=1e-12)
    # the width limit 2 G_F E / f_t^2 (a cell wider than that would snap back)
    assert m.max_cell_size() == pytest.approx(cal.band / cal.s0, rel=1e-12)
    assert m.max_cell_size() == pytest.approx(15.95e-3, rel=1e-3)
    big = pts * 20.0
    with pytest.warns(UserWarning, match="crack-band limit"):
        assert len(calibrate(m, big, np.array([[0, 1, 2]])).snapback_cells) == 1
    # Case I: the cell fails at the peak; without plasticity the strength is elastic
    case1 = calibrate(m.replace(G_F=None), pts, np.array([[0, 1, 2]]))
    assert case1.band == 0.0
    elastic = calibrate(m, pts, np.array([[0, 1, 2]]), plasticity=False)
    assert elastic.f_t == pytest.approx(m.E * m.eps_b, rel=1e-9)
    # the paper's law keeps eps_f per bond (Eq. 7)
    paper = calibrate(m.replace(regularization="paper"), pts, np.array([[0, 1, 2]]))
    assert not paper.cell_softening and np.all(paper.eps_f > m.eps_b)


def _uniaxial_path(sim, strains, nu):
    """Affine uniaxial (x) strains with lateral contraction nu, one update pass each:
    rows (force on node 1 in x, released, stored, plastic, work done on the cell) [N, J];
    stored and plastic energy are taken at the last strain only (NaN before: the energy
    pass each step cost half the test's time)."""
    X = sim.points
    out = []
    work, u_prev, f_prev = 0.0, np.zeros_like(X), np.zeros_like(X)
    for i, e in enumerate(strains):
        u = np.stack([e * X[:, 0], -nu * e * X[:, 1]], 1)
        sim.set_displacements(u)
        f = sim.internal_forces()
        work -= 0.5 * ((f + f_prev) * (u - u_prev)).sum()  # trapezoid, -f is the load
        u_prev, f_prev = u, f
        stored = plastic = math.nan
        if i == len(strains) - 1:
            en = sim.energies()
            stored, plastic = en["stored"], en["plastic"]
        out.append((f[1, 0], float(sim.state.released.to_numpy().sum()), stored, plastic,
                    work))
    return np.array(out)


def test_one_cell_softens_once_dissipates_its_energy_and_matches_the_reference():
    """A single cell pulled homogeneously through its peak to failure: onset at kappa0,
    forces scaled by 1 - D, failure for good; all the work done on it ends as plastic and
    fracture dissipation; the Taichi cell and the numpy reference agree at every step."""
    m = Material(**ROCK)
    s = 1e-3
    pts = np.array([[0.0, 0.0], [s, 0.0], [0.4 * s, 0.85 * s]])
    cells = np.array([[0, 1, 2]])
    mesh = type("OneCell", (), {"points": pts, "cells": cells})()
    sim = Simulation(mesh, m, effects=("angles", "plasticity", "fracture"))
    cal = sim.cal
    strains = np.linspace(0.0, 16 * m.eps_b, 3201)
    got = _uniaxial_path(sim, strains, 0.2)
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, True, False)
    eps_p = np.zeros((1, 3))
    alive = np.array([ref.ALL_ALIVE])
    soft = {"kappa": np.zeros(1), "kappa_f": np.zeros(1), "w0": np.zeros(1),
            "kappa0": cal.kappa0, "s0": cal.s0, "band": cal.band, "c_tr": cal.c_tr,
            "c_1": cal.c_1, "cell_flow": cal.cell_flow, "h_p": cal.h_p,
            "gamma_p": np.zeros(1), "w_plastic": np.zeros(1),
            # the A^-1 the pass applies (Model.onset's f32 copy; one cell: ~I)
            "onset": onset_applied(pts, cells, cal.onset)}
    assert cal.cell_flow and sim.cell_flow  # the default: the cell yields as a whole
    released = 0.0
    for i, e in enumerate(strains):
        x = (pts + np.stack([e * pts[:, 0], -0.2 * e * pts[:, 1]], 1))[None]
        f, eps_p, alive, rel, st = ref.softening_cell_forces(
            pts[None], x, cal.l0, cal.k, eps_p, alive, cal.theta0, cal.lam, law,
            soft, True, cal.eps_theta, True, x_prev=x)
        soft.update(st)
        released += rel[0]
        assert f[0, 1, 0] == pytest.approx(got[i, 0], rel=1e-9, abs=1e-9 * abs(got[:, 0]).max())
        assert released == pytest.approx(got[i, 1], rel=1e-9, abs=1e-15)
    assert alive[0] == 0 and sim.state.alive.to_numpy()[0] == 0  # failed for good
    # onset and force peak where the largest principal strain (the x strain) reaches kappa0
    step = strains[1]
    assert abs(strains[np.argmax(got[:, 1] > 0)] - cal.kappa0) <= step
    # node 1 is pulled (-x force); its force peaks just past the onset (the cell's own
    # stiffness along x is not E, which the softening law assumes) and then falls
    pull = -got[:, 0]
    i_peak = int(np.argmax(pull))
    assert cal.kappa0 <= strains[i_peak] < 1.25 * cal.kappa0  # measured 1.175 (isotropic fit)
    kf = sim.state.kappa_f.to_numpy()[0]
    mid = int(np.searchsorted(strains, 0.5 * (cal.kappa0 + kf)))
    assert 0.4 * pull[i_peak] < pull[mid] < 0.7 * pull[i_peak]
    assert got[-1, 0] == 0.0 and got[-1, 2] == 0.0
    # all the work ends as dissipation (trapezoid of the path: O(step^2))
    assert got[-1, 1] > 0 and got[-1, 3] > 0
    assert got[-1, 1] + got[-1, 3] == pytest.approx(got[-1, 4], rel=2e-3)
    # the softening fixed kappa_f from the cell's width across x (its extent along x)
    w = pts[:, 0].max() - pts[:, 0].min()
    assert sim.state.kappa_f.to_numpy()[0] == pytest.approx(cal.kappa0 - cal.s0 + cal.band / w,
                                                            rel=1e-9)


def test_cell_softening_energy_balance_and_bulk_strength_pins():
    """uniaxial_tension with the rock material at three mesh sizes: the peak (bulk
    strength) within 2 % of f_t and pinned as measured, every run's energy balance below
    0.7 %, and the cells' own strain (onset "local") one parameter away."""
    f_t = Material(**ROCK).strength
    peaks = {}
    for onset, sizes in (("corrected", (4e-3, 3e-3, 2e-3)), ("local", (4e-3,))):
        for h in sizes:
            run = load_scene("uniaxial_tension", h=h, strain_max=1.2e-3, quiet=True,
                             onset=onset, **ROCK)
            run.run(progress=False)
            s = run.summary()
            peaks[onset, h] = s["peak_stress"]
            # measured 4.8e-3 at h 4 mm, in the first loading steps
            assert s["energy_balance_error"] < 7e-3
            assert run.sim.cell_softening
            assert (run.sim.cal.onset is not None) == (onset == "corrected")
    # measured (fast-math f64, so relative 1e-5, not the last bits). Corrected (the
    # default): 0.990, 0.996 and 0.996 f_t. Local: 0.970, 0.972 and 0.984 f_t (3.492578,
    # 3.500458, 3.544306 MPa; the first is pinned), the cells
    # the isotropic fit cannot make isotropic, and their neighbours, strain up to 5-11 %
    # more than the mean and start to soften first (docs/physics.md; Cauchy-Born and bond
    # flow: 0.83 and 0.86 f_t)
    assert peaks["corrected", 4e-3] == pytest.approx(3.563339e6, rel=1e-5)
    assert peaks["corrected", 3e-3] == pytest.approx(3.585815e6, rel=1e-5)
    assert peaks["corrected", 2e-3] == pytest.approx(3.587521e6, rel=1e-5)
    assert all(0.98 * f_t < peaks["corrected", h] < f_t for h in (4e-3, 3e-3, 2e-3))
    assert peaks["local", 4e-3] == pytest.approx(3.492578e6, rel=1e-5)


@pytest.mark.parametrize("reg, peak", [("cell", 1.710376e6), ("paper", 2.575924e6)])
def test_rock_tension_peak_pinned_for_both_regularizations(reg, peak):
    """The test mesh of rock_tension (dip 90), pinned as measured for both regularizations.
    With the history sampling of the engine before the cell regularization existed, the
    paper's law gave that engine's figure, 2.5762 MPa (now 2.575924 MPa: the scene samples
    its shorter run to failure more finely). Fast-math makes the last bits depend on the
    CPU, so the pin is relative 1e-5 (a physics change moves it by far more)."""
    run = load_scene("rock_tension", h=4e-3, h_tip=1e-3, refine_radius=2e-3, strain_rate=0.2,
                     regularization=reg, quiet=True)
    run.run(progress=False)
    s = run.summary()
    assert s["peak_stress"] == pytest.approx(peak, rel=1e-5)
    assert s["energy_balance_error"] < 2e-3
