"""Probes sampled during a run: when each cell first broke, and the crack initiation angle.

    run = load_scene("rock_tension", dip=45)
    probe = CrackTipProbe.for_run(run)   # tips and pre-crack from run.scene.mesh
    probe.attach(run)                    # sampled at every history row of run.run()
    run.run()
    probe.angles()                       # [deg from the x axis] per tip, NaN: nothing broke there
    probe.result()                       # per tip: angle, the cells used, their break steps

Break times
    ``first_broken[c]`` is the step of the first history sample at which cell ``c`` had a
    broken bond (damage > 0; with regularization "cell", softening damage >= ``CRACKED``),
    -1 if it never broke. The resolution is the runner's sampling
    interval (``run.every`` steps); cells that break between the same two samples share a
    step. ``attach`` hooks the probe into ``SceneRun``'s sampling as one of its
    ``observers`` (called after every history row; a runner without observers has its
    scene's ``measure`` wrapped instead). The probe only reads the state, so the run, its
    history and its stop decisions are bit for bit those of a run without it. Without a
    runner, call ``probe.sample(sim)`` (or ``probe.record(damage, step)``) yourself
    between steps.

Crack initiation angle (:func:`initiation_angle`), for each pre-crack tip T (``mesh.tips``)
    1. candidates: cells that broke, whose centroid c lies within ``radius`` of T and not
       behind the tip: with d the unit vector from the pre-crack centre to T (the way the
       pre-crack points at that tip), s = (c - T) . d must be >= -``behind``
       (default: the slit width, so the cells on the slit flanks right at a square end
       still count, but the flanks further back do not);
    2. the cells of the crack's first stretch: every candidate that broke no later than the
       first one at ``reach`` x ``radius`` or further from T (the crack has then run most
       of the radius; all candidates if none got there). With ``n_first`` given instead:
       the first ``n_first`` candidates in the order they broke (ties: nearer to T first);
    3. the orientation of the total-least-squares line through their centroids (the
       principal axis of sum (c - cbar)(c - cbar)^T); with fewer than 3 cells, the line
       through T and them instead;
    4. reported in degrees from the horizontal (+x axis, counter-clockwise positive),
       as a line orientation in (-90, 90]: 0 = a horizontal crack, +45 = rising to the
       right, 90 = vertical. NaN when no cell broke within the radius.
    Why the first stretch and not the first few cells: at a square slit end both corners
    crack first, half a slit width above and below the tip point, and on a fine tip mesh
    the first 6 cells span little more than that pair; their line then says more about
    the slit's end than about the crack (rock_tension dip 90, h_tip 0.35 mm: -72 deg from
    the first 6 cells for a crack that runs horizontally over its first 3 mm). The
    first-``N_FIRST`` line is still reported (``angle_first``).
    The tip only selects the cells: the line is not forced through it, because a slit of
    finite width with a square end starts cracking at one of its corners, half a slit
    width w off the tip point, and a line pinned to the tip would tilt by roughly
    atan(w / 2 / L) (L the length of the fitted stretch; 10-25 deg on rock_tension's
    default mesh) for a crack that runs straight from the corner. That pinned line is also reported (``angle_through_tip``).
    The default radius is max(3 mm, 4 x the local cell size at the tip), the local size
    being the median sqrt(2 x area) of the 12 cells nearest to T.

``mts_angle(beta)`` gives the LEFM reference: the maximum tangential stress kink angle of
an inclined crack under uniaxial tension, and its orientation from the horizontal.
"""
from __future__ import annotations

import math

import numpy as np

from .mesh import Mesh

__all__ = ["CrackTipProbe", "initiation_angle", "path_angle", "line_orientation", "mts_angle",
           "cell_centroids", "local_cell_size"]


#: damage from which a cell of regularization "cell" counts as cracked (its softening has
#: taken half its stiffness in tension)
CRACKED = 0.5
#: the crack's first stretch ends when a cell this fraction of the radius from the tip breaks
REACH = 0.8
#: the cells of the first-cells line that is reported beside the first stretch's
N_FIRST = 6


