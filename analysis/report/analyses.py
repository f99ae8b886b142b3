"""The analyses of the report: time scales, steady windows, diffusivity, S_D, C_D, quadratic fits, predictions."""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import xarray as xr

from .. import calibration, compare, continuum, defaults, fits, profiles, rheology, timescale
from .. import diffusivity as diffusivity_mod
from .. import segregation as sg
from .published import (
    CALIBRATION_CASE, NA, PUBLISHED, QUADRATIC_WINDOW, RUNNER_PLATEAU_WINDOWS, STEADY_AFTER_TAU,
    STEADY_DRIFT_ATOL, STUDY_B, T_F, TAU_REL_STDERR_FLAG
)
from .discovery import Group, Run, _families, _ratio_label, _reason, _scope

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



def _tau(group: Group) -> Tuple[Optional[float], Optional[float]]:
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
        g.window_tau, g.window_source = _tau(ref), ref.label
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
        group.notes.append(f"dilation fit failed ({_reason(e)})")
    method = opts.dilation if group.dilation is not None else "sinking-maximum"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group.tau_fit, group.t0 = _fit_timescale(com, dilation=method,
                                                     fractions=group.composition)
    except Exception as e:  # noqa: BLE001 - reported in the table
        group.tau_reason = f"centre-of-mass fit failed ({_reason(e)})"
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
            group.notes.append(f"separation fit failed ({_reason(e)})")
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
    tau, t0 = _tau(group)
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
            res = {"reason": _reason(e)}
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
        return {"reason": _reason(e)}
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



def _window(group: Group, lo_tau: float, hi_tau: float, *, from_t0: bool) -> Tuple[xr.Dataset, str]:
    """Windows ``max(t0, lo tau) .. hi tau`` with a note when the record is shorter."""
    tau, t0 = _tau(group)
    ds = group.ds
    t_end = float(ds["time"].max())
    w = sg.select_window_tau(ds, tau, start=lo_tau, end=hi_tau, t0=t0 if from_t0 else None)
    note = ""
    if hi_tau * tau > t_end + 1e-9:
        note = f"record ends at t = {t_end:g} < {hi_tau:g} tau = {hi_tau * tau:.0f}: truncated"
    return w, note



