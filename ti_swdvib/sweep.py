"""Parameter sweeps: a scene run over a grid (cartesian product) of its parameters.

    ti-swdvib sweep rock_tension --grid dip=0,15,30,45,60,75,90 --workers 2 --out outputs/dip
    ti-swdvib sweep uniaxial_tension --zip eps_y=1e-3,1.5e-3 eps_b=3e-3,3.5e-3 \\
        --grid alpha=0,0.2 --out outputs/fig2b   # 4 cases; docs/sensitivity.md: the Fig. 2 study
    ti-swdvib sweep rock_tension --grid dip=0,45,90 --dry-run     # list the cases, run nothing
    ti-swdvib sweep ... --executor dask://HOST:PORT               # one Dask task per case

From Python::

    from ti_swdvib.sweep import sweep
    rows = sweep("rock_tension", {"dip": [0, 45, 90]}, {"h": 4e-3}, out="outputs/dip")
    rows[0]["peak_stress"], rows.ran, rows.skipped, rows.failed
    sweep("uniaxial_tension", zipped={"eps_y": [1e-3, 1.5e-3], "eps_b": [3e-3, 3.5e-3]})

Cases and validation
    ``--grid KEY=V1,V2,...`` (repeatable) gives each swept parameter its values, parsed as
    data like ``--set`` (int, float, true/false, none, text; never evaluated); ``--set``
    fixes the others. ``--zip KEY=V1,V2,... KEY2=W1,W2,...`` sweeps parameters together
    (case i takes value i of each list; the lists must have the same length, else one line
    naming the parameter and exit status 2); each ``--zip`` is one axis. The cases are the
    cartesian product of the axes: the grid parameters in order, then the zip groups, the
    first varying slowest. Every case is validated against the scene's PARAMS before
    anything runs: a bad name or value is one InputError line (exit status 2 on the
    command line).

Outputs (all files written atomically: a temporary file, then os.replace)
    OUT/<case>/        one folder per case, named from its grid values (filesystem-safe; a
                       short hash is appended if two names would collide), with the files of
                       a normal run (history.csv, history_units.json, mesh.vtu,
                       final_state.npz, stress_strain.png, final.png, summary.json), plus
                       break_steps.npz (the step at
                       which each cell first broke, -1: never; see ti_swdvib.probes),
                       movie.mp4 with ``--movie``, and sweep_case.json, written last: the
                       case's parameters, status, error, wall time, threads, host, pid and
                       the crack-initiation probe's result per tip.
    OUT/results.csv    one row per case, in case order (rewritten as cases finish; cases not
                       run yet say ``pending``): case, the swept and --set parameters,
                       status (complete / failed), peak_stress [Pa], strain_at_peak [-],
                       init_angle_tip1.. [deg from +x, in (-90, 90], NaN: nothing broke
                       near that tip], energy_balance_error [-], cells, steps, wall_s [s],
                       stop_reason, error. Units in results_units.json.
    OUT/peak_stress_vs_<first swept parameter>.png   peak stress vs the first swept
                       parameter (one line per combination of the other axes; Fig. 8c)
    OUT/init_angle_vs_<first swept parameter>.png   the initiation angle at each tip (with
                       the LEFM maximum-tangential-stress angle when the parameter is dip)
    OUT/stress_strain_all.png   every case's stress-strain curve (Fig. 8b)
    OUT/crack_paths.png         every case's final damage, side by side (Fig. 9): matplotlib
                       tripcolor of per-cell damage on the reference mesh, from mesh.vtu and
                       final_state.npz, with the tips and the measured initiation directions
    OUT/sweep.json     the scene, grid, zip groups, fixed parameters and case list of the
                       last command

Resuming
    A case is finished when its summary.json says status "complete" with the same
    (validated) parameters and its sweep_case.json is there and complete; running the same
    command again skips finished cases and reruns failed or missing ones. A case that fails
    (at build, while running or while writing) is recorded with status failed and its error,
    and never stops the others. Exit status: 0 when every case is complete, 1 otherwise.

Executors
    ``local`` (default): a process pool with the 'spawn' start method (Taichi does not
    survive fork) of ``workers`` processes (default: one per core, at most one per case);
    each worker's Taichi runtime is limited to cpu_count // workers threads (``threads``
    overrides) through TI_SWDVIB_THREADS, set in the worker before it builds anything.
    The workers are long-lived: each starts Taichi once and runs case after case (its
    runtime is kept, a case's fields are freed when it returns, so a worker holds one
    case at a time); which worker runs a case does not change its bits.
    ``dask://HOST:PORT`` (or tcp://HOST:PORT, or a ``distributed.Client``): connects a
    Client to that scheduler and submits one task per case (:func:`run_case`, a module-level
    function). The workers must see OUT at the same path (one machine, or a shared file
    system) and be able to import ti_swdvib; each task uses ``threads`` Taichi threads, by
    default the worker's TI_SWDVIB_THREADS or cpu_count // the worker's thread count.
    Runs are deterministic, so both executors give the same bits.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import io
import itertools
import json
import math
import os
import re
import socket
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from .errors import InputError
from .params import parse_sets, parse_value, split_assignment, validate
from .plots import figure, save_figure

__all__ = ["sweep", "plan", "run_case", "parse_grid", "parse_zip", "expand_grid", "axes_of",
           "case_names", "read_results", "plot_sweep", "add_parser", "cli_main",
           "SweepResults"]

#: per-case result columns after the parameters (the angle columns go after strain_at_peak)
RESULT_COLUMNS = ("status", "peak_stress", "strain_at_peak", "energy_balance_error", "cells",
                  "steps", "wall_s", "stop_reason", "error")
RESULT_UNITS = {"case": "-", "status": "-", "peak_stress": "Pa", "strain_at_peak": "-",
                "energy_balance_error": "-", "cells": "-", "steps": "-", "wall_s": "s",
                "stop_reason": "-", "error": "-"}
CASE_FILE = "sweep_case.json"
BREAKS_FILE = "break_steps.npz"


class SweepResults(list):
    """The results table (a list of row dicts, in case order) with ``ran`` (cases run by
    this call), ``skipped`` (already finished), ``failed`` (rows not complete), ``out``."""

    ran: int = 0
    skipped: int = 0
    out: Path | None = None
    wall_s: float = 0.0
    pictures: dict = {}

    @property
    def failed(self) -> int:
        return sum(1 for r in self if r.get("status") != "complete")


# ------------------------------------------------------------------ the grid
def _parse_lists(items, flag, twice) -> dict:
    """["k=v1,v2,...", ...] -> {k: [parsed values]}, one-line errors naming ``flag``; a key
    given twice is an error saying ``twice`` (formatted with the key)."""
    out = {}
    for item in items or ():
        k, v = split_assignment(item, flag, "key=v1,v2,...")
        parts = [p.strip() for p in v.split(",")]
        if not v.strip() or any(p == "" for p in parts):
            raise InputError(flag, f"{k}: empty value in {v!r}")
        if k in out:
            raise InputError(flag, twice.format(k=k))
        out[k] = [parse_value(p) for p in parts]
    return out


def parse_grid(items) -> dict:
    """["dip=0,15,30", "h=2e-3,1e-3"] -> {"dip": [0, 15, 30], "h": [0.002, 0.001]}."""
    return _parse_lists(items, "--grid",
                        "{k} given twice; give all its values in one --grid {k}=v1,v2,...")


def parse_zip(items) -> dict:
    """["eps_y=1e-3,1.5e-3", "eps_b=3e-3,3.5e-3"] -> {"eps_y": [...], "eps_b": [...]}: one
    group of parameters that vary together (the lists must have the same length)."""
    return _check_zip(_parse_lists(items, "--zip", "{k} given twice in one --zip"))


def _as_table(table, flag) -> dict:
    """{name: [values]} from a dict of values or lists (a scalar is one value)."""
    out = {}
    for k, vals in dict(table).items():
        if not isinstance(k, str) or not k.isidentifier():
            raise InputError(flag, f"bad parameter name {k!r}")
        if isinstance(vals, np.ndarray):
            vals = vals.tolist()
        elif isinstance(vals, (str, bytes)) or not hasattr(vals, "__iter__"):
            vals = [vals]
        vals = [v.item() if isinstance(v, np.generic) else v for v in vals]
        if not vals:
            raise InputError(flag, f"{k}: no values")
        out[k] = list(vals)
    return out


def _as_grid(grid) -> dict:
    if grid is None:
        return {}
    if isinstance(grid, (list, tuple)):  # CLI-style strings
        return parse_grid(grid)
    return _as_table(grid, "grid")


def _check_zip(group: dict) -> dict:
    """A zip group's lists must have the same length: one line naming the parameter."""
    if not group:
        raise InputError("--zip", "no parameters; give KEY=V1,V2,... KEY2=W1,W2,...")
    first, n = next(iter(group)), len(next(iter(group.values())))
    for k, vals in group.items():
        if len(vals) != n:
            raise InputError(k, f"--zip lists must have the same length ({first} has {n} "
                                f"values, {k} has {len(vals)})")
    return group


