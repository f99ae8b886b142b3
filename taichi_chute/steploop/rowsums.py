"""What every force pass is built of: one listed contact, the flat wall, and a row's own share
of the sums (gravity, its pairs with higher partners, the wall), with the partner's share of
each pair put where the strategy wants it. The contact physics itself is the law's
(``taichi_chute.contact``): these functions load the operands and call ``self.law.pair``."""

from .._ti import ti


class RowSums:
    """Mixin of :class:`taichi_chute.engine.Engine`: one row of a force pass."""

    @ti.func
    def _contact(self, i, k, si, Ri, xi_pos, vi, wi, nbr: ti.template(), xi: ti.template(),
                 lower: ti.template(), partner: ti.template(), packed: ti.template() = False):
        """Force and torque on i from its listed partner in slot k (zero if not touching),
        its dissipation rate and elastic energy. ``lower``: the partner has the lower index;
        the pair is then evaluated with the operands in the lower index's order, which makes
        the result the exact negative of the partner's own evaluation. ``packed``: nbr and xi
        are the packed rows (``NeighborList.up_nbr``, ``up_xi``) and k a place in them."""
        j = self._at(nbr, i, k, packed)
        # only the position (and radius) of a listed partner is needed to tell whether it
        # touches; most listed pairs do not (skin), so its velocity, spin and the pair tables
        # are loaded only for actual contacts
        xj = ti.Vector([0.0, 0.0, 0.0])
        Rj = self.base_radius * 1.0
        sj = 0
        flowing = j < self.n
        if flowing:
            sj = self.species[j]
            xj = self.x[j]
            Rj = self.radius[sj]
        else:
            xj = self.xb[j - self.n]
        d = self.min_image(xi_pos - xj)
        r2 = d.dot(d)
        rsum = Ri + Rj
        fc = ti.Vector([0.0, 0.0, 0.0])
        tc = ti.Vector([0.0, 0.0, 0.0])
        tcj = ti.Vector([0.0, 0.0, 0.0])
        dr = 0.0
        el = 0.0
        if self.law.touching(r2, rsum):
            vj = ti.Vector([0.0, 0.0, 0.0])
            wj = ti.Vector([0.0, 0.0, 0.0])
            pj = self.n_species  # the law's column for a fixed base particle
            if flowing:
                vj = self.v_half[j]
                wj = self.w_half[j]
                pj = sj
            h = self.law.no_history()
            if ti.static(self.history):
                h = self._at(xi, i, k, packed)
            h_new = self.law.no_history()
            fc, tc, tcj, h_new, dr, el = self.law.pair(
                d, ti.sqrt(r2), rsum, Ri, Rj, vi - vj, wi, wj, si, pj, h, self.dt[None],
                self.track_energy, lower, partner, False)
            if ti.static(self.history):
                self._keep_history(xi, i, k, h_new, packed)
        else:
            if ti.static(self.history):
                self._keep_history(xi, i, k, self.law.no_history(), packed)
        return fc, tc, tcj, dr, el

    @ti.func
    def _at(self, rows: ti.template(), i, k, packed: ti.template()):
        """Slot k of row i, or place k of the packed rows."""
        if ti.static(packed):
            return rows[k]
        else:
            return rows[i, k]

    @ti.func
    def _keep_history(self, xi: ti.template(), i, k, h, packed: ti.template()):
        if ti.static(packed):
            xi[k] = h
        else:
            xi[i, k] = h

    @ti.func
    def _wall(self, i, si, Ri, xi_pos, vi, wi, dt, record: ti.template()):
        """Frictional flat wall at y = 0 (the rolling test and flat-base chutes): force and
        torque on i, dissipation rate and elastic energy; the law's column S + 1."""
        fc = ti.Vector([0.0, 0.0, 0.0])
        tc = ti.Vector([0.0, 0.0, 0.0])
        dr = 0.0
        el = 0.0
        if xi_pos[1] < Ri:
            r = ti.max(xi_pos[1], 1e-12 * Ri)
            d = ti.Vector([0.0, r, 0.0])
            h = self.law.no_history()
            if ti.static(self.history):
                h = self.wall_xi[i]
            zero = ti.Vector([0.0, 0.0, 0.0])
            h_new = self.law.no_history()
            tcj = ti.Vector([0.0, 0.0, 0.0])
            fc, tc, tcj, h_new, dr, el = self.law.pair(
                d, r, Ri, Ri, 0.0, vi, wi, zero, si, self.n_species + 1, h, dt,
                self.track_energy, False, False, True)
            if ti.static(self.history):
                self.wall_xi[i] = h_new
        else:
            if ti.static(self.history):
                self.wall_xi[i] = self.law.no_history()
        if ti.static(record):
            self.wall_force[i] = fc
        return fc, tc, dr, el, xi_pos[1] < Ri

    @ti.func
    def _row(self, i):
        """What every force pass reads of particle i: species, radius, position and the
        half-step velocities."""
        si = self.species[i]
        return si, self.radius[si], self.x[i], self.v_half[i], self.w_half[i]

    @ti.func
    def _own_share(self, i, si, Ri, xi_pos, vi, wi, g, dt, nbr: ti.template(),
                   half: ti.template(), xi: ti.template(), cf: ti.template(),
                   pt: ti.template(), record_pairs: ti.template(), share: ti.template(),
                   record_wall: ti.template(), c=0, hi=0):
        """Gravity, the pairs with higher partners (each pair's energy is booked once, by its
        lower index) and the wall: the part of i's force every force pass computes alike.
        ``record_pairs`` keeps each pair's force in cf (slot k of the row's leading half).
        The partner's share (``share``): 0 none (it evaluates the pair itself), 1 its torque
        into pt (it gathers later), 2 added straight into its force and torque sums (serial
        loops only), 3 the same for a partner of team c's own (rows below ``hi``), else into
        team c's private sums for it. Shares 2 and 3 walk the packed rows: nbr and xi are
        ``up_nbr`` and ``up_xi``, and half is ``up_start`` (row i's higher partners are
        places half[i] .. half[i + 1] - 1)."""
        packed = ti.static(share >= 2)
        force = self.mass[si] * g
        torque = ti.Vector([0.0, 0.0, 0.0])
        diss = 0.0
        elastic = 0.0
        k0 = 0
        k1 = half[i]
        if ti.static(packed):
            k0 = half[i]
            k1 = half[i + 1]
        for k in range(k0, k1):
            fc, tc, tcj, dr, el = self._contact(i, k, si, Ri, xi_pos, vi, wi, nbr, xi, False,
                                                share > 0, packed)
            force += fc
            torque += tc
            if ti.static(self.track_energy):
                diss += dr
                elastic += el
            if ti.static(record_pairs):
                cf[i, k - k0] = fc
            if ti.static(share == 1):
                pt[i, k] = tcj
            if ti.static(share == 2):
                j = nbr[k]
                # base particles are not integrated; most listed pairs do not touch
                if j < self.n and fc.norm_sqr() + tcj.norm_sqr() > 0.0:
                    self.f[j] = self.f[j] - fc
                    self.tq[j] = self.tq[j] + tcj
            if ti.static(share == 3):
                j = nbr[k]
                if j < self.n and fc.norm_sqr() + tcj.norm_sqr() > 0.0:
                    if j < hi:
                        self.f[j] = self.f[j] - fc
                        self.tq[j] = self.tq[j] + tcj
                    else:
                        self.team_f[c, j] = self.team_f[c, j] - fc
                        self.team_tq[c, j] = self.team_tq[c, j] + tcj
        if ti.static(self.flat_base):
            fc, tc, dr, el, touch = self._wall(i, si, Ri, xi_pos, vi, wi, dt, record_wall)
            if touch:
                force += fc
                torque += tc
                if ti.static(self.track_energy):
                    diss += dr
                    elastic += el
        return force, torque, diss, elastic
