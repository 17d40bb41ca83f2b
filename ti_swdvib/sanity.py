"""Pre-run sanity checks and the cost estimate of a scene run.

Every parameter can be in range and the run still absurd: a thickness of 1e300 m
overflows the bond stiffness, E = 1e300 Pa makes the stable step 1e-154 s, a strain rate
of 1e-9 1/s needs 1e13 steps. Before anything is allocated or stepped, ``check_scene``
computes the quantities a run derives from its inputs (cell count, critical and actual
time step, steps to the scene's stop condition, cell-steps and wall time, memory, damping,
boundary speed, bond peak and failure strains, crack-band limit, energy scale) and raises
an :class:`~ti_swdvib.errors.InputError` (one line, exit status 2 on the command line) that
names the **input** parameter(s) that caused the failure, the derived value and what would
be sane. The mesh-independent part of the step, the stiffness and the masses are computed
in log10 space, so the verdict and the suggested value exist even when the float overflows.

Attribution: each derived quantity follows roughly a power law of the inputs
(``DEPENDS``: critical dt ~ h sqrt(rho/E), cells ~ area / h^2, ...). The input that moved
the quantity most, in decades away from its scene default in the bad direction, is named,
with the value that would bring the quantity back within its bound. Inputs a scene adds
later are named by the fallback (the given inputs furthest from their defaults).

Cost: cell-steps = cells x steps to the stop condition; above ``LIMITS["cell_steps"]``
(1e11) or an estimated wall time above ``LIMITS["wall_s"]`` (a day) a run is refused unless
``allow_long`` (``--allow-long``). Before meshing, ``precheck_params`` estimates the cell
count of a fine mesh from a coarse probe of the same scene, so a tiny ``h`` is refused in
a second instead of meshing for minutes.
"""
from __future__ import annotations

import contextlib
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["LIMITS", "limits", "Estimate", "TooLongError", "check_scene", "precheck_params",
           "wall_estimate", "cell_steps_per_s", "DEPENDS"]

#: refusal limits. cell_steps, wall_s: a run above either needs allow_long; steps_hard:
#: above this even allow_long is refused (time n dt loses its last digits); cells: an
#: optional cap on the cell count (tests); memory_fraction: of the physical memory.
LIMITS = {"cell_steps": 1e11, "wall_s": 86400.0, "steps_hard": 1e15, "cells": None,
          "memory_fraction": 0.5}


@contextlib.contextmanager
def limits(**changes):
    """Temporarily change LIMITS (e.g. ``with limits(cells=5000): ...``)."""
    unknown = set(changes) - set(LIMITS)
    if unknown:
        raise KeyError(f"unknown limit(s) {sorted(unknown)}; known: {sorted(LIMITS)}")
    old = dict(LIMITS)
    LIMITS.update(changes)
    try:
        yield LIMITS
    finally:
        LIMITS.clear()
        LIMITS.update(old)


class TooLongError(InputError):
    """A run whose estimated cost is above LIMITS (allow_long / --allow-long runs it)."""


# ------------------------------------------------------------------ the speed model
#: cell-steps/s of a scene run on the CPU (f64, all effects), with its history samples: a
#: round figure below what docs/speed.csv and docs/measurements.md measure
CPU_CELL_STEPS_PER_S = 1.5e7
#: a GPU: not measured here; a conservative guess (TI_SWDVIB_CELL_STEPS_PER_S overrides)
GPU_CELL_STEPS_PER_S = 3e8
#: fixed cost of one step of a tiny mesh (serial batches; docs/measurements.md)
STEP_OVERHEAD_S = 5e-7
#: memory per cell [bytes], estimated (not measured) from the fields: Taichi's (~0.4 KB in
#: f64, state.py), the numpy mesh and calibration copies (~0.6 KB), gmsh while meshing
BYTES_PER_CELL = 1500.0
#: boundary speed as a fraction of the P-wave speed above which a run is absurd: the
#: loaded face alone then strains by more than this fraction (strain ~ v / c)
MACH_LIMIT = 0.5
#: bond strains (peak, failure) above this are no longer a small-strain lattice
STRAIN_LIMIT = 10.0
#: log10 of the largest and smallest magnitude a kernel quantity may have, per precision
#: (room for the products of two or three of them: forces, energies)
LOG_RANGE = {"f64": (-200.0, 200.0), "f32": (-30.0, 30.0)}
EPS_MACHINE = {"f64": float(np.finfo(np.float64).eps), "f32": float(np.finfo(np.float32).eps)}


def cell_steps_per_s(arch: str = "cpu") -> float:
    env = os.environ.get("TI_SWDVIB_CELL_STEPS_PER_S")
    if env:
        try:
            v = float(env)
            if v > 0 and math.isfinite(v):
                return v
        except ValueError:
            pass
    return CPU_CELL_STEPS_PER_S if arch == "cpu" else GPU_CELL_STEPS_PER_S


def wall_estimate(cells: float, steps: float, arch: str = "cpu") -> float:
    """Estimated stepping time [s] of ``steps`` steps of ``cells`` cells."""
    return steps * (STEP_OVERHEAD_S + cells / cell_steps_per_s(arch))


