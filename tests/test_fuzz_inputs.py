"""In range but absurd (issue 15): every scene parameter drawn across its whole range.

Each draw, on the cheapest mesh of the scene (its mesh sizes ten times the defaults unless
drawn), either builds and steps a capped number of steps with a finite history, or fails
with an InputError whose field names input parameters of the scene, on one line (exit
status 2 on the command line). The values are log-uniform over the decades of a range,
uniform over a range that holds 0 or negative numbers, and hit the edges (the smallest
positive double, the bounds, inf where allowed, None where allowed) often.

The draws are generic: they come from each scene's PARAMS table, so a parameter a scene
adds later is fuzzed without touching this file. Most draws stop before Taichi (the
checks run first), so they are cheap; the ones that pass are stepped. Random small meshes
(valid, sliver, inverted, duplicate and unused nodes, huge and tiny coordinates) go
through ``uniaxial_tension --set mesh=PATH``. A subprocess per failure class checks that
the command line prints exactly one line and exits with 2 (or 1 for an internal error).
"""
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from meshes import grid

from hypothesis import HealthCheck, given, settings  # a test dependency: no silent skip
from hypothesis import strategies as st

from ti_swdvib import InputError, sanity
from ti_swdvib.params import Choice, Flag, Int, Real, Text
from ti_swdvib.runner import SceneRun
from ti_swdvib.scene import list_scenes, prepare_scene, scene_module

ROOT = Path(__file__).resolve().parent.parent
SCENES = list_scenes()
TABLES = {name: scene_module(name).PARAMS for name in SCENES}
#: cells a fuzzed run may have (the checks refuse more, naming the parameter)
CELL_CAP = 3000
#: steps of a fuzzed run that passes the checks
RUN_STEPS = 60
SMALLEST, LARGEST = 5e-324, 1.7976931348623157e308
FUZZ = dict(deadline=None, derandomize=True, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                   HealthCheck.data_too_large])


# ------------------------------------------------------------------ draws
def _log_uniform(lo, hi):
    """Floats log-uniform over [lo, hi] (0 < lo <= hi)."""
    a, b = math.log10(max(lo, 1e-300)), math.log10(min(hi, 1e300))
    if b <= a:
        return st.just(float(lo))
    return st.floats(a, b).map(lambda x: float(min(max(10.0 ** x, lo), hi)))


def values(spec, default):
    """Every value a parameter spec allows, edges often."""
    edges = [default] if default is not None else []
    if isinstance(spec, Real):
        lo, hi = spec.lo, spec.hi
        top = LARGEST if hi is None or math.isinf(hi) else float(hi)
        parts = []
        if lo is not None and lo >= 0:
            bottom = SMALLEST if (lo == 0) else float(lo)
            parts.append(_log_uniform(bottom, top))
            edges += [bottom, top]
            if lo == 0 and not spec.open_lo:
                edges.append(0.0)
            if lo == 0 and top < 1e300:
                parts.append(st.floats(0.0, top, allow_nan=False, exclude_min=spec.open_lo))
        else:
            bottom = -LARGEST if lo is None else float(lo)
            parts.append(st.floats(bottom, top, allow_nan=False, allow_infinity=False))
            edges += [bottom, top]
        if hi is not None and math.isinf(hi):
            edges.append(math.inf)
        if spec.none:
            edges.append(None)
        return st.one_of(st.sampled_from(edges), *parts)
    if isinstance(spec, Int):
        lo = -10**6 if spec.lo is None else spec.lo
        hi = 10**6 if spec.hi is None else spec.hi
        return st.one_of(st.sampled_from([lo, hi] + edges), st.integers(lo, hi))
    if isinstance(spec, Choice):
        return st.sampled_from(list(spec.values) + ([None] if spec.none else []))
    if isinstance(spec, Flag):
        return st.booleans()
    return st.just(default)


def fuzzable(name):
    return [k for k, row in TABLES[name].items() if not isinstance(row[3], Text)]


def size_params(name):
    return [k for k, row in TABLES[name].items()
            if "mesh size" in str(row[2]).lower() and isinstance(row[0], (int, float))]


def cheap_base(name):
    """The scene's mesh sizes at ten times their defaults (within their ranges)."""
    out = {}
    for k in size_params(name):
        default, _u, _h, spec = TABLES[name][k]
        hi = getattr(spec, "hi", None)
        out[k] = min(10.0 * default, hi) if hi is not None else 10.0 * default
    return out


def draws(name, max_params=3):
    keys = fuzzable(name)
    return st.lists(st.sampled_from(keys), min_size=1, max_size=max_params, unique=True).flatmap(
        lambda ks: st.fixed_dictionaries({k: values(TABLES[name][k][3], TABLES[name][k][0])
                                          for k in ks}))


