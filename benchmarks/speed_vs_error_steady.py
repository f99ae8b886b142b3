"""Speed against error from a common developed flow, with error bars.

The first protocol (a removed ``speed_vs_error.py``; its results stay in
``benchmarks/results/speed_vs_error{,_mono}.*``) ran every setting from its own settle, so each
comparison mixed the setting's effect with a different realisation of the flow's development
and had one noise sample (a second seed) to judge it by. Here:

1. one developed flow is prepared per box (settle 6, tilt to 25 degrees, ``--develop`` time units
   of flow with the ``fast`` preset; its kinetic-energy history shows whether the flow is steady);
2. every setting starts from that state (positions, velocities, spins; spring history restarts),
   relaxes for ``--relax`` time units under its own contact law and time step, and then averages
   the profiles v_x(y), phi(y), f_L(y) over ``--window`` time units in ``--blocks`` blocks;
3. the error of a setting is the RMS over strips of (its profile - the reference's); its noise is
   the RMS over strips of the two block-mean standard errors combined, so that
   E[error^2] = bias^2 + noise^2 if the two runs are independent. A difference is *resolved* (95 %)
   when error^2 / noise^2 exceeds the chi-square 95 % point per degree of freedom for the number of
   strips compared; ``bias`` = sqrt(max(error^2 - noise^2, 0)) is the noise-corrected estimate;
4. the reference is rerun from a copy of the start with velocities perturbed by 1e-6: its error
   against the reference is a direct check of the noise estimate, and its centre-of-mass
   difference is the noise floor of the centre-of-mass history (no block estimate exists for a
   trajectory).

Cost is CPU seconds (``time.process_time``) per particle-step of the measured span on one thread,
so the table holds while other work shares the machine; wall time on N free cores is lower.

    python benchmarks/speed_vs_error_steady.py [--mono] [--box 8] [--n 700] [--develop 200]
        [--relax 5] [--window 30] [--blocks 6] [--only "a;b"] [--tag T] [--quick]

Writes benchmarks/results/speed_vs_error_steady{,_mono}{,_T}.{json,md,png}. The box comparison,
the study's 20 d box against 10 d at the same depth:
    python benchmarks/speed_vs_error_steady.py --box 10 --n 1094 --only "fast, box x2" --tag box10
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from benchmarks._common import CACHE, RESULTS, run_child, save_json  # noqa: E402

STUDY_N = 10000

# name -> k_n, steps per contact, precision, skin, box factor, measured span ("full": relax +
# window with profiles; "cost": a short span for the cost only; "box": only with --box-study)
SETTING = {
    "reference t_c/100": (2e5, 100, "f64", 0.15, 1, "full"),
    "replicate of reference": (2e5, 100, "f64", 0.15, 1, "full"),
    "t_c/10": (2e5, 10, "f64", 0.15, 1, "full"),
    "t_c/20": (2e5, 20, "f64", 0.15, 1, "full"),
    "t_c/30": (2e5, 30, "f64", 0.15, 1, "full"),
    "t_c/50 (default)": (2e5, 50, "f64", 0.15, 1, "full"),
    "k_n 6e4": (6e4, 50, "f64", 0.15, 1, "full"),
    "k_n 2e4": (2e4, 50, "f64", 0.15, 1, "full"),
    "fast: k_n 2e4, t_c/20": (2e4, 20, "f64", 0.15, 1, "full"),
    "f32": (2e5, 50, "f32", 0.15, 1, "full"),
    "fast, f32": (2e4, 20, "f32", 0.15, 1, "full"),
    "skin 0.3": (2e5, 50, "f64", 0.3, 1, "cost"),
    "fast, skin 0.3": (2e4, 20, "f64", 0.3, 1, "cost"),
    "fast, box x2": (2e4, 20, "f64", 0.15, 2, "box"),
}
SETTINGS_MONO = [(k,) + SETTING[k] for k in (
    "reference t_c/100", "replicate of reference", "t_c/10", "t_c/20", "t_c/30",
    "t_c/50 (default)", "k_n 6e4", "k_n 2e4", "fast: k_n 2e4, t_c/20", "f32", "skin 0.3",
    "fast, skin 0.3", "fast, box x2")]
SETTINGS_MIX = [(k,) + SETTING[k] for k in (
    "reference t_c/100", "replicate of reference", "t_c/50 (default)", "fast: k_n 2e4, t_c/20",
    "fast, f32", "fast, box x2")]
# the box comparison is made at the fast preset against the fast preset in the small box: the
# box effect does not depend on the time step, and the large box costs 4x per time unit
COMPARE_TO = {"fast, box x2": "fast: k_n 2e4, t_c/20"}


def make_config(a, k_n, spc, precision, skin):
    from taichi_chute.config import Config, Species
    cfg = Config()
    cfg.scene.box_x = cfg.scene.box_z = a.box
    cfg.scene.n_particles = a.n
    cfg.scene.seed = a.seed
    heavy = 1.0 if a.mono else 3.0
    cfg.scene.species = [Species("light", 1.0, 0.5), Species("heavy", heavy, 0.5)]
    cfg.contact.k_n = k_n
    cfg.time.steps_per_contact = spc
    cfg.engine.precision = precision
    cfg.engine.skin = skin
    cfg.engine.threads = 1
    return cfg


def count_below_base(positions, base_positions) -> int:
    """Particles whose centre is under the lowest base centre (the runner guard's criterion)."""
    return int((np.asarray(positions)[:, 1] < np.asarray(base_positions)[:, 1].min()).sum())


def prepare_child(a):
    """Settle, tilt and develop the flow with the fast preset; save the state."""
    from taichi_chute import Simulation
    sim = Simulation(make_config(a, 2e4, 20, "f64", 0.15))
    sim.settle(6.0)
    sim.tilt()
    t, ke = [], []
    while sim.flow_time < a.develop - 1e-9:
        sim.advance(1.0)
        t.append(sim.flow_time)
        ke.append(sim.kinetic_energy() / sim.n_particles)
    s = sim.state()
    lost = count_below_base(s["positions"], s["base_positions"])
    if lost:
        raise RuntimeError(f"{lost} particles fell through the base while preparing the start")
    np.savez(a.out, positions=s["positions"], velocities=s["velocities"], omegas=s["omegas"],
             species=s["species"])
    print(json.dumps({"t": t, "ke": ke}))


def chute_child(a):
    """One setting from the prepared state: relax, then block-averaged profiles."""
    from taichi_chute import Simulation
    from taichi_chute.reduce import StripReducer
    start = np.load(a.start)
    sim = Simulation(make_config(a, a.k_n, a.steps_per_contact, a.precision, a.skin))
    if not np.array_equal(sim.engine.get_state()["species"], start["species"]):
        raise RuntimeError("prepared state does not match this scene (species differ)")
    v = start["velocities"].copy()
    if a.perturb > 0:
        v += a.perturb * np.random.default_rng(a.perturb_seed).standard_normal(v.shape)
    sim.engine.set_theta(25.0)
    sim.engine.set_state(positions=start["positions"], velocities=v, omegas=start["omegas"])
    sim.phase, sim.flow_start_step = "flow", sim.step_count
    sim.step(1)  # compile before timing
    height = int(np.ceil(a.n * np.pi / 6 / (0.55 * a.box * a.box) + 3))
    red = StripReducer(sim.engine, height, 1.0, ["packing_fraction", "velocity"])
    sample = max(1, sim.steps_for(0.1))
    com, com_t, blocks, block_ke = [], [], [], []

    def record_com():
        s = sim.state()
        y = s["positions"][:, 1]
        com.append([float(y[s["species"] == k].mean()) for k in (0, 1)])
        com_t.append(sim.flow_time)

    record_com()
    span = a.relax + a.window if a.span == "full" else a.cost_span
    steps0, cpu0, wall0 = sim.step_count, time.process_time(), time.perf_counter()
    block_len = a.window / a.blocks
    next_block = a.relax + block_len
    ke_acc, ke_n = 0.0, 0
    while sim.flow_time < span - 1e-9:
        sim.step(sample)
        if sim.flow_time - com_t[-1] >= 1.0 - 1e-9:
            record_com()
        if a.span == "full" and sim.flow_time > a.relax + 1e-9:
            red.sample()
            ke_acc += sim.kinetic_energy() / sim.n_particles
            ke_n += 1
            if sim.flow_time >= next_block - 1e-9:
                w = red.window(a.box * a.box)
                phi = w["packing_fraction"]
                tot = phi.sum(1)
                blocks.append({"vx": np.nan_to_num(w["mixture_velocity_x"]).tolist(),
                               "phi": tot.tolist(),
                               "fL": np.where(tot > 0.05, phi[:, 0] / np.maximum(tot, 1e-12),
                                              np.nan).tolist()})
                block_ke.append(ke_acc / max(ke_n, 1))
                ke_acc, ke_n = 0.0, 0
                red.reset()
                next_block += block_len
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    steps = sim.step_count - steps0
    end = sim.state()
    lost_start = count_below_base(start["positions"], end["base_positions"])
    lost = count_below_base(end["positions"], end["base_positions"])
    print(json.dumps({"blocks": blocks, "block_ke": block_ke, "com": com, "com_t": com_t,
                      "dt": sim.dt, "steps": steps, "cpu_s": cpu, "wall_s": wall,
                      "cpu_s_per_particle_step": cpu / (steps * a.n),
                      "rebuild_interval": steps / max(sim.engine.rebuilds, 1),
                      "lost_particles_at_start": lost_start, "lost_particles_at_end": lost}))


def block_stats(ch):
    b = {k: np.array([blk[k] for blk in ch["blocks"]], float) for k in ("vx", "phi", "fL")}
    out = {}
    for k, arr in b.items():
        m = np.nanmean(arr, 0) if len(arr) else np.array([])
        se = np.nanstd(arr, 0, ddof=1) / np.sqrt(len(arr)) if len(arr) > 1 else m * np.nan
        out[k] = (m, se)
    return out


def compare(ch, ref):
    """Error, noise, bias and resolved-at-95 % for each profile; COM RMS difference."""
    from scipy.stats import chi2
    sa, sr = block_stats(ch), block_stats(ref)
    out = {}
    for k in ("vx", "phi", "fL"):
        (ma, ea), (mr, er) = sa[k], sr[k]
        m = min(len(ma), len(mr))
        ma, ea, mr, er = ma[:m], ea[:m], mr[:m], er[:m]
        # strips inside the flowing layer: both runs hold material there
        ok = np.isfinite(ma) & np.isfinite(mr) & np.isfinite(ea) & np.isfinite(er)
        if k != "phi":
            ok &= (np.asarray(sr["phi"][0][:m]) > 0.3)
        n = int(ok.sum())
        err = float(np.sqrt(np.mean((ma[ok] - mr[ok]) ** 2))) if n else float("nan")
        noise = float(np.sqrt(np.mean(ea[ok] ** 2 + er[ok] ** 2))) if n else float("nan")
        crit = float(chi2.ppf(0.95, n) / n) if n else float("nan")
        out[f"err_{k}"] = err
        out[f"noise_{k}"] = noise
        out[f"bias_{k}"] = float(np.sqrt(max(err ** 2 - noise ** 2, 0.0)))
        out[f"resolved_{k}"] = bool(err ** 2 > crit * noise ** 2)
        out[f"strips_{k}"] = n
    c, cr = np.asarray(ch["com"], float), np.asarray(ref["com"], float)
    m = min(len(c), len(cr))
    out["err_com"] = float(np.sqrt(np.mean((c[:m] - cr[:m]) ** 2)))
    return out


def study_rate():
    """Particle-steps/s of the study scene, Taichi f64, 2 threads (benchmarks/throughput.py)."""
    try:
        with open(os.path.join(RESULTS, "throughput.json")) as fh:
            rows = json.load(fh)["rows"]
        return next(r["particle_steps_per_s"] for r in rows
                    if r.get("code") == "taichi" and r.get("precision") == "f64"
                    and r.get("preset") != "fast")
    except (OSError, KeyError, StopIteration, ValueError):
        return None


def collision_child(a):
    """Restitution and contact time of a light-heavy head-on collision at this setting, against
    the analytic values (physics.restitution, physics.contact_time)."""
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


def ke_trend(t, ke):
    """Relative change of kinetic energy over the span, from a least-squares line."""
    t, ke = np.asarray(t, float), np.asarray(ke, float)
    if len(t) < 3:
        return float("nan")
    slope = np.polyfit(t - t.mean(), ke, 1)[0]
    return float(slope * (t[-1] - t[0]) / ke.mean())


def main():
    me = os.path.abspath(__file__)
    if "--child" in sys.argv:
        ap = argparse.ArgumentParser()
        ap.add_argument("--child")
        for k, t, d in (("box", float, 8.0), ("n", int, 700), ("seed", int, 1),
                        ("k_n", float, 2e5), ("steps_per_contact", float, 50.0),
                        ("precision", str, "f64"), ("skin", float, 0.15),
                        ("develop", float, 200.0), ("relax", float, 5.0),
                        ("window", float, 30.0), ("blocks", int, 6), ("perturb", float, 0.0),
                        ("perturb_seed", int, 12345),
                        ("span", str, "full"), ("cost_span", float, 3.0), ("out", str, ""),
                        ("start", str, "")):
            ap.add_argument("--" + k, type=t, default=d)
        ap.add_argument("--mono", action="store_true")
        a = ap.parse_args()
        child = {"prepare": prepare_child, "collision": collision_child}.get(a.child,
                                                                             chute_child)
        return child(a)
    ap = argparse.ArgumentParser()
    ap.add_argument("--box", type=float, default=8.0)
    ap.add_argument("--n", type=int, default=700)
    ap.add_argument("--develop", type=float, default=200.0)
    ap.add_argument("--relax", type=float, default=5.0)
    ap.add_argument("--window", type=float, default=30.0)
    ap.add_argument("--blocks", type=int, default=6)
    ap.add_argument("--mono", action="store_true")
    ap.add_argument("--only", default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--tag", default="", help="suffix of the result files (default: none)")
    ap.add_argument("--box-study", action="store_true",
                    help="only the box comparison: the fast preset at --box and at 2 x --box "
                         "(same depth), each from its own developed flow")
    ap.add_argument("--replicates", type=int, default=1,
                    help="replicates of the reference (perturbed start) for the noise floor")
    ap.add_argument("--merge-into", default=None, metavar="JSON",
                    help="add the rows run now to an earlier result JSON (same scene; the "
                         "reference must reproduce exactly) and rewrite its table")
    ap.add_argument("--rebuild", default=None, metavar="JSON",
                    help="rewrite the table and plot from a result JSON (rows whose run lost "
                         "particles through the base, and box rows, are dropped)")
    a = ap.parse_args()
    if a.rebuild:
        with open(a.rebuild) as fh:
            old = json.load(fh)
        for k, v in old["args"].items():
            if k not in ("rebuild", "tag"):
                setattr(a, k, v)
        tag = os.path.basename(a.rebuild)[len("speed_vs_error_steady"):-len(".json")]
        runs = old["runs"]
        keep = [r for r in old["rows"] if r["span"] != "box" and r["n"] == old["rows"][0]["n"]
                and not (runs[r["setting"]].get("lost_particles_at_start")
                         or runs[r["setting"]].get("lost_particles_at_end"))]
        dropped = [r["setting"] for r in old["rows"] if r not in keep]
        if dropped:
            print(f"dropped: {', '.join(dropped)}")
        develop = {float(k): v for k, v in old["develop"].items() if float(k) == 1.0}
        return write_outputs(a, tag, keep, {r["setting"]: runs[r["setting"]] for r in keep},
                             develop)
    if a.quick:
        a.n, a.box, a.develop, a.relax, a.window, a.blocks = 150, 5.0, 2.0, 0.5, 2.0, 4
    tag = ("_mono" if a.mono else "") + (f"_{a.tag}" if a.tag else "")
    settings = list(SETTINGS_MONO if a.mono else SETTINGS_MIX)
    k_rep = next(i for i, s_ in enumerate(settings) if s_[0] == "replicate of reference")
    settings[k_rep + 1:k_rep + 1] = [(f"replicate {k} of reference",) + settings[k_rep][1:]
                                     for k in range(2, a.replicates + 1)]
    if a.box_study:
        settings = [s for s in settings if s[6] == "box" or s[0] == COMPARE_TO["fast, box x2"]]
    else:
        settings = [s for s in settings if s[6] != "box"]
    only = None
    if a.only is not None:
        only = set(a.only.split(";")) | {"reference t_c/100"}
        if not a.merge_into:
            only.add("t_c/50 (default)")
        only |= {COMPARE_TO[k] for k in list(only) if k in COMPARE_TO}
    os.makedirs(CACHE, exist_ok=True)
    common = ["--mono"] if a.mono else []
    starts, develop = {}, {}
    for f in sorted({s[5] for s in settings}):
        box, n = a.box * f, int(a.n * f * f)
        path = os.path.join(CACHE, f"steady_start{tag}_box{box:g}_n{n}_dev{a.develop:g}.npz")
        res = run_child([me, "--child", "prepare", "--box", str(box), "--n", str(n),
                         "--develop", str(a.develop), "--out", path, *common], timeout=7200)
        half = len(res["t"]) // 2
        develop[f] = {**res, "ke_trend_last_half": ke_trend(res["t"][half:], res["ke"][half:])}
        starts[f] = path
        print(f"prepared box {box:g} ({n} particles): KE per particle {res['ke'][-1]:.3f}, "
              f"relative KE change over the last half of development "
              f"{develop[f]['ke_trend_last_half']:+.3f}", flush=True)
    runs, rows = {}, []
    for name, k_n, N, prec, skin, f, span in settings:
        if only is not None and name not in only:
            continue
        box, n = a.box * f, int(a.n * f * f)
        span = "full" if span == "box" else span
        coll = run_child([me, "--child", "collision", "--k_n", str(k_n),
                          "--steps_per_contact", str(N), "--precision", prec])
        args = [me, "--child", "chute", "--k_n", str(k_n), "--steps_per_contact", str(N),
                "--precision", prec, "--skin", str(skin), "--box", str(box), "--n", str(n),
                "--relax", str(a.relax), "--window", str(a.window), "--blocks", str(a.blocks),
                "--start", starts[f], "--span", span, *common]
        if name.startswith("replicate"):
            k = 1 if name == "replicate of reference" else int(name.split()[1])
            args += ["--perturb", "1e-6", "--perturb_seed", str(12344 + k)]
        t0 = time.perf_counter()
        ch = run_child(args, timeout=7200)
        runs[name] = ch
        rows.append({"setting": name, "k_n": k_n, "steps_per_contact": N, "precision": prec,
                     "skin": skin, "box": box, "n": n, "span": span,
                     **{f"collision_{k}": v for k, v in coll.items()},
                     "dt": ch["dt"], "cpu_s_per_particle_step": ch["cpu_s_per_particle_step"],
                     "rebuild_interval": ch["rebuild_interval"],
                     "scene_cpu_s_per_time_unit": n * ch["cpu_s_per_particle_step"] /
                     ch["dt"], "block_ke": ch["block_ke"],
                     "ke_trend_window": ke_trend(np.arange(len(ch["block_ke"])),
                                                 ch["block_ke"]) if ch["block_ke"] else None,
                     "child_wall_s": time.perf_counter() - t0})
        print(f"{name}: {1e9 * ch['cpu_s_per_particle_step']:.0f} ns CPU per particle-step, "
              f"dt {ch['dt']:.3g}, {ch['wall_s']:.0f} s wall", flush=True)
        if ch.get("lost_particles_at_end"):
            raise RuntimeError(f"{name}: {ch['lost_particles_at_end']} particles fell through "
                               "the base")
    if a.merge_into:
        with open(a.merge_into) as fh:
            old = json.load(fh)
        same = old["runs"]["reference t_c/100"]["blocks"] == runs["reference t_c/100"]["blocks"]
        if not same:
            raise RuntimeError("the reference did not reproduce the merged file's reference")
        names = [r["setting"] for r in rows if r["setting"] != "reference t_c/100"]
        rows = [r for r in old["rows"] if r["setting"] not in names] + [
            r for r in rows if r["setting"] != "reference t_c/100"]
        order = [s_[0] for s_ in settings]
        rows.sort(key=lambda r: order.index(r["setting"]) if r["setting"] in order else 99)
        runs = {**old["runs"], **runs}
        develop = {float(k): v for k, v in old["develop"].items()}
        tag = os.path.basename(a.merge_into)[len("speed_vs_error_steady"):-len(".json")]
    write_outputs(a, tag, rows, runs, develop)


def write_outputs(a, tag, rows, runs, develop):
    """Compare every measured setting with its reference; write the table, JSON and plot."""
    ref = runs.get("reference t_c/100")
    for r in rows:
        target = COMPARE_TO.get(r["setting"], "reference t_c/100")
        if r["span"] == "cost" or r["setting"] == target or target not in runs:
            continue
        r["compared_to"] = target
        r.update(compare(runs[r["setting"]], runs[target]))
    ref = ref or runs[rows[0]["setting"]]
    default = next((r for r in rows if r["setting"] == "t_c/50 (default)"), rows[0])
    # study scene (10 000 particles, 2 cores): the throughput benchmark's measured rate at the
    # default setting, times this setting's per-particle-step cost relative to the default's
    # (same scene size here: small scenes carry a per-step overhead that the study's does not)
    rate = study_rate()
    for r in rows:
        rel = r["cpu_s_per_particle_step"] / default["cpu_s_per_particle_step"]
        if r["n"] != default["n"]:
            rel = 1.0  # another scene size: its per-particle overhead is not comparable
        r["study_wall_s_per_time_unit"] = (STUDY_N / rate) * rel / r["dt"] if rate else None
    mix = "monodisperse (two tags)" if a.mono else "rho = 3, 50/50"
    ref_stats = block_stats(ref)
    reps = [r for r in rows if r["setting"].startswith("replicate") and "err_vx" in r]
    rep = None
    if reps:
        # noise floor: RMS over the replicates of their error against the reference
        rep = {f"err_{k}": float(np.sqrt(np.mean([r[f"err_{k}"] ** 2 for r in reps])))
               for k in ("vx", "phi", "fL", "com")}
        rep["n"] = len(reps)
        rep["range"] = {k: (min(r[f"err_{k}"] for r in reps), max(r[f"err_{k}"] for r in reps))
                        for k in ("vx", "phi", "fL", "com")}
    lines = [
        "# Speed against error from a common developed flow\n",
        f"Chute: {a.n} particles, {a.box:g}d x {a.box:g}d, {mix}, 25 degrees. Start: settle 6, "
        f"tilt, {a.develop:g} t.u. of flow with the fast preset (relative KE change over the "
        f"last half of that development: " + ", ".join(
            f"box {a.box * f:g}: {d['ke_trend_last_half']:+.3f}" for f, d in develop.items()) +
        f"). Each setting: relax {a.relax:g}, then profiles over {a.window:g} t.u. in "
        f"{a.blocks} blocks. Error = RMS over strips of the profile difference (strips with "
        f"phi > 0.3 for v_x and f_L); noise = RMS of the combined block standard errors; "
        f"**bold** = resolved at 95 % (error^2/noise^2 above the chi-square point); bias = "
        f"sqrt(error^2 - noise^2). Reference surface v_x = "
        f"{float(np.nanmax(ref_stats['vx'][0])):.3g}. Cost: CPU time per particle-step on one "
        f"thread (process time, so it holds on a shared machine) and CPU s per time unit of "
        f"this scene (speed-up is against the default on the same scene); study wall s per "
        f"t.u. = 10 000 particles on 2 cores at the throughput benchmark's measured default "
        f"rate ({(rate or float('nan')) / 1e6:.2f} M p-steps/s), scaled by this setting's "
        f"per-particle cost relative to the default and by its dt. The box comparison is "
        f"against the fast preset in the small box.\n" + ("" if rep is None else (
            f"\n{rep['n']} replicate(s) of the reference (same physics, velocities perturbed by "
            f"1e-6, each with its own random perturbation) give the run-to-run noise directly "
            f"(RMS over replicates, range in brackets): v_x {rep['err_vx']:.3f} "
            f"[{rep['range']['vx'][0]:.3f}-{rep['range']['vx'][1]:.3f}], phi "
            f"{rep['err_phi']:.4f} [{rep['range']['phi'][0]:.4f}-{rep['range']['phi'][1]:.4f}], "
            f"f_L {rep['err_fL']:.4f} [{rep['range']['fL'][0]:.4f}-"
            f"{rep['range']['fL'][1]:.4f}], COM {rep['err_com']:.3f} d. Block "
            f"standard errors miss fluctuations slower than a block (the kinetic energy drifts by "
            f"up to the last column's amount within a window, and the whole profile moves with "
            f"it), so **bold** needs both: chi-square-resolved against the block noise and more "
            f"than twice the replicates' RMS error.\n")),
        "| setting | dt | ns CPU / p-step | scene CPU s per t.u. | speed-up vs default | "
        "study wall s per t.u. | "
        "collision e err | t_c err | v_x err (noise) | v_x bias | phi err (noise) | "
        "f_L err (noise) | COM RMS [d] | KE change in window |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    # The replicate (same physics, velocities perturbed by 1e-6) measures the run-to-run noise
    # directly. Block errors miss fluctuations slower than a block (the whole profile moves with
    # the kinetic energy, so strips are not independent either): a difference is marked only
    # when it is resolved against the block noise AND exceeds twice the replicate's error.

    def resolved(r, k):
        if not r.get(f"resolved_{k}"):
            return False
        return (rep is None or r["setting"].startswith("replicate")
                or r[f"err_{k}"] > 2.0 * rep[f"err_{k}"])

    def cell(r, k, fmt):
        if f"err_{k}" not in r:
            return ""
        s = f"{r[f'err_{k}']:{fmt}} ({r[f'noise_{k}']:{fmt}})"
        return f"**{s}**" if resolved(r, k) else s

    for r in rows:
        sp = default["scene_cpu_s_per_time_unit"] / r["scene_cpu_s_per_time_unit"]
        sw = r["study_wall_s_per_time_unit"]
        sw = "" if sw is None else f"{sw:.0f}"
        ket = "" if r["ke_trend_window"] is None else f"{r['ke_trend_window']:+.3f}"
        lines.append(
            f"| {r['setting']} | {r['dt']:.3g} | {1e9 * r['cpu_s_per_particle_step']:.0f} | "
            f"{r['scene_cpu_s_per_time_unit']:.3g} | {sp:.2f} | {sw} | "
            f"{r['collision_e_rel_err']:.1e} | {r['collision_tc_rel_err']:.1e} | "
            f"{cell(r, 'vx', '.3f')} | {r.get('bias_vx', float('nan')):.3f} | "
            f"{cell(r, 'phi', '.4f')} | {cell(r, 'fL', '.4f')} | "
            f"{r.get('err_com', float('nan')):.3f} | {ket} |")
    md = "\n".join(lines)
    print(md)
    with open(os.path.join(RESULTS, f"speed_vs_error_steady{tag}.md"), "w") as fh:
        fh.write(md + "\n")
    save_json(f"speed_vs_error_steady{tag}.json", {
        "args": vars(a), "develop": {str(k): v for k, v in develop.items()}, "rows": rows,
        "runs": runs})
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 3, figsize=(14, 4))
        for k, (key, lab) in enumerate((("vx", "v_x"), ("phi", "phi"), ("fL", "f_L"))):
            for r in rows:
                if f"err_{key}" not in r:
                    continue
                x = r["scene_cpu_s_per_time_unit"]
                ax[k].errorbar(x, r[f"err_{key}"], yerr=r[f"noise_{key}"], fmt="o", capsize=3)
                ax[k].annotate(r["setting"], (x, r[f"err_{key}"]), fontsize=7)
            ax[k].set_xscale("log")
            ax[k].set_xlabel("CPU s per time unit (this scene, one thread)")
            ax[k].set_ylabel(f"{lab} RMS error (bar: noise)")
        fig.tight_layout()
        fig.savefig(os.path.join(RESULTS, f"speed_vs_error_steady{tag}.png"), dpi=120)
    except Exception as exc:
        print(f"plot skipped: {exc}")


if __name__ == "__main__":
    main()
