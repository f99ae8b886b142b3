"""Rolling resistance, the spring-dashpot-slider (``[contact.rolling] model = "sds"``, LAMMPS
``rolling sds``; taichi_chute/contact/rolling.py): a sphere rolling on a flat base decelerates
as the model predicts, the energy books close, the history is kept the law's way, and a heap
stands steeper with more rolling friction."""
import math

import numpy as np
import pytest

from taichi_chute import physics
from taichi_chute.config import ConfigError, config_from_dict

K_N = 2e5


def _rolling_tables(mu_roll, k_roll=2e4, gamma_roll=0.0, mu=0.5):
    t = physics.build_tables([1.0], [1.0], K_N, gamma_n=50.0, mu=mu)
    t.rolling = {"model": "sds", "k_roll": k_roll, "gamma_roll": gamma_roll,
                 "mu_roll": mu_roll}
    return t


def test_sphere_rolling_on_a_flat_base_decelerates_at_five_sevenths_mu_roll_g(taichi_arch):
    """Rolling without slip, the slider sliding: I dw/dt = R F_t + M_r, m dv/dt = F_t,
    v = -R w and M_r = mu_roll m g R give dv/dt = -(5/7) mu_roll g, until the sphere stops."""
    from taichi_chute.engine import Engine
    mu_roll, g, v0, R = 0.1, 1.0, 0.5, 0.5
    t = _rolling_tables(mu_roll)
    e = Engine([[3.0, R - g / K_N, 3.0]], [0], t, 8.0, 8.0, physics.choose_dt(t),
               flat_base=True)
    e.set_state(velocities=[[v0, 0.0, 0.0]], omegas=[[0.0, 0.0, -v0 / R]])
    a = 5.0 / 7.0 * mu_roll * g
    t_stop = v0 / a
    times, speeds, slips = [], [], []
    chunk = max(1, int(0.05 * t_stop / e.dt_value))
    while e.step_count * e.dt_value < 1.3 * t_stop:
        e.step(chunk)
        s = e.get_state()
        times.append(e.step_count * e.dt_value)
        speeds.append(s["velocities"][0, 0])
        slips.append(s["velocities"][0, 0] + R * s["omegas"][0, 2])
    times, speeds = np.array(times), np.array(speeds)
    sliding = (times > 0.1 * t_stop) & (times < 0.8 * t_stop)
    slope = np.polyfit(times[sliding], speeds[sliding], 1)[0]
    assert slope == pytest.approx(-a, rel=0.01)
    # it stops, and stays stopped (the spring holds it: no creep)
    assert abs(speeds[-1]) < 0.01 * v0
    # the friction keeps it rolling without slip throughout
    assert np.abs(slips).max() < 0.01 * v0
    e.destroy()


def test_without_rolling_resistance_the_sphere_keeps_rolling(taichi_arch):
    from taichi_chute.engine import Engine
    t = _rolling_tables(0.0, k_roll=0.0)
    e = Engine([[3.0, 0.5 - 1.0 / K_N, 3.0]], [0], t, 8.0, 8.0, physics.choose_dt(t),
               flat_base=True)
    e.set_state(velocities=[[0.5, 0.0, 0.0]], omegas=[[0.0, 0.0, -1.0]])
    e.step(int(2.0 / e.dt_value))
    assert e.get_state()["velocities"][0, 0] == pytest.approx(0.5, rel=1e-6)
    e.destroy()


