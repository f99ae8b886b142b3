"""Fits on synthetic Datasets recover the parameters they were generated with, within the
uncertainty the fits report (3 standard errors)."""
import numpy as np
import xarray as xr
import pytest

from analysis import (calibration, diffusivity, fits, profiles, rheology, segregation as sg,
                      synthetic, timescale)


def within(est, se, truth, k=3.0):
    return abs(float(est) - float(truth)) <= k * float(se)


@pytest.fixture(scope="module")
def linear_runs():
    return [synthetic.segregating_run(fractions=(fl, 1 - fl), segregation_length=0.023,
                                      tau=800.0, seed=k, noise_msd=2e-4)
            for k, fl in enumerate((0.2, 0.5, 0.8))]


def test_timescale_recovered(linear_runs):
    ds = linear_runs[1]
    tr = synthetic.truth(ds)
    # the sinking species' maximum locates the synthetic t0 (a plain fit from it)
    fit = timescale.fit_center_of_mass(ds["center_of_mass_y"], dilation="sinking-maximum",
                                       stable_start=False)
    for s in fit.species.values:
        p = fit.sel(species=s)
        assert within(p.tau, p.tau_stderr, tr["tau"])
        assert float(p.tau_stderr) < 0.01 * tr["tau"]
    assert abs(float(fit.t0) - tr["t0"]) <= float(fit.t0_stderr) + 1e-9
    k = list(fit.species.values).index("light")
    assert within(fit.y_inf.isel(species=k), fit.y_inf_stderr.isel(species=k), tr["y_inf"][k])
    assert within(fit.y0.isel(species=k), fit.y0_stderr.isel(species=k), tr["y0"][k])
    tau, se = timescale.mixture_timescale(fit)
    assert within(tau, se, tr["tau"])


def test_segregation_length_pooled_binned(linear_runs):
    samples = []
    for k, ds in enumerate(linear_runs):
        fit = timescale.fit_center_of_mass(ds["center_of_mass_y"])
        w = sg.select_window_tau(ds, float(fit.tau_mixture), 0.0, 2.0, t0=float(fit.t0))
        samples.append(sg.scaled_segregation_samples(w, run=k))
    pooled = sg.pool_runs(samples)
    assert pooled.sizes["sample"] == sum(s.sizes["sample"] for s in samples)
    binned = sg.bin_by_concentration(pooled, width=0.02)
    assert binned.sizes["concentration_bin"] == 50
    assert int(binned["count"].sum()) == pooled.sizes["sample"]
    for label, data in (("raw", pooled), ("binned", binned)):
        f = fits.fit_segregation_length(data)
        for s, truth in (("light", 0.023), ("heavy", -0.023)):
            p = f.sel(species=s)
            assert within(p.segregation_length, p.segregation_length_stderr, truth), (label, s)
    # standard error of a bin equals std/sqrt(n)
    b = binned.sel(species="light")
    k = int(np.nanargmax(b["count"].values))
    m = (pooled.species.values == "light")
    x = pooled.concentration_other.values[m]
    v = pooled.scaled_segregation_velocity.values[m]
    sel = (x >= b.bin_lower.values[k]) & (x < b.bin_upper.values[k])
    assert b["count"].values[k] == sel.sum()
    np.testing.assert_allclose(b.scaled_segregation_velocity_stderr.values[k],
                               v[sel].std(ddof=1) / np.sqrt(sel.sum()), rtol=1e-12)


def test_diffusivity_b_recovered(linear_runs):
    ds = linear_runs[0]
    D = diffusivity.diffusivity_from_msd(ds)
    fit = diffusivity.fit_diffusion_coefficient(D, profiles.shear_rate(ds))
    assert within(fit.b, fit.b_stderr, 0.041)
    assert float(fit.b_stderr) < 1e-3


def test_cd_recovered():
    c_d = 0.021
    ratios = [1.5, 2.0, 3.0, 5.0]
    S, se = [], []
    for k, r in enumerate(ratios):
        ds = synthetic.segregating_run(densities=(1.0, r), segregation_length=c_d * np.log(r),
                                       tau=600.0, t_end=1300.0, seed=10 + k, noise_velocity=5e-4)
        w = sg.select_window(ds, 40.0, 1240.0)
        f = fits.fit_segregation_length(sg.scaled_segregation_samples(w)).sel(species="light")
        S.append(float(f.segregation_length))
        se.append(float(f.segregation_length_stderr))
    cd = fits.fit_cd(S, np.log(ratios), stderr=se)
    assert within(cd.c_d, cd.c_d_stderr, c_d)


