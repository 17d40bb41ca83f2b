"""Material parameters of the elastoplastic SW-DVIB model and their per-cell calibration.

Units are SI throughout: E in Pa, rho in kg/m^3, thickness in m, G_F in J/m^2 (N/m);
strains and alpha are dimensionless, eps_theta is a fraction of the reference angle.
"""
from __future__ import annotations

import functools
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
#: how a triangle's bond and corner stiffnesses are set (docs/physics.md)
CALIBRATIONS = ("isotropic", "cauchy-born")
#: what yields: the cell as a whole (one plastic strain tensor) or each bond on its own
PLASTIC_FLOWS = ("cell", "bond")
#: what strain a cell's yield and softening criteria read (regularization "cell"): its own
#: strain through the inverse of the lattice's strain concentration in it ("corrected") or
#: its own strain as it is ("local"); docs/physics.md
ONSETS = ("corrected", "local")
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
              or -1 < nu <= 1/4 (plane strain, and tetrahedra: a Material does not know
              its mesh, so ``calibrate`` checks the 3D limit); at the limit the corner
              stiffness is zero
    rho       density [kg/m^3], > 0
    thickness out-of-plane thickness [m] of the 2D specimen, > 0 (unused in 3D)
    plane     "stress" or "strain" (2D only; unused in 3D)
    eps_y     bond yield strain [-], > 0
    eps_b     bond strain at the peak force [-], >= eps_y (inf: no peak, no fracture)
    alpha     hardening slope as a fraction of the elastic bond stiffness, 0 <= alpha < 1
    G_F       fracture energy [J/m^2]; None = Case I (bond drops to zero at the peak)
    eps_theta corner-angle strain at which a corner loses its stiffness, as a fraction of
              its reference angle (Eq. 5); None = corners fail only when a bond of theirs breaks
    gamma_N   gamma/N of Eq. (7) (0.33 for triangles; used by regularization "paper"); with
              tetrahedra the default 0.33 stands for the tetrahedron's 0.15 (``calibrate``)
    regularization  "cell" (default): a cell starts to soften, all its bonds and corners
              together, when its largest principal stress reaches E' eps_b (the elastic
              stress of its strain, E' the in-plane modulus), and the softening
              is set so that a crack band one cell wide dissipates G_F: the strength does
              not depend on the cell size. "paper": Eq. (7) per bond, as printed.
    f_t       tensile strength [Pa] of the material (uniaxial, homogeneous); None = what
              eps_y, eps_b and alpha give (``strength``). Given, eps_y and eps_b are both
              scaled (their ratio and alpha kept) so that ``strength`` equals f_t, at any
              cell size. Needs regularization "cell".
    calibration  how each triangle's bond and corner stiffnesses are set: "isotropic" (one
              stiffness per bond and per corner, fitted so the cell's elastic response is
              isotropic, ``ti_swdvib.isotropic``: under a uniform load all cells strain
              alike, so no cell reaches the peak early) or "cauchy-born" (Eq. 6 of the
              paper: one formula for the bonds and one lambda per cell, isotropic only on
              average over cells). None (default): isotropic with regularization "cell",
              cauchy-born with "paper", so the paper's model stays as printed. Tetrahedra
              use the Cauchy-Born calibration with the mesh-measured relaxation.
    plastic_flow  "cell": a cell (triangle or tetrahedron) yields as a whole (Rankine with
              linear hardening on one plastic strain tensor per cell, its bonds and corners
              acting about it, ``physics/flow.py``), with its yield at eps_y and its
              hardening set so that the homogeneous uniaxial peak (f_t at its strain) is the
              bond law's; "bond": each bond yields on its own (the paper's bond law). None
              (default): cell with regularization "cell", bond with "paper".
    onset     what a cell's yield and softening criteria read (regularization "cell"):
              "corrected" (the default there) its strain through the inverse of the
              concentration the lattice itself puts on it (``ti_swdvib.concentration``:
              measured at set-up under uniform stress on the whole boundary, where the
              body strains uniformly), so a cell the isotropic fit leaves anisotropic, or
              its neighbour, does not start to soften before the body it stands for;
              notches, cracks and supports still concentrate strain. A tetrahedron reads
              the smaller of its own and its corrected strain (docs/physics_3d.md).
              "local": the cell's own strain.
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
    calibration: str | None = None
    plastic_flow: str | None = None
    onset: str | None = None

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
        for name, allowed, cell_only, why in (
                ("calibration", CALIBRATIONS, None, ""),
                ("plastic_flow", PLASTIC_FLOWS, "cell",
                 "the cell softens as a whole after it yields as a whole"),
                ("onset", ONSETS, "corrected", "it corrects the cell's softening onset")):
            value = getattr(self, name)
            if value is not None and value not in allowed:
                raise InputError(name, f"must be one of {', '.join(allowed)} or None "
                                 f"(got {value!r})")
            if cell_only is not None and value == cell_only and self.regularization != "cell":
                raise InputError(name, f"{value} needs regularization 'cell' ({why})")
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

    @property
    def stiffness_fit(self) -> str:
        """The calibration of the triangles' stiffnesses this material uses ("isotropic" or
        "cauchy-born"; ``calibration`` None picks it from the regularization)."""
        if self.calibration is not None:
            return self.calibration
        return "isotropic" if self.regularization == "cell" else "cauchy-born"

    @property
    def flow(self) -> str:
        """What yields ("cell" or "bond"; ``plastic_flow`` None picks it from the
        regularization)."""
        if self.plastic_flow is not None:
            return self.plastic_flow
        return "cell" if self.regularization == "cell" else "bond"

    @property
    def onset_rule(self) -> str:
        """What the cells' criteria read ("corrected" or "local"; ``onset`` None: corrected
        with regularization "cell")."""
        if self.onset is not None:
            return self.onset
        return "corrected" if self.regularization == "cell" else "local"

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

    def max_cell_size(self, plasticity: bool = True, dim: int = 2) -> float:
        """The crack-band limit [m]: the largest cell that can dissipate G_F on a softening
        branch (docs/physics.md). "cell": the cell's width across the crack,
        w <= 2 G_F E' / f_t^2 (E' the in-plane modulus, E in 3D); "paper": sqrt(V) <=
        (gamma/N) 3 G_F / (2 K2 eps_hat^2) in 2D, V^(1/3) <= (gamma/N) 4 G_F /
        (3 K eps_hat^2) in 3D (``dim`` 3: tetrahedra, docs/physics_3d.md). inf without
        fracture energy (Case I) or peak. ``plasticity`` False: the bond law the kernels
        use without the plasticity effect (elastic up to eps_b)."""
        if self.G_F is None or math.isinf(self.eps_b):
            return math.inf
        if dim == 3:
            return _limit_3d(self, plasticity)
        if self.regularization == "cell":
            band, s0 = _cell_constants(self, plasticity)[3:5]
            return band / s0
        ey = self.eps_y if plasticity else self.eps_b
        return _paper_limit(self, ey + self.alpha * (self.eps_b - ey))


