"""The analysis corrections: floor of the diffusional correction, derivatives at the strip
centres, and a fit start past the bed's dilation."""
import warnings

import numpy as np
import pytest
import xarray as xr

from analysis import fits, profiles, segregation as sg, synthetic, timescale

A_TRUE = np.array([[0.0, 0.08], [-0.03, 0.0]])
B_TRUE = np.array([[0.0, -0.05], [-0.05, 0.0]])


def near_pure_run(seed):
    """Quadratic-law run whose bottom layer is almost pure heavy, with the window-mean light
    counts there made as erratic as a few lingering particles make them: Gamma-distributed
    with the right mean and ten times the Poisson variance (a strip's count is one particle
    for a stretch of samples, then none).  The velocities stay those of the true profile."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = synthetic.segregating_run(model="quadratic", quadratic=(A_TRUE, B_TRUE),
                                       fractions=(0.2, 0.8), tau=300.0, t_end=1500.0,
                                       height=24, seed=seed, noise_velocity=0.0)
    rng = np.random.default_rng(seed)
    per_phi = synthetic.BOX * synthetic.BOX / (np.pi / 6)
    phi = ds["packing_fraction"].values.copy()
    tot = phi.sum(-1)
    n_light = phi[..., 0] * per_phi
    scarce = (n_light < 10) & (tot > 0)
    n_light[scarce] = rng.gamma(0.1 * n_light[scarce], 10.0)
    phi[..., 0] = n_light / per_phi
    phi[..., 1] = np.where(tot > 0, tot - phi[..., 0], 0.0)
    ds["packing_fraction"].values[:] = phi
    ds["particle_count"].values[:] = phi * per_phi
    return ds


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_floor_keeps_the_pooled_quadratic_fit_upright(seed):
    w = sg.select_window(near_pure_run(seed), 600, 1200)
    raw = fits.fit_quadratic(sg.bin_by_concentration(
        sg.scaled_segregation_samples(w, diffusion_correction=True, min_particles=0)))
    smp = sg.scaled_segregation_samples(w, diffusion_correction=True)
    binned = sg.bin_by_concentration(smp)
    fit = fits.fit_quadratic(binned)
    # Without the floor the near-pure strips decide the light species' fit ...
    assert abs(float(raw.A.sel(species="light")) - 0.08) > 1.0
    # ... with it the fit recovers the law: light rises (A_LH > 0), within a few per cent.
    assert abs(float(fit.A.sel(species="light")) - 0.08) < 0.004
    assert abs(float(fit.B.sel(species="light")) + 0.05) < 0.008
    dropped = sg.dropped_bins(binned)
    light = [d for d in dropped if d["species"] == "light"]
    assert light and all(d["bin"][0] >= 0.96 for d in light)   # only the near-pure bins
    assert all("fewer than min_particles" in d["reason"] for d in dropped)
    assert int(smp["dropped"].sum()) == sum(d["dropped"] for d in dropped)
    # Every dropped sample sits in a strip below the floor.
    assert np.all(np.isnan(smp["scaled_segregation_velocity"].values[smp["dropped"].values == 1]))


def test_floor_from_packing_fraction_when_counts_are_missing():
    ds = near_pure_run(0)
    est = sg.species_particle_count(ds.drop_vars("particle_count"))
    xr.testing.assert_allclose(est, ds["particle_count"], rtol=1e-12)
    bare = ds.drop_vars("particle_count")
    bare.attrs = {k: v for k, v in bare.attrs.items() if k != "strip_width"}
    with pytest.raises(ValueError, match="particle_count"):
        sg.below_floor(bare)


def test_central_shear_rate_sits_at_the_strip_centres():
    """A Bagnold profile: central differences match the exact derivative at y_k to second
    order; forward differences are the derivative half a strip higher."""
    H, vs = 12.0, 3.0
    y = np.arange(0.5, H, 1.0)
    v = vs * (1 - (1 - y / H) ** 1.5)
    exact = 1.5 * vs / H * (1 - y / H) ** 0.5
    da = xr.DataArray(v, dims="y", coords={"y": y})
    central = profiles.shear_rate(da).values
    forward = profiles.shear_rate(da, method="forward").values
    inner = slice(1, -2)
    err_c = np.max(np.abs(central[inner] - exact[inner]))
    err_f = np.max(np.abs(forward[inner] - exact[inner]))
    assert err_c < 0.2 * err_f
    mid = 1.5 * vs / H * (1 - (y[:-1] + 0.5) / H) ** 0.5
    np.testing.assert_allclose(forward[:-1][:-1], mid[:-1], rtol=0.02)


def _com_with_dilation(tau=300.0, tau_dil=30.0, rise=0.2, fl=0.5, seed=0):
    """Centres of mass of a binary mixture: one separation time scale tau, plus a common bed
    rise (dilation after the tilt) with time scale tau_dil."""
    t = np.arange(10.0, 1500.0, 20.0)
    sep = 1.0 + 4.0 * (-np.expm1(-t / tau))             # y_L - y_H
    bed = 5.0 + rise * (-np.expm1(-t / tau_dil))         # sum_i f_i y_i
    yl = bed + (1 - fl) * sep
    yh = bed - fl * sep
    rng = np.random.default_rng(seed)
    com = np.column_stack([yl, yh]) + 0.003 * rng.standard_normal((t.size, 2))
    return xr.DataArray(com, dims=("time", "species"),
                        coords={"time": t, "species": ["light", "heavy"]})


def test_species_time_scales_differ_only_through_the_bed_rise():
    com = _com_with_dilation()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        early = timescale.fit_center_of_mass(com, t0=10.0)
        late = timescale.fit_center_of_mass(com, stable_start=True, dilation="mixture-plateau",
                                            fractions=[0.5, 0.5])
        dil = timescale.fit_dilation(com, [0.5, 0.5])
    # A fit that starts while the bed still rises: the light species looks faster.
    assert early.tau.sel(species="heavy") - early.tau.sel(species="light") > 20
    assert abs(float(dil.dilation_timescale) - 30.0) < 3.0
    # the rise left after the first window (t = 10): 0.2 exp(-10/30)
    assert abs(float(dil.dilation_rise) - 0.2 * np.exp(-1 / 3)) < 0.01
    assert float(late.dilation_time) >= 10.0 + 3 * 27.0
    for s in ("light", "heavy"):
        assert abs(float(late.tau.sel(species=s)) - 300.0) < 3 * float(
            late.tau_stderr.sel(species=s)) + 3.0
    with pytest.raises(ValueError, match="fractions"):
        timescale.dilation_time(com, method="mixture-plateau")
