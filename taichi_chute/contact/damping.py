"""Normal damping sub-models: the coefficient eta of the dashpot force -eta v_n.

Neither clamps the attractive damping force at the end of a contact: that keeps the analytic
restitution and contact time exact and matches LAMMPS (``gran/hooke``, ``damping tsuji``).
"""

from .base import Coefficient, SubModel, base_masses, pair_table, with_base_and_wall


class MassVelocity(SubModel):
    """eta = m_eff gamma_n (LAMMPS ``mass_velocity``): the linear law's dashpot, its gamma_n
    per pair either given or solved from a restitution (``taichi_chute.physics``)."""
    kind, name = "damping", "mass_velocity"
    pair_coefficients = (
        Coefficient("gamma_n", "normal damping rate: force -m_eff gamma_n v_n", 50.0, lo=0.0),
        Coefficient("restitution", "normal restitution of a head-on contact", 0.88, lo=0.0,
                    hi=1.0, lo_open=True),
    )
    pair_coefficient_convention = {"gamma_n": "gamma", "restitution": "restitution"}
    table_names = ("m_eff", "gamma_n")
    species_tables = ("m_eff", "gamma_n")

    @classmethod
    def tables(cls, t, base_radius):
        mb, mw = base_masses(t)
        return {"m_eff": with_base_and_wall(t.m_eff, mb, mw),
                "gamma_n": with_base_and_wall(t.gamma_n, t.gamma_n_base, t.gamma_n_base)}

    @staticmethod
    def device():
        from .._ti import ti

        @ti.data_oriented
        class MassVelocityDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def coefficient(self, stiffness, c):
                return c[self.i_m_eff] * c[self.i_gamma_n]

        return MassVelocityDevice


class Tsuji(SubModel):
    """eta = alpha sqrt(m* F_el / delta) (LAMMPS ``tsuji``): with a Hertz spring, a
    restitution independent of the impact speed (alpha from e: ``taichi_chute.hertz``)."""
    kind, name = "damping", "tsuji"
    pair_coefficients = (
        Coefficient("restitution", "normal restitution (any impact speed)", 0.88, lo=0.01,
                    hi=1.0),
    )
    table_names = ("m_eff", "alpha")
    species_tables = ("m_eff",)

    @classmethod
    def tables(cls, t, base_radius):
        mb, mw = base_masses(t)
        return {"m_eff": with_base_and_wall(t.m_eff, mb, mw),
                "alpha": pair_table(t, "alpha", t.alpha)}

    @staticmethod
    def device():
        from .._ti import ti

        @ti.data_oriented
        class TsujiDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def coefficient(self, stiffness, c):
                return c[self.i_alpha] * ti.sqrt(c[self.i_m_eff] * stiffness)

        return TsujiDevice
