"""Forces of the Taichi kernels: -grad W, balance, rigid motions, and the numpy reference."""
import math

import numpy as np
import pytest

from meshes import fd_forces, grid, load_softening_case, random_cells, update_pass
from ti_swdvib import Material, reference as ref
from ti_swdvib.simulation import Simulation

ELASTIC = Material(E=30e9, nu=0.2, eps_y=1.0, eps_b=2.0, alpha=0.2)


@pytest.mark.parametrize("mesh_kind", ["random_cells", "grid"])
def test_forces_are_minus_energy_gradient(mesh_kind):
    mesh = random_cells(6, seed=3) if mesh_kind == "random_cells" else grid(3, 3, 0.03, 0.03, 0.3)
    sim = Simulation(mesh, ELASTIC, effects=("angles",))
    rng = np.random.default_rng(1)
    L = 1e-2
    u0 = 0.05 * L * rng.uniform(-1, 1, mesh.points.shape)  # distortions of several per cent
    sim.set_displacements(u0)
    f = sim.internal_forces()
    fd = fd_forces(sim, u0, 1e-6 * L)
    err = np.abs(fd - f).max() / np.abs(f).max()
    assert err < 1e-6, err


def _cell_forces(sim):
    return sim.cell_forces()


def test_cell_forces_balance_and_rigid_motions():
    mesh = random_cells(200, seed=5)
    sim = Simulation(mesh, ELASTIC, effects=("angles",))
    X = mesh.points
    rng = np.random.default_rng(2)
    sim.set_displacements(0.03 * 1e-2 * rng.uniform(-1, 1, X.shape))
    fc = _cell_forces(sim)
    x = (X + sim.displacements)[mesh.cells]
    scale = np.abs(fc).max()
    assert np.abs(fc.sum(axis=1)).max() < 1e-12 * scale
    torque = (x[..., 0] * fc[..., 1] - x[..., 1] * fc[..., 0]).sum(axis=1)
    assert np.abs(torque).max() < 1e-12 * scale * np.abs(x).max()
    # rigid motions carry no force; the reference scale is the force of a 1e-3 strain
    f_strain = ELASTIC.E * 1e-2 * 1e-3
    for deg in (30.0, 90.0, 179.0):
        t = math.radians(deg)
        R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        sim.set_displacements(X @ R.T - X + np.array([0.3, -0.7]))
        assert np.abs(sim.internal_forces()).max() < 1e-9 * f_strain, deg


def _bond_states_case(mesh, seed):
    rng = np.random.default_rng(seed)
    m = mesh.n_cells
    eps_p = rng.choice([0.0, 1e-4, 8e-4, 1.7e-3, 2.5e-3], size=(m, 3))
    alive = np.full(m, ref.ALL_ALIVE, np.int64)
    dead_bond = rng.random((m, 3)) < 0.1
    for e in range(3):
        alive[dead_bond[:, e]] &= ~(1 << e)
    dead_corner = rng.random((m, 3)) < 0.1
    for c in range(3):
        alive[dead_corner[:, c]] &= ~(1 << (3 + c))
    return eps_p, alive


@pytest.mark.parametrize("effects", [("angles", "plasticity", "fracture"), ("plasticity",),
                                     ("angles", "fracture"), ("angles",)])
def test_kernels_equal_numpy_reference(effects):
    mesh = random_cells(1200, seed=11)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=3000.0, eps_theta=0.02,
                   regularization="paper")
    # parallel launches from the start: the set-up's forces come from the pass under
    # test (one compile; a mesh stepping in serial batches would compile that kernel too)
    sim = Simulation(mesh, mat, effects=effects, serial_below=0)
    cal = sim.cal
    eps_p, alive = _bond_states_case(mesh, 4)
    for e in range(3):  # a broken bond keeps eps_p = eps_f
        dead = (alive >> e) & 1 == 0
        eps_p[dead, e] = np.where(np.isfinite(cal.eps_f[dead, e]), cal.eps_f[dead, e], 0.0)
    if not ("plasticity" in effects or "fracture" in effects):
        eps_p[:] = 0.0
    rng = np.random.default_rng(7)
    u = 6e-3 * 1e-2 * rng.normal(size=mesh.points.shape)  # strains across all branches
    S = sim.state
    S.eps_p.from_numpy(eps_p)
    S.alive.from_numpy(alive.astype(np.int32))
    S.u.from_numpy(u)
    update_pass(sim)
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, sim.effects.plasticity, sim.effects.fracture)
    x = (mesh.points + u)[mesh.cells]
    f_ref, ep_ref, al_ref, rel_ref = ref.cell_forces(
        x, cal.l0, cal.k, cal.eps_f, eps_p, alive, cal.theta0, cal.lam, law,
        sim.effects.angles, cal.eps_theta, update=True)
    f = _cell_forces(sim)
    assert np.abs(f - f_ref).max() <= 1e-12 * np.abs(f_ref).max()
    assert np.abs(S.eps_p.to_numpy() - ep_ref).max() <= 1e-12 * np.abs(ep_ref).max()
    assert np.array_equal(S.alive.to_numpy(), al_ref)
    assert np.abs(S.released.to_numpy() - rel_ref).max() <= 1e-12 * np.abs(rel_ref).max()
    # the state spans every branch of the law
    l = np.linalg.norm(np.roll(x, -1, 1) - x, axis=2)
    eps = (l - cal.l0) / cal.l0
    if sim.effects.fracture:
        assert (eps > cal.eps_f).any() and ((eps > cal.eps_b) & (eps < cal.eps_f)).any()
        assert (al_ref != alive).any()
    if sim.effects.plasticity:
        assert ((eps > cal.eps_y) & (eps < cal.eps_b)).any()
    assert (eps < 0).any()
    # stored energy of the kernels against the reference
    W_ref = ref.cell_energy(x, cal.l0, cal.k, ep_ref, al_ref, cal.theta0, cal.lam,
                            sim.effects.angles)
    sim.forces.cell_energies()
    W = S.cell_energy.to_numpy()[:, 0]
    assert np.abs(W - W_ref).max() <= 1e-12 * np.abs(W_ref).max()


