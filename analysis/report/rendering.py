"""Report assembly: tables.json, report.md and the command line."""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import sys
import warnings
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .. import _checks, defaults, timescale
from .. import segregation as sg
from .published import NA, PUBLISHED
from .published import STUDY_DEPTH
from .discovery import (
    Group, Run, _ensemble, _family_label, _get, _reason, _sweep_indexes, find_run_dirs,
    group_runs, index_directory, load_run
)
from .analyses import (
    STUDY_DEFINITIONS, Options, analyse_cd, analyse_diffusion, analyse_predictions, analyse_quadratic,
    analyse_rheology, analyse_segregation_length, analyse_steady, analyse_timescale,
    assign_reference_windows
)
from .tables import (
    Table, _finite, _fmt, _markdown_table, table_cd, table_diffusivity, table_quadratic,
    table_rheology, table_rmsd, table_segregation_length, table_timescale
)
from .figures import _Figures, make_figures, make_study_figures
from .marks import (
    MARK_RULE, MARK_SPECS, ROW_KEYS, apply_marks, contact_set, coverage, depth_flag,
    describe_bound, describe_contacts, describe_material, error_bound, explain, mark,
    pair_material,
    replicate_values, same_contacts, surface_height
)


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


DEFINITIONS = ("ours", "study")
#: The columns a ``--definitions study`` analysis adds beside each compared value, besides the
#: MARK_SPECS ones: what moves them.
STUDY_EXTRA_COLUMNS = {"timescale": ["t0"]}


def _definition_key(table: str, row: Dict[str, Any]) -> Tuple:
    # the RMSD row's in/out-of-sample labels differ between the two analyses by design
    keys = ROW_KEYS[table] if table != "rmsd" else ("group", "species")
    return tuple(str(row.get(k)) for k in keys)


#: Tables whose marks may read "differs, explained by the study's definitions" when the study's
#: definitions reproduce the published value (MARK_RULE). Only |S_D|: it is fitted without the
#: diffusional correction, so the forward differences enter only through the shear rate; the
#: quadratic coefficients (and the RMSDs predicted with them) are at steady state almost all
#: diffusional correction, where a forward df/dy half a strip off sets them
#: (docs/study_depth.md): that column measures our placement of the difference, not the study's
#: definition.
EXPLAINED_BY_DEFINITIONS = ("segregation_length",)
STUDY_DEFINITIONS_TEXT = ("the study's definitions (t0 where the heavy centre of mass starts "
                          "to fall, forward differences, v_seg averaged over 100 time units)")


def explain_by_definitions(tables: Dict[str, Table], suffix: str = "_study") -> int:
    """Our marks of EXPLAINED_BY_DEFINITIONS that differ where the second column
    (:func:`attach_definitions`) reproduces: "differs, explained by the study's definitions".
    Returns how many."""
    n = 0
    for key in EXPLAINED_BY_DEFINITIONS:
        T = tables.get(key)
        if T is None:
            continue
        for row in T.rows:
            for _, _, mcol, _ in MARK_SPECS[key]:
                m = row.get(mcol)
                if m and m.get("counted", True):
                    n += explain(m, row.get(mcol + suffix), STUDY_DEFINITIONS_TEXT)
    return n


