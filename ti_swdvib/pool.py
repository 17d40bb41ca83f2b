"""Compiled passes shared by the simulations of a process.

Taichi compiles a kernel for the fields it reads, so a pass bound to one simulation's
fields would compile again for the next simulation (2-4 s each on a CPU). Instead the
fields live in slots: a slot holds Model and State fields at a capacity (nodes, cells)
together with the ForcePass and Verlet compiled for them, for one effect set, cell
softening or not, precision, cell type and assembly. A Simulation leases a slot whose
capacity fits its mesh; the loops run over the mesh's own counts and the material
constants are data (ForcePass.set_law), so a later Simulation with another mesh and
material reuses the compiled passes. A slot is free again once nothing holds its lease
(the Simulation and the views of its fields are gone), and slots a larger one replaces
are destroyed, so memory stays bounded however many simulations a process builds.
"""
from __future__ import annotations

import gc
import weakref

from . import runtime
from .state import Model, State, counts

#: a slot up to this capacity serves any smaller mesh; a larger slot serves meshes of at
#: least 1/REUSE_RATIO of it (its memory would be mostly idle)
REUSE_FLOOR = 1 << 16
REUSE_RATIO = 8
#: smallest capacity (cells, nodes) a slot is made with: REUSE_FLOOR, the one capacity of
#: every mesh up to 65,536 cells and nodes (every scene's default, the tests', a refinement
#: sequence's first levels). The compiled passes hold the fields' sizes, so each capacity
#: compiles (and caches) its own kernels; with one, those meshes compile once. Reads,
#: writes and resets move only the entries a mesh uses, so a small mesh in a large slot
#: costs memory (~28 MB a 2D slot in f64), not time.
MIN_CAPACITY = REUSE_FLOOR

_slots: list = []
_stats = {"made": 0, "reused": 0, "destroyed": 0}


class Lease:
    """A simulation's hold on a slot: the slot is free once no lease object is alive."""

    __slots__ = ("slot", "__weakref__")

    def __init__(self, slot):
        self.slot = slot


class Slot:
    """Fields at a capacity and the passes compiled for them (see the module docstring)."""

    def __init__(self, key, cell, capacity_nodes, capacity_cells, effects, cell_softening,
                 real, assembly, cell_flow=False, onset_correction=False, lanes=0):
        from .integrator import Verlet
        from .physics.forces import ForcePass

        self.key, self.cell = key, cell
        self.capacity_nodes, self.capacity_cells = capacity_nodes, capacity_cells
        self.lanes = lanes
        capacity = counts(cell, capacity_nodes, capacity_cells, lanes)
        self.model = Model(cell, capacity, real, effects, onset_correction, lanes)
        self.state = State(cell, capacity, real, cell_softening, cell_flow, lanes)
        self.forces = ForcePass(cell, self.model, self.state, effects, cell_softening, real,
                                assembly, cell_flow, onset_correction, lanes)
        self.integrator = Verlet(cell, self.model, self.state, self.forces, effects.damping,
                                 real)
        self.extras: dict = {}
        self._lease = None

    def free(self) -> bool:
        return self._lease is None or self._lease() is None

    def fits(self, n: int, m: int) -> bool:
        def ok(cap, need):
            return need <= cap and (cap <= REUSE_FLOOR or cap <= REUSE_RATIO * need)
        return ok(self.capacity_nodes, n) and ok(self.capacity_cells, m)

    def take(self) -> Lease:
        lease = Lease(self)
        self._lease = weakref.ref(lease)
        return lease

    def extra(self, key, make):
        """A pass of another module bound to this slot's fields (compiled once per slot):
        ``make(slot)`` builds it the first time."""
        p = self.extras.get(key)
        if p is None:
            p = self.extras[key] = make(self)
        return p

    def destroy(self):
        for x in list(self.extras.values()):
            if hasattr(x, "destroy"):
                x.destroy()
        self.extras.clear()
        for fs in (self.model, self.state, self.forces.params, self.integrator.buffers):
            fs.destroy()
        _stats["destroyed"] += 1


def _capacity(need: int) -> int:
    cap = MIN_CAPACITY
    while cap < need:
        cap *= 2
    return cap


def acquire(cell, n: int, m: int, effects, cell_softening: bool, precision: str, real,
            assembly: str, cell_flow: bool = False, onset_correction: bool = False) -> Lease:
    """A lease on a free slot for a mesh of n nodes and m cells (made if none fits);
    cell_flow: the cells yield as a whole (physics/flow.py), with cell softening;
    onset_correction: their criteria read the strain through Model.onset (onset
    "corrected", triangles with cell softening)."""
    epoch = runtime.epoch()
    # a new Taichi runtime (another arch or precision) has dropped every field
    _slots[:] = [s for s in _slots if s.key[0] == epoch]
    cell_flow = bool(cell_flow) and bool(cell_softening)
    onset_correction = bool(onset_correction) and bool(cell_softening)
    # cells a block of the cell pass (runtime.cell_lanes); the atomic assembly adds each
    # cell's forces to its nodes, one cell at a time
    lanes = 0 if assembly == "atomic" else runtime.cell_lanes(cell.dim, precision,
                                                              runtime.current_arch())
    key = (epoch, cell.name, precision, effects, bool(cell_softening), assembly, cell_flow,
           onset_correction, lanes)

    def candidates():
        return [s for s in _slots if s.key == key and s.free() and s.fits(n, m)]

    found = candidates()
    if not found:
        gc.collect()  # simulations caught in reference cycles hold their leases
        found = candidates()
    if found:
        slot = min(found, key=lambda s: (s.capacity_cells, s.capacity_nodes))
        _stats["reused"] += 1
        return slot.take()
    cap_n, cap_m = _capacity(n), _capacity(m)
    # free slots of this key that the new one covers would never be chosen again
    for s in [s for s in _slots if s.key == key and s.free()
              and s.capacity_nodes <= cap_n and s.capacity_cells <= cap_m]:
        s.destroy()
        _slots.remove(s)
    slot = Slot(key, cell, cap_n, cap_m, effects, cell_softening, real, assembly, cell_flow,
                onset_correction, lanes)
    _slots.append(slot)
    _stats["made"] += 1
    return slot.take()


def clear():
    """Destroy every free slot (the next simulation of each kind compiles afresh)."""
    gc.collect()
    for s in [s for s in _slots if s.free()]:
        s.destroy()
        _slots.remove(s)


def slots() -> list:
    """(key, capacity nodes, capacity cells, free) of each slot in this process; key is
    (runtime epoch, cell type, precision, effects, cell softening, assembly)."""
    return [(s.key, s.capacity_nodes, s.capacity_cells, s.free()) for s in _slots]


def stats() -> dict:
    """Slots made, reused and destroyed in this process, and how many exist now."""
    return dict(_stats, slots=len(_slots))
