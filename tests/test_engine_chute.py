"""A settled bed at theta = 0, then the same bed tilted to 25 degrees develops chute flow."""
import numpy as np
import pytest
from scipy.stats import spearmanr

# 2000 particles over 20 time units (about 400 M particle-steps)
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def chute(make_config):
    from taichi_chute import Simulation
    cfg = make_config()
    cfg.scene.box_x = cfg.scene.box_z = 10.0
    cfg.scene.n_particles = 2000
    cfg.scene.seed = 3
    cfg.scene.theta = 25.0
    sim = Simulation(cfg)
    ke = []
    sim.advance(8.0, chunk=2000, callback=lambda s: ke.append(s.kinetic_energy()))
    settled = sim.state()
    yield sim, np.array(ke), settled
    sim.close()


def overlaps(state, box):
    from scipy.spatial import cKDTree
    p = state["positions"].copy()
    b = state["base_positions"]
    lo = min(p[:, 1].min(), b[:, 1].min()) - 1
    allp = np.concatenate([p, b])
    allp[:, 1] -= lo
    span = allp[:, 1].max() + 2
    tree = cKDTree(allp, boxsize=[box, span, box])
    pairs = tree.query_pairs(1.0, output_type="ndarray")
    # base spheres are fixed and never interact with each other (the base sealing may plug a
    # gap with a sphere that overlaps its neighbours): only pairs with a flowing particle count
    pairs = pairs[(pairs < len(p)).any(axis=1)]
    d = allp[pairs[:, 0]] - allp[pairs[:, 1]]
    d -= [box, span, box] * np.round(d / [box, span, box])
    return 1.0 - np.linalg.norm(d, axis=1)


def test_settled_bed(chute):
    sim, ke, s = chute
    base = s["base_positions"]
    y = s["positions"][:, 1]
    assert y.min() > base[:, 1].min()  # nothing fell through the base
    assert np.isfinite(s["positions"]).all()
    assert overlaps(s, 10.0).max() < 0.01
    # kinetic energy decays: from the fall's peak to rest
    peak = ke.argmax()
    assert ke[-1] < 1e-2 * ke[peak]
    assert np.all(np.diff(ke[peak:]) < 0.05 * ke[peak])
    tail = ke[peak + (len(ke) - peak) // 2:]
    assert tail[-1] < tail[0]
    # a dense bed: height ~ N (pi/6) / (phi A), phi ~ 0.58-0.64
    height = np.percentile(y, 99)
    assert 2000 * np.pi / 6 / (0.66 * 100) < height < 2000 * np.pi / 6 / (0.5 * 100) + 1.5


def test_tilted_bed_flows(chute):
    sim, _, _ = chute
    sim.tilt()
    assert sim.theta == 25.0
    sim.advance(12.0, chunk=2000)
    s = sim.state()
    assert np.isfinite(s["positions"]).all() and np.isfinite(s["velocities"]).all()
    assert len(s["positions"]) == 2000
    assert s["positions"][:, 1].min() > s["base_positions"][:, 1].min()
    y, vx = s["positions"][:, 1], s["velocities"][:, 0]
    edges = np.arange(0.0, np.percentile(y, 98), 1.0)
    idx = np.digitize(y, edges)
    prof = np.array([vx[idx == k].mean() for k in range(1, len(edges))])
    assert prof[-1] > 1.0  # the surface moves
    assert prof[-1] > 5 * abs(prof[0])
    rho, _ = spearmanr(np.arange(len(prof)), prof)
    assert rho > 0.95
