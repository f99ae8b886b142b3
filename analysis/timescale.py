r"""Segregation time scale from the centre-of-mass history of each species.

.. math:: y_{com}(t) = y^0_{com} + (y^\infty_{com} - y^0_{com})\left(1 - e^{-(t-t_0)/\tau}\right),
          \quad t \ge t_0,

t0 being the dilation time after which the heavy species' centre of mass starts to fall.  For
t >= t0 the model is degenerate in (y0, t0) (shifting t0 rescales y0 - y_inf by e^{dt0/tau}),
so t0 is located first and then (y0, y_inf, tau) are fitted with t0 fixed.  tau does not depend
on that degeneracy; the uncertainty of t0 is propagated into y0.

Why the dilation matters for tau_L against tau_H: for equal-size species the number-weighted
centres of mass obey :math:`\sum_i f_i y_i(t) = y_{mix}(t)`, so with a bed of constant height
every species relaxes with one and the same tau.  Species time scales differ only through the
motion of :math:`y_{mix}`: a bed still dilating after the tilt adds a fast rise to every
species, which makes the rising (light) species look faster and the sinking (heavy) one slower.
Two ways to locate t0:

* ``"sinking-maximum"``: the maximum of the centre of mass of the species that sinks most.  In a
  shallow layer segregation outruns the dilation, the maximum falls in the first window and the
  fit starts while the bed is still rising (in the reduced runs of this repository: t0 = 10-70
  against a dilation time scale of 22-35, tau_H - tau_L = 24-50).
* ``"mixture-plateau"`` (the default, the report's: analysis.defaults): fit the mixture centre
  of mass :math:`y_{mix}(t)` with one exponential of time scale tau_dil and start at
  t_first + 3 tau_dil, when 95 % of the dilation is done. The composition comes from the
  Dataset's ``fraction`` coordinate (analysis.mixture), which ``ds.center_of_mass_y`` carries.
"""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.optimize import curve_fit

import warnings

from . import _checks, defaults, mixture


def center_of_mass_model(t, y0, y_inf, t0, tau):
    r""":math:`y_0 + (y_\infty - y_0)(1 - e^{-(t-t_0)/\tau})` for t >= t0, y0 before."""
    t = np.asarray(t, dtype=float)
    return np.where(t >= t0, y0 + (y_inf - y0) * (-np.expm1(-(t - t0) / tau)), y0)


DILATION_METHODS = ("sinking-maximum", "mixture-plateau")
DILATION_SETTLE = 3.0   # dilation time scales after which the bed height is 95 % settled


def mixture_center_of_mass(com, fractions=None):
    r"""Number-weighted mixture centre of mass :math:`y_{mix}(t) = \sum_i f_i y_i(t)`.

    Parameters
    ----------
    com : xarray.DataArray
        ``center_of_mass_y`` (time, species).
    fractions : sequence of float, optional
        Number fractions of the species, in the order of ``com.species``; default: the
        ``fraction`` coordinate that ``com`` carries (analysis.mixture.fractions).
    """
    w = np.asarray(mixture.fractions(com) if fractions is None else fractions, dtype=float)
    if w.shape != (com.sizes["species"],) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"fractions must give one number >= 0 per species "
                         f"({com.sizes['species']}), got {fractions!r}")
    w = xr.DataArray(w / w.sum(), dims="species", coords={"species": com["species"]})
    y = (com * w).sum("species")
    y.name = "mixture_center_of_mass_y"
    y.attrs = {"units": "d", "definition": "sum_i f_i y_com,i"}
    return y


