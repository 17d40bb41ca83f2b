"""Per-cell isotropic fit of a triangle's bond and corner stiffnesses (calibration
"isotropic", docs/physics.md).

In the small-strain limit a triangle of the lattice is a constant-strain element whose
stiffness is a sum of rank-one terms, one per bond (k_e l_e^2 P_e P_e) and one per corner
(lambda_c G_c G_c), where P_e = n_e n_e is the bond's strain direction and G_c the
gradient of the corner's angle change with respect to the cell's strain. The paper's
Cauchy-Born calibration (one k formula, one lambda per cell) makes the lattice isotropic
only on average over cells of all shapes: each unstructured cell is a little anisotropic,
so under a uniform load the cells strain unlike each other (3 % scatter, single cells up
to 17 % above the mean), and the weakest cell sets the strength. Here each cell gets its
own three bond and three corner stiffnesses, the non-negative ones whose sum is closest to
the isotropic stiffness (Frobenius norm): exactly isotropic where that is possible with
non-negative stiffnesses (most cells of a good mesh), the nearest non-negative fit
elsewhere, so no bond or corner ever has a negative stiffness.
"""
from __future__ import annotations

import hashlib
import itertools

import numpy as np

from .lru import LRU

_S2 = np.sqrt(2.0)
#: the 6 independent entries (a, b) of a symmetric 3 x 3 Mandel matrix and their weights in
#: the Frobenius norm (off-diagonal entries count twice)
_ENTRIES = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_WEIGHT = np.array([1.0, 1.0, 1.0, _S2, _S2, _S2])
#: every non-empty subset of the 6 stiffnesses (the active sets an NNLS solution can have)
_SUBSETS = [np.array(s) for r in range(1, 7) for s in itertools.combinations(range(6), r)]


def _mandel(S):
    """(..., 2, 2) symmetric tensors -> (..., 3) Mandel vectors (xx, yy, sqrt2 xy)."""
    return np.stack([S[..., 0, 0], S[..., 1, 1], _S2 * S[..., 0, 1]], -1)


def _rotation_gradient(d):
    """(..., 2) edge vectors -> (..., 2, 2): G with G : eps = the small rotation of the edge
    under a displacement gradient whose symmetric part is eps (the skew part rotates every
    edge alike and cancels in an angle change)."""
    p = np.stack([-d[..., 1], d[..., 0]], -1)
    G = 0.5 * (p[..., :, None] * d[..., None, :] + d[..., :, None] * p[..., None, :])
    return G / (d * d).sum(-1)[..., None, None]


def strain_directions(x):
    """(m, 6, 3) Mandel vectors of a triangle's bonds (e joins nodes e, e + 1) and corners
    (c at node c, from x[c+1] - x[c] to x[c+2] - x[c]): the bond strain is P_e . eps and
    the corner's angle change G_c . eps. x: (m, 3, 2) node positions [m]."""
    out = []
    for e in range(3):
        d = x[:, (e + 1) % 3] - x[:, e]
        n = d / np.linalg.norm(d, axis=1)[:, None]
        out.append(_mandel(n[:, :, None] * n[:, None, :]))
    for c in range(3):
        a, b = x[:, (c + 1) % 3] - x[:, c], x[:, (c + 2) % 3] - x[:, c]
        out.append(_mandel(_rotation_gradient(b) - _rotation_gradient(a)))
    return np.stack(out, 1)


def isotropic_stiffness(K2: float, mu: float) -> np.ndarray:
    """(3, 3) Mandel stiffness [Pa] of 2D isotropic elasticity, sigma = K2 tr(eps) I +
    2 mu dev(eps)."""
    return np.array([[K2 + mu, K2 - mu, 0.0], [K2 - mu, K2 + mu, 0.0], [0.0, 0.0, 2.0 * mu]])


def _system(V):
    """(m, 6, 6) matrix M with M w = the weighted entries of sum_q w_q V_q V_q^T."""
    cols = [V[:, :, a] * V[:, :, b] for a, b in _ENTRIES]  # each (m, 6): over q
    return np.stack(cols, 1) * _WEIGHT[None, :, None]


#: the least bond stiffness of the fit, as a fraction of the bond's Cauchy-Born value
#: (k l^2 = 4 K2 A t / 3): a bond never goes slack, so a cell keeps its three bonds' support
BOND_FLOOR = 0.1


def _fit(M, K2: float, mu: float):
    """Per-area stiffnesses w (m, 6) [Pa] of triangles with the system M (``_system`` of
    their strain directions V): bonds w_e = k_e l_e^2 / (A t) >= BOND_FLOOR 4 K2 / 3, corners
    w_c = lambda_c / (A t) >= 0, with sum_q w_q V_q V_q^T nearest the isotropic stiffness;
    also the fit's relative error per cell (m,) (0 where the cell is exactly isotropic)."""
    C = isotropic_stiffness(K2, mu)
    c = np.array([C[a, b] for a, b in _ENTRIES]) * _WEIGHT
    w = np.linalg.solve(M, np.broadcast_to(c, M.shape[:2])[..., None])[..., 0]
    floor = np.r_[np.full(3, BOND_FLOOR * 4.0 * K2 / 3.0), np.zeros(3)]
    bad = np.nonzero((w < floor).any(1))[0]
    if len(bad):
        # w = floor + w', w' >= 0: the non-negative fit of what the floor leaves
        Mb = M[bad]
        w[bad] = floor + _nonnegative(Mb, c[None, :] - Mb @ floor)
    err = np.linalg.norm(np.einsum("mrq,mq->mr", M, w) - c, axis=1) / np.linalg.norm(c)
    return w, err


