"""Tests for ti_swdvib.geometry (gmsh specimens); each mesh is coarse and takes well under 1 s."""

import math
import threading

import numpy as np
import pytest

from ti_swdvib import geometry as geo
from ti_swdvib.errors import InputError
from ti_swdvib.mesh import Mesh

W, H, L_CRACK, W_CRACK, H_FAR = 0.05, 0.1, 0.015, 5e-4, 4e-3


def mean_edge(mesh: Mesh, mask: np.ndarray) -> float:
    return float(mesh.edge_lengths()[mask].mean())


def centroid_distance(mesh: Mesh, point) -> np.ndarray:
    return np.linalg.norm(mesh.centroids() - np.asarray(point), axis=1)


def assert_compact(mesh: Mesh):
    """Helper gmsh points/curves must not leave unused nodes behind."""
    np.testing.assert_array_equal(np.unique(mesh.cells), np.arange(mesh.n_nodes))


def test_rectangle_area_and_bbox():
    m = geo.rectangle(0.03, 0.02, 2e-3, origin=(0.1, -0.05))
    assert isinstance(m, Mesh)
    assert m.areas().sum() == pytest.approx(0.03 * 0.02, rel=1e-12)
    lo, hi = m.bbox()
    np.testing.assert_allclose(lo, [0.1, -0.05], atol=1e-15)
    np.testing.assert_allclose(hi, [0.13, -0.03], atol=1e-15)
    assert np.all(m.areas() > 0)
    # uniform size: edges near h, good shapes
    assert 0.5 * 2e-3 < m.edge_lengths().mean() < 1.5 * 2e-3
    assert m.quality()["min_angle_deg"] > 25.0
    assert m.tips.shape == (0, 2)
    assert_compact(m)


@pytest.mark.parametrize("dip", [90.0, 45.0, 0.0])
def test_slit_specimen(dip):
    m = geo.slit_specimen(W, H, L_CRACK, dip, H_FAR)
    assert m.areas().sum() == pytest.approx(W * H - L_CRACK * W_CRACK, rel=1e-9)
    assert m.quality()["min_angle_deg"] > 20.0
    assert_compact(m)

    # tips: distance, midpoint, direction
    assert m.tips.shape == (2, 2)
    t0, t1 = m.tips
    assert np.linalg.norm(t1 - t0) == pytest.approx(L_CRACK, rel=1e-9)
    np.testing.assert_allclose(0.5 * (t0 + t1), [W / 2, H / 2], atol=1e-12)
    d = math.radians(dip)
    np.testing.assert_allclose((t1 - t0) / L_CRACK, [math.sin(d), math.cos(d)], atol=1e-12)
    np.testing.assert_allclose(m.crack["direction"], [math.sin(d), math.cos(d)], atol=1e-15)
    assert m.crack["length"] == L_CRACK and m.crack["width"] == W_CRACK

    # the slit really is a hole: no cell centroid inside it
    rel = m.centroids() - [W / 2, H / 2]
    along = rel @ [math.sin(d), math.cos(d)]
    across = rel @ [-math.cos(d), math.sin(d)]
    assert not np.any((np.abs(along) < L_CRACK / 2) & (np.abs(across) < W_CRACK / 2))
    # and its corners are mesh nodes on the boundary
    bpts = m.points[m.boundary_nodes()]
    for tip in m.tips:
        assert np.min(np.linalg.norm(bpts - tip, axis=1)) <= W_CRACK / 2 * (1 + 1e-9) * math.sqrt(2)

    # finer near the tips
    near_tip = np.minimum(centroid_distance(m, t0), centroid_distance(m, t1))
    near = near_tip < 1e-3
    far = near_tip > 10e-3
    assert near.sum() >= 5 and far.sum() >= 50
    assert mean_edge(m, near) < 0.5 * mean_edge(m, far)


def test_slit_specimen_is_deterministic():
    # gmsh itself, twice: the mesh cache relies on this
    geo.clear_mesh_cache()
    a = geo.slit_specimen(W, H, L_CRACK, 30.0, H_FAR)
    geo.clear_mesh_cache()
    b = geo.slit_specimen(W, H, L_CRACK, 30.0, H_FAR)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.cells, b.cells)


