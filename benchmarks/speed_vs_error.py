"""Speed against error for the fidelity choices of a chute run (issue 5).

For each setting, cost and error are measured in the same run:

* cost: particle-steps per second of the chute run itself, and wall seconds per simulated time
  unit scaled to the study's scene (10 000 particles) at that setting's dt;
* error of a binary collision (restitution and contact time against the analytic values);
* error of a chute (rho = 3, 50/50, 25 degrees, settled then tilted): RMS difference from the
  finest reference (t_c/100, k_n = 2e5, f64) of the mixture velocity profile v_x(y), the packing
  fraction profile phi(y) and the light-species concentration f_L(y) averaged over the last
  ``--window`` time units, and of the centre-of-mass history of both species. The same reference
  rerun with another seed gives the noise floor: errors below it are not resolved.

Settings: t_c/N for N in {10, 20, 30, 50, 100}; k_n in {2e4, 6e4, 2e5} (dt = t_c/50 scaled with
the contact time); f32 against f64; skin 0.15 against 0.3 (neighbour policy: speed only); box
(--box and 2 x --box, same depth).

    python benchmarks/speed_vs_error.py [--box 8] [--n 700] [--flow 30] [--window 10] [--quick]

Writes benchmarks/results/speed_vs_error.{json,md,png}. The chute here is small (the default
runs in about 20 minutes on 2 cores); the study-size numbers are estimates from it, see the
Markdown for the recommended ``fast`` preset and the cost of the full study matrix.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import RESULTS, run_child, save_json  # noqa: E402

STUDY_N = 10000
STUDY_RUN_TIME = 3000.0  # time units per study run (about 4 segregation times)
STUDY_RUNS = 50 + 2 + 1 + 4  # binary matrix, HNB/LNB, tagged control, ternary


def chute_child(a):
    """One chute run; prints a JSON line with profiles, COM history and timings."""
    from taichi_chute import Simulation
    from taichi_chute.config import Config, Species
    from taichi_chute.reduce import StripReducer
    cfg = Config()
    cfg.scene.box_x = cfg.scene.box_z = a.box
    cfg.scene.n_particles = a.n
    cfg.scene.seed = a.seed
    if a.mono:
        # identical particles, two tags: f_L and the COM history then measure pure mixing
        cfg.scene.species = [Species("light", 1.0, 0.5), Species("heavy", 1.0, 0.5)]
    else:
        cfg.scene.species = [Species("light", 1.0, 0.5), Species("heavy", 3.0, 0.5)]
    cfg.contact.k_n = a.k_n
    cfg.time.steps_per_contact = a.steps_per_contact
    cfg.engine.precision = a.precision
    cfg.engine.skin = a.skin
    cfg.engine.threads = a.threads
    t0 = time.perf_counter()
    sim = Simulation(cfg)
    sim.step(1)
    compile_s = time.perf_counter() - t0
    sim.settle(a.settle)
    sim.tilt()
    height = a.n * np.pi / 6 / (0.5 * a.box * a.box) + 3
    red = StripReducer(sim.engine, int(np.ceil(height)), 1.0,
                       ["packing_fraction", "velocity"])
    com, times = [], []
    sample = max(1, sim.steps_for(0.1))
    flow_steps = 0
    t_flow = time.perf_counter()
    while sim.flow_time < a.flow - 1e-9:
        sim.step(sample)
        flow_steps += sample
        if sim.flow_time >= a.flow - a.window:
            red.sample()
        if len(times) == 0 or sim.flow_time - times[-1] >= 1.0 - 1e-9:
            s = sim.state()
            y = s["positions"][:, 1]
            com.append([float(y[s["species"] == k].mean()) for k in (0, 1)])
            times.append(sim.flow_time)
    wall = time.perf_counter() - t_flow
    w = red.window(a.box * a.box)
    phi = w["packing_fraction"]
    out = {"vx": np.nan_to_num(w["mixture_velocity_x"]).tolist(), "phi": phi.sum(1).tolist(),
           "fL": np.where(phi.sum(1) > 0.05, phi[:, 0] / np.maximum(phi.sum(1), 1e-12),
                          np.nan).tolist(),
           "com": com, "com_t": times, "dt": sim.dt, "flow_steps": flow_steps,
           "flow_wall_s": wall, "particle_steps_per_s": a.n * flow_steps / wall,
           "compile_s": compile_s, "rebuild_interval": sim.step_count / max(
               sim.engine.rebuilds, 1)}
    print(json.dumps(out))


def collision_child(a):
    """Restitution and contact time of a light-heavy head-on collision at this setting."""
    from taichi_chute import _ti, physics
    _ti.init("cpu", a.precision, 1)
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], a.k_n, gamma_n=50.0, mu=0.5)
    dt = physics.choose_dt(t, steps_per_contact=a.steps_per_contact)
    e = Engine([[3.0, 5.0, 3.0], [4.05, 5.0, 3.0]], [0, 1], t, 8.0, 8.0, dt, gravity=0.0)
    e.set_state(velocities=[[1.0, 0, 0], [-1.0 / 3.0, 0, 0]])

    def gap():
        s = e.get_state()
        return np.linalg.norm(s["positions"][1] - s["positions"][0]) - 1.0, s["velocities"]

    g0, v0 = gap()
    tin = tout = None
    k = 0
    while tout is None and k < 100000:
        e.step(1)
        k += 1
        g, v = gap()
        if tin is None and g < 0 <= g0:
            tin = (k - 1 + g0 / (g0 - g)) * dt
        if tin is not None and g >= 0 > g0:
            tout = (k - 1 - g0 / (g - g0)) * dt
            e.step(1)
            _, v = gap()
        g0 = g
    e_meas = (v[1, 0] - v[0, 0]) / (v0[0, 0] - v0[1, 0])
    e_ref = physics.restitution(a.k_n, t.m_eff[0, 1], t.gamma_n[0, 1])
    tc_ref = physics.contact_time(a.k_n, t.m_eff[0, 1], t.gamma_n[0, 1])
    print(json.dumps({"e_rel_err": abs(e_meas / e_ref - 1), "tc_rel_err": abs(
        (tout - tin) / tc_ref - 1), "e": e_meas, "tc": tout - tin}))


SETTINGS = [
    # name, k_n, N, precision, skin, box factor
    ("reference t_c/100", 2e5, 100, "f64", 0.15, 1),
    ("t_c/10", 2e5, 10, "f64", 0.15, 1),
    ("t_c/20", 2e5, 20, "f64", 0.15, 1),
    ("t_c/30", 2e5, 30, "f64", 0.15, 1),
    ("t_c/50 (default)", 2e5, 50, "f64", 0.15, 1),
    ("k_n 6e4", 6e4, 50, "f64", 0.15, 1),
    ("k_n 2e4", 2e4, 50, "f64", 0.15, 1),
    ("k_n 2e4, t_c/20", 2e4, 20, "f64", 0.15, 1),
    ("f32", 2e5, 50, "f32", 0.15, 1),
    ("f32, k_n 2e4, t_c/20", 2e4, 20, "f32", 0.15, 1),
    ("skin 0.3", 2e5, 50, "f64", 0.3, 1),
    ("box x2", 2e5, 50, "f64", 0.15, 2),
]


def rms(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    m = min(len(a), len(b))
    a, b = a[:m], b[:m]
    ok = np.isfinite(a) & np.isfinite(b)
    return float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))) if ok.any() else float("nan")


def main():
    me = os.path.abspath(__file__)
    if "--child" in sys.argv:
        ap = argparse.ArgumentParser()
        ap.add_argument("--child")
        for k, t, d in (("box", float, 8.0), ("n", int, 700), ("seed", int, 1),
                        ("k_n", float, 2e5), ("steps_per_contact", float, 50.0),
                        ("precision", str, "f64"), ("skin", float, 0.15), ("threads", int, 2),
                        ("settle", float, 6.0), ("flow", float, 30.0), ("window", float, 10.0)):
            ap.add_argument("--" + k, type=t, default=d)
        ap.add_argument("--mono", action="store_true")
        a = ap.parse_args()
        return chute_child(a) if a.child == "chute" else collision_child(a)
    ap = argparse.ArgumentParser()
    ap.add_argument("--box", type=float, default=8.0)
    ap.add_argument("--n", type=int, default=700)
    ap.add_argument("--settle", type=float, default=6.0)
    ap.add_argument("--flow", type=float, default=30.0)
    ap.add_argument("--window", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="tiny chute, for a smoke run")
    ap.add_argument("--mono", action="store_true",
                    help="monodisperse chute (equal densities) instead of rho = 3, 50/50")
    ap.add_argument("--only", default=None, help="semicolon-separated setting names to run "
                    "(the reference always runs)")
    a = ap.parse_args()
    tag = "_mono" if a.mono else ""
    if a.quick:
        a.n, a.box, a.settle, a.flow, a.window = 150, 5.0, 1.0, 2.0, 1.0
    rows = []
    chute = {}
    common = ["--settle", str(a.settle), "--flow", str(a.flow), "--window", str(a.window),
              "--threads", str(a.threads)] + (["--mono"] if a.mono else [])
    only = None if a.only is None else set(a.only.split(";")) | {"reference t_c/100"}
    for name, k_n, N, prec, skin, boxf in SETTINGS:
        if only is not None and name not in only:
            continue
        coll = run_child([me, "--child", "collision", "--k_n", str(k_n), "--steps_per_contact",
                          str(N), "--precision", prec])
        box = a.box * boxf
        n = int(a.n * boxf * boxf)
        ch = run_child([me, "--child", "chute", "--k_n", str(k_n), "--steps_per_contact", str(N),
                        "--precision", prec, "--skin", str(skin), "--box", str(box), "--n",
                        str(n), *common])
        chute[name] = ch
        rows.append({"setting": name, "k_n": k_n, "steps_per_contact": N, "precision": prec,
                     "skin": skin, "box": box, "n": n, **{f"collision_{k}": v for k, v in
                                                         coll.items()},
                     "dt": ch["dt"], "particle_steps_per_s": ch["particle_steps_per_s"],
                     "rebuild_interval": ch["rebuild_interval"]})
        print(f"{name}: {ch['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s, dt "
              f"{ch['dt']:.3g}, collision e err {coll['e_rel_err']:.2e}", flush=True)
    noise = run_child([me, "--child", "chute", "--seed", "2", "--box", str(a.box), "--n",
                       str(a.n), "--steps_per_contact", "100", *common])
    default_name = "t_c/50 (default)"
    ref = chute["reference t_c/100"]
    for r in rows + [{"setting": "noise floor (reference, other seed)"}]:
        ch = chute.get(r["setting"], noise)
        r["err_vx"] = rms(ch["vx"], ref["vx"])
        r["err_phi"] = rms(ch["phi"], ref["phi"])
        r["err_fL"] = rms(ch["fL"], ref["fL"])
        r["err_com"] = rms(np.ravel(ch["com"]), np.ravel(ref["com"]))
        if "dt" in r:
            # study scene cost at this dt, from this run's per-particle rate
            r["study_wall_s_per_time_unit"] = STUDY_N / r["particle_steps_per_s"] / r["dt"]
    rows.append({"setting": "noise floor (reference, other seed)", **{
        k: v for k, v in r.items() if k.startswith("err_")}})
    ref_vx = float(np.nanmax(np.abs(ref["vx"])))
    default = next((r for r in rows if r["setting"] == default_name), rows[0])
    mix = "monodisperse (two tags)" if a.mono else "rho = 3, 50/50"
    lines = [f"# Speed against error\n\nChute: {a.n} particles, {a.box:g}d x {a.box:g}d, {mix}, "
             f"25 degrees; settle {a.settle:g}, flow {a.flow:g}, profiles over the last "
             f"{a.window:g}; errors are RMS differences from the reference (surface v_x of the "
             f"reference = {ref_vx:.3g}). Cost: particle-steps/s of that run on {a.threads} "
             "threads; study wall s per time unit = 10 000 / rate / dt.\n",
             "| setting | dt | M p-steps/s | study s per t.u. | speed-up vs default | "
             "collision e err | t_c err | v_x RMS | phi RMS | f_L RMS | COM RMS |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "dt" in r:
            sp = default["study_wall_s_per_time_unit"] / r["study_wall_s_per_time_unit"]
            lines.append(
                f"| {r['setting']} | {r['dt']:.3g} | {r['particle_steps_per_s'] / 1e6:.2f} | "
                f"{r['study_wall_s_per_time_unit']:.0f} | {sp:.2f} | "
                f"{r['collision_e_rel_err']:.1e} | {r['collision_tc_rel_err']:.1e} | "
                f"{r['err_vx']:.3f} | {r['err_phi']:.4f} | {r['err_fL']:.4f} | "
                f"{r['err_com']:.3f} |")
        else:
            lines.append(f"| {r['setting']} | | | | | | | {r['err_vx']:.3f} | "
                         f"{r['err_phi']:.4f} | {r['err_fL']:.4f} | {r['err_com']:.3f} |")
    md = "\n".join(lines)
    print(md)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, f"speed_vs_error{tag}.md"), "w") as f:
        f.write(md + "\n")
    save_json(f"speed_vs_error{tag}.json", {"args": vars(a), "rows": rows, "profiles": chute,
                                            "noise": noise})
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for r in rows:
            if "dt" not in r:
                continue
            for k, (key, lab) in enumerate((("err_vx", "v_x RMS error"),
                                            ("err_fL", "f_L RMS error"))):
                ax[k].scatter(r["study_wall_s_per_time_unit"], r[key])
                ax[k].annotate(r["setting"], (r["study_wall_s_per_time_unit"], r[key]),
                               fontsize=7)
                ax[k].set_xlabel("study scene wall s per time unit (2 cores)")
                ax[k].set_ylabel(lab)
        nf = rows[-1]
        ax[0].axhline(nf["err_vx"], ls="--", c="gray", label="noise floor")
        ax[1].axhline(nf["err_fL"], ls="--", c="gray")
        ax[0].legend()
        for x in ax:
            x.set_xscale("log")
        fig.tight_layout()
        fig.savefig(os.path.join(RESULTS, f"speed_vs_error{tag}.png"), dpi=120)
    except Exception as exc:  # the table and JSON matter most
        print(f"plot skipped: {exc}")


if __name__ == "__main__":
    main()
