"""The Taichi kernels on tetrahedra (3D): against the numpy reference, -grad W, the P-wave
speed, and the energy balance of a bar that cracks."""
import math

import numpy as np
import pytest

from meshes import fd_forces, load_softening_case, random_tets, update_pass
from ti_swdvib import Material, Ramp, Velocity, reference as ref
from ti_swdvib.cells import TETRAHEDRON as TET
from ti_swdvib.geometry import box
from ti_swdvib.loading import edge_nodes
from ti_swdvib.simulation import Simulation

pytestmark = pytest.mark.filterwarnings("ignore:.*crack-band")

ELASTIC = Material(E=30e9, nu=0.2, rho=2700, eps_y=1.0, eps_b=2.0)


def _states(m, seed):
    """Plastic strains and alive masks over every branch (some bonds and corners dead)."""
    rng = np.random.default_rng(seed)
    eps_p = rng.choice([0.0, 1e-4, 8e-4, 1.7e-3], size=(m, TET.NB))
    alive = np.full(m, TET.all_alive, np.int64)
    for e in range(TET.NB):
        alive[rng.random(m) < 0.08] &= ~(1 << e)
    for c in range(TET.NC):
        alive[rng.random(m) < 0.08] &= ~(1 << (TET.NB + c))
    return eps_p, alive


def _cell_forces(sim):
    return sim.cell_forces()


def test_tetrahedron_kernels_equal_numpy_reference():
    """Regularization "paper" (bonds soften and break), plasticity, brittle corners."""
    mesh = random_tets(600, seed=4)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=3000.0,
                   eps_theta=0.02, regularization="paper")
    # parallel launches from the start: the set-up's forces come from the pass under
    # test (one compile; a mesh stepping in serial batches would compile that kernel too)
    sim = Simulation(mesh, mat, serial_below=0)
    cal = sim.cal
    eps_p, alive = _states(mesh.n_cells, 3)
    rng = np.random.default_rng(9)
    u = 6e-3 * 1e-2 * rng.normal(size=mesh.points.shape)
    S = sim.state
    S.eps_p.from_numpy(eps_p)
    S.alive.from_numpy(alive.astype(np.int32))
    S.u.from_numpy(u)
    update_pass(sim)
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, True, True)
    x = (mesh.points + u)[mesh.cells]
    f_ref, ep_ref, al_ref, rel_ref = ref.cell_forces(
        x, cal.l0, cal.k, cal.eps_f, eps_p, alive, cal.theta0, cal.lam, law, True,
        cal.eps_theta, update=True)
    f = _cell_forces(sim)
    assert np.abs(f - f_ref).max() <= 1e-11 * np.abs(f_ref).max()
    assert np.abs(S.eps_p.to_numpy() - ep_ref).max() <= 1e-12 * np.abs(ep_ref).max()
    assert np.array_equal(S.alive.to_numpy(), al_ref)
    assert (al_ref != alive).any()  # bonds and corners failed in this pass
    assert np.abs(S.released.to_numpy() - rel_ref).max() <= 1e-10 * np.abs(rel_ref).max()
    W_ref = ref.cell_energy(x, cal.l0, cal.k, ep_ref, al_ref, cal.theta0, cal.lam, True)
    sim.forces.cell_energies()
    W = S.cell_energy.to_numpy()[:, 0]
    assert np.abs(W - W_ref).max() <= 1e-11 * np.abs(W_ref).max()


