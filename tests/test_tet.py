"""Tetrahedra (issue 12, docs/physics_3d.md): the cell type, the numpy reference of the 3D
cell physics (forces = -grad W), tetrahedron meshes, the 3D calibration and its linear
patch test on unstructured gmsh boxes (numpy only, no Taichi); and the 2D calibration left
bit for bit as it was."""
import dataclasses
import hashlib
import math
import sys
import warnings
from pathlib import Path

import meshio
import numpy as np
import pytest

from ti_swdvib import InputError, Material
from ti_swdvib import reference as R
from ti_swdvib.cells import TETRAHEDRON, TRIANGLE, for_dim
from ti_swdvib.errors import MeshError
from ti_swdvib.geometry import box
from ti_swdvib.material import calibrate, onset_coefficients, uniaxial_response, uniaxial_strength
from ti_swdvib.mesh import Mesh, hilbert_index_3d, morton_index_3d

sys.path.insert(0, str(Path(__file__).parent))
from meshes import grid  # noqa: E402

ELASTIC = R.BondLaw(math.inf, math.inf, 0.0, plasticity=False, fracture=False)
#: elastic about a given plastic strain (no yield, no peak)
ABOUT_EPS_P = R.BondLaw(1e6, 1e6, 0.0, plasticity=True, fracture=False)
SQ2 = math.sqrt(2.0)


