"""Uniaxial tension of a rock specimen with a central through pre-crack (paper Figs. 8-9).

A 50 mm x 100 mm specimen with a 15 mm pre-crack (a thin slit, ``crack_width`` wide, with
refined tips) through its centre at dip angle ``dip`` (degrees between the pre-crack and
the loading axis y: 90 = perpendicular to the load). The bottom edge is held in y (its
left-most node also in x), the top edge is displaced in y. The run goes past the peak
until the stress falls below ``drop`` x peak. Columns: stress = top reaction /
(width x thickness) [Pa], strain = top displacement / height [-].

alpha and G_F are not given in the paper; the defaults (alpha 0.2, G_F 20 N/m) give a
crack-band limit of about 9 mm, so every cell of the default mesh may crack.

Parameters (name: default [unit] meaning):
    width: 0.05 [m] specimen width
    height: 0.1 [m] specimen height
    crack_length: 0.015 [m] pre-crack length
    dip: 90 [deg] angle between the pre-crack and the loading axis
    crack_width: 5e-4 [m] width of the pre-crack slit
    crack_end: square [-] ends of the slit: square (two re-entrant corners each), round (half circles) or sharp (flanks meeting at the tip over 2 crack widths)
    h: 2e-3 [m] far-field mesh size
    h_tip: 7e-4 [m] mesh size at the pre-crack tips
    refine_radius: 2.5e-3 [m] radius of the h_tip zone around each tip
    E: 5.17e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio
    rho: 2700 [kg/m^3] density
    thickness: 1.0 [m] out-of-plane thickness
    eps_y: 5.1e-4 [-] bond yield strain
    eps_b: 8.67e-4 [-] bond strain at the peak force
    alpha: 0.2 [-] hardening slope / elastic slope
    plane: stress [-] plane stress or plane strain
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    calibration: None [-] isotropic (each triangle's bond and corner stiffnesses fitted so it responds isotropically) or cauchy-born (Eq. 6); None: isotropic with regularization cell, cauchy-born with paper
    plastic_flow: None [-] cell (a triangle yields as a whole: one plastic strain tensor) or bond (each bond on its own, the paper's law); None: cell with regularization cell, bond with paper
    onset: None [-] corrected (a cell's yield and softening read its strain through the inverse of the lattice's own strain concentration in it: the bulk strength is f_t at any h; a tetrahedron reads the smaller of that and its own strain) or local (its own strain); None: corrected with regularization cell
    eps_theta: None [-] corner-angle strain at which a corner fails, fraction of its angle (None: never on its own)
    gamma_N: 0.33 [-] gamma/N of Eq. 7 (regularization paper)
    G_F: 20 [J/m^2] fracture energy (None: Case I)
    mode: quasi-static [-] quasi-static or dynamic
    strain_rate: 0.1 [1/s] quasi-static strain rate (peak after about 100 wave transits)
    damping: 0.25 [-] damping c as a fraction of the lowest axial frequency pi c_wave / (2 H)
    velocity: 0.5 [m/s] top velocity in dynamic mode
    strain_max: 2e-3 [-] stop at this strain
    drop: 0.2 [-] stop when the stress falls below drop x peak after the peak
    t_max: None [s] stop at this time (None: no limit)

Effects: angles, plasticity, fracture (+ damping in quasi-static mode).
"""

from ti_swdvib.loading import edge_nodes
from ti_swdvib.params import Choice, Real, validate
from ti_swdvib.scene import (
    Scene, expected_time, loading_params, material_of, material_params, steady_loading,
    uniaxial_supports)

PARAMS = {
    "width": (0.05, "m", "specimen width", Real(0.0, 10.0, open_lo=True)),
    "height": (0.1, "m", "specimen height", Real(0.0, 10.0, open_lo=True)),
    "crack_length": (0.015, "m", "pre-crack length", Real(0.0, 10.0, open_lo=True)),
    "dip": (90.0, "deg", "angle between pre-crack and loading axis (90: perpendicular)", Real(0.0, 180.0)),
    "crack_width": (5e-4, "m", "pre-crack slit width", Real(0.0, 0.01, open_lo=True)),
    "crack_end": ("square", "-", "ends of the slit: square (two re-entrant corners each), round "
                  "(half circles of diameter crack_width) or sharp (flanks meeting at the tip "
                  "over 2 crack widths)", Choice("square", "round", "sharp")),
    "h": (2e-3, "m", "far-field mesh size", Real(1e-5, 1.0)),
    "h_tip": (7e-4, "m", "mesh size at the pre-crack tips", Real(1e-5, 1.0)),
    "refine_radius": (2.5e-3, "m", "radius of the h_tip zone around each tip", Real(0.0, 1.0, open_lo=True)),
    **material_params(E=5.17e9, rho=2700.0, eps_y=5.1e-4, alpha=0.2),
    "eps_b": (8.67e-4, "-", "bond strain at the peak force", Real(0.0, None, open_lo=True)),
    "G_F": (20.0, "J/m^2", "fracture energy (None: Case I)", Real(0.0, None, none=True)),
    **loading_params(strain_rate=0.1, damping=0.25, velocity=0.5),
    "strain_max": (2e-3, "-", "stop at this strain", Real(0.0, None, open_lo=True)),
    "drop": (0.2, "-", "stop when stress < drop x peak after the peak", Real(0.0, 1.0)),
    "t_max": (None, "s", "stop at this time", Real(0.0, None, open_lo=True, none=True)),
}


def build(**params) -> Scene:
    p = validate(PARAMS, params)
    from ti_swdvib.geometry import slit_specimen
    W, H = p["width"], p["height"]
    mesh = slit_specimen(W, H, p["crack_length"], p["dip"], p["h"], crack_width=p["crack_width"],
                         h_tip=min(p["h_tip"], p["h"]), refine_radius=p["refine_radius"],
                         crack_end=p["crack_end"])
    mat = material_of(p)
    path, c, extra, loading = steady_loading(p, mat, H)
    X = mesh.points
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")

    setup = uniaxial_supports(bottom, top, X, path)

    def measure(sim, g):
        strain = float(sim.displacements[top, 1].mean()) / H
        return {"strain": strain, "stress": sim.reaction(g["top"])[1] / (W * mat.thickness),
                "load_progress": strain / p["strain_max"]}

    stop = {"strain": p["strain_max"], "drop": p["drop"]}
    if p["t_max"]:
        stop["time"] = p["t_max"]
    return Scene(name="rock_tension", params=p, mesh=mesh, material=mat,
                 effects=("angles", "plasticity", "fracture") + extra, damping=c, setup=setup,
                 measure=measure, stop=stop, loading=loading,
                 expected_time=expected_time(path, 0.45e-3 * H),
                 end_progress=min(1.0, 0.45e-3 / p["strain_max"]),
                 description="rock tension with a pre-crack (Figs. 8-9)")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
