"""Stand-in for ``python -m taichi_chute.run`` with the same contract (config + --set +
--resume + --quiet; writes status.json, checkpoint.npz, config.toml, profiles.nc into
output.directory; exit 0 / non-zero / 2 on a config error), but no physics, so the sweep tests
take seconds.

What each run does comes from ``<root>/fake_plan.json`` (root = the parent of the run's output
directory): ``{"default": {...}, "runs": {NAME: {...}}}`` with keys
  steps (int, 3; or "duration": one step per sampling window of time.duration, so a longer
  duration means more steps), sleep (s per step, 0.05),
  steady_at (int: stop there as steady, as time.stop_at_steady does; status steady_state_time),
  fail (str: fail with this error at step fail_at, default 1),
  kill_parent (true: SIGKILL the parent process, e.g. a Dask worker, after checkpointing step
  kill_at, default 2, on the first attempt only).
Every start appends ``{"resume": bool, "step": int, "pid": int}`` to ``DIR/starts.jsonl`` and
the current step goes to ``DIR/checkpoint.npz``.
"""
import argparse
import json
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# not taichi_chute.io: xarray's import would dominate the start-up of a fake run
from taichi_chute.config import ConfigError, config_to_toml, load_config  # noqa: E402


def _write_atomic(path, text):
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _status(d, state, error=None, **info):
    _write_atomic(os.path.join(d, "status.json"),
                  json.dumps({"state": state, "error": error, **info}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = cfg.output.directory
    name = os.path.basename(os.path.normpath(d))
    try:
        with open(os.path.join(os.path.dirname(os.path.normpath(d)), "fake_plan.json")) as fh:
            plan = json.load(fh)
    except FileNotFoundError:
        plan = {}
    p = dict(plan.get("default", {}))
    p.update(plan.get("runs", {}).get(name, {}))
    steps = p.get("steps", 3)
    steps = (int(round(cfg.time.duration / cfg.sampling.window)) if steps == "duration"
             else int(steps))
    sleep = float(p.get("sleep", 0.05))
    steady_at = p.get("steady_at")
    os.makedirs(d, exist_ok=True)
    checkpoint = os.path.join(d, "checkpoint.npz")  # JSON inside; only the name matters

    step = 0
    if args.resume and os.path.exists(checkpoint):
        with open(checkpoint) as fh:
            step = json.load(fh)["step"]
    starts = os.path.join(d, "starts.jsonl")
    first_attempt = not os.path.exists(starts)
    with open(starts, "a") as fh:
        fh.write(json.dumps({"resume": args.resume, "step": step, "pid": os.getpid()}) + "\n")
    _write_atomic(os.path.join(d, "config.toml"), config_to_toml(cfg))
    t0 = time.time()
    _status(d, "running", wall_time=0.0, step=step, steps=steps)
    print(f"fake run {name}: start at step {step} of {steps}", flush=True)
    steady_time = None
    while step < steps:
        if steady_at is not None and step >= int(steady_at):
            steady_time = step * cfg.sampling.window
            break
        time.sleep(sleep)
        step += 1
        if p.get("fail") and step >= int(p.get("fail_at", 1)):
            msg = str(p["fail"])
            print(f"fake run {name}: {msg}", file=sys.stderr, flush=True)
            _status(d, "failed", error=msg, wall_time=time.time() - t0, step=step)
            return 1
        _write_atomic(checkpoint, json.dumps({"step": step}))
        _status(d, "running", wall_time=time.time() - t0, step=step, steps=steps)
        if p.get("kill_parent") and first_attempt and step == int(p.get("kill_at", 2)):
            os.kill(os.getppid(), signal.SIGKILL)
            time.sleep(30)  # the kernel's parent-death signal ends us
    with open(os.path.join(d, "profiles.nc"), "wb") as fh:
        fh.write(b"fake")
    _status(d, "finished", wall_time=time.time() - t0, step=step, steps=steps,
            steady_state_time=steady_time)
    return 0


if __name__ == "__main__":
    sys.exit(main())
