"""The DEM engine: particle state (structure of arrays), forces and time stepping.

Flowing particles are integrated with velocity Verlet (translation and rotation, as LAMMPS
``fix nve/sphere``); base particles are fixed, stored separately, never integrated. The kernels
are specialised at compile time to the scene: friction on/off (a frictionless scene has no spring
history at all), bumpy or flat base, precision.

On GPUs a time step is two kernel launches (half-kick and drift, then the forces and the second
half-kick; each row evaluates all its pairs). On the CPU each pair is evaluated once and a batch
of steps is one launch, run by one thread or by thread teams (see ``Engine._choose_strategy``).
Nowhere is there a read back to the host per step: the list's validity (every particle within
skin/2 of where the list was built) is checked on the device at every step, and a stale list
makes the force pass hold until the host, which looks once per batch of steps, rebuilds it. The
rebuild therefore happens at exactly the step where a per-step check would have made it.

The kernels live in ``taichi_chute/steploop/``, one concern a module (its ``__init__`` lists
them); this module holds the set-up, the choice of strategy and the step loop's host side.
"""

import math

import numpy as np

from . import physics
from ._ti import FieldTree, field, np_real, real, serial_cpu, settings, ti, vector_field
from .contact import build_law, friction_on, law_spec, law_switches
from .neighbors import NeighborList
from .steploop.diagnostics import Diagnostics
from .steploop.integrator import Integrator
from .steploop.list_forces import ListForces
from .steploop.resort import Resort
from .steploop.rowsums import RowSums
from .steploop.scatter import ScatterSteps
from .steploop.sizes import default_neighbor_capacity
from .steploop.state_io import StateIO
from .steploop.teams import TeamSteps


