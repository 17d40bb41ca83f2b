"""The picture of a run: movie frames, ``final.png``, ``run.render()``, Jupyter display.

One frame, filled edge to edge::

    +-------------------------------------------------------------------+
    | Title (once)                                 the changed parameters |
    +--------------------+--------------------+-------------------------+
    |      damage        | max principal      |  response curve: stress |
    |  +------+ |bar     |  +------+ |bar     |  vs strain (load vs     |
    |  | the  | |        |  | same | |        |  deflection), the run's |
    |  | spe- | |        |  | state| |        |  history so far, the    |
    |  |cimen | |        |  |      | |        |  current point in red   |
    |  +------+ |        |  +------+ |        |  t, strain, stress, ... |
    +--------------------+--------------------+-------------------------+

The two specimen panels (``fields``, default damage, or plastic strain without fracture,
and max principal stress: its map centred on zero, blue compression and red tension, its
range leaving out the 2 % most extreme cells at each end, the crack tips) are rasterised by
:class:`ti_swdvib.render.Renderer` at the size that frames the specimen tightly; a wide
specimen (a beam) stacks them instead of setting them side by side, whichever draws the
specimen larger. The curve panel is matplotlib's Agg canvas, drawn once per change of the
axis limits and blitted per frame (the limits of a movie only grow, in steps of "nice"
numbers, so it does not jitter). Without a history (a bare Simulation) the frame holds the
two specimen panels only.

    sf = SceneFrames(sim, 1280, 720, title="Rock tension with a pre-crack")
    img = sf.frame(rows=run._rows)       # (720, 1280, 3) uint8
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InputError
from .render import FIELDS, Renderer, _text

__all__ = ["SceneFrames", "nice_ceil", "state_lines", "panel_fields", "scene_title",
           "changed_params", "png_bytes"]

#: display unit and factor of an SI unit in the state lines
_DISPLAY = {"m": ("mm", 1e3), "Pa": ("MPa", 1e-6), "N": ("kN", 1e-3), "J": ("J", 1.0),
            "s": ("ms", 1e3)}


def nice_ceil(v: float) -> float:
    """The smallest of 1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k at or above v > 0."""
    if not v > 0 or not math.isfinite(v):
        return 1.0
    e = math.floor(math.log10(v))
    for m in (1, 1.2, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        if m * 10.0 ** e >= v * (1 - 1e-12):
            return float(f"{m}e{e}")  # exactly the decimal, no 3.0000000000000003e-4
    return float(f"1e{e + 1}")


def _fmt(v, unit=None) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v)).lower()
    if isinstance(v, (int, np.integer)):
        return f"{int(v)}"
    if isinstance(v, (float, np.floating)):
        if unit in _DISPLAY:
            u, f = _DISPLAY[unit]
            if unit == "Pa" and abs(v) >= 1e9:
                u, f = "GPa", 1e-9
            return f"{v * f:.4g} {u}"
        suffix = {"deg": " deg", None: "", "-": ""}.get(unit, f" {unit}")
        return f"{v:.4g}{suffix}"
    return str(v)


def state_lines(row: dict, peak: dict | None = None, units: dict | None = None,
                peak_column="stress", skip=()) -> list[str]:
    """Text lines of a history row: time, strain and stress (or deflection and load),
    the peak, broken bonds, then the scene's extra columns in display units."""
    units = units or {}
    lines = []
    if row.get("time") is not None:
        lines.append(f"t = {row['time'] * 1e3:.4g} ms")
    pairs = [("deflection", "m"), ("load", "N")] if "load" in row and "deflection" in row \
        else [("strain", "-"), ("stress", "Pa")]
    for name, unit in pairs:
        if name in row:
            lines.append(f"{name} = {_fmt(float(row[name]), unit)}")
    if peak:
        name = peak_column if peak_column in peak else "stress"
        xname = "deflection" if name == "load" and "deflection" in peak else "strain"
        if name in peak:
            lines.append(f"peak {name} = {_fmt(float(peak[name]), units.get(name, 'Pa'))} "
                         f"at {'strain ' if xname == 'strain' else ''}"
                         f"{_fmt(float(peak.get(xname, math.nan)), units.get(xname))}")
    if "broken_bonds" in row and "broken_bonds" not in skip:
        lines.append(f"broken bonds = {int(row['broken_bonds'])}")
    base = {"step", "time", "load_progress", "strain", "stress", "kinetic", "stored", "plastic",
            "fracture", "damping", "external", "balance_error", "broken_bonds", "load",
            "deflection", *skip}
    for name, unit in units.items():
        if name not in base and name in row:
            lines.append(f"{name.replace('_', ' ')} = {_fmt(float(row[name]), unit)}")
    return lines


