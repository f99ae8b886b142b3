"""The report's figures (drawn with analysis.figures; a failure is noted, never raised)."""
from __future__ import annotations

import os
import sys
import warnings
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import compare, continuum
from .. import segregation as sg
from .published import COVERAGE, QUADRATIC_WINDOW, STUDY_B, published_sd
from .discovery import Group, family_label, reason_of, scope_label, slugify
from .analyses import group_tau
from .segregation_fits import fit_linear, fit_quad, scaled_samples, tau_window, widest_per_family
from .predictions import model_inputs
from .tables import Table
from .marks import case_of_group, norm_case


class Figures:
    """The report's figures folder: each figure drawn and saved, what it shows (for the
    coverage section) and which could not be drawn."""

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
            self.drawn.append((name, [case_of_group(g) for g in groups]))
            return os.path.join("figures", name + ".png")
        except Exception as e:  # noqa: BLE001
            self.plt.close("all")
            self.failed.append(f"{name}: {reason_of(e)}")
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
    ax.set_title(family_label(entry["family"]) + ", " + scope_label(unit), fontsize=8)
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



def make_figures(F: Figures, groups, sd, cd, quad, pred, tables: Dict[str, Table]) -> None:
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
    for key, e in widest_per_family(sd).items():
        fam = e["family"]
        r = e["by_tf"].get(2.0, {})
        name = slugify(f"vseg_linear_{family_label(fam)}")
        if "fit" in r:
            p = F.save(name, lambda r=r: figs.plot_scaled_segregation_velocity(
                r["samples"], r["binned"], r["fit"]), groups=e["groups"])
            if p:
                tables["segregation_length"].figures.append(p)
        p = F.save(slugify(f"sd_vs_tf_{family_label(fam)}"),
                   lambda e=e, fam=fam: _fig_sd_vs_tf(F.plt, e, published_sd(fam)),
                   groups=e["groups"])
        if p:
            tables["segregation_length"].figures.append(p)
    for (theta, arr), res in cd.items():
        r = res.get(2.0, {})
        if "c_d" in r:
            def mk(r=r):
                fig = figs.plot_segregation_length_vs_log_density(
                    r["rhos"], r["S"], r["se"], r["fit"],
                    label="mean abs S_D, t_f = 2 tau, pooled per ratio")
                for k, (label, c) in enumerate(r.get("by_composition", {}).items()):
                    figs.plot_segregation_length_vs_log_density(
                        c["rhos"], c["S"], c["se"], c["fit"], ax=fig.axes[0],
                        label=f"{label} only", marker="ovD^<>"[k % 6])
                ax = fig.axes[0]
                top = max([float(np.max(r["S"] + r["se"]))] + [
                    float(np.max(c["S"] + c["se"])) for c in r.get("by_composition", {}).values()])
                ax.set_ylim(0.0, 1.5 * top)  # room for the legend above the points
                ax.legend(fontsize=7, loc="upper left")
                return fig
            shown = [g for e in widest_per_family(sd).values() for g in e["groups"]
                     if e["family"][1] == theta and e["family"][2] == arr
                     and float(e["family"][0]) in r["rhos"]]
            p = F.save(slugify(f"sd_vs_rho_theta{theta:g}_{arr}"), mk, groups=shown)
            if p:
                tables["c_d"].figures.append(p)
    for fam, e in widest_per_family(quad).items():
        r = e.get("per-species", {})
        if "fit" in r:
            p = F.save(slugify(f"vseg_quadratic_{family_label(fam)}"),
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
        p = F.save(slugify(f"rmsd_{family_label(fam)}"),
                   lambda comp=comp, data=data: figs.plot_rmsd_vs_composition(comp, data),
                   groups=[r["group"] for r in rs])
        if p:
            tables["rmsd"].figures.append(p)


# ---- the study's remaining figures: Figs 4, 6, 8, 13, 14, S1 and the rheology ---------------

#: Fig. 4's observation windows, in units of tau (from t0 at the earliest).
FIG4_WINDOWS = ((0.5, 1.0), (1.5, 2.0), (2.5, 3.0), (3.5, 4.0))
#: Fig. 6's two windows: t0 <= t <= 2 tau and 2 tau <= t <= 4 tau.
FIG6_WINDOWS = ((0.0, 2.0), (2.0, 4.0))


def _fig_windows(plt, figs, fits_by_window, title):
    fig, axes = plt.subplots(2, 2, figsize=(9, 7), sharex=True, sharey=True,
                             constrained_layout=True)
    for ax, ((lo, hi), r) in zip(axes.ravel(), fits_by_window):
        if r is None:
            ax.text(0.5, 0.5, "record too short", ha="center", transform=ax.transAxes)
        else:
            figs.plot_scaled_segregation_velocity(r["samples"], r["binned"], r["fit"], ax=ax,
                                                  raw=False)
        ax.set_title(f"{lo:g} tau <= t <= {hi:g} tau", fontsize=8)
    fig.suptitle(title, fontsize=9)
    return fig


def _fig_velocity_pair(plt, panels, g, width):
    """Fig. 6: corrected segregation velocity (open) and diffusional velocity (filled), both
    scaled by the shear rate, against f_j, in two windows."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True, constrained_layout=True)
    for ax, ((lo, hi), seg, diff) in zip(axes, panels):
        if seg is None:
            ax.text(0.5, 0.5, "record too short", ha="center", transform=ax.transAxes)
        else:
            for k, (s, mk) in enumerate(zip(g.species, ("o", "s", "D"))):
                color = f"C{k}"  # one colour per species: open v_seg, filled v_diff
                for smp, fill, what in ((seg, "none", "v_seg"), (diff, color, "v_diff")):
                    b = sg.bin_by_concentration(smp, width=width).sel(species=s)
                    ax.errorbar(b["concentration_other_mean"], b["scaled_segregation_velocity"],
                                yerr=b["scaled_segregation_velocity_stderr"], fmt=mk, ms=4,
                                color=color, mfc=fill, label=f"{s} {what}/shear_rate")
        ax.axhline(0, color="0.7", lw=0.5)
        lo_txt = "t0" if lo == 0 else f"{lo:g} tau"
        ax.set_title(f"{g.label}: {lo_txt} <= t <= {hi:g} tau", fontsize=8)
        ax.set_xlabel("f_j")
    axes[0].set_ylabel("velocity / shear_rate  [d]")
    axes[0].legend(fontsize=6)
    return fig


def _fig_initial(plt, figs, g, r, q, tau):
    """Fig. 8: the initial arrangement (first window's profile, for the study's snapshot), the
    scaled segregation velocity without the diffusional correction (t0 <= t <= 2 tau, linear
    fit) and with it (2 tau <= t <= 4 tau, quadratic fit ``q``)."""
    from ..profiles import concentration, total_packing_fraction
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    first = g.ds.isel(time=0)
    f = concentration(first).where(total_packing_fraction(first) > 0.1)
    for s in g.species:
        axes[0].plot(f.sel(species=s), f["y"], "o-", ms=3, label=s)
    axes[0].set_xlabel("f_i")
    axes[0].set_ylabel("y  [d]")
    axes[0].set_title(f"{g.label}: first window, t = {float(first['time']):g}", fontsize=8)
    axes[0].legend(fontsize=7)
    figs.plot_scaled_segregation_velocity(r["samples"], r["binned"], r["fit"], ax=axes[1],
                                          raw=False)
    axes[1].set_title(f"t0 <= t <= 2 tau (tau = {tau:.0f}), v_seg = v_i - v_mix", fontsize=8)
    if q is None:
        axes[2].text(0.5, 0.5, "record too short", ha="center", transform=axes[2].transAxes)
    else:
        figs.plot_scaled_segregation_velocity(q["samples"], q["binned"], q["fit"], ax=axes[2],
                                              raw=False)
    axes[2].set_title("2 tau <= t <= 4 tau, diffusional correction, quadratic fit", fontsize=8)
    return fig


def _fig_rmsd_bars(plt, rs):
    """Fig. 13: RMSD of each species and model, one panel per ternary composition."""
    fig, axes = plt.subplots(1, len(rs), figsize=(3.4 * len(rs), 3.6), sharey=True,
                             constrained_layout=True, squeeze=False)
    for ax, r in zip(axes[0], rs):
        g = r["group"]
        models = [m for m in continuum.MODELS if m in r["rmsd"]]
        x = np.arange(len(g.species))
        for k, m in enumerate(models):
            ax.bar(x + (k - (len(models) - 1) / 2) * 0.8 / max(len(models), 1),
                   [r["rmsd"][m][s] for s in g.species], 0.8 / max(len(models), 1), label=m)
        ax.set_xticks(x)
        ax.set_xticklabels(g.species)
        ax.set_title(g.comp_label, fontsize=8)
    axes[0][0].set_ylabel("RMSD")
    axes[0][0].legend(fontsize=7)
    return fig


def _fig_heavy_by_composition(plt, entries, fam):
    """Fig. 14: the heavy species' corrected, scaled segregation velocity per composition with
    each composition's own quadratic fit (the data of Table 4)."""
    fig, ax = plt.subplots(figsize=(5.5, 4), constrained_layout=True)
    x = np.linspace(0, 1, 101)
    for g, r in entries:
        b = r["binned"].sel(species=g.heavy)
        h = ax.errorbar(b["concentration_other_mean"], b["scaled_segregation_velocity"],
                        yerr=b["scaled_segregation_velocity_stderr"], fmt="s", ms=3,
                        label=f"{g.comp_label}: A_HL = {r['A_HL']:.3f}, B_HL = {r['B_HL']:.3f}")
        ax.plot(x, x * (r["A_HL"] + r["B_HL"] * x), "-", color=h[0].get_color())
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xlabel("f_L")
    ax.set_ylabel("v_seg,H / shear_rate  [d]")
    ax.set_title(family_label(fam) + ": heavy species per composition", fontsize=8)
    ax.legend(fontsize=6)
    return fig


def _fig_constant_d(plt, figs, rows, theta):
    """Fig. S1: particle force-based profiles with D = b shear_rate d^2 (solid), a constant D of
    this angle's 50/50 mixture (dashed) and of the other angle's (dotted), against the DEM."""
    fig, ax = plt.subplots(figsize=(5.5, 4.2), constrained_layout=True)
    for g, preds in rows:
        dem = figs.dem_profile(g.steady["window"])
        s = g.light
        h = ax.plot(dem.sel(species=s), dem["y"], "o", ms=4, mfc="none",
                    label=f"DEM {g.comp_label} {s}")[0]
        for label, (p, ls) in preds.items():
            ax.plot(p["concentration"].sel(species=s), p["y"], ls, color=h.get_color(),
                    label=f"{label}")
    ax.set_xlabel("f_L")
    ax.set_ylabel("y  [d]")
    ax.set_xlim(-0.02, 1.02)
    ax.set_title(f"rho = 3, theta = {theta:g}: constant D against D = b shear_rate d^2",
                 fontsize=8)
    ax.legend(fontsize=5.5)
    return fig


def _fig_rheology(plt, rheo):
    from .. import rheology as rh
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), constrained_layout=True)
    allI = np.concatenate([p["inertial_number"] for p in rheo["local"].values()])
    x = np.linspace(max(allI.min() * 0.5, 1e-4), allI.max() * 1.5, 200)
    for name, p in rheo["local"].items():
        axes[0].plot(p["inertial_number"], p["friction_coefficient"], ".", ms=4, label=name)
        axes[1].plot(p["inertial_number"], p["packing_fraction"], ".", ms=4, label=name)
    for rh_ds, ls, lab in ((rheo["rheology"], "-", "fitted here"),
                           (rh.default_rheology(), ":", "placeholder")):
        if rh_ds is None:
            continue
        axes[0].plot(x, rh.friction_coefficient(x, rh_ds), ls, color="k", label=lab)
        axes[1].plot(x, rh.packing_fraction_of_inertial_number(x, rh_ds), ls, color="k",
                     label=lab)
    axes[0].set_ylabel("mu = -sigma_xy / sigma_yy")
    axes[1].set_ylabel("phi")
    for ax in axes:
        ax.set_xlabel("I")
    axes[0].legend(fontsize=6)
    return fig


