"""Tests for ti_swdvib.mesh.Mesh (no gmsh needed)."""

import math
import warnings

import meshio
import numpy as np
import pytest

from ti_swdvib.errors import InputError, MeshError
from ti_swdvib.mesh import Mesh, hilbert_index, morton_index


def grid(nx=2, ny=2, size=2.0):
    """Structured mesh of [0, size]^2: nx x ny squares, each split by its / diagonal."""
    xs = np.linspace(0.0, size, nx + 1)
    ys = np.linspace(0.0, size, ny + 1)
    X, Y = np.meshgrid(xs, ys)  # node k = j * (nx + 1) + i
    pts = np.column_stack([X.ravel(), Y.ravel()])
    cells = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            b, c, d = a + 1, a + nx + 2, a + nx + 1
            cells += [[a, b, c], [a, c, d]]  # both counter-clockwise
    return pts, np.array(cells)


@pytest.fixture
def square():
    return Mesh(*grid())


# ------------------------------------------------------------- construction
def test_square_areas_and_sizes(square):
    assert square.n_nodes == 9 and square.n_cells == 8
    assert square.dim == 2 and square.nodes_per_cell == 3
    assert square.points.dtype == np.float64 and square.points.shape == (9, 2)
    assert square.points.flags.c_contiguous
    assert square.cells.dtype == np.int32 and square.cells.shape == (8, 3)
    assert square.reoriented == 0
    np.testing.assert_allclose(square.areas(), 0.5, rtol=1e-15)
    assert square.areas().sum() == pytest.approx(4.0, rel=1e-15)


def test_quality_of_right_isosceles_triangles(square):
    q = square.quality()
    assert q["min_angle_deg"] == pytest.approx(45.0, abs=1e-12)
    assert q["max_angle_deg"] == pytest.approx(90.0, abs=1e-12)
    # circumradius / (2 inradius) of a right isosceles triangle = (1 + sqrt 2) / 2
    assert q["max_aspect_ratio"] == pytest.approx((1 + math.sqrt(2)) / 2, rel=1e-12)
    assert q["mean_aspect_ratio"] == pytest.approx((1 + math.sqrt(2)) / 2, rel=1e-12)
    assert q["min_area"] == pytest.approx(0.5) and q["max_area"] == pytest.approx(0.5)
    assert (q["n_cells"], q["n_nodes"]) == (8, 9)
    assert all(type(v) in (float, int) for v in q.values())


def test_equilateral_aspect_ratio_is_one():
    m = Mesh([[0, 0], [1, 0], [0.5, math.sqrt(3) / 2]], [[0, 1, 2]])
    assert m.quality()["max_aspect_ratio"] == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(m.corner_angles(), math.pi / 3, rtol=1e-12)


def test_edge_lengths_and_angles_follow_local_numbering(square):
    p = square.points[square.cells]
    ell = square.edge_lengths()
    np.testing.assert_allclose(ell[:, 0], np.linalg.norm(p[:, 1] - p[:, 0], axis=1))
    np.testing.assert_allclose(ell[:, 1], np.linalg.norm(p[:, 2] - p[:, 1], axis=1))
    np.testing.assert_allclose(ell[:, 2], np.linalg.norm(p[:, 0] - p[:, 2], axis=1))
    ang = square.corner_angles()
    np.testing.assert_allclose(ang.sum(axis=1), math.pi, rtol=1e-14)
    # cell 0 is (0,0), (1,0), (1,1): right angle at local node 1
    np.testing.assert_allclose(ang[0], [math.pi / 4, math.pi / 2, math.pi / 4], rtol=1e-14)


def test_clockwise_cell_is_reoriented():
    pts, cells = grid()
    cells[5] = cells[5][[0, 2, 1]]
    m = Mesh(pts, cells)
    assert m.reoriented == 1
    assert np.all(m.areas() > 0)
    assert sorted(m.cells[5]) == sorted(cells[5])
    assert m.areas().sum() == pytest.approx(4.0)