def _cell_constants(m: Material, plasticity: bool):
    """(eps_y, eps_b, f_t [Pa], band [m], s0, eps_pk) of regularization "cell" with the bond
    law the kernels use (elastic up to eps_b without the plasticity effect, scaled to f_t if
    the material asks for it), eps_pk the axial strain of the homogeneous peak; the
    crack-band limit is band / s0 = 2 G_F E' / f_t^2."""
    eps_y = m.eps_y if plasticity else m.eps_b
    eps_b = m.eps_b
    if m.f_t is not None and not plasticity:
        eps_b = eps_y = m.eps_b * m.f_t / uniaxial_strength(m, plasticity=False)
    f_t, eps_pk = uniaxial_peak(m.replace(eps_y=eps_y, eps_b=eps_b, f_t=None))
    band = 0.0 if m.G_F is None else 2.0 * m.G_F / f_t
    return eps_y, eps_b, f_t, band, f_t / m.E_plane, eps_pk


def _cell_flow_constants(m: Material, eps_y: float, s0: float, eps_pk: float, c_tr: float,
                         c_1: float, dim: int = 2) -> dict:
    """The Calibration fields of cell flow (physics/flow.py) for the bond law of m with the
    (scaled) yield strain eps_y, whose homogeneous peak is s0 = f_t / E' at the axial strain
    eps_pk (``_cell_constants``): the cell yields where the homogeneous bond lattice does
    (axial strain eps_y, stress E' eps_y) and hardens linearly to the same peak, f_t = E' s0
    at the same axial strain eps_pk. In uniaxial tension the flow is axial only, so the peak's plastic
    strain is gamma_pk = eps_pk - s0, the hardening h_p = (s0 - eps_y) / gamma_pk (in strain
    units: the yield function is kappa_e - eps_y - h_p gamma), and the onset of softening
    is at the total equivalent strain c_tr (eps_pk - nu' s0) + c_1 eps_pk (``dim`` 3: the two
    lateral directions contract elastically, c_tr (eps_pk - 2 nu s0) + c_1 eps_pk, with E'
    = E)."""
    gamma_pk = eps_pk - s0
    if not gamma_pk > 1e-12 * s0 or eps_y >= s0:  # no hardening before the peak
        return dict(cell_flow=True, h_p=0.0, kappa0=float(s0), eps_y=float(s0))
    h_p = (s0 - eps_y) / gamma_pk
    lateral = m.nu_plane * s0 if dim == 2 else 2.0 * m.nu * s0
    kappa0 = c_tr * (eps_pk - lateral) + c_1 * eps_pk
    return dict(cell_flow=True, h_p=float(h_p), kappa0=float(kappa0))


def _paper_limit(m: Material, eps_hat: float) -> float:
    """Crack-band limit [m] of Eq. 7 per bond: sqrt(V) <= (gamma/N) 3 G_F / (2 K2 eps_hat^2)."""
    return m.gamma_N * 3.0 * m.G_F / (2.0 * m.K2 * eps_hat ** 2)