def attach_definitions(tables: Dict[str, Table], other: Dict[str, Table],
                       suffix: str = "_study", what: str = "study's definitions") -> int:
    """Put the values of a second analysis (``other``'s tables, the study's definitions) beside
    ours: for every compared column a column ``<col><suffix>`` and its mark ``<mark><suffix>``
    under the same rule with our cell's spreads (the seed noise of a quantity is taken to be
    the same under either definition); those marks are not counted. Returns the cells
    filled."""
    n = 0
    for key, specs in MARK_SPECS.items():
        T, O = tables.get(key), other.get(key)
        if T is None or O is None:
            continue
        by = {_definition_key(key, r): r for r in O.rows}
        header = dict(T.columns)
        added = []
        for col in STUDY_EXTRA_COLUMNS.get(key, []) + [c for c, *_ in specs]:
            added.append((col + suffix, f"{header.get(col, col)} ({what})"))
        for _, _, mcol, _ in specs:
            added.append((mcol + suffix, f"{header.get(mcol, mcol)} ({what})"))
        names = [c for c, _ in T.columns]
        pos = names.index("notes") if "notes" in names else len(names)
        T.columns[pos:pos] = [c for c in added if c[0] not in names]
        for row in T.rows:
            o = by.get(_definition_key(key, row))
            if o is None:
                continue
            for col in STUDY_EXTRA_COLUMNS.get(key, []):
                row[col + suffix] = o.get(col)
            for col, pcol, mcol, magnitude in specs:
                row[col + suffix] = o.get(col)
                m, pub = row.get(mcol), row.get(pcol)
                cell = o.get(col)
                v = cell.get("value") if isinstance(cell, dict) else cell
                if v is not None and magnitude:
                    v = abs(v)
                n += v is not None
                if pub is None or not isinstance(m, dict) or "spread" not in m:
                    continue
                row[mcol + suffix] = mark(v, float(pub), m["spread"], m["spread_source"],
                                          published_spread=m.get("published_spread"),
                                          published_source=m.get("published_source", ""),
                                          counted=False)
    return n


def build_report(results_dir: str, out_dir: str, bin_width: float = 0.02,
                 b: Any = defaults.B, derivative: str = defaults.DERIVATIVE,
                 min_particles: float = sg.MIN_PARTICLES, dilation: str = defaults.DILATION,
                 out_of_sample: bool = True, error_bounds: Optional[str] = None,
                 definitions: str = "ours") -> Dict[str, Any]:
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
    if not os.path.isdir(results_dir):
        raise ReportError(f"results directory {results_dir!r} does not exist")
    dirs = find_run_dirs(results_dir)
    indexes = _sweep_indexes(results_dir)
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
            unreadable.append({"run": os.path.relpath(d, results_dir), "error": _reason(e)})
    if not runs:
        why = (f"{len(unreadable)} profiles.nc file(s) could not be read: "
               + "; ".join(f"{u['run']}: {u['error']}" for u in unreadable)) if unreadable \
            else "no run directory (one holding profiles.nc) was found"
        raise ReportError(f"nothing to report under {results_dir!r}: {why}")
    os.makedirs(out_dir, exist_ok=True)
    groups, mono = group_runs(runs)
    sd, cd, quad, pred, rheo, tables = _analyse(groups, mono, opts)
    F = _Figures(out_dir)
    make_figures(F, groups, sd, cd, quad, pred, tables)
    make_study_figures(F, groups, sd, quad, pred, rheo, tables, opts)

    # ---- marks against the published values, with the replicate spread where there is one
    replicate_docs, replicate_notes = _replicate_tables(groups, mono, opts)
    depth = {id(r): surface_height(r.ds, **_scene(r)) for r in runs}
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
            study_note = f"The study's definitions could not be analysed: {_reason(e)}."
        for T in tables.values():
            T.notes.append(study_note)
    cover = coverage(tables, groups, F.drawn)
    header = _header(runs, depth, error_bounds)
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
    run_rows = [_run_row(r, label_of.get(id(r), "monodisperse (rheology)")) for r in runs]
    fidelity = {}
    for key in ("k_n", "dt", "box", "n_particles", "duration", "window", "damping"):
        vals = sorted({str(_fmt(row[key])) for row in run_rows})
        fidelity[key] = vals
    walls = [row["wall_time_s"] for row in run_rows if row["wall_time_s"] is not None]
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    order = ["timescale", "segregation_length", "c_d", "quadratic", "diffusivity", "rheology",
             "rmsd"]
    # Relative to the working directory when inside it, so a committed report names no machine.
    where = os.path.abspath(results_dir)
    rel = os.path.relpath(where)
    if not rel.startswith(os.pardir):
        where = rel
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
           "figure_failures": F.failed}
    doc = _jsonable(doc)
    with open(os.path.join(out_dir, "tables.json"), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
        fh.write("\n")

    md = ["# Reproduction report: density segregation in periodic chute flows", "",
          f"Generated {now} by `python -m analysis.report` from `{where}`.", ""]
    md += _header_md(header)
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
           + (" " + study_note if study_note else ""), ""]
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



