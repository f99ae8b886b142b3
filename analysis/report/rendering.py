"""Report assembly: every analysis, table and figure of one results directory, the marks
against the published values, and the two files written, tables.json and report.md. The
header's facts are in ``header``, the seed-to-seed spreads in ``spreads``, the study's
definitions beside ours in ``definitions`` and the command line in ``cli``."""
from __future__ import annotations

import datetime as _dt
import json
import os
import warnings
from typing import Any, Dict, List, Optional

import numpy as np

from .. import _checks, defaults, timescale
from .. import segregation as sg
from .published import PUBLISHED
from .discovery import (
    Group, Run, ensemble, family_label, find_run_dirs, group_runs, index_directory, load_run,
    reason_of, sweep_indexes
)
from .analyses import (
    STUDY_DEFINITIONS, Options, analyse_diffusion, analyse_rheology, analyse_steady,
    analyse_timescale, assign_reference_windows
)
from .segregation_fits import analyse_cd, analyse_quadratic, analyse_segregation_length
from .predictions import analyse_predictions
from .tables import (
    Table, finite_or_none, format_cell, markdown_table, table_cd, table_diffusivity,
    table_quadratic, table_rheology, table_rmsd, table_segregation_length, table_timescale
)
from .figures import Figures, make_figures, make_study_figures
from .marks import MARK_RULE, apply_marks, coverage, replicate_values, surface_height
from .header import build_header, header_markdown, run_row, run_scene
from . import calibrated as calibrated_mod
from .definitions import DEFINITIONS, attach_definitions, explain_by_definitions
# Of the spreads, those build_report uses, and those callers have long imported from here.
from .spreads import (  # noqa: F401
    borrowed_rmsd_spread, borrowed_spread, drag_spread, family_level_noise,
    replicate_level_noise, rmsd_level_noise, rmsd_spread, rmsd_ties
)


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return finite_or_none(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return str(o)


class ReportError(RuntimeError):
    """No runs to report on (the command line turns this into a message and exit status 2)."""



def make_options(bin_width=0.02, b=defaults.B, derivative=defaults.DERIVATIVE,
                 min_particles=sg.MIN_PARTICLES, dilation=defaults.DILATION,
                 out_of_sample=True, vseg_average=0.0) -> Options:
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
                   dilation=dilation, out_of_sample=bool(out_of_sample),
                   vseg_average=_checks.positive("vseg_average", vseg_average,
                                                 allow_zero=True))


