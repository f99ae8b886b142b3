"""What a config means before it runs: the resolved contact set, memory and cost estimates, and
the checks that refuse a run the machine cannot hold (numpy only; no Taichi).

Used by ``python -m taichi_chute.run CONFIG --dry-run`` and by the runner's pre-flight checks,
which run before the output directory is created or anything is allocated.
"""
from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Optional

from .config import Config, ConfigError, default_dt, pair_tables, run_dt
from .steploop.sizes import (REDUCTION_BLOCK_SIZE, ROWS_PER_TEAM, default_neighbor_capacity,
                             default_teams, n_strips_for)

#: particle-steps per second used for the cost *estimate*, measured by benchmarks/throughput.py
#: on the study scene (10 000 particles, developed flow, f64, k_n 2e5) on 2-core VMs, one
#: thread and two thread teams in the same interleaved rounds (``--scaling``, medians of 5;
#: benchmarks/results/throughput.json): one thread (serial loops, each pair once, a batch of
#: steps per launch) 8.3 M/s, two teams 15.6 M/s together, 7.8 M per core. The same code
#: ran 7-8.7 M/s on one thread across days: the VMs' speed varies. Softer contacts rebuild
#: the list more often (k_n 2e4: ~6 M/s on one thread). Another machine, precision or scene
#: size differs.
PARTICLE_STEPS_PER_SECOND_ONE_THREAD = 8.3e6
PARTICLE_STEPS_PER_CORE_SECOND = 7.8e6  # per thread team, with two or more

#: resident memory of the runner process before particle arrays count: Python with Taichi,
#: numpy, xarray, the compiled kernels and matplotlib for summary.png. Measured peak RSS: 197 MB
#: for the 10 000-particle throughput benchmark without plotting (arrays below ~25 MB of it;
#: benchmarks/results/throughput.json), 295 MiB for the 1500-particle demo run with its plot
PROCESS_BASE_BYTES = 300 * 2 ** 20

_I32 = 4


def _real_bytes(cfg: Config) -> int:
    return 8 if cfg.engine.precision == "f64" else 4


def neighbor_capacity(cfg: Config) -> int:
    """Neighbour-list row length the engine allocates (Engine.default_capacity)."""
    if cfg.engine.neighbor_capacity > 0:
        return int(cfg.engine.neighbor_capacity)
    d = [s.diameter for s in cfg.scene.species]
    return default_neighbor_capacity(min(d), max(d), cfg.engine.skin)


def base_particle_count(cfg: Config) -> int:
    """Expected number of fixed base particles (a base_thickness slice of a random packing at
    scene.BASE_PACKING_FRACTION, plus ~10 % plugs from sealing); 0 for a flat base."""
    sc = cfg.scene
    if sc.base != "bumpy":
        return 0
    from .scene import BASE_PACKING_FRACTION
    n = BASE_PACKING_FRACTION * sc.box_x * sc.box_z * sc.base_thickness / (math.pi / 6.0)
    return int(math.ceil(1.1 * n))


def msd_origins(cfg: Config) -> int:
    sa = cfg.sampling
    if "msd" not in sa.fields or not sa.msd_lags:
        return 0
    return max(int(round(l / sa.sample_interval)) for l in sa.msd_lags) + 1