# -- tetrahedra (docs/physics_3d.md) ----------------------------------------------------
#: largest Poisson ratio of the tetrahedral lattice (bonds alone give nu = 1/4)
NU_LIMIT_3D = 0.25
#: how calibrate corrects the per-cell projection in 3D: "mesh" (the non-affine relaxation
#: measured on the mesh) or "none"
RELAXATIONS = ("mesh", "none")
#: at most this many cells (the ones nearest the mesh's centre) carry the relaxation measurement
_RELAX_MAX_CELLS = 20_000
#: fixed-point updates of (K*, mu*); the relaxation depends only weakly on them
_RELAX_UPDATES = 2
#: relative residual of the conjugate gradients of the relaxation
_RELAX_RTOL = 1e-6
_SQRT2 = math.sqrt(2.0)
#: Mandel vector of the identity and the projector onto deviatoric strains
_M6 = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
_DEV6 = np.eye(6) - np.outer(_M6, _M6) / 3.0


def _gamma_3d(m: Material) -> float:
    """gamma/N for tetrahedra: the material's, its unchanged triangle default standing
    for the tetrahedron's 0.15."""
    return GAMMA_N_TETRA if m.gamma_N == GAMMA_N_TRIANGLE else m.gamma_N


def _check_nu_3d(m: Material) -> None:
    if not (-1.0 < m.nu <= NU_LIMIT_3D):
        raise InputError("nu", f"must be in (-1, {NU_LIMIT_3D:g}] for tetrahedra (3D) "
                               f"(got {m.nu:g}): beyond that the corner stiffness would be "
                               "negative")


def _cell_constants_3d(m: Material, plasticity: bool):
    """``_cell_constants`` of tetrahedra: the 3D homogeneous response, E' = E; f_t given
    rescales eps_y, eps_b to the 3D strength (Material scaled them with the 2D one)."""
    base = m.replace(f_t=None)
    eps_y = base.eps_y if plasticity else base.eps_b
    eps_b = base.eps_b
    if m.f_t is not None:
        scale = m.f_t / uniaxial_strength(base, plasticity, dim=3)
        eps_y, eps_b = eps_y * scale, eps_b * scale
    f_t, eps_pk = uniaxial_peak(base.replace(eps_y=eps_y, eps_b=eps_b), dim=3)
    band = 0.0 if m.G_F is None else 2.0 * m.G_F / f_t
    return eps_y, eps_b, f_t, band, f_t / m.E, eps_pk


def _limit_3d(m: Material, plasticity: bool) -> float:
    """Crack-band limit [m] of tetrahedra (Material.max_cell_size with dim 3)."""
    _check_nu_3d(m)
    if m.regularization == "cell":
        band, s0 = _cell_constants_3d(m, plasticity)[3:5]
        return band / s0
    ey = m.eps_y if plasticity else m.eps_b
    eps_hat = ey + m.alpha * (m.eps_b - ey)
    return _gamma_3d(m) * 4.0 * m.G_F / (3.0 * bulk_modulus(m) * eps_hat ** 2)


def _tet_geometry(points: np.ndarray, cells: np.ndarray):
    """(signed volumes (m,), edge lengths (m,6), corner angles (m,12)) of tetrahedra."""
    from .cells import TETRAHEDRON
    from .reference import cell_angles
    x = points[cells]  # (m,4,3)
    l0 = np.stack([np.sqrt(((x[:, j] - x[:, i]) ** 2).sum(-1))
                   for i, j in TETRAHEDRON.bond_nodes], 1)
    vol = np.einsum("mi,mi->m", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]),
                    x[:, 3] - x[:, 0]) / 6.0
    return vol, l0, cell_angles(x)


def _mandel(A):
    """Mandel vectors (..., 6) of symmetric tensors A (..., 3, 3)."""
    return np.stack([A[..., 0, 0], A[..., 1, 1], A[..., 2, 2], _SQRT2 * A[..., 1, 2],
                     _SQRT2 * A[..., 0, 2], _SQRT2 * A[..., 0, 1]], -1)


def _cauchy_born_parts(X):
    """Per-cell Cauchy-Born stiffnesses (m,6,6) (Mandel) of tetrahedra at X (m,4,3): of the
    bonds with k l0^2 = 3 V / 2 (bulk modulus 1), and of the corners with lambda =
    V / sum sin^2(theta0) (5 mu - 3 K = 1). A cell calibrated to (K*, mu*) has
    C = K* bonds + (5 mu* - 3 K*) corners; each part's isotropic projection is exact
    (bonds: K 1, mu 3/5; corners: K 0, mu 1/5)."""
    from .cells import TETRAHEDRON
    from .reference import corner_gradient
    bonds = np.zeros((len(X), 6, 6))
    for i, j in TETRAHEDRON.bond_nodes:
        d = X[:, j] - X[:, i]
        n = _mandel(d[:, :, None] * d[:, None, :] / (d ** 2).sum(-1)[:, None, None])
        bonds += 1.5 * n[:, :, None] * n[:, None, :]
    corners = np.zeros_like(bonds)
    s2 = np.zeros(len(X))
    for I, J, K in TETRAHEDRON.corner_nodes:
        a, b = X[:, J] - X[:, I], X[:, K] - X[:, I]
        theta, vJ, vK = corner_gradient(a, b)
        # d theta = G : eps for x -> (1 + eps) x: G = sym(gJ a^T + gK b^T)
        T = (vJ / (a ** 2).sum(-1)[:, None])[:, :, None] * a[:, None, :] + \
            (vK / (b ** 2).sum(-1)[:, None])[:, :, None] * b[:, None, :]
        g = _mandel(0.5 * (T + np.swapaxes(T, 1, 2)))
        corners += g[:, :, None] * g[:, None, :]
        s2 += np.sin(theta) ** 2
    return bonds, corners / s2[:, None, None]