def test_bbox_and_repr(square):
    lo, hi = square.bbox()
    np.testing.assert_array_equal(lo, [0, 0])
    np.testing.assert_array_equal(hi, [2, 2])
    assert "n_nodes=9" in repr(square) and "n_cells=8" in repr(square)


def test_flat_z_column_is_dropped_and_tilted_is_rejected():
    pts, cells = grid()
    m = Mesh(np.column_stack([pts, np.zeros(9)]), cells)
    assert m.points.shape == (9, 2)
    z = np.zeros(9)
    z[4] = 1e-3
    with pytest.raises(MeshError, match="x-y plane"):
        Mesh(np.column_stack([pts, z]), cells)


def test_arrays_are_read_only(square):
    with pytest.raises(ValueError):
        square.points[0, 0] = 1.0


# ------------------------------------------------------------- validation
def test_degenerate_cell_rejected():
    pts, cells = grid()
    bad = np.vstack([cells, [[0, 1, 2]]])  # three nodes on the bottom edge
    with pytest.raises(MeshError, match=r"1 degenerate cell\(s\).*first is cell 8") as exc:
        Mesh(pts, bad)
    assert str(exc.value).startswith("mesh: ") and "\n" not in str(exc.value)
    with pytest.raises(MeshError, match="degenerate"):
        Mesh(pts, np.vstack([cells, [[0, 0, 4]]]))  # repeated node


def test_duplicate_cell_rejected():
    pts, cells = grid()
    bad = np.vstack([cells, cells[3][[1, 2, 0]]])
    with pytest.raises(MeshError, match=r"1 duplicate cell\(s\).*cell 8 \(same as cell 3\)"):
        Mesh(pts, bad)


def test_duplicate_node_rejected():
    pts, cells = grid()
    pts = np.vstack([pts, pts[4] + 1e-12])
    cells = cells.copy()
    cells[0][cells[0] == 4] = 9  # use the copy so it is not just dropped as unused
    with pytest.raises(MeshError, match=r"1 pair\(s\) of coincident nodes.*nodes 4 and 9"):
        Mesh(pts, cells)


def test_near_but_distinct_nodes_accepted():
    pts, cells = grid()
    pts = np.vstack([pts, pts[4] + [1e-6, 0]])  # 1e-6 m >> 1e-9 * diagonal
    cells = cells.copy()
    cells[0][cells[0] == 4] = 9
    assert Mesh(pts, cells).n_nodes == 10


def test_unused_node_dropped_with_warning():
    pts, cells = grid()
    with_extra = np.vstack([[[5.0, 5.0]], pts])  # unused node at index 0
    with pytest.warns(UserWarning, match=r"dropped 1 node"):
        m = Mesh(with_extra, cells + 1)
    np.testing.assert_array_equal(m.points, pts)
    np.testing.assert_array_equal(m.cells, cells)


def test_other_invalid_inputs():
    pts, cells = grid()
    with pytest.raises(MeshError, match="empty"):
        Mesh(np.zeros((0, 2)), np.zeros((0, 3), dtype=int))
    with pytest.raises(MeshError, match="outside 0..8"):
        Mesh(pts, np.vstack([cells, [[0, 1, 9]]]))
    with pytest.raises(MeshError, match="degenerate"):
        Mesh(np.zeros((4, 3)), [[0, 1, 2, 3]])  # a tetrahedron of zero volume
    with pytest.raises(MeshError, match="finite"):
        Mesh(np.where(np.arange(9)[:, None] == 3, np.nan, pts), cells)
    with pytest.raises(MeshError, match="integer"):
        Mesh(pts, cells + 0.5)
    assert isinstance(MeshError("x"), InputError)


