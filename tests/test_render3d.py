"""The tetrahedral renderer (ti_swdvib.render3d) on a stand-in simulation: a structured
tetrahedron mesh of a box, damage set by hand."""
from itertools import permutations

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from ti_swdvib.errors import InputError
from ti_swdvib.render3d import Renderer3D, render3d_frame, tet_faces

SIZE = (1.0, 1.0, 2.0)
N = (8, 8, 16)
H_CELL = SIZE[0] / N[0]
CENTER = np.array([0.5, 0.5, 1.0])
DIP = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0)  # the flaw plane's normal: 45 deg in x-z
RED_BLUE = [(255, 0, 0), (0, 0, 255)]


def kuhn_box(n=N, size=SIZE):
    """Points (n, 3) and positively oriented tetrahedra (m, 4): each cube of a structured
    grid split into the 6 tetrahedra along its main diagonal (a conforming mesh)."""
    nx, ny, nz = n
    g = np.stack(np.meshgrid(*(np.arange(k + 1) for k in n), indexing="ij"), -1).reshape(-1, 3)
    pts = g * (np.asarray(size) / n)
    cube = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), -1).reshape(-1, 3)

    def nid(q):
        return (q[:, 0] * (ny + 1) + q[:, 1]) * (nz + 1) + q[:, 2]

    cells = []
    for perm in permutations(range(3)):
        corner = [cube.copy()]
        for ax in perm:
            corner.append(corner[-1].copy())
            corner[-1][:, ax] += 1
        cells.append(np.stack([nid(q) for q in corner], 1))
    cells = np.concatenate(cells)
    p = pts[cells]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    neg = vol < 0
    cells[neg, 2], cells[neg, 3] = cells[neg, 3].copy(), cells[neg, 2].copy()
    return pts, cells


class StandIn:
    """What Renderer3D reads of a Simulation."""

    def __init__(self):
        self.points, self.cells = kuhn_box()
        self.displacements = np.zeros_like(self.points)
        self.dmg = np.zeros(len(self.cells))
        self.centroids = self.points[self.cells].mean(1)

    def damage(self):
        return self.dmg.copy()

    @property
    def n_cells(self):
        return len(self.cells)

    @property
    def n_nodes(self):
        return len(self.points)

    def flaw(self, normal=DIP, point=CENTER, half=0.5 * H_CELL, value=1.0):
        """Damage ``value`` in the cells whose centroid lies within ``half`` of the plane."""
        layer = np.abs((self.centroids - point) @ normal) < half
        self.dmg[layer] = value
        return layer


@pytest.fixture
def sim():
    return StandIn()


def _plane_box_polygon(normal, point):
    """Corners of the plane (through point, normal) cut with the box [0, SIZE]."""
    lo, hi = np.zeros(3), np.asarray(SIZE)
    corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
    pts = []
    for i in range(8):
        for k in range(3):
            j = i | (1 << k)
            if j == i:
                continue
            da, db = (corners[i] - point) @ normal, (corners[j] - point) @ normal
            if (da >= 0) != (db >= 0):
                pts.append(corners[i] + da / (da - db) * (corners[j] - corners[i]))
    return np.array(pts)


def _convex(rows, cols):
    c = np.stack([cols, rows], 1)
    m = c.mean(0)
    return c[np.argsort(np.arctan2(c[:, 1] - m[1], c[:, 0] - m[0]))]


def _mask_in(r, name):
    x0, x1, y0, y1 = r.panels[name]
    m = np.zeros((r.height, r.width), bool)
    m[max(y0 - 2, 0):y1 + 2, max(x0 - 2, 0):x1 + 2] = True
    return m


def test_frame_shape_and_crack_where_the_plane_projects(sim):
    sim.flaw()
    r = Renderer3D(sim, 1280, 720)
    img = r.frame(caption="a 45 deg flaw")
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    vis = r.visible_cells()
    crack = (vis >= 0) & _mask_in(r, "view")
    assert np.all(sim.dmg[vis[crack]] >= 0.5)
    # crack pixels have the colour of damage 1 (YlOrRd's dark red, shaded): red, no green
    px = img[crack].astype(int)
    reddish = (px[:, 0] > 40) & (px[:, 1] < 0.25 * px[:, 0])
    assert reddish.mean() > 0.95
    # ... and lie where the flaw plane projects, covering most of it
    rows, cols = r.pixel_of(_plane_box_polygon(DIP, CENTER))
    poly = MplPath(_convex(rows, cols))
    yy, xx = np.nonzero(crack)
    q, grow = np.stack([xx + 0.5, yy + 0.5], 1), 1.5 * H_CELL * r._scale
    # (the sign of matplotlib's radius depends on the path's orientation: take both)
    inside = poly.contains_points(q, radius=grow) | poly.contains_points(q, radius=-grow)
    assert inside.mean() > 0.97
    area = 0.5 * abs(np.sum(poly.vertices[:, 0] * np.roll(poly.vertices[:, 1], 1)
                            - np.roll(poly.vertices[:, 0], 1) * poly.vertices[:, 1]))
    assert 0.8 * area < crack.sum() < 1.6 * area
    cen = poly.vertices.mean(0)
    assert abs(xx.mean() - cen[0]) < 0.05 * r.width and abs(yy.mean() - cen[1]) < 0.05 * r.height


