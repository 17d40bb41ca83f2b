"""Explicit dynamics: wave speed, energy conservation, stable step, determinism, and the
compile-time effect selection."""
import math

import numpy as np
import pytest

from meshes import grid, pull, stiffness_dt
from ti_swdvib import InputError, Material, Ramp, Velocity, reference as ref
from ti_swdvib.geometry import rectangle
from ti_swdvib.loading import edge_nodes
from ti_swdvib.simulation import Simulation

ROCK = Material(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=100.0)


def test_p_wave_arrival_within_1_percent():
    """Measured: +0.42 % (c_d 3.5e3 m/s, 2.5 mm mesh, half-amplitude arrival at 0.4 m)."""
    L, Hb, h = 0.6, 0.02, 2.5e-3
    mesh = rectangle(L, Hb, h)
    mat = Material(E=30e9, nu=0.2, rho=2700, eps_y=1.0, eps_b=2.0)
    sim = Simulation(mesh, mat, effects=("angles",))
    X = mesh.points
    sim.fix(edge_nodes(X, "bottom"), "y")  # rollers: a 1D (P) wave in the 2D medium
    sim.fix(edge_nodes(X, "top"), "y")
    c = mat.wave_speed
    rise = 15 * h / c
    A = 1e-7
    sim.prescribe(edge_nodes(X, "left"), Ramp(A, rise, smooth=True), direction=(1, 0),
                  components="x")
    x_st = 0.4
    station = np.nonzero(np.abs(X[:, 0] - x_st) < 0.6 * h)[0]
    assert len(station) >= 3
    t_end = (x_st / c + rise) * 1.3
    times, disp = [], []
    while sim.time < t_end:
        sim.step(20)
        times.append(sim.time)
        disp.append(sim.displacements[station, 0].mean())
    times, disp = np.array(times), np.array(disp)
    i = np.argmax(disp >= 0.5 * A)
    t_half = np.interp(0.5 * A, disp[i - 1:i + 1], times[i - 1:i + 1])
    x_mean = X[station, 0].mean()
    c_meas = x_mean / (t_half - 0.5 * rise)  # half amplitude leaves the end at rise/2
    print(f"P wave: measured {c_meas:.1f} m/s, c_d {c:.1f} m/s, error {c_meas / c - 1:+.4f}")
    assert abs(c_meas / c - 1) < 0.01


def test_free_vibration_energy_drift():
    """1e4 undamped steps at the default dt. Measured: largest |E/E0 - 1| 1.6e-9, final
    balance error 1.6e-13."""
    mesh = grid(12, 24, 0.05, 0.1, jitter=0.25)
    mat = Material(E=30e9, nu=0.2, rho=2700, eps_y=1.0, eps_b=2.0)
    sim = Simulation(mesh, mat, effects=("angles",))
    X = mesh.points
    # a smooth initial velocity field, no supports (free-free)
    v0 = 1e-2 * np.c_[np.sin(math.pi * X[:, 1] / 0.1), np.cos(math.pi * X[:, 0] / 0.05)]
    sim.set_velocities(v0)
    E0 = sim.energies()["kinetic"]
    drift = []
    for _ in range(20):
        sim.step(500)
        e = sim.energies()
        drift.append((e["kinetic"] + e["stored"]) / E0 - 1)
    assert sim.n_steps == 10_000
    assert max(abs(d) for d in drift) < 1e-8, drift
    assert abs(sim.energies()["balance_error"]) < 1e-11


def test_dt_above_critical_and_bad_material_refused():
    mesh = grid(4, 4, 0.01, 0.01)
    sim = Simulation(mesh, ROCK)
    with pytest.raises(InputError, match="critical"):
        Simulation(mesh, ROCK, dt=1.01 * sim.critical_dt)
    Simulation(mesh, ROCK, dt=0.99 * sim.critical_dt)
    for kw, field in ((dict(nu=0.34), "nu"), (dict(nu=0.26, plane="strain"), "nu"),
                      (dict(E=0.0), "E"), (dict(eps_b=5e-4), "eps_b"), (dict(alpha=1.0), "alpha"),
                      (dict(G_F=-1.0), "G_F"), (dict(rho=-1.0), "rho"), (dict(plane="3d"), "plane")):
        with pytest.raises(InputError) as err:
            ROCK.replace(**kw)
        assert str(err.value).startswith(field + ":") and "\n" not in str(err.value)
    with pytest.raises(InputError, match="effects"):
        Simulation(mesh, ROCK, effects=("angles", "viscosity"))


