"""``--definitions study``: the values of a second analysis with the study's definitions put
beside ours, marked under the same rule, and the marks of ours they explain."""
from __future__ import annotations

from typing import Any, Dict, Tuple

from .tables import Table
from .marks import MARK_SPECS, ROW_KEYS, explain, mark


DEFINITIONS = ("ours", "study")
#: The columns a second analysis (``--definitions study``, ``--calibrated``) adds beside ours
#: besides the MARK_SPECS ones, unmarked (no published value): the t0 a tau is fitted from, and
#: the RMSDs of the models the study gives no number for.
STUDY_EXTRA_COLUMNS = {"timescale": ["t0"], "rmsd": ["linear", "particle_force"]}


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
