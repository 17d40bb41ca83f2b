"""Three-point bending of a notched beam (paper Figs. 3-5): mesh objectivity with G_F.

A 200 mm x 50 mm beam on two supports 180 mm apart (the bottom nodes within
``support_width``/2 of x = 10 mm and x = 190 mm, at least the nearest one, held in y; the
left one also in x), with a central notch ``notch_depth`` deep cut up from the bottom,
ending in a half circle (``notch_tip="round"``, a saw cut's end; "square" ends it flat in
two re-entrant corners, whose singular stress makes the peak load move with the mesh at
the corners: 99 / 92 / 105 / 100 kN at h_tip 0.45 / 0.3 / 0.15 / 0.1 mm). The
top nodes within ``load_width``/2 of mid-span are pushed down at a steady rate.
``case=1``: no fracture energy (bonds drop at the peak, eps_f = eps_b); ``case=2``:
G_F = 45 N/m, which needs cells below the crack-band limit (sqrt(area) < 0.58 mm, i.e. sides
below ~0.9 mm) along the ligament: the ligament band is meshed with ``h_tip``.

Mesh objectivity: the notch's half circle is meshed with at least ``notch_segments``
segments whatever ``h_tip`` (a coarser polygon blunts the notch and raised the peak load
by 25 % at h_tip 0.6 mm); the peak load then stays within 6.4 % from h_tip 0.6 to 0.1 mm,
scattering from mesh to mesh without a trend, where the cells at the notch (0.2-0.6 mm)
are about the material's l_ch = E G_F / f_t^2 = 0.49 mm. The refinement sequences and
their figures are in docs/accuracy_report.md (``ti-swdvib bench accuracy``).

Columns: load [N] (reaction of the load nodes, positive), deflection [m] (their mean
displacement, positive down); strain = deflection / span [-] and stress = nominal flexural
stress 3 load span / (2 thickness height^2) [Pa].

Parameters (name: default [unit] meaning):
    case: 1 [-] 1 = no fracture energy, 2 = G_F (below)
    length: 0.2 [m] beam length
    height: 0.05 [m] beam height
    span: 0.18 [m] distance between the supports
    notch_depth: 0.01 [m] notch depth
    notch_width: 1e-3 [m] notch width
    notch_tip: round [-] end of the notch: round (a half circle of diameter notch_width) or square
    notch_segments: 8 [-] segments (at least) on the round end's half circle, finer than
        h_tip where needed (a coarser polygon blunts the notch: 134.1 kN with 4 segments
        instead of 111.7 kN with 8 at h_tip 0.6 mm)
    h: 5e-3 [m] far-field mesh size (coarse 1e-2, middle 5e-3, fine 2.5e-3)
    h_tip: 3e-4 [m] mesh size at the notch tip and along the ligament (a mesh-objective
        peak needs <= ~0.3 mm, see above; the crack band needs <= ~0.9 mm)
    E: 42.41e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio
    rho: 2700 [kg/m^3] density
    thickness: 1.0 [m] out-of-plane thickness
    eps_y: 1e-3 [-] bond yield strain
    eps_b: 2e-3 [-] bond strain at the peak force
    alpha: 0.2 [-] hardening slope / elastic slope
    plane: stress [-] plane stress or plane strain
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    calibration: None [-] isotropic (each triangle's bond and corner stiffnesses fitted so it responds isotropically) or cauchy-born (Eq. 6); None: isotropic with regularization cell, cauchy-born with paper
    plastic_flow: None [-] cell (a triangle yields as a whole: one plastic strain tensor) or bond (each bond on its own, the paper's law); None: cell with regularization cell, bond with paper
    onset: None [-] corrected (a cell's yield and softening read its strain through the inverse of the lattice's own strain concentration in it: the bulk strength is f_t at any h; a tetrahedron reads the smaller of that and its own strain) or local (its own strain); None: corrected with regularization cell
    eps_theta: None [-] corner-angle strain at which a corner fails, fraction of its angle (None: never on its own)
    gamma_N: 0.33 [-] gamma/N of Eq. 7 (regularization paper)
    G_F: 45 [J/m^2] fracture energy used by case 2
    load_width: 4e-3 [m] width of the loaded top patch
    support_width: 4e-3 [m] width of each support patch
    mode: quasi-static [-] quasi-static or dynamic
    strain_rate: 0.15 [1/s] deflection rate / span (peak after about 10 bending periods)
    damping: 0.5 [-] damping c as a fraction of the lowest bending frequency
    velocity: 0.5 [m/s] load-point velocity in dynamic mode
    strain_max: 2e-3 [-] stop at this deflection / span
    drop: 0.2 [-] stop when the load falls below drop x peak after the peak
    t_max: None [s] stop at this time (None: no limit)

The lowest bending frequency is the Euler-Bernoulli estimate (pi/span)^2 sqrt(E height^2 /
(12 rho)). Effects: angles, plasticity, fracture (+ damping in quasi-static mode).
"""
import math

import numpy as np

from ti_swdvib.geometry import ARC_SEGMENTS
from ti_swdvib.params import Choice, Int, Real, validate
from ti_swdvib.scene import (
    Scene, expected_time, loading_params, material_of, material_params, steady_loading)

