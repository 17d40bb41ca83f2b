"""Per-cell fields of a simulation (stress, plastic strain, damage) and their ParaView output.

Cell stress (the "stress" field of the renderer and of the VTU series)
----------------------------------------------------------------------
The Cauchy stress of a cell is the virial of the forces its own bonds and corners exert on
its nodes (3 of a triangle, 4 of a tetrahedron), at the current displacements:

    sigma = -1/(A t) * sym( sum_a (x_a - x_c) (x) f_a )            [Pa]

x_a are the deformed node positions, x_c the cell centroid, f_a the force of the cell on
node a (bonds *and* corner angles), A the reference cell area, t the thickness (A t is
the cell's volume V in 3D, where the calibration's area holds V and t = 1). For the
bonds alone this is the classic bond virial sigma = 1/(A t) sum_b T_b l_b n_b n_b^T with
the bond tension T_b = k_b l0_b g(eps_b, eps_p, alive) (zero for a broken bond). The corner
terms carry the shear part of the lattice stiffness (mu - K2/2): without them the virial
of a uniaxial state at nu = 0.2 would read ~12 % low. The forces come from the engine's
own cell function (``ForcePass._cell`` without state update), so the bond law, plastic
strains, broken bonds and failed corners enter exactly as in the time step.
It is evaluated in a Taichi kernel, only when asked for (``cell_stress``).

Components are returned as (m, 3) [sxx, syy, sxy] in 2D and (m, 6) [sxx, syy, szz, syz,
sxz, sxy] in 3D; ``principal`` gives the max / min principal stress.
"""
from __future__ import annotations

import weakref
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from . import runtime
from .atomic import atomic_path, write_text_atomic

__all__ = ["cell_stress", "principal", "plastic_strain", "FieldSeries", "StressPass", "read_pvd"]

def _make_stress_pass(slot):
    import taichi as ti

    from .state import FieldSet

    @ti.data_oriented
    class _StressPass:
        """The virial stress kernel of a pool slot (compiled once per slot)."""

        def __init__(self, slot):
            self.fp = slot.forces
            m = slot.capacity_cells
            self.n_cells = slot.model.n_cells
            self.X = slot.model.X
            self.u = slot.state.u
            self.cell_nodes = slot.model.cell_nodes
            self.buffers = FieldSet({"cell": m})
            self.inv_at = self.buffers.add("inv_at", slot.forces.real, "cell")
            self.dim, self.NV = slot.cell.dim, slot.cell.NV
            #: stress components: (xx, yy, xy) in 2D, (xx, yy, zz, yz, xz, xy) in 3D
            self.pairs = ((0, 0), (1, 1), (0, 1)) if self.dim == 2 else \
                ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
            self.n_comp = len(self.pairs)
            self.sigma = self.buffers.add("sigma", slot.forces.real, "cell", self.n_comp)
            self.buffers.finalize()
            self.loaded_for = None  # the lease whose cell areas inv_at holds

        def destroy(self):
            self.buffers.destroy()

        @ti.kernel
        def run(self):
            for c in range(self.n_cells[0]):
                fs = self.fp._cell(c, False)
                nid = self.cell_nodes[c]
                # positions relative to node 0 (f32 keeps the resolution of u)
                X0, u0 = self.X[nid[0]], self.u[nid[0]]
                xr = ti.Matrix.zero(self.fp.real, self.NV, self.dim)
                for a in ti.static(range(1, self.NV)):
                    xr[a, :] = (self.X[nid[a]] - X0) + (self.u[nid[a]] - u0)
                xc = xr[0, :]
                for a in ti.static(range(1, self.NV)):
                    xc += xr[a, :]
                xc /= ti.static(float(self.NV))
                sg = ti.Vector.zero(self.fp.real, self.n_comp)
                for a in ti.static(range(self.NV)):
                    r = xr[a, :] - xc
                    for q in ti.static(range(self.n_comp)):
                        i, j = ti.static(self.pairs[q])
                        if ti.static(i == j):
                            sg[q] -= r[i] * fs[a, i]
                        else:
                            sg[q] -= 0.5 * (r[i] * fs[a, j] + r[j] * fs[a, i])
                self.sigma[c] = sg * self.inv_at[c]

    return _StressPass(slot)


def StressPass(sim):
    """The Taichi stress pass of ``sim``'s pool slot, loaded with its cell areas:
    ``.run()`` fills ``.sigma`` (the first n_cells rows, 3)."""
    from .state import FieldView
    runtime.check(sim.epoch)
    p = sim._lease.slot.extra("stress", _make_stress_pass)
    if p.loaded_for is None or p.loaded_for() is not sim._lease:
        inv = 1.0 / (sim.cal.area * sim.material.thickness)
        FieldView(p.inv_at, sim.n_cells).from_numpy(
            inv.astype(np.float32 if sim.precision == "f32" else np.float64))
        p.loaded_for = weakref.ref(sim._lease)
    return p


