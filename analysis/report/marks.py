"""Header facts, comparison marks and coverage of the report.

* :func:`surface_height`: the flowing-layer depth H of a run, measured on its Dataset.
* :func:`contact_set` and :func:`error_bound`: the contact set of a run (from its config and
  Dataset attributes) and the accuracy that ``benchmarks/segregation_error.py`` measured for the
  same contact set against the stiff reference (``benchmarks/results/segregation_error.json``);
  two sets are compared, and one is described, by the helpers of ``contacts``.
* :func:`mark`: the marking rule of every comparison with a published value (see MARK_RULE).
* :func:`apply_marks`, :func:`coverage`: the marks of the report's tables and the status of every
  table and figure of the study.
"""
from __future__ import annotations

import json
import math
import os
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from .published import COVERAGE, DEPTH_TOLERANCE, NA, STUDY_DEPTH, rounding_spread
# describe_contacts is not used here: it is imported so that ``marks.describe_contacts``, the
# name it has long had, still finds it
from .contacts import describe_contacts, law_of, same_contacts  # noqa: F401
from .._toml import tomllib


REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ERROR_BOUNDS = os.path.join(REPO, "benchmarks", "results", "segregation_error.json")

MARK_RULE = (
    "Every comparison with a published value is marked; the rule compares two measurements. "
    "`reproduced` when |ours - published| <= 2 sqrt(s_ours^2 + s_pub^2), else `differs by X % "
    "(spread Y %)` with X = 100 (ours - published)/published and Y = 100 sqrt(s_ours^2 + "
    "s_pub^2)/|published| (so reproduced means |X| <= 2 Y). s_ours: the seed-to-seed standard "
    "deviation (replicates: runs of one group that differ only by seed, each analysed on its "
    "own, when the group has >= 2; otherwise borrowed from the replicate group at the same "
    "angle, marked `borrowed`: its relative standard deviation of the same column and species "
    "times our value for tau, D_avg, b; for S_D and A, B the standard deviation of the same "
    "column at the same t_f or fit mode in the family's replicated composition (the family's "
    "own only: their noise differs by density ratio), divided by sqrt(number of compositions "
    "pooled) for a pooled value, as independent runs enter the pool; for an RMSD the same "
    "model's absolute seed spread), never smaller than the quantity's own fit standard error (the ± of "
    "the table). s_pub: the larger of half the step of the study's last printed digit (its "
    "rounding: 0.06 is 0.055..0.065) and the study's own seed noise, estimated as our relative "
    "seed spread of the quantity times the published value (relative to the larger of |ours| "
    "and |published|, so that a value of ours near zero does not inflate it). Without any "
    "spread a value is reproduced only if equal. |S_D| is compared (the study prints "
    "magnitudes). Shown but not counted: inputs (b: the study takes b = 0.041 from earlier "
    "work) and values derived from other published values (C_D = Table 2's S_D/ln 3; the "
    "mixture tau = (tau_H + tau_L)/2; Table 2's mean |S_D| = (|S_D,L| + |S_D,H|)/2). "
    "`differs, explained by X` only where a measured effect in this repository (a run or an "
    "analysis switch, named X) closes the gap under the same rule. `not run`: the study's case "
    "has no run here; `not measured`: it has, but the analysis gave no value (the row's notes "
    "say why). When the runs' depth differs from the study's H ~ 24 d by more than {tol:.0f} %, "
    "every mark carries the flag (H = ours, study 24 d): S_D ~ delta-rho/(mu P) depends on the "
    "depth through the pressure P, so a differing value there need not be an error."
).format(tol=100 * DEPTH_TOLERANCE)

#: Runner defaults of the keys a config may leave out (docs/physics.md): a config written before
#: a key existed ran with that default.
CONTACT_DEFAULTS = {"model": "linear", "k_n": 2.0e5, "damping": "gamma", "gamma_n": 50.0,
                    "restitution": 0.88, "gamma_t": 0.0, "friction": 0.5, "softening": 1.0}
TIME_DEFAULTS = {"steps_per_contact": 50.0}