def _memory_total() -> float:
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return 8e9


# ------------------------------------------------------------------ formatting
def _lg(x) -> float:
    """log10 of a magnitude (-inf for 0, inf for inf, nan for nan)."""
    x = abs(float(x))
    if x == 0:
        return -math.inf
    if math.isinf(x):
        return math.inf
    return math.log10(x)


def _sci_log(lg: float) -> str:
    """A number given by its log10, as 1.2e+34 (also beyond the float range)."""
    if math.isnan(lg):
        return "nan"
    if math.isinf(lg):
        return "inf" if lg > 0 else "0"
    if -300 < lg < 300:
        return f"{10 ** lg:.3g}"
    e = math.floor(lg)
    m = 10 ** (lg - e)
    if m >= 9.995:
        m, e = 1.0, e + 1
    return f"{m:.3g}e{e:+d}"


def _fmt(v) -> str:
    if isinstance(v, float):
        return _sci_log(_lg(v)) if v >= 0 else "-" + _sci_log(_lg(v))
    return repr(v) if isinstance(v, str) else str(v)


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "forever"
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size * (2 if unit != "min" else 1):
            return f"{_sci_log(_lg(s / size))} {unit}"
    return f"{s:.2g} s"


# ------------------------------------------------------------------ attribution
#: derived quantity -> {input parameter: exponent} of its approximate power law
DEPENDS = {
    "cells": {"h": -2, "h_tip": -2, "refine_radius": 1, "width": 1, "length": 1,
              "height": 1, "mesh": 1},
    "critical time step": {"h": 1, "h_tip": 1, "E": -0.5, "rho": 0.5, "mesh": 1},
    "wave speed": {"E": 0.5, "rho": -0.5},
    "run time": {"strain_max": 1, "strain_rate": -1, "velocity": -1, "t_max": 1,
                 "time_scale": 1, "height": 0.5, "span": 0.5},
    "bond stiffness": {"E": 1, "thickness": 1, "mesh": 1},
    "node mass": {"rho": 1, "thickness": 1, "h": 2, "h_tip": 2, "mesh": 2},
    "damping coefficient": {"damping": 1, "E": 0.5, "rho": -0.5, "height": -1, "span": -2,
                            "length": -1},
    "boundary speed": {"strain_rate": 1, "velocity": 1, "time_scale": -1, "strain_peak": 1,
                       "strain_4": 1, "blend": -1, "height": 1, "span": 1, "E": -0.5,
                       "rho": 0.5},
    "bond peak strain": {"eps_b": 1, "eps_y": 1, "f_t": 1, "alpha": 1, "E": -0.5},
    "bond yield strain": {"eps_y": 1, "f_t": 1},
    "bond failure strain": {"G_F": 1, "E": -1, "eps_b": 1, "eps_y": 0.5, "f_t": -1,
                            "h": -1, "h_tip": -1, "gamma_N": 1},
    "crack-band limit": {"G_F": 1, "E": -1, "eps_b": -2, "eps_y": -2, "f_t": -2,
                         "gamma_N": 1},
    "energy scale": {"E": 1, "thickness": 1, "eps_y": 2, "f_t": 2, "width": 1, "height": 1,
                     "length": 1, "mesh": 2},
    "strain resolution": {"h": -1, "h_tip": -1, "width": 1, "height": 1, "length": 1,
                          "mesh": 1},
    "stop strain": {"strain_max": 1, "strain_peak": 1},
}


def _sum(*names):
    out = {}
    for n in names:
        sign = -1.0 if n.startswith("-") else 1.0
        for k, e in DEPENDS[n.lstrip("-")].items():
            out[k] = out.get(k, 0.0) + sign * e
    return {k: e for k, e in out.items() if e}


DEPENDS["steps"] = _sum("run time", "-critical time step")
DEPENDS["cell-steps"] = _sum("cells", "steps")
DEPENDS["memory"] = dict(DEPENDS["cells"])


def _dev(value, default) -> float | None:
    """Decades of ``value`` from ``default`` (None: not comparable)."""
    num = (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, num):
        return None
    v = float(value)
    if isinstance(default, bool) or not isinstance(default, num):
        # given where the default is None (a fracture energy, a time limit): one decade
        return 1.0 if default is None and v > 0 else None
    d = float(default)
    if not (v > 0 and d > 0) or math.isnan(v):
        return None
    if math.isinf(v):
        return 400.0
    return math.log10(v) - math.log10(d)


@dataclass
class _Context:
    table: dict  # the scene's PARAMS (may be empty)
    params: dict  # validated values


#: quantities a mesh file does not change
_MATERIAL_ONLY = ("wave speed", "bond peak strain", "bond yield strain", "crack-band limit")


def _scale_param(ctx: _Context, name: str) -> bool:
    """A parameter whose size counts in decades (its range is open at 0 or above it): not
    nu, a dip angle or a fraction that is naturally 0."""
    spec = ctx.table.get(name, (None, None, None, None))[3]
    lo = getattr(spec, "lo", None)
    return lo is not None and (lo > 0 or (lo == 0 and bool(getattr(spec, "open_lo", False))))


