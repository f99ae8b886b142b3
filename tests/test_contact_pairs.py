"""Per-species materials and per-pair coefficients (``[contact.materials.<name>]``,
``[[contact.pairs]]``, ``contact.mixing``; taichi_chute/contact/pairs.py): the pair tables they
give, the contacts they make (each pair its own friction and restitution, measured), the
refusals, and that a table of one value for every pair is the plain law bit for bit."""
import math

import numpy as np
import pytest

from taichi_chute import physics
from taichi_chute.config import ConfigError, config_from_dict, config_from_toml, pair_tables
from taichi_chute.config.toml_io import config_to_toml

SPECIES = [{"name": "light", "density": 1.0, "fraction": 0.5},
           {"name": "heavy", "density": 3.0, "fraction": 0.5}]


def _config(contact, species=SPECIES, **scene):
    return config_from_dict({"scene": dict(species=species, **scene), "contact": contact})


def _mu(contact, species=SPECIES):
    from taichi_chute.contact import describe
    return np.array(describe(pair_tables(_config(contact, species)))["coefficients"]["mu"])


# ---- the tables ----------------------------------------------------------------------------

@pytest.mark.parametrize("mixing, mix", [
    ("geometric", lambda a, b: math.sqrt(a * b)), ("arithmetic", lambda a, b: 0.5 * (a + b)),
    ("harmonic", lambda a, b: 2 * a * b / (a + b)), ("min", min), ("max", max)])
def test_a_pair_takes_the_mix_of_its_two_materials(mixing, mix):
    mu = _mu({"friction": 0.5, "mixing": mixing,
              "materials": {"heavy": {"friction": 0.3}, "base": {"friction": 0.8}}})
    own = {"light": 0.5, "heavy": 0.3, "base": 0.8}
    names = ["light", "heavy", "base", "base"]  # columns: species, base particle, flat wall
    for i, a in enumerate(["light", "heavy"]):
        for j, b in enumerate(names):
            assert mu[i, j] == pytest.approx(mix(own[a], own[b]), rel=1e-15), (a, b)


def test_pair_entries_override_the_mix_and_later_entries_win():
    mu = _mu({"friction": 0.5, "materials": {"heavy": {"friction": 0.3}},
              "pairs": [{"species": ["*", "base"], "friction": 0.9},
                        {"species": ["base", "heavy"], "friction": 0.7},
                        {"species": ["heavy", "light"], "friction": 0.1}]})
    assert mu[0, 0] == 0.5 and mu[1, 1] == 0.3
    assert mu[0, 1] == mu[1, 0] == 0.1
    assert list(mu[0, 2:]) == [0.9, 0.9] and list(mu[1, 2:]) == [0.7, 0.7]


def test_per_pair_restitution_sets_each_pairs_damping_and_the_time_step():
    from taichi_chute.contact import shortest_time_scale
    cfg = _config({"damping": "restitution", "restitution": 0.88,
                   "pairs": [{"species": ["light", "light"], "restitution": 0.98},
                             {"species": ["heavy", "base"], "restitution": 0.5}]})
    t = pair_tables(cfg)
    e = physics.restitution(t.k_n, t.m_eff, t.gamma_n)
    assert e[0, 0] == pytest.approx(0.98, rel=1e-12)
    assert e[0, 1] == pytest.approx(0.88, rel=1e-12) and e[1, 1] == pytest.approx(0.88)
    eb = physics.restitution(t.k_n, t.mass, t.gamma_n_base)
    assert eb == pytest.approx([0.88, 0.5], rel=1e-12)
    # the time step follows the shortest contact: the least damped, lightest pair
    tc = physics.contact_time(t.k_n, t.m_eff, t.gamma_n)
    assert shortest_time_scale(t) == pytest.approx(tc[0, 0], rel=1e-12)
    assert tc[0, 0] < physics.contact_time(t.k_n, 0.5, physics.gamma_from_restitution(
        0.88, t.k_n, 0.5))