def build_report(results_dir: str, out_dir: str, bin_width: float = 0.02,
                 b: Any = defaults.B, derivative: str = defaults.DERIVATIVE,
                 min_particles: float = sg.MIN_PARTICLES, dilation: str = defaults.DILATION,
                 out_of_sample: bool = True, error_bounds: Optional[str] = None,
                 definitions: str = "ours", calibrated: Optional[str] = None) -> Dict[str, Any]:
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
    error_bounds : str, optional
        The segregation-error benchmark's JSON that bounds the error of each contact set
        (default ``benchmarks/results/segregation_error.json`` of this repository).
    definitions : {"ours", "study"}
        "study": analyse the runs a second time with the study's definitions
        (analyses.STUDY_DEFINITIONS) and put each compared value beside ours, with its mark
        under the same rule (not counted).
    calibrated : str, optional
        A directory of runs of a second material, the one chosen to match the study's flow
        (``analysis.report.calibrated``): analysed with the same options, each compared value
        beside ours as a "(calibrated material)" column with its mark, tallied apart.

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
    _checks.choice("definitions", definitions, DEFINITIONS)
    # a bad second directory fails first, before anything is read or analysed
    cal_runs = _load_runs(calibrated)[0] if calibrated is not None else []
    runs, unreadable, indexes = _load_runs(results_dir)
    os.makedirs(out_dir, exist_ok=True)
    groups, mono = group_runs(runs)
    sd, cd, quad, pred, rheo, tables = _analyse(groups, mono, opts)
    F = Figures(out_dir)
    make_figures(F, groups, sd, cd, quad, pred, tables)
    make_study_figures(F, groups, sd, quad, pred, rheo, tables, opts)

    # ---- marks against the published values, with the replicate spread where there is one
    replicate_docs, replicate_notes = _replicate_tables(groups, mono, opts)
    depth = {id(r): surface_height(r.ds, **run_scene(r)) for r in runs}
    group_depth = {g.label: float(np.mean([depth[id(r)]["H"] for r in g.runs]))
                   for g in groups}
    theta_of = {g.label: g.theta for g in groups}
    replicates = replicate_values(replicate_docs)
    apply_marks(tables, lambda key, row: _row_depth(key, row, groups, group_depth), replicates,
                borrowed_spread(pred, theta_of, replicates, groups))
    study_note = ""
    if definitions == "study":
        sopts = make_options(bin_width, min_particles=min_particles, **STUDY_DEFINITIONS)
        # fresh groups: an analysis leaves its windows, fits and profiles on its groups
        fresh = [Group(g.ratio, g.composition, g.theta, g.arrangement, g.runs,
                       fidelity_tag=g.fidelity_tag) for g in groups]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                other = _analyse(fresh, mono, sopts)[-1]
            n = attach_definitions(tables, other)
            k = explain_by_definitions(tables)
            study_note = (f"Second column '(study's definitions)': {sopts.describe()}; {n} "
                          "values; marked under the same rule with our cells' spreads, not "
                          f"counted; {k} of our marks of |S_D| that differ are reproduced "
                          "there and read 'differs, explained'.")
        except Exception as e:  # noqa: BLE001 - the report stands on our definitions alone
            study_note = f"The study's definitions could not be analysed: {reason_of(e)}."
        for T in tables.values():
            T.notes.append(study_note)
    cal_doc, cal_note = None, ""
    if cal_runs:
        cal_doc, cal_note = _calibrated(tables, groups, cal_runs, calibrated, opts, error_bounds)
        for T in tables.values():
            T.notes.append(cal_note)
    cover = coverage(tables, groups, F.drawn)
    header = build_header(runs, depth, error_bounds)
    header["replicates"] = replicate_notes
    drag_doc, drag_note = drag_spread(tables["rmsd"].calibration,
                                      [d["rmsd"].calibration for d in replicate_docs
                                       if "rmsd" in d])
    if drag_note:
        tables["rmsd"].notes.append(drag_note)
    rmsd_note, gap_noise = rmsd_spread(pred)
    if rmsd_note:
        tables["rmsd"].notes.append(rmsd_note)
        tie_note = rmsd_ties(tables["rmsd"].rows, theta_of, gap_noise)
        if tie_note:
            tables["rmsd"].notes.append(tie_note)

    # ---- header: runs, fidelity, wall times
    label_of = {id(r): g.label for g in groups for r in g.runs}
    run_rows = [run_row(r, label_of.get(id(r), "monodisperse (rheology)")) for r in runs]
    fidelity = {}
    for key in ("k_n", "dt", "box", "n_particles", "duration", "window", "damping"):
        vals = sorted({str(format_cell(row[key])) for row in run_rows})
        fidelity[key] = vals
    walls = [row["wall_time_s"] for row in run_rows if row["wall_time_s"] is not None]
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    order = ["timescale", "segregation_length", "c_d", "quadratic", "diffusivity", "rheology",
             "rmsd"]
    where = _display_path(results_dir)
    doc = {"generated": now, "results_dir": where, "header": header,
           "mark_rule": MARK_RULE, "coverage": cover,
           "independent_marks": {
               "total": {k: sum(c["marks"][k] for c in cover) for k in COUNT_KEYS},
               "per_item": {c["item"]: {k: c["marks"][k] for k in COUNT_KEYS}
                            for c in cover if "marks" in c and any(c["marks"].values())}},
           "options": {"bin_width": opts.bin_width, "b": opts.b, "derivative": opts.derivative,
                       "min_particles": opts.min_particles, "dilation": opts.dilation,
                       "out_of_sample": opts.out_of_sample, "description": opts.describe(),
                       "definitions": definitions, "study_definitions": (
                           dict(STUDY_DEFINITIONS) if definitions == "study" else None)},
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
           "drag_calibration": {**tables["rmsd"].calibration, **drag_doc},
           "calibrated_material": cal_doc,
           "figure_failures": F.failed}
    doc = _jsonable(doc)
    with open(os.path.join(out_dir, "tables.json"), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
        fh.write("\n")

    md = ["# Reproduction report: density segregation in periodic chute flows", "",
          f"Generated {now} by `python -m analysis.report` from `{where}`.", ""]
    md += header_markdown(header)
    md += ["- **Marking rule**: `reproduced` when |ours - published| <= 2 sqrt(s_ours^2 + "
           "s_pub^2), s_ours the seed-to-seed spread (never below the fit error), s_pub the "
           "larger of the published value's rounding and the study's own seed noise (our "
           "relative seed spread times its value); inputs (b) and derived values (C_D, the "
           "mixture tau, Table 2's mean) shown but not counted; in full under Coverage.",
           "- " + headline_counts(cover)]
    md += ["", f"**{len(runs)} run(s) found** in {len(groups)} mixture group(s)"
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
    md += ["", "Analysis choices: " + opts.describe() + "."
           + (" " + study_note if study_note else "") + (" " + cal_note if cal_note else ""),
           ""]
    md += ["Published values: " + PUBLISHED["source"], ""]
    md += _coverage_md(cover)
    md += ["## Runs", ""]
    run_table = Table("runs", "runs", [("run", "run"), ("group", "group"), ("state", "state"),
                                       ("steady_state_time", "steady at t"),
                                       ("k_n", "k_n"), ("dt", "dt"), ("box", "box"),
                                       ("n_particles", "particles"), ("duration", "duration"),
                                       ("t_last", "last window t"),
                                       ("wall_time_s", "wall time [s]"),
                                       ("revision", "code revision"), ("notes", "notes")],
                      rows=run_rows)
    md += markdown_table(run_table)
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
        md += markdown_table(T) + [""]
        for p in T.figures:
            md.append(f"![{os.path.basename(p)}]({p})")
        if T.figures:
            md.append("")
    if F.failed:
        md += ["## Figures that could not be drawn", ""] + [f"- {x}" for x in F.failed] + [""]
    with open(os.path.join(out_dir, "report.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(md) + "\n")
    return doc


def _display_path(path: str) -> str:
    """Relative to the working directory when inside it, so a committed report names no
    machine; absolute otherwise."""
    where = os.path.abspath(path)
    rel = os.path.relpath(where)
    return where if rel.startswith(os.pardir) else rel


def _load_runs(results_dir: str):
    """The readable runs under results_dir, those that could not be read, and its sweep
    indexes; ReportError when there is no readable run."""
    if not os.path.isdir(results_dir):
        raise ReportError(f"results directory {results_dir!r} does not exist")
    dirs = find_run_dirs(results_dir)
    indexes = sweep_indexes(results_dir)
    index_entries = {}
    for ix in indexes:
        for name, e in (ix["doc"].get("runs") or {}).items():
            if e.get("directory"):
                index_entries[index_directory(e["directory"], ix["path"])] = {**e, "name": name}
    runs, unreadable = [], []
    for d in dirs:
        try:
            runs.append(load_run(d, results_dir, index_entries))
        except Exception as e:  # noqa: BLE001
            unreadable.append({"run": os.path.relpath(d, results_dir), "error": reason_of(e)})
    if not runs:
        why = (f"{len(unreadable)} profiles.nc file(s) could not be read: "
               + "; ".join(f"{u['run']}: {u['error']}" for u in unreadable)) if unreadable \
            else "no run directory (one holding profiles.nc) was found"
        raise ReportError(f"nothing to report under {results_dir!r}: {why}")
    return runs, unreadable, indexes


def _calibrated(tables, groups, cal_runs, calibrated_dir, opts, error_bounds):
    """The calibrated material's column (analysis.report.calibrated): its runs grouped and
    analysed on their own (their own monodisperse runs give their rheology, if any)."""
    cgroups, cmono = group_runs(cal_runs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        other = _analyse(cgroups, cmono, opts)[-1]
    targets = calibrated_mod.target_labels(groups)
    n, tally = calibrated_mod.attach_calibrated(tables, other, targets)
    where = _display_path(calibrated_dir)
    if cmono:
        calibrated_mod.attach_rheology(tables, other, where)
    cdepth = {id(r): surface_height(r.ds, **run_scene(r)) for r in cal_runs}
    sets = build_header(cal_runs, cdepth, error_bounds)["contact_sets"]
    materials = [s["description"] for s in sets]
    note = calibrated_mod.calibrated_note(n, tally, where, materials, len(cal_runs), bool(cmono))
    doc = {"results_dir": where, "n_runs": len(cal_runs), "runs": [r.name for r in cal_runs],
           "groups": [g.label for g in cgroups], "contact_sets": materials,
           "values": n, "marks": tally, "note": note}
    return doc, note


def _analyse(groups: List[Group], mono: List[Run], opts: Options):
    """Every analysis and table of one set of groups (the report's, or one replicate's)."""
    general_notes: List[str] = []
    for g in groups:
        try:
            g.ds, n = ensemble(g.runs)
            g.notes += n
        except Exception as e:  # noqa: BLE001
            g.ds = g.runs[0].ds
            g.notes.append(f"replicates not averaged ({reason_of(e)}): first run used")
        analyse_timescale(g, opts)
    assign_reference_windows(groups)
    for g in groups:
        try:
            analyse_steady(g)
        except Exception as e:  # noqa: BLE001 - e.g. no packing_fraction: tables say why
            t = g.ds["time"].values
            g.steady = {"steady": False, "start": float(t[0]), "end": float(t[-1]),
                        "n_windows": int(t.size), "window": g.ds, "height": float("nan"),
                        "flags": [f"NOT STEADY: no steady profile ({reason_of(e)})"]}
        analyse_diffusion(g, opts)
    sd = analyse_segregation_length(groups, opts.bin_width, opts)
    cd = analyse_cd(sd)
    quad = analyse_quadratic(groups, opts.bin_width, opts)
    rheo = analyse_rheology(mono)
    drag_cal: Dict[str, Any] = {}
    pred = analyse_predictions(groups, cd, sd, quad, rheo, opts, general_notes, drag_cal)
    tables = {t.key: t for t in (table_timescale(groups, opts),
                                 table_segregation_length(sd, groups, opts),
                                 table_cd(cd), table_quadratic(quad),
                                 table_diffusivity(groups, opts), table_rheology(rheo),
                                 table_rmsd(pred))}
    tables["rmsd"].notes += general_notes
    tables["rmsd"].calibration = drag_cal
    return sd, cd, quad, pred, rheo, tables


def _replicate_tables(groups: List[Group], mono: List[Run], opts: Options):
    """The tables of each replicate on its own: replicate k holds the k-th run of every group
    that has one, so that a cell's replicate values are those of the analyses where its row
    (same groups, same pooling) exists."""
    n = max((len(g.runs) for g in groups), default=0)
    if n < 2:
        return [], ("no group has >= 2 replicate runs: every spread is the quantity's own "
                    "standard error")
    out, failed = [], []
    for k in range(n):
        sub = [Group(g.ratio, g.composition, g.theta, g.arrangement, [g.runs[k]],
                     fidelity_tag=g.fidelity_tag) for g in groups if len(g.runs) > k]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out.append(_analyse(sub, mono, opts)[-1])
        except Exception as e:  # noqa: BLE001 - that replicate then adds no spread
            failed.append(f"replicate {k + 1}: {reason_of(e)}")
    reps = [f"{g.label}: {len(g.runs)}" for g in groups if len(g.runs) > 1]
    note = (f"{len(out)} replicate analyses; groups with replicates: " + "; ".join(reps))
    if failed:
        note += "; failed: " + "; ".join(failed)
    return out, note


def _row_depth(key: str, row: Dict[str, Any], groups: List[Group],
               group_depth: Dict[str, float]) -> Optional[float]:
    """Mean measured depth of the groups behind one table row (None when none is)."""
    if "group" in row:
        members = [g for g in groups if g.label == row["group"]]
    elif "family" in row:
        scope = str(row.get("scope") or "")
        fam = [g for g in groups if g.binary and family_label(g.family) == row["family"]]
        if scope.startswith("pooled"):
            comps = {c for c in scope[len("pooled"):].strip().split(",") if c}
            members = [g for g in fam if f"{g.f_light:g}" in comps]
        else:
            members = [g for g in fam if g.comp_label == scope]
    else:
        members = [g for g in groups if g.binary and g.theta == row.get("theta")
                   and g.arrangement == row.get("arrangement")]
    vals = [group_depth[g.label] for g in members if np.isfinite(group_depth[g.label])]
    return float(np.mean(vals)) if vals else None


COUNT_KEYS = ("reproduced", "differs, explained", "differs", "not run", "not measured",
              "not counted")


def headline_counts(cover: List[Dict[str, Any]]) -> str:
    """The independent marks (MARK_RULE) per table or figure and overall, one line."""
    def fmt(m):
        text = (f"{m['reproduced']} reproduced / {m['differs, explained']} differ, explained / "
                f"{m['differs']} differ")
        extra = [f"{m[k]} {k}" for k in ("not run", "not measured") if m[k]]
        return text + (" (" + ", ".join(extra) + ")" if extra else "")
    per = [(c["item"], c["marks"]) for c in cover
           if sum(c["marks"][k] for k in COUNT_KEYS if k != "not counted")]
    total = {k: sum(c["marks"].get(k, 0) for c in cover) for k in COUNT_KEYS}
    return ("**Independent marks: " + fmt(total) + "**; per item: "
            + "; ".join(f"{item} {fmt(m)}" for item, m in per)
            + f". Shown, not counted (inputs and derived values): {total['not counted']}.")


def _coverage_md(cover: List[Dict[str, Any]]) -> List[str]:
    md = ["## Coverage of the study's tables and figures", "", MARK_RULE, ""]
    md += [headline_counts(cover), ""]
    for c in cover:
        md.append(f"- **{c['item']}**: {c['what']}. Needs: {c['needs']}. "
                  f"**Status: {c['status']}**.")
    md.append("")
    return md
