"""A contact law compiled from its sub-models: the physics of one contact, written once.

Every pair-iteration strategy of the engine (full list, pair buffer, one-thread scatter, thread
teams) and the flat wall call :meth:`ContactLaw.pair`; the strategies own only their loop and
their sums. ``pair`` returns the force on i, the torques on i and on its partner, the new
history, and the dissipation rate and stored energy of the contact.

Exactness between the two sides of a pair: every term is antisymmetric under i <-> j (n -> -n,
v_rel -> -v_rel, the tangential spring -> its negative; the rolling spring, which does not flip,
enters through n x F_r), given the same ``spin`` operands in the same order. So a pair evaluated
from the partner's row gives the exact negated force and history, which lets the engine
evaluate every pair from both sides over a full neighbour list (GPUs, no float atomics) and
still conserve momentum to round-off. The torque on i from its lower-indexed partner
(``lower``) is formed in the operations the partner's own evaluation uses for its partner's
torque, so every strategy gets the same torques bit for bit.

History: one vector of ``history`` components per contact, the sub-models' blocks end to end
(tangential first); ``history_signs`` gives per component the sign of the partner's copy.
"""

from .._ti import field, real, ti


@ti.func
def carried_spring(xi, n):
    """A stored spring (tangential or rolling) carried into the tangent plane of the current
    normal n keeping its length: the contact frame turns as the pair rolls and moves."""
    xi_len2 = xi.dot(xi)
    xi_p = xi - xi.dot(n) * n
    xp_len2 = xi_p.dot(xi_p)
    if xp_len2 > 0.0:
        xi_p *= ti.sqrt(xi_len2 / xp_len2)
    return xi_p


@ti.data_oriented
class _Coefficient:
    """One coefficient of the law: compiled as a scalar when every pair has the same value
    (one load per contact from a line every contact reads), else as an [S, S + 2] table.
    Which of the two is a compile-time choice of the tables the engine is built for."""

    def __init__(self, uniform: bool):
        self.uniform = bool(uniform)
        self.field = field(real())  # 0-d when uniform

    @ti.func
    def at(self, si, pj):
        v = 0.0
        if ti.static(self.uniform):
            v = self.field[None]
        else:
            v = self.field[si, pj]
        return v


