"""Run output: the profiles Dataset (docs/dataset.md), checkpoints and status.json.

Everything here is written atomically: the new content goes to ``PATH.tmp``, is flushed and
fsync'ed, then ``os.replace``d over PATH. A reader, or a run killed with SIGKILL at any instant,
therefore only ever sees the previous complete file or the new complete file.

numpy / xarray / netCDF4 only: analysis and sweep tools import this module without Taichi.
"""
from __future__ import annotations

import contextlib
import functools
import math
import datetime as _dt
import json
import os
import subprocess
from dataclasses import dataclass
from typing import Any, Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import xarray as xr

#: 2: a ``fraction(species)`` coordinate, the CF ``history`` attribute and the step bounds of
#: the windows (``sample_steps``, ``window_steps``, ``lag_steps``, ``flow_start_step``)
SCHEMA_VERSION = 2
CONVENTIONS = "CF-1.8"
UNITS_NOTE = ("lengths in particle diameters d, time in sqrt(d/g), masses in units of the "
              "lightest particle, stress in m g / d^2, diffusivity in d^2 sqrt(g/d); y normal to "
              "the base (y = 0 at the top of the base), x flow direction, z neutral direction")

# Files of one run's output directory.
PROFILES_NAME = "profiles.nc"
CHECKPOINT_NAME = "checkpoint.npz"
STATUS_NAME = "status.json"
CONFIG_NAME = "config.toml"
STATES = ("running", "finished", "failed")


@dataclass(frozen=True)
class RunPaths:
    directory: str
    profiles: str
    checkpoint: str
    status: str
    config: str


def run_paths(directory: str) -> RunPaths:
    j = os.path.join
    return RunPaths(directory, j(directory, PROFILES_NAME), j(directory, CHECKPOINT_NAME),
                    j(directory, STATUS_NAME), j(directory, CONFIG_NAME))


# ---- metadata (docs/dataset.md): the one table lives in variables.py ---------------------------
from .variables import (COORDINATES, FIELD_VARIABLES, SAMPLING_FIELDS,  # noqa: E402,F401
                        VARIABLES, variables_for_fields)


# ---- global attributes ----------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def package_version() -> str:
    try:
        from importlib.metadata import version
        return version("taichi-chute")
    except Exception:
        pass
    import sys
    mod = sys.modules.get("taichi_chute")
    return str(getattr(mod, "__version__", "0+unknown"))


