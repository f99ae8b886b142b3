"""Host arrays in and out. The engine re-sorts its slots in space (``resort.py``); every host
array here is in the particles' own (input) order, and a state saved with ``history`` carries
everything a bit-for-bit continuation needs."""

import numpy as np

from .._ti import np_real
from .resort import inverse_permutation


class StateIO:
    """Mixin of :class:`taichi_chute.engine.Engine`: states to and from the host."""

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
        rows["nbr"] = self._renumber_rows(rows["nbr"], rows["count"],
                                          inverse_permutation(self.order))
        need = int(rows["count"].max(initial=0))
        if need > self.nl.capacity or rows["nbr"].shape[1] != self.nl.capacity:
            self.nl.destroy()
            self.nl = self._new_list(max(need, rows["nbr"].shape[1]))
        self.nl.load(rows)
        self._balance_teams()
        # the cell grid is only needed at the next rebuild, which re-bins anyway
        if self.wall_xi is not None and "wall_xi" in state:
            self.wall_xi.from_numpy(self._pad(S(state["wall_xi"])).astype(R))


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
