"""LAMMPS as the throughput and physics peer for the chute benchmark.

The same scene the Taichi engine runs (flowing spheres of diameter 1 over a frozen bumpy
base, periodic in x and z, gravity (sin theta, -cos theta, 0)) is written to a LAMMPS data
file and run with ``pair_style gran/hooke/history`` in a separate ``mpirun`` process, so
that MPI never enters the Taichi process and LAMMPS gets the cores to itself.

Parameter mapping (checked against src/GRANULAR/pair_gran_hooke_history.cpp and
tests/test_lammps_peer.py):

* LAMMPS computes ``damp = meff*gamman*vnnr/r^2`` and ``F_n = (kn*(R_i+R_j-r)/r - damp) * del``,
  so its normal dashpot is ``-m_eff gamma_n v_n`` with gamma_n in 1/time: the same number as
  our gamma_n, no rescaling. The tangential dashpot is ``-m_eff gamma_t v_t`` likewise.
* ``m_eff = m_i m_j/(m_i + m_j)``; when one partner is in the group of ``fix freeze`` LAMMPS
  uses the other partner's mass (infinite-mass wall), as our base contacts do
  (docs/physics.md).
* The Coulomb limit is ``mu*|F_n|`` with F_n including the dashpot, and the shear spring is
  incremented, then projected onto the tangent plane, then truncated - the order our engine
  must match if trajectories are to be compared step by step.
* Mass enters through the per-atom density column: LAMMPS sets rmass = (pi/6) d^3 rho, so
  rho = m/(pi/6) for d = 1. ``fix nve/sphere`` uses I = (2/5) m r^2 (solid sphere).
"""
from __future__ import annotations

import functools
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SPHERE_VOLUME_D1 = math.pi / 6.0

__all__ = ["lammps_available", "lammps_executable", "run_lammps_chute", "parse_log"]


def _mpich_libdir() -> str | None:
    # The PyPI lmp binary links libmpi.so.12 without an rpath; the mpich wheel ships it.
    try:
        from importlib import metadata

        for f in metadata.files("mpich") or []:
            if "libmpi.so" in str(f):
                return str(Path(f.locate()).parent)
    except Exception:
        pass
    cand = Path(sys.prefix) / "lib" / "libmpi.so.12"
    return str(cand.parent) if cand.exists() else None


@functools.lru_cache(maxsize=1)
def lammps_executable() -> dict | None:
    """Locate the real ``lmp`` binary, ``mpirun`` and the environment they need.

    The ``lmp`` on PATH from the wheel is a Python launcher that starts the binary as a
    child; calling the binary directly keeps one interpreter start per rank out of the run.
    """
    lmp = None
    try:
        import lammps  # noqa: F401

        cand = Path(lammps.__file__).parent / "lmp"
        if cand.exists():
            lmp = str(cand)
    except Exception:
        pass
    if lmp is None:
        lmp = shutil.which("lmp") or shutil.which("lmp_mpi") or shutil.which("lmp_serial")
    if lmp is None:
        return None
    mpirun = None
    for name in ("mpirun", "mpiexec"):
        cand = Path(sys.executable).parent / name
        if cand.exists():
            mpirun = str(cand)
            break
        mpirun = mpirun or shutil.which(name)
    env = dict(os.environ)
    libdir = _mpich_libdir()
    if libdir:
        env["LD_LIBRARY_PATH"] = ":".join(p for p in (env.get("LD_LIBRARY_PATH"), libdir) if p)
    # LAMMPS's OPENMP styles are not used; one thread per rank keeps the core count honest.
    env["OMP_NUM_THREADS"] = "1"
    return {"lmp": lmp, "mpirun": mpirun, "env": env}