def test_mesh_cache_hands_out_private_copies_and_meshes_each_geometry_once(monkeypatch):
    import gmsh

    calls = []
    generate = gmsh.model.mesh.generate
    monkeypatch.setattr(gmsh.model.mesh, "generate", lambda dim=3: calls.append(dim) or generate(dim))
    geo.clear_mesh_cache()
    a = geo.slit_specimen(W, H, L_CRACK, 30.0, H_FAR, h_tip=2e-3)
    b = geo.slit_specimen(W, H, L_CRACK, np.float64(30.0), H_FAR, h_tip=2e-3)
    assert len(calls) == 1  # the same arguments (a numpy scalar is its float): one gmsh run
    assert a is not b and a.points is not b.points and a.crack is not b.crack
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.tips, b.tips)
    assert a.crack["dip"] == b.crack["dip"] == 30.0
    # a copy changed by its user does not change the next one
    b.points[0] += 1.0
    b.tips[:] = 0.0
    c = geo.slit_specimen(W, H, L_CRACK, 30.0, H_FAR, h_tip=2e-3)
    np.testing.assert_array_equal(c.points, a.points)
    np.testing.assert_array_equal(c.tips, a.tips)
    # other arguments are another mesh; a failed call is not kept
    d = geo.slit_specimen(W, H, L_CRACK, 45.0, H_FAR, h_tip=2e-3)
    assert len(calls) == 2
    assert d.crack["dip"] == 45.0 and not np.array_equal(d.tips, a.tips)
    for _ in range(2):
        with pytest.raises(InputError):
            geo.slit_specimen(W, H, 2 * W, 90.0, H_FAR)
    geo.clear_mesh_cache()
    geo.slit_specimen(W, H, L_CRACK, 30.0, H_FAR, h_tip=2e-3)
    assert len(calls) == 3


def test_slit_specimen_options():
    m = geo.slit_specimen(W, H, 0.01, 90.0, H_FAR, crack_width=1e-3, center=(0.02, 0.07),
                          h_tip=0.5e-3, refine_radius=2e-3)
    assert m.areas().sum() == pytest.approx(W * H - 0.01 * 1e-3, rel=1e-9)
    np.testing.assert_allclose(m.tips, [[0.015, 0.07], [0.025, 0.07]], atol=1e-15)
    near = centroid_distance(m, m.tips[0]) < 1.5e-3
    assert mean_edge(m, near) < 1.5 * 0.5e-3


@pytest.mark.parametrize("dip", [90.0, 30.0])
def test_slit_specimen_round_ends(dip):
    """crack_end="round": each end inside is a half circle of diameter crack_width whose
    apex is the tip (a mesh node); the area lost is (L - w) w + pi w^2 / 4 (less the
    arcs' chords), and no node lies inside the slot."""
    r = W_CRACK / 2
    m = geo.slit_specimen(W, H, L_CRACK, dip, H_FAR, h_tip=1.5e-4, crack_end="round")
    lost = W * H - m.areas().sum()
    assert lost == pytest.approx((L_CRACK - W_CRACK) * W_CRACK + math.pi * r * r, rel=0.01)
    assert lost < L_CRACK * W_CRACK
    np.testing.assert_allclose(np.linalg.norm(m.tips[1] - m.tips[0]), L_CRACK, rtol=1e-12)
    for tip in m.tips:
        assert np.min(np.linalg.norm(m.points - tip, axis=1)) < 1e-12
    d = math.radians(dip)
    rel = m.points - [W / 2, H / 2]
    along = rel @ [math.sin(d), math.cos(d)]
    across = np.abs(rel @ [-math.cos(d), math.sin(d)])
    a = L_CRACK / 2 - r
    core = (np.abs(along) < a) & (across < r * (1 - 1e-6))
    caps = np.hypot(np.abs(along) - a, across) < r * (1 - 1e-6)
    assert not np.any(core | caps)
    assert m.quality()["min_angle_deg"] > 20.0
    assert_compact(m)
    # an edge crack rounds only its end inside
    e = geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, center=(0.005, 0.05), crack_end="round")
    assert W * H - e.areas().sum() == pytest.approx((0.0125 - r) * W_CRACK + 0.5 * math.pi * r * r,
                                                    rel=0.01)
    with pytest.raises(InputError) as exc:
        geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, crack_end="pointed")
    assert exc.value.field == "crack_end"


