"""The force pass, composed at compile time from the effects a simulation asks for.

Each cell computes the forces of its own bonds and corners on its nodes and writes them to
its own slots (no float atomics); a node pass then gathers them over a CSR of the cell
corners at each node, in a fixed order, so results are bitwise reproducible. The atomic
variant (``assembly="atomic"``) is kept only to measure against.
"""
import taichi as ti

from ..state import NEVER, PRESCRIBED, FieldSet, bind_fields, finite
from .angle import (SERIES_LIMIT, atan_series, corner_delta, corner_delta_3d, corner_forces,
                    corner_forces_3d, corner_turn, edge_turn, small_atan2, wrap_angle)
from .bond import bond_dissipation, bond_update
from .flow import (along, along_3d, corner_change_3d, rotation, tensor_of, tensor_of_3d,
                   yield_step)
from .softening import (closure, green_strain, green_strain_3d, rankine, rankine_3d,
                        rankine_strain,
                        rankine_bound_3d, reference_inverse_3d, softening_factor,
                        width_across)


#: how far below a threshold (eps_y, kappa0, eps_f, a corner's limit) a cell of a block must
#: stay for the block's elastic arithmetic to stand for _cell's (ForcePass._elastic_cell):
#: the two may round apart, and a cell this close to a threshold takes _cell's decision
MARGIN = 1.0 - 2.0 ** -20

#: the material constants the passes read at run time (ForcePass.law), so one compiled
#: pass serves every material and time step of its effect set
LAW = ("eps_y", "eps_b", "alpha", "eps_theta", "kappa0", "s0", "band", "c_tr", "c_1",
       "delta", "h_p", "dt")


