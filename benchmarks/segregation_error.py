"""Speed against error on what the study reports: segregation rate, D, S_D, steady profiles.

The scene is the study's depth in a 10 d x 10 d box (2500 particles, H ~ 24 d), rho = 3, f_L = 0.5,
theta = 25, mixed start, 600 time units after the tilt; every setting has three replicates
(seeds 101-103: each its own base, lattice velocities and so its own flow), so the replicate spread
is the noise floor that a cheaper setting's error is judged against. The runs are those of
``runs/sweeps/segregation_error.toml`` (the reference, stiff k_n = 2e5 at dt = t_c/50, first).

Three steps, each picking up where it stopped:

``python benchmarks/segregation_error.py run``
    runs the sweep (two runs at a time, one thread each, checkpointed; finished runs are
    skipped, interrupted ones resume). Hours: start it in the background.
``python benchmarks/segregation_error.py cost``
    CPU seconds per time unit of every setting, measured side by side in this one invocation:
    each setting continues from the final checkpoint of its first finished replicate (a
    developed flow of its own contact law) for ``--span`` time units, ``--repeats`` times in
    fresh single-thread processes; process CPU time, not wall time, so it holds on a shared
    machine. Settings already measured are kept unless ``--force``. ``--from-state RUN`` starts
    every setting from RUN's final flow instead (same seed and base, springs reset, ``--warmup``
    time units to relax to the setting's contacts), for runs whose checkpoints are gone.
``python benchmarks/segregation_error.py analyse``
    per run: centre-of-mass histories y_com,L(t), y_com,H(t); the segregation rate
    d(y_com,L - y_com,H)/dt (least squares over 20 <= t <= 600, i.e. after the dilation at the
    tilt); D_avg from the mean-square displacement (lags <= 1, particle-count-weighted over
    strips with phi > 0.3 and windows t >= 100); S_D pooled over the run (linear law through the
    origin, windows 20 <= t <= 600, bins of 0.02, no diffusional correction); the mixture v_x
    and packing fraction profiles of the last 100 time units; the depth-averaged velocity; the
    stiffness number kappa = k_n/(P d) with P = sigma_yy of the lowest strip; the mean v_x of all
    particles over the last 100 time units. The LAMMPS peer's runs
    (``benchmarks/lammps_segregation.py``: the reference set, same scenes, own output) give the
    centre-of-mass histories, the segregation rate and the mean v_x. Per setting: the
    replicate mean and spread, the difference from the reference and whether it lies within the
    reference's replicate spread. Writes ``benchmarks/results/segregation_error.{json,md,png}``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SWEEP = os.path.join(REPO, "runs", "sweeps", "segregation_error.toml")
OUT = os.path.join(HERE, "results")
COST_JSON = os.path.join(OUT, "segregation_error_cost.json")
REFERENCE = "ref"

# name prefix -> (label, effective k_n, steps per contact, material kept)
SETTINGS = {
    "ref": ("stiff reference: k_n 2e5, t_c/50", 2e5, 50, True),
    "stiff_tc20": ("stiff, t_c/20", 2e5, 20, True),
    # the same in the study's own box (10 000 particles in 20 d x 20 d, the same depth)
    "stiff_tc20_box20": ("stiff, t_c/20, 20 d x 20 d box", 2e5, 20, True),
    "soft2_tc20": ("softened 2x (k_n 1e5), material kept, t_c/20", 1e5, 20, True),
    "soft4_tc20": ("softened 4x (k_n 5e4), material kept, t_c/20", 5e4, 20, True),
    "soft10_tc20": ("softened 10x (k_n 2e4), material kept, t_c/20", 2e4, 20, True),
    "oldfast": ("first fast preset: k_n 2e4 at gamma_n 50 (restitution lowered), t_c/20",
                2e4, 20, False),
    # the reference with LAMMPS's tangential spring update (contact.tangential_history)
    # (a diagnostic of the peer comparison, not a candidate preset)
    "ref_project": ("stiff reference, LAMMPS's spring projection", 2e5, 50, False),
    # the reference set run by the peer engine (benchmarks/lammps_segregation.py)
    "lammps_ref": ("LAMMPS gran/hooke/history, reference set", 2e5, 50, True),
}
SEP_WINDOW = (20.0, 600.0)     # segregation rate and S_D: after the dilation at the tilt
D_START = 100.0                # D_avg: developed flow only
PROFILE_SPAN = 100.0           # last-window profiles: the final 100 time units
BULK_PHI = 0.3                 # strips counted as the dense layer
REPLICATES = 3                 # seeds per setting in the sweep file


def _setting_of(run_name: str):
    for key in sorted(SETTINGS, key=len, reverse=True):
        if run_name.startswith(key + "_s"):
            return key
    return None


def _default_root():
    return os.path.join(REPO, "results", "segregation_error")


# --------------------------------------------------------------------------------------- run
def cmd_run(args) -> int:
    cmd = [sys.executable, "-m", "taichi_chute.sweep", SWEEP, "--workers", str(args.workers),
           "--threads-per-run", "1", "--quiet"]
    if args.root:
        cmd += ["--root", args.root]
    print(" ".join(cmd), flush=True)
    return subprocess.call(cmd, cwd=REPO)


# -------------------------------------------------------------------------------------- cost
_COST_CHILD = r"""
import json, sys, time
from taichi_chute import io as tio
from taichi_chute.config import load_config
from taichi_chute.simulation import Simulation
run_dir, span, skin, state, warmup = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4], float(sys.argv[5])
over = ["engine.threads=1", "engine.arch=cpu"] + ([f"engine.skin={skin}"] if skin else [])
if state:
    # another run's developed flow: its seed, so that the base under it is the same
    over.append("scene.seed=" + str(load_config(state + "/config.toml").scene.seed))