def make_study_figures(F: Figures, groups, sd, quad, pred, rheo, tables: Dict[str, Table],
                       opts) -> None:
    """The study's figures that are not one table's plot: the per-window scatter (Fig. 4), the
    diffusional velocity (Fig. 6), the initial arrangements (Fig. 8), the ternary RMSD
    (Fig. 13), the heavy species per composition (Fig. 14), constant diffusivity (Fig. S1) and
    the rheology fit."""
    figs, width = F.figures, opts.bin_width
    notes_rmsd = tables["rmsd"].notes

    # Fig. 4: S_D in four observation windows, pooled over the family's compositions.
    for key, e in widest_per_family(sd).items():
        unit, fam = e["groups"], e["family"]
        per_window = []
        for lo, hi in FIG4_WINDOWS:
            smp = []
            for g in unit:
                if group_tau(g)[0] is None:
                    continue
                try:
                    w, _ = tau_window(g, lo, hi, from_t0=True)
                    smp.append(scaled_samples(g, w, False, opts))
                except Exception:  # noqa: BLE001 - the record ends before this window
                    pass
            try:
                per_window.append(((lo, hi), fit_linear(smp, unit[0].light, unit[0].heavy,
                                                        width) if smp else None))
            except Exception:  # noqa: BLE001
                per_window.append(((lo, hi), None))
        if any(r is not None for _, r in per_window):
            p = F.save(slugify(f"vseg_windows_{family_label(fam)}"),
                       lambda pw=per_window, fam=fam, unit=unit: _fig_windows(
                           F.plt, figs, pw, family_label(fam) + ", " + scope_label(unit)),
                       groups=unit)
            if p:
                tables["segregation_length"].figures.append(p)

    # Fig. 6 and Fig. 8: single groups of the study's cases. The tagged control and the
    # heavy-/light-near-base starts count their windows in the mixed case's tau
    # (analyses.assign_reference_windows).
    fig6 = {norm_case(c) for item in COVERAGE if item["item"] == "Fig. 6" for c in item["cases"]}
    fig8 = {norm_case(c) for item in COVERAGE if item["item"] == "Fig. 8" for c in item["cases"]}
    for g in groups:
        case = case_of_group(g)
        if case in fig6 and g.steady is not None:
            tau, t0 = group_tau(g)
            if g.window_source:
                own = ("no segregation time of its own" if g.ratio_value == 1.0
                       else "the study's windows for this start")
                tables["quadratic"].notes.append(
                    f"Fig. 6, {g.label}: {own}; windows in units of the mixed case's "
                    f"tau = {tau:.0f} (t0 = {t0:.0f}) at f_L = {g.f_light:g}, "
                    f"theta = {g.theta:g}.")
            if tau is not None:
                panels = []
                for lo, hi in FIG6_WINDOWS:
                    try:
                        lo_t = max(t0, lo * tau) if lo == 0 else lo * tau
                        w = g.ds.sel(time=slice(lo_t, hi * tau))
                        if w.sizes["time"] == 0:
                            raise ValueError("no windows")
                        panels.append(((lo, hi), scaled_samples(g, w, True, opts),
                                       scaled_samples(g, w, True, opts, quantity="diffusional")))
                    except Exception:  # noqa: BLE001
                        panels.append(((lo, hi), None, None))
                if any(p[1] is not None for p in panels):
                    p = F.save(f"vdiff_{g.slug}", lambda panels=panels, g=g: _fig_velocity_pair(
                        F.plt, panels, g, width), groups=[g])
                    if p:
                        tables["quadratic"].figures.append(p)
        if case in fig8 and group_tau(g)[0] is not None:
            try:
                w, _ = tau_window(g, 0.0, 2.0, from_t0=True)
                r = fit_linear([scaled_samples(g, w, False, opts)], g.light, g.heavy, width)
            except Exception as ex:  # noqa: BLE001
                F.failed.append(f"initial_{g.slug}: {reason_of(ex)}")
                continue
            try:  # the study's Fig. 8e-f: the corrected velocity and its quadratic fit, 2..4 tau
                w, _ = tau_window(g, *QUADRATIC_WINDOW, from_t0=False)
                if w.sizes["time"] == 0:
                    raise ValueError("the record ends before 2 tau")
                q = fit_quad([scaled_samples(g, w, True, opts)], g.light, g.heavy, width,
                             "per-species")
            except Exception:  # noqa: BLE001 - the panel says the record is too short
                q = None
            p = F.save(f"initial_{g.slug}",
                       lambda g=g, r=r, q=q: _fig_initial(F.plt, figs, g, r, q, group_tau(g)[0]),
                       groups=[g])
            if p:
                tables["segregation_length"].figures.append(p)

    # Fig. 13: ternary RMSD per species and model.
    tern = [r for r in pred.values() if not r["group"].binary and r["rmsd"]]
    by_theta: Dict[Tuple, List] = {}
    for r in tern:
        by_theta.setdefault((r["group"].ratio, r["group"].theta, r["group"].arrangement),
                            []).append(r)
    for (ratio, theta, arr), rs in by_theta.items():
        rs = sorted(rs, key=lambda r: r["group"].composition, reverse=True)
        p = F.save(slugify(f"rmsd_ternary_rho{ratio}_theta{theta:g}_{arr}"),
                   lambda rs=rs: _fig_rmsd_bars(F.plt, rs), groups=[r["group"] for r in rs])
        if p:
            tables["rmsd"].figures.append(p)

    # Fig. 14: heavy species per composition, each with its own quadratic fit.
    singles: Dict[Tuple, List] = {}
    for key, e in quad.items():
        if len(e["groups"]) == 1 and "fit" in e.get("per-species", {}):
            singles.setdefault(e["family"], []).append((e["groups"][0], e["per-species"]))
    for fam, entries in singles.items():
        if len(entries) < 2:
            continue
        entries.sort(key=lambda x: x[0].f_light)
        p = F.save(slugify(f"vseg_heavy_by_composition_{family_label(fam)}"),
                   lambda entries=entries, fam=fam: _fig_heavy_by_composition(F.plt, entries,
                                                                               fam),
                   groups=[g for g, _ in entries])
        if p:
            tables["quadratic"].figures.append(p)

    # Fig. S1: constant diffusivity (this angle's 50/50 D_avg, and the other angle's).
    d_half = {g.theta: g.diffusion["D_avg"] for g in groups
              if g.binary and g.arrangement == "mixed" and g.ratio_value == 3.0
              and abs(g.f_light - 0.5) < 1e-6 and g.diffusion and "D_avg" in g.diffusion
              and np.isfinite(g.diffusion["D_avg"])}
    for theta in sorted(d_half):
        others = [t for t in d_half if t != theta]
        rows = []
        for g in groups:
            r = pred.get(g.slug)
            if not (g.binary and g.arrangement == "mixed" and g.ratio_value == 3.0
                    and g.theta == theta and r and "particle-force" in r["predictions"]):
                continue
            base = r["predictions"]["particle-force"]
            H = g.steady["height"]
            kw = dict(model_inputs(g), theta=g.theta, drag=float(base.attrs["drag"]),
                      rheology=rheo["rheology"])
            rm = lambda p: float(compare.rmsd(p, g.steady["window"], height=H)
                                 .sel(species=g.light))
            preds = {f"D = b shear_rate d^2 (RMSD {rm(base):.3f})": (base, "-")}
            for t_d, ls in [(theta, "--")] + [(t, ":") for t in others]:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        p = continuum.particle_force_profile(**kw, diffusivity=d_half[t_d])
                    preds[f"D = {d_half[t_d]:.4f} ({t_d:g} deg 50/50; RMSD {rm(p):.3f})"] = (p, ls)
                except Exception as ex:  # noqa: BLE001
                    F.failed.append(f"constant D {d_half[t_d]:.4g} for {g.label}: {reason_of(ex)}")
            notes_rmsd.append(f"Fig. S1, {g.label}: light-species RMSD of the particle "
                              "force-based model with " + "; ".join(preds) + ".")
            rows.append((g, preds))
        if rows:
            rows.sort(key=lambda x: x[0].f_light)
            p = F.save(slugify(f"constant_diffusivity_rho3_theta{theta:g}"),
                       lambda rows=rows, theta=theta: _fig_constant_d(F.plt, figs, rows, theta),
                       groups=[g for g, _ in rows])
            if p:
                tables["rmsd"].figures.append(p)

    # The rheology of the particle force-based model.
    if rheo["local"]:
        p = F.save("rheology_mu_phi_of_I", lambda: _fig_rheology(F.plt, rheo))
        if p:
            tables["rheology"].figures.append(p)
