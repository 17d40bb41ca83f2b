"""A wheel of the package works on its own: it ships the scenes.

Builds the wheel from a copy of the source tree (no network: ``--no-build-isolation
--no-index`` with this interpreter's setuptools and wheel), installs it with pip into a
fresh virtual environment (``--no-deps``; the dependencies are borrowed from this
interpreter's site-packages by a .pth line, which does not run the .pth files there, so an
editable install of the repository stays invisible), and from a folder outside the
repository lists the scenes, runs one by name and a user's scene file by path.
"""
import importlib.util
import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENES = ("precracked_plate", "rock_tension", "three_point_bending", "uniaxial_tension")
IGNORE = shutil.ignore_patterns(".venv", "outputs", "build", "dist", ".git", "__pycache__",
                                "*.egg-info", ".pytest_cache")


def _can_build_offline() -> str | None:
    try:
        import setuptools
    except ImportError:
        return "setuptools is not installed"
    major_minor = tuple(int(x) for x in setuptools.__version__.split(".")[:2])
    if major_minor < (64, 0):
        return f"setuptools {setuptools.__version__} < 64"
    if major_minor < (70, 1) and importlib.util.find_spec("wheel") is None:
        return "an offline wheel build needs the 'wheel' package (or setuptools >= 70.1)"
    import pip
    if tuple(int(x) for x in pip.__version__.split(".")[:2]) < (22, 3):
        return f"pip {pip.__version__} has no --python (22.3+)"
    return None


def _run(cmd, cwd, timeout=300, env=None):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True,
                       timeout=timeout, env=env)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))}\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}"
    return p.stdout


def _run_together(cmds, cwd, timeout=300, env=None):
    """_run of each command of ``cmds``, all started at once; their stdouts, in order."""
    procs = [subprocess.Popen([str(c) for c in cmd], cwd=cwd, env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for cmd in cmds]
    try:
        outs = [p.communicate(timeout=timeout) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for cmd, p, (out, err) in zip(cmds, procs, outs):
        assert p.returncode == 0, f"{' '.join(map(str, cmd))}\nstdout:\n{out}\nstderr:\n{err}"
    return [out for out, _ in outs]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    why = _can_build_offline()
    if why:
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
          "--no-index", "-q", "-w", tmp / "dist", "./src"], cwd=tmp)
    wheels = list((tmp / "dist").glob("ti_swdvib-*.whl"))
    assert len(wheels) == 1, wheels
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index",
          "-q", wheels[0]], cwd=tmp)
    purelib = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                        cwd=tmp).strip())
    deps = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]]
            if Path(p).is_dir()]
    (purelib / "_ti_swdvib_test_deps.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    work = tmp / "elsewhere"  # not the repository: nothing is found through the cwd
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return {"venv": venv, "py": py, "work": work, "env": env, "wheel": wheels[0]}


def test_wheel_ships_the_scenes(installed):
    import zipfile
    names = zipfile.ZipFile(installed["wheel"]).namelist()
    for s in SCENES:
        assert f"ti_swdvib/scenes/{s}.py" in names
    out = _run([installed["py"], "-c", "import ti_swdvib, ti_swdvib.scene as s; "
                "print(ti_swdvib.__file__); print(s.SCENES_DIR)"],
               cwd=installed["work"], env=installed["env"])
    pkg, scenes_dir = out.split()
    venv = str(installed["venv"].resolve())
    assert pkg.startswith(venv) and scenes_dir.startswith(venv), out  # not the repository's


def test_installed_cli_lists_and_runs_scenes(installed):
    cli = installed["venv"] / "bin" / "ti-swdvib"
    work, env = installed["work"], installed["env"]
    # a user's own scene file, by path
    shutil.copy(ROOT / "scenes" / "uniaxial_tension.py", work / "my_strip.py")
    # three commands that do not depend on each other, started together (each steps on one
    # core; two cores take them in about half the time)
    listing, _, _ = _run_together(
        [[cli, "scenes"],
         [cli, "run", "rock_tension", "--set", "h=4e-3", "--set", "h_tip=1.5e-3", "--quiet",
          "--out", "rt"],
         [cli, "run", "my_strip.py", "--set", "h=8e-3", "--set", "t_max=2e-5", "--quiet",
          "--out", "mine"]], cwd=work, env=env)
    for s in SCENES:
        assert f"\n{s}: " in "\n" + listing, listing
    s = json.loads((work / "rt" / "summary.json").read_text())
    assert s["status"] == "complete" and s["peak_stress"] > 1e6
    assert (work / "rt" / "final.png").is_file()
    s = json.loads((work / "mine" / "summary.json").read_text())
    assert s["status"] == "complete" and s["steps"] > 0
