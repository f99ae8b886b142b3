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


def _bytes_of(dtype) -> int:
    for t, size in ((ti.f64, 8), (ti.i64, 8), (ti.u64, 8), (ti.f32, 4), (ti.i32, 4),
                    (ti.u32, 4), (ti.f16, 2), (ti.i16, 2), (ti.u16, 2), (ti.i8, 1), (ti.u8, 1)):
        if dtype == t:
            return size
    raise TypeError(f"no byte size known for {dtype}")


def _made(f, dtype, components: int):
    _bytes_of(dtype)  # a type of unknown size fails where the field is made
    f._chute_dtype = dtype
    f._chute_components = components
    return f


def field(dtype):
    """``ti.field(dtype)`` for a :class:`FieldTree` (a field does not know its type until it
    is placed, and the tree lays blocks out by it)."""
    return _made(ti.field(dtype), dtype, 1)


def vector_field(n: int, dtype):
    """``ti.Vector.field(n, dtype)`` for a :class:`FieldTree`."""
    return _made(ti.Vector.field(n, dtype), dtype, n)


def matrix_field(n: int, m: int, dtype):
    """``ti.Matrix.field(n, m, dtype)`` for a :class:`FieldTree`."""
    return _made(ti.Matrix.field(n, m, dtype), dtype, n * m)


def _scalar_bytes(f) -> int:
    dtype = getattr(f, "_chute_dtype", None)
    if dtype is None:
        raise TypeError("a FieldTree places fields made by taichi_chute._ti.field, vector_field "
                        "or matrix_field (they record their scalar type)")
    return _bytes_of(dtype)


class _Block:
    def __init__(self, tree: "FieldTree", path: list):
        self._tree, self._path = tree, path

    def dense(self, axes, shape) -> "_Block":
        return _Block(self._tree, self._path + [(axes, shape)])

    def place(self, *fields) -> "_Block":
        for f in fields:
            _scalar_bytes(f)  # a field of unknown size fails here, not at finalize
        self._tree._placements.append((self._path, fields))
        return self


class FieldTree:
    """``ti.FieldsBuilder`` with the same ``dense(...).place(...)`` calls (``place`` on the tree
    itself makes 0-d fields), laid out so that every value is aligned on every backend. Every
    field of the engine lives in one of these, none in Taichi's implicit root.

    Why: Taichi 1.7.4's SPIR-V struct compiler (the Vulkan backend; Metal and OpenGL share it)
    lays the blocks of a root, and the fields of a cell, end to end, smallest first, without
    padding, while an 8-byte value is addressed at its offset rounded down to a multiple of 8.
    So an f64 block that follows an odd number of 4-byte values is read and written 4 bytes
    early, over the end of the block before it. On lavapipe a one-particle engine's species
    index became 3806539 after the first drift; lists missed pairs, base and wall contacts lost
    their friction, heavy particles took the light species' damping, and a 0-d flag overwrote
    the last particle's species. Here a ``place`` of mixed sizes becomes one block per size,
    and a block of narrower values whose size is not a multiple of 8 bytes gets a padding
    field of its own type: every block then starts at a multiple of 8 in any order. The LLVM
    backends (CPU, CUDA) align on their own; there the padding only adds a few bytes.
    """

    def __init__(self):
        self._placements: list = []
        self.padding: list = []  # the padding fields (kept alive with the tree)

    def dense(self, axes, shape) -> _Block:
        return _Block(self, [(axes, shape)])

    def place(self, *fields) -> "FieldTree":
        # under a dense node of no axes, as ``ti.field(shape=())`` does
        _Block(self, [(ti.axes(), ())]).place(*fields)
        return self

    def finalize(self):
        fb = ti.FieldsBuilder()
        for path, fields in self._placements:
            by_size: dict = {}
            for f in fields:
                by_size.setdefault(_scalar_bytes(f), []).append(f)
            cells = 1
            for _, shape in path:
                for extent in (shape if isinstance(shape, (tuple, list)) else (shape,)):
                    cells *= int(extent)
            for size, group in by_size.items():
                group = list(group)
                while cells * size * sum(f._chute_components for f in group) % 8:
                    pad = field(group[0]._chute_dtype)
                    self.padding.append(pad)
                    group.append(pad)
                node = fb
                for axes, shape in path:
                    node = node.dense(axes, shape)
                node.place(*group)
        return fb.finalize()
