"""Planning a sweep against what its root already holds (finished, resumable, new, or stale
results of another config) and driving the unfinished runs to completion on an executor, with
retries, while the index follows."""
from __future__ import annotations

import contextlib
import heapq
import os
import sys
import uuid
from typing import Any, Dict, List, Mapping, Optional, Sequence

from ..config import Config, ConfigError, config_to_dict, config_to_toml
from ..io import read_status, run_paths, write_text_atomic
from ..steady import SteadyStateDetector, project
from .expand import RunSpec, Sweep, SweepError, toml_literal
from .index import Index
from .worker import ATTEMPT_NAME, CONFIG_ERROR_EXIT, INPUT_NAME, LOCK_NAME, run_one

# A worker's death also fails the tasks merely queued on it; those are resubmitted without
# counting an attempt, up to this many times per run.
MAX_UNSTARTED_LOSSES = 5


# Not part of what a run computes: where it writes (a moved root), how loud it is, and how many
# threads it had (--threads-per-run may change between invocations).
_IGNORED_IN_DIFF = ("output.directory", "output.quiet", "engine.threads")
# What a run may change and still continue from its checkpoint bit for bit, as the runner's own
# ``--resume --set time.duration=...`` does: a longer duration (a slow case that would stop at
# its old cap before its steady state) and lifting the steady-state stop (a case whose analysis
# needs a fixed span, e.g. windows in units of another case's segregation time).
_EXTENDABLE = ("time.duration", "time.stop_at_steady")


def _flat_config(cfg: Config) -> Dict[str, Any]:
    out: Dict[str, Any] = {}

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for i, x in enumerate(v):
                    walk(x, f"{key}[{i}]")
            else:
                out[key] = v
    walk(config_to_dict(cfg), "")
    return out


def changed_keys(old: Config, new: Config) -> List[str]:
    a, b = _flat_config(old), _flat_config(new)
    return [k for k in sorted(set(a) | set(b))
            if k not in _IGNORED_IN_DIFF and a.get(k) != b.get(k)]


def plan(sweep: Sweep) -> Dict[str, str]:
    """name -> "finished" | "resume" | "extend" | "new". Refuses runs whose directory already
    holds results of a different config: skipping or resuming those would file wrong results
    under this run's name.

    The changes a run survives are a longer ``time.duration`` and lifting
    ``time.stop_at_steady``: an unfinished run resumes under the new config, and a finished one
    that the new config would have carried further (it ran to its old duration, or it stopped
    at a steady state that no longer stops it) is "extend": it continues from its final
    checkpoint. A run that stopped at its steady state under a config that still stops there
    stays finished. A shorter duration, imposing the steady-state stop, or a run to extend
    without its checkpoint is refused like any other change."""
    from ..config import load_config

    out = {}
    stale = []
    for r in sweep.runs:
        st = read_status(r.directory)
        inp = os.path.join(r.directory, INPUT_NAME)
        if not os.path.exists(inp):
            # a run copied or committed without the sweep's input (results/ keeps config.toml
            # only) is compared through the config its runner wrote at its last invocation
            inp = run_paths(r.directory).config
        has_checkpoint = os.path.exists(run_paths(r.directory).checkpoint)
        longer = False
        if os.path.exists(inp) and (st is not None or has_checkpoint):
            try:
                old = load_config(inp)
                diff = changed_keys(old, r.config)
            except ConfigError:
                old, diff = None, ["(unreadable " + os.path.basename(inp) + ")"]
            if diff and set(diff) <= set(_EXTENDABLE):
                was, now = float(old.time.duration), float(r.config.time.duration)
                new_stop = bool(r.config.time.stop_at_steady)
                if now < was:
                    stale.append(f"{r.name} (time.duration {was:g} -> {now:g}: a run can be "
                                 "extended, not shortened)")
                elif new_stop and not old.time.stop_at_steady:
                    stale.append(f"{r.name} (time.stop_at_steady false -> true: the steady-state "
                                 "stop can be lifted, not imposed on a run that went past it)")
                extended_keys, diff = diff, []
                stopped = bool(st and st.get("steady_state_time") is not None
                               and old.time.stop_at_steady)
                # would the new config have carried this run past where it ended?
                longer = (now > was) if not stopped else not new_stop
            if diff:
                stale.append(f"{r.name} ({', '.join(diff[:4])}{', ...' if len(diff) > 4 else ''})")
        finished = bool(st and st.get("state") == "finished")
        if finished and longer:
            if not has_checkpoint:
                stale.append(f"{r.name} ({', '.join(extended_keys)}: the new "
                             "config carries it further, and it has no checkpoint to continue "
                             "from)")
            out[r.name] = "extend"
        elif finished:
            out[r.name] = "finished"
        elif has_checkpoint:
            out[r.name] = "resume"
        else:
            out[r.name] = "new"
    if stale:
        raise SweepError(f"{sweep.root}",
                         f"{len(stale)} run directories hold results of a different config: "
                         f"{'; '.join(stale[:3])}{'; ...' if len(stale) > 3 else ''}; "
                         "remove them (or use another root) to rerun")
    return out


