"""The Hertz-Mindlin contact law: Hertz normal force with Tsuji-form damping (a restitution
independent of impact speed), Mindlin no-slip tangential spring with the same Coulomb cap and
spring handling as the linear law (numbers and derivations in ``taichi_chute.hertz``).

Antisymmetric under swapping the two particles exactly as the linear law is (R*, m* and every
scalar are symmetric in the pair), so the engine's both-sides evaluation holds unchanged.
"""
from .._ti import field, real, ti
from ._tables import with_base_and_wall


@ti.func
def hertz_mindlin_force(dx, r, rsum, R_i, v_rel, spin_sum, m_eff, r_eff, k_hertz, k_mindlin,
                        alpha, x_t, mu, xi, dt, friction: ti.template(),
                        track_energy: ti.template()):
    """Same inputs and outputs as ``linear.pair_force``; r_eff = R_i R_j / (R_i + R_j)."""
    n = dx / r
    delta = rsum - r
    vn = v_rel.dot(n)
    a = ti.sqrt(r_eff * delta)  # contact radius
    stiffness = k_hertz * a     # F_el / delta
    f_el = stiffness * delta
    eta = alpha * ti.sqrt(m_eff * stiffness)
    # as for the linear law, no clamp of the (here vanishing, ~delta^(1/4)) attractive damping
    # force at the end of the contact
    fn = f_el - eta * vn
    force = fn * n
    ft = ti.Vector([0.0, 0.0, 0.0])
    torque = ti.Vector([0.0, 0.0, 0.0])
    xi_new = ti.Vector([0.0, 0.0, 0.0])
    dissipation = 0.0
    elastic = 0.0
    if ti.static(track_energy):
        dissipation = eta * vn * vn
        elastic = 0.4 * f_el * delta
    if ti.static(friction):
        vt = v_rel - vn * n - spin_sum.cross(n)
        xi_len2 = xi.dot(xi)
        xi_p = xi - xi.dot(n) * n
        xp_len2 = xi_p.dot(xi_p)
        if xp_len2 > 0.0:
            xi_p *= ti.sqrt(xi_len2 / xp_len2)
        xi_new = xi_p + vt * dt
        k_t = k_mindlin * a
        eta_t = x_t * eta
        ft = -k_t * xi_new - eta_t * vt
        ft_len2 = ft.dot(ft)
        cap = mu * ti.abs(fn)
        if ft_len2 > cap * cap:
            ft *= cap / ti.sqrt(ft_len2)
            if k_t > 0.0:
                xi_new = -(ft + eta_t * vt) / k_t
        force += ft
        torque = (-R_i * n).cross(ft)
        if ti.static(track_energy):
            # as the linear law; the Mindlin stiffness changes with the overlap, so the stored
            # tangential energy is 0.5 k_t(a) |xi|^2 at the current a (not a potential)
            ft0 = -k_t * xi_p - eta_t * vt
            ft0_len2 = ft0.dot(ft0)
            if ft0_len2 > cap * cap:
                ft0 *= cap / ti.sqrt(ft0_len2)
            dissipation -= 0.5 * (ft + ft0).dot(vt)
            elastic += 0.5 * k_t * xi_new.dot(xi_new)
    return force, torque, ft, n, xi_new, dissipation, elastic


@ti.data_oriented
class HertzMindlinLaw:
    """Parameters on the device: [S, S + 2] tables of m* and R* (column S: a fixed base
    particle, with the flowing particle's mass; column S + 1: the flat wall, R* = R_i) and the
    material scalars."""

    name = "hertz_mindlin"
    history = 3

    def __init__(self, n_species: int, fb):
        S = n_species
        R = real()
        self.m_eff = field(R)
        self.r_eff = field(R)
        fb.dense(ti.ij, (S, S + 2)).place(self.m_eff, self.r_eff)
        self.k_hertz = field(R)
        self.k_mindlin = field(R)
        self.alpha = field(R)
        self.x_t = field(R)
        self.mu = field(R)
        fb.place(self.k_hertz, self.k_mindlin, self.alpha, self.x_t, self.mu)

    def load(self, t, base_radius: float):
        radius = 0.5 * t.diameter
        r_base = radius * base_radius / (radius + base_radius)
        self.m_eff.from_numpy(with_base_and_wall(t.m_eff, t.mass, t.mass))
        self.r_eff.from_numpy(with_base_and_wall(t.r_eff, r_base, radius))
        self.k_hertz[None] = t.k_hertz
        self.k_mindlin[None] = t.k_mindlin
        self.alpha[None] = t.alpha
        self.x_t[None] = t.tangential_damping
        self.mu[None] = t.mu

    @ti.func
    def force(self, dx, r, rsum, R_i, v_rel, spin_sum, si, pj, xi, dt,
              friction: ti.template(), track_energy: ti.template()):
        return hertz_mindlin_force(dx, r, rsum, R_i, v_rel, spin_sum, self.m_eff[si, pj],
                                   self.r_eff[si, pj], self.k_hertz[None], self.k_mindlin[None],
                                   self.alpha[None], self.x_t[None], self.mu[None], xi, dt,
                                   friction, track_energy)