def _as_zip(zipped) -> list[dict]:
    """The zip groups, each {name: [values]} of equal lengths: from a dict (one group), a
    list of dicts (several), or CLI strings (a list of "k=v1,v2" for one group, or a list
    of such lists, one per --zip)."""
    if not zipped:
        return []
    if isinstance(zipped, dict):
        zipped = [zipped]
    groups = []
    for g in zipped:
        if isinstance(g, str):  # one group of CLI strings
            return [parse_zip(zipped)]
        groups.append(parse_zip(g) if isinstance(g, (list, tuple))
                      else _check_zip(_as_table(g, "zip")))
    return groups


def axes_of(grid: dict, zipped=()) -> list[tuple]:
    """The sweep's axes in case order, each (keys, [value tuples]): one per grid parameter,
    then one per zip group (its parameters vary together)."""
    axes = [((k,), [(v,) for v in vals]) for k, vals in grid.items()]
    for g in zipped:
        keys = tuple(g)
        axes.append((keys, list(zip(*(g[k] for k in keys)))))
    return axes


def expand_grid(grid: dict, zipped=()) -> list[dict]:
    """The cases: the cartesian product of the grid parameters and the zip groups (each
    group's tuples taken together), the first grid parameter varying slowest."""
    axes = axes_of(grid, zipped)
    cases = []
    for combo in itertools.product(*(vals for _, vals in axes)):
        case = {}
        for (keys, _), vals in zip(axes, combo):
            case.update(zip(keys, vals))
        cases.append(case)
    return cases


def _fmt_value(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str) and ("/" in v or "\\" in v or v.endswith((".msh", ".vtu", ".xdmf"))):
        return Path(v).stem
    return str(v)


def _case_slug(case: dict) -> str:
    if not case:
        return "default"
    s = "_".join(f"{k}={_fmt_value(v)}" for k, v in case.items())
    s = re.sub(r"[^A-Za-z0-9=._+-]", "_", s).strip(".")
    return s[:100] or "case"