def _analyse(groups: List[Group], mono: List[Run], opts: Options):
    """Every analysis and table of one set of groups (the report's, or one replicate's)."""
    general_notes: List[str] = []
    for g in groups:
        try:
            g.ds, n = _ensemble(g.runs)
            g.notes += n
        except Exception as e:  # noqa: BLE001
            g.ds = g.runs[0].ds
            g.notes.append(f"replicates not averaged ({_reason(e)}): first run used")
        analyse_timescale(g, opts)
    assign_reference_windows(groups)
    for g in groups:
        try:
            analyse_steady(g)
        except Exception as e:  # noqa: BLE001 - e.g. no packing_fraction: tables say why
            t = g.ds["time"].values
            g.steady = {"steady": False, "start": float(t[0]), "end": float(t[-1]),
                        "n_windows": int(t.size), "window": g.ds, "height": float("nan"),
                        "flags": [f"NOT STEADY: no steady profile ({_reason(e)})"]}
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


MODEL_COLUMNS = {"linear": "linear", "quadratic": "quadratic", "particle-force": "particle_force",
                 "quadratic-own": "quadratic_own"}


def rmsd_spread(pred: Dict[str, Dict[str, Any]]
                ) -> Tuple[str, Dict[float, Dict[str, float]]]:
    """The seed-to-seed noise of the RMSD, from the replicate groups: each model's prediction
    (its parameters held fixed) against each seed's own steady profile, first species of the
    group (the light one of a binary). Returns a note and, per angle, the standard deviation
    over seeds of the particle force-based RMSD minus each other model's (the noise of the gap
    between two models on one run: much of a profile's noise is common to both).
    ``("", {})`` without a replicate group."""
    parts, gaps = [], {}
    for g, vals in _seed_rmsd(pred):
        n = max(v.size for v in vals.values())
        bits = [f"{MODEL_COLUMNS[m].replace('_', ' ')} {v.mean():.3g} ± {np.std(v, ddof=1):.2g}"
                for m, v in vals.items()]
        pf = vals.get("particle-force")
        gap = {}
        if pf is not None:
            for m, v in vals.items():
                if m != "particle-force" and v.size == pf.size:
                    gap[MODEL_COLUMNS[m]] = float(np.std(pf - v, ddof=1))
            gaps.setdefault(g.theta, gap)
        parts.append(f"{g.label}: " + ", ".join(bits) + (
            "; particle force minus " + ", ".join(f"{m} ± {x:.2g}" for m, x in gap.items())
            if gap else "") + f" (n = {n})")
    if not parts:
        return "", {}
    return ("RMSD seed to seed (each model's prediction, parameters fixed, against each seed's "
            "own steady profile; mean ± standard deviation over seeds): " + "; ".join(parts)
            + "."), gaps


def _seed_rmsd(pred: Dict[str, Dict[str, Any]]):
    """(group, {model: RMSD of each seed}) of every replicate group, first species of the group
    (the light one of a binary)."""
    for r in pred.values():
        g, seeds = r["group"], r.get("seed_rmsd") or {}
        s = g.light if g.binary else g.species[0]
        vals = {m: np.asarray(v[s], float) for m, v in seeds.items() if s in v}
        if vals:
            yield g, vals


