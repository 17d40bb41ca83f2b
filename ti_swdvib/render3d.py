"""Off-screen pictures of a tetrahedral simulation: the crack surface in an oblique view
and a planar section, rasterised by Taichi kernels (CPU or CUDA; no display, GGUI or
Vulkan).

    r = Renderer3D(sim, 1280, 720, field="damage", magnify=10)
    img = r.frame(caption="rock tension 3D  t = 1.2 ms")     # (720, 1280, 3) uint8
    render3d_frame(sim, "final.png", field="stress")

The frame::

    +---------------------------------------------------------------+
    | caption                                                       |
    |  crack surface                section y = 25 mm         |bar  |
    |   +----------+                 +--------+               |     |
    |  / outline  /|                 | cells  |               |     |
    | +----------+ |  (oblique,      | cut by |               |     |
    | |  crack   | +   z-buffered)   | plane  |               |     |
    | +----------+                   +--------+               |     |
    +---------------------------------------------------------------+

What is drawn
    crack surface  a cell is cracked when its damage (``sim.damage()``, the fraction of
                   broken bonds) is >= ``crack_at`` (0.5); the faces of cracked cells that
                   are shared with an uncracked cell or lie on the specimen's boundary are
                   drawn, opaque, coloured by the field through the colour map and flat
                   (Lambert) shaded from the face normal: shade = 0.35 + 0.65 |n . L|
                   (two-sided) with a fixed light L from the upper left, in front.
    outline        the boundary faces (faces of exactly one cell), front-most only, blended
                   over the background at ``shell_alpha`` (a faint tinted shell), and the
                   boundary's feature edges (dihedral angle > ``feature_angle``) as lines:
                   strong where they are in front of the shell, faint behind it, hidden
                   behind the crack. The trace of the section plane on the boundary is
                   drawn in ``section_color``.
    section        the cells cut by the plane ``section`` = (point, normal) (default: the
                   reference bounding box's centre, normal along y; False: no section),
                   seen along the normal: the polygon (triangle or quad) of each
                   tetrahedron / plane intersection, coloured by the field, cracked cells
                   in ``crack_color`` (black; None: by the field, as the other cells). The
                   cut is taken on the reference mesh (the cells cut and the edge
                   parameters of the polygon corners are fixed), drawn at the deformed
                   positions, so a magnified crack opens in the section.

Geometry
    Deformed positions are ``points + magnify * displacements``. The view is orthographic:
    ``view = (azimuth, elevation)`` [deg] about the ``up`` axis (default z); (0, 0) looks
    along +y (x to the right, z up), the default (-35, 25) from the front left and above.
    The reference bounding box, rotated, is fitted to its panel with a margin (the same
    scale for both panels, so the movie does not zoom; magnified displacements that leave
    the panel are clipped).

Rasterisation (deterministic: same input, same bits)
    Faces are selected, projected and coloured in numpy (their shade included) and passed
    to the kernels as arrays. One thread per triangle walks its pixel bounding box, tests
    each pixel centre against the edge functions and interpolates the normalised depth
    (0 nearest, 1 farthest); a covered pixel takes ``atomic_min`` of the 64-bit integer
    (depth quantised to 30 bits) << 32 | face id, so the nearest face wins and equal
    depths resolve to the lower id, whatever the thread order. Three such buffers hold
    the opaque layer (crack faces and section polygons), the shell (only the boundary
    faces turned towards the eye: the front-most one is all it needs) and the lines
    (sampled every half pixel). A per-pixel pass then composes background, shell, opaque
    colour and lines from the winning ids, writing the RGB bytes packed in 32-bit words
    (one copy to numpy). No float atomics are used. ``visible_cells()`` tells which cell
    the last frame shows at each pixel.

    About 15 ms a 1280 x 720 frame of a 50k-tetrahedron mesh on 2 CPU cores (25-35 ms
    with the cores shared), half of it in the kernels; the first frame of a size also
    compiles the kernels (~0.3 s with Taichi's offline cache).

Fields
    damage        damage [-] (range [0, 1])
    stress        max principal stress of ``ti_swdvib.fields.cell_stress`` [MPa on the bar]
    displacement  |u| at the cell centroid [mm on the bar]
    ``values=`` (m,) replaces the computed values of the field (which then only names the
    colour bar). Without vmin/vmax the range is that of the uncracked cells (0.5-99.5
    percentile), widened only (``autorange="running"``) so movie colours stay comparable;
    stress is centred on zero (``center``).
"""

import math

import numpy as np
import taichi as ti

from . import runtime
from .atomic import write_image
from .errors import InputError
from .render import FIELDS, _rgb, _text, caption_for, colormap_lut, draw_colorbar

__all__ = ["Renderer3D", "render3d_frame", "FIELDS3D", "tet_faces"]

#: the fields a tetrahedral frame can show
FIELDS3D = ("damage", "stress", "displacement")

_DEPTH_BITS = 30
_EMPTY = (1 << 62)  # a key no face writes: an empty pixel
_LIGHT = np.array([-0.35, 0.55, 1.0]) / np.linalg.norm([-0.35, 0.55, 1.0])
_AMBIENT = 0.35
#: the faces of a tetrahedron (a, b, c, d), each opposite one node; outward for a
#: positively oriented tetrahedron
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def _pack(rgb) -> np.ndarray:
    """(k, 3) colours 0-255 -> (k,) uint32 r | g << 8 | b << 16."""
    c = np.clip(np.rint(np.asarray(rgb, np.float64)), 0, 255).astype(np.uint32)
    return c[..., 0] | (c[..., 1] << 8) | (c[..., 2] << 16)


