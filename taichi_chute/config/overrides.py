"""``--set key=value`` overrides (``scene.species[1].fraction=0.3``) on raw config data."""
from __future__ import annotations

import copy
import dataclasses
import re
import typing
from typing import Any, Dict, Iterable, List, Optional, Tuple, Union

from ._toml import tomllib
from .coerce import _hints, _to_dict, _typename, _unknown_key
from .schema import Config, ConfigError

_PATH_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _resolve(path: str) -> Tuple[List[Tuple[str, Optional[int]]], Any]:
    """Parse ``scene.species[1].fraction`` into tokens and the target field's type."""
    tokens = []
    tp: Any = Config
    done = ""
    for part in path.split("."):
        m = _PATH_TOKEN.match(part)
        if not m:
            raise ConfigError(path, "malformed key; expected e.g. scene.theta or "
                                    "scene.species[1].fraction")
        name, idx = m.group(1), m.group(2)
        if not (dataclasses.is_dataclass(tp) and isinstance(tp, type)):
            raise ConfigError(path, f"{done} is not a table")
        hints = _hints(tp)
        key = f"{done}.{name}" if done else name
        if name not in hints:
            raise _unknown_key(key, name, [f.name for f in dataclasses.fields(tp)])
        tp = hints[name]
        if idx is not None:
            if typing.get_origin(tp) not in (list, List):
                raise ConfigError(key, "is not a list; remove the [index]")
            (tp,) = typing.get_args(tp)
            key = f"{key}[{idx}]"
        tokens.append((name, None if idx is None else int(idx)))
        done = key
    return tokens, tp


def _parse_override_value(text: str, tp) -> Any:
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    base = tp
    if typing.get_origin(tp) is Union:
        base = [a for a in typing.get_args(tp) if a is not type(None)][0]
        if isinstance(value, str) and value.lower() in ("none", "null"):
            return None
    if base is str and not isinstance(value, str):
        # scene.species[0].name=1.5 or output.directory=2024 mean the text, not a number
        value = text.strip()
    return value


def apply_overrides(d: Dict[str, Any], overrides: Iterable[str]) -> Dict[str, Any]:
    """Apply ``key=value`` strings to a raw config dict (returns a new dict, unvalidated)."""
    d = copy.deepcopy(d)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(str(item), "override must look like key=value, e.g. scene.theta=29")
        path, text = item.split("=", 1)
        path = path.strip()
        tokens, tp = _resolve(path)
        value = _parse_override_value(text, tp)
        node: Any = d
        done = ""
        cls: Any = Config
        for j, (name, idx) in enumerate(tokens):
            last = j == len(tokens) - 1
            key = f"{done}.{name}" if done else name
            if not isinstance(node, dict):
                raise ConfigError(done, f"expected a table, got {_typename(node)}")
            ftype = _hints(cls)[name]
            if idx is None:
                if last:
                    node[name] = value
                    break
                if name not in node:
                    node[name] = {}
                node, cls = node[name], ftype
                done = key
                continue
            if name not in node:
                # indexing into a list the file did not set: start from the default list
                node[name] = _to_dict(cls())[name]
            seq = node[name]
            if not isinstance(seq, list) or idx >= len(seq):
                n = len(seq) if isinstance(seq, list) else 0
                raise ConfigError(f"{key}[{idx}]",
                                  f"index out of range; {key} has {n} entries (allowed: 0..{n - 1})")
            if last:
                seq[idx] = value
                break
            node, cls = seq[idx], typing.get_args(ftype)[0]
            done = f"{key}[{idx}]"
    return d
