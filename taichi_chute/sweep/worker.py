"""One run of a sweep, executed on a worker: a ``python -m taichi_chute.run`` subprocess under
the run directory's lock, its output appended to ``sweep.log``, its outcome a plain dict."""
from __future__ import annotations

import datetime as _dt
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any, Dict, Optional

from ..io import read_status, run_paths, write_text_atomic

INPUT_NAME = "sweep-input.toml"  # the expanded config handed to the runner
LOG_NAME = "sweep.log"           # the runner's stdout + stderr, appended per attempt
LOCK_NAME = ".sweep.lock"
ATTEMPT_NAME = ".sweep-attempt"  # token of the last attempt that got as far as starting
# The runner's exit status for a bad config: the same failure every time, so never retried.
CONFIG_ERROR_EXIT = 2


def _die_with_parent_fn():
    """A preexec_fn that has the kernel SIGKILL the run when the thread that started it dies,
    so a worker lost to a crash or to a killed sweep does not leave an orphan run writing into
    a directory that the retry is about to use. Linux only; elsewhere the lock file still
    keeps a second copy out."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def fn():
        prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)
    return fn


def _log_tail(path: str, start: int, n: int = 4000) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            end = fh.tell()
            fh.seek(max(start, end - n))
            return fh.read().decode("utf-8", "replace")
    except OSError:
        return ""


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in text.replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


# Runs started by this process, so a local pool can stop them when the sweep is interrupted
# (their parent-death signal fires only when the sweep process itself dies).
_LIVE: set = set()
_LIVE_LOCK = threading.Lock()


def _mtime(path: str) -> Optional[int]:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return None


def _extended(task: Dict[str, Any]) -> bool:
    """Did the finished run already run under the task's config (its longer duration, its lifted
    steady-state stop)? Its config.toml is the config of its last invocation."""
    from ..config import ConfigError, load_config
    try:
        ran = load_config(run_paths(task["directory"]).config)
        want = load_config(task["config"])
    except (ConfigError, OSError):
        return False
    return (float(ran.time.duration) >= float(want.time.duration)
            and bool(ran.time.stop_at_steady) == bool(want.time.stop_at_steady))


def run_one(task: Dict[str, Any]) -> Dict[str, Any]:
    """Run one config to completion (or failure) in a subprocess; returns a plain dict.

    Holds ``DIR/.sweep.lock`` for the run's lifetime (the subprocess inherits it), so a second
    sweep, or a retry racing a run orphaned by a lost client, waits instead of writing into the
    same directory. With ``task["defer_if_busy"]`` a held lock returns at once with
    ``busy=True`` instead (another sweep process is computing this run: the caller does other
    runs first and comes back)."""
    import fcntl

    d = task["directory"]
    paths = run_paths(d)
    os.makedirs(d, exist_ok=True)
    runner = task.get("runner") or [sys.executable, "-m", "taichi_chute.run"]
    log = os.path.join(d, LOG_NAME)
    res: Dict[str, Any] = {"name": task["name"], "host": socket.gethostname(),
                           "returncode": None, "status": None, "resumed": False,
                           "skipped": False, "busy": False, "error": None, "wall_time": None}
    fd = os.open(os.path.join(d, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if task.get("defer_if_busy"):
                res["busy"] = True
                return res
            fcntl.flock(fd, fcntl.LOCK_EX)
        if task.get("token"):
            write_text_atomic(os.path.join(d, ATTEMPT_NAME), task["token"])
        status = read_status(d)
        # a run to extend says finished (at its old duration, or at a steady state that no
        # longer stops it): it continues from its final checkpoint, unless it has already run
        # under the new config (a retry, or a second sweep, got there first)
        extending = task.get("extend") and os.path.exists(paths.checkpoint) and not (
            status and status.get("state") == "finished" and _extended(task))
        if status and status.get("state") == "finished" and not extending:
            res.update(skipped=True, returncode=0, status=status,
                       wall_time=status.get("wall_time"))
            return res
        resume = os.path.exists(paths.checkpoint)
        before = _mtime(paths.status)
        cmd = list(runner) + [task["config"]] + (["--resume"] if resume else []) + ["--quiet"]
        with open(log, "ab") as fh:
            start = fh.tell()
            stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            fh.write(f"=== {stamp} attempt {task.get('attempt', 1)} on {res['host']}: "
                     f"{shlex.join(cmd)}\n".encode())
            fh.flush()
            t0 = time.monotonic()
            env = dict(os.environ)
            env.update(task.get("env") or {})
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh,
                                    stderr=subprocess.STDOUT, pass_fds=(fd,), env=env,
                                    preexec_fn=_die_with_parent_fn())
            with _LIVE_LOCK:
                _LIVE.add(proc)
            try:
                rc = proc.wait()
            except BaseException:
                proc.kill()
                proc.wait()
                raise
            finally:
                with _LIVE_LOCK:
                    _LIVE.discard(proc)
            elapsed = time.monotonic() - t0
        # a status.json this attempt never rewrote (it died first) holds an earlier attempt's
        # error, which must not be reported as this one's
        status = read_status(d) if _mtime(paths.status) != before else None
        res.update(returncode=rc, status=status, resumed=resume)
        state = status.get("state") if status else None
        res["wall_time"] = (status or {}).get("wall_time") if state == "finished" else elapsed
        if rc == 0 and state == "finished":
            return res
        tail = _last_line(_log_tail(log, start))
        if rc == 0:
            res["error"] = f"runner exited 0 but status.json says {state or 'nothing'}"
        elif state == "failed" and status.get("error"):
            res["error"] = str(status["error"])
        elif rc < 0:
            try:
                sig = signal.Signals(-rc).name
            except ValueError:
                sig = f"signal {-rc}"
            res["error"] = f"killed by {sig}" + (f"; last output: {tail}" if tail else "")
        else:
            res["error"] = f"exit status {rc}" + (f": {tail}" if tail else "")
        return res
    finally:
        os.close(fd)
