"""Options, checks and the ingest itself: frames -> this project's Dataset (docs/ingest.md).

Everything the command is told is checked before the first file is read; what a file says
(types, box, columns, order) is checked as it is read, and the Dataset is only assembled, with
``taichi_chute.io.build_dataset`` like the runner's, once every frame has been taken in.
"""
from __future__ import annotations

import datetime as _dt
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from decimal import Decimal
from types import SimpleNamespace
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from taichi_chute import io as tio
from taichi_chute.config import ARRANGEMENTS
from taichi_chute.physics import species_masses
from taichi_chute.steploop.sizes import n_strips_for
from taichi_chute.variables import SAMPLING_FIELDS, variables_for_fields

from .readers import FORMATS, Frame, IngestError, detect_format, expand_files, read_frames
from .reduction import StripAccumulator

AXES = "xyz"
#: fields a particle dump can give (the stress needs the contact forces)
DEFAULT_FIELDS = ("packing_fraction", "particle_count", "velocity", "granular_temperature",
                  "center_of_mass", "kinetic_energy", "msd")
FORMAT_NAMES = {"lammps": "LAMMPS/LIGGGHTS dump custom", "mercury": "MercuryDPM .data",
                "xyz": "extended XYZ"}
#: a frame's time within this fraction of a sample interval of the sample grid is on it
TIME_GRID_TOL = 1e-3


@dataclass
class Species:
    type: str
    name: str
    density: float


@dataclass
class Options:
    files: List[str]
    species: List[Species]
    theta: Optional[float] = None
    window: Optional[float] = None
    out: Optional[str] = None
    format: str = "auto"
    ignore_types: List[str] = field(default_factory=list)
    flow_axis: str = "x"
    normal_axis: str = "y"
    diameter: Optional[float] = None
    gravity: float = 1.0
    dt: Optional[float] = None
    tilt_step: Optional[int] = None
    tilt_time: Optional[float] = None
    base: float = 0.0
    base_type: Optional[str] = None
    box_x: Optional[float] = None
    box_z: Optional[float] = None
    sample_interval: Optional[float] = None
    msd_lags: List[float] = field(default_factory=list)
    strip_width: float = 1.0
    strips: Optional[int] = None
    fields: Optional[List[str]] = None
    title: Optional[str] = None
    arrangement: Optional[str] = None
    command: Optional[str] = None


# ---- the species mapping --------------------------------------------------------------------

def parse_species_item(item: str) -> Species:
    """``TYPE=NAME:DENSITY``, e.g. ``1=light:1.0``."""
    where = f"--species {item}"
    if "=" not in item or ":" not in item.split("=", 1)[1]:
        raise IngestError(where, "expected TYPE=NAME:DENSITY, e.g. 1=light:1.0")
    t, rest = item.split("=", 1)
    name, dens = rest.rsplit(":", 1)
    try:
        d = float(dens)
    except ValueError:
        raise IngestError(where, f"density {dens!r} is not a number") from None
    return Species(t.strip(), name.strip(), d)


def species_from_toml(table: Dict[str, Any], where: str) -> List[Species]:
    """``[species]`` of an options file: ``"1" = "light:1.0"`` or
    ``"1" = { name = "light", density = 1.0 }``."""
    out = []
    for t, v in table.items():
        if isinstance(v, str):
            out.append(parse_species_item(f"{t}={v}"))
        elif isinstance(v, dict) and set(v) >= {"name", "density"}:
            try:
                out.append(Species(str(t), str(v["name"]), float(v["density"])))
            except (TypeError, ValueError):
                raise IngestError(where, f"species.{t}: density {v['density']!r} is not a "
                                         "number") from None
        else:
            raise IngestError(where, f"species.{t}: expected \"NAME:DENSITY\" or "
                                     "{ name = ..., density = ... }")
    return out


def _fmt(v) -> str:
    return f"{v!r}" if isinstance(v, float) else str(v)


