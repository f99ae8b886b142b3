"""The sizes the kernels are built with, in one place for the engine, the strip reducer and
the dry run's memory and cost estimates (``taichi_chute.resources``). No Taichi here: the dry
run imports this module without it."""
from __future__ import annotations

import math

#: fewest particles per thread team (below two teams' worth a run steps on one thread, which
#: is faster there)
ROWS_PER_TEAM = 2000

#: particles per block of the strip reductions (StripReducer.block_size reads it)
REDUCTION_BLOCK_SIZE = 64


def default_neighbor_capacity(d_min: float, d_max: float, skin: float) -> int:
    """Neighbour-list row length for diameters d_min..d_max and the skin."""
    # neighbours within d + skin at random close packing (phi ~0.64), plus headroom for
    # transient compression; rows that overflow grow the list anyway. The row length is the
    # stride of the hot loops' walk through the rows (they read a few leading slots of each),
    # so headroom costs speed once the rows outgrow the cache: sized at phi 0.74 (17 slots at
    # skin 0.15 where the study's flow holds at most 12 partners) the 100 000-particle flow
    # stepped ~20 % slower than at 15 (docs/performance.md)
    rc = (d_max + skin) / d_min
    return int(math.ceil(0.64 / (math.pi / 6.0) * (4.0 / 3.0) * math.pi * rc ** 3 * 1.4)) + 4


def default_teams(threads: int, n: int, rows_per_team: int = ROWS_PER_TEAM) -> int:
    """Thread teams the CPU engine steps with by default: as many as threads, each with
    ``rows_per_team`` rows at least; 1 (one thread, no teams) below two teams' worth."""
    return max(1, min(threads, n // rows_per_team))


def n_strips_for(cfg) -> int:
    """Strips covering the dense bed plus a margin; particles above it are not profiled."""
    sc = cfg.scene
    vol = sum(s.fraction * math.pi / 6.0 * s.diameter ** 3 for s in sc.species)
    height = sc.n_particles * vol / (0.5 * sc.box_x * sc.box_z) + 3.0
    return max(1, int(math.ceil(height / cfg.sampling.strip_width)))


__all__ = ["ROWS_PER_TEAM", "REDUCTION_BLOCK_SIZE", "default_neighbor_capacity",
           "default_teams", "n_strips_for"]
