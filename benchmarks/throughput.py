"""Throughput of the study's scene, f64 and f32, side by side with LAMMPS when installed.

The scene: 10 000 flowing particles, 20d x 20d, rho = 3, 50/50, 25 degrees, taken after
settling, tilting and 5 time units of flow (``benchmarks/prepare_state.py`` makes it once and
caches it). Every code is timed from that same flowing state, on the same cores, for the same
number of steps, in a fresh process each (Taichi's init is per process); compile time is
excluded from the throughput and reported separately. The codes are run in rounds, one run of
each per round, so that load from other processes on a shared machine falls on all of them
alike; each row reports the median over the rounds and its ratio to LAMMPS. Error is measured
in the same run: the RMS position and velocity difference from the f64 run after the timed
steps (f32, LAMMPS).

Each Taichi row also carries ``"kernels"``: the time per kernel from Taichi's kernel profiler
(a separate run with the profiler on, so the timed rows carry no profiling overhead).

``--scaling`` adds Taichi on one thread and LAMMPS on one rank to the same rounds, and prints
each code's per-round speed-up from its extra cores (where a shortfall against LAMMPS comes from:
the one-thread speed or the scaling).

``--scramble`` adds the same state with its particles numbered at random, which is what a long
flow does to their memory order (a study run after 4400 time units: index against height,
correlation 0.03): Taichi with its re-sorting (``engine.sort_interval``, the default) and without
it, and LAMMPS (which sorts its atoms itself, every 1000 steps by default).

Each Taichi child compiles before it times: a step, a rebuild, then steps until two rebuilds
have happened in the middle of a batch (some kernel variants only run there). LAMMPS runs cold
(its loop time excludes its set-up; a 2000-step warm-up measured no faster).

``--arch cuda`` (or vulkan) times the Taichi rows on that backend instead, and ``--tile NX NZ``
repeats the state NX x NZ times in x and z (10x: 2 5, 100x: 10 10) for the large-scene rows.

    python benchmarks/throughput.py [--steps 2000] [--repeats 3] [--threads 2] [--skip-lammps]
        [--arch cpu] [--tile 1 1] [--baseline-root PATH] [--scaling] [--scramble]
        [--out throughput.json]

Prints a Markdown table and writes ``benchmarks/results/throughput.json``; rows already there
for another arch or tiling are kept (the file collects CPU and GPU rows).
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import (CACHE, HERE, RESULTS, Timer, median, peak_rss_mb,  # noqa
                                run_child, save_json, study_config)

STATE = os.path.join(CACHE, "flow_n10000_box20_theta25.npz")


def tile_state(st, nx, nz):
    """The flowing state repeated nx x nz times in x and z (a larger periodic scene)."""
    box = float(st["box"])
    out = {k: st[k] for k in st.files}
    shifts = np.array([[ix * box, 0.0, iz * box] for ix in range(nx) for iz in range(nz)])
    for k in ("positions", "base_positions"):
        out[k] = (st[k][None] + shifts[:, None]).reshape(-1, 3)
    for k in ("velocities", "omegas"):
        out[k] = np.tile(st[k], (nx * nz, 1))
    out["species"] = np.tile(st["species"], nx * nz)
    out["box_x"], out["box_z"] = nx * box, nz * box
    return out


def measure_taichi(state_path, precision, steps, repeats, threads, out_path, skin=0.15,
                   friction=0.5, track_energy=False, reductions=None, k_n=2e5,
                   steps_per_contact=50.0, arch="cpu", tile=(1, 1), profile=False,
                   sort_interval=None, contact=None):
    """Child process: load the flowing state, time ``repeats`` x ``steps`` steps.
    ``contact``: [contact] keys set over the study's (another law, e.g. Hertz-Mindlin)."""
    from taichi_chute import Simulation, _ti
    from taichi_chute.scene import SceneArrays
    st = tile_state(np.load(state_path), *tile)
    _ti.init(arch, precision, threads if arch == "cpu" else None, kernel_profiler=profile)
    cfg = study_config(n=len(st["positions"]), box=float(st["box"]), theta=float(st["theta"]),
                       precision=precision)
    cfg.scene.box_x, cfg.scene.box_z = float(st["box_x"]), float(st["box_z"])
    cfg.engine.arch = arch
    cfg.engine.threads = threads if arch == "cpu" else None
    cfg.engine.skin = skin
    cfg.contact.friction = friction
    cfg.contact.k_n = k_n
    cfg.time.steps_per_contact = steps_per_contact
    if sort_interval is not None:
        cfg.engine.sort_interval = sort_interval
    for key, value in (contact or {}).items():
        setattr(cfg.contact, key, value)
    arrays = SceneArrays(st["positions"], st["velocities"], st["species"], st["base_positions"],
                         float(st["positions"][:, 1].max()))
    with Timer() as t_build:
        sim = Simulation(cfg, scene_arrays=arrays, track_energy=track_energy)
        sim.engine.set_state(omegas=st["omegas"])
        sim.engine.set_theta(float(st["theta"]))
    rss0 = peak_rss_mb()
    # compile: the first steps run every kernel once, including the variants that only a
    # rebuild in the middle of a batch launches (the step it interrupted is finished by its own
    # kernel); before these were compiled here, the first in-run rebuild loaded them inside the
    # timed steps (~13 % of a two-thread row)
    with Timer() as t_compile:
        sim.step(1)
        sim.engine.rebuild()
        rb = sim.engine.rebuilds
        for _ in range(100):
            sim.step(50)
            if sim.engine.rebuilds >= rb + 2:
                break
    sim.engine.set_state(positions=st["positions"], velocities=st["velocities"],
                         omegas=st["omegas"])
    times, rebuilds = [], []
    first = None
    kernels = None
    for r in range(repeats):
        if r:
            sim.engine.set_state(positions=st["positions"], velocities=st["velocities"],
                                 omegas=st["omegas"])
        rb0 = sim.engine.rebuilds
        if profile:
            _ti.kernel_profile(clear=True)
        with Timer() as t:
            sim.step(steps)
            sim.engine.x.to_numpy()  # waits for the device (asynchronous backends)
        times.append(t.elapsed)
        rebuilds.append(sim.engine.rebuilds - rb0)
        if profile and kernels is None:
            kernels = {k: {"calls": v["calls"], "total_ms": v["total_ms"],
                           "ms_per_step": v["total_ms"] / steps}
                       for k, v in sorted(_ti.kernel_profile().items(),
                                          key=lambda kv: -kv[1]["total_ms"])}
        if first is None:
            s = sim.state()
            first = s
    np.savez(out_path, positions=first["positions"], velocities=first["velocities"])
    n = sim.n_particles
    sample_ms = None
    if reductions is not None:
        from taichi_chute.reduce import StripReducer
        red = StripReducer(sim.engine, 30, 1.0, reductions, [5, 10])
        sim.step(1)  # the stress reads the forces of the step that made the state
        red.sample()  # compile
        ts = []
        for _ in range(5):
            with Timer() as t:
                for _ in range(20):
                    red.sample()
            ts.append(t.elapsed / 20 * 1e3)
        sample_ms = median(ts)
    return {"code": "taichi", "arch": arch, "actual_arch": sim.settings["actual_arch"],
            "precision": precision, "threads": threads if arch == "cpu" else None,
            "steps": steps, "tile": list(tile),
            "friction": friction, "track_energy": track_energy, "sample_ms": sample_ms,
            "reductions": reductions, "profiled": profile, "kernels": kernels,
            "wall_s": times, "median_wall_s": median(times),
            "particle_steps_per_s": n * steps / median(times),
            "steps_per_rebuild": steps / max(median(rebuilds), 1), "compile_s": t_compile.elapsed,
            "build_s": t_build.elapsed, "peak_rss_mb": peak_rss_mb(), "rss_before_compile_mb": rss0,
            "dt": sim.dt, "n": n, "skin": skin, "k_n": k_n,
            "sort_interval": sim.engine.sort_interval, "sorts": sim.engine.sorts,
            "contact": contact}


