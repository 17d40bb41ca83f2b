"""The lattice's own strain concentration per cell (onset "corrected", docs/physics.md).

A triangle the isotropic fit cannot make isotropic with non-negative stiffnesses (a flat
one, a quarter of the cells of a coarse gmsh mesh) is a little anisotropic, and under a
uniform load it and its neighbours strain up to 5-12 % more than the mean. With the cell
onset of softening those cells reach the peak first and the lattice's strength falls
short of f_t (0.97 f_t at h = 4 and 3 mm). A continuum body loaded by a uniform stress on
all its surfaces (holes and slits included) strains uniformly, so whatever strain a cell
has beyond the mean in the lattice under that load is the lattice's artefact, not the
body's. Each cell's concentration A (E_cell = A E_mean, 3 x 3 on (E00, E11, E01)) is
measured at set-up from the three uniform stress states, and the onset of softening reads
the cell's strain through A^-1: the artefact is taken out, and what a notch, a crack or a
support concentrates (which is not in these loads) is kept. Tetrahedra (6 x 6 A) are far
more anisotropic (A's equivalent strain up to 2.8 x the mean) and read the smaller of E and
A^-1 E (forces._read_3d, docs/physics_3d.md section 7).

The linear lattice is the constant-strain element of each cell with the stiffness of its
bonds (k l0^2 along P_e) and corners (lambda along G_c), as in the isotropic fit
(``isotropic``; here for tetrahedra too).
Solved by conjugate gradients (Jacobi) from the uniform strain, which the lattice's
heterogeneity disturbs only near the misfit cells.
"""
from __future__ import annotations

import contextlib
import hashlib

import numpy as np

from .cells import TENSOR_PAIRS
from .isotropic import _rotation_gradient
from .lru import LRU


#: relative residual at which the conjugate gradients stop: A to ~2e-4 (against a solve to
#: 1e-10: 1.5e-5 on the 11,626-cell rectangle, 1.2e-4 on rock_tension's 3,376-cell mesh,
#: 1.9e-4 on three_point_bending's 7,760 cells graded from 0.1 to 5 mm; 1e-4 left 1.5e-3
#: there, a fixed 100 iterations 3.7e-2)
TOLERANCE = 1e-5
#: and the most iterations they take (from the uniform strain of the mean stiffness the
#: residual is local, so they stop long before: ~150-450 on those meshes)
MAX_ITERATIONS = 5000
#: meshes of more nodes than this add a coarse correction to the CG's Jacobi
#: preconditioner (``_coarse``): with Jacobi alone the iterations grow with the mesh
#: (1,428 at 250,000 cells, 67 s), with it they stay near a hundred (114 there, 13 s)
COARSE_ABOVE_NODES = 20_000
#: the coarse space: the rigid motions of boxes of about this many nodes, and at most
#: COARSE_BOXES boxes (its dense pseudo-inverse grows as their cube)
COARSE_BOX_NODES = 400
COARSE_BOXES = 800
#: corrections kept per process (``onset_correction``)
CACHE_SIZE = 8
_cache = LRU(CACHE_SIZE)
#: the last solve's iterations and coarse boxes (0: Jacobi alone), for reports and tests
last_solve = {"iterations": 0, "boxes": 0}


def _pairs(dim):
    """The strain components (a, b) of a cell's strain vector: (E00, E11, E01) of a
    triangle, (E00, E11, E22, E01, E02, E12) of a tetrahedron."""
    return TENSOR_PAIRS[dim]


def _vector(T):
    """(..., S) the work-conjugate vector of symmetric tensors T (..., dim, dim): T : E =
    v . (E00, E11, ..., E01, ...) (off-diagonal entries twice)."""
    return np.stack([T[..., a, b] * (1.0 if a == b else 2.0) for a, b in _pairs(T.shape[-1])],
                    -1)


