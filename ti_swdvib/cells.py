"""Cell types: the local numbering of a cell that the kernels, the numpy reference, the
outputs and the renderer take their shape from.

Only the triangle (2D) is implemented; a tetrahedron is another CellType (NV 4, NB 6,
NC 12), not another code path through the passes.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CellType:
    """A cell's local numbering.

    bond_nodes    (i, j) local nodes of each bond
    corner_nodes  (I, J, K) of each corner: the angle at I between edges I->J and I->K
    corner_bonds  the bonds (I-J, K-I) of each corner
    export_name   meshio's name for the cell (VTU / XDMF output)
    """

    name: str
    dim: int
    bond_nodes: tuple
    corner_nodes: tuple
    corner_bonds: tuple
    export_name: str

    @property
    def NV(self) -> int:
        """nodes per cell"""
        return self.dim + 1

    @property
    def NB(self) -> int:
        """bonds per cell"""
        return len(self.bond_nodes)

    @property
    def NC(self) -> int:
        """corner angles per cell"""
        return len(self.corner_nodes)

    @property
    def all_alive(self) -> int:
        """``alive`` bit mask of an intact cell: bit e for bond e, bit NB + i for corner i"""
        return (1 << (self.NB + self.NC)) - 1

    @property
    def bond_mask(self) -> int:
        """the bond bits of ``alive``"""
        return (1 << self.NB) - 1

    @property
    def softening_bit(self) -> int:
        """set once a cell has started to soften (regularization "cell"); not in all_alive"""
        return 1 << (self.NB + self.NC)


#: counter-clockwise nodes 0, 1, 2; bond e joins e and (e+1) % 3; corner i at node i between
#: a = x[i+1] - x[i] and b = x[i+2] - x[i], its bonds e = i and e = (i+2) % 3
TRIANGLE = CellType(
    name="triangle", dim=2,
    bond_nodes=((0, 1), (1, 2), (2, 0)),
    corner_nodes=((0, 1, 2), (1, 2, 0), (2, 0, 1)),
    corner_bonds=((0, 2), (1, 0), (2, 1)),
    export_name="triangle",
)

CELL_TYPES = {2: TRIANGLE}


def for_dim(dim: int) -> CellType:
    """The cell type of a mesh with ``dim`` coordinates per node."""
    if dim not in CELL_TYPES:
        raise NotImplementedError("only triangle cells (2D) are implemented")
    return CELL_TYPES[dim]
