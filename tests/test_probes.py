"""Crack initiation probe (ti_swdvib.probes): the angle geometry on synthetic data, break
times, the runner hook, and the LEFM reference (maximum tangential stress)."""
import math

import numpy as np
import pytest

from ti_swdvib.probes import (CrackTipProbe, cell_centroids, initiation_angle, line_orientation,
                              mts_angle)


def _ray(tip, angle_deg, n, spacing=4e-4, start=2e-4):
    u = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
    return np.array(tip) + (start + spacing * np.arange(n))[:, None] * u


def test_line_orientation_is_a_line_angle_from_the_x_axis():
    for a in (0.0, 10.0, 45.0, 89.0, -30.0, -89.5):
        u = np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
        assert line_orientation([u, 2 * u]) == pytest.approx(a, abs=1e-9)
        assert line_orientation([-u]) == pytest.approx(a, abs=1e-9)  # a line, not a ray
    assert line_orientation([[0.0, 1.0]]) == pytest.approx(90.0)
    assert line_orientation([[0.0, -1.0]]) == pytest.approx(90.0)   # (-90, 90]
    assert line_orientation([[-1.0, -1.0]]) == pytest.approx(45.0)   # 225 deg -> 45
    assert math.isnan(line_orientation(np.zeros((0, 2))))
    assert math.isnan(line_orientation([[0.0, 0.0]]))


@pytest.mark.parametrize("angle", [0.0, 20.0, -35.0, 70.0, 90.0])
def test_angle_from_the_first_cells_to_break_ahead_of_the_tip(angle):
    tip = np.array([0.02, 0.05])
    d = np.array([1.0, 0.0])  # the pre-crack points along +x at this tip
    ray = _ray(tip, angle, 6)
    later = _ray(tip, angle - 60.0, 4, start=1e-3)              # a second branch, later
    far = np.array([[0.045, 0.09]])                              # breaks first, far away
    behind = np.array([tip - [2e-3, 3e-4]])                      # slit flank behind the tip
    cen = np.concatenate([far, behind, ray, later])
    steps = np.concatenate([[5], [6], 100 + 10 * np.arange(6), 500 + np.arange(4)])
    r = initiation_angle(tip, cen, steps, direction=d, radius=3e-3, n_first=6, behind=5e-4)
    assert r["angle"] == pytest.approx(angle, abs=1e-6)
    assert r["cells"] == list(range(2, 8))                       # in break order
    assert r["steps"] == [100, 110, 120, 130, 140, 150] and r["first_step"] == 100
    assert r["n_candidates"] == 10                               # ray + later branch
    # with only the first 3, same; without the direction the flank cell counts (and breaks first)
    assert initiation_angle(tip, cen, steps, direction=d, n_first=3)["angle"] == pytest.approx(angle, abs=1e-6)
    assert initiation_angle(tip, cen, steps, direction=None, n_first=6)["cells"][0] == 1


def test_angle_breaks_ties_by_distance_and_nothing_broken_is_nan():
    tip = np.zeros(2)
    ray = _ray(tip, 30.0, 4)
    off = _ray(tip, -50.0, 4, start=2e-3)
    cen = np.concatenate([off, ray])
    steps = np.full(8, 7)  # all broke between the same two samples
    r = initiation_angle(tip, cen, steps, direction=[1, 0], n_first=4, radius=4e-3)
    assert r["cells"] == [4, 5, 6, 7] and r["angle"] == pytest.approx(30.0, abs=1e-6)
    none = initiation_angle(tip, cen, np.full(8, -1), direction=[1, 0])
    assert math.isnan(none["angle"]) and none["cells"] == [] and none["first_step"] == -1
    outside = initiation_angle(tip, cen + 1.0, steps, direction=[1, 0])
    assert math.isnan(outside["angle"])


def test_symmetric_corner_cells_of_a_square_slit_end_do_not_tilt_the_angle():
    tip = np.zeros(2)
    corners = np.array([[5e-5, 2.5e-4], [5e-5, -2.5e-4]])  # both corners of the slit end
    ahead = _ray(tip, 0.0, 4, start=6e-4)
    cen = np.concatenate([corners, ahead])
    steps = np.array([10, 10, 20, 30, 40, 50])
    r = initiation_angle(tip, cen, steps, direction=[1, 0], n_first=6)
    assert r["angle"] == pytest.approx(0.0, abs=1e-9)


