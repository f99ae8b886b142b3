r"""Synthetic Datasets that follow docs/dataset.md, generated from known parameters.

They exercise the estimators of this package with a known truth (stored as JSON in
``attrs['synthetic_truth']``).  The segregation velocities are built with the same discrete
shear rate and concentration gradient the analysis uses by default, so an estimator that works
recovers the parameters exactly up to the injected noise.

* :func:`segregating_run`: a binary (or N-species) mixture relaxing from uniform to a steady
  profile with a known time scale, with segregation velocities following the linear
  (:math:`S_D`) or quadratic (:math:`A, B`) law, centre-of-mass history with dilation, and MSD
  data with :math:`D = b\dot\gamma d^2`.
* :func:`rheology_run`: a steady monodisperse run obeying mu(I), phi(I).
* :func:`steady_mixture_run`: a steady mixture whose profile is the particle force-based
  prediction for a known drag coefficient.
"""
from __future__ import annotations

import json

import numpy as np
import xarray as xr

from . import continuum
from .profiles import gradient, shear_rate
from .rheology import default_rheology, steady_flow_state

BOX = 20.0


def _base_dataset(times, window, y, names, densities, phi_j, vx, vy, theta, title, truth,
                  fractions=None):
    nt, ny, ns = phi_j.shape
    fractions = np.full(ns, 1.0 / ns) if fractions is None else np.asarray(fractions, float)
    tb = np.column_stack([times - 0.5 * window, times + 0.5 * window])
    yb = np.column_stack([y - 0.5, y + 0.5])
    phi = phi_j.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        vmx = np.where(phi > 0, (phi_j * vx).sum(axis=2) / phi, np.nan)
    vxs = np.where(phi_j > 0, vx, np.nan)
    vys = np.where(phi_j > 0, vy, np.nan)
    ds = xr.Dataset(
        {"packing_fraction": (("time", "y", "species"), phi_j, {"units": "1"}),
         "particle_count": (("time", "y", "species"), phi_j * BOX * BOX / (np.pi / 6),
                            {"units": "1"}),
         "velocity_x": (("time", "y", "species"), vxs, {"units": "sqrt(g d)"}),
         "velocity_y": (("time", "y", "species"), vys, {"units": "sqrt(g d)"}),
         "velocity_z": (("time", "y", "species"), np.where(phi_j > 0, 0.0, np.nan),
                        {"units": "sqrt(g d)"}),
         "mixture_velocity_x": (("time", "y"), vmx, {"units": "sqrt(g d)"}),
         "mixture_velocity_y": (("time", "y"), np.where(phi > 0, 0.0, np.nan),
                                {"units": "sqrt(g d)"}),
         "mixture_velocity_z": (("time", "y"), np.where(phi > 0, 0.0, np.nan),
                                {"units": "sqrt(g d)"})},
        coords={"time": ("time", times, {"units": "sqrt(d/g)"}),
                "time_bounds": (("time", "bnds"), tb, {"units": "sqrt(d/g)"}),
                "y": ("y", y, {"units": "d"}),
                "y_bounds": (("y", "bnds"), yb, {"units": "d"}),
                "species": names,
                # the number fractions of the whole bed, as a run's Dataset has them
                "fraction": ("species", fractions, {"units": "1"}),
                "density": ("species", np.asarray(densities, float), {"units": "rho_lightest"}),
                "mass": ("species", np.asarray(densities, float) / min(densities),
                         {"units": "m_lightest"}),
                "diameter": ("species", np.ones(ns), {"units": "d"})},
        attrs={"Conventions": "CF-1.8", "title": title, "taichi_chute_version": "synthetic",
               "config": "", "arch": "none", "precision": "f64", "dt": 1e-4, "threads": 1,
               "theta_deg": float(theta), "box_x": BOX, "box_z": BOX, "strip_width": 1.0,
               "damping_convention": "gamma", "created": "1970-01-01T00:00:00Z",
               "units_note": "d = 1, m_lightest = 1, g = 1",
               "synthetic_truth": json.dumps(truth)})
    return ds


