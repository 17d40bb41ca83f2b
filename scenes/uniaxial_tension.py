"""Uniaxial tension of a rock specimen (paper Fig. 2): the bond-parameter sensitivity test.

A 50 mm x 100 mm plate (or any triangle mesh given by ``mesh``): the nodes at the lowest y
are held in y (the left-most of them also in x), the nodes at the highest y are pulled in
y at a steady strain rate. History columns: stress = top reaction / (width x thickness)
[Pa], strain = top displacement / height [-], lateral_strain = (mean u_x of the right-most
nodes - mean u_x of the left-most nodes) / width [-], so E = stress/strain and
nu = -lateral_strain/strain in the elastic range.

Parameters (name: default [unit] meaning):
    width: 0.05 [m] specimen width (ignored with mesh)
    height: 0.1 [m] specimen height (ignored with mesh)
    h: 0.004 [m] mesh size (gmsh rectangle)
    mesh: None [path] run on this meshio-readable triangle mesh instead of the rectangle
    E: 30e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio
    rho: 2700 [kg/m^3] density
    thickness: 1.0 [m] out-of-plane thickness
    eps_y: 1e-3 [-] bond yield strain
    eps_b: 3e-3 [-] bond strain at the peak force
    alpha: 0.2 [-] hardening slope / elastic slope
    plane: stress [-] plane stress or plane strain
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    eps_theta: None [-] corner-angle strain at which a corner fails, fraction of its angle (None: never on its own)
    gamma_N: 0.33 [-] gamma/N of Eq. 7 (regularization paper)
    G_F: None [J/m^2] fracture energy (None: Case I, bonds drop at the peak)
    mode: quasi-static [-] quasi-static or dynamic
    strain_rate: 0.3 [1/s] quasi-static strain rate (2e-3 strain in about 120 wave transits)
    damping: 0.5 [-] damping c as a fraction of the lowest axial frequency pi c_wave / (2 H)
    velocity: 1.0 [m/s] top velocity in dynamic mode
    strain_max: 5e-3 [-] stop at this strain
    drop: 0.2 [-] stop when the stress falls below drop x peak after the peak
    t_max: None [s] stop at this time (None: no limit)

Effects: angles + plasticity (+ fracture when eps_b is finite) (+ damping when quasi-static).
"""
import math

import numpy as np

from ti_swdvib.loading import edge_nodes
from ti_swdvib.params import Real, Text, validate
from ti_swdvib.scene import (
    Scene, expected_time, loading_params, material_of, material_params, steady_loading,
    uniaxial_supports)

PARAMS = {
    "width": (0.05, "m", "specimen width (ignored with mesh)", Real(0.0, 10.0, open_lo=True)),
    "height": (0.1, "m", "specimen height (ignored with mesh)", Real(0.0, 10.0, open_lo=True)),
    "h": (4e-3, "m", "mesh size", Real(1e-5, 1.0)),
    "mesh": (None, "path", "meshio-readable triangle mesh to use instead", Text()),
    **material_params(E=30e9, rho=2700.0, eps_y=1e-3, alpha=0.2),
    "eps_b": (3e-3, "-", "bond strain at the peak force (inf: no fracture)", Real(0.0, math.inf, open_lo=True)),
    "G_F": (None, "J/m^2", "fracture energy (None: Case I)", Real(0.0, None, none=True)),
    **loading_params(strain_rate=0.3, damping=0.5, velocity=1.0),
    "strain_max": (5e-3, "-", "stop at this strain", Real(0.0, None, open_lo=True)),
    "drop": (0.2, "-", "stop when stress < drop x peak after the peak", Real(0.0, 1.0)),
    "t_max": (None, "s", "stop at this time", Real(0.0, None, open_lo=True, none=True)),
}


def build(**params) -> Scene:
    p = validate(PARAMS, params)
    if p["mesh"]:
        from ti_swdvib.mesh import Mesh
        mesh = Mesh.read(p["mesh"])
    else:
        from ti_swdvib.geometry import rectangle
        mesh = rectangle(p["width"], p["height"], p["h"])
    X = mesh.points
    lo, hi = X.min(0), X.max(0)
    W, H = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    mat = material_of(p)
    path, c, extra, loading = steady_loading(p, mat, H)
    effects = ("angles", "plasticity") + (("fracture",) if math.isfinite(mat.eps_b) else ()) + extra
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    left, right = edge_nodes(X, "left"), edge_nodes(X, "right")
    if len(left) == 0 or len(right) == 0:  # a mesh without straight sides: extreme nodes
        left, right = np.array([np.argmin(X[:, 0])]), np.array([np.argmax(X[:, 0])])

    setup = uniaxial_supports(bottom, top, X, path)

    def measure(sim, g):
        u = sim.displacements
        strain = float(u[top, 1].mean()) / H
        return {"strain": strain, "stress": sim.reaction(g["top"])[1] / (W * mat.thickness),
                "load_progress": strain / p["strain_max"],
                "lateral_strain": float(u[right, 0].mean() - u[left, 0].mean()) / W}

    stop = {"strain": p["strain_max"], "drop": p["drop"]}
    if p["t_max"]:
        stop["time"] = p["t_max"]
    return Scene(name="uniaxial_tension", params=p, mesh=mesh, material=mat, effects=effects,
                 damping=c, setup=setup, measure=measure, stop=stop,
                 columns={"lateral_strain": "-"}, loading=loading,
                 expected_time=expected_time(path, p["strain_max"] * H),
                 description="uniaxial tension (Fig. 2)")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
