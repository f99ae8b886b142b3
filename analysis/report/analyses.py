"""The analyses of each group of the report: the analysis choices (Options), time scales,
steady windows, diffusivity, and the rheology of the monodisperse runs. The fits on pooled
samples (S_D, C_D, quadratic) are in ``segregation_fits``, the continuum predictions in
``predictions``."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import xarray as xr

from .. import defaults, profiles, rheology, timescale
from .. import diffusivity as diffusivity_mod
from .. import segregation as sg
from .published import (
    NA, RUNNER_PLATEAU_WINDOWS, STEADY_AFTER_TAU, STEADY_DRIFT_ATOL, STUDY_B, TAU_REL_STDERR_FLAG
)
from .discovery import Group, Run, reason_of

#: Strips that enter the rheology fit: from 3 d above the base (the base perturbs the flow) and
#: with pressure above 1 m g/d^2 (the dilute free surface is left out).
RHEOLOGY_Y_MIN = 3.0
#: Longest MSD lag of the short-lag D_avg beside the converged one. The study does not state its
#: lags; at lag 1 the MSD of a 25 degree flow is still short of diffusive (MSD/(2 lag) is ~80 %
#: of its value at lag 4), so the comparison with the study's D_avg depends on this choice.
SHORT_MSD_LAG = 1.0
RHEOLOGY_MIN_PRESSURE = 1.0


@dataclass
class Options:
    """The analysis choices of one report (see the module docstring)."""
    bin_width: float = 0.02
    # the library's defaults (analysis.defaults), so both give the same numbers
    b: Any = defaults.B             # "measured" or a number
    derivative: str = defaults.DERIVATIVE  # "central" or "forward" (shear rate and df/dy)
    min_particles: float = sg.MIN_PARTICLES
    dilation: str = defaults.DILATION
    out_of_sample: bool = True
    # time units each (f_j, v_seg/shear_rate) sample averages per strip; 0: one window each
    vseg_average: float = 0.0

    def describe(self) -> str:
        b = ("measured on each run (MSD, steady windows)" if self.b == "measured"
             else f"{float(self.b):g} for every run")
        return (f"b {b}; shear rate and df/dy by {self.derivative} differences; diffusional "
                f"correction floor {self.min_particles:g} particles of the species per strip"
                f"; t0 by {self.dilation}; empirical laws "
                + ("leave-one-composition-out where the family has other compositions"
                   if self.out_of_sample else "fitted on all compositions (in-sample)")
                + f"; f_j bins of width {self.bin_width:g}"
                + (f"; v_seg averaged over {self.vseg_average:g} time units per strip"
                   if self.vseg_average else ""))


#: The study's own definitions (its section 2-3; the report's ``--definitions study``): t0
#: where the heavy species' centre of mass starts to fall (the maximum of the sinking species'
#: centre of mass), forward differences for the shear rate and df/dy, v_seg averaged over 100
#: time units in every strip, b = 0.041 in D = b shear_rate d^2, the empirical laws fitted on
#: every composition (in sample). The windows (t0..t_f, 2..4 tau) are the study's in both.
STUDY_DEFINITIONS = {"dilation": "sinking-maximum", "derivative": "forward", "b": 0.041,
                     "out_of_sample": False, "vseg_average": 100.0}


def block_average(window: xr.Dataset, k: int) -> xr.Dataset:
    """Consecutive blocks of ``k`` sampling windows averaged into one (a trailing partial block
    is dropped): velocities per species weighted by the particle count of each window (the
    mean velocity of the particles that were there), every other field a plain mean, and the
    blocks' time bounds the first window's start and the last one's end."""
    if k <= 1 or window.sizes.get("time", 0) < k:
        return window
    n = window.sizes["time"] // k * k
    w = window.isel(time=slice(0, n))
    out = w.coarsen(time=k, boundary="trim").mean()
    if "particle_count" in w:
        cnt = w["particle_count"]
        tot = cnt.coarsen(time=k, boundary="trim").sum()
        for v in w.data_vars:
            if v.startswith("velocity_") and w[v].dims == cnt.dims:
                num = (w[v].fillna(0.0) * cnt).coarsen(time=k, boundary="trim").sum()
                out[v] = (num / tot.where(tot > 0)).assign_attrs(w[v].attrs)
    if "time_bounds" in w.coords or "time_bounds" in w:
        tb = w["time_bounds"].values
        out = out.assign_coords(time_bounds=(("time", "bnds"), np.stack(
            [tb[0::k, 0], tb[k - 1::k, 1]], axis=1)))
    out.attrs = dict(w.attrs)
    return out



