r"""Reproduction report: the study's tables and figures regenerated from whatever runs exist.

    python -m analysis.report RESULTS_DIR --out REPORT_DIR [--bin-width 0.02] [--b measured]
        [--derivative central] [--min-particles 2] [--dilation mixture-plateau] [--in-sample]

walks RESULTS_DIR recursively for run directories (a ``profiles.nc``, normally with the runner's
``config.toml`` and ``status.json``; sweep roots add ``index.json``), groups the runs by
(density ratio, composition, inclination, initial arrangement) and writes

* ``REPORT_DIR/report.md``: a header (runs found, their fidelity settings and wall times) and
  every table, each beside the study's published values where the study has them, with links
  to the figures;
* ``REPORT_DIR/tables.json``: the same tables as data (value and standard error separately);
* ``REPORT_DIR/figures/*.png``.

Tables: segregation time scales (tau per species and mixture, t0); S_D against the observation
time t_f = tau, 1.5 tau, 2 tau, 2.5 tau; C_D; quadratic parameters (A_LH, B_LH, A_HL, B_HL);
mean diffusivity (and b); RMSD of the linear, quadratic and particle force-based predictions
against the DEM steady profile.  A table whose inputs are missing still appears, with a
"not available: reason" row; runs that did not reach steady state contribute their last windows
and are flagged.

Analysis choices (each a command-line option, each stated in the report): b in D = b shear_rate d^2
is measured on each run from its MSD by default (``--b 0.041`` for the study's value); shear rate
and df/dy are central differences at the strip centres (``--derivative forward``: the study's);
the diffusional correction leaves out strips with fewer than 2 particles of the species
(``--min-particles``); the centre-of-mass fits start when the bed's dilation is 95 % done
(``--dilation sinking-maximum``: at the maximum of the sinking species); the empirical laws
predict each composition from fits that leave that composition out (``--in-sample``: fitted on
all), and every prediction is labelled in-sample or out-of-sample.

Nothing here imports Taichi: the report needs only the Datasets (docs/dataset.md) and the
analysis package.  Replicate runs of one group (e.g. different seeds) are averaged window by
window before the analysis (an ensemble mean, which is what the study's single runs estimate).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import re
import sys
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import xarray as xr

from . import _checks, compare, continuum, fits, profiles, rheology, timescale
from . import diffusivity as diffusivity_mod
from . import segregation as sg

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

# ---------------------------------------------------------------------------------------------
# The study's published values
# ---------------------------------------------------------------------------------------------

_LN3 = math.log(3.0)

#: Everything the study prints that a table here can be compared with.  Numbers are copied from
#: the study's LaTeX source; the table each comes from is named beside it.  Only C_D is not
#: printed there (it is the slope of a figure): it is derived from Table 2 as S_D(rho=3)/ln 3.
PUBLISHED: Dict[str, Any] = {
    "source": ("S. Kumawat, V. K. Sahu & A. Tripathi, \"Comparison of empirical and particle "
               "force-based density segregation models\" (LaTeX source in "
               "shared/docs/000_83e93e87c52e812b.txt; targets collected in "
               "shared/docs/science.md section 5). Their DEM parameters may differ from ours: a "
               "sanity range, not numbers to hit."),
    "timescale": {
        "where": "Table 1 (tab:time-scale): rho = 3, theta = 25 deg, mixed start",
        "rho": 3.0, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"f_L": 0.2, "heavy": 1157.0, "light": 1237.0},
                 {"f_L": 0.5, "heavy": 799.0, "light": 916.0},
                 {"f_L": 0.8, "heavy": 478.0, "light": 599.0}],
        "mixture": "tau = (tau_H + tau_L)/2 (the study's definition)",
    },
    "segregation_length": {
        "where": ("Table 2 (tab:seg-length): |S_D| for t0 <= t <= t_f, rho = 3, theta = 25 deg, "
                  "mixed start, pooled over f_L = 0.2, 0.4, 0.5, 0.6, 0.8; mean = "
                  "(|S_D,L| + |S_D,H|)/2"),
        "rho": 3.0, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"t_f": 1.0, "heavy": 0.031, "light": 0.027, "mean": 0.029},
                 {"t_f": 1.5, "heavy": 0.027, "light": 0.025, "mean": 0.026},
                 {"t_f": 2.0, "heavy": 0.023, "light": 0.023, "mean": 0.023},
                 {"t_f": 2.5, "heavy": 0.020, "light": 0.022, "mean": 0.021}],
    },
    "c_d": {
        "where": ("derived: the study gives C_D only as the slope of its Fig. 5 (S_D/d against "
                  "ln rho, theta = 25 deg, mixed); here C_D = mean |S_D|(rho = 3)/ln 3 from "
                  "Table 2. Its text: C_D falls by about 23 % from t_f = tau to 3 tau; the "
                  "linear model uses the 2 tau value"),
        "theta": 25.0, "arrangement": "mixed",
        "rows": [{"t_f": 1.0, "c_d": round(0.029 / _LN3, 4)},
                 {"t_f": 1.5, "c_d": round(0.026 / _LN3, 4)},
                 {"t_f": 2.0, "c_d": round(0.023 / _LN3, 4)},
                 {"t_f": 2.5, "c_d": round(0.021 / _LN3, 4)}],
    },
    "quadratic": {
        "where": ("Table 3 (tab:Empriical_qua_theta_density): per-species fits of "
                  "v_seg,i/shear_rate = d f_j (A_ij + B_ij f_j), v_seg with the diffusional "
                  "correction, 2 tau <= t <= 4 tau, mixed start, pooled compositions"),
        "arrangement": "mixed",
        "rows": [{"rho": 1.5, "theta": 25.0, "A_LH": 0.022, "B_LH": -0.013, "A_HL": -0.001,
                  "B_HL": -0.026},
                 {"rho": 3.0, "theta": 25.0, "A_LH": 0.082, "B_LH": -0.054, "A_HL": -0.003,
                  "B_HL": -0.083},
                 {"rho": 3.0, "theta": 29.0, "A_LH": 0.047, "B_LH": -0.028, "A_HL": -0.004,
                  "B_HL": -0.057}],
    },
    "quadratic_heavy_by_composition": {
        "where": ("Table 4 (Table:Quad_parameters_DiffComp): heavy-species quadratic "
                  "parameters fitted per composition, rho = 1.5, theta = 25 deg"),
        "rho": 1.5, "theta": 25.0, "arrangement": "mixed",
        "rows": [{"f_L": 0.2, "A_HL": 0.013, "B_HL": -0.132},
                 {"f_L": 0.4, "A_HL": 0.040, "B_HL": -0.123},
                 {"f_L": 0.5, "A_HL": 0.037, "B_HL": -0.101},
                 {"f_L": 0.6, "A_HL": 0.032, "B_HL": -0.084},
                 {"f_L": 0.8, "A_HL": 0.037, "B_HL": -0.070}],
    },
    "mean_diffusivity": {
        "where": ("appendix Table (table:Diffusivity-value): mean diffusivity D_avg of binary "
                  "mixtures; the table does not state rho (its appendix figure is rho = 3); "
                  "the study uses b = 0.041 in D = b shear_rate d^2"),
        "rho": 3.0, "arrangement": "mixed", "b": 0.041,
        "rows": [{"theta": 25.0, "f_L": 0.2, "D_avg": 0.0121},
                 {"theta": 25.0, "f_L": 0.4, "D_avg": 0.0114},
                 {"theta": 25.0, "f_L": 0.5, "D_avg": 0.0113},
                 {"theta": 25.0, "f_L": 0.6, "D_avg": 0.0114},
                 {"theta": 25.0, "f_L": 0.8, "D_avg": 0.0127},
                 {"theta": 29.0, "f_L": 0.2, "D_avg": 0.0361},
                 {"theta": 29.0, "f_L": 0.4, "D_avg": 0.0325},
                 {"theta": 29.0, "f_L": 0.5, "D_avg": 0.0321},
                 {"theta": 29.0, "f_L": 0.6, "D_avg": 0.0322},
                 {"theta": 29.0, "f_L": 0.8, "D_avg": 0.0345}],
    },
    "rmsd": {
        "where": ("text of section 5 (the RMSD curves of Figs. 11 and 14 are not tabulated): "
                  "light-species RMSD of the quadratic model, theta = 25 deg, mixed start"),
        "theta": 25.0, "arrangement": "mixed",
        "rows": [{"model": "quadratic", "rho": 1.5, "f_L": 0.2, "rmsd": 0.06,
                  "composition_specific": 0.05},
                 {"model": "quadratic", "rho": 1.5, "f_L": 0.5, "rmsd": 0.06,
                  "composition_specific": 0.04},
                 {"model": "quadratic", "rho": 1.5, "f_L": 0.8, "rmsd": 0.10,
                  "composition_specific": 0.03},
                 {"model": "quadratic", "rho": 3.0, "f_L": 0.8, "rmsd": 0.08,
                  "composition_specific": 0.02}],
        "qualitative": ("linear-model RMSD falls with f_L, quadratic-model RMSD rises with f_L; "
                        "particle force-based RMSD is the smallest at every rho and f_L"),
    },
}

T_F = (1.0, 1.5, 2.0, 2.5)          # observation times of Table 2, in units of tau
QUADRATIC_WINDOW = (2.0, 4.0)       # the study's steady data window, units of tau
STEADY_AFTER_TAU = 3.0              # t0 + 3 tau: 95 % of the relaxation is done
CALIBRATION_CASE = ("3", 0.5, 25.0, "mixed")   # (rho, f_L, theta, arrangement) for the drag c
NA = "not available"
STUDY_B = 0.041                     # the study's b in D = b shear_rate d^2


@dataclass
class Options:
    """The analysis choices of one report (see the module docstring)."""
    bin_width: float = 0.02
    b: Any = "measured"             # "measured" or a number
    derivative: str = "central"     # "central" or "forward" (shear rate and df/dy)
    min_particles: float = sg.MIN_PARTICLES
    dilation: str = "mixture-plateau"
    out_of_sample: bool = True

    def describe(self) -> str:
        b = ("measured on each run (MSD, steady windows)" if self.b == "measured"
             else f"{float(self.b):g} for every run")
        return (f"b {b}; shear rate and df/dy by {self.derivative} differences; diffusional "
                f"correction floor {self.min_particles:g} particles of the species per strip"
                f"; t0 by {self.dilation}; empirical laws "
                + ("leave-one-composition-out where the family has other compositions"
                   if self.out_of_sample else "fitted on all compositions (in-sample)")
                + f"; f_j bins of width {self.bin_width:g}")

# ---------------------------------------------------------------------------------------------
# Runs and groups
# ---------------------------------------------------------------------------------------------


@dataclass
class Run:
    """One run directory: its Dataset and what the config and status say about it."""
    directory: str
    name: str
    ds: xr.Dataset
    config: Dict[str, Any]
    status: Optional[Dict[str, Any]]
    species: List[str]
    densities: np.ndarray
    fractions: np.ndarray
    theta: float
    arrangement: str
    notes: List[str] = field(default_factory=list)

    @property
    def steady_time(self) -> Optional[float]:
        s = (self.status or {}).get("steady_state_time")
        return None if s is None else float(s)

    @property
    def wall_time(self) -> Optional[float]:
        w = (self.status or {}).get("wall_time")
        return None if w is None else float(w)


@dataclass
class Group:
    """Runs that share (density ratio, composition, theta, arrangement)."""
    ratio: str                      # "3" (binary rho_H/rho_L) or "3:2:1"
    composition: Tuple[float, ...]  # total fractions in species order
    theta: float
    arrangement: str
    runs: List[Run]
    ds: Optional[xr.Dataset] = None
    notes: List[str] = field(default_factory=list)
    tau_fit: Optional[xr.Dataset] = None
    tau_reason: Optional[str] = None
    t0: Tuple[float, float] = (float("nan"), float("nan"))  # dilation time and its resolution
    fidelity_tag: str = ""          # set when runs of one case differ in fidelity
    steady: Optional[Dict[str, Any]] = None
    dilation: Optional[xr.Dataset] = None       # fit of the mixture centre of mass
    tau_separation: Optional[xr.Dataset] = None  # fit of y_L - y_H from the same start
    diffusion: Optional[Dict[str, Any]] = None  # D_avg and the measured b
    b_used: float = STUDY_B
    b_source: str = "study"

    @property
    def species(self) -> List[str]:
        return self.runs[0].species

    @property
    def densities(self) -> np.ndarray:
        return self.runs[0].densities

    @property
    def binary(self) -> bool:
        return len(self.species) == 2

    @property
    def light(self) -> str:
        return self.species[int(np.argmin(self.densities))]

    @property
    def heavy(self) -> str:
        return self.species[int(np.argmax(self.densities))]

    @property
    def f_light(self) -> float:
        return float(self.composition[int(np.argmin(self.densities))])

    @property
    def ratio_value(self) -> Optional[float]:
        return float(self.ratio) if self.binary else None

    @property
    def family(self) -> Tuple[str, float, str]:
        return (self.ratio, self.theta, self.arrangement)

    @property
    def comp_label(self) -> str:
        if self.binary:
            return f"f_L={self.f_light:g}"
        return "f=(" + ",".join(f"{x:.2g}" for x in self.composition) + ")"

    @property
    def label(self) -> str:
        tag = f" [{self.fidelity_tag}]" if self.fidelity_tag else ""
        return f"rho={self.ratio} {self.comp_label} theta={self.theta:g} {self.arrangement}{tag}"

    @property
    def slug(self) -> str:
        tag = f"_{self.fidelity_tag}" if self.fidelity_tag else ""
        return _slug(f"rho{self.ratio}_{self.comp_label}_theta{self.theta:g}_"
                     f"{self.arrangement}{tag}")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text.replace("f_L=", "fL").replace(":", "-")).strip("_")


def _family_label(fam: Tuple[str, float, str]) -> str:
    return f"rho={fam[0]} theta={fam[1]:g} {fam[2]}"


def _ratio_label(densities: np.ndarray) -> str:
    rel = np.sort(np.asarray(densities, float) / float(np.min(densities)))[::-1]
    if rel.size == 2:
        return f"{float(rel[0]):.4g}"
    return ":".join(f"{float(r):.4g}" for r in rel)


def find_run_dirs(root: str) -> List[str]:
    """Every directory under ``root`` (itself included) that holds a ``profiles.nc``."""
    out = []
    for d, dirs, files in os.walk(root):
        dirs.sort()
        if "profiles.nc" in files:
            out.append(d)
    return out


def _sweep_indexes(root: str) -> List[Dict[str, Any]]:
    """The sweep indexes (``index.json``) under ``root``: wall times for runs that lack a
    status.json, and the runs a sweep listed but that left no Dataset."""
    found = []
    for d, dirs, files in os.walk(root):
        dirs.sort()
        if "index.json" in files:
            try:
                with open(os.path.join(d, "index.json"), encoding="utf-8") as fh:
                    doc = json.load(fh)
                found.append({"path": d, "doc": doc})
            except (OSError, ValueError) as e:
                found.append({"path": d, "doc": {}, "error": f"{type(e).__name__}: {e}"})
    return found


def _parse_config(text: str) -> Dict[str, Any]:
    try:
        return tomllib.loads(text) if text and text.strip() else {}
    except tomllib.TOMLDecodeError:
        return {}


def load_run(directory: str, root: str, index_entries: Optional[Dict[str, Dict]] = None) -> Run:
    """Read one run directory (raises on an unreadable profiles.nc)."""
    path = os.path.join(directory, "profiles.nc")
    with xr.open_dataset(path) as src:
        ds = src.load()
    notes = []
    text = ds.attrs.get("config") or ""
    cfg = _parse_config(text)
    if not cfg and os.path.exists(os.path.join(directory, "config.toml")):
        with open(os.path.join(directory, "config.toml"), encoding="utf-8") as fh:
            cfg = _parse_config(fh.read())
        if cfg:
            notes.append("config read from config.toml (Dataset attrs lack it)")
    if not cfg:
        notes.append("no readable config: fidelity settings unknown")
    status = None
    try:
        with open(os.path.join(directory, "status.json"), encoding="utf-8") as fh:
            status = json.load(fh)
    except (OSError, ValueError):
        entry = (index_entries or {}).get(os.path.abspath(directory))
        if entry is not None:
            status = {"state": entry.get("status"), "wall_time": entry.get("wall_time"),
                      "error": entry.get("error")}
            notes.append("no status.json: state and wall time from the sweep index")
        else:
            notes.append("no status.json")
    species = [str(s) for s in ds["species"].values]
    scene = cfg.get("scene", {})
    cfg_species = scene.get("species", [])
    if "density" in ds.coords:
        dens = np.asarray(ds["density"].values, float)
    else:
        dens = np.array([float(s.get("density", 1.0)) for s in cfg_species])
    if len(cfg_species) == len(species) and all("fraction" in s for s in cfg_species):
        frac = np.array([float(s["fraction"]) for s in cfg_species])
    else:
        # Without a config the global composition is what the first window holds.
        pj = ds["packing_fraction"].isel(time=0).sum("y")
        frac = np.asarray(pj / pj.sum(), float)
        notes.append("composition measured from the first window (no config)")
    theta = ds.attrs.get("theta_deg", scene.get("theta"))
    theta = float("nan") if theta is None else float(theta)
    arrangement = str(scene.get("arrangement", ds.attrs.get("arrangement", "unknown")))
    return Run(directory=directory, name=os.path.relpath(directory, root) or ".", ds=ds,
               config=cfg, status=status, species=species, densities=dens,
               fractions=np.round(frac, 6), theta=theta, arrangement=arrangement, notes=notes)


def _fidelity(r: Run) -> Tuple:
    """What makes two runs of one physical case differ in resolution (not the seed)."""
    c = r.config
    dt = r.ds.attrs.get("dt")
    return (_get(c, "contact", "k_n"), None if dt is None else float(f"{float(dt):.4g}"),
            _get(c, "scene", "box_x", default=r.ds.attrs.get("box_x")),
            _get(c, "scene", "box_z", default=r.ds.attrs.get("box_z")),
            _get(c, "scene", "n_particles", default=r.ds.attrs.get("n_particles")),
            _get(c, "contact", "damping", default=r.ds.attrs.get("damping_convention")),
            _get(c, "contact", "gamma_n"), _get(c, "contact", "restitution"))


_FIDELITY_NAMES = ("k_n", "dt", "box_x", "box_z", "N", "damping", "gamma_n", "e")


def group_runs(runs: List[Run]) -> Tuple[List[Group], List[Run]]:
    """Group mixture runs; single-species runs (rheology calibration) are returned apart.

    Runs of one (density ratio, composition, theta, arrangement) that differ in fidelity
    (k_n, dt, box, particle number, damping) are not replicates: they become separate groups
    whose labels name the settings that differ.
    """
    groups: Dict[Tuple, Group] = {}
    mono = []
    for r in runs:
        if len(r.species) < 2:
            mono.append(r)
            continue
        comp = tuple(float(f"{x:.4g}") for x in r.fractions)
        key = (_ratio_label(r.densities), comp, round(r.theta, 3), r.arrangement,
               tuple(r.species))
        groups.setdefault(key, []).append(r)
    out = []
    for key, members in groups.items():
        sigs: Dict[Tuple, List[Run]] = {}
        for r in members:
            sigs.setdefault(_fidelity(r), []).append(r)
        differ = [k for k in range(len(_FIDELITY_NAMES))
                  if len({sig[k] for sig in sigs}) > 1]
        for sig, rs in sigs.items():
            g = Group(key[0], key[1], key[2], key[3], rs)
            if len(sigs) > 1:
                g.fidelity_tag = ",".join(f"{_FIDELITY_NAMES[k]}={sig[k]}" for k in differ)
            out.append(g)
    out.sort(key=lambda g: (g.arrangement != "mixed", g.theta, len(g.species),
                            g.ratio_value or 0, g.composition, g.fidelity_tag))
    return out, mono


def _ensemble(runs: List[Run]) -> Tuple[xr.Dataset, List[str]]:
    """Window-by-window mean of replicate runs on the longest run's time grid (a window
    averages the replicates that reach it)."""
    if len(runs) == 1:
        return runs[0].ds, []
    ref = max((r.ds for r in runs), key=lambda d: d.sizes["time"])
    t = ref["time"].values
    parts, spans = [], set()
    for r in runs:
        d = r.ds
        n = d.sizes["time"]
        spans.add(n)
        if np.allclose(d["time"].values, t[:n], atol=1e-6):
            d = d.assign_coords(time=t[:n]).reindex(time=t)
        else:
            d = d.interp(time=t)
        parts.append(d)
    cat = xr.concat(parts, dim="replicate", join="outer", coords="minimal", compat="override",
                    combine_attrs="override")
    out = cat.mean("replicate", keep_attrs=True, skipna=True)
    out.attrs = dict(ref.attrs)
    notes = [f"ensemble mean of {len(runs)} replicate runs on t = {t[0]:g}..{t[-1]:g}"]
    if len(spans) > 1:
        notes.append("replicates cover different spans: late windows average fewer runs")
    return out, notes


# ---------------------------------------------------------------------------------------------
# Per-group analysis
# ---------------------------------------------------------------------------------------------

def _reason(e: BaseException) -> str:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return f"{type(e).__name__}: {msg}"


def _tau(group: Group) -> Tuple[Optional[float], Optional[float]]:
    """(mixture tau, dilation time t0) of a group, or (None, None)."""
    if group.tau_fit is None:
        return None, None
    return float(group.tau_fit["tau_mixture"]), float(group.t0[0])


def _fit_timescale(com: xr.DataArray, max_shift: int = 4, dilation: str = "sinking-maximum",
                   fractions=None) -> Tuple[xr.Dataset, Tuple[float, float]]:
    """Centre-of-mass fit started past the dilation period (``stable_start``); returns the fit
    and the located dilation time with its resolution."""
    fit = timescale.fit_center_of_mass(com, stable_start=True, max_shift=max_shift,
                                       dilation=dilation, fractions=fractions)
    return fit, (float(fit["dilation_time"]), float(fit["dilation_time_stderr"]))


def analyse_timescale(group: Group, opts: Optional[Options] = None) -> None:
    opts = opts or Options()
    ds = group.ds
    if "center_of_mass_y" not in ds:
        group.tau_reason = "no center_of_mass_y in the Dataset (sampling.fields lacks it)"
        return
    com = ds["center_of_mass_y"]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group.dilation = timescale.fit_dilation(com, group.composition)
    except Exception as e:  # noqa: BLE001 - a diagnostic; the sinking-maximum t0 still works
        group.notes.append(f"dilation fit failed ({_reason(e)})")
    method = opts.dilation if group.dilation is not None else "sinking-maximum"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            group.tau_fit, group.t0 = _fit_timescale(com, dilation=method,
                                                     fractions=group.composition)
    except Exception as e:  # noqa: BLE001 - reported in the table
        group.tau_reason = f"centre-of-mass fit failed ({_reason(e)})"
        return
    if group.binary:
        # The separation y_L - y_H has no common-mode (bed height) part: one tau per mixture.
        sep = (com.sel(species=group.light) - com.sel(species=group.heavy)).expand_dims(
            species=["separation"])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                group.tau_separation = timescale.fit_center_of_mass(
                    sep, t0=float(group.tau_fit["t0"]))
        except Exception as e:  # noqa: BLE001
            group.notes.append(f"separation fit failed ({_reason(e)})")
    tau = float(group.tau_fit["tau_mixture"])
    t_end = float(ds["time"].max())
    if not np.isfinite(tau) or tau <= 0:
        group.tau_fit, group.tau_reason = None, f"fit gave tau = {tau}"
    elif group.t0[0] + tau > t_end:
        group.notes.append(f"tau = {tau:.0f} exceeds the record after t0 (ends at {t_end:g}): "
                           "extrapolated, poorly constrained")


def analyse_steady(group: Group) -> None:
    """Choose the steady-state windows: after the runner's steady time and after t0 + 3 tau;
    a run without steady state gives its last windows, flagged."""
    ds = group.ds
    t = ds["time"].values
    n = t.size
    # Runs whose status lacks the runner's verdict (no status.json, a sweep-index entry) leave
    # the decision to the centre-of-mass fit; an explicit null means "not reached".
    verdicts = [r.status for r in group.runs if r.status and "steady_state_time" in r.status]
    not_reached = any(v["steady_state_time"] is None for v in verdicts)
    tau, t0 = _tau(group)
    t_tau = t0 + STEADY_AFTER_TAU * tau if tau is not None else None
    starts, flags = [], []
    if verdicts and not not_reached:
        starts.append(max(float(v["steady_state_time"]) for v in verdicts))
    if t_tau is not None:
        starts.append(t_tau)
    steady = True
    if not_reached:
        steady = False
        flags.append("status.json: steady state not reached")
    unfinished = sorted({str(r.status.get("state")) for r in group.runs
                         if r.status and r.status.get("state") not in (None, "finished")})
    if unfinished:
        flags.append(f"run state {'/'.join(unfinished)}: partial record")
    if any((r.status or {}).get("flow_regime") == "accelerating" for r in group.runs):
        steady = False
        flags.append("status.json: flow ACCELERATING (no steady flow at this angle)")
    if not verdicts and t_tau is None:
        steady = False
        flags.append("no steady-state verdict (status.json) and no tau: steady state unknown")
    start = max(starts) if starts else None
    if start is not None and np.sum(t >= start) < 1:
        steady = False
        flags.append(f"record ends at t = {t[-1]:g} before the steady start t = {start:g}")
    if steady and start is not None:
        sel = t >= start
    else:
        k = min(n, max(3, n // 5))
        sel = np.zeros(n, bool)
        sel[n - k:] = True
        flags.append(f"NOT STEADY: last {k} windows used")
    window = ds.isel(time=np.flatnonzero(sel))
    avg = window.mean("time", keep_attrs=True)
    H = float(profiles.layer_height(avg.expand_dims("time")).isel(time=0))
    group.steady = {"steady": bool(steady), "start": float(t[sel][0]), "end": float(t[sel][-1]),
                    "n_windows": int(sel.sum()), "window": window, "height": H,
                    "flags": flags}


def analyse_diffusion(group: Group, opts: Optional[Options] = None) -> None:
    """D_avg and the measured b on the steady windows; choose the b the group's corrections and
    predictions use (the measured one by default, the study's when asked or when unmeasurable)."""
    opts = opts or Options()
    st = group.steady
    res: Dict[str, Any] = {}
    if "msd_y" not in group.ds:
        res["reason"] = "no msd_y in the Dataset (sampling.fields lacks 'msd')"
    else:
        try:
            w = st["window"]
            D = diffusivity_mod.diffusivity_from_msd(w).mean("time")
            gd = profiles.shear_rate(w, method=opts.derivative).mean("time")
            phi = profiles.total_packing_fraction(w).mean("time")
            mask = (phi > 0.1) & (w["y"] <= st["height"])
            Dm = D.where(mask)
            fb = diffusivity_mod.fit_diffusion_coefficient(D, gd, mask=mask)
            res = {"D": D, "shear_rate": gd, "mask": mask,
                   "D_avg": float(Dm.mean(skipna=True)), "n": int(np.isfinite(Dm).sum()),
                   "b": float(fb["b"]), "b_se": float(fb["b_stderr"])}
        except Exception as e:  # noqa: BLE001
            res = {"reason": _reason(e)}
    group.diffusion = res
    if opts.b == "measured":
        if "b" in res and np.isfinite(res["b"]) and res["b"] > 0:
            group.b_used, group.b_source = res["b"], "measured"
        else:
            group.b_used, group.b_source = STUDY_B, "study (b not measurable: " \
                + res.get("reason", "fit failed") + ")"
    else:
        group.b_used, group.b_source = float(opts.b), (
            "study" if float(opts.b) == STUDY_B else "given")


def _window(group: Group, lo_tau: float, hi_tau: float, *, from_t0: bool) -> Tuple[xr.Dataset, str]:
    """Windows ``max(t0, lo tau) .. hi tau`` with a note when the record is shorter."""
    tau, t0 = _tau(group)
    ds = group.ds
    t_end = float(ds["time"].max())
    w = sg.select_window_tau(ds, tau, start=lo_tau, end=hi_tau, t0=t0 if from_t0 else None)
    note = ""
    if hi_tau * tau > t_end + 1e-9:
        note = f"record ends at t = {t_end:g} < {hi_tau:g} tau = {hi_tau * tau:.0f}: truncated"
    return w, note


def _samples(group: Group, window: xr.Dataset, correction: bool,
             opts: Optional[Options] = None) -> xr.Dataset:
    """(f_j, v_seg,i/shear_rate) samples of one group's windows, labelled with the group, with
    the group's b.

    The library's defaults drop the dilute strips above the layer (phi < 0.1) and strips with
    shear rate below 1e-3, where the ratio is noise.
    """
    opts = opts or Options()
    return sg.scaled_segregation_samples(window, diffusion_correction=correction,
                                         b=group.b_used, run=group.slug, partner=None,
                                         shear_rate_method=opts.derivative,
                                         gradient_method=opts.derivative,
                                         min_particles=opts.min_particles)


def _fit_linear(samples: List[xr.Dataset], light: str, heavy: str,
                width: float) -> Dict[str, Any]:
    pooled = sg.pool_runs(samples)
    binned = sg.bin_by_concentration(pooled, width=width)
    fit = fits.fit_segregation_length(binned)
    S = {s: float(fit["segregation_length"].sel(species=s)) for s in (light, heavy)}
    se = {s: float(fit["segregation_length_stderr"].sel(species=s)) for s in (light, heavy)}
    mean = 0.5 * (abs(S[light]) + abs(S[heavy]))
    mean_se = 0.5 * math.hypot(se[light], se[heavy])
    return {"S": S, "se": se, "mean": mean, "mean_se": mean_se, "fit": fit, "samples": pooled,
            "binned": binned, "n_samples": int(pooled.sizes["sample"])}


def _fit_quad(samples: List[xr.Dataset], light: str, heavy: str, width: float,
              mode: str) -> Dict[str, Any]:
    pooled = sg.pool_runs(samples)
    binned = sg.bin_by_concentration(pooled, width=width)
    fit = fits.fit_quadratic(binned, mode=mode,
                             species=(light, heavy) if mode == "consistent" else None)
    get = lambda v, s: float(fit[v].sel(species=s))
    return {"A_LH": get("A", light), "B_LH": get("B", light), "A_HL": get("A", heavy),
            "B_HL": get("B", heavy), "A_LH_se": get("A_stderr", light),
            "B_LH_se": get("B_stderr", light), "A_HL_se": get("A_stderr", heavy),
            "B_HL_se": get("B_stderr", heavy), "fit": fit, "samples": pooled, "binned": binned,
            "dropped": sg.dropped_bins(binned)}


def _dropped_summary(dropped: List[Dict[str, Any]]) -> str:
    """One line naming the bins the floor of the diffusional correction emptied or thinned."""
    if not dropped:
        return ""
    n = sum(d["dropped"] for d in dropped)
    parts = [f"{d['species']} f_j {d['bin'][0]:.2f}-{d['bin'][1]:.2f}: {d['dropped']} of "
             f"{d['dropped'] + d['kept']}" + (" (emptied)" if d["kept"] == 0 else "")
             for d in dropped]
    return (f"floor dropped {n} sample(s) (fewer than min_particles of the species in the "
            f"strip): " + ", ".join(parts))


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------

@dataclass
class Table:
    key: str
    title: str
    columns: List[Tuple[str, str]]
    rows: List[Dict[str, Any]] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)
    figures: List[str] = field(default_factory=list)

    def unavailable(self, reason: str, **cells) -> None:
        """A row saying what is missing and why (the table stays in the report)."""
        row = {c: cells.get(c) for c, _ in self.columns}
        row["notes"] = f"{NA}: {reason}"
        self.rows.append(row)


