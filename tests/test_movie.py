"""Movies, pictures and ParaView series of real runs through the CLI and the runner."""
import json

import imageio.v2 as iio
import meshio
import numpy as np
import pytest

from ti_swdvib.cli import main
from ti_swdvib.fields import read_pvd


@pytest.fixture(scope="module")
def movie_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("movie") / "run"
    code = main(["run", "rock_tension", "--set", "h=4e-3", "--set", "h_tip=1.5e-3", "--movie",
                 "--fields", "--quiet", "--out", str(out)])
    assert code == 0
    return out


def test_movie_decodes_with_expected_frames(movie_run):
    s = json.loads((movie_run / "summary.json").read_text())
    r = iio.get_reader(str(movie_run / "movie.mp4"))
    n = r.count_frames()
    frames = s["timing"]["movie_frames"]
    assert n == frames + 23  # the last frame is held for one second at 24 fps
    assert 5 <= n / 24 <= 15  # a 5-15 s movie of a run to failure
    first, last = r.get_data(0), r.get_data(n - 1)
    assert first.shape == (720, 1280, 3) and last.shape == first.shape
    # the crack (black cells) appears during the run: many more dark pixels at the end
    dark = lambda im: int((im.max(axis=2) < 40).sum())  # noqa: E731
    assert dark(last) > dark(first) + 500
    assert s["timing"]["render_s"] > 0  # booked; how long it takes is not a test's business


def test_pictures_and_field_series(movie_run):
    for name in ("final.png", "stress_strain.png"):
        im = iio.imread(movie_run / name)
        assert im.ndim == 3 and im.shape[0] > 100
    series = read_pvd(movie_run / "fields" / "fields.pvd")
    assert len(series) >= 3
    t_last, vtu = series[-1]
    m = meshio.read(vtu)
    assert m.point_data["displacement"].shape[1] == 3
    assert set(("damage", "plastic_strain", "stress")) <= set(m.cell_data)
    assert np.max(m.cell_data["damage"][0]) > 0.5  # the crack is in the last state


def test_interactive_render_and_plot(tmp_path):
    from ti_swdvib import load_scene
    run = load_scene("uniaxial_tension", h=6e-3, quiet=True)
    run.run(until={"strain": 5e-4}, progress=False)
    img = run.render(tmp_path / "frame.png", field="stress")
    assert img.shape == (720, 1280, 3)
    run.plot_history(tmp_path / "history.png")
    assert (tmp_path / "history.png").stat().st_size > 10_000
    run.run(until={"strain": 1e-3}, progress=False)  # and continue
    assert run.history["strain"][-1] >= 1e-3
