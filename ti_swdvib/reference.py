"""The SW-DVIB cell physics written plainly in numpy: the reference the Taichi kernels are
tested against, and the baseline of the speed benchmark.

Conventions shared with the kernels (ti_swdvib/physics), from the cell type
(ti_swdvib/cells.py) of the node coordinates: x (m, 3, 2) are triangles, x (m, 4, 3)
tetrahedra:
- triangle cell, counter-clockwise local nodes 0, 1, 2; bond e joins local nodes e and
  (e+1) % 3; corner i sits at local node i between a = x[i+1] - x[i] and
  b = x[i+2] - x[i], theta = atan2(a x b, a . b) (signed); its bonds are e = i and
  e = (i+2) % 3;
- tetrahedron, positively oriented local nodes 0..3, the 6 bonds and 12 corners of
  cells.TETRAHEDRON, theta = atan2(|a x b|, a . b) in [0, pi] (docs/physics_3d.md);
- strain eps = (l - l0) / l0;
- ``alive`` is a bit mask per cell: bit e for bond e, bit NB + i for corner i, and the
  softening bit after them;
- lam is per cell (m,) or per corner (m, NC).
Bond forces are in units of k l0 times a strain ("g"), energies of k l0^2 times strain^2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .cells import TRIANGLE as CELL
from .cells import bond_projections, for_dim
from .concentration import _pairs

NV, NB, NC = CELL.NV, CELL.NB, CELL.NC  # nodes, bonds, corners per cell
BOND_NODES = CELL.bond_nodes
CORNER_NODES = CELL.corner_nodes  # (I, J, K)
CORNER_BONDS = CELL.corner_bonds
ALL_ALIVE = CELL.all_alive
#: set once a cell has started to soften (regularization "cell"); not part of ALL_ALIVE
SOFTENING_BIT = CELL.softening_bit


def _cell(x):
    """The cell type of node coordinates x (..., NV, dim)."""
    return for_dim(np.shape(x)[-1])


@dataclass(frozen=True)
class BondLaw:
    """Constants of the piecewise-linear bond law (eps_y = eps_b when plasticity is off)."""

    eps_y: float
    eps_b: float
    alpha: float
    plasticity: bool = True
    fracture: bool = True

    @property
    def eps_hat(self):
        return self.eps_y + self.alpha * (self.eps_b - self.eps_y)


def envelope(eps, eps_f, law: BondLaw):
    """Tensile force envelope g(eps) (force = k l0 g), for eps below eps_f."""
    eps = np.asarray(eps, float)
    g = eps.copy()
    if law.plasticity or law.fracture:
        hard = law.eps_y + law.alpha * (eps - law.eps_y)
        g = np.where(eps > law.eps_y, hard, g)
    if law.fracture:
        with np.errstate(invalid="ignore", divide="ignore"):
            soft = law.eps_hat * (eps_f - eps) / (eps_f - law.eps_b)
        g = np.where(eps > law.eps_b, soft, g)
    return g


def bond_update(eps, eps_p, alive, eps_f, law: BondLaw, update=True):
    """Return mapping of one step: (g, eps_p_new, alive_new) for arrays of bonds.

    Elastic about eps_p; the force is capped by the envelope (hardening, softening), the
    bond breaks for good at eps >= eps_f; compression is elastic.
    """
    eps = np.asarray(eps, float)
    eps_p = np.asarray(eps_p, float).copy()
    alive = np.asarray(alive, bool).copy()
    newly = np.zeros_like(alive)
    if law.fracture and update:
        newly = alive & (eps >= eps_f)
        alive &= ~newly
        eps_p = np.where(newly, eps_f, eps_p)  # a broken bond keeps eps_p = eps_f
    if law.plasticity or law.fracture:
        trial = eps - eps_p
        env = envelope(eps, eps_f, law)
        yielding = trial > env
        g = np.where(yielding, env, trial)
        if update:
            eps_p = np.where(yielding & alive, eps - env, eps_p)
    else:
        g = eps.copy()
    g = np.where(alive, g, 0.0)
    return g, eps_p, alive


def bond_dissipation(eps_p, alive, eps_f, law: BondLaw):
    """(plastic, fracture) dissipated energy of bonds in units of k l0^2 (strain^2).

    Exact for the piecewise-linear law: the area between the envelope and the elastic
    unloading line through the bond's current plastic strain.
    """
    eps_p = np.asarray(eps_p, float)
    alive = np.asarray(alive, bool)
    ey, eb, a = law.eps_y, law.eps_b, law.alpha
    P_b = (1.0 - a) * (eb - ey) if math.isfinite(eb) else math.inf
    ph = np.minimum(eps_p, P_b)
    # hardening: force rises from eps_y to g while eps_p goes 0 -> ph
    g_h = ey + a * ph / (1.0 - a)
    plastic = ph * (ey + g_h) * 0.5
    frac = np.zeros_like(eps_p)
    if law.fracture and math.isfinite(eb):
        e_hat = law.eps_hat
        ps = np.where(alive, eps_p, eps_f)
        with np.errstate(invalid="ignore", divide="ignore"):
            g_s = e_hat * (eps_f - ps) / (eps_f - P_b)
        g_s = np.where(ps > P_b, g_s, e_hat)
        frac = np.where(ps > P_b, (ps - P_b) * (e_hat + g_s) * 0.5, 0.0)
    return plastic, frac


def equivalent_strain(X, x, c_tr, c_1, onset=None, factor=False):
    """Equivalent strain of the softening onset (physics/softening.py) [-] and the
    principal direction (m,dim) of cells with reference nodes X and current nodes x
    (m,NV,dim): c_tr tr(E) + c_1 E1 of the Green strain E as the criteria read it
    (``read_strain`` with ``onset``, the Calibration's correction, where given); with
    ``factor`` also the band width's factor (m,) of read_strain."""
    dim = X.shape[-1]
    E, f = read_strain(green_strain(X, x), onset, c_tr, c_1)
    w, v = np.linalg.eigh(E)
    tr = w[:, 0] + w[:, 1] if dim == 2 else w[:, 0] + w[:, 1] + w[:, 2]
    out = (c_tr * tr + c_1 * w[:, -1], v[:, :, -1])
    return out + (f,) if factor else out


def green_strain(X, x):
    """Green strain (m,dim,dim) of cells with reference nodes X and current nodes x."""
    dim = X.shape[-1]
    Dm = np.stack([X[:, q] - X[:, 0] for q in range(1, dim + 1)], -1)  # reference edges
    Du = np.stack([x[:, q] - X[:, q] - (x[:, 0] - X[:, 0]) for q in range(1, dim + 1)], -1)
    H = Du @ np.linalg.inv(Dm)
    return 0.5 * (H + np.swapaxes(H, 1, 2) + np.swapaxes(H, 1, 2) @ H)


def read_strain(E, onset, c_tr, c_1):
    """(strain tensors (m,dim,dim) of cells as their criteria read them, the factor (m,)
    their band width is taken times at the onset), from their Green strains E with
    ``onset`` (m,S,S) the Calibration's A^-1 on (E00, E11, E01) or (E00, E11, E22, E01,
    E02, E12) (forces._corrected, forces._read_3d). Triangles: A^-1 E, factor 1.
    Tetrahedra: the one of E and A^-1 E with the smaller equivalent strain c_tr tr + c_1 E1,
    and kappa(E) / kappa(A^-1 E) where it is A^-1 E (1 elsewhere). E itself, factor 1,
    where onset is None."""
    E = np.asarray(E, float)
    f = np.ones(len(E))
    if onset is None:
        return E, f
    dim = E.shape[-1]
    pairs = _pairs(dim)
    v = np.einsum("mij,mj->mi", np.asarray(onset, float),
                  np.stack([E[:, a, b] for a, b in pairs], 1))
    Ec = np.zeros_like(E)
    for q, (a, b) in enumerate(pairs):
        Ec[:, a, b] = Ec[:, b, a] = v[:, q]
    if dim == 2:
        return Ec, f

    def kappa(T):
        w = np.linalg.eigvalsh(T)
        return c_tr * w.sum(-1) + c_1 * w[:, -1]

    kl, kc = kappa(E), kappa(Ec)
    take = kc < kl
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(take & (kc > 0.0), kl / kc, 1.0)
    return np.where(take[:, None, None], Ec, E), f


def plastic_tensor(X, eps_p):
    """Plastic strain tensors (m,dim,dim) of cells (reference nodes X (m,NV,dim)) whose
    bonds have the plastic strains eps_p (m,NB): d_e . P . d_e / |d_e|^2 = eps_p_e (3 bonds
    span the symmetric 2 x 2 tensors, a tetrahedron's 6 the 3 x 3 ones)."""
    dim = X.shape[-1]
    pairs = _pairs(dim)
    p = np.linalg.solve(bond_projections(X), np.asarray(eps_p, float)[..., None])[..., 0]
    P = np.zeros((len(p), dim, dim))
    for q, (a, b) in enumerate(pairs):
        P[:, a, b] = P[:, b, a] = p[:, q]
    return P


def plastic_angles(X, P):
    """Angle changes (m,NC) [rad] the strain tensors P (m,dim,dim) give the corners of
    cells X. Triangles: the rotation (d x P d) / |d|^2 of the edge I->K less that of I->J.
    Tetrahedra (unsigned angles): the linearised change of theta = acos(a.b / |a||b|),
    -(2 a.P.b - a.b (a.P.a / |a|^2 + b.P.b / |b|^2)) / |a x b|."""
    def quad(u, v):
        return np.einsum("ma,mab,mb->m", u, P, v)

    if X.shape[-1] == 3:
        out = []
        for I, J, K in _cell(X).corner_nodes:
            a, b = X[:, J] - X[:, I], X[:, K] - X[:, I]
            out.append(-(2.0 * quad(a, b) - (a * b).sum(-1) * (quad(a, a) / (a ** 2).sum(-1)
                                                                + quad(b, b) / (b ** 2).sum(-1)))
                       / np.sqrt((np.cross(a, b) ** 2).sum(-1)))
        return np.stack(out, 1)

    def rot(d):
        Pd = np.einsum("mab,mb->ma", P, d)
        return (d[:, 0] * Pd[:, 1] - d[:, 1] * Pd[:, 0]) / (d ** 2).sum(-1)
    return np.stack([rot(X[:, K] - X[:, I]) - rot(X[:, J] - X[:, I])
                     for I, J, K in _cell(X).corner_nodes], 1)


def cell_flow(X, x, l0, k, eps_p, gamma, alive, theta0, lam, eps_y, h_p, c_tr, c_1,
              angles=True, onset=None):
    """One step of cell plastic flow (physics/flow.py) of triangles or tetrahedra: (eps_p
    (m,NB) the bonds' plastic strains after it, gamma (m,), dgamma (m,), the work it
    dissipated (m,) [J]). Rankine on the elastic Green strain (the strain read through
    ``onset``, as equivalent_strain) with linear hardening, flow dgamma n n."""
    P = plastic_tensor(X, eps_p)
    w, v = np.linalg.eigh(read_strain(green_strain(X, x), onset, c_tr, c_1)[0] - P)
    kap = c_tr * w.sum(-1) + c_1 * w[:, -1]
    n = v[:, :, -1]
    dg = np.maximum(kap - (eps_y + h_p * gamma), 0.0) / (c_tr + c_1 + h_p)
    cell = _cell(x)
    s, S = np.zeros(len(x)), np.zeros(len(x))
    pn = np.zeros_like(eps_p)
    for e, (i, j) in enumerate(cell.bond_nodes):
        d = X[:, j] - X[:, i]
        pn[:, e] = (d * n).sum(-1) ** 2 / (d ** 2).sum(-1)
        eps = np.sqrt(((x[:, j] - x[:, i]) ** 2).sum(-1)) / l0[:, e] - 1.0
        kl2 = k[:, e] * l0[:, e] ** 2
        s += kl2 * (eps - eps_p[:, e]) * pn[:, e]
        S += kl2 * pn[:, e] ** 2
    if angles:
        nn = n[:, :, None] * n[:, None, :]
        gn = plastic_angles(X, nn)
        dth = _wrap(cell_angles(x) - theta0 - plastic_angles(X, P))
        for c in range(cell.NC):
            on = alive & (1 << (cell.NB + c)) != 0
            s += np.where(on, _lam(lam, c) * dth[:, c] * gn[:, c], 0.0)
            S += np.where(on, _lam(lam, c) * gn[:, c] ** 2, 0.0)
    return eps_p + dg[:, None] * pn, gamma + dg, dg, dg * (s - 0.5 * dg * S)


def cell_width(X, n):
    """Width [m] of cells (reference nodes X (m,NV,dim)) along unit directions n (m,dim)."""
    p = np.einsum("mad,md->ma", X - X[:, :1], n)
    return p.max(1) - p.min(1)


def closure(el, delta):
    """Compression-only response of a cracked bond (physics/softening.closure): (force,
    energy) in strain units."""
    x = -np.asarray(el, float)
    c = np.where(x <= 0, 0.0, np.where(x < delta, -x * x / (2 * delta), -(x - 0.5 * delta)))
    C = np.where(x <= 0, 0.0, np.where(x < delta, x ** 3 / (6 * delta),
                                       0.5 * x * x - 0.5 * delta * x + delta ** 2 / 6))
    return c, C


def softening_factor(kappa, kappa_f, kappa0, s0):
    """1 - D of cell softening (physics/softening.py): 1 up to kappa0, 0 from kappa_f."""
    kappa = np.asarray(kappa, float)
    kappa_f = np.broadcast_to(np.asarray(kappa_f, float), kappa.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = s0 * (kappa_f - kappa) / ((kappa_f - kappa0) * (s0 + kappa - kappa0))
    return np.where(kappa <= kappa0, 1.0, np.where(kappa < kappa_f, r, 0.0))


def _wrap(d):
    return np.where(d > np.pi, d - 2 * np.pi, np.where(d < -np.pi, d + 2 * np.pi, d))


def _normal(c, a):
    """Unit normals (m,3) of the corner planes with normal vectors c = a x b (m,3). Where a
    and b are parallel (c = 0: theta exactly 0 or pi) theta = atan2(|a x b|, a . b) has a
    cone point, and any unit vector normal to a gives a valid (sub)gradient: the cross
    product of a with the coordinate axis least aligned with it is taken there."""
    s = np.sqrt((c ** 2).sum(-1))
    flat = s <= 1e-300
    if np.any(flat):
        axis = np.eye(3)[np.argmin(np.abs(a), axis=-1)]
        c = np.where(flat[:, None], np.cross(a, axis), c)
        s = np.sqrt((c ** 2).sum(-1))
    return c / s[:, None]


def corner_gradient(a, b):
    """Angle of corners with edges a, b (m,dim), and the vectors vJ, vK with
    d theta / d x_J = vJ / |a|^2, d theta / d x_K = vK / |b|^2. 2D: signed
    atan2(a x b, a . b), vJ = (a_y, -a_x), vK = (-b_y, b_x). 3D: atan2(|a x b|, a . b) in
    [0, pi], vJ = a x n, vK = n x b with n the unit normal of a x b (docs/physics_3d.md)."""
    if a.shape[-1] == 2:
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        return (np.arctan2(cross, (a * b).sum(-1)), np.stack([a[:, 1], -a[:, 0]], -1),
                np.stack([-b[:, 1], b[:, 0]], -1))
    c = np.cross(a, b)
    n = _normal(c, a)
    return np.arctan2(np.sqrt((c ** 2).sum(-1)), (a * b).sum(-1)), np.cross(a, n), np.cross(n, b)


def _lam(lam, c):
    """lam of corner c: per cell (m,) or per corner (m, NC)."""
    return lam if np.ndim(lam) == 1 else lam[:, c]


def _corners(x, f, alive, theta0, lam, eps_theta, check, scale=1.0, limit0=None):
    """Add the corner forces of cells at x (m,NV,dim) into f, each torque scaled by ``scale``
    (1 - D of cell softening); with ``check`` a corner fails for good once a bond of its
    is broken or |dtheta| > eps_theta limit0 (limit0: the reference angles, theta0 unless
    the corners act about shifted angles). Returns (alive, released energy [J], the
    unscaled energy of the corners still acting [J])."""
    cell = _cell(x)
    limit0 = theta0 if limit0 is None else limit0
    released = np.zeros(x.shape[0])
    w = np.zeros(x.shape[0])
    for c, (I, J, K) in enumerate(cell.corner_nodes):
        a = x[:, J] - x[:, I]
        b = x[:, K] - x[:, I]
        theta, vJ, vK = corner_gradient(a, b)
        dth = _wrap(theta - theta0[:, c])
        lc = _lam(lam, c)
        bit = 1 << (cell.NB + c)
        on = alive & bit != 0
        if check:
            b1, b2 = cell.corner_bonds[c]
            bonds_ok = ((alive >> b1) & 1 == 1) & ((alive >> b2) & 1 == 1)
            dies = on & ~(bonds_ok & (np.abs(dth) <= eps_theta * limit0[:, c]))
            released += np.where(dies, 0.5 * scale * lc * dth ** 2, 0.0)
            alive = np.where(dies, alive & ~bit, alive)
            on = on & ~dies
        w += np.where(on, 0.5 * lc * dth ** 2, 0.0)
        T = np.where(on, scale * lc * dth, 0.0)
        fJ = -T[:, None] * vJ / (a ** 2).sum(-1)[:, None]
        fK = -T[:, None] * vK / (b ** 2).sum(-1)[:, None]
        f[:, J] += fJ
        f[:, K] += fK
        f[:, I] -= fJ + fK
    return alive, released, w


def cell_forces(x, l0, k, eps_f, eps_p, alive, theta0, lam, law: BondLaw,
                angles=True, eps_theta=math.inf, update=True):
    """Internal forces of cells and their updated state.

    x (m,NV,dim) current node positions [m] (triangles (m,3,2), tetrahedra (m,4,3));
    l0, k, eps_f, eps_p (m,NB); theta0 (m,NC); lam (m,) or (m,NC); alive (m,) int bit
    mask. Returns forces (m,NV,dim) [N], eps_p (m,NB), alive (m,), released (m,) corner
    energy [J] released by corners that failed in this call.
    """
    x = np.asarray(x, float)
    m = x.shape[0]
    cell = _cell(x)
    f = np.zeros((m, cell.NV, cell.dim))
    alive = np.asarray(alive, np.int64).copy()
    eps_p = np.asarray(eps_p, float).copy()
    for e, (i, j) in enumerate(cell.bond_nodes):
        d = x[:, j] - x[:, i]
        l = np.sqrt((d ** 2).sum(-1))
        eps = (l - l0[:, e]) / l0[:, e]
        a_e = (alive >> e) & 1 == 1
        g, eps_p[:, e], a_new = bond_update(eps, eps_p[:, e], a_e, eps_f[:, e], law, update)
        alive = np.where(a_new, alive, alive & ~(1 << e))
        F = (k[:, e] * l0[:, e] * g / l)[:, None] * d
        f[:, j] -= F
        f[:, i] += F
    released = np.zeros(m)
    if angles:
        alive, released, _ = _corners(x, f, alive, theta0, lam, eps_theta,
                                      law.fracture and update)
    return f, eps_p, alive, released


def softening_cell_forces(X, x, l0, k, eps_p, alive, theta0, lam, law: BondLaw, soft,
                          angles=True, eps_theta=math.inf, update=True, x_prev=None):
    """cell_forces for regularization "cell" (physics/softening.py, forces.py).

    X (m,NV,dim) reference node positions [m]; soft a dict with the cell state arrays
    kappa, kappa_f, w0 (m,) and the constants kappa0, s0, band, c_tr, c_1 (with cell flow
    also cell_flow True, h_p and the states gamma_p, w_plastic (m,); law.eps_y the yield
    strain); x_prev
    (m,NV,dim) the node positions of the previous step (None: x), whose energy starts the
    trapezoid of a cell that starts to soften. Returns forces (m,NV,dim) [N], eps_p,
    alive, released (m,) [J] and the updated state dict.
    """
    x = np.asarray(x, float)
    m = x.shape[0]
    cell = _cell(x)
    alive = np.asarray(alive, np.int64).copy()
    alive_in = alive.copy()
    eps_p = np.asarray(eps_p, float).copy()
    kappa, kappa_f, w0 = (np.asarray(soft[k], float).copy() for k in ("kappa", "kappa_f", "w0"))
    k0, s0 = soft["kappa0"], soft["s0"]
    bonds = cell.bond_mask
    live = alive & bonds != 0
    was_soft = live & (alive & cell.softening_bit != 0)
    kap_old = np.where(was_soft, kappa, 0.0)
    kap = kap_old.copy()
    grew = np.zeros(m, bool)
    if update:
        k_now, n, fw = equivalent_strain(X, x, soft["c_tr"], soft["c_1"], soft.get("onset"),
                                         factor=True)
        grew = live & (k_now > k0) & (k_now > kap_old)
        onset = grew & ~was_soft
        with np.errstate(divide="ignore"):
            kf = np.maximum(k0 - s0 + soft["band"] / (cell_width(X, n) * fw), k0)
        kappa_f = np.where(onset, kf, kappa_f)
        alive = np.where(onset, alive | cell.softening_bit, alive)
        kap_old = np.where(onset, k0, kap_old)
        kap = np.where(grew, k_now, kap)
    frozen = live & (alive & cell.softening_bit != 0)
    om = np.where(frozen, softening_factor(kap, kappa_f, k0, s0), 1.0)
    om_old = np.where(frozen, softening_factor(kap_old, kappa_f, k0, s0), 1.0)
    hard = BondLaw(law.eps_y, math.inf, law.alpha, law.plasticity, fracture=False)
    flow = bool(soft.get("cell_flow", False))
    th0 = theta0
    if flow:
        gam, wpl = (np.asarray(soft[k], float).copy() for k in ("gamma_p", "w_plastic"))
        if update:
            ep_n, g_n, dg, wp = cell_flow(X, x, l0, k, eps_p, gam, alive, theta0, lam,
                                          law.eps_y, soft["h_p"], soft["c_tr"], soft["c_1"],
                                          angles, soft.get("onset"))
            go = live & ~frozen & (dg > 0.0)
            eps_p = np.where(go[:, None], ep_n, eps_p)
            gam, wpl = np.where(go, g_n, gam), wpl + np.where(go, wp, 0.0)
        # the corners act about the angle changes of the plastic strain
        th0 = theta0 + plastic_angles(X, plastic_tensor(X, eps_p))
    f = np.zeros((m, cell.NV, cell.dim))
    w_now = np.zeros(m)
    failed = alive & bonds == 0
    for e, (i, j) in enumerate(cell.bond_nodes):
        d = x[:, j] - x[:, i]
        l = np.sqrt((d ** 2).sum(-1))
        eps = (l - l0[:, e]) / l0[:, e]
        a_e = (alive >> e) & 1 == 1
        g_u, ep_u, a_u = bond_update(eps, eps_p[:, e], a_e, math.inf, hard, update)
        el = eps - eps_p[:, e]
        if flow:  # elastic about the cell's plastic strain
            g_u, ep_u, a_u = el, eps_p[:, e], a_e
        # between the intact response and closure by om (failed: closure only)
        c, C = closure(el, k0)
        o = np.where(failed, 0.0, om)
        g_s = o * el + (1.0 - o) * c
        g = np.where(frozen | failed, g_s, g_u)
        eps_p[:, e] = np.where(frozen | failed, eps_p[:, e], ep_u)
        a_new = np.where(frozen | failed, a_e, a_u)
        alive = np.where(a_new, alive, alive & ~(1 << e))
        w_now += np.where(frozen & a_new, k[:, e] * l0[:, e] ** 2 * (0.5 * el ** 2 - C), 0.0)
        F = (k[:, e] * l0[:, e] * g / l)[:, None] * d
        f[:, j] -= F
        f[:, i] += F
    released = np.zeros(m)
    if angles:
        alive, released, w_corners = _corners(x, f, alive, th0, lam, eps_theta, update, om,
                                              limit0=theta0)
        w_now += np.where(frozen, w_corners, 0.0)
    state = {"kappa": kappa, "kappa_f": kappa_f, "w0": w0}
    if update:
        w_first = w_now
        if x_prev is not None:
            w_first = cell_energy(x_prev, l0, k, eps_p, alive_in & cell.all_alive, th0,
                                  lam, angles, above_closure=k0)
        w_prev = np.where(alive_in & cell.softening_bit != 0, w0, w_first)
        step = frozen & grew
        released += np.where(step, 0.5 * (w_prev + w_now) * (om_old - om), 0.0)
        alive = np.where(step & (om <= 0.0), 0, alive)
        state = {"kappa": np.where(step, kap, kappa), "kappa_f": kappa_f,
                 "w0": np.where(frozen, w_now, w0)}
    if flow:
        state.update(gamma_p=gam, w_plastic=wpl)
    return f, eps_p, alive, released, state


def cell_energy(x, l0, k, eps_p, alive, theta0, lam, angles=True, above_closure=None):
    """Stored (recoverable) energy of each cell [J] in its current state; with
    ``above_closure`` = delta, the bonds' energy above their closure (what cell softening
    takes) instead."""
    x = np.asarray(x, float)
    cell = _cell(x)
    W = np.zeros(x.shape[0])
    for e, (i, j) in enumerate(cell.bond_nodes):
        l = np.sqrt(((x[:, j] - x[:, i]) ** 2).sum(-1))
        el = (l - l0[:, e]) / l0[:, e] - eps_p[:, e]
        on = (alive >> e) & 1 == 1
        w = 0.5 * el ** 2
        if above_closure is not None:
            w = w - closure(el, above_closure)[1]
        W += np.where(on, k[:, e] * l0[:, e] ** 2 * w, 0.0)
    if angles:
        for c, (I, J, K) in enumerate(cell.corner_nodes):
            a = x[:, J] - x[:, I]
            b = x[:, K] - x[:, I]
            dth = _wrap(corner_angle(a, b) - theta0[:, c])
            W += np.where(alive & (1 << (cell.NB + c)) != 0, 0.5 * _lam(lam, c) * dth ** 2,
                          0.0)
    return W


def corner_angle(a, b):
    """Angle [rad] of corners with edges a, b (m,dim): signed atan2(a x b, a . b) in 2D,
    atan2(|a x b|, a . b) in [0, pi] in 3D."""
    if a.shape[-1] == 2:
        return np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(-1))
    return np.arctan2(np.sqrt((np.cross(a, b) ** 2).sum(-1)), (a * b).sum(-1))


def cell_angles(x):
    """Corner angles (m,NC) [rad] of cells at x (m,NV,dim), in the cell type's order."""
    x = np.asarray(x, float)
    return np.stack([corner_angle(x[:, J] - x[:, I], x[:, K] - x[:, I])
                     for I, J, K in _cell(x).corner_nodes], 1)


def rest_stiffness(X, k, lam):
    """Stiffness matrices (m, NV dim, NV dim) [N/m] of cells at rest (x = X, every bond at
    l0 and every corner at theta0, all alive, no plastic strain): the Hessian of the cell
    energy there, sum_e k_e g_e g_e^T + sum_c lam_c h_c h_c^T with g_e = d l_e / d x and
    h_c = d theta_c / d x (the second-derivative terms vanish at rest). Rows and columns
    are node-major: index dim * local node + component."""
    X = np.asarray(X, float)
    cell = _cell(X)
    m, nv, dim = X.shape
    Kc = np.zeros((m, nv * dim, nv * dim))

    def add(coef, grads):  # grads: {local node: (m,dim) gradient}
        g = np.zeros((m, nv * dim))
        for node, v in grads.items():
            g[:, dim * node:dim * node + dim] += v
        Kc[:] += coef[:, None, None] * g[:, :, None] * g[:, None, :]

    for e, (i, j) in enumerate(cell.bond_nodes):
        d = X[:, j] - X[:, i]
        n = d / np.sqrt((d ** 2).sum(-1))[:, None]
        add(k[:, e], {i: -n, j: n})
    for c, (I, J, K) in enumerate(cell.corner_nodes):
        a = X[:, J] - X[:, I]
        b = X[:, K] - X[:, I]
        _, vJ, vK = corner_gradient(a, b)
        gJ = vJ / (a ** 2).sum(-1)[:, None]
        gK = vK / (b ** 2).sum(-1)[:, None]
        add(np.broadcast_to(_lam(lam, c), (m,)), {I: -(gJ + gK), J: gJ, K: gK})
    return Kc


def assemble(cells, cell_f, n_nodes):
    """Nodal internal forces (n,dim) [N] from per-cell forces (m,NV,dim)."""
    dim = cell_f.shape[-1]
    out = np.zeros((n_nodes, dim))
    np.add.at(out, np.asarray(cells).ravel(), cell_f.reshape(-1, dim))
    return out


class ReferenceModel:
    """A whole lattice stepped in numpy with the same scheme as the Taichi solver.

    Used to check the kernels on meshes and as the baseline of ``ti-swdvib bench speed``.
    """

    def __init__(self, points, cells, cal, law: BondLaw, angles=True):
        self.X = np.asarray(points, float)
        self.cells = np.asarray(cells)
        self.cal = cal
        self.law = law
        self.angles = angles
        m = len(self.cells)
        self.u = np.zeros_like(self.X)
        self.v = np.zeros_like(self.X)
        cell = for_dim(self.X.shape[1])
        self.eps_p = np.zeros((m, cell.NB))
        self.alive = np.full(m, cell.all_alive, np.int64)
        self.f = self.forces(update=True)

    def forces(self, update=True):
        c = self.cal
        x = (self.X + self.u)[self.cells]
        f, eps_p, alive, _ = cell_forces(x, c.l0, c.k, c.eps_f, self.eps_p, self.alive,
                                         c.theta0, c.lam, self.law, self.angles,
                                         c.eps_theta, update)
        if update:
            self.eps_p, self.alive = eps_p, alive
        return assemble(self.cells, f, len(self.X))

    def step(self, dt, n=1):
        inv_m = 1.0 / self.cal.node_mass[:, None]
        for _ in range(n):
            self.v += dt * self.f * inv_m
            self.u += dt * self.v
            self.f = self.forces(update=True)
