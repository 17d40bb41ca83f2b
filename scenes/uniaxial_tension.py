"""Uniaxial tension of a rock specimen (paper Fig. 2): the bond-parameter sensitivity test.

A 50 mm x 100 mm plate (or any triangle mesh given by ``mesh``): the nodes at the lowest y
are held in y (the left-most of them also in x), the nodes at the highest y are pulled in
y at a steady strain rate. History columns: stress = top reaction / (width x thickness)
[Pa], strain = top displacement / height [-], lateral_strain = (mean u_x of the right-most
nodes - mean u_x of the left-most nodes) / width [-], so E = stress/strain and
nu = -lateral_strain/strain in the elastic range.

``mesh`` may also be a tetrahedron mesh (a meshio file with "tetra" cells): a 3D bar
pulled along y. Its lowest-y nodes are held in y, the one of them nearest to the corner
(x_min, z_min) also in x and z, the one nearest to (x_max, z_min) also in z (no rigid
translation or rotation, lateral contraction free); the highest-y nodes are pulled in y.
stress = top reaction y / (width x depth) [Pa] with width and depth the x and z extents
of the mesh's bounding box (thickness is unused), strain = mean top u_y / height [-],
lateral_strain as in 2D (x extremes) and lateral_strain_z the same from the z extremes
[-]. In 3D nu is at most 1/4 and plane must stay "stress" (plane strain means nothing
for a 3D body); the damping and the smooth start use the bar's lowest axial frequency
pi sqrt(E / rho) / (2 H).

Parameters (name: default [unit] meaning):
    width: 0.05 [m] specimen width (ignored with mesh)
    height: 0.1 [m] specimen height (ignored with mesh)
    h: 0.004 [m] mesh size (gmsh rectangle)
    mesh: None [path] this meshio-readable triangle (2D) or tetrahedron (3D) mesh, not the rectangle
    E: 30e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio (at most 1/3 in plane stress, 1/4 in plane strain and in 3D)
    rho: 2700 [kg/m^3] density
    thickness: 1.0 [m] out-of-plane thickness (2D; unused with a tetrahedron mesh)
    eps_y: 1e-3 [-] bond yield strain
    eps_b: 3e-3 [-] bond strain at the peak force
    alpha: 0.2 [-] hardening slope / elastic slope
    plane: stress [-] plane stress or plane strain (2D; must be stress with a tetrahedron mesh)
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    calibration: None [-] isotropic (each triangle's bond and corner stiffnesses fitted so it responds isotropically) or cauchy-born (Eq. 6); None: isotropic with regularization cell, cauchy-born with paper
    plastic_flow: None [-] cell (a triangle or tetrahedron yields as a whole: one plastic strain tensor) or bond (each bond on its own, the paper's law); None: cell with regularization cell, bond with paper
    onset: None [-] corrected (a cell's yield and softening read its strain through the inverse of the lattice's own strain concentration in it: the bulk strength is f_t at any h; a tetrahedron reads the smaller of that and its own strain) or local (its own strain); None: corrected with regularization cell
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

Effects: angles + plasticity (+ fracture when eps_b is finite) (+ damping when quasi-static),
in 2D and 3D alike.
"""
import math

import numpy as np

from ti_swdvib.errors import InputError
from ti_swdvib.loading import edge_nodes
from ti_swdvib.params import Real, Text, validate
from ti_swdvib.scene import (
    Scene, bar_supports_3d, expected_time, loading_params, material_of, material_params,
    steady_loading, uniaxial_supports)

PARAMS = {
    "width": (0.05, "m", "specimen width (ignored with mesh)", Real(0.0, 10.0, open_lo=True)),
    "height": (0.1, "m", "specimen height (ignored with mesh)", Real(0.0, 10.0, open_lo=True)),
    "h": (4e-3, "m", "mesh size", Real(1e-5, 1.0)),
    "mesh": (None, "path", "meshio-readable triangle (2D) or tetrahedron (3D) mesh to use "
             "instead", Text()),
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
    if mesh.dim == 3:  # tetrahedra (Mesh.read rejects anything but triangles or tetrahedra)
        return _build_3d(p, mesh)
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

    return _scene(p, mesh, mat, effects, c, setup, measure, loading, path, H,
                  ("lateral_strain",), "uniaxial tension (Fig. 2)")


def _scene(p, mesh, mat, effects, c, setup, measure, loading, path, H, columns, description):
    """The Scene of either build: stops at strain_max, the post-peak drop or t_max."""
    stop = {"strain": p["strain_max"], "drop": p["drop"]}
    if p["t_max"]:
        stop["time"] = p["t_max"]
    return Scene(name="uniaxial_tension", params=p, mesh=mesh, material=mat, effects=effects,
                 damping=c, setup=setup, measure=measure, stop=stop,
                 columns={name: "-" for name in columns}, loading=loading,
                 expected_time=expected_time(path, p["strain_max"] * H),
                 description=description)


def _build_3d(p, mesh) -> Scene:
    """The scene on a tetrahedron mesh: a bar pulled along y (module docstring)."""
    if p["plane"] != "stress":
        raise InputError("plane", f"must be 'stress' with a tetrahedron mesh (got "
                         f"{p['plane']!r}): plane strain means nothing for a 3D body")
    if p["nu"] > 0.25:
        raise InputError("nu", f"must be in (-1, 0.25] with a tetrahedron mesh (got "
                         f"{p['nu']:g}): the tetrahedron lattice cannot represent more")
    X = mesh.points
    lo, hi = X.min(0), X.max(0)
    W, H, D = (float(v) for v in hi - lo)
    mat = material_of(p)
    # lowest axial mode of the bar (fixed-free): the bar wave speed sqrt(E / rho)
    omega_1 = math.pi * math.sqrt(mat.E / mat.rho) / (2.0 * H)
    path, c, extra, loading = steady_loading(p, mat, H, omega_1=omega_1)
    effects = ("angles", "plasticity") + (("fracture",) if math.isfinite(mat.eps_b) else ()) + extra
    # in 3D edge_nodes' "front"/"back" are y, "left"/"right" x, "bottom"/"top" z
    bottom, top = edge_nodes(X, "front"), edge_nodes(X, "back")
    left, right = edge_nodes(X, "left"), edge_nodes(X, "right")
    low_z, high_z = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    setup = bar_supports_3d(bottom, top, X, path, axis=1)

    def measure(sim, g):
        u = sim.displacements
        strain = float(u[top, 1].mean()) / H
        return {"strain": strain, "stress": sim.reaction(g["top"])[1] / (W * D),
                "load_progress": strain / p["strain_max"],
                "lateral_strain": float(u[right, 0].mean() - u[left, 0].mean()) / W,
                "lateral_strain_z": float(u[high_z, 2].mean() - u[low_z, 2].mean()) / D}

    return _scene(p, mesh, mat, effects, c, setup, measure, loading, path, H,
                  ("lateral_strain", "lateral_strain_z"),
                  "uniaxial tension of a 3D bar (tetrahedra, pulled along y)")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
