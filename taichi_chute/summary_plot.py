"""``summary.png``: one picture of a run, drawn from its profiles Dataset (docs/dataset.md).

Top row, the last averaging window against height y: packing fraction (all species), mixture
velocity v_x, and each species' concentration f_i = phi_i / phi. Bottom row, over every window:
each species' centre-of-mass height and the total kinetic energy. Segregation shows as the
heavy centre of mass sinking below the light one and as f_heavy rising near the base.

Reads only the Dataset (xarray, numpy, matplotlib with the Agg backend), so it works on any
``profiles.nc``: ``python -m taichi_chute.summary_plot out/default/profiles.nc``.
"""
from __future__ import annotations

import os
import sys
from typing import Optional

import numpy as np
import xarray as xr

#: strips whose total packing fraction is below this are left out of the concentration panel:
#: above the free surface a few saltating particles make f_i jump between 0 and 1
DILUTE_PACKING_FRACTION = 0.05

SUMMARY_NAME = "summary.png"


def concentration(ds: xr.Dataset) -> xr.DataArray:
    """f_i(time, y, species) = phi_i / sum_j phi_j, NaN in dilute strips."""
    phi = ds["packing_fraction"]
    total = phi.sum("species")
    return (phi / total).where(total >= DILUTE_PACKING_FRACTION)


def draw(ds: xr.Dataset, title: Optional[str] = None):
    """The summary figure of ``ds`` (a matplotlib Figure; nothing is written)."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 8.0), layout="constrained")
    gs = fig.add_gridspec(2, 6)
    ax_phi = fig.add_subplot(gs[0, 0:2])
    ax_vx = fig.add_subplot(gs[0, 2:4], sharey=ax_phi)
    ax_f = fig.add_subplot(gs[0, 4:6], sharey=ax_phi)
    ax_com = fig.add_subplot(gs[1, 0:3])
    ax_ke = fig.add_subplot(gs[1, 3:6], sharex=ax_com)
    species = [str(s) for s in ds["species"].values]
    y = ds["y"].values
    n = ds.sizes.get("time", 0)
    if n:
        t0, t1 = (float(v) for v in ds["time_bounds"].values[-1])
        when = f"last window, t = {t0:.4g} to {t1:.4g}"
    else:
        when = "no window written yet"

    def missing(ax, what):
        ax.text(0.5, 0.5, f"{what}\nnot sampled", ha="center", va="center",
                transform=ax.transAxes, color="0.4")

    last = ds.isel(time=-1) if n else None
    # profiles of the last window
    if n and "packing_fraction" in ds:
        ax_phi.plot(last["packing_fraction"].sum("species").values, y, "k-", label="all")
    else:
        missing(ax_phi, "packing_fraction")
    ax_phi.set_xlabel("packing fraction phi")
    ax_phi.set_ylabel("height y (d)")
    ax_phi.set_title(f"packing fraction ({when})", fontsize=9)
    if n and "mixture_velocity_x" in ds:
        ax_vx.plot(last["mixture_velocity_x"].values, y, "k-", label="mixture")
    else:
        missing(ax_vx, "velocity")
    ax_vx.set_xlabel("v_x (sqrt(g d))")
    ax_vx.set_title("downslope velocity", fontsize=9)
    if n and "packing_fraction" in ds:
        f = concentration(ds).isel(time=-1)
        for s in species:
            ax_f.plot(f.sel(species=s).values, y, "-", label=s)
        ax_f.set_xlim(-0.02, 1.02)
        ax_f.legend(fontsize=8)
    else:
        missing(ax_f, "packing_fraction")
    ax_f.set_xlabel("concentration f_i = phi_i / phi")
    ax_f.set_title(f"concentration (strips with phi >= {DILUTE_PACKING_FRACTION:g})",
                   fontsize=9)
    # histories
    t = ds["time"].values if n else np.zeros(0)
    if n and "center_of_mass_y" in ds:
        for s in species:
            ax_com.plot(t, ds["center_of_mass_y"].sel(species=s).values, "o-", ms=3, label=s)
        ax_com.legend(fontsize=8)
    else:
        missing(ax_com, "center_of_mass")
    ax_com.set_xlabel("time since tilting (sqrt(d/g))")
    ax_com.set_ylabel("centre of mass y (d)")
    ax_com.set_title("species centre of mass (window means)", fontsize=9)
    if n and "kinetic_energy_translational" in ds:
        ke = (ds["kinetic_energy_translational"] + ds["kinetic_energy_rotational"]).sum("species")
        ax_ke.plot(t, ke.values, "k.-")
    else:
        missing(ax_ke, "kinetic_energy")
    ax_ke.set_xlabel("time since tilting (sqrt(d/g))")
    ax_ke.set_ylabel("kinetic energy (m g d)")
    ax_ke.set_title("total kinetic energy, translational + rotational", fontsize=9)
    fig.suptitle(title or str(ds.attrs.get("title", "taichi-chute run")), fontsize=10)
    return fig


def write_summary(ds_or_path, path: str, title: Optional[str] = None) -> str:
    """Draw the summary of a Dataset (or a profiles.nc path) and write it atomically as PNG."""
    from .io import atomic_path

    if isinstance(ds_or_path, (str, os.PathLike)):
        with xr.open_dataset(ds_or_path) as ds:
            fig = draw(ds.load(), title)
    else:
        fig = draw(ds_or_path, title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (1, 2):
        print("usage: python -m taichi_chute.summary_plot PROFILES.nc [OUT.png]", file=sys.stderr)
        return 2
    src = argv[0]
    if not os.path.isfile(src):
        print(f"error: {src}: no such profiles file", file=sys.stderr)
        return 2
    out = argv[1] if len(argv) == 2 else os.path.join(os.path.dirname(src), SUMMARY_NAME)
    print(write_summary(src, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
