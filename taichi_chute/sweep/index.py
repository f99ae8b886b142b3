"""``ROOT/index.json`` and ``ROOT/index.csv``: every run of a sweep with its parameters, output
file, status, wall time, attempts and error, rewritten atomically as runs complete (by each
sweep process over the root, with its own view: a run another process computes reads "running
elsewhere" until this one sees it finished).

Paths in them (``sweep``, ``root``, each run's ``directory``, ``output`` and ``log``) are
relative to the repository that holds ROOT (the nearest directory above it with a ``.git``), so
that a committed index names the same files on every checkout; ``paths_relative_to`` says so.
A root outside any repository keeps absolute paths (``paths_relative_to`` is null)."""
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


def repository_root(path: str):
    """The nearest directory at or above ``path`` holding ``.git`` (a directory, or the file of a
    worktree), or None."""
    d = os.path.abspath(path)
    while True:
        if os.path.exists(os.path.join(d, ".git")):
            return d
        up = os.path.dirname(d)
        if up == d:
            return None
        d = up


def _relative(path, base):
    if path is None or base is None:
        return path
    a = os.path.abspath(path)
    rel = os.path.relpath(a, base)
    # a path outside the repository stays absolute rather than climbing out with ../
    return a if rel == os.pardir or rel.startswith(os.pardir + os.sep) else rel


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class Index:
    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self.path_json = os.path.join(sweep.root, INDEX_JSON)
        self.path_csv = os.path.join(sweep.root, INDEX_CSV)
        self.base = repository_root(sweep.root)
        rel = lambda p: _relative(p, self.base)  # noqa: E731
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
                "directory": rel(r.directory),
                "output": rel(run_paths(r.directory).profiles),
                "status": "pending",
                "wall_time": old.get("wall_time"),
                "attempts": int(old.get("attempts") or 0),
                "error": None,
                "returncode": old.get("returncode"),
                "host": old.get("host"),
                "log": rel(os.path.join(r.directory, LOG_NAME)),
            }

    def write(self) -> None:
        os.makedirs(self.sweep.root, exist_ok=True)
        counts: Dict[str, int] = {}
        for e in self.runs.values():
            counts[e["status"]] = counts.get(e["status"], 0) + 1
        doc = {"sweep": _relative(self.sweep.path, self.base) if self.sweep.path else None,
               "root": _relative(self.sweep.root, self.base),
               "paths_relative_to": "repository root" if self.base else None,
               "updated": _now(), "counts": counts, "runs": self.runs}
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
