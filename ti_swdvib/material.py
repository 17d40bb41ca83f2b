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
#: how fracture energy regularises softening: "cell" (one softening onset per cell, the
#: crack band applied per cell; mesh-objective strength) or "paper" (Eq. 7 per bond, as
#: printed; the strength then depends on the cell size, docs/physics.md)
REGULARIZATIONS = ("cell", "paper")
#: bond directions of the orientation average in uniaxial_response
_N_DIRECTIONS = 720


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
    gamma_N   gamma/N of Eq. (7) (0.33 for triangles; used by regularization "paper")
    regularization  "cell" (default): a cell starts to soften, all its bonds and corners
              together, when its largest principal stress reaches E' eps_b (the elastic
              stress of its strain, E' the in-plane modulus), and the softening
              is set so that a crack band one cell wide dissipates G_F: the strength does
              not depend on the cell size. "paper": Eq. (7) per bond, as printed.
    f_t       tensile strength [Pa] of the material (uniaxial, homogeneous); None = what
              eps_y, eps_b and alpha give (``strength``). Given, eps_y and eps_b are both
              scaled (their ratio and alpha kept) so that ``strength`` equals f_t, at any
              cell size. Needs regularization "cell".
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
    regularization: str = "cell"
    f_t: float | None = None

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
        if self.regularization not in REGULARIZATIONS:
            raise InputError("regularization", f"must be one of {', '.join(REGULARIZATIONS)} "
                             f"(got {self.regularization!r})")
        if self.f_t is not None:
            set_("f_t", _number("f_t", self.f_t))
            if self.f_t <= 0:
                raise InputError("f_t", f"must be > 0 Pa or None (got {self.f_t:g})")
            if self.regularization != "cell":
                raise InputError("f_t", "needs regularization 'cell': with the paper's "
                                 "bond-level Eq. (7) the strength depends on the cell size")
            if math.isinf(self.eps_b):
                raise InputError("f_t", "needs a finite eps_b (the shape of the bond law)")
            # the bond law is piecewise linear and homogeneous: scaling eps_y and eps_b by s
            # scales the whole stress-strain curve, so one evaluation gives the factor
            scale = self.f_t / uniaxial_strength(self)
            if not (math.isfinite(scale) and scale > 0):
                raise InputError("f_t", f"gives no finite bond strains (scale {scale:g})")
            if abs(scale - 1.0) > 1e-12:
                set_("eps_y", self.eps_y * scale)
                set_("eps_b", self.eps_b * scale)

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
        """Shear modulus carried by the corner angles [Pa] (docs/physics.md: mu - K2/2), in a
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

    @property
    def strength(self) -> float:
        """Uniaxial tensile strength [Pa] of the lattice in a homogeneous test, with
        regularization "cell": the stress at which its cells start to soften, the same at
        every cell size (``uniaxial_strength``). With "paper" this is the stress at the
        first bond peak; the peak a test measures is higher and grows as cells shrink."""
        return uniaxial_strength(self)

    def replace(self, **changes) -> "Material":
        d = asdict(self)
        d.update(changes)
        return Material(**d)

    def to_dict(self) -> dict:
        return asdict(self)

    def max_cell_size(self, plasticity: bool = True) -> float:
        """The crack-band limit [m]: the largest cell that can dissipate G_F on a softening
        branch (docs/physics.md). "cell": the cell's width across the crack,
        w <= 2 G_F E' / f_t^2 (E' the in-plane modulus); "paper": sqrt(V) <=
        (gamma/N) 3 G_F / (2 K2 eps_hat^2). inf without fracture energy (Case I) or peak.
        ``plasticity`` False: the bond law the kernels use without the plasticity effect
        (elastic up to eps_b)."""
        if self.G_F is None or math.isinf(self.eps_b):
            return math.inf
        if self.regularization == "cell":
            *_, band, s0 = _cell_constants(self, plasticity)
            return band / s0
        ey = self.eps_y if plasticity else self.eps_b
        return _paper_limit(self, ey + self.alpha * (self.eps_b - ey))


def _cell_constants(m: Material, plasticity: bool):
    """(eps_y, eps_b, f_t [Pa], band [m], s0) of regularization "cell" with the bond law the
    kernels use (elastic up to eps_b without the plasticity effect, scaled to f_t if the
    material asks for it); the crack-band limit is band / s0 = 2 G_F E' / f_t^2."""
    eps_y = m.eps_y if plasticity else m.eps_b
    eps_b = m.eps_b
    if m.f_t is not None and not plasticity:
        eps_b = eps_y = m.eps_b * m.f_t / uniaxial_strength(m, plasticity=False)
    f_t = uniaxial_strength(m.replace(eps_y=eps_y, eps_b=eps_b, f_t=None))
    band = 0.0 if m.G_F is None else 2.0 * m.G_F / f_t
    return eps_y, eps_b, f_t, band, f_t / m.E_plane


