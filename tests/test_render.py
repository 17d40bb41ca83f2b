"""Frames, movies, cell stress, ParaView series and plots (ti_swdvib.render/fields/plots)."""
import math

import imageio.v2 as imageio
import meshio
import numpy as np
import pytest
from meshes import grid

from ti_swdvib import Material
from ti_swdvib.errors import InputError
from ti_swdvib.fields import FieldSeries, cell_stress, principal, read_pvd
from ti_swdvib.mesh import Mesh
from ti_swdvib.plots import plot_history, stress_strain
from ti_swdvib.reference import ALL_ALIVE, CORNER_BONDS, NB
from ti_swdvib.render import FrameSchedule, MovieWriter, Renderer, colormap_lut, sim_render
from ti_swdvib.simulation import Simulation

W, H = 0.04, 0.04
NX = NY = 4
ELASTIC = Material(E=30e9, nu=0.2, eps_y=1.0, eps_b=2.0)


@pytest.fixture(scope="module")
def sim():
    """A 4 x 4 grid (32 cells) with the fracture effect; each test sets its own state."""
    # the paper's bond-level law: the states below break single bonds by hand (with
    # regularization "cell" bonds fail only with their cell, and still resist compression)
    return Simulation(grid(NX, NY, W, H), Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3,
                                                   regularization="paper"))


def set_state(sim, broken=None, u=None):
    """Zero (or given) displacements; ``broken`` {cell: number of its bonds broken}; the
    corners of a broken bond fail with it, as in the engine."""
    alive = np.full(sim.n_cells, ALL_ALIVE, np.int32)
    for c, nb in (broken or {}).items():
        for e in range(nb):
            alive[c] &= ~(1 << e)
        for ci, (b1, b2) in enumerate(CORNER_BONDS):
            if b1 < nb or b2 < nb:
                alive[c] &= ~(1 << (NB + ci))
    sim.state.alive.from_numpy(alive)
    sim.set_displacements(np.zeros_like(sim.points) if u is None else u)
    sim.state.alive.from_numpy(alive)  # the load step above must not change them


def centroid(sim, c):
    return sim.points[sim.cells[c]].mean(axis=0)


# ------------------------------------------------------------------------ frames
def test_frame_pixels_crack_cell_and_background(sim):
    set_state(sim, broken={5: 3, 20: 1})
    r = Renderer(sim, 320, 240, field="damage")
    img = r.frame(caption="constructed state")
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert img.shape[0] % 2 == 0 and img.shape[1] % 2 == 0
    lut = colormap_lut(("YlOrRd", 0.12, 1.0))
    at = lambda c: tuple(img[r.pixel_of(*centroid(sim, c))])  # noqa: E731
    assert at(5) == (0, 0, 0)                      # all bonds broken: crack colour
    assert at(0) == tuple(lut[0])                  # intact: damage 0
    assert at(20) == tuple(lut[round(255 / 3)])    # one bond of three broken
    assert tuple(img[-1, 0]) == (255, 255, 255)    # background
    assert tuple(img[r.pixel_of(-0.2 * W, 0.5 * H)]) == (255, 255, 255)  # left of the mesh
    assert np.allclose(r.cell_values("damage"), sim.damage(), atol=1e-6)
    # the mesh keeps its aspect ratio: a square covers as many rows as columns
    rows, cols = np.nonzero((img[:, :r.width - r.bar_band] != 255).any(axis=2)
                            & (np.arange(240) > r.cap_h)[:, None])
    assert abs((rows.max() - rows.min()) - (cols.max() - cols.min())) <= 2
    # two of three bonds broken is a crack too (crack_at = 2/3); crack_at = 1 is not
    set_state(sim, broken={5: 2})
    assert tuple(Renderer(sim, 320, 240).frame()[r.pixel_of(*centroid(sim, 5))]) == (0, 0, 0)
    img1 = Renderer(sim, 320, 240, crack_at=1.0).frame()
    assert tuple(img1[r.pixel_of(*centroid(sim, 5))]) == tuple(lut[round(2 * 255 / 3)])


def test_frame_size_must_be_even_and_field_known(sim):
    with pytest.raises(InputError):
        Renderer(sim, 321, 240)
    with pytest.raises(InputError):
        Renderer(sim, 320, 240, field="temperature")