def _unit(v, name):
    v = np.asarray(v, np.float64).reshape(-1)
    n = np.linalg.norm(v) if v.shape == (3,) else 0.0
    if not (n > 0 and math.isfinite(n)):
        raise InputError(name, f"must be a non-zero finite 3-vector (got {v!r})")
    return v / n


# ---------------------------------------------------------------------- topology
def tet_faces(cells: np.ndarray):
    """The faces of a tetrahedron mesh: (tri (f, 3) node ids, owners (f, 2) cell ids with
    -1 for a boundary face's missing second cell, apex (f,) the node of the first owner
    opposite the face). Faces of more than two cells (a broken mesh) keep two."""
    cells = np.asarray(cells, np.int64)
    tri = cells[:, _TET_FACES].reshape(-1, 3)  # face 4 c + k is opposite node k of cell c
    apex = cells.reshape(-1)
    s = np.sort(tri, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ks = s[order]
    start = np.flatnonzero(np.r_[True, np.any(ks[1:] != ks[:-1], axis=1)])
    count = np.diff(np.r_[start, len(ks)])
    i0 = order[start]
    owners = np.full((len(start), 2), -1, np.int64)
    owners[:, 0] = i0 // 4
    two = count >= 2
    owners[two, 1] = order[start[two] + 1] // 4
    return tri[i0], owners, apex[i0]


def _outward(points, tri, apex):
    """The triangles tri (k, 3) ordered so that their normals point away from ``apex``
    (k,) (the cell's fourth node: outward for a boundary face)."""
    p = points[tri]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("ij,ij->i", nrm, points[apex] - p[:, 0]) > 0
    return np.where(flip[:, None], tri[:, [0, 2, 1]], tri)


def _normals(points, tri):
    p = points[tri]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]


def _feature_edges(points, tri, angle_deg):
    """Node pairs (k, 2) of the boundary edges where the normals of the two (outward
    oriented) boundary triangles ``tri`` meeting there differ by more than ``angle_deg``
    (or where fewer or more than two boundary faces meet)."""
    if len(tri) == 0:
        return np.zeros((0, 2), np.int64)
    nrm = _normals(points, tri)
    e = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    face = np.repeat(np.arange(len(tri)), 3)
    n = int(points.shape[0])
    key = e[:, 0] * n + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[start, len(ks)])
    a = face[order[start]]
    b = face[order[np.minimum(start + 1, len(ks) - 1)]]
    cos = np.einsum("ij,ij->i", nrm[a], nrm[b])
    keep = (count != 2) | (cos < math.cos(math.radians(angle_deg)))
    return e[order[start[keep]]]


def _plane_cut(nodes, dist):
    """The polygons where the plane cuts simplices: ``nodes`` (k, q) node ids (q = 4
    tetrahedra, 3 triangles), ``dist`` (n,) signed node distances. Returns (which (c,)
    simplices are cut, ends (c, 4, 2) node pairs of the edges the corners lie on, t (c, 4)
    edge parameters, count (c,) corners 2-4); corners beyond count repeat the last."""
    q = nodes.shape[1]
    edges = _TET_EDGES if q == 4 else np.array([[0, 1], [1, 2], [2, 0]])
    pos = dist[nodes] >= 0
    npos = pos.sum(1)
    which = np.flatnonzero((npos > 0) & (npos < q))
    nd = nodes[which]
    ea, eb = nd[:, edges[:, 0]], nd[:, edges[:, 1]]
    cross = (dist[ea] >= 0) != (dist[eb] >= 0)
    count = cross.sum(1)
    da, db = dist[ea], dist[eb]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, da / (da - db), 0.0)
    # the crossing edges first, in edge order; then pad with the last crossing one
    rank = np.argsort(~cross, axis=1, kind="stable")[:, :4]
    k = np.arange(len(which))[:, None]
    last = rank[k[:, 0], count - 1][:, None]
    slot = np.arange(rank.shape[1])[None] < count[:, None]
    rank = np.where(slot, rank, last)
    if rank.shape[1] < 4:
        rank = np.concatenate([rank, np.repeat(rank[:, -1:], 4 - rank.shape[1], 1)], 1)
    ends = np.stack([ea[k, rank], eb[k, rank]], -1)
    return which, ends, t[k, rank], count


