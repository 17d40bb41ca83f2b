"""The lattice's own strain concentration (ti_swdvib.concentration, onset "corrected")."""
import warnings

import numpy as np
import pytest

from ti_swdvib import Material
from ti_swdvib import concentration as cc
from ti_swdvib import reference as ref
from ti_swdvib.geometry import rectangle
from ti_swdvib.material import calibrate
from ti_swdvib.peer import regular_lattice

MAT = Material(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=100.0)


def _cal(mesh, material=MAT):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # crack-band limit warnings of coarse meshes
        return calibrate(material, np.asarray(mesh.points, float), np.asarray(mesh.cells))


def _dense(mesh, cal):
    """A of every cell from a dense solve of the same linear lattice (rigid motions held
    at three dofs, which a self-equilibrated load leaves without reaction)."""
    P, C = np.asarray(mesh.points, float), np.asarray(mesh.cells)
    x = P[C]
    B = cc._strain_operator(cc._gradients(x))
    Ke = B.transpose(0, 2, 1) @ cc.cell_stiffness(x, cal.k, cal.l0, cal.lam) @ B
    n = 2 * len(P)
    K = np.zeros((n, n))
    dof = np.stack([2 * C, 2 * C + 1], 2).reshape(len(C), 6)
    for c in range(len(C)):
        K[np.ix_(dof[c], dof[c])] += Ke[c]
    a, b = int(np.argmin(P[:, 0] + P[:, 1])), int(np.argmax(P[:, 0] - P[:, 1]))
    free = np.setdiff1d(np.arange(n), [2 * a, 2 * a + 1, 2 * b + 1])
    area = 0.5 * np.abs(np.linalg.det(np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], 2)))
    E = []
    for s in (((1, 0), (0, 0)), ((0, 0), (0, 1)), ((0, 1), (1, 0))):
        f = cc._boundary_loads(P, C, np.array(s, float)).ravel()
        assert abs(f.sum()) < 1e-12  # self-equilibrated
        u = np.zeros(n)
        u[free] = np.linalg.solve(K[np.ix_(free, free)], f[free])
        E.append(np.einsum("mij,mj->mi", B, u[dof]))
    Ec = np.stack(E, 2)
    Em = np.einsum("m,miq->iq", area, Ec) / area.sum()
    return Ec @ np.linalg.inv(Em)


def test_the_linear_cell_is_the_lattice_cell():
    """E . D E / 2 of cell_stiffness is the lattice's own stored energy (bonds and corners,
    reference.cell_energy) under a small uniform strain, to its nonlinearity."""
    mesh = rectangle(0.02, 0.02, 5e-3)
    cal = _cal(mesh)
    P, C = np.asarray(mesh.points, float), np.asarray(mesh.cells)
    D = cc.cell_stiffness(P[C], cal.k, cal.l0, cal.lam)
    for E in ((1e-7, -2e-8, 0.0), (0.0, 0.0, 3e-8), (2e-8, 5e-8, -4e-8)):
        H = np.array([[E[0], E[2]], [E[2], E[1]]])
        x = (P + P @ H.T)[C]
        W = ref.cell_energy(x, cal.l0, cal.k, np.zeros_like(cal.l0),
                            np.full(len(C), ref.ALL_ALIVE), cal.theta0, cal.lam)
        Wl = 0.5 * np.einsum("i,mij,j->m", np.array(E), D, np.array(E))
        np.testing.assert_allclose(Wl, W, rtol=1e-5)


def test_a_lattice_of_isotropic_cells_concentrates_nothing():
    """Equilateral cells are exactly isotropic: under a uniform stress on its boundary the
    lattice strains uniformly, A = I in every cell, the boundary's included."""
    mesh = regular_lattice(600)
    cal = _cal(mesh)
    A = cc.concentration(mesh.points, mesh.cells, cal.k, cal.l0, cal.lam)
    assert np.abs(A - np.eye(3)).max() < 1e-6
    np.testing.assert_allclose(cal.onset, np.linalg.inv(A), atol=1e-12)


