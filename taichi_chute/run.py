"""Batch runner: ``python -m taichi_chute.run [CONFIG] [--set key=value ...] [--resume]``.

Settles the bed at theta = 0, tilts it, then samples the flow every ``sampling.sample_interval``
and writes one averaged window every ``sampling.window`` to ``OUTPUT/profiles.nc``. A checkpoint
of the full state (including the partial window's accumulators) is written atomically every
``output.checkpoint_interval``; ``--resume`` continues bit for bit from it.

``--dry-run`` validates, prints what the config means as one JSON object (the resolved contact
set per pair, dt, memory and cost estimates; taichi_chute/resources.py) and writes nothing.
A finished run also leaves ``OUTPUT/summary.png`` (taichi_chute/summary_plot.py; ``--no-plot``
skips it) and, with ``output.snapshot_interval``, extended XYZ snapshots under
``OUTPUT/snapshots/`` (taichi_chute/snapshot.py).

Exit status: 0 finished, 2 bad configuration (nothing written), 3 stopped by a run-time guard
(NaN/inf, overlap, particle below the base; the last good checkpoint is kept), 1 other errors.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time as _time

import numpy as np

from . import io as tio
from . import resources
from .config import (ConfigError, config_to_toml, describe_changes, load_config, read_toml,
                     resume_changes, run_dt)
from .progress import Progress
from .steady import SteadyStateDetector
from .steploop.sizes import n_strips_for

#: a relative overlap (of the contact's diameter sum) beyond this stops the run
MAX_RELATIVE_OVERLAP = 0.1


class GuardError(RuntimeError):
    """A run-time guard tripped; the message names the particle and the step."""


class ResumeError(ConfigError):
    """A ``--resume`` that cannot continue the recorded run (exit 2, nothing written)."""


def _checkpoint_config(paths, meta):
    """The config the checkpoint's run ran: stored in the checkpoint itself; a checkpoint
    written before it carried one falls back to the Dataset's ``config`` attribute, then to
    ``config.toml`` (both rewritten by every earlier resume, which checked nothing then)."""
    from .config import config_from_toml

    texts = [("the checkpoint", meta.get("config"))]
    try:
        import xarray as xr
        with xr.open_dataset(paths.profiles, engine="netcdf4") as ds:
            texts.append((paths.profiles, ds.attrs.get("config")))
    except (OSError, ValueError):
        pass
    if os.path.exists(paths.config):
        with open(paths.config, encoding="utf-8") as fh:
            texts.append((paths.config, fh.read()))
    for where, text in texts:
        if text:
            try:
                return config_from_toml(text)
            except ConfigError as exc:
                raise ResumeError(paths.checkpoint, f"the run's recorded config ({where}) does "
                                  f"not load ({exc}); nothing was written") from None
    raise ResumeError(paths.checkpoint, "no recorded config to check the resume against; "
                      "nothing was written")


def read_resume(paths, cfg) -> dict:
    """Read the checkpoint and check ``cfg`` against the config it ran (config.resume_changes);
    raises ConfigError (exit 2) naming a key a resume may not change. Writes nothing."""
    try:
        arrays, meta = tio.read_checkpoint(paths.checkpoint)
    except (OSError, ValueError, KeyError) as exc:
        raise ResumeError(paths.checkpoint, f"unreadable ({exc}); nothing was written") from None
    ran = _checkpoint_config(paths, meta)
    changes = resume_changes(ran, cfg)
    return {"arrays": arrays, "meta": meta, "changes": changes,
            "dt": float(meta["simulation"]["dt"])}


def _parse(argv):
    p = argparse.ArgumentParser(
        prog="python -m taichi_chute.run",
        description="Run a periodic chute scene and write its (time, y, species) Dataset.")
    p.add_argument("config", nargs="?", help="TOML scene file (default: the embedded default "
                   "scene, runs/default.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set scene.theta=29 (repeatable)")
    p.add_argument("--resume", action="store_true", help="continue from OUTPUT/checkpoint.npz")
    p.add_argument("--quiet", action="store_true", help="no progress lines (batch logs)")
    p.add_argument("--output", help="output directory (overrides output.directory)")
    p.add_argument("--stop-at-steady", action="store_true",
                   help="stop once the steady state is detected")
    p.add_argument("--dry-run", action="store_true",
                   help="validate, print the resolved contact set, dt and memory/cost "
                   "estimates as one JSON object, and exit without running or writing")
    p.add_argument("--no-plot", action="store_true",
                   help="do not draw OUTPUT/summary.png at the end")
    return p.parse_args(argv)


def check_health(sim):
    h = sim.engine.health()
    step = sim.step_count
    if h["nonfinite"] is not None:
        raise GuardError(f"particle {h['nonfinite']} has a non-finite position or velocity at "
                         f"step {step} (t={sim.time:.4f})")
    if h["below_base"] is not None:
        raise GuardError(f"particle {h['below_base']} fell below the base at step {step} "
                         f"(t={sim.time:.4f})")
    if h["max_overlap"] > MAX_RELATIVE_OVERLAP:
        raise GuardError(f"particle {h['max_overlap_particle']} overlaps by "
                         f"{h['max_overlap']:.3g} of the contact diameter (> "
                         f"{MAX_RELATIVE_OVERLAP}) at step {step} (t={sim.time:.4f})")
    return h


def run(cfg, *, resume: bool = False, quiet: bool = False, stop_at_steady: bool = False,
        log=print, on_sample=None, plot: bool = True) -> dict:
    """Run ``cfg`` to completion (or steady state); return a summary dict.

    ``on_sample(sim)``, when given, is called after the steps of each flow sample, before the
    guards look at them: the guard tests inject their faults through it. ``plot`` draws
    OUTPUT/summary.png at the end."""
    from .reduce import StripReducer
    from .simulation import Simulation
    from .snapshot import write_snapshot

    # before anything is created or allocated: an output path that is a file, or a scene the
    # machine's memory cannot hold, is a configuration error (ConfigError), not a traceback
    resources.preflight(cfg)
    out = cfg.output.directory
    paths = tio.run_paths(out)
    # a resume reads and checks everything before it writes anything: a refused or failed
    # resume leaves every file of the run as it was, and the run still resumable
    resuming = None
    if resume and os.path.exists(paths.checkpoint):
        resuming = read_resume(paths, cfg)
    else:
        os.makedirs(out, exist_ok=True)
        tio.write_text_atomic(paths.config, config_to_toml(cfg))
    wall0 = _time.perf_counter()

    # the checkpoint's own step when resuming: a run started under an older time-step rule
    # continues with the dt its windows were computed with
    dt_run = resuming["dt"] if resuming else run_dt(cfg)
    sim = Simulation(cfg, dt=dt_run)
    dt = sim.dt
    tc = cfg.time
    smp = cfg.sampling
    sample_steps = max(1, int(round(smp.sample_interval / dt)))
    samples_per_window = max(1, int(round(smp.window / smp.sample_interval)))
    window_steps = samples_per_window * sample_steps
    n_windows = int(math.floor(tc.duration / smp.window + 1e-9))
    settle_steps = sim.steps_for(tc.settle_time)
    tilt_steps = sim.steps_for(tc.tilt_time)
    checkpoint_steps = max(1, sim.steps_for(cfg.output.checkpoint_interval))
    flow_steps = n_windows * window_steps
    total_steps = settle_steps + tilt_steps + flow_steps
    lag_samples = [max(1, int(round(l / smp.sample_interval))) for l in smp.msd_lags]
    # whole steps per sample (config.run_dt): the coordinates are the requested times exactly;
    # a run resumed from a checkpoint of the older rule keeps its step-rounded times
    exact = abs(sample_steps * dt - smp.sample_interval) <= 1e-9 * smp.sample_interval
    reducer = StripReducer(sim.engine, n_strips_for(cfg), smp.strip_width, smp.fields,
                           lag_samples)
    K = reducer.n_strips
    yb = np.stack([np.arange(K), np.arange(1, K + 1)], 1) * smp.strip_width
    attrs = tio.global_attrs(cfg, dt=dt, threads=sim.settings["threads_used"],
                             arch=sim.settings["actual_arch"], precision=cfg.engine.precision)
    e = sim.engine
    # how the steps ran: bit-exact reruns need the same way (and thread count)
    step_loop = (f"{e.teams} thread teams, each pair once" if e.teams > 1 else
                 "one thread, each pair once" if e.scatter else
                 "each pair once, pair buffer" if e.newton else "full list")
    attrs.update({"step_loop": step_loop,
                  "n_particles": sim.n_particles, "n_base_particles": sim.engine.n_base,
                  "sample_interval": smp.sample_interval if exact else sample_steps * dt,
                  "window": smp.window if exact else window_steps * dt,
                  # the exact bounds: window k spans steps flow_start_step + [k, k+1] *
                  # window_steps, i.e. t = steps * dt from the tilt
                  "sample_steps": sample_steps, "window_steps": window_steps,
                  "flow_start_step": settle_steps + tilt_steps,
                  "time_coordinates": (
                      "exact: the requested sample interval, window and lags, each a whole "
                      "number of steps" if exact else
                      "step-rounded: window and lags are whole numbers of steps of dt (a run "
                      "begun before the time step divided the sample interval)"),
                  "contact_time_min": float(
                      __import__("taichi_chute.physics", fromlist=["x"]).shortest_contact_time(
                          sim.tables))})
    if reducer.want_msd:
        attrs["lag_steps"] = [n * sample_steps for n in lag_samples]
    counts = np.bincount(np.asarray(sim.state()["species"], int),
                         minlength=len(sim.species_names))
    fraction = counts / counts.sum()
    coords = dict(y=yb.mean(1), y_bounds=yb, species=sim.species_names, fraction=fraction,
                  density=[s.density / min(q.density for q in cfg.scene.species)
                           for s in cfg.scene.species],
                  mass=sim.tables.mass, diameter=sim.tables.diameter,
                  lag=((np.array(smp.msd_lags, float) if exact else
                        np.array(lag_samples) * sample_steps * dt)
                       if reducer.want_msd else None))
    variables = tio.variables_for_fields(smp.fields)
    if not reducer.want_msd:
        variables = [v for v in variables if v != "msd_y"]

    backend = dict(arch=sim.settings["actual_arch"], precision=cfg.engine.precision,
                   threads=sim.settings["threads_used"])
    windows_done = 0
    fractions = [s.fraction for s in cfg.scene.species]
    steady = SteadyStateDetector(fractions=fractions)
    resumed = False
    wall_before = 0.0  # wall time of earlier invocations that produced the restored state
    if resuming is not None:
        arrays, meta = resuming["arrays"], resuming["meta"]
        try:
            sim.restore(arrays, meta["simulation"])
            reducer.load(arrays, meta["reducer"])
            windows_done = int(meta["windows_done"])
            steady = SteadyStateDetector.from_dict(meta["steady"], fractions=fractions)
            what = (f"resumed at window {windows_done} (step {sim.step_count}, flow time "
                    f"{sim.flow_time:.6g}); {describe_changes(resuming['changes'])}")
            writer = tio.ProfileWriter.resume(
                paths.profiles, windows_done, attrs=attrs, fraction=fraction, write=False,
                history=tio.history_line(what, **backend))
        except (KeyError, ValueError, OSError) as exc:
            raise ResumeError(paths.checkpoint, f"cannot resume from it ({exc}); nothing was "
                              "written") from None
        wall_before = float(meta.get("wall_time", 0.0))
        # the restore succeeded: only now does anything of the run change on disk
        writer._write()
        tio.write_text_atomic(paths.config, config_to_toml(cfg))
        resumed = True
    else:
        attrs["history"] = tio.history_line("created", **backend)
        writer = tio.ProfileWriter(paths.profiles, attrs=attrs, variables=variables, **coords)
    time_at_start = sim.time

    def write_running():
        # progress for whoever watches a long run (the sweep's --dry-run): wall time so far,
        # this invocation's rate, and the steady-state rule's projection on the record so far
        elapsed = _time.perf_counter() - wall0
        advanced = sim.time - time_at_start
        tio.write_status(out, "running", step=sim.step_count, windows=windows_done,
                         time=sim.time, flow_time=sim.flow_time,
                         wall_time_so_far=wall_before + elapsed,
                         wall_per_time_unit=elapsed / advanced if advanced > 0 else None,
                         **steady.projection())

    write_running()
    log(f"taichi-chute: {sim.n_particles} particles + {sim.engine.n_base} base, "
        f"{len(sim.species_names)} species, dt={dt:.4g}, {cfg.engine.arch}/"
        f"{cfg.engine.precision}, output -> {os.path.abspath(out)}"
        + (f" (resumed at step {sim.step_count})" if resumed else ""))
    progress = Progress(sim, total_steps, quiet)
    last_ck = sim.step_count
    # snapshots every snap_samples samples of the flow phase (the interval is validated to be a
    # multiple of sample_interval), numbered by flow time / interval so a resumed run rewrites
    # the same names with the same (bit-exact) content
    snap_samples = int(round((cfg.output.snapshot_interval or 0.0) / smp.sample_interval))
    snap_base = bool(cfg.output.snapshot_base)

    def maybe_snapshot():
        k, r = divmod(sim.step_count - sim.flow_start_step, sample_steps)
        if snap_samples > 0 and r == 0 and k % snap_samples == 0:
            write_snapshot(out, k // snap_samples, sim, include_base=snap_base)

    def checkpoint():
        nonlocal last_ck
        arrays, smeta = sim.checkpoint_state()
        rarr, rmeta = reducer.export()
        arrays.update(rarr)
        tio.write_checkpoint(paths.checkpoint, arrays, {
            "simulation": smeta, "reducer": rmeta, "windows_done": windows_done,
            "steady": steady.to_dict(), "config": config_to_toml(cfg),
            "wall_time": wall_before + _time.perf_counter() - wall0})
        last_ck = sim.step_count
        write_running()

    # ---- settle at theta = 0
    while sim.step_count < settle_steps:
        k = min(1000, settle_steps - sim.step_count, last_ck + checkpoint_steps - sim.step_count)
        sim.step(k)
        check_health(sim)
        progress("settle")
        if sim.step_count - last_ck >= checkpoint_steps:
            checkpoint()
    # ---- tilt (not checkpointed mid-ramp: a kill there resumes from the settled bed)
    if sim.phase != "flow":
        sim.tilt(cfg.scene.theta, tc.tilt_time)
        check_health(sim)
        checkpoint()
        maybe_snapshot()
    # ---- flow: sample, average, write
    steady_time = steady.steady_time
    while windows_done < n_windows:
        sim.step(sample_steps)
        if on_sample is not None:
            on_sample(sim)
        # the guards cost about one force pass per sample (every ~1000 steps): a fault is
        # caught within one sample interval, before it reaches a window or a checkpoint
        check_health(sim)
        maybe_snapshot()
        reducer.sample()
        if reducer.n_samples >= samples_per_window:
            data = reducer.window(cfg.scene.box_x * cfg.scene.box_z)
            if exact:
                t0, t1 = _times(windows_done, smp.window), _times(windows_done + 1, smp.window)
                centre = _times(2 * windows_done + 1, smp.window / 2)
            else:
                t1 = sim.flow_time
                t0 = t1 - window_steps * dt
                centre = None
            writer.append([t0, t1], {k: data[k] for k in writer.variables}, centre=centre)
            windows_done += 1
            ke = 0.0
            if "kinetic_energy_translational" in data:
                ke = float(data["kinetic_energy_translational"].sum()
                           + data["kinetic_energy_rotational"].sum())
            com = data.get("center_of_mass_y")
            steady_time = steady.update(t1, ke, com)
            reducer.reset()
            progress("flow", force=False)
            if steady_time is not None and (stop_at_steady or tc.stop_at_steady):
                checkpoint()
                break
        if sim.step_count - last_ck >= checkpoint_steps:
            check_health(sim)
            checkpoint()
    checkpoint()
    progress.close()
    wall = _time.perf_counter() - wall0
    # wall_time covers every invocation that produced this record (a resumed or extended run
    # adds the time up to its checkpoint); wall_time_last_invocation is this one alone
    summary = {"output": os.path.abspath(paths.profiles), "windows": windows_done,
               "steps": sim.step_count, "wall_time": wall_before + wall,
               "wall_time_last_invocation": wall, "steady_state_time": steady_time,
               "flow_regime": steady.regime,
               "accelerating_since": steady.accelerating_since,
               "neighbor_rebuilds": sim.engine.rebuilds,
               "steps_per_rebuild": sim.step_count / max(sim.engine.rebuilds, 1)}
    tio.write_status(out, "finished", **summary)
    if steady.regime == "accelerating":
        log(f"unsteady flow: kinetic energy has risen window after window since t = "
            f"{steady.accelerating_since:g}: the flow is still developing, or theta = "
            f"{cfg.scene.theta:g} is above this material's steady-flow range (run longer to tell)")
    elif steady_time is None:
        log(f"steady state not reached within {windows_done * smp.window:g} time units"
            + _where_it_stands(steady))
    else:
        log(f"steady state reached at t = {steady_time:g} (kinetic energy and every species' "
            "centre of mass on a plateau)")
    log(f"wrote {summary['output']} ({windows_done} windows) in {wall:.1f} s")
    sim.close()
    if plot:
        summary["summary_png"] = _plot(paths.profiles, log)
    if not quiet:
        _next_steps(cfg, summary, log)
    return summary


def effective_sampling(cfg, dt: float) -> dict:
    """What the run's coordinates will be at step ``dt``: the sample interval, window and MSD
    lags as whole numbers of steps, and whether they equal the requested values."""
    smp = cfg.sampling
    n = max(1, int(round(smp.sample_interval / dt)))
    exact = abs(n * dt - smp.sample_interval) <= 1e-9 * smp.sample_interval
    per_window = max(1, int(round(smp.window / smp.sample_interval)))
    lags = [max(1, int(round(l / smp.sample_interval))) * n for l in smp.msd_lags]
    return {"dt": dt, "exact": exact, "sample_steps": n,
            "sample_interval": smp.sample_interval if exact else n * dt,
            "window_steps": per_window * n,
            "window": smp.window if exact else per_window * n * dt,
            "lag_steps": lags if "msd" in smp.fields else [],
            "msd_lags": (list(smp.msd_lags) if exact else [k * dt for k in lags])
            if "msd" in smp.fields else []}


def _times(k: int, interval: float) -> float:
    """k intervals as the float nearest the decimal product (10 x 0.3 = 3.0, not
    3.0000000000000004), so that ds.sel(time=...) takes the numbers one typed."""
    from decimal import Decimal
    return float(Decimal(repr(float(interval))) * int(k))


def _where_it_stands(steady) -> str:
    """Why the detector says 'not steady': the kinetic-energy trend and how far apart the
    species' centres of mass are, over the detector's last windows (a newcomer's first run
    usually has a levelled-off flow that is still segregating)."""
    n = steady.n_windows
    if len(steady.t) < n:
        return ""
    t, ke = steady.t[-n:], steady.ke[-n:]
    mean = abs(float(np.mean(ke)))
    text = ""
    if mean > 0:
        text = (f": kinetic energy changed {100 * steady._change(t, ke) / mean:.1f} % over the "
                f"last {n} windows (plateau: <= {100 * steady.ke_rtol:g} %)")
    com = np.array(steady.com[-n:], float)
    if com.ndim == 2 and com.shape[1] >= 2:
        spread = com.max(axis=1) - com.min(axis=1)
        moved = steady._change(t, spread)
        sign = "+" if spread[-1] >= spread[0] else "-"
        state = "is still under way" if moved > steady.com_atol else "has slowed"
        text += (f"; the species' centres of mass are {spread[-1]:.2f} d apart ({sign}"
                 f"{moved:.2f} d over those windows: segregation {state})")
    return text


def _plot(profiles: str, log):
    from .summary_plot import SUMMARY_NAME, write_summary

    path = os.path.join(os.path.dirname(profiles), SUMMARY_NAME)
    try:
        write_summary(profiles, path)
    except Exception as e:  # noqa: BLE001 - the Dataset is safe; a picture is not worth exit 1
        print(f"warning: could not draw {path} ({type(e).__name__}: {e}); redraw with "
              f"python -m taichi_chute.summary_plot {profiles}", file=sys.stderr)
        return None
    log(f"picture: {os.path.abspath(path)}")
    return os.path.abspath(path)


def _next_steps(cfg, summary, log):
    """What a newcomer can do with the run just finished."""
    out = cfg.output.directory
    cfg_path = os.path.join(out, "config.toml")
    longer = 2.0 * cfg.time.duration
    log("next:")
    log(f"  run longer (continues from the checkpoint): python -m taichi_chute.run {cfg_path} "
        f"--resume --set time.duration={longer:g}")
    log(f"  open the Dataset: python -c \"import xarray as xr; "
        f"print(xr.open_dataset('{summary['output']}'))\"  (schema: docs/dataset.md)")
    if cfg.output.snapshot_interval:
        log(f"  particles: {os.path.join(os.path.abspath(out), 'snapshots')}/snapshot_*.xyz "
            "(extended XYZ: OVITO, ASE)")


def main(argv=None, *, on_sample=None) -> int:
    args = _parse(sys.argv[1:] if argv is None else argv)
    overrides = list(args.overrides)
    if args.output:
        overrides.append(f"output.directory={args.output}")
    if args.quiet:
        overrides.append("output.quiet=true")
    try:
        if args.config is not None and not _sets_anything(read_toml(args.config)):
            # an empty file would run the dataclass defaults, the study's 10 000-particle scene
            # at k_n 2e5 (hours), not the small default scene: almost surely a mistake
            raise ConfigError(args.config, "the config file sets nothing (empty or comments "
                              "only), so it would silently run the built-in study-size "
                              "defaults; allowed: a file that sets at least one key, or no "
                              "CONFIG argument for the small default scene")
        cfg = load_config(args.config, overrides)
        if args.dry_run:
            # the memory check only warns here: a dry run is also how one sizes a run for a
            # bigger machine than this one
            resources.check_output_directory(cfg)
            report = resources.resolve(cfg)
            dt = run_dt(cfg)
            paths = tio.run_paths(cfg.output.directory)
            if args.resume and os.path.exists(paths.checkpoint):
                # the same check as the resume itself: a refused change is exit 2 here too
                r = read_resume(paths, cfg)
                dt = r["dt"]
                report["resume"] = {"changes": describe_changes(r["changes"]),
                                    "dt_from_checkpoint": dt}
            report["sampling"] = effective_sampling(cfg, dt)
            if report["fits_machine_memory"] is False:
                print(f"warning: {resources.memory_message(cfg)}; a run here would be refused",
                      file=sys.stderr)
            print(json.dumps(report, indent=1))
            return 0
        resources.preflight(cfg)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = cfg.output.directory
    if args.config is None and not cfg.output.quiet:
        print("taichi-chute: no CONFIG given: running the demo scene (runs/default.toml; the "
              "study's material softened tenfold, half its depth, 200 time units, a few minutes "
              "on 2 cores); study scenes are under runs/")
    try:
        run(cfg, resume=args.resume, quiet=cfg.output.quiet, stop_at_steady=args.stop_at_steady,
            on_sample=on_sample, plot=not args.no_plot)
    except ConfigError as e:
        # a refused or unreadable resume: checked before anything was written
        print(f"error: {e}", file=sys.stderr)
        return 2
    except GuardError as e:
        print(f"error: run stopped by a guard: {e}; last good checkpoint kept in {out}",
              file=sys.stderr)
        tio.write_status(out, "failed", error=str(e))
        return 3
    except KeyboardInterrupt:
        tio.write_status(out, "failed", error="interrupted")
        return 130
    except Exception as e:  # noqa: BLE001 - reported in status.json for sweeps
        if os.path.isdir(out):
            tio.write_status(out, "failed", error=f"{type(e).__name__}: {e}")
        raise
    return 0


def _sets_anything(raw) -> bool:
    if isinstance(raw, dict):
        return any(_sets_anything(v) for v in raw.values())
    return True


if __name__ == "__main__":
    sys.exit(main())