def case_names(cases: list[dict]) -> list[str]:
    """Folder names for the cases: k=v joined by _, filesystem-safe; a short hash of the
    exact values is appended where two names would otherwise be the same."""
    base = [_case_slug(c) for c in cases]
    counts = {}
    for b in base:
        counts[b.lower()] = counts.get(b.lower(), 0) + 1
    out = []
    for b, c in zip(base, cases):
        if counts[b.lower()] > 1:
            h = hashlib.sha1(repr(sorted((k, repr(v)) for k, v in c.items())).encode()).hexdigest()[:8]
            b = f"{b}-{h}"
        out.append(b)
    return out


def _json_roundtrip(x):
    from .output import jsonable
    return json.loads(json.dumps(jsonable(x), allow_nan=False))


# ------------------------------------------------------------------ planning
def plan(scene, grid=None, params=None, out=None, zipped=None) -> dict:
    """Validate the sweep and list its cases (nothing runs, nothing is written).

    grid: {name: [values]} (each its own axis); zipped: parameters that vary together,
    {name: [values], name2: [values]} of equal lengths (one group) or a list of such
    groups; the cases are the product of the grid axes and the groups (see expand_grid).
    Returns {scene, name, out, grid, zip (the groups), swept (every swept name, in case
    order), axes (the names of each axis), params, cases: [{name, grid (the case's swept
    values), params (given), full (validated), dir, done, state}]}; ``state`` is "done",
    "failed" (a previous attempt failed: will rerun) or "to run". Raises InputError for a
    bad scene, grid, zip, parameter name or value."""
    from .scene import scene_module

    grid = _as_grid(grid)
    groups = _as_zip(zipped)
    params = dict(params or {})
    for k in params:
        if not isinstance(k, str) or not k.isidentifier():
            raise InputError("--set", f"bad parameter name {k!r}")
    swept = list(grid)
    for g in groups:
        twice = [k for k in g if k in swept]
        if twice:
            raise InputError("--zip", f"{', '.join(twice)} swept twice (in --grid or another --zip)")
        swept += list(g)
    both = [k for k in swept if k in params]
    if both:
        raise InputError("--grid" if both[0] in grid else "--zip",
                         f"{', '.join(both)} both swept (--grid/--zip) and fixed (--set)")
    axes = axes_of(grid, groups)
    for keys, vals in axes:
        seen = set()
        for v in vals:
            key = tuple((type(x).__name__, repr(x)) for x in v)
            if key in seen:
                if len(keys) == 1:
                    raise InputError("--grid", f"{keys[0]}: value {v[0]!r} given twice")
                where = ", ".join(f"{k}={x!r}" for k, x in zip(keys, v))
                raise InputError("--zip", f"({where}) given twice")
            seen.add(key)
    mod = scene_module(scene)
    name = Path(str(scene)).stem
    lists = {**grid, **{k: vals for g in groups for k, vals in g.items()}}
    for k in swept:  # one line naming the parameter, before the per-case checks
        if k not in mod.PARAMS:
            validate(mod.PARAMS, {k: lists[k][0]})
    combos = expand_grid(grid, groups)
    names = case_names(combos)
    if out is None:
        out = Path("outputs") / (f"sweep-{name}-" + ("-".join(swept) if swept else "default"))
    out = Path(out).resolve()
    cases = []
    for cname, combo in zip(names, combos):
        given = {**params, **combo}
        try:
            full = validate(mod.PARAMS, given)
        except InputError as exc:
            where = ", ".join(f"{k}={v!r}" for k, v in combo.items())
            raise InputError(exc.field, f"{str(exc).split(': ', 1)[-1]} (case {where})") from None
        d = out / cname
        state = _state(d, name, _json_roundtrip(full))
        cases.append({"name": cname, "grid": combo, "params": given, "full": full, "dir": d,
                      "done": state == "done", "state": state})
    return {"scene": scene, "name": name, "out": out, "grid": grid, "zip": groups,
            "swept": swept, "axes": [list(keys) for keys, _ in axes], "params": params,
            "cases": cases}


def _read_json(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _state(case_dir: Path, scene_name: str, full_json) -> str:
    """done / failed / to run, from the case folder's summary.json and sweep_case.json."""
    s = _read_json(case_dir / "summary.json")
    c = _read_json(case_dir / CASE_FILE)
    if s is None and c is None:
        return "to run"
    if (s is not None and s.get("status") == "complete" and s.get("params") == full_json
            and c is not None and c.get("status") == "complete" and c.get("scene") == scene_name
            and c.get("full_params") == full_json):
        return "done"
    return "failed" if (s or c or {}).get("status") == "failed" else "to run"


# ------------------------------------------------------------------ one case (worker side)
def _cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _worker_threads() -> int:
    env = os.environ.get("TI_SWDVIB_THREADS")
    if env:
        return int(env)
    n = 1
    try:
        from distributed import get_worker
        w = get_worker()
        n = int(getattr(w, "nthreads", None) or w.state.nthreads)
    except Exception:  # noqa: BLE001 - not on a Dask worker
        pass
    return max(1, _cpu_count() // max(n, 1))


def _init_local_worker(threads):
    if threads:
        os.environ["TI_SWDVIB_THREADS"] = str(int(threads))


def _one_line(exc) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0]}" if msg else type(exc).__name__


