"""The picture of a run (ti_swdvib.frames) and the notebook hooks of SceneRun and
Simulation: called directly, no Jupyter needed."""
import io
import sys

import numpy as np
import pytest
from meshes import grid
from PIL import Image

from ti_swdvib import Material, load_scene
from ti_swdvib.frames import SceneFrames, changed_params, nice_ceil, panel_fields, scene_title
from ti_swdvib.simulation import Simulation

RED = np.array((214, 39, 40))  # tab:red, the current point


@pytest.fixture(scope="module")
def run():
    r = load_scene("uniaxial_tension", h=6e-3, quiet=True)
    r.run(until={"strain": 4e-4}, progress=False)
    return r


def decode(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def red_pixels(img):
    return np.argwhere(np.abs(img.astype(int) - RED).sum(axis=2) < 40)


def test_nice_ceil_and_titles(run):
    assert [nice_ceil(v) for v in (0.93, 1.0, 1.01, 2.7e-4, 7.9)] == [1.0, 1.0, 1.2, 3e-4, 8.0]
    assert scene_title(run.scene)[0].isupper()
    assert "uniaxial" in scene_title(run.scene).lower()
    assert changed_params(run.scene) == "h = 6 mm"          # only what differs from the file
    assert panel_fields(run.sim) == ("damage", "stress")
    assert panel_fields(run.sim, "plastic") == ("plastic", "stress")


def test_run_picture_fills_the_frame_and_the_point_moves(run):
    img = run.render()
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    sf = run.frames()
    assert sf.arrangement == "row"                    # a tall specimen: panels side by side
    # the specimen panels: the 40 x 80 mm specimen spans most of the frame's height
    px, py = sf.panels[0]
    panel = img[py:py + sf.ph, px:px + sf.pw - sf.renderers[0].bar_band]
    rows = np.nonzero((panel != 255).any(axis=(1, 2)))[0]
    assert rows.max() - rows.min() > 0.8 * 720
    # ... and the whole frame is far from the quarter it used to fill
    assert (img != 255).any(axis=2).mean() > 0.4
    x0, y0, cw, ch = sf.curve_box
    assert x0 >= 2 * sf.pw - 2 and cw >= 0.3 * 1280
    # the current point (red) sits at the current (strain, stress) of the curve, and moves
    # along it: a movie's frames (running limits) of the history so far
    mf = run.frames(autorange="running")
    rows = run.rows
    seen = []
    for k in (len(rows) // 3, len(rows)):
        img = mf.frame(rows=rows[:k])
        dot = red_pixels(img[y0:y0 + ch, x0:x0 + cw])
        ax = mf.curve_axes
        px_, py_ = ax.transData.transform((rows[k - 1]["strain"], rows[k - 1]["stress"] * 1e-6))
        want = np.array([ch - py_, px_])                # (row, column) in the panel
        got = dot.mean(axis=0)
        assert np.abs(got - want).max() < 3, (got, want)
        seen.append(got)
    assert np.abs(seen[1] - seen[0]).max() > 5


def test_wide_specimen_stacks_the_panels():
    sim = Simulation(grid(8, 2, 0.2, 0.05), Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3))
    sf = SceneFrames(sim, 1280, 720, curve=False)
    assert sf.arrangement == "column"
    img = sf.frame(caption="a beam")
    assert img.shape == (720, 1280, 3)


def test_notebook_hooks_of_a_run(run, tmp_path):
    png = run._repr_png_()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert decode(png).shape == (720, 1280, 3)
    line = repr(run)
    assert "\n" not in line and line.startswith("SceneRun('uniaxial_tension'")
    assert "strain=" in line and "MPa" in line and "status='complete'" in line
    # the picture to a file is the same picture
    img = run.render(tmp_path / "now.png")
    assert np.array_equal(np.asarray(Image.open(tmp_path / "now.png").convert("RGB")), img)
    # one field alone, as before
    assert run.render(field="stress").shape == (720, 1280, 3)


def test_history_as_a_table(run):
    from matplotlib.figure import Figure
    fig = run.plot_history()
    assert isinstance(fig, Figure) and len(fig.axes) >= 3
    h = run.history
    n = len(h["step"])
    assert all(isinstance(v, np.ndarray) and v.shape == (n,) for v in h.values())
    import pandas as pd  # a test dependency
    df = pd.DataFrame(run.history)                    # one call
    assert list(df.columns) == run.columns and len(df) == n
    df2 = run.dataframe()
    assert df2.equals(df) and df2.attrs["units"]["stress"] == "Pa"


def test_dataframe_without_pandas_says_what_to_do(run, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas -> ImportError
    with pytest.raises(ImportError, match="needs pandas.*pip install pandas"):
        run.dataframe()


def test_notebook_hooks_of_a_simulation():
    sim = Simulation(grid(4, 8, 0.04, 0.08), Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=2e-3))
    sim.fix(lambda x, y: y == y.min(), "y")
    from ti_swdvib import Velocity
    sim.prescribe(lambda x, y: y == y.max(), Velocity(0.05), components="y")
    sim.step(200)
    img = sim.render()
    assert img.shape == (720, 1280, 3) and img.dtype == np.uint8
    assert decode(sim._repr_png_()).shape == (720, 1280, 3)
    assert sim.render(field="displacement", width=320, height=240).shape == (240, 320, 3)
    line = repr(sim)
    assert line.startswith("Simulation(64 cells, step 200") and "\n" not in line


def test_readme_notebook_loop(tmp_path):
    """The README's notebook loop, on a coarse mesh: build, step to a strain, look, change
    the loading, continue, save."""
    import ti_swdvib as tsw

    run = tsw.load_scene("rock_tension", dip=45, h=4e-3, h_tip=1.5e-3, quiet=True)
    run.run(until={"strain": 2e-4}, progress=False)     # step to a strain
    assert decode(run._repr_png_()).shape == (720, 1280, 3)   # look: what Jupyter shows
    assert "strain=" in repr(run)
    # change the loading: from here the top moves 4 x slower
    top = run.groups["top"]
    nodes = run.sim.groups[top]["nodes"]
    rate = run.scene.loading["rate"]
    run.groups["top"] = run.sim.prescribe(nodes, tsw.Velocity(rate / 4, t0=run.sim.time),
                                          components="y")
    t0, e0 = run.sim.time, run.history["strain"][-1]
    run.run(until={"strain": 3e-4}, progress=False)     # continue
    h = run.history
    de_dt = (h["strain"][-1] - e0) / (run.sim.time - t0)
    assert de_dt == pytest.approx(rate / 4 / run.scene.params["height"], rel=0.02)
    assert h["stress"][-1] > h["stress"][h["strain"] <= e0][-1]   # still loading
    run.write(tmp_path / "rt")                           # save
    for f in ("history.csv", "summary.json", "final.png", "stress_strain.png", "mesh.vtu"):
        assert (tmp_path / "rt" / f).is_file(), f
