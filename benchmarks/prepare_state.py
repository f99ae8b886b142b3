"""Settle, tilt and flow the study's scene once; save the flowing state for the benchmarks.

    python benchmarks/prepare_state.py [--n 10000] [--box 20] [--flow 5] [--out PATH]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import CACHE, study_config  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--box", type=float, default=20.0)
    ap.add_argument("--theta", type=float, default=25.0)
    ap.add_argument("--settle", type=float, default=10.0)
    ap.add_argument("--flow", type=float, default=5.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from taichi_chute import Simulation
    cfg = study_config(a.n, a.box, a.theta, a.settle)
    sim = Simulation(cfg)
    t = time.perf_counter()
    sim.settle()
    print(f"settled in {time.perf_counter() - t:.0f} s, KE={sim.kinetic_energy():.4g}", flush=True)
    sim.tilt()
    sim.advance(a.flow)
    print(f"flowed {a.flow} in {time.perf_counter() - t:.0f} s total, KE={sim.kinetic_energy():.4g}")
    s = sim.state()
    os.makedirs(CACHE, exist_ok=True)
    out = a.out or os.path.join(CACHE, f"flow_n{a.n}_box{a.box:g}_theta{a.theta:g}.npz")
    np.savez(out + ".tmp.npz", positions=s["positions"], velocities=s["velocities"],
             omegas=s["omegas"], species=s["species"], base_positions=s["base_positions"],
             theta=a.theta, box=a.box, dt=sim.dt)
    os.replace(out + ".tmp.npz", out)
    print(out)


if __name__ == "__main__":
    main()
