"""The strip reduction's partial volume, defined once for the runner and for analysis.ingest.

A sphere of radius R centred at height y_c and a strip [y1, y2]: with a = max(y1 - y_c, -R) and
b = min(y2 - y_c, R), the part of the sphere inside the strip has volume
V = pi (R^2 (b - a) - (b^3 - a^3)/3) if b > a, else 0.

:func:`slab_volume_function` writes that formula once, in arithmetic that means the same on numpy
arrays and in Taichi scope; ``taichi_chute/reduce.py`` compiles it with ``ti.func`` from
``slab_volume_function(ti.max, ti.min, ti.select)`` and :data:`slab_volume` is the numpy
instance. No Taichi here: ``import taichi_chute.strips`` stays Taichi-free for the analysis.
"""
from __future__ import annotations

import math

import numpy as np

PI = math.pi


def slab_volume_function(maximum, minimum, select):
    """The partial-volume formula, built on the given element-wise ``maximum``, ``minimum`` and
    ``select(condition, if_true, if_false)``: numpy's or Taichi's."""

    def slab_volume(yc, R, y1, y2):
        a = maximum(y1 - yc, -R)
        b = minimum(y2 - yc, R)
        return select(b > a, PI * (R * R * (b - a) - (b * b * b - a * a * a) / 3.0), 0.0)

    return slab_volume


#: the numpy instance: element-wise over broadcast arrays
slab_volume = slab_volume_function(np.maximum, np.minimum, np.where)


def strip_of(y, width: float, n_strips: int):
    """Strip holding height y, clamped to [-1, n_strips] (outside: no strip), as the runner's
    ``StripReducer.strip_of``."""
    return np.minimum(np.maximum(np.floor(np.asarray(y) / width).astype(np.int64), -1), n_strips)


__all__ = ["slab_volume_function", "slab_volume", "strip_of", "PI"]
