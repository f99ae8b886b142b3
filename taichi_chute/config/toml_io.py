"""Config files: read TOML with one-line errors; write a config as TOML that loads back equal."""
from __future__ import annotations

import math
from typing import Any, Dict

from ._toml import tomllib
from .coerce import config_to_dict
from .schema import SECTIONS, INACTIVE_CONTACT_KEYS, Config, ConfigError


def read_toml(path, error=None, what: str = "config"):
    """Parse a TOML file; any failure is one line ``error(path, reason)`` (ConfigError by
    default), never a traceback."""
    error = ConfigError if error is None else error
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise error(str(path), f"no such {what} file") from None
    except IsADirectoryError:
        raise error(str(path), "is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(str(path), f"invalid TOML: {str(exc).splitlines()[0]}") from None


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch in "\b\t\n\f\r":
            out.append({"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def toml_value(v) -> str:
    """A TOML value literal (scalars, arrays, inline tables); floats round-trip exactly."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        r = repr(v)  # shortest repr round-trips exactly
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_str(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _drop_inactive(d: Dict[str, Any]) -> Dict[str, Any]:
    contact = d.get("contact")
    if isinstance(contact, dict):
        for k in INACTIVE_CONTACT_KEYS.get(contact.get("damping", "gamma"), ()):
            contact.pop(k, None)
    return d


def config_to_toml(cfg: Config) -> str:
    """The full config as TOML text; ``config_from_toml`` of it gives an equal Config.

    Keys the damping convention does not read (``restitution`` with ``damping = "gamma"``,
    ``gamma_n`` with ``damping = "restitution"``) are left out, so a written config never
    carries a value that has no effect."""
    d = _drop_inactive(config_to_dict(cfg))
    lines = ["# taichi-chute config (lengths in d, time in sqrt(d/g), masses in m_lightest)"]
    for sec in SECTIONS:
        body = d.get(sec, {})
        lines.append("")
        lines.append(f"[{sec}]")
        tables = []
        for k, v in body.items():
            if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                tables.append((k, v))  # arrays of tables must follow the section's plain keys
            else:
                lines.append(f"{k} = {toml_value(v)}")
        for k, items in tables:
            for item in items:
                lines.append("")
                lines.append(f"[[{sec}.{k}]]")
                lines.extend(f"{ik} = {toml_value(iv)}" for ik, iv in item.items())
    return "\n".join(lines) + "\n"


def config_from_toml(text: str) -> Config:
    """Parse and validate TOML text (e.g. the ``config`` attribute of a profiles.nc)."""
    from .loading import config_from_dict

    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"invalid TOML: {str(exc).splitlines()[0]}") from None
    return config_from_dict(raw)
