"""What accuracy costs, measured on refinement sequences (``ti-swdvib bench accuracy``).

For each regularization ("cell", the default, and "paper", Eq. 7 per bond as printed):
- rock_tension at dips 45 and 90 over mesh levels h = 4, 3, 2, 1.5, 1 mm with the tip mesh
  scaled with them (h_tip ~ h / 3): peak stress, strain at the peak, dissipated fracture
  energy, and the crack path angle (a line through every cracked cell beyond each tip);
- the tip-only sequence at h = 2 mm (h_tip 0.7, 0.5, 0.35 mm);
- the bulk strength (uniaxial_tension with the rock_tension material, no crack) over
  h = 4 ... 1 mm, against the material's strength f_t;
- three_point_bending Case II over h_tip = 0.6, 0.45, 0.3, 0.15, 0.1 mm: peak load and the
  dissipated energy / (G_F x ligament) at the first drop of the load to 2 % of the peak;
- the same beams (regularization "cell", h_tip 0.6 ... 0.15 mm) run on to separation: the
  dissipated energy over G_F x ligament once the crack has crossed the ligament;
- the crack initiation angles at dips 30-90 on the h sequences' levels from h 3 mm / h_tip
  1 mm to 1 / 0.35 mm against LEFM's maximum tangential stress kink (regularization "cell");
- the 3D bulk strength (uniaxial_tension on a 20 x 40 x 20 mm prism of tetrahedra) over
  h = 6 ... 2.5 mm, against the material's 3D strength;
and, for the default regularization at the default mesh, the loading rate, time step and
precision one at a time. Each sequence gets a reference extrapolated from its three finest
levels (Richardson with the observed order, where the differences shrink monotonically;
else the finest run), and is labelled "converged" only where its two finest levels agree
within the tolerance. Writes accuracy.csv, accuracy.png (peak vs h, both regularizations)
and REPORT.md.
"""
from __future__ import annotations

import math
import os
from collections import Counter
import platform
import time
import warnings

import numpy as np

from .errors import InputError
from .geometry import ARC_SEGMENTS

#: (h, h_tip) [m] of the rock_tension refinement sequence
LEVELS = ((4e-3, 1.5e-3), (3e-3, 1e-3), (2e-3, 7e-4), (1.5e-3, 5e-4), (1e-3, 3.5e-4))
TIP_LEVELS = (7e-4, 5e-4, 3.5e-4)          # at h = 2 mm
BULK_LEVELS = (4e-3, 3e-3, 2e-3, 1.5e-3, 1e-3)
#: the 3D bulk strength: a BOX_3D prism of tetrahedra (gmsh) at these h [m]
BULK3D_LEVELS = (6e-3, 5e-3, 4e-3, 3e-3, 2.5e-3)
BULK3D_QUICK = (8e-3, 6e-3)
BOX_3D = (0.02, 0.04, 0.02)
BEND_TIPS = (6e-4, 4.5e-4, 3e-4, 1.5e-4, 1e-4)
#: h_tip [m] of the bending beams run on to separation, and how far (deflection / span): the
#: crack jumps most of the way at the peak, the load then falls to ~5 % of it (the hinge
#: over the load point) and the last ~10 mm of ligament break over ~8 x the peak deflection
SEPARATION_TIPS = (6e-4, 4.5e-4, 3e-4, 1.5e-4)
SEPARATION_QUICK = (1.5e-3, 1e-3)
SEPARATION_STRAIN = 2.5e-3
#: the bending rows stop at the first drop of the load below this fraction of the peak
BEND_DROP = 0.02
#: the quick grid's bending beams: coarser far field, faster loading
BEND_QUICK = dict(h=8e-3, strain_rate=0.6)
#: dips [deg] and (h, h_tip) [m] of the initiation-angle rows: the levels of the h
#: sequences from 3 mm down (the crack's first stretch is a few cells long at h_tip 1 mm,
#: ~7 at 0.35 mm, which resolves the slit's 0.5 mm end), so the angles have a refinement
#: sequence of their own
INIT_DIPS = (30.0, 45.0, 60.0, 75.0, 90.0)
INIT_LEVELS = ((3e-3, 1e-3), (2e-3, 7e-4), (1.5e-3, 5e-4), (1e-3, 3.5e-4))
#: an initiation angle within this of the MTS kink [deg] (the issue's target)
INIT_TOLERANCE = 10.0
QUICK_LEVELS = ((8e-3, 3e-3), (6e-3, 2e-3), (4e-3, 1.5e-3))
REGULARIZATIONS = ("cell", "paper")
#: the parts of the bench: rock_tension's refinement sequences, the bulk strength, bending,
#: the initiation angles over dips, the knobs (rate, dt, f32), the 3D bulk strength, bending
#: to separation
CASES = ("rock", "bulk", "bend", "init", "knob", "bulk3d", "separation")
#: the two finest levels of a sequence within this of each other: "converged" (the
#: lattice's cell-level onset scatters a peak by +-2-3 % from mesh to mesh without a trend,
#: so 2 % would call noise a trend; the issue's own objectivity target is 5 %)
CONVERGED = 0.05


