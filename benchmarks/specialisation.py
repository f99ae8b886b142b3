"""What each compile-time specialisation saves, measured on the study's flowing state.

Each variant runs in a fresh process (one ti.init per process) from the same state:
friction on (spring history compiled in) vs frictionless; energy bookkeeping off vs on;
f64 vs f32; the cost of one reduction sample with every field against packing fraction
only; and other contact laws (Hertz-Mindlin, rolling resistance added, a per-pair friction
table) from the same state. Error column: RMS position difference after the timed steps from the default variant
(friction, f64, no energy bookkeeping), so a specialisation that changed the physics shows.

The variants run in rounds, one child of each per round, so that load from other processes on
a shared machine falls on all of them alike; each row's ratio to the default is the median of
its per-round ratios (same round), its speed the median over rounds.

    python benchmarks/specialisation.py [--steps 1000] [--repeats 3] [--threads 2]
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import CACHE, median, run_child, save_json  # noqa: E402
from benchmarks.throughput import STATE, rms_diff  # noqa: E402

ALL_FIELDS = "packing_fraction,particle_count,velocity,granular_temperature,stress," \
             "center_of_mass,kinetic_energy,msd"
VARIANTS = [
    ("default: friction, f64", ["--friction", "0.5", "--reductions", ALL_FIELDS]),
    ("frictionless (no history compiled)", ["--friction", "0.0"]),
    ("energy bookkeeping compiled in", ["--track-energy"]),
    ("f32", ["--precision", "f32"]),
    ("reductions: packing_fraction only", ["--reductions", "packing_fraction"]),
    # other laws from the same state (their physics differs, so the RMS column is not an
    # error there): what a law costs per particle-step, for the runner's cost estimate
    ("Hertz-Mindlin (hertz + tsuji + mindlin)", ["--contact", '{"model": "hertz_mindlin"}']),
    ("rolling sds added", ["--contact", '{"rolling": {"model": "sds", "k_roll": 2000.0, '
                                         '"mu_roll": 0.1}}']),
    ("per-pair friction (a base material)", ["--contact", '{"materials": {"base": '
                                                           '{"friction": 0.8}}}']),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    me = os.path.join(os.path.dirname(os.path.abspath(__file__)), "throughput.py")
    rounds = [[] for _ in VARIANTS]
    for _ in range(a.repeats):
        for k, (name, extra) in enumerate(VARIANTS):
            out = os.path.join(CACHE, f"spec_{k}.npz")
            rounds[k].append(run_child([me, "--child", "taichi", "--steps", str(a.steps),
                                        "--repeats", "1", "--threads", str(a.threads),
                                        "--state", STATE, "--out", out, *extra]))
    rows = []
    for k, (name, _) in enumerate(VARIANTS):
        r = dict(rounds[k][0])
        speeds = [x["particle_steps_per_s"] for x in rounds[k]]
        r["particle_steps_per_s_rounds"] = speeds
        r["particle_steps_per_s"] = median(speeds)
        r["wall_s"] = [x["median_wall_s"] for x in rounds[k]]
        r["median_wall_s"] = median(r["wall_s"])
        r["speed_ratio_rounds"] = [x["particle_steps_per_s"] / b["particle_steps_per_s"]
                                   for x, b in zip(rounds[k], rounds[0])]
        r["variant"], r["out"] = name, os.path.join(CACHE, f"spec_{k}.npz")
        rows.append(r)
    base = rows[0]
    box = 20.0
    print(f"\n{a.steps} steps, {a.repeats} rounds (median), {a.threads} threads, study flowing "
          "state\n")
    print("| variant | M particle-steps/s | vs default | one reduction sample ms | "
          "RMS dx vs default |")
    print("|---|---|---|---|---|")
    for r in rows:
        dx, _ = rms_diff(r["out"], base["out"], box)
        r["rms_dx_vs_default"] = dx
        r["speed_ratio_vs_default"] = median(r["speed_ratio_rounds"])
        sm = f"{r['sample_ms']:.2f}" if r.get("sample_ms") else ""
        print(f"| {r['variant']} | {r['particle_steps_per_s'] / 1e6:.2f} | "
              f"{r['speed_ratio_vs_default']:.2f} | {sm} | {dx:.2e} |")
    print(f"\nwrote {save_json('specialisation.json', {'rows': rows})}")


if __name__ == "__main__":
    main()
