"""The report's header: each run's row of the runs table, and the depth, box, particle count
and contact sets of the runs with the measured error bound of each contact set (its data for
tables.json and its lines of report.md)."""
from __future__ import annotations

from typing import Any, Dict, List, Optional

import numpy as np

from .published import STUDY_DEPTH
from .discovery import Run, nested_get
from .tables import finite_or_none
from .contacts import describe_contacts, same_contacts
from .marks import contact_set, depth_flag, describe_bound, describe_material, error_bound, \
    pair_material


def run_row(r: Run, group_label: str) -> Dict[str, Any]:
    """One run's row of the runs table: state, steady time, fidelity settings, record, wall
    time and code revision."""
    c = r.config
    box = None
    bx, bz = nested_get(c, "scene", "box_x"), nested_get(c, "scene", "box_z")
    if bx is None:
        bx, bz = r.ds.attrs.get("box_x"), r.ds.attrs.get("box_z")
    if bx is not None:
        box = f"{float(bx):g} x {float(bz):g}"
    dt = r.ds.attrs.get("dt")
    st = r.status or {}
    t = r.ds["time"].values
    return {"run": r.name, "group": group_label, "state": st.get("state"),
            "steady_state_time": finite_or_none(st.get("steady_state_time")),
            "flow_regime": st.get("flow_regime"),
            "k_n": finite_or_none(nested_get(c, "contact", "k_n")),
            "damping": nested_get(c, "contact", "damping",
                                  default=r.ds.attrs.get("damping_convention")),
            "dt": finite_or_none(dt) if dt is not None else None, "box": box,
            "n_particles": nested_get(c, "scene", "n_particles",
                                      default=r.ds.attrs.get("n_particles")),
            "duration": finite_or_none(nested_get(c, "time", "duration")),
            "window": finite_or_none(nested_get(c, "sampling", "window")),
            "t_last": float(t[-1]) if t.size else None, "windows": int(t.size),
            "arch": r.ds.attrs.get("arch"),
            "wall_time_s": finite_or_none(st.get("wall_time")),
            "revision": _revision(r.ds.attrs),
            "notes": "; ".join(r.notes)}


def _revision(attrs) -> Optional[str]:
    """The code that produced a run: short commits, and where a resumed run changed revision."""
    def short(rev):
        rev = str(rev)
        return rev[:7] + ("-dirty" if rev.endswith("-dirty") else "")
    hist = attrs.get("git_revision_history")
    if hist:
        parts = [p.strip().split(" from window ") for p in str(hist).split(";") if p.strip()]
        return ", ".join(f"{short(p[0])} (windows {p[1]}..)" if len(p) == 2 else short(p[0])
                         for p in parts)
    rev = attrs.get("git_revision")
    return None if rev is None else short(rev)


def run_scene(r: Run) -> Dict[str, Any]:
    """Box and particle count of a run: its config's, else its Dataset's (as the runs table)."""
    return {k: nested_get(r.config, "scene", k, default=r.ds.attrs.get(k))
            for k in ("n_particles", "box_x", "box_z")}



def _species_of(r: Run) -> List[Dict[str, Any]]:
    """A run's species (name, density, diameter): its config's, else its Dataset's."""
    cfg = nested_get(r.config, "scene", "species", default=None) or []
    if len(cfg) == len(r.species):
        return [{"name": str(sp.get("name", n)), "density": float(sp.get("density", 1.0)),
                 "diameter": float(sp.get("diameter", 1.0))} for sp, n in zip(cfg, r.species)]
    return [{"name": n, "density": float(rho), "diameter": 1.0}
            for n, rho in zip(r.species, r.densities)]


