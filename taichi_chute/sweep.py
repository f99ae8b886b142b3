"""Parameter sweeps: expand a grid of configs and run each one as its own process.

``python -m taichi_chute.sweep SWEEP.toml [--dry-run] [--scheduler ADDRESS] [--workers N]
[--threads-per-run N] [--retries N] [--set key=value ...] [--root DIR] [--quiet]``

A sweep file::

    base = "../binary/rho3_fL0.5_theta25.toml"  # relative to the sweep file; or a [base] table
    root = "out/sweeps/binary"                  # relative to the working directory
    threads_per_run = 4                         # optional; --threads-per-run wins

    [set]                                       # optional: overrides for every run
    "time.duration" = 1000.0

    [labels]                                    # optional: short names used in run names;
    "scene.species[1].density" = "rho"          # the order here is the order in the name,
    "scene.species[1].fraction" = ""            # "" keeps a key out of the name

    [[grid]]                                    # blocks are concatenated
    product = { "scene.species[1].density" = [1.5, 3.0], "scene.theta" = [25.0, 29.0] }
    zip = { "scene.species[0].fraction" = [0.2, 0.8], "scene.species[1].fraction" = [0.8, 0.2] }
    set = { "scene.seed" = 7 }                  # optional: fixed overrides for this block
    name = "rho{rho}_fL{fL}_theta{theta}"       # optional template over labels

A block runs the cartesian product of its ``product`` lists and of the rows of its ``zip``
table (lists of equal length, varied together: the two fractions of a binary mixture). Each run
is named ``label+value`` joined by ``_`` (``rho3_fL0.5_theta25``), or by the block's ``name``
template, and writes into ``ROOT/NAME``. Every expanded config is validated before anything
starts.

Runs whose status.json says finished are skipped; interrupted ones (killed, failed, worker lost)
continue from their checkpoint via ``--resume``. ``ROOT/index.json`` and ``ROOT/index.csv`` list
every run (parameters, output file, status, wall time, attempts, error) and are rewritten
atomically as runs complete. Exit status: 0 when every run finished, 1 when some failed, 2 on a
bad sweep file or config.

Execution: Dask distributed when installed (``pip install .[cluster]``): an embedded
LocalCluster, one worker process per concurrent run, or ``--scheduler ADDRESS`` for an existing
cluster (docs/cluster.md: SLURM via dask-jobqueue). Without Dask, a local pool does the same.
Either way each run is a ``python -m taichi_chute.run`` subprocess: a Taichi crash cannot take a
worker down, and every run gets the fresh process that ``ti.init`` needs.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import copy
import csv
import datetime as _dt
import hashlib
import io as _io
import itertools
import json
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from .config import (Config, ConfigError, apply_overrides, config_from_dict, config_to_dict,
                     config_to_toml, read_toml, toml_value)
from .io import read_status, run_paths, write_text_atomic

INPUT_NAME = "sweep-input.toml"  # the expanded config handed to the runner
LOG_NAME = "sweep.log"           # the runner's stdout + stderr, appended per attempt
LOCK_NAME = ".sweep.lock"
ATTEMPT_NAME = ".sweep-attempt"  # token of the last attempt that got as far as starting
# A worker's death also fails the tasks merely queued on it; those are resubmitted without
# counting an attempt, up to this many times per run.
MAX_UNSTARTED_LOSSES = 5
INDEX_JSON = "index.json"
INDEX_CSV = "index.csv"
MAX_NAME = 80
# The runner's exit status for a bad config: the same failure every time, so never retried.
CONFIG_ERROR_EXIT = 2

SWEEP_KEYS = ("base", "root", "threads_per_run", "set", "labels", "grid")
BLOCK_KEYS = ("product", "zip", "set", "name")
# The sweep decides where each run writes; a grid that set it would make runs overwrite
# each other.
RESERVED_KEYS = ("output.directory",)


class SweepError(ConfigError):
    """A bad sweep file or an expanded config that does not validate (one line)."""


# ---- the sweep file -------------------------------------------------------------------------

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
    """Expand a parsed sweep file into named, validated runs (see the module docstring)."""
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


# ---- one run (executes on a worker) ---------------------------------------------------------

def _die_with_parent_fn():
    """A preexec_fn that has the kernel SIGKILL the run when the thread that started it dies,
    so a worker lost to a crash or to a killed sweep does not leave an orphan run writing into
    a directory that the retry is about to use. Linux only; elsewhere the lock file still
    keeps a second copy out."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def fn():
        prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)
    return fn


def _log_tail(path: str, start: int, n: int = 4000) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            end = fh.tell()
            fh.seek(max(start, end - n))
            return fh.read().decode("utf-8", "replace")
    except OSError:
        return ""


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


