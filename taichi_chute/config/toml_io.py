"""Config files: read TOML with one-line errors; write a config as TOML that loads back equal."""
from __future__ import annotations

from typing import Any, Dict

import tomli_w

from ._toml import tomllib
from .coerce import config_to_dict
from .schema import SECTIONS, Config, ConfigError, inactive_contact_keys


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


def toml_value(v) -> str:
    """A one-line TOML value literal (scalars, arrays, inline tables) for ``key=value``
    overrides and run listings; floats round-trip exactly. tomli_w writes every scalar (string
    escapes, shortest float repr, nan/inf); arrays and tables are joined here because tomli_w
    spreads arrays over several lines."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_value(str(k))} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    return tomli_w.dumps({"v": v})[len("v = "):-1]


def _drop_inactive(d: Dict[str, Any]) -> Dict[str, Any]:
    contact = d.get("contact")
    if isinstance(contact, dict):
        for k in inactive_contact_keys(contact.get("model", "linear"),
                                       contact.get("damping", "gamma")):
            contact.pop(k, None)
        if not contact.get("materials"):
            contact.pop("mixing", None)  # the mixing rule mixes materials; none, no effect
    return d


def config_to_toml(cfg: Config) -> str:
    """The full config as TOML text; ``config_from_toml`` of it gives an equal Config.

    Keys the contact model or damping convention does not read (``restitution`` with
    ``damping = "gamma"``, ``gamma_n`` with ``damping = "restitution"``, the Hertz-Mindlin
    material with the linear model and the spring constants with Hertz-Mindlin, the mixing
    rule without per-species materials) are left out,
    so a written config never carries a value that has no effect."""
    d = _drop_inactive(config_to_dict(cfg))
    return ("# taichi-chute config (lengths in d, time in sqrt(d/g), masses in m_lightest)\n\n"
            + tomli_w.dumps({sec: d.get(sec, {}) for sec in SECTIONS}))
