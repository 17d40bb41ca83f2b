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

from .cells import bond_projections


def onset_stored(points, cells, onset) -> np.ndarray:
    """(m, S, S) what Model.onset holds for the cells' A^-1 (``onset``, Calibration.onset):
    a triangle's A^-1 T^-1 (its criteria read its strain from its bonds' Green strains,
    forces._corrected_from_bonds; composed in f64), a tetrahedron's A^-1; f32 at any
    precision."""
    onset = np.asarray(onset, float)
    if onset.shape[-1] == 3:
        onset = onset @ np.linalg.inv(bond_projections(np.asarray(points)[cells]))
    return onset.astype(np.float32)


def onset_applied(points, cells, onset) -> np.ndarray:
    """(m, S, S) f64: the A^-1 the passes apply, onset_stored's with a triangle's T^-1 taken
    back out (what the numpy reference must read to match them to rounding)."""
    M = onset_stored(points, cells, onset).astype(float)
    if M.shape[-1] == 3:
        M = M @ bond_projections(np.asarray(points)[cells])
    return M


#: most boundary groups (each with its own load path) a simulation may have
MAX_GROUPS = 8
FREE, PRESCRIBED = 0, 1
#: stands for "never" (eps_f, eps_b or eps_theta = inf) in the kernels: fast-math code may
#: assume no infinities, and 1e30 is finite in f32 and far beyond any strain
NEVER = 1e30


def finite(x):
    """x with inf replaced by NEVER (a float or an array)."""
    return np.minimum(x, NEVER) if isinstance(x, np.ndarray) else min(float(x), NEVER)


CELL_CONSTANTS = ("dim", "NV", "NB", "NC", "NL", "bond_nodes", "corner_nodes", "corner_bonds",
                  "all_alive", "softening_bit")


