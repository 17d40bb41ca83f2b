"""One Taichi runtime per process, (re)initialised for the arch and precision asked for.

Taichi's float literals take the runtime's default float type, so f32 and f64 runs need
their own runtime: a Simulation with another arch or precision re-initialises Taichi,
and simulations made before it refuse further use with a clear error.
"""
from __future__ import annotations

import os
import weakref

from .errors import InputError

ARCHS = ("cpu", "cuda", "vulkan")
PRECISIONS = ("f32", "f64")

_current = {"key": None, "epoch": 0}
#: LLVM fast-math: ~1.5x faster corner terms; same bits run to run, but an effect
#: compiled out and the same effect made inert then agree to round-off (~1e-15), not bit
#: for bit. TI_SWDVIB_FAST_MATH=0 (or configure(fast_math=False)) turns it off.
_options = {"fast_math": os.environ.get("TI_SWDVIB_FAST_MATH", "1") not in ("0", "false", "no"),
            "cfg_optimization": None,  # None: TI_SWDVIB_CFG_OPT, else the arch's default
            "lanes": None}  # None: TI_SWDVIB_LANES, else on
#: the size [bytes] Taichi's kernel cache may reach before it drops a quarter of it, the
#: least recently used kernels first. Taichi's default, 100 MB, is less than what the
#: effect sets, precisions, cell types and math modes of this package compile to (the
#: default test suite alone: ~130 MB); above it every process that ends (each CLI run,
#: sweep worker, test subprocess) and every re-initialisation evicted a quarter, so
#: kernels used a minute before were compiled again. TI_SWDVIB_CACHE_MB [MiB] overrides it
#: (below 2048: Taichi holds the limit in a 32-bit int).
CACHE_MB = 1024


def cache_bytes() -> int:
    """The kernel cache's size limit [bytes]: CACHE_MB, or TI_SWDVIB_CACHE_MB [MiB]."""
    text = os.environ.get("TI_SWDVIB_CACHE_MB", "").strip()
    if not text:
        return CACHE_MB * 2 ** 20
    try:
        mb = float(text)
    except ValueError:
        mb = float("nan")
    if not 1.0 <= mb < 2048.0:
        raise InputError("TI_SWDVIB_CACHE_MB", f"must be a number of MiB from 1 to below 2048 "
                                               f"(got {text!r})")
    return int(mb * 2 ** 20)


# Taichi's CFG optimisation (store-to-load forwarding and dead-store elimination over a
# whole kernel's control-flow graph) is most of what compiling our passes costs on a CPU:
# cold, the default 3D cell pass 81 -> 18 s, a 2D one 10 -> 4.5 s (Zen 3 VM); the serial
# batches step as fast without it, the parallel step at 93k cells ~4 % slower, within the
# VM's noise (docs/measurements.md). Off on the CPU, Taichi's default (on) on a GPU, whose
# global loads it saves and where we have not measured it. It changes round-off under
# fast-math, so every kernel of a runtime compiles with the same setting (serial batches
# and parallel launches give the same bits). TI_SWDVIB_CFG_OPT=0/1 (or
# configure(cfg_optimization=...)) overrides it.
def cfg_optimization(arch: str = "cpu") -> bool:
    """Whether the kernels of a runtime on ``arch`` compile with Taichi's CFG optimisation:
    what configure() set, else TI_SWDVIB_CFG_OPT (0 or 1), else on except on the CPU."""
    value = _options["cfg_optimization"]
    if value is None:
        text = os.environ.get("TI_SWDVIB_CFG_OPT", "").strip()
        if not text:
            return arch != "cpu"
        if text not in ("0", "1"):
            raise InputError("TI_SWDVIB_CFG_OPT", f"must be 0 or 1 (got {text!r})")
        value = text == "1"
    return bool(value)


#: the bits of one vector register of a CPU cell pass in blocks (cell_lanes): AVX2's 256
VECTOR_BITS = 256


