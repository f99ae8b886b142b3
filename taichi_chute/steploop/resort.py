"""The particles' slots re-sorted in space (``Engine(sort_interval=...)``): the permutation is
found on the host, the particles' state and the neighbour list move on the device."""

import numpy as np

from .._ti import FieldTree, field, real, ti, vector_field


def inverse_permutation(perm: np.ndarray) -> np.ndarray:
    """The inverse permutation: ``out[perm[k]] = k``."""
    out = np.empty(len(perm), np.int64)
    out[perm] = np.arange(len(perm))
    return out


class Resort:
    """Mixin of :class:`taichi_chute.engine.Engine`: the re-sort of the slots."""

    #: cells per side of the blocks (in x and z) the slots are ordered by, each block whole,
    #: height then z then x inside. In the grid's plain order (height first) a particle's
    #: partners in the layers above and below sit a whole layer of the box away in memory: at
    #: 100 000 particles (40 d x 100 d) 90 % of pairs within 5 200 slots, past a core's L2 with
    #: the list rows streaming in between; in blocks of 24 cells within ~1 000. The study's
    #: 20 d box is one block: its order is the plain one
    sort_block = 24

    def _per_particle_fields(self) -> list:
        out = [self.x, self.v, self.w, self.f, self.tq, self.x_ref, self.v_half, self.w_half,
               self.species]
        if self.track_energy:
            out += [self.e_gravity, self.e_dissipated, self.e_elastic]
        # not the recorded contact forces (per pair and the flat base's): a rebuild voids them
        return out + ([self.wall_xi] if self.wall_xi is not None else [])

    def sort_keys(self, positions) -> np.ndarray:
        """A key per position from the cell of the neighbour grid holding it (as the list's
        binning computes it): blocks of ``sort_block`` x ``sort_block`` cells in z, then x,
        and inside a block the grid's own order (y, then z, then x)."""
        nl = self.nl
        p = np.asarray(positions, float)
        cx = np.clip(np.floor(p[:, 0] / nl.csx), 0, nl.nx - 1).astype(np.int64)
        cy = np.clip(np.floor((p[:, 1] - nl.y_lo) / nl.csy), 0, nl.ny - 1).astype(np.int64)
        cz = np.clip(np.floor(p[:, 2] / nl.csz), 0, nl.nz - 1).astype(np.int64)
        B = self.sort_block
        nbx = -(-nl.nx // B)  # blocks across x (the last may be narrower)
        return ((((cz // B) * nbx + cx // B) * nl.ny + cy) * B + cz % B) * B + cx % B

    def _reorder(self) -> bool:
        """Renumber the slots in the order of ``sort_keys`` (ties by particle).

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
        new_of_old = inverse_permutation(perm)
        self._sort_buffers()
        pad = np.zeros(max(n, 1), np.int32)
        pad[:n] = perm
        self._perm.from_numpy(pad)
        pad[:n] = new_of_old
        self._new_of_old.from_numpy(pad)
        nl = self.nl
        if self.newton and self.history:
            nl.sync_lower_history()  # both copies of each spring: which index is lower changes
        nl.load_renumbered(self._perm, self._new_of_old)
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
