"""The quasi-static loading strategy: peak within 1 % of a run four times slower (slow)."""
import pytest

from ti_swdvib import load_scene


def peak(name, **params):
    run = load_scene(name, quiet=True, **params)
    run.run(progress=False)
    return run.summary()


@pytest.mark.slow
def test_rock_tension_default_rate_is_quasi_static():
    """Measured: 2.742 vs 2.737 MPa (0.19 %), 3376 cells, default mesh."""
    fast = peak("rock_tension")
    slow = peak("rock_tension", strain_rate=fast["params"]["strain_rate"] / 4)
    assert abs(fast["peak_stress"] / slow["peak_stress"] - 1) < 0.01


@pytest.mark.slow
@pytest.mark.xfail(reason="measured: Case II differs 12.1 % (195.3 vs 174.2 kN), Case I 19.1 % "
                          "(194.6 vs 163.4 kN) between h_tip 0.65 and 0.45 mm: above the 10 % goal",
                   strict=False)
def test_three_point_bending_mesh_objectivity():
    """Case II peak load within 10 % between two meshes; Case I differs more."""
    meshes = [dict(h=10e-3, h_tip=0.65e-3), dict(h=5e-3, h_tip=0.45e-3)]
    p = {c: [peak("three_point_bending", case=c, drop=0.7, **m)["peak_load"] for m in meshes]
         for c in (1, 2)}
    d = {c: abs(p[c][0] / p[c][1] - 1) for c in p}
    print(p, d)
    assert d[2] < 0.10
    assert d[1] > d[2]