def test_magnified_displacement_moves_the_drawing(sim):
    u = np.zeros_like(sim.points)
    u[:, 0] = 0.05 * W  # rigid shift right: x4 magnified, a fifth of the width
    set_state(sim, u=u)
    r = Renderer(sim, 320, 240, magnify=4.0, edges=True, field="displacement")
    img, img0 = r.frame(), Renderer(sim, 320, 240, magnify=0.0).frame()
    left = r.pixel_of(0.1 * W, 0.5 * H)
    assert tuple(img0[left]) != (255, 255, 255) and tuple(img[left]) == (255, 255, 255)
    assert tuple(img[r.pixel_of(0.3 * W, 0.5 * H)]) != (255, 255, 255)
    # clipped to the viewport: nothing is drawn over the colour-bar band
    bx0, _, by0, by1 = r.colorbar_box
    band = img[by0:by1, r.width - r.bar_band:bx0 - 2]
    assert (band == 255).all()
    set_state(sim)


def test_sim_render_png(sim, tmp_path):
    set_state(sim, broken={5: 3})
    img = sim_render(sim, tmp_path / "frame.png", field="stress", width=320, height=240)
    back = imageio.imread(tmp_path / "frame.png")
    assert back.shape == (240, 320, 3) and np.array_equal(back, img)
    assert [p.name for p in tmp_path.iterdir()] == ["frame.png"]  # no temporary left


# ------------------------------------------------------------------------ stress
def triangular_lattice(nx, ny, h):
    """Equilateral triangles (rows offset by h/2): the lattice is isotropic per cell."""
    dy = h * math.sqrt(3) / 2
    pts = np.array([[i * h + (j % 2) * h / 2, j * dy] for j in range(ny + 1)
                    for i in range(nx + 1)])
    idx = lambda i, j: j * (nx + 1) + i  # noqa: E731
    cells = []
    for j in range(ny):
        for i in range(nx):
            if j % 2 == 0:
                cells += [[idx(i, j), idx(i + 1, j), idx(i, j + 1)],
                          [idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]]
            else:
                cells += [[idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)],
                          [idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]]
    return Mesh(pts, np.array(cells))


@pytest.mark.parametrize("nu", [0.0, 0.2, 0.3])
def test_stress_of_uniaxial_stretch_is_E_strain(nu):
    mat = ELASTIC.replace(nu=nu)
    sim = Simulation(triangular_lattice(8, 10, 5e-3), mat, effects=("angles", "plasticity"))
    e = 1e-4
    X = sim.points
    sim.set_displacements(np.c_[-nu * e * X[:, 0], e * X[:, 1]])
    s = cell_stress(sim)
    print(f"nu {nu}: syy/(E e) in [{s[:, 1].min() / (mat.E * e):.5f}, "
          f"{s[:, 1].max() / (mat.E * e):.5f}]")
    assert np.allclose(s[:, 1], mat.E * e, rtol=2e-3)          # every cell
    assert np.abs(s[:, [0, 2]]).max() < 2e-3 * mat.E * e
    s1, s2 = principal(s)
    assert np.allclose(s1, mat.E * e, rtol=2e-3)
    r = Renderer(sim, 160, 120, field="stress")
    assert np.allclose(r.cell_values(), s1, rtol=1e-6)


def test_stress_of_a_gmsh_mesh_averages_to_E_strain():
    from ti_swdvib.geometry import rectangle
    mat = ELASTIC
    sim = Simulation(rectangle(0.05, 0.1, 4e-3), mat, effects=("angles",))
    e, X = 1e-4, sim.points
    sim.set_displacements(np.c_[-mat.nu * e * X[:, 0], e * X[:, 1]])
    s = cell_stress(sim)
    A = sim.cal.area
    mean = (s[:, 1] * A).sum() / A.sum() / (mat.E * e)
    print(f"gmsh: area mean syy/(E e) {mean:.4f}, median {np.median(s[:, 1]) / (mat.E * e):.4f}")
    assert abs(mean - 1) < 0.02
    assert abs(np.median(s[:, 1]) / (mat.E * e) - 1) < 0.02