# Runs started by this process, so a local pool can stop them when the sweep is interrupted
# (their parent-death signal fires only when the sweep process itself dies).
_LIVE: set = set()
_LIVE_LOCK = threading.Lock()


def _mtime(path: str) -> Optional[int]:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return None


def run_one(task: Dict[str, Any]) -> Dict[str, Any]:
    """Run one config to completion (or failure) in a subprocess; returns a plain dict.

    Holds ``DIR/.sweep.lock`` for the run's lifetime (the subprocess inherits it), so a second
    sweep, or a retry racing a run orphaned by a lost client, waits instead of writing into the
    same directory."""
    import fcntl

    d = task["directory"]
    paths = run_paths(d)
    os.makedirs(d, exist_ok=True)
    runner = task.get("runner") or [sys.executable, "-m", "taichi_chute.run"]
    log = os.path.join(d, LOG_NAME)
    res: Dict[str, Any] = {"name": task["name"], "host": socket.gethostname(),
                           "returncode": None, "status": None, "resumed": False,
                           "skipped": False, "error": None, "wall_time": None}
    fd = os.open(os.path.join(d, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fcntl.flock(fd, fcntl.LOCK_EX)
        if task.get("token"):
            write_text_atomic(os.path.join(d, ATTEMPT_NAME), task["token"])
        status = read_status(d)
        if status and status.get("state") == "finished":
            res.update(skipped=True, returncode=0, status=status,
                       wall_time=status.get("wall_time"))
            return res
        resume = os.path.exists(paths.checkpoint)
        before = _mtime(paths.status)
        cmd = list(runner) + [task["config"]] + (["--resume"] if resume else []) + ["--quiet"]
        with open(log, "ab") as fh:
            start = fh.tell()
            stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            fh.write(f"=== {stamp} attempt {task.get('attempt', 1)} on {res['host']}: "
                     f"{shlex.join(cmd)}\n".encode())
            fh.flush()
            t0 = time.monotonic()
            env = dict(os.environ)
            env.update(task.get("env") or {})
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh,
                                    stderr=subprocess.STDOUT, pass_fds=(fd,), env=env,
                                    preexec_fn=_die_with_parent_fn())
            with _LIVE_LOCK:
                _LIVE.add(proc)
            try:
                rc = proc.wait()
            except BaseException:
                proc.kill()
                proc.wait()
                raise
            finally:
                with _LIVE_LOCK:
                    _LIVE.discard(proc)
            elapsed = time.monotonic() - t0
        # a status.json this attempt never rewrote (it died first) holds an earlier attempt's
        # error, which must not be reported as this one's
        status = read_status(d) if _mtime(paths.status) != before else None
        res.update(returncode=rc, status=status, resumed=resume)
        state = status.get("state") if status else None
        res["wall_time"] = (status or {}).get("wall_time") if state == "finished" else elapsed
        if rc == 0 and state == "finished":
            return res
        tail = _last_line(_log_tail(log, start))
        if rc == 0:
            res["error"] = f"runner exited 0 but status.json says {state or 'nothing'}"
        elif state == "failed" and status.get("error"):
            res["error"] = str(status["error"])
        elif rc < 0:
            try:
                sig = signal.Signals(-rc).name
            except ValueError:
                sig = f"signal {-rc}"
            res["error"] = f"killed by {sig}" + (f"; last output: {tail}" if tail else "")
        else:
            res["error"] = f"exit status {rc}" + (f": {tail}" if tail else "")
        return res
    finally:
        os.close(fd)


# ---- executors ------------------------------------------------------------------------------

def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def have_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


class PoolExecutor:
    """The no-Dask path. Threads, not processes, are the pool: each thread only waits on its
    run's subprocess, so a crashing run cannot break the pool the way a dead worker breaks a
    ProcessPoolExecutor, and each run still gets a process of its own."""

    kind = "local pool"

    def __init__(self, workers: int):
        self.workers = workers
        self.ex = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep-run")

    def describe(self) -> str:
        return f"local pool, {self.workers} concurrent runs"

    def submit(self, fn, task):
        return self.ex.submit(fn, task)

    def wait_any(self, futures):
        done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
        return done

    def close(self):
        # only an interrupted sweep still has runs here; they resume from their checkpoints
        with _LIVE_LOCK:
            live = list(_LIVE)
        for proc in live:
            with contextlib.suppress(OSError):
                proc.kill()
        self.ex.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    kind = "dask"

    def __init__(self, *, scheduler: Optional[str], workers: int, threads: int, quiet: bool):
        import logging

        import dask
        from distributed import Client, LocalCluster

        self.cluster = None
        self._cfg = None
        if scheduler:
            if os.path.isfile(scheduler):  # dask scheduler --scheduler-file FILE
                self.client = Client(scheduler_file=scheduler, timeout="60s")
            else:
                self.client = Client(scheduler, timeout="60s")
            info = self.client.scheduler_info()
            ws = info.get("workers", {})
            # Without the "run" resource a worker with N threads would run N runs at once.
            self.resources = {"run": 1} if any(
                w.get("resources", {}).get("run") for w in ws.values()) else None
            self.where = f"scheduler {scheduler}, {len(ws)} workers"
            if self.resources is None and not quiet:
                print("sweep: workers advertise no 'run' resource; each worker thread runs one "
                      "run (start workers with --resources run=1, see docs/cluster.md)",
                      file=sys.stderr)
        else:
            # Our own retry count is the one that is reported; Dask's silent re-execution of a
            # task whose worker died would hide crashes from the index.
            self._cfg = dask.config.set({"distributed.scheduler.allowed-failures": 0})
            self._cfg.__enter__()
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=threads,
                                        processes=True, resources={"run": 1},
                                        dashboard_address=None, memory_limit=0,
                                        silence_logs=logging.CRITICAL)
            self.client = Client(self.cluster)
            self.resources = {"run": 1}
            self.where = f"local cluster, {workers} workers x {threads} threads"
        self._n = 0

    def describe(self) -> str:
        return f"dask {self.where}"

    def submit(self, fn, task):
        self._n += 1
        key = f"sweep-{sanitize(task['name'])}-{task.get('attempt', 1)}-{self._n}"
        return self.client.submit(fn, task, key=key, pure=False, resources=self.resources,
                                  retries=0)

    def wait_any(self, futures):
        from distributed import wait
        done, _ = wait(list(futures), return_when="FIRST_COMPLETED")
        return done

    def close(self):
        with contextlib.suppress(Exception):
            self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()
        if self._cfg is not None:
            self._cfg.__exit__(None, None, None)


