"""Contact laws, one module each, chosen when the engine is compiled (``contact.model``).

A law is a ``ti.data_oriented`` class with

- ``name`` and ``history`` (components of per-contact history kept when friction is on),
- ``__init__(n_species, fields_builder, **switches)``: places its parameter fields,
- ``switches(tables)`` (optional, static): compile-time choices a tables object makes (e.g. the
  linear law's tangential damping on or off); the engine compiles the law with them and refuses
  tables that would need others,
- ``load(tables, base_radius)``: copies a tables object's numbers to the device,
- ``force(dx, r, rsum, R_i, v_rel, spin_sum, si, pj, xi, dt, friction, track_energy)``
  (``ti.func``): force and torque on i, the tangential force, the normal, the new history, the
  dissipation rate and stored energy; ``pj`` is the partner's species, S for a fixed base
  particle and S + 1 for the flat wall.

Its numbers (tables, contact time, time-step rule) live in numpy modules the config can use
without Taichi: ``taichi_chute.physics`` (linear) and ``taichi_chute.hertz`` (Hertz-Mindlin).
The engine reads the law's forces once per contact; the stress is built from the forces the
engine applied, so a new law needs nothing in the reductions.
"""
from .hertz_mindlin import HertzMindlinLaw, hertz_mindlin_force
from .linear import LinearLaw, pair_force

LAWS = {"linear": LinearLaw, "hertz_mindlin": HertzMindlinLaw}


def law_switches(tables) -> dict:
    """The compile-time choices of ``tables``' law (see the module docstring)."""
    law = law_for(tables)
    return law.switches(tables) if hasattr(law, "switches") else {}


def law_for(tables):
    """The law class for a tables object (``tables.model``; linear when it has none)."""
    return LAWS[getattr(tables, "model", "linear")]


__all__ = ["LAWS", "HertzMindlinLaw", "LinearLaw", "hertz_mindlin_force", "law_for",
           "law_switches", "pair_force"]
