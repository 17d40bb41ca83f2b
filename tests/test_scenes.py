"""The four paper scenes at coarse resolution: scalars they must reproduce."""
import math

import numpy as np
import pytest

from ti_swdvib import InputError, load_scene
from ti_swdvib.params import validate
from ti_swdvib.scene import scene_module

SCENES = ("uniaxial_tension", "rock_tension", "three_point_bending", "precracked_plate")


def build(name, **params):
    return scene_module(name).build(**params)


@pytest.mark.parametrize("name", SCENES)
def test_scene_files_document_every_parameter(name):
    mod = scene_module(name)
    for pname, (default, unit, help_, spec) in mod.PARAMS.items():
        assert f"{pname}:" in mod.__doc__, pname
        assert unit and help_
        spec.check(pname, default)  # the default is allowed


def test_minimal_effects():
    assert "fracture" not in build("precracked_plate", h=0.02, h_tip=0.005).effects
    assert "fracture" not in build("uniaxial_tension", h=0.02, eps_b=math.inf).effects
    dyn = build("uniaxial_tension", h=0.02, mode="dynamic")
    assert "damping" not in dyn.effects and dyn.damping == 0
    qs = build("rock_tension", h=0.01, h_tip=0.005)
    assert set(qs.effects) == {"angles", "plasticity", "fracture", "damping"} and qs.damping > 0


def test_parameter_errors_name_the_field():
    with pytest.raises(InputError, match="did you mean 'strain_rate'"):
        load_scene("uniaxial_tension", strain_rat=1.0)
    with pytest.raises(InputError, match=r"^nu: must be in"):
        load_scene("uniaxial_tension", nu=0.45)
    with pytest.raises(InputError, match=r"^h: must be a number"):
        load_scene("uniaxial_tension", h="fine")
    with pytest.raises(InputError, match=r"^case: must be one of 1, 2"):
        load_scene("three_point_bending", case=3)
    with pytest.raises(InputError, match=r"^scene: unknown scene 'rock_tensio'; did you mean"):
        load_scene("rock_tensio")
    assert validate(scene_module("three_point_bending").PARAMS, {"case": 2.0})["case"] == 2


def test_uniaxial_tension_elastic_slope_and_poisson():
    run = load_scene("uniaxial_tension", h=6e-3, quiet=True)
    assert "damping" in run.sim.effects.names
    run.run(until={"strain": 6e-4}, progress=False)
    h = run.history
    m = (h["strain"] > 1e-4) & (h["strain"] < 6e-4)
    E = np.polyfit(h["strain"][m], h["stress"][m], 1)[0]
    nu = -np.polyfit(h["strain"][m], h["lateral_strain"][m], 1)[0]
    assert abs(E / 30e9 - 1) < 0.03
    assert abs(nu - 0.2) < 0.03
    # continue the same run to a later target
    run.run(until={"steps": run.sim.n_steps + 100}, progress=False)
    assert run.history["step"][-1] == run.sim.n_steps
    assert run.summary()["energy_balance_error"] < 0.02


def test_uniaxial_tension_on_a_mesh_file(tmp_path):
    from ti_swdvib.geometry import rectangle
    path = tmp_path / "strip.vtu"
    rectangle(0.02, 0.04, 4e-3).write(path)
    run = load_scene("uniaxial_tension", mesh=str(path), quiet=True)
    run.run(until={"steps": 300}, progress=False)
    s = run.summary()
    assert s["cells"] == run.scene.mesh.n_cells and s["steps"] >= 300
    assert run.history["stress"][-1] > 0 and run.history["lateral_strain"][-1] < 0


def test_rock_tension_dip90_peak_and_post_peak_drop():
    run = load_scene("rock_tension", h=4e-3, h_tip=1e-3, refine_radius=2e-3, strain_rate=0.2,
                     quiet=True)
    reason = run.run(progress=False)
    s = run.summary()
    assert "post-peak drop" in reason, reason
    h = run.history
    assert 1e6 < s["peak_stress"] < 5.17e9 * 8.67e-4
    assert h["stress"][-1] < 0.2 * s["peak_stress"] and s["broken_bonds"] > 0
    assert s["crack_band_cells"] == 0 and s["energy_balance_error"] < 0.02


def test_precracked_plate_residual_strain_matches_the_bonds():
    """Measured: residual strain +2.2 % from what the bonds' plastic strains give."""
    run = load_scene("precracked_plate", h=8e-3, h_tip=2e-3, quiet=True)
    assert "fracture" not in run.sim.effects.names
    assert run.run(progress=False) == "load path complete"
    s = run.summary()
    assert s["residual_strain"] > 0
    assert abs(s["residual_strain"] / s["residual_strain_bonds"] - 1) < 0.05
    assert s["energy_balance_error"] < 0.02


@pytest.mark.parametrize("notch_tip, pin", [("round", 114676.4), ("square", 135198.2)])
def test_three_point_bending_case2_coarse(notch_tip, pin):
    """Measured, regularization cell; the round notch is the default, its half circle in 8
    segments (114708.4 N before stop 16, 114713.0 N once the criteria read the strain from
    the bonds' Green strains, the same strain rounded otherwise, 114676.4 N with A^-1 T^-1
    kept in f32: this beam's crack grows dynamically over the last samples before its
    snap, where a rounding-level change in when one cell starts to soften is amplified,
    -1.1 % in the load two samples before the peak; the bench's Case II beam at h_tip
    0.6 mm moved by 4e-11; 103341.6 N with the arc meshed at h_tip, as before;
    with onset "local" then: 122669.3 N round, 127955.6 N square; square: 132935 N with the
    Cauchy-Born calibration and bond flow). Pinned to 2e-4, not tighter: the same code gave
    135198.2 N (square) on a Zen 4 EPYC and 135200.47 N (+1.7e-5) on a Zen 3 one without
    AVX-512, where numpy's arctan2 and cos take another code path and round otherwise
    (tests/test_tet.py), and this beam amplifies such roundings (above); the changes to the
    physics above moved it by 1.7-7 %."""
    run = load_scene("three_point_bending", case=2, h=10e-3, h_tip=0.6e-3, drop=0.7, quiet=True,
                     notch_tip=notch_tip)
    reason = run.run(progress=False)
    s = run.summary()
    assert "post-peak drop" in reason
    assert s["ligament_cells_over_crack_band_limit"] == 0
    assert s["deflection_at_peak"] > 0
    assert s["peak_load"] == pytest.approx(pin, rel=2e-4)
    assert set(("load", "deflection")) <= set(run.history)


def test_a_scene_file_runs_as_a_script(capsys):
    """``python scenes/NAME.py KEY=VALUE ...`` (or ``--set KEY=VALUE``) runs the scene
    through ti_swdvib.runner.main and prints its summary; bad input is one line, status 2."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from ti_swdvib.runner import main
    path = Path(scene_module("uniaxial_tension").__file__)
    assert main(path, ["--set", "hh=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: hh: unknown parameter; did you mean 'h'")
    assert main(path, ["h"]) == 2 and "--set: expected key=value" in capsys.readouterr().err
    assert main(path, ["--help"]) == 0 and "strain_rate = 0.3 [1/s]" in capsys.readouterr().out
    p = subprocess.run([sys.executable, str(path), "h=0.02", "--set", "strain_max=1e-4"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout[p.stdout.index("{"):])  # after Taichi's banner
    assert s["status"] == "complete" and s["params"]["h"] == 0.02
    assert s["params"]["strain_max"] == 1e-4 and s["final_strain"] >= 1e-4