cfg = load_config(run_dir + "/config.toml", over)
sim = Simulation(cfg)
if state:
    arrays, meta = tio.read_checkpoint(state + "/checkpoint.npz")
    sim.engine.set_theta(cfg.scene.theta)
    sim.engine.set_state(positions=arrays["positions"], velocities=arrays["velocities"],
                         omegas=arrays["omegas"])   # springs start unloaded
    sim.advance(warmup)                 # the flow relaxes to this setting's contacts
else:
    arrays, meta = tio.read_checkpoint(run_dir + "/checkpoint.npz")
    sim.restore(arrays, meta["simulation"])
    if skin:
        sim.engine.rebuild()            # the checkpoint's list was built with its own skin
sim.advance(0.02)                       # compiles the step outside the timed span
r0, c0, w0 = sim.engine.rebuilds, time.process_time(), time.perf_counter()
sim.advance(span)
c1, w1 = time.process_time(), time.perf_counter()
steps = sim.steps_for(span)
print(json.dumps({"cpu_s_per_time_unit": (c1 - c0) / span, "wall_s_per_time_unit": (w1 - w0) / span,
                  "steps_per_time_unit": steps / span, "dt": sim.dt, "n": sim.n_particles,
                  "particle_steps_per_cpu_s": steps * sim.n_particles / (c1 - c0),
                  "steps_per_rebuild": steps / max(sim.engine.rebuilds - r0, 1)}))
