"""Scene and run configuration: plain dataclasses, validated before any compute.

The TOML layout mirrors these classes one section per class::

    [scene]  [[scene.species]]  [contact]  [time]  [sampling]  [output]  [engine]

Every number is dimensionless: lengths in particle diameters d, masses in units of the
lightest particle, time in sqrt(d/g).
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import re
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (pyproject allows it)
    import tomli as tomllib

import tomli_w

# Fewer steps per contact than this resolves a collision badly; shared with the engine.
from .physics import MIN_STEPS_PER_CONTACT

ARRANGEMENTS = ("mixed", "heavy_near_base", "light_near_base", "tagged")
DAMPING_CONVENTIONS = ("gamma", "restitution")
BASE_KINDS = ("bumpy", "flat")
ARCHS = ("cpu", "cuda", "vulkan", "metal", "auto")
PRECISIONS = ("f32", "f64")
SAMPLING_FIELDS = (
    "packing_fraction",
    "particle_count",
    "velocity",
    "granular_temperature",
    "stress",
    "center_of_mass",
    "kinetic_energy",
    "msd",
)


@dataclass
class Species:
    name: str
    density: float = 1.0
    fraction: float = 1.0
    diameter: float = 1.0


@dataclass
class SceneConfig:
    box_x: float = 20.0
    box_z: float = 20.0
    n_particles: int = 10000
    species: List[Species] = field(
        default_factory=lambda: [
            Species("light", 1.0, 0.5),
            Species("heavy", 3.0, 0.5),
        ]
    )
    base: str = "bumpy"  # "bumpy": 1.2 d slice of a random dense packing; "flat": frictional wall
    base_thickness: float = 1.2
    # smallest overlap (d) with which a particle could cross the bumpy base: thinner gaps are
    # plugged (scene.seal_base); 0 keeps the raw slice, which can leak soft or fast particles
    base_seal: float = 0.05
    theta: float = 25.0  # degrees
    arrangement: str = "mixed"
    seed: int = 0
    lattice_spacing: float = 1.1  # initial cubic lattice spacing, > max diameter (no contacts)
    initial_speed: float = 0.5  # std of the random initial velocity components


@dataclass
class ContactConfig:
    k_n: float = 2.0e5
    k_t: Optional[float] = None  # None -> 2/7 k_n
    damping: str = "gamma"
    gamma_n: float = 50.0  # force -m_eff gamma_n v_n
    restitution: float = 0.88  # used when damping = "restitution": same e for every pair
    gamma_t: float = 0.0
    friction: float = 0.5  # Coulomb mu; 0 compiles a frictionless scene without history


@dataclass
class TimeConfig:
    dt: Optional[float] = None  # None -> t_c / steps_per_contact of the lightest pair
    steps_per_contact: float = 50.0
    settle_time: float = 20.0  # at theta = 0
    tilt_time: float = 0.0  # 0 = tilt at once; > 0 ramps theta linearly
    duration: float = 100.0  # after tilting
    stop_at_steady: bool = False


@dataclass
class SamplingConfig:
    sample_interval: float = 0.1
    window: float = 20.0
    strip_width: float = 1.0
    fields: List[str] = field(default_factory=lambda: list(SAMPLING_FIELDS[:-1]))
    msd_lags: List[float] = field(default_factory=lambda: [0.5, 1.0, 2.0, 4.0])


@dataclass
class OutputConfig:
    directory: str = "out/default"
    checkpoint_interval: float = 50.0  # simulated time between checkpoints
    quiet: bool = False


@dataclass
class EngineConfig:
    arch: str = "cpu"
    precision: str = "f64"
    threads: Optional[int] = None  # CPU threads; None -> all cores
    skin: float = 0.15  # neighbour-list skin, d (benchmarks/throughput: speed only, no error)
    neighbor_capacity: int = 0  # 0 -> sized from the scene; grows on overflow


@dataclass
class Config:
    scene: SceneConfig = field(default_factory=SceneConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)


# --------------------------------------------------------------------------------------------
# Loading and validation.
#
# Plain dataclasses plus hand-written checks rather than pydantic: the engine reads these classes
# directly, the checks need cross-field context (fractions summing to one, box vs. cell size, dt vs.
# contact time) that is clearer as code, and every message must be one line that names the full
# dotted key, which pydantic's multi-line error reports do not give without as much glue code.
# --------------------------------------------------------------------------------------------

SECTIONS = ("scene", "contact", "time", "sampling", "output", "engine")
FRACTION_TOL = 1e-9
# A neighbour grid needs at least three cells per periodic direction, otherwise a particle's
# stencil wraps onto itself and pairs are counted twice.
MIN_BOX_CELLS = 3


class ConfigError(ValueError):
    """A bad configuration; ``str(err)`` is one line naming the full dotted key."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}")


