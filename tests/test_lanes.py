"""The cell pass in blocks of cells (runtime.cell_lanes) against the pass a cell at a time.

A block computes every cell's elastic forces with branch-free arithmetic that LLVM packs
into vector instructions, and hands the cells it does not stand for (broken, softening,
plastic, near a threshold or past the atan series' range) to the cell-at-a-time code.
Both passes must give the same forces (bit for bit without fast-math, to rounding with
it) and the same state changes, on meshes whose cell count is not a multiple of the
block (the cells past the last full block go one at a time).
"""
import numpy as np
import pytest

from ti_swdvib import Material, Simulation, runtime
from ti_swdvib.errors import InputError
from meshes import grid, pull

#: (effects, material changes): the ways the block's thresholds are decided (the rest of
#: the suite runs every 2D effect set through the blocks: its reference, gradient and
#: energy tests hold for them as they did a cell at a time)
CASES = {
    # the default: cell softening, cell flow, onset corrected
    "cell": (("angles", "plasticity", "fracture"), {}),
    # cell softening with the bonds' own yield, the cell's own strain
    "cell-bond-flow": (("angles", "plasticity", "fracture"),
                       dict(plastic_flow="bond", onset="local")),
    # the paper's bond law: bond yield, softening to eps_f, corners failing past eps_theta
    "paper": (("angles", "plasticity", "fracture"), dict(regularization="paper",
                                                         eps_theta=0.02)),
    # the bond law's yield without fracture
    "bond-plasticity": (("angles", "plasticity"), {}),
}
ROCK = dict(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=1.6e-3, alpha=0.2, G_F=30.0)
#: 13 x 9 x 2 = 234 cells: 2 past the last full block of 4 (f64) and of 8 (f32)
NX, NY, W, H = 13, 9, 0.013, 0.009


def _pair(effects, changes, precision, serial_below=None):
    """The same simulation with cells in blocks and a cell at a time."""
    mat = Material(**{**ROCK, **changes})
    mesh = grid(NX, NY, W, H, jitter=0.25, seed=3)
    out = []
    old = runtime.options()["lanes"]
    try:
        for lanes in (True, False):
            runtime.configure(lanes=lanes)
            out.append(Simulation(mesh, mat, effects=effects, precision=precision,
                                  serial_below=serial_below))
    finally:
        runtime._options["lanes"] = old  # None (the default) is not an option to set
    assert out[0]._lease.slot.lanes == runtime.cell_lanes(2, precision) > 0
    assert out[1]._lease.slot.lanes == 0
    return out


def _strained(sim, seed=1):
    """Displacements that take part of the cells past their thresholds: a stretch of 1.2
    eps_y along y with random node moves of 0.5 eps_y times the spacing."""
    X = sim.points
    rng = np.random.default_rng(seed)
    eps_y = sim.material.eps_y
    u = np.zeros_like(X)
    u[:, 1] = 1.2 * eps_y * X[:, 1]
    return u + 0.5 * eps_y * (W / NX) * rng.uniform(-1, 1, X.shape)


def _state(sim):
    s = sim.bond_states()
    out = {"eps_p": s["eps_p"], "alive": sim.state.alive.to_numpy()}
    if sim.cell_softening:
        out["kappa"] = sim.state.kappa.to_numpy().astype(np.float64)
    return out


@pytest.mark.parametrize("case,precision", [(c, "f64") for c in CASES] + [
    # f32: its own strain and corner formulas (the default case stands for the rest)
    pytest.param("cell", "f32", marks=pytest.mark.own_runtime("f32"))])
def test_blocks_give_the_cell_at_a_time_forces_and_states(case, precision):
    effects, changes = CASES[case]
    blocks, single = _pair(effects, changes, precision)
    u = _strained(single)
    for sim in (blocks, single):
        sim.set_displacements(u)  # an update pass: bonds yield, break, cells soften
    f, f1 = blocks.internal_forces(), single.internal_forces()
    tol = 1e-13 if precision == "f64" else 1e-5
    assert np.abs(f - f1).max() <= tol * np.abs(f1).max()
    c, c1 = blocks.cell_forces(), single.cell_forces()
    assert np.abs(c - c1).max() <= tol * np.abs(c1).max()
    s, s1 = _state(blocks), _state(single)
    np.testing.assert_array_equal(s["alive"], s1["alive"])
    for k in s1:
        np.testing.assert_allclose(s[k], s1[k], rtol=tol, atol=0.0)
    # both kinds of cells are there: some the block stands for, some handed on
    changed = (s1["alive"] != blocks.cell.all_alive) | (s1["eps_p"] != 0.0).any(axis=1)
    assert 0 < changed.sum() < 0.9 * single.n_cells, changed.sum()


