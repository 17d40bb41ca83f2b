"""Explicit central-difference (velocity Verlet / leapfrog) integration and the stable step.

Velocities live at half steps: v_{n+1/2} = ((1 - c dt/2) v_{n-1/2} + dt f_n/m) / (1 + c dt/2),
u_{n+1} = u_n + dt v_{n+1/2}; prescribed components follow their load path instead, and
their reaction (-f) does the external work, integrated by the trapezoidal rule.
"""

import math

import numpy as np
import taichi as ti

from .state import FieldSet, bind_fields, FREE, MAX_GROUPS


#: steps one launch of the serial stepping kernel may take (the path buffer's rows)
BATCH = 1024
#: the entries of ``Verlet.totals`` (what a history row samples), in its order
TOTALS = ("stored", "plastic", "fracture", "kinetic", "damping", "external", "broken_bonds")
#: cells (nodes) a thread of ``Verlet.totals`` sums in index order where its loops run in
#: parallel (a GPU): the partial sums of fixed blocks, then their sum in block order, so
#: the bits do not depend on the threads; on a CPU, whose small loops run serial, one block
#: holds the whole mesh (the sum in index order)
TOTALS_BLOCK = 1024
#: the entries of TOTALS summed over cells (the others over nodes)
CELL_TOTALS = ("stored", "plastic", "fracture", "broken_bonds")
_CELL_MASK = sum(1 << k for k, name in enumerate(TOTALS) if name in CELL_TOTALS)
#: each total's column in the partial sums (its index in TOTALS)
_COLUMN = {name: k for k, name in enumerate(TOTALS)}


