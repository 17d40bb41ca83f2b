"""The plate's load path (paper Fig. 6b): the paper's strains, no velocity jump, the
crack opening; and the smooth piecewise path it is made of."""
import numpy as np
import pytest

from ti_swdvib import InputError, load_scene
from ti_swdvib.loading import SmoothPiecewise


def test_smooth_piecewise_hits_the_knots_without_a_velocity_jump():
    times, values = (0.0, 4.0, 10.0, 20.0), (0.0, 1.08, 3.0, 0.0)
    p = SmoothPiecewise(times, values, blend=1.5)
    assert np.allclose([p(t) for t in times], values, atol=1e-12)
    assert p(-1.0) == 0.0 and p(25.0) == pytest.approx(0.0, abs=1e-12)
    t = np.linspace(0.0, 20.0, 200001)
    P = p.sample(t)
    assert np.allclose(P[::5000], [p(x) for x in t[::5000]], atol=1e-12)
    v = np.gradient(P, t)
    # velocity continuous: no step larger than what the blends' slopes allow
    dv = np.abs(np.diff(v)).max()
    assert dv < 1e-3 and abs(v[1]) < 1e-3                    # starts from rest
    assert np.allclose(v[(t > 5) & (t < 9)], p.rates[1], rtol=1e-6)  # straight between blends
    assert p.velocity(0.0) == 0.0 and p.velocity(7.0) == pytest.approx(p.rates[1])
    s = SmoothPiecewise((0.0, 1.0, 2.0), (0.0, 1.0, 0.0), blend=0.4, stop=True)
    assert s(2.0) == pytest.approx(0.0, abs=1e-12) and s.rates[-1] == pytest.approx(0.0, abs=1e-12)
    assert abs(s.velocity(2.0)) < 1e-12
    with pytest.raises(InputError):
        SmoothPiecewise((0.0, 1.0), (0.0, 1.0), blend=0.6)


def test_plate_follows_the_paper_path_smoothly_and_records_the_opening():
    run = load_scene("precracked_plate", h=8e-3, h_tip=2e-3, quiet=True)
    assert run.run(progress=False) == "load path complete"
    s = run.summary()
    h = run.history
    print({k: s[k] for k in ("strain_at_T4", "strain_at_T10", "crack_opening_max",
                             "residual_strain")})
    assert abs(s["strain_at_T4"] / 1.08e-3 - 1) < 0.02     # the paper's two strains
    assert abs(s["strain_at_T10"] / 3e-3 - 1) < 0.02
    assert run.units()["crack_opening"] == "m" and run.units()["pseudo_time"] == "-"
    T, e, sg, w = h["pseudo_time"], h["strain"], h["stress"], h["crack_opening"]
    E = np.polyfit(e[(e > 1e-4) & (e < 4e-4) & (T < 10)], sg[(e > 1e-4) & (e < 4e-4) & (T < 10)], 1)[0]
    # no jump at the reversal: row to row, the stress changes no more than elastically
    # (the piecewise-linear path dropped 5 MPa in one row, 10 x the elastic change)
    j = np.nonzero((T > 8) & (T < 12))[0]
    assert np.abs(np.diff(sg[j])).max() < 1.3 * E * np.abs(np.diff(e[j])).max()
    # a quasi-static start: at strain 1.5e-5 the stress was 6 x the elastic one, now < 2 x
    # (what is left is the drag of the mass-proportional damping)
    i = int(np.argmax(e >= 1.5e-5))
    assert sg[i] < 2.0 * E * e[i]
    # the pre-crack opens with the load and stays open (plastic zones at its tips)
    assert w[0] == 0.0 and s["crack_opening_max"] > 1e-4
    assert np.interp(10.0, T, w) == pytest.approx(s["crack_opening_max"], rel=0.02)
    assert 0 < w[-1] < 0.5 * s["crack_opening_max"]
