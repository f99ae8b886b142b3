r"""Particle force-based model (Tripathi & Khakhar 2013; Sahu et al. 2023 for N species).

Net force on a particle of species i (buoyancy-like term and modified Stokes drag):

.. math:: v_{seg,i} = -\frac{(m_i - m_{mix})\, g\cos\theta}{c\,\pi\,\eta\, d},\qquad
          \eta = \frac{\mu P}{\dot\gamma},\ \mu = \tan\theta,\qquad
          P(y) = g\cos\theta\int_y^H \phi\rho_{mix}\,dy'.

With :math:`D = b\dot\gamma d^2` the shear rate cancels:

.. math:: \frac{df_i}{dy} = -\frac{f_i(\rho_i-\rho_{mix})}{6 c b\tan\theta\,\Pi(y)},\qquad
          \Pi = \int_y^H\phi\rho_{mix}\,dy'.

Free surface: :math:`\Pi\to 0` and the profile ends in a power law.  Variable transform used
here: with :math:`\kappa = 1/(6cb\tan\theta\,\phi)` and the "replicator time" t defined by
:math:`dy/dt = -\Pi/\phi`, the system becomes

.. math:: \frac{df_i}{dt} = \kappa f_i(\rho_i - \rho_{mix}),\qquad
          \frac{d\ln\Pi}{dt} = \rho_{mix},

solved exactly: :math:`f_i(t) = \mathrm{softmax}_i(\ln f_{i0} + \kappa\rho_i t)`,
:math:`\Pi = \Pi_0 Z(t)^{1/\kappa}`, :math:`Z = \sum_k f_{k0}e^{\kappa\rho_k t}`.  The base is
t = 0, the free surface :math:`t\to-\infty`, and :math:`y(t) = (\Pi_0/\phi)\int_t^0
Z^{1/\kappa}dt'` is a quadrature of a smooth integrand bounded by :math:`e^{\rho_{min}t}`.
The mass constraints involve only the N-1 base logits.  :math:`\rho_{mix}` is handled
exactly, so no fixed-point iteration on it is needed.  The profile depends on y/H only.
"""
from __future__ import annotations

import numpy as np
from scipy.special import logsumexp, softmax

from .. import _checks
from . import _common
from .solve import find_base, log_base, solve_constant_diffusivity


def segregation_velocity(f, densities, pressure, shear_rate, theta, drag=2.5, d=1.0,
                         gravity=1.0, lightest_mass=1.0):
    r""":math:`v_{seg,i} = -(\rho_i - \rho_{mix}) d^2 g\cos\theta\,\dot\gamma/(6 c\tan\theta P)`.

    f (..., N) concentrations; pressure in m g / d^2; densities relative to the lightest
    species (material density of the lightest = lightest_mass / (pi d^3/6)).
    """
    rho = np.asarray(densities, dtype=float)
    rho_mat = rho / rho.min() * lightest_mass / (np.pi * d ** 3 / 6)
    f = np.asarray(f, dtype=float)
    rmix = f @ rho_mat
    th = np.radians(theta)
    return (-(rho_mat - rmix[..., None]) * d ** 2 * gravity * np.cos(th)
            * np.asarray(shear_rate)[..., None]
            / (6.0 * drag * np.tan(th) * np.asarray(pressure)[..., None]))


_XG, _WG = np.polynomial.legendre.leggauss(16)
_XG8, _WG8 = np.polynomial.legendre.leggauss(8)


def _integrand(t, logf0, rho, kappa, sens):
    """Columns g, f_i g (N), g^1.5/sqrt(rho_mix) [, dg/du (N-1), d(f_i g)/du (N x (N-1))]."""
    n = rho.size
    L = logf0[None, :] + t[:, None] * (kappa * rho)[None, :]
    mx = L.max(axis=1)
    lz = mx + np.log(np.exp(L - mx[:, None]).sum(axis=1))
    g = np.exp(lz / kappa)
    f = np.exp(L - lz[:, None])
    rmix = f @ rho
    cols = [g[:, None], f * g[:, None], (g ** 1.5 / np.sqrt(rmix))[:, None]]
    if sens:
        k = n - 1
        f0 = np.exp(logf0)
        df = f[:, :k] - f0[None, :k]
        cols.append(g[:, None] * df / kappa)
        eye = np.eye(n)[:, :k]
        dfg = (f * g[:, None])[:, :, None] * (eye[None] - f[:, None, :k]
                                              + df[:, None, :] / kappa)
        cols.append(dfg.reshape(t.size, n * k))
    return np.hstack(cols)


def _panel_sums(a, b, func, x=_XG, w=_WG):
    mid = 0.5 * (a + b)
    half = 0.5 * (b - a)
    t = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    vals = func(t).reshape(a.size, x.size, -1)
    return np.einsum("pqc,q->pc", vals, w) * half[:, None]