#: fixed-point updates of the fit's target moduli (``calibrated``)
VOIGT_UPDATES = 8


def _projection(w, V):
    """(K2, mu) [Pa] of the isotropic projection of each fitted cell's stiffness (m,)."""
    C = np.einsum("mq,mqa,mqb->mab", w, V, V)
    bulk = 0.5 * (C[:, 0, 0] + C[:, 1, 1] + 2.0 * C[:, 0, 1])  # v.C.v, v = (1, 1, 0)/sqrt2
    return 0.5 * bulk, 0.25 * (np.einsum("mii->m", C) - bulk)


#: fits kept for reuse (a run calibrates its mesh up to three times: the step check, the
#: input check and the Simulation; a sweep's cases share meshes too)
FIT_CACHE_SIZE = 8
#: and at most this many cells in all (48 B each)
FIT_CACHE_CELLS = 2_000_000
_fits = LRU(FIT_CACHE_SIZE, FIT_CACHE_CELLS, weigh=lambda fit: len(fit[0]))


def calibrated(x, area, K2: float, mu: float):
    """Per-area stiffnesses w (m, 6) [Pa], the fit error (m,) and the fit's target moduli
    (K2*, mu*) [Pa] of triangles x (m, 3, 2) with areas (m,) [m^2] whose lattice has the
    moduli K2 and mu on average: the cells that
    cannot be isotropic with non-negative stiffnesses lose some of the shear the corners
    would give them, so the fit's target (K2*, mu*) is raised until the area-weighted
    isotropic projection of the fitted cells is (K2, mu) (fixed point, K* <- K* K / K_mean;
    a mesh of exactly fitted cells needs no update).

    The fit is homogeneous of degree one in (K2, mu) (the floor scales with K2), so it is
    made once per geometry and ratio mu / K2 (to 14 digits), at K2 = 1, and scaled: the
    same bits whichever material asked first. The arrays returned are the caller's own."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    area = np.ascontiguousarray(area, dtype=np.float64)
    # rounded to 14 digits so that materials of one nu share a fit whatever E they have
    # (mu / K2 computed from different E differs in the last bit)
    ratio = float(f"{float(mu) / float(K2):.14g}")
    key = (hashlib.sha1(x.tobytes()).hexdigest(), hashlib.sha1(area.tobytes()).hexdigest(),
           x.shape, ratio)
    hit = _fits.get(key)
    if hit is None:
        hit = _calibrated_unit(x, area, ratio)
        _fits.put(key, hit)
    w, err, (Ks, mus) = hit
    return w * K2, err.copy(), (Ks * K2, mus * K2)


def _calibrated_unit(x, area, mu: float):
    """``calibrated`` at K2 = 1 (mu = mu / K2)."""
    K2 = 1.0
    V = strain_directions(x)
    M = _system(V)  # the geometry's part, the same for every target
    a = np.asarray(area, float) / np.sum(area)
    Ks, mus = K2, mu
    w, err = _fit(M, Ks, mus)
    for _ in range(VOIGT_UPDATES):
        Kp, mp = _projection(w, V)
        Km, mm = float(a @ Kp), float(a @ mp)
        if abs(Km / K2 - 1.0) < 1e-7 and abs(mm / mu - 1.0) < 1e-7 or not (Km > 0 and mm > 0):
            break
        Ks, mus = Ks * K2 / Km, mus * mu / mm
        w, err = _fit(M, Ks, mus)
    return w, err, (Ks, mus)


def _nonnegative(M, c):
    """Non-negative least squares min |M w - c|, w >= 0, of each (6, 6) M and its (6,)
    target in c (n, 6): the best feasible least-squares solution over all active sets (64
    of them: exact and batched)."""
    n = len(M)
    best = np.zeros((n, 6))
    best_r = np.linalg.norm(c, axis=1)  # w = 0 is always feasible
    for s in _SUBSETS:
        Ms = M[:, :, s]
        try:  # the normal equations (batched); pinv where a subset is singular
            ws = np.linalg.solve(np.einsum("mrq,mrp->mqp", Ms, Ms),
                                 np.einsum("mrq,mr->mq", Ms, c)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            ws = np.einsum("mqr,mr->mq", np.linalg.pinv(Ms), c)
        r = np.linalg.norm(np.einsum("mrq,mq->mr", Ms, ws) - c, axis=1)
        ok = (ws >= 0.0).all(1) & (r < best_r * (1.0 - 1e-12))
        if ok.any():
            best[ok] = 0.0
            best[np.ix_(ok, s)] = ws[ok]
            best_r[ok] = r[ok]
    return best
