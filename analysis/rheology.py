r"""Granular rheology for the particle force-based model: mu(I), phi(I) (the drag coefficient is
fitted in :mod:`analysis.calibration`).

Parametrisation (the study does not give one):

.. math:: \mu(I) = \mu_s + \frac{\mu_2-\mu_s}{1 + I_0/I}\quad(\text{Jop et al. 2006}),\qquad
          \phi(I) = \phi_c - a_\phi I\quad(\text{da Cruz et al. 2005}),

:math:`I = \dot\gamma d/\sqrt{P/\rho_p}`.  In a steady chute :math:`\mu = \tan\theta` at every
depth, so I and :math:`\phi` are uniform and each inclination contributes one (I, mu) point;
fitting three mu(I) parameters needs runs at three or more angles.
"""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.optimize import curve_fit

from . import _checks
from .profiles import concentration, shear_rate, total_packing_fraction

#: Placeholder parameters (GDR MiDi / Jop et al. glass beads; phi(I) from da Cruz et al.) until
#: our own monodisperse runs are fitted with :func:`fit_rheology`.
DEFAULT_RHEOLOGY = {"mu_s": float(np.tan(np.radians(20.9))), "mu_2": float(np.tan(np.radians(32.76))),
                    "I0": 0.279, "phi_c": 0.60, "phi_slope": 0.30}


def rheology_dataset(mu_s, mu_2, I0, phi_c, phi_slope, stderr=None, source="user"):
    """Rheology parameters as an xarray Dataset (one scalar variable each, optional _stderr)."""
    vals = {"mu_s": mu_s, "mu_2": mu_2, "I0": I0, "phi_c": phi_c, "phi_slope": phi_slope}
    ds = xr.Dataset({k: ((), float(v)) for k, v in vals.items()},
                    attrs={"mu_of_I": "mu = mu_s + (mu_2 - mu_s)/(1 + I0/I)",
                           "phi_of_I": "phi = phi_c - phi_slope * I", "source": source})
    for k, v in (stderr or {}).items():
        ds[f"{k}_stderr"] = ((), float(v))
    return ds


def default_rheology():
    """Placeholder rheology (see :data:`DEFAULT_RHEOLOGY`); replace by :func:`fit_rheology`."""
    return rheology_dataset(**DEFAULT_RHEOLOGY, source="placeholder: Jop et al. 2006 / "
                            "da Cruz et al. 2005; calibrate from monodisperse DEM")


def _params(rheology):
    if rheology is None:
        rheology = default_rheology()
    get = (lambda k: float(rheology[k])) if hasattr(rheology, "data_vars") or isinstance(
        rheology, dict) else None
    try:
        return {k: get(k) for k in ("mu_s", "mu_2", "I0", "phi_c", "phi_slope")}
    except (KeyError, TypeError) as e:
        raise ValueError("rheology must be a Dataset/dict with mu_s, mu_2, I0, phi_c, "
                         f"phi_slope ({e})") from None


def friction_coefficient(inertial_number, rheology=None):
    r""":math:`\mu(I) = \mu_s + (\mu_2-\mu_s)/(1 + I_0/I)`."""
    p = _params(rheology)
    I = np.asarray(inertial_number, dtype=float)
    return p["mu_s"] + (p["mu_2"] - p["mu_s"]) / (1.0 + p["I0"] / I)


def inertial_number_from_friction(mu, rheology=None):
    r"""Inverse of mu(I): :math:`I = I_0(\mu-\mu_s)/(\mu_2-\mu)`, for :math:`\mu_s<\mu<\mu_2`."""
    p = _params(rheology)
    mu = float(mu)
    if not p["mu_s"] < mu < p["mu_2"]:
        raise ValueError(f"tan(theta) = {mu:.4f} must lie in (mu_s, mu_2) = ({p['mu_s']:.4f}, "
                         f"{p['mu_2']:.4f}) for a steady flow under this rheology")
    return p["I0"] * (mu - p["mu_s"]) / (p["mu_2"] - mu)


def packing_fraction_of_inertial_number(inertial_number, rheology=None):
    r""":math:`\phi(I) = \phi_c - a_\phi I`."""
    p = _params(rheology)
    return p["phi_c"] - p["phi_slope"] * np.asarray(inertial_number, dtype=float)


def steady_flow_state(theta, rheology=None):
    r"""Uniform inertial number and packing fraction of a steady chute flow:
    :math:`\mu(I) = \tan\theta`, :math:`\phi = \phi(I)`.

    Parameters
    ----------
    theta : float
        Inclination in degrees, (0, 90).
    """
    _checks.in_range("theta", theta, 0, 90, lo_open=True, hi_open=True)
    I = inertial_number_from_friction(np.tan(np.radians(theta)), rheology)
    phi = float(packing_fraction_of_inertial_number(I, rheology))
    if not 0 < phi < 1:
        raise ValueError(f"rheology gives packing fraction {phi} at theta={theta}; "
                         "phi_c and phi_slope must keep it in (0, 1)")
    return float(I), phi


