"""Each pair once on one CPU thread (``scatter``): the lower row adds the pair's share straight
into the partner's sums (no pair buffer, no gather pass: LAMMPS's newton on), and a whole
batch of steps is one kernel launch. The passes walk the packed rows (``nbr``, ``half``,
``xi`` here are ``NeighborList.up_nbr``, ``up_start``, ``up_xi``; see ``RowSums._own_share``)."""

from .._ti import ti


class ScatterSteps:
    """Mixin of :class:`taichi_chute.engine.Engine`: the one-thread scatter passes."""

    @ti.func
    def _scatter_pairs(self, nbr: ti.template(), half: ti.template(), xi: ti.template(),
                       cf: ti.template(), record_pairs: ti.template(),
                       record_wall: ti.template()):
        """Every pair once, in one serial sweep over sums that start at zero: row i adds its
        own share (gravity, higher partners, wall) to what its lower partners already put into
        its sums, and puts each pair's share into the higher partner's. Only inside a serial
        loop (the partners' sums are plain loads and stores)."""
        dt = self.dt[None]
        g = self.gravity[None]
        for i in range(self.n):
            si, Ri, xi_pos, vi, wi = self._row(i)
            force, torque, diss, elastic = self._own_share(
                i, si, Ri, xi_pos, vi, wi, g, dt, nbr, half, xi, cf, cf, record_pairs, 2,
                record_wall)
            self.f[i] = self.f[i] + force
            self.tq[i] = self.tq[i] + torque
            if ti.static(self.track_energy):
                self.e_dissipated[i] += dt * diss
                self.e_elastic[i] = elastic

    @ti.kernel
    def _scatter_forces(self, nbr: ti.template(), half: ti.template(), xi: ti.template(),
                        cf: ti.template(), record_pairs: ti.template(),
                        record_wall: ti.template(), kick: ti.template()):
        dt = self.dt[None]
        ti.loop_config(serialize=True)
        for _ in range(1):  # everything below is one serial task
            if self.stale_step[None] < 0:
                for i in range(self.n):
                    self._zero_sums(i)
                self._scatter_pairs(nbr, half, xi, cf, record_pairs, record_wall)
                if ti.static(kick):
                    for i in range(self.n):
                        self._kick_one(i, dt)
            else:
                self.halted[None] = 1

    @ti.kernel
    def _scatter_steps(self, m: ti.i32, nbr: ti.template(), half: ti.template(),
                       xi: ti.template(), cf: ti.template(), record: ti.template(),
                       record_wall: ti.template()):
        """m whole steps in one launch (serial loops only), in the operations of
        ``_kick_drift`` + ``_scatter_forces`` per step, with one sweep over the particles
        between two force passes (second half-kick of step s, first half-kick and drift of
        step s + 1, sums zeroed). From the step whose drift made the list stale on, everything
        holds, as in ``step``. ``record``: the last step keeps the pair forces."""
        dt = self.dt[None]
        ti.loop_config(serialize=True)
        for _ in range(1):  # everything below is one serial task
            if self.halted[None] == 0:
                for i in range(self.n):
                    self._kick_drift_one(i, 0, dt)
                    self._zero_sums(i)
            for s in range(m):
                if self.halted[None] == 0:
                    if self.stale_step[None] >= 0:
                        self.halted[None] = 1
                    else:
                        if ti.static(record):
                            if s == m - 1:
                                self._scatter_pairs(nbr, half, xi, cf, True, record_wall)
                            else:
                                self._scatter_pairs(nbr, half, xi, cf, False, False)
                        else:
                            self._scatter_pairs(nbr, half, xi, cf, False, False)
                        if s + 1 < m:
                            for i in range(self.n):
                                self._kick_one(i, dt)
                                self._kick_drift_one(i, s + 1, dt)
                                self._zero_sums(i)
                        else:
                            for i in range(self.n):
                                self._kick_one(i, dt)
