"""Specimen geometries meshed with gmsh (OpenCASCADE kernel).

All lengths are in metres and angles in degrees.  Every builder returns a
:class:`~ti_swdvib.mesh.Mesh` of 3-node triangles, ``box`` one of 4-node
tetrahedra; builders with a pre-crack or notch set ``mesh.tips`` (k, 2) [m]
and ``mesh.crack`` (a dict).

Mesh size: ``h`` in the far field and ``h_tip`` (default ``h / 4``) near
crack/notch tips, graded linearly over ``2 * h`` by a gmsh Threshold field.
Meshing runs single-threaded with the Frontal-Delaunay algorithm, so the
same arguments give the same mesh; tetrahedra are meshed with gmsh's Delaunay
algorithm and optimized by its Netgen pass, which removes the slivers that
would make the lattice softer (docs/physics_3d.md).

Because the same arguments give the same mesh, each process keeps the last meshes it
built (``MESH_CACHE_SIZE`` of them, ``MESH_CACHE_CELLS`` cells in all) and hands out
copies: a sweep over material or loading parameters, a notebook that rebuilds its scene,
or a test suite meshes each geometry once. ``clear_mesh_cache()`` empties it.
"""

from __future__ import annotations

import copy
import functools
import math
import threading
from contextlib import contextmanager

import numpy as np

from .errors import InputError, MeshError
from .lru import LRU
from .mesh import Mesh

__all__ = ["rectangle", "box", "slit_specimen", "plate_with_central_crack", "notched_beam",
           "clear_mesh_cache"]

# gmsh keeps global state and is not thread-safe: one model at a time per process.
_GMSH_LOCK = threading.RLock()

# Refuse sizes that would give more cells than this (a typo in h would
# otherwise hang gmsh or exhaust memory).
_MAX_CELLS = 20_000_000

# The size grows from h_tip to h over this many far-field sizes.
_GRADING_LENGTHS = 2.0

#: segments (at least) on a notched beam's round end (a half circle): its polygon's sagitta
#: is then under 2 % of the radius, and the notched beam's peak load at h_tip 0.6 mm is
#: 111.7 / 107.7 / 110.8 kN with 8 / 11 / 16 (134.1 kN with the 4 that h_tip gave it)
ARC_SEGMENTS = 8

# Geometric lengths below this cannot be built: OpenCASCADE merges points closer than
# its tolerance of 1e-7 m (a thinner slit or notch fails with "command not done").
_MIN_LENGTH = 1e-6


#: meshes a process keeps (geometry builder and arguments -> mesh), and the cells they
#: may hold in all (a 2D mesh costs ~40 B a cell)
MESH_CACHE_SIZE = 16
MESH_CACHE_CELLS = 2_000_000
_meshes = LRU(MESH_CACHE_SIZE, MESH_CACHE_CELLS, weigh=lambda mesh: len(mesh.cells))


def clear_mesh_cache() -> None:
    """Forget the meshes built so far: the next call of each builder runs gmsh."""
    with _GMSH_LOCK:
        _meshes.clear()


def _key(value):
    """A hashable key of a builder argument that equal arguments share; TypeError for an
    argument of another kind (the call is then not cached)."""
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return (type(value).__name__, value)
    if isinstance(value, np.ndarray):
        return ("array", value.shape, tuple(_key(v) for v in value.ravel().tolist()))
    if isinstance(value, (tuple, list)):
        return ("seq", tuple(_key(v) for v in value))
    raise TypeError(f"no mesh cache key for {type(value).__name__}")


def cached_mesh(builder):
    """Decorate a mesh builder: a call with the arguments of an earlier one returns a copy
    of that call's mesh (tips, crack and every other attribute included) instead of
    meshing again. Calls that raise are not kept."""
    name = f"{builder.__module__}.{builder.__qualname__}"

    @functools.wraps(builder)
    def build(*args, **kwargs):
        try:
            key = (name, _key(args), _key(sorted(kwargs.items())))
            hash(key)
        except TypeError:
            return builder(*args, **kwargs)
        with _GMSH_LOCK:
            hit = _meshes.get(key)
            if hit is not None:
                return copy.deepcopy(hit)
        mesh = builder(*args, **kwargs)
        with _GMSH_LOCK:
            _meshes.put(key, copy.deepcopy(mesh))
        return mesh

    return build


