"""Strip profiles from a Dataset: concentration, mixture velocity, shear rate, y-gradients.

All functions take the runner's Dataset (docs/dataset.md) or DataArrays cut from it and return
DataArrays that keep the Dataset's coordinates, with units in ``attrs``.
"""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.signal import savgol_filter

from . import _checks

GRADIENT_METHODS = ("forward", "central", "smooth")


def total_packing_fraction(ds):
    r"""Total packing fraction :math:`\phi = \sum_j \phi_j` per strip.

    Parameters
    ----------
    ds : xarray.Dataset
        Run Dataset with ``packing_fraction`` (time, y, species).

    Returns
    -------
    xarray.DataArray
        ``packing_fraction`` summed over ``species``.
    """
    _checks.has_vars(ds, ["packing_fraction"])
    phi = ds["packing_fraction"].sum("species", skipna=True)
    phi.name = "total_packing_fraction"
    phi.attrs = {"units": "1", "long_name": "total packing fraction",
                 "definition": "phi = sum_j phi_j"}
    return phi


def concentration(ds, min_packing_fraction=1e-6):
    r"""Species concentration :math:`f_j = \phi_j / \phi`.

    Parameters
    ----------
    ds : xarray.Dataset
        Run Dataset with ``packing_fraction``.
    min_packing_fraction : float, optional
        Strips whose total packing fraction is at or below this value (empty space above the
        free surface) get NaN, since f_j is undefined there.

    Returns
    -------
    xarray.DataArray
        ``concentration`` with the dimensions of ``packing_fraction``.
    """
    _checks.positive("min_packing_fraction", min_packing_fraction, allow_zero=True)
    phi = total_packing_fraction(ds)
    f = (ds["packing_fraction"] / phi).where(phi > min_packing_fraction)
    f.name = "concentration"
    f.attrs = {"units": "1", "long_name": "species concentration",
               "definition": "f_j = phi_j / phi"}
    return f


def mixture_velocity(ds, component="x"):
    r"""Volume-weighted mixture velocity :math:`v_{mix} = \sum_j \phi_j v_j / \phi`.

    Uses ``mixture_velocity_<component>`` when the Dataset has it, otherwise rebuilds it from the
    species velocities and packing fractions.

    Parameters
    ----------
    ds : xarray.Dataset
    component : {"x", "y", "z"}

    Returns
    -------
    xarray.DataArray
        (time, y) mixture velocity in sqrt(g d).
    """
    _checks.choice("component", component, ("x", "y", "z"))
    name = f"mixture_velocity_{component}"
    if name in ds:
        v = ds[name].copy()
    else:
        _checks.has_vars(ds, ["packing_fraction", f"velocity_{component}"])
        phi_j = ds["packing_fraction"]
        v = (phi_j * ds[f"velocity_{component}"].fillna(0.0)).sum("species") / phi_j.sum("species")
        v.name = name
    v.attrs = dict(v.attrs)
    v.attrs.setdefault("units", "sqrt(g d)")
    v.attrs["long_name"] = f"mixture velocity, {component} component"
    return v


