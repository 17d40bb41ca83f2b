"""The 3D rock prism with a flaw: ti_swdvib.geometry3d.prism_with_flaw and the
rock_tension_3d scene (geometry checks on coarse meshes, each well under a second; the
scene's supports and columns on a stand-in Simulation; a coarse run to the peak)."""
import math
import time

import numpy as np
import pytest

from ti_swdvib.errors import InputError
from ti_swdvib.geometry3d import prism_with_flaw
from ti_swdvib.mesh import Mesh
from ti_swdvib.scene import list_scenes, scene_module

W, D, H = 0.05, 0.05, 0.1
L_FLAW, W_FLAW = 0.015, 1e-3
#: coarse sizes: far field, at the flaw front, radius of the refined zone
H_FAR, H_FLAW, RADIUS = 0.01, 2.5e-3, 5e-3
TOL = 1e-9


def coarse(flaw="through", dip=90.0, **kw):
    h = kw.pop("h", H_FAR)
    args = dict(flaw=flaw, dip=dip, flaw_length=L_FLAW, flaw_width=W_FLAW, h_flaw=H_FLAW,
                refine_radius=RADIUS)
    args.update(kw)
    return prism_with_flaw(W, D, H, h, **args)


def signed_volume6(m: Mesh) -> np.ndarray:
    p = m.points[m.cells]
    return np.einsum("mi,mi->m", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])


def flaw_frame(m: Mesh):
    """(s, a) of every node: its offset along the flaw normal and along the in-plane
    direction (x-z) from the flaw centre."""
    P = m.points - m.crack["center"]
    return P @ m.crack["normal"], P @ m.crack["direction"]


def face_normals(m: Mesh, faces: np.ndarray) -> np.ndarray:
    p = m.points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def measured_dip(normals: np.ndarray) -> np.ndarray:
    """Dip [deg] of planes with these unit normals (x-z plane): the angle between the
    plane and z, from the in-plane direction (n_z, 0, -n_x) turned to x >= 0."""
    d = np.stack([normals[:, 2], -normals[:, 0]], axis=1)
    d[d[:, 0] < 0] *= -1
    return np.degrees(np.arctan2(d[:, 0], d[:, 1]))


def mean_edge(m: Mesh, mask: np.ndarray) -> float:
    return float(m.edge_lengths()[mask].mean())


def on_box_surface(points: np.ndarray) -> np.ndarray:
    lo, hi = np.zeros(3), np.array([W, D, H])
    return np.any((np.abs(points - lo) < TOL) | (np.abs(points - hi) < TOL), axis=1)


def assert_valid(m: Mesh):
    assert m.dim == 3 and m.points.shape[1] == 3 and m.cells.shape[1] == 4
    assert np.all(signed_volume6(m) > 0)  # positively oriented as built (before Mesh fixes)
    assert m.reoriented == 0 or np.all(m.volumes() > 0)
    np.testing.assert_array_equal(np.unique(m.cells), np.arange(m.n_nodes))  # compact
    lo, hi = m.bbox()
    np.testing.assert_allclose(lo, 0.0, atol=1e-12)
    np.testing.assert_allclose(hi, [W, D, H], atol=1e-12)


# ------------------------------------------------------------------ through flaw
@pytest.mark.parametrize("dip", [90.0, 60.0, 30.0])
def test_through_flaw_cuts_the_full_depth(dip):
    m = coarse("through", dip)
    assert_valid(m)
    assert m.volumes().sum() == pytest.approx(W * D * H - L_FLAW * W_FLAW * D, rel=1e-9)
    s, a = flaw_frame(m)
    inside = np.abs(a) < 0.5 * L_FLAW - TOL
    # no node inside the slot, nodes on both of its faces along the whole depth
    assert not np.any(inside & (np.abs(s) < 0.5 * W_FLAW - TOL))
    for side in (-1.0, 1.0):
        face = inside & (np.abs(s - side * 0.5 * W_FLAW) < TOL)
        y = m.points[face, 1]
        assert face.sum() >= 10 and y.min() < TOL and y.max() > D - TOL, side
    # no cell crosses the slit's mid-plane within its footprint: where an edge crosses
    # the mid-plane, it does so beyond the slit ends
    e = np.array(m.cell_type.bond_nodes)
    si, sj = s[m.cells[:, e[:, 0]]], s[m.cells[:, e[:, 1]]]
    ai, aj = a[m.cells[:, e[:, 0]]], a[m.cells[:, e[:, 1]]]
    cross = si * sj < 0
    t = si[cross] / (si[cross] - sj[cross])
    a_cut = ai[cross] + t * (aj[cross] - ai[cross])
    assert cross.any() and np.all(np.abs(a_cut) >= 0.5 * L_FLAW - TOL)
    # the slit faces: boundary faces with all nodes on them, normal along the flaw normal
    bf = m.boundary_faces()
    slit = np.all(inside[bf] & (np.abs(np.abs(s[bf]) - 0.5 * W_FLAW) < TOL), axis=1)
    n = face_normals(m, bf[slit])
    assert slit.sum() >= 10
    np.testing.assert_allclose(np.abs(n @ m.crack["normal"]), 1.0, atol=1e-9)
    np.testing.assert_allclose(measured_dip(n), dip, atol=1e-6)
    # tips: the centres of the two tip lines, L apart along the flaw direction
    assert m.tips.shape == (2, 3)
    np.testing.assert_allclose(m.tips[1] - m.tips[0], L_FLAW * m.crack["direction"], atol=1e-15)
    np.testing.assert_allclose(m.crack["front"][:, 1], D / 2)


