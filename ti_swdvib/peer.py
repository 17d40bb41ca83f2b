"""The peer of the speed benchmark: the same elastic lattice stepped by LAMMPS.

``ti-swdvib bench speed --peer lammps`` writes a regular triangle lattice as a LAMMPS data
file (atom style angle, bond style harmonic, angle style harmonic), checks once that LAMMPS
and ti_swdvib compute the same forces on it, then times LAMMPS on 1 and 2 MPI ranks.

The equivalent lattice of a ti_swdvib mesh with effects ("angles",) (elastic): one
harmonic bond per cell edge, E = K (r - r0)^2 with K = k / 2 and r0 = l0 (an interior edge
carries two bonds, one per cell, as its two cells' terms are summed in ti_swdvib), and one
harmonic angle per cell corner, E = K (theta - theta0)^2 with K = lambda / 2 and theta0 in
degrees; one atom per node with the node's lumped mass. No pair interactions
(``pair_style none``): the ghost atoms LAMMPS needs for bonds and angles come from
``comm_modify cutoff``.
"""
from __future__ import annotations

import functools
import math
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass

import numpy as np

from .atomic import atomic_write

#: relative force difference the check accepts (f64: the two engines agree to ~1e-13)
FORCE_TOLERANCE = 1e-10
#: significant digits two coefficients must share to become one LAMMPS type
TYPE_DIGITS = 11
_LOOP = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms")


class PeerError(RuntimeError):
    """LAMMPS could not be run, or its output could not be read (a one-line message)."""


def executable(name: str = "lmp") -> str | None:
    """Path of the LAMMPS executable on PATH, or None."""
    return shutil.which(name)


def regular_lattice(cells_target: int, aspect: float = 2.0, spacing: float | None = None):
    """Mesh of equilateral triangles, rows of nodes offset by half a spacing, about
    ``cells_target`` cells over a width x (aspect width) rectangle of area 0.005 m^2 (the
    speed benchmark's specimen), nodes and cells in Hilbert order. ``spacing`` [m] fixes
    the edge length instead of the area."""
    from .mesh import Mesh

    row = math.sqrt(3.0) / 2.0  # row spacing over edge length
    if spacing is None:
        spacing = math.sqrt(0.005 / (cells_target * math.sqrt(3.0) / 4.0))
    # 2 (nx - 1)(ny - 1) cells, (ny - 1) row * spacing = aspect (nx - 1) spacing
    nx = max(2, int(round(math.sqrt(cells_target / (2.0 * aspect / row)))) + 1)
    ny = max(2, int(round(cells_target / (2.0 * (nx - 1)))) + 1)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    x = (i + 0.5 * (j % 2)) * spacing
    y = j * (row * spacing)
    points = np.c_[x.ravel(), y.ravel()]
    n = lambda ii, jj: jj * nx + ii  # noqa: E731
    ii, jj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    ii, jj = ii.ravel(), jj.ravel()
    even = jj % 2 == 0
    # even row below: (i,j) (i+1,j) (i,j+1) and (i+1,j) (i+1,j+1) (i,j+1);
    # odd row below:  (i,j) (i+1,j+1) (i,j+1) and (i,j) (i+1,j) (i+1,j+1)
    up = np.where(even[:, None],
                  np.c_[n(ii, jj), n(ii + 1, jj), n(ii, jj + 1)],
                  np.c_[n(ii, jj), n(ii + 1, jj + 1), n(ii, jj + 1)])
    down = np.where(even[:, None],
                    np.c_[n(ii + 1, jj), n(ii + 1, jj + 1), n(ii, jj + 1)],
                    np.c_[n(ii, jj), n(ii + 1, jj), n(ii + 1, jj + 1)])
    cells = np.concatenate([up, down])
    return Mesh(points, cells, name="lattice").renumber("hilbert")


def _types(values: np.ndarray):
    """(type index per row (0-based), coefficients per type) of rows of ``values`` equal
    to TYPE_DIGITS significant digits; a type's coefficients are its first row's (a mean
    over 10^5 rows would be off by its summation round-off, ~1e-11)."""
    values = np.atleast_2d(np.asarray(values, np.float64).T).T
    scale = np.where(values != 0, 10.0 ** np.floor(np.log10(np.abs(values) + 1e-300)), 1.0)
    key = np.round(values / scale, TYPE_DIGITS - 1) * scale
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return inverse.ravel(), values[first]


