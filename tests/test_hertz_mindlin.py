"""Hertz-Mindlin contacts (``contact.model = "hertz_mindlin"``) against the analytic Hertz
contact time and the model's own restitution, and the config plumbing of the contact-model plug.
"""
import math

import numpy as np
import pytest

from taichi_chute import hertz, physics
from taichi_chute.config import Config, ConfigError, config_from_dict, config_to_toml

from test_engine_contact import _collide

E_MOD = 1.0e7


def _tables(ratio=1.0, e=0.88, mu=0.5, x_t=1.0, v=1.0):
    return hertz.build_tables([1.0, ratio], [1.0, 1.0], E_MOD, 0.3, e, x_t, mu,
                              impact_velocity=v)


# ---- numbers (no Taichi) --------------------------------------------------------------------

@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.7, 0.88, 0.95, 0.99])
def test_damping_gives_back_the_restitution(e):
    # the closed form against a direct integration of the scaled contact
    alpha = hertz.damping_for_restitution(e)
    assert hertz.restitution_of_damping(alpha) == pytest.approx(e, rel=1e-12)
    assert hertz.integrated_restitution(alpha) == pytest.approx(e, rel=1e-7)


@pytest.mark.parametrize("e", [0.5, 0.7, 0.88, 0.95])
def test_damping_is_tsujis_form(e):
    # Tsuji et al. (1992) fitted alpha(e) for F_d = alpha sqrt(m* F_el/delta) v_n (polynomial
    # of Marshall 2009 eq. 53, times sqrt 2 for the effective-mass convention); the exact
    # relation must land on the fit
    poly = (1.2728 - 4.2783 * e + 11.087 * e ** 2 - 22.348 * e ** 3 + 27.467 * e ** 4
            - 18.022 * e ** 5 + 4.8218 * e ** 6) * math.sqrt(2.0)
    assert hertz.damping_for_restitution(e) == pytest.approx(poly, rel=0.03)


def test_undamped_contact_time_is_hertz():
    K, m, v = 3.7e6, 0.75, 0.8
    tc = hertz.contact_time(K, m, 0.0, v)
    # the textbook form 2.87 (m*^2 / (R* E*^2 v))^(1/5) with K = 4/3 E* sqrt(R*)
    r_eff = 0.25
    e_star = K / (4.0 / 3.0 * math.sqrt(r_eff))
    assert tc == pytest.approx(hertz.undamped_contact_time(K, m, v), rel=1e-8)
    assert tc == pytest.approx(2.868 * (m * m / (r_eff * e_star ** 2 * v)) ** 0.2, rel=1e-3)
    # slower impacts last longer, t_c ~ v^(-1/5)
    assert hertz.contact_time(K, m, 0.1, v / 32.0) / hertz.contact_time(K, m, 0.1, v) == \
        pytest.approx(2.0, rel=1e-9)


def test_softening_keeps_restitution_and_stretches_contacts():
    t1 = hertz.build_tables([1.0, 3.0], [1.0, 1.0], E_MOD, 0.3, 0.88, softening=1.0)
    t10 = hertz.build_tables([1.0, 3.0], [1.0, 1.0], E_MOD, 0.3, 0.88, softening=10.0)
    assert t10.alpha == t1.alpha
    assert t10.shortest_contact_time() / t1.shortest_contact_time() == pytest.approx(
        10.0 ** 0.4, rel=1e-12)


# ---- config ---------------------------------------------------------------------------------

def _cfg(**contact):
    d = {"contact": {"model": "hertz_mindlin", **contact}}
    return config_from_dict(d)


def test_config_selects_the_model_and_writes_only_its_keys():
    cfg = _cfg(youngs_modulus=2e6, restitution=0.8)
    from taichi_chute.config import pair_tables
    tables = physics_tables = pair_tables(cfg)
    assert tables.model == "hertz_mindlin" and tables.restitution == pytest.approx(0.8)
    assert physics.shortest_contact_time(physics_tables) == pytest.approx(
        tables.shortest_contact_time())
    text = config_to_toml(cfg)
    for key in ("k_n", "gamma_n", "gamma_t", "damping"):
        assert f"\n{key} =" not in text
    for key in ("youngs_modulus", "poisson_ratio", "restitution", "tangential_damping"):
        assert f"\n{key} =" in text
    # and the linear model's files leave the Hertz material out
    lin = config_to_toml(Config())
    assert "youngs_modulus" not in lin and "poisson_ratio" not in lin and "\nk_n =" in lin


def test_linear_keys_warn_under_hertz():
    with pytest.warns(UserWarning, match="contact.k_n .* no effect with contact.model"):
        _cfg(k_n=1e5)


@pytest.mark.parametrize("key,value", [("poisson_ratio", 0.5), ("poisson_ratio", -1.0),
                                       ("youngs_modulus", 0.0), ("restitution", 0.0),
                                       ("impact_velocity", 0.0), ("tangential_damping", -1.0),
                                       ("model", "hertz")])