def test_a_crack_from_the_corner_of_a_square_slit_end_is_not_tilted_by_the_tip_offset():
    tip = np.zeros(2)
    corner = np.array([0.0, -2.5e-4])  # half a slit width below the tip point
    cen = corner + _ray(np.zeros(2), 0.0, 6, spacing=3.5e-4, start=1e-4)
    r = initiation_angle(tip, cen, np.arange(6), direction=[1, 0], n_first=6)
    assert r["angle"] == pytest.approx(0.0, abs=1e-9)
    assert r["angle_through_tip"] < -10.0  # pinned to the tip, the line would tilt
    two = initiation_angle(tip, cen[:2], np.arange(2), direction=[1, 0])
    assert two["angle"] == two["angle_through_tip"]  # < 3 cells: through the tip


def _grid_mesh(nx=30, ny=60, w=0.03, hgt=0.06):
    xs, ys = np.linspace(0, w, nx + 1), np.linspace(0, hgt, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    pts = np.stack([X.ravel(), Y.ravel()], 1)
    cells = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, c, d = a + 1, a + nx + 2, a + nx + 1
            cells += [[a, b, c], [a, c, d]]
    return pts, np.array(cells)


def test_probe_records_first_break_steps_and_angles_at_both_tips():
    pts, cells = _grid_mesh(120, 240)  # 0.25 mm squares
    center = np.array([0.015, 0.03])
    d = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    tips = np.stack([center - 4e-3 * d, center + 4e-3 * d])
    probe = CrackTipProbe(pts, cells, tips, center=center, n_first=5, radius=4e-3, crack_width=5e-4)
    cen = cell_centroids(pts, cells)
    # a wing crack rising at 20 deg from the right tip, and point-symmetric from the left one
    order = []
    for k, tip in enumerate(tips):
        sign = 1.0 if k == 1 else -1.0
        for s in np.arange(1, 8) * 4e-4:
            p = tip + sign * s * np.array([math.cos(math.radians(20)), math.sin(math.radians(20))])
            order.append(int(np.argmin(np.hypot(*(cen - p).T))))
    dmg = np.zeros(len(cells))
    for step, c in enumerate(order):
        dmg[c] = 1.0 / 3.0
        assert probe.record(dmg, 10 * (step + 1)) <= 1
    probe.record(dmg, 10_000)  # nothing new: the first steps stay
    fb = probe.first_broken
    assert fb[order[0]] == 10 and fb[order[-1]] == 10 * len(order) and (fb >= 0).sum() == len(set(order))
    a1, a2 = probe.angles()
    assert a1 == pytest.approx(20.0, abs=4.0) and a2 == pytest.approx(20.0, abs=4.0)
    res = probe.result()
    assert res["broken_cells"] == len(set(order)) and len(res["tips"]) == 2
    assert res["tips"][1]["direction"] == pytest.approx(d.tolist())
    # default radius: max(3 mm, 4 x the local cell size)
    assert CrackTipProbe(pts, cells, tips).radius[0] == pytest.approx(3e-3, rel=1e-9)
    coarse, cc = _grid_mesh()  # 1 mm squares
    assert CrackTipProbe(coarse, cc, tips).radius[0] == pytest.approx(4e-3, rel=1e-9)


class _Sim:
    def __init__(self, n):
        self.n_steps = 0
        self.dmg = np.zeros(n)
        self.points, self.cells = _grid_mesh(4, 4, 0.01, 0.01)
        self.effects = type("E", (), {"fracture": True})()

    def damage(self):
        return self.dmg.copy()


def test_attach_samples_at_every_history_row_and_passes_the_row_through():
    sim = _Sim(32)
    rows = []

    class Scene:
        mesh = type("M", (), {"tips": np.array([[0.005, 0.005]]), "crack": {"center": [0.0, 0.005],
                                                                              "width": 5e-4}})()

        @staticmethod
        def measure(s, g):
            return {"stress": float(s.n_steps)}

    class Run:
        scene = Scene()

    run = Run()
    run.sim = sim
    probe = CrackTipProbe.for_run(run).attach(run, also=lambda s, row: rows.append(row))
    for k in range(1, 4):
        sim.n_steps = 100 * k
        sim.dmg[k] = 1.0
        assert run.scene.measure(sim, {}) == {"stress": 100.0 * k}
    assert probe.samples == 3 and rows[-1] == {"stress": 300.0}
    assert probe.first_broken[1:4].tolist() == [100, 200, 300]
    probe.detach()
    assert run.scene.measure(sim, {}) == {"stress": 300.0} and probe.samples == 3
    # a runner with observers: the probe is one of them, measure is left alone
    run.observers = []
    measure = run.scene.measure
    probe = CrackTipProbe.for_run(run).attach(run)
    assert run.scene.measure is measure and len(run.observers) == 1
    sim.n_steps, sim.dmg[7] = 400, 0.5
    run.observers[0](run, {"stress": 1.0})
    assert probe.first_broken[[1, 7]].tolist() == [400, 400] and probe.samples == 1
    probe.detach()
    assert run.observers == []


def _sigma_tt(theta, k1, k2):
    return np.cos(theta / 2) * (k1 * np.cos(theta / 2) ** 2 - 1.5 * k2 * np.sin(theta))


@pytest.mark.parametrize("beta", [5.0, 15.0, 30.0, 45.0, 60.0, 75.0, 89.0])
def test_mts_angle_maximises_the_tangential_stress(beta):
    b = math.radians(beta)
    k1, k2 = math.sin(b) ** 2, math.sin(b) * math.cos(b)
    r = mts_angle(beta)
    th = np.linspace(-math.pi + 1e-6, math.pi - 1e-6, 400_001)
    best = th[np.argmax(_sigma_tt(th, k1, k2))]
    assert r["theta0"] == pytest.approx(math.degrees(best), abs=1e-3)
    t = math.radians(r["theta0"])
    assert k1 * math.sin(t) + k2 * (3 * math.cos(t) - 1) == pytest.approx(0.0, abs=1e-12)
    assert r["horizontal"] == pytest.approx(90.0 - beta + r["theta0"])


def test_mts_reference_values():
    assert mts_angle(90.0) == {"theta0": 0.0, "horizontal": 0.0}
    assert mts_angle(45.0)["theta0"] == pytest.approx(-53.130, abs=1e-3)
    assert mts_angle(0.0)["theta0"] == pytest.approx(-math.degrees(math.acos(1 / 3)))
    assert mts_angle(0.0)["horizontal"] == pytest.approx(19.471, abs=1e-3)
    assert mts_angle(1e-6)["theta0"] == pytest.approx(mts_angle(0.0)["theta0"], abs=1e-4)


# ------------------------------------------------------------------ 3D flaws
def _prism_run(flaw):
    from types import SimpleNamespace

    from ti_swdvib.geometry3d import prism_with_flaw
    mesh = prism_with_flaw(0.02, 0.03, 0.04, 4e-3, flaw=flaw, dip=60.0, flaw_length=8e-3,
                           h_flaw=2e-3)
    sim = SimpleNamespace(points=mesh.points, cells=mesh.cells, mesh=mesh)
    return SimpleNamespace(sim=sim, scene=SimpleNamespace(mesh=mesh)), mesh


@pytest.mark.parametrize("flaw", ["through", "penny"])
def test_a_3d_flaw_is_probed_in_the_x_z_plane(flaw):
    """rock_tension_3d's flaws lie in the x-z plane (load along z): the probe takes their
    mid-plane tips and centre in (x, z) and measures angles from +x in that plane, as
    rock_tension's in x-y. A through flaw watches every cell; a penny flaw only a slice about
    its centre plane y = y_c. A synthetic wing crack rising at 25 deg from one tip is found."""
    run, mesh = _prism_run(flaw)
    probe = CrackTipProbe.for_run(run)
    assert probe.plane == (0, 2) and probe.result()["plane"] == "x-z"
    np.testing.assert_allclose(probe.tips, mesh.tips[:, [0, 2]])
    np.testing.assert_allclose(probe.center, mesh.crack["center"][[0, 2]])
    assert probe.behind == pytest.approx(5e-4)
    cen3 = mesh.points[mesh.cells].mean(axis=1)
    np.testing.assert_allclose(probe.centroids, cen3[:, [0, 2]])
    if flaw == "through":
        assert probe.cells_in is None
    else:
        y = cen3[:, 1]
        inside = probe.cells_in
        assert 0 < inside.sum() < len(inside)
        assert np.all(np.abs(y[inside] - mesh.crack["center"][1]) < np.abs(y[~inside] - mesh.crack["center"][1]).min() + 1e-12)
    # cells along a 25 deg line from the second tip (in x-z) break one after another
    tip = probe.tips[1]
    u = np.array([math.cos(math.radians(25.0)), math.sin(math.radians(25.0))])
    watched = np.ones(len(cen3), bool) if probe.cells_in is None else probe.cells_in
    dmg = np.zeros(len(cen3))
    for step, s in enumerate(np.arange(1, 6) * 1.5e-3):
        d = np.hypot(*(probe.centroids - (tip + s * u)).T)
        d[~watched] = np.inf
        dmg[int(np.argmin(d))] = 0.6
        probe.record(dmg, step + 1)
    a = probe.angles()[1]
    assert a == pytest.approx(25.0, abs=8.0), a
    assert math.isnan(probe.angles()[0])
    # a cell outside a penny flaw's slice never counts
    if flaw == "penny":
        out = int(np.flatnonzero(~probe.cells_in)[0])
        dmg[out] = 1.0
        probe.record(dmg, 99)
        assert probe.first_broken[out] == -1


def test_2d_meshes_keep_the_x_y_plane():
    pts, cells = _grid_mesh()
    probe = CrackTipProbe(pts, cells, [[0.01, 0.02]])
    assert probe.plane == (0, 1) and probe.cells_in is None


def test_the_first_stretch_is_fitted_not_the_corner_cells_of_a_square_slit_end():
    """The default measure: every cell that cracked within the radius until one at REACH x
    radius did. At a square slit end the corners crack first (here four cells, 0.25-0.45 mm
    off the tip line); the first 6 cells (``angle_first``, the old measure) are those and
    two of the crack's, and their line is steep; the first stretch runs horizontally over
    2.8 mm and its line is within a few degrees of it. A branch that breaks after the crack
    has reached REACH x radius is not part of the first stretch."""
    from ti_swdvib.probes import REACH
    tip = np.zeros(2)
    corners = np.array([[5e-5, 2.5e-4], [5e-5, -2.5e-4], [0.0, -4.5e-4], [1e-4, 4.5e-4]])
    crack = _ray(tip, 0.0, 8, spacing=3.6e-4, start=2e-4)       # 0.2-2.72 mm ahead
    branch = _ray(tip, -60.0, 4, start=8e-4)
    cen = np.concatenate([corners, crack, branch])
    steps = np.concatenate([[10, 10, 12, 12], 20 + 10 * np.arange(8), 200 + np.arange(4)])
    r = initiation_angle(tip, cen, steps, direction=[1, 0], radius=3e-3)
    assert REACH * 3e-3 <= crack[-1, 0] <= 3e-3 and crack[-2, 0] < REACH * 3e-3
    assert r["cells"] == list(range(12))                          # corners + crack, no branch
    assert abs(r["angle"]) < 3.0
    assert abs(r["angle_first"]) > 45.0                           # the corner cells' line
    assert r["angle_first"] == initiation_angle(tip, cen, steps, direction=[1, 0], radius=3e-3,
                                                n_first=6)["angle"]
    # a crack that has not yet run REACH x radius: every candidate so far
    short = initiation_angle(tip, cen[:10], steps[:10], direction=[1, 0], radius=3e-3)
    assert short["cells"] == list(range(10)) and abs(short["angle"]) < 5.0


def test_rock_tension_dip_90_first_stretch_is_horizontal_where_the_first_cells_are_not():
    """rock_tension at dip 90 on the report's 1.5 mm mesh (0.5 mm tip cells, 5,920 cells):
    the crack leaves both ends of the slit horizontally, and its first stretch's line says
    so (-5.8 deg, MTS 0); the first six cells to crack are the square ends' corner pairs,
    and their line stands almost upright (-88.4 deg: the measure before stop 13). Pinned,
    with the run's peak (docs/accuracy_report.md, rock_tension cell dip 90 h 1.5)."""
    from ti_swdvib.runner import load_scene
    run = load_scene("rock_tension", quiet=True, dip=90.0, h=1.5e-3, h_tip=5e-4, drop=0.5)
    probe = CrackTipProbe.for_run(run).attach(run)
    run.run(progress=False)
    assert run.summary()["peak_stress"] == pytest.approx(1.686572e6, rel=1e-6)
    assert probe.angles() == pytest.approx([-5.807, -5.807], abs=0.01)
    assert probe.angles("angle_first") == pytest.approx([-88.447, -88.447], abs=0.01)
    assert all(abs(a - mts_angle(90.0)["horizontal"]) < 10.0 for a in probe.angles())
