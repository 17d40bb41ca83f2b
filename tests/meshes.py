"""Small meshes made without gmsh, for the physics tests (and the exact stable step)."""
import math

import numpy as np

from ti_swdvib.mesh import Mesh
from ti_swdvib.state import onset_applied


def tensor_cells(nx, ny):
    """(nx x ny x 2, 3) triangles of a tensor grid of (nx+1) x (ny+1) nodes numbered row by
    row, with alternating diagonals so the lattice is not biased."""
    cells = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, d = a + 1, a + nx + 1
            e = d + 1
            cells += [[a, b, e], [a, e, d]] if (i + j) % 2 == 0 else [[a, b, d], [b, e, d]]
    return np.array(cells)


def grid(nx, ny, width, height, jitter=0.0, seed=0):
    """Structured triangles of a width x height rectangle [m], interior nodes jittered by
    ``jitter`` times the spacing (alternating diagonals so the lattice is not biased)."""
    xs, ys = np.meshgrid(np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1))
    p = np.c_[xs.ravel(), ys.ravel()]
    rng = np.random.default_rng(seed)
    inner = (p[:, 0] > 0) & (p[:, 0] < width) & (p[:, 1] > 0) & (p[:, 1] < height)
    p[inner] += jitter * rng.uniform(-1, 1, (inner.sum(), 2)) * np.array([width / nx, height / ny])
    return Mesh(p, tensor_cells(nx, ny))


def random_cells(m, size=1e-2, seed=0):
    """m disjoint random triangles (each with its own 3 nodes), none too flat."""
    rng = np.random.default_rng(seed)
    pts, cells = [], []
    k = 0
    while len(cells) < m:
        c = rng.uniform(0, 1, 2) * size * 50
        tri = c + size * rng.uniform(-1, 1, (3, 2))
        d = np.roll(tri, -1, 0) - tri
        area = 0.5 * (d[0, 0] * d[1, 1] - d[0, 1] * d[1, 0])
        lmax = np.sqrt((d ** 2).sum(1)).max()
        if abs(area) < 0.1 * lmax ** 2:
            continue
        if area < 0:
            tri = tri[[0, 2, 1]]
        pts.append(tri)
        cells.append([k, k + 1, k + 2])
        k += 3
    return Mesh(np.concatenate(pts), np.array(cells))


def random_tets(m, size=1e-2, seed=0):
    """m disjoint random positive tetrahedra (each with its own 4 nodes), none too flat."""
    rng = np.random.default_rng(seed)
    pts, cells = [], []
    while len(cells) < m:
        c = rng.uniform(0, 1, 3) * size * 50
        tet = c + size * rng.uniform(-1, 1, (4, 3))
        vol = np.linalg.det(np.stack([tet[1] - tet[0], tet[2] - tet[0], tet[3] - tet[0]], 1)) / 6
        lmax = max(np.linalg.norm(tet[i] - tet[j]) for i in range(4) for j in range(i))
        if abs(vol) < 0.02 * lmax ** 3:
            continue
        if vol < 0:
            tet = tet[[0, 2, 1, 3]]
        k = 4 * len(cells)
        pts.append(tet)
        cells.append([k, k + 1, k + 2, k + 3])
    return Mesh(np.concatenate(pts), np.array(cells))


def fd_forces(sim, u0, h):
    """-dW/du (n, dim) of ``sim``'s stored energy at displacements u0 by central differences
    of step h [m] (set_displacements, so elastic effects only)."""
    def stored(u):
        sim.set_displacements(u)
        return sim.energies()["stored"]

    fd = np.zeros_like(u0)
    for i in range(u0.shape[0]):
        for d in range(u0.shape[1]):
            up, um = u0.copy(), u0.copy()
            up[i, d] += h
            um[i, d] -= h
            fd[i, d] = -(stored(up) - stored(um)) / (2 * h)
    sim.set_displacements(u0)
    return fd