def test_bad_hertz_input_names_the_key(key, value):
    with pytest.raises(ConfigError, match=f"contact.{key}"):
        _cfg(**{key: value})


def test_dry_run_rows():
    from taichi_chute.resources import resolve
    cfg = _cfg(restitution=0.9)
    out = resolve(cfg)
    assert out["model"] == "hertz_mindlin"
    pairs = {p["pair"]: p for p in out["pairs"]}
    assert set(pairs) == {"light-light", "light-heavy", "heavy-heavy", "light-base",
                          "heavy-base"}
    assert all(p["restitution"] == pytest.approx(0.9) for p in pairs.values())
    assert pairs["light-light"]["contact_time"] < pairs["heavy-heavy"]["contact_time"]
    # the contact rule on the shortest contact, then lowered to a whole number of steps per
    # sample interval (the Dataset's times are then the requested ones)
    rule = pairs["light-light"]["contact_time"] / cfg.time.steps_per_contact
    assert out["dt_contact_rule"] == pytest.approx(rule)
    steps = cfg.sampling.sample_interval / out["dt"]
    assert steps == pytest.approx(round(steps), abs=1e-9)
    assert rule * (1 - 1 / steps) <= out["dt"] <= rule


# ---- engine ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pair_engine(taichi_arch):
    from taichi_chute.engine import Engine
    t = _tables()
    e = Engine([[3.0, 5.0, 3.0], [4.5, 5.0, 3.0]], [0, 1], t, 8.0, 8.0,
               physics.choose_dt(t), gravity=0.0)
    yield e
    e.destroy()


@pytest.mark.parametrize("ratio,e_req,speed", [(1.0, 0.88, 1.0), (3.0, 0.88, 0.2),
                                               (3.0, 0.88, 3.0), (10.0, 0.6, 1.0),
                                               (3.0, 1.0, 1.0)])
def test_free_pair_collision(pair_engine, ratio, e_req, speed):
    t = _tables(ratio, e_req, v=speed)
    pair_engine.set_tables(t)
    pair_engine.set_dt(physics.choose_dt(t, steps_per_contact=100))
    x0 = np.array([[3.0, 5.0, 3.0], [4.05, 5.0, 3.0]])
    v0 = np.array([[speed, 0.0, 0.0], [-speed / ratio, 0.0, 0.0]])
    e, tc = _collide(pair_engine, x0, v0, None, max_steps=20000)
    closing = speed * (1.0 + 1.0 / ratio)
    m, r = t.m_eff[0, 1], t.r_eff[0, 1]
    assert e == pytest.approx(e_req, rel=0.01)
    assert tc == pytest.approx(float(t.contact_time(m, r, closing)), rel=0.01)
    if e_req == 1.0:
        assert tc == pytest.approx(float(hertz.undamped_contact_time(
            t.k_hertz * math.sqrt(r), m, closing)), rel=0.01)


@pytest.fixture(scope="module")
def base_engine(taichi_arch):
    from taichi_chute.engine import Engine
    t = _tables()
    e = Engine([[3.0, 2.0, 3.0]], [1], t, 8.0, 8.0, physics.choose_dt(t),
               base_positions=[[3.0, 0.0, 3.0]], gravity=0.0)
    yield e
    e.destroy()


@pytest.mark.parametrize("ratio", [1.0, 3.0])
def test_collision_with_fixed_base_particle(base_engine, ratio):
    t = _tables(ratio)
    base_engine.set_tables(t)
    base_engine.set_dt(physics.choose_dt(t, steps_per_contact=100))
    e, tc = _collide(base_engine, np.array([[3.0, 1.05, 3.0]]), np.array([[0.0, -1.0, 0.0]]),
                     np.array([3.0, 0.0, 3.0]), max_steps=20000)
    assert e == pytest.approx(0.88, rel=0.01)
    # a base contact uses the flowing particle's mass and R* of the two unit spheres
    assert tc == pytest.approx(float(t.contact_time(t.mass[1], t.base_r_eff()[1], 1.0)),
                               rel=0.01)


def test_model_is_compiled_in(pair_engine):
    with pytest.raises(ValueError, match="contact model is compiled in"):
        pair_engine.set_tables(physics.build_tables([1.0, 1.0], [1.0, 1.0], 2e5))