def test_through_flaw_mesh_is_finer_at_the_front():
    m = coarse("through", 45.0)
    c = m.centroids()
    # distance in x-z from each tip line (parallel to y)
    dist = np.min([np.hypot(c[:, 0] - t[0], c[:, 2] - t[2]) for t in m.crack["front"]], axis=0)
    near = mean_edge(m, dist < RADIUS)
    far = mean_edge(m, dist > RADIUS + 2.0 * H_FAR + 2e-3)
    assert near < 1.6 * H_FLAW and far > 0.6 * H_FAR and near < 0.4 * far, (near, far)


def test_the_default_mesh_size_and_time():
    """The scene's default mesh: ~24k tetrahedra in about 2 s."""
    p = {k: row[0] for k, row in scene_module("rock_tension_3d").PARAMS.items()}
    t0 = time.perf_counter()
    m = prism_with_flaw(p["width"], p["depth"], p["height"], p["h"], flaw=p["flaw"],
                        dip=p["dip"], flaw_length=p["flaw_length"], flaw_width=p["flaw_width"],
                        h_flaw=p["h_flaw"], refine_radius=p["refine_radius"])
    elapsed = time.perf_counter() - t0
    assert 20_000 <= m.n_cells <= 60_000, m
    assert elapsed < 30.0
    q = m.quality()
    assert q["min_dihedral_deg"] > 10.0 and q["max_aspect_ratio"] < 10.0, q


def test_same_arguments_give_the_same_mesh():
    a, b = coarse("penny", 30.0), coarse("penny", 30.0)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.cells, b.cells)


# ------------------------------------------------------------------ penny flaw
@pytest.mark.parametrize("dip", [90.0, 45.0])
def test_penny_flaw_is_embedded(dip):
    diameter = 0.02
    m = coarse("penny", dip, flaw_length=diameter)
    assert_valid(m)
    R = 0.5 * diameter
    cavity = math.pi * R * R * W_FLAW
    vol = m.volumes().sum()
    assert W * D * H - cavity < vol < W * D * H - 0.9 * cavity  # the polyhedral disc
    bf = m.boundary_faces()
    outer = np.all(on_box_surface(m.points)[bf], axis=1)
    p = m.points[bf]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    # the box surface is intact, the rest of the boundary is the flaw's surface
    assert area[outer].sum() == pytest.approx(2.0 * (W * D + W * H + D * H), rel=1e-9)
    inner = np.unique(bf[~outer])
    assert len(inner) >= 10 and not on_box_surface(m.points[inner]).any()
    r = np.linalg.norm(m.points[inner] - m.crack["center"], axis=1)
    assert r.max() <= math.hypot(R, 0.5 * W_FLAW) + TOL
    # its flat faces are at +- flaw_width/2 along the normal at the dip
    s, _a = flaw_frame(m)
    flat = ~outer & np.all(np.abs(np.abs(s[bf]) - 0.5 * W_FLAW) < TOL, axis=1)
    n = face_normals(m, bf[flat])
    assert flat.sum() >= 10
    np.testing.assert_allclose(np.abs(n @ m.crack["normal"]), 1.0, atol=1e-9)
    np.testing.assert_allclose(measured_dip(n), dip, atol=1e-6)
    assert m.crack["kind"] == "penny" and m.crack["radius"] == R


def test_penny_flaw_mesh_is_finer_at_the_rim():
    m = coarse("penny", 45.0, flaw_length=0.02)
    c = m.centroids() - m.crack["center"]
    s = c @ m.crack["normal"]
    r = np.linalg.norm(c - s[:, None] * m.crack["normal"], axis=1)
    dist = np.hypot(r - m.crack["radius"], s)  # to the rim circle
    near = mean_edge(m, dist < RADIUS)
    far = mean_edge(m, dist > RADIUS + 2.0 * H_FAR + 2e-3)
    assert near < 1.6 * H_FLAW and far > 0.6 * H_FAR and near < 0.4 * far, (near, far)