def _isotropic(C):
    """(K, mu) of the isotropic projection of Mandel stiffnesses C (..., 6, 6)."""
    return (np.einsum("i,...ij,j->...", _M6, C, _M6) / 9.0,
            np.einsum("ij,...ji->...", _DEV6, C) / 10.0)


def _strain_gradients(X):
    """(m,6,12) Mandel strain of tetrahedra X (m,4,3) per nodal displacement (node-major)."""
    Dm = np.stack([X[:, q] - X[:, 0] for q in (1, 2, 3)], -1)
    g = np.zeros((len(X), 4, 3))
    g[:, 1:] = np.linalg.inv(Dm)  # rows: gradients of the barycentric coordinates 1..3
    g[:, 0] = -g[:, 1:].sum(1)
    B = np.zeros((len(X), 6, 12))
    for a in range(4):
        gx, gy, gz = g[:, a, 0], g[:, a, 1], g[:, a, 2]
        B[:, 0, 3 * a], B[:, 1, 3 * a + 1], B[:, 2, 3 * a + 2] = gx, gy, gz
        B[:, 3, 3 * a + 1], B[:, 3, 3 * a + 2] = gz / _SQRT2, gy / _SQRT2
        B[:, 4, 3 * a], B[:, 4, 3 * a + 2] = gz / _SQRT2, gx / _SQRT2
        B[:, 5, 3 * a], B[:, 5, 3 * a + 1] = gy / _SQRT2, gx / _SQRT2
    return B


def boundary_nodes_of(cells: np.ndarray, n_nodes: int) -> np.ndarray:
    """Mask (n,) of the nodes on faces that belong to one tetrahedron only."""
    from .cells import TETRAHEDRON
    faces = np.sort(cells[:, np.array(TETRAHEDRON.facets)].reshape(-1, 3), axis=1)
    _, inv, counts = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
    on = np.zeros(n_nodes, bool)
    on[faces[counts[inv.ravel()] == 1].ravel()] = True
    return on


def _relaxation_sample(points, cells, vol):
    """(points, cells, vol) of the cells the relaxation is measured on: all of them, or the
    _RELAX_MAX_CELLS whose centroids are nearest the volume-weighted centre."""
    if len(cells) <= _RELAX_MAX_CELLS:
        return points, cells, vol
    cen = points[cells].mean(1)
    mid = (cen * vol[:, None]).sum(0) / vol.sum()
    keep = np.sort(np.argsort(((cen - mid) ** 2).sum(1), kind="stable")[:_RELAX_MAX_CELLS])
    used, cells = np.unique(cells[keep], return_inverse=True)
    return points[used], cells.reshape(-1, 4), vol[keep]


class _Relaxation:
    """Non-affine relaxation of a tetrahedral lattice, per unit volume of its free nodes.

    The nodes on the boundary are held at the affine displacement eps X of each of the 6
    unit (Mandel) strains; the interior nodes relax: the energy drops by 1/2 F^T K_ff^-1 F
    (F the out-of-balance forces of the affine field), which per unit volume of the
    interior nodes (their lumped V/4) is the bulk's relaxation 1/2 eps : dC : eps."""

    def __init__(self, points, cells, vol):
        points, cells, vol = _relaxation_sample(points, cells, vol)
        X = points[cells]
        self.vol = vol
        self.B = _strain_gradients(X)
        self.bonds, self.corners = _cauchy_born_parts(X)
        self.dof = (3 * cells[:, :, None] + np.arange(3)).reshape(len(cells), 12)
        n = len(points)
        self.free = ~np.repeat(boundary_nodes_of(cells, n), 3)
        node_vol = np.bincount(cells.ravel(), np.repeat(vol / 4.0, 4), minlength=n)
        self.free_volume = node_vol[self.free[::3]].sum()
        self.U = np.zeros((3 * n, 6))  # the affine fields of the unit strains
        for j in range(6):
            e = np.eye(6)[j]
            E3 = np.array([[e[0], e[5], e[4]], [e[5], e[1], e[3]], [e[4], e[3], e[2]]])
            E3[~np.eye(3, dtype=bool)] /= _SQRT2
            self.U[:, j] = (points @ E3.T).ravel()

    def __call__(self, K_bonds, corner):
        """Relaxation dC (6,6) [Pa] of cells with C = K_bonds bonds + corner corners."""
        if self.free_volume <= 0:
            return np.zeros((6, 6))
        C = K_bonds * self.bonds + corner * self.corners
        Ke = np.einsum("mai,mab,mbj->mij", self.B, C, self.B) * self.vol[:, None, None]
        dof, fr, n = self.dof, self.free, len(self.U)
        flat = dof.ravel()

        def K(V):  # (n,6) -> (n,6)
            fe = Ke @ V[dof]  # (m,12,6)
            return np.stack([np.bincount(flat, fe[:, :, r].ravel(), minlength=n)
                             for r in range(V.shape[1])], 1)

        diag = np.bincount(flat, np.einsum("mii->mi", Ke).ravel(), minlength=n)[fr]
        F = -K(self.U)[fr]
        x = np.zeros_like(F)
        r = F.copy()
        z = r / diag[:, None]
        p = z.copy()
        rz = (r * z).sum(0)
        stop = _RELAX_RTOL * np.sqrt((F * F).sum(0))
        P = np.zeros_like(self.U)
        for _ in range(10 * len(F)):
            if np.all(np.sqrt((r * r).sum(0)) <= stop):
                break
            P[fr] = p
            Ap = K(P)[fr]
            pAp = (p * Ap).sum(0)
            alpha = np.divide(rz, pAp, out=np.zeros_like(rz), where=pAp > 0)
            x += alpha * p
            r -= alpha * Ap
            z = r / diag[:, None]
            rz_new = (r * z).sum(0)
            p = z + np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0) * p
            rz = rz_new
        dC = F.T @ x
        return 0.5 * (dC + dC.T) / self.free_volume


