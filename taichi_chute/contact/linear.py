"""The linear spring-dashpot contact law: normal spring and dashpot, Coulomb-capped tangential
spring (the study's model; numbers in ``physics.build_tables``).

Written so that evaluating the pair (j, i) gives exactly the negated force and history of the
pair (i, j) in IEEE arithmetic (every term is antisymmetric under n -> -n, v_rel -> -v_rel,
xi -> -xi, given the same ``spin_sum`` operands in the same order), which is what lets the
engine evaluate every pair from both sides over a full neighbour list, without float atomics,
and still conserve momentum to round-off and keep the two history copies equal and opposite.
"""
from .._ti import field, real, ti
from ._tables import with_base_and_wall


@ti.func
def pair_force(dx, r, rsum, R_i, v_rel, spin_sum, m_eff, gamma_n, k_n, k_t, gamma_t, mu, xi, dt,
               friction: ti.template(), track_energy: ti.template(),
               tangential_damping: ti.template() = True, project: ti.template() = False):
    """Force and torque on i from a contact with j, the force's tangential part, the unit
    normal (j to i), the updated tangential spring, the dissipation rate
    m_eff gamma_n v_n^2 - F_t . v_t and the stored elastic energy.

    dx = x_i - x_j (minimum image), r = |dx| < rsum, v_rel = v_i - v_j,
    spin_sum = R_i w_i + R_j w_j, so the contact-point slip is v_rel - spin_sum x n.
    ``tangential_damping`` False compiles the gamma_t terms out (gamma_t = 0, the study's set).
    ``project``: LAMMPS gran/hooke/history's spring update (add the slip, then drop the normal
    component) instead of rotating the old spring keeping its length and adding the slip.
    """
    n = dx / r
    delta = rsum - r
    vn = v_rel.dot(n)
    # no clamp of an attractive damping force at the end of the contact: that keeps the
    # analytic restitution and contact time exact and matches LAMMPS gran/hooke
    fn = k_n * delta - m_eff * gamma_n * vn
    force = fn * n
    ft = ti.Vector([0.0, 0.0, 0.0])
    torque = ti.Vector([0.0, 0.0, 0.0])
    xi_new = ti.Vector([0.0, 0.0, 0.0])
    dissipation = 0.0
    elastic = 0.0
    if ti.static(track_energy):
        dissipation = m_eff * gamma_n * vn * vn
        elastic = 0.5 * k_n * delta * delta
    if ti.static(friction):
        vt = v_rel - vn * n - spin_sum.cross(n)
        xi_p = ti.Vector([0.0, 0.0, 0.0])
        if ti.static(project):
            xi_new = xi + vt * dt
            xi_new -= xi_new.dot(n) * n
            xi_p = xi - xi.dot(n) * n  # the old spring in the new plane (energy books only)
        else:
            # rotate the stored spring into the current tangent plane keeping its length
            xi_len2 = xi.dot(xi)
            xi_p = xi - xi.dot(n) * n
            xp_len2 = xi_p.dot(xi_p)
            if xp_len2 > 0.0:
                xi_p *= ti.sqrt(xi_len2 / xp_len2)
            xi_new = xi_p + vt * dt
        ft = -k_t * xi_new
        if ti.static(tangential_damping):
            ft -= m_eff * gamma_t * vt
        ft_len2 = ft.dot(ft)
        cap = mu * ti.abs(fn)
        if ft_len2 > cap * cap:
            ft *= cap / ti.sqrt(ft_len2)
            # the spring is reset to the length that produces the Coulomb force (sliding)
            if ti.static(tangential_damping):
                xi_new = -(ft + m_eff * gamma_t * vt) / k_t
            else:
                xi_new = -ft / k_t
        force += ft
        torque = (-R_i * n).cross(ft)
        if ti.static(track_energy):
            # power of the tangential force on the slip over the step: the midpoint of the
            # spring force before and after the step (the end value alone overcounts
            # 0.5 k_t |v_t dt|^2)
            ft0 = -k_t * xi_p
            if ti.static(tangential_damping):
                ft0 -= m_eff * gamma_t * vt
            ft0_len2 = ft0.dot(ft0)
            if ft0_len2 > cap * cap:
                ft0 *= cap / ti.sqrt(ft0_len2)
            dissipation -= 0.5 * (ft + ft0).dot(vt)
            if ti.static(project):
                # the spring energy the projection drops leaves the books as dissipated
                dissipation += 0.5 * k_t * (xi.dot(xi) - xi_p.dot(xi_p)) / dt
            elastic += 0.5 * k_t * xi_new.dot(xi_new)
    return force, torque, ft, n, xi_new, dissipation, elastic


@ti.data_oriented
class LinearLaw:
    """The linear law's parameters on the device: [S, S + 2] tables of m_eff and gamma_n
    (column S: a fixed base particle, column S + 1: the flat wall; both use the flowing
    particle's mass) and the scalars k_n, k_t, gamma_t, mu. Whether gamma_t > 0 is compiled in
    (``switches``): the study's set has none, and its terms cost every frictional contact."""

    name = "linear"
    #: components of per-contact history (the tangential spring) when friction is on
    history = 3

    @staticmethod
    def switches(t) -> dict:
        """The compile-time choices a tables object makes (a law without any returns {})."""
        return {"tangential_damping": bool(t.gamma_t != 0.0),
                "project": getattr(t, "tangential_history", "rotate") == "project"}

    def __init__(self, n_species: int, fb, tangential_damping: bool = True,
                 project: bool = False):
        S = n_species
        R = real()
        self.tangential_damping = bool(tangential_damping)
        self.project = bool(project)
        self.m_eff = field(R)
        self.gamma_n = field(R)
        fb.dense(ti.ij, (S, S + 2)).place(self.m_eff, self.gamma_n)
        self.k_n = field(R)
        self.k_t = field(R)
        self.gamma_t = field(R)
        self.mu = field(R)
        fb.place(self.k_n, self.k_t, self.gamma_t, self.mu)

    def load(self, t, base_radius: float):
        self.m_eff.from_numpy(with_base_and_wall(t.m_eff, t.mass, t.mass))
        self.gamma_n.from_numpy(with_base_and_wall(t.gamma_n, t.gamma_n_base, t.gamma_n_base))
        self.k_n[None] = t.k_n
        self.k_t[None] = t.k_t
        self.gamma_t[None] = t.gamma_t
        self.mu[None] = t.mu

    @ti.func
    def force(self, dx, r, rsum, R_i, v_rel, spin_sum, si, pj, xi, dt,
              friction: ti.template(), track_energy: ti.template()):
        """``pair_force`` with the pair's parameters; ``pj``: the partner's species, or S for a
        base particle, S + 1 for the flat wall."""
        return pair_force(dx, r, rsum, R_i, v_rel, spin_sum, self.m_eff[si, pj],
                          self.gamma_n[si, pj], self.k_n[None], self.k_t[None],
                          self.gamma_t[None], self.mu[None], xi, dt, friction, track_energy,
                          self.tangential_damping, self.project)
