"""Which config keys a ``--resume`` may change: only those that cannot alter what the checkpoint
and the Dataset already hold.

A resumed run continues a trajectory. Its windows already on disk were computed with the
checkpoint's scene, contact law, time step, settling, tilt and sampling; a config that differs
there would put a second description on the same record (a file that says theta = 27 over
windows run at 25), or restore a state into an engine that does not match it. So every key is
refused unless it is in :data:`RESUMABLE_KEYS`:

* ``time.duration``, ``time.stop_at_steady``: where the run stops, not how it got here.
* ``output.*``: where and how often files are written (a moved run directory included).
* ``engine.arch``, ``engine.threads``, ``engine.sort_interval``, ``engine.neighbor_capacity``:
  how the steps are scheduled. They change only the order of floating-point sums (bit-exact
  reruns need the same ones), never a computed window, and each resume records the backend it
  ran on in the Dataset's ``history``.

Refused although they are engine settings:

* ``engine.precision``: the checkpoint holds f64 state; continuing in f32 would round it and
  step the rest of the record with a different arithmetic (relative error ~1e-7 against
  overlaps of ~1e-3 d), while the Dataset's one ``precision`` attribute describes every window.
* ``engine.skin``: the restored neighbour list was built for the checkpoint's skin and is only
  rebuilt once a particle has moved half the *new* skin; a larger skin would miss contacts until
  then.
"""
from __future__ import annotations

from typing import Any, Dict, List, Tuple

from .coerce import config_to_dict
from .schema import Config, ConfigError

RESUMABLE_KEYS = (
    "time.duration", "time.stop_at_steady",
    "output.directory", "output.checkpoint_interval", "output.quiet",
    "output.snapshot_interval", "output.snapshot_base",
    "engine.arch", "engine.threads", "engine.sort_interval", "engine.neighbor_capacity",
)


class _Count(int):
    """The length of a list of tables (scene.species)."""


def _flatten(d: Dict[str, Any], prefix: str = "") -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            # scene.species: a count first, so a species added or removed is named as such
            out[key] = _Count(len(v))
            for i, x in enumerate(v):
                out.update(_flatten(x, f"{key}[{i}]"))
        else:
            out[key] = v
    return out


def _show(v) -> str:
    if v is None:
        return "unset"
    if isinstance(v, _Count):
        return f"{int(v)} entries"
    from .toml_io import toml_value
    return toml_value(v)


def resume_changes(checkpoint: Config, requested: Config) -> List[Tuple[str, Any, Any]]:
    """The (key, checkpoint value, requested value) of every key that differs, all of them
    resumable; raises ConfigError naming the first key that a resume may not change."""
    a = _flatten(config_to_dict(checkpoint))
    b = _flatten(config_to_dict(requested))
    changes = []
    for key in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(key), b.get(key)
        if va == vb:
            continue
        if key not in RESUMABLE_KEYS:
            raise ConfigError(
                key, f"the checkpoint's run has {_show(va)}, {_show(vb)} requested: a resume "
                "continues the recorded windows and may change only "
                f"{', '.join(RESUMABLE_KEYS)}; to change {key}, start a new run in another "
                "output.directory")
        changes.append((key, va, vb))
    return changes


def describe_changes(changes) -> str:
    """``time.duration 200 -> 400, engine.arch cpu -> cuda`` (or ``no config change``)."""
    if not changes:
        return "no config change"
    return ", ".join(f"{k} {_show(a)} -> {_show(b)}" for k, a, b in changes)