# The small scene that ``python -m taichi_chute.run`` runs with no argument: about 1500 flowing
# particles in a 10 d x 10 d box, sized to finish within a few minutes on two CPU cores.
DEFAULT_SCENE: Dict[str, Any] = {
    "scene": {
        "box_x": 10.0,
        "box_z": 10.0,
        "n_particles": 1500,
        "species": [
            {"name": "light", "density": 1.0, "fraction": 0.5, "diameter": 1.0},
            {"name": "heavy", "density": 3.0, "fraction": 0.5, "diameter": 1.0},
        ],
        "base": "bumpy",
        "theta": 25.0,
        "arrangement": "mixed",
        "seed": 0,
    },
    "contact": {"damping": "gamma", "friction": 0.5},
    "time": {"settle_time": 5.0, "tilt_time": 0.0, "duration": 20.0},
    "sampling": {
        "sample_interval": 0.1,
        "window": 2.0,
        "strip_width": 1.0,
        "fields": list(SAMPLING_FIELDS),
        "msd_lags": [0.5, 1.0, 2.0],
    },
    "output": {"directory": "out/default", "checkpoint_interval": 5.0},
    "engine": {"arch": "cpu", "precision": "f64"},
}

_SECTION_CLASSES = typing.get_type_hints(Config)


def _hints(cls) -> Dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Union:
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return f"{_describe(inner[0])} (or omitted)"
    if origin in (list, List):
        (item,) = typing.get_args(tp)
        plural = {str: "strings", float: "numbers", int: "integers"}
        return "an array of tables" if item is Species else f"a list of {plural[item]}"
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _typename(v) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _unknown_key(key: str, name: str, valid: Sequence[str]) -> ConfigError:
    hint = ""
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    if close:
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        hint = f"; did you mean {parent + '.' if parent else ''}{close[0]}?"
    else:
        # A key put in the wrong section is the other common typo.
        for sec, cls in _SECTION_CLASSES.items():
            if name in _hints(cls):
                hint = f"; did you mean {sec}.{name}?"
                break
    return ConfigError(key, f"unknown key{hint} (allowed: {', '.join(valid)})")


