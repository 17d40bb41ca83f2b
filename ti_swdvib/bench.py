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
#: mesh levels of rock_tension: (h, h_tip) [m]
H_LEVELS = ((4e-3, 1.5e-3), (3e-3, 1e-3), (2e-3, 7e-4), (1.5e-3, 5e-4))
#: tip sizes [m] tried at the default far-field h (the tip knob apart from the bulk mesh)
TIP_LEVELS = (5e-4, 3.5e-4)
RATES = (0.4, 0.1, 0.05)           # quasi-static strain rates [1/s]
DT_SAFETY = (0.9, 0.5)
#: the --quick grid: coarse meshes and fast loading, to check the machinery in a minute
QUICK_LEVELS = ((8e-3, 3e-3), (6e-3, 2e-3))
QUICK_RATES = (0.8, 0.4)
QUICK_TIPS = (1.5e-3,)


def accuracy_cases(quick: bool = False) -> list[dict]:
    """The grid: one knob at a time around the default setting, for each main case, plus
    the most accurate run (finest mesh, slowest loading, smallest step, f64) as reference.
    """
    levels = QUICK_LEVELS if quick else H_LEVELS
    rates = QUICK_RATES if quick else RATES
    dts = DT_SAFETY
    dips = (90.0,) if quick else (45.0, 90.0)
    base = dict(level=len(levels) - 2, strain_rate=rates[-2], dt_safety=0.9,
                precision="f64", effects="full")
    cases = []
    for dip in dips:
        ref = dict(base, level=len(levels) - 1, strain_rate=rates[-1], dt_safety=dts[-1],
                   reference=True)
        grid = [ref, dict(base)]
        grid += [dict(base, level=i) for i in range(len(levels)) if i != base["level"]]
        grid += [dict(base, h_tip=t) for t in (QUICK_TIPS if quick else TIP_LEVELS)]
        grid += [dict(base, strain_rate=r) for r in rates if r != base["strain_rate"]]
        grid += [dict(base, dt_safety=d) for d in dts if d != base["dt_safety"]]
        grid += [dict(base, precision="f32")]
        grid += [dict(base, effects="no-damping")]
        seen = set()
        for g in grid:
            key = tuple(sorted((k, v) for k, v in g.items() if k != "reference"))
            if key in seen:
                continue
            seen.add(key)
            h, h_tip = levels[g["level"]]
            h_tip = g.get("h_tip", h_tip)
            cases.append(dict(g, dip=dip, h=h, h_tip=h_tip, reference=g.get("reference", False)))
    return cases


def _run_case(scene, params, precision="f64", dt_safety=None, probe=False):
    """(run, summary, wall time [s]); with ``probe`` the crack-tip probe of the sweep
    records where bonds break first (run.crack_probe)."""
    import warnings

    from .scene import load_scene

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        run = load_scene(scene, precision=precision, quiet=True, dt_safety=dt_safety, **params)
        if probe:
            from .probes import CrackTipProbe
            run.crack_probe = CrackTipProbe.for_run(run)
            run.crack_probe.attach(run)
        run.run(progress=False)
        wall = time.perf_counter() - t0
    return run, run.summary(), wall


def _cost(summary, wall):
    """The cost columns of a bench row (and its energy balance error)."""
    t = summary["timing"]
    return dict(energy_balance_error=summary["energy_balance_error"], cells=summary["cells"],
                steps=summary["steps"], wall_s=wall, run_s=t["run_s"],
                cell_steps_per_s=t["cell_steps_per_s"])


def _initiation_angles(run):
    """Initiation angle [deg from horizontal] at the two pre-crack tips (NaN: none)."""
    a = list(run.crack_probe.angles()) + [float("nan")] * 2
    return a[0], a[1]


