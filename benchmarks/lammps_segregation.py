"""The segregation benchmark's reference setting in LAMMPS: same scene, same contact set, own seeds.

``python benchmarks/lammps_segregation.py [--seeds 101 102 103] [--cores 2] [--root DIR] [--dump]``

Each seed's scene is built exactly as the runner builds it (``taichi_chute.scene.build_scene``
with the config's seed: the same bumpy base, lattice, species and initial velocities), written
to a LAMMPS data file and run with ``pair_style gran/hooke/history`` (``fix freeze`` base, so a
base contact uses the flowing particle's mass, as here): settle at theta = 0 for
``time.settle_time``, tilt at once, then ``time.duration`` time units. Every sample interval the
centre-of-mass height of each species and the mean v_x are sampled and averaged over
``sampling.window`` (``fix ave/time``: the same windows as the runner's Dataset), so
``benchmarks/segregation_error.py analyse`` can set the two engines' segregation rates side by
side. The config is the reference run's (``runs/sweeps/segregation_error.toml``, block ``ref``).

Restart files are written at window boundaries every ``output.checkpoint_interval`` (rounded to
whole windows); a killed run continues from the newest one, losing at most that interval.
Finished runs (``status.json`` state "finished") are skipped.

``--dump`` also writes the flowing particles every sample interval of the flow phase as
``dump custom`` files, one gzipped file per timestep (``RUN/dump/dump.STEP.gz``, columns ``id type
x y z vx vy vz radius mass omegax omegay omegaz``, 10 significant digits), for
``python -m analysis.ingest`` (docs/ingest.md). Step 0 is the tilt; a resumed run rewrites the
frames after its restart. At the reference setting a seed's dumps take ~0.7 GB: give them a
``--root`` outside ``results/`` (``out/`` is not tracked).

Differences from the Taichi engine that remain by construction: LAMMPS projects the tangential
spring onto the tangent plane (its length shrinks) where this engine rotates it keeping its
length by default (``contact.tangential_history = "project"`` gives LAMMPS's update: the same
grazing collision then agrees to round-off); LAMMPS's velocity Verlet applies the dashpot with
the half-step velocity as ours does.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, REPO)

from benchmarks.lammps_peer import _write_data, lammps_executable, parse_log  # noqa: E402

SWEEP = os.path.join(REPO, "runs", "sweeps", "segregation_error.toml")
COM_FILE = "com.txt"
DUMP_DIR = "dump"
#: the columns of ``--dump``: what analysis.ingest reads from a LAMMPS dump
DUMP_COLUMNS = "id type x y z vx vy vz radius mass omegax omegay omegaz"


def reference_config(seed: int):
    from taichi_chute.sweep import load_sweep

    sweep = load_sweep(SWEEP)
    runs = [r for r in sweep.runs if r.name == f"ref_s{seed}"]
    if runs:
        return runs[0].config
    # another seed: the reference block's config with that seed
    ref = [r for r in sweep.runs if r.name.startswith("ref_s")][0].config
    ref.scene.seed = int(seed)
    return ref


def _script(cfg, t, dt, species, *, resume_from=None, data_file="scene.data", dump=False):
    sc, tm, sa = cfg.scene, cfg.time, cfg.sampling
    S = len(species)
    th = math.radians(sc.theta)
    every = max(1, int(round(sa.sample_interval / dt)))
    nrep = max(1, int(round(sa.window / (every * dt))))
    nfreq = every * nrep
    settle = int(round(tm.settle_time / dt))
    flow = int(round(tm.duration / dt / nfreq)) * nfreq
    ck = max(1, int(round(cfg.output.checkpoint_interval / (nfreq * dt)))) * nfreq
    dampflag = 1 if t.gamma_t > 0 else 0
    s = ["units lj", "atom_style sphere", "boundary p m p", "processors * 1 *", "newton off",
         "comm_modify vel yes"]
    if resume_from:
        # the restart file holds the pair style, its coefficients and the tangential spring
        # history; re-specifying the pair style would drop that history
        s.append(f"read_restart {resume_from}")
    else:
        # gran/hooke/history takes one gamma_n for every pair, as damping = "gamma" here does
        s += [f"read_data {data_file}",
              f"pair_style gran/hooke/history {t.k_n!r} {t.k_t!r} {float(t.gamma_n[0, 0])!r} "
              f"{t.gamma_t!r} {t.mu!r} {dampflag}", "pair_coeff * *"]
    s += [f"neighbor {cfg.engine.skin!r} bin", "neigh_modify delay 0 every 1 check yes",
          f"timestep {dt!r}"]
    if not resume_from:
        for i, name in enumerate(species):
            s.append(f"group {name} type {i + 1}")
        s += [f"group flow type 1:{S}", f"group base type {S + 1}"]
    s += [f"neigh_modify exclude type {S + 1} {S + 1}", "fix frz base freeze",
          "fix integ flow nve/sphere"]
    for name in species:
        s.append(f"compute com_{name} {name} com")
    s += ["compute vx flow reduce ave vx", "thermo_style custom step atoms ke",
          "thermo_modify norm no lost error", "thermo 100000"]
    if not resume_from:
        s += ["fix grav flow gravity 1.0 vector 0 -1 0", f"run {settle}", "unfix grav",
              # the flow clock starts at the tilt, as the runner's windows do
              "reset_timestep 0"]
    s.append(f"fix grav flow gravity 1.0 vector {math.sin(th)!r} {-math.cos(th)!r} 0")
    cols = " ".join(f"c_com_{n}[2]" for n in species)
    mode = "append" if resume_from else "file"
    if dump:
        # dumps are not kept in a restart file: a resumed run defines the dump again; 10
        # significant digits keep positions to 1e-8 d, well inside a strip's resolution
        s += [f"dump snap flow custom/gz {every} {DUMP_DIR}/dump.*.gz {DUMP_COLUMNS}",
              'dump_modify snap format float %.10g pad 10 sort id']
    s += [f"fix ave all ave/time {every} {nrep} {nfreq} {cols} c_vx {mode} {COM_FILE}",
          f"restart {ck} restart.a restart.b", f"run {flow} upto", "write_restart restart.final"]
    return "\n".join(s) + "\n", {"every": every, "nrep": nrep, "nfreq": nfreq, "flow_steps": flow,
                                 "settle_steps": settle, "checkpoint_steps": ck}


def _newest_restart(wd: Path):
    c = [p for p in (wd / "restart.a", wd / "restart.b") if p.exists()]
    return max(c, key=lambda p: p.stat().st_mtime) if c else None


def run_seed(seed: int, root: str, cores: int, overrides=(), dump: bool = False) -> dict:
    from taichi_chute.config import pair_tables, default_dt
    from taichi_chute.scene import build_scene
    from taichi_chute.io import write_text_atomic

    cfg = reference_config(seed)
    if overrides:  # e.g. a short smoke test: time.duration=2
        from taichi_chute.config import apply_overrides, config_from_dict, config_to_dict
        cfg = config_from_dict(apply_overrides(config_to_dict(cfg), overrides))
    if cfg.contact.materials or cfg.contact.pairs:
        # the script below writes one pair_coeff for every type pair
        raise ValueError("contact.materials / contact.pairs: this LAMMPS peer run writes one "
                         "pair_coeff for every type pair; remove them from the overrides")
    t, dt = pair_tables(cfg), default_dt(cfg)
    if not np.allclose(t.gamma_n, t.gamma_n.flat[0]) or not np.allclose(t.gamma_n_base,
                                                                          t.gamma_n.flat[0]):
        raise ValueError("gran/hooke/history has one gamma_n: use contact.damping = 'gamma'")
    wd = Path(root) / f"lammps_ref_s{seed}"
    wd.mkdir(parents=True, exist_ok=True)
    st_path = wd / "status.json"
    if st_path.exists() and json.loads(st_path.read_text()).get("state") == "finished":
        print(f"lammps_ref_s{seed}: finished already")
        return json.loads(st_path.read_text())
    species = [s.name for s in cfg.scene.species]
    resume = _newest_restart(wd)
    if resume is None:
        arrays = build_scene(cfg.scene, np.random.default_rng(cfg.scene.seed))
        ally = np.concatenate([arrays.positions[:, 1], arrays.base_positions[:, 1]])
        _write_data(wd / "scene.data", arrays.positions, arrays.velocities,
                    np.zeros_like(arrays.positions), t.mass[arrays.species],
                    arrays.base_positions, cfg.scene.box_x, cfg.scene.box_z,
                    float(ally.min()) - 1.0, float(ally.max()) + 1.0,
                    flow_types=arrays.species + 1)
        for f in (wd / COM_FILE,):
            if f.exists():
                f.unlink()
    if dump:
        (wd / DUMP_DIR).mkdir(exist_ok=True)
    text, sched = _script(cfg, t, dt, species, resume_from=resume.name if resume else None,
                          dump=dump)
    write_text_atomic(str(wd / "in.chute"), text)
    exe = lammps_executable()
    if exe is None or exe["mpirun"] is None:
        raise RuntimeError("LAMMPS (lmp + mpirun) not found; pip install 'lammps[mpi]'")
    log = wd / ("log.resume.lammps" if resume else "log.lammps")
    cmd = [exe["mpirun"], "-np", str(cores), exe["lmp"], "-in", "in.chute", "-log", log.name,
           "-screen", "none", "-nocite"]
    write_text_atomic(str(st_path), json.dumps({"state": "running", "seed": seed}) + "\n")
    t0, c0 = time.perf_counter(), os.times()
    proc = subprocess.run(cmd, cwd=wd, env=exe["env"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = os.times()
    if proc.returncode != 0:
        write_text_atomic(str(st_path), json.dumps({"state": "failed", "seed": seed,
                                                    "stderr": proc.stderr[-2000:]}) + "\n")
        raise RuntimeError(f"LAMMPS failed in {wd}: {proc.stderr[-2000:]}")
    info = parse_log(log.read_text())
    status = {"state": "finished", "seed": seed, "wall_time": wall,
              "cpu_s_children": (c1.children_user + c1.children_system
                                 - c0.children_user - c0.children_system),
              "cores": cores, "dt": dt, "n_particles": cfg.scene.n_particles, **sched,
              "lammps_version": info["lammps_version"],
              "neighbor_builds_last_run": info["neighbor_builds"],
              "resumed": bool(resume), "species": species,
              "theta_deg": cfg.scene.theta, "box_x": cfg.scene.box_x, "box_z": cfg.scene.box_z,
              "sample_interval": sched["every"] * dt, "window": sched["nfreq"] * dt,
              "densities": [s.density for s in cfg.scene.species],
              "dump": f"{DUMP_DIR}/dump.*.gz" if dump else None,
              "requested_sample_interval": cfg.sampling.sample_interval,
              "requested_window": cfg.sampling.window,
              "msd_lags": list(cfg.sampling.msd_lags), "arrangement": cfg.scene.arrangement}
    write_text_atomic(str(st_path), json.dumps(status, indent=1) + "\n")
    print(f"lammps_ref_s{seed}: finished in {wall:.0f} s")
    return status


def read_com(run_dir: str) -> dict:
    """Window-centre times, per-species centre-of-mass heights and the mean v_x of a run."""
    st = json.loads(Path(run_dir, "status.json").read_text())
    rows = np.loadtxt(Path(run_dir, COM_FILE), comments="#", ndmin=2)
    # fix ave/time stamps the window's last step; a resumed run may repeat a window
    steps, keep = rows[:, 0], np.ones(len(rows), bool)
    _, first = np.unique(steps, return_index=True)
    keep[:] = False
    keep[first] = True
    rows = rows[keep]
    dt, nfreq = st["dt"], st["nfreq"]
    t_end = rows[:, 0] * dt
    out = {"time": (t_end - 0.5 * nfreq * dt).tolist()}
    for k, name in enumerate(st["species"]):
        out["com_" + name] = rows[:, 1 + k].tolist()
    out["mean_velocity_x"] = rows[:, 1 + len(st["species"])].tolist()
    return out


def ingest_seed(seed: int, root: str, out_root: str) -> str | None:
    """Ingest a finished ``--dump`` run into ``OUT_ROOT/runs/lammps_ref_sSEED/profiles.nc``
    (python -m analysis.ingest, docs/ingest.md) beside its status, input script and com.txt;
    None when the run has not finished or wrote no dumps."""
    import shutil

    from analysis.ingest.__main__ import main as ingest_main

    wd = Path(root) / f"lammps_ref_s{seed}"
    st_path = wd / "status.json"
    st = json.loads(st_path.read_text()) if st_path.exists() else {}
    if st.get("state") != "finished" or not st.get("dump"):
        return None
    ref = reference_config(seed)
    si = st.get("requested_sample_interval", ref.sampling.sample_interval)
    window = st.get("requested_window", ref.sampling.window)
    lags = st.get("msd_lags", list(ref.sampling.msd_lags))
    species = [f"{i + 1}={name}:{dens!r}" for i, (name, dens) in
               enumerate(zip(st["species"], st.get("densities",
                                                   [x.density for x in ref.scene.species])))]
    out = Path(out_root) / "runs" / f"lammps_ref_s{seed}"
    args = [str(wd / st["dump"]), "--species", *species, "--theta", repr(float(st["theta_deg"])),
            "--dt", repr(float(st["dt"])), "--sample-interval", repr(float(si)),
            "--window", repr(float(window)), "--arrangement",
            st.get("arrangement", ref.scene.arrangement),
            "--title", f"LAMMPS gran/hooke/history, the segregation benchmark's reference set, "
                       f"seed {seed} (benchmarks/lammps_segregation.py --dump)",
            "--out", str(out)]
    if lags:
        args += ["--msd-lags", *(repr(float(x)) for x in lags)]
    if ingest_main(args) != 0:
        raise RuntimeError(f"ingesting {wd} failed")
    for name in ("status.json", "in.chute", COM_FILE):
        shutil.copy2(wd / name, out / name)
    return str(out)


def build_report(seeds, root: str, out_root: str, ours_root: str) -> dict:
    """The LAMMPS runs beside ours: the ingested seeds in ``OUT_ROOT/runs/``, links to our runs
    of the same setting (``ref_sSEED`` under ``ours_root``) in ``OUT_ROOT/ours/``, a
    ``python -m analysis.report`` of each (``report_lammps/``, ``report_ours/``: one report of
    both would pool the two engines' runs into one fit) and ``comparison.{md,json}``:
    benchmarks/segregation_error.py's metrics of each engine, now including what the peer's
    com.txt could not give (D_avg, S_D, profiles)."""
    from benchmarks.segregation_error import run_metrics

    runs, ours_dir = Path(out_root) / "runs", Path(out_root) / "ours"
    runs.mkdir(parents=True, exist_ok=True)
    ours_dir.mkdir(parents=True, exist_ok=True)
    have = {"lammps": [], "ours": []}
    for seed in seeds:
        if ingest_seed(seed, root, out_root):
            have["lammps"].append(seed)
        ours = Path(ours_root) / f"ref_s{seed}"
        if (ours / "profiles.nc").exists():
            link = ours_dir / f"ref_s{seed}"
            if not link.is_symlink():
                link.symlink_to(os.path.relpath(ours, ours_dir))
            have["ours"].append(seed)
    for src, name in ((runs, "report_lammps"), (ours_dir, "report_ours")):
        rep = subprocess.run([sys.executable, "-m", "analysis.report", str(src), "--out",
                              str(Path(out_root) / name)], cwd=REPO, capture_output=True,
                             text=True)
        if rep.returncode != 0:
            raise RuntimeError(f"analysis.report {src} failed: {rep.stderr[-2000:]}")
    metrics = {"lammps": {s: run_metrics(str(runs / f"lammps_ref_s{s}")) for s in have["lammps"]},
               "ours": {s: run_metrics(str(ours_dir / f"ref_s{s}")) for s in have["ours"]}}
    doc = {"seeds": have, "metrics": {e: {str(s): {k: v for k, v in m.items()
                                                  if not isinstance(v, list)}
                                          for s, m in ms.items()}
                                      for e, ms in metrics.items()}}
    from taichi_chute.io import write_text_atomic
    write_text_atomic(str(Path(out_root) / "comparison.json"), json.dumps(doc, indent=1) + "\n")
    write_text_atomic(str(Path(out_root) / "comparison.md"), _comparison_md(metrics, have))
    return doc


_QUANTITIES = (("segregation_rate", "d(y_L - y_H)/dt over 20 <= t <= 600", "d/sqrt(d/g)"),
               ("separation_final", "y_L - y_H, last 100 time units", "d"),
               ("diffusivity_avg", "D_avg (MSD lags <= 1, dense strips, t >= 100)",
                "d^2 sqrt(g/d)"),
               ("segregation_length_mean", "mean |S_D| (20 <= t <= 600)", "d"),
               ("depth_averaged_velocity", "depth-averaged v_x, last 100", "sqrt(g d)"),
               ("mean_velocity_x", "mean v_x of all particles, last 100", "sqrt(g d)"),
               ("surface_velocity", "largest mixture v_x in the dense layer, last 100",
                "sqrt(g d)"))


def _comparison_md(metrics, have) -> str:
    def stats(eng, key):
        v = np.array([m[key] for m in metrics[eng].values() if m.get(key) is not None], float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return None, None, 0
        return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else None), int(v.size)

    lines = ["# LAMMPS peer beside this engine: the segregation benchmark's reference set",
             "",
             "rho = 3, f_L = 0.5, theta = 25, 2500 particles in 10 d x 10 d (H ~ 24 d), mixed "
             "start, k_n 2e5, gamma_n 50, t_c/50, 600 time units after the tilt; the same scenes "
             "(bumpy base, lattice, velocities) per seed. LAMMPS: `gran/hooke/history`, dumps "
             "every sample interval ingested by `python -m analysis.ingest` (docs/ingest.md); "
             "ours: `results/segregation_error/ref_sSEED`. Metrics: "
             "`benchmarks/segregation_error.py`'s `run_metrics`, on each engine's Dataset.",
             "",
             f"Seeds: LAMMPS {', '.join(map(str, have['lammps'])) or 'none'}; ours "
             f"{', '.join(map(str, have['ours'])) or 'none'}.",
             "",
             "| quantity | unit | LAMMPS mean | spread | ours mean | spread | LAMMPS - ours | "
             "within 2 x combined spread |",
             "|---|---|---|---|---|---|---|---|"]
    for key, what, unit in _QUANTITIES:
        lm, ls, ln = stats("lammps", key)
        om, os_, on = stats("ours", key)
        if lm is None or om is None:
            verdict, diff = "n/a", "n/a"
        else:
            diff = f"{lm - om:+.4g}"
            # one seed has no spread of its own: the other engine's seed-to-seed spread
            # stands in for it (the same scenes and contact law), and the verdict says so
            borrowed = (ls is None) != (os_ is None)
            sl, so = (ls if ls is not None else os_), (os_ if os_ is not None else ls)
            if sl is None:
                verdict = "n/a (one seed each)"
            else:
                comb = math.sqrt(sl ** 2 / ln + so ** 2 / on)
                verdict = ("yes" if abs(lm - om) <= 2 * comb else "no") + (
                    " (spread borrowed)" if borrowed else "")
        cells = [what, unit] + [("n/a" if x is None else f"{x:.4g}") for x in (lm, ls, om, os_)]
        lines.append("| " + " | ".join(cells + [diff, verdict]) + " |")
    lines += ["", "Spread: the seed-to-seed standard deviation; the combined spread is that of "
              "the difference of the two means (s_L^2/n_L + s_ours^2/n_ours)^(1/2), with the "
              "other engine's spread borrowed where one engine has a single seed. The full "
              "reports (every table and figure the runs allow): `report_lammps/report.md` and "
              "`report_ours/report.md`.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103])
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--root", default=os.path.join(REPO, "results", "segregation_error_lammps"))
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="config override (e.g. a short smoke test)")
    ap.add_argument("--dump", action="store_true",
                    help="also write the particles every sample interval (gzipped dump custom "
                         "files under RUN/dump/, for python -m analysis.ingest)")
    ap.add_argument("--report", metavar="DIR",
                    help="after the runs: ingest every finished --dump seed into DIR/runs/, link "
                         "our runs of the same seeds beside them and write DIR/report/ "
                         "(python -m analysis.report) and DIR/comparison.{md,json}; with "
                         "--no-run only this")
    ap.add_argument("--ours", default=os.path.join(REPO, "results", "segregation_error"),
                    help="our runs of the reference setting (ref_sSEED), for --report")
    ap.add_argument("--no-run", action="store_true", help="run nothing, only --report")
    args = ap.parse_args(argv)
    if not args.no_run:
        for seed in args.seeds:
            run_seed(seed, args.root, args.cores, args.overrides, dump=args.dump)
    if args.report:
        doc = build_report(args.seeds, args.root, args.report, args.ours)
        print(f"report: {args.report} (LAMMPS seeds {doc['seeds']['lammps']}, ours "
              f"{doc['seeds']['ours']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
