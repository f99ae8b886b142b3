"""What each compile-time specialisation saves, measured on the study's flowing state.

Each variant runs in a fresh process (one ti.init per process) from the same state:
friction on (spring history compiled in) vs frictionless; energy bookkeeping off vs on;
f64 vs f32; and the cost of one reduction sample with every field against packing fraction
only. Error column: RMS position difference after the timed steps from the default variant
(friction, f64, no energy bookkeeping), so a specialisation that changed the physics shows.

    python benchmarks/specialisation.py [--steps 1000] [--repeats 3] [--threads 2]
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import CACHE, run_child, save_json  # noqa: E402
from benchmarks.throughput import STATE, rms_diff  # noqa: E402

ALL_FIELDS = "packing_fraction,particle_count,velocity,granular_temperature,stress," \
             "center_of_mass,kinetic_energy,msd"
VARIANTS = [
    ("default: friction, f64", ["--friction", "0.5", "--reductions", ALL_FIELDS]),
    ("frictionless (no history compiled)", ["--friction", "0.0"]),
    ("energy bookkeeping compiled in", ["--track-energy"]),
    ("f32", ["--precision", "f32"]),
    ("reductions: packing_fraction only", ["--reductions", "packing_fraction"]),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    me = os.path.join(os.path.dirname(os.path.abspath(__file__)), "throughput.py")
    rows = []
    for k, (name, extra) in enumerate(VARIANTS):
        out = os.path.join(CACHE, f"spec_{k}.npz")
        r = run_child([me, "--child", "taichi", "--steps", str(a.steps), "--repeats",
                       str(a.repeats), "--threads", str(a.threads), "--state", STATE,
                       "--out", out, *extra])
        r["variant"], r["out"] = name, out
        rows.append(r)
    base = rows[0]
    box = 20.0
    print(f"\n{a.steps} steps x {a.repeats} (median), {a.threads} threads, study flowing state\n")
    print("| variant | M particle-steps/s | vs default | one reduction sample ms | "
          "RMS dx vs default |")
    print("|---|---|---|---|---|")
    for r in rows:
        dx, _ = rms_diff(r["out"], base["out"], box)
        r["rms_dx_vs_default"] = dx
        r["speed_ratio_vs_default"] = r["particle_steps_per_s"] / base["particle_steps_per_s"]
        sm = f"{r['sample_ms']:.2f}" if r.get("sample_ms") else ""
        print(f"| {r['variant']} | {r['particle_steps_per_s'] / 1e6:.2f} | "
              f"{r['speed_ratio_vs_default']:.2f} | {sm} | {dx:.2e} |")
    print(f"\nwrote {save_json('specialisation.json', {'rows': rows})}")


if __name__ == "__main__":
    main()
