"""Benchmarks: speed of the time-stepping loop (``ti-swdvib bench speed``).

The loop alone is timed (compile time reported apart) in cell-steps per second, for effect
sets x precision x mesh size, against the numpy reference stepping the same mesh in the
same process, and against the machine's streaming bandwidth measured by a Taichi triad;
with ``peer="lammps"`` also against LAMMPS stepping the equivalent elastic lattice
(ti_swdvib/peer.py). Writes speed.csv and speed.png; benchmarks are commands, not timed
tests.
"""

import csv
import json
import math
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


#: timed windows per engine in the peer comparison (the best counts)
PEER_REPEAT = 3


def bytes_per_cell_step(effects, real_bytes: int, nodes_per_cell: float = 0.5,
                        bond_softening: bool = False, corner_limit: bool = False,
                        onset_correction: bool = False, lanes: bool = False) -> int:
    """Bytes moved per cell-step by the three passes (the bandwidth bound's numerator).

    Cell pass: node ids 12, X and u of 3 nodes 12 r, l0 and k 6 r, cell slot forces 6 r
    written, alive 4; with fracture 4 more, and eps_f 3 r where each bond softens on its
    own (``bond_softening``: regularization "paper"), eps_p 3 r read + written
    (plasticity or fracture), lambda 3 r (angles: one stiffness per corner, the isotropic
    fit) and theta0 3 r (fracture, where corners fail on their own past eps_theta:
    ``corner_limit``), and the onset correction A^-1 T^-1 9 x 4 (``onset_correction``:
    triangles that soften as a whole with onset "corrected", Model.onset, f32 at any
    precision); in blocks of cells (``lanes``, runtime.cell_lanes) each cell's slack 1 r
    written besides its forces (ForcePass._elastic_block). Gather (per cell, 3 corner
    slots): entries 12 + slot forces 6 r, plus per node offsets 4 and force 2 r written.
    Kick-drift (per node): u, v, f read, u, v written (10 r), mass 1 r, boundary kind 8.
    The ~0.5 nodes per cell of a large triangle mesh convert node traffic to per cell.
    """
    r = real_bytes
    names = set(effects)
    cell = 12 + 12 * r + 6 * r + 6 * r + 4 + (r if lanes else 0)
    if "fracture" in names:
        cell += 4 + (3 * r if bond_softening else 0) + (9 * 4 if onset_correction else 0)
    if names & {"plasticity", "fracture"}:
        cell += 6 * r
    if "angles" in names:
        cell += 3 * r + (3 * r if corner_limit and "fracture" in names else 0)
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


#: above this many cells the bench meshes a jittered grid in numpy instead of gmsh (a few
#: seconds instead of minutes for the GPU sizes)
GRID_ABOVE = 2_000_000
#: meshes above this many cells time their step with an identity onset correction
#: (_simulation): its solve is what their set-up would spend most of its time on
ONSET_SOLVE_CELLS = 200_000


def _specimen(cells_target: int):
    """The 50 x 100 mm rectangle of about ``cells_target`` triangles: meshed by gmsh, or
    above GRID_ABOVE cells (or where gmsh is not installed, as on the GPU machine of
    .ci/gpu) a jittered grid."""
    import importlib.util

    W, H = 0.05, 0.1
    if cells_target > GRID_ABOVE or importlib.util.find_spec("gmsh") is None:
        return _grid_specimen(W, H, cells_target).renumber("hilbert")
    from .geometry import rectangle

    h = float(np.sqrt(W * H / (0.433 * cells_target) * 1.08))
    return rectangle(W, H, h).renumber("hilbert")