def truth(ds):
    """The parameters a synthetic Dataset was generated from (dict)."""
    return json.loads(ds.attrs["synthetic_truth"])


def segregating_run(densities=(1.0, 3.0), fractions=(0.5, 0.5), height=24, model="linear",
                    segregation_length=0.023, quadratic=None, tau=800.0, t0=40.0,
                    dilation=0.3, t_end=None, window=20.0, b=0.041, theta=25.0,
                    surface_velocity=6.0, noise_velocity=3e-4, noise_com=0.01,
                    noise_msd=0.0, lags=(0.5, 1.0, 1.5, 2.0), names=None, seed=0,
                    shear_rate_method="central", gradient_method="central", closure="auto"):
    r"""Mixture relaxing to its steady profile, with known segregation law, tau, t0 and b.

    Concentration: :math:`f_i(y,t) = f_i^T + [f_i^{ss}(y) - f_i^T]\,r(t)`,
    :math:`r = 1 - e^{-(t-t_0)/\tau}` after t0 (0 before), f^ss the model's steady profile.
    Velocity: Bagnold profile :math:`v_x = v_s[1 - (1-y/H)^{3/2}]`.  Segregation velocity:
    model="linear": :math:`v_i - v_{mix} = \dot\gamma\sum_j S_{ij} f_j` (uncorrected definition);
    model="quadratic": :math:`v_i - v_{mix} + \frac{D}{f_i}\partial_y f_i =
    \dot\gamma d\sum_j f_j(A_{ij} + B_{ij}f_j)` (corrected definition), :math:`D = b\dot\gamma d^2`.
    Centre of mass: the strip average of the profiles plus a linear dilation rise up to t0.
    MSD: :math:`2 b\dot\gamma d^2\,\Delta t` (+ noise).

    Parameters
    ----------
    segregation_length : float or (N, N) array
        S_D of the first species against the others (binary) or the full matrix.
    quadratic : (A, B) tuple of (N, N) arrays
        For model="quadratic".
    closure : str
        Closure of the steady profile (:mod:`analysis.continuum.solve`).
    """
    rng = np.random.default_rng(seed)
    rho = np.asarray(densities, float)
    fT = np.asarray(fractions, float)
    n = rho.size
    names = list(names) if names is not None else (
        ["light", "heavy"] if n == 2 else [f"s{i}" for i in range(n)])
    H = float(height)
    ny = int(round(H)) + 3
    y = np.arange(ny) + 0.5
    inside = y < H
    if t_end is None:
        t_end = t0 + 5 * tau
    times = np.arange(0.5 * window, t_end, window)
    nt = times.size
    if model == "linear":
        S = np.asarray(segregation_length, float)
        if S.ndim == 0:
            if n != 2:
                raise ValueError("segregation_length must be an N x N matrix for N != 2")
            S = np.array([[0.0, float(S)], [-float(S), 0.0]])
        ss = continuum.linear_profile(rho, fT, H, y=y[inside], segregation_length=S, b=b,
                                      closure=closure)
        w_of = lambda f: f @ S.T
        tr = {"model": "linear", "segregation_length": S.tolist()}
    elif model == "quadratic":
        A, B = (np.asarray(q, float) for q in quadratic)
        ss = continuum.quadratic_profile(rho, fT, H, A=A, B=B, y=y[inside], b=b,
                                         closure=closure)
        w_of = lambda f: continuum.shear_scaled_velocity(f, A, B, 1.0)
        tr = {"model": "quadratic", "A": A.tolist(), "B": B.tolist()}
    else:
        raise ValueError(f"model must be 'linear' or 'quadratic', got {model!r}")
    fss = np.zeros((ny, n))
    fss[inside] = ss["concentration"].values
    ramp = np.where(times >= t0, -np.expm1(-(times - t0) / tau), 0.0)
    f = fT[None, None, :] + (fss[None] - fT[None, None, :]) * ramp[:, None, None]
    phi_tot = np.where(inside, 0.58, 0.0)
    phi_j = f * phi_tot[None, :, None]
    vxp = np.where(inside, surface_velocity * (1 - np.clip(1 - y / H, 0, None) ** 1.5), 0.0)
    vx = np.broadcast_to(vxp[None, :, None], (nt, ny, n)).copy()
    vy = np.zeros((nt, ny, n))
    ds = _base_dataset(times, window, y, names, rho, phi_j, vx, vy, theta,
                       "synthetic segregating run", {}, fractions=fT)
    gdot = shear_rate(ds, method=shear_rate_method).values  # (time, y)
    w = w_of(f)  # (time, y, species)
    v = w * gdot[:, :, None]
    if model == "quadratic":
        fda = xr.DataArray(f, dims=("time", "y", "species"), coords={"y": y})
        dfdy = gradient(fda, "y", method=gradient_method).values
        with np.errstate(invalid="ignore", divide="ignore"):
            v = v - b * gdot[:, :, None] * dfdy / f
    v = v + noise_velocity * rng.standard_normal(v.shape)
    ds["velocity_y"] = ds["velocity_y"].copy(data=np.where(phi_j > 0, v, np.nan))
    # Centre of mass = strip average of the profiles, plus the dilation rise.
    com = (phi_j * y[None, :, None]).sum(axis=1) / phi_j.sum(axis=1)
    com = com + dilation * np.minimum(times / t0, 1.0)[:, None]
    com = com + noise_com * rng.standard_normal(com.shape)
    ds["center_of_mass_y"] = (("time", "species"), com, {"units": "d"})
    lag = np.asarray(lags, float)
    D = b * gdot
    msd = 2.0 * D[:, None, :, None] * lag[None, :, None, None] * np.ones((1, 1, 1, n))
    msd = msd + noise_msd * rng.standard_normal(msd.shape)
    msd = np.where(np.isfinite(D)[:, None, :, None] & (phi_j[:, None] > 0), msd, np.nan)
    ds = ds.assign_coords(lag=("lag", lag, {"units": "sqrt(d/g)"}))
    ds["msd_y"] = (("time", "lag", "y", "species"), msd, {"units": "d^2"})
    com_ss = (fss * phi_tot[:, None] * y[:, None]).sum(axis=0) / (fss * phi_tot[:, None]).sum(axis=0)
    com_T = (phi_tot * y).sum() / phi_tot.sum()
    tr.update({"tau": tau, "t0": t0, "b": b, "height": H, "fractions": fT.tolist(),
               "densities": rho.tolist(), "y0": (com_T + dilation) * np.ones(n),
               "y_inf": com_ss + dilation, "noise_velocity": noise_velocity})
    tr = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in tr.items()}
    ds.attrs["synthetic_truth"] = json.dumps(tr)
    return ds


