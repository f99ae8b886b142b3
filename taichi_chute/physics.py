"""Contact parameters per species pair, contact times and the time step (numpy only).

Linear spring-dashpot: F_n = k_n delta - m_eff gamma_n v_n, m_eff = m_i m_j / (m_i + m_j); a
contact with a fixed base particle uses the flowing particle's mass (m_eff = m_i, as LAMMPS does
with frozen atoms). For x'' + gamma x' + (k/m) x = 0 the damped frequency is
w = sqrt(k/m_eff - gamma^2/4), the contact lasts t_c = pi/w and the restitution is
e = exp(-gamma pi / (2 w)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: below this many steps per contact the linear spring-dashpot is badly under-resolved
MIN_STEPS_PER_CONTACT = 10.0


@dataclass
class PairTables:
    """[S, S] tables for flowing pairs and [S] tables for flowing-base contacts."""
    mass: np.ndarray          # [S]
    diameter: np.ndarray      # [S]
    gamma_n: np.ndarray       # [S, S]  (force -m_eff gamma_n v_n)
    gamma_n_base: np.ndarray  # [S]
    m_eff: np.ndarray         # [S, S]
    k_n: float
    k_t: float
    gamma_t: float
    mu: float
    model: str = "linear"
    # "rotate" (keep the spring's length) or "project" (LAMMPS gran/hooke/history)
    tangential_history: str = "rotate"
    # coefficients that differ between pairs ([contact.materials], [[contact.pairs]]): device
    # name -> [S, S + 1] table (column S the base), engine units; the rest is one number
    per_pair: dict = field(default_factory=dict)

    @property
    def n_species(self) -> int:
        return len(self.mass)

    def shortest_contact_time(self, with_base: bool = True) -> float:
        """The lightest pair's head-on contact time, pi/w (with the base: the lightest
        particle against it, m_eff = its mass, if shorter)."""
        tc = contact_time(self.k_n, self.m_eff, self.gamma_n).min()
        if with_base:
            tc = min(tc, contact_time(self.k_n, self.mass, self.gamma_n_base).min())
        # the tangential spring oscillates too; with k_t = 2/7 k_n its period is longer (safe)
        return float(tc)


    def head_on(self, m_eff, gamma_n):
        """(restitution, contact time) of head-on contacts of effective masses m_eff with
        damping rates gamma_n (arrays alike)."""
        return restitution(self.k_n, m_eff, gamma_n), contact_time(self.k_n, m_eff, gamma_n)


def species_masses(densities, diameters) -> np.ndarray:
    """Sphere masses in units of the lightest particle."""
    raw = np.asarray(densities, float) * np.asarray(diameters, float) ** 3
    return raw / raw.min()


def gamma_from_restitution(e: float, k_n: float, m_eff):
    """gamma_n giving restitution e for a pair of effective mass m_eff (force -m_eff gamma v_n)."""
    ln_e = np.log(e)
    return -2.0 * ln_e * np.sqrt(k_n / np.asarray(m_eff, float)) / np.sqrt(np.pi ** 2 + ln_e ** 2)


def damped_frequency(k_n: float, m_eff, gamma_n):
    w2 = k_n / np.asarray(m_eff, float) - np.asarray(gamma_n, float) ** 2 / 4.0
    return np.sqrt(np.where(w2 > 0, w2, np.nan))


def contact_time(k_n: float, m_eff, gamma_n):
    """Duration of a head-on contact, pi/w (NaN when overdamped)."""
    return np.pi / damped_frequency(k_n, m_eff, gamma_n)


def restitution(k_n: float, m_eff, gamma_n):
    w = damped_frequency(k_n, m_eff, gamma_n)
    return np.exp(-np.asarray(gamma_n, float) * np.pi / (2.0 * w))


def build_tables(densities, diameters, k_n, k_t=None, damping="gamma", gamma_n=50.0,
                 e=0.88, gamma_t=0.0, mu=0.5, softening=1.0,
                 tangential_history="rotate", per_pair=None) -> PairTables:
    """Per-pair tables for the linear spring-dashpot.

    ``softening`` s >= 1 makes the contacts s times softer while keeping the material: k_n and
    k_t are divided by s and gamma_n, gamma_t by sqrt(s). Since w = sqrt(k_n/m_eff - gamma_n^2/4)
    then scales by 1/sqrt(s) exactly, every pair's restitution e = exp(-gamma_n pi/(2w)) (base
    contacts included), the ratio of tangential to normal damping and the tangential/normal
    period ratio are unchanged, and every contact lasts sqrt(s) times longer (so a dt chosen as
    t_c/N follows). Lowering k_n alone at fixed gamma_n would lower every restitution instead
    (rho = 3: light-light 0.883 -> 0.673 at k_n 2e5 -> 2e4).
    """
    if tangential_history not in ("rotate", "project"):
        raise ValueError("contact.tangential_history must be 'rotate' or 'project', got "
                         f"{tangential_history!r}")
    softening = float(softening)
    if not softening >= 1.0:
        raise ValueError(f"contact.softening must be >= 1, got {softening}")
    k_t = 2.0 / 7.0 * k_n if k_t is None else k_t
    k_n, k_t = k_n / softening, k_t / softening
    root = np.sqrt(softening)
    gamma_n, gamma_t = gamma_n / root, gamma_t / root
    mass = species_masses(densities, diameters)
    mi, mj = np.meshgrid(mass, mass, indexing="ij")
    m_eff = mi * mj / (mi + mj)
    per_pair = dict(per_pair or {})
    S = len(mass)
    if damping == "gamma":
        if "gamma_n" in per_pair:
            table = np.asarray(per_pair.pop("gamma_n"), float) / root
            g, gb = table[:, :S].copy(), table[:, S].copy()
        else:
            g = np.full_like(m_eff, float(gamma_n))
            gb = np.full_like(mass, float(gamma_n))
    elif damping == "restitution":
        if "restitution" in per_pair:
            table = np.asarray(per_pair.pop("restitution"), float)
            g = gamma_from_restitution(table[:, :S], k_n, m_eff)
            gb = gamma_from_restitution(table[:, S], k_n, mass)
        else:
            g = gamma_from_restitution(e, k_n, m_eff)
            gb = gamma_from_restitution(e, k_n, mass)
    else:
        raise ValueError(f"contact.damping must be 'gamma' or 'restitution', got {damping!r}")
    if np.any(~np.isfinite(damped_frequency(k_n, m_eff, g))) or np.any(
            ~np.isfinite(damped_frequency(k_n, mass, gb))):
        raise ValueError(
            f"contact.gamma_n={gamma_n} overdamps some pair (needs gamma_n < 2 sqrt(k_n/m_eff) = "
            f"{2*np.sqrt(k_n/m_eff.max()):.4g} for the heaviest pair)")
    device = {}
    if "friction" in per_pair:
        device["mu"] = np.asarray(per_pair.pop("friction"), float)
    if "gamma_t" in per_pair:
        device["gamma_t"] = np.asarray(per_pair.pop("gamma_t"), float) / root
    if per_pair:
        raise ValueError("coefficients the linear law does not take per pair: "
                         + ", ".join(per_pair))
    return PairTables(mass=mass, diameter=np.asarray(diameters, float), gamma_n=g,
                      gamma_n_base=gb, m_eff=m_eff, k_n=float(k_n),
                      k_t=float(k_t),
                      gamma_t=float(gamma_t), mu=float(mu),
                      tangential_history=str(tangential_history), per_pair=device)


def shortest_contact_time(t, with_base: bool = True) -> float:
    """The lightest pair's contact time (any contact law's tables)."""
    return t.shortest_contact_time(with_base)


def choose_dt(t, dt=None, steps_per_contact: float = 50.0) -> float:
    """dt = t_c/N of the lightest pair by default (t_c the shortest time scale of any of the
    law's sub-models: the contact, or a rolling spring); refuse an unstable or under-resolved
    dt."""
    from .contact import shortest_time_scale
    tc = shortest_time_scale(t)
    if steps_per_contact < MIN_STEPS_PER_CONTACT:
        raise ValueError(
            f"time.steps_per_contact={steps_per_contact} under-resolves the contact; allowed "
            f">= {MIN_STEPS_PER_CONTACT:g}")
    if dt is None:
        return tc / steps_per_contact
    limit = tc / MIN_STEPS_PER_CONTACT
    if not (dt > 0):
        raise ValueError(f"time.dt must be > 0, got {dt}")
    if dt > limit:
        raise ValueError(
            f"time.dt={dt:g} is unstable or badly under-resolved: the shortest contact time is "
            f"t_c={tc:.4g} (lightest pair), so dt must be <= t_c/{MIN_STEPS_PER_CONTACT:g} = "
            f"{limit:.4g} (default t_c/50 = {tc/50:.4g})")
    return float(dt)


def whole_steps_dt(dt: float, interval: float) -> float:
    """The largest time step <= ``dt`` that divides ``interval`` into a whole number of steps.

    The runner samples every ``interval``; with a step that divides it, every sample, window and
    MSD lag (validated to be multiples of the sample interval) is a whole number of steps, so
    the Dataset's coordinates are the requested times exactly rather than the nearest step
    (window = 10 stayed 9.982 at dt = t_c/20). Rounding down keeps dt <= t_c/N."""
    n = math.ceil(interval / dt * (1.0 - 1e-12))
    return interval / max(n, 1)