def _t_quadrature(logf0, rho, kappa, sens=False, rtol=1e-14):
    r"""Integrals over replicator time t in (-inf, 0] by adaptive composite Gauss-Legendre.

    The integrand is an explicit, analytic function of t (no ODE): g = Z^{1/kappa} <= e^{rho_min t}
    so [-50/rho_min, 0] holds all but e^-50 of it.  Panels are split where the 16- and 8-point
    rules differ by more than ``rtol`` of the total; dominance crossovers of the species
    (where f changes on the scale 1/(kappa drho)) start as panel edges.

    Returns
    -------
    edges : (P+1,) panel edges, ascending; sums : (P, C) panel integrals of the columns.
    """
    n = rho.size
    t_end = -50.0 / rho.min()
    func = lambda t: _integrand(t, logf0, rho, kappa, sens)
    cross = []
    for i in range(n):
        for j in range(i + 1, n):
            dr = rho[j] - rho[i]
            if dr != 0:
                tc = (logf0[i] - logf0[j]) / (kappa * dr)
                if t_end < tc < 0:
                    cross.append(tc)
    edges = np.unique(np.concatenate([np.linspace(t_end, 0.0, 33), cross]))
    a, b = edges[:-1], edges[1:]
    done_a, done_b, done_s = [], [], []
    total_scale = None
    for _ in range(60):
        s16 = _panel_sums(a, b, func)
        s8 = _panel_sums(a, b, func, _XG8, _WG8)
        if total_scale is None:
            # Absolute tolerance tied to G = int g (every column is at most of that size): the
            # mass constraints need M_i/G to ~1e-14 absolute, not relative to a tiny M_i.
            total_scale = np.abs(s16[:, 0]).sum()
        bad = np.any(np.abs(s16 - s8) > rtol * total_scale, axis=1)
        if a.size > 20000:  # cannot happen for analytic integrands; guard memory anyway
            bad[:] = False
        done_a.append(a[~bad]); done_b.append(b[~bad]); done_s.append(s16[~bad])
        if not bad.any():
            break
        m = 0.5 * (a[bad] + b[bad])
        a, b = np.concatenate([a[bad], m]), np.concatenate([m, b[bad]])
    A = np.concatenate(done_a)
    order = np.argsort(A)
    edges = np.append(A[order], np.concatenate(done_b)[order][-1])
    return edges, np.vstack(done_s)[order]


def _t_of_fraction(edges, sums, targets, logf0, rho, kappa):
    """Invert G(t) = int_t^0 g = targets (vectorised Newton inside the bracketing panel)."""
    g_panel = sums[:, 0]
    # G at the left edge of each panel (t ascending, G decreasing)
    G_left = np.cumsum(g_panel[::-1])[::-1]
    G_right = np.append(G_left[1:], 0.0)
    j = np.clip(np.searchsorted(-G_left, -targets, side="left") - 1, 0, g_panel.size - 1)
    # move to the panel with G_right <= target <= G_left
    j = np.where(targets > G_left[j], np.maximum(j - 1, 0), j)
    a, b = edges[j], edges[j + 1]
    gfun = lambda t: _integrand(t, logf0, rho, kappa, False)[:, 0]
    t = 0.5 * (a + b)
    for _ in range(60):
        mid, half = 0.5 * (t + b), 0.5 * (b - t)
        nodes = mid[:, None] + half[:, None] * _XG[None, :]
        I = (gfun(nodes.ravel()).reshape(nodes.shape) @ _WG) * half
        h = G_right[j] + I - targets
        tn = np.clip(t + h / gfun(t), a, b)
        if np.all(np.abs(tn - t) <= 1e-15 * (1 + np.abs(t))):
            t = tn
            break
        t = tn
    return t, j


def _cumulative_column(edges, sums, t, j, col, logf0, rho, kappa):
    """int_t^0 of integrand column ``col`` for points t inside panels j."""
    right = np.append(np.cumsum(sums[::-1, col])[::-1][1:], 0.0)
    b = edges[j + 1]
    mid, half = 0.5 * (t + b), 0.5 * (b - t)
    nodes = mid[:, None] + half[:, None] * _XG[None, :]
    vals = _integrand(nodes.ravel(), logf0, rho, kappa, False)[:, col].reshape(nodes.shape)
    return right[j] + (vals @ _WG) * half


