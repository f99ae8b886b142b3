"""Softening keeps the material: measured collisions of every pair, base contacts included.

``contact.softening`` s divides k_n, k_t by s and gamma_n, gamma_t by sqrt(s). For a linear
spring-dashpot that is an exact rescaling of time by sqrt(s), so every collision outcome
(restitution, the tangential rebound and spin of an oblique frictional impact) must be the stiff
set's, and every contact must last sqrt(s) times longer. Lowering k_n alone must not be.
"""
import numpy as np
import pytest

from taichi_chute import physics
from taichi_chute.config import load_config, pair_tables

RHO = 3.0
K_N = 2e5
BOX = 8.0
# (name, flowing particles' species, partner: species index or "base") for every pair of a
# rho = 3 binary mixture; each collision has its own corner of the box, far from the others
PAIRS = [("light-light", 0, 0), ("light-heavy", 0, 1), ("heavy-heavy", 1, 1),
         ("light-base", 0, "base"), ("heavy-base", 1, "base")]


def _tables(softening=1.0, k_n=K_N, gamma_t=10.0):
    return physics.build_tables([1.0, RHO], [1.0, 1.0], k_n, gamma_n=50.0, gamma_t=gamma_t,
                                mu=0.5, softening=softening)


def _layout(vt=0.4):
    """Positions, species, velocities, base positions and the contact list."""
    pos, spec, vel, base, contacts = [], [], [], [], []
    # oblique impacts (normal 1.0, tangential 0.4 by default) so that friction, the tangential
    # spring and its damping all act; relative velocity the same for every pair
    vn = 1.0
    for k, (name, si, sj) in enumerate(PAIRS):
        z = 0.8 + 1.6 * k
        if sj == "base":
            base.append([6.0, 0.0, z])
            pos.append([6.0, 1.05, z])
            spec.append(si)
            vel.append([vt, -vn, 0.0])
            contacts.append((name, len(pos) - 1, ("base", len(base) - 1)))
        else:
            pos += [[1.0, 5.0, z], [2.1, 5.0, z]]
            spec += [si, sj]
            # equal and opposite momenta: the pair's centre of mass stays put
            mi, mj = (1.0, RHO)[si], (1.0, RHO)[sj]
            w = mj / (mi + mj)
            vel += [[w * vn, w * vt, 0.0], [-(1 - w) * vn, -(1 - w) * vt, 0.0]]
            contacts.append((name, len(pos) - 2, len(pos) - 1))
    return (np.array(pos), np.array(spec), np.array(vel), np.array(base), contacts)


@pytest.fixture(scope="module")
def engine(taichi_cpu):
    from taichi_chute.engine import Engine
    pos, spec, vel, base, _ = _layout()
    t = _tables()
    e = Engine(pos, spec, t, BOX, BOX, physics.choose_dt(t), base_positions=base, gravity=0.0)
    yield e
    e.destroy()


def _collide(engine, t, steps_per_contact, vt=0.4):
    """Every pair's (restitution, contact time, tangential rebound, spin) from one run."""
    pos, spec, vel, base, contacts = _layout(vt)
    engine.set_tables(t)
    dt = physics.choose_dt(t, steps_per_contact=steps_per_contact)
    engine.set_dt(dt)
    engine.set_state(positions=pos, velocities=vel, omegas=np.zeros_like(pos))

    def relative(s, i, j):
        p, v = s["positions"], s["velocities"]
        if isinstance(j, tuple):
            d, vr = p[i] - base[j[1]], v[i]
        else:
            d, vr = p[i] - p[j], v[i] - v[j]
        d[0] -= BOX * np.round(d[0] / BOX)
        d[2] -= BOX * np.round(d[2] / BOX)
        r = np.linalg.norm(d)
        n = d / r
        return r - 1.0, vr @ n, vr - (vr @ n) * n

    s = engine.get_state()
    state = {name: dict(g=relative(s, i, j)[0], vn_in=relative(s, i, j)[1], t_in=None, out=None)
             for name, i, j in contacts}
    max_steps = int(round(1.0 / dt))
    for k in range(1, max_steps):
        engine.step(1)
        s = engine.get_state()
        for name, i, j in contacts:
            st = state[name]
            if st["out"] is not None:
                continue
            g, vn, vt = relative(s, i, j)
            if st["t_in"] is None and g < 0 <= st["g"]:
                st["t_in"] = (k - 1 + st["g"] / (st["g"] - g)) * dt
            elif st["t_in"] is not None and g >= 0 > st["g"]:
                t_out = (k - 1 + (-st["g"]) / (g - st["g"])) * dt
                st["out"] = (-vn / st["vn_in"], t_out - st["t_in"], float(np.linalg.norm(vt)),
                             float(np.linalg.norm(s["omegas"][i])))
            st["g"] = g
        if all(st["out"] is not None for st in state.values()):
            break
    missing = [n for n, st in state.items() if st["out"] is None]
    assert not missing, f"no complete contact for {missing}"
    return {name: st["out"] for name, st in state.items()}