@dataclass
class Lattice:
    """The LAMMPS equivalent of an elastic ti_swdvib lattice (ids 0-based here)."""

    points: np.ndarray  # (n, 2) [m]
    atom_type: np.ndarray  # (n,)
    masses: np.ndarray  # (atom types,) [kg]
    bonds: np.ndarray  # (3m, 2) atom pairs
    bond_type: np.ndarray
    bond_coeffs: np.ndarray  # (bond types, 2): K [J/m^2], r0 [m]
    angles: np.ndarray  # (3m, 3): end, corner, end
    angle_type: np.ndarray
    angle_coeffs: np.ndarray  # (angle types, 2): K [J/rad^2], theta0 [deg]
    n_cells: int

    @classmethod
    def of(cls, points, cells, cal) -> "Lattice":
        """From a mesh's nodes (n,2), cells (m,3) and its ti_swdvib Calibration."""
        cells = np.asarray(cells, np.int64)
        atom_type, masses = _types(cal.node_mass)
        # bond e joins local nodes e and (e+1) % 3; corner i at local node i between
        # nodes i+1 and i+2 (ti_swdvib/reference.py)
        bonds = np.stack([cells, np.roll(cells, -1, axis=1)], -1).reshape(-1, 2)
        bond_type, bond_coeffs = _types(np.c_[0.5 * cal.k.ravel(), cal.l0.ravel()])
        angles = np.stack([np.roll(cells, -1, axis=1), cells, np.roll(cells, -2, axis=1)],
                          -1).reshape(-1, 3)
        lam = np.asarray(cal.lam, np.float64)
        lam = lam.ravel() if lam.ndim == 2 else np.repeat(lam, 3)  # per corner or per cell
        angle_type, angle_coeffs = _types(np.c_[0.5 * lam, np.degrees(cal.theta0.ravel())])
        return cls(np.asarray(points, np.float64), atom_type, masses[:, 0], bonds,
                   bond_type, bond_coeffs, angles, angle_type, angle_coeffs, len(cells))

    @property
    def spacing(self) -> float:
        """Longest reference bond [m]."""
        return float(self.bond_coeffs[:, 1].max())

    def write_data(self, path: str, u=None):
        """Write the LAMMPS data file, nodes displaced by ``u`` (n,2) [m]."""
        x = self.points if u is None else self.points + np.asarray(u, np.float64)
        pad = 2.0 * self.spacing
        lo, hi = (x.min(0) - pad).tolist(), (x.max(0) + pad).tolist()
        n = len(x)
        nb, na = len(self.bonds), len(self.angles)
        ids = np.arange(1, max(n, nb, na) + 1)
        head = [
            "LAMMPS data file: ti_swdvib equivalent elastic lattice", "",
            f"{n} atoms", f"{nb} bonds", f"{na} angles",
            f"{len(self.masses)} atom types", f"{len(self.bond_coeffs)} bond types",
            f"{len(self.angle_coeffs)} angle types", "",
            f"{lo[0]!r} {hi[0]!r} xlo xhi", f"{lo[1]!r} {hi[1]!r} ylo yhi",
            f"{-pad!r} {pad!r} zlo zhi", "", "Masses", "",
            *(f"{t + 1} {m!r}" for t, m in enumerate(self.masses.tolist())), "",
            "Bond Coeffs # harmonic", "",
            *(f"{t + 1} {K!r} {r0!r}" for t, (K, r0) in enumerate(self.bond_coeffs.tolist())), "",
            "Angle Coeffs # harmonic", "",
            *(f"{t + 1} {K!r} {th!r}" for t, (K, th) in enumerate(self.angle_coeffs.tolist())), "",
            "Atoms # angle", "",
        ]
        def write(f):
            f.write("\n".join(head) + "\n")
            # id molecule type x y z
            _rows(f, np.c_[ids[:n], np.ones(n, np.int64), self.atom_type + 1], x)
            f.write("\nBonds\n\n")
            _rows(f, np.c_[ids[:nb], self.bond_type + 1, self.bonds + 1])
            f.write("\nAngles\n\n")
            _rows(f, np.c_[ids[:na], self.angle_type + 1, self.angles + 1])
        atomic_write(path, write)


