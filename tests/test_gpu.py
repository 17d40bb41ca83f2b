"""The CUDA path: the CPU suite's reference checks of the cell passes run again on a GPU,
the main scene against its CPU figures, the bits twice the same (no float atomics), and
the row launches that run serial on a CPU (totals in fixed blocks, field copies, the
finiteness check) in parallel.

Skipped where Taichi finds no CUDA device (the CI machines); ``.ci/gpu`` runs these with
the CUDA speed bench on a GPU machine (``python -m pytest -m gpu``)."""
import functools

import numpy as np
import pytest

from ti_swdvib import runtime

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not runtime.arch_available("cuda"), reason="no CUDA device here"),
    pytest.mark.filterwarnings("ignore:.*crack-band"),
]

#: rock_tension's default run on the CPU (f64; README, tests/test_scenes.py) [Pa]
CPU_PEAK = 1674903.5415597472


def _on_cuda(monkeypatch, *modules):
    """Point the ``Simulation`` of the given test modules at the CUDA runtime."""
    from ti_swdvib.simulation import Simulation
    for m in modules:
        monkeypatch.setattr(m, "Simulation", functools.partial(Simulation, arch="cuda"))


@pytest.mark.parametrize("effects", [("angles", "plasticity", "fracture"), ("plasticity",)])
def test_triangle_pass_on_cuda_equals_the_numpy_reference(monkeypatch, effects):
    import test_forces
    _on_cuda(monkeypatch, test_forces)
    test_forces.test_kernels_equal_numpy_reference(effects)


@pytest.mark.parametrize("update", [True, False])
def test_triangle_cell_softening_on_cuda_equals_the_numpy_reference(monkeypatch, update):
    import test_forces
    _on_cuda(monkeypatch, test_forces)
    test_forces.test_cell_softening_kernels_equal_numpy_reference(
        ("angles", "plasticity", "fracture"), update)


def test_tetrahedron_passes_on_cuda_equal_the_numpy_reference(monkeypatch):
    import test_tet_engine
    _on_cuda(monkeypatch, test_tet_engine)
    test_tet_engine.test_tetrahedron_kernels_equal_numpy_reference()
    test_tet_engine.test_tetrahedron_cell_softening_equals_numpy_reference()


def test_a_pull_through_fracture_on_cuda_follows_the_cpu_run(monkeypatch):
    """The same damped pull on the CPU and the GPU (test_dynamics' plate: 120 steps stretch it
    plastically, by 300 it has cracked): the elastic-plastic stretch before the first bond
    fails agrees to round-off, the cracked end to the count of broken bonds within 5 %;
    and twice on the GPU, the same bits."""
    import test_dynamics
    from ti_swdvib.simulation import Simulation
    eff = ("angles", "plasticity", "fracture", "damping")

    def pull(steps):
        return test_dynamics._pull_run(eff, test_dynamics.ROCK, steps=steps, damping=2e4)

    cpu = {n: pull(n) for n in (120, 300)}
    cpu = {n: (s.displacements.copy(), s.broken_bonds(), s.energies()) for n, s in cpu.items()}
    monkeypatch.setattr(test_dynamics, "Simulation", functools.partial(Simulation, arch="cuda"))
    gpu = {n: pull(n) for n in (120, 300)}
    assert cpu[120][1] == gpu[120].broken_bonds() == 0 and gpu[120].energies()["plastic"] > 0
    u_cpu = cpu[120][0]
    assert np.abs(gpu[120].displacements - u_cpu).max() <= 1e-9 * np.abs(u_cpu).max()
    assert gpu[300].broken_bonds() == pytest.approx(cpu[300][1], rel=0.05)
    assert cpu[300][1] > 0
    again = pull(300)
    assert np.array_equal(again.displacements, gpu[300].displacements)
    assert again.energies() == gpu[300].energies()


def _rock_tension(precision="f64"):
    pytest.importorskip("gmsh")  # not carried to the GPU machine by .ci/gpu
    from ti_swdvib.runner import load_scene
    run = load_scene("rock_tension", arch="cuda", precision=precision, quiet=True)
    run.run(progress=False)
    return run


def test_rock_tension_on_cuda_gives_the_cpu_peak_and_the_same_bits_twice():
    """The default scene on the GPU: parallel launches (never serial batches), the CPU's
    peak to 0.1 % (the passes agree to round-off; the order of operations differs, and a
    crack amplifies it after the peak), a closed energy balance, and two runs bit for
    bit (no float atomics anywhere in a step)."""
    a, b = _rock_tension(), _rock_tension()
    sa, sb = a.summary(), b.summary()
    assert not a.sim.batched
    assert sa["peak_stress"] == pytest.approx(CPU_PEAK, rel=1e-3)
    assert sa["energy_balance_error"] < 2e-3 and sa["broken_bonds"] > 100
    assert np.array_equal(a.sim.displacements, b.sim.displacements)
    assert np.array_equal(a.sim.state.alive.to_numpy(), b.sim.state.alive.to_numpy())
    assert sa["peak_stress"] == sb["peak_stress"]
    f32 = _rock_tension("f32").summary()
    assert f32["peak_stress"] == pytest.approx(sa["peak_stress"], rel=2e-3)


def test_row_launches_on_cuda(monkeypatch):
    """The totals as blocks summed in parallel then in order, against the sums in numpy;
    a field set's copy kernel exact in both directions; the finiteness check finding the
    first bad node among several."""
    import taichi as ti

    import test_dynamics
    from ti_swdvib.state import FieldSet
    _on_cuda(monkeypatch, test_dynamics)
    # the numpy sums, then the same sums in blocks of 37 (test_dynamics' GPU-like check)
    test_dynamics.test_history_totals_equal_the_sums_in_numpy(test_dynamics.ROCK)
    fs = FieldSet({"node": 70_000})
    fs.add("a", ti.f64, "node", 3)
    fs.add("b", ti.f32, "node")
    fs.add("c", ti.i32, "node")
    fs.finalize()
    rng = np.random.default_rng(5)
    want = {"a": rng.standard_normal((65_537, 3)),
            "b": rng.standard_normal(65_537).astype(np.float32),
            "c": rng.integers(-2**31, 2**31 - 1, 65_537, dtype=np.int64).astype(np.int32)}
    fs.write(want, {"node": 65_537})
    got = fs.read(("a", "b", "c"), {"node": 65_537})
    for k, v in want.items():
        assert np.array_equal(got[k], v), k
    fs.destroy()
    sim = test_dynamics._pull_run(("angles", "plasticity", "fracture"), test_dynamics.ROCK,
                                  steps=50)
    assert not sim.batched and sim.integrator.first_bad_node() == -1
    v = sim.state.v.to_numpy()
    v[[40, 17, 90], 0] = np.nan
    sim.state.v.from_numpy(v)
    assert sim.integrator.first_bad_node() == 17


def test_speed_bench_runs_on_cuda(tmp_path):
    """``bench speed --arch cuda --quick``: rows of the GPU with finite rates."""
    import csv

    from ti_swdvib import bench
    bench.speed(str(tmp_path), quick=True, arch="cuda", precisions=("f64",), progress=False)
    rows = list(csv.DictReader(open(tmp_path / "speed.csv")))
    ours = [r for r in rows if r["engine"] == "ti_swdvib"]
    assert ours and all(r["arch"] == "cuda" for r in ours)
    assert all(float(r["cell_steps_per_s"]) > 0 for r in ours)
