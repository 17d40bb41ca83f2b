"""Material parameters of the elastoplastic SW-DVIB model and their per-cell calibration.

Units are SI throughout: E in Pa, rho in kg/m^3, thickness in m, G_F in J/m^2 (N/m);
strains and alpha are dimensionless, eps_theta is a fraction of the reference angle.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import InputError

#: gamma/N of Eq. (7) for irregular triangles (Zhang et al.)
GAMMA_N_TRIANGLE = 0.33
#: gamma/N of Eq. (7) for irregular tetrahedra
GAMMA_N_TETRA = 0.15


def _number(name, value, allow_inf=False):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(name, f"must be a number (got {value!r})")
    value = float(value)
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise InputError(name, f"must be a finite number (got {value})")
    return value


@dataclass(frozen=True)
class Material:
    """Macroscopic parameters of a rock (or concrete) for the SW-DVIB lattice.

    E         Young's modulus [Pa], > 0
    nu        Poisson ratio [-]; the lattice can represent -1 < nu <= 1/3 (plane stress)
              or -1 < nu <= 1/4 (plane strain); at the limit the corner stiffness is zero
    rho       density [kg/m^3], > 0
    thickness out-of-plane thickness [m] of the 2D specimen, > 0
    plane     "stress" or "strain"
    eps_y     bond yield strain [-], > 0
    eps_b     bond strain at the peak force [-], >= eps_y (inf: no peak, no fracture)
    alpha     hardening slope as a fraction of the elastic bond stiffness, 0 <= alpha < 1
    G_F       fracture energy [J/m^2]; None = Case I (bond drops to zero at the peak)
    eps_theta corner-angle strain at which a corner loses its stiffness, as a fraction of
              its reference angle (Eq. 5); None = corners fail only when a bond of theirs breaks
    gamma_N   gamma/N of Eq. (7) (0.33 for triangles)
    """

    E: float
    nu: float = 0.2
    rho: float = 2700.0
    thickness: float = 1.0
    plane: str = "stress"
    eps_y: float = 1e-3
    eps_b: float = 2e-3
    alpha: float = 0.2
    G_F: float | None = None
    eps_theta: float | None = None
    gamma_N: float = GAMMA_N_TRIANGLE

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("E", _number("E", self.E))
        if self.E <= 0:
            raise InputError("E", f"must be > 0 Pa (got {self.E:g})")
        if self.plane not in ("stress", "strain"):
            raise InputError("plane", f"must be 'stress' or 'strain' (got {self.plane!r})")
        set_("nu", _number("nu", self.nu))
        lim = self.nu_limit(self.plane)
        if not (-1.0 < self.nu <= lim):
            raise InputError(
                "nu", f"must be in (-1, {lim:.4g}] for plane {self.plane} (got {self.nu:g}): "
                "beyond that the corner stiffness would be negative")
        for name in ("rho", "thickness"):
            v = _number(name, getattr(self, name))
            if v <= 0:
                raise InputError(name, f"must be > 0 (got {v:g})")
            set_(name, v)
        set_("eps_y", _number("eps_y", self.eps_y, allow_inf=True))
        if not self.eps_y > 0:
            raise InputError("eps_y", f"must be > 0 (got {self.eps_y:g})")
        set_("eps_b", _number("eps_b", self.eps_b, allow_inf=True))
        if self.eps_b < self.eps_y:
            raise InputError("eps_b", f"must be >= eps_y = {self.eps_y:g} (got {self.eps_b:g})")
        set_("alpha", _number("alpha", self.alpha))
        if not (0.0 <= self.alpha < 1.0):
            raise InputError("alpha", f"must be in [0, 1) (got {self.alpha:g})")
        if self.G_F is not None:
            set_("G_F", _number("G_F", self.G_F))
            if self.G_F < 0:
                raise InputError("G_F", f"must be >= 0 J/m^2 or None (got {self.G_F:g})")
        if self.eps_theta is not None:
            set_("eps_theta", _number("eps_theta", self.eps_theta, allow_inf=True))
            if self.eps_theta <= 0:
                raise InputError("eps_theta", f"must be > 0 or None (got {self.eps_theta:g})")
        set_("gamma_N", _number("gamma_N", self.gamma_N))
        if self.gamma_N <= 0:
            raise InputError("gamma_N", f"must be > 0 (got {self.gamma_N:g})")

    # -- elastic constants --------------------------------------------------------------
    @staticmethod
    def nu_limit(plane: str) -> float:
        """Largest Poisson ratio the triangle lattice represents (corner stiffness >= 0)."""
        return 1.0 / 3.0 if plane == "stress" else 0.25

    @property
    def K2(self) -> float:
        """2D (area) bulk modulus [Pa] for the chosen plane condition."""
        E, nu = self.E, self.nu
        if self.plane == "stress":
            return E / (2.0 * (1.0 - nu))
        return E / (2.0 * (1.0 + nu) * (1.0 - 2.0 * nu))

    @property
    def mu(self) -> float:
        """Shear modulus [Pa]."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def mu3(self) -> float:
        """Shear modulus carried by the corner angles [Pa] (PHYSICS.md: mu - K2/2), in a
        closed form that is exactly 0 at the Poisson limit."""
        E, nu = self.E, self.nu
        if self.plane == "stress":
            return max(E * (1.0 - 3.0 * nu) / (4.0 * (1.0 - nu * nu)), 0.0)
        return max(E * (1.0 - 4.0 * nu) / (4.0 * (1.0 + nu) * (1.0 - 2.0 * nu)), 0.0)

    @property
    def E_plane(self) -> float:
        """In-plane Young's modulus [Pa] a 2D test measures (E/(1-nu^2) in plane strain)."""
        return self.E if self.plane == "stress" else self.E / (1.0 - self.nu ** 2)

    @property
    def nu_plane(self) -> float:
        """In-plane Poisson ratio a 2D test measures (nu/(1-nu) in plane strain)."""
        return self.nu if self.plane == "stress" else self.nu / (1.0 - self.nu)

    @property
    def wave_speed(self) -> float:
        """P-wave speed of the 2D medium [m/s]: sqrt(E_plane / (rho (1 - nu_plane^2)))."""
        return math.sqrt(self.E_plane / (self.rho * (1.0 - self.nu_plane ** 2)))

    @property
    def shear_wave_speed(self) -> float:
        """Shear wave speed [m/s]."""
        return math.sqrt(self.mu / self.rho)

    @property
    def eps_hat(self) -> float:
        """Bond strain-equivalent of the peak force, eps_y + alpha (eps_b - eps_y)."""
        return self.eps_y + self.alpha * (self.eps_b - self.eps_y)

    def replace(self, **changes) -> "Material":
        d = asdict(self)
        d.update(changes)
        return Material(**d)

    def to_dict(self) -> dict:
        return asdict(self)

    def max_cell_size(self) -> float:
        """Largest sqrt(cell area) [m] whose bonds can dissipate G_F on a softening branch.

        PHYSICS.md, crack-band limit: sqrt(V) <= (gamma/N) 3 G_F / (2 K2 eps_hat^2).
        inf without fracture energy (Case I) or without a peak.
        """
        if self.G_F is None or math.isinf(self.eps_b):
            return math.inf
        return self.gamma_N * 3.0 * self.G_F / (2.0 * self.K2 * self.eps_hat ** 2)


