"""``python -m taichi_chute.sweep``: the command line (usage in the package docstring)."""
from __future__ import annotations

import argparse
import shlex
import signal
import sys
from typing import Optional, Sequence

from ..config import ConfigError
from .driver import execute, plan, print_grid, print_summary
from .executors import DaskExecutor, PoolExecutor, available_cores, have_dask
from .expand import load_sweep

class _Interrupted(Exception):
    pass


def _raise_interrupt(signum, frame):
    raise _Interrupted(signal.Signals(signum).name)

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m taichi_chute.sweep",
        description="Run a parameter grid of taichi-chute configs; skips finished runs and "
                    "resumes interrupted ones.")
    ap.add_argument("sweep", nargs="+", metavar="SWEEP",
                    help="sweep TOML file; several files make one queue in the order given "
                         "(each keeps its own root and index), so that no worker idles at "
                         "the end of one while the next has runs left")
    ap.add_argument("--dry-run", action="store_true",
                    help="print the expanded grid (name, state, estimated CPU time, parameters, "
                         "progress), the total, the worker plan with its wall time and a "
                         "summary line, and exit")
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
    ap.add_argument("--root", help="output root (default: the sweep file's root; one sweep "
                                   "file only)")
    ap.add_argument("--executor", choices=("auto", "dask", "pool"), default="auto",
                    help="auto: Dask for --scheduler, else the local pool (an embedded Dask "
                         "cluster costs ~9 %% of a core per sweep in heartbeats; "
                         "dask: use one anyway)")
    ap.add_argument("--quiet", action="store_true", help="print only failures")
    # the command that runs one config; tests substitute a stand-in
    ap.add_argument("--runner", help=argparse.SUPPRESS)
    return ap


def worker_plan(sweeps, states, workers: Optional[int] = None):
    """(concurrent runs, threads per run, cores here) as the sweep will use them; the dry run
    sizes its wall-time estimate with the same numbers."""
    cores = available_cores()
    declared = [s.threads_per_run for s in sweeps if s.threads_per_run is not None]
    threads = max(declared) if declared else None
    if threads is None:
        given = [r.config.engine.threads for s in sweeps for r in s.runs
                 if r.config.engine.threads]
        threads = max(given) if given else cores
    workers = workers or max(1, cores // threads)
    # idle workers would only add start-up time
    workers = max(1, min(workers, sum(v != "finished" for st in states for v in st.values())))
    return workers, threads, cores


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
    if args.root and len(args.sweep) > 1:
        print(f"sweep: --root needs a single sweep file, got {len(args.sweep)} (each file "
              "names its own root)", file=sys.stderr)
        return 2
    try:
        sweeps = [load_sweep(path, cli_overrides=args.overrides, root=args.root,
                             threads_per_run=args.threads_per_run) for path in args.sweep]
        states = [plan(s) for s in sweeps]
    except ConfigError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    workers, threads, cores = worker_plan(sweeps, states, args.workers)
    if args.dry_run:
        estimates = []
        for s, st in zip(sweeps, states):
            estimates += print_grid(s, st)
        print_summary(estimates, workers=workers, threads=threads, cores=cores,
                      scheduler=bool(args.scheduler))
        return 0

    if not args.scheduler and workers * threads > cores:
        # the engine's thread teams spin at barriers: a descheduled partner stalls its team
        print(f"sweep: warning: {workers} runs x {threads} threads on {cores} cores; runs "
              "with several threads wait for each other's cores at every step (use "
              f"--workers {max(1, cores // threads)} or --threads-per-run "
              f"{max(1, cores // workers)})", file=sys.stderr)
    # On one machine the pool does what an embedded LocalCluster does (one subprocess per
    # run) without its scheduler and worker processes, whose heartbeats took ~9 % of a core
    # per sweep (measured with top beside two study runs on two cores)
    use_dask = args.executor == "dask" or (args.executor == "auto" and bool(args.scheduler))
    if args.scheduler and args.executor == "pool":
        print("sweep: --scheduler needs the Dask executor, not --executor pool", file=sys.stderr)
        return 2
    if use_dask and not have_dask():
        print("sweep: --scheduler and --executor dask need Dask: pip install 'taichi-chute[cluster]'",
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
        indexes = execute(sweeps[0] if len(sweeps) == 1 else sweeps, executor=make_executor,
                          retries=args.retries, runner=runner, quiet=args.quiet)
        if len(sweeps) == 1:
            indexes = [indexes]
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
    failed = [(name, e) for index in indexes for name, e in index.runs.items()
              if e["status"] != "finished"]
    n = sum(len(index.runs) for index in indexes)
    where = ", ".join(index.path_json for index in indexes)
    if failed:
        print(f"sweep: {len(failed)} of {n} runs failed (index: {where})", file=sys.stderr)
        for name, e in failed:
            print(f"  {name}: {e['error']}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"sweep: all {n} runs finished (index: {where})")
    return 0
