"""Semantic checks of a built Config: ranges, choices and cross-field rules, before any compute.

The contact numbers come from physics.py, the module the engine itself uses, so a config that
passes here is never refused later by the engine's own dt / damping checks.
"""
from __future__ import annotations

import difflib
import math

# Fewer steps per contact than this resolves a collision badly; shared with the engine.
from ..physics import MIN_STEPS_PER_CONTACT
from .schema import (ARCHS, ARRANGEMENTS, BASE_KINDS, CONTACT_MODELS, DAMPING_CONVENTIONS,
                     TANGENTIAL_HISTORIES,
                     PRECISIONS,
                     SAMPLING_FIELDS, Config, ConfigError)

FRACTION_TOL = 1e-9
# A neighbour grid needs at least three cells per periodic direction, otherwise a particle's
# stencil wraps onto itself and pairs are counted twice.
MIN_BOX_CELLS = 3


def pair_tables(cfg: Config):
    """The contact law's tables for this config: physics.PairTables (linear; raises ValueError
    when some pair is overdamped) or hertz.HertzMindlinTables."""
    from .. import physics

    sc, ct = cfg.scene, cfg.contact
    rolling = submodel_coefficients("contact.rolling", ct.rolling)
    per_pair = pair_values(cfg, rolling)
    rolling_pairs = {k: per_pair.pop(k) for k in list(per_pair) if rolling and k in rolling}
    if ct.model == "hertz_mindlin":
        from .. import hertz
        t = hertz.build_tables([s.density for s in sc.species],
                               [s.diameter for s in sc.species], ct.youngs_modulus,
                               ct.poisson_ratio, ct.restitution, ct.tangential_damping,
                               ct.friction, ct.softening, ct.impact_velocity,
                               per_pair=per_pair)
    else:
        t = physics.build_tables([s.density for s in sc.species],
                                 [s.diameter for s in sc.species], ct.k_n, ct.k_t, ct.damping,
                                 ct.gamma_n, ct.restitution, ct.gamma_t, ct.friction,
                                 ct.softening, tangential_history=ct.tangential_history,
                                 per_pair=per_pair)
    t.rolling = rolling
    t.per_pair.update(rolling_pairs)  # the rolling sub-model's own names, not softened
    return t


def pair_values(cfg: Config, rolling=None):
    """The coefficients ``[contact.materials]`` and ``[[contact.pairs]]`` make differ between
    pairs: {name: [S, S + 1] table} (column S the base), config units (contact.pairs).
    Raises ConfigError naming the key of a bad entry."""
    from ..contact import MODELS, ROLLING, LawSpec
    from ..contact.pairs import PairError
    from ..contact.pairs import pair_values as _pair_values

    from ..contact.pairs import MIXING
    ct = cfg.contact
    _check_choice("contact.mixing", ct.mixing, tuple(MIXING))
    if not ct.materials and not ct.pairs:
        return {}
    model = ct.model if ct.model in MODELS else "linear"
    spec = LawSpec(model, *MODELS[model],
                   rolling=ROLLING[rolling["model"]] if rolling else None)
    defaults = {"friction": ct.friction, "restitution": ct.restitution,
                "gamma_n": ct.gamma_n, "gamma_t": ct.gamma_t,
                "tangential_damping": ct.tangential_damping}
    defaults.update({k: v for k, v in (rolling or {}).items() if k != "model"})
    try:
        return _pair_values(spec, [s.name for s in cfg.scene.species], defaults,
                            ct.materials, ct.pairs, ct.mixing,
                            ct.damping if model == "linear" else "restitution")
    except PairError as exc:
        raise ConfigError(exc.key, exc.reason) from None


def submodel_coefficients(key: str, table):
    """A sub-model table of the config (e.g. ``[contact.rolling]``) with every coefficient
    its declaration has, defaults filled in; None for none. Raises ConfigError naming the
    key for an unknown model, an unknown coefficient or one out of its range."""
    from ..contact import ROLLING
    if not table:
        return None
    models = {"contact.rolling": ROLLING}[key]
    model = table.get("model")
    if model is None:
        raise ConfigError(f"{key}.model", "missing; allowed: " + ", ".join(sorted(models)))
    if model not in models:
        raise ConfigError(f"{key}.model", f"{model!r} is not one of "
                          + ", ".join(repr(m) for m in sorted(models)))
    declared = {c.name: c for c in models[model].coefficients}
    out = {"model": model}
    for k, v in table.items():
        if k == "model":
            continue
        if k not in declared:
            close = difflib.get_close_matches(k, list(declared), n=1, cutoff=0.6)
            hint = f"; did you mean {key}.{close[0]}?" if close else ""
            raise ConfigError(f"{key}.{k}", f"unknown coefficient of {model!r}{hint} "
                              f"(allowed: {', '.join(declared)})")
        if isinstance(v, str) or not declared[k].admits(v):
            raise ConfigError(f"{key}.{k}", f"{_fmt(v)} is out of range; allowed: "
                              f"{declared[k].allowed()}")
    for name, c in declared.items():
        out[name] = float(table.get(name, c.default))
    return out


