"""The default suite's split between pytest-xdist workers (tests/conftest.py): fixed, so
each worker makes its Taichi fields in the same order on every run and hits the kernel
cache, and balanced by the files' measured seconds."""

from pathlib import Path

from conftest import FILE_SECONDS, split_files

TESTS = sorted(p.name for p in Path(__file__).resolve().parent.glob("test_*.py"))


def test_every_test_file_has_its_seconds_for_the_split():
    """A file missing from tests/data/file_seconds.json would be split as 2 s; a stale
    figure costs balance only, a missing file is caught here (``python -m pytest -q -n 2
    --file-seconds tests/data/file_seconds.json`` writes the table from a whole run)."""
    assert sorted(set(TESTS) - set(FILE_SECONDS)) == []
    assert sorted(set(FILE_SECONDS) - set(TESTS)) == []


def test_the_split_is_fixed_complete_and_balanced():
    files = [f"tests/{t}" for t in TESTS]
    for n in (1, 2, 3, 8):
        share = split_files(files, n)
        assert share == split_files(list(reversed(files)) + files[:3], n)  # order, repeats
        assert sorted(f for s in share for f in s) == files  # each file once
        loads = [sum(FILE_SECONDS[Path(f).name] for f in s) for s in share]
        assert max(loads) - min(loads) <= max(FILE_SECONDS.values())  # greedy LPT bound
        if n == 2:
            assert max(loads) - min(loads) < 0.05 * sum(loads)


def test_xdist_workers_run_their_share_of_files_in_collection_order(tmp_path):
    """pytest -n 2 on three quick files: every test of a file runs on one worker, the
    worker split_files gives it, in collection order; all pass; --file-seconds writes
    their seconds (and 0 for every other test file)."""
    import json
    import re
    import subprocess
    import sys
    root = Path(__file__).resolve().parent.parent
    files = ["tests/test_geometry.py", "tests/test_isotropic.py", "tests/test_mesh.py"]
    table = tmp_path / "seconds.json"
    out = subprocess.run([sys.executable, "-m", "pytest", "-n", "2", "-v", "-p",
                          "no:cacheprovider", "--file-seconds", str(table), *files],
                         cwd=root, capture_output=True, text=True, timeout=300).stdout
    seconds = json.loads(table.read_text())
    assert sorted(seconds) == TESTS
    assert all((seconds[t] > 0) == (f"tests/{t}" in files) for t in TESTS), seconds
    ran = re.findall(r"\[(gw\d+)\] \[ *\d+%\] (PASSED|FAILED|SKIPPED|ERROR) (\S+)", out)
    assert ran and all(status == "PASSED" for _, status, _ in ran), out[-2000:]
    share = split_files(files, 2)
    collected = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p",
                                "no:cacheprovider", *files], cwd=root, capture_output=True,
                               text=True, timeout=300).stdout.split()
    collected = [c for c in collected if "::" in c]
    for worker in ("gw0", "gw1"):
        mine = [nodeid for w, _, nodeid in ran if w == worker]
        assert {n.split("::")[0] for n in mine} == set(share[int(worker[2:])])
        assert mine == [c for c in collected if c.split("::")[0] in share[int(worker[2:])]]
