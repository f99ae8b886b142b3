"""Neighbour search: a periodic cell grid (x, z) over the occupied y range, and a skin list.

* Cells are periodic in x and z. In y the grid covers the occupied range at allocation; a
  particle above it (thrown high above the free surface) or below it falls into the outermost
  row, which keeps every search correct (distances are still checked) with fixed memory.
* Binning uses integer atomics only, then each cell's slice is sorted by index, so the list order
  (and with it the force summation order) is the same on every run.
* The list is full (each pair appears in both particles' rows). Forces are computed once per
  pair, in the row of the lower index, stored per slot, and gathered by the higher index through
  ``rev`` (the slot of i in row j), so no float atomics are needed and sums have a fixed order.
  Base particles are items ``n + b`` in the same grid; they have no rows.
* The tangential spring history lives in the list slots and is carried over each rebuild by
  looking each new partner up in the particle's previous row.
* Capacity is checked: a row that would overflow is detected, the list grows and is rebuilt.
"""

import math

import numpy as np

from ._ti import np_real, real, ti


@ti.data_oriented
class NeighborList:
    def __init__(self, n: int, n_base: int, capacity: int, box_x: float, box_z: float,
                 cut: float, y_lo: float, y_hi: float, friction: bool):
        self.n, self.n_base, self.capacity = int(n), int(n_base), int(capacity)
        self.friction = bool(friction)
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
        fb = ti.FieldsBuilder()
        self.cell_count = ti.field(ti.i32)
        self.cell_fill = ti.field(ti.i32)
        fb.dense(ti.i, self.n_cells).place(self.cell_count, self.cell_fill)
        self.cell_start = ti.field(ti.i32)
        fb.dense(ti.i, self.n_cells + 1).place(self.cell_start)
        self.cell_items = ti.field(ti.i32)
        self.item_cell = ti.field(ti.i32)
        fb.dense(ti.i, max(items, 1)).place(self.cell_items, self.item_cell)
        self.nbr = ti.field(ti.i32)
        self.nbr_old = ti.field(ti.i32)
        # separate blocks: the hot loops stream nbr (and xi) row by row, and interleaving them
        # with the previous list's copies would halve the useful bytes per cache line
        shape = (max(self.n, 1), self.capacity)
        fb.dense(ti.ij, shape).place(self.nbr)
        fb.dense(ti.ij, shape).place(self.nbr_old)
        self.count = ti.field(ti.i32)
        self.count_old = ti.field(ti.i32)
        fb.dense(ti.i, max(self.n, 1)).place(self.count, self.count_old)
        self.half = ti.field(ti.i32)  # leading slots of row i hold j > i, the rest j < i
        fb.dense(ti.i, max(self.n, 1)).place(self.half)
        self.rev = ti.field(ti.i32)
        self.pair_force = ti.Vector.field(3, real())
        self.pair_torque_j = ti.Vector.field(3, real())
        fb.dense(ti.ij, (max(self.n, 1), self.capacity)).place(self.rev, self.pair_force,
                                                             self.pair_torque_j)
        if self.friction:
            self.xi = ti.Vector.field(3, real())
            self.xi_old = ti.Vector.field(3, real())
            fb.dense(ti.ij, (max(self.n, 1), self.capacity)).place(self.xi)
            fb.dense(ti.ij, (max(self.n, 1), self.capacity)).place(self.xi_old)
        else:
            self.xi = self.xi_old = None
        self.max_count = ti.field(ti.i32, shape=())
        self._tree = fb.finalize()

    def destroy(self):
        self._tree.destroy()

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
        for c in range(self.n_cells):
            self.cell_count[c] = 0
            self.cell_fill[c] = 0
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
        for k in range(self.n + self.n_base):
            c = self.item_cell[k]
            slot = ti.atomic_add(self.cell_fill[c], 1)
            self.cell_items[self.cell_start[c] + slot] = k
        # atomics fill each cell in a racy order; sorting the slice restores a fixed order
        for c in range(self.n_cells):
            s = self.cell_start[c]
            e = s + self.cell_count[c]
            for a in range(s + 1, e):
                key = self.cell_items[a]
                b = a - 1
                while b >= s and self.cell_items[b] > key:
                    self.cell_items[b + 1] = self.cell_items[b]
                    b -= 1
                self.cell_items[b + 1] = key

    @ti.kernel
    def _save_old(self):
        for i in range(self.n):
            self.count_old[i] = self.count[i]
            for k in range(self.count[i]):
                self.nbr_old[i, k] = self.nbr[i, k]
                if ti.static(self.friction):
                    self.xi_old[i, k] = self.xi[i, k]

    @ti.kernel
    def _build(self, x: ti.template(), xb: ti.template(), species: ti.template(),
               radius: ti.template(), base_radius: ti.f64, skin: ti.f64):
        self.max_count[None] = 0
        for i in range(self.n):
            pi = x[i]
            Ri = radius[species[i]]
            cx, cy, cz = self.cell_coords(pi)
            cnt = 0
            nox = ti.min(self.nx, 3)
            noy = 3
            noz = ti.min(self.nz, 3)
            # two sweeps: partners with a higher index first, then lower ones, so the force
            # kernels loop over contiguous halves instead of branching on j > i per slot
            for sweep in ti.static(range(2)):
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
                                    if (sweep == 0 and j > i) or (sweep == 1 and j < i):
                                        pj = ti.Vector([0.0, 0.0, 0.0])
                                        Rj = base_radius * 1.0
                                        if j < self.n:
                                            pj = x[j]
                                            Rj = radius[species[j]]
                                        else:
                                            pj = xb[j - self.n]
                                        d = pi - pj
                                        d[0] -= self.box_x * ti.round(d[0] / self.box_x)
                                        d[2] -= self.box_z * ti.round(d[2] / self.box_z)
                                        rc = Ri + Rj + skin
                                        if d.dot(d) < rc * rc:
                                            if cnt < self.capacity:
                                                self.nbr[i, cnt] = j
                                                if ti.static(self.friction):
                                                    h = ti.Vector([0.0, 0.0, 0.0])
                                                    for k in range(self.count_old[i]):
                                                        if self.nbr_old[i, k] == j:
                                                            h = self.xi_old[i, k]
                                                    self.xi[i, cnt] = h
                                            cnt += 1
            self.count[i] = ti.min(cnt, self.capacity)
            ti.atomic_max(self.max_count[None], cnt)

    @ti.kernel
    def _build_reverse(self) -> ti.i32:
        missing = 0
        for i in range(self.n):
            h = 0
            while h < self.count[i] and self.nbr[i, h] > i:
                h += 1
            self.half[i] = h
            for k in range(self.count[i]):
                j = self.nbr[i, k]
                m = -1
                if k >= h:
                    if j > i:
                        missing += 1  # rows must be ordered: higher partners first
                    for q in range(self.count[j]):
                        if self.nbr[j, q] == i:
                            m = q
                    if m < 0:
                        missing += 1
                self.rev[i, k] = m
        return missing

    def build_reverse(self):
        if self._build_reverse() != 0:
            raise RuntimeError("neighbour list is not symmetric (internal error)")

    def bin(self, x, xb):
        self._bin(x, xb)
        self._scan()
        self._fill_and_sort()

    def build(self, x, xb, species, radius, base_radius: float, skin: float, save_old=True) -> bool:
        """Rebuild the list; return False (list unusable) if some row overflowed."""
        if save_old:
            self._save_old()
        self.bin(x, xb)
        self._build(x, xb, species, radius, base_radius, skin)
        if self.max_count[None] > self.capacity:
            return False
        self.build_reverse()
        return True

    # ------------------------------------------------------- host transfers
    def export(self) -> dict:
        out = {"nbr": self.nbr.to_numpy(), "count": self.count.to_numpy()}
        if self.friction:
            out["xi"] = self.xi.to_numpy()
        return out

    def export_old(self) -> dict:
        out = {"nbr": self.nbr_old.to_numpy(), "count": self.count_old.to_numpy()}
        if self.friction:
            out["xi"] = self.xi_old.to_numpy()
        return out

    def load(self, data: dict, into_old: bool = False):
        """Load rows (possibly from a list of another capacity)."""
        k = min(self.capacity, data["nbr"].shape[1])
        if int(data["count"].max(initial=0)) > self.capacity:
            raise ValueError("neighbour rows do not fit this capacity")
        nbr = np.zeros((max(self.n, 1), self.capacity), np.int32)
        nbr[: self.n, :k] = data["nbr"][: self.n, :k]
        (self.nbr_old if into_old else self.nbr).from_numpy(nbr)
        cnt = np.zeros(max(self.n, 1), np.int32)
        cnt[: self.n] = data["count"][: self.n]
        (self.count_old if into_old else self.count).from_numpy(cnt)
        if not into_old:
            self.build_reverse()
        if self.friction:
            xi = np.zeros((max(self.n, 1), self.capacity, 3))
            if "xi" in data:
                xi[: self.n, :k] = data["xi"][: self.n, :k]
            (self.xi_old if into_old else self.xi).from_numpy(xi.astype(np_real()))