# ---- the index ------------------------------------------------------------------------------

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
        write_text_atomic(self.path_json, json.dumps(doc, indent=2, default=str) + "\n")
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
        write_text_atomic(self.path_csv, buf.getvalue())


def _csv_value(v):
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v


# ---- planning and the main loop -------------------------------------------------------------

# Not part of what a run computes: where it writes (a moved root), how loud it is, and how many
# threads it had (--threads-per-run may change between invocations).
_IGNORED_IN_DIFF = ("output.directory", "output.quiet", "engine.threads")


def _flat_config(cfg: Config) -> Dict[str, Any]:
    out: Dict[str, Any] = {}

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for i, x in enumerate(v):
                    walk(x, f"{key}[{i}]")
            else:
                out[key] = v
    walk(config_to_dict(cfg), "")
    return out


def changed_keys(old: Config, new: Config) -> List[str]:
    a, b = _flat_config(old), _flat_config(new)
    return [k for k in sorted(set(a) | set(b))
            if k not in _IGNORED_IN_DIFF and a.get(k) != b.get(k)]


def plan(sweep: Sweep) -> Dict[str, str]:
    """name -> "finished" | "resume" | "new". Refuses runs whose directory already holds
    results of a different config: skipping or resuming those would file wrong results
    under this run's name."""
    from .config import load_config

    out = {}
    stale = []
    for r in sweep.runs:
        st = read_status(r.directory)
        inp = os.path.join(r.directory, INPUT_NAME)
        if os.path.exists(inp) and (st is not None or
                                    os.path.exists(run_paths(r.directory).checkpoint)):
            try:
                diff = changed_keys(load_config(inp), r.config)
            except ConfigError:
                diff = ["(unreadable " + INPUT_NAME + ")"]
            if diff:
                stale.append(f"{r.name} ({', '.join(diff[:4])}{', ...' if len(diff) > 4 else ''})")
        if st and st.get("state") == "finished":
            out[r.name] = "finished"
        elif os.path.exists(run_paths(r.directory).checkpoint):
            out[r.name] = "resume"
        else:
            out[r.name] = "new"
    if stale:
        raise SweepError(f"{sweep.root}",
                         f"{len(stale)} run directories hold results of a different config: "
                         f"{'; '.join(stale[:3])}{'; ...' if len(stale) > 3 else ''}; "
                         "remove them (or use another root) to rerun")
    return out


