"""Off-screen frames and movies of a simulation: a rasteriser written as Taichi kernels.

No window, display, GGUI or Vulkan is used: the mesh is rasterised by Taichi kernels into
an image field on the simulation's own arch (cpu or cuda), copied to numpy once per frame,
and the colour bar and caption are composed in numpy with text rasterised by FreeType
(matplotlib's bundled ft2font, cached per string).

    r = Renderer(sim, 1280, 720, field="damage", magnify=10)
    img = r.frame(caption="uniaxial tension  t = 1.2 ms")       # (720, 1280, 3) uint8
    with MovieWriter("out/movie.mp4", fps=30) as mw:
        sched = FrameSchedule(n_target=240)
        ...  if sched.due(progress, broken, stress, peak): mw.add(r.frame(...))
    sim_render(sim, "frame.png", field="stress")

Rasterisation
    The deformed mesh is X + magnify * u, mapped onto the viewport (the frame less the
    caption band at the top and the colour-bar band at the right, with a margin) keeping
    the specimen's aspect ratio; ``extent`` (xmin, xmax, ymin, ymax) [m] fixes the mapped
    region (default: the reference bounding box, so a movie does not zoom; magnified
    displacements that leave it are clipped). One thread per cell walks the cell's pixel
    bounding box and tests each pixel centre against the three edge functions (inclusive,
    any orientation, so inverted cells still draw); a covered pixel takes
    ``atomic_max(cell id)``, so overlaps resolve deterministically to the highest cell id.
    A per-pixel pass then colours each pixel from its cell: the cell value through the
    colour map's 256-entry LUT, the background where no cell covers it, and (``edges``) a
    darkened rim where the pixel lies within ~0.6 px of its cell's edge.

Cracks
    A cell whose damage (fraction of broken bonds) is >= ``crack_at`` (default 2/3: at most
    one bond left, so one of its nodes is cut off from the other two and the material is
    separated there) is drawn in ``crack_color`` (black), whatever the field. Broken cells
    straddle the crack, so with magnify > 1 the opened crack is a black band that widens
    with the opening; the background (white) stays distinct from cracks.

Fields (the per-cell value, computed in a Taichi kernel)
    damage        fraction of broken bonds [-], range [0, 1]
    plastic       mean plastic strain of the cell's intact bonds [-]
    stress        max principal stress of the cell virial [MPa on the bar], see
                  ``ti_swdvib.fields`` (computed only when this field is drawn)
    displacement  |u| at the cell centroid [mm on the bar]
    Without vmin/vmax the range is the 0.5-99.5 percentile of the intact cells' values
    (so a crack-tip singularity does not wash the map out); with ``autorange="running"``
    (default) it only ever widens, so a movie's colours stay comparable frame to frame.
"""

import math
import os
from pathlib import Path

import numpy as np
import taichi as ti

from . import runtime
from .atomic import atomic_path, publish, temp_path, write_image
from .errors import InputError

__all__ = ["Renderer", "MovieWriter", "FrameSchedule", "sim_render", "caption_for", "FIELDS",
           "colormap_lut"]

#: field name -> (colour-bar title, display unit, SI-to-display factor, default colour map)
FIELDS = {
    "damage": ("damage", "-", 1.0, ("YlOrRd", 0.12, 1.0)),
    "plastic": ("plastic strain", "-", 1.0, ("YlGnBu", 0.08, 1.0)),
    "stress": ("max principal stress", "MPa", 1e-6, ("coolwarm", 0.0, 1.0)),
    "displacement": ("|u|", "mm", 1e3, ("viridis", 0.0, 1.0)),
}
_KIND = {"damage": 0, "plastic": 1, "stress": 2, "displacement": 3}


def colormap_lut(cmap, n: int = 256) -> np.ndarray:
    """A (n, 3) uint8 LUT from a matplotlib colour-map name, a (name, lo, hi) truncation,
    or an (k, 3) array of colours (0-255 or 0-1), resampled to n entries."""
    if isinstance(cmap, np.ndarray) or (isinstance(cmap, (list, tuple)) and len(cmap)
                                        and not isinstance(cmap[0], str)):
        a = np.asarray(cmap, float)
        if a.ndim != 2 or a.shape[1] < 3 or len(a) < 2:
            raise InputError("cmap", "a colour array must be (k, 3) with k >= 2")
        a = a[:, :3] * (255.0 if a.max() <= 1.0 else 1.0)
        t = np.linspace(0, 1, len(a))
        s = np.linspace(0, 1, n)
        return np.clip(np.stack([np.interp(s, t, a[:, i]) for i in range(3)], 1) + 0.5,
                       0, 255).astype(np.uint8)
    import matplotlib
    name, lo, hi = (cmap, 0.0, 1.0) if isinstance(cmap, str) else cmap
    try:
        cm = matplotlib.colormaps[name]
    except KeyError:
        raise InputError("cmap", f"unknown colour map {name!r}") from None
    rgb = cm(np.linspace(lo, hi, n))[:, :3]
    return (rgb * 255 + 0.5).astype(np.uint8)


