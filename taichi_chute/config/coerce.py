"""Plain nested data (parsed TOML) to the schema's dataclasses and back, with one-line errors.

Plain dataclasses plus hand-written checks rather than pydantic: the engine reads these classes
directly, the checks need cross-field context (fractions summing to one, box vs. cell size, dt vs.
contact time) that is clearer as code, and every message must be one line that names the full
dotted key, which pydantic's multi-line error reports do not give without as much glue code.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from typing import Any, Dict, List, Sequence, Union

from .schema import Config, ConfigError, Species

_SECTION_CLASSES = typing.get_type_hints(Config)


def _hints(cls) -> Dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Union:
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return f"{_describe(inner[0])} (or omitted)"
    if origin in (dict, Dict):
        return "a table"
    if origin in (list, List):
        (item,) = typing.get_args(tp)
        plural = {str: "strings", float: "numbers", int: "integers"}
        if item is Species or typing.get_origin(item) in (dict, Dict):
            return "an array of tables"
        return f"a list of {plural[item]}"
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _typename(v) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _unknown_key(key: str, name: str, valid: Sequence[str]) -> ConfigError:
    hint = ""
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    if close:
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        hint = f"; did you mean {parent + '.' if parent else ''}{close[0]}?"
    else:
        # A key put in the wrong section is the other common typo.
        for sec, cls in _SECTION_CLASSES.items():
            if name in _hints(cls):
                hint = f"; did you mean {sec}.{name}?"
                break
    return ConfigError(key, f"unknown key{hint} (allowed: {', '.join(valid)})")


def _coerce(value, tp, key: str):
    origin = typing.get_origin(tp)
    if origin is Union:
        if value is None:
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(value, inner[0], key)
    bad = ConfigError(key, f"expected {_describe(tp)}, got {value!r} ({_typename(value)})")
    if origin in (dict, Dict):
        # a sub-model's table (e.g. [contact.rolling]): its keys and values are checked
        # against the sub-model's own declaration (config/validation.py)
        if not isinstance(value, dict):
            raise bad
        return {str(k): _plain(v, f"{key}.{k}") for k, v in value.items()}
    if origin in (list, List):
        if not isinstance(value, (list, tuple)):
            raise bad
        (item,) = typing.get_args(tp)
        return [_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        # bool is an int subclass; "true" for a particle count is a mistake, not 1.
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, f"expected a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = _to_dict(value)
        if not isinstance(value, dict):
            raise bad
        return _build(tp, value, key)
    raise TypeError(f"unsupported field type {tp!r} at {key}")  # a bug in this module


def _plain(v, key: str):
    """A value of a sub-model's or a material's table: a finite number, a string, a list of
    strings (a pair's two species) or a table of these."""
    if isinstance(v, dict):
        return {str(k): _plain(x, f"{key}.{k}") for k, x in v.items()}
    if isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
        return list(v)
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ConfigError(key, f"expected a number or a string, got {v!r} ({_typename(v)})")
    if isinstance(v, (int, float)):
        v = float(v)
        if not math.isfinite(v):
            raise ConfigError(key, f"expected a finite number, got {v!r}")
    return v


def _build(cls, d: dict, prefix: str):
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in hints:
            raise _unknown_key(key, str(k), names)
        kwargs[k] = _coerce(v, hints[k], key)
    if cls is Species and "name" not in kwargs:
        raise ConfigError(f"{prefix}.name", "missing; every species needs a name")
    return cls(**kwargs)


def _to_dict(obj) -> dict:
    """Dataclass -> plain nested dict (lists copied), keeping None values."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = _to_dict(v)
        elif isinstance(v, (list, tuple)):
            v = [_to_dict(x) if dataclasses.is_dataclass(x) and not isinstance(x, type) else x
                 for x in v]
        elif isinstance(v, dict):
            v = dict(v)
        out[f.name] = v
    return out


def config_to_dict(cfg: Config, drop_none: bool = True) -> Dict[str, Any]:
    """Nested plain dict of ``cfg``; ``None`` values are dropped by default (TOML has no null,
    and every optional field defaults to None, so dropping them round-trips)."""
    d = _to_dict(cfg)
    if drop_none:
        d = _drop_none(d)
    return d


def _drop_none(v):
    if isinstance(v, dict):
        return {k: _drop_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_drop_none(x) for x in v]
    return v