def _gradients(x):
    """(m, NV, dim) gradients [1/m] of the linear shape functions of cells x (m, NV, dim)."""
    J = np.stack([x[:, q] - x[:, 0] for q in range(1, x.shape[1])], 2)  # columns: edges
    Ji = np.linalg.inv(J)  # rows: grad N_1 ... grad N_dim
    g = np.zeros(x.shape)
    g[:, 1:] = Ji
    g[:, 0] = -Ji.sum(1)
    return g


def _strain_operator(g):
    """(m, S, NV dim) B: the strain vector (``_pairs``) of a cell from its nodal
    displacements (u0x, u0y, [u0z,] u1x, ...)."""
    m, NV, dim = g.shape
    B = np.zeros((m, len(_pairs(dim)), NV * dim))
    for q, (a, b) in enumerate(_pairs(dim)):
        B[:, q, a::dim] += 0.5 * g[:, :, b]
        B[:, q, b::dim] += 0.5 * g[:, :, a]
    return B


def _directions(x):
    """(m, NB + NC, S) the bond strains and corner angle changes of cells x per unit
    strain component (the rank-one terms of the cell's stiffness)."""
    from .cells import for_dim

    dim = x.shape[-1]
    cell = for_dim(dim)
    out = []
    for i, j in cell.bond_nodes:
        d = x[:, j] - x[:, i]
        n = d / np.linalg.norm(d, axis=1)[:, None]
        out.append(_vector(n[:, :, None] * n[:, None, :]))
    for I, J, K in cell.corner_nodes:
        a, b = x[:, J] - x[:, I], x[:, K] - x[:, I]
        if dim == 2:  # the signed angle: the rotation of b less that of a
            T = _rotation_gradient(b) - _rotation_gradient(a)
        else:  # the unsigned angle (physics/flow.corner_change_3d)
            ab = 0.5 * (a[:, :, None] * b[:, None, :] + b[:, :, None] * a[:, None, :])
            aa = a[:, :, None] * a[:, None, :] / (a * a).sum(1)[:, None, None]
            bb = b[:, :, None] * b[:, None, :] / (b * b).sum(1)[:, None, None]
            T = -(2.0 * ab - (a * b).sum(1)[:, None, None] * (aa + bb)) \
                / np.linalg.norm(np.cross(a, b), axis=1)[:, None, None]
        out.append(_vector(T))
    return np.stack(out, 1)


def cell_stiffness(x, k, l0, lam):
    """(m, S, S) stiffness [J] of each cell on its strain vector (``_pairs``): the energy of
    a uniform small strain E is E . D E / 2 (bonds 1/2 k l0^2 eps_e^2, corners 1/2 lambda
    dtheta_c^2). x (m, NV, dim) [m], k, l0 (m, NB), lam (m,) or (m, NC) per corner."""
    V = _directions(x)
    NC = V.shape[1] - k.shape[1]
    lam = np.broadcast_to(np.asarray(lam, float).reshape(len(x), -1), (len(x), NC))
    w = np.concatenate([k * l0 * l0, lam], 1)
    return np.einsum("mi,mia,mib->mab", w, V, V)


def _boundary_facets(points, cells):
    """(facets (k, NV - 1) node ids, outward normals (k, dim) [m in 2D, m^2 in 3D]) of
    every boundary facet of the mesh (an edge or face of one cell only), away from the
    cell's other node."""
    NV = cells.shape[1]
    facets = np.concatenate([np.delete(cells, q, axis=1) for q in range(NV)])
    other = np.concatenate([cells[:, q] for q in range(NV)])
    _, inverse, count = np.unique(np.sort(facets, 1), axis=0, return_inverse=True,
                                  return_counts=True)
    on = count[inverse.ravel()] == 1
    f, opp = facets[on], other[on]
    p = points[f]
    if NV == 3:
        t = p[:, 1] - p[:, 0]
        n = np.stack([t[:, 1], -t[:, 0]], 1)  # |n| = edge length
    else:
        n = 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # |n| = face area
    n[((points[opp] - p.mean(1)) * n).sum(1) > 0] *= -1.0
    return f, n