#: The benchmark's quantities that bound a contact set's error, with their report names.
BOUND_QUANTITIES = (("segregation_rate", "segregation rate d(y_L - y_H)/dt"),
                    ("diffusivity_avg", "D_avg"), ("segregation_length_mean", "S_D"),
                    ("mean_velocity_x", "mean v_x"))


# ------------------------------------------------------------------------------------ depth
def surface_height(ds, time_index: int = -1, n_particles=None, box_x=None,
                   box_z=None) -> Dict[str, float]:
    """Depth of the flowing layer in one window (the last by default).

    H is where the total packing fraction falls to half its bulk value (the median over the
    strips denser than half the densest one), interpolated linearly between strip centres; the
    bulk value is returned too.  ``H_from_count`` checks it by mass: N pi d^3/6 /
    (box_x box_z phi_bulk), with N the flowing particles (``n_particles``) and d the
    fraction-weighted diameter (it counts the particles sitting between the base's bumps, below
    y = 0, as layer, so it reads a little high).  ``n_particles``, ``box_x``, ``box_z`` default
    to the Dataset's attributes.
    """
    phi = ds["packing_fraction"].isel(time=time_index)
    if "species" in phi.dims:
        phi = phi.sum("species")
    p = np.asarray(phi.values, float)
    y = np.asarray(ds["y"].values, float)
    out = {"H": float("nan"), "phi_bulk": float("nan"), "H_from_count": float("nan"),
           "window_t": float(ds["time"].values[time_index])}
    if not np.isfinite(p).any() or np.nanmax(p) <= 0:
        return out
    bulk = float(np.nanmedian(p[p > 0.5 * np.nanmax(p)]))
    half = 0.5 * bulk
    k = int(np.flatnonzero(p >= half).max())
    if k == p.size - 1:
        H = float(ds["y_bounds"].values[k, 1]) if "y_bounds" in ds else float(y[k])
    else:
        H = float(y[k] + (p[k] - half) / (p[k] - p[k + 1]) * (y[k + 1] - y[k]))
    out.update(H=H, phi_bulk=bulk)
    n = ds.attrs.get("n_particles") if n_particles is None else n_particles
    bx = ds.attrs.get("box_x") if box_x is None else box_x
    bz = ds.attrs.get("box_z") if box_z is None else box_z
    if n is not None and bx is not None and bz is not None:
        d3 = 1.0
        if "diameter" in ds.coords:
            d3 = float(np.mean(np.asarray(ds["diameter"].values, float) ** 3))
        out["H_from_count"] = float(n) * math.pi / 6 * d3 / (float(bx) * float(bz) * bulk)
    return out


def depth_flag(H: Optional[float]) -> str:
    """'(H = 12 d, study 24 d)' when H differs from the study's depth by more than the tolerance."""
    if H is None or not np.isfinite(H):
        return ""
    ref = STUDY_DEPTH["H"]
    if abs(H - ref) > DEPTH_TOLERANCE * ref:
        return f"(H = {H:.0f} d, study {ref:.0f} d)"
    return ""