def check_options(o: Options) -> None:
    """Every option in range, before any file is read; raises IngestError naming the option
    and what is allowed."""
    def bad(opt, v, allowed):
        raise IngestError(opt, f"{_fmt(v)} is out of range; allowed: {allowed}")

    if not o.species:
        raise IngestError("--species", "no species mapping: give TYPE=NAME:DENSITY for every "
                                       "flowing type (e.g. --species 1=light:1.0 2=heavy:3.0)")
    names = [s.name for s in o.species]
    types = [s.type for s in o.species]
    for s in o.species:
        if not s.name or any(c.isspace() for c in s.name) or '"' in s.name:
            raise IngestError("--species", f"species name {s.name!r}: allowed: a non-empty "
                                           "name without spaces or quotes")
        if not (s.density > 0 and math.isfinite(s.density)):
            bad(f"--species {s.type}", s.density, "density > 0")
    for what, vals in (("species name", names), ("type", types)):
        dup = sorted({v for v in vals if vals.count(v) > 1})
        if dup:
            raise IngestError("--species", f"{what} {dup[0]!r} given twice")
    both = sorted(set(types) & set(o.ignore_types + ([o.base_type] if o.base_type else [])))
    if both:
        raise IngestError("--ignore-type", f"type {both[0]!r} is both a species and ignored")
    if o.format not in ("auto",) + FORMATS:
        bad("--format", o.format, "auto, " + ", ".join(FORMATS))
    if o.theta is None:
        raise IngestError("--theta", "required: the chute's inclination in degrees")
    if not 0.0 <= o.theta < 90.0:
        bad("--theta", o.theta, "0 <= theta < 90 (degrees)")
    for opt, ax in (("--flow-axis", o.flow_axis), ("--normal-axis", o.normal_axis)):
        if ax not in AXES:
            bad(opt, ax, "x, y or z (the file's axis)")
    if o.flow_axis == o.normal_axis:
        raise IngestError("--normal-axis", f"{o.normal_axis} is also the flow axis; the "
                                           "normal (depth) axis must be another one")
    if o.window is None:
        raise IngestError("--window", "required: the averaging window in sqrt(d/g)")
    for opt, v in (("--window", o.window), ("--sample-interval", o.sample_interval),
                   ("--diameter", o.diameter), ("--gravity", o.gravity), ("--dt", o.dt),
                   ("--box-x", o.box_x), ("--box-z", o.box_z),
                   ("--strip-width", o.strip_width)):
        if v is not None and not (v > 0 and math.isfinite(v)):
            bad(opt, v, "> 0")
    if o.sample_interval is not None and o.sample_interval > o.window:
        bad("--sample-interval", o.sample_interval, f"<= --window = {_fmt(o.window)}")
    if o.strips is not None and o.strips < 1:
        bad("--strips", o.strips, ">= 1")
    if o.tilt_step is not None and o.tilt_time is not None:
        raise IngestError("--tilt-step", "give --tilt-step or --tilt-time, not both")
    if o.tilt_step is not None and o.dt is None:
        raise IngestError("--tilt-step", "needs --dt (the file's time step)")
    if not math.isfinite(o.base):
        bad("--base", o.base, "a finite height in the file's length unit")
    for i, lag in enumerate(o.msd_lags):
        if not 0.0 < lag <= o.window:
            bad(f"--msd-lags[{i}]", lag, f"0 < lag <= --window = {_fmt(o.window)}")
    fields = list(o.fields) if o.fields is not None else None
    if fields is not None:
        for f in fields:
            if f == "stress":
                raise IngestError("--fields", "stress needs the contact forces, which a "
                                              "particle dump does not hold; allowed: "
                                              + ", ".join(DEFAULT_FIELDS))
            if f not in SAMPLING_FIELDS:
                bad("--fields", f, ", ".join(DEFAULT_FIELDS))
        if "msd" in fields and not o.msd_lags:
            raise IngestError("--fields", "msd needs --msd-lags (lag times in sqrt(d/g))")
    if o.arrangement is not None and o.arrangement not in ARRANGEMENTS:
        bad("--arrangement", o.arrangement, ", ".join(ARRANGEMENTS))
    if o.out is not None:
        _check_output(o.out)


def output_path(out: str) -> str:
    """``--out`` as the netCDF file to write: a path ending in .nc, else a directory that gets
    ``profiles.nc`` (the name the report looks for)."""
    return out if out.endswith(".nc") else os.path.join(out, tio.PROFILES_NAME)


def _check_output(out: str) -> None:
    path = output_path(out)
    if os.path.isdir(path):
        raise IngestError("--out", f"{path} is a directory")
    d = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(d):
        d = os.path.dirname(d)
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise IngestError("--out", f"cannot write under {d}")