def test_critical_dt_is_a_true_bound():
    """The exact stable step of the undamped linear lattice is 2/omega_max (from its
    stiffness matrix): 5 % above it the lattice blows up, 5 % below it stays bounded over
    2e4 steps; the Gershgorin critical_dt lies below it. Measured: critical_dt / exact =
    0.695; at 0.95 exact the largest |u| is 5.7e-9 m after 2e4 steps (from 1e-9 m noise),
    at 1.01 exact already non-finite by step 1000."""
    import ti_swdvib.simulation as simmod
    mesh = grid(6, 6, 0.01, 0.01, jitter=0.2)
    mat = Material(E=30e9, nu=0.2, eps_y=1.0, eps_b=2.0)
    sim = Simulation(mesh, mat, effects=("angles",))
    exact = stiffness_dt(sim)
    assert 0.6 * exact < sim.critical_dt <= exact, sim.critical_dt / exact
    u0 = 1e-9 * np.random.default_rng(0).normal(size=mesh.points.shape)
    sim.dt = 0.95 * exact  # above critical_dt: bypass the guard on purpose
    sim.set_displacements(u0)
    sim.set_velocities(np.zeros_like(u0))
    sim.step(20000)
    assert np.abs(sim.displacements).max() < 2e-8
    sim.dt = 1.05 * exact
    sim.set_displacements(u0)
    sim.set_velocities(np.zeros_like(u0))
    with pytest.raises(simmod.InstabilityError, match="non-finite state at step"):
        sim.step(20000)


def _pull_run(effects, material, steps=2000, damping=0.0, **kw):
    mesh = grid(8, 16, 0.01, 0.02, jitter=0.2, seed=3)
    sim = pull(Simulation(mesh, material, effects=effects, damping=damping, **kw), 2.0)
    sim.step(steps)
    return sim


# the exact-math variant compiles every effect set again without fast-math (~1 min on 2
# cores with a cold kernel cache): slow; the fast one runs by default
@pytest.mark.parametrize("math_mode", ["fast", pytest.param("exact", marks=pytest.mark.slow)])
def test_effects_off_equal_effects_inert(math_mode, request):
    """Compiled out == compiled in but inert: bit for bit without fast-math; with it (the
    default) LLVM may contract the two programs differently, to round-off (measured 5e-15)."""
    if math_mode == "exact":
        request.getfixturevalue("exact_math")
    same = np.array_equal if math_mode == "exact" else \
        (lambda a, b: np.abs(a - b).max() <= 1e-12 * np.abs(b).max())
    base = dict(E=30e9, nu=0.2, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=50.0)
    full = ("angles", "plasticity", "fracture", "damping")
    cases = [
        # (effects off, same physics with the effect compiled in but inert)
        # plasticity (with the paper's bond law: with regularization "cell" the bonds
        # harden past eps_b until their cell softens, so eps_y = eps_b is not inert)
        (("angles", "fracture", "damping"), full, dict(eps_y=3e-3, regularization="paper")),
        (("angles", "plasticity", "damping"), full, dict(eps_b=math.inf)),      # fracture
        (("angles", "plasticity", "fracture"), full, {}),                       # damping, c = 0
        (("plasticity", "fracture"), ("angles", "plasticity", "fracture"),
         # the Cauchy-Born calibration: at nu = 1/3 its corners carry nothing (the isotropic
         # fit gives distorted cells corner stiffness at any nu)
         dict(nu=1 / 3, calibration="cauchy-born")),                            # angles, lambda = 0
    ]
    if math_mode == "fast":  # the default math: the two effects with their own branches
        cases = cases[:2]
    for off, on, inert in cases:
        m_off = Material(**{**base, **inert}) if "angles" not in off else \
            Material(**{**base, **{k: v for k, v in inert.items() if k == "regularization"}})
        if "angles" not in off:
            m_on = m_off
        else:
            m_on = Material(**{**base, **inert})
        a = _pull_run(off, m_off)
        b = _pull_run(on, m_on)
        assert a.broken_bonds() > 0 or "fracture" not in off
        assert same(a.displacements, b.displacements), (off, on)
        assert same(a.state.eps_p.to_numpy(), b.state.eps_p.to_numpy())
        bits = ref.ALL_ALIVE if "angles" in off else 0b111  # corners only exist with angles
        assert np.array_equal(a.state.alive.to_numpy() & bits, b.state.alive.to_numpy() & bits)