# ------------------------------------------------------------------------------ contact set
def contact_set(config: Dict[str, Any], attrs: Dict[str, Any]) -> Dict[str, Any]:
    """The contact set of one run: its config's values, the runner's defaults where it leaves
    a key out (listed in ``defaulted``), dt from the Dataset, and the preset it names."""
    c = config.get("contact", {}) if isinstance(config, dict) else {}
    t = config.get("time", {}) if isinstance(config, dict) else {}
    out: Dict[str, Any] = {"defaulted": []}
    for k, v in CONTACT_DEFAULTS.items():
        if k == "model" and "model" not in c and attrs.get("contact_model"):
            out[k] = str(attrs["contact_model"])
        elif k in c:
            out[k] = c[k]
        else:
            out[k] = v
            out["defaulted"].append(k)
    if "damping" not in c and attrs.get("damping_convention"):
        out["damping"] = str(attrs["damping_convention"])
        out["defaulted"].remove("damping")
    # configs written before the choice existed used the default, the rotation
    out["tangential_history"] = str(c.get("tangential_history", "rotate"))
    out["steps_per_contact"] = t.get("steps_per_contact", TIME_DEFAULTS["steps_per_contact"])
    if "steps_per_contact" not in t:
        out["defaulted"].append("steps_per_contact")
    dt = attrs.get("dt", t.get("dt"))
    out["dt"] = None if dt is None else float(dt)
    preset = config.get("preset") or (config.get("meta") or {}).get("preset") \
        or attrs.get("preset")
    out["preset"] = str(preset) if preset else "custom"
    for k in ("k_n", "gamma_n", "restitution", "gamma_t", "friction", "softening",
              "steps_per_contact"):
        out[k] = float(out[k])
    # k_t left out is the rule k_t = (2/7) k_n of the config's own k_n, not a fixed default
    out["k_t"] = float(c["k_t"]) if c.get("k_t") is not None else 2.0 / 7.0 * out["k_n"]
    out["k_t_rule"] = c.get("k_t") is None
    # a key the damping convention does not read is no default anyone relied on
    unread = "restitution" if out["damping"] == "gamma" else "gamma_n"
    if out["model"] == "hertz_mindlin":
        # Hertz-Mindlin reads its material and a restitution, never k_n or gamma_n
        for k, v in (("youngs_modulus", 1.0e7), ("poisson_ratio", 0.3),
                     ("tangential_damping", 1.0), ("impact_velocity", 1.0)):
            out[k] = float(c.get(k, v))
        unread = ("k_n", "gamma_n")
    out["defaulted"] = [k for k in out["defaulted"] if k not in unread]
    # what the engine compiled, as the contact plug describes it (None for a config this
    # version does not read): the grouping compares these
    out["law"] = law_of(config) if isinstance(config, dict) else None
    # per-species materials and per-pair entries, as the config gives them (described, and
    # compared through ``law``)
    for k in ("materials", "pairs"):
        if c.get(k):
            out[k] = c[k]
    if c.get("materials"):
        out["mixing"] = str(c.get("mixing", "geometric"))
    return out


