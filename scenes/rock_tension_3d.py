"""Uniaxial tension of a rock prism with a pre-existing flaw at a dip angle (3D rock_tension).

A 50 mm x 50 mm x 100 mm prism (width x, depth y, height z; the load axis is z) of the
rock_tension material with a flaw through its centre, meshed in tetrahedra
(ti_swdvib.geometry3d.prism_with_flaw): ``flaw="through"`` is a slit ``flaw_length`` long
in the x-z plane cut through the whole depth (the 3D version of rock_tension's
pre-crack), ``flaw="penny"`` an embedded disc of diameter ``flaw_length`` (the classic 3D
rock-flaw problem), ``flaw="none"`` the plain prism. Both flaws are ``flaw_width`` thick
with the mesh refined to ``h_flaw`` around their front. ``dip`` is the angle between the
flaw plane and the load axis z (in the x-z plane), as in rock_tension: 90 = perpendicular
to the load. The bottom face is held in z (its corner node at x = y = 0 also in x and y,
the corner at x = width, y = 0 in y, against rigid motion), the top face is displaced in z.
The run goes past the peak until the stress falls below ``drop`` x peak. Columns:
stress = top reaction z / (width x depth) [Pa], strain = top displacement / height [-].

alpha and G_F are rock_tension's (not given in the paper); the tetrahedral crack-band
limit of this material is about 14 mm, so every cell of the default mesh may crack.
The default mesh (about 23,500 tetrahedra, critical step 1.8e-7 s) runs to the post-peak
drop in about 24,000 steps, 3-4 minutes on 2 CPU cores (peak 1.51 MPa at dip 90; h 4 mm,
h_flaw 1 mm: 40,000 tetrahedra, peak 1.54 MPa, twice the time).

Parameters (name: default [unit] meaning):
    width: 0.05 [m] specimen width (x)
    depth: 0.05 [m] specimen depth (y), the through flaw's length along its front
    height: 0.1 [m] specimen height (z, the load axis)
    flaw: through [-] through (a slit through the depth), penny (an embedded disc) or none
    dip: 90 [deg] angle between the flaw plane and the loading axis z (90: perpendicular)
    flaw_length: 0.015 [m] through: the slit's length in the x-z plane; penny: its diameter
    flaw_width: 5e-4 [m] opening (thickness) of the flaw
    h: 5e-3 [m] far-field mesh size
    h_flaw: 1.25e-3 [m] mesh size at the flaw front
    refine_radius: 2.5e-3 [m] radius of the h_flaw zone around the flaw front
    E: 5.17e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio (at most 1/4 for tetrahedra)
    rho: 2700 [kg/m^3] density
    eps_y: 5.1e-4 [-] bond yield strain
    eps_b: 8.67e-4 [-] bond strain at the peak force
    alpha: 0.2 [-] hardening slope / elastic slope
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    calibration: None [-] unused with tetrahedra (Cauchy-Born with the mesh-measured relaxation)
    plastic_flow: None [-] cell (a tetrahedron yields as a whole: one plastic strain tensor) or bond (each bond on its own, the paper's law); None: cell with regularization cell, bond with paper
    onset: None [-] corrected (a tetrahedron's yield and softening read the smaller of its own strain and that strain through the inverse of the lattice's own strain concentration in it, so the lattice's anisotropy does not make it fail early) or local (its own strain); None: corrected with regularization cell
    eps_theta: None [-] corner-angle strain at which a corner fails, fraction of its angle (None: never on its own)
    gamma_N: 0.33 [-] gamma/N of Eq. 7 (regularization paper; the default stands for the tetrahedron's 0.15)
    G_F: 20 [J/m^2] fracture energy (None: Case I)
    mode: quasi-static [-] quasi-static or dynamic
    strain_rate: 0.1 [1/s] quasi-static strain rate
    damping: 0.25 [-] damping c as a fraction of the lowest axial frequency pi c_bar / (2 H), c_bar = sqrt(E / rho)
    velocity: 0.5 [m/s] top velocity in dynamic mode
    strain_max: 2e-3 [-] stop at this strain
    drop: 0.2 [-] stop when the stress falls below drop x peak after the peak
    t_max: None [s] stop at this time (None: no limit)

Effects: angles, plasticity, fracture (+ damping in quasi-static mode).
"""

import math

import numpy as np

from ti_swdvib.loading import edge_nodes
from ti_swdvib.params import Choice, Real, validate
from ti_swdvib.scene import (
    Scene, bar_supports_3d, expected_time, loading_params, material_of, material_params,
    steady_loading)

