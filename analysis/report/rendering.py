"""Report assembly: tables.json, report.md and the command line."""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import sys
from typing import Any, Dict, List

import numpy as np

from .. import _checks, timescale
from .. import segregation as sg
from .published import NA, PUBLISHED
from .discovery import (
    Run, _ensemble, _get, _reason, _sweep_indexes, find_run_dirs, group_runs, load_run
)
from .analyses import (
    Options, analyse_cd, analyse_diffusion, analyse_predictions, analyse_quadratic,
    analyse_segregation_length, analyse_steady, analyse_timescale
)
from .tables import (
    Table, _finite, _fmt, _markdown_table, table_cd, table_diffusivity, table_quadratic,
    table_rmsd, table_segregation_length, table_timescale
)
from .figures import _Figures, make_figures


def _run_row(r: Run, group_label: str) -> Dict[str, Any]:
    c = r.config
    box = None
    bx, bz = _get(c, "scene", "box_x"), _get(c, "scene", "box_z")
    if bx is None:
        bx, bz = r.ds.attrs.get("box_x"), r.ds.attrs.get("box_z")
    if bx is not None:
        box = f"{float(bx):g} x {float(bz):g}"
    dt = r.ds.attrs.get("dt")
    st = r.status or {}
    t = r.ds["time"].values
    return {"run": r.name, "group": group_label, "state": st.get("state"),
            "steady_state_time": _finite(st.get("steady_state_time")),
            "flow_regime": st.get("flow_regime"),
            "k_n": _finite(_get(c, "contact", "k_n")),
            "damping": _get(c, "contact", "damping", default=r.ds.attrs.get("damping_convention")),
            "dt": _finite(dt) if dt is not None else None, "box": box,
            "n_particles": _get(c, "scene", "n_particles", default=r.ds.attrs.get("n_particles")),
            "duration": _finite(_get(c, "time", "duration")),
            "window": _finite(_get(c, "sampling", "window")),
            "t_last": float(t[-1]) if t.size else None, "windows": int(t.size),
            "arch": r.ds.attrs.get("arch"),
            "wall_time_s": _finite(st.get("wall_time")),
            "notes": "; ".join(r.notes)}