def _grid_specimen(W, H, cells_target, jitter=0.2, seed=0):
    """A W x H rectangle of about ``cells_target`` triangles: a structured grid with
    alternating diagonals, interior nodes moved by up to ``jitter`` of the spacing."""
    from .mesh import Mesh

    nx = max(2, int(round(np.sqrt(cells_target * W / (2.0 * H)))))
    ny = max(2, int(round(cells_target / (2.0 * nx))))
    xs, ys = np.meshgrid(np.linspace(0, W, nx + 1), np.linspace(0, H, ny + 1))
    p = np.c_[xs.ravel(), ys.ravel()]
    inner = (p[:, 0] > 0) & (p[:, 0] < W) & (p[:, 1] > 0) & (p[:, 1] < H)
    rng = np.random.default_rng(seed)
    p[inner] += jitter * rng.uniform(-1, 1, (int(inner.sum()), 2)) * np.array([W / nx, H / ny])
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    a = (j * (nx + 1) + i).ravel()
    b, d = a + 1, a + nx + 1
    e = d + 1
    even = ((i + j) % 2 == 0).ravel()
    first = np.where(even[:, None], np.c_[a, b, e], np.c_[a, b, d])
    second = np.where(even[:, None], np.c_[a, e, d], np.c_[b, e, d])
    return Mesh(p, np.concatenate([first, second]))


def material():
    from .material import Material

    return Material(E=5.17e9, nu=0.2, rho=2700, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2, G_F=20.0)


def _loaded(sim):
    """Tension along the last axis (y in 2D, z in 3D) at 0.05 m/s."""
    from .loading import Velocity, edge_nodes

    X = sim.points
    axes = "xyz"[:X.shape[1]]
    sim.fix(edge_nodes(X, "bottom"), axes[-1])
    sim.fix(np.argmin(X.sum(1)), axes[:-1])
    sim.prescribe(edge_nodes(X, "top"), Velocity(0.05), components=axes[-1])
    return sim


def _tet_specimen(cells_target: int, jitter=0.15, seed=0):
    """A 50 x 50 x 100 mm prism of about ``cells_target`` tetrahedra: cubes of a structured
    grid split into 6 tetrahedra each (around their main diagonal), interior nodes moved
    by up to ``jitter`` of the spacing; Hilbert-ordered."""
    from .mesh import Mesh

    W, D, H = 0.05, 0.05, 0.1
    n = max(2, int(round((cells_target / 12.0) ** (1.0 / 3.0))))
    nx, ny, nz = n, n, 2 * n
    g = np.stack(np.meshgrid(np.linspace(0, W, nx + 1), np.linspace(0, D, ny + 1),
                             np.linspace(0, H, nz + 1), indexing="ij"), -1).reshape(-1, 3)
    inner = np.all((g > 0) & (g < [W, D, H]), axis=1)
    rng = np.random.default_rng(seed)
    g[inner] += jitter * rng.uniform(-1, 1, (int(inner.sum()), 3)) * np.array([W / nx, D / ny,
                                                                               H / nz])

    def node(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz),
                                               indexing="ij"))
    c = [node(i + (q & 1), j + ((q >> 1) & 1), k + ((q >> 2) & 1)) for q in range(8)]
    # the 6 tetrahedra of a cube around its diagonal 0-7 (Kuhn), each positively oriented
    # or turned over by Mesh
    paths = ((1, 3), (3, 2), (2, 6), (6, 4), (4, 5), (5, 1))
    tets = np.concatenate([np.stack([c[0], c[a], c[b], c[7]], 1) for a, b in paths])
    return Mesh(g, tets).renumber("hilbert")


def time_steps(sim, min_time: float = 1.0, first: int = 10, repeat: int = 1):
    """(compile+first steps [s], cell-steps/s) of the stepping loop of ``sim``: the best of
    ``repeat`` windows of the first step count that takes ``min_time`` s or more."""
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
            for _ in range(repeat - 1):
                t = time.perf_counter()
                sim.step(n, check_every=0)
                ti.sync()
                dt = min(dt, time.perf_counter() - t)
            return compile_s, sim.n_cells * n / dt
        n = int(n * max(2.0, 1.2 * min_time / max(dt, 1e-6)))


def time_reference(mesh, material, effects, min_time: float = 1.0) -> float:
    """cell-steps/s of the numpy reference stepping the same mesh."""
    from . import reference as ref
    from .effects import Effects
    from .material import calibrate

    eff = Effects.of(effects)
    cal = calibrate(material, np.asarray(mesh.points), np.asarray(mesh.cells), eff.plasticity,
                    eff.fracture, angles=eff.angles)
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