def device_bytes(cfg: Config, n_base: Optional[int] = None) -> Dict[str, int]:
    """Bytes of the engine's, neighbour list's and reducer's fields that scale with the particle
    count, by component (the same shapes Engine, NeighborList and StripReducer allocate)."""
    n = cfg.scene.n_particles
    nb = base_particle_count(cfg) if n_base is None else int(n_base)
    R = _real_bytes(cfg)
    C = neighbor_capacity(cfg)
    friction = cfg.contact.friction > 0
    flat = cfg.scene.base == "flat"
    stress = "stress" in cfg.sampling.fields
    # x, v, w, f, tq, x_ref and the half-step v, w the force pass reads (3 reals each) and
    # species; a frictional flat wall keeps a spring, and the stress records its force
    particles = (n * (8 * 3 * R + _I32) + (n * 3 * R if flat and friction else 0)
                 + (n * 3 * R if flat and stress else 0) + nb * 3 * R)
    # nbr (int32) and xi (3 reals, with friction) per slot; the applied contact force (3
    # reals) per slot when the stress is sampled; count, half, touching per row; two ints
    # per cell item
    slots = n * C * (_I32 + (3 * R if friction else 0) + (3 * R if stress else 0))
    rows = n * 3 * _I32 + (n + nb) * 2 * _I32
    cpu = cfg.engine.arch in ("cpu", "auto")
    if cpu:
        # each pair once (the CPU's way): the mirror slot of every pair, for exports; and the
        # packed rows the force pass walks and the builds carry the springs from, half a row
        # per particle (higher partners and their springs) plus one start per row
        slots += n * C * _I32
        slots += n * ((C + 1) // 2) * (_I32 + (3 * R if friction else 0)) + (n + 1) * _I32
    else:
        # the full list's copy of the previous rows (nbr_old, xi_old, count_old, half_old)
        slots += n * C * (_I32 + (3 * R if friction else 0))
        rows += n * 2 * _I32
    # thread teams' private force and torque sums for every particle
    threads = int(cfg.engine.threads or os.cpu_count() or 1)
    teams = default_teams(threads, n) if cpu else 1
    particles += (teams * n * 6 * R) if teams > 1 else 0
    # the re-sort's scratch: the permutation both ways and one int, real and vector per slot
    if cfg.engine.sort_interval > 0:
        particles += n * (3 * _I32 + R + 3 * R)
    reducer = msd_origins(cfg) * n * (R + _I32)
    # the strip reductions' per-block partial sums (StripReducer.block_size particles a block):
    # per (block, strip, species) volume, momentum, count; per (block, species) centre-of-mass
    # and energy sums; per (block, strip) temperature and stress; MSD sums when asked for
    blocks = max(1, -(-n // REDUCTION_BLOCK_SIZE))
    K, S = n_strips_for(cfg), len(cfg.scene.species)
    per_block = (K * S * 5 + S * 4 + K * 10 + (K * S * 2 if "msd" in cfg.sampling.fields else 0))
    return {"particles": particles, "neighbor_list": slots + rows, "msd_origins": reducer,
            "reduction_blocks": blocks * per_block * R}


def host_bytes(cfg: Config, n_base: Optional[int] = None) -> int:
    """numpy copies that coexist with the fields at the peak: the scene arrays, and a checkpoint
    (every field that get_state(history=True) copies out, positions etc. in float64)."""
    n = cfg.scene.n_particles
    nb = base_particle_count(cfg) if n_base is None else int(n_base)
    R = _real_bytes(cfg)
    C = neighbor_capacity(cfg)
    friction = cfg.contact.friction > 0
    scene = n * (2 * 3 * 8 + _I32) + nb * 3 * 8
    checkpoint = n * (3 * 3 * 8 + 3 * 3 * R + _I32) + n * (C * _I32 + _I32)
    if friction:
        checkpoint += n * C * 3 * R
    checkpoint += msd_origins(cfg) * n * (R + _I32)  # the reducer's origins travel too
    return scene + checkpoint


def estimate_memory(cfg: Config) -> Dict[str, int]:
    """Estimated peak resident memory of a run (bytes), with its parts."""
    dev = device_bytes(cfg)
    host = host_bytes(cfg)
    total = PROCESS_BASE_BYTES + sum(dev.values()) + host
    return {"total": int(total), "fields": int(sum(dev.values())), "host_copies": int(host),
            "process_base": PROCESS_BASE_BYTES, **{k: int(v) for k, v in dev.items()}}


def machine_memory() -> Dict[str, Optional[int]]:
    """Physical and currently available memory of this machine (bytes; None if unknown)."""
    total = avail = None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                key, _, rest = line.partition(":")
                if key == "MemAvailable":
                    avail = int(rest.split()[0]) * 1024
                elif key == "MemTotal" and total is None:
                    total = int(rest.split()[0]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return {"total": total, "available": avail}


def estimate_cost(cfg: Config, threads: Optional[int] = None) -> Dict[str, Any]:
    """Steps and particle-steps per simulated time unit and a CPU-seconds *estimate* from
    PARTICLE_STEPS_PER_CORE_SECOND (wall time ~ cpu_seconds / cores on an idle machine)."""
    dt = run_dt(cfg)
    tm = cfg.time
    n = cfg.scene.n_particles
    per_time = n / dt
    total_time = tm.settle_time + tm.tilt_time + tm.duration
    threads = int(threads or cfg.engine.threads or os.cpu_count() or 1)
    # the CPU engine steps with min(threads, n // ROWS_PER_TEAM) thread teams, or one thread
    cores = default_teams(threads, n) if cfg.engine.arch in ("cpu", "auto") else max(1, threads)
    rate = PARTICLE_STEPS_PER_SECOND_ONE_THREAD if cores == 1 else PARTICLE_STEPS_PER_CORE_SECOND
    cpu_per_time = per_time / rate
    return {
        "steps_per_time_unit": 1.0 / dt,
        "particle_steps_per_time_unit": per_time,
        "cpu_seconds_per_time_unit_estimate": cpu_per_time,
        "simulated_time": total_time,
        "cpu_seconds_estimate": cpu_per_time * total_time,
        "threads": threads,
        "cores": cores,
        "wall_seconds_estimate": cpu_per_time * total_time / cores,
        "throughput_assumed_particle_steps_per_core_second": rate,
        "note": "estimate from a throughput measured on the study scene (benchmarks/results/"
                "throughput*.json); this machine, the precision and the scene size change it"
                + ("" if cores == threads else
                   f"; {cores} of the {threads} threads step ({ROWS_PER_TEAM} particles per "
                   "thread at least)"),
    }


def resolve_pairs(cfg: Config) -> List[Dict[str, Any]]:
    """Every contact pair as the engine will compile it (the contact plug's
    ``pair_rows``): flowing pairs i <= j ("light-heavy") and base contacts ("light-base",
    m_eff = the flowing particle's mass), each with every device coefficient and the head-on
    restitution and contact time."""
    from .contact import pair_rows
    sc = cfg.scene
    return pair_rows(pair_tables(cfg), [s.name for s in sc.species],
                     base_radius=0.5, flat_base=sc.base == "flat")


def resolve(cfg: Config) -> Dict[str, Any]:
    """The dry-run report: one JSON-able dict of what ``cfg`` means."""
    from .contact import law_spec, shortest_time_scale
    ct = cfg.contact
    mem = estimate_memory(cfg)
    t = pair_tables(cfg)
    out = {
        # the runner's step: t_c / steps_per_contact lowered so that it divides the sample
        # interval (config.run_dt); steps_per_contact is then the effective t_c / dt
        "dt": run_dt(cfg),
        "dt_contact_rule": default_dt(cfg),
        # the law's shortest time scale (a rolling spring's included) over the step
        "steps_per_contact": shortest_time_scale(t) / run_dt(cfg),
        "model": ct.model,
        # the sub-models the engine compiles (normal, damping, tangential, rolling)
        "sub_models": law_spec(t).describe(),
        "rolling": t.rolling,
        "pairs": resolve_pairs(cfg),
        "friction": t.mu,
    }
    if ct.model == "linear":
        out["damping"] = ct.damping
        out["tangential_history"] = ct.tangential_history
    if hasattr(ct, "softening"):
        out["softening"] = float(getattr(ct, "softening", 1.0))
    out.update({
        "n_particles": cfg.scene.n_particles,
        "n_base_particles_estimate": base_particle_count(cfg),
        "memory_bytes_estimate": mem["total"],
        "memory_breakdown_bytes": {k: v for k, v in mem.items() if k != "total"},
        "machine_memory_bytes": machine_memory()["total"],
        "fits_machine_memory": fits_memory(cfg),
        "cost": estimate_cost(cfg),
        "output_directory": os.path.abspath(cfg.output.directory),
    })
    return out


def _gib(b: float) -> str:
    return f"{b / 2 ** 30:.3g} GiB"


def fits_memory(cfg: Config) -> Optional[bool]:
    """Whether the estimate fits this machine's physical memory (None: memory unknown)."""
    have = machine_memory()["total"]
    return None if have is None else estimate_memory(cfg)["total"] <= have


def memory_message(cfg: Config) -> str:
    need = estimate_memory(cfg)["total"]
    have = machine_memory()["total"] or 0
    per = (need - PROCESS_BASE_BYTES) / max(cfg.scene.n_particles, 1)
    fit = int((have - PROCESS_BASE_BYTES) / per) if have > PROCESS_BASE_BYTES else 0
    return (f"scene.n_particles: {cfg.scene.n_particles} needs about {_gib(need)} of memory "
            f"(estimate) but this machine has {_gib(have)}; allowed here: n_particles <= "
            f"~{fit}")


def check_memory(cfg: Config) -> None:
    """Refuse (ConfigError naming scene.n_particles) a run whose estimated memory exceeds the
    machine's physical memory (the estimate is checked before anything is allocated)."""
    if fits_memory(cfg) is False:
        msg = memory_message(cfg)
        raise ConfigError("scene.n_particles", msg.split(": ", 1)[1])


def check_output_directory(cfg: Config) -> None:
    """Refuse an output.directory that is (or lies under) an existing non-directory."""
    path = os.path.abspath(cfg.output.directory)
    probe = path
    while True:
        if os.path.exists(probe):
            if not os.path.isdir(probe):
                what = "is" if probe == path else f"lies under {probe!r}, which is"
                raise ConfigError("output.directory",
                                  f"{cfg.output.directory!r} {what} an existing file; allowed: "
                                  "a directory or a path that does not exist yet")
            return
        parent = os.path.dirname(probe)
        if parent == probe:
            return
        probe = parent


def preflight(cfg: Config) -> None:
    """Checks that need the machine, run before anything is created or allocated."""
    check_output_directory(cfg)
    check_memory(cfg)


__all__ = ["ROWS_PER_TEAM", "resolve", "resolve_pairs", "estimate_memory", "estimate_cost",
           "machine_memory",
           "device_bytes", "preflight", "check_memory", "check_output_directory",
           "PARTICLE_STEPS_PER_CORE_SECOND", "PARTICLE_STEPS_PER_SECOND_ONE_THREAD"]