def _culprits(ctx: _Context, quantity: str, too: str):
    """[(name, exponent, score)] of the inputs that drove ``quantity`` too 'large' or
    'small', most to blame first."""
    deps = DEPENDS.get(quantity, {})
    sign = 1.0 if too == "large" else -1.0
    scored = []
    for name, e in deps.items():
        if name not in ctx.params:
            continue
        if name == "mesh":
            if ctx.params.get("mesh"):
                scored.append(("mesh", e, 0.5))
            continue
        default = ctx.table[name][0] if name in ctx.table else None
        d = _dev(ctx.params[name], default)
        if d is None:
            continue
        # given where the default is None (no limit, no fracture energy): either way
        score = abs(e) if default is None else e * d * sign
        if score > 0.1:
            scored.append((name, e, score))
    if not scored and ctx.params.get("mesh") and quantity not in _MATERIAL_ONLY:
        return [("mesh", 0.0, 1.0)]  # a mesh file: its size and shape set the rest
    if not scored:  # the fallback: the inputs furthest from their defaults, those the
        # quantity depends on first
        for name, row in ctx.table.items():
            d = _dev(ctx.params.get(name), row[0])
            if d is not None and abs(d) > 0.3 and (_scale_param(ctx, name) or name in deps):
                scored.append((name, 0.0, abs(d) + (1000.0 if name in deps else 0.0)))
        scored.sort(key=lambda s: -s[2])
        return scored[:2]
    scored.sort(key=lambda s: -s[2])
    top = scored[0][2]
    return [s for s in scored if s[2] >= 0.3 * top][:3]


def _unit(ctx, name):
    u = ctx.table.get(name, (None, ""))[1] if name in ctx.table else ""
    return "" if u in ("-", "", None) else f" {u}"


def _fail(ctx: _Context, quantity: str, too: str, lg: float | None, unit: str, what: str,
          bound_lg: float | None, bound_text: str | None = None, cls=InputError,
          hint: str = ""):
    """Raise one line: culprits, the derived value, what is sane, the input that would be."""
    found = _culprits(ctx, quantity, too)
    names = [n for n, _e, _s in found] or [quantity.replace(" ", "_")]
    field = ", ".join(names)
    value = _sci_log(lg) if lg is not None else "not finite"
    msg = f"{what} {value}{unit}" if what else ""
    if bound_text:
        msg += f" ({bound_text})"
    elif bound_lg is not None:
        msg += f" (sane: {'<=' if too == 'large' else '>='} {_sci_log(bound_lg)}{unit})"
    given = []
    for n, _e, _s in found:
        if n == "mesh":
            given.append(f"mesh={ctx.params.get('mesh')}")
            continue
        default = ctx.table[n][0] if n in ctx.table else None
        given.append(f"{n}={_fmt(ctx.params[n])}{_unit(ctx, n)} (default {_fmt(default)})")
    if given:
        msg += "; from " + ", ".join(given)
    suggestion = None
    if found and lg is not None and bound_lg is not None and math.isfinite(lg) and found[0][1]:
        n, e, _s = found[0]
        v = ctx.params.get(n)
        if n != "mesh" and isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 \
                and math.isfinite(float(v)):
            target = _lg(v) + (bound_lg - lg) / e
            op = "<=" if target < _lg(v) else ">="
            suggestion = f"{n} {op} {_sci_log(target)}{_unit(ctx, n)}"
            spec = ctx.table.get(n, (None, None, None, None))[3]
            lo, hi = getattr(spec, "lo", None), getattr(spec, "hi", None)
            if (op == ">=" and hi is not None and target > _lg(hi)) or \
                    (op == "<=" and lo is not None and lo > 0 and target < _lg(lo)):
                suggestion += f" (beyond its range: change another input too)"
    if suggestion:
        msg += f"; sane: {suggestion}"
    elif found and found[0][0] != "mesh" and found[0][0] in ctx.table:
        n = found[0][0]
        msg += f"; sane: {n} nearer its default {_fmt(ctx.table[n][0])}{_unit(ctx, n)}"
    if hint:
        msg += f"; {hint}"
    raise cls(field, msg)


# ------------------------------------------------------------------ the estimate
@dataclass
class Estimate:
    """What a run will cost, known before it starts (``basis``: how it was obtained)."""

    cells: float
    nodes: float
    dt: float
    critical_dt: float
    run_time: float | None  # [s] to the stop condition
    steps: float | None
    cell_steps: float | None
    wall_s: float | None
    memory_bytes: float
    long: bool = False  # above LIMITS (run only because allow_long)
    basis: str = "mesh"
    min_edge: float = 0.0  # [m] the shortest edge of the mesh

    def short(self) -> str:
        if self.cell_steps is None:
            return f"{self.cells:.0f} cells, steps unknown"
        return (f"~{_sci_log(_lg(self.cell_steps))} cell-steps "
                f"({_sci_log(_lg(self.steps))} steps x {self.cells:.0f} cells), "
                f"~{_duration(self.wall_s)}")

    def to_dict(self) -> dict:
        return {"cells": self.cells, "nodes": self.nodes, "dt": self.dt,
                "critical_dt": self.critical_dt, "run_time": self.run_time,
                "steps": self.steps, "cell_steps": self.cell_steps, "wall_s": self.wall_s,
                "memory_bytes": self.memory_bytes, "long": self.long, "basis": self.basis}


