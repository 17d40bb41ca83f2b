"""ti_swdvib: the elastoplastic SW-DVIB lattice model of fracture in rock, on Taichi."""
__version__ = "0.1.0"

from .effects import Effects  # noqa: E402
from .errors import InputError, InstabilityError, MeshError  # noqa: E402
from .loading import Hold, PiecewiseLinear, Ramp, Velocity  # noqa: E402
from .material import Material  # noqa: E402


def __getattr__(name):
    # heavy modules (taichi, gmsh) load on first use
    if name == "Simulation":
        from .simulation import Simulation
        return Simulation
    if name == "Mesh":
        from .mesh import Mesh
        return Mesh
    if name == "load_scene":
        from .runner import load_scene
        return load_scene
    if name == "Scene":
        from .scene import Scene
        return Scene
    raise AttributeError(name)


__all__ = ["Effects", "InputError", "InstabilityError", "MeshError", "Hold", "PiecewiseLinear",
           "Ramp", "Velocity", "Material", "Simulation", "Mesh", "load_scene", "Scene"]
