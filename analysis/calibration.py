r"""Calibration of the particle force-based model: the drag coefficient c from a DEM run.

It lives apart from :mod:`analysis.rheology` (the mu(I), phi(I) law) because it needs the
continuum model, which itself needs the rheology: rheology <- continuum <- calibration, no cycle.
"""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.optimize import least_squares

from .continuum import particle_force_profile
from .profiles import concentration, layer_height, total_packing_fraction


def calibrate_drag(ds, theta=None, b=0.041, rheology=None, packing_fraction=None,
                   time_range=None, height=None, drag0=2.5, min_packing_fraction=0.1):
    r"""Drag coefficient c of the particle force-based model from one steady mixture run.

    Minimises :math:`\sum_{y}\sum_{i<N}[f_i^{PF}(y; c) - f_i^{DEM}(y)]^2` over the strips of the
    (time-averaged) DEM profile; the uncertainty is the least-squares standard error
    :math:`\sqrt{s^2 (J^TJ)^{-1}}`, s^2 the residual variance.

    Parameters
    ----------
    ds : xarray.Dataset
        Steady run (or its time average) with ``packing_fraction``; ``theta_deg`` from attrs if
        ``theta`` is None.
    height : float, optional
        Layer height H (default from :func:`analysis.profiles.layer_height`).

    Returns
    -------
    xarray.Dataset
        ``drag``, ``drag_stderr``, ``rmsd`` per species.
    """
    theta = float(ds.attrs.get("theta_deg")) if theta is None else float(theta)
    sel = ds.sel(time=slice(*time_range)) if (time_range and "time" in ds.dims) else ds
    avg = sel.mean("time", keep_attrs=True) if "time" in sel.dims else sel
    f_dem = concentration(avg)
    phi_tot = total_packing_fraction(avg)
    H = float(layer_height(avg.expand_dims("time"), min_packing_fraction).isel(time=0)) \
        if height is None else float(height)
    ok = (phi_tot > min_packing_fraction) & (avg["y"] <= H)
    y = avg["y"].values[ok.values]
    fd = f_dem.transpose("y", "species").values[ok.values]
    rho = np.asarray(avg["density"], dtype=float)
    mean_f = np.nanmean(fd, axis=0)
    fT = mean_f / mean_f.sum()

    def resid(p):
        pred = particle_force_profile(rho, fT, H, y=y, theta=theta, drag=float(p[0]), b=b,
                                      rheology=rheology, packing_fraction=packing_fraction)
        # Species N carries no information beyond 1 - sum of the others: leave it out so the
        # residual count (and the standard error) is not inflated.
        return (pred["concentration"].values - fd)[:, :-1].ravel()

    sol = least_squares(resid, [drag0], bounds=([1e-3], [1e3]), x_scale=[drag0],
                        diff_step=1e-6)
    J = sol.jac
    dof = max(sol.fun.size - 1, 1)
    s2 = float(sol.fun @ sol.fun / dof)
    se = float(np.sqrt(s2 / (J.T @ J).item()))
    pred = particle_force_profile(rho, fT, H, y=y, theta=theta, drag=float(sol.x[0]), b=b,
                                  rheology=rheology, packing_fraction=packing_fraction)
    rmsd = np.sqrt(np.mean((pred["concentration"].values - fd) ** 2, axis=0))
    return xr.Dataset({"drag": ((), float(sol.x[0])), "drag_stderr": ((), se),
                       "rmsd": ("species", rmsd)},
                      coords={"species": avg["species"].values},
                      attrs={"theta_deg": theta, "b": b, "height": H,
                             "definition": "least-squares fit of the particle force-based "
                                           "profile to the DEM concentration profile"})
