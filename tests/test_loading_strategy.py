"""The quasi-static loading strategy: peak within 1 % of a run four times slower (slow; its
cheap twin on the coarse sweep mesh runs by default, tests/test_sweep.py)."""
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
def test_three_point_bending_mesh_objectivity():
    """Case II peak load between h_tip 0.3 and 0.15 mm, the round notch (the default).
    Measured with regularization "cell" and its defaults (isotropic fit, cell flow, the
    corrected onset): Case II 106.8 vs 107.7 kN (-0.8 % of the finer; 94.5 vs 97.0 kN, -2.5 %,
    with onset "local"); Case I (onset local) 85.5 vs 74.6 kN (14.7 %, no fracture energy:
    not expected to converge); 2 min for the four runs. With the square notch it was 92.4 vs 105.2 kN (12.1 %): its
    re-entrant corners' singular stress makes the peak move with the cells at the corners."""
    meshes = [dict(h=5e-3, h_tip=0.3e-3), dict(h=5e-3, h_tip=0.15e-3)]
    p = {c: [peak("three_point_bending", case=c, drop=0.7, **m)["peak_load"] for m in meshes]
         for c in (1, 2)}
    d = {c: abs(p[c][0] / p[c][1] - 1) for c in p}
    print(p, d)
    assert d[2] < 0.05, (p, d)
