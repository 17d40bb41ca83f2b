"""The benchmark commands run and write their reports (they are not timed tests)."""
import csv

import pytest

from ti_swdvib.cli import main


@pytest.mark.slow
def test_bench_speed_quick_writes_its_files(tmp_path):
    assert main(["bench", "speed", "--quick", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "speed.csv")))
    assert {r["effects"] for r in rows} == {"bonds", "+angles", "+plasticity", "full"}
    assert {r["precision"] for r in rows} == {"f32", "f64"}
    assert all(float(r["cell_steps_per_s"]) > 0 for r in rows)
    assert float(next(r for r in rows if r["precision"] == "f64" and r["effects"] == "full")
                 ["speedup_vs_numpy"]) > 1
    assert (tmp_path / "speed.png").stat().st_size > 10_000


@pytest.mark.slow
def test_bench_accuracy_quick_writes_its_files(tmp_path):
    assert main(["bench", "accuracy", "--quick", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "accuracy.csv")))
    assert {r["case"] for r in rows} == {"rock_tension", "bulk_strength", "bending"}
    assert {r["regularization"] for r in rows} == {"cell", "paper"}
    assert all(float(r["peak"]) > 0 for r in rows)
    seqs = list(csv.DictReader(open(tmp_path / "sequences.csv")))
    assert len(seqs) == 6 and all(int(s["levels"]) >= 2 for s in seqs)
    report = (tmp_path / "REPORT.md").read_text()
    assert "Richardson" in report and "accuracy.png" in report
    assert (tmp_path / "accuracy.png").stat().st_size > 10_000


def test_richardson_recovers_a_known_limit():
    from ti_swdvib.convergence import richardson
    h = [4.0, 2.0, 1.0, 0.5]
    v = [3.0 + 0.7 * x ** 1.5 for x in h]
    ref, p = richardson(h, v)
    assert ref == pytest.approx(3.0, rel=1e-9) and p == pytest.approx(1.5, rel=1e-6)
    # not monotone: the finest value, no order
    ref, p = richardson([3.0, 2.0, 1.0], [1.0, 1.1, 1.05])
    assert ref == 1.05 and p != p
