"""Throughput against scene size: Taichi and LAMMPS side by side at 10 k, 100 k and 1 M particles.

Every size is the study's developed flow (``benchmarks/prepare_state.py``: 10 000 flowing
particles, 20 d x 20 d, rho = 3, 50/50, 25 degrees) repeated in x and z (``throughput.tile_state``):
1 x 1 (10 000), 2 x 5 (100 000: 40 d x 100 d), 10 x 10 (1 000 000: 200 d x 200 d). Each code
is timed from the same tiled state for the same steps, in a fresh process per run: Taichi f64
and f32 on one and two threads, LAMMPS ``gran/hooke/history`` (``lammps_peer.run_lammps_chute``,
skin 0.15) on one and two MPI ranks. The runs are interleaved in rounds (each round: every size,
every code once), so load from elsewhere on a shared machine falls on all of them alike; rows
report the median over the rounds and the ratio to LAMMPS at the same core count.

Steps shrink with N so that one invocation (3 rounds, with the baseline row) fits ~40 minutes
of two idle cores: 2000 at 10 k, 600 at 100 k, 100 at 1 M by default (2e7, 6e7 and 1e8
particle-steps; ``--steps``). The copies of the flow are identical at the start, so every size
rebuilds its list about as often as the 10 k scene (every ~500 steps) and 100 steps at 1 M
may hold none: each row reports its steps per rebuild, and the kernel breakdown shows what a
rebuild costs.

Per row:

* speed: particle-steps/s (median of the rounds, per-round values kept) and the ratio to
  LAMMPS on as many cores;
* error: RMS position and velocity difference from the Taichi f64 two-thread run of the first
  round after the timed steps (periodic in x and z): f32 and LAMMPS against the same chaos as
  one thread against two (order of the sums);
* memory: peak RSS (Taichi: the child process, interpreter and JIT included; LAMMPS: the sum
  of its MPI ranks' peaks, each from ``/usr/bin/time``); per particle, and the marginal cost per
  particle between the two largest sizes (which cancels the fixed part);
* breakdown: Taichi's kernel profiler (a separate run in the first round, f64 on two threads,
  so the timed runs carry no profiling) and LAMMPS's own timing table (Pair, Neigh, Comm, ...);
* the machine's load: other processes' CPU during each run, in cores (``foreign_cores``);
  before each run the parent waits, up to ``--quiet-wait`` seconds, for the machine to fall
  quiet, and runs again (``--retries``) a run that shared its cores with more than
  ``--max-foreign`` cores of other work.

Taichi's compile is excluded: each child first launches every kernel variant the timed steps can
launch (a step, a rebuild, and twice a list made stale on purpose so that a rebuild interrupts
a batch), then restores the tiled state (which rebuilds the list); that costs a few steps at
any N, where ``throughput.py`` steps until two rebuilds happen by themselves.

``--before-round`` / ``--after-round`` run shell commands around each round (e.g. to pause
background work on a shared machine: ``--before-round "pkill -STOP -f 'taichi_chute[.]run'"``
and ``-CONT`` after; the bracket keeps the pattern from matching this benchmark's own command
line, and the shell running it, which hold the pattern's text); ``--engine-root`` adds an older checkout's engine as a
"baseline" f64 two-thread row in the same rounds.

    python benchmarks/scaling.py [--sizes 10k 100k 1M] [--steps 2000 600 100] [--rounds 3]
        [--threads 1 2] [--skip-lammps] [--engine-root PATH] [--out scaling]

Writes ``benchmarks/results/<out>.json``, ``.md`` (the table) and ``.png`` (particle-steps/s
against N for both codes).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, HERE_ROOT)
from benchmarks._common import CACHE, RESULTS, Timer, median, peak_rss_mb, save_json  # noqa

STATE = os.path.join(CACHE, "flow_n10000_box20_theta25.npz")
SIZES = {"10k": (1, 1), "100k": (2, 5), "1M": (10, 10)}
STEPS = {"10k": 2000, "100k": 600, "1M": 100}


def _tiled(state_path, tile):
    from benchmarks.throughput import tile_state
    return tile_state(np.load(state_path), *tile)


# ---------------------------------------------------------------------------- children
def child_taichi(a):
    if a.engine_root:
        sys.path.insert(0, os.path.abspath(a.engine_root))
    from taichi_chute import Simulation, _ti
    from taichi_chute.scene import SceneArrays
    from benchmarks._common import study_config
    rss_import = peak_rss_mb()
    st = _tiled(a.state, a.tile)
    _ti.init("cpu", a.precision, a.threads, kernel_profiler=a.profile)
    rss_init = peak_rss_mb()
    cfg = study_config(n=len(st["positions"]), box=float(st["box"]), theta=float(st["theta"]),
                       precision=a.precision)
    cfg.scene.box_x, cfg.scene.box_z = float(st["box_x"]), float(st["box_z"])
    cfg.engine.threads = a.threads
    cfg.engine.skin = 0.15
    arrays = SceneArrays(st["positions"], st["velocities"], st["species"], st["base_positions"],
                         float(st["positions"][:, 1].max()))
    with Timer() as t_build:
        sim = Simulation(cfg, scene_arrays=arrays)
        eng = sim.engine
        eng.set_state(omegas=st["omegas"])
        eng.set_theta(float(st["theta"]))
    with Timer() as t_compile:
        sim.step(1)
        eng.rebuild()
        for _ in range(2):
            # a reference far from every particle: the next drift finds the list stale, so
            # the rebuild interrupts the batch and the kernels only that path runs compile
            eng.x_ref.from_numpy(eng.x.to_numpy() + 1.0)
            sim.step(3)
        sim.step(2)
        eng.x.to_numpy()
    eng.set_state(positions=st["positions"], velocities=st["velocities"], omegas=st["omegas"])
    rb0, sorts0 = eng.rebuilds, eng.sorts
    if a.profile:
        _ti.kernel_profile(clear=True)
    with Timer() as t:
        sim.step(a.steps)
        eng.x.to_numpy()
    kernels = None
    if a.profile:
        kernels = {k: {"calls": v["calls"], "us_per_step": 1e3 * v["total_ms"] / a.steps}
                   for k, v in sorted(_ti.kernel_profile().items(),
                                      key=lambda kv: -kv[1]["total_ms"])}
    s = sim.state()
    np.savez(a.out, positions=s["positions"], velocities=s["velocities"])
    n = sim.n_particles
    return {"code": "taichi", "precision": a.precision, "threads": a.threads,
            "teams": eng.teams, "n": n, "steps": a.steps, "wall_s": t.elapsed,
            "particle_steps_per_s": n * a.steps / t.elapsed,
            "rebuilds": eng.rebuilds - rb0, "sorts": eng.sorts - sorts0,
            "neighbor_capacity": eng.nl.capacity, "build_s": t_build.elapsed,
            "compile_s": t_compile.elapsed, "peak_rss_mb": peak_rss_mb(),
            "rss_after_import_mb": rss_import, "rss_after_init_mb": rss_init,
            "kernels": kernels, "profiled": bool(a.profile), "engine_root": a.engine_root}


def _time_each_rank(rss_file):
    """Start every LAMMPS rank under ``/usr/bin/time``, which appends the rank's peak RSS (kB)
    to rss_file; False where there is no /usr/bin/time."""
    from benchmarks.lammps_peer import lammps_executable
    exe = lammps_executable()
    if exe is None or not os.path.exists("/usr/bin/time"):
        return False
    wrapper = rss_file + ".sh"
    with open(wrapper, "w") as fh:
        fh.write(f'#!/bin/sh\nexec /usr/bin/time -a -o "{rss_file}" -f %M "{exe["lmp"]}" "$@"\n')
    os.chmod(wrapper, 0o755)
    exe["lmp"] = wrapper  # the cached locator's dict: this process's runs only
    return True


def child_lammps(a):
    from benchmarks.lammps_peer import run_lammps_chute
    from taichi_chute import physics
    st = _tiled(a.state, a.tile)
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, gamma_n=50.0, mu=0.5)
    rss_file = os.path.abspath(a.out + ".rss.txt")
    if os.path.exists(rss_file):
        os.unlink(rss_file)
    timed = _time_each_rank(rss_file)
    r = run_lammps_chute(
        st["base_positions"], st["positions"], st["velocities"], st["omegas"],
        t.mass[st["species"]], float(st["box_x"]), float(st["box_z"]), float(st["theta"]),
        2e5, t.k_t, 50.0, 0.0, 0.5, float(st["dt"]), a.steps, cores=a.threads, skin=0.15,
        warmup_steps=0)
    np.savez(a.out, positions=r["positions"], velocities=r["velocities"])
    ranks_mb = []
    if timed:
        with open(rss_file) as fh:
            ranks_mb = [int(w) / 1024.0 for w in fh.read().split() if w.isdigit()]
    # else: the largest of this process's waited-for descendants (the biggest rank) x ranks
    largest = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    n = len(st["positions"])
    return {"code": "lammps", "precision": "f64", "threads": a.threads, "n": n,
            "steps": a.steps, "wall_s": r["loop_time_s"],
            "particle_steps_per_s": n * a.steps / r["loop_time_s"],
            "rebuilds": r["neighbor_builds"], "dangerous_builds": r["dangerous_builds"],
            "lammps_timing_percent": r["timing_percent"],
            "lammps_version": r["lammps_version"], "peak_rss_ranks_mb": ranks_mb,
            "peak_rss_mb": (sum(ranks_mb) if len(ranks_mb) == a.threads
                            else largest * a.threads),
            "lammps_wall_with_setup_s": r["wall_s"]}


def child_main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", choices=["taichi", "lammps"], required=True)
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--tile", type=int, nargs=2, default=(1, 1))
    ap.add_argument("--state", default=STATE)
    ap.add_argument("--out", required=True)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--engine-root", default=None)
    a = ap.parse_args(argv)
    a.tile = tuple(a.tile)
    res = (child_taichi if a.child == "taichi" else child_lammps)(a)
    print(json.dumps(res, default=float))


# ------------------------------------------------------------------------------ parent
def _busy_cpu_s():
    with open("/proc/stat") as fh:
        f = [int(t) for t in fh.readline().split()[1:]]
    return (sum(f[:8]) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")


def _children_cpu_s():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def wait_quiet(max_wait, threshold=0.3):
    """Wait until other processes use under ``threshold`` cores over a second (at most
    ``max_wait`` s); the seconds waited."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < max_wait:
        b0 = _busy_cpu_s()
        time.sleep(1.0)
        if _busy_cpu_s() - b0 < threshold:
            break
    return time.perf_counter() - t0


