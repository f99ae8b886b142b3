"""Rolling-resistance sub-models, chosen by ``[contact.rolling] model``; none by default.

``sds``, the spring-dashpot-slider of LAMMPS ``rolling sds`` (Luding 2008; Wang et al. 2015 for
the rolling velocity): the relative rolling velocity v_r = R* (w_i - w_j) x n feeds a spring
xi_r (the rolling displacement) whose force F_r = -k_roll xi_r - gamma_roll v_r is capped at
mu_roll |F_n| (the spring then reset to the capped length, as the tangential one); the torque
R* n x F_r acts on i and its negative on j. A sphere rolling on a flat wall then decelerates
at (5/7) mu_roll g while the slider slides (tests/test_rolling.py). v_r and F_r do not flip
when the two particles are swapped, so the partner's copy of xi_r is the same
(``history_partner_sign = +1``).
"""
import math

import numpy as np

from .base import Coefficient, SubModel, pair_table, with_base_and_wall


def _r_eff(t, base_radius):
    """R* = R_i R_j / (R_i + R_j) per pair; with a base particle, its radius; R_i at the wall."""
    radius = 0.5 * np.asarray(t.diameter, float)
    ri, rj = np.meshgrid(radius, radius, indexing="ij")
    return with_base_and_wall(ri * rj / (ri + rj), radius * base_radius / (radius + base_radius),
                              radius)


class SpringDashpotSlider(SubModel):
    kind, name = "rolling", "sds"
    coefficients = (
        Coefficient("k_roll", "rolling spring stiffness (m g / d per d of rolling displacement)",
                    default=0.0, lo=0.0),
        Coefficient("gamma_roll", "rolling dashpot (m g / d per sqrt(g d) of rolling velocity)",
                    default=0.0, lo=0.0),
        Coefficient("mu_roll", "rolling friction: the slider's cap over |F_n|", default=0.0,
                    lo=0.0),
    )
    pair_coefficients = coefficients
    table_names = ("r_eff", "k_roll", "gamma_roll", "mu_roll")
    species_tables = ("r_eff",)
    history = 3
    history_partner_sign = +1

    @classmethod
    def tables(cls, t, base_radius):
        c = t.rolling
        return {"r_eff": _r_eff(t, base_radius),
                **{k: pair_table(t, k, c[k]) for k in ("k_roll", "gamma_roll", "mu_roll")}}

    @classmethod
    def time_scale(cls, t, base_radius):
        """Half the period of the rolling spring on the relative rotation: the spring torque
        R*^2 k_roll theta on inverse inertias 1/I_i + 1/I_j (the wall: 1/I_i)."""
        k = pair_table(t, "k_roll", t.rolling["k_roll"])
        if not np.any(k > 0.0):
            return None
        radius = 0.5 * np.asarray(t.diameter, float)
        inv_inertia = 1.0 / (0.4 * np.asarray(t.mass, float) * radius ** 2)
        r_eff = _r_eff(t, base_radius)
        S = len(radius)
        inv = np.concatenate([inv_inertia[:, None] + inv_inertia[None, :],
                              inv_inertia[:, None], inv_inertia[:, None]], 1)
        omega = r_eff[:, : S + 2] * np.sqrt(k * inv)
        return float(math.pi / omega.max())

    @staticmethod
    def device():
        from .._ti import ti
        from .law import carried_spring

        @ti.data_oriented
        class SpringDashpotSliderDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def torque(self, n, relrot, xi, dt, fn, c, dissipation, elastic,
                       track_energy: ti.template()):
                r_eff = c[self.i_r_eff]
                k = c[self.i_k_roll]
                gamma = c[self.i_gamma_roll]
                vr = r_eff * relrot.cross(n)
                xi_p = carried_spring(xi, n)
                xi_new = xi_p + vr * dt
                fr = -k * xi_new - gamma * vr
                cap = c[self.i_mu_roll] * ti.abs(fn)
                fr_len2 = fr.dot(fr)
                if fr_len2 > cap * cap:
                    fr *= cap / ti.sqrt(fr_len2)
                    if k > 0.0:
                        xi_new = -(fr + gamma * vr) / k
                if ti.static(track_energy):
                    # the torque's power on the relative rotation is F_r . v_r; the midpoint of
                    # the spring force before and after the step, as for the tangential spring
                    fr0 = -k * xi_p - gamma * vr
                    fr0_len2 = fr0.dot(fr0)
                    if fr0_len2 > cap * cap:
                        fr0 *= cap / ti.sqrt(fr0_len2)
                    dissipation -= 0.5 * (fr + fr0).dot(vr)
                    elastic += 0.5 * k * xi_new.dot(xi_new)
                return r_eff * n.cross(fr), xi_new, dissipation, elastic

        return SpringDashpotSliderDevice


#: ``contact.rolling.model`` -> sub-model
ROLLING = {"sds": SpringDashpotSlider}