def _rows(f, ints: np.ndarray, reals: np.ndarray | None = None):
    """Write integer columns (and real columns at full precision, plus z = 0)."""
    fmt = " ".join(["%d"] * ints.shape[1])
    if reals is None:
        f.write("\n".join(fmt % tuple(r) for r in ints.tolist()) + "\n")
        return
    fmt += " %r %r 0.0"
    f.write("\n".join(fmt % (*a, *b) for a, b in zip(ints.tolist(), reals.tolist())) + "\n")


def input_script(lat: Lattice, dt: float, steps: int = 0, dump: str | None = None,
                 warmup: int = 0, repeat: int = 1) -> str:
    """A LAMMPS input: read ``lattice.data``, NVE; ``dump`` writes the forces at step 0
    (id fx fy, full precision, sorted); ``warmup`` untimed steps, then ``repeat`` runs of
    ``steps``."""
    a, dt = lat.spacing, float(dt)
    lines = [
        "units si", "dimension 2", "boundary s s p", "atom_style angle",
        f"atom_modify sort 1000 {2 * a!r}",
        "bond_style harmonic", "angle_style harmonic", "pair_style none",
        # no pair forces: ghosts for bonds and angles only, neighbor lists never built
        f"neighbor {0.5 * a!r} bin", "neigh_modify every 1 delay 0 check yes",
        f"comm_modify cutoff {2 * a!r}",
        "read_data lattice.data",
        f"timestep {dt!r}", "fix nve all nve",
        "thermo_style custom step pe", "thermo_modify format float %.17g", "thermo 0",
    ]
    if dump:
        lines += [f"dump forces all custom 1 {dump} id fx fy",
                  "dump_modify forces format float %.17g sort id", "run 0", "undump forces"]
    if warmup:
        lines.append(f"run {warmup}")
    if steps:
        lines += [f"run {steps}"] * repeat
    return "\n".join(lines) + "\n"


def mpi_command(lmp: str, ranks: int) -> list[str]:
    """The command line running ``lmp`` on ``ranks`` MPI ranks (mpirun if on PATH; Open
    MPI's also gets --oversubscribe, and --allow-run-as-root as root)."""
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        if ranks != 1:
            raise PeerError("no mpirun on PATH for LAMMPS on more than one rank")
        return [lmp]
    cmd = [mpirun, "-np", str(ranks)]
    if _open_mpi(mpirun):
        cmd.append("--oversubscribe")
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            cmd.append("--allow-run-as-root")
    return cmd + [lmp]


