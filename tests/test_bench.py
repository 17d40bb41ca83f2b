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
    rows = list(csv.DictReader(open(tmp_path / "accuracy_cost.csv")))
    cases = {r["case"] for r in rows}
    assert cases == {"rock_tension", "patch_test", "bulk_strength", "fracture_energy"}
    assert all(float(r["peak_stress"]) > 0 for r in rows if r["case"] == "bulk_strength")
    ref = [r for r in rows if r["reference"] == "True"]
    assert len(ref) == 1 and float(ref[0]["err_peak_stress"]) == 0.0
    others = [r for r in rows if r["case"] == "rock_tension" and r["reference"] == "False"]
    assert all(float(r["err_peak_stress"]) > 0 for r in others)
    report = (tmp_path / "REPORT.md").read_text()
    assert "quick look" in report and "accuracy_cost.png" in report
    assert "What converges and what does not" in report
    assert (tmp_path / "accuracy_cost.png").stat().st_size > 10_000