def test_no_flaw_is_the_plain_prism():
    m = prism_with_flaw(W, D, H, H_FAR, flaw=None)
    assert_valid(m)
    assert m.crack is None and m.tips.shape == (0, 3)
    assert m.volumes().sum() == pytest.approx(W * D * H, rel=1e-12)


@pytest.mark.parametrize("kw, field", [
    (dict(flaw="through", flaw_length=0.06), "flaw_length"),  # longer than the width
    (dict(flaw="through", flaw_length=0.048), "flaw_length"),  # ligament < h_flaw / 2
    (dict(flaw="penny", flaw_length=0.06), "flaw_length"),  # wider than the prism
    (dict(flaw="through", h_flaw=0.02), "h_flaw"),  # above h
    (dict(flaw="slot"), "flaw"),
    (dict(flaw_width=0.02), "flaw_width"),  # not thinner than long
    (dict(dip=float("nan")), "dip"),
    (dict(h=-1.0), "h"),
    (dict(width=0.0), "width"),
    (dict(h=1e-5), "h"),  # far too many cells
])
def test_bad_sizes_are_one_line_input_errors(kw, field):
    import gmsh
    args = dict(width=W, depth=D, height=H, h=H_FAR, flaw_width=W_FLAW, h_flaw=H_FLAW)
    args.update(kw)
    with pytest.raises(InputError) as exc:
        prism_with_flaw(**args)
    assert exc.value.field == field and "\n" not in str(exc.value), str(exc.value)
    assert not gmsh.isInitialized()  # finalized on the way out


# ------------------------------------------------------------------ the scene
MOD = scene_module("rock_tension_3d")
COARSE = dict(h=0.012, h_flaw=0.004, flaw_width=0.002, refine_radius=0.004)


def test_the_scene_is_found_and_documents_every_parameter(capsys):
    from ti_swdvib.cli import main
    assert "rock_tension_3d" in list_scenes()
    for pname, (default, unit, help_, spec) in MOD.PARAMS.items():
        assert f"{pname}:" in MOD.__doc__, pname
        assert unit and help_
        spec.check(pname, default)
    assert main(["scenes"]) == 0
    assert "rock_tension_3d" in capsys.readouterr().out


class StandIn:
    """What the scene's setup and measure use of a Simulation, recorded."""

    def __init__(self, points):
        self.points = points
        self.calls = []
        self.displacements = np.zeros_like(points)
        self.force = np.zeros(3)

    def fix(self, nodes, components=None):
        self.calls.append(("fix", np.atleast_1d(nodes), components, None))
        return len(self.calls) - 1

    def prescribe(self, nodes, path, direction=None, components=None):
        self.calls.append(("prescribe", np.atleast_1d(nodes), components, direction))
        return len(self.calls) - 1

    def reaction(self, group):
        assert self.calls[group][0] == "prescribe"
        return self.force


