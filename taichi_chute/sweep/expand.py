"""The sweep file and its expansion into named, validated runs (the language is described in
the package docstring, ``taichi_chute/sweep/__init__.py``)."""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from ..config import (Config, ConfigError, apply_overrides, config_from_dict, config_to_dict,
                      read_toml, toml_value)
from ..config._toml import tomllib

MAX_NAME = 80

SWEEP_KEYS = ("base", "root", "threads_per_run", "set", "labels", "grid")
BLOCK_KEYS = ("product", "zip", "set", "name")
# The sweep decides where each run writes; a grid that set it would make runs overwrite
# each other.
RESERVED_KEYS = ("output.directory",)


class SweepError(ConfigError):
    """A bad sweep file or an expanded config that does not validate (one line)."""


@dataclass
class RunSpec:
    name: str
    parameters: Dict[str, Any]        # varied + block-fixed keys -> values, in name order
    overrides: List[str]              # key=value strings applied to the base, in order
    directory: str                    # absolute
    config: Optional[Config] = None   # the validated expanded config

    @property
    def raw(self) -> Dict[str, Any]:
        return config_to_dict(self.config)


@dataclass
class Sweep:
    path: Optional[str]
    base: Dict[str, Any]
    root: str                          # absolute
    runs: List[RunSpec] = field(default_factory=list)
    threads_per_run: Optional[int] = None


def _flatten(d: Mapping[str, Any], where: str) -> Dict[str, Any]:
    """``{"scene": {"theta": v}}`` (what TOML makes of a bare dotted key) -> ``{"scene.theta": v}``.
    """
    out: Dict[str, Any] = {}

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, dict):
                walk(v, key)
            else:
                out[key] = v
    if not isinstance(d, dict):
        raise SweepError(where, f"expected a table, got {type(d).__name__}")
    walk(d, "")
    return out


def toml_literal(v: Any) -> str:
    """A TOML value literal for ``apply_overrides`` (which parses ``key=<TOML value>``)."""
    try:
        return toml_value(v)
    except TypeError:
        raise SweepError("value", f"cannot pass {v!r} ({type(v).__name__}) as a config value") \
            from None