def test_softening_applies_to_per_pair_damping_rates():
    """contact.softening keeps every pair's restitution, per-pair gamma_n included."""
    contact = {"pairs": [{"species": ["light", "heavy"], "gamma_n": 80.0}]}
    stiff = pair_tables(_config(contact))
    soft = pair_tables(_config(dict(contact, softening=10.0)))
    assert stiff.gamma_n[0, 1] == 80.0 and stiff.gamma_n[0, 0] == 50.0
    assert soft.gamma_n[0, 1] == pytest.approx(80.0 / math.sqrt(10.0), rel=1e-15)
    assert physics.restitution(soft.k_n, soft.m_eff, soft.gamma_n) == pytest.approx(
        physics.restitution(stiff.k_n, stiff.m_eff, stiff.gamma_n), rel=1e-12)


def test_hertz_mindlin_per_pair_restitution_and_rolling_coefficients():
    from taichi_chute.contact import describe, pair_rows
    cfg = _config({"model": "hertz_mindlin", "restitution": 0.88,
                   "rolling": {"model": "sds", "k_roll": 1e3, "mu_roll": 0.1},
                   "materials": {"base": {"mu_roll": 0.4, "restitution": 0.5}}})
    t = pair_tables(cfg)
    d = describe(t)["coefficients"]
    assert d["mu_roll"][0][:2] == [0.1, 0.1]
    assert d["mu_roll"][0][2] == pytest.approx(math.sqrt(0.04), rel=1e-15)
    rows = {r["pair"]: r for r in pair_rows(t, ["light", "heavy"])}
    assert rows["light-heavy"]["restitution"] == pytest.approx(0.88, rel=1e-9)
    assert rows["heavy-base"]["restitution"] == pytest.approx(math.sqrt(0.88 * 0.5), rel=1e-9)


def test_a_uniform_material_compiles_as_the_plain_law():
    from taichi_chute.contact import describe, uniform_coefficients
    plain = pair_tables(_config({"friction": 0.5}))
    same = pair_tables(_config({"friction": 0.5, "materials": {
        "light": {"friction": 0.5}, "heavy": {"friction": 0.5}, "base": {"friction": 0.5}}}))
    assert describe(plain) == describe(same)
    assert uniform_coefficients(plain, 0.5) == uniform_coefficients(same, 0.5)


def test_frictionless_materials_compile_without_friction_and_one_frictional_pair_with_it():
    from taichi_chute.contact import friction_on
    assert not friction_on(pair_tables(_config({"friction": 0.0})))
    assert friction_on(pair_tables(_config(
        {"friction": 0.0, "pairs": [{"species": ["heavy", "base"], "friction": 0.4}]})))
    assert not friction_on(pair_tables(_config(
        {"friction": 0.5, "pairs": [{"species": ["*", "*"], "friction": 0.0},
                                    {"species": ["*", "base"], "friction": 0.0}]})))


def test_materials_and_pairs_round_trip_through_toml():
    cfg = _config({"friction": 0.5, "mixing": "min", "materials": {"base": {"friction": 0.8}},
                   "pairs": [{"species": ["light", "heavy"], "friction": 0.2}]})
    text = config_to_toml(cfg)
    assert "[contact.materials.base]" in text and "[[contact.pairs]]" in text
    back = config_from_toml(text)
    assert back == cfg
    # without materials the mixing rule has no effect and is not written
    assert "mixing" not in config_to_toml(_config({"friction": 0.5}))