def group_tau(group: Group) -> Tuple[Optional[float], Optional[float]]:
    """(tau, dilation time t0) that count a group's observation windows: its own mixture fit,
    or the mixed case's for the starts that the study measures in those units (see
    :func:`assign_reference_windows`); (None, None) when there is neither."""
    if group.window_tau is not None:
        return group.window_tau
    if group.tau_fit is None:
        return None, None
    return float(group.tau_fit["tau_mixture"]), float(group.t0[0])


#: Starts whose observation windows (t0..2 tau, 2..4 tau) the study counts in the segregation
#: time of the well-mixed start of the same mixture: heavy near the base starts close to its
#: segregated state (its own centre-of-mass relaxation is short and small), light near the base
#: inverts, and the study sets both beside the mixed case in the same windows.
REFERENCE_WINDOW_STARTS = ("heavy_near_base", "light_near_base")


def assign_reference_windows(groups: List[Group]) -> None:
    """Give the heavy- and light-near-base starts, and identical particles tagged by height
    (whose centres of mass relax by mixing, not segregation), the (tau, t0) of the well-mixed
    binary case at the same angle and composition: of the same density ratio, and for the
    identical particles of rho = 3, the case the study sets beside them. Their own
    centre-of-mass fits stay in Table 1. Call after :func:`analyse_timescale` of every group."""
    mixed = {}
    for g in groups:
        if g.binary and g.arrangement == "mixed" and g.tau_fit is not None:
            mixed[(g.ratio_value, g.theta, round(g.f_light, 6))] = g
    for g in groups:
        equal = g.binary and g.ratio_value == 1.0
        if not g.binary or not (equal or g.arrangement in REFERENCE_WINDOW_STARTS):
            continue
        ref = mixed.get((3.0 if equal else g.ratio_value, g.theta, round(g.f_light, 6)))
        if ref is None:
            if not equal:
                g.notes.append("no well-mixed case of this mixture: windows in units of its own "
                               "tau")
            continue
        g.window_tau, g.window_source = group_tau(ref), ref.label
        tau, t0 = g.window_tau
        g.notes.append(f"windows in units of the mixed case's tau = {tau:.0f} (t0 = {t0:.0f}; "
                       f"{ref.label})")



def _fit_timescale(com: xr.DataArray, max_shift: int = defaults.MAX_SHIFT,
                   dilation: str = "sinking-maximum",
                   fractions=None) -> Tuple[xr.Dataset, Tuple[float, float]]:
    """Centre-of-mass fit started past the dilation period (``stable_start``); returns the fit
    and the located dilation time with its resolution."""
    fit = timescale.fit_center_of_mass(com, stable_start=True, max_shift=max_shift,
                                       dilation=dilation, fractions=fractions)
    return fit, (float(fit["dilation_time"]), float(fit["dilation_time_stderr"]))



def analyse_timescale(group: Group, opts: Optional[Options] = None) -> None:
    opts = opts or Options()
    ds = group.ds
    if "center_of_mass_y" not in ds:
        group.tau_reason = "no center_of_mass_y in the Dataset (sampling.fields lacks it)"
        return
    com = ds["center_of_mass_y"]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group.dilation = timescale.fit_dilation(com, group.composition)
    except Exception as e:  # noqa: BLE001 - a diagnostic; the sinking-maximum t0 still works
        group.notes.append(f"dilation fit failed ({reason_of(e)})")
    method = opts.dilation if group.dilation is not None else "sinking-maximum"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group.tau_fit, group.t0 = _fit_timescale(com, dilation=method,
                                                     fractions=group.composition)
    except Exception as e:  # noqa: BLE001 - reported in the table
        group.tau_reason = f"centre-of-mass fit failed ({reason_of(e)})"
        return
    if group.binary:
        # The separation y_L - y_H has no common-mode (bed height) part: one tau per mixture.
        sep = (com.sel(species=group.light) - com.sel(species=group.heavy)).expand_dims(
            species=["separation"])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                group.tau_separation = timescale.fit_center_of_mass(
                    sep, t0=float(group.tau_fit["t0"]))
        except Exception as e:  # noqa: BLE001
            group.notes.append(f"separation fit failed ({reason_of(e)})")
    tau = float(group.tau_fit["tau_mixture"])
    t_end = float(ds["time"].max())
    if not np.isfinite(tau) or tau <= 0:
        group.tau_fit, group.tau_reason = None, f"fit gave tau = {tau}"
    elif group.t0[0] + tau > t_end:
        group.notes.append(f"tau = {tau:.0f} exceeds the record after t0 (ends at {t_end:g}): "
                           "extrapolated, poorly constrained")
    if group.tau_fit is not None:
        rel = float(group.tau_fit["tau_stderr"].max() / group.tau_fit["tau"].min())
        if rel > TAU_REL_STDERR_FLAG:
            move = float(np.abs(group.tau_fit["y_inf"] - group.tau_fit["y0"]).max())
            group.notes.append(f"tau poorly constrained (standard error up to {100 * rel:.0f} % "
                               f"of it): the centres of mass move by only {move:.2g} d after "
                               "the fit start")



