"""Taichi fields of a lattice: the static Model (geometry, calibration, boundary masks)
apart from the evolving State (displacements, velocities, forces, bond and corner states).

Layout: one field per quantity (struct of arrays over nodes and over cells); per-cell
quantities of the cell's bonds or corners are short vectors so a cell pass reads them
contiguously. Sizes come from the cell topology (triangle now; tetrahedra later change
NV/NB/NC and the tables, not the passes' structure).
"""
from __future__ import annotations

import numpy as np
import taichi as ti

from . import reference as ref

#: most boundary groups (each with its own load path) a simulation may have
MAX_GROUPS = 8
FREE, PRESCRIBED = 0, 1
#: stands for "never" (eps_f, eps_b or eps_theta = inf) in the kernels: fast-math code may
#: assume no infinities, and 1e30 is finite in f32 and far beyond any strain
NEVER = 1e30


def finite(x):
    """x with inf replaced by NEVER (a float or an array)."""
    return np.minimum(x, NEVER) if isinstance(x, np.ndarray) else min(float(x), NEVER)


class Topology:
    """Local numbering of a cell type, shared by the kernels and the numpy reference."""

    def __init__(self, dim: int = 2):
        if dim != 2:
            raise NotImplementedError("only triangle cells (2D) are implemented")
        self.dim = dim
        self.NV, self.NB, self.NC = ref.NV, ref.NB, ref.NC
        self.bond_nodes = ref.BOND_NODES
        self.corner_nodes = ref.CORNER_NODES
        self.corner_bonds = ref.CORNER_BONDS
        self.all_alive = ref.ALL_ALIVE
        #: alive bit of a cell that has started to soften (regularization "cell")
        self.softening_bit = ref.SOFTENING_BIT


class Model:
    """What does not change while a simulation runs (set once from numpy).

    Fields of an effect that is not simulated are not allocated (eps_f without fracture,
    theta0 and lam without angles): the compiled passes cannot read them.
    """

    def __init__(self, topo: Topology, points, cells, cal, incidence, real, effects):
        n, m = len(points), len(cells)
        d, NV, NB, NC = topo.dim, topo.NV, topo.NB, topo.NC
        self.n_nodes, self.n_cells = n, m
        self.X = ti.Vector.field(d, real, n)            # reference position [m]
        self.mass = ti.field(real, n)                   # lumped mass [kg]
        self.inv_mass = ti.field(real, n)               # 1/mass [1/kg]
        self.cell_nodes = ti.Vector.field(NV, ti.i32, m)
        self.l0 = ti.Vector.field(NB, real, m)          # bond reference length [m]
        self.k = ti.Vector.field(NB, real, m)           # bond stiffness [N/m]
        if effects.fracture:
            self.eps_f = ti.Vector.field(NB, real, m)   # bond failure strain [-]
        if effects.angles:
            self.theta0 = ti.Vector.field(NC, real, m)  # corner reference angle [rad]
            self.lam = ti.field(real, m)                # corner stiffness [J/rad^2]
        offsets, entries = incidence
        self.node_offsets = ti.field(ti.i32, n + 1)     # CSR of cell corners at each node
        self.node_entries = ti.field(ti.i32, max(len(entries), 1))
        # boundary masks: per node and component FREE or PRESCRIBED; a prescribed component
        # follows u = base + direction * path_value[group]
        self.bc_kind = ti.Vector.field(d, ti.i32, n)
        self.bc_group = ti.Vector.field(d, ti.i32, n)    # group of each prescribed component
        self.bc_base = ti.Vector.field(d, real, n)
        self.bc_dir = ti.Vector.field(d, real, n)

        self.X.from_numpy(points.astype(_np(real)))
        mass = cal.node_mass.astype(_np(real))
        self.mass.from_numpy(mass)
        self.inv_mass.from_numpy((1.0 / cal.node_mass).astype(_np(real)))
        self.cell_nodes.from_numpy(cells.astype(np.int32))
        self.l0.from_numpy(cal.l0.astype(_np(real)))
        self.k.from_numpy(cal.k.astype(_np(real)))
        if effects.fracture:
            self.eps_f.from_numpy(finite(cal.eps_f).astype(_np(real)))
        if effects.angles:
            self.theta0.from_numpy(cal.theta0.astype(_np(real)))
            self.lam.from_numpy(cal.lam.astype(_np(real)))
        self.node_offsets.from_numpy(offsets.astype(np.int32))
        if len(entries):
            self.node_entries.from_numpy(entries.astype(np.int32))
        self.bc_kind.fill(FREE)
        self.bc_group.fill(0)
        self.bc_base.fill(0)
        self.bc_dir.fill(0)


