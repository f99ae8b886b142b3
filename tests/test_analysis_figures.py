"""Every figure function renders to PNG."""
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
    assert p.stat().st_size > 2000
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_center_of_mass_figure(seg_run, tmp_path):
    fit = timescale.fit_center_of_mass(seg_run.center_of_mass_y)
    _save(figures.plot_center_of_mass(seg_run.center_of_mass_y, fit), tmp_path, "com")


def test_scaled_velocity_figure(seg_run, tmp_path):
    smp = sg.scaled_segregation_samples(sg.select_window(seg_run, 40, 600))
    binned = sg.bin_by_concentration(smp)
    _save(figures.plot_scaled_segregation_velocity(smp, binned, fits.fit_segregation_length(binned)),
          tmp_path, "vseg_linear")
    _save(figures.plot_scaled_segregation_velocity(smp, binned, fits.fit_quadratic(smp), raw=False),
          tmp_path, "vseg_quadratic")


def test_sd_vs_ln_rho_figure(tmp_path):
    r = np.array([1.5, 2, 3, 5])
    S = 0.021 * np.log(r)
    cd = fits.fit_cd(S + 1e-4 * np.array([1, -1, 1, -1]), np.log(r))
    _save(figures.plot_segregation_length_vs_log_density(r, S, 1e-4 * np.ones(4), cd), tmp_path,
          "sd")


def test_profiles_and_rmsd_figures(steady, tmp_path):
    kw = dict(densities=[1, 3], fractions=[0.5, 0.5], height=24, points=97,
              species=["light", "heavy"])
    preds = {"linear": continuum.linear_profile(**kw),
             "quadratic": continuum.quadratic_profile(coefficients=[0.082, -0.054, -0.003, -0.083],
                                                      **kw),
             "particle-force": continuum.particle_force_profile(**kw)}
    _save(figures.plot_profiles(steady, preds, species=["light"]), tmp_path, "profiles")
    r = {k: compare.rmsd(v, steady, height=24.0) for k, v in preds.items()}
    assert r["particle-force"].sel(species="light") < 0.02
    assert r["linear"].sel(species="light") > r["particle-force"].sel(species="light")
    _save(figures.plot_rmsd_vs_composition([0.2, 0.5, 0.8], {k: [float(v[0])] * 3
                                                             for k, v in r.items()}),
          tmp_path, "rmsd")


def test_ternary_figure(tmp_path):
    dem = synthetic.steady_mixture_run(densities=(1, 2, 3), fractions=(1 / 3, 1 / 3, 1 / 3),
                                       seed=5)
    names = ["light", "medium", "heavy"]
    kw = dict(densities=[1, 2, 3], fractions=[1 / 3] * 3, height=24, points=49, species=names)
    preds = {"linear": continuum.linear_profile(**kw),
             "particle-force": continuum.particle_force_profile(**kw)}
    _save(figures.plot_ternary_profiles(dem, preds), tmp_path, "ternary")
