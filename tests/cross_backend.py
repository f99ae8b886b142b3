"""Driver for the cross-backend tests (``test_cross_backend.py``): one process per backend,
since Taichi initialises once per process.

    python tests/cross_backend.py prepare DIR
        builds each case's scene from its config on the CPU, settles it, tilts it and flows it
        a little (so that it has contacts, spring history and a re-sorted slot order), and
        saves the scene arrays and the engine's exact state as DIR/CASE.npz
    python tests/cross_backend.py advance DIR ARCH PRECISION STEPS OUT [--gpu-path]
        builds the same scenes on ARCH (the scene arrays are kept for the test to compare),
        restores each saved state and steps STEPS times, into OUT/CASE.npz; ``--gpu-path`` on
        the CPU runs the strategy the GPU backends use (full list, each pair from both sides,
        slot-major rows)

The cases cover friction on and off, a bumpy and a flat base and one to three species.
"""
from __future__ import annotations

import sys

import numpy as np

#: (friction, base, species densities) of each case; small scenes, so that a CPU Vulkan
#: driver (lavapipe) runs them in seconds
CASES = {
    "friction_bumpy_2": (0.5, "bumpy", [1.0, 3.0]),
    "frictionless_flat_1": (0.0, "flat", [1.0]),
    "friction_flat_3": (0.5, "flat", [1.0, 2.0, 3.0]),
    "frictionless_bumpy_3": (0.0, "bumpy", [1.0, 1.5, 3.0]),
}
#: steps of settling / flow on the CPU before the state is saved
PREPARE_STEPS = (3000, 1500)


def config(case: str, arch: str = "cpu", precision: str = "f64"):
    from taichi_chute.config import Config
    from taichi_chute.config.schema import Species
    mu, base, densities = CASES[case]
    cfg = Config()
    sc = cfg.scene
    sc.box_x = sc.box_z = 6.0
    sc.n_particles = 240
    sc.base = base
    sc.species = [Species(f"s{k}", rho, 1.0 / len(densities)) for k, rho in enumerate(densities)]
    sc.seed = 7
    cfg.contact.friction = mu
    cfg.contact.softening = 10.0  # short contacts are not what is tested; fewer steps are
    cfg.time.steps_per_contact = 20.0
    cfg.engine.arch = arch
    cfg.engine.precision = precision
    # re-sorted every few rebuilds, so that the compared steps include re-sorts as well
    cfg.engine.sort_interval = 60
    return cfg


def _scene(sim) -> dict:
    a = sim.scene_arrays
    return {"scene_positions": np.asarray(a.positions), "scene_species": np.asarray(a.species),
            "scene_velocities": np.asarray(a.velocities),
            "scene_base_positions": np.asarray(a.base_positions)}


def prepare(case: str, path: str):
    from taichi_chute import Simulation
    sim = Simulation(config(case))
    sim.engine.step(PREPARE_STEPS[0])
    sim.engine.set_theta(25.0)
    sim.engine.step(PREPARE_STEPS[1])
    state = sim.engine.get_state(history=True)
    np.savez(path, **_scene(sim), **{"state_" + k: v for k, v in state.items()},
             dt=sim.dt)


def advance(case: str, path: str, arch: str, precision: str, steps: int, out: str,
            gpu_path: bool = False):
    from taichi_chute import Simulation
    from taichi_chute.engine import Engine
    saved = dict(np.load(path))
    cfg = config(case, arch, precision)
    sim = Simulation(cfg, dt=float(saved["dt"]))
    scene = _scene(sim)
    engine = sim.engine
    if gpu_path:
        engine.destroy()
        a = sim.scene_arrays
        engine = Engine(a.positions, a.species, sim.tables, cfg.scene.box_x, cfg.scene.box_z,
                        sim.dt, base_positions=a.base_positions,
                        flat_base=cfg.scene.base == "flat", skin=cfg.engine.skin,
                        y_hi=a.lattice_top + float(sim.tables.diameter.max()),
                        sort_interval=cfg.engine.sort_interval,
                        slot_major=True, newton=False, scatter=False)
    engine.set_theta(25.0)
    engine.restore({k[6:]: v for k, v in saved.items() if k.startswith("state_")})
    # the compared steps' own rebuilds and re-sorts (an engine counts its set-up's too)
    rebuilds, sorts = engine.rebuilds, engine.sorts
    engine.step(steps)
    final = engine.get_state(history=True)
    np.savez(out, **scene, **{"state_" + k: v for k, v in final.items()},
             rebuilds=engine.rebuilds - rebuilds, sorts=engine.sorts - sorts)


if __name__ == "__main__":
    import os
    args = [a for a in sys.argv[1:] if a != "--gpu-path"]
    if args[0] == "prepare":
        os.makedirs(args[1], exist_ok=True)
        for case in CASES:
            prepare(case, os.path.join(args[1], case + ".npz"))
    elif args[0] == "advance":
        os.makedirs(args[5], exist_ok=True)
        for case in CASES:
            advance(case, os.path.join(args[1], case + ".npz"), args[2], args[3], int(args[4]),
                    os.path.join(args[5], case + ".npz"), gpu_path="--gpu-path" in sys.argv)
    else:
        raise SystemExit(f"unknown command {args[0]!r}: prepare or advance")