def _run(scene, params, precision="f64", dt_safety=None, probe=False, until=None):
    """(run, summary, wall [s]) of one case; with ``probe`` the crack-tip probe records
    where cells first crack (initiation angles) and the path angles are taken at the end;
    ``until``: the stop conditions instead of the scene's (SceneRun.run)."""
    from .probes import CrackTipProbe
    from .runner import load_scene

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        run = load_scene(scene, precision=precision, quiet=True, dt_safety=dt_safety, **params)
        if probe:
            run.crack_probe = CrackTipProbe.for_run(run)
            run.crack_probe.attach(run)
        run.run(until=until, progress=False)
        wall = time.perf_counter() - t0
    return run, run.summary(), wall


def _cost(s, wall):
    return dict(energy_balance_error=s["energy_balance_error"], cells=s["cells"],
                steps=s["steps"], wall_s=wall, machine=_machine())


def _machine() -> str:
    """The CPU model and count a row's wall time was measured on."""
    from .bench import _cpu_model
    return f"{_cpu_model()}, {os.cpu_count()} CPUs"


#: what the report says of rows from an accuracy.csv written before rows kept their machine
UNRECORDED = "not recorded (an earlier run)"


def _angles(run):
    """Initiation angles (the crack's first stretch; the first N_FIRST cells) and path
    angles [deg from horizontal] at the two tips (NaN: none)."""
    pr = run.crack_probe
    init = list(pr.angles()) + [math.nan] * 2
    first = list(pr.angles("angle_first")) + [math.nan] * 2
    path = [r["angle"] for r in pr.path_angles(run.sim.damage())] + [math.nan] * 2
    return dict(init_tip1=init[0], init_tip2=init[1], init_first_tip1=first[0],
                init_first_tip2=first[1], path_tip1=path[0], path_tip2=path[1])


def _rock_row(reg, dip, h, h_tip, sequence, extra=None, precision="f64", dt_safety=None):
    params = dict(dip=dip, h=h, h_tip=h_tip, regularization=reg, **(extra or {}))
    run, s, wall = _run("rock_tension", params, precision, dt_safety, probe=True)
    return dict(case="rock_tension", sequence=sequence, regularization=reg, dip=dip, h=h,
                h_tip=h_tip, precision=precision, dt_safety=dt_safety or 0.9,
                strain_rate=run.scene.params["strain_rate"],
                peak=s["peak_stress"], strain_at_peak=s["strain_at_peak"],
                fracture=float(run.history["fracture"][-1]), **_angles(run), **_cost(s, wall))


def _rock_material():
    from .scene import scene_module
    rock = scene_module("rock_tension").PARAMS
    return {k: rock[k][0] for k in ("E", "nu", "rho", "thickness", "eps_y", "eps_b", "alpha",
                                    "G_F")}


def _bulk_row(reg, h, out=None):
    """The bulk strength: uniaxial_tension with the rock_tension material at h on its
    rectangle of triangles, or with ``out`` on a BOX_3D prism of tetrahedra (its mesh file
    in ``out``/meshes), against the material's strength f_t in that dimension."""
    from .material import uniaxial_strength

    params, dim, case = dict(h=h), 2, "bulk_strength"
    if out is not None:
        from .geometry import box

        os.makedirs(os.path.join(out, "meshes"), exist_ok=True)
        path = os.path.join(out, "meshes", f"box_h{h * 1e3:g}mm.vtu")
        box(*BOX_3D, h).write(path)
        params, dim, case = dict(mesh=path), 3, "bulk_strength_3d"
    run, s, wall = _run("uniaxial_tension", dict(strain_max=3e-3, regularization=reg,
                                                 **params, **_rock_material()))
    f_t = uniaxial_strength(run.sim.material, dim=dim)
    return dict(case=case, sequence="h", regularization=reg, h=h, peak=s["peak_stress"],
                strain_at_peak=s["strain_at_peak"], f_t=f_t, peak_over_f_t=s["peak_stress"] / f_t,
                **_cost(s, wall))