def _num(x):
    if x is None:
        return math.nan
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def make_row(case_name, grid, params, summary, record, n_tips=None) -> dict:
    """One results row from a case's summary.json and sweep_case.json contents."""
    summary = summary or {}
    record = record or {}
    row = {"case": case_name}
    row.update(grid)
    for k, v in params.items():
        row.setdefault(k, v)
    row["status"] = record.get("status") or summary.get("status") or "failed"
    row["peak_stress"] = _num(summary.get("peak_stress"))
    row["strain_at_peak"] = _num(summary.get("strain_at_peak"))
    tips = ((record.get("probe") or {}).get("tips")) or []
    for k, t in enumerate(tips):
        row[f"init_angle_tip{k + 1}"] = _num(t.get("angle"))
    if n_tips is not None:
        for k in range(len(tips), n_tips):
            row[f"init_angle_tip{k + 1}"] = math.nan
    row["energy_balance_error"] = _num(summary.get("energy_balance_error"))
    row["cells"] = summary.get("cells", record.get("cells"))
    row["steps"] = summary.get("steps")
    row["wall_s"] = _num(record.get("wall_s"))
    row["stop_reason"] = summary.get("stop_reason") or ""
    row["error"] = record.get("error") or ("" if row["status"] == "complete"
                                           else summary.get("stop_reason") or "")
    return row


def run_case(task: dict) -> dict:
    """Run one case into its folder and return its results row (never raises for a failed
    case: the row and the folder say status failed and why).

    task: {scene, name, grid, params (given), full (validated, JSON form), dir, threads,
    movie, arch, precision, probe (CrackTipProbe keyword arguments)}. Module level, so a
    process pool or a Dask worker can import it."""
    from .output import write_json, write_npz

    t0 = time.perf_counter()
    threads = task.get("threads") or _worker_threads()
    os.environ["TI_SWDVIB_THREADS"] = str(int(threads))
    d = Path(task["dir"])
    d.mkdir(parents=True, exist_ok=True)
    for stale in (CASE_FILE, "summary.json"):  # never look finished while running again
        try:
            (d / stale).unlink()
        except FileNotFoundError:
            pass
    scene_name = Path(str(task["scene"])).stem
    run = probe = movie = None
    error = tb = None
    try:
        from .probes import CrackTipProbe
        from .runner import load_scene
        run = load_scene(task["scene"], arch=task.get("arch", "cpu"),
                         precision=task.get("precision", "f64"), quiet=True,
                         allow_long=bool(task.get("allow_long")), **task["params"])
        probe = CrackTipProbe.for_run(run, **(task.get("probe") or {}))
        probe.attach(run)
        if task.get("movie"):  # the runner's own movie recorder (closed by run.write)
            from .runner import MovieRecorder
            run.recorders.append(MovieRecorder(run, d))
            movie = "movie.mp4"
        run.run(progress=False)
    except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
        error, tb = _one_line(exc), traceback.format_exc()
    summary = None
    if run is not None:
        try:
            run.write(d)
        except Exception as exc:  # noqa: BLE001
            error = error or f"writing outputs failed: {_one_line(exc)}"
            tb = tb or traceback.format_exc()
        summary = _read_json(d / "summary.json")
        if summary is None:
            try:
                summary = _json_roundtrip(run.summary())
            except Exception:  # noqa: BLE001
                summary = {}
    else:
        summary = {"scene": scene_name, "status": "failed", "stop_reason": error,
                   "params": task.get("full")}
        try:
            write_json(d / "summary.json", summary)
        except Exception:  # noqa: BLE001
            pass
    movie_state = movie if movie and (d / movie).is_file() else None
    probe_result = None
    if probe is not None:
        try:
            write_npz(d / BREAKS_FILE, first_broken_step=probe.first_broken,
                      centroids=probe.centroids, tips=probe.tips)
            probe_result = probe.result()
        except Exception as exc:  # noqa: BLE001
            error = error or f"crack probe failed: {_one_line(exc)}"
    status = "complete" if (error is None and summary.get("status") == "complete") else "failed"
    if status == "failed" and error is None:
        error = summary.get("stop_reason") or "failed"
    record = {"scene": scene_name, "case": task["name"], "grid": task["grid"],
              "params": task["params"], "full_params": task.get("full"), "status": status,
              "error": error, "traceback": tb, "wall_s": time.perf_counter() - t0,
              "threads": int(threads), "host": socket.gethostname(), "pid": os.getpid(),
              "cells": summary.get("cells"), "movie": movie_state, "probe": probe_result}
    record = _json_roundtrip(record)
    try:
        write_json(d / CASE_FILE, record)
    except Exception as exc:  # noqa: BLE001
        record["status"] = "failed"
        record["error"] = record["error"] or f"writing {CASE_FILE} failed: {_one_line(exc)}"
    return make_row(task["name"], task["grid"], task["params"], summary, record)


# ------------------------------------------------------------------ results files
def _columns(rows, grid_keys, param_keys) -> list[str]:
    n_tips = 0
    for r in rows:
        n_tips = max(n_tips, sum(1 for k in r if k.startswith("init_angle_tip")))
    angles = [f"init_angle_tip{k + 1}" for k in range(n_tips)]
    res = list(RESULT_COLUMNS)
    return ["case", *grid_keys, *[k for k in param_keys if k not in grid_keys],
            res[0], res[1], res[2], *angles, *res[3:]]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def write_results(out: Path, rows, grid_keys, param_keys):
    from .output import write_json, write_text_atomic
    cols = _columns(rows, grid_keys, param_keys)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c, math.nan if c.startswith("init_angle") else "")) for c in cols])
    write_text_atomic(out / "results.csv", buf.getvalue())
    units = {c: RESULT_UNITS.get(c, "deg" if c.startswith("init_angle") else "(parameter)")
             for c in cols}
    write_json(out / "results_units.json", units)
    return out / "results.csv"


def read_results(path) -> list[dict]:
    """results.csv back as a list of dicts (numbers as float where they parse)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            try:
                d[k] = float(v) if k not in ("case", "status", "stop_reason", "error") else v
            except ValueError:
                d[k] = v
        out.append(d)
    return out


# ------------------------------------------------------------------ pictures
def _xvalues(vals):
    """Numeric x positions for the first grid parameter's values (categorical if needed)."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None for v in vals):
        return [float(v) for v in vals], None
    labels = [_fmt_value(v) for v in vals]
    return list(range(len(vals))), labels