def _held_by_a_run(directory: str) -> bool:
    """True while a sweep worker holds the run's lock (its run is computing now)."""
    import fcntl

    path = os.path.join(directory, LOCK_NAME)
    if not os.path.exists(path):
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


def run_progress(r: RunSpec, state: str) -> str:
    """Where a run stands, from its status.json: a finished run's steady-state time and wall
    time; an unfinished one's simulated time against its duration, and whether it runs now."""
    st = read_status(r.directory) or {}
    if state == "finished":
        bits = []
        if st.get("steady_state_time") is not None:
            bits.append(f"steady at t = {st['steady_state_time']:.4g}")
        elif st.get("flow_regime"):
            bits.append(str(st["flow_regime"]))
        if st.get("wall_time") is not None:
            bits.append(f"{st['wall_time']:.0f} s wall")
        return ", ".join(bits)
    bits = []
    # time.duration counts flow time (after the tilt); an older runner wrote only the time
    # since settling began, a few time units more
    now = st.get("flow_time", st.get("time"))
    dur = float(r.config.time.duration)
    if now is not None:
        bits.append(f"t = {now:.4g} of {dur:g} ({100 * now / dur:.0f} %)")
    bits.extend(_outlook(r, st, now, dur))
    if st.get("updated"):
        bits.append(f"updated {st['updated']}")
    if _held_by_a_run(r.directory):
        bits.append("running now")
    return ", ".join(bits)


def _outlook(r: RunSpec, st: Mapping[str, Any], now: Optional[float], dur: float) -> List[str]:
    """The steady-state rule's projection for an unfinished run (from its status, or from its
    Dataset where an older runner wrote none) and, with the run's own rate, the wall time to
    it and to the cap."""
    if "steady_not_before" in st:
        tau, ready = st.get("relaxation_time"), st.get("steady_not_before")
    else:
        tau, ready, last = _projection_from_profiles(r.directory)
        now = last if now is None else now
    out = []
    if tau is not None and ready is not None and now is not None:
        if SteadyStateDetector.constrained(tau, now):
            out.append(f"separation tau ~ {tau:.4g} from the tilt: steady not before "
                       f"t ~ {ready:.4g}" + ("" if ready < dur else " (after the cap)"))
        else:
            out.append(f"too early to project the steady state ({now / tau:.2g} of the "
                       f"fitted separation tau so far)")
            ready = None
    rate = st.get("wall_per_time_unit")
    if rate and now is not None:
        eta = [f"{rate:.3g} s wall per time unit"]
        if ready is not None and now < ready < dur:
            eta.append(f"~{(ready - now) * rate / 3600:.2g} h to t ~ {ready:.4g}")
        eta.append(f"~{max(dur - now, 0.0) * rate / 3600:.2g} h to the cap")
        out.append(", ".join(eta))
    return out


def _projection_from_profiles(directory: str):
    """(tau, steady_not_before, last window's end time) from a run's Dataset so far; Nones
    without one."""
    path = run_paths(directory).profiles
    if not os.path.exists(path):
        return None, None, None
    try:
        import xarray as xr

        with xr.open_dataset(path) as ds:
            if "center_of_mass_y" not in ds or ds.sizes.get("time", 0) < 4:
                return None, None, None
            t = ds.time_bounds.values[:, 1] if "time_bounds" in ds else ds.time.values
            com = ds.center_of_mass_y.transpose("time", ...).values
            # the species' number fractions, for the mixture's centre the middle species of a
            # ternary are judged against
            fractions = (ds.particle_count.isel(time=-1).sum("y").transpose("species").values
                         if "particle_count" in ds else None)
    except (OSError, ValueError, KeyError):
        return None, None, None  # a file being replaced or from another tool: no projection
    p = project(t, com, fractions=fractions)
    return p["relaxation_time"], p["steady_not_before"], float(t[-1])


