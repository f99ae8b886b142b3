"""Small argument checks that raise ValueError naming the argument and the allowed range."""
from __future__ import annotations

import numpy as np


def positive(name, value, allow_zero=False):
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rng = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {rng}, got {value!r}")
    return v


def in_range(name, value, lo, hi, lo_open=False, hi_open=False):
    v = float(value)
    bad = (not np.isfinite(v) or v < lo or v > hi or (lo_open and v == lo)
           or (hi_open and v == hi))
    if bad:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name} must lie in {lb}{lo}, {hi}{rb}, got {value!r}")
    return v


def choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {tuple(allowed)}, got {value!r}")
    return value


def has_vars(ds, names, what="Dataset"):
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise ValueError(
            f"{what} lacks variable(s) {missing}; see docs/dataset.md "
            "(enable the matching sampling.fields in the run config)")


def composition(densities, fractions):
    """Validate species densities and total fractions; return float arrays."""
    rho = np.atleast_1d(np.asarray(densities, dtype=float))
    f = np.atleast_1d(np.asarray(fractions, dtype=float))
    if rho.ndim != 1 or rho.size < 2:
        raise ValueError(f"densities must list at least 2 species, got {densities!r}")
    if f.shape != rho.shape:
        raise ValueError(
            f"fractions must have one entry per species ({rho.size}), got {fractions!r}")
    if not np.all(np.isfinite(rho)) or np.any(rho <= 0):
        raise ValueError(f"densities must be finite and > 0, got {densities!r}")
    if not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(f >= 1):
        raise ValueError(f"fractions must each lie in (0, 1), got {fractions!r}")
    if abs(f.sum() - 1.0) > 1e-9:
        raise ValueError(f"fractions must sum to 1 (within 1e-9), got sum {float(f.sum())!r}")
    return rho, f / f.sum()
