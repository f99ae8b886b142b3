"""The Dataset's variables, in one place: names, dimensions, units, meanings (docs/dataset.md),
and which ``sampling.fields`` entry produces which variables.

The config's allowed ``sampling.fields``, the reductions' outputs and the netCDF writer all read
this table, so a new field is added here and nowhere else. Pure Python: importable by the
config, the writer and the analysis tools alike.
"""
from __future__ import annotations

from typing import Dict, Iterable, List, Tuple

# name -> (dims, units, long_name)
COORDINATES: Dict[str, Tuple[Tuple[str, ...], str, str]] = {
    "time": (("time",), "sqrt(d/g)", "time at the centre of the averaging window, from tilting"),
    "time_bounds": (("time", "bnds"), "sqrt(d/g)", "start and end of the averaging window"),
    "y": (("y",), "d", "height of the strip centre above the base"),
    "y_bounds": (("y", "bnds"), "d", "lower and upper edge of the strip"),
    "species": (("species",), "1", "species name"),
    "fraction": (("species",), "1", "number fraction of the species among the flowing particles"),
    "density": (("species",), "rho_lightest", "particle density relative to the lightest species"),
    "mass": (("species",), "m_lightest", "particle mass"),
    "diameter": (("species",), "d", "particle diameter"),
    "lag": (("lag",), "sqrt(d/g)", "mean-square-displacement lag time"),
}

_TYS = ("time", "y", "species")
_TY = ("time", "y")
_TS = ("time", "species")
VARIABLES: Dict[str, Tuple[Tuple[str, ...], str, str]] = {
    "packing_fraction": (_TYS, "1", "packing fraction of the species in the strip"),
    "particle_count": (_TYS, "1", "mean number of particle centres of the species in the strip"),
    **{f"velocity_{c}": (_TYS, "sqrt(g d)", f"volume-weighted mean {c} velocity of the species")
       for c in "xyz"},
    **{f"mixture_velocity_{c}": (_TY, "sqrt(g d)",
                                 f"volume-weighted mean {c} velocity of all particles")
       for c in "xyz"},
    "granular_temperature": (_TY, "g d", "granular temperature, one third of the volume-weighted "
                                         "mean squared velocity fluctuation"),
    **{f"stress_{c}": (_TY, "m g / d^2", f"stress tensor {c} component, kinetic + contact, "
                                         "compressive positive")
       for c in ("xx", "yy", "zz", "xy", "xz", "yz")},
    "center_of_mass_y": (_TS, "d", "mean centre height of the species"),
    "kinetic_energy_translational": (_TS, "m g d", "total translational kinetic energy of "
                                                  "the species"),
    "kinetic_energy_rotational": (_TS, "m g d", "total rotational kinetic energy of the species"),
    "msd_y": (("time", "lag", "y", "species"), "d^2",
              "mean-square y displacement of particles of the species by strip of origin"),
}

# sampling.fields entry -> the variables it produces
FIELD_VARIABLES: Dict[str, Tuple[str, ...]] = {
    "packing_fraction": ("packing_fraction",),
    "particle_count": ("particle_count",),
    "velocity": ("velocity_x", "velocity_y", "velocity_z",
                 "mixture_velocity_x", "mixture_velocity_y", "mixture_velocity_z"),
    "granular_temperature": ("granular_temperature",),
    "stress": ("stress_xx", "stress_yy", "stress_zz", "stress_xy", "stress_xz", "stress_yz"),
    "center_of_mass": ("center_of_mass_y",),
    "kinetic_energy": ("kinetic_energy_translational", "kinetic_energy_rotational"),
    "msd": ("msd_y",),
}


def variables_for_fields(fields: Iterable[str]) -> List[str]:
    """Data variable names that ``sampling.fields`` asks for, in a stable order."""
    out: List[str] = []
    for f in fields:
        if f not in FIELD_VARIABLES:
            raise ValueError(f"unknown sampling field {f!r}; known: {', '.join(FIELD_VARIABLES)}")
        out.extend(v for v in FIELD_VARIABLES[f] if v not in out)
    return out


#: the ``sampling.fields`` a config may ask for, in Dataset order (msd last: it is off by default)
SAMPLING_FIELDS: Tuple[str, ...] = tuple(FIELD_VARIABLES)
