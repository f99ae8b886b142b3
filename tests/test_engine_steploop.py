"""The step loop: rebuilds decided on the device at the step a per-step host check would make
them, two kernel launches per steady step, and the stress read from the forces the engine
applied (flat-wall contacts included)."""
import numpy as np
import pytest

from taichi_chute import physics


def _falling_scene(make_config, n=300, seed=4):
    from taichi_chute import Simulation
    cfg = make_config()
    cfg.scene.box_x = cfg.scene.box_z = 6.0
    cfg.scene.n_particles = n
    cfg.scene.seed = seed
    return Simulation(cfg)


@pytest.fixture(scope="module")
def batches(make_config):
    """The same falling bed stepped with the stale-list flag read every step, every 7 and
    every 32 steps (the default)."""
    from taichi_chute.engine import Engine
    out = {}
    default = Engine.check_every
    try:
        for every in (1, 7, 32):
            Engine.check_every = every
            sim = _falling_scene(make_config)
            sim.step(1500)  # falling onto the base: many contacts, many rebuilds
            sim.engine.set_theta(25.0)
            sim.step(700)
            out[every] = (sim.engine.get_state(history=True), sim.engine.rebuilds)
            sim.close()
    finally:
        Engine.check_every = default
    return out


def test_rebuild_schedule_does_not_depend_on_how_often_the_host_looks(batches):
    ref, rebuilds = batches[1]
    assert rebuilds > 10
    for every in (7, 32):
        state, rb = batches[every]
        assert rb == rebuilds, every
        for k in ref:
            np.testing.assert_array_equal(state[k], ref[k], err_msg=f"{k}, every {every}")


def test_history_copies_are_exact_negatives(batches):
    """Each pair's spring history is kept in both rows and evolves as exact negatives."""
    s, _ = batches[32]
    nbr, cnt, half, xi = s["nbr_nbr"], s["nbr_count"], s["nbr_half"], s["nbr_xi"]
    n = len(cnt)
    pairs = 0
    for i in range(n):
        for k in range(half[i]):
            j = nbr[i, k]
            if j >= n:
                continue
            m = list(nbr[j, :cnt[j]]).index(i)
            assert m >= half[j]
            np.testing.assert_array_equal(xi[j, m], -xi[i, k])
            pairs += np.any(xi[i, k] != 0)
    assert pairs > 20  # sticking contacts really carried history


def test_steady_steps_launch_two_kernels_each(make_config):
    sim = _falling_scene(make_config, n=120, seed=9)
    e = sim.engine
    sim.step(200)
    launches = []
    kernels = [name for name in dir(type(e)) if name.startswith("_")
               and callable(getattr(type(e), name, None))
               and type(getattr(type(e), name)).__name__ != "function"]
    originals = {}

    def counting(name, fn):
        def call(*a, **k):
            launches.append(name)
            return fn(*a, **k)
        return call

    for name in ("_kick_drift", "_forces", "_set_reference", "_wrap", "_health",
                 "_copy_half_velocities"):
        originals[name] = getattr(e, name)
        setattr(e, name, counting(name, originals[name]))
    nl_kernels = ("_bin", "_scan", "_fill_and_sort", "_save_old", "_build")
    rb0 = e.rebuilds
    # a stretch without a rebuild: a bed at rest
    sim.step(1500)
    launches.clear()
    rb0 = e.rebuilds
    e.step(64)
    assert e.rebuilds == rb0, "bed not at rest: pick a quieter stretch"
    assert launches == ["_kick_drift", "_forces"] * 64
    for name, fn in originals.items():
        setattr(e, name, fn)
    assert kernels  # the engine's kernels are class attributes
    assert all(hasattr(e.nl, k) for k in nl_kernels)
    sim.close()


def test_stress_reads_the_applied_wall_force(taichi_arch):
    """A sphere resting on the flat wall: the strip stress is the wall force the engine
    applied times the branch from the contact point, (0, y, 0)."""
    from taichi_chute.engine import Engine
    from taichi_chute.reduce import StripReducer
    t = physics.build_tables([1.0], [1.0], 2e5, gamma_n=50.0, mu=0.5)
    e = Engine([[3.0, 0.5, 3.0]], [0], t, 8.0, 8.0, physics.choose_dt(t), flat_base=True,
               theta_deg=20.0)
    r = StripReducer(e, n_strips=3, strip_width=1.0, fields=["stress"])
    with pytest.raises(RuntimeError, match="step the engine"):
        r.sample()
    e.step(3000)  # resting (static friction holds it at 20 degrees)
    r.sample()
    w = r.window(area=64.0)
    s = e.get_state(history=True)
    m = t.mass[0]
    g = e.gravity.to_numpy()
    wall = s["forces"][0] - m * g
    y = s["positions"][0, 1]
    assert wall[1] == pytest.approx(m * np.cos(np.radians(20.0)), rel=1e-3)
    assert abs(wall[0]) > 0.1 * wall[1]  # friction holds it on the slope
    # (no kinetic part: a lone particle moves with its strip's mixture velocity)
    np.testing.assert_allclose(w["stress_yy"][0] * 64.0, wall[1] * y, rtol=1e-9)
    np.testing.assert_allclose(w["stress_xy"][0] * 64.0, wall[0] * y, rtol=1e-9)
    assert w["stress_yy"][1] == 0.0
    r.destroy()
    e.destroy()