@functools.lru_cache(maxsize=None)
def _open_mpi(mpirun: str) -> bool:
    try:
        p = subprocess.run([mpirun, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return "open mpi" in (p.stdout + p.stderr).lower() or "open rte" in p.stdout.lower()


def run_lammps(lmp: str, workdir: str, script: str, ranks: int = 1,
               timeout: float = 600) -> str:
    """Run ``script`` in ``workdir`` (which holds lattice.data) on ``ranks`` MPI ranks;
    returns LAMMPS's screen output (its log is kept as log-<ranks>.lammps)."""
    with open(os.path.join(workdir, "in.lattice"), "w") as f:
        f.write(script)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = mpi_command(lmp, ranks) + ["-in", "in.lattice", "-log", f"log-{ranks}.lammps",
                                     "-nocite"]
    try:
        p = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True,
                           timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise PeerError(f"LAMMPS did not run: {exc}") from None
    if p.returncode != 0:
        text = (p.stdout + p.stderr).strip().splitlines()
        err = next((t for t in text if "ERROR" in t), text[-1] if text else "")
        raise PeerError(f"LAMMPS failed (exit {p.returncode}): {err.strip()}")
    return p.stdout


def loop_times(output: str) -> list[tuple[float, int, int, int]]:
    """(seconds, procs, steps, atoms) of each "Loop time of ..." line of LAMMPS, in order."""
    found = _LOOP.findall(output)
    if not found:
        raise PeerError("no 'Loop time' line in the LAMMPS output")
    return [(float(t), int(p), int(s), int(a)) for t, p, s, a in found]


def read_forces(path: str, n: int) -> np.ndarray:
    """Forces (n,2) [N] of a LAMMPS ``id fx fy`` dump, by atom id."""
    with open(path) as f:
        lines = f.read().splitlines()
    try:
        start = next(i for i, t in enumerate(lines) if t.startswith("ITEM: ATOMS")) + 1
        data = np.array([t.split() for t in lines[start:start + n]], np.float64)
    except (StopIteration, ValueError) as exc:
        raise PeerError(f"unreadable LAMMPS force dump {path}: {exc}") from None
    if data.shape != (n, 3):
        raise PeerError(f"LAMMPS dumped {len(data)} atoms, expected {n}")
    f = np.zeros((n, 2))
    f[data[:, 0].astype(np.int64) - 1] = data[:, 1:]
    return f


def check(lmp: str, lat: Lattice, u, f_ours, workdir: str, dt: float, ranks: int = 1) -> dict:
    """LAMMPS's forces on the lattice displaced by ``u`` against ``f_ours`` (n,2) [N]:
    force_difference = max |f_lammps - f_ours| / max |f_ours|, and LAMMPS's potential
    energy [J] (its first thermo line)."""
    lat.write_data(os.path.join(workdir, "lattice.data"), u)
    out = run_lammps(lmp, workdir, input_script(lat, dt, dump="forces.dump"), ranks)
    f_lmp = read_forces(os.path.join(workdir, "forces.dump"), len(lat.points))
    f_ours = np.asarray(f_ours, np.float64)
    pe = re.search(r"^\s*Step\s+PotEng\s*\n\s*0\s+(\S+)", out, re.M)
    return dict(force_difference=float(np.abs(f_lmp - f_ours).max() / np.abs(f_ours).max()),
                potential_energy=float(pe.group(1)) if pe else math.nan)


def random_displacements(n: int, spacing: float, scale: float = 0.02, seed: int = 0):
    """Random nodal displacements (n,2) [m] of ``scale`` times the spacing (std)."""
    return np.random.default_rng(seed).normal(0.0, scale * spacing, (n, 2))


def rate(lmp: str, lat: Lattice, workdir: str, dt: float, ranks: int, min_time: float = 1.0,
         steps_per_s: float | None = None, repeat: int = 3) -> dict:
    """Time LAMMPS stepping ``lat`` (the lattice.data ``workdir`` holds: Lattice.write_data,
    or the one ``check`` wrote) on ``ranks`` MPI ranks: the best of ``repeat`` runs of about
    ``min_time`` s each after 10 untimed steps, in one LAMMPS process (``steps_per_s``: an
    estimate of the rate; else a 20-step probe first). cell_steps_per_s = cells x steps /
    loop time of the fastest run."""
    if steps_per_s is None:
        t, _, s, _ = loop_times(run_lammps(lmp, workdir, input_script(lat, dt, 20), ranks))[-1]
        steps_per_s = s / max(t, 1e-9)
    steps = max(20, int(math.ceil(min_time * steps_per_s)))
    out = run_lammps(lmp, workdir, input_script(lat, dt, steps, warmup=10, repeat=repeat),
                     ranks)
    runs = loop_times(out)[-repeat:]
    t, procs, steps, atoms = min(runs)
    if atoms != len(lat.points):
        raise PeerError(f"LAMMPS stepped {atoms} atoms, the lattice has {len(lat.points)}")
    version = re.search(r"^LAMMPS \((.*)\)", out, re.M)
    return dict(ranks=procs, steps=steps, atoms=atoms, cells=lat.n_cells, loop_s=t,
                loop_s_all=[r[0] for r in runs], steps_per_s=steps / t,
                cell_steps_per_s=lat.n_cells * steps / t,
                version=version.group(1) if version else "")


def workdir():
    """A temporary folder for the data file, input and logs (a context manager)."""
    return tempfile.TemporaryDirectory(prefix="ti_swdvib-lammps-")
