"""Segregation velocities, observation windows, pooling of runs and binning by concentration.

Sign convention: velocities are positive upward (+y), so light species have v_seg > 0.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from . import _checks
from .profiles import concentration, gradient, mixture_velocity, shear_rate, total_packing_fraction


def _diffusivity(ds, diffusivity, b, shear_rate_method, d):
    if diffusivity is None:
        _checks.positive("b", b)
        D = b * shear_rate(ds, method=shear_rate_method) * d ** 2
        D.attrs = {"units": "d^2 sqrt(g/d)", "definition": f"D = b shear_rate d^2, b={b}"}
        return D
    if np.isscalar(diffusivity):
        _checks.positive("diffusivity", diffusivity)
    return diffusivity


def _diameter(ds, d):
    if d is not None:
        return _checks.positive("d", d)
    if "diameter" in ds.coords:
        dd = np.asarray(ds["diameter"], dtype=float)
        if not np.allclose(dd, dd.flat[0]):
            raise ValueError("species diameters differ; pass d explicitly (the density-segregation "
                             "relations here assume one diameter)")
        return float(dd.flat[0])
    return 1.0


def diffusional_velocity(ds, diffusivity=None, b=0.041, shear_rate_method="forward",
                         gradient_method="forward", d=None, min_packing_fraction=1e-6):
    r"""Diffusional velocity :math:`v_{diff,i} = \frac{D}{f_i}\frac{\partial f_i}{\partial y}`.

    Parameters
    ----------
    ds : xarray.Dataset
        Run Dataset with ``packing_fraction`` and ``velocity_x``/``mixture_velocity_x``.
    diffusivity : float or xarray.DataArray, optional
        Measured D (e.g. from :func:`analysis.diffusivity.diffusivity_from_msd`); default
        :math:`D = b\dot\gamma d^2`.
    b : float
        Diffusion coefficient in :math:`D = b\dot\gamma d^2` (study: 0.041).
    shear_rate_method, gradient_method : {"forward", "central", "smooth"}
        Derivatives of v_x and of f_i along y.

    Returns
    -------
    xarray.DataArray
        (time, y, species) in sqrt(g d).
    """
    d = _diameter(ds, d)
    D = _diffusivity(ds, diffusivity, b, shear_rate_method, d)
    f = concentration(ds, min_packing_fraction)
    dfdy = gradient(f, "y", method=gradient_method)
    v = D * dfdy / f.where(f > 0)
    v.name = "diffusional_velocity"
    v.attrs = {"units": "sqrt(g d)", "definition": "v_diff,i = (D/f_i) df_i/dy",
               "gradient_method": gradient_method}
    return v


def segregation_velocity(ds, diffusion_correction=False, diffusivity=None, b=0.041,
                         shear_rate_method="forward", gradient_method="forward", d=None,
                         min_packing_fraction=1e-6):
    r"""Segregation velocity of each species.

    Without correction (linear model, Fan et al. 2014; Xiao et al. 2016):
    :math:`v_{seg,i} = v_i - v_{mix}`.
    With the diffusional correction (quadratic model, Duan et al. 2021):
    :math:`v_{seg,i} = v_i - v_{mix} + \frac{D}{f_i}\frac{\partial f_i}{\partial y}`.

    Parameters
    ----------
    ds : xarray.Dataset
        Needs ``velocity_y``, ``packing_fraction`` (and ``mixture_velocity_y`` or it is rebuilt).
    diffusion_correction : bool
    diffusivity, b, shear_rate_method, gradient_method, d
        As in :func:`diffusional_velocity`.

    Returns
    -------
    xarray.DataArray
        ``segregation_velocity`` (time, y, species) in sqrt(g d).
    """
    _checks.has_vars(ds, ["velocity_y", "packing_fraction"])
    v = ds["velocity_y"] - mixture_velocity(ds, "y")
    if diffusion_correction:
        v = v + diffusional_velocity(ds, diffusivity, b, shear_rate_method, gradient_method, d,
                                     min_packing_fraction)
    v.name = "segregation_velocity"
    v.attrs = {"units": "sqrt(g d)", "diffusion_correction": int(bool(diffusion_correction)),
               "definition": ("v_seg,i = v_i - v_mix + (D/f_i) df_i/dy" if diffusion_correction
                              else "v_seg,i = v_i - v_mix")}
    return v


def select_window(ds, start=None, end=None):
    """Windows whose centre time lies in [start, end] (sqrt(d/g), from the moment of tilting)."""
    if start is not None and end is not None and end < start:
        raise ValueError(f"end must be >= start, got start={start}, end={end}")
    out = ds.sel(time=slice(start, end))
    if out.sizes["time"] == 0:
        raise ValueError(f"no windows with centre in [{start}, {end}]; Dataset time spans "
                         f"{float(ds.time.min())}..{float(ds.time.max())}")
    out.attrs = dict(ds.attrs)
    out.attrs["time_window"] = f"[{start}, {end}]"
    return out


def select_window_tau(ds, tau, start=0.0, end=2.0, t0=None):
    r"""Windows in units of the segregation time scale: :math:`\max(t_0, s\tau) \le t \le e\tau`.

    Times count from the moment of tilting, as in the study ("t0 <= t <= 2 tau",
    "2 tau <= t <= 4 tau").  Passing t0 drops the dilation period.

    Parameters
    ----------
    tau : float
        Mixture segregation time scale (:func:`analysis.timescale.mixture_timescale`).
    start, end : float
        Window limits in units of tau.
    t0 : float, optional
        Dilation time; the window never starts before it.
    """
    tau = _checks.positive("tau", tau)
    _checks.positive("start", start, allow_zero=True)
    _checks.positive("end", end)
    lo = start * tau
    if t0 is not None:
        lo = max(lo, float(t0))
    out = select_window(ds, lo, end * tau)
    out.attrs["time_window_tau"] = f"[{start}, {end}] tau, tau={tau}, t0={t0}"
    return out


def scaled_segregation_samples(ds, diffusion_correction=False, partner=None, diffusivity=None,
                               b=0.041, shear_rate_method="forward", gradient_method="forward",
                               min_shear_rate=1e-3, min_packing_fraction=0.1, y_range=None,
                               run=0, d=None):
    r"""Flatten a run into samples of :math:`(f_j,\; v_{seg,i}/\dot\gamma)` per species.

    Each (time window, strip, species) becomes one sample: ``concentration_other`` = f_j, the
    concentration of the partner species (binary: the other species; N species: all others,
    1 - f_i, unless ``partner`` names one) and ``scaled_segregation_velocity`` =
    v_seg,i / shear_rate (units d).

    Parameters
    ----------
    ds : xarray.Dataset
        Already restricted to the observation window (:func:`select_window_tau`).
    min_shear_rate : float
        Strips with shear rate below this are dropped (the ratio is ill-defined there).
    min_packing_fraction : float
        Strips with total packing fraction below this (the dilute region above the free
        surface) are dropped.
    y_range : (float, float), optional
        Keep strips with centre in this range.
    run : int or str
        Label stored in the ``run`` coordinate (for pooling).

    Returns
    -------
    xarray.Dataset
        Dimension ``sample``; coordinates ``species``, ``run``, ``time``, ``y``.
    """
    _checks.positive("min_shear_rate", min_shear_rate, allow_zero=True)
    vseg = segregation_velocity(ds, diffusion_correction, diffusivity, b, shear_rate_method,
                                gradient_method, d)
    gdot = shear_rate(ds, method=shear_rate_method)
    f = concentration(ds)
    phi = total_packing_fraction(ds)
    names = [str(s) for s in ds["species"].values]
    if partner is not None and partner not in names:
        raise ValueError(f"partner must be one of {names}, got {partner!r}")
    ok_common = (gdot > min_shear_rate) & (phi > min_packing_fraction)
    if y_range is not None:
        ok_common = ok_common & (ds["y"] >= y_range[0]) & (ds["y"] <= y_range[1])
    cols = {k: [] for k in ("x", "v", "sp", "t", "y")}
    for s in names:
        fi = f.sel(species=s)
        fj = f.sel(species=partner) if (partner and partner != s) else 1.0 - fi
        w = vseg.sel(species=s) / gdot
        ok = ok_common & np.isfinite(w) & np.isfinite(fj) & (fi > 0)
        ok = ok.transpose(*w.dims)
        fj_b, w_b, ok_b = xr.broadcast(fj, w, ok)
        m = ok_b.values
        tt, yy = xr.broadcast(w["time"], w["y"])
        tt = tt.transpose(*w.dims).values
        yy = yy.transpose(*w.dims).values
        cols["x"].append(fj_b.values[m])
        cols["v"].append(w_b.values[m])
        cols["t"].append(tt[m])
        cols["y"].append(yy[m])
        cols["sp"].append(np.full(int(m.sum()), s, dtype=object))
    n = sum(len(a) for a in cols["x"])
    out = xr.Dataset(
        {"concentration_other": ("sample", np.concatenate(cols["x"]), {"units": "1"}),
         "scaled_segregation_velocity": ("sample", np.concatenate(cols["v"]),
                                         {"units": "d", "definition": "v_seg,i / shear_rate"})},
        coords={"species": ("sample", np.concatenate(cols["sp"]).astype(str)),
                "run": ("sample", np.full(n, run)),
                "time": ("sample", np.concatenate(cols["t"])),
                "y": ("sample", np.concatenate(cols["y"]))},
        attrs={"diffusion_correction": int(bool(diffusion_correction)),
               "shear_rate_method": shear_rate_method, "b": b,
               "species_names": ",".join(names),
               "time_window": ds.attrs.get("time_window", "")})
    return out


def pool_runs(samples):
    """Concatenate sample sets of several runs (e.g. different compositions) along ``sample``.

    Parameters
    ----------
    samples : sequence of xarray.Dataset
        Outputs of :func:`scaled_segregation_samples` (give each a distinct ``run``).
    """
    samples = list(samples)
    if not samples:
        raise ValueError("samples must contain at least one sample Dataset")
    out = xr.concat(samples, dim="sample", combine_attrs="drop_conflicts")
    out.attrs["n_runs"] = len(samples)
    return out


def bin_by_concentration(samples, width=0.02, min_count=1):
    r"""Average scaled segregation velocities in bins of the partner concentration f_j.

    Bins :math:`[k w, (k+1) w)` over [0, 1] (the last bin includes 1); per bin and species:
    mean, count, sample standard deviation and standard error :math:`s/\sqrt{n}` (NaN for n < 2).

    Returns
    -------
    xarray.Dataset
        Dims (species, concentration_bin); ``concentration_bin`` = bin centre.
    """
    _checks.in_range("width", width, 0, 1, lo_open=True)
    edges = np.linspace(0.0, 1.0, int(round(1.0 / width)) + 1)
    if not np.isclose(edges[1] - edges[0], width):
        edges = np.arange(0.0, 1.0 + 0.5 * width, width)
    centres = 0.5 * (edges[1:] + edges[:-1])
    species = list(dict.fromkeys(samples["species"].values.tolist()))
    nb = centres.size
    mean = np.full((len(species), nb), np.nan)
    xmean = np.full_like(mean, np.nan)
    std = np.full_like(mean, np.nan)
    count = np.zeros((len(species), nb), dtype=int)
    x_all = samples["concentration_other"].values
    v_all = samples["scaled_segregation_velocity"].values
    sp_all = samples["species"].values
    for a, s in enumerate(species):
        m = sp_all == s
        x, v = x_all[m], v_all[m]
        k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, nb - 1)
        cnt = np.bincount(k, minlength=nb)
        sv = np.bincount(k, v, minlength=nb)
        sx = np.bincount(k, x, minlength=nb)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu = sv / cnt
            ss = np.bincount(k, (v - mu[k]) ** 2, minlength=nb)
            sd = np.sqrt(ss / (cnt - 1))
        ok = cnt >= max(min_count, 1)
        mean[a, ok] = mu[ok]
        xmean[a, ok] = (sx / np.maximum(cnt, 1))[ok]
        std[a, cnt >= 2] = sd[cnt >= 2]
        count[a] = cnt
    stderr = std / np.sqrt(np.where(count >= 2, count, np.nan))
    return xr.Dataset(
        {"scaled_segregation_velocity": (("species", "concentration_bin"), mean, {"units": "d"}),
         "scaled_segregation_velocity_stderr": (("species", "concentration_bin"), stderr,
                                                {"units": "d"}),
         "scaled_segregation_velocity_std": (("species", "concentration_bin"), std,
                                             {"units": "d"}),
         "concentration_other_mean": (("species", "concentration_bin"), xmean, {"units": "1"}),
         "count": (("species", "concentration_bin"), count)},
        coords={"species": species, "concentration_bin": centres,
                "bin_lower": ("concentration_bin", edges[:-1]),
                "bin_upper": ("concentration_bin", edges[1:])},
        attrs={**samples.attrs, "bin_width": width})