def rheology_run(theta, rheology=None, height=30.0, noise_stress=0.01, noise_phi=0.002,
                 n_windows=3, window=20.0, seed=0):
    r"""Steady monodisperse chute flow obeying :math:`\mu(I)`, :math:`\phi(I)`.

    :math:`P = g\cos\theta\,\phi\rho_p (H - y)`, :math:`\sigma_{xy} = -\tan\theta\,P` (compressive
    positive, as the runner's Dataset),
    :math:`\dot\gamma = I\sqrt{P/\rho_p}/d` integrated to
    :math:`v_x = \tfrac23 I\sqrt{g\cos\theta\,\phi}\,[H^{3/2} - (H-y)^{3/2}]`.
    Relative noise ``noise_stress`` on the stresses, absolute ``noise_phi`` on phi.
    """
    rng = np.random.default_rng(seed)
    rheo = default_rheology() if rheology is None else rheology
    I, phi = steady_flow_state(theta, rheo)
    th = np.radians(theta)
    H = float(height)
    ny = int(round(H)) + 3
    y = np.arange(ny) + 0.5
    inside = y < H
    rho_p = 1.0 / (np.pi / 6)
    depth = np.clip(H - y, 0, None)
    times = (np.arange(n_windows) + 0.5) * window + 1000.0
    nt = times.size
    P = np.cos(th) * phi * rho_p * depth
    vxp = (2.0 / 3.0) * I * np.sqrt(np.cos(th) * phi) * (H ** 1.5 - depth ** 1.5)
    phij = np.where(inside, phi, 0.0)[None, :, None] + np.where(
        inside, noise_phi, 0.0)[None, :, None] * rng.standard_normal((nt, ny, 1))
    vx = np.broadcast_to(vxp[None, :, None], (nt, ny, 1)).copy()
    ds = _base_dataset(times, window, y, ["grain"], [1.0], phij, vx, np.zeros_like(vx), theta,
                       "synthetic monodisperse run",
                       {k: float(rheo[k]) for k in ("mu_s", "mu_2", "I0", "phi_c", "phi_slope")})
    syy = P[None, :] * (1 + noise_stress * rng.standard_normal((nt, ny)))
    # compressive positive, as the runner writes it: sigma_xy = -tan(theta) P down +x
    sxy = -np.tan(th) * P[None, :] * (1 + noise_stress * rng.standard_normal((nt, ny)))
    for name, val in (("stress_yy", syy), ("stress_xy", sxy), ("stress_xx", syy),
                      ("stress_zz", syy), ("stress_xz", 0 * syy), ("stress_yz", 0 * syy)):
        ds[name] = (("time", "y"), np.where(inside[None, :], val, 0.0), {"units": "m g / d^2"})
    return ds