def _boundary_loads(points, cells, sigma, facets=None):
    """(n, dim) nodal forces [N, per unit thickness in 2D] of the uniform stress sigma
    (dim, dim) [Pa] on every boundary facet of the mesh (``_boundary_facets``), shared
    equally by the facet's nodes."""
    f, n = _boundary_facets(points, cells) if facets is None else facets
    F = n @ sigma.T / f.shape[1]
    out = np.zeros(points.shape)
    for a in range(f.shape[1]):
        np.add.at(out, f[:, a], F)
    return out


_identity = {"on": False}


@contextlib.contextmanager
def identity_for_timing():
    """Within it ``onset_correction`` hands out identity matrices and solves nothing: for
    the speed bench's large meshes, whose step reads and applies A^-1 the same whatever
    its values, and whose solve (13 s at 250,000 cells and 81 s at 1,000,000 with the
    coarse correction on a 2-core VM, growing with the mesh) would take much of a GPU
    machine's time. Never for a run's results."""
    old = _identity["on"]
    _identity["on"] = True
    try:
        yield
    finally:
        _identity["on"] = old


def onset_correction(points, cells, k, l0, lam):
    """(m, 3, 3) A^-1 of each triangle (``concentration``), the matrix its yield and
    softening criteria apply to its strain (E00, E11, E01). The last few are kept per
    process (``CACHE_SIZE``), keyed on the geometry and the stiffnesses relative to their
    largest, so the calibrations of one mesh (any E) solve once."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if _identity["on"]:
        S = 3 if cells.shape[1] == 3 else 6
        return np.broadcast_to(np.eye(S), (len(cells), S, S)).copy()
    k, l0 = np.asarray(k, float), np.asarray(l0, float)
    lam = np.asarray(lam, float).reshape(len(cells), -1)
    # A does not change with a common factor of the stiffnesses: solved with them over
    # their largest, rounded to 12 decimals, so that materials that differ only in E (whose
    # fits differ in the last bits) get the same bits and share the solve
    scale = float(np.abs(k * l0 * l0).max()) or 1.0
    kl2 = np.round(k * l0 * l0 / scale, 12)
    lam_rel = np.round(lam / scale, 12)
    h = hashlib.sha1()
    for a in (points, cells, kl2, lam_rel):
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(str(a.shape).encode())
    key = h.hexdigest()
    hit = _cache.get(key)
    if hit is None:
        S = 3 if cells.shape[1] == 3 else 6
        with np.errstate(all="ignore"):
            try:
                A = concentration(points, cells, kl2, np.ones_like(l0), lam_rel)
            except np.linalg.LinAlgError:  # no mean strain to refer to (a degenerate mesh)
                A = np.broadcast_to(np.eye(S), (len(cells), S, S)).copy()
            # a cell whose concentration is not a well-posed strain map (a degenerate
            # mesh: a cell without stiffness, a part that does not strain) reads its own
            ok = np.isfinite(A).all((1, 2))
            ok[ok] &= np.linalg.cond(A[ok]) < 1e3
            A[~ok] = np.eye(S)
            hit = np.linalg.inv(A)
        _cache.put(key, hit)
    return hit.copy()


def concentration(points, cells, k, l0, lam):
    """(m, S, S) strain concentration A of each cell (E_cell = A E_mean on the strain vector
    of ``_pairs``: S = 3 for triangles, 6 for tetrahedra) of the linear lattice (bond
    stiffnesses k (m, NB) [N/m] of reference lengths l0 [m], corner stiffnesses lam (m,) or
    (m, NC) [J/rad^2]) loaded by the S uniform stress states on its whole boundary, E_mean
    the volume-weighted mean strain of each."""
    points, cells = np.asarray(points, float), np.asarray(cells)
    dim = cells.shape[1] - 1
    points = points[:, :dim]
    x = points[cells]
    m, n = len(cells), len(points)
    B = _strain_operator(_gradients(x))
    D = cell_stiffness(x, k, l0, lam)
    Ke = B.transpose(0, 2, 1) @ D @ B
    dof = (dim * cells[:, :, None] + np.arange(dim)).reshape(m, -1)
    J = np.stack([x[:, q] - x[:, 0] for q in range(1, dim + 1)], 2)
    volume = np.abs(np.linalg.det(J)) / (2.0 if dim == 2 else 6.0)
    # the start: the uniform strain of the lattice's mean stiffness (Voigt), whose
    # residual is only where a cell is stiffer or softer than the mean, so the solve has
    # local work to do and no load to carry across the body
    D_mean = D.sum(0) / volume.sum()
    pairs = _pairs(dim)
    facets = _boundary_facets(points, cells)
    f = np.zeros((dim * n, len(pairs)))
    u0 = np.zeros((dim * n, len(pairs)))
    for q, (a, b) in enumerate(pairs):
        sigma = np.zeros((dim, dim))
        sigma[a, b] = sigma[b, a] = 1.0
        f[:, q] = _boundary_loads(points, cells, sigma, facets).ravel()
        e0 = np.linalg.solve(D_mean, _vector(sigma))  # the work conjugate of E01 is 2 s01
        H = np.zeros((dim, dim))
        for r, (c, d) in enumerate(pairs):
            H[c, d] = H[d, c] = e0[r]
        u0[:, q] = ((points - points.mean(0)) @ H.T).ravel()
    coarse = _coarse(Ke, dof, points) if n > COARSE_ABOVE_NODES else None
    u = _solve(Ke, dof, f, u0, coarse)
    Ec = B @ u[dof]                                  # (m, S components, S loads)
    Em = np.einsum("m,miq->iq", volume, Ec) / volume.sum()
    return Ec @ np.linalg.inv(Em)


def _coarse(Ke, dof, points):
    """A coarse correction for ``_solve``: the rigid motions (translations and rotations:
    3 in 2D, 6 in 3D) of boxes of about COARSE_BOX_NODES nodes (at most COARSE_BOXES), as
    the function r -> Z E^+ Z^T r with E = Z^T K Z assembled from the cells' stiffnesses.
    E^+ is the pseudo-inverse: the boxes' motions together hold the whole body's, which no
    load resists (nothing is held)."""
    n_nodes, dim = points.shape
    nm = 3 if dim == 2 else 6
    lo, hi = points.min(0), points.max(0)
    ext = np.maximum(hi - lo, 1e-300)
    boxes = int(min(COARSE_BOXES, max(1, n_nodes // COARSE_BOX_NODES)))
    side = (np.prod(ext) / boxes) ** (1.0 / dim)
    per_axis = np.maximum(1, np.round(ext / side)).astype(np.int64)
    index = np.minimum((per_axis * (points - lo) / ext).astype(np.int64), per_axis - 1)
    box = np.ravel_multi_index(tuple(index.T), tuple(per_axis))
    S = int(np.prod(per_axis))
    count = np.maximum(np.bincount(box, minlength=S), 1)
    centre = np.stack([np.bincount(box, points[:, a], minlength=S) / count
                       for a in range(dim)], 1)
    rel = (points - centre[box]) / float((ext / per_axis).max())  # rotations of order 1
    Zn = np.zeros((n_nodes, dim, nm))  # per node and component: the motions of its box
    for a in range(dim):
        Zn[:, a, a] = 1.0
    if dim == 2:
        Zn[:, 0, 2], Zn[:, 1, 2] = -rel[:, 1], rel[:, 0]
    else:  # about x, y and z
        Zn[:, 1, 3], Zn[:, 2, 3] = -rel[:, 2], rel[:, 1]
        Zn[:, 0, 4], Zn[:, 2, 4] = rel[:, 2], -rel[:, 0]
        Zn[:, 0, 5], Zn[:, 1, 5] = -rel[:, 1], rel[:, 0]
    nodes = dof[:, ::dim] // dim
    N = nm * S
    E = np.zeros(N * N)
    for a in range(nodes.shape[1]):
        for b in range(nodes.shape[1]):
            M = np.einsum("mdi,mde,mej->mij", Zn[nodes[:, a]],
                          Ke[:, dim * a:dim * a + dim, dim * b:dim * b + dim], Zn[nodes[:, b]])
            row = nm * box[nodes[:, a]][:, None, None] + np.arange(nm)[None, :, None]
            col = nm * box[nodes[:, b]][:, None, None] + np.arange(nm)[None, None, :]
            E += np.bincount((row * N + col).ravel(), M.ravel(), minlength=N * N)
    E = E.reshape(N, N)
    w, V = np.linalg.eigh(0.5 * (E + E.T))
    keep = w > 1e-10 * w.max()
    E_plus = (V[:, keep] / w[keep]) @ V[:, keep].T

    def correct(r):
        q = r.shape[1]
        rn = r.reshape(n_nodes, dim, q)
        val = np.einsum("ndj,ndq->njq", Zn, rn).reshape(n_nodes, nm * q)
        idx = box[:, None] * (nm * q) + np.arange(nm * q)[None, :]
        zt = np.bincount(idx.ravel(), val.ravel(), minlength=S * nm * q).reshape(N, q)
        y = (E_plus @ zt).reshape(S, nm, q)[box]
        return np.einsum("ndj,njq->ndq", Zn, y).reshape(dim * n_nodes, q)

    correct.boxes = S
    return correct


def _solve(Ke, dof, f, u0, coarse=None):
    """u (N, q) with K u = f (N, q), by preconditioned conjugate gradients from u0, the q
    load cases side by side: Jacobi, plus ``coarse`` (``_coarse``) where given. No node is
    held: the loads are self-equilibrated (a uniform stress on a closed boundary), so the
    iterates stay off the rigid motions; a node no stiff cell touches stays at u0."""
    n, q = f.shape
    m, d = dof.shape
    flat = np.repeat(dof.ravel(), q) * q + np.tile(np.arange(q), dof.size)

    def K(u):
        # the gather through flat indices: a quarter of the time of u[dof] (row indexing)
        ue = u.ravel().take(flat).reshape(m, d, q)
        return np.bincount(flat, (Ke @ ue).ravel(), minlength=n * q).reshape(n, q)

    def dot(a, b):
        return np.einsum("ij,ij->j", a, b)

    diag = np.bincount(dof.ravel(), np.einsum("mii->mi", Ke).ravel(), minlength=n)
    free = diag > 0
    # zero on the nodes no stiff cell touches; the usual case has none (x 1.0 changes no bit)
    if free.all():
        def on_free(v):
            return v
    else:
        mask = free.astype(float)[:, None]

        def on_free(v):
            return mask * v
    with np.errstate(divide="ignore"):
        Mi = np.where(free, 1.0 / diag, 0.0)[:, None]

    def precondition(r):
        if coarse is None:
            return Mi * r
        return on_free(Mi * r + coarse(r))

    u = u0.copy()
    r = on_free(f - K(u))
    z = precondition(r)
    p = z.copy()
    rz = dot(r, z)
    f_free = on_free(f)
    scale = np.sqrt(dot(f_free, f_free))
    scale[scale == 0] = 1.0
    it = 0
    for it in range(MAX_ITERATIONS):
        if np.all(np.sqrt(dot(r, r)) <= TOLERANCE * scale):
            break
        Ap = on_free(K(p))
        pAp = dot(p, Ap)
        alpha = np.divide(rz, pAp, out=np.zeros_like(rz), where=pAp > 0)
        u += alpha * p
        r -= alpha * Ap
        z = precondition(r)
        rz, rz_old = dot(r, z), rz
        p = z + np.divide(rz, rz_old, out=np.zeros_like(rz), where=rz_old > 0) * p
    last_solve.update(iterations=it, boxes=getattr(coarse, "boxes", 0))
    return u
