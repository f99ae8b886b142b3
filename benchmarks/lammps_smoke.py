"""Standalone LAMMPS throughput smoke on a numpy-built chute scene (the LAMMPS side).

Scene: 20 x 20 periodic box, a loose bumpy base of 480 frozen spheres in 0 < y < 1.2,
10 000 flowing spheres on a cubic lattice (spacing 1.1) above it, masses 1 and 3 (50/50),
the default contact set (k_n = 2e5, k_t = 2/7 k_n, gamma_n = 50, gamma_t = 0, mu = 0.5,
dt = 1e-4), theta = 25.

Up to three states are timed, because LAMMPS's cost per step depends strongly on the contact count:
  lattice  - straight from the lattice (mostly free fall: few contacts, a lower bound on cost)
  flowing  - after settling at theta = 0 and flowing at theta (dense, contact-rich)
  developed - after --developed-steps more at theta (optional)
Each is timed on every requested core count, median of --repeats runs.

  python benchmarks/lammps_smoke.py --steps 3000 --repeats 3 --cores 1 2
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.lammps_peer import lammps_available, run_lammps_chute  # noqa: E402

BOX = 20.0
PARAMS = dict(k_n=2e5, k_t=2.0 / 7.0 * 2e5, gamma_n=50.0, gamma_t=0.0, mu=0.5, dt=1e-4)


def build_scene(n_flow=10_000, n_base=480, spacing=1.1, seed=0):
    rng = np.random.default_rng(seed)
    # A jittered unit grid first, so the base has no hole a sphere could fall through, then
    # random extras up to n_base; overlaps among frozen spheres do not matter.
    g = np.arange(int(BOX)) + 0.5
    gx, gz = np.meshgrid(g, g, indexing="ij")
    grid = np.stack([gx.ravel(), np.zeros(gx.size), gz.ravel()], axis=1)
    grid[:, [0, 2]] += rng.uniform(-0.15, 0.15, (len(grid), 2))
    extra = rng.uniform(0, BOX, (max(n_base - len(grid), 0), 3))
    base = np.concatenate([grid, extra])[:n_base]
    base[:, 1] = rng.uniform(0.0, 1.2, len(base))

    per = int(BOX // spacing)
    layers = -(-n_flow // (per * per))
    ii, kk, jj = np.meshgrid(np.arange(per), np.arange(per), np.arange(layers), indexing="ij")
    lat = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1).astype(float) * spacing
    lat = lat[np.lexsort((lat[:, 2], lat[:, 0], lat[:, 1]))][:n_flow]  # fill bottom layers first
    lat[:, 0] += 0.5 * spacing
    lat[:, 2] += 0.5 * spacing
    lat[:, 1] += 1.2 + 1.0 + 0.1  # lowest centres clear the highest base sphere
    vel = rng.normal(0.0, 0.1, (n_flow, 3))
    mass = np.where(rng.permutation(n_flow) < n_flow // 2, 1.0, 3.0)
    return base, lat, vel, np.zeros((n_flow, 3)), mass


def _time_state(base, x, v, w, m, theta, steps, repeats, cores_list, warmup, workroot,
                max_foreign=0.3, retries=3):
    out = {}
    for cores in cores_list:
        runs = []
        for r in range(repeats):
            # Other work on a shared machine steals cores; rerun a contended sample rather
            # than let it into the median (it is still reported if every retry is contended).
            for attempt in range(retries + 1):
                res = run_lammps_chute(base, x, v, w, m, BOX, BOX, theta, n_steps=steps,
                                       cores=cores, warmup_steps=warmup,
                                       workdir=workroot / f"c{cores}_r{r}", **PARAMS)
                fc = res["foreign_cpu_cores"]
                print(f"  cores={cores} run {r}.{attempt}: {res['steps_per_s']:.1f} steps/s, "
                      f"{res['matom_steps_per_s']:.3f} Matom-step/s (flowing), "
                      f"builds={res['neighbor_builds']} (every {res['neighbor_interval']:.1f}), "
                      f"dangerous={res['dangerous_builds']}, foreign cpu={fc:.2f}, "
                      f"%={res['timing_percent']}", flush=True)
                # Others on cores this run does not use cost it little (1-core runs show it).
                if fc is None or fc <= max(0, (os.cpu_count() or cores) - cores) + max_foreign:
                    break
                time.sleep(10)
            runs.append(res)
        med = statistics.median(r_["steps_per_s"] for r_ in runs)
        out[cores] = {
            "steps_per_s_median": med,
            "matom_steps_per_s_median": med * len(x) / 1e6,
            "steps_per_s_runs": [r_["steps_per_s"] for r_ in runs],
            "neighbor_interval": statistics.median(r_["neighbor_interval"] for r_ in runs),
            "dangerous_builds": max(r_["dangerous_builds"] for r_ in runs),
            "timing_percent": runs[0]["timing_percent"],
            "lammps_version": runs[0]["lammps_version"],
            "foreign_cpu_cores": [r_["foreign_cpu_cores"] for r_ in runs],
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cores", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--theta", type=float, default=25.0)
    ap.add_argument("--settle-steps", type=int, default=40_000,
                    help="steps at theta=0 before the flowing state (0: skip that state)")
    ap.add_argument("--flow-steps", type=int, default=20_000, help="steps at theta after settling")
    ap.add_argument("--developed-steps", type=int, default=0,
                    help="further steps at theta before a third timed state, 'developed'")
    ap.add_argument("--settle-cores", type=int, default=2)
    ap.add_argument("--max-foreign", type=float, default=0.3,
                    help="rerun a sample when other processes used more than this many of the "
                         "cores the run needs")
    ap.add_argument("--workdir", default="/tmp/lammps_smoke")
    ap.add_argument("--json", default=None, help="write the results here")
    a = ap.parse_args(argv)
    if not lammps_available():
        print("LAMMPS not available: pip install 'lammps[mpi]'")
        return 1
    root = Path(a.workdir)
    base, x, v, w, m = build_scene()
    report = {"params": PARAMS, "theta": a.theta, "steps": a.steps, "repeats": a.repeats,
              "n_flowing": len(x), "n_base": len(base)}
    print(f"scene: {len(x)} flowing, {len(base)} base; timing state 'lattice'", flush=True)
    report["lattice"] = _time_state(base, x, v, w, m, a.theta, a.steps, a.repeats, a.cores,
                                    a.warmup, root / "lattice", a.max_foreign)
    if a.settle_steps > 0:
        t0 = time.perf_counter()
        # Shear history does not survive the hand-over between runs; contacts restart with a
        # zero tangential spring, which is harmless for a throughput state.
        s = run_lammps_chute(base, x, v, w, m, BOX, BOX, 0.0, n_steps=a.settle_steps,
                             cores=a.settle_cores, warmup_steps=0, workdir=root / "settle",
                             **PARAMS)
        print(f"settled {a.settle_steps} steps at theta=0 in {time.perf_counter() - t0:.0f} s; "
              f"max y {s['positions'][:, 1].max():.2f}", flush=True)
        f = run_lammps_chute(base, s["positions"], s["velocities"], s["omegas"], m, BOX, BOX,
                             a.theta, n_steps=a.flow_steps, cores=a.settle_cores,
                             warmup_steps=0, workdir=root / "flow", **PARAMS)
        vx = f["velocities"][:, 0]
        print(f"flowed {a.flow_steps} steps at theta={a.theta}: mean vx {vx.mean():.3f}, "
              f"max y {f['positions'][:, 1].max():.2f}; timing state 'flowing'", flush=True)
        report["flowing_state"] = {"mean_vx": float(vx.mean()),
                                   "max_y": float(f["positions"][:, 1].max()),
                                   "settle_steps": a.settle_steps, "flow_steps": a.flow_steps}
        report["flowing"] = _time_state(base, f["positions"], f["velocities"], f["omegas"], m,
                                        a.theta, a.steps, a.repeats, a.cores, a.warmup,
                                        root / "flowing", a.max_foreign)
        if a.developed_steps > 0:
            d = run_lammps_chute(base, f["positions"], f["velocities"], f["omegas"], m, BOX, BOX,
                                 a.theta, n_steps=a.developed_steps, cores=a.settle_cores,
                                 warmup_steps=0, workdir=root / "develop", **PARAMS)
            vx = d["velocities"][:, 0]
            print(f"flowed {a.developed_steps} more steps: mean vx {vx.mean():.3f}, "
                  f"max y {d['positions'][:, 1].max():.2f}; timing state 'developed'", flush=True)
            report["developed_state"] = {"mean_vx": float(vx.mean()),
                                         "max_y": float(d["positions"][:, 1].max()),
                                         "extra_steps": a.developed_steps}
            report["developed"] = _time_state(base, d["positions"], d["velocities"],
                                              d["omegas"], m, a.theta, a.steps, a.repeats,
                                              a.cores, a.warmup, root / "developed",
                                              a.max_foreign)
    print(json.dumps({k: report[k] for k in report if k in ("lattice", "flowing", "developed")}, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
