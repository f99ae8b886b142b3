"""Public entry points: build and validate a Config from data, a file or an existing Config."""
from __future__ import annotations

import copy
import warnings
from typing import Any, Dict, Optional, Sequence

from .coerce import _build, _to_dict, _typename
from .overrides import apply_overrides
from .schema import DEFAULT_SCENE, Config, ConfigError, ContactConfig, inactive_contact_keys
from ._toml import tomllib
from .toml_io import read_toml
from .validation import _check, _fmt


def config_from_dict(d: Dict[str, Any]) -> Config:
    """Build and validate a Config from nested plain data (e.g. parsed TOML).

    Missing keys take the dataclass defaults; an unknown key, a wrong type or an out-of-range
    value raises ConfigError. ``d`` is not modified."""
    if not isinstance(d, dict):
        raise ConfigError("config", f"expected a table, got {_typename(d)}")
    cfg = _build(Config, copy.deepcopy(d), "")
    _check(cfg)
    contact = d.get("contact")
    if isinstance(contact, dict):
        ct = cfg.contact
        for k in inactive_contact_keys(ct.model, ct.damping):
            default = getattr(ContactConfig(), k)
            if k in contact and contact[k] != default:
                why = (f"contact.model = {ct.model!r}" if ct.model == "hertz_mindlin"
                       or k not in ("restitution", "gamma_n")
                       else f"contact.damping = {ct.damping!r}")
                warnings.warn(f"contact.{k} = {_fmt(getattr(ct, k))} has no effect with "
                              f"{why}; it is ignored", stacklevel=2)
    return cfg


def validate(cfg: Config) -> Config:
    """Run every check on an already-built Config; returns a normalised copy (ints in float
    fields become floats, list fields become fresh lists)."""
    if not isinstance(cfg, Config):
        raise ConfigError("config", f"expected a Config, got {type(cfg).__name__}")
    return config_from_dict(_to_dict(cfg))


def load_config(path: Optional[str] = None, overrides: Sequence[str] = ()) -> Config:
    """Load a TOML scene file (or DEFAULT_SCENE when ``path`` is None), apply ``--set`` style
    overrides and validate. Every failure is a one-line ConfigError."""
    raw = copy.deepcopy(DEFAULT_SCENE) if path is None else read_toml(path)
    return config_from_dict(apply_overrides(raw, overrides))


def config_from_toml(text: str) -> Config:
    """Parse and validate TOML text (e.g. the ``config`` attribute of a profiles.nc)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"invalid TOML: {str(exc).splitlines()[0]}") from None
    return config_from_dict(raw)