# ------------------------------------------------------------------ geometry
def cell_centroids(points, cells, plane=(0, 1)) -> np.ndarray:
    """(m, 2) centroids of the cells, in the coordinates ``plane`` of the points (x, y for
    triangles; e.g. (0, 2), x and z, for tetrahedra seen in the x-z plane)."""
    P = np.asarray(points, float)[:, list(plane)]
    return P[np.asarray(cells)].mean(axis=1)


def _cell_sizes(points, cells) -> np.ndarray:
    """(m,) size [m] of each cell: sqrt(2 x area) of a triangle, the edge (6 sqrt2 V)^(1/3) of
    the regular tetrahedron of its volume V."""
    C = np.asarray(cells)
    # twice the area of a triangle, six times the volume of a tetrahedron
    m = np.abs(Mesh._signed_measure(np.asarray(points, float)[:, :C.shape[1] - 1], C))
    return np.cbrt(math.sqrt(2.0) * m) if C.shape[1] == 4 else np.sqrt(m)


def local_cell_size(points, cells, at, k: int = 12, plane=(0, 1)) -> float:
    """Median size (``_cell_sizes``) of the ``k`` cells whose centroids (in ``plane``) are
    nearest to ``at`` [m]."""
    cen = cell_centroids(points, cells, plane)
    d = np.hypot(*(cen - np.asarray(at, float)).T)
    near = np.argsort(d, kind="stable")[:k]
    return float(np.median(_cell_sizes(points, np.asarray(cells)[near])))


def line_orientation(vectors) -> float:
    """Orientation [deg] in (-90, 90] from the +x axis of the line through the origin that
    best fits ``vectors`` (k, 2) (principal axis of sum v v^T); NaN for no (non-zero) vector."""
    v = np.asarray(vectors, float).reshape(-1, 2)
    v = v[np.hypot(v[:, 0], v[:, 1]) > 0]
    if len(v) == 0:
        return math.nan
    sxx, syy, sxy = float((v[:, 0] ** 2).sum()), float((v[:, 1] ** 2).sum()), float((v[:, 0] * v[:, 1]).sum())
    # the principal axis of the 2x2 second moment: tan(2 phi) = 2 sxy / (sxx - syy)
    phi = 0.5 * math.degrees(math.atan2(2.0 * sxy, sxx - syy))
    return _orientation(phi)


def _orientation(deg: float) -> float:
    """An angle [deg] as a line orientation in (-90, 90]."""
    a = math.fmod(float(deg), 180.0)
    if a <= -90.0:
        a += 180.0
    elif a > 90.0:
        a -= 180.0
    return a


def initiation_angle(tip, centroids, first_broken, *, direction=None, radius=3e-3,
                     n_first=None, reach=REACH, behind=5e-4) -> dict:
    """The crack initiation angle at one tip (see the module docstring).

    tip           (2,) [m]
    centroids     (m, 2) cell centroids [m]
    first_broken  (m,) step at which each cell first broke, < 0: never
    direction     (2,) the way the pre-crack points at this tip (None: no cell is behind)
    radius        [m] only cells within this distance of the tip
    n_first       None: fit the crack's first stretch (the cells that broke until one
                  ``reach`` x radius from the tip did); k: fit the first k cells to break
    reach         the first stretch's end, as a fraction of ``radius``
    behind        [m] cells with (c - tip) . direction < -behind are behind the tip: left out

    Returns {angle [deg from +x, (-90, 90]] or NaN, angle_first (the line through the first
    N_FIRST cells, or n_first), angle_through_tip (the least-squares line of the cells used
    pinned to the tip), cells (indices used, in break order), steps (their break steps),
    n_candidates, first_step (or -1)}.
    """
    tip = np.asarray(tip, float).reshape(2)
    cen = np.asarray(centroids, float).reshape(-1, 2)
    fb = np.asarray(first_broken).reshape(-1)
    rel = cen - tip
    dist = np.hypot(rel[:, 0], rel[:, 1])
    ok = (fb >= 0) & (dist <= radius)
    if direction is not None:
        d = np.asarray(direction, float).reshape(2)
        n = math.hypot(*d)
        if n > 0:
            ok &= rel @ (d / n) >= -behind
    idx = np.flatnonzero(ok)
    order = idx[np.lexsort((dist[idx], fb[idx]))]  # by break step, then nearer first

    def fit(used):  # through the tip with fewer than 3 cells (NaN with none)
        if len(used) >= 3:
            return line_orientation(rel[used] - rel[used].mean(axis=0))
        return line_orientation(rel[used])

    first = order[:max(int(n_first if n_first is not None else N_FIRST), 1)]
    if n_first is not None:
        used = first
    else:
        far = order[dist[order] >= float(reach) * radius]
        used = order[fb[order] <= fb[far[0]]] if len(far) else order
    return {"angle": fit(used), "angle_first": fit(first),
            "angle_through_tip": line_orientation(rel[used]),
            "cells": used.tolist(), "steps": fb[used].astype(int).tolist(),
            "n_candidates": int(len(idx)), "first_step": int(fb[used[0]]) if len(used) else -1}