def measure_lammps(state_path, steps, repeats, cores, out_path, k_n=2e5, dt=None):
    from benchmarks.lammps_peer import run_lammps_chute
    from taichi_chute import physics
    st = np.load(state_path)
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], k_n, gamma_n=50.0, mu=0.5)
    masses = t.mass[st["species"]]
    runs = []
    for _ in range(repeats):
        runs.append(run_lammps_chute(
            st["base_positions"], st["positions"], st["velocities"], st["omegas"], masses,
            float(st["box"]), float(st["box"]), float(st["theta"]), k_n, t.k_t, 50.0, 0.0, 0.5,
            float(st["dt"]) if dt is None else dt, steps, cores=cores, skin=0.15,
            warmup_steps=0))
    walls = [r["loop_time_s"] for r in runs]
    r0 = runs[0]
    np.savez(out_path, positions=r0["positions"], velocities=r0["velocities"])
    n = len(st["positions"])
    return {"code": "lammps", "arch": "cpu", "precision": "f64", "threads": cores,
            "steps": steps, "tile": [1, 1],
            "wall_s": walls, "median_wall_s": median(walls),
            "particle_steps_per_s": n * steps / median(walls),
            "steps_per_rebuild": steps / max(r0.get("neighbor_builds", 0), 1),
            "lammps_version": r0.get("lammps_version"), "n": n, "skin": 0.15, "k_n": k_n,
            "foreign_cpu_cores": [r.get("foreign_cpu_cores") for r in runs]}


