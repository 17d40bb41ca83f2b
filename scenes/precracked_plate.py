"""Load-unload of a square plate with a central pre-crack (paper Figs. 6-7): plasticity.

A 100 mm x 100 mm plate with a central horizontal 50 mm pre-crack (a thin slit,
``crack_width`` wide, refined tips). The bottom edge is held in y (its left-most node also
in x); the top edge follows the path of Fig. 6b in pseudo-time T: strain 0 at T = 0,
``strain_4`` (0.00108) at T = 4, ``strain_peak`` (0.003) at T = 10, back to 0 at T = 20;
real time t = T x ``time_scale``. The path goes through these four points exactly, at a
constant rate between them, but its velocity never jumps (a jump launches a stress wave:
a dynamic start, a stress drop at the reversal): it starts from rest and changes rate by a
half-cosine blend over ``blend`` lowest-mode periods centred on T = 4 and T = 10
(:class:`~ti_swdvib.loading.SmoothPiecewise`). No fracture is simulated (bonds harden
without limit).

Columns: stress = top reaction / (width x thickness) [Pa], strain = top displacement /
height [-], load_progress = T / 20, pseudo_time = T [-], crack_opening = the opening of the
pre-crack at its centre [m] (upper minus lower slit face displacement in y, interpolated at
x = width / 2; Fig. 7b-d). Summary: ``strain_at_T4`` and ``strain_at_T10`` (interpolated
from the history), ``crack_opening_max``, ``residual_strain``, the strain at which the
stress returns to zero on the unloading branch, and ``residual_strain_bonds``, its
bond-level prediction by the reciprocal theorem: unloading is elastic about the bonds'
plastic strains eps_p, which act as nodal loads k l0 eps_p dl/du; with the top reaction
zero, Betti's theorem against the elastic lattice (no eps_p) stretched by delta_1 with
top reaction R1 and bond strains eps_1 gives
    residual_strain_bonds = sum_bonds k l0^2 eps_p eps_1 / (R1 height)
(exact for a linear elastic unloading; the elastic problem is solved by dynamic
relaxation on the same mesh). ``residual_strain_homogeneous`` is the cruder estimate that
ignores the slit: each cell's plastic strain tensor (the one whose normal strain along each
edge is that bond's eps_p), area-averaged to P, with the zero-mean-stress balance of bonds
(bulk K2, shear K2/2, on eps - eps_p) and angles (shear mu3, on eps):
mean eps_yy = tr(P)/2 + (K2/2)/mu dev(P)_yy. It comes out well below the measured value,
since the opening of the slit left by the plastic zones at its tips is not counted.

Parameters (name: default [unit] meaning):
    width: 0.1 [m] plate width
    height: 0.1 [m] plate height
    crack_length: 0.05 [m] pre-crack length
    crack_width: 5e-4 [m] width of the pre-crack slit
    h: 4e-3 [m] far-field mesh size
    h_tip: 1e-3 [m] mesh size at the pre-crack tips
    E: 40e9 [Pa] Young's modulus
    nu: 0.2 [-] Poisson ratio
    rho: 2400 [kg/m^3] density
    thickness: 1.0 [m] out-of-plane thickness
    eps_y: 1e-3 [-] bond yield strain
    alpha: 0.2 [-] hardening slope / elastic slope
    plane: stress [-] plane stress or plane strain
    f_t: None [Pa] lab tensile strength: eps_y and eps_b are scaled (ratio kept) so the lattice has it at any h
    regularization: cell [-] cell (a cell softens as a whole past its peak; mesh-objective) or paper (Eq. 7 per bond)
    calibration: None [-] isotropic (each triangle's bond and corner stiffnesses fitted so it responds isotropically) or cauchy-born (Eq. 6); None: isotropic with regularization cell, cauchy-born with paper
    plastic_flow: None [-] cell (a triangle yields as a whole: one plastic strain tensor) or bond (each bond on its own, the paper's law); None: cell with regularization cell, bond with paper
    onset: None [-] corrected (a cell's yield and softening read its strain through the inverse of the lattice's own strain concentration in it: the bulk strength is f_t at any h; a tetrahedron reads the smaller of that and its own strain) or local (its own strain); None: corrected with regularization cell
    eps_theta: None [-] corner-angle strain at which a corner fails, fraction of its angle (None: never on its own)
    gamma_N: 0.33 [-] gamma/N of Eq. 7 (regularization paper)
    strain_4: 1.08e-3 [-] strain at pseudo-time 4
    strain_peak: 3e-3 [-] strain at pseudo-time 10
    time_scale: 1.2e-4 [s] real seconds per unit of pseudo-time (each half of the path then
        lasts about 50 wave transits of the plate)
    blend: 2.0 [-] width of each velocity blend, in periods of the lowest axial mode
        4 height / c_wave (at most 2 units of pseudo-time)
    damping: 0.5 [-] damping c as a fraction of the lowest axial frequency pi c_wave / (2 H)

Effects: angles, plasticity, damping (no fracture).
"""
import numpy as np