class FieldSet:
    """Taichi fields of one capacity in an SNode tree of their own, so they can be freed.

    Each field is sized for a capacity (nodes, cells, ...) and the mesh in it uses the first
    ``count`` entries: a later mesh reuses the fields, and the kernels compiled for them,
    whatever its size up to the capacity (runtime counts bound the loops). ``sizes`` maps
    each field to its size kind ("node", "cell", "corner", "entry", "offset", "one").
    """

    def __init__(self, capacity: dict):
        self.capacity = dict(capacity)
        self.sizes: dict = {}
        self.fields: dict = {}
        self._fb = ti.FieldsBuilder()
        self._tree = None

    def add(self, name, dtype, kind, width=None):
        f = ti.Vector.field(width, dtype) if width else ti.field(dtype)
        cap = self.capacity[kind]
        if isinstance(cap, tuple):  # a table
            self._fb.dense(ti.ij, cap).place(f)
        else:
            self._fb.dense(ti.i, max(int(cap), 1)).place(f)
        self.fields[name] = f
        self.sizes[name] = kind
        setattr(self, name, f)
        return f

    def finalize(self):
        self._tree = self._fb.finalize()
        self._fb = None
        self._fill_kernels = {}
        self._copy_kernels = {}

    def _copier(self, kind: str, names=None):
        """(names, kernel): a read or write kernel over the set's 1D fields ``names`` (in
        the set's order; None: all of them), made once per set, direction and names
        (_set_copy_kernel). A kernel's load from Taichi's cache grows with its fields (one
        loop each), and reads take a field or two at a time (u and f for a history row),
        so a read takes a kernel of the fields it names; writes set all of a set's fields
        at once (Model.load, checkpoints), so every write takes the set's one kernel
        (docs/measurements.md)."""
        key = (kind, None if names is None else frozenset(names))
        k = self._copy_kernels.get(key)
        if k is None:
            order = tuple(n for n, f in self.fields.items() if len(f.shape) == 1
                          and (names is None or n in key[1]))
            k = self._copy_kernels[key] = (
                order, _set_copy_kernel(kind, tuple(self.fields[n] for n in order)))
        return k

    def read(self, names, counts) -> dict:
        """{name: the first counts[kind] entries of field ``name``} (numpy, the field's
        dtype) for the 1D fields ``names``, in one launch (one per COPY_CHUNK values) of
        a kernel of those fields (_copier)."""
        order, kernel = self._copier("read", names)
        rows_of = {n: min(int(counts[self.sizes[n]]), self.fields[n].shape[0]) for n in names}
        out = {}
        for group in _chunks(order, self.fields, rows_of):
            offs, rows, spans = _spans(order, self.fields, group, rows_of)
            buf = np.empty(max(sum(r * w for _, r, w in spans.values()), 1), np.float64)
            kernel(buf, offs, rows)
            for n in group:
                f = self.fields[n]
                p, r, w = spans[n]
                a = buf[p:p + r * w]
                out[n] = (a.reshape(r, w) if hasattr(f, "n") else a).astype(_np_of(f.dtype))
        return {n: out[n] for n in names}

    def write(self, arrays: dict, counts) -> None:
        """Write each array of ``arrays`` (name -> (count, [width]) array) into the first
        entries of its 1D field, in one launch (one per COPY_CHUNK values; they go through
        float64, exact for the fields' f32, f64 and i32)."""
        order, kernel = self._copier("write")
        for n, a in arrays.items():
            f = self.fields[n]
            want = (int(counts[self.sizes[n]]),) + ((f.n,) if hasattr(f, "n") else ())
            if np.shape(a) != want:
                raise ValueError(f"{n}: expected an array of shape {want}, got {np.shape(a)}")
        rows_of = {n: np.shape(a)[0] for n, a in arrays.items()}
        for group in _chunks(order, self.fields, rows_of):
            offs, rows, spans = _spans(order, self.fields, group, rows_of)
            buf = np.concatenate([np.asarray(arrays[n], np.float64).ravel() for n in order
                                  if n in spans] + [np.zeros(1)])
            kernel(buf, offs, rows)

    def fill(self, names, values=None, counts=None):
        """Fill the fields ``names`` with ``values`` (a number per field, default 0) in one
        launch: one kernel per FieldSet and set of names, where Taichi's own ``field.fill``
        compiles a kernel per field (~10 ms each to materialise and load, per pooled slot).
        ``counts`` (size kind -> entries, as ``counts()`` gives them): only the entries a
        mesh uses; default the whole capacity."""
        names = tuple(names)
        kernel = self._fill_kernels.get(names)
        if kernel is None:
            kernel = self._fill_kernels[names] = _fill_kernel(tuple(self.fields[n] for n in names))
        v = np.zeros(len(names)) if values is None else np.asarray(values, np.float64)
        rows = [self.fields[n].shape[0] if counts is None else
                min(int(counts[self.sizes[n]]), self.fields[n].shape[0]) for n in names]
        kernel(v, np.asarray(rows, np.int32))

    def destroy(self):
        """Free the fields' memory (kernels compiled for them must not run again)."""
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None