class _BoundaryRecorder:
    """Stands in for a Simulation in ``scene.setup``: records the prescribed paths."""

    def __init__(self):
        self.paths = []

    def fix(self, nodes, components=None):
        self.paths.append(None)
        return len(self.paths) - 1

    def prescribe(self, nodes, path, direction=None, components=None):
        norm = 1.0 if direction is None else float(np.linalg.norm(np.asarray(direction, float)))
        self.paths.append((path, norm))
        return len(self.paths) - 1

    def __getattr__(self, name):
        raise AttributeError(name)


def _boundary_speed(scene, t_end: float) -> float | None:
    """Largest speed [m/s] of a prescribed boundary over [0, t_end] (None: unknown)."""
    rec = _BoundaryRecorder()
    try:
        with np.errstate(all="ignore"):
            scene.setup(rec)
    except Exception:  # noqa: BLE001 - a setup that needs a real Simulation: no estimate
        return None
    best = 0.0
    for item in rec.paths:
        if item is None:
            continue
        path, norm = item
        if not (t_end > 0 and math.isfinite(t_end)):
            continue
        t = np.linspace(0.0, t_end, 4001)
        try:
            with np.errstate(all="ignore"):
                p = np.asarray(path.sample(t), float)
        except Exception:  # noqa: BLE001
            continue
        with np.errstate(all="ignore"):
            v = np.abs(np.diff(p)) / (t[1] - t[0]) * norm
        if np.any(~np.isfinite(v)):
            return math.inf
        best = max(best, float(v.max()) if len(v) else 0.0)
    return best


def _log_run_time(scene, log_dt: float) -> float | None:
    """log10 of the time [s] to the scene's stop condition (None: unknown)."""
    stop = scene.stop or {}
    load = scene.loading or {}
    cands = []

    def lsum(a, b):  # log10(10^a + 10^b)
        hi, lo = max(a, b), min(a, b)
        return hi if lo == -math.inf else hi + math.log10(1.0 + 10 ** (lo - hi))

    if "time" in stop and stop["time"]:
        cands.append(_lg(stop["time"]))
    if "steps" in stop and stop["steps"]:
        cands.append(_lg(stop["steps"]) + log_dt)
    rate = load.get("strain_rate")
    if "strain" in stop and load.get("mode") == "quasi-static" and rate:
        cands.append(lsum(_lg(stop["strain"]) - _lg(rate), _lg(0.5 * load.get("rise_time", 0.0))))
    elif ("strain" in stop or "load_progress" in stop) and scene.expected_time:
        cands.append(_lg(scene.expected_time))
    if not cands and scene.expected_time:
        cands.append(_lg(scene.expected_time))
    cands = [c for c in cands if not math.isnan(c)]
    return min(cands) if cands else None


def _calibrate(material, points, cells, plasticity, fracture):
    from .material import calibrate
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        return calibrate(material, points, cells, plasticity, fracture)