def _label(case_grid: dict, skip=()) -> str:
    return ", ".join(f"{k}={_fmt_value(v)}" for k, v in case_grid.items() if k not in skip) or "all"


def _grid_unit(cases, key) -> str:
    """The unit of grid parameter ``key`` from the scene file's PARAMS ("" if unknown)."""
    if not key:
        return ""
    for c in cases:
        rec = _read_json(Path(c["dir"]) / CASE_FILE) or {}
        name = rec.get("scene")
        if not name:
            continue
        try:
            from .scene import scene_module
            row = scene_module(name).PARAMS.get(key)
        except Exception:  # noqa: BLE001 - a label without its unit
            return ""
        return "" if row is None else str(row[1])
    return ""


def _axis_label(key, unit) -> str:
    return f"{key} [{unit}]" if unit else key


def mts_strength_ratio(beta_deg: float) -> float:
    """LEFM (maximum tangential stress) strength of a crack at ``beta_deg`` from the load
    axis relative to the crack across the load (beta = 90): 1 / f with
    f = cos(theta0/2) [sin^2(beta) cos^2(theta0/2) - 3/2 sin(beta) cos(beta) sin(theta0)],
    theta0 the MTS kink angle (probes.mts_angle); inf where f <= 0 (beta -> 0)."""
    from .probes import mts_angle
    b = math.radians(float(beta_deg))
    th = math.radians(mts_angle(beta_deg)["theta0"])
    k1, k2 = math.sin(b) ** 2, math.sin(b) * math.cos(b)
    f = math.cos(th / 2) * (k1 * math.cos(th / 2) ** 2 - 1.5 * k2 * math.sin(th))
    return 1.0 / f if f > 1e-12 else math.inf