@pytest.mark.parametrize("dip", [90.0, 45.0])
def test_slit_specimen_sharp_ends(dip):
    """crack_end="sharp": each end inside is a wedge whose flanks meet at the tip (a mesh
    node) over SHARP_TAPER slit widths; the area lost is (L - 2 t) w + t w (t the taper),
    no node lies inside the slot, and the cells at the apex fill the wedge's outside."""
    r, t = W_CRACK / 2, geo.SHARP_TAPER * W_CRACK
    m = geo.slit_specimen(W, H, L_CRACK, dip, H_FAR, h_tip=1.5e-4, crack_end="sharp")
    lost = W * H - m.areas().sum()
    assert lost == pytest.approx((L_CRACK - 2 * t) * W_CRACK + t * W_CRACK, rel=1e-9)
    for tip in m.tips:
        assert np.min(np.linalg.norm(m.points - tip, axis=1)) < 1e-12
    d = math.radians(dip)
    rel = m.points - [W / 2, H / 2]
    along = np.abs(rel @ [math.sin(d), math.cos(d)])
    across = np.abs(rel @ [-math.cos(d), math.sin(d)])
    half = np.where(along < L_CRACK / 2 - t, r, r * (L_CRACK / 2 - along) / t)
    assert not np.any((along < L_CRACK / 2) & (across < half * (1 - 1e-6)))
    # the angle the cells around the apex leave open is the wedge's, 2 atan(r / t)
    tip = m.tips[1]
    at = np.nonzero(np.linalg.norm(m.points - tip, axis=1) < 1e-12)[0][0]
    around = np.nonzero((m.cells == at).any(1))[0]
    open_angle = 2 * math.pi - sum(_angle_at(m, c, at) for c in around)
    assert open_angle == pytest.approx(2 * math.atan(r / t), rel=1e-9)
    assert_compact(m)
    # an edge crack sharpens only its end inside
    e = geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, center=(0.005, 0.05), crack_end="sharp")
    assert W * H - e.areas().sum() == pytest.approx((0.0125 - t) * W_CRACK + 0.5 * t * W_CRACK,
                                                    rel=1e-9)


def _angle_at(m, c, node):
    """Interior angle [rad] of cell c of mesh m at its node ``node``."""
    ids = list(m.cells[c])
    k = ids.index(node)
    p = m.points[ids[k], :2]
    a, b = m.points[ids[(k + 1) % 3], :2] - p, m.points[ids[(k + 2) % 3], :2] - p
    return math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))


def test_edge_crack():
    # centre 5 mm from the left side, horizontal: slit from x = -2.5 mm to 12.5 mm
    m = geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, center=(0.005, 0.05))
    inside = 0.0125 * W_CRACK
    assert m.areas().sum() == pytest.approx(W * H - inside, rel=1e-9)
    np.testing.assert_allclose(m.tips, [[0.0125, 0.05]], atol=1e-15)  # only the inner tip
    np.testing.assert_allclose(m.crack["ends"], [[-0.0025, 0.05], [0.0125, 0.05]], atol=1e-15)
    # the mouth is open: boundary nodes on x = 0 at the slit faces
    left = m.nodes_where(lambda x, y: np.abs(x) < 1e-12)
    ys = np.sort(m.points[left, 1])
    assert np.any(np.isclose(ys, 0.05 - W_CRACK / 2, atol=1e-12))
    assert np.any(np.isclose(ys, 0.05 + W_CRACK / 2, atol=1e-12))


def test_slit_end_on_the_boundary_is_an_edge_crack():
    m = geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, center=(L_CRACK / 2, 0.05))
    assert m.areas().sum() == pytest.approx(W * H - L_CRACK * W_CRACK, rel=1e-9)
    np.testing.assert_allclose(m.tips, [[L_CRACK, 0.05]], atol=1e-15)
    assert m.quality()["min_angle_deg"] > 20.0


def test_tip_just_inside_the_boundary_is_rejected():
    with pytest.raises(InputError, match="^crack_length: slit end .* ligament") as exc:
        geo.slit_specimen(W, H, L_CRACK, 90.0, H_FAR, center=(L_CRACK / 2 + 1e-6, 0.05))
    assert "\n" not in str(exc.value)


