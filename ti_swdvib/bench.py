"""Benchmarks: speed of the time-stepping loop (``ti-swdvib bench speed``).

The loop alone is timed (compile time reported apart) in cell-steps per second, for effect
sets x precision x mesh size, against the numpy reference stepping the same mesh in the
same process, and against the machine's streaming bandwidth measured by a Taichi triad.
Writes speed.csv and speed.png; benchmarks are commands, not timed tests.
"""

import csv
import json
import os
import platform
import time

import numpy as np

EFFECT_SETS = {
    "bonds": (),
    "+angles": ("angles",),
    "+plasticity": ("angles", "plasticity"),
    "full": ("angles", "plasticity", "fracture"),
}


def bytes_per_cell_step(effects, real_bytes: int, nodes_per_cell: float = 0.5) -> int:
    """Bytes moved per cell-step by the three passes (the bandwidth bound's numerator).

    Cell pass: node ids 12, X and u of 3 nodes 12 r, l0 and k 6 r, cell slot forces 6 r
    written, alive 4; eps_f 3 r (fracture), eps_p 3 r read + written (plasticity or
    fracture), theta0 3 r + lambda r (angles). Gather (per cell, 3 corner slots): entries
    12 + slot forces 6 r, plus per node offsets 4 and force 2 r written. Kick-drift (per
    node): u, v, f read, u, v written (10 r), mass 1 r, boundary kind 8.
    The ~0.5 nodes per cell of a large triangle mesh convert node traffic to per cell.
    """
    r = real_bytes
    names = set(effects)
    cell = 12 + 12 * r + 6 * r + 6 * r + 4
    if "fracture" in names:
        cell += 3 * r + 4
    if names & {"plasticity", "fracture"}:
        cell += 6 * r
    if "angles" in names:
        cell += 4 * r
    gather = 12 + 6 * r + nodes_per_cell * (4 + 2 * r)
    kick = nodes_per_cell * (11 * r + 8)
    return int(round(cell + gather + kick))


def triad_bandwidth(n: int = 20_000_000, repeat: int = 5) -> float:
    """Streaming bandwidth [bytes/s] of a[i] = b[i] + s c[i] in f64 (24 bytes per element)."""
    import taichi as ti

    a = ti.field(ti.f64, n)
    b = ti.field(ti.f64, n)
    c = ti.field(ti.f64, n)

    @ti.kernel
    def init():
        for i in range(n):
            b[i] = 1.0
            c[i] = 2.0

    @ti.kernel
    def triad(s: ti.f64):
        for i in range(n):
            a[i] = b[i] + s * c[i]

    init()
    triad(3.0)
    ti.sync()
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        triad(3.0)
        ti.sync()
        best = min(best, time.perf_counter() - t)
    return 24.0 * n / best


def _specimen(cells_target: int):
    from .geometry import rectangle

    W, H = 0.05, 0.1
    h = float(np.sqrt(W * H / (0.433 * cells_target) * 1.08))
    return rectangle(W, H, h).renumber("hilbert")


def _material():
    from .material import Material

    return Material(E=5.17e9, nu=0.2, rho=2700, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2, G_F=20.0)


def _loaded(sim):
    from .loading import Velocity, edge_nodes

    X = sim.points
    sim.fix(edge_nodes(X, "bottom"), "y")
    sim.fix(np.argmin(X[:, 0] + X[:, 1]), "x")
    sim.prescribe(edge_nodes(X, "top"), Velocity(0.05), components="y")
    return sim


def time_steps(sim, min_time: float = 1.0, first: int = 10):
    """(compile+first steps [s], cell-steps/s) of the stepping loop of ``sim``."""
    import taichi as ti

    t = time.perf_counter()
    sim.step(first, check_every=0)
    ti.sync()
    compile_s = time.perf_counter() - t
    n = 20
    while True:
        t = time.perf_counter()
        sim.step(n, check_every=0)
        ti.sync()
        dt = time.perf_counter() - t
        if dt >= min_time:
            return compile_s, sim.n_cells * n / dt
        n = int(n * max(2.0, 1.2 * min_time / max(dt, 1e-6)))