def pair_material(cs: Dict[str, Any], species: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Restitution and contact time of every species pair and of every species against the
    fixed base, for the linear spring-dashpot F_n = k_n delta - m_eff gamma_n v_n (the engine's
    convention, docs/physics.md): w = sqrt(k_n/m_eff - gamma_n^2/4), t_c = pi/w,
    e = exp(-gamma_n pi/(2 w)); a base contact uses the flowing particle's mass. With a fixed
    gamma_n the restitution falls with the pair's mass; softening s (k_n/s, gamma_n/sqrt(s))
    keeps every e and multiplies every t_c by sqrt(s). Masses are in units of the lightest
    particle (density x diameter^3). Empty for a law other than the linear one."""
    if cs.get("model", "linear") != "linear" or not species:
        return []
    s = cs["softening"]
    k_n = cs["k_n"] / s
    names = [str(sp.get("name", f"species{i}")) for i, sp in enumerate(species)]
    raw = np.array([float(sp.get("density", 1.0)) * float(sp.get("diameter", 1.0)) ** 3
                    for sp in species])
    mass = raw / raw.min()
    pairs = [(f"{names[i]}-{names[j]}", mass[i] * mass[j] / (mass[i] + mass[j]))
             for i in range(len(mass)) for j in range(i, len(mass))]
    pairs += [(f"{names[i]}-base", mass[i]) for i in range(len(mass))]
    out = []
    for name, m_eff in pairs:
        if cs["damping"] == "restitution":
            e = cs["restitution"]
            ln_e = math.log(e)
            g = -2.0 * ln_e * math.sqrt(k_n / m_eff) / math.sqrt(math.pi ** 2 + ln_e ** 2)
        else:
            g = cs["gamma_n"] / math.sqrt(s)
        w2 = k_n / m_eff - g * g / 4.0
        if w2 <= 0:
            out.append({"pair": name, "m_eff": float(m_eff), "restitution": 0.0,
                        "contact_time": float("nan")})
            continue
        w = math.sqrt(w2)
        out.append({"pair": name, "m_eff": float(m_eff),
                    "restitution": math.exp(-g * math.pi / (2.0 * w)),
                    "contact_time": math.pi / w})
    return out


def describe_material(cs: Dict[str, Any], species: Sequence[Dict[str, Any]]) -> str:
    """One line: every pair's restitution (and the shortest contact time) of one species set."""
    rows = pair_material(cs, species)
    if not rows:
        return ""
    dens = ":".join(f"{float(sp.get('density', 1.0)):g}" for sp in species)
    tc = min(r["contact_time"] for r in rows if np.isfinite(r["contact_time"]))
    return (f"densities {dens}: e " + ", ".join(f"{r['pair']} {r['restitution']:.3f}"
                                                for r in rows)
            + f"; shortest contact {tc:.3g}")


def _setting_contacts(doc: Dict[str, Any], setting: Dict[str, Any], base: str):
    """The contact set of a benchmark setting, read from the config of one of its runs."""
    root = doc.get("root") or ""
    root = root if os.path.isabs(root) else os.path.join(base, root)
    for run in setting.get("runs") or []:
        for d in (os.path.join(root, run), os.path.join(root, "in_progress", run)):
            path = os.path.join(d, "config.toml")
            if os.path.exists(path):
                try:
                    with open(path, "rb") as fh:
                        cfg = tomllib.load(fh)
                except (OSError, tomllib.TOMLDecodeError):
                    continue
                return contact_set(cfg, {}), os.path.relpath(path, base)
    return None, None


def error_bound(cs: Dict[str, Any], path: Optional[str] = None) -> Dict[str, Any]:
    """The benchmark's measured error of contact set ``cs`` against the stiff reference.

    Each setting of the benchmark's JSON is identified by the contact set in the config of its
    runs (the JSON's ``root``, relative to the repository holding ``benchmarks/``), compared by
    numbers (:func:`same_contacts`), never by name.  Returns ``{"matched": False, "reason"}``
    when nothing matches.
    """
    path = ERROR_BOUNDS if path is None else path
    if not os.path.exists(path):
        return {"matched": False, "reason": f"{os.path.basename(path)} not found"}
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError) as e:
        return {"matched": False, "reason": f"{os.path.basename(path)} unreadable ({e})"}
    base = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(path))))
    settings = doc.get("settings") or {}
    ref_key = next((k for k, v in settings.items()
                    if "relative_difference" not in (v.get("segregation_rate") or {})), None)
    unreadable = []
    for key, st in settings.items():
        other, where = _setting_contacts(doc, st, base)
        if other is None:
            unreadable.append(key)
            continue
        if not same_contacts(cs, other):
            continue
        ref = settings.get(ref_key, {}) if ref_key else {}
        qs = {}
        for q, name in BOUND_QUANTITIES:
            e, r = st.get(q) or {}, ref.get(q) or {}
            qs[q] = {"name": name, "n": e.get("n"), "reference_n": r.get("n"),
                     "relative_difference": 0.0 if key == ref_key else e.get(
                         "relative_difference"),
                     "within_reference_spread": True if key == ref_key else e.get(
                         "within_reference_spread"),
                     "reference_mean": r.get("mean"), "reference_std": r.get("std")}
        return {"matched": True, "setting": key, "label": st.get("label"),
                "is_reference": key == ref_key, "replicates": st.get("replicates"),
                "reference_replicates": ref.get("replicates"), "scene": doc.get("scene"),
                "identified_by": where, "quantities": qs,
                "source": os.path.relpath(path, base)}
    reason = "no measured error bound for this contact set"
    if unreadable:
        reason += (f" (settings {', '.join(unreadable)} of the benchmark have no readable run "
                   "config to compare with)")
    return {"matched": False, "reason": reason}


