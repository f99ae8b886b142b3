"""What a Dataset's mixture is: per-species ``fraction``, ``density`` and ``diameter``.

Datasets of schema 2 carry them as coordinates along ``species`` (and so does every variable
taken from such a Dataset, e.g. ``ds.center_of_mass_y``). Schema-1 files lack ``fraction``; for
them, and only here, the composition is read from the config embedded in ``ds.attrs["config"]``.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ._toml import tomllib

COORDS = ("fraction", "density", "diameter")
#: scene.species when a config does not set it (taichi_chute.config.schema.SceneConfig)
_DEFAULT_SPECIES = [{"name": "light", "density": 1.0, "fraction": 0.5},
                    {"name": "heavy", "density": 3.0, "fraction": 0.5}]


def _from_config(ds: xr.Dataset) -> dict:
    text = ds.attrs.get("config") or ""
    try:
        raw = tomllib.loads(text) if text.strip() else {}
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"the Dataset has no fraction coordinate and its config attribute does "
                         f"not parse ({e})") from None
    if not raw:
        raise ValueError("the Dataset has no fraction coordinate and no embedded config to read "
                         "the composition from; pass fractions=...")
    species = (raw.get("scene") or {}).get("species") or _DEFAULT_SPECIES
    by_name = {str(s.get("name")): s for s in species}
    names = [str(s) for s in ds["species"].values]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ValueError(f"species {missing} of the Dataset are not in its embedded config "
                         f"({sorted(by_name)}); pass fractions=...")
    rho = np.array([float(by_name[n].get("density", 1.0)) for n in names])
    return {"fraction": np.array([float(by_name[n].get("fraction", 1.0)) for n in names]),
            "density": rho / rho.min(),
            "diameter": np.array([float(by_name[n].get("diameter", 1.0)) for n in names])}


def with_mixture(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` with the ``fraction``, ``density`` and ``diameter`` coordinates; those a schema-1
    file lacks come from its embedded config. The one place that reads the config."""
    if not isinstance(ds, xr.Dataset) or "species" not in ds.dims:
        return ds
    missing = [c for c in COORDS if c not in ds.coords]
    if not missing:
        return ds
    got = _from_config(ds)
    return ds.assign_coords({c: ("species", got[c]) for c in missing})


def fractions(obj) -> np.ndarray:
    """Number fractions per species, in the order of ``obj.species`` (a Dataset, or a variable
    taken from one, which carries the coordinate)."""
    if isinstance(obj, xr.Dataset):
        obj = with_mixture(obj)
    if "fraction" in obj.coords:
        return np.asarray(obj["fraction"].values, float)
    raise ValueError("needs the species' fractions: this DataArray has no fraction coordinate "
                     "(it comes from a Dataset written before schema 2); pass the Dataset, "
                     "analysis.mixture.with_mixture(ds)[name], or fractions=...")
