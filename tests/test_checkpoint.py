"""Checkpoint and restart: a run killed with SIGKILL and resumed equals the uninterrupted
run bit for bit; Ctrl-C stops with a checkpoint and a summary saying so."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
ARGS = ["run", "uniaxial_tension", "--set", "h=5e-3", "--quiet", "--checkpoint-every", "1500"]


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "ti_swdvib.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for_checkpoint(proc, folder, n=1, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(list((folder / "checkpoints").glob("ckpt-*.npz"))) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"run ended before a checkpoint: {proc.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError("no checkpoint in time")


def _final(folder):
    with np.load(folder / "final_state.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    p = _cli(*ARGS, "--out", str(out))
    assert p.wait(timeout=300) == 0, p.stderr.read()
    return out


def test_sigkill_then_resume_is_bitwise_equal(reference, tmp_path):
    out = tmp_path / "run"
    p = _cli(*ARGS, "--out", str(out))
    _wait_for_checkpoint(p, out, n=2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "summary.json").exists()  # a killed run never looks complete
    r = _cli("resume", str(out), "--quiet")
    assert r.wait(timeout=300) == 0, r.stderr.read()
    assert (out / "history.csv").read_bytes() == (reference / "history.csv").read_bytes()
    a, b = _final(out), _final(reference)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["steps"] == json.loads(
        (reference / "summary.json").read_text())["steps"]


def test_two_runs_are_bitwise_equal(reference, tmp_path):
    out = tmp_path / "again"
    p = _cli(*ARGS, "--out", str(out))
    assert p.wait(timeout=300) == 0
    assert (out / "history.csv").read_bytes() == (reference / "history.csv").read_bytes()
    a, b = _final(out), _final(reference)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_ctrl_c_stops_with_checkpoint_and_summary(tmp_path):
    out = tmp_path / "int"
    p = _cli(*ARGS, "--out", str(out))
    _wait_for_checkpoint(p, out, n=1)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=120) == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "checkpoint" in s["stop_reason"]
    step = int(s["stop_reason"].rsplit("step", 1)[1])
    assert (out / "checkpoints" / f"ckpt-{step:010d}.npz").exists()
    assert len(list((out / "checkpoints").glob("ckpt-*.npz"))) <= 2
    # and it can be resumed to completion
    r = _cli("resume", str(out), "--quiet")
    assert r.wait(timeout=300) == 0
    assert json.loads((out / "summary.json").read_text())["status"] == "complete"