def particle_force_profile(densities, fractions, height, y=None, points=25, theta=25.0,
                           drag=2.5, b=0.041, d=1.0, rheology=None, packing_fraction=None,
                           diffusivity=None, species=None, tol=1e-10, lightest_mass=1.0,
                           gravity=1.0, base_velocity=0.0):
    r"""Steady N-species profile of the particle force-based model, with P(y), shear rate, v_x.

    Parameters
    ----------
    densities, fractions, height, y, points
        As in :func:`analysis.continuum.linear_profile`.
    theta : float
        Inclination in degrees; :math:`\mu = \tan\theta` everywhere.
    drag : float
        Drag coefficient c of the modified Stokes law (calibrate with
        :func:`analysis.calibration.calibrate_drag`).
    b : float
        :math:`D = b\dot\gamma d^2`.
    rheology : xarray.Dataset, optional
        :math:`\mu(I)`, :math:`\phi(I)` parameters (:func:`analysis.rheology.default_rheology`,
        :func:`analysis.rheology.fit_rheology`); gives the uniform I and :math:`\phi`.
    packing_fraction : float, optional
        Override :math:`\phi` (uniform).
    diffusivity : float, optional
        Constant D instead of :math:`b\dot\gamma d^2` (then the shear rate does not cancel).
    lightest_mass : float
        Mass of the lightest particle (pressure units m g/d^2).
    base_velocity : float
        Slip velocity v_x(0).

    Returns
    -------
    xarray.Dataset
        ``concentration`` (y, species), ``pressure``, ``shear_rate``, ``velocity_x`` (y),
        ``mixture_density`` (y); attrs: I, phi, kappa, mass_constraint_error.
    """
    from ..rheology import steady_flow_state
    rho, fT = _checks.composition(densities, fractions)
    n = rho.size
    H, yy = _common.y_grid(height, y, points)
    _checks.in_range("theta", theta, 0, 90, lo_open=True, hi_open=True)
    _checks.positive("drag", drag)
    _checks.positive("b", b)
    I, phi = steady_flow_state(theta, rheology)
    if packing_fraction is not None:
        phi = _checks.in_range("packing_fraction", packing_fraction, 0, 1, lo_open=True)
    th = np.radians(theta)
    rel = rho / rho.min()
    rho_L_mat = lightest_mass / (np.pi * d ** 3 / 6)
    names = _common.species_names(species, n)
    attrs = {"theta_deg": float(theta), "drag": float(drag), "b": b, "d": d,
             "inertial_number": float(I), "packing_fraction": float(phi)}
    if diffusivity is not None:
        _checks.positive("diffusivity", diffusivity)
        w = lambda f, Pi: -(rel - f @ rel) * d * d / (6.0 * drag * np.tan(th) * Pi)
        r = solve_constant_diffusivity(w, fT, rel, H, yy, diffusivity, th, I, phi, d,
                                       "volume-mean", tol, gravity)
        f = r["concentration"]
        Pi = r["Pi"]
        attrs["diffusivity"] = float(diffusivity)
        gdot, vx = r["shear_rate"], r["velocity_x"] + base_velocity
        base, err = r["base"], r["mass_error"]
    else:
        kappa = 1.0 / (6.0 * drag * b * np.tan(th) * phi)
        attrs["kappa"] = kappa
        attrs["diffusivity"] = "b shear_rate d^2"

        def mean(u):
            _, sums = _t_quadrature(log_base(u), rel, kappa)
            tot = sums.sum(axis=0)
            return tot[1:1 + n] / tot[0]

        def mean_jac(u):
            _, sums = _t_quadrature(log_base(u), rel, kappa, sens=True)
            tot = sums.sum(axis=0)
            G, M = tot[0], tot[1:1 + n]
            k = n - 1
            dG = tot[n + 2:n + 2 + k]
            dM = tot[n + 2 + k:].reshape(n, k)
            return M / G, dM / G - np.outer(M, dG) / G ** 2

        u, err, _ = find_base(mean, fT, tol, mean_jac=mean_jac)
        logf0 = log_base(u)
        base = np.exp(logf0)
        edges, sums = _t_quadrature(logf0, rel, kappa)
        G_end = sums[:, 0].sum()
        eta = yy / H
        t, j = _t_of_fraction(edges, sums, np.minimum(eta, 1.0) * G_end, logf0, rel, kappa)
        Kc = _cumulative_column(edges, sums, t, j, n + 1, logf0, rel, kappa)
        L = logf0[None, :] + np.outer(t, kappa * rel)
        f = softmax(L, axis=1)
        lg = logsumexp(L, axis=1) / kappa
        at_top = eta >= 1.0
        if np.any(at_top):
            # y = H is t = -inf: the one-sided limit puts all material in the lightest species.
            lim = np.where(rel == rel.min(), base, 0.0)
            f[at_top] = lim / lim.sum()
            lg[at_top] = -np.inf
        Pi0 = phi * H / G_end
        Pi = Pi0 * np.exp(lg)
        gc = gravity * np.cos(th)
        rmix = f @ rel
        gdot = I / d * np.sqrt(gc * Pi / rmix)
        vx = base_velocity + I / d * np.sqrt(gc * Pi0) * (Pi0 / phi) * Kc
    pressure = gravity * np.cos(th) * rho_L_mat * Pi
    extra = {
        "pressure": ("y", pressure, {"units": "m g / d^2", "definition":
                                     "P = g cos(theta) int_y^H phi rho_mix dy'"}),
        "shear_rate": ("y", gdot, {"units": "sqrt(g/d)",
                                   "definition": "shear_rate = (I/d) sqrt(P/rho_mix)"}),
        "velocity_x": ("y", vx, {"units": "sqrt(g d)",
                                 "definition": "v_x = v_x(0) + int_0^y shear_rate dy'"}),
        "mixture_density": ("y", f @ rel, {"units": "rho_lightest"}),
    }
    return _common.profile_dataset(yy, names, rho, fT, f, base, "particle-force", err, attrs,
                                   extra)