def relaxed_moduli(material: Material, points: np.ndarray, cells: np.ndarray):
    """(K*, mu*) [Pa]: the bulk and shear moduli each tetrahedron's isotropic projection is
    calibrated to so that the lattice, relaxed, has the material's K and mu
    (docs/physics_3d.md). Fixed-point updates K* <- K* K / K_eff, mu* <- mu* mu / mu_eff with
    (K_eff, mu_eff) = (K*, mu*) - the isotropic part of the measured relaxation. Where mu*
    would fall below 3 K*/5 (no corner stiffness left, nu near 1/4) the corners are off
    and K* = 5 mu*/3 is set so that the lattice has the material's E."""
    vol, *_ = _tet_geometry(points, cells)
    relax = _Relaxation(points, cells, vol)
    K, mu = bulk_modulus(material), material.mu

    def effective(Ks, mus):  # (K_eff, mu_eff) of the lattice calibrated to (Ks, mus)
        corner = max(5.0 * mus - 3.0 * Ks, 0.0)
        dK, dmu = _isotropic(relax(Ks, corner))
        return Ks - dK, (3.0 * Ks + corner) / 5.0 - dmu

    Ks, mus = K, mu
    for _ in range(_RELAX_UPDATES):
        Ke, mue = effective(Ks, mus)
        if not (Ke > 0 and mue > 0):
            return K, mu
        Ks, mus = Ks * K / Ke, mus * mu / mue
    if 5.0 * mus < 3.0 * Ks:  # no corner stiffness left: bonds alone, scaled to E
        Ke, mue = effective(1.0, 0.6)
        Ks = material.E * (3.0 * Ke + mue) / (9.0 * Ke * mue)
        mus = 0.6 * Ks
    return Ks, mus


def _calibrate_tetrahedra(m: Material, points, cells, plasticity, fracture, strict,
                          relaxation, angles=True) -> Calibration:
    """``calibrate`` for tetrahedra (docs/physics_3d.md)."""
    _check_nu_3d(m)
    if relaxation not in RELAXATIONS:
        raise InputError("relaxation", f"must be one of {', '.join(RELAXATIONS)} "
                                       f"(got {relaxation!r})")
    if cells.ndim != 2 or cells.shape[1] != 4:
        raise InputError("mesh", f"3D points need (m, 4) tetrahedra (got cells {cells.shape})")
    vol, l0, theta0 = _tet_geometry(points, cells)
    if np.any(vol <= 0):
        raise InputError("mesh", "tetrahedra must be positively oriented with positive volume")
    K, mu = bulk_modulus(m), m.mu
    Ks, mus = relaxed_moduli(m, points, cells) if relaxation == "mesh" else (K, mu)
    k = 1.5 * Ks * vol[:, None] / l0 ** 2
    s2 = (np.sin(theta0) ** 2).sum(axis=1)
    lam = max(5.0 * mus - 3.0 * Ks, 0.0) * vol / s2
    node_mass = np.zeros(len(points))
    np.add.at(node_mass, cells.ravel(), np.repeat(m.rho * vol / 4.0, 4))
    failure = _failure(m, l0, k, plasticity, fracture, strict, dim=3,
                       size=(vol ** (2.0 / 3.0))[:, None], t=1.0, largest=vol.max() ** (1 / 3),
                       gamma=_gamma_3d(m), K_bonds=Ks, stacklevel=4)
    _add_onset(failure, m, points, cells, k, l0, lam, angles)
    return Calibration(l0=l0, k=k, theta0=theta0, lam=lam, area=vol, node_mass=node_mass,
                       bulk_factor=Ks / K, shear_factor=mus / mu, **failure)


def _bond_directions(n=_N_DIRECTIONS):
    phi = (np.arange(n) + 0.5) * (math.pi / n)
    return np.cos(phi), np.sin(phi)