@ti.data_oriented
class ContactLaw:
    """``spec``: a :class:`taichi_chute.contact.LawSpec` (which sub-models); ``switches``: the
    compile-time choices of the tables it is built for; ``friction``: whether the tangential
    sub-model is compiled in (mu > 0 for some pair); ``uniform``: the coefficients with one
    value for every pair (compiled as scalars)."""

    def __init__(self, spec, n_species: int, fb, switches: dict, friction: bool,
                 uniform: set = frozenset()):
        self.spec = spec
        self.name = spec.model
        self.friction = bool(friction)
        self.rolling_on = spec.rolling is not None
        self.switches = dict(switches)
        S = n_species
        R = real()
        self.parts = [p for p in (spec.normal, spec.damping, spec.tangential, spec.rolling)
                      if p is not None]
        # A pair's coefficients are loaded once, at the start of ``pair``, in one fixed order
        # (the species tables, then the scalars, each in the sub-models' order: damping,
        # normal, tangential, rolling) into a vector c the sub-models index. The order is part
        # of the numbers: with Taichi's fast math, LLVM reassociates a product of several
        # factors by the order in which they were defined, so loading the same coefficients
        # in another order changes last bits (measured: 3 of 10 unlike-species contacts).
        species, scalars = [], []
        for p in (spec.damping, spec.normal, spec.tangential, spec.rolling):
            if p is None:
                continue
            for name in p.table_names:
                group = scalars if name in uniform else species
                if name not in species + scalars:
                    group.append(name)
        self._names = species + scalars
        self.coefficients = [_Coefficient(name in uniform) for name in self._names]
        if scalars:
            fb.place(*[c.field for c in self.coefficients if c.uniform])
        if species:
            # one block: a contact's per-pair numbers share cache lines
            fb.dense(ti.ij, (S, S + 2)).place(*[c.field for c in self.coefficients
                                                 if not c.uniform])
        self._n_coefficients = len(self._names)
        index = {name: k for k, name in enumerate(self._names)}
        self.normal = spec.normal.device()(index, self.switches)
        self.damping = spec.damping.device()(index, self.switches)
        self.tangential = spec.tangential.device()(index, self.switches)
        self.rolling = spec.rolling.device()(index, self.switches) if self.rolling_on else None
        blocks = []
        if self.friction:
            blocks.append(spec.tangential)
        if self.rolling_on:
            blocks.append(spec.rolling)
        self.history = sum(b.history for b in blocks)
        self.history_signs = tuple(s for b in blocks
                                   for s in [b.history_partner_sign] * b.history)
        # where the rolling spring starts in the history vector
        self.rolling_offset = spec.tangential.history if self.friction else 0
        self._real = R
        self._history_len = max(self.history, 1)

    def load(self, t, base_radius: float):
        """Copy a tables object's numbers to the device (tables two sub-models both read must
        agree)."""
        import numpy as np

        from .._ti import np_real
        seen = {}
        for p in self.parts:
            for name, a in p.tables(t, base_radius).items():
                a = np.asarray(a, float)
                if name in seen:
                    if not np.array_equal(seen[name], a):
                        raise ValueError(f"contact sub-models disagree on the table {name!r}")
                    continue
                seen[name] = a
                coef = self.coefficients[self._names.index(name)]
                if coef.uniform:
                    if not np.all(a == a.flat[0]):
                        raise ValueError(f"contact coefficient {name!r} was compiled as one "
                                         "value for every pair; build a new engine")
                    coef.field[None] = float(a.flat[0])
                else:
                    coef.field.from_numpy(a.astype(np_real()))

    @ti.func
    def coefficients_of(self, si, pj):
        """The pair's coefficients, in the law's order (see ``__init__``)."""
        c = ti.Vector.zero(self._real, self._n_coefficients)
        for q in ti.static(range(self._n_coefficients)):
            c[q] = self.coefficients[q].at(si, pj)
        return c

    @ti.func
    def touching(self, r2, rsum):
        """Whether a pair at squared distance r2 is in contact."""
        return r2 < rsum * rsum

    @ti.func
    def no_history(self):
        return ti.Vector.zero(self._real, self._history_len)

    @ti.func
    def pair(self, d, r, rsum, Ri, Rj, v_rel, wi, wj, si, pj, h, dt,
             track_energy: ti.template(), lower: ti.template(), partner: ti.template(),
             wall: ti.template()):
        """One contact: d = x_i - x_j (minimum image), r = |d| < rsum, v_rel = v_i - v_j;
        ``pj`` the partner's species, S for a fixed base particle, S + 1 the flat wall
        (``wall``: Rj and wj are not read). ``lower``: the partner has the lower index (the
        spin operands and the torque on i are formed in its order); ``partner``: also form the
        torque on the partner."""
        c = self.coefficients_of(si, pj)
        n = d / r
        delta = rsum - r
        vn = v_rel.dot(n)
        f_el, stiffness, a = self.normal.force(delta, c)
        eta = self.damping.coefficient(stiffness, c)
        fn = f_el - eta * vn
        force = fn * n
        torque = ti.Vector([0.0, 0.0, 0.0])
        torque_j = ti.Vector([0.0, 0.0, 0.0])
        h_new = self.no_history()
        dissipation = 0.0
        elastic = 0.0
        if ti.static(track_energy):
            dissipation = eta * vn * vn
            elastic = self.normal.elastic_energy(delta, f_el, stiffness)
        if ti.static(self.friction):
            spin = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(wall):
                spin = Ri * wi
            elif ti.static(lower):
                spin = Rj * wj + Ri * wi
            else:
                spin = Ri * wi + Rj * wj
            vt = v_rel - vn * n - spin.cross(n)
            xi = ti.Vector([0.0, 0.0, 0.0])
            for c in ti.static(range(3)):
                xi[c] = h[c]
            ft, xi_new, dissipation, elastic = self.tangential.force(
                n, vt, xi, dt, fn, eta, a, c, dissipation, elastic, track_energy)
            force += ft
            for c in ti.static(range(3)):
                h_new[c] = xi_new[c]
            if ti.static(wall):
                torque = (-Ri * n).cross(ft)
            elif ti.static(lower):
                # as the partner's row forms it: (R_i / R_j) (-R_j n_ji) x F_t,ji
                torque = (Ri / Rj) * ((-Rj * (-n)).cross(-ft))
            else:
                torque = (-Ri * n).cross(ft)
            if ti.static(partner):
                # the torque on j, in exactly the operations j's own row would use
                torque_j = (Rj / Ri) * ((-Ri * n).cross(ft))
        if ti.static(self.rolling_on):
            relrot = ti.Vector([0.0, 0.0, 0.0])
            if ti.static(wall):
                relrot = wi
            else:
                relrot = wi - wj
            o = ti.static(self.rolling_offset)
            hr = ti.Vector([0.0, 0.0, 0.0])
            for c in ti.static(range(3)):
                hr[c] = h[o + c]
            t_roll, hr_new, dissipation, elastic = self.rolling.torque(
                n, relrot, hr, dt, fn, c, dissipation, elastic, track_energy)
            for c in ti.static(range(3)):
                h_new[o + c] = hr_new[c]
            torque += t_roll
            if ti.static(partner):
                torque_j -= t_roll
        return force, torque, torque_j, h_new, dissipation, elastic