def clip_to_box(poly, width, height):
    """Sutherland-Hodgman clip of a convex polygon (k, 2) to [0, width] x [0, height]."""
    out = [np.asarray(p, float) for p in poly]
    for axis, bound, keep_below in ((0, 0.0, False), (0, width, True), (1, 0.0, False), (1, height, True)):
        def inside(p):
            return p[axis] <= bound if keep_below else p[axis] >= bound

        pts, out = out, []
        for i, cur in enumerate(pts):
            prev = pts[i - 1]
            if inside(cur) != inside(prev):
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                out.append(prev + t * (cur - prev))
            if inside(cur):
                out.append(cur)
    return np.array(out)


def polygon_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_inclined_edge_crack():
    c, length, dip = np.array([0.045, 0.03]), 0.02, 60.0
    m = geo.slit_specimen(W, H, length, dip, H_FAR, center=c)
    u = np.array([math.sin(math.radians(dip)), math.cos(math.radians(dip))])
    n = np.array([-u[1], u[0]])
    inner = c - 0.5 * length * u
    np.testing.assert_allclose(m.tips, [inner], atol=1e-15)  # the + end is outside (x > W)
    # the slit runs from the inner tip out through the boundary
    far = c + 1.0 * u
    slit = [inner - 0.5 * W_CRACK * n, far - 0.5 * W_CRACK * n, far + 0.5 * W_CRACK * n,
            inner + 0.5 * W_CRACK * n]
    removed = polygon_area(clip_to_box(slit, W, H))
    assert 0.5 * length * W_CRACK < removed < length * W_CRACK  # sanity of the expectation
    assert m.areas().sum() == pytest.approx(W * H - removed, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(h=0.0), "h"),
        (dict(h=-1e-3), "h"),
        (dict(h=float("nan")), "h"),
        (dict(width=0.0), "width"),
        (dict(crack_length=-0.01), "crack_length"),
        (dict(center=(0.06, 0.05)), "center"),
        (dict(center=(0.025, 0.0)), "center"),
        (dict(crack_width=0.02), "crack_width"),
        (dict(h_tip=5e-3), "h_tip"),
        (dict(h=1e-6), "h"),  # far too many cells
        (dict(crack_length=0.08, center=(0.025, 0.05)), "crack_length"),  # cuts in two
        (dict(dip=400.0), "dip"),
    ],
)
def test_slit_specimen_bad_inputs(kwargs, field):
    args = dict(width=W, height=H, crack_length=L_CRACK, dip=45.0, h=H_FAR)
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        geo.slit_specimen(**args)
    assert exc.value.field == field
    assert str(exc.value).startswith(f"{field}: ") and "\n" not in str(exc.value)


def test_rectangle_bad_inputs():
    with pytest.raises(InputError, match="^h: must be > 0"):
        geo.rectangle(1.0, 1.0, 0.0)
    with pytest.raises(InputError, match="^origin: "):
        geo.rectangle(1.0, 1.0, 0.5, origin=(0.0,))


def test_plate_with_central_crack():
    m = geo.plate_with_central_crack(W, H, L_CRACK, H_FAR)
    np.testing.assert_allclose(m.tips, [[W / 2 - L_CRACK / 2, H / 2], [W / 2 + L_CRACK / 2, H / 2]],
                               atol=1e-15)
    assert m.areas().sum() == pytest.approx(W * H - L_CRACK * W_CRACK, rel=1e-9)


def test_notched_beam():
    L, D, NOTCH, NW, h = 0.2, 0.05, 0.01, 1e-3, 5e-3
    m = geo.notched_beam(L, D, NOTCH, h)
    assert m.areas().sum() == pytest.approx(L * D - NW * NOTCH, rel=1e-9)
    np.testing.assert_allclose(m.tips, [[L / 2, NOTCH]], atol=1e-15)
    assert m.quality()["min_angle_deg"] > 20.0
    assert_compact(m)
    c = m.centroids()
    assert not np.any((np.abs(c[:, 0] - L / 2) < NW / 2) & (c[:, 1] < NOTCH))  # notch is open
    # ligament above the notch refined to about h_tip = h / 4, far field about h
    ligament = (np.abs(c[:, 0] - L / 2) < 1e-3) & (c[:, 1] > NOTCH)
    far = np.abs(c[:, 0] - L / 2) > 0.03
    assert ligament.sum() >= 20
    assert mean_edge(m, ligament) < 0.5 * mean_edge(m, far)
    assert mean_edge(m, ligament) < 1.5 * h / 4