def uniaxial_response(material: Material, strains, plasticity: bool = True, dim: int = 2):
    """Homogeneous uniaxial-stress response of the lattice before softening: (stress [Pa],
    lateral strain [-]) at each axial strain of ``strains`` (increasing, >= 0).

    Cauchy-Born on an isotropic distribution of bond directions (the calibration's own
    assumption, docs/physics.md): a bond along n has strain n.eps.n and the monotonic
    force of the bond law (elastic, then hardening from eps_y; no softening), the corners
    add 2 mu3 dev(eps); the lateral strain makes the lateral stress zero. ``dim`` 3:
    bond directions over the sphere, the bonds carrying the bulk modulus K and the
    corners 2 (mu - 3K/5) dev(eps) (docs/physics_3d.md); both lateral strains are equal.
    """
    m = material
    ey = m.eps_y if plasticity else m.eps_b
    if dim == 3:
        return _lateral_solve(_stress_3d(m, ey), strains, 1.0)
    c, s = _bond_directions()
    c2, s2 = c * c, s * s
    K2, mu3 = m.K2, m.mu3

    def stress(exx, eyy):
        e = exx * c2 + eyy * s2
        g = np.where(e > ey, ey + m.alpha * (e - ey), e)
        dev = 0.5 * (exx - eyy)
        return (4.0 * K2 * np.mean(g * c2) + 2.0 * mu3 * dev,
                4.0 * K2 * np.mean(g * s2) - 2.0 * mu3 * dev)

    return _lateral_solve(stress, strains, 0.0)


def _lateral_solve(stress, strains, top):
    """(axial stress, lateral strain) arrays of ``stress(exx, eyy)`` -> (sxx, syy) where
    syy = 0, the lateral strain bracketed in [-exx, top * exx]."""
    sig, lat = [], []
    for exx in np.asarray(strains, float):
        lo, hi = -exx, top * exx  # sigma_yy rises with eps_yy: bisection on the lateral strain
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


@functools.lru_cache(maxsize=1)
def _sphere_directions():
    """(u^2, weights) of the Gauss-Legendre rule in u = cos(angle to the axis) on [0, 1]."""
    u, wq = np.polynomial.legendre.leggauss(_N_DIRECTIONS)
    u, wq = 0.5 * (u + 1.0), 0.5 * wq
    return u * u, wq


def _stress_3d(m: Material, ey: float):
    """Axial and lateral stress (sxx, syy) [Pa] of the 3D lattice (Cauchy-Born over the
    sphere of bond directions) at the strain diag(exx, eyy, eyy): bond strain
    e = exx u^2 + eyy (1 - u^2) with u = cos(angle to the axis) uniform in [0, 1]
    (Gauss-Legendre), sigma = 9K <g(e) n n> + 2 mu_c dev(eps), mu_c = mu - 3K/5."""
    u2, wq = _sphere_directions()
    K, mu_c = bulk_modulus(m), max(m.mu - 0.6 * bulk_modulus(m), 0.0)

    def stress(exx, eyy):
        e = exx * u2 + eyy * (1.0 - u2)
        g = np.where(e > ey, ey + m.alpha * (e - ey), e)
        d = exx - eyy
        return (9.0 * K * np.sum(wq * g * u2) + 2.0 * mu_c * (2.0 / 3.0) * d,
                4.5 * K * np.sum(wq * g * (1.0 - u2)) - 2.0 * mu_c * d / 3.0)

    return stress


def bulk_modulus(m: Material) -> float:
    """3D bulk modulus K = E / (3 (1 - 2 nu)) [Pa]."""
    return m.E / (3.0 * (1.0 - 2.0 * m.nu))


def onset_coefficients(material: Material, dim: int = 2):
    """(c_tr, c_1) of the equivalent strain of the softening onset, c_tr tr(eps) + c_1 eps_1:
    the largest principal stress of the isotropic elastic response, (K2 - mu) tr(eps) +
    2 mu eps_1, over the in-plane modulus E' (uniaxial tension gives the axial strain).
    ``dim`` 3: (K - 2 mu / 3) tr(eps) + 2 mu eps_1 over E, i.e. c_tr = nu / ((1 + nu)
    (1 - 2 nu)), c_1 = 1 / (1 + nu)."""
    m = material
    if dim == 3:
        return m.nu / ((1.0 + m.nu) * (1.0 - 2.0 * m.nu)), 1.0 / (1.0 + m.nu)
    return (m.K2 - m.mu) / m.E_plane, 2.0 * m.mu / m.E_plane


def uniaxial_strength(material: Material, plasticity: bool = True, dim: int = 2) -> float:
    """Stress [Pa] of the homogeneous uniaxial response at the onset of softening
    (``uniaxial_peak``)."""
    return uniaxial_peak(material, plasticity, dim)[0]


@functools.lru_cache(maxsize=64)  # a run asks up to three times per material (~14 ms each)
def uniaxial_peak(material: Material, plasticity: bool = True, dim: int = 2):
    """(stress [Pa], axial strain [-]) of the homogeneous uniaxial response of the bond law
    when the onset's equivalent strain (``onset_coefficients``) reaches eps_b: where
    regularization "cell" starts to soften (inf without a peak). The axial strain is found
    by secant iterations
    (the equivalent strain is the axial strain up to the plastic change of the lateral
    contraction)."""
    m = material
    if math.isinf(m.eps_b):
        return math.inf, math.inf
    c_tr, c_1 = onset_coefficients(m, dim)

    def residual(exx):
        sig, lat = uniaxial_response(m, [exx], plasticity, dim)
        tr = exx + lat[0] if dim == 2 else exx + 2.0 * lat[0]
        return c_tr * tr + c_1 * exx - m.eps_b, sig[0]

    x0, x1 = m.eps_b, 1.05 * m.eps_b
    (f0, s0), (f1, s1) = residual(x0), residual(x1)
    for _ in range(30):
        if f1 == 0.0 or f1 == f0:
            break
        x0, x1, f0 = x1, x1 - f1 * (x1 - x0) / (f1 - f0), f1
        f1, s1 = residual(x1)
        if abs(f1) <= 1e-14 * m.eps_b:
            break
    return float(s1), float(x1)