# ------------------------------------------------------------------ the property
def names_inputs(name, exc):
    """The InputError is one line and its field lists parameters of the scene."""
    msg = str(exc)
    assert "\n" not in msg and "Traceback" not in msg, msg
    fields = [f.strip() for f in exc.field.split(",")]
    known = set(TABLES[name])
    assert fields and all(f in known for f in fields), f"{name}: field {exc.field!r}: {msg}"
    return msg


def outcome(name, params, steps=RUN_STEPS):
    """'refused' (InputError naming inputs), 'checked' (steps=0) or 'ran' (finite history)."""
    t0 = time.perf_counter()
    try:
        with sanity.limits(cells=CELL_CAP):
            scene, est, mod, _caught = prepare_scene(name, **params)
    except InputError as exc:
        names_inputs(name, exc)
        return "refused"
    finally:
        assert time.perf_counter() - t0 < 20, ("the checks took too long", name, params)
    assert est.cells <= CELL_CAP
    for k in ("dt", "critical_dt"):
        v = getattr(est, k)
        assert math.isfinite(v) and v > 0, (k, v)
    if est.steps is not None:
        assert math.isfinite(est.steps) and math.isfinite(est.cell_steps)
    if not steps:
        return "checked"
    run = SceneRun(scene, quiet=True, table=mod.PARAMS, estimate=est)
    run.run(until={"steps": steps}, progress=False)
    for col, v in run.history.items():
        assert not np.isnan(v).any(), (name, params, col, v)
    assert run.sim.n_steps == steps
    return "ran"


def _params(name, drawn):
    return {**cheap_base(name), **drawn}


@pytest.mark.parametrize("name", SCENES)
@settings(max_examples=40, **FUZZ)
@given(data=st.data())
def test_every_parameter_is_checked_before_the_run(name, data):
    """Cheap: build + every pre-run check, no stepping (most draws never reach Taichi)."""
    drawn = data.draw(draws(name), label="params")
    outcome(name, _params(name, drawn), steps=0)


# rock_tension_3d's draws compile the 3D kernels for each (70 s on 2 cores): slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "rock_tension_3d"
                                  else n for n in SCENES])
@settings(max_examples=2, **FUZZ)
@given(data=st.data())
def test_draws_that_pass_the_checks_step_finitely(name, data):
    """A draw of one parameter that passes the checks steps with a finite history (each
    run compiles its kernels, a few seconds: the slow test below draws many more)."""
    drawn = data.draw(draws(name, max_params=1), label="params")
    outcome(name, _params(name, drawn))


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
@settings(max_examples=60, **FUZZ)
@given(data=st.data())
def test_many_draws_step_finitely(name, data):
    drawn = data.draw(draws(name), label="params")
    outcome(name, _params(name, drawn))


# ------------------------------------------------------------------ meshes
def _grid(nx, ny, w, h):
    """(points, cells) of a structured rectangle (tests/meshes.py)."""
    m = grid(nx, ny, w, h)
    return np.array(m.points), np.array(m.cells)  # copies: the draws edit them


@st.composite
def meshes(draw):
    """(kind, points, cells) of a small triangle mesh, valid or broken in one way."""
    nx, ny = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    scale = draw(st.one_of(st.sampled_from([1e-150, 1e-9, 1.0, 1e6, 1e150]),
                           _log_uniform(1e-6, 1e3)))
    aspect = draw(st.sampled_from([1.0, 0.01, 100.0, 1e-6]))
    pts, cells = _grid(nx, ny, scale, scale * aspect)
    kind = draw(st.sampled_from(["valid", "sliver", "inverted", "duplicate", "unused",
                                 "degenerate", "offset", "jitter"]))
    if kind == "sliver":  # squash one row of nodes almost onto the next
        k = draw(st.integers(0, len(pts) - 1))
        pts[k, 1] += draw(st.sampled_from([0.499, 0.4999999, -0.4999])) * scale * aspect / ny
    elif kind == "inverted":
        k = draw(st.integers(0, len(cells) - 1))
        cells[k] = cells[k][[0, 2, 1]]
        if draw(st.booleans()) and len(pts) > 4:  # a node pushed through its neighbour
            pts[nx + 2 if len(pts) > nx + 2 else 0, 0] += 1.5 * scale / nx
    elif kind == "duplicate":
        pts = np.r_[pts, pts[:1] + draw(st.sampled_from([0.0, 1e-13])) * scale]
        cells = np.r_[cells, [[len(pts) - 1, cells[0][1], cells[0][2]]]]
    elif kind == "unused":
        pts = np.r_[pts, [[2.0 * scale, 2.0 * scale], [-scale, 0.5 * scale]]]
    elif kind == "degenerate":
        cells = np.r_[cells, [[cells[0][0], cells[0][0], cells[0][1]]]]
    elif kind == "offset":  # far from the origin
        pts = pts + draw(st.sampled_from([1e3, 1e8, 1e12])) * max(scale, 1.0)
    elif kind == "jitter":
        rng = np.random.default_rng(draw(st.integers(0, 2**16)))
        pts = pts + rng.uniform(-0.3, 0.3, pts.shape) * scale / max(nx, ny)
    return kind, pts, cells