def accuracy(out: str, quick: bool = False, progress: bool = True) -> list[dict]:
    """Run the accuracy-vs-cost grid; writes accuracy_cost.csv, accuracy_cost.png, REPORT.md."""
    os.makedirs(out, exist_ok=True)
    rows = []
    cases = accuracy_cases(quick)
    for i, c in enumerate(cases):
        params = dict(dip=c["dip"], h=c["h"], h_tip=c["h_tip"], strain_rate=c["strain_rate"])
        if c["effects"] == "no-damping":
            params["damping"] = 0.0
        run, s, wall = _run_case("rock_tension", params, c["precision"], c["dt_safety"], probe=True)
        a = _initiation_angles(run)
        row = dict(case="rock_tension", dip=c["dip"], h=c["h"], h_tip=c["h_tip"],
                   strain_rate=c["strain_rate"], dt_safety=c["dt_safety"],
                   precision=c["precision"], effects=c["effects"], reference=c["reference"],
                   peak_stress=s["peak_stress"], strain_at_peak=s["strain_at_peak"],
                   angle_tip1=a[0], angle_tip2=a[1], **_cost(s, wall))
        rows.append(row)
        if progress:
            print(f"[{i + 1}/{len(cases)}] dip {c['dip']:.0f} h {c['h'] * 1e3:.1f} mm h_tip "
                  f"{c['h_tip'] * 1e3:.2f} mm rate "
                  f"{c['strain_rate']} dt {c['dt_safety']} {c['precision']} {c['effects']}: "
                  f"peak {s['peak_stress'] / 1e6:.4f} MPa, {wall:.1f} s", flush=True)
        del run
    _errors_against_reference(rows)
    rows += _patch_rows(quick, progress)
    rows += _strength_rows(quick, progress)
    rows += _fracture_energy_rows(quick, progress)
    _write_csv(os.path.join(out, "accuracy_cost.csv"), rows)
    _plot_accuracy(os.path.join(out, "accuracy_cost.png"), rows)
    _atomic_text(os.path.join(out, "REPORT.md"), _report(rows, quick))
    return rows


def _errors_against_reference(rows):
    for dip in sorted({r["dip"] for r in rows}):
        group = [r for r in rows if r["dip"] == dip and r["case"] == "rock_tension"]
        ref = next(r for r in group if r["reference"])
        for r in group:
            r["err_peak_stress"] = abs(r["peak_stress"] / ref["peak_stress"] - 1)
            r["err_strain_at_peak"] = abs(r["strain_at_peak"] / ref["strain_at_peak"] - 1)
            da = [abs(r[k] - ref[k]) for k in ("angle_tip1", "angle_tip2")
                  if np.isfinite(r[k]) and np.isfinite(ref[k])]
            r["err_angle_deg"] = max(da) if da else float("nan")
            # against theory: the LEFM maximum-tangential-stress kink of the slit
            from .probes import mts_angle
            mts = mts_angle(dip)["horizontal"]
            dm = [abs(r[k] - mts) for k in ("angle_tip1", "angle_tip2") if np.isfinite(r[k])]
            r["err_angle_mts_deg"] = max(dm) if dm else float("nan")


def _patch_rows(quick, progress):
    """Patch-test E and nu of the uniaxial_tension scene at each mesh level (theory: input)."""
    rows = []
    levels = QUICK_LEVELS if quick else H_LEVELS
    for h, _ in levels:
        run, s, wall = _run_case("uniaxial_tension", dict(h=h, eps_y=1.0, eps_b=2.0, G_F=None,
                                                          strain_max=2e-4))
        hist = run.history
        sel = hist["strain"] > 0.3 * hist["strain"].max()
        E = np.polyfit(hist["strain"][sel], hist["stress"][sel], 1)[0]
        nu = -np.polyfit(hist["strain"][sel], hist["lateral_strain"][sel], 1)[0]
        mat = run.sim.material
        rows.append(dict(case="patch_test", h=h, precision="f64", effects="angles",
                         E_eff=E, nu_eff=nu, err_E=abs(E / mat.E_plane - 1),
                         err_nu=abs(nu - mat.nu_plane), **_cost(s, wall)))
        if progress:
            print(f"patch test h {h * 1e3:.1f} mm: E err {rows[-1]['err_E']:.4f}, nu "
                  f"{nu:.4f}, {wall:.1f} s", flush=True)
    return rows


def _strength_rows(quick, progress):
    """Uniaxial tensile strength of the rock_tension material (no pre-crack) at each mesh
    level: the bulk strength the far-field mesh gives, apart from any crack."""
    from .scene import scene_module

    rock = scene_module("rock_tension").PARAMS
    material = {k: rock[k][0] for k in ("E", "nu", "rho", "thickness", "eps_y", "eps_b", "alpha", "G_F")}
    rows = []
    levels = QUICK_LEVELS if quick else H_LEVELS
    for h, _ in levels:
        run, s, wall = _run_case("uniaxial_tension", dict(h=h, strain_max=1e-2, **material))
        rows.append(dict(case="bulk_strength", h=h, precision="f64", effects="full",
                         peak_stress=s["peak_stress"], strain_at_peak=s["strain_at_peak"],
                         **_cost(s, wall)))
        if progress:
            print(f"bulk strength h {h * 1e3:.1f} mm: {s['peak_stress'] / 1e6:.3f} MPa at strain "
                  f"{s['strain_at_peak']:.3g}, {wall:.1f} s", flush=True)
    return rows


