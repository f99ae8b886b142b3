"""Continuum predictions: closed forms vs the N-species solver, mass constraints, hard cases."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from analysis import continuum as C
from analysis.continuum import solve as S


def test_binary_linear_closed_form_equals_solver():
    ds = C.linear_profile([1, 3], [0.4, 0.6], 24, points=49, c_d=0.021)
    sd = C.segregation_length_matrix([1, 3])[0, 1]
    fi, fj = C.binary_closed_form(ds.y.values, sd, 0.4, 24)
    np.testing.assert_allclose(ds.concentration.values[:, 0], fi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ds.concentration.values[:, 1], fj, rtol=1e-9, atol=1e-12)
    assert ds.attrs["mass_constraint_error"] < 1e-10
    assert abs(C.binary_mean(sd, 0.4, 24) - 0.4) < 1e-13


@pytest.mark.parametrize("rho,fl", [(10, 0.01), (10, 0.99), (10, 0.5), (3, 0.2)])
def test_linear_hard_cases_binary(rho, fl):
    ds = C.linear_profile([1, rho], [fl, 1 - fl], 24, points=25)
    sd = C.segregation_length_matrix([1, rho])[0, 1]
    a_h = sd / 0.041 * 24
    if rho == 10:
        assert 27 < a_h < 31  # a_H = S_D H / (b d^2) = 0.021 ln(10) 24 / 0.041, about 28
    f = ds.concentration.values
    assert np.all(np.isfinite(f)) and np.all(f > 0) and np.all(f <= 1)
    assert ds.attrs["mass_constraint_error"] < 1e-10
    fi, fj = C.binary_closed_form(ds.y.values, sd, fl, 24)
    # relative accuracy also for the depleted species (down to ~1e-13)
    np.testing.assert_allclose(f[:, 0], fi, rtol=1e-8)
    np.testing.assert_allclose(f[:, 1], fj, rtol=1e-8)
    assert abs(C.binary_mean(sd, fl, 24) - fl) < 1e-12


def test_closed_form_no_overflow_extreme():
    fi, fj = C.binary_closed_form(np.linspace(0, 24, 7), 1.0, 0.3, 24, b=0.041)  # aH ~ 585
    assert np.all(np.isfinite(fi)) and np.all(np.isfinite(fj))
    assert abs(C.binary_mean(1.0, 0.3, 24) - 0.3) < 1e-12


def test_five_species_linear_matches_replicator_closed_form():
    rho = [1, 1.5, 2, 3, 5]
    fT = [0.1, 0.3, 0.2, 0.25, 0.15]
    ds = C.linear_profile(rho, fT, 24, points=25)
    ref, err = C.replicator_closed_form(ds.y.values, rho, fT, 24)
    assert err < 1e-11
    assert ds.attrs["mass_constraint_error"] < 1e-10
    np.testing.assert_allclose(ds.concentration.values, ref, rtol=1e-7, atol=1e-11)
    np.testing.assert_allclose(ds.concentration.values.sum(axis=1), 1.0, atol=1e-12)


def test_five_species_quadratic_and_particle_force():
    rho = [1, 1.5, 2, 3, 5]
    fT = [0.1, 0.3, 0.2, 0.25, 0.15]
    n = 5
    rng = np.random.default_rng(3)
    lr = np.log(rho)
    A = 0.03 * (lr[None, :] - lr[:, None]) + 0.002 * rng.standard_normal((n, n))
    B = -0.02 * np.abs(lr[None, :] - lr[:, None])
    q = C.quadratic_profile(rho, fT, 24, A=A, B=B, closure="volume-mean")
    assert q.attrs["mass_constraint_error"] < 1e-10
    pf = C.particle_force_profile(rho, fT, 24)
    assert pf.attrs["mass_constraint_error"] < 1e-10
    for ds in (q, pf):
        assert np.all(np.isfinite(ds.concentration.values))
        np.testing.assert_allclose(ds.concentration.values.sum(axis=1), 1.0, atol=1e-12)


def test_binary_quadratic_implicit_equals_ode():
    A, B, Ahl, Bhl = 0.082, -0.054, -0.003, -0.083
    ds = C.quadratic_profile([1, 3], [0.5, 0.5], 24, coefficients=[A, B, Ahl, Bhl], points=25)
    assert ds.attrs["closure"] == "drop-last"
    f_imp, f0, err = C.binary_implicit_profile(ds.y.values, A, B, 0.5, 24)
    assert err < 1e-12
    np.testing.assert_allclose(ds.concentration.values[:, 0], f_imp, rtol=1e-9, atol=1e-12)
    assert abs(ds.base_concentration.values[0] - f0) < 1e-12 * max(f0, 1e-3)
    # y(f) of the implicit formula reproduces the ODE's heights
    # (given as logits ln(f_i/f_j): both species are accurate, so ln(1 - f_i) is too)
    fc = ds.concentration.values
    x = np.log(fc[:, 0]) - np.log(fc[:, 1])
    y_imp = C.binary_implicit_y(x, x[0], A, B, logit=True)
    np.testing.assert_allclose(y_imp, ds.y.values, atol=1e-8)


@pytest.mark.parametrize("eps", [1e-4, 1e-9, 1e-14, 0.0])
def test_quadratic_A_plus_B_near_zero(eps):
    A = 0.05
    B = -A + eps
    ds = C.quadratic_profile([1, 3], [0.3, 0.7], 24, A=[[0, A], [-0.01, 0]],
                             B=[[0, B], [-0.04, 0]], points=25)
    f = ds.concentration.values
    assert np.all(np.isfinite(f)) and ds.attrs["mass_constraint_error"] < 1e-10
    if eps > 0:
        f_imp, f0, err = C.binary_implicit_profile(ds.y.values, A, B, 0.3, 24)
        np.testing.assert_allclose(f[:, 0], f_imp, rtol=1e-8)
    x = np.log(f[:, 0]) - np.log(f[:, 1])
    y_imp = C.binary_implicit_y(x, x[0], A, B, logit=True)
    assert np.all(np.isfinite(y_imp))
    np.testing.assert_allclose(y_imp, ds.y.values, atol=1e-7)


@pytest.mark.parametrize("model", ["linear", "quadratic", "particle-force"])
@pytest.mark.parametrize("fl", [0.01, 0.99])
def test_extreme_total_fractions(model, fl):
    kw = dict(densities=[1, 10], fractions=[fl, 1 - fl], height=24, points=25)
    if model == "quadratic":
        kw["coefficients"] = [0.15, -0.08, -0.01, -0.14]
    ds = C.MODELS[model](**kw)
    f = ds.concentration.values
    assert np.all(np.isfinite(f)) and np.all(f >= 0) and np.all(f <= 1)
    assert ds.attrs["mass_constraint_error"] < 1e-10
    # independent check of the constraint on a fine grid of the same model
    fine = C.MODELS[model](**{**kw, "points": 4001})
    assert C.mass_constraint_error(fine) < 2e-4  # trapezoid on a steep profile


@pytest.mark.parametrize("model", ["linear", "quadratic", "particle-force"])
def test_nearly_equal_densities_uniform(model):
    kw = dict(densities=[1, 1 + 1e-9], fractions=[0.3, 0.7], height=24, points=25)
    if model == "quadratic":
        kw["coefficients"] = [1e-10, -1e-10, -1e-12, -1e-10]
    ds = C.MODELS[model](**kw)
    f = ds.concentration.values
    interior = ds.y.values < 24  # y = H is the singular point of the particle force model
    np.testing.assert_allclose(f[interior, 0], 0.3, atol=1e-6)
    assert ds.attrs["mass_constraint_error"] < 1e-10
    exact = C.MODELS[model](**{**kw, "densities": [1, 1], "coefficients": [0, 0, 0, 0]}
                            if model == "quadratic" else {**kw, "densities": [1, 1]})
    np.testing.assert_allclose(exact.concentration.values[:, 0], 0.3, atol=1e-14)


def test_particle_force_free_surface_and_direct_ode():
    theta, c, b = 25.0, 2.5, 0.041
    ds = C.particle_force_profile([1, 3], [0.5, 0.5], 24, points=97, theta=theta, drag=c, b=b)
    assert ds.attrs["mass_constraint_error"] < 1e-10
    f = ds.concentration.values
    assert np.all(np.isfinite(f))
    # the free surface limit: all light
    assert f[-1, 0] == 1.0 and f[-1, 1] == 0.0
    # independent: march df/dy = -f(rho - rho_mix)/(6 c b tan Pi) with Pi from the momentum
    # balance, from the base to just below the surface (where the power law starts)
    phi = ds.attrs["packing_fraction"]
    rho = np.array([1.0, 3.0])
    Pi0 = ds.pressure.values[0] / (np.cos(np.radians(theta)) * 6 / np.pi)
    k = 1 / (6 * c * b * np.tan(np.radians(theta)))

    def rhs(y, s):
        fl, Pi = s
        fv = np.array([fl, 1 - fl])
        rm = fv @ rho
        return [-fl * (1 - rm) * k / Pi, -phi * rm]

    y_chk = ds.y.values[ds.y.values < 20]
    sol = solve_ivp(rhs, (0, y_chk[-1]), [f[0, 0], Pi0], t_eval=y_chk, rtol=1e-11, atol=1e-14,
                    method="DOP853")
    np.testing.assert_allclose(sol.y[0], f[: y_chk.size, 0], rtol=1e-6, atol=1e-9)


def test_particle_force_momentum_balance_and_rheology():
    from analysis.rheology import steady_flow_state
    theta = 25.0
    ds = C.particle_force_profile([1, 2, 3], [0.2, 0.3, 0.5], 24, points=481, theta=theta)
    I, phi = steady_flow_state(theta)
    y = ds.y.values
    P = ds.pressure.values
    rho_mat = ds.mixture_density.values * 6 / np.pi
    # dP/dy = -g cos(theta) phi rho_mix, P(H) = 0
    dPdy = np.gradient(P, y)
    np.testing.assert_allclose(dPdy[5:-5], -np.cos(np.radians(theta)) * phi * rho_mat[5:-5],
                               rtol=2e-3)
    assert P[-1] == 0.0
    # shear rate = (I/d) sqrt(P/rho_mix) and dv_x/dy = shear rate
    np.testing.assert_allclose(ds.shear_rate.values, I * np.sqrt(P / rho_mat), rtol=1e-12)
    dv = np.gradient(ds.velocity_x.values, y)
    np.testing.assert_allclose(dv[5:-40], ds.shear_rate.values[5:-40], rtol=2e-3)
    assert ds.velocity_x.values[0] == 0.0 and np.all(np.diff(ds.velocity_x.values) >= 0)


@pytest.mark.parametrize("model", ["linear", "quadratic", "particle-force"])
def test_constant_diffusivity(model):
    kw = dict(densities=[1, 3], fractions=[0.5, 0.5], height=24, points=25, diffusivity=0.0113)
    if model == "quadratic":
        kw["coefficients"] = [0.082, -0.054, -0.003, -0.083]
    if model != "particle-force":
        kw["theta"] = 25.0
    ds = C.MODELS[model](**kw)
    f = ds.concentration.values
    assert np.all(np.isfinite(f)) and ds.attrs["mass_constraint_error"] < 1e-10
    assert f[0, 0] < 0.5 < f[-2, 0]  # light rises


def test_flux_consistency_quadratic():
    # Binary: the mirror pair makes f_i v_i + f_j v_j vanish for every f.
    a, bq = 0.07, -0.05
    A = np.array([[0, a], [-(a + bq), 0]])
    B = np.array([[0, bq], [bq, 0]])
    f = np.random.default_rng(0).dirichlet([1, 1], size=200)
    assert np.max(np.abs(C.net_volume_flux(f, A, B))) < 1e-16
    ds = C.quadratic_profile([1, 3], [0.5, 0.5], 24, A=A, B=B)
    assert ds.attrs["closure"] == "volume-mean"
    dl = C.quadratic_profile([1, 3], [0.5, 0.5], 24, A=A, B=B, closure="drop-last")
    np.testing.assert_allclose(ds.concentration.values, dl.concentration.values, atol=1e-9)
    # The study's per-species parameters are not flux-free:
    Ap = np.array([[0, 0.082], [-0.003, 0]])
    Bp = np.array([[0, -0.054], [-0.083, 0]])
    assert np.max(np.abs(C.net_volume_flux(f, Ap, Bp))) > 1e-3


def test_bad_arguments_raise_valueerror():
    with pytest.raises(ValueError, match="fractions"):
        C.linear_profile([1, 3], [0.5, 0.6], 24)
    with pytest.raises(ValueError, match="densities"):
        C.linear_profile([1, -3], [0.5, 0.5], 24)
    with pytest.raises(ValueError, match="height"):
        C.linear_profile([1, 3], [0.5, 0.5], -1)
    with pytest.raises(ValueError, match="theta"):
        C.particle_force_profile([1, 3], [0.5, 0.5], 24, theta=95)
    with pytest.raises(ValueError, match="mu_s"):
        C.particle_force_profile([1, 3], [0.5, 0.5], 24, theta=10)
    with pytest.raises(ValueError, match="quadratic coefficients"):
        C.quadratic_profile([1, 3], [0.5, 0.5], 24, coefficients=[1, 2, 3])
    with pytest.raises(ValueError, match="y must"):
        C.linear_profile([1, 3], [0.5, 0.5], 24, y=[0, 30])


def _ternary_pair_fits():
    """A 3:2:1 mixture's A_ij, B_ij from per-species binary fits (the report's rho = 3 and 1.5
    values at 25 degrees; rho = 2 between them): the pairs' fluxes do not balance."""
    pairs = {3.0: (0.0523, -0.0323, -0.0178, -0.034), 1.5: (0.0471, -0.0431, 0.0090, -0.064),
             2.0: (0.05, -0.04, -0.005, -0.05)}
    rho = np.array([1.0, 2.0, 3.0])
    A, B = np.zeros((3, 3)), np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            if i != j:
                p = pairs[max(rho[i], rho[j]) / min(rho[i], rho[j])]
                A[i, j], B[i, j] = (p[0], p[1]) if rho[i] < rho[j] else (p[2], p[3])
    return rho, A, B


def test_ternary_per_species_pair_fits_need_volume_mean():
    """Dropping the last species (f_N = 1 - sum) drives it through zero inside the layer for
    unbalanced pair fluxes: a clear error that names the cure, and volume-mean referencing
    meets the mass constraints with every species in [0, 1], light up and heavy down."""
    rho, A, B = _ternary_pair_fits()
    fT = (1 / 3, 1 / 3, 1 / 3)
    with np.errstate(all="ignore"), pytest.raises(S.ConvergenceError, match="volume-mean"):
        C.quadratic_profile(rho, fT, 24, A=A, B=B, points=97, closure="drop-last")
    for fT in ((1 / 3, 1 / 3, 1 / 3), (0.7, 0.2, 0.1), (0.1, 0.7, 0.2), (0.2, 0.1, 0.7)):
        ds = C.quadratic_profile(rho, fT, 24, A=A, B=B, points=97, closure="volume-mean")
        f = ds.concentration.values
        assert ds.attrs["mass_constraint_error"] < 1e-8
        assert np.all(f >= 0) and np.all(f <= 1)
        assert f[-1, 0] > fT[0] > f[0, 0] and f[0, 2] > fT[2] > f[-1, 2]
