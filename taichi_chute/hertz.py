"""Hertz-Mindlin contact numbers (numpy/scipy only): per-pair tables, restitution and contact time.

Normal force (Hertz, with a velocity-independent restitution damping of Tsuji's form):

    F_n = k_h sqrt(R*) delta^(3/2) - alpha sqrt(m* k_h sqrt(R*)) delta^(1/4) v_n,
    k_h = 4/3 E*,  E* = E / (2 (1 - nu^2))  (all particles of one material),

so the damping is alpha sqrt(m* F_el/delta), as LAMMPS ``damping tsuji``. Tangential force
(Mindlin, no-slip): a spring of stiffness k_t = 8 G* a on the tangential displacement, a =
sqrt(R* delta) the contact radius, G* = E / (4 (2 - nu) (1 + nu)), plus x_t times the normal
damping coefficient on the slip velocity, capped at mu |F_n| (LAMMPS ``tangential mindlin``).

Scaling delta = X s, t = T tau with T = (m*/K)^(2/5) v^(-1/5), X = v T (K = k_h sqrt(R*), v the
impact speed) turns a head-on contact into s'' = -s^(3/2) - alpha s^(1/4) s', s(0) = 0,
s'(0) = 1: the restitution depends on alpha alone (not on mass, size, stiffness or speed) and the
contact lasts tau_c(alpha) T. The restitution has the closed form e = exp(-pi alpha /
sqrt(5 - alpha^2)) (Antypov & Elliott 2011; LAMMPS ``damping coeff_restitution`` uses its
inverse), which ``_scaled_contact`` integrates independently (they agree to 1e-8); Tsuji's own
polynomial fit of alpha(e) is within 3 %. A fixed base particle counts with the flowing
particle's mass (as for the linear model) and its own radius; the flat wall with R* = R_i.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .physics import species_masses

#: contacts are timed at this head-on impact speed (sqrt(g d)) unless the config says otherwise;
#: a Hertz contact is shorter at higher speed (t_c ~ v^(-1/5))
DEFAULT_IMPACT_VELOCITY = 1.0


@dataclass
class HertzMindlinTables:
    """[S, S] tables for flowing pairs, [S] for contacts with the base, and the material."""
    mass: np.ndarray          # [S]
    diameter: np.ndarray      # [S]
    m_eff: np.ndarray         # [S, S]
    r_eff: np.ndarray         # [S, S]
    youngs_modulus: float
    poisson_ratio: float
    alpha: float              # normal damping coefficient (Tsuji form)
    tangential_damping: float  # x_t: tangential damping coefficient / normal one
    mu: float
    impact_velocity: float
    base_diameter: float = 1.0
    model: str = "hertz_mindlin"
    # coefficients that differ between pairs ([contact.materials], [[contact.pairs]]): device
    # name (alpha, x_t, mu) -> [S, S + 1] table, column S the base
    per_pair: dict = field(default_factory=dict)

    @property
    def n_species(self) -> int:
        return len(self.mass)

    @property
    def e_star(self) -> float:
        nu = self.poisson_ratio
        return self.youngs_modulus / (2.0 * (1.0 - nu * nu))

    @property
    def g_star(self) -> float:
        nu = self.poisson_ratio
        return self.youngs_modulus / (4.0 * (2.0 - nu) * (1.0 + nu))

    @property
    def k_hertz(self) -> float:
        """F_el = k_hertz sqrt(R*) delta^(3/2)."""
        return 4.0 / 3.0 * self.e_star

    @property
    def k_mindlin(self) -> float:
        """k_t = k_mindlin sqrt(R* delta)."""
        return 8.0 * self.g_star

    @property
    def restitution(self) -> float:
        return restitution_of_damping(self.alpha)

    def base_r_eff(self) -> np.ndarray:
        r, rb = 0.5 * self.diameter, 0.5 * self.base_diameter
        return r * rb / (r + rb)

    def contact_time(self, m_eff, r_eff, v=None, alpha=None):
        """Head-on contact time(s); ``alpha`` per pair (an array like m_eff) or the one."""
        v = self.impact_velocity if v is None else v
        K = self.k_hertz * np.sqrt(np.asarray(r_eff, float))
        if alpha is None:
            return contact_time(K, m_eff, self.alpha, v)
        m_eff, K, alpha = np.broadcast_arrays(np.asarray(m_eff, float), K,
                                              np.asarray(alpha, float))
        return np.array([contact_time(k, m, a, v) for k, m, a in
                         zip(K.ravel(), m_eff.ravel(), alpha.ravel())]).reshape(K.shape)

    @staticmethod
    def restitution_of(alpha):
        """The restitution of damping coefficient(s) alpha (any mass, size and speed)."""
        return np.vectorize(restitution_of_damping)(alpha)

    def pair_alpha(self):
        """The damping alpha of every pair and of every species with the base ([S, S], [S])."""
        a = self.per_pair.get("alpha")
        S = len(self.mass)
        if a is None:
            return np.full((S, S), self.alpha), np.full(S, self.alpha)
        a = np.asarray(a, float)
        return a[:, :S], a[:, S]

    def shortest_contact_time(self, with_base: bool = True) -> float:
        if "alpha" not in self.per_pair:
            tc = float(np.min(self.contact_time(self.m_eff, self.r_eff)))
            if with_base:
                tc = min(tc, float(np.min(self.contact_time(self.mass, self.base_r_eff()))))
            return tc
        pair, base = self.pair_alpha()
        tc = float(np.min(self.contact_time(self.m_eff, self.r_eff, alpha=pair)))
        if with_base:
            tc = min(tc, float(np.min(self.contact_time(self.mass, self.base_r_eff(),
                                                        alpha=base))))
        return tc


def _rhs(alpha):
    def f(_, y):
        s = max(y[0], 0.0)
        return [y[1], -s ** 1.5 - alpha * s ** 0.25 * y[1]]
    return f


@lru_cache(maxsize=256)
def _scaled_contact(alpha: float):
    """(restitution, scaled contact time) of s'' = -s^1.5 - alpha s^0.25 s', s(0)=0, s'(0)=1."""
    from scipy.integrate import solve_ivp

    def ends(_, y):
        return y[0]
    ends.terminal, ends.direction = True, -1
    sol = solve_ivp(_rhs(alpha), (0.0, 1e3), [0.0, 1.0], method="DOP853", events=ends,
                    rtol=1e-11, atol=1e-13, max_step=0.01)
    if not sol.t_events[0].size:
        raise ValueError(f"no rebound at Hertz damping alpha = {alpha}")
    return float(-sol.y_events[0][0][1]), float(sol.t_events[0][0])


def restitution_of_damping(alpha: float) -> float:
    """Restitution of a head-on Hertz contact with damping coefficient alpha (any mass, size,
    stiffness and speed); 0 from alpha = sqrt(5) on (overdamped)."""
    alpha = float(alpha)
    if alpha >= math.sqrt(5.0):
        return 0.0
    return math.exp(-math.pi * alpha / math.sqrt(5.0 - alpha * alpha))


def damping_for_restitution(e: float) -> float:
    """alpha that gives restitution e: sqrt(5) (-ln e) / sqrt(pi^2 + ln^2 e)."""
    e = float(e)
    if not 0.0 < e <= 1.0:
        raise ValueError(f"contact.restitution must be in (0, 1], got {e}")
    ln_e = math.log(e)
    return -math.sqrt(5.0) * ln_e / math.sqrt(math.pi ** 2 + ln_e ** 2)


def integrated_restitution(alpha: float) -> float:
    """The restitution from integrating the scaled equation of motion (checks the closed
    form)."""
    return _scaled_contact(float(alpha))[0]


def undamped_contact_time(K, m_eff, v):
    """Analytic Hertz contact time (no damping): 2 (delta_max / v) int_0^1 du/sqrt(1-u^(5/2)),
    delta_max = (5 m* v^2 / (4 K))^(2/5), F = K delta^(3/2)."""
    from scipy.special import beta

    integral = 0.4 * beta(0.4, 0.5)
    delta_max = (1.25 * np.asarray(m_eff, float) * v * v / np.asarray(K, float)) ** 0.4
    return 2.0 * delta_max / v * integral


def contact_time(K, m_eff, alpha: float, v: float):
    """Duration of a head-on contact at impact speed v, F_el = K delta^(3/2)."""
    tau = _scaled_contact(float(alpha))[1]
    T = (np.asarray(m_eff, float) / np.asarray(K, float)) ** 0.4 * v ** -0.2
    return tau * T


def build_tables(densities, diameters, youngs_modulus=1.0e7, poisson_ratio=0.3, e=0.88,
                 tangential_damping=1.0, mu=0.5, softening=1.0,
                 impact_velocity=DEFAULT_IMPACT_VELOCITY, base_diameter=1.0, per_pair=None
                 ) -> HertzMindlinTables:
    """Hertz-Mindlin tables. ``softening`` s divides E (and so G): the restitution, which
    depends on alpha only, is kept, and every contact lasts s^(2/5) longer. ``per_pair``:
    {coefficient: [S, S + 1] table} of restitution, tangential_damping, friction where they
    differ between pairs (``contact.pairs.pair_values``; column S the base)."""
    softening = float(softening)
    if not softening >= 1.0:
        raise ValueError(f"contact.softening must be >= 1, got {softening}")
    if not youngs_modulus > 0:
        raise ValueError(f"contact.youngs_modulus must be > 0, got {youngs_modulus}")
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(f"contact.poisson_ratio must be in (-1, 0.5), got {poisson_ratio}")
    per_pair = dict(per_pair or {})
    device = {}
    if "restitution" in per_pair:
        device["alpha"] = np.vectorize(damping_for_restitution)(per_pair.pop("restitution"))
    if "tangential_damping" in per_pair:
        device["x_t"] = np.asarray(per_pair.pop("tangential_damping"), float)
    if "friction" in per_pair:
        device["mu"] = np.asarray(per_pair.pop("friction"), float)
    if per_pair:
        raise ValueError("coefficients Hertz-Mindlin does not take per pair: "
                         + ", ".join(per_pair))
    mass = species_masses(densities, diameters)
    diameter = np.asarray(diameters, float)
    mi, mj = np.meshgrid(mass, mass, indexing="ij")
    ri, rj = np.meshgrid(0.5 * diameter, 0.5 * diameter, indexing="ij")
    return HertzMindlinTables(
        mass=mass, diameter=diameter, m_eff=mi * mj / (mi + mj), r_eff=ri * rj / (ri + rj),
        youngs_modulus=float(youngs_modulus) / softening, poisson_ratio=float(poisson_ratio),
        alpha=damping_for_restitution(e), tangential_damping=float(tangential_damping),
        mu=float(mu), impact_velocity=float(impact_velocity),
        base_diameter=float(base_diameter), per_pair=device)


__all__ = ["HertzMindlinTables", "build_tables", "contact_time", "damping_for_restitution",
           "integrated_restitution", "restitution_of_damping", "undamped_contact_time",
           "DEFAULT_IMPACT_VELOCITY"]
