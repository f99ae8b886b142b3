"""The report's figures (drawn with analysis.figures; a failure is noted, never raised)."""
from __future__ import annotations

import os
import sys
import warnings
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import continuum
from .published import STUDY_B, _pub_sd
from .discovery import Group, _family_label, _reason, _scope, _slug
from .analyses import _family_sd
from .tables import Table
from .marks import _case_of_group


class _Figures:
    def __init__(self, out_dir: str):
        import matplotlib
        if "matplotlib.pyplot" not in sys.modules:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from .. import figures
        self.plt, self.figures = plt, figures
        self.dir = os.path.join(out_dir, "figures")
        os.makedirs(self.dir, exist_ok=True)
        self.failed: List[str] = []
        self.drawn: List[Tuple[str, List[Tuple]]] = []   # (name, the cases it shows)

    def save(self, name: str, make, groups=()) -> Optional[str]:
        """Draw with ``make()`` (returns a Figure) and save; a failure is noted, not raised.
        ``groups``: the groups the figure shows (for the report's coverage section)."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fig = make()
                path = os.path.join(self.dir, name + ".png")
                fig.savefig(path, dpi=110)
            self.plt.close(fig)
            self.drawn.append((name, [_case_of_group(g) for g in groups]))
            return os.path.join("figures", name + ".png")
        except Exception as e:  # noqa: BLE001
            self.plt.close("all")
            self.failed.append(f"{name}: {_reason(e)}")
            return None



def _fig_sd_vs_tf(plt, entry, pub):
    fig, ax = plt.subplots(figsize=(5, 3.8), constrained_layout=True)
    unit = entry["groups"]
    tf = [t for t, r in entry["by_tf"].items() if "reason" not in r]
    for s, mk in ((unit[0].light, "o"), (unit[0].heavy, "s")):
        ax.errorbar(tf, [abs(entry["by_tf"][t]["S"][s]) for t in tf],
                    yerr=[entry["by_tf"][t]["se"][s] for t in tf], fmt=mk + "-", label=f"ours {s}")
    if pub:
        ts = sorted(pub)
        ax.plot(ts, [pub[t]["light"] for t in ts], "o:", mfc="none", label="study light")
        ax.plot(ts, [pub[t]["heavy"] for t in ts], "s:", mfc="none", label="study heavy")
    ax.set_xlabel("t_f / tau")
    ax.set_ylabel("|S_D|  [d]")
    ax.set_title(_family_label(entry["family"]) + ", " + _scope(unit), fontsize=8)
    ax.legend(fontsize=7)
    return fig



def _fig_diffusivity(plt, g: Group):
    res = g.diffusion
    D, gd, m = res["D"], res["shear_rate"], res["mask"].values
    fig, ax = plt.subplots(figsize=(5, 3.8), constrained_layout=True)
    ax.plot(gd.values[m], D.values[m], "o", ms=4, label="DEM strips")
    x = np.linspace(0, np.nanmax(gd.values[m]) * 1.05, 20)
    ax.plot(x, STUDY_B * x, "--", label=f"b = {STUDY_B} (study)")
    ax.plot(x, res["b"] * x, "-", label=f"b = {res['b']:.3g} (fitted here)")
    ax.set_xlabel("shear rate  [sqrt(g/d)]")
    ax.set_ylabel("D  [d^2 sqrt(g/d)]")
    ax.set_title(g.label, fontsize=8)
    ax.legend(fontsize=7)
    return fig



def make_figures(F: _Figures, groups, sd, cd, quad, pred, tables: Dict[str, Table]) -> None:
    figs = F.figures
    for g in groups:
        if g.tau_fit is not None:
            p = F.save(f"com_{g.slug}", lambda g=g: figs.plot_center_of_mass(
                g.ds["center_of_mass_y"], g.tau_fit), groups=[g])
            if p:
                tables["timescale"].figures.append(p)
        if g.steady is not None and g.diffusion and "D" in g.diffusion:
            p = F.save(f"diffusivity_{g.slug}", lambda g=g: _fig_diffusivity(F.plt, g),
                       groups=[g])
            if p:
                tables["diffusivity"].figures.append(p)
    for key, e in _family_sd(sd).items():
        fam = e["family"]
        r = e["by_tf"].get(2.0, {})
        name = _slug(f"vseg_linear_{_family_label(fam)}")
        if "fit" in r:
            p = F.save(name, lambda r=r: figs.plot_scaled_segregation_velocity(
                r["samples"], r["binned"], r["fit"]), groups=e["groups"])
            if p:
                tables["segregation_length"].figures.append(p)
        p = F.save(_slug(f"sd_vs_tf_{_family_label(fam)}"),
                   lambda e=e, fam=fam: _fig_sd_vs_tf(F.plt, e, _pub_sd(fam)), groups=e["groups"])
        if p:
            tables["segregation_length"].figures.append(p)
    for (theta, arr), res in cd.items():
        r = res.get(2.0, {})
        if "c_d" in r:
            def mk(r=r):
                fig = figs.plot_segregation_length_vs_log_density(
                    r["rhos"], r["S"], r["se"], r["fit"], label="mean abs S_D, t_f = 2 tau")
                return fig
            shown = [g for e in _family_sd(sd).values() for g in e["groups"]
                     if e["family"][1] == theta and e["family"][2] == arr
                     and float(e["family"][0]) in r["rhos"]]
            p = F.save(_slug(f"sd_vs_rho_theta{theta:g}_{arr}"), mk, groups=shown)
            if p:
                tables["c_d"].figures.append(p)
    pooled = {}
    for key, e in quad.items():
        if e["family"] not in pooled or len(e["groups"]) > len(pooled[e["family"]]["groups"]):
            pooled[e["family"]] = e
    for fam, e in pooled.items():
        r = e.get("per-species", {})
        if "fit" in r:
            p = F.save(_slug(f"vseg_quadratic_{_family_label(fam)}"),
                       lambda r=r: figs.plot_scaled_segregation_velocity(
                           r["samples"], r["binned"], r["fit"], raw=False), groups=e["groups"])
            if p:
                tables["quadratic"].figures.append(p)
    by_family: Dict[Tuple, List] = {}
    for slug, r in pred.items():
        g = r["group"]
        if r["predictions"]:
            dem = g.steady["window"]
            if g.binary:
                fn = lambda dem=dem, r=r: figs.plot_profiles(dem, r["predictions"])
            else:
                fn = lambda dem=dem, r=r: figs.plot_ternary_profiles(dem, r["predictions"])
            p = F.save(f"profile_{g.slug}", fn, groups=[g])
            if p:
                tables["rmsd"].figures.append(p)
        if g.binary:
            by_family.setdefault(g.family, []).append(r)
    for fam, rs in by_family.items():
        rs = sorted(rs, key=lambda r: r["group"].f_light)
        models = [m for m in continuum.MODELS if any(m in r["rmsd"] for r in rs)]
        if not models:
            continue
        data = {m: [r["rmsd"].get(m, {}).get(r["group"].light, np.nan) for r in rs]
                for m in models}
        comp = [r["group"].f_light for r in rs]
        p = F.save(_slug(f"rmsd_{_family_label(fam)}"),
                   lambda comp=comp, data=data: figs.plot_rmsd_vs_composition(comp, data),
                   groups=[r["group"] for r in rs])
        if p:
            tables["rmsd"].figures.append(p)