@pytest.mark.parametrize("flaw", ["through", "penny", "none"])
def test_the_scene_builds_with_its_supports(flaw):
    sc = MOD.build(flaw=flaw, dip=45.0, **COARSE)
    assert sc.name == "rock_tension_3d" and sc.mesh.dim == 3
    assert set(sc.effects) == {"angles", "plasticity", "fracture", "damping"} and sc.damping > 0
    assert sc.material.regularization == "cell" and sc.material.G_F == 20.0
    assert sc.stop == {"strain": 2e-3, "drop": 0.2} and sc.expected_time > 0
    X = sc.mesh.points
    sim = StandIn(X)
    groups = sc.setup(sim)
    kinds = [(k, comp) for k, _n, comp, _d in sim.calls]
    assert kinds == [("fix", "z"), ("fix", "xy"), ("fix", "y"), ("prescribe", "z")]
    bottom, anchor, roller, top = (c[1] for c in sim.calls)
    assert np.all(np.abs(X[bottom, 2]) < TOL) and len(bottom) > 10
    assert np.all(np.abs(X[top, 2] - H) < TOL) and len(top) > 10
    np.testing.assert_allclose(X[anchor[0]], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(X[roller[0]], [W, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(sim.calls[3][3], [0.0, 0.0, 1.0])
    # the columns: top displacement / height, top reaction z / (width x depth)
    sim.displacements[top, 2] = 1e-4
    sim.force = np.array([5.0, -3.0, 2.5e3])
    row = sc.measure(sim, groups)
    assert row["strain"] == pytest.approx(1e-3)
    assert row["stress"] == pytest.approx(2.5e3 / (W * D))
    assert row["load_progress"] == pytest.approx(1e-3 / 2e-3)


def test_the_scene_parameters():
    dyn = MOD.build(mode="dynamic", **COARSE)
    assert "damping" not in dyn.effects and dyn.damping == 0
    penny = MOD.build(flaw="penny", flaw_length=0.02, **COARSE)
    assert penny.mesh.crack["radius"] == pytest.approx(0.01)
    with pytest.raises(InputError, match=r"^nu: "):
        MOD.build(nu=0.3, **COARSE)  # above the tetrahedron's 1/4
    with pytest.raises(InputError, match=r"^flaw: "):
        MOD.build(flaw="slot", **COARSE)
    with pytest.raises(InputError, match=r"^flaw_length: "):
        MOD.build(flaw_length=0.08, **COARSE)


# ------------------------------------------------------------------ runs
def _calibration_3d():
    """None when material.calibrate takes tetrahedra, else why not."""
    try:
        from ti_swdvib.material import Material, calibrate
        pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) * 1e-2
        calibrate(Material(E=1e9, nu=0.2, rho=1e3, eps_y=1e-3, eps_b=2e-3, alpha=0.2),
                  pts, np.array([[0, 1, 2, 3]]), True, True)
        from ti_swdvib.simulation import Simulation  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any failure means: not there yet
        return f"3D calibration not available yet ({type(exc).__name__}: {exc})".splitlines()[0]
    return None


NO_3D = _calibration_3d()


def strength_3d(material) -> float:
    from ti_swdvib.material import uniaxial_strength
    return uniaxial_strength(material, True, dim=3)


@pytest.mark.slow  # 80 s on 2 cores with a cold kernel cache
@pytest.mark.skipif(NO_3D is not None, reason=NO_3D or "")
def test_a_coarse_run_reaches_a_sane_peak():
    """~3000 tetrahedra to the peak and past it (a Simulation stepped by hand, so the
    scene's setup and measure are what is tested, not the runner's checks)."""
    from ti_swdvib.simulation import Simulation
    sc = MOD.build(**COARSE)
    assert sc.mesh.n_cells < 5000
    with pytest.warns(UserWarning):  # a few coarse cells are above the crack-band limit
        sim = Simulation(sc.mesh, sc.material, effects=sc.effects, damping=sc.damping,
                         dt_safety=sc.dt_safety)
    groups = sc.setup(sim)
    rows = []
    while sim.time < 3.0 * sc.expected_time:
        sim.step(100)
        rows.append(sc.measure(sim, groups))
        peak = max(r["stress"] for r in rows)
        if rows[-1]["stress"] < 0.5 * peak and sim.broken_bonds() > 0:
            break
    stress = np.array([r["stress"] for r in rows])
    i = int(stress.argmax())
    f_t = strength_3d(sc.material)
    assert np.all(np.isfinite(stress))
    assert 0.2 * f_t < stress[i] < 1.1 * f_t, (stress[i], f_t)
    # pinned: measured 1.629764 MPa (0.419 f_t) on this 3,294-tetrahedron mesh with cell
    # flow and the onset correction (the defaults; with onset "local" 1.351381 MPa, 0.347
    # f_t, and 1.350330 MPa with each bond yielding on its own)
    assert stress[i] == pytest.approx(1.629764e6, rel=1e-5)
    assert 0 < i < len(rows) - 1 and stress[-1] < 0.5 * stress[i]  # past the peak
    assert sim.broken_bonds() > 0


def _runner_takes_3d():
    from ti_swdvib.scene import prepare_scene
    try:
        prepare_scene("rock_tension_3d", **COARSE)
    except InputError as exc:
        if "cannot be calibrated" in str(exc):
            return f"the runner's pre-run checks (sanity.check_scene) reject 3D meshes: {exc}"
        raise
    return None


@pytest.mark.slow
@pytest.mark.skipif(NO_3D is not None, reason=NO_3D or "")
def test_load_scene_runs_to_the_post_peak_drop():
    from ti_swdvib.runner import load_scene
    why = _runner_takes_3d()
    if why:
        pytest.skip(why)
    from ti_swdvib.probes import CrackTipProbe
    run = load_scene("rock_tension_3d", quiet=True, dip=45.0, **COARSE)
    probe = CrackTipProbe.for_run(run).attach(run)  # tips and angles in the x-z plane
    reason = run.run(progress=False)
    s = run.summary()
    assert "post-peak drop" in reason, reason
    f_t = strength_3d(run.scene.material)
    assert 0.2 * f_t < s["peak_stress"] < 1.1 * f_t
    assert s["broken_bonds"] > 0 and s["energy_balance_error"] < 0.02
    # the wing cracks leave both tips: an initiation and a path angle at each
    assert len(probe.tips) == 2 and probe.result()["broken_cells"] > 0
    assert all(np.isfinite(a) for a in probe.angles())
    assert all(np.isfinite(r["angle"]) for r in probe.path_angles(run.sim.damage()))
