"""Contact sets compared and described: what the engine builds from a set, whether two sets
are the same by their numbers, and the set in one line of the report.

What the engine builds is the contact plug's own answer (``taichi_chute.contact.describe``:
the sub-models and every pair's device coefficients, softening folded in), asked with the run's
config; neither it nor the config checks import Taichi. A set whose config this version cannot
read (a foreign or an older Dataset) falls back on the linear law's rule below."""
from __future__ import annotations

import math
import warnings
from typing import Any, Dict, Optional


#: the material is described on one reference species: runs of different mixtures of the same
#: material are one contact set (their effective masses differ, their contacts do not); a set
#: with per-species materials or per-pair entries is described on the run's own species
REFERENCE_SPECIES = [{"name": "reference", "density": 1.0, "fraction": 1.0, "diameter": 1.0}]


def law_of(config: Dict[str, Any]) -> Optional[Dict[str, Any]]:
    """The contact law the engine compiles for a run's contact set (sub-models, switches and
    each coefficient, on one reference species), or None when the config is not one this
    version reads."""
    try:
        from taichi_chute.config import config_from_dict, pair_tables
        from taichi_chute.config.validation import pair_values, submodel_coefficients
        from taichi_chute.contact import describe
        from taichi_chute.contact.pairs import is_uniform
    except ImportError:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a key the model does not read: not ours to say
            contact = dict(config.get("contact") or {})
            if contact.get("materials") or contact.get("pairs"):
                cfg = config_from_dict(config)
                declared = submodel_coefficients("contact.rolling", cfg.contact.rolling) or {}
                values = pair_values(cfg, declared or None)
                if any(not is_uniform(a) for a in values.values()):
                    # pairs that differ name the run's species: described on them
                    return describe(pair_tables(cfg))
                # one value for every pair: the plain set of that value
                rolling = dict(contact.get("rolling") or {})
                for k, a in values.items():
                    (rolling if k in declared else contact)[k] = float(a.flat[0])
                contact = {k: v for k, v in contact.items()
                           if k not in ("materials", "pairs", "mixing")}
                if rolling:
                    contact["rolling"] = rolling
            scene = dict(config.get("scene") or {}, species=REFERENCE_SPECIES)
            return describe(pair_tables(config_from_dict(dict(config, scene=scene,
                                                              contact=contact))))
    except Exception:  # noqa: BLE001 - any config this version refuses
        return None


def _same_law(a: Dict[str, Any], b: Dict[str, Any], rtol: float) -> bool:
    if (a["sub_models"], a["switches"], a["friction"]) != (
            b["sub_models"], b["switches"], b["friction"]):
        return False
    if a["coefficients"].keys() != b["coefficients"].keys():
        return False
    for name, rows in a["coefficients"].items():
        for ra, rb in zip(rows, b["coefficients"][name]):
            if len(ra) != len(rb) or not all(
                    math.isclose(x, y, rel_tol=rtol, abs_tol=1e-12) for x, y in zip(ra, rb)):
                return False
    return True


def effective_contacts(cs: Dict[str, Any]) -> Dict[str, Any]:
    """What the engine builds from a contact set: softening s divides k_n by s and the damping
    rates by sqrt(s) (README, the fast preset), so two sets are the same when these are."""
    s = cs["softening"]
    eff = {"model": cs["model"], "damping": cs["damping"], "k_n": cs["k_n"] / s,
           "k_t": cs.get("k_t", 2.0 / 7.0 * cs["k_n"]) / s,
           "gamma_t": cs["gamma_t"] / math.sqrt(s), "friction": cs["friction"],
           "steps_per_contact": cs["steps_per_contact"],
           "tangential_history": cs.get("tangential_history", "rotate")}
    if cs["damping"] == "restitution":
        eff["restitution"] = cs["restitution"]
    else:
        eff["gamma_n"] = cs["gamma_n"] / math.sqrt(s)
    return eff