def run_child(args, timeout=3600):
    """A child in a fresh process; its JSON, and the cores other processes used meanwhile."""
    b0, c0, t0 = _busy_cpu_s(), _children_cpu_s(), time.perf_counter()
    p = subprocess.run([sys.executable, os.path.abspath(__file__), *args], capture_output=True,
                       text=True, timeout=timeout, cwd=HERE_ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"child {args} failed:\n{p.stderr[-4000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res["foreign_cores"] = max(0.0, (_busy_cpu_s() - b0) - (_children_cpu_s() - c0)) / wall
    return res


def rms_diff(a_path, b_path, box_x, box_z):
    a, b = np.load(a_path), np.load(b_path)
    d = a["positions"] - b["positions"]
    d[:, 0] -= box_x * np.round(d[:, 0] / box_x)
    d[:, 2] -= box_z * np.round(d[:, 2] / box_z)
    dv = a["velocities"] - b["velocities"]
    return float(np.sqrt((d ** 2).sum(1).mean())), float(np.sqrt((dv ** 2).sum(1).mean()))


def specs_for(a):
    """(key, child argv) of one size's runs, in the order of a round."""
    out = []
    for th in sorted(a.threads, reverse=True):
        out.append((f"taichi f64 {th}", ["--child", "taichi", "--precision", "f64",
                                        "--threads", str(th)]))
        if not a.skip_lammps:
            out.append((f"lammps f64 {th}", ["--child", "lammps", "--threads", str(th)]))
        out.append((f"taichi f32 {th}", ["--child", "taichi", "--precision", "f32",
                                        "--threads", str(th)]))
        if a.engine_root and th == max(a.threads):
            out.append((f"baseline f64 {th}", ["--child", "taichi", "--precision", "f64",
                                              "--threads", str(th), "--engine-root",
                                              os.path.abspath(a.engine_root)]))
    return out


def hook(cmd):
    if cmd:
        subprocess.run(cmd, shell=True, check=False)


def main():
    if "--child" in sys.argv:
        return child_main(sys.argv[1:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    ap.add_argument("--steps", type=int, nargs="+", default=None,
                    help="steps per size, in the order of --sizes")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--state", default=STATE)
    ap.add_argument("--skip-lammps", action="store_true")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--engine-root", default=None,
                    help="another checkout whose engine runs as a baseline f64 row")
    ap.add_argument("--quiet-wait", type=float, default=120.0)
    ap.add_argument("--max-foreign", type=float, default=0.3,
                    help="other processes' load (cores) above which a run is run again")
    ap.add_argument("--retries", type=int, default=1)
    ap.add_argument("--before-round", default=None, help="shell command run before each round")
    ap.add_argument("--after-round", default=None, help="shell command run after each round")
    ap.add_argument("--out", default="scaling")
    a = ap.parse_args()
    steps = dict(zip(a.sizes, a.steps)) if a.steps else {s: STEPS[s] for s in a.sizes}
    if len(steps) != len(a.sizes):
        ap.error("--steps needs one count per size")
    if not a.skip_lammps:
        from benchmarks import lammps_peer
        if not lammps_peer.lammps_available():
            print("LAMMPS not installed (pip install 'lammps[mpi]'): Taichi rows only")
            a.skip_lammps = True
    specs = specs_for(a)
    ref_key = f"taichi f64 {max(a.threads)}"
    os.makedirs(CACHE, exist_ok=True)
    end = {(s, k): os.path.join(CACHE, f"scaling_{s}_{k.replace(' ', '_')}.npz")
           for s in a.sizes for k, _ in specs}
    runs = {(s, k): [] for s in a.sizes for k, _ in specs}
    profiles = {}
    t_start = time.perf_counter()
    for rnd in range(a.rounds):
        hook(a.before_round)
        try:
            for s in a.sizes:
                tile = SIZES[s]
                common = ["--steps", str(steps[s]), "--tile", str(tile[0]), str(tile[1]),
                          "--state", a.state]
                for key, argv in specs:
                    # the first round's end states are the ones compared for the error
                    out = end[(s, key)] if rnd == 0 else end[(s, key)] + ".later.npz"
                    loads = []
                    for attempt in range(a.retries + 1):
                        waited = wait_quiet(a.quiet_wait)
                        res = run_child([*argv, *common, "--out", out])
                        loads.append(res["foreign_cores"])
                        # two threads spinning at barriers lose whole time slices to any
                        # other process: a run that shared its cores is run again
                        if res["foreign_cores"] <= a.max_foreign:
                            break
                    res["waited_s"] = waited
                    res["foreign_cores_attempts"] = loads
                    runs[(s, key)].append(res)
                    print(f"round {rnd + 1}/{a.rounds} {s} {key}: "
                          f"{res['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s "
                          f"({res['wall_s']:.1f} s, {res['rebuilds']} rebuilds, other load "
                          f"{res['foreign_cores']:.2f} cores)", flush=True)
                if rnd == 0 and not a.no_profile:
                    key = f"taichi f64 {max(a.threads)}"
                    argv = dict(specs)[key]
                    wait_quiet(a.quiet_wait)
                    profiles[(s, key)] = run_child(
                        [*argv, *common, "--profile", "--out", end[(s, key)] + ".prof.npz"])
        finally:
            hook(a.after_round)
        # after every round, so that a stopped invocation leaves the rounds it finished
        write(a, specs, steps, runs, profiles, end, ref_key, rnd + 1, t_start)


def write(a, specs, steps, runs, profiles, end, ref_key, rounds, t_start):
    rows = summarise(a, specs, steps, runs, profiles, end, ref_key)
    table = markdown(rounds, rows, steps)
    print("\n" + table)
    payload = {"scene": "study flow (10 000 flowing, 20 d x 20 d, rho 3 50/50, 25 deg, developed)"
                        " tiled in x and z", "sizes": {s: list(SIZES[s]) for s in a.sizes},
               "steps": steps, "rounds": rounds, "threads": a.threads,
               "machine": machine(), "elapsed_s": time.perf_counter() - t_start,
               "memory_per_particle": memory_summary(rows), "rows": rows}
    path = save_json(a.out + ".json", payload)
    with open(os.path.join(RESULTS, a.out + ".md"), "w") as fh:
        fh.write(table + "\n")
    plot(rows, os.path.join(RESULTS, a.out + ".png"))
    print(f"\nwrote {path} (.md, .png)", flush=True)


def summarise(a, specs, steps, runs, profiles, end, ref_key):
    rows = []
    for s in a.sizes:
        st = np.load(a.state)
        box_x, box_z = float(st["box"]) * SIZES[s][0], float(st["box"]) * SIZES[s][1]
        for key, _ in specs:
            rs = runs[(s, key)]
            walls = [r["wall_s"] for r in rs]
            row = {k: v for k, v in rs[0].items() if k not in ("wall_s", "particle_steps_per_s",
                                                                "foreign_cores", "waited_s")}
            n = row["n"]
            row.update(size=s, key=key, tile=list(SIZES[s]), wall_s=walls,
                       median_wall_s=median(walls),
                       particle_steps_per_s=n * steps[s] / median(walls),
                       particle_steps_per_s_rounds=[n * steps[s] / w for w in walls],
                       rebuilds_rounds=[r["rebuilds"] for r in rs],
                       foreign_cores=[r["foreign_cores"] for r in rs],
                       waited_s=[r["waited_s"] for r in rs],
                       peak_rss_mb=max(r["peak_rss_mb"] for r in rs),
                       bytes_per_particle=max(r["peak_rss_mb"] for r in rs) * 2 ** 20 / n)
            row["steps_per_rebuild"] = steps[s] / max(median(row["rebuilds_rounds"]), 1)
            dx, dv = rms_diff(end[(s, key)], end[(s, ref_key)], box_x, box_z)
            row["rms_position_diff_vs_taichi_f64"] = dx
            row["rms_velocity_diff_vs_taichi_f64"] = dv
            if (s, key) in profiles:
                row["kernels"] = profiles[(s, key)]["kernels"]
                row["profiled_wall_s"] = profiles[(s, key)]["wall_s"]
            rows.append(row)
        lam = {r["threads"]: r for r in rows if r["size"] == s and r["code"] == "lammps"}
        for r in rows:
            if r["size"] == s and r["threads"] in lam:
                b = lam[r["threads"]]
                r["ratio_vs_lammps"] = r["particle_steps_per_s"] / b["particle_steps_per_s"]
                # per round: the rounds are interleaved, so the machine's phases cancel
                r["ratio_vs_lammps_rounds"] = [x / y for x, y in zip(
                    r["particle_steps_per_s_rounds"], b["particle_steps_per_s_rounds"])]
    return rows


def memory_summary(rows):
    """Peak RSS per particle at each size, and the marginal bytes per particle between the two
    largest sizes (the fixed part, interpreter and JIT, cancels)."""
    out = {}
    for key in sorted({(r["code"], r["precision"], r["threads"]) for r in rows
                       if "engine_root" not in r or not r["engine_root"]}):
        rs = sorted((r for r in rows if (r["code"], r["precision"], r["threads"]) == key
                     and not r.get("engine_root")), key=lambda r: r["n"])
        d = {"peak_rss_mb": {r["size"]: r["peak_rss_mb"] for r in rs},
             "bytes_per_particle": {r["size"]: r["bytes_per_particle"] for r in rs}}
        if len(rs) >= 2:
            a, b = rs[-2], rs[-1]
            d["marginal_bytes_per_particle"] = ((b["peak_rss_mb"] - a["peak_rss_mb"]) * 2 ** 20
                                                / (b["n"] - a["n"]))
        out[" ".join(map(str, key))] = d
    return out


def machine():
    info = {"cpus": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as fh:
            info["cpu"] = next(ln.split(":", 1)[1].strip() for ln in fh
                               if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return info


def markdown(rounds, rows, steps):
    lines = [f"Study flow tiled in x and z; steps per size {steps}; medians of {rounds} "
             "interleaved rounds (per-round ratio range in brackets); Taichi threads / LAMMPS "
             "MPI ranks; RMS differences from the Taichi f64 run on the most threads after the "
             "timed steps, in d and d/t.", "",
             "| N | code | precision | cores | M particle-steps/s | ratio vs LAMMPS | "
             "steps/rebuild | peak RSS MB | bytes/particle | RMS dx | RMS dv | other load, "
             "cores |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = r.get("ratio_vs_lammps")
        rr = r.get("ratio_vs_lammps_rounds") or []
        rtxt = "n/a" if ratio is None else (
            f"{ratio:.2f}" + (f" ({min(rr):.2f}-{max(rr):.2f})" if len(rr) > 1 else ""))
        code = "taichi (baseline engine)" if r.get("engine_root") else r["code"]
        lines.append(
            f"| {r['n']} | {code} | {r['precision']} | {r['threads']} | "
            f"{r['particle_steps_per_s'] / 1e6:.2f} | {rtxt} | {r['steps_per_rebuild']:.0f} | "
            f"{r['peak_rss_mb']:.0f} | {r['bytes_per_particle']:.0f} | "
            f"{r['rms_position_diff_vs_taichi_f64']:.1e} | "
            f"{r['rms_velocity_diff_vs_taichi_f64']:.1e} | {max(r['foreign_cores']):.2f} |")
    lines.append("")
    for r in rows:
        if r.get("kernels"):
            top = ", ".join(f"{k} {v['us_per_step']:.0f}" for k, v in
                            list(r["kernels"].items())[:5])
            lines.append(f"- kernels, {r['size']} {r['key']} (us per step): {top}")
        if r.get("lammps_timing_percent"):
            tp = ", ".join(f"{k} {v:.0f} %" for k, v in r["lammps_timing_percent"].items())
            lines.append(f"- LAMMPS timing, {r['size']} {r['key']}: {tp}")
    return "\n".join(lines)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    styles = {"taichi": "-o", "lammps": "--s"}
    for key in sorted({(r["code"], r["precision"], r["threads"], bool(r.get("engine_root")))
                       for r in rows}):
        rs = sorted((r for r in rows if (r["code"], r["precision"], r["threads"],
                                         bool(r.get("engine_root"))) == key),
                    key=lambda r: r["n"])
        code, prec, th, base = key
        label = (f"{'Taichi (baseline engine)' if base else code.capitalize()} {prec}, "
                 f"{th} {'rank' if code == 'lammps' else 'thread'}{'s' if th > 1 else ''}")
        ax.plot([r["n"] for r in rs], [r["particle_steps_per_s"] / 1e6 for r in rs],
                ":^" if base else styles[code], label=label,
                alpha=0.6 if th == 1 else 1.0)
    ax.set_xscale("log")
    ax.set_xlabel("flowing particles N")
    ax.set_ylabel("M particle-steps/s (median of rounds)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Chute flow: throughput against size (2 CPU cores)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