def local_rheology(ds, shear_rate_method="central", d=None):
    r"""Per-strip inertial number, friction coefficient and packing fraction.

    .. math:: I = \dot\gamma d/\sqrt{P/\rho_{mix}},\quad \mu = -\sigma_{xy}/\sigma_{yy},\quad
              P = \sigma_{yy},\quad \rho_{mix} = \sum_j f_j m_j/(\pi d^3/6)

    The Dataset's stress is compressive positive (docs/dataset.md): under a flow down +x the
    shear stress on a horizontal plane is then negative, :math:`\sigma_{xy} = -\tan\theta\,P`
    in a steady chute, hence the sign of mu.

    Returns
    -------
    xarray.Dataset
        ``inertial_number``, ``friction_coefficient``, ``packing_fraction``, ``pressure`` with
        the (time, y) dims of the input.
    """
    _checks.has_vars(ds, ["stress_xy", "stress_yy", "packing_fraction"])
    dd = float(ds["diameter"].values.ravel()[0]) if (d is None and "diameter" in ds.coords) else (d or 1.0)
    m = ds["mass"] if "mass" in ds.coords else xr.ones_like(ds["species"], dtype=float)
    rho_p = m / (np.pi * dd ** 3 / 6)
    f = concentration(ds)
    rmix = (f * rho_p).sum("species")
    P = ds["stress_yy"]
    gdot = shear_rate(ds, method=shear_rate_method)
    I = gdot * dd / np.sqrt(P.where(P > 0) / rmix)
    return xr.Dataset({"inertial_number": I, "friction_coefficient": -ds["stress_xy"] / P,
                       "packing_fraction": total_packing_fraction(ds), "pressure": P})


def fit_rheology(runs, time_range=None, y_range=(3.0, None), min_pressure=1.0,
                 shear_rate_method="central", p0=None):
    r"""Fit :math:`\mu(I)` and :math:`\phi(I)` to steady monodisperse runs at several angles.

    Each run is time-averaged over ``time_range``; strips in ``y_range`` (default: from 3 d
    above the base, where the base perturbs the flow) with pressure above ``min_pressure``
    (excludes the dilute free surface) are pooled.

    Parameters
    ----------
    runs : sequence of xarray.Dataset
        Need ``stress_xy``, ``stress_yy``, ``packing_fraction``, velocities.

    Returns
    -------
    xarray.Dataset
        Parameters with ``_stderr``; attrs list the number of points and runs.
    """
    runs = list(runs)
    if len(runs) < 1:
        raise ValueError("runs must contain at least one Dataset")
    Is, mus, phis = [], [], []
    for ds in runs:
        sel = ds.sel(time=slice(*time_range)) if time_range else ds
        avg = sel.mean("time", keep_attrs=True) if "time" in sel.dims else sel
        loc = local_rheology(avg.expand_dims("time"), shear_rate_method).isel(time=0)
        ok = np.isfinite(loc["inertial_number"]) & (loc["pressure"] > min_pressure)
        ok = ok & np.isfinite(loc["friction_coefficient"])
        lo, hi = y_range if y_range is not None else (None, None)
        if lo is not None:
            ok = ok & (loc["y"] >= lo)
        if hi is not None:
            ok = ok & (loc["y"] <= hi)
        Is.append(loc["inertial_number"].values[ok.values])
        mus.append(loc["friction_coefficient"].values[ok.values])
        phis.append(loc["packing_fraction"].values[ok.values])
    I = np.concatenate(Is)
    mu = np.concatenate(mus)
    phi = np.concatenate(phis)
    if I.size < 4:
        raise ValueError(f"only {I.size} usable strips; need >= 4 (check y_range, min_pressure)")
    model = lambda x, ms, m2, i0: ms + (m2 - ms) / (1.0 + i0 / x)
    guess = p0 or [max(mu.min() - 0.02, 0.05), mu.max() + 0.1, max(np.median(I), 1e-3)]
    popt, pcov = curve_fit(model, I, mu, p0=guess, bounds=([0, 0, 1e-6], [5, 5, 10]),
                           maxfev=20000)
    A = np.vstack([np.ones_like(I), -I]).T
    coef, res, *_ = np.linalg.lstsq(A, phi, rcond=None)
    dof = max(I.size - 2, 1)
    s2 = float(np.sum((phi - A @ coef) ** 2) / dof)
    cov = s2 * np.linalg.inv(A.T @ A)
    perr = np.sqrt(np.diag(pcov))
    out = rheology_dataset(popt[0], popt[1], popt[2], coef[0], coef[1],
                           stderr={"mu_s": perr[0], "mu_2": perr[1], "I0": perr[2],
                                   "phi_c": np.sqrt(cov[0, 0]), "phi_slope": np.sqrt(cov[1, 1])},
                           source=f"fit to {len(runs)} monodisperse run(s)")
    out.attrs.update({"n_points": int(I.size), "n_runs": len(runs),
                      "inertial_number_range": f"{I.min():.4g}..{I.max():.4g}"})
    return out
