"""The flow a material makes, run by run: a table to scan contact constants against a published
flow (the study's D_avg, Table S1), from the Datasets alone.

For each run, over the windows whose centres lie in ``time_range``: the flowing layer's height
H (``profiles.layer_height``), its mean shear rate (over the strips with phi > 0.1 below H),
the surface velocity (the mixture's v_x in the top strip with phi > 0.3, so a dilute
saltating top does not count), the bulk packing fraction (the strips between 0.2 H and 0.8 H),
and D_avg from the MSD at its longest stored lags and from lags <= 1 (the two the report
gives; the study does not say which it took), each with its standard error from the scatter
of the per-window values. Mean over strips and windows as the report's D_avg
(``analysis.report``), so the numbers compare with its tables.

    python -m analysis.flow_scan RUN_OR_ROOT... [--time-range 200 400] [--reference NAME]
        [--steady LONG_RUN...] [--out results/calibration_scan/scan]

A short run measures the flow of the still-mixed layer: at rho = 3, f_L = 0.5 the default
material's shear rate over t = 200..400 is 0.41 at 25 degrees and 0.35 once segregated (t =
2000..4000), so a scan compares materials by their ratio to the default over the same early
windows, and a material chosen on it is then checked at steady state.

``--reference`` names the run (or the name suffix, matched per angle: ``default``) the other
rows are divided by, angle by angle; ``--steady`` takes the reference material's long runs of
the same case (the study runs and their replicates), whose steady D_avg times each row's early
ratio to the reference estimates that row's steady D_avg against the study's; ``--out`` writes
PATH.json and PATH.md.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import xarray as xr

from . import diffusivity, profiles

#: the top strip whose velocity is the surface velocity holds at least this packing fraction
SURFACE_PACKING_FRACTION = 0.3
#: the study's D_avg of rho = 3, f_L = 0.5 (Table S1), by angle
PUBLISHED_D_AVG = {25.0: 0.0113, 29.0: 0.0321}


def _per_window_mean(da: xr.DataArray, mask: xr.DataArray):
    per = np.asarray(da.where(mask).mean("y", skipna=True).values, float)
    per = per[np.isfinite(per)]
    se = float(np.std(per, ddof=1) / np.sqrt(per.size)) if per.size >= 2 else float("nan")
    return float(np.mean(per)) if per.size else float("nan"), se


def flow_summary(ds: xr.Dataset, time_range=(200.0, 400.0), shear_rate_method="central",
                 short_lag: float = 1.0) -> Dict[str, Any]:
    """The flow of one run over the windows centred in ``time_range`` (see module doc)."""
    w = ds.sel(time=slice(*time_range))
    if w.sizes.get("time", 0) < 2:
        raise ValueError(f"fewer than two windows in time_range = {tuple(time_range)}; the "
                         f"record runs {float(ds.time.min()):g}..{float(ds.time.max()):g}")
    phi = profiles.total_packing_fraction(w)
    H = float(profiles.layer_height(w).mean())
    y = w["y"]
    layer = (phi > 0.1) & (y <= H)
    bulk = (y >= 0.2 * H) & (y <= 0.8 * H)
    out: Dict[str, Any] = {"time_range": [float(w.time.min()), float(w.time.max())],
                           "n_windows": int(w.sizes["time"]), "height": H}
    gd = profiles.shear_rate(w, method=shear_rate_method)
    out["shear_rate"], out["shear_rate_se"] = _per_window_mean(gd, layer)
    out["packing_fraction"], out["packing_fraction_se"] = _per_window_mean(phi, bulk)
    vx = profiles.mixture_velocity(w, "x")
    dense = phi > SURFACE_PACKING_FRACTION
    top = y.where(dense).max("y")  # per window
    surface = vx.where(y == top).max("y")
    out["surface_velocity"] = float(surface.mean())
    out["surface_velocity_se"] = float(surface.std(ddof=1) / math.sqrt(surface.size))
    if "msd_y" in w:
        D = diffusivity.diffusivity_from_msd(w)
        out["D_avg"], out["D_avg_se"] = _per_window_mean(D, layer)
        lags = np.asarray(w["lag"].values, float)
        if np.any(lags <= short_lag * (1.0 + diffusivity.LAG_RTOL)):
            Ds = diffusivity.diffusivity_from_msd(w, max_lag=short_lag)
            out["D_avg_short"], out["D_avg_short_se"] = _per_window_mean(Ds, layer)
    return out


def _theta(ds: xr.Dataset) -> Optional[float]:
    for k in ("theta_deg", "theta"):
        if k in ds.attrs:
            return float(ds.attrs[k])
    return None


def find_runs(paths: Sequence[str]) -> List[str]:
    """Run directories (holding profiles.nc) among ``paths`` and below them, sorted."""
    found = []
    for p in paths:
        if os.path.isfile(os.path.join(p, "profiles.nc")):
            found.append(p)
            continue
        for dirpath, _, files in os.walk(p):
            if "profiles.nc" in files:
                found.append(dirpath)
    return sorted(set(found))


def scan_table(runs: Sequence[str], time_range=(200.0, 400.0), reference: Optional[str] = None
               ) -> List[Dict[str, Any]]:
    rows = []
    for run in runs:
        with xr.open_dataset(os.path.join(run, "profiles.nc")) as ds:
            row = {"run": os.path.relpath(run), "name": os.path.basename(run.rstrip("/")),
                   "theta": _theta(ds)}
            try:
                row.update(flow_summary(ds.load(), time_range))
            except ValueError as exc:
                row["reason"] = str(exc)
        pub = PUBLISHED_D_AVG.get(row["theta"])
        if pub is not None and "D_avg" in row:
            row["D_avg_published"] = pub
            row["D_avg_vs_published"] = row["D_avg"] / pub
            if "D_avg_short" in row:
                row["D_avg_short_vs_published"] = row["D_avg_short"] / pub
        rows.append(row)
    if reference:
        for row in rows:
            ref = next((r for r in rows if r["theta"] == row["theta"]
                        and (r["name"] == reference or r["name"].startswith(reference + "_"))
                        and "reason" not in r), None)
            if ref is None or "reason" in row:
                continue
            row["reference"] = ref["name"]
            for k in ("shear_rate", "surface_velocity", "packing_fraction", "D_avg"):
                if k in row and k in ref:
                    row[f"{k}_vs_reference"] = row[k] / ref[k]
    return rows


def steady_reference(runs: Sequence[str], short_lag: float = 1.0) -> Dict[float, Dict[str, Any]]:
    """The reference material's steady flow per angle, from long runs of the same case (e.g.
    the study runs and their replicates): each run's summary over its steady windows (the
    runner's plateau, which ends at status.json's ``steady_state_time``, as the report takes
    it), averaged over the runs at one angle, with the standard error of that mean from the
    runs' scatter (a single run: its windows')."""
    from .report.published import RUNNER_PLATEAU_WINDOWS
    per: Dict[float, List[Dict[str, Any]]] = {}
    for run in runs:
        try:
            with open(os.path.join(run, "status.json")) as fh:
                t_steady = json.load(fh).get("steady_state_time")
        except (OSError, ValueError):
            t_steady = None
        if t_steady is None:
            raise ValueError(f"{run}: no steady_state_time in status.json; --steady takes runs "
                             "that reached steady state")
        with xr.open_dataset(os.path.join(run, "profiles.nc")) as ds:
            theta = _theta(ds)
            t = np.asarray(ds.time.values, float)
            spacing = float(np.median(np.diff(t)))
            start = float(t_steady) - RUNNER_PLATEAU_WINDOWS * spacing
            summ = flow_summary(ds.load(), (start, float(t[-1])), short_lag=short_lag)
        per.setdefault(theta, []).append({"run": os.path.relpath(run), **summ})
    out = {}
    for theta, rs in per.items():
        ref: Dict[str, Any] = {"runs": [r["run"] for r in rs]}
        for k in ("shear_rate", "surface_velocity", "packing_fraction", "D_avg", "D_avg_short"):
            vals = np.array([r[k] for r in rs if k in r], float)
            if vals.size == 0:
                continue
            ref[k] = float(vals.mean())
            ref[k + "_se"] = (float(vals.std(ddof=1) / math.sqrt(vals.size)) if vals.size > 1
                              else float(rs[0].get(k + "_se", float("nan"))))
        out[theta] = ref
    return out


def add_steady_estimates(rows: Sequence[Dict[str, Any]], steady: Dict[float, Dict[str, Any]]):
    """Each row's steady D_avg estimated as its early ratio to the reference (``scan_table``'s
    ``reference``) times the reference's steady D_avg at that angle, and that estimate against
    the study's. The assumption: a material changes the early and the steady flow in the same
    proportion; a material chosen on it is then run to steady state, which tests it."""
    by_name = {r["name"]: r for r in rows}
    for row in rows:
        ref_steady = steady.get(row.get("theta"))
        ref_early = by_name.get(row.get("reference", ""))
        if ref_steady is None or ref_early is None:
            continue
        pub = PUBLISHED_D_AVG.get(row["theta"])
        for k in ("D_avg", "D_avg_short"):
            if k not in row or k not in ref_early or k not in ref_steady:
                continue
            est = row[k] / ref_early[k] * ref_steady[k]
            row[k + "_steady_estimate"] = est
            if pub is not None:
                row[k + "_steady_estimate_vs_published"] = est / pub


def markdown(rows: Sequence[Dict[str, Any]]) -> str:
    steady = any("D_avg_steady_estimate" in r for r in rows)
    head = ("| run | theta | H | shear rate | surface v_x | phi bulk | D_avg | D_avg lags<=1 | "
            "D_avg / study | D_avg(<=1) / study | vs reference: shear rate, v_s, D_avg |"
            + (" steady estimate / study: D_avg, D_avg(<=1) |" if steady else ""))
    lines = [head, "|" + "---|" * (12 if steady else 11)]

    def pm(row, k, fmt):
        if k not in row:
            return "n/a"
        return f"{row[k]:{fmt}} ± {row.get(k + '_se', float('nan')):{fmt}}"

    for r in sorted(rows, key=lambda r: (r.get("theta") or 0, r["name"])):
        if "reason" in r:
            lines.append(f"| {r['name']} | {r.get('theta')} | {r['reason']} |" + " |" * 9)
            continue
        ref = ", ".join(f"{r[k + '_vs_reference']:.3f}" for k in
                        ("shear_rate", "surface_velocity", "D_avg") if k + "_vs_reference" in r)
        lines.append(
            f"| {r['name']} | {r['theta']:g} | {r['height']:.1f} | {pm(r, 'shear_rate', '.3f')} | "
            f"{pm(r, 'surface_velocity', '.2f')} | {pm(r, 'packing_fraction', '.3f')} | "
            f"{pm(r, 'D_avg', '.4f')} | {pm(r, 'D_avg_short', '.4f')} | "
            f"{r.get('D_avg_vs_published', float('nan')):.3f} | "
            f"{r.get('D_avg_short_vs_published', float('nan')):.3f} | {ref} |"
            + (f" {r.get('D_avg_steady_estimate_vs_published', float('nan')):.3f}, "
               f"{r.get('D_avg_short_steady_estimate_vs_published', float('nan')):.3f} |"
               if steady else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.flow_scan", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--time-range", type=float, nargs=2, default=(200.0, 400.0))
    ap.add_argument("--reference", default=None)
    ap.add_argument("--steady", nargs="+", default=None, metavar="RUN",
                    help="long runs of the reference material (the same case, run to steady "
                         "state): each row's steady D_avg is estimated from its early ratio to "
                         "the reference (needs --reference)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.steady and not a.reference:
        print("flow_scan: --steady needs --reference (the short run of the same material)",
              file=sys.stderr)
        return 2
    runs = find_runs(a.paths)
    if not runs:
        print("flow_scan: no run directory (with profiles.nc) under " + ", ".join(a.paths),
              file=sys.stderr)
        return 2
    rows = scan_table(runs, tuple(a.time_range), a.reference)
    steady = None
    if a.steady:
        try:
            steady = steady_reference(find_runs(a.steady))
        except ValueError as exc:
            print(f"flow_scan: --steady: {exc}", file=sys.stderr)
            return 2
        add_steady_estimates(rows, steady)
    text = markdown(rows)
    print(text)
    if a.out:
        os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
        for ext, body in ((".json", json.dumps({"time_range": list(a.time_range),
                                                "published_D_avg": PUBLISHED_D_AVG,
                                                "steady_reference": steady,
                                                "rows": rows}, indent=1, default=float)),
                          (".md", text + "\n")):
            tmp = a.out + ext + ".tmp"
            with open(tmp, "w") as fh:
                fh.write(body)
            os.replace(tmp, a.out + ext)
    return 0


if __name__ == "__main__":
    sys.exit(main())