def test_two_runs_bitwise_identical_with_fracture():
    runs = [_pull_run(("angles", "plasticity", "fracture"), ROCK, serial_below=0)
            for _ in range(2)]
    assert runs[0].broken_bonds() > 0
    assert np.array_equal(runs[0].displacements, runs[1].displacements)
    assert np.array_equal(runs[0].state.alive.to_numpy(), runs[1].state.alive.to_numpy())
    e = runs[0].energies()
    assert e["fracture"] > 0 and e["plastic"] > 0


@pytest.mark.parametrize("mat", [ROCK, ROCK.replace(regularization="paper")],
                         ids=["cell", "paper"])
def test_history_totals_equal_the_sums_in_numpy(mat):
    """Verlet.totals (one launch a history row) against the sums it replaced: the cells'
    energies of the per-cell pass summed in numpy, the leapfrog kinetic energy
    1/2 m v_{n-1/2} . v_{n+1/2} of the free components from the copied velocities and
    forces, the damping and external work, and the broken bonds from the alive bits; on a
    damped pull through fracture (both regularizations), to round-off of the summation
    order."""
    sim = _pull_run(("angles", "plasticity", "fracture", "damping"), mat, damping=2e4)
    t = sim.history_totals()
    sim.forces.cell_energies()
    cells = sim.state.cell_energy.to_numpy().sum(axis=0)
    vm = sim.state.v.to_numpy().astype(np.float64)
    m = sim.cal.node_mass[:, None]
    a = sim.state.f.to_numpy().astype(np.float64) / m
    c, dt = sim.damping, sim.dt
    vp = (vm * (1.0 - 0.5 * c * dt) + dt * a) / (1.0 + 0.5 * c * dt)
    kinetic = 0.5 * (m * np.where(sim._bc_kind == 0, vm * vp, 0.0)).sum()
    want = {"stored": cells[0], "plastic": cells[1], "fracture": cells[2], "kinetic": kinetic,
            "damping": sim.state.w_damp.to_numpy().sum(),
            "external": sim.state.w_ext.to_numpy().sum()}
    assert t["broken_bonds"] == int((~sim.bond_states()["bond_alive"]).sum()) > 0
    assert min(want.values()) > 0  # every term is in play
    for k, v in want.items():
        assert t[k] == pytest.approx(v, rel=1e-12), k
    assert {k: t[k] for k in sim.energies()} == sim.energies()  # the same launch's numbers
    assert sim.broken_bonds() == t["broken_bonds"]
    if mat.regularization == "cell":
        _blocked_totals_equal(sim, t)


def _blocked_totals_equal(sim, t):
    """The totals as a GPU takes them (loops in parallel over blocks of TOTALS_BLOCK cells
    and nodes, then the blocks' sums in order), here with blocks of 37 that divide neither
    count: the same sums to round-off, the same count, and the same bits twice."""
    from ti_swdvib import integrator, runtime
    mp = pytest.MonkeyPatch()
    mp.setattr(runtime, "serial_small_loops", lambda: False)
    mp.setattr(integrator, "TOTALS_BLOCK", 37)
    try:
        integ = sim.integrator
        gpu_like = integrator.Verlet(sim.cell, integ.model, integ.state, integ.forces,
                                     integ.damping, sim.real)
    finally:
        mp.undo()
    assert gpu_like.block_cells == 37 and not gpu_like.serial_small
    assert len(sim.cells) % 37 and len(sim.points) % 37 and len(sim.cells) > 37
    got = []
    for _ in range(2):
        gpu_like.totals(sim.dt, sim.damping)
        got.append(gpu_like.tot.to_numpy().copy())
    assert np.array_equal(got[0], got[1])
    for k, name in enumerate(integrator.TOTALS):
        assert got[0][k] == pytest.approx(t[name], rel=1e-12, abs=1e-300), name
    assert got[0][integrator.TOTALS.index("broken_bonds")] == t["broken_bonds"]
    gpu_like.buffers.destroy()
    gpu_like.partials.destroy()


