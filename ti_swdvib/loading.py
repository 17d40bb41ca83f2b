"""Load paths in time and boundary node selections.

A prescribed boundary group moves its components as u = u_at_start + direction * P(t),
with P a load path [m] of time t [s]. Quasi-static scenes map their pseudo-time onto real
time through the loading duration (see the scenes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError


class Path:
    """A scalar displacement history P(t) [m]."""

    def value(self, t: float) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, t: float) -> float:
        return self.value(t)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """P at an array of times (paths override this with a vectorised form)."""
        return np.array([self.value(float(x)) for x in t])


@dataclass(frozen=True)
class Hold(Path):
    """P(t) = 0: a fixed support."""

    def value(self, t):
        return 0.0

    def sample(self, t):
        return np.zeros(len(t))


@dataclass(frozen=True)
class Velocity(Path):
    """P(t) = velocity (t - t0) for t >= t0 [m/s]: a velocity-prescribed boundary."""

    velocity: float
    t0: float = 0.0

    def value(self, t):
        return self.velocity * max(t - self.t0, 0.0)

    def sample(self, t):
        return self.velocity * np.maximum(np.asarray(t, float) - self.t0, 0.0)


@dataclass(frozen=True)
class Ramp(Path):
    """P rises from 0 to ``amplitude`` [m] over ``duration`` [s], then holds.

    ``smooth`` uses a half-cosine in velocity (zero velocity at both ends), which launches
    fewer stress waves than a linear ramp; ``hold`` = False keeps rising at the final rate.
    """

    amplitude: float
    duration: float
    smooth: bool = False
    hold: bool = True

    def __post_init__(self):
        if not self.duration > 0:
            raise InputError("duration", f"must be > 0 s (got {self.duration})")

    def sample(self, t):
        s = np.asarray(t, float) / self.duration
        shape = s - np.sin(2 * np.pi * s) / (2 * np.pi) if self.smooth else s
        inside = np.where(s <= 0, 0.0, shape)
        after = 1.0 if self.hold else s
        return self.amplitude * np.where(s >= 1, after, inside)

    def value(self, t):
        s = t / self.duration
        if s <= 0:
            return 0.0
        if s >= 1:
            return self.amplitude * (1.0 if self.hold else s)
        if self.smooth:
            return self.amplitude * (s - math.sin(2 * math.pi * s) / (2 * math.pi))
        return self.amplitude * s


def _knots(times, values) -> np.ndarray:
    """The knot times of a piecewise path as an array, checked: >= 2, as many as values,
    strictly increasing."""
    t = np.asarray(times, float)
    if len(t) < 2 or len(t) != len(values):
        raise InputError("path", "needs >= 2 times and as many values")
    if np.any(np.diff(t) <= 0):
        raise InputError("path", "times must increase strictly")
    return t


@dataclass(frozen=True)
class PiecewiseLinear(Path):
    """P(t) interpolated linearly through (times [s], values [m]); constant outside."""

    times: tuple
    values: tuple

    def __post_init__(self):
        _knots(self.times, self.values)

    def value(self, t):
        return float(np.interp(t, self.times, self.values))

    def sample(self, t):
        return np.interp(np.asarray(t, float), self.times, self.values)


@dataclass(frozen=True)
class SmoothPiecewise(Path):
    """A path through the knots (times [s], values [m]) exactly, at a constant rate between
    them, with no jump in velocity anywhere: it starts from rest, and each change of rate
    (at every interior knot, and to rest at the last knot if ``stop``) is a half-cosine
    blend of the velocity over ``blend`` [s] (centred on an interior knot; the start
    blend is [t0, t0 + blend], the stop blend [t_end - blend, t_end]).

    The rates are solved so that P passes through every knot (a small linear system:
    the blends round the corners, the straight parts are a little steeper to make up).
    Constant (the last value) after the last knot, P(t0) before the first.
    """

    times: tuple
    values: tuple
    blend: float
    stop: bool = False

    def __post_init__(self):
        t = _knots(self.times, self.values)
        if not self.blend > 0:
            raise InputError("blend", f"must be > 0 s (got {self.blend})")
        if self.blend > 0.5 * float(np.diff(t).min()):
            raise InputError("blend", f"must be <= half the shortest knot interval "
                             f"(got {self.blend:g} s)")
        starts, widths = self._windows()
        n = len(starts)
        A = np.zeros((n, n))
        rhs = np.zeros(n)
        for i, tk in enumerate(t[1:]):
            A[i] = self._integral(np.full(n, tk), starts, widths)
            rhs[i] = float(self.values[i + 1]) - float(self.values[0])
        if self.stop:  # at rest after the last blend
            A[-1] = 1.0
            rhs[-1] = 0.0
        object.__setattr__(self, "_dv", np.linalg.solve(A, rhs))
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_widths", widths)

    def _windows(self):
        t = np.asarray(self.times, float)
        b = float(self.blend)
        starts = [t[0]] + [tk - 0.5 * b for tk in t[1:-1]]
        if self.stop:
            starts.append(t[-1] - b)
        return np.array(starts), np.full(len(starts), b)

    @staticmethod
    def _integral(t, a, w):
        """int_-inf^t of the smooth unit steps starting at a over w (broadcast)."""
        s = np.clip((t - a) / w, 0.0, 1.0)
        inside = w * (0.5 * s - np.sin(np.pi * s) / (2.0 * np.pi))
        return np.where(t - a >= w, (t - a) - 0.5 * w, inside)

    @property
    def rates(self) -> np.ndarray:
        """The velocity [m/s] on each straight part (after each blend)."""
        return np.cumsum(self._dv)

    def velocity(self, t: float) -> float:
        s = np.clip((t - self._starts) / self._widths, 0.0, 1.0)
        return float((self._dv * 0.5 * (1.0 - np.cos(np.pi * s))).sum()) \
            if t < self.times[-1] or self.stop else 0.0

    def sample(self, t):
        t = np.asarray(t, float)
        tc = np.clip(t, self.times[0], self.times[-1])[..., None]
        p = (self._integral(tc, self._starts, self._widths) * self._dv).sum(axis=-1)
        return float(self.values[0]) + p

    def value(self, t):
        return float(self.sample(np.array([float(t)]))[0])


@dataclass(frozen=True)
class SteadyRate(Path):
    """P(t) at a constant rate ``rate`` [m/s], reached smoothly over ``rise`` [s].

    The velocity rises as a half-cosine from 0 to ``rate`` over ``rise`` (no jump in
    velocity, so no shock wave), then stays constant:
    P = rate (t/2 - rise/(2 pi) sin(pi t / rise)) for t < rise, rate (t - rise/2) after.
    """

    rate: float
    rise: float = 0.0

    def value(self, t):
        if t <= 0:
            return 0.0
        r = self.rise
        if r > 0 and t < r:
            return self.rate * (0.5 * t - r / (2.0 * math.pi) * math.sin(math.pi * t / r))
        return self.rate * (t - 0.5 * r)

    def sample(self, t):
        t = np.asarray(t, float)
        r = self.rise
        after = self.rate * (t - 0.5 * r)
        if r > 0:
            ramp = self.rate * (0.5 * t - r / (2.0 * np.pi) * np.sin(np.pi * t / r))
            after = np.where(t < r, ramp, after)
        return np.where(t <= 0, 0.0, after)

    def time_to(self, p: float) -> float:
        """Time [s] at which P reaches p (for p beyond the rise)."""
        return p / self.rate + 0.5 * self.rise


def select_nodes(points: np.ndarray, nodes) -> np.ndarray:
    """Node indices from an index array, a boolean mask or a predicate f(x, y) (f(x, y, z)
    in 3D) -> bool array on reference coordinates [m]."""
    n = len(points)
    if callable(nodes):
        mask = np.asarray(nodes(*(points[:, d] for d in range(points.shape[1]))), bool)
        if mask.shape != (n,):
            raise InputError("nodes", "a predicate must return one bool per node")
        idx = np.nonzero(mask)[0]
    else:
        arr = np.asarray(nodes)
        if arr.dtype == bool:
            if arr.shape != (n,):
                raise InputError("nodes", "a mask must have one entry per node")
            idx = np.nonzero(arr)[0]
        else:
            idx = np.unique(arr.astype(np.int64).ravel())
    if len(idx) == 0:
        raise InputError("nodes", "the selection holds no node")
    if idx.min() < 0 or idx.max() >= n:
        raise InputError("nodes", f"indices must be in [0, {n - 1}]")
    return idx


def edge_nodes(points: np.ndarray, side: str, tol: float | None = None) -> np.ndarray:
    """Nodes on a side of the bounding box: 'bottom' or 'top' (the last axis: y in 2D, z
    in 3D), 'left' or 'right' (x), and in 3D 'front' or 'back' (y)."""
    lo, hi = points.min(0), points.max(0)
    if tol is None:
        tol = 1e-9 * float(np.linalg.norm(hi - lo))
    up = points.shape[1] - 1
    sides = {"bottom": (up, lo[up]), "top": (up, hi[up]), "left": (0, lo[0]),
             "right": (0, hi[0])}
    if points.shape[1] == 3:
        sides.update(front=(1, lo[1]), back=(1, hi[1]))
    if side not in sides:
        raise InputError("side", f"must be one of {', '.join(sides)} (got {side!r})")
    axis, ref = sides[side]
    return np.nonzero(np.abs(points[:, axis] - ref) <= tol)[0]