@dataclass
class Calibration:
    """Per-cell, per-bond and per-corner parameters of a mesh (SoA numpy arrays).

    l0 (m,3) [m], k (m,3) [N/m], eps_f (m,3) [-], theta0 (m,3) [rad], lam (m,) [J/rad^2],
    area (m,) [m^2], node_mass (n,) [kg]; bond e joins local nodes (e, (e+1) % 3).
    eps_y, eps_b, alpha are the bond-law constants the kernels use (eps_y = eps_b when
    plasticity is not simulated: the bond is then elastic up to its peak).
    """

    l0: np.ndarray
    k: np.ndarray
    eps_f: np.ndarray
    theta0: np.ndarray
    lam: np.ndarray
    area: np.ndarray
    node_mass: np.ndarray
    eps_y: float
    eps_b: float
    alpha: float
    eps_theta: float
    snapback_cells: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def cell_geometry(points: np.ndarray, cells: np.ndarray):
    """Areas (m,), edge lengths (m,3) and corner angles (m,3) of CCW triangles.

    Edge e joins local nodes e and (e+1)%3; corner i is at local node i.
    """
    x = points[cells]  # (m,3,2)
    d = np.roll(x, -1, axis=1) - x  # edge vectors e: x[e+1] - x[e]
    l0 = np.sqrt((d ** 2).sum(-1))
    a = x[:, [1, 2, 0]] - x  # to the next node
    b = x[:, [2, 0, 1]] - x  # to the previous node
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = (a * b).sum(-1)
    theta0 = np.arctan2(cross, dot)
    area = 0.5 * cross[:, 0]
    return area, l0, theta0


