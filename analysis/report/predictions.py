"""The continuum predictions of the report: each model's parameters for a group (linear,
quadratic, particle force-based; in or out of sample), its steady profile and its RMSD against
the DEM's steady windows."""
from __future__ import annotations

import warnings
from typing import Any, Dict, List, Optional

import numpy as np
import xarray as xr

from .. import calibration, compare, continuum, fits, profiles
from .published import CALIBRATION_CASE, PUBLISHED
from .discovery import Group, ratio_label, reason_of, scope_label
from .analyses import Options
from .segregation_fits import fit_linear, fit_quad, widest_per_family


def _dem_fractions(window: xr.Dataset, H: float) -> np.ndarray:
    # The mass constraint (1/H) int f dy = f^T is imposed with the DEM's own depth average, so
    # that a composition offset (particles above H) does not enter the RMSD.
    avg = window.mean("time", keep_attrs=True)
    f = profiles.concentration(avg)
    phi = profiles.total_packing_fraction(avg)
    ok = ((phi > 0.1) & (avg["y"] <= H)).values
    fd = f.transpose("y", "species").values[ok]
    m = np.nanmean(fd, axis=0)
    m = np.clip(m, 1e-6, None)
    return m / m.sum()



def model_inputs(g: Group) -> Dict[str, Any]:
    """What every continuum prediction of a group shares: its densities, the DEM's
    depth-averaged composition below H, H, the grid, its b and species names."""
    H = g.steady["height"]
    return dict(densities=g.densities, fractions=_dem_fractions(g.steady["window"], H),
                height=H, points=4 * int(H) + 1, b=g.b_used, species=g.species)



def _linear_parameter(g: Group, cd: Dict, sd: Dict, opts: Options):
    """Linear-model parameter for group g, its source, and whether g's data were in the fit.

    Out of sample: C_D through the origin of the mean abs S_D (t_f = 2 tau) of every density
    ratio, g's family pooled over its other compositions only (one ratio left: C_D = S_D/ln rho).
    """
    best = widest_per_family(sd)
    # Every start is predicted with the mixed start's parameters, as in the study ("we use the
    # parameters for mixed configuration"); another start's own, if no mixed family exists.
    arrangement = "mixed" if any(f[1] == g.theta and f[2] == "mixed" for f in best) \
        else g.arrangement
    if not opts.out_of_sample:
        c = cd.get((g.theta, arrangement), {}).get(2.0, {})
        if "c_d" in c:
            return {"c_d": c["c_d"]}, f"C_D = {c['c_d']:.4g} (ours, 2 tau, all compositions)", \
                "in-sample"
        fam_sd = best.get(g.family, {}).get("by_tf", {}).get(2.0, {})
        if "mean" in fam_sd:
            S = fam_sd["mean"] * (1 if g.densities[1] > g.densities[0] else -1)
            return ({"segregation_length": np.array([[0.0, S], [-S, 0.0]])},
                    f"S_D = {fam_sd['mean']:.4g} (ours, this rho, 2 tau)", "in-sample")
        return None, None, None
    pts, used = [], []
    for fam, e in best.items():
        if fam[1] != g.theta or fam[2] != arrangement or float(fam[0]) == 1.0:
            continue
        r = e["by_tf"].get(2.0, {})
        if "per_group" not in r:
            continue
        if fam == g.family:
            others = [smp for slug, smp in r["per_group"].items() if slug != g.slug]
            if not others:
                continue
            try:
                rr = fit_linear(others, g.light, g.heavy, opts.bin_width)
            except Exception:  # noqa: BLE001 - this ratio just drops out
                continue
            comps = [x.comp_label for x in e["groups"]
                     if x.slug != g.slug and x.slug in r["per_group"]]
            pts.append((float(fam[0]), rr["mean"]))
            used.append(f"rho={fam[0]} ({', '.join(comps)})")
        else:
            pts.append((float(fam[0]), r["mean"]))
            used.append(f"rho={fam[0]}")
    if not pts:
        return None, None, None
    rhos = np.array([p[0] for p in pts])
    S = np.array([p[1] for p in pts])
    c = float(fits.fit_cd(S, np.log(rhos))["c_d"]) if len(pts) >= 2 else \
        float(S[0] / np.log(rhos[0]))
    return {"c_d": c}, f"C_D = {c:.4g} from {'; '.join(used)}", "out-of-sample"