def scramble_state(state_path, seed=1):
    """The flowing state with its particles numbered at random; ``numbering[k]`` is the
    original index of particle k."""
    out = state_path.replace(".npz", f"_scrambled{seed}.npz")
    if not os.path.exists(out):
        st = np.load(state_path)
        d = {k: st[k] for k in st.files}
        perm = np.random.default_rng(seed).permutation(len(d["positions"]))
        for k in ("positions", "velocities", "omegas", "species"):
            d[k] = d[k][perm]
        np.savez(out + ".tmp.npz", numbering=perm, **d)
        os.replace(out + ".tmp.npz", out)
    return out


def own_state(argv):
    """A row's own state file, after the common arguments (a later --state wins)."""
    return argv[argv.index("--state"):argv.index("--state") + 2] if "--state" in argv else []


def rms_diff(a_path, b_path, box, numbering=None):
    a, b = dict(np.load(a_path)), dict(np.load(b_path))
    if numbering is not None:  # a's particle k is b's particle numbering[k]
        b = {k: v[numbering] for k, v in b.items()}
    d = a["positions"] - b["positions"]
    for c, L in ((0, box), (2, box)):
        d[:, c] -= L * np.round(d[:, c] / L)
    dv = a["velocities"] - b["velocities"]
    return float(np.sqrt((d ** 2).sum(1).mean())), float(np.sqrt((dv ** 2).sum(1).mean()))


