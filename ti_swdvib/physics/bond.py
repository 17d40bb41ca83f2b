"""Two-body elastoplastic softening bond (docs/physics.md, Eq. 7) as a Taichi function.

Forces are returned as a strain-equivalent g (bond force = k l0 g [N]); the numpy twin is
``ti_swdvib.reference.bond_update``.
"""
import taichi as ti


@ti.func
def envelope(eps, eps_f, eps_y, eps_b, alpha, plasticity: ti.template(), fracture: ti.template()):
    """Tensile force envelope g(eps) below eps_f: elastic, hardening, linear softening."""
    g = eps
    if ti.static(plasticity or fracture):
        if eps > eps_y:
            g = eps_y + alpha * (eps - eps_y)
    if ti.static(fracture):
        if eps > eps_b:
            g = (eps_y + alpha * (eps_b - eps_y)) * (eps_f - eps) / (eps_f - eps_b)
    return g


@ti.func
def bond_update(eps, eps_p, alive, eps_f, eps_y, eps_b, alpha,
                plasticity: ti.template(), fracture: ti.template(), update: ti.template()):
    """One return-mapping step of a bond: returns (g, eps_p, alive).

    Elastic (slope k) about eps_p, capped by the envelope; broken for good at eps >= eps_f,
    after which it carries nothing; compression is elastic.
    """
    g = eps
    if ti.static(fracture and update):
        if alive and eps >= eps_f:
            alive = False
            eps_p = eps_f
    if ti.static(plasticity or fracture):
        trial = eps - eps_p
        env = envelope(eps, eps_f, eps_y, eps_b, alpha, plasticity, fracture)
        g = trial
        if trial > env:
            g = env
            if ti.static(update):
                if alive:
                    eps_p = eps - env
    if not alive:
        g = 0.0
    return g, eps_p, alive


@ti.func
def bond_dissipation(eps_p, alive, eps_f, eps_y, eps_b, alpha, fracture: ti.template()):
    """(plastic, fracture) energy a bond has dissipated, in units of k l0^2.

    Exact for the piecewise-linear law (see reference.bond_dissipation); eps_b = inf when
    the fracture effect is off.
    """
    P_b = (1.0 - alpha) * (eps_b - eps_y)
    ph = ti.min(eps_p, P_b)
    plastic = ph * (eps_y + eps_y + alpha * ph / (1.0 - alpha)) * 0.5
    frac = 0.0
    if ti.static(fracture):
        e_hat = eps_y + alpha * (eps_b - eps_y)
        ps = eps_p
        if not alive:
            ps = eps_f
        if ps > P_b:
            g_s = e_hat * (eps_f - ps) / (eps_f - P_b)
            frac = (ps - P_b) * (e_hat + g_s) * 0.5
    return plastic, frac
