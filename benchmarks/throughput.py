"""Throughput of the study's scene, f64 and f32, side by side with LAMMPS when installed.

The scene: 10 000 flowing particles, 20d x 20d, rho = 3, 50/50, 25 degrees, taken after
settling, tilting and 5 time units of flow (``benchmarks/prepare_state.py`` makes it once and
caches it). Every code is timed from that same flowing state, on the same cores, for the same
number of steps, in a fresh process each (Taichi's init is per process); compile time is
excluded from the throughput and reported separately. Error is measured in the same run: the RMS
position and velocity difference from the f64 run after the timed steps (f32, LAMMPS).

    python benchmarks/throughput.py [--steps 2000] [--repeats 3] [--threads 2] [--skip-lammps]

Prints a Markdown table and writes ``benchmarks/results/throughput.json``.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import (CACHE, HERE, Timer, median, peak_rss_mb, run_child,  # noqa
                                save_json, study_config)

STATE = os.path.join(CACHE, "flow_n10000_box20_theta25.npz")


def measure_taichi(state_path, precision, steps, repeats, threads, out_path, skin=0.15,
                   friction=0.5, track_energy=False, reductions=None, k_n=2e5,
                   steps_per_contact=50.0):
    """Child process: load the flowing state, time ``repeats`` x ``steps`` steps."""
    from taichi_chute import Simulation
    from taichi_chute.scene import SceneArrays
    st = np.load(state_path)
    cfg = study_config(n=len(st["positions"]), box=float(st["box"]), theta=float(st["theta"]),
                       precision=precision)
    cfg.engine.threads = threads
    cfg.engine.skin = skin
    cfg.contact.friction = friction
    cfg.contact.k_n = k_n
    cfg.time.steps_per_contact = steps_per_contact
    arrays = SceneArrays(st["positions"], st["velocities"], st["species"], st["base_positions"],
                         float(st["positions"][:, 1].max()))
    with Timer() as t_build:
        sim = Simulation(cfg, scene_arrays=arrays, track_energy=track_energy)
        sim.engine.set_state(omegas=st["omegas"])
        sim.engine.set_theta(float(st["theta"]))
    rss0 = peak_rss_mb()
    # compile: the first steps run every kernel once (list rebuild included)
    with Timer() as t_compile:
        sim.step(1)
        sim.engine.rebuild()
    sim.engine.set_state(positions=st["positions"], velocities=st["velocities"],
                         omegas=st["omegas"])
    times, rebuilds = [], []
    first = None
    for r in range(repeats):
        if r:
            sim.engine.set_state(positions=st["positions"], velocities=st["velocities"],
                                 omegas=st["omegas"])
        rb0 = sim.engine.rebuilds
        with Timer() as t:
            sim.step(steps)
        times.append(t.elapsed)
        rebuilds.append(sim.engine.rebuilds - rb0)
        if first is None:
            s = sim.state()
            first = s
    np.savez(out_path, positions=first["positions"], velocities=first["velocities"])
    n = sim.n_particles
    sample_ms = None
    if reductions is not None:
        from taichi_chute.reduce import StripReducer
        red = StripReducer(sim.engine, 30, 1.0, reductions, [5, 10])
        red.sample()  # compile
        ts = []
        for _ in range(5):
            with Timer() as t:
                for _ in range(20):
                    red.sample()
            ts.append(t.elapsed / 20 * 1e3)
        sample_ms = median(ts)
    return {"code": "taichi", "precision": precision, "threads": threads, "steps": steps,
            "friction": friction, "track_energy": track_energy, "sample_ms": sample_ms,
            "reductions": reductions,
            "wall_s": times, "median_wall_s": median(times),
            "particle_steps_per_s": n * steps / median(times),
            "steps_per_rebuild": steps / max(median(rebuilds), 1), "compile_s": t_compile.elapsed,
            "build_s": t_build.elapsed, "peak_rss_mb": peak_rss_mb(), "rss_before_compile_mb": rss0,
            "dt": sim.dt, "n": n, "skin": skin, "k_n": k_n}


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
    return {"code": "lammps", "precision": "f64", "threads": cores, "steps": steps,
            "wall_s": walls, "median_wall_s": median(walls),
            "particle_steps_per_s": n * steps / median(walls),
            "steps_per_rebuild": steps / max(r0.get("neighbor_builds", 0), 1),
            "lammps_version": r0.get("lammps_version"), "n": n, "skin": 0.15, "k_n": k_n,
            "foreign_cpu_cores": [r.get("foreign_cpu_cores") for r in runs]}


def rms_diff(a_path, b_path, box):
    a, b = np.load(a_path), np.load(b_path)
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
    a = ap.parse_args(argv)
    if a.child == "taichi":
        red = a.reductions.split(",") if a.reductions else None
        res = measure_taichi(a.state, a.precision, a.steps, a.repeats, a.threads, a.out,
                             a.skin, a.friction, a.track_energy, red, a.k_n,
                             a.steps_per_contact)
    else:
        res = measure_lammps(a.state, a.steps, a.repeats, a.threads, a.out, a.k_n, a.dt)
    print(json.dumps(res, default=float))


def main():
    if "--child" in sys.argv:
        return child_main(sys.argv[1:])
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--state", default=STATE)
    ap.add_argument("--skip-lammps", action="store_true")
    ap.add_argument("--no-fast", action="store_true",
                    help="skip the rows at the fast preset (k_n = 2e4, dt = t_c/20)")
    a = ap.parse_args()
    if not os.path.exists(a.state):
        print(f"no cached flowing state; making it (minutes): {a.state}", flush=True)
        import subprocess
        subprocess.run([sys.executable, os.path.join(HERE, "prepare_state.py"), "--out",
                        a.state], check=True)
    me = os.path.abspath(__file__)
    common = ["--steps", str(a.steps), "--repeats", str(a.repeats), "--threads",
              str(a.threads), "--state", a.state]
    rows = []
    outs = {}
    for prec in ("f64", "f32"):
        outs[prec] = os.path.join(CACHE, f"end_{prec}.npz")
        rows.append(run_child([me, "--child", "taichi", "--precision", prec, "--out",
                               outs[prec], *common]))
    from benchmarks import lammps_peer
    have_lammps = (not a.skip_lammps) and lammps_peer.lammps_available()
    if have_lammps:
        outs["lammps"] = os.path.join(CACHE, "end_lammps.npz")
        rows.append(run_child([me, "--child", "lammps", "--out", outs["lammps"], *common]))
    if not a.no_fast:
        # the fast preset from the same state: its own comparison pair (Taichi f64 vs LAMMPS)
        outs["fast f64"] = os.path.join(CACHE, "end_fast_f64.npz")
        fast = run_child([me, "--child", "taichi", "--precision", "f64", "--out",
                          outs["fast f64"], "--k_n", "2e4", "--steps_per_contact", "20",
                          *common])
        fast["preset"] = "fast"
        rows.append(fast)
        if have_lammps:
            outs["fast lammps"] = os.path.join(CACHE, "end_fast_lammps.npz")
            fl = run_child([me, "--child", "lammps", "--out", outs["fast lammps"], "--k_n",
                            "2e4", "--dt", repr(fast["dt"]), *common])
            fl["preset"] = "fast"
            rows.append(fl)
    box = float(np.load(a.state)["box"])
    for r in rows:
        fast_row = r.get("preset") == "fast"
        key = ("fast " if fast_row else "") + (r["precision"] if r["code"] == "taichi"
                                               else "lammps")
        ref = outs["fast f64" if fast_row else "f64"]
        r["rms_position_diff_vs_taichi_f64"], r["rms_velocity_diff_vs_taichi_f64"] = rms_diff(
            outs[key], ref, box)
    base = next((r for r in rows if r["code"] == "lammps" and r.get("preset") != "fast"), None)
    fast_base = next((r for r in rows if r["code"] == "lammps" and r.get("preset") == "fast"),
                     None)
    print(f"\nStudy scene: {rows[0]['n']} flowing particles, {a.steps} steps from the same "
          f"flowing state, {a.threads} threads/cores, medians of {a.repeats}\n")
    print("| code | precision | contacts | M particle-steps/s | ratio vs LAMMPS | steps/rebuild | "
          "compile s | peak RSS MB | RMS dx vs Taichi f64 | RMS dv vs Taichi f64 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = fast_base if r.get("preset") == "fast" else base
        ratio = r["particle_steps_per_s"] / b["particle_steps_per_s"] if b else None
        r["ratio_vs_lammps"] = ratio
        preset = "fast (k_n 2e4, t_c/20)" if r.get("preset") == "fast" else "default"
        print(f"| {r['code']} | {r['precision']} | {preset} | "
              f"{r['particle_steps_per_s'] / 1e6:.2f} | "
              f"{'%.2f' % ratio if ratio else 'n/a'} | {r['steps_per_rebuild']:.1f} | "
              f"{r.get('compile_s', float('nan')):.2f} | {r.get('peak_rss_mb', float('nan')):.0f} | "
              f"{r['rms_position_diff_vs_taichi_f64']:.2e} | "
              f"{r['rms_velocity_diff_vs_taichi_f64']:.2e} |")
    if not have_lammps:
        print("\nLAMMPS not installed (pip install 'lammps[mpi]'): no baseline ratio.")
    path = save_json("throughput.json", {"scene": "study: 10000 flowing, 20x20, rho 3 50/50, "
                                         "25 deg, developed flow", "rows": rows,
                                         "lammps": have_lammps})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
