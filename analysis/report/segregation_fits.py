"""The fits on pooled (f_j, v_seg/shear_rate) samples: S_D per family and t_f (Table 2), C_D
(Fig. 5) and the quadratic coefficients A_ij, B_ij (Tables 3-4), each in the study's
observation windows of the group's tau (:func:`analyses.group_tau`)."""
from __future__ import annotations

import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import xarray as xr

from .. import fits
from .. import segregation as sg
from .published import QUADRATIC_WINDOW, T_F
from .discovery import Group, binary_families, reason_of
from .analyses import Options, block_average, group_tau


def tau_window(group: Group, lo_tau: float, hi_tau: float, *,
               from_t0: bool) -> Tuple[xr.Dataset, str]:
    """Windows ``max(t0, lo tau) .. hi tau`` with a note when the record is shorter."""
    tau, t0 = group_tau(group)
    ds = group.ds
    t_end = float(ds["time"].max())
    w = sg.select_window_tau(ds, tau, start=lo_tau, end=hi_tau, t0=t0 if from_t0 else None)
    note = ""
    if hi_tau * tau > t_end + 1e-9:
        note = f"record ends at t = {t_end:g} < {hi_tau:g} tau = {hi_tau * tau:.0f}: truncated"
    return w, note



def scaled_samples(group: Group, window: xr.Dataset, correction: bool,
                   opts: Optional[Options] = None, quantity: str = "segregation") -> xr.Dataset:
    """(f_j, v_seg,i/shear_rate) samples of one group's windows, labelled with the group, with
    the group's b.

    The library's defaults drop the dilute strips above the layer (phi < 0.1) and strips with
    shear rate below 1e-3, where the ratio is noise.
    """
    opts = opts or Options()
    if opts.vseg_average:
        t = window["time"].values
        dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        if dt > 0:
            window = block_average(window, int(round(opts.vseg_average / dt)))
    return sg.scaled_segregation_samples(window, diffusion_correction=correction,
                                         b=group.b_used, run=group.slug, partner=None,
                                         shear_rate_method=opts.derivative,
                                         gradient_method=opts.derivative,
                                         min_particles=opts.min_particles, quantity=quantity)



def fit_linear(samples: List[xr.Dataset], light: str, heavy: str,
               width: float) -> Dict[str, Any]:
    """S_D of both species (and their mean |S_D|) fitted on the samples pooled and binned in
    f_j bins of ``width``."""
    pooled = sg.pool_runs(samples)
    binned = sg.bin_by_concentration(pooled, width=width)
    fit = fits.fit_segregation_length(binned)
    S = {s: float(fit["segregation_length"].sel(species=s)) for s in (light, heavy)}
    se = {s: float(fit["segregation_length_stderr"].sel(species=s)) for s in (light, heavy)}
    mean = 0.5 * (abs(S[light]) + abs(S[heavy]))
    mean_se = 0.5 * math.hypot(se[light], se[heavy])
    return {"S": S, "se": se, "mean": mean, "mean_se": mean_se, "fit": fit, "samples": pooled,
            "binned": binned, "n_samples": int(pooled.sizes["sample"])}



def fit_quad(samples: List[xr.Dataset], light: str, heavy: str, width: float,
             mode: str) -> Dict[str, Any]:
    """A_LH, B_LH, A_HL, B_HL (``mode``: "per-species" or "consistent", analysis.fits)
    fitted on the samples pooled and binned in f_j bins of ``width``."""
    pooled = sg.pool_runs(samples)
    binned = sg.bin_by_concentration(pooled, width=width)
    fit = fits.fit_quadratic(binned, mode=mode,
                             species=(light, heavy) if mode == "consistent" else None)
    get = lambda v, s: float(fit[v].sel(species=s))
    return {"A_LH": get("A", light), "B_LH": get("B", light), "A_HL": get("A", heavy),
            "B_HL": get("B", heavy), "A_LH_se": get("A_stderr", light),
            "B_LH_se": get("B_stderr", light), "A_HL_se": get("A_stderr", heavy),
            "B_HL_se": get("B_stderr", heavy), "fit": fit, "samples": pooled, "binned": binned,
            "dropped": sg.dropped_bins(binned)}