def check_scene(scene, table=None, *, precision="f64", arch="cpu", allow_long=False,
                dt_safety=None) -> Estimate:
    """Check every quantity the run of ``scene`` derives (before any Taichi field exists)
    and estimate its cost; raise InputError naming the input to blame, or TooLongError
    when the cost is above LIMITS and not ``allow_long``."""
    from .effects import Effects
    from .integrator import critical_dt

    ctx = _Context(table=dict(table or {}), params=dict(scene.params or {}))
    lo_lg, hi_lg = LOG_RANGE.get(precision, LOG_RANGE["f64"])
    mat = scene.material
    eff = Effects.of(scene.effects)
    points = np.ascontiguousarray(scene.mesh.points, dtype=np.float64)
    cells = np.ascontiguousarray(scene.mesh.cells, dtype=np.int64)
    n_cells, n_nodes = len(cells), len(points)
    safety = float(dt_safety if dt_safety is not None else scene.dt_safety)

    # -- the mesh: cells, memory --------------------------------------------------------
    if n_cells == 0:
        raise InputError("mesh" if ctx.params.get("mesh") else "h", "the mesh has no cells")
    mem = BYTES_PER_CELL * n_cells
    mem_limit = LIMITS["memory_fraction"] * _memory_total()
    if mem > mem_limit:
        _fail(ctx, "memory", "large", _lg(mem), " bytes", f"{n_cells} cells need about",
              _lg(mem_limit), f"{LIMITS['memory_fraction']:.0%} of this machine's memory is "
              f"{_sci_log(_lg(mem_limit))} bytes")
    cap = LIMITS["cells"]
    if cap is not None and n_cells > cap:
        _fail(ctx, "cells", "large", _lg(n_cells), " cells", "the mesh has", _lg(cap),
              f"the cell limit here is {cap:g}")
    used = np.zeros(n_nodes, bool)
    used[cells.ravel()] = True
    if not used.all():
        raise InputError("mesh", f"{int((~used).sum())} node(s) belong to no cell; "
                         "drop them (Mesh does) or use a mesh without them")
    extent = float(np.abs(points).max()) if n_nodes else 0.0

    # -- the step, in a normalised material (E = rho = thickness = 1) -------------------
    try:
        norm = mat.replace(E=1.0, rho=1.0, thickness=1.0, G_F=None,
                           **({"f_t": None} if hasattr(mat, "f_t") else {}))
        cal_n = _calibrate(norm, points, cells, False, False)
        with np.errstate(all="ignore"):
            dt_n = critical_dt(points, cells, cal_n, eff.angles)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a mesh the calibration cannot digest
        raise InputError("mesh" if ctx.params.get("mesh") else "h",
                         f"the mesh cannot be calibrated ({type(exc).__name__}: {exc})"
                         .splitlines()[0]) from None
    l0 = cal_n.l0
    if not (np.all(np.isfinite(l0)) and l0.min() > 0 and math.isfinite(dt_n) and dt_n > 0):
        _fail(ctx, "critical time step", "small", _lg(dt_n) if dt_n == dt_n else None, " s",
              "the mesh gives a critical time step of", None,
              "degenerate or inverted cells")
    lgE, lgrho, lgt = _lg(mat.E), _lg(mat.rho), _lg(mat.thickness)
    lg_crit = _lg(dt_n) + 0.5 * (lgrho - lgE)
    lg_dt = lg_crit + _lg(safety)
    lg_c = 0.5 * (_lg(mat.E_plane) - lgrho - _lg(1.0 - mat.nu_plane ** 2))
    if not math.isfinite(lg_c):
        _fail(ctx, "wave speed", "large" if lg_c > 0 else "small", None, " m/s",
              "the P-wave speed sqrt(E/rho) is", None)

    # -- steps to the stop condition, cost -----------------------------------------------
    lg_T = _log_run_time(scene, lg_dt)
    est = Estimate(cells=float(n_cells), nodes=float(n_nodes), dt=10 ** lg_dt if lg_dt > -300
                   else 0.0, critical_dt=10 ** lg_crit if lg_crit > -300 else 0.0,
                   run_time=None, steps=None, cell_steps=None, wall_s=None, memory_bytes=mem,
                   min_edge=float(l0.min()))
    if lg_dt < lo_lg or lg_dt > hi_lg:
        _fail(ctx, "critical time step", "small" if lg_dt < lo_lg else "large", lg_dt, " s",
              "the time step", lo_lg if lg_dt < lo_lg else hi_lg)
    if lg_T is not None:
        if math.isnan(lg_T) or lg_T == math.inf:
            _fail(ctx, "run time", "large", None, " s", "the time to the stop condition is",
                  None)
        lg_T = max(lg_T, -300.0)  # a tiny time limit: one step
        lg_steps = max(lg_T - lg_dt, 0.0)
        lg_cs = lg_steps + _lg(n_cells)
        lim_cs = _lg(LIMITS["cell_steps"])
        if lg_steps > _lg(LIMITS["steps_hard"]):
            aim = _lg(LIMITS["steps_hard"]) if allow_long else lim_cs - _lg(n_cells)
            _fail(ctx, "steps", "large", lg_steps, "", "steps to the stop condition:", aim,
                  f"more than {LIMITS['steps_hard']:g}, too many even with --allow-long")
        steps, cs = 10 ** lg_steps, 10 ** lg_cs
        wall = wall_estimate(n_cells, steps, arch)
        est.run_time, est.steps, est.cell_steps, est.wall_s = 10 ** lg_T, steps, cs, wall
        speed = cell_steps_per_s(arch)
        too_long = lg_cs > lim_cs or wall > LIMITS["wall_s"]
        if too_long and not allow_long:
            # the bound the suggestion aims at: whichever limit is the tighter one
            lg_wall_lim = _lg(LIMITS["wall_s"] * speed)
            _fail(ctx, "cell-steps", "large", lg_cs, " cell-steps",
                  f"{_sci_log(lg_steps)} steps x {n_cells} cells =", min(lim_cs, lg_wall_lim),
                  f"~{_duration(wall)} at ~{speed:.2g} cell-steps/s; the limit is "
                  f"{LIMITS['cell_steps']:g} cell-steps or {_duration(LIMITS['wall_s'])}",
                  cls=TooLongError, hint="pass --allow-long (allow_long=True) to run it anyway")
        est.long = too_long
        if scene.expected_time:
            lg_samples = _lg(scene.expected_time) - lg_dt
            if not math.isfinite(lg_samples):
                _fail(ctx, "run time", "large", lg_samples, "", "history sampling: steps "
                      "over the expected duration", None)

    # -- what the kernels hold: stiffness, masses, forces, energies ----------------------
    with np.errstate(all="ignore"):
        lg_k = (_lg(cal_n.k.max()) + lgE + lgt, _lg(cal_n.k.min()) + lgE + lgt)
        lg_m = (_lg(cal_n.node_mass.max()) + lgrho + lgt, _lg(cal_n.node_mass.min()) + lgrho + lgt)
    for what, (big, small), unit, q in (("bond stiffness", lg_k, " N/m", "bond stiffness"),
                                        ("node mass", lg_m, " kg", "node mass")):
        if big > hi_lg:
            _fail(ctx, q, "large", big, unit, f"the largest {what} is", hi_lg,
                  hint=f"beyond what {precision} arithmetic carries")
        if small < lo_lg:
            _fail(ctx, q, "small", small, unit, f"the smallest {what} is", lo_lg,
                  hint=f"below what {precision} arithmetic resolves")
    lg_l0 = (_lg(l0.max()), _lg(l0.min()))
    if lg_l0[0] > hi_lg / 2 or lg_l0[1] < lo_lg / 2:
        _fail(ctx, "strain resolution", "large", lg_l0[0] if lg_l0[0] > 0 else lg_l0[1], " m",
              "the mesh has edges of", None, f"lengths within 1e{lo_lg / 2:+.0f}..1e"
              f"{hi_lg / 2:+.0f} m are sane for {precision}")
    # strains the kernels resolve: round-off of a coordinate over the shortest edge
    lg_res = _lg(EPS_MACHINE.get(precision, EPS_MACHINE["f64"]) * max(extent, l0.max())) - lg_l0[1]
    strain_ref = max(float(getattr(mat, "eps_y", 1.0)), float(scene.stop.get("strain", 0) or 0))
    lg_energy = lg_k[0] + 2 * lg_l0[0] + 2 * _lg(min(max(strain_ref, 1e-3), STRAIN_LIMIT)) + \
        _lg(n_cells)
    if lg_energy > hi_lg:
        _fail(ctx, "energy scale", "large", lg_energy, " J", "the stored energy reaches", hi_lg)
    # the energy balance is relative to 1e-9 x the elastic energy at the yield strain
    lg_floor = -9 + math.log10(0.5) + 2 * _lg(min(mat.eps_y, 1.0)) + lgE + \
        _lg(float(cal_n.area.sum())) + lgt
    if lg_floor < LOG_RANGE["f64"][0]:
        _fail(ctx, "energy scale", "small", lg_floor, " J", "the energy scale of the balance "
              "(1e-9 x the elastic energy at the yield strain) is", LOG_RANGE["f64"][0])

    # -- damping -------------------------------------------------------------------------
    c = float(scene.damping or 0.0)
    if not (c >= 0 and math.isfinite(c)):
        _fail(ctx, "damping coefficient", "large", None, " 1/s",
              f"the damping coefficient c = damping x omega_1 is {c};", None)
    if c > 0 and _lg(c) + lg_dt > math.log10(2.0):
        _fail(ctx, "damping coefficient", "large", _lg(c) + lg_dt, "",
              "c dt (damping per step) is", math.log10(2.0),
              hint="above 2 the damping reverses every velocity each step")

    # -- loading -------------------------------------------------------------------------
    stop_strain = scene.stop.get("strain") if scene.stop else None
    if stop_strain is not None and 0 < stop_strain and _lg(stop_strain) < lg_res + 1:
        _fail(ctx, "stop strain", "small", _lg(stop_strain), "", "the target strain is", lg_res + 1,
              hint=f"smaller strains are round-off in {precision} on this mesh")
    if lg_T is not None:
        v = _boundary_speed(scene, 10 ** lg_T if lg_T < 300 else math.inf)
        if v is not None:
            lg_mach = _lg(v) - lg_c
            if lg_mach > _lg(MACH_LIMIT):
                _fail(ctx, "boundary speed", "large", lg_mach, "", "the loaded boundary moves "
                      "at a Mach number (speed / P-wave speed) of", _lg(MACH_LIMIT))

    # -- bond law: yield, peak and failure strains, crack band ---------------------------
    if eff.plasticity and _lg(mat.eps_y) < lg_res:
        _fail(ctx, "bond yield strain", "small", _lg(mat.eps_y), "", "the bond yield strain is",
              lg_res, hint=f"below the strain round-off of {precision} on this mesh")
    if eff.fracture and math.isfinite(mat.eps_b):
        peak = mat.eps_hat if eff.plasticity else mat.eps_b
        if _lg(peak) > _lg(STRAIN_LIMIT) or _lg(mat.eps_b) > _lg(STRAIN_LIMIT) * 2:
            _fail(ctx, "bond peak strain", "large", _lg(max(peak, mat.eps_b / 10)), "",
                  "the bond strain at the peak force is", _lg(STRAIN_LIMIT),
                  hint="a small-strain lattice bond never stretches that far")
        if _lg(peak) < lg_res:
            _fail(ctx, "bond peak strain", "small", _lg(peak), "",
                  "the bond strain at the peak force is", lg_res,
                  hint=f"below the strain round-off of {precision} on this mesh")
        if mat.G_F is not None:
            try:
                with np.errstate(all="ignore"):
                    lim = float(mat.max_cell_size())
            except (ArithmeticError, ValueError):
                lim = math.nan
            if math.isnan(lim):  # 0 (G_F = 0: Case I) and inf are what they say
                _fail(ctx, "crack-band limit", "small", None, " m",
                      "the crack-band limit cannot be computed:", None)
    try:
        cal = _calibrate(mat, points, cells, eff.plasticity, eff.fracture)
    except InputError:
        raise
    except (ArithmeticError, ValueError) as exc:
        _fail(ctx, "bond failure strain", "large", None, "",
              f"the bond calibration fails ({type(exc).__name__}: {exc}):", None)
    with np.errstate(all="ignore"):
        ef = np.asarray(cal.eps_f, float)
        if np.isnan(ef).any():
            _fail(ctx, "bond failure strain", "large", None, "", "the bond failure strain is",
                  None)
        fin = ef[np.isfinite(ef)]
        if eff.fracture and fin.size and fin.max() > STRAIN_LIMIT:
            _fail(ctx, "bond failure strain", "large", _lg(fin.max()), "",
                  "the largest bond failure strain eps_f is", _lg(STRAIN_LIMIT),
                  hint="a small-strain lattice bond never stretches that far")
        for name in ("kappa0", "s0", "band", "f_t"):  # cell softening constants
            val = getattr(cal, name, None)
            if isinstance(val, (int, float)) and math.isnan(val):
                _fail(ctx, "bond failure strain", "large", None, "",
                      f"the cell softening constant {name} is", None)
        band = getattr(cal, "band", 0.0)
        kappa0 = getattr(cal, "kappa0", math.inf)
        if eff.fracture and isinstance(kappa0, float) and math.isfinite(kappa0) and \
                isinstance(band, float) and math.isfinite(band) and band > 0:
            s0 = float(getattr(cal, "s0", 0.0) or 0.0)
            if s0 > 0 and math.isfinite(s0):
                lg_fail = _lg(band) - lg_l0[1]  # the softening strain over the band width
                if lg_fail > _lg(STRAIN_LIMIT) * 3:
                    _fail(ctx, "bond failure strain", "large", lg_fail, "",
                          "the crack opening over the smallest cell (2 G_F / f_t / edge) is",
                          _lg(STRAIN_LIMIT) * 3)
    return est


