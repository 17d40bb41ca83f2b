"""Compile once: simulations share the passes compiled for their effect set (ti_swdvib.pool),
whatever their mesh and material, with the same bits as a simulation on fresh fields."""
import gc

import numpy as np
import pytest

from meshes import grid
from ti_swdvib import Material, Ramp, pool
from ti_swdvib.loading import edge_nodes
from ti_swdvib.simulation import Simulation

pytestmark = pytest.mark.filterwarnings("ignore:.*crack-band")

ROCK = Material(E=30e9, nu=0.2, rho=2700, eps_y=1e-3, eps_b=3e-3, alpha=0.2, G_F=30.0)
SOFT = Material(E=10e9, nu=0.25, rho=2500, eps_y=8e-4, eps_b=2e-3, alpha=0.3, G_F=10.0)


def _pulled(mesh, mat, steps=300, **kw):
    """A plate pulled apart fast enough to crack: (u, alive, energies) after ``steps``."""
    sim = Simulation(mesh, mat, **kw)
    X = mesh.points
    sim.fix(edge_nodes(X, "bottom"), "y")
    sim.fix(edge_nodes(X, "left")[:1], "x")
    sim.prescribe(edge_nodes(X, "top"), Ramp(4e-3 * X[:, 1].max(), 60 * sim.dt), components="y")
    sim.step(steps)
    return sim


def _result(sim):
    return sim.displacements, sim.state.alive.to_numpy(), sim.energies()


def test_later_simulations_reuse_the_compiled_passes():
    _pulled(grid(12, 12, 0.02, 0.02), ROCK, steps=10)
    gc.collect()
    made = pool.stats()["made"]
    for nx, mat in ((20, SOFT), (7, ROCK), (30, ROCK), (16, SOFT), (60, ROCK)):
        sim = _pulled(grid(nx, nx + 3, 0.03, 0.04, jitter=0.2), mat, steps=20)
        assert sim.n_cells == 2 * nx * (nx + 3)
        del sim
    # one slot served every mesh (288 to 7,560 cells) and material of this effect set:
    # nothing compiled again
    assert pool.stats()["made"] == made


def test_a_reused_slot_gives_the_bits_of_a_fresh_one():
    """A small mesh in a slot a larger mesh (and another material) used before: stale
    entries past the mesh and the other constants must not change a bit."""
    small = grid(10, 14, 0.02, 0.028, jitter=0.25, seed=3)
    effects = ("angles", "plasticity", "fracture", "damping")
    pool.clear()
    fresh = _result(_pulled(small, ROCK, effects=effects, damping=50.0))
    big = _pulled(grid(40, 40, 0.05, 0.05, jitter=0.2), SOFT, effects=effects, damping=80.0)
    del big
    gc.collect()
    made = pool.stats()["made"]
    again = _result(_pulled(small, ROCK, effects=effects, damping=50.0))
    assert pool.stats()["made"] == made  # the large slot was reused
    assert np.array_equal(fresh[0], again[0])
    assert np.array_equal(fresh[1], again[1])
    assert (fresh[1] != fresh[1].max()).any()  # some cells cracked
    assert fresh[2] == again[2]


def test_two_live_simulations_do_not_share_fields():
    a = _pulled(grid(10, 10, 0.02, 0.02), ROCK, steps=50, effects=("angles",))
    ua = a.displacements.copy()
    b = _pulled(grid(10, 10, 0.02, 0.02), SOFT, steps=200, effects=("angles",))
    assert np.array_equal(a.displacements, ua)  # b stepped in fields of its own
    assert not np.array_equal(b.displacements, ua)
    assert a.state.u.field is not b.state.u.field


def _absent_arch():
    """An arch Taichi knows that this machine lacks (None where it has them all)."""
    from ti_swdvib import runtime
    return next((a for a in ("cuda", "vulkan") if not runtime.arch_available(a)), None)


def test_an_arch_the_machine_lacks_leaves_the_running_simulations_alone():
    """Asking for a GPU that is not there is a one-line InputError naming arch, taken
    before Taichi starts on it: an init that falls back to the CPU would have reset the
    running runtime (and every field of the live simulations) on the way. A simulation
    built before steps on to the bits of a twin that was never interrupted."""
    from ti_swdvib import runtime
    from ti_swdvib.errors import InputError
    absent = _absent_arch()
    if absent is None:
        pytest.skip("this machine has every arch Taichi offers here")
    mesh = grid(10, 10, 0.02, 0.02, jitter=0.2)
    twin = _result(_pulled(mesh, ROCK, steps=200))
    sim = _pulled(mesh, ROCK, steps=100)
    epoch = runtime.epoch()
    with pytest.raises(InputError, match="arch") as err:
        runtime.ensure(absent, "f64")
    assert absent in str(err.value) and "\n" not in str(err.value)
    assert runtime.epoch() == epoch
    sim.step(100)
    got = _result(sim)
    assert np.array_equal(got[0], twin[0]) and np.array_equal(got[1], twin[1])
    assert got[2] == twin[2]


