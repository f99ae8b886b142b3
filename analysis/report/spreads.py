"""The seed-to-seed spreads the marks are judged against: the RMSD's over replicate seeds, the
spread a single run borrows from the replicate group at its angle or in its family, the ties of
the particle force-based RMSD within that noise, and the drag c replicate by replicate."""
from __future__ import annotations

import math
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from .discovery import Group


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
