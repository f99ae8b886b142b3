"""Binary contacts against the analytic linear spring-dashpot, and Coulomb friction."""
import numpy as np
import pytest

from taichi_chute import physics

K_N = 2e5


def _tables(ratio, damping, mu=0.5):
    return physics.build_tables([1.0, ratio], [1.0, 1.0], K_N, damping=damping, gamma_n=50.0,
                                e=0.8, mu=mu)


@pytest.fixture(scope="module")
def pair_engine(taichi_arch):
    from taichi_chute.engine import Engine
    t = _tables(1.0, "gamma")
    e = Engine([[3.0, 5.0, 3.0], [4.5, 5.0, 3.0]], [0, 1], t, 8.0, 8.0,
               physics.choose_dt(t), gravity=0.0)
    yield e
    e.destroy()


@pytest.fixture(scope="module")
def base_engine(taichi_arch):
    from taichi_chute.engine import Engine
    t = _tables(1.0, "gamma")
    e = Engine([[3.0, 2.0, 3.0]], [1], t, 8.0, 8.0, physics.choose_dt(t),
               base_positions=[[3.0, 0.0, 3.0]], gravity=0.0)
    yield e
    e.destroy()


def _collide(engine, x0, v0, partner_pos, max_steps=5000):
    """Run a head-on collision; return (restitution, contact time) measured from the gap."""
    engine.set_state(positions=x0, velocities=v0, omegas=np.zeros_like(x0))
    dt = engine.dt_value

    def gap_and_vn():
        s = engine.get_state()
        p = s["positions"]
        q = p[1] if partner_pos is None else partner_pos
        d = p[0] - q
        r = np.linalg.norm(d)
        vrel = s["velocities"][0] - (0 if partner_pos is None else 0) - (
            s["velocities"][1] if partner_pos is None else 0)
        return r - 1.0, vrel @ (d / r)

    g_prev, vn_in = gap_and_vn()
    t_in = t_out = None
    for k in range(1, max_steps):
        engine.step(1)
        g, vn = gap_and_vn()
        if t_in is None and g < 0 <= g_prev:
            t_in = (k - 1 + g_prev / (g_prev - g)) * dt
        if t_in is not None and g >= 0 > g_prev:
            t_out = (k - 1 + (-g_prev) / (g - g_prev)) * dt
            # velocities are constant once separated: take them one step later
            engine.step(1)
            _, vn_out = gap_and_vn()
            return -vn_out / vn_in, t_out - t_in
        g_prev = g
    raise AssertionError("no complete contact")


@pytest.mark.parametrize("damping", ["gamma", "restitution"])
@pytest.mark.parametrize("ratio", [1.0, 3.0, 10.0])
def test_free_pair_collision(pair_engine, ratio, damping):
    t = _tables(ratio, damping)
    pair_engine.set_tables(t)
    pair_engine.set_dt(physics.choose_dt(t))
    x0 = np.array([[3.0, 5.0, 3.0], [4.1, 5.0, 3.0]])
    v0 = np.array([[1.0, 0.0, 0.0], [-1.0 / ratio, 0.0, 0.0]])
    e, tc = _collide(pair_engine, x0, v0, None)
    e_exact = physics.restitution(K_N, t.m_eff[0, 1], t.gamma_n[0, 1])
    tc_exact = physics.contact_time(K_N, t.m_eff[0, 1], t.gamma_n[0, 1])
    assert e == pytest.approx(e_exact, rel=0.01)
    assert tc == pytest.approx(tc_exact, rel=0.01)
    if damping == "restitution":
        assert e == pytest.approx(0.8, rel=0.01)


@pytest.mark.parametrize("damping", ["gamma", "restitution"])
@pytest.mark.parametrize("ratio", [1.0, 3.0, 10.0])
def test_collision_with_fixed_base_particle(base_engine, ratio, damping):
    # species 1 carries the mass ratio; a base contact uses m_eff = m_i
    t = _tables(ratio, damping)
    base_engine.set_tables(t)
    base_engine.set_dt(physics.choose_dt(t))
    x0 = np.array([[3.0, 1.1, 3.0]])
    v0 = np.array([[0.0, -1.0, 0.0]])
    e, tc = _collide(base_engine, x0, v0, np.array([3.0, 0.0, 3.0]))
    m = t.mass[1]
    assert m == pytest.approx(ratio)
    assert e == pytest.approx(physics.restitution(K_N, m, t.gamma_n_base[1]), rel=0.01)
    assert tc == pytest.approx(physics.contact_time(K_N, m, t.gamma_n_base[1]), rel=0.01)


