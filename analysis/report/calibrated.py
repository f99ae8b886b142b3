"""``--calibrated RUNS_DIR``: the runs of a second material (one chosen to match the study's
flow) analysed with our definitions and put beside the default material's values, never in
their place.

The study does not publish its contact constants, so a material is chosen on one measured
quantity, D_avg of rho = 3, f_L = 0.5 at 25 and 29 degrees (Table S1; the scan of
``analysis.flow_scan``). Those cells are the calibration's target, a fit: their marks are
shown but not tallied. Every other value of the calibrated runs (S_D, tau, A, B, the RMSDs, D_avg
of the other cases) is a test of the material, tallied apart from the default material's
headline counts.
"""
from __future__ import annotations

from typing import Any, Dict, List, Tuple

from .definitions import attach_definitions
from .marks import MARK_SPECS, is_counted
from .tables import Table

SUFFIX = "_calibrated"
WHAT = "calibrated material"
#: the case whose D_avg the material is chosen on: density ratio, f_L, the angles
CALIBRATION_TARGET = {"ratio": 3.0, "f_light": 0.5, "thetas": (25.0, 29.0), "quantity": "D_avg"}


def target_labels(groups) -> List[str]:
    """Labels of the groups whose D_avg the material was chosen to match."""
    t = CALIBRATION_TARGET
    return [g.label for g in groups
            if g.binary and abs(g.ratio_value - t["ratio"]) < 1e-6
            and abs(g.f_light - t["f_light"]) < 1e-6
            and any(abs(g.theta - th) < 1e-6 for th in t["thetas"])]


def is_target(table: str, row: Dict[str, Any], col: str, targets: List[str]) -> bool:
    return (table == "diffusivity" and col.startswith(CALIBRATION_TARGET["quantity"])
            and row.get("group") in targets)


def attach_calibrated(tables: Dict[str, Table], other: Dict[str, Table],
                      targets: List[str]) -> Tuple[int, Dict[str, Any]]:
    """The calibrated runs' values beside ours (``<col>_calibrated`` and its mark under the same
    rule, with our cells' spreads), and their tally: per table and in total, the marks of
    values that test the material (counted as the headline counts are, less the calibration
    target's cells). Returns (cells filled, tally)."""
    n = attach_definitions(tables, other, suffix=SUFFIX, what=WHAT)
    per: Dict[str, Dict[str, int]] = {}
    target_marks: List[Dict[str, Any]] = []
    for key, specs in MARK_SPECS.items():
        T = tables.get(key)
        if T is None:
            continue
        for row in T.rows:
            for col, _, mcol, _ in specs:
                m = row.get(mcol + SUFFIX)
                if not m or m.get("mark") not in ("reproduced", "differs"):
                    continue
                if is_target(key, row, col, targets):
                    m["text"] += " (the calibration's target)"
                    target_marks.append({"group": row.get("group"), "column": col,
                                         "mark": m["mark"]})
                    continue
                if not is_counted(key, row, col):
                    continue
                # out of the headline counts, but in the material's own tally
                m["text"] = m["text"].replace("[not counted]", "[calibrated tally]")
                c = per.setdefault(key, {"reproduced": 0, "differs": 0})
                c["reproduced" if m["mark"] == "reproduced" else "differs"] += 1
    total = {k: sum(c[k] for c in per.values()) for k in ("reproduced", "differs")}
    return n, {"per_table": per, "total": total, "target": target_marks,
               "target_definition": dict(CALIBRATION_TARGET, thetas=list(
                   CALIBRATION_TARGET["thetas"]))}


def attach_rheology(tables: Dict[str, Table], other: Dict[str, Table], where: str) -> None:
    """The calibrated material's own mu(I), phi(I), fitted to its monodisperse runs, beside the
    default's (``value_calibrated``); its particle force-based RMSDs use it. Nothing where
    either material has no fit."""
    T, O = tables.get("rheology"), other.get("rheology")
    if T is None or O is None:
        return
    by = {r.get("parameter"): r.get("value") for r in O.rows}
    if not any(isinstance(v, dict) and v.get("value") is not None for v in by.values()):
        return
    names = [c for c, _ in T.columns]
    if "value" + SUFFIX not in names:
        T.columns.insert(names.index("value") + 1, ("value" + SUFFIX, f"value ({WHAT})"))
    for row in T.rows:
        row["value" + SUFFIX] = by.get(row.get("parameter"))
    used = [x for x in O.notes if x.startswith("Used:")]
    T.notes.append(f"Column 'value ({WHAT})': the same fit to the monodisperse runs under "
                   f"`{where}`" + (f" ({used[0][len('Used: '):].split('. ')[0]})" if used else "")
                   + "; the calibrated column's particle force-based RMSDs use it.")


def calibrated_note(n: int, tally: Dict[str, Any], where: str, materials: List[str],
                    n_runs: int, has_rheology: bool) -> str:
    t = tally["total"]
    per = "; ".join(f"{k} {c['reproduced']} reproduced / {c['differs']} differ"
                    for k, c in tally["per_table"].items())
    target = ", ".join(f"{m['group']} {m['column']}: {m['mark']}" for m in tally["target"])
    return (f"Column '({WHAT})': {n_runs} run(s) under `{where}` ({'; '.join(materials)}), "
            f"analysed with the same options; {n} values beside the default material's, marked "
            "under the same rule with the default cells' spreads. The material was chosen on "
            "D_avg of rho = 3, f_L = 0.5 at 25 and 29 degrees"
            + (f" ({target}; a fit, not tallied)" if target else "")
            + f"; the rest tests it: {t['reproduced']} reproduced, {t['differs']} differ"
            + (f" ({per})" if per else "") + "."
            + ("" if has_rheology else " No monodisperse run of this material: its particle "
               "force-based rows use the default mu(I), phi(I) (analysis.rheology), not this "
               "material's."))