def format_value(v: Any) -> str:
    """How a parameter value appears in a run name: 3.0 -> 3, 0.5 -> 0.5, [1, 2] -> 1-2."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e15:
            return str(int(v))
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "-".join(format_value(x) for x in v)
    if isinstance(v, dict):
        return _short_hash(v)
    return str(v)


def sanitize(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._+=-]+", "-", name)
    s = re.sub(r"-{2,}", "-", s).strip("-.")
    return s


def _short_hash(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha1(text.encode("utf-8")).hexdigest()[:8]


def default_label(key: str) -> str:
    """``scene.theta`` -> ``theta``; ``scene.species[1].density`` -> ``density1``."""
    parts = key.split(".")
    last = re.sub(r"\[(\d+)\]", r"\1", parts[-1])
    idx = "".join(re.findall(r"\[(\d+)\]", ".".join(parts[:-1])))
    return sanitize(last + idx)


class _NameValue:
    """A parameter value inside a name template: ``{fL}`` gives format_value's text and
    ``{fL:.2g}`` the usual format spec."""

    def __init__(self, v):
        self.v = v

    def __format__(self, spec):
        return format_value(self.v) if not spec else format(self.v, spec)


def _block_rows(block: dict, where: str) -> Tuple[List[str], List[Dict[str, Any]]]:
    """Varied keys of one [[grid]] block and its runs (key -> value), product x zip rows."""
    product = _flatten(block.get("product", {}), f"{where}.product")
    zipped = _flatten(block.get("zip", {}), f"{where}.zip")
    axes: List[List[Dict[str, Any]]] = []
    for k, vals in product.items():
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"{where}.product.{k}", "expected a non-empty list of values")
        if len(set(map(toml_literal, vals))) != len(vals):
            raise SweepError(f"{where}.product.{k}", f"repeats a value in {vals!r}")
        axes.append([{k: v} for v in vals])
    if zipped:
        lengths = {}
        for k, vals in zipped.items():
            if k in product:
                raise SweepError(f"{where}.zip.{k}", "is also in product; vary a key once")
            if not isinstance(vals, list) or not vals:
                raise SweepError(f"{where}.zip.{k}", "expected a non-empty list of values")
            lengths[k] = len(vals)
        if len(set(lengths.values())) != 1:
            desc = ", ".join(f"{k} has {n}" for k, n in lengths.items())
            raise SweepError(f"{where}.zip", f"lists must have equal lengths ({desc})")
        n = next(iter(lengths.values()))
        axes.append([{k: zipped[k][i] for k in zipped} for i in range(n)])
    rows = []
    for combo in itertools.product(*axes):
        row: Dict[str, Any] = {}
        for part in combo:
            row.update(part)
        rows.append(row)
    return list(product) + list(zipped), rows


def _check_key(key: str, where: str) -> None:
    if key in RESERVED_KEYS:
        raise SweepError(where, f"{key} is set by the sweep (ROOT/NAME); set root instead")
    # a typo in a grid key must fail here, naming the sweep-file entry, not in every run
    try:
        apply_overrides({}, [f"{key}=0"])
    except ConfigError as exc:
        if "index out of range" in str(exc):
            return  # species[i] of a base that has them; checked when the configs are built
        raise SweepError(where, str(exc)) from None


def _load_base(doc: dict, sweep_dir: str, where: str) -> Dict[str, Any]:
    base = doc.get("base", {})
    if isinstance(base, str):
        path = base if os.path.isabs(base) else os.path.join(sweep_dir, base)
        try:
            with open(path, "rb") as fh:
                return tomllib.load(fh)
        except FileNotFoundError:
            raise SweepError(f"{where}: base", f"no such config file {path}") from None
        except tomllib.TOMLDecodeError as exc:
            raise SweepError(f"{where}: base",
                             f"{path}: invalid TOML: {str(exc).splitlines()[0]}") from None
    if not isinstance(base, dict):
        raise SweepError(f"{where}: base", "expected a config file path or a [base] table")
    return copy.deepcopy(base)


def parse_sweep(doc: Dict[str, Any], *, path: Optional[str] = None,
                cli_overrides: Sequence[str] = (), root: Optional[str] = None,
                threads_per_run: Optional[int] = None, validate: bool = True) -> Sweep:
    """Expand a parsed sweep file into named, validated runs (see the package docstring)."""
    where = path or "sweep"
    sweep_dir = os.path.dirname(os.path.abspath(path)) if path else os.getcwd()
    for k in doc:
        if k not in SWEEP_KEYS:
            raise SweepError(f"{where}: {k}", f"unknown key (allowed: {', '.join(SWEEP_KEYS)})")
    base = _load_base(doc, sweep_dir, where)
    if root is None:
        root = doc.get("root")
        if root is None:
            stem = os.path.splitext(os.path.basename(path))[0] if path else "sweep"
            root = os.path.join("out", "sweeps", stem)
    if not isinstance(root, str) or not root.strip():
        raise SweepError(f"{where}: root", "expected a directory path")
    root = os.path.abspath(root)

    tpr = threads_per_run if threads_per_run is not None else doc.get("threads_per_run")
    if tpr is not None and (isinstance(tpr, bool) or not isinstance(tpr, int) or tpr < 1):
        raise SweepError(f"{where}: threads_per_run", f"expected an integer >= 1, got {tpr!r}")

    common = _flatten(doc.get("set", {}), f"{where}: set")
    for k in common:
        _check_key(k, f"{where}: set")
    labels_raw = _flatten(doc.get("labels", {}), f"{where}: labels")
    labels: Dict[str, str] = {}
    for k, v in labels_raw.items():
        if not isinstance(v, str):
            raise SweepError(f"{where}: labels.{k}", f"expected a string, got {v!r}")
        labels[k] = sanitize(v) if v else ""

    cli = list(cli_overrides)
    cli_keys = []
    for item in cli:
        if "=" not in item:
            raise SweepError(str(item), "override must look like key=value, e.g. scene.theta=29")
        k = item.split("=", 1)[0].strip()
        _check_key(k, "--set")
        cli_keys.append(k)

    grid = doc.get("grid")
    if grid is None:
        grid = [{}]  # the base alone: a sweep of one run
    if not isinstance(grid, list) or not all(isinstance(b, dict) for b in grid):
        raise SweepError(f"{where}: grid", "expected [[grid]] blocks")

    runs: List[RunSpec] = []
    for bi, block in enumerate(grid):
        bwhere = f"{where}: grid[{bi}]"
        for k in block:
            if k not in BLOCK_KEYS:
                raise SweepError(f"{bwhere}.{k}",
                                 f"unknown key (allowed: {', '.join(BLOCK_KEYS)})")
        varied, rows = _block_rows(block, bwhere)
        fixed = _flatten(block.get("set", {}), f"{bwhere}.set")
        for k in varied:
            _check_key(k, bwhere)
            if k in cli_keys:
                raise SweepError(f"--set {k}", "is varied by the grid; a run name would not "
                                               "match its config")
        for k in fixed:
            _check_key(k, f"{bwhere}.set")
        template = block.get("name")
        if template is not None and not isinstance(template, str):
            raise SweepError(f"{bwhere}.name", "expected a string template")
        if not varied and template is None:
            if len(grid) > 1:
                raise SweepError(f"{bwhere}", "varies nothing; give it a name")
            # a sweep of the base alone (plus [set]) is one run named after the file
            template = os.path.splitext(os.path.basename(path))[0] if path else "run"
        label_of = _labels_for(list(fixed) + varied, labels)
        for row in rows:
            params_all = {**fixed, **row}
            name = _run_name(row, params_all, label_of, labels, varied, template, bwhere)
            order = [k for k in labels if k in params_all] + \
                    [k for k in params_all if k not in labels]
            params = {k: params_all[k] for k in order}
            overrides = [f"{k}={toml_literal(v)}" for k, v in common.items()]
            overrides += [f"{k}={toml_literal(v)}" for k, v in fixed.items()]
            overrides += [f"{k}={toml_literal(v)}" for k, v in row.items()]
            overrides += cli
            runs.append(RunSpec(name, params, overrides, os.path.join(root, name)))

    seen: Dict[str, RunSpec] = {}
    for r in runs:
        if r.name in seen:
            raise SweepError(f"{where}: run {r.name}",
                             f"name used twice (parameters {seen[r.name].parameters} and "
                             f"{r.parameters}); add a label or a name template")
        seen[r.name] = r
    sweep = Sweep(path, base, root, runs, tpr)
    if validate:
        for r in runs:
            r.config = build_config(sweep, r)
    return sweep


def _labels_for(keys: Sequence[str], labels: Mapping[str, str]) -> Dict[str, str]:
    out = {k: labels.get(k, default_label(k)) for k in keys}
    # keys whose default labels collide are spelled out in full rather than giving two runs
    # the same name
    used: Dict[str, List[str]] = {}
    for k, lab in out.items():
        if lab:
            used.setdefault(lab, []).append(k)
    for lab, ks in used.items():
        if len(ks) > 1:
            for k in ks:
                if k not in labels:
                    out[k] = sanitize(k.replace(".", "-").replace("[", "").replace("]", ""))
    return out


def _run_name(row, params_all, label_of, labels, varied, template, where) -> str:
    if template is not None:
        values = {lab: _NameValue(params_all[k]) for k, lab in label_of.items() if lab}
        try:
            name = template.format_map(values)
        except KeyError as exc:
            raise SweepError(f"{where}.name", f"template names {exc.args[0]!r}, which is not a "
                                              f"label of this block (have: "
                                              f"{', '.join(values) or 'none'})") from None
        except (ValueError, IndexError) as exc:
            raise SweepError(f"{where}.name", f"bad template {template!r}: {exc}") from None
    else:
        order = [k for k in labels if k in row] + [k for k in varied if k not in labels]
        name = "_".join(f"{label_of[k]}{format_value(row[k])}" for k in order if label_of[k])
    name = sanitize(name)
    if not name:
        raise SweepError(where, "gives a run an empty name; add labels or a name template")
    if len(name) > MAX_NAME:
        name = name[:MAX_NAME - 9].rstrip("-._") + "_" + _short_hash(params_all)
    return name


def build_config(sweep: Sweep, run: RunSpec) -> Config:
    """The run's validated config: base + overrides, writing into ROOT/NAME."""
    try:
        raw = apply_overrides(sweep.base, run.overrides)
        raw.setdefault("output", {})["directory"] = run.directory
        if sweep.threads_per_run is not None:
            raw.setdefault("engine", {})["threads"] = sweep.threads_per_run
        return config_from_dict(raw)
    except ConfigError as exc:
        raise SweepError(f"run {run.name}", str(exc)) from None


def load_sweep(path: str, **kwargs) -> Sweep:
    doc = read_toml(path, error=SweepError, what="sweep")
    return parse_sweep(doc, path=path, **kwargs)
