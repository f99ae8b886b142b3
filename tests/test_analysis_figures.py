"""Every figure function draws what it says: axis labels, the data and the fitted lines."""
import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis import compare, continuum, figures, fits, segregation as sg, synthetic, timescale  # noqa: E402


@pytest.fixture(scope="module")
def seg_run():
    return synthetic.segregating_run(tau=300.0, t_end=800.0, window=20.0, seed=2)


@pytest.fixture(scope="module")
def steady():
    return synthetic.steady_mixture_run(seed=4, noise=0.01)


def _save(fig, tmp_path, name):
    p = tmp_path / f"{name}.png"
    fig.savefig(p, dpi=60)
    plt.close(fig)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _labels(ax):
    return ax.get_xlabel(), ax.get_ylabel()


def _line(ax, label):
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert found, (label, [ln.get_label() for ln in ax.get_lines()])
    return found[0]


def test_center_of_mass_figure(seg_run, tmp_path):
    com = seg_run.center_of_mass_y
    fit = timescale.fit_center_of_mass(com)
    fig = figures.plot_center_of_mass(com, fit)
    ax = fig.axes[0]
    assert _labels(ax) == ("t  [sqrt(d/g)]", "y_com  [d]")
    for s in ("light", "heavy"):
        pts = _line(ax, s)
        np.testing.assert_allclose(pts.get_xdata(), com.time.values)
        np.testing.assert_allclose(pts.get_ydata(), com.sel(species=s).values)
        tau = float(fit.tau.sel(species=s))
        curve = _line(ax, f"fit, tau = {tau:.0f}")
        x = curve.get_xdata()
        assert x[0] == float(fit.t0) and x[-1] == float(com.time.max())
    # the fitted curves follow the points (light rises, heavy sinks)
    light = [ln for ln in ax.get_lines() if ln.get_label().startswith("fit")][0].get_ydata()
    assert light[-1] > light[0]
    _save(fig, tmp_path, "com")


def test_scaled_velocity_figure(seg_run, tmp_path):
    smp = sg.scaled_segregation_samples(sg.select_window(seg_run, 40, 600))
    binned = sg.bin_by_concentration(smp)
    lin = fits.fit_segregation_length(binned)
    fig = figures.plot_scaled_segregation_velocity(smp, binned, lin)
    ax = fig.axes[0]
    assert _labels(ax) == ("f_j", "v_seg,i / shear_rate  [d]")
    for s in ("light", "heavy"):
        S = float(lin.segregation_length.sel(species=s))
        ln = _line(ax, f"{s}: S_D = {S:.4f}")
        np.testing.assert_allclose(ln.get_ydata(), S * ln.get_xdata())
    # raw samples: every sample is drawn once
    n_raw = sum(ln.get_xdata().size for ln in ax.get_lines() if ln.get_marker() == ".")
    assert n_raw == smp.sizes["sample"]
    _save(fig, tmp_path, "vseg_linear")
    q = fits.fit_quadratic(smp)
    fig = figures.plot_scaled_segregation_velocity(smp, binned, q, raw=False)
    ax = fig.axes[0]
    assert not [ln for ln in ax.get_lines() if ln.get_marker() == "."]
    A, B = float(q.A.sel(species="light")), float(q.B.sel(species="light"))
    ln = _line(ax, f"light: A = {A:.3f}, B = {B:.3f}")
    x = ln.get_xdata()
    np.testing.assert_allclose(ln.get_ydata(), x * (A + B * x))
    _save(fig, tmp_path, "vseg_quadratic")


def test_sd_vs_ln_rho_figure(tmp_path):
    r = np.array([1.5, 2, 3, 5])
    S = 0.021 * np.log(r)
    cd = fits.fit_cd(S + 1e-4 * np.array([1, -1, 1, -1]), np.log(r))
    fig = figures.plot_segregation_length_vs_log_density(r, S, 1e-4 * np.ones(4), cd)
    ax = fig.axes[0]
    assert _labels(ax) == ("rho = rho_j / rho_i", "S_D / d")
    assert ax.get_xscale() == "log"
    c = float(cd.c_d)
    ln = [l for l in ax.get_lines() if l.get_label().startswith("C_D = ")][0]
    np.testing.assert_allclose(ln.get_ydata(), c * np.log(ln.get_xdata()))
    assert ln.get_xdata().max() >= r.max()
    pts = [l for l in ax.get_lines() if l.get_marker() == "s"][0]
    np.testing.assert_allclose(pts.get_ydata(), S)
    _save(fig, tmp_path, "sd")


def test_profiles_and_rmsd_figures(steady, tmp_path):
    kw = dict(densities=[1, 3], fractions=[0.5, 0.5], height=24, points=97,
              species=["light", "heavy"])
    preds = {"linear": continuum.linear_profile(**kw),
             "quadratic": continuum.quadratic_profile(coefficients=[0.082, -0.054, -0.003, -0.083],
                                                      **kw),
             "particle-force": continuum.particle_force_profile(**kw)}
    fig = figures.plot_profiles(steady, preds, species=["light"])
    ax = fig.axes[0]
    assert _labels(ax) == ("f_i", "y  [d]")
    assert ax.get_xlim() == (-0.02, 1.02)
    for m, p in preds.items():
        ln = _line(ax, f"{m} light")
        np.testing.assert_allclose(ln.get_xdata(), p.concentration.sel(species="light").values)
        assert ln.get_ydata()[0] == 0.0 and ln.get_ydata()[-1] == 24.0
    dem = _line(ax, "DEM light").get_xdata()
    assert np.nanmin(dem) >= 0.0 and np.nanmax(dem) <= 1.0
    _save(fig, tmp_path, "profiles")
    r = {k: compare.rmsd(v, steady, height=24.0) for k, v in preds.items()}
    assert r["particle-force"].sel(species="light") < 0.02
    assert r["linear"].sel(species="light") > r["particle-force"].sel(species="light")
    vals = {k: [float(v[0])] * 3 for k, v in r.items()}
    fig = figures.plot_rmsd_vs_composition([0.2, 0.5, 0.8], vals)
    ax = fig.axes[0]
    assert _labels(ax) == ("f_L^T", "RMSD")
    for k, v in vals.items():
        ln = _line(ax, k)
        np.testing.assert_allclose(ln.get_xdata(), [0.2, 0.5, 0.8])
        np.testing.assert_allclose(ln.get_ydata(), v)
    _save(fig, tmp_path, "rmsd")


def test_ternary_figure(tmp_path):
    dem = synthetic.steady_mixture_run(densities=(1, 2, 3), fractions=(1 / 3, 1 / 3, 1 / 3),
                                       seed=5)
    names = ["light", "medium", "heavy"]
    kw = dict(densities=[1, 2, 3], fractions=[1 / 3] * 3, height=24, points=49, species=names)
    preds = {"linear": continuum.linear_profile(**kw),
             "particle-force": continuum.particle_force_profile(**kw)}
    fig = figures.plot_ternary_profiles(dem, preds)
    assert [ax.get_title() for ax in fig.axes] == names
    for ax, s in zip(fig.axes, names):
        assert ax.get_xlabel() == "f_i"
        for m, p in preds.items():
            np.testing.assert_allclose(_line(ax, f"{m} {s}").get_xdata(),
                                       p.concentration.sel(species=s).values)
    _save(fig, tmp_path, "ternary")