def _samples(group: Group, window: xr.Dataset, correction: bool,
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



def _fit_linear(samples: List[xr.Dataset], light: str, heavy: str,
                width: float) -> Dict[str, Any]:
    pooled = sg.pool_runs(samples)
    binned = sg.bin_by_concentration(pooled, width=width)
    fit = fits.fit_segregation_length(binned)
    S = {s: float(fit["segregation_length"].sel(species=s)) for s in (light, heavy)}
    se = {s: float(fit["segregation_length_stderr"].sel(species=s)) for s in (light, heavy)}
    mean = 0.5 * (abs(S[light]) + abs(S[heavy]))
    mean_se = 0.5 * math.hypot(se[light], se[heavy])
    return {"S": S, "se": se, "mean": mean, "mean_se": mean_se, "fit": fit, "samples": pooled,
            "binned": binned, "n_samples": int(pooled.sizes["sample"])}



def _fit_quad(samples: List[xr.Dataset], light: str, heavy: str, width: float,
              mode: str) -> Dict[str, Any]:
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
    for fam, members in _families(groups).items():
        if float(fam[0]) == 1.0:
            continue  # equal densities (tagged control): no density segregation to measure
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            key = (fam, tuple(g.slug for g in unit))
            res: Dict[float, Dict[str, Any]] = {}
            for tf in T_F:
                samples, used, notes, why = [], [], [], None
                for g in unit:
                    tau, t0 = _tau(g)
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
                        w, note = _window(g, 0.0, tf, from_t0=True)
                        samples.append(_samples(g, w, False, opts))
                        used.append(g)
                        if note:
                            notes.append(f"{g.comp_label}: {note}")
                    except Exception as e:  # noqa: BLE001
                        why = f"{g.label}: {_reason(e)}"
                        break
                if why is None and not samples:
                    why = "no composition has a window: " + "; ".join(notes)
                if why is None:
                    try:
                        r = _fit_linear(samples, unit[0].light, unit[0].heavy, width)
                        r["notes"] = notes
                        r["per_group"] = {g.slug: smp for g, smp in zip(used, samples)}
                        res[tf] = r
                        continue
                    except Exception as e:  # noqa: BLE001
                        why = f"fit failed ({_reason(e)})"
                res[tf] = {"reason": why}
            out[key] = {"family": fam, "groups": unit, "by_tf": res}
    return out



def _widest_per_family(entries: Dict) -> Dict[Tuple, Dict[str, Any]]:
    """The widest pooling available per family (all its compositions), of the S_D or the
    quadratic analyses (entries with "family" and "groups")."""
    best: Dict[Tuple, Dict] = {}
    for entry in entries.values():
        fam = entry["family"]
        if fam not in best or len(entry["groups"]) > len(best[fam]["groups"]):
            best[fam] = entry
    return best


_family_sd = _widest_per_family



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
    best = _family_sd(sd)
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
                res[tf] = {"reason": f"fit failed ({_reason(e)})", "rhos": rhos, "points": pts}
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
    for fam, members in _families(groups).items():
        if float(fam[0]) == 1.0:
            continue
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            samples, notes, why = [], [], None
            notes_by: Dict[str, List[str]] = {}
            for g in unit:
                if _tau(g)[0] is None:
                    why = f"{g.label}: no tau ({g.tau_reason})"
                    break
                try:
                    tau, _ = _tau(g)
                    t_end = float(g.ds["time"].max())
                    if QUADRATIC_WINDOW[0] * tau < t_end:
                        w, note = _window(g, *QUADRATIC_WINDOW, from_t0=False)
                    else:
                        w = g.steady["window"]
                        note = (f"record ends before 2 tau = {2 * tau:.0f}: last windows "
                                f"t = {g.steady['start']:g}..{g.steady['end']:g} used")
                    if not g.steady["steady"]:
                        note = "; ".join(x for x in (note, "NOT STEADY") if x)
                    samples.append(_samples(g, w, True, opts))
                    if note:
                        notes.append(f"{g.comp_label}: {note}")
                        notes_by[g.slug] = [f"{g.comp_label}: {note}"]
                except Exception as e:  # noqa: BLE001
                    why = f"{g.label}: {_reason(e)}"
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
                    entry[mode] = _fit_quad(samples, unit[0].light, unit[0].heavy, width, mode)
                except Exception as e:  # noqa: BLE001
                    entry[mode] = {"reason": f"fit failed ({_reason(e)})"}
            out[(fam, tuple(g.slug for g in unit))] = entry
    return out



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
    best = _family_sd(sd)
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
                rr = _fit_linear(others, g.light, g.heavy, opts.bin_width)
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
    widest = _widest_per_family(quad)
    pooled = widest.get((g.ratio, g.theta, "mixed")) or widest.get(g.family)
    if pooled is None:
        return None, None, None, "no quadratic fit for this rho/theta"
    others = [smp for slug, smp in pooled["per_group"].items() if slug != g.slug]
    if opts.out_of_sample and others:
        try:
            q = _fit_quad(others, g.light, g.heavy, opts.bin_width, "per-species")
        except Exception as e:  # noqa: BLE001
            return None, None, None, f"leave-one-out fit failed ({_reason(e)})"
        comps = [x.comp_label for x in pooled["groups"] if x.slug != g.slug]
        label, src = "out-of-sample", "A, B (ours, per-species, " + ", ".join(comps) + ")"
    else:
        q = pooled.get("per-species", {})
        if "A_LH" not in q:
            return None, None, None, q.get("reason", "no steady data")
        label = "in-sample" if g.slug in pooled["per_group"] else "out-of-sample"
        src = "A, B (ours, per-species, " + _scope(pooled["groups"]) + ")"
    coef_by = {g.light: (q["A_LH"], q["B_LH"]), g.heavy: (q["A_HL"], q["B_HL"])}
    return [v for s in g.species for v in coef_by[s]], src, label, None



def _own_quadratic_parameter(g: Group, quad: Dict, opts: Options):
    """Quadratic coefficients (species order) fitted on g's own steady data alone, the study's
    "parameters corresponding to the mixture composition" (Fig. 14b, Fig. 10c): in sample by
    construction. (None, reason) when g has no steady sample in its family's fit."""
    pooled = _widest_per_family(quad).get(g.family)
    own = (pooled or {}).get("per_group", {}).get(g.slug)
    if own is None:
        return None, "no steady sample of its own in the quadratic fits"
    try:
        q = _fit_quad([own], g.light, g.heavy, opts.bin_width, "per-species")
    except Exception as e:  # noqa: BLE001
        return None, f"own-composition fit failed ({_reason(e)})"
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
    fitted = _widest_per_family({k: e for k, e in quad.items() if "A_LH" in e.get(mode, {})})
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if rho[i] == rho[j]:
                return None, None, (f"species {g.species[i]} and {g.species[j]} have equal "
                                    "densities: no binary segregation parameters")
            label = _ratio_label(np.array([rho[i], rho[j]]))
            pooled = fitted.get((label, g.theta, "mixed"))
            if pooled is not None:
                q = pooled[mode]
                used[label] = f"rho={label} (ours, {_scope(pooled['groups'])})"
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
            return f"failed ({_reason(e)})"
        return "RMSD " + ", ".join(f"{s} {float(r.sel(species=s)):.3g}" for s in g.species)

    text = (f"the study's closure (drop-last: f_{last} = 1 - the others) with these fits: "
            + outcome(A, B))
    Ac, Bc, _ = _pair_quadratic_parameters(g, quad, mode="consistent")
    if Ac is not None:
        text += "; with our flux-consistent pair fits: " + outcome(Ac, Bc)
    return text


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
            row["notes"] = f"{NA}: {_reason(e)}"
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
            out["note"] += f"; fit to the monodisperse runs failed ({_reason(e)})"
    elif mono:
        out["note"] += (f"; {len(usable)} usable monodisperse run(s) at {len(angles)} angle(s) "
                        "are too few to fit mu(I) (needs >= 3 angles)")
    return out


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
            drag_note = f"c = 2.5 (default; calibration on {ref.label} failed: {_reason(e)})"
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
                res["reason"][m] = _reason(e)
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
                res["reason_own"] = _reason(e)
    return out