@pytest.mark.parametrize("contact, key, words", [
    ({"materials": {"heavyy": {"friction": 0.3}}}, "contact.materials.heavyy",
     "not a species"),
    ({"materials": {"heavy": {"frction": 0.3}}}, "contact.materials.heavy.frction",
     "did you mean 'friction'"),
    ({"materials": {"heavy": {"k_n": 1e5}}}, "contact.materials.heavy.k_n",
     "not a per-pair coefficient"),
    ({"pairs": [{"species": ["light", "x"], "friction": 1}]}, "contact.pairs[0].species",
     "'x' is not a species"),
    ({"pairs": [{"species": ["light"], "friction": 1}]}, "contact.pairs[0].species",
     "expected two names"),
    ({"pairs": [{"species": ["base", "base"], "friction": 1}]}, "contact.pairs[0].species",
     "does not touch itself"),
    ({"pairs": [{"species": ["light", "heavy"]}]}, "contact.pairs[0]", "sets no coefficient"),
    ({"pairs": [{"species": ["light", "heavy"], "friction": -0.1}]},
     "contact.pairs[0].friction", "allowed: >= 0"),
    ({"pairs": [{"species": ["light", "heavy"], "restitution": 0.5}]},
     "contact.pairs[0].restitution", "contact.damping = 'restitution'"),
    ({"damping": "restitution", "pairs": [{"species": ["light", "heavy"], "gamma_n": 9.0}]},
     "contact.pairs[0].gamma_n", "contact.damping = 'gamma'"),
    ({"damping": "restitution", "pairs": [{"species": ["light", "heavy"],
                                           "restitution": 1.5}]},
     "contact.pairs[0].restitution", "allowed: > 0 and <= 1"),
    ({"pairs": [{"species": ["heavy", "base"], "gamma_n": 5000.0}]}, "contact.pairs",
     "heavy-base overdamps"),
    ({"materials": {"heavy": {"mu_roll": 0.1}}}, "contact.materials.heavy.mu_roll",
     "not a per-pair coefficient"),
    ({"mixing": "mean"}, "contact.mixing", "allowed: geometric"),
])
def test_bad_materials_and_pairs_are_refused_naming_the_key(contact, key, words):
    with pytest.raises(ConfigError) as err:
        _config(dict({"friction": 0.5}, **contact))
    assert err.value.key == key
    assert words in str(err.value)


# ---- the contacts they make ------------------------------------------------------------------

