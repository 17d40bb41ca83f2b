"""The files a run leaves in its output folder (all written atomically).

    history.csv          one row per sample; columns BASE_COLUMNS + the scene's columns
    history_units.json   {column: SI unit}
    mesh.vtu             the mesh (meshio)
    final_state.npz      displacements, velocities (n,2); eps_p, bond_alive, corner_alive (m,3);
                         damage (m,)
    summary.json         written last; ``status`` complete / failed / interrupted

A folder whose summary.json is missing, or says anything but "complete", is not a
finished run.

Every file of the package is replaced through ``atomic.atomic_path`` (a temporary file in
the same folder, then os.replace); ``atomic_write``, ``write_text_atomic``,
``write_image`` and the writers above are built on it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .atomic import (atomic_path, atomic_write, publish, temp_path, write_image,  # noqa: F401
                     write_text_atomic)

__all__ = ["atomic_path", "temp_path", "publish", "atomic_write", "write_text_atomic",
           "write_image", "write_json", "write_csv", "write_npz", "write_run", "read_csv",
           "jsonable"]


# ------------------------------------------------------------------ run folders
def jsonable(x):
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to strings."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else str(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path, data):
    return atomic_write(path, lambda f: json.dump(jsonable(data), f, indent=2, allow_nan=False))


def write_csv(path, history: dict, columns):
    cols = list(columns)
    n = len(history[cols[0]]) if cols else 0

    def fmt(c, v):
        if c in ("step", "broken_bonds"):
            return str(int(v))
        return repr(float(v))

    def write(f):
        f.write(",".join(cols) + "\n")
        for i in range(n):
            f.write(",".join(fmt(c, history[c][i]) for c in cols) + "\n")
    return atomic_write(path, write)


def write_npz(path, **arrays):
    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays), mode="wb")


def read_csv(path) -> dict:
    """history.csv back as {column: array}."""
    with open(path) as f:
        cols = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(cols)}


def write_run(run, out_dir, extra=()) -> Path:
    """Write every file of a SceneRun into ``out_dir``; summary.json last.

    Whatever fails while writing the data files, summary.json is still written (with
    status "failed" and the reason) so the folder never looks complete when it is not.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary_path = out / "summary.json"
    # a stale summary from an earlier run into this folder must not survive a crash
    if summary_path.exists():
        summary_path.unlink()
    problem = None
    try:
        write_csv(out / "history.csv", run.history, run.columns)
        write_json(out / "history_units.json", run.units())
        run.scene.mesh.write(out / "mesh.vtu")
        sim = run.sim
        b = sim.bond_states()
        write_npz(out / "final_state.npz", displacements=sim.displacements,
                  velocities=sim.velocities, eps_p=b["eps_p"], bond_alive=b["bond_alive"],
                  corner_alive=b["corner_alive"], damage=(~b["bond_alive"]).mean(axis=1))
        for write in extra:  # pictures and the like, before the summary
            write(out)
    except Exception as exc:  # noqa: BLE001 - recorded in the summary, then re-raised
        problem = exc
    try:
        summary = run.summary()
    except Exception as exc:  # noqa: BLE001
        summary = {"scene": run.scene.name, "params": run.scene.params,
                   "status": "failed", "stop_reason": f"summary failed: {exc}"}
    if problem is not None:
        summary["status"] = "failed"
        summary["stop_reason"] = f"writing outputs failed: {type(problem).__name__}: {problem}"
    write_json(summary_path, summary)
    if problem is not None:
        raise problem
    return out