def rmsd_level_noise(pred: Dict[str, Dict[str, Any]]
                     ) -> Dict[float, Dict[str, Tuple[float, str]]]:
    """Per angle and model column, the standard deviation over seeds of the RMSD itself and
    where it comes from: the spread a single run's RMSD borrows for its mark (MARK_RULE). The
    first replicate group (in the report's order) of each angle with >= 2 seeds gives it."""
    out: Dict[float, Dict[str, Tuple[float, str]]] = {}
    for g, vals in _seed_rmsd(pred):
        for m, v in vals.items():
            if v.size >= 2:
                out.setdefault(float(g.theta), {}).setdefault(MODEL_COLUMNS[m], (
                    float(np.std(v, ddof=1)),
                    f"borrowed: seed-to-seed std of the {m} RMSD of {g.label} (n = {v.size})"))
    return out


#: Tables whose single-run cells borrow the relative seed-to-seed spread of the same column
#: (MARK_RULE): their values move with composition and density ratio (tau by 3x), their
#: relative noise much less.
BORROW_RELATIVE = ("timescale", "diffusivity")


def replicate_level_noise(replicates: Dict[Tuple, List[float]], groups: Sequence[Group]
                          ) -> Dict[Tuple, Tuple[float, str]]:
    """(table, angle, column, species) -> the relative seed-to-seed standard deviation of that
    column in the first replicate group (the report's order) of the angle, and where it comes
    from; species is None for tables with one row per group. ``replicates`` is the output of
    :func:`~analysis.report.marks.replicate_values`."""
    order = {g.label: (i, float(g.theta)) for i, g in enumerate(groups)}
    out: Dict[Tuple, Tuple[int, float, str]] = {}
    for (key, rkey, col), vals in replicates.items():
        if key not in BORROW_RELATIVE or rkey[0] not in order or len(vals) < 2:
            continue
        v = np.asarray(vals, float)
        if not np.all(np.isfinite(v)) or np.mean(v) == 0:
            continue
        i, theta = order[rkey[0]]
        species = rkey[1] if key == "timescale" else None
        rel = float(np.std(v, ddof=1) / abs(np.mean(v)))
        at = (key, theta, col, species)
        if at not in out or i < out[at][0]:
            what = col if species is None else f"{col} ({species})"
            out[at] = (i, rel, f"borrowed: seed-to-seed std of {what} of {rkey[0]}, "
                                f"{100 * rel:.1f} % (n = {v.size})")
    return {k: (rel, src) for k, (_, rel, src) in out.items()}


def borrowed_spread(pred: Dict[str, Dict[str, Any]], theta_of: Dict[str, float],
                    replicates: Dict[Tuple, List[float]], groups: Sequence[Group]):
    """The ``borrowed`` argument of :func:`apply_marks`: the RMSD's absolute seed spread
    (:func:`borrowed_rmsd_spread`) and, for the tables of BORROW_RELATIVE, the replicate
    group's relative spread of the same column and species at the row's angle, times the row's
    own value."""
    rmsd = borrowed_rmsd_spread(pred, theta_of)
    noise = replicate_level_noise(replicates, groups)
    family = family_level_noise(replicates)

    def borrowed(key, row, col):
        if key == "rmsd":
            return rmsd(key, row, col)
        if key in BORROW_FAMILY:
            return family(key, row, col)
        if key not in BORROW_RELATIVE or row.get("group") not in theta_of:
            return None
        cell = row.get(col)
        v = cell.get("value") if isinstance(cell, dict) else cell
        if v is None or not np.isfinite(v):
            return None
        species = row.get("species") if key == "timescale" else None
        got = noise.get((key, float(theta_of[row["group"]]), col, species))
        return None if got is None else (got[0] * abs(float(v)), got[1])
    return borrowed


#: Tables whose cells without replicates borrow the absolute seed spread of the same column in
#: the replicated composition of the same family (MARK_RULE): S_D and the quadratic
#: coefficients move little across one family's compositions, and A_HL crosses zero, where a
#: relative spread would mean nothing.
BORROW_FAMILY = ("segregation_length", "quadratic")