#: mesh sizes [cells] the speed bench takes: below, a run is all launch overhead; above,
#: its meshing alone takes minutes
MIN_CELLS, MAX_CELLS = 100, 20_000_000


def speed(out: str, quick: bool = False, arch: str = "cpu", sizes=None, precisions=("f64", "f32"),
          progress: bool = True, peer: str | None = None) -> list[dict]:
    """Run the speed benchmark; writes speed.csv, speed.json and speed.png into ``out``.

    ``peer="lammps"``: also the equivalent elastic lattice of the size nearest 100k cells
    (10k with ``quick``) stepped by LAMMPS on 1 and 2 MPI ranks, next to ti_swdvib on the
    same lattice, after a check that both compute the same forces (ti_swdvib/peer.py);
    without an ``lmp`` on PATH a one-line note and no peer rows."""
    from . import runtime

    from .errors import InputError

    if peer not in (None, "lammps"):
        raise InputError("peer", f"must be lammps or none (got {peer!r})")
    # a GPU is launch-bound below ~1M cells (100k fit in an H100's L2): larger sizes there
    default = (100_000, 1_000_000, 4_000_000) if arch != "cpu" else (10_000, 100_000, 1_000_000)
    sizes = sizes or ((10_000,) if quick else default)
    for s in sizes:
        if not (isinstance(s, (int, np.integer)) and MIN_CELLS <= s <= MAX_CELLS):
            raise InputError("cells", f"must be whole numbers in [{MIN_CELLS}, {MAX_CELLS:.0e}] "
                             f"(got {s})")
    os.makedirs(out, exist_ok=True)
    min_time = 0.3 if quick else 1.5
    rows = []
    meshes = {s: _specimen(s) for s in sizes}
    mat = material()
    bw = {}
    peer_meta = {}
    for prec in precisions:
        runtime.ensure(arch, prec)
        bw[prec] = triad_bandwidth(4_000_000 if quick else 20_000_000)
        for size, mesh in meshes.items():
            for name, eff in EFFECT_SETS.items():
                row = _our_row(mesh, mat, name, prec, arch, min_time, bw[prec])
                if prec == "f64" and (size <= 100_000 or not quick):
                    ref = time_reference(mesh, mat, EFFECT_SETS[name], min_time)
                    row.update(numpy_cell_steps_per_s=ref,
                               speedup_vs_numpy=row["cell_steps_per_s"] / ref)
                rows.append(row)
                if progress:
                    print(f"{prec} {row['cells']:>8} cells {name:<12} "
                          f"{row['cell_steps_per_s']:10.3e} cell-steps/s"
                          f"  numpy x{row['speedup_vs_numpy']:.1f}"
                          f"  {100 * row['fraction_of_bandwidth_bound']:.0f}% of bandwidth bound",
                          flush=True)
    # tetrahedra (3D): the full effect set at about 100k cells (10k quick)
    tets = _tet_specimen(10_000 if quick else 100_000)
    for prec in precisions:
        runtime.ensure(arch, prec)
        row = _our_row(tets, mat, "full", prec, arch, min_time, bw[prec], mesh_name="tetrahedra")
        row.update(bytes_per_cell_step=float("nan"), fraction_of_bandwidth_bound=float("nan"))
        rows.append(row)
        if progress:
            print(f"{prec} {row['cells']:>8} tetrahedra full   {row['cell_steps_per_s']:10.3e} "
                  f"tet-steps/s", flush=True)
    if peer and "f64" in precisions:
        size = min(sizes, key=lambda s: abs(np.log(s / (10_000 if quick else 100_000))))
        runtime.ensure(arch, "f64")
        rows += peer_rows(meshes[size].n_cells, mat, arch, 0.3 if quick else 1.0, bw["f64"],
                           out, peer_meta, progress)
    elif peer:
        print("peer lammps: needs the f64 precision; peer rows skipped", flush=True)
    _write_csv(os.path.join(out, "speed.csv"), rows)
    import taichi as ti
    meta = dict(machine=platform.platform(), processor=_cpu_model(), cpus=os.cpu_count(),
                cpu_threads=ti.lang.impl.current_cfg().cpu_max_num_threads,
                arch=arch, bandwidth_GBps={k: v / 1e9 for k, v in bw.items()})
    if peer_meta:
        meta["peer"] = peer_meta
    _atomic_text(os.path.join(out, "speed.json"), json.dumps(dict(meta=meta, rows=rows), indent=2))
    _plot_speed(os.path.join(out, "speed.png"), rows)
    return rows


