"""Segregation velocities, observation windows, pooling of runs and binning by concentration.

Sign convention: velocities are positive upward (+y), so light species have v_seg > 0.

Derivatives: the shear rate and df_i/dy are taken by central differences by default, so that
they sit at the strip centres y_k where v_i, v_mix and f_i are.  The study's forward
differences ("forward") belong at y_k + 1/2 and pair them with values at y_k, a half-strip
shift that biases v_seg/shear_rate where the shear rate varies (near the base and the surface).

Near-pure layers: the diffusional correction divides by f_i.  A strip that holds on average
fewer than ``min_particles`` particles of species i (window mean of ``particle_count``) has an
f_i set by a visit or two of single particles, and 1/f_i is unbounded there (in a strip with
0.06 particles of the species on average the correction came out 5 +- 24 against ~0.05 beside
it); such strips are left out of the corrected velocity, and the sample sets record them as
dropped, with the reason.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from . import _checks, defaults
from .profiles import concentration, gradient, mixture_velocity, shear_rate, total_packing_fraction


def _diffusivity(ds, diffusivity, b, shear_rate_method, d):
    if diffusivity is None:
        if isinstance(b, str):
            _checks.choice("b", b, ("measured",))
            from .diffusivity import measured_b
            b = float(measured_b(ds, shear_rate_method)["b"])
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


#: Default floor of the diffusional correction: particles of species i in a strip (window mean).
#: With N_i particles the strip's f_i has a Poisson relative error of about 1/sqrt(N_i), and
#: 1/f_i an error at least as large, growing without bound as N_i -> 0: at N_i = 2 it is ~70 %,
#: which the pooling of many strips still averages; below one particle a single visit decides.
MIN_PARTICLES = 2.0

FLOOR_REASON = "f_i below the floor: fewer than min_particles particles of species i in the strip"


def species_particle_count(ds):
    """Mean number of particles of each species per strip (time, y, species).

    ``particle_count`` when the Dataset has it; otherwise estimated from the packing fraction,
    the strip volume (``box_x`` x ``box_z`` x ``strip_width`` attrs) and the particle volume.
    """
    if "particle_count" in ds:
        return ds["particle_count"]
    _checks.has_vars(ds, ["packing_fraction"])
    missing = [k for k in ("box_x", "box_z", "strip_width") if k not in ds.attrs]
    if missing:
        raise ValueError(f"Dataset lacks particle_count and attrs {missing} to estimate it; "
                         "pass min_particles=0 to switch the floor off")
    dd = np.asarray(ds["diameter"], float) if "diameter" in ds.coords else np.ones(ds.sizes["species"])
    vol = float(ds.attrs["box_x"]) * float(ds.attrs["box_z"]) * float(ds.attrs["strip_width"])
    vp = xr.DataArray(np.pi / 6 * dd ** 3, dims="species", coords={"species": ds["species"]})
    return ds["packing_fraction"] * vol / vp


def below_floor(ds, min_particles=MIN_PARTICLES):
    """True where a strip holds fewer than ``min_particles`` particles of the species."""
    _checks.positive("min_particles", min_particles, allow_zero=True)
    n = species_particle_count(ds)
    out = n < float(min_particles)
    out.name = "below_floor"
    out.attrs = {"definition": f"particle_count < {min_particles}", "reason": FLOOR_REASON}
    return out


def diffusional_velocity(ds, diffusivity=None, b=defaults.B,
                         shear_rate_method=defaults.DERIVATIVE,
                         gradient_method=defaults.DERIVATIVE, d=None, min_packing_fraction=1e-6,
                         min_particles=MIN_PARTICLES):
    r"""Diffusional velocity :math:`v_{diff,i} = \frac{D}{f_i}\frac{\partial f_i}{\partial y}`.

    Parameters
    ----------
    ds : xarray.Dataset
        Run Dataset with ``packing_fraction`` and ``velocity_x``/``mixture_velocity_x``.
    diffusivity : float or xarray.DataArray, optional
        Measured D (e.g. from :func:`analysis.diffusivity.diffusivity_from_msd`); default
        :math:`D = b\dot\gamma d^2`.
    b : float or "measured"
        Diffusion coefficient in :math:`D = b\dot\gamma d^2`: "measured" (the default, the
        report's) fits it to the MSD of the windows of ``ds``
        (:func:`analysis.diffusivity.measured_b`: pass the windows to measure on, e.g. the
        steady ones); a number, e.g. the study's 0.041, is used as given.
    shear_rate_method, gradient_method : {"central", "forward", "smooth"}
        Derivatives of v_x and of f_i along y ("central": at the strip centres; "forward", the
        study's, belongs half a strip higher).
    min_particles : float
        Floor: strips with fewer particles of species i (window mean) get NaN (see
        :data:`MIN_PARTICLES`); 0 keeps every strip with f_i > 0.

    Returns
    -------
    xarray.DataArray
        (time, y, species) in sqrt(g d); attrs name the floor and the derivatives.
    """
    d = _diameter(ds, d)
    D = _diffusivity(ds, diffusivity, b, shear_rate_method, d)
    f = concentration(ds, min_packing_fraction)
    dfdy = gradient(f, "y", method=gradient_method)
    keep = f > 0
    if min_particles:
        keep = keep & ~below_floor(ds, min_particles)
    v = D * dfdy / f.where(keep)
    v.name = "diffusional_velocity"
    v.attrs = {"units": "sqrt(g d)", "definition": "v_diff,i = (D/f_i) df_i/dy",
               "gradient_method": gradient_method, "shear_rate_method": shear_rate_method,
               "min_particles": float(min_particles),
               "floor": f"strips with particle_count < {min_particles} of species i: NaN"}
    return v


def segregation_velocity(ds, diffusion_correction=False, diffusivity=None, b=defaults.B,
                         shear_rate_method=defaults.DERIVATIVE,
                         gradient_method=defaults.DERIVATIVE, d=None,
                         min_packing_fraction=1e-6, min_particles=MIN_PARTICLES):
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
    diffusivity, b, shear_rate_method, gradient_method, d, min_particles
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
                                     min_packing_fraction, min_particles)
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
                               b=defaults.B, shear_rate_method=defaults.DERIVATIVE,
                               gradient_method=defaults.DERIVATIVE,
                               min_shear_rate=1e-3, min_packing_fraction=0.1, y_range=None,
                               run=0, d=None, min_particles=MIN_PARTICLES,
                               quantity="segregation"):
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
    min_particles : float
        Floor of the diffusional correction (:func:`diffusional_velocity`); samples below it
        are kept in the set, flagged ``dropped`` = 1, with NaN velocity, so that binning can
        say which bins lost samples and why.
    quantity : {"segregation", "diffusional"}
        "diffusional": the samples hold :math:`v_{diff,i}/\dot\gamma` instead (the
        correction alone, :func:`diffusional_velocity`; ``diffusion_correction`` is then
        ignored), in the same variable, so that the same binning applies (the study's Fig. 6).

    Returns
    -------
    xarray.Dataset
        Dimension ``sample``; coordinates ``species``, ``run``, ``time``, ``y``; variable
        ``dropped`` (1 where the floor removed the sample; reason in its attrs).
    """
    _checks.positive("min_shear_rate", min_shear_rate, allow_zero=True)
    if quantity not in ("segregation", "diffusional"):
        raise ValueError(f"quantity must be 'segregation' or 'diffusional', got {quantity!r}")
    if quantity == "diffusional":
        diffusion_correction = True  # the floor applies as for the corrected velocity
        vseg = diffusional_velocity(ds, diffusivity, b, shear_rate_method, gradient_method, d,
                                    min_particles=min_particles)
    else:
        vseg = segregation_velocity(ds, diffusion_correction, diffusivity, b, shear_rate_method,
                                    gradient_method, d, min_particles=min_particles)
    if diffusion_correction and min_particles:
        floor = below_floor(ds, min_particles)
    else:
        floor = xr.zeros_like(ds["packing_fraction"], dtype=bool)
    gdot = shear_rate(ds, method=shear_rate_method)
    f = concentration(ds)
    phi = total_packing_fraction(ds)
    names = [str(s) for s in ds["species"].values]
    if partner is not None and partner not in names:
        raise ValueError(f"partner must be one of {names}, got {partner!r}")
    ok_common = (gdot > min_shear_rate) & (phi > min_packing_fraction)
    if y_range is not None:
        ok_common = ok_common & (ds["y"] >= y_range[0]) & (ds["y"] <= y_range[1])
    cols = {k: [] for k in ("x", "v", "sp", "t", "y", "drop")}
    for s in names:
        fi = f.sel(species=s)
        fj = f.sel(species=partner) if (partner and partner != s) else 1.0 - fi
        w = vseg.sel(species=s) / gdot
        low = floor.sel(species=s) & (fi > 0)
        ok = ok_common & (np.isfinite(w) | low) & np.isfinite(fj) & (fi > 0)
        ok = ok.transpose(*w.dims)
        fj_b, w_b, ok_b, low_b = xr.broadcast(fj, w, ok, low.transpose(*w.dims))
        m = ok_b.values
        tt, yy = xr.broadcast(w["time"], w["y"])
        tt = tt.transpose(*w.dims).values
        yy = yy.transpose(*w.dims).values
        cols["x"].append(fj_b.values[m])
        cols["v"].append(w_b.values[m])
        cols["t"].append(tt[m])
        cols["y"].append(yy[m])
        cols["sp"].append(np.full(int(m.sum()), s, dtype=object))
        cols["drop"].append(low_b.values[m].astype(np.int8))
    n = sum(len(a) for a in cols["x"])
    drop = np.concatenate(cols["drop"])
    vals = np.concatenate(cols["v"])
    vals[drop == 1] = np.nan
    out = xr.Dataset(
        {"concentration_other": ("sample", np.concatenate(cols["x"]), {"units": "1"}),
         "scaled_segregation_velocity": ("sample", vals,
                                         {"units": "d", "definition": (
                                             "v_diff,i / shear_rate" if quantity == "diffusional"
                                             else "v_seg,i / shear_rate")}),
         "dropped": ("sample", drop, {"reason": FLOOR_REASON,
                                      "min_particles": float(min_particles)})},
        coords={"species": ("sample", np.concatenate(cols["sp"]).astype(str)),
                "run": ("sample", np.full(n, run)),
                "time": ("sample", np.concatenate(cols["t"])),
                "y": ("sample", np.concatenate(cols["y"]))},
        attrs={"diffusion_correction": int(bool(diffusion_correction)), "quantity": quantity,
               "shear_rate_method": shear_rate_method, "gradient_method": gradient_method,
               "b": b, "min_particles": float(min_particles) if diffusion_correction else 0.0,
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
    Samples flagged ``dropped`` (below the floor of the diffusional correction) are not
    averaged; ``dropped_count`` says how many each bin lost (see :func:`dropped_bins`).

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
    dropped = np.zeros((len(species), nb), dtype=int)
    x_all = samples["concentration_other"].values
    v_all = samples["scaled_segregation_velocity"].values
    sp_all = samples["species"].values
    drop_all = (samples["dropped"].values.astype(bool) if "dropped" in samples
                else np.zeros(x_all.shape, bool))
    for a, s in enumerate(species):
        m = sp_all == s
        kd = np.clip(np.searchsorted(edges, x_all[m & drop_all], side="right") - 1, 0, nb - 1)
        dropped[a] = np.bincount(kd, minlength=nb)
        m &= ~drop_all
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
    reason = samples["dropped"].attrs.get("reason", "") if "dropped" in samples else ""
    return xr.Dataset(
        {"scaled_segregation_velocity": (("species", "concentration_bin"), mean, {"units": "d"}),
         "scaled_segregation_velocity_stderr": (("species", "concentration_bin"), stderr,
                                                {"units": "d"}),
         "scaled_segregation_velocity_std": (("species", "concentration_bin"), std,
                                             {"units": "d"}),
         "concentration_other_mean": (("species", "concentration_bin"), xmean, {"units": "1"}),
         "count": (("species", "concentration_bin"), count),
         "dropped_count": (("species", "concentration_bin"), dropped, {"reason": reason})},
        coords={"species": species, "concentration_bin": centres,
                "bin_lower": ("concentration_bin", edges[:-1]),
                "bin_upper": ("concentration_bin", edges[1:])},
        attrs={**samples.attrs, "bin_width": width})


def dropped_bins(binned):
    """The bins that lost samples to the floor of the diffusional correction, as a table.

    Returns
    -------
    list of dict
        One per (species, bin) with dropped samples: ``species``, ``bin`` ([lower, upper) of
        f_j), ``dropped``, ``kept``, ``reason`` (``bin emptied`` when nothing was left).
    """
    out = []
    if "dropped_count" not in binned:
        return out
    reason = binned["dropped_count"].attrs.get("reason", FLOOR_REASON)
    for s in binned["species"].values.tolist():
        row = binned.sel(species=s)
        for k in np.flatnonzero(row["dropped_count"].values > 0):
            kept = int(row["count"].values[k])
            out.append({"species": str(s),
                        "bin": [float(binned["bin_lower"].values[k]),
                                float(binned["bin_upper"].values[k])],
                        "dropped": int(row["dropped_count"].values[k]), "kept": kept,
                        "reason": reason + ("; bin emptied" if kept == 0 else "")})
    return out
