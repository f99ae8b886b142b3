"""Run discovery: run directories, their Datasets, configs and status, grouped by physical case."""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import xarray as xr

from .._toml import tomllib
from .published import STUDY_B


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
    # (tau, t0) of the case whose segregation time counts this group's observation windows,
    # when it is not its own (analyses.assign_reference_windows), and that case's label
    window_tau: Optional[Tuple[float, float]] = None
    window_source: str = ""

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
        # Ties go to the last species, so that equal densities (identical particles tagged by
        # height) still name two species and y_L - y_H is the tagged halves' separation, not 0.
        rho = np.asarray(self.densities)
        return self.species[rho.size - 1 - int(np.argmax(rho[::-1]))]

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
        return slugify(f"rho{self.ratio}_{self.comp_label}_theta{self.theta:g}_"
                       f"{self.arrangement}{tag}")



def slugify(text: str) -> str:
    """A file-name-safe form of a label (figure names, run labels)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text.replace("f_L=", "fL").replace(":", "-")).strip("_")



def family_label(fam: Tuple[str, float, str]) -> str:
    """A family (density ratio, theta, start) as the tables print it."""
    return f"rho={fam[0]} theta={fam[1]:g} {fam[2]}"



def ratio_label(densities: np.ndarray) -> str:
    """The densities relative to the lightest, heaviest first: "3" for a binary, "3:2:1" beyond."""
    rel = np.sort(np.asarray(densities, float) / float(np.min(densities)))[::-1]
    if rel.size == 2:
        return f"{float(rel[0]):.4g}"
    return ":".join(f"{float(r):.4g}" for r in rel)



def _walk(root: str):
    """os.walk that follows directory links, each real directory once: a report root is often
    assembled from links to runs kept elsewhere (os.walk alone skips them silently), and a
    link back up the tree must not loop."""
    seen = set()
    for d, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(d)
        if real in seen:
            dirs[:] = []
            continue
        seen.add(real)
        dirs.sort()
        yield d, dirs, files


def find_run_dirs(root: str) -> List[str]:
    """Every directory under ``root`` (itself included, links followed) that holds a
    ``profiles.nc``."""
    return [d for d, _, files in _walk(root) if "profiles.nc" in files]



def sweep_indexes(root: str) -> List[Dict[str, Any]]:
    """The sweep indexes (``index.json``) under ``root``: wall times for runs that lack a
    status.json, and the runs a sweep listed but that left no Dataset."""
    found = []
    for d, _, files in _walk(root):
        if "index.json" in files:
            try:
                with open(os.path.join(d, "index.json"), encoding="utf-8") as fh:
                    doc = json.load(fh)
                found.append({"path": d, "doc": doc})
            except (OSError, ValueError) as e:
                found.append({"path": d, "doc": {}, "error": f"{type(e).__name__}: {e}"})
    return found



def index_directory(directory: str, index_dir: str) -> str:
    """A run directory as a sweep index records it, made absolute: sweeps write paths relative
    to the git repository that holds the index (so that a committed index is the same on every
    machine), absolute ones only outside a repository. A relative path is resolved against that
    repository, not against the working directory the report happens to run from."""
    if os.path.isabs(directory):
        return os.path.abspath(directory)
    d = os.path.abspath(index_dir)
    while not os.path.exists(os.path.join(d, ".git")):
        up = os.path.dirname(d)
        if up == d:  # no repository above the index: as the sweep would have written it
            return os.path.abspath(directory)
        d = up
    return os.path.abspath(os.path.join(d, directory))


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
    return (nested_get(c, "contact", "k_n"), None if dt is None else float(f"{float(dt):.4g}"),
            nested_get(c, "scene", "box_x", default=r.ds.attrs.get("box_x")),
            nested_get(c, "scene", "box_z", default=r.ds.attrs.get("box_z")),
            nested_get(c, "scene", "n_particles", default=r.ds.attrs.get("n_particles")),
            nested_get(c, "contact", "damping", default=r.ds.attrs.get("damping_convention")),
            nested_get(c, "contact", "gamma_n"), nested_get(c, "contact", "restitution"))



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
        key = (ratio_label(r.densities), comp, round(r.theta, 3), r.arrangement,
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



def ensemble(runs: List[Run]) -> Tuple[xr.Dataset, List[str]]:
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



def nested_get(d: Dict, *path, default=None):
    """``d[path[0]][path[1]]...``, or ``default`` where a key is missing (a config that
    leaves a section out)."""
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d



def binary_families(groups: List[Group]) -> Dict[Tuple[str, float, str], List[Group]]:
    """The binary groups by family (density ratio, theta, start), in the groups' order."""
    fam: Dict[Tuple[str, float, str], List[Group]] = {}
    for g in groups:
        if g.binary:
            fam.setdefault(g.family, []).append(g)
    return fam



def scope_label(groups: List[Group]) -> str:
    """What a fit pooled: "pooled 0.2,0.5,0.8" over several compositions, else the one
    composition's label."""
    return "pooled " + ",".join(f"{g.f_light:g}" for g in groups) if len(groups) > 1 else \
        groups[0].comp_label



def reason_of(e: BaseException) -> str:
    """An exception in one line for a table's notes: its type and the first line of its
    message."""
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return f"{type(e).__name__}: {msg}"
