"""The DEM engine: particle state (structure of arrays), forces and time stepping.

Flowing particles are integrated with velocity Verlet (translation and rotation, as LAMMPS
``fix nve/sphere``); base particles are fixed, stored separately, never integrated. The kernels
are specialised at compile time to the scene: friction on/off (a frictionless scene has no spring
history at all), bumpy or flat base, precision.

On GPUs a time step is two kernel launches (half-kick and drift, then the forces and the second
half-kick; each row evaluates all its pairs). On the CPU each pair is evaluated once and a batch
of steps is one launch, run by one thread or by thread teams (see ``Engine.__init__``). Nowhere
is there a read back to the host per step: the list's validity (every particle within skin/2 of
where the list was built) is checked on the device at every step, and a stale list makes the
force pass hold until the host, which looks once per batch of steps, rebuilds it. The rebuild
therefore happens at exactly the step where a per-step check would have made it.
"""

import math

import numpy as np

from . import physics
from ._ti import FieldTree, field, np_real, real, serial_cpu, ti, vector_field
from .contact import build_law, law_spec, law_switches
from .neighbors import NeighborList
from .resources import ROWS_PER_TEAM


def _inverse(perm: np.ndarray) -> np.ndarray:
    """The inverse permutation: ``out[perm[k]] = k``."""
    out = np.empty(len(perm), np.int64)
    out[perm] = np.arange(len(perm))
    return out


