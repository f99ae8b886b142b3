"""Neighbour search: a periodic cell grid (x, z) over the occupied y range, and a skin list.

* Cells are periodic in x and z. In y the grid covers the occupied range at allocation; a
  particle above it (thrown high above the free surface) or below it falls into the outermost
  row, which keeps every search correct (distances are still checked) with fixed memory.
* Binning uses integer atomics only, then each cell's slice is sorted by index, so the list order
  (and with it the force summation order) is the same on every run.
* The list is full (each pair appears in both particles' rows, partners with a higher index
  first: ``half[i]`` of them). On GPUs the force kernel evaluates each pair from both sides and
  every particle writes only its own sums. With one CPU thread (``newton`` and ``scatter``) the
  lower index evaluates the pair and adds the partner's share to the partner's sums in a serial
  loop; with ``newton`` alone it evaluates the pair into its own slot and the partner reads it
  back through ``mirror`` (the slot of the pair in the lower row). No float atomics are needed
  and sums have a fixed order. Base particles are items ``n + b`` in the same grid; they have no rows.
* The tangential spring history lives in the list slots, one copy in each partner's row (the
  copies are negatives of each other; with ``newton`` the higher row's copy is written from the
  lower one when rows are exported), and is carried over each rebuild by looking each new
  partner up in the particle's previous row.
* Layout: rows are contiguous on the CPU (one thread walks one row); on GPUs slot k of
  consecutive particles is contiguous instead, so a warp's loads of ``nbr[i, k]`` coalesce.
* Capacity is checked: a row that would overflow is detected, the list grows and is rebuilt.
* Packed rows (``scatter``): the force pass walks only each row's higher partners and their
  springs, so after every build those are copied end to end into ``up_nbr`` / ``up_xi`` (row i
  at ``up_start[i]``), which the passes read and update in place; the rows' own ``xi`` gets
  the springs back (``unpack``) before anything else reads it (the next build, an export, a
  re-sort). In the rows the walk's stride was the row length (15 slots, 360 bytes of spring
  at f64, to read ~4 of them); packed, it is the ~100 bytes it reads. At a build the packed
  rows are also the previous list the springs are carried from: with each pair once, a build
  reads only the previous rows' higher partners and their springs, which is what they hold, so
  a list with packed rows keeps no copy of the previous rows (0.42 kB per particle at f64).
"""

import math

import numpy as np

from ._ti import FieldTree, field, np_real, real, serial_cpu, ti, vector_field


