r"""Quadratic empirical model (Jones et al. 2018; Duan et al. 2021), pairwise-additive for N species.

.. math:: v_{seg,i} = \dot\gamma\, d \sum_{j\ne i} f_j (A_{ij} + B_{ij} f_j),\qquad
          \frac{df_i}{dy} = \frac{1}{b d}\sum_{j\ne i}(A_{ij} + B_{ij}f_j) f_i f_j
          \quad (D = b\dot\gamma d^2).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import brentq
from scipy.special import expit

from .. import _checks
from . import _common
from .solve import ConvergenceError, solve_constant_diffusivity, solve_shear_scaled


def coefficient_matrices(coefficients, n):
    """(A, B) N x N arrays from a flat sequence A_01,B_01,A_02,B_02,...,A_10,B_10,...

    The order is all ordered pairs (i, j), i != j, row-major, as on the predict command line.
    """
    c = np.asarray(coefficients, dtype=float).ravel()
    need = 2 * n * (n - 1)
    if c.size != need:
        raise ValueError(f"quadratic coefficients must hold {need} numbers (A_ij,B_ij for the "
                         f"{n*(n-1)} ordered pairs i != j, row-major), got {c.size}")
    A = np.zeros((n, n))
    B = np.zeros((n, n))
    k = 0
    for i in range(n):
        for j in range(n):
            if i != j:
                A[i, j], B[i, j] = c[k], c[k + 1]
                k += 2
    return A, B


def flatten_coefficients(A, B):
    n = A.shape[0]
    out = []
    for i in range(n):
        for j in range(n):
            if i != j:
                out += [A[i, j], B[i, j]]
    return out


def shear_scaled_velocity(f, A, B, d=1.0):
    r""":math:`w_i = v_{seg,i}/\dot\gamma = d\sum_{j\ne i} f_j(A_{ij}+B_{ij}f_j)`; f may be (..., N)."""
    f = np.asarray(f, dtype=float)
    return d * (f @ A.T + (f * f) @ B.T)


def net_volume_flux(f, A, B, d=1.0):
    r""":math:`\sum_i f_i v_{seg,i}/\dot\gamma` (zero for a flux-consistent parameter set)."""
    f = np.asarray(f, dtype=float)
    return np.sum(f * shear_scaled_velocity(f, A, B, d), axis=-1)


def _matrices(A, B, coefficients, n):
    if coefficients is not None:
        A_, B_ = coefficient_matrices(coefficients, n)
        closure_hint = None
        if hasattr(coefficients, "attrs"):
            closure_hint = coefficients.attrs.get("closure")
        return A_, B_, closure_hint
    if A is None or B is None:
        raise ValueError("give either coefficients or both A and B (N x N arrays)")
    A_ = np.array(A, dtype=float)
    B_ = np.array(B, dtype=float)
    if A_.shape != (n, n) or B_.shape != (n, n):
        raise ValueError(f"A and B must be {n}x{n}, got {A_.shape} and {B_.shape}")
    np.fill_diagonal(A_, 0.0)
    np.fill_diagonal(B_, 0.0)
    return A_, B_, None


def quadratic_profile(densities, fractions, height, A=None, B=None, coefficients=None, y=None,
                      points=25, b=0.041, d=1.0, diffusivity=None, theta=None, rheology=None,
                      species=None, closure="auto", tol=1e-10):
    r"""Steady N-species profile of the quadratic empirical model.

    .. math:: \frac{df_i}{dy} = \frac{1}{b d}\sum_{j\ne i}(A_{ij}+B_{ij}f_j) f_i f_j

    (or with :math:`\dot\gamma/D` for a constant D) and the mass constraints.

    Parameters
    ----------
    A, B : array (N, N)
        Coefficients :math:`A_{ij}, B_{ij}` (diagonal ignored), or
    coefficients : sequence
        Flat list in the order of the ordered pairs (i, j), i != j, row-major.  A Dataset-like
        object from :func:`analysis.fits.quadratic_coefficient_set` may carry a ``closure``.
    closure : {"auto", "volume-mean", "drop-last"}
        "auto": the closure recorded with the coefficients if any, else "volume-mean" when the net
        volume flux vanishes identically, else the study's "drop-last" (species N from
        :math:`1-\sum_{i<N} f_i`; in a binary the profile then uses only A_01, B_01).

    Returns
    -------
    xarray.Dataset
    """
    rho, fT = _checks.composition(densities, fractions)
    n = rho.size
    H, yy = _common.y_grid(height, y, points)
    _checks.positive("b", b)
    _checks.positive("d", d)
    A_, B_, hint = _matrices(A, B, coefficients, n)
    if closure == "auto" and hint is not None:
        closure = hint
    w = lambda f: d * (A_ @ f + B_ @ (f * f))
    attrs = {"b": b, "d": d, "A": A_.ravel().tolist(), "B": B_.ravel().tolist()}
    extra = None
    if diffusivity is None:
        r = solve_shear_scaled(w, fT, H, yy, b, d, closure, tol,
                               jw_func=lambda f: d * (A_ + 2.0 * B_ * f[None, :]))
        attrs["diffusivity"] = "b shear_rate d^2"
    else:
        from ..rheology import steady_flow_state
        _checks.positive("diffusivity", diffusivity)
        if theta is None:
            raise ValueError("theta (degrees) is required with a constant diffusivity")
        I, phi = steady_flow_state(theta, rheology)
        r = solve_constant_diffusivity(lambda f, Pi: w(f), fT, rho, H, yy, diffusivity,
                                       np.radians(theta), I, phi, d, closure, tol)
        attrs.update({"diffusivity": float(diffusivity), "theta_deg": float(theta)})
        extra = {"shear_rate": ("y", r["shear_rate"], {"units": "sqrt(g/d)"})}
    attrs["closure"] = r["closure"]
    return _common.profile_dataset(yy, _common.species_names(species, n), rho, fT,
                                   r["concentration"], r["base"], "quadratic", r["mass_error"],
                                   attrs, extra)


# ---------------------------------------------------------------------------------------------
# Binary implicit solution (independent of the ODE solver)
# ---------------------------------------------------------------------------------------------

def _ratio_term(s, B, f, f0):
    r"""(B/s) ln((s - B f)/(s - B f0)) - ln(f/f0)*(B/s)... evaluated without cancellation.

    Returns :math:`\frac{1}{s}\left[A\ln\frac{f}{f_0} + B\ln\frac{s-Bf}{s-Bf_0}\right]`
    with A = s - B, finite as s = A + B -> 0 (limit :math:`\ln(f/f_0) - B(1/f - 1/f_0)/B`...).
    """
    lf = np.log(f) - np.log(f0)
    if B == 0.0:
        return lf  # A = s: (1/s) s ln(f/f0)
    z, z0 = s / (B * f), s / (B * f0)
    if abs(s) < 1e-6 * abs(B) * min(np.min(f), f0):
        # Series of (B/s)[ln(1 - z) - ln(1 - z0)] to second order in s.
        corr = -(1.0 / f - 1.0 / f0) - 0.5 * s / B * (1.0 / f ** 2 - 1.0 / f0 ** 2)
        return lf + corr
    # (s - B f)/(s - B f0) = (f/f0) (1 - z)/(1 - z0); the f/f0 part cancels against -B ln(f/f0).
    return lf + (B / s) * (np.log(np.abs(1.0 - z)) - np.log(np.abs(1.0 - z0)))


def binary_implicit_y(f, f0, A, B, b=0.041, d=1.0, logit=False):
    r"""Height at which species i reaches concentration f (binary implicit solution).

    .. math:: y = b d\left[\frac{B}{A(A+B)}\ln\frac{A+B-Bf}{A+B-Bf_0}
              + \frac{1}{A+B}\ln\frac{f}{f_0} - \frac{1}{A}\ln\frac{1-f}{1-f_0}\right]

    with the prefactor :math:`b d` (integrating the flux balance; the printed :math:`1/(bd)` is
    a typo), rearranged so that :math:`A + B \to 0` is evaluated without cancellation.
    ``A`` must be nonzero.  With ``logit=True``, f and f0 are given as logits
    :math:`\ln(f/(1-f))` so that ln(1 - f) stays accurate as f -> 1.
    """
    if A == 0:
        raise ValueError("A must be nonzero for the binary implicit solution")
    if logit:
        x, x0 = np.asarray(f, dtype=float), float(f0)
        l1f = -np.logaddexp(0.0, x)
        l1f0 = -np.logaddexp(0.0, x0)
        f, f0 = 1.0 / (1.0 + np.exp(-x)), 1.0 / (1.0 + np.exp(-x0))
    else:
        f = np.asarray(f, dtype=float)
        l1f, l1f0 = np.log1p(-f), np.log1p(-f0)
    s = A + B
    first = _ratio_term(s, B, f, f0) / A
    return b * d * (first - (l1f - l1f0) / A)


def _binary_integral(x0, xH, A, B, b, d):
    r""":math:`\int_0^H f\,dy = \frac{bd}{A}\left[\ln\frac{g_0}{A+Bg_0}-\ln\frac{g_H}{A+Bg_H}\right]`,
    g = 1 - f (exact, from dy = b d df / [f (1-f)(A + B(1-f))]); x0, xH are logits of f."""
    g0, gH = expit(-x0), expit(-xH)
    lg0, lgH = -np.logaddexp(0.0, x0), -np.logaddexp(0.0, xH)
    return b * d / A * (lg0 - np.log(A + B * g0) - lgH + np.log(A + B * gH))


def binary_implicit_profile(y, A, B, f_total, height, b=0.041, d=1.0, tol=1e-12):
    r"""Binary quadratic profile of species i from the implicit solution.

    f(y) inverts :func:`binary_implicit_y`; the base value solves the exact mass integral
    (:math:`\int_0^H f dy` in closed form) with nested Brent root finders.  An independent
    reference for the ODE solver; needs :math:`A + B f_j` of one sign on (0, 1).

    Returns
    -------
    f : ndarray, f0 : float, mass_error : float
    """
    _checks.in_range("f_total", f_total, 0, 1, lo_open=True, hi_open=True)
    if A == 0 or A * (A + B) <= 0:
        raise ValueError("binary_implicit_profile needs A != 0 and A (A + B) > 0 "
                         "(no interior equilibrium); use quadratic_profile otherwise")
    sign = np.sign(A)  # f increases with y for A > 0

    def x_at(yt, f0):
        """Logit of f at height yt."""
        if yt == 0:
            return np.log(f0) - np.log1p(-f0)
        # Solve in logit space so that f close to 0 or 1 keeps its precision.
        x0 = np.log(f0) - np.log1p(-f0)

        def g(x):
            return binary_implicit_y(x, x0, A, B, b, d, logit=True) - yt
        lo, hi = (x0, x0 + 1.0) if sign > 0 else (x0 - 1.0, x0)
        step = 1.0
        while g(hi) < 0 if sign > 0 else g(lo) < 0:
            step *= 2
            if sign > 0:
                hi = x0 + step
            else:
                lo = x0 - step
            if step > 1e4:
                raise ConvergenceError("implicit solution: could not bracket f(y)")
        return brentq(g, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps)

    def mean_minus(x0):
        f0 = 1.0 / (1.0 + np.exp(-x0))
        xH = x_at(height, f0)
        return _binary_integral(x0, xH, A, B, b, d) / height - f_total

    xT = np.log(f_total) - np.log1p(-f_total)
    lo, hi = xT - 1.0, xT + 1.0
    while mean_minus(lo) > 0:
        lo -= 2 * (xT - lo)
    while mean_minus(hi) < 0:
        hi += 2 * (hi - xT)
    x0 = brentq(mean_minus, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps)
    f0 = 1.0 / (1.0 + np.exp(-x0))
    f = expit(np.array([x_at(float(v), f0) for v in np.asarray(y, dtype=float)]))
    return f, f0, abs(mean_minus(x0))