def test_no_damage_no_crack_pixels(sim):
    r = Renderer3D(sim, 640, 360)
    img = r.frame()
    view = _mask_in(r, "view")
    assert not np.any((r.visible_cells() >= 0) & view)
    px = img[view].astype(int)
    assert not np.any((px[:, 0] > 60) & (px[:, 1] < 0.5 * px[:, 0]))
    # the outline is there: a faint shell, darker lines at the box's edges
    assert np.any(np.all(px < 200, axis=1)) and np.mean(np.any(px < 250, axis=1)) > 0.2
    sim.dmg[:] = 0.49  # below crack_at: still no crack surface
    r.frame()
    assert not np.any((r.visible_cells() >= 0) & view)


@pytest.mark.parametrize("azimuth, near_x", [(-35.0, 0.25), (145.0, 0.75)])
def test_depth_test_nearer_layer_wins(sim, azimuth, near_x):
    """Two damaged layers x = 0.25 and x = 0.75 (red 0 and blue 1): seen from -x the first
    covers the second where they overlap, seen from +x the second (so it is depth, not the
    cell numbering)."""
    r = Renderer3D(sim, 640, 360, field="stress", view=(azimuth, 20.0), cmap=RED_BLUE,
                   vmin=0.0, vmax=1.0, section=False)
    ex = np.array([1.0, 0.0, 0.0])
    masks, layers = [], []
    for x in (0.25, 0.75):
        sim.dmg[:] = 0.0
        layers.append(sim.flaw(ex, (x, 0.5, 1.0)))
        r.values = np.where(sim.centroids[:, 0] < 0.5, 0.0, 1.0)
        r.frame()
        masks.append(r.visible_cells() >= 0)
    sim.dmg[:] = 0.0
    for layer in layers:
        sim.dmg[layer] = 1.0
    img = r.frame()
    vis = r.visible_cells()
    both = masks[0] & masks[1]
    assert both.sum() > 2000
    near = layers[0] if near_x < 0.5 else layers[1]
    assert near[vis[both]].mean() > 0.99
    px = img[both].astype(int)
    red = px[:, 0] > px[:, 2]
    assert red.mean() > 0.95 if near_x < 0.5 else red.mean() < 0.05


def test_same_input_same_bytes(sim):
    sim.flaw()
    rng = np.random.default_rng(1)
    sim.displacements = rng.normal(0.0, 2e-3, sim.points.shape)
    kw = dict(magnify=5.0, field="displacement")
    a = Renderer3D(sim, 640, 360, **kw)
    one, two = a.frame("x"), a.frame("x")
    three = Renderer3D(sim, 640, 360, **kw).frame("x")
    assert one.tobytes() == two.tobytes() == three.tobytes()


def test_section_shows_the_layer_as_a_band(sim):
    sim.flaw()
    r = Renderer3D(sim, 640, 360)
    img = r.frame()
    sec = _mask_in(r, "section")
    black = sec & np.all(img < 30, axis=2)
    yy, xx = np.nonzero(black)
    assert len(yy) > 300
    # the flaw plane z - x = 0.5 in the section y = 0.5: from (0, 0.5) to (1, 1.5)
    rows, cols = r.section_pixel_of(np.array([[0.0, 0.5, 0.5], [1.0, 0.5, 1.5]]))
    a, b = np.array([cols[0], rows[0]]), np.array([cols[1], rows[1]])
    d = (b - a) / np.linalg.norm(b - a)
    q = np.stack([xx + 0.5, yy + 0.5], 1) - a
    off = np.abs(q[:, 0] * d[1] - q[:, 1] * d[0])
    along = q @ d / np.linalg.norm(b - a)
    assert np.mean(off < 1.2 * H_CELL * r._scale) > 0.97
    assert along.min() < 0.1 and along.max() > 0.9
    # every pixel of the section panel's interior shows a cut cell
    x0, x1, y0, y1 = r.panels["section"]
    assert np.all(r.visible_cells()[y0 + 2:y1 - 2, x0 + 2:x1 - 2] >= 0)
    # crack_color=None: the band in the field's colours (damage 1: dark red)
    img2 = Renderer3D(sim, 640, 360, crack_color=None).frame()
    assert np.all(img2[black][:, 0] > 100) and np.all(img2[black][:, 1] < 40)