def path_angle(tip, centroids, cracked, *, direction=None, behind=5e-4) -> dict:
    """The orientation of the whole crack grown from one tip: the total-least-squares line
    through the centroids of every cracked cell ahead of the tip ((c - tip) . direction >=
    -behind), not only the first few (``initiation_angle``).

    cracked  (m,) bool: the cells the crack runs through (e.g. damage >= 0.5)
    Returns {angle [deg from +x, (-90, 90]] or NaN, n (cells used), length [m] (their
    extent along the line)}.
    """
    tip = np.asarray(tip, float).reshape(2)
    rel = np.asarray(centroids, float).reshape(-1, 2) - tip
    ok = np.asarray(cracked, bool).reshape(-1).copy()
    if direction is not None:
        d = np.asarray(direction, float).reshape(2)
        n = math.hypot(*d)
        if n > 0:
            ok &= rel @ (d / n) >= -behind
    v = rel[ok]
    if len(v) < 3:
        return {"angle": math.nan, "n": int(len(v)), "length": 0.0}
    c = v - v.mean(axis=0)
    angle = line_orientation(c)
    t = c @ np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    return {"angle": angle, "n": int(len(v)), "length": float(t.max() - t.min())}


def mts_angle(beta_deg: float) -> dict:
    """LEFM reference for a straight crack at ``beta_deg`` from the load axis in uniaxial
    tension sigma (K_I = sigma sqrt(pi a) sin^2 beta, K_II = sigma sqrt(pi a) sin beta
    cos beta), by the maximum tangential stress criterion:
    K_I sin(theta) + K_II (3 cos(theta) - 1) = 0, i.e.
    theta0 = 2 atan[(K_I - sqrt(K_I^2 + 8 K_II^2)) / (4 K_II)] (<= 0 for K_II >= 0).

    Returns {theta0: the kink angle [deg] from the crack plane, rotating towards the
    perpendicular of the load; horizontal: the orientation of the kinked direction from the
    x axis [deg, (-90, 90]] for a crack whose line is at 90 - beta from x (as the slit of
    ``slit_specimen`` with dip = beta), i.e. (90 - beta) + theta0}. beta = 0 (K_I = K_II = 0)
    gives the limit beta -> 0: theta0 = -acos(1/3) = -70.53 deg.
    """
    b = math.radians(float(beta_deg))
    k1, k2 = math.sin(b) ** 2, math.sin(b) * math.cos(b)
    if abs(k2) < 1e-15 and abs(k1) < 1e-15:
        theta = -math.acos(1.0 / 3.0)
    elif abs(k2) < 1e-15 * max(abs(k1), 1e-300):
        theta = 0.0
    else:
        theta = 2.0 * math.atan((k1 - math.sqrt(k1 * k1 + 8.0 * k2 * k2)) / (4.0 * k2))
    th = math.degrees(theta)
    return {"theta0": th, "horizontal": _orientation((90.0 - float(beta_deg)) + th)}