def cell_stress(sim) -> np.ndarray:
    """Per-cell Cauchy stress [Pa] (see the module docstring): (m, 3) [sxx, syy, sxy] in 2D,
    (m, 6) [sxx, syy, szz, syz, sxz, sxy] in 3D."""
    from .state import FieldView
    p = StressPass(sim)
    p.run()
    return FieldView(p.sigma, sim.n_cells).to_numpy().astype(np.float64)


def principal(s: np.ndarray):
    """(max, min) principal stresses of (m,3) [sxx, syy, sxy] or (m,6) [sxx, syy, szz, syz,
    sxz, sxy] components."""
    s = np.asarray(s, float)
    if s.shape[1] == 6:
        T = np.empty((len(s), 3, 3))
        for q, (i, j) in enumerate(((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))):
            T[:, i, j] = T[:, j, i] = s[:, q]
        w = np.linalg.eigvalsh(T)
        return w[:, -1], w[:, 0]
    c = 0.5 * (s[:, 0] + s[:, 1])
    r = np.hypot(0.5 * (s[:, 0] - s[:, 1]), s[:, 2])
    return c + r, c - r


def plastic_strain(eps_p: np.ndarray, bond_alive: np.ndarray) -> np.ndarray:
    """Per-cell mean plastic strain of the cell's *intact* bonds (0 where none is left)."""
    n = bond_alive.sum(axis=1)
    tot = np.where(bond_alive, eps_p, 0.0).sum(axis=1)
    return np.where(n > 0, tot / np.maximum(n, 1), 0.0)


# ---------------------------------------------------------------------- ParaView output
class FieldSeries:
    """A time series of the mesh fields for ParaView: ``<name>_000000.vtu`` ... and the
    collection ``<name>.pvd`` (open the .pvd; ``Warp By Vector`` on ``displacement`` shows
    the deformed shape).

    Point data: displacement, velocity (n, 3) [m, m/s] (z = 0).
    Cell data:  damage (fraction of broken bonds) [-], broken_bonds (count),
                plastic_strain (mean over the intact bonds) [-], eps_p (m, 3) per bond [-],
                stress (m, 3) [sxx, syy, sxy] [Pa], max_principal_stress, min_principal_stress
                [Pa] (cell virial, see the module docstring; ``stress=False`` leaves them out).
    Every .vtu and the .pvd (rewritten after each ``add``) are written atomically, so the
    collection on disk always lists complete files only.
    """

    def __init__(self, directory, name="fields", stress=True):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = str(name)
        self.stress = bool(stress)
        self.entries: list = []  # (time, file name)
        self.closed = False

    @property
    def pvd_path(self) -> Path:
        return self.dir / f"{self.name}.pvd"

    def add(self, sim, time=None) -> Path:
        """Write the current state of ``sim`` at ``time`` [s] (default sim.time)."""
        import meshio
        if self.closed:
            raise RuntimeError("FieldSeries is closed")
        runtime.check(sim.epoch)
        time = float(sim.time if time is None else time)
        n, dim = sim.n_nodes, sim.cell.dim
        pts = np.zeros((n, 3))
        pts[:, :dim] = sim.points

        def vec3(a):
            out = np.zeros((n, 3))
            out[:, :dim] = a
            return out

        b = sim.bond_states()
        alive, eps_p = b["bond_alive"], b["eps_p"]
        broken = (~alive).sum(axis=1)
        cell = {"damage": broken / alive.shape[1], "broken_bonds": broken.astype(np.int32),
                "plastic_strain": plastic_strain(eps_p, alive), "eps_p": eps_p}
        if self.stress:
            s = cell_stress(sim)
            s1, s2 = principal(s)
            cell.update(stress=s, max_principal_stress=s1, min_principal_stress=s2)
        mesh = meshio.Mesh(pts, [(sim.cell.export_name, np.asarray(sim.cells, np.int64))],
                           point_data={"displacement": vec3(sim.displacements),
                                       "velocity": vec3(sim.velocities)},
                           cell_data={k: [np.ascontiguousarray(v)] for k, v in cell.items()})
        fname = f"{self.name}_{len(self.entries):06d}.vtu"
        with atomic_path(self.dir / fname) as tmp:
            meshio.write(tmp, mesh, file_format="vtu")
        self.entries.append((time, fname))
        self._write_pvd()
        return self.dir / fname

    def _write_pvd(self):
        rows = "\n".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
                         for t, f in self.entries)
        text = ('<?xml version="1.0"?>\n'
                '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")
        write_text_atomic(self.pvd_path, text)

    def close(self):
        if not self.closed:
            self._write_pvd()
            self.closed = True
        return self.pvd_path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_pvd(path) -> list:
    """(time, vtu path) of a .pvd collection, in order."""
    import xml.etree.ElementTree as ET
    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), path.parent / d.get("file"))
            for d in root.iter("DataSet")]
