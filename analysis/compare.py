r"""Comparison of continuum predictions with DEM profiles."""
from __future__ import annotations

import numpy as np
import xarray as xr

from .profiles import concentration, layer_height, total_packing_fraction


def rmsd(prediction, dem, min_packing_fraction=0.1, height=None):
    r"""Root mean square deviation per species on the DEM strip grid.

    .. math:: RMSD_j = \sqrt{\frac{1}{N_{bin}}\sum_{k=1}^{N_{bin}}
              [f^{th}_j(y_k) - f^{DEM}_j(y_k)]^2}

    The prediction is interpolated (linearly, on its own fine grid) to the DEM strip centres
    y_k below the layer height; strips with total packing fraction below
    ``min_packing_fraction`` are not counted.

    Parameters
    ----------
    prediction : xarray.Dataset
        Continuum output with ``concentration`` (y, species).
    dem : xarray.Dataset
        DEM Dataset (with or without ``time``; a time mean is taken) or a Dataset that already has
        ``concentration`` (y, species).

    Returns
    -------
    xarray.DataArray
        ``rmsd`` (species,), attrs ``n_bin``.
    """
    if "concentration" in dem:
        f_dem = dem["concentration"]
        mask = xr.ones_like(f_dem.isel(species=0), dtype=bool)
    else:
        avg = dem.mean("time", keep_attrs=True) if "time" in dem.dims else dem
        f_dem = concentration(avg)
        mask = total_packing_fraction(avg) > min_packing_fraction
        if height is None:
            height = float(layer_height(avg.expand_dims("time"), min_packing_fraction).isel(time=0))
    if height is not None:
        mask = mask & (f_dem["y"] <= height)
    pred_names = [str(s) for s in prediction["species"].values]
    dem_names = [str(s) for s in f_dem["species"].values]
    if set(pred_names) != set(dem_names):
        raise ValueError(f"species differ: prediction {pred_names}, DEM {dem_names}")
    y = f_dem["y"].where(mask, drop=True)
    fp = prediction["concentration"].interp(y=y.values)
    fd = f_dem.sel(y=y.values)
    diff = (fp.transpose("y", "species") - fd.transpose("y", "species").sel(species=fp.species))
    out = np.sqrt((diff ** 2).mean("y"))
    out.name = "rmsd"
    out.attrs = {"units": "1", "n_bin": int(y.size), "model": prediction.attrs.get("model", "")}
    return out.drop_vars([c for c in out.coords if c not in ("species",)], errors="ignore")
