"""Scenes: a specimen, a material, boundary conditions and stop conditions, ready to run.

A scene file (``scenes/NAME.py``) defines ``PARAMS`` (name -> (default, unit, help, spec),
the specs of ti_swdvib.params) and ``build(**params) -> Scene``. This module holds what a
scene is (:class:`Scene`), where scene files are found and how they are loaded and
checked (:func:`list_scenes`, :func:`scene_module`, :func:`prepare_scene`), and the parts
the scene files build their scenes from (material and loading parameter rows, supports,
the quasi-static loading). Running a scene is ti_swdvib.runner's (``load_scene``).

Loading strategy (quasi-static by explicit dynamics; see :func:`quasi_static_damping`):
the loaded boundary moves at a constant, slow rate reached through a smooth (half-cosine)
start, :class:`SteadyRate`; mass-proportional damping C = c M with c a fraction
``damping`` of the specimen's lowest natural frequency omega_1 removes the start-up and
fracture transients. At constant boundary velocity the uniform quasi-static field has zero
acceleration, so the remaining error is the damping drag, of relative size about
(damping/3) (pi/2) (H/c_wave) strain_rate / strain; the scenes' defaults keep the peak within
1 % of a run four times slower (tests/test_loading_strategy.py). ``mode="dynamic"`` uses a
prescribed boundary velocity and no artificial damping (dynamic fracture).
"""
from __future__ import annotations

import difflib
import importlib.util
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path as _FsPath
from typing import Any, Callable

import numpy as np

from .errors import InputError
from .loading import SteadyRate
from .params import Choice, Real, validate

__all__ = ["Scene", "SCENES_DIR", "list_scenes", "scene_module", "prepare_scene",
           "axial_frequency", "quasi_static_damping", "uniaxial_supports", "material_params",
           "material_of", "loading_params", "steady_loading", "expected_time"]


# ------------------------------------------------------------------ the scene
@dataclass
class Scene:
    """Everything a run needs.

    setup(sim) -> dict of group ids (fixes and prescribes the boundaries);
    measure(sim, groups) -> dict of the scene's columns: at least ``strain``, ``stress``
    and ``load_progress``, plus extra columns named in ``columns``;
    stop: conditions that end ``run()`` by default, any of: ``load_progress`` (>=),
    ``strain`` (>=), ``drop`` (peak column below drop x peak after the peak), ``time``
    [s], ``steps``;
    peak: the column whose maximum is the summary's peak (``stress`` or ``load``);
    finish(run) -> dict of extra summary fields (e.g. residual_strain).
    """

    name: str
    params: dict
    mesh: Any
    material: Any
    effects: tuple
    setup: Callable
    measure: Callable
    damping: float = 0.0
    stop: dict = field(default_factory=dict)
    peak: str = "stress"
    columns: dict = field(default_factory=dict)  # extra history column -> unit
    expected_time: float | None = None  # [s], sizes the history sampling
    #: load progress at which a run to failure is expected to end (sizes the movie's frames)
    end_progress: float = 1.0
    rows: int = 400
    dt_safety: float = 0.9
    finish: Callable | None = None
    loading: dict = field(default_factory=dict)  # description of the loading, for the summary
    description: str = ""


# ------------------------------------------------------------------ finding and loading scene files
def _scenes_dir() -> _FsPath:
    """``ti_swdvib/scenes/`` of an installed wheel (pyproject maps the repository's
    ``scenes/`` there), else ``scenes/`` next to the package in a source checkout."""
    here = _FsPath(__file__).resolve().parent
    return here / "scenes" if (here / "scenes").is_dir() else here.parent / "scenes"


#: the scenes shipped with the package (see _scenes_dir)
SCENES_DIR = _scenes_dir()


def list_scenes(directory=None) -> list[str]:
    d = _FsPath(directory) if directory else SCENES_DIR
    return sorted(p.stem for p in d.glob("*.py") if not p.stem.startswith("_"))