def _overdamped_pair(cfg: Config, gamma_n) -> None:
    """Name a pair whose per-pair gamma_n overdamps it (ConfigError)."""
    from .. import physics
    sc, ct = cfg.scene, cfg.contact
    t = physics.build_tables([s.density for s in sc.species], [s.diameter for s in sc.species],
                             ct.k_n, ct.k_t, "gamma", 0.0, softening=ct.softening)
    S, root = len(sc.species), math.sqrt(ct.softening)
    names = [s.name for s in sc.species] + ["base"]
    for i in range(S):
        for j in range(S + 1):
            m = t.m_eff[i, j] if j < S else t.mass[i]
            limit = 2.0 * math.sqrt(t.k_n / m) * root
            if not gamma_n[i, j] < limit:
                where = "contact.pairs" if ct.pairs else "contact.materials"
                raise ConfigError(where, f"gamma_n = {_fmt(float(gamma_n[i, j]))} of the pair "
                                  f"{names[i]}-{names[j]} overdamps it (no rebound); allowed: "
                                  f"gamma_n < 2 sqrt(k_n/m_eff) = {_fmt(limit)}")


def min_contact_time(cfg: Config) -> float:
    """Shortest collision time in the scene (a pair of the lightest particles)."""
    from ..contact import shortest_time_scale

    return shortest_time_scale(pair_tables(cfg))


def default_dt(cfg: Config) -> float:
    """The time step the engine will use: ``time.dt`` or t_c / steps_per_contact."""
    if cfg.time.dt is not None:
        return cfg.time.dt
    return min_contact_time(cfg) / cfg.time.steps_per_contact


def run_dt(cfg: Config) -> float:
    """The time step of a run of ``cfg`` (the batch runner's): ``time.dt`` as given (validated to
    divide ``sampling.sample_interval``), else t_c / steps_per_contact lowered to the nearest
    step that divides the sample interval (physics.whole_steps_dt)."""
    from .. import physics

    if cfg.time.dt is not None:
        return cfg.time.dt
    return physics.whole_steps_dt(default_dt(cfg), cfg.sampling.sample_interval)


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
    _check_range("engine.sort_interval", en.sort_interval, lo=0)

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
    _check_choice("contact.model", ct.model, CONTACT_MODELS)
    _check_range("contact.friction", ct.friction, lo=0.0)
    _check_range("contact.softening", ct.softening, lo=1.0)
    per_pair = pair_values(cfg, submodel_coefficients("contact.rolling", ct.rolling))
    if ct.model == "hertz_mindlin":
        _check_range("contact.youngs_modulus", ct.youngs_modulus, lo=0.0, lo_open=True)
        _check_range("contact.poisson_ratio", ct.poisson_ratio, lo=-1.0, hi=0.5, lo_open=True,
                     hi_open=True)
        _check_range("contact.restitution", ct.restitution, lo=0.01, hi=1.0)
        _check_range("contact.tangential_damping", ct.tangential_damping, lo=0.0)
        _check_range("contact.impact_velocity", ct.impact_velocity, lo=0.0, lo_open=True)
    else:
        _check_range("contact.k_n", ct.k_n, lo=0.0, lo_open=True)
        if ct.k_t is not None:
            _check_range("contact.k_t", ct.k_t, lo=0.0)
        _check_choice("contact.damping", ct.damping, DAMPING_CONVENTIONS)
        _check_range("contact.gamma_n", ct.gamma_n, lo=0.0)
        _check_range("contact.restitution", ct.restitution, lo=0.0, hi=1.0, lo_open=True)
        _check_range("contact.gamma_t", ct.gamma_t, lo=0.0)
        _check_choice("contact.tangential_history", ct.tangential_history, TANGENTIAL_HISTORIES)
        try:
            pair_tables(cfg)
        except ValueError:
            if "gamma_n" in per_pair:
                _overdamped_pair(cfg, per_pair["gamma_n"])
            # A contact with a fixed base particle uses the flowing particle's mass, so the
            # heaviest particle against the base has the largest m_eff and is overdamped first.
            m_max = max(s.density * s.diameter ** 3 for s in sc.species) / min(
                s.density * s.diameter ** 3 for s in sc.species)
            limit = 2.0 * math.sqrt(ct.k_n / m_max)
            raise ConfigError("contact.gamma_n",
                              f"{_fmt(ct.gamma_n)} overdamps the heaviest particle (no "
                              f"rebound); allowed: 0 <= gamma_n < 2 sqrt(k_n/m_max) = "
                              f"{_fmt(limit)}") from None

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
    if tm.dt is not None and not _is_multiple(sa.sample_interval, tm.dt):
        raise ConfigError("time.dt",
                          f"{_fmt(tm.dt)} does not divide sampling.sample_interval = "
                          f"{_fmt(sa.sample_interval)} into whole steps ({sa.sample_interval / tm.dt:.6g}"
                          f"); allowed: sample_interval / n for a whole n, e.g. "
                          f"{sa.sample_interval / math.ceil(sa.sample_interval / tm.dt):.6g}, "
                          "or no time.dt (t_c/steps_per_contact, rounded down to one)")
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
    if out.snapshot_interval is not None:
        _check_range("output.snapshot_interval", out.snapshot_interval, lo=0.0)
        if out.snapshot_interval > 0 and not _is_multiple(out.snapshot_interval,
                                                          sa.sample_interval):
            raise ConfigError("output.snapshot_interval",
                              f"{_fmt(out.snapshot_interval)}; allowed: 0 (off) or a whole "
                              f"multiple of sampling.sample_interval = {_fmt(sa.sample_interval)}")