"""


def _runs_by_setting(root):
    out = {}
    if not os.path.isdir(root):
        return out
    for name in sorted(os.listdir(root)):
        key = _setting_of(name)
        d = os.path.join(root, name)
        if key is None or not os.path.isfile(os.path.join(d, "status.json")):
            continue
        with open(os.path.join(d, "status.json")) as fh:
            st = json.load(fh)
        if st.get("state") == "finished":
            out.setdefault(key, []).append(d)
    return out


def _load_json(path, default):
    try:
        with open(path) as fh:
            return json.load(fh)
    except FileNotFoundError:
        return default


def _write_json(path, obj):
    from taichi_chute.io import write_text_atomic
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def _commit() -> str:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                         text=True)
    return out.stdout.strip() or "unknown"


def cmd_cost(args) -> int:
    root = args.root or _default_root()
    runs = _runs_by_setting(root)
    done = _load_json(COST_JSON, {"settings": {}})
    todo = [k for k in SETTINGS if k in runs and (args.force or k not in done["settings"])]
    state = os.path.abspath(args.from_state) if args.from_state else ""
    if state and not os.path.isfile(os.path.join(state, "checkpoint.npz")):
        print(f"cost: --from-state {args.from_state} has no checkpoint.npz", file=sys.stderr)
        return 2
    if not state:
        todo = [k for k in todo if os.path.isfile(os.path.join(runs[k][0], "checkpoint.npz"))]
    if not todo:
        print("cost: nothing to measure (no finished run with a checkpoint, or all measured)")
        return 0
    samples = {k: [] for k in todo}
    # interleaved repeats: a slow spell of the machine hits every setting alike
    for rep in range(args.repeats):
        for k in todo:
            out = subprocess.run([sys.executable, "-c", _COST_CHILD, runs[k][0], str(args.span),
                                  "" if args.skin is None else repr(args.skin), state,
                                  str(args.warmup)],
                                 cwd=REPO, capture_output=True, text=True,
                                 env=dict(os.environ, OMP_NUM_THREADS="1"))
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                return 1
            samples[k].append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"cost {k} repeat {rep + 1}: {samples[k][-1]['cpu_s_per_time_unit']:.2f} "
                  "CPU s per time unit", flush=True)
    for k, s in samples.items():
        cpu = [x["cpu_s_per_time_unit"] for x in s]
        done["settings"][k] = {
            "cpu_s_per_time_unit": float(np.median(cpu)), "repeats": len(cpu),
            "cpu_s_per_time_unit_all": cpu, "span": args.span, "from_run": os.path.basename(runs[k][0]),
            "engine_skin": args.skin if args.skin is not None else "the run's",
            "from_state": (f"{os.path.basename(state)} (its final flow, springs reset, "
                           f"{args.warmup} time units to relax)") if state else "its own run's",
            "engine_commit": _commit(),
            **{f: s[0][f] for f in ("steps_per_time_unit", "dt", "n")},
            "steps_per_rebuild": float(np.median([x["steps_per_rebuild"] for x in s])),
            "particle_steps_per_cpu_s": float(np.median([x["particle_steps_per_cpu_s"] for x in s]))}
    done["note"] = ("CPU seconds (process time, one thread) per simulated time unit, from each "
                    "setting's developed flow; medians of interleaved repeats")
    _write_json(COST_JSON, done)
    print(f"wrote {COST_JSON}")
    return 0


# ----------------------------------------------------------------------------------- analyse
def run_metrics(path):
    """Everything the benchmark compares, from one run's Dataset."""
    import xarray as xr
    from analysis import diffusivity, fits, profiles, segregation

    ds = xr.load_dataset(os.path.join(path, "profiles.nc"))
    light, heavy = [str(s) for s in ds.species.values[:2]]
    t = ds.time.values
    com = ds.center_of_mass_y
    sep = (com.sel(species=light) - com.sel(species=heavy)).values
    m = (t >= SEP_WINDOW[0]) & (t <= SEP_WINDOW[1])
    rate, intercept = np.polyfit(t[m], sep[m], 1)
    phi = profiles.total_packing_fraction(ds)
    # D_avg over the dense layer of the developed flow
    D = diffusivity.diffusivity_from_msd(ds, max_lag=1.0)
    if "species" in D.dims:
        D = D.mean("species")
    count = ds.particle_count.sum("species")
    ok = (phi > BULK_PHI) & (ds.time >= D_START) & np.isfinite(D)
    D_avg = float((D * count).where(ok).sum() / count.where(ok).sum())
    # S_D pooled over the run
    win = segregation.select_window(ds, *SEP_WINDOW)
    samples = segregation.scaled_segregation_samples(win, diffusion_correction=False,
                                                     run=os.path.basename(path))
    binned = segregation.bin_by_concentration(samples, width=0.02)
    fit = fits.fit_segregation_length(binned)
    S = {s: float(fit.segregation_length.sel(species=s)) for s in (light, heavy)}
    # late profiles
    late = ds.sel(time=slice(t.max() - PROFILE_SPAN, None))
    vx = late.mixture_velocity_x.mean("time")
    phi_late = profiles.total_packing_fraction(late).mean("time")
    dense = phi_late > BULK_PHI
    flux_v = float((phi_late * vx).where(dense).sum() / phi_late.where(dense).sum())
    # volume-weighted mean v_x of every particle (equal spheres: the plain particle mean, which
    # is what the LAMMPS peer samples)
    phi_s = late.packing_fraction
    mean_vx = float((phi_s * late.velocity_x).sum() / phi_s.sum())
    cfg_kn = None
    try:
        from taichi_chute.config import config_from_toml, pair_tables
        cfg = config_from_toml(ds.attrs["config"])
        cfg_kn = pair_tables(cfg).k_n
    except Exception:  # noqa: BLE001 - an older or foreign Dataset: kappa left out
        pass
    P_base = float(late.stress_yy.isel(y=0).mean()) if "stress_yy" in late else float("nan")
    with open(os.path.join(path, "status.json")) as fh:
        st = json.load(fh)
    return {
        "run": os.path.basename(path),
        "time": t.tolist(),
        "com_light": com.sel(species=light).values.tolist(),
        "com_heavy": com.sel(species=heavy).values.tolist(),
        "segregation_rate": float(rate),
        "separation_final": float(np.mean(sep[t >= t.max() - PROFILE_SPAN])),
        "diffusivity_avg": D_avg,
        "segregation_length_light": S[light],
        "segregation_length_heavy": S[heavy],
        "segregation_length_mean": 0.5 * (abs(S[light]) + abs(S[heavy])),
        "depth_averaged_velocity": flux_v,
        "mean_velocity_x": mean_vx,
        "surface_velocity": float(vx.where(dense).max()),
        "y": ds.y.values.tolist(),
        "velocity_profile": vx.values.tolist(),
        "packing_profile": phi_late.values.tolist(),
        "base_pressure": P_base,
        "stiffness_number": (cfg_kn / P_base) if cfg_kn and P_base > 0 else None,
        "wall_time": st.get("wall_time"),
        "steps": st.get("steps"),
        "steps_per_rebuild": st.get("steps_per_rebuild"),
    }


