"""Velocity Verlet (translation and rotation, as LAMMPS ``fix nve/sphere``) in the pieces the
step loops put together: the first half-kick and drift, the second half-kick, the periodic wrap
and minimum image, and the reference positions the neighbour list's validity is judged by."""

from .._ti import ti


class Integrator:
    """Mixin of :class:`taichi_chute.engine.Engine`: the per-particle sweeps of a step."""

    @ti.func
    def min_image(self, d):
        # positions are wrapped into [0, L), so |d| < L and one conditional shift suffices
        # (cheaper than a division and a rounding per component in the pair loop)
        if d[0] > 0.5 * self.box_x:
            d[0] -= self.box_x
        elif d[0] < -0.5 * self.box_x:
            d[0] += self.box_x
        if d[2] > 0.5 * self.box_z:
            d[2] -= self.box_z
        elif d[2] < -0.5 * self.box_z:
            d[2] += self.box_z
        return d

    @ti.kernel
    def _wrap(self):
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            p = self.x[i]
            p[0] -= self.box_x * ti.floor(p[0] / self.box_x)
            p[2] -= self.box_z * ti.floor(p[2] / self.box_z)
            self.x[i] = p

    @ti.kernel
    def _kick_drift(self, k: ti.i32):
        """First half-kick and drift of step k of a batch, into the half-step velocities
        (the force pass reads those and writes the full-step ones, so no particle's update
        races with its partners' reads). A particle that has moved more than skin/2 since
        the last rebuild marks the list stale at step k (the force pass then holds, see
        ``step``)."""
        dt = self.dt[None]
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            if self.halted[None] == 0:
                self._kick_drift_one(i, k, dt)

    @ti.func
    def _kick_drift_one(self, i, k, dt):
        s = self.species[i]
        v = self.v[i] + 0.5 * dt * self.f[i] * self.inv_mass[s]
        self.w_half[i] = self.w[i] + 0.5 * dt * self.tq[i] * self.inv_inertia[s]
        p = self.x[i] + dt * v
        if ti.static(self.track_energy):
            self.e_gravity[i] += self.mass[s] * self.gravity[None].dot(dt * v)
        p[0] -= self.box_x * ti.floor(p[0] / self.box_x)
        p[2] -= self.box_z * ti.floor(p[2] / self.box_z)
        self.v_half[i] = v
        self.x[i] = p
        d = self.min_image(p - self.x_ref[i])
        if d.dot(d) > self.half_skin2:
            self.stale_step[None] = k  # every writer writes the same k

    @ti.func
    def _kick_one(self, i, dt):
        si = self.species[i]
        self.v[i] = self.v_half[i] + 0.5 * dt * self.f[i] * self.inv_mass[si]
        self.w[i] = self.w_half[i] + 0.5 * dt * self.tq[i] * self.inv_inertia[si]

    @ti.func
    def _zero_sums(self, i):
        self.f[i] = ti.Vector([0.0, 0.0, 0.0])
        self.tq[i] = ti.Vector([0.0, 0.0, 0.0])

    @ti.kernel
    def _copy_half_velocities(self):
        # a force pass outside a step (set-up, set_state) sees the state's own velocities
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            self.v_half[i] = self.v[i]
            self.w_half[i] = self.w[i]

    @ti.kernel
    def _set_reference(self):
        self.stale_step[None] = -1
        self.halted[None] = 0
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            self.x_ref[i] = self.x[i]