# ---- the ingest -----------------------------------------------------------------------------

class _Setup:
    """What the first frames fix: species, units, box, strips, sampling."""


def _axes(o: Options) -> List[int]:
    flow, normal = AXES.index(o.flow_axis), AXES.index(o.normal_axis)
    neutral = ({0, 1, 2} - {flow, normal}).pop()
    return [flow, normal, neutral]


def _per_type(values: np.ndarray, s: np.ndarray, S: int, what: str, fr: Frame,
              species: List[Species], rtol: float) -> np.ndarray:
    """The one value each species has for ``what`` (radius, mass), refusing a spread."""
    out = np.empty(S)
    for j in range(S):
        v = values[s == j]
        lo, hi = float(v.min()), float(v.max())
        if hi - lo > rtol * max(abs(hi), 1e-300):
            raise IngestError(fr.path, f"{fr.label()}: type {species[j].type} has {what} from "
                                       f"{lo!r} to {hi!r}; allowed: one {what} per type")
        out[j] = v[0]
    return out


def ingest(o: Options, log=None) -> Tuple[Any, Dict[str, Any]]:
    """Read the files, reduce every sample to strips, average over windows; return
    ``(Dataset, summary)``. Raises IngestError on bad input (nothing is written here)."""
    check_options(o)
    files = expand_files(o.files)
    fmt = detect_format(files[0]) if o.format == "auto" else o.format
    stream = read_frames(files, fmt)
    head: List[Frame] = list(itertools.islice(stream, 2))
    if not head:
        raise IngestError(files[0], "no frame")
    frames = itertools.chain(head, stream)
    st = _setup(o, files, fmt, head)
    acc = StripAccumulator(st.K, o.strip_width, st.radius_d, st.mass, st.fields, st.lag_samples,
                           n_particles=st.n, rotational=st.rotational)
    windows: List[Dict[str, np.ndarray]] = []
    bounds: List[Tuple[float, float]] = []
    centres: List[float] = []
    last_key = None
    last_label = None
    last_n = None
    k_cur = None
    used = 0
    total = 0
    first_used = None
    gap = None
    for fr in frames:
        total += 1
        key = fr.step if st.step_mode else _file_time(fr, o)
        if last_key is not None and not key > last_key:
            raise IngestError(fr.path, f"timesteps out of order: {fr.label()} follows "
                                       f"{last_label}; allowed: strictly increasing")
        if gap is not None:
            # a frame missing, or one that comes later out of order: the next frame tells
            raise gap
        previous = last_label
        last_key, last_label = key, f"{fr.label()} ({os.path.basename(fr.path)})"
        y, v, w, s = _convert(fr, o, st)
        n = _sample_number(fr, o, st)
        if n is None:
            continue
        if last_n is None:
            if (n - 1) % st.spw:
                continue  # start with the first whole window
            first_used = n
        elif n != last_n + 1:
            t_miss = (last_n + 1) * st.si_eff
            gap = IngestError(fr.path, f"no frame for sample {last_n + 1} (t = {t_miss:.6g}): "
                                       f"{fr.label()} follows {previous}; every sample "
                                       "interval of a window needs a frame")
            continue
        last_n = n
        k = (n - 1) // st.spw
        if k_cur is None:
            k_cur = k
        acc.sample(y, v, w, s)
        used += 1
        if acc.n_samples == st.spw:
            windows.append(acc.window(st.area))
            bounds.append(_bounds(k, st))
            centres.append(_centre(k, st))
            acc.reset()
    if gap is not None:
        raise gap
    if not windows:
        raise IngestError(files[-1], f"no whole window: {used} samples of the {st.spw} a "
                                     f"window of {_fmt(o.window)} needs (frames: {total})")
    ds = _dataset(o, st, files, fmt, windows, bounds, centres)
    summary = {"windows": len(windows), "samples": len(windows) * st.spw, "frames": total,
               "files": len(files), "format": fmt, "unused_samples": used - len(windows) * st.spw,
               "first_sample": first_used}
    return ds, summary


def _file_time(fr: Frame, o: Options) -> float:
    if fr.step is not None and o.dt is not None:
        return fr.step * o.dt
    if fr.time is not None:
        return fr.time
    raise IngestError(fr.path, f"{fr.label()}: the frame has no time; give --dt (the time "
                               "step in the file's time unit) for its timestep numbers")