# ------------------------------------------------------------------------ helpers
def positive_tets(m, seed=0, min_quality=0.05):
    """m random positively oriented tetrahedra (m,4,3), none flatter than min_quality."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < m:
        x = rng.standard_normal((4, 3))
        v6 = np.dot(np.cross(x[1] - x[0], x[2] - x[0]), x[3] - x[0])
        lmax = max(np.linalg.norm(x[j] - x[i]) for i, j in TETRAHEDRON.bond_nodes)
        if abs(v6) / 6.0 < min_quality * lmax ** 3:
            continue
        out.append(x[[0, 2, 1, 3]] if v6 < 0 else x)
    return np.array(out)


def reference_of(X, seed=1, per_corner=False):
    """l0, theta0 of cells X and random stiffnesses k (m,6), lam (m,) or (m,12)."""
    rng = np.random.default_rng(seed)
    m = len(X)
    l0 = np.stack([np.linalg.norm(X[:, j] - X[:, i], axis=-1) for i, j in TETRAHEDRON.bond_nodes], 1)
    lam = rng.uniform(0.5, 2.0, (m, 12) if per_corner else m)
    return l0, R.cell_angles(X), rng.uniform(1.0, 3.0, (m, 6)), lam


def fd_forces(energy, x, h=1e-6):
    """-dW/dx by central differences, per cell (energy: x (m,4,3) -> (m,))."""
    f = np.zeros_like(x)
    for a in range(4):
        for d in range(3):
            xp, xm = x.copy(), x.copy()
            xp[:, a, d] += h
            xm[:, a, d] -= h
            f[:, a, d] = -(energy(xp) - energy(xm)) / (2 * h)
    return f


def mandel_units():
    """The 6 unit Mandel strains as tensors (3,3)."""
    out = []
    for i, j in ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)):
        e = np.zeros((3, 3))
        e[i, j] = e[j, i] = 1.0 if i == j else 1.0 / SQ2
        out.append(e)
    return out


def mandel(s):
    return np.array([s[0, 0], s[1, 1], s[2, 2], SQ2 * s[1, 2], SQ2 * s[0, 2], SQ2 * s[0, 1]])


def isotropic_E_nu(C):
    """E, nu of the isotropic projection of a Mandel stiffness C (6,6)."""
    m6 = np.array([1.0, 1, 1, 0, 0, 0])
    K = m6 @ C @ m6 / 9.0
    mu = np.trace((np.eye(6) - np.outer(m6, m6) / 3.0) @ C) / 10.0
    return 9 * K * mu / (3 * K + mu), (3 * K - 2 * mu) / (2 * (3 * K + mu))


def lattice_stiffness(mesh, cal):
    """Element stiffness matrices (m,12,12) of the calibrated lattice at rest (the Hessian
    of the reference cell energy, checked against its forces below) and their dofs."""
    cells = np.asarray(mesh.cells)
    Ke = R.rest_stiffness(np.asarray(mesh.points)[cells], cal.k, cal.lam)
    return Ke, (3 * cells[:, :, None] + np.arange(3)).reshape(len(cells), 12)


def dirichlet_patch(mesh, cal):
    """Effective E, nu of the lattice with u = eps X on every boundary node (the 6 unit
    strains; interior nodes solved densely), from the mean stress of the reaction forces,
    sigma = 1/V sum_boundary f_b (x) X_b."""
    Ke, dof = lattice_stiffness(mesh, cal)
    n = 3 * mesh.n_nodes
    K = np.zeros((n, n))
    np.add.at(K, (dof[:, :, None], dof[:, None, :]), Ke)
    on = np.zeros(mesh.n_nodes, bool)
    on[mesh.boundary_nodes()] = True
    b3 = np.repeat(on, 3)
    X = np.asarray(mesh.points)
    U = np.stack([(X @ e.T).ravel() for e in mandel_units()], 1)
    U[~b3] = np.linalg.solve(K[np.ix_(~b3, ~b3)], -K[np.ix_(~b3, b3)] @ U[b3])
    F = K @ U
    assert np.abs(F[~b3]).max() < 1e-9 * np.abs(F[b3]).max()  # interior in equilibrium
    C = np.zeros((6, 6))
    for c in range(6):
        f = F[:, c].reshape(-1, 3)
        sig = f[on].T @ X[on] / cal.area.sum()
        assert np.allclose(sig, sig.T, atol=1e-9 * np.abs(sig).max())  # no net torque
        C[:, c] = mandel(0.5 * (sig + sig.T))
    return isotropic_E_nu(C)


def uniaxial_patch(mesh, cal, eps=1e-4):
    """Traction-free uniaxial stress along z: u_z = 0 on the bottom, eps wz on the top (both
    sliding), the lateral faces free, rigid motions removed at two bottom nodes; solved by
    conjugate gradients. E = top reaction / (area eps), nu = -lateral strain / eps (mean
    displacements of opposite faces)."""
    Ke, dof = lattice_stiffness(mesh, cal)
    X = np.asarray(mesh.points)
    n = 3 * mesh.n_nodes
    lo, hi = X.min(0), X.max(0)
    tol = 1e-9 * (hi - lo).max()
    bot, top = np.abs(X[:, 2] - lo[2]) < tol, np.abs(X[:, 2] - hi[2]) < tol
    fixed = np.zeros((mesh.n_nodes, 3), bool)
    fixed[bot | top, 2] = True
    b = np.flatnonzero(bot)
    p0 = b[np.argmin(((X[b, :2] - 0.5 * (lo + hi)[:2]) ** 2).sum(1))]
    p1 = b[np.argmax(np.abs(X[b, 1] - X[p0, 1]) - 10 * np.abs(X[b, 0] - X[p0, 0]))]
    fixed[p0, :2] = True
    fixed[p1, 0] = True  # no rotation about z
    fixed = fixed.ravel()
    flat = dof.ravel()

    def K(u):
        return np.bincount(flat, np.einsum("mij,mj->mi", Ke, u[dof]).ravel(), minlength=n)

    u = np.zeros(n)
    u.reshape(-1, 3)[top, 2] = eps * (hi - lo)[2]
    diag = np.bincount(flat, np.einsum("mii->mi", Ke).ravel(), minlength=n)[~fixed]
    rhs = -K(u)[~fixed]
    x, r = np.zeros_like(rhs), rhs.copy()
    z = r / diag
    p, rz = z.copy(), r @ z
    for _ in range(5000):
        v = np.zeros(n)
        v[~fixed] = p
        Ap = K(v)[~fixed]
        alpha = rz / (p @ Ap)
        x += alpha * p
        r -= alpha * Ap
        if np.linalg.norm(r) < 1e-10 * np.linalg.norm(rhs):
            break
        z = r / diag
        rz, rz_old = r @ z, rz
        p = z + (rz / rz_old) * p
    u[~fixed] = x
    f = K(u).reshape(-1, 3)
    area = (hi - lo)[0] * (hi - lo)[1]
    U = u.reshape(-1, 3)
    lateral = [(U[np.abs(X[:, a] - hi[a]) < tol, a].mean() - U[np.abs(X[:, a] - lo[a]) < tol, a].mean())
               / (hi - lo)[a] for a in (0, 1)]
    return f[top, 2].sum() / (area * eps), -np.mean(lateral) / eps


# --------------------------------------------------------------------- cell type
def test_tetrahedron_cell_type():
    T = TETRAHEDRON
    assert (T.NV, T.dim, T.NB, T.NC, T.export_name) == (4, 3, 6, 12, "tetra")
    assert for_dim(3) is T and for_dim(2) is TRIANGLE
    assert T.all_alive == (1 << 18) - 1 and T.bond_mask == 0b111111
    assert T.softening_bit == 1 << 18 and T.softening_bit < 2 ** 31  # fits an i32
    assert sorted(map(sorted, T.bond_nodes)) == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    # every vertex has its 3 angles, between each pair of its 3 edges, once
    for I in range(4):
        pairs = {frozenset((J, K)) for (i, J, K) in T.corner_nodes if i == I}
        assert len(pairs) == 3 and all(I not in p for p in pairs)
    for (I, J, K), (e1, e2) in zip(T.corner_nodes, T.corner_bonds):
        assert set(T.bond_nodes[e1]) == {I, J} and set(T.bond_nodes[e2]) == {I, K}
    assert TRIANGLE == dataclasses.replace(
        TRIANGLE, name="triangle", dim=2, bond_nodes=((0, 1), (1, 2), (2, 0)),
        corner_nodes=((0, 1, 2), (1, 2, 0), (2, 0, 1)), corner_bonds=((0, 2), (1, 0), (2, 1)),
        export_name="triangle")
    assert (TRIANGLE.gamma_N, T.gamma_N) == (0.33, 0.15)


def test_facets_point_outwards():
    X = positive_tets(20, seed=4)
    cen = X.mean(1)
    for i, j, k in TETRAHEDRON.facets:
        n = np.cross(X[:, j] - X[:, i], X[:, k] - X[:, i])
        assert np.all(np.einsum("mk,mk->m", n, X[:, i] - cen) > 0)


# ------------------------------------------------------------ forces = -grad W
@pytest.mark.parametrize("per_corner", [False, True])
def test_forces_are_minus_grad_energy_on_distorted_and_inverted_tetrahedra(per_corner):
    rng = np.random.default_rng(2)
    X = positive_tets(60, seed=3)
    l0, th0, k, lam = reference_of(X, per_corner=per_corner)
    x = X + 0.25 * rng.standard_normal(X.shape)
    x[:20] = X[:20][:, [0, 2, 1, 3]] + 0.05 * rng.standard_normal((20, 4, 3))  # inverted
    x[20:30] = X[20:30] * np.array([1.0, 1.0, -1.0])  # mirrored: inverted, same lengths
    eps_p = np.abs(rng.standard_normal((60, 6))) * 0.05
    alive = rng.integers(0, 1 << 18, 60)  # some bonds and corners off
    eps_f = np.full((60, 6), math.inf)
    f, *_ = R.cell_forces(x, l0, k, eps_f, eps_p, alive, th0, lam, ABOUT_EPS_P, update=False)
    fd = fd_forces(lambda y: R.cell_energy(y, l0, k, eps_p, alive, th0, lam), x)
    scale = np.abs(f).max(axis=(1, 2))
    assert np.all(np.abs(f - fd).max(axis=(1, 2)) <= 1e-7 * scale)
    assert np.abs(f.sum(1)).max() <= 1e-12 * scale.max()  # no net force
    torque = np.cross(x, f).sum(1)
    assert np.abs(torque).max() <= 1e-11 * (scale * np.abs(x).max()).max()  # no net torque
    # the corner angles of an inverted cell equal those of its mirror image
    assert np.allclose(R.cell_angles(x[20:30]), th0[20:30], atol=1e-13)


def test_rest_state_and_rigid_rotation_give_no_force():
    X = positive_tets(30, seed=5)
    l0, th0, k, lam = reference_of(X)
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    q *= np.sign(np.linalg.det(q))
    for x in (X, X @ q.T + 0.3):
        f, *_ = R.cell_forces(x, l0, k, np.full((30, 6), math.inf), np.zeros((30, 6)),
                              np.full(30, TETRAHEDRON.all_alive), th0, lam, ELASTIC)
        assert np.abs(f).max() < 1e-12 * (k * l0).max()


def test_corner_gradient_near_zero_and_pi():
    """theta = atan2(|a x b|, a . b) is smooth up to 0 and pi; exactly there (a cone point) the
    reference takes a normal to a as the plane normal: the force is finite, normal to the
    edges, of magnitude lam |dtheta| / |a| at J."""
    a = np.array([[1.0, 0.0, 0.0]])
    for th in (1e-9, 1e-4, math.pi - 1e-4, math.pi - 1e-9):
        b = np.array([[math.cos(th), math.sin(th), 0.0]]) * 2.0
        theta, vJ, vK = R.corner_gradient(a, b)
        assert theta[0] == pytest.approx(th, rel=1e-6, abs=1e-15)
        assert np.allclose(vJ, [[0.0, -1.0, 0.0]]) and np.linalg.norm(vK) == pytest.approx(2.0)
    for b in (np.array([[3.0, 0.0, 0.0]]), np.array([[-2.0, 0.0, 0.0]])):
        theta, vJ, vK = R.corner_gradient(a, b)
        assert theta[0] in (0.0, math.pi)
        assert np.all(np.isfinite(vJ)) and abs(vJ @ a[0]) < 1e-15 and abs(vK @ b[0]) < 1e-15
        assert np.linalg.norm(vJ) == pytest.approx(1.0) and np.linalg.norm(vK) == pytest.approx(np.linalg.norm(b))
    # a cell flattened so that a corner is exactly 0: forces finite and balanced
    X = positive_tets(1, seed=6)
    l0, th0, k, lam = reference_of(X)
    x = X.copy()
    x[0, 1] = x[0, 0] + 0.5 * (x[0, 2] - x[0, 0])  # node 1 on edge 0-2: corner (0, 1, 2) = 0
    f, *_ = R.cell_forces(x, l0, k, np.full((1, 6), math.inf), np.zeros((1, 6)),
                          np.array([TETRAHEDRON.all_alive]), th0, lam, ELASTIC)
    assert np.all(np.isfinite(f)) and np.abs(f.sum(1)).max() < 1e-12 * np.abs(f).max()


def test_rest_stiffness_is_the_hessian_of_the_energy():
    X = positive_tets(25, seed=7)
    l0, th0, k, lam = reference_of(X)
    args = (l0, k, np.full((25, 6), math.inf), np.zeros((25, 6)), np.full(25, TETRAHEDRON.all_alive),
            th0, lam, ELASTIC)
    h = 1e-6
    fd = np.zeros((25, 12, 12))
    for a in range(4):
        for d in range(3):
            xp, xm = X.copy(), X.copy()
            xp[:, a, d] += h
            xm[:, a, d] -= h
            fd[:, :, 3 * a + d] = -(R.cell_forces(xp, *args)[0] - R.cell_forces(xm, *args)[0]).reshape(25, 12) / (2 * h)
    Kc = R.rest_stiffness(X, k, lam)
    assert np.abs(Kc - fd).max() <= 1e-7 * np.abs(Kc).max()
    assert np.allclose(Kc, np.swapaxes(Kc, 1, 2))


def test_bond_law_in_3d_breaks_and_yields_like_2d():
    X = positive_tets(10, seed=8)
    l0, th0, k, lam = reference_of(X)
    law = R.BondLaw(1e-3, 2e-3, 0.2)
    x = X * 1.0025  # every bond at strain 2.5e-3: hardening above eps_y, past the peak
    f, eps_p, alive, _ = R.cell_forces(x, l0, k, np.full((10, 6), 3e-3), np.zeros((10, 6)),
                                       np.full(10, TETRAHEDRON.all_alive), th0, lam, law)
    g = R.envelope(2.5e-3, 3e-3, law)
    assert np.allclose(eps_p, 2.5e-3 - g) and np.all(alive == TETRAHEDRON.all_alive)
    f, eps_p, alive, _ = R.cell_forces(X * 1.004, l0, k, np.full((10, 6), 3e-3), np.zeros((10, 6)),
                                       np.full(10, TETRAHEDRON.all_alive), th0, lam, law)
    assert np.all(alive & TETRAHEDRON.bond_mask == 0) and np.all(alive == 0)  # corners fail with their bonds
    assert np.abs(f).max() == 0.0


def test_cell_softening_reference_in_3d():
    """equivalent_strain and cell_width of tetrahedra, and the cell-softening forces: the
    axial strain of uniaxial stress, the width along the load, forces = -grad W below the
    onset."""
    X = positive_tets(8, seed=10)
    nu, e = 0.2, 1e-3
    F = np.diag([1 - nu * e, 1 - nu * e, 1 + e])
    c_tr, c_1 = nu / (1.2 * 0.6), 1 / 1.2
    kappa, n = R.equivalent_strain(X, X @ F.T, c_tr, c_1)
    green = 0.5 * (F.T @ F - np.eye(3))
    assert np.allclose(kappa, c_tr * np.trace(green) + c_1 * green[2, 2], rtol=1e-10)
    assert np.allclose(np.abs(n[:, 2]), 1.0)
    w = R.cell_width(X, n)
    assert np.allclose(w, X[:, :, 2].max(1) - X[:, :, 2].min(1))
    l0, th0, k, lam = reference_of(X)
    m = len(X)
    soft = dict(kappa=np.zeros(m), kappa_f=np.zeros(m), w0=np.zeros(m), kappa0=1.0, s0=0.1,
                band=1e-3, c_tr=c_tr, c_1=c_1)
    law = R.BondLaw(1e6, math.inf, 0.0)
    x = X + 0.02 * np.random.default_rng(1).standard_normal(X.shape)
    alive = np.full(m, TETRAHEDRON.all_alive)
    f, _, alive_new, released, _ = R.softening_cell_forces(X, x, l0, k, np.zeros((m, 6)), alive, th0,
                                                           lam, law, soft)
    assert np.all(alive_new == alive) and np.all(released == 0)
    fd = fd_forces(lambda y: R.cell_energy(y, l0, k, np.zeros((m, 6)), alive, th0, lam), x)
    assert np.abs(f - fd).max() <= 1e-7 * np.abs(f).max()


def test_reference_model_steps_a_tetrahedron_mesh():
    mesh = box(0.01, 0.01, 0.01, 0.004)
    cal = calibrate(Material(E=30e9, nu=0.2, eps_b=math.inf), mesh.points, mesh.cells)
    model = R.ReferenceModel(mesh.points, mesh.cells, cal, R.BondLaw(cal.eps_y, cal.eps_b, cal.alpha))
    assert model.eps_p.shape == (mesh.n_cells, 6) and np.abs(model.f).max() < 1e-6
    model.v[:] = 1e-3 * np.random.default_rng(0).standard_normal(model.v.shape)
    model.v -= model.v.mean(0)
    kinetic = 0.5 * (cal.node_mass[:, None] * model.v ** 2).sum()
    model.step(1e-9, 50)
    x = (mesh.points + model.u)[mesh.cells]
    stored = R.cell_energy(x, cal.l0, cal.k, model.eps_p, model.alive, cal.theta0, cal.lam).sum()
    now = 0.5 * (cal.node_mass[:, None] * model.v ** 2).sum() + stored
    assert np.all(np.isfinite(model.u)) and now == pytest.approx(kinetic, rel=1e-2)


# ------------------------------------------------------------------------ meshes
def test_mesh_accepts_a_gmsh_tetrahedron_box(tmp_path):
    mesh = box(0.02, 0.02, 0.03, 0.005)
    assert (mesh.dim, mesh.nodes_per_cell, mesh.cells.shape[1]) == (3, 4, 4)
    assert mesh.cell_type is TETRAHEDRON and mesh.points.shape[1] == 3
    assert np.all(mesh.volumes() > 0) and mesh.volumes().sum() == pytest.approx(0.02 * 0.02 * 0.03, rel=1e-12)
    again = box(0.02, 0.02, 0.03, 0.005)  # deterministic
    assert np.array_equal(again.points, mesh.points) and np.array_equal(again.cells, mesh.cells)
    faces = mesh.boundary_faces()
    X = mesh.points
    n = np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]])
    assert 0.5 * np.linalg.norm(n, axis=1).sum() == pytest.approx(2 * (4 + 6 + 6) * 1e-4, rel=1e-12)
    outward = np.einsum("mk,mk->m", n, X[faces].mean(1) - [0.01, 0.01, 0.015])
    assert np.all(outward > 0)
    q = mesh.quality()
    assert q["min_dihedral_deg"] > 5 and q["max_aspect_ratio"] < 10
    assert mesh.edge_lengths().shape == (mesh.n_cells, 6) and mesh.corner_angles().shape == (mesh.n_cells, 12)
    on = mesh.nodes_where(lambda x, y, z: z > 0.03 - 1e-12)
    assert len(on) and np.all(np.isin(on, mesh.boundary_nodes()))
    for order in ("hilbert", "morton"):
        r = mesh.renumber(order)
        assert np.allclose(np.sort(r.volumes()), np.sort(mesh.volumes()))
    path = tmp_path / "box.vtu"
    mesh.write(path)
    back = Mesh.read(path)
    assert np.array_equal(back.points, mesh.points) and np.array_equal(back.cells, mesh.cells)


def test_mesh_reorients_negative_tetrahedra():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    m = Mesh(pts, [[0, 2, 1, 3], [1, 2, 3, 4]])
    assert m.reoriented == 1 and m.cells[0].tolist() == [0, 1, 2, 3]
    assert np.allclose(m.volumes(), [1 / 6, 1 / 3])


def test_mesh_rejects_degenerate_and_mixed_tetrahedron_meshes(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0.0]])
    with pytest.raises(MeshError) as exc:
        Mesh(pts, [[0, 1, 2, 3], [0, 1, 4, 2]])  # all four nodes in z = 0
    msg = str(exc.value)
    assert msg.startswith("mesh.cells: 1 degenerate cell(s) (zero volume") and "first is cell 1" in msg
    assert "\n" not in msg
    with pytest.raises(MeshError, match=r"^mesh.cells: 1 degenerate.*repeated node"):
        Mesh(pts, [[0, 1, 2, 3], [0, 1, 1, 3]])
    with pytest.raises(MeshError, match=r"^mesh.points: points of a tetrahedron mesh"):
        Mesh(pts[:, :2], [[0, 1, 2, 3]])
    path = tmp_path / "mixed.vtu"
    hexa = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]]) + [2, 0, 0]
    meshio.write(path, meshio.Mesh(np.vstack([pts, hexa]), [("tetra", [[0, 1, 2, 3]]),
                                                          ("hexahedron", [list(range(5, 13))])]))
    with pytest.raises(MeshError) as exc:
        Mesh.read(path)
    msg = str(exc.value)
    assert msg.startswith("mesh.cells: cannot use") and "mixed mesh" in msg
    assert "hexahedron, tetra" in msg and "\n" not in msg
    # boundary triangles next to the tetrahedra (as gmsh writes them) are ignored
    path = tmp_path / "faces.vtu"
    meshio.write(path, meshio.Mesh(pts[:4], [("triangle", [[0, 1, 2]]), ("tetra", [[0, 1, 2, 3]])]))
    assert Mesh.read(path).n_cells == 1


def test_space_filling_curves_3d_visit_neighbours():
    g = np.arange(8)
    ix, iy, iz = (a.ravel() for a in np.meshgrid(g, g, g, indexing="ij"))
    h = hilbert_index_3d(ix, iy, iz, bits=3)
    assert np.array_equal(np.sort(h), np.arange(512))
    o = np.argsort(h)
    steps = np.abs(np.diff(np.stack([ix[o], iy[o], iz[o]], 1), axis=0)).sum(1)
    assert np.all(steps == 1)
    z = morton_index_3d(ix, iy, iz, bits=3)
    assert np.array_equal(np.sort(z), np.arange(512)) and morton_index_3d(1, 0, 0, 3) == 1
    assert morton_index_3d(0, 0, 1, 3) == 4 and morton_index_3d(0, 1, 1, 3) == 6


# ------------------------------------------------------------------ calibration
def test_calibration_of_one_tetrahedron_is_the_isotropic_projection():
    """A single cell has no interior node to relax: the per-cell isotropic projection
    (docs/physics_3d.md), with Eq. (7) in 3D for regularization paper."""
    X = 0.2 * np.array([[0.0, 0, 0], [1e-3, 0, 0], [0.2e-3, 0.9e-3, 0], [0.3e-3, 0.3e-3, 0.8e-3]])
    mat = Material(E=40e9, nu=0.2, rho=2400, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=45.0,
                   regularization="paper")
    cal = calibrate(mat, X, np.array([[0, 1, 2, 3]]))
    V = np.dot(np.cross(X[1] - X[0], X[2] - X[0]), X[3] - X[0]) / 6
    K, mu = 40e9 / (3 * (1 - 0.4)), 40e9 / 2.4
    l0 = np.array([np.linalg.norm(X[j] - X[i]) for i, j in TETRAHEDRON.bond_nodes])
    assert cal.area[0] == pytest.approx(V, rel=1e-14)
    assert np.allclose(cal.l0[0], l0, rtol=1e-14)
    assert np.allclose(cal.k[0], 1.5 * K * V / l0 ** 2, rtol=1e-14)
    assert np.sum(cal.k[0] * l0 ** 2) == pytest.approx(9 * K * V, rel=1e-14)  # the exact bulk
    s2 = (np.sin(cal.theta0[0]) ** 2).sum()
    assert cal.lam.shape == (1,) and cal.lam[0] == pytest.approx(V * (5 * mu - 3 * K) / s2, rel=1e-13)
    # Eq. (6) of the paper is this rule with sum sin^2 replaced by its random mean 12 x 2/3
    eq6_k = 2 * V / (4 * 3 * l0 ** 2) * 3 * 40e9 / (1 - 0.4)
    eq6_lam = V / 24 * 9 * 40e9 * (1 - 0.8) / (2 * 1.2 * 0.6)
    assert np.allclose(cal.k[0], eq6_k, rtol=1e-13)
    assert cal.lam[0] * s2 / 8 == pytest.approx(eq6_lam, rel=1e-13)
    assert cal.node_mass.tolist() == pytest.approx([2400 * V / 4] * 4, rel=1e-14)
    assert (cal.bulk_factor, cal.shear_factor) == (1.0, 1.0)
    f_b = cal.k[0] * l0 * (1e-3 + 0.2 * 1e-3)
    eps_f = 0.8e-3 + 0.15 * 2 * 45.0 * V ** (2 / 3) / (f_b * l0)  # gamma/N 0.15, V^(2/3)
    assert np.allclose(cal.eps_f[0], eps_f, rtol=1e-13) and np.all(eps_f > 2e-3)
    lim = 0.15 * 4 * 45.0 / (3 * K * 1.2e-3 ** 2)
    assert cal.crack_band_limit == pytest.approx(lim, rel=1e-13)
    assert mat.max_cell_size(dim=3) == pytest.approx(lim, rel=1e-13)
    # an explicit gamma/N is the material's own
    assert calibrate(mat.replace(gamma_N=0.2), X, np.array([[0, 1, 2, 3]])).eps_f[0] == \
        pytest.approx(0.8e-3 + 0.2 * 2 * 45.0 * V ** (2 / 3) / (f_b * l0), rel=1e-13)


def test_calibration_rejects_what_tetrahedra_cannot_represent():
    X = positive_tets(1, seed=9)[0]
    with pytest.raises(InputError, match=r"^nu: must be in \(-1, 0.25\] for tetrahedra"):
        calibrate(Material(E=1e9, nu=0.3), X, np.array([[0, 1, 2, 3]]))
    with pytest.raises(InputError, match="^mesh: tetrahedra must be positively oriented"):
        calibrate(Material(E=1e9), X, np.array([[0, 2, 1, 3]]))
    with pytest.raises(InputError, match="^relaxation:"):
        calibrate(Material(E=1e9), X, np.array([[0, 1, 2, 3]]), relaxation="maybe")
    assert calibrate(Material(E=1e9, nu=0.25), X, np.array([[0, 1, 2, 3]])).lam[0] == pytest.approx(0.0, abs=1e-6)


def test_3d_homogeneous_response_and_cell_regularization_constants():
    for nu in (0.0, 0.2, 0.25):
        mat = Material(E=30e9, nu=nu, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=40.0)
        sig, lat = uniaxial_response(mat, [2e-4, 5e-4], dim=3)
        assert np.allclose(sig, 30e9 * np.array([2e-4, 5e-4]), rtol=1e-9)
        assert np.allclose(-lat, nu * np.array([2e-4, 5e-4]), rtol=1e-9, atol=1e-15)
        c_tr, c_1 = onset_coefficients(mat, dim=3)
        e = np.diag([1.0, -nu, -nu])  # uniaxial stress: the equivalent strain is the axial one
        assert c_tr * np.trace(e) + c_1 * 1.0 == pytest.approx(1.0, rel=1e-14)
        # elastic bonds: the strength is E eps_b
        assert uniaxial_strength(mat, plasticity=False, dim=3) == pytest.approx(30e9 * 2e-3, rel=1e-9)
    mesh = box(0.01, 0.01, 0.01, 0.004)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=40.0, f_t=3e6)
    cal = calibrate(mat.replace(plastic_flow="bond"), mesh.points, mesh.cells)
    assert cal.cell_softening and cal.eps_y / cal.kappa0 == pytest.approx(0.5, rel=1e-12)
    assert not cal.cell_flow
    assert cal.f_t == pytest.approx(3e6, rel=1e-9)  # f_t is the 3D lattice's strength
    scaled = Material(E=30e9, nu=0.2, eps_y=cal.eps_y, eps_b=cal.kappa0, alpha=0.2)
    assert uniaxial_strength(scaled, dim=3) == pytest.approx(3e6, rel=1e-9)
    assert cal.s0 == pytest.approx(3e6 / 30e9, rel=1e-9) and cal.band == pytest.approx(80.0 / 3e6, rel=1e-9)
    assert (cal.c_tr, cal.c_1) == pytest.approx((0.2 / (1.2 * 0.6), 1 / 1.2), rel=1e-14)
    assert cal.crack_band_limit == pytest.approx(2 * 40.0 * 30e9 / 3e6 ** 2, rel=1e-9)
    assert mat.max_cell_size(dim=3) == pytest.approx(cal.crack_band_limit, rel=1e-12)
    assert cal.node_mass.sum() == pytest.approx(2700 * 1e-6, rel=1e-12)
    assert cal.l0.shape == cal.k.shape == cal.eps_f.shape == (mesh.n_cells, 6)
    assert cal.theta0.shape == (mesh.n_cells, 12) and cal.lam.shape == (mesh.n_cells,)


# -------------------------------------------------------------------- patch test
@pytest.fixture(scope="module")
def coarse_box():
    return box(0.02, 0.02, 0.04, 0.003)  # ~3300 tetrahedra, ~870 nodes


@pytest.fixture(scope="module")
def fine_box():
    return box(0.02, 0.02, 0.04, 0.002)  # ~9500 tetrahedra, ~2200 nodes


@pytest.mark.parametrize("nu", [0.0, 0.1, 0.2, 0.25])
def test_patch_affine_boundary(coarse_box, nu):
    """u = eps X on the whole boundary: the mean stress of the calibrated lattice is that
    of the material (the issue asks E within 2 %, nu within 0.02). Measured: E +0.21,
    +0.25, +0.47, +0.79 % and nu -0.0003 to -0.0011 at nu 0, 0.1, 0.2, 0.25; asserted with
    a margin: E within 1.2 %, nu within 0.003."""
    cal = calibrate(Material(E=30e9, nu=nu), coarse_box.points, coarse_box.cells)
    E, nu_eff = dirichlet_patch(coarse_box, cal)
    assert E / 30e9 == pytest.approx(1.0, abs=0.012)
    assert nu_eff == pytest.approx(nu, abs=0.003)


@pytest.mark.parametrize("nu", [0.0, 0.1, 0.2, 0.25])
def test_patch_traction_free_uniaxial(fine_box, nu):
    """Uniaxial stress with free lateral faces (the issue asks E within 2 %, nu within
    0.02). Measured: E -1.43, -1.30, -1.10, -1.04 % and nu -0.0011, -0.0040, -0.0071,
    -0.0086 at nu 0, 0.1, 0.2, 0.25; asserted: E within 1.8 %, nu within 0.012."""
    cal = calibrate(Material(E=30e9, nu=nu), fine_box.points, fine_box.cells)
    E, nu_eff = uniaxial_patch(fine_box, cal)
    assert E / 30e9 == pytest.approx(1.0, abs=0.018)
    assert nu_eff == pytest.approx(nu, abs=0.012)


# ----------------------------------------------------------- 2D left unchanged
#: what calibrate() gives on tests/meshes.grid(6, 9, 0.01, 0.015, jitter 0.25, seed 7) for
#: each material and (plasticity, fracture) flags of _MATERIALS_2D, as fingerprints of its
#: fields (tests/data/calibration_2d.json, written by _record_calibration_2d). Until stop 17
#: this was a sha256 of the fields' bytes, recorded before tetrahedra were added; on a CPU
#: without AVX-512 (a Zen 3 EPYC) every one of the nine differed from the Zen 4 machine's,
#: the same code giving other roundings (numpy's arctan2 and cos, which the corner
#: angles take, run other loops on a CPU with AVX-512), so the fingerprints hold sums to
#: be met to 1e-12 instead of bytes. They were recorded from the code that met the hashes
#: on that machine.
CALIBRATION_2D = Path(__file__).parent / "data" / "calibration_2d.json"
_MATERIALS_2D = {
    # the calibration and bond law of that time: Cauchy-Born, bond flow (regularization
    # "cell" now defaults to the isotropic fit and cell flow, tests/test_isotropic.py)
    "cell_GF": dict(E=5.17e9, nu=0.2, eps_y=5.1e-4, eps_b=8.67e-4, G_F=20.0,
                    calibration="cauchy-born", plastic_flow="bond"),
    "cell_caseI": dict(E=30e9, nu=0.1, eps_y=1e-3, eps_b=2e-3, calibration="cauchy-born",
                       plastic_flow="bond"),
    "cell_ft_strain": dict(E=30e9, nu=0.25, plane="strain", G_F=40.0, f_t=3e6, thickness=0.02,
                           calibration="cauchy-born", plastic_flow="bond"),
    "paper_GF": dict(E=40e9, nu=0.2, rho=2400, thickness=0.01, G_F=45.0, regularization="paper"),
    "paper_caseI": dict(E=40e9, nu=0.0, regularization="paper"),
    "nofrac": dict(E=40e9, nu=1 / 3, eps_b=math.inf, calibration="cauchy-born"),
}
_FIELDS_2D = ("l0", "k", "eps_f", "theta0", "lam", "area", "node_mass", "eps_y", "eps_b", "alpha",
              "eps_theta", "snapback_cells", "crack_band_limit", "regularization", "kappa0", "s0",
              "band", "f_t", "c_tr", "c_1")
#: the (material, flags) cases fingerprinted
_MATERIALS_KEYS_2D = ("cell_GF-11", "cell_GF-00", "cell_caseI-10", "cell_ft_strain-11",
                      "cell_ft_strain-01", "paper_GF-11", "paper_GF-01", "paper_caseI-11",
                      "nofrac-11")


def _fingerprint(value):
    """Of an array: its shape, dtype, count of non-finite entries and, over the finite ones,
    the sum, a sum with fixed weights in [1, 2) (a change in any one entry shows) and the
    largest magnitude; integers and booleans exactly. Of anything else: its repr, or the
    float."""
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        out = {"shape": list(a.shape), "dtype": str(a.dtype)}
        if a.dtype.kind != "f":
            out["sha256"] = hashlib.sha256(a.tobytes()).hexdigest()
            return out
        flat = a.astype(np.float64).ravel()
        ok = np.isfinite(flat)
        w = 1.0 + np.random.default_rng(0).random(flat.size)
        out.update(inf=int(np.sum(flat == np.inf)), minus_inf=int(np.sum(flat == -np.inf)),
                   nan=int(np.isnan(flat).sum()),
                   sum=float(flat[ok].sum()), weighted=float((flat[ok] * w[ok]).sum()),
                   absmax=float(np.abs(flat[ok]).max()) if ok.any() else 0.0)
        return out
    if isinstance(value, float):
        return {"float": repr(value)}
    return {"repr": repr(value)}


def _calibrations_2d():
    mesh = grid(6, 9, 0.01, 0.015, jitter=0.25, seed=7)
    for key in _MATERIALS_KEYS_2D:
        name, flags = key.split("-")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = calibrate(Material(**_MATERIALS_2D[name]), mesh.points, np.asarray(mesh.cells),
                            plasticity=flags[0] == "1", fracture=flags[1] == "1")
        yield key, cal


def _record_calibration_2d():
    """Write CALIBRATION_2D from the code as it stands (only after a change meant to move it)."""
    import json
    data = {key: {f: _fingerprint(getattr(cal, f)) for f in _FIELDS_2D}
            for key, cal in _calibrations_2d()}
    CALIBRATION_2D.parent.mkdir(exist_ok=True)
    CALIBRATION_2D.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def _same(got, want, key):
    assert got.keys() == want.keys(), key
    for name, w in want.items():
        g = got[name]
        if name in ("sum", "weighted", "absmax"):
            assert g == pytest.approx(w, rel=1e-12, abs=1e-300), (key, name)
        elif name == "float":
            assert float(g) == pytest.approx(float(w), rel=1e-12, abs=1e-300), key
        else:
            assert g == w, (key, name)


def test_2d_calibration_is_unchanged():
    import json
    want = json.loads(CALIBRATION_2D.read_text())
    assert sorted(want) == sorted(_MATERIALS_KEYS_2D)
    for key, cal in _calibrations_2d():
        for f in _FIELDS_2D:
            _same(_fingerprint(getattr(cal, f)), want[key][f], f"{key} {f}")
    assert (cal.bulk_factor, cal.shear_factor) == (1.0, 1.0)


def test_cell_flow_constants_in_3d():
    """Cell flow on tetrahedra (the default with regularization "cell"): the homogeneous
    cell yields at eps_y, hardens linearly to the 3D lattice's peak (f_t = E s0 at the
    axial strain eps_pk of uniaxial_peak) and starts to soften there: kappa0 is the
    equivalent strain of that state, c_tr (eps_pk - 2 nu s0) + c_1 eps_pk."""
    from ti_swdvib.material import _cell_constants_3d
    mesh = box(0.01, 0.01, 0.01, 0.004)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3, alpha=0.2, G_F=40.0, f_t=3e6)
    cal = calibrate(mat, mesh.points, mesh.cells)
    eps_y, eps_b, f_t, band, s0, eps_pk = _cell_constants_3d(mat, True)
    assert cal.cell_flow and cal.f_t == pytest.approx(3e6, rel=1e-9)
    assert cal.eps_y == pytest.approx(eps_y, rel=1e-12) and s0 == pytest.approx(1e-4, rel=1e-9)
    assert cal.h_p == pytest.approx((s0 - eps_y) / (eps_pk - s0), rel=1e-12)
    c_tr, c_1 = cal.c_tr, cal.c_1
    assert cal.kappa0 == pytest.approx(c_tr * (eps_pk - 2 * 0.2 * s0) + c_1 * eps_pk, rel=1e-12)
    # the same state through the reference's 3D yield function: at the peak the cell is on
    # its yield surface (elastic strain s0 axially, -nu s0 laterally)
    gamma_pk = eps_pk - s0
    e = np.diag([s0, -0.2 * s0, -0.2 * s0])
    assert c_tr * np.trace(e) + c_1 * s0 == pytest.approx(eps_y + cal.h_p * gamma_pk, rel=1e-12)


def test_plastic_tensor_and_angles_of_tetrahedra():
    """The reference's 3D cell-flow geometry: the plastic tensor is recovered from its six
    bond projections, and the corners' plastic angle changes are the derivative of the
    corner angles under the strain (central differences)."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(20, 4, 3)) * 1e-3
    A = rng.normal(size=(20, 3, 3)) * 1e-4
    P = 0.5 * (A + A.transpose(0, 2, 1))
    proj = np.stack([np.einsum("ma,mab,mb->m", X[:, j] - X[:, i], P, X[:, j] - X[:, i])
                     / ((X[:, j] - X[:, i]) ** 2).sum(-1) for i, j in TETRAHEDRON.bond_nodes], 1)
    np.testing.assert_allclose(R.plastic_tensor(X, proj), P, rtol=0, atol=1e-12 * np.abs(P).max())
    h = 1e-4
    xp = X + h * np.einsum("mab,mnb->mna", P, X)
    xm = X - h * np.einsum("mab,mnb->mna", P, X)
    fd = (R.cell_angles(xp) - R.cell_angles(xm)) / (2 * h)
    np.testing.assert_allclose(R.plastic_angles(X, P), fd, rtol=0, atol=1e-7 * np.abs(fd).max())


if __name__ == "__main__" and sys.argv[1:] == ["--record-calibration-2d"]:
    _record_calibration_2d()