def _bend_row(reg, h_tip, quick):
    """Case II to a load of 2 % of the peak (the crack then crosses most of the ligament):
    peak load, and the fracture energy over G_F x ligament and over G_F x the crack's
    length (notch tip to the highest cracked cell)."""
    extra = BEND_QUICK if quick else {}
    run, s, wall = _run("three_point_bending", dict(case=2, h_tip=h_tip, regularization=reg,
                                                    drop=BEND_DROP, strain_max=6e-3, **extra))
    return dict(case="bending", sequence="h_tip", regularization=reg, h_tip=h_tip,
                peak=s["peak_load"], **_bend_energy(run), **_cost(s, wall))


def _separation_row(h_tip, quick):
    """Case II (regularization "cell") run past the drop of the load, to a deflection of
    SEPARATION_STRAIN x span: the fracture energy over G_F x ligament once the crack has
    crossed it, and at the first drop to 2 % of the peak (where ``_bend_row`` stops)."""
    extra = BEND_QUICK if quick else {}
    strain = _separation_strain(quick)
    run, s, wall = _run("three_point_bending", dict(case=2, h_tip=h_tip, regularization="cell",
                                                    strain_max=strain, **extra),
                        until={"strain": strain})
    H = run.history
    load, frac = np.asarray(H["load"], float), np.asarray(H["fracture"], float)
    k = int(np.argmax(load))
    low = np.nonzero((np.arange(len(load)) > k) & (load < BEND_DROP * load[k]))[0]
    at_drop = float(frac[low[0]] / _GF_ligament(run)) if len(low) else math.nan
    return dict(case="bending_separation", sequence="separation", regularization="cell",
                h_tip=h_tip, peak=s["peak_load"], **_bend_energy(run),
                fracture_at_drop_over_GF_ligament=at_drop,
                deflection_end=float(H["deflection"][-1]),
                load_end_over_peak=float(load[-1] / load[k]), **_cost(s, wall))


def _separation_strain(quick) -> float:
    """Deflection / span the separation rows run to (the quick grid's beams are coarser)."""
    return SEPARATION_STRAIN * (0.4 if quick else 1.0)


def _GF_ligament(run) -> float:
    """G_F x the ligament's area [J] of a bending run's beam (notch tip to the top)."""
    p, m = run.scene.params, run.sim.material
    return m.G_F * (p["height"] - p["notch_depth"]) * m.thickness


def _bend_energy(run):
    """The fracture energy [J] at the end of a bending run over G_F x ligament and over
    G_F x the crack's length (notch tip to the highest cell with damage >= 1/2 near
    mid-span), and that length [m]."""
    p = run.scene.params
    lig = p["height"] - p["notch_depth"]
    m = run.sim.material
    frac = float(run.history["fracture"][-1])
    cen = run.sim.points[run.sim.cells].mean(axis=1)
    cracked = (run.sim.damage() >= 0.5) & (np.abs(cen[:, 0] - p["length"] / 2) < 0.25 * lig)
    length = float(cen[cracked, 1].max() - p["notch_depth"]) if cracked.any() else math.nan
    return dict(fracture_over_GF_ligament=frac / _GF_ligament(run),
                crack_length=length,
                fracture_over_GF_crack=frac / (m.G_F * length * m.thickness))


def richardson(h, v):
    """Extrapolated value at h -> 0 and observed order from the three finest (h, v) of a
    sequence: the order p from the ratio of successive differences (any h ratios, by
    bisection on p), valid where they shrink monotonically; else (finest value, nan)."""
    order = np.argsort(h)[:3]
    if len(order) < 3:
        return float(v[order[0]]), math.nan
    (h1, h2, h3), (v1, v2, v3) = np.asarray(h)[order], np.asarray(v)[order]
    d1, d2 = v2 - v1, v3 - v2
    if d1 == 0.0:
        return float(v1), math.inf
    if d2 == 0.0 or d1 * d2 < 0 or abs(d1) >= abs(d2):
        return float(v1), math.nan

    def f(p):  # (v3 - v2) / (v2 - v1) = (h3^p - h2^p) / (h2^p - h1^p)
        return (h3 ** p - h2 ** p) / (h2 ** p - h1 ** p) - d2 / d1

    lo, hi = 1e-3, 10.0
    if f(lo) * f(hi) > 0:
        return float(v1), math.nan
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if f(lo) * f(mid) <= 0:
            hi = mid
        else:
            lo = mid
    p = 0.5 * (lo + hi)
    c = d1 / (h2 ** p - h1 ** p)
    return float(v1 - c * h1 ** p), p