def _sliding(tables, species, steps=None, v0=1.0, record=False):
    """Spheres of the given species launched sliding (no spin) on the flat frictional wall,
    far apart; returns (times, x velocities [T, N])."""
    from taichi_chute.engine import Engine
    K_N = tables.k_n
    n = len(species)
    pos = [[2.0 + 4.0 * k, 0.5 - tables.mass[s] / K_N, 3.0] for k, s in enumerate(species)]
    e = Engine(pos, list(species), tables, 4.0 * n + 4.0, 8.0, physics.choose_dt(tables),
               flat_base=True)
    e.set_state(velocities=[[v0, 0.0, 0.0]] * n, omegas=[[0.0, 0.0, 0.0]] * n)
    times, vx, states = [], [], []
    chunk = 20
    for _ in range(steps // chunk):
        e.step(chunk)
        s = e.get_state()
        times.append(e.step_count * e.dt_value)
        vx.append(s["velocities"][:, 0].copy())
        if record:
            states.append((s["positions"].copy(), s["velocities"].copy(), s["omegas"].copy()))
    e.destroy()
    return np.array(times), np.array(vx), states


def test_each_species_slides_on_the_base_at_its_own_friction(taichi_arch):
    """A sphere sliding without spin on a flat frictional base decelerates at mu g until it
    rolls, at t = 2 v0 / (7 mu g), with v = 5/7 v0 whatever mu: each species here with its own
    base friction (a [[contact.pairs]] entry and a material)."""
    cfg = _config({"friction": 0.5, "materials": {"heavy": {"friction": 0.2}},
                   "pairs": [{"species": ["light", "base"], "friction": 0.6}]},
                  base="flat")
    t = pair_tables(cfg)
    mu = {0: 0.6, 1: math.sqrt(0.2 * 0.5)}
    v0, g = 1.0, 1.0
    t_roll = {s: 2.0 * v0 / (7.0 * m * g) for s, m in mu.items()}
    steps = int(1.4 * max(t_roll.values()) / physics.choose_dt(t))
    times, vx, _ = _sliding(t, [0, 1], steps=steps, v0=v0)
    for s in (0, 1):
        sliding = (times > 0.1 * t_roll[s]) & (times < 0.9 * t_roll[s])
        slope = np.polyfit(times[sliding], vx[sliding, s], 1)[0]
        assert slope == pytest.approx(-mu[s] * g, rel=0.01), s
        assert vx[-1, s] == pytest.approx(5.0 / 7.0 * v0, rel=0.01), s


def test_a_uniform_material_runs_the_plain_law_bit_for_bit(taichi_arch):
    plain = pair_tables(_config({"friction": 0.5}, base="flat"))
    same = pair_tables(_config({"friction": 0.5, "mixing": "min",
                                "materials": {"light": {"friction": 0.5},
                                              "base": {"friction": 0.5}}}, base="flat"))
    _, _, a = _sliding(plain, [0, 1], steps=400, record=True)
    _, _, b = _sliding(same, [0, 1], steps=400, record=True)
    for sa, sb in zip(a, b):
        for x, y in zip(sa, sb):
            assert np.array_equal(x, y)


def test_each_pair_rebounds_with_its_own_restitution(taichi_arch):
    """Head-on collisions measured from the gap (as tests/test_engine_contact.py): the
    light-light, light-heavy and heavy-base pairs each with the restitution its entry gives."""
    from taichi_chute.engine import Engine
    from test_engine_contact import _collide
    cfg = _config({"damping": "restitution", "restitution": 0.88,
                   "materials": {"heavy": {"restitution": 0.7}},
                   "pairs": [{"species": ["light", "light"], "restitution": 0.95},
                             {"species": ["heavy", "base"], "restitution": 0.6}]})
    t = pair_tables(cfg)
    want = {(0, 0): 0.95, (0, 1): math.sqrt(0.88 * 0.7)}
    for (a, b), e_want in want.items():
        eng = Engine([[3.0, 5.0, 3.0], [4.5, 5.0, 3.0]], [a, b], t, 8.0, 8.0,
                     physics.choose_dt(t), gravity=0.0)
        x0 = np.array([[3.0, 5.0, 3.0], [4.1, 5.0, 3.0]])
        v0 = np.array([[1.0, 0.0, 0.0], [-t.mass[a] / t.mass[b], 0.0, 0.0]])
        e, _ = _collide(eng, x0, v0, None)
        eng.destroy()
        assert e == pytest.approx(e_want, rel=0.01), (a, b)
    eng = Engine([[3.0, 2.0, 3.0]], [1], t, 8.0, 8.0, physics.choose_dt(t),
                 base_positions=[[3.0, 0.0, 3.0]], gravity=0.0)
    e, _ = _collide(eng, np.array([[3.0, 1.1, 3.0]]), np.array([[0.0, -1.0, 0.0]]),
                    np.array([3.0, 0.0, 3.0]))
    eng.destroy()
    assert e == pytest.approx(0.6, rel=0.01)


def test_a_pair_friction_matches_lammps_pair_coeff_per_type_pair(taichi_arch, tmp_path):
    """An oblique impact of a spinning light sphere on a heavy one, with the light-heavy
    friction set by a [[contact.pairs]] entry, against LAMMPS with one ``pair_coeff`` per
    type pair: rebound velocities and spins within 1 % of the impact speed, and the pair's
    friction moved them by far more than that."""
    from test_hertz_mindlin import _lammps
    from test_rolling import OBLIQUE_IMPACT, oblique_impact

    run = _lammps()
    if run is None:
        pytest.skip("LAMMPS with GRANULAR and mpirun not installed")
    K_N = 2e5
    x0, v0, w0 = OBLIQUE_IMPACT
    out = {}
    for mu_pair in (0.15, None):
        contact = {"friction": 0.5}
        if mu_pair is not None:
            contact["pairs"] = [{"species": ["light", "heavy"], "friction": mu_pair}]
        t = pair_tables(_config(contact))
        out[mu_pair], dt = oblique_impact(t)
    ours = out[0.15]
    assert np.linalg.norm(ours["positions"][1] - ours["positions"][0]) > 1.0  # contact over
    assert np.abs(ours["omegas"] - out[None]["omegas"]).max() * 0.5 > 0.05

    def coeff(a, b, mu):
        return (f"pair_coeff {a} {b} hooke {K_N!r} 50.0 tangential linear_history "
                f"{t.k_t!r} 0.0 {mu!r} damping mass_velocity")
    # types 1 and 2 the species, 3 the (here empty) base
    lines = ["pair_style granular", "pair_coeff * * " + coeff(1, 1, 0.5).split(" ", 3)[3],
             coeff(1, 2, 0.15)]
    ref = run(None, x0, v0, w0, t.mass[[0, 1]], 8.0, 8.0, 0.0, 0, 0, 0, 0, 0, dt, 3000,
              cores=1, gravity=False, warmup_steps=0, workdir=tmp_path, pair_lines=lines,
              flow_types=[1, 2])
    assert np.allclose(ours["velocities"], ref["velocities"], atol=0.01)
    assert np.allclose(ours["omegas"] * 0.5, ref["omegas"] * 0.5, atol=0.01)