@functools.lru_cache(maxsize=None)
def git_revision() -> Optional[str]:
    """The commit of the source tree this module lives in (``-dirty`` if modified), or None."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return None
        # dirty means the package's own sources differ from the commit: a study worktree
        # whose results/ files change as runs land still runs the committed code
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                "."], cwd=here, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def global_attrs(cfg, *, dt: float, threads: Optional[int], arch: Optional[str] = None,
                 precision: Optional[str] = None, title: Optional[str] = None) -> Dict[str, Any]:
    """Global attributes for a run of ``cfg`` (a taichi_chute.config.Config).

    ``arch``/``precision``/``dt``/``threads`` are what the engine actually used (``auto`` and
    ``dt = None`` in the config are resolved at start-up), so the caller passes them."""
    from .config import config_to_toml  # local: keeps this module importable on its own

    sc = cfg.scene
    names = ", ".join(f"{s.name} (rho {s.density:g}, f {s.fraction:g})" for s in sc.species)
    return {
        "title": title or f"taichi-chute periodic chute flow, theta = {sc.theta:g} deg, {names}",
        "source": f"taichi-chute {package_version()} (python -m taichi_chute.run)",
        "config": config_to_toml(cfg),
        "arch": arch or cfg.engine.arch,
        "precision": precision or cfg.engine.precision,
        "dt": float(dt),
        "threads": threads if threads is not None else "default",
        "theta_deg": float(sc.theta),
        "box_x": float(sc.box_x),
        "box_z": float(sc.box_z),
        "strip_width": float(cfg.sampling.strip_width),
        "contact_model": cfg.contact.model,
        "damping_convention": (cfg.contact.damping if cfg.contact.model == "linear"
                               else "restitution (Tsuji form)"),
    }


def _attr_value(v):
    # netCDF attributes hold strings, numbers and 1-d numeric arrays only
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (str, int, float, np.integer, np.floating)):
        return v
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True, default=_json_default)
    if isinstance(v, (list, tuple, np.ndarray)):
        arr = np.asarray(v)
        if arr.dtype.kind in "iuf":
            return arr
        return json.dumps(list(v), default=_json_default)
    return str(v)


def _clean_attrs(attrs: Mapping[str, Any]) -> Dict[str, Any]:
    return {k: _attr_value(v) for k, v in attrs.items() if v is not None}


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def history_line(what: str, *, arch: str, precision: str, threads) -> str:
    """One line of the CF ``history`` attribute: when, which code, which backend, what."""
    rev = git_revision()
    code = f"taichi-chute {package_version()}" + (f" (git {rev})" if rev else "")
    return (f"{_now_iso()}: {what}; {code}; {arch}/{precision}, threads "
            f"{threads if threads is not None else 'default'}")


# ---- Dataset --------------------------------------------------------------------------------

def _expected_shape(dims: Sequence[str], sizes: Mapping[str, int]) -> Tuple[int, ...]:
    return tuple(sizes[d] for d in dims)


def build_dataset(time_bounds, data: Mapping[str, Any], *, y, y_bounds, species: Sequence[str],
                  density, mass, diameter, lag=None, fraction=None, time=None,
                  attrs: Optional[Mapping[str, Any]] = None) -> xr.Dataset:
    """Assemble the profiles Dataset of docs/dataset.md.

    ``time_bounds`` has shape (n_windows, 2); each ``data[name]`` has the dims of
    ``VARIABLES[name]`` with time first. Attributes missing from ``attrs`` among Conventions,
    created, taichi_chute_version, git_revision, units_note and schema_version are filled in."""
    tb = np.asarray(time_bounds, dtype=np.float64).reshape(-1, 2)
    # ``time``: the window centres when the caller has them exactly (0.45, not the float mean
    # 0.44999999999999996 of 0.3 and 0.6); the mean of the bounds otherwise
    tc = tb.mean(axis=1) if time is None else np.asarray(time, np.float64).reshape(-1)
    if tc.shape != (tb.shape[0],):
        raise ValueError(f"time needs one centre per window ({tb.shape[0]}), got {tc.size}")
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    yb = np.asarray(y_bounds, dtype=np.float64)
    species = [str(s) for s in species]
    ns = len(species)
    sizes = {"time": tb.shape[0], "y": y.size, "species": ns, "bnds": 2}
    if yb.shape != (y.size, 2):
        raise ValueError(f"y_bounds must have shape ({y.size}, 2), got {yb.shape}")
    per_species = {}
    # fraction is None only for a file of schema 1 being rewritten by a resume without it
    for name, v in (("fraction", fraction), ("density", density), ("mass", mass),
                    ("diameter", diameter)):
        if v is None:
            continue
        a = np.asarray(v, dtype=np.float64).reshape(-1)
        if a.size != ns:
            raise ValueError(f"{name} needs one value per species ({ns}), got {a.size}")
        per_species[name] = a
    if lag is not None:
        lag = np.asarray(lag, dtype=np.float64).reshape(-1)
        sizes["lag"] = lag.size

    def meta(name, table):
        _, units, long_name = table[name]
        return {"units": units, "long_name": long_name}

    coords: Dict[str, Any] = {
        "time": ("time", tc,
                 {**meta("time", COORDINATES), "bounds": "time_bounds", "axis": "T"}),
        "time_bounds": (("time", "bnds"), tb, meta("time_bounds", COORDINATES)),
        "y": ("y", y, {**meta("y", COORDINATES), "bounds": "y_bounds", "axis": "Y",
                       "positive": "up"}),
        "y_bounds": (("y", "bnds"), yb, meta("y_bounds", COORDINATES)),
        "species": ("species", np.array(species, dtype=str), meta("species", COORDINATES)),
    }
    for name, a in per_species.items():
        coords[name] = ("species", a, meta(name, COORDINATES))
    if lag is not None:
        coords["lag"] = ("lag", lag, meta("lag", COORDINATES))

    variables = {}
    for name, value in data.items():
        if name not in VARIABLES:
            raise KeyError(f"unknown variable {name!r}; known: {', '.join(VARIABLES)}")
        dims = VARIABLES[name][0]
        if "lag" in dims and lag is None:
            raise ValueError(f"{name} needs the lag coordinate; pass lag=...")
        a = np.asarray(value, dtype=np.float64)
        shape = _expected_shape(dims, sizes)
        if a.shape != shape:
            raise ValueError(f"{name} must have shape {shape} for dims {dims}, got {a.shape}")
        variables[name] = (dims, a, meta(name, VARIABLES))

    all_attrs = {
        "Conventions": CONVENTIONS,
        "title": "taichi-chute periodic chute flow profiles",
        "taichi_chute_version": package_version(),
        "git_revision": git_revision(),
        "schema_version": SCHEMA_VERSION,
        "created": _now_iso(),
        "units_note": UNITS_NOTE,
    }
    all_attrs.update(attrs or {})
    return xr.Dataset(variables, coords=coords, attrs=_clean_attrs(all_attrs))


def _encoding(ds: xr.Dataset) -> Dict[str, Dict[str, Any]]:
    # CF: coordinates carry no missing values, so no _FillValue on them
    enc = {name: {"_FillValue": None} for name in ds.coords if name != "species"}
    for name in ds.data_vars:
        enc[name] = {"_FillValue": np.nan, "dtype": "float64"}
    return enc


# ---- atomic files ---------------------------------------------------------------------------

def _fsync_dir(directory: str) -> None:
    # makes the rename itself durable across a power cut (harmless where unsupported)
    try:
        fd = os.open(directory or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str, unique: bool = False) -> Iterator[str]:
    """Yield ``path + '.tmp'`` to write; on success fsync it and rename it over ``path``; on
    error remove it, leaving ``path`` untouched. ``unique``: ``PATH.PID.tmp`` instead, for a
    file that two processes may write at once (two sweeps over a shared file system), so that
    neither renames the other's half-written temporary; a run's own files keep one name, which
    the next write replaces should a kill leave it behind."""
    path = os.fspath(path)
    tmp = f"{path}.{os.getpid()}.tmp" if unique else path + ".tmp"
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(os.path.dirname(os.path.abspath(path)))


def write_bytes_atomic(path: str, data: bytes, unique: bool = False) -> None:
    with atomic_path(path, unique=unique) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def write_text_atomic(path: str, text: str, unique: bool = False) -> None:
    write_bytes_atomic(path, text.encode("utf-8"), unique=unique)


def write_dataset_atomic(ds: xr.Dataset, path: str) -> None:
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, mode="w", format="NETCDF4", engine="netcdf4",
                     unlimited_dims=["time"], encoding=_encoding(ds))
        _restore_bounds_units(ds, tmp)


def _restore_bounds_units(ds: xr.Dataset, path: str) -> None:
    # xarray's CF encoder strips `units` from variables named by a `bounds` attribute (CF lets
    # them inherit), but the schema promises units on every variable, so put them back.
    import netCDF4

    missing = {}
    for name, var in ds.variables.items():
        b = var.attrs.get("bounds")
        if b in ds.variables and "units" in ds[b].attrs:
            missing[b] = ds[b].attrs["units"]
    if not missing:
        return
    with netCDF4.Dataset(path, "a") as nc:
        for b, units in missing.items():
            if "units" not in nc[b].ncattrs():
                nc[b].setncattr("units", units)


# ---- the incremental profile writer ---------------------------------------------------------

class ProfileWriter:
    """Collects averaged windows and keeps ``path`` a complete netCDF file after each one.

    The whole (small: kilobytes per window) Dataset is rewritten atomically on every append, so a
    kill at any moment leaves the file holding every finished window and never a half-written
    one; appending in place to an HDF5 file offers no such guarantee.

    ``variables`` (e.g. ``variables_for_fields(cfg.sampling.fields)``) fixes the set of data
    variables and writes an empty (zero-window) file at once; without it the first ``append``
    fixes the set and creates the file.
    """

    def __init__(self, path: str, *, y, y_bounds, species: Sequence[str], density, mass,
                 diameter, lag=None, fraction=None, attrs: Optional[Mapping[str, Any]] = None,
                 variables: Optional[Iterable[str]] = None, _write: bool = True):
        self.path = os.fspath(path)
        self.coords = dict(y=np.asarray(y, dtype=np.float64).reshape(-1),
                           y_bounds=np.asarray(y_bounds, dtype=np.float64),
                           species=[str(s) for s in species],
                           density=np.asarray(density, dtype=np.float64).reshape(-1),
                           mass=np.asarray(mass, dtype=np.float64).reshape(-1),
                           diameter=np.asarray(diameter, dtype=np.float64).reshape(-1),
                           lag=None if lag is None else np.asarray(lag, np.float64).reshape(-1),
                           fraction=None if fraction is None else
                           np.asarray(fraction, np.float64).reshape(-1))
        self.attrs: Dict[str, Any] = dict(attrs or {})
        # "created" is fixed once so rewrites do not move it
        self.attrs.setdefault("created", _now_iso())
        self._sizes = {"y": self.coords["y"].size, "species": len(self.coords["species"]),
                       "lag": 0 if lag is None else self.coords["lag"].size}
        self._bounds: List[np.ndarray] = []
        self._centres: List[float] = []
        self._data: Dict[str, List[np.ndarray]] = {}
        self.variables: Optional[List[str]] = None
        # fail on bad coordinates now, not at the first window hours into a run
        build_dataset(np.zeros((0, 2)), {}, attrs=self.attrs, **self.coords)
        if variables is not None:
            self._set_variables(list(variables))
            if _write:
                self._write()

    @property
    def n_windows(self) -> int:
        return len(self._bounds)

    def _set_variables(self, names: List[str]) -> None:
        for n in names:
            if n not in VARIABLES:
                raise KeyError(f"unknown variable {n!r}; known: {', '.join(VARIABLES)}")
            if "lag" in VARIABLES[n][0] and self.coords["lag"] is None:
                raise ValueError(f"{n} needs the lag coordinate; pass lag=...")
        self.variables = list(dict.fromkeys(names))
        self._data = {n: [] for n in self.variables}

    def append(self, time_bounds, data: Mapping[str, Any], centre: Optional[float] = None) -> None:
        """Add one averaged window ``[t0, t1]``; ``data[name]`` has the variable's dims without
        time; ``centre`` its time coordinate (default the mean of the bounds). Returns after the
        file on disk holds this window."""
        tb = np.asarray(time_bounds, dtype=np.float64).reshape(-1)
        if tb.shape != (2,) or not np.all(np.isfinite(tb)) or not tb[1] > tb[0]:
            raise ValueError(f"time_bounds must be finite [start, end] with end > start, got {tb}")
        if self._bounds and tb[0] < self._bounds[-1][1] - 1e-9 * max(1.0, abs(tb[0])):
            raise ValueError(f"window {tb} starts before the previous one ends "
                             f"({self._bounds[-1][1]})")
        if self.variables is None:
            self._set_variables(list(data))
        if set(data) != set(self.variables):
            missing = sorted(set(self.variables) - set(data))
            extra = sorted(set(data) - set(self.variables))
            raise ValueError(f"window variables differ from the file's: missing {missing}, "
                             f"unexpected {extra}")
        arrays = {}
        for name in self.variables:
            dims = VARIABLES[name][0][1:]
            shape = _expected_shape(dims, self._sizes)
            a = np.array(data[name], dtype=np.float64)  # a copy: callers reuse their buffers
            if a.shape != shape:
                raise ValueError(f"{name} must have shape {shape} for dims {dims}, got {a.shape}")
            arrays[name] = a
        self._bounds.append(tb.copy())
        self._centres.append(float(tb.mean()) if centre is None else float(centre))
        for name, a in arrays.items():
            self._data[name].append(a)
        try:
            self._write()
        except BaseException:
            # keep memory equal to what is on disk
            self._bounds.pop()
            self._centres.pop()
            for name in arrays:
                self._data[name].pop()
            raise

    def to_dataset(self) -> xr.Dataset:
        sizes = {**self._sizes}
        data = {}
        for name in self.variables or ():
            dims = VARIABLES[name][0][1:]
            rows = self._data[name]
            data[name] = (np.stack(rows) if rows else
                          np.zeros((0,) + _expected_shape(dims, sizes)))
        tb = np.stack(self._bounds) if self._bounds else np.zeros((0, 2))
        return build_dataset(tb, data, attrs=self.attrs, time=np.array(self._centres, float),
                             **self.coords)

    def _write(self) -> None:
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        write_dataset_atomic(self.to_dataset(), self.path)

    @classmethod
    def resume(cls, path: str, n_windows: int, attrs: Optional[Mapping[str, Any]] = None,
               history: Optional[str] = None, fraction=None,
               write: bool = True) -> "ProfileWriter":
        """Reopen a profiles file written by a killed run, keeping its first ``n_windows``
        windows (the number the checkpoint covers) and rewriting the file to match.

        A run appends a window before it checkpoints, so the file may hold one more window than
        the checkpoint; never fewer. ``attrs`` (the resuming run's) replace the stored ones,
        except ``created``: a run extended with a longer ``time.duration`` must say so.

        ``git_revision`` is the revision of the latest invocation; a run resumed under another
        revision than the one that wrote the file also gets ``git_revision_history``, e.g.
        ``"a5eb62d... from window 0; 83be2d6... from window 240"``, so every window's code is
        known.

        ``history`` is appended as one line to the CF ``history`` attribute (every invocation
        adds one, oldest first). ``fraction`` fills in the ``fraction`` coordinate of a file
        written before it existed (the same scene, so the same numbers). ``write=False`` only
        reads: the caller writes (``_write()``) once everything else has been restored."""
        path = os.fspath(path)
        with xr.open_dataset(path, engine="netcdf4") as src:
            ds = src.load()
        have = ds.sizes.get("time", 0)
        if not 0 <= n_windows <= have:
            raise ValueError(f"{path} holds {have} windows, cannot resume at window {n_windows}")
        attrs_old = {k: v for k, v in ds.attrs.items()}
        attrs = {**attrs_old, **dict(attrs or {})}
        if "created" in attrs_old:
            attrs["created"] = attrs_old["created"]
        was, now = attrs_old.get("git_revision"), git_revision()
        if now is not None:
            attrs["git_revision"] = now
            if was != now:
                first = attrs_old.get("git_revision_history") or f"{was or 'unknown'} from window 0"
                attrs["git_revision_history"] = f"{first}; {now} from window {n_windows}"
        if history:
            old = attrs_old.get("history")
            attrs["history"] = f"{old}\n{history}" if old else history
        if "fraction" in ds.coords:
            fraction = ds["fraction"].values
        w = cls(path, y=ds["y"].values, y_bounds=ds["y_bounds"].values,
                species=[str(s) for s in ds["species"].values], density=ds["density"].values,
                mass=ds["mass"].values, diameter=ds["diameter"].values,
                lag=ds["lag"].values if "lag" in ds.coords else None, fraction=fraction,
                attrs=attrs, variables=list(ds.data_vars), _write=False)
        tb = ds["time_bounds"].values
        for i in range(n_windows):
            w._bounds.append(np.array(tb[i], dtype=np.float64))
            w._centres.append(float(ds["time"].values[i]))  # kept as written
            for name in w.variables:
                w._data[name].append(np.array(ds[name].isel(time=i).values, dtype=np.float64))
        if write:
            w._write()
        return w


# ---- checkpoints ----------------------------------------------------------------------------

_META_KEY = "__meta__"
CHECKPOINT_FORMAT = 1


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def rng_state(rng: np.random.Generator) -> Dict[str, Any]:
    """JSON-able state of a numpy Generator (PCG64's 128-bit ints stay exact in JSON)."""
    return json.loads(json.dumps(rng.bit_generator.state, default=_json_default))


def rng_from_state(state: Mapping[str, Any]) -> np.random.Generator:
    bitgen = getattr(np.random, state["bit_generator"])()
    bitgen.state = dict(state)
    return np.random.Generator(bitgen)


def write_checkpoint(path: str, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Atomically write ``arrays`` (bit-exact, dtypes kept) and JSON-able ``meta`` (step, time,
    RNG state from ``rng_state``, window count, ...) to an .npz file."""
    if _META_KEY in arrays:
        raise ValueError(f"array name {_META_KEY!r} is reserved")
    payload = json.dumps({"format": CHECKPOINT_FORMAT, "meta": meta}, default=_json_default,
                         allow_nan=True)
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype.hasobject:
            raise TypeError(f"checkpoint array {k!r} has dtype object; use numeric arrays")
        out[k] = a
    out[_META_KEY] = np.frombuffer(payload.encode("utf-8"), dtype=np.uint8)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:  # a file object stops savez from appending ".npz"
            np.savez(fh, **out)


def read_checkpoint(path: str) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != _META_KEY}
        raw = json.loads(bytes(z[_META_KEY]).decode("utf-8"))
    if raw.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: checkpoint format {raw.get('format')!r}, expected "
                         f"{CHECKPOINT_FORMAT}")
    return arrays, raw["meta"]


# ---- status.json ----------------------------------------------------------------------------

def write_status(directory: str, state: str, **info: Any) -> Dict[str, Any]:
    """Atomically write ``directory/status.json``: ``{"state", "error", "wall_time", "updated",
    **info}``. ``state`` is one of running, finished, failed. Returns what was written."""
    if state not in STATES:
        raise ValueError(f"state must be one of {', '.join(STATES)}, got {state!r}")
    status = {"state": state, "error": info.pop("error", None),
              "wall_time": info.pop("wall_time", None), "updated": _now_iso()}
    status.update(info)
    text = json.dumps(_finite_or_none(status), indent=2, default=_json_default,
                      allow_nan=False) + "\n"
    os.makedirs(directory, exist_ok=True)
    write_text_atomic(os.path.join(directory, STATUS_NAME), text)
    return status


def _finite_or_none(v):
    # strict JSON for the sweep tool: an ETA of inf becomes null rather than "Infinity"
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_none(x) for x in v]
    if isinstance(v, (float, np.floating)) and not math.isfinite(v):
        return None
    return v


def read_status(directory: str) -> Optional[Dict[str, Any]]:
    """The run's status.json, or None if the run never started."""
    try:
        with open(os.path.join(directory, STATUS_NAME), encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        return None
