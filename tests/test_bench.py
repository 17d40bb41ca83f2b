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
    assert {r["case"] for r in rows} == {"rock_tension", "bulk_strength", "bending",
                                         "bulk_strength_3d", "bending_separation"}
    sep = [r for r in rows if r["case"] == "bending_separation"]
    assert len(sep) == 2 and all(float(r["deflection_end"]) > 0 for r in sep)
    assert {r["regularization"] for r in rows} == {"cell", "paper"}
    assert all(float(r["peak"]) > 0 for r in rows)
    seqs = list(csv.DictReader(open(tmp_path / "sequences.csv")))
    assert len(seqs) == 8 and all(int(s["levels"]) >= 2 for s in seqs)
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


def test_an_interrupted_accuracy_bench_keeps_its_rows_and_resumes(tmp_path, monkeypatch):
    """Each row is saved as it is measured: a run stopped at its third row (Ctrl-C) leaves
    the two it had, and the same command again runs only the third, then writes the
    report and drops the partial file. Another plan takes them only as far as it agrees."""
    import json

    from ti_swdvib import convergence
    real, calls = convergence._bulk_row, []

    def bulk_row(reg, h, out=None):
        calls.append(h)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(reg, h, out)

    monkeypatch.setattr(convergence, "_bulk_row", bulk_row)
    out = str(tmp_path / "acc")
    kw = dict(quick=True, progress=False, regularizations=("cell",), cases=("bulk",))
    with pytest.raises(KeyboardInterrupt):
        convergence.accuracy(out, **kw)
    partial = tmp_path / "acc" / convergence.PARTIAL
    saved = json.loads(partial.read_text())
    assert [r["h"] for r in saved["rows"]] == calls[:2] == [8e-3, 6e-3]
    assert not (tmp_path / "acc" / "accuracy.csv").exists()  # nothing that looks complete
    rows = convergence.accuracy(out, **kw)
    assert calls == [8e-3, 6e-3, 4e-3, 4e-3]  # only the missing row ran again
    assert [r["h"] for r in rows] == [8e-3, 6e-3, 4e-3]
    # the kept rows are the saved ones (the report adds its errors to every row)
    assert all(rows[i][k] == v for i in range(2) for k, v in saved["rows"][i].items())
    assert not partial.exists()
    assert len(list(csv.DictReader(open(tmp_path / "acc" / "accuracy.csv")))) == 3
    # a partial file of another plan (here: another regularization) is not taken
    convergence._save_partial(str(partial), [("bulk", "paper", 8e-3)], True, saved["rows"][:1])
    assert convergence._partial_rows(str(partial), [("bulk", "cell", 8e-3)], True) == []
    assert convergence._partial_rows(str(partial), [("bulk", "paper", 8e-3)], False) == []
    # a plan changed after the rows measured keeps them (e.g. levels added at its end)
    convergence._save_partial(str(partial), [("bulk", "cell", 8e-3), ("bulk", "cell", 6e-3)], True,
                              saved["rows"][:2])
    kept = convergence._partial_rows(str(partial), [("bulk", "cell", 8e-3), ("bulk", "cell", 5e-3)],
                                     True)
    assert kept == saved["rows"][:1]


def test_bench_accuracy_reruns_one_part_and_keeps_the_rest(tmp_path, capsys):
    """``--cases bulk --regularization cell --keep CSV``: only the cell law's bulk strength
    is run (the quick levels); the earlier file's other rows (here a bending row, and the
    paper law's bulk row) are reported with it, its old cell bulk row is replaced."""
    from pathlib import Path

    from ti_swdvib.convergence import row_kind
    measured = list(csv.DictReader(open(Path(__file__).parents[1] / "docs" / "accuracy.csv")))
    bend = next(r for r in measured if r["case"] == "bending" and r["regularization"] == "cell")
    bulk = [next(r for r in measured if r["case"] == "bulk_strength" and r["regularization"] == g)
            for g in ("cell", "paper")]
    bulk[0]["peak"] = "1.0"  # to be replaced
    old = tmp_path / "old.csv"
    with open(old, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(measured[0]))
        w.writeheader()
        for r in [bend] + bulk:
            w.writerow(r)
    out = tmp_path / "new"
    assert main(["bench", "accuracy", "--quick", "--cases", "bulk", "--regularization", "cell",
                 "--keep", str(old), "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "accuracy.csv")))
    kinds = sorted((row_kind(r), r["regularization"]) for r in rows)
    assert kinds == [("bend", "cell")] + [("bulk", "cell")] * 3 + [("bulk", "paper")]
    new_bulk = [float(r["peak"]) for r in rows if r["case"] == "bulk_strength"
                and r["regularization"] == "cell"]
    assert min(new_bulk) > 3e6 and 1.0 not in new_bulk  # measured, not the old row
    assert main(["bench", "accuracy", "--cases", "bulk", "bend2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: cases: must be among rock, bulk, bend, init, knob")


def test_report_shows_the_bending_runs_to_separation_and_where_each_row_ran():
    """REPORT.md from the measured accuracy.csv: the separation table lists each level's
    energy over G_F x ligament as measured (within the 0.9-1.1 of the issue), and the
    header says which machines the kept rows' wall times come from."""
    from pathlib import Path

    from ti_swdvib.convergence import _analyse, _read_rows, _report
    rows = _read_rows(Path(__file__).parents[1] / "docs" / "accuracy.csv")
    sep = sorted((r for r in rows if r["case"] == "bending_separation"), key=lambda r: -r["h_tip"])
    assert [r["h_tip"] for r in sep] == [6e-4, 4.5e-4, 3e-4, 1.5e-4]
    assert all(0.9 <= r["fracture_over_GF_ligament"] <= 1.1 for r in sep)
    assert all(r["fracture_at_drop_over_GF_ligament"] < 0.8 for r in sep)  # the snap's stop
    report = _report(rows, _analyse(rows), quick=False)
    table = report.split("to separation")[1]
    for r in sep:
        assert f"| {r['h_tip'] * 1e3:.2f} | " in table
        assert f"| {r['fracture_over_GF_ligament']:.3f} | " in table
    machines = {r["machine"] for r in rows}
    assert len(machines) == 2 and all(f"{m} (" in report for m in machines)