# ------------------------------------------------------------------ the probe
class CrackTipProbe:
    """Records the step at which every cell first broke; gives the initiation angle at
    each pre-crack tip (see the module docstring).

    points, cells   the mesh (reference coordinates [m])
    tips            (k, 2) [m] pre-crack tips
    center          pre-crack centre [m] (the direction to each tip tells ahead from behind);
                    None: no cell is left out as behind a tip
    radius          [m] or None (per tip: max(3 mm, 4 x the local cell size))
    n_first, reach, behind  see :func:`initiation_angle` (behind default: the slit width,
                    else 0.5 mm)
    """

    def __init__(self, points, cells, tips, center=None, radius=None, n_first=None, behind=None,
                 crack_width=None, plane=(0, 1), cells_in=None, reach=REACH):
        self.plane = tuple(int(a) for a in plane)
        self.points = np.asarray(points, float)
        self.cells = np.asarray(cells, np.int64)
        self.tips = np.asarray(tips, float).reshape(-1, 2)
        self.center = None if center is None else np.asarray(center, float).reshape(2)
        self.centroids = cell_centroids(self.points, self.cells, self.plane)
        # the cells the probe watches (all by default): a 3D flaw's mid-plane slice
        self.cells_in = None if cells_in is None else np.asarray(cells_in, bool).reshape(-1)
        self.n_first = None if n_first is None else int(n_first)
        self.reach = float(reach)
        self.behind = float(behind) if behind is not None else \
            float(crack_width) if crack_width else 5e-4
        if radius is None:
            self.radius = [max(3e-3, 4.0 * local_cell_size(self.points, self.cells, t,
                                                           plane=self.plane))
                           for t in self.tips]
        else:
            self.radius = [float(radius)] * len(self.tips)
        self.first_broken = np.full(len(self.cells), -1, np.int64)
        self.samples = 0
        self.last_step = -1

    @classmethod
    def for_run(cls, run, **kw) -> "CrackTipProbe":
        """A probe for a SceneRun (or Simulation): tips and pre-crack from its mesh
        (``mesh.tips``, ``mesh.crack``), none if the mesh has no tips."""
        sim = getattr(run, "sim", run)
        mesh = getattr(getattr(run, "scene", None), "mesh", None) or getattr(sim, "mesh", None)
        tips, crack = np.zeros((0, 2)), {}
        points = np.asarray(sim.points)
        if points.shape[1] == 2:
            tips = np.asarray(getattr(mesh, "tips", tips), float).reshape(-1, 2)
            crack = getattr(mesh, "crack", None) or {}
            center = crack.get("center")
        else:
            # a 3D flaw of geometry3d (in the x-z plane, loaded along z): its two tips in the
            # mid-plane, seen in x-z like rock_tension's in x-y. A through flaw's front is the
            # same along y, so every cell is watched; a penny flaw's only in a slice about
            # its centre plane (a quarter of its radius, at least two cells thick)
            crack = getattr(mesh, "crack", None) or {}
            tips3 = np.asarray(getattr(mesh, "tips", np.zeros((0, 3))), float).reshape(-1, 3)
            center = None
            if crack.get("center") is not None and len(tips3):
                kw.setdefault("plane", (0, 2))
                tips = tips3[:, [0, 2]]
                c3 = np.asarray(crack["center"], float)
                center = c3[[0, 2]]
                if crack.get("kind") == "penny":
                    y = points[np.asarray(sim.cells)].mean(axis=1)[:, 1]
                    size = float(np.median(_cell_sizes(points, sim.cells)))
                    half = max(0.25 * float(crack.get("radius", 0.0)), 2.0 * size)
                    kw.setdefault("cells_in", np.abs(y - c3[1]) <= half)
        kw.setdefault("center", center)
        kw.setdefault("crack_width", crack.get("width"))
        return cls(sim.points, sim.cells, tips, **kw)

    def directions(self) -> list:
        """Unit vector from the pre-crack centre to each tip (None without a centre)."""
        out = []
        for t in self.tips:
            if self.center is None:
                out.append(None)
                continue
            d = t - self.center
            n = math.hypot(*d)
            out.append(d / n if n > 0 else None)
        return out

    # -- sampling -------------------------------------------------------------------------
    def record(self, damage, step: int) -> int:
        """Mark the cells with damage > 0 that had not broken before as broken at ``step``;
        returns how many are new."""
        dmg = np.asarray(damage).reshape(-1)
        new = (dmg > 0) & (self.first_broken < 0)
        if self.cells_in is not None:
            new &= self.cells_in
        self.first_broken[new] = int(step)
        self.samples += 1
        self.last_step = int(step)
        return int(new.sum())

    def sample(self, sim) -> int:
        """Record the Simulation's current damage at its current step (nothing breaks
        without the fracture effect)."""
        effects = getattr(sim, "effects", None)
        if effects is not None and not effects.fracture:
            self.samples += 1
            self.last_step = int(sim.n_steps)
            return 0
        d = sim.damage()
        if getattr(sim, "cell_softening", False):
            # a softening cell is only starting to crack: count it from D >= 1/2 (with the
            # paper's law a cell counts from its first broken bond, damage 1/3)
            d = np.where(d >= CRACKED, d, 0.0)
        return self.record(d, sim.n_steps)

    def attach(self, run, also=None):
        """Sample at every history row of ``run`` (a SceneRun) from now on; ``also(sim,
        row)`` is called after each sample. Uses the runner's ``observers`` (called after
        every history sample); a runner without them has its scene's ``measure`` wrapped
        instead (the measured row passes through unchanged). Returns self."""
        probe = self
        if isinstance(getattr(run, "observers", None), list):
            def observer(run_, row):
                probe.sample(run_.sim)
                if also is not None:
                    also(run_.sim, row)

            run.observers.append(observer)
            self._hook = (run, "observer", observer)
            return self
        scene = run.scene
        inner = scene.measure

        def measure(sim, groups):
            row = inner(sim, groups)
            probe.sample(sim)
            if also is not None:
                also(sim, row)
            return row

        measure.__wrapped__ = inner
        scene.measure = measure
        self._hook = (run, "measure", measure)
        return self

    def detach(self):
        """Stop sampling (undo ``attach``)."""
        hook = getattr(self, "_hook", None)
        self._hook = None
        if hook is None:
            return
        run, kind, fn = hook
        if kind == "observer":
            if fn in run.observers:
                run.observers.remove(fn)
        elif getattr(run.scene, "measure", None) is fn:
            run.scene.measure = fn.__wrapped__

    # -- results --------------------------------------------------------------------------
    def tip_results(self) -> list[dict]:
        """Per tip: tip [m], direction, radius [m], and initiation_angle's dict (with the
        centroids of the cells used)."""
        out = []
        for k, (t, d) in enumerate(zip(self.tips, self.directions())):
            r = initiation_angle(t, self.centroids, self.first_broken, direction=d,
                                 radius=self.radius[k], n_first=self.n_first,
                                 reach=self.reach, behind=self.behind if d is not None else 0.0)
            r.update({"tip": t.tolist(), "direction": None if d is None else d.tolist(),
                      "radius": self.radius[k], "n_first": self.n_first, "reach": self.reach,
                      "centroids": self.centroids[r["cells"]].tolist()})
            out.append(r)
        return out

    def angles(self, key: str = "angle") -> list[float]:
        """Initiation angle [deg from +x, (-90, 90]] at each tip, NaN where nothing broke
        (``key`` "angle_first": the line through the first N_FIRST cells instead)."""
        return [r[key] for r in self.tip_results()]

    def path_angles(self, damage, min_damage: float = CRACKED) -> list[dict]:
        """Per tip, ``path_angle`` of the cells with ``damage`` (m,) >= ``min_damage`` now
        (e.g. ``sim.damage()`` at the end of a run): where the crack went, not only where
        it started."""
        cracked = np.asarray(damage, float).reshape(-1) >= min_damage
        if self.cells_in is not None:
            cracked &= self.cells_in
        return [path_angle(t, self.centroids, cracked, direction=d,
                           behind=self.behind if d is not None else 0.0)
                for t, d in zip(self.tips, self.directions())]

    def result(self) -> dict:
        return {"definition": "orientation [deg, (-90, 90], from +x, counter-clockwise] of the "
                              "total-least-squares line through the centroids of the cells "
                              "within radius of the tip, not behind it, that broke until one "
                              "reach x radius from the tip did (the first n_first to break "
                              "where n_first is set; through the tip too with fewer than 3 "
                              "cells); angle_first: the first N_FIRST cells' line",
                "samples": self.samples, "last_step": self.last_step,
                "broken_cells": int((self.first_broken >= 0).sum()),
                "center": None if self.center is None else self.center.tolist(),
                "plane": "xyz"[self.plane[0]] + "-" + "xyz"[self.plane[1]],
                "tips": self.tip_results()}