def test_the_rolling_spring_is_the_same_in_both_partners_rows(taichi_arch):
    """The law's history: the tangential spring flips with the normal (partner's copy
    negated), the rolling spring does not (the same); the full list keeps both copies so, bit
    for bit, and a saved state carries six components per contact."""
    from taichi_chute import Simulation
    from test_contact_law import _config
    cfg = _config({"rolling": {"model": "sds", "k_roll": 2e3, "mu_roll": 0.2}},
                  arch=taichi_arch["arch"])
    sim = Simulation(cfg)
    e = sim.engine
    assert e.law.history == 6 and e.law.history_signs == (-1, -1, -1, 1, 1, 1)
    e.step(5000)  # settled: most pairs in lasting contact
    st = e.get_state(history=True)
    nbr, count, xi = st["nbr_nbr"], st["nbr_count"], st["nbr_xi"]
    assert xi.shape[2] == 6
    checked = 0
    for i in range(e.n):
        for k in range(count[i]):
            j = nbr[i, k]
            if j >= e.n or j < i:
                continue
            m = list(nbr[j, :count[j]]).index(i)
            a, b = xi[i, k], xi[j, m]
            assert np.array_equal(b[:3], np.where(a[:3] == 0.0, 0.0, -a[:3]))
            assert np.array_equal(b[3:], a[3:])
            checked += bool(np.any(a[3:] != 0.0))
    assert checked > 10  # pairs in contact with a rolling spring
    sim.close()


def test_every_strategy_gets_the_same_rolling_torques(taichi_cpu):
    """A rolling torque is formed by the law for both partners: the one-thread and team paths,
    which add the partner's share from the lower row, agree with the full list, where each row
    forms its own."""
    if taichi_cpu["arch"] != "cpu":
        pytest.skip("the CPU backend's strategies")
    from test_contact_law import _config, strategies_agree
    out = strategies_agree(_config({"rolling": {"model": "sds", "k_roll": 2e3,
                                                "gamma_roll": 1.0, "mu_roll": 0.2}}))
    assert np.abs(out["scatter"]["torques"]).max() > 1e-3


def test_energy_books_close_with_rolling_resistance(taichi_cpu):
    from test_stability import check_run, settle_tilt_flow, small_config
    cfg = small_config(n=150)
    cfg.engine.arch = taichi_cpu["arch"]
    cfg.contact.rolling = {"model": "sds", "k_roll": 2e4, "gamma_roll": 2.0, "mu_roll": 0.1}
    sim, b0 = settle_tilt_flow(cfg, settle=1.0, flow=1.0)
    d, residual = check_run(sim, 150, b0)
    # the rolling resistance does dissipate: more than without it, on the same start
    cfg.contact.rolling = None
    sim2, b1 = settle_tilt_flow(cfg, settle=1.0, flow=1.0)
    d2, _ = check_run(sim2, 150, b1)
    assert d["dissipated"] > d2["dissipated"]
    sim.close()
    sim2.close()


def test_config_refuses_bad_rolling_tables():
    base = {"contact": {"rolling": {"model": "sds", "mu_roll": 0.1}}}
    cfg = config_from_dict(base)
    assert cfg.contact.rolling == {"model": "sds", "mu_roll": 0.1}
    for table, key in [({"mu_roll": 0.1}, "contact.rolling.model"),
                       ({"model": "spring"}, "contact.rolling.model"),
                       ({"model": "sds", "mu_rol": 0.1}, "contact.rolling.mu_rol"),
                       ({"model": "sds", "k_roll": -1.0}, "contact.rolling.k_roll"),
                       ({"model": "sds", "gamma_roll": "x"}, "contact.rolling.gamma_roll")]:
        with pytest.raises(ConfigError) as err:
            config_from_dict({"contact": {"rolling": table}})
        assert str(err.value).startswith(key + ":"), str(err.value)
    with pytest.raises(ConfigError, match="did you mean contact.rolling.mu_roll"):
        config_from_dict({"contact": {"rolling": {"model": "sds", "mu_rol": 0.1}}})