def fit_dilation(com, fractions=None, settle=DILATION_SETTLE):
    r"""Dilation of the bed after the tilt, from the mixture centre of mass.

    Fits :math:`y_{mix} = a + (b - a)(1 - e^{-(t - t_1)/\tau_{dil}})` (t_1 the first window)
    over the first 10 tau_dil of the record (refined twice from the whole record, so that a
    later slow drift does not bias it).

    Returns
    -------
    xarray.Dataset
        Scalars ``dilation_rise`` (b - a, d), ``dilation_timescale`` (tau_dil) and ``t0`` =
        the first window at or after t_1 + settle tau_dil, with ``*_stderr``.
    """
    ym = mixture_center_of_mass(com, fractions)
    t = ym["time"].values.astype(float)
    y = ym.values.astype(float)
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    if t.size < 5:
        raise ValueError(f"need >= 5 windows to fit the dilation, got {t.size}")
    t1 = t[0]
    model = lambda tt, a, b, tau: a + (b - a) * (-np.expm1(-(tt - t1) / tau))
    span = t[-1] - t1
    tmax = t[-1]
    popt = pcov = None
    for _ in range(3):
        sel = t <= tmax
        if sel.sum() < 5:
            break
        p0 = [y[0], y[sel][-max(sel.sum() // 10, 1):].mean(), max(span / 20, 1e-6)]
        popt, pcov = curve_fit(model, t[sel], y[sel], p0=p0, maxfev=20000,
                               bounds=([-np.inf, -np.inf, 1e-9], [np.inf, np.inf, np.inf]))
        tmax = t1 + 10 * popt[2]
    perr = np.sqrt(np.diag(pcov))
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    target = t1 + float(settle) * popt[2]
    later = ym["time"].values[ym["time"].values >= target - 1e-9]
    t0 = float(later[0]) if later.size else float(ym["time"].values[-1])
    ds = xr.Dataset({"dilation_rise": ((), float(popt[1] - popt[0]), {"units": "d"}),
                     "dilation_rise_stderr": ((), float(np.hypot(perr[0], perr[1])),
                                              {"units": "d"}),
                     "dilation_timescale": ((), float(popt[2]), {"units": "sqrt(d/g)"}),
                     "dilation_timescale_stderr": ((), float(perr[2]), {"units": "sqrt(d/g)"}),
                     "t0": ((), t0, {"units": "sqrt(d/g)"}),
                     "t0_stderr": ((), float(np.hypot(0.5 * step, settle * perr[2])),
                                   {"units": "sqrt(d/g)"})},
                    attrs={"model": "y_mix = a + (b - a)(1 - exp(-(t - t_1)/tau_dil))",
                           "t0": f"first window at or after t_1 + {settle:g} tau_dil"})
    return ds


def dilation_time(com, species=None, smooth=3, method=defaults.DILATION, fractions=None):
    r"""Dilation time t0.

    method="sinking-maximum": the time of the maximum of the centre of mass of the sinking
    species; method="mixture-plateau": when the bed's dilation is 95 % done
    (:func:`fit_dilation`; ``fractions`` default to the ``fraction`` coordinate).

    Parameters
    ----------
    com : xarray.DataArray
        ``center_of_mass_y`` (time, species).
    species : str, optional
        Species whose maximum defines t0 (default: the one whose centre of mass falls most
        between the first and last quarter of the record).
    smooth : int
        Running-mean width (windows) applied before locating the maximum.

    Returns
    -------
    (t0, t0_stderr) : tuple of float
        t0_stderr is half the window spacing (the resolution of the record), combined with
        the error of the dilation time scale for method="mixture-plateau".
    """
    _checks.choice("method", method, DILATION_METHODS)
    if method == "mixture-plateau":
        if fractions is None:
            try:
                fractions = mixture.fractions(com)
            except ValueError as e:
                raise ValueError(f"method='mixture-plateau' {e}") from None
        fit = fit_dilation(com, fractions)
        return float(fit["t0"]), float(fit["t0_stderr"])
    if "species" not in com.dims:
        com = com.expand_dims(species=["s0"])
    if species is None:
        q = max(com.sizes["time"] // 4, 1)
        drop = com.isel(time=slice(0, q)).mean("time") - com.isel(time=slice(-q, None)).mean("time")
        species = str(com["species"].values[int(np.argmax(drop.values))])
    c = com.sel(species=species)
    if smooth and smooth > 1:
        c = c.rolling(time=int(smooth), center=True, min_periods=1).mean()
    k = int(np.nanargmax(c.values))
    t = com["time"].values
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return float(t[k]), 0.5 * dt


def fit_center_of_mass(com, t0=None, t_max=None, stable_start=None,
                       max_shift=defaults.MAX_SHIFT, dilation=defaults.DILATION, fractions=None):
    r"""Fit :math:`y_{com}(t)` per species; returns values with standard errors.

    Called with the defaults it is the report's fit (analysis.defaults): t0 after the bed's
    dilation ("mixture-plateau", from the Dataset's fractions), then a stable start.

    Parameters
    ----------
    com : xarray.Dataset or xarray.DataArray
        A run's Dataset, or its ``center_of_mass_y`` (time, species) in d.
    t0 : float, optional
        Dilation time; located by :func:`dilation_time` if None.
    t_max : float, optional
        Last time used in the fit.
    stable_start : bool, optional
        Default: True when t0 is located here, False when t0 is given (fit from that t0).
        :func:`dilation_time` locates t0 only to a window, and windows that still hold the
        dilation rise bias tau (they do not follow the exponential: on synthetic data with tau =
        300 and t0 between windows, tau came out 314 +- 2.5).  The exponential is memoryless, so
        a later start leaves tau unchanged once past the true t0: with ``stable_start`` the fit
        start steps by one window from t0 until tau agrees with the next step within the larger
        of their standard errors (at most ``max_shift`` steps; 300.6 +- 0.4 on the same data).
        The result's ``t0`` is then the fit start (y0 is the centre of mass there) and
        ``dilation_time`` holds the located t0.
    max_shift : int
        Most window steps tried with ``stable_start``.
    dilation, fractions
        How t0 is located when not given (:func:`dilation_time`). Where the mixture's dilation
        cannot be fitted, "mixture-plateau" falls back to "sinking-maximum" with a warning, as
        the report does; the result's ``dilation`` attribute says which was used.

    Returns
    -------
    xarray.Dataset
        (species,) variables ``y0``, ``y_inf``, ``tau`` and ``*_stderr``; scalar ``t0``,
        ``t0_stderr``, ``tau_mixture``, ``tau_mixture_stderr``.  Standard errors are from the
        least-squares covariance scaled by the residual variance.
    """
    if isinstance(com, xr.Dataset):
        _checks.has_vars(com, ["center_of_mass_y"])
        com = mixture.with_mixture(com)["center_of_mass_y"]
    if not isinstance(com, xr.DataArray) or "time" not in com.dims:
        raise ValueError("com must be a Dataset or a DataArray with a 'time' dimension "
                         "(the Dataset's center_of_mass_y)")
    _checks.choice("dilation", dilation, DILATION_METHODS)
    if stable_start is None:
        stable_start = defaults.STABLE_START and t0 is None
    if t0 is None and dilation == "mixture-plateau":
        if fractions is None:
            fractions = mixture.fractions(com)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit_dilation(com, fractions)
        except (ValueError, RuntimeError) as e:
            warnings.warn(f"the bed's dilation could not be fitted ({e}); t0 by "
                          "sinking-maximum instead", RuntimeWarning, stacklevel=2)
            dilation = "sinking-maximum"
    if stable_start:
        return _fit_stable_start(com, t0, t_max, int(max_shift), dilation, fractions)
    if "species" not in com.dims:
        com = com.expand_dims(species=["s0"])
    t0_se = 0.0
    t0_located = t0 is None
    if t0 is None:
        t0, t0_se = dilation_time(com, method=dilation, fractions=fractions)
    t = com["time"].values.astype(float)
    sel = t >= t0
    if t_max is not None:
        sel &= t <= t_max
    if sel.sum() < 5:
        raise ValueError(f"need >= 5 windows after t0={t0} to fit, got {int(sel.sum())}")
    names = [str(s) for s in com["species"].values]
    out = {k: [] for k in ("y0", "y_inf", "tau", "y0_stderr", "y_inf_stderr", "tau_stderr")}
    span = t[sel].max() - t0
    for s in names:
        y = com.sel(species=s).values.astype(float)[sel]
        ts = t[sel]
        ok = np.isfinite(y)
        ts, y = ts[ok], y[ok]
        model = lambda tt, y0, yi, tau: y0 + (yi - y0) * (-np.expm1(-(tt - t0) / tau))
        p0 = [y[0], y[-max(len(y) // 10, 1):].mean(), max(span / 3, 1e-6)]
        popt, pcov = curve_fit(model, ts, y, p0=p0, maxfev=20000,
                               bounds=([-np.inf, -np.inf, 1e-9], [np.inf, np.inf, np.inf]))
        perr = np.sqrt(np.diag(pcov))
        # y0 is the value at t0, so an error in t0 moves it by the initial slope times dt0.
        slope0 = (popt[1] - popt[0]) / popt[2]
        out["y0"].append(popt[0])
        out["y_inf"].append(popt[1])
        out["tau"].append(popt[2])
        out["y0_stderr"].append(float(np.hypot(perr[0], slope0 * t0_se)))
        out["y_inf_stderr"].append(perr[1])
        out["tau_stderr"].append(perr[2])
    tau = np.array(out["tau"])
    tse = np.array(out["tau_stderr"])
    ds = xr.Dataset({k: ("species", np.asarray(v), {"units": "d" if k.startswith("y") else "sqrt(d/g)"})
                     for k, v in out.items()},
                    coords={"species": names})
    ds["t0"] = ((), float(t0), {"units": "sqrt(d/g)"})
    ds["t0_stderr"] = ((), float(t0_se), {"units": "sqrt(d/g)"})
    ds["tau_mixture"] = ((), float(tau.mean()), {"units": "sqrt(d/g)",
                                                  "definition": "mean of species tau"})
    ds["tau_mixture_stderr"] = ((), float(np.sqrt(np.sum(tse ** 2)) / tau.size),
                                {"units": "sqrt(d/g)"})
    ds.attrs = {"model": "y(t) = y0 + (y_inf - y0)(1 - exp(-(t - t0)/tau))",
                "fit_range": f"{t0}..{t[sel].max()}",
                "dilation": dilation if t0_located else "t0 given"}
    return ds


def _fit_stable_start(com, t0, t_max, max_shift, dilation="sinking-maximum", fractions=None):
    t0_se = 0.0
    if t0 is None:
        t0, t0_se = dilation_time(com, method=dilation, fractions=fractions)
    t = com["time"].values
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    tried = []
    for k in range(max_shift + 2):
        try:
            tried.append(fit_center_of_mass(com, t0=t0 + k * step, t_max=t_max,
                                            stable_start=False))
        except (ValueError, RuntimeError):  # too few windows left, or no convergence
            break
    if not tried:
        raise ValueError(f"no centre-of-mass fit converged from t0 = {t0}")
    chosen = tried[min(len(tried) - 1, max_shift)]
    for a, b in zip(tried, tried[1:]):
        tol = max(float(a["tau_mixture_stderr"]), float(b["tau_mixture_stderr"]))
        if abs(float(a["tau_mixture"]) - float(b["tau_mixture"])) <= tol:
            chosen = a
            break
    chosen["dilation_time"] = ((), float(t0), {"units": "sqrt(d/g)"})
    chosen["dilation_time_stderr"] = ((), float(t0_se), {"units": "sqrt(d/g)"})
    chosen.attrs["start"] = "stable: t0 is the fit start, stepped past the dilation time"
    chosen.attrs["dilation"] = dilation
    return chosen


def mixture_timescale(fit):
    r"""Mixture segregation time scale :math:`\tau = \frac1N\sum_i\tau_i` and its standard error."""
    return float(fit["tau_mixture"]), float(fit["tau_mixture_stderr"])
