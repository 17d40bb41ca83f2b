"""Parameter sweeps (ti_swdvib.sweep): a coarse 3-case dip sweep on the local process pool,
resuming, a failing case, the command line (dry run, bad input), coupled parameters
(--zip) and the same sweep on a Dask LocalCluster."""
import argparse
import json
import math

import numpy as np
import pytest

from ti_swdvib.errors import InputError
from ti_swdvib.sweep import (
    add_parser, case_names, cli_main, parse_grid, parse_zip, plan, read_results, sweep)

#: coarse and quick: ~500 cells, the peak within ~12k-24k steps
COARSE = {"h": 6e-3, "h_tip": 2e-3}
DIPS = [0, 45, 90]
PNG = b"\x89PNG\r\n\x1a\n"


def _cli(argv):
    ap = argparse.ArgumentParser(prog="ti-swdvib")
    add_parser(ap.add_subparsers(dest="command"))
    return cli_main(ap.parse_args(argv))


def _sets(params):
    return [a for k, v in params.items() for a in ("--set", f"{k}={v}")]


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "dip"
    rows = sweep("rock_tension", {"dip": DIPS}, COARSE, out=out, workers=2, progress=False)
    return out, rows


def test_grid_parsing_and_case_names():
    assert parse_grid(["dip=0,15.5,90", "mode=quasi-static,dynamic", "G_F=none,20"]) == \
        {"dip": [0, 15.5, 90], "mode": ["quasi-static", "dynamic"], "G_F": [None, 20]}
    for bad in (["dip"], ["dip=0,,3"], ["dip="], ["1x=3"], ["dip=1", "dip=2"]):
        with pytest.raises(InputError):
            parse_grid(bad)
    assert case_names([{"dip": 0, "h": 0.002}, {"dip": 45.5, "h": 0.002}]) == \
        ["dip=0_h=0.002", "dip=45.5_h=0.002"]
    assert case_names([{}]) == ["default"]
    same = case_names([{"x": 1.0000001}, {"x": 1.0000002}, {"m": "a/b c.msh"}])
    assert len(set(same)) == 3 and same[0].startswith("x=1-") and same[2] == "m=b_c"
    p = plan("rock_tension", {"dip": [0, 30], "h": [4e-3, 2e-3]})
    assert [c["grid"] for c in p["cases"]] == [{"dip": 0, "h": 4e-3}, {"dip": 0, "h": 2e-3},
                                               {"dip": 30, "h": 4e-3}, {"dip": 30, "h": 2e-3}]
    with pytest.raises(InputError, match="dip"):
        plan("rock_tension", {"dip": [0, 200]})
    with pytest.raises(InputError, match="did you mean 'dip'"):
        plan("rock_tension", {"dipp": [0]})
    with pytest.raises(InputError, match="both swept"):
        plan("rock_tension", {"dip": [0]}, {"dip": 3})