def panel_fields(sim, field=None) -> tuple:
    """The two specimen panels' fields: ``field`` (None: damage with fracture, else the
    plastic strain, else |u|) next to max principal stress."""
    eff = sim.effects
    auto = "damage" if eff.fracture else "plastic" if eff.plasticity else "displacement"
    first = auto if field in (None, "stress") else field
    if first not in FIELDS:
        raise InputError("field", f"unknown field {first!r}; allowed: {', '.join(FIELDS)}")
    return (first, "stress")


def scene_title(scene) -> str:
    """The scene's description, capitalised (its name if it has none)."""
    d = (getattr(scene, "description", "") or "").strip()
    return d[:1].upper() + d[1:] if d else str(scene.name)


def changed_params(scene, limit=6) -> str:
    """"name = value, ..." of the parameters that differ from the scene file's defaults
    (empty if the scene's module is not known)."""
    import sys
    mod = sys.modules.get(f"_ti_swdvib_scene_{scene.name}")
    table = getattr(mod, "PARAMS", None)
    if not table:
        return ""
    out = []
    for name, v in (scene.params or {}).items():
        row = table.get(name)
        if row is None:
            continue
        default, unit = row[0], row[1]
        same = v == default or (isinstance(v, float) and isinstance(default, (int, float))
                                and not isinstance(default, bool)
                                and math.isclose(v, default, rel_tol=1e-12))
        if same:
            continue
        if isinstance(v, str) and ("/" in v or "." in v):
            from pathlib import Path
            v = Path(v).name
        out.append(f"{name} = {_fmt(v, unit)}")
    if len(out) > limit:
        out = out[:limit] + ["..."]
    return ", ".join(out)


def png_bytes(img: np.ndarray) -> bytes:
    """An (H, W, 3) uint8 image as PNG bytes (Jupyter's ``_repr_png_``)."""
    import io
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG")
    return buf.getvalue()