@ti.data_oriented
class Engine:
    """Low-level engine. Most users build it through :class:`taichi_chute.Simulation`."""

    def __init__(self, positions, species, tables: physics.PairTables, box_x: float,
                 box_z: float, dt: float, base_positions=None, flat_base: bool = False,
                 theta_deg: float = 0.0, gravity: float = 1.0, skin: float = 0.3,
                 capacity: int = 0, y_hi=None, base_diameter: float = 1.0,
                 track_energy: bool = False, record_contact_forces: bool = False,
                 slot_major: bool | None = None, newton: bool | None = None,
                 scatter: bool | None = None, teams: int | None = None,
                 sort_interval: int = 1000):
        positions = np.asarray(positions, float).reshape(-1, 3)
        species = np.asarray(species, np.int32).reshape(-1)
        if base_positions is None:
            base_positions = np.zeros((0, 3))
        base_positions = np.asarray(base_positions, float).reshape(-1, 3)
        self.n = len(positions)
        self.n_base = len(base_positions)
        self.n_species = tables.n_species
        if self.n < 1:
            raise ValueError("scene.n_particles must be >= 1")
        if species.min() < 0 or species.max() >= self.n_species:
            raise ValueError("species index out of range")
        self.tables = tables
        self.box_x, self.box_z = float(box_x), float(box_z)
        self.dt_value = float(dt)
        self.friction = tables.mu > 0.0
        # energy bookkeeping (gravity work, dissipation, elastic energy) is compiled in only
        # when asked for: the stability tests and energy guards need it, production runs don't
        self.track_energy = bool(track_energy)
        self.flat_base = bool(flat_base)
        self.skin = float(skin)
        self.half_skin2 = (0.5 * self.skin) ** 2
        # per-pair forces of the last step of each ``step`` call are kept only when a stress
        # reduction needs them (they cost a store per pair)
        self.record_contact_forces = bool(record_contact_forces)
        self.forces_recorded_at = None
        # neighbour slots: rows contiguous on the CPU, slot k contiguous across particles on
        # GPUs (coalesced loads); None picks by backend
        from ._ti import settings
        st = settings() or {}
        cpu = st.get("actual_arch", "x64") in ("x64", "arm64")
        if slot_major is None:
            slot_major = not cpu
        self.slot_major = bool(slot_major)
        self.serial = serial_cpu()  # one CPU thread: serial loops, no thread-pool hand-off
        pool = int(st.get("threads_used") or 1) if cpu else 1
        # Newton's third law: each pair evaluated once, by its lower index. GPUs keep the full
        # list (each pair from both sides, every thread writes only its own particle's sums:
        # two launches per step, no atomics). With ``scatter=False`` the partner gathers the
        # negated force from a pair buffer in a second pass (the previous CPU path, kept as a
        # reference). None: on for the CPU backend.
        if newton is None:
            newton = self.serial if scatter is False else cpu
        self.newton = bool(newton)
        # Scatter: the lower row adds the pair's share straight into the partner's sums (no
        # pair buffer, no gather pass: LAMMPS's newton on) and a whole batch of steps is one
        # kernel launch, run by one thread or by thread teams (below). One core, 10 000
        # particles: 7.2 M particle-steps/s against 5.2 M with the pair buffer (LAMMPS one
        # rank: 7.75 M). On a GPU it is a (slow, serial) reference path for tests. None: on for
        # the CPU backend.
        if scatter is None:
            scatter = cpu and self.newton
        self.scatter = bool(scatter)
        if self.scatter and not self.newton:
            raise ValueError("Engine(scatter=True) evaluates each pair once: it needs newton")
        # Teams: with T > 1 CPU threads, the batch launch runs T threads, each owning a
        # contiguous range of rows for the whole batch (for the force pass balanced by pair
        # work at every rebuild, for the sweeps over particles even); they meet at a spinning
        # barrier twice per step. Each pair is still evaluated once, by its lower row; a
        # share for a partner of another team goes into the row owner's private sums, which
        # the partner's owner adds after the barrier, in team order (deterministic for a
        # given T, equal to the one-thread sums to round-off). This
        # replaces a Taichi thread-pool launch per phase, whose workers took 0.7-3 ms to wake
        # on the VMs measured, longer than a step. A team needs enough rows to outweigh its
        # barriers and the one wake-up per batch: None gives min(threads, n // rows_per_team)
        # teams on the CPU backend with scatter, and one thread (no teams) below two.
        if teams is None:
            teams = min(pool, self.n // self.rows_per_team) if (cpu and self.scatter) else 1
        self.teams = max(1, int(teams))
        if self.teams > 1:
            if not cpu:
                raise ValueError("Engine(teams > 1) is for the CPU backend")
            if self.teams > pool:
                raise ValueError(f"Engine(teams={self.teams}) needs as many CPU threads; "
                                 f"Taichi runs {pool}")
            if not self.scatter:
                raise ValueError("Engine(teams > 1) evaluates each pair once: it needs scatter")
        # with scatter on the CPU, the per-rebuild and set-up loops run serial too (a parallel
        # launch waits for the thread pool's workers to wake)
        self.serial_loops = self.serial or (cpu and self.scatter)
        self.base_radius = 0.5 * float(base_diameter)
        self.gravity_magnitude = float(gravity)
        dmax = float(max(tables.diameter.max(), base_diameter))
        self.cut = dmax + self.skin
        if min(self.box_x, self.box_z) < 2.0 * self.cut:
            raise ValueError(
                f"scene.box_x and scene.box_z must be >= {2*self.cut:.3g} d (twice the "
                "neighbour cut-off) for the minimum-image convention")
        R = real()
        n1 = max(self.n, 1)
        fb = FieldTree()
        self.x = vector_field(3, R)
        self.v = vector_field(3, R)
        self.w = vector_field(3, R)
        self.f = vector_field(3, R)
        self.tq = vector_field(3, R)
        self.x_ref = vector_field(3, R)
        self.v_half = vector_field(3, R)
        self.w_half = vector_field(3, R)
        self.species = field(ti.i32)
        # structure of arrays: one block per quantity (interleaving x, v, w measured no faster
        # on the CPU backend, and separate blocks keep host transfers contiguous)
        for fld in (self.x, self.v, self.w, self.f, self.tq, self.x_ref, self.v_half,
                    self.w_half, self.species):
            fb.dense(ti.i, n1).place(fld)
        if self.track_energy:
            # in the engine's precision: f32 backends (Metal) have no f64
            self.e_gravity = field(R)  # work done by gravity on i (accumulated)
            self.e_dissipated = field(R)  # energy dissipated in i's contacts
            self.e_elastic = field(R)  # i's share of the current elastic energy
            fb.dense(ti.i, n1).place(self.e_gravity, self.e_dissipated, self.e_elastic)
        self.xb = vector_field(3, R)
        fb.dense(ti.i, max(self.n_base, 1)).place(self.xb)
        S = self.n_species
        self.mass = field(R)
        self.radius = field(R)
        self.inv_mass = field(R)
        self.inv_inertia = field(R)
        fb.dense(ti.i, S).place(self.mass, self.radius, self.inv_mass, self.inv_inertia)
        # the contact law is compiled in: its tables and its pair function; the per-contact
        # history (its length, and the sign of the partner's copy) is the law's
        self.law = build_law(tables, S, fb, self.friction, self.base_radius)
        self.history = self.law.history
        self.wall_xi = None
        if self.flat_base and self.history:
            self.wall_xi = vector_field(self.history, R)
            fb.dense(ti.i, n1).place(self.wall_xi)
        self.wall_force = None
        if self.flat_base and self.record_contact_forces:
            self.wall_force = vector_field(3, R)
            fb.dense(ti.i, n1).place(self.wall_force)
        self.gravity = vector_field(3, R)
        self.dt = field(R)
        # step (in the current batch) at which the list went stale, -1 while valid; halted: the
        # force pass saw it stale and the remaining steps of the batch hold
        self.stale_step = field(ti.i32)
        self.halted = field(ti.i32)
        self.health_f = field(R)      # largest overlap / min diameter
        self.y_floor = field(R)
        fb.place(self.gravity, self.dt, self.stale_step, self.halted, self.health_f, self.y_floor)
        self.health_i = field(ti.i32)  # first non-finite, first below base, worst
        fb.dense(ti.i, 3).place(self.health_i)
        if self.teams > 1:
            T = self.teams
            # each team's private sums for the rows of higher teams (its rows' shares for partners
            # there; a team's own rows are summed straight into f and tq)
            self.team_f = vector_field(3, R)
            self.team_tq = vector_field(3, R)
            fb.dense(ti.ij, (T, n1)).place(self.team_f, self.team_tq)
            self.team_lo = field(ti.i32)  # team c owns rows team_lo[c] .. team_lo[c + 1]
            fb.dense(ti.i, T + 1).place(self.team_lo)
            # the highest row of team c that a lower team's row has as a partner: only rows
            # up to it have shares in lower teams' sums (rows ordered in space: a thin layer)
            self.team_recv_hi = field(ti.i32)
            fb.dense(ti.i, T).place(self.team_recv_hi)
            # the sweeps over particles (kicks, drift, sums) split the rows evenly instead: a
            # split of equal pair work gives the team with the denser rows fewer particles,
            # and each barrier would wait for the other team in turn
            self.team_row_lo = field(ti.i32)
            fb.dense(ti.i, T + 1).place(self.team_row_lo)
            # The barrier's counter and the abort flag are spun on with atomic read-modify-
            # writes: each sits alone in its cache line (element SYNC of a 192-byte field).
            # As 0-d fields they shared a line with dt, gravity and the stale flag, which every
            # contact reads, so a waiting team stole that line from the working one on each
            # spin (study scene, two cores, interleaved runs: 1004 -> 953 us per step)
            self.barrier = field(ti.i32)
            self.team_abort = field(ti.i32)
            fb.dense(ti.i, 3 * self.SYNC).place(self.barrier)
            fb.dense(ti.i, 3 * self.SYNC).place(self.team_abort)
            self.team_spins = field(ti.i64)  # spins each team waited at barriers, in all
            fb.dense(ti.i, T * self.SYNC).place(self.team_spins)  # one line per team
        self._tree = fb.finalize()

        self.set_tables(tables)
        self.set_dt(dt)
        self.set_theta(theta_deg)
        self.x.from_numpy(self._pad(positions))
        self.species.from_numpy(np.pad(species, (0, n1 - self.n)).astype(np.int32))
        zeros = np.zeros((n1, 3), np_real())
        for fld in (self.v, self.w, self.f, self.tq):
            fld.from_numpy(zeros)
        if self.wall_xi is not None:
            self.wall_xi.from_numpy(zeros)
        if self.n_base:
            self.xb.from_numpy(base_positions.astype(np_real()))
        self._wrap()
        if y_hi is None:
            y_hi = float(positions[:, 1].max()) + dmax
        y_lo = (float(base_positions[:, 1].min()) if self.n_base else 0.0) - dmax
        self._grid_range = (y_lo, max(float(y_hi), y_lo + self.cut))
        if capacity <= 0:
            capacity = self.default_capacity()
        self.nl = self._new_list(capacity)
        self.step_count = 0
        self._since_sort = 0  # steps since the particles were last re-sorted in space
        if int(sort_interval) < 0:
            raise ValueError("engine.sort_interval must be >= 0 (steps; 0: never re-sort)")
        self.sort_interval = int(sort_interval)
        self.sorts = 0
        # slot -> particle: the engine re-sorts its slots in space (see ``_reorder``); every
        # host array in and out is in the particles' own (input) order
        self.order = np.arange(self.n)
        self._reorder_hooks = []  # callables(perm) of per-particle device state kept elsewhere
        self._sort_tree = None  # the re-sort's scratch, allocated at the first re-sort
        self.launched_steps = 0  # step launches, the held ones after a stale list included
        self._list_life = self.check_every  # steps the last neighbour list lasted
        self._list_age = 0                  # steps taken with the current one
        self.rebuilds = 0
        self.list_grows = 0
        if self.teams > 1 and self._team_probe():
            import warnings
            warnings.warn(f"Engine(teams={self.teams}): the CPU threads did not all start the "
                          "team loop; stepping on one thread instead", RuntimeWarning)
            self.teams = 1
        self.rebuild(first=True)
        self.compute_forces()

    # ---------------------------------------------------------------- set-up
    def default_capacity(self) -> int:
        # neighbours within d + skin at random close packing (phi ~0.64), plus headroom for
        # transient compression; rows that overflow grow the list anyway
        dmin = float(self.tables.diameter.min())
        rc = (float(self.tables.diameter.max()) + self.skin) / dmin
        return int(math.ceil(0.74 / (math.pi / 6.0) * (4.0 / 3.0) * math.pi * rc ** 3 * 1.4)) + 4

    def _new_list(self, capacity: int) -> NeighborList:
        return NeighborList(self.n, self.n_base, capacity, self.box_x, self.box_z, self.cut,
                            self._grid_range[0], self._grid_range[1], self.law.history,
                            self.law.history_signs,
                            self.base_radius, self.skin, self.record_contact_forces,
                            self.slot_major, self.newton, self.scatter,
                            serial=True if self.serial_loops else None,
                            parallel_build=self.teams > 1)

    def _pad(self, a):
        a = np.asarray(a)
        out = np.zeros((max(self.n, 1),) + a.shape[1:], np_real())
        out[: self.n] = a
        return out

    def set_tables(self, t: physics.PairTables):
        if t.n_species != self.n_species:
            raise ValueError("species count is fixed when the engine is built")
        if (t.mu > 0.0) != self.friction:
            raise ValueError("friction on/off is compiled in; build a new engine to change it")
        if law_spec(t) != self.law.spec:
            raise ValueError("the contact model is compiled in; build a new engine to change it")
        if law_switches(t) != law_switches(self.tables):
            raise ValueError(f"{law_switches(t)} differs from the compiled-in "
                             f"{law_switches(self.tables)}: build a new engine to change it")
        self.tables = t
        R = np_real()
        self.mass.from_numpy(t.mass.astype(R))
        self.radius.from_numpy((0.5 * t.diameter).astype(R))
        self.inv_mass.from_numpy((1.0 / t.mass).astype(R))
        inertia = 0.4 * t.mass * (0.5 * t.diameter) ** 2
        self.inv_inertia.from_numpy((1.0 / inertia).astype(R))
        self.law.load(t, self.base_radius)

    def set_dt(self, dt: float):
        self.dt_value = float(dt)
        self.dt[None] = self.dt_value

    def set_theta(self, theta_deg: float):
        th = math.radians(theta_deg)
        self.theta_deg = float(theta_deg)
        g = self.gravity_magnitude
        self.gravity[None] = [g * math.sin(th), -g * math.cos(th), 0.0]

    # --------------------------------------------------------------- kernels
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

    @ti.func
    def _contact(self, i, k, si, Ri, xi_pos, vi, wi, nbr: ti.template(), xi: ti.template(),
                 lower: ti.template(), partner: ti.template()):
        """Force and torque on i from its listed partner in slot k (zero if not touching),
        its dissipation rate and elastic energy. ``lower``: the partner has the lower index;
        the pair is then evaluated with the operands in the lower index's order, which makes
        the result the exact negative of the partner's own evaluation."""
        j = nbr[i, k]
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
                h = xi[i, k]
            h_new = self.law.no_history()
            fc, tc, tcj, h_new, dr, el = self.law.pair(
                d, ti.sqrt(r2), rsum, Ri, Rj, vi - vj, wi, wj, si, pj, h, self.dt[None],
                self.track_energy, lower, partner, False)
            if ti.static(self.history):
                xi[i, k] = h_new
        else:
            if ti.static(self.history):
                xi[i, k] = self.law.no_history()
        return fc, tc, tcj, dr, el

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
        ``record_pairs`` keeps each pair's force in cf. The partner's share (``share``):
        0 none (it evaluates the pair itself), 1 its torque into pt (it gathers later),
        2 added straight into its force and torque sums (serial loops only), 3 the same for a
        partner of team c's own (rows below ``hi``), else into team c's private sums for it."""
        force = self.mass[si] * g
        torque = ti.Vector([0.0, 0.0, 0.0])
        diss = 0.0
        elastic = 0.0
        for k in range(half[i]):
            fc, tc, tcj, dr, el = self._contact(i, k, si, Ri, xi_pos, vi, wi, nbr, xi, False,
                                                share > 0)
            force += fc
            torque += tc
            if ti.static(self.track_energy):
                diss += dr
                elastic += el
            if ti.static(record_pairs):
                cf[i, k] = fc
            if ti.static(share == 1):
                pt[i, k] = tcj
            if ti.static(share == 2):
                j = nbr[i, k]
                # base particles are not integrated; most listed pairs do not touch
                if j < self.n and fc.norm_sqr() + tcj.norm_sqr() > 0.0:
                    self.f[j] = self.f[j] - fc
                    self.tq[j] = self.tq[j] + tcj
            if ti.static(share == 3):
                j = nbr[i, k]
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

    @ti.func
    def _kick_one(self, i, dt):
        si = self.species[i]
        self.v[i] = self.v_half[i] + 0.5 * dt * self.f[i] * self.inv_mass[si]
        self.w[i] = self.w_half[i] + 0.5 * dt * self.tq[i] * self.inv_inertia[si]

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

    @ti.func
    def _zero_sums(self, i):
        self.f[i] = ti.Vector([0.0, 0.0, 0.0])
        self.tq[i] = ti.Vector([0.0, 0.0, 0.0])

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


    # ------------------------------------------------------------ thread teams
    #: spins of a barrier before the team gives up (several seconds: a partner thread that
    #: has not arrived by then never started, see ``_team_probe``)
    team_patience = 1 << 27
    #: launches of a batch whose teams did not all start (state unchanged) before giving up
    team_retries = 3
    #: stride of the team loop's range: Taichi runs a short range loop on one thread (seen:
    #: 128 iterations serial, 1000 parallel), so each team takes one iteration of a long range
    team_stride = 8192
    #: index of the team barrier's counter and abort flag in their fields (16 x 4 bytes: a
    #: cache line of padding on either side)
    SYNC = 16
    #: spins between looks at the abort flag
    team_poll = 64
    #: cost of a touching pair beyond a listed one, in listed pairs, for the teams' balance
    team_contact_weight = 4
    #: fewest rows per team when the engine picks the team count (see ``__init__``)
    rows_per_team = ROWS_PER_TEAM

    @ti.func
    def _team_wait(self, c, target):
        """Team c spins until every team has arrived at the barrier numbered target / T (its
        spins are counted: who waits for whom shows the imbalance); a barrier that waits past
        ``team_patience`` raises the abort flag, which releases every team."""
        S = ti.static(self.SYNC)
        ti.atomic_add(self.barrier[S], 1)
        spins = 0
        while ti.atomic_add(self.barrier[S], 0) < target:
            spins += 1
            # the abort flag is looked at now and then: every look is one more line moving
            # between the cores
            if spins % ti.static(self.team_poll) == 0 and ti.atomic_add(
                    self.team_abort[S], 0) != 0:
                break
            if spins > self.team_patience:
                self.team_abort[S] = target  # where: the host can retry the first two
                break
        self.team_spins[c * S] += spins
        return ti.atomic_add(self.team_abort[S], 0) == 0

    @ti.kernel
    def _team_probe(self) -> ti.i32:
        """Do T threads run the team loop at the same time? (Every team arrives at one
        barrier.)"""
        T = ti.static(self.teams)
        W = ti.static(self.team_stride)
        for t in range(T * W):
            if t % W == 0:
                self._team_wait(t // W, T)
        return self.team_abort[ti.static(self.SYNC)]

    @ti.kernel
    def _team_balance(self, nbr: ti.template(), half: ti.template(),
                      touching: ti.template()):
        """Row ranges of equal force-pass work: each row evaluates its higher pairs, those in
        contact several times over (weight half[i] + w touching[i] + 1, w =
        ``team_contact_weight``); then each team's highest row with a partner in a lower team;
        and equal row ranges for the sweeps over particles."""
        w = ti.static(self.team_contact_weight)
        T = ti.static(self.teams)
        ti.loop_config(serialize=True)
        for _ in range(1):
            total = 0
            for i in range(self.n):
                total += half[i] + w * touching[i] + 1
            self.team_lo[0] = 0
            c = 1
            acc = 0
            for i in range(self.n):
                acc += half[i] + w * touching[i] + 1
                while c < T and acc * T >= c * total:
                    self.team_lo[c] = i + 1
                    c += 1
            while c <= T:
                self.team_lo[c] = self.n
                c += 1
            for cc in range(T + 1):
                self.team_row_lo[cc] = (cc * self.n) // T
            for cc in range(T):
                self.team_recv_hi[cc] = self.team_lo[cc] - 1
            ci = 0
            for i in range(self.n):
                while i >= self.team_lo[ci + 1]:
                    ci += 1
                for k in range(half[i]):
                    j = nbr[i, k]
                    if j < self.n and j >= self.team_lo[ci + 1]:
                        cj = ci + 1
                        while j >= self.team_lo[cj + 1]:
                            cj += 1
                        self.team_recv_hi[cj] = ti.max(self.team_recv_hi[cj], j)

    @ti.func
    def _team_rows(self, c, lo, hi, nbr: ti.template(), half: ti.template(),
                   xi: ti.template(), cf: ti.template(), record_pairs: ti.template(),
                   record_wall: ti.template()):
        """Team c's force pass: its rows' own shares straight into their sums, each pair's
        partner share too when the partner is the team's own, else into the team's private
        sums for the partner."""
        dt = self.dt[None]
        g = self.gravity[None]
        for i in range(lo, hi):
            si, Ri, xi_pos, vi, wi = self._row(i)
            force, torque, diss, elastic = self._own_share(
                i, si, Ri, xi_pos, vi, wi, g, dt, nbr, half, xi, cf, cf, record_pairs, 3,
                record_wall, c, hi)
            self.f[i] = self.f[i] + force
            self.tq[i] = self.tq[i] + torque
            if ti.static(self.track_energy):
                self.e_dissipated[i] += dt * diss
                self.e_elastic[i] = elastic

    @ti.func
    def _team_sums(self, rlo, rhi):
        """Rows rlo..rhi get the lower teams' sums for them, in team order (a row of
        force-pass team c has shares only in teams below c, and only up to the highest row a
        lower team reaches); those sums start again from zero."""
        T = ti.static(self.teams)
        for c in ti.static(range(1, T)):
            for i in range(ti.max(rlo, self.team_lo[c]),
                           ti.min(rhi, self.team_recv_hi[c] + 1)):
                force = self.f[i]
                torque = self.tq[i]
                for cc in ti.static(range(c)):
                    force += self.team_f[cc, i]
                    torque += self.team_tq[cc, i]
                    self.team_f[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                    self.team_tq[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                self.f[i] = force
                self.tq[i] = torque

    @ti.kernel
    def _team_steps(self, m: ti.i32, nbr: ti.template(), half: ti.template(),
                    xi: ti.template(), cf: ti.template(), record: ti.template(),
                    record_wall: ti.template(), drift_first: ti.template()):
        """``_scatter_steps`` with T threads: m steps in one launch, each team on its own rows.
        A step is the first half-kick and drift (own rows), a barrier, the force pass, a
        barrier, then the sums and the second half-kick, in one sweep with the next step's
        first half-kick and drift (own rows again, so that drift needs no barrier before it;
        as on one thread, one pass over the particles between force passes, ~10 % faster than
        two). Every team reads the list's stale flag after the same barrier, so all hold from
        the same step. The sums and kicks read the forces from memory, never from a register
        holding a sum: that had let the compiler fold operations differently at batch ends,
        which changed last bits with the batch length (tests check batch splits and resume
        bit for bit). ``drift_first`` False: the first step's drift is done (the force pass
        after a rebuild)."""
        T = ti.static(self.teams)
        W = ti.static(self.team_stride)
        dt = self.dt[None]
        for t in range(T * W):
            if t % W == 0:
                c = t // W
                lo = self.team_lo[c]
                hi = self.team_lo[c + 1]
                rlo = self.team_row_lo[c]
                rhi = self.team_row_lo[c + 1]
                arrived = 1
                go = self._team_wait(c, arrived * T) and self.halted[None] == 0
                if go:
                    for i in range(rlo, rhi):
                        for cc in ti.static(range(T)):
                            self.team_f[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                            self.team_tq[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                # a second meeting before the state changes: if a team gave up waiting at the
                # first (a worker that woke too late), every team stops here with the state as
                # it was, and the host launches again
                arrived += 1
                met = self._team_wait(c, arrived * T)
                go = go and met
                for s in range(m):
                    if go:
                        # the first step's drift; the later ones follow their step's kick
                        drift = s == 0
                        if ti.static(not drift_first):
                            drift = False
                        if drift:
                            for i in range(rlo, rhi):
                                self._kick_drift_one(i, s, dt)
                                self._zero_sums(i)
                        arrived += 1
                        go = self._team_wait(c, arrived * T)
                    if go:
                        if self.stale_step[None] >= 0:
                            go = False
                            if c == 0:
                                self.halted[None] = 1
                    if go:
                        if ti.static(record):
                            if s == m - 1:
                                self._team_rows(c, lo, hi, nbr, half, xi, cf, True,
                                                record_wall)
                            else:
                                self._team_rows(c, lo, hi, nbr, half, xi, cf, False, False)
                        else:
                            self._team_rows(c, lo, hi, nbr, half, xi, cf, False, False)
                        arrived += 1
                        go = self._team_wait(c, arrived * T)
                    if go:
                        self._team_sums(rlo, rhi)
                        # the second half-kick and, in the same sweep, the next step's first
                        # half-kick and drift (one pass over the particles, as on one thread)
                        if s + 1 < m:
                            for i in range(rlo, rhi):
                                self._kick_one(i, dt)
                                self._kick_drift_one(i, s + 1, dt)
                                self._zero_sums(i)
                        else:
                            for i in range(rlo, rhi):
                                self._kick_one(i, dt)

    def team_waits(self) -> list:
        """Spins each thread team has waited at barriers since the engine was built (the
        team that waits least is the slowest; the first launch's rendezvous included)."""
        if self.teams < 2:
            return []
        return [int(v) for v in self.team_spins.to_numpy()[::self.SYNC]]

    def _launch_team(self, m: int, record: bool, drift_first: bool):
        nl = self.nl
        record = bool(record and nl.contact_force is not None)
        for attempt in range(self.team_retries + 1):
            self.barrier[self.SYNC] = 0
            self._team_steps(m, nl.nbr, nl.half, nl.xi if self.history else nl.nbr,
                             nl.contact_force if record else nl.nbr, record,
                             bool(record and self.wall_force is not None), drift_first)
            where = int(self.team_abort[self.SYNC])
            if where == 0:
                return
            self.team_abort[self.SYNC] = 0
            if where > 2 * self.teams:
                break
            import warnings
            warnings.warn(f"thread teams did not all start a batch within their patience "
                          f"(attempt {attempt + 1}); the state is unchanged, launching again",
                          RuntimeWarning)
        raise RuntimeError(
            "a thread team waited past its patience at a barrier (the CPU threads were not all "
            "running; is the machine oversubscribed?): the state of this batch is lost; resume "
            "from the last checkpoint, e.g. with engine.threads = 1")

    def _launch_forces(self, record: bool, kick: bool = True):
        nl = self.nl
        placeholder = nl.nbr
        xi = nl.xi if self.history else placeholder
        if self.teams > 1 and kick:
            self._launch_team(1, record, False)
            return
        if self.scatter:
            record = bool(record and nl.contact_force is not None)
            self._scatter_forces(nl.nbr, nl.half, xi,
                                 nl.contact_force if record else placeholder, record,
                                 bool(record and self.wall_force is not None), kick)
            return
        if self.newton:
            # the pair buffer is the recorded contact force; only the wall's is optional
            self._pairs(nl.nbr, nl.half, xi, nl.contact_force, nl.pair_torque,
                        bool(record and self.wall_force is not None))
            self._gather(nl.nbr, nl.half, nl.count, nl.mirror, nl.contact_force,
                         nl.pair_torque, kick)
            return
        record = bool(record and nl.contact_force is not None)
        self._forces(nl.nbr, nl.half, nl.count, xi,
                     nl.contact_force if record else placeholder, kick, record)

    def enable_contact_force_record(self):
        """Keep each contact's force from now on (for the stress). The list is moved to one
        with a force slot per entry, rows and spring history unchanged; the first record is
        made by the next ``step``."""
        if self.record_contact_forces:
            return
        rows = self.nl.export()
        old_rows = self.nl.export_old()
        self.record_contact_forces = True
        if self.flat_base:
            fb = FieldTree()
            self.wall_force = vector_field(3, real())
            fb.dense(ti.i, max(self.n, 1)).place(self.wall_force)
            self._wall_tree = fb.finalize()
        cap = self.nl.capacity
        self.nl.destroy()
        self.nl = self._new_list(cap)
        self.nl.load(old_rows, into_old=True)
        self.nl.load(rows)
        self._balance_teams()
        self.forces_recorded_at = None

    def compute_forces(self):
        """Forces and torques of the current state (no time step)."""
        self._copy_half_velocities()
        self._launch_forces(record=True, kick=False)
        if self.record_contact_forces:
            self.forces_recorded_at = self.step_count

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

    # ------------------------------------------------------------- stepping
    #: most steps launched between two looks at the device's stale-list flag (one host read
    #: per batch). A batch is cut to the steps the list is expected to last, judged by the
    #: last list's lifetime: a rebuild inside a batch idles the rest of it (two empty launches
    #: per step), which at the fast preset (a rebuild every ~8 steps) cost a third of the run
    #: time with fixed batches of 32. Batching never changes the trajectory: the rebuild
    #: happens at the step a per-step check would make it.
    check_every = 32
    #: the same for thread teams, whose every launch waits for the pool's workers to wake
    #: (steps 256 at a time measured ~25 % faster than 32 on 10 000 particles, two threads)
    team_check_every = 256

    def _advance(self, m: int):
        self.step_count += m
        self._since_sort += m

    def rebuild(self, first: bool = False):
        # a re-sort loads the current list, renumbered, as the previous one itself
        # (and at the first build: scenes are set up layer by layer or lattice-wise)
        resort = (self.sort_interval > 0 and (first or self._since_sort >= self.sort_interval)
                  and self._reorder())
        ok = self.nl.build(self.x, self.xb, self.species, self.radius,
                           save_old=not (first or resort))
        while not ok:
            need = int(self.nl.max_count[None])
            old = self.nl.export_old()
            self.nl.destroy()
            self.nl = self._new_list(int(math.ceil(need * 1.25)) + 2)
            self.nl.load(old, into_old=True)
            self.list_grows += 1
            ok = self.nl.build(self.x, self.xb, self.species, self.radius, save_old=False)
        self._set_reference()
        self._balance_teams()
        self.forces_recorded_at = None
        self.rebuilds += 1

    def _per_particle_fields(self) -> list:
        out = [self.x, self.v, self.w, self.f, self.tq, self.x_ref, self.v_half, self.w_half,
               self.species]
        if self.track_energy:
            out += [self.e_gravity, self.e_dissipated, self.e_elastic]
        # not the recorded contact forces (per pair and the flat base's): a rebuild voids them
        return out + ([self.wall_xi] if self.wall_xi is not None else [])

    def sort_keys(self, positions) -> np.ndarray:
        """The cell of the neighbour grid holding each position (the grid's own order: y,
        then z, then x), as the list's binning computes it."""
        nl = self.nl
        p = np.asarray(positions, float)
        cx = np.clip(np.floor(p[:, 0] / nl.csx), 0, nl.nx - 1).astype(np.int64)
        cy = np.clip(np.floor((p[:, 1] - nl.y_lo) / nl.csy), 0, nl.ny - 1).astype(np.int64)
        cz = np.clip(np.floor(p[:, 2] / nl.csz), 0, nl.nz - 1).astype(np.int64)
        return (cy * nl.nz + cz) * nl.nx + cx

    def _reorder(self) -> bool:
        """Renumber the slots in the order of the neighbour grid's cells (ties by particle).

        A flow mixes the particles: after a few hundred time units neighbours in space sit far
        apart in memory, and with thread teams (contiguous ranges of rows) most pairs cross
        teams. LAMMPS sorts its atoms by bin every 1000 steps by default; ``sort_interval``
        does the same here, at the first rebuild after that many steps (docs/physics.md has
        the measurements). The keys are sorted on the host (positions down, the permutation
        up); the particles' state and the list move on the device. The trajectory is the
        unsorted one up to the order of the sums (round-off) and does not depend on how the
        steps are batched or on a resume. True if the slots moved (the current list, renumbered,
        is then the rebuild's previous one)."""
        n = self.n
        self._since_sort = 0
        x = self.x.to_numpy()[:n]
        perm = np.lexsort((self.order, self.sort_keys(x)))  # new slot -> old slot
        if np.array_equal(perm, np.arange(n)):
            return False
        new_of_old = _inverse(perm)
        self._sort_buffers()
        pad = np.zeros(max(n, 1), np.int32)
        pad[:n] = perm
        self._perm.from_numpy(pad)
        pad[:n] = new_of_old
        self._new_of_old.from_numpy(pad)
        nl = self.nl
        if self.newton and self.history:
            nl.sync_lower_history()  # both copies of each spring: which index is lower changes
        nl._load_renumbered(self._perm, self._new_of_old)
        self._permute_particles()
        self.order = self.order[perm]
        self.sorts += 1
        for hook in self._reorder_hooks:
            hook(perm)
        return True

    def _sort_buffers(self):
        """Scratch for the re-sort (allocated at the first one)."""
        if self._sort_tree is None:
            fb = FieldTree()
            R = real()
            self._perm, self._new_of_old, self._tmp_i = (field(ti.i32) for _ in range(3))
            self._tmp_s = field(R)
            fields = self._per_particle_fields()
            # one scratch per vector length: 3, and the law's history length (the wall's)
            tmp_v = {f.n: None for f in fields if hasattr(f, "m")}
            for length in tmp_v:
                tmp_v[length] = vector_field(length, R)
            fb.dense(ti.i, max(self.n, 1)).place(self._perm, self._new_of_old, self._tmp_i,
                                                 self._tmp_s, *tmp_v.values())
            self._sort_tree = fb.finalize()
            self._sort_fields = (tuple((f, tmp_v[f.n]) for f in fields if hasattr(f, "m")),
                                 tuple(f for f in fields if not hasattr(f, "m")
                                       and f.dtype == ti.i32),
                                 tuple(f for f in fields if not hasattr(f, "m")
                                       and f.dtype != ti.i32))

    @ti.kernel
    def _permute_particles(self):
        vec, ints, reals = ti.static(self._sort_fields)
        for f, tmp in ti.static(vec):
            self._take_by_perm(f, tmp)
        for f in ti.static(ints):
            self._take_by_perm(f, self._tmp_i)
        for f in ti.static(reals):
            self._take_by_perm(f, self._tmp_s)

    @ti.func
    def _take_by_perm(self, f: ti.template(), tmp: ti.template()):
        """f[i] <- f[perm[i]], through a scratch copy (every slot is read before any is
        written)."""
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            tmp[i] = f[self._perm[i]]
        ti.loop_config(serialize=self.serial_loops)
        for i in range(self.n):
            f[i] = tmp[i]

    def _renumber_rows(self, nbr, count, new_index):
        """Rows with each flowing partner j renumbered to ``new_index[j]`` (base items,
        ``>= n``, and the slots past each row's end are left as they are)."""
        live = (np.arange(nbr.shape[1])[None, :] < count[:, None]) & (nbr < self.n)
        out = nbr.copy()
        out[live] = new_index[nbr[live]]
        return out.astype(np.int32)

    def _to_particles(self, a):
        """A per-slot host array in the particles' own order."""
        out = np.empty_like(a)
        out[self.order] = a
        return out

    def _balance_teams(self):
        if self.teams > 1:
            self._team_balance(self.nl.nbr, self.nl.half, self.nl.touching)

    def _batch(self, remaining: int) -> int:
        life = self._list_life
        left = life - self._list_age
        # past the last list's lifetime: look again in quarter-lifetime strides
        m = left if left >= 1 else max(1, life // 4)
        return max(1, min(m, self.check_every, remaining))

    def step(self, n: int = 1):
        """Advance n time steps (with ``record_contact_forces``, the last one keeps each
        contact's force for the stress)."""
        n = int(n)
        if self.teams > 1:
            return self._step_teams(n)
        done = 0
        age = self._list_age
        while done < n:
            m = self._batch(n - done)
            self.launched_steps += m
            if self.scatter:
                nl = self.nl
                record = bool(self.record_contact_forces and done + m == n
                              and nl.contact_force is not None)
                self._scatter_steps(m, nl.nbr, nl.half, nl.xi if self.history else nl.nbr,
                                    nl.contact_force if record else nl.nbr, record,
                                    bool(record and self.wall_force is not None))
            else:
                for k in range(m):
                    self._kick_drift(k)
                    self._launch_forces(self.record_contact_forces and done + k == n - 1)
            k = int(self.stale_step[None])
            if k < 0:
                done += m
                age = self._took(m, age)
                continue
            # step k drifted with a list that is stale for its new positions, and everything
            # after it held: rebuild at those positions and finish step k
            self._rebuild_at(k, age)
            self._launch_forces(self.record_contact_forces and done + k == n - 1)
            self._advance(1)
            done += k + 1
            age = 1
            self._list_age = age
        if n > 0 and self.record_contact_forces:
            self.forces_recorded_at = self.step_count

    def _took(self, m: int, age: int) -> int:
        """m steps done with the current list, which is now age + m steps old."""
        self._advance(m)
        self._list_age = age + m
        return age + m

    def _rebuild_at(self, k: int, age: int):
        """The k steps before the stale one are done: note the old list's lifetime and rebuild
        at the stale step's drifted positions."""
        self._list_life = age + k + 1
        self._advance(k)
        self.rebuild()

    def _step_teams(self, n: int):
        """``step`` with thread teams. Each launch costs the pool's wake-up (milliseconds), so
        the step that a stale list interrupted is finished by the next batch's first step
        (its drift is done) instead of a launch of its own, and batches are longer."""
        done = 0
        age = self._list_age
        pending = False  # the current step has drifted; its force pass is due
        while done < n:
            # a stale list ends the launch early at no cost (the rest of the batch is
            # skipped), so batches need not follow the list's lifetime
            m = min(self.team_check_every, n - done)
            self.launched_steps += m
            self._launch_team(m, self.record_contact_forces and done + m == n, not pending)
            k = int(self.stale_step[None])
            if k < 0:
                done += m
                age = self._took(m, age)
                pending = False
                continue
            # steps before k are done; step k drifted with a list that is stale for its new
            # positions: rebuild there, and let the next launch finish step k
            self._rebuild_at(k, age)
            done += k
            age = 0
            self._list_age = 0
            pending = True
        if n > 0 and self.record_contact_forces:
            self.forces_recorded_at = self.step_count

    # -------------------------------------------------------------- host I/O
    def get_state(self, history: bool = False) -> dict:
        """Host arrays in the particles' own order; with ``history``, everything ``restore``
        needs to continue bit for bit (the slot order and the neighbour rows included, rows
        indexed and listed by particle)."""
        n = self.n
        P = self._to_particles
        out = {
            "positions": P(self.x.to_numpy()[:n].astype(np.float64)),
            "velocities": P(self.v.to_numpy()[:n].astype(np.float64)),
            "omegas": P(self.w.to_numpy()[:n].astype(np.float64)),
            "species": P(self.species.to_numpy()[:n]),
        }
        if history:
            if self.newton and self.history:
                self.nl.sync_lower_history()
            out["forces"] = P(self.f.to_numpy()[:n])
            out["torques"] = P(self.tq.to_numpy()[:n])
            out["x_ref"] = P(self.x_ref.to_numpy()[:n])
            rows = {k: (a[:n] if a.ndim else a) for k, a in self.nl.export().items()}
            # partners by particle: slot s is particle order[s]
            rows["nbr"] = self._renumber_rows(rows["nbr"], rows["count"], self.order)
            for k, a in rows.items():
                out["nbr_" + k] = P(a) if a.ndim else a
            if self.wall_xi is not None:
                out["wall_xi"] = P(self.wall_xi.to_numpy()[:n])
            out["slot_order"] = self.order.copy()
            out["steps_since_sort"] = np.array(self._since_sort)
        return out

    def _to_slots(self, a):
        """A host array in the particles' own order, in slot order."""
        return np.asarray(a)[self.order]

    def set_state(self, positions=None, velocities=None, omegas=None, recompute=True):
        """Overwrite state (host arrays, in the particles' order); by default rebuild the list
        and recompute forces."""
        if positions is not None:
            self.x.from_numpy(self._pad(self._to_slots(np.asarray(positions, float))))
            self._wrap()
        if velocities is not None:
            self.v.from_numpy(self._pad(self._to_slots(np.asarray(velocities, float))))
        if omegas is not None:
            self.w.from_numpy(self._pad(self._to_slots(np.asarray(omegas, float))))
        if recompute:
            self.rebuild()
            self.compute_forces()

    def restore(self, state: dict):
        """Restore an exact state saved with ``get_state(history=True)`` (bit-exact resume).
        States saved before the engine re-sorted its slots are in slot order = particle order."""
        R = np_real()
        n = self.n
        self.order = np.asarray(state.get("slot_order", np.arange(n)), np.int64).copy()
        if not np.array_equal(np.sort(self.order), np.arange(n)):
            raise ValueError("state's slot_order is not a permutation of the particles")
        self._since_sort = int(state.get("steps_since_sort", 0))
        S = self._to_slots
        self.x.from_numpy(self._pad(S(state["positions"])).astype(R))
        self.v.from_numpy(self._pad(S(state["velocities"])).astype(R))
        self.w.from_numpy(self._pad(S(state["omegas"])).astype(R))
        self.f.from_numpy(self._pad(S(state["forces"])).astype(R))
        self.tq.from_numpy(self._pad(S(state["torques"])).astype(R))
        self.x_ref.from_numpy(self._pad(S(state["x_ref"])).astype(R))
        if "species" in state and not np.array_equal(S(state["species"]),
                                                     self.species.to_numpy()[:n]):
            # the engine was built from the particles in their own order: put them in slots
            sp = np.zeros(max(n, 1), np.int32)
            sp[:n] = S(state["species"])
            self.species.from_numpy(sp)
        # saved between steps, when the list is valid for the saved positions by construction
        self.stale_step[None] = -1
        self.halted[None] = 0
        self.forces_recorded_at = None
        rows = {k[4:]: state[k] for k in state if k.startswith("nbr_")}
        rows = {k: (S(a) if np.ndim(a) else a) for k, a in rows.items()}
        # partners back from particles to slots
        rows["nbr"] = self._renumber_rows(rows["nbr"], rows["count"], _inverse(self.order))
        need = int(rows["count"].max(initial=0))
        if need > self.nl.capacity or rows["nbr"].shape[1] != self.nl.capacity:
            self.nl.destroy()
            self.nl = self._new_list(max(need, rows["nbr"].shape[1]))
        self.nl.load(rows)
        self._balance_teams()
        # the cell grid is only needed at the next rebuild, which re-bins anyway
        if self.wall_xi is not None and "wall_xi" in state:
            self.wall_xi.from_numpy(self._pad(S(state["wall_xi"])).astype(R))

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

    def destroy(self):
        self.nl.destroy()
        self._tree.destroy()
        if self._sort_tree is not None:
            self._sort_tree.destroy()
        if hasattr(self, "_wall_tree"):
            self._wall_tree.destroy()