def test_concentration_of_a_gmsh_mesh_matches_a_dense_solve():
    """On the 4 mm rectangle (a quarter of its cells misfit): the conjugate gradients'
    A (to a relative residual of 1e-5) against a dense solve of the same lattice, and the equivalent
    strain it predicts under uniaxial stress (up to 6 % above the mean, against 1.6 % in
    cells 2 h from the edges; measured)."""
    mesh = rectangle(0.05, 0.1, 4e-3)
    cal = _cal(mesh)
    A = cc.concentration(mesh.points, mesh.cells, cal.k, cal.l0, cal.lam)
    A_dense = _dense(mesh, cal)
    assert np.abs(A - A_dense).max() < 1e-3
    assert np.abs(A_dense - np.eye(3)).max() > 0.05  # the misfit cells do concentrate
    K2, mu = MAT.K2, MAT.mu
    c_tr, c_1 = cal.c_tr, cal.c_1

    def kappa(e):
        r = np.hypot(0.5 * (e[..., 0] - e[..., 1]), e[..., 2])
        return c_tr * (e[..., 0] + e[..., 1]) + c_1 * (0.5 * (e[..., 0] + e[..., 1]) + r)

    Ey = np.linalg.solve([[K2 + mu, K2 - mu], [K2 - mu, K2 + mu]], [0.0, 1.0])
    Ey = np.array([Ey[0], Ey[1], 0.0])
    r = kappa(A_dense @ Ey) / kappa(Ey)
    cen = np.asarray(mesh.points)[mesh.cells].mean(1)
    inner = np.all((cen > 8e-3) & (cen < np.array([0.05, 0.1]) - 8e-3), axis=1)
    assert r.max() == pytest.approx(1.0595, abs=2e-3)
    assert r[inner].max() == pytest.approx(1.0154, abs=2e-3)
    # the correction takes it out: the corrected strain of each cell is the mean's
    np.testing.assert_allclose(np.einsum("mij,mj->mi", cal.onset, A_dense @ Ey),
                               np.broadcast_to(Ey, (len(r), 3)), atol=2e-3 * np.abs(Ey).max())


def _coarse_against_jacobi(monkeypatch, mesh, cal, box_nodes):
    """A of the Jacobi CG and of the CG with the coarse correction forced on (boxes of
    ``box_nodes`` nodes), checked to agree to the solver's tolerance in under half the
    iterations; returns (A, args of concentration)."""
    args = (mesh.points, mesh.cells, cal.k, cal.l0, cal.lam)
    A_jacobi = cc.concentration(*args)
    jacobi = dict(cc.last_solve)
    monkeypatch.setattr(cc, "COARSE_ABOVE_NODES", 0)
    monkeypatch.setattr(cc, "COARSE_BOX_NODES", box_nodes)
    A = cc.concentration(*args)
    coarse = dict(cc.last_solve)
    assert jacobi["boxes"] == 0 and coarse["boxes"] >= 0.5 * len(mesh.points) / box_nodes
    assert coarse["iterations"] < 0.5 * jacobi["iterations"], (coarse, jacobi)
    assert np.abs(A - A_jacobi).max() < 2e-4
    assert np.abs(A_jacobi - np.eye(A.shape[1])).max() > 0.05  # there is something to agree on
    return A, args


def test_the_coarse_correction_of_large_meshes_solves_the_same_lattice_in_fewer_iterations(
        monkeypatch):
    """Above COARSE_ABOVE_NODES the CG adds the rigid motions of boxes of nodes to its
    Jacobi preconditioner: here forced on the 4 mm rectangle (boxes of ~60 nodes), A
    against the dense solve as the Jacobi CG's is (1e-3) and against the Jacobi CG's own to
    the solver's tolerance, in under half its iterations; the same bits twice."""
    mesh = rectangle(0.05, 0.1, 4e-3)
    cal = _cal(mesh)
    A, args = _coarse_against_jacobi(monkeypatch, mesh, cal, 60)
    assert np.abs(A - _dense(mesh, cal)).max() < 1e-3
    np.testing.assert_array_equal(cc.concentration(*args), A)


def test_the_coarse_correction_of_tetrahedra(monkeypatch):
    """The same on a prism of tetrahedra (six rigid motions a box): A against the
    Jacobi CG's to the solver's tolerance, in under half its iterations."""
    from ti_swdvib.bench import _tet_specimen
    mesh = _tet_specimen(3000)  # 2,592 tetrahedra, 637 nodes
    _coarse_against_jacobi(monkeypatch, mesh, _cal(mesh), 20)  # 77 -> 31 iterations (measured)


def test_correction_is_kept_per_mesh_and_handed_out_as_a_copy():
    mesh = rectangle(0.03, 0.03, 5e-3)
    cal = _cal(mesh)
    cal_e = _cal(mesh, MAT.replace(E=1.0))  # another E: the same relative stiffnesses
    np.testing.assert_array_equal(cal.onset, cal_e.onset)
    cal.onset[:] = 0.0
    again = _cal(mesh)
    assert np.abs(again.onset - np.eye(3)).max() < 0.5
    assert _cal(mesh, MAT.replace(onset="local")).onset is None
    assert _cal(mesh, MAT.replace(regularization="paper")).onset is None