class Model(FieldSet):
    """What does not change while a simulation runs (loaded once from numpy).

    Fields of an effect that is not simulated are not allocated (eps_f without fracture,
    theta0 and lam without angles): the compiled passes cannot read them.
    ``n_nodes[0]`` and ``n_cells[0]`` hold the size of the mesh loaded.
    """

    def __init__(self, cell, capacity: dict, real, effects, onset_correction: bool = False,
                 lanes: int = 0):
        super().__init__(capacity)
        d, NV, NB, NC = cell.dim, cell.NV, cell.NB, cell.NC
        self.NL = cell.NL
        self.cell, self.lanes = cell, int(lanes)
        self.add("n_nodes", ti.i32, "one")              # nodes of the mesh loaded
        self.add("n_cells", ti.i32, "one")              # cells of the mesh loaded
        self.add("X", real, "node", d)                  # reference position [m]
        self.add("mass", real, "node")                  # lumped mass [kg]
        self.add("inv_mass", real, "node")              # 1/mass [1/kg]
        self.add("cell_nodes", ti.i32, "cell", NV)
        self.add("l0", real, "cell", NB)                # bond reference length [m]
        self.add("k", real, "cell", NB)                 # bond stiffness [N/m]
        if effects.fracture:
            self.add("eps_f", real, "cell", NB)         # bond failure strain [-]
        if onset_correction:
            # A^-1 of the lattice's strain concentration (Calibration.onset), row-major;
            # of a triangle A^-1 T^-1 (load: its criteria read it from its bonds' strains).
            # f32 at any precision: the solve gives A to ~2e-4 (concentration.TOLERANCE),
            # f32 rounds it to 6e-8, and f64 runs move 36 B a cell-step less
            S = 3 if d == 2 else 6
            self.add("onset", ti.f32, "cell", S * S)
        if effects.angles:
            self.add("theta0", real, "cell", NC)        # corner reference angle [rad]
            # corner stiffness [J/rad^2]: per corner (NL = NC) or per cell (NL = 1)
            self.add("lam", real, "cell", cell.NL if cell.NL > 1 else None)
        self.add("node_offsets", ti.i32, "offset")      # CSR of cell corners at each node
        self.add("node_entries", ti.i32, "entry")       # their cell_f slots (force_slot)
        # boundary masks: per node and component FREE or PRESCRIBED; a prescribed component
        # follows u = base + direction * path_value[group]
        self.add("bc_kind", ti.i32, "node", d)
        self.add("bc_group", ti.i32, "node", d)         # group of each prescribed component
        self.add("bc_base", real, "node", d)
        self.add("bc_dir", real, "node", d)
        self.finalize()

    def load(self, points, cells, cal, incidence, real, counts):
        """Write a mesh and its calibration into the fields (padded to the capacity)."""
        npr = _np_of(real)
        self.n_nodes[0], self.n_cells[0] = len(points), len(cells)
        offsets, entries = incidence
        # in the fields' own dtypes: the write goes through float64, exactly
        arrays = {"X": points.astype(npr), "mass": cal.node_mass.astype(npr),
                  "inv_mass": (1.0 / cal.node_mass).astype(npr),
                  "cell_nodes": cells.astype(np.int32), "l0": cal.l0.astype(npr),
                  "k": cal.k.astype(npr), "node_offsets": offsets.astype(np.int32),
                  "node_entries": self.slots_of(entries)}
        if "eps_f" in self.fields:
            arrays["eps_f"] = finite(cal.eps_f).astype(npr)
        if "onset" in self.fields:
            S = cal.onset.shape[-1]
            arrays["onset"] = onset_stored(points, cells, cal.onset).reshape(len(cells), S * S)
        if "theta0" in self.fields:
            arrays["theta0"] = cal.theta0.astype(npr)
            lam = np.asarray(cal.lam)
            if self.NL > 1 and lam.ndim == 1:  # a calibration per cell, fields per corner
                lam = np.repeat(lam[:, None], self.NL, axis=1)
            arrays["lam"] = lam.astype(npr)
        self.write(arrays, counts)
        self.fill(("bc_kind", "bc_group", "bc_base", "bc_dir"), counts=counts)  # FREE

    def slots_of(self, entries) -> np.ndarray:
        """The cell_f slots (force_slot) of incidence entries c NV + a (int32)."""
        e = np.asarray(entries, np.int64)
        return force_slot(self.cell, self.lanes, e // self.cell.NV, e % self.cell.NV
                          ).astype(np.int32)


