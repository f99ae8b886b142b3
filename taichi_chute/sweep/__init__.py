"""Parameter sweeps: expand a grid of configs and run each one as its own process.

``python -m taichi_chute.sweep SWEEP.toml [SWEEP2.toml ...] [--dry-run] [--scheduler ADDRESS] [--workers N]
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
continue from their checkpoint via ``--resume``. A root that holds results of another config is
refused, with two exceptions: a longer ``time.duration`` (a slow case that needs more time) and
a lifted ``time.stop_at_steady`` resume unfinished runs under the new config and continue
finished ones that the new config carries further from their final checkpoint ("extend"); runs
that stopped at a steady state that still stops them stay finished.
Several sweep files make one queue in the order given (each keeps its own root and index):
the runs of the next file start as soon as a worker is free, not after the last run of the
previous one. ``ROOT/index.json`` and ``ROOT/index.csv`` list
every run (parameters, output file, status, wall time, attempts, error) and are rewritten
atomically as runs complete. Exit status: 0 when every run finished, 1 when some failed, 2 on a
bad sweep file or config.

Execution: Dask distributed when installed (``pip install .[cluster]``): an embedded
LocalCluster, one worker process per concurrent run, or ``--scheduler ADDRESS`` for an existing
cluster (docs/cluster.md: SLURM via dask-jobqueue). Without Dask, a local pool does the same.
Either way each run is a ``python -m taichi_chute.run`` subprocess: a Taichi crash cannot take a
worker down, and every run gets the fresh process that ``ti.init`` needs.

Where things are: ``expand`` (the sweep file, run names, validated configs), ``worker``
(``run_one``: one run's subprocess, lock and outcome), ``executors`` (local pool, Dask),
``index`` (index.json / index.csv), ``driver`` (plan against the root, run with retries) and
``cli`` (the command line; ``__main__`` calls it).
"""
from .cli import main
from .driver import (MAX_UNSTARTED_LOSSES, changed_keys, execute, list_schedule, plan,
                     print_grid, print_summary, run_estimate)
from .executors import DaskExecutor, PoolExecutor, available_cores, have_dask
from .expand import (BLOCK_KEYS, MAX_NAME, RESERVED_KEYS, SWEEP_KEYS, RunSpec, Sweep,
                     SweepError, build_config, default_label, format_value, load_sweep,
                     parse_sweep, sanitize, toml_literal)
from .index import INDEX_CSV, INDEX_JSON, Index
from .worker import (ATTEMPT_NAME, CONFIG_ERROR_EXIT, INPUT_NAME, LOCK_NAME, LOG_NAME,
                     run_one)

__all__ = [
    "ATTEMPT_NAME", "BLOCK_KEYS", "CONFIG_ERROR_EXIT", "DaskExecutor", "INDEX_CSV", "INDEX_JSON",
    "INPUT_NAME", "Index", "LOCK_NAME", "LOG_NAME", "MAX_NAME", "MAX_UNSTARTED_LOSSES",
    "PoolExecutor", "RESERVED_KEYS", "RunSpec", "SWEEP_KEYS", "Sweep", "SweepError",
    "available_cores", "build_config", "changed_keys", "default_label", "execute",
    "format_value", "have_dask", "list_schedule", "load_sweep", "main", "parse_sweep", "plan",
    "print_grid", "print_summary", "run_estimate", "run_one", "sanitize", "toml_literal",
]