@pytest.mark.parametrize("mode", ["per-species", "consistent"])
def test_quadratic_recovered(mode):
    if mode == "per-species":
        A = np.array([[0, 0.082], [-0.003, 0]])
        B = np.array([[0, -0.054], [-0.083, 0]])
    else:
        a, bq = 0.07, -0.05
        A = np.array([[0, a], [-(a + bq), 0]])
        B = np.array([[0, bq], [bq, 0]])
    samples = []
    for k, fl in enumerate((0.2, 0.5, 0.8)):
        ds = synthetic.segregating_run(fractions=(fl, 1 - fl), model="quadratic",
                                       quadratic=(A, B), tau=500.0, t_end=2100.0, seed=20 + k)
        w = sg.select_window_tau(ds, 500.0, 2.0, 4.0)
        samples.append(sg.scaled_segregation_samples(w, diffusion_correction=True, run=k))
    pooled = sg.pool_runs(samples)
    fit = fits.fit_quadratic(pooled, mode=mode, species=("light", "heavy")
                             if mode == "consistent" else None)
    idx = {"light": (0, 1), "heavy": (1, 0)}
    for s, (i, j) in idx.items():
        p = fit.sel(species=s)
        assert within(p.A, p.A_stderr, A[i, j]), (mode, s, float(p.A), A[i, j])
        assert within(p.B, p.B_stderr, B[i, j]), (mode, s, float(p.B), B[i, j])
    if mode == "consistent":
        pl, ph = fit.sel(species="light"), fit.sel(species="heavy")
        assert float(ph.B) == float(pl.B)
        assert float(ph.A) == -(float(pl.A) + float(pl.B))
        assert fit.attrs["closure"] == "volume-mean"
        coeff = fits.quadratic_coefficient_set([fit], ["light", "heavy"])
        assert coeff.attrs["closure"] == "volume-mean"


def test_uncorrected_velocity_biased_for_quadratic_data():
    """The diffusional correction matters: without it the fit misses the truth (2-4 tau)."""
    A = np.array([[0, 0.082], [-0.003, 0]])
    B = np.array([[0, -0.054], [-0.083, 0]])
    ds = synthetic.segregating_run(model="quadratic", quadratic=(A, B), tau=500.0,
                                   t_end=2100.0, seed=5)
    w = sg.select_window_tau(ds, 500.0, 2.0, 4.0)
    vd = sg.diffusional_velocity(w)
    assert float(np.nanmax(np.abs(vd))) > 1e-3
    fit = fits.fit_quadratic(sg.scaled_segregation_samples(w, diffusion_correction=False))
    p = fit.sel(species="light")
    assert not within(p.A, p.A_stderr, 0.082)


def test_rheology_recovered():
    truth = rheology.rheology_dataset(0.36, 0.62, 0.30, 0.61, 0.35)
    runs = [synthetic.rheology_run(th, truth, seed=k) for k, th in
            enumerate((20.5, 22.0, 23.5, 25.0, 26.5, 28.0, 29.0))]
    fit = rheology.fit_rheology(runs, y_range=(3.0, 25.0))
    for k in ("mu_s", "mu_2", "I0", "phi_c", "phi_slope"):
        assert within(fit[k], fit[f"{k}_stderr"], truth[k]), (k, float(fit[k]), float(truth[k]))


def test_drag_calibrated():
    ds = synthetic.steady_mixture_run(fractions=(0.5, 0.5), drag=2.5, noise=0.01, seed=3)
    cal = calibration.calibrate_drag(ds, height=24.0)
    assert within(cal.drag, cal.drag_stderr, 2.5)
    assert float(cal.drag_stderr) < 0.2
    assert np.all(cal.rmsd.values < 0.02)


def test_stable_start_removes_dilation_bias():
    """t0 between two windows: the window holding the dilation rise biases the plain fit; the
    stable start recovers tau within its error and keeps the located dilation time."""
    ds = synthetic.segregating_run(tau=300.0, t0=40.0, t_end=1500.0, seed=1)
    com = ds["center_of_mass_y"]
    plain = timescale.fit_center_of_mass(com, dilation="sinking-maximum", stable_start=False)
    stable = timescale.fit_center_of_mass(com, stable_start=True, dilation="sinking-maximum")
    assert not within(plain.tau_mixture, plain.tau_mixture_stderr, 300.0)
    assert within(stable.tau_mixture, stable.tau_mixture_stderr, 300.0)
    assert float(stable.t0) >= float(stable.dilation_time)
    assert float(stable.dilation_time) == float(plain.t0)