def same_contacts(a: Dict[str, Any], b: Dict[str, Any], rtol: float = 1e-6) -> bool:
    """Whether two runs ran the same contact physics at the same resolution: by the plug's
    description where both configs are readable (any model), else by the linear rule."""
    if a.get("law") and b.get("law"):
        return (_same_law(a["law"], b["law"], rtol)
                and math.isclose(float(a["steps_per_contact"]), float(b["steps_per_contact"]),
                                 rel_tol=rtol))
    ea, eb = effective_contacts(a), effective_contacts(b)
    if ea.keys() != eb.keys():
        return False
    for k, v in ea.items():
        w = eb[k]
        if isinstance(v, str) or isinstance(w, str):
            if str(v) != str(w):
                return False
        elif not math.isclose(float(v), float(w), rel_tol=rtol, abs_tol=1e-12):
            return False
    return True


def describe_contacts(cs: Dict[str, Any]) -> str:
    law = cs.get("law") or {}
    if cs["model"] == "hertz_mindlin":
        # the Hertz-Mindlin numbers, not the linear law's (which it does not read)
        dt = "n/a" if cs.get("dt") is None else f"{cs['dt']:.4g}"
        text = (f"hertz_mindlin, E {cs.get('youngs_modulus', float('nan')):g}, nu "
                f"{cs.get('poisson_ratio', float('nan')):g}, restitution "
                f"{cs['restitution']:g}, x_t {cs.get('tangential_damping', float('nan')):g}, "
                f"mu {cs['friction']:g}, softening {cs['softening']:g}, steps_per_contact "
                f"{cs['steps_per_contact']:g}, dt {dt}")
        return text + _rolling_text(law) + _pairs_text(cs) + f"; preset: {cs['preset']}"
    damp = (f"restitution {cs['restitution']:g}" if cs["damping"] == "restitution"
            else f"gamma_n {cs['gamma_n']:g}")
    dt = "n/a" if cs.get("dt") is None else f"{cs['dt']:.4g}"
    k_t = cs.get("k_t", 2.0 / 7.0 * cs["k_n"])
    kt = "k_t 2/7 k_n" if cs.get("k_t_rule", True) else f"k_t {k_t:g}"
    text = (f"{cs['model']}, k_n {cs['k_n']:g}, {kt}, {damp}, gamma_t {cs['gamma_t']:g}, "
            f"mu {cs['friction']:g}, softening {cs['softening']:g}, steps_per_contact "
            f"{cs['steps_per_contact']:g}, dt {dt}"
            + ("" if cs.get("tangential_history", "rotate") == "rotate"
               else f", tangential spring {cs['tangential_history']}")
            + _rolling_text(law) + _pairs_text(cs) + f"; preset: {cs['preset']}")
    if cs.get("defaulted"):
        text += " (runner defaults for " + ", ".join(cs["defaulted"]) + ")"
    return text


def _pairs_text(cs: Dict[str, Any]) -> str:
    """Per-species materials and per-pair entries in a few words: "materials heavy friction
    0.3, base friction 0.8 (geometric); pair light-base friction 0.6"."""
    parts = []
    if cs.get("materials"):
        mats = ", ".join(f"{name} " + " ".join(f"{k} {v:g}" for k, v in m.items())
                         for name, m in cs["materials"].items())
        parts.append(f"materials {mats} ({cs.get('mixing', 'geometric')})")
    for p in cs.get("pairs") or ():
        who = "-".join(p.get("species", ()))
        parts.append(f"pair {who} " + " ".join(f"{k} {v:g}" for k, v in p.items()
                                                if k != "species"))
    return ("; " + "; ".join(parts)) if parts else ""


def _rolling_text(law: Dict[str, Any]) -> str:
    if not law or "rolling" not in law.get("sub_models", {}):
        return ""
    c = law["coefficients"]
    return (f", rolling {law['sub_models']['rolling']} (k_roll {c['k_roll'][0][0]:g}, "
            f"gamma_roll {c['gamma_roll'][0][0]:g}, mu_roll {c['mu_roll'][0][0]:g})")
