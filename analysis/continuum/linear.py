r"""Linear empirical model (Fan et al. 2014; Xiao et al. 2016; Deng et al. 2018 for N species).

.. math:: v_{seg,i} = \dot\gamma \sum_{j\ne i} S_D(i,j) f_j,\qquad
          S_D(i,j) = C_D\, d\,\ln(\rho_j/\rho_i)

and with :math:`D = b\dot\gamma d^2`

.. math:: \frac{df_i}{dy} = \frac{1}{b d^2}\sum_{j\ne i} S_D(i,j) f_i f_j .
"""
from __future__ import annotations

import numpy as np
from scipy.special import expit, logsumexp, softmax

from .. import _checks
from . import _common
from .solve import solve_constant_diffusivity, solve_shear_scaled


def segregation_length_matrix(densities, c_d=0.021, d=1.0):
    r""":math:`S_D(i,j) = C_D d \ln(\rho_j/\rho_i)` as an N x N array (zero diagonal)."""
    rho = np.asarray(densities, dtype=float)
    lr = np.log(rho)
    return c_d * d * (lr[None, :] - lr[:, None])


def _log_abs_expm1(x):
    """ln|e^x - 1| without overflow (x != 0)."""
    x = np.asarray(x, dtype=float)
    ax = np.abs(x)
    # For x > 0: ln(e^x - 1) = x + ln(1 - e^-x); for x < 0: ln(1 - e^x).
    return np.where(x > 0, ax, 0.0) + np.log(-np.expm1(-ax))


def binary_base_logit(a, height, f_total):
    r"""Logit of the base value of the closed form,
    :math:`f_0 = (1 - e^{aHf^T})/(1 - e^{aH})`, in overflow-safe form
    :math:`\mathrm{logit} f_0 = \ln|e^{aHf^T}-1| - aHf^T - \ln|e^{aH(1-f^T)}-1|`."""
    x = a * height
    if abs(x) < 1e-300:
        return np.log(f_total) - np.log1p(-f_total)
    return (_log_abs_expm1(x * f_total) - x * f_total - _log_abs_expm1(x * (1.0 - f_total)))


def binary_closed_form(y, segregation_length, f_total, height, b=0.041, d=1.0):
    r"""Binary closed form of the linear model for species i (partner j = the other species).

    .. math:: f_i(y) = \frac{f_{i0} e^{a y}}{1 - f_{i0} + f_{i0} e^{a y}}
              = \mathrm{expit}(a y + \mathrm{logit} f_{i0}),\quad a = \frac{S_D}{b d^2},\quad
              f_{i0} = \frac{1 - e^{a H f_i^T}}{1 - e^{a H}}

    evaluated as a logistic of a logit, so aH of 30 (rho = 10) or 1000 neither overflows nor
    loses the relative accuracy of the depleted species.

    Returns
    -------
    (f_i, f_j) : tuple of ndarray
        Both computed by expit, so a concentration of 1e-13 is accurate to machine precision.
    """
    _checks.in_range("f_total", f_total, 0, 1, lo_open=True, hi_open=True)
    _checks.positive("b", b)
    a = float(segregation_length) / (b * d * d)
    c = binary_base_logit(a, height, f_total)
    arg = a * np.asarray(y, dtype=float) + c
    return expit(arg), expit(-arg)


def binary_mean(segregation_length, f_total, height, b=0.041, d=1.0):
    r"""Exact depth average of the closed form:
    :math:`\frac{1}{aH}[\mathrm{softplus}(aH + c) - \mathrm{softplus}(c)]` (mass-constraint check)."""
    a = float(segregation_length) / (b * d * d)
    c = binary_base_logit(a, height, f_total)
    if abs(a * height) < 1e-12:
        return float(expit(c))
    return float((np.logaddexp(0.0, a * height + c) - np.logaddexp(0.0, c)) / (a * height))