@dataclass
class Calibration:
    """Per-cell, per-bond and per-corner parameters of a mesh (SoA numpy arrays).

    l0 (m,3) [m], k (m,3) [N/m], eps_f (m,3) [-], theta0 (m,3) [rad], lam (m,) [J/rad^2],
    area (m,) [m^2], node_mass (n,) [kg]; bond e joins local nodes (e, (e+1) % 3).
    Tetrahedra (docs/physics_3d.md): l0, k, eps_f (m,6) and theta0 (m,12) in the order of
    cells.TETRAHEDRON, lam (m,) per cell as in 2D, ``area`` holds the cell volume [m^3]
    and node_mass rho V / 4 per node; bulk_factor and shear_factor are the relaxation
    correction (K*/K, mu*/mu, 1 in 2D).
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
    bulk_factor: float = 1.0
    shear_factor: float = 1.0
    #: cell plastic flow (physics/flow.py): the cell yields at eps_y and hardens by h_p [-]
    cell_flow: bool = False
    h_p: float = 0.0
    #: (m, 3, 3) the inverse of each triangle's strain concentration on (E00, E11, E01),
    #: (m, 6, 6) of each tetrahedron's on (E00, E11, E22, E01, E02, E12) (onset
    #: "corrected", ti_swdvib.concentration), which its yield and softening criteria apply
    #: to its strain (a tetrahedron: where that reads less, forces._read_3d); None: the
    #: identity
    onset: np.ndarray | None = None

    @property
    def cell_softening(self) -> bool:
        """True when the cells soften as a whole (regularization "cell" with fracture)."""
        return self.regularization == "cell" and math.isfinite(self.kappa0)


def cell_geometry(points: np.ndarray, cells: np.ndarray):
    """Areas (m,), edge lengths (m,3) and corner angles (m,3) of CCW triangles.

    Edge e joins local nodes e and (e+1)%3; corner i is at local node i. Points (n,3)
    with cells (m,4): volumes (m,), edge lengths (m,6) and corner angles (m,12) of
    tetrahedra in the order of cells.TETRAHEDRON (signed volumes: positive cells are
    positively oriented).
    """
    if points.shape[1] == 3:
        return _tet_geometry(points, cells)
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
              strict: bool = False, relaxation: str = "mesh", angles: bool = True) -> Calibration:
    """Calibrate every cell from its own geometry (docs/physics.md, 2D Cauchy-Born).

    Calibration "isotropic" (``Material.stiffness_fit``): per-bond k and per-corner lambda
    (m, 3) fitted so each cell's elastic response is isotropic (``ti_swdvib.isotropic``);
    "cauchy-born": k_edge = 4 K2 V t / (3 l0^2), lambda = 2 mu3 V t / sum sin^2(theta0)
    per cell (m,); without ``angles`` (the corners compiled out) the bonds alone cannot be
    isotropic and take the Cauchy-Born k. With fracture,
    the cell softening constants (regularization "cell") or eps_f of Eq. (7) per bond
    ("paper"). Cells too large to dissipate G_F on a softening branch (the crack-band limit)
    get eps_f = eps_b (brittle) and are reported with a warning; ``strict`` makes that an
    error instead.

    Points (n,3) and cells (m,4) are tetrahedra (docs/physics_3d.md): nu must be <= 1/4,
    k_e = 3 K* V / (2 l0e^2), lambda = V (5 mu* - 3 K*) / sum_12 sin^2(theta0), with
    (K*, mu*) = (K, mu) raised by the non-affine relaxation of this mesh, measured on it
    (``relaxation`` "mesh", the default) or not ("none": the per-cell isotropic
    projection, Eq. 6 with the cell's own angles).
    """
    points, cells = np.asarray(points), np.asarray(cells)
    if points.ndim == 2 and points.shape[1] == 3:
        return _calibrate_tetrahedra(material, points, cells, plasticity, fracture, strict,
                                     relaxation, angles)
    m = material
    area, l0, theta0 = cell_geometry(points, cells)
    if np.any(area <= 0):
        raise InputError("mesh", "cells must be counter-clockwise with positive area")
    t = m.thickness
    if m.stiffness_fit == "isotropic" and angles:
        from .isotropic import calibrated
        w, _, _ = calibrated(points[cells][:, :, :2], area, m.K2, m.mu)
        k = w[:, :3] * (area * t)[:, None] / l0 ** 2
        lam = w[:, 3:] * (area * t)[:, None]  # per corner (m, 3)
    else:
        k = 4.0 * m.K2 * (area * t)[:, None] / (3.0 * l0 ** 2)
        s2 = (np.sin(theta0) ** 2).sum(axis=1)
        lam = 2.0 * m.mu3 * area * t / s2
    node_mass = np.zeros(len(points))
    np.add.at(node_mass, cells.ravel(), np.repeat(m.rho * area * t / 3.0, 3))
    failure = _failure(m, l0, k, plasticity, fracture, strict, dim=2,
                       size=np.sqrt(area)[:, None], t=t, largest=np.sqrt(area.max()))
    _add_onset(failure, m, points[:, :2], cells, k, l0, lam, angles)
    return Calibration(l0=l0, k=k, theta0=theta0, lam=lam, area=area, node_mass=node_mass,
                       **failure)


def _add_onset(failure: dict, m: Material, points, cells, k, l0, lam, angles: bool) -> None:
    """failure["onset"]: A^-1 of the lattice's strain concentration (onset "corrected" with
    regularization "cell"; ti_swdvib.concentration), of the lattice the run steps: without
    ``angles`` (the corners compiled out) of its bonds alone."""
    if failure.get("regularization") == "cell" and m.onset_rule == "corrected":
        from .concentration import onset_correction
        failure["onset"] = onset_correction(points, cells, k, l0,
                                            lam if angles else np.zeros_like(lam))


def _failure(m: Material, l0, k, plasticity, fracture, strict, dim, size, t, largest,
             gamma=None, K_bonds=None, stacklevel=3):
    """The bond-law and softening fields of a Calibration (eps_f, eps_y, eps_b, alpha,
    eps_theta, snapback_cells, crack_band_limit and the "cell" constants) for bonds of
    lengths l0 and stiffnesses k (m,NB). ``size`` t is the size factor of Eq. (7) per cell
    (m,1): sqrt(V) t in 2D, V^(2/3) (t = 1) in 3D; ``largest`` the largest cell size for
    the message, gamma the gamma/N it uses (default the material's), K_bonds the bulk
    modulus the bonds carry (3D limit); warnings point ``stacklevel`` frames up."""
    cells_n = len(l0)
    gamma = m.gamma_N if gamma is None else gamma
    eps_y = m.eps_y if plasticity else m.eps_b
    eps_b = m.eps_b
    alpha = m.alpha
    eps_hat = eps_y + alpha * (eps_b - eps_y)
    snap = np.zeros(0, np.int64)
    soft = {}
    lim = math.inf  # the crack-band limit [m], inf without fracture energy
    if fracture and math.isfinite(eps_b) and m.regularization == "cell":
        eps_y, eps_b, f_t, band, s0, eps_pk = (_cell_constants(m, plasticity) if dim == 2
                                               else _cell_constants_3d(m, plasticity))
        c_tr, c_1 = onset_coefficients(m, dim)
        soft = dict(regularization="cell", kappa0=float(eps_b), s0=s0,
                    band=float(band), f_t=float(f_t), c_tr=c_tr, c_1=c_1)
        if plasticity and m.flow == "cell":
            soft.update(_cell_flow_constants(m, eps_y, s0, eps_pk, c_tr, c_1, dim))
        if m.G_F is not None:
            # a cell wider across the crack than the limit would snap back: it fails at the
            # peak (kappa_f = kappa0) and dissipates less than G_F
            lim = band / s0
            widest = l0.max(axis=1)
            snap = np.nonzero(widest > lim)[0]
            if len(snap):
                msg = (f"{len(snap)} of {cells_n} cells are larger than the crack-band "
                       f"limit (width across the crack <= 2 G_F E'/f_t^2 = {lim:.3g} m for "
                       f"G_F = {m.G_F:g} J/m^2; longest edge here {widest.max():.3g} m): cracking "
                       "in some directions, they fail at the peak and dissipate less than "
                       "G_F; refine where cracks run")
                if strict:
                    raise InputError("h", msg)
                warnings.warn(msg, stacklevel=stacklevel)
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
                gamma * 2.0 * m.G_F * size * t / (f_b * l0)
        if dim == 2:
            lim, what = _paper_limit(m, eps_hat), "sqrt(area)"
        else:
            lim, what = gamma * 4.0 * m.G_F / (3.0 * K_bonds * eps_hat ** 2), "V^(1/3)"
        bad = eps_f < eps_b
        if np.any(bad):
            snap = np.nonzero(bad.any(axis=1))[0]
            msg = (f"{len(snap)} of {cells_n} cells are larger than the crack-band limit "
                   f"{what} <= {lim:.3g} m for G_F = {m.G_F:g} J/m^2 (largest here "
                   f"{largest:.3g} m): their bonds fail at the peak (eps_f = eps_b) "
                   "and dissipate less than G_F; refine where cracks run")
            if strict:
                raise InputError("h", msg)
            warnings.warn(msg, stacklevel=stacklevel)
            eps_f = np.where(bad, eps_b, eps_f)
    eps_theta = math.inf if (m.eps_theta is None or not fracture) else m.eps_theta
    eps_y = soft.pop("eps_y", eps_y)  # cell flow without hardening yields at the peak
    return dict(eps_f=eps_f, eps_y=float(eps_y), eps_b=float(eps_b), alpha=float(alpha),
                eps_theta=float(eps_theta), snapback_cells=snap, crack_band_limit=float(lim),
                **soft)