def cell_lanes(dim: int, precision: str, arch: str = "cpu") -> int:
    """Cells a CPU cell pass takes at a time (0: one at a time). Triangles on a CPU go in
    blocks of one vector register's worth (4 in f64, 8 in f32): LLVM's SLP vectoriser then
    packs the block's cells into vector instructions, which it does only where the block's
    force stores are consecutive (cell_f holds each block's lanes side by side), and the
    cell pass runs 2.5-3x faster (docs/speed.md). Tetrahedra and GPUs (whose threads are
    the lanes) take a cell at a time; so does everything with TI_SWDVIB_LANES=0 (or
    configure(lanes=False)), kept to measure against."""
    value = _options["lanes"]
    if value is None:
        text = os.environ.get("TI_SWDVIB_LANES", "").strip()
        if text not in ("", "0", "1"):
            raise InputError("TI_SWDVIB_LANES", f"must be 0 or 1 (got {text!r})")
        value = text != "0"
    if not value or arch != "cpu" or dim != 2:
        return 0
    return VECTOR_BITS // (32 if precision == "f32" else 64)


def configure(fast_math: bool | None = None, cfg_optimization: bool | None = None,
              lanes: bool | None = None):
    """Set options of the runtimes started from now on (the next ensure() re-initialises;
    ``lanes``: the simulations made from now on, cell_lanes)."""
    if fast_math is not None:
        _options["fast_math"] = bool(fast_math)
    if cfg_optimization is not None:
        _options["cfg_optimization"] = bool(cfg_optimization)
    if lanes is not None:
        _options["lanes"] = bool(lanes)


def options() -> dict:
    """The options runtimes are started with (a copy): ``{"fast_math": bool,
    "cfg_optimization": bool or None, "lanes": bool or None}`` (None: the environment's or
    the arch's default, cfg_optimization(), cell_lanes())."""
    return dict(_options)


def _memoize_source_lookups():
    """Taichi reads a func's source again (inspect: the module lookup, tokenising) each time
    the func is inlined, and formats a source hint (a TextWrapper of width 80 over the
    source line) for every AST node it transforms, whether or not an error ever shows it:
    together about half the time it takes to materialise our passes. Both are pure within a
    process and recur many times (static loops, inlined funcs), so they are memoised: the
    same source and the same text, each made once per function and place in it."""
    from taichi.lang import kernel_impl as ki
    from taichi.lang.ast import ast_transformer_utils as au

    if getattr(ki, "_ti_swdvib_memo", False):
        return
    ki._ti_swdvib_memo = True
    # keyed weakly by the Python function: a kernel made for one pooled slot (a closure
    # over its fields) is not kept alive by the memo once the slot is gone
    sources: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
    hints: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def memo(table, func, make):
        try:
            return table[func]
        except KeyError:
            table[func] = value = make(func)
            return value
        except TypeError:  # not weakly referable: no memo
            return make(func)

    get_lines, get_file = getattr(ki, "getsourcelines", None), getattr(ki, "getsourcefile", None)
    if callable(get_lines) and callable(get_file):
        def source(func):  # (lines, first line number, file)
            lines, start = get_lines(func)
            return tuple(lines), start, get_file(func)

        def source_lines(func):
            lines, start, _ = memo(sources, func, source)
            return list(lines), start

        ki.getsourcelines = source_lines
        ki.getsourcefile = lambda func: memo(sources, func, source)[2]
    ctx_class = getattr(au, "ASTTransformerContext", None)
    if ctx_class is not None and callable(getattr(ctx_class, "get_pos_info", None)):
        pos_info = ctx_class.get_pos_info

        def memo_pos_info(self, node):
            # the hint is a function of the func's source and the node's place in it
            body = getattr(node, "body", None)
            key = (self.file, self.lineno_offset, self.indent, type(node).__name__,
                   node.lineno, node.end_lineno, node.col_offset, node.end_col_offset,
                   body[0].lineno if isinstance(body, list) and body else None)
            table = self.__dict__.get("_ti_swdvib_hints")  # one weak lookup per transform
            if table is None:
                table = memo(hints, getattr(self.func, "func", None), lambda f: {})
                self.__dict__["_ti_swdvib_hints"] = table
            try:
                return table[key]
            except KeyError:
                table[key] = text = pos_info(self, node)
                return text

        ctx_class.get_pos_info = memo_pos_info