class State(FieldSet):
    """What evolves: node kinematics and forces, bond plastic strains, alive masks,
    and the per-node / per-cell energy accumulators (f64, summed in numpy so totals are
    reproducible)."""

    #: fields a checkpoint holds, in order (plus kappa, kappa_f, w0 with cell softening);
    #: not cell_f, which every step's cell pass writes before its gather reads it, and whose
    #: layout depends on the blocks (force_slot): a checkpoint resumes with them on or off
    CHECKPOINT_FIELDS = ("u", "v", "f", "eps_p", "alive", "released", "w_ext", "w_damp")

    def __init__(self, cell, capacity: dict, real, cell_softening: bool = False,
                 cell_flow: bool = False, lanes: int = 0):
        super().__init__(capacity)
        d, NB = cell.dim, cell.NB
        self.add("u", real, "node", d)                  # displacement [m]
        self.add("v", real, "node", d)                  # velocity at the half step [m/s]
        self.add("f", real, "node", d)                  # internal force -dW/dx [N]
        self.add("eps_p", real, "cell", NB)             # bond plastic strain [-]
        self.add("alive", ti.i32, "cell")               # bits: bonds, then corners
        # per cell-corner force [N]: a corner an entry, or a block of cells (force_slot)
        if lanes:
            self.add("cell_f", real, "block", (cell.NV * d + 1) * lanes)
        else:
            self.add("cell_f", real, "corner", d)
        self.add("released", ti.f64, "cell")            # energy of failed corners [J]
        self.add("w_ext", ti.f64, "node")               # work of prescribed nodes [J]
        self.add("w_damp", ti.f64, "node")              # work of damping [J]
        self.add("cell_energy", ti.f64, "cell", 3)      # stored, plastic, fracture [J]
        self.add("bad", ti.i32, "one")                  # first non-finite node, or -1
        self.checkpoint_fields = self.CHECKPOINT_FIELDS
        if cell_softening:
            # largest principal strain a softening cell has reached, and where it fails
            self.add("kappa", real, "cell")             # [-]
            self.add("kappa_f", real, "cell")           # [-]
            # undamaged elastic energy of a softening cell at the last step [J]: the
            # dissipation of a step is the mean of its two ends times the growth of D
            self.add("w0", real, "cell")
            self.checkpoint_fields += ("kappa", "kappa_f", "w0")
        if cell_softening and cell_flow:
            # cell plastic flow (physics/flow.py): its hardening variable and plastic work
            self.add("gamma_p", real, "cell")           # [-]
            self.add("w_plastic", ti.f64, "cell")       # [J]
            self.checkpoint_fields += ("gamma_p", "w_plastic")
        self.finalize()
        self.all_alive = cell.all_alive

    def reset(self, counts=None):
        """Every field to its initial value (alive: all bonds and corners), over the
        entries of ``counts`` (default the whole capacity)."""
        names = tuple(self.fields)
        self.fill(names, [self.all_alive if name == "alive" else 0 for name in names], counts)


class FieldView:
    """A field as the mesh in it sees it: the first ``count`` entries of a pooled field.
    ``to_numpy`` / ``from_numpy`` / ``fill`` / indexing, like a Taichi field of that size."""

    def __init__(self, field, count: int, owner=None, fieldset=None, name=None):
        self.field, self.count = field, int(count)
        self._owner = owner  # keeps the fields' lease alive while the view is in use
        # the FieldSet that holds the field (its one copy kernel), or None: a kernel of
        # the field's own (_field_copier)
        self._set, self._name = fieldset, name

    @property
    def shape(self):
        return (self.count,)

    def to_numpy(self):
        f = self.field
        if len(f.shape) != 1 or f.shape[0] == self.count:
            return f.to_numpy()
        return self._fieldset().read((self._name,), {self._kind: self.count})[self._name]

    @property
    def _kind(self):
        return self._set.sizes[self._name] if self._set is not None else "field"

    def _fieldset(self):
        return self._set if self._set is not None else _field_copier(self.field)

    def from_numpy(self, arr):
        arr = np.asarray(arr)
        if arr.shape[:1] != (self.count,):
            raise ValueError(f"expected {self.count} rows, got an array of shape {arr.shape}")
        f = self.field
        if len(f.shape) != 1 or f.shape[0] == self.count:
            f.from_numpy(np.ascontiguousarray(arr))
        elif self.count:  # the tail past the mesh is never read
            want = (self.count,) + ((f.n,) if hasattr(f, "n") else ())
            if arr.shape != want:
                raise ValueError(f"expected an array of shape {want}, got {arr.shape}")
            self._fieldset().write({self._name: arr.astype(_np_of(f.dtype), copy=False)},
                                   {self._kind: self.count})

    def fill(self, value):
        self.field.fill(value)

    def __getitem__(self, i):
        return self.field[self._index(i)]

    def __setitem__(self, i, value):
        self.field[self._index(i)] = value

    def _index(self, i):
        i = int(i)
        if not -self.count <= i < self.count:
            raise IndexError(f"index {i} out of range for {self.count} entries")
        return i % self.count

    def __len__(self):
        return self.count