def _simulation(mesh, mat, effects, prec, arch):
    """A Simulation of ``mesh`` for timing; above ONSET_SOLVE_CELLS cells its onset
    correction is the identity (concentration.identity_for_timing: the same bytes and
    arithmetic a step, without the set-up's solve)."""
    import contextlib
    import warnings

    from .concentration import identity_for_timing
    from .simulation import Simulation

    solve = len(mesh.cells) <= ONSET_SOLVE_CELLS
    with warnings.catch_warnings(), (contextlib.nullcontext() if solve else identity_for_timing()):
        warnings.simplefilter("ignore")
        return Simulation(mesh, mat, effects=effects, precision=prec, arch=arch)


def _our_row(mesh, mat, name, prec, arch, min_time, bandwidth, mesh_name="rectangle",
             repeat=1) -> dict:
    """The row of ti_swdvib stepping ``mesh`` loaded in tension with effect set ``name``
    (the best of ``repeat`` timed windows)."""
    eff = EFFECT_SETS[name]
    sim = _loaded(_simulation(mesh, mat, eff, prec, arch))
    compile_s, rate = time_steps(sim, min_time, repeat=repeat)
    nbytes = bytes_per_cell_step(eff, 4 if prec == "f32" else 8,
                                 bond_softening=sim.effects.fracture and not sim.cell_softening,
                                 corner_limit=math.isfinite(mat.eps_theta or math.inf),
                                 onset_correction=sim.onset_correction,
                                 lanes=bool(sim._lease.slot.lanes))
    return dict(engine="ti_swdvib", mesh=mesh_name, arch=arch, precision=prec,
                cells=sim.n_cells, effects=name, compile_s=round(compile_s, 3),
                cell_steps_per_s=rate, numpy_cell_steps_per_s=float("nan"),
                speedup_vs_numpy=float("nan"), bytes_per_cell_step=nbytes,
                bandwidth_GBps=bandwidth / 1e9,
                fraction_of_bandwidth_bound=rate / (bandwidth / nbytes))