def run_estimate(r: RunSpec, state: str) -> Dict[str, Any]:
    """A run's CPU time from the runner's own cost estimate (resources.estimate_cost, what
    ``taichi_chute.run CONFIG --dry-run`` prints as ``cost``): ``cpu_seconds`` for the whole
    run, ``cpu_seconds_left`` for what remains of it (none when finished; for a run to resume or
    extend, the simulated time its status.json says is done is taken off), ``wall_seconds_left``
    on the run's own cores, and ``progress_known`` (False: a partly done run without a status,
    counted in full)."""
    from ..resources import estimate_cost

    cost = estimate_cost(r.config)
    cpu, total_time = float(cost["cpu_seconds_estimate"]), float(cost["simulated_time"])
    known = True
    if state == "finished":
        left = 0.0
    elif state == "new":
        left = cpu
    else:
        st = read_status(r.directory) or {}
        tm = r.config.time
        # "time" runs from the start of settling, as the estimate's simulated time does; an
        # older runner's status may hold flow_time alone
        done = st.get("time")
        if done is None and st.get("flow_time") is not None:
            done = float(st["flow_time"]) + tm.settle_time + tm.tilt_time
        if done is None:
            known, left = False, cpu
        else:
            left = cpu * max(total_time - float(done), 0.0) / total_time if total_time else 0.0
    return {"cpu_seconds": cpu, "cpu_seconds_left": left, "progress_known": known,
            "wall_seconds_left": left / max(int(cost["cores"]), 1), "cores": int(cost["cores"]),
            "threads": int(cost["threads"])}


def list_schedule(durations: Sequence[float], workers: int) -> float:
    """Wall time of ``durations`` on ``workers``, each job going to the first worker free, in
    the order given (the order the executors start runs in)."""
    free = [0.0] * max(int(workers), 1)
    heapq.heapify(free)
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def _span(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2g} s"
    if seconds < 7200:
        return f"{seconds / 60:.3g} min"
    return f"{seconds / 3600:.3g} h"


def print_grid(sweep: Sweep, states: Mapping[str, str], out=None) -> List[Dict[str, Any]]:
    """The dry run's listing of one sweep: each run's state, CPU estimate, parameters and
    progress, then the sweep's total; returns the runs' estimates (run_estimate, with "name"
    and "state") in the sweep's order."""
    out = out or sys.stdout
    print(f"{len(sweep.runs)} runs under {sweep.root}", file=out)
    width = max((len(r.name) for r in sweep.runs), default=0)
    estimates = []
    for r in sweep.runs:
        state = states.get(r.name, "new")
        est = {"name": r.name, "state": state, **run_estimate(r, state)}
        estimates.append(est)
        if state == "finished":
            cost = "done"
        elif state == "new":
            cost = f"~{_span(est['cpu_seconds'])} CPU"
        elif est["progress_known"]:
            cost = f"~{_span(est['cpu_seconds_left'])} of {_span(est['cpu_seconds'])} CPU left"
        else:
            cost = f"~{_span(est['cpu_seconds'])} CPU (no status: counted in full)"
        params = " ".join(f"{k}={toml_literal(v)}" for k, v in r.parameters.items())
        progress = run_progress(r, state) if state != "new" else ""
        print(f"{r.name:<{width}}  [{state}]  {cost}  {params}"
              + (f"  ({progress})" if progress else ""), file=out)
    left = sum(e["cpu_seconds_left"] for e in estimates)
    whole = sum(e["cpu_seconds"] for e in estimates)
    capped = any(r.config.time.stop_at_steady for r in sweep.runs)
    print(f"total: ~{_span(left)} CPU to run ({_span(whole)} for all {len(estimates)} runs from "
          "the start" + ("; to each run's cap, a run that stops at its steady state takes less"
                         if capped else "") + ")", file=out)
    return estimates


