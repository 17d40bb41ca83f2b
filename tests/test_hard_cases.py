"""Hard cases (issue 7): the engine pushed to its limits, each with a finite state, a bounded
energy balance and the physical outcome expected.

Figures quoted in the docstrings were measured on the CPU backend (2 cores, f64 unless
stated). Energy balances are taken as the largest |balance_error| over samples once the
energy scale is >= 1 % of its final value: at the very first steps the scale (external work
+ initial energy) is ~0 and the relative error is meaningless.

The regression tests at the end are the bugs this suite found (a node in two boundary
groups, the initial energy of set_velocities / set_displacements, f32 energy drift at
small strains); they failed before the fixes.
"""
import math
import warnings

import numpy as np
import pytest

from meshes import grid, stiffness_dt, tensor_cells
from ti_swdvib import InstabilityError, Material, PiecewiseLinear, Velocity
from ti_swdvib.geometry import rectangle, slit_specimen
from ti_swdvib.integrator import critical_dt
from ti_swdvib.loading import SteadyRate, edge_nodes
from ti_swdvib.material import calibrate
from ti_swdvib.mesh import Mesh
from ti_swdvib.runner import load_scene
from ti_swdvib.scene import axial_frequency
from ti_swdvib.simulation import Simulation

#: a stiff brittle rock (Case I when G_F is None)
ROCK = Material(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=None)
#: the paper's rock (rock_tension defaults): crack-band limit ~9 mm, every cell here softens
PAPER_ROCK = Material(E=5.17e9, nu=0.2, rho=2700, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2,
                      G_F=20.0)
ELASTIC = Material(E=30e9, nu=0.2, rho=2700, eps_y=1.0, eps_b=2.0)


# ---------------------------------------------------------------------------- helpers
class Balance:
    """Largest |balance_error| over the samples whose energy scale is >= 1 % of the last."""

    def __init__(self):
        self.rows = []

    def add(self, sim):
        e = sim.energies()
        out = e["kinetic"] + e["stored"] + e["plastic"] + e["fracture"] + e["damping"]
        scale = max(abs(e["external"]) + abs(sim.initial_energy), out)
        self.rows.append((scale, e["balance_error"]))
        return e

    @property
    def worst(self) -> float:
        s = np.array(self.rows)
        keep = s[:, 0] >= 0.01 * s[-1, 0]
        return float(np.abs(s[keep, 1]).max())


def pull_setup(sim, path):
    """Bottom held in y (its left-most node also in x), top driven in y by ``path``: no node
    is in two groups with different paths (see test_node_in_two_groups...)."""
    X = sim.points
    bottom = edge_nodes(X, "bottom")
    sim.fix(bottom, "y")
    sim.fix(bottom[np.argmin(X[bottom, 0])], "x")
    return sim.prescribe(edge_nodes(X, "top"), path, components="y")


def run_to_drop(sim, group, area, chunk=200, drop=0.2, max_steps=200_000, balance=None):
    """Step until the stress has fallen below ``drop`` x peak after bonds broke.
    Returns (peak stress [Pa], stress history, steps of the samples)."""
    peak, hist, steps = -math.inf, [], []
    while sim.n_steps < max_steps:
        sim.step(chunk)
        s = sim.reaction(group)[1] / area
        hist.append(s)
        steps.append(sim.n_steps)
        peak = max(peak, s)
        if balance is not None:
            balance.add(sim)
        if sim.broken_bonds() > 0 and s < drop * peak:
            return peak, np.array(hist), np.array(steps)
    raise AssertionError(f"no post-peak drop in {max_steps} steps (peak {peak:.4g} Pa)")


def tensor_grid(xs, ys) -> Mesh:
    """Triangles of the tensor grid xs x ys, alternating diagonals (as tests/meshes.grid)."""
    X, Y = np.meshgrid(xs, ys)
    return Mesh(np.c_[X.ravel(), Y.ravel()], tensor_cells(len(xs) - 1, len(ys) - 1))


def signed_areas(sim) -> np.ndarray:
    x = (sim.points + sim.displacements)[sim.cells]
    a, b = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


# ------------------------------------------------------------- 1. dt = 0.95 critical
def test_dt_095_of_critical_for_1e5_loaded_steps():
    """Measured: 1e5 steps (144 cells) through pre-peak, peak (step ~40000) and post-peak
    failure (30 of 432 bonds broken); worst |balance| 0.66 %; 4-8 s."""
    mesh = grid(6, 12, 0.01, 0.02, jitter=0.2)
    mat = ROCK.replace(G_F=200.0)  # every cell within the crack-band limit: soft failure
    sim = Simulation(mesh, mat, dt_safety=0.95)
    assert len(sim.cal.snapback_cells) == 0
    assert sim.dt == pytest.approx(0.95 * sim.critical_dt, rel=1e-12)
    top = pull_setup(sim, Velocity(0.004))
    bal, r = Balance(), []
    for _ in range(20):
        sim.step(5000)  # raises InstabilityError on NaN/Inf
        bal.add(sim)
        r.append(sim.reaction(top)[1])
    assert sim.n_steps == 100_000
    assert np.all(np.isfinite(sim.displacements)) and np.all(np.isfinite(sim.velocities))
    i_peak = int(np.argmax(r))
    assert 2 <= i_peak <= 17, r  # the peak lies inside the run: pre- and post-peak both covered
    assert sim.broken_bonds() > 0
    e = sim.energies()
    assert e["kinetic"] <= e["external"]  # no energy from nowhere
    assert bal.worst < 0.02, bal.worst