def calibrate(material: Material, points: np.ndarray, cells: np.ndarray,
              plasticity: bool = True, fracture: bool = True,
              strict: bool = False) -> Calibration:
    """Calibrate every cell from its own geometry (PHYSICS.md, 2D Cauchy-Born).

    k_edge = 4 K2 V t / (3 l0^2), lambda = 2 mu3 V t / sum sin^2(theta0), and eps_f of
    Eq. (7). Cells too large to dissipate G_F on a softening branch (the crack-band limit)
    get eps_f = eps_b (brittle) and are reported with a warning; ``strict`` makes that an
    error instead.
    """
    m = material
    area, l0, theta0 = cell_geometry(points, cells)
    if np.any(area <= 0):
        raise InputError("mesh", "cells must be counter-clockwise with positive area")
    t = m.thickness
    k = 4.0 * m.K2 * (area * t)[:, None] / (3.0 * l0 ** 2)
    s2 = (np.sin(theta0) ** 2).sum(axis=1)
    lam = 2.0 * m.mu3 * area * t / s2

    eps_y = m.eps_y if plasticity else m.eps_b
    eps_b = m.eps_b
    alpha = m.alpha
    eps_hat = eps_y + alpha * (eps_b - eps_y)
    snap = np.zeros(0, np.int64)
    if not fracture or math.isinf(eps_b):
        eps_f = np.full_like(l0, math.inf)
        eps_b = math.inf
    elif m.G_F is None:
        eps_f = np.full_like(l0, eps_b)
    else:
        f_b = k * l0 * eps_hat  # peak bond force [N]
        with np.errstate(divide="ignore"):
            eps_f = (1.0 - alpha) * (eps_b - eps_y) + \
                m.gamma_N * 2.0 * m.G_F * np.sqrt(area)[:, None] * t / (f_b * l0)
        bad = eps_f < eps_b
        if np.any(bad):
            snap = np.nonzero(bad.any(axis=1))[0]
            lim = m.gamma_N * 3.0 * m.G_F / (2.0 * m.K2 * eps_hat ** 2)
            msg = (f"{len(snap)} of {len(cells)} cells are larger than the crack-band limit "
                   f"sqrt(area) <= {lim:.3g} m for G_F = {m.G_F:g} J/m^2 (largest here "
                   f"{np.sqrt(area.max()):.3g} m): their bonds fail at the peak (eps_f = eps_b) "
                   "and dissipate less than G_F; refine where cracks run")
            if strict:
                raise InputError("h", msg)
            warnings.warn(msg, stacklevel=2)
            eps_f = np.where(bad, eps_b, eps_f)
    node_mass = np.zeros(len(points))
    np.add.at(node_mass, cells.ravel(), np.repeat(m.rho * area * t / 3.0, 3))
    eps_theta = math.inf if (m.eps_theta is None or not fracture) else m.eps_theta
    return Calibration(l0=l0, k=k, eps_f=eps_f, theta0=theta0, lam=lam, area=area,
                       node_mass=node_mass, eps_y=float(eps_y), eps_b=float(eps_b),
                       alpha=float(alpha), eps_theta=float(eps_theta), snapback_cells=snap)
