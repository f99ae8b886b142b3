"""This engine's own snapshots, ingested, against the runner's on-the-fly Dataset; the report and
the predictions on an ingested Dataset.

A tiny run snapshots every sample interval, so the ingest samples the very states the runner's
reducer sampled (snapshots hold every number at repr precision): the window means then differ
only by the order of the floating-point sums (bincount here, the reducer's index blocks there)
and by the fast-math compilation of the same partial-volume formula. Measured on this run:
every variable within 4.1e-16 of its largest value (centre of mass the worst), the
concentration per strip per window within 2.3e-16, particle counts identical; asserted: 1e-13.
"""
import csv
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis import profiles
from analysis.ingest.__main__ import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "scene.n_particles=200", "--set", "scene.box_x=5", "--set", "scene.box_z=5",
        "--set", "time.settle_time=0.6", "--set", "time.duration=1.2",
        "--set", "sampling.window=0.3", "--set", "sampling.msd_lags=[0.1,0.2]",
        "--set", "output.checkpoint_interval=0.5", "--set", "engine.threads=2",
        "--set", "contact.softening=1", "--set", "time.steps_per_contact=50",
        "--set", "output.snapshot_interval=0.1"]
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("engine") / "run"
    p = subprocess.run([sys.executable, "-m", "taichi_chute.run", *TINY, "--quiet", "--no-plot",
                        "--output", str(out)], capture_output=True, text=True, timeout=900,
                       env=ENV, cwd=out.parent)
    assert p.returncode == 0, p.stderr[-2000:]
    return out


@pytest.fixture(scope="module")
def ingested(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("ingested") / "root" / "ingested"
    rc = main([str(run / "snapshots" / "snapshot_*.xyz"), "--species", "light=light:1.0",
               "heavy=heavy:3.0", "--theta", "25", "--window", "0.3", "--sample-interval",
               "0.1", "--msd-lags", "0.1", "0.2", "--arrangement", "mixed", "--out", str(out)])
    assert rc == 0
    return out / "profiles.nc"


def test_snapshots_reproduce_the_runners_dataset(run, ingested):
    with xr.open_dataset(run / "profiles.nc") as a, xr.open_dataset(ingested) as b:
        a, b = a.load(), b.load()
    assert a.sizes["time"] == b.sizes["time"] == 4
    # everything but the stress (contact forces are not in a snapshot)
    assert set(a.data_vars) - set(b.data_vars) == {f"stress_{c}" for c in
                                                   ("xx", "yy", "zz", "xy", "xz", "yz")}
    assert set(b.data_vars) <= set(a.data_vars)
    for c in ("time", "time_bounds", "y", "y_bounds", "lag", "species", "fraction", "density",
              "mass", "diameter"):
        np.testing.assert_array_equal(b[c].values, a[c].values, err_msg=c)
    for k in ("theta_deg", "box_x", "box_z", "strip_width", "n_particles", "sample_interval",
              "window"):
        assert b.attrs[k] == a.attrs[k], k
    np.testing.assert_array_equal(b.particle_count.values, a.particle_count.values)
    for v in b.data_vars:
        x, y = a[v].values, b[v].values
        assert np.array_equal(np.isnan(x), np.isnan(y)), v
        scale = np.nanmax(np.abs(x))
        err = np.nanmax(np.abs(x - y))
        assert err <= 1e-13 * scale, (v, err, scale)
    # the measure the docs state: concentration per strip per window
    fa, fb = profiles.concentration(a).values, profiles.concentration(b).values
    assert np.array_equal(np.isnan(fa), np.isnan(fb))
    assert np.nanmax(np.abs(fa - fb)) <= 1e-13


def test_report_and_predict_read_an_ingested_dataset(ingested, tmp_path):
    root = ingested.parent.parent
    rep = tmp_path / "report"
    p = subprocess.run([sys.executable, "-m", "analysis.report", str(root), "--out", str(rep)],
                       capture_output=True, text=True, timeout=900, env=ENV, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    text = (rep / "report.md").read_text()
    assert "**1 run(s) found** in 1 mixture group(s)" in text
    assert "| ingested |" in text
    with xr.open_dataset(ingested) as ds:
        dens = ",".join(repr(float(v)) for v in ds.density.values)
        frac = ",".join(repr(float(v)) for v in ds.fraction.values)
        phi = ds.packing_fraction.sum("species").isel(time=-1)
        height = float(ds.y.where(phi > 0.3).max())
    p = subprocess.run([sys.executable, "-m", "analysis.predict", "--model", "linear",
                        "--densities", dens, "--fractions", frac, "--height", repr(height),
                        "--points", "13"], capture_output=True, text=True, timeout=300, env=ENV)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = list(csv.reader(io.StringIO(p.stdout)))
    assert rows[0] == ["y", "light", "heavy"] or rows[0][0] == "y"
    vals = np.array(rows[1:], float)
    assert vals.shape == (13, 3)
    assert vals[0, 0] == 0.0 and vals[-1, 0] == pytest.approx(height)
    np.testing.assert_allclose(vals[:, 1:].sum(1), 1.0, rtol=1e-9)
    # the light species rises: richer at the top than at the base
    assert vals[-1, 1] > vals[0, 1]