def _fracture_energy_rows(quick, progress):
    """Dissipated fracture energy of three-point bending (Case II) against G_F x ligament."""
    rows = []
    tips = (1.5e-3,) if quick else (4.5e-4, 3e-4, 1.5e-4)
    for h_tip in tips:
        extra = dict(h=8e-3, strain_rate=0.6) if quick else {}
        run, s, wall = _run_case("three_point_bending", dict(case=2, h_tip=h_tip, **extra))
        p = run.scene.params
        e = run.sim.energies()
        lig = p.get("height", 0.05) - p.get("notch_depth", 0.01)
        GF = run.sim.material.G_F
        ratio = e["fracture"] / (GF * lig * run.sim.material.thickness)
        rows.append(dict(case="fracture_energy", h_tip=h_tip, precision="f64", effects="full",
                         fracture_over_GF_ligament=ratio, err_fracture_energy=abs(ratio - 1),
                         peak_load=s.get("peak_load"), **_cost(s, wall)))
        if progress:
            print(f"bending case 2 h_tip {h_tip * 1e3:.2f} mm: fracture energy / (G_F lig) "
                  f"{ratio:.3f}, {wall:.1f} s", flush=True)
    return rows


def _pareto(points):
    """Indices of the Pareto front of (cost, error) pairs (both minimised)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


ERROR_MEASURES = (("err_peak_stress", "peak stress"), ("err_strain_at_peak", "strain at peak"),
                  ("err_angle_deg", "initiation angle [deg]"),
                  ("err_angle_mts_deg", "initiation angle vs LEFM MTS [deg]"),
                  ("energy_balance_error", "energy balance"), ("err_E", "patch test E"),
                  ("err_nu", "patch test nu"), ("err_fracture_energy", "fracture energy vs G_F"))


def _plot_accuracy(path, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measures = [(k, t) for k, t in ERROR_MEASURES
                if any(np.isfinite(r.get(k, np.nan)) and r.get(k, 0) > 0 for r in rows)]
    n = len(measures)
    cols = min(n, 4)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4 * cols, 3.4 * ((n + cols - 1) // cols)),
                             dpi=110, squeeze=False)
    for ax, (key, title) in zip(axes.ravel(), measures):
        pts = [(r["wall_s"], r[key], r) for r in rows
               if np.isfinite(r.get(key, np.nan)) and r.get(key, 0) > 0 and not r.get("reference")]
        if not pts:
            ax.set_visible(False)
            continue
        groups = [(f"rock_tension dip {d:.0f}", mk, lambda r, d=d: r.get("case") == "rock_tension"
                   and r.get("dip") == d) for d, mk in ((45.0, "o"), (90.0, "s"))]
        groups += [(case, "^", lambda r, c=case: r.get("case") == c)
                   for case in ("patch_test", "fracture_energy")]
        for label, mk, member in groups:
            sel = [(w, e) for w, e, r in pts if member(r)]
            if sel:
                ax.plot(*zip(*sel), mk, ls="none", alpha=0.7, label=label)
        front = _pareto([(w, e) for w, e, _ in pts])
        fp = sorted((pts[i][0], pts[i][1]) for i in front)
        ax.plot(*zip(*fp), "k-", lw=1, label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time [s]")
        ax.set_title(title, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle("accuracy vs cost", fontsize=10)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


#: peak-stress error allowed for each recommended setting
RECOMMEND_TOLERANCES = (("quick look", 0.15), ("paper-quality", 0.01), ("converged", 0.002))


def recommend(rows, dip=90.0):
    """The cheapest rock_tension settings whose peak-stress error is below 15 % (quick
    look), 1 % (paper-quality) and 0.2 % (converged), by wall time."""
    group = [r for r in rows if r.get("case") == "rock_tension" and r.get("dip") == dip
             and not r.get("reference")]
    out = {}
    for label, tol in RECOMMEND_TOLERANCES:
        ok = [r for r in group if r["err_peak_stress"] <= tol and r["energy_balance_error"] < 0.02]
        out[label] = min(ok, key=lambda r: r["wall_s"]) if ok else None
    return out


def _fmt(v, spec=".3g"):
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else format(v, spec)
    return str(v)


CONVERGENCE_NOTE = """\
The loading rate, the time step, f32 and the damping move the peak by about 1 % or less,
and refining only the pre-crack tips at the default far-field h moves it by a few per
cent: those knobs converge. The far-field mesh size h does not: the peak stress of
rock_tension rises as h falls, and so does the strength of the same material in plain
uniaxial tension (bulk strength table). The crack band of Eq. (7) scales eps_f with
1/h so that a *localised* crack dissipates G_F per unit length (the bending rows: 1.0-1.2
G_F x ligament, more where the finest mesh lets the crack roughen), but with G_F = 20 N/m the material's characteristic length
E G_F / f_t^2 ~ 11 mm is many cells wide, eps_f reaches 10-30 eps_b, and bonds past the
peak soften so slowly that the lattice keeps hardening in the other bond directions
before a band localises: the macroscopic strength then depends on h. Read the mesh
errors as the size of that dependence, not as a discretisation error that vanishes; in
this model h is part of the calibration (calibrate eps_b at the h you run), as with other
lattice models. The bending scene, whose characteristic length is ~0.7 mm, does converge
once h_tip <= 0.3 mm (scenes/three_point_bending.py)."""


def _table(rows, case, header, cells):
    """Markdown lines of the rows of one case: header columns + cells(row), then cost."""
    head = list(header) + ["cells", "wall [s]"]
    out = ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.get("case") == case:
            out.append("| " + " | ".join(list(cells(r)) + [str(r["cells"]), f"{r['wall_s']:.1f}"]) + " |")
    return out


def _report(rows, quick):
    lines = ["# Accuracy vs cost", "",
             f"Machine: {platform.platform()}, {_cpu_model()}, {os.cpu_count()} CPUs"
             f"{' (quick grid)' if quick else ''}. Errors of rock_tension are relative to the "
             "most accurate run of the grid (finest mesh, slowest loading, smallest step, "
             "f64; marked ref), the initiation angle also to the LEFM maximum-tangential-stress "
             "kink of the slit; the patch test is against the input E and nu, the fracture "
             "energy against G_F x ligament.", "",
             "![accuracy vs cost](accuracy_cost.png)", "",
             "| dip | h / h_tip [mm] | strain rate [1/s] | dt safety | precision | effects | "
             "peak [MPa] | err peak | err strain | err angle [deg] | angle vs MTS [deg] | "
             "balance | cells | steps | wall [s] |", "|" + "---|" * 15]
    for r in rows:
        if r.get("case") != "rock_tension":
            continue
        lines.append(
            f"| {r['dip']:.0f} | {r['h'] * 1e3:.1f} / {r['h_tip'] * 1e3:.2f} | {r['strain_rate']} "
            f"| {r['dt_safety']} | {r['precision']} | {r['effects']}{' (ref)' if r['reference'] else ''} "
            f"| {r['peak_stress'] / 1e6:.4f} | {_fmt(r['err_peak_stress'])} | "
            f"{_fmt(r['err_strain_at_peak'])} | {_fmt(r['err_angle_deg'], '.2f')} | "
            f"{_fmt(r['err_angle_mts_deg'], '.1f')} | "
            f"{_fmt(r['energy_balance_error'], '.2g')} | {r['cells']} | {r['steps']} | "
            f"{r['wall_s']:.1f} |")
    lines += _table(rows, "patch_test", ("patch test h [mm]", "E error", "nu", "nu error"),
                    lambda r: (f"{r['h'] * 1e3:.1f}", f"{r['err_E']:.4f}", f"{r['nu_eff']:.4f}",
                               f"{r['err_nu']:.4f}"))
    lines += _table(rows, "bulk_strength",
                    ("bulk strength h [mm] (uniaxial_tension, rock_tension material, no crack)",
                     "peak [MPa]", "strain at peak"),
                    lambda r: (f"{r['h'] * 1e3:.1f}", f"{r['peak_stress'] / 1e6:.3f}",
                               f"{r['strain_at_peak']:.3g}"))
    lines += _table(rows, "fracture_energy",
                    ("bending Case II h_tip [mm]", "fracture energy / (G_F x ligament)",
                     "peak load [kN]"),
                    lambda r: (f"{r['h_tip'] * 1e3:.2f}", f"{r['fracture_over_GF_ligament']:.3f}",
                               _fmt((r['peak_load'] or float('nan')) / 1e3, '.1f')))
    tols = ", ".join(f"{label} {tol:.1%}" for label, tol in RECOMMEND_TOLERANCES)
    lines += ["", "## What converges and what does not", "", CONVERGENCE_NOTE, "",
              "## Recommended settings (rock_tension, by peak-stress error)", "",
              f"The cheapest run of the grid within each peak-stress error of the reference "
              f"({tols}) and an energy balance error below 2 %.", ""]
    for dip in sorted({r["dip"] for r in rows if r.get("case") == "rock_tension"}):
        for label, r in recommend(rows, dip).items():
            if r is None:
                lines.append(f"- dip {dip:.0f}, {label}: no setting of this grid reaches it")
            else:
                lines.append(f"- dip {dip:.0f}, **{label}**: h {r['h'] * 1e3:.1f} mm, h_tip "
                             f"{r['h_tip'] * 1e3:.2f} mm, strain_rate {r['strain_rate']}, "
                             f"dt_safety {r['dt_safety']}, {r['precision']} "
                             f"(peak error {r['err_peak_stress']:.2%}, {r['wall_s']:.1f} s)")
    return "\n".join(lines) + "\n"