def test_memory_stays_bounded_over_many_simulations():
    """A process that builds many simulations (a sweep, a notebook) keeps a few slots:
    slots a larger one replaces are freed."""
    for nx in (8, 16, 50, 8, 16, 50, 8):
        sim = Simulation(grid(nx, nx, 0.02, 0.02), ROCK, effects=("angles",))
        sim.step(2)
    del sim
    gc.collect()
    per_key = {}
    for key, *_ in pool.slots():
        per_key[key] = per_key.get(key, 0) + 1
    assert max(per_key.values()) <= 2


def test_views_cut_fields_to_the_mesh():
    sim = Simulation(grid(5, 4, 0.01, 0.008), ROCK)
    assert sim.state.u.to_numpy().shape == (30, 2)
    assert sim.state.alive.to_numpy().shape == (40,)
    lanes = sim._lease.slot.lanes  # cell_f: a corner an entry, or a block of cells
    assert sim.state.cell_f.to_numpy().shape == ((-(-40 // lanes), 7 * lanes) if lanes
                                                 else (120, 2))
    assert sim.cell_forces().shape == (40, 3, 2)
    assert sim.model.X.to_numpy().shape == (30, 2)
    assert sim.state.u.field.shape[0] >= pool.MIN_CAPACITY  # the pooled field behind it
    with pytest.raises(ValueError, match="expected 30 rows"):
        sim.state.u.from_numpy(np.zeros((31, 2)))


def test_a_field_set_copies_any_of_its_fields_exactly(monkeypatch):
    """FieldSet.read / write: any subset of a set's fields (f64, f32, i32; scalars and
    vectors, a tetrahedron's 36-entry onset) cut to a mesh's counts, bit for bit: writes
    through one kernel of the set's fields, reads through one of the fields they name
    (its cache load costs by the field); the fields not named keep their values, and a
    wrong shape names the field."""
    import taichi as ti

    from ti_swdvib import runtime
    from ti_swdvib.state import FieldSet, FieldView

    runtime.ensure("cpu", "f64")
    fs = FieldSet({"node": 7, "cell": 5})
    fs.add("a", ti.f64, "node", 2)
    fs.add("b", ti.f32, "cell")
    fs.add("c", ti.i32, "cell", 3)
    fs.add("d", ti.f64, "cell", 36)
    fs.finalize()
    rng = np.random.default_rng(3)
    want = {"a": rng.standard_normal((4, 2)), "b": rng.standard_normal(3).astype(np.float32),
            "c": rng.integers(-2**31, 2**31 - 1, (3, 3), dtype=np.int64).astype(np.int32),
            "d": rng.standard_normal((3, 36)) * 1e-300}
    counts = {"node": 4, "cell": 3}
    fs.write(want, counts)
    got = fs.read(("a", "b", "c", "d"), counts)
    for k, v in want.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
        assert np.array_equal(got[k], v), k
    fs.write({"b": np.zeros(3, np.float32)}, counts)  # one field: the others keep theirs
    again = fs.read(("a", "b", "c", "d"), counts)
    assert not again["b"].any() and np.array_equal(again["c"], want["c"])
    assert np.array_equal(again["d"], want["d"])
    assert np.array_equal(fs.a.to_numpy()[:4], want["a"])  # the entries of the mesh only
    assert not fs.a.to_numpy()[4:].any()
    view = FieldView(fs.c, 3, fieldset=fs, name="c")
    assert np.array_equal(view.to_numpy(), want["c"])
    # one write kernel for every write; a read kernel per set of fields read, of those only
    assert set(fs._copy_kernels) == {("write", None), ("read", frozenset("abcd")),
                                     ("read", frozenset("c"))}
    assert fs._copy_kernels[("read", frozenset("c"))][0] == ("c",)
    assert fs._copy_kernels[("write", None)][0] == ("a", "b", "c", "d")
    with pytest.raises(ValueError, match="c: expected an array of shape"):
        fs.write({"c": np.zeros((3, 2), np.int32)}, counts)
    # a copy larger than COPY_CHUNK values takes several launches, with the same result
    import ti_swdvib.state as state
    monkeypatch.setattr(state, "COPY_CHUNK", 7)
    assert len(state._chunks(("a", "b", "c", "d"), fs.fields,
                             {"a": 4, "b": 3, "c": 3, "d": 3})) == 4
    fs.write(want, counts)
    chunked = fs.read(("d", "a", "c", "b"), counts)
    assert list(chunked) == ["d", "a", "c", "b"]
    for k, v in want.items():
        assert np.array_equal(chunked[k], v), k
    monkeypatch.undo()
    lone = ti.field(ti.f32, 6)  # a field of no set (render, stress buffers)
    FieldView(lone, 4).from_numpy(np.arange(4, dtype=np.float32))
    assert np.array_equal(FieldView(lone, 4).to_numpy(), np.arange(4, dtype=np.float32))
    fs.destroy()


def test_taichi_errors_keep_their_source_hints():
    """runtime memoises Taichi's source lookups and source hints (materialising the
    passes is about a third faster); a kernel with an error still names its file and line
    and points at the expression, and two kernels with errors on different lines get
    their own hints."""
    import taichi as ti
    from taichi.lang.ast import ast_transformer_utils as au

    from ti_swdvib import runtime

    runtime.ensure("cpu", "f64")
    # the memo is in place
    assert au.ASTTransformerContext.get_pos_info.__name__ == "memo_pos_info"

    @ti.kernel
    def first() -> ti.i32:
        return not_defined_anywhere + 1  # noqa: F821

    @ti.kernel
    def second() -> ti.i32:
        x = 1
        return x + also_not_defined  # noqa: F821

    msgs = []
    for kernel in (first, second, first):
        with pytest.raises(Exception) as exc:
            kernel()
        msgs.append(str(exc.value))
    assert "not_defined_anywhere + 1" in msgs[0] and "^^^" in msgs[0]
    assert "test_pool.py" in msgs[0]
    assert "x + also_not_defined" in msgs[1] and "not_defined_anywhere" not in msgs[1]
    assert msgs[2] == msgs[0]


def test_one_kernel_fills_a_field_set():
    """FieldSet.fill: every field of the names given, scalar or vector, float or integer
    (the alive bits of a tetrahedron exactly), over its whole capacity; the others keep
    their values."""
    import taichi as ti

    from ti_swdvib import runtime
    from ti_swdvib.state import FieldSet

    runtime.ensure("cpu", "f64")
    fs = FieldSet({"node": 7, "cell": 5})
    fs.add("a", ti.f64, "node")
    fs.add("b", ti.f64, "cell", 3)
    fs.add("bits", ti.i32, "cell")
    fs.add("ids", ti.i32, "node", 2)
    fs.finalize()
    fs.ids.from_numpy(np.full((7, 2), 9, np.int32))
    fs.fill(("a", "b", "bits"), [1.25, -3.5, (1 << 19) - 1])
    assert (fs.a.to_numpy() == 1.25).all() and fs.a.to_numpy().shape == (7,)
    assert (fs.b.to_numpy() == -3.5).all() and fs.b.to_numpy().shape == (5, 3)
    assert (fs.bits.to_numpy() == (1 << 19) - 1).all()
    assert (fs.ids.to_numpy() == 9).all()
    fs.fill(("ids", "a"))
    assert (fs.ids.to_numpy() == 0).all() and (fs.a.to_numpy() == 0).all()
    assert (fs.b.to_numpy() == -3.5).all()
    fs.destroy()


def test_views_move_only_the_mesh_entries():
    """A small mesh in a large slot: reads give its entries only, writes leave the rest of
    the capacity alone, scalar and vector, float and integer fields alike."""
    sim = Simulation(grid(5, 4, 0.01, 0.008), ROCK)
    u = sim.state.u
    assert u.field.shape[0] > 1000 * u.count  # the slot is far larger than the mesh
    tail = u.field[u.count]
    new = np.arange(60, dtype=float).reshape(30, 2) * 1e-6
    u.from_numpy(new)
    assert np.array_equal(u.to_numpy(), new) and u.to_numpy().dtype == np.float64
    assert list(u.field[u.count]) == list(tail)
    alive = sim.state.alive
    bits = np.arange(40, dtype=np.int32)
    alive.from_numpy(bits)
    assert np.array_equal(alive.to_numpy(), bits) and alive.to_numpy().dtype == np.int32
    eps = sim.state.eps_p
    eps.from_numpy(np.full((40, 3), 2.5e-4))
    assert eps.to_numpy().shape == (40, 3) and (eps.to_numpy() == 2.5e-4).all()
    with pytest.raises(ValueError, match="shape"):
        eps.from_numpy(np.zeros((40, 2)))


def test_the_kernel_cache_keeps_what_the_package_compiles(monkeypatch):
    """Taichi's kernel cache drops the least recently used quarter whenever it has passed
    its size limit and a runtime ends (Taichi's default limit, 100 MB, is below what the
    default test suite alone compiles to, ~116 MB): the runtime is started with
    runtime.CACHE_MB (1 GiB) instead, TI_SWDVIB_CACHE_MB [MiB] sets another, and a value
    that is not a size in range is a one-line error naming the variable."""
    import taichi as ti
    from ti_swdvib import runtime
    from ti_swdvib.errors import InputError

    monkeypatch.delenv("TI_SWDVIB_CACHE_MB", raising=False)
    runtime.ensure("cpu", "f64")
    cfg = ti.lang.impl.current_cfg()
    assert cfg.offline_cache and cfg.offline_cache_cleaning_policy == "lru"
    assert cfg.offline_cache_max_size_of_files == runtime.cache_bytes() == 1024 * 2 ** 20
    monkeypatch.setenv("TI_SWDVIB_CACHE_MB", "300")
    assert runtime.cache_bytes() == 300 * 2 ** 20
    for bad in ("lots", "0", "-5", "2048", "nan", "inf"):
        monkeypatch.setenv("TI_SWDVIB_CACHE_MB", bad)
        with pytest.raises(InputError, match=r"^TI_SWDVIB_CACHE_MB: must be a number of MiB "
                                             r"from 1 to below 2048"):
            runtime.cache_bytes()


def _elastic_pull():
    """Displacements [m] of a bonds-only plate after 300 steps of _pulled."""
    return _pulled(grid(8, 16, 0.01, 0.02, jitter=0.2, seed=3), Material(E=30e9, nu=0.2, rho=2700),
                   effects=()).displacements


@pytest.mark.own_runtime("cfg")
def test_cpu_kernels_compile_without_the_cfg_optimisation(monkeypatch):
    """On the CPU the runtime compiles without Taichi's CFG optimisation (most of a cold
    compile: the default 3D cell pass 81 -> 18 s), elsewhere with it; TI_SWDVIB_CFG_OPT
    (0/1) or configure() overrides it, a bad value is a one-line error naming the variable;
    with and without it a run agrees to round-off (it only reorders what LLVM sees)."""
    import taichi as ti
    from ti_swdvib import runtime
    from ti_swdvib.errors import InputError

    monkeypatch.delenv("TI_SWDVIB_CFG_OPT", raising=False)
    assert runtime.cfg_optimization("cpu") is False
    assert runtime.cfg_optimization("cuda") is True
    runtime.ensure("cpu", "f64")
    assert ti.lang.impl.current_cfg().cfg_optimization is False
    without = _elastic_pull()
    monkeypatch.setenv("TI_SWDVIB_CFG_OPT", "1")
    assert runtime.cfg_optimization("cpu") is True
    monkeypatch.setenv("TI_SWDVIB_CFG_OPT", "0")
    monkeypatch.setitem(runtime._options, "cfg_optimization", True)  # configure() wins
    assert runtime.cfg_optimization("cpu") is True
    runtime.ensure("cpu", "f64")
    assert ti.lang.impl.current_cfg().cfg_optimization is True
    with_cfg = _elastic_pull()
    scale = np.abs(without).max()
    assert scale > 1e-7
    assert np.abs(with_cfg - without).max() <= 1e-12 * scale
    monkeypatch.setitem(runtime._options, "cfg_optimization", None)
    for bad in ("yes", "2", "on"):
        monkeypatch.setenv("TI_SWDVIB_CFG_OPT", bad)
        with pytest.raises(InputError, match=r"^TI_SWDVIB_CFG_OPT: must be 0 or 1"):
            runtime.cfg_optimization("cpu")
    monkeypatch.delenv("TI_SWDVIB_CFG_OPT")
    runtime.ensure("cpu", "f64")  # the default runtime again for the tests after this one
    assert ti.lang.impl.current_cfg().cfg_optimization is False