def time_reference(mesh, material, effects, min_time: float = 1.0) -> float:
    """cell-steps/s of the numpy reference stepping the same mesh."""
    from . import reference as ref
    from .effects import Effects
    from .material import calibrate

    eff = Effects.of(effects)
    cal = calibrate(material, np.asarray(mesh.points), np.asarray(mesh.cells), eff.plasticity,
                    eff.fracture)
    law = ref.BondLaw(cal.eps_y, cal.eps_b, cal.alpha, eff.plasticity, eff.fracture)
    model = ref.ReferenceModel(mesh.points, mesh.cells, cal, law, eff.angles)
    n, total, steps = 1, 0.0, 0
    while total < min_time:
        t = time.perf_counter()
        model.step(1e-9, n)
        total += time.perf_counter() - t
        steps += n
        n *= 2
    return len(mesh.cells) * steps / total


def speed(out: str, quick: bool = False, arch: str = "cpu", sizes=None, precisions=("f64", "f32"),
          progress: bool = True) -> list[dict]:
    """Run the speed benchmark; writes speed.csv, speed.json and speed.png into ``out``."""
    import warnings

    from . import runtime
    from .simulation import Simulation

    os.makedirs(out, exist_ok=True)
    sizes = sizes or ((10_000,) if quick else (10_000, 100_000, 1_000_000))
    min_time = 0.3 if quick else 1.5
    rows = []
    meshes = {s: _specimen(s) for s in sizes}
    mat = _material()
    bw = {}
    for prec in precisions:
        runtime.ensure(arch, prec)
        bw[prec] = triad_bandwidth(4_000_000 if quick else 20_000_000)
        for size, mesh in meshes.items():
            ref_rate = {}
            for name, eff in EFFECT_SETS.items():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    sim = _loaded(Simulation(mesh, mat, effects=eff, precision=prec, arch=arch))
                compile_s, rate = time_steps(sim, min_time)
                if prec == "f64" and (size <= 100_000 or not quick):
                    ref_rate[name] = time_reference(mesh, mat, eff, min_time)
                nbytes = bytes_per_cell_step(eff, 4 if prec == "f32" else 8)
                bound = bw[prec] / nbytes
                row = dict(arch=arch, precision=prec, cells=sim.n_cells, effects=name,
                           compile_s=round(compile_s, 3), cell_steps_per_s=rate,
                           numpy_cell_steps_per_s=ref_rate.get(name, float("nan")),
                           speedup_vs_numpy=rate / ref_rate[name] if name in ref_rate else float("nan"),
                           bytes_per_cell_step=nbytes, bandwidth_GBps=bw[prec] / 1e9,
                           fraction_of_bandwidth_bound=rate / bound)
                rows.append(row)
                if progress:
                    print(f"{prec} {sim.n_cells:>8} cells {name:<12} {rate:10.3e} cell-steps/s"
                          f"  numpy x{row['speedup_vs_numpy']:.1f}"
                          f"  {100 * row['fraction_of_bandwidth_bound']:.0f}% of bandwidth bound",
                          flush=True)
                del sim
    _write_csv(os.path.join(out, "speed.csv"), rows)
    import taichi as ti
    meta = dict(machine=platform.platform(), processor=_cpu_model(), cpus=os.cpu_count(),
                cpu_threads=ti.lang.impl.current_cfg().cpu_max_num_threads,
                arch=arch, bandwidth_GBps={k: v / 1e9 for k, v in bw.items()})
    _atomic_text(os.path.join(out, "speed.json"), json.dumps(dict(meta=meta, rows=rows), indent=2))
    _plot_speed(os.path.join(out, "speed.png"), rows)
    return rows


def _cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux; platform.processor() elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _atomic_text(path, text):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _write_csv(path, rows):
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        names = list(dict.fromkeys(k for r in rows for k in r))  # union, in order
        w = csv.DictWriter(f, fieldnames=names, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    os.replace(tmp, path)


def _plot_speed(path, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for prec, style in (("f64", "-o"), ("f32", "--s")):
        for name in EFFECT_SETS:
            pts = sorted((r["cells"], r["cell_steps_per_s"]) for r in rows
                         if r["precision"] == prec and r["effects"] == name)
            if pts:
                ax.plot(*zip(*pts), style, label=f"{name} {prec}")
    ref = sorted((r["cells"], r["numpy_cell_steps_per_s"]) for r in rows
                 if r["precision"] == "f64" and r["effects"] == "full"
                 and np.isfinite(r["numpy_cell_steps_per_s"]))
    if ref:
        ax.plot(*zip(*ref), ":k^", label="numpy reference (full, f64)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cells")
    ax.set_ylabel("cell-steps / s")
    ax.set_title("time-stepping speed")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


# ----------------------------------------------------------------- accuracy vs cost
from .convergence import accuracy  # noqa: E402,F401  (``ti-swdvib bench accuracy``)