def analyse_steady(group: Group) -> None:
    """Choose the steady-state windows: from the start of the plateau on which the runner
    called the flow steady (its steady time is the plateau's end, ``RUNNER_PLATEAU_WINDOWS``
    windows after its start; a run stopped at steady state ends there) and after t0 + 3 tau,
    and no earlier than the first window from which the centres of mass stay within
    STEADY_DRIFT_ATOL to the end; a run without steady state gives its last windows, flagged."""
    ds = group.ds
    t = ds["time"].values
    n = t.size
    # Runs whose status lacks the runner's verdict (no status.json, a sweep-index entry) leave
    # the decision to the centre-of-mass fit; an explicit null means "not reached".
    verdicts = [r.status for r in group.runs if r.status and "steady_state_time" in r.status]
    not_reached = any(v["steady_state_time"] is None for v in verdicts)
    tau, t0 = group_tau(group)
    t_tau = t0 + STEADY_AFTER_TAU * tau if tau is not None else None
    starts, flags = [], []
    if verdicts and not not_reached:
        spacing = float(np.median(np.diff(t))) if n > 1 else 0.0
        starts.append(max(float(v["steady_state_time"]) for v in verdicts)
                      - RUNNER_PLATEAU_WINDOWS * spacing)
    if t_tau is not None:
        starts.append(t_tau)
    steady = True
    if not_reached:
        steady = False
        flags.append("status.json: steady state not reached")
    unfinished = sorted({str(r.status.get("state")) for r in group.runs
                         if r.status and r.status.get("state") not in (None, "finished")})
    if unfinished:
        flags.append(f"run state {'/'.join(unfinished)}: partial record")
    if any((r.status or {}).get("flow_regime") == "accelerating" for r in group.runs):
        steady = False
        flags.append("status.json: flow ACCELERATING (no steady flow at this angle)")
    if not verdicts and t_tau is None:
        steady = False
        flags.append("no steady-state verdict (status.json) and no tau: steady state unknown")
    start = max(starts) if starts else None
    if start is not None and np.sum(t >= start) < 1:
        steady = False
        flags.append(f"record ends at t = {t[-1]:g} before the steady start t = {start:g}")
    if steady and start is not None and "center_of_mass_y" in ds:
        sel, steady = _drift_free(t, ds["center_of_mass_y"], t >= start, flags)
    elif steady and start is not None:
        sel = t >= start
    if not (steady and start is not None):
        k = min(n, max(3, n // 5))
        sel = np.zeros(n, bool)
        sel[n - k:] = True
        flags.append(f"NOT STEADY: last {k} windows used")
    window = ds.isel(time=np.flatnonzero(sel))
    own = _own_steady_windows(group, t_tau) if steady and len(group.runs) > 1 else None
    seeds = None
    if own is not None:
        window, spans, seeds = own
        flags.append(f"{len(group.runs)} replicates averaged window by window over each one's "
                     f"own last {window.sizes['time']} steady windows (t = " + "; ".join(
                         f"{a:g}..{b:g}" for a, b in spans) + "): they stop at their own "
                     "steady times, so common late windows would hold fewer replicates")
    avg = window.mean("time", keep_attrs=True)
    H = float(profiles.layer_height(avg.expand_dims("time")).isel(time=0))
    group.steady = {"steady": bool(steady), "start": float(window["time"].values[0]),
                    "end": float(window["time"].values[-1]),
                    "n_windows": int(window.sizes["time"]), "window": window, "height": H,
                    "flags": flags}
    if seeds is not None:
        group.steady["seed_windows"] = seeds  # each replicate's own, for the seed-to-seed noise


def _own_steady_windows(group: Group, t_tau: Optional[float]):
    """Each replicate's own steady windows (the group's rule applied to the run alone: from
    the start of the plateau on which the runner called it steady, after t0 + 3 tau of the
    group, drift-free to its end), the last k of each (k the fewest any has), averaged window
    by window; ``(window, [(start, end) per run], [each run's own k windows])``, or None where
    a replicate has no steady verdict or no such windows (the group's common windows then
    stand)."""
    picks = []
    for r in group.runs:
        v = (r.status or {}).get("steady_state_time")
        d = r.ds
        if v is None or "center_of_mass_y" not in d or d.sizes.get("time", 0) < 2:
            return None
        t = d["time"].values
        spacing = float(np.median(np.diff(t)))
        start = float(v) - RUNNER_PLATEAU_WINDOWS * spacing
        if t_tau is not None:
            start = max(start, t_tau)
        sel = t >= start
        if not sel.any():
            return None
        sel, ok = _drift_free(t, d["center_of_mass_y"], sel, [])
        if not ok:
            return None
        picks.append((d, np.flatnonzero(sel)))
    k = min(idx.size for _, idx in picks)
    # labelled with the times of the run that ends last (the group's time grid)
    last = max(range(len(picks)), key=lambda i: float(picks[i][0]["time"].values[-1]))
    times = picks[last][0]["time"].values[picks[last][1][-k:]]
    parts, spans, own = [], [], []
    for d, idx in picks:
        w = d.isel(time=idx[-k:])
        own.append(w)
        spans.append((float(w["time"].values[0]), float(w["time"].values[-1])))
        parts.append(w.assign_coords(time=times))
    cat = xr.concat(parts, dim="replicate", coords="minimal", compat="override",
                    combine_attrs="override")
    window = cat.mean("replicate", keep_attrs=True, skipna=True)
    window.attrs = dict(group.ds.attrs)
    return window, spans, own



def _com_drift(t: np.ndarray, com: np.ndarray) -> float:
    """The largest change of any species' centre of mass across the span of ``t``, from a
    least-squares line (the runner's plateau measure, taichi_chute.steady)."""
    if t.size < 2:
        return 0.0
    slopes = np.polyfit(t - t.mean(), com, 1)[0]
    return float(np.max(np.abs(np.atleast_1d(slopes))) * (t[-1] - t[0]))


def _drift_free(t: np.ndarray, com: xr.DataArray, sel: np.ndarray,
                flags: List[str]) -> Tuple[np.ndarray, bool]:
    """Start the steady window no earlier than the first window from which no centre of mass
    drifts by more than STEADY_DRIFT_ATOL to the end of the record (keeping at least
    RUNNER_PLATEAU_WINDOWS windows); ``(sel, False)`` with a flag when no such start exists."""
    y = np.asarray(com.transpose("time", ...).values, float).reshape(t.size, -1)
    idx = np.flatnonzero(sel)
    drift = _com_drift(t[idx], y[idx])
    if drift <= STEADY_DRIFT_ATOL:
        return sel, True
    for k in idx[:max(0, idx.size - RUNNER_PLATEAU_WINDOWS) + 1]:
        if _com_drift(t[k:], y[k:]) <= STEADY_DRIFT_ATOL:
            flags.append(f"steady window starts at t = {t[k]:g}, not {t[idx[0]]:g}: a centre of "
                         f"mass drifts {drift:.2f} d over {t[idx[0]]:g}..{t[-1]:g} "
                         f"(> {STEADY_DRIFT_ATOL:g} d)")
            return t >= t[k], True
    flags.append(f"centres of mass still drifting: {drift:.2f} d over {t[idx[0]]:g}..{t[-1]:g} "
                 f"and > {STEADY_DRIFT_ATOL:g} d over every later window of "
                 f">= {RUNNER_PLATEAU_WINDOWS} windows")
    return sel, False


def analyse_diffusion(group: Group, opts: Optional[Options] = None) -> None:
    """D_avg and the measured b on the steady windows; choose the b the group's corrections and
    predictions use (the measured one by default, the study's when asked or when unmeasurable)."""
    opts = opts or Options()
    st = group.steady
    res: Dict[str, Any] = {}
    if "msd_y" not in group.ds:
        res["reason"] = "no msd_y in the Dataset (sampling.fields lacks 'msd')"
    else:
        try:
            w = st["window"]
            Dt = diffusivity_mod.diffusivity_from_msd(w)
            D = Dt.mean("time")
            gd = profiles.shear_rate(w, method=opts.derivative).mean("time")
            phi = profiles.total_packing_fraction(w).mean("time")
            mask = (phi > 0.1) & (w["y"] <= st["height"])
            D_avg, D_se = _layer_mean(Dt, mask)
            fb = diffusivity_mod.fit_diffusion_coefficient(D, gd, mask=mask)
            res = {"D": D, "shear_rate": gd, "mask": mask,
                   "D_avg": D_avg, "D_avg_se": D_se,
                   "n": int(np.isfinite(D.where(mask)).sum()),
                   "b": float(fb["b"]), "b_se": float(fb["b_stderr"])}
            res.update(_short_lag_diffusion(w, gd, mask))
        except Exception as e:  # noqa: BLE001
            res = {"reason": reason_of(e)}
    if "D_avg" in res and group.binary and group.ratio_value == 1.0:
        res["mixing"] = _mixing(group, st["height"])
    group.diffusion = res
    if opts.b == "measured":
        if "b" in res and np.isfinite(res["b"]) and res["b"] > 0:
            group.b_used, group.b_source = res["b"], "measured"
        else:
            group.b_used, group.b_source = STUDY_B, "study (b not measurable: " \
                + res.get("reason", "fit failed") + ")"
    else:
        group.b_used, group.b_source = float(opts.b), (
            "study" if float(opts.b) == STUDY_B else "given")



def _mixing(group: Group, height: float) -> Dict[str, Any]:
    """Identical particles tagged by height: D from the mixing of the two halves over the whole
    record (analysis.diffusivity.mixing_diffusivity), beside the MSD's D_avg."""
    if "center_of_mass_y" not in group.ds:
        return {"reason": "no center_of_mass_y"}
    com = group.ds["center_of_mass_y"]
    a, b = (com.sel(species=s) for s in group.species)
    try:
        fit = diffusivity_mod.mixing_diffusivity(b - a, height)
    except Exception as e:  # noqa: BLE001 - a diagnostic beside D_avg
        return {"reason": reason_of(e)}
    return {k: float(fit[k]) for k in ("mixing_time", "mixing_time_stderr", "diffusivity",
                                       "diffusivity_stderr", "fit_start", "height")}


def _layer_mean(D: xr.DataArray, mask: xr.DataArray) -> Tuple[float, float]:
    """Mean of D (time, y) over the masked strips, ± its standard error from the scatter of the
    per-window means (each a 20-time-unit average, long against the MSD lags: independent)."""
    per_window = np.asarray(D.where(mask).mean("y", skipna=True).values, float)
    per_window = per_window[np.isfinite(per_window)]
    se = (float(np.std(per_window, ddof=1) / np.sqrt(per_window.size))
          if per_window.size >= 2 else float("nan"))
    return float(D.mean("time").where(mask).mean(skipna=True)), se



def _short_lag_diffusion(w: xr.Dataset, shear_rate: xr.DataArray,
                         mask: xr.DataArray) -> Dict[str, Any]:
    """D_avg and b from the lags up to SHORT_MSD_LAG, and MSD/(2 lag) at every stored lag (how
    far the MSD is from diffusive), over the same strips and windows as the converged D_avg."""
    lags = np.asarray(w["lag"].values, float)
    out: Dict[str, Any] = {"short_lag": SHORT_MSD_LAG,
                           "apparent_by_lag": {float(l): _layer_mean(
                               diffusivity_mod.diffusivity_from_msd(w.sel(lag=[l])), mask)[0]
                               for l in lags}}
    if not np.any(lags <= SHORT_MSD_LAG * (1.0 + diffusivity_mod.LAG_RTOL)):
        out["short_reason"] = f"no MSD lag <= {SHORT_MSD_LAG:g} stored"
        return out
    Ds = diffusivity_mod.diffusivity_from_msd(w, max_lag=SHORT_MSD_LAG)
    out["D_avg_short"], out["D_avg_short_se"] = _layer_mean(Ds, mask)
    fb = diffusivity_mod.fit_diffusion_coefficient(Ds.mean("time"), shear_rate, mask=mask)
    out["b_short"], out["b_short_se"] = float(fb["b"]), float(fb["b_stderr"])
    return out



def _mono_window(r: Run) -> Tuple[xr.Dataset, bool, str]:
    """A monodisperse run's steady windows: from the start of the plateau on which the runner
    called it steady; else its last third, flagged."""
    ds = r.ds
    t = ds["time"].values
    spacing = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    st = r.steady_time
    if st is not None and np.any(t >= st - RUNNER_PLATEAU_WINDOWS * spacing - 1e-9):
        sel = t >= st - RUNNER_PLATEAU_WINDOWS * spacing - 1e-9
        return ds.isel(time=np.flatnonzero(sel)), True, ""
    k = max(1, t.size // 3)
    return ds.isel(time=slice(t.size - k, None)), False, f"NOT STEADY: last {k} windows used"


def analyse_rheology(mono: List[Run]) -> Dict[str, Any]:
    """mu(I), phi(I) of the particle force-based model, fitted to the steady windows of the
    monodisperse runs (each angle gives one (I, mu, phi) point of a steady chute, so three
    parameters need three angles or more); else the placeholder, with the reason.

    Returns ``rheology`` (Dataset or None for the placeholder), ``note``, ``runs`` (per run:
    theta, steady windows, bulk I, mu, phi as medians over the fitted strips) and ``local``
    (the strips' I, mu, phi per run, for the figure)."""
    out: Dict[str, Any] = {"rheology": None, "runs": [], "local": {},
                           "note": "default mu(I), phi(I) (analysis.rheology.DEFAULT_RHEOLOGY)"}
    usable = []
    for r in mono:
        row: Dict[str, Any] = {"run": r.name, "theta": r.theta}
        if (r.status or {}).get("flow_regime") == "accelerating":
            row["notes"] = "flow ACCELERATING: left out of the fit"
            out["runs"].append(row)
            continue
        try:
            w, steady, flag = _mono_window(r)
            loc = rheology.local_rheology(w.mean("time", keep_attrs=True).expand_dims("time"))
            loc = loc.isel(time=0)
            ok = (np.isfinite(loc["inertial_number"]) & np.isfinite(loc["friction_coefficient"])
                  & (loc["pressure"] > RHEOLOGY_MIN_PRESSURE) & (loc["y"] >= RHEOLOGY_Y_MIN))
            pts = {k: loc[k].values[ok.values] for k in ("inertial_number",
                                                          "friction_coefficient",
                                                          "packing_fraction")}
            if pts["inertial_number"].size == 0:
                raise ValueError("no strip above the base with pressure > "
                                 f"{RHEOLOGY_MIN_PRESSURE:g}")
            row.update({"window": (float(w["time"].values[0]), float(w["time"].values[-1])),
                        "steady": steady, "n_strips": int(pts["inertial_number"].size),
                        "I": float(np.median(pts["inertial_number"])),
                        "mu": float(np.median(pts["friction_coefficient"])),
                        "phi": float(np.median(pts["packing_fraction"])),
                        "notes": flag})
            out["local"][r.name] = pts
            usable.append((r, w))
        except Exception as e:  # noqa: BLE001
            row["notes"] = f"{NA}: {reason_of(e)}"
        out["runs"].append(row)
    angles = sorted({round(r.theta, 3) for r, _ in usable if np.isfinite(r.theta)})
    if len(angles) >= 3:
        try:
            rheo = rheology.fit_rheology([w for _, w in usable], min_pressure=RHEOLOGY_MIN_PRESSURE,
                                         y_range=(RHEOLOGY_Y_MIN, None))
            out["rheology"] = rheo
            out["note"] = (f"mu(I), phi(I) fitted to {len(usable)} monodisperse run(s) at theta "
                           "= " + ", ".join(f"{a:g}" for a in angles)
                           + (" (some NOT STEADY)" if not all(x["steady"] for x in out["runs"]
                                                               if "steady" in x) else ""))
        except Exception as e:  # noqa: BLE001
            out["note"] += f"; fit to the monodisperse runs failed ({reason_of(e)})"
    elif mono:
        out["note"] += (f"; {len(usable)} usable monodisperse run(s) at {len(angles)} angle(s) "
                        "are too few to fit mu(I) (needs >= 3 angles)")
    return out