def print_grid(sweep: Sweep, states: Mapping[str, str], out=None) -> None:
    out = out or sys.stdout
    print(f"{len(sweep.runs)} runs under {sweep.root}", file=out)
    width = max((len(r.name) for r in sweep.runs), default=0)
    for r in sweep.runs:
        params = " ".join(f"{k}={toml_literal(v)}" for k, v in r.parameters.items())
        print(f"{r.name:<{width}}  [{states.get(r.name, 'new')}]  {params}", file=out)


class _Interrupted(Exception):
    pass


def _raise_interrupt(signum, frame):
    raise _Interrupted(signal.Signals(signum).name)


def execute(sweep: Sweep, *, executor, retries: int = 1, runner: Optional[List[str]] = None,
            quiet: bool = False, env: Optional[Dict[str, str]] = None) -> Index:
    """Run every unfinished run of ``sweep``; returns the final index. ``executor`` is a
    PoolExecutor / DaskExecutor or a callable making one, called only when something is left
    to run (a cluster takes seconds to start)."""
    states = plan(sweep)
    index = Index(sweep)
    todo = []
    for r in sweep.runs:
        e = index.runs[r.name]
        if states[r.name] == "finished":
            st = read_status(r.directory) or {}
            e.update(status="finished", wall_time=st.get("wall_time"), error=None)
            continue
        e["status"] = "queued"
        os.makedirs(r.directory, exist_ok=True)
        inp = os.path.join(r.directory, INPUT_NAME)
        text = config_to_toml(r.config)
        old = None
        with contextlib.suppress(OSError):
            with open(inp, encoding="utf-8") as fh:
                old = fh.read()
        if old != text:
            write_text_atomic(inp, text)
        todo.append(r)
    index.write()
    total, n_done = len(todo), 0
    say = (lambda *a: None) if quiet else (lambda msg: print(f"sweep: {msg}", flush=True))
    n_skip = len(sweep.runs) - total
    if not todo:
        say(f"{len(sweep.runs)} runs, all finished already")
        return index
    try:
        if callable(executor) and not hasattr(executor, "submit"):
            executor = executor()
    except BaseException as exc:
        _mark_interrupted(index, [r.name for r in todo], exc)
        raise
    say(f"{len(sweep.runs)} runs, {n_skip} already finished, {total} to run on "
        f"{executor.describe()}")
    attempts_now = {r.name: 0 for r in todo}
    unstarted = {r.name: 0 for r in todo}
    futures = {}

    def submit(r: RunSpec, count: bool = True):
        if count:
            attempts_now[r.name] += 1
            index.runs[r.name]["attempts"] += 1
        e = index.runs[r.name]
        task = {"name": r.name, "directory": r.directory,
                "config": os.path.join(r.directory, INPUT_NAME), "runner": runner,
                "attempt": e["attempts"], "env": env, "token": uuid.uuid4().hex}
        futures[executor.submit(run_one, task)] = (r, task["token"])

    def started(r: RunSpec, token: str) -> bool:
        try:
            with open(os.path.join(r.directory, ATTEMPT_NAME), encoding="utf-8") as fh:
                return fh.read() == token
        except OSError:
            return False

    for r in todo:
        submit(r)
    index.write()  # the attempt counts, should the sweep itself be killed
    try:
        while futures:
            for fut in executor.wait_any(list(futures)):
                r, token = futures.pop(fut)
                e = index.runs[r.name]
                try:
                    res = fut.result()
                except Exception as exc:  # the worker died, or the cluster went away
                    if not started(r, token) and unstarted[r.name] < MAX_UNSTARTED_LOSSES:
                        unstarted[r.name] += 1
                        say(f"{r.name} was queued on a worker that died; resubmitted")
                        submit(r, count=False)
                        continue
                    msg = str(exc).splitlines()[0].split(". ")[0] if str(exc) else ""
                    res = {"returncode": None, "error": f"worker lost: {type(exc).__name__}"
                                                        + (f": {msg}" if msg else ""),
                           "wall_time": None, "host": None, "skipped": False}
                ok = res.get("error") is None and res.get("returncode") == 0
                e.update(returncode=res.get("returncode"), host=res.get("host"),
                         wall_time=res.get("wall_time"), error=res.get("error"))
                if res.get("skipped"):
                    e["attempts"] -= 1  # another process finished it meanwhile
                if ok:
                    e["status"] = "finished"
                    n_done += 1
                    say(f"[{n_done}/{total}] {r.name} finished"
                        + (f" in {e['wall_time']:.1f} s" if e["wall_time"] else ""))
                elif (res.get("returncode") != CONFIG_ERROR_EXIT
                      and attempts_now[r.name] <= retries):
                    e["status"] = "retrying"
                    say(f"{r.name} failed ({e['error']}); retry {attempts_now[r.name]} of "
                        f"{retries}")
                    submit(r)
                else:
                    e["status"] = "failed"
                    n_done += 1
                    say(f"[{n_done}/{total}] {r.name} FAILED: {e['error']} (log: {e['log']})")
                index.write()
    except BaseException as exc:
        _mark_interrupted(index, [r.name for r, _ in futures.values()], exc)
        raise
    return index


