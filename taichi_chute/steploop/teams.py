"""Thread teams: with T > 1 CPU threads, one launch runs a batch of steps on T threads that
meet at spinning barriers inside the kernel (the one-thread scatter of ``scatter.py``, split by
rows, over the same packed rows). The team count is chosen and the teams' fields are placed
here too, for ``Engine.__init__``."""

import warnings

from .._ti import field, ti, vector_field
from .sizes import ROWS_PER_TEAM, default_teams


class TeamSteps:
    """Mixin of :class:`taichi_chute.engine.Engine`: the thread teams' step loop."""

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
    #: fewest rows per team when the engine picks the team count (see ``_choose_teams``)
    rows_per_team = ROWS_PER_TEAM
    #: the same for thread teams, whose every launch waits for the pool's workers to wake
    #: (steps 256 at a time measured ~25 % faster than 32 on 10 000 particles, two threads)
    team_check_every = 256

    # ---------------------------------------------------------------- set-up
    def _choose_teams(self, teams, cpu: bool, pool: int):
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
            teams = default_teams(pool, self.n, self.rows_per_team) if (cpu and self.scatter) else 1
        self.teams = max(1, int(teams))
        if self.teams > 1:
            if not cpu:
                raise ValueError("Engine(teams > 1) is for the CPU backend")
            if self.teams > pool:
                raise ValueError(f"Engine(teams={self.teams}) needs as many CPU threads; "
                                 f"Taichi runs {pool}")
            if not self.scatter:
                raise ValueError("Engine(teams > 1) evaluates each pair once: it needs scatter")

    def _place_team_fields(self, fb, R, n1):
        if self.teams > 1:
            T = self.teams
            # each team's private sums for the rows of higher teams (its rows' shares for partners
            # there; a team's own rows are summed straight into f and tq)
            self.team_f = vector_field(3, R)
            self.team_tq = vector_field(3, R)
            fb.dense(ti.ij, (T, n1)).place(self.team_f, self.team_tq)
            self.team_lo = field(ti.i32)  # team c owns rows team_lo[c] .. team_lo[c + 1]
            fb.dense(ti.i, T + 1).place(self.team_lo)
            # the rows that a lower team's row has as a partner, ascending (only they have
            # shares in lower teams' sums), and where each sweep range's start in that list.
            # A list, not a range up to the highest such row: an order blocked in x and z
            # (``sort_block``) puts rows at both ends of a team next to a lower team's (the
            # periodic wrap), and a range would then cover every row of the team
            self.team_recv = field(ti.i32)
            fb.dense(ti.i, n1).place(self.team_recv)
            self.team_recv_lo = field(ti.i32)
            fb.dense(ti.i, T + 1).place(self.team_recv_lo)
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

    def _probe_teams(self):
        """Fall back to one thread where the CPU threads do not all run the team loop."""
        if self.teams > 1 and self._team_probe():
            warnings.warn(f"Engine(teams={self.teams}): the CPU threads did not all start the "
                          "team loop; stepping on one thread instead", RuntimeWarning)
            self.teams = 1

    # --------------------------------------------------------------- kernels
    @ti.func
    def _team_wait(self, target):
        """A team spins until every team has arrived at the barrier numbered target / T; a
        barrier that waits past ``team_patience`` raises the abort flag, which releases every
        team."""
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
        return ti.atomic_add(self.team_abort[S], 0) == 0

    @ti.kernel
    def _team_probe(self) -> ti.i32:
        """Do T threads run the team loop at the same time? (Every team arrives at one
        barrier.)"""
        T = ti.static(self.teams)
        W = ti.static(self.team_stride)
        for t in range(T * W):
            if t % W == 0:
                self._team_wait(T)
        return self.team_abort[ti.static(self.SYNC)]

    @ti.kernel
    def _team_balance(self, nbr: ti.template(), half: ti.template(),
                      touching: ti.template()):
        """Row ranges of equal force-pass work: each row evaluates its higher pairs, those in
        contact several times over (weight half[i] + w touching[i] + 1, w =
        ``team_contact_weight``); equal row ranges for the sweeps over particles; then the
        rows with a partner in a lower team, ascending, split by sweep range."""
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
            # marks first (team_recv[j] = 1), then compacted in place: the write index never
            # passes the read index
            for i in range(self.n):
                self.team_recv[i] = 0
            ci = 0
            for i in range(self.n):
                while i >= self.team_lo[ci + 1]:
                    ci += 1
                for k in range(half[i]):
                    j = nbr[i, k]
                    if j < self.n and j >= self.team_lo[ci + 1]:
                        self.team_recv[j] = 1
            m = 0
            t = 0
            for i in range(self.n):
                while t <= T and i >= self.team_row_lo[t]:
                    self.team_recv_lo[t] = m
                    t += 1
                if self.team_recv[i] != 0:
                    self.team_recv[m] = i
                    m += 1
            while t <= T:
                self.team_recv_lo[t] = m
                t += 1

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
    def _team_sums(self, t):
        """The rows of sweep range t with shares in lower teams' sums get them, in team order
        (a row of force-pass team c has shares only in teams below c; the higher teams' sums
        for it stay zero, and adding a zero leaves a sum as it is: sums start from +0 and so
        are never -0); those sums start again from zero."""
        T = ti.static(self.teams)
        for a in range(self.team_recv_lo[t], self.team_recv_lo[t + 1]):
            i = self.team_recv[a]
            force = self.f[i]
            torque = self.tq[i]
            for cc in ti.static(range(T - 1)):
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
                go = self._team_wait(arrived * T) and self.halted[None] == 0
                if go:
                    for i in range(rlo, rhi):
                        for cc in ti.static(range(T)):
                            self.team_f[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                            self.team_tq[cc, i] = ti.Vector([0.0, 0.0, 0.0])
                # a second meeting before the state changes: if a team gave up waiting at the
                # first (a worker that woke too late), every team stops here with the state as
                # it was, and the host launches again
                arrived += 1
                met = self._team_wait(arrived * T)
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
                        go = self._team_wait(arrived * T)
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
                        go = self._team_wait(arrived * T)
                    if go:
                        self._team_sums(c)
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

    def _launch_team(self, m: int, record: bool, drift_first: bool):
        nl = self.nl
        record = bool(record and nl.contact_force is not None)
        for attempt in range(self.team_retries + 1):
            self.barrier[self.SYNC] = 0
            self._team_steps(m, *self._packed_rows(),
                             nl.contact_force if record else nl.nbr, record,
                             bool(record and self.wall_force is not None), drift_first)
            where = int(self.team_abort[self.SYNC])
            if where == 0:
                return
            self.team_abort[self.SYNC] = 0
            if where > 2 * self.teams:
                break
            warnings.warn(f"thread teams did not all start a batch within their patience "
                          f"(attempt {attempt + 1}); the state is unchanged, launching again",
                          RuntimeWarning)
        raise RuntimeError(
            "a thread team waited past its patience at a barrier (the CPU threads were not all "
            "running; is the machine oversubscribed?): the state of this batch is lost; resume "
            "from the last checkpoint, e.g. with engine.threads = 1")

    def _balance_teams(self):
        if self.teams > 1:
            self._team_balance(self.nl.nbr, self.nl.half, self.nl.touching)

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
