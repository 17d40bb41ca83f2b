"""Patch test: uniaxial tension of an unstructured gmsh mesh gives back E and nu."""
import math

import numpy as np
import pytest

from ti_swdvib import Material
from ti_swdvib.geometry import rectangle
from ti_swdvib.loading import edge_nodes
from ti_swdvib.simulation import Simulation

W, H = 0.05, 0.1


@pytest.fixture(scope="module")
def mesh():
    return rectangle(W, H, 4e-3)


def effective_moduli(mesh, mat, strain=1e-4):
    """(E, nu) in-plane, from the reaction and the lateral contraction at equilibrium."""
    c = 2.0 * math.pi * mat.wave_speed / (4.0 * H)  # ~ twice the lowest axial frequency
    sim = Simulation(mesh, mat, effects=("angles", "damping"), damping=c)
    X = mesh.points
    nu_p = mat.nu_plane
    sim.set_displacements(np.c_[-nu_p * strain * X[:, 0], strain * X[:, 1]])  # affine guess
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    sim.fix(bottom, "y")
    sim.fix(bottom[np.argmin(X[bottom, 0])], "x")
    g_top = sim.fix(top, "y")
    steps = sim.relax(tol=1e-7, every=500)
    print("relax steps", steps, "cells", mesh.n_cells)
    stress = sim.reaction(g_top)[1] / (W * mat.thickness)
    u = sim.displacements
    left, right = edge_nodes(X, "left"), edge_nodes(X, "right")
    lateral = (u[right, 0].mean() - u[left, 0].mean()) / W
    return stress / strain, -lateral / strain


@pytest.mark.parametrize("calibration", ["isotropic", "cauchy-born"])
@pytest.mark.parametrize("plane", ["stress", "strain"])
@pytest.mark.parametrize("nu", [0.0, 0.1, 0.2, 0.25])
def test_patch_E_and_nu(mesh, nu, plane, calibration):
    """Measured (744-cell gmsh mesh), Cauchy-Born: E within -0.17 % (plane strain, nu 0.25)
    to +0.10 %, nu_plane within +0.0024 (plane strain, nu 0.25; 1e-4 at nu = 0). Isotropic
    fit: E within 0.04 % and nu_plane 0.0006 up to nu_plane 0.25; at the plane-strain limit
    (nu 0.25, nu_plane 1/3, where regular cells would need negative corners) E +0.57 %,
    nu_plane -0.0076."""
    mat = Material(E=30e9, nu=nu, plane=plane, eps_y=1.0, eps_b=2.0, calibration=calibration)
    E, nu_eff = effective_moduli(mesh, mat)
    print(f"plane {plane} nu {nu}: E err {E / mat.E_plane - 1:+.4f}, nu {nu_eff:.4f} vs {mat.nu_plane:.4f}")
    limit = calibration == "isotropic" and mat.nu_plane > 0.3
    assert abs(E / mat.E_plane - 1) < (0.008 if limit else 0.003)
    assert abs(nu_eff - mat.nu_plane) < (0.01 if limit else 0.004)
