"""Unstructured simplex meshes for the lattice model.

Planar 3-node triangle meshes (2D) and 4-node tetrahedron meshes (3D).  ``dim``,
``nodes_per_cell`` and ``cell_type`` (ti_swdvib/cells.py) say which.

All coordinates are in metres, areas in m^2, volumes in m^3, angles in radians
unless a name says ``_deg``.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError, MeshError

__all__ = ["Mesh", "hilbert_index", "morton_index", "hilbert_index_3d", "morton_index_3d"]

# Lower-dimensional boundary/marker elements that mesh files often carry next
# to the triangles; they carry no material, so reading ignores them.
_IGNORED_CELL_TYPES = frozenset({"vertex", "line", "line3", "line4", "line5", "line6"})

# Relative tolerances (see Mesh docstring).
_FLAT_Z_RTOL = 1e-12  # |z| below this * scale counts as a planar mesh
_DEGENERATE_RTOL = 1e-12  # |A| <= this * (longest edge)^2 is a degenerate cell
_DUPLICATE_NODE_RTOL = 1e-9  # nodes closer than this * bbox diagonal coincide

# Bits per axis of the space-filling-curve grid used by Mesh.renumber.
_CURVE_BITS = 16


def _one_line(text: object, limit: int = 200) -> str:
    """First line of ``text``, shortened, so error messages stay one line."""
    line = str(text).strip().splitlines()[0] if str(text).strip() else ""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _describe(exc: BaseException, path: Path) -> str:
    """One-line reason for a meshio failure."""
    if isinstance(exc, ModuleNotFoundError):
        return (f"the {path.suffix} format needs the Python package {exc.name!r}, which is not "
                "installed; use .vtu or .msh")
    if isinstance(exc, SystemExit):
        return f"not a readable {path.suffix or 'mesh'} file"
    text = _one_line(exc)
    if "deduce file format" in text or "Unknown format" in text:
        return f"unknown mesh format {path.suffix!r}; use e.g. .msh, .vtu or .xdmf"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _group_equal_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort integer rows lexicographically (stable) and flag repeats.

    Returns ``(order, same_as_previous)`` where ``rows[order]`` is sorted and
    ``same_as_previous[k]`` is True when sorted row ``k + 1`` equals sorted row ``k``.
    """
    # np.lexsort sorts by the last key first, so pass the columns reversed;
    # it is stable, so equal rows keep their original (ascending) order.
    order = np.lexsort(rows.T[::-1])
    srt = rows[order]
    same = np.all(srt[1:] == srt[:-1], axis=1)
    return order, same


def hilbert_index(ix: np.ndarray, iy: np.ndarray, bits: int = _CURVE_BITS) -> np.ndarray:
    """Hilbert-curve index of integer grid coordinates in ``[0, 2**bits)`` (vectorized):
    a bijection onto ``[0, 4**bits)`` whose consecutive indices are grid neighbours (the
    order ``Mesh.renumber("hilbert")`` sorts nodes and cells by)."""
    x = np.asarray(ix, dtype=np.int64).copy()
    y = np.asarray(iy, dtype=np.int64).copy()
    n = np.int64(1) << bits
    d = np.zeros(x.shape, dtype=np.int64)
    s = n >> 1
    while s > 0:
        rx = (x & s) > 0
        ry = (y & s) > 0
        d += s * s * ((3 * rx.astype(np.int64)) ^ ry.astype(np.int64))
        # Rotate the quadrant so the sub-curve has the canonical orientation.
        flip = (~ry) & rx
        x = np.where(flip, n - 1 - x, x)
        y = np.where(flip, n - 1 - y, y)
        swap = ~ry
        x, y = np.where(swap, y, x), np.where(swap, x, y)
        s >>= 1
    return d


def hilbert_index_3d(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray,
                     bits: int = _CURVE_BITS) -> np.ndarray:
    """Hilbert-curve index of 3D integer grid coordinates in ``[0, 2**bits)`` (vectorized,
    Skilling's transpose algorithm): a bijection onto ``[0, 8**bits)`` whose consecutive
    indices are grid neighbours (``Mesh.renumber("hilbert")`` of tetrahedron meshes)."""
    X = [np.asarray(v, dtype=np.int64).copy() for v in (ix, iy, iz)]
    q = np.int64(1) << (bits - 1)
    while q > 1:  # inverse undo of the excess work
        p = q - 1
        for i in range(3):
            on = (X[i] & q) != 0
            X[0] = np.where(on, X[0] ^ p, X[0])
            t = np.where(on, 0, (X[0] ^ X[i]) & p)
            X[0] ^= t
            X[i] ^= t
        q >>= 1
    for i in (1, 2):  # Gray encode
        X[i] ^= X[i - 1]
    t = np.zeros_like(X[0])
    q = np.int64(1) << (bits - 1)
    while q > 1:
        t = np.where((X[2] & q) != 0, t ^ (q - 1), t)
        q >>= 1
    d = np.zeros_like(X[0])
    for b in range(bits - 1, -1, -1):  # the transposed index, most significant bit first
        for i in range(3):
            d = (d << 1) | (((X[i] ^ t) >> b) & 1)
    return d


