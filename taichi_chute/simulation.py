"""Public Python API: a scene description in, a simulation that steps and exposes numpy state.

>>> from taichi_chute import Simulation
>>> from taichi_chute.config import Config
>>> sim = Simulation(Config())          # builds base and lattice, compiles kernels
>>> sim.settle()                        # scene.settle_time at theta = 0
>>> sim.tilt()                          # to scene.theta (ramped over time.tilt_time)
>>> sim.advance(10.0)                   # simulated time in sqrt(d/g)
>>> state = sim.state()                 # dict of numpy arrays
"""
from __future__ import annotations

import numpy as np

from . import physics
from . import _ti
from .config import Config, pair_tables, validate
from .scene import build_scene


#: initial overlaps above this (relative to the contact diameter) are refused: a linear spring
#: released from a large overlap launches particles at speeds ~ delta sqrt(k_n/m)
MAX_INITIAL_OVERLAP = 0.01


class Simulation:
    """One chute simulation (one per process: Taichi's init is per process)."""

    def __init__(self, config: Config | None = None, scene_arrays=None,
                 track_energy: bool = False, dt: float | None = None):
        # the same checks as a config file gets (ConfigError naming the key), before any compute;
        # validate returns a copy, so later edits to ``config`` do not reach this simulation
        self.config = validate(config if config is not None else Config())
        cfg = self.config
        sc = cfg.scene
        self.species_names = [s.name for s in sc.species]
        self.tables = pair_tables(cfg)  # the same tables the config was validated with
        # ``dt``: the batch runner's step (config.run_dt, or a checkpoint's own when resuming);
        # it still has to pass the same stability check as time.dt
        self.dt = physics.choose_dt(self.tables, cfg.time.dt if dt is None else dt,
                                    cfg.time.steps_per_contact)
        self.settings = _ti.init(cfg.engine.arch, cfg.engine.precision, cfg.engine.threads)
        from .engine import Engine  # compiles nothing yet, but needs taichi initialised

        self.rng = np.random.default_rng(sc.seed)
        arrays = scene_arrays if scene_arrays is not None else build_scene(sc, self.rng)
        self.scene_arrays = arrays
        dmax = float(self.tables.diameter.max())
        self.engine = Engine(
            arrays.positions, arrays.species, self.tables, sc.box_x, sc.box_z, self.dt,
            base_positions=arrays.base_positions, flat_base=(sc.base == "flat"), theta_deg=0.0,
            skin=cfg.engine.skin, capacity=cfg.engine.neighbor_capacity,
            y_hi=arrays.lattice_top + dmax, track_energy=track_energy,
            sort_interval=cfg.engine.sort_interval)
        self.engine.set_state(velocities=arrays.velocities)
        h = self.engine.health()
        if h["max_overlap"] > MAX_INITIAL_OVERLAP or h["nonfinite"] is not None:
            worst = h["max_overlap_particle"] if h["nonfinite"] is None else h["nonfinite"]
            self.engine.destroy()
            raise ValueError(
                f"initial positions overlap: particle {worst} overlaps a neighbour by "
                f"{h['max_overlap']:.3g} of the contact diameter (allowed <= "
                f"{MAX_INITIAL_OVERLAP}); place particles without contact (scene.lattice_spacing"
                " > largest diameter)")
        self.phase = "settle"    # settle -> tilt -> flow
        self.flow_start_step = None  # step at which the box reached theta

    # ----------------------------------------------------------- properties
    @property
    def n_particles(self) -> int:
        return self.engine.n

    @property
    def step_count(self) -> int:
        return self.engine.step_count

    @property
    def time(self) -> float:
        """Simulated time since the start of settling (from the step count: no drift)."""
        return self.engine.step_count * self.dt

    @property
    def flow_time(self) -> float:
        """Time since tilting finished (0 before)."""
        if self.flow_start_step is None:
            return 0.0
        return (self.engine.step_count - self.flow_start_step) * self.dt

    @property
    def theta(self) -> float:
        return self.engine.theta_deg

    # -------------------------------------------------------------- driving
    def steps_for(self, duration: float) -> int:
        return int(round(duration / self.dt))

    def step(self, n: int = 1):
        self.engine.step(n)

    def advance(self, duration: float, chunk: int = 1000, callback=None):
        """Advance by ``duration`` time units, calling ``callback(self)`` every ``chunk`` steps."""
        left = self.steps_for(duration)
        while left > 0:
            k = min(chunk, left)
            self.step(k)
            left -= k
            if callback is not None:
                callback(self)

    def settle(self, duration: float | None = None):
        """Let the lattice fall and settle at theta = 0."""
        self.engine.set_theta(0.0)
        self.advance(self.config.time.settle_time if duration is None else duration)

    def tilt(self, theta: float | None = None, duration: float | None = None, chunk: int = 100):
        """Tilt gravity to ``theta`` degrees, linearly over ``duration`` (0: at once)."""
        theta = self.config.scene.theta if theta is None else theta
        duration = self.config.time.tilt_time if duration is None else duration
        n = self.steps_for(duration)
        th0 = self.engine.theta_deg
        done = 0
        while done < n:
            k = min(chunk, n - done)
            self.engine.set_theta(th0 + (theta - th0) * (done + 0.5 * k) / n)
            self.step(k)
            done += k
        self.engine.set_theta(theta)
        self.phase = "flow"
        self.flow_start_step = self.engine.step_count

    # ---------------------------------------------------------------- state
    def state(self) -> dict:
        """Positions, velocities, angular velocities, species (numpy, float64)."""
        s = self.engine.get_state()
        s["base_positions"] = np.asarray(self.scene_arrays.base_positions, float)
        return s

    def masses(self) -> np.ndarray:
        return self.tables.mass[self.engine.get_state()["species"]]

    def kinetic_energy(self) -> float:
        return self.engine.kinetic_energy()

    def checkpoint_state(self) -> tuple[dict, dict]:
        """Everything needed to continue bit for bit: arrays and JSON-able metadata."""
        arrays = self.engine.get_state(history=True)
        meta = {
            "time": self.time, "phase": self.phase, "flow_start_step": self.flow_start_step,
            "step_count": self.engine.step_count, "theta": self.engine.theta_deg,
            "rebuilds": self.engine.rebuilds, "rng": self.rng.bit_generator.state,
            "dt": self.dt,
        }
        return arrays, meta

    def restore(self, arrays: dict, meta: dict):
        if abs(meta["dt"] - self.dt) > 0:
            raise ValueError("checkpoint dt differs from this configuration's dt")
        self.engine.restore(arrays)
        self.engine.set_theta(meta["theta"])
        self.engine.step_count = int(meta["step_count"])
        self.engine.rebuilds = int(meta["rebuilds"])
        self.phase = meta["phase"]
        self.flow_start_step = meta["flow_start_step"]
        self.rng.bit_generator.state = meta["rng"]

    def close(self):
        self.engine.destroy()


__all__ = ["Simulation"]
