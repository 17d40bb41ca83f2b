"""Simulation: builds the fields of a mesh and material, steps them, reports energies.

    sim = Simulation(mesh, material, effects=("angles", "plasticity", "fracture"))
    sim.fix(lambda x, y: y == 0, "y")
    top = sim.prescribe(lambda x, y: y == y.max(), Ramp(1e-4, 1e-3), components="y")
    sim.step(1000); sim.energies(); sim.reaction(top)
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import runtime
from .effects import Effects
from .errors import InputError, InstabilityError
from .loading import Hold, Path, select_nodes
from .material import Material, calibrate

#: meshes with at most this many cells step in serial batches (launch overhead dominates;
#: the crossover is measured in docs/measurements.md)
SERIAL_BELOW = 10000
#: meshes of this many cells on a CPU runtime of two or more threads time both ways on a
#: step() of at least TUNE_MIN steps (once TUNE_AFTER_S into the run) and keep the faster:
#: the crossover moves with the machine (10-20k cells on the project's Xeon VM, 26-100k on
#: its AMD VM; docs/measurements.md), and both ways give the same bits, so the choice
#: changes no result
TUNE_CELLS = (4000, 400_000)
#: steps in each of the two timed windows of each way (after one step each way, which
#: compiles or loads its kernel)
TUNE_STEPS = 10
TUNE_MIN = 2 + 4 * TUNE_STEPS
#: and only once the run has stepped this long [s]: the other way's kernel compiles (up to
#: a minute for a 3D pass with an empty kernel cache), which only a long run wins back
TUNE_AFTER_S = 20.0

ENERGY_KEYS = ("kinetic", "stored", "plastic", "fracture", "damping", "external", "balance_error")


class Simulation:
    """An explicit-dynamics SW-DVIB lattice (SI units: m, s, kg, N, J).

    mesh       a Mesh (or any object with ``points`` (n,2) [m] and CCW ``cells`` (m,3))
    material   a Material
    effects    names of the effects compiled in: angles, plasticity, fracture, damping
    dt         time step [s]; None = dt_safety x critical_dt; above critical_dt is an error
    damping    mass-proportional damping coefficient c [1/s] (needs the damping effect)
    precision  "f64" or "f32"; arch "cpu", "cuda" or "vulkan"
    assembly   "gather" (deterministic, default) or "atomic" (for measurements only)
    """

    def __init__(self, mesh, material: Material, effects=("angles", "plasticity", "fracture"),
                 dt=None, precision="f64", arch="cpu", damping=0.0, dt_safety=0.9,
                 assembly="gather", strict_crack_band=False, serial_below=None):
        self.epoch = runtime.ensure(arch, precision)
        import taichi as ti

        from . import pool
        from .cells import for_dim
        from .integrator import critical_dt
        from .state import Sized, counts

        if not isinstance(material, Material):
            raise InputError("material", "must be a ti_swdvib.Material")
        self.mesh = mesh
        self.material = material
        self.effects = Effects.of(effects)
        self.precision, self.arch = precision, arch
        self.real = ti.f32 if precision == "f32" else ti.f64
        self.points = np.ascontiguousarray(mesh.points, dtype=np.float64)
        self.cells = np.ascontiguousarray(mesh.cells, dtype=np.int64)
        #: the cell type (triangle): local numbering of bonds and corners
        self.cell = for_dim(self.points.shape[1])
        damping = float(damping)
        if damping < 0 or not math.isfinite(damping):
            raise InputError("damping", f"must be a finite number >= 0 1/s (got {damping})")
        if damping > 0 and not self.effects.damping:
            raise InputError("damping", "a damping coefficient needs the 'damping' effect")
        self.damping = damping
        # calibrate on the coordinates the kernels will hold, so a cell at rest has zero strain
        cal_points = self.points.astype(np.float32).astype(np.float64) if precision == "f32" \
            else self.points
        self.cal = calibrate(material, cal_points, self.cells, self.effects.plasticity,
                             self.effects.fracture, strict=strict_crack_band,
                             angles=self.effects.angles)
        self.critical_dt = critical_dt(self.points, self.cells, self.cal, self.effects.angles)
        if dt is None:
            if not (0 < dt_safety <= 1):
                raise InputError("dt_safety", f"must be in (0, 1] (got {dt_safety})")
            dt = dt_safety * self.critical_dt
        else:
            dt = float(dt)
            if not dt > 0:
                raise InputError("dt", f"must be > 0 s (got {dt})")
            if dt > self.critical_dt:
                raise InputError("dt", f"{dt:.4g} s is above the critical time step "
                                 f"{self.critical_dt:.4g} s of this mesh and material")
        self.dt = dt
        if hasattr(mesh, "incidence"):
            incidence = mesh.incidence()
        else:
            incidence = _incidence(self.cells, len(self.points))
        self.cell_softening = self.effects.fracture and self.cal.cell_softening
        # fields and compiled passes from the process's pool (compiled once per effect set,
        # precision and cell type; reused by later simulations whatever their mesh)
        n, m = len(self.points), len(self.cells)
        # the calibration sets cell_flow only with plasticity (triangles and tetrahedra)
        self.cell_flow = self.cell_softening and self.cal.cell_flow
        # onset "corrected": the cells' criteria read the strain through the lattice's own
        # concentration (Calibration.onset); compiled in only then
        self.onset_correction = self.cell_softening and self.cal.onset is not None
        self._lease = pool.acquire(self.cell, n, m, self.effects, self.cell_softening,
                                   precision, self.real, assembly, self.cell_flow,
                                   self.onset_correction)
        slot = self._lease.slot
        sizes = counts(self.cell, n, m, slot.lanes)
        slot.model.load(self.points, self.cells, self.cal, incidence, self.real, sizes)
        slot.state.reset(sizes)
        slot.forces.set_law(self.cal, dt)
        #: the Model and State fields cut to this mesh (``sim.state.u.to_numpy()`` is (n, 2))
        self.model = Sized(slot.model, sizes, self._lease)
        self.state = Sized(slot.state, sizes, self._lease)
        self.forces, self.integrator = slot.forces, slot.integrator
        # small meshes (or any mesh on one CPU thread) step in serial batches: one launch
        # per batch instead of two per step; never on a GPU
        threads = runtime.cpu_threads()  # None on a GPU: one GPU thread is slower than a core
        if serial_below is not None:
            self.batched = len(self.cells) <= serial_below
        else:
            # one CPU thread gains nothing from parallel launches, only their overhead
            self.batched = threads is not None and (len(self.cells) <= SERIAL_BELOW or threads == 1)
        self._timed = None  # (serial, parallel) [s a step] once _tune_stepping has run
        self._tune = (serial_below is None and threads is not None and threads > 1
                      and TUNE_CELLS[0] <= len(self.cells) <= TUNE_CELLS[1])
        self._stepped_s = 0.0  # wall time in step() so far [s]
        self.time = 0.0
        self.n_steps = 0
        self.groups: list[dict] = []
        self._bc_kind = np.zeros(self.points.shape, np.int32)
        self._initial_energy = None  # E_0 of the balance: fixed at the first step
        self._energy_scale = 0.0
        self._update_forces()

    def _update_forces(self):
        """Forces at the current displacements, the bonds' and cells' states updated as by a
        step (the pass the stepping loop uses: serial batches or parallel launches)."""
        if self.batched:
            self.integrator.steps_serial(0, self.dt, 0.0, -1)
        else:
            self.integrator.advance(self.dt, 0.0, 0, 0, 0)

    # -- sizes ---------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return len(self.points)

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def n_bonds(self) -> int:
        return self.cell.NB * len(self.cells)

    # -- boundary conditions -------------------------------------------------------------
    def prescribe(self, nodes, path: Path, direction=None, components=None) -> int:
        """Prescribe ``components`` of ``nodes`` to follow u = u_now + direction * path(t).

        nodes: index array, bool mask or predicate f(x, y) (f(x, y, z) in 3D) on reference
        coordinates [m]. direction: a vector of the mesh's dimension (default: the unit
        vector of the last axis, y in 2D, z in 3D); components: "x", "y", "z" or indices
        (default: all). Returns the group id (for ``reaction``). A velocity boundary is
        ``Velocity(v)``.
        """
        runtime.check(self.epoch)
        if not isinstance(path, Path):
            raise InputError("path", "must be a ti_swdvib.loading Path (Hold, Ramp, Velocity, ...)")
        idx = select_nodes(self.points, nodes)
        dim = self.cell.dim
        axes = "xyz"[:dim]
        if components is None:
            components = axes
        if isinstance(components, str):
            if not components or any(c not in axes for c in components):
                raise InputError("components", f"must name some of {', '.join(axes)} "
                                 f"(got {components!r})")
            comps = [axes.index(c) for c in components]
        else:
            comps = [int(c) for c in components]
        if not comps or any(c not in range(dim) for c in comps):
            raise InputError("components", f"must name some of {', '.join(axes)}")
        if direction is None:
            direction = np.eye(dim)[-1]
        from .state import MAX_GROUPS, PRESCRIBED
        if len(self.groups) >= MAX_GROUPS:
            raise InputError("boundary", f"at most {MAX_GROUPS} prescribed groups")
        gid = len(self.groups)
        direction = np.asarray(direction, float)
        if direction.shape != (dim,) or not np.all(np.isfinite(direction)):
            raise InputError("direction", f"must be a finite vector of {dim} components")
        M = self.model
        kind = M.bc_kind.to_numpy()
        group = M.bc_group.to_numpy()
        base = M.bc_base.to_numpy()
        dirs = M.bc_dir.to_numpy()
        u = self.state.u.to_numpy()
        for c in comps:
            kind[idx, c] = PRESCRIBED
            base[idx, c] = u[idx, c] - direction[c] * path(self.time)
            dirs[idx, c] = direction[c]
            group[idx, c] = gid
        M.bc_kind.from_numpy(kind)
        M.bc_group.from_numpy(group)
        M.bc_base.from_numpy(base)
        M.bc_dir.from_numpy(dirs)
        self._bc_kind = kind
        self.groups.append({"nodes": idx, "components": comps, "path": path,
                            "direction": direction})
        return gid

    def fix(self, nodes, components=None) -> int:
        """Hold ``components`` of ``nodes`` where they are now (default: all)."""
        return self.prescribe(nodes, Hold(), np.ones(self.cell.dim), components)

    def free_components(self) -> np.ndarray:
        """(n, dim) bool: True where a node's component is free (neither fixed nor
        prescribed by any group)."""
        return self._bc_kind == 0

    # -- stepping ------------------------------------------------------------------------
    def step(self, n: int = 1, check_every: int = 1000):
        """Advance n steps of dt. Checks the state for NaN/Inf every ``check_every`` steps and
        at the end; raises InstabilityError naming the step, node, dt and critical dt."""
        runtime.check(self.epoch)
        n = int(n)
        if n < 0:
            raise InputError("n", f"must be >= 0 (got {n})")
        if self._initial_energy is None and n:
            # whatever was set or prescribed before the first step is the initial state
            self._initial_energy = self._state_energy()
        tuned = 0
        if self._tune and n >= TUNE_MIN and self._stepped_s >= TUNE_AFTER_S:
            tuned = self._tune_stepping(check_every)
        t0 = time.perf_counter()
        self._steps(n - tuned, check_every, self.batched)
        self._stepped_s += time.perf_counter() - t0
        if n and check_every:
            self.check_finite()

    def _tune_stepping(self, check_every) -> int:
        """Take TUNE_MIN steps, timing serial batches against parallel launches in
        alternating windows, and keep the faster way; returns the steps taken."""
        best = {True: math.inf, False: math.inf}
        for batched in (True, False):
            self._steps(1, check_every, batched)  # its kernel compiled or loaded
        for _ in range(2):
            for batched in (True, False):
                t0 = time.perf_counter()
                self._steps(TUNE_STEPS, check_every, batched)
                best[batched] = min(best[batched], (time.perf_counter() - t0) / TUNE_STEPS)
        self.batched = best[True] <= best[False]
        self._tune = False
        self._timed = (best[True], best[False])
        return TUNE_MIN

    @property
    def stepping(self) -> dict:
        """How the steps are taken: "serial" batches or "parallel" launches; with "tuned"
        the measured seconds a step each way took (``step``, TUNE_CELLS)."""
        out = {"way": "serial" if self.batched else "parallel", "tuned": self._timed is not None}
        if self._timed is not None:
            out.update(serial_s_per_step=self._timed[0], parallel_s_per_step=self._timed[1])
        return out

    def _steps(self, n, check_every, batched):
        """n steps in serial batches (``batched``) or parallel launches, checking the state
        every ``check_every`` steps of the run."""
        from .integrator import BATCH
        from .state import MAX_GROUPS
        integ = self.integrator
        dt, c = self.dt, self.damping
        every = check_every if check_every else n
        done = 0
        while done < n:
            # up to the next finiteness check, at most one path buffer of steps
            todo = min(n - done, BATCH, every - (self.n_steps % every) if every else BATCH)
            t_next = (self.n_steps + 1 + np.arange(todo)) * dt
            buf = np.zeros((todo, MAX_GROUPS))
            for g, grp in enumerate(self.groups):
                buf[:, g] = grp["path"].sample(t_next)
            integ.load_path(buf, todo)
            if batched:
                integ.steps_serial(todo, dt, c, 0)
            else:
                # a launch a step: its cell pass and gather, and the next step's kick
                integ.kick_drift(dt, c, 0)
                for s in range(1, todo):
                    integ.advance(dt, c, s, 1, 1)
                integ.advance(dt, c, 0, 1, 0)
            self.n_steps += todo
            self.time = self.n_steps * dt
            done += todo
            if check_every and self.n_steps % every == 0:
                self.check_finite()

    def residual(self) -> float:
        """Out-of-balance force of the free components relative to the reactions [-]."""
        f = self.state.f.to_numpy().astype(np.float64)
        free = self._bc_kind == 0
        scale = np.linalg.norm(np.where(free, 0.0, f))
        if scale == 0:
            scale = np.linalg.norm(f) or 1.0
        return float(np.linalg.norm(np.where(free, f, 0.0)) / scale)

    def relax(self, tol: float = 1e-8, max_steps: int = 200_000, every: int = 100) -> int:
        """Step (with the damping set) until residual() < tol; returns the steps taken.
        Dynamic relaxation to a static equilibrium: needs the damping effect and c > 0."""
        if not (self.effects.damping and self.damping > 0):
            raise InputError("damping", "relax() needs the damping effect and a coefficient > 0")
        taken = 0
        while taken < max_steps:
            self.step(every)
            taken += every
            if self.residual() < tol:
                return taken
        raise RuntimeError(f"relax: residual {self.residual():.3g} above {tol:g} "
                           f"after {taken} steps")

    def check_finite(self):
        bad = self.integrator.first_bad_node()
        if bad >= 0:
            raise InstabilityError(
                f"non-finite state at step {self.n_steps} (t = {self.time:.6g} s): first bad "
                f"node {bad} at {self.points[bad].tolist()}; dt = {self.dt:.4g} s, critical "
                f"dt = {self.critical_dt:.4g} s")

    # -- checkpoints ---------------------------------------------------------------------
    def save_state(self) -> dict:
        """Everything that evolves, as numpy arrays (bitwise), for a checkpoint."""
        runtime.check(self.epoch)
        out = {f"state_{k}": v for k, v in self.state.to_numpy().items()}
        e0 = self._initial_energy if self._initial_energy is not None else np.nan
        out.update(n_steps=np.int64(self.n_steps), initial_energy=np.float64(e0),
                   energy_scale=np.float64(self._energy_scale),
                   points_hash=np.frombuffer(_hash(self.points, self.cells), np.uint8))
        return out

    def load_state(self, arrays: dict):
        """Restore what save_state() gave, on a Simulation built the same way."""
        runtime.check(self.epoch)
        if bytes(np.asarray(arrays["points_hash"], np.uint8)) != _hash(self.points, self.cells):
            raise InputError("checkpoint", "was written for another mesh")
        self.state.from_numpy({k[6:]: arrays[k] for k in arrays if k.startswith("state_")})
        if not self.forces.atomic:
            # the cells' force slots at the restored state (cell_forces; the next step
            # writes them again before it reads them)
            self.forces.cell_pass(False)
        self.n_steps = int(arrays["n_steps"])
        self.time = self.n_steps * self.dt
        e0 = float(arrays["initial_energy"])
        self._initial_energy = None if np.isnan(e0) else e0
        self._energy_scale = float(arrays["energy_scale"])

    # -- state access --------------------------------------------------------------------
    @property
    def displacements(self) -> np.ndarray:
        """Nodal displacements (n,2) [m]."""
        runtime.check(self.epoch)
        return self.state.u.to_numpy().astype(np.float64)

    def set_displacements(self, u):
        """Impose displacements (n,2) [m]. The bonds respond as to a load step (their plastic
        strains and failures update); forces are recomputed."""
        runtime.check(self.epoch)
        u = np.asarray(u, np.float64)
        if u.shape != self.points.shape or not np.all(np.isfinite(u)):
            raise InputError("u", f"must be a finite array of shape {self.points.shape}")
        self.state.u.from_numpy(u.astype(self._npreal))
        self._update_forces()

    @property
    def velocities(self) -> np.ndarray:
        """Nodal velocities (n,2) [m/s] at the current time (synchronised with u)."""
        from .integrator import synchronous_velocity
        runtime.check(self.epoch)
        v = self.state.v.to_numpy().astype(np.float64)
        f = self.state.f.to_numpy().astype(np.float64)
        vs = synchronous_velocity(v, f, 1.0 / self.cal.node_mass, self.dt, self.damping)
        return np.where(self._bc_kind == 0, vs, v)

    def set_velocities(self, v):
        """Set the current velocities (n,2) [m/s] of the free components."""
        runtime.check(self.epoch)
        v = np.asarray(v, np.float64)
        if v.shape != self.points.shape or not np.all(np.isfinite(v)):
            raise InputError("v", f"must be a finite array of shape {self.points.shape}")
        f = self.state.f.to_numpy().astype(np.float64)
        a = f / self.cal.node_mass[:, None]
        # v_{n-1/2} such that the synchronous velocity at t_n is v
        vh = v * (1.0 + 0.5 * self.damping * self.dt) - 0.5 * self.dt * a
        self.state.v.from_numpy(vh.astype(self._npreal))

    def cell_forces(self) -> np.ndarray:
        """The force of each cell's bonds and corners on each of its nodes (m, NV, dim) [N],
        as the last force pass left them (their sum over a node's cells is its internal
        force)."""
        from .state import force_slot
        runtime.check(self.epoch)
        raw = self.state.cell_f.to_numpy().astype(np.float64)
        m, NV, dim = self.n_cells, self.cell.NV, self.cell.dim
        lanes = self._lease.slot.lanes
        if not lanes:
            return raw.reshape(m, NV, dim)
        c, a = np.meshgrid(np.arange(m), np.arange(NV), indexing="ij")
        x = force_slot(self.cell, lanes, c, a)
        return np.stack([raw.ravel()[x + d * lanes] for d in range(dim)], axis=-1)

    def internal_forces(self) -> np.ndarray:
        """Force the lattice exerts on each node (n,2) [N], = -dW/dx at the current state."""
        runtime.check(self.epoch)
        return self.state.f.to_numpy().astype(np.float64)

    def evaluate_forces(self) -> np.ndarray:
        """Internal forces at the current displacements without updating bond states (n,2) [N]."""
        runtime.check(self.epoch)
        S = self.state
        saved = S.f.to_numpy(), S.cell_f.to_numpy()
        self.forces.cell_pass(False)
        self.forces.gather(self.dt, False)
        f = S.f.to_numpy().astype(np.float64)
        # the next step must start from the forces of the update pass, bit for bit
        S.f.from_numpy(saved[0])
        S.cell_f.from_numpy(saved[1])
        return f

    def reaction(self, group: int) -> np.ndarray:
        """Total reaction force (dim,) [N] the boundary applies to group ``group``'s
        prescribed components (zero in the others)."""
        runtime.check(self.epoch)
        g = self.groups[group]
        f = self.state.f.to_numpy().astype(np.float64)[g["nodes"]]
        r = np.zeros(self.cell.dim)
        for c in g["components"]:
            r[c] = -f[:, c].sum()
        return r

    # -- energies, damage ----------------------------------------------------------------
    @property
    def initial_energy(self) -> float | None:
        """E_0 of the energy balance [J]: kinetic + stored energy of the state before the
        first step (what was set or prescribed before it); None until the first step."""
        return self._initial_energy

    @property
    def _npreal(self):
        return np.float32 if self.precision == "f32" else np.float64

    def _totals(self) -> dict:
        """Verlet.totals of the current state: {name of integrator.TOTALS: value} [J; the
        broken bonds a count]."""
        from .integrator import TOTALS
        runtime.check(self.epoch)
        integ = self.integrator
        integ.totals(self.dt, self.damping)
        # through the buffers' own copy kernel (Taichi's to_numpy is a parallel loop: its
        # hand-over cost more than the 7 numbers)
        tot = integ.buffers.read(("tot",), integ.buffers.capacity)["tot"]
        return dict(zip(TOTALS, tot.tolist()))

    def _state_energy(self) -> float:
        """Kinetic + stored energy now [J]."""
        t = self._totals()
        return t["kinetic"] + t["stored"]

    def energies(self) -> dict:
        """Energies [J]: kinetic, stored (elastic), plastic and fracture dissipation, damping
        work, external work, and the balance error (W_ext + E_0 - all the others) relative
        to the largest of |W_ext| + E_0 and stored + kinetic + dissipated seen so far."""
        return self._energies(self._totals())

    def history_totals(self) -> dict:
        """``energies()`` and ``broken_bonds`` (int) of the current state, from one launch
        (Verlet.totals): what a history row samples."""
        t = self._totals()
        return {**self._energies(t), "broken_bonds": int(t["broken_bonds"])}

    def _energies(self, t) -> dict:
        kinetic, stored = t["kinetic"], t["stored"]
        out = kinetic + stored + t["plastic"] + t["fracture"] + t["damping"]
        e0 = self._initial_energy if self._initial_energy is not None else kinetic + stored
        inp = t["external"] + e0
        # relative to the largest energy the run has held so far; energies below a
        # billionth of the body's elastic energy at the yield strain are round-off
        m = self.material
        floor = 1e-9 * 0.5 * m.E * min(m.eps_y, 1.0) ** 2 * self.cal.area.sum() * m.thickness
        self._energy_scale = max(self._energy_scale, abs(t["external"]) + abs(e0),
                                 out, floor)
        scale = self._energy_scale
        return {"kinetic": kinetic, "stored": stored, "plastic": t["plastic"],
                "fracture": t["fracture"], "damping": t["damping"], "external": t["external"],
                "balance_error": (inp - out) / scale}

    def bond_states(self) -> dict:
        """eps_p (m,3), bond_alive (m,3) bool, corner_alive (m,3) bool."""
        runtime.check(self.epoch)
        alive = self.state.alive.to_numpy()
        NB = self.cell.NB
        bits = (alive[:, None] >> np.arange(NB + self.cell.NC)) & 1
        return {"eps_p": self.state.eps_p.to_numpy().astype(np.float64),
                "bond_alive": bits[:, :NB].astype(bool), "corner_alive": bits[:, NB:].astype(bool)}

    def broken_bonds(self) -> int:
        """Number of broken bonds (each cell owns its bonds, so a mesh edge counts twice),
        from the alive bits; a history row takes the same count from Verlet.totals, which
        also sums every cell's energies."""
        return int((~self.bond_states()["bond_alive"]).sum())

    def softening(self) -> np.ndarray:
        """Per-cell softening damage D (m,) [-] of regularization "cell": 0 until the cell's
        largest principal strain passes kappa0, 1 once it has failed (zeros otherwise)."""
        runtime.check(self.epoch)
        if not self.cell_softening:
            return np.zeros(self.n_cells)
        from .reference import softening_factor
        alive = self.state.alive.to_numpy()
        kap = self.state.kappa.to_numpy().astype(np.float64)
        kf = self.state.kappa_f.to_numpy().astype(np.float64)
        c = self.cal
        d = np.where(alive & self.cell.softening_bit != 0,
                     1.0 - softening_factor(kap, kf, c.kappa0, c.s0), 0.0)
        return np.where(alive & self.cell.bond_mask == 0, 1.0, d)

    def damage(self) -> np.ndarray:
        """Per-cell damage (m,) [-]: the fraction of the cell's bonds that are broken, or
        its softening damage D where that is larger (regularization "cell")."""
        broken = (~self.bond_states()["bond_alive"]).mean(axis=1)
        return np.maximum(broken, self.softening()) if self.cell_softening else broken

    # -- looking at it (ti_swdvib.render / ti_swdvib.frames) -----------------------------
    def render(self, path=None, field=None, width=1280, height=720, magnify=10.0, **kw):
        """The picture (H, W, 3) uint8 of the current state; also a PNG at ``path`` if given.
        ``field`` None: two panels, damage (plastic strain without fracture) and max
        principal stress; a field name (damage, plastic, stress, displacement): that field
        alone. ``kw``: Renderer options."""
        from .frames import SceneFrames, panel_fields
        from .atomic import write_image
        from .render import sim_render
        if field is not None:
            return sim_render(self, None if path is None else str(path), field=field,
                              width=width, height=height, magnify=magnify, caption=self._line(),
                              **kw)
        img = SceneFrames(self, width, height, title="Simulation", curve=False,
                          fields=panel_fields(self), magnify=magnify, autorange="frame",
                          **kw).frame(caption=self._line())
        if path is not None:
            write_image(path, img)
        return img

    def _repr_png_(self):
        from .frames import png_bytes
        return png_bytes(self.render())

    def _line(self) -> str:
        s = f"{self.n_cells} cells, step {self.n_steps}, t = {self.time * 1e3:.4g} ms"
        if self.effects.fracture:
            s += f", broken bonds {self.broken_bonds()}"
        return s

    def __repr__(self):
        try:
            line = self._line()
        except Exception:  # noqa: BLE001 - a repr must not fail
            line = f"{self.n_cells} cells"
        return (f"Simulation({line}, effects={'+'.join(self.effects.names) or 'bonds'}, "
                f"{self.precision} on {self.arch})")


def _hash(points, cells) -> bytes:
    import hashlib
    h = hashlib.sha256(np.ascontiguousarray(points, np.float64).tobytes())
    h.update(np.ascontiguousarray(cells, np.int64).tobytes())
    return h.digest()


def _incidence(cells, n):
    flat = cells.ravel()
    order = np.argsort(flat, kind="stable")
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=offsets[1:])
    return offsets, order