def test_stress_virial_sums_to_the_nodal_force_moment(sim):
    """sum_c A_c t sigma_c = -sum_i x_i (x) f_i exactly, whatever the state (plastic and
    broken bonds included): the cell virials are the internal forces regrouped."""
    rng = np.random.default_rng(1)
    X = sim.points
    u = np.c_[-3e-4 * X[:, 0], 1.5e-3 * X[:, 1]] + 1e-6 * rng.normal(size=X.shape)  # plastic
    set_state(sim, broken={3: 1, 9: 3}, u=u)
    assert sim.bond_states()["eps_p"].max() > 0
    s = cell_stress(sim)
    f = sim.evaluate_forces()  # at the constructed bond states
    x = X + sim.displacements
    At = sim.cal.area * sim.material.thickness
    lhs = (s * At[:, None]).sum(axis=0)
    rhs = -np.array([(x[:, 0] * f[:, 0]).sum(), (x[:, 1] * f[:, 1]).sum(),
                     0.5 * ((x[:, 0] * f[:, 1]).sum() + (x[:, 1] * f[:, 0]).sum())])
    assert np.allclose(lhs, rhs, rtol=1e-9, atol=1e-12 * np.abs(rhs).max())
    assert np.all(s[9] == 0)  # a cell without bonds or corners carries no stress
    set_state(sim)