def lammps_metrics(path):
    """The subset of :func:`run_metrics` that the LAMMPS peer's output gives."""
    sys.path.insert(0, REPO)
    from benchmarks.lammps_segregation import read_com

    c = read_com(path)
    t = np.array(c["time"])
    light, heavy = [k[4:] for k in c if k.startswith("com_")][:2]
    sep = np.array(c["com_" + light]) - np.array(c["com_" + heavy])
    m = (t >= SEP_WINDOW[0]) & (t <= SEP_WINDOW[1])
    rate = float(np.polyfit(t[m], sep[m], 1)[0]) if m.sum() >= 2 else None
    late = t >= t.max() - PROFILE_SPAN
    with open(os.path.join(path, "status.json")) as fh:
        st = json.load(fh)
    none = {k: None for k in ("diffusivity_avg", "segregation_length_light",
                              "segregation_length_heavy", "segregation_length_mean",
                              "depth_averaged_velocity", "surface_velocity", "base_pressure",
                              "stiffness_number")}
    return {"run": os.path.basename(path), "time": t.tolist(),
            "com_light": c["com_" + light], "com_heavy": c["com_" + heavy],
            "segregation_rate": rate, "separation_final": float(sep[late].mean()),
            "mean_velocity_x": float(np.mean(np.array(c["mean_velocity_x"])[late])),
            **none, "y": [], "velocity_profile": [], "packing_profile": [],
            "wall_time": st.get("wall_time"), "steps": st.get("flow_steps"),
            "steps_per_rebuild": None, "engine": "lammps", "cores": st.get("cores"),
            "lammps_version": st.get("lammps_version")}