def _peak_plot(out, rows, cases, grid, path, skip=None):
    keys = list(grid)
    fig = figure(6.4, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    first = keys[0] if keys else None
    vals = grid[first] if first else [None]
    xs, labels = _xvalues(vals)
    groups = {}
    for r, c in zip(rows, cases):
        rest = tuple((k, repr(c["grid"][k])) for k in keys[1:])
        groups.setdefault(rest, []).append((c, r))
    for rest, items in groups.items():
        x, y = [], []
        for c, r in items:
            v = c["grid"].get(first) if first else None
            i = next(i for i, u in enumerate(vals) if repr(u) == repr(v)) if first else 0
            x.append(xs[i])
            y.append(r.get("peak_stress", math.nan) * 1e-6 if r.get("status") == "complete" else math.nan)
        lab = _label(items[0][0]["grid"], skip=skip or (first,)) if len(groups) > 1 else "model"
        ax.plot(x, y, "o-", lw=1.5, ms=5, label=lab)
    mts = False
    if first == "dip" and not labels and len(groups) == 1:
        # LEFM: the MTS strength of the inclined crack, scaled to the model's dip-90 peak
        ref = [yy for xx, yy in zip(x, y) if abs(xx - 90.0) < 1e-9 and math.isfinite(yy)]
        if ref:
            b = np.linspace(max(min(xs), 1.0), max(xs), 300)
            lefm = np.array([ref[0] * mts_strength_ratio(v) for v in b])
            top = np.nanmax([v for v in y if math.isfinite(v)] + [ref[0]]) * 1.35
            ax.plot(b, np.where(lefm <= 2 * top, lefm, np.nan), "k--", lw=1.0,
                    label="LEFM MTS, scaled to the dip-90 peak")
            ax.set_ylim(0.0, top)
            mts = True
    if labels:
        ax.set_xticks(xs, labels)
    ax.set_xlabel(_axis_label(first or "case", _grid_unit(cases, first)))
    ax.set_ylabel("peak stress [MPa]")
    ax.grid(alpha=0.3)
    if len(groups) > 1 or mts:
        ax.legend(fontsize=7, frameon=False)
    ax.set_title("peak stress")
    return save_figure(fig, path)


def _angle_plot(out, rows, cases, grid, path):
    from .probes import mts_angle
    keys = list(grid)
    first = keys[0]
    xs, labels = _xvalues(grid[first])
    n_tips = max((sum(1 for k in r if k.startswith("init_angle_tip")) for r in rows), default=0)
    fig = figure(6.4, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    pos = {repr(v): xs[i] for i, v in enumerate(grid[first])}
    marks = "os^v"
    for k in range(n_tips):
        x = [pos[repr(c["grid"][first])] for c in cases]
        y = [r.get(f"init_angle_tip{k + 1}", math.nan) if r.get("status") == "complete" else math.nan
             for r in rows]
        ax.plot(x, y, marks[k % 4], ms=6, label=f"tip {k + 1}", alpha=0.8)
    if first == "dip" and not labels:
        b = np.linspace(min(xs), max(xs), 181)
        ax.plot(b, [mts_angle(v)["horizontal"] for v in b], "k--", lw=1.0,
                label="LEFM MTS (dip = crack-load angle)")
    if labels:
        ax.set_xticks(xs, labels)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel(_axis_label(first, _grid_unit(cases, first)))
    ax.set_ylabel("initiation angle from horizontal [deg]")
    ax.set_ylim(-90, 90)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    ax.set_title("crack initiation angle")
    return save_figure(fig, path)


def _stress_strain_plot(out, rows, cases, grid, path):
    from matplotlib import colormaps
    from .output import read_csv
    fig = figure(7.0, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    cmap = colormaps["viridis"]
    n = max(len(cases) - 1, 1)
    drawn = 0
    for i, (c, r) in enumerate(zip(cases, rows)):
        f = Path(c["dir"]) / "history.csv"
        if not f.is_file():
            continue
        try:
            h = read_csv(f)
        except Exception:  # noqa: BLE001 - a case without a readable history is left out
            continue
        if "strain" not in h or "stress" not in h:
            continue
        ls = "-" if r.get("status") == "complete" else ":"
        ax.plot(h["strain"], h["stress"] * 1e-6, ls, color=cmap(0.9 * i / n), lw=1.3,
                label=_label(c["grid"]))
        drawn += 1
    ax.set_xlabel("strain [-]")
    ax.set_ylabel("stress [MPa]")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(fontsize=7, frameon=False, ncol=1 + drawn // 12)
    ax.set_title("stress-strain curves")
    return save_figure(fig, path)


def _crack_plot(out, rows, cases, grid, path, magnify=0.0):
    import meshio
    n = len(cases)
    ncol = min(max(n, 1), 7)
    nrow = max(1, math.ceil(n / ncol))
    panels = []
    for c in cases:
        d = Path(c["dir"])
        try:
            m = meshio.read(d / "mesh.vtu")
            tri = np.concatenate([b.data for b in m.cells if b.type == "triangle"])
            z = np.load(d / "final_state.npz")
            P = np.asarray(m.points[:, :2], float) + magnify * z["displacements"]
            panels.append((P, tri, np.asarray(z["damage"], float)))
        except Exception:  # noqa: BLE001 - no outputs: an empty panel
            panels.append(None)
    aspect = 2.0
    for p in panels:
        if p is not None:
            aspect = float(np.ptp(p[0][:, 1]) / max(np.ptp(p[0][:, 0]), 1e-300))
            break
    w_panel = 1.9
    fig = figure(w_panel * ncol + 0.9, nrow * (w_panel * min(aspect, 3.0) + 0.55))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    im = None
    for i in range(nrow * ncol):
        ax = axes[i // ncol][i % ncol]
        ax.set_axis_off()
        if i >= n:
            continue
        c, r, p = cases[i], rows[i], panels[i]
        title = _label(c["grid"])
        if r.get("status") != "complete":
            title += f"\n({r.get('status')})"
        elif isinstance(r.get("peak_stress"), (int, float)) and math.isfinite(r["peak_stress"]):
            title += f"\npeak {r['peak_stress'] * 1e-6:.3g} MPa"
        ax.set_title(title, fontsize=8)
        if p is None:
            ax.text(0.5, 0.5, "no outputs", ha="center", va="center", transform=ax.transAxes)
            continue
        P, tri, dmg = p
        im = ax.tripcolor(P[:, 0] * 1e3, P[:, 1] * 1e3, tri, facecolors=dmg, cmap="inferno_r",
                          vmin=0.0, vmax=1.0, shading="flat", rasterized=True)
        rec = _read_json(Path(c["dir"]) / CASE_FILE) or {}
        pr = rec.get("probe") or {}
        for t in pr.get("tips") or []:
            tip = np.asarray(t["tip"]) * 1e3
            if pr.get("center") is not None:  # the pre-crack, centre to tip
                cc = np.asarray(pr["center"]) * 1e3
                ax.plot([cc[0], tip[0]], [cc[1], tip[1]], "-", color="0.25", lw=1.0)
            ax.plot([tip[0]], [tip[1]], "o", ms=2.5, color="tab:cyan")
            a = t.get("angle")
            if isinstance(a, (int, float)) and math.isfinite(a) and t.get("centroids"):
                u = np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
                mean = np.asarray(t["centroids"]).mean(axis=0) * 1e3 - tip
                if mean @ u < 0:
                    u = -u
                L = 1.5 * float(t.get("radius", 3e-3)) * 1e3
                ax.plot([tip[0], tip[0] + L * u[0]], [tip[1], tip[1] + L * u[1]], "-",
                        color="tab:cyan", lw=1.2)
        ax.set_aspect("equal")
        ax.set_xlim(P[:, 0].min() * 1e3, P[:, 0].max() * 1e3)
        ax.set_ylim(P[:, 1].min() * 1e3, P[:, 1].max() * 1e3)
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.6, label="damage (broken bond fraction)")
    fig.suptitle("final damage; cyan: tips and measured initiation directions", fontsize=9)
    return save_figure(fig, path)


def plot_sweep(out, rows, cases, grid, axes=None) -> dict:
    """The sweep's pictures; returns {name: path or 'failed: ...'} (a picture that fails
    is reported, never fatal). ``axes``: the names of each axis (plan()["axes"]; default
    one per grid parameter); the x axis is the first name of the first axis, the lines
    are the values of the other axes (a zip group by its first name)."""
    out = Path(out)
    if axes:
        heads = {}
        for keys in axes:
            vals = []
            for c in cases:
                v = c["grid"].get(keys[0])
                if all(repr(v) != repr(u) for u in vals):
                    vals.append(v)
            heads[keys[0]] = vals
        grid = heads
    first = next(iter(grid), None)
    skip = tuple(axes[0]) if axes else None
    jobs = [(f"peak_stress_vs_{first or 'case'}.png", functools.partial(_peak_plot, skip=skip)),
            ("stress_strain_all.png", _stress_strain_plot),
            ("crack_paths.png", _crack_plot)]
    if first and any(k.startswith("init_angle_tip") for r in rows for k in r):
        jobs.insert(1, (f"init_angle_vs_{first}.png", _angle_plot))
    done = {}
    for name, fn in jobs:
        try:
            done[name] = str(fn(out, rows, cases, grid, out / name))
        except Exception as exc:  # noqa: BLE001
            done[name] = f"failed: {_one_line(exc)}"
            print(f"warning: {name}: {_one_line(exc)}", file=sys.stderr)
    return done


# ------------------------------------------------------------------ executors
def _executor_kind(executor):
    if executor is None or executor == "local":
        return "local", None
    if isinstance(executor, str):
        if executor.startswith("dask://"):
            return "dask", "tcp://" + executor[len("dask://"):]
        if executor.startswith(("tcp://", "tls://", "inproc://")):
            return "dask", executor
        raise InputError("--executor", f"must be local or dask://HOST:PORT (got {executor!r})")
    if hasattr(executor, "submit") and hasattr(executor, "scheduler_info"):
        return "dask", executor  # a distributed.Client
    raise InputError("executor", f"must be 'local', 'dask://HOST:PORT' or a distributed.Client "
                                 f"(got {executor!r})")


def _failed_row(case, exc) -> dict:
    rec = {"status": "failed", "error": f"worker: {_one_line(exc)}"}
    return make_row(case["name"], case["grid"], case["params"], {}, rec)


def _run_local(tasks, cases, workers, threads, on_done):
    import concurrent.futures as cf
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                  initializer=_init_local_worker, initargs=(threads,))
    try:
        futs = {pool.submit(run_case, t): i for i, t in enumerate(tasks)}
        for f in cf.as_completed(futs):
            i = futs[f]
            try:
                row = f.result()
            except Exception as exc:  # noqa: BLE001 - e.g. a worker process that died
                row = _failed_row(cases[i], exc)
            on_done(i, row)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_dask(tasks, cases, address, on_done):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--executor", "dask.distributed is not installed "
                                       "(pip install 'ti_swdvib[dask]')") from None
    own = not hasattr(address, "submit")
    if own:
        try:
            client = Client(address, timeout="30s")
        except Exception as exc:  # noqa: BLE001
            raise InputError("--executor", f"cannot connect to the Dask scheduler at {address}: "
                                           f"{_one_line(exc)}") from None
    else:
        client = address
    try:
        futs = {}
        for i, t in enumerate(tasks):
            key = f"ti-swdvib-{t['name']}-{hashlib.sha1(t['dir'].encode()).hexdigest()[:10]}-{time.time_ns()}"
            futs[client.submit(run_case, t, key=key, pure=False, retries=0)] = i
        for f in as_completed(list(futs)):
            i = futs[f]
            try:
                row = f.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker, an unpicklable error
                row = _failed_row(cases[i], exc)
            on_done(i, row)
    finally:
        if own:
            client.close()


# ------------------------------------------------------------------ the sweep
def sweep(scene, grid=None, params=None, out=None, executor="local", workers=None,
          movie=False, progress=True, threads=None, arch="cpu", precision="f64",
          probe=None, allow_long=False, zipped=None) -> SweepResults:
    """Run ``scene`` over the cartesian product of ``grid`` ({name: [values]}) and the
    ``zipped`` groups ({name: [values], name2: [values]} of equal lengths, or a list of
    such groups: their values go together, e.g. eps_b = eps_y + 2e-3) with the fixed
    ``params``, each case into OUT/<case>/; write results.csv and the pictures.

    executor  "local" (spawned process pool of ``workers``), "dask://HOST:PORT" or a
              distributed.Client; threads: Taichi threads per case (default: the cores
              split among the workers); movie: a movie.mp4 per case; probe: keyword
              arguments of ti_swdvib.probes.CrackTipProbe (radius, n_first, behind);
              allow_long: run cases above the cost limits of ti_swdvib.sanity (else such
              a case fails with the estimate as its reason).
    Returns the results table (list of dicts, case order) as a SweepResults with ``ran``,
    ``skipped``, ``failed``. Finished cases are skipped (see the module docstring).
    """
    from .output import write_json

    kind, address = _executor_kind(executor)
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise InputError("--workers", f"must be >= 1 (got {workers})")
    if threads is not None and (isinstance(threads, bool) or int(threads) < 1):
        raise InputError("--threads", f"must be >= 1 (got {threads})")
    p = plan(scene, grid, params, out, zipped=zipped)
    out, cases, grid, swept = p["out"], p["cases"], p["grid"], p["swept"]
    todo = [i for i, c in enumerate(cases) if not c["done"]]
    if kind == "local":
        workers = int(workers) if workers else min(max(len(todo), 1), _cpu_count())
        workers = max(1, min(workers, max(len(todo), 1)))
        threads = int(threads) if threads else max(1, _cpu_count() // workers)
    out.mkdir(parents=True, exist_ok=True)
    param_keys = list(p["params"])
    write_json(out / "sweep.json", {
        "scene": str(scene), "grid": grid, "zip": p["zip"], "params": p["params"],
        "executor": str(executor), "workers": workers, "threads": threads, "movie": bool(movie),
        "cases": [{"name": c["name"], "grid": c["grid"]} for c in cases]})

    def say(msg):
        if progress:
            print(msg, file=sys.stderr, flush=True)

    rows = [None] * len(cases)
    for i, c in enumerate(cases):
        if c["done"]:
            rows[i] = make_row(c["name"], c["grid"], c["params"], _read_json(c["dir"] / "summary.json"),
                               _read_json(c["dir"] / CASE_FILE))
        else:
            rows[i] = {"case": c["name"], **c["grid"], **{k: v for k, v in c["params"].items()
                                                          if k not in c["grid"]}, "status": "pending"}
    how = f"{workers} workers x {threads} threads" if kind == "local" else f"dask {address if isinstance(address, str) else 'client'}"
    say(f"sweep {p['name']}: {len(cases)} cases, {len(todo)} to run, {len(cases) - len(todo)} "
        f"finished already; {how}; out {out}")
    t0 = time.perf_counter()
    finished = [0]

    def table():
        return [r for r in rows]

    def on_done(i, row):
        rows[i] = row
        finished[0] += 1
        ang = [f"{row[k]:.1f}" for k in row if k.startswith("init_angle_tip")]
        pk = row.get("peak_stress", math.nan)
        extra = f"peak {pk * 1e-6:.4g} MPa" if isinstance(pk, float) and math.isfinite(pk) else ""
        if ang:
            extra += f", initiation {'/'.join(ang)} deg"
        if row["status"] != "complete":
            extra += f" ({row.get('error')})"
        say(f"[{finished[0]}/{len(todo)}] {cases[i]['name']}: {row['status']} {extra}, "
            f"{row.get('wall_s', math.nan):.1f} s")
        try:
            write_results(out, table(), swept, param_keys)
        except Exception as exc:  # noqa: BLE001 - rewritten at the end anyway
            say(f"warning: results.csv: {_one_line(exc)}")

    tasks = [{"scene": str(scene), "name": cases[i]["name"], "grid": cases[i]["grid"],
              "params": cases[i]["params"], "full": _json_roundtrip(cases[i]["full"]),
              "dir": str(cases[i]["dir"]), "threads": threads, "movie": bool(movie),
              "arch": arch, "precision": precision, "probe": dict(probe or {}),
              "allow_long": bool(allow_long)} for i in todo]
    interrupted = None
    try:
        if tasks:
            if kind == "local":
                _run_local(tasks, [cases[i] for i in todo], workers, threads,
                           lambda j, row: on_done(todo[j], row))
            else:
                _run_dask(tasks, [cases[i] for i in todo], address,
                          lambda j, row: on_done(todo[j], row))
    except KeyboardInterrupt as exc:
        interrupted = exc
    n_tips = max((sum(1 for k in r if k.startswith("init_angle_tip")) for r in rows), default=0)
    for r in rows:
        for k in range(n_tips):
            r.setdefault(f"init_angle_tip{k + 1}", math.nan)
    write_results(out, rows, swept, param_keys)
    if interrupted is not None:
        raise interrupted
    pictures = plot_sweep(out, rows, cases, grid, axes=p["axes"])
    res = SweepResults(rows)
    res.ran, res.skipped, res.out = len(todo), len(cases) - len(todo), out
    res.pictures = pictures
    res.wall_s = time.perf_counter() - t0
    say(f"sweep {p['name']}: {res.ran} cases run, {res.skipped} skipped, {res.failed} not complete; "
        f"{res.wall_s:.1f} s; results in {out / 'results.csv'}")
    return res


# ------------------------------------------------------------------ command line
def add_parser(subparsers):
    """Register ``sweep`` on an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "sweep", help="run a scene over a grid of parameters (results.csv and pictures)",
        description="Run SCENE for every combination of the --grid values and the --zip "
                    "tuples (cartesian product), each case into OUT/<case>/, then write "
                    "OUT/results.csv and the pictures. Finished cases are skipped when the "
                    "same command runs again.")
    p.add_argument("scene", help="scene name (in scenes/) or path to a scene .py file")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept parameter and its values (repeatable: the cases are the product)")
    p.add_argument("--zip", dest="zips", action="append", nargs="+", default=[],
                   metavar="KEY=V1,V2,...",
                   help="parameters swept together, value i of each in case i (lists of equal "
                        "length; repeatable, each --zip one axis of the product with --grid)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed scene parameter (repeatable)")
    p.add_argument("--workers", type=int, default=None,
                   help="local executor: worker processes (default: one per core)")
    p.add_argument("--threads", type=int, default=None,
                   help="Taichi threads per case (default: cores // workers)")
    p.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                   help="where the cases run (default local)")
    p.add_argument("--movie", action="store_true", help="also write movie.mp4 for every case")
    p.add_argument("--out", help="output folder (default outputs/sweep-<scene>-<swept keys>)")
    p.add_argument("--dry-run", action="store_true", help="list the cases and run nothing")
    p.add_argument("--allow-long", action="store_true",
                   help="run cases even when their estimated cost is above 1e11 cell-steps or a day")
    p.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"))
    p.add_argument("--precision", default="f64", choices=("f32", "f64"))
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(sweep_main=cli_main)
    return p


def cli_main(args) -> int:
    """The ``sweep`` command: 0 all complete, 1 some case failed, 2 bad input, 130 Ctrl-C."""
    try:
        grid = parse_grid(args.grid)
        zipped = [parse_zip(items) for items in getattr(args, "zips", None) or ()]
        params = parse_sets(args.sets)
        if args.dry_run:
            p = plan(args.scene, grid, params, args.out, zipped=zipped)
            _executor_kind(args.executor)  # a bad executor is bad input even here
            width = max((len(c["name"]) for c in p["cases"]), default=4)
            print(f"{p['name']}: {len(p['cases'])} cases -> {p['out']}")
            for c in p["cases"]:
                print(f"  {c['name']:<{width}}  {c['state']}")
            n = sum(1 for c in p["cases"] if not c["done"])
            print(f"{n} to run, {len(p['cases']) - n} finished")
            return 0
        res = sweep(args.scene, grid, params, out=args.out, executor=args.executor,
                    workers=args.workers, movie=args.movie, progress=not args.quiet,
                    threads=args.threads, arch=args.arch, precision=args.precision,
                    allow_long=getattr(args, "allow_long", False), zipped=zipped)
    except InputError as exc:
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sweep interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"{res.ran} cases run, {res.skipped} skipped, {res.failed} not complete; "
              f"results in {res.out / 'results.csv'}")
    return 0 if res.failed == 0 else 1