def test_the_rolling_spring_sets_the_time_step_when_it_is_the_fastest():
    from taichi_chute.config import Config, default_dt, pair_tables
    cfg = Config()
    plain = default_dt(cfg)
    cfg.contact.rolling = {"model": "sds", "k_roll": 1e3, "mu_roll": 0.1}
    assert default_dt(cfg) == plain  # a soft rolling spring is slower than the contact
    cfg.contact.rolling = {"model": "sds", "k_roll": 1e7, "mu_roll": 0.1}
    t = pair_tables(cfg)
    # the fastest is a light particle on the flat wall: R* = R_i = 1/2, 1/I_i = 1/(0.4 * 0.25)
    # = 10 (a light pair: R* = 1/4 on 1/I_i + 1/I_j = 20, half a sqrt(2) slower)
    omega = 0.5 * math.sqrt(1e7 * 10.0)
    assert default_dt(cfg) == pytest.approx(math.pi / omega / cfg.time.steps_per_contact,
                                            rel=1e-12)
    assert t.rolling["gamma_roll"] == 0.0  # defaults filled in


@pytest.mark.slow
def test_a_heap_stands_steeper_with_more_rolling_friction(taichi_cpu):
    """A ridge collapses in a periodic box; its flanks settle at an angle that rises with the
    rolling friction (Zhou et al. 1999: mu_roll ~ 0.1 adds ~10 degrees to a heap of spheres)."""
    if taichi_cpu["arch"] != "cpu":
        pytest.skip("17 M particle-steps: minutes on a CPU Vulkan driver; the law is the same")
    from taichi_chute.engine import Engine
    angles = {}
    rng = np.random.default_rng(5)
    box_x, box_z = 40.0, 4.0
    # a ridge of particles on a lattice, 8 d wide and 12 d high, centred in x
    xs = np.arange(-3.85, 4.0, 1.1)
    ys = np.arange(0.6, 12.0, 1.1)
    zs = np.arange(0.55, box_z - 0.5, 1.1)
    pos = np.array([[20.0 + x, y, z] for x in xs for y in ys for z in zs])
    pos += rng.uniform(-0.03, 0.03, pos.shape)
    for mu_roll in (0.0, 0.2):
        t = physics.build_tables([1.0], [1.0], 2e4, gamma_n=15.0, mu=0.5)
        t.rolling = {"model": "sds", "k_roll": 2e3, "gamma_roll": 1.0, "mu_roll": mu_roll}
        e = Engine(pos, np.zeros(len(pos), np.int32), t, box_x, box_z,
                   physics.choose_dt(t, steps_per_contact=20.0), flat_base=True, skin=0.3)
        e.step(int(25.0 / e.dt_value))
        s = e.get_state()
        # the heap at rest (without rolling resistance a sphere that left it rolls on along
        # the flat base for ever: the physics, not a failure to settle)
        speed = np.linalg.norm(s["velocities"], axis=1)
        assert np.percentile(speed, 90) < 0.02
        x, y = s["positions"][:, 0], s["positions"][:, 1]
        # height profile: the highest particle per 1 d column, on the flanks
        cols = np.floor(x).astype(int)
        top = {c: y[cols == c].max() for c in np.unique(cols)}
        c = np.array(sorted(top))
        h = np.array([top[k] for k in c])
        flank = (h > 0.25 * h.max()) & (h < 0.75 * h.max())
        left, right = flank & (c < 20), flank & (c >= 20)
        slopes = [abs(np.polyfit(c[m], h[m], 1)[0]) for m in (left, right) if m.sum() >= 2]
        angles[mu_roll] = math.degrees(math.atan(np.mean(slopes)))
        e.destroy()
    print("angle of repose (deg) by mu_roll:", angles)
    assert angles[0.2] > angles[0.0] + 5.0, angles