def test_the_speed_bench_times_large_meshes_without_the_solve(monkeypatch):
    """bench._simulation above ONSET_SOLVE_CELLS: the identity for A^-1 (no solve; the step
    reads and applies it the same), the real correction below it and again after it (the
    identity is never cached for a run)."""
    from ti_swdvib import bench
    mesh = rectangle(0.03, 0.03, 5e-3)
    calls = []
    real_solve = cc._solve
    monkeypatch.setattr(cc, "_solve", lambda *a: calls.append(1) or real_solve(*a))
    cc._cache.clear()
    monkeypatch.setattr(bench, "ONSET_SOLVE_CELLS", len(mesh.cells) - 1)
    sim = bench._simulation(mesh, MAT, ("angles", "plasticity", "fracture"), "f64", "cpu")
    assert sim.onset_correction and not calls
    assert np.array_equal(sim.cal.onset, np.broadcast_to(np.eye(3), (len(mesh.cells), 3, 3)))
    np.testing.assert_array_equal(sim.model.onset.to_numpy().reshape(-1, 3, 3),
                                  _read_from_bonds(mesh, sim.cal.onset))
    assert not cc._identity["on"]
    real = _cal(mesh).onset
    assert calls and np.abs(real - np.eye(3)).max() > 1e-3
    monkeypatch.setattr(bench, "ONSET_SOLVE_CELLS", len(mesh.cells))
    again = bench._simulation(mesh, MAT, ("angles", "plasticity", "fracture"), "f64", "cpu")
    np.testing.assert_array_equal(again.cal.onset, real)


def test_a_lattice_without_stiffness_reads_its_own_strain():
    """No stiffness at all (nothing to measure a concentration with): the identity, finite,
    no warning or error."""
    mesh = rectangle(0.02, 0.02, 5e-3)
    cal = _cal(mesh)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        M = cc.onset_correction(mesh.points, mesh.cells, np.zeros_like(cal.k), cal.l0,
                                np.zeros_like(cal.lam))
    np.testing.assert_array_equal(M, np.broadcast_to(np.eye(3), M.shape))


def test_onset_input_is_checked():
    from ti_swdvib import InputError
    from ti_swdvib.geometry import box

    with pytest.raises(InputError, match="^onset: must be one of corrected, local"):
        MAT.replace(onset="nonlocal")
    with pytest.raises(InputError, match="^onset: corrected needs regularization 'cell'"):
        MAT.replace(onset="corrected", regularization="paper")
    tets = box(0.01, 0.01, 0.01, 5e-3)
    # tetrahedra: None is corrected too (a 6 x 6 A^-1 per cell), local reads its own strain
    A = calibrate(MAT, tets.points, tets.cells).onset
    assert A.shape == (len(tets.cells), 6, 6)
    np.testing.assert_array_equal(A, calibrate(MAT.replace(onset="corrected"), tets.points,
                                               tets.cells).onset)
    assert calibrate(MAT.replace(onset="local"), tets.points, tets.cells).onset is None
    # with the corners compiled out, the concentration of the bonds alone (both cell types)
    for mesh in (tets, rectangle(0.02, 0.02, 5e-3)):
        cal = calibrate(MAT, mesh.points, mesh.cells, angles=False)
        bonds = cc.onset_correction(mesh.points[:, :mesh.cells.shape[1] - 1], mesh.cells,
                                    cal.k, cal.l0, np.zeros(len(mesh.cells)))
        np.testing.assert_array_equal(cal.onset, bonds)
        assert not np.array_equal(cal.onset, calibrate(MAT, mesh.points, mesh.cells).onset)