def test_tetrahedron_cell_softening_equals_numpy_reference():
    """Regularization "cell" on tetrahedra: onsets (3D equivalent strain and width),
    softening, failures and cell plastic flow (plastic strains, hardening variable and
    work), against the reference."""
    mesh = random_tets(600, seed=5)
    mat = Material(E=30e9, nu=0.2, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=3000.0, eps_theta=0.02)
    # parallel launches from the start: the set-up's forces come from the pass under
    # test (one compile; a mesh stepping in serial batches would compile that kernel too)
    sim = Simulation(mesh, mat, serial_below=0)
    cal = sim.cal
    m = mesh.n_cells
    rng = np.random.default_rng(6)
    eps_p, alive = _states(m, 8)
    alive, soft, u = load_softening_case(sim, eps_p, alive, rng)
    bit = TET.softening_bit
    S = sim.state
    update_pass(sim)
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, True, False)
    X = mesh.points[mesh.cells]
    x = (mesh.points + u)[mesh.cells]
    f_ref, ep_ref, al_ref, rel_ref, st_ref = ref.softening_cell_forces(
        X, x, cal.l0, cal.k, eps_p, alive, cal.theta0, cal.lam, law, soft, True,
        cal.eps_theta, update=True, x_prev=x)
    assert np.abs(_cell_forces(sim) - f_ref).max() <= 1e-10 * np.abs(f_ref).max()
    assert np.array_equal(S.alive.to_numpy(), al_ref)
    assert np.abs(S.released.to_numpy() - rel_ref).max() <= 1e-9 * np.abs(rel_ref).max()
    # 1e-11, not the elastic pass's 1e-12: the criteria read A^-1 E (the onset correction,
    # condition of A up to 1e3), which carries the round-off of E into the flow
    assert np.abs(S.eps_p.to_numpy() - ep_ref).max() <= 1e-11 * np.abs(ep_ref).max()
    names = ("kappa", "kappa_f", "w0")
    assert sim.cell_flow  # the default with plasticity: a tetrahedron yields as a whole
    names += ("gamma_p", "w_plastic")
    flowed = st_ref["gamma_p"] > soft["gamma_p"]
    assert flowed.sum() > 5, flowed.sum()  # 8 of 600 (the onset correction reads many at
    # A^-1 E, below yield)
    for name in names:
        got, want = getattr(S, name).to_numpy(), st_ref[name]
        assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max(), name
    onset = (al_ref & bit != 0) & (alive & bit == 0)
    assert onset.sum() > 10 and ((al_ref == 0) & (alive != 0)).sum() > 5
    # the onset correction (the default with regularization "cell"): cells read at A^-1 E,
    # whose bands are widened, among the onsets, and cells reading their own strain
    assert cal.onset is not None and cal.onset.shape == (m, 6, 6)
    k_now, n, fw = ref.equivalent_strain(X, x, cal.c_tr, cal.c_1, cal.onset, factor=True)
    assert (onset & (fw > 1.0)).sum() >= 5 and (onset & (fw == 1.0)).sum() >= 5


def test_tetrahedron_forces_are_minus_energy_gradient_also_inverted():
    mesh = random_tets(4, seed=2)
    sim = Simulation(mesh, ELASTIC, effects=("angles",))
    rng = np.random.default_rng(1)
    L = 1e-2
    u0 = 0.05 * L * rng.uniform(-1, 1, mesh.points.shape)
    # push node 3 of the first tetrahedron through its opposite face: inverted
    P = mesh.points
    c = mesh.cells[0]
    centre = P[c[:3]].mean(0)
    u0[c[3]] = 2.0 * (centre - P[c[3]])
    x = (P + u0)[mesh.cells]
    vol = np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0])
    assert vol[0] < 0 < vol[1:].min()

    sim.set_displacements(u0)
    f = sim.internal_forces()
    fd = fd_forces(sim, u0, 1e-7 * L)
    assert np.abs(fd - f).max() / np.abs(f).max() < 1e-6