def analyse_segregation_length(groups: List[Group], width: float,
                               opts: Optional[Options] = None) -> Dict:
    """S_D per family (pooled over compositions) and per group, for every t_f."""
    opts = opts or Options()
    out: Dict[Tuple, Dict[float, Dict[str, Any]]] = {}
    for fam, members in binary_families(groups).items():
        if float(fam[0]) == 1.0:
            continue  # equal densities (tagged control): no density segregation to measure
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            key = (fam, tuple(g.slug for g in unit))
            res: Dict[float, Dict[str, Any]] = {}
            for tf in T_F:
                samples, used, notes, why = [], [], [], None
                for g in unit:
                    tau, t0 = group_tau(g)
                    if tau is None:
                        why = f"{g.label}: no tau ({g.tau_reason})"
                        break
                    if tf * tau <= t0:
                        # Times count from the tilt, as in the study: a dilation that outlasts
                        # t_f tau (a fast-segregating mixture on a steep slope) leaves no window.
                        gap = (f"no window t0..{tf:g} tau: the dilation time t0 = {t0:.0f} "
                               f">= {tf:g} tau = {tf * tau:.0f}")
                        if len(unit) == 1:
                            why = f"{g.label}: {gap}"
                            break
                        notes.append(f"{g.comp_label}: left out of the pool ({gap})")
                        continue
                    try:
                        w, note = tau_window(g, 0.0, tf, from_t0=True)
                        samples.append(scaled_samples(g, w, False, opts))
                        used.append(g)
                        if note:
                            notes.append(f"{g.comp_label}: {note}")
                    except Exception as e:  # noqa: BLE001
                        why = f"{g.label}: {reason_of(e)}"
                        break
                if why is None and not samples:
                    why = "no composition has a window: " + "; ".join(notes)
                if why is None:
                    try:
                        r = fit_linear(samples, unit[0].light, unit[0].heavy, width)
                        r["notes"] = notes
                        r["per_group"] = {g.slug: smp for g, smp in zip(used, samples)}
                        res[tf] = r
                        continue
                    except Exception as e:  # noqa: BLE001
                        why = f"fit failed ({reason_of(e)})"
                res[tf] = {"reason": why}
            out[key] = {"family": fam, "groups": unit, "by_tf": res}
    return out



def widest_per_family(entries: Dict) -> Dict[Tuple, Dict[str, Any]]:
    """The widest pooling available per family (all its compositions), of the S_D or the
    quadratic analyses (entries with "family" and "groups")."""
    best: Dict[Tuple, Dict] = {}
    for entry in entries.values():
        fam = entry["family"]
        if fam not in best or len(entry["groups"]) > len(best[fam]["groups"]):
            best[fam] = entry
    return best



def _single_composition_sd(sd: Dict) -> Dict[Tuple[float, str, str], List]:
    """(theta, start, composition label) -> [(rho, that composition's own S_D fits by t_f)]."""
    out: Dict[Tuple[float, str, str], List] = {}
    for entry in sd.values():
        if len(entry["groups"]) != 1:
            continue
        g, fam = entry["groups"][0], entry["family"]
        out.setdefault((fam[1], fam[2], g.comp_label), []).append((float(fam[0]), entry))
    return out