def child_main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", required=True)
    ap.add_argument("--precision", default="f64")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--threads", type=int)
    ap.add_argument("--out")
    ap.add_argument("--state")
    ap.add_argument("--skin", type=float, default=0.15)
    ap.add_argument("--friction", type=float, default=0.5)
    ap.add_argument("--track-energy", action="store_true")
    ap.add_argument("--reductions", default=None, help="comma-separated sampling fields")
    ap.add_argument("--k_n", type=float, default=2e5)
    ap.add_argument("--steps_per_contact", type=float, default=50.0)
    ap.add_argument("--dt", type=float, default=None)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--tile", type=int, nargs=2, default=(1, 1))
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--sort-interval", type=int, default=None)
    ap.add_argument("--contact", default=None, help="JSON of [contact] keys (another law)")
    a = ap.parse_args(argv)
    if a.child == "taichi":
        red = a.reductions.split(",") if a.reductions else None
        res = measure_taichi(a.state, a.precision, a.steps, a.repeats, a.threads, a.out,
                             a.skin, a.friction, a.track_energy, red, a.k_n,
                             a.steps_per_contact, a.arch, tuple(a.tile), a.profile,
                             a.sort_interval, json.loads(a.contact) if a.contact else None)
    else:
        res = measure_lammps(a.state, a.steps, a.repeats, a.threads, a.out, a.k_n, a.dt)
    print(json.dumps(res, default=float))


def own_threads(extra):
    """A row's own thread count, after the common arguments (a later --threads wins)."""
    return ["--threads", str(extra["threads"])] if "threads" in extra else []