def _sequences(rows):
    """Groups of rows that form one refinement sequence, keyed for the report."""
    keys = {}
    for r in rows:
        if r["sequence"] in ("h", "h_tip"):
            key = (r["case"], r["regularization"], r.get("dip"), r["sequence"])
            keys.setdefault(key, []).append(r)
    return keys


def _analyse(rows):
    """Per sequence: the reference, order, spread and "converged"; every row gets its
    error against its sequence's reference."""
    out = []
    for (case, reg, dip, seq), group in _sequences(rows).items():
        hs = np.array([r["h_tip"] if seq == "h_tip" else r["h"] for r in group])
        v = np.array([r["peak"] for r in group])
        ref, p = richardson(hs, v)
        fine = np.argsort(hs)
        last = abs(v[fine[0]] / v[fine[1]] - 1) if len(v) > 1 else math.nan
        for r in group:
            r["err_peak"] = abs(r["peak"] / ref - 1)
        out.append(dict(case=case, regularization=reg, dip=dip, sequence=seq,
                        levels=len(group), reference=ref, order=p,
                        spread=float(v.max() / v.min() - 1), last_change=last,
                        converged=bool(last <= CONVERGED)))
    return out


def _read_rows(path):
    import csv
    with open(path) as f:
        return [{k: _typed(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]


def row_kind(row) -> str:
    """Which part of the bench (CASES) an accuracy.csv row belongs to."""
    if row["case"] == "bulk_strength_3d":
        return "bulk3d"
    if row["case"] == "bulk_strength":
        return "bulk"
    if row["case"] == "bending":
        return "bend"
    if row["case"] == "bending_separation":
        return "separation"
    seq = str(row["sequence"])
    return "init" if seq == "dip" else "knob" if seq.startswith("knob") else "rock"


def accuracy(out: str, quick: bool = False, progress: bool = True,
             regularizations=REGULARIZATIONS, keep: str | None = None,
             cases=CASES) -> list[dict]:
    """Run the refinement sequences and the knobs; writes accuracy.csv, accuracy.png and
    REPORT.md into ``out``. Returns the rows. ``regularizations`` and ``cases`` (of CASES):
    the ones to run; ``keep``: an earlier accuracy.csv whose other rows are reported with
    the new ones (a scene or a law changed, the other figures still stand)."""
    regs = tuple(regularizations)
    bad = [r for r in regs if r not in REGULARIZATIONS] or ([] if regs else ["none"])
    if bad:
        raise InputError("regularization", f"must be among {', '.join(REGULARIZATIONS)} "
                         f"(got {', '.join(map(str, bad))})")
    cases = tuple(cases)
    bad = [c for c in cases if c not in CASES] or ([] if cases else ["none"])
    if bad:
        raise InputError("cases", f"must be among {', '.join(CASES)} "
                         f"(got {', '.join(map(str, bad))})")
    kept = []
    if keep is not None:
        if not os.path.isfile(keep):
            raise InputError("keep", f"no such accuracy.csv: {keep}")
        kept = [r for r in _read_rows(keep)
                if r.get("regularization") not in regs or row_kind(r) not in cases]
    os.makedirs(out, exist_ok=True)
    levels = QUICK_LEVELS if quick else LEVELS
    dips = (90.0,) if quick else (45.0, 90.0)
    plan = []
    for reg in regs:
        for dip in dips:
            plan += [("rock", reg, dip, h, t, "h") for h, t in levels]
        if not quick:
            plan += [("rock", reg, 90.0, 2e-3, t, "h_tip") for t in TIP_LEVELS]
        plan += [("bulk", reg, h) for h in ((8e-3, 6e-3, 4e-3) if quick else BULK_LEVELS)]
        plan += [("bend", reg, t) for t in ((1.5e-3, 1e-3) if quick else BEND_TIPS)]
        plan += [("bulk3d", reg, h) for h in (BULK3D_QUICK if quick else BULK3D_LEVELS)]
    if "cell" in regs:
        plan += [("separation", t) for t in (SEPARATION_QUICK if quick else SEPARATION_TIPS)]
    if not quick and "cell" in regs:
        plan += [("rock", "cell", dip, h, t, "dip") for h, t in INIT_LEVELS for dip in INIT_DIPS]
        d = levels[2]
        plan += [("knob", "cell", 90.0, d, dict(strain_rate=r), "f64", None, f"rate {r}")
                 for r in (0.4, 0.05)]
        plan += [("knob", "cell", 90.0, d, {}, "f64", 0.5, "dt 0.5"),
                 ("knob", "cell", 90.0, d, {}, "f32", None, "f32")]
    # the initiation angles are rock_tension runs of their own sequence "dip"
    plan = [item for item in plan
            if ("init" if item[0] == "rock" and item[-1] == "dip" else item[0]) in cases]
    # each row is saved as it is measured; a run stopped part way (Ctrl-C, a crash, a lost
    # machine) and started again with the same plan and out keeps the rows it had
    partial = os.path.join(out, PARTIAL)
    done = _partial_rows(partial, plan, quick)
    rows = []
    for i, item in enumerate(plan):
        kind = item[0]
        if i < len(done):
            rows.append(done[i])
            if progress:
                print(f"[{i + 1}/{len(plan)}] kept from {PARTIAL}: {done[i]['case']} "
                      f"{done[i]['regularization']}", flush=True)
            continue
        if kind == "rock":
            _, reg, dip, h, t, seq = item
            r = _rock_row(reg, dip, h, t, seq)
        elif kind == "bulk":
            r = _bulk_row(item[1], item[2])
        elif kind == "bend":
            r = _bend_row(item[1], item[2], quick)
        elif kind == "bulk3d":
            r = _bulk_row(item[1], item[2], out)
        elif kind == "separation":
            r = _separation_row(item[1], quick)
        else:
            _, reg, dip, (h, t), extra, prec, dt, label = item
            r = _rock_row(reg, dip, h, t, "knob: " + label, extra, prec, dt)
        rows.append(r)
        _save_partial(partial, plan, quick, rows)
        if progress:
            print(f"[{i + 1}/{len(plan)}] {r['case']} {r['regularization']} {r['sequence']} "
                  f"h {r.get('h', float('nan')) * 1e3:.2f} h_tip "
                  f"{r.get('h_tip', float('nan')) * 1e3:.2f} mm: peak {r['peak']:.5g}, "
                  f"{r['wall_s']:.1f} s", flush=True)
    result = write_reports(out, kept + rows, levels, quick)
    if os.path.exists(partial):  # none when the plan was empty
        os.remove(partial)
    return result


#: the rows of an unfinished bench run in its output folder, with the plan they belong to
PARTIAL = "accuracy.partial.json"


def _save_partial(path, plan, quick, rows):
    """The rows measured so far (atomically, so a kill leaves the last whole file)."""
    import json

    from .atomic import write_text_atomic
    write_text_atomic(path, json.dumps({"plan": [repr(p) for p in plan], "quick": quick,
                                        "rows": rows}, default=float))


def _partial_rows(path, plan, quick) -> list[dict]:
    """The rows of an interrupted run whose plan entries are this plan's (its first rows,
    in order, as far as the two plans agree: a plan changed at its end keeps the rows
    before the change); none if there is no such file or it was for another grid."""
    import json

    if not os.path.isfile(path):
        return []
    try:
        with open(path) as f:
            saved = json.load(f)
    except (OSError, ValueError):
        return []
    names = [repr(p) for p in plan]
    rows, before = saved.get("rows", []), saved.get("plan") or []
    if saved.get("quick") != quick or not isinstance(rows, list):
        return []
    k = 0
    while k < min(len(rows), len(names), len(before)) and before[k] == names[k]:
        k += 1
    return rows[:k]


def _typed(v):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {"True": True, "False": False, "": None}.get(v, v)


def rewrite(out: str) -> list[dict]:
    """Rewrite sequences.csv, accuracy.png and REPORT.md from ``out``/accuracy.csv (a
    finished run), e.g. after changing the convergence tolerance."""
    rows = _read_rows(os.path.join(out, "accuracy.csv"))
    hs = sorted({r["h"] for r in rows if r["case"] == "rock_tension" and r["sequence"] == "h"},
                reverse=True)
    quick = min(hs) > 2e-3
    levels = QUICK_LEVELS if quick else LEVELS
    return write_reports(out, rows, levels, quick)


def write_reports(out, rows, levels, quick):
    """Sequences, errors, the CSVs, the plot and REPORT.md of measured rows."""
    from .bench import _write_csv
    from .output import write_text_atomic

    seqs = _analyse(rows)
    default = [r for r in rows if r["case"] == "rock_tension" and r["sequence"] == "h"
               and r["regularization"] == "cell" and r["dip"] == 90.0
               and r["h"] == levels[min(2, len(levels) - 1)][0]]
    for r in rows:
        if r["sequence"].startswith("knob") and default:
            r["err_vs_default"] = abs(r["peak"] / default[0]["peak"] - 1)
    _write_csv(os.path.join(out, "accuracy.csv"), rows)
    _write_csv(os.path.join(out, "sequences.csv"), seqs)
    _plot(os.path.join(out, "accuracy.png"), rows, seqs)
    write_text_atomic(os.path.join(out, "REPORT.md"), _report(rows, seqs, quick))
    return rows


def _plot(path, rows, seqs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_figure

    panels = [("rock_tension", 90.0, "h", "rock_tension dip 90: peak stress [MPa]", 1e-6),
              ("rock_tension", 45.0, "h", "rock_tension dip 45: peak stress [MPa]", 1e-6),
              ("bulk_strength", None, "h", "bulk strength, no crack [MPa]", 1e-6),
              ("bending", None, "h_tip", "three-point bending Case II: peak load [kN]", 1e-3),
              ("bulk_strength_3d", None, "h", "3D bulk strength (tetrahedra) [MPa]", 1e-6)]
    fig, axes = plt.subplots(1, 5, figsize=(20, 3.8), dpi=110)
    for ax, (case, dip, seq, title, unit) in zip(axes, panels):
        for reg, mk in (("cell", "o-"), ("paper", "s--")):
            sel = sorted((r[seq], r["peak"], r["wall_s"]) for r in rows if r["case"] == case
                         and r["regularization"] == reg and r["sequence"] == seq
                         and (dip is None or r.get("dip") == dip))
            if not sel:
                continue
            x = [s[0] * 1e3 for s in sel]
            ax.plot(x, [s[1] * unit for s in sel], mk, label=f"regularization {reg}")
            for xi, s in zip(x, sel):
                ax.annotate(f"{s[2]:.0f}s", (xi, s[1] * unit), fontsize=6,
                            textcoords="offset points", xytext=(3, 3))
        if case.startswith("bulk_strength"):
            f_t = [r["f_t"] for r in rows if r["case"] == case and r["regularization"] == "cell"]
            if f_t:
                ax.axhline(f_t[0] * unit, color="k", lw=0.8, ls=":", label="f_t (cell)")
        ax.set_xlabel(("h_tip" if seq == "h_tip" else "h") + " [mm]")
        ax.set_title(title, fontsize=9)
        ax.invert_xaxis()
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("refinement sequences (labels: wall time)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def _f(v, spec=".3g"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def _machines(rows) -> str:
    """Where the rows' wall times come from, when not all from this machine (rows kept
    from an earlier accuracy.csv with ``keep``)."""
    counts = Counter(r.get("machine") or UNRECORDED for r in rows)
    if set(counts) <= {_machine()}:
        return ""
    return "; the wall times are per row from: " + ", ".join(
        f"{m} ({n} rows)" for m, n in counts.items())


def off_mts(r, keys=("init_tip1", "init_tip2")) -> list:
    """A dip row's two initiation angles' distances [deg] from the MTS kink (NaN: none)."""
    from .probes import _orientation, mts_angle
    mts = mts_angle(r["dip"])["horizontal"]
    return [abs(_orientation(r[k] - mts)) if math.isfinite(r.get(k, math.nan)) else math.nan
            for k in keys]


def _init_report(init) -> list:
    """The report's section on the initiation angles: a row per dip and level, the tips
    within INIT_TOLERANCE of MTS per level, and how far the two finest levels agree."""
    from .probes import N_FIRST, REACH, _orientation, mts_angle
    lv = sorted({(r["h"], r["h_tip"]) for r in init}, reverse=True)
    L = ["", "## Crack initiation angles against LEFM (regularization cell)", "",
         "Initiation angle: the total-least-squares line through the cells that cracked "
         "within r = max(3 mm, 4 h_tip) of each tip, ahead of it, until the first one "
         f"{REACH:g} r from the tip did (the crack's first stretch; ti_swdvib.probes). First "
         f"cells: the line through the first {N_FIRST} cells to crack there, the measure of "
         "the stops before 13 (at a square slit end on a fine tip mesh it fits the pair of "
         "corner cells that crack first). MTS: the maximum tangential stress kink of a sharp "
         "crack, as an orientation from the horizontal.", "",
         "| dip [deg] | MTS [deg] | h / h_tip [mm] | initiation, tips [deg] | off MTS [deg] | "
         "first cells, tips [deg] | off MTS [deg] | path angle, tips [deg] | peak [MPa] | "
         "wall [s] |", "|" + "---|" * 10]
    for r in sorted(init, key=lambda r: (r["dip"], -r["h"], -r["h_tip"])):
        mts = mts_angle(r["dip"])["horizontal"]
        o, of = off_mts(r), off_mts(r, ("init_first_tip1", "init_first_tip2"))
        L.append(f"| {r['dip']:.0f} | {mts:.1f} | {r['h'] * 1e3:.1f} / {r['h_tip'] * 1e3:.2f} | "
                 f"{_f(r['init_tip1'], '.1f')} / {_f(r['init_tip2'], '.1f')} | "
                 f"{_f(o[0], '.1f')} / {_f(o[1], '.1f')} | "
                 f"{_f(r.get('init_first_tip1'), '.1f')} / {_f(r.get('init_first_tip2'), '.1f')} | "
                 f"{_f(of[0], '.1f')} / {_f(of[1], '.1f')} | "
                 f"{_f(r['path_tip1'], '.1f')} / {_f(r['path_tip2'], '.1f')} | "
                 f"{r['peak'] / 1e6:.4f} | {r['wall_s']:.1f} |")
    L += ["", f"Tips within {INIT_TOLERANCE:g} deg of MTS, per level (initiation; first cells):", ""]
    for h, t in lv:
        at = [r for r in init if (r["h"], r["h_tip"]) == (h, t)]
        n = sum(v <= INIT_TOLERANCE for r in at for v in off_mts(r))
        nf = sum(v <= INIT_TOLERANCE for r in at
                 for v in off_mts(r, ("init_first_tip1", "init_first_tip2")))
        L.append(f"- h {h * 1e3:g} / h_tip {t * 1e3:g} mm: {n} of {2 * len(at)}; {nf} of {2 * len(at)}")
    if len(lv) >= 2:
        fine = {r["dip"]: r for r in init if (r["h"], r["h_tip"]) == lv[-1]}
        prev = {r["dip"]: r for r in init if (r["h"], r["h_tip"]) == lv[-2]}
        d = [abs(_orientation(fine[k][c] - prev[k][c])) for k in sorted(set(fine) & set(prev))
             for c in ("init_tip1", "init_tip2")
             if math.isfinite(fine[k][c]) and math.isfinite(prev[k][c])]
        if d:
            L.append(f"- the two finest levels' initiation angles differ by {np.median(d):.1f} deg "
                     f"(median of the tips), {max(d):.1f} at most")
    return L


def _report(rows, seqs, quick):
    L = ["# What accuracy costs: refinement sequences", "",
         f"Machine: {platform.platform()}, {_machine()}"
         f"{' (quick grid)' if quick else ''}{_machines(rows)}. f64 unless stated. Each sequence's reference is "
         "Richardson-extrapolated from its three finest levels (observed order p) where the "
         "differences shrink monotonically, else its finest run; a sequence is **converged** "
         f"where its two finest levels agree within {CONVERGED:.0%}.", "",
         "![peak vs h](accuracy.png)", "", "## Sequences", "",
         "| case | regularization | dip | sequence | levels | spread (max/min - 1) | "
         "change at the finest step | reference | order p | converged |",
         "|" + "---|" * 10]
    for s in seqs:
        L.append(f"| {s['case']} | {s['regularization']} | {_f(s['dip'], '.0f')} | "
                 f"{s['sequence']} | {s['levels']} | {s['spread']:.1%} | "
                 f"{s['last_change']:.1%} | {s['reference']:.5g} | {_f(s['order'], '.2f')} | "
                 f"{'yes' if s['converged'] else 'no'} |")
    L += ["", "## rock_tension", "",
          "| regularization | dip | sequence | h / h_tip [mm] | peak [MPa] | err vs ref | "
          "strain at peak | fracture [J] | init angle tips [deg] | path angle tips [deg] | "
          "balance | cells | wall [s] |", "|" + "---|" * 13]
    for r in rows:
        if r["case"] != "rock_tension" or r["sequence"] == "dip":
            continue
        L.append(f"| {r['regularization']} | {r['dip']:.0f} | {r['sequence']} | "
                 f"{r['h'] * 1e3:.1f} / {r['h_tip'] * 1e3:.2f} | {r['peak'] / 1e6:.4f} | "
                 f"{_f(r.get('err_peak', r.get('err_vs_default')), '.2%')} | "
                 f"{r['strain_at_peak']:.4g} | {r['fracture']:.3f} | "
                 f"{_f(r['init_tip1'], '.1f')} / {_f(r['init_tip2'], '.1f')} | "
                 f"{_f(r['path_tip1'], '.1f')} / {_f(r['path_tip2'], '.1f')} | "
                 f"{r['energy_balance_error']:.1e} | {r['cells']} | {r['wall_s']:.1f} |")
    init = [r for r in rows if r["case"] == "rock_tension" and r["sequence"] == "dip"]
    if init:
        L += _init_report(init)
    L += ["", "(knob rows: error against the default mesh's run of the h sequence.)", "",
          "## Bulk strength (uniaxial_tension, rock_tension material, no crack)", "",
          "| regularization | h [mm] | peak [MPa] | peak / f_t | strain at peak | cells | "
          "wall [s] |", "|" + "---|" * 7]
    for r in rows:
        if r["case"] == "bulk_strength":
            L.append(f"| {r['regularization']} | {r['h'] * 1e3:.1f} | {r['peak'] / 1e6:.3f} | "
                     f"{r['peak_over_f_t']:.3f} | {r['strain_at_peak']:.4g} | {r['cells']} | "
                     f"{r['wall_s']:.1f} |")
    bulk3d = [r for r in rows if r["case"] == "bulk_strength_3d"]
    if bulk3d:
        L += ["", f"## 3D bulk strength (uniaxial_tension on a {' x '.join(f'{v * 1e3:g}' for v in BOX_3D)} "
              "mm prism of gmsh tetrahedra, rock_tension material, no crack)", "",
              "f_t: the 3D homogeneous strength of the material (the onset of a cell's "
              "softening under uniaxial stress).", "",
              "| regularization | h [mm] | peak [MPa] | peak / f_t | strain at peak | cells | "
              "wall [s] |", "|" + "---|" * 7]
        for r in bulk3d:
            L.append(f"| {r['regularization']} | {r['h'] * 1e3:.1f} | {r['peak'] / 1e6:.3f} | "
                     f"{r['peak_over_f_t']:.3f} | {r['strain_at_peak']:.4g} | {r['cells']} | "
                     f"{r['wall_s']:.1f} |")
    L += ["", "## Three-point bending, Case II", "",
          f"Run to {BEND_DROP * 100:g} % of the peak load; the crack length is from the notch tip to the highest "
          "cracked cell (damage >= 0.5). The notch's half circle has at least "
          f"{ARC_SEGMENTS} segments at every level (the scene's notch_segments), so the "
          "levels differ in the cells of the process zone, not in the notch's shape.", "",
          "| regularization | h_tip [mm] | peak load [kN] | fracture / (G_F x ligament) | "
          "crack length [mm] | fracture / (G_F x crack length) | cells | wall [s] |",
          "|" + "---|" * 8]
    for r in rows:
        if r["case"] == "bending":
            L.append(f"| {r['regularization']} | {r['h_tip'] * 1e3:.2f} | "
                     f"{_f((r['peak'] or math.nan) / 1e3, '.1f')} | "
                     f"{r['fracture_over_GF_ligament']:.3f} | {r['crack_length'] * 1e3:.1f} | "
                     f"{r['fracture_over_GF_crack']:.3f} | {r['cells']} | {r['wall_s']:.1f} |")
    sep = [r for r in rows if r["case"] == "bending_separation"]
    if sep:
        L += ["", "## Three-point bending, Case II, to separation (regularization cell)", "",
              "The same beams run on past the drop of the load (the crack jumps most of the "
              "way across the ligament at the peak, dynamically, and the load falls below "
              f"{BEND_DROP * 100:g} % "
              "of the peak for a moment) to a deflection of "
              f"{_separation_strain(quick):g} x span: the dissipated fracture "
              "energy once the crack has crossed the ligament, against G_F x ligament.", "",
              "| h_tip [mm] | peak load [kN] | fracture / (G_F x ligament) | at the first "
              f"{BEND_DROP * 100:g} % "
              "drop | crack length [mm] | fracture / (G_F x crack length) | load at the end / "
              "peak | deflection at the end [mm] | cells | wall [s] |", "|" + "---|" * 10]
        for r in sorted(sep, key=lambda r: -r["h_tip"]):
            L.append(f"| {r['h_tip'] * 1e3:.2f} | {_f((r['peak'] or math.nan) / 1e3, '.1f')} | "
                     f"{r['fracture_over_GF_ligament']:.3f} | "
                     f"{_f(r['fracture_at_drop_over_GF_ligament'], '.3f')} | "
                     f"{r['crack_length'] * 1e3:.1f} | {r['fracture_over_GF_crack']:.3f} | "
                     f"{r['load_end_over_peak']:.3f} | {r['deflection_end'] * 1e3:.3f} | "
                     f"{r['cells']} | {r['wall_s']:.1f} |")
    return "\n".join(L) + "\n"
