"""Energy and momentum of an elastic periodic gas; bit-identical reruns."""
import numpy as np
import pytest

from taichi_chute import physics

K_N = 2e5


def potential_energy(pos, box):
    d = pos[:, None, :] - pos[None, :, :]
    d[..., 0] -= box * np.round(d[..., 0] / box)
    d[..., 2] -= box * np.round(d[..., 2] / box)
    r = np.sqrt((d ** 2).sum(-1))
    iu = np.triu_indices(len(pos), 1)
    delta = np.clip(1.0 - r[iu], 0.0, None)
    return 0.5 * K_N * (delta ** 2).sum()


@pytest.mark.slow
def test_elastic_periodic_gas_conserves_energy_and_momentum(taichi_arch):
    from taichi_chute.engine import Engine
    rng = np.random.default_rng(7)
    box = 8.0
    g = np.stack(np.meshgrid(np.arange(6) * 1.3 + 0.5, np.arange(8) * 1.3,
                             np.arange(6) * 1.3 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    t = physics.build_tables([1.0, 2.5], [1.0, 1.0], K_N, gamma_n=0.0, mu=0.0)
    species = rng.integers(0, 2, n)
    # velocity Verlet's energy error inside a contact scales as (dt/t_c)^2: measured 2.4e-5
    # at t_c/50 and 3.9e-6 at t_c/100 for this gas (speed-vs-error benchmark has the curve)
    e = Engine(g, species, t, box, box, physics.choose_dt(t, steps_per_contact=100),
               gravity=0.0)
    v = rng.normal(0.0, 1.0, (n, 3))
    m = t.mass[species]
    v -= (m[:, None] * v).sum(0) / m.sum()  # zero total momentum
    e.set_state(velocities=v)

    def energy_and_momentum():
        s = e.get_state()
        ke = 0.5 * (m * (s["velocities"] ** 2).sum(1)).sum()
        return ke + potential_energy(s["positions"], box), (m[:, None] * s["velocities"]).sum(0)

    e0, p0 = energy_and_momentum()
    worst = 0.0
    for _ in range(20):
        e.step(500)
        en, p = energy_and_momentum()
        worst = max(worst, abs(en - e0) / e0)
        assert np.abs(p - p0).max() < 1e-11 * n
    assert e.step_count == 10_000
    assert e.rebuilds > 5  # the gas really moved and collided
    assert worst < 1e-5
    e.destroy()


@pytest.mark.slow
def test_same_seed_gives_identical_arrays(make_config):
    from taichi_chute import Simulation
    out = []
    for _ in range(2):
        cfg = make_config()
        cfg.scene.box_x = cfg.scene.box_z = 6.0
        cfg.scene.n_particles = 250
        cfg.scene.seed = 11
        sim = Simulation(cfg)
        sim.step(3000)  # falling onto the base: many frictional contacts
        sim.engine.set_theta(25.0)
        sim.step(1000)
        out.append(sim.engine.get_state(history=True))
        sim.close()
    a, b = out
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.abs(a["nbr_xi"]).max() > 0  # friction history was exercised


def test_different_seed_differs(taichi_arch):
    from taichi_chute.scene import build_scene
    from taichi_chute.config import Config
    c1, c2 = Config(), Config()
    c1.scene.box_x = c1.scene.box_z = c2.scene.box_x = c2.scene.box_z = 6.0
    c2.scene.seed = 1
    a, b = build_scene(c1.scene), build_scene(c2.scene)
    assert not np.array_equal(a.base_positions[:10], b.base_positions[:10])
    a2 = build_scene(c1.scene)
    np.testing.assert_array_equal(a.base_positions, a2.base_positions)
    np.testing.assert_array_equal(a.velocities, a2.velocities)