class Sized:
    """The fields of a FieldSet (Model or State) cut to one mesh's counts, as attributes
    (``sim.state.u.to_numpy()`` is (n, dim)); checkpoints read and write through it."""

    def __init__(self, fieldset: FieldSet, counts: dict, owner=None):
        self._set, self._counts, self._owner = fieldset, dict(counts), owner

    def __getattr__(self, name):
        fs = self.__dict__.get("_set")
        if fs is None or name not in fs.fields:
            raise AttributeError(name)
        return FieldView(fs.fields[name], self._counts[fs.sizes[name]], self._owner, fs, name)

    @property
    def checkpoint_fields(self):
        return self._set.checkpoint_fields

    def to_numpy(self) -> dict:
        """The checkpoint fields cut to the mesh, in one launch."""
        return self._set.read(self.checkpoint_fields, self._counts)

    def from_numpy(self, arrays: dict):
        for name in self.checkpoint_fields:
            getattr(self, name).from_numpy(arrays[name])


def _fill_kernel(fields):
    """A kernel filling each of ``fields`` with its value of a float64 array (exact for the
    alive bits: below 2^53)."""

    def fill(values, rows):
        for q in ti.static(range(len(fields))):
            for i in range(rows[q]):
                fields[q][i] = ti.cast(values[q], fields[q].dtype)

    # set here, not in the signature: this module's annotations are strings
    fill.__annotations__ = {"values": ti.types.ndarray(dtype=ti.f64, ndim=1),
                            "rows": ti.types.ndarray(dtype=ti.i32, ndim=1)}
    return ti.kernel(fill)


def _set_copy_kernel(kind: str, fields):
    """The "read" or "write" kernel of 1D ``fields`` (a FieldSet's): field q's first
    rows[q] entries to / from a float64 buffer at offset offs[q] (row-major, width n), each
    field a loop of its own, serial on a CPU (rows[q] = 0 skips it). One kernel, loaded
    once, for every copy of a set's fields, where one instantiation per field cost a cache
    load each (~15-55 ms, 27 of them in a rock_tension run). Float64 holds the fields' f32,
    f64 and i32 values exactly."""
    from . import runtime

    reading = kind == "read"
    # a field with no rows to copy would still pay a parallel loop's hand-over
    serial = runtime.serial_small_loops()

    def copy(buf, offs, rows):
        for q in ti.static(range(len(fields))):
            f = ti.static(fields[q])
            ti.loop_config(serialize=serial)
            for i in range(rows[q]):
                if ti.static(hasattr(f, "n")):
                    base = offs[q] + ti.cast(i, ti.i64) * f.n
                    # in runs of at most 32 (Taichi warns of longer unrolled loops; the
                    # onset correction of a tetrahedron has 36 entries)
                    for lo in ti.static(range(0, f.n, 32)):
                        for c in ti.static(range(lo, min(lo + 32, f.n))):
                            if ti.static(reading):
                                buf[base + c] = ti.cast(f[i][c], ti.f64)
                            else:
                                f[i][c] = ti.cast(buf[base + c], f.dtype)
                elif ti.static(reading):
                    buf[offs[q] + i] = ti.cast(f[i], ti.f64)
                else:
                    f[i] = ti.cast(buf[offs[q] + i], f.dtype)

    # set here, not in the signature: this module's annotations are strings
    copy.__annotations__ = {"buf": ti.types.ndarray(dtype=ti.f64, ndim=1),
                            "offs": ti.types.ndarray(dtype=ti.i64, ndim=1),
                            "rows": ti.types.ndarray(dtype=ti.i32, ndim=1)}
    return ti.kernel(copy)


#: most float64 values one copy launch packs (64 MB): a larger copy takes several launches
#: of the same kernel, so loading a mesh of millions of cells needs no buffer of all its fields
COPY_CHUNK = 1 << 23