# ------------------------------------------------------------- file I/O
@pytest.mark.parametrize("suffix", [".vtu", ".msh", ".xdmf"])
def test_write_read_round_trip(tmp_path, suffix):
    if suffix == ".xdmf":
        import h5py  # noqa: F401  a test dependency: meshio's XDMF writer imports it
    pts, cells = grid(3, 2, 1.5)
    m = Mesh(pts, cells)
    path = tmp_path / f"square{suffix}"
    m.write(path)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temp file left
    back = Mesh.read(path)
    np.testing.assert_array_equal(back.points, m.points)
    np.testing.assert_array_equal(back.cells, m.cells)
    assert back.name == "square"


def test_write_unknown_format_leaves_nothing(tmp_path, square):
    with pytest.raises(MeshError, match="cannot write .*unknown mesh format"):
        square.write(tmp_path / "square.nope")
    assert list(tmp_path.iterdir()) == []


def test_write_xdmf_without_h5py_is_one_line(tmp_path, square, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "h5py", None)  # import h5py -> ModuleNotFoundError
    with pytest.raises(MeshError, match="needs the Python package 'h5py'") as exc:
        square.write(tmp_path / "square.xdmf")
    assert "\n" not in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_read_ignores_line_blocks(tmp_path):
    pts, cells = grid()
    path = tmp_path / "lines.vtu"
    meshio.write(path, meshio.Mesh(np.column_stack([pts, np.zeros(9)]),
                                   [("line", [[0, 1], [1, 2]]), ("triangle", cells)]))
    assert Mesh.read(path).n_cells == 8


def test_read_quads_rejected(tmp_path):
    path = tmp_path / "quads.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    meshio.write(path, meshio.Mesh(pts, [("quad", [[0, 1, 2, 3]]), ("triangle", [[1, 4, 5]])]))
    with pytest.raises(MeshError) as exc:
        Mesh.read(path)
    msg = str(exc.value)
    assert "quad" in msg and "only 3-node triangles" in msg and "\n" not in msg


def test_read_tetra_round_trip_and_orientation(tmp_path):
    """Tetrahedra read as a 3D mesh; a negatively oriented one is turned over."""
    path = tmp_path / "tet.vtu"
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    meshio.write(path, meshio.Mesh(pts, [("tetra", [[0, 1, 2, 3], [1, 3, 2, 4]])]))
    m = Mesh.read(path)
    assert m.points.shape == (5, 3) and m.cells.shape == (2, 4)
    assert np.all(m.volumes() > 0)
    assert m.volumes() == pytest.approx([1 / 6, 1 / 3])
    m.write(tmp_path / "again.vtu")
    back = Mesh.read(tmp_path / "again.vtu")
    assert np.array_equal(back.cells, m.cells) and np.array_equal(back.points, m.points)


def test_read_missing_empty_and_garbage(tmp_path):
    missing = tmp_path / "nope.msh"
    with pytest.raises(MeshError) as exc:
        Mesh.read(missing)
    assert str(exc.value) == f"mesh: cannot read {missing}: file not found"

    empty = tmp_path / "empty.vtu"
    empty.write_bytes(b"")
    with pytest.raises(MeshError, match="empty"):
        Mesh.read(empty)

    garbage = tmp_path / "garbage.vtu"
    garbage.write_text("this is not xml\nline two\n")
    with pytest.raises(MeshError, match="cannot read") as exc:
        Mesh.read(garbage)
    assert "\n" not in str(exc.value) and "Traceback" not in str(exc.value)

    unknown = tmp_path / "mesh.unknownformat"
    unknown.write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unknown mesh format"):
        Mesh.read(unknown)


def test_read_file_without_triangles(tmp_path):
    path = tmp_path / "lines_only.vtu"
    meshio.write(path, meshio.Mesh(np.eye(3), [("line", [[0, 1], [1, 2]])]))
    with pytest.raises(MeshError, match="no triangles"):
        Mesh.read(path)