def replicator_closed_form(y, densities, fractions, height, c_d=0.021, b=0.041, d=1.0,
                           tol=1e-10):
    r"""N-species closed form when :math:`S_D(i,j) = C_D d\ln(\rho_j/\rho_i)`.

    Then :math:`\sum_{j\ne i}S_D(i,j)f_j = C_D d(\langle\ln\rho\rangle - \ln\rho_i)`, so
    :math:`f_i(y) = \mathrm{softmax}_i(u_i - \alpha y\ln\rho_i)`, :math:`\alpha = C_D/(b d)`;
    only the logits u need the mass constraints (convex problem, Newton on the exact Hessian).
    Used as an independent check of the ODE solver.
    """
    rho, fT = _checks.composition(densities, fractions)
    alpha = c_d / (b * d)
    g = -alpha * np.log(rho)
    xg, wg = np.polynomial.legendre.leggauss(64)
    # Composite Gauss-Legendre: the integrand is analytic with scale 1/(alpha*dln rho).
    npan = 64
    edges = np.linspace(0.0, height, npan + 1)
    yq = (0.5 * (edges[1:] - edges[:-1])[:, None] * xg[None, :]
          + 0.5 * (edges[1:] + edges[:-1])[:, None]).ravel()
    wq = (0.5 * (edges[1:] - edges[:-1])[:, None] * wg[None, :]).ravel() / height
    u = np.log(fT)
    for _ in range(200):
        L = u[None, :] + yq[:, None] * g[None, :]
        F = softmax(L, axis=1)
        m = wq @ F
        r = m - fT
        if np.max(np.abs(r)) < 0.1 * tol:
            break
        Hs = (F * wq[:, None]).T @ F
        Hm = np.diag(m) - Hs
        # Gauge: fix the last logit (Hessian is singular along u + const).
        du = np.linalg.solve(Hm[:-1, :-1] + 1e-300 * np.eye(len(u) - 1), -r[:-1])
        step = 1.0
        obj = lambda uu: wq @ logsumexp(uu[None, :] + yq[:, None] * g[None, :], axis=1) - uu @ fT
        o0 = obj(u)
        while step > 1e-8:
            un = u.copy()
            un[:-1] += step * du
            if obj(un) <= o0 + 1e-16 * abs(o0):
                break
            step *= 0.5
        u = un
    yy = np.asarray(y, dtype=float)
    return softmax(u[None, :] + yy[:, None] * g[None, :], axis=1), float(np.max(np.abs(r)))


def linear_profile(densities, fractions, height, y=None, points=25, c_d=0.021,
                   segregation_length=None, b=0.041, d=1.0, diffusivity=None, theta=None,
                   rheology=None, species=None, closure="auto", tol=1e-10):
    r"""Steady N-species profile of the linear empirical model.

    .. math:: \frac{df_i}{dy} = \frac{1}{b d^2}\sum_{j\ne i}S_D(i,j) f_i f_j
              \quad (D = b\dot\gamma d^2),\qquad
              \frac{df_i}{dy} = \frac{\dot\gamma}{D}\sum_{j\ne i}S_D(i,j) f_i f_j
              \quad (\text{constant } D)

    with :math:`\frac1H\int_0^H f_i dy = f_i^T` solved to ``tol``.

    Parameters
    ----------
    densities, fractions : sequence of float
        Relative densities and total (depth-averaged) fractions, one per species.
    height : float
        Layer height H in d.
    y, points : array or int
        Output grid (default ``points`` values from 0 to H).
    c_d : float
        :math:`C_D` in :math:`S_D(i,j)=C_D d \ln(\rho_j/\rho_i)` (study: 0.021 at 2 tau).
    segregation_length : array (N, N), optional
        Explicit :math:`S_D(i,j)` (overrides c_d).
    b : float
        :math:`D = b\dot\gamma d^2`.
    diffusivity : float, optional
        Constant D instead; needs ``theta`` (degrees) and ``rheology`` for the shear rate.
    closure : {"auto", "volume-mean", "drop-last"}
        See :mod:`analysis.continuum.solve`.

    Returns
    -------
    xarray.Dataset
        ``concentration`` (y, species), ``base_concentration``; attrs hold the parameters and
        the reached ``mass_constraint_error``.
    """
    rho, fT = _checks.composition(densities, fractions)
    n = rho.size
    H, yy = _common.y_grid(height, y, points)
    _checks.positive("b", b)
    _checks.positive("d", d)
    if segregation_length is None:
        S = segregation_length_matrix(rho, c_d, d)
    else:
        S = np.asarray(segregation_length, dtype=float)
        if S.shape != (n, n):
            raise ValueError(f"segregation_length must be {n}x{n}, got shape {S.shape}")
        S = S.copy()
        np.fill_diagonal(S, 0.0)
    w = lambda f: S @ f
    attrs = {"b": b, "d": d, "c_d": c_d if segregation_length is None else "matrix",
             "segregation_length_matrix": S.ravel().tolist()}
    if diffusivity is None:
        r = solve_shear_scaled(w, fT, H, yy, b, d, closure, tol, jw_func=lambda f: S)
        attrs["diffusivity"] = "b shear_rate d^2"
        extra = None
    else:
        from ..rheology import steady_flow_state
        _checks.positive("diffusivity", diffusivity)
        if theta is None:
            raise ValueError("theta (degrees) is required with a constant diffusivity")
        I, phi = steady_flow_state(theta, rheology)
        r = solve_constant_diffusivity(lambda f, Pi: S @ f, fT, rho, H, yy, diffusivity,
                                       np.radians(theta), I, phi, d, closure, tol)
        attrs.update({"diffusivity": float(diffusivity), "theta_deg": float(theta)})
        extra = {"shear_rate": ("y", r["shear_rate"], {"units": "sqrt(g/d)"})}
    attrs["closure"] = r["closure"]
    return _common.profile_dataset(yy, _common.species_names(species, n), rho, fT,
                                   r["concentration"], r["base"], "linear", r["mass_error"],
                                   attrs, extra)
