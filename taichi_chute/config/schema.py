"""The config schema: one dataclass per TOML section, the allowed choices and the default scene.

The TOML layout mirrors these classes one section per class::

    [scene]  [[scene.species]]  [contact]  [time]  [sampling]  [output]  [engine]

Every number is dimensionless: lengths in particle diameters d, masses in units of the
lightest particle, time in sqrt(d/g).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

ARRANGEMENTS = ("mixed", "heavy_near_base", "light_near_base", "tagged")
DAMPING_CONVENTIONS = ("gamma", "restitution")
#: how the linear law carries the tangential spring into the new tangent plane each step
TANGENTIAL_HISTORIES = ("rotate", "project")
CONTACT_MODELS = ("linear", "hertz_mindlin")
BASE_KINDS = ("bumpy", "flat")
ARCHS = ("cpu", "cuda", "vulkan", "metal", "auto")
PRECISIONS = ("f32", "f64")
# the sampling fields are defined with the Dataset variables they produce
from ..variables import SAMPLING_FIELDS  # noqa: E402


@dataclass
class Species:
    name: str
    density: float = 1.0
    fraction: float = 1.0
    diameter: float = 1.0


@dataclass
class SceneConfig:
    box_x: float = 20.0
    box_z: float = 20.0
    n_particles: int = 10000
    species: List[Species] = field(
        default_factory=lambda: [
            Species("light", 1.0, 0.5),
            Species("heavy", 3.0, 0.5),
        ]
    )
    base: str = "bumpy"  # "bumpy": 1.2 d slice of a random dense packing; "flat": frictional wall
    base_thickness: float = 1.2
    # smallest overlap (d) with which a particle could cross the bumpy base: thinner gaps are
    # plugged (scene.seal_base); 0 keeps the raw slice, which can leak soft or fast particles
    base_seal: float = 0.05
    theta: float = 25.0  # degrees
    arrangement: str = "mixed"
    seed: int = 0
    lattice_spacing: float = 1.1  # initial cubic lattice spacing, > max diameter (no contacts)
    initial_speed: float = 0.5  # std of the random initial velocity components


@dataclass
class ContactConfig:
    # "linear": spring-dashpot (the study's law; k_n, k_t, damping, gamma_n / restitution,
    # gamma_t); "hertz_mindlin": Hertz normal force, Mindlin no-slip tangential spring, a
    # speed-independent restitution (youngs_modulus, poisson_ratio, restitution,
    # tangential_damping, impact_velocity); both use friction and softening (docs/physics.md)
    model: str = "linear"
    k_n: float = 2.0e5
    k_t: Optional[float] = None  # None -> 2/7 k_n
    damping: str = "gamma"
    gamma_n: float = 50.0  # force -m_eff gamma_n v_n
    restitution: float = 0.88  # used when damping = "restitution": same e for every pair
    gamma_t: float = 0.0
    # linear only: "rotate" the stored spring into the new tangent plane keeping its length,
    # then add the step's slip (this engine's default), or "project": add the slip, then drop
    # the normal component (LAMMPS gran/hooke/history; the spring shrinks as the normal turns)
    tangential_history: str = "rotate"
    friction: float = 0.5  # Coulomb mu; 0 compiles a frictionless scene without history
    # s >= 1: contacts s times softer with the same material (k_n, k_t / s; gamma_n, gamma_t /
    # sqrt(s)): every pair's restitution, the damping ratio and friction are kept, contacts last
    # sqrt(s) longer and dt = t_c/steps_per_contact follows (physics.build_tables)
    softening: float = 1.0
    # Hertz-Mindlin only. E in m_lightest g / d^2 (1e7: contacts as long as the linear k_n =
    # 2e5 at impact speed 1); one material for every particle and the base
    youngs_modulus: float = 1.0e7
    poisson_ratio: float = 0.3
    # tangential damping coefficient / normal one (as LAMMPS ``tangential mindlin`` x_gamma_t)
    tangential_damping: float = 1.0
    # head-on impact speed (sqrt(g d)) at which contacts are timed for dt = t_c/steps_per_contact
    impact_velocity: float = 1.0
    # rolling resistance, both models: a [contact.rolling] table with ``model`` (one of
    # taichi_chute.contact.ROLLING, e.g. "sds") and that sub-model's coefficients (its
    # declaration gives their names, defaults and ranges; docs/physics.md); None: no rolling
    # resistance (the study's)
    rolling: Optional[Dict[str, Any]] = None
    # per-species materials: [contact.materials.<species name or "base">] gives that species
    # (or the base: bumpy particles and flat wall) its own value of per-pair coefficients
    # (friction, gamma_n or restitution, gamma_t / tangential_damping, rolling ones); a pair
    # takes the mix of its two materials' values by ``mixing`` (taichi_chute.contact.pairs)
    materials: Optional[Dict[str, Any]] = None
    mixing: str = "geometric"
    # [[contact.pairs]]: species = [a, b] ("base", "*" allowed) and the pair's coefficients,
    # over the mix; later entries override earlier ones
    pairs: Optional[List[Dict[str, Any]]] = None


@dataclass
class TimeConfig:
    dt: Optional[float] = None  # None -> t_c / steps_per_contact of the lightest pair
    steps_per_contact: float = 50.0
    settle_time: float = 20.0  # at theta = 0
    tilt_time: float = 0.0  # 0 = tilt at once; > 0 ramps theta linearly
    duration: float = 100.0  # after tilting
    stop_at_steady: bool = False


@dataclass
class SamplingConfig:
    sample_interval: float = 0.1
    window: float = 20.0
    strip_width: float = 1.0
    fields: List[str] = field(default_factory=lambda: list(SAMPLING_FIELDS[:-1]))
    msd_lags: List[float] = field(default_factory=lambda: [0.5, 1.0, 2.0, 4.0])


@dataclass
class OutputConfig:
    directory: str = "out/default"
    checkpoint_interval: float = 50.0  # simulated time between checkpoints
    quiet: bool = False
    # flow time between extended-XYZ particle snapshots (taichi_chute/snapshot.py); None or 0:
    # none. Optional so that configs without snapshots do not carry the keys at all
    snapshot_interval: Optional[float] = None
    snapshot_base: Optional[bool] = None  # true: the fixed base particles too (default false)


@dataclass
class EngineConfig:
    arch: str = "cpu"
    precision: str = "f64"
    threads: Optional[int] = None  # CPU threads; None -> all cores
    # neighbour-list skin, d (speed only, no error). Softened contacts take ~8x longer steps, so
    # a 0.15 list lasts only ~8 steps of a fast chute flow: the soft presets use 0.3 (a list
    # per ~16 steps, 1.7x the particle-steps per CPU second; benchmarks/segregation_error.py)
    skin: float = 0.15
    neighbor_capacity: int = 0  # 0 -> sized from the scene; grows on overflow
    # steps between re-sorts of the particles' memory order by neighbour cell (speed only: the
    # trajectory changes only by the order of the sums, i.e. round-off); 0: never
    sort_interval: int = 1000


@dataclass
class Config:
    scene: SceneConfig = field(default_factory=SceneConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)


SECTIONS = ("scene", "contact", "time", "sampling", "output", "engine")
FRACTION_TOL = 1e-9
# A neighbour grid needs at least three cells per periodic direction, otherwise a particle's
# stencil wraps onto itself and pairs are counted twice.
MIN_BOX_CELLS = 3


class ConfigError(ValueError):
    """A bad configuration; ``str(err)`` is one line naming the full dotted key."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}")