# ------------------------------------------------------------- topology
def test_incidence_csr(square):
    offsets, entries = square.incidence()
    assert offsets.dtype == np.int32 and entries.dtype == np.int32
    assert offsets.shape == (10,) and offsets[0] == 0 and offsets[-1] == 24
    # every corner exactly once
    np.testing.assert_array_equal(np.sort(entries), np.arange(24))
    flat = square.cells.ravel()
    for node in range(square.n_nodes):
        corners = entries[offsets[node]:offsets[node + 1]]
        assert np.all(np.diff(corners) > 0)
        assert np.all(flat[corners] == node)
    # centre node 4 touches 6 cells (both diagonals' cells); corner node 0 only 2
    assert offsets[5] - offsets[4] == 6 and offsets[1] - offsets[0] == 2
    assert square.incidence() is square.incidence()  # cached


def test_nodes_where_and_boundary(square):
    np.testing.assert_array_equal(square.nodes_where(lambda x, y: x < 1e-12), [0, 3, 6])
    np.testing.assert_array_equal(square.nodes_where(lambda x, y: np.hypot(x - 1, y - 1) < 0.1), [4])
    assert square.nodes_where(lambda x, y: False).size == 0
    np.testing.assert_array_equal(square.boundary_nodes(), [0, 1, 2, 3, 5, 6, 7, 8])
    be = square.boundary_edges()
    assert be.shape == (8, 2)
    p = square.points
    assert np.linalg.norm(p[be[:, 1]] - p[be[:, 0]], axis=1).sum() == pytest.approx(8.0)
    # counter-clockwise boundary: shoelace over boundary edges = +2 * area
    shoelace = np.sum(p[be[:, 0], 0] * p[be[:, 1], 1] - p[be[:, 1], 0] * p[be[:, 0], 1])
    assert shoelace == pytest.approx(8.0)
    assert square.edges().shape == (16, 2)  # 12 axis edges + 4 diagonals


# ------------------------------------------------------------- renumbering
def testhilbert_index_is_a_continuous_bijection():
    n = 8
    ix, iy = np.meshgrid(np.arange(n), np.arange(n))
    d = hilbert_index(ix.ravel(), iy.ravel(), bits=3)
    np.testing.assert_array_equal(np.sort(d), np.arange(n * n))
    pos = np.empty((n * n, 2), int)
    pos[d] = np.column_stack([ix.ravel(), iy.ravel()])
    steps = np.abs(np.diff(pos, axis=0)).sum(axis=1)
    assert np.all(steps == 1)  # consecutive curve points are grid neighbours
    m = morton_index(ix.ravel(), iy.ravel())
    np.testing.assert_array_equal(np.sort(m), np.arange(n * n))
    assert morton_index(np.array([1]), np.array([0]))[0] == 1
    assert morton_index(np.array([0]), np.array([1]))[0] == 2


@pytest.mark.parametrize("order", ["hilbert", "morton"])
def test_renumber_preserves_geometry_and_improves_locality(order):
    pts, cells = grid(12, 10, 1.0)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(pts))  # scramble node numbers
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(pts))
    scrambled = Mesh(pts[perm], inv[cells[rng.permutation(len(cells))]])
    scrambled.tips = np.array([[0.5, 0.5]])
    out = scrambled.renumber(order)

    assert out.areas().sum() == pytest.approx(scrambled.areas().sum(), rel=1e-14)
    assert out.n_nodes == scrambled.n_nodes and out.n_cells == scrambled.n_cells

    def cell_set(m):
        return {tuple(sorted(map(tuple, m.points[c].round(12)))) for c in m.cells}

    assert cell_set(out) == cell_set(scrambled)
    np.testing.assert_array_equal(out.tips, scrambled.tips)

    def spread(m):  # mean node-index gap along cell edges
        return np.abs(np.diff(m.cells[:, [0, 1, 2, 0]], axis=1)).mean()

    assert spread(out) < 0.25 * spread(scrambled)


def test_renumber_bad_order(square):
    with pytest.raises(InputError, match="order: must be 'hilbert' or 'morton'"):
        square.renumber("random")


def test_no_warning_for_clean_mesh():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Mesh(*grid())