def _val(v, se=None) -> Optional[Dict[str, Optional[float]]]:
    if v is None:
        return None
    return {"value": _finite(v), "stderr": _finite(se)}


def _finite(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _fmt_num(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.3e}"
    if a >= 100:
        return f"{v:.0f}"
    return f"{v:.4g}"


def _fmt(cell) -> str:
    if cell is None:
        return "n/a"
    if isinstance(cell, dict) and "value" in cell:
        v, se = cell["value"], cell.get("stderr")
        if v is None:
            return "n/a"
        if se is None or not math.isfinite(se):
            return _fmt_num(v)
        if se == 0:
            return f"{_fmt_num(v)} ± 0"
        if abs(se) < 1e-6 * max(abs(v), 1e-300):
            return f"{_fmt_num(v)} ± {se:.1e}"
        digits = max(0, 1 - int(math.floor(math.log10(abs(se)))))
        if abs(v) < 1e-3 and abs(se) < 1e-3:
            return f"{v:.2e} ± {se:.1e}"
        return f"{v:.{digits}f} ± {se:.{digits}f}"
    if isinstance(cell, float):
        return _fmt_num(cell) if math.isfinite(cell) else "n/a"
    if isinstance(cell, (list, tuple)):
        return ", ".join(_fmt(c) for c in cell)
    return str(cell).replace("|", "\\|").replace("\n", " ")


def _pub_timescale(group: Group) -> Dict[str, Optional[float]]:
    P = PUBLISHED["timescale"]
    if not (group.binary and group.ratio_value == P["rho"] and group.theta == P["theta"]
            and group.arrangement == P["arrangement"]):
        return {}
    for row in P["rows"]:
        if abs(row["f_L"] - group.f_light) < 1e-6:
            return {group.light: row["light"], group.heavy: row["heavy"],
                    "mixture": 0.5 * (row["light"] + row["heavy"])}
    return {}


def table_timescale(groups: List[Group], opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("timescale", "Segregation time scales (centre-of-mass fits)",
              [("group", "group"), ("species", "species"), ("tau", "tau [sqrt(d/g)]"),
               ("tau_published", "tau, study"), ("t0", "t0 (dilation)"),
               ("y0", "y at fit start [d]"),
               ("y_inf", "y_inf [d]"), ("tau_separation", "tau of y_L - y_H"),
               ("dilation", "bed rise [d], tau_dil"), ("fit_range", "fit range"),
               ("notes", "notes")])
    how = ("the first window after 3 dilation time scales of the mixture centre of mass "
           "y_mix = sum_i f_i y_i (95 % of the bed's dilation done; ± from half a window and "
           "tau_dil)" if opts.dilation == "mixture-plateau" else
           "the maximum of the sinking species' centre of mass (± half a window)")
    T.notes.append("Fit y(t) = y0 + (y_inf - y0)(1 - exp(-(t - t_s)/tau)) for t >= t_s; t0 is "
                   + how + ", and the fit start t_s steps from t0 by one window until tau is "
                   "stable (the exponential is memoryless). Mixture tau = mean of the species "
                   "(the study's definition). ± is the least-squares standard error.")
    T.notes.append("Why tau_L and tau_H can differ: for equal sizes sum_i f_i y_i = y_mix, so "
                   "with a bed of constant height both species relax with the one tau of the "
                   "separation y_L - y_H; they differ only through the motion of y_mix during "
                   "the fit. A bed still dilating after the tilt (rise and tau_dil in the "
                   "table) adds a fast rise to both species: the light one looks faster, the "
                   "heavy one slower (tau_L < tau_H when the fit starts before the dilation is "
                   "done). The study's tau_L > tau_H needs a bed that sinks during its fit.")
    T.notes.append("Study: " + PUBLISHED["timescale"]["where"] + ".")
    covered = set()
    for g in groups:
        pub = _pub_timescale(g)
        if pub:
            covered.add(round(g.f_light, 6))
        if g.tau_fit is None:
            T.unavailable(g.tau_reason or "no fit", group=g.label, species="mixture",
                          tau_published=pub.get("mixture"))
            continue
        fit = g.tau_fit
        t0 = _val(*g.t0)
        note = "; ".join(g.notes + g.steady["flags"]) if g.steady else "; ".join(g.notes)
        fr = fit.attrs.get("fit_range", "")
        try:
            lo, hi = (float(x) for x in str(fr).split(".."))
            fr = f"{lo:.4g}..{hi:.4g}"
        except ValueError:
            pass
        for s in g.species:
            p = fit.sel(species=s)
            T.rows.append({"group": g.label, "species": s, "tau": _val(p["tau"], p["tau_stderr"]),
                           "tau_published": pub.get(s), "t0": t0,
                           "y0": _val(p["y0"], p["y0_stderr"]),
                           "y_inf": _val(p["y_inf"], p["y_inf_stderr"]),
                           "fit_range": fr, "notes": note})
        sep = g.tau_separation
        dil = g.dilation
        T.rows.append({"group": g.label, "species": "mixture",
                       "tau": _val(fit["tau_mixture"], fit["tau_mixture_stderr"]),
                       "tau_published": pub.get("mixture"), "t0": t0, "y0": None,
                       "y_inf": None,
                       "tau_separation": None if sep is None else _val(
                           sep["tau"].values[0], sep["tau_stderr"].values[0]),
                       "dilation": None if dil is None else [
                           _val(dil["dilation_rise"], dil["dilation_rise_stderr"]),
                           _val(dil["dilation_timescale"], dil["dilation_timescale_stderr"])],
                       "fit_range": fr, "notes": note})
    P = PUBLISHED["timescale"]
    for row in P["rows"]:
        if round(row["f_L"], 6) not in covered:
            T.unavailable(f"no run at rho = {P['rho']:g}, f_L = {row['f_L']:g}, "
                          f"theta = {P['theta']:g}, {P['arrangement']}",
                          group=f"rho=3 f_L={row['f_L']:g} theta=25 mixed", species="mixture",
                          tau_published=0.5 * (row["light"] + row["heavy"]))
    if not T.rows:
        T.unavailable("no mixture runs")
    return T


def _families(groups: List[Group]) -> Dict[Tuple[str, float, str], List[Group]]:
    fam: Dict[Tuple[str, float, str], List[Group]] = {}
    for g in groups:
        if g.binary:
            fam.setdefault(g.family, []).append(g)
    return fam


def _scope(groups: List[Group]) -> str:
    return "pooled " + ",".join(f"{g.f_light:g}" for g in groups) if len(groups) > 1 else \
        groups[0].comp_label


def analyse_segregation_length(groups: List[Group], width: float,
                               opts: Optional[Options] = None) -> Dict:
    """S_D per family (pooled over compositions) and per group, for every t_f."""
    opts = opts or Options()
    out: Dict[Tuple, Dict[float, Dict[str, Any]]] = {}
    for fam, members in _families(groups).items():
        if float(fam[0]) == 1.0:
            continue  # equal densities (tagged control): no density segregation to measure
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            key = (fam, tuple(g.slug for g in unit))
            res: Dict[float, Dict[str, Any]] = {}
            for tf in T_F:
                samples, notes, why = [], [], None
                for g in unit:
                    if g.tau_fit is None:
                        why = f"{g.label}: no tau ({g.tau_reason})"
                        break
                    try:
                        w, note = _window(g, 0.0, tf, from_t0=True)
                        samples.append(_samples(g, w, False, opts))
                        if note:
                            notes.append(f"{g.comp_label}: {note}")
                    except Exception as e:  # noqa: BLE001
                        why = f"{g.label}: {_reason(e)}"
                        break
                if why is None:
                    try:
                        r = _fit_linear(samples, unit[0].light, unit[0].heavy, width)
                        r["notes"] = notes
                        r["per_group"] = {g.slug: smp for g, smp in zip(unit, samples)}
                        res[tf] = r
                        continue
                    except Exception as e:  # noqa: BLE001
                        why = f"fit failed ({_reason(e)})"
                res[tf] = {"reason": why}
            out[key] = {"family": fam, "groups": unit, "by_tf": res}
    return out


def _pub_sd(fam) -> Dict[float, Dict[str, float]]:
    P = PUBLISHED["segregation_length"]
    if float(fam[0]) == P["rho"] and fam[1] == P["theta"] and fam[2] == P["arrangement"]:
        return {r["t_f"]: r for r in P["rows"]}
    return {}


def table_segregation_length(sd: Dict, groups: List[Group],
                             opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("segregation_length", "Segregation length scale S_D against the observation time "
              "t0 <= t <= t_f (linear model, no diffusional correction)",
              [("family", "rho, theta, start"), ("scope", "compositions"), ("t_f", "t_f [tau]"),
               ("S_D_light", "S_D,L [d]"), ("S_D_heavy", "S_D,H [d]"),
               ("S_D_mean", "mean abs S_D [d]"), ("pub_light", "study abs S_D,L"),
               ("pub_heavy", "study abs S_D,H"), ("pub_mean", "study mean"),
               ("n_samples", "samples"), ("notes", "notes")])
    T.notes.append("v_seg,i = v_i - v_mix scaled by the local shear rate, pooled over the "
                   "listed compositions, averaged in bins of f_j of width 0.02 and fitted by a "
                   "line through the origin (per species); tau and t0 of each composition from "
                   "its own centre-of-mass fit. ± is the HC1 standard error of the slope. "
                   f"Shear rate by {opts.derivative} differences"
                   + (" (at the strip centres, where v_seg is)." if opts.derivative == "central"
                      else " (the study's: they belong half a strip above v_seg)."))
    T.notes.append("Study: " + PUBLISHED["segregation_length"]["where"] + ".")
    have_pub = False
    best = _family_sd(sd)
    for key, entry in sd.items():
        fam, unit = entry["family"], entry["groups"]
        # The study's Table 2 pools compositions: compare only the widest pooling.
        pub = _pub_sd(fam) if best.get(fam) is entry else {}
        have_pub |= bool(pub)
        for tf, r in entry["by_tf"].items():
            p = pub.get(tf, {})
            base = {"family": _family_label(fam), "scope": _scope(unit), "t_f": tf,
                    "pub_light": p.get("light"), "pub_heavy": p.get("heavy"),
                    "pub_mean": p.get("mean")}
            if "reason" in r:
                T.unavailable(r["reason"], **base)
                continue
            L, Hh = unit[0].light, unit[0].heavy
            T.rows.append({**base, "S_D_light": _val(r["S"][L], r["se"][L]),
                           "S_D_heavy": _val(r["S"][Hh], r["se"][Hh]),
                           "S_D_mean": _val(r["mean"], r["mean_se"]),
                           "n_samples": r["n_samples"], "notes": "; ".join(r["notes"])})
    if not have_pub:
        P = PUBLISHED["segregation_length"]
        for row in P["rows"]:
            T.unavailable("no binary runs at rho = 3, theta = 25, mixed",
                          family="rho=3 theta=25 mixed", scope="pooled 0.2,0.4,0.5,0.6,0.8",
                          t_f=row["t_f"], pub_light=row["light"], pub_heavy=row["heavy"],
                          pub_mean=row["mean"])
    if not any(g.binary for g in groups):
        T.notes.append("No binary runs: S_D is defined here for binary mixtures only.")
    return T


def _family_sd(sd: Dict) -> Dict[Tuple, Dict[float, Dict[str, Any]]]:
    """The widest pooling available per family (all its compositions)."""
    best: Dict[Tuple, Dict] = {}
    for key, entry in sd.items():
        fam = entry["family"]
        if fam not in best or len(entry["groups"]) > len(best[fam]["groups"]):
            best[fam] = entry
    return best


def analyse_cd(sd: Dict) -> Dict[Tuple[float, str], Dict[float, Dict[str, Any]]]:
    best = _family_sd(sd)
    series: Dict[Tuple[float, str], List] = {}
    for fam, entry in best.items():
        series.setdefault((fam[1], fam[2]), []).append((float(fam[0]), entry))
    out = {}
    for (theta, arr), items in series.items():
        items.sort(key=lambda x: x[0])
        res = {}
        for tf in T_F:
            pts = [(rho, e["by_tf"][tf]) for rho, e in items if "reason" not in e["by_tf"][tf]]
            rhos = [p[0] for p in pts]
            if len(pts) < 2:
                res[tf] = {"reason": f"C_D needs S_D at >= 2 density ratios, have "
                                     f"{len(pts)} ({', '.join(f'{r:g}' for r in rhos) or 'none'})",
                           "rhos": rhos, "points": pts}
                continue
            S = np.array([p[1]["mean"] for p in pts])
            se = np.array([p[1]["mean_se"] for p in pts])
            try:
                fit = fits.fit_cd(S, np.log(rhos))
                res[tf] = {"c_d": float(fit["c_d"]), "c_d_se": float(fit["c_d_stderr"]),
                           "rhos": rhos, "S": S, "se": se, "fit": fit}
            except Exception as e:  # noqa: BLE001
                res[tf] = {"reason": f"fit failed ({_reason(e)})", "rhos": rhos, "points": pts}
        out[(theta, arr)] = res
    return out


def table_cd(cd: Dict) -> Table:
    T = Table("c_d", "C_D in S_D(i,j)/d = C_D ln(rho_j/rho_i), across density ratios",
              [("theta", "theta"), ("arrangement", "start"), ("t_f", "t_f [tau]"),
               ("c_d", "C_D"), ("c_d_published", "study C_D (derived)"),
               ("density_ratios", "rho used"), ("notes", "notes")])
    T.notes.append("Least squares through the origin of the mean abs S_D of each density ratio "
                   "(each pooled over its compositions) against ln rho; ± from the residual "
                   "scatter (n - 1 degrees of freedom).")
    T.notes.append("Study: " + PUBLISHED["c_d"]["where"] + ".")
    pubrows = {r["t_f"]: r["c_d"] for r in PUBLISHED["c_d"]["rows"]}
    seen25 = False
    for (theta, arr), res in cd.items():
        is_pub = theta == PUBLISHED["c_d"]["theta"] and arr == PUBLISHED["c_d"]["arrangement"]
        seen25 |= is_pub
        for tf, r in res.items():
            base = {"theta": theta, "arrangement": arr, "t_f": tf,
                    "c_d_published": pubrows.get(tf) if is_pub else None,
                    "density_ratios": ", ".join(f"{x:g}" for x in r["rhos"]) or None}
            if "reason" in r:
                T.unavailable(r["reason"], **base)
            else:
                T.rows.append({**base, "c_d": _val(r["c_d"], r["c_d_se"]), "notes": ""})
    if not seen25:
        for tf, c in pubrows.items():
            T.unavailable("no binary runs at theta = 25, mixed", theta=25.0,
                          arrangement="mixed", t_f=tf, c_d_published=c)
    return T


def analyse_quadratic(groups: List[Group], width: float, opts: Optional[Options] = None) -> Dict:
    opts = opts or Options()
    out = {}
    for fam, members in _families(groups).items():
        if float(fam[0]) == 1.0:
            continue
        units = [[g] for g in members] + ([members] if len(members) > 1 else [])
        for unit in units:
            samples, notes, why = [], [], None
            notes_by: Dict[str, List[str]] = {}
            for g in unit:
                if g.tau_fit is None:
                    why = f"{g.label}: no tau ({g.tau_reason})"
                    break
                try:
                    tau, _ = _tau(g)
                    t_end = float(g.ds["time"].max())
                    if QUADRATIC_WINDOW[0] * tau < t_end:
                        w, note = _window(g, *QUADRATIC_WINDOW, from_t0=False)
                    else:
                        w = g.steady["window"]
                        note = (f"record ends before 2 tau = {2 * tau:.0f}: last windows "
                                f"t = {g.steady['start']:g}..{g.steady['end']:g} used")
                    if not g.steady["steady"]:
                        note = "; ".join(x for x in (note, "NOT STEADY") if x)
                    samples.append(_samples(g, w, True, opts))
                    if note:
                        notes.append(f"{g.comp_label}: {note}")
                        notes_by[g.slug] = [f"{g.comp_label}: {note}"]
                except Exception as e:  # noqa: BLE001
                    why = f"{g.label}: {_reason(e)}"
                    break
            entry = {"family": fam, "groups": unit, "notes": notes, "notes_by": notes_by,
                     "per_group": ({g.slug: smp for g, smp in zip(unit, samples)}
                                   if why is None else {}),
                     "b": {g.comp_label: (g.b_used, g.b_source) for g in unit}}
            for mode in ("per-species", "consistent"):
                if why is not None:
                    entry[mode] = {"reason": why}
                    continue
                try:
                    entry[mode] = _fit_quad(samples, unit[0].light, unit[0].heavy, width, mode)
                except Exception as e:  # noqa: BLE001
                    entry[mode] = {"reason": f"fit failed ({_reason(e)})"}
            out[(fam, tuple(g.slug for g in unit))] = entry
    return out


def _pub_quad(fam, unit) -> Dict[str, float]:
    if fam[2] != PUBLISHED["quadratic"]["arrangement"]:
        return {}
    if len(unit) == 1:
        P = PUBLISHED["quadratic_heavy_by_composition"]
        if float(fam[0]) == P["rho"] and fam[1] == P["theta"]:
            for r in P["rows"]:
                if abs(r["f_L"] - unit[0].f_light) < 1e-6:
                    return {"A_HL": r["A_HL"], "B_HL": r["B_HL"], "where": "Table 4"}
        return {}
    for r in PUBLISHED["quadratic"]["rows"]:
        if float(fam[0]) == r["rho"] and fam[1] == r["theta"]:
            return {**r, "where": "Table 3"}
    return {}


def table_quadratic(quad: Dict) -> Table:
    cols = [("family", "rho, theta, start"), ("scope", "compositions"), ("mode", "fit")]
    for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
        cols.append((k, k))
    for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
        cols.append((f"pub_{k}", f"study {k}"))
    cols += [("b", "b used"), ("dropped", "bins thinned by the floor"), ("notes", "notes")]
    T = Table("quadratic", "Quadratic model parameters, v_seg,i/shear_rate = d f_j (A_ij + "
              "B_ij f_j), steady data 2 tau <= t <= 4 tau", cols)
    T.notes.append("v_seg,i = v_i - v_mix + (D/f_i) df_i/dy with D = b shear_rate d^2 (b of "
                   "each composition in the 'b used' column), bins of f_j of width 0.02. "
                   "per-species: each species' own fit (the study's way); consistent: one pair "
                   "with A_HL = -(A_LH + B_LH), B_HL = B_LH (zero net volume flux). ± is the "
                   "HC1 standard error.")
    T.notes.append("Floor of the diffusional correction: strips holding fewer than "
                   "min_particles particles of species i (window mean of particle_count) are "
                   "left out, since 1/f_i there is set by single particles (Poisson error "
                   "~1/sqrt(N_i)); the 'bins thinned' column lists, per species and f_j bin, "
                   "how many samples the floor removed out of how many.")
    T.notes.append("Study: " + PUBLISHED["quadratic"]["where"] + "; per-composition heavy "
                   "species: " + PUBLISHED["quadratic_heavy_by_composition"]["where"] + ".")
    covered = set()
    for key, e in quad.items():
        fam, unit = e["family"], e["groups"]
        pub = _pub_quad(fam, unit)
        if pub and len(unit) > 1:
            covered.add((float(fam[0]), fam[1]))
        for mode in ("per-species", "consistent"):
            r = e[mode]
            base = {"family": _family_label(fam), "scope": _scope(unit), "mode": mode}
            if mode == "per-species":
                base.update({f"pub_{k}": pub.get(k) for k in ("A_LH", "B_LH", "A_HL", "B_HL")})
            if "reason" in r:
                T.unavailable(r["reason"], **base)
                continue
            row = dict(base)
            for k in ("A_LH", "B_LH", "A_HL", "B_HL"):
                row[k] = _val(r[k], r[f"{k}_se"])
            row["b"] = ", ".join(f"{c}: {bv:.3g} ({src.split(' (')[0]})"
                                 for c, (bv, src) in e["b"].items())
            row["dropped"] = _dropped_summary(r["dropped"]) or "none"
            row["notes"] = "; ".join(e["notes"] + ([f"study: {pub['where']}"] if pub and
                                                    mode == "per-species" else []))
            T.rows.append(row)
    for r in PUBLISHED["quadratic"]["rows"]:
        if (r["rho"], r["theta"]) not in covered:
            T.unavailable(f"no pooled binary runs at rho = {r['rho']:g}, theta = "
                          f"{r['theta']:g}, mixed", family=f"rho={r['rho']:g} "
                          f"theta={r['theta']:g} mixed", scope="pooled", mode="per-species",
                          **{f"pub_{k}": r[k] for k in ("A_LH", "B_LH", "A_HL", "B_HL")})
    return T


def table_diffusivity(groups: List[Group], opts: Optional[Options] = None) -> Table:
    opts = opts or Options()
    T = Table("diffusivity", "Mean diffusivity D_avg (steady state) and b in D = b shear_rate d^2",
              [("group", "group"), ("D_avg", "D_avg [d^2 sqrt(g/d)]"),
               ("D_published", "study D_avg"), ("b", "b"), ("b_published", "study b"),
               ("b_used", "b used"), ("window", "windows t"), ("n_strips", "strips"),
               ("notes", "notes")])
    T.notes.append("D(y) = <dy^2>/(2 dt) fitted through the origin over the MSD lags "
                   "(analysis.diffusivity), species-averaged weighted by particle count, "
                   "time-averaged over the steady windows; D_avg = its mean over the strips of "
                   f"the flowing layer (phi > 0.1, y <= H). b: least squares of D against "
                   f"shear_rate d^2 over those strips (shear rate by {opts.derivative} "
                   "differences).")
    T.notes.append("Study: " + PUBLISHED["mean_diffusivity"]["where"] + ".")
    T.notes.append("'b used' is the b of the diffusional correction and of the continuum "
                   "predictions of that run: " + ("the run's own measured b" if opts.b ==
                                                  "measured" else f"b = {float(opts.b):g}") + ".")
    P = PUBLISHED["mean_diffusivity"]
    pubmap = {(r["theta"], r["f_L"]): r["D_avg"] for r in P["rows"]}
    covered = set()
    for g in groups:
        pubD = None
        if g.binary and g.ratio_value == P["rho"] and g.arrangement == P["arrangement"]:
            pubD = pubmap.get((g.theta, round(g.f_light, 6)))
            if pubD is not None:
                covered.add((g.theta, round(g.f_light, 6)))
        st = g.steady
        base = {"group": g.label, "D_published": pubD, "b_published": P["b"],
                "b_used": f"{g.b_used:.4g} ({g.b_source})",
                "window": f"{st['start']:g}..{st['end']:g}"}
        res = g.diffusion or {"reason": "not analysed"}
        if "reason" in res:
            T.unavailable(res["reason"], **base)
            continue
        T.rows.append({**base, "D_avg": _val(res["D_avg"]), "b": _val(res["b"], res["b_se"]),
                       "n_strips": res["n"], "notes": "; ".join(st["flags"])})
    for (theta, fL), v in pubmap.items():
        if (theta, fL) not in covered:
            T.unavailable(f"no run at rho = 3, f_L = {fL:g}, theta = {theta:g}, mixed",
                          group=f"rho=3 f_L={fL:g} theta={theta:g} mixed", D_published=v,
                          b_published=P["b"])
    return T


def _dem_fractions(window: xr.Dataset, H: float) -> np.ndarray:
    # The mass constraint (1/H) int f dy = f^T is imposed with the DEM's own depth average, so
    # that a composition offset (particles above H) does not enter the RMSD.
    avg = window.mean("time", keep_attrs=True)
    f = profiles.concentration(avg)
    phi = profiles.total_packing_fraction(avg)
    ok = ((phi > 0.1) & (avg["y"] <= H)).values
    fd = f.transpose("y", "species").values[ok]
    m = np.nanmean(fd, axis=0)
    m = np.clip(m, 1e-6, None)
    return m / m.sum()


def _linear_parameter(g: Group, cd: Dict, sd: Dict, opts: Options):
    """Linear-model parameter for group g, its source, and whether g's data were in the fit.

    Out of sample: C_D through the origin of the mean abs S_D (t_f = 2 tau) of every density
    ratio, g's family pooled over its other compositions only (one ratio left: C_D = S_D/ln rho).
    """
    best = _family_sd(sd)
    if not opts.out_of_sample:
        c = cd.get((g.theta, g.arrangement), {}).get(2.0, {})
        if "c_d" in c:
            return {"c_d": c["c_d"]}, f"C_D = {c['c_d']:.4g} (ours, 2 tau, all compositions)", \
                "in-sample"
        fam_sd = best.get(g.family, {}).get("by_tf", {}).get(2.0, {})
        if "mean" in fam_sd:
            S = fam_sd["mean"] * (1 if g.densities[1] > g.densities[0] else -1)
            return ({"segregation_length": np.array([[0.0, S], [-S, 0.0]])},
                    f"S_D = {fam_sd['mean']:.4g} (ours, this rho, 2 tau)", "in-sample")
        return None, None, None
    pts, used = [], []
    for fam, e in best.items():
        if fam[1] != g.theta or fam[2] != g.arrangement or float(fam[0]) == 1.0:
            continue
        r = e["by_tf"].get(2.0, {})
        if "per_group" not in r:
            continue
        if fam == g.family:
            others = [smp for slug, smp in r["per_group"].items() if slug != g.slug]
            if not others:
                continue
            try:
                rr = _fit_linear(others, g.light, g.heavy, opts.bin_width)
            except Exception:  # noqa: BLE001 - this ratio just drops out
                continue
            comps = [x.comp_label for x in e["groups"] if x.slug != g.slug]
            pts.append((float(fam[0]), rr["mean"]))
            used.append(f"rho={fam[0]} ({', '.join(comps)})")
        else:
            pts.append((float(fam[0]), r["mean"]))
            used.append(f"rho={fam[0]}")
    if not pts:
        return None, None, None
    rhos = np.array([p[0] for p in pts])
    S = np.array([p[1] for p in pts])
    c = float(fits.fit_cd(S, np.log(rhos))["c_d"]) if len(pts) >= 2 else \
        float(S[0] / np.log(rhos[0]))
    return {"c_d": c}, f"C_D = {c:.4g} from {'; '.join(used)}", "out-of-sample"


def _quadratic_parameter(g: Group, quad: Dict, opts: Options):
    """Quadratic coefficients for g (species order), source and sample label: left out of the
    fit when its family has other compositions, else the family's own fit, labelled in-sample."""
    pooled = None
    for e in quad.values():
        if e["family"] == g.family and (pooled is None or len(e["groups"]) > len(pooled["groups"])):
            pooled = e
    if pooled is None:
        return None, None, None, "no quadratic fit for this rho/theta"
    others = [smp for slug, smp in pooled["per_group"].items() if slug != g.slug]
    if opts.out_of_sample and others:
        try:
            q = _fit_quad(others, g.light, g.heavy, opts.bin_width, "per-species")
        except Exception as e:  # noqa: BLE001
            return None, None, None, f"leave-one-out fit failed ({_reason(e)})"
        comps = [x.comp_label for x in pooled["groups"] if x.slug != g.slug]
        label, src = "out-of-sample", "A, B (ours, per-species, " + ", ".join(comps) + ")"
    else:
        q = pooled.get("per-species", {})
        if "A_LH" not in q:
            return None, None, None, q.get("reason", "no steady data")
        label = "in-sample" if g.slug in pooled["per_group"] else "out-of-sample"
        src = "A, B (ours, per-species, " + _scope(pooled["groups"]) + ")"
    coef_by = {g.light: (q["A_LH"], q["B_LH"]), g.heavy: (q["A_HL"], q["B_HL"])}
    return [v for s in g.species for v in coef_by[s]], src, label, None


def analyse_predictions(groups: List[Group], cd: Dict, sd: Dict, quad: Dict, mono: List[Run],
                        opts: Options, notes: List[str]) -> Dict[str, Dict[str, Any]]:
    """Steady profiles of the three models for every group, and their RMSD against the DEM.

    Each prediction uses the group's own b (the measured one by default) and is labelled
    in-sample (the group's data entered the fit of its parameters) or out-of-sample."""
    # Rheology for the particle force-based model: our own monodisperse runs if any.
    rheo, rheo_note = None, "default mu(I), phi(I) (analysis.rheology.DEFAULT_RHEOLOGY)"
    angles = sorted({round(r.theta, 3) for r in mono if np.isfinite(r.theta)})
    if len(angles) >= 3:
        try:
            rheo = rheology.fit_rheology([r.ds for r in mono])
            rheo_note = (f"mu(I), phi(I) fitted to {len(mono)} monodisperse run(s) at theta = "
                         + ", ".join(f"{a:g}" for a in angles))
        except Exception as e:  # noqa: BLE001
            rheo_note += f"; fit to the monodisperse runs failed ({_reason(e)})"
    elif mono:
        # Each angle gives one (I, mu) point in a steady chute: three parameters need three.
        rheo_note += (f"; {len(mono)} monodisperse run(s) at {len(angles)} angle(s) are too few "
                      "to fit mu(I) (needs >= 3 angles)")
    notes.append(f"Particle force-based model: {rheo_note}.")
    # Drag coefficient: fitted on one binary case, used to predict the others (science.md).
    steady_binary = [g for g in groups if g.binary and g.steady is not None
                     and float(g.ratio) > 1.0]
    ref = None
    for g in steady_binary:
        if (g.ratio, round(g.f_light, 6), g.theta, g.arrangement) == CALIBRATION_CASE:
            ref = g
    if ref is None:
        cands = [g for g in steady_binary if g.steady["steady"]] or steady_binary
        ref = cands[0] if cands else None
    drag, drag_note = 2.5, "c = 2.5 (default; no binary run to calibrate on)"
    if ref is not None:
        try:
            w = ref.steady["window"]
            cal = rheology.calibrate_drag(w, theta=ref.theta, b=ref.b_used, rheology=rheo,
                                          height=ref.steady["height"])
            drag = float(cal["drag"])
            drag_note = (f"c = {drag:.3g} ± {float(cal['drag_stderr']):.2g} fitted on "
                         f"{ref.label}" + ("" if ref.steady["steady"] else " (NOT STEADY)"))
        except Exception as e:  # noqa: BLE001
            drag_note = f"c = 2.5 (default; calibration on {ref.label} failed: {_reason(e)})"
    notes.append(f"Particle force-based drag: {drag_note}; the other groups are predictions.")
    out = {}
    for g in groups:
        st = g.steady
        res: Dict[str, Any] = {"group": g, "predictions": {}, "rmsd": {}, "source": {},
                               "reason": {}, "sample": {}}
        out[g.slug] = res
        H = st["height"]
        if not np.isfinite(H) or H <= 1:
            for m in continuum.MODELS:
                res["reason"][m] = f"no flowing layer in the steady windows (H = {H})"
            continue
        fT = _dem_fractions(st["window"], H)
        kw = dict(densities=g.densities, fractions=fT, height=H, points=4 * int(H) + 1,
                  b=g.b_used, species=g.species)
        jobs = {}
        lin_kw, src, label = (None, None, None)
        if g.binary and float(g.ratio) != 1.0:
            lin_kw, src, label = _linear_parameter(g, cd, sd, opts)
        if lin_kw is None and float(g.ratio_value or 2.0) != 1.0:
            c_pub = PUBLISHED["c_d"]["rows"][2]["c_d"]
            lin_kw, src, label = ({"c_d": c_pub}, f"C_D = {c_pub} (study, derived; none of ours)",
                                  "out-of-sample")
        if lin_kw is not None:
            jobs["linear"] = (continuum.linear_profile, lin_kw, src, label)
        else:
            res["reason"]["linear"] = "equal densities: no segregation parameter"
        if g.binary:
            coeffs, qsrc, qlabel, why = _quadratic_parameter(g, quad, opts)
            if coeffs is not None:
                jobs["quadratic"] = (continuum.quadratic_profile, {"coefficients": coeffs}, qsrc,
                                     qlabel)
            else:
                pubq = [r for r in PUBLISHED["quadratic"]["rows"]
                        if r["rho"] == g.ratio_value and r["theta"] == g.theta]
                if pubq and g.arrangement == "mixed":
                    r = pubq[0]
                    coef_by = {g.light: (r["A_LH"], r["B_LH"]), g.heavy: (r["A_HL"], r["B_HL"])}
                    jobs["quadratic"] = (continuum.quadratic_profile,
                                         {"coefficients": [v for s in g.species
                                                           for v in coef_by[s]]},
                                         "A, B (study, Table 3; none of ours)", "out-of-sample")
                else:
                    res["reason"]["quadratic"] = f"no quadratic fit for this rho/theta ({why})"
        else:
            res["reason"]["quadratic"] = ("ternary: needs binary pair fits for every species "
                                          "pair (fits.quadratic_coefficient_set); not assembled")
        jobs["particle-force"] = (continuum.particle_force_profile,
                                  {"theta": g.theta, "drag": drag, "rheology": rheo},
                                  drag_note.split(" fitted")[0] + (" (fitted here)" if g is ref
                                                                   else ""),
                                  "in-sample" if g is ref else "out-of-sample")
        for m, (fn, extra, source, label) in jobs.items():
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    p = fn(**kw, **extra)
                    r = compare.rmsd(p, st["window"], height=H)
                res["predictions"][m] = p
                res["rmsd"][m] = {s: float(r.sel(species=s)) for s in g.species}
                res["source"][m] = source
                res["sample"][m] = label
            except Exception as e:  # noqa: BLE001
                res["reason"][m] = _reason(e)
    return out


def _pub_rmsd(g: Group) -> Optional[float]:
    P = PUBLISHED["rmsd"]
    if not (g.binary and g.theta == P["theta"] and g.arrangement == P["arrangement"]):
        return None
    for r in P["rows"]:
        if r["rho"] == g.ratio_value and abs(r["f_L"] - g.f_light) < 1e-6:
            return r["rmsd"]
    return None


def table_rmsd(pred: Dict) -> Table:
    T = Table("rmsd", "RMSD of the continuum predictions against the DEM steady profile",
              [("group", "group"), ("species", "species"), ("linear", "linear"),
               ("quadratic", "quadratic"), ("particle_force", "particle force"),
               ("quadratic_published", "study quadratic"), ("sample", "fit data"),
               ("b", "b"), ("height", "H [d]"), ("window", "windows t"), ("notes", "notes")])
    T.notes.append("RMSD_j = sqrt(mean over the strips below H of (f_j^th - f_j^DEM)^2); "
                   "binary rows give the light species (the heavy one is identical). Every "
                   "model of a run uses that run's b (column b) in D = b shear_rate d^2; the "
                   "mass constraint uses the DEM's depth-averaged composition.")
    T.notes.append("'fit data' says, per model, whether this run's own data entered the fit of "
                   "the parameters it is predicted with (in-sample) or not (out-of-sample): "
                   "linear C_D and quadratic A, B are left-one-composition-out where the "
                   "density ratio has other compositions; the drag c is fitted on one run.")
    T.notes.append("Study: " + PUBLISHED["rmsd"]["where"] + " (with the parameters averaged "
                   "over compositions; with composition-specific parameters: 0.05, 0.04, 0.03 "
                   "at rho = 1.5 and 0.02 at rho = 3, f_L = 0.8). Qualitative: "
                   + PUBLISHED["rmsd"]["qualitative"] + ".")
    for slug, r in pred.items():
        g = r["group"]
        st = g.steady
        species = [g.light] if g.binary else g.species
        srcs = "; ".join(f"{m}: {s}" for m, s in r["source"].items())
        why = "; ".join(f"{m}: {NA}: {s}" for m, s in r["reason"].items())
        flags = "; ".join(st["flags"])
        for s in species:
            row = {"group": g.label, "species": s, "height": st["height"],
                   "window": f"{st['start']:g}..{st['end']:g}",
                   "quadratic_published": _pub_rmsd(g) if g.binary else None,
                   "sample": "; ".join(f"{m}: {lab}" for m, lab in r["sample"].items()),
                   "b": f"{g.b_used:.4g} ({g.b_source.split(' (')[0]})",
                   "notes": "; ".join(x for x in (flags, why, srcs) if x)}
            for m, col in (("linear", "linear"), ("quadratic", "quadratic"),
                           ("particle-force", "particle_force")):
                row[col] = _val(r["rmsd"][m][s]) if m in r["rmsd"] else None
            T.rows.append(row)
    if not T.rows:
        T.unavailable("no mixture runs with a steady profile")
    return T


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------

class _Figures:
    def __init__(self, out_dir: str):
        import matplotlib
        if "matplotlib.pyplot" not in sys.modules:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from . import figures
        self.plt, self.figures = plt, figures
        self.dir = os.path.join(out_dir, "figures")
        os.makedirs(self.dir, exist_ok=True)
        self.failed: List[str] = []

    def save(self, name: str, make) -> Optional[str]:
        """Draw with ``make()`` (returns a Figure) and save; a failure is noted, not raised."""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fig = make()
                path = os.path.join(self.dir, name + ".png")
                fig.savefig(path, dpi=110)
            self.plt.close(fig)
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
                g.ds["center_of_mass_y"], g.tau_fit))
            if p:
                tables["timescale"].figures.append(p)
        if g.steady is not None and g.diffusion and "D" in g.diffusion:
            p = F.save(f"diffusivity_{g.slug}", lambda g=g: _fig_diffusivity(F.plt, g))
            if p:
                tables["diffusivity"].figures.append(p)
    for key, e in _family_sd(sd).items():
        fam = e["family"]
        r = e["by_tf"].get(2.0, {})
        name = _slug(f"vseg_linear_{_family_label(fam)}")
        if "fit" in r:
            p = F.save(name, lambda r=r: figs.plot_scaled_segregation_velocity(
                r["samples"], r["binned"], r["fit"]))
            if p:
                tables["segregation_length"].figures.append(p)
        p = F.save(_slug(f"sd_vs_tf_{_family_label(fam)}"),
                   lambda e=e, fam=fam: _fig_sd_vs_tf(F.plt, e, _pub_sd(fam)))
        if p:
            tables["segregation_length"].figures.append(p)
    for (theta, arr), res in cd.items():
        r = res.get(2.0, {})
        if "c_d" in r:
            def mk(r=r):
                fig = figs.plot_segregation_length_vs_log_density(
                    r["rhos"], r["S"], r["se"], r["fit"], label="mean abs S_D, t_f = 2 tau")
                return fig
            p = F.save(_slug(f"sd_vs_rho_theta{theta:g}_{arr}"), mk)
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
                           r["samples"], r["binned"], r["fit"], raw=False))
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
            p = F.save(f"profile_{g.slug}", fn)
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
                   lambda comp=comp, data=data: figs.plot_rmsd_vs_composition(comp, data))
        if p:
            tables["rmsd"].figures.append(p)


