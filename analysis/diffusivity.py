r"""Diffusivity from the mean-square displacement, and the fit of b in :math:`D = b\dot\gamma d^2`."""
from __future__ import annotations

import numpy as np
import xarray as xr

from . import _checks


LAG_RTOL = 0.01  # lags within 1 % above max_lag are the nominal lag max_lag


def diffusivity_from_msd(ds, max_lag=None, species_mean=True):
    r"""D(y) from the y mean-square displacement: least squares through the origin of
    :math:`\langle\Delta y^2\rangle = 2 D\,\Delta t` over lags up to ``max_lag``:

    .. math:: D = \frac{\sum_k \langle\Delta y^2\rangle_k \Delta t_k}{2\sum_k \Delta t_k^2}

    Parameters
    ----------
    ds : xarray.Dataset
        With ``msd_y`` (time, lag, y, species).
    max_lag : float, optional
        Keep lags short enough that particles stay near their strip. A stored lag is a whole
        number of steps, a fraction of a percent off its nominal value (1.0002 at dt = t_c/50,
        0.9982 at t_c/20 with the fast preset), so lags up to ``max_lag * (1 + LAG_RTOL)`` count:
        the same nominal lags are used whatever the time step.
    species_mean : bool
        Also average over species weighted by ``particle_count`` (or packing fraction).

    Returns
    -------
    xarray.DataArray
        ``diffusivity`` (time, y[, species]) in d^2 sqrt(g/d).
    """
    _checks.has_vars(ds, ["msd_y"])
    msd = ds["msd_y"]
    if max_lag is not None:
        _checks.positive("max_lag", max_lag)
        msd = msd.sel(lag=msd["lag"].values[msd["lag"].values <= max_lag * (1.0 + LAG_RTOL)])
    lag = msd["lag"]
    ok = msd.notnull()
    num = (msd * lag).where(ok).sum("lag")
    den = 2.0 * (lag ** 2).where(ok).sum("lag")
    D = (num / den).where(ok.any("lag"))
    if species_mean:
        wname = "particle_count" if "particle_count" in ds else "packing_fraction"
        if wname in ds:
            w = ds[wname].reindex_like(D).fillna(0.0)
            D = (D.fillna(0.0) * w).sum("species") / w.sum("species").where(w.sum("species") > 0)
        else:
            D = D.mean("species")
    D.name = "diffusivity"
    D.attrs = {"units": "d^2 sqrt(g/d)", "definition": "D = <dy^2>/(2 dt), fit through origin",
               "max_lag": "all" if max_lag is None else max_lag}
    return D


def fit_diffusion_coefficient(diffusivity, shear_rate, d=1.0, min_shear_rate=1e-3, mask=None):
    r"""Fit b in :math:`D = b\dot\gamma d^2` by least squares through the origin.

    .. math:: \hat b = \frac{\sum D\dot\gamma}{d^2\sum\dot\gamma^2},\qquad
              \mathrm{se}(\hat b) = \sqrt{\frac{s^2}{d^4\sum\dot\gamma^2}},\
              s^2 = \frac{\sum (D - \hat b\dot\gamma d^2)^2}{n-1}

    Returns
    -------
    xarray.Dataset
        ``b``, ``b_stderr``, ``n``, ``mean_diffusivity``.
    """
    D, g = xr.broadcast(diffusivity, shear_rate)
    ok = np.isfinite(D) & np.isfinite(g) & (g > min_shear_rate)
    if mask is not None:
        ok = ok & mask
    x = g.values[ok.values] * d * d
    y = D.values[ok.values]
    if x.size < 2:
        raise ValueError(f"need >= 2 strips with shear_rate > {min_shear_rate}, got {x.size}")
    b = float(x @ y / (x @ x))
    s2 = float(np.sum((y - b * x) ** 2) / (x.size - 1))
    se = float(np.sqrt(s2 / (x @ x)))
    return xr.Dataset({"b": ((), b), "b_stderr": ((), se), "n": ((), int(x.size)),
                       "mean_diffusivity": ((), float(y.mean()), {"units": "d^2 sqrt(g/d)"})},
                      attrs={"model": "D = b shear_rate d^2"})