def _write_mesh(path, pts, cells):
    import meshio
    meshio.write(str(path), meshio.Mesh(np.c_[pts, np.zeros(len(pts))], [("triangle", cells)]))


def _mesh_outcome(tmp_path_factory, m, **kw):
    kind, pts, cells = m
    path = tmp_path_factory.mktemp("mesh") / "m.vtu"
    _write_mesh(path, pts, cells)
    outcome("uniaxial_tension", {"mesh": str(path)}, **kw)


@settings(max_examples=40, **FUZZ)
@given(m=meshes())
def test_random_meshes_are_checked(tmp_path_factory, m):
    _mesh_outcome(tmp_path_factory, m, steps=0)


@pytest.mark.slow
@settings(max_examples=60, **FUZZ)
@given(m=meshes())
def test_random_meshes_step_finitely(tmp_path_factory, m):
    _mesh_outcome(tmp_path_factory, m)


def test_a_valid_random_mesh_steps_finitely(tmp_path):
    pts, cells = _grid(3, 4, 0.05, 0.1)
    pts[5] += [0.004, -0.003]
    path = tmp_path / "m.vtu"
    _write_mesh(path, pts, cells[::-1])
    assert outcome("uniaxial_tension", {"mesh": str(path)}) == "ran"


# ------------------------------------------------------------------ the five commands
ISSUE = [("thickness=1e300", "thickness"), ("eps_b=1e300", "eps_b"), ("E=1e300", "E"),
         ("strain_rate=1e-9", "strain_rate"), ("rho=1e-300", "rho")]


@pytest.mark.parametrize("item, field", ISSUE, ids=[i for i, _ in ISSUE])
def test_the_issue_commands_end_at_once_naming_the_input(tmp_path, capsys, item, field):
    import time

    from ti_swdvib.cli import main
    out = tmp_path / "out"
    t = time.perf_counter()
    rc = main(["run", "rock_tension", "--quiet", "--out", str(out), "--set", item])
    err = capsys.readouterr().err.strip()
    assert time.perf_counter() - t < 10
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {field}:"), err
    assert "Traceback" not in err and not (out / "summary.json").exists()


def test_a_long_run_is_refused_with_its_estimate_and_allowed_with_allow_long():
    with pytest.raises(sanity.TooLongError, match=r"cell-steps.*--allow-long") as e:
        prepare_scene("uniaxial_tension", h=0.04, strain_rate=1e-7)
    assert e.value.field == "strain_rate" and "strain_rate >=" in str(e.value)
    scene, est, _mod, _ = prepare_scene("uniaxial_tension", h=0.04, strain_rate=1e-7,
                                        allow_long=True)
    assert est.long and est.cell_steps > sanity.LIMITS["cell_steps"] and "cell-steps" in est.short()


def test_a_far_too_fine_mesh_is_refused_before_meshing():
    import time
    t = time.perf_counter()
    with pytest.raises(InputError) as e:
        prepare_scene("rock_tension", h=3e-5)  # ~1e7 cells: minutes of gmsh
    assert time.perf_counter() - t < 10
    assert e.value.field.startswith("h")


# ------------------------------------------------------------------ the command line
def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "ti_swdvib.cli", *args], capture_output=True,
                       text=True, env=env, cwd=cwd, timeout=120)
    return p.returncode, p.stderr.strip()


@pytest.mark.parametrize("sets, field", [
    (["thickness=1e300"], "thickness"),        # a derived quantity overflows
    (["strain_rate=1e-9"], "strain_rate"),     # the cost is above the limits
])
def test_cli_prints_one_line_and_exits_2(tmp_path, sets, field):
    args = ["run", "rock_tension", "--out", str(tmp_path / "o")]
    for s in sets:
        args += ["--set", s]
    rc, err = _cli(*args)
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith(f"error: {field}:"), err


def test_cli_internal_error_is_one_line_with_a_log_and_a_failed_folder(tmp_path):
    scene = tmp_path / "broken.py"
    scene.write_text("PARAMS = {}\n\ndef build(**params):\n    raise RuntimeError('boom')\n")
    out = tmp_path / "o"
    rc, err = _cli("run", str(scene), "--out", str(out))
    assert rc == 1 and len(err.splitlines()) == 1, err
    assert err.startswith("internal error: RuntimeError: boom (traceback in "), err
    log = Path(err.rsplit("traceback in ", 1)[1].rstrip(")"))
    assert "Traceback" in log.read_text() and "boom" in log.read_text()
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