def _rgb(name, c):
    a = np.asarray(c, float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(name, f"must be an (r, g, b) colour (got {c!r})")
    if a.max() <= 1.0 and not np.all(a == np.round(a)):
        a = a * 255
    return tuple(int(v) for v in np.clip(np.round(a), 0, 255))


# ---------------------------------------------------------------------- text (FreeType)
class _Text:
    """Strings rasterised to alpha masks with matplotlib's FreeType wrapper (cached)."""

    def __init__(self):
        from matplotlib import font_manager, ft2font
        self._font = ft2font.FT2Font(font_manager.findfont("DejaVu Sans"))
        self._cache: dict = {}

    def mask(self, s: str, px: int):
        """(alpha (h, w) uint8, descent px) of ``s`` at a font size of ``px`` pixels."""
        key = (s, px)
        hit = self._cache.get(key)
        if hit is None:
            f = self._font
            f.clear()
            f.set_size(px, 72)
            f.set_text(s, 0.0)
            f.draw_glyphs_to_bitmap(antialiased=True)
            hit = (np.asarray(f.get_image()).copy(), f.get_descent() / 64.0)
            if len(self._cache) > 512:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def draw(self, img, s, x, baseline, px, color=(20, 20, 20), anchor="left"):
        """Alpha-blend ``s`` into img (H, W, 3) with its baseline at row ``baseline``;
        ``anchor`` left / right / center of the text at column x."""
        a, d = self.mask(s, px)
        h, w = a.shape
        if h == 0 or w == 0:
            return 0
        x0 = int(round(x - (w if anchor == "right" else w / 2 if anchor == "center" else 0)))
        y0 = int(round(baseline + d - h))
        H, W = img.shape[:2]
        ys, xs = max(y0, 0), max(x0, 0)
        ye, xe = min(y0 + h, H), min(x0 + w, W)
        if ys >= ye or xs >= xe:
            return w
        al = a[ys - y0:ye - y0, xs - x0:xe - x0, None].astype(np.float32) * (1 / 255.0)
        region = img[ys:ye, xs:xe].astype(np.float32)
        img[ys:ye, xs:xe] = (region + al * (np.asarray(color, np.float32) - region) + 0.5
                             ).astype(np.uint8)
        return w


_TEXT = None


def _text():
    global _TEXT
    if _TEXT is None:
        _TEXT = _Text()
    return _TEXT


def caption_for(scene=None, time=None, strain=None, stress=None, **extra) -> str:
    """A caption line: scene name, time [s -> ms], strain [-], stress [Pa -> MPa], extras."""
    parts = []
    if scene:
        parts.append(str(scene))
    if time is not None:
        parts.append(f"t = {time * 1e3:.4g} ms")
    if strain is not None:
        parts.append(f"strain = {strain:.4g}")
    if stress is not None:
        parts.append(f"stress = {stress * 1e-6:.4g} MPa")
    for k, v in extra.items():
        parts.append(f"{k} = {v:.4g}" if isinstance(v, (float, np.floating)) else f"{k} = {v}")
    return "    ".join(parts)


# ---------------------------------------------------------------------- Taichi passes
@ti.data_oriented
class _Raster:
    """The image buffers and kernels of one (pool slot, frame size)."""

    def __init__(self, slot, width, height):
        self.n_nodes, self.n_cells = slot.model.n_nodes, slot.model.n_cells
        self.W, self.H = width, height
        self.NB = slot.cell.NB
        self.X = slot.model.X
        self.u = slot.state.u
        self.cell_nodes = slot.model.cell_nodes
        self.alive = slot.state.alive
        self.eps_p = slot.state.eps_p
        fb = ti.FieldsBuilder()
        self.scr = ti.Vector.field(2, ti.f32)
        self.val = ti.field(ti.f32)
        self.ids = ti.field(ti.i32)
        self.img = ti.field(ti.u32)  # the RGB bytes of the image, packed in words
        self.lut = ti.Vector.field(3, ti.u8)
        fb.dense(ti.i, slot.capacity_nodes).place(self.scr)
        fb.dense(ti.i, slot.capacity_cells).place(self.val)
        fb.dense(ti.ij, (height, width)).place(self.ids)
        fb.dense(ti.i, height * width * 3 // 4).place(self.img)
        fb.dense(ti.i, 256).place(self.lut)
        self._tree = fb.finalize()
        self.lut_key = None  # which colour map the LUT field holds
        self.clear()  # shade() leaves the id buffer cleared for the next frame

    def destroy(self):
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None

    @ti.kernel
    def project(self, mag: ti.f64, x0: ti.f64, y0: ti.f64, ox: ti.f64, oy: ti.f64,
                s: ti.f64):
        """Screen coordinates (column, row) of the deformed nodes; rows grow downwards."""
        for i in range(self.n_nodes[0]):
            p = self.X[i] + mag * self.u[i]
            self.scr[i] = ti.Vector([ti.cast(ox + s * (p[0] - x0), ti.f32),
                                     ti.cast(oy - s * (p[1] - y0), ti.f32)])

    @ti.kernel
    def values(self, kind: ti.template(), sigma: ti.template()):
        for c in range(self.n_cells[0]):
            v = 0.0
            al = self.alive[c]
            if ti.static(kind == 0):  # damage
                nb = 0
                for e in ti.static(range(self.NB)):
                    nb += (al >> e) & 1
                v = (self.NB - nb) / self.NB
            elif ti.static(kind == 1):  # mean plastic strain of intact bonds
                ep = self.eps_p[c]
                tot = 0.0
                nb = 0
                for e in ti.static(range(self.NB)):
                    if (al >> e) & 1 == 1:
                        tot += ep[e]
                        nb += 1
                if nb > 0:
                    v = tot / nb
            elif ti.static(kind == 2):  # max principal stress
                sg = sigma[c]
                cen = 0.5 * (sg[0] + sg[1])
                r = ti.sqrt(0.25 * (sg[0] - sg[1]) ** 2 + sg[2] ** 2)
                v = cen + r
            else:  # |u| at the centroid
                nid = self.cell_nodes[c]
                uc = (self.u[nid[0]] + self.u[nid[1]] + self.u[nid[2]]) / 3.0
                v = uc.norm()
            self.val[c] = ti.cast(v, ti.f32)

    def image(self) -> np.ndarray:
        """The shaded image (H, W, 3) uint8."""
        a = self.img.to_numpy()
        if a.dtype != np.uint32:
            a = a.astype(np.uint32)
        if not np.little_endian:
            a = a.byteswap()
        return a.view(np.uint8).reshape(self.H, self.W, 3)

    @ti.kernel
    def clear(self):
        for py, px in self.ids:
            self.ids[py, px] = -1

    @ti.kernel
    def raster(self, vx0: ti.i32, vx1: ti.i32, vy0: ti.i32, vy1: ti.i32):
        """One thread per cell: mark the pixels whose centres it covers (max cell id)."""
        for c in range(self.n_cells[0]):
            nid = self.cell_nodes[c]
            a, b, d = self.scr[nid[0]], self.scr[nid[1]], self.scr[nid[2]]
            area = (b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0])
            if ti.abs(area) > 1e-12:
                sgn = 1.0 if area > 0 else -1.0
                tol = -1e-5 * ti.abs(area)
                xa = ti.max(ti.cast(ti.floor(ti.min(a[0], b[0], d[0])), ti.i32), vx0)
                xb = ti.min(ti.cast(ti.ceil(ti.max(a[0], b[0], d[0])), ti.i32), vx1)
                ya = ti.max(ti.cast(ti.floor(ti.min(a[1], b[1], d[1])), ti.i32), vy0)
                yb = ti.min(ti.cast(ti.ceil(ti.max(a[1], b[1], d[1])), ti.i32), vy1)
                for py in range(ya, yb):
                    for px in range(xa, xb):
                        qx = ti.cast(px, ti.f32) + 0.5
                        qy = ti.cast(py, ti.f32) + 0.5
                        w0 = sgn * ((d[0] - b[0]) * (qy - b[1]) - (d[1] - b[1]) * (qx - b[0]))
                        w1 = sgn * ((a[0] - d[0]) * (qy - d[1]) - (a[1] - d[1]) * (qx - d[0]))
                        w2 = sgn * ((b[0] - a[0]) * (qy - a[1]) - (b[1] - a[1]) * (qx - a[0]))
                        if w0 >= tol and w1 >= tol and w2 >= tol:
                            ti.atomic_max(self.ids[py, px], c)

    @ti.func
    def _pixel(self, py, px, vmin, inv, crack_n, bg, crack, edge, edges: ti.template(),
               clear: ti.template()):
        """Colour (i32 r, g, b) of pixel (py, px) from the cell that covers it; resets the
        pixel's cell id for the next frame (``clear``; else another field may be shaded
        from the same raster)."""
        c = self.ids[py, px]
        col = bg
        if c >= 0:
            al = self.alive[c]
            nb = 0
            for e in ti.static(range(self.NB)):
                nb += (al >> e) & 1
            if self.NB - nb >= crack_n:
                col = crack
            else:
                t = ti.cast((self.val[c] - vmin) * inv, ti.f64)
                if not (t >= 0.0):  # below the range, or NaN
                    t = 0.0
                t = ti.min(t, 1.0)
                col = ti.cast(self.lut[ti.cast(t * 255.0 + 0.5, ti.i32)], ti.i32)
            if ti.static(edges):
                nid = self.cell_nodes[c]
                a, b, d = self.scr[nid[0]], self.scr[nid[1]], self.scr[nid[2]]
                qx = ti.cast(px, ti.f32) + 0.5
                qy = ti.cast(py, ti.f32) + 0.5
                area = (b[0] - a[0]) * (d[1] - a[1]) - (b[1] - a[1]) * (d[0] - a[0])
                sgn = 1.0 if area > 0 else -1.0
                w0 = sgn * ((d[0] - b[0]) * (qy - b[1]) - (d[1] - b[1]) * (qx - b[0]))
                w1 = sgn * ((a[0] - d[0]) * (qy - d[1]) - (a[1] - d[1]) * (qx - d[0]))
                w2 = sgn * ((b[0] - a[0]) * (qy - a[1]) - (b[1] - a[1]) * (qx - a[0]))
                dist = ti.min(w0 / ((d - b).norm() + 1e-12), w1 / ((a - d).norm() + 1e-12),
                              w2 / ((b - a).norm() + 1e-12))
                if dist < 0.6:
                    col = (col + edge) // 2
        if ti.static(clear):
            self.ids[py, px] = -1
        return col

    @ti.kernel
    def shade(self, vmin: ti.f32, inv: ti.f32, crack_n: ti.i32, bg: ti.types.vector(3, ti.i32),
              crack: ti.types.vector(3, ti.i32), edge: ti.types.vector(3, ti.i32),
              edges: ti.template(), clear: ti.template()):
        """Colour every pixel. The image is packed as RGB bytes in u32 words (4 pixels =
        12 bytes = 3 words per thread): byte stores and byte-field copies are slow."""
        for g in range(self.H * self.W // 4):
            w = ti.Vector([0, 0, 0], dt=ti.u32)
            for q in ti.static(range(4)):
                k = 4 * g + q
                col = self._pixel(k // self.W, k % self.W, vmin, inv, crack_n, bg, crack,
                                  edge, edges, clear)
                for ch in ti.static(range(3)):
                    byte = ti.static(3 * q + ch)
                    w[byte // 4] |= ti.cast(col[ch] & 255, ti.u32) << ti.static(8 * (byte % 4))
            for i in ti.static(range(3)):
                self.img[3 * g + i] = w[i]


def _raster_for(sim, width, height) -> _Raster:
    """One raster (buffers + compiled kernels) per pool slot and frame size."""
    return sim._lease.slot.extra(("raster", width, height),
                                 lambda slot: _Raster(slot, width, height))


# ---------------------------------------------------------------------- the renderer
class Renderer:
    """Frames (H, W, 3) uint8 of a simulation's deformed mesh coloured by a cell field.

    sim         the Simulation (its Taichi runtime and arch are used)
    width, height  frame size in pixels, both even (H.264 needs even dimensions)
    field       "damage", "plastic", "stress" or "displacement" (see the module docstring)
    magnify     displacement magnification of the drawn shape [-]
    edges       draw the cell edges
    vmin, vmax  colour range in SI units (None: automatic, see ``autorange``)
    cmap        matplotlib colour-map name, (name, lo, hi) or (k, 3) colours; None: per field
    crack_at    damage from which a cell is drawn in ``crack_color`` (default 2/3)
    background, crack_color, edge_color   (r, g, b) 0-255
    extent      (xmin, xmax, ymin, ymax) [m] mapped to the viewport; None: reference bbox
    colorbar    draw the colour bar (dropped automatically on frames under 160 x 120)
    autorange   "running" (range only widens: stable movie colours) or "frame"
    center      a value (e.g. 0 for stress) the automatic range is made symmetric about, so
                a diverging colour map's middle colour marks it; None: not centred
    caption_band  keep a band at the top for the caption (False: the drawing starts there)
    bar_title   write "field [unit]" above the colour bar
    margin      the margin around the drawing [px]; None: 4 % of the smaller frame side
    text_height  the frame height [px] that sizes the text (None: this frame's height; a
                panel of a larger picture passes the picture's, so its labels match)
    clip        the automatic range leaves out this percentage of the cells at each end
                (0.5: a crack-tip singularity does not wash the map out)
    """

    def __init__(self, sim, width=1280, height=720, field="damage", magnify=1.0, edges=False,
                 vmin=None, vmax=None, cmap=None, crack_at=2.0 / 3.0,
                 background=(255, 255, 255), crack_color=(0, 0, 0), edge_color=(40, 40, 40),
                 extent=None, colorbar=True, autorange="running", center=None,
                 caption_band=True, bar_title=True, margin=None, text_height=None,
                 clip=0.5):
        runtime.check(sim.epoch)
        width, height = int(width), int(height)
        if width < 16 or height < 16 or width % 2 or height % 2:
            raise InputError("size", f"width and height must be even and >= 16 px "
                             f"(got {width} x {height}); H.264 needs even dimensions")
        if autorange not in ("running", "frame"):
            raise InputError("autorange", f"must be 'running' or 'frame' (got {autorange!r})")
        self.sim = sim
        self.width, self.height = width, height
        self.field = self._check_field(field)
        self.magnify = float(magnify)
        self.edges = bool(edges)
        self.vmin, self.vmax = vmin, vmax
        self.crack_at = float(crack_at)
        self.background = _rgb("background", background)
        self.crack_color = _rgb("crack_color", crack_color)
        self.edge_color = _rgb("edge_color", edge_color)
        self.colorbar = bool(colorbar)
        self.autorange = autorange
        self.center = None if center is None else float(center)
        self.caption_band, self.bar_title = bool(caption_band), bool(bar_title)
        self.margin = None if margin is None else max(0, int(margin))
        self.text_height = None if text_height is None else float(text_height)
        self.clip = float(clip)
        if not 0.0 <= self.clip < 50.0:
            raise InputError("clip", f"must be a percentage in [0, 50) (got {clip})")
        self._cmap = cmap
        self._lut_key = None
        self._range: dict = {}
        self._r = _raster_for(sim, width, height)
        P = sim.points
        if extent is None:
            extent = (P[:, 0].min(), P[:, 0].max(), P[:, 1].min(), P[:, 1].max())
        x0, x1, y0, y1 = (float(v) for v in extent)
        if not (x1 > x0 and y1 > y0):
            raise InputError("extent", f"must be (xmin, xmax, ymin, ymax) with max > min "
                             f"(got {extent})")
        self.extent = (x0, x1, y0, y1)
        self._layout()

    # -- configuration -------------------------------------------------------------------
    @property
    def crack_bonds(self) -> int:
        """Broken bonds from which a cell is drawn as crack: ceil(crack_at x 3)."""
        return int(math.ceil(self.crack_at * self.sim.cell.NB - 1e-9))

    @staticmethod
    def _check_field(field):
        if field not in FIELDS:
            raise InputError("field", f"unknown field {field!r}; allowed: {', '.join(FIELDS)}")
        return field

    @property
    def cmap(self):
        return self._cmap

    @cmap.setter
    def cmap(self, value):
        self._cmap = value
        self._lut_key = None

    def reset_range(self):
        """Forget the running colour ranges."""
        self._range.clear()

    def _layout(self):
        W, H = self.width, self.height
        small = W < 160 or H < 120
        self._decor = self.colorbar and not small
        th = self.text_height or H
        self.font_px = max(9, int(round(th * 0.03)))
        self.tick_px = max(8, int(round(th * 0.024)))
        self.cap_h = 0 if small or not self.caption_band else int(round(self.font_px * 1.9))
        self.bar_band = int(round(max(90, W * 0.12))) if self._decor else 0
        m = max(2, int(round(0.04 * min(W, H)))) if not small else 1
        m = m if self.margin is None else self.margin
        vx0, vx1 = m, W - self.bar_band - m
        vy0, vy1 = self.cap_h + m, H - m
        x0, x1, y0, y1 = self.extent
        s = min((vx1 - vx0) / (x1 - x0), (vy1 - vy0) / (y1 - y0))
        ox = 0.5 * (vx0 + vx1) - 0.5 * s * (x1 - x0)
        oy = 0.5 * (vy0 + vy1) + 0.5 * s * (y1 - y0)  # row of y = y0 (rows grow down)
        self._map = (x0, y0, ox, oy, s)
        self._viewport = (vx0, vx1, vy0, vy1)
        if self._decor:
            bw = max(8, int(round(W * 0.016 if self.text_height is None
                                  else self.text_height * 0.028)))
            bx = W - self.bar_band + int(round(0.12 * self.bar_band))
            by0 = self.cap_h + m + int(round(self.tick_px * (2.4 if self.bar_title else 0.6)))
            by1 = H - m - int(round(self.tick_px * 0.6))
            self._bar = (bx, bx + bw, by0, max(by1, by0 + 8))

    def pixel_of(self, x, y):
        """(row, column) of the pixel at reference point (x, y) [m] (undeformed)."""
        x0, y0, ox, oy, s = self._map
        return int(math.floor(oy - s * (y - y0))), int(math.floor(ox + s * (x - x0)))

    @property
    def colorbar_box(self):
        """(x0, x1, y0, y1): pixel columns [x0, x1) and rows [y0, y1) of the colour bar,
        or None when the frame has none (colorbar=False or a frame too small)."""
        return self._bar if self._decor else None

    def _lut(self, field):
        cmap = self._cmap if self._cmap is not None else FIELDS[field][3]
        key = repr(cmap) if not isinstance(cmap, np.ndarray) else cmap.tobytes()
        if key != self._lut_key:
            self._lut_np = colormap_lut(cmap)
            self._lut_key = key
        # the raster is shared by the renderers of a simulation: upload when it changes
        if self._r.lut_key != key:
            self._r.lut.from_numpy(self._lut_np)
            self._r.lut_key = key
        return self._lut_np

    # -- values and range ----------------------------------------------------------------
    def cell_values(self, field=None) -> np.ndarray:
        """The per-cell values (m,) of ``field`` [SI] as the frame colours them."""
        field = self._check_field(field or self.field)
        self._compute(field)
        return self._values().astype(np.float64)

    def _values(self) -> np.ndarray:
        """The raster's value buffer cut to this simulation's cells."""
        from .state import FieldView
        return FieldView(self._r.val, self.sim.n_cells).to_numpy()

    def _compute(self, field):
        r = self._r
        if field == "stress":
            from .fields import StressPass
            sp = StressPass(self.sim)
            sp.run()
            r.values(_KIND[field], sp.sigma)
        else:
            r.values(_KIND[field], r.val)  # sigma unused

    def _value_range(self, field):
        if field == "damage" and self.vmin is None and self.vmax is None:
            return 0.0, 1.0
        lo, hi = self.vmin, self.vmax
        if lo is None or hi is None:
            v = self._values()
            if self.sim.effects.fracture:  # leave the cracked cells out
                broken = (~self.sim.bond_states()["bond_alive"]).sum(axis=1)
                v = v[(broken < self.crack_bonds) & np.isfinite(v)]
            else:
                v = v[np.isfinite(v)]
            if len(v):
                plo, phi = np.percentile(v, [self.clip, 100.0 - self.clip]) if len(v) > 200 \
                    else (v.min(), v.max())
            else:
                plo, phi = 0.0, 1.0
            if field in ("plastic", "displacement"):
                plo = min(plo, 0.0)
            if self.autorange == "running" and field in self._range:
                rlo, rhi = self._range[field]
                plo, phi = min(plo, rlo), max(phi, rhi)
            self._range[field] = (plo, phi)
            lo = plo if lo is None else lo
            hi = phi if hi is None else hi
        lo, hi = float(lo), float(hi)
        if self.center is not None and (self.vmin is None or self.vmax is None):
            half = max(abs(lo - self.center), abs(hi - self.center))
            lo, hi = self.center - half, self.center + half
        if not hi > lo:
            pad = max(abs(lo) * 1e-3, 1e-30)
            lo, hi = lo - pad, hi + pad
        return lo, hi

    # -- a frame -------------------------------------------------------------------------
    def frame(self, caption=None, field=None, rasterize=True, clear=True) -> np.ndarray:
        """The frame (H, W, 3) uint8 of the current state; ``caption`` a str or a dict of
        caption_for arguments; ``field`` overrides the renderer's field for this frame.
        ``rasterize=False`` shades the cells of the raster the previous frame left with
        ``clear=False`` (two fields of one state at the cost of one rasterisation; the
        renderers must share the raster, size, extent and magnification)."""
        runtime.check(self.sim.epoch)
        field = self._check_field(field or self.field)
        r = self._r
        lut = self._lut(field)
        self._compute(field)
        lo, hi = self._value_range(field)
        if rasterize:
            x0, y0, ox, oy, s = self._map
            r.project(self.magnify, x0, y0, ox, oy, s)
            r.raster(*self._viewport)
        r.shade(lo, 1.0 / (hi - lo), self.crack_bonds, self.background, self.crack_color,
                self.edge_color, self.edges, bool(clear))
        img = r.image()
        if self._decor:
            draw_colorbar(img, field, lo, hi, lut, self._bar, self.tick_px,
                          self.bar_title, self.width, self.bar_band)
        if isinstance(caption, dict):
            caption = caption_for(**caption)
        if caption and self.cap_h:
            _text().draw(img, str(caption), max(4, int(0.015 * self.width)),
                         int(round(self.cap_h * 0.72)), self.font_px)
        return np.ascontiguousarray(img)


def draw_colorbar(img, field, lo, hi, lut, bar, tick_px, bar_title, width, bar_band):
    """The colour bar of ``field`` (values lo..hi, colours ``lut``) into ``img`` in the
    pixel box ``bar`` = (x0, x1, y0, y1), tick labels ``tick_px`` high, and with
    ``bar_title`` its title above it, within the frame ``width`` and its bar band."""
    from matplotlib.ticker import MaxNLocator
    title, unit, scale, _ = FIELDS[field]
    bx0, bx1, by0, by1 = bar
    n = by1 - by0
    idx = np.clip(((1.0 - (np.arange(n) + 0.5) / n) * 255 + 0.5).astype(int), 0, 255)
    img[by0:by1, bx0:bx1] = lut[idx][:, None, :]
    dark = np.array((30, 30, 30), np.uint8)
    img[by0 - 1:by1 + 1, [bx0 - 1, bx1]] = dark
    img[[by0 - 1, by1], bx0 - 1:bx1 + 1] = dark
    T = _text()
    slo, shi = lo * scale, hi * scale
    ticks = [t for t in MaxNLocator(nbins=5).tick_values(slo, shi)
             if slo - 1e-9 * (shi - slo) <= t <= shi + 1e-9 * (shi - slo)]
    span = max(abs(slo), abs(shi))
    step = (ticks[1] - ticks[0]) if len(ticks) > 1 else span
    digits = max(0, -int(math.floor(math.log10(step))) if step > 0 else 0)
    use_sci = span > 0 and (span >= 1e5 or span < 1e-3)
    tl = max(3, (bx1 - bx0) // 3)
    for t in ticks:
        row = int(round(by1 - 1 - (t - slo) / (shi - slo) * (n - 1)))
        img[row, bx1:bx1 + tl] = dark
        lab = f"{t:.2e}" if use_sci else f"{t:.{min(digits, 6)}f}"
        T.draw(img, lab, bx1 + tl + 4, row + tick_px * 0.36, tick_px)
    if not bar_title:
        return
    head = f"{title} [{unit}]"
    w = T.mask(head, tick_px)[0].shape[1]
    x = width - bar_band + 4
    if x + w > width - 4:  # wider than the band: end at the frame's edge
        x = max(0, width - 4 - w)
    T.draw(img, head, x, by0 - int(tick_px * 1.1), tick_px)


# ---------------------------------------------------------------------- PNG convenience
def sim_render(sim, path=None, field="damage", width=1280, height=720, caption=None, **kw):
    """One frame (H, W, 3) uint8 of ``sim``, also written to ``path`` (PNG, atomically)
    unless it is None.

    ``kw`` are Renderer options (magnify, edges, vmin, vmax, cmap, ...). The frame's colour
    range is that of this state alone (autorange "frame")."""
    kw.setdefault("autorange", "frame")
    r = Renderer(sim, width, height, field=field, **kw)
    img = r.frame(caption=caption)
    if path is not None:
        write_image(path, img)
    return img


# ---------------------------------------------------------------------- movies
class MovieWriter:
    """H.264 movie (yuv420p) through imageio-ffmpeg, written atomically.

    Frames go to a hidden temporary .mp4 in the folder of ``path``, moved into place by
    ``close()`` (a failed run, or an exception inside the ``with`` block, leaves no partial
    movie). ``keep_frames_dir``: also write each frame as frame_000000.png there.
    ``gif``: also write ``path`` with suffix .gif (frames downscaled by ``gif_scale``,
    at most ``gif_fps`` frames per second). Frame sizes must be even and all the same.
    ``preset``: libx264's speed preset; "veryfast" encodes the three-panel frames about
    3 x faster than the default "medium" (22 -> 8 ms a 1280 x 720 frame on 2 cores) at
    about the same size.
    """

    def __init__(self, path, fps=30, keep_frames_dir=None, gif=False, quality=8,
                 gif_scale=0.5, gif_fps=15, preset="veryfast"):
        self.path = Path(path)
        self.fps = float(fps)
        if not self.fps > 0:
            raise InputError("fps", f"must be > 0 (got {fps})")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.quality = quality
        self.preset = preset
        self.keep = Path(keep_frames_dir) if keep_frames_dir else None
        if self.keep:
            self.keep.mkdir(parents=True, exist_ok=True)
        self.gif = bool(gif)
        self.gif_scale, self.gif_fps = float(gif_scale), float(gif_fps)
        self.n_frames = 0
        self._writer = None
        self._gif_frames: list = []
        self._shape = None
        self._tmp = temp_path(self.path, suffix=".tmp.mp4")
        self.closed = False

    def add(self, frame, repeat=1):
        """Append ``frame`` (H, W, 3) uint8, ``repeat`` times (e.g. to hold the last state)."""
        for _ in range(max(1, int(repeat))):
            self._add(frame)

    def _add(self, frame):
        if self.closed:
            raise RuntimeError("MovieWriter is closed")
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] not in (3, 4):
            raise InputError("frame", "must be an (H, W, 3) uint8 image")
        frame = np.ascontiguousarray(frame[..., :3])
        if self._shape is None:
            if frame.shape[0] % 2 or frame.shape[1] % 2:
                raise InputError("frame", f"H.264 needs even dimensions (got {frame.shape[:2]})")
            self._shape = frame.shape
            import imageio.v2 as imageio
            self._writer = imageio.get_writer(
                self._tmp, format="FFMPEG", mode="I", fps=self.fps, codec="libx264",
                quality=self.quality, pixelformat="yuv420p", macro_block_size=1,
                ffmpeg_log_level="error",
                output_params=["-preset", str(self.preset)] if self.preset else None)
        elif frame.shape != self._shape:
            raise InputError("frame", f"size {frame.shape} differs from the first {self._shape}")
        self._writer.append_data(frame)
        if self.keep:
            write_image(self.keep / f"frame_{self.n_frames:06d}.png", frame)
        if self.gif:
            every = max(1, int(round(self.fps / self.gif_fps)))
            if self.n_frames % every == 0:
                step = max(1, int(round(1.0 / self.gif_scale)))
                self._gif_frames.append(frame[::step, ::step].copy())
        self.n_frames += 1

    def close(self):
        """Finish the movie and move it into place; returns its path (None: no frames)."""
        if self.closed:
            return self.path if self.path.exists() else None
        self.closed = True
        try:
            if self._writer is None:
                return None
            self._writer.close()
            self._writer = None
            publish(self._tmp, self.path)
            if self.gif and self._gif_frames:
                self._write_gif()
            return self.path
        finally:
            self.abort()

    def _write_gif(self):
        from PIL import Image
        with atomic_path(self.path.with_suffix(".gif")) as tmp:
            ims = [Image.fromarray(f) for f in self._gif_frames]
            every = max(1, int(round(self.fps / self.gif_fps)))
            ims[0].save(tmp, save_all=True, append_images=ims[1:], loop=0,
                        duration=int(round(1000.0 * every / self.fps)))

    def abort(self):
        """Drop the movie being written (no file is left)."""
        self.closed = True
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - dropping it anyway
                pass
            self._writer = None
        self._gif_frames = []
        if os.path.exists(self._tmp):
            os.remove(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


class FrameSchedule:
    """When to take a movie frame, from the load progress and the crack growth.

    n_target      frames a run to failure is aimed at (240 = 8 s at 30 fps)
    pre_fraction  share of n_target spent before the peak, if the whole load path were
                  pre-peak: the coarse interval is dp = p_end / (pre_fraction * n_target)
    refine        after the peak the progress interval is dp / refine
    drop, confirm, settle   the post-peak phase starts at the first broken bond, or once
                  the stress has stayed below (1 - drop) x its running peak for
                  ``confirm`` calls in a row; the running peak only counts stresses from
                  load progress ``settle`` x p_end on (the start-up transient of a
                  velocity-driven boundary is not a peak)
    bond_step, bond_growth   post-peak, a frame is also due when the broken-bond count
                  grew by max(bond_step, bond_growth x count at the last frame) since it
                  (crack growth is often fast in load progress: these frames show it)
    stress_step   post-peak, a frame is also due when the stress changed by this fraction
                  of the peak since the last frame (the load drop of a brittle failure)
    p_end         the load progress at which the run is expected to end (1: the full path)
    post_budget   after every post_budget post-peak frames both post-peak intervals double,
                  so a long fragmentation does not run away (default n_target // 2)

    ``due(load_progress, broken_bonds, stress, peak_stress)`` is True for the first call,
    at the switch to the post-peak phase, when an interval has passed, and for
    ``final=True`` (unless a frame was just taken at the same state). ``peak_stress`` is
    accepted but not trusted: a caller's running peak usually includes the start-up
    transient, so the drop is measured from the schedule's own settled peak. Call it at
    every history sample; ``n_frames`` counts the True answers. Taking a frame
    whenever it says so gives ~pre_fraction x n_target frames up to the peak and a dense,
    crack-driven series after it: a run to failure typically makes 150-450 frames
    (5-15 s at 30 fps), provided it is asked often enough: a brittle failure takes a
    tiny part of the load path, so once ``post`` is True the caller should call ``due``
    (and step) several times more often than before, e.g. every ``1/refine`` of its usual
    interval (``sample_factor`` says by how much).
    """

    def __init__(self, n_target=240, pre_fraction=0.5, refine=12.0, drop=0.2, confirm=3,
                 settle=0.05, bond_step=2, bond_growth=0.02, stress_step=0.02, p_end=1.0,
                 post_budget=None):
        if int(n_target) < 2:
            raise InputError("n_target", f"must be >= 2 (got {n_target})")
        if not (0 < pre_fraction <= 1):
            raise InputError("pre_fraction", f"must be in (0, 1] (got {pre_fraction})")
        if not refine >= 1:
            raise InputError("refine", f"must be >= 1 (got {refine})")
        if not p_end > 0:
            raise InputError("p_end", f"must be > 0 (got {p_end})")
        self.n_target = int(n_target)
        self.dp_coarse = float(p_end) / (pre_fraction * self.n_target)
        self.dp_fine = self.dp_coarse / float(refine)
        self.drop = float(drop)
        self.confirm = max(1, int(confirm))
        self.settle = float(settle) * float(p_end)
        self.bond_step = max(1, int(bond_step))
        self.bond_growth = float(bond_growth)
        self.stress_step = float(stress_step)
        self.post_budget = int(post_budget) if post_budget else max(1, self.n_target // 2)
        self.n_frames = 0
        self.post = False
        self.post_frames = 0
        self._scale = 1.0
        self._last = None  # (progress, broken, stress) at the last frame
        self._peak = -math.inf
        self._below = 0

    @property
    def phase(self) -> str:
        return "post-peak" if self.post else "pre-peak"

    @property
    def sample_factor(self) -> int:
        """How many times more often than before the peak ``due`` should be asked now."""
        return max(1, int(round(self.dp_coarse / (self.dp_fine * self._scale)))) \
            if self.post else 1

    def _dropped(self, p, stress) -> bool:
        if stress is None or not math.isfinite(stress) or p < self.settle:
            return False
        self._peak = max(self._peak, float(stress))
        if self._peak > 0 and float(stress) < (1.0 - self.drop) * self._peak:
            self._below += 1
        else:
            self._below = 0
        return self._below >= self.confirm

    def due(self, load_progress, broken_bonds=0, stress=None, peak_stress=None,
            final=False) -> bool:
        p = float(load_progress)
        b = int(broken_bonds)
        st = float(stress) if stress is not None and math.isfinite(stress) else None
        switched = False
        dropped = self._dropped(p, st)
        if not self.post and (b > 0 or dropped):
            self.post = switched = True
        if self._last is None:
            return self._take(p, b, st)
        lp, lb, ls = self._last
        if final:
            return (p, b) != (lp, lb) and self._take(p, b, st)
        if switched:
            return self._take(p, b, st)
        if not self.post:
            return p - lp >= self.dp_coarse * (1 - 1e-9) and self._take(p, b, st)
        k = self._scale
        if p - lp >= self.dp_fine * k * (1 - 1e-9) \
                or b - lb >= max(self.bond_step, self.bond_growth * lb) * k \
                or (st is not None and ls is not None and self._peak > 0
                    and abs(st - ls) >= self.stress_step * k * self._peak):
            return self._take(p, b, st)
        return False

    def _take(self, p, b, st):
        self._last = (p, b, st)
        self.n_frames += 1
        if self.post:
            self.post_frames += 1
            if self.post_frames % self.post_budget == 0:
                self._scale *= 2.0
        return True