def _pull(sim, steps):
    pull(sim, 1.0).step(steps)
    return sim


def test_blocks_step_as_a_cell_at_a_time():
    """A pull to where cells soften: in blocks, serial batches and parallel launches give
    the same bits; a cell at a time, the same run to what rounding grows to where cells
    start to soften a step apart (fast-math rounds the two programs apart by ~4e-16; the
    exact-math test below compares their bits past the peak)."""
    blocks, single = _pair(*CASES["cell"], "f64")
    parallel = _pair(*CASES["cell"], "f64", serial_below=0)[0]
    assert blocks.batched and not parallel.batched
    for sim in (blocks, single, parallel):
        _pull(sim, 1200)
    changed = (single.state.alive.to_numpy() != single.cell.all_alive).sum()
    assert changed > 0  # cells have started to soften
    np.testing.assert_array_equal(parallel.displacements, blocks.displacements)
    u, u1 = blocks.displacements, single.displacements
    assert np.abs(u - u1).max() <= 1e-4 * np.abs(u1).max()
    e, e1 = blocks.energies(), single.energies()
    for k in ("stored", "fracture", "external"):
        assert e[k] == pytest.approx(e1[k], rel=1e-3, abs=1e-9 * e1["external"])


@pytest.mark.own_runtime("exact")
def test_blocks_are_the_same_bits_without_fast_math(exact_math):
    """The block's arithmetic is the cell-at-a-time pass's, operation for operation: without
    fast-math (which lets LLVM contract each program its own way) the same bits, in one
    pass and over a pull past the peak."""
    blocks, single = _pair(*CASES["cell"], "f64")
    u = _strained(single)
    for sim in (blocks, single):
        sim.set_displacements(u)
    np.testing.assert_array_equal(blocks.internal_forces(), single.internal_forces())
    for k, v in _state(single).items():
        np.testing.assert_array_equal(_state(blocks)[k], v)
    blocks, single = _pair(*CASES["cell"], "f64")
    for sim in (blocks, single):
        _pull(sim, 3000)
    assert single.broken_bonds() > 0  # past the peak
    np.testing.assert_array_equal(blocks.displacements, single.displacements)
    np.testing.assert_array_equal(blocks.state.alive.to_numpy(), single.state.alive.to_numpy())


def test_the_blocks_are_chosen_where_they_vectorise(monkeypatch):
    """Blocks of one 256-bit register (4 f64, 8 f32) of triangles on a CPU; a cell at a time
    for tetrahedra, on a GPU, and with TI_SWDVIB_LANES=0; another value is refused."""
    monkeypatch.delenv("TI_SWDVIB_LANES", raising=False)
    monkeypatch.setitem(runtime._options, "lanes", None)
    assert runtime.cell_lanes(2, "f64") == 4 and runtime.cell_lanes(2, "f32") == 8
    assert runtime.cell_lanes(3, "f64") == 0 and runtime.cell_lanes(2, "f64", "cuda") == 0
    monkeypatch.setenv("TI_SWDVIB_LANES", "0")
    assert runtime.cell_lanes(2, "f64") == 0
    monkeypatch.setenv("TI_SWDVIB_LANES", "1")
    assert runtime.cell_lanes(2, "f32") == 8
    monkeypatch.setenv("TI_SWDVIB_LANES", "yes")
    with pytest.raises(InputError, match=r"^TI_SWDVIB_LANES: must be 0 or 1 \(got 'yes'\)"):
        runtime.cell_lanes(2, "f64")
    monkeypatch.setitem(runtime._options, "lanes", False)  # configure(lanes=False)
    assert runtime.cell_lanes(2, "f64") == 0


def test_a_checkpoint_resumes_with_the_blocks_on_or_off():
    """A checkpoint does not hold the force slots, whose layout the blocks set: one written
    in blocks loads a cell at a time (and back), and the slots are recomputed there."""
    blocks, single = _pair(*CASES["cell"], "f64")
    _pull(blocks, 300)
    saved = blocks.save_state()
    assert not any("cell_f" in k for k in saved)
    _pull(single, 0).load_state(saved)
    np.testing.assert_array_equal(single.displacements, blocks.displacements)
    np.testing.assert_array_equal(single.internal_forces(), blocks.internal_forces())
    c, c1 = blocks.cell_forces(), single.cell_forces()
    assert np.abs(c - c1).max() <= 1e-13 * np.abs(c1).max()
    single.step(10)
    blocks.step(10)
    u, u1 = blocks.displacements, single.displacements
    assert np.abs(u - u1).max() <= 1e-12 * np.abs(u1).max()