def _chunks(order, fields, rows_of):
    """The fields of ``rows_of`` (name -> rows) in ``order``, in groups of at most
    COPY_CHUNK values (a larger field alone)."""
    groups, group, size = [], set(), 0
    for n in order:
        if n not in rows_of:
            continue
        f = fields[n]
        v = int(rows_of[n]) * (f.n if hasattr(f, "n") else 1)
        if group and size + v > COPY_CHUNK:
            groups.append(group)
            group, size = set(), 0
        group.add(n)
        size += v
    if group:
        groups.append(group)
    return groups


def _spans(order, fields, chosen, rows_of):
    """(offs, rows, {name: (offset, rows, width)}) of the fields ``chosen`` among ``order``
    packed one after the other in a float64 buffer."""
    offs = np.zeros(len(order), np.int64)
    rows = np.zeros(len(order), np.int32)
    spans, pos = {}, 0
    for q, n in enumerate(order):
        if n in chosen:
            f = fields[n]
            r = min(int(rows_of[n]), f.shape[0])
            w = f.n if hasattr(f, "n") else 1
            offs[q], rows[q] = pos, r
            spans[n] = (pos, r, w)
            pos += r * w
    return offs, rows, spans


class _OneField:
    """A lone field (not a FieldSet's: a render or stress pass buffer) as a one-field set,
    for FieldView."""

    def __init__(self, field):
        self.fields = {None: field}
        self.sizes = {None: "field"}
        self._copy_kernels = {}

    _copier = FieldSet._copier
    read = FieldSet.read
    write = FieldSet.write


_LONE: dict = {}


def _field_copier(field) -> _OneField:
    """The one-field set of a lone field, made once per field and Taichi runtime."""
    from . import runtime
    epoch = runtime.epoch()
    if _LONE.get("epoch") != epoch:
        _LONE.clear()
        _LONE["epoch"] = epoch
    key = id(field)
    got = _LONE.get(key)
    if got is None or got[0] is not field:
        got = _LONE[key] = (field, _OneField(field))
    return got[1]


def counts(cell, n: int, m: int, lanes: int = 0) -> dict:
    """The entries of each size kind a mesh of n nodes and m cells uses (``lanes``: cells a
    block of the cell pass, force_slot)."""
    return {"node": n, "cell": m, "corner": m * cell.NV, "entry": m * cell.NV,
            "block": -(-m // lanes) if lanes else 0, "offset": n + 1, "one": 1}


def force_slot(cell, lanes: int, c, a):
    """Where cell_f holds the force of cell c on its node a (numpy or int indices). Without
    lanes, the vector cell_f[c NV + a]. With lanes L, cell_f holds a block of L cells an
    entry, each node's components of the L cells side by side (the consecutive stores
    that let LLVM vectorise the block, runtime.cell_lanes): the x component at flat index
    (c // L) W + a dim L + c % L of the entries' W = (NV dim + 1) L values, component d L
    further on (the last L: the cells' slacks, ForcePass._elastic_block)."""
    if not lanes:
        return c * cell.NV + a
    return (c // lanes) * ((cell.NV * cell.dim + 1) * lanes) + a * cell.dim * lanes + c % lanes


def _np_of(dtype):
    """The numpy dtype of a field's Taichi dtype."""
    for t, n in ((ti.f64, np.float64), (ti.f32, np.float32), (ti.i32, np.int32),
                 (ti.i64, np.int64), (ti.u32, np.uint32), (ti.u64, np.uint64)):
        if dtype == t:
            return n
    raise TypeError(f"no numpy dtype for {dtype}")


def bind_fields(obj, cell, *sources):
    """Make the cell type's constants and the fields of ``sources`` (FieldSets) attributes
    of a data-oriented pass, so its kernels read them as ``self.name`` (Taichi cannot bind
    plain objects in kernels)."""
    for name in CELL_CONSTANTS:
        setattr(obj, name, getattr(cell, name))
    for src in sources:
        for name, value in src.fields.items():
            if hasattr(obj, name) and getattr(obj, name) is not value:
                raise AttributeError(f"field name clash: {name}")
            setattr(obj, name, value)