class State:
    """What evolves: node kinematics and forces, bond plastic strains, alive masks,
    and the per-node / per-cell energy accumulators (f64, summed in numpy so totals are
    reproducible)."""

    def __init__(self, topo: Topology, n: int, m: int, real, cell_softening: bool = False):
        d, NV, NB = topo.dim, topo.NV, topo.NB
        self.u = ti.Vector.field(d, real, n)            # displacement [m]
        self.v = ti.Vector.field(d, real, n)            # velocity at the half step [m/s]
        self.f = ti.Vector.field(d, real, n)            # internal force -dW/dx [N]
        self.eps_p = ti.Vector.field(NB, real, m)       # bond plastic strain [-]
        self.alive = ti.field(ti.i32, m)                # bits: bonds, then corners
        self.cell_f = ti.Vector.field(d, real, m * NV)  # per cell-corner force [N]
        self.released = ti.field(ti.f64, m)             # energy of failed corners [J]
        self.w_ext = ti.field(ti.f64, n)                # work of prescribed nodes [J]
        self.w_damp = ti.field(ti.f64, n)               # work of damping [J]
        self.cell_energy = ti.Vector.field(3, ti.f64, m)  # stored, plastic, fracture [J]
        self.bad = ti.field(ti.i32, ())                 # first non-finite node, or -1
        self.checkpoint_fields = self.CHECKPOINT_FIELDS
        if cell_softening:
            # largest principal strain a softening cell has reached, and where it fails
            self.kappa = ti.field(real, m)              # [-]
            self.kappa_f = ti.field(real, m)            # [-]
            # undamaged elastic energy of a softening cell at the last step [J]: the
            # dissipation of a step is the mean of its two ends times the growth of D
            self.w0 = ti.field(real, m)
            self.checkpoint_fields += ("kappa", "kappa_f", "w0")
        self.reset(topo)

    def reset(self, topo: Topology):
        self.u.fill(0)
        self.v.fill(0)
        self.f.fill(0)
        self.eps_p.fill(0)
        self.alive.fill(topo.all_alive)
        self.cell_f.fill(0)
        self.released.fill(0)
        self.w_ext.fill(0)
        self.w_damp.fill(0)
        self.cell_energy.fill(0)
        if hasattr(self, "kappa"):
            self.kappa.fill(0)
            self.kappa_f.fill(0)
            self.w0.fill(0)

    #: fields a checkpoint holds, in order (plus kappa, kappa_f with cell softening)
    CHECKPOINT_FIELDS = ("u", "v", "f", "eps_p", "alive", "cell_f", "released", "w_ext", "w_damp")

    def to_numpy(self) -> dict:
        return {name: getattr(self, name).to_numpy() for name in self.checkpoint_fields}

    def from_numpy(self, arrays: dict):
        for name in self.checkpoint_fields:
            getattr(self, name).from_numpy(arrays[name])


def _np(real):
    return np.float32 if real == ti.f32 else np.float64


def bind_fields(obj, *sources):
    """Make the fields and constants of ``sources`` attributes of a data-oriented pass, so
    its kernels read them as ``self.name`` (Taichi cannot bind plain objects in kernels)."""
    for src in sources:
        for name, value in vars(src).items():
            if hasattr(obj, name) and getattr(obj, name) is not value:
                raise AttributeError(f"field name clash: {name}")
            setattr(obj, name, value)
