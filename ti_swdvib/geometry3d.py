"""3D specimens meshed with gmsh (OpenCASCADE kernel): a rock prism with a flaw.

All lengths are in metres and angles in degrees. :func:`prism_with_flaw` returns a
:class:`~ti_swdvib.mesh.Mesh` of 4-node tetrahedra (points (n, 3), positively oriented
cells (m, 4), nodes compact and renumbered along a Hilbert curve).

The prism is ``[0, width] x [0, depth] x [0, height]`` (x, y, z; the load axis is z).
The flaw is a thin cut of opening ``flaw_width`` removed from it with ``occ.cut``:

* ``flaw="through"``: a slab ``flaw_length`` long in the x-z plane, cut through the whole
  depth y: the 3D version of the 2D slit of :func:`ti_swdvib.geometry.slit_specimen`;
  its front is the two straight tip lines parallel to y.
* ``flaw="penny"``: an embedded flat cylinder (a disc of diameter ``flaw_length`` and
  thickness ``flaw_width``) at the centre; its front is the rim circle.
* ``flaw=None``: the plain prism.

``dip`` [deg] follows the 2D convention (``slit_specimen``, ``scenes/rock_tension.py``):
it is the angle between the flaw plane and the load axis z, measured in the x-z plane:
90 is a horizontal flaw (perpendicular to the load), 0 a vertical one. The flaw plane
holds the in-plane direction ``(sin dip, 0, cos dip)`` and y; its unit normal is
``(-cos dip, 0, sin dip)`` (z at dip 90). A flaw dipping ``a`` from the horizontal has
``dip = 90 - a``.

Mesh size: ``h`` in the far field, ``h_flaw`` within ``refine_radius`` (default
``2 h_flaw``) of the flaw front, graded linearly to ``h`` over a further ``2 h``
(gmsh Distance + Threshold fields on helper curves along the front: the tip lines
through the slab ends, the rim circle in the mid-plane of the disc). Tetrahedra are
meshed single-threaded and seeded (gmsh Delaunay, Netgen optimisation, as
``geometry.box``), so the same arguments give the same mesh.

The returned mesh has ``crack`` = dict(kind, center (3,), direction (3,) in-plane in
x-z, normal (3,), length, width, dip, front) where ``front`` is (2, 3) the centres of
the two tip lines (through) or (1, 3) the disc centre with ``radius`` (penny), and
``tips`` (k, 3): the points of the front in the mid-plane y = depth / 2 (the two tip-line
centres of a through flaw, the two rim points in the x-z mid-plane of a penny flaw).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError, MeshError
from .geometry import (_check_cell_count, _gmsh_model, _length, _number, _positive, _point,
                       _set_size, cached_mesh)
from .mesh import Mesh

__all__ = ["prism_with_flaw", "FLAWS"]

#: the kinds of flaw (None: no flaw)
FLAWS = ("through", "penny", None)


def _flaw_kind(flaw):
    if flaw is None or (isinstance(flaw, str) and flaw.lower() in ("none", "")):
        return None
    if isinstance(flaw, str) and flaw.lower() in ("through", "penny"):
        return flaw.lower()
    raise InputError("flaw", f"must be 'through', 'penny' or None (got {flaw!r})")


def _inside_distance(p: np.ndarray, size: np.ndarray) -> float:
    """Distance [m] from ``p`` to the surface of the box [0, size], negative outside."""
    return float(min(np.min(p), np.min(size - p)))


def _frame(dip: float):
    """(in-plane direction, normal) of a flaw at ``dip`` [deg] in the x-z plane."""
    t = math.radians(dip)
    direction = np.array([math.sin(t), 0.0, math.cos(t)])
    normal = np.array([-math.cos(t), 0.0, math.sin(t)])
    return direction, normal


@cached_mesh
def prism_with_flaw(width: float, depth: float, height: float, h: float, *,
                    flaw: str | None = "through", dip: float = 90.0,
                    flaw_length: float = 0.015, flaw_width: float = 5e-4,
                    h_flaw: float | None = None, refine_radius: float | None = None,
                    center=None, renumber: bool = True) -> Mesh:
    """Tetrahedral mesh of the prism ``[0, width] x [0, depth] x [0, height]`` [m] with a
    flaw at ``dip`` [deg] (see the module docstring for the geometry and conventions).

    width, depth, height: edge lengths along x, y, z [m] (z is the load axis);
    h: far-field mesh size [m]; flaw: "through", "penny" or None;
    dip: angle between the flaw plane and z [deg] (90: perpendicular to the load);
    flaw_length: the slab's length in the x-z plane (through) or the disc's diameter
    (penny) [m]; flaw_width: the cut's opening (slab or disc thickness) [m];
    h_flaw: mesh size at the flaw front [m] (default h/4, at most h);
    refine_radius: radius of the h_flaw zone around the front [m] (default 2 h_flaw);
    center: flaw centre (x, y, z) [m] (default the prism centre; a through flaw uses
    its x and z only); renumber: sort nodes and cells along a Hilbert curve.

    The flaw must lie inside the prism (in x-z for a through flaw, in 3D for a penny
    flaw) and leave a ligament of at least h_flaw / 2 to its surface; bad sizes raise
    InputError naming the parameter, a gmsh failure MeshError.
    """
    width = _length("width", width)
    depth = _length("depth", depth)
    height = _length("height", height)
    h = _positive("h", h)
    kind = _flaw_kind(flaw)
    size = np.array([width, depth, height])
    _check_cell_count(width * depth * height, h, dim=3)
    if h > size.max():
        raise InputError("h", f"must be <= the largest specimen size {size.max():g} m (got {h:g})")

    if kind is None:
        h_flaw = h
    else:
        dip = _number("dip", dip)
        if not -180.0 <= dip <= 180.0:
            raise InputError("dip", f"must be between -180 and 180 degrees (got {dip:g})")
        flaw_length = _length("flaw_length", flaw_length)
        flaw_width = _length("flaw_width", flaw_width)
        h_flaw = h / 4.0 if h_flaw is None else _positive("h_flaw", h_flaw)
        if h_flaw > h:
            raise InputError("h_flaw", f"must be <= h = {h:g} m (got {h_flaw:g})")
        radius = 2.0 * h_flaw if refine_radius is None \
            else _positive("refine_radius", refine_radius)
        if flaw_width >= flaw_length:
            raise InputError("flaw_width", f"must be < flaw_length = {flaw_length:g} m "
                                           f"(got {flaw_width:g})")
        # the refined zone: about pi r^2 per unit front length at h_flaw
        front_len = depth * 2.0 if kind == "through" else math.pi * flaw_length
        zone = min(width * depth * height, math.pi * (radius + h) ** 2 * front_len)
        _check_cell_count(zone, h_flaw, field="h_flaw", dim=3)
    c = 0.5 * size if center is None else _point("center", center, dim=3)
    if kind == "through":
        c[1] = 0.5 * depth

    name = "prism" if kind is None else f"prism_{kind}_flaw"
    crack = None
    tips = np.zeros((0, 3))
    with _gmsh_model(name) as gmsh:
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", 1)
        occ = gmsh.model.occ
        prism = occ.addBox(0.0, 0.0, 0.0, width, depth, height)
        helpers, sampling = [], 20
        if kind is not None:
            direction, normal = _frame(dip)
            if _inside_distance(c, size) <= 0:
                raise InputError("center", "must lie inside the specimen "
                                           f"(got {tuple(c.tolist())})")
            half = 0.5 * flaw_length
            if kind == "through":
                ends = np.stack([c - half * direction, c + half * direction])
                # corners of the slab in x-z: the ends +- the half opening along the normal
                corners = [e + s * 0.5 * flaw_width * normal for e in ends for s in (-1.0, 1.0)]
                ligament = min(min(p[0], width - p[0], p[2], height - p[2]) for p in corners)
                tips = ends.copy()
                front = ends.copy()
            else:
                # the disc's rim: its extreme points along x, z (the box's y is free)
                u = np.cross(normal, [0.0, 1.0, 0.0])  # = direction (in-plane, x-z)
                rim_ext = np.abs(u) * half + np.abs(normal) * 0.5 * flaw_width
                rim_ext[1] = half
                ligament = float(min(np.min(c - rim_ext), np.min(size - c - rim_ext)))
                tips = np.stack([c - half * direction, c + half * direction])
                front = c[None, :].copy()
            if ligament < 0.5 * h_flaw:
                raise InputError("flaw_length", f"a {kind} flaw {flaw_length:g} m long at dip "
                                 f"{dip:g} deg leaves a ligament of {max(ligament, 0.0):.3g} m to "
                                 f"the specimen surface; it must be >= h_flaw/2 = {0.5 * h_flaw:g} m "
                                 "(a shorter flaw or a larger specimen)")
            if kind == "through":
                # slab along +x about the origin, thickness along z, sticking out of the
                # prism in y (clean cut), turned about y to the in-plane direction, moved
                out = 0.1 * depth + flaw_width
                tool = occ.addBox(-half, -out, -0.5 * flaw_width, flaw_length,
                                  depth + 2.0 * out, flaw_width)
                # rotation about +y by a takes +x to (cos a, 0, -sin a) = (sin dip, 0, cos dip)
                occ.rotate([(3, tool)], 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, math.radians(dip - 90.0))
                occ.translate([(3, tool)], float(c[0]), 0.0, float(c[2]))
            else:
                base = c - 0.5 * flaw_width * normal
                axis = flaw_width * normal
                tool = occ.addCylinder(*map(float, base), *map(float, axis), half)
            result, _ = occ.cut([(3, prism)], [(3, tool)])
            volumes = [t for d, t in result if d == 3]
            if len(volumes) != 1:
                raise InputError("flaw_length", f"the {kind} flaw cuts the specimen into "
                                 f"{len(volumes)} pieces; it must lie inside it")
            # helper curves along the front (not part of the volume: their nodes are
            # dropped when the Mesh is built)
            if kind == "through":
                for t in tips:
                    p0 = occ.addPoint(float(t[0]), 0.0, float(t[2]))
                    p1 = occ.addPoint(float(t[0]), depth, float(t[2]))
                    helpers.append(occ.addLine(p0, p1))
                length = depth
            else:
                helpers.append(occ.addCircle(*map(float, c), half, zAxis=list(map(float, normal))))
                length = math.pi * flaw_length
            sampling = max(20, int(math.ceil(length / (0.25 * h_flaw))) + 1)
            crack = {"kind": kind, "center": c.copy(), "direction": direction, "normal": normal,
                     "length": flaw_length, "width": flaw_width, "dip": dip, "front": front}
            if kind == "penny":
                crack["radius"] = half
        occ.synchronize()
        if helpers:
            _set_size(gmsh, h, h_flaw, radius, curves=helpers, sampling=sampling)
        else:
            _set_size(gmsh, h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", min(h_flaw, flaw_width if kind else h) / 4.0)
        try:
            gmsh.model.mesh.generate(3)
        except Exception as exc:  # gmsh raises a bare Exception with its log text
            text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise MeshError(f"gmsh could not mesh {name}: {text}", field="geometry") from None
        mesh = Mesh.from_gmsh(name=name, dim=3)

    if mesh.dim != 3:
        raise MeshError(f"gmsh gave a {mesh.dim}D mesh for {name}", field="geometry")
    mesh.tips = tips
    mesh.crack = crack
    return mesh.renumber("hilbert") if renumber else mesh
