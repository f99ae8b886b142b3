"""What a contact sub-model declares, in the shape of LAMMPS GRANULAR's GranularModel.

A contact law is four sub-models, each a class that declares, without importing Taichi (so
the config checks, the dry-run, the cost estimate and the analysis read the declarations):

- ``kind`` ("normal", "damping", "tangential", "rolling") and ``name``;
- ``coefficients``: the :class:`Coefficient` s a config gives it (name, range, default);
- ``pair_coefficients``: those of its config coefficients that may differ between species
  pairs (``[contact.materials]``, ``[[contact.pairs]]``; ``pairs.py``), and in
  ``pair_coefficient_convention`` the damping convention that reads one, where only one does;
- ``history``: components of per-contact history it keeps, and ``history_partner_sign``: the
  sign of the copy in the partner's row (-1 for a displacement that flips with the normal,
  as the tangential spring; +1 for one that does not, as the rolling spring), from which the
  neighbour list carries both partners' copies and the checkpoint writes them;
- ``tables(t, base_radius)``: its per-pair device numbers, each an [S, S + 2] array (column S a
  fixed base particle, S + 1 the flat wall), from the law's tables object ``t``, named in
  ``table_names``; those in ``species_tables`` (effective masses, radii) are kept per pair on
  the device, every other one is compiled as a scalar while all pairs share its value;
- ``time_scale(t, base_radius)``: the shortest time scale it brings in (the time-step rule:
  dt = t_c / steps_per_contact of the shortest), None when it brings none;
- ``switches(t)``: compile-time choices its numbers make (e.g. tangential damping on or off);
- ``device()``: the Taichi half, a ``ti.data_oriented`` class built on first use (``ti.func``
  methods the law compiles into every pair loop; see ``law.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Coefficient:
    """A number a sub-model reads from the config, with its allowed range."""
    name: str
    doc: str
    default: float
    lo: float = 0.0
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def allowed(self) -> str:
        lo = ("> " if self.lo_open else ">= ") + f"{self.lo:g}"
        if math.isinf(self.hi):
            return lo
        return lo + " and " + ("< " if self.hi_open else "<= ") + f"{self.hi:g}"

    def admits(self, value: float) -> bool:
        v = float(value)
        if not math.isfinite(v):
            return False
        ok_lo = v > self.lo if self.lo_open else v >= self.lo
        ok_hi = v < self.hi if self.hi_open else v <= self.hi
        return ok_lo and ok_hi


class SubModel:
    """Defaults of the declarations (module docstring): no coefficients, no history."""
    kind = ""
    name = ""
    coefficients: tuple = ()
    pair_coefficients: tuple = ()
    pair_coefficient_convention: dict = {}
    table_names: tuple = ()
    species_tables: tuple = ()
    history = 0
    history_partner_sign = -1

    @classmethod
    def tables(cls, t, base_radius: float) -> dict:
        return {}

    @classmethod
    def time_scale(cls, t, base_radius: float):
        return None

    @classmethod
    def switches(cls, t) -> dict:
        return {}


def with_base_and_wall(pair, base, wall) -> np.ndarray:
    """[S, S] pair values plus the base (column S) and flat-wall (column S + 1) values of each
    species, as the law's [S, S + 2] device tables hold them."""
    pair = np.asarray(pair, float)
    S = pair.shape[0]
    base = np.broadcast_to(np.asarray(base, float), (S,))
    wall = np.broadcast_to(np.asarray(wall, float), (S,))
    return np.concatenate([pair, base[:, None], wall[:, None]], 1)


def uniform(t, value) -> np.ndarray:
    """One number for every pair (base and wall included), as an [S, S + 2] table."""
    S = len(t.mass)
    return np.full((S, S + 2), float(value))


def pair_table(t, name: str, value) -> np.ndarray:
    """A coefficient's [S, S + 2] device table: the config's per-pair values where it has
    them (``t.per_pair``, [S, S + 1] with the base; the flat wall takes the base's), else
    ``value`` for every pair."""
    table = getattr(t, "per_pair", {}).get(name)
    if table is None:
        return uniform(t, value)
    table = np.asarray(table, float)
    S = table.shape[0]
    return with_base_and_wall(table[:, :S], table[:, S], table[:, S])


def base_masses(t):
    """Effective masses with a fixed base particle and with the wall: the flowing particle's own
    (a fixed body has infinite mass; LAMMPS's frozen atoms count the same way)."""
    return t.mass, t.mass