def morton_index_3d(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray,
                    bits: int = _CURVE_BITS) -> np.ndarray:
    """Morton (Z-order) index of 3D integer grid coordinates in ``[0, 2**bits)``: the bits
    of x, y and z interleaved, x in the lowest."""
    out = np.zeros(np.shape(ix), dtype=np.int64)
    for axis, v in enumerate((ix, iy, iz)):
        v = np.asarray(v, dtype=np.int64)
        for b in range(bits):
            out |= ((v >> b) & 1) << (3 * b + axis)
    return out


def morton_index(ix: np.ndarray, iy: np.ndarray, bits: int = _CURVE_BITS) -> np.ndarray:
    """Morton (Z-order) index of integer grid coordinates in ``[0, 2**bits)`` (vectorized):
    the bits of x and y interleaved, x in the lowest (``Mesh.renumber("morton")``)."""

    def spread(v: np.ndarray) -> np.ndarray:
        # Insert a zero bit between consecutive bits (16 -> 32 bits).
        v = np.asarray(v, dtype=np.uint64) & np.uint64(0xFFFFFFFF)
        for shift, mask in ((16, 0x0000FFFF0000FFFF), (8, 0x00FF00FF00FF00FF),
                            (4, 0x0F0F0F0F0F0F0F0F), (2, 0x3333333333333333),
                            (1, 0x5555555555555555)):
            v = (v | (v << np.uint64(shift))) & np.uint64(mask)
        return v

    del bits  # the spread above covers up to 32 bits per axis
    return (spread(ix) | (spread(iy) << np.uint64(1))).astype(np.int64)