# ---------------------------------------------------------------------------------------------
# Report assembly
# ---------------------------------------------------------------------------------------------

def _get(d: Dict, *path, default=None):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _run_row(r: Run, group_label: str) -> Dict[str, Any]:
    c = r.config
    box = None
    bx, bz = _get(c, "scene", "box_x"), _get(c, "scene", "box_z")
    if bx is None:
        bx, bz = r.ds.attrs.get("box_x"), r.ds.attrs.get("box_z")
    if bx is not None:
        box = f"{float(bx):g} x {float(bz):g}"
    dt = r.ds.attrs.get("dt")
    st = r.status or {}
    t = r.ds["time"].values
    return {"run": r.name, "group": group_label, "state": st.get("state"),
            "steady_state_time": _finite(st.get("steady_state_time")),
            "flow_regime": st.get("flow_regime"),
            "k_n": _finite(_get(c, "contact", "k_n")),
            "damping": _get(c, "contact", "damping", default=r.ds.attrs.get("damping_convention")),
            "dt": _finite(dt) if dt is not None else None, "box": box,
            "n_particles": _get(c, "scene", "n_particles", default=r.ds.attrs.get("n_particles")),
            "duration": _finite(_get(c, "time", "duration")),
            "window": _finite(_get(c, "sampling", "window")),
            "t_last": float(t[-1]) if t.size else None, "windows": int(t.size),
            "arch": r.ds.attrs.get("arch"),
            "wall_time_s": _finite(st.get("wall_time")),
            "notes": "; ".join(r.notes)}


