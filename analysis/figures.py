"""The study's figure types, drawn from Datasets with matplotlib; each returns the Figure.

Nothing here selects a backend; in scripts and tests use ``matplotlib.use("Agg")``.
"""
from __future__ import annotations

import numpy as np
import matplotlib.pyplot as plt

from .profiles import concentration, total_packing_fraction
from .timescale import center_of_mass_model

LINESTYLES = {"linear": "--", "quadratic": ":", "particle-force": "-"}


def plot_center_of_mass(com, fit=None, ax=None):
    """Centre of mass of each species vs time (symbols) with the exponential fits (lines)."""
    fig, ax = _fig_ax(ax)
    for s in com["species"].values:
        c = com.sel(species=s)
        pts = ax.plot(c["time"], c, "o", ms=3, label=str(s))[0]
        if fit is not None:
            t = np.linspace(float(fit["t0"]), float(c["time"].max()), 200)
            p = fit.sel(species=s)
            ax.plot(t, center_of_mass_model(t, float(p["y0"]), float(p["y_inf"]),
                                            float(fit["t0"]), float(p["tau"])),
                    color=pts.get_color(), label=f"fit, tau = {float(p['tau']):.0f}")
    ax.set_xlabel("t  [sqrt(d/g)]")
    ax.set_ylabel("y_com  [d]")
    ax.legend(fontsize=8)
    return fig


def plot_scaled_segregation_velocity(samples, binned=None, fit=None, ax=None, raw=True):
    """v_seg/shear_rate vs f_j: raw samples, bin means with standard errors, fitted curves.

    ``fit`` may be a linear fit (``segregation_length``) or a quadratic fit (``A``, ``B``).
    """
    fig, ax = _fig_ax(ax)
    species = list(dict.fromkeys(samples["species"].values.tolist()))
    x = np.linspace(0, 1, 101)
    for s in species:
        m = samples["species"].values == s
        color = None
        if raw:
            h = ax.plot(samples["concentration_other"].values[m],
                        samples["scaled_segregation_velocity"].values[m], ".", ms=1.5,
                        alpha=0.3)[0]
            color = h.get_color()
        if binned is not None:
            b = binned.sel(species=s)
            h = ax.errorbar(b["concentration_other_mean"], b["scaled_segregation_velocity"],
                            yerr=b["scaled_segregation_velocity_stderr"], fmt="o", ms=3,
                            color=color, label=f"{s} (binned)")
            color = h[0].get_color()
        if fit is not None and s in fit["species"].values:
            p = fit.sel(species=s)
            if "segregation_length" in fit:
                yv = float(p["segregation_length"]) * x
                lab = f"{s}: S_D = {float(p['segregation_length']):.4f}"
            else:
                yv = x * (float(p["A"]) + float(p["B"]) * x)
                lab = f"{s}: A = {float(p['A']):.3f}, B = {float(p['B']):.3f}"
            ax.plot(x, yv, "-", color=color, label=lab)
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xlabel("f_j")
    ax.set_ylabel("v_seg,i / shear_rate  [d]")
    ax.legend(fontsize=7)
    return fig


def plot_segregation_length_vs_log_density(density_ratio, segregation_length, stderr=None,
                                           cd_fit=None, ax=None, label=None, color=None,
                                           marker="s"):
    """S_D/d against the density ratio on a semi-log axis, with the C_D line (one colour per
    series, so that several series, e.g. one per composition, can share ``ax``)."""
    fig, ax = _fig_ax(ax)
    r = np.asarray(density_ratio, dtype=float)
    S = np.asarray(segregation_length, dtype=float)
    h = ax.errorbar(r, S, yerr=stderr, fmt=marker, color=color, label=label or "S_D/d")
    if cd_fit is not None:
        rr = np.geomspace(1.0, r.max() * 1.2, 50)
        c = float(cd_fit["c_d"])
        ax.plot(rr, c * np.log(rr), "-", color=h.lines[0].get_color(),
                label=f"C_D = {c:.4f} +- {float(cd_fit['c_d_stderr']):.4f}")
    ax.set_xscale("log")
    ax.set_xlabel("rho = rho_j / rho_i")
    ax.set_ylabel("S_D / d")
    ax.legend(fontsize=8)
    return fig


def dem_profile(dem):
    """The DEM's time-averaged concentration profile, blank in the dilute strips (phi <= 0.1)
    above the layer."""
    avg = dem.mean("time", keep_attrs=True) if "time" in dem.dims else dem
    f = concentration(avg)
    return f.where(total_packing_fraction(avg) > 0.1)


def plot_profiles(dem, predictions, species=None, ax=None):
    """DEM concentration profile (symbols) with model predictions (lines: dashed linear,
    dotted quadratic, solid particle force-based).  ``predictions``: {label: Dataset}."""
    fig, ax = _fig_ax(ax)
    f = dem_profile(dem) if dem is not None else None
    names = species or [str(s) for s in (f["species"].values if f is not None else
                                         next(iter(predictions.values()))["species"].values)]
    for s in names:
        color = None
        if f is not None:
            h = ax.plot(f.sel(species=s), f["y"], "o", ms=4, mfc="none", label=f"DEM {s}")[0]
            color = h.get_color()
        for label, p in predictions.items():
            ls = LINESTYLES.get(p.attrs.get("model", label), "-")
            ax.plot(p["concentration"].sel(species=s), p["y"], ls, color=color,
                    label=f"{label} {s}")
    ax.set_xlabel("f_i")
    ax.set_ylabel("y  [d]")
    ax.set_xlim(-0.02, 1.02)
    ax.legend(fontsize=7)
    return fig


def plot_rmsd_vs_composition(composition, rmsd, ax=None, xlabel="f_L^T"):
    """RMSD of each model against the DEM vs mixture composition.

    ``rmsd``: {model label: sequence of RMSD values, one per composition}.
    """
    fig, ax = _fig_ax(ax)
    x = np.asarray(composition, dtype=float)
    for label, vals in rmsd.items():
        ax.plot(x, np.asarray(vals, dtype=float), LINESTYLES.get(label, "-"), marker="o",
                label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("RMSD")
    ax.legend(fontsize=8)
    return fig


def plot_ternary_profiles(dem, predictions):
    """One panel per species of a ternary (or any N) mixture: DEM with the model predictions."""
    ref = next(iter(predictions.values())) if predictions else dem
    names = [str(s) for s in ref["species"].values]
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.6), sharey=True,
                             constrained_layout=True)
    for ax, s in zip(np.atleast_1d(axes), names):
        plot_profiles(dem, predictions, species=[s], ax=ax)
        ax.set_title(s)
    return fig


def _fig_ax(ax):
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 3.8), constrained_layout=True)
        return fig, ax
    return ax.figure, ax