def _setup(o: Options, files: List[str], fmt: str, head: List[Frame]) -> _Setup:
    st = _Setup()
    fr = head[0]
    st.perm = _axes(o)
    st.mapped = {sp.type: j for j, sp in enumerate(o.species)}
    st.ignored = set(o.ignore_types) | ({o.base_type} if o.base_type else set())
    _check_types(fr, o, st)
    flow = np.isin(fr.types, list(st.mapped))
    S = len(o.species)
    s = np.array([st.mapped[t] for t in fr.types[flow]], np.int64)
    counts = np.bincount(s, minlength=S)
    for j in range(S):
        if counts[j] == 0:
            raise IngestError(fr.path, f"{fr.label()}: no particle of type {o.species[j].type} "
                                       f"({o.species[j].name}); allowed: a mapping of the "
                                       f"types present ({', '.join(sorted(set(fr.types)))})")
    st.n = int(flow.sum())
    st.counts = counts
    if fr.radius is not None:
        r_file = _per_type(fr.radius[flow], s, S, "radius", fr, o.species, 1e-6)
    elif o.diameter is not None:
        r_file = np.full(S, 0.5 * o.diameter)
    else:
        raise IngestError(fr.path, f"{fr.label()}: no radius or diameter column; give "
                                   "--diameter (the particle diameter d in the file's length "
                                   "unit)")
    if o.diameter is not None:
        D = float(o.diameter)
    elif np.ptp(r_file) <= 1e-6 * r_file.max():
        D = float(2.0 * r_file[0])
    else:
        raise IngestError("--diameter", f"the species' diameters differ "
                                        f"({', '.join(repr(2 * r) for r in r_file)}): give "
                                        "--diameter, the length unit d in the file's units")
    st.D, st.G = D, float(o.gravity)
    st.T = math.sqrt(D / st.G)           # sqrt(d/g) in file time units
    st.U = math.sqrt(st.G * D)           # sqrt(g d) in file velocity units
    st.W = math.sqrt(st.G / D)           # sqrt(g/d) in file angular-velocity units
    st.radius_d = r_file / D
    st.diameter = 2.0 * st.radius_d
    densities = np.array([sp.density for sp in o.species])
    st.density = densities / densities.min()
    st.mass = species_masses(densities, st.diameter)
    if fr.mass is not None:
        m_file = _per_type(fr.mass[flow], s, S, "mass", fr, o.species, 1e-6)
        ratio = m_file / m_file[np.argmin(st.mass)]
        off = np.abs(ratio - st.mass) > 1e-5 * st.mass
        if off.any():
            j = int(np.argmax(off))
            raise IngestError(fr.path, f"{fr.label()}: the mass column gives type "
                                       f"{o.species[j].type} {ratio[j]:.6g} lightest-particle "
                                       f"masses, the mapping's densities and the radii "
                                       f"{st.mass[j]:.6g}; check --species")
    st.rotational = fr.omega is not None
    # the box: the file's, or the arguments' (file units, along the flow and neutral axes)
    st.box_lo, st.box_hi, st.periodic = fr.box_lo, fr.box_hi, list(fr.periodic)
    fa, na, za = st.perm
    Lx = o.box_x if o.box_x is not None else (
        None if fr.box_lo is None else float(fr.box_hi[fa] - fr.box_lo[fa]))
    Lz = o.box_z if o.box_z is not None else (
        None if fr.box_lo is None else float(fr.box_hi[za] - fr.box_lo[za]))
    if Lx is None or Lz is None:
        raise IngestError(fr.path, "the file has no box: give --box-x and --box-z (the "
                                   "periodic lengths along the flow and neutral axes, in the "
                                   "file's length unit)")
    st.box_x, st.box_z = Lx / D, Lz / D
    st.area = st.box_x * st.box_z
    # the base: y = 0 at its top
    base = float(o.base)
    if o.base_type is not None:
        b = fr.types == o.base_type
        if not b.any():
            raise IngestError(fr.path, f"{fr.label()}: no particle of --base-type "
                                       f"{o.base_type}")
        rb = fr.radius[b] if fr.radius is not None else np.full(int(b.sum()), 0.5 * D)
        base = float(np.max(fr.pos[b, na] + rb))
        st.n_base = int(b.sum())
    else:
        st.n_base = None
    st.base = base
    # strips: the runner's rule for the bed plus a margin, unless told
    st.fraction = counts / counts.sum()
    if o.strips is not None:
        st.K = int(o.strips)
    else:
        cfg = SimpleNamespace(
            scene=SimpleNamespace(species=[SimpleNamespace(fraction=float(f), diameter=float(d))
                                           for f, d in zip(st.fraction, st.diameter)],
                                  n_particles=st.n, box_x=st.box_x, box_z=st.box_z),
            sampling=SimpleNamespace(strip_width=o.strip_width))
        st.K = n_strips_for(cfg)
    # time: whole steps where the file numbers them and --dt is given, else the frames' times
    st.step_mode = fr.step is not None and o.dt is not None
    st.dt = o.dt
    if st.step_mode:
        st.tilt_step = o.tilt_step if o.tilt_step is not None else (
            int(round(o.tilt_time / o.dt)) if o.tilt_time is not None else 0)
        if o.sample_interval is not None:
            st.sample_steps = max(1, int(round(o.sample_interval * st.T / o.dt)))
        elif len(head) > 1 and head[1].step is not None and head[1].step > fr.step:
            st.sample_steps = int(head[1].step - fr.step)
        else:
            raise IngestError(fr.path, "one frame only: give --sample-interval")
        st.si_eff = st.sample_steps * o.dt / st.T
    else:
        st.tilt_time = o.tilt_time if o.tilt_time is not None else 0.0
        if o.sample_interval is not None:
            st.si_eff = float(o.sample_interval)
        elif len(head) > 1:
            gap = (_file_time(head[1], o) - _file_time(fr, o)) / st.T
            if not gap > 0:
                raise IngestError(head[1].path, f"timesteps out of order: {head[1].label()} "
                                                f"follows {fr.label()}")
            st.si_eff = float(f"{gap:.12g}")
        else:
            raise IngestError(fr.path, "one frame only: give --sample-interval")
    si = o.sample_interval if o.sample_interval is not None else st.si_eff
    st.si_nominal = si
    st.spw = max(1, int(round(o.window / si)))
    if abs(st.spw * si - o.window) > 1e-6 * o.window:
        raise IngestError("--window", f"{_fmt(o.window)} is not a whole number of sample "
                                      f"intervals ({si:.10g}); allowed: a multiple of it")
    st.exact = abs(st.si_eff - si) <= 1e-9 * si
    st.lag_samples = []
    for i, lag in enumerate(o.msd_lags):
        L = max(1, int(round(lag / si)))
        if abs(L * si - lag) > 1e-6 * lag:
            raise IngestError(f"--msd-lags[{i}]", f"{_fmt(lag)} is not a whole number of "
                                                   f"sample intervals ({si:.10g})")
        st.lag_samples.append(L)
    fields = list(o.fields) if o.fields is not None else [
        f for f in DEFAULT_FIELDS if f != "msd" or o.msd_lags]
    if ("msd" in fields) and fr.ids is None:
        raise IngestError(fr.path, f"{fr.label()}: msd needs particle ids (an id column) to "
                                   "follow particles between frames")
    st.fields = fields
    st.window = float(o.window)
    st.first = fr
    st.s0 = s
    st.ids0 = np.sort(fr.ids[flow]) if fr.ids is not None else None
    st.r_file = r_file
    st.m_file = None if fr.mass is None else m_file
    return st