def steady_mixture_run(densities=(1.0, 3.0), fractions=(0.5, 0.5), theta=25.0, drag=2.5,
                       b=0.041, rheology=None, height=24.0, noise=0.01, n_windows=2,
                       window=20.0, names=None, seed=0):
    """Steady mixture whose concentration profile is the particle force-based prediction
    (strip centres) plus Gaussian noise of size ``noise`` on f (renormalised)."""
    rng = np.random.default_rng(seed)
    rho = np.asarray(densities, float)
    n = rho.size
    names = list(names) if names is not None else (
        ["light", "heavy"] if n == 2 else ["light", "medium", "heavy"] if n == 3
        else [f"s{i}" for i in range(n)])
    H = float(height)
    ny = int(round(H)) + 3
    y = np.arange(ny) + 0.5
    inside = y < H
    pred = continuum.particle_force_profile(rho, fractions, H, y=y[inside], theta=theta,
                                            drag=drag, b=b, rheology=rheology)
    I, phi = steady_flow_state(theta, rheology)
    times = (np.arange(n_windows) + 0.5) * window + 4000.0
    nt = times.size
    f = np.zeros((nt, ny, n))
    fi = pred["concentration"].values[None] + noise * rng.standard_normal((nt, inside.sum(), n))
    fi = np.clip(fi, 1e-6, None)
    f[:, inside] = fi / fi.sum(axis=2, keepdims=True)
    phi_j = f * np.where(inside, phi, 0.0)[None, :, None]
    vxp = np.zeros(ny)
    vxp[inside] = pred["velocity_x"].values
    vx = np.broadcast_to(vxp[None, :, None], (nt, ny, n)).copy()
    return _base_dataset(times, window, y, names, rho, phi_j, vx, np.zeros_like(vx), theta,
                         "synthetic steady mixture (particle force-based profile)",
                         {"drag": drag, "b": b, "theta": theta, "height": H,
                          "fractions": list(map(float, fractions))}, fractions=fractions)