@ti.data_oriented
class Engine(TeamSteps, ScatterSteps, ListForces, RowSums, Integrator, Resort, StateIO,
             Diagnostics):
    """Low-level engine. Most users build it through :class:`taichi_chute.Simulation`."""

    def __init__(self, positions, species, tables: physics.PairTables, box_x: float,
                 box_z: float, dt: float, base_positions=None, flat_base: bool = False,
                 theta_deg: float = 0.0, gravity: float = 1.0, skin: float = 0.3,
                 capacity: int = 0, y_hi=None, base_diameter: float = 1.0,
                 track_energy: bool = False, record_contact_forces: bool = False,
                 slot_major: bool | None = None, newton: bool | None = None,
                 scatter: bool | None = None, teams: int | None = None,
                 sort_interval: int = 1000):
        positions, species, base_positions = self._take_scene(positions, species,
                                                              base_positions, tables)
        self._take_options(tables, box_x, box_z, dt, track_energy, flat_base, skin,
                           record_contact_forces)
        self._choose_strategy(slot_major, newton, scatter, teams)
        dmax = self._take_geometry(tables, base_diameter, gravity)
        self._allocate_fields(tables)
        self._load_scene(positions, species, base_positions, tables, dt, theta_deg)
        self._grid_range = self._occupied_range(positions, base_positions, y_hi, dmax)
        if capacity <= 0:
            capacity = self.default_capacity()
        self.nl = self._new_list(capacity)
        self._start_books(sort_interval)
        self._probe_teams()
        self.rebuild(first=True)
        self.compute_forces()

    # ---------------------------------------------------------------- set-up
    def _take_scene(self, positions, species, base_positions, tables):
        """The scene's arrays, checked, as float / int32 arrays."""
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
        return positions, species, base_positions

    def _take_options(self, tables, box_x, box_z, dt, track_energy, flat_base, skin,
                      record_contact_forces):
        self.tables = tables
        self.box_x, self.box_z = float(box_x), float(box_z)
        self.dt_value = float(dt)
        self.friction = friction_on(tables)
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

    def _choose_strategy(self, slot_major, newton, scatter, teams):
        """The force-pass strategy (full list, pair buffer, scatter, thread teams) and the
        loops' serialisation; None picks by backend."""
        # neighbour slots: rows contiguous on the CPU, slot k contiguous across particles on
        # GPUs (coalesced loads); None picks by backend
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
        self._choose_teams(teams, cpu, pool)
        # with scatter on the CPU, the per-rebuild and set-up loops run serial too (a parallel
        # launch waits for the thread pool's workers to wake)
        self.serial_loops = self.serial or (cpu and self.scatter)

    def _take_geometry(self, tables, base_diameter, gravity) -> float:
        """The base's radius, gravity and the neighbour cut-off; the largest diameter."""
        self.base_radius = 0.5 * float(base_diameter)
        self.gravity_magnitude = float(gravity)
        dmax = float(max(tables.diameter.max(), base_diameter))
        self.cut = dmax + self.skin
        if min(self.box_x, self.box_z) < 2.0 * self.cut:
            raise ValueError(
                f"scene.box_x and scene.box_z must be >= {2*self.cut:.3g} d (twice the "
                "neighbour cut-off) for the minimum-image convention")
        return dmax

    def _allocate_fields(self, tables):
        """Every field of the engine in one tree (the neighbour list has its own)."""
        R = real()
        n1 = max(self.n, 1)
        fb = FieldTree()
        self._place_particle_fields(fb, R, n1)
        self._place_law_fields(fb, R, n1, tables)
        self._place_step_fields(fb, R)
        self._place_team_fields(fb, R, n1)
        self._tree = fb.finalize()

    def _place_particle_fields(self, fb, R, n1):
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

    def _place_law_fields(self, fb, R, n1, tables):
        """The species tables, the contact law's and the flat wall's fields."""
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

    def _place_step_fields(self, fb, R):
        """The step's scalars: gravity, dt, the stale-list flags and the health guard's."""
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

    def _load_scene(self, positions, species, base_positions, tables, dt, theta_deg):
        """The tables, the step and the scene's state into the fields, positions wrapped."""
        n1 = max(self.n, 1)
        self.set_tables(tables)
        self.set_dt(dt)
        self.set_theta(theta_deg)
        self.x.from_numpy(self._pad(positions))
        self.species.from_numpy(np.pad(species, (0, n1 - self.n)).astype(np.int32))
        zeros = np.zeros((n1, 3), np_real())
        for fld in (self.v, self.w, self.f, self.tq):
            fld.from_numpy(zeros)
        if self.wall_xi is not None:
            # the law's history length (6 with a rolling spring), not the 3 of a vector
            self.wall_xi.from_numpy(np.zeros((n1, self.history), np_real()))
        if self.n_base:
            self.xb.from_numpy(base_positions.astype(np_real()))
        self._wrap()

    def _occupied_range(self, positions, base_positions, y_hi, dmax):
        """The heights the neighbour grid covers (see ``neighbors``)."""
        if y_hi is None:
            y_hi = float(positions[:, 1].max()) + dmax
        y_lo = (float(base_positions[:, 1].min()) if self.n_base else 0.0) - dmax
        return (y_lo, max(float(y_hi), y_lo + self.cut))

    def _start_books(self, sort_interval):
        """The step, re-sort and rebuild counters and the slot order."""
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

    def default_capacity(self) -> int:
        """Neighbour-list row length for these tables and skin (``steploop.sizes``)."""
        return default_neighbor_capacity(float(self.tables.diameter.min()),
                                         float(self.tables.diameter.max()), self.skin)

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
        if friction_on(t) != self.friction:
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

    # ------------------------------------------------------------ force pass
    def _launch_forces(self, record: bool, kick: bool = True):
        nl = self.nl
        placeholder = nl.nbr
        xi = nl.xi if self.history else placeholder
        if self.teams > 1 and kick:
            self._launch_team(1, record, False)
            return
        if self.scatter:
            record = bool(record and nl.contact_force is not None)
            self._scatter_forces(*self._packed_rows(),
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

    def _packed_rows(self) -> tuple:
        """The scatter passes' rows: the packed higher partners, their starts and springs."""
        nl = self.nl
        return nl.up_nbr, nl.up_start, nl.up_xi if self.history else nl.up_nbr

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

    # ------------------------------------------------------------- stepping
    #: most steps launched between two looks at the device's stale-list flag (one host read
    #: per batch). A batch is cut to the steps the list is expected to last, judged by the
    #: last list's lifetime: a rebuild inside a batch idles the rest of it (two empty launches
    #: per step), which at the fast preset (a rebuild every ~8 steps) cost a third of the run
    #: time with fixed batches of 32. Batching never changes the trajectory: the rebuild
    #: happens at the step a per-step check would make it.
    check_every = 32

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
                self._scatter_steps(m, *self._packed_rows(),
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

    def destroy(self):
        self.nl.destroy()
        self._tree.destroy()
        if self._sort_tree is not None:
            self._sort_tree.destroy()
        if hasattr(self, "_wall_tree"):
            self._wall_tree.destroy()