# ------------------------------------------------------------------ before meshing
def precheck_material(mod, given: dict, full: dict, *, precision="f64", arch="cpu",
                      dt_safety=None):
    """Before building: the P-wave speed sqrt(E / rho) of the scene's material parameters
    (a scene derives its loading periods and damping from it, which would overflow or
    divide by zero). When it is out of range, the scene is built with E and rho at their
    defaults and its steps (or boundary Mach number) scaled by the wave speed, so the
    message says what the run would cost and which E or rho would be sane."""
    table = mod.PARAMS
    E, rho = full.get("E"), full.get("rho")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
               for v in (E, rho)):
        return
    lo_lg, hi_lg = LOG_RANGE["f64"]
    lg_c = 0.5 * (_lg(E) - _lg(rho))
    if lo_lg / 2 <= lg_c <= hi_lg / 2:
        return
    ctx = _Context(table=dict(table), params=dict(full))
    too = "large" if lg_c > 0 else "small"
    ref = {k: v for k, v in given.items() if k not in ("E", "rho")}
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            scene = mod.build(**ref)
        with limits(cells=None):
            est = check_scene(scene, table, precision=precision, arch=arch, allow_long=True,
                              dt_safety=dt_safety)
        lg_c_ref = _lg(scene.material.wave_speed)
    except Exception:  # noqa: BLE001 - no reference: the wave speed alone
        est = None
    if est is not None and est.steps is not None and too == "large":
        lg_steps = _lg(est.steps) + lg_c - lg_c_ref
        _fail(ctx, "steps", "large", lg_steps, " steps", f"the wave speed sqrt(E/rho) "
              f"{_sci_log(lg_c)} m/s makes the time step so small that the run needs about",
              _lg(LIMITS["cell_steps"]) - _lg(est.cells))
    if est is not None and too == "small" and est.run_time:
        v = _boundary_speed(scene, est.run_time)
        if v:
            lg_mach = _lg(v) - lg_c
            _fail(ctx, "boundary speed", "large", lg_mach, "", f"the wave speed sqrt(E/rho) is "
                  f"{_sci_log(lg_c)} m/s: the loaded boundary moves at a Mach number of",
                  _lg(MACH_LIMIT))
    _fail(ctx, "wave speed", too, lg_c, " m/s", "the wave speed sqrt(E/rho) is",
          hi_lg / 2 if too == "large" else lo_lg / 2)


