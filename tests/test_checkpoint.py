"""Checkpoint and restart: a run killed with SIGKILL and resumed equals the uninterrupted
run bit for bit; Ctrl-C stops with a checkpoint and a summary saying so.

The kill points are steps, not wall-clock times: the runner sends itself the signal at the
first history sample at or after step N when TI_SWDVIB_SIGNAL_AT="KILL@N" / "INT@N"
(ti_swdvib.runner.SceneRun), after that sample's row and before its checkpoint. The
reference run takes 13376 steps (samples every 64, checkpoints at 1536, 3072, 4608, ...).
The four first runs (the reference, a second one, the killed and the interrupted) start
together, and each stopped run's resume as soon as it has stopped (``runs``): each steps on
one core in serial batches and none depends on another's timing, so two cores take them in
about half the time one after the other would.
"""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
EVERY = 1500
ARGS = ["run", "uniaxial_tension", "--set", "h=5e-3", "--quiet", "--checkpoint-every", str(EVERY)]
KILL_AT = 4000  # between two checkpoints (3072 and 4608)
INT_AT = 6000


def _cli(*args, signal_at=None):
    env = {k: v for k, v in os.environ.items() if k != "TI_SWDVIB_SIGNAL_AT"}
    if signal_at:
        env["TI_SWDVIB_SIGNAL_AT"] = signal_at
    # a suite started in the background of a non-interactive shell has SIGINT ignored, and a
    # child would inherit that: Ctrl-C is the default action again in the run
    return subprocess.Popen([sys.executable, "-m", "ti_swdvib.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _done(p, timeout=300):
    out, err = p.communicate(timeout=timeout)
    return p.returncode, err


def _final(folder):
    with np.load(folder / "final_state.npz") as z:
        return {k: z[k] for k in z.files}


def _ckpt_steps(folder):
    return sorted(int(p.stem.split("-")[1]) for p in (folder / "checkpoints").glob("ckpt-*.npz"))


def _sample_steps(reference):
    return np.loadtxt(reference / "history.csv", delimiter=",", skiprows=1, usecols=0).astype(int)


def _sample_step(reference, at):
    """The step of the first history sample at or after step ``at`` of the reference run."""
    steps = _sample_steps(reference)
    return int(steps[steps >= at][0])


def _periodic_checkpoints(reference, before):
    """Steps of the checkpoints the run writes before step ``before``: at the first sample
    EVERY or more steps after the last one."""
    out, last = [], 0
    for st in _sample_steps(reference):
        if st < before and st - last >= EVERY:
            out.append(int(st))
            last = st
    return out


def _assert_same_run(out, reference):
    assert (out / "history.csv").read_bytes() == (reference / "history.csv").read_bytes()
    a, b = _final(out), _final(reference)
    assert a.keys() == b.keys() and len(a) >= 5, (a.keys(), b.keys())
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    s = json.loads((out / "summary.json").read_text())
    r = json.loads((reference / "summary.json").read_text())
    assert s["status"] == "complete" and s["steps"] == r["steps"]
    assert s["peak_stress"] == r["peak_stress"] and s["stop_reason"] == r["stop_reason"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The four first runs, started at once, and the resumes of the two that stop, each
    started as soon as its run has stopped: name -> dict(out=folder, proc=Popen; the
    stopped ones also code, err, ckpts and summary (None or its text) as the run left
    them, read before their resume (``resume``: its Popen) changes the folder)."""
    tmp = tmp_path_factory.mktemp("runs")
    signals = {"ref": None, "again": None, "kill": f"KILL@{KILL_AT}", "int": f"INT@{INT_AT}"}
    runs = {name: dict(out=tmp / name, proc=_cli(*ARGS, "--out", str(tmp / name), signal_at=at))
            for name, at in signals.items()}
    try:
        for name in ("kill", "int"):
            r = runs[name]
            r["code"], r["err"] = _done(r["proc"])
            r["ckpts"] = _ckpt_steps(r["out"])
            summary = r["out"] / "summary.json"
            r["summary"] = summary.read_text() if summary.exists() else None
            r["resume"] = _cli("resume", str(r["out"]), "--quiet")
        yield runs
    finally:
        for r in runs.values():  # a failed test leaves none behind
            for p in (r["proc"], r.get("resume")):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()


@pytest.fixture(scope="module")
def reference(runs):
    out = runs["ref"]["out"]
    code, err = _done(runs["ref"]["proc"])
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["steps"] > 2 * INT_AT  # long enough
    return out


def test_sigkill_then_resume_is_bitwise_equal(reference, runs):
    r = runs["kill"]
    assert r["code"] == -signal.SIGKILL, (r["code"], r["err"])
    assert r["summary"] is None  # a killed run never looks complete
    kill = _sample_step(reference, KILL_AT)
    kept = _periodic_checkpoints(reference, kill)[-2:]  # the last two are kept
    assert r["ckpts"] == kept and len(kept) == 2, (r["ckpts"], kept)
    assert kill > kept[-1]  # the steps after the last checkpoint are lost: rerun on resume
    code, err = _done(r["resume"])
    assert code == 0, err
    _assert_same_run(r["out"], reference)


def test_two_runs_are_bitwise_equal(reference, runs):
    code, err = _done(runs["again"]["proc"])
    assert code == 0, err
    _assert_same_run(runs["again"]["out"], reference)


def test_ctrl_c_stops_with_checkpoint_and_summary(reference, runs):
    r = runs["int"]
    assert r["code"] == 130, (r["code"], r["err"])
    s = json.loads(r["summary"])
    step = _sample_step(reference, INT_AT)
    assert s["status"] == "interrupted" and s["steps"] == step
    assert s["stop_reason"] == f"interrupted by the user; checkpoint at step {step}"
    # the last periodic checkpoint and Ctrl-C's (two are kept)
    assert r["ckpts"] == sorted(set(_periodic_checkpoints(reference, step)[-1:] + [step]))
    # and it resumes from the Ctrl-C checkpoint to the uninterrupted run's result
    code, err = _done(r["resume"])
    assert code == 0, err
    _assert_same_run(r["out"], reference)