def _paper_limit(m: Material, eps_hat: float) -> float:
    """Crack-band limit [m] of Eq. 7 per bond: sqrt(V) <= (gamma/N) 3 G_F / (2 K2 eps_hat^2)."""
    return m.gamma_N * 3.0 * m.G_F / (2.0 * m.K2 * eps_hat ** 2)


def _bond_directions(n=_N_DIRECTIONS):
    phi = (np.arange(n) + 0.5) * (math.pi / n)
    return np.cos(phi), np.sin(phi)


def uniaxial_response(material: Material, strains, plasticity: bool = True):
    """Homogeneous uniaxial-stress response of the lattice before softening: (stress [Pa],
    lateral strain [-]) at each axial strain of ``strains`` (increasing, >= 0).

    Cauchy-Born on an isotropic distribution of bond directions (the calibration's own
    assumption, docs/physics.md): a bond along n has strain n.eps.n and the monotonic
    force of the bond law (elastic, then hardening from eps_y; no softening), the corners
    add 2 mu3 dev(eps); the lateral strain makes the lateral stress zero.
    """
    m = material
    ey = m.eps_y if plasticity else m.eps_b
    c, s = _bond_directions()
    c2, s2 = c * c, s * s
    K2, mu3 = m.K2, m.mu3

    def stress(exx, eyy):
        e = exx * c2 + eyy * s2
        g = np.where(e > ey, ey + m.alpha * (e - ey), e)
        dev = 0.5 * (exx - eyy)
        return (4.0 * K2 * np.mean(g * c2) + 2.0 * mu3 * dev,
                4.0 * K2 * np.mean(g * s2) - 2.0 * mu3 * dev)

    sig, lat = [], []
    for exx in np.asarray(strains, float):
        lo, hi = -exx, 0.0  # sigma_yy rises with eps_yy: bisection on the lateral strain
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if stress(exx, mid)[1] > 0.0:
                hi = mid
            else:
                lo = mid
        eyy = 0.5 * (lo + hi)
        sig.append(stress(exx, eyy)[0])
        lat.append(eyy)
    return np.array(sig), np.array(lat)


def onset_coefficients(material: Material):
    """(c_tr, c_1) of the equivalent strain of the softening onset, c_tr tr(eps) + c_1 eps_1:
    the largest principal stress of the isotropic elastic response, (K2 - mu) tr(eps) +
    2 mu eps_1, over the in-plane modulus E' (uniaxial tension gives the axial strain)."""
    m = material
    return (m.K2 - m.mu) / m.E_plane, 2.0 * m.mu / m.E_plane


def uniaxial_strength(material: Material, plasticity: bool = True) -> float:
    """Stress [Pa] of the homogeneous uniaxial response when the onset's equivalent strain
    (``onset_coefficients``) reaches eps_b: where regularization "cell" starts to soften
    (inf without a peak). The axial strain at that point is found by secant iterations
    (the equivalent strain is the axial strain up to the plastic change of the lateral
    contraction)."""
    m = material
    if math.isinf(m.eps_b):
        return math.inf
    c_tr, c_1 = onset_coefficients(m)

    def residual(exx):
        sig, lat = uniaxial_response(m, [exx], plasticity)
        return c_tr * (exx + lat[0]) + c_1 * exx - m.eps_b, sig[0]

    x0, x1 = m.eps_b, 1.05 * m.eps_b
    (f0, s0), (f1, s1) = residual(x0), residual(x1)
    for _ in range(30):
        if f1 == 0.0 or f1 == f0:
            break
        x0, x1, f0 = x1, x1 - f1 * (x1 - x0) / (f1 - f0), f1
        f1, s1 = residual(x1)
        if abs(f1) <= 1e-14 * m.eps_b:
            break
    return float(s1)