def _size_params(table: dict) -> list:
    """Names of the mesh-size parameters of a scene (their help says "mesh size")."""
    out = []
    for name, row in table.items():
        help_ = str(row[2]).lower() if len(row) > 2 else ""
        if "mesh size" in help_ and isinstance(row[0], (int, float)) and not isinstance(row[0], bool):
            out.append(name)
    return out


def _cells_guess(p: dict, sizes: list) -> float | None:
    """A rough cell count of the scene's mesh (None: the scene's geometry is unknown)."""
    L = p.get("width") or p.get("length")
    H = p.get("height")
    if not (isinstance(L, (int, float)) and isinstance(H, (int, float))) or "h" not in sizes:
        return None
    A = float(L) * float(H)
    h = float(p["h"])
    per = math.sqrt(3.0) / 4.0
    n = A / (per * h * h)
    for s in sizes:
        if s == "h":
            continue
        hs = min(float(p[s]), h)
        r = max(float(p.get("refine_radius") or hs), hs)
        zone = min(A, 2.0 * math.pi * r * r + 2.0 * (L + H) * hs)
        n += zone / (per * hs * hs) + 2.0 * 2.0 * math.pi * r * 2.0 / (per * hs)
    return n


def precheck_params(mod, given: dict, full: dict, *, precision="f64", arch="cpu",
                    allow_long=False, dt_safety=None):
    """Before meshing: refuse a mesh that is far too fine (or large) for its memory or its
    cost, from a coarse probe of the same scene scaled to the asked sizes. Returns the
    probe's Estimate (scaled), or None when the mesh is small enough to just build."""
    table = mod.PARAMS
    if full.get("mesh"):
        return None
    sizes = [s for s in _size_params(table) if isinstance(full.get(s), (int, float))]
    if not sizes:
        return None
    defaults = {k: row[0] for k, row in table.items()}
    guess, guess0 = _cells_guess(full, sizes), _cells_guess(defaults, sizes)
    if guess is None or guess0 is None or not math.isfinite(guess):
        return None
    cap = LIMITS["cells"]
    small = min(2e5, 10.0 * cap) if cap is not None else 2e5
    if guess <= max(4.0 * guess0, 1.0) and guess <= small or guess <= 2000:
        return None
    # the probe: every mesh size scaled up by s, so that it has ~2000 cells
    s = math.sqrt(guess / 2000.0)
    probe = dict(given)
    for name in sizes:
        spec = table[name][3]
        v = float(full[name]) * s
        hi = getattr(spec, "hi", None)
        probe[name] = min(v, hi) if hi is not None else v
    pfull = dict(full, **{k: probe[k] for k in sizes})
    pguess = _cells_guess(pfull, sizes)
    if not pguess:
        return None
    ratio = guess / pguess
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            scene = mod.build(**probe)
    except Exception:  # noqa: BLE001 - the coarse probe is not a valid scene: just build
        return None
    with limits(cells=None):
        est = check_scene(scene, table, precision=precision, arch=arch, allow_long=True,
                          dt_safety=dt_safety)
    ctx = _Context(table=dict(table), params=dict(full))
    cells = est.cells * ratio
    mem = BYTES_PER_CELL * cells
    mem_limit = LIMITS["memory_fraction"] * _memory_total()
    if mem > mem_limit:
        _fail(ctx, "memory", "large", _lg(mem), " bytes", f"a mesh of about "
              f"{_sci_log(_lg(cells))} cells needs about", _lg(mem_limit),
              f"{LIMITS['memory_fraction']:.0%} of this machine's memory is "
              f"{_sci_log(_lg(mem_limit))} bytes")
    if cap is not None and cells > cap:
        _fail(ctx, "cells", "large", _lg(cells), " cells", "the mesh would have about",
              _lg(cap), f"the cell limit here is {cap:g}")
    # the stable step shrinks as the smallest mesh size (checked against meshed runs:
    # docs/measurements.md)
    finest = min(float(full[k]) for k in sizes)
    coarsest = min(float(probe[k]) for k in sizes)
    grow = max(coarsest / finest, 1.0)
    dt = est.dt / grow
    out = Estimate(cells=cells, nodes=est.nodes * ratio, dt=dt, critical_dt=est.critical_dt / grow,
                   run_time=est.run_time, steps=None, cell_steps=None, wall_s=None,
                   memory_bytes=mem, basis=f"probe at {1 / s:.3g} x the mesh size")
    if est.steps is not None:
        steps = est.steps * grow
        cs = cells * steps
        wall = wall_estimate(cells, steps, arch)
        out.steps, out.cell_steps, out.wall_s = steps, cs, wall
        if (cs > LIMITS["cell_steps"] or wall > LIMITS["wall_s"]) and not allow_long:
            speed = cell_steps_per_s(arch)
            _fail(ctx, "cell-steps", "large", _lg(cs), " cell-steps", f"about "
                  f"{_sci_log(_lg(steps))} steps x ~{_sci_log(_lg(cells))} cells =",
                  min(_lg(LIMITS["cell_steps"]), _lg(LIMITS["wall_s"] * speed)),
                  f"~{_duration(wall)} at ~{speed:.2g} cell-steps/s, before meshing; the limit is "
                  f"{LIMITS['cell_steps']:g} cell-steps or {_duration(LIMITS['wall_s'])}",
                  cls=TooLongError, hint="pass --allow-long (allow_long=True) to run it anyway")
    return out


def attribute_build_error(table: dict, full: dict, exc: BaseException) -> InputError:
    """An InputError for an arithmetic failure while a scene derived its quantities,
    naming the given inputs furthest from their defaults."""
    ctx = _Context(table=dict(table), params=dict(full))
    found = _culprits(ctx, "__none__", "large")
    text = str(exc).splitlines()[0] if str(exc) else ""
    what = text if isinstance(exc, InputError) else \
        (f"{type(exc).__name__}: {text}" if text else type(exc).__name__)
    if not found:
        return None
    parts = [f"{n}={_fmt(full[n])}{_unit(ctx, n)} (default {_fmt(table[n][0])})" for n, _e, _s in found]
    return InputError(", ".join(n for n, _e, _s in found),
                      f"the scene cannot be built from {' and '.join(parts)} ({what}); sane: "
                      "values nearer the defaults")