_MATERIAL = material_params(E=5.17e9, rho=2700.0, eps_y=5.1e-4, alpha=0.2)
for _k in ("thickness", "plane"):  # 2D only
    _MATERIAL.pop(_k)
_MATERIAL["nu"] = (0.2, "-", "Poisson ratio (at most 1/4 for tetrahedra)", Real(-0.99, 0.25))
_MATERIAL["gamma_N"] = _MATERIAL["gamma_N"][:2] + (
    "gamma/N of Eq. 7 (regularization paper; the default stands for the tetrahedron's 0.15)",
    _MATERIAL["gamma_N"][3])

PARAMS = {
    "width": (0.05, "m", "specimen width (x)", Real(0.0, 10.0, open_lo=True)),
    "depth": (0.05, "m", "specimen depth (y): the through flaw's length along its front",
              Real(0.0, 10.0, open_lo=True)),
    "height": (0.1, "m", "specimen height (z, the load axis)", Real(0.0, 10.0, open_lo=True)),
    "flaw": ("through", "-", "through (a slit through the depth), penny (an embedded disc) "
             "or none", Choice("through", "penny", "none")),
    "dip": (90.0, "deg", "angle between the flaw plane and loading axis z (90: perpendicular)",
            Real(0.0, 180.0)),
    "flaw_length": (0.015, "m", "through: the slit's length in the x-z plane; penny: its diameter",
                    Real(0.0, 10.0, open_lo=True)),
    "flaw_width": (5e-4, "m", "opening (thickness) of the flaw", Real(0.0, 0.01, open_lo=True)),
    "h": (5e-3, "m", "far-field mesh size", Real(1e-5, 1.0)),
    "h_flaw": (1.25e-3, "m", "mesh size at the flaw front", Real(1e-5, 1.0)),
    "refine_radius": (2.5e-3, "m", "radius of the h_flaw zone around the flaw front",
                      Real(0.0, 1.0, open_lo=True)),
    **_MATERIAL,
    "eps_b": (8.67e-4, "-", "bond strain at the peak force", Real(0.0, None, open_lo=True)),
    "G_F": (20.0, "J/m^2", "fracture energy (None: Case I)", Real(0.0, None, none=True)),
    **loading_params(strain_rate=0.1, damping=0.25, velocity=0.5),
    "strain_max": (2e-3, "-", "stop at this strain", Real(0.0, None, open_lo=True)),
    "drop": (0.2, "-", "stop when stress < drop x peak after the peak", Real(0.0, 1.0)),
    "t_max": (None, "s", "stop at this time", Real(0.0, None, open_lo=True, none=True)),
}

#: the displacement [m] per unit height at which the run is expected to end (sizes the
#: history sampling and the movie's frames, as rock_tension's 0.45e-3)
_END_STRAIN = 0.45e-3


def build(**params) -> Scene:
    p = validate(PARAMS, params)
    from ti_swdvib.geometry3d import prism_with_flaw
    W, D, H = p["width"], p["depth"], p["height"]
    flaw = None if p["flaw"] == "none" else p["flaw"]
    mesh = prism_with_flaw(W, D, H, p["h"], flaw=flaw, dip=p["dip"],
                           flaw_length=p["flaw_length"], flaw_width=p["flaw_width"],
                           h_flaw=min(p["h_flaw"], p["h"]), refine_radius=p["refine_radius"])
    mat = material_of(p)
    # lowest axial mode of the prism (fixed-free bar): the bar wave speed sqrt(E / rho)
    omega_1 = math.pi * math.sqrt(mat.E / mat.rho) / (2.0 * H)
    path, c, extra, loading = steady_loading(p, mat, H, omega_1=omega_1)
    X = mesh.points
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    setup = bar_supports_3d(bottom, top, X, path, axis=2)

    def measure(sim, g):
        strain = float(sim.displacements[top, 2].mean()) / H
        return {"strain": strain, "stress": sim.reaction(g["top"])[2] / (W * D),
                "load_progress": strain / p["strain_max"]}

    stop = {"strain": p["strain_max"], "drop": p["drop"]}
    if p["t_max"]:
        stop["time"] = p["t_max"]
    what = {"through": "a through flaw", "penny": "a penny flaw", "none": "no flaw"}[p["flaw"]]
    return Scene(name="rock_tension_3d", params=p, mesh=mesh, material=mat,
                 effects=("angles", "plasticity", "fracture") + extra, damping=c, setup=setup,
                 measure=measure, stop=stop, loading=loading,
                 expected_time=expected_time(path, _END_STRAIN * H),
                 end_progress=min(1.0, _END_STRAIN / p["strain_max"]),
                 description=f"3D rock tension with {what}")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