def _check_types(fr: Frame, o: Options, st) -> None:
    known = set(st.mapped) | st.ignored
    present = set(np.unique(fr.types).tolist())
    unknown = sorted(present - known)
    if unknown:
        raise IngestError(fr.path, f"{fr.label()}: type {unknown[0]} is not in the species "
                                   f"mapping (mapped: {', '.join(sorted(st.mapped)) or 'none'}"
                                   f"; ignored: {', '.join(sorted(st.ignored)) or 'none'}): "
                                   f"map it with --species {unknown[0]}=NAME:DENSITY or drop "
                                   f"it with --ignore-type {unknown[0]}")


def _convert(fr: Frame, o: Options, st) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray],
                                                  np.ndarray]:
    """Check the frame against the first one and bring it into the Dataset's frame and units:
    heights y above the base in d, velocities in sqrt(g d), spins in sqrt(g/d)."""
    if fr is not st.first:
        _check_types(fr, o, st)
        _check_box(fr, st)
    flow = np.isin(fr.types, list(st.mapped))
    n = int(flow.sum())
    if n != st.n:
        raise IngestError(fr.path, f"{fr.label()}: {n} flowing particles, the first frame "
                                   f"({st.first.label()}) has {st.n}; the Dataset's species "
                                   "fractions assume a fixed set")
    types = fr.types[flow]
    pos, vel = fr.pos[flow], fr.vel[flow]
    omega = fr.omega[flow] if (st.rotational and fr.omega is not None) else None
    if st.rotational and omega is None:
        raise IngestError(fr.path, f"{fr.label()}: no spins, the first frame has them")
    if fr.ids is not None:
        order = np.argsort(fr.ids[flow], kind="stable")
        types, pos, vel = types[order], pos[order], vel[order]
        omega = None if omega is None else omega[order]
        if st.ids0 is not None and not np.array_equal(fr.ids[flow][order], st.ids0):
            raise IngestError(fr.path, f"{fr.label()}: the particle ids differ from the first "
                                       "frame's; the Dataset assumes a fixed set of particles")
    s = np.array([st.mapped[t] for t in types], np.int64)
    if fr.radius is not None and fr is not st.first:
        r = fr.radius[flow] if fr.ids is None else fr.radius[flow][order]
        if np.any(np.abs(r - st.r_file[s]) > 1e-6 * st.r_file[s]):
            raise IngestError(fr.path, f"{fr.label()}: a radius differs from its type's in the "
                                       "first frame; allowed: one radius per type")
    fa, na, za = st.perm
    y = (pos[:, na] - st.base) / st.D
    v = vel[:, st.perm] / st.U
    w = None if omega is None else omega[:, st.perm] / st.W
    return y, v, w, s