def _msd_dataset(lags, msd_of_lag):
    """One strip, one species, three windows: msd_y given as a function of the lag."""
    lags = np.asarray(lags, float)
    vals = np.broadcast_to(np.asarray([msd_of_lag(t) for t in lags])[None, :, None, None],
                           (3, len(lags), 1, 1))
    return xr.Dataset({"msd_y": (("time", "lag", "y", "species"), vals.copy())},
                      coords={"time": [10.0, 20.0, 30.0], "lag": lags, "y": [5.0],
                              "species": ["light"]})


@pytest.mark.parametrize("lags", [[0.50010065, 1.00020129, 2.00040258],   # stiff, t_c/50
                                  [0.49911792, 0.99823584, 1.99647169]])  # fast preset
def test_max_lag_takes_the_same_nominal_lags_whatever_the_time_step(lags):
    """Stored lags are whole steps, a little off 0.5, 1, 2; max_lag = 1 must take the first two
    at either time step (it took one at t_c/50 and two at t_c/20, which made a sub-diffusive
    MSD look 30-40 % more diffusive at the fast settings)."""
    ds = _msd_dataset(lags, lambda t: 0.03 * t ** 1.4)  # sub-diffusive at these lags
    D = diffusivity.diffusivity_from_msd(ds, max_lag=1.0, species_mean=False)
    t = np.asarray(lags[:2])
    expect = (0.03 * t ** 1.4 * t).sum() / (2 * (t ** 2).sum())
    np.testing.assert_allclose(D.values.ravel(), expect, rtol=1e-12)
    D2 = diffusivity.diffusivity_from_msd(ds, max_lag=0.5, species_mean=False)
    np.testing.assert_allclose(D2.values.ravel(), 0.03 * lags[0] ** 0.4 / 2, rtol=1e-12)


def _tagged_mixing(D, H=24.0, t_end=6000.0, dt_window=20.0, ny=96):
    """The tagged halves of a layer of depth H mixing by diffusion (no flux at y = 0, H),
    integrated by finite volumes from a step: the separation of their centres of mass."""
    dy = H / ny
    y = (np.arange(ny) + 0.5) * dy
    c = (y < H / 2).astype(float)          # the lower half's share of each strip
    dt = 0.2 * dy * dy / D
    per = int(round(dt_window / dt))
    dt = dt_window / per
    times, sep = [], []
    for k in range(int(t_end / dt_window)):
        for _ in range(per):
            flux = -D * np.diff(c) / dy
            c[1:-1] -= dt / dy * np.diff(flux)
            c[0] -= dt / dy * flux[0]
            c[-1] += dt / dy * flux[-1]
        lower = (y * c).sum() / c.sum()
        upper = (y * (1 - c)).sum() / (1 - c).sum()
        times.append((k + 1) * dt_window)
        sep.append(upper - lower)
    return xr.DataArray(np.array(sep), coords={"time": np.array(times)}, dims="time")


@pytest.mark.parametrize("D", [0.008, 0.0146, 0.03])
def test_mixing_diffusivity_recovers_D_from_a_diffusing_step(D):
    """The tagged-step separation of a layer diffusing with a known D: the fit after the
    higher modes have died gives D back to 1 %, on a record of 1-4 mixing times."""
    from analysis.diffusivity import mixing_diffusivity
    sep = _tagged_mixing(D)
    fit = mixing_diffusivity(sep, height=24.0)
    assert float(fit["diffusivity"]) == pytest.approx(D, rel=0.01)
    assert float(fit["mixing_time"]) == pytest.approx(24.0 ** 2 / (np.pi ** 2 * D), rel=0.01)
    assert float(fit["fit_start"]) > 0
    with pytest.raises(ValueError, match="height"):
        mixing_diffusivity(sep, height=0.0)
    with pytest.raises(ValueError, match="do not mix"):
        mixing_diffusivity(sep.isel(time=slice(None, None, -1)).assign_coords(
            time=sep.time.values), height=24.0)
