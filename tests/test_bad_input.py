"""Bad input: exit status 2, one line on stderr naming the field and what is allowed, no
traceback, and nothing written that looks like a finished run."""
import json

import meshio
import numpy as np
import pytest

from ti_swdvib.cli import main


def _check(capsys, args, field, out=None, code=2):
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    err = capsys.readouterr().err.strip()
    assert rc == code, (args, rc, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and field in err, (field, err)
    if out is not None:
        assert not (out / "summary.json").exists()
    return err


def _run(tmp_path, scene, *sets, extra=()):
    out = tmp_path / "out"
    args = ["run", scene, "--quiet", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    return args + list(extra), out


CASES = [
    # (scene, --set values, field the message must name)
    ("rock_tension", ["dip=abc"], "dip"),                      # wrong type
    ("rock_tension", ["dip=200"], "dip"),                      # out of range
    ("rock_tension", ["dipp=45"], "dip"),                      # unknown name, nearest suggested
    ("rock_tension", ["h=0"], "h"),
    ("rock_tension", ["h=-1e-3"], "h"),
    ("rock_tension", ["h=1e-3mm"], "h"),                       # non-numeric
    ("rock_tension", ["nu=0.4"], "nu"),                        # beyond the plane-stress limit
    ("rock_tension", ["eps_b=1e-4"], "eps_b"),                 # eps_b < eps_y
    ("rock_tension", ["alpha=1.5"], "alpha"),
    ("rock_tension", ["G_F=-1"], "G_F"),
    ("rock_tension", ["E=0"], "E"),
    ("rock_tension", ["rho=-2700"], "rho"),
    ("rock_tension", ["crack_length=0.2"], "crack"),           # pre-crack outside the specimen
    ("rock_tension", ["crack_width=0.02"], "crack_width"),     # slit wider than the crack is long
    ("rock_tension", ["mode=fast"], "mode"),                   # not a choice
    ("rock_tension", ["strain_rate=0"], "strain_rate"),
    ("rock_tension", ["drop=2"], "drop"),
    ("rock_tension", ["dip=__import__('os').getcwd()"], "dip"),  # data, never evaluated
    ("three_point_bending", ["case=3"], "case"),
    ("three_point_bending", ["notch_depth=0.08"], "notch"),    # deeper than the beam
    ("three_point_bending", ["notch_segments=1"], "notch_segments"),  # not a polygon
    ("uniaxial_tension", ["eps_y=-1e-3"], "eps_y"),
    ("precracked_plate", ["nu=0.5"], "nu"),
]


@pytest.mark.parametrize("scene,sets,field", CASES, ids=[f"{c[0]}:{c[1][0]}" for c in CASES])
def test_bad_scene_parameter(tmp_path, capsys, scene, sets, field):
    args, out = _run(tmp_path, scene, *sets)
    _check(capsys, args, field, out)


def _mesh_case(tmp_path, capsys, path, field="mesh"):
    args, out = _run(tmp_path, "uniaxial_tension", f"mesh={path}")
    return _check(capsys, args, field, out)


def test_mesh_file_missing(tmp_path, capsys):
    _mesh_case(tmp_path, capsys, tmp_path / "nope.msh")


def test_mesh_file_empty(tmp_path, capsys):
    p = tmp_path / "empty.msh"
    p.write_text("")
    _mesh_case(tmp_path, capsys, p)


def test_mesh_file_unreadable(tmp_path, capsys):
    p = tmp_path / "garbage.vtu"
    p.write_bytes(b"\x00\x01 not a mesh \xff" * 50)
    _mesh_case(tmp_path, capsys, p)


def test_mesh_file_not_triangles(tmp_path, capsys):
    p = tmp_path / "quads.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    meshio.write(p, meshio.Mesh(pts, [("quad", np.array([[0, 1, 2, 3]]))]))
    err = _mesh_case(tmp_path, capsys, p)
    assert "quad" in err


def test_mesh_file_degenerate(tmp_path, capsys):
    p = tmp_path / "flat.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float)
    meshio.write(p, meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2], [0, 1, 3]]))]))
    err = _mesh_case(tmp_path, capsys, p)
    assert "degenerate" in err


def test_mesh_file_duplicate_nodes(tmp_path, capsys):
    p = tmp_path / "dup.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0]], float)
    meshio.write(p, meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2], [3, 4, 2]]))]))
    err = _mesh_case(tmp_path, capsys, p)
    assert "coincident nodes" in err


def test_unknown_scene_suggests_nearest(capsys):
    err = _check(capsys, ["run", "rock_tensoin"], "scene")
    assert "rock_tension" in err


@pytest.mark.parametrize("item,field", [("h", "--set"), ("1h=3", "--set"), ("=3", "--set")])
def test_malformed_set(tmp_path, capsys, item, field):
    _check(capsys, ["run", "rock_tension", "--set", item, "--out", str(tmp_path / "o")], field)


def test_out_folder_of_another_scene(tmp_path, capsys):
    out = tmp_path / "shared"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"scene": "three_point_bending", "params": {}}))
    _check(capsys, ["run", "uniaxial_tension", "--out", str(out)], "--out")
    assert not (out / "summary.json").exists()


def test_out_folder_not_empty_and_not_a_run(tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    _check(capsys, ["run", "uniaxial_tension", "--out", str(out)], "--out")
    assert (out / "thesis.tex").read_text() == "precious"


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    _check(capsys, ["run", "uniaxial_tension", "--out", str(f)], "--out")


@pytest.mark.parametrize("extra,field", [
    (["--checkpoint-every", "-5"], "--checkpoint-every"),
    (["--checkpoint-every", "often"], "--checkpoint-every"),
    (["--magnify", "-1"], "--magnify"),
    (["--frames"], "--frames"),
    (["--precision", "f16"], "--precision"),
    (["--arch", "tpu"], "--arch"),
])
def test_bad_options(tmp_path, capsys, extra, field):
    args, out = _run(tmp_path, "uniaxial_tension", extra=extra)
    _check(capsys, args, field, out)


def test_an_arch_the_machine_lacks(tmp_path, capsys):
    """--arch cuda (or vulkan) where there is no such device: one line naming arch, exit 2,
    no run folder (not argparse's check: the arch is a valid name)."""
    from test_pool import _absent_arch
    absent = _absent_arch()
    if absent is None:
        pytest.skip("this machine has every arch Taichi offers here")
    args, out = _run(tmp_path, "uniaxial_tension", extra=["--arch", absent])
    err = _check(capsys, args, "arch", out)
    assert absent in err and not out.exists()


def test_resume_without_a_run(tmp_path, capsys):
    _check(capsys, ["resume", str(tmp_path)], "dir")


def test_sweep_bad_grid(tmp_path, capsys):
    _check(capsys, ["sweep", "rock_tension", "--grid", "dip=", "--out", str(tmp_path / "s")],
           "--grid")
    _check(capsys, ["sweep", "rock_tension", "--grid", "dip=0,400", "--out", str(tmp_path / "s")],
           "dip")
    assert not (tmp_path / "s" / "results.csv").exists()