def print_summary(estimates: Sequence[Mapping[str, Any]], *, workers: int, threads: int,
                  cores: int, scheduler: bool = False, out=None) -> Dict[str, float]:
    """The dry run's worker plan and summary line over every run of the queue (all sweep
    files, in order); returns the totals (cpu_seconds_left, wall_seconds)."""
    out = out or sys.stdout
    todo = [e for e in estimates if e["state"] != "finished"]
    walls = [e["wall_seconds_left"] for e in todo]
    wall = list_schedule(walls, workers) if walls else 0.0
    best = list_schedule(sorted(walls, reverse=True), workers) if walls else 0.0
    cpu = sum(e["cpu_seconds_left"] for e in todo)
    plural = lambda n, w: f"{n} {w}" + ("" if n == 1 else "s")  # noqa: E731
    where = ("on the scheduler's workers, sized here by --workers" if scheduler
             else f"on {cores} cores here")
    line = (f"plan: {plural(workers, 'worker')} x {plural(threads, 'thread')} per run {where}: "
            f"~{_span(wall)} wall, each run starting in queue order when a worker is free")
    if not todo:
        line = "plan: nothing to run"
    elif best < 0.99 * wall:
        line += f" (longest first: ~{_span(best)}; reorder the sweep file's runs for that)"
    if todo and not scheduler and workers * threads > cores:
        # the estimate's per-core rate assumes a core per thread
        line += f"; {workers * threads} threads on {cores} cores: slower than this"
    print(line, file=out)
    n = {k: sum(e["state"] == k for e in estimates) for k in ("finished", "resume", "extend",
                                                               "new")}
    part = n["resume"] + n["extend"]
    detail = ", ".join(f"{n[k]} to {k}" for k in ("resume", "extend") if n[k])
    print(f"summary: {n['finished']} finished, {part} partly done"
          + (f" ({detail})" if detail else "") + f", {n['new']} new, {len(estimates)} total; "
          f"~{cpu / 3600:.3g} CPU h, ~{wall / 3600:.3g} h wall", file=out)
    return {"cpu_seconds_left": cpu, "wall_seconds": wall}