def peer_rows(cells, mat, arch, window, bandwidth, out, meta, progress):
    """Rows of LAMMPS (1 and 2 MPI ranks) and of ti_swdvib (+angles, full, f64) stepping the
    equivalent regular lattice of about ``cells`` cells, after the force check; [] with a
    one-line note when LAMMPS is missing or the check fails. Either engine's rate is the
    best of PEER_REPEAT timed windows of ``window`` s or more (a shared machine's other
    work slows some windows)."""
    from . import peer

    lmp = peer.executable()
    if lmp is None:
        print("peer lammps: no lmp executable on PATH; peer rows skipped", flush=True)
        return []
    mesh = peer.regular_lattice(cells)
    sim = _simulation(mesh, mat, EFFECT_SETS["+angles"], "f64", arch)
    lat = peer.Lattice.of(sim.points, sim.cells, sim.cal)
    u = peer.random_displacements(sim.n_nodes, lat.spacing)
    sim.set_displacements(u)
    f_ours = sim.internal_forces()
    timed = {}
    try:
        with peer.workdir() as wd:
            diff = peer.check(lmp, lat, u, f_ours, wd, sim.dt)["force_difference"]
            if not diff <= peer.FORCE_TOLERANCE:
                print(f"peer lammps: forces differ by {diff:.2e} of the largest (over "
                      f"{peer.FORCE_TOLERANCE:.0e}) on the lattice; peer rows skipped", flush=True)
                return []
            if progress:
                print(f"peer lammps: {sim.n_cells} cells, forces agree to {diff:.1e}", flush=True)
            estimate = None
            for ranks in (1, 2):
                r = peer.rate(lmp, lat, wd, sim.dt, ranks, window, estimate, PEER_REPEAT)
                estimate = 2.0 * r["steps_per_s"]
                timed[ranks] = r
                for name in ("in.lattice", f"log-{ranks}.lammps"):
                    with open(os.path.join(wd, name)) as f:
                        _atomic_text(os.path.join(out, f"lammps-{name}"), f.read())
    except peer.PeerError as exc:
        print(f"peer lammps: {exc}; peer rows skipped", flush=True)
        return []
    meta.update(engine="lammps", version=timed[1].get("version", ""), cells=sim.n_cells,
                atoms=sim.n_nodes, bonds=len(lat.bonds), angles=len(lat.angles),
                bond_types=len(lat.bond_coeffs), angle_types=len(lat.angle_coeffs),
                force_relative_difference=diff, dt=sim.dt)
    del sim
    lammps2 = timed[2]["cell_steps_per_s"]
    rows = []
    for name in ("+angles", "full"):
        row = _our_row(mesh, mat, name, "f64", arch, window, bandwidth, "lattice", PEER_REPEAT)
        rows.append(dict(row, speedup_vs_lammps_2ranks=row["cell_steps_per_s"] / lammps2))
    for ranks, r in timed.items():
        rows.append(dict(engine=f"lammps-{ranks}rank{'s' if ranks > 1 else ''}", mesh="lattice",
                         arch="cpu", precision="f64", cells=r["cells"], effects="+angles",
                         cell_steps_per_s=r["cell_steps_per_s"], ranks=ranks, steps=r["steps"],
                         loop_s=r["loop_s"], windows=PEER_REPEAT))
    if progress:
        for row in rows:
            print(f"f64 {row['cells']:>8} cells lattice {row['engine']:<14} {row['effects']:<8}"
                  f" {row['cell_steps_per_s']:10.3e} cell-steps/s", flush=True)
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
    from .atomic import write_text_atomic
    write_text_atomic(path, text)


def _write_csv(path, rows):
    """Rows (dicts) as CSV, the union of their keys as columns, floats to 6 digits."""
    from .atomic import atomic_write

    def write(f):
        names = list(dict.fromkeys(k for r in rows for k in r))  # union, in order
        w = csv.DictWriter(f, fieldnames=names, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write(path, write, newline="")


def _plot_speed(path, rows):
    from .plots import figure, save_figure

    fig = figure(8, 5)
    ax = fig.add_subplot()
    ours = [r for r in rows if r.get("mesh", "rectangle") == "rectangle"]
    for prec, style in (("f64", "-o"), ("f32", "--s")):
        for name in EFFECT_SETS:
            pts = sorted((r["cells"], r["cell_steps_per_s"]) for r in ours
                         if r["precision"] == prec and r["effects"] == name)
            if pts:
                ax.plot(*zip(*pts), style, label=f"{name} {prec}")
    ref = sorted((r["cells"], r["numpy_cell_steps_per_s"]) for r in ours
                 if r["precision"] == "f64" and r["effects"] == "full"
                 and np.isfinite(r["numpy_cell_steps_per_s"]))
    if ref:
        ax.plot(*zip(*ref), ":k^", label="numpy reference (full, f64)")
    markers = {"ti_swdvib": "*", "lammps-1rank": "X", "lammps-2ranks": "P"}
    for r in rows:
        if r.get("mesh") == "lattice":
            ax.plot(r["cells"], r["cell_steps_per_s"], markers.get(r["engine"], "D"),
                    color="k" if r["engine"] != "ti_swdvib" else
                    "C3" if r["effects"] == "full" else "C1", markersize=9,
                    label=f"{r['engine']} {r['effects']} f64, elastic lattice")
    ax.set_xscale("log")
    ax.set_yscale("log")
    cells = [r["cells"] for r in rows]
    if cells and max(cells) < 10 * min(cells):  # one size: a decade around it
        ax.set_xlim(min(cells) / 3, max(cells) * 3)
    ax.set_xlabel("cells")
    ax.set_ylabel("cell-steps / s")
    ax.set_title("time-stepping speed")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path)


# ----------------------------------------------------------------- accuracy vs cost
from .convergence import accuracy  # noqa: E402,F401  (``ti-swdvib bench accuracy``)