def describe_bound(b: Dict[str, Any]) -> str:
    if not b.get("matched"):
        return b.get("reason") or "no measured error bound for this contact set"
    head = (f"measured by benchmarks/segregation_error.py as setting '{b['setting']}' "
            f"({b['label']}; {b['replicates']} replicate(s) against the stiff reference's "
            f"{b['reference_replicates']}; scene: {b['scene']})")
    if b["is_reference"]:
        return head + ": this is the reference contact set itself"
    parts = []
    for q in b["quantities"].values():
        rd = q["relative_difference"]
        if rd is None:
            parts.append(f"{q['name']}: not measured")
            continue
        within = q["within_reference_spread"]
        parts.append(f"{q['name']} {100 * rd:+.1f} % ({q['n']} vs {q['reference_n']} "
                     f"replicates, {'within' if within else 'outside'} the reference's "
                     "replicate spread)")
    return head + ": " + "; ".join(parts)


# ------------------------------------------------------------------------------------ marks
def seed_spread(replicates: Sequence[float] = ()) -> Tuple[Optional[float], str]:
    """The seed-to-seed standard deviation of a cell's replicate values (>= 2 of them), or
    (None, 'none')."""
    reps = [float(v) for v in replicates if v is not None and np.isfinite(v)]
    if len(reps) >= 2:
        return float(np.std(reps, ddof=1)), f"replicate std (n = {len(reps)})"
    return None, "none"


def spread_of(stderr: Optional[float], replicates: Sequence[float] = ()) -> Tuple[
        Optional[float], str]:
    """s_ours without a borrowed spread: the replicates' standard deviation (>= 2 of them),
    never smaller than the fit's standard error; (None, 'none') when neither is known."""
    seed, src = seed_spread(replicates)
    se = float(stderr) if stderr is not None and np.isfinite(stderr) else None
    if seed is None:
        return (se, "standard error") if se is not None else (None, "none")
    if se is not None and se > seed:
        return se, f"standard error (above the {src})"
    return seed, src


def published_spread(ours: Optional[float], published: float, seed: Optional[float],
                     rounding: Optional[float]) -> Tuple[Optional[float], str]:
    """s_pub (MARK_RULE): the larger of the printed value's rounding and the study's own seed
    noise, our seed spread relative to max(|ours|, |published|) times |published|."""
    noise = None
    if seed is not None and ours is not None and np.isfinite(ours):
        scale = max(abs(float(ours)), abs(float(published)))
        if scale > 0:
            noise = float(seed) / scale * abs(float(published))
    if rounding is None and noise is None:
        return None, "none"
    if noise is None or (rounding is not None and rounding >= noise):
        return float(rounding), "rounding"
    return noise, "seed noise"


def mark(ours: Optional[float], published: Optional[float], spread: Optional[float],
         spread_source: str = "", flag: str = "", missing: str = "not run",
         published_spread: Optional[float] = None, published_source: str = "",
         counted: bool = True) -> Optional[Dict[str, Any]]:
    """The mark of one comparison (see MARK_RULE); None when there is no published value.
    ``spread`` is s_ours, ``published_spread`` s_pub; ``counted`` False for an input or a value
    derived from other published ones (shown, left out of the counts)."""
    if published is None:
        return None
    if ours is None or not np.isfinite(ours):
        return {"mark": missing, "text": missing, "counted": counted}
    diff = ours - published
    x = 100.0 * diff / published if published != 0 else None
    parts = [v for v in (spread, published_spread) if v is not None]
    sigma = math.sqrt(sum(v * v for v in parts)) if parts else None
    y = None if sigma is None or published == 0 else 100.0 * sigma / abs(published)
    # a hair of slack so that a value exactly 2 sigma away is not decided by rounding
    ok = diff == 0 if sigma is None else abs(diff) <= 2.0 * sigma * (1 + 1e-9)
    if ok:
        text = "reproduced"
    else:
        if x is None:
            xs = f"{diff:+.3g} (published 0)"
        else:  # below 1 % two figures, so that a tiny spread never reads "differs by -0 %"
            xs = f"{x:+.0f} %" if abs(x) >= 1 else f"{x:+.2g} %"
        ys = "spread unknown" if y is None else f"spread {_pct(y)} %"
        if y is not None and spread_source.startswith("borrowed"):
            ys += ", borrowed"
        text = f"differs by {xs} ({ys})"
    if not counted:
        text += " [not counted]"
    if flag:
        text += " " + flag
    return {"mark": "reproduced" if ok else "differs", "text": text, "ours": float(ours),
            "published": float(published), "x_pct": x, "y_pct": y, "sigma": sigma,
            "spread": spread, "spread_source": spread_source,
            "published_spread": published_spread, "published_source": published_source,
            "counted": counted, "depth_flag": flag or None}