def ensure(arch: str = "cpu", precision: str = "f64", cpu_threads: int | None = None) -> int:
    """Initialise Taichi for (arch, precision) if it is not already; returns the epoch."""
    import taichi as ti

    if arch not in ARCHS:
        raise InputError("arch", f"must be one of {', '.join(ARCHS)} (got {arch!r})")
    if precision not in PRECISIONS:
        raise InputError("precision", f"must be f32 or f64 (got {precision!r})")
    if cpu_threads is None:
        env = os.environ.get("TI_SWDVIB_THREADS")
        cpu_threads = int(env) if env else None
    cfg_opt = cfg_optimization(arch)
    key = (arch, precision, cpu_threads, _options["fast_math"], cfg_opt)
    if _current["key"] == key:
        return _current["epoch"]
    kwargs = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f32 if precision == "f32" else ti.f64,
        default_ip=ti.i32,
        # fast-math assumes no Inf/NaN, so the kernels see no inf (state.NEVER) and test
        # finiteness on the exponent bits
        fast_math=_options["fast_math"],
        cfg_optimization=cfg_opt,
        random_seed=0,
        log_level=ti.WARN,
        offline_cache=True,
        offline_cache_max_size_of_files=cache_bytes(),
    )
    if cpu_threads:
        kwargs["cpu_max_num_threads"] = int(cpu_threads)
    if arch != "cpu" and not arch_available(arch):
        # asked before ti.init: an init that falls back to the CPU would reset the running
        # runtime (every field of the simulations alive in it) on the way to this error
        raise InputError("arch", f"must be an arch this machine has: {arch!r} is not "
                                 f"available here (no driver or device found); use cpu")
    _memoize_source_lookups()
    try:
        ti.init(**kwargs)
    except Exception as exc:  # an arch that is not there
        _current["key"], _current["epoch"] = None, _current["epoch"] + 1  # what ran is gone
        raise InputError("arch", f"Taichi could not start on {arch!r}: {exc}".splitlines()[0])
    if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        _current["key"], _current["epoch"] = None, _current["epoch"] + 1
        raise InputError("arch", f"{arch!r} is not available on this machine (Taichi fell back to cpu)")
    _current["key"] = key
    _current["epoch"] += 1
    return _current["epoch"]


def arch_available(arch: str) -> bool:
    """Whether Taichi finds a driver and device for ``arch`` (without starting on it)."""
    import taichi as ti
    from taichi import _logging
    from taichi.lang.misc import is_arch_supported

    # the probe's own warnings ("libcuda.so lib not found") would come before the one-line
    # error a user gets
    levels = ("trace", "debug", "info", "warn", "error", "critical")
    level = next((lv for lv in levels if _logging.is_logging_effective(lv)), "warn")
    _logging.set_logging_level("error")
    try:
        return bool(is_arch_supported(getattr(ti, arch)))
    except Exception:
        return False
    finally:
        _logging.set_logging_level(level)


def cpu_threads() -> int | None:
    """Threads of the current CPU runtime (None when the runtime is not on the CPU)."""
    key = _current["key"]
    if not key or key[0] != "cpu":
        return None
    return key[2] or os.cpu_count() or 1


def current_arch() -> str | None:
    """The arch of the current runtime (None before the first)."""
    key = _current["key"]
    return key[0] if key else None


def serial_small_loops() -> bool:
    """Whether the small per-row loops (field copies, the finiteness check, the load path's
    rows) run serial: on a CPU, where a parallel loop's hand-over costs ~100 us on a 2-core
    VM, more than such a loop's work; not on a GPU, where one thread would walk millions
    of entries."""
    return cpu_threads() is not None


def epoch() -> int:
    return _current["epoch"]


def check(sim_epoch: int):
    if sim_epoch != _current["epoch"]:
        raise RuntimeError(
            "this Simulation's Taichi runtime was replaced by one for another arch or "
            "precision (one runtime per process): build the Simulation again")
