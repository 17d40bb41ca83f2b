"""Plots of a run's history (matplotlib's Agg canvas: no display, no pyplot state).

    stress_strain(history, "stress_strain.png")   # or load vs deflection for bending
    plot_history(history, "history.png")          # response, energies, cracking vs time
    fig = plot_history(history)                   # no path: the matplotlib Figure

``history`` is a dict of equal-length numpy arrays in SI units, as ``SceneRun.history`` or
``output.read_csv("history.csv")`` give (columns time, strain, stress, the energies,
broken_bonds; bending scenes add load [N] and deflection [m]). Rows are plotted in their
order, so load-unload loops show as loops. Files are written atomically; without a path
the functions return the Figure (Jupyter shows it; ``fig.savefig`` writes it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["stress_strain", "plot_history", "response_columns", "figure", "save_figure",
           "ENERGY_COLUMNS"]

ENERGY_COLUMNS = ("kinetic", "stored", "plastic", "fracture", "damping", "external")


def _col(history, name):
    v = history.get(name)
    if v is None:
        return None
    v = np.asarray(v, float).reshape(-1)
    return v if np.isfinite(v).any() else None


def response_columns(history):
    """(x, y, x label, y label, y name) of the response curve: load [kN] vs deflection
    [mm] where the history has both, else stress [MPa] vs strain [-]."""
    load, defl = _col(history, "load"), _col(history, "deflection")
    if load is not None and defl is not None:
        return defl * 1e3, load * 1e-3, "deflection [mm]", "load [kN]", "load"
    strain, stress = _col(history, "strain"), _col(history, "stress")
    if strain is None or stress is None:
        raise KeyError("history needs strain and stress columns (or load and deflection)")
    return strain, stress * 1e-6, "strain [-]", "stress [MPa]", "stress"


def figure(w_in, h_in, dpi=120):
    """A matplotlib Figure on the Agg canvas (no display, no pyplot state), laid out
    with the constrained layout; ``w_in`` x ``h_in`` inches at ``dpi``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w_in, h_in), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path, dpi=None):
    """Write ``fig`` to ``path`` atomically (format from the suffix, PNG by default; see
    output.atomic_path) and close it (a pyplot figure leaves pyplot's registry); returns
    the Path. The one way the package saves a figure."""
    from .output import atomic_path
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    try:
        with atomic_path(path, suffix=f".tmp.{fmt}") as tmp:
            fig.savefig(tmp, format=fmt, **({} if dpi is None else {"dpi": dpi}))
    finally:
        if getattr(fig.canvas, "manager", None) is not None:  # made by pyplot
            import matplotlib.pyplot as plt
            plt.close(fig)
    return path


def _response(ax, history, title=None):
    x, y, xl, yl, name = response_columns(history)
    ok = np.isfinite(x) & np.isfinite(y)
    ax.plot(x[ok], y[ok], "-", color="tab:blue", lw=1.5)
    if ok.any():
        i = int(np.nanargmax(np.where(ok, y, -np.inf)))
        yunit = yl.split("[")[-1].rstrip("]")
        xname, xunit = xl.split(" [")[0], xl.split("[")[-1].rstrip("]")
        xunit = "" if xunit == "-" else " " + xunit
        ax.plot([x[i]], [y[i]], "o", color="tab:red", ms=6, zorder=3,
                label=f"peak {name} {y[i]:.4g} {yunit} at {xname} {x[i]:.4g}{xunit}")
        ax.legend(loc="best", fontsize=8, frameon=False)
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    ax.grid(alpha=0.3)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    if title:
        ax.set_title(title)
    return x, y


def stress_strain(history: dict, path=None, title=None, dpi=120):
    """Stress [MPa] vs strain (or load [kN] vs deflection [mm]) with the peak marked."""
    fig = figure(6.0, 4.5, dpi)
    _response(fig.add_subplot(1, 1, 1), history, title)
    return fig if path is None else save_figure(fig, path, dpi)


def plot_history(history: dict, path=None, title=None, dpi=110):
    """Three panels: the response curve; the energies [J] vs time [ms]; broken bonds and
    the energy balance error vs time."""
    fig = figure(13.0, 4.2, dpi)
    axes = fig.subplots(1, 3)
    try:
        _response(axes[0], history, "response")
    except KeyError:
        axes[0].set_axis_off()
    t = _col(history, "time")
    t_ms = t * 1e3 if t is not None else None
    ax = axes[1]
    if t_ms is not None:
        for name in ENERGY_COLUMNS:
            v = _col(history, name)
            if v is not None:
                ax.plot(t_ms, v, lw=1.3, label=name)
        ax.legend(loc="best", fontsize=8, frameon=False)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("energy [J]")
    ax.set_title("energies")
    ax.grid(alpha=0.3)
    ax = axes[2]
    b = _col(history, "broken_bonds")
    if t_ms is not None and b is not None:
        ax.plot(t_ms, b, color="k", lw=1.3, label="broken bonds")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("broken bonds [-]")
    ax.set_title("cracking")
    ax.grid(alpha=0.3)
    e = _col(history, "balance_error")
    if t_ms is not None and e is not None:
        tw = ax.twinx()
        tw.plot(t_ms, e, color="tab:orange", lw=1.0, label="balance error")
        tw.set_ylabel("energy balance error [-]", color="tab:orange")
        tw.tick_params(axis="y", colors="tab:orange")
    if title:
        fig.suptitle(title)
    return fig if path is None else save_figure(fig, path, dpi)