SCALARS = ("segregation_rate", "separation_final", "diffusivity_avg", "segregation_length_mean",
           "depth_averaged_velocity", "mean_velocity_x", "surface_velocity", "stiffness_number")
# the study's reported quantities: the preset is judged on these
JUDGED = ("segregation_rate", "diffusivity_avg", "segregation_length_mean")
TARGET_SPEEDUP = 5.0


def _stats(values):
    v = np.array([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else None,
            "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def _profile_rms(a, b, mask):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = min(len(a), len(b), len(mask))
    m = np.asarray(mask[:n]) & np.isfinite(a[:n]) & np.isfinite(b[:n])
    return float(np.sqrt(np.mean((a[:n][m] - b[:n][m]) ** 2))) if m.any() else None


def summarise(per_setting, cost):
    ref_runs = per_setting.get(REFERENCE, [])
    ref = {k: _stats([r[k] for r in ref_runs]) for k in SCALARS} if ref_runs else {}
    # reference mean profiles and their replicate floor (each replicate against the others' mean)
    ref_prof, floor = {}, {}
    if ref_runs:
        ny = min(len(r["y"]) for r in ref_runs)
        for p in ("velocity_profile", "packing_profile"):
            arr = np.array([r[p][:ny] for r in ref_runs], float)
            ref_prof[p] = np.nanmean(arr, axis=0)
        mask = ref_prof["packing_profile"] > BULK_PHI
        for p in ("velocity_profile", "packing_profile"):
            arr = np.array([r[p][:ny] for r in ref_runs], float)
            loo = [_profile_rms(arr[i], np.nanmean(np.delete(arr, i, 0), axis=0), mask)
                   for i in range(len(arr))] if len(arr) > 1 else []
            floor[p] = float(np.median(loo)) if loo else None
    ref_cost = cost.get(REFERENCE, {}).get("cpu_s_per_time_unit")
    rows = {}
    for key, runs in per_setting.items():
        row = {"label": SETTINGS[key][0], "k_n_effective": SETTINGS[key][1],
               "steps_per_contact": SETTINGS[key][2], "material_kept": SETTINGS[key][3],
               "replicates": len(runs), "runs": [r["run"] for r in runs]}
        for k in SCALARS:
            s = _stats([r[k] for r in runs])
            row[k] = s
            if s and ref.get(k) and key != REFERENCE:
                rs = ref[k]
                diff = s["mean"] - rs["mean"]
                row[k]["relative_difference"] = diff / rs["mean"] if rs["mean"] else None
                se = math.sqrt((rs["std"] or 0) ** 2 / rs["n"] + (s["std"] or 0) ** 2 / s["n"])
                row[k]["z"] = diff / se if se > 0 else None
                row[k]["within_reference_spread"] = (
                    abs(diff) <= rs["std"] if rs["std"] is not None else None)
        if ref_prof and key == REFERENCE:
            # the reference against itself is no error: show its replicate floor instead
            for p in ("velocity_profile", "packing_profile"):
                row[p + "_rms_error"] = None
                row[p + "_replicate_floor"] = floor.get(p)
        elif ref_prof and all(r["y"] for r in runs):
            ny = min(len(ref_prof["packing_profile"]), *(len(r["y"]) for r in runs))
            mask = ref_prof["packing_profile"][:ny] > BULK_PHI
            for p in ("velocity_profile", "packing_profile"):
                mean = np.nanmean(np.array([r[p][:ny] for r in runs], float), axis=0)
                row[p + "_rms_error"] = _profile_rms(mean, ref_prof[p][:ny], mask)
                row[p + "_replicate_floor"] = floor.get(p)
        c = cost.get(key)
        if c:
            row["cpu_s_per_time_unit"] = c["cpu_s_per_time_unit"]
            row["cost_repeats"] = c["repeats"]
            row["speedup"] = ref_cost / c["cpu_s_per_time_unit"] if ref_cost else None
        if key != REFERENCE and ref:
            judged = [row[k].get("within_reference_spread") if row.get(k) else None
                      for k in JUDGED]
            row["within_spread_on_judged"] = (all(judged) if None not in judged else None)
        rows[key] = row
    return rows


def _md(rows, floor_note):
    def cell(stat, fmt="{:.4g}"):
        if not stat:
            return "-"
        s = fmt.format(stat["mean"])
        if stat.get("std") is not None:
            s += " ± " + fmt.format(stat["std"])
        if stat.get("relative_difference") is not None:
            s += f" ({100 * stat['relative_difference']:+.0f} %"
            w = stat.get("within_reference_spread")
            s += (", reference spread n/a)" if w is None else ", in spread)" if w else ", OUT)")
        return s

    head = ("| setting | reps | CPU s / t.u. | speed-up | seg. rate d(Δy)/dt | D_avg | S_D (mean) "
            "| mean v_x | v_x profile RMS | phi profile RMS | kappa |")
    lines = [head, "|" + "---|" * 11]
    for key in SETTINGS:
        r = rows.get(key)
        if not r:
            lines.append(f"| {SETTINGS[key][0]} | 0 | not run yet | | | | | | | | |")
            continue
        cost = f"{r['cpu_s_per_time_unit']:.1f}" if r.get("cpu_s_per_time_unit") else "-"
        sp = f"{r['speedup']:.1f}x" if r.get("speedup") else "-"
        vp = r.get("velocity_profile_rms_error")
        pp = r.get("packing_profile_rms_error")
        if key == REFERENCE:
            vp, pp = r.get("velocity_profile_replicate_floor"), r.get("packing_profile_replicate_floor")
        lines.append(
            f"| {r['label']} | {r['replicates']} | {cost} | {sp} | {cell(r['segregation_rate'])} "
            f"| {cell(r['diffusivity_avg'])} | {cell(r['segregation_length_mean'])} "
            f"| {cell(r['mean_velocity_x'], '{:.3g}')} "
            f"| {'-' if vp is None else f'{vp:.3f}'} | {'-' if pp is None else f'{pp:.4f}'} "
            f"| {cell(r['stiffness_number'], '{:.0f}')} |")
    lines += ["", floor_note]
    return "\n".join(lines) + "\n"


def _plot(per_setting, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for i, (key, runs) in enumerate((k, per_setting[k]) for k in SETTINGS if k in per_setting):
        color = f"C{i}"
        n = min(len(r["time"]) for r in runs)
        t = np.array(runs[0]["time"][:n])
        for ax, f in zip(axes, (lambda r: r["com_light"], lambda r: r["com_heavy"],
                                lambda r: np.subtract(r["com_light"], r["com_heavy"]))):
            arr = np.array([np.asarray(f(r))[:n] for r in runs], float)
            ax.plot(t, arr.mean(0), color=color, label=f"{SETTINGS[key][0]} ({len(runs)})")
            if len(runs) > 1:
                ax.fill_between(t, arr.min(0), arr.max(0), color=color, alpha=0.2, lw=0)
    for ax, yl in zip(axes, ("y_com, light (d)", "y_com, heavy (d)",
                             "y_com,L - y_com,H (d)")):
        ax.set_xlabel("t since tilt (sqrt(d/g))")
        ax.set_ylabel(yl)
    axes[2].legend(fontsize=7)
    fig.suptitle("rho = 3, f_L = 0.5, theta = 25, 2500 particles in 10 d x 10 d (H ~ 24 d): "
                 "replicate mean, band = replicate range")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cost_origin(cost) -> str:
    origins = {c.get("from_state", "its own run's") for c in cost.values()}
    if origins == {"its own run's"}:
        return "from each setting's developed flow"
    return "every setting from " + "; ".join(sorted(o for o in origins if o != "its own run's"))


def _verdict(rows) -> str:
    """The target: a material-keeping setting >= TARGET_SPEEDUP cheaper than the reference with
    every judged quantity within the reference's replicate spread; else the cheapest one that
    is within it."""
    readable = {"segregation_rate": "segregation rate", "diffusivity_avg": "D_avg",
                "segregation_length_mean": "S_D"}
    names = ", ".join(readable.get(k, k) for k in JUDGED)
    ref = rows.get(REFERENCE)
    if not ref or ref["replicates"] < 2:
        return f"Target not judged yet: the reference has {ref['replicates'] if ref else 0} replicate(s)."
    # a preset must keep the material: the first fast preset is a comparison, not a candidate
    cands = [(k, r) for k, r in rows.items()
             if k not in (REFERENCE, "lammps_ref") and SETTINGS[k][3]]
    ok = [(k, r) for k, r in cands if r.get("within_spread_on_judged") and r.get("speedup")]
    ok.sort(key=lambda kr: -kr[1]["speedup"])
    fast = [(k, r) for k, r in ok if r["speedup"] >= TARGET_SPEEDUP]
    if fast:
        k, r = fast[0]
        return (f"**Target met** by {r['label']} ({r['speedup']:.1f}x cheaper; {names} within "
                f"the reference's replicate spread).")
    if ok:
        k, r = ok[0]
        return (f"**Target not met:** no setting >= {TARGET_SPEEDUP:g}x cheaper has {names} within "
                f"the reference's replicate spread; the cheapest that has: {r['label']} "
                f"({r['speedup']:.1f}x).")
    return (f"**Target not met:** no setting measured so far has {names} within the reference's "
            "replicate spread.")


def _peer_verdict(rows, quantities=("segregation_rate", "mean_velocity_x")) -> str:
    """Do the two engines agree within their replicate spreads? The difference of the means
    against its standard error from both engines' replicate spreads, sqrt(s1^2/n1 + s2^2/n2):
    agreement within 2 of them."""
    ref, peer = rows.get(REFERENCE) or {}, rows.get("lammps_ref") or {}
    if (peer.get("replicates") or 0) < 2 or (ref.get("replicates") or 0) < 2:
        return ("Peer engine not judged yet: LAMMPS has "
                f"{peer.get('replicates') or 0} replicate(s) (two or more needed for its spread).")
    parts = []
    for q in quantities:
        a, b = ref.get(q) or {}, peer.get(q) or {}
        if not a or not b:
            continue
        se = math.sqrt(a["std"] ** 2 / a["n"] + b["std"] ** 2 / b["n"])
        d = b["mean"] - a["mean"]
        z = d / se if se > 0 else float("inf")
        parts.append(f"{q.replace('_', ' ')} {100 * d / a['mean']:+.1f} % "
                     f"({abs(z):.1f} standard errors of the difference: "
                     f"{'agree' if abs(z) <= 2 else 'DIFFER'})")
    return (f"Peer engine (LAMMPS, {peer['replicates']} seeds, against the reference's "
            f"{ref['replicates']}): " + "; ".join(parts) + ".")


def cmd_analyse(args) -> int:
    import warnings
    warnings.filterwarnings("ignore", "Mean of empty slice", RuntimeWarning)
    root = args.root or _default_root()
    runs = _runs_by_setting(root)
    if not runs:
        print(f"analyse: no finished runs under {root}", file=sys.stderr)
        return 1
    per = {k: [run_metrics(p) for p in paths] for k, paths in runs.items()}
    lroot = args.lammps_root or os.path.join(REPO, "results", "segregation_error_lammps")
    lruns = _runs_by_setting(lroot).get("lammps_ref", [])
    if lruns:
        per["lammps_ref"] = [lammps_metrics(p) for p in lruns]
    cost = _load_json(COST_JSON, {"settings": {}})["settings"]
    rows = summarise(per, cost)
    ref = rows.get(REFERENCE)
    floor_note = (
        "Values: replicate mean ± standard deviation over seeds; (x %) = difference from the "
        "reference mean, 'in spread' when it is within one reference replicate standard "
        "deviation ('reference spread n/a' while the reference has one replicate). Profile "
        "RMS: the setting's mean last-100-t.u. profile against the "
        "reference's, over strips with phi > 0.3; in the reference row, its noise floor: each "
        "replicate against the mean of the others"
        + (f" (v_x {ref['velocity_profile_replicate_floor']:.3f}, phi "
           f"{ref['packing_profile_replicate_floor']:.4f})." if ref and
           ref.get("velocity_profile_replicate_floor") is not None else ".")
        + " CPU s / t.u.: one thread, process time, " + _cost_origin(cost) + ".")
    result = {"scene": "rho 3, f_L 0.5, theta 25, 2500 particles, 10 d x 10 d, H ~ 24 d, "
                       "mixed start, 600 t.u. after the tilt",
              "root": os.path.relpath(root, REPO), "settings": rows,
              "runs": {k: [{m: r[m] for m in r if m not in ("time", "com_light", "com_heavy")}
                           for r in v] for k, v in per.items()},
              "definitions": __doc__.split("``python benchmarks/segregation_error.py analyse``")[1]
              .strip()}
    os.makedirs(OUT, exist_ok=True)
    result["verdict"] = verdict = _verdict(rows)
    result["peer_verdict"] = peer = _peer_verdict(rows)
    md = _md(rows, floor_note) + "\n" + verdict + "\n\n" + peer + "\n"
    from taichi_chute.io import write_text_atomic
    n_taichi = sum(len(v) for k, v in per.items() if k != "lammps_ref")
    n_planned = REPLICATES * (len(SETTINGS) - 1)
    n_lammps = len(per.get("lammps_ref", []))
    status = ""
    if n_taichi < n_planned or n_lammps < REPLICATES:
        status = (f"**Partial: {n_taichi} of {n_planned} Taichi runs and {n_lammps} of "
                  f"{REPLICATES} LAMMPS runs have finished** (`run` resumes the rest); a setting "
                  "with fewer replicates than the reference's three has no noise floor of its "
                  "own yet.\n\n")
    result["finished_runs"] = {"taichi": n_taichi, "taichi_planned": n_planned,
                               "lammps": n_lammps, "lammps_planned": REPLICATES}
    _write_json(os.path.join(OUT, "segregation_error.json"), result)
    write_text_atomic(os.path.join(OUT, "segregation_error.md"),
                      "# Speed against error on segregation (benchmarks/segregation_error.py)\n\n"
                      + status + md)
    _plot(per, os.path.join(OUT, "segregation_error.png"))
    print(md)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the sweep (skips finished runs, resumes interrupted)")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--root", help="sweep root (default: the sweep file's)")
    c = sub.add_parser("cost", help="CPU seconds per time unit of each setting")
    c.add_argument("--root")
    c.add_argument("--repeats", type=int, default=3)
    c.add_argument("--span", type=float, default=1.0, help="time units per repeat")
    c.add_argument("--skin", type=float, default=None,
                   help="neighbour-list skin for every setting (speed only; default: each "
                        "run's own)")
    c.add_argument("--force", action="store_true", help="re-measure settings already measured")
    c.add_argument("--from-state", help="a run directory whose final checkpoint every setting "
                   "starts from (same seed and base; springs reset) instead of its own run's; "
                   "for settings whose runs kept no checkpoint")
    c.add_argument("--warmup", type=float, default=1.0,
                   help="time units to relax a --from-state flow before timing")
    a = sub.add_parser("analyse", help="table, JSON and figure from the finished runs")
    a.add_argument("--root")
    a.add_argument("--lammps-root", help="benchmarks/lammps_segregation.py's root (default: "
                   "results/segregation_error_lammps)")
    args = ap.parse_args(argv)
    return {"run": cmd_run, "cost": cmd_cost, "analyse": cmd_analyse}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