def build_header(runs: List[Run], depth: Dict[int, Dict[str, float]],
                 error_bounds: Optional[str]) -> Dict[str, Any]:
    """Depth, box, particle count and contact set(s) of the runs, with the measured error
    bound of each contact set."""
    per_run = [{"run": r.name, **depth[id(r)]} for r in runs]
    H = np.array([d["H"] for d in per_run], float)
    Hn = np.array([d["H_from_count"] for d in per_run], float)
    ok = np.isfinite(H)
    H_mean = float(np.mean(H[ok])) if ok.any() else None
    scenes = [run_scene(r) for r in runs]
    boxes = sorted({"n/a" if sc["box_x"] is None else
                    f"{float(sc['box_x']):g} x {float(sc['box_z']):g}" for sc in scenes})
    counts = sorted({str(sc["n_particles"]) for sc in scenes})
    sets: List[Dict[str, Any]] = []
    for r in runs:
        cs = contact_set(r.config, r.ds.attrs)
        species = _species_of(r)
        for entry in sets:
            if same_contacts(entry["contacts"], cs):
                entry["runs"].append(r.name)
                if cs["dt"] is not None:
                    entry["dt"].add(float(f"{cs['dt']:.4g}"))
                break
        else:
            entry = {"contacts": cs, "runs": [r.name], "species_sets": [],
                     "dt": {float(f"{cs['dt']:.4g}")} if cs["dt"] is not None else set()}
            sets.append(entry)
        if species not in entry["species_sets"]:
            entry["species_sets"].append(species)
    for entry in sets:
        entry["dt"] = sorted(entry["dt"])
        entry["description"] = describe_contacts(entry["contacts"])
        # the material each run actually had: every pair's restitution follows from the
        # contact set and the pair's masses, so it is stated per species set
        entry["species_sets"].sort(key=lambda sp: (len(sp), [x["density"] for x in sp]))
        entry["material"] = [{"species": sp, "pairs": pair_material(entry["contacts"], sp),
                              "text": describe_material(entry["contacts"], sp)}
                             for sp in entry["species_sets"]]
        entry["error_bound"] = error_bound(entry["contacts"], error_bounds)
        entry["error_bound_text"] = describe_bound(entry["error_bound"])
    flags = sorted({depth_flag(float(h)) for h in H[ok]} - {""})
    return {"depth": {"measure": ("height where the last window's total packing fraction "
                                  "falls to half its bulk value (median of the strips denser "
                                  "than half the densest), interpolated between strip centres"),
                      "check": "n_particles pi d^3/6 / (box_x box_z phi_bulk)",
                      "per_run": per_run, "H_mean": H_mean,
                      "H_min": float(np.min(H[ok])) if ok.any() else None,
                      "H_max": float(np.max(H[ok])) if ok.any() else None,
                      "H_from_count_min": float(np.nanmin(Hn)) if np.isfinite(Hn).any() else None,
                      "H_from_count_max": float(np.nanmax(Hn)) if np.isfinite(Hn).any() else None},
            "study_depth": STUDY_DEPTH, "depth_flags": flags, "box": boxes,
            "n_particles": counts, "contact_sets": sets}



def header_markdown(h: Dict[str, Any]) -> List[str]:
    """The header section of report.md, from :func:`build_header`'s facts."""
    d = h["depth"]
    sd = h["study_depth"]
    rng = lambda a, b: "n/a" if a is None else (f"{a:.1f}" if abs(a - b) < 0.05
                                                else f"{a:.1f}-{b:.1f}")
    md = ["## Header", ""]
    md.append(f"- **Flowing-layer depth H = {rng(d['H_min'], d['H_max'])} d**, measured on each "
              f"run's Dataset: the {d['measure']} (check by count, {d['check']}: "
              f"{rng(d['H_from_count_min'], d['H_from_count_max'])} d; it counts the particles "
              "between the base's bumps as layer).")
    ratio = "" if d["H_mean"] is None else f" ours is {d['H_mean'] / sd['H']:.2f} of it"
    flag = ("; every comparison below carries the flag " + ", ".join(
        f"\"{f}\"" for f in h["depth_flags"]) + ", since S_D ~ delta-rho/(mu P) depends on "
            "the depth through the pressure P" if h["depth_flags"]
            else "; within 20 %: no depth flag")
    md.append(f"- **Study's depth: H ~ {sd['H']:g} d** ({sd['n_particles']:,} particles in "
              .replace(",", " ") + f"{sd['box_x']:g} d x {sd['box_z']:g} d):{ratio}{flag}.")
    md.append(f"- Box {', '.join(h['box'])} d; {', '.join(h['n_particles'])} flowing particles.")
    for i, cs in enumerate(h["contact_sets"], 1):
        tag = f" {i}" if len(h["contact_sets"]) > 1 else ""
        dt = ", ".join(f"{x:.4g}" for x in cs["dt"]) or "n/a"
        desc = cs["description"]
        if len(cs["dt"]) > 1:  # dt = t_c/steps_per_contact follows each run's lightest pair
            desc = desc.replace(", dt ", ", dt (first run) ") + f"; dt over its runs: {dt}"
        md.append(f"- **Contact set{tag}** ({len(cs['runs'])} run(s)"
                  + (": " + ", ".join(cs["runs"]) if len(h["contact_sets"]) > 1 else "")
                  + f"): {desc}.")
        mats = [m["text"] for m in cs.get("material", []) if m["text"]]
        if mats:
            md.append(f"  - **Restitution per pair{tag}** (the contact set at each run's "
                      "masses; -m_eff gamma_n v_n damping: heavier pairs restitute less; a "
                      "base contact uses the flowing particle's mass):")
            md.extend(f"    - {m}." for m in mats)
        md.append(f"  - **Measured error bound{tag}**: {cs['error_bound_text']}.")
    md.append(f"- Replicates: {h['replicates']}.")
    return md
