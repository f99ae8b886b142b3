r"""Shared N-species machinery for steady periodic-chute profiles.

Species balance (zero net flux in y, no x-gradients):

.. math::  f_i v_{seg,i} - D \frac{d f_i}{d y} = 0,
           \qquad \frac{1}{H}\int_0^H f_i\,dy = f_i^T .

The shear-rate scaled segregation velocity is written :math:`w_i = v_{seg,i}/\dot\gamma`
(a length).  With :math:`D = b\dot\gamma d^2` the balance becomes the autonomous system
:math:`d\ln f_i/dy = w_i(f)/(b d^2)`, integrated here in log-concentrations so that a species
falling to 1e-13 keeps its relative accuracy.

Closures for the N species equations:

* ``"volume-mean"``: :math:`w_i \to w_i - \sum_k f_k w_k` for all N species; :math:`\sum f = 1`
  holds identically.  Equals the plain equations whenever the model's net volume flux
  :math:`\sum_k f_k w_k` vanishes (linear model with :math:`S_{ij} = -S_{ji}`, flux-consistent
  quadratic pairs in a binary, particle force-based model).
* ``"drop-last"``: the study's Algorithm 1: species 1..N-1 follow their own :math:`w_i` and
  :math:`f_N = 1 - \sum_{i<N} f_i`.  Integrated as
  :math:`d\ln f_N/dy = -\sum_{i<N} f_i w_i/(f_N b d^2)`, the same dynamics without the
  cancellation that turns a depleted f_N into a negative number.

The unknown base values :math:`f_i(0)` are softmax logits ``u`` (positivity for free), found by a
root finder: a few multiplicative fixed-point sweeps (they bring even e^-30 base values close),
then damped Newton on the exact Jacobian from the variational equations; bracketing Brent
(N = 2) or Powell's hybrid method (N > 2) as fallbacks.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, root
from scipy.special import logsumexp

CLOSURES = ("auto", "volume-mean", "drop-last")
RTOL = 1e-12
ATOL = 1e-13


class ConvergenceError(RuntimeError):
    """The mass constraints could not be met to the requested tolerance."""


def log_base(u):
    """Log base concentrations from N-1 logits (the last logit is fixed at 0)."""
    z = np.append(np.asarray(u, dtype=float), 0.0)
    return z - logsumexp(z)


def logits_from(f):
    f = np.asarray(f, dtype=float)
    return np.log(f[:-1]) - np.log(f[-1])


def net_flux_vanishes(w_func, n, rng_seed=0, samples=64, rtol=1e-12):
    """True when sum_k f_k w_k(f) = 0 at random compositions (flux-free model)."""
    rng = np.random.default_rng(rng_seed)
    for f in rng.dirichlet(np.ones(n), size=samples):
        w = w_func(f)
        scale = np.sum(np.abs(f * w)) + 1e-300
        if abs(np.dot(f, w)) > rtol * scale:
            return False
    return True


def resolve_closure(closure, w_func, n):
    if closure not in CLOSURES:
        raise ValueError(f"closure must be one of {CLOSURES}, got {closure!r}")
    if closure == "auto":
        return "volume-mean" if net_flux_vanishes(w_func, n) else "drop-last"
    return closure


def find_base(mean_func, fractions, tol, max_sweeps=None, mean_jac=None):
    r"""Solve mean_func(u) = fractions[:-1] for the N-1 logits u.

    Parameters
    ----------
    mean_func : callable
        u -> depth-averaged concentrations (N,).
    fractions : array (N,)
    tol : float
        Required max |mean - f^T| over all species.
    mean_jac : callable, optional
        u -> (mean (N,), d mean / d u (N, N-1)) from sensitivity equations; enables Newton.

    Returns
    -------
    u : ndarray (N-1,)
    err : float
        Reached max |mean - f^T|.
    evaluations : int
    """
    fT = np.asarray(fractions, dtype=float)
    n = fT.size
    count = [0]

    def m_of(u):
        count[0] += 1
        return mean_func(u)

    if max_sweeps is None:
        max_sweeps = 4 if mean_jac is not None else 30
    u = logits_from(fT)
    # Multiplicative sweeps: mean_i scales roughly like the base value f_i(0), so
    # u_i += ln(f_i^T/mean_i) - ln(f_N^T/mean_N) moves even e^-30 base values close quickly.
    best_u, best = u.copy(), np.inf
    for _ in range(max_sweeps):
        m = m_of(u)
        e = float(np.max(np.abs(m - fT)))
        if not np.isfinite(e):
            break
        if e < best:
            best_u, best = u.copy(), e
        elif e > 2 * best:
            break
        if e < 1e-2 and mean_jac is not None:
            break
        if e < 1e-4:
            break
        step = np.log(fT / np.clip(m, 1e-300, None))
        u = u + step[:-1] - step[-1]
    u = best_u
    err = best
    if mean_jac is not None:
        # Damped Newton on the exact Jacobian (variational equations); each trial point's
        # Jacobian is reused when the trial is accepted, so one solve per iteration.
        count[0] += 1
        m, J = mean_jac(u)
        err = float(np.max(np.abs(m - fT)))
        for _ in range(60):
            if err <= 0.01 * tol:
                break
            r = m - fT
            du = np.linalg.lstsq(J[:-1], -r[:-1], rcond=None)[0]
            lam = 1.0
            accepted = False
            while lam > 1e-6:
                count[0] += 1
                mn, Jn = mean_jac(u + lam * du)
                en = float(np.max(np.abs(mn - fT)))
                if np.isfinite(en) and en < err:
                    accepted = True
                    break
                lam *= 0.5
            if not accepted:
                break
            u, m, J, err = u + lam * du, mn, Jn, en
        if err <= tol:
            return u, err, count[0]

    def resid(u):
        return m_of(u)[:-1] - fT[:-1]

    if n == 2:
        r0 = resid(u)[0]
        if r0 != 0.0:
            # Mean of species 0 increases with its base value: profiles of a 1-D autonomous ODE
            # never cross.  Expand a bracket geometrically, then Brent to machine precision.
            direction = -1.0 if r0 > 0 else 1.0
            step = 1e-3
            a, ra = u[0], r0
            for _ in range(200):
                b_ = a + direction * step
                rb = resid(np.array([b_]))[0]
                if np.sign(rb) != np.sign(ra) or rb == 0.0:
                    break
                a, ra = b_, rb
                step *= 4.0
            else:
                raise ConvergenceError("could not bracket the base concentration")
            lo, hi = sorted((a, b_))
            u = np.array([brentq(lambda x: resid(np.array([x]))[0], lo, hi, xtol=1e-15,
                                 rtol=4 * np.finfo(float).eps, maxiter=300)])
    else:
        sol = root(resid, u, method="hybr", options={"xtol": 1e-15, "maxfev": 2000})
        u = sol.x
    err = float(np.max(np.abs(m_of(u) - fT)))
    if not np.isfinite(err) or err > tol:
        raise ConvergenceError(f"mass constraints reached only {err:.3e} (tol {tol:.1e})")
    return u, err, count[0]


def invert_monotone(sol, component, targets, nodes):
    """Independent-variable values where the monotone dense-output component hits ``targets``."""
    vals = sol.sol(nodes)[component]
    order = np.argsort(vals)
    vs, ns = vals[order], nodes[order]
    out = np.empty(len(targets))
    for k, yt in enumerate(targets):
        j = np.searchsorted(vs, yt)
        if j <= 0:
            out[k] = ns[0]
            continue
        if j >= len(vs):
            out[k] = ns[-1]
            continue
        a, b_ = ns[j - 1], ns[j]
        if vs[j] == yt:
            out[k] = ns[j]
            continue
        out[k] = brentq(lambda s: sol.sol(s)[component] - yt, min(a, b_), max(a, b_),
                        xtol=1e-14, rtol=4 * np.finfo(float).eps)
    return out


# ---------------------------------------------------------------------------------------------
# D = b shear_rate d^2: shear-rate scaled models (linear and quadratic empirical)
# ---------------------------------------------------------------------------------------------

def _shear_scaled_rhs(w_func, n, bd2, closure, jw_func=None):
    """Right-hand side in the log-concentrations of all N species.

    "drop-last" is written as d ln f_N/dy = -sum_{i<N} f_i w_i / (f_N b d^2), the same
    dynamics as f_N = 1 - sum_{i<N} f_i but without the cancellation that would turn a
    depleted f_N into -1e-13 (in a binary the quotient is regular: f_0 w_0 carries f_1).
    """
    nz = n
    k = n - 1

    def wt(f):
        w = w_func(f)
        if closure == "volume-mean":
            return w - np.dot(f, w), w
        wt_ = w.copy()
        wt_[-1] = -np.dot(f[:-1], w[:-1]) / f[-1]
        return wt_, w

    def rhs(y, s):
        z = s[:nz]
        f = np.exp(z)
        wv, w = wt(f)
        dz = wv / bd2
        if jw_func is None:
            return np.concatenate([dz, f])
        # Variational equations: sensitivities of z and of the mass integrals to the logits u.
        Sz = s[nz + n:nz + n + nz * k].reshape(nz, k)
        Fs = f[:, None] * Sz
        Jw = jw_func(f)
        dW = Jw @ Fs
        if closure == "volume-mean":
            dWt = dW - (w @ Fs + f @ dW)[None, :]
        else:
            dWt = dW.copy()
            num = np.dot(f[:-1], w[:-1])
            dnum = w[:-1] @ Fs[:-1] + f[:-1] @ dW[:-1]
            dWt[-1] = -dnum / f[-1] + num * Fs[-1] / f[-1] ** 2
        return np.concatenate([dz, f, (dWt / bd2).ravel(), Fs.ravel()])
    return rhs, nz


def integrate_shear_scaled(w_func, logf0, height, bd2, closure, dense=False, method="DOP853",
                           rtol=RTOL, atol=ATOL, jw_func=None):
    """Integrate d ln f_i/dy = w_i/(b d^2) from y = 0 to H with mass integrals attached
    (and, with ``jw_func`` = dw/df, the sensitivities to the base logits)."""
    n = logf0.size
    rhs, nz = _shear_scaled_rhs(w_func, n, bd2, closure, jw_func)
    s0 = np.concatenate([logf0[:nz], np.zeros(n)])
    if jw_func is not None:
        f0 = np.exp(logf0)
        Sz0 = np.eye(n)[:nz, :n - 1] - f0[None, :n - 1]
        s0 = np.concatenate([s0, Sz0.ravel(), np.zeros(n * (n - 1))])
        # Sensitivities only steer Newton: keep them out of the step-size control.
        atol = np.concatenate([np.full(nz + n, atol), np.full(s0.size - nz - n, 1e-3)])
    return solve_ivp(rhs, (0.0, height), s0, method=method, rtol=rtol, atol=atol,
                     dense_output=dense)


def solve_shear_scaled(w_func, fractions, height, y, b, d, closure, tol, jw_func=None):
    r"""Steady profile for a shear-rate scaled model with :math:`D = b\dot\gamma d^2`.

    Solves :math:`d\ln f_i/dy = w_i(f)/(b d^2)` with the mass constraints.

    Returns
    -------
    dict with ``concentration`` (len(y), N), ``base`` (N,), ``mass_error``, ``evaluations``,
    ``closure``.
    """
    n = len(fractions)
    bd2 = b * d * d
    closure = resolve_closure(closure, w_func, n)

    def mean(u):
        z0 = log_base(u)
        if not np.all(np.isfinite(z0)):  # a root-finder step that left the domain
            return np.full(n, np.nan)
        sol = integrate_shear_scaled(w_func, z0, height, bd2, closure)
        if sol.status != 0:
            return np.full(n, np.nan)
        return sol.y[nz:nz + n, -1] / height

    nz = n

    def mean_jac(u):
        z0 = log_base(u)
        if not np.all(np.isfinite(z0)):
            return np.full(n, np.nan), np.full((n, n - 1), np.nan)
        sol = integrate_shear_scaled(w_func, z0, height, bd2, closure, jw_func=jw_func)
        m = sol.y[nz:nz + n, -1] / height
        J = sol.y[-n * (n - 1):, -1].reshape(n, n - 1) / height
        return m, J

    try:
        u, err, nev = find_base(mean, fractions, tol,
                                mean_jac=mean_jac if jw_func is not None else None)
    except ConvergenceError as e:
        if closure == "drop-last" and n >= 3:
            # d ln f_N/dy = -sum_{i<N} f_i w_i/(f_N b d^2) is singular where f_N -> 0, and for
            # N >= 3 the numerator keeps the i-j pairs' unbalanced flux, so the dropped species
            # is driven through zero inside the layer (e.g. per-species binary fits of a
            # ternary): volume-mean referencing stays finite.
            raise ConvergenceError(
                f"{e}; with closure 'drop-last' the dropped species (the last) reaches zero "
                "inside the layer when the species' fluxes do not sum to zero (per-species "
                "pair fits of an N >= 3 mixture); closure='volume-mean' is well posed") from e
        raise
    logf0 = log_base(u)
    sol = integrate_shear_scaled(w_func, logf0, height, bd2, closure, dense=True)
    z = sol.sol(np.asarray(y, dtype=float))
    f = np.exp(z[:n]).T
    # sum f = 1 holds analytically in both closures; remove the ~1e-13 integration drift.
    f = f / f.sum(axis=1, keepdims=True)
    return {"concentration": f, "base": np.exp(logf0), "mass_error": err, "evaluations": nev,
            "closure": closure}


# ---------------------------------------------------------------------------------------------
# Constant D: the shear rate comes from the momentum balance and mu(I) rheology
# ---------------------------------------------------------------------------------------------

def solve_constant_diffusivity(w_func_p, fractions, densities, height, y, diffusivity, theta_rad,
                               inertial_number, packing_fraction, d, closure, tol, gravity=1.0):
    r"""Steady profile with a constant diffusivity D.

    .. math:: \frac{d\ln f_i}{dy} = \frac{\dot\gamma(y)}{D}\,w_i(f, \Pi),\quad
              \dot\gamma = \frac{I}{d}\sqrt{g\cos\theta\,\Pi/\rho_{mix}},\quad
              \frac{d\Pi}{dy} = -\phi\rho_{mix},\ \Pi(H) = 0.

    The free surface (:math:`\Pi\to 0`, shear rate -> 0 and, for the particle force-based
    model, :math:`w\propto 1/\Pi`) is handled by integrating in :math:`\sigma=\sqrt{\Pi}` from the
    base value :math:`\sigma_0` down to 0, where every right-hand side is regular.  Unknowns:
    N-1 logits and :math:`\ln\sigma_0`; equations: N-1 mass constraints and y(sigma=0) = H.

    ``w_func_p(f, Pi)`` returns :math:`w_i` (length units).  Densities are relative.
    """
    n = len(fractions)
    rho = np.asarray(densities, dtype=float)
    phi = packing_fraction
    gc = gravity * np.cos(theta_rad)
    if closure == "auto":
        closure = resolve_closure("auto", lambda f: w_func_p(f, 1.0), n)
    nz = n  # log-concentrations of all N species (see _shear_scaled_rhs for drop-last)

    def rhs(sig, s):
        z = s[:nz]
        f = np.exp(z)
        rmix = np.dot(f, rho)
        # At sigma = 0 the particle-force w ~ 1/sigma^2 meets gdot*dy ~ sigma^2: evaluate the
        # product at a tiny positive sigma, where it already equals its finite limit.
        sig = max(sig, 1e-150)
        Pi = sig * sig
        dy = -2.0 * sig / (phi * rmix)
        gdot = inertial_number / d * np.sqrt(gc / rmix) * sig
        w = w_func_p(f, Pi)
        if closure == "volume-mean":
            w = w - np.dot(f, w)
        else:
            w = w.copy()
            w[-1] = -np.dot(f[:-1], w[:-1]) / f[-1]
        dz = gdot * w / diffusivity * dy
        return np.concatenate([dz, [dy], f * dy, [gdot * dy]])

    def run(u, logsig0, dense=False):
        logf0 = log_base(u)
        s0 = np.concatenate([logf0[:nz], [0.0], np.zeros(n), [0.0]])
        sig0 = np.exp(logsig0)
        return solve_ivp(rhs, (sig0, 0.0), s0, method="DOP853", rtol=RTOL, atol=ATOL,
                         dense_output=dense)

    fT = np.asarray(fractions, dtype=float)
    x = np.append(logits_from(fT), 0.5 * np.log(phi * height * np.dot(fT, rho)))
    # Warm start: multiplicative sweeps on the logits, and sigma0^2 scaled by H / y_end.
    for _ in range(40):
        sol = run(x[:-1], x[-1])
        yend = sol.y[nz, -1]
        m = sol.y[nz + 1:nz + 1 + n, -1] / yend
        e = max(np.max(np.abs(m - fT)), abs(yend / height - 1))
        if e < 1e-4:
            break
        step = np.log(fT / np.clip(m, 1e-300, None))
        x[:-1] += step[:-1] - step[-1]
        x[-1] += 0.5 * np.log(height / yend)

    def resid(xx):
        sol = run(xx[:-1], xx[-1])
        yend = sol.y[nz, -1]
        M = sol.y[nz + 1:nz + 1 + n, -1]
        return np.append(M[:-1] / height - fT[:-1], yend / height - 1.0)

    r = root(resid, x, method="hybr", options={"xtol": 1e-15, "maxfev": 4000})
    x = r.x
    sol = run(x[:-1], x[-1], dense=True)
    yend = sol.y[nz, -1]
    M = sol.y[nz + 1:nz + 1 + n, -1]
    err = float(max(np.max(np.abs(M / height - fT)), abs(yend / height - 1.0)))
    if not np.isfinite(err) or err > tol:
        raise ConvergenceError(f"constant-D constraints reached only {err:.3e} (tol {tol:.1e})")
    sig0 = np.exp(x[-1])
    nodes = np.linspace(sig0, 0.0, 2001)
    yq = np.asarray(y, dtype=float)
    sig = invert_monotone(sol, nz, yq * (yend / height), nodes)
    st = sol.sol(sig)
    f = np.exp(st[:nz]).T
    f = f / f.sum(axis=1, keepdims=True)
    Pi = sig ** 2
    rmix = f @ rho
    gdot = inertial_number / d * np.sqrt(gc * Pi / rmix)
    return {"concentration": f, "base": np.exp(log_base(x[:-1])), "mass_error": err,
            "Pi": Pi, "shear_rate": gdot, "velocity_x": st[nz + 1 + n], "closure": closure,
            "evaluations": int(r.nfev)}
