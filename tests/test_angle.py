"""The corner-angle functions of the Taichi kernels against numpy's arctan2."""
import numpy as np
import pytest
import taichi as ti

from ti_swdvib import runtime
from ti_swdvib.physics.angle import SERIES_LIMIT, corner_delta, small_atan2


def _angles(precision):
    """y/x ratios on both sides of the series limit, in all four quadrants, and zero."""
    rng = np.random.default_rng(5)
    t = np.concatenate([np.geomspace(1e-12, 0.5, 400), SERIES_LIMIT * (1 + np.linspace(-1e-6, 1e-6, 21)),
                        rng.uniform(-np.pi, np.pi, 400)])
    theta = np.concatenate([t, -t, np.pi - t, t - np.pi, [0.0]]) if precision == "f64" else t
    r = rng.uniform(1e-6, 1e3, theta.size)
    return r * np.sin(theta), r * np.cos(theta)


@pytest.mark.parametrize("precision", ["f64", pytest.param("f32", marks=pytest.mark.own_runtime("f32"))])
def test_small_atan2_equals_atan2(precision):
    runtime.ensure("cpu", precision)
    real = ti.f64 if precision == "f64" else ti.f32
    y, x = _angles(precision)
    n = y.size
    yf, xf, out = ti.field(real, n), ti.field(real, n), ti.field(real, n)
    yf.from_numpy(y.astype(np.float64 if precision == "f64" else np.float32))
    xf.from_numpy(x.astype(np.float64 if precision == "f64" else np.float32))

    @ti.kernel
    def run():
        for i in range(n):
            out[i] = small_atan2(yf[i], xf[i])

    run()
    got = out.to_numpy().astype(np.float64)
    want = np.arctan2(yf.to_numpy().astype(np.float64), xf.to_numpy().astype(np.float64))
    # both branches to a few units in the last place, relative to the angle
    ulp = np.finfo(np.float64 if precision == "f64" else np.float32).eps
    rel = np.abs(got - want) / np.maximum(np.abs(want), 1e-300)
    assert rel.max() < 8 * ulp, (rel.max(), ulp)


def test_corner_delta_is_wrapped_angle_change():
    """Rotation composition = theta - theta0 wrapped to (-pi, pi], also for inverted and
    reflex corners (numpy's arctan2 difference as the reference)."""
    runtime.ensure("cpu", "f64")
    rng = np.random.default_rng(7)
    n = 2000
    a0, b0, a, b = (rng.normal(size=(n, 2)) for _ in range(4))
    a[: n // 2] = a0[: n // 2] + 1e-3 * rng.normal(size=(n // 2, 2))  # small changes too
    b[: n // 2] = b0[: n // 2] + 1e-3 * rng.normal(size=(n // 2, 2))
    fields = [ti.Vector.field(2, ti.f64, n) for _ in range(4)]
    for f, v in zip(fields, (a, b, a0, b0)):
        f.from_numpy(v)
    out = ti.field(ti.f64, n)

    @ti.kernel
    def run():
        for i in range(n):
            out[i] = corner_delta(fields[0][i], fields[1][i], fields[2][i], fields[3][i])

    run()
    ang = lambda p, q: np.arctan2(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0], (p * q).sum(1))
    want = np.angle(np.exp(1j * (ang(a, b) - ang(a0, b0))))
    assert np.abs(out.to_numpy() - want).max() < 1e-12
