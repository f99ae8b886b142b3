"""Sweeps: grid expansion and names, the study's sweep files, and execution on the embedded Dask
cluster and the local pool: skip finished runs, resume killed ones, report failures.

Execution tests use tests/fake_runner.py (the runner's contract without physics) so they take
seconds; one slow test sends three tiny scenes through the real ``taichi_chute.run``."""
import contextlib
import csv
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap

import pytest

from taichi_chute import sweep as sw
from taichi_chute.sweep import cli as sweep_cli
from taichi_chute.config import load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FAKE = os.path.join(ROOT, "tests", "fake_runner.py")
FAKE_RUNNER = shlex.join([sys.executable, FAKE])
SWEEPS = os.path.join(ROOT, "runs", "sweeps")

# The smallest scene config_from_dict accepts; the fake runner never simulates it.
TINY_BASE = {
    "scene": {"n_particles": 60, "box_x": 4.0, "box_z": 4.0},
    "time": {"settle_time": 0.05, "duration": 0.1},
    "sampling": {"window": 0.05, "sample_interval": 0.01, "msd_lags": [0.01, 0.02]},
    "output": {"checkpoint_interval": 0.05},
}
TINY_SET = ["scene.n_particles=60", "scene.box_x=4.0", "scene.box_z=4.0",
            "time.settle_time=0.05", "time.duration=0.1", "sampling.window=0.05",
            "sampling.sample_interval=0.01", "sampling.msd_lags=[0.01, 0.02]",
            "output.checkpoint_interval=0.05"]


def _sweep(doc, **kw):
    doc = {"base": TINY_BASE, "root": "/tmp/unused-sweep-root", **doc}
    return sw.parse_sweep(doc, **kw)


def _write_sweep(tmp_path, body: str, plan=None, name="s.toml"):
    root = tmp_path / "out"
    path = tmp_path / name
    path.write_text(f'root = "{root}"\n' + textwrap.dedent(body))
    if plan is not None:
        root.mkdir(exist_ok=True)
        (root / "fake_plan.json").write_text(json.dumps(plan))
    return str(path), root


THREE = """
[base]
scene = {n_particles = 60, box_x = 4.0, box_z = 4.0}
time = {settle_time = 0.05, duration = 0.1}
sampling = {window = 0.05, sample_interval = 0.01, msd_lags = [0.01, 0.02]}
output = {checkpoint_interval = 0.05}
[[grid]]
product = {"scene.theta" = [20.0, 25.0, 29.0]}
"""
NAMES = ["theta20", "theta25", "theta29"]