from ti_swdvib.loading import SmoothPiecewise, edge_nodes
from ti_swdvib.params import Real, validate
from ti_swdvib.scene import (
    Scene, axial_frequency, material_of, material_params, uniaxial_supports)

PARAMS = {
    "width": (0.1, "m", "plate width", Real(0.0, 10.0, open_lo=True)),
    "height": (0.1, "m", "plate height", Real(0.0, 10.0, open_lo=True)),
    "crack_length": (0.05, "m", "pre-crack length", Real(0.0, 10.0, open_lo=True)),
    "crack_width": (5e-4, "m", "pre-crack slit width", Real(0.0, 0.01, open_lo=True)),
    "h": (4e-3, "m", "far-field mesh size", Real(1e-5, 1.0)),
    "h_tip": (1e-3, "m", "mesh size at the pre-crack tips", Real(1e-5, 1.0)),
    **material_params(E=40e9, rho=2400.0, eps_y=1e-3, alpha=0.2),
    "strain_4": (1.08e-3, "-", "strain at pseudo-time 4", Real(0.0, 0.1)),
    "strain_peak": (3e-3, "-", "strain at pseudo-time 10", Real(0.0, 0.1, open_lo=True)),
    "time_scale": (1.2e-4, "s", "real seconds per unit of pseudo-time", Real(0.0, None, open_lo=True)),
    "damping": (0.5, "-", "damping c / lowest axial frequency", Real(0.0, 10.0)),
    "blend": (2.0, "-", "velocity blend width, in lowest axial periods", Real(0.0, 100.0, open_lo=True)),
}

#: the knots of the load path: pseudo-time T and the strain parameter there (None: 0)
KNOTS = ((0.0, None), (4.0, "strain_4"), (10.0, "strain_peak"), (20.0, None))


def cell_plastic_strain(points, cells, eps_p):
    """Per-cell plastic strain tensors (m, 2, 2) whose edge-normal strains are the bonds' eps_p
    (edge e joins local nodes e and e+1)."""
    x = points[cells]
    d = np.roll(x, -1, axis=1) - x
    n = d / np.linalg.norm(d, axis=-1, keepdims=True)
    A = np.stack([n[..., 0] ** 2, n[..., 1] ** 2, 2 * n[..., 0] * n[..., 1]], axis=-1)  # (m,3,3)
    s = np.linalg.solve(A, eps_p[..., None])[..., 0]
    out = np.empty((len(cells), 2, 2))
    out[:, 0, 0], out[:, 1, 1] = s[:, 0], s[:, 1]
    out[:, 0, 1] = out[:, 1, 0] = s[:, 2]
    return out


def bond_prediction(sim) -> float:
    """Mean residual strain yy predicted from the bonds' plastic strains (see the docstring)."""
    m = sim.material
    ep = cell_plastic_strain(sim.points, sim.cells, sim.bond_states()["eps_p"])
    a = sim.cal.area
    P = (ep * a[:, None, None]).sum(0) / a.sum()
    tr = np.trace(P)
    dev = P - 0.5 * tr * np.eye(2)
    return float(0.5 * tr + (0.5 * m.K2 / m.mu) * dev[1, 1])


def reciprocal_prediction(sim, bottom, top, H, strain=1e-4) -> float:
    """Residual strain yy from the bonds' plastic strains by the reciprocal theorem (exact for
    an elastic unloading of the lattice): delta_r R1 = sum_b k l0^2 eps_p eps_1, with eps_1
    the bond strains and R1 the top reaction of the elastic (no plastic strain) lattice
    stretched to ``strain``, solved by dynamic relaxation."""
    from ti_swdvib.simulation import Simulation
    X = sim.points
    m = sim.material
    el = Simulation(sim.mesh, m, effects=("angles", "damping"), arch=sim.arch,
                    precision=sim.precision, damping=2.0 * axial_frequency(m, H))
    el.set_displacements(np.c_[-m.nu_plane * strain * X[:, 0], strain * X[:, 1]])
    el.fix(bottom, "y")
    el.fix(bottom[np.argmin(X[bottom, 0])], "x")
    g = el.fix(top, "y")
    el.relax(tol=1e-6, every=500)
    R1 = el.reaction(g)[1]
    x = X + el.displacements
    d = np.roll(x[sim.cells], -1, axis=1) - x[sim.cells]
    l0 = sim.cal.l0
    eps1 = (np.linalg.norm(d, axis=-1) - l0) / l0
    eps_p = sim.bond_states()["eps_p"]
    work = float((sim.cal.k * l0 ** 2 * eps_p * eps1).sum())
    return work / (R1 * H)  # delta_r / H (the elastic problem's strain cancels out)