def _quadratic_parameter(g: Group, quad: Dict, opts: Options):
    """Quadratic coefficients for g (species order), source and sample label: left out of the
    fit when its family has other compositions, else the family's own fit, labelled in-sample."""
    # The mixed start's fit serves every start (the study's choice); a start's own fit only
    # where no mixed family was run.
    widest = widest_per_family(quad)
    pooled = widest.get((g.ratio, g.theta, "mixed")) or widest.get(g.family)
    if pooled is None:
        return None, None, None, "no quadratic fit for this rho/theta"
    others = [smp for slug, smp in pooled["per_group"].items() if slug != g.slug]
    if opts.out_of_sample and others:
        try:
            q = fit_quad(others, g.light, g.heavy, opts.bin_width, "per-species")
        except Exception as e:  # noqa: BLE001
            return None, None, None, f"leave-one-out fit failed ({reason_of(e)})"
        comps = [x.comp_label for x in pooled["groups"] if x.slug != g.slug]
        label, src = "out-of-sample", "A, B (ours, per-species, " + ", ".join(comps) + ")"
    else:
        q = pooled.get("per-species", {})
        if "A_LH" not in q:
            return None, None, None, q.get("reason", "no steady data")
        label = "in-sample" if g.slug in pooled["per_group"] else "out-of-sample"
        src = "A, B (ours, per-species, " + scope_label(pooled["groups"]) + ")"
    coef_by = {g.light: (q["A_LH"], q["B_LH"]), g.heavy: (q["A_HL"], q["B_HL"])}
    return [v for s in g.species for v in coef_by[s]], src, label, None



def _own_quadratic_parameter(g: Group, quad: Dict, opts: Options):
    """Quadratic coefficients (species order) fitted on g's own steady data alone, the study's
    "parameters corresponding to the mixture composition" (Fig. 14b, Fig. 10c): in sample by
    construction. (None, reason) when g has no steady sample in its family's fit."""
    pooled = widest_per_family(quad).get(g.family)
    own = (pooled or {}).get("per_group", {}).get(g.slug)
    if own is None:
        return None, "no steady sample of its own in the quadratic fits"
    try:
        q = fit_quad([own], g.light, g.heavy, opts.bin_width, "per-species")
    except Exception as e:  # noqa: BLE001
        return None, f"own-composition fit failed ({reason_of(e)})"
    coef_by = {g.light: (q["A_LH"], q["B_LH"]), g.heavy: (q["A_HL"], q["B_HL"])}
    return [v for s in g.species for v in coef_by[s]], None


def _pair_quadratic_parameters(g: Group, quad: Dict, mode: str = "per-species"):
    """A_ij, B_ij (N x N) of an N-species group from the binary fits of each pair's density
    ratio (the study's way for its ternary mixtures: 'A_ij and B_ij for the specific
    combinations of density ratios corresponding to the binary mixture of the same density
    ratio'): ours pooled over the compositions of the binary family at the same theta, mixed
    start, per-species fits; the study's Table 3 where we have no such family.

    Returns (A, B, source) or (None, None, reason)."""
    rho = np.asarray(g.densities, float)
    n = rho.size
    A, B = np.zeros((n, n)), np.zeros((n, n))
    used: Dict[str, str] = {}
    fitted = widest_per_family({k: e for k, e in quad.items() if "A_LH" in e.get(mode, {})})
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if rho[i] == rho[j]:
                return None, None, (f"species {g.species[i]} and {g.species[j]} have equal "
                                    "densities: no binary segregation parameters")
            label = ratio_label(np.array([rho[i], rho[j]]))
            pooled = fitted.get((label, g.theta, "mixed"))
            if pooled is not None:
                q = pooled[mode]
                used[label] = f"rho={label} (ours, {scope_label(pooled['groups'])})"
            elif mode != "per-species":  # the study tabulates per-species fits only
                return None, None, f"no {mode} binary fit at rho = {label} of ours"
            else:
                pub = [r for r in PUBLISHED["quadratic"]["rows"]
                       if r["rho"] == float(label) and r["theta"] == g.theta]
                if not pub:
                    return None, None, (f"no binary quadratic fit at rho = {label}, theta = "
                                        f"{g.theta:g}, mixed start, ours or the study's (pair "
                                        f"{g.species[i]}-{g.species[j]})")
                q = pub[0]
                used[label] = f"rho={label} (study, Table 3)"
            # the lighter species of the pair takes the light species' law
            key = "LH" if rho[i] < rho[j] else "HL"
            A[i, j], B[i, j] = float(q[f"A_{key}"]), float(q[f"B_{key}"])
    src = f"A_ij, B_ij of each pair's binary fit ({mode}): " + "; ".join(
        used[k] for k in sorted(used, key=float))
    return A, B, src


