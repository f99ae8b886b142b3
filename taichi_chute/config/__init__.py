"""Scene and run configuration: plain dataclasses, validated before any compute.

One module per concern: ``schema`` (the dataclasses, allowed choices, the default scene),
``coerce`` (plain data to dataclasses and back), ``validation`` (ranges and cross-field rules),
``overrides`` (``--set key=value``), ``toml_io`` (reading and writing TOML) and ``loading`` (the
entry points). Everything public is importable from here::

    from taichi_chute.config import load_config, Config, ConfigError

Every number is dimensionless: lengths in particle diameters d, masses in units of the
lightest particle, time in sqrt(d/g).
"""
from .coerce import config_to_dict
from .loading import config_from_dict, config_from_toml, load_config, validate
from .overrides import apply_overrides
from .resume import RESUMABLE_KEYS, describe_changes, resume_changes
from .schema import (ARCHS, ARRANGEMENTS, BASE_KINDS, CONTACT_MODELS, DAMPING_CONVENTIONS,
                     DEFAULT_SCENE, INACTIVE_CONTACT_KEYS, PRECISIONS, SAMPLING_FIELDS, SECTIONS,
                     Config, ConfigError, ContactConfig, EngineConfig, OutputConfig, SamplingConfig,
                     SceneConfig, Species, TimeConfig, inactive_contact_keys)
from .toml_io import config_to_toml, read_toml, toml_value
from .validation import (FRACTION_TOL, MIN_BOX_CELLS, default_dt, min_contact_time, pair_tables,
                         run_dt)

__all__ = [
    "ARCHS", "ARRANGEMENTS", "BASE_KINDS", "CONTACT_MODELS", "DAMPING_CONVENTIONS",
    "inactive_contact_keys", "DEFAULT_SCENE",
    "INACTIVE_CONTACT_KEYS", "PRECISIONS", "SAMPLING_FIELDS", "SECTIONS", "FRACTION_TOL",
    "MIN_BOX_CELLS", "Config", "ConfigError", "ContactConfig", "EngineConfig", "OutputConfig",
    "SamplingConfig", "SceneConfig", "Species", "TimeConfig", "apply_overrides",
    "config_from_dict", "config_from_toml", "config_to_dict", "config_to_toml", "default_dt",
    "load_config", "min_contact_time", "pair_tables", "read_toml", "toml_value", "validate",
    "RESUMABLE_KEYS", "describe_changes", "resume_changes", "run_dt",
]
