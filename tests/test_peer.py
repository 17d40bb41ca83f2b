"""The LAMMPS peer of the speed benchmark (ti_swdvib/peer.py): its lattice, and that LAMMPS
computes the forces ti_swdvib does on it (skipped without an ``lmp`` on PATH)."""
import math
import warnings

import numpy as np
import pytest

from ti_swdvib import bench, peer

needs_lmp = pytest.mark.skipif(peer.executable() is None,
                               reason="no LAMMPS executable (lmp) on PATH")


def _elastic(mesh):
    from ti_swdvib.simulation import Simulation
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Simulation(mesh, bench.material(), effects=("angles",))


def test_regular_lattice_is_equilateral_and_of_the_size_asked():
    mesh = peer.regular_lattice(5000)
    assert abs(mesh.n_cells - 5000) < 0.03 * 5000
    X = mesh.points[mesh.cells]
    edges = np.linalg.norm(X - np.roll(X, -1, axis=1), axis=-1)
    assert np.ptp(edges) < 1e-12 * edges.max()
    lo, hi = mesh.points.min(0), mesh.points.max(0)
    assert (hi - lo)[1] / (hi - lo)[0] == pytest.approx(2.0, rel=0.05)
    assert (hi - lo).prod() == pytest.approx(0.005, rel=0.05)


def test_equivalent_lattice_has_a_bond_and_an_angle_per_cell_edge_and_corner():
    sim = _elastic(peer.regular_lattice(500))
    lat = peer.Lattice.of(sim.points, sim.cells, sim.cal)
    m = sim.n_cells
    assert len(lat.bonds) == len(lat.angles) == 3 * m
    # one type each on an equilateral lattice: K = k/2, r0 = l0; K = lambda/2, 60 deg
    assert lat.bond_coeffs.shape == (1, 2) and lat.angle_coeffs.shape == (1, 2)
    assert lat.bond_coeffs[0] == pytest.approx([0.5 * sim.cal.k[0, 0], sim.cal.l0[0, 0]],
                                               rel=1e-12)
    assert lat.angle_coeffs[0] == pytest.approx([0.5 * np.ravel(sim.cal.lam)[0], 60.0], rel=1e-12)
    # the angle's middle atom is the corner, its ends the corner's two bond partners
    c = sim.cells[0]
    assert lat.angles[0].tolist() == [c[1], c[0], c[2]]
    assert lat.bonds[:3].tolist() == [[c[0], c[1]], [c[1], c[2]], [c[2], c[0]]]
    assert lat.masses[lat.atom_type] == pytest.approx(sim.cal.node_mass, rel=1e-12)


def test_loop_times_are_read_from_each_run():
    out = ("Loop time of 0.1 on 1 procs for 10 steps with 7 atoms\n...\n"
           "Loop time of 2.5 on 2 procs for 300 steps with 7 atoms\n")
    assert peer.loop_times(out) == [(0.1, 1, 10, 7), (2.5, 2, 300, 7)]
    with pytest.raises(peer.PeerError):
        peer.loop_times("ERROR: nothing ran")


def test_without_lmp_the_bench_says_so_in_one_line_and_adds_no_rows(monkeypatch, capsys):
    monkeypatch.setattr(peer, "executable", lambda name="lmp": None)
    meta = {}
    assert bench.peer_rows(1000, bench.material(), "cpu", 0.1, 1e10, "unused", meta,
                            True) == []
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "no lmp" in lines[0] and meta == {}


@needs_lmp
@pytest.mark.parametrize("ranks", [1, 2])
def test_lammps_computes_the_forces_and_energy_of_ti_swdvib(tmp_path, ranks):
    sim = _elastic(peer.regular_lattice(2000))
    lat = peer.Lattice.of(sim.points, sim.cells, sim.cal)
    u = peer.random_displacements(sim.n_nodes, lat.spacing, seed=ranks)
    sim.set_displacements(u)
    f = sim.internal_forces()
    assert np.abs(f).max() > 0
    got = peer.check(peer.executable(), lat, u, f, str(tmp_path), sim.dt, ranks)
    assert got["force_difference"] < peer.FORCE_TOLERANCE
    assert got["potential_energy"] == pytest.approx(sim.energies()["stored"], rel=1e-10)


@needs_lmp
def test_lammps_rate_is_timed_from_its_loop_time(tmp_path):
    sim = _elastic(peer.regular_lattice(300))
    lat = peer.Lattice.of(sim.points, sim.cells, sim.cal)
    lat.write_data(str(tmp_path / "lattice.data"))
    r = peer.rate(peer.executable(), lat, str(tmp_path), sim.dt, 1, min_time=0.05)
    assert r["atoms"] == sim.n_nodes and r["steps"] >= 20
    assert len(r["loop_s_all"]) == 3 and r["loop_s"] == min(r["loop_s_all"])
    assert r["cell_steps_per_s"] == pytest.approx(sim.n_cells * r["steps"] / r["loop_s"])
    assert math.isfinite(r["cell_steps_per_s"]) and r["version"]


@needs_lmp
@pytest.mark.slow
def test_bench_speed_puts_lammps_next_to_ti_swdvib(tmp_path, capsys):
    import csv
    bench.speed(str(tmp_path), quick=True, sizes=(10_000,), precisions=("f64",), peer="lammps")
    assert "forces agree" in capsys.readouterr().out
    rows = list(csv.DictReader(open(tmp_path / "speed.csv")))
    lattice = {r["engine"]: r for r in rows if r["mesh"] == "lattice" and r["effects"] == "+angles"}
    assert set(lattice) == {"ti_swdvib", "lammps-1rank", "lammps-2ranks"}
    assert len({r["cells"] for r in lattice.values()}) == 1
    assert all(float(r["cell_steps_per_s"]) > 0 for r in lattice.values())
    assert float(lattice["ti_swdvib"]["speedup_vs_lammps_2ranks"]) > 0
    assert (tmp_path / "lammps-log-2.lammps").exists()
    assert (tmp_path / "speed.png").stat().st_size > 10_000
