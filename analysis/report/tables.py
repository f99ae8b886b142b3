"""The report's tables: one builder per table, and the formatting of their cells."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..continuum import MODELS
from .published import (NA, PUBLISHED, published_quadratic, published_rmsd, published_sd,
                        published_timescale, study_compositions)
from .discovery import Group, family_label, scope_label
from .analyses import SHORT_MSD_LAG, Options
from .segregation_fits import widest_per_family


@dataclass
class Table:
    key: str
    title: str
    columns: List[Tuple[str, str]]
    rows: List[Dict[str, Any]] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)
    figures: List[str] = field(default_factory=list)
    calibration: Dict[str, Any] = field(default_factory=dict)  # e.g. the drag c a table used

    def unavailable(self, reason: str, **cells) -> None:
        """A row saying what is missing and why (the table stays in the report)."""
        row = {c: cells.get(c) for c, _ in self.columns}
        row["notes"] = f"{NA}: {reason}"
        self.rows.append(row)



def _val(v, se=None) -> Optional[Dict[str, Optional[float]]]:
    if v is None:
        return None
    return {"value": finite_or_none(v), "stderr": finite_or_none(se)}



def finite_or_none(v):
    """``float(v)``, or None for None, nan and inf (tables.json holds no nan)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None



def _fmt_num(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.3e}"
    if a >= 100:
        return f"{v:.0f}"
    return f"{v:.4g}"



def format_cell(cell) -> str:
    """A table cell as report.md prints it: value ± standard error to the error's digits, a
    mark's text, n/a for a missing value."""
    if cell is None:
        return "n/a"
    if isinstance(cell, dict) and "mark" in cell:
        return str(cell["text"]).replace("|", "\\|")
    if isinstance(cell, dict) and "value" in cell:
        v, se = cell["value"], cell.get("stderr")
        if v is None:
            return "n/a"
        if se is None or not math.isfinite(se):
            return _fmt_num(v)
        if se == 0:
            return f"{_fmt_num(v)} ± 0"
        if abs(se) < 1e-6 * max(abs(v), 1e-300):
            return f"{_fmt_num(v)} ± {se:.1e}"
        digits = max(0, 1 - int(math.floor(math.log10(abs(se)))))
        if abs(v) < 1e-3 and abs(se) < 1e-3:
            return f"{v:.2e} ± {se:.1e}"
        return f"{v:.{digits}f} ± {se:.{digits}f}"
    if isinstance(cell, float):
        return _fmt_num(cell) if math.isfinite(cell) else "n/a"
    if isinstance(cell, (list, tuple)):
        return ", ".join(format_cell(c) for c in cell)
    return str(cell).replace("|", "\\|").replace("\n", " ")



def _dropped_summary(dropped: List[Dict[str, Any]]) -> str:
    """One line naming the bins the floor of the diffusional correction emptied or thinned."""
    if not dropped:
        return ""
    n = sum(d["dropped"] for d in dropped)
    parts = [f"{d['species']} f_j {d['bin'][0]:.2f}-{d['bin'][1]:.2f}: {d['dropped']} of "
             f"{d['dropped'] + d['kept']}" + (" (emptied)" if d["kept"] == 0 else "")
             for d in dropped]
    return (f"floor dropped {n} sample(s) (fewer than min_particles of the species in the "
            f"strip): " + ", ".join(parts))



