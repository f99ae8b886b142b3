"""The only module that imports taichi and calls ``ti.init``.

Taichi's ``ti.init`` is per process: after a second init, touching a field made before it aborts
the interpreter. So init happens once, and a second call with different settings is refused with
an error instead of a crash. Moving to a Taichi fork later is a change to this file only.
"""
from __future__ import annotations

import os

import taichi as ti  # noqa: F401  (re-exported: ``from taichi_chute._ti import ti``)

_ARCHS = {"cpu": "cpu", "cuda": "cuda", "vulkan": "vulkan", "metal": "metal", "auto": None}
_settings: dict | None = None


def init(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
         debug: bool = False, kernel_profiler: bool = False) -> dict:
    """Initialise Taichi once for this process and return the settings in force.

    Calling again with the same settings is a no-op; different settings raise RuntimeError,
    because Taichi cannot re-initialise without invalidating every field made so far.
    ``kernel_profiler`` times every kernel launch (benchmarks; see ``kernel_profile``).
    """
    global _settings
    if arch not in _ARCHS:
        raise ValueError(f"engine.arch must be one of {sorted(_ARCHS)}, got {arch!r}")
    if precision not in ("f32", "f64"):
        raise ValueError(f"engine.precision must be 'f32' or 'f64', got {precision!r}")
    if threads is not None and threads < 1:
        raise ValueError(f"engine.threads must be >= 1 or unset, got {threads}")
    wanted = {"arch": arch, "precision": precision, "threads": threads, "debug": debug}
    if _settings is not None:
        if {k: wanted[k] for k in ("arch", "precision", "threads", "debug")} != {
                k: _settings[k] for k in ("arch", "precision", "threads", "debug")}:
            raise RuntimeError(
                f"Taichi is already initialised with {_settings}; one simulation setting per "
                "process (run another configuration in a new process)")
        return _settings
    kwargs = dict(
        default_fp=ti.f64 if precision == "f64" else ti.f32,
        default_ip=ti.i32,
        random_seed=0,
        debug=debug,
        log_level=ti.WARN,
        offline_cache=True,
        kernel_profiler=bool(kernel_profiler),
    )
    cache = os.environ.get("TAICHI_CHUTE_CACHE")
    if cache:
        kwargs["offline_cache_file_path"] = cache
    if threads is not None:
        kwargs["cpu_max_num_threads"] = int(threads)
    target = _ARCHS[arch]
    if target is None:
        target = _auto_arch(precision)
        wanted["resolved_arch"] = target
        ti.init(arch=getattr(ti, target), **kwargs)
    else:
        if precision == "f64" and target == "metal":
            raise ValueError("engine.precision f64 is not available on metal; use f32")
        ti.init(arch=getattr(ti, target), **kwargs)
    actual = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    if target is not None and actual != {"cpu": "x64"}.get(target, target) and not (
            target == "cpu" and actual in ("x64", "arm64")):
        raise RuntimeError(f"engine.arch={arch!r} requested but Taichi started on {actual!r}")
    _settings = dict(wanted, actual_arch=actual,
                     threads_used=threads if threads is not None else os.cpu_count())
    return _settings


def _auto_arch(precision: str) -> str:
    """'auto': CUDA when its driver library loads, Metal on macOS (f32 only), else the CPU.

    Probing with ``ti.init(arch=ti.gpu)`` is not safe: on a machine without a GPU driver some
    backends' probes crash the process (seen: SIGSEGV after 'libcuda.so lib not found').
    Vulkan is used only when asked for explicitly."""
    import ctypes
    import ctypes.util
    import sys
    for name in ("libcuda.so.1", "libcuda.so", ctypes.util.find_library("cuda")):
        if not name:
            continue
        try:
            ctypes.CDLL(name)
            return "cuda"
        except OSError:
            pass
    if sys.platform == "darwin" and precision == "f32":
        return "metal"
    return "cpu"


def kernel_profile(clear: bool = True) -> dict:
    """Time per kernel since the last clear (needs ``init(kernel_profiler=True)``):
    {name: {"calls", "total_ms"}}, names without Taichi's instance suffix."""
    import re
    from taichi.lang import impl
    prog = impl.get_runtime().prog
    prog.sync_kernel_profiler()
    prog.update_kernel_profiler()
    tasks: dict = {}
    for rec in prog.get_kernel_profiler_records():
        # records are per offloaded task: "<kernel>_c<id>_<n>_kernel_<k>_<kind>"
        m = re.match(r"(.*?)_c\d+_\d+(_kernel_\d+_\w+)?$", rec.name)
        name, task = (m.group(1), m.group(2)) if m else (rec.name, "")
        t = tasks.setdefault(name, {}).setdefault(task, [0, 0.0])
        t[0] += 1
        t[1] += float(rec.kernel_time)
    out = {name: {"calls": max(c for c, _ in ts.values()),
                  "total_ms": sum(ms for _, ms in ts.values())} for name, ts in tasks.items()}
    if clear:
        prog.clear_kernel_profiler()
    return out


def settings() -> dict | None:
    return _settings


def serial_cpu() -> bool:
    """True on the CPU backend with one thread: the particle loops are then compiled serial.
    A parallel loop goes through Taichi's thread pool even with one worker, a hand-off that
    costs ~0.2 ms per launch on the machines measured (an empty serial launch: ~0.02 ms),
    i.e. a third of a step of the study's 2500-particle scene; the loop bodies, and so the
    results, are the same."""
    s = _settings or {}
    return s.get("actual_arch", "x64") in ("x64", "arm64") and s.get("threads_used") == 1


def real():
    """The float type of this process (after init)."""
    if _settings is None:
        raise RuntimeError("taichi_chute._ti.init() must be called first")
    return ti.f64 if _settings["precision"] == "f64" else ti.f32


def np_real():
    """The numpy float type matching ``real()``."""
    import numpy as np
    return np.float64 if real() == ti.f64 else np.float32