# ---------------------------------------------------------------------- the curve panel
class _CurvePanel:
    """A w x h px image of the response curve with the current point, blitted."""

    #: state lines the panel leaves room for below the axes
    text_rows = 6

    def __init__(self, w, h, text_height, xlabel="strain [-]", ylabel="stress [MPa]"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        self.w, self.h = int(w), int(h)
        dpi = 100.0
        fs = 0.0185 * text_height * 72.0 / dpi  # points
        self.fig = fig = Figure(figsize=(self.w / dpi, self.h / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(fig)
        px = fs / 72.0 * dpi  # the font size in pixels
        left, right = 5.2 * px / self.w, 1.6 * px / self.w
        top = 1.2 * px / self.h
        aw = 1.0 - left - right
        ah = min(1.0 - top - 3.4 * px / self.h - self.text_rows * 1.5 * px / self.h,
                 1.4 * aw * self.w / self.h)
        bottom = 1.0 - top - ah
        self.ax = ax = fig.add_axes([left, bottom, aw, ah])
        #: where the state lines go: (first baseline row, left column, line step) [px]
        self.text_at = (int(round((1.0 - bottom) * self.h + 4.6 * px)), int(round(0.6 * px)),
                        int(round(1.75 * px)))
        ax.set_xlabel(xlabel, fontsize=fs)
        ax.set_ylabel(ylabel, fontsize=fs)
        ax.tick_params(labelsize=fs * 0.9)
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.xaxis.get_offset_text().set_fontsize(fs * 0.9)
        ax.axhline(0.0, color="0.6", lw=0.8)
        self.line, = ax.plot([], [], "-", color="tab:blue", lw=1.6, animated=True)
        self.peak, = ax.plot([], [], "o", mfc="none", mec="tab:red", mew=1.4, ms=8,
                             animated=True)
        self.dot, = ax.plot([], [], "o", color="tab:red", ms=7, zorder=5, animated=True)
        self.limits = None
        self.empty = (True, True)
        self.bg = None

    def _set_limits(self, lim):
        self.ax.set_xlim(lim[0], lim[1])
        self.ax.set_ylim(lim[2], lim[3])
        self.canvas.draw()
        self.bg = self.canvas.copy_from_bbox(self.fig.bbox)
        self.limits = lim

    @staticmethod
    def _wanted(x, y, grow):
        ok = np.isfinite(x) & np.isfinite(y)
        x, y = (x[ok], y[ok]) if ok.any() else (np.zeros(1), np.zeros(1))
        head = 1.25 if grow else 1.06
        xhi = nice_ceil(head * max(float(x.max()), 0.0)) if x.max() > 0 else 1.0
        xlo = -nice_ceil(head * -float(x.min())) if x.min() < -1e-3 * xhi else 0.0
        yhi = nice_ceil(head * float(y.max())) if y.max() > 0 else 1.0
        ylo = -nice_ceil(head * -float(y.min())) if y.min() < -1e-3 * yhi else 0.0
        if not grow:  # a picture: fit the data, a little air around it
            xhi = head * float(x.max()) if x.max() > 0 else 1.0
            yhi = head * float(y.max()) if y.max() > 0 else 1.0
            xlo = head * float(x.min()) if x.min() < 0 else 0.0
            ylo = head * float(y.min()) if y.min() < 0 else 0.0
        # an axis without data yet (all zeros) has a placeholder range, replaced later
        empty = (not np.any(x != 0), not np.any(y != 0))
        return (xlo, xhi, ylo, yhi), empty

    def image(self, x, y, ipeak=None, grow=True, out=None) -> np.ndarray:
        """The panel (h, w, 3) uint8, written into ``out`` if given."""
        want, empty = self._wanted(x, y, grow)
        lim = self.limits
        if lim is None or not grow:
            new = want
        else:  # only ever widen, but replace a placeholder
            ex, ey = self.empty
            new = (want[0] if ex else min(lim[0], want[0]), want[1] if ex else max(lim[1], want[1]),
                   want[2] if ey else min(lim[2], want[2]), want[3] if ey else max(lim[3], want[3]))
        self.empty = empty
        if new != lim:
            self._set_limits(new)
        self.canvas.restore_region(self.bg)
        self.line.set_data(x, y)
        self.ax.draw_artist(self.line)
        if ipeak is not None:
            self.peak.set_data([x[ipeak]], [y[ipeak]])
            self.ax.draw_artist(self.peak)
        if len(x):
            self.dot.set_data([x[-1]], [y[-1]])
            self.ax.draw_artist(self.dot)
        buf = np.asarray(self.canvas.buffer_rgba())
        if out is None:
            out = np.full((self.h, self.w, 3), 255, np.uint8)
        hh, ww = min(self.h, buf.shape[0]), min(self.w, buf.shape[1])
        out[:hh, :ww] = buf[:hh, :ww, :3]
        return out


# ---------------------------------------------------------------------- the frame
class SceneFrames:
    """Frames (H, W, 3) uint8 of a simulation laid out as in the module docstring.

    sim         the Simulation
    width, height  frame size [px], both even
    title       written once, top left; ``subtitle`` top right (e.g. changed parameters)
    fields      the two specimen panels' fields (see ti_swdvib.render.FIELDS)
    curve       draw the response-curve panel (needs rows at ``frame``)
    magnify     displacement magnification of the drawn shape
    autorange   "running" (a movie: colour ranges and axis limits only widen) or "frame"
    peak_column  the history column whose maximum is marked (the scene's ``peak``)
    units       history column -> SI unit, for the state lines
    renderer_kw  further Renderer options (edges, cmap, crack_at, ...)
    """

    def __init__(self, sim, width=1280, height=720, title=None, subtitle=None,
                 fields=("damage", "stress"), curve=True, magnify=10.0, autorange="running",
                 peak_column="stress", units=None, **renderer_kw):
        width, height = int(width), int(height)
        if width < 64 or height < 48 or width % 2 or height % 2:
            raise InputError("size", f"width and height must be even, at least 64 x 48 px "
                             f"(got {width} x {height})")
        fields = tuple(fields)
        for f in fields:
            if f not in FIELDS:
                raise InputError("field", f"unknown field {f!r}; allowed: {', '.join(FIELDS)}")
        self.sim = sim
        self.width, self.height = width, height
        self.title, self.subtitle = title, subtitle
        self.fields = fields
        self.curve = bool(curve)
        self.grow = autorange == "running"
        self.peak_column = peak_column
        self.units = dict(units or {})
        P = sim.points
        #: a 3D specimen is drawn by render3d (an oblique view of the crack surface and a
        #: section), its panels shaped by the width (x) and the height (the last axis)
        self.three_d = P.shape[1] == 3
        up = P.shape[1] - 1
        x0, x1 = float(P[:, 0].min()), float(P[:, 0].max())
        y0, y1 = float(P[:, up].min()), float(P[:, up].max())
        pad = 0.02 * max(x1 - x0, y1 - y0)
        self.extent = (x0 - pad, x1 + pad, y0 - pad, y1 + pad)
        self._layout()
        if self.three_d:
            from .render3d import Renderer3D
            self.renderers = [
                Renderer3D(sim, self.pw, self.ph, field=f, magnify=magnify, autorange=autorange,
                           caption_band=False, bar_title=False, margin=self.m,
                           center=0.0 if f == "stress" else "auto",
                           clip=2.0 if f == "stress" else 0.5)
                for f in fields]
        else:
            self.renderers = [
                Renderer(sim, self.pw, self.ph, field=f, magnify=magnify, autorange=autorange,
                         extent=self.extent, caption_band=False, bar_title=False, margin=self.m,
                         text_height=height, **{"center": 0.0 if f == "stress" else None,
                                                "clip": 2.0 if f == "stress" else 0.5,
                                                **renderer_kw})
                for f in fields]
        self._curve = None

    @property
    def curve_axes(self):
        """The matplotlib axes of the stress-strain panel (None before the first frame or
        without a curve): data coordinates -> pixels of the panel."""
        return None if self._curve is None else self._curve.ax

    # -- layout --------------------------------------------------------------------------
    def _layout(self):
        W, H = self.width, self.height
        self.tb = int(round(0.064 * H))          # title band
        self.pt = int(round(0.042 * H))          # panel title row
        self.m = max(2, int(round(0.012 * H)))   # margin around each specimen
        n = len(self.fields)
        ew, eh = self.extent[1] - self.extent[0], self.extent[3] - self.extent[2]
        cmin = int(round(0.3 * W)) if self.curve else 0
        band = 90  # the Renderer's colour-bar band on panels narrower than 750 px

        def bar(pw):
            return int(round(max(90, 0.12 * pw)))

        best = None
        for arrangement in ("row", "column"):
            if arrangement == "row":
                hs = H - self.tb - self.pt - 2 * self.m
                ws = (W - cmin) / n - band - 2 * self.m
            else:
                hs = (H - self.tb) / n - self.pt - 2 * self.m
                ws = W - cmin - 2 * self.m
                ws -= bar(ws)
            s = min(hs / eh, ws / ew)
            if s > 0 and (best is None or s > best[1] * 1.0001):
                best = (arrangement, s)
        if best is None:
            raise InputError("size", f"a {W} x {H} px frame is too small for the layout")
        self.arrangement, s = best
        even = lambda v: int(2 * math.ceil(v / 2.0))  # noqa: E731
        for _ in range(200):  # sizes round up to even pixels: shrink until they fit
            sw, sh = ew * s, eh * s
            ph = max(even(sh + 2 * self.m), 16)
            pw = even(sw + 2 * self.m + band)
            pw = max(even(sw + 2 * self.m + bar(pw)), 16)
            if self.arrangement == "row":
                fits = n * pw <= W - cmin and ph <= H - self.tb - self.pt
            else:
                fits = pw <= W - cmin and n * (ph + self.pt) <= H - self.tb
            if fits:
                break
            s *= 0.995
        self.pw, self.ph = pw, ph
        if self.arrangement == "row":
            used = n * self.pw
            cw = W - used if self.curve else 0
            x0 = 0 if self.curve else (W - used) // 2
            gap_y = max(0, (H - self.tb - self.pt - self.ph) // 2)
            self.panels = [(x0 + i * self.pw, self.tb + self.pt + gap_y) for i in range(n)]
        else:
            cw = W - self.pw if self.curve else 0
            x0 = 0 if self.curve else (W - self.pw) // 2
            cell = (H - self.tb) // n
            gap_y = max(0, (cell - self.pt - self.ph) // 2)
            self.panels = [(x0, self.tb + i * cell + gap_y + self.pt) for i in range(n)]
        self.curve_box = (W - cw, self.tb, cw, H - self.tb) if self.curve else None

    # -- a frame -------------------------------------------------------------------------
    def frame(self, rows=None, row=None, caption=None) -> np.ndarray:
        """The frame of the current state. ``rows``: the history so far (a list of row
        dicts, or a dict of columns); ``row``: the current state if it is not the last row;
        ``caption``: a line for the title band's right side when there is no curve."""
        W, H = self.width, self.height
        img = np.full((H, W, 3), 255, np.uint8)
        T = _text()
        fpx = max(9, int(round(0.032 * H)))
        tpx = max(8, int(round(0.025 * H)))
        if self.title:
            T.draw(img, str(self.title), max(4, int(0.012 * W)), int(round(self.tb * 0.7)), fpx)
        right = self.subtitle if self.subtitle else (caption if not self.curve else None)
        if right:
            T.draw(img, str(right), W - max(4, int(0.012 * W)), int(round(self.tb * 0.7)),
                   tpx, color=(90, 90, 90), anchor="right")
        rs = self.renderers
        if self.three_d:
            for (px, py), r in zip(self.panels, rs):
                img[py:py + self.ph, px:px + self.pw] = r.frame()
        else:
            shared = all(r._r is rs[0]._r and r._map == rs[0]._map
                         and r.magnify == rs[0].magnify and r._viewport == rs[0]._viewport
                         for r in rs)
            try:
                for i, ((px, py), r) in enumerate(zip(self.panels, rs)):
                    img[py:py + self.ph, px:px + self.pw] = r.frame(
                        rasterize=i == 0 or not shared, clear=i == len(rs) - 1 or not shared)
            except BaseException:
                rs[0]._r.clear()  # no cell ids left for the next frame
                raise
        for (px, py), r in zip(self.panels, rs):
            title, unit, _, _ = FIELDS[r.field]
            label = title if unit == "-" else f"{title} [{unit}]"
            cx = px + (self.pw - getattr(r, "bar_band", 0)) // 2
            T.draw(img, label, cx, py - int(round(0.3 * self.pt)), tpx, anchor="center")
        if self.curve:
            img = self._draw_curve(img, rows, row)
        return img

    def _columns(self, rows, row):
        names = ("strain", "stress", "load", "deflection")
        if rows is None:
            rows = []
        if isinstance(rows, dict):
            cols = {k: np.asarray(v, float) for k, v in rows.items() if k in names}
            last = {k: float(v[-1]) for k, v in rows.items() if len(v)}
        else:
            keys = [k for k in names if rows and k in rows[0]]
            cols = {k: np.array([r.get(k, np.nan) for r in rows], float) for k in keys}
            last = dict(rows[-1]) if rows else {}
        if row is not None:
            cols = {k: np.append(v, row.get(k, np.nan)) for k, v in cols.items()}
            last = dict(row)
        return cols, last

    def _draw_curve(self, img, rows, row):
        from .plots import response_columns
        cols, last = self._columns(rows, row)
        x0, y0, cw, ch = self.curve_box
        try:
            x, y, xl, yl, name = response_columns(cols)
        except KeyError:
            return img
        if self._curve is None:
            self._curve = _CurvePanel(cw, ch, self.height, xl, yl)
        ok = np.isfinite(y)
        ipeak = int(np.argmax(np.where(ok, y, -np.inf))) if ok.any() else None
        peak = None
        if ipeak is not None:
            peak = {name: y[ipeak] / (1e-3 if name == "load" else 1e-6)}
            peak["deflection" if name == "load" else "strain"] = \
                x[ipeak] / (1e3 if name == "load" else 1.0)
        units = dict(self.units)
        units.setdefault("stress", "Pa")
        lines = state_lines(last, peak, units, peak_column=name,
                            skip=() if self.sim.effects.fracture else ("broken_bonds",))
        c = self._curve
        c.image(x, y, ipeak, grow=self.grow, out=img[y0:y0 + ch, x0:x0 + cw])
        row0, col0, step = c.text_at
        T = _text()
        px = max(8, int(round(0.021 * self.height)))
        for i, s in enumerate(lines[:c.text_rows + 2]):
            T.draw(img, s, x0 + col0, y0 + row0 + i * step, px)
        return img