def _check_box(fr: Frame, st) -> None:
    if st.box_lo is None:
        return
    if fr.box_lo is None:
        raise IngestError(fr.path, f"{fr.label()}: no box, the first frame has one")
    for ax in range(3):
        lo0, hi0, lo, hi = (float(v) for v in (st.box_lo[ax], st.box_hi[ax], fr.box_lo[ax],
                                                fr.box_hi[ax]))
        if ax == st.perm[1] and st.periodic[ax] is not True:
            continue  # the free surface side may shrink-wrap: strips start at the base
        tol = 1e-9 * max(abs(hi0 - lo0), 1.0)
        if abs(lo - lo0) > tol or abs(hi - hi0) > tol:
            raise IngestError(fr.path, f"the box changes between timesteps ({AXES[ax]}: "
                                       f"[{lo0!r}, {hi0!r}] at {st.first.label()}, "
                                       f"[{lo!r}, {hi!r}] at {fr.label()}); the strip "
                                       "reduction assumes a fixed box")


def _sample_number(fr: Frame, o: Options, st) -> Optional[int]:
    """Which sample of the flow this frame is (1 = one sample interval after the tilt), or None
    for a frame before the tilt or off the sample grid."""
    if st.step_mode:
        d = fr.step - st.tilt_step
        if d <= 0 or d % st.sample_steps:
            return None
        return d // st.sample_steps
    t = (_file_time(fr, o) - st.tilt_time) / st.T
    n = int(round(t / st.si_eff))
    if n <= 0 or abs(t - n * st.si_eff) > TIME_GRID_TOL * st.si_eff:
        return None
    return n


def _times(k: int, interval: float) -> float:
    # k intervals as the float nearest the decimal product, as the runner writes its window
    # times (10 x 0.3 = 3.0, not 3.0000000000000004), so ds.sel(time=...) takes typed numbers
    return float(Decimal(repr(float(interval))) * int(k))


def _bounds(k: int, st) -> Tuple[float, float]:
    if st.exact:
        return _times(k, st.window), _times(k + 1, st.window)
    w = st.spw * st.si_eff
    return k * w, (k + 1) * w


def _centre(k: int, st) -> float:
    if st.exact:
        return _times(2 * k + 1, st.window / 2)
    w = st.spw * st.si_eff
    return 0.5 * (k * w + (k + 1) * w)