@ti.data_oriented
class Verlet:
    """Kick-drift of the nodes, and whole steps composed with a ForcePass.

    Two ways to run the same arithmetic: one launch a step (``advance``: parallel over
    cells, then nodes; large meshes), or one launch for a batch of steps with every loop
    serial (small meshes, where Taichi's launch overhead would dominate). No atomics in
    either, so both give the same bits.
    """

    def __init__(self, cell, model, state, forces, damping: bool, real):
        self.model, self.state = model, state
        bind_fields(self, cell, model, state)
        self.forces = forces
        self.damping = bool(damping)
        self.real = real
        from . import runtime
        # the loops of a history row besides the steps (load path, totals, finiteness
        # check): serial on a CPU, parallel on a GPU (runtime.serial_small_loops)
        self.serial_small = runtime.serial_small_loops()
        # load path values of the prescribed groups at t_{n+1} of each step of a batch
        self.buffers = FieldSet({"table": (BATCH, MAX_GROUPS), "totals": len(TOTALS)})
        self.path_buf = self.buffers.add("path_buf", ti.f64, "table")
        self.tot = self.buffers.add("tot", ti.f64, "totals")
        self.buffers.finalize()
        # Partial sums of the totals, in a tree of their own (the stepping kernels' fields
        # stay as they were, and so do their cached compilations).
        cap_cells, cap_nodes = int(model.capacity["cell"]), int(model.capacity["node"])
        self.block_cells = max(cap_cells, 1) if self.serial_small else TOTALS_BLOCK
        self.block_nodes = max(cap_nodes, 1) if self.serial_small else TOTALS_BLOCK
        rows = max(-(-cap_cells // self.block_cells), -(-cap_nodes // self.block_nodes), 1)
        self.partials = FieldSet({"blocks": (rows, len(TOTALS))})
        self.part = self.partials.add("part", ti.f64, "blocks")
        self.partials.finalize()

    @ti.func
    def next_velocity(self, v0, a, dt, c):
        """v_{n+1/2} [m/s] of a free component from v_{n-1/2} = v0 and the acceleration a =
        f_n / m (damped: mass-proportional c [1/s]); the one formula of the kick and of the
        kinetic energy's v_{n+1/2} (totals)."""
        v1 = v0 + dt * a
        if ti.static(self.damping):
            v1 = (v0 * (1.0 - 0.5 * c * dt) + dt * a) / (1.0 + 0.5 * c * dt)
        return v1

    @ti.func
    def kick_node(self, i, dt, c, s):
        """Advance node i's velocity to n+1/2 and displacement to n+1 with the force at n."""
        inv_m = self.inv_mass[i]
        for d in ti.static(range(self.dim)):
            if self.bc_kind[i][d] == FREE:
                v0 = self.v[i][d]
                v1 = self.next_velocity(v0, self.f[i][d] * inv_m, dt, c)
                if ti.static(self.damping):
                    vm = ti.cast(0.5 * (v0 + v1), ti.f64)
                    self.w_damp[i] += ti.cast(c * self.mass[i] * dt, ti.f64) * vm * vm
                self.v[i][d] = v1
                self.u[i][d] += dt * v1
            else:
                u_new = self.bc_base[i][d] + self.bc_dir[i][d] * ti.cast(
                    self.path_buf[s, self.bc_group[i][d]], self.real)
                du = u_new - self.u[i][d]
                self.w_ext[i] += ti.cast(-0.5 * self.f[i][d] * du, ti.f64)
                self.v[i][d] = du / dt
                self.u[i][d] = u_new

    @ti.kernel
    def load_path(self, table: ti.types.ndarray(dtype=ti.f64, ndim=2), rows: ti.i32):
        """The load path values [m] of the prescribed groups at the next ``rows`` steps
        (rows x MAX_GROUPS) into the path buffer: the rows a batch uses, serial on a CPU
        (Taichi's from_numpy of the whole 1024-row table took ~200 us, mostly a parallel
        loop's hand-over)."""
        ti.loop_config(serialize=self.serial_small)
        for s in range(rows):
            for g in ti.static(range(MAX_GROUPS)):
                self.path_buf[s, g] = table[s, g]

    @ti.kernel
    def kick_drift(self, dt: float, c: float, s: ti.i32):
        for i in range(self.n_nodes[0]):
            self.kick_node(i, dt, c, s)

    @ti.kernel
    def advance(self, dt: float, c: float, s: ti.i32, work: ti.i32, kick: ti.i32):
        """One launch for a step's cell pass and its gather (with ``work``, the work of the
        step just taken) and, with ``kick``, the next step's kick-drift (load path row s):
        two parallel loops, one after the other. A launch a step instead of two, and the
        bits of the serial batches (steps_serial) also under fast-math, where the two
        launches of a cell pass and a fused gather-kick kernel were round-off apart
        (tests/test_dynamics.py)."""
        if ti.static(self.forces.atomic):
            self.forces.zero_node_forces()
        for w in range(self.forces.units()):
            self.forces.store_unit(w, True)
        for i in range(self.n_nodes[0]):
            if work != 0:
                self.forces.gather_node(i, dt, True)
            else:
                self.forces.gather_node(i, dt, False)
            if kick != 0:
                self.kick_node(i, dt, c, s)

    @ti.kernel
    def steps_serial(self, n: ti.i32, dt: float, c: float, first: ti.i32):
        """n whole steps (kick-drift, cell pass, gather) in one launch, every loop serial.
        first = -1 puts a cell pass and gather (no kick, no work) before them: with n = 0
        the forces at the current state, in the kernel that steps, so a mesh that steps in
        serial batches never compiles the parallel cell pass (the cell's code is most of a
        kernel's compile time)."""
        ti.loop_config(serialize=True)
        for s in range(first, n):
            if s >= 0:
                for i in range(self.n_nodes[0]):
                    self.kick_node(i, dt, c, s)
            if ti.static(self.forces.atomic):
                for i in range(self.n_nodes[0]):
                    self.f[i] = ti.Vector.zero(self.real, self.dim)
            for w in range(self.forces.units()):
                self.forces.store_unit(w, True)
            if s >= 0:
                for i in range(self.n_nodes[0]):
                    self.forces.gather_node(i, dt, True)
            else:
                for i in range(self.n_nodes[0]):
                    self.forces.gather_node(i, dt, False)

    @ti.kernel
    def totals(self, dt: ti.f64, c: ti.f64):
        """The sums a history row samples, into ``tot`` (in the order of TOTALS): the cells'
        stored energy, plastic and fracture dissipation [J], the kinetic energy of the free
        components at t_n [J] (1/2 m v_{n-1/2} . v_{n+1/2}, as the leapfrog conserves it),
        the damping and external work [J], and the broken bonds (each cell owns its bonds).
        One launch instead of a cell-energy pass and six copies to numpy. Each sum is taken
        in index order over fixed blocks (TOTALS_BLOCK; a thread each where loops run in
        parallel, one block on a CPU), then over the blocks in order: the same state gives
        the same bits, and a GPU does not run a whole cell-energy pass on one thread."""
        nc, nn = self.n_cells[0], self.n_nodes[0]
        bc, bn = ti.static(self.block_cells), ti.static(self.block_nodes)
        ti.loop_config(serialize=self.serial_small)
        for b in range((nc + bc - 1) // bc):
            stored, plastic, frac = ti.f64(0.0), ti.f64(0.0), ti.f64(0.0)
            broken = 0
            for cell in range(b * bc, ti.min(b * bc + bc, nc)):
                w = self.forces.cell_energy_of(cell)
                stored += w[0]
                plastic += w[1]
                frac += w[2]
                # the bits of the broken bonds counted one by one in a loop: a test of each
                # bit unrolled over the bonds meets the same LLVM failure in 3D
                dead = ~self.alive[cell] & ti.static((1 << self.NB) - 1)
                while dead != 0:
                    broken += dead & 1
                    dead >>= 1
            self.part[b, ti.static(_COLUMN["stored"])] = stored
            self.part[b, ti.static(_COLUMN["plastic"])] = plastic
            self.part[b, ti.static(_COLUMN["fracture"])] = frac
            self.part[b, ti.static(_COLUMN["broken_bonds"])] = ti.cast(broken, ti.f64)
        ti.loop_config(serialize=self.serial_small)
        for b in range((nn + bn - 1) // bn):
            kinetic, damp, ext = ti.f64(0.0), ti.f64(0.0), ti.f64(0.0)
            for i in range(b * bn, ti.min(b * bn + bn, nn)):
                m = ti.cast(self.mass[i], ti.f64)
                for d in ti.static(range(self.dim)):
                    if self.bc_kind[i][d] == FREE:
                        vm = ti.cast(self.v[i][d], ti.f64)
                        vp = self.next_velocity(vm, ti.cast(self.f[i][d], ti.f64) / m, dt, c)
                        kinetic += 0.5 * m * vm * vp
                damp += self.w_damp[i]
                ext += self.w_ext[i]
            self.part[b, ti.static(_COLUMN["kinetic"])] = kinetic
            self.part[b, ti.static(_COLUMN["damping"])] = damp
            self.part[b, ti.static(_COLUMN["external"])] = ext
        ti.loop_config(serialize=True)
        for k in range(ti.static(len(TOTALS))):  # one serial loop: the blocks in order
            blocks = (nn + bn - 1) // bn
            if (ti.static(_CELL_MASK) >> k) & 1:
                blocks = (nc + bc - 1) // bc
            total = ti.f64(0.0)
            for b in range(blocks):
                total += self.part[b, k]
            self.tot[k] = total

    @ti.func
    def _finite(self, x):
        """True unless x is Inf or NaN, read from the exponent bits: comparisons cannot be
        trusted for NaN under fast-math."""
        ok = True
        if ti.static(self.real == ti.f32):
            ok = (ti.bit_cast(x, ti.u32) & ti.u32(0x7F800000)) != ti.u32(0x7F800000)
        else:
            ok = (ti.bit_cast(x, ti.u64) & ti.u64(0x7FF0000000000000)) != ti.u64(0x7FF0000000000000)
        return ok

    @ti.kernel
    def first_bad_node(self) -> ti.i32:
        """Index of the first node with a non-finite displacement or velocity, or -1."""
        n = self.n_nodes[0]
        self.bad[0] = n
        ti.loop_config(serialize=self.serial_small)
        for i in range(self.n_nodes[0]):
            ok = True
            for d in ti.static(range(self.dim)):
                if not (self._finite(self.u[i][d]) and self._finite(self.v[i][d])):
                    ok = False
            if not ok:
                ti.atomic_min(self.bad[0], i)
        r = self.bad[0]
        if r == n:
            r = -1
        return r


def synchronous_velocity(v_half, f, inv_mass, dt, c=0.0):
    """v_n from v_{n-1/2} and f_n (numpy), consistent with the damped leapfrog."""
    return (v_half + 0.5 * dt * f * inv_mass[:, None]) / (1.0 + 0.5 * c * dt)


def _corner_gradients(a, b):
    """d theta / d(x_J, x_K) (m, dim) each of corners with edges a = x_J - x_I and
    b = x_K - x_I (m, dim): in 2D the perpendiculars over |a|^2, |b|^2; in 3D
    (a x n)/|a|^2 and (n x b)/|b|^2 with n the unit normal of a x b."""
    if a.shape[1] == 2:
        gJ = np.stack([a[:, 1], -a[:, 0]], 1) / (a ** 2).sum(1)[:, None]
        gK = np.stack([-b[:, 1], b[:, 0]], 1) / (b ** 2).sum(1)[:, None]
        return gJ, gK
    c = np.cross(a, b)
    s = np.linalg.norm(c, axis=1)
    n = c / np.where(s > 0, s, 1.0)[:, None]
    gJ = np.cross(a, n) / (a ** 2).sum(1)[:, None]
    gK = np.cross(n, b) / (b ** 2).sum(1)[:, None]
    return gJ, gK


def cell_stiffness_rows(points, cells, cal, angles=True, cell=None):
    """Gershgorin row sums sum_s |K_rs| per node DOF (n, dim) of the reference stiffness.

    Bonds contribute k n n^T blocks, corners lambda g g^T with g = d theta / d x (docs/physics.md).
    ``cell``: the cell type (default: the one of the points' dimension).
    """
    from .cells import for_dim
    cell = cell or for_dim(points.shape[1])
    dim, NV = cell.dim, cell.NV
    x = points[cells]
    rows = np.zeros((len(cells), NV, dim))
    for e, (i, j) in enumerate(cell.bond_nodes):
        d = x[:, j] - x[:, i]
        n = d / np.linalg.norm(d, axis=1)[:, None]
        s = np.abs(n).sum(1)  # |n_x| + |n_y| (+ |n_z|)
        r = 2.0 * cal.k[:, e][:, None] * np.abs(n) * s[:, None]
        rows[:, i] += r
        rows[:, j] += r
    if angles:
        lam = np.asarray(cal.lam)
        for c, (I, J, K) in enumerate(cell.corner_nodes):
            a = x[:, J] - x[:, I]
            b = x[:, K] - x[:, I]
            gJ, gK = _corner_gradients(a, b)
            gI = -(gJ + gK)
            g = np.stack([gI, gJ, gK], 1)  # (m,3,dim) in corner order I, J, K
            tot = np.abs(g).sum((1, 2))
            lc = lam[:, c] if lam.ndim == 2 else lam  # per corner or per cell
            r = lc[:, None, None] * np.abs(g) * tot[:, None, None]
            for slot, node in enumerate((I, J, K)):
                rows[:, node] += r[:, slot]
    out = np.zeros((len(points), dim))
    np.add.at(out, cells.ravel(), rows.reshape(-1, dim))
    return out


def critical_dt(points, cells, cal, angles=True) -> float:
    """Stable step bound [s] of the central difference: 2 / omega_max with the Gershgorin
    bound omega_max^2 <= max_r sum_s |K_rs| / m_r (an upper bound, so the step is safe)."""
    rows = cell_stiffness_rows(points, cells, cal, angles)
    w2 = (rows / cal.node_mass[:, None]).max()
    return 2.0 / math.sqrt(w2)
