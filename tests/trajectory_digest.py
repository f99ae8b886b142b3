"""SHA-256 digests of trajectories, for checking that a restructuring of the engine changed
no bit of what it computes (not a test: the digests depend on the CPU and the Taichi build, so
they are compared between two checkouts on one machine).

    python tests/trajectory_digest.py STRATEGY [--threads T] [--steps N] > digests.json

STRATEGY: scatter (one thread, each pair once), teams (thread teams; needs --threads 2),
buffer (each pair once into a pair buffer, then a gather pass), full (the GPU backends' path:
full list, each pair from both sides, slot-major rows). Each of the cross-backend cases
(tests/cross_backend.py), plus a Hertz-Mindlin and a "project"-history case, is built from its
config, settled, tilted and flowed; the digest covers positions, velocities, spins, forces,
torques and the neighbour rows with their spring history.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from cross_backend import CASES, config  # noqa: E402

EXTRA = {"hertz_friction_bumpy_2": "hertz_mindlin", "project_friction_bumpy_2": "project"}


def _config(case):
    if case in CASES:
        return config(case)
    cfg = config("friction_bumpy_2")
    if EXTRA[case] == "hertz_mindlin":
        cfg.contact.model = "hertz_mindlin"
        cfg.contact.youngs_modulus = 1e6
    else:
        cfg.contact.tangential_history = "project"
    return cfg


def live_slots(state: dict) -> dict:
    """``get_state(history=True)`` with each per-slot row array cut to the rows' live slots:
    the list's capacity (row length) is layout, and changes no arithmetic."""
    live = np.arange(state["nbr_nbr"].shape[1])[None, :] < state["nbr_count"][:, None]
    return {k: (a[live] if k.startswith("nbr_") and np.ndim(a) >= 2
                and a.shape[:2] == live.shape else a) for k, a in state.items()}


def run(case: str, strategy: str, steps: int, threads: int) -> dict:
    from taichi_chute import Simulation
    from taichi_chute.engine import Engine
    cfg = _config(case)
    cfg.engine.threads = threads
    sim = Simulation(cfg)
    kw = {"scatter": dict(newton=True, scatter=True, teams=1),
          "teams": dict(newton=True, scatter=True, teams=2),
          "buffer": dict(newton=True, scatter=False),
          "full": dict(newton=False, scatter=False, slot_major=True)}[strategy]
    sim.engine.destroy()
    a = sim.scene_arrays
    e = Engine(a.positions, a.species, sim.tables, cfg.scene.box_x, cfg.scene.box_z, sim.dt,
               base_positions=a.base_positions, flat_base=cfg.scene.base == "flat",
               skin=cfg.engine.skin, y_hi=a.lattice_top + float(sim.tables.diameter.max()),
               sort_interval=cfg.engine.sort_interval, **kw)
    e.set_state(velocities=a.velocities)
    # long enough to be past a re-sort (sort_interval 60) and many rebuilds
    e.step(steps)
    e.set_theta(25.0)
    e.step(steps)
    st = live_slots(e.get_state(history=True))
    h = hashlib.sha256()
    for k in sorted(st):
        h.update(k.encode())
        h.update(np.ascontiguousarray(st[k]).tobytes())
    return {"sha256": h.hexdigest(), "rebuilds": e.rebuilds, "sorts": e.sorts,
            "v_rms": float(np.sqrt((st["velocities"] ** 2).sum(1).mean()))}


if __name__ == "__main__":
    import argparse
    p = argparse.ArgumentParser()
    p.add_argument("strategy", choices=["scatter", "teams", "buffer", "full"])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=1500)
    a = p.parse_args()
    from taichi_chute import _ti
    _ti.init("cpu", "f64", a.threads)
    out = {c: run(c, a.strategy, a.steps, a.threads) for c in list(CASES) + list(EXTRA)}
    json.dump(out, sys.stdout, indent=1)
