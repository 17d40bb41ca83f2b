"""uniaxial_tension on a tetrahedron mesh file (``mesh=PATH`` with "tetra" cells): a 3D bar
pulled along y. Elastic E and nu from the history, the supports, bad input, and a coarse
run to fracture.

The bar is ti_swdvib.geometry.box(0.02, 0.04, 0.02, 0.003): 3,333 tetrahedra, 880 nodes
(gmsh seeded, the same mesh every time), about 2-3 s a run on 2 CPU cores.
"""
import math

import meshio
import numpy as np
import pytest

from ti_swdvib.errors import InputError
from ti_swdvib.material import uniaxial_strength
from ti_swdvib.runner import load_scene
from ti_swdvib.scene import scene_module

WX, WY, WZ, H_MESH = 0.02, 0.04, 0.02, 0.003
E0 = 30e9
#: the elastic runs: strain rate 1/s (the slope of a steady-rate run does not depend on it:
#: 0.3 and 1.0 give the same E and nu to 1e-4), to a strain of 4e-4, fitted above 20 % of it
ELASTIC = dict(eps_b=math.inf, strain_rate=1.0, strain_max=4e-4)


@pytest.fixture(scope="module")
def bar(tmp_path_factory):
    from ti_swdvib.geometry import box
    path = tmp_path_factory.mktemp("tet") / "bar.vtu"
    box(WX, WY, WZ, H_MESH).write(path)
    return str(path)


def fit(h, column):
    m = h["strain"] > 0.2 * ELASTIC["strain_max"]
    return np.polyfit(h["strain"][m], h[column][m], 1)[0]


@pytest.mark.parametrize("nu", [0.0, 0.2, 0.25])
def test_elastic_modulus_and_poisson_ratio_of_a_tet_bar(bar, nu):
    """E = d stress / d strain and nu = -d lateral / d strain (x and z) match the material.
    Measured on this mesh (slope above 20 % of strain_max): E -1.72, -0.39, +0.07 %;
    nu_x -0.0024, -0.0131, -0.0156; nu_z -0.0018, -0.0107, -0.0122 at nu 0, 0.2, 0.25
    (the static traction-free patch test of tests/test_tet.py on box(0.02, 0.02, 0.04,
    0.003): E +1.8 %, nu -0.012 at nu 0.2). Asserted with a margin: E within 3 %, nu
    within 0.025."""
    run = load_scene("uniaxial_tension", mesh=bar, quiet=True, nu=nu, **ELASTIC)
    sc = run.scene
    assert sc.mesh.dim == 3 and "fracture" not in sc.effects and "damping" in sc.effects
    assert set(sc.columns) == {"lateral_strain", "lateral_strain_z"}
    assert "target strain" in run.run(progress=False)
    h = run.history
    E = fit(h, "stress")
    nu_x, nu_z = -fit(h, "lateral_strain"), -fit(h, "lateral_strain_z")
    assert E / E0 == pytest.approx(1.0, abs=0.03), E / E0 - 1
    assert nu_x == pytest.approx(nu, abs=0.025), nu_x - nu
    assert nu_z == pytest.approx(nu, abs=0.025), nu_z - nu
    assert run.summary()["energy_balance_error"] < 0.02

    # the supports: bottom (lowest y) held in y, one bottom node also in x and z, a second
    # one also in z; the top (highest y) prescribed in y only
    X = sc.mesh.points
    free = run.sim.free_components()
    bottom = np.abs(X[:, 1] - X[:, 1].min()) < 1e-12
    top = np.abs(X[:, 1] - X[:, 1].max()) < 1e-12
    assert not free[bottom | top, 1].any() and free[~(bottom | top), 1].all()
    assert (~free[:, 0]).sum() == 1 and (~free[:, 2]).sum() == 2
    assert not (~free[~bottom][:, [0, 2]]).any()
    u = run.sim.displacements
    assert np.abs(u[bottom, 1]).max() == 0.0
    assert u[top, 1].std() < 1e-12 * abs(u[top, 1].mean())


def test_bad_input_names_the_field(bar, tmp_path, capsys):
    with pytest.raises(InputError, match=r"^plane: must be 'stress' with a tetrahedron mesh") as e:
        load_scene("uniaxial_tension", mesh=bar, plane="strain")
    assert e.value.field == "plane" and "\n" not in str(e.value)
    with pytest.raises(InputError, match=r"^nu: must be in \(-1, 0.25\] with a tetrahedron") as e:
        load_scene("uniaxial_tension", mesh=bar, nu=0.3)
    assert e.value.field == "nu" and "\n" not in str(e.value)
    # neither triangles nor tetrahedra
    quads = tmp_path / "quads.vtu"
    meshio.write(quads, meshio.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
                                    [("quad", np.array([[0, 1, 2, 3]]))]))
    with pytest.raises(InputError, match=r"^mesh") as e:
        load_scene("uniaxial_tension", mesh=str(quads))
    assert e.value.field.split(".")[0] == "mesh" and "\n" not in str(e.value)
    # the script: one line, status 2
    from ti_swdvib.runner import main
    path = scene_module("uniaxial_tension").__file__
    assert main(path, ["--set", f"mesh={bar}", "--set", "plane=strain"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: plane: must be 'stress'"), err


def test_the_2d_scene_has_no_z_column():
    sc = scene_module("uniaxial_tension").build(h=0.02)
    assert sc.mesh.dim == 2 and sc.columns == {"lateral_strain": "-"}


@pytest.mark.slow  # 18 s on 2 cores
def test_a_tet_bar_breaks_near_a_measured_fraction_of_the_3d_strength(bar):
    """Default bond law (eps_y 1e-3, eps_b 3e-3, Case I) to the post-peak drop. Measured
    peak: 0.707 uniaxial_strength(m, dim=3) (42.64 MPa of 60.32 MPa) on this mesh at strain
    rate 1/s (0.725 on box h 0.004); the lattice's cell strains scatter about the mean, so
    cells yield from a mean strain of 7e-4 (eps_y 1e-3) and the first cell fails, in the
    interior, at 0.65 f_t. Asserted: 0.6 to 0.85 f_t."""
    run = load_scene("uniaxial_tension", mesh=bar, quiet=True, strain_rate=1.0)
    assert "fracture" in run.scene.effects
    reason = run.run(progress=False)
    s = run.summary()
    assert "post-peak drop" in reason, reason
    f_t = uniaxial_strength(run.scene.material, dim=3)
    assert 0.6 * f_t < s["peak_stress"] < 0.85 * f_t, s["peak_stress"] / f_t
    assert run.history["stress"][-1] < 0.2 * s["peak_stress"] and s["broken_bonds"] > 0
    assert s["energy_balance_error"] < 0.02


def test_the_3d_bulk_strength_with_the_onset_correction(tmp_path):
    """The bench's 3D bulk row at its coarsest level (a 20 x 40 x 20 mm prism of
    tetrahedra at h 6 mm, 661 cells, the rock_tension material, regularization "cell"): the
    tetrahedra read the smaller of their own and their corrected strain (docs/physics_3d.md
    section 7). Measured 0.907 of the 3D f_t (0.828 with onset "local", which only this
    level's grips keep from f_t: 0.935 / 0.973 / 0.987 at h 4 / 3 / 2.5 mm, slow bench)."""
    from ti_swdvib import convergence

    row = convergence._bulk_row("cell", 6e-3, out=str(tmp_path))
    assert row["case"] == "bulk_strength_3d" and row["cells"] == 661
    assert row["peak_over_f_t"] == pytest.approx(0.9069, abs=0.002), row["peak_over_f_t"]