@pytest.mark.parametrize("effects", [("angles", "plasticity", "fracture"), ("fracture",)])
@pytest.mark.parametrize("update", [True, False])
def test_cell_softening_kernels_equal_numpy_reference(effects, update):
    """Regularization "cell": onsets, softening cells (frozen plastic strains, scaled
    forces, trapezoidal dissipation), failures and dead cells, against the reference."""
    mesh = random_cells(1200, seed=12)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=3000.0, eps_theta=0.02)
    # parallel launches from the start: the set-up's forces come from the pass under
    # test (one compile; a mesh stepping in serial batches would compile that kernel too)
    sim = Simulation(mesh, mat, effects=effects, serial_below=0)
    cal = sim.cal
    assert cal.cell_softening and sim.cell_softening
    m = mesh.n_cells
    rng = np.random.default_rng(5)
    eps_p, alive = _bond_states_case(mesh, 6)
    if "plasticity" not in effects:
        eps_p[:] = 0.0
    alive, soft, u = load_softening_case(sim, eps_p, alive, rng)
    S = sim.state
    if update:
        update_pass(sim)
    else:
        sim.forces.cell_pass(False)  # evaluate_forces's pass
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, sim.effects.plasticity, False)
    X = mesh.points[mesh.cells]
    x = (mesh.points + u)[mesh.cells]
    f_ref, ep_ref, al_ref, rel_ref, st_ref = ref.softening_cell_forces(
        X, x, cal.l0, cal.k, eps_p, alive, cal.theta0, cal.lam, law, soft,
        sim.effects.angles, cal.eps_theta, update=update, x_prev=x)  # v = 0: u_prev = u
    f = _cell_forces(sim)
    assert np.abs(f - f_ref).max() <= 1e-11 * np.abs(f_ref).max()
    if update:
        assert np.array_equal(S.alive.to_numpy(), al_ref)
        # 5e-12: the yield criterion reads the strain through the cell's correction
        # (Calibration.onset, far from the identity on these disconnected cells), one more
        # matrix product summed in another order than numpy's
        assert cal.onset is not None and np.abs(cal.onset - np.eye(3)).max() > 0.1
        assert np.abs(S.eps_p.to_numpy() - ep_ref).max() <= 5e-12 * np.abs(ep_ref).max()
        assert np.abs(S.released.to_numpy() - rel_ref).max() <= 1e-10 * np.abs(rel_ref).max()
        names = ("kappa", "kappa_f", "w0")
        if sim.cell_flow:  # the default with plasticity: the cells yield as a whole
            names += ("gamma_p", "w_plastic")
            flowed = st_ref["gamma_p"] > soft["gamma_p"]
            assert flowed.sum() > 10, flowed.sum()
        for name in names:
            got, want = getattr(S, name).to_numpy(), st_ref[name]
            assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max(), name
        # every branch is visited: onsets, growth, failures
        onset = (al_ref & ref.SOFTENING_BIT != 0) & (alive & ref.SOFTENING_BIT == 0)
        assert onset.sum() > 10 and (rel_ref > 0).sum() > 10
        assert ((al_ref == 0) & (alive != 0)).sum() > 5
        assert ((al_ref & ref.SOFTENING_BIT != 0) & (st_ref["kappa"] > soft["kappa"])).sum() > 10


def test_atomic_assembly_matches_gather():
    mesh = grid(8, 8, 0.04, 0.04, 0.3)
    rng = np.random.default_rng(0)
    u = 1e-5 * rng.normal(size=mesh.points.shape)
    out = []
    for assembly in ("gather", "atomic"):
        sim = Simulation(mesh, ELASTIC, effects=("angles",), assembly=assembly)
        sim.set_displacements(u)
        out.append(sim.internal_forces())
    assert np.abs(out[0] - out[1]).max() <= 1e-12 * np.abs(out[0]).max()
