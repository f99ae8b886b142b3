"""The force passes over the stored neighbour list, one launch after the step's drift.

* The full list (the GPUs' path): each pair evaluated from both sides and every thread writes
  only its own particle's sums, so there are no atomics; two launches per step.
* The pair buffer plus gather (``newton`` without ``scatter``: the previous CPU path, kept as
  a reference): each pair once, in its lower index's row, into a per-slot buffer; a second
  pass lets the partner gather the negated force.
"""

from .._ti import ti


class ListForces:
    """Mixin of :class:`taichi_chute.engine.Engine`: the full-list and pair-buffer passes."""

    @ti.kernel
    def _forces(self, nbr: ti.template(), half: ti.template(), count: ti.template(),
                xi: ti.template(), cf: ti.template(), kick: ti.template(),
                record: ti.template()):
        """Forces and torques on every particle from all its contacts (at the half-step
        velocities), then the second half-kick into the full-step velocities; ``record``
        keeps each pair's force (leading half of the row) and the wall force for the stress.
        Holds while the list is stale."""
        dt = self.dt[None]
        g = self.gravity[None]
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            if self.stale_step[None] < 0:
                si, Ri, xi_pos, vi, wi = self._row(i)
                force, torque, diss, elastic = self._own_share(
                    i, si, Ri, xi_pos, vi, wi, g, dt, nbr, half, xi, cf, cf, record, 0, record)
                for k in range(half[i], count[i]):
                    fc, tc, _, dr, el = self._contact(i, k, si, Ri, xi_pos, vi, wi, nbr, xi, True,
                                                       False)
                    force += fc
                    torque += tc
                self.f[i] = force
                self.tq[i] = torque
                if ti.static(self.track_energy):
                    self.e_dissipated[i] += dt * diss
                    self.e_elastic[i] = elastic
                if ti.static(kick):
                    self.v[i] = vi + 0.5 * dt * force * self.inv_mass[si]
                    self.w[i] = wi + 0.5 * dt * torque * self.inv_inertia[si]
            else:
                self.halted[None] = 1

    @ti.kernel
    def _pairs(self, nbr: ti.template(), half: ti.template(), xi: ti.template(),
               cf: ti.template(), pt: ti.template(), record: ti.template()):
        """Newton's third law, first pass: each pair once, in its lower index's row (the same
        operations as that row's half of ``_forces``); the force on i goes to cf[i, k] (the
        stress reads it), the torque on the partner to pt[i, k], and i's own sum (gravity,
        higher partners, wall) to f and tq. Holds while the list is stale."""
        dt = self.dt[None]
        g = self.gravity[None]
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            if self.stale_step[None] < 0:
                si, Ri, xi_pos, vi, wi = self._row(i)
                force, torque, diss, elastic = self._own_share(
                    i, si, Ri, xi_pos, vi, wi, g, dt, nbr, half, xi, cf, pt, True, 1, record)
                self.f[i] = force
                self.tq[i] = torque
                if ti.static(self.track_energy):
                    self.e_dissipated[i] += dt * diss
                    self.e_elastic[i] = elastic
            else:
                self.halted[None] = 1

    @ti.kernel
    def _gather(self, nbr: ti.template(), half: ti.template(), count: ti.template(),
                mirror: ti.template(), cf: ti.template(), pt: ti.template(),
                kick: ti.template()):
        """Second pass: each particle adds, in slot order as ``_forces`` would, the negated
        force and the torque its lower partners computed for it, then the second half-kick.
        (Reading the partner's slot measured faster than the partner scattering the values
        into this row in the first pass.)"""
        dt = self.dt[None]
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            if self.stale_step[None] < 0:
                force = self.f[i]
                torque = self.tq[i]
                for k in range(half[i], count[i]):
                    j = nbr[i, k]
                    m = mirror[i, k]
                    force += -cf[j, m]
                    torque += pt[j, m]
                self.f[i] = force
                self.tq[i] = torque
                if ti.static(kick):
                    si = self.species[i]
                    self.v[i] = self.v_half[i] + 0.5 * dt * force * self.inv_mass[si]
                    self.w[i] = self.w_half[i] + 0.5 * dt * torque * self.inv_inertia[si]
