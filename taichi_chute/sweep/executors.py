"""Where the runs execute: a local pool of threads (no Dask needed) or Dask distributed (an
embedded LocalCluster or an existing scheduler). Both offer ``submit``, ``wait_any``,
``describe`` and ``close``."""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import sys
from typing import Optional

from .expand import sanitize
from .worker import _LIVE, _LIVE_LOCK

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
        # Dask does not run independent tasks in submission order; the sweep file's order is
        # the user's (whole tables first, longest runs first), so earlier runs get a higher
        # priority
        return self.client.submit(fn, task, key=key, pure=False, resources=self.resources,
                                  retries=0, priority=-self._n)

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
