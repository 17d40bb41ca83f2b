"""The runner: a built scene with its Simulation, run to its stop conditions.

``load_scene`` validates the parameters, builds the scene (ti_swdvib.scene) and returns a
:class:`SceneRun`, the interactive runner::

    from ti_swdvib import load_scene
    run = load_scene("uniaxial_tension", h=4e-3)
    run.run()                       # to the scene's stop conditions
    run.run(until={"strain": 4e-3})  # continue (a time [s] or a dict: strain, time, steps, ...)
    run.history["stress"], run.summary(), run.sim.energies()
    run.write("outputs/ut")         # the run folder (ti_swdvib.output)

Recorders follow a run between its history samples: :class:`MovieRecorder` (movie.mp4),
:class:`FieldRecorder` (a ParaView series). :func:`main` is the entry of a scene file run
as a script (``python scenes/NAME.py h=2e-3 dip=45``).
"""
from __future__ import annotations

import json
import math
import sys
import time as _time
import warnings
from pathlib import Path as _FsPath
from typing import Callable

import numpy as np

from .errors import InputError
from .params import parse_sets
from .scene import Scene, prepare_scene, scene_module

#: history columns every scene writes (SI units in UNITS)
BASE_COLUMNS = ("step", "time", "load_progress", "strain", "stress", "kinetic", "stored",
                "plastic", "fracture", "damping", "external", "balance_error", "broken_bonds")
UNITS = {"step": "-", "time": "s", "load_progress": "-", "strain": "-", "stress": "Pa",
         "kinetic": "J", "stored": "J", "plastic": "J", "fracture": "J", "damping": "J",
         "external": "J", "balance_error": "-", "broken_bonds": "-"}

__all__ = ["SceneRun", "load_scene", "main", "MovieRecorder", "FieldRecorder",
           "BASE_COLUMNS", "UNITS", "DEFAULT_MAGNIFY"]


# ------------------------------------------------------------------ loading a scene to run
def load_scene(name_or_path, *, arch="cpu", precision="f64", quiet=False, dt_safety=None,
               allow_long=False, **params) -> "SceneRun":
    """Validate ``params`` against the scene's PARAMS, build it and return a SceneRun.

    arch, precision: of the Taichi runtime; dt_safety: time step as a fraction of the
    critical step (None: the scene's, 0.9); allow_long: run even when the estimated cost
    is above ti_swdvib.sanity.LIMITS (1e11 cell-steps or a day)."""
    t0 = _time.perf_counter()
    scene, est, mod, caught = prepare_scene(name_or_path, arch=arch, precision=precision,
                                            dt_safety=dt_safety, allow_long=allow_long,
                                            **params)
    for w in caught:  # pass on what is not ours to count
        if w.category is not UserWarning:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    run = SceneRun(scene, arch=arch, precision=precision, quiet=quiet,
                   build_s=_time.perf_counter() - t0, allow_long=allow_long,
                   table=mod.PARAMS, estimate=est)
    run.crack_band_warnings += sum(1 for w in caught if w.category is UserWarning)
    return run