@dataclass
class Calibration:
    """Per-cell, per-bond and per-corner parameters of a mesh (SoA numpy arrays).

    l0 (m,3) [m], k (m,3) [N/m], eps_f (m,3) [-], theta0 (m,3) [rad], lam (m,) [J/rad^2],
    area (m,) [m^2], node_mass (n,) [kg]; bond e joins local nodes (e, (e+1) % 3).
    eps_y, eps_b, alpha are the bond-law constants the kernels use (eps_y = eps_b when
    plasticity is not simulated: the bond is then elastic up to its peak).

    regularization "cell" (with fracture): the bonds harden without a peak of their own
    (eps_b and eps_f inf) and the cell softens as a whole once its equivalent strain
    c_tr tr(eps) + c_1 eps_1 (the largest principal stress of the elastic response over E')
    passes kappa0 [-]; s0 [-] is the elastic strain at the peak (f_t / E'), band
    [m] = 2 G_F / f_t (0: Case I, the cell fails at the peak) and f_t [Pa] the strength.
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
    #: the crack-band limit [m] of these effects (Material.max_cell_size), inf without G_F
    crack_band_limit: float = math.inf
    regularization: str = "paper"
    kappa0: float = math.inf
    s0: float = 0.0
    band: float = 0.0
    f_t: float = math.inf
    c_tr: float = 0.0
    c_1: float = 1.0

    @property
    def cell_softening(self) -> bool:
        """True when the cells soften as a whole (regularization "cell" with fracture)."""
        return self.regularization == "cell" and math.isfinite(self.kappa0)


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
    """Calibrate every cell from its own geometry (docs/physics.md, 2D Cauchy-Born).

    k_edge = 4 K2 V t / (3 l0^2), lambda = 2 mu3 V t / sum sin^2(theta0); with fracture,
    the cell softening constants (regularization "cell") or eps_f of Eq. (7) per bond
    ("paper"). Cells too large to dissipate G_F on a softening branch (the crack-band limit)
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
    soft = {}
    lim = math.inf  # the crack-band limit [m], inf without fracture energy
    if fracture and math.isfinite(eps_b) and m.regularization == "cell":
        eps_y, eps_b, f_t, band, s0 = _cell_constants(m, plasticity)
        c_tr, c_1 = onset_coefficients(m)
        soft = dict(regularization="cell", kappa0=float(eps_b), s0=s0,
                    band=float(band), f_t=float(f_t), c_tr=c_tr, c_1=c_1)
        if m.G_F is not None:
            # a cell wider across the crack than the limit would snap back: it fails at the
            # peak (kappa_f = kappa0) and dissipates less than G_F
            lim = band / s0
            widest = l0.max(axis=1)
            snap = np.nonzero(widest > lim)[0]
            if len(snap):
                msg = (f"{len(snap)} of {len(cells)} cells are larger than the crack-band "
                       f"limit (width across the crack <= 2 G_F E'/f_t^2 = {lim:.3g} m for "
                       f"G_F = {m.G_F:g} J/m^2; longest edge here {widest.max():.3g} m): cracking "
                       "in some directions, they fail at the peak and dissipate less than "
                       "G_F; refine where cracks run")
                if strict:
                    raise InputError("h", msg)
                warnings.warn(msg, stacklevel=2)
        eps_f = np.full_like(l0, math.inf)
        eps_b = math.inf  # the bonds themselves only harden
    elif not fracture or math.isinf(eps_b):
        eps_f = np.full_like(l0, math.inf)
        eps_b = math.inf
    elif m.G_F is None:
        eps_f = np.full_like(l0, eps_b)
    else:
        f_b = k * l0 * eps_hat  # peak bond force [N]
        with np.errstate(divide="ignore"):
            eps_f = (1.0 - alpha) * (eps_b - eps_y) + \
                m.gamma_N * 2.0 * m.G_F * np.sqrt(area)[:, None] * t / (f_b * l0)
        lim = _paper_limit(m, eps_hat)
        bad = eps_f < eps_b
        if np.any(bad):
            snap = np.nonzero(bad.any(axis=1))[0]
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
                       alpha=float(alpha), eps_theta=float(eps_theta), snapback_cells=snap,
                       crack_band_limit=float(lim), **soft)