def test_dip_sweep_writes_results_and_pictures(local):
    out, rows = local
    assert rows.ran == 3 and rows.skipped == 0 and rows.failed == 0
    assert [r["case"] for r in rows] == ["dip=0", "dip=45", "dip=90"]
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header == ["case", "dip", "h", "h_tip", "status", "peak_stress", "strain_at_peak",
                      "init_angle_tip1", "init_angle_tip2", "energy_balance_error", "cells",
                      "steps", "wall_s", "stop_reason", "error"]
    table = read_results(out / "results.csv")
    assert len(table) == 3
    for r, t in zip(rows, table):
        assert r["status"] == t["status"] == "complete"
        assert t["peak_stress"] == r["peak_stress"] and 1e6 < r["peak_stress"] < 1e7
        assert r["cells"] > 100 and r["steps"] > 1000 and r["wall_s"] > 0
        assert abs(r["energy_balance_error"]) < 0.01 and r["error"] == ""
        s = json.loads((out / r["case"] / "summary.json").read_text())
        assert s["peak_stress"] == r["peak_stress"] and s["params"]["dip"] == float(r["dip"])
        for f in ("history.csv", "mesh.vtu", "final_state.npz", "break_steps.npz", "sweep_case.json"):
            assert (out / r["case"] / f).is_file(), f
    # a horizontal pre-crack starts its cracks near the horizontal, the same at both tips
    h = rows[2]
    assert abs(h["init_angle_tip1"]) < 25 and h["init_angle_tip1"] == pytest.approx(h["init_angle_tip2"], abs=1e-6)
    assert rows[1]["init_angle_tip1"] == pytest.approx(rows[1]["init_angle_tip2"], abs=1e-6)
    for name in ("peak_stress_vs_dip.png", "stress_strain_all.png", "crack_paths.png",
                 "init_angle_vs_dip.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, name
    assert not [p for p in out.rglob(".*")]  # no temporary files left
    z = np.load(out / "dip=90" / "break_steps.npz")
    assert z["first_broken_step"].shape == (rows[2]["cells"],) and (z["first_broken_step"] >= 0).any()


def test_peak_stress_falls_as_the_dip_rises(local):
    """Peak-vs-dip ordering: a pre-crack along the load (dip 0) weakens the specimen least,
    one across it (dip 90) most; and the three peaks pinned."""
    _, rows = local
    peaks = [r["peak_stress"] for r in rows]  # dips 0, 45, 90
    assert peaks[0] > peaks[1] > peaks[2], peaks
    assert peaks[0] > 1.1 * peaks[2], peaks
    # pinned as measured (regularization "cell", fast-math f64: relative 1e-5, a physics
    # change moves them by far more)
    assert peaks == pytest.approx([3.487509e6, 1.768497e6, 1.654507e6], rel=1e-5)


def test_default_rate_is_quasi_static_on_the_coarse_mesh(local):
    """The cheap twin of tests/test_loading_strategy.py (slow, default mesh): the dip-90
    case of the sweep at the default strain rate and the same run four times slower agree
    on the peak within 1 %. Measured: 0.48 % (1.617 vs 1.609 MPa, 520 cells, 8288 vs
    30625 steps)."""
    from ti_swdvib import load_scene
    from ti_swdvib.scene import scene_module
    _, rows = local
    fast = rows[2]
    assert fast["dip"] == 90
    rate = scene_module("rock_tension").PARAMS["strain_rate"][0]
    slow = load_scene("rock_tension", dip=90, strain_rate=rate / 4, quiet=True, **COARSE)
    assert "post-peak drop" in slow.run(progress=False)
    p_slow = slow.summary()["peak_stress"]
    assert abs(fast["peak_stress"] / p_slow - 1) < 0.01, (fast["peak_stress"], p_slow)


def test_rerun_does_nothing_new_and_dry_run_lists_the_cases(local, capsys, tmp_path):
    out, rows = local
    summaries = {r["case"]: (out / r["case"] / "summary.json").stat().st_mtime_ns for r in rows}
    argv = ["sweep", "rock_tension", "--grid", "dip=0,45,90", *_sets(COARSE), "--out", str(out)]
    assert _cli(argv + ["--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "3 cases" in text and text.count("done") == 3 and "0 to run" in text
    assert _cli(argv) == 0
    text = capsys.readouterr().out
    assert "0 cases run, 3 skipped" in text
    assert summaries == {r["case"]: (out / r["case"] / "summary.json").stat().st_mtime_ns for r in rows}
    again = read_results(out / "results.csv")
    assert [t["peak_stress"] for t in again] == [r["peak_stress"] for r in rows]
    assert [t["wall_s"] for t in again] == [r["wall_s"] for r in rows]
    # a dry run on a fresh folder runs and writes nothing
    fresh = tmp_path / "fresh"
    assert _cli(["sweep", "rock_tension", "--grid", "dip=0,15,30,45,60,75,90", "--out", str(fresh),
                 "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "7 cases" in text and "dip=15" in text and text.count("to run") == 8 and not fresh.exists()


def test_bad_parameter_is_one_line_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "bad"
    assert _cli(["sweep", "rock_tension", "--grid", "dip=0,200", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: dip") and "200" in err[0]
    assert _cli(["sweep", "rock_tension", "--grid", "dip=0", "--set", "hh=1", "--out", str(out)]) == 2
    assert "did you mean 'h'" in capsys.readouterr().err
    assert _cli(["sweep", "rock_tension", "--grid", "dip=0", "--executor", "ssh://x", "--out", str(out)]) == 2
    assert _cli(["sweep", "no_such_scene", "--out", str(out)]) == 2
    assert not out.exists()


def test_zip_sweeps_coupled_parameters_with_the_grid(tmp_path, capsys):
    """--zip / zipped=: value i of each list goes into case i; the cases are the product of
    the grid with the zipped tuples; unequal lists are one line naming the parameter."""
    assert parse_zip(["eps_y=1e-3,1.5e-3", "eps_b=3e-3,3.5e-3"]) == \
        {"eps_y": [1e-3, 1.5e-3], "eps_b": [3e-3, 3.5e-3]}
    p = plan("uniaxial_tension", {"alpha": [0, 0.2]},
             zipped={"eps_y": [1e-3, 1.5e-3], "eps_b": [3e-3, 3.5e-3]})
    assert [c["grid"] for c in p["cases"]] == [
        {"alpha": 0, "eps_y": 1e-3, "eps_b": 3e-3}, {"alpha": 0, "eps_y": 1.5e-3, "eps_b": 3.5e-3},
        {"alpha": 0.2, "eps_y": 1e-3, "eps_b": 3e-3}, {"alpha": 0.2, "eps_y": 1.5e-3, "eps_b": 3.5e-3}]
    assert p["swept"] == ["alpha", "eps_y", "eps_b"] and p["axes"] == [["alpha"], ["eps_y", "eps_b"]]
    assert p["cases"][1]["full"]["eps_b"] == 3.5e-3 and p["cases"][1]["full"]["alpha"] == 0
    two = plan("uniaxial_tension", zipped=[{"eps_y": [1e-3, 2e-3], "eps_b": [3e-3, 4e-3]},
                                           {"alpha": [0.1, 0.3], "nu": [0.2, 0.25]}])
    assert len(two["cases"]) == 4
    assert two["cases"][1]["grid"] == {"eps_y": 1e-3, "eps_b": 3e-3, "alpha": 0.3, "nu": 0.25}
    out = tmp_path / "bad"
    assert _cli(["sweep", "uniaxial_tension", "--zip", "eps_y=1e-3,1.5e-3", "eps_b=3e-3",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: eps_b: --zip lists must have the same "
                                               "length") and "eps_y has 2" in err[0], err
    for bad, msg in ((["--zip", "eps_y=1e-3", "eps_b=3e-3", "--grid", "eps_y=2e-3"], "swept twice"),
                     (["--zip", "eps_y=1e-3,1e-3", "eps_b=3e-3,3e-3"], "given twice"),
                     (["--zip", "eps_y=1e-3", "eps_b=3e-3", "--set", "eps_b=4e-3"], "both swept"),
                     (["--zip", "eps_yy=1e-3"], "did you mean 'eps_y'"),
                     (["--zip", "eps_y"], "--zip: expected key=v1,v2")):
        assert _cli(["sweep", "uniaxial_tension", *bad, "--out", str(out)]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (bad, err)
    assert not out.exists()
    with pytest.raises(InputError, match="^eps_b: --zip lists"):
        sweep("uniaxial_tension", zipped={"eps_y": [1e-3, 2e-3], "eps_b": [3e-3]}, out=out)


def test_zipped_cases_run_with_their_parameters(tmp_path, capsys):
    """A coarse zipped sweep from the command line (eps_b = eps_y + 2e-3, as in Fig. 2b),
    times a one-value grid: each case runs with its pair, and the pair changes the
    response."""
    out = tmp_path / "zip"
    argv = ["sweep", "uniaxial_tension", "--zip", "eps_y=2e-4,3e-4", "eps_b=2.2e-3,2.3e-3",
            "--grid", "alpha=0.2", "--set", "h=8e-3", "--set", "strain_max=4e-4",
            "--workers", "2", "--quiet", "--out", str(out)]
    assert _cli(argv) == 0
    table = read_results(out / "results.csv")
    assert [t["case"] for t in table] == ["alpha=0.2_eps_y=0.0002_eps_b=0.0022",
                                          "alpha=0.2_eps_y=0.0003_eps_b=0.0023"]
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["case", "alpha", "eps_y", "eps_b", "h", "strain_max"]
    for t, (ey, eb) in zip(table, [(2e-4, 2.2e-3), (3e-4, 2.3e-3)]):
        assert t["status"] == "complete" and (t["alpha"], t["eps_y"], t["eps_b"]) == (0.2, ey, eb)
        s = json.loads((out / t["case"] / "summary.json").read_text())
        assert (s["params"]["alpha"], s["params"]["eps_y"], s["params"]["eps_b"]) == (0.2, ey, eb)
        assert (s["material"]["eps_y"], s["material"]["eps_b"]) == (ey, eb)
        assert s["peak_stress"] == t["peak_stress"]
    # yielding earlier, the lower pair carries less stress at the same strain
    assert table[0]["peak_stress"] < 0.9 * table[1]["peak_stress"]
    sj = json.loads((out / "sweep.json").read_text())
    assert sj["zip"] == [{"eps_y": [2e-4, 3e-4], "eps_b": [2.2e-3, 2.3e-3]}]
    assert sj["grid"] == {"alpha": [0.2]}
    for name in ("peak_stress_vs_alpha.png", "stress_strain_all.png"):
        assert (out / name).read_bytes()[:8] == PNG, name
    assert _cli([*argv[:-2], "--out", str(out), "--dry-run"]) == 0  # resumable: both done
    text = capsys.readouterr().out
    assert "2 cases" in text and text.count("done") == 2 and "0 to run" in text


def test_failing_case_is_recorded_and_the_others_finish(tmp_path):
    out = tmp_path / "fail"
    missing = str(tmp_path / "missing.msh")  # passes validation (a path), fails the build
    grid = {"mesh": [None, missing]}
    fixed = {"h": 8e-3, "strain_max": 4e-4}
    rows = sweep("uniaxial_tension", grid, fixed, out=out, workers=1, progress=False)
    ok, bad = rows
    assert ok["status"] == "complete" and ok["peak_stress"] > 0
    assert bad["status"] == "failed" and "MeshError" in bad["error"] and "missing.msh" in bad["error"]
    assert math.isnan(bad["peak_stress"]) and rows.failed == 1
    s = json.loads((out / bad["case"] / "summary.json").read_text())
    assert s["status"] == "failed"
    table = read_results(out / "results.csv")
    assert [t["status"] for t in table] == ["complete", "failed"]
    # one long-lived worker ran both cases, one after the other
    pids = {json.loads((out / r["case"] / "sweep_case.json").read_text())["pid"] for r in rows}
    assert len(pids) == 1
    # rerun: the failed case runs again (and fails again), the finished one is skipped
    again = sweep("uniaxial_tension", grid, fixed, out=out, workers=1, progress=False)
    assert again.ran == 1 and again.skipped == 1 and again[0]["peak_stress"] == ok["peak_stress"]
    assert again[1]["status"] == "failed"


def test_dask_local_cluster_gives_the_same_bits(local, tmp_path):
    import distributed  # a test dependency (the test extra): fails, not skips, without it
    _, rows = local
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        drows = sweep("rock_tension", {"dip": DIPS}, COARSE, out=tmp_path / "dask",
                      executor=address, threads=1, progress=False)
    assert drows.ran == 3 and drows.failed == 0
    for a, b in zip(rows, drows):
        assert a["case"] == b["case"]
        assert a["peak_stress"] == b["peak_stress"]  # bitwise: runs are deterministic
        assert a["strain_at_peak"] == b["strain_at_peak"] and a["steps"] == b["steps"]
        for k in ("init_angle_tip1", "init_angle_tip2"):
            assert a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k]))
    rec = json.loads((tmp_path / "dask" / "dip=45" / "sweep_case.json").read_text())
    assert rec["status"] == "complete" and rec["threads"] == 1


def test_the_fig2_commands_of_the_docs_parse(capsys, tmp_path):
    """Every sweep command in docs/sensitivity.md (the paper's Fig. 2 study) parses and
    lists its cases, eps_b = eps_y + 2e-3 in each case of Fig. 2b."""
    import shlex
    from pathlib import Path
    doc = Path(__file__).resolve().parent.parent / "docs" / "sensitivity.md"
    commands = [shlex.split(line.strip())[1:] for line in doc.read_text().splitlines()
                if line.strip().startswith("ti-swdvib sweep ")]
    assert len(commands) >= 3
    for argv in commands:
        argv = argv[:argv.index("--out")] + ["--out", str(tmp_path / argv[argv.index("--out") + 1])]
        assert _cli(argv + ["--dry-run"]) == 0, argv
        assert "to run" in capsys.readouterr().out
    b = plan("uniaxial_tension", params={"alpha": 0.2},
             zipped=parse_zip([a for a in commands[0] if a.startswith("eps_")]))
    assert len(b["cases"]) == 4
    for c in b["cases"]:
        assert c["full"]["eps_b"] == pytest.approx(c["full"]["eps_y"] + 2e-3, rel=1e-12)
    assert not any(tmp_path.iterdir())  # a dry run writes nothing
