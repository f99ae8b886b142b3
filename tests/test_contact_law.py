"""The physics of a contact written once (taichi_chute/contact/law.py): every pair-iteration
strategy of the engine gets the same forces and torques from the one law, and the history the
engine, the neighbour list and the checkpoint keep is the one the law declares."""
import numpy as np
import pytest

from taichi_chute.config import Config
from taichi_chute.config.schema import Species

#: the engine's pair-iteration strategies (Engine keyword arguments)
STRATEGIES = {
    "scatter": dict(newton=True, scatter=True, teams=1),       # one thread, each pair once
    "teams": dict(newton=True, scatter=True, teams=2),         # two thread teams
    "buffer": dict(newton=True, scatter=False),                # pair buffer and gather pass
    "full": dict(newton=False, scatter=False, slot_major=True),  # the GPU backends' path
}

#: contact sets, as config edits
CONTACTS = {
    "linear": {},
    "linear_project": {"tangential_history": "project"},
    "hertz_mindlin": {"model": "hertz_mindlin", "youngs_modulus": 1e6},
}


def _config(contact: dict, base="bumpy", arch="cpu"):
    cfg = Config()
    cfg.engine.arch = arch
    sc = cfg.scene
    sc.box_x = sc.box_z = 5.0
    sc.n_particles = 120
    sc.base = base
    sc.seed = 3
    sc.species = [Species("light", 1.0, 0.5), Species("heavy", 3.0, 0.5)]
    for k, v in contact.items():
        setattr(cfg.contact, k, v)
    cfg.contact.softening = 10.0
    cfg.time.steps_per_contact = 20.0
    cfg.engine.sort_interval = 0
    return cfg


def _engine(sim, cfg, **kw):
    from taichi_chute.engine import Engine
    a = sim.scene_arrays
    return Engine(a.positions, a.species, sim.tables, cfg.scene.box_x, cfg.scene.box_z, sim.dt,
                  base_positions=a.base_positions, flat_base=cfg.scene.base == "flat",
                  skin=cfg.engine.skin, y_hi=a.lattice_top + float(sim.tables.diameter.max()),
                  sort_interval=0, **kw)


def _flowing_state(cfg):
    """A state with many contacts, spring history and spin: settled, tilted and flowed."""
    from taichi_chute import Simulation
    sim = Simulation(cfg)
    sim.engine.step(800)
    sim.engine.set_theta(25.0)
    sim.engine.step(200)
    return sim, sim.engine.get_state(history=True)


def strategies_agree(cfg, steps=25):
    sim, state = _flowing_state(cfg)
    out = {}
    for name, kw in STRATEGIES.items():
        e = _engine(sim, cfg, **kw)
        e.set_theta(25.0)
        e.restore(state)
        e.step(steps)
        out[name] = e.get_state(history=True)
        e.destroy()
    sim.close()
    ref = out["scatter"]
    scale = {k: np.abs(ref[k]).max() for k in ("velocities", "omegas", "forces", "torques")}
    for name, st in out.items():
        for k, s in scale.items():
            # the strategies differ only in the order of each particle's sums: round-off
            err = np.abs(st[k] - ref[k]).max()
            assert err <= 1e-10 * s, (name, k, err, s)
    return out


@pytest.mark.parametrize("contact", [
    pytest.param(c, marks=() if c == "linear" else pytest.mark.slow) for c in CONTACTS])
def test_every_strategy_gets_the_same_forces_and_torques(taichi_cpu, contact):
    if taichi_cpu["arch"] != "cpu":
        pytest.skip("the CPU backend's strategies (the GPU path is tests/test_cross_backend.py)")
    out = strategies_agree(_config(CONTACTS[contact]))
    # torques are really exercised: spins of order the shear rate
    assert np.abs(out["scatter"]["torques"]).max() > 1e-3


def test_the_history_is_the_laws(taichi_cpu):
    from taichi_chute import Simulation
    cfg = _config({}, arch=taichi_cpu["arch"])
    sim = Simulation(cfg)
    law = sim.engine.law
    # the linear law with friction: the tangential spring, which flips with the normal
    assert law.history == 3 and law.history_signs == (-1, -1, -1)
    assert sim.engine.nl.xi.n == 3
    sim.close()
    cfg.contact.friction = 0.0
    sim = Simulation(cfg)
    assert sim.engine.law.history == 0 and sim.engine.nl.xi is None
    sim.close()


def test_a_coefficient_shared_by_every_pair_is_compiled_as_one_value(taichi_cpu):
    """Species-pair quantities (the effective mass) stay tables; a material scalar every pair
    shares is one value, and tables that would change that need a new engine."""
    from taichi_chute import Simulation, physics
    sim = Simulation(_config({}, arch=taichi_cpu["arch"]))
    law = sim.engine.law
    uniform = {n: c.uniform for n, c in zip(law._names, law.coefficients)}
    assert uniform["m_eff"] is False and uniform["gamma_n"] is False
    assert uniform["k_n"] is True and uniform["mu"] is True
    t = sim.tables
    other = physics.build_tables([1.0, 3.0], [1.0, 1.0], t.k_n * 2.0, gamma_n=5.0, mu=0.5)
    sim.engine.set_tables(other)  # other numbers, same structure: fine
    assert law.coefficients[law._names.index("k_n")].field[None] == pytest.approx(t.k_n * 2)
    sim.close()