def test_p_wave_speed_of_a_3d_bar_within_1_percent():
    """Lateral faces on rollers: a 1D (P) wave in the 3D medium, speed
    sqrt(E (1 - nu) / ((1 + nu) (1 - 2 nu) rho)). Measured: +0.31 % at h 3 mm (10,629
    tetrahedra), +1.94 % at h 4 mm; the test asserts 1 % (the issue asks 2 %)."""
    L, B, h = 0.3, 0.012, 3e-3
    mesh = box(L, B, B, h)
    sim = Simulation(mesh, ELASTIC, effects=("angles",))
    X = mesh.points
    for side, comp in (("front", "y"), ("back", "y"), ("bottom", "z"), ("top", "z")):
        sim.fix(edge_nodes(X, side), comp)
    m = ELASTIC
    c = math.sqrt(m.E * (1 - m.nu) / ((1 + m.nu) * (1 - 2 * m.nu) * m.rho))
    rise = 15 * h / c
    sim.prescribe(edge_nodes(X, "left"), Ramp(1e-7, rise, smooth=True), direction=(1, 0, 0),
                  components="x")
    x_st = 0.2
    station = np.nonzero(np.abs(X[:, 0] - x_st) < 0.6 * h)[0]
    times, disp = [], []
    t_end = (x_st / c + rise) * 1.3
    while sim.time < t_end:
        sim.step(20)
        times.append(sim.time)
        disp.append(sim.displacements[station, 0].mean())
    times, disp = np.array(times), np.array(disp)
    # half-amplitude arrival against the input's half-amplitude time
    t_half = np.interp(0.5e-7, disp, times)
    speed = x_st / (t_half - 0.5 * rise)
    assert speed == pytest.approx(c, rel=0.01), (speed, c)


G_F_BAR = 60.0


def _pull_apart(W, H, h, **kw):
    """A W x W x H bar (box mesh h) pulled fast at its top until it comes apart
    (regularization "cell", cell flow, dt_safety 0.5; ``kw`` to the Simulation): (energies,
    final / peak reaction, fracture energy / (G_F x section))."""
    mesh = box(W, W, H, h)
    mat = Material(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=1.5e-3, alpha=0.2, G_F=G_F_BAR)
    sim = Simulation(mesh, mat, dt_safety=0.5, **kw)
    X = mesh.points
    sim.fix(edge_nodes(X, "bottom"), "z")
    sim.fix(np.argmin(X.sum(1)), "xy")
    top = sim.prescribe(edge_nodes(X, "top"), Velocity(0.5), components="z")
    peak = 0.0
    while sim.time < 4 * 1.5e-3 * H / 0.5:
        sim.step(200)
        r = sim.reaction(top)[2]
        peak = max(peak, r)
        if peak > 0 and r < 0.02 * peak:
            break
    e = sim.energies()
    return e, sim.reaction(top)[2] / peak, e["fracture"] / (G_F_BAR * W * W)


def test_a_small_3d_bar_cracks_with_the_energy_balanced():
    """_pull_apart on a 6 x 6 x 18 mm bar (h 2 mm, 711 tetrahedra, 600 steps, a few seconds):
    energy in = stored + kinetic + dissipated, measured 2.0e-3 (the error of the onsets' and
    the flow's dissipation, which falls with dt); it comes apart; a crack crossed it
    (fracture energy 3.67 x G_F x section: the fast pull damages a band several cells wide,
    and with the onset correction, the default, more cells join it than with onset "local",
    2.32 x, where the lattice's most strained cells go first)."""
    # parallel launches: the pass the reference test above compiles (one 3D cell-flow
    # compile, ~50 s cold, for the default suite instead of two)
    e, final, ratio = _pull_apart(0.006, 0.018, 2e-3, serial_below=0)
    assert abs(e["balance_error"]) < 3e-3, e["balance_error"]
    assert final < 0.05
    assert 1.0 < ratio < 4.5, ratio
    assert e["plastic"] > 0


@pytest.mark.slow  # 43 s on 2 cores
def test_a_3d_bar_cracks_with_the_energy_balanced():
    """_pull_apart on a 12 x 12 x 36 mm bar (h 3 mm): energy in = stored + kinetic +
    dissipated (measured 1.48e-3 at dt_safety 0.5; with onset local 1.79e-3, and 5.3e-4 at
    0.25: the error of the onsets' and the flow's dissipation falls with dt; 7.8e-4 at 0.5
    with each bond yielding on its own); the fracture energy is at least G_F x section (a crack crossed it) and
    here about 4.1 x (the fast pull damages a band several cells wide, not one plane)."""
    e, final, ratio = _pull_apart(0.012, 0.036, 3e-3)
    assert abs(e["balance_error"]) < 2.5e-3
    assert final < 0.05  # the bar has come apart
    assert 3.0 < ratio < 4.2, ratio  # measured 4.11 (3.56 with onset local, 3.59 with
    # bond flow: the correction lets more cells of the band soften, as in the small bar)