def _study_closure_outcome(g: Group, kw: Dict, A, B, quad: Dict, window: xr.Dataset,
                           H: float) -> str:
    """What the study's N-species closure (species 1..N-1 from their own fluxes, the last from
    f_N = 1 - sum of the others) gives with the per-species pair parameters (A, B), and with
    our flux-consistent pair fits where every pair has one: the RMSD per species, or why there
    is no solution."""
    last = g.species[-1]

    def outcome(A_, B_):
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                p = continuum.quadratic_profile(**kw, A=A_, B=B_, closure="drop-last")
                r = compare.rmsd(p, window, height=H)
        except continuum.ConvergenceError:
            return f"no solution ({last} is driven through zero inside the layer)"
        except Exception as e:  # noqa: BLE001
            return f"failed ({reason_of(e)})"
        return "RMSD " + ", ".join(f"{s} {float(r.sel(species=s)):.3g}" for s in g.species)

    text = (f"the study's closure (drop-last: f_{last} = 1 - the others) with these fits: "
            + outcome(A, B))
    Ac, Bc, _ = _pair_quadratic_parameters(g, quad, mode="consistent")
    if Ac is not None:
        text += "; with our flux-consistent pair fits: " + outcome(Ac, Bc)
    return text


def analyse_predictions(groups: List[Group], cd: Dict, sd: Dict, quad: Dict,
                        rheo_result: Dict[str, Any], opts: Options,
                        notes: List[str],
                        calibration_out: Optional[Dict[str, Any]] = None
                        ) -> Dict[str, Dict[str, Any]]:
    """Steady profiles of the three models for every group, and their RMSD against the DEM.

    Each prediction uses the group's own b (the measured one by default) and is labelled
    in-sample (the group's data entered the fit of its parameters) or out-of-sample.
    ``rheo_result``: :func:`analyse_rheology`'s. ``calibration_out``, when given, receives the
    fitted drag: ``drag``, ``drag_stderr``, ``case`` (the group's label), ``steady``."""
    rheo, rheo_note = rheo_result["rheology"], rheo_result["note"]
    notes.append(f"Particle force-based model: {rheo_note}.")
    # Drag coefficient: fitted on one binary case, used to predict the others (as in the study).
    steady_binary = [g for g in groups if g.binary and g.steady is not None
                     and float(g.ratio) > 1.0]
    ref = None
    for g in steady_binary:
        if (g.ratio, round(g.f_light, 6), g.theta, g.arrangement) == CALIBRATION_CASE:
            ref = g
    if ref is None:
        cands = [g for g in steady_binary if g.steady["steady"]] or steady_binary
        ref = cands[0] if cands else None
    drag, drag_note = 2.5, "c = 2.5 (default; no binary run to calibrate on)"
    if ref is not None:
        try:
            w = ref.steady["window"]
            cal = calibration.calibrate_drag(w, theta=ref.theta, b=ref.b_used, rheology=rheo,
                                          height=ref.steady["height"])
            drag = float(cal["drag"])
            drag_note = (f"c = {drag:.3g} ± {float(cal['drag_stderr']):.2g} fitted on "
                         f"{ref.label}" + ("" if ref.steady["steady"] else " (NOT STEADY)"))
            if calibration_out is not None:
                calibration_out.update({"drag": drag, "drag_stderr": float(cal["drag_stderr"]),
                                        "case": ref.label, "steady": bool(ref.steady["steady"])})
        except Exception as e:  # noqa: BLE001
            drag_note = f"c = 2.5 (default; calibration on {ref.label} failed: {reason_of(e)})"
    notes.append(f"Particle force-based drag: {drag_note}; the other groups are predictions.")
    out = {}
    for g in groups:
        st = g.steady
        res: Dict[str, Any] = {"group": g, "predictions": {}, "rmsd": {}, "source": {},
                               "reason": {}, "sample": {}, "seed_rmsd": {}}
        out[g.slug] = res
        H = st["height"]
        if not np.isfinite(H) or H <= 1:
            for m in continuum.MODELS:
                res["reason"][m] = f"no flowing layer in the steady windows (H = {H})"
            continue
        kw = model_inputs(g)
        jobs = {}
        lin_kw, src, label = (None, None, None)
        if g.binary and float(g.ratio) != 1.0:
            lin_kw, src, label = _linear_parameter(g, cd, sd, opts)
        elif not g.binary and len(set(np.asarray(g.densities, float))) > 1:
            # S_D(i,j) = C_D d ln(rho_j/rho_i) serves any pair: the binaries' C_D (2 tau) at
            # this angle, which no N-species data entered.
            c = cd.get((g.theta, "mixed"), {}).get(2.0, {})
            if "c_d" in c:
                lin_kw = {"c_d": c["c_d"]}
                src = (f"C_D = {c['c_d']:.4g} (ours, 2 tau, binary mixtures at rho = "
                       + ", ".join(f"{x:g}" for x in np.asarray(c["rhos"], float)) + ")")
                label = "out-of-sample"
        if lin_kw is None and float(g.ratio_value or 2.0) != 1.0:
            c_pub = PUBLISHED["c_d"]["rows"][2]["c_d"]
            lin_kw, src, label = ({"c_d": c_pub}, f"C_D = {c_pub} (study, derived; none of ours)",
                                  "out-of-sample")
        if lin_kw is not None:
            jobs["linear"] = (continuum.linear_profile, lin_kw, src, label)
        else:
            res["reason"]["linear"] = "equal densities: no segregation parameter"
        if g.binary:
            coeffs, qsrc, qlabel, why = _quadratic_parameter(g, quad, opts)
            if coeffs is not None:
                jobs["quadratic"] = (continuum.quadratic_profile, {"coefficients": coeffs}, qsrc,
                                     qlabel)
            else:
                pubq = [r for r in PUBLISHED["quadratic"]["rows"]
                        if r["rho"] == g.ratio_value and r["theta"] == g.theta]
                if pubq and g.arrangement == "mixed":
                    r = pubq[0]
                    coef_by = {g.light: (r["A_LH"], r["B_LH"]), g.heavy: (r["A_HL"], r["B_HL"])}
                    jobs["quadratic"] = (continuum.quadratic_profile,
                                         {"coefficients": [v for s in g.species
                                                           for v in coef_by[s]]},
                                         "A, B (study, Table 3; none of ours)", "out-of-sample")
                else:
                    res["reason"]["quadratic"] = f"no quadratic fit for this rho/theta ({why})"
        else:
            A, B, qsrc = _pair_quadratic_parameters(g, quad)
            if A is not None:
                # Out of sample: no N-species data enter the binary fits. Per-species pair fits
                # do not balance the species' fluxes, and the study's closure (the last
                # species from 1 - sum of the others) then drives that species through zero
                # inside the layer (3 of the 4 ternary compositions with our fits): the fluxes
                # are referenced to the volume mean instead. The study's closure is still tried,
                # so that a reader sees what it gives (or that it has no solution) with our fits.
                jobs["quadratic"] = (continuum.quadratic_profile,
                                     {"A": A, "B": B, "closure": "volume-mean"},
                                     qsrc + "; closure volume-mean; "
                                     + _study_closure_outcome(g, kw, A, B, quad, st["window"],
                                                              H),
                                     "out-of-sample")
            else:
                res["reason"]["quadratic"] = qsrc
        jobs["particle-force"] = (continuum.particle_force_profile,
                                  {"theta": g.theta, "drag": drag, "rheology": rheo},
                                  drag_note.split(" fitted")[0] + (" (fitted here)" if g is ref
                                                                   else ""),
                                  "in-sample" if g is ref else "out-of-sample")
        for m, (fn, extra, source, label) in jobs.items():
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    p = fn(**kw, **extra)
                    r = compare.rmsd(p, st["window"], height=H)
                res["predictions"][m] = p
                res["rmsd"][m] = {s: float(r.sel(species=s)) for s in g.species}
                # the same prediction against each seed's own steady profile: the noise of one
                # run's RMSD with the model's parameters held fixed
                seeds = [compare.rmsd(p, w, height=H) for w in st.get("seed_windows", [])]
                if len(seeds) > 1:
                    res["seed_rmsd"][m] = {s: [float(x.sel(species=s)) for x in seeds]
                                           for s in g.species}
                res["source"][m] = source
                res["sample"][m] = label
            except Exception as e:  # noqa: BLE001
                res["reason"][m] = reason_of(e)
        # Kept apart from the three models (no profile drawn, no claim about models): the
        # study's second RMSD, quadratic with the composition's own parameters
        if g.binary and float(g.ratio) != 1.0 and g.arrangement == "mixed":
            coeffs, why = _own_quadratic_parameter(g, quad, opts)
            res["rmsd_own"] = {}
            if coeffs is None:
                res["reason_own"] = why
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    p = continuum.quadratic_profile(**kw, coefficients=coeffs)
                    r = compare.rmsd(p, st["window"], height=H)
                    seeds = [compare.rmsd(p, w, height=H) for w in st.get("seed_windows", [])]
                res["rmsd_own"] = {s: float(r.sel(species=s)) for s in g.species}
                if len(seeds) > 1:
                    res["seed_rmsd"]["quadratic-own"] = {
                        s: [float(x.sel(species=s)) for x in seeds] for s in g.species}
            except Exception as e:  # noqa: BLE001
                res["reason_own"] = reason_of(e)
    return out