def table_timescale(groups: List[Group], opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("timescale", "Segregation time scales (centre-of-mass fits)",
              [("group", "group"), ("species", "species"), ("tau", "tau [sqrt(d/g)]"),
               ("tau_published", "tau, study"), ("tau_mark", "tau vs study"),
               ("t0", "t0 (dilation)"),
               ("y0", "y at fit start [d]"),
               ("y_inf", "y_inf [d]"), ("tau_separation", "tau of y_L - y_H"),
               ("dilation", "bed rise [d], tau_dil"), ("fit_range", "fit range"),
               ("notes", "notes")])
    how = ("the first window after 3 dilation time scales of the mixture centre of mass "
           "y_mix = sum_i f_i y_i (95 % of the bed's dilation done; ± from half a window and "
           "tau_dil)" if opts.dilation == "mixture-plateau" else
           "the maximum of the sinking species' centre of mass (± half a window)")
    T.notes.append("Fit y(t) = y0 + (y_inf - y0)(1 - exp(-(t - t_s)/tau)) for t >= t_s; t0 is "
                   + how + ", and the fit start t_s steps from t0 by one window until tau is "
                   "stable (the exponential is memoryless). Mixture tau = mean of the species "
                   "(the study's definition). ± is the least-squares standard error.")
    T.notes.append("Why tau_L and tau_H can differ: for equal sizes sum_i f_i y_i = y_mix, so "
                   "with a bed of constant height both species relax with the one tau of the "
                   "separation y_L - y_H; they differ only through the motion of y_mix during "
                   "the fit. A bed still dilating after the tilt (rise and tau_dil in the "
                   "table) adds a fast rise to both species: the light one looks faster, the "
                   "heavy one slower (tau_L < tau_H when the fit starts before the dilation is "
                   "done). The study's tau_L > tau_H needs a bed that sinks during its fit.")
    T.notes.append("Study: " + PUBLISHED["timescale"]["where"] + ".")
    covered = set()
    for g in groups:
        pub = published_timescale(g)
        if pub:
            covered.add(round(g.f_light, 6))
        if g.tau_fit is None:
            T.unavailable(g.tau_reason or "no fit", group=g.label, species="mixture",
                          tau_published=pub.get("mixture"))
            continue
        fit = g.tau_fit
        t0 = _val(*g.t0)
        note = "; ".join(g.notes + g.steady["flags"]) if g.steady else "; ".join(g.notes)
        fr = fit.attrs.get("fit_range", "")
        try:
            lo, hi = (float(x) for x in str(fr).split(".."))
            fr = f"{lo:.4g}..{hi:.4g}"
        except ValueError:
            pass
        for s in g.species:
            p = fit.sel(species=s)
            T.rows.append({"group": g.label, "species": s, "tau": _val(p["tau"], p["tau_stderr"]),
                           "tau_published": pub.get(s), "t0": t0,
                           "y0": _val(p["y0"], p["y0_stderr"]),
                           "y_inf": _val(p["y_inf"], p["y_inf_stderr"]),
                           "fit_range": fr, "notes": note})
        sep = g.tau_separation
        dil = g.dilation
        T.rows.append({"group": g.label, "species": "mixture",
                       "tau": _val(fit["tau_mixture"], fit["tau_mixture_stderr"]),
                       "tau_published": pub.get("mixture"), "t0": t0, "y0": None,
                       "y_inf": None,
                       "tau_separation": None if sep is None else _val(
                           sep["tau"].values[0], sep["tau_stderr"].values[0]),
                       "dilation": None if dil is None else [
                           _val(dil["dilation_rise"], dil["dilation_rise_stderr"]),
                           _val(dil["dilation_timescale"], dil["dilation_timescale_stderr"])],
                       "fit_range": fr, "notes": note})
    P = PUBLISHED["timescale"]
    for row in P["rows"]:
        if round(row["f_L"], 6) not in covered:
            T.unavailable(f"no run at rho = {P['rho']:g}, f_L = {row['f_L']:g}, "
                          f"theta = {P['theta']:g}, {P['arrangement']}",
                          group=f"rho=3 f_L={row['f_L']:g} theta=25 mixed", species="mixture",
                          tau_published=0.5 * (row["light"] + row["heavy"]))
    if not T.rows:
        T.unavailable("no mixture runs")
    return T



def table_segregation_length(sd: Dict, groups: List[Group],
                             opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("segregation_length", "Segregation length scale S_D against the observation time "
              "t0 <= t <= t_f (linear model, no diffusional correction)",
              [("family", "rho, theta, start"), ("scope", "compositions"), ("t_f", "t_f [tau]"),
               ("S_D_light", "S_D,L [d]"), ("S_D_heavy", "S_D,H [d]"),
               ("S_D_mean", "mean abs S_D [d]"), ("pub_light", "study abs S_D,L"),
               ("pub_heavy", "study abs S_D,H"), ("pub_mean", "study mean"),
               ("mark_light", "S_D,L vs study"), ("mark_heavy", "S_D,H vs study"),
               ("mark_mean", "mean vs study"), ("n_samples", "samples"), ("notes", "notes")])
    T.notes.append("v_seg,i = v_i - v_mix scaled by the local shear rate, pooled over the "
                   "listed compositions, averaged in bins of f_j of width 0.02 and fitted by a "
                   "line through the origin (per species); tau and t0 of each composition from "
                   "its own centre-of-mass fit. ± is the HC1 standard error of the slope. "
                   f"Shear rate by {opts.derivative} differences"
                   + (" (at the strip centres, where v_seg is)." if opts.derivative == "central"
                      else " (the study's: they belong half a strip above v_seg)."))
    T.notes.append("Study: " + PUBLISHED["segregation_length"]["where"] + ".")
    have_pub = False
    best = widest_per_family(sd)
    own: Dict[Tuple, List[Dict]] = {}  # family -> its single-composition entries' by_tf
    for entry in sd.values():
        if len(entry["groups"]) == 1:
            own.setdefault(entry["family"], []).append(entry["by_tf"])
    for key, entry in sd.items():
        fam, unit = entry["family"], entry["groups"]
        # The study's Table 2 pools compositions: compare only the widest pooling.
        pub = published_sd(fam) if best.get(fam) is entry else {}
        have_pub |= bool(pub)
        for tf, r in entry["by_tf"].items():
            p = pub.get(tf, {})
            base = {"family": family_label(fam), "scope": scope_label(unit), "t_f": tf,
                    "pub_light": p.get("light"), "pub_heavy": p.get("heavy"),
                    "pub_mean": p.get("mean")}
            if "reason" in r:
                T.unavailable(r["reason"], **base)
                continue
            L, Hh = unit[0].light, unit[0].heavy
            notes = list(r["notes"])
            if len(unit) > 1:
                notes += _outside_own_range(r, [o[tf] for o in own.get(fam, [])
                                                if "S" in o.get(tf, {})], (L, Hh))
            T.rows.append({**base, "S_D_light": _val(r["S"][L], r["se"][L]),
                           "S_D_heavy": _val(r["S"][Hh], r["se"][Hh]),
                           "S_D_mean": _val(r["mean"], r["mean_se"]),
                           "n_samples": r["n_samples"], "notes": "; ".join(notes)})
    if not have_pub:
        P = PUBLISHED["segregation_length"]
        for row in P["rows"]:
            T.unavailable("no binary runs at rho = 3, theta = 25, mixed",
                          family="rho=3 theta=25 mixed", scope="pooled 0.2,0.4,0.5,0.6,0.8",
                          t_f=row["t_f"], pub_light=row["light"], pub_heavy=row["heavy"],
                          pub_mean=row["mean"])
    if not any(g.binary for g in groups):
        T.notes.append("No binary runs: S_D is defined here for binary mixtures only.")
    return T



def _outside_own_range(pooled: Dict, own: List[Dict], species) -> List[str]:
    """Notes for a pooled S_D outside the range of its compositions' own: with one proportional
    law per composition the pooled slope would lie between them, so it says that v_seg/shear
    rate at a given f_j differs between compositions (the pool's high-f_j bins come from other
    compositions than its low-f_j bins)."""
    if len(own) < 2:
        return []
    out = []
    for s in species:
        vals = [abs(o["S"][s]) for o in own]
        v = abs(pooled["S"][s])
        if v > max(vals) or v < min(vals):
            out.append(f"|S_D| of {s} pooled ({v:.3g}) is {'above' if v > max(vals) else 'below'}"
                       f" every composition's own ({min(vals):.3g}..{max(vals):.3g}): "
                       "v_seg/shear_rate at one f_j differs between compositions, and the "
                       "pool's bins at high and low f_j come from different ones")
    return out


#: The compositions cell of the C_D rows fitted to each ratio's pooled S_D (the study's C_D).
POOLED_PER_RATIO = "each ratio's, pooled"


def table_cd(cd: Dict) -> Table:
    T = Table("c_d", "C_D in S_D(i,j)/d = C_D ln(rho_j/rho_i), across density ratios",
              [("theta", "theta"), ("arrangement", "start"), ("t_f", "t_f [tau]"),
               ("compositions", "compositions"),
               ("c_d", "C_D"), ("c_d_published", "study C_D (derived)"),
               ("c_d_mark", "C_D vs study"),
               ("density_ratios", "rho used"), ("notes", "notes")])
    T.notes.append("Least squares through the origin of the mean abs S_D of each density ratio "
                   "(each pooled over its compositions) against ln rho; ± from the residual "
                   "scatter (n - 1 degrees of freedom). S_D depends on the composition too, so "
                   "while "
                   "the ratios were run at different compositions the pooled C_D mixes the two "
                   "(flagged); the rows of one composition compare like with like.")
    T.notes.append("Study: " + PUBLISHED["c_d"]["where"] + ".")
    pubrows = {r["t_f"]: r["c_d"] for r in PUBLISHED["c_d"]["rows"]}
    seen25 = False
    for (theta, arr), res in cd.items():
        is_pub = theta == PUBLISHED["c_d"]["theta"] and arr == PUBLISHED["c_d"]["arrangement"]
        seen25 |= is_pub
        for tf, r in res.items():
            base = {"theta": theta, "arrangement": arr, "t_f": tf,
                    "c_d_published": pubrows.get(tf) if is_pub else None,
                    "density_ratios": ", ".join(f"{x:g}" for x in r["rhos"]) or None}
            if "reason" in r:
                T.unavailable(r["reason"], compositions=POOLED_PER_RATIO, **base)
                continue
            comps = r.get("compositions", {})
            note = ""
            if len({tuple(c) for c in comps.values()}) > 1:
                note = ("compositions differ across the ratios (" + "; ".join(
                    f"rho={rho:g}: {', '.join(c)}" for rho, c in comps.items())
                    + "): this C_D mixes composition with density ratio")
            T.rows.append({**base, "compositions": POOLED_PER_RATIO,
                           "c_d": _val(r["c_d"], r["c_d_se"]), "notes": note})
            for label, c in r.get("by_composition", {}).items():
                T.rows.append({"theta": theta, "arrangement": arr, "t_f": tf,
                               "compositions": label, "c_d": _val(c["c_d"], c["c_d_se"]),
                               "c_d_published": None,
                               "density_ratios": ", ".join(f"{x:g}" for x in c["rhos"]),
                               "notes": ""})
    if not seen25:
        for tf, c in pubrows.items():
            T.unavailable("no binary runs at theta = 25, mixed", theta=25.0,
                          arrangement="mixed", t_f=tf, c_d_published=c)
    return T



def _partial_pool_note(fam, unit) -> Optional[str]:
    """For a pooled fit set beside the study's: the compositions the study ran at this rho and
    theta that the pool lacks (the study's pool spans them; ours is provisional until then)."""
    if len(unit) < 2:
        return None
    ours = sorted(round(float(g.f_light), 6) for g in unit)
    theirs = study_compositions(float(fam[0]), fam[1])
    missing = [f for f in theirs if not any(abs(f - o) < 1e-6 for o in ours)]
    if not missing:
        return None
    return (f"partial pool: f_L = {', '.join(f'{f:g}' for f in ours)} of the study's "
            f"{', '.join(f'{f:g}' for f in theirs)} at this rho and theta (no run yet at "
            f"{', '.join(f'{f:g}' for f in missing)}): its marks are provisional")



def table_quadratic(quad: Dict) -> Table:
    cols = [("family", "rho, theta, start"), ("scope", "compositions"), ("mode", "fit")]
    for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
        cols.append((k, k))
    for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
        cols.append((f"pub_{k}", f"study {k}"))
    for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
        cols.append((f"mark_{k}", f"{k} vs study"))
    cols += [("b", "b used"), ("dropped", "bins thinned by the floor"), ("notes", "notes")]
    T = Table("quadratic", "Quadratic model parameters, v_seg,i/shear_rate = d f_j (A_ij + "
              "B_ij f_j), steady data 2 tau <= t <= 4 tau", cols)
    T.notes.append("v_seg,i = v_i - v_mix + (D/f_i) df_i/dy with D = b shear_rate d^2 (b of "
                   "each composition in the 'b used' column), bins of f_j of width 0.02. "
                   "per-species: each species' own fit (the study's way); consistent: one pair "
                   "with A_HL = -(A_LH + B_LH), B_HL = B_LH (zero net volume flux). ± is the "
                   "HC1 standard error.")
    T.notes.append("Floor of the diffusional correction: strips holding fewer than "
                   "min_particles particles of species i (window mean of particle_count) are "
                   "left out, since 1/f_i there is set by single particles (Poisson error "
                   "~1/sqrt(N_i)); the 'bins thinned' column lists, per species and f_j bin, "
                   "how many samples the floor removed out of how many.")
    T.notes.append("Study: " + PUBLISHED["quadratic"]["where"] + "; per-composition heavy "
                   "species: " + PUBLISHED["quadratic_heavy_by_composition"]["where"] + ".")
    covered, covered_single = set(), set()
    for key, e in quad.items():
        fam, unit = e["family"], e["groups"]
        pub = published_quadratic(fam, unit)
        if pub and len(unit) > 1:
            covered.add((float(fam[0]), fam[1]))
        if pub and len(unit) == 1:
            covered_single.add(round(float(unit[0].f_light), 6))
        for mode in ("per-species", "consistent"):
            r = e[mode]
            base = {"family": family_label(fam), "scope": scope_label(unit), "mode": mode}
            if mode == "per-species":
                base.update({f"pub_{k}": pub.get(k) for k in ("A_LH", "B_LH", "A_HL", "B_HL")})
            if "reason" in r:
                T.unavailable(r["reason"], **base)
                continue
            row = dict(base)
            for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
                row[k] = _val(r[k], r[f"{k}_se"])
            row["b"] = ", ".join(f"{c}: {bv:.3g} ({src.split(' (')[0]})"
                                 for c, (bv, src) in e["b"].items())
            row["dropped"] = _dropped_summary(r["dropped"]) or "none"
            partial = _partial_pool_note(fam, unit) if pub and mode == "per-species" else None
            row["notes"] = "; ".join(e["notes"] + ([f"study: {pub['where']}"] if pub and
                                                    mode == "per-species" else [])
                                     + ([partial] if partial else []))
            T.rows.append(row)
    for r in PUBLISHED["quadratic"]["rows"]:
        if (r["rho"], r["theta"]) not in covered:
            T.unavailable(f"no pooled binary runs at rho = {r['rho']:g}, theta = "
                          f"{r['theta']:g}, mixed", family=f"rho={r['rho']:g} "
                          f"theta={r['theta']:g} mixed", scope="pooled", mode="per-species",
                          **{f"pub_{k}": r[k] for k in ("A_LH", "B_LH", "A_HL", "B_HL")})
    P4 = PUBLISHED["quadratic_heavy_by_composition"]
    for r in P4["rows"]:
        if round(float(r["f_L"]), 6) not in covered_single:
            T.unavailable(f"no run at rho = {P4['rho']:g}, f_L = {r['f_L']:g}, theta = "
                          f"{P4['theta']:g}, mixed (Table 4)",
                          family=f"rho={P4['rho']:g} theta={P4['theta']:g} mixed",
                          scope=f"f_L={r['f_L']:g}", mode="per-species",
                          pub_A_HL=r["A_HL"], pub_B_HL=r["B_HL"])
    return T



def table_diffusivity(groups: List[Group], opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("diffusivity", "Mean diffusivity D_avg (steady state) and b in D = b shear_rate d^2",
              [("group", "group"), ("D_avg", "D_avg [d^2 sqrt(g/d)]"),
               ("D_published", "study D_avg"), ("D_mark", "D_avg vs study"), ("b", "b"),
               ("b_published", "study b"), ("b_mark", "b vs study"),
               ("D_avg_short", f"D_avg, lags <= {SHORT_MSD_LAG:g}"),
               ("D_short_mark", f"lags <= {SHORT_MSD_LAG:g}: D_avg vs study"),
               ("b_short", f"b, lags <= {SHORT_MSD_LAG:g}"),
               ("b_short_mark", f"lags <= {SHORT_MSD_LAG:g}: b vs study"),
               ("apparent_by_lag", "MSD/(2 lag) at lag"),
               ("b_used", "b used"), ("window", "windows t"), ("n_strips", "strips"),
               ("notes", "notes")])
    T.notes.append("D(y) = <dy^2>/(2 dt) fitted through the origin over the MSD lags "
                   "(analysis.diffusivity), species-averaged weighted by particle count, "
                   "time-averaged over the steady windows; D_avg = its mean over the strips of "
                   "the flowing layer (phi > 0.1, y <= H), ± its standard error from the "
                   "scatter of the per-window means. b: least squares of D against "
                   f"shear_rate d^2 over those strips (shear rate by {opts.derivative} "
                   "differences).")
    T.notes.append(f"Sensitivity to the MSD lags (the study does not state its own): D_avg and b "
                   f"again from the lags up to {SHORT_MSD_LAG:g} only, over the same strips and "
                   "windows, and the layer mean of MSD/(2 lag) at each stored lag, which rises "
                   "towards the diffusive D as the lag grows. The marks of the converged columns "
                   "are the comparison; the short-lag ones show how much of a difference the "
                   "lag choice alone could make.")
    T.notes.append("Identical particles tagged by height (the control) give a second, independent "
                   "D: their halves' centre-of-mass separation decays as the slowest diffusive "
                   "mode of the layer, exp(-t/tau_mix) with tau_mix = H^2/(pi^2 D) "
                   "(analysis.diffusivity.mixing_diffusivity; a depth average weighted by "
                   "sin^2(pi y/H) where D varies with depth).")
    T.notes.append("Study: " + PUBLISHED["mean_diffusivity"]["where"] + ".")
    T.notes.append("'b used' is the b of the diffusional correction and of the continuum "
                   "predictions of that run: " + ("the run's own measured b" if opts.b ==
                                                  "measured" else f"b = {float(opts.b):g}") + ".")
    P = PUBLISHED["mean_diffusivity"]
    pubmap = {(r["theta"], r["f_L"]): r["D_avg"] for r in P["rows"]}
    covered = set()
    for g in groups:
        pubD = None
        if g.binary and g.ratio_value == P["rho"] and g.arrangement == P["arrangement"]:
            pubD = pubmap.get((g.theta, round(g.f_light, 6)))
            if pubD is not None:
                covered.add((g.theta, round(g.f_light, 6)))
        st = g.steady
        base = {"group": g.label, "D_published": pubD, "b_published": P["b"],
                "b_used": f"{g.b_used:.4g} ({g.b_source})",
                "window": f"{st['start']:g}..{st['end']:g}"}
        res = g.diffusion or {"reason": "not analysed"}
        if "reason" in res:
            T.unavailable(res["reason"], **base)
            continue
        short = ({"D_avg_short": _val(res["D_avg_short"], res.get("D_avg_short_se")),
                  "b_short": _val(res["b_short"], res.get("b_short_se"))}
                 if "D_avg_short" in res else {})
        by_lag = res.get("apparent_by_lag") or {}
        notes = list(st["flags"])
        mix = res.get("mixing")
        if mix is not None:
            notes.append(
                "tagged halves mix: " + (
                    f"tau_mix = {mix['mixing_time']:.0f} ± {mix['mixing_time_stderr']:.0f} "
                    f"(exp fit from t = {mix['fit_start']:.0f}), H^2/(pi^2 tau_mix) = "
                    f"{mix['diffusivity']:.4g} ± {mix['diffusivity_stderr']:.2g} with H = "
                    f"{mix['height']:.2f}, against D_avg (MSD) = {res['D_avg']:.4g}"
                    if "reason" not in mix
                    else f"not measured ({mix['reason']})"))
        T.rows.append({**base, "D_avg": _val(res["D_avg"], res.get("D_avg_se")),
                       "b": _val(res["b"], res["b_se"]), **short,
                       "apparent_by_lag": ", ".join(f"{v:.4g} ({l:.2g})"
                                                    for l, v in sorted(by_lag.items())) or None,
                       "n_strips": res["n"], "notes": "; ".join(notes)})
    for (theta, fL), v in pubmap.items():
        if (theta, fL) not in covered:
            T.unavailable(f"no run at rho = 3, f_L = {fL:g}, theta = {theta:g}, mixed",
                          group=f"rho=3 f_L={fL:g} theta={theta:g} mixed", D_published=v,
                          b_published=P["b"])
    return T



def table_rheology(rheo: Dict[str, Any]) -> Table:
    """mu(I), phi(I) used by the particle force-based model, and the monodisperse runs behind it."""
    from ..rheology import DEFAULT_RHEOLOGY
    T = Table("rheology", "Rheology mu(I), phi(I) of the particle force-based model",
              [("parameter", "parameter"), ("value", "value"), ("placeholder", "placeholder"),
               ("notes", "notes")])
    T.notes.append("mu = mu_s + (mu_2 - mu_s)/(1 + I0/I) (Jop et al. 2006), phi = phi_c - "
                   "phi_slope I (da Cruz et al. 2005), I = shear_rate d/sqrt(P/rho_p); fitted to "
                   "the strips of steady monodisperse chute flows (from 3 d above the base, "
                   "pressure > 1 m g/d^2), each run time-averaged over its steady windows. In "
                   "a steady chute mu = tan theta at every depth, so each angle is one point "
                   "of mu(I): three parameters need three angles or more. The study does not "
                   "give its rheology. ± is the least-squares standard error.")
    T.notes.append("Used: " + rheo["note"] + ". With D = b shear_rate d^2 the model needs only "
                   "phi(I) at I(tan theta); the constant-D variant (Fig. S1) needs the shear "
                   "rate, hence I, too.")
    for x in rheo["runs"]:
        if "I" in x:
            w = x["window"]
            T.notes.append(
                f"{x['run']}: theta = {x['theta']:g} (tan = {np.tan(np.radians(x['theta'])):.4f}),"
                f" windows t = {w[0]:g}..{w[1]:g}, {x['n_strips']} strips: median I = "
                f"{x['I']:.4g}, mu = {x['mu']:.4f}, phi = {x['phi']:.4f}"
                + (f"; {x['notes']}" if x.get("notes") else ""))
        else:
            T.notes.append(f"{x['run']}: theta = {x['theta']:g}: {x.get('notes', '')}")
    fit = rheo["rheology"]
    for k in ("mu_s", "mu_2", "I0", "phi_c", "phi_slope"):
        row = {"parameter": k, "placeholder": _val(DEFAULT_RHEOLOGY[k])}
        if fit is not None:
            row["value"] = _val(fit[k], fit[f"{k}_stderr"] if f"{k}_stderr" in fit else None)
            row["notes"] = f"{fit.attrs.get('n_points')} strips of {fit.attrs.get('n_runs')} runs"
        else:
            row["notes"] = f"not fitted: the placeholder is used ({rheo['note']})"
        T.rows.append(row)
    return T



def table_rmsd(pred: Dict) -> Table:
    T = Table("rmsd", "RMSD of the continuum predictions against the DEM steady profile",
              [("group", "group"), ("species", "species"), ("linear", "linear"),
               ("quadratic", "quadratic"), ("particle_force", "particle force"),
               ("quadratic_published", "study quadratic"),
               ("quadratic_mark", "quadratic vs study"),
               ("quadratic_own", "quadratic, own composition's A, B"),
               ("quadratic_own_published", "study, own composition's"),
               ("quadratic_own_mark", "own vs study"), ("sample", "fit data"),
               ("b", "b"), ("height", "H [d]"), ("window", "windows t"), ("notes", "notes")])
    T.notes.append("RMSD_j = sqrt(mean over the strips below H of (f_j^th - f_j^DEM)^2); "
                   "binary rows give the light species (the heavy one is identical). Every "
                   "model of a run uses that run's b (column b) in D = b shear_rate d^2; the "
                   "mass constraint uses the DEM's depth-averaged composition.")
    T.notes.append("'fit data' says, per model, whether this run's own data entered the fit of "
                   "the parameters it is predicted with (in-sample) or not (out-of-sample): "
                   "linear C_D and quadratic A, B are left-one-composition-out where the "
                   "density ratio has other compositions; the drag c is fitted on one case "
                   "(its replicates averaged).")
    T.notes.append("Study: " + PUBLISHED["rmsd"]["where"] + " (with the parameters averaged "
                   "over compositions; with composition-specific parameters, column 'study, "
                   "own composition's': 0.05, 0.04, 0.03 at rho = 1.5, f_L = 0.2, 0.5, 0.8, "
                   "Fig. 14b, and 0.02 at rho = 3, f_L = 0.8, Fig. 10c). Qualitative: "
                   + PUBLISHED["rmsd"]["qualitative"] + ".")
    T.notes.append("'quadratic, own composition's A, B': the quadratic model with A, B fitted "
                   "per species on this run's own steady data alone (in sample, as the "
                   "study's composition-specific values are), the same b and windows.")
    for slug, r in pred.items():
        g = r["group"]
        st = g.steady
        species = [g.light] if g.binary else g.species
        srcs = "; ".join(f"{m}: {s}" for m, s in r["source"].items())
        why = "; ".join(f"{m}: {NA}: {s}" for m, s in r["reason"].items())
        flags = "; ".join(st["flags"])
        for s in species:
            row = {"group": g.label, "species": s, "height": st["height"],
                   "window": f"{st['start']:g}..{st['end']:g}",
                   "quadratic_published": published_rmsd(g) if g.binary else None,
                   "quadratic_own_published": (published_rmsd(g, "composition_specific")
                                               if g.binary else None),
                   "quadratic_own": (_val(r["rmsd_own"][s]) if s in r.get("rmsd_own", {})
                                     else None),
                   "sample": "; ".join(f"{m}: {lab}" for m, lab in r["sample"].items()),
                   "b": f"{g.b_used:.4g} ({g.b_source.split(' (')[0]})",
                   "notes": "; ".join(x for x in (flags, why, srcs, (
                       f"quadratic, own composition: {NA}: {r['reason_own']}"
                       if r.get("reason_own") else "")) if x)}
            for m, col in (("linear", "linear"), ("quadratic", "quadratic"),
                           ("particle-force", "particle_force")):
                row[col] = _val(r["rmsd"][m][s]) if m in r["rmsd"] else None
            T.rows.append(row)
    if not T.rows:
        T.unavailable("no mixture runs with a steady profile")
    T.notes += rmsd_claims(pred)
    return T


#: Fig. 10's compositions, at which the study states its RMSD trends.
FIG10_F_L = (0.2, 0.5, 0.8)


def rmsd_claims(pred: Dict) -> List[str]:
    """The study's qualitative RMSD statements checked on our predictions: for each binary
    family at 25 deg, mixed start, over Fig. 10's compositions, whether the linear model's
    light-species RMSD falls with f_L and the quadratic model's rises, and, over every binary
    and every N-species group (each species), whether the particle force-based RMSD is the
    smallest of the three. Only groups with all three models' RMSD count."""
    out: List[str] = []
    fams: Dict[str, List] = {}
    pf_best, pf_n, worst = 0, 0, []
    for r in pred.values():
        g = r["group"]
        if g.arrangement != "mixed" or not all(m in r["rmsd"] for m in MODELS):
            continue
        for s in ([g.light] if g.binary else g.species):
            lin, quad, pf = (r["rmsd"][m][s] for m in MODELS)
            pf_n += 1
            if pf < min(lin, quad):
                pf_best += 1
            else:
                ins = r.get("sample", {}).get("quadratic") == "in-sample"
                worst.append(f"{g.label}{'' if g.binary else ' ' + s} (particle force "
                             f"{pf:.3g}, linear {lin:.3g}, quadratic {quad:.3g}"
                             + (", in-sample" if ins else "") + ")")
        if (g.binary and g.theta == PUBLISHED["rmsd"]["theta"]
                and any(abs(g.f_light - f) < 1e-6 for f in FIG10_F_L)):
            s = g.light
            fams.setdefault(g.ratio, []).append(
                (g.f_light, r["rmsd"]["linear"][s], r["rmsd"]["quadratic"][s]))
    for ratio, rows in sorted(fams.items(), key=lambda kv: float(kv[0])):
        if len(rows) < 2:
            continue
        rows.sort()
        f = ", ".join(f"{x[0]:g}" for x in rows)
        for k, model, want in ((1, "linear", "falls"), (2, "quadratic", "rises")):
            v = [x[k] for x in rows]
            ok = all(b < a for a, b in zip(v, v[1:])) if want == "falls" else \
                all(b > a for a, b in zip(v, v[1:]))
            out.append(f"Study: {model}-model RMSD {want} with f_L. rho = {ratio}, f_L = {f}: "
                       f"{', '.join(f'{x:.3g}' for x in v)}: "
                       + ("holds" if ok else "does not hold")
                       + ("" if len(rows) == len(FIG10_F_L) else
                          f" (only {len(rows)} of Fig. 10's {len(FIG10_F_L)} compositions run)"))
    if pf_n:
        out.append(f"Study: particle force-based RMSD the smallest of the three models in every "
                   f"case (binary: the light species; N species: each species). Ours: in "
                   f"{pf_best} of {pf_n} mixed-start cases"
                   + (": not in " + "; ".join(worst) if worst else ""))
    return out



def _is_mark(column: str) -> bool:
    return column.startswith("mark_") or column.endswith("_mark")



def markdown_table(T: Table) -> List[str]:
    """The lines of ``T`` as a markdown table."""
    cols = [c for c in T.columns]
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    for row in T.rows:
        lines.append("| " + " | ".join(
            "" if (k == "notes" or _is_mark(k)) and not row.get(k) else format_cell(row.get(k))
            for k, _ in cols) + " |")
    return lines
