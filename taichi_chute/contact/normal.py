"""Normal sub-models: the elastic normal force of an overlap delta (LAMMPS ``hooke``, ``hertz``).

The device half returns the elastic force, the stiffness F_el / delta (which the damping and a
Mindlin tangential spring scale with) and the contact radius a (0 where the model has none).
"""

from .base import SubModel, uniform, with_base_and_wall


class Hooke(SubModel):
    """F_el = k_n delta (the study's spring; numbers in ``taichi_chute.physics``)."""
    kind, name = "normal", "hooke"
    table_names = ("k_n",)

    @classmethod
    def tables(cls, t, base_radius):
        return {"k_n": uniform(t, t.k_n)}

    @classmethod
    def time_scale(cls, t, base_radius):
        # the damped contact time of the lightest pair (physics.PairTables: the damping
        # sub-model's numbers enter)
        return t.shortest_contact_time(True)

    @classmethod
    def head_on(cls, t, base_radius):
        """Restitution and duration of a head-on contact of every pair with the law's dashpot
        ([S, S + 2]; the base and the wall both count the flowing particle's mass)."""
        m = with_base_and_wall(t.m_eff, t.mass, t.mass)
        g = with_base_and_wall(t.gamma_n, t.gamma_n_base, t.gamma_n_base)
        e, tc = t.head_on(m, g)
        return {"restitution": e, "contact_time": tc}

    @staticmethod
    def device():
        from .._ti import ti

        @ti.data_oriented
        class HookeDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def force(self, delta, c):
                k = c[self.i_k_n]
                return k * delta, k, 0.0

            @ti.func
            def elastic_energy(self, delta, f_el, stiffness):
                return 0.5 * stiffness * delta * delta

        return HookeDevice


class Hertz(SubModel):
    """F_el = k_hertz sqrt(R*) delta^(3/2) (numbers and derivations in ``taichi_chute.hertz``):
    the stiffness k_hertz a grows with the contact radius a = sqrt(R* delta)."""
    kind, name = "normal", "hertz"
    table_names = ("r_eff", "k_hertz")
    species_tables = ("r_eff",)

    @classmethod
    def tables(cls, t, base_radius):
        radius = 0.5 * t.diameter
        r_base = radius * base_radius / (radius + base_radius)
        return {"r_eff": with_base_and_wall(t.r_eff, r_base, radius),
                "k_hertz": uniform(t, t.k_hertz)}

    @classmethod
    def time_scale(cls, t, base_radius):
        return t.shortest_contact_time(True)

    @classmethod
    def head_on(cls, t, base_radius):
        """Restitution and duration (at the tables' impact speed) of a head-on contact of
        every pair with Tsuji's damping ([S, S + 2]; the wall R* = R_i)."""
        pair, base = t.pair_alpha()
        alpha = with_base_and_wall(pair, base, base)
        radius = 0.5 * t.diameter
        m = with_base_and_wall(t.m_eff, t.mass, t.mass)
        r = with_base_and_wall(t.r_eff, radius * base_radius / (radius + base_radius), radius)
        return {"restitution": t.restitution_of(alpha),
                "contact_time": t.contact_time(m, r, alpha=alpha)}

    @staticmethod
    def device():
        from .._ti import ti

        @ti.data_oriented
        class HertzDevice:
            def __init__(self, index, switches):
                for name, k in index.items():  # where each coefficient is in c
                    setattr(self, "i_" + name, k)

            @ti.func
            def force(self, delta, c):
                a = ti.sqrt(c[self.i_r_eff] * delta)  # contact radius
                stiffness = c[self.i_k_hertz] * a     # F_el / delta
                return stiffness * delta, stiffness, a

            @ti.func
            def elastic_energy(self, delta, f_el, stiffness):
                return 0.4 * f_el * delta

        return HertzDevice