@ti.data_oriented
class ForcePass:
    """Bond and corner forces of every cell, compiled once for an effect set (angles,
    plasticity, fracture, cell softening), a precision and a cell type; the mesh (Model,
    State at a capacity) and the material constants (``set_law``) are data."""

    def __init__(self, cell, model, state, effects, cell_softening, real, assembly="gather",
                 cell_flow=False, onset_correction=False, lanes=0):
        if assembly not in ("gather", "atomic"):
            raise ValueError("assembly must be 'gather' or 'atomic'")
        if lanes and (cell.dim != 2 or assembly != "gather" or lanes & (lanes - 1)):
            raise ValueError("lanes: blocks of a power of two of triangles, gathered")
        self.model, self.state = model, state
        bind_fields(self, cell, model, state)
        self.real = real
        # compile-time switches
        self.angles = bool(effects.angles)
        self.plasticity = bool(effects.plasticity)
        self.fracture = bool(effects.fracture)
        # with cell softening the bonds only harden and the cell softens as a whole; with
        # the paper's regularisation each bond softens to its own eps_f (Eq. 7)
        self.cell_softening = self.fracture and bool(cell_softening)
        self.bond_softening = self.fracture and not self.cell_softening
        # cell plastic flow (physics/flow.py): the cell yields as a whole, its bonds and
        # corners act about the plastic strain tensor; with cell softening only
        self.cell_flow = self.cell_softening and self.plasticity and bool(cell_flow)
        # onset "corrected": the criteria read the strain through Model.onset (tetrahedra:
        # the smaller of that and their own, _read_3d); compiled out with onset "local"
        self.onset_correction = self.cell_softening and bool(onset_correction)
        self.atomic = assembly == "atomic"
        # cells a block of the cell pass (runtime.cell_lanes; 0: one at a time)
        self.lanes = int(lanes)
        # f32 triangles take their strains and corner changes by the precision-keeping
        # formulas (_kinematics)
        self.precise = real == ti.f32 and cell.dim == 2
        self.params = FieldSet({"law": len(LAW)})
        self.law = self.params.add("law", real, "law")
        self.params.finalize()

    def set_law(self, law, dt):
        """The material constants of a calibration ``law`` and the time step dt [s]."""
        values = dict(eps_y=finite(law.eps_y), eps_b=finite(law.eps_b), alpha=float(law.alpha),
                      eps_theta=finite(law.eps_theta), dt=float(dt))
        if self.cell_softening:
            values.update(kappa0=float(law.kappa0), s0=float(law.s0), band=float(law.band),
                          c_tr=float(law.c_tr), c_1=float(law.c_1),
                          # the strain over which a cracked bond's compression stiffness
                          # comes back
                          delta=float(law.kappa0))
        if self.cell_flow:
            values.update(h_p=float(law.h_p))
        for i, name in enumerate(LAW):
            self.law[i] = values.get(name, 0.0)

    @ti.func
    def _c(self, name: ti.template()):
        """The material constant ``name`` of LAW (dt: the time step, to find a cell's
        previous configuration u - dt v at its onset)."""
        return self.law[ti.static(LAW.index(name))]

    @ti.func
    def _corner_stiffness(self, lam, ci: ti.template()):
        """lambda [J/rad^2] of corner ci from the cell's lam: per corner or per cell (NL)."""
        if ti.static(self.NL > 1):
            return lam[ci]
        else:
            return lam

    @ti.func
    def _bond_state(self, c):
        """(eps_f, eps_p) of cell c's bonds, read only where an effect needs them."""
        ef = ti.Vector.zero(self.real, self.NB)
        ep = ti.Vector.zero(self.real, self.NB)
        if ti.static(self.bond_softening):
            ef = self.eps_f[c]
        if ti.static(self.plasticity or self.fracture):
            ep = self.eps_p[c]
        return ef, ep

    @ti.func
    def _relative(self, nid, previous: ti.template()):
        """(Xr, ur): the reference positions and the displacements of a cell's nodes ``nid``
        relative to its node 0 (NV x dim) [m]; ``previous``: the displacements u - dt v."""
        X0, u0 = self.X[nid[0]], self.u[nid[0]]
        if ti.static(previous):
            u0 = u0 - self._c("dt") * self.v[nid[0]]
        Xr = ti.Matrix.zero(self.real, self.NV, self.dim)
        ur = ti.Matrix.zero(self.real, self.NV, self.dim)
        for a in ti.static(range(1, self.NV)):
            Xr[a, :] = self.X[nid[a]] - X0
            if ti.static(previous):
                ur[a, :] = (self.u[nid[a]] - self._c("dt") * self.v[nid[a]]) - u0
            else:
                ur[a, :] = self.u[nid[a]] - u0
        return Xr, ur

    @ti.func
    def _bond_strains(self, Xr, ur, l0):
        """(lengths [m], strains [-], turns) of a cell's bonds from its relative positions
        and displacements (_relative) and reference lengths l0 (NB) [m]. f32 triangles take
        each strain as (2 D.du + du.du) / (l0 (l + l0)) and, with angles, each edge's turn
        (y, x) (NB x 2, angle.edge_turn: its rotation is atan2(y, x)); else (l - l0) / l0
        and zero turns (_kinematics)."""
        l = ti.Vector.zero(self.real, self.NB)
        eps = ti.Vector.zero(self.real, self.NB)
        turn = ti.Matrix.zero(self.real, self.NB, 2)
        for e in ti.static(range(self.NB)):
            i, j = ti.static(self.bond_nodes[e])
            D = Xr[j, :] - Xr[i, :]
            du = ur[j, :] - ur[i, :]
            l[e] = (D + du).norm()
            if ti.static(self.precise):
                eps[e] = (2.0 * D.dot(du) + du.dot(du)) / (l0[e] * (l[e] + l0[e]))
                if ti.static(self.angles):
                    y, x = edge_turn(D, du)
                    turn[e, 0] = y
                    turn[e, 1] = x
            else:
                eps[e] = (l[e] - l0[e]) / l0[e]
        return l, eps, turn

    @ti.func
    def _kinematics(self, c, nid, previous: ti.template()):
        """Cell c now: node positions relative to its node 0 (NV x dim) [m], bond lengths
        and strains (NB), with angles the corner angle changes (NC) [rad], the reference
        positions and displacements relative to node 0 (NV x dim) [m], and of tetrahedra
        the unit normals of the corners' planes (NC x 3; triangles: unused zeros).
        ``previous``: at the previous step's displacements u - dt v instead (the drift of
        the step just taken undone; prescribed nodes have v = du / dt too).

        Reference and displacement differences are taken apart. In f32 the strain is
        (2 D.du + du.du) / (l0 (l + l0)) and each corner change the difference of two
        edge rotations, so both keep the relative precision of the displacements instead
        of cancelling in (l - l0) and (theta - theta0). f64 uses (l - l0) / l0 and each
        corner change as the rotation from the reference to the current corner
        (angle.corner_delta), with the third corner change of a triangle that keeps its
        orientation from the angle sum (one atan2 less).
        """
        Xr, ur = self._relative(nid, previous)
        x = Xr + ur
        l, eps, turn = self._bond_strains(Xr, ur, self.l0[c])
        rot = ti.Vector.zero(self.real, self.NB)
        if ti.static(self.precise and self.angles):
            for e in ti.static(range(self.NB)):
                rot[e] = small_atan2(turn[e, 0], turn[e, 1])
        dth = ti.Vector.zero(self.real, self.NC)
        nrm = ti.Matrix.zero(self.real, self.NC, self.dim)
        if ti.static(self.angles):
            if ti.static(self.precise):
                for ci in ti.static(range(self.NC)):
                    ba, bb = ti.static(self.corner_bonds[ci])  # edges I->J and K->I
                    dth[ci] = wrap_angle(rot[bb] - rot[ba])
            else:
                for ci in ti.static(range(self.NC)):
                    I, J, K = ti.static(self.corner_nodes[ci])
                    a, b = x[J, :] - x[I, :], x[K, :] - x[I, :]
                    a0, b0 = Xr[J, :] - Xr[I, :], Xr[K, :] - Xr[I, :]
                    if ti.static(self.dim == 3):
                        d_c, n_c = corner_delta_3d(a, b, a0, b0)
                        dth[ci] = d_c
                        nrm[ci, :] = n_c
                    elif ti.static(ci == 2):
                        # a triangle that keeps its orientation keeps its angle sum (pi)
                        if x[1, 0] * x[2, 1] - x[1, 1] * x[2, 0] > 0.0:
                            dth[ci] = -(dth[0] + dth[1])
                        else:
                            dth[ci] = corner_delta(a, b, a0, b0)
                    else:
                        dth[ci] = corner_delta(a, b, a0, b0)
        return x, l, eps, dth, Xr, ur, nrm

    # -- strain tensors (the Green strain E, the plastic strain P) are (T00, T11, T01) of a
    # triangle, the 3 x 3 matrix of a tetrahedron (physics/softening.py, physics/flow.py)
    @ti.func
    def _reference_inverse(self, Xr):
        """Tetrahedra: [X1 X2 X3]^-1 [1/m] (rows: grad N_1..3), once per cell and step for
        its Green strain and plastic tensor; triangles do without (a zero, compiled out)."""
        Gi = ti.Matrix.zero(self.real, self.dim, self.dim)
        if ti.static(self.dim == 3 and self.cell_softening):
            Gi = reference_inverse_3d(Xr)
        return Gi

    @ti.func
    def _green(self, Xr, ur, Gi):
        """The cell's Green strain tensor [-] (Gi: _reference_inverse)."""
        if ti.static(self.dim == 2):
            E00, E11, E01 = green_strain(Xr, ur)
            return ti.Vector([E00, E11, E01])
        else:
            return green_strain_3d(Gi, ur)

    @ti.func
    def _corrected_from_bonds(self, c, eps):
        """The strain of triangle c as its criteria read it with the onset correction,
        A^-1 E with A the lattice's strain concentration in the cell (Model.onset), so what
        the lattice's own anisotropy adds does not make it yield or soften early; from its
        bonds' strains eps (NB) [-]. Their Green strains eps (1 + eps / 2) are d.E.d / |d|^2
        along each bond d, so E = T^-1 (those), and the onset field holds A^-1 T^-1
        (Model.load): one 3 x 3 product in place of the Green strain from the displacement
        gradient (a division) and A^-1 E; the field is f32 (Model), the product in the
        run's precision. Tetrahedra: _read_3d."""
        M = ti.cast(self.onset[c], self.real)
        g = ti.Vector([eps[e] * (1.0 + 0.5 * eps[e]) for e in ti.static(range(self.NB))])
        return ti.Vector([M[0] * g[0] + M[1] * g[1] + M[2] * g[2],
                          M[3] * g[0] + M[4] * g[1] + M[5] * g[2],
                          M[6] * g[0] + M[7] * g[1] + M[8] * g[2]])

    @ti.func
    def _read_3d(self, c, E, floor, yielded):
        """Tetrahedra with the onset correction: (the strain tensor cell c's criteria read,
        its equivalent strain and principal direction as _rankine_past(., floor) gives them,
        the factor its band width is taken times at the onset). The tensor read is the one
        of E and A^-1 E (A: Model.onset, on (E00, E11, E22, E01, E02, E12)) with the smaller
        equivalent strain, and the factor kappa(E) / kappa(A^-1 E) >= 1 where it is A^-1 E:
        a cell the lattice strains more than the mean is read at the mean, one it strains
        less reads its own strain (A^-1 would amplify it, and next to a held face, where
        the uniform-stress solve does not see the support, that makes those cells fail
        first), and the band keeps G_F: a cell read at 1/f of its strain dissipates f times
        per unit volume. Decided on the bounds where the smaller does not pass ``floor`` and
        the cell has not yielded (nothing then depends on which is read)."""
        c_tr, c_1 = self._c("c_tr"), self._c("c_1")
        kl = rankine_bound_3d(E, c_tr, c_1)
        out, k = E, kl
        n = ti.Vector.zero(self.real, 3)
        fw = 1.0 + 0.0 * kl
        # below floor on its own strain the smaller of the two is too: A^-1 is loaded only
        # for the cells near a threshold and the yielded ones (36 numbers a cell)
        if yielded or kl > floor:
            M = ti.cast(self.onset[c], self.real)  # stored in f32 (Model)
            v = ti.Vector([E[0, 0], E[1, 1], E[2, 2], E[0, 1], E[0, 2], E[1, 2]])
            w = ti.Vector.zero(self.real, 6)
            for r in ti.static(range(6)):
                acc = 0.0 * v[0]
                for q in ti.static(range(6)):
                    acc += M[6 * r + q] * v[q]
                w[r] = acc
            Ec = ti.Matrix([[w[0], w[3], w[4]], [w[3], w[1], w[5]], [w[4], w[5], w[2]]])
            kc = rankine_bound_3d(Ec, c_tr, c_1)
            if kc < kl:
                out, k = Ec, kc
            if yielded or ti.min(kl, kc) > floor:
                # a loop, not two inlined eigen solves (each is much of the pass's compile
                # time)
                for t in range(2):
                    T = E
                    if t == 1:
                        T = Ec
                    kt, nt = rankine_3d(T, c_tr, c_1)
                    if t == 0:
                        out, k, n, kl = E, kt, nt, kt
                    elif kt < kl:
                        out, k, n = Ec, kt, nt
                        if kt > 0.0:
                            fw = kl / kt
        return out, k, n, fw

    @ti.func
    def _rankine(self, E):
        """Equivalent strain [-] and principal direction of the strain tensor E: the largest
        principal stress of the isotropic response to E, over E' (physics/softening.py)."""
        if ti.static(self.dim == 2):
            return rankine(E[0], E[1], E[2], self._c("c_tr"), self._c("c_1"))
        else:
            return rankine_3d(E, self._c("c_tr"), self._c("c_1"))

    @ti.func
    def _rankine_past(self, E, floor):
        """_rankine(E) where its equivalent strain may pass ``floor``; elsewhere (an upper
        bound of it, at most floor; no direction). The decisions taken on it are the same,
        and tetrahedra, most of which are far below every threshold, skip the eigen solve;
        triangles the direction (their equivalent strain is exact either way)."""
        k, n = 0.0 * floor, ti.Vector.zero(self.real, self.dim)
        if ti.static(self.dim == 2):
            k, E1 = rankine_strain(E[0], E[1], E[2], self._c("c_tr"), self._c("c_1"))
            if k > floor:
                k, n = self._rankine(E)
        else:
            k = rankine_bound_3d(E, self._c("c_tr"), self._c("c_1"))
            if k > floor:
                k, n = self._rankine(E)
        return k, n

    @ti.func
    def _tensor(self, Xr, Gi, ep):
        """The plastic strain tensor of a cell whose bonds have the plastic strains ep."""
        if ti.static(self.dim == 2):
            P00, P11, P01 = tensor_of(Xr, ep, self.bond_nodes)
            return ti.Vector([P00, P11, P01])
        else:
            return tensor_of_3d(Xr, Gi, ep, self.bond_nodes)

    @ti.func
    def _zero_tensor(self):
        if ti.static(self.dim == 2):
            return ti.Vector.zero(self.real, 3)
        else:
            return ti.Matrix.zero(self.real, 3, 3)

    @ti.func
    def _dyad(self, n):
        """The tensor n n of a unit vector n (the direction of the flow)."""
        if ti.static(self.dim == 2):
            return ti.Vector([n[0] * n[0], n[1] * n[1], n[0] * n[1]])
        else:
            return n.outer_product(n)

    @ti.func
    def _along(self, d, P):
        """Strain d . P . d / |d|^2 [-] of the tensor P along the vector d."""
        if ti.static(self.dim == 2):
            return along(d, P[0], P[1], P[2])
        else:
            return along_3d(d, P)

    @ti.func
    def _plastic_parts(self, Xr, P):
        """The plastic angle change (NC) [rad] the strain tensor P gives each corner:
        triangles, the rotation of its edge I->K less that of I->J; tetrahedra, the
        linearised change of the unsigned angle."""
        dthp = ti.Vector.zero(self.real, self.NC)
        if ti.static(self.dim == 2):
            for ci in ti.static(range(self.NC)):
                I, J, K = ti.static(self.corner_nodes[ci])
                dthp[ci] = rotation(Xr[K, :] - Xr[I, :], P[0], P[1], P[2]) - \
                    rotation(Xr[J, :] - Xr[I, :], P[0], P[1], P[2])
        else:
            # a loop, not unrolled: twelve inlined corners made the pass compile for minutes
            nodes = ti.Matrix(self.corner_nodes, dt=ti.i32)
            for ci in range(self.NC):
                I, J, K = nodes[ci, 0], nodes[ci, 1], nodes[ci, 2]
                dthp[ci] = corner_change_3d(Xr[J, :] - Xr[I, :], Xr[K, :] - Xr[I, :], P)
        return dthp

    @ti.func
    def _flow(self, c, alive, Xr, eps, dths, ep, P, dthp, yielded, E, k_total, n_total):
        """Cell flow of cell c this step: (bond plastic strains (NB), hardening variable,
        dgamma, dissipated work [J], plastic angle changes (NC) [rad]) from its plastic
        tensor P and its corners' plastic angle changes dthp before the step and its Green
        strain E. A cell that has not yielded has Ee = E: its equivalent strain is the
        softening's (k_total, n_total). The flow adds dgamma n n to P, so it adds dgamma
        times the corner changes of n n to dthp (linear in P). The work is
        dgamma (s - dgamma S / 2), s the force of the cell's bonds and corners conjugate to
        the flow n n before it and S its stiffness (s falls linearly with dgamma, so the
        trapezoid is exact)."""
        k, n = k_total, n_total
        if yielded:
            k, n = self._rankine(E - P)
        # a cell that has not yielded has not hardened (gamma_p 0): 8 B a cell-step less
        gam = 0.0 * k
        if yielded:
            gam = self.gamma_p[c]
        dg = yield_step(k, gam, self._c("eps_y"), self._c("h_p"), self._c("c_tr"),
                        self._c("c_1"))
        out = ep
        dthp_out = dthp
        work = 0.0 * dg
        if dg > 0.0:
            k_, l0 = self.k[c], self.l0[c]
            N = self._dyad(n)
            s = 0.0 * dg
            S = 0.0 * dg
            for e in ti.static(range(self.NB)):
                i, j = ti.static(self.bond_nodes[e])
                pn = self._along(Xr[j, :] - Xr[i, :], N)
                kl2 = k_[e] * l0[e] * l0[e]
                s += kl2 * (eps[e] - ep[e]) * pn
                S += kl2 * pn * pn
                out[e] = ep[e] + dg * pn
            if ti.static(self.angles):
                lam = self.lam[c]
                gn = self._plastic_parts(Xr, N)
                for ci in ti.static(range(self.NC)):
                    if alive & ti.static(1 << (self.NB + ci)) != 0:
                        lc = self._corner_stiffness(lam, ci)
                        s += lc * (dths[ci] - dthp[ci]) * gn[ci]
                        S += lc * gn[ci] * gn[ci]
                dthp_out = dthp + dg * gn
            work = dg * (s - 0.5 * dg * S)
        return out, gam + dg, dg, work, dthp_out

    @ti.func
    def _softening(self, c, alive, Xr, ur, Gi, eps, yielded, update: ti.template()):
        """Cell softening state of cell c: (1 - D now, 1 - D before this pass, kappa,
        whether kappa grew, alive with the softening bit, and with ``update`` the
        equivalent strain now, its principal direction and the Green strain tensor; Gi:
        _reference_inverse). Past kappa0 for the first time the cell's kappa_f is fixed
        from its width across the principal direction."""
        om = 1.0 + 0.0 * self.l0[c][0]
        fw = om  # the band width's factor (_read_3d)
        om_old = om
        kap_old = 0.0 * om
        kap = kap_old
        grew = False
        k_now, n = 0.0 * om, ti.Vector.zero(self.real, self.dim)
        E = self._zero_tensor()
        soft_bit = ti.static(self.softening_bit)
        if alive & ti.static(self.all_alive & ((1 << self.NB) - 1)) != 0:  # bonds left
            softening = (alive & soft_bit) != 0
            if softening:
                kap_old = self.kappa[c]
                kap = kap_old
            if ti.static(update):
                # what is decided on k_now: growth past kappa0 and kappa, and (cell flow,
                # a cell that has not yielded) yield past eps_y
                floor = ti.max(self._c("kappa0"), kap_old)
                if ti.static(self.cell_flow):
                    floor = ti.min(floor, self._c("eps_y"))
                if ti.static(self.onset_correction and self.dim == 3):
                    E, k_now, n, fw = self._read_3d(c, self._green(Xr, ur, Gi), floor, yielded)
                else:
                    if ti.static(self.onset_correction):
                        E = self._corrected_from_bonds(c, eps)
                    else:
                        E = self._green(Xr, ur, Gi)
                    k_now, n = self._rankine_past(E, floor)
                if k_now > self._c("kappa0") and k_now > kap_old:
                    kap = k_now
                    grew = True
                    if not softening:
                        # onset: kappa_f such that a band this cell wide dissipates G_F
                        w = width_across(Xr, n, self.NV) * fw
                        kf = self._c("kappa0") - self._c("s0") + self._c("band") / w
                        self.kappa_f[c] = ti.max(kf, self._c("kappa0"))
                        alive |= soft_bit
                        kap_old = self._c("kappa0")
            if (alive & soft_bit) != 0:
                kf = self.kappa_f[c]
                om = softening_factor(kap, kf, self._c("kappa0"), self._c("s0"))
                om_old = softening_factor(kap_old, kf, self._c("kappa0"), self._c("s0"))
        return om, om_old, kap, grew, alive, k_now, n, E

    @ti.func
    def _softened_energy(self, c, eps, dth, ep, alive):
        """What softening takes from cell c [J]: its bonds' elastic energy above their
        closure (k l0^2 (el^2 / 2 - C)) and its corners' energy, over the bonds and corners
        alive in ``alive``; D growing by dD dissipates it times dD."""
        l0, k = self.l0[c], self.k[c]
        w = 0.0 * l0[0]
        for e in ti.static(range(self.NB)):
            if (alive >> e) & 1 == 1:
                el = eps[e] - ep[e]
                c_, C = closure(el, self._c("delta"))
                w += k[e] * l0[e] * l0[e] * (0.5 * el * el - C)
        if ti.static(self.angles):
            lam = self.lam[c]
            for ci in ti.static(range(self.NC)):
                if alive & ti.static(1 << (self.NB + ci)) != 0:
                    w += 0.5 * self._corner_stiffness(lam, ci) * dth[ci] * dth[ci]
        return w

    @ti.func
    def _cell(self, c, update: ti.template()):
        """Forces of cell c on its nodes (rows of a NV x dim matrix); updates its state."""
        nid = self.cell_nodes[c]
        x, l, eps, dths, Xr, ur, nrm = self._kinematics(c, nid, False)
        fs = ti.Matrix.zero(self.real, self.NV, self.dim)
        l0, k = self.l0[c], self.k[c]
        ef, ep = self._bond_state(c)
        alive = self.alive[c]
        alive_in = alive
        plastic_step = False
        # cell softening: the bonds of a softening cell act between their intact response
        # and a compression-only closure, weighted by om = 1 - D, its corners with om (what
        # a growing D takes from them it dissipates: _softened_energy). Compressed bonds keep
        # their stiffness, also once the cell has failed (a crack closes: rock is far
        # stronger in compression)
        one = ti.cast(1.0, self.real)
        om, om_old, kap, grew = one, one, 0.0 * one, False
        frozen = False
        failed = False
        k_now, n_now = 0.0 * one, ti.Vector.zero(self.real, self.dim)
        E = self._zero_tensor()
        Gi = self._reference_inverse(Xr)
        # cell flow: most cells of a run never yield: their plastic strains are zero, and
        # only the yielded recover their plastic tensor (once a step)
        yielded = False
        if ti.static(self.cell_flow):
            for e in ti.static(range(self.NB)):
                if ep[e] != 0.0:
                    yielded = True
        if ti.static(self.cell_softening):
            om, om_old, kap, grew, alive, k_now, n_now, E = self._softening(c, alive, Xr, ur, Gi,
                                                                             eps, yielded, update)
            frozen = (alive & ti.static(self.softening_bit)) != 0
            failed = (alive & ti.static((1 << self.NB) - 1)) == 0
        # cell flow: the cell yields as a whole until it starts to soften (then its plastic
        # strains freeze, as its bonds' do without cell flow); its corners act about the
        # angle changes its plastic strain gives them
        dthp = ti.Vector.zero(self.real, self.NC)
        if ti.static(self.cell_flow):
            P = self._zero_tensor()
            if yielded:
                P = self._tensor(Xr, Gi, ep)
                if ti.static(self.angles):
                    dthp = self._plastic_parts(Xr, P)
            if ti.static(update):
                if not (frozen or failed):
                    ep_new, gam, dg, wp, dthp_new = self._flow(c, alive, Xr, eps, dths, ep, P,
                                                               dthp, yielded, E, k_now, n_now)
                    if dg > 0.0:
                        ep = ep_new
                        dthp = dthp_new
                        plastic_step = True
                        self.gamma_p[c] = gam
                        self.w_plastic[c] += ti.cast(wp, ti.f64)
            if ti.static(self.angles):
                dths = dths - dthp
        inv_l = ti.Vector.zero(self.real, self.NB)
        for e in ti.static(range(self.NB)):
            i, j = ti.static(self.bond_nodes[e])
            d = x[j, :] - x[i, :]
            inv_l[e] = 1.0 / l[e]
            g, ep_e, al = eps[e], ep[e], (alive >> e) & 1 == 1
            if ti.static(self.cell_softening):
                if frozen or failed:
                    # a softening (or failed) cell's bonds stop hardening: elastic about
                    # eps_p, between their intact response and closure by om (failed: 0)
                    el = eps[e] - ep[e]
                    c_, C = closure(el, self._c("delta"))
                    o = om
                    if failed:
                        o = 0.0 * om
                    g = o * el + (1.0 - o) * c_
                else:
                    if ti.static(self.cell_flow):
                        g = eps[e] - ep[e]  # about the plastic strain of the cell's flow
                    else:
                        g, ep_e, al = bond_update(eps[e], ep[e], al, ef[e], self._c("eps_y"),
                                                  self._c("eps_b"), self._c("alpha"),
                                                  self.plasticity, False, update)
            else:
                g, ep_e, al = bond_update(eps[e], ep[e], al, ef[e], self._c("eps_y"),
                                          self._c("eps_b"), self._c("alpha"), self.plasticity,
                                          self.fracture, update)
            if ti.static(update and (self.plasticity or self.fracture)):
                if ep_e != ep[e]:
                    plastic_step = True
            ep[e] = ep_e
            if not al:
                alive &= ~(1 << e)
            F = (k[e] * l0[e] * g * inv_l[e]) * d
            fs[j, :] -= F
            fs[i, :] += F
        released = 0.0
        if ti.static(self.angles):
            lam = self.lam[c]
            th0 = ti.Vector.zero(self.real, self.NC)
            # corners that fail on their own past eps_theta theta0 (eps_theta None is NEVER:
            # then theta0 is not read, 8 B a corner a step in f64)
            limited = False
            if ti.static(self.fracture and update):
                limited = self._c("eps_theta") < ti.static(0.5 * NEVER)
                if limited:
                    th0 = self.theta0[c]
            for ci in ti.static(range(self.NC)):
                I, J, K = ti.static(self.corner_nodes[ci])
                ba, bb = ti.static(self.corner_bonds[ci])  # edges I->J (a) and K->I (b)
                a = x[J, :] - x[I, :]
                b = x[K, :] - x[I, :]
                dth = dths[ci]
                lc = self._corner_stiffness(lam, ci)
                bit = ti.static(1 << (self.NB + ci))
                on = (alive & bit) != 0
                if ti.static(self.fracture and update):
                    if on:
                        ok = ((alive >> ba) & 1 == 1) and ((alive >> bb) & 1 == 1)
                        if limited:
                            ok = ok and ti.abs(dth) <= self._c("eps_theta") * th0[ci]
                        if not ok:
                            if ti.static(self.cell_softening):
                                released += 0.5 * om * lc * dth * dth
                            else:
                                released += 0.5 * lc * dth * dth
                            alive &= ~bit
                            on = False
                torque = lc * dth
                if ti.static(self.cell_softening):
                    torque *= om
                if not on:
                    torque = 0.0
                fJ, fK = a * 0.0, b * 0.0
                if ti.static(self.dim == 2):
                    fJ, fK = corner_forces(a, b, torque, inv_l[ba] * inv_l[ba],
                                           inv_l[bb] * inv_l[bb])
                else:
                    fJ, fK = corner_forces_3d(a, b, nrm[ci, :], torque, inv_l[ba] * inv_l[ba],
                                              inv_l[bb] * inv_l[bb])
                fs[J, :] += fJ
                fs[K, :] += fK
                fs[I, :] -= fJ + fK
        if ti.static(self.cell_softening and update):
            if frozen:
                w0 = self._softened_energy(c, eps, dths, ep, alive)
                if grew:
                    w_prev = w0
                    if (alive_in & ti.static(self.softening_bit)) != 0:
                        w_prev = self.w0[c]
                    else:  # the onset: from the last step's configuration and eps_p
                        xp, lp, eps_prev, dth_prev, Xp, up, np_ = self._kinematics(c, nid, True)
                        w_prev = self._softened_energy(c, eps_prev, dth_prev - dthp, ep,
                                                       alive_in)
                    self.kappa[c] = kap
                    released += 0.5 * (w_prev + w0) * (om_old - om)
                    if om <= 0.0:
                        alive = 0  # the cell has failed: none of its bonds and corners act
                self.w0[c] = w0
        # stores only where the state changed: most cells of a run are elastic and intact,
        # so the pass writes little besides the force slots
        if ti.static(update and (self.plasticity or self.fracture)):
            if plastic_step:
                self.eps_p[c] = ep
        if ti.static(update and self.fracture):
            if alive != alive_in:
                self.alive[c] = alive
            if ti.static(self.fracture):
                if released != 0.0:
                    self.released[c] += ti.cast(released, ti.f64)
        return fs

    @ti.func
    def cell_store(self, c, update: ti.template()):
        """Forces of cell c into its own slots (state.force_slot; or added atomically to
        its nodes)."""
        fs = self._cell(c, update)
        nid = self.cell_nodes[c]
        for a in ti.static(range(self.NV)):
            if ti.static(self.atomic):
                ti.atomic_add(self.f[nid[a]], fs[a, :])
            elif ti.static(self.lanes):
                L = ti.static(self.lanes)
                for d in ti.static(range(self.dim)):
                    self.cell_f[c // L][ti.static((a * self.dim + d) * L) + c % L] = fs[a, d]
            else:
                self.cell_f[c * self.NV + a] = fs[a, :]

    @ti.func
    def units(self):
        """Iterations of the cell loop (store_unit): every cell, or with lanes the blocks of
        ``lanes`` cells and then each cell past the last full block."""
        n = self.n_cells[0]
        if ti.static(self.lanes):
            n = n // self.lanes + n % self.lanes
        return n

    @ti.func
    def store_unit(self, w, update: ti.template()):
        """The forces of iteration w of the cell loop (units) into their slots: with lanes,
        block w's elastic arithmetic (_elastic_block) and _cell, one cell at a time, for the
        cells it does not stand for (broken, softening, plastic, near a threshold: rare in
        most of a run) and for each cell past the last full block (one copy of _cell in
        the kernel: it is most of the kernel's compile time)."""
        if ti.static(self.lanes):
            L = ti.static(self.lanes)
            nb = self.n_cells[0] // L
            first, count, ok = nb * L + (w - nb), 1, 0
            if w < nb:
                first, count = w * L, L
                ok = self._elastic_block(w, update)
            if ok != ti.static((1 << L) - 1):
                for l in range(count):
                    if (ok >> l) & 1 == 0:
                        self.cell_store(first + l, update)
        else:
            self.cell_store(w, update)

    @ti.func
    def _elastic_block(self, j, update: ti.template()):
        """Block j (cells j L .. j L + L - 1, L = lanes): every cell's elastic forces
        (_elastic_cell) into its slots, written side by side so that LLVM packs the block's
        cells into vector instructions; returns the bits (1 << l) of the cells whose forces
        they are (_cell gives the same, to rounding, and changes nothing)."""
        L = ti.static(self.lanes)
        F = ti.static(self.NV * self.dim * L)  # the block's forces, then its slacks
        intact = 0
        dths = ti.Matrix.zero(self.real, L, self.NC)
        block = ti.Vector.zero(self.real, ti.static(F + L))
        for l in ti.static(range(L)):
            fs, whole, slack, dth = self._elastic_cell(j * L + l, update)
            for a in ti.static(range(self.NV)):
                for d in ti.static(range(self.dim)):
                    block[ti.static((a * self.dim + d) * L + l)] = fs[a, d]
            block[ti.static(F + l)] = slack
            intact |= whole << l
            for ci in ti.static(range(self.NC)):
                dths[l, ci] = dth[ci]
        # one store of the whole block, after every load: a store between two loads of the
        # fields' root pointer (which LLVM cannot tell apart from it) splits the block's
        # stores into runs the vectoriser does not see as consecutive. The slacks are
        # stored too, so that the vectoriser, which starts from stores, takes the
        # thresholds' arithmetic along (left to compares only, it stayed scalar: the
        # block's pass took twice as long)
        self.cell_f[j] = block
        ok = 0
        for l in ti.static(range(L)):
            ok |= ti.select(block[ti.static(F + l)] > 0.0, 1, 0) << l
        ok &= intact
        if ti.static(self.fracture and self.angles and update):
            # corners that fail on their own past eps_theta theta0 (theta0 read only then,
            # as _cell does)
            if self._c("eps_theta") < ti.static(0.5 * NEVER):
                for l in ti.static(range(L)):
                    th0 = self.theta0[j * L + l]
                    for ci in ti.static(range(self.NC)):
                        if not ti.abs(dths[l, ci]) < self._c("eps_theta") * th0[ci] * MARGIN:
                            ok &= ~(1 << l)
        return ok

    @ti.func
    def _elastic_cell(self, c, update: ti.template()):
        """(forces on its nodes (NV x dim) [N], 1 if it is intact with no plastic strain,
        its slack, its corner changes (NC) [rad]) of triangle c, taken as _cell takes them
        for an intact cell whose bonds and corners all act elastically about zero plastic
        strain. The slack is positive where the cell is below every threshold that would
        change its state or the series' range (the smallest of their margins, in mixed
        units: only its sign counts): with both, _cell gives the same forces, to rounding,
        and changes nothing (with fracture and update the corners' own limit is checked by
        the caller). No branch: a block's cells are packed into vector instructions."""
        Xr, ur = self._relative(self.cell_nodes[c], False)
        x = Xr + ur
        l0, k = self.l0[c], self.k[c]
        whole = ti.select(self.alive[c] == ti.static(self.all_alive), 1, 0)
        if ti.static(self.plasticity or self.fracture):
            ep = self.eps_p[c]
            for e in ti.static(range(self.NB)):
                whole &= ti.select(ep[e] == 0.0, 1, 0)
        slack = ti.cast(1.0, self.real)
        l, eps, turn = self._bond_strains(Xr, ur, l0)
        rot = ti.Vector.zero(self.real, self.NB)
        if ti.static(self.precise and self.angles):
            for e in ti.static(range(self.NB)):
                y, xx = turn[e, 0], turn[e, 1]
                rot[e] = atan_series(y, xx)
                slack = ti.min(slack, SERIES_LIMIT * xx - ti.abs(y))
        dth = ti.Vector.zero(self.real, self.NC)
        if ti.static(self.angles):
            for ci in ti.static(range(self.NC)):
                if ti.static(self.precise):
                    # each rotation within atan(1/16): their difference needs no wrapping
                    ba, bb = ti.static(self.corner_bonds[ci])
                    dth[ci] = rot[bb] - rot[ba]
                elif ti.static(ci == 2):
                    # a triangle that keeps its orientation keeps its angle sum (pi)
                    dth[ci] = -(dth[0] + dth[1])
                    slack = ti.min(slack, x[1, 0] * x[2, 1] - x[1, 1] * x[2, 0])
                else:
                    I, J, K = ti.static(self.corner_nodes[ci])
                    y, xx = corner_turn(x[J, :] - x[I, :], x[K, :] - x[I, :],
                                        Xr[J, :] - Xr[I, :], Xr[K, :] - Xr[I, :])
                    dth[ci] = atan_series(y, xx)
                    slack = ti.min(slack, SERIES_LIMIT * xx - ti.abs(y))
        # the thresholds: a bond's yield (the bond law; cell softening with plasticity and
        # no cell flow) and failure (the bond law's eps_f), the cell's softening onset
        # and (cell flow) yield, decided on its equivalent strain
        if ti.static((self.plasticity or self.fracture) and not self.cell_flow):
            if ti.static(self.plasticity or not self.cell_softening):
                for e in ti.static(range(self.NB)):
                    slack = ti.min(slack, self._c("eps_y") * MARGIN - eps[e])
        if ti.static(self.bond_softening):
            ef = self.eps_f[c]
            for e in ti.static(range(self.NB)):
                slack = ti.min(slack, ef[e] * MARGIN - eps[e])
        if ti.static(self.cell_softening and update):
            floor = self._c("kappa0")
            if ti.static(self.cell_flow):
                floor = ti.min(floor, self._c("eps_y"))
            E = self._zero_tensor()
            if ti.static(self.onset_correction):
                E = self._corrected_from_bonds(c, eps)
            else:
                E = self._green(Xr, ur, self._reference_inverse(Xr))
            k_now, E1 = rankine_strain(E[0], E[1], E[2], self._c("c_tr"), self._c("c_1"))
            slack = ti.min(slack, floor * MARGIN - k_now)
        fs = ti.Matrix.zero(self.real, self.NV, self.dim)
        inv_l = ti.Vector.zero(self.real, self.NB)
        for e in ti.static(range(self.NB)):
            i, j = ti.static(self.bond_nodes[e])
            d = x[j, :] - x[i, :]
            inv_l[e] = 1.0 / l[e]
            F = (k[e] * l0[e] * eps[e] * inv_l[e]) * d
            fs[j, :] -= F
            fs[i, :] += F
        if ti.static(self.angles):
            lam = self.lam[c]
            for ci in ti.static(range(self.NC)):
                I, J, K = ti.static(self.corner_nodes[ci])
                ba, bb = ti.static(self.corner_bonds[ci])
                a = x[J, :] - x[I, :]
                b = x[K, :] - x[I, :]
                torque = self._corner_stiffness(lam, ci) * dth[ci]
                fJ, fK = corner_forces(a, b, torque, inv_l[ba] * inv_l[ba],
                                       inv_l[bb] * inv_l[bb])
                fs[J, :] += fJ
                fs[K, :] += fK
                fs[I, :] -= fJ + fK
        return fs, whole, slack, dth

    @ti.func
    def zero_node_forces(self):
        for i in range(self.n_nodes[0]):
            self.f[i] = ti.Vector.zero(self.real, self.dim)

    @ti.func
    def gather_node(self, i, dt, work: ti.template()):
        """Nodal force of node i from its cell slots (fixed order); with ``work`` also the
        second half of the trapezoidal work of its prescribed components over the last step."""
        f = self.f[i]
        if ti.static(not self.atomic):
            f = ti.Vector.zero(self.real, self.dim)
            for p in range(self.node_offsets[i], self.node_offsets[i + 1]):
                s = self.node_entries[p]
                if ti.static(self.lanes):
                    W = ti.static((self.NV * self.dim + 1) * self.lanes)
                    for d in ti.static(range(self.dim)):
                        f[d] += self.cell_f[s // W][s % W + ti.static(d * self.lanes)]
                else:
                    f += self.cell_f[s]
            self.f[i] = f
        if ti.static(work):
            for d in ti.static(range(self.dim)):
                if self.bc_kind[i][d] == PRESCRIBED:
                    # reaction R = -f; du = v_half dt over the step just taken
                    self.w_ext[i] += ti.cast(-0.5 * f[d] * self.v[i][d] * dt, ti.f64)

    @ti.kernel
    def cell_pass(self, update: ti.template()):
        """Bond and corner forces of every cell at the current displacements."""
        if ti.static(self.atomic):
            self.zero_node_forces()
        for w in range(self.units()):
            self.store_unit(w, update)

    @ti.kernel
    def gather(self, dt: float, work: ti.template()):
        for i in range(self.n_nodes[0]):
            self.gather_node(i, dt, work)

    @ti.kernel
    def cell_energies(self):
        """Per cell: stored energy, plastic and fracture dissipation [J] (f64)."""
        for c in range(self.n_cells[0]):
            self.cell_energy[c] = self.cell_energy_of(c)

    @ti.func
    def cell_energy_of(self, c):
        """Cell c's stored energy, plastic and fracture dissipation [J] (f64 3-vector)."""
        x, l, eps, dth, Xr, ur, nrm = self._kinematics(c, self.cell_nodes[c], False)
        l0, k = self.l0[c], self.k[c]
        ef, ep = self._bond_state(c)
        alive = self.alive[c]
        Gi = self._reference_inverse(Xr)
        if ti.static(self.cell_flow and self.angles):
            dth = dth - self._plastic_parts(Xr, self._tensor(Xr, Gi, ep))
        om = ti.f64(1.0)
        failed = False
        if ti.static(self.cell_softening):
            o, o_old, kap, grew, alive, k_, n_, E_ = self._softening(c, alive, Xr, ur, Gi,
                                                                     eps, False, False)
            om = ti.cast(o, ti.f64)
            failed = (alive & ti.static((1 << self.NB) - 1)) == 0
        stored = ti.f64(0.0)
        plastic = ti.f64(0.0)
        frac = self.released[c]
        for e in ti.static(range(self.NB)):
            al = (alive >> e) & 1 == 1
            kl2 = ti.cast(k[e] * l0[e] * l0[e], ti.f64)
            el = ti.cast(eps[e] - ep[e], ti.f64)
            if ti.static(self.cell_softening):
                c_, C = closure(el, ti.cast(self._c("delta"), ti.f64))
                if failed:
                    stored += kl2 * C
                elif al:
                    stored += kl2 * (om * 0.5 * el * el + (1.0 - om) * C)
            elif al:
                stored += 0.5 * kl2 * el * el
            if ti.static((self.plasticity or self.fracture) and not self.cell_flow):
                p, fr = bond_dissipation(ep[e], al, ef[e], self._c("eps_y"), self._c("eps_b"),
                                         self._c("alpha"), self.bond_softening)
                plastic += kl2 * ti.cast(p, ti.f64)
                frac += kl2 * ti.cast(fr, ti.f64)
        if ti.static(self.cell_flow):
            plastic = self.w_plastic[c]
        if ti.static(self.angles):
            lam = self.lam[c]
            for ci in ti.static(range(self.NC)):
                if alive & ti.static(1 << (self.NB + ci)) != 0:
                    d = ti.cast(dth[ci], ti.f64)
                    stored += om * 0.5 * ti.cast(self._corner_stiffness(lam, ci), ti.f64) * d * d
        return ti.Vector([stored, plastic, frac])