def analyse_cd(sd: Dict) -> Dict[Tuple[float, str], Dict[float, Dict[str, Any]]]:
    """C_D per (theta, start) and t_f: through the origin of each density ratio's mean abs S_D,
    pooled over its compositions (the study's Fig. 5), with the compositions behind each ratio
    (``compositions``) and, where a composition was run at >= 2 ratios, C_D from that
    composition alone (``by_composition``): S_D depends on the composition too, so a pooled
    C_D over ratios run at different compositions mixes the two."""
    best = widest_per_family(sd)
    single = _single_composition_sd(sd)
    series: Dict[Tuple[float, str], List] = {}
    for fam, entry in best.items():
        series.setdefault((fam[1], fam[2]), []).append((float(fam[0]), entry))
    out = {}
    for (theta, arr), items in series.items():
        items.sort(key=lambda x: x[0])
        res = {}
        for tf in T_F:
            pts = [(rho, e["by_tf"][tf]) for rho, e in items if "reason" not in e["by_tf"][tf]]
            rhos = [p[0] for p in pts]
            if len(pts) < 2:
                res[tf] = {"reason": f"C_D needs S_D at >= 2 density ratios, have "
                                     f"{len(pts)} ({', '.join(f'{r:g}' for r in rhos) or 'none'})",
                           "rhos": rhos, "points": pts}
                continue
            S = np.array([p[1]["mean"] for p in pts])
            se = np.array([p[1]["mean_se"] for p in pts])
            try:
                fit = fits.fit_cd(S, np.log(rhos))
                res[tf] = {"c_d": float(fit["c_d"]), "c_d_se": float(fit["c_d_stderr"]),
                           "rhos": rhos, "S": S, "se": se, "fit": fit}
            except Exception as e:  # noqa: BLE001
                res[tf] = {"reason": f"fit failed ({reason_of(e)})", "rhos": rhos, "points": pts}
                continue
            comps = {}
            for rho, e in items:
                r = e["by_tf"][tf]
                if "reason" not in r:
                    comps[rho] = [g.comp_label for g in e["groups"]
                                  if g.slug in r.get("per_group", {})]
            res[tf]["compositions"] = comps
            by_comp = {}
            for (th, a, label), cands in single.items():
                if th != theta or a != arr:
                    continue
                cp = sorted((rho, e["by_tf"][tf]) for rho, e in cands
                            if "reason" not in e["by_tf"][tf])
                if len(cp) < 2:
                    continue
                try:
                    f = fits.fit_cd(np.array([c[1]["mean"] for c in cp]),
                                    np.log([c[0] for c in cp]))
                except Exception:  # noqa: BLE001 - this composition's row just drops out
                    continue
                by_comp[label] = {"c_d": float(f["c_d"]), "c_d_se": float(f["c_d_stderr"]),
                                  "rhos": [c[0] for c in cp], "fit": f,
                                  "S": np.array([c[1]["mean"] for c in cp]),
                                  "se": np.array([c[1]["mean_se"] for c in cp])}
            res[tf]["by_composition"] = dict(sorted(by_comp.items()))
        out[(theta, arr)] = res
    return out



def analyse_quadratic(groups: List[Group], width: float, opts: Optional[Options] = None) -> Dict:
    opts = opts or Options()
    out = {}
    for fam, members in binary_families(groups).items():
        if float(fam[0]) == 1.0:
            continue
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            samples, notes, why = [], [], None
            notes_by: Dict[str, List[str]] = {}
            for g in unit:
                if group_tau(g)[0] is None:
                    why = f"{g.label}: no tau ({g.tau_reason})"
                    break
                try:
                    tau, _ = group_tau(g)
                    t_end = float(g.ds["time"].max())
                    if QUADRATIC_WINDOW[0] * tau < t_end:
                        w, note = tau_window(g, *QUADRATIC_WINDOW, from_t0=False)
                    else:
                        w = g.steady["window"]
                        note = (f"record ends before 2 tau = {2 * tau:.0f}: last windows "
                                f"t = {g.steady['start']:g}..{g.steady['end']:g} used")
                    if not g.steady["steady"]:
                        note = "; ".join(x for x in (note, "NOT STEADY") if x)
                    samples.append(scaled_samples(g, w, True, opts))
                    if note:
                        notes.append(f"{g.comp_label}: {note}")
                        notes_by[g.slug] = [f"{g.comp_label}: {note}"]
                except Exception as e:  # noqa: BLE001
                    why = f"{g.label}: {reason_of(e)}"
                    break
            entry = {"family": fam, "groups": unit, "notes": notes, "notes_by": notes_by,
                     "per_group": ({g.slug: smp for g, smp in zip(unit, samples)}
                                   if why is None else {}),
                     "b": {g.comp_label: (g.b_used, g.b_source) for g in unit}}
            for mode in ("per-species", "consistent"):
                if why is not None:
                    entry[mode] = {"reason": why}
                    continue
                try:
                    entry[mode] = fit_quad(samples, unit[0].light, unit[0].heavy, width, mode)
                except Exception as e:  # noqa: BLE001
                    entry[mode] = {"reason": f"fit failed ({reason_of(e)})"}
            out[(fam, tuple(g.slug for g in unit))] = entry
    return out

