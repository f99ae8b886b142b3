"""Contact sets compared and described: what the engine builds from a set (softening folded
in), whether two sets are the same by their numbers, and the set in one line of the report.
Kept on their own, with nothing but the standard library, so that their internals can change
without touching the marks."""
from __future__ import annotations

import math
from typing import Any, Dict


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
            + f"; preset: {cs['preset']}")
    if cs.get("defaulted"):
        text += " (runner defaults for " + ", ".join(cs["defaulted"]) + ")"
    return text