def _mark_interrupted(index: Index, names, exc: BaseException) -> None:
    why = str(exc) or type(exc).__name__
    for name in names:
        index.runs[name].update(status="interrupted", error=f"sweep interrupted ({why})")
    index.write()


# ---- command line ---------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m taichi_chute.sweep",
        description="Run a parameter grid of taichi-chute configs; skips finished runs and "
                    "resumes interrupted ones.")
    ap.add_argument("sweep", help="sweep TOML file")
    ap.add_argument("--dry-run", action="store_true",
                    help="print the expanded grid (name, state, parameters) and exit")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="address (tcp://host:port) or scheduler file of a running Dask "
                         "scheduler (default: an embedded local cluster)")
    ap.add_argument("--workers", type=int, metavar="N",
                    help="concurrent runs on the local cluster (default: cores // "
                         "threads-per-run)")
    ap.add_argument("--threads-per-run", type=int, metavar="N",
                    help="CPU threads of each run (sets engine.threads; default: the sweep "
                         "file's threads_per_run, else the configs' engine.threads, else all "
                         "cores)")
    ap.add_argument("--retries", type=int, default=1, metavar="N",
                    help="extra attempts for a run that fails or loses its worker (default 1)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="override a config key in every run "
                                              "(not one the grid varies)")
    ap.add_argument("--root", help="output root (default: the sweep file's root)")
    ap.add_argument("--executor", choices=("auto", "dask", "pool"), default="auto",
                    help="auto: Dask when installed, else a local pool")
    ap.add_argument("--quiet", action="store_true", help="print only failures")
    # the command that runs one config; tests substitute a stand-in
    ap.add_argument("--runner", help=argparse.SUPPRESS)
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    for opt in ("workers", "threads_per_run"):
        v = getattr(args, opt)
        if v is not None and v < 1:
            print(f"sweep: --{opt.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    if args.retries < 0:
        print("sweep: --retries must be >= 0", file=sys.stderr)
        return 2
    try:
        sweep = load_sweep(args.sweep, cli_overrides=args.overrides, root=args.root,
                           threads_per_run=args.threads_per_run)
        states = plan(sweep)
    except ConfigError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        print_grid(sweep, states)
        return 0

    cores = available_cores()
    threads = sweep.threads_per_run
    if threads is None:
        given = [r.config.engine.threads for r in sweep.runs if r.config.engine.threads]
        threads = max(given) if given else cores
    workers = args.workers or max(1, cores // threads)
    # idle workers would only add start-up time
    workers = max(1, min(workers, sum(st != "finished" for st in states.values())))
    use_dask = args.executor == "dask" or (args.executor == "auto" and have_dask())
    if args.scheduler and not use_dask:
        print("sweep: --scheduler needs Dask: pip install 'taichi-chute[cluster]'",
              file=sys.stderr)
        return 2
    runner = shlex.split(args.runner) if args.runner else None

    made = []

    def make_executor():
        if use_dask:
            ex = DaskExecutor(scheduler=args.scheduler, workers=workers, threads=threads,
                              quiet=args.quiet)
        else:
            ex = PoolExecutor(workers)
        made.append(ex)
        return ex

    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)  # scancel sends SIGTERM
    try:
        index = execute(sweep, executor=make_executor, retries=args.retries, runner=runner,
                        quiet=args.quiet)
    except (KeyboardInterrupt, _Interrupted) as exc:
        print(f"sweep: interrupted ({type(exc).__name__}); rerun the same command to resume",
              file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    finally:
        for ex in made:
            ex.close()
        signal.signal(signal.SIGTERM, old_term)
    failed = {n: e for n, e in index.runs.items() if e["status"] != "finished"}
    n = len(index.runs)
    if failed:
        print(f"sweep: {len(failed)} of {n} runs failed (index: {index.path_json})",
              file=sys.stderr)
        for name, e in failed.items():
            print(f"  {name}: {e['error']}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"sweep: all {n} runs finished (index: {index.path_json})")
    return 0


if __name__ == "__main__":
    # One module instance for everything: under ``-m`` this file is also imported as
    # taichi_chute.sweep (workers unpickle run_one by that name), and the pool's record of
    # live runs must be the one run_one fills.
    from taichi_chute.sweep import main as _main
    sys.exit(_main())