def test_constant_gamma_restitution_falls_with_mass():
    # docs/physics.md: e = 0.883 light-light, 0.806 heavy-heavy at rho = 3, 0.673 at rho = 10
    t3 = _tables(3.0, "gamma")
    t10 = _tables(10.0, "gamma")
    e3 = physics.restitution(K_N, t3.m_eff, t3.gamma_n)
    assert e3[0, 0] == pytest.approx(0.883, abs=5e-4)
    assert e3[1, 1] == pytest.approx(0.806, abs=5e-4)
    assert physics.restitution(K_N, t10.m_eff, t10.gamma_n)[1, 1] == pytest.approx(0.673, abs=5e-4)


def test_dt_refused_with_limit():
    t = _tables(3.0, "gamma")
    tc = physics.shortest_contact_time(t)
    assert physics.choose_dt(t) == pytest.approx(tc / 50)
    with pytest.raises(ValueError, match=r"t_c=.*dt must be <="):
        physics.choose_dt(t, dt=tc / 5)
    with pytest.raises(ValueError, match="steps_per_contact"):
        physics.choose_dt(t, steps_per_contact=3)
    # the lightest pair sets dt even at rho = 100
    t100 = _tables(100.0, "gamma")
    assert physics.shortest_contact_time(t100) == pytest.approx(
        physics.contact_time(K_N, 0.5, 50.0))


@pytest.fixture(scope="module")
def wall_engine(taichi_arch):
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0], [1.0], K_N, gamma_n=50.0, mu=0.5)
    e = Engine([[3.0, 0.5, 3.0]], [0], t, 8.0, 8.0, physics.choose_dt(t), flat_base=True)
    yield e
    e.destroy()


@pytest.mark.slow
def test_sliding_sphere_reaches_rolling_at_five_sevenths(wall_engine):
    e = wall_engine
    g = 1.0
    y_eq = 0.5 - g / K_N  # resting overlap m g / k_n
    v0 = 1.0
    e.set_state(positions=[[3.0, y_eq, 3.0]], velocities=[[v0, 0.0, 0.0]],
                omegas=[[0.0, 0.0, 0.0]])
    mu = 0.5
    worst = 0.0
    slip = []
    # sliding decelerates at mu g: rolling after t = 2 v0 / (7 mu g)
    n = int(1.5 * 2 * v0 / (7 * mu * g) / e.dt_value)
    for _ in range(n):
        e.step(1)
        s = e.get_state(history=True)
        f = s["forces"][0] - np.array([0.0, -g, 0.0])  # contact force only
        fn, ft = f[1], np.hypot(f[0], f[2])
        worst = max(worst, ft - mu * abs(fn))
        slip.append(s["velocities"][0, 0] + 0.5 * s["omegas"][0, 2])
    s = e.get_state()
    assert worst <= 1e-9 * g
    assert s["velocities"][0, 0] == pytest.approx(5.0 / 7.0 * v0, rel=0.02)
    # rolling without slip at the end: v_x = -R w_z
    assert abs(slip[-1]) < 0.02 * v0
    assert abs(slip[0]) > 0.9 * v0


def test_coulomb_cap_oblique_impact_on_base_particle(base_engine):
    t = _tables(1.0, "gamma")
    base_engine.set_tables(t)
    base_engine.set_dt(physics.choose_dt(t))
    base_engine.set_state(positions=[[3.2, 1.0, 3.0]], velocities=[[1.0, -2.0, 0.3]],
                          omegas=[[0.0, 3.0, -4.0]])
    mu = t.mu
    worst, touched = -np.inf, 0
    for _ in range(400):
        base_engine.step(1)
        s = base_engine.get_state(history=True)
        d = s["positions"][0] - np.array([3.0, 0.0, 3.0])
        r = np.linalg.norm(d)
        f = s["forces"][0]
        if r < 1.0:
            touched += 1
            nvec = d / r
            fn = f @ nvec
            ft = np.linalg.norm(f - fn * nvec)
            worst = max(worst, ft - mu * abs(fn))
    assert touched > 10
    assert worst <= 1e-9 * K_N
