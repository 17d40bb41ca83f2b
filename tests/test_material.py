"""Material validation and the per-cell calibration of PHYSICS.md."""
import math
import time

import numpy as np
import pytest

from meshes import grid
from ti_swdvib import Effects, InputError, Material
from ti_swdvib.material import calibrate
from ti_swdvib.simulation import Simulation


def test_calibration_formulas_on_one_cell():
    mat = Material(E=40e9, nu=0.2, rho=2400, thickness=0.01, eps_y=1e-3, eps_b=2e-3, alpha=0.2,
                   G_F=45.0)
    pts = 0.5 * np.array([[0.0, 0.0], [1e-3, 0.0], [0.2e-3, 0.8e-3]])
    cal = calibrate(mat, pts, np.array([[0, 1, 2]]))
    V = 0.25 * 0.5 * 1e-3 * 0.8e-3
    l0 = 0.5 * np.array([1e-3, math.hypot(0.8e-3, 0.8e-3), math.hypot(0.2e-3, 0.8e-3)])
    K2 = 40e9 / (2 * (1 - 0.2))
    assert np.allclose(cal.l0[0], l0, rtol=1e-14)
    assert np.allclose(cal.k[0], 4 * K2 * V * 0.01 / (3 * l0 ** 2), rtol=1e-14)
    mu3 = 40e9 / (2 * 1.2) - K2 / 2
    assert cal.lam[0] == pytest.approx(2 * mu3 * V * 0.01 / (np.sin(cal.theta0[0]) ** 2).sum(), rel=1e-14)
    assert cal.theta0[0].sum() == pytest.approx(math.pi, rel=1e-14)
    assert cal.node_mass.sum() == pytest.approx(2400 * V * 0.01, rel=1e-14)
    f_b = cal.k[0] * l0 * (1e-3 + 0.2 * 1e-3)
    eps_f = 0.8 * 1e-3 + 0.33 * 2 * 45.0 * math.sqrt(V) * 0.01 / (f_b * l0)
    assert np.all(eps_f > 2e-3)
    assert np.allclose(cal.eps_f[0], eps_f, rtol=1e-14)


def test_poisson_limits_and_zero_corner_stiffness():
    assert Material(E=1e9, nu=1 / 3).mu3 == 0.0
    assert Material(E=1e9, nu=0.25, plane="strain").mu3 == 0.0
    assert Material(E=1e9, nu=0.0).mu3 > 0
    with pytest.raises(InputError, match=r"^nu: must be in \(-1, 0.3333\]"):
        Material(E=1e9, nu=0.34)
    with pytest.raises(InputError, match=r"^nu: must be in \(-1, 0.25\]"):
        Material(E=1e9, nu=0.3, plane="strain")
    for bad in ("1e9", None, float("nan")):
        with pytest.raises(InputError, match="^E:"):
            Material(E=bad)


def test_effects_parse_and_compile_out():
    assert Effects.of("angles+fracture") == Effects(angles=True, plasticity=False, fracture=True)
    assert Effects.of(()).names == ()
    mesh = grid(4, 4, 0.01, 0.01)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3)
    bonds = Simulation(mesh, mat, effects=())
    # an effect that is not simulated has no fields, so no compiled pass can read them
    assert not hasattr(bonds.model, "theta0") and not hasattr(bonds.model, "eps_f")
    full = Simulation(mesh, mat, effects=("angles", "plasticity", "fracture"))
    assert hasattr(full.model, "theta0") and hasattr(full.model, "eps_f")


def _rate(sim, n=40):
    sim.step(5)
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        sim.step(n)
        best = min(best, time.perf_counter() - t)
    return sim.n_cells * n / best


def test_disabled_effects_cost_nothing():
    """Bonds only must step clearly faster than the full set (the corner atan2s dominate)."""
    from ti_swdvib.geometry import rectangle
    mesh = rectangle(0.05, 0.1, 1e-3)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3, G_F=100.0)
    full = _rate(Simulation(mesh, mat, effects=("angles", "plasticity", "fracture")))
    bonds = _rate(Simulation(mesh, mat, effects=()))
    print(f"cells {mesh.n_cells}: full {full:.3g}, bonds only {bonds:.3g} cell-steps/s")
    assert bonds > 1.3 * full
