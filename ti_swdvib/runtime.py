"""One Taichi runtime per process, (re)initialised for the arch and precision asked for.

Taichi's float literals take the runtime's default float type, so f32 and f64 runs need
their own runtime: a Simulation with another arch or precision re-initialises Taichi,
and simulations made before it refuse further use with a clear error.
"""
from __future__ import annotations

import os

from .errors import InputError

ARCHS = ("cpu", "cuda", "vulkan")
PRECISIONS = ("f32", "f64")

_current = {"key": None, "epoch": 0}
#: LLVM fast-math: ~1.5x faster corner terms; same bits run to run, but an effect
#: compiled out and the same effect made inert then agree to round-off (~1e-15), not bit
#: for bit. TI_SWDVIB_FAST_MATH=0 (or configure(fast_math=False)) turns it off.
_options = {"fast_math": os.environ.get("TI_SWDVIB_FAST_MATH", "1") not in ("0", "false", "no")}


def configure(fast_math: bool | None = None):
    """Set options of the runtimes started from now on (the next ensure() re-initialises)."""
    if fast_math is not None:
        _options["fast_math"] = bool(fast_math)


def options() -> dict:
    """The options runtimes are started with (a copy): ``{"fast_math": bool}``."""
    return dict(_options)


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
    key = (arch, precision, cpu_threads, _options["fast_math"])
    if _current["key"] == key:
        return _current["epoch"]
    kwargs = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f32 if precision == "f32" else ti.f64,
        default_ip=ti.i32,
        # fast-math assumes no Inf/NaN, so the kernels see no inf (state.NEVER) and test
        # finiteness on the exponent bits
        fast_math=_options["fast_math"],
        random_seed=0,
        log_level=ti.WARN,
        offline_cache=True,
    )
    if cpu_threads:
        kwargs["cpu_max_num_threads"] = int(cpu_threads)
    try:
        ti.init(**kwargs)
    except Exception as exc:  # an arch that is not there
        raise InputError("arch", f"Taichi could not start on {arch!r}: {exc}".splitlines()[0])
    if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        raise InputError("arch", f"{arch!r} is not available on this machine (Taichi fell back to cpu)")
    _current["key"] = key
    _current["epoch"] += 1
    return _current["epoch"]


def cpu_threads() -> int | None:
    """Threads of the current CPU runtime (None when the runtime is not on the CPU)."""
    key = _current["key"]
    if not key or key[0] != "cpu":
        return None
    return key[2] or os.cpu_count() or 1


def epoch() -> int:
    return _current["epoch"]


def check(sim_epoch: int):
    if sim_epoch != _current["epoch"]:
        raise RuntimeError(
            "this Simulation's Taichi runtime was replaced by one for another arch or "
            "precision (one runtime per process): build the Simulation again")