def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return _finite(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return str(o)



class ReportError(RuntimeError):
    """No runs to report on (the command line turns this into a message and exit status 2)."""



def make_options(bin_width=0.02, b="measured", derivative="central",
                 min_particles=sg.MIN_PARTICLES, dilation="mixture-plateau",
                 out_of_sample=True) -> Options:
    """Validated analysis choices (ValueError naming the option and its allowed values)."""
    if b != "measured":
        try:
            b = _checks.positive("b", b)
        except (TypeError, ValueError):
            raise ValueError(f"b must be 'measured' or a number > 0, got {b!r}") from None
    _checks.choice("derivative", derivative, ("central", "forward"))
    _checks.choice("dilation", dilation, timescale.DILATION_METHODS)
    return Options(bin_width=_checks.in_range("bin_width", bin_width, 0, 1, lo_open=True), b=b,
                   derivative=derivative,
                   min_particles=_checks.positive("min_particles", min_particles,
                                                  allow_zero=True),
                   dilation=dilation, out_of_sample=bool(out_of_sample))


def build_report(results_dir: str, out_dir: str, bin_width: float = 0.02,
                 b: Any = "measured", derivative: str = "central",
                 min_particles: float = sg.MIN_PARTICLES, dilation: str = "mixture-plateau",
                 out_of_sample: bool = True) -> Dict[str, Any]:
    """Analyse every run under ``results_dir`` and write report.md, tables.json and figures.

    Parameters
    ----------
    results_dir : str
        Searched recursively for run directories (holding ``profiles.nc``).
    out_dir : str
        Created if needed; receives ``report.md``, ``tables.json`` and ``figures/``.
    bin_width : float
        Width of the f_j bins for S_D and the quadratic fits (study: 0.02).
    b : "measured" or float
        Diffusion coefficient in D = b shear_rate d^2 for the diffusional correction and the
        continuum predictions: each run's own (MSD fit on its steady windows; the study's 0.041
        where it has no MSD) or one number for all (study: 0.041).
    derivative : {"central", "forward"}
        Shear rate and df/dy: central differences at the strip centres, or the study's forward
        differences (which belong half a strip higher).
    min_particles : float
        Floor of the diffusional correction (particles of the species per strip; 0: none).
    dilation : {"mixture-plateau", "sinking-maximum"}
        How the start t0 of the centre-of-mass fits is located (analysis.timescale).
    out_of_sample : bool
        Predict each composition with empirical-law parameters fitted without it, where the
        density ratio has other compositions.

    Returns
    -------
    dict
        What tables.json holds.

    Raises
    ------
    ReportError
        When ``results_dir`` does not exist or holds no readable run.
    """
    opts = make_options(bin_width, b, derivative, min_particles, dilation, out_of_sample)
    if not os.path.isdir(results_dir):
        raise ReportError(f"results directory {results_dir!r} does not exist")
    dirs = find_run_dirs(results_dir)
    indexes = _sweep_indexes(results_dir)
    index_entries = {}
    for ix in indexes:
        for name, e in (ix["doc"].get("runs") or {}).items():
            if e.get("directory"):
                index_entries[os.path.abspath(e["directory"])] = {**e, "name": name}
    runs, unreadable = [], []
    for d in dirs:
        try:
            runs.append(load_run(d, results_dir, index_entries))
        except Exception as e:  # noqa: BLE001
            unreadable.append({"run": os.path.relpath(d, results_dir), "error": _reason(e)})
    if not runs:
        why = (f"{len(unreadable)} profiles.nc file(s) could not be read: "
               + "; ".join(f"{u['run']}: {u['error']}" for u in unreadable)) if unreadable \
            else "no run directory (one holding profiles.nc) was found"
        raise ReportError(f"nothing to report under {results_dir!r}: {why}")
    os.makedirs(out_dir, exist_ok=True)
    groups, mono = group_runs(runs)
    general_notes: List[str] = []
    for g in groups:
        try:
            g.ds, n = _ensemble(g.runs)
            g.notes += n
        except Exception as e:  # noqa: BLE001
            g.ds = g.runs[0].ds
            g.notes.append(f"replicates not averaged ({_reason(e)}): first run used")
        analyse_timescale(g, opts)
        try:
            analyse_steady(g)
        except Exception as e:  # noqa: BLE001 - e.g. no packing_fraction: tables say why
            t = g.ds["time"].values
            g.steady = {"steady": False, "start": float(t[0]), "end": float(t[-1]),
                        "n_windows": int(t.size), "window": g.ds, "height": float("nan"),
                        "flags": [f"NOT STEADY: no steady profile ({_reason(e)})"]}
        analyse_diffusion(g, opts)
    sd = analyse_segregation_length(groups, bin_width, opts)
    cd = analyse_cd(sd)
    quad = analyse_quadratic(groups, bin_width, opts)
    pred = analyse_predictions(groups, cd, sd, quad, mono, opts, general_notes)

    tables = {t.key: t for t in (table_timescale(groups, opts),
                                 table_segregation_length(sd, groups, opts),
                                 table_cd(cd), table_quadratic(quad),
                                 table_diffusivity(groups, opts), table_rmsd(pred))}
    tables["rmsd"].notes += general_notes
    F = _Figures(out_dir)
    make_figures(F, groups, sd, cd, quad, pred, tables)

    # ---- header: runs, fidelity, wall times
    label_of = {id(r): g.label for g in groups for r in g.runs}
    run_rows = [_run_row(r, label_of.get(id(r), "monodisperse (rheology)")) for r in runs]
    fidelity = {}
    for key in ("k_n", "dt", "box", "n_particles", "duration", "window", "damping"):
        vals = sorted({str(_fmt(row[key])) for row in run_rows})
        fidelity[key] = vals
    walls = [row["wall_time_s"] for row in run_rows if row["wall_time_s"] is not None]
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    order = ["timescale", "segregation_length", "c_d", "quadratic", "diffusivity", "rmsd"]
    # Relative to the working directory when inside it, so a committed report names no machine.
    where = os.path.abspath(results_dir)
    rel = os.path.relpath(where)
    if not rel.startswith(os.pardir):
        where = rel
    doc = {"generated": now, "results_dir": where,
           "options": {"bin_width": opts.bin_width, "b": opts.b, "derivative": opts.derivative,
                       "min_particles": opts.min_particles, "dilation": opts.dilation,
                       "out_of_sample": opts.out_of_sample, "description": opts.describe()},
           "n_runs": len(runs), "n_groups": len(groups), "n_monodisperse": len(mono),
           "unreadable": unreadable, "fidelity": fidelity,
           "total_wall_time_s": float(sum(walls)) if walls else None,
           "runs": run_rows,
           "groups": [{"label": g.label, "runs": [r.name for r in g.runs],
                       "steady": bool(g.steady["steady"]), "steady_windows":
                       [g.steady["start"], g.steady["end"]], "flags": g.steady["flags"],
                       "notes": g.notes} for g in groups],
           "sweeps": [{"path": os.path.relpath(ix["path"], results_dir),
                       "counts": ix["doc"].get("counts"), "error": ix.get("error")}
                      for ix in indexes],
           "published": PUBLISHED,
           "tables": {k: {"title": tables[k].title, "columns": [c for c, _ in tables[k].columns],
                          "headers": [h for _, h in tables[k].columns],
                          "rows": [{c: row.get(c) for c, _ in tables[k].columns}
                                   for row in tables[k].rows],
                          "notes": tables[k].notes,
                          "figures": tables[k].figures} for k in order},
           "figure_failures": F.failed}
    doc = _jsonable(doc)
    with open(os.path.join(out_dir, "tables.json"), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
        fh.write("\n")

    md = ["# Reproduction report: density segregation in periodic chute flows", "",
          f"Generated {now} by `python -m analysis.report` from `{where}`.",
          "", f"**{len(runs)} run(s) found** in {len(groups)} mixture group(s)"
          + (f" and {len(mono)} monodisperse run(s)" if mono else "")
          + (f"; {len(unreadable)} unreadable" if unreadable else "") + ".", ""]
    md.append("Fidelity settings (from each run's config): " + "; ".join(
        f"{k} = {', '.join(v)}" for k, v in fidelity.items()) + ".")
    if walls:
        md.append(f"Wall time (status.json): {sum(walls):.0f} s in total, "
                  f"{min(walls):.0f}..{max(walls):.0f} s per run.")
    else:
        md.append("Wall time: not recorded (no finished status.json).")
    n_unsteady = sum(1 for g in groups if not g.steady["steady"])
    if n_unsteady:
        md.append(f"**{n_unsteady} group(s) did not reach steady state**: their last windows "
                  "stand in for the steady profile and are flagged NOT STEADY below.")
    md += ["", "Analysis choices: " + opts.describe() + ".", ""]
    md += ["Published values: " + PUBLISHED["source"], ""]
    md += ["## Runs", ""]
    run_table = Table("runs", "runs", [("run", "run"), ("group", "group"), ("state", "state"),
                                       ("steady_state_time", "steady at t"),
                                       ("k_n", "k_n"), ("dt", "dt"), ("box", "box"),
                                       ("n_particles", "particles"), ("duration", "duration"),
                                       ("t_last", "last window t"),
                                       ("wall_time_s", "wall time [s]"), ("notes", "notes")],
                      rows=run_rows)
    md += _markdown_table(run_table)
    if unreadable:
        md += ["", "Unreadable: " + "; ".join(f"`{u['run']}` ({u['error']})" for u in unreadable)]
    for ix in doc["sweeps"]:
        md += ["", f"Sweep index `{ix['path']}/index.json`: {ix['counts']}"]
    md += ["", "Groups: " + "; ".join(
        f"{g['label']} ({len(g['runs'])} run(s), steady windows t = {g['steady_windows'][0]:g}.."
        f"{g['steady_windows'][1]:g}{', NOT STEADY' if not g['steady'] else ''})"
        for g in doc["groups"]), ""]
    for i, k in enumerate(order, 1):
        T = tables[k]
        md += [f"## {i}. {T.title}", ""]
        md += [f"- {n}" for n in T.notes] + [""]
        md += _markdown_table(T) + [""]
        for p in T.figures:
            md.append(f"![{os.path.basename(p)}]({p})")
        if T.figures:
            md.append("")
    if F.failed:
        md += ["## Figures that could not be drawn", ""] + [f"- {x}" for x in F.failed] + [""]
    with open(os.path.join(out_dir, "report.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(md) + "\n")
    return doc



def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m analysis.report",
                                description="Regenerate the study's tables and figures from "
                                            "the runs under RESULTS_DIR.")
    p.add_argument("results_dir", metavar="RESULTS_DIR",
                   help="directory searched recursively for run directories (profiles.nc)")
    p.add_argument("--out", required=True, metavar="REPORT_DIR",
                   help="where report.md, tables.json and figures/ are written")
    p.add_argument("--bin-width", type=float, default=0.02,
                   help="f_j bin width for S_D and quadratic fits (default 0.02, the study's)")
    p.add_argument("--b", type=_b_arg, default="measured",
                   help="b in D = b shear_rate d^2: 'measured' (default: each run's own, from "
                        "its MSD) or a number, e.g. 0.041 (the study's)")
    p.add_argument("--derivative", choices=["central", "forward"], default="central",
                   help="shear rate and df/dy: central (default, at the strip centres) or "
                        "forward (the study's, half a strip off)")
    p.add_argument("--min-particles", type=float, default=sg.MIN_PARTICLES,
                   help="floor of the diffusional correction: particles of the species per "
                        f"strip (default {sg.MIN_PARTICLES:g}; 0 switches it off)")
    p.add_argument("--dilation", choices=list(timescale.DILATION_METHODS),
                   default="mixture-plateau",
                   help="start of the centre-of-mass fits (default mixture-plateau)")
    p.add_argument("--in-sample", action="store_true",
                   help="fit the empirical laws on all compositions, including the one "
                        "predicted (default: leave that composition out)")
    return p



def _b_arg(text: str):
    if text == "measured":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    return v



def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        make_options(args.bin_width, args.b, args.derivative, args.min_particles, args.dilation)
    except ValueError as e:  # before any compute
        print(f"analysis.report: {e}", file=sys.stderr)
        return 2
    try:
        doc = build_report(args.results_dir, args.out, bin_width=args.bin_width, b=args.b,
                           derivative=args.derivative, min_particles=args.min_particles,
                           dilation=args.dilation, out_of_sample=not args.in_sample)
    except ReportError as e:
        print(f"analysis.report: {e}", file=sys.stderr)
        return 2
    n_na = sum(1 for t in doc["tables"].values() for r in t["rows"]
               if str(r.get("notes") or "").startswith(NA))
    print(f"analysis.report: {doc['n_runs']} run(s), {doc['n_groups']} group(s) -> "
          f"{os.path.join(args.out, 'report.md')} ({len(doc['tables'])} tables, "
          f"{sum(len(t['figures']) for t in doc['tables'].values())} figures, "
          f"{n_na} 'not available' rows)")
    return 0