# ------------------------------------------------------------------ 2. sliver cells
def test_sliver_cells_pulled_to_failure():
    """A column of width dx/200 (aspect ratio 100): the Gershgorin critical dt drops 12x
    (3.15e-8 s vs 3.73e-7 s), stays below the exact 2/omega_max (3.65e-8 s, ratio 0.86), and
    a step 5 % above the exact bound blows up. Pulled at dt = critical_dt to failure
    (10000 steps, 59 of 504 bonds broken): worst |balance| 0.006 % with the Cauchy-Born
    calibration, 2.8 % with the isotropic fit and the corrected onset (the defaults; 1.66 %
    with onset "local": the right-angled cells of this grid cannot be isotropic with
    non-negative stiffnesses, and the sliver's fitted corners are stiff)."""
    W, H, n = 0.01, 0.02, 6
    dx = W / n
    xs = np.linspace(0, W, n + 1)
    ys = np.linspace(0, H, 2 * n + 1)
    xs_sliver = np.sort(np.r_[xs, xs[3] + dx / 200])
    regular, mesh = tensor_grid(xs, ys), tensor_grid(xs_sliver, ys)
    assert mesh.quality()["max_aspect_ratio"] >= 50
    mat = ROCK.replace(G_F=50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # regular cells are above the crack-band limit
        dt_regular = critical_dt(regular.points, regular.cells,
                                 calibrate(mat, regular.points, regular.cells))
        sim = Simulation(mesh, mat, dt_safety=1.0)
    assert sim.critical_dt < 0.2 * dt_regular
    exact = stiffness_dt(sim)
    assert 0.8 * exact <= sim.critical_dt <= exact  # a true and not wildly conservative bound
    top = pull_setup(sim, Velocity(0.2))
    bal = Balance()
    peak, _, _ = run_to_drop(sim, top, W, chunk=1000, balance=bal)
    assert np.all(np.isfinite(sim.displacements))
    assert peak > 0 and sim.broken_bonds() > 0
    assert bal.worst < 0.035, bal.worst
    # the bound is needed: just above the exact stable step the same lattice blows up
    probe = Simulation(mesh, ELASTIC, effects=("angles",), dt=sim.critical_dt)
    probe.dt = 1.05 * exact  # bypass the guard on purpose
    probe.set_displacements(1e-9 * np.random.default_rng(0).normal(size=mesh.points.shape))
    with pytest.raises(InstabilityError):
        probe.step(20_000)


# ------------------------------------------------------------- 3. Poisson limits
def _static_moduli(mesh, mat, strain=1e-4):
    """(E, nu) in-plane from the reaction and lateral contraction at static equilibrium."""
    W = float(np.ptp(mesh.points[:, 0]))
    H = float(np.ptp(mesh.points[:, 1]))
    c = 2.0 * math.pi * mat.wave_speed / (4.0 * H)
    sim = Simulation(mesh, mat, effects=("angles", "damping"), damping=c)
    X = mesh.points
    sim.set_displacements(np.c_[-mat.nu_plane * strain * X[:, 0], strain * X[:, 1]])
    bottom, top = edge_nodes(X, "bottom"), edge_nodes(X, "top")
    sim.fix(bottom, "y")
    sim.fix(bottom[np.argmin(X[bottom, 0])], "x")
    g_top = sim.fix(top, "y")
    sim.relax(tol=1e-7, every=500)
    assert np.all(np.isfinite(sim.displacements))
    stress = sim.reaction(g_top)[1] / (W * mat.thickness)
    u = sim.displacements
    lateral = (u[edge_nodes(X, "right"), 0].mean() - u[edge_nodes(X, "left"), 0].mean()) / W
    return stress / strain, -lateral / strain, sim


@pytest.fixture(scope="module")
def patch_mesh():
    return rectangle(0.05, 0.1, 4e-3)


@pytest.mark.parametrize("calibration", ["cauchy-born", "isotropic"])
@pytest.mark.parametrize("nu,plane", [(1 / 3, "stress"), (0.333, "stress"),
                                      (0.25, "strain"), (0.249, "strain")])
def test_poisson_ratio_at_and_below_the_plane_limit(patch_mesh, nu, plane, calibration):
    """Cauchy-Born: lambda = 0 at the limit (bonds only). Measured (744-cell gmsh mesh): E
    within -0.17 %, nu_plane +0.0023 at and just below both limits (nu_plane = 1/3 in both
    planes at the limit). Isotropic fit: the flatter cells need corners also at the limit
    (a regular cell would need negative ones, which the fit does not give), E +0.57 %,
    nu_plane -0.0076 at the limit. Note: on the right-triangle grids of tests/meshes.py the lattice is far
    from isotropic (nu 0.19 vs 1/3, E +19 % at the limit; nu 0.14 vs 0.2 at nu = 0.2), so
    these checks need an unstructured mesh."""
    mat = Material(E=30e9, nu=nu, plane=plane, eps_y=1.0, eps_b=2.0, calibration=calibration)
    at_limit = nu == Material.nu_limit(plane)
    E, nu_eff, sim = _static_moduli(patch_mesh, mat)
    if calibration == "isotropic":
        assert np.all(sim.cal.lam >= 0.0) and np.any(sim.cal.lam > 0.0)
        assert abs(E / mat.E_plane - 1) < 0.008, E / mat.E_plane - 1
        assert abs(nu_eff - mat.nu_plane) < 0.01, (nu_eff, mat.nu_plane)
        return
    if at_limit:
        assert mat.mu3 == 0.0 and np.all(sim.cal.lam == 0.0)
    else:
        assert np.all(sim.cal.lam > 0.0)
    assert abs(E / mat.E_plane - 1) < 0.003, E / mat.E_plane - 1
    assert abs(nu_eff - mat.nu_plane) < 0.004, (nu_eff, mat.nu_plane)


# -------------------------------------------------------------- 4. fragmentation
@pytest.mark.parametrize("regularization", ["cell", "paper"])
def test_fragmentation_at_20_m_per_s(regularization):
    """Biaxial expansion of a 10 mm square, Case I: initial velocity field v = rate (x - xc),
    edges (corners left free) prescribed at +-20 m/s (rate 4000 1/s), 288 cells. Measured
    after 10 us (240 steps at dt_safety 0.5): 66 % of the bonds broken, 31 % of the cells
    fully broken, worst |balance| 0.41 %. The error of a bond dropping to zero inside a
    step is O(dt): on a 200-cell version 1.9 % at dt_safety 0.9, 0.46 % at 0.3, 0.16 % at
    0.1. Fully detached nodes fly ballistically. At 50 m/s 100 % of the bonds break.
    Regularization "cell": whole cells fail (their bonds still resist compression, so the
    ballistic check is the paper's); the step a cell fails in books the mean of the
    energies at its two ends."""
    W = 0.01
    mesh = grid(12, 12, W, W, jitter=0.25)
    sim = Simulation(mesh, ROCK.replace(regularization=regularization), dt_safety=0.5)
    X = mesh.points
    xc = X.mean(axis=0)
    v_edge = 20.0
    rate = v_edge / (W / 2)
    corners = np.nonzero(((X[:, 0] == 0) | (X[:, 0] == W)) & ((X[:, 1] == 0) | (X[:, 1] == W)))[0]
    for side, direction, sign in (("left", (1, 0), -1), ("right", (1, 0), 1),
                                  ("bottom", (0, 1), -1), ("top", (0, 1), 1)):
        nodes = np.setdiff1d(edge_nodes(X, side), corners)
        sim.prescribe(nodes, Velocity(sign * v_edge), direction=direction,
                      components="x" if direction[0] else "y")
    sim.set_velocities(rate * (X - xc))  # after prescribe: see test_set_velocities_before...
    bal = Balance()
    n = int(10e-6 / sim.dt) // 20
    for _ in range(20):
        sim.step(n)
        bal.add(sim)
    assert np.all(np.isfinite(sim.displacements))
    broken = sim.broken_bonds() / sim.n_bonds
    assert broken > 0.5, broken  # most bonds (measured 0.66)
    assert (sim.damage() == 1).mean() > 0.25
    assert bal.worst < 0.02, bal.worst
    if regularization == "cell":
        return
    # nodes all of whose cells are fully broken carry no force and keep their velocity
    dead = sim.state.alive.to_numpy() == 0
    free = np.ones(sim.n_nodes, bool)
    free[np.unique(mesh.cells[~dead].ravel())] = False
    free &= sim.free_components().all(axis=1)
    assert free.sum() > 0
    assert np.all(sim.internal_forces()[free] == 0.0)
    v1 = sim.velocities[free]
    sim.step(100)
    assert np.array_equal(sim.velocities[free], v1)


# --------------------------------------------------------------------- 5. impact
def test_impact_at_50_m_per_s_compressive_wave():
    """Top edge driven down at 50 m/s into a 10 x 40 mm bar on rollers (uniaxial strain
    1.5 %), Case I, 642 cells, 144 steps. Measured: top stress -1.01 rho c v before the
    wave returns, bottom reaction 0 (2e-13) before arrival and 2.01 rho c v after the
    reflection from the fixed end, worst |balance| 0.013 %; 21 of 1926 bonds (1.1 %) break,
    at the free top corners (Poisson expansion) and in the lattice's dispersive ringing
    behind the shock (none at 10 m/s)."""
    W, H = 0.01, 0.04
    mesh = rectangle(W, H, 1.25e-3)
    sim = Simulation(mesh, ROCK)
    X = mesh.points
    top_nodes = edge_nodes(X, "top")
    # rollers on the sides, without the top corners (a node in two groups is mis-driven)
    sides = np.setdiff1d(np.r_[edge_nodes(X, "left"), edge_nodes(X, "right")], top_nodes)
    bottom = sim.fix(edge_nodes(X, "bottom"), "y")
    sim.fix(sides, "x")
    v = 50.0
    top = sim.prescribe(top_nodes, Velocity(-v), components="y")
    c = ROCK.wave_speed
    sigma = ROCK.rho * c * v
    t_arr = H / c
    bal, rows = Balance(), []
    n = max(int(t_arr / sim.dt / 20), 1)
    while sim.time < 1.8 * t_arr:
        sim.step(n)
        bal.add(sim)
        rows.append((sim.time / t_arr, sim.reaction(top)[1] / W / sigma,
                     sim.reaction(bottom)[1] / W / sigma))
    t, s_top, s_bot = np.array(rows).T
    assert np.all(np.isfinite(sim.displacements))
    assert np.all(s_top[t > 0.1] < 0)  # the boundary pushes: compression
    assert abs(s_top[(t > 0.1) & (t < 1.0)].mean() + 1) < 0.1
    assert np.all(np.abs(s_bot[t < 0.6]) < 0.01)  # nothing before the wave arrives
    assert abs(s_bot[t > 1.15].mean() - 2) < 0.15  # doubled at the fixed end
    assert sim.broken_bonds() / sim.n_bonds < 0.03
    assert bal.worst < 0.005, bal.worst


# ------------------------------------------------------------------ 6. compression
def _compress(mesh, mat, effects, strain=0.05, rate=100.0):
    H = float(np.ptp(mesh.points[:, 1]))
    w1 = axial_frequency(mat, H)
    sim = Simulation(mesh, mat, effects=effects, damping=0.5 * w1)
    path = SteadyRate(-rate * H, 2 * 2 * math.pi / w1)
    top = pull_setup(sim, path)
    T = path.time_to(-strain * H)
    n = int(T / sim.dt / 40) + 1
    bal, rows, inverted = Balance(), [], 0
    X = mesh.points
    while sim.time < T:
        sim.step(n)
        bal.add(sim)
        inv = signed_areas(sim) < 0
        inverted = max(inverted, int(inv.sum()))
        rows.append((-sim.displacements[edge_nodes(X, "top"), 1].mean() / H,
                     sim.reaction(top)[1], sim.broken_bonds()))
    return sim, np.array(rows), bal, inverted


def test_compression_to_5_percent_elastoplastic_monotone():
    """No fracture: the compressive reaction rises monotonically to 5 % strain (2720 steps),
    secant modulus -1.8 % from E_plane; worst |balance| 9e-5; no cell inverts."""
    mesh = grid(8, 16, 0.01, 0.02, jitter=0.2)
    mat = ROCK.replace(eps_b=math.inf)
    sim, rows, bal, inverted = _compress(mesh, mat, ("angles", "plasticity", "damping"))
    strain, R, _ = rows.T
    assert strain[-1] >= 0.05
    assert np.all(np.isfinite(sim.displacements))
    assert np.all(R[1:] < 0) and np.all(np.diff(R) < 0)  # compressive, growing
    assert abs(-R[-1] / 0.01 / strain[-1] / mat.E_plane - 1) < 0.05
    assert bal.worst < 1e-3, bal.worst


def test_compression_to_5_percent_with_fracture_and_inverted_cells():
    """Case I: lateral (splitting) failure from 0.68 % strain, collapse after the peak at
    3.05 % (reaction -8.0 MN, 800 MPa), then 9 cells inverted with the state finite.
    Measured: the reaction is compressive and grows until the collapse; afterwards it stays
    ~0 (never tensile beyond 0.12 % of the peak); 87 % of the bonds broken; worst |balance|
    0.29 %. The inverted cells are all fully broken (their corners carry nothing): inverted
    cells with live corners are checked in the next test. With onset "local": with the
    corrected onset (the default) the same mesh splits without inverting a cell."""
    mesh = grid(8, 16, 0.01, 0.02, jitter=0.2)
    sim, rows, bal, inverted = _compress(mesh, ROCK.replace(onset="local"),
                                         ("angles", "plasticity", "fracture", "damping"))
    strain, R, broken = rows.T
    assert strain[-1] >= 0.05
    assert np.all(np.isfinite(sim.displacements)) and np.all(np.isfinite(sim.internal_forces()))
    i_peak = int(np.argmin(R))
    assert np.all(np.diff(R[:i_peak + 1]) < 0)  # monotone up to the peak
    assert np.all(R < 0.01 * abs(R[i_peak]))  # never significantly tensile
    assert inverted > 0  # atan2 corners of inverted cells stay well defined
    assert broken[-1] > 0
    assert bal.worst < 0.01, bal.worst


@pytest.mark.parametrize("calibration", ["cauchy-born", "isotropic"])
def test_inverted_cell_forces_are_minus_energy_gradient(calibration):
    """One free triangle, mirrored through an edge (bonds at rest, corners at -2 theta0),
    pushed past that edge, and exactly degenerate: forces finite and = -grad W (central
    differences, rel. 1e-8; measured 4.6e-10 mirrored, 4e-11 inverted and collinear); free
    dynamics from the mirrored state conserve energy to 3e-5 (measured: worst |balance|
    1.35e-5 over 1e4 steps, an oscillation of the leapfrog in a cell far from linear, no
    drift: 1.5e-5 over 3e4). The mirrored cell is metastable (its area never changes sign):
    the corner energy lambda (2 theta0)^2 / 2 stays trapped by the bonds. With the isotropic
    fit (corner stiffnesses 2.1e5, 0, 8.0e4 J/rad^2 here, against 1.13e5 each) the forces
    are still -grad W, but the mirrored cell is not trapped: within 25 steps its apex passes
    through the opposite edge, where a corner angle jumps by 2 pi (the energy of an intact
    cell is discontinuous at zero area), and the energy is not conserved. Intact cells
    crushed flat are a limitation of the corner angles; the free dynamics are checked for
    the Cauchy-Born cell only."""
    mesh = Mesh(np.array([[0.0, 0.0], [1e-2, 0.0], [3e-3, 8e-3]]), np.array([[0, 1, 2]]))
    sim = Simulation(mesh, ELASTIC.replace(calibration=calibration), effects=("angles",))

    def stored(u):
        sim.set_displacements(u)
        return sim.energies()["stored"]

    for uy in (-16e-3, -9e-3, -8e-3):  # mirrored, inverted, collinear (zero area)
        u = np.zeros((3, 2))
        u[2, 1] = uy
        sim.set_displacements(u)
        f = sim.internal_forces()
        assert np.all(np.isfinite(f)) and math.isfinite(sim.energies()["stored"])
        h = 3e-8  # at 1 nm the difference of the energies is round-off: 1.5e-8
        fd = np.zeros_like(u)
        for i in range(3):
            for d in range(2):
                up, um = u.copy(), u.copy()
                up[i, d] += h
                um[i, d] -= h
                fd[i, d] = -(stored(up) - stored(um)) / (2 * h)
        assert np.abs(fd - f).max() < 1e-8 * np.abs(f).max(), (uy, fd, f)
    if calibration == "isotropic":
        return
    u = np.zeros((3, 2))
    u[2, 1] = -16e-3
    sim.set_displacements(u)
    sim.set_velocities(np.zeros((3, 2)))  # registers E_0 (see test_set_displacements...)
    areas, worst = [], 0.0
    for _ in range(100):
        sim.step(100)
        worst = max(worst, abs(sim.energies()["balance_error"]))
        areas.append(signed_areas(sim)[0])
    assert worst < 3e-5, worst
    assert max(areas) < 0  # stays inverted


# ---------------------------------------------------------------- 7. edge crack
@pytest.mark.parametrize("regularization", ["cell", "paper"])
def test_edge_crack_grows_from_the_inner_tip(regularization):
    """Slit from outside the left edge to x = 8 mm (one inner tip), pulled at 0.5 m/s.
    Measured: first broken cell 0.14 mm from the tip, 43 broken cells from x = 7.9 mm across
    the ligament to x = 19.3 mm (W = 20 mm), nothing at the mouth; peak 2.7 MPa, 1200 steps,
    worst |balance| 0.06 %."""
    W, H, h, h_tip = 0.02, 0.04, 2e-3, 5e-4
    mesh = slit_specimen(W, H, 0.012, 90.0, h, center=(0.002, 0.02), h_tip=h_tip,
                         refine_radius=1.5e-3)
    assert mesh.tips.shape == (1, 2) and np.allclose(mesh.tips[0], [0.008, 0.02])
    tip = mesh.tips[0]
    sim = Simulation(mesh, PAPER_ROCK.replace(regularization=regularization))
    top = pull_setup(sim, Velocity(0.5))
    c = mesh.centroids()
    first = None
    bal = Balance()
    peak = -math.inf
    while True:
        sim.step(100)
        bal.add(sim)
        s = sim.reaction(top)[1] / W
        peak = max(peak, s)
        d = sim.damage()
        if first is None and np.any(d > 0):
            first = np.linalg.norm(c[d > 0] - tip, axis=1).min()
        if sim.broken_bonds() > 0 and s < 0.2 * peak:
            break
        assert sim.n_steps < 20_000
    # cracked cells (with "cell", the cells softening a little at the mouth's corner are not)
    broken = c[sim.damage() > (0.0 if regularization == "paper" else 0.5)]
    assert first < 2 * h_tip, first
    assert broken[:, 0].min() > tip[0] - h_tip  # not at the mouth / slit flanks
    assert broken[:, 0].max() > W - 2 * h  # through the ligament
    assert bal.worst < 0.01, bal.worst


# ------------------------------------------------------------- 8. dip 0 vs dip 90
@pytest.mark.slow
def test_rock_tension_dip0_peak_above_dip90():
    """Coarse rock_tension (h 5 mm, h_tip 2 mm). Measured: peak 3.17 MPa at dip 0 vs
    2.27 MPa at dip 90 (x1.40), both to the post-peak drop, balance <= 0.14 %; 7-19 s.
    The ordering over dips 0, 45, 90 runs by default on the sweep's coarse mesh
    (tests/test_sweep.py)."""
    kw = dict(h=5e-3, h_tip=2e-3, refine_radius=2e-3, strain_rate=0.2, quiet=True)
    peaks = {}
    for dip in (0.0, 90.0):
        run = load_scene("rock_tension", dip=dip, **kw)
        reason = run.run(progress=False)
        s = run.summary()
        assert "post-peak drop" in reason, reason
        assert s["energy_balance_error"] < 0.02 and s["broken_bonds"] > 0
        assert np.all(np.isfinite(run.history["stress"]))
        peaks[dip] = s["peak_stress"]
    assert peaks[0.0] > 1.1 * peaks[90.0], peaks


# ---------------------------------------------------- 10. fine to coarse crack path
def test_crack_runs_from_fine_into_coarse_mesh():
    """Central slit with h_tip = h / 10 (0.3 mm tips in a 3 mm mesh), pulled at 0.5 m/s.
    1422 cells. Measured: softening starts at the tips (within 0.31 mm, step 200); at the
    drop (1800 steps) 25 refined and 12 coarse cells have broken bonds; worst |balance|
    0.04 %. Note: the first *broken* bonds (step 1050) are in coarse cells 5.7 mm from the
    tips: eps_f - P_b scales as 1/sqrt(area) (crack band), so refined cells soften long
    before they break (eps_f up to 43 eps_b) and damage() alone does not show where a crack
    starts on a graded mesh."""
    W, H, h, h_tip = 0.02, 0.04, 3e-3, 3e-4
    mesh = slit_specimen(W, H, 0.006, 90.0, h, h_tip=h_tip, refine_radius=2e-3)
    size = np.sqrt(2 * mesh.areas())  # leg of the equivalent right isosceles cell
    fine, coarse = size < 2 * h_tip, size > 0.5 * h
    assert fine.sum() > 100 and coarse.sum() > 50
    sim = Simulation(mesh, PAPER_ROCK)
    assert len(sim.cal.snapback_cells) == 0
    top = pull_setup(sim, Velocity(0.5))
    c = mesh.centroids()
    P_b = (1 - PAPER_ROCK.alpha) * (PAPER_ROCK.eps_b - PAPER_ROCK.eps_y) * (1 + 1e-9)
    bal = Balance()
    first = None
    peak = -math.inf
    while True:
        sim.step(100 if first is not None else 20)  # finely until the first cell softens
        bal.add(sim)
        s = sim.reaction(top)[1] / W
        peak = max(peak, s)
        # a cell past its peak: softening (regularization "cell": its bonds only harden,
        # so their plastic strain says nothing of failure) or a bond past P_b ("paper")
        failing = sim.damage() > 0
        if not sim.cell_softening:
            failing |= (sim.bond_states()["eps_p"] > P_b).any(axis=1)
        if first is None and np.any(failing):
            first = np.linalg.norm(c[failing][:, None] - mesh.tips[None], axis=2).min(1).max()
        if sim.broken_bonds() > 0 and s < 0.2 * peak:
            break
        assert sim.n_steps < 20_000
    d = sim.damage()
    assert first < 2 * h_tip, first  # every first softening cell is at a tip
    assert (d[fine] > 0).sum() >= 5 and (d[coarse] > 0).sum() >= 3
    assert np.all(np.isfinite(sim.displacements))
    assert bal.worst < 0.01, bal.worst


# ------------------------------------------------- 11. a cell broken from outside
def test_fully_broken_cell_inside_a_loaded_lattice():
    """All six alive bits of the central cell cleared before loading, then pulled (Case I).
    Measured: its force slots stay exactly 0; the crack nucleates at its neighbours (first
    break in an adjacent cell, at 79 % of the intact specimen's peak load, measured apart);
    4000 steps. energies() books 0.062 J of 'fracture' for the three cleared bonds although
    no work was done (dissipation is a function of the bond state), so the balance is taken
    net of it: worst 0.99 % (Case I breaks, as in the 0.95-dt case)."""
    W, H = 0.01, 0.02
    mesh = grid(8, 16, W, H, jitter=0.2)
    # the paper's bond bookkeeping (a failed cell of regularization "cell" still resists
    # compression: tests/test_forces.py checks it against the numpy reference)
    sim = Simulation(mesh, ROCK.replace(regularization="paper"))
    c = mesh.centroids()
    dead = int(np.argmin(np.linalg.norm(c - [W / 2, H / 2], axis=1)))
    alive = sim.state.alive.to_numpy()
    alive[dead] = 0
    sim.state.alive.from_numpy(alive)
    phantom = sim.energies()["fracture"]
    kl2 = sim.cal.k[dead] * sim.cal.l0[dead] ** 2
    P_b = (1 - ROCK.alpha) * (ROCK.eps_b - ROCK.eps_y)
    assert phantom == pytest.approx((kl2 * (ROCK.eps_b - P_b) * ROCK.eps_hat / 2).sum(), rel=1e-12)
    pull_setup(sim, Velocity(0.2))
    neighbours = np.nonzero(np.isin(mesh.cells, mesh.cells[dead]).any(axis=1))[0]
    first = None
    worst = 0.0
    for _ in range(40):
        sim.step(100)
        cf = sim.cell_forces()
        assert np.all(cf[dead] == 0.0)
        e = sim.energies()
        out = e["kinetic"] + e["stored"] + e["plastic"] + e["fracture"] - phantom
        if e["external"] > 0.1:
            worst = max(worst, abs(e["external"] - out) / e["external"])
        if first is None:
            broken = np.setdiff1d(np.nonzero(sim.damage() > 0)[0], [dead])
            if len(broken):
                first = broken
    assert sim.n_steps == 4000 and np.all(np.isfinite(sim.displacements))
    assert first is not None and np.all(np.isin(first, neighbours)), first
    assert worst < 0.02, worst


# --------------------------------------------------------------- extra: plasticity
def test_plastic_cycling_shakes_down():
    """Tension-compression cycles +-2e-3 (eps_y = 1e-3, hardening, no peak), quasi-static.
    Bonds yield only in tension and compression is elastic, so the second and third
    tension legs to the same strain add almost no plastic work (shakedown); unloading slope
    = loading slope. Measured: plastic work 4.18 J after the first leg, 4.27 J after five
    (+2 %); unloading slope -0.8 % from the loading one; worst |balance| 0.015 %."""
    W, H = 0.01, 0.02
    mesh = grid(6, 12, W, H, jitter=0.2)
    mat = ROCK.replace(eps_b=math.inf)
    w1 = axial_frequency(mat, H)
    leg = 20 * 2 * math.pi / w1
    amp = 2e-3 * H
    times = tuple(leg * np.arange(6))
    values = (0.0, amp, -amp, amp, -amp, amp)
    sim = Simulation(mesh, mat, effects=("angles", "plasticity", "damping"), damping=0.5 * w1)
    top = pull_setup(sim, PiecewiseLinear(times, values))
    bal = Balance()
    plastic_at, rows = [], []
    n = int(leg / sim.dt / 20)
    for k in range(5):
        while sim.time < times[k + 1]:
            sim.step(min(n, max(int(math.ceil((times[k + 1] - sim.time) / sim.dt)), 1)))
            e = bal.add(sim)
            rows.append((sim.displacements[edge_nodes(mesh.points, "top"), 1].mean() / H,
                         sim.reaction(top)[1] / W))
        plastic_at.append(e["plastic"])
    assert np.all(np.isfinite(sim.displacements))
    p1, p2, p3, p4, p5 = plastic_at
    assert p1 > 0
    assert p5 - p1 < 0.05 * p1, plastic_at  # shakedown
    assert np.all(np.diff(plastic_at) >= -1e-12 * p1)  # dissipation never decreases
    eps, s = np.array(rows).T
    k0 = np.polyfit(eps[:5], s[:5], 1)[0]
    first_unload = (np.arange(len(eps)) >= 20) & (np.arange(len(eps)) < 25)
    k1 = np.polyfit(eps[first_unload], s[first_unload], 1)[0]
    assert abs(k1 / k0 - 1) < 0.05, (k0, k1)
    assert bal.worst < 0.01, bal.worst


# -------------------------------------------------------- extra: bookkeeping bugs
def test_node_in_two_groups_keeps_each_component_on_its_own_path():
    mesh = grid(2, 2, 0.01, 0.01)
    X = mesh.points
    corner = int(np.argmin(X[:, 0] - X[:, 1]))  # top-left
    results = []
    for order in ("fix first", "prescribe first"):
        sim = Simulation(mesh, ELASTIC, effects=("angles",))
        v = 1.0
        if order == "fix first":
            sim.fix(edge_nodes(X, "left"), "x")
            sim.prescribe(edge_nodes(X, "top"), Velocity(v), components="y")
        else:
            sim.prescribe(edge_nodes(X, "top"), Velocity(v), components="y")
            sim.fix(edge_nodes(X, "left"), "x")
        sim.step(10)
        results.append(sim.displacements[corner] - [0.0, v * sim.time])
    assert np.allclose(results, 0.0, atol=1e-12), results


def test_set_velocities_before_prescribe_gives_the_same_balance():
    W = 0.01
    mesh = grid(6, 6, W, W, jitter=0.2)
    X = mesh.points
    v0 = 4000.0 * (X - X.mean(axis=0))
    out = []
    for first in ("velocities", "prescribe"):
        sim = Simulation(mesh, ELASTIC, effects=("angles",))
        if first == "velocities":
            sim.set_velocities(v0)
        sim.prescribe(edge_nodes(X, "left"), Velocity(-20.0), direction=(1, 0), components="x")
        if first == "prescribe":
            sim.set_velocities(v0)
        sim.step(50)
        out.append(sim.energies()["balance_error"])
    assert abs(out[1]) < 1e-3, out
    assert abs(out[0] - out[1]) < 1e-3, out


def test_set_displacements_initial_energy_is_booked():
    mesh = grid(4, 8, 0.01, 0.02, jitter=0.25)
    X = mesh.points
    sim = Simulation(mesh, ELASTIC, effects=("angles",))
    sim.set_displacements(1e-6 * np.c_[np.sin(math.pi * X[:, 1] / 0.02), 0 * X[:, 0]])
    assert sim.energies()["stored"] > 0
    sim.step(1000)
    assert abs(sim.energies()["balance_error"]) < 1e-4


# ------------------------------------------------ f32 (last: its own runtime)
def _f32_free_vibration(amp, steps):
    """Elastic free vibration in f32 with zero linear and angular momentum: returns the
    largest |E/E0 - 1| over the run."""
    mesh = grid(4, 8, 0.01, 0.02, jitter=0.25)
    X = mesh.points
    sim = Simulation(mesh, ELASTIC, effects=("angles",), precision="f32")
    v0 = amp * np.c_[np.sin(math.pi * X[:, 1] / 0.02), np.cos(math.pi * X[:, 0] / 0.01)]
    m = sim.cal.node_mass
    v0 -= (m[:, None] * v0).sum(0) / m.sum()
    r = X - (m[:, None] * X).sum(0) / m.sum()
    omega = (m * (r[:, 0] * v0[:, 1] - r[:, 1] * v0[:, 0])).sum() / (m * (r ** 2).sum(1)).sum()
    v0 -= omega * np.c_[-r[:, 1], r[:, 0]]
    sim.set_velocities(v0)
    E0 = sim.energies()["kinetic"]
    drift = []
    for _ in range(20):
        sim.step(steps // 20)
        e = sim.energies()
        drift.append((e["kinetic"] + e["stored"]) / E0 - 1)
    assert sim.n_steps == steps and np.all(np.isfinite(sim.displacements))
    return float(np.abs(drift).max())


@pytest.mark.own_runtime("f32")
def test_f32_free_vibration_1e5_steps():
    """The default suite's f32 run: 1e5 steps of the vibration below at 1 m/s. Measured
    largest drift 8.6e-6 with the Cauchy-Born calibration, 3.7e-5 with the isotropic fit
    (4.0e-6 at 0.01 m/s); ~3 s. The cancelling forms of the f32 bug drifted by orders of
    magnitude more."""
    drift = _f32_free_vibration(1.0, 100_000)
    assert drift < 6e-5, drift


@pytest.mark.slow
def test_f32_long_free_vibration_at_fracture_strains():
    """1e6 f32 steps, 64 cells, vibration strain ~1.6e-3 (1 m/s): measured largest drift
    |E/E0 - 1| = 9.6e-6 with the Cauchy-Born calibration, 3.4e-5 with the isotropic fit
    (f64: 5e-8); ~12 s. Before strains and corner changes were taken from displacement
    differences (physics/forces.py _kinematics) it was 3.2 %."""
    drift = _f32_free_vibration(1.0, 1_000_000)
    assert drift < 6e-5, drift


@pytest.mark.slow
def test_f32_long_free_vibration_small_amplitude():
    """The same at 0.01 m/s (strain ~2e-5), where the cancelling forms heated the lattice
    to E/E0 = 457: measured 6.4e-6 now."""
    drift = _f32_free_vibration(0.01, 1_000_000)
    assert drift < 3e-5, drift


@pytest.mark.slow
def test_f32_fracture_peak_matches_f64():
    """The same dynamic pull to failure (G_F softening) in f64 and f32. Measured: peaks equal
    to 2e-5 (46.44 MPa), the same 35 broken bonds, worst |balance| 0.30 % / 0.31 %."""
    W, H = 0.01, 0.02
    mesh = grid(8, 16, W, H, jitter=0.2)
    mat = ROCK.replace(G_F=100.0)
    out = {}
    for precision in ("f64", "f32"):
        sim = Simulation(mesh, mat, precision=precision)
        top = pull_setup(sim, Velocity(0.2))
        bal = Balance()
        peak, _, _ = run_to_drop(sim, top, W, chunk=50, balance=bal)
        out[precision] = (peak, sim.broken_bonds(), bal.worst)
    (p64, b64, e64), (p32, b32, e32) = out["f64"], out["f32"]
    assert abs(p32 / p64 - 1) < 1e-3, out
    assert abs(b32 - b64) <= 0.2 * b64, out
    assert e64 < 0.01 and e32 < 0.01, out