# ---------------------------------------------------------------------- Taichi passes
@ti.data_oriented
class _Raster3D:
    """Depth buffers (packed (depth, id) keys) and the image of one frame size."""

    def __init__(self, width, height):
        self.W, self.H = int(width), int(height)
        fb = ti.FieldsBuilder()
        self.opaque = ti.field(ti.i64)  # crack faces and section polygons
        self.shell = ti.field(ti.i64)  # boundary faces (front-most)
        self.line = ti.field(ti.i64)  # feature edges and section outline
        self.rgb = ti.field(ti.u32)  # the image's RGB bytes, 4 to a word
        # pixel (row, column) is entry row * W + column
        fb.dense(ti.i, self.H * self.W).place(self.opaque, self.shell, self.line)
        fb.dense(ti.i, self.H * self.W * 3 // 4).place(self.rgb)
        self._tree = fb.finalize()

    def destroy(self):
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None

    @ti.kernel
    def clear(self, empty: ti.i64):
        for k in self.opaque:
            self.opaque[k] = empty
            self.shell[k] = empty
            self.line[k] = empty

    @ti.func
    def _key(self, z, fid):
        top = ti.static((1 << _DEPTH_BITS) - 1)
        q = ti.min(ti.max(ti.cast(z * top, ti.i64), 0), top)
        return (q << 32) | ti.cast(fid, ti.i64)

    @ti.kernel
    def triangles(self, tri: ti.types.ndarray(dtype=ti.f32, ndim=2), offset: ti.i32,
                  x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32, keys: ti.template()):
        """tri (k, 9): (column, row, depth) of 3 corners; pixels [x0, x1) x [y0, y1)."""
        for f in range(tri.shape[0]):
            ax, ay, az = tri[f, 0], tri[f, 1], tri[f, 2]
            bx, by, bz = tri[f, 3], tri[f, 4], tri[f, 5]
            cx, cy, cz = tri[f, 6], tri[f, 7], tri[f, 8]
            det = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            if ti.abs(det) > 1e-9:
                inv = 1.0 / det
                lo_x = ti.max(ti.cast(ti.floor(ti.min(ax, bx, cx)), ti.i32), x0)
                hi_x = ti.min(ti.cast(ti.ceil(ti.max(ax, bx, cx)), ti.i32), x1)
                lo_y = ti.max(ti.cast(ti.floor(ti.min(ay, by, cy)), ti.i32), y0)
                hi_y = ti.min(ti.cast(ti.ceil(ti.max(ay, by, cy)), ti.i32), y1)
                for py in range(lo_y, hi_y):
                    qy = ti.cast(py, ti.f32) + 0.5
                    for px in range(lo_x, hi_x):
                        qx = ti.cast(px, ti.f32) + 0.5
                        la = ((cx - bx) * (qy - by) - (cy - by) * (qx - bx)) * inv
                        lb = ((ax - cx) * (qy - cy) - (ay - cy) * (qx - cx)) * inv
                        lc = 1.0 - la - lb
                        if la >= -1e-5 and lb >= -1e-5 and lc >= -1e-5:
                            ti.atomic_min(keys[py * self.W + px],
                                          self._key(la * az + lb * bz + lc * cz, f + offset))

    @ti.kernel
    def segments(self, seg: ti.types.ndarray(dtype=ti.f32, ndim=2), offset: ti.i32,
                 x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
        """seg (k, 6): (column, row, depth) of both ends, sampled every half pixel."""
        for e in range(seg.shape[0]):
            ax, ay, az = seg[e, 0], seg[e, 1], seg[e, 2]
            dx, dy, dz = seg[e, 3] - ax, seg[e, 4] - ay, seg[e, 5] - az
            n = ti.cast(ti.ceil(2.0 * ti.max(ti.abs(dx), ti.abs(dy))), ti.i32) + 1
            for k in range(n + 1):
                t = ti.cast(k, ti.f32) / n
                px = ti.cast(ti.floor(ax + t * dx), ti.i32)
                py = ti.cast(ti.floor(ay + t * dy), ti.i32)
                if x0 <= px < x1 and y0 <= py < y1:
                    ti.atomic_min(self.line[py * self.W + px],
                                  self._key(az + t * dz, e + offset))

    @ti.func
    def _rgbf(self, c):
        return ti.Vector([ti.cast(c & 255, ti.f32), ti.cast((c >> 8) & 255, ti.f32),
                          ti.cast((c >> 16) & 255, ti.f32)])

    @ti.func
    def _pixel(self, k, col: ti.template(), shell: ti.template(), lines: ti.template(), bg,
               a_shell, a_front, a_back, tol, empty):
        """The colour (r | g << 8 | b << 16) of pixel k: background, shell (blended),
        opaque colour, lines (blended)."""
        c = self._rgbf(bg)
        ks, ko, kl = self.shell[k], self.opaque[k], self.line[k]
        if ks != empty:
            c += a_shell * (self._rgbf(shell[ti.cast(ks & 0x7FFFFFFF, ti.i32)]) - c)
        if ko != empty:
            c = self._rgbf(col[ti.cast(ko & 0x7FFFFFFF, ti.i32)])
        if kl != empty and (kl >> 32) <= (ko >> 32) + tol:
            a = a_front if ks == empty or (kl >> 32) <= (ks >> 32) + tol else a_back
            c += a * (self._rgbf(lines[ti.cast(kl & 0x7FFFFFFF, ti.i32)]) - c)
        r = ti.cast(c + 0.5, ti.u32)
        return r[0] | (r[1] << 8) | (r[2] << 16)

    @ti.kernel
    def compose(self, col: ti.types.ndarray(dtype=ti.u32, ndim=1),
                shell: ti.types.ndarray(dtype=ti.u32, ndim=1),
                lines: ti.types.ndarray(dtype=ti.u32, ndim=1), bg: ti.u32, a_shell: ti.f32,
                a_front: ti.f32, a_back: ti.f32, tol: ti.i64, empty: ti.i64):
        """Every pixel's colour, four pixels (twelve bytes, three words) per thread."""
        for g in range(self.H * self.W // 4):
            p = ti.Vector([0, 0, 0, 0], dt=ti.u32)
            for q in ti.static(range(4)):
                p[q] = self._pixel(4 * g + q, col, shell, lines, bg, a_shell, a_front, a_back,
                                   tol, empty)
            self.rgb[3 * g] = p[0] | (p[1] << 24)  # r0 g0 b0 r1
            self.rgb[3 * g + 1] = (p[1] >> 8) | (p[2] << 16)  # g1 b1 r2 g2
            self.rgb[3 * g + 2] = (p[2] >> 16) | (p[3] << 8)  # b2 r3 g3 b3

    def image(self) -> np.ndarray:
        """The composed image (H, W, 3) uint8."""
        a = self.rgb.to_numpy().astype("<u4", copy=False)
        return a.view(np.uint8).reshape(self.H, self.W, 3)

    def opaque_ids(self) -> np.ndarray:
        """(H, W) int64: the opaque layer's winning face id, -1 where none."""
        k = self.opaque.to_numpy().reshape(self.H, self.W)
        return np.where(k == _EMPTY, -1, k & 0x7FFFFFFF)


_RASTERS: dict = {}


def _raster_for(width, height) -> _Raster3D:
    """One raster (buffers + compiled kernels) per Taichi runtime and frame size."""
    ep = runtime.epoch()
    for key in [k for k in _RASTERS if k[0] != ep]:
        del _RASTERS[key]  # their fields went with the old runtime
    key = (ep, width, height)
    if key not in _RASTERS:
        _RASTERS[key] = _Raster3D(width, height)
    return _RASTERS[key]


# ---------------------------------------------------------------------- the renderer
class Renderer3D:
    """Frames (H, W, 3) uint8 of a tetrahedral simulation: the crack surface in an oblique
    view inside a faint outline of the specimen, and a planar section.

    sim         the Simulation, or any object with points (n, 3), cells (m, 4),
                displacements (n, 3), damage() (m,) (and for field "stress" what
                ``ti_swdvib.fields.cell_stress`` needs, unless ``values`` is given)
    width, height  frame size in pixels, both even
    field       "damage", "stress" or "displacement" (see the module docstring)
    view        (azimuth, elevation) [deg] of the oblique view
    up          the vertical axis of the view: "x", "y" or "z"
    magnify     displacement magnification of the drawn shape [-]
    vmin, vmax, cmap, autorange, clip   the colour range and map, as for the 2D Renderer
    center      a value the automatic range is symmetric about ("auto": 0 for stress)
    values      (m,) per-cell values drawn instead of the field's (the field names them)
    section     None: the plane through the reference bounding box's centre, normal y;
                (point, normal) [m]; False: no section panel
    crack_at    damage from which a cell is cracked (0.5)
    crack_color colour of cracked cells in the section (None: by the field)
    background, shell_color, edge_color, section_color   (r, g, b) 0-255
    shell_alpha opacity of the shell (the boundary faces); edge_alpha, hidden_alpha the
                opacity of outline lines in front of / behind the shell
    feature_angle   boundary edges between faces whose normals differ by more are drawn
    colorbar, caption_band, bar_title, labels, margin   decorations, as for Renderer
    """

    def __init__(self, sim, width=1280, height=720, field="damage", view=(-35.0, 25.0),
                 up="z", magnify=1.0, vmin=None, vmax=None, cmap=None, autorange="running",
                 center="auto", clip=0.5, values=None, section=None, crack_at=0.5,
                 crack_color=(0, 0, 0), background=(255, 255, 255),
                 shell_color=(120, 135, 160), edge_color=(60, 60, 70),
                 section_color=(40, 90, 200), shell_alpha=0.16, edge_alpha=0.85,
                 hidden_alpha=0.3, feature_angle=30.0, colorbar=True, caption_band=True,
                 bar_title=True, labels=True, margin=None):
        if hasattr(sim, "epoch"):
            runtime.check(sim.epoch)
        elif runtime.epoch() == 0:
            runtime.ensure()
        self._epoch = runtime.epoch()
        self.sim = sim
        self.field = self._check_field(field)
        self.width, self.height = int(width), int(height)
        if min(self.width, self.height) < 16 or (self.width | self.height) & 1:
            raise InputError("size", f"width and height must be even and >= 16 px (got "
                             f"{width} x {height}); H.264 needs even dimensions")
        if autorange not in ("running", "frame"):
            raise InputError("autorange", f"must be 'running' or 'frame' (got {autorange!r})")
        self.vmin, self.vmax, self.cmap, self.autorange = vmin, vmax, cmap, autorange
        self.magnify = float(magnify)
        self.center, self.clip = center, float(clip)
        self.crack_at = float(crack_at)
        self.crack_color = None if crack_color is None else _rgb("crack_color", crack_color)
        self.background = _rgb("background", background)
        self.shell_color = _rgb("shell_color", shell_color)
        self.edge_color = _rgb("edge_color", edge_color)
        self.section_color = _rgb("section_color", section_color)
        self.alphas = (float(shell_alpha), float(edge_alpha), float(hidden_alpha))
        self.colorbar, self.caption_band = bool(colorbar), bool(caption_band)
        self.bar_title, self.labels = bool(bar_title), bool(labels)
        self.margin = None if margin is None else max(0, int(margin))
        self.values = values
        self._range: dict = {}
        P = np.asarray(sim.points, np.float64)
        C = np.asarray(sim.cells, np.int64)
        if P.ndim != 2 or P.shape[1] != 3 or C.ndim != 2 or C.shape[1] != 4 or not len(C):
            raise InputError("sim", f"Renderer3D needs points (n, 3) and tetrahedra (m, 4) "
                             f"(got {P.shape} and {C.shape})")
        self._P, self._C = P, C
        self._lo, self._hi = P.min(0), P.max(0)
        self._set_view(view, up)
        self._tri, self._own, apex = tet_faces(C)
        bnd = self._own[:, 1] < 0
        self._btri = _outward(P, self._tri[bnd], apex[bnd])
        self._fedges = _feature_edges(P, self._btri, float(feature_angle))
        self._set_section(section)
        self._r = _raster_for(self.width, self.height)
        self._opaque_cells = np.zeros(0, np.int64)
        self._layout()

    # -- configuration -------------------------------------------------------------------
    @staticmethod
    def _check_field(field):
        if field not in FIELDS3D:
            raise InputError("field", f"unknown field {field!r}; allowed: {', '.join(FIELDS3D)}")
        return field

    def _set_view(self, view, up):
        try:
            az, el = (float(v) for v in view)
        except (TypeError, ValueError):
            raise InputError("view", f"must be (azimuth, elevation) in degrees (got {view!r})") \
                from None
        if not (math.isfinite(az) and math.isfinite(el) and abs(el) <= 90):
            raise InputError("view", f"azimuth must be finite, |elevation| <= 90 (got {view!r})")
        if up not in ("x", "y", "z"):
            raise InputError("up", f"must be 'x', 'y' or 'z' (got {up!r})")
        self.view, self.up = (az, el), up
        ax = "xyz".index(up)
        B = np.eye(3)[[(ax + 1) % 3, (ax + 2) % 3, ax]]  # rows: a1, a2, up (right-handed)
        a, e = math.radians(az), math.radians(el)
        right = np.array([math.cos(a), math.sin(a), 0.0])
        eye = np.array([math.cos(e) * math.sin(a), -math.cos(e) * math.cos(a), math.sin(e)])
        self._R = np.stack([right, np.cross(eye, right), eye]) @ B  # rows: right, up, eye
        box = np.stack([self._lo, self._hi])
        corners = np.array([[box[i & 1, 0], box[i >> 1 & 1, 1], box[i >> 2 & 1, 2]]
                            for i in range(8)])
        v = corners @ self._R.T
        self._vlo, self._vhi = v.min(0), v.max(0)
        pad = 0.25 * (self._vhi[2] - self._vlo[2]) + 1e-12
        self._zfar, self._znear = self._vlo[2] - pad, self._vhi[2] + pad

    def _set_section(self, section):
        self.section = section
        if section is False:
            self._sec = None
            return
        if section is None:
            point, normal = 0.5 * (self._lo + self._hi), np.array([0.0, 1.0, 0.0])
        else:
            try:
                point, normal = section
            except (TypeError, ValueError):
                raise InputError("section", "must be None, False or (point, normal)") from None
            point = np.asarray(point, np.float64).reshape(-1)
            if point.shape != (3,) or not np.all(np.isfinite(point)):
                raise InputError("section", f"point must be a finite 3-vector (got {point!r})")
        n = label = _unit(normal, "section")
        if n @ self._R[2] > 0:  # seen from the side of the plane the view's eye is on
            n = -n
        # the panel's vertical: the up axis in the plane (else the view's vertical, or
        # its depth axis, whichever is not along the normal)
        up = next(c for c in (np.eye(3)["xyz".index(self.up)], self._R[1], -self._R[2])
                  if abs(c @ n) < 0.99)
        b = up - (up @ n) * n
        b /= np.linalg.norm(b)
        a = np.cross(n, b)
        dist = (self._P - point) @ n
        which, ends, t, cnt = _plane_cut(self._C, dist)
        if not len(which):
            raise InputError("section", "the plane cuts no cell of the mesh")
        # the corners in order around the polygon (angle about its centroid, reference)
        q = self._P[ends[..., 0]] + t[..., None] * (self._P[ends[..., 1]] - self._P[ends[..., 0]])
        uv = np.stack([(q - point) @ a, (q - point) @ b], -1)
        cen = uv.mean(1, keepdims=True)
        ang = np.arctan2(uv[..., 1] - cen[..., 1], uv[..., 0] - cen[..., 0])
        ang[cnt == 3, 3] = np.inf  # the padded corner of a triangle stays last
        o = np.argsort(ang, axis=1, kind="stable")
        k = np.arange(len(which))[:, None]
        ends, t = ends[k, o], t[k, o]
        tris = [(np.arange(len(which)), (0, 1, 2))]
        quad = np.flatnonzero(cnt == 4)
        tris.append((quad, (0, 2, 3)))
        _, bends, bt, _ = _plane_cut(self._btri, dist)
        uv = uv.reshape(-1, 2)
        self._sec = dict(point=point, normal=label, a=a, b=b, cells=which, ends=ends, t=t,
                         tris=tris, bends=bends[:, :2], bt=bt[:, :2],
                         lo=uv.min(0), hi=uv.max(0))

    def _layout(self):
        W, H = self.width, self.height
        small = W < 160 or H < 120
        self._decor = self.colorbar and not small
        self.font_px = max(9, int(round(H * 0.03)))
        self.tick_px = max(8, int(round(H * 0.024)))
        self.cap_h = 0 if small or not self.caption_band else int(round(self.font_px * 1.9))
        self.bar_band = int(round(max(90, W * 0.12))) if self._decor else 0
        m = (max(2, int(round(0.04 * min(W, H)))) if not small else 1) \
            if self.margin is None else self.margin
        lab = int(round(self.tick_px * 1.8)) if self.labels and not small else 0
        x0, x1, y0, y1 = m, W - self.bar_band - m, self.cap_h + m + lab, H - m
        vw, vh = self._vhi[:2] - self._vlo[:2]
        sw, sh = (self._sec["hi"] - self._sec["lo"]) if self._sec else (0.0, 0.0)
        gap = 2 * m if self._sec else 0
        s = min((x1 - x0 - gap) / max(vw + sw, 1e-300), (y1 - y0) / max(vh, sh, 1e-300))
        left = x0 + 0.5 * ((x1 - x0) - gap - s * (vw + sw))
        mid = 0.5 * (y0 + y1)
        self._scale = s
        # (column of the left end, row of the lower end) of each panel's content
        self._view_org = (left, mid + 0.5 * s * vh)
        split = int(round(left + s * vw + 0.5 * gap))
        self._view_clip = (0, split if self._sec else W - self.bar_band, self.cap_h, H)
        self.panels = {"view": (int(math.floor(left)), int(math.ceil(left + s * vw)),
                                int(math.floor(mid - 0.5 * s * vh)),
                                int(math.ceil(mid + 0.5 * s * vh)))}
        if self._sec:
            sl = left + s * vw + gap
            self._sec_org = (sl, mid + 0.5 * s * sh)
            self._sec_clip = (split, W - self.bar_band, self.cap_h, H)
            self.panels["section"] = (int(math.floor(sl)), int(math.ceil(sl + s * sw)),
                                      int(math.floor(mid - 0.5 * s * sh)),
                                      int(math.ceil(mid + 0.5 * s * sh)))
        self._label_row = int(round(mid - 0.5 * s * max(vh, sh) - 0.5 * self.tick_px))
        if self._decor:
            bw = max(8, int(round(W * 0.016)))
            bx = W - self.bar_band + int(round(0.12 * self.bar_band))
            top = self.cap_h + m + int(round(self.tick_px * (2.4 if self.bar_title else 0.6)))
            self._bar = (bx, bx + bw, top, max(H - m - int(round(self.tick_px * 0.6)), top + 8))

    @property
    def colorbar_box(self):
        """(x0, x1, y0, y1) pixel columns / rows of the colour bar (None: no bar)."""
        return self._bar if self._decor else None

    # -- mapping -------------------------------------------------------------------------
    def _view_xyz(self, X):
        """(k, 3) float32: column, row, normalised depth (0 nearest) of points X (k, 3)."""
        V = np.asarray(X, np.float64) @ self._R.T
        ox, oy = self._view_org
        s = self._scale
        return np.stack([ox + s * (V[:, 0] - self._vlo[0]), oy - s * (V[:, 1] - self._vlo[1]),
                         (self._znear - V[:, 2]) / (self._znear - self._zfar)], 1)

    def _sec_xy(self, X):
        sc = self._sec
        ox, oy = self._sec_org
        d = np.asarray(X, np.float64) - sc["point"]
        return np.stack([ox + self._scale * (d @ sc["a"] - sc["lo"][0]),
                         oy - self._scale * (d @ sc["b"] - sc["lo"][1])], 1)

    def pixel_of(self, X):
        """(row, column) arrays of points X (k, 3) [m] in the oblique view."""
        v = self._view_xyz(np.atleast_2d(X))
        return v[:, 1], v[:, 0]

    def section_pixel_of(self, X):
        """(row, column) arrays of points X (k, 3) [m] projected onto the section panel."""
        if self._sec is None:
            raise InputError("section", "this renderer has no section")
        v = self._sec_xy(np.atleast_2d(X))
        return v[:, 1], v[:, 0]

    # -- values and range ----------------------------------------------------------------
    def cell_values(self, field=None) -> np.ndarray:
        """The per-cell values (m,) of ``field`` [SI] as the frame colours them."""
        field = self._check_field(field or self.field)
        m = len(self._C)
        if self.values is not None and field == self.field:
            v = np.asarray(self.values, np.float64).reshape(-1)
            if v.shape != (m,):
                raise InputError("values", f"must have one value per cell ({m}), got {v.shape}")
            return v
        if field == "damage":
            return np.asarray(self.sim.damage(), np.float64)
        if field == "stress":
            from .fields import cell_stress, principal
            return principal(cell_stress(self.sim))[0]
        U = np.asarray(self.sim.displacements, np.float64)
        return np.linalg.norm(U[self._C].mean(1), axis=1)

    def _value_range(self, field, v, cracked):
        if field == "damage" and self.vmin is None and self.vmax is None:
            return 0.0, 1.0
        lo, hi = self.vmin, self.vmax
        if lo is None or hi is None:
            w = v[~cracked & np.isfinite(v)]
            if not len(w):
                w = np.array([0.0, 1.0])
            plo, phi = np.percentile(w, [self.clip, 100.0 - self.clip]) if len(w) > 200 \
                else (w.min(), w.max())
            if field == "displacement":
                plo = min(plo, 0.0)
            if self.autorange == "running" and field in self._range:
                plo, phi = min(plo, self._range[field][0]), max(phi, self._range[field][1])
            self._range[field] = (plo, phi)
            lo = plo if lo is None else lo
            hi = phi if hi is None else hi
        center = (0.0 if field == "stress" else None) if self.center == "auto" else self.center
        if center is not None and (self.vmin is None or self.vmax is None):
            half = max(abs(lo - center), abs(hi - center))
            lo, hi = center - half, center + half
        lo, hi = float(lo), float(hi)
        if not hi > lo:
            pad = max(abs(lo) * 1e-3, 1e-30)
            lo, hi = lo - pad, hi + pad
        return lo, hi

    def _lut(self, field):
        cmap = self.cmap if self.cmap is not None else FIELDS[field][3]
        key = cmap.tobytes() if isinstance(cmap, np.ndarray) else repr(cmap)
        if key != getattr(self, "_lut_key", None):
            self._lut_np, self._lut_key = colormap_lut(cmap), key
        return self._lut_np

    def reset_range(self):
        """Forget the running colour ranges."""
        self._range.clear()

    # -- a frame -------------------------------------------------------------------------
    @staticmethod
    def _shaded(n, rgb):
        """Colours (k, 3) of faces with view-space normals n (k, 3), Lambert-shaded."""
        return rgb * (_AMBIENT + (1 - _AMBIENT) * np.abs(n @ _LIGHT))[:, None]

    def frame(self, caption=None) -> np.ndarray:
        """The frame (H, W, 3) uint8 of the current state; ``caption`` a str or a dict of
        caption_for arguments."""
        if hasattr(self.sim, "epoch"):
            runtime.check(self.sim.epoch)
        runtime.check(self._epoch)
        r = self._r
        field = self.field
        X = self._P + self.magnify * np.asarray(self.sim.displacements, np.float64)
        dmg = np.asarray(self.sim.damage(), np.float64)
        cracked = dmg >= self.crack_at
        v = dmg if field == "damage" and self.values is None else self.cell_values(field)
        lo, hi = self._value_range(field, v, cracked)
        lut = self._lut(field)
        t = (v - lo) / (hi - lo)
        cell_rgb = lut[np.clip(np.rint(np.nan_to_num(t, nan=0.0) * 255), 0, 255).astype(int)]
        cell_rgb = cell_rgb.astype(np.float64)

        V = X @ self._R.T
        S = self._view_xyz(X).astype(np.float32)
        # the crack surface: faces between a cracked and an uncracked cell (or the outside)
        own = self._own
        c0 = cracked[own[:, 0]]
        c1 = np.where(own[:, 1] >= 0, cracked[np.maximum(own[:, 1], 0)], False)
        sel = np.flatnonzero(c0 != c1)
        ccell = np.where(c0[sel], own[sel, 0], own[sel, 1])
        ctri = self._tri[sel]
        crack_col = self._shaded(_normals(V, ctri), cell_rgb[ccell])
        # the shell: only the boundary faces turned towards the eye can be the front-most
        bn = _normals(V, self._btri)
        front = bn[:, 2] > 0
        shell_col = self._shaded(bn[front], np.asarray(self.shell_color, float))
        r.clear(_EMPTY)
        self._draw_tris(r, S[ctri].reshape(-1, 9), 0, self._view_clip, r.opaque)
        self._draw_tris(r, S[self._btri[front]].reshape(-1, 9), 0, self._view_clip, r.shell)
        cols = [crack_col]
        cells = [ccell]
        segs = [S[self._fedges].reshape(-1, 6)]
        seg_col = [np.tile(self.edge_color, (len(self._fedges), 1))]
        if self._sec:
            scol, scells, trace, sseg = self._draw_section(r, X, cell_rgb, cracked, len(ccell))
            cols.append(scol)
            cells.append(scells)
            segs.append(trace)
            seg_col += [np.tile(self.section_color, (len(trace), 1)),
                        np.tile(self.edge_color, (len(sseg), 1))]
        else:
            sseg = np.zeros((0, 6))
        lines = np.concatenate(segs).astype(np.float32)
        if len(lines):
            r.segments(np.ascontiguousarray(lines), 0, *self._view_clip)
        if len(sseg):  # the section's outline, numbered after the view's lines
            r.segments(np.ascontiguousarray(sseg, np.float32), len(lines), *self._sec_clip)
        self._opaque_cells = np.concatenate(cells)
        tol = int(1e-3 * (1 << _DEPTH_BITS))
        r.compose(self._colors(np.concatenate(cols)), self._colors(shell_col),
                  self._colors(np.concatenate(seg_col)), int(_pack(self.background)),
                  *self.alphas, tol, _EMPTY)
        img = r.image()
        self._decorate(img, field, lo, hi, lut, int(cracked.sum()), caption)
        return img

    def _draw_section(self, r, X, cell_rgb, cracked, offset):
        """Rasterise the section polygons at the deformed positions X (ids from
        ``offset`` on); returns (their colours, their cells, the plane's trace on the
        boundary in the view and in the section panel as (k, 6) segments)."""
        sc = self._sec
        a, b = sc["ends"][..., 0], sc["ends"][..., 1]
        Q = X[a] + sc["t"][..., None] * (X[b] - X[a])  # (c, 4, 3) deformed corners
        xy = self._sec_xy(Q.reshape(-1, 3)).reshape(-1, 4, 2)
        xyz = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], -1)
        tris = np.concatenate([xyz[rows][:, corner].reshape(-1, 9) for rows, corner in sc["tris"]])
        ids = np.concatenate([sc["cells"][rows] for rows, _ in sc["tris"]])
        self._draw_tris(r, tris, offset, self._sec_clip, r.opaque)
        rgb = cell_rgb[ids]
        if self.crack_color is not None:
            rgb[cracked[ids]] = self.crack_color
        a, b = sc["bends"][..., 0], sc["bends"][..., 1]
        B = (X[a] + sc["bt"][..., None] * (X[b] - X[a])).reshape(-1, 3)  # (2 k, 3)
        bxy = self._sec_xy(B).reshape(-1, 2, 2)
        outline = np.concatenate([bxy, np.zeros((len(bxy), 2, 1))], -1).reshape(-1, 6)
        return rgb, ids, self._view_xyz(B).reshape(-1, 6), outline

    @staticmethod
    def _colors(rgb):
        c = _pack(np.asarray(rgb, np.float64).reshape(-1, 3))
        return np.ascontiguousarray(c if len(c) else np.zeros(1, np.uint32))

    @staticmethod
    def _draw_tris(r, tris, offset, clip, keys):
        if len(tris):
            r.triangles(np.ascontiguousarray(tris, np.float32), int(offset), *clip, keys)

    def _decorate(self, img, field, lo, hi, lut, n_cracked, caption):
        T = _text()
        if self.labels and self._label_row > self.tick_px:
            # each label within its own panel (the view's used to run into the section's)
            x0, x1 = self.panels["view"][:2]
            if self._sec:
                x1 = self.panels["section"][0]
            gap = self.tick_px // 2
            self._label(T, img, (f"crack surface: {n_cracked} cells",
                                 f"{n_cracked} cells cracked", f"{n_cracked} cracked"),
                        x0, x1 - gap)
            if self._sec:
                s0, s1 = self.panels["section"][:2]
                self._label(T, img, (self._section_label(), self._section_label(short="cut")),
                            s0, max(s1, s0 + 1))
        if self._decor:
            draw_colorbar(img, field, lo, hi, lut, self._bar, self.tick_px, self.bar_title,
                          self.width, self.bar_band)
        if isinstance(caption, dict):
            caption = caption_for(**caption)
        if caption and self.cap_h:
            T.draw(img, str(caption), max(4, int(0.015 * self.width)),
                   int(round(self.cap_h * 0.72)), self.font_px)

    def _label(self, T, img, texts, x0, x1):
        """Draw the first of ``texts`` (longest first) that fits between columns x0 and x1
        at the tick font size, else the last one, smaller (down to 0.6 of it) until it fits."""
        px = self.tick_px
        for text in texts:
            if x0 + T.mask(text, px)[0].shape[1] <= x1:
                T.draw(img, text, x0, self._label_row, px)
                return
        text = texts[-1]
        while px > max(6, int(0.6 * self.tick_px)) and x0 + T.mask(text, px)[0].shape[1] > x1:
            px -= 1
        T.draw(img, text, x0, self._label_row, px)

    def _section_label(self, short=None):
        """"section y = 25 mm" (``short``: another first word, e.g. "cut")."""
        sc = self._sec
        n = sc["normal"]
        ax = int(np.argmax(np.abs(n)))
        if abs(n[ax]) > 1 - 1e-9:
            return f"{short or 'section'} {'xyz'[ax]} = {sc['point'][ax] * 1e3:.4g} mm"
        return "section normal (" + ", ".join(f"{c:.2f}" for c in n) + ")"

    def visible_cells(self) -> np.ndarray:
        """(H, W) int64: the cell whose crack face (view) or section polygon (section)
        the last frame shows at each pixel, -1 where none."""
        ids = self._r.opaque_ids()
        out = np.full(ids.shape, -1, np.int64)
        hit = (ids >= 0) & (ids < len(self._opaque_cells))
        out[hit] = self._opaque_cells[ids[hit]]
        return out


# ---------------------------------------------------------------------- PNG convenience
def render3d_frame(sim, path=None, width=1280, height=720, caption=None, **kw):
    """One frame (H, W, 3) uint8 of a tetrahedral ``sim``, also written to ``path`` (PNG,
    atomically) unless it is None. ``kw`` are Renderer3D options; the colour range is
    that of this state alone (autorange "frame")."""
    kw.setdefault("autorange", "frame")
    img = Renderer3D(sim, width, height, **kw).frame(caption=caption)
    if path is not None:
        write_image(path, img)
    return img