@functools.lru_cache(maxsize=1)
def lammps_available() -> bool:
    """True when an ``lmp`` with GRANULAR (gran/hooke/history) and an ``mpirun`` are usable."""
    exe = lammps_executable()
    if exe is None or exe["mpirun"] is None:
        return False
    try:
        out = subprocess.run([exe["lmp"], "-h"], env=exe["env"], capture_output=True,
                             text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and "gran/hooke/history" in out.stdout


def _busy_cpu_s() -> float | None:
    # Whole-machine busy CPU seconds, to tell how much of the machine others used meanwhile.
    try:
        f = [int(t) for t in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    idle = f[3] + (f[4] if len(f) > 4 else 0)
    return (sum(f[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


# ----------------------------------------------------------------------------------------
# log parsing

_RE_VERSION = re.compile(r"^LAMMPS \((.+?)\)", re.M)
_RE_LOOP = re.compile(r"^Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms",
                      re.M)
_RE_PERF = re.compile(r"^Performance:.*?([\d.eE+-]+) timesteps/s(?:, ([\d.eE+-]+) Matom-step/s)?",
                      re.M)
_RE_NBUILD = re.compile(r"^Neighbor list builds = (\d+)", re.M)
_RE_DANGER = re.compile(r"^Dangerous builds = (\d+)", re.M)
_SECTIONS = ("Pair", "Neigh", "Comm", "Output", "Modify", "Other")


def parse_log(text: str) -> dict:
    """Numbers of the *last* ``run`` in a LAMMPS log (the timed one, after the warm-up)."""
    out: dict = {}
    m = _RE_VERSION.search(text)
    out["lammps_version"] = m.group(1) if m else None
    loops = list(_RE_LOOP.finditer(text))
    if not loops:
        raise RuntimeError("no 'Loop time' line in LAMMPS log")
    last = loops[-1]
    out["loop_time_s"] = float(last.group(1))
    out["procs"] = int(last.group(2))
    out["steps"] = int(last.group(3))
    out["atoms"] = int(last.group(4))
    tail = text[last.start():]
    m = _RE_PERF.search(tail)
    out["steps_per_s_printed"] = float(m.group(1)) if m else None
    out["matom_steps_per_s_all_printed"] = float(m.group(2)) if m and m.group(2) else None
    m = _RE_NBUILD.search(tail)
    out["neighbor_builds"] = int(m.group(1)) if m else None
    m = _RE_DANGER.search(tail)
    out["dangerous_builds"] = int(m.group(1)) if m else None
    # Per-section share of the loop (last column, %total) shows what limits LAMMPS.
    breakdown = {}
    for ln in tail.splitlines():
        cols = [c.strip() for c in ln.split("|")]
        if len(cols) == 6 and cols[0] in _SECTIONS and cols[0] not in breakdown:
            breakdown[cols[0]] = float(cols[5])
        if len(breakdown) == len(_SECTIONS):
            break
    out["timing_percent"] = breakdown
    return out


# ----------------------------------------------------------------------------------------
# input writing


def _write_data(path: Path, flow_x, flow_v, flow_w, flow_m, base_x, box_x, box_z, ylo, yhi,
                flow_types=None):
    """``flow_types`` (1-based, one per flowing atom; default all 1) lets a caller give each
    species its own type for per-species groups; the base is the next type after them."""
    n_f, n_b = len(flow_x), len(base_x)
    types = np.ones(n_f, int) if flow_types is None else np.asarray(flow_types, int)
    base_type = int(types.max()) + 1 if n_f else 1
    # The base's mass never enters: LAMMPS uses the flowing partner's mass against a frozen
    # particle, and frozen particles are not integrated. Density 1 just keeps rmass > 0.
    lines = [
        "taichi-chute scene for LAMMPS (diameter 1 spheres; flowing types first, frozen base last)",
        "",
        f"{n_f + n_b} atoms",
        f"{base_type} atom types",
        "",
        f"0 {box_x!r} xlo xhi",
        f"{ylo!r} {yhi!r} ylo yhi",
        f"0 {box_z!r} zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    fmt = "%d %d 1 %.17g %.17g %.17g %.17g"
    rho = flow_m / SPHERE_VOLUME_D1
    for i in range(n_f):
        lines.append(fmt % (i + 1, types[i], rho[i], *flow_x[i]))
    for k in range(n_b):
        lines.append(fmt % (n_f + k + 1, base_type, 1.0 / SPHERE_VOLUME_D1, *base_x[k]))
    lines += ["", "Velocities", ""]
    vfmt = "%d %.17g %.17g %.17g %.17g %.17g %.17g"
    for i in range(n_f):
        lines.append(vfmt % (i + 1, *flow_v[i], *flow_w[i]))
    for k in range(n_b):
        lines.append("%d 0 0 0 0 0 0" % (n_f + k + 1))
    path.write_text("\n".join(lines) + "\n")


def _input_script(*, data_file, dump_file, theta_deg, k_n, k_t, gamma_n, gamma_t, mu, dt,
                  n_steps, warmup_steps, skin, gravity, exclude_base_pairs, newton, has_base,
                  pair_lines=None, n_flow_types=1):
    th = math.radians(theta_deg)
    dampflag = 1 if gamma_t > 0 else 0
    pair = list(pair_lines) if pair_lines else [
        f"pair_style gran/hooke/history {k_n!r} {k_t!r} {gamma_n!r} {gamma_t!r} {mu!r} "
        f"{dampflag}", "pair_coeff * *"]
    s = [
        "units lj",
        "atom_style sphere",
        # y is shrink-wrapped at both ends: a particle thrown high (or one leaking through a
        # loose base) widens the box instead of being lost.
        "boundary p m p",
        # A single rank in y: the tall, mostly empty y axis would otherwise leave one rank
        # with all the particles.
        "processors * 1 *",
        f"newton {newton}",
        # Ghosts need velocities for the dashpot and the shear history update.
        "comm_modify vel yes",
        f"read_data {data_file}",
        *pair,
        f"neighbor {skin!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {dt!r}",
        "group flow type 1" if n_flow_types == 1 else f"group flow type 1:{n_flow_types}",
        f"group base type {n_flow_types + 1}",
    ]
    if exclude_base_pairs and has_base:
        # Frozen-frozen forces are discarded by fix freeze anyway; LAMMPS's bench/in.chute
        # drops these pairs from the list too, and the Taichi engine never builds them.
        s.append("neigh_modify exclude group base base")
    # fix freeze must exist before the pair style's init so that it finds the group bit
    # that selects the m_eff = m_flowing rule; defining it even for an empty base is harmless.
    s.append("fix frz base freeze")
    s.append("fix integ flow nve/sphere")
    if gravity:
        # 'vector' gives the direction of the force; magnitude 1 is g in lj units.
        s.append(f"fix grav flow gravity 1.0 vector {math.sin(th)!r} {-math.cos(th)!r} 0")
    s += [
        "thermo_style custom step atoms ke",
        "thermo_modify norm no lost error",
        "thermo 0",
    ]
    if warmup_steps > 0:
        s.append(f"run {warmup_steps}")
    s.append(f"run {n_steps}")
    s.append(f"write_dump flow custom {dump_file} id x y z ix iy iz vx vy vz omegax omegay omegaz "
             "modify sort id format float %.17g")
    return "\n".join(s) + "\n"


def _read_dump(path: Path, n_expected: int) -> np.ndarray:
    lines = path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    arr = np.loadtxt(lines[k + 1:], ndmin=2)
    if arr.shape[0] != n_expected:
        raise RuntimeError(f"dump has {arr.shape[0]} flowing atoms, expected {n_expected}")
    return arr


# ----------------------------------------------------------------------------------------
# public entry point


def run_lammps_chute(base_positions, positions, velocities, omegas, masses_per_particle,
                     box_x, box_z, theta_deg, k_n, k_t, gamma_n, gamma_t, mu, dt, n_steps,
                     cores=2, skin=0.2, workdir=None, y_top=None, *, gravity=True,
                     warmup_steps=200, exclude_base_pairs=True, newton="off", bind=True,
                     timeout_s=None, pair_lines=None, flow_types=None) -> dict:
    """Run the scene in LAMMPS for ``warmup_steps`` untimed + ``n_steps`` timed steps.

    Arrays: positions/velocities/omegas (N, 3), masses_per_particle (N,), base_positions
    (Nb, 3), all diameter 1. x is taken in [0, box_x) and z in [0, box_z) (other values are
    wrapped). ``y_top`` is the initial top of the shrink-wrapped y range (the box grows
    past it if needed). ``gravity=False`` switches gravity off (collision tests).

    The returned state is the one after warmup_steps + n_steps steps (key 'steps_total'):
    'positions' are wrapped into the box as LAMMPS holds them, 'image' the periodic image
    counts, 'positions_unwrapped' = positions + image * box. Throughput keys refer to the
    timed run only (LAMMPS's loop time excludes setup):
    'steps_per_s' = n_steps / loop_time, 'matom_steps_per_s' = steps_per_s * N_flowing / 1e6
    (LAMMPS's own figure counts the base too: 'matom_steps_per_s_all_printed').
    ``pair_lines`` replaces the gran/hooke/history pair style and its coefficients (e.g.
    ``pair_style granular`` with a Hertz-Mindlin ``pair_coeff``); k_n ... mu are then unused.
    ``flow_types`` (1-based, one per flowing atom; default all 1) gives each species its own
    atom type, for ``pair_coeff`` lines per type pair; the base is the next type.
    """
    exe = lammps_executable()
    if exe is None or exe["mpirun"] is None:
        raise RuntimeError("LAMMPS (lmp + mpirun) not found; pip install 'lammps[mpi]'")
    x = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
    n = len(x)
    v = np.ascontiguousarray(velocities, dtype=np.float64).reshape(n, 3)
    w = (np.zeros((n, 3)) if omegas is None
         else np.ascontiguousarray(omegas, dtype=np.float64).reshape(n, 3))
    m = np.broadcast_to(np.asarray(masses_per_particle, dtype=np.float64), (n,)).copy()
    b = (np.zeros((0, 3)) if base_positions is None
         else np.ascontiguousarray(base_positions, dtype=np.float64).reshape(-1, 3))
    if n == 0:
        raise ValueError("no flowing particles")
    if np.any(m <= 0):
        raise ValueError("masses must be positive")
    n_steps, warmup_steps, cores = int(n_steps), int(warmup_steps), int(cores)
    box_x, box_z = float(box_x), float(box_z)
    x = x.copy()
    x[:, 0] %= box_x
    x[:, 2] %= box_z
    b = b.copy()
    if len(b):
        b[:, 0] %= box_x
        b[:, 2] %= box_z
    ally = np.concatenate([x[:, 1], b[:, 1]])
    # read_data drops atoms outside a non-periodic extent; pad by a radius and more.
    ylo = float(ally.min()) - 1.0
    yhi = float(max(ally.max() + 1.0, y_top if y_top is not None else -np.inf))

    if workdir is None:
        workdir = tempfile.mkdtemp(prefix="lammps_peer_")
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    data_f, in_f, log_f, dump_f = (wd / "scene.data", wd / "in.chute", wd / "log.lammps",
                                   wd / "final.dump")
    for f in (log_f, dump_f):
        if f.exists():
            f.unlink()
    _write_data(data_f, x, v, w, m, b, box_x, box_z, ylo, yhi, flow_types=flow_types)
    in_f.write_text(_input_script(
        data_file=data_f.name, dump_file=dump_f.name, theta_deg=float(theta_deg),
        k_n=float(k_n), k_t=float(k_t), gamma_n=float(gamma_n), gamma_t=float(gamma_t),
        mu=float(mu), dt=float(dt), n_steps=n_steps, warmup_steps=warmup_steps,
        skin=float(skin), gravity=gravity, exclude_base_pairs=exclude_base_pairs,
        newton=newton, has_base=len(b) > 0, pair_lines=pair_lines,
        n_flow_types=1 if flow_types is None else int(np.max(flow_types))))

    cmd = [exe["mpirun"], "-np", str(cores)]
    if bind:
        # Pinning stops ranks migrating between cores mid-run, the main source of jitter.
        cmd += ["-bind-to", "core"]
    cmd += [exe["lmp"], "-in", in_f.name, "-log", log_f.name, "-screen", "none", "-nocite"]
    busy0, kids0, t0 = _busy_cpu_s(), _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=wd, env=exe["env"], capture_output=True, text=True,
                          timeout=timeout_s)
    wall = time.perf_counter() - t0
    busy1, kids1 = _busy_cpu_s(), _children_cpu_s()
    # Cores' worth of CPU used by other processes during the run (setup included); well
    # above ~0.1 means the timing was contended and should be repeated.
    foreign = (None if busy0 is None or busy1 is None
               else max(0.0, (busy1 - busy0) - (kids1 - kids0)) / wall)
    log_text = log_f.read_text() if log_f.exists() else ""
    if proc.returncode != 0 or not dump_f.exists():
        tail = "\n".join(log_text.splitlines()[-25:])
        raise RuntimeError(f"LAMMPS failed (rc={proc.returncode}) in {wd}\n--- log tail ---\n"
                           f"{tail}\n--- stderr ---\n{proc.stderr[-3000:]}")
    info = parse_log(log_text)
    if info["steps"] != n_steps:
        raise RuntimeError(f"timed run has {info['steps']} steps, expected {n_steps}")
    arr = _read_dump(dump_f, n)
    pos, img = arr[:, 1:4], arr[:, 4:7].astype(np.int64)
    # Shrink-wrapped y never wraps, so only x and z images can be non-zero.
    box = np.array([box_x, 0.0, box_z])
    loop = info["loop_time_s"]
    sps = n_steps / loop if loop > 0 else float("inf")
    nb = info["neighbor_builds"]
    return {
        "steps_per_s": sps,
        "matom_steps_per_s": sps * n / 1e6,
        "loop_time_s": loop,
        "neighbor_builds": nb,
        "dangerous_builds": info["dangerous_builds"],
        "neighbor_interval": (n_steps / nb) if nb else float("inf"),
        "cores": cores,
        "lammps_version": info["lammps_version"],
        "log": str(log_f),
        "input": str(in_f),
        "workdir": str(wd),
        "positions": pos,
        "positions_unwrapped": pos + img * box,
        "image": img,
        "velocities": arr[:, 7:10],
        "omegas": arr[:, 10:13],
        "n_flowing": n,
        "n_base": len(b),
        "n_steps": n_steps,
        "steps_total": warmup_steps + n_steps,
        "steps_per_s_printed": info["steps_per_s_printed"],
        "matom_steps_per_s_all_printed": info["matom_steps_per_s_all_printed"],
        "timing_percent": info["timing_percent"],
        "wall_s": wall,
        "foreign_cpu_cores": foreign,
        "command": cmd,
    }
