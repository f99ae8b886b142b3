"""Argument handling and output assembly shared by the continuum models."""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import _checks


def species_names(species, n):
    if species is None:
        return [f"s{i}" for i in range(n)]
    names = [str(s) for s in species]
    if len(names) != n or len(set(names)) != n:
        raise ValueError(f"species must give {n} distinct names, got {species!r}")
    return names


def y_grid(height, y, points):
    h = _checks.positive("height", height)
    if y is None:
        p = int(points)
        if p < 2:
            raise ValueError(f"points must be >= 2, got {points!r}")
        return h, np.linspace(0.0, h, p)
    yy = np.asarray(y, dtype=float).ravel()
    if yy.size == 0 or np.any(~np.isfinite(yy)) or yy.min() < 0 or yy.max() > h:
        raise ValueError(f"y must be finite values in [0, height={h}], got range "
                         f"{yy.min() if yy.size else None}..{yy.max() if yy.size else None}")
    return h, yy


def profile_dataset(y, names, densities, fractions, f, base, model, mass_error, attrs,
                    extra=None):
    """Dataset over (y, species) comparable with DEM profiles."""
    ds = xr.Dataset(
        {"concentration": (("y", "species"), np.asarray(f),
                           {"units": "1", "long_name": "species concentration f_i"}),
         "base_concentration": ("species", np.asarray(base),
                                {"units": "1", "long_name": "f_i(y=0)"}),
         "total_fraction": ("species", np.asarray(fractions), {"units": "1"})},
        coords={"y": ("y", np.asarray(y, dtype=float), {"units": "d"}),
                "species": names,
                "density": ("species", np.asarray(densities, dtype=float),
                            {"units": "rho_lightest"})},
        attrs={"model": model, "mass_constraint_error": float(mass_error), **attrs})
    for k, (dims, val, at) in (extra or {}).items():
        ds[k] = (dims, np.asarray(val), at)
    return ds


def mass_constraint_error(ds):
    r"""max_i |(1/H) int_0^H f_i dy - f_i^T| recomputed from a fine-grid prediction (trapezoid).

    Only a check of the output; the solvers report the error of their own high-order quadrature
    in ``attrs['mass_constraint_error']``.
    """
    y = ds["y"].values
    f = ds["concentration"].values
    H = y[-1] - y[0]
    m = np.trapezoid(f, y, axis=0) / H
    return float(np.max(np.abs(m - ds["total_fraction"].values)))