def test_notched_beam_round_tip():
    """A round notch ends in a half circle of diameter notch_width with its apex at the notch
    depth: the area lost is the rectangle below the circle's centre and the half disc, the
    apex is a node, and no node lies inside the notch."""
    L, D, NOTCH, NW, h = 0.2, 0.05, 0.01, 1e-3, 5e-3
    r = NW / 2
    m = geo.notched_beam(L, D, NOTCH, h, notch_width=NW, h_tip=2e-4, notch_tip="round")
    # the arc is polygonal: its chords cut off less than the half disc (0.2 % at 8 segments)
    lost = L * D - m.areas().sum()
    assert lost == pytest.approx(NW * (NOTCH - r) + 0.5 * np.pi * r * r, rel=0.01)
    assert lost < NW * NOTCH  # less than the square notch
    X = m.points
    assert np.min(np.hypot(X[:, 0] - L / 2, X[:, 1] - NOTCH)) < 1e-12  # apex
    inside = (np.hypot(X[:, 0] - L / 2, X[:, 1] - (NOTCH - r)) < r * (1 - 1e-6)) | \
        ((np.abs(X[:, 0] - L / 2) < r * (1 - 1e-6)) & (X[:, 1] < NOTCH - r))
    assert not inside.any()
    assert m.quality()["min_angle_deg"] > 20.0
    with pytest.raises(InputError) as exc:
        geo.notched_beam(L, D, NOTCH, h, notch_tip="pointed")
    assert exc.value.field == "notch_tip"


@pytest.mark.parametrize("h_tip, segments", [(6e-4, 8), (6e-4, 16), (4.5e-4, 8), (1e-4, 8)])
def test_notched_beam_round_tip_is_resolved_whatever_h_tip(h_tip, segments):
    """The round end's half circle has at least ``arc_segments`` boundary edges (nodes on
    the circle), also where h_tip is coarser than the arc; at h_tip 1e-4 m the ligament
    size is the finer near the apex and gives it more. The rest of the ligament keeps
    h_tip."""
    L, D, NOTCH, NW, h = 0.2, 0.05, 0.01, 1e-3, 5e-3
    r = NW / 2
    m = geo.notched_beam(L, D, NOTCH, h, notch_width=NW, h_tip=h_tip, notch_tip="round",
                         arc_segments=segments)
    X = m.points
    d = np.hypot(X[:, 0] - L / 2, X[:, 1] - (NOTCH - r))
    on_arc = (np.abs(d - r) < 1e-9 * r) & (X[:, 1] >= NOTCH - r - 1e-12)
    # n + 1 nodes on the half circle, both ends included; at most the ligament's h_tip
    # all along it
    assert segments + 1 <= on_arc.sum() <= max(segments + 3, 0.5 * np.pi * NW / h_tip + 1)
    c = m.centroids()
    far_on_ligament = (np.abs(c[:, 0] - L / 2) < h_tip) & (c[:, 1] > NOTCH + 0.02)
    assert mean_edge(m, far_on_ligament) == pytest.approx(h_tip, rel=0.25)
    assert m.quality()["min_angle_deg"] > 20.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(arc_segments=1), "arc_segments"),
        (dict(arc_segments=8.0), "arc_segments"),
        (dict(notch_depth=0.05), "notch_depth"),
        (dict(notch_depth=0.0), "notch_depth"),
        (dict(h=0.0), "h"),
        (dict(notch_width=0.3), "notch_width"),
        (dict(h_tip=0.01), "h_tip"),
    ],
)
def test_notched_beam_bad_inputs(kwargs, field):
    args = dict(length=0.2, height=0.05, notch_depth=0.01, h=5e-3)
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        geo.notched_beam(**args)
    assert exc.value.field == field


def test_works_off_the_main_thread():
    out = {}

    def run():
        try:
            out["mesh"] = geo.rectangle(0.01, 0.01, 2e-3)
        except BaseException as exc:  # report to the main thread
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(60)
    assert "error" not in out, out.get("error")
    assert out["mesh"].areas().sum() == pytest.approx(1e-4, rel=1e-12)


def test_keeps_a_caller_gmsh_session():
    import gmsh

    geo.clear_mesh_cache()  # so that gmsh does mesh it
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("mine")
        geo.rectangle(0.01, 0.01, 5e-3)
        assert gmsh.isInitialized()
        assert "mine" in gmsh.model.list()
    finally:
        gmsh.finalize()