def family_level_noise(replicates: Dict[Tuple, List[float]]):
    """``borrowed(key, row, col)`` for BORROW_FAMILY: the seed-to-seed standard deviation of
    the column in the family's single-composition rows with >= 2 replicates (same t_f or fit
    mode; their mean where several have them), divided by sqrt(n) for a row pooled over n
    compositions; None where the family has no replicated composition."""
    def borrowed(key, row, col):
        if key not in BORROW_FAMILY:
            return None
        fam, scope = str(row.get("family")), str(row.get("scope") or "")
        third = str(row.get("t_f") if key == "segregation_length" else row.get("mode"))
        found = []
        for (k, rkey, c), vals in replicates.items():
            if k != key or c != col or rkey[0] != fam or rkey[2] != third:
                continue
            if not rkey[1].startswith("f_L=") or len(vals) < 2:
                continue
            v = np.abs(np.asarray(vals, float)) if key == "segregation_length" else \
                np.asarray(vals, float)
            if np.all(np.isfinite(v)):
                found.append((rkey[1], float(np.std(v, ddof=1)), v.size))
        if not found:
            return None
        sd = float(np.mean([f[1] for f in found]))
        n = len(scope[len("pooled "):].split(",")) if scope.startswith("pooled ") else 1
        where = ", ".join(f"{f[0]} (n = {f[2]})" for f in found)
        return sd / math.sqrt(n), (f"borrowed: seed-to-seed std of {col} of {fam} {where}"
                                   + (f", / sqrt({n}) pooled" if n > 1 else ""))
    return borrowed


def borrowed_rmsd_spread(pred: Dict[str, Dict[str, Any]], theta_of: Dict[str, float]):
    """The ``borrowed`` argument of :func:`apply_marks` for the RMSD table: a row's RMSD with no
    spread of its own takes the seed-to-seed one of the same model at the row's angle."""
    noise = rmsd_level_noise(pred)

    def borrowed(key, row, col):
        if key != "rmsd" or row.get("group") not in theta_of:
            return None
        return noise.get(float(theta_of[row["group"]]), {}).get(col)
    return borrowed


def rmsd_ties(rows: List[Dict[str, Any]], theta_of: Dict[str, float],
              gap_noise: Dict[float, Dict[str, float]]) -> str:
    """Where the particle force-based RMSD is not the smallest of a mixed-start row, whether its
    gap to the smallest is within the seed-to-seed noise of that gap at the same angle: a tie
    when gap < 2 sigma (``gap_noise``, from :func:`rmsd_spread`; a single run's noise, so an
    ensemble of seeds is judged generously). Empty where no row is lost."""
    cols = ("linear", "quadratic", "particle_force")
    n = best = 0
    ties, losses = [], []
    for r in rows:
        label = str(r.get("group") or "")
        if "mixed" not in label or label not in theta_of:
            continue
        v = {c: (r.get(c) or {}).get("value") for c in cols}
        if any(x is None for x in v.values()):
            continue
        n += 1
        other = min(("linear", "quadratic"), key=lambda c: v[c])
        if v["particle_force"] < v[other]:
            best += 1
            continue
        sigma = gap_noise.get(theta_of[label], {}).get(other)
        gap = v["particle_force"] - v[other]
        if sigma is None:
            losses.append(f"{label} ({other} by {gap:.2g}; no seed-to-seed noise at this angle)")
            continue
        (ties if gap < 2.0 * sigma else losses).append(
            f"{label} ({other} by {gap:.2g}, tie below {2.0 * sigma:.2g})")
    if not (ties or losses):
        return ""
    return (f"Against the seed-to-seed noise: the particle force-based RMSD is the smallest in "
            f"{best} of {n} mixed-start rows and tied with the smallest in {len(ties)} more"
            + (": " + "; ".join(ties) if ties else "")
            + ("; beaten beyond the noise in " + "; ".join(losses) if losses else "") + ".")


