"""``ROOT/index.json`` and ``ROOT/index.csv``: every run of a sweep with its parameters, output
file, status, wall time, attempts and error, rewritten atomically as runs complete (by each
sweep process over the root, with its own view: a run another process computes reads "running
elsewhere" until this one sees it finished)."""
from __future__ import annotations

import csv
import datetime as _dt
import io as _io
import json
import os
from typing import Any, Dict, List

from ..io import run_paths, write_text_atomic
from .expand import Sweep
from .worker import LOG_NAME

INDEX_JSON = "index.json"
INDEX_CSV = "index.csv"


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class Index:
    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self.path_json = os.path.join(sweep.root, INDEX_JSON)
        self.path_csv = os.path.join(sweep.root, INDEX_CSV)
        previous = {}
        try:
            with open(self.path_json, encoding="utf-8") as fh:
                previous = json.load(fh).get("runs", {})
        except (OSError, ValueError):
            pass
        self.runs: Dict[str, Dict[str, Any]] = {}
        for r in sweep.runs:
            old = previous.get(r.name, {})
            self.runs[r.name] = {
                "parameters": r.parameters,
                "directory": r.directory,
                "output": run_paths(r.directory).profiles,
                "status": "pending",
                "wall_time": old.get("wall_time"),
                "attempts": int(old.get("attempts") or 0),
                "error": None,
                "returncode": old.get("returncode"),
                "host": old.get("host"),
                "log": os.path.join(r.directory, LOG_NAME),
            }

    def write(self) -> None:
        os.makedirs(self.sweep.root, exist_ok=True)
        counts: Dict[str, int] = {}
        for e in self.runs.values():
            counts[e["status"]] = counts.get(e["status"], 0) + 1
        doc = {"sweep": os.path.abspath(self.sweep.path) if self.sweep.path else None,
               "root": self.sweep.root, "updated": _now(), "counts": counts,
               "runs": self.runs}
        write_text_atomic(self.path_json, json.dumps(doc, indent=2, default=str) + "\n",
                          unique=True)
        keys: List[str] = []
        for e in self.runs.values():
            keys += [k for k in e["parameters"] if k not in keys]
        buf = _io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        cols = ["name", "status", "wall_time", "attempts", "output", "error"]
        w.writerow(cols + keys)
        for name, e in self.runs.items():
            w.writerow([name, e["status"], "" if e["wall_time"] is None else e["wall_time"],
                        e["attempts"], e["output"], e["error"] or ""] +
                       [_csv_value(e["parameters"].get(k, "")) for k in keys])
        write_text_atomic(self.path_csv, buf.getvalue(), unique=True)


def _csv_value(v):
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v