def zero_crossing(strain, stress) -> float | None:
    """Strain where the stress first returns to zero after the maximum strain."""
    i0 = int(np.argmax(strain))
    for i in range(i0, len(stress) - 1):
        if stress[i] > 0 >= stress[i + 1]:
            f = stress[i] / (stress[i] - stress[i + 1])
            return float(strain[i] + f * (strain[i + 1] - strain[i]))
    return None


def plate_path(p, H, blend):
    """The top displacement [m] in real time: through the KNOTS (strain x H) exactly, with
    no velocity jump (half-cosine blends ``blend`` [s] wide)."""
    ts = p["time_scale"]
    return SmoothPiecewise(tuple(T * ts for T, _ in KNOTS),
                           tuple((p[k] if k else 0.0) * H for _, k in KNOTS), blend)


def crack_opening_probe(X, crack):
    """f(u) -> the pre-crack's opening [m] at its centre: u_y of its upper face minus u_y of
    its lower face, each interpolated linearly in x along the face's nodes."""
    cy, half_w, half_l = crack["center"][1], 0.5 * crack["width"], 0.5 * crack["length"]
    xc = crack["center"][0]
    tol = 1e-3 * crack["width"]
    faces = []
    for side in (1.0, -1.0):
        on = np.nonzero((np.abs(X[:, 1] - (cy + side * half_w)) < tol)
                        & (np.abs(X[:, 0] - xc) <= half_l + tol))[0]
        on = on[np.argsort(X[on, 0])]
        if len(on) < 2:
            raise ValueError("the pre-crack faces have fewer than two nodes each")
        faces.append(on)
    up, lo = faces

    def opening(u):
        return float(np.interp(xc, X[up, 0], u[up, 1]) - np.interp(xc, X[lo, 0], u[lo, 1]))
    return opening


def build(**params) -> Scene:
    p = validate(PARAMS, params)
    from ti_swdvib.geometry import plate_with_central_crack
    W, H = p["width"], p["height"]
    mesh = plate_with_central_crack(W, H, p["crack_length"], p["h"], crack_width=p["crack_width"],
                                    h_tip=min(p["h_tip"], p["h"]))
    mat = material_of(p, eps_b=float("inf"))
    ts = p["time_scale"]
    w1 = axial_frequency(mat, H)
    blend = min(p["blend"] * 2.0 * np.pi / w1, 2.0 * ts)  # [s]
    path = plate_path(p, H, blend)
    c = p["damping"] * w1
    X = mesh.points
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    opening = crack_opening_probe(X, mesh.crack)

    setup = uniaxial_supports(bottom, top, X, path)

    def measure(sim, g):
        u = sim.displacements
        return {"strain": float(u[top, 1].mean()) / H,
                "stress": sim.reaction(g["top"])[1] / (W * mat.thickness),
                "load_progress": sim.time / (20.0 * ts),
                "pseudo_time": sim.time / ts,
                "crack_opening": opening(u)}

    def finish(run):
        h = run.history
        T = h["pseudo_time"]
        return {"strain_at_T4": float(np.interp(4.0, T, h["strain"])),
                "strain_at_T10": float(np.interp(10.0, T, h["strain"])),
                "crack_opening_max": float(np.nanmax(h["crack_opening"])),
                "residual_strain": zero_crossing(h["strain"], h["stress"]),
                "residual_strain_bonds": reciprocal_prediction(run.sim, bottom, top, H),
                "residual_strain_homogeneous": bond_prediction(run.sim),
                "max_strain": float(h["strain"].max())}

    return Scene(name="precracked_plate", params=p, mesh=mesh, material=mat,
                 effects=("angles", "plasticity") + (("damping",) if c > 0 else ()), damping=c,
                 setup=setup, measure=measure, stop={"load_progress": 1.0}, finish=finish,
                 columns={"pseudo_time": "-", "crack_opening": "m"},
                 loading={"mode": "quasi-static", "path": "smooth piecewise-linear",
                          "pseudo_times": [k[0] for k in KNOTS],
                          "strains": [p[k[1]] if k[1] else 0.0 for k in KNOTS],
                          "time_scale": ts, "blend_s": blend, "rates": [float(r) for r in path.rates],
                          "damping_c": c},
                 expected_time=20.0 * ts, description="pre-cracked plate, load-unload (Figs. 6-7)")


if __name__ == "__main__":
    from ti_swdvib.runner import main
    raise SystemExit(main(__file__))
