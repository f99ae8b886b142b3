"""The bumpy base holds the flowing layer: gaps a particle could squeeze through are plugged.

Found by the speed-vs-error benchmark: with the raw 1.2 d slice, 9 of 2800 soft (k_n = 2e4)
particles fell through a 16 d x 16 d base within 200 time units of flow.
"""
import numpy as np
import pytest

from taichi_chute.scene import bumpy_base, seal_base


def punched_base(box=6.0, seed=3, hole=(3.0, 3.0), radius=1.1):
    """A raw base slice with the spheres near ``hole`` removed: a vertical gap wider than d."""
    base = bumpy_base(box, box, 1.2, np.random.default_rng(seed), seal=0.0)
    dx = base[:, 0] - hole[0]
    dz = base[:, 2] - hole[1]
    return base[np.hypot(dx, dz) > radius]


def crossing_clearance(base, box, level, n=40000, seed=0):
    """Largest 3-d distance from a point of the plane y = level to its nearest base centre
    (periodic in x, z): a unit sphere crosses the plane there with overlap 1 - this."""
    rng = np.random.default_rng(seed)
    p = np.column_stack([rng.random(n) * box, np.full(n, level), rng.random(n) * box])
    best = np.full(n, np.inf)
    for b in base:
        d = p - b
        d[:, 0] -= box * np.round(d[:, 0] / box)
        d[:, 2] -= box * np.round(d[:, 2] / box)
        best = np.minimum(best, np.linalg.norm(d, axis=1))
    return best.max()


def test_sealed_base_has_no_gap():
    box, m = 6.0, 0.05
    raw = punched_base(box)
    sealed, added = seal_base(raw, box, box, m)
    assert added >= 1
    np.testing.assert_array_equal(sealed[: len(raw)], raw)  # only additions
    new = sealed[len(raw):]
    assert np.all(new[:, 1] <= -0.5 + 1e-12)  # inside the slice: tops at or below y = 0
    level = float(new[0, 1])
    # independent check with random points: crossing the chosen plane anywhere needs an
    # overlap of at least m with some base sphere
    assert crossing_clearance(sealed, box, level) < 1.0 - m
    assert crossing_clearance(raw, box, level) > 1.0  # the punched hole was open


def test_base_without_gaps_is_unchanged():
    raw = bumpy_base(8.0, 8.0, 2.5, np.random.default_rng(0), seal=0.0)  # thick: no gaps
    sealed, added = seal_base(raw, 8.0, 8.0, 0.05)
    assert added == 0 and sealed is raw


@pytest.mark.slow
@pytest.mark.parametrize("seal", [0.0, 0.05])
def test_particle_shot_into_a_gap(taichi_cpu, seal):
    """A particle driven down into the punched gap falls through the raw base and is stopped by
    the sealed one."""
    from taichi_chute import physics
    from taichi_chute.engine import Engine
    box = 6.0
    raw = punched_base(box)
    base, _ = seal_base(raw, box, box, seal)
    t = physics.build_tables([1.0], [1.0], 2e4, gamma_n=50.0, mu=0.5)
    dt = physics.choose_dt(t, steps_per_contact=20)
    e = Engine([[3.0, 1.5, 3.0]], [0], t, box, box, dt, base_positions=base, gravity=1.0)
    e.set_state(velocities=[[0.0, -4.0, 0.0]])
    e.step(int(round(3.0 / dt)))
    y = e.get_state()["positions"][0, 1]
    floor = base[:, 1].min()
    if seal == 0.0:
        assert y < floor - 1.0
    else:
        assert y > -0.6, y  # resting in the plugged dip, not below the slice