def _pct(v: float) -> str:
    if abs(v) < 0.1:
        return f"{v:.2g}"
    return f"{v:.1f}" if abs(v) < 10 else f"{v:.0f}"


#: Per table: (our column, published column, mark column, compare magnitudes).
MARK_SPECS = {
    "timescale": [("tau", "tau_published", "tau_mark", False)],
    "segregation_length": [("S_D_light", "pub_light", "mark_light", True),
                           ("S_D_heavy", "pub_heavy", "mark_heavy", True),
                           ("S_D_mean", "pub_mean", "mark_mean", True)],
    "c_d": [("c_d", "c_d_published", "c_d_mark", False)],
    "quadratic": [(k, f"pub_{k}", f"mark_{k}", False) for k in ("A_LH", "B_LH", "A_HL", "B_HL")],
    "diffusivity": [("D_avg", "D_published", "D_mark", False),
                    ("b", "b_published", "b_mark", False)],
    "rmsd": [("quadratic", "quadratic_published", "quadratic_mark", False),
             ("quadratic_own", "quadratic_own_published", "quadratic_own_mark", False)],
}


def is_counted(table: str, row: Dict[str, Any], col: str) -> bool:
    """False for a mark shown but left out of the counts (MARK_RULE): an input of the study
    (b) or a value it derives from other published values (C_D from Table 2, the mixture tau,
    Table 2's mean), which would count one gap twice."""
    if table == "c_d" or (table == "diffusivity" and col in ("b", "b_short")):
        return False
    if table == "timescale" and row.get("species") == "mixture":
        return False
    return not (table == "segregation_length" and col == "S_D_mean")


#: A mark that differs reads "differs, explained by X" only where the same rule reproduces the
#: published value with a measured switch of this repository: (table, column) -> (the
#: switched column, X).
EXPLAINERS = {
    ("diffusivity", "D_avg"): ("D_avg_short", "D_avg from the MSD at lags <= 1 (column "
                                              "D_avg_short; the study does not state its lag)"),
}

#: Marks of sensitivity columns: filled like MARK_SPECS, left out of the coverage counts (they
#: show what another analysis choice would give, not a second comparison of the same value).
SENSITIVITY_SPECS = {
    "diffusivity": [("D_avg_short", "D_published", "D_short_mark", False),
                    ("b_short", "b_published", "b_short_mark", False)],
}


def _all_specs():
    for key in dict.fromkeys([*MARK_SPECS, *SENSITIVITY_SPECS]):
        yield key, MARK_SPECS.get(key, []) + SENSITIVITY_SPECS.get(key, [])


#: The columns that identify a row across replicate analyses. An RMSD row also needs the same
#: in/out-of-sample labels: a seed analysed alone fits the empirical laws on its own composition
#: (in sample) where the full analysis leaves it out, and the two RMSDs are not replicates.
ROW_KEYS = {"timescale": ("group", "species"), "segregation_length": ("family", "scope", "t_f"),
            "c_d": ("theta", "arrangement", "t_f", "compositions"), "quadratic": ("family", "scope", "mode"),
            "diffusivity": ("group",), "rmsd": ("group", "species", "sample")}

_NOT_RUN = ("no run", "no binary runs", "no pooled binary runs", "C_D needs S_D at >= 2",
            "no mixture runs")


def _num(cell) -> Tuple[Optional[float], Optional[float]]:
    if cell is None:
        return None, None
    if isinstance(cell, dict):
        return cell.get("value"), cell.get("stderr")
    try:
        return float(cell), None
    except (TypeError, ValueError):
        return None, None


def row_key(table: str, row: Dict[str, Any]) -> Tuple:
    return tuple(str(row.get(k)) for k in ROW_KEYS[table])