def test_displacements_are_magnified(sim):
    layer = sim.flaw()
    r = Renderer3D(sim, 640, 360, magnify=10.0, section=False)
    r.frame()
    y0 = np.nonzero(r.visible_cells() >= 0)[0].mean()
    sim.displacements[:, 2] = 0.01  # 1 cm up, 10 cm drawn
    r.frame()
    vis = r.visible_cells()
    assert np.all(layer[vis[vis >= 0]])
    rows, _ = r.pixel_of(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]]))
    assert np.nonzero(vis >= 0)[0].mean() == pytest.approx(y0 + rows[1] - rows[0], abs=1.5)


def test_render3d_frame_png_and_options(sim, tmp_path):
    import imageio.v2 as imageio
    sim.flaw()
    vals = sim.centroids[:, 2] * 1e6  # a stress-like field [Pa]
    path = tmp_path / "crack3d.png"
    img = render3d_frame(sim, path, width=320, height=240, field="stress", values=vals,
                         view=(30.0, 40.0), section=(CENTER, (1.0, 0.0, 0.0)), caption="s")
    assert np.array_equal(imageio.imread(path), img)
    r = Renderer3D(sim, 320, 240, field="stress", values=vals, autorange="frame")
    assert np.array_equal(r.cell_values(), vals)
    assert r.colorbar_box is not None
    for bad in (dict(field="plastic"), dict(width=321), dict(view=(0.0, 100.0)),
                dict(section=((0.0, 0.0, 5.0), (0.0, 0.0, 1.0))), dict(up="w")):
        kw = dict(width=320, height=240)
        kw.update(bad)
        with pytest.raises(InputError):
            Renderer3D(sim, **kw)
    with pytest.raises(InputError):
        Renderer3D(sim, 320, 240, values=vals[:-1]).frame()


def test_tet_faces_of_the_box(sim):
    tri, own, apex = tet_faces(sim.cells)
    m = len(sim.cells)
    nx, ny, nz = N
    boundary = 2 * 2 * (nx * ny + ny * nz + nx * nz)  # two triangles per boundary square
    assert (own[:, 1] < 0).sum() == boundary
    assert 2 * len(tri) - boundary == 4 * m  # every inner face is shared by two cells
    assert np.all(np.any(sim.cells[own[:, 0]] == apex[:, None], axis=1))


@pytest.mark.parametrize("size", [(430, 650), (640, 360), (1280, 720)])
def test_panel_labels_stay_in_their_panels(sim, size, monkeypatch):
    """The view's label ("crack surface: N cells") and the section's ("section y = ...")
    are drawn each within its own panel's columns: in a movie frame's field panel (about
    430 x 650) the long view label used to run into the section label. Where the long one
    does not fit, a short one is drawn."""
    import ti_swdvib.render3d as r3
    real = r3._text()
    drawn = []

    class Recorder:
        def mask(self, text, px):
            return real.mask(text, px)

        def draw(self, img, text, x, baseline, px, **kw):
            drawn.append((text, x, baseline, real.mask(text, px)[0].shape[1]))
            return real.draw(img, text, x, baseline, px, **kw)

    monkeypatch.setattr(r3, "_text", lambda: Recorder())
    sim.dmg[:] = 1.0  # every cell cracked: a four-digit count, as on a real specimen
    r = Renderer3D(sim, *size)
    r.frame()
    labels = [d for d in drawn if d[2] == r._label_row]
    assert len(labels) == 2, drawn
    (view, xv, _, wv), (sec, xs, _, ws) = labels
    assert "cracked" in view or "crack surface" in view
    assert "y = " in sec and ("section" in sec or "cut" in sec)
    s0, s1 = r.panels["section"][:2]
    assert xv == r.panels["view"][0] and xs == s0
    assert xv + wv < s0  # the view's label ends before the section's begins
    assert xs + ws <= max(s1, s0 + 1) + 1