# The demo that ``python -m taichi_chute.run`` runs with no argument (runs/default.toml): 1500
# flowing particles, rho 3 50/50, 25 degrees, in a 10 d x 10 d box (H ~ 13 d, half the study's
# depth), with the study's material softened tenfold (contact.softening = 10 keeps every pair's
# restitution; dt = t_c/20), about 8x cheaper per time unit than the study's contact set. Its
# 200 time units take ~2-2.5 min on two cores (~280 CPU s measured): the flow levels off after
# ~150 and the light and heavy centres of mass move ~2 d apart. A demo, not a study run.
DEFAULT_SCENE: Dict[str, Any] = {
    "scene": {
        "box_x": 10.0,
        "box_z": 10.0,
        "n_particles": 1500,
        "species": [
            {"name": "light", "density": 1.0, "fraction": 0.5, "diameter": 1.0},
            {"name": "heavy", "density": 3.0, "fraction": 0.5, "diameter": 1.0},
        ],
        "base": "bumpy",
        "theta": 25.0,
        "arrangement": "mixed",
        "seed": 0,
    },
    "contact": {"damping": "gamma", "friction": 0.5, "softening": 10.0},
    "time": {"steps_per_contact": 20.0, "settle_time": 5.0, "tilt_time": 0.0, "duration": 200.0},
    "sampling": {
        "sample_interval": 0.1,
        "window": 10.0,
        "strip_width": 1.0,
        "fields": list(SAMPLING_FIELDS),
        "msd_lags": [0.5, 1.0, 2.0],
    },
    "output": {"directory": "out/default", "checkpoint_interval": 25.0,
               "snapshot_interval": 20.0},
    "engine": {"arch": "cpu", "precision": "f64", "skin": 0.3},
}

#: contact keys that only one damping convention reads; the other convention ignores them
INACTIVE_CONTACT_KEYS = {"gamma": ("restitution",), "restitution": ("gamma_n",)}
#: contact keys that only the other contact model reads
HERTZ_MINDLIN_KEYS = ("youngs_modulus", "poisson_ratio", "tangential_damping", "impact_velocity")
LINEAR_KEYS = ("k_n", "k_t", "damping", "gamma_n", "gamma_t", "tangential_history")


def inactive_contact_keys(model: str = "linear", damping: str = "gamma"):
    """Contact keys that have no effect with this model (and, for the linear law, damping)."""
    if model == "hertz_mindlin":
        return LINEAR_KEYS
    return HERTZ_MINDLIN_KEYS + INACTIVE_CONTACT_KEYS.get(damping, ())
