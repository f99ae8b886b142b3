"""Run-time checks and books: the health guard (non-finite state, particles below the base,
the largest overlap) and, with ``track_energy``, the energy balance."""

from .._ti import ti


class Diagnostics:
    """Mixin of :class:`taichi_chute.engine.Engine`: health checks and energy books."""

    @ti.func
    def worst_overlap(self, i, nbr: ti.template(), count: ti.template()):
        """Largest overlap of particle i with its listed partners, relative to R_i + R_j."""
        p = self.x[i]
        Ri = self.radius[self.species[i]]
        worst = 0.0
        for k in range(count[i]):
            j = nbr[i, k]
            xj = ti.Vector([0.0, 0.0, 0.0])
            Rj = self.base_radius * 1.0
            if j < self.n:
                xj = self.x[j]
                Rj = self.radius[self.species[j]]
            else:
                xj = self.xb[j - self.n]
            d = self.min_image(p - xj)
            worst = ti.max(worst, (Ri + Rj - d.norm()) / (Ri + Rj))
        return worst

    @ti.kernel
    def _health(self, nbr: ti.template(), count: ti.template()):
        big = 2147483647
        self.health_i[0] = big
        self.health_i[1] = big
        self.health_i[2] = -1
        self.health_f[None] = 0.0
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            p = self.x[i]
            v = self.v[i]
            ok = True
            for c in ti.static(range(3)):
                if not (ti.abs(p[c]) < 1e30 and ti.abs(v[c]) < 1e30):
                    ok = False
            if not ok:
                ti.atomic_min(self.health_i[0], i)
            if p[1] < self.y_floor[None]:
                ti.atomic_min(self.health_i[1], i)
            worst = self.worst_overlap(i, nbr, count)
            ti.atomic_max(self.health_f[None], worst)
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            worst = self.worst_overlap(i, nbr, count)
            if worst == self.health_f[None] and worst > 0.0:
                ti.atomic_max(self.health_i[2], i)

    def health(self) -> dict:
        """Run-time guard data: first non-finite particle, first particle below the base
        (centre under the lowest base centre), largest relative overlap and its particle."""
        y_floor = (float(self.xb.to_numpy()[: self.n_base, 1].min()) if self.n_base
                   else -float(self.tables.diameter.max()))
        if not hasattr(self, "_y_floor"):
            self._y_floor = y_floor
            self.y_floor[None] = y_floor
        self._health(self.nl.nbr, self.nl.count)
        big = 2147483647
        hi = self.health_i.to_numpy()
        # slots are lowest first, reported as particles
        return {"nonfinite": None if hi[0] == big else int(self.order[hi[0]]),
                "below_base": None if hi[1] == big else int(self.order[hi[1]]),
                "max_overlap": float(self.health_f[None]),
                "max_overlap_particle": int(self.order[hi[2]]) if hi[2] >= 0 else None}

    def energy_balance(self) -> dict:
        """Totals since the engine was built (needs ``track_energy=True``): work done by
        gravity, dissipated energy, current elastic energy and kinetic energy."""
        if not self.track_energy:
            raise RuntimeError("build the Engine with track_energy=True")
        n = self.n
        return {"gravity_work": float(self.e_gravity.to_numpy()[:n].sum()),
                "dissipated": float(self.e_dissipated.to_numpy()[:n].sum()),
                "elastic": float(self.e_elastic.to_numpy()[:n].sum()),
                "kinetic": self.kinetic_energy()}

    def kinetic_energy(self) -> float:
        s = self.get_state()
        m = self.tables.mass[s["species"]]
        inertia = 0.4 * m * (0.5 * self.tables.diameter[s["species"]]) ** 2
        return float(0.5 * (m * (s["velocities"] ** 2).sum(1)).sum()
                     + 0.5 * (inertia * (s["omegas"] ** 2).sum(1)).sum())