@pytest.fixture(scope="module")
def stiff(engine):
    return _collide(engine, _tables(), 50.0)


@pytest.mark.parametrize("softening", [2.0, 4.0, 10.0])
def test_softened_collisions_match_the_stiff_set(engine, stiff, softening):
    # the softened set is run at t_c/20 (the fast preset's resolution), the stiff at t_c/50
    soft = _collide(engine, _tables(softening), 20.0)
    for name, _, _ in PAIRS:
        e0, tc0, vt0, w0 = stiff[name]
        e1, tc1, vt1, w1 = soft[name]
        assert e1 == pytest.approx(e0, rel=0.01), name
        assert tc1 == pytest.approx(tc0 * np.sqrt(softening), rel=0.01), name
        assert vt1 == pytest.approx(vt0, rel=0.01), name
        assert w1 == pytest.approx(w0, rel=0.01), name


def test_head_on_collisions_match_the_analytic_restitution(engine):
    # head on, the measured normal restitution is the analytic e of the pair (for oblique
    # frictional impacts the line of centres turns during the contact, so it differs a little)
    t = _tables()
    stiff = _collide(engine, t, 50.0, vt=0.0)
    exact = {"light-light": physics.restitution(K_N, t.m_eff[0, 0], t.gamma_n[0, 0]),
             "light-heavy": physics.restitution(K_N, t.m_eff[0, 1], t.gamma_n[0, 1]),
             "heavy-heavy": physics.restitution(K_N, t.m_eff[1, 1], t.gamma_n[1, 1]),
             "light-base": physics.restitution(K_N, t.mass[0], t.gamma_n_base[0]),
             "heavy-base": physics.restitution(K_N, t.mass[1], t.gamma_n_base[1])}
    for name, e in exact.items():
        assert stiff[name][0] == pytest.approx(e, rel=0.01), name


def test_lowering_k_n_alone_changes_the_material(engine, stiff):
    # what the first fast preset did: k_n 2e4 at the stiff set's gamma_n = 50
    soft = _collide(engine, _tables(k_n=K_N / 10), 20.0)
    drops = {name: soft[name][0] / stiff[name][0] for name, _, _ in PAIRS}
    assert all(r < 0.8 for r in drops.values()), drops
    assert drops["heavy-base"] < 0.55  # 0.737 -> 0.364 analytically


def test_softening_in_configs():
    cfg = load_config(None, ["contact.softening=10", "time.steps_per_contact=20"])
    ref = load_config(None, ["contact.softening=1", "time.steps_per_contact=50"])
    t, t0 = pair_tables(cfg), pair_tables(ref)
    assert t.k_n == pytest.approx(t0.k_n / 10) and t.k_t == pytest.approx(t0.k_t / 10)
    np.testing.assert_allclose(physics.restitution(t.k_n, t.m_eff, t.gamma_n),
                               physics.restitution(t0.k_n, t0.m_eff, t0.gamma_n), rtol=1e-12)
    np.testing.assert_allclose(physics.restitution(t.k_n, t.mass, t.gamma_n_base),
                               physics.restitution(t0.k_n, t0.mass, t0.gamma_n_base), rtol=1e-12)
    # dt follows the contact time: sqrt(10) longer contacts, resolved 20 instead of 50 times
    from taichi_chute.config import default_dt
    assert default_dt(cfg) == pytest.approx(default_dt(ref) * np.sqrt(10) * 50 / 20)


@pytest.mark.parametrize("value", ["0.5", "0", "-2"])
def test_softening_below_one_refused(value):
    from taichi_chute.config import ConfigError
    with pytest.raises(ConfigError, match=r"contact\.softening: .*allowed: 1 <= softening"):
        load_config(None, [f"contact.softening={value}"])