def gradient(da, dim="y", method="central", window=5, polyorder=2):
    r"""Derivative of a profile along ``dim``.

    method="central":  second-order central differences (one-sided at the ends): the derivative
    at the strip centres, where the profile's own values are (the default).
    method="forward":  :math:`(q_{k+1} - q_k)/(y_{k+1} - y_k)` (the study's choice); the last point
    uses the backward difference.  This is the derivative at :math:`y_{k+1/2}`, half a strip
    above the value it is stored with.
    method="smooth":   derivative of a local least-squares polynomial (Savitzky-Golay, ``window``
    points, degree ``polyorder``); needs a uniform grid.

    Parameters
    ----------
    da : xarray.DataArray
    dim : str
    method : {"forward", "central", "smooth"}
    window, polyorder : int
        Savitzky-Golay settings for method="smooth".

    Returns
    -------
    xarray.DataArray
        d(da)/d(dim), same shape and coordinates; NaN propagates.
    """
    _checks.choice("method", method, GRADIENT_METHODS)
    if dim not in da.dims:
        raise ValueError(f"dim must be one of da.dims {da.dims}, got {dim!r}")
    n = da.sizes[dim]
    if n < 2:
        raise ValueError(f"{dim} needs at least 2 points for a derivative, got {n}")
    coord = da[dim]
    if method == "forward":
        dq = da.shift({dim: -1}) - da
        dy = coord.shift({dim: -1}) - coord
        g = dq / dy
        back = (da - da.shift({dim: 1})) / (coord - coord.shift({dim: 1}))
        last = {dim: n - 1}
        g = g.copy()
        g[last] = back[last]
    elif method == "central":
        g = da.differentiate(dim)
    else:
        window = int(window)
        polyorder = int(polyorder)
        if window % 2 == 0 or window < 3 or window > n:
            raise ValueError(f"window must be odd, >= 3 and <= {n} (points along {dim}), "
                             f"got {window}")
        if not 0 < polyorder < window:
            raise ValueError(f"polyorder must be in [1, window-1], got {polyorder}")
        y = np.asarray(coord, dtype=float)
        h = np.diff(y)
        if not np.allclose(h, h[0], rtol=1e-6):
            raise ValueError("method='smooth' needs a uniform grid along " + dim)
        # NaNs (empty strips) would poison the filter: fill by interpolation, mask back after.
        filled = da.interpolate_na(dim, fill_value="extrapolate") if da.isnull().any() else da
        axis = da.get_axis_num(dim)
        vals = savgol_filter(np.asarray(filled.values, dtype=float), window, polyorder,
                             deriv=1, delta=float(h[0]), axis=axis, mode="interp")
        g = da.copy(data=vals).where(da.notnull())
    g.attrs = {"method": method}
    units = da.attrs.get("units")
    if units:
        g.attrs["units"] = f"({units})/d"
    return g


def shear_rate(ds, method="central", **kwargs):
    r"""Shear rate :math:`\dot\gamma = d v_x / d y` of the mixture velocity profile.

    Parameters
    ----------
    ds : xarray.Dataset or xarray.DataArray
        A run Dataset (uses the mixture x-velocity) or a velocity DataArray with a ``y`` dim.
    method : {"central", "forward", "smooth"}
        See :func:`gradient`.  The study uses "forward" (half a strip off the strip centres).

    Returns
    -------
    xarray.DataArray
        ``shear_rate`` in sqrt(g/d).
    """
    v = mixture_velocity(ds, "x") if isinstance(ds, xr.Dataset) else ds
    g = gradient(v, "y", method=method, **kwargs)
    g.name = "shear_rate"
    g.attrs.update({"units": "sqrt(g/d)", "long_name": "shear rate",
                    "definition": "shear_rate = d v_x / d y"})
    return g


def layer_height(ds, min_packing_fraction=0.1):
    r"""Flowing-layer height H: upper edge of the highest strip with :math:`\phi` above a threshold.

    Returns
    -------
    xarray.DataArray
        (time,) height in d.
    """
    phi = total_packing_fraction(ds)
    if "y_bounds" in ds:
        top = ds["y_bounds"].isel(bnds=1)
    else:
        dy = float(ds["y"][1] - ds["y"][0])
        top = ds["y"] + 0.5 * dy
    h = top.where(phi > min_packing_fraction).max("y")
    h.name = "layer_height"
    h.attrs = {"units": "d", "min_packing_fraction": min_packing_fraction}
    return h


def time_average(ds, start=None, end=None):
    """Mean over windows whose centre lies in [start, end] (steady-state profiles).

    Keeps attrs; the averaged ``time`` range is recorded in attrs.
    """
    sel = ds.sel(time=slice(start, end))
    if sel.sizes.get("time", 0) == 0:
        raise ValueError(f"no time windows in [start, end] = [{start}, {end}]; "
                         f"time runs {float(ds.time.min())}..{float(ds.time.max())}")
    out = sel.mean("time", keep_attrs=True)
    out.attrs = dict(ds.attrs)
    out.attrs["time_average"] = f"{float(sel.time.min())}..{float(sel.time.max())}"
    return out