def _coerce(value, tp, key: str):
    origin = typing.get_origin(tp)
    if origin is Union:
        if value is None:
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(value, inner[0], key)
    bad = ConfigError(key, f"expected {_describe(tp)}, got {value!r} ({_typename(value)})")
    if origin in (list, List):
        if not isinstance(value, (list, tuple)):
            raise bad
        (item,) = typing.get_args(tp)
        return [_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        # bool is an int subclass; "true" for a particle count is a mistake, not 1.
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, f"expected a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = _to_dict(value)
        if not isinstance(value, dict):
            raise bad
        return _build(tp, value, key)
    raise TypeError(f"unsupported field type {tp!r} at {key}")  # a bug in this module


def _build(cls, d: dict, prefix: str):
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in hints:
            raise _unknown_key(key, str(k), names)
        kwargs[k] = _coerce(v, hints[k], key)
    if cls is Species and "name" not in kwargs:
        raise ConfigError(f"{prefix}.name", "missing; every species needs a name")
    return cls(**kwargs)


def _to_dict(obj) -> dict:
    """Dataclass -> plain nested dict (lists copied), keeping None values."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = _to_dict(v)
        elif isinstance(v, (list, tuple)):
            v = [_to_dict(x) if dataclasses.is_dataclass(x) and not isinstance(x, type) else x
                 for x in v]
        out[f.name] = v
    return out


def config_to_dict(cfg: Config, drop_none: bool = True) -> Dict[str, Any]:
    """Nested plain dict of ``cfg``; ``None`` values are dropped by default (TOML has no null,
    and every optional field defaults to None, so dropping them round-trips)."""
    d = _to_dict(cfg)
    if drop_none:
        d = _drop_none(d)
    return d


def _drop_none(v):
    if isinstance(v, dict):
        return {k: _drop_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_drop_none(x) for x in v]
    return v


# ---- physics helpers used by the checks ------------------------------------------------------
# The numbers come from physics.py, the module the engine itself uses, so a config that passes
# here is never refused later by the engine's own dt / damping checks.

def pair_tables(cfg: Config):
    """physics.PairTables for this config (raises ValueError when some pair is overdamped)."""
    from . import physics

    sc, ct = cfg.scene, cfg.contact
    return physics.build_tables([s.density for s in sc.species], [s.diameter for s in sc.species],
                                ct.k_n, ct.k_t, ct.damping, ct.gamma_n, ct.restitution,
                                ct.gamma_t, ct.friction)


def min_contact_time(cfg: Config) -> float:
    """Shortest collision time in the scene (a pair of the lightest particles)."""
    from . import physics

    return physics.shortest_contact_time(pair_tables(cfg))


def default_dt(cfg: Config) -> float:
    """The time step the engine will use: ``time.dt`` or t_c / steps_per_contact."""
    if cfg.time.dt is not None:
        return cfg.time.dt
    return min_contact_time(cfg) / cfg.time.steps_per_contact


# ---- semantic checks ------------------------------------------------------------------------

def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else repr(v)


def _check_range(key, v, lo=None, hi=None, lo_open=False, hi_open=False, name=None):
    name = name or key.rsplit(".", 1)[-1]
    bad = (lo is not None and (v <= lo if lo_open else v < lo)) or (
        hi is not None and (v >= hi if hi_open else v > hi))
    if bad:
        parts = []
        if lo is not None:
            parts.append(f"{_fmt(lo)} {'<' if lo_open else '<='} ")
        parts.append(name)
        if hi is not None:
            parts.append(f" {'<' if hi_open else '<='} {_fmt(hi)}")
        raise ConfigError(key, f"{_fmt(v)} is out of range; allowed: {''.join(parts)}")


def _check_choice(key, v, choices):
    if v not in choices:
        hint = difflib.get_close_matches(str(v), choices, n=1, cutoff=0.5)
        dym = f"; did you mean {hint[0]!r}?" if hint else ""
        raise ConfigError(key, f"{v!r} is not allowed{dym} (allowed: {', '.join(choices)})")


def _is_multiple(a: float, b: float) -> bool:
    r = a / b
    return abs(r - round(r)) <= 1e-9 * max(1.0, abs(r))


def _check(cfg: Config) -> None:
    sc, ct, tm, sa, out, en = cfg.scene, cfg.contact, cfg.time, cfg.sampling, cfg.output, cfg.engine

    # engine first: the box check below depends on the skin
    _check_choice("engine.arch", en.arch, ARCHS)
    _check_choice("engine.precision", en.precision, PRECISIONS)
    if en.threads is not None:
        _check_range("engine.threads", en.threads, lo=1)
    _check_range("engine.skin", en.skin, lo=0.0, lo_open=True)
    _check_range("engine.neighbor_capacity", en.neighbor_capacity, lo=0)

    # scene
    if not sc.species:
        raise ConfigError("scene.species", "needs at least one species")
    seen = {}
    for i, s in enumerate(sc.species):
        k = f"scene.species[{i}]"
        if not s.name.strip():
            raise ConfigError(f"{k}.name", "must be a non-empty string")
        if s.name in seen:
            raise ConfigError(f"{k}.name", f"{s.name!r} repeats scene.species[{seen[s.name]}].name;"
                                           " species names must be unique")
        seen[s.name] = i
        _check_range(f"{k}.density", s.density, lo=0.0, lo_open=True)
        _check_range(f"{k}.fraction", s.fraction, lo=0.0, hi=1.0, lo_open=True)
        _check_range(f"{k}.diameter", s.diameter, lo=0.0, lo_open=True)
    total = math.fsum(s.fraction for s in sc.species)
    if abs(total - 1.0) > FRACTION_TOL:
        last = f"scene.species[{len(sc.species) - 1}].fraction"
        raise ConfigError(last, f"species fractions sum to {total:.12g}; allowed: sum of "
                                f"scene.species[*].fraction = 1 (within {FRACTION_TOL:g})")
    _check_range("scene.n_particles", sc.n_particles, lo=1)
    for i, s in enumerate(sc.species):
        if s.fraction * sc.n_particles < 1.0:
            raise ConfigError(f"scene.species[{i}].fraction",
                              f"{_fmt(s.fraction)} x scene.n_particles = {sc.n_particles} is less "
                              "than one particle; allowed: fraction >= 1/n_particles")
    dmax = max(s.diameter for s in sc.species)
    cell = dmax + en.skin
    for name in ("box_x", "box_z"):
        v = getattr(sc, name)
        if v < MIN_BOX_CELLS * cell:
            raise ConfigError(f"scene.{name}",
                              f"{_fmt(v)} is too small; allowed: {name} >= {MIN_BOX_CELLS} "
                              f"neighbour cells = {_fmt(MIN_BOX_CELLS * cell)} "
                              "(3 x (max diameter + engine.skin))")
    _check_choice("scene.base", sc.base, BASE_KINDS)
    _check_range("scene.base_thickness", sc.base_thickness, lo=0.0, lo_open=sc.base == "bumpy")
    _check_range("scene.base_seal", sc.base_seal, lo=0.0, hi=0.5, hi_open=True)
    _check_range("scene.theta", sc.theta, lo=0.0, hi=90.0, hi_open=True)
    _check_choice("scene.arrangement", sc.arrangement, ARRANGEMENTS)
    if sc.arrangement != "mixed" and len(sc.species) < 2:
        raise ConfigError("scene.arrangement", f"{sc.arrangement!r} needs at least two species; "
                                               "allowed with one species: 'mixed'")
    if sc.arrangement == "tagged":
        s0 = sc.species[0]
        for i, s in enumerate(sc.species[1:], start=1):
            for attr in ("density", "diameter"):
                if getattr(s, attr) != getattr(s0, attr):
                    raise ConfigError(
                        f"scene.species[{i}].{attr}",
                        f"{_fmt(getattr(s, attr))}: arrangement 'tagged' is the identical-particle "
                        f"control; allowed: equal to scene.species[0].{attr} = "
                        f"{_fmt(getattr(s0, attr))}")
    if sc.arrangement in ("heavy_near_base", "light_near_base"):
        if len({s.density for s in sc.species}) < 2:
            raise ConfigError("scene.arrangement",
                              f"{sc.arrangement!r} needs species of different densities; "
                              "allowed for identical particles: 'mixed', 'tagged'")
    if not 0 <= sc.seed < 2 ** 63:
        raise ConfigError("scene.seed", f"{sc.seed} is out of range; allowed: 0 <= seed < 2^63")
    if not sc.lattice_spacing > dmax:
        raise ConfigError("scene.lattice_spacing",
                          f"{_fmt(sc.lattice_spacing)} would start particles in contact; allowed: "
                          f"lattice_spacing > max diameter = {_fmt(dmax)}")
    _check_range("scene.initial_speed", sc.initial_speed, lo=0.0)

    # contact
    _check_range("contact.k_n", ct.k_n, lo=0.0, lo_open=True)
    if ct.k_t is not None:
        _check_range("contact.k_t", ct.k_t, lo=0.0)
    _check_choice("contact.damping", ct.damping, DAMPING_CONVENTIONS)
    _check_range("contact.gamma_n", ct.gamma_n, lo=0.0)
    _check_range("contact.restitution", ct.restitution, lo=0.0, hi=1.0, lo_open=True)
    _check_range("contact.gamma_t", ct.gamma_t, lo=0.0)
    _check_range("contact.friction", ct.friction, lo=0.0)
    try:
        pair_tables(cfg)
    except ValueError:
        # A contact with a fixed base particle uses the flowing particle's mass, so the heaviest
        # particle against the base has the largest m_eff and is the first to be overdamped.
        m_max = max(s.density * s.diameter ** 3 for s in sc.species) / min(
            s.density * s.diameter ** 3 for s in sc.species)
        limit = 2.0 * math.sqrt(ct.k_n / m_max)
        raise ConfigError("contact.gamma_n",
                          f"{_fmt(ct.gamma_n)} overdamps the heaviest particle (no rebound); "
                          f"allowed: 0 <= gamma_n < 2 sqrt(k_n/m_max) = {_fmt(limit)}") from None

    # time
    if tm.dt is not None:
        _check_range("time.dt", tm.dt, lo=0.0, lo_open=True)
    _check_range("time.steps_per_contact", tm.steps_per_contact, lo=MIN_STEPS_PER_CONTACT)
    tc = min_contact_time(cfg)
    if tm.dt is not None and tm.dt > tc / MIN_STEPS_PER_CONTACT:
        raise ConfigError("time.dt",
                          f"{_fmt(tm.dt)} under-resolves the lightest pair's contact time "
                          f"t_c = {tc:.4g}; allowed: 0 < dt <= t_c/{MIN_STEPS_PER_CONTACT:g} = "
                          f"{tc / MIN_STEPS_PER_CONTACT:.4g}")
    _check_range("time.settle_time", tm.settle_time, lo=0.0)
    _check_range("time.tilt_time", tm.tilt_time, lo=0.0)
    _check_range("time.duration", tm.duration, lo=0.0, lo_open=True)

    # sampling
    dt = default_dt(cfg)
    if sa.sample_interval < dt:
        raise ConfigError("sampling.sample_interval",
                          f"{_fmt(sa.sample_interval)} is shorter than one time step; allowed: "
                          f"sample_interval >= dt = {dt:.4g}")
    if sa.window < sa.sample_interval or not _is_multiple(sa.window, sa.sample_interval):
        raise ConfigError("sampling.window",
                          f"{_fmt(sa.window)}; allowed: a whole multiple (>= 1) of "
                          f"sampling.sample_interval = {_fmt(sa.sample_interval)}")
    if sa.window > tm.duration:
        raise ConfigError("sampling.window",
                          f"{_fmt(sa.window)} is longer than time.duration = {_fmt(tm.duration)}, "
                          "so no window would complete; allowed: window <= duration")
    _check_range("sampling.strip_width", sa.strip_width, lo=0.0, lo_open=True)
    if not sa.fields:
        raise ConfigError("sampling.fields",
                          f"empty; allowed: one or more of {', '.join(SAMPLING_FIELDS)}")
    for i, f in enumerate(sa.fields):
        _check_choice(f"sampling.fields[{i}]", f, SAMPLING_FIELDS)
        if f in sa.fields[:i]:
            raise ConfigError(f"sampling.fields[{i}]", f"{f!r} is listed twice")
    if "msd" in sa.fields:
        if not sa.msd_lags:
            raise ConfigError("sampling.msd_lags", "empty while sampling.fields asks for 'msd'; "
                                                   "allowed: one or more lag times > 0")
        for i, lag in enumerate(sa.msd_lags):
            k = f"sampling.msd_lags[{i}]"
            if not 0.0 < lag <= sa.window:
                raise ConfigError(k, f"{_fmt(lag)} is out of range; allowed: 0 < lag <= "
                                     f"sampling.window = {_fmt(sa.window)}")
            if not _is_multiple(lag, sa.sample_interval):
                raise ConfigError(k, f"{_fmt(lag)}; allowed: a multiple of "
                                     f"sampling.sample_interval = {_fmt(sa.sample_interval)}")
            if i and lag <= sa.msd_lags[i - 1]:
                raise ConfigError(k, f"{_fmt(lag)}; allowed: lags strictly increasing")

    # output
    if not out.directory.strip():
        raise ConfigError("output.directory", "must be a non-empty path")
    _check_range("output.checkpoint_interval", out.checkpoint_interval, lo=0.0, lo_open=True)


# ---- public entry points --------------------------------------------------------------------

def config_from_dict(d: Dict[str, Any]) -> Config:
    """Build and validate a Config from nested plain data (e.g. parsed TOML).

    Missing keys take the dataclass defaults; an unknown key, a wrong type or an out-of-range
    value raises ConfigError. ``d`` is not modified."""
    if not isinstance(d, dict):
        raise ConfigError("config", f"expected a table, got {_typename(d)}")
    cfg = _build(Config, copy.deepcopy(d), "")
    _check(cfg)
    return cfg


def validate(cfg: Config) -> Config:
    """Run every check on an already-built Config; returns a normalised copy (ints in float
    fields become floats, list fields become fresh lists)."""
    if not isinstance(cfg, Config):
        raise ConfigError("config", f"expected a Config, got {type(cfg).__name__}")
    return config_from_dict(_to_dict(cfg))


_PATH_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _resolve(path: str) -> Tuple[List[Tuple[str, Optional[int]]], Any]:
    """Parse ``scene.species[1].fraction`` into tokens and the target field's type."""
    tokens = []
    tp: Any = Config
    done = ""
    for part in path.split("."):
        m = _PATH_TOKEN.match(part)
        if not m:
            raise ConfigError(path, "malformed key; expected e.g. scene.theta or "
                                    "scene.species[1].fraction")
        name, idx = m.group(1), m.group(2)
        if not (dataclasses.is_dataclass(tp) and isinstance(tp, type)):
            raise ConfigError(path, f"{done} is not a table")
        hints = _hints(tp)
        key = f"{done}.{name}" if done else name
        if name not in hints:
            raise _unknown_key(key, name, [f.name for f in dataclasses.fields(tp)])
        tp = hints[name]
        if idx is not None:
            if typing.get_origin(tp) not in (list, List):
                raise ConfigError(key, "is not a list; remove the [index]")
            (tp,) = typing.get_args(tp)
            key = f"{key}[{idx}]"
        tokens.append((name, None if idx is None else int(idx)))
        done = key
    return tokens, tp


def _parse_override_value(text: str, tp) -> Any:
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    base = tp
    if typing.get_origin(tp) is Union:
        base = [a for a in typing.get_args(tp) if a is not type(None)][0]
        if isinstance(value, str) and value.lower() in ("none", "null"):
            return None
    if base is str and not isinstance(value, str):
        # scene.species[0].name=1.5 or output.directory=2024 mean the text, not a number
        value = text.strip()
    return value


def apply_overrides(d: Dict[str, Any], overrides: Iterable[str]) -> Dict[str, Any]:
    """Apply ``key=value`` strings to a raw config dict (returns a new dict, unvalidated)."""
    d = copy.deepcopy(d)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(str(item), "override must look like key=value, e.g. scene.theta=29")
        path, text = item.split("=", 1)
        path = path.strip()
        tokens, tp = _resolve(path)
        value = _parse_override_value(text, tp)
        node: Any = d
        done = ""
        cls: Any = Config
        for j, (name, idx) in enumerate(tokens):
            last = j == len(tokens) - 1
            key = f"{done}.{name}" if done else name
            if not isinstance(node, dict):
                raise ConfigError(done, f"expected a table, got {_typename(node)}")
            ftype = _hints(cls)[name]
            if idx is None:
                if last:
                    node[name] = value
                    break
                if name not in node:
                    node[name] = {}
                node, cls = node[name], ftype
                done = key
                continue
            if name not in node:
                # indexing into a list the file did not set: start from the default list
                node[name] = _to_dict(cls())[name]
            seq = node[name]
            if not isinstance(seq, list) or idx >= len(seq):
                n = len(seq) if isinstance(seq, list) else 0
                raise ConfigError(f"{key}[{idx}]",
                                  f"index out of range; {key} has {n} entries (allowed: 0..{n - 1})")
            if last:
                seq[idx] = value
                break
            node, cls = seq[idx], typing.get_args(ftype)[0]
            done = f"{key}[{idx}]"
    return d


def load_config(path: Optional[str] = None, overrides: Sequence[str] = ()) -> Config:
    """Load a TOML scene file (or DEFAULT_SCENE when ``path`` is None), apply ``--set`` style
    overrides and validate. Every failure is a one-line ConfigError."""
    raw = copy.deepcopy(DEFAULT_SCENE) if path is None else read_toml(path)
    return config_from_dict(apply_overrides(raw, overrides))


def read_toml(path, error=None, what: str = "config"):
    """Parse a TOML file; any failure is one line ``error(path, reason)`` (ConfigError by
    default), never a traceback."""
    error = ConfigError if error is None else error
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(str(path), f"no such {what} file") from None
    except IsADirectoryError:
        raise error(str(path), "is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(str(path), f"invalid TOML: {str(exc).splitlines()[0]}") from None


def toml_value(v) -> str:
    """A one-line TOML value literal (scalars, arrays, inline tables) for ``key=value``
    overrides and run listings; floats round-trip exactly. tomli_w writes every scalar (string
    escapes, shortest float repr, nan/inf); arrays and tables are joined here because tomli_w
    spreads arrays over several lines."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_value(str(k))} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    return tomli_w.dumps({"v": v})[len("v = "):-1]


def config_to_toml(cfg: Config) -> str:
    """The full config as TOML text; ``config_from_toml`` of it gives an equal Config."""
    d = config_to_dict(cfg)
    return ("# taichi-chute config (lengths in d, time in sqrt(d/g), masses in m_lightest)\n\n"
            + tomli_w.dumps({sec: d.get(sec, {}) for sec in SECTIONS}))


def config_from_toml(text: str) -> Config:
    """Parse and validate TOML text (e.g. the ``config`` attribute of a profiles.nc)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"invalid TOML: {str(exc).splitlines()[0]}") from None
    return config_from_dict(raw)