# ----------------------------------------------------------------- checks
def _number(field: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a number (got {value!r})") from None
    if not math.isfinite(v):
        raise InputError(field, f"must be finite (got {v})")
    return v


def _positive(field: str, value) -> float:
    v = _number(field, value)
    if v <= 0:
        raise InputError(field, f"must be > 0 (got {v:g})")
    return v


def _length(field: str, value) -> float:
    """A geometric length [m]: > 0 and above what the geometry kernel resolves."""
    v = _positive(field, value)
    if v < _MIN_LENGTH:
        raise InputError(field, f"must be >= {_MIN_LENGTH:g} m: the geometry kernel "
                                f"(OpenCASCADE) merges points closer than 1e-7 m (got {v:g} m)")
    return v


def _point(field: str, value, dim: int = 2) -> np.ndarray:
    what = "(x, y)" if dim == 2 else "(x, y, z)"
    try:
        p = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a point {what} in m (got {value!r})") from None
    if p.shape != (dim,) or not np.all(np.isfinite(p)):
        raise InputError(field, f"must be a finite point {what} in m (got {value!r})")
    return p


def _tip_size(h: float, h_tip) -> float:
    if h_tip is None:
        return h / 4.0
    h_tip = _positive("h_tip", h_tip)
    if h_tip > h:
        raise InputError("h_tip", f"must be <= h = {h:g} m (got {h_tip:g})")
    return h_tip


def _check_cell_count(area: float, h: float, field: str = "h", dim: int = 2) -> None:
    # An equilateral triangle of side h has area sqrt(3)/4 h^2, a regular tetrahedron
    # volume h^3 / (6 sqrt(2)).
    cell = math.sqrt(3.0) / 4.0 * h * h if dim == 2 else h ** 3 / (6.0 * math.sqrt(2.0))
    estimate = area / cell
    if estimate > _MAX_CELLS:
        raise InputError(field, f"gives about {estimate:.3g} cells (more than {_MAX_CELLS:.0e}); "
                                f"use a larger {field} (got {h:g} m)")


# ------------------------------------------------------------ gmsh session
@contextmanager
def _gmsh_model(name: str):
    """Open a fresh gmsh model with deterministic meshing options; clean up after.

    gmsh is initialized without signal handlers (``interruptible=False``)
    so this works off the main thread, and without the user's config files
    so results do not depend on them.  If gmsh is already initialized by the
    caller, their session is kept: only the model made here is removed.
    """
    import gmsh

    with _GMSH_LOCK:
        owner = not gmsh.isInitialized()
        if owner:
            gmsh.initialize(readConfigFiles=False, interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.option.setNumber("General.NumThreads", 1)
            gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay
            gmsh.option.setNumber("Mesh.RandomSeed", 1)
            # The size comes only from the background field set by each builder.
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
            gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
            gmsh.option.setNumber("Mesh.ElementOrder", 1)
            gmsh.option.setNumber("Mesh.RecombineAll", 0)
            gmsh.model.add(name)
            yield gmsh
        finally:
            if owner:
                gmsh.finalize()
            else:
                try:
                    gmsh.model.remove()
                except Exception:  # model may already be gone; nothing to restore
                    pass


def _graded(field, size: float, h: float, radius: float, points=(), curves=(),
            sampling: int = 20) -> int:
    """A Threshold field: ``size`` within ``radius`` of the points and curves, growing to h
    over _GRADING_LENGTHS x h beyond."""
    dist = field.add("Distance")
    if points:
        field.setNumbers(dist, "PointsList", list(points))
    if curves:
        field.setNumbers(dist, "CurvesList", list(curves))
        field.setNumber(dist, "Sampling", int(sampling))
    f = field.add("Threshold")
    field.setNumber(f, "InField", dist)
    field.setNumber(f, "SizeMin", size)
    field.setNumber(f, "SizeMax", h)
    field.setNumber(f, "DistMin", radius)
    field.setNumber(f, "DistMax", radius + _GRADING_LENGTHS * h)
    return f


def _set_size(gmsh, h: float, h_tip: float | None = None, radius: float = 0.0,
              points=(), curves=(), sampling: int = 20, fine=None) -> None:
    """Background size: ``h`` far away, ``h_tip`` within ``radius`` of the given entities;
    ``fine``: (curves, size) meshed at ``size`` (graded to h like the rest), the smaller
    of the two sizes where both apply."""
    field = gmsh.model.mesh.field
    if h_tip is None or not (points or curves):
        f = field.add("MathEval")
        field.setString(f, "F", repr(float(h)))
    else:
        f = _graded(field, h_tip, h, radius, points, curves, sampling)
    if fine is not None:
        both = field.add("Min")
        field.setNumbers(both, "FieldsList",
                         [f, _graded(field, fine[1], h, 0.0, curves=fine[0], sampling=sampling)])
        f = both
    field.setAsBackgroundMesh(f)
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)


def _generate(gmsh, name: str, dim: int = 2) -> Mesh:
    try:
        gmsh.model.mesh.generate(dim)
    except Exception as exc:  # gmsh raises a bare Exception with its log text
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MeshError(f"gmsh could not mesh {name}: {text}", field="geometry") from None
    return Mesh.from_gmsh(name=name, dim=dim)


# -------------------------------------------------------------- builders
@cached_mesh
def rectangle(width: float, height: float, h: float, *, origin=(0.0, 0.0)) -> Mesh:
    """Uniform triangle mesh of ``[x0, x0 + width] x [y0, y0 + height]``.

    Parameters: width, height, h (target edge length) in m; origin (x0, y0) in m.
    """
    width = _length("width", width)
    height = _length("height", height)
    h = _positive("h", h)
    x0, y0 = _point("origin", origin)
    _check_cell_count(width * height, h)
    with _gmsh_model("rectangle") as gmsh:
        gmsh.model.occ.addRectangle(x0, y0, 0.0, width, height)
        gmsh.model.occ.synchronize()
        _set_size(gmsh, h)
        return _generate(gmsh, "rectangle")


@cached_mesh
def box(wx: float, wy: float, wz: float, h: float, *, origin=(0.0, 0.0, 0.0)) -> Mesh:
    """Uniform tetrahedron mesh of ``[x0, x0 + wx] x [y0, y0 + wy] x [z0, z0 + wz]``.

    Parameters: wx, wy, wz (edge lengths of the box), h (target edge length) in m;
    origin (x0, y0, z0) in m.  Meshed by gmsh (OpenCASCADE box, Delaunay, Netgen
    optimization), single-threaded and seeded, so the same arguments give the same mesh.
    """
    wx, wy, wz = _length("wx", wx), _length("wy", wy), _length("wz", wz)
    h = _positive("h", h)
    x0, y0, z0 = _point("origin", origin, dim=3)
    _check_cell_count(wx * wy * wz, h, dim=3)
    with _gmsh_model("box") as gmsh:
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", 1)
        gmsh.model.occ.addBox(x0, y0, z0, wx, wy, wz)
        gmsh.model.occ.synchronize()
        _set_size(gmsh, h)
        return _generate(gmsh, "box", dim=3)


def _inside(p: np.ndarray, width: float, height: float) -> bool:
    return bool(0.0 < p[0] < width and 0.0 < p[1] < height)


def _box_distance(p: np.ndarray, width: float, height: float) -> float:
    """Distance [m] from ``p`` to the boundary of [0, width] x [0, height], negative outside."""
    return float(min(p[0], width - p[0], p[1], height - p[1]))


@cached_mesh
def slit_specimen(width: float, height: float, crack_length: float, dip: float, h: float, *,
                  crack_width: float = 5e-4, center=None, h_tip: float | None = None,
                  refine_radius: float | None = None, crack_end: str = "square") -> Mesh:
    """Rectangular specimen ``[0, width] x [0, height]`` with a straight pre-crack slit.

    The slit is a thin rectangle (``crack_length`` x ``crack_width``) cut out of the
    plate, its ends inside square (``crack_end="square"``: two re-entrant corners each)
    or half circles of diameter ``crack_width`` whose apexes are the tips
    (``crack_end="round"``, a saw cut's ends; the apex is a mesh node) or wedges whose
    flanks meet at the tips over ``SHARP_TAPER`` slit widths (``crack_end="sharp"``: a
    crack tip of zero radius, LEFM's sharp crack; the apex is a mesh node).  ``dip`` [deg] is the angle between the crack
    and the loading axis y: 90 gives a horizontal crack, 0 a vertical one; the
    crack direction is ``(sin(dip), cos(dip))``.  ``center`` (default: the
    specimen centre) must lie inside the specimen.  A slit end on or beyond
    the boundary makes an edge crack: the slit is taken to run out through the
    boundary (it must not cut the plate in two).  A tip inside must leave a
    ligament of at least ``h_tip / 2`` to the boundary.

    Sizes [m]: ``h`` far field, ``h_tip`` (default h/4) within
    ``refine_radius`` (default 2*h_tip) of each tip inside the specimen.

    The returned mesh has ``tips`` (k, 2): the centres of the slit ends (the apexes of
    round and sharp ones) that lie inside the specimen (k = 2 for an interior crack, 1 for an edge crack), and
    ``crack = dict(center, direction, length, width, dip, ends)`` where
    ``ends`` (2, 2) holds both slit-end centres.
    """
    width = _length("width", width)
    height = _length("height", height)
    crack_length = _length("crack_length", crack_length)
    dip = _number("dip", dip)
    h = _positive("h", h)
    crack_width = _length("crack_width", crack_width)
    h_tip = _tip_size(h, h_tip)
    radius = 2.0 * h_tip if refine_radius is None else _positive("refine_radius", refine_radius)

    if not -180.0 <= dip <= 180.0:
        raise InputError("dip", f"must be between -180 and 180 degrees (got {dip:g})")
    if crack_end not in SLIT_ENDS:
        raise InputError("crack_end", f"must be one of {', '.join(SLIT_ENDS)} (got {crack_end!r})")
    if crack_width >= crack_length:
        raise InputError("crack_width", f"must be < crack_length = {crack_length:g} m (got {crack_width:g})")
    if crack_width >= min(width, height):
        raise InputError("crack_width", f"must be < the specimen size {min(width, height):g} m "
                                        f"(got {crack_width:g})")
    c = np.array([width / 2.0, height / 2.0]) if center is None else _point("center", center)
    if not _inside(c, width, height):
        raise InputError("center", f"must lie inside the specimen 0 < x < {width:g}, "
                                   f"0 < y < {height:g} m (got ({c[0]:g}, {c[1]:g}))")
    _check_cell_count(width * height, h)

    theta = math.radians(dip)
    direction = np.array([math.sin(theta), math.cos(theta)])
    ends = np.stack([c - 0.5 * crack_length * direction, c + 0.5 * crack_length * direction])
    inside = [_inside(e, width, height) for e in ends]
    if not any(inside):
        raise InputError("crack_length", f"slit of length {crack_length:g} m through ({c[0]:g}, {c[1]:g}) "
                                         "cuts the specimen in two; it may cut the boundary at one end only")
    tips = ends[inside]
    normal = np.array([-direction[1], direction[0]])
    for tip in tips:
        # A tip just inside the boundary would leave a sliver ligament that cannot be
        # meshed well; the slit must either stop clearly inside or cut through.
        ligament = min(_box_distance(tip + k * 0.5 * crack_width * normal, width, height)
                       for k in (-1.0, 0.0, 1.0))
        if ligament < 0.5 * h_tip:
            raise InputError("crack_length", f"slit end at ({tip[0]:g}, {tip[1]:g}) leaves a ligament of "
                                             f"{max(ligament, 0.0):.3g} m to the boundary; it must be "
                                             f">= h_tip/2 = {0.5 * h_tip:g} m, or the slit must cut the boundary")
    # An end on or outside the boundary is an edge crack: extend that side of the
    # tool well past the specimen so the cut is clean (no corner left inside and
    # no coincident edges); this does not change the part of the slit inside.
    reach = math.hypot(width, height) + crack_width
    back = 0.5 * crack_length if inside[0] else reach
    front = 0.5 * crack_length if inside[1] else reach

    name = "slit_specimen"
    with _gmsh_model(name) as gmsh:
        occ = gmsh.model.occ
        plate = occ.addRectangle(0.0, 0.0, 0.0, width, height)
        # Slit built along +x around the origin, then turned to the crack direction
        # (angle from +x is 90 - dip) and moved to its centre.
        slit = _slot(occ, back, front, 0.5 * crack_width,
                     crack_end if inside[0] else "square", crack_end if inside[1] else "square")
        occ.rotate([(2, slit)], 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, math.radians(90.0 - dip))
        occ.translate([(2, slit)], float(c[0]), float(c[1]), 0.0)
        result, _ = occ.cut([(2, plate)], [(2, slit)])
        surfaces = [tag for dim, tag in result if dim == 2]
        if len(surfaces) != 1:
            raise InputError("crack_length", f"slit cuts the specimen into {len(surfaces)} pieces; "
                                             "it may cut the boundary at one end only")
        # Isolated helper points for the Distance field (their nodes are dropped later).
        tip_points = [occ.addPoint(float(x), float(y), 0.0) for x, y in tips]
        occ.synchronize()
        _set_size(gmsh, h, h_tip, radius, points=tip_points)
        mesh = _generate(gmsh, name)

    mesh.tips = tips.copy()
    mesh.crack = {
        "center": c.copy(),
        "direction": direction,
        "length": crack_length,
        "width": crack_width,
        "dip": dip,
        "ends": ends,
    }
    return mesh


#: the ends a slit can have (``slit_specimen``'s crack_end)
SLIT_ENDS = ("square", "round", "sharp")
#: length of a sharp end's taper, in slit widths (a 2 atan(1/4) = 28 deg wedge)
SHARP_TAPER = 2.0


def _slot(occ, back: float, front: float, r: float, back_end: str, front_end: str) -> int:
    """OCC surface of a slit along x from -back to +front, 2 r wide, each end "square",
    "round" (a half circle of radius r with its apex at the end, drawn as two quarter arcs
    so the apex is a corner of the cut: a mesh node) or "sharp" (the flanks meet at the end
    over a taper SHARP_TAPER slit widths long: a crack tip of zero radius, a mesh node)."""
    if back_end == front_end == "square":
        return occ.addRectangle(-back, -r, 0.0, back + front, 2.0 * r)
    p = occ.addPoint
    inset = {"square": 0.0, "round": r, "sharp": SHARP_TAPER * 2.0 * r}
    a, b = front - inset[front_end], -back + inset[back_end]
    p0, p1 = p(b, -r, 0.0), p(a, -r, 0.0)
    lines = [occ.addLine(p0, p1)]
    if front_end == "round":
        c, apex, p2 = p(a, 0.0, 0.0), p(front, 0.0, 0.0), p(a, r, 0.0)
        lines += [occ.addCircleArc(p1, c, apex), occ.addCircleArc(apex, c, p2)]
    elif front_end == "sharp":
        apex, p2 = p(front, 0.0, 0.0), p(a, r, 0.0)
        lines += [occ.addLine(p1, apex), occ.addLine(apex, p2)]
    else:
        p2 = p(a, r, 0.0)
        lines.append(occ.addLine(p1, p2))
    p3 = p(b, r, 0.0)
    lines.append(occ.addLine(p2, p3))
    if back_end == "round":
        c, apex = p(b, 0.0, 0.0), p(-back, 0.0, 0.0)
        lines += [occ.addCircleArc(p3, c, apex), occ.addCircleArc(apex, c, p0)]
    elif back_end == "sharp":
        apex = p(-back, 0.0, 0.0)
        lines += [occ.addLine(p3, apex), occ.addLine(apex, p0)]
    else:
        lines.append(occ.addLine(p3, p0))
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def plate_with_central_crack(width: float, height: float, crack_length: float, h: float, *,
                             crack_width: float = 5e-4, h_tip: float | None = None) -> Mesh:
    """Plate ``[0, width] x [0, height]`` [m] with a central horizontal slit (dip = 90 deg).

    See :func:`slit_specimen` for the meaning of the arguments and attributes.
    """
    return slit_specimen(width, height, crack_length, 90.0, h, crack_width=crack_width, h_tip=h_tip)


@cached_mesh
def notched_beam(length: float, height: float, notch_depth: float, h: float, *,
                 notch_width: float = 1e-3, h_tip: float | None = None,
                 notch_tip: str = "square", arc_segments: int = ARC_SEGMENTS) -> Mesh:
    """Beam ``[0, length] x [0, height]`` [m] with a central notch cut up from the bottom.

    The notch is ``notch_width`` wide and ``notch_depth`` deep, centred at
    ``x = length / 2``; ``notch_tip`` "square" ends it flat (two re-entrant corners),
    "round" in a half circle of diameter ``notch_width`` (a saw cut's end) whose apex is at
    ``notch_depth``.  Sizes [m]: ``h`` far field, ``h_tip`` (default h/4)
    at the notch tip and along the ligament above it (the expected crack path). A round
    end's half circle is meshed with at least ``arc_segments`` segments (cells of at most
    pi notch_width / (2 arc_segments) along it, graded to h like the rest; finer where
    h_tip is): a coarser polygon blunts the notch, and the peak load of a notched beam then
    moves with h_tip (at h_tip 0.6 mm 134.1 kN with the 4 segments h_tip gave the arc,
    111.7 kN with 8; docs/accuracy_report.md).

    The returned mesh has ``tips = [[length / 2, notch_depth]]`` and
    ``crack = dict(center, direction, length, width, dip, ends)`` describing
    the notch (direction (0, 1), dip 0).
    """
    length = _length("length", length)
    height = _length("height", height)
    notch_depth = _length("notch_depth", notch_depth)
    h = _positive("h", h)
    notch_width = _length("notch_width", notch_width)
    h_tip = _tip_size(h, h_tip)
    if notch_depth >= height:
        raise InputError("notch_depth", f"must be < height = {height:g} m (got {notch_depth:g})")
    if height - notch_depth < 0.5 * h_tip:
        raise InputError("notch_depth", f"must leave a ligament >= h_tip/2 = {0.5 * h_tip:g} m "
                                        f"(got {notch_depth:g} of height {height:g} m)")
    if notch_width >= length:
        raise InputError("notch_width", f"must be < length = {length:g} m (got {notch_width:g})")
    if notch_tip not in ("square", "round"):
        raise InputError("notch_tip", f"must be 'square' or 'round' (got {notch_tip!r})")
    if isinstance(arc_segments, bool) or not isinstance(arc_segments, (int, np.integer)) \
            or arc_segments < 2:
        raise InputError("arc_segments", f"must be an integer >= 2 (got {arc_segments!r})")
    if notch_tip == "round" and 0.5 * notch_width > notch_depth:
        raise InputError("notch_width", f"must be <= 2 notch_depth = {2 * notch_depth:g} m for a "
                                        f"round notch tip (got {notch_width:g})")
    _check_cell_count(length * height, h)

    xc = 0.5 * length
    tip = np.array([xc, notch_depth])
    radius = h_tip
    name = "notched_beam"
    with _gmsh_model(name) as gmsh:
        occ = gmsh.model.occ
        beam = occ.addRectangle(0.0, 0.0, 0.0, length, height)
        # The notch tool sticks out below the beam so no edges coincide in the cut.
        below = max(notch_depth, notch_width)
        if notch_tip == "square":
            notch = occ.addRectangle(xc - 0.5 * notch_width, -below, 0.0, notch_width,
                                     notch_depth + below)
        else:
            # two quarter arcs, so that the apex is a corner of the cut (a mesh node)
            r = 0.5 * notch_width
            yc = notch_depth - r
            pts = [occ.addPoint(x, y, 0.0) for x, y in
                   ((xc - r, -below), (xc + r, -below), (xc + r, yc), (xc, notch_depth),
                    (xc - r, yc))]
            centre = occ.addPoint(xc, yc, 0.0)
            lines = [occ.addLine(pts[0], pts[1]), occ.addLine(pts[1], pts[2]),
                     occ.addCircleArc(pts[2], centre, pts[3]),
                     occ.addCircleArc(pts[3], centre, pts[4]), occ.addLine(pts[4], pts[0])]
            notch = occ.addPlaneSurface([occ.addCurveLoop(lines)])
        result, _ = occ.cut([(2, beam)], [(2, notch)])
        if len([t for d, t in result if d == 2]) != 1:
            raise MeshError(f"notch cut gave {len(result)} surfaces, expected 1", field="geometry")
        # Helper segment (not part of the surface) along the ligament, tip to top.
        p_tip = occ.addPoint(xc, notch_depth, 0.0)
        p_top = occ.addPoint(xc, height, 0.0)
        ligament = occ.addLine(p_tip, p_top)
        occ.synchronize()
        sampling = max(20, int(math.ceil((height - notch_depth) / (0.25 * h_tip))) + 1)
        fine = None
        if notch_tip == "round":
            arcs = [t for _, t in gmsh.model.getEntities(1) if gmsh.model.getType(1, t) == "Circle"]
            fine = (arcs, 0.5 * math.pi * notch_width / arc_segments)
        _set_size(gmsh, h, h_tip, radius, points=[p_tip], curves=[ligament], sampling=sampling,
                  fine=fine)
        mesh = _generate(gmsh, name)

    mesh.tips = tip[None, :].copy()
    mesh.crack = {
        "center": np.array([xc, 0.5 * notch_depth]),
        "direction": np.array([0.0, 1.0]),
        "length": notch_depth,
        "width": notch_width,
        "dip": 0.0,
        "ends": np.array([[xc, 0.0], [xc, notch_depth]]),
    }
    return mesh