def replicate_values(replicate_tables: Iterable[Dict[str, Any]]) -> Dict[Tuple, List[float]]:
    """(table, row key, column) -> the values of that cell in each replicate analysis."""
    out: Dict[Tuple, List[float]] = {}
    for tables in replicate_tables:
        for key, specs in _all_specs():
            T = tables.get(key)
            if T is None:
                continue
            for row in T.rows:
                for col, *_ in specs:
                    v, _ = _num(row.get(col))
                    if v is not None:
                        out.setdefault((key, row_key(key, row), col), []).append(float(v))
    return out


def apply_marks(tables: Dict[str, Any], depth_of_row, replicates: Optional[Dict] = None,
                borrowed=None) -> None:
    """Fill the mark columns of every table (rule: MARK_RULE).

    ``depth_of_row(table key, row)`` gives the measured depth H of the runs behind a row;
    ``replicates`` the output of :func:`replicate_values`; ``borrowed(table key, row, column)``,
    optional, a (seed spread, source) for a cell without replicates of its own, or None (the
    source should start with "borrowed").
    """
    replicates = replicates or {}
    for key, specs in _all_specs():
        T = tables.get(key)
        if T is None:
            continue
        mcol_of = {col: mcol for col, _, mcol, _ in specs}
        for row in T.rows:
            notes = str(row.get("notes") or "")
            reason = notes[len(NA) + 2:] if notes.startswith(NA) else ""
            missing = "not run" if reason.startswith(_NOT_RUN) else "not measured"
            flag = None
            for col, pcol, mcol, magnitude in specs:
                pub = row.get(pcol)
                if pub is None:
                    row[mcol] = None
                    continue
                v, se = _num(row.get(col))
                reps = replicates.get((key, row_key(key, row), col), [])
                if magnitude:
                    v = None if v is None else abs(v)
                    reps = [abs(r) for r in reps]
                seed, src = seed_spread(reps)
                if seed is None and borrowed is not None:
                    seed, src = borrowed(key, row, col) or (None, "none")
                spread, s_src = spread_of(se, [])
                if seed is not None and (spread is None or seed >= spread):
                    spread, s_src = seed, src
                elif seed is not None:
                    s_src = f"standard error (above the {src})"
                s_pub, p_src = published_spread(v, float(pub), seed, rounding_spread(key, col))
                if flag is None:
                    flag = depth_flag(depth_of_row(key, row))
                row[mcol] = mark(v, float(pub), spread, s_src, flag, missing=missing,
                                 published_spread=s_pub, published_source=p_src,
                                 counted=is_counted(key, row, col))
            for (tkey, col), (alt, what) in EXPLAINERS.items():
                if tkey == key:
                    explain(row.get(mcol_of.get(col, "")), row.get(mcol_of.get(alt, "")), what)


def explain(m: Optional[Dict[str, Any]], switched: Optional[Dict[str, Any]], what: str) -> bool:
    """Mark ``m`` "differs, explained by WHAT" when it differs and ``switched``, the same
    comparison with the measured switch WHAT, is reproduced under the same rule."""
    if not (m and switched and m["mark"] == "differs" and switched["mark"] == "reproduced"):
        return False
    m["mark"] = "differs, explained"
    m["explained_by"] = what
    m["text"] = m["text"].replace(")", f"), explained by {what}", 1)
    return True


def case_of_group(g) -> Tuple:
    """A group as a case of COVERAGE: (rho, f_L, theta, start), or for N species (ratio label,
    fractions, theta, start)."""
    if g.binary:
        return (float(g.ratio), round(g.f_light, 6), float(g.theta), g.arrangement)
    return (g.ratio, tuple(round(x, 4) for x in g.composition), float(g.theta), g.arrangement)


def norm_case(c) -> Tuple:
    """A COVERAGE case rounded as :func:`case_of_group` rounds a group's, so that the two
    compare equal."""
    if isinstance(c[1], tuple):
        return (c[0], tuple(round(x, 4) for x in c[1]), float(c[2]), c[3])
    return (float(c[0]), round(float(c[1]), 6), float(c[2]), c[3])