@ti.data_oriented
class NeighborList:
    def __init__(self, n: int, n_base: int, capacity: int, box_x: float, box_z: float,
                 cut: float, y_lo: float, y_hi: float, history: int, history_signs: tuple,
                 base_radius: float,
                 skin: float, record_forces: bool = False, slot_major: bool = False,
                 newton: bool = False, scatter: bool = False, serial: bool | None = None,
                 parallel_build: bool = False):
        self.n, self.n_base, self.capacity = int(n), int(n_base), int(capacity)
        # per-contact history: its components, and per component the sign of the partner's
        # copy (the contact law's; e.g. -1 for the tangential spring, which flips with n)
        self.history = int(history)
        self.history_signs = tuple(int(s) for s in history_signs)
        if len(self.history_signs) != self.history:
            raise ValueError("one partner sign per history component")
        self._real = real()
        self.base_radius = float(base_radius)
        self.skin = float(skin)
        self.slot_major = bool(slot_major)
        # see taichi_chute._ti.serial_cpu; an engine stepping with thread teams runs the
        # list's small loops serially too (a parallel launch waits for the pool's workers)
        self.serial = serial_cpu() if serial is None else bool(serial)
        # the rows (and the copy of the previous ones) built in parallel even where the other
        # loops are serial: an engine with thread teams has the threads, and a row is written by
        # one thread only (study scene, two teams, interleaved rounds: the fast preset, a
        # rebuild every ~48 steps, +16 % in particle-steps/s; the default contacts ~+5 %)
        self.serial_build = self.serial and not parallel_build
        # each pair evaluated once (Engine(newton=True)): a pair buffer and, for every lower
        # partner, the slot where this particle sits in that partner's row
        self.newton = bool(newton)
        # one serial pass adds each pair's share straight into the partner's sums
        # (Engine(scatter=True)): no pair buffer, and the mirror index only for exports
        self.scatter = bool(scatter)
        if self.scatter and not self.newton:
            raise ValueError("scatter evaluates each pair once: it needs newton")
        self.box_x, self.box_z = float(box_x), float(box_z)
        self.nx = max(1, int(box_x // cut))
        self.nz = max(1, int(box_z // cut))
        self.csx = box_x / self.nx
        self.csz = box_z / self.nz
        self.csy = float(cut)
        self.y_lo = float(y_lo)
        self.ny = max(1, int(math.ceil((y_hi - y_lo) / cut)))
        self.n_cells = self.nx * self.ny * self.nz
        items = self.n + self.n_base
        fb = FieldTree()
        self.cell_count = field(ti.i32)
        self.cell_fill = field(ti.i32)
        fb.dense(ti.i, self.n_cells).place(self.cell_count, self.cell_fill)
        self.cell_start = field(ti.i32)
        fb.dense(ti.i, self.n_cells + 1).place(self.cell_start)
        self.cell_items = field(ti.i32)
        self.item_cell = field(ti.i32)
        fb.dense(ti.i, max(items, 1)).place(self.cell_items, self.item_cell)
        # packed rows (see the module's notes) with scatter; they are then the previous list
        # too, and the rows' own copy of it (``nbr_old``, ``xi_old``, ...) is not allocated
        self.packed = self.scatter
        keep_old = not self.packed
        self.nbr = field(ti.i32)
        self.nbr_old = field(ti.i32) if keep_old else None
        n1 = max(self.n, 1)
        # separate blocks: the hot loops stream nbr (and xi) row by row, and interleaving them
        # with the previous list's copies would halve the useful bytes per cache line
        self._place_slots(fb, self.nbr)
        self.count = field(ti.i32)
        self.half = field(ti.i32)  # leading slots of row i hold j > i, the rest j < i
        # of row i's higher partners, those touching at the build (thread teams balance their
        # rows by it: a touching pair costs several times a listed one)
        self.touching = field(ti.i32)
        self.count_old = self.half_old = self.xi_old = None
        if keep_old:
            self._place_slots(fb, self.nbr_old)
            self.count_old = field(ti.i32)
            self.half_old = field(ti.i32)
            fb.dense(ti.i, n1).place(self.count, self.count_old)
            fb.dense(ti.i, n1).place(self.half, self.half_old, self.touching)
        else:
            fb.dense(ti.i, n1).place(self.count)
            fb.dense(ti.i, n1).place(self.half, self.touching)
        if self.history:
            self.xi = vector_field(self.history, real())
            self._place_slots(fb, self.xi)
            if keep_old:
                self.xi_old = vector_field(self.history, real())
                self._place_slots(fb, self.xi_old)
        else:
            self.xi = None
        # the force each contact applied at the last recorded step (leading half of the row:
        # each pair once), for the stress; only allocated when a reduction asks for it
        self.contact_force = None
        self.pair_torque = self.mirror = None
        if record_forces or (self.newton and not self.scatter):
            self.contact_force = vector_field(3, real())
            self._place_slots(fb, self.contact_force)
        if self.newton:
            # upper slots: the force on this particle (the stress reads it) and the torque on
            # the partner, which the partner reads through its mirror slot
            self.mirror = field(ti.i32)
            self._place_slots(fb, self.mirror)
            if not self.scatter:
                self.pair_torque = vector_field(3, real())
                self._place_slots(fb, self.pair_torque)
        self.max_count = field(ti.i32)
        fb.place(self.max_count)
        self.up_start = None
        if self.packed:
            self.up_start = field(ti.i32)
            fb.dense(ti.i, n1 + 1).place(self.up_start)
        self._tree = fb.finalize()
        self.up_nbr = self.up_xi = self._packed_tree = None
        self.packed_capacity = 0
        # whether the packed rows are the current rows' (a build that overflowed left rows
        # the packed ones do not match, and the list is then rebuilt from its previous rows)
        self._packed_valid = False
        if self.packed:
            # half a row per particle: the study's flow holds ~4.2 higher partners a row
            # (99th percentile 8); a denser state grows it at the pack
            self._allocate_packed(max(self.n, 1) * ((self.capacity + 1) // 2))

    def _place_slots(self, fb, fld):
        n1 = max(self.n, 1)
        if self.slot_major:
            fb.dense(ti.j, self.capacity).dense(ti.i, n1).place(fld)
        else:
            fb.dense(ti.ij, (n1, self.capacity)).place(fld)

    def destroy(self):
        self._tree.destroy()
        if self._packed_tree is not None:
            self._packed_tree.destroy()

    # --------------------------------------------------------- packed rows
    def _allocate_packed(self, size: int):
        if self._packed_tree is not None:
            self._packed_tree.destroy()
        fb = FieldTree()
        self.packed_capacity = int(size)
        self.up_nbr = field(ti.i32)
        fb.dense(ti.i, self.packed_capacity).place(self.up_nbr)
        if self.history:
            self.up_xi = vector_field(self.history, real())
            fb.dense(ti.i, self.packed_capacity).place(self.up_xi)
        self._packed_tree = fb.finalize()

    @ti.kernel
    def _pack_offsets(self) -> ti.i32:
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = 0
            for i in range(self.n):
                self.up_start[i] = s
                s += self.half[i]
            self.up_start[self.n] = s
        return self.up_start[self.n]

    @ti.kernel
    def _pack(self, up_nbr: ti.template(), up_xi: ti.template()):
        ti.loop_config(serialize=self.serial_build)
        for i in range(self.n):
            s = self.up_start[i]
            for k in range(self.half[i]):
                up_nbr[s + k] = self.nbr[i, k]
                if ti.static(self.history):
                    up_xi[s + k] = self.xi[i, k]

    @ti.kernel
    def _unpack(self, up_xi: ti.template()):
        ti.loop_config(serialize=self.serial_build)
        for i in range(self.n):
            s = self.up_start[i]
            for k in range(self.half[i]):
                self.xi[i, k] = up_xi[s + k]

    def pack(self):
        """The rows' higher partners and springs into the packed rows (after a build or a
        load); they grow if the rows hold more."""
        if not self.packed:
            return
        total = int(self._pack_offsets())
        if total > self.packed_capacity:
            self._allocate_packed(int(math.ceil(total * 1.25)))
        self._pack(self.up_nbr, self.up_xi if self.history else self.up_nbr)
        self._packed_valid = True

    def unpack(self):
        """The packed springs, which the force passes updated, back into the rows."""
        if self.packed and self.history and self._packed_valid:
            self._unpack(self.up_xi)

    # ----------------------------------------------------------------- grid
    @ti.func
    def cell_coords(self, p):
        cx = ti.min(ti.max(int(ti.floor(p[0] / self.csx)), 0), self.nx - 1)
        cy = ti.min(ti.max(int(ti.floor((p[1] - self.y_lo) / self.csy)), 0), self.ny - 1)
        cz = ti.min(ti.max(int(ti.floor(p[2] / self.csz)), 0), self.nz - 1)
        return cx, cy, cz

    @ti.func
    def cell_index(self, cx, cy, cz):
        return (cy * self.nz + cz) * self.nx + cx

    @ti.kernel
    def _bin(self, x: ti.template(), xb: ti.template()):
        ti.loop_config(serialize=self.serial)
        for c in range(self.n_cells):
            self.cell_count[c] = 0
            self.cell_fill[c] = 0
        ti.loop_config(serialize=self.serial)
        for k in range(self.n + self.n_base):
            p = ti.Vector([0.0, 0.0, 0.0])
            if k < self.n:
                p = x[k]
            else:
                p = xb[k - self.n]
            cx, cy, cz = self.cell_coords(p)
            c = self.cell_index(cx, cy, cz)
            self.item_cell[k] = c
            ti.atomic_add(self.cell_count[c], 1)

    @ti.kernel
    def _scan(self):
        ti.loop_config(serialize=True)
        for c in range(self.n_cells):
            self.cell_start[c + 1] = self.cell_start[c] + self.cell_count[c]

    @ti.kernel
    def _fill_and_sort(self):
        ti.loop_config(serialize=self.serial)
        for k in range(self.n + self.n_base):
            c = self.item_cell[k]
            slot = ti.atomic_add(self.cell_fill[c], 1)
            self.cell_items[self.cell_start[c] + slot] = k
        # atomics fill each cell in a racy order; sorting the slice restores a fixed order
        ti.loop_config(serialize=self.serial)
        for c in range(self.n_cells):
            s = self.cell_start[c]
            e = s + self.cell_count[c]
            for a in range(s + 1, e):
                key = self.cell_items[a]
                b = a - 1
                # Taichi's ``and`` does not short-circuit: testing b >= s inside the loop keeps
                # cell_items[s - 1] (index -1 for the first cell) from being read
                while b >= s:
                    if self.cell_items[b] <= key:
                        break
                    self.cell_items[b + 1] = self.cell_items[b]
                    b -= 1
                self.cell_items[b + 1] = key

    @ti.kernel
    def _save_old(self):
        ti.loop_config(serialize=self.serial_build)
        for i in range(self.n):
            self.count_old[i] = self.count[i]
            self.half_old[i] = self.half[i]
            for k in range(self.count[i]):
                self.nbr_old[i, k] = self.nbr[i, k]
                if ti.static(self.history):
                    self.xi_old[i, k] = self.xi[i, k]

    @ti.func
    def _carried(self, i, j, sweep: ti.template(), up_nbr: ti.template(),
                 up_xi: ti.template()):
        """The spring of pair (i, j) in the previous list, looked up in the half of row i
        where j must be (higher partners lead). With each pair evaluated once (newton) the
        higher index's copy is never read between exports, which rewrite it from the lower
        one's, so it is not carried (the row's search was most of a rebuild's cost). With
        packed rows the previous list is the packed rows (``up_nbr``, ``up_xi``)."""
        h = ti.Vector.zero(self._real, self.history)
        if ti.static(self.packed):
            if ti.static(sweep == 0):
                for k in range(self.up_start[i], self.up_start[i + 1]):
                    if up_nbr[k] == j:
                        h = up_xi[k]
        else:
            k0, k1 = 0, self.half_old[i]
            if ti.static(sweep == 1):
                k0, k1 = self.half_old[i], self.count_old[i]
                if ti.static(self.newton):
                    k1 = k0
            for k in range(k0, k1):
                if self.nbr_old[i, k] == j:
                    h = self.xi_old[i, k]
        return h

    @ti.kernel
    def _build(self, x: ti.template(), xb: ti.template(), species: ti.template(),
               radius: ti.template(), up_nbr: ti.template(), up_xi: ti.template()):
        self.max_count[None] = 0
        ti.loop_config(serialize=self.serial_build)
        for i in range(self.n):
            pi = x[i]
            Ri = radius[species[i]]
            cx, cy, cz = self.cell_coords(pi)
            C = self.capacity
            n_up = 0
            n_lo = 0
            n_touch = 0
            nox = ti.min(self.nx, 3)
            noy = 3
            noz = ti.min(self.nz, 3)
            # one sweep over the 27 cells: partners with a higher index go to the front of the
            # row, lower ones to its back (in reverse), and are moved behind the higher ones
            # after, so the force kernels loop over contiguous halves instead of branching on
            # j > i per slot (two sweeps, one per half, checked every candidate twice)
            for oy in range(noy):
                yy = cy + oy - 1
                if 0 <= yy < self.ny:
                    for oz in range(noz):
                        zz = oz
                        if ti.static(self.nz >= 3):
                            zz = (cz + oz - 1 + self.nz) % self.nz
                        for ox in range(nox):
                            xx = ox
                            if ti.static(self.nx >= 3):
                                xx = (cx + ox - 1 + self.nx) % self.nx
                            c = self.cell_index(xx, yy, zz)
                            for a in range(self.cell_start[c], self.cell_start[c] + self.cell_count[c]):
                                j = self.cell_items[a]
                                if j != i:
                                    pj = ti.Vector([0.0, 0.0, 0.0])
                                    Rj = self.base_radius * 1.0
                                    if j < self.n:
                                        pj = x[j]
                                        Rj = radius[species[j]]
                                    else:
                                        pj = xb[j - self.n]
                                    d = pi - pj
                                    d[0] -= self.box_x * ti.round(d[0] / self.box_x)
                                    d[2] -= self.box_z * ti.round(d[2] / self.box_z)
                                    rc = Ri + Rj + self.skin
                                    r2 = d.dot(d)
                                    if r2 < rc * rc:
                                        # an overflowing row (n_up + n_lo > C) is discarded:
                                        # the list grows and is built again
                                        if j > i:
                                            if r2 < (Ri + Rj) * (Ri + Rj):
                                                n_touch += 1
                                            if n_up < C:
                                                self.nbr[i, n_up] = j
                                                if ti.static(self.history):
                                                    self.xi[i, n_up] = self._carried(
                                                        i, j, 0, up_nbr, up_xi)
                                            n_up += 1
                                        else:
                                            if n_lo < C:
                                                self.nbr[i, C - 1 - n_lo] = j
                                                if ti.static(self.history):
                                                    self.xi[i, C - 1 - n_lo] = self._carried(
                                                        i, j, 1, up_nbr, up_xi)
                                            n_lo += 1
            cnt = n_up + n_lo
            half = ti.min(n_up, C)
            self.half[i] = half
            self.touching[i] = n_touch
            if cnt <= C:
                # the lower partners, stored reversed in the last n_lo slots: reverse them in
                # place, then move them down behind the higher ones (the order of a sweep)
                for m in range(n_lo // 2):
                    a = C - n_lo + m
                    b = C - 1 - m
                    t = self.nbr[i, a]
                    self.nbr[i, a] = self.nbr[i, b]
                    self.nbr[i, b] = t
                    if ti.static(self.history):
                        h = self.xi[i, a]
                        self.xi[i, a] = self.xi[i, b]
                        self.xi[i, b] = h
                for m in range(n_lo):
                    if half + m != C - n_lo + m:
                        self.nbr[i, half + m] = self.nbr[i, C - n_lo + m]
                        if ti.static(self.history):
                            self.xi[i, half + m] = self.xi[i, C - n_lo + m]
                if ti.static(self.history):
                    # no spring is left behind in the slots past the row's end
                    for k in range(ti.max(cnt, C - n_lo), C):
                        self.xi[i, k] = ti.Vector.zero(self._real, self.history)
            self.count[i] = ti.min(cnt, C)
            ti.atomic_max(self.max_count[None], cnt)

    @ti.func
    def _renumbered(self, j, new_of_old: ti.template()):
        """A partner's number after a renumbering of the flowing particles (base items keep
        theirs)."""
        jn = j
        if j < self.n:
            jn = new_of_old[j]
        return jn

    @ti.kernel
    def _load_renumbered(self, perm: ti.template(), new_of_old: ti.template()):
        """The current rows as the previous list of a renumbering: row i := row perm[i], each
        flowing partner j renumbered new_of_old[j], higher partners first (in row order: what
        ``load(..., into_old=True)`` does on the host). The current rows are left as they were:
        the build that follows overwrites them."""
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            o = perm[i]
            c = self.count[o]
            m = 0
            for sweep in ti.static(range(2)):
                if ti.static(sweep == 1):
                    self.half_old[i] = m
                for k in range(c):
                    jn = self._renumbered(self.nbr[o, k], new_of_old)
                    if (jn > i) == (sweep == 0):
                        self.nbr_old[i, m] = jn
                        if ti.static(self.history):
                            self.xi_old[i, m] = self.xi[o, k]
                        m += 1
            self.count_old[i] = c

    @ti.kernel
    def _renumbered_starts(self, perm: ti.template(), new_of_old: ti.template()) -> ti.i32:
        """Packed rows: where each row of the renumbering starts (its higher partners under
        the new numbers), as ``_load_renumbered`` sorts them; returns their total."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            s = 0
            for i in range(self.n):
                o = perm[i]
                self.up_start[i] = s
                for k in range(self.count[o]):
                    jn = self._renumbered(self.nbr[o, k], new_of_old)
                    if jn > i:
                        s += 1
            self.up_start[self.n] = s
        return self.up_start[self.n]

    @ti.kernel
    def _pack_renumbered(self, perm: ti.template(), new_of_old: ti.template(),
                         up_nbr: ti.template(), up_xi: ti.template()):
        """Packed rows: the current rows, renumbered, as the previous list (the higher
        partners of ``_load_renumbered``'s rows, in its order)."""
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            o = perm[i]
            s = self.up_start[i]
            for k in range(self.count[o]):
                jn = self._renumbered(self.nbr[o, k], new_of_old)
                if jn > i:
                    up_nbr[s] = jn
                    if ti.static(self.history):
                        up_xi[s] = self.xi[o, k]
                    s += 1

    @ti.kernel
    def _mirror(self):
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            for k in range(self.half[i], self.count[i]):
                j = self.nbr[i, k]
                for m in range(self.half[j]):
                    if self.nbr[j, m] == i:
                        self.mirror[i, k] = m

    @ti.kernel
    def _sync_lower_history(self):
        ti.loop_config(serialize=self.serial)
        for i in range(self.n):
            for k in range(self.half[i], self.count[i]):
                h = self.xi[self.nbr[i, k], self.mirror[i, k]]
                for c in ti.static(range(self.history)):
                    # a pair out of contact has +0 in both rows, as the full list leaves it
                    if ti.static(self.history_signs[c] < 0):
                        if h[c] != 0.0:
                            h[c] = -h[c]
                self.xi[i, k] = h

    def sync_lower_history(self):
        """Newton mode updates only the lower index's copy of each spring; write the other
        row's copy (its negative) before the rows are exported, so that saved states are the
        full list's."""
        self.unpack()
        if self.scatter:
            self._mirror()  # not kept up to date between exports: the force pass never reads it
        self._sync_lower_history()

    def bin(self, x, xb):
        self._bin(x, xb)
        self._scan()
        self._fill_and_sort()

    def _packed_args(self) -> tuple:
        """The packed rows as kernel arguments (placeholders without them)."""
        if not self.packed:
            return self.nbr, self.nbr
        return self.up_nbr, self.up_xi if self.history else self.up_nbr

    def build(self, x, xb, species, radius, save_old=True) -> bool:
        """Rebuild the list; return False (list unusable) if some row overflowed. save_old:
        the current rows are the previous list (else a load or a re-sort has put it in place);
        packed rows already are."""
        if save_old and not self.packed:
            self._save_old()
        self.bin(x, xb)
        self._packed_valid = False
        self._build(x, xb, species, radius, *self._packed_args())
        ok = self.max_count[None] <= self.capacity
        if ok and self.newton and not self.scatter:
            self._mirror()
        if ok:
            self.pack()
        return ok

    def load_renumbered(self, perm, new_of_old):
        """The current rows, renumbered, as the previous list (``_load_renumbered``; with
        packed rows, into them: the rows' springs are unpacked first, and the packed rows then
        no longer match the rows)."""
        self.unpack()
        if not self.packed:
            self._load_renumbered(perm, new_of_old)
            return
        self._packed_valid = False
        total = int(self._renumbered_starts(perm, new_of_old))
        if total > self.packed_capacity:
            self._allocate_packed(int(math.ceil(total * 1.25)))
        self._pack_renumbered(perm, new_of_old, *self._packed_args())

    # ------------------------------------------------------- host transfers
    def export(self) -> dict:
        self.unpack()
        out = {"nbr": self.nbr.to_numpy(), "count": self.count.to_numpy(),
               "half": self.half.to_numpy(), "touching": self.touching.to_numpy(),
               "both_copies": np.array(True)}
        if self.history:
            out["xi"] = self.xi.to_numpy()
        return out

    def export_old(self) -> dict:
        """The previous list, as rows; with packed rows, their higher partners (all a build
        carries from, each pair once)."""
        if self.packed:
            return self._export_packed()
        out = {"nbr": self.nbr_old.to_numpy(), "count": self.count_old.to_numpy(),
               "both_copies": np.array(True)}
        if self.history:
            out["xi"] = self.xi_old.to_numpy()
        return out

    def _export_packed(self) -> dict:
        n1 = max(self.n, 1)
        start = self.up_start.to_numpy()[:self.n + 1].astype(np.int64)
        cnt = np.zeros(n1, np.int32)
        cnt[:self.n] = np.diff(start)
        total = int(start[-1])
        row = np.repeat(np.arange(self.n), cnt[:self.n])
        col = np.arange(total) - start[row]
        nbr = np.zeros((n1, self.capacity), np.int32)
        nbr[row, col] = self.up_nbr.to_numpy()[:total]
        out = {"nbr": nbr, "count": cnt, "both_copies": np.array(True)}
        if self.history:
            xi = np.zeros((n1, self.capacity, self.history), np_real())
            xi[row, col] = self.up_xi.to_numpy()[:total]
            out["xi"] = xi
        return out

    def load(self, data: dict, into_old: bool = False):
        """Load rows (possibly from a list of another capacity).

        Rows saved by an engine that kept one history copy per pair (in the lower index's row;
        no "both_copies" entry) load too: the copy in the higher index's row becomes its
        negative."""
        if into_old and self.packed:
            # the packed rows are the previous list: its rows loaded (higher partners first, as
            # every export writes them) and packed
            self.load(data)
            self._packed_valid = False
            return
        k = min(self.capacity, data["nbr"].shape[1])
        if int(data["count"].max(initial=0)) > self.capacity:
            raise ValueError("neighbour rows do not fit this capacity")
        n = self.n
        nbr = np.zeros((max(n, 1), self.capacity), np.int32)
        nbr[:n, :k] = data["nbr"][:n, :k]
        cnt = np.zeros(max(n, 1), np.int32)
        cnt[:n] = data["count"][:n]
        slots = np.arange(self.capacity)[None, :] < cnt[:, None]
        rows = np.arange(max(n, 1))[:, None]
        upper = slots & (nbr > rows)
        order = None
        if into_old:
            # the rebuild looks a spring up in the half of the previous row where it must be:
            # higher partners first (stable: rows that already lead with them stay as they are)
            order = np.argsort(~upper, axis=1, kind="stable")
            self.half_old.from_numpy(upper.sum(1).astype(np.int32))
            self.nbr_old.from_numpy(np.take_along_axis(nbr, order, 1))
            self.count_old.from_numpy(cnt)
        else:
            self.nbr.from_numpy(nbr)
            self.count.from_numpy(cnt)
        if not into_old:
            half = upper.sum(1).astype(np.int32)
            if not np.array_equal(upper, np.arange(self.capacity)[None, :] < half[:, None]):
                raise ValueError("neighbour rows must list higher partners first")
            self.half.from_numpy(half)
            # the build's contact counts (thread teams balance by them, so a resumed run splits
            # its rows as the uninterrupted one did); rows saved without them count none
            touching = np.zeros(max(n, 1), np.int32)
            if "touching" in data:
                touching[:n] = data["touching"][:n]
            self.touching.from_numpy(touching)
        if self.history:
            xi = np.zeros((max(n, 1), self.capacity, self.history))
            if "xi" in data:
                xi[:n, :k] = data["xi"][:n, :k]
            old_format = "both_copies" not in data
            lower = slots & (nbr < rows) if old_format else np.zeros_like(slots)
            i_lo, k_lo = np.nonzero(lower)
            if len(i_lo):
                j = nbr[i_lo, k_lo]
                # slot of i in row j (j < i: among j's leading, higher-partner slots)
                match = (nbr[j] == i_lo[:, None]) & slots[j]
                if not match.any(1).all():
                    raise ValueError("neighbour list is not symmetric")
                xi[i_lo, k_lo] = np.asarray(self.history_signs) * xi[j, match.argmax(1)]
            if order is not None:
                xi = np.take_along_axis(xi, order[:, :, None], 1)
            (self.xi_old if into_old else self.xi).from_numpy(xi.astype(np_real()))
        if self.newton and not self.scatter and not into_old:
            self._mirror()
        if not into_old:
            self.pack()