def main():
    if "--child" in sys.argv:
        return child_main(sys.argv[1:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3, help="rounds (one run of each code)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--state", default=STATE)
    ap.add_argument("--arch", default="cpu", help="Taichi backend of the Taichi rows")
    ap.add_argument("--tile", type=int, nargs=2, default=(1, 1), metavar=("NX", "NZ"))
    ap.add_argument("--skip-lammps", action="store_true")
    ap.add_argument("--no-fast", action="store_true",
                    help="skip the rows at the fast preset (k_n = 2e4, dt = t_c/20)")
    ap.add_argument("--no-profile", action="store_true", help="skip the kernel breakdown")
    ap.add_argument("--scaling", action="store_true",
                    help="also time Taichi on one thread and LAMMPS on one rank in the same "
                         "rounds (f64): each code's speed-up from its extra cores")
    ap.add_argument("--baseline-root", default=None,
                    help="another checkout whose engine is timed in the same rounds (f64)")
    ap.add_argument("--scramble", action="store_true",
                    help="also time the same state with the particles numbered at random (what "
                         "hundreds of time units of flow do to their memory order), f64: Taichi "
                         "with its re-sorting (engine.sort_interval) and without, and LAMMPS "
                         "(which sorts its atoms itself)")
    ap.add_argument("--out", default="throughput.json")
    a = ap.parse_args()
    if not os.path.exists(a.state):
        print(f"no cached flowing state; making it (minutes): {a.state}", flush=True)
        import subprocess
        subprocess.run([sys.executable, os.path.join(HERE, "prepare_state.py"), "--out",
                        a.state], check=True)
    me = os.path.abspath(__file__)
    common = ["--steps", str(a.steps), "--repeats", "1", "--threads", str(a.threads),
              "--state", a.state]
    taichi_extra = ["--arch", a.arch, "--tile", str(a.tile[0]), str(a.tile[1])]
    from benchmarks import lammps_peer
    on_study_scene = tuple(a.tile) == (1, 1)
    have_lammps = (not a.skip_lammps) and on_study_scene and lammps_peer.lammps_available()
    fast = ["--k_n", "2e4", "--steps_per_contact", "20"]
    # (key, argv, fields added to the row); the fast LAMMPS run takes the fast Taichi dt
    specs = [("f64", [me, "--child", "taichi", "--precision", "f64", *taichi_extra], {}),
             ("f32", [me, "--child", "taichi", "--precision", "f32", *taichi_extra], {})]
    if have_lammps:
        specs.append(("lammps", [me, "--child", "lammps"], {}))
    if not a.no_fast and on_study_scene:
        specs.append(("fast f64", [me, "--child", "taichi", "--precision", "f64", *fast,
                                   *taichi_extra], {"preset": "fast"}))
        if have_lammps:
            specs.append(("fast lammps", [me, "--child", "lammps", "--k_n", "2e4"],
                          {"preset": "fast"}))
    if a.baseline_root:
        root = os.path.abspath(a.baseline_root)
        specs.append(("baseline f64", [os.path.join(root, "benchmarks", "throughput.py"),
                                       "--child", "taichi", "--precision", "f64"],
                      {"baseline_root": root}))
    if a.scaling and a.threads > 1 and a.arch == "cpu":
        specs.append(("f64 1 thread", [me, "--child", "taichi", "--precision", "f64",
                                        *taichi_extra], {"threads": 1}))
        if have_lammps:
            specs.append(("lammps 1 rank", [me, "--child", "lammps"], {"threads": 1}))
    scrambled = None
    if a.scramble and on_study_scene:
        scrambled = scramble_state(a.state)
        sstate = ["--state", scrambled]
        specs += [("f64 scrambled", [me, "--child", "taichi", "--precision", "f64",
                                     *taichi_extra, *sstate], {"scrambled": True}),
                  ("f64 scrambled unsorted", [me, "--child", "taichi", "--precision", "f64",
                                              *taichi_extra, *sstate, "--sort-interval", "0"],
                   {"scrambled": True})]
        if have_lammps:
            specs.append(("lammps scrambled", [me, "--child", "lammps", *sstate],
                          {"scrambled": True}))
    runs = {key: [] for key, _, _ in specs}
    outs = {key: os.path.join(CACHE, f"end_{key.replace(' ', '_')}.npz") for key, _, _ in specs}
    fast_dt = None
    for rnd in range(a.repeats):
        for key, argv, extra in specs:
            argv = list(argv)
            if key == "fast lammps":
                argv += ["--dt", repr(fast_dt)]
            res = run_child([*argv, "--out", outs[key], *common, *own_threads(extra),
                             *own_state(argv)])
            if key == "fast f64":
                fast_dt = res["dt"]
            runs[key].append(res)
            print(f"round {rnd + 1}/{a.repeats} {key}: "
                  f"{res['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s", flush=True)
    rows = []
    for key, argv, extra in specs:
        rs = runs[key]
        walls = [r["median_wall_s"] for r in rs]
        row = dict(rs[0], **{k: v for k, v in extra.items() if k != "threads"})
        row.update(wall_s=walls, median_wall_s=median(walls),
                   particle_steps_per_s=row["n"] * a.steps / median(walls), rounds=len(rs),
                   key=key)
        rows.append(row)
    if not a.no_profile:
        for row, (key, argv, extra) in zip(rows, specs):
            if row["code"] == "taichi" and "baseline_root" not in extra:
                prof = run_child([*argv, "--profile", "--out", outs[key] + ".prof.npz",
                                  *common, *own_threads(extra), *own_state(argv)])
                row["kernels"] = prof["kernels"]
                row["profiled_wall_s"] = prof["median_wall_s"]
    box = float(np.load(a.state)["box"])
    perm = np.load(scrambled)["numbering"] if scrambled else None
    for row in rows:
        ref = outs["fast f64" if row.get("preset") == "fast" else "f64"]
        row["rms_position_diff_vs_taichi_f64"], row["rms_velocity_diff_vs_taichi_f64"] = (
            rms_diff(outs[row["key"]], ref, box, perm if row.get("scrambled") else None)
            if on_study_scene else (None, None))
    base = next((r for r in rows if r["code"] == "lammps" and r.get("preset") != "fast"
                 and r["threads"] == a.threads), None)
    base_1 = next((r for r in rows if r["code"] == "lammps" and r["threads"] == 1
                   and a.threads > 1), None)
    fast_base = next((r for r in rows if r["code"] == "lammps" and r.get("preset") == "fast"),
                     None)
    scrambled_base = next((r for r in rows if r["code"] == "lammps" and r.get("scrambled")),
                          None)
    print(f"\nScene: {rows[0]['n']} flowing particles (tile {a.tile[0]}x{a.tile[1]}), "
          f"{a.steps} steps from the same flowing state, Taichi on {a.arch} "
          f"({a.threads} threads on cpu), LAMMPS on {a.threads} MPI ranks; medians of "
          f"{a.repeats} interleaved rounds\n")
    print("| code | arch | precision | contacts | M particle-steps/s | ratio vs LAMMPS | "
          "steps/rebuild | compile s | peak RSS MB | RMS dx vs Taichi f64 | "
          "RMS dv vs Taichi f64 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = fast_base if r.get("preset") == "fast" else base
        if r["threads"] == 1 and a.threads > 1:
            b = base_1
        if r.get("scrambled"):
            b = scrambled_base
        ratio = r["particle_steps_per_s"] / b["particle_steps_per_s"] if b else None
        r["ratio_vs_lammps"] = ratio
        preset = "fast (k_n 2e4, t_c/20)" if r.get("preset") == "fast" else "default"
        code = r["code"] + (" (baseline)" if "baseline_root" in r else "") + (
            " (1 thread)" if r["threads"] == 1 and a.threads > 1 else "") + (
            (" (numbered at random" + (", never re-sorted)" if r.get("sort_interval") == 0
                                       else ")")) if r.get("scrambled") else "")
        dx, dv = r["rms_position_diff_vs_taichi_f64"], r["rms_velocity_diff_vs_taichi_f64"]
        print(f"| {code} | {r.get('arch', 'cpu')} | {r['precision']} | {preset} | "
              f"{r['particle_steps_per_s'] / 1e6:.2f} | "
              f"{'%.2f' % ratio if ratio else 'n/a'} | {r['steps_per_rebuild']:.1f} | "
              f"{r.get('compile_s', float('nan')):.2f} | {r.get('peak_rss_mb', float('nan')):.0f} | "
              f"{'n/a' if dx is None else '%.2e' % dx} | {'n/a' if dv is None else '%.2e' % dv} |")
    for r in rows:
        if r.get("kernels"):
            tot = sum(k["ms_per_step"] for k in r["kernels"].values())
            top = ", ".join(f"{name} {k['ms_per_step'] * 1e3:.0f}"
                            for name, k in list(r["kernels"].items())[:6])
            print(f"\nkernels, {r['key']} (us per step, profiled total {tot * 1e3:.0f}): {top}")
    one = {r["code"]: r for r in rows if r["threads"] == 1 and a.threads > 1}
    for r in rows:
        if r["code"] in one and r["threads"] == a.threads and r.get("preset") != "fast" \
                and "baseline_root" not in r and r["precision"] == "f64" \
                and not r.get("scrambled"):
            # per-round speed-up: rounds are interleaved, so the machine's phases cancel
            per = [w1 / w for w1, w in zip(one[r["code"]]["wall_s"], r["wall_s"])]
            r["speedup_over_one_thread"] = median(per)
            r["speedup_over_one_thread_rounds"] = per
            print(f"\n{r['code']}: {a.threads} threads / 1 thread = {median(per):.2f}x (median "
                  f"of per-round ratios {min(per):.2f}-{max(per):.2f}; parallel efficiency "
                  f"{median(per) / a.threads:.0%})")
    if not have_lammps and on_study_scene:
        print("\nLAMMPS not installed (pip install 'lammps[mpi]'): no baseline ratio.")
    # one file for every arch and scene size: replace the rows of this (arch, tile), keep others
    path = os.path.join(RESULTS, a.out)
    kept = []
    if os.path.exists(path):
        with open(path) as fh:
            old = json.load(fh)
        kept = [r for r in old.get("rows", []) if
                (r.get("arch", "cpu"), tuple(r.get("tile", (1, 1)))) != (a.arch, tuple(a.tile))]
    path = save_json(a.out, {"scene": "study: 10000 flowing, 20x20, rho 3 50/50, 25 deg, "
                             "developed flow (tile: repeated in x and z)",
                             "rows": kept + rows, "lammps": have_lammps or any(
                                 r["code"] == "lammps" for r in kept)})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
