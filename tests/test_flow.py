"""Cell plastic flow (plastic_flow "cell", physics/flow.py): the lattice in uniaxial tension
follows the cell law it is calibrated to, and the bond flow stays one parameter away."""
import math

import numpy as np
import pytest

from ti_swdvib import Material
from ti_swdvib.material import uniaxial_peak
from ti_swdvib.runner import load_scene

#: the rock_tension material
ROCK = dict(E=5.17e9, nu=0.2, rho=2700.0, eps_y=5.1e-4, eps_b=8.67e-4, alpha=0.2, G_F=20.0)


def _curve(**over):
    run = load_scene("uniaxial_tension", h=4e-3, strain_max=1.1e-3, quiet=True, **{**ROCK, **over})
    run.run(progress=False)
    return run, np.asarray(run.history["strain"]), np.asarray(run.history["stress"])


def test_the_lattice_follows_the_cell_law_up_to_its_peak():
    """uniaxial_tension at h = 4 mm: elastic slope E' up to eps_y, then the linear hardening
    of the cell law (slope E' h_p / (1 + h_p)) to f_t at eps_pk. Measured: the stress leads
    the law by what the quasi-static loading (0.3 1/s) adds to the reaction, 2.2 % at
    0.5 eps_y falling to 0.8 % at 0.95 eps_pk (1.2 % at most past 1.1 eps_y): the slope
    changes where the law's does; the peak 0.990 f_t at 0.974 eps_pk (0.970 f_t at 0.943
    eps_pk with onset "local": the cells the isotropic fit cannot make isotropic strain 5 %
    more and soften first).
    With bond flow the same lattice peaks at 0.87 f_t."""
    run, e, s = _curve()
    cal, m = run.sim.cal, run.sim.material
    assert cal.cell_flow and run.sim.cell_flow
    f_t, eps_pk = uniaxial_peak(m)
    Ep = m.E_plane
    law = np.where(e < m.eps_y, Ep * e, Ep * (m.eps_y + cal.h_p / (1 + cal.h_p) * (e - m.eps_y)))
    pre = (e < 0.95 * eps_pk) & (np.arange(len(e)) < np.argmax(s))
    err = s / np.where(law > 0, law, 1.0) - 1
    elastic, hardening = pre & (e > 0.5 * m.eps_y), pre & (e > 1.1 * m.eps_y)
    assert hardening.sum() > 20
    assert np.all(err[elastic] > 0) and err[elastic].max() < 0.03, err[elastic].max()
    assert err[hardening].max() < 0.014, err[hardening].max()
    peak = s.max()
    assert peak / f_t == pytest.approx(0.990, abs=0.005)
    assert e[np.argmax(s)] / eps_pk == pytest.approx(0.974, abs=0.02)
    bond, _, s_b = _curve(plastic_flow="bond")
    assert not bond.sim.cell_flow
    assert s_b.max() / f_t == pytest.approx(0.872, abs=0.01)


def test_plastic_flow_choice_is_checked():
    with pytest.raises(Exception, match="plastic_flow"):
        Material(E=1e9, plastic_flow="grain")
    with pytest.raises(Exception, match="plastic_flow"):
        Material(E=1e9, regularization="paper", plastic_flow="cell")
    assert Material(E=1e9).flow == "cell"
    assert Material(E=1e9, regularization="paper").flow == "bond"
    assert math.isfinite(Material(E=1e9).strength)
