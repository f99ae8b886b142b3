"""Tangential sub-models: a spring on the contact's tangential displacement xi, capped at
mu |F_n| (Coulomb), with the slip velocity v_t at the contact point.

Both carry the stored spring into the current tangent plane before adding the step's slip, and
on sliding reset it to the length that produces the Coulomb force. The spring is measured from
particle i, so the partner's copy is its negative (``history_partner_sign``).

The device half's ``force(n, vt, xi, dt, fn, eta, a, si, pj, dissipation, elastic,
track_energy)`` returns the tangential force on i, the new spring, and the dissipation rate and
stored energy with the tangential terms added (in that order of operations, so that a law built
of sub-models adds its energy books exactly as one written in one piece).
"""

import numpy as np

from .base import (Coefficient, SubModel, base_masses, pair_table, uniform,
                   with_base_and_wall)

FRICTION = Coefficient("friction", "Coulomb friction mu: |F_t| <= mu |F_n|", 0.5, lo=0.0)


class LinearHistory(SubModel):
    """F_t = -k_t xi - m_eff gamma_t v_t (LAMMPS ``linear_history``; the study's law). The
    spring is rotated into the new tangent plane keeping its length, or, with
    ``contact.tangential_history = "project"``, projected onto it (LAMMPS gran/hooke/history:
    the spring shrinks as the normal turns). Whether gamma_t > 0 is compiled in: the study's
    set has none, and its terms cost every frictional contact."""
    kind, name = "tangential", "linear_history"
    pair_coefficients = (FRICTION, Coefficient(
        "gamma_t", "tangential damping rate: force -m_eff gamma_t v_t", 0.0, lo=0.0))
    table_names = ("k_t", "gamma_t", "mu", "m_eff")
    species_tables = ("m_eff",)
    history = 3
    history_partner_sign = -1

    @classmethod
    def tables(cls, t, base_radius):
        mb, mw = base_masses(t)
        return {"k_t": uniform(t, t.k_t), "gamma_t": pair_table(t, "gamma_t", t.gamma_t),
                "mu": pair_table(t, "mu", t.mu), "m_eff": with_base_and_wall(t.m_eff, mb, mw)}

    @classmethod
    def switches(cls, t):
        return {"tangential_damping": bool(np.any(pair_table(t, "gamma_t", t.gamma_t) != 0.0)),
                "project": getattr(t, "tangential_history", "rotate") == "project"}

    @staticmethod
    def device():
        from .._ti import ti
        from .law import carried_spring

        @ti.data_oriented
        class LinearHistoryDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)
                self.damped = bool(switches.get("tangential_damping", True))
                self.project = bool(switches.get("project", False))

            @ti.func
            def force(self, n, vt, xi, dt, fn, eta, a, c, dissipation, elastic,
                      track_energy: ti.template()):
                k_t = c[self.i_k_t]
                m_eff = c[self.i_m_eff]
                gamma_t = c[self.i_gamma_t]
                xi_new = ti.Vector([0.0, 0.0, 0.0])
                xi_p = ti.Vector([0.0, 0.0, 0.0])
                if ti.static(self.project):
                    xi_new = xi + vt * dt
                    xi_new -= xi_new.dot(n) * n
                    xi_p = xi - xi.dot(n) * n  # the old spring in the new plane (books only)
                else:
                    # rotate the stored spring into the current tangent plane keeping its length
                    xi_p = carried_spring(xi, n)
                    xi_new = xi_p + vt * dt
                ft = -k_t * xi_new
                if ti.static(self.damped):
                    ft -= m_eff * gamma_t * vt
                ft_len2 = ft.dot(ft)
                cap = c[self.i_mu] * ti.abs(fn)
                if ft_len2 > cap * cap:
                    ft *= cap / ti.sqrt(ft_len2)
                    # the spring is reset to the length that produces the Coulomb force
                    if ti.static(self.damped):
                        xi_new = -(ft + m_eff * gamma_t * vt) / k_t
                    else:
                        xi_new = -ft / k_t
                if ti.static(track_energy):
                    # power of the tangential force on the slip over the step: the midpoint of
                    # the spring force before and after the step (the end value alone
                    # overcounts 0.5 k_t |v_t dt|^2)
                    ft0 = -k_t * xi_p
                    if ti.static(self.damped):
                        ft0 -= m_eff * gamma_t * vt
                    ft0_len2 = ft0.dot(ft0)
                    if ft0_len2 > cap * cap:
                        ft0 *= cap / ti.sqrt(ft0_len2)
                    dissipation -= 0.5 * (ft + ft0).dot(vt)
                    if ti.static(self.project):
                        # the spring energy the projection drops leaves the books as dissipated
                        dissipation += 0.5 * k_t * (xi.dot(xi) - xi_p.dot(xi_p)) / dt
                    elastic += 0.5 * k_t * xi_new.dot(xi_new)
                return ft, xi_new, dissipation, elastic

        return LinearHistoryDevice


class Mindlin(SubModel):
    """Mindlin's no-slip spring k_t = k_mindlin a (a the Hertz contact radius) plus x_t times the
    normal damping coefficient on the slip (LAMMPS ``mindlin``; numbers in
    ``taichi_chute.hertz``)."""
    kind, name = "tangential", "mindlin"
    pair_coefficients = (FRICTION, Coefficient(
        "tangential_damping", "tangential damping coefficient / the normal one", 1.0, lo=0.0))
    table_names = ("k_mindlin", "x_t", "mu")
    history = 3
    history_partner_sign = -1

    @classmethod
    def tables(cls, t, base_radius):
        return {"k_mindlin": uniform(t, t.k_mindlin),
                "x_t": pair_table(t, "x_t", t.tangential_damping),
                "mu": pair_table(t, "mu", t.mu)}

    @staticmethod
    def device():
        from .._ti import ti
        from .law import carried_spring

        @ti.data_oriented
        class MindlinDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def force(self, n, vt, xi, dt, fn, eta, a, c, dissipation, elastic,
                      track_energy: ti.template()):
                xi_p = carried_spring(xi, n)
                xi_new = xi_p + vt * dt
                k_t = c[self.i_k_mindlin] * a
                eta_t = c[self.i_x_t] * eta
                ft = -k_t * xi_new - eta_t * vt
                ft_len2 = ft.dot(ft)
                cap = c[self.i_mu] * ti.abs(fn)
                if ft_len2 > cap * cap:
                    ft *= cap / ti.sqrt(ft_len2)
                    if k_t > 0.0:
                        xi_new = -(ft + eta_t * vt) / k_t
                if ti.static(track_energy):
                    # as the linear spring; the Mindlin stiffness changes with the overlap, so
                    # the stored tangential energy is 0.5 k_t(a) |xi|^2 at the current a (not a
                    # potential)
                    ft0 = -k_t * xi_p - eta_t * vt
                    ft0_len2 = ft0.dot(ft0)
                    if ft0_len2 > cap * cap:
                        ft0 *= cap / ti.sqrt(ft0_len2)
                    dissipation -= 0.5 * (ft + ft0).dot(vt)
                    elastic += 0.5 * k_t * xi_new.dot(xi_new)
                return ft, xi_new, dissipation, elastic

        return MindlinDevice
