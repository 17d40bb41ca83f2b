"""Cell types: the local numbering of a cell that the kernels, the numpy reference, the
outputs and the renderer take their shape from.

The triangle (2D: NV 3, NB 3, NC 3) and the tetrahedron (3D: NV 4, NB 6, NC 12) are two
tables of the same CellType, not two code paths through the passes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CellType:
    """A cell's local numbering.

    bond_nodes    (i, j) local nodes of each bond
    corner_nodes  (I, J, K) of each corner: the angle at I between edges I->J and I->K
    corner_bonds  the bonds (I-J, K-I) of each corner
    export_name   meshio's name for the cell (VTU / XDMF output)
    per_corner_stiffness  one corner stiffness lambda per corner (NL = NC: the triangle's
                  isotropic fit) or one per cell (NL = 1: the tetrahedron's calibration)
    """

    name: str
    dim: int
    bond_nodes: tuple
    corner_nodes: tuple
    corner_bonds: tuple
    export_name: str
    per_corner_stiffness: bool = False

    @property
    def NL(self) -> int:
        """Corner stiffnesses per cell (the width of the ``lam`` field)."""
        return self.NC if self.per_corner_stiffness else 1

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

    @property
    def facets(self) -> tuple:
        """The cell's boundary pieces (NV of them, NV - 1 nodes each), oriented so that the
        cell lies on their inner side: the edges (i, j) of a counter-clockwise triangle (the
        cell to the left), the faces (i, j, k) of a positive tetrahedron (normal
        (x_j - x_i) x (x_k - x_i) pointing out)."""
        if self.dim == 2:
            return self.bond_nodes
        return ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))

    @property
    def gamma_N(self) -> float:
        """gamma/N of the paper's Eq. (7) for irregular cells of this type (Zhang et al.):
        0.33 for triangles, 0.15 for tetrahedra."""
        return 0.33 if self.dim == 2 else 0.15


#: counter-clockwise nodes 0, 1, 2; bond e joins e and (e+1) % 3; corner i at node i between
#: a = x[i+1] - x[i] and b = x[i+2] - x[i], its bonds e = i and e = (i+2) % 3
TRIANGLE = CellType(
    name="triangle", dim=2,
    bond_nodes=((0, 1), (1, 2), (2, 0)),
    corner_nodes=((0, 1, 2), (1, 2, 0), (2, 0, 1)),
    corner_bonds=((0, 2), (1, 0), (2, 1)),
    export_name="triangle",
    per_corner_stiffness=True,
)



def _tet_corners():
    """The 12 corners of a tetrahedron: at each node I (in order 0..3), with the other three
    nodes o0 < o1 < o2, the angles (I, o0, o1), (I, o1, o2), (I, o2, o0)."""
    out = []
    for I in range(4):
        o = [n for n in range(4) if n != I]
        out += [(I, o[p], o[(p + 1) % 3]) for p in range(3)]
    return tuple(out)


def _bond_of(bonds, i, j) -> int:
    return next(e for e, b in enumerate(bonds) if set(b) == {i, j})


_TET_BONDS = ((0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3))
_TET_CORNERS = _tet_corners()

#: positively oriented nodes 0..3 (det[x1 - x0, x2 - x0, x3 - x0] > 0); bonds 0-2 are the
#: edges of face 012 as in the triangle, bonds 3-5 join nodes 0, 1, 2 to node 3; corner
#: c = 3 I + p sits at node I (see _tet_corners), between a = x_J - x_I and b = x_K - x_I,
#: theta = atan2(|a x b|, a . b) in [0, pi]; its bonds are those of I-J and I-K
TETRAHEDRON = CellType(
    name="tetrahedron", dim=3,
    bond_nodes=_TET_BONDS,
    corner_nodes=_TET_CORNERS,
    corner_bonds=tuple((_bond_of(_TET_BONDS, I, J), _bond_of(_TET_BONDS, I, K))
                       for I, J, K in _TET_CORNERS),
    export_name="tetra",
)

CELL_TYPES = {2: TRIANGLE, 3: TETRAHEDRON}

#: the components of a symmetric tensor in the order the passes keep them: (00, 11, 01) in
#: 2D, (00, 11, 22, 01, 02, 12) in 3D
TENSOR_PAIRS = {2: ((0, 0), (1, 1), (0, 1)),
                3: ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))}


def bond_projections(X) -> np.ndarray:
    """(m, NB, S) rows R with R . t = d_e . T . d_e / |d_e|^2 for each bond d_e of cells whose
    reference nodes are X (m, NV, dim) [m], t the S components of a symmetric tensor T
    (TENSOR_PAIRS): a bond's strain along it. A cell's NB bonds span the S = NB symmetric
    tensors, so R is invertible: T from its bonds' strains."""
    X = np.asarray(X, float)
    dim = X.shape[-1]
    rows = []
    for i, j in CELL_TYPES[dim].bond_nodes:
        d = X[:, j] - X[:, i]
        rows.append(np.stack([d[:, a] * d[:, b] * (1 if a == b else 2)
                              for a, b in TENSOR_PAIRS[dim]], -1) / (d ** 2).sum(-1)[:, None])
    return np.stack(rows, 1)


def for_dim(dim: int) -> CellType:
    """The cell type of a mesh with ``dim`` coordinates per node (2: triangle, 3: tetrahedron)."""
    if dim not in CELL_TYPES:
        raise NotImplementedError(f"no cell type for {dim}D meshes (2: triangles, 3: tetrahedra)")
    return CELL_TYPES[dim]