def _dataset(o: Options, st, files, fmt, windows, bounds, centres):
    names = [sp.name for sp in o.species]
    variables = [v for v in variables_for_fields(st.fields)
                 if (v != "kinetic_energy_rotational" or st.rotational)]
    data = {v: np.stack([w[v] for w in windows]) for v in variables}
    K, wd = st.K, o.strip_width
    yb = np.stack([np.arange(K), np.arange(1, K + 1)], 1) * wd
    lag = None
    if "msd" in st.fields:
        lag = (np.array(o.msd_lags, float) if st.exact else
               np.array(st.lag_samples) * st.si_eff)
    desc = ", ".join(f"{sp.name} (rho {d:g}, f {f:g})"
                     for sp, d, f in zip(o.species, st.density, st.fraction))
    src = (os.path.basename(files[0]) if len(files) == 1 else
           f"{len(files)} files, {os.path.basename(files[0])} ... {os.path.basename(files[-1])}")
    rev = tio.git_revision()
    code = f"taichi-chute {tio.package_version()}" + (f" (git {rev})" if rev else "")
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    attrs: Dict[str, Any] = {
        "title": o.title or f"{FORMAT_NAMES[fmt]} particle data, ingested: theta = "
                            f"{o.theta:g} deg, {desc}",
        "source": f"python -m analysis.ingest from {FORMAT_NAMES[fmt]} ({src})",
        "theta_deg": float(o.theta),
        "box_x": float(st.box_x), "box_z": float(st.box_z),
        "strip_width": float(wd),
        "n_particles": int(st.n),
        "sample_interval": float(o.sample_interval if (st.exact and o.sample_interval)
                                 else st.si_eff),
        "window": float(o.window if st.exact else st.spw * st.si_eff),
        "time_coordinates": (
            "exact: the requested sample interval, window and lags" if st.exact else
            "step-rounded: sample interval, window and lags are whole numbers of the file's "
            "steps of dt"),
        "history": f"{now}: created by python -m analysis.ingest from {FORMAT_NAMES[fmt]} "
                   f"({src}); {code}",
        "ingest_format": fmt,
        "ingest_files": json.dumps([os.path.abspath(f) for f in files[:1]] +
                                   ([os.path.abspath(files[-1])] if len(files) > 1 else [])),
        "ingest_file_count": len(files),
        "ingest_species": json.dumps({sp.type: {"name": sp.name, "density": sp.density}
                                      for sp in o.species}),
        "ingest_ignored_types": json.dumps(sorted(st.ignored)),
        "ingest_axes": (f"x (flow) = file {o.flow_axis}, y (normal) = file {o.normal_axis}, "
                        f"z (neutral) = file {AXES[st.perm[2]]}"),
        "ingest_units": json.dumps({"d": st.D, "g": st.G, "time_unit": st.T,
                                    "velocity_unit": st.U, "note": "file units per "
                                    "Dataset unit: lengths / d, times / sqrt(d/g)"}),
        "ingest_base": st.base,
        "ingest_fields_missing": "stress (a particle dump holds no contact forces)"
                                 + ("" if st.rotational else
                                    "; kinetic_energy_rotational (no spins in the file)"),
    }
    if o.command:
        attrs["ingest_command"] = o.command
    if o.arrangement:
        attrs["arrangement"] = o.arrangement
    if st.n_base is not None:
        attrs["n_base_particles"] = st.n_base
    if st.dt is not None:
        attrs["dt"] = float(st.dt / st.T)
    if st.step_mode:
        attrs.update({"sample_steps": st.sample_steps, "window_steps": st.spw * st.sample_steps,
                      "flow_start_step": st.tilt_step})
        if lag is not None:
            attrs["lag_steps"] = [L * st.sample_steps for L in st.lag_samples]
    return tio.build_dataset(np.array(bounds), data, y=yb.mean(1), y_bounds=yb, species=names,
                             fraction=st.fraction, density=st.density, mass=st.mass,
                             diameter=st.diameter, lag=lag, time=np.array(centres),
                             attrs=attrs)


def write(ds, out: str) -> str:
    path = output_path(out)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tio.write_dataset_atomic(ds, path)
    return path


__all__ = ["Options", "Species", "ingest", "write", "check_options", "parse_species_item",
           "species_from_toml", "output_path", "DEFAULT_FIELDS", "IngestError"]