def scene_module(name_or_path):
    """Import a scene file by name (in ``scenes/``) or by path."""
    s = str(name_or_path)
    p = _FsPath(s)
    if s.endswith(".py") or p.exists():
        if not p.is_file():
            raise InputError("scene", f"no scene file {s}")
        path = p.resolve()
    else:
        path = SCENES_DIR / f"{s}.py"
        if not path.is_file():
            known = list_scenes()
            near = difflib.get_close_matches(s, known, n=1, cutoff=0.5)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise InputError("scene", f"unknown scene {s!r}{hint} (known: {', '.join(known)})")
    modname = f"_ti_swdvib_scene_{path.stem}"
    spec = importlib.util.spec_from_file_location(modname, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[modname] = mod
    spec.loader.exec_module(mod)
    if not hasattr(mod, "build") or not hasattr(mod, "PARAMS"):
        raise InputError("scene", f"{path} defines no build() and PARAMS")
    return mod


def prepare_scene(name_or_path, *, arch="cpu", precision="f64", dt_safety=None,
                  allow_long=False, **params):
    """Validate, build and check a scene without running or allocating anything: returns
    (scene, estimate, module, caught warnings). Every derived quantity is checked and the
    cost estimated first (ti_swdvib.sanity): InputError names the input to blame,
    TooLongError (an InputError) a run above the cost limits unless ``allow_long``."""
    from . import sanity
    mod = scene_module(name_or_path)
    full = validate(mod.PARAMS, params)  # errors before any meshing
    if dt_safety is not None:
        if isinstance(dt_safety, bool) or not isinstance(dt_safety, (int, float)) \
                or not 0 < dt_safety <= 1:
            raise InputError("dt_safety", f"must be in (0, 1] (got {dt_safety})")
    sanity.precheck_material(mod, params, full, precision=precision, arch=arch,
                             dt_safety=dt_safety)
    sanity.precheck_params(mod, params, full, precision=precision, arch=arch,
                           allow_long=allow_long, dt_safety=dt_safety)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                scene = mod.build(**params)
        except InputError as exc:
            if exc.field in mod.PARAMS or exc.field.split(".")[0] == "mesh":
                raise
            # a quantity the scene derived (gmsh's geometry, a load path's times): name
            # the inputs that made it
            err = sanity.attribute_build_error(mod.PARAMS, full, exc)
            if err is None:
                raise
            raise err from exc
        except Exception as exc:  # noqa: BLE001 - a derived quantity overflowed, gmsh failed
            if not isinstance(exc, (ArithmeticError, ValueError)) and type(exc) is not Exception:
                raise
            err = sanity.attribute_build_error(mod.PARAMS, full, exc)
            if err is None:
                raise
            raise err from exc
    if dt_safety is not None:
        scene.dt_safety = float(dt_safety)
    est = sanity.check_scene(scene, mod.PARAMS, precision=precision, arch=arch,
                             allow_long=allow_long)
    return scene, est, mod, caught


# ------------------------------------------------------------------ parts of scene files
def axial_frequency(material, length: float) -> float:
    """Lowest axial natural frequency [rad/s] of a bar of ``length`` [m] fixed at one end and
    loaded at the other: pi c / (2 L)."""
    return math.pi * material.wave_speed / (2.0 * length)


def quasi_static_damping(omega_1: float, fraction: float) -> float:
    """Mass-proportional damping coefficient c [1/s] = fraction x omega_1 (damping ratio of
    the lowest mode fraction/2)."""
    return float(fraction) * float(omega_1)


def uniaxial_supports(bottom, top, X, path):
    """setup(sim) of a tension specimen: bottom nodes held in y (the left-most also in x,
    against rigid motion), top nodes moved in y along ``path``; the group is "top"."""
    anchor = bottom[np.argmin(X[bottom, 0])]

    def setup(sim):
        sim.fix(bottom, "y")
        sim.fix(anchor, "x")
        return {"top": sim.prescribe(top, path, (0.0, 1.0), "y")}
    return setup


def bar_supports_3d(bottom, top, X, path, axis: int):
    """setup(sim) of a 3D bar pulled along ``axis`` (1: y, 2: z): the bottom nodes held
    along it; of the bottom nodes, the one nearest the corner (min, min) of the two other
    axes also held in both, the one nearest (max, min) in the second (no rigid translation
    or rotation, lateral contraction free); the top nodes moved along the axis by
    ``path``; the group is "top"."""
    import numpy as np
    a0, a1 = (a for a in range(3) if a != axis)
    names = "xyz"
    lo, hi = X.min(0), X.max(0)
    B = X[bottom]
    anchor = bottom[np.argmin(np.hypot(B[:, a0] - lo[a0], B[:, a1] - lo[a1]))]
    roller = bottom[np.argmin(np.hypot(B[:, a0] - hi[a0], B[:, a1] - lo[a1]))]
    direction = tuple(1.0 if a == axis else 0.0 for a in range(3))

    def setup(sim):
        sim.fix(bottom, names[axis])
        sim.fix(anchor, names[a0] + names[a1])
        sim.fix(roller, names[a1])
        return {"top": sim.prescribe(top, path, direction, names[axis])}
    return setup


def material_params(E: float, rho: float, eps_y: float, alpha: float, nu: float = 0.2,
                    thickness: float = 1.0, regularization: str = "cell") -> dict:
    """PARAMS rows of the material (E, nu, rho, thickness, plane, eps_y, alpha, f_t,
    regularization, eps_theta, gamma_N) with a scene's defaults (docs/physics.md)."""
    from .material import GAMMA_N_TRIANGLE, ONSETS, REGULARIZATIONS
    return {
        "E": (E, "Pa", "Young's modulus", Real(0.0, None, open_lo=True)),
        "nu": (nu, "-", "Poisson ratio (at most 1/3 in plane stress, 1/4 in plane strain)",
               Real(-0.99, 1 / 3)),
        "rho": (rho, "kg/m^3", "density", Real(0.0, None, open_lo=True)),
        "thickness": (thickness, "m", "out-of-plane thickness", Real(0.0, None, open_lo=True)),
        "plane": ("stress", "-", "plane stress or plane strain", Choice("stress", "strain")),
        "eps_y": (eps_y, "-", "bond yield strain (scaled with eps_b when f_t is given)",
                  Real(0.0, None, open_lo=True)),
        "alpha": (alpha, "-", "hardening slope / elastic slope", Real(0.0, 0.999)),
        "f_t": (None, "Pa", "lab tensile strength: scales eps_y and eps_b (ratio kept) so the "
                "lattice has this strength at any mesh size (None: what eps_b gives; "
                "needs regularization cell)", Real(0.0, None, open_lo=True, none=True)),
        "regularization": (regularization, "-", "cell: a cell softens as a whole past its "
                           "peak, crack band per cell (mesh-objective strength); paper: Eq. 7 "
                           "per bond as printed", Choice(*REGULARIZATIONS)),
        "calibration": (None, "-", "isotropic: each cell's bond and corner stiffnesses fitted "
                        "so it responds isotropically (cells strain alike under a uniform "
                        "load); cauchy-born: Eq. 6 of the paper; None: isotropic with "
                        "regularization cell, cauchy-born with paper",
                        Choice("isotropic", "cauchy-born", none=True)),
        "plastic_flow": (None, "-", "cell: a cell yields as a whole (one plastic strain tensor, "
                         "cells yield alike under a uniform load); bond: each bond on its own "
                         "(the paper's law); None: cell with regularization cell, bond with "
                         "paper", Choice("cell", "bond", none=True)),
        "onset": (None, "-", "corrected: a cell's yield and softening criteria read its "
                  "strain through the inverse of the strain concentration the lattice itself "
                  "puts on it (measured at set-up under uniform stress), so cells the "
                  "isotropic fit leaves anisotropic do not fail early and the bulk strength is "
                  "f_t at any h (a tetrahedron reads the smaller of its own and that strain); "
                  "local: its own strain; None: corrected with regularization cell",
                  Choice(*ONSETS, none=True)),
        "eps_theta": (None, "-", "corner-angle strain at which a corner loses its stiffness, "
                      "as a fraction of its reference angle (None: never on its own)",
                      Real(0.0, None, open_lo=True, none=True)),
        "gamma_N": (GAMMA_N_TRIANGLE, "-", "gamma/N of Eq. 7 (regularization paper)",
                    Real(0.0, 10.0, open_lo=True)),
    }


#: the Material fields a scene's PARAMS may set
_MATERIAL_KEYS = ("E", "nu", "rho", "thickness", "plane", "eps_y", "eps_b", "alpha", "G_F",
                  "f_t", "regularization", "calibration", "plastic_flow", "onset", "eps_theta",
                  "gamma_N")


def material_of(p: dict, **given):
    """The Material of validated scene parameters ``p`` (each Material field that ``p``
    has, unless given)."""
    from .material import Material
    kw = {k: p[k] for k in _MATERIAL_KEYS if k in p}
    kw.update(given)
    return Material(**kw)


def loading_params(strain_rate: float, damping: float = 0.5, velocity: float = 1.0) -> dict:
    """PARAMS rows for ``mode``, ``strain_rate``, ``damping``, ``velocity``."""
    return {
        "mode": ("quasi-static", "-", "quasi-static (slow steady rate + damping) or dynamic "
                 "(prescribed velocity, no artificial damping)", Choice("quasi-static", "dynamic")),
        "strain_rate": (strain_rate, "1/s", "nominal strain rate of the quasi-static loading",
                        Real(0.0, None, open_lo=True)),
        "damping": (damping, "-", "mass-proportional damping c as a fraction of the lowest "
                    "natural frequency omega_1 (quasi-static mode)", Real(0.0, 10.0)),
        "velocity": (velocity, "m/s", "boundary velocity in dynamic mode", Real(0.0, None, open_lo=True)),
    }


def steady_loading(p: dict, material, length: float, omega_1: float | None = None):
    """(path, damping c [1/s], effects extra, loading description) for the boundary that
    moves a specimen of ``length`` [m] (strain = displacement / length).

    quasi-static: SteadyRate at strain_rate x length [m/s], smooth start over two periods
    of the lowest mode (omega_1, default the axial pi c / (2 length)), damping
    c = damping x omega_1. dynamic: Velocity(velocity) from t = 0, no damping.
    """
    from .loading import Velocity

    w1 = omega_1 if omega_1 is not None else axial_frequency(material, length)
    if p["mode"] == "dynamic":
        path = Velocity(p["velocity"])
        return path, 0.0, (), {"mode": "dynamic", "velocity": p["velocity"], "omega_1": w1}
    rise = 2.0 * (2.0 * math.pi / w1)
    path = SteadyRate(p["strain_rate"] * length, rise)
    c = quasi_static_damping(w1, p["damping"])
    extra = ("damping",) if c > 0 else ()
    return path, c, extra, {"mode": "quasi-static", "strain_rate": p["strain_rate"],
                            "rate": path.rate, "rise_time": rise, "omega_1": w1,
                            "damping_fraction": p["damping"], "damping_c": c}


def expected_time(path, displacement: float) -> float:
    """Time [s] for ``path`` to reach ``displacement`` [m]."""
    if isinstance(path, SteadyRate):
        return path.time_to(displacement)
    return displacement / path.velocity