def load_softening_case(sim, eps_p, alive, rng):
    """Loads into ``sim`` a state across every branch of regularization "cell": some cells
    dead, some softening (their bonds alive) with kappa, kappa_f and w0 drawn from ``rng``,
    plastic strains ``eps_p``, and displacements of strains ~1e-2 x 8e-3. Returns the
    alive masks, the softening state with the calibration's constants (the reference's
    ``soft``) and the displacements."""
    cal, cell, m = sim.cal, sim.cell, sim.n_cells
    bit = cell.softening_bit
    alive = np.where(rng.random(m) < 0.05, 0, alive | (rng.random(m) < 0.4) * bit)
    alive = np.where(alive & bit != 0, alive | cell.bond_mask, alive)  # bonds die with the cell
    k0 = cal.kappa0
    soft = {"kappa": np.where(alive & bit != 0, k0 * rng.uniform(1, 3, m), 0.0),
            "kappa_f": k0 * rng.uniform(1, 6, m), "w0": rng.uniform(0, 1e-3, m),
            "kappa0": k0, "s0": cal.s0, "band": cal.band, "c_tr": cal.c_tr, "c_1": cal.c_1,
            "onset": None if cal.onset is None else onset_applied(sim.points, sim.cells, cal.onset)}
    u = 8e-3 * 1e-2 * rng.normal(size=sim.points.shape)  # strains across all branches
    S = sim.state
    S.eps_p.from_numpy(eps_p)
    S.alive.from_numpy(alive.astype(np.int32))
    S.u.from_numpy(u)
    if sim.cell_flow:  # cell plastic flow: its hardening variable and plastic work too
        soft.update(cell_flow=True, h_p=cal.h_p, gamma_p=rng.uniform(0, 2e-4, m),
                    w_plastic=rng.uniform(0, 1e-3, m))
    for name in ("kappa", "kappa_f", "w0") + (("gamma_p", "w_plastic") if sim.cell_flow else ()):
        getattr(S, name).from_numpy(soft[name])
    return alive, soft, u


def stiffness_dt(sim) -> float:
    """Exact stable step 2/omega_max of the linearised lattice at rest (central differences
    of evaluate_forces; small meshes only). Leaves the simulation at rest."""
    n = sim.n_nodes
    K = np.zeros((2 * n, 2 * n))
    du = 1e-10
    for k in range(2 * n):
        u = np.zeros((n, 2))
        u.flat[k] = du
        sim.set_displacements(u)
        fp = sim.evaluate_forces()
        u.flat[k] = -du
        sim.set_displacements(u)
        fm = sim.evaluate_forces()
        K[:, k] = -(fp - fm).ravel() / (2 * du)
    sim.set_displacements(np.zeros((n, 2)))
    m = np.repeat(sim.cal.node_mass, 2)
    w2 = np.linalg.eigvalsh(0.5 * (K + K.T) / np.sqrt(m[:, None] * m[None, :])).max()
    return 2.0 / math.sqrt(w2)


def update_pass(sim):
    """The cell pass with state updates and its gather, as a step runs them: the parallel
    step kernel (Verlet.advance) without kick or work, which the set-up of a simulation
    made with serial_below=0 has compiled already (ForcePass.cell_pass(True) would compile
    the cell's code once more: ~15 s cold for a 3D effect set)."""
    sim.integrator.advance(sim.dt, 0.0, 0, 0, 0)


def pull(sim, speed):
    """Bottom held in y (its lowest-left node also in x), top edge driven in y at ``speed``
    [m/s]: the tension tests' load."""
    from ti_swdvib.loading import Velocity, edge_nodes
    X = sim.points
    sim.fix(edge_nodes(X, "bottom"), "y")
    sim.fix(np.argmin(X[:, 0] + X[:, 1]), "x")
    sim.prescribe(edge_nodes(X, "top"), Velocity(speed), components="y")
    return sim