def _cli(path, *extra, executor="dask", runner=FAKE_RUNNER, timeout=120):
    workers = [] if "--workers" in extra else ["--workers", "2"]
    cmd = [sys.executable, "-m", "taichi_chute.sweep", path, "--runner", runner,
           "--threads-per-run", "1", *workers, "--executor", executor, *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _index(root):
    with open(root / "index.json") as fh:
        return json.load(fh)["runs"]


def _starts(root, name):
    with open(root / name / "starts.jsonl") as fh:
        return [json.loads(line) for line in fh]


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _step(root, name):
    with contextlib.suppress(OSError, ValueError):
        with open(root / name / "status.json") as fh:
            return json.load(fh).get("step", 0)
    return 0


# ---- expansion ------------------------------------------------------------------------------

def test_product_is_cartesian_in_key_order_with_stable_names():
    doc = {"grid": [{"product": {"scene.species[1].density": [1.5, 3.0],
                                 "scene.theta": [25.0, 29]}}]}
    s = _sweep(doc)
    assert [r.name for r in s.runs] == ["density11.5_theta25", "density11.5_theta29",
                                        "density13_theta25", "density13_theta29"]
    assert s.runs[1].parameters == {"scene.species[1].density": 1.5, "scene.theta": 29}
    cfg = s.runs[3].config
    assert cfg.scene.species[1].density == 3.0 and cfg.scene.theta == 29.0
    assert cfg.output.directory == os.path.join("/tmp/unused-sweep-root", "density13_theta29")
    # the same file gives the same names (no hash of anything unstable, no dict-order noise)
    assert [r.name for r in _sweep(doc).runs] == [r.name for r in s.runs]


def test_zip_varies_together_labels_order_names_and_blocks_concatenate():
    doc = {"labels": {"scene.species[1].density": "rho", "scene.species[0].fraction": "fL",
                      "scene.species[1].fraction": "", "scene.theta": "theta"},
           "grid": [{"product": {"scene.species[1].density": [2.0], "scene.theta": [25.0]},
                     "zip": {"scene.species[0].fraction": [0.2, 0.5],
                             "scene.species[1].fraction": [0.8, 0.5]}},
                    {"set": {"scene.arrangement": "heavy_near_base"},
                     "name": "seg_{rho}_{fL:.1f}",
                     "product": {"scene.species[1].density": [10.0]},
                     "zip": {"scene.species[0].fraction": [0.3],
                             "scene.species[1].fraction": [0.7]}}]}
    s = _sweep(doc)
    assert [r.name for r in s.runs] == ["rho2_fL0.2_theta25", "rho2_fL0.5_theta25",
                                        "seg_10_0.3"]
    fr = [(r.config.scene.species[0].fraction, r.config.scene.species[1].fraction)
          for r in s.runs]
    assert fr == [(0.2, 0.8), (0.5, 0.5), (0.3, 0.7)]
    assert s.runs[2].config.scene.arrangement == "heavy_near_base"
    assert s.runs[2].parameters["scene.arrangement"] == "heavy_near_base"


def test_bare_dotted_keys_and_sweep_wide_set():
    # TOML turns {scene.theta = [...]} into nested tables; both spellings mean the same key
    s = _sweep({"set": {"scene": {"seed": 7}},
                "grid": [{"product": {"scene": {"theta": [21.0, 22.5]}}}]})
    assert [r.name for r in s.runs] == ["theta21", "theta22.5"]
    assert all(r.config.scene.seed == 7 for r in s.runs)


def test_a_sweep_without_grid_is_the_base_alone():
    (r,) = sw.parse_sweep({"base": TINY_BASE, "root": "/tmp/x", "set": {"scene.theta": 20.0}},
                          path="/somewhere/my sweep.toml").runs
    assert r.name == "my-sweep" and r.config.scene.theta == 20.0
    with pytest.raises(sw.SweepError, match=r"grid\[1\]: varies nothing; give it a name"):
        _sweep({"grid": [{"product": {"scene.theta": [20.0]}}, {"set": {"scene.seed": 3}}]})


def test_names_are_sanitised_unique_and_hashed_when_long():
    s = _sweep({"grid": [{"product": {"sampling.fields": [["packing_fraction", "velocity"]],
                                      "output.checkpoint_interval": [0.05]}}]})
    (r,) = s.runs
    assert r.name == "fieldspacking_fraction-velocity_checkpoint_interval0.05"
    long = {"grid": [{"product": {"sampling.msd_lags": [[0.01 * i for i in range(1, 5)]],
                                  "sampling.fields": [["packing_fraction", "velocity", "stress",
                                                       "granular_temperature", "msd"]]}}]}
    (r,) = _sweep(long).runs
    assert len(r.name) <= sw.MAX_NAME and r.name == _sweep(long).runs[0].name
    assert all(c.isalnum() or c in "._+=-" for c in r.name)
    (r,) = _sweep({"grid": [{"product": {"scene.seed": [1], "time.dt": [1e-5]},
                             "set": {"scene.box_x": 4.0}}]}).runs
    assert r.name == "seed1_dt1e-05"
    with pytest.raises(sw.SweepError, match="name used twice"):
        _sweep({"labels": {"scene.theta": "", "scene.seed": "s"},
                "grid": [{"product": {"scene.seed": [1], "scene.theta": [25.0, 29.0]}}]})


def test_bad_grids_fail_before_anything_runs():
    with pytest.raises(sw.SweepError, match=r"zip: lists must have equal lengths"):
        _sweep({"grid": [{"zip": {"scene.theta": [20.0, 25.0], "scene.seed": [1]}}]})
    with pytest.raises(sw.SweepError, match=r"grid\[0\]: scene.thetaa: unknown key; did you "
                                            r"mean scene.theta"):
        _sweep({"grid": [{"product": {"scene.thetaa": [20.0]}}]})
    with pytest.raises(sw.SweepError, match="expected a non-empty list"):
        _sweep({"grid": [{"product": {"scene.theta": 20.0}}]})
    with pytest.raises(sw.SweepError, match="output.directory is set by the sweep"):
        _sweep({"grid": [{"product": {"output.directory": ["a", "b"]}}]})
    with pytest.raises(sw.SweepError, match=r"grid\[0\].prodcut: unknown key"):
        _sweep({"grid": [{"prodcut": {"scene.theta": [20.0]}}]})
    # every expanded config is validated, and the message names the run and the key
    with pytest.raises(sw.SweepError, match=r"^run theta95: scene.theta: 95 is out of range"):
        _sweep({"grid": [{"product": {"scene.theta": [25.0, 95.0]}}]})
    # fractions varied alone no longer sum to one
    with pytest.raises(sw.SweepError, match=r"run fraction00.3: scene.species\[1\].fraction: "
                                            r"species fractions sum to 0.8"):
        _sweep({"grid": [{"product": {"scene.species[0].fraction": [0.3]}}]})
    with pytest.raises(sw.SweepError, match="--set scene.theta: is varied by the grid"):
        _sweep({"grid": [{"product": {"scene.theta": [25.0]}}]}, cli_overrides=["scene.theta=1"])


# ---- the study's sweep files ----------------------------------------------------------------

@pytest.mark.parametrize("name,n,folders", [("binary", 50, ["binary"]),
                                             ("configuration", 4, ["arrangement", "control",
                                                                   "binary"]),
                                             ("ternary", 4, ["ternary"])])
def test_study_sweep_files_dry_run_and_match_runs_configs(name, n, folders, capsys, tmp_path):
    path = os.path.join(SWEEPS, f"{name}.toml")
    assert sw.main([path, "--dry-run", "--root", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{n} runs under {tmp_path}"
    assert len(lines) == n + 4 and all("[new]" in ln for ln in lines[1:n + 1])
    assert lines[-1].startswith(f"summary: 0 finished, 0 partly done, {n} new, {n} total; ~")
    assert not os.listdir(tmp_path)  # a dry run writes nothing
    # the sweep reproduces the scene files of runs/ (they differ only in seed and directory)
    s = sw.load_sweep(path, root=str(tmp_path))
    for r in s.runs:
        src = [os.path.join(ROOT, "runs", f, r.name + ".toml") for f in folders]
        src = [p for p in src if os.path.exists(p)]
        if r.name.endswith("_mixed"):
            src = [os.path.join(ROOT, "runs", "binary", r.name[:-len("_mixed")] + ".toml")]
        assert src, f"no runs/ config for {r.name}"
        ref = load_config(src[0])
        diff = sw.changed_keys(ref, r.config)
        assert set(diff) <= {"scene.seed"}, (r.name, diff)


def test_the_study_depth_sweep_files_hold_the_33_runs_on_one_material(tmp_path):
    """The study's own sweep (binaries, starts, control, replicates) and its ternary file run as
    one queue on one contact set: a run may differ from another only in its species, angle,
    start, seed, cap and stopping rule, never in the material, time step, box or depth."""
    main = sw.load_sweep(os.path.join(SWEEPS, "study_depth.toml"), root=str(tmp_path))
    tern = sw.load_sweep(os.path.join(SWEEPS, "study_depth_ternary.toml"), root=str(tmp_path))
    assert len(main.runs) == 29 and len(tern.runs) == 4
    assert len({r.name for r in main.runs + tern.runs}) == 33
    ref = main.runs[0].config
    assert (ref.scene.n_particles, ref.scene.box_x, ref.scene.box_z) == (2500, 10.0, 10.0)
    species_keys = re.compile(r"^scene\.species\[\d\]\.")
    allowed = {"scene.theta", "scene.seed", "scene.arrangement", "time.duration",
               "time.stop_at_steady"}
    for r in main.runs + tern.runs:
        diff = {k for k in sw.changed_keys(ref, r.config) if not species_keys.match(k)}
        assert diff <= allowed, (r.name, diff - allowed)
    fractions = set()
    for r in tern.runs:
        sp = r.config.scene.species
        assert [s.density for s in sp] == [1.0, 2.0, 3.0] and {s.diameter for s in sp} == {1.0}
        assert r.config.scene.theta == 25.0
        fractions.add(tuple(round(s.fraction, 2) for s in sp))
        # a ternary's middle species settles last: each runs to a cap (no stop by the rule of
        # the study's commit), long enough for t0 + 4 tau of its light-heavy separation
        assert not r.config.time.stop_at_steady and r.config.time.duration >= 7000.0
    assert fractions == {(0.33, 0.33, 0.33), (0.7, 0.2, 0.1), (0.1, 0.7, 0.2), (0.2, 0.1, 0.7)}


# ---- execution ------------------------------------------------------------------------------

@pytest.mark.slow
def test_three_runs_on_local_cluster_complete_then_are_skipped(tmp_path):
    path, root = _write_sweep(tmp_path, THREE, plan={"default": {"steps": 3}})
    p = _cli(path)
    assert p.returncode == 0, p.stderr
    assert "dask local cluster, 2 workers x 1 threads" in p.stdout
    idx = _index(root)
    assert list(idx) == NAMES
    for name, e in idx.items():
        assert e["status"] == "finished" and e["attempts"] == 1 and e["error"] is None
        assert e["output"] == str(root / name / "profiles.nc") and os.path.exists(e["output"])
        assert e["wall_time"] > 0
        assert e["parameters"] == {"scene.theta": float(name[5:])}
        assert load_config(str(root / name / "config.toml")).scene.theta == float(name[5:])
    with open(root / "index.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == NAMES and {r["status"] for r in rows} == {"finished"}
    assert [float(r["scene.theta"]) for r in rows] == [20.0, 25.0, 29.0]

    p = _cli(path)
    assert p.returncode == 0, p.stderr
    assert "all finished already" in p.stdout
    for name in NAMES:
        assert len(_starts(root, name)) == 1  # not run again
    assert all(e["status"] == "finished" for e in _index(root).values())

    # results of another config under the same names are never skipped or resumed silently
    changed = path.replace(".toml", "_changed.toml")
    with open(path) as src, open(changed, "w") as dst:
        dst.write(src.read().replace("settle_time = 0.05", "settle_time = 0.06"))
    p = _cli(changed)
    assert p.returncode == 2 and "hold results of a different config" in p.stderr
    assert "time.settle_time" in p.stderr


@pytest.mark.slow
def test_failing_and_worker_crashing_runs_are_reported_and_retried(tmp_path):
    plan = {"default": {"steps": 3},
            "runs": {"theta20": {"fail": "boom: the bed exploded", "fail_at": 2},
                     "theta25": {"kill_parent": True, "steps": 4}}}
    path, root = _write_sweep(tmp_path, THREE, plan=plan)
    # One worker: every task is queued on it, so its death also fails tasks that never
    # started; those must be resubmitted without being counted or reported as failures.
    p = _cli(path, "--retries", "1", "--workers", "1")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "theta20: boom: the bed exploded" in p.stderr
    idx = _index(root)
    assert idx["theta20"]["status"] == "failed"
    assert idx["theta20"]["error"] == "boom: the bed exploded"
    assert idx["theta20"]["attempts"] == 2  # retried once, failed again
    assert idx["theta20"]["returncode"] == 1
    # the run that took its worker down was retried on a fresh worker, from its checkpoint
    assert idx["theta25"]["status"] == "finished" and idx["theta25"]["attempts"] == 2
    starts = _starts(root, "theta25")
    assert len(starts) == 2 and starts[1]["resume"] and starts[1]["step"] == 2
    assert "theta25 failed (worker lost: KilledWorker" in p.stdout
    assert idx["theta29"]["status"] == "finished" and idx["theta29"]["attempts"] == 1
    with open(root / "index.csv") as fh:
        rows = {r["name"]: r for r in csv.DictReader(fh)}
    assert rows["theta20"]["error"] == "boom: the bed exploded"
    # a later invocation tries the failed run again and leaves the finished ones alone
    plan["runs"].pop("theta20")
    (root / "fake_plan.json").write_text(json.dumps(plan))
    p = _cli(path, "--retries", "0", executor="pool")
    assert p.returncode == 0, p.stderr
    idx = _index(root)
    assert idx["theta20"]["status"] == "finished" and idx["theta20"]["attempts"] == 3
    assert _starts(root, "theta20")[-1] == {**_starts(root, "theta20")[-1], "resume": True}
    assert len(_starts(root, "theta29")) == 1


@pytest.mark.slow
def test_sigkilled_sweep_is_resumed_by_the_next_invocation(tmp_path, wait_for):
    plan = {"default": {"steps": 3}, "runs": {"theta25": {"steps": 40, "sleep": 0.05}}}
    path, root = _write_sweep(tmp_path, THREE, plan=plan)
    cmd = [sys.executable, "-m", "taichi_chute.sweep", path, "--runner", FAKE_RUNNER,
           "--threads-per-run", "1", "--workers", "2", "--executor", "dask"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: _step(root, "theta25") >= 5, 60, "theta25 to checkpoint")
    finally:
        proc.kill()
        proc.wait()
    pid = _starts(root, "theta25")[0]["pid"]
    # the run dies with its sweep rather than racing the next one for the directory
    wait_for(lambda: not _alive(pid), 20, "the orphaned run to die")
    killed_at = _step(root, "theta25")
    assert 5 <= killed_at < 40
    with open(root / "theta25" / "status.json") as fh:
        assert json.load(fh)["state"] == "running"  # as the kill left it

    p = _cli(path)
    assert p.returncode == 0, p.stdout + p.stderr
    starts = _starts(root, "theta25")
    assert len(starts) == 2 and starts[1]["resume"] and starts[1]["step"] >= killed_at - 1
    idx = _index(root)
    assert all(e["status"] == "finished" for e in idx.values())


@pytest.mark.slow
def test_killed_run_is_retried_with_resume_on_the_local_pool(tmp_path, wait_for):
    """The no-Dask path; SIGKILL of the run subprocess, not of the sweep."""
    plan = {"default": {"steps": 2}, "runs": {"theta29": {"steps": 40, "sleep": 0.05}}}
    path, root = _write_sweep(tmp_path, THREE, plan=plan)
    cmd = [sys.executable, "-m", "taichi_chute.sweep", path, "--runner", FAKE_RUNNER,
           "--threads-per-run", "1", "--workers", "2", "--executor", "pool", "--retries", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_for(lambda: _step(root, "theta29") >= 4, 60, "theta29 to checkpoint")
        os.kill(_starts(root, "theta29")[0]["pid"], signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out + err
    assert "local pool, 2 concurrent runs" in out
    assert "theta29 failed (killed by SIGKILL" in out
    idx = _index(root)
    assert idx["theta29"]["status"] == "finished" and idx["theta29"]["attempts"] == 2
    starts = _starts(root, "theta29")
    assert len(starts) == 2 and starts[1]["resume"] and starts[1]["step"] >= 4


def test_pool_fallback_without_dask_in_process(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sweep_cli, "have_dask", lambda: False)
    path, root = _write_sweep(tmp_path, THREE, plan={"default": {"steps": 1}})
    rc = sw.main([path, "--runner", FAKE_RUNNER, "--threads-per-run", "1", "--quiet"])
    assert rc == 0
    assert capsys.readouterr().out == ""
    assert all(e["status"] == "finished" for e in _index(root).values())
    # --scheduler without Dask is a usage error, not a silent local run
    assert sw.main([path, "--scheduler", "tcp://127.0.0.1:1"]) == 2


def test_auto_executor_is_the_local_pool_on_one_machine(tmp_path, monkeypatch, capsys):
    """With Dask installed, a sweep without --scheduler still runs on the local pool (an
    embedded LocalCluster's scheduler and worker processes cost a share of a core)."""
    monkeypatch.setattr(sweep_cli, "have_dask", lambda: True)
    path, root = _write_sweep(tmp_path, THREE, plan={"default": {"steps": 1}})
    assert sw.main([path, "--runner", FAKE_RUNNER, "--threads-per-run", "1",
                    "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "local pool" in out and "dask" not in out
    assert all(e["status"] == "finished" for e in _index(root).values())
    assert sw.main([path, "--scheduler", "tcp://127.0.0.1:1", "--executor", "pool"]) == 2


def test_more_busy_threads_than_cores_is_warned(tmp_path, monkeypatch, capsys):
    """Thread teams spin at barriers: runs x threads above the core count gets a warning that
    names the settings that fit."""
    monkeypatch.setattr(sweep_cli, "have_dask", lambda: False)
    monkeypatch.setattr(sweep_cli, "available_cores", lambda: 2)
    path, root = _write_sweep(tmp_path, THREE, plan={"default": {"steps": 1}})
    assert sw.main([path, "--runner", FAKE_RUNNER, "--threads-per-run", "2", "--workers", "2",
                    "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "2 runs x 2 threads on 2 cores" in err and "--workers 1" in err
    (tmp_path / "fits").mkdir()
    path, root = _write_sweep(tmp_path / "fits", THREE, plan={"default": {"steps": 1}})
    assert sw.main([path, "--runner", FAKE_RUNNER, "--threads-per-run", "1", "--workers", "2",
                    "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_existing_scheduler_by_scheduler_file(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    import logging
    path, root = _write_sweep(tmp_path, THREE, plan={"default": {"steps": 1}})
    # in-process workers are enough: the sweep only needs the scheduler's address
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  resources={"run": 1}, dashboard_address=None,
                                  silence_logs=logging.CRITICAL) as cluster, \
            distributed.Client(cluster) as client:
        sched = str(tmp_path / "scheduler.json")
        client.write_scheduler_file(sched)
        rc = sw.main([path, "--runner", FAKE_RUNNER, "--threads-per-run", "1",
                      "--scheduler", sched])
    assert rc == 0
    assert "dask scheduler" in capsys.readouterr().out
    assert all(e["status"] == "finished" for e in _index(root).values())


@pytest.mark.slow
def test_three_tiny_real_runs_through_the_runner(tmp_path):
    path, root = _write_sweep(tmp_path, """
        base = "%s"
        [[grid]]
        product = {"scene.theta" = [20.0, 25.0, 29.0]}
        """ % os.path.join(ROOT, "runs", "default.toml"))
    sets = [a for s in TINY_SET for a in ("--set", s)]
    real = shlex.join([sys.executable, "-m", "taichi_chute.run"])
    p = _cli(path, *sets, runner=real, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    import xarray as xr
    idx = _index(root)
    for name, e in idx.items():
        assert e["status"] == "finished" and e["attempts"] == 1
        with xr.open_dataset(e["output"]) as ds:
            assert ds.sizes["time"] == 2
        cfg = load_config(str(root / name / "config.toml"))
        assert cfg.scene.theta == float(name[5:]) and cfg.scene.n_particles == 60
    p = _cli(path, *sets, runner=real)
    assert p.returncode == 0 and "all finished already" in p.stdout


def _record_start(task):
    import time as _t
    with open(task["log"], "a", encoding="utf-8") as fh:
        fh.write(task["name"] + "\n")
    _t.sleep(0.05)
    return task["name"]


@pytest.mark.slow
def test_dask_runs_in_the_sweep_files_order(tmp_path):
    # one worker: the order in which runs start is the order they were submitted in
    from taichi_chute.sweep.executors import DaskExecutor
    log = tmp_path / "order.txt"
    ex = DaskExecutor(scheduler=None, workers=1, threads=1, quiet=True)
    try:
        names = [f"run{i:02d}" for i in range(12)]
        futs = [ex.submit(_record_start, {"name": n, "log": str(log)}) for n in names]
        left = list(futs)
        while left:
            done = ex.wait_any(left)
            left = [f for f in left if f not in done]
    finally:
        ex.close()
    assert log.read_text().split() == names


def test_dry_run_shows_each_runs_progress_and_whether_it_runs_now(tmp_path, capsys):
    """--dry-run on a root that holds results: a finished run's steady-state and wall time, an
    interrupted one's simulated time against its duration, 'running now' while a worker holds
    its lock, and the counts."""
    import fcntl
    from taichi_chute.io import run_paths
    path, root = _write_sweep(tmp_path, THREE)
    for name in NAMES[:2]:
        (root / name).mkdir(parents=True)
    (root / "theta20" / "status.json").write_text(json.dumps(
        {"state": "finished", "steady_state_time": 0.08, "wall_time": 12.3}))
    (root / "theta25" / "status.json").write_text(json.dumps(
        {"state": "running", "time": 0.05, "updated": "2026-12-18T18:00:00+00:00"}))
    open(run_paths(str(root / "theta25")).checkpoint, "wb").close()

    def lines():
        assert sw.main([path, "--dry-run"]) == 0
        return {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}

    out = lines()
    assert "[finished]" in out["theta20"] and "steady at t = 0.08, 12 s wall" in out["theta20"]
    assert "[resume]" in out["theta25"]
    assert "t = 0.05 of 0.1 (50 %), updated 2026-12-18T18:00:00+00:00" in out["theta25"]
    assert "running now" not in out["theta25"]
    assert out["theta29"].rstrip().endswith("scene.theta=29.0")  # new: nothing to report
    assert out["summary:"].startswith("summary: 1 finished, 1 partly done (1 to resume), 1 new, "
                                      "3 total; ~")
    with open(root / "theta25" / sw.LOCK_NAME, "w") as fh:  # a worker's lock, as run_one holds it
        fcntl.flock(fh, fcntl.LOCK_EX)
        assert "running now" in lines()["theta25"]
    assert "running now" not in lines()["theta25"]


def test_dry_run_projects_when_an_unfinished_run_can_be_steady(tmp_path, capsys):
    """An unfinished run's line carries the steady-state rule's projection and, with the run's
    rate, the wall time to it and to the cap: from the runner's status, or, where an older runner
    wrote none, from the run's Dataset so far."""
    import numpy as np
    import xarray as xr
    from taichi_chute.io import run_paths
    body = THREE.replace("duration = 0.1", "duration = 3000.0")
    path, root = _write_sweep(tmp_path, body)
    for name in NAMES[:2]:
        (root / name).mkdir(parents=True)
        open(run_paths(str(root / name)).checkpoint, "wb").close()
    (root / "theta20" / "status.json").write_text(json.dumps(
        {"state": "running", "time": 1010.0, "flow_time": 1000.0, "wall_per_time_unit": 1.8,
         "relaxation_time": 600.0, "steady_not_before": 2400.0}))
    # theta25: an older runner's status, and its Dataset: tau = 500 so far
    (root / "theta25" / "status.json").write_text(json.dumps({"state": "running", "time": 1000.0}))
    t1 = np.arange(1, 51) * 20.0
    sep = 1.5 * (1.0 - np.exp(-t1 / 500.0))
    xr.Dataset({"center_of_mass_y": (("time", "species"), np.column_stack([12 + sep, 12 - sep])),
                "time_bounds": (("time", "bnds"), np.column_stack([t1 - 20.0, t1]))},
               coords={"time": t1 - 10.0, "species": ["light", "heavy"]}
               ).to_netcdf(run_paths(str(root / "theta25")).profiles)
    assert sw.main([path, "--dry-run"]) == 0
    out = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert ("t = 1000 of 3000 (33 %), separation tau ~ 600 from the tilt: steady not before "
            "t ~ 2400, 1.8 s wall per time unit, ~0.7 h to t ~ 2400, ~1 h to the cap"
            in out["theta20"])
    tau = float(out["theta25"].split("separation tau ~ ")[1].split()[0])
    assert tau == pytest.approx(500.0, rel=0.02)
    assert "steady not before t ~ 2" in out["theta25"]  # 4 tau ~ 2000
    assert "wall per time unit" not in out["theta25"]  # no rate from an older runner
    # early in a run the fit's tau is set by curvature alone: no projection is offered
    (root / "theta20" / "status.json").write_text(json.dumps(
        {"state": "running", "flow_time": 150.0, "wall_per_time_unit": 1.8,
         "relaxation_time": 1.2e5, "steady_not_before": 4.8e5}))
    assert sw.main([path, "--dry-run"]) == 0
    line = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("theta20")][0]
    assert "too early to project the steady state (0.0013 of the fitted separation tau" in line
    assert "steady not before" not in line and "~1.4 h to the cap" in line


def test_a_longer_duration_extends_runs_that_ran_to_it_and_nothing_else(tmp_path, capsys):
    """time.duration is the one change a run survives: a finished run that ran to its old
    duration continues from its final checkpoint to the new one; a run that stopped at its
    steady state stays finished; a shorter duration, or a run to extend whose checkpoint is
    gone, is refused before anything runs."""
    body = THREE.replace("product = {\"scene.theta\" = [20.0, 25.0, 29.0]}",
                         "product = {\"scene.theta\" = [20.0, 25.0]}")
    body = body.replace("time = {settle_time = 0.05, duration = 0.1}",
                        "time = {settle_time = 0.05, duration = 0.1, stop_at_steady = true}")
    plan = {"default": {"steps": "duration", "sleep": 0.01},
            "runs": {"theta25": {"steady_at": 1}}}
    path, root = _write_sweep(tmp_path, body, plan=plan)
    p = _cli(path, executor="pool")
    assert p.returncode == 0, p.stderr
    assert _starts(root, "theta20")[-1]["step"] == 0 and _step(root, "theta20") == 2

    longer = path.replace(".toml", "_longer.toml")
    with open(path) as src, open(longer, "w") as dst:
        dst.write(src.read().replace("duration = 0.1", "duration = 0.2"))
    assert sw.main([longer, "--dry-run"]) == 0
    out = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert "[extend]" in out["theta20"] and "[finished]" in out["theta25"]
    assert out["summary:"].startswith("summary: 1 finished, 1 partly done (1 to extend), 0 new, "
                                      "2 total; ~")

    p = _cli(longer, executor="pool")
    assert p.returncode == 0, p.stderr
    starts = _starts(root, "theta20")
    assert len(starts) == 2 and starts[-1]["resume"] and starts[-1]["step"] == 2
    assert _step(root, "theta20") == 4  # two more windows: 0.2 / 0.05
    assert load_config(str(root / "theta20" / "config.toml")).time.duration == 0.2
    assert len(_starts(root, "theta25")) == 1  # steady at its first window: not run again
    assert all(e["status"] == "finished" for e in _index(root).values())
    p = _cli(longer, executor="pool")
    assert p.returncode == 0 and "all finished already" in p.stdout
    assert len(_starts(root, "theta20")) == 2

    # shorter than what ran: refused
    with open(path) as src, open(path.replace(".toml", "_short.toml"), "w") as dst:
        dst.write(src.read().replace("duration = 0.1", "duration = 0.05"))
    p = _cli(path.replace(".toml", "_short.toml"), executor="pool")
    assert p.returncode == 2 and "extended, not shortened" in p.stderr
    # longer again, but the final checkpoint is gone: nothing to continue from
    os.remove(root / "theta20" / "checkpoint.npz")
    with open(path) as src, open(path.replace(".toml", "_longest.toml"), "w") as dst:
        dst.write(src.read().replace("duration = 0.1", "duration = 0.3"))
    p = _cli(path.replace(".toml", "_longest.toml"), executor="pool")
    assert p.returncode == 2 and "no checkpoint to continue from" in p.stderr
    assert len(_starts(root, "theta20")) == 2


def test_lifting_the_steady_state_stop_extends_a_run_that_stopped_there(tmp_path, capsys):
    """time.stop_at_steady true -> false carries a run that stopped at its steady state on to
    its duration from its final checkpoint; imposing the stop on a run that went past it is
    refused."""
    body = THREE.replace("product = {\"scene.theta\" = [20.0, 25.0, 29.0]}",
                         "product = {\"scene.theta\" = [25.0]}")
    body = body.replace("time = {settle_time = 0.05, duration = 0.1}",
                        "time = {settle_time = 0.05, duration = 0.2, stop_at_steady = true}")
    plan = {"default": {"steps": "duration", "sleep": 0.01, "steady_at": 1}}
    path, root = _write_sweep(tmp_path, body, plan=plan)
    assert _cli(path, executor="pool").returncode == 0
    assert _step(root, "theta25") == 1  # stopped at its steady state
    lifted = path.replace(".toml", "_lifted.toml")
    with open(path) as src, open(lifted, "w") as dst:
        dst.write(src.read().replace("stop_at_steady = true", "stop_at_steady = false"))
    (root / "fake_plan.json").write_text(json.dumps({"default": {"steps": "duration",
                                                                 "sleep": 0.01}}))
    assert sw.main([lifted, "--dry-run"]) == 0
    assert "[extend]" in capsys.readouterr().out
    p = _cli(lifted, executor="pool")
    assert p.returncode == 0, p.stderr
    assert _starts(root, "theta25")[-1] == {**_starts(root, "theta25")[-1], "resume": True,
                                            "step": 1}
    assert _step(root, "theta25") == 4  # on to its duration: 0.2 / 0.05 windows
    assert not load_config(str(root / "theta25" / "config.toml")).time.stop_at_steady
    assert "all finished already" in _cli(lifted, executor="pool").stdout
    p = _cli(path, executor="pool")  # the stop again, on a run that went past it
    assert p.returncode == 2 and "lifted, not imposed" in p.stderr


def test_runs_kept_without_the_sweep_input_are_compared_through_their_config(tmp_path, capsys):
    """results/ keeps a run's config.toml, not the sweep's expanded input: a root rebuilt from
    it is still checked against the sweep, so a changed config is refused (or extended) and not
    skipped as finished."""
    body = THREE.replace("product = {\"scene.theta\" = [20.0, 25.0, 29.0]}",
                         "product = {\"scene.theta\" = [20.0, 25.0]}")
    path, root = _write_sweep(tmp_path, body, plan={"default": {"steps": "duration",
                                                                "sleep": 0.01}})
    assert _cli(path, executor="pool").returncode == 0
    for name in ("theta20", "theta25"):
        os.remove(root / name / sw.INPUT_NAME)
    capsys.readouterr()
    assert sw.main([path, "--dry-run"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == ("summary: 2 finished, 0 partly done, "
                                                         "0 new, 2 total; ~0 CPU h, ~0 h wall")

    def variant(suffix, old, new):
        out = path.replace(".toml", f"_{suffix}.toml")
        with open(path) as src, open(out, "w") as dst:
            dst.write(src.read().replace(old, new))
        return out

    longer = variant("longer", "duration = 0.1", "duration = 0.2")
    assert sw.main([longer, "--dry-run"]) == 0
    assert "summary: 0 finished, 2 partly done (2 to extend), 0 new, 2 total" in \
        capsys.readouterr().out
    denser = variant("denser", "n_particles = 60", "n_particles = 80")
    assert sw.main([denser, "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "2 run directories hold results of a different config" in err
    assert "theta20 (scene.n_particles)" in err


def test_several_sweep_files_make_one_queue(tmp_path, monkeypatch, capsys):
    """Two sweep files in one invocation: one queue in file order on one pool, so the second
    file's runs start while the first file's long run still computes (not after it); each file
    keeps its own root and index; one root for two files, or --root with two, is refused."""
    monkeypatch.setattr(sweep_cli, "have_dask", lambda: False)
    paths = []
    for name, grid, plan in (
            ("a", 'product = {"scene.theta" = [25.0]}',
             {"default": {"steps": 8, "sleep": 0.25}}),
            ("b", 'product = {"scene.theta" = [20.0, 29.0]}',
             {"default": {"steps": 1, "sleep": 0.05}})):
        root = tmp_path / f"out_{name}"
        root.mkdir()
        (root / "fake_plan.json").write_text(json.dumps(plan))
        body = THREE.split("[[grid]]")[0] + "[[grid]]\n" + grid + "\n"
        p = tmp_path / f"{name}.toml"
        p.write_text(f'root = "{root}"\n' + textwrap.dedent(body))
        paths.append(str(p))
    assert sw.main(paths + ["--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"1 runs under {tmp_path / 'out_a'}" in out and f"2 runs under {tmp_path / 'out_b'}" in out
    assert sw.main(paths + ["--runner", FAKE_RUNNER, "--threads-per-run", "1", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "3 runs in 2 sweep files, 0 already finished, 3 to run" in out
    a, b = _index(tmp_path / "out_a"), _index(tmp_path / "out_b")
    assert list(a) == ["theta25"] and list(b) == ["theta20", "theta29"]
    assert all(e["status"] == "finished" for e in [*a.values(), *b.values()])
    done = lambda root, n: os.path.getmtime(root / n / "profiles.nc")
    assert max(done(tmp_path / "out_b", n) for n in b) < done(tmp_path / "out_a", "theta25")
    assert sw.main(paths + ["--runner", FAKE_RUNNER, "--quiet"]) == 0  # all finished: skipped
    assert all(len(_starts(tmp_path / "out_b", n)) == 1 for n in b)
    # refused before anything runs
    assert sw.main(paths + ["--root", str(tmp_path / "elsewhere")]) == 2
    assert "--root needs a single sweep file" in capsys.readouterr().err
    same = tmp_path / "same.toml"
    same.write_text(open(paths[1]).read())
    assert sw.main([paths[1], str(same), "--runner", FAKE_RUNNER, "--quiet"]) == 2
    assert "give the sweeps other roots" in capsys.readouterr().err


def test_two_sweep_processes_on_one_file_share_its_runs(tmp_path):
    """The same sweep started twice (two machines over a shared file system): a run the other
    process holds is passed over and come back to, so the processes split the runs between
    them instead of one waiting behind the other, and every run computes once."""
    grid = 'product = {"scene.theta" = [20.0, 21.0, 22.0, 23.0, 24.0, 25.0]}'
    body = THREE.split("[[grid]]")[0] + "[[grid]]\n" + grid + "\n"
    path, root = _write_sweep(tmp_path, body, plan={"default": {"steps": 4, "sleep": 0.25}})
    cmd = [sys.executable, "-m", "taichi_chute.sweep", path, "--runner", FAKE_RUNNER,
           "--threads-per-run", "1", "--workers", "1", "--executor", "pool"]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    names = [f"theta{t}" for t in range(20, 26)]
    assert all(len(_starts(root, n)) == 1 for n in names)  # each computed once
    ran = [{n for n in names if re.search(rf"\] {n} finished in [0-9.]+ s$", out, re.M)}
           for out, _ in outs]
    assert ran[0] and ran[1] and not ran[0] & ran[1] and ran[0] | ran[1] == set(names), outs
    assert all(e["status"] == "finished" for e in _index(root).values())


def test_index_paths_are_relative_to_the_repository_holding_the_root(tmp_path):
    """A committed index names its runs by paths inside the repository, whatever machine made
    it; a root outside any repository keeps absolute paths."""
    from taichi_chute.sweep.index import Index
    repo = tmp_path / "checkout"
    (repo / ".git").mkdir(parents=True)
    root = repo / "results" / "set"
    path = repo / "runs" / "s.toml"
    path.parent.mkdir()
    path.write_text(f'root = "{root}"\n' + textwrap.dedent(THREE))
    s = sw.load_sweep(str(path))
    ix = Index(s)
    ix.write()
    with open(root / "index.json") as fh:
        doc = json.load(fh)
    assert doc["paths_relative_to"] == "repository root"
    assert doc["sweep"] == os.path.join("runs", "s.toml")
    assert doc["root"] == os.path.join("results", "set")
    for name, e in doc["runs"].items():
        assert e["directory"] == os.path.join("results", "set", name)
        assert e["output"] == os.path.join("results", "set", name, "profiles.nc")
        assert e["log"] == os.path.join("results", "set", name, "sweep.log")
    with open(root / "index.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["output"] for r in rows] == [os.path.join("results", "set", n, "profiles.nc")
                                           for n in NAMES]
    # outside a repository: absolute, as before
    plain = tmp_path / "plain"
    plain.mkdir()
    out, _ = _write_sweep(plain, THREE)
    ix = Index(sw.load_sweep(out))
    ix.write()
    with open(tmp_path / "plain" / "out" / "index.json") as fh:
        doc = json.load(fh)
    assert doc["paths_relative_to"] is None
    assert doc["runs"]["theta20"]["output"] == str(tmp_path / "plain" / "out" / "theta20" /
                                                   "profiles.nc")


def test_committed_indexes_hold_relative_paths():
    import glob
    files = glob.glob(os.path.join(ROOT, "results", "**", "index.json"), recursive=True)
    assert files
    for f in files:
        with open(f) as fh:
            doc = json.load(fh)
        for name, e in doc["runs"].items():
            for key in ("directory", "output", "log"):
                if e.get(key):
                    assert not os.path.isabs(e[key]), (f, name, key, e[key])
                    assert e[key].startswith("results" + os.sep), (f, name, key, e[key])
    for f in glob.glob(os.path.join(ROOT, "results", "**", "index.csv"), recursive=True):
        with open(f) as fh:
            for row in csv.DictReader(fh):
                assert not os.path.isabs(row["output"]), (f, row["name"])