def _item_columns(spec):
    """The MARK_SPECS columns an item's (table, which) counts: the RMSD table holds two of the
    study's comparisons, the averaged parameters' (Fig. 10) and each composition's own."""
    key, which = spec
    cols = MARK_SPECS[key]
    if key == "rmsd" and which == "averaged":
        return [c for c in cols if c[0] == "quadratic"]
    if key == "rmsd" and which == "own":
        return [c for c in cols if c[0] == "quadratic_own"]
    return cols


def _item_rows(tables: Dict[str, Any], spec) -> List[Dict[str, Any]]:
    key, which = spec
    T = tables.get(key)
    if T is None:
        return []
    rows = T.rows
    if key == "quadratic":
        pooled = lambda r: str(r.get("scope") or "").startswith("pooled")
        rows = [r for r in rows if (pooled(r) if which == "pooled" else not pooled(r))]
    return rows


def coverage(tables: Dict[str, Any], groups,
             drawn: Sequence[Tuple[str, Sequence[Tuple]]]) -> List[Dict[str, Any]]:
    """One entry per table and figure of the study: what it needs and its status.

    ``drawn``: (file name, cases it was drawn from) of every figure the report made.
    """
    have = {case_of_group(g) for g in groups}
    out = []
    for item in COVERAGE:
        cases = [norm_case(c) for c in item["cases"]]
        run = [c for c in cases if c in have]
        counts = {"reproduced": 0, "differs, explained": 0, "differs": 0, "not run": 0,
                  "not measured": 0, "not counted": 0}
        for spec in item.get("marks", []):
            for row in _item_rows(tables, spec):
                for *_, mcol, _m in _item_columns(spec):
                    m = row.get(mcol)
                    if not m:
                        continue
                    if m.get("counted", True):
                        counts[m["mark"]] += 1
                    elif m["mark"] not in ("not run", "not measured"):
                        # an input or derived value not run is no comparison shown either
                        counts["not counted"] += 1
        judged = counts["reproduced"] + counts["differs"] + counts["differs, explained"]
        k, n = len(run), len(cases)
        wanted = set(cases)
        drew = [name for name, made in drawn
                if any(name.startswith(p) for p in item.get("drawn", []))
                and any(norm_case(c) in wanted for c in made)]
        if k == 0:
            status = "not run"
        elif "marks" in item:
            if judged == 0:
                status = f"partial ({k} of {n} cases run); no value compared"
            elif k < n:
                status = (f"partial ({k} of {n} cases run); {counts['reproduced']} of {judged} "
                          "independent values reproduced")
            elif counts["differs"] + counts["differs, explained"] == 0:
                status = f"reproduced ({judged} independent values)"
            else:
                status = (f"differs: of {judged} independent values {counts['reproduced']} "
                          f"reproduced, {counts['differs, explained']} differ explained, "
                          f"{counts['differs']} differ")
            if counts["not counted"]:
                status += f" ({counts['not counted']} more shown, not counted)"
            if item.get("drawn"):
                status += "; figure " + ("drawn" if drew else "not drawn")
        elif item.get("drawn"):
            status = ("drawn" if drew else "not drawn") + (
                f" ({k} of {n} cases run)" if k < n else "")
        else:
            status = (f"not drawn ({k} of {n} cases run; the report has no figure of this "
                      "content)")
        out.append({"item": item["item"], "what": item["what"],
                    "needs": _describe_cases(cases), "cases_run": k, "cases": n,
                    "marks": counts, "status": status})
    return out


def _describe_cases(cases: List[Tuple]) -> str:
    by: Dict[Tuple, List] = {}
    for c in cases:
        by.setdefault((c[0], c[2], c[3]), []).append(c[1])
    parts = []
    for (rho, theta, start), comps in by.items():
        if isinstance(comps[0], tuple):
            cs = "; ".join("(" + ", ".join(f"{x:.2g}" for x in c) + ")" for c in comps)
            parts.append(f"rho {rho}, f = {cs}, theta {theta:g}, {start}")
        else:
            parts.append(f"rho {rho:g}, f_L = {', '.join(f'{x:g}' for x in comps)}, "
                         f"theta {theta:g}, {start}")
    return "; ".join(parts)