class Mesh:
    """A planar mesh of 3-node triangles, or a mesh of 4-node tetrahedra.

    Parameters
    ----------
    points : array_like, shape (n, 2) or (n, 3)
        Node coordinates [m].  With triangles a z column is accepted only if the
        mesh is flat (all ``|z| <= 1e-12 * scale``); it is dropped.  Tetrahedra
        need (n, 3).
    cells : array_like of int, shape (m, 3) or (m, 4)
        Node indices of each triangle or tetrahedron (0-based).
    validate : bool
        Check the mesh (see below).  Turn off only for meshes known to be valid.
    name : str
        Free label, used in ``repr`` and output files.

    Validation (``validate=True``) rejects, with :class:`MeshError`: an empty
    mesh, out-of-range node indices, degenerate cells (repeated node, or
    ``|A| <= 1e-12 * (longest edge)^2``, for tetrahedra ``|V| <= 1e-12 *
    (longest edge)^3``), duplicate cells (same node set) and duplicate nodes
    (closer than ``1e-9`` times the bounding-box diagonal).
    Nodes used by no cell are dropped with a warning and the cells renumbered.
    Clockwise triangles (tetrahedra of negative volume) are always reoriented by
    swapping their local nodes 1 and 2; their number is kept in ``reoriented``.
    Afterwards every cell has positive area (volume).

    Attributes
    ----------
    points : ndarray float64 (n, dim), read-only, C-contiguous [m]
    cells : ndarray int32 (m, dim + 1), read-only, counter-clockwise (positive)
    dim : int (2 or 3)
    nodes_per_cell : int (3 or 4)
    cell_type : cells.CellType (TRIANGLE or TETRAHEDRON)
    reoriented : int, number of cells reoriented
    name : str
    tips : ndarray (k, dim) [m], crack/notch tip points set by specimen builders
        (empty when there are none)
    crack : dict or None, pre-crack description set by specimen builders
    """

    def __init__(self, points, cells, *, validate: bool = True, name: str = ""):
        from .cells import for_dim

        self.name = str(name)
        self.dim = 3 if np.ndim(cells) == 2 and np.shape(cells)[1] == 4 else 2
        self.nodes_per_cell = self.dim + 1
        self.cell_type = for_dim(self.dim)
        self.tips = np.zeros((0, self.dim))
        self.crack: dict | None = None
        self._cache: dict = {}

        pts = self._as_points(points, self.dim)
        cls = self._as_cells(cells)
        if validate:
            pts, cls = self._validate(pts, cls)

        # Reorient clockwise cells by swapping two corners (cheap, so always done).
        area2 = self._signed_measure(pts, cls)
        cw = area2 < 0
        self.reoriented = int(np.count_nonzero(cw))
        if self.reoriented:
            cls = cls.copy()
            cls[cw, 1], cls[cw, 2] = cls[cw, 2].copy(), cls[cw, 1].copy()

        self.points = np.ascontiguousarray(pts, dtype=np.float64)
        self.cells = np.ascontiguousarray(cls, dtype=np.int32)
        # Read-only so that cached derived arrays cannot go stale.
        self.points.flags.writeable = False
        self.cells.flags.writeable = False

    # ------------------------------------------------------------------ input
    @staticmethod
    def _as_points(points, dim: int = 2) -> np.ndarray:
        try:
            pts = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MeshError(f"points must be an (n, {dim}) array of floats [m] ({_one_line(exc)})",
                            field="mesh.points") from None
        if dim == 3 and (pts.ndim != 2 or pts.shape[1] != 3):
            raise MeshError(f"points of a tetrahedron mesh must have shape (n, 3) (got {pts.shape})",
                            field="mesh.points")
        if pts.ndim != 2 or pts.shape[1] not in (2, 3):
            raise MeshError(f"points must have shape (n, 2) or (n, 3) (got {pts.shape})",
                            field="mesh.points")
        if not np.all(np.isfinite(pts)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
            raise MeshError(f"points must be finite (node {bad} is {pts[bad].tolist()})",
                            field="mesh.points")
        if pts.shape[1] == 3 and dim == 2:
            xy = pts[:, :2]
            if len(pts):
                scale = max(float(np.max(np.abs(xy))), float(np.ptp(xy, axis=0).max()))
            else:
                scale = 0.0
            scale = scale if scale > 0 else 1.0
            zmax = float(np.max(np.abs(pts[:, 2]))) if len(pts) else 0.0
            if zmax > _FLAT_Z_RTOL * scale:
                raise MeshError(f"points must lie in the x-y plane (max |z| = {zmax:.3g} m); "
                                "only planar 2D meshes are supported",
                                field="mesh.points")
            pts = xy
        return np.ascontiguousarray(pts)

    @staticmethod
    def _as_cells(cells) -> np.ndarray:
        arr = np.asarray(cells)
        if arr.ndim != 2 or arr.shape[1] not in (3, 4):
            raise MeshError(f"cells must have shape (m, 3) (3-node triangles) or (m, 4) "
                            f"(4-node tetrahedra) (got {arr.shape})", field="mesh.cells")
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            if not (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr))
                    and np.all(arr == np.round(arr))):
                raise MeshError(f"cells must hold integer node indices (got dtype {arr.dtype})",
                                field="mesh.cells")
        return arr.astype(np.int64)

    @staticmethod
    def _signed_area2(pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """Twice the signed area of each cell [m^2] (positive when counter-clockwise)."""
        p0, p1, p2 = pts[cls[:, 0]], pts[cls[:, 1]], pts[cls[:, 2]]
        a, b = p1 - p0, p2 - p0
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    @staticmethod
    def _signed_volume6(pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """Six times the signed volume of each tetrahedron [m^3] (positive when positively
        oriented: det[x1 - x0, x2 - x0, x3 - x0] > 0)."""
        p0 = pts[cls[:, 0]]
        a, b, c = pts[cls[:, 1]] - p0, pts[cls[:, 2]] - p0, pts[cls[:, 3]] - p0
        return np.einsum("mi,mi->m", np.cross(a, b), c)

    @classmethod
    def _signed_measure(cls_, pts: np.ndarray, cls: np.ndarray) -> np.ndarray:
        """Twice the signed area (triangles) or six times the signed volume (tetrahedra)."""
        if cls.shape[1] == 3:
            return cls_._signed_area2(pts, cls)
        return cls_._signed_volume6(pts, cls)

    @classmethod
    def _validate(cls_, pts: np.ndarray, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, m = len(pts), len(cls)
        what = "triangle" if cls.shape[1] == 3 else "tetrahedron"
        if n == 0 or m == 0:
            raise MeshError(f"mesh is empty ({n} nodes, {m} cells); at least one {what} is needed")
        if n > np.iinfo(np.int32).max:
            raise MeshError(f"too many nodes ({n}); at most {np.iinfo(np.int32).max} are supported")

        bad = np.flatnonzero(np.any((cls < 0) | (cls >= n), axis=1))
        if bad.size:
            c = int(bad[0])
            raise MeshError(f"{bad.size} cell(s) use node indices outside 0..{n - 1}, "
                            f"first is cell {c} with nodes {cls[c].tolist()}")

        if cls.shape[1] == 3:
            repeated = (cls[:, 0] == cls[:, 1]) | (cls[:, 1] == cls[:, 2]) | (cls[:, 2] == cls[:, 0])
            area2 = cls_._signed_area2(pts, cls)
            edges = pts[cls[:, [1, 2, 0]]] - pts[cls]
            lmax2 = np.max(np.einsum("mek,mek->me", edges, edges), axis=1)
            flat = np.abs(0.5 * area2) <= _DEGENERATE_RTOL * lmax2
            bad = np.flatnonzero(repeated | flat)
            if bad.size:
                raise MeshError(f"{bad.size} degenerate cell(s) (zero area or repeated node), "
                                f"first is cell {int(bad[0])}; cells must be proper triangles")
        else:
            srt = np.sort(cls, axis=1)
            repeated = np.any(srt[:, 1:] == srt[:, :-1], axis=1)
            vol6 = cls_._signed_volume6(pts, cls)
            pairs = np.array([(0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3)])
            edges = pts[cls[:, pairs[:, 1]]] - pts[cls[:, pairs[:, 0]]]
            lmax = np.sqrt(np.max(np.einsum("mek,mek->me", edges, edges), axis=1))
            flat = np.abs(vol6 / 6.0) <= _DEGENERATE_RTOL * lmax ** 3
            bad = np.flatnonzero(repeated | flat)
            if bad.size:
                raise MeshError(f"{bad.size} degenerate cell(s) (zero volume or repeated node), "
                                f"first is cell {int(bad[0])}; cells must be proper tetrahedra",
                                field="mesh.cells")

        order, same = _group_equal_rows(np.sort(cls, axis=1))
        if np.any(same):
            k = np.flatnonzero(same)
            dup = order[k + 1]  # the later cell of each equal pair (order is stable)
            first = int(np.argmin(dup))
            raise MeshError(f"{k.size} duplicate cell(s) (same nodes as another cell), "
                            f"first is cell {int(dup[first])} (same as cell {int(order[k[first]])})")

        used = np.zeros(n, dtype=bool)
        used[cls.ravel()] = True
        if not np.all(used):
            unused = np.flatnonzero(~used)
            warnings.warn(f"mesh: dropped {unused.size} node(s) used by no cell "
                          f"(first is node {int(unused[0])}); nodes were renumbered",
                          stacklevel=3)
            pts, cls = cls_._compact(pts, cls, used)

        pair = cls_._find_duplicate_nodes(pts)
        if pair is not None:
            count, (i, j) = pair
            raise MeshError(f"{count} pair(s) of coincident nodes (closer than "
                            f"{_DUPLICATE_NODE_RTOL:g} x bbox diagonal), first is nodes {i} and {j}; "
                            "nodes must be distinct")
        return pts, cls

    @staticmethod
    def _compact(pts: np.ndarray, cls: np.ndarray, used: np.ndarray | None = None):
        """Drop nodes no cell uses; return renumbered ``(points, cells)``."""
        if used is None:
            used = np.zeros(len(pts), dtype=bool)
            used[cls.ravel()] = True
        new_index = np.cumsum(used) - 1
        return pts[used], new_index[cls]

    @staticmethod
    def _find_duplicate_nodes(pts: np.ndarray):
        """Return ``(count, (i, j))`` for coincident node pairs, or None.

        Nodes closer than ``tol`` (per axis) share a cell of a grid of spacing
        ``2*tol`` for at least one of the 2^dim half-spacing shifts, so sorting
        by grid key finds them in O(n log n) without an O(n^2) comparison.
        """
        if len(pts) < 2:
            return None
        lo = pts.min(axis=0)
        diag = float(np.hypot(*(pts.max(axis=0) - lo))) if pts.shape[1] == 2 else \
            float(np.linalg.norm(pts.max(axis=0) - lo))
        tol = _DUPLICATE_NODE_RTOL * diag
        if tol == 0.0:
            return (len(pts) - 1, (0, 1))
        rel = (pts - lo) / (2.0 * tol)
        found = []
        for shift in itertools.product((0.0, 0.5), repeat=pts.shape[1]):
            keys = np.floor(rel + np.array(shift)).astype(np.int64)
            order, same = _group_equal_rows(keys)
            k = np.flatnonzero(same)
            if k.size:
                a, b = order[k], order[k + 1]
                close = np.all(np.abs(pts[a] - pts[b]) <= tol, axis=1)
                if np.any(close):
                    found.append(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)[close])
        if not found:
            return None
        pairs = np.unique(np.concatenate(found), axis=0)
        return len(pairs), (int(pairs[0, 0]), int(pairs[0, 1]))

    # --------------------------------------------------------------- file I/O
    @classmethod
    def read(cls, path) -> "Mesh":
        """Read a triangle or tetrahedron mesh with meshio (format from the suffix: .msh,
        .vtu, .xdmf, ...).

        Triangle blocks are merged; vertex and line blocks (boundary markers)
        are ignored; any other cell type is an error.  A file with tetra blocks is
        a 3D mesh: its tetra blocks are merged and its triangle blocks (boundary
        faces) ignored; any other cell type (hexahedron, wedge, pyramid, quad,
        quadratic tetra10, ...) makes it a mixed mesh, which is an error.
        """
        import meshio  # local: only needed for file I/O

        path = Path(path)
        if not path.exists():
            raise MeshError(f"cannot read {path}: file not found")
        if path.is_dir():
            raise MeshError(f"cannot read {path}: is a folder, expected a mesh file")
        if path.stat().st_size == 0:
            raise MeshError(f"cannot read {path}: file is empty")
        sink = io.StringIO()
        try:
            # meshio prints its own errors and may call sys.exit(1) on a bad file;
            # keep its output out of the terminal and turn everything into one line.
            with warnings.catch_warnings(), contextlib.redirect_stdout(sink), \
                    contextlib.redirect_stderr(sink):
                warnings.simplefilter("ignore")
                data = meshio.read(path)
        except (Exception, SystemExit) as exc:
            raise MeshError(f"cannot read {path}: {_describe(exc, path)}") from None

        if any(block.type == "tetra" for block in data.cells):
            return cls._read_tetra(data, path)
        tri_blocks, other = [], set()
        for block in data.cells:
            if block.type == "triangle":
                tri_blocks.append(np.asarray(block.data))
            elif block.type not in _IGNORED_CELL_TYPES:
                other.add(block.type)
        if other:
            found = ", ".join(sorted(other | ({"triangle"} if tri_blocks else set())))
            extra = " (tetrahedra are not supported yet)" if any(t.startswith("tetra") for t in other) else ""
            raise MeshError(f"cannot use {path}: found cell types {found}; "
                            f"only 3-node triangles are supported{extra}")
        if not tri_blocks or sum(len(b) for b in tri_blocks) == 0:
            raise MeshError(f"cannot use {path}: no triangles found; a 2D mesh of 3-node triangles is needed")
        return cls(data.points, np.concatenate(tri_blocks, axis=0), name=path.stem)

    @classmethod
    def _read_tetra(cls, data, path: Path) -> "Mesh":
        """The tetrahedron mesh of meshio ``data`` (which has tetra blocks)."""
        tet_blocks, other = [], set()
        for block in data.cells:
            if block.type == "tetra":
                tet_blocks.append(np.asarray(block.data))
            elif block.type not in _IGNORED_CELL_TYPES | {"triangle"}:
                other.add(block.type)
        if other:
            raise MeshError(f"cannot use {path}: mixed mesh, found cell types "
                            f"{', '.join(sorted(other | {'tetra'}))}; a 3D mesh must be 4-node "
                            "tetrahedra only", field="mesh.cells")
        points = np.asarray(data.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise MeshError(f"cannot use {path}: tetrahedra need 3D points (got shape "
                            f"{points.shape})", field="mesh.points")
        return cls(points, np.concatenate(tet_blocks, axis=0), name=path.stem)

    def write(self, path) -> Path:
        """Write the mesh with meshio (format from the suffix, e.g. .vtu, .msh, .xdmf).

        The file is written to a temporary file in the same folder and moved
        into place, so readers never see a partial file.  XDMF is written with
        inline XML data so that it is a single self-contained file.
        """
        import meshio

        path = Path(path)
        suffix = path.suffix.lower()
        if not suffix:
            raise MeshError(f"cannot write {path}: no suffix; use e.g. .vtu, .msh or .xdmf",
                            field="mesh.path")
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise MeshError(f"cannot write {path}: folder {folder} does not exist", field="mesh.path")
        pts3 = np.zeros((self.n_nodes, 3))
        pts3[:, :self.dim] = self.points  # most formats expect 3D points
        out = meshio.Mesh(pts3, [(self.cell_type.export_name, np.asarray(self.cells))])
        kwargs = {"data_format": "XML"} if suffix in (".xdmf", ".xmf") else {}
        from .atomic import atomic_path
        try:
            with atomic_path(path) as tmp, contextlib.redirect_stdout(io.StringIO()), \
                    contextlib.redirect_stderr(io.StringIO()):
                meshio.write(tmp, out, **kwargs)
        except (Exception, SystemExit) as exc:
            raise MeshError(f"cannot write {path}: {_describe(exc, path)}", field="mesh.path") from None
        return path

    @classmethod
    def from_gmsh(cls, *, name: str | None = None, dim: int | None = None) -> "Mesh":
        """Build a Mesh from the current gmsh model (initialized and meshed).

        Uses the nodes and the 3-node triangles (gmsh element type 2) of
        dimension 2, or with ``dim`` 3 (the default when the model has 3D
        elements) the 4-node tetrahedra (type 4) of dimension 3.  Nodes not used
        by a cell (gmsh keeps nodes on isolated geometry points and helper curves)
        are dropped silently.
        """
        import gmsh

        if not gmsh.isInitialized():
            raise MeshError("gmsh is not initialized; call gmsh.initialize() and mesh the model first",
                            field="gmsh")
        if dim is None:
            dim = 3 if len(gmsh.model.mesh.getElements(dim=3)[0]) else 2
        # gmsh element type, nodes per cell, what they are, what is missing
        kind, nv, what, missing = {2: (2, 3, "3-node triangles", "2D triangles"),
                                   3: (4, 4, "4-node tetrahedra", "tetrahedra")}[dim]
        tags, coords, _ = gmsh.model.mesh.getNodes()
        types, _, elem_nodes = gmsh.model.mesh.getElements(dim=dim)
        bad = sorted({gmsh.model.mesh.getElementProperties(t)[0] for t in types if t != kind})
        if bad:
            raise MeshError(f"gmsh model has {dim}D elements of type {', '.join(bad)}; "
                            f"only {what} are supported", field="gmsh")
        blocks = [np.asarray(nodes, dtype=np.int64) for t, nodes in zip(types, elem_nodes)
                  if t == kind]
        if not blocks or sum(len(b) for b in blocks) == 0:
            raise MeshError(f"gmsh model has no {missing}; generate a {dim}D mesh first",
                            field="gmsh")
        return cls._from_gmsh_nodes(gmsh, tags, coords, blocks, nv, name)

    @classmethod
    def _from_gmsh_nodes(cls, gmsh, tags, coords, blocks, nodes_per_cell, name):
        """The Mesh of gmsh node tags/coordinates and element node blocks."""
        tags = np.asarray(tags, dtype=np.int64)
        # gmsh tags are 1-based and may have gaps: map them to 0-based rows.
        lookup = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        lookup[tags] = np.arange(len(tags))
        cells = lookup[np.concatenate(blocks).reshape(-1, nodes_per_cell)]
        pts = np.asarray(coords, dtype=np.float64).reshape(-1, 3)
        pts, cells = cls._compact(pts, cells)
        if name is None:
            name = gmsh.model.getCurrent()
        return cls(pts, cells, name=name)

    # ------------------------------------------------------------- geometry
    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.points.shape[0])

    @property
    def n_cells(self) -> int:
        """Number of cells."""
        return int(self.cells.shape[0])

    def _cached(self, key: str, fn: Callable[[], np.ndarray]):
        if key not in self._cache:
            value = fn()
            for v in value if isinstance(value, tuple) else (value,):
                if isinstance(v, np.ndarray):
                    v.flags.writeable = False
            self._cache[key] = value
        return self._cache[key]

    def areas(self) -> np.ndarray:
        """Cell areas (m,) [m^2], all positive; for tetrahedra their volumes [m^3] (the cell
        measure, as ``Calibration.area``)."""
        if self.dim == 3:
            return self.volumes()
        return self._cached("areas", lambda: 0.5 * self._signed_area2(self.points, self.cells))

    def volumes(self) -> np.ndarray:
        """Tetrahedron volumes (m,) [m^3], all positive (3D meshes only)."""
        if self.dim != 3:
            raise MeshError("volumes() needs a tetrahedron mesh; use areas()", field="mesh")
        return self._cached("volumes",
                            lambda: self._signed_volume6(self.points, self.cells) / 6.0)

    def centroids(self) -> np.ndarray:
        """Cell centroids (m, dim) [m]."""
        return self._cached("centroids", lambda: self.points[self.cells].mean(axis=1))

    def _edge_vectors(self) -> np.ndarray:
        """(m, NB, dim) vectors of local edge e, from its first to its second node [m]:
        triangles from local node e to node (e+1)%3, tetrahedra by cells.TETRAHEDRON."""
        p = self.points[self.cells]
        if self.dim == 3:
            b = np.array(self.cell_type.bond_nodes)
            return p[:, b[:, 1]] - p[:, b[:, 0]]
        return p[:, [1, 2, 0]] - p

    def edge_lengths(self) -> np.ndarray:
        """Edge lengths (m, NB) [m]; edge e joins local nodes e and (e+1)%3 of a triangle,
        the bond_nodes of cells.TETRAHEDRON of a tetrahedron."""
        return self._cached("edge_lengths", lambda: np.linalg.norm(self._edge_vectors(), axis=2))

    def corner_angles(self) -> np.ndarray:
        """Interior angle at each local node (m, 3) [rad]; for tetrahedra the 12 face
        angles (m, 12) in the corner order of cells.TETRAHEDRON."""

        def compute():
            if self.dim == 3:
                from .reference import cell_angles
                return cell_angles(self.points[self.cells])
            ev = self._edge_vectors()
            # At node i the two edges leave along ev[i] and -ev[i-1].
            a = ev
            b = -ev[:, [2, 0, 1]]
            cross = np.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
            dot = np.einsum("mek,mek->me", a, b)
            return np.arctan2(cross, dot)  # robust for very small/large angles

        return self._cached("corner_angles", compute)

    def dihedral_angles(self) -> np.ndarray:
        """Dihedral angles (m, 6) [rad] of tetrahedra at their 6 edges (bond order)."""
        if self.dim != 3:
            raise MeshError("dihedral_angles() needs a tetrahedron mesh", field="mesh")

        def compute():
            p = self.points[self.cells]
            out = []
            for i, j in self.cell_type.bond_nodes:
                k, l = (n for n in range(4) if n not in (i, j))
                e = p[:, j] - p[:, i]
                n1 = np.cross(e, p[:, k] - p[:, i])
                n2 = np.cross(e, p[:, l] - p[:, i])
                out.append(np.arctan2(np.linalg.norm(np.cross(n1, n2), axis=1),
                                      np.einsum("mk,mk->m", n1, n2)))
            return np.stack(out, axis=1)

        return self._cached("dihedral_angles", compute)

    def aspect_ratios(self) -> np.ndarray:
        """Circumradius / (2 * inradius) per cell (m,); 1 for an equilateral triangle.
        Tetrahedra: circumradius / (3 * inradius), 1 for the regular tetrahedron."""

        def compute():
            if self.dim == 3:
                return self._tet_radius_ratios()
            ell = self.edge_lengths()
            area = self.areas()
            s = 0.5 * ell.sum(axis=1)
            # R = abc / (4A), r = A / s  =>  R / (2r) = abc s / (8 A^2)
            return np.prod(ell, axis=1) * s / (8.0 * area**2)

        return self._cached("aspect_ratios", compute)

    def _tet_radius_ratios(self) -> np.ndarray:
        p = self.points[self.cells]
        a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
        vol6 = np.einsum("mk,mk->m", np.cross(a, b), c)
        # circumcentre offset from node 0: (|a|^2 b x c + |b|^2 c x a + |c|^2 a x b) / (2 * 6V)
        num = (np.einsum("mk,mk->m", a, a)[:, None] * np.cross(b, c)
               + np.einsum("mk,mk->m", b, b)[:, None] * np.cross(c, a)
               + np.einsum("mk,mk->m", c, c)[:, None] * np.cross(a, b))
        R = np.linalg.norm(num, axis=1) / (2.0 * vol6)
        faces = p[:, np.array(self.cell_type.facets)]  # (m, 4, 3 nodes, 3)
        area = 0.5 * np.linalg.norm(np.cross(faces[:, :, 1] - faces[:, :, 0],
                                             faces[:, :, 2] - faces[:, :, 0]), axis=2).sum(1)
        r = 0.5 * vol6 / area  # 3 V / total face area
        return R / (3.0 * r)

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box ``(min (dim,), max (dim,))`` [m]."""
        return self.points.min(axis=0).copy(), self.points.max(axis=0).copy()

    def quality(self) -> dict:
        """Summary of cell shape quality, as plain Python numbers.

        Keys: min_angle_deg, max_angle_deg, max_aspect_ratio, mean_aspect_ratio
        (circumradius / (2 inradius), 1 = equilateral), min_area, max_area [m^2],
        n_cells, n_nodes.  Tetrahedra: the angles are the face angles, the aspect
        ratio is circumradius / (3 inradius), min_volume and max_volume [m^3]
        replace the areas, and min_dihedral_deg, max_dihedral_deg are added.
        """
        ang = np.degrees(self.corner_angles())
        ar = self.aspect_ratios()
        out = {"min_angle_deg": float(ang.min()), "max_angle_deg": float(ang.max())}
        if self.dim == 3:
            dih = np.degrees(self.dihedral_angles())
            out.update(min_dihedral_deg=float(dih.min()), max_dihedral_deg=float(dih.max()))
        out.update(max_aspect_ratio=float(ar.max()), mean_aspect_ratio=float(ar.mean()))
        size, name = (self.volumes(), "volume") if self.dim == 3 else (self.areas(), "area")
        out.update({f"min_{name}": float(size.min()), f"max_{name}": float(size.max()),
                    "n_cells": self.n_cells, "n_nodes": self.n_nodes})
        return out

    # ------------------------------------------------------------ topology
    def incidence(self) -> tuple[np.ndarray, np.ndarray]:
        """Node-to-cell-corner incidence in CSR form.

        Returns ``(offsets, entries)``, both int32: the corners at node ``i``
        are ``entries[offsets[i]:offsets[i+1]]``, each a flat index
        ``c * nodes_per_cell + local`` into ``cells``, ascending within each node.
        """

        def compute():
            flat = self.cells.ravel()
            # Stable sort: corners of one node stay in ascending flat order.
            entries = np.argsort(flat, kind="stable").astype(np.int32)
            counts = np.bincount(flat, minlength=self.n_nodes)
            offsets = np.zeros(self.n_nodes + 1, dtype=np.int32)
            np.cumsum(counts, out=offsets[1:])
            return offsets, entries

        return self._cached("incidence", compute)

    def _edge_table(self):
        """All cell edges (NB m, 2) as (a, b) with a < b, plus uniqueness info."""

        def compute():
            pairs = [0, 1, 1, 2, 2, 0] if self.dim == 2 else \
                [n for bond in self.cell_type.bond_nodes for n in bond]
            directed = self.cells[:, pairs].reshape(-1, 2)
            undirected = np.sort(directed, axis=1)
            order, same = _group_equal_rows(undirected)
            # group id of every sorted position, then mapped back to edge slots
            gid_sorted = np.concatenate([[0], np.cumsum(~same)])
            gid = np.empty(len(order), dtype=np.int64)
            gid[order] = gid_sorted
            counts = np.bincount(gid_sorted)
            starts = np.flatnonzero(np.concatenate([[True], ~same]))
            unique = undirected[order[starts]]
            return directed, gid, counts, unique

        return self._cached("edge_table", compute)

    def edges(self) -> np.ndarray:
        """Unique undirected edges (k, 2) int32, each with a < b, sorted lexicographically."""
        return self._edge_table()[3]

    def boundary_edges(self) -> np.ndarray:
        """Edges used by exactly one cell (k, 2) int32, oriented as in their cell.

        Because cells are counter-clockwise, the domain lies to the left of
        each boundary edge.  Edges are listed in cell order.  (2D; the boundary
        of a tetrahedron mesh is ``boundary_faces``.)
        """
        if self.dim == 3:
            raise MeshError("boundary_edges() is the boundary of a 2D mesh; a tetrahedron "
                            "mesh has boundary_faces()", field="mesh")

        def compute():
            directed, gid, counts, _ = self._edge_table()
            return directed[counts[gid] == 1].astype(np.int32)

        return self._cached("boundary_edges", compute)

    def boundary_faces(self) -> np.ndarray:
        """Faces used by exactly one tetrahedron (k, 3) int32, listed in cell order and
        oriented with the outward normal (x_j - x_i) x (x_k - x_i) (3D meshes only)."""
        if self.dim != 3:
            raise MeshError("boundary_faces() needs a tetrahedron mesh; a 2D mesh has "
                            "boundary_edges()", field="mesh")

        def compute():
            faces = self.cells[:, np.array(self.cell_type.facets)].reshape(-1, 3)
            order, same = _group_equal_rows(np.sort(faces, axis=1))
            shared = np.zeros(len(faces), dtype=bool)
            shared[order[1:][same]] = True
            shared[order[:-1][same]] = True
            return faces[~shared].astype(np.int32)

        return self._cached("boundary_faces", compute)

    def boundary_nodes(self) -> np.ndarray:
        """Sorted indices (int32) of nodes on boundary edges (boundary faces in 3D)."""
        facets = self.boundary_faces if self.dim == 3 else self.boundary_edges
        return self._cached("boundary_nodes",
                            lambda: np.unique(facets()).astype(np.int32))

    def nodes_where(self, predicate: Callable[..., np.ndarray]) -> np.ndarray:
        """Indices (int32, ascending) of nodes where ``predicate(x, y)`` is true
        (``predicate(x, y, z)`` for a 3D mesh).

        ``predicate`` receives the coordinate arrays [m] and must
        return a boolean array (or scalar) broadcastable to ``(n_nodes,)``.
        """
        coords = [self.points[:, i] for i in range(self.dim)]
        mask = np.broadcast_to(np.asarray(predicate(*coords), dtype=bool), (self.n_nodes,))
        return np.flatnonzero(mask).astype(np.int32)

    # -------------------------------------------------------------- reorder
    def renumber(self, order: str = "hilbert") -> "Mesh":
        """Return a copy with nodes and cells reordered for memory locality.

        Nodes are sorted along a space-filling curve (``"hilbert"`` or
        ``"morton"``) over the bounding box; cells are sorted by the curve
        index of their centroid.  Geometry and metadata (tips, crack) are kept.
        """
        funcs = {"hilbert": hilbert_index, "morton": morton_index}
        if self.dim == 3:
            funcs = {"hilbert": hilbert_index_3d, "morton": morton_index_3d}
        if order not in funcs:
            raise InputError("order", f"must be 'hilbert' or 'morton' (got {order!r})")
        curve = funcs[order]
        lo, hi = self.bbox()
        span = float(np.max(hi - lo))
        span = span if span > 0 else 1.0
        top = (1 << _CURVE_BITS) - 1

        def key(xy: np.ndarray) -> np.ndarray:
            # Same scale on both axes keeps the curve's cells square.
            q = np.clip(np.floor((xy - lo) / span * top), 0, top).astype(np.int64)
            return curve(*(q[:, i] for i in range(self.dim)))

        node_order = np.argsort(key(self.points), kind="stable")
        new_index = np.empty(self.n_nodes, dtype=np.int64)
        new_index[node_order] = np.arange(self.n_nodes)
        cell_order = np.argsort(key(self.centroids()), kind="stable")
        out = Mesh(self.points[node_order], new_index[self.cells[cell_order]],
                   validate=False, name=self.name)
        out.tips = np.array(self.tips, copy=True)
        out.crack = None if self.crack is None else dict(self.crack)
        return out

    def __repr__(self) -> str:
        label = f"{self.name!r}, " if self.name else ""
        return f"Mesh({label}n_nodes={self.n_nodes}, n_cells={self.n_cells}, dim={self.dim})"