def test_the_correction_is_compiled_in_only_where_a_run_asks_for_it():
    """onset "local" allocates no A^-1 and compiles no product with it (a slot of its own
    in the pool); "corrected" loads the calibration's A^-1 bit for bit."""
    from ti_swdvib import Simulation

    mesh = rectangle(0.02, 0.02, 5e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        on = Simulation(mesh, MAT, effects=("angles", "plasticity", "fracture"))
        off = Simulation(mesh, MAT.replace(onset="local"),
                         effects=("angles", "plasticity", "fracture"))
    assert on.onset_correction and not off.onset_correction
    assert "onset" in on._lease.slot.model.fields and "onset" not in off._lease.slot.model.fields
    assert on._lease.slot is not off._lease.slot
    np.testing.assert_array_equal(on.model.onset.to_numpy().reshape(-1, 3, 3),
                                  _read_from_bonds(mesh, on.cal.onset))


def _read_from_bonds(mesh, onset):
    """What Model.onset holds for triangles: A^-1 T^-1 (forces._corrected_from_bonds), in
    f32 at any precision."""
    from ti_swdvib.cells import bond_projections
    from ti_swdvib.state import onset_stored
    M = onset_stored(mesh.points, mesh.cells, onset)
    assert M.dtype == np.float32
    np.testing.assert_allclose(M @ bond_projections(mesh.points[mesh.cells]), onset, rtol=0,
                               atol=1e-6 * np.abs(onset).max())
    return M


def test_triangles_read_their_corrected_strain_from_their_bonds():
    """A^-1 T^-1 times the bonds' Green strains eps (1 + eps / 2), eps = (l - l0) / l0 as the
    pass computes them, is A^-1 times the Green strain of the displacement gradient
    (softening.green_strain's formula), under a large random deformation of every cell: to
    rounding in f64, to 1e-6 with the f32 copy Model.onset holds."""
    from ti_swdvib.cells import TRIANGLE

    mesh = rectangle(0.03, 0.03, 5e-3)
    from ti_swdvib.cells import bond_projections
    A_inv = _cal(mesh).onset
    M32 = _read_from_bonds(mesh, A_inv)
    M = A_inv @ np.linalg.inv(bond_projections(mesh.points[mesh.cells]))  # in f64
    rng = np.random.default_rng(3)
    X = mesh.points[mesh.cells]
    x = X + 1e-3 * rng.standard_normal(X.shape)  # strains of order 0.1-1
    g = []
    for i, j in TRIANGLE.bond_nodes:
        L = np.linalg.norm(X[:, j] - X[:, i], axis=1)
        eps = (np.linalg.norm(x[:, j] - x[:, i], axis=1) - L) / L
        g.append(eps * (1.0 + 0.5 * eps))
    from_bonds = np.einsum("mab,mb->ma", M, np.stack(g, 1))
    D0 = np.stack([X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]], -1)       # columns X1, X2
    H = np.stack([x[:, 1] - X[:, 1] - (x[:, 0] - X[:, 0]),
                  x[:, 2] - X[:, 2] - (x[:, 0] - X[:, 0])], -1) @ np.linalg.inv(D0)
    E = 0.5 * (H + H.transpose(0, 2, 1) + H.transpose(0, 2, 1) @ H)
    direct = np.einsum("mab,mb->ma", A_inv, np.stack([E[:, 0, 0], E[:, 1, 1], E[:, 0, 1]], 1))
    assert np.abs(from_bonds).max() > 0.05
    np.testing.assert_allclose(from_bonds, direct, rtol=0, atol=1e-12 * np.abs(direct).max())
    # the field's f32 copy: within its rounding (A itself is good to ~2e-4)
    stored = np.einsum("mab,mb->ma", M32.astype(float), np.stack(g, 1))
    np.testing.assert_allclose(stored, direct, rtol=0, atol=1e-6 * np.abs(direct).max())


def test_tetrahedra_the_same_solve_measures_what_is_not_used():
    """The solve is written for tetrahedra too (6 x 6 on E00, E11, E22, E01, E02, E12): the
    linear cell is the lattice's, the volume mean of A is I, and the overstrain under
    uniaxial stress is far larger than a triangle's (docs/physics_3d.md: why tetrahedra
    read their own strain)."""
    from ti_swdvib.cells import for_dim
    from ti_swdvib.geometry import box

    mesh = box(0.02, 0.04, 0.02, 6e-3)
    mat = MAT.replace(onset="local")
    cal = _cal(mesh, mat)
    P, C = np.asarray(mesh.points, float), np.asarray(mesh.cells)
    D = cc.cell_stiffness(P[C], cal.k, cal.l0, cal.lam)
    E = np.array([1e-7, -2e-8, 3e-8, 2e-8, -1e-8, 4e-8])
    H = np.array([[E[0], E[3], E[4]], [E[3], E[1], E[5]], [E[4], E[5], E[2]]])
    tet = for_dim(3)
    alive = np.full(len(C), (1 << (tet.NB + tet.NC)) - 1)
    W = ref.cell_energy((P + P @ H.T)[C], cal.l0, cal.k, np.zeros_like(cal.l0), alive,
                        cal.theta0, cal.lam)
    np.testing.assert_allclose(0.5 * np.einsum("i,mij,j->m", E, D, E), W, rtol=1e-5)
    A = cc.concentration(P, C, cal.k, cal.l0, cal.lam)
    x = P[C]
    vol = np.abs(np.linalg.det(np.stack([x[:, q] - x[:, 0] for q in (1, 2, 3)], 2))) / 6
    np.testing.assert_allclose(np.einsum("m,mij->ij", vol, A) / vol.sum(), np.eye(6),
                               atol=1e-9)
    Ey = np.linalg.solve(D.sum(0) / vol.sum(), [0, 1.0, 0, 0, 0, 0])
    assert np.abs(A @ Ey)[:, 1].max() / Ey[1] > 1.5  # some tetrahedra strain 1.5x the mean
