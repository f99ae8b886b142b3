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


def measured_b(ds, shear_rate_method=None, min_packing_fraction=0.1):
    r"""b in :math:`D = b\dot\gamma d^2` measured on ``ds``'s own MSD, as the report measures it
    on a run's steady windows: D(y) from ``msd_y`` (:func:`diffusivity_from_msd`) and the shear
    rate, each averaged over the windows of ``ds``, fitted over the strips of the flowing layer
    (total packing fraction above ``min_packing_fraction`` and at or below the layer height of
    the time-mean profile). Pass the windows to measure on (e.g. the steady ones).

    Returns
    -------
    xarray.Dataset
        ``b``, ``b_stderr``, ``n``, ``mean_diffusivity`` (:func:`fit_diffusion_coefficient`).
    """
    from . import defaults, profiles

    if "msd_y" not in ds:
        raise ValueError("b='measured' needs msd_y (sampling.fields with 'msd'); pass b as a "
                         f"number, e.g. the study's b={defaults.STUDY_B}")
    method = defaults.DERIVATIVE if shear_rate_method is None else shear_rate_method
    D = diffusivity_from_msd(ds).mean("time")
    gd = profiles.shear_rate(ds, method=method).mean("time")
    phi = profiles.total_packing_fraction(ds).mean("time")
    avg = ds.mean("time", keep_attrs=True)
    H = float(profiles.layer_height(avg.expand_dims("time")).isel(time=0))
    mask = (phi > min_packing_fraction) & (ds["y"] <= H)
    fit = fit_diffusion_coefficient(D, gd, mask=mask)
    fit.attrs.update({"measured_on": f"{ds.sizes['time']} windows, strips with phi > "
                      f"{min_packing_fraction:g} up to H = {H:g}", "shear_rate": method})
    return fit


def mixing_diffusivity(separation: xr.DataArray, height: float, start: float | None = None
                       ) -> xr.Dataset:
    r"""D from the mixing of identical particles tagged by height.

    In a layer of depth H with no flux through its base and its free surface, the separation
    s = y_upper - y_lower of the two tagged halves' centres of mass relaxes through the odd
    cosine modes of the diffusion equation, the slowest being

    .. math:: s(t) \propto \exp(-t/\tau_{mix}),\qquad \tau_{mix} = \frac{H^2}{\pi^2 D}

    (mode n decays n^2 times faster, and a step start puts 1/n^2 of the amplitude in it). The
    fit is a straight line through log s; from ``start`` or, by default, from a quarter of the
    first pass's tau_mix after the record's start (mode 3 down to e^{-9/4} of its 1/9 share).
    Where D varies with depth, this D is a mean weighted by sin^2(pi y/H): it tests the MSD's
    D_avg with an independent observable, not the same number twice.

    Returns
    -------
    xarray.Dataset
        ``mixing_time`` (± ``mixing_time_stderr``, the line's standard error: the windows are
        correlated, so a lower bound), ``diffusivity`` = H^2/(pi^2 tau_mix) (±
        ``diffusivity_stderr``), ``fit_start``, ``height``, ``n`` (windows fitted).
    """
    H = _checks.positive("height", height)
    s = separation.dropna("time")
    t = np.asarray(s["time"].values, float)
    y = np.abs(np.asarray(s.values, float))

    def line(lo):
        m = (t >= lo) & (y > 0)
        if m.sum() < 3:
            raise ValueError(f"separation: need >= 3 windows after t = {lo:g}, got {int(m.sum())}")
        (slope, icept), cov = np.polyfit(t[m], np.log(y[m]), 1, cov=True)
        if not slope < 0:
            raise ValueError("separation: the tagged halves do not mix (log s does not fall)")
        return -1.0 / slope, float(np.sqrt(cov[0, 0])) / slope ** 2, int(m.sum())

    if start is None:
        tau, _, _ = line(t[0])
        start = t[0] + tau / 4.0
        if np.sum(t >= start) < 3:
            start = t[0]
    tau, tau_se, n = line(float(start))
    D = H * H / (np.pi ** 2 * tau)
    return xr.Dataset(
        {"mixing_time": ((), tau, {"units": "sqrt(d/g)"}),
         "mixing_time_stderr": ((), tau_se, {"units": "sqrt(d/g)"}),
         "diffusivity": ((), D, {"units": "d^2 sqrt(g/d)"}),
         "diffusivity_stderr": ((), D * tau_se / tau, {"units": "d^2 sqrt(g/d)"}),
         "fit_start": ((), float(start), {"units": "sqrt(d/g)"}),
         "height": ((), H, {"units": "d"}), "n": ((), n)},
        attrs={"model": "s ~ exp(-t/tau_mix), tau_mix = H^2/(pi^2 D)"})