def test_a_state_with_rolling_springs_resumes_bit_for_bit(taichi_arch):
    """The checkpoint carries the law's six history components (and the wall's) and a
    re-sort moves them with the particles."""
    from taichi_chute import Simulation
    from test_contact_law import _config
    cfg = _config({"rolling": {"model": "sds", "k_roll": 2e3, "mu_roll": 0.2}}, base="flat",
                  arch=taichi_arch["arch"])
    cfg.engine.sort_interval = 100
    sim = Simulation(cfg)
    e = sim.engine
    e.step(1200)
    saved = e.get_state(history=True)
    assert saved["wall_xi"].shape[1] == 6 and np.any(saved["wall_xi"][:, 3:] != 0.0)
    e.step(400)
    ref = e.get_state(history=True)
    assert e.sorts > 0
    sim2 = Simulation(cfg)
    sim2.engine.restore(saved)
    sim2.engine.step(400)
    out = sim2.engine.get_state(history=True)
    for k in ("positions", "velocities", "omegas", "nbr_xi", "wall_xi"):
        assert np.array_equal(out[k], ref[k]), k
    sim.close()
    sim2.close()


#: a spinning light sphere (species 0) striking a heavy one (species 1) off-centre: positions,
#: velocities, spins
OBLIQUE_IMPACT = (np.array([[3.0, 5.0, 3.0], [3.0 + math.sqrt(1.0201 - 0.45 ** 2), 5.45, 3.0]]),
                  np.array([[1.0, 0.0, 0.0], [-1.0 / 3.0, 0.0, 0.0]]),
                  np.array([[0.0, 0.0, -4.0], [0.0, 0.0, 0.0]]))


def oblique_impact(t, steps=3000):
    """The state after ``OBLIQUE_IMPACT`` under tables ``t`` (no gravity, t_c/100), and dt."""
    from taichi_chute.engine import Engine
    x0, v0, w0 = OBLIQUE_IMPACT
    dt = physics.choose_dt(t, steps_per_contact=100)
    e = Engine(x0, [0, 1], t, 8.0, 8.0, dt, gravity=0.0)
    e.set_state(velocities=v0, omegas=w0)
    e.step(steps)
    state = e.get_state()
    e.destroy()
    return state, dt


def test_matches_lammps_rolling_sds(taichi_arch, tmp_path):
    """An oblique impact of a spinning light sphere on a heavy one, with rolling resistance,
    against LAMMPS ``pair granular hooke ... tangential linear_history ... damping
    mass_velocity rolling sds`` with the same numbers: rebound velocities and spins agree
    within 1 % of the impact speed, and the rolling resistance changed the spins by far more
    than that (the comparison sees it)."""
    from test_hertz_mindlin import _lammps

    run = _lammps()
    if run is None:
        pytest.skip("LAMMPS with GRANULAR and mpirun not installed")
    k_roll, gamma_roll, mu_roll = 2e4, 5.0, 0.3
    x0, v0, w0 = OBLIQUE_IMPACT
    out = {}
    for rolling in (True, False):
        t = physics.build_tables([1.0, 3.0], [1.0, 1.0], K_N, gamma_n=50.0, mu=0.5)
        t.rolling = ({"model": "sds", "k_roll": k_roll, "gamma_roll": gamma_roll,
                      "mu_roll": mu_roll} if rolling else None)
        out[rolling], dt = oblique_impact(t)
    ours = out[True]
    assert np.linalg.norm(ours["positions"][1] - ours["positions"][0]) > 1.0  # contact over
    # the rolling resistance matters here
    assert np.abs(ours["omegas"] - out[False]["omegas"]).max() * 0.5 > 0.05
    lines = ["pair_style granular",
             f"pair_coeff * * hooke {K_N!r} 50.0 tangential linear_history "
             f"{t.k_t!r} 0.0 0.5 damping mass_velocity rolling sds {k_roll!r} "
             f"{gamma_roll!r} {mu_roll!r}"]
    ref = run(None, x0, v0, w0, t.mass[[0, 1]], 8.0, 8.0, 0.0, 0, 0, 0, 0, 0, dt, 3000,
              cores=1, gravity=False, warmup_steps=0, workdir=tmp_path, pair_lines=lines)
    assert np.allclose(ours["velocities"], ref["velocities"], atol=0.01)
    assert np.allclose(ours["omegas"] * 0.5, ref["omegas"] * 0.5, atol=0.01)