def test_oblique_sliding_impact(pair_engine):
    """A glancing impact that slides throughout: linear and angular momentum are conserved and
    the tangential impulse is mu times the normal one (the Coulomb cap holds at every step)."""
    mu = 0.1
    t = _tables(3.0, mu=mu)
    pair_engine.set_tables(t)
    pair_engine.set_dt(physics.choose_dt(t, steps_per_contact=100))
    m = t.mass
    inertia = 0.4 * m * 0.25
    x0 = np.array([[3.0, 5.0, 3.0], [3.62, 5.8, 3.0]])
    v0 = np.array([[1.0, 0.0, 0.0], [-1.0 / 3.0, 0.0, 0.0]])
    pair_engine.set_state(positions=x0, velocities=v0, omegas=np.zeros((2, 3)))
    pair_engine.step(4000)
    s = pair_engine.get_state()
    x, v, w = s["positions"], s["velocities"], s["omegas"]
    assert np.linalg.norm(x[1] - x[0]) > 1.0  # separated again
    assert np.allclose(m @ v, m @ v0, atol=1e-12)

    def ang(x, v, w):
        return (m[:, None] * np.cross(x, v)).sum(0) + (inertia[:, None] * w).sum(0)
    # conserved up to the lever-arm convention: the torque uses R_i, not the contact point at
    # R_i - delta/2, which leaves -delta n x F_t per contact (delta/R ~ 1e-3 here)
    assert np.allclose(ang(x, v, w), ang(x0, v0, 0 * w), atol=1e-3 * 0.8)
    j = m[0] * (v[0] - v0[0])          # impulse on particle 0
    jt = inertia[0] * np.linalg.norm(w[0]) / 0.5  # its tangential part, from the spin
    jn = math.sqrt(j @ j - jt * jt)
    assert jt == pytest.approx(mu * jn, rel=0.02)


@pytest.mark.slow
def test_hertz_chute_runs(make_config):
    """A small chute with the Hertz-Mindlin law: settles, flows, stays finite and above the
    base, with every contact set up through the config."""
    from taichi_chute import Simulation
    cfg = make_config()
    cfg.contact.model = "hertz_mindlin"
    cfg.contact.softening = 10.0
    cfg.time.steps_per_contact = 20.0
    cfg.scene.n_particles = 200
    cfg.scene.box_x = cfg.scene.box_z = 5.0
    cfg.scene.theta = 25.0
    cfg.time.settle_time = 3.0
    sim = Simulation(cfg)
    sim.settle()
    sim.tilt()
    sim.advance(2.0)
    s = sim.state()
    assert np.isfinite(s["positions"]).all()
    assert s["velocities"][:, 0].mean() > 0.05  # flowing downhill
    h = sim.engine.health()
    assert h["below_base"] is None and h["max_overlap"] < 0.05
    sim.engine.destroy()


# ---- against LAMMPS pair granular (where installed) -----------------------------------------

def _lammps():
    try:
        import lammps  # noqa: F401
    except ImportError:
        return None
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.lammps_peer import lammps_available, run_lammps_chute
    return run_lammps_chute if lammps_available() else None


@pytest.mark.parametrize("mu,offset", [(0.5, 0.0), (0.5, 0.45), (0.1, 0.8)])
def test_matches_lammps_hertz_mindlin(pair_engine, tmp_path, mu, offset):
    """Head-on and oblique impacts (sticking then rolling at mu 0.5, sliding at 0.1) of a light
    and a heavy sphere against LAMMPS ``pair granular hertz ... tangential mindlin ... damping
    coeff_restitution`` with the same numbers: rebound velocities and spins agree within 1 % of
    the impact speed. (``damping tsuji`` maps e to alpha by a polynomial; LAMMPS 2025.7 gives
    e = 0.914 with it for a requested 0.88, later versions add the missing sqrt 2 factor.)"""
    run = _lammps()
    if run is None:
        pytest.skip("LAMMPS with GRANULAR and mpirun not installed")
    e_req = 0.88
    t = _tables(3.0, e=e_req, mu=mu)
    dt = physics.choose_dt(t, steps_per_contact=100)
    pair_engine.set_tables(t)
    pair_engine.set_dt(dt)
    x0 = np.array([[3.0, 5.0, 3.0], [3.0 + math.sqrt(1.0201 - offset ** 2), 5.0 + offset, 3.0]])
    v0 = np.array([[1.0, 0.0, 0.0], [-1.0 / 3.0, 0.0, 0.0]])
    n_steps = 3000
    pair_engine.set_state(positions=x0, velocities=v0, omegas=np.zeros((2, 3)))
    pair_engine.step(n_steps)
    ours = pair_engine.get_state()
    lines = ["pair_style granular",
             f"pair_coeff * * hertz {t.k_hertz!r} {e_req!r} tangential mindlin "
             f"{t.k_mindlin!r} {t.tangential_damping!r} {mu!r} damping coeff_restitution"]
    ref = run(None, x0, v0, None, t.mass[[0, 1]], 8.0, 8.0, 0.0, 0, 0, 0, 0, 0, dt, n_steps,
              cores=1, gravity=False, warmup_steps=0, workdir=tmp_path, pair_lines=lines)
    assert np.linalg.norm(ours["positions"][1] - ours["positions"][0]) > 1.0  # contact over
    assert np.allclose(ours["velocities"], ref["velocities"], atol=0.01)
    assert np.allclose(ours["omegas"] * 0.5, ref["omegas"] * 0.5, atol=0.01)
    if offset == 0.0:
        e = -(ref["velocities"][0, 0] - ref["velocities"][1, 0]) / (4.0 / 3.0)
        assert e == pytest.approx(e_req, rel=0.01)