# ------------------------------------------------------------------ the runner
class SceneRun:
    """A built scene with its Simulation: ``run()``, ``history``, ``summary()``.

    Attributes not found here are looked up on the Simulation (``run.energies()``,
    ``run.displacements``, ...); the Simulation itself is ``run.sim``.

    Test hook: with ``TI_SWDVIB_SIGNAL_AT="SIG@N"`` in the environment (SIG: KILL or INT),
    the process sends itself that signal at the first history sample at or after step N
    (after the sample's row and before its checkpoint), once: a deterministic kill or
    Ctrl-C point for the checkpoint tests (tests/test_checkpoint.py).
    """

    def __init__(self, scene: Scene, arch="cpu", precision="f64", quiet=False, build_s=0.0,
                 allow_long=False, table=None, estimate=None):
        from . import sanity
        from .simulation import Simulation

        if estimate is None:  # every derived quantity checked before anything is allocated
            if table is None:
                try:
                    table = scene_module(scene.name).PARAMS
                except InputError:
                    table = {}
            estimate = sanity.check_scene(scene, table, precision=precision, arch=arch,
                                          allow_long=allow_long)
        #: the cost estimate (ti_swdvib.sanity.Estimate), known before the run starts
        self.estimate = estimate
        self.scene = scene
        self.quiet = quiet
        self.status = "built"
        self.stop_reason = None
        self.error = None
        self.crack_band_warnings = 0
        t0 = _time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.sim = Simulation(scene.mesh, scene.material, effects=scene.effects,
                                  precision=precision, arch=arch, damping=scene.damping,
                                  dt_safety=scene.dt_safety)
        self.crack_band_warnings += sum(1 for w in caught if w.category is UserWarning)
        self.warnings = [str(w.message) for w in caught if w.category is UserWarning]
        if self.warnings and not quiet:
            for m in self.warnings:
                print(f"warning: {m}", file=sys.stderr)
        self.groups = scene.setup(self.sim) or {}
        self.columns = list(BASE_COLUMNS) + [c for c in scene.columns if c not in BASE_COLUMNS]
        self._rows: list[dict] = []
        self._peak = {"value": -math.inf, "row": None}
        self.timing = {"build_s": build_s, "compile_s": 0.0, "run_s": 0.0}
        self._compiled = False
        #: callables f(run, row) called after every history sample (frames, probes, ...)
        self.observers: list[Callable] = []
        #: like observers, but also called between samples when they ask for ``substeps``
        self.recorders: list = []
        hook = _signal_hook_from_env()
        if hook is not None:
            self.observers.append(hook)
        self.checkpoint_dir = None
        self.checkpoint_every = 0
        self._last_checkpoint = 0
        self._finished = (None, {})  # (n_steps, fields) of the scene's finish hook
        self._sample_row()
        self.timing["compile_s"] = _time.perf_counter() - t0
        # sampling: about scene.rows history rows over the expected duration
        if scene.expected_time:
            est = scene.expected_time / self.sim.dt
            self.every = int(min(2000, max(20, round(est / max(scene.rows, 1)))))
        else:
            self.every = 200

    def __getattr__(self, name):
        if name in ("sim", "scene"):  # not built yet
            raise AttributeError(name)
        return getattr(self.sim, name)

    # -- history ------------------------------------------------------------------------
    @property
    def rows(self) -> list:
        """The history samples so far, one dict {column: value} each (a copy of the list;
        what ``SceneFrames.frame(rows=...)`` draws the curve from)."""
        return list(self._rows)

    @property
    def history(self) -> dict:
        """The history columns (numpy arrays), one row per sample."""
        return {c: np.array([r.get(c, np.nan) for r in self._rows], dtype=float)
                for c in self.columns}

    def _sample_row(self) -> dict:
        sim = self.sim
        row = {"step": sim.n_steps, "time": sim.time}
        row.update(self.scene.measure(sim, self.groups))
        row.update(sim.history_totals())
        if not sim.effects.fracture:
            row["broken_bonds"] = 0
        self._rows.append(row)
        v = row.get(self.scene.peak, np.nan)
        if np.isfinite(v) and v > self._peak["value"]:
            self._peak = {"value": float(v), "row": len(self._rows) - 1}
        return row

    # -- stop conditions ----------------------------------------------------------------
    def _stop_conditions(self, until):
        if until is None:
            return dict(self.scene.stop)
        if isinstance(until, dict):
            allowed = ("load_progress", "strain", "drop", "time", "steps")
            for k in until:
                if k not in allowed:
                    raise InputError("until", f"unknown stop condition {k!r} (allowed: {', '.join(allowed)})")
            return dict(until)
        try:
            t = float(until)
        except (TypeError, ValueError):
            raise InputError("until", f"must be a time [s] or a dict of stop conditions (got {until!r})")
        return {"time": t}

    def _reached(self, stop, row) -> str | None:
        if "steps" in stop and row["step"] >= stop["steps"]:
            return f"step count {int(stop['steps'])} reached"
        if "time" in stop and row["time"] >= stop["time"] * (1 - 1e-12):
            return f"time {stop['time']:.6g} s reached"
        if "load_progress" in stop and row["load_progress"] >= stop["load_progress"]:
            return "load path complete"
        if "strain" in stop and row["strain"] >= stop["strain"]:
            return f"target strain {stop['strain']:.6g} reached"
        if "drop" in stop and self._peak["row"] is not None:
            peak = self._peak["value"]
            v = row.get(self.scene.peak, np.nan)
            cracked = row["broken_bonds"] > 0 or not self.sim.effects.fracture
            if peak > 0 and self._peak["row"] < len(self._rows) - 1 and cracked \
                    and v < stop["drop"] * peak:
                return f"post-peak drop to {stop['drop']:g} of the peak {self.scene.peak}"
        return None

    def _steps_to_time(self, stop):
        """Steps to take next: the sampling interval, not past a time/steps target."""
        n = self.every
        if "steps" in stop:
            n = min(n, max(int(stop["steps"]) - self.sim.n_steps, 1))
        if "time" in stop:
            left = math.ceil((stop["time"] - self.sim.time) / self.sim.dt - 1e-9)
            n = min(n, max(left, 1))
        return n

    # -- running ------------------------------------------------------------------------
    def run(self, until=None, progress=True) -> str:
        """Step until ``until`` (None: the scene's stop conditions; a time [s]; or a dict
        of: load_progress, strain, drop, time [s], steps). Returns the stop reason.
        May be called again to continue. Exceptions leave status "failed" (or
        "interrupted" on Ctrl-C) with the reason in ``stop_reason`` and propagate."""
        stop = self._stop_conditions(until)
        if not stop:
            raise InputError("until", "no stop condition: give a time, strain or steps")
        bar = self._progress_bar(progress and not self.quiet, stop)
        self.status = "running"
        t0 = _time.perf_counter()
        try:
            reason = None
            while reason is None:
                n = self._steps_to_time(stop)
                # recorders (movie frames) may look between history samples, not add rows
                div = max([int(getattr(r, "substeps", 1)) for r in self.recorders] + [1])
                for part in _split(n, div):
                    self.sim.step(part)
                    if div > 1 and part != n:
                        for r in self.recorders:
                            r(self, None)
                row = self._sample_row()
                for r in self.recorders:
                    r(self, row)
                reason = self._reached(stop, row)
                for obs in self.observers:
                    obs(self, row)
                if bar is not None:
                    self._update_bar(bar, row)
                if self.checkpoint_every and \
                        self.sim.n_steps - self._last_checkpoint >= self.checkpoint_every:
                    self.checkpoint()
        except KeyboardInterrupt:
            self.status, self.stop_reason = "interrupted", "interrupted by the user"
            if self.checkpoint_dir is not None:
                self.checkpoint()
                self.stop_reason += f"; checkpoint at step {self.sim.n_steps}"
            raise
        except Exception as exc:
            self.status = "failed"
            self.stop_reason = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            self.error = exc
            if self.checkpoint_dir is not None and self._last_checkpoint:
                self.stop_reason += f"; last good checkpoint at step {self._last_checkpoint}"
            raise
        finally:
            self.timing["run_s"] += _time.perf_counter() - t0
            if bar is not None:
                bar.close()
        self.status, self.stop_reason = "complete", reason
        return reason

    # -- checkpoints ----------------------------------------------------------------------
    def enable_checkpoints(self, directory, every: int):
        """Write a checkpoint into ``directory`` at the first history sample after every
        ``every`` steps (0: only on Ctrl-C); the last two are kept."""
        every = int(every)
        if every < 0:
            raise InputError("--checkpoint-every", f"must be a step count >= 0 (got {every})")
        self.checkpoint_dir = _FsPath(directory)
        self.checkpoint_every = every

    def checkpoint(self) -> _FsPath:
        """Write the whole state atomically (temp + rename); keep the last two."""
        from .output import write_npz
        d = self.checkpoint_dir
        d.mkdir(parents=True, exist_ok=True)
        keys = list(self._rows[0])
        rows = np.array([[r.get(k, np.nan) for k in keys] for r in self._rows], dtype=np.float64)
        path = write_npz(d / f"ckpt-{self.sim.n_steps:010d}.npz", **self.sim.save_state(),
                         rows=rows, row_keys=np.array(keys), peak_row=np.int64(
                             -1 if self._peak["row"] is None else self._peak["row"]),
                         run_s=np.float64(self.timing["run_s"]))
        self._last_checkpoint = self.sim.n_steps
        for old in sorted(d.glob("ckpt-*.npz"))[:-2]:
            old.unlink()
        return path

    def restore(self, path):
        """Continue from a checkpoint written by a run of the same scene and parameters."""
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        self.sim.load_state(data)
        keys = [str(k) for k in data["row_keys"]]
        self._rows = [dict(zip(keys, map(float, r))) for r in data["rows"]]
        pr = int(data["peak_row"])
        self._peak = {"value": -math.inf, "row": None} if pr < 0 else \
            {"value": float(self._rows[pr][self.scene.peak]), "row": pr}
        self.timing["run_s"] = float(data["run_s"])
        self._last_checkpoint = self.sim.n_steps

    def _progress_bar(self, enabled, stop):
        if not enabled or not sys.stderr.isatty():
            return None
        from tqdm import tqdm
        desc = self.scene.name
        est = getattr(self, "estimate", None)
        if est is not None and (est.long or (est.wall_s or 0) > 600):
            desc += f" (est. {est.short()})"
        return tqdm(total=100, unit="%", desc=desc, leave=True, dynamic_ncols=True,
                    bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt}% [{elapsed}<{remaining}{postfix}]")

    def _update_bar(self, bar, row):
        p = min(max(float(row.get("load_progress", 0.0)), 0.0), 1.0) * 100
        bar.update(max(p - bar.n, 0))
        bar.set_postfix_str(f"stress {row['stress'] / 1e6:.3g} MPa, broken {int(row['broken_bonds'])}",
                            refresh=False)

    # -- results ------------------------------------------------------------------------
    def peak(self) -> dict:
        """The row of the peak of the scene's peak column."""
        if self._peak["row"] is None:
            return {}
        return dict(self._rows[self._peak["row"]])

    def summary(self) -> dict:
        from . import __version__
        import platform
        import taichi as ti

        sim, sc = self.sim, self.scene
        h = self.history
        pk = self.peak()
        bal = h["balance_error"]
        cell_steps = sim.n_cells * sim.n_steps / self.timing["run_s"] if self.timing["run_s"] > 0 else None
        out = {
            "scene": sc.name, "status": self.status, "stop_reason": self.stop_reason,
            "params": sc.params, "material": sc.material.to_dict(),
            "effects": list(sim.effects.names), "damping_c": sim.damping, "loading": sc.loading,
            "nodes": sim.n_nodes, "cells": sim.n_cells, "dt": sim.dt, "critical_dt": sim.critical_dt,
            "steps": sim.n_steps, "time": sim.time,
            "peak_stress": pk.get("stress"), "strain_at_peak": pk.get("strain"),
            "final_stress": float(h["stress"][-1]) if len(h["stress"]) else None,
            "final_strain": float(h["strain"][-1]) if len(h["strain"]) else None,
            "broken_bonds": int(h["broken_bonds"][-1]) if len(h["broken_bonds"]) else 0,
            "energy_balance_error": float(np.nanmax(np.abs(bal))) if len(bal) else None,
            "crack_band_warnings": self.crack_band_warnings,
            "crack_band_cells": int(len(sim.cal.snapback_cells)),
            "crack_band_limit": sim.cal.crack_band_limit,
            "largest_cell": float(np.sqrt(sim.cal.area.max())),
            "timing": {"build_s": self.timing["build_s"], "compile_s": self.timing["compile_s"],
                       "run_s": self.timing["run_s"], "cell_steps_per_s": cell_steps,
                       "stepping": dict(sim.stepping),
                       **{k: self.timing[k] for k in ("render_s", "movie_frames")
                          if k in self.timing}},
            "versions": {"ti_swdvib": __version__, "taichi": ti.__version__,
                         "numpy": np.__version__, "python": platform.python_version()},
            "arch": sim.arch, "precision": sim.precision,
            "estimate": self.estimate.to_dict() if getattr(self, "estimate", None) else None,
        }
        notes = []
        if out["energy_balance_error"] is not None and out["energy_balance_error"] > 0.02:
            notes.append(f"energy balance error {out['energy_balance_error']:.3g} exceeds 2 %: "
                         "the step or the loading rate is too coarse to trust the energies")
        if out["crack_band_cells"]:
            notes.append(f"{out['crack_band_cells']} cells exceed the crack-band limit and fail "
                         "at the peak (eps_f = eps_b)")
        out["warnings"] = notes
        # stiffness only falls as bonds yield and break, so the critical step of the
        # undamaged lattice bounds the step for the whole run
        out["dt_note"] = "critical_dt is for the undamaged lattice; damage never raises it"
        if sc.peak != "stress":
            out[f"peak_{sc.peak}"] = pk.get(sc.peak)
        if sc.finish is not None and self.status == "complete":
            # finish may be costly (the plate relaxes a second lattice): once per state
            if self._finished[0] != sim.n_steps:
                self._finished = (sim.n_steps, sc.finish(self))
            out.update(self._finished[1])
        return out

    def write(self, out_dir, pictures=True) -> _FsPath:
        """Write history.csv, history_units.json, mesh.vtu, final_state.npz, the pictures
        (stress_strain.png, final.png) and summary.json (last)."""
        from .output import write_run
        for r in self.recorders:
            r.close(self)
        extra = [self._write_pictures] if pictures else []
        return write_run(self, out_dir, extra=extra)

    def _write_pictures(self, out):
        from .frames import scene_title
        from .plots import stress_strain
        stress_strain(self.history, out / "stress_strain.png", title=scene_title(self.scene))
        self.render(out / "final.png", field=getattr(self, "picture_field", None), panels=True)

    def caption(self, row=None) -> str:
        from .render import caption_for
        row = row if row is not None else (self._rows[-1] if self._rows else {})
        return caption_for(scene=self.scene.name, time=self.sim.time, strain=row.get("strain"),
                           stress=row.get("stress"))

    def frames(self, width=1280, height=720, field=None, autorange="frame", **kw):
        """The SceneFrames of this run (ti_swdvib.frames): the specimen coloured by damage
        (plastic strain without fracture, or ``field``), by max principal stress, and the
        response curve with the current point."""
        from .frames import SceneFrames, changed_params, panel_fields, scene_title
        kw.setdefault("magnify", DEFAULT_MAGNIFY)
        return SceneFrames(self.sim, width, height, title=scene_title(self.scene),
                           subtitle=changed_params(self.scene),
                           fields=panel_fields(self.sim, field), autorange=autorange,
                           peak_column=self.scene.peak, units=self.units(), **kw)

    def render(self, path=None, field=None, width=1280, height=720, panels=None, **kw):
        """The picture (H, W, 3) uint8 of the current state, any time during or after a run;
        also written to ``path`` (PNG) if given. ``field`` None: the three panels of
        final.png (damage, max principal stress, response curve); a field name (damage,
        plastic, stress, displacement): that field alone, with a caption (``panels=True``
        keeps the three panels with that field first). ``kw``: Renderer options."""
        from .output import write_image
        from .render import sim_render
        kw.setdefault("magnify", DEFAULT_MAGNIFY)
        if field is None or panels:
            img = self.frames(width, height, field=field, **kw).frame(rows=self._rows)
            if path is not None:
                write_image(path, img)
            return img
        return sim_render(self.sim, None if path is None else str(path), field=field,
                          width=width, height=height, caption=self.caption(), **kw)

    def _repr_png_(self):
        """Jupyter shows a run as its current picture (see render)."""
        from .frames import png_bytes
        return png_bytes(self.render())

    def plot_history(self, path=None):
        """Response, energies and cracking vs time: the matplotlib Figure, or with ``path``
        written there as a PNG (returns the path)."""
        from .plots import plot_history
        from .frames import scene_title
        return plot_history(self.history, path, title=scene_title(self.scene))

    def dataframe(self):
        """The history as a pandas DataFrame (``attrs["units"]``: the SI unit of each
        column). Needs pandas; ``pandas.DataFrame(run.history)`` is the same table."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("run.dataframe() needs pandas (pip install pandas, or "
                              "pip install 'ti_swdvib[pandas]'); run.history is the same table "
                              "as a dict of numpy columns") from None
        df = pd.DataFrame(self.history)
        df.attrs["units"] = self.units()
        return df

    def units(self) -> dict:
        u = dict(UNITS)
        u.update(self.scene.columns)
        return {c: u.get(c, "-") for c in self.columns}

    def __repr__(self):
        try:
            row = self._rows[-1] if self._rows else {}
            pk = self.peak()
            state = [f"t={self.sim.time * 1e3:.4g} ms"]
            if "load" in row and "deflection" in row:
                state += [f"deflection={row['deflection'] * 1e3:.4g} mm",
                          f"load={row['load'] * 1e-3:.4g} kN"]
            else:
                state += [f"strain={row.get('strain', math.nan):.4g}",
                          f"stress={row.get('stress', math.nan) * 1e-6:.4g} MPa"]
            if pk.get(self.scene.peak) is not None:
                v = pk[self.scene.peak]
                state.append(f"peak={v * 1e-3:.4g} kN" if self.scene.peak == "load"
                             else f"peak={v * 1e-6:.4g} MPa")
            state.append(f"broken_bonds={int(row.get('broken_bonds', 0))}")
            more = ", " + ", ".join(state)
        except Exception:  # noqa: BLE001 - a repr must not fail
            more = ""
        return (f"SceneRun({self.scene.name!r}, cells={self.sim.n_cells}, steps={self.sim.n_steps}, "
                f"status={self.status!r}{more})")


def _signal_hook_from_env():
    """The observer of TI_SWDVIB_SIGNAL_AT="KILL@N" / "INT@N" (see SceneRun), or None."""
    import os
    import signal
    spec = os.environ.get("TI_SWDVIB_SIGNAL_AT")
    if not spec:
        return None
    try:
        name, at = spec.split("@")
        sig = {"KILL": signal.SIGKILL, "INT": signal.SIGINT}[name.strip().upper()]
        at = int(at)
    except (ValueError, KeyError):
        raise InputError("TI_SWDVIB_SIGNAL_AT", f"must be KILL@N or INT@N (got {spec!r})")
    fired = []

    def hook(run, row):
        if not fired and run.sim.n_steps >= at:
            fired.append(run.sim.n_steps)
            signal.raise_signal(sig)
    return hook


def _split(n: int, parts: int):
    """n steps in ``parts`` nearly equal chunks (none empty)."""
    parts = max(1, min(parts, n))
    q, r = divmod(n, parts)
    return [q + (1 if i < r else 0) for i in range(parts)]


#: displacement magnification of pictures and movies (cracks open visibly)
DEFAULT_MAGNIFY = 10.0


class MovieRecorder:
    """Frames of a run into ``movie.mp4`` (H.264), taken by a FrameSchedule: coarse before
    the peak, fine once bonds break or the stress drops, so the crack's run is visible.
    Each frame is the run's picture (ti_swdvib.frames): the specimen coloured by ``field``
    (None: damage, or plastic strain without fracture) and by max principal stress, and the
    response curve so far with the current point; colour ranges and axis limits only widen.

    Between history samples it asks the runner for ``substeps`` looks once the post-peak
    phase starts; rendering happens only when a frame is due.
    """

    def __init__(self, run, out_dir, field=None, magnify=DEFAULT_MAGNIFY, fps=24,
                 frames=False, gif=False, width=1280, height=720, n_target=160):
        from .render import FrameSchedule, MovieWriter
        out = _FsPath(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.renderer = run.frames(width, height, field=field, autorange="running",
                                   magnify=magnify)
        self.writer = MovieWriter(str(out / "movie.mp4"), fps=fps, gif=gif,
                                  keep_frames_dir=str(out / "frames") if frames else None)
        self.schedule = FrameSchedule(n_target=n_target, p_end=run.scene.end_progress)
        self.frames = 0
        self.render_s = 0.0
        self.closed = False
        self(run, run._rows[-1] if run._rows else None)

    @property
    def substeps(self):
        return int(self.schedule.sample_factor) if self.schedule.post else 1

    def __call__(self, run, row, final=False):
        current = None  # the state between history samples, not a row of the history
        if row is None:
            row = current = {"step": run.sim.n_steps, "time": run.sim.time,
                             **run.scene.measure(run.sim, run.groups)}
            row["broken_bonds"] = run.sim.broken_bonds() if run.sim.effects.fracture else 0
        elif not run._rows or row is not run._rows[-1]:
            current = row
        if self.schedule.due(row.get("load_progress", 0.0), row.get("broken_bonds", 0),
                             row.get("stress"), final=final) or final:
            t = _time.perf_counter()
            self.writer.add(self.renderer.frame(rows=run._rows, row=current),
                            repeat=24 if final else 1)
            self.render_s += _time.perf_counter() - t
            self.frames += 1

    def close(self, run):
        if self.closed:
            return
        self.closed = True
        if run._rows:
            self(run, run._rows[-1], final=True)
        self.writer.close()
        run.timing["render_s"] = run.timing.get("render_s", 0.0) + self.render_s
        run.timing["movie_frames"] = self.frames


class FieldRecorder:
    """A ParaView time series (fields.pvd + VTU files) of about ``count`` states."""

    substeps = 1

    def __init__(self, run, out_dir, count=50):
        from .fields import FieldSeries
        self.series = FieldSeries(str(_FsPath(out_dir) / "fields"))
        est = (run.scene.expected_time or 0) / run.sim.dt / max(run.every, 1)
        self.every = max(1, int(round(est / max(count, 1)))) if est else 8
        self.n = 0
        self.closed = False
        self.series.add(run.sim, time=run.sim.time)

    def __call__(self, run, row):
        if row is None:
            return
        self.n += 1
        if self.n % self.every == 0:
            self.series.add(run.sim, time=run.sim.time)

    def close(self, run):
        if not self.closed:
            self.closed = True
            self.series.add(run.sim, time=run.sim.time)
            self.series.close()




# ------------------------------------------------------------------ a scene file as a script
def main(scene_file, argv=None) -> int:
    """``python scenes/NAME.py [KEY=VALUE ...]`` (``--set KEY=VALUE`` too): run the scene to
    its stop conditions and print its summary as JSON. The ``__main__`` of every scene file::

        if __name__ == "__main__":
            from ti_swdvib.runner import main
            raise SystemExit(main(__file__))

    Bad input prints one line on stderr and returns 2; ``--help`` lists the parameters.
    (``ti-swdvib run`` is the command with output folders, movies and checkpoints.)"""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if any(a in ("-h", "--help") for a in argv):
            mod = scene_module(scene_file)
            print(f"usage: python {_FsPath(str(scene_file)).name} [KEY=VALUE ...]\n")
            for pname, (default, unit, help_, _spec) in mod.PARAMS.items():
                print(f"    {pname} = {default!r} [{unit}]  {help_}")
            return 0
        params = parse_sets([a for a in argv if a != "--set"])
        run = load_scene(scene_file, **params)
    except InputError as exc:
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    run.run()
    print(json.dumps({k: v for k, v in run.summary().items() if k != "versions"}, indent=1,
                     default=str))
    return 0
