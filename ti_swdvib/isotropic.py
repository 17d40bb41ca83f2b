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


def _fit(M, K2: float, mu: float, active=None):
    """Per-area stiffnesses w (m, 6) [Pa] of triangles with the system M (``_system`` of
    their strain directions V): bonds w_e = k_e l_e^2 / (A t) >= BOND_FLOOR 4 K2 / 3, corners
    w_c = lambda_c / (A t) >= 0, with sum_q w_q V_q V_q^T nearest the isotropic stiffness;
    also the fit's relative error per cell (m,) (0 where the cell is exactly isotropic).

    active: None, or (m,) int array of each cell's active set (``_nonnegative``), read as
    the first guess and updated: the fits of one mesh for nearby targets share them."""
    C = isotropic_stiffness(K2, mu)
    c = np.array([C[a, b] for a, b in _ENTRIES]) * _WEIGHT
    w = np.linalg.solve(M, np.broadcast_to(c, M.shape[:2])[..., None])[..., 0]
    floor = np.r_[np.full(3, BOND_FLOOR * 4.0 * K2 / 3.0), np.zeros(3)]
    bad = np.nonzero((w < floor).any(1))[0]
    if len(bad):
        # w = floor + w', w' >= 0: the non-negative fit of what the floor leaves
        Mb = M[bad]
        guess = None if active is None else active[bad]
        wb, sets = _nonnegative(Mb, c[None, :] - Mb @ floor, guess)
        w[bad] = floor + wb
        if active is not None:
            active[:] = UNKNOWN
            active[bad] = sets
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
    active = np.full(len(M), UNKNOWN)  # the optimal active sets, carried from fit to fit
    w, err = _fit(M, Ks, mus, active)
    for _ in range(VOIGT_UPDATES):
        Kp, mp = _projection(w, V)
        Km, mm = float(a @ Kp), float(a @ mp)
        if abs(Km / K2 - 1.0) < 1e-7 and abs(mm / mu - 1.0) < 1e-7 or not (Km > 0 and mm > 0):
            break
        Ks, mus = Ks * K2 / Km, mus * mu / mm
        w, err = _fit(M, Ks, mus, active)
    return w, err, (Ks, mus)


#: ``_nonnegative``'s set index of a cell not yet solved, and of the solution w = 0
UNKNOWN, ZERO = -2, -1
#: block-pivoting moves ``_nonnegative`` tries from a guessed set before it searches all
PIVOTS = 4
#: the bit of each of the six entries in a set's mask
_BITS = 1 << np.arange(6)
#: the index in _SUBSETS of each set of entries as a bit mask (ZERO for the empty set)
_SET_INDEX = np.full(64, ZERO)
for _k, _s in enumerate(_SUBSETS):
    _SET_INDEX[_BITS[_s].sum()] = _k


def _nonnegative(M, c, guess=None):
    """Non-negative least squares min |M w - c|, w >= 0, of each (6, 6) M and its (6,)
    target in c (n, 6): the best feasible least-squares solution over all active sets (64
    of them: exact and batched), and the index of each row's set in ``_SUBSETS`` (ZERO for
    w = 0).

    guess: None or (n,) set indices to try first (UNKNOWN: the entries where the
    unconstrained solution is positive). A guessed set whose solution satisfies the
    optimality conditions of the convex problem (w >= 0 on it, a non-negative gradient
    M^T (M w - c) off it) is the optimum, which the search over all sets would find: only
    the other rows are searched, with the same arithmetic (the same bits either way)."""
    n = len(M)
    best = np.zeros((n, 6))
    chosen = np.full(n, UNKNOWN)
    guess = np.full(n, UNKNOWN) if guess is None else guess.copy()
    open_ = np.nonzero(guess == UNKNOWN)[0]
    if len(open_):
        try:
            positive = np.linalg.solve(M[open_], c[open_][..., None])[..., 0] > 0.0
            guess[open_] = _SET_INDEX[positive @ _BITS]
        except np.linalg.LinAlgError:
            pass
    # the guesses, then a few block-pivoting moves from each failed one (keep the entries
    # of the set still positive, add those whose gradient is negative), until a set meets
    # the conditions; the rows still open after PIVOTS moves are searched
    pending = np.nonzero(guess != UNKNOWN)[0]
    for _ in range(PIVOTS + 1):
        if len(pending) == 0:
            break
        nxt = np.full(len(pending), UNKNOWN)
        for k in np.unique(guess[pending]):
            at = np.nonzero(guess[pending] == k)[0]
            rows = pending[at]
            on = np.zeros(6, bool)
            w = np.zeros((len(rows), 6))
            if k != ZERO:
                on[_SUBSETS[k]] = True
                w[:, on] = _set_solution(M[rows], c[rows], _SUBSETS[k])
            g = np.einsum("mrq,mr->mq", M[rows], np.einsum("mrq,mq->mr", M[rows], w) - c[rows])
            ok = (w >= 0.0).all(1) & (g[:, ~on] >= 0.0).all(1)
            best[rows[ok]] = w[ok]
            chosen[rows[ok]] = k
            move = (on & (w > 0.0)) | (~on & (g < 0.0))
            nxt[at] = _SET_INDEX[move @ _BITS]
            nxt[at[ok]] = UNKNOWN
        guess[pending] = nxt
        pending = pending[nxt != UNKNOWN]
    rest = np.nonzero(chosen == UNKNOWN)[0]
    if len(rest) == 0:
        return best, chosen
    Mr, cr = M[rest], c[rest]
    best_r = np.linalg.norm(cr, axis=1)  # w = 0 is always feasible
    sub = np.zeros((len(rest), 6))
    pick = np.full(len(rest), ZERO)
    for k, s in enumerate(_SUBSETS):
        ws = _set_solution(Mr, cr, s)
        r = np.linalg.norm(np.einsum("mrq,mq->mr", Mr[:, :, s], ws) - cr, axis=1)
        ok = (ws >= 0.0).all(1) & (r < best_r * (1.0 - 1e-12))
        if ok.any():
            sub[ok] = 0.0
            sub[np.ix_(ok, s)] = ws[ok]
            best_r[ok] = r[ok]
            pick[ok] = k
    best[rest], chosen[rest] = sub, pick
    return best, chosen


def _set_solution(M, c, s):
    """(n, len(s)) least-squares solution of M[:, :, s] w = c: the normal equations
    (batched), the pseudo-inverse where the set is singular."""
    Ms = M[:, :, s]
    try:
        return np.linalg.solve(np.einsum("mrq,mrp->mqp", Ms, Ms),
                               np.einsum("mrq,mr->mq", Ms, c)[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("mqr,mr->mq", np.linalg.pinv(Ms), c)
