"""ti-swdvib command line: run writes the output contract; bad input exits 2 with one line."""
import json

import numpy as np
import pytest

from ti_swdvib import __version__
from ti_swdvib.cli import main, slug
from ti_swdvib.output import read_csv
from ti_swdvib.params import parse_value
from ti_swdvib.runner import BASE_COLUMNS


def test_parse_value_is_data_not_code():
    assert parse_value("3") == 3 and isinstance(parse_value("3"), int)
    assert parse_value("2e-3") == 2e-3 and parse_value("-1.5") == -1.5
    assert parse_value("true") is True and parse_value("False") is False
    assert parse_value("none") is None
    assert parse_value("__import__('os')") == "__import__('os')"
    assert parse_value("quasi-static") == "quasi-static"
    assert slug({"h": 0.002, "case": 2}) == "h=0.002_case=2"


def test_run_writes_the_output_contract(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "uniaxial_tension", "--set", "h=8e-3", "--set", "strain_max=4e-4",
               "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert str(out) in text and "peak_stress" in text
    for f in ("history.csv", "history_units.json", "summary.json", "mesh.vtu", "final_state.npz"):
        assert (out / f).is_file(), f
    h = read_csv(out / "history.csv")
    assert list(h)[:len(BASE_COLUMNS)] == list(BASE_COLUMNS) and "lateral_strain" in h
    units = json.loads((out / "history_units.json").read_text())
    assert units["stress"] == "Pa" and units["time"] == "s" and set(units) == set(h)
    s = json.loads((out / "summary.json").read_text())
    for k in ("scene", "params", "material", "effects", "nodes", "cells", "dt", "critical_dt",
              "steps", "peak_stress", "strain_at_peak", "stop_reason", "energy_balance_error",
              "timing", "versions", "status"):
        assert k in s, k
    assert s["status"] == "complete" and s["params"]["h"] == 8e-3
    assert set(s["timing"]) >= {"compile_s", "run_s", "cell_steps_per_s"}
    assert set(s["versions"]) == {"ti_swdvib", "taichi", "numpy", "python"}
    assert h["strain"][-1] >= 4e-4 and np.all(np.diff(h["step"]) > 0)
    z = np.load(out / "final_state.npz")
    assert set(z.files) == {"displacements", "velocities", "eps_p", "bond_alive", "corner_alive",
                            "damage"}
    assert z["displacements"].shape == (s["nodes"], 2) and z["damage"].shape == (s["cells"],)
    assert not list(out.glob(".*"))  # no temporary files left


def test_failed_run_is_marked_failed(tmp_path):
    from ti_swdvib import load_scene
    run = load_scene("uniaxial_tension", h=0.02, quiet=True)

    def boom(n):
        raise RuntimeError("simulated failure")
    run.sim.step = boom
    with pytest.raises(RuntimeError):
        run.run(progress=False)
    run.write(tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "failed" and "simulated failure" in s["stop_reason"]


@pytest.mark.parametrize("argv, field", [
    (["run", "uniaxial_tension", "--set", "strain_rat=1"], "strain_rat: unknown parameter; did you mean"),
    (["run", "uniaxial_tension", "--set", "nu=0.5"], "nu: must be in"),
    (["run", "uniaxial_tension", "--set", "h=abc"], "h: must be a number"),
    (["run", "uniaxial_tension", "--set", "h"], "--set: expected key=value"),
    (["run", "no_such_scene"], "scene: unknown scene"),
    (["run", "uniaxial_tension", "--set", "mesh=/nonexistent.msh"], "mesh: cannot read"),
])
def test_bad_input_exits_2_with_one_line(argv, field, capsys, tmp_path):
    rc = main(argv + ["--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err


def test_scenes_lists_parameters(capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    for name in ("rock_tension", "three_point_bending", "precracked_plate", "uniaxial_tension"):
        assert name in out
    assert "strain_rate = " in out and "[1/s]" in out


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and __version__ in capsys.readouterr().out


#: the layers of the command and scene code, top down; every other module of the package
#: (simulation, physics, output, plots, render, ...) lies below them all
LAYERS = {"cli": 4, "sweep": 3, "bench": 3, "convergence": 3, "runner": 2, "scene": 1,
          "params": 0}


def _imports(path):
    """The ti_swdvib modules a file imports, anywhere in it (function level included)."""
    import ast
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 1:
                names = [mod] if mod else [a.name for a in node.names]
            elif mod == "ti_swdvib" or mod.startswith("ti_swdvib."):
                names = [mod[len("ti_swdvib."):]] if "." in mod else [a.name for a in node.names]
            else:
                continue
            out.update(n.split(".")[0] for n in names)
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names
                       if a.name.startswith("ti_swdvib."))
    return out


def test_nothing_imports_upward():
    """cli -> sweep/bench -> runner -> scene -> params, everything else below them; scene
    files use the runner (their ``__main__``), scene and params, never the commands."""
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    below = -1
    for path in sorted((root / "ti_swdvib").rglob("*.py")):
        name = path.stem if path.parent.name == "ti_swdvib" else path.parent.name
        if name == "__init__":
            continue
        mine = LAYERS.get(name, below)
        for dep in _imports(path):
            assert LAYERS.get(dep, below) <= mine, f"{path.name} imports {dep} (a layer above)"
    for path in sorted((root / "scenes").glob("*.py")):
        deps = _imports(path)
        assert not deps & {"cli", "sweep", "bench", "convergence"}, (path.name, deps)
        assert "runner" in deps, path.name  # python scenes/NAME.py runs through runner.main


def test_atomic_path_replaces_whole_files_only(tmp_path):
    """output.atomic_path, the one way files are replaced: a block that fails leaves the
    old file and no temporary; one that ends puts the new file in place, readable."""
    import os

    from ti_swdvib.output import atomic_path, write_text_atomic
    target = tmp_path / "sub" / "a.txt"
    write_text_atomic(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.endswith(".txt") and os.path.dirname(tmp) == str(target.parent)
            open(tmp, "w").write("half")
            raise RuntimeError("writer died")
    assert target.read_text() == "old" and sorted(os.listdir(target.parent)) == ["a.txt"]
    with atomic_path(target, suffix=".tmp.txt") as tmp:
        open(tmp, "w").write("new")
    assert target.read_text() == "new" and sorted(os.listdir(target.parent)) == ["a.txt"]
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask  # as the umask allows, not 0600