# ------------------------------------------------------------------------ movies
def test_movie_frames_decode_and_crack_shows(sim, tmp_path):
    path = tmp_path / "movie.mp4"
    r = Renderer(sim, 320, 240, field="damage")
    n = 6
    with MovieWriter(path, fps=10, keep_frames_dir=tmp_path / "frames", gif=True) as mw:
        for k in range(n):
            set_state(sim, broken={c: 3 for c in range(8, 8 + 2 * k)})  # a growing crack
            mw.add(r.frame(caption=dict(scene="test", time=k * 1e-4)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "movie.gif", "movie.mp4"]
    assert len(list((tmp_path / "frames").glob("frame_*.png"))) == n
    frames = [f for f in imageio.get_reader(path, format="FFMPEG")]
    assert len(frames) == n
    assert all(f.shape == (240, 320, 3) for f in frames)
    first, last = frames[0].astype(int), frames[-1].astype(int)
    crack = r.pixel_of(*centroid(sim, 9))      # broken from the second frame on
    intact = r.pixel_of(*centroid(sim, 30))
    assert np.abs(first[crack] - last[crack]).sum() > 300     # light rock -> black crack
    assert last[crack].sum() < 60
    assert np.abs(first[intact] - last[intact]).sum() < 30    # unchanged (codec noise)
    set_state(sim)


def test_movie_is_atomic(tmp_path):
    path = tmp_path / "movie.mp4"
    frame = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(RuntimeError):
        with MovieWriter(path) as mw:
            mw.add(frame)
            raise RuntimeError("run failed")
    assert list(tmp_path.iterdir()) == []      # neither the movie nor its temporary
    with pytest.raises(InputError):
        MovieWriter(path).add(np.zeros((63, 64, 3), np.uint8))


def test_frame_schedule_is_denser_after_the_peak():
    s = FrameSchedule(n_target=240)
    pre = post = 0
    for p in np.linspace(0, 1, 20001):
        # a start-up transient (not a peak), a rise to the peak at p = 0.5, a softening tail
        rise = p / 0.5 + (0.3 * math.exp(-p / 0.005) if p < 0.04 else 0.0)
        stress = rise if p <= 0.5 else max(0.0, 1 - (p - 0.5) / 0.2)
        broken = 0 if p < 0.49 else int(2000 * min(1.0, (p - 0.49) / 0.1))
        if s.due(p, broken, stress, 1.0):
            if broken == 0:
                pre += 1
            else:
                post += 1
        assert s.post == (broken > 0)     # bonds switch it; the transient does not
        if s.post and s.post_frames == 1:
            assert s.sample_factor == 12      # ask 12 x more often after the peak
    print("frames pre", pre, "post", post)
    assert s.n_frames == pre + post
    assert 150 <= s.n_frames <= 450           # 5 - 15 s at 30 fps
    assert post > 2 * pre                     # half the load path, yet denser
    s.due(1.0, 2000, 0.0, 1.0, final=True)    # the last state, once
    assert s.due(1.0, 2000, 0.0, 1.0, final=True) is False
    assert FrameSchedule().due(0.0) is True


def test_frame_schedule_brittle_failure_and_stress_drop():
    """A failure within 0.5 % of the load path still gets frames from the crack growth and
    the load drop; without fracture a sustained stress drop switches to the fine phase."""
    s = FrameSchedule(n_target=240)
    for p in np.linspace(0, 0.6, 3001):
        if s.post:  # the caller asks sample_factor times more often after the peak
            ps = np.linspace(p, p + 0.6 / 3000, s.sample_factor, endpoint=False)
        else:
            ps = [p]
        for q in ps:
            f = min(1.0, max(0.0, (q - 0.5) / 0.005))
            s.due(q, int(300 * f), (q / 0.5) if q < 0.5 else 1 - 0.8 * f)
    print("brittle: frames", s.n_frames, "post", s.post_frames)
    assert s.post_frames >= 60 and 100 <= s.n_frames <= 450
    d = FrameSchedule(n_target=240)
    switch = None
    for p in np.linspace(0, 1, 1001):
        d.due(p, 0, p if p < 0.5 else 1.0 - p)  # load to 0.5, then unload
        if d.post and switch is None:
            switch = p
    assert 0.6 < switch < 0.6045               # 20 % below the peak for 3 calls in a row


# ------------------------------------------------------------------------ ParaView
def test_field_series_reads_back(sim, tmp_path):
    times = [0.0, 1e-4, 2e-4]
    with FieldSeries(tmp_path / "fields") as fs:
        for k, t in enumerate(times):
            set_state(sim, broken={7: 3} if k else None,
                      u=np.c_[np.zeros(sim.n_nodes), 1e-4 * k * sim.points[:, 1]])
            fs.add(sim, t)
    entries = read_pvd(tmp_path / "fields" / "fields.pvd")
    assert [t for t, _ in entries] == times
    n, m = sim.n_nodes, sim.n_cells
    for k, (t, f) in enumerate(entries):
        mesh = meshio.read(f)
        assert mesh.points.shape == (n, 3) and mesh.cells[0].data.shape == (m, 3)
        assert mesh.point_data["displacement"].shape == (n, 3)
        assert mesh.point_data["velocity"].shape == (n, 3)
        assert np.allclose(mesh.point_data["displacement"][:, 1], 1e-4 * k * sim.points[:, 1])
        cd = {name: v[0] for name, v in mesh.cell_data.items()}
        assert {"damage", "plastic_strain", "stress", "max_principal_stress",
                "min_principal_stress", "broken_bonds", "eps_p"} <= set(cd)
        assert cd["damage"].shape == (m,) and cd["stress"].shape == (m, 3)
        assert cd["damage"][7] == (1.0 if k else 0.0)
        assert cd["damage"].sum() == cd["damage"][7]
    assert sorted(p.name for p in (tmp_path / "fields").iterdir()) == \
        ["fields.pvd", "fields_000000.vtu", "fields_000001.vtu", "fields_000002.vtu"]
    set_state(sim)


# ------------------------------------------------------------------------ plots
def test_plots_write_pngs(tmp_path):
    strain = np.r_[np.linspace(0, 2e-4, 50), np.linspace(2e-4, 1e-4, 20),
                   np.linspace(1e-4, 3e-4, 40)]  # a load-unload-reload loop
    stress = 30e9 * np.minimum(strain, 1.5e-4) * np.r_[np.ones(80), np.linspace(1, 0.3, 30)]
    t = np.linspace(0, 1e-3, len(strain))
    h = {"time": t, "strain": strain, "stress": stress, "stored": stress * 1e-7,
         "kinetic": 0 * t, "plastic": t, "fracture": t, "damping": 0 * t, "external": 3 * t,
         "balance_error": 1e-4 * t, "broken_bonds": np.maximum(0, (t - 6e-4) * 1e6)}
    for name, hist in (("ss.png", h), ("ld.png", dict(h, load=stress * 1e-3, deflection=strain))):
        p = stress_strain(hist, tmp_path / name, title="test")
        img = imageio.imread(p)
        assert p.stat().st_size > 5000 and img.ndim == 3 and img.shape[0] > 200
    img = imageio.imread(plot_history(h, tmp_path / "history.png"))
    assert img.shape[1] > 2 * img.shape[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["history.png", "ld.png", "ss.png"]
