"""Profiles, segregation velocities, windows and binning on synthetic Datasets."""
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from analysis import profiles, segregation as sg, synthetic


@pytest.fixture(scope="module")
def run():
    return synthetic.segregating_run(tau=400.0, t_end=1000.0, seed=1)


def _profile(values, y):
    return xr.DataArray(values, dims="y", coords={"y": y}, attrs={"units": "sqrt(g d)"})


def test_shear_rate_methods_on_polynomials():
    y = np.arange(24) + 0.5
    lin = _profile(2.0 + 0.3 * y, y)
    for m in ("forward", "central", "smooth"):
        np.testing.assert_allclose(profiles.gradient(lin, method=m).values, 0.3, rtol=1e-12)
    quad = _profile(0.1 * y ** 2, y)
    fwd = profiles.gradient(quad, method="forward").values
    np.testing.assert_allclose(fwd[:-1], 0.1 * (2 * y[:-1] + 1), rtol=1e-12)  # forward: f'(y+h/2)
    np.testing.assert_allclose(profiles.gradient(quad, method="central").values[1:-1],
                               0.2 * y[1:-1], rtol=1e-12)
    np.testing.assert_allclose(profiles.gradient(quad, method="smooth").values, 0.2 * y,
                               rtol=1e-10)
    with pytest.raises(ValueError, match="method"):
        profiles.gradient(quad, method="spline")
    with pytest.raises(ValueError, match="window"):
        profiles.gradient(quad, method="smooth", window=4)


def test_concentration_and_mixture_velocity(run):
    f = profiles.concentration(run)
    s = f.sum("species", min_count=1)
    assert np.allclose(s.where(s.notnull(), 1.0), 1.0)
    assert bool(s.isnull().any())  # strips above the free surface stay undefined
    assert f.attrs["units"] == "1"
    # rebuilt mixture velocity agrees with the stored one
    v_stored = profiles.mixture_velocity(run, "x")
    v_rebuilt = profiles.mixture_velocity(run.drop_vars("mixture_velocity_x"), "x")
    xr.testing.assert_allclose(v_stored.fillna(0), v_rebuilt.fillna(0))
    gd = profiles.shear_rate(run)
    assert gd.attrs["units"] == "sqrt(g/d)" and gd.dims == ("time", "y")
    H = profiles.layer_height(run)
    assert np.all(H.values == 24.0)


def test_segregation_velocity_definitions(run):
    v0 = sg.segregation_velocity(run)
    v1 = sg.segregation_velocity(run, diffusion_correction=True)
    vd = sg.diffusional_velocity(run)
    xr.testing.assert_allclose((v1 - v0).fillna(0), vd.fillna(0))
    # D = b shear_rate d^2 default equals passing the same D explicitly
    D = 0.041 * profiles.shear_rate(run)
    xr.testing.assert_allclose(vd.fillna(0), sg.diffusional_velocity(run, diffusivity=D).fillna(0))
    assert v1.attrs["diffusion_correction"] == 1


def test_windows(run):
    w = sg.select_window_tau(run, 400.0, 0.5, 1.0, t0=250.0)
    assert float(w.time.min()) >= 250.0 and float(w.time.max()) <= 400.0
    with pytest.raises(ValueError, match="tau"):
        sg.select_window_tau(run, -1.0)
    with pytest.raises(ValueError, match="no windows"):
        sg.select_window(run, 5000.0, 6000.0)


def test_binning_edges_and_counts():
    x = np.array([0.0, 0.019, 0.02, 0.5, 0.999, 1.0])
    v = np.arange(6.0)
    samples = xr.Dataset({"concentration_other": ("sample", x),
                          "scaled_segregation_velocity": ("sample", v)},
                         coords={"species": ("sample", ["a"] * 6)})
    b = sg.bin_by_concentration(samples, width=0.02)
    c = b["count"].sel(species="a").values
    assert c[0] == 2 and c[1] == 1 and c[25] == 1 and c[49] == 2 and c.sum() == 6
    assert np.isnan(b.scaled_segregation_velocity_stderr.sel(species="a").values[1])
    np.testing.assert_allclose(b.scaled_segregation_velocity.sel(species="a").values[49], 4.5)
    with pytest.raises(ValueError, match="width"):
        sg.bin_by_concentration(samples, width=0)


def test_missing_variable_is_a_clear_error(run):
    with pytest.raises(ValueError, match="velocity_y"):
        sg.segregation_velocity(run.drop_vars("velocity_y"))


def test_analysis_never_imports_taichi():
    code = ("import sys, analysis, analysis.figures, analysis.predict, analysis.synthetic; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('taichi', 'taichi_chute')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stdout + r.stderr


def test_netcdf_roundtrip(run, tmp_path):
    p = tmp_path / "profiles.nc"
    run.to_netcdf(p)
    back = xr.open_dataset(p)
    w = sg.scaled_segregation_samples(back.sel(time=slice(100, 400)))
    assert w.sizes["sample"] > 100