def _markdown_table(T: Table) -> List[str]:
    cols = [c for c in T.columns]
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    for row in T.rows:
        lines.append("| " + " | ".join(_fmt(row.get(k)) if not (k == "notes" and not row.get(k))
                                       else "" for k, _ in cols) + " |")
    return lines


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return _finite(o)
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    return str(o)


class ReportError(RuntimeError):
    """No runs to report on (the command line turns this into a message and exit status 2)."""


def build_report(results_dir: str, out_dir: str, bin_width: float = 0.02,
                 b: Any = "measured", derivative: str = "central",
                 min_particles: float = sg.MIN_PARTICLES, dilation: str = "mixture-plateau",
                 out_of_sample: bool = True) -> Dict[str, Any]:
    """Analyse every run under ``results_dir`` and write report.md, tables.json and figures.

    Parameters
    ----------
    results_dir : str
        Searched recursively for run directories (holding ``profiles.nc``).
    out_dir : str
        Created if needed; receives ``report.md``, ``tables.json`` and ``figures/``.
    bin_width : float
        Width of the f_j bins for S_D and the quadratic fits (study: 0.02).
    b : "measured" or float
        Diffusion coefficient in D = b shear_rate d^2 for the diffusional correction and the
        continuum predictions: each run's own (MSD fit on its steady windows; the study's 0.041
        where it has no MSD) or one number for all (study: 0.041).
    derivative : {"central", "forward"}
        Shear rate and df/dy: central differences at the strip centres, or the study's forward
        differences (which belong half a strip higher).
    min_particles : float
        Floor of the diffusional correction (particles of the species per strip; 0: none).
    dilation : {"mixture-plateau", "sinking-maximum"}
        How the start t0 of the centre-of-mass fits is located (analysis.timescale).
    out_of_sample : bool
        Predict each composition with empirical-law parameters fitted without it, where the
        density ratio has other compositions.

    Returns
    -------
    dict
        What tables.json holds.

    Raises
    ------
    ReportError
        When ``results_dir`` does not exist or holds no readable run.
    """
    if b != "measured":
        b = _checks.positive("b", b)
    _checks.choice("derivative", derivative, ("central", "forward"))
    _checks.choice("dilation", dilation, timescale.DILATION_METHODS)
    _checks.positive("bin_width", bin_width)
    opts = Options(bin_width=float(bin_width), b=b, derivative=derivative,
                   min_particles=_checks.positive("min_particles", min_particles,
                                                  allow_zero=True),
                   dilation=dilation, out_of_sample=bool(out_of_sample))
    if not os.path.isdir(results_dir):
        raise ReportError(f"results directory {results_dir!r} does not exist")
    dirs = find_run_dirs(results_dir)
    indexes = _sweep_indexes(results_dir)
    index_entries = {}
    for ix in indexes:
        for name, e in (ix["doc"].get("runs") or {}).items():
            if e.get("directory"):
                index_entries[os.path.abspath(e["directory"])] = {**e, "name": name}
    runs, unreadable = [], []
    for d in dirs:
        try:
            runs.append(load_run(d, results_dir, index_entries))
        except Exception as e:  # noqa: BLE001
            unreadable.append({"run": os.path.relpath(d, results_dir), "error": _reason(e)})
    if not runs:
        why = (f"{len(unreadable)} profiles.nc file(s) could not be read: "
               + "; ".join(f"{u['run']}: {u['error']}" for u in unreadable)) if unreadable \
            else "no run directory (one holding profiles.nc) was found"
        raise ReportError(f"nothing to report under {results_dir!r}: {why}")
    os.makedirs(out_dir, exist_ok=True)
    groups, mono = group_runs(runs)
    general_notes: List[str] = []
    for g in groups:
        try:
            g.ds, n = _ensemble(g.runs)
            g.notes += n
        except Exception as e:  # noqa: BLE001
            g.ds = g.runs[0].ds
            g.notes.append(f"replicates not averaged ({_reason(e)}): first run used")
        analyse_timescale(g, opts)
        try:
            analyse_steady(g)
        except Exception as e:  # noqa: BLE001 - e.g. no packing_fraction: tables say why
            t = g.ds["time"].values
            g.steady = {"steady": False, "start": float(t[0]), "end": float(t[-1]),
                        "n_windows": int(t.size), "window": g.ds, "height": float("nan"),
                        "flags": [f"NOT STEADY: no steady profile ({_reason(e)})"]}
        analyse_diffusion(g, opts)
    sd = analyse_segregation_length(groups, bin_width, opts)
    cd = analyse_cd(sd)
    quad = analyse_quadratic(groups, bin_width, opts)
    pred = analyse_predictions(groups, cd, sd, quad, mono, opts, general_notes)

    tables = {t.key: t for t in (table_timescale(groups, opts),
                                 table_segregation_length(sd, groups, opts),
                                 table_cd(cd), table_quadratic(quad),
                                 table_diffusivity(groups, opts), table_rmsd(pred))}
    tables["rmsd"].notes += general_notes
    F = _Figures(out_dir)
    make_figures(F, groups, sd, cd, quad, pred, tables)

    # ---- header: runs, fidelity, wall times
    label_of = {id(r): g.label for g in groups for r in g.runs}
    run_rows = [_run_row(r, label_of.get(id(r), "monodisperse (rheology)")) for r in runs]
    fidelity = {}
    for key in ("k_n", "dt", "box", "n_particles", "duration", "window", "damping"):
        vals = sorted({str(_fmt(row[key])) for row in run_rows})
        fidelity[key] = vals
    walls = [row["wall_time_s"] for row in run_rows if row["wall_time_s"] is not None]
    now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    order = ["timescale", "segregation_length", "c_d", "quadratic", "diffusivity", "rmsd"]
    doc = {"generated": now, "results_dir": os.path.abspath(results_dir),
           "options": {"bin_width": opts.bin_width, "b": opts.b, "derivative": opts.derivative,
                       "min_particles": opts.min_particles, "dilation": opts.dilation,
                       "out_of_sample": opts.out_of_sample, "description": opts.describe()},
           "n_runs": len(runs), "n_groups": len(groups), "n_monodisperse": len(mono),
           "unreadable": unreadable, "fidelity": fidelity,
           "total_wall_time_s": float(sum(walls)) if walls else None,
           "runs": run_rows,
           "groups": [{"label": g.label, "runs": [r.name for r in g.runs],
                       "steady": bool(g.steady["steady"]), "steady_windows":
                       [g.steady["start"], g.steady["end"]], "flags": g.steady["flags"],
                       "notes": g.notes} for g in groups],
           "sweeps": [{"path": os.path.relpath(ix["path"], results_dir),
                       "counts": ix["doc"].get("counts"), "error": ix.get("error")}
                      for ix in indexes],
           "published": PUBLISHED,
           "tables": {k: {"title": tables[k].title, "columns": [c for c, _ in tables[k].columns],
                          "headers": [h for _, h in tables[k].columns],
                          "rows": [{c: row.get(c) for c, _ in tables[k].columns}
                                   for row in tables[k].rows],
                          "notes": tables[k].notes,
                          "figures": tables[k].figures} for k in order},
           "figure_failures": F.failed}
    doc = _jsonable(doc)
    with open(os.path.join(out_dir, "tables.json"), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
        fh.write("\n")

    md = ["# Reproduction report: density segregation in periodic chute flows", "",
          f"Generated {now} by `python -m analysis.report` from `{os.path.abspath(results_dir)}`.",
          "", f"**{len(runs)} run(s) found** in {len(groups)} mixture group(s)"
          + (f" and {len(mono)} monodisperse run(s)" if mono else "")
          + (f"; {len(unreadable)} unreadable" if unreadable else "") + ".", ""]
    md.append("Fidelity settings (from each run's config): " + "; ".join(
        f"{k} = {', '.join(v)}" for k, v in fidelity.items()) + ".")
    if walls:
        md.append(f"Wall time (status.json): {sum(walls):.0f} s in total, "
                  f"{min(walls):.0f}..{max(walls):.0f} s per run.")
    else:
        md.append("Wall time: not recorded (no finished status.json).")
    n_unsteady = sum(1 for g in groups if not g.steady["steady"])
    if n_unsteady:
        md.append(f"**{n_unsteady} group(s) did not reach steady state**: their last windows "
                  "stand in for the steady profile and are flagged NOT STEADY below.")
    md += ["", "Analysis choices: " + opts.describe() + ".", ""]
    md += ["Published values: " + PUBLISHED["source"], ""]
    md += ["## Runs", ""]
    run_table = Table("runs", "runs", [("run", "run"), ("group", "group"), ("state", "state"),
                                       ("steady_state_time", "steady at t"),
                                       ("k_n", "k_n"), ("dt", "dt"), ("box", "box"),
                                       ("n_particles", "particles"), ("duration", "duration"),
                                       ("t_last", "last window t"),
                                       ("wall_time_s", "wall time [s]"), ("notes", "notes")],
                      rows=run_rows)
    md += _markdown_table(run_table)
    if unreadable:
        md += ["", "Unreadable: " + "; ".join(f"`{u['run']}` ({u['error']})" for u in unreadable)]
    for ix in doc["sweeps"]:
        md += ["", f"Sweep index `{ix['path']}/index.json`: {ix['counts']}"]
    md += ["", "Groups: " + "; ".join(
        f"{g['label']} ({len(g['runs'])} run(s), steady windows t = {g['steady_windows'][0]:g}.."
        f"{g['steady_windows'][1]:g}{', NOT STEADY' if not g['steady'] else ''})"
        for g in doc["groups"]), ""]
    for i, k in enumerate(order, 1):
        T = tables[k]
        md += [f"## {i}. {T.title}", ""]
        md += [f"- {n}" for n in T.notes] + [""]
        md += _markdown_table(T) + [""]
        for p in T.figures:
            md.append(f"![{os.path.basename(p)}]({p})")
        if T.figures:
            md.append("")
    if F.failed:
        md += ["## Figures that could not be drawn", ""] + [f"- {x}" for x in F.failed] + [""]
    with open(os.path.join(out_dir, "report.md"), "w", encoding="utf-8") as fh:
        fh.write("\n".join(md) + "\n")
    return doc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m analysis.report",
                                description="Regenerate the study's tables and figures from "
                                            "the runs under RESULTS_DIR.")
    p.add_argument("results_dir", metavar="RESULTS_DIR",
                   help="directory searched recursively for run directories (profiles.nc)")
    p.add_argument("--out", required=True, metavar="REPORT_DIR",
                   help="where report.md, tables.json and figures/ are written")
    p.add_argument("--bin-width", type=float, default=0.02,
                   help="f_j bin width for S_D and quadratic fits (default 0.02, the study's)")
    p.add_argument("--b", type=_b_arg, default="measured",
                   help="b in D = b shear_rate d^2: 'measured' (default: each run's own, from "
                        "its MSD) or a number, e.g. 0.041 (the study's)")
    p.add_argument("--derivative", choices=["central", "forward"], default="central",
                   help="shear rate and df/dy: central (default, at the strip centres) or "
                        "forward (the study's, half a strip off)")
    p.add_argument("--min-particles", type=float, default=sg.MIN_PARTICLES,
                   help="floor of the diffusional correction: particles of the species per "
                        f"strip (default {sg.MIN_PARTICLES:g}; 0 switches it off)")
    p.add_argument("--dilation", choices=list(timescale.DILATION_METHODS),
                   default="mixture-plateau",
                   help="start of the centre-of-mass fits (default mixture-plateau)")
    p.add_argument("--in-sample", action="store_true",
                   help="fit the empirical laws on all compositions, including the one "
                        "predicted (default: leave that composition out)")
    return p


def _b_arg(text: str):
    if text == "measured":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"--b must be 'measured' or a number > 0, got {text!r}")
    return v


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        doc = build_report(args.results_dir, args.out, bin_width=args.bin_width, b=args.b,
                           derivative=args.derivative, min_particles=args.min_particles,
                           dilation=args.dilation, out_of_sample=not args.in_sample)
    except ReportError as e:
        print(f"analysis.report: {e}", file=sys.stderr)
        return 2
    n_na = sum(1 for t in doc["tables"].values() for r in t["rows"]
               if str(r.get("notes") or "").startswith(NA))
    print(f"analysis.report: {doc['n_runs']} run(s), {doc['n_groups']} group(s) -> "
          f"{os.path.join(args.out, 'report.md')} ({len(doc['tables'])} tables, "
          f"{sum(len(t['figures']) for t in doc['tables'].values())} figures, "
          f"{n_na} 'not available' rows)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
