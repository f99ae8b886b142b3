"""Per-species materials and per-pair coefficients: the pair tables a config's contact section
gives (numpy only; the config checks and the dry-run read it without Taichi).

``[contact]`` gives every pair one value of each coefficient. Two optional layers refine it:

- ``[contact.materials.<name>]``: a species (by its ``scene.species`` name) or the base
  (``base``: its bumpy particles and the flat wall) gets its own value of some coefficients;
  a pair then takes the mix of its two materials' values by ``contact.mixing`` (``geometric``,
  LAMMPS GRANULAR's rule for its coefficients, by default).
- ``[[contact.pairs]]``: ``species = [a, b]`` sets one pair's coefficients outright, over the
  mix; ``a`` or ``b`` may be ``"base"`` or ``"*"`` (every species). Entries apply in order, so
  a later one overrides an earlier one where they meet (LAMMPS ``pair_coeff``'s rule).

Which coefficients may differ per pair is each sub-model's declaration
(``SubModel.pair_coefficients``): friction and the tangential damping, the normal damping
(``gamma_n`` or ``restitution``, as ``contact.damping`` reads), and every rolling coefficient.
The stiffness (``k_n``, ``youngs_modulus``) is one per scene: the time-step rule and the Hertz
material assume it.

The result is one [S, S + 1] table per coefficient that differs between pairs (column S: the
base), in config units; ``physics.build_tables`` and ``hertz.build_tables`` turn it into the
engine's numbers (softening applied).
"""
from __future__ import annotations

import difflib
from typing import Dict, Sequence

import numpy as np

BASE = "base"
ANY = "*"

#: ``contact.mixing``: a pair's value from its two materials' values
MIXING = {
    "geometric": lambda a, b: np.sqrt(a * b),
    "arithmetic": lambda a, b: 0.5 * (a + b),
    "harmonic": lambda a, b: np.where(a + b > 0, 2.0 * a * b / np.where(a + b > 0, a + b, 1.0),
                                      0.0),
    "min": np.minimum,
    "max": np.maximum,
}


class PairError(ValueError):
    """A bad materials/pairs entry: ``key`` the dotted config key, ``reason`` one line."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


def pair_coefficients(spec, damping: str = "gamma") -> Dict[str, object]:
    """The coefficients that may differ per pair for a law (name -> ``base.Coefficient``),
    and, for a key the damping convention does not read, why not (name -> str)."""
    allowed, refused = {}, {}
    for p in spec.parts:
        for c in p.pair_coefficients:
            reads = getattr(p, "pair_coefficient_convention", {}).get(c.name)
            if reads is not None and reads != damping:
                refused[c.name] = f"read only with contact.damping = {reads!r}"
            else:
                allowed[c.name] = c
    return allowed, refused


def _check_value(key: str, name: str, value, allowed, refused):
    if name in refused:
        raise PairError(key, refused[name])
    if name not in allowed:
        close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise PairError(key, f"not a per-pair coefficient of this contact law{hint} (allowed: "
                             + ", ".join(allowed) + ")")
    c = allowed[name]
    if isinstance(value, (bool, str)) or not isinstance(value, (int, float)) \
            or not c.admits(value):
        raise PairError(key, f"{value!r} is out of range; allowed: {c.allowed()}")
    return float(value)


def pair_values(spec, names: Sequence[str], defaults: Dict[str, float], materials=None,
                pairs=None, mixing: str = "geometric", damping: str = "gamma"
                ) -> Dict[str, np.ndarray]:
    """{coefficient: [S, S + 1] table} for every coefficient a material or a pair entry sets
    (column S: the base); ``defaults`` the [contact] value of each. Raises PairError naming
    the config key of a bad entry."""
    materials = materials or {}
    pairs = pairs or []
    if mixing not in MIXING:
        raise PairError("contact.mixing", f"{mixing!r} is not allowed (allowed: "
                                          + ", ".join(MIXING) + ")")
    allowed, refused = pair_coefficients(spec, damping)
    S = len(names)
    index = {n: i for i, n in enumerate(names)}
    index[BASE] = S
    given: Dict[str, Dict[int, float]] = {}  # coefficient -> {material index: value}
    for mat, table in materials.items():
        key = f"contact.materials.{mat}"
        if mat not in index:
            raise PairError(key, "not a species of scene.species nor 'base' (allowed: "
                                 + ", ".join(list(names) + [BASE]) + ")")
        if not isinstance(table, dict):
            raise PairError(key, f"expected a table of coefficients, got {table!r}")
        for name, value in table.items():
            v = _check_value(f"{key}.{name}", name, value, allowed, refused)
            given.setdefault(name, {})[index[mat]] = v
    entries = []
    for k, entry in enumerate(pairs):
        key = f"contact.pairs[{k}]"
        if not isinstance(entry, dict):
            raise PairError(key, f"expected a table, got {entry!r}")
        who = entry.get("species")
        if (not isinstance(who, (list, tuple)) or len(who) != 2
                or not all(isinstance(w, str) for w in who)):
            raise PairError(f"{key}.species", f"expected two names, got {who!r} (allowed: "
                            + ", ".join(list(names) + [BASE, ANY]) + ")")
        for w in who:
            if w not in index and w != ANY:
                close = difflib.get_close_matches(w, list(index), n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise PairError(f"{key}.species", f"{w!r} is not a species nor 'base' nor "
                                f"'*'{hint} (allowed: " + ", ".join(list(names) + [BASE, ANY])
                                + ")")
        if who[0] == BASE and who[1] == BASE:
            raise PairError(f"{key}.species", "the base does not touch itself (a fixed body)")
        values = {name: _check_value(f"{key}.{name}", name, v, allowed, refused)
                  for name, v in entry.items() if name != "species"}
        if not values:
            raise PairError(key, "sets no coefficient (allowed: " + ", ".join(allowed) + ")")
        entries.append((who, values))
        for name in values:
            given.setdefault(name, {})
    out = {}
    mix = MIXING[mixing]
    for name in given:
        own = np.full(S + 1, float(defaults[name]))
        for m, v in given[name].items():
            own[m] = v
        table = mix(own[:S, None], own[None, :])  # [S, S + 1]: species x (species, base)
        table = np.array(table, float)
        for who, values in entries:
            if name not in values:
                continue
            a = range(S) if who[0] == ANY else [index[who[0]]]
            b = range(S) if who[1] == ANY else [index[who[1]]]
            for i in a:
                for j in b:
                    if i == S and j == S:
                        continue  # "base" against "*": only the species-base contacts
                    if i == S:
                        i, j = j, i
                    table[i, j] = values[name]
                    if j < S:
                        table[j, i] = values[name]
        if not np.all(np.isfinite(table)):
            raise PairError("contact.mixing", f"{mixing!r} gives a non-finite {name}")
        out[name] = table
    return out


def is_uniform(table) -> bool:
    a = np.asarray(table, float)
    return bool(np.all(a == a.flat[0]))


__all__ = ["ANY", "BASE", "MIXING", "PairError", "pair_coefficients",
           "pair_values", "is_uniform"]