@pytest.mark.parametrize("math_mode", ["fast", pytest.param("exact", marks=pytest.mark.own_runtime("exact"))])
def test_serial_batches_equal_parallel_launches(math_mode, request):
    """The serial batched stepping (small meshes) and the parallel launches (one a step:
    Verlet.advance) compute the same steps bit for bit, with exact math and with fast-math
    (the default; both regularizations), through fracture: the mesh size that picks the
    way does not change a result. (Before advance, the parallel path's fused gather-kick
    kernel was round-off apart under fast-math, and another cell failed first: 198 against
    195 broken bonds on this run with regularization cell.)"""
    if math_mode == "exact":
        request.getfixturevalue("exact_math")
    eff = ("angles", "plasticity", "fracture")
    # exact math compiles every pass again: the default regularization only
    mats = [ROCK] if math_mode == "exact" else [ROCK, ROCK.replace(regularization="paper")]
    for mat in mats:
        par = _pull_run(eff, mat, serial_below=0)
        ser = _pull_run(eff, mat, serial_below=10**9)
        assert not par.batched and ser.batched
        assert par.broken_bonds() == ser.broken_bonds() > 0
        assert np.array_equal(par.displacements, ser.displacements)
        assert np.array_equal(par.state.v.to_numpy(), ser.state.v.to_numpy())
        assert par.energies() == ser.energies()


def test_the_stepping_way_is_timed_and_changes_no_bit(monkeypatch):
    """In TUNE_CELLS (here: any mesh) on two threads, the first step() of at least TUNE_MIN
    steps once TUNE_AFTER_S into the run (here: at once) times serial batches against
    parallel launches and keeps the faster; the run's bits are those of either way alone.
    A shorter step() does not tune, a run not yet TUNE_AFTER_S long does not, and an
    explicit serial_below never does."""
    from ti_swdvib import runtime, simulation
    monkeypatch.setattr(simulation, "TUNE_CELLS", (0, 10**9))
    monkeypatch.setattr(simulation, "TUNE_AFTER_S", 0.0)
    eff = ("angles", "plasticity", "fracture")
    tuned = _pull_run(eff, ROCK)
    if (runtime.cpu_threads() or 1) < 2:
        pytest.skip("one CPU thread steps in serial batches only")
    st = tuned.stepping
    assert st["tuned"] and st["way"] == ("serial" if tuned.batched else "parallel")
    assert st["serial_s_per_step"] > 0 and st["parallel_s_per_step"] > 0
    assert (st["serial_s_per_step"] <= st["parallel_s_per_step"]) == tuned.batched
    ser = _pull_run(eff, ROCK, serial_below=10**9)
    assert not ser.stepping["tuned"]
    assert tuned.n_steps == ser.n_steps == 2000
    assert np.array_equal(tuned.displacements, ser.displacements)
    assert tuned.energies() == ser.energies()
    short = _pull_run(eff, ROCK, steps=simulation.TUNE_MIN - 1)
    assert not short.stepping["tuned"]
    monkeypatch.setattr(simulation, "TUNE_AFTER_S", 1e9)  # long enough a step(), too early
    assert not _pull_run(eff, ROCK, steps=simulation.TUNE_MIN).stepping["tuned"]


@pytest.mark.own_runtime("threads")
@pytest.mark.parametrize("threads, batched", [("1", True), ("2", False)])
def test_one_thread_runtime_batches_any_mesh(threads, batched, monkeypatch):
    """Above SERIAL_BELOW cells a two-thread CPU runtime launches per pass, a one-thread
    runtime still steps in serial batches (it gains nothing from parallel launches)."""
    from ti_swdvib.simulation import SERIAL_BELOW
    monkeypatch.setenv("TI_SWDVIB_THREADS", threads)
    mesh = grid(80, 70, 0.08, 0.07)
    assert len(mesh.cells) > SERIAL_BELOW
    sim = Simulation(mesh, ROCK, effects=("angles",))
    assert sim.batched is batched
