"""A resume never rewrites history: a changed physical setting is refused before anything is
written (every file of the run byte-identical, the run still resumable), allowed changes are
appended to the Dataset's CF history, and the coordinates are the requested times exactly."""
import hashlib
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

TINY = ["--set", "scene.n_particles=200", "--set", "scene.box_x=5", "--set", "scene.box_z=5",
        "--set", "time.settle_time=0.6", "--set", "time.duration=1.2",
        "--set", "sampling.window=0.3", "--set", "sampling.msd_lags=[0.1,0.2]",
        "--set", "output.checkpoint_interval=0.25", "--set", "engine.threads=2",
        "--set", "contact.softening=1", "--set", "time.steps_per_contact=50"]


def _run(args, cwd, timeout=600):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, "-m", "taichi_chute.run", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=env)


def _hashes(directory):
    out = {}
    for d, _, files in os.walk(directory):
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, directory)] = hashlib.sha256(fh.read()).hexdigest()
    return out


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """One finished tiny run (4 windows of 0.3), copied by each test that resumes it."""
    base = tmp_path_factory.mktemp("base")
    out = base / "run"
    p = _run([*TINY, "--quiet", "--no-plot", "--output", str(out)], cwd=base)
    assert p.returncode == 0, p.stderr
    return out


def _copy(finished_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(finished_run, dst)
    return dst


# key, --set value, the checkpoint's value and the requested one as the message shows them
REFUSED = [
    ("scene.theta", "scene.theta=27", "25.0", "27.0"),
    ("scene.n_particles", "scene.n_particles=150", "200", "150"),
    ("scene.species[1].density", "scene.species[1].density=5", "3.0", "5.0"),
    ("scene.seed", "scene.seed=3", "0", "3"),
    ("contact.k_n", "contact.k_n=1e5", "200000.0", "100000.0"),
    ("contact.friction", "contact.friction=0.3", "0.5", "0.3"),
    ("time.steps_per_contact", "time.steps_per_contact=40", "50.0", "40.0"),
    ("time.settle_time", "time.settle_time=0.5", "0.6", "0.5"),
    ("time.tilt_time", "time.tilt_time=0.1", "0.0", "0.1"),
    ("time.dt", "time.dt=5e-5", "unset", "5e-05"),
    ("sampling.strip_width", "sampling.strip_width=0.5", "1.0", "0.5"),
    ("sampling.window", "sampling.window=0.6", "0.3", "0.6"),
    ("sampling.sample_interval", "sampling.sample_interval=0.05", "0.1", "0.05"),
    ("sampling.msd_lags", "sampling.msd_lags=[0.1]", "[0.1, 0.2]", "[0.1]"),
    ("engine.precision", "engine.precision=f32", '"f64"', '"f32"'),
    ("engine.skin", "engine.skin=0.15", "0.3", "0.15"),
]


@pytest.mark.slow
@pytest.mark.parametrize("key,setting,was,want", REFUSED, ids=[r[0] for r in REFUSED])
def test_a_changed_setting_is_refused_and_nothing_is_written(finished_run, tmp_path, key,
                                                              setting, was, want):
    run = _copy(finished_run, tmp_path)
    before = _hashes(run)
    p = _run([*TINY, "--quiet", "--no-plot", "--resume", "--set", setting, "--output",
              str(run)], cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert len(lines) == 1, p.stderr
    line = lines[0]
    assert line.startswith(f"error: {key}: the checkpoint's run has {was}, {want} requested"), line
    assert _hashes(run) == before


@pytest.mark.slow
def test_a_refused_resume_leaves_the_run_resumable_and_extensions_are_recorded(finished_run,
                                                                              tmp_path):
    run = _copy(finished_run, tmp_path)
    with xr.open_dataset(run / "profiles.nc") as ds:
        first = ds.load()
    assert len(first.attrs["history"].splitlines()) == 1
    assert "created" in first.attrs["history"] and "x64/f64, threads 2" in first.attrs["history"]
    # the reported failure of issue: a changed particle count once rewrote config.toml first,
    # then died in the restore, and left a run that no plain --resume could continue
    p = _run([*TINY, "--quiet", "--no-plot", "--resume", "--set", "scene.n_particles=500",
              "--output", str(run)], cwd=tmp_path)
    assert p.returncode == 2 and "scene.n_particles" in p.stderr
    longer = [a if a != "time.duration=1.2" else "time.duration=1.8" for a in TINY]
    longer = [a if a != "engine.threads=2" else "engine.threads=1" for a in longer]
    p = _run([*longer, "--quiet", "--no-plot", "--resume", "--set",
              "output.checkpoint_interval=0.5", "--output", str(run)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    with xr.open_dataset(run / "profiles.nc") as ds:
        ext = ds.load()
    assert ext.sizes["time"] == 6
    for name in first.data_vars:  # the recorded windows are untouched
        np.testing.assert_array_equal(ext[name].values[:4], first[name].values, err_msg=name)
    hist = ext.attrs["history"].splitlines()
    assert len(hist) == 2 and hist[0] == first.attrs["history"]
    assert "resumed at window 4" in hist[1]
    for change in ("time.duration 1.2 -> 1.8", "engine.threads 2 -> 1",
                   "output.checkpoint_interval 0.25 -> 0.5"):
        assert change in hist[1], hist[1]
    assert "x64/f64, threads 1" in hist[1]
    assert hist[1][:4].isdigit() and "T" in hist[1].split(":")[0]  # ISO 8601 first
    assert ext.attrs["created"] == first.attrs["created"]
    from taichi_chute.config import config_from_toml
    assert config_from_toml(ext.attrs["config"]).time.duration == 1.8
    assert config_from_toml((run / "config.toml").read_text()).time.duration == 1.8


@pytest.mark.slow
def test_a_checkpoint_without_a_recorded_config_is_checked_against_the_dataset(finished_run,
                                                                              tmp_path):
    """Checkpoints written before they carried their config fall back to the Dataset's."""
    from taichi_chute.io import read_checkpoint, write_checkpoint
    run = _copy(finished_run, tmp_path)
    arrays, meta = read_checkpoint(str(run / "checkpoint.npz"))
    assert "config" in meta
    del meta["config"]
    write_checkpoint(str(run / "checkpoint.npz"), arrays, meta)
    before = _hashes(run)
    p = _run([*TINY, "--quiet", "--no-plot", "--resume", "--set", "scene.theta=27",
              "--output", str(run)], cwd=tmp_path)
    assert p.returncode == 2 and "scene.theta: the checkpoint's run has 25.0" in p.stderr
    assert _hashes(run) == before


@pytest.mark.slow
def test_coordinates_are_the_requested_times(finished_run, tmp_path):
    with xr.open_dataset(finished_run / "profiles.nc") as ds:
        ds = ds.load()
    np.testing.assert_array_equal(ds["time_bounds"].values,
                                  [[0.0, 0.3], [0.3, 0.6], [0.6, 0.9], [0.9, 1.2]])
    np.testing.assert_array_equal(ds["lag"].values, [0.1, 0.2])
    assert float(ds.sel(time=0.45)["center_of_mass_y"].sel(species="light")) > 0
    assert ds["msd_y"].sel(lag=0.1).sizes["time"] == 4
    a = ds.attrs
    assert a["sample_interval"] == 0.1 and a["window"] == 0.3
    # whole steps: the step divides the interval, and the bounds are recorded in steps
    assert a["sample_steps"] * a["dt"] == pytest.approx(0.1, rel=1e-12)
    assert a["window_steps"] == 3 * a["sample_steps"]
    np.testing.assert_array_equal(a["lag_steps"], [a["sample_steps"], 2 * a["sample_steps"]])
    assert a["time_coordinates"].startswith("exact")
    np.testing.assert_allclose(ds["fraction"].values, [0.5, 0.5])
    # --dry-run says the same before any run
    p = _run([*TINY, "--dry-run", "--output", str(tmp_path / "dry")], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    assert rep["dt"] == a["dt"]
    smp = rep["sampling"]
    assert smp["exact"] is True and smp["window"] == 0.3 and smp["msd_lags"] == [0.1, 0.2]
    assert smp["sample_steps"] == a["sample_steps"] and smp["window_steps"] == a["window_steps"]
    assert rep["dt"] <= rep["dt_contact_rule"]
    assert not (tmp_path / "dry").exists()


def test_resumable_keys_are_exactly_the_ones_that_cannot_change_the_record():
    from taichi_chute.config import (ConfigError, RESUMABLE_KEYS, describe_changes, load_config,
                                     resume_changes)
    base = load_config(None)
    allowed = {"time.duration": "400", "time.stop_at_steady": "true",
               "output.directory": '"elsewhere"', "output.checkpoint_interval": "10",
               "output.quiet": "true", "output.snapshot_interval": "0",
               "output.snapshot_base": "true", "engine.arch": '"vulkan"', "engine.threads": "4",
               "engine.sort_interval": "0", "engine.neighbor_capacity": "64"}
    assert set(allowed) == set(RESUMABLE_KEYS)
    for key, value in allowed.items():
        changes = resume_changes(base, load_config(None, [f"{key}={value}"]))
        assert [c[0] for c in changes] == [key]
    cuda = resume_changes(base, load_config(None, ['engine.arch="cuda"', "time.duration=400"]))
    assert describe_changes(cuda) == "time.duration 200.0 -> 400.0, engine.arch \"cpu\" -> \"cuda\""
    assert describe_changes([]) == "no config change"
    # a species added is named as the species list, not as a missing key
    three = load_config(None, ['scene.species=[{name="a", fraction=0.3}, {name="b", '
                               'fraction=0.3, density=2}, {name="c", fraction=0.4, density=3}]'])
    with pytest.raises(ConfigError, match=r"^scene.species: the checkpoint's run has "
                                          r"2 entries, 3 entries requested"):
        resume_changes(base, three)