def execute(sweep, *, executor, retries: int = 1, runner: Optional[List[str]] = None,
            quiet: bool = False, env: Optional[Dict[str, str]] = None):
    """Run every unfinished run of ``sweep`` (a Sweep, or a sequence of them: one queue in file
    order on one executor, so that no worker idles at the end of one file while the next has
    runs left); returns the final Index (a list of them for a sequence). ``executor`` is a
    PoolExecutor / DaskExecutor or a callable making one, called only when something is left
    to run (a cluster takes seconds to start)."""
    single = isinstance(sweep, Sweep)
    sweeps = [sweep] if single else list(sweep)
    seen: Dict[str, str] = {}
    for s in sweeps:
        for r in s.runs:
            if r.directory in seen:
                raise SweepError(f"{s.path or s.root}",
                                 f"run {r.name} writes into {r.directory}, as a run of "
                                 f"{seen[r.directory]} does: give the sweeps other roots")
            seen[r.directory] = s.path or s.root
    # every sweep is planned before anything runs: a stale root in the last file stops all
    states: Dict[str, str] = {}
    for s in sweeps:
        planned = plan(s)
        for r in s.runs:
            states[r.directory] = planned[r.name]
    indexes = [Index(s) for s in sweeps]
    index_of: Dict[str, Index] = {}
    todo: List[RunSpec] = []
    for s, index in zip(sweeps, indexes):
        for r in s.runs:
            index_of[r.directory] = index
            e = index.runs[r.name]
            if states[r.directory] == "finished":
                st = read_status(r.directory) or {}
                e.update(status="finished", wall_time=st.get("wall_time"), error=None)
                continue
            e["status"] = "queued"
            os.makedirs(r.directory, exist_ok=True)
            inp = os.path.join(r.directory, INPUT_NAME)
            text = config_to_toml(r.config)
            old = None
            with contextlib.suppress(OSError):
                with open(inp, encoding="utf-8") as fh:
                    old = fh.read()
            if old != text:
                write_text_atomic(inp, text, unique=True)  # a second sweep may write it too
            todo.append(r)

    def write_all():
        for index in indexes:
            index.write()

    write_all()
    result = indexes[0] if single else indexes
    total, n_done = len(todo), 0
    say = (lambda *a: None) if quiet else (lambda msg: print(f"sweep: {msg}", flush=True))
    n_runs = sum(len(s.runs) for s in sweeps)
    n_skip = n_runs - total
    files = "" if single else f" in {len(sweeps)} sweep files"
    if not todo:
        say(f"{n_runs} runs{files}, all finished already")
        return result
    try:
        if callable(executor) and not hasattr(executor, "submit"):
            executor = executor()
    except BaseException as exc:
        _mark_interrupted(index_of, todo, exc)
        raise
    say(f"{n_runs} runs{files}, {n_skip} already finished, {total} to run on "
        f"{executor.describe()}")
    attempts_now = {r.directory: 0 for r in todo}
    unstarted = {r.directory: 0 for r in todo}
    futures = {}

    def submit(r: RunSpec, count: bool = True, defer: bool = False):
        e = index_of[r.directory].runs[r.name]
        if count:
            attempts_now[r.directory] += 1
            e["attempts"] += 1
        task = {"name": r.name, "directory": r.directory,
                "config": os.path.join(r.directory, INPUT_NAME), "runner": runner,
                "attempt": e["attempts"], "env": env, "token": uuid.uuid4().hex,
                "extend": states[r.directory] == "extend", "defer_if_busy": defer}
        futures[executor.submit(run_one, task)] = (r, task["token"])

    def started(r: RunSpec, token: str) -> bool:
        try:
            with open(os.path.join(r.directory, ATTEMPT_NAME), encoding="utf-8") as fh:
                return fh.read() == token
        except OSError:
            return False

    # First pass: a run whose lock another sweep process holds (the same file started on a
    # second machine over a shared file system) is passed over, so the two processes share the
    # queue instead of one waiting behind the other; the second pass waits for it.
    for r in todo:
        submit(r, defer=True)
    write_all()  # the attempt counts, should the sweep itself be killed
    try:
        while futures:
            for fut in executor.wait_any(list(futures)):
                r, token = futures.pop(fut)
                index = index_of[r.directory]
                e = index.runs[r.name]
                try:
                    res = fut.result()
                except Exception as exc:  # the worker died, or the cluster went away
                    if not started(r, token) and unstarted[r.directory] < MAX_UNSTARTED_LOSSES:
                        unstarted[r.directory] += 1
                        say(f"{r.name} was queued on a worker that died; resubmitted")
                        submit(r, count=False)
                        continue
                    msg = str(exc).splitlines()[0].split(". ")[0] if str(exc) else ""
                    res = {"returncode": None, "error": f"worker lost: {type(exc).__name__}"
                                                        + (f": {msg}" if msg else ""),
                           "wall_time": None, "host": None, "skipped": False}
                if res.get("busy"):
                    e["status"] = "running elsewhere"
                    say(f"{r.name} is running in another sweep process; back to it after the "
                        "others")
                    submit(r, count=False)
                    index.write()
                    continue
                ok = res.get("error") is None and res.get("returncode") == 0
                e.update(returncode=res.get("returncode"), host=res.get("host"),
                         wall_time=res.get("wall_time"), error=res.get("error"))
                if res.get("skipped"):
                    e["attempts"] -= 1  # another process finished it meanwhile
                if ok:
                    e["status"] = "finished"
                    n_done += 1
                    say(f"[{n_done}/{total}] {r.name} finished"
                        + (f" in {e['wall_time']:.1f} s" if e["wall_time"] else "")
                        + (" (by another process)" if res.get("skipped") else ""))
                elif (res.get("returncode") != CONFIG_ERROR_EXIT
                      and attempts_now[r.directory] <= retries):
                    e["status"] = "retrying"
                    say(f"{r.name} failed ({e['error']}); retry {attempts_now[r.directory]} of "
                        f"{retries}")
                    submit(r)
                else:
                    e["status"] = "failed"
                    n_done += 1
                    say(f"[{n_done}/{total}] {r.name} FAILED: {e['error']} (log: {e['log']})")
                index.write()
    except BaseException as exc:
        _mark_interrupted(index_of, [r for r, _ in futures.values()], exc)
        raise
    return result


def _mark_interrupted(index_of: Mapping[str, Index], runs, exc: BaseException) -> None:
    why = str(exc) or type(exc).__name__
    touched = []
    for r in runs:
        index = index_of[r.directory]
        index.runs[r.name].update(status="interrupted", error=f"sweep interrupted ({why})")
        if index not in touched:
            touched.append(index)
    for index in touched:
        index.write()