PARAMS = {
    "case": (1, "-", "1: no fracture energy (Case I); 2: with G_F (Case II)", Choice(1, 2)),
    "length": (0.2, "m", "beam length", Real(0.0, 10.0, open_lo=True)),
    "height": (0.05, "m", "beam height", Real(0.0, 10.0, open_lo=True)),
    "span": (0.18, "m", "distance between the supports", Real(0.0, 10.0, open_lo=True)),
    "notch_depth": (0.01, "m", "notch depth", Real(0.0, 10.0, open_lo=True)),
    "notch_width": (1e-3, "m", "notch width", Real(0.0, 0.1, open_lo=True)),
    "notch_tip": ("round", "-", "end of the notch: round (a half circle of diameter notch_width) "
                  "or square (two re-entrant corners)", Choice("round", "square")),
    "notch_segments": (ARC_SEGMENTS, "-", "segments (at least) on the round notch end's half circle, finer "
                       "than h_tip where needed", Int(2, 1000)),
    "h": (5e-3, "m", "far-field mesh size", Real(1e-5, 1.0)),
    "h_tip": (3e-4, "m", "mesh size at the notch tip and along the ligament", Real(1e-5, 1.0)),
    **material_params(E=42.41e9, rho=2700.0, eps_y=1e-3, alpha=0.2),
    "eps_b": (2e-3, "-", "bond strain at the peak force", Real(0.0, None, open_lo=True)),
    "G_F": (45.0, "J/m^2", "fracture energy of case 2", Real(0.0, None, open_lo=True)),
    "load_width": (4e-3, "m", "width of the loaded top patch", Real(0.0, 1.0)),
    "support_width": (4e-3, "m", "width of each support patch", Real(0.0, 1.0)),
    **loading_params(strain_rate=0.15, damping=0.5, velocity=0.5),
    "strain_max": (2e-3, "-", "stop at this deflection / span", Real(0.0, None, open_lo=True)),
    "drop": (0.2, "-", "stop when load < drop x peak after the peak", Real(0.0, 1.0)),
    "t_max": (None, "s", "stop at this time", Real(0.0, None, open_lo=True, none=True)),
}


def _near(X, idx, x0, half):
    """Nodes of idx within half of x0 (at least the nearest)."""
    d = np.abs(X[idx, 0] - x0)
    sel = idx[d <= half + 1e-12]
    return sel if len(sel) else idx[[np.argmin(d)]]


def build(**params) -> Scene:
    p = validate(PARAMS, params)
    from ti_swdvib.geometry import notched_beam
    L, H, S = p["length"], p["height"], p["span"]
    if S >= L:
        from ti_swdvib.errors import InputError
        raise InputError("span", f"must be < length = {L:g} m (got {S:g})")
    mesh = notched_beam(L, H, p["notch_depth"], p["h"], notch_width=p["notch_width"],
                        notch_tip=p["notch_tip"], h_tip=min(p["h_tip"], p["h"]),
                        arc_segments=p["notch_segments"])
    mat = material_of(p, G_F=p["G_F"] if p["case"] == 2 else None)
    w1 = (math.pi / S) ** 2 * math.sqrt(mat.E * H ** 2 / (12.0 * mat.rho))
    path, c, extra, loading = steady_loading(p, mat, S, omega_1=w1)
    X = mesh.points
    tol = 1e-9 * L
    bottom = np.nonzero(np.abs(X[:, 1]) <= tol)[0]
    top = np.nonzero(np.abs(X[:, 1] - H) <= tol)[0]
    left = _near(X, bottom, 0.5 * (L - S), 0.5 * p["support_width"])
    right = _near(X, bottom, 0.5 * (L + S), 0.5 * p["support_width"])
    load = _near(X, top, 0.5 * L, 0.5 * p["load_width"])

    def setup(sim):
        sim.fix(left, "xy")
        sim.fix(right, "y")
        return {"load": sim.prescribe(load, path, (0.0, -1.0), "y")}

    def measure(sim, g):
        defl = -float(sim.displacements[load, 1].mean())
        force = -float(sim.reaction(g["load"])[1])
        return {"load": force, "deflection": defl, "strain": defl / S,
                "stress": 3.0 * force * S / (2.0 * mat.thickness * H ** 2),
                "load_progress": defl / (p["strain_max"] * S)}

    def finish(run):
        c = mesh.points[mesh.cells].mean(axis=1)
        band = np.nonzero((np.abs(c[:, 0] - 0.5 * L) < p["h_tip"]) & (c[:, 1] > p["notch_depth"]))[0]
        pk = run.peak()
        return {"deflection_at_peak": pk.get("deflection"),
                "ligament_cells_over_crack_band_limit": int(np.isin(band, run.sim.cal.snapback_cells).sum())}

    stop = {"strain": p["strain_max"], "drop": p["drop"]}
    if p["t_max"]:
        stop["time"] = p["t_max"]
    loading.update(support_nodes=[len(left), len(right)], load_nodes=len(load))
    return Scene(name="three_point_bending", params=p, mesh=mesh, material=mat,
                 effects=("angles", "plasticity", "fracture") + extra, damping=c, setup=setup,
                 measure=measure, stop=stop, peak="load", columns={"load": "N", "deflection": "m"},
                 loading=loading, finish=finish, expected_time=expected_time(path, 1e-3 * S),
                 description="three-point bending of a notched beam (Figs. 3-5)")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
