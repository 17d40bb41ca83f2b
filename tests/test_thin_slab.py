"""3D against 2D: a thin slab of tetrahedra with a through flaw (rock_tension_3d) against
rock_tension in plane stress on the same mesh size, and the energy its planar crack
dissipates against G_F x the ligament's area.

The slab is 50 mm wide, 100 mm high and 5 mm deep (one far-field cell), h 5 mm, h_flaw
1.25 mm: 3,977 tetrahedra, about 70 s on 2 CPU cores with the kernels compiled. The 2D
runs (768 triangles) take about 10 s each.
"""
import warnings

import pytest

from ti_swdvib.runner import load_scene

H, H_TIP, DEPTH = 5e-3, 1.25e-3, 5e-3


def _run(scene, **params):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = load_scene(scene, quiet=True, dip=90.0, **params)
        reason = run.run(progress=False)
    assert "post-peak drop" in reason, reason
    return run


@pytest.fixture(scope="module")
def slab():
    """The slab run to 2 % of its peak: the crack has crossed the ligament."""
    return _run("rock_tension_3d", depth=DEPTH, h=H, h_flaw=H_TIP, drop=0.02, strain_max=4e-3)


@pytest.mark.slow  # 2 min on 2 cores
def test_thin_slab_peak_is_the_plane_stress_peak():
    """Peak within 5 % of 2D plane stress with the same rules. Tetrahedra keep the
    Cauchy-Born calibration (with the mesh-measured relaxation) and yield as a whole, so the
    like-for-like 2D run is calibration="cauchy-born" with cell flow, both reading their own
    strain (onset "local": the onset correction differs by cell type, docs/physics_3d.md
    section 7). Measured: 1.5305 MPa against 1.6103 MPa (-4.95 %: met, only just). With
    each bond yielding on its own in both: 1.5304 against 1.5727 MPa (-2.7 %)."""
    s3 = _run("rock_tension_3d", depth=DEPTH, h=H, h_flaw=H_TIP, onset="local",
              strain_max=4e-3).summary()["peak_stress"]
    s2 = _run("rock_tension", h=H, h_tip=H_TIP, calibration="cauchy-born",
              onset="local").summary()["peak_stress"]
    assert s3 / s2 - 1 == pytest.approx(-0.0495, abs=0.004), (s3, s2)
    assert abs(s3 / s2 - 1) < 0.05


@pytest.mark.slow  # shares the slab's run
def test_thin_slab_peak_with_the_defaults(slab):
    """Each with its defaults (the onset correction in both, the isotropic fit in 2D):
    1.5687 MPa against 1.6687 MPa, -6.0 % (with onset "local" in both: 1.5305 against
    1.6517, -7.3 %). What remains is the tetrahedra's own anisotropy, which no per-cell fit
    removes (docs/physics_3d.md section 7)."""
    s3 = slab.summary()["peak_stress"]
    s2 = _run("rock_tension", h=H, h_tip=H_TIP).summary()["peak_stress"]
    assert s3 / s2 - 1 == pytest.approx(-0.060, abs=0.004), (s3, s2)
    assert abs(s3 / s2 - 1) < 0.07


@pytest.mark.slow  # shares the slab's run
def test_planar_crack_in_3d_dissipates_g_f_times_its_area(slab):
    """The crack runs through the ligament (50 - 15 mm) x 5 mm; the fracture energy the run
    dissipated over G_F x that area. Measured 0.971 with the onset correction (its bands
    widened by the factor it reads strain at; 0.904 with onset "local"; 2D plane stress on
    the same mesh size: 1.066 with the isotropic fit, 0.992 with Cauchy-Born); the target
    is 10 %."""
    p = slab.scene.params
    m = slab.sim.material
    area = (p["width"] - p["flaw_length"]) * p["depth"]
    ratio = slab.history["fracture"][-1] / (m.G_F * area)
    assert slab.history["stress"][-1] < 0.05 * slab.summary()["peak_stress"]  # it came apart
    assert 0.9 <= ratio <= 1.1, ratio
    assert ratio == pytest.approx(0.971, abs=0.01)