def drag_spread(main: Dict[str, Any], replicates: List[Dict[str, Any]]
                ) -> Tuple[Dict[str, Any], str]:
    """The drag c of each replicate analysis fitted on the same case as the report's (each on
    its own steady windows), their spread, and a note; ``({}, "")`` with fewer than two. The
    fit error of the averaged profile says nothing of how c moves from seed to seed."""
    if not main.get("case"):
        return {}, ""
    reps = [float(r["drag"]) for r in replicates
            if r.get("case") == main["case"] and np.isfinite(r.get("drag", np.nan))]
    if len(reps) < 2:
        return {}, ""
    spread = float(np.std(reps, ddof=1))
    out = {"case": main["case"], "drag": float(main["drag"]),
           "drag_stderr": float(main["drag_stderr"]), "replicates": reps,
           "replicate_spread": spread}
    note = (f"Drag c replicate by replicate ({main['case']}, each seed fitted alone on its own "
            "steady windows): " + ", ".join(f"{c:.3g}" for c in reps)
            + f"; replicate spread {spread:.2g} against the averaged profile's fit error "
            f"{float(main['drag_stderr']):.2g}.")
    return out, note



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
            failed.append(f"replicate {k + 1}: {_reason(e)}")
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
        fam = [g for g in groups if g.binary and _family_label(g.family) == row["family"]]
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



def _scene(r: Run) -> Dict[str, Any]:
    """Box and particle count of a run: its config's, else its Dataset's (as the runs table)."""
    return {k: _get(r.config, "scene", k, default=r.ds.attrs.get(k))
            for k in ("n_particles", "box_x", "box_z")}



def _species_of(r: Run) -> List[Dict[str, Any]]:
    """A run's species (name, density, diameter): its config's, else its Dataset's."""
    cfg = _get(r.config, "scene", "species", default=None) or []
    if len(cfg) == len(r.species):
        return [{"name": str(sp.get("name", n)), "density": float(sp.get("density", 1.0)),
                 "diameter": float(sp.get("diameter", 1.0))} for sp, n in zip(cfg, r.species)]
    return [{"name": n, "density": float(rho), "diameter": 1.0}
            for n, rho in zip(r.species, r.densities)]


def _header(runs: List[Run], depth: Dict[int, Dict[str, float]],
            error_bounds: Optional[str]) -> Dict[str, Any]:
    """Depth, box, particle count and contact set(s) of the runs, with the measured error
    bound of each contact set."""
    per_run = [{"run": r.name, **depth[id(r)]} for r in runs]
    H = np.array([d["H"] for d in per_run], float)
    Hn = np.array([d["H_from_count"] for d in per_run], float)
    ok = np.isfinite(H)
    H_mean = float(np.mean(H[ok])) if ok.any() else None
    scenes = [_scene(r) for r in runs]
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



def _header_md(h: Dict[str, Any]) -> List[str]:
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
    p.add_argument("--b", type=_b_arg, default=defaults.B,
                   help="b in D = b shear_rate d^2: 'measured' (default: each run's own, from "
                        "its MSD) or a number, e.g. 0.041 (the study's)")
    p.add_argument("--derivative", choices=["central", "forward"], default=defaults.DERIVATIVE,
                   help="shear rate and df/dy: central (default, at the strip centres) or "
                        "forward (the study's, half a strip off)")
    p.add_argument("--min-particles", type=float, default=sg.MIN_PARTICLES,
                   help="floor of the diffusional correction: particles of the species per "
                        f"strip (default {sg.MIN_PARTICLES:g}; 0 switches it off)")
    p.add_argument("--dilation", choices=list(timescale.DILATION_METHODS),
                   default=defaults.DILATION,
                   help="start of the centre-of-mass fits (default mixture-plateau)")
    p.add_argument("--definitions", choices=list(DEFINITIONS), default="ours",
                   help="study: analyse a second time with the study's definitions (t0 where "
                        "the heavy species' centre of mass starts to fall, forward "
                        "differences, v_seg averaged over 100 time units per strip, b = "
                        "0.041, in-sample fits) and show each value beside ours")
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
                           dilation=args.dilation, out_of_sample=not args.in_sample,
                           definitions=args.definitions)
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
