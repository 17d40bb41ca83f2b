"""Material validation and the per-cell calibration of docs/physics.md."""
import math

import numpy as np
import pytest

from meshes import grid
from ti_swdvib import Effects, InputError, Material, Velocity
from ti_swdvib.material import calibrate
from ti_swdvib.simulation import Simulation


def test_calibration_formulas_on_one_cell():
    mat = Material(E=40e9, nu=0.2, rho=2400, thickness=0.01, eps_y=1e-3, eps_b=2e-3, alpha=0.2,
                   G_F=45.0, regularization="paper")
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


@pytest.fixture(params=["fast", pytest.param("exact", marks=pytest.mark.own_runtime("exact"))])
def math_mode(request):
    """The default fast-math runtime, then one without it (back to the default after)."""
    from ti_swdvib import runtime
    old = runtime.options()["fast_math"]
    if request.param == "exact":
        runtime.configure(fast_math=False)
    yield request.param
    runtime.configure(fast_math=old)


def test_bonds_only_allocates_no_effect_field_and_steps_as_the_inert_full_set(math_mode):
    """What compiling every effect out guarantees (how much faster it steps is measured by
    ``ti-swdvib bench speed``, not here): none of their fields exists, and a pull steps as
    the full set with every effect made inert (lambda = 0 at nu = 1/3, eps_y = eps_b = inf):
    bit for bit without fast-math; with it (the default) to round-off, as LLVM may contract
    the two programs differently."""
    mesh = grid(8, 16, 0.01, 0.02, jitter=0.2, seed=3)
    inert = Material(E=30e9, nu=1 / 3, eps_y=math.inf, eps_b=math.inf, calibration="cauchy-born")
    sims = {}
    for name, eff in (("bonds", ()), ("full", ("angles", "plasticity", "fracture"))):
        sim = Simulation(mesh, inert, effects=eff)
        X = mesh.points
        sim.fix(X[:, 1] == 0, "y")
        sim.fix(np.argmin(X[:, 0] + X[:, 1]), "x")
        sim.prescribe(X[:, 1] == X[:, 1].max(), Velocity(2.0), components="y")
        sim.step(2000)
        sims[name] = sim
    bonds, full = sims["bonds"], sims["full"]
    for f in ("eps_f", "theta0", "lam"):
        assert not hasattr(bonds.model, f) and hasattr(full.model, f), f
    assert np.all(full.cal.lam == 0.0)  # Cauchy-Born at nu = 1/3: the corners carry nothing
    a, b = bonds.displacements, full.displacements
    assert np.abs(a).max() > 1e-6  # it moved (2000 steps at 2 m/s)
    if math_mode == "exact":
        assert np.array_equal(a, b) and np.array_equal(bonds.velocities, full.velocities)
        assert bonds.energies() == full.energies()
    else:
        assert np.abs(a - b).max() <= 1e-12 * np.abs(b).max()
    assert full.broken_bonds() == 0 and not full.bond_states()["eps_p"].any()
