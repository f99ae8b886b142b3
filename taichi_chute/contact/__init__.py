"""Contact laws as sub-models (LAMMPS GRANULAR's GranularModel shape), chosen at compile time.

A law is a normal force (``normal.py``), a damping of it (``damping.py``), a tangential force
with its history (``tangential.py``) and a rolling resistance (``rolling.py``), each declaring
its coefficients, its history and its time-step rule (``base.py``); ``law.py`` compiles them
into the one pair function every force pass of the engine calls. ``contact.model`` names the
first three together (below); ``[contact.rolling]`` adds the fourth.

Importing this package does not import Taichi: the config checks, the dry-run, the cost
estimate and the analysis read the declarations; the engine builds the device half.

The numbers of the two models' pairs come from numpy modules the config uses without Taichi:
``taichi_chute.physics`` (linear) and ``taichi_chute.hertz`` (Hertz-Mindlin); a sub-model's
``tables`` turns them into its per-pair device tables.
"""
from __future__ import annotations

from dataclasses import dataclass

from .damping import MassVelocity, Tsuji
from .normal import Hertz, Hooke
from .rolling import ROLLING
from .tangential import LinearHistory, Mindlin

#: ``contact.model``: its normal, damping and tangential sub-models
MODELS = {
    "linear": (Hooke, MassVelocity, LinearHistory),
    "hertz_mindlin": (Hertz, Tsuji, Mindlin),
}


@dataclass(frozen=True)
class LawSpec:
    """Which sub-models a law is made of (classes; ``rolling`` None for none)."""
    model: str
    normal: type
    damping: type
    tangential: type
    rolling: "type | None" = None

    @property
    def parts(self) -> tuple:
        return tuple(p for p in (self.normal, self.damping, self.tangential, self.rolling)
                     if p is not None)

    def history(self, friction: bool) -> int:
        """Components of per-contact history (the tangential spring only with friction)."""
        return ((self.tangential.history if friction else 0)
                + (self.rolling.history if self.rolling is not None else 0))

    def describe(self) -> dict:
        return {p.kind: p.name for p in self.parts}


def law_spec(tables) -> LawSpec:
    """The sub-models of a tables object's law (``tables.model``, linear when it has none;
    ``tables.rolling``: None or a dict with its "model")."""
    model = getattr(tables, "model", "linear")
    rolling = getattr(tables, "rolling", None)
    return LawSpec(model, *MODELS[model],
                   rolling=None if not rolling else ROLLING[rolling["model"]])


def friction_on(tables) -> bool:
    """Whether the tangential sub-model is compiled in: mu > 0 for some pair (a frictionless
    scene keeps no tangential history)."""
    from .base import pair_table
    return bool((pair_table(tables, "mu", tables.mu) > 0.0).any())


def law_switches(tables) -> dict:
    """The compile-time choices a tables object makes (every sub-model's)."""
    out = {}
    for p in law_spec(tables).parts:
        out.update(p.switches(tables))
    return out


def shortest_time_scale(tables, base_radius: float = 0.5) -> float:
    """The shortest time scale of any sub-model (dt = this / steps_per_contact)."""
    scales = [p.time_scale(tables, base_radius) for p in law_spec(tables).parts]
    return float(min(s for s in scales if s is not None))


def uniform_coefficients(tables, base_radius: float) -> frozenset:
    """The coefficients of a tables object's law that the engine compiles as scalars: one
    value for every pair, and not a species-pair quantity (an effective mass or radius is a
    table even where the species are alike: the kernels' operations then do not depend on
    the species' values)."""
    from .pairs import is_uniform
    out, per_pair = set(), set()
    for p in law_spec(tables).parts:
        per_pair.update(p.species_tables)
        for name, a in p.tables(tables, base_radius).items():
            if is_uniform(a):
                out.add(name)
    return frozenset(out - per_pair)


def describe(tables, base_radius: float = 0.5) -> dict:
    """What the engine compiles for a tables object, as plain data: the sub-models, whether the
    tangential force is on, and every device coefficient per pair ([S, S + 2] nested lists:
    column S a fixed base particle, S + 1 the flat wall). Two runs whose descriptions are equal
    ran the same contact physics, whatever their configs say (e.g. a softened contact set
    and its spelled-out equivalent); the report groups runs by it."""
    spec = law_spec(tables)
    coefficients = {}
    for p in spec.parts:
        for name, a in p.tables(tables, base_radius).items():
            coefficients[name] = [[float(x) for x in row] for row in a]
    return {"sub_models": spec.describe(), "friction": friction_on(tables),
            "switches": law_switches(tables), "coefficients": coefficients}


def pair_rows(tables, names, base_radius: float = 0.5, flat_base: bool = False) -> list:
    """Every contact a scene has, as the engine compiles it: the species pairs i <= j
    ("light-heavy") and each species with the base ("light-base": a fixed base particle, or
    the flat wall with ``flat_base``), each with every device coefficient of the law and the
    restitution and duration of a head-on contact (the normal sub-model's ``head_on``)."""
    spec = law_spec(tables)
    coefficients = describe(tables, base_radius)["coefficients"]
    head_on = {k: [[float(x) for x in row] for row in a]
               for k, a in spec.normal.head_on(tables, base_radius).items()}
    S = len(names)
    base = S + 1 if flat_base else S

    def row(label, i, j):
        out = {"pair": label}
        out.update({name: a[i][j] for name, a in coefficients.items()})
        out.update({name: a[i][j] for name, a in head_on.items()})
        return out

    rows = [row(f"{names[i]}-{names[j]}", i, j) for i in range(S) for j in range(i, S)]
    return rows + [row(f"{names[i]}-base", i, base) for i in range(S)]


def build_law(tables, n_species: int, fb, friction: bool, base_radius: float):
    """The device law for a tables object (imports Taichi)."""
    from .law import ContactLaw
    return ContactLaw(law_spec(tables), n_species, fb, law_switches(tables), friction,
                      uniform_coefficients(tables, base_radius))


__all__ = ["MODELS", "ROLLING", "LawSpec", "build_law", "describe", "friction_on", "law_spec",
           "law_switches", "pair_rows", "shortest_time_scale", "uniform_coefficients"]
