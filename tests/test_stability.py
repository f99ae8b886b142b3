"""Numerical stability on hard cases, CPU backend, small sizes.

Every case asserts: no NaN/inf, no particle lost or below the base, bounded overlaps, and the
energy balance W_gravity = dKE + dissipated + d(elastic) within ENERGY_RTOL of W_gravity.
The balance is evaluated with the engine's own bookkeeping (gravity work from the position
updates; dissipation m_eff gamma_n v_n^2 - F_t . v_t per contact; elastic energy of springs), so a
blow-up, a lost contact or an integration error shows up as a residual.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

from taichi_chute.config import Config, Species

#: measured residuals on these scenes are 0.2-0.6 % (O(dt^2) of velocity Verlet at t_c/50)
ENERGY_RTOL = 0.01
MAX_OVERLAP = 0.02  # of the contact diameter


def overlap_bound(sim):
    """MAX_OVERLAP, or twice the overlap of the heaviest contact (a heavy particle on the base:
    m_eff = its mass) hit at unit speed, sqrt(m/k_n) sqrt(g d), where that is larger. The
    overlap of a real contact grows with its mass at fixed k_n: at a density ratio of 100
    (impact overlap 0.022) eight seeds of the test below peak at 0.011-0.028, all stable; an
    unstable integration overlaps by tens of per cent."""
    t = sim.engine.tables
    return max(MAX_OVERLAP, 2.0 * float(np.sqrt(t.mass.max() / t.k_n)))


def small_config(n=150, box=5.0, densities=(1.0, 3.0), arrangement="mixed", theta=25.0,
                 seed=1):
    cfg = Config()
    cfg.scene.box_x = cfg.scene.box_z = box
    cfg.scene.n_particles = n
    cfg.scene.theta = theta
    cfg.scene.seed = seed
    cfg.scene.arrangement = arrangement
    cfg.scene.species = [Species("light", densities[0], 0.5), Species("heavy", densities[1], 0.5)]
    return cfg


def check_run(sim, n, b0, energy_rtol=ENERGY_RTOL):
    s = sim.state()
    assert len(s["positions"]) == n
    assert np.isfinite(s["positions"]).all() and np.isfinite(s["velocities"]).all()
    assert np.isfinite(s["omegas"]).all()
    h = sim.engine.health()
    assert h["nonfinite"] is None and h["below_base"] is None
    assert h["max_overlap"] < overlap_bound(sim)
    b = sim.engine.energy_balance()
    d = {k: b[k] - b0[k] for k in b}
    residual = d["gravity_work"] - (d["kinetic"] + d["dissipated"] + d["elastic"])
    assert abs(residual) <= energy_rtol * abs(d["gravity_work"]), d
    return d, residual


def settle_tilt_flow(cfg, settle=1.5, flow=1.5, scene_arrays=None, hook=None):
    from taichi_chute import Simulation
    sim = Simulation(cfg, scene_arrays=scene_arrays, track_energy=True)
    b0 = sim.engine.energy_balance()
    sim.settle(settle)
    if hook:
        hook(sim)  # changes the state from outside: the balance starts after it
        b0 = sim.engine.energy_balance()
    sim.tilt()
    sim.advance(flow)
    return sim, b0


@pytest.mark.slow
@pytest.mark.parametrize("ratio", [10.0, 100.0])
def test_density_ratio(taichi_cpu, ratio):
    cfg = small_config(densities=(1.0, ratio))
    sim, b0 = settle_tilt_flow(cfg)
    # the lightest pair sets dt
    assert sim.dt == pytest.approx(np.pi / np.sqrt(2e5 / 0.5 - 50.0 ** 2 / 4) / 50)
    check_run(sim, 150, b0)
    sim.close()


@pytest.mark.slow
def test_light_near_base_inverted_start(taichi_cpu):
    cfg = small_config(n=200, arrangement="light_near_base")
    sim, b0 = settle_tilt_flow(cfg)
    s = sim.state()
    # it really started inverted: heavy on top after settling and 1.5 time units of flow
    y = s["positions"][:, 1]
    assert y[s["species"] == 1].mean() > y[s["species"] == 0].mean() + 1.0
    check_run(sim, 200, b0)
    sim.close()


@pytest.mark.slow
def test_deep_layer(taichi_cpu):
    from taichi_chute.scene import SceneArrays, bumpy_base, random_dense_packing
    rng = np.random.default_rng(8)
    box, depth = 4.0, 50.0
    pos = random_dense_packing(box, depth, box, rng)
    pos[:, 1] += 0.55
    # the packing is periodic in y: drop the particles that touch the bottom image
    n = len(pos)
    species = rng.integers(0, 2, n).astype(np.int32)
    arrays = SceneArrays(pos, np.zeros_like(pos), species, bumpy_base(box, box, 1.2, rng),
                         float(pos[:, 1].max()))
    cfg = small_config(n=n, box=box)
    sim, b0 = settle_tilt_flow(cfg, settle=1.5, flow=1.0, scene_arrays=arrays)
    assert np.percentile(sim.state()["positions"][:, 1], 99) > 45.0
    check_run(sim, n, b0)
    sim.close()


def test_overlapping_initial_positions_are_refused(taichi_cpu):
    from taichi_chute import Simulation
    from taichi_chute.scene import build_scene
    cfg = small_config(n=50)
    arrays = build_scene(cfg.scene)
    arrays.positions[7] = arrays.positions[3] + [0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"initial positions overlap: particle (3|7)"):
        Simulation(cfg, scene_arrays=arrays)
    from taichi_chute.config import ConfigError, config_from_dict
    with pytest.raises(ConfigError, match="lattice_spacing"):
        config_from_dict({"scene": {"lattice_spacing": 0.9}})


def test_simulation_validates_its_config():
    # the API gets the config file's checks: one line naming the key, before any compute
    from taichi_chute import Simulation
    from taichi_chute.config import ConfigError
    cfg = small_config()
    cfg.scene.theta = 95.0
    with pytest.raises(ConfigError, match=r"^scene\.theta: 95 is out of range"):
        Simulation(cfg)
    cfg = small_config()
    cfg.scene.species[1].fraction = 0.6
    with pytest.raises(ConfigError, match=r"scene\.species\[1\]\.fraction: species fractions"):
        Simulation(cfg)


@pytest.mark.slow
def test_particle_ejected_far_above_surface(taichi_cpu):
    cfg = small_config()

    def kick(sim):
        s = sim.engine.get_state()  # in the particles' order (the engine sorts its slots)
        v = s["velocities"]
        top = int(np.argmax(s["positions"][:150, 1]))
        v[top] = [0.0, 40.0, 0.0]  # rises ~800 d
        sim.engine.set_state(velocities=v, recompute=False)
        kick.top = top

    sim, b0 = settle_tilt_flow(cfg, settle=1.0, flow=3.0, hook=kick)
    assert sim.state()["positions"][kick.top, 1] > 50.0
    check_run(sim, 150, b0)
    sim.close()


@pytest.mark.slow
def test_single_particle(taichi_cpu):
    cfg = small_config(n=1)
    cfg.scene.species = [Species("only", 1.0, 1.0)]
    sim, b0 = settle_tilt_flow(cfg, settle=1.5, flow=2.0)
    s = sim.state()
    assert s["velocities"][0, 0] > 0.1  # it moves down the slope
    check_run(sim, 1, b0)
    sim.close()


F32_SCRIPT = r"""
import json, numpy as np
from taichi_chute import Simulation
from taichi_chute.config import Config
cfg = Config()
cfg.scene.box_x = cfg.scene.box_z = 40.0
cfg.scene.n_particles = 2000
cfg.engine.precision = "f32"
sim = Simulation(cfg, track_energy=True)
b0 = sim.engine.energy_balance()
sim.settle(1.5); sim.tilt(); sim.advance(1.0)
s = sim.state(); h = sim.engine.health(); b = sim.engine.energy_balance()
print(json.dumps({"finite": bool(np.isfinite(s["positions"]).all() and np.isfinite(s["velocities"]).all()),
    "n": len(s["positions"]), "health": h, "d": {k: b[k] - b0[k] for k in b},
    "dtype": str(sim.engine.x.to_numpy().dtype)}))
"""


@pytest.mark.slow
def test_f32_in_the_largest_box(tmp_path):
    p = subprocess.run([sys.executable, "-c", F32_SCRIPT], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["dtype"] == "float32"
    assert r["finite"] and r["n"] == 2000
    assert r["health"]["nonfinite"] is None and r["health"]["below_base"] is None
    assert r["health"]["max_overlap"] < MAX_OVERLAP
    d = r["d"]
    residual = d["gravity_work"] - (d["kinetic"] + d["dissipated"] + d["elastic"])
    assert abs(residual) <= ENERGY_RTOL * abs(d["gravity_work"]), d


@pytest.mark.slow
def test_angle_above_steady_limit_is_reported_unsteady(tmp_path, capsys, taichi_cpu):
    from taichi_chute.run import run
    cfg = small_config(n=150, theta=45.0)
    cfg.time.settle_time = 2.5
    cfg.time.duration = 4.0
    cfg.sampling.window = 0.5
    cfg.sampling.fields = ["kinetic_energy", "center_of_mass", "packing_fraction"]
    cfg.output.directory = str(tmp_path / "steep")
    cfg.output.quiet = True
    summary = run(cfg, quiet=True)
    assert summary["flow_regime"] == "accelerating"
    assert "unsteady flow" in capsys.readouterr().out
    st = json.load(open(tmp_path / "steep" / "status.json"))
    assert st["state"] == "finished" and st["flow_regime"] == "accelerating"


# The runner's main with a fault hook: particle PARTICLE's velocity becomes NaN at the first
# sample at or after step STEP. argv: STEP PARTICLE RUNNER-ARGS...
INJECT_NAN_SCRIPT = r"""
import sys
import numpy as np
from taichi_chute.run import main
step, particle = int(sys.argv[1]), int(sys.argv[2])
def inject(sim):
    if sim.step_count >= step and not inject.done:
        v = sim.engine.get_state()["velocities"]
        v[particle] = np.nan
        sim.engine.set_state(velocities=v, recompute=False)
        inject.done = True
inject.done = False
sys.exit(main(sys.argv[3:], on_sample=inject))
"""


@pytest.mark.slow
def test_guards_stop_with_diagnostic_and_keep_checkpoint(tmp_path, taichi_cpu):
    from taichi_chute import Simulation
    from taichi_chute.run import GuardError, check_health
    cfg = small_config(n=60)
    sim = Simulation(cfg)
    sim.step(100)
    x = sim.engine.get_state()["positions"]
    y5 = x[5, 1]
    x[5, 1] = -30.0
    sim.engine.set_state(positions=x, recompute=False)
    with pytest.raises(GuardError, match=r"particle 5 fell below the base at step 100"):
        check_health(sim)
    x[5, 1] = y5
    # an isolated overlapping pair far above the lattice, so the worst overlap is theirs
    x[12] = [2.0, 30.0, 2.0]
    x[9] = [2.2, 30.0, 2.0]
    sim.engine.set_state(positions=x)
    with pytest.raises(GuardError, match=r"particle (9|12) overlaps by"):
        check_health(sim)
    sim.close()

    # end to end: a NaN injected at step 12000 stops the run (exit 3); checkpoint kept
    out = tmp_path / "guard"
    # the study's contact set (the demo default is softer), so step 12000 falls in the flow
    args = ["--set", "contact.softening=1", "--set", "time.steps_per_contact=50",
            "--set", "scene.n_particles=60", "--set", "scene.box_x=4", "--set", "scene.box_z=4",
            "--set", "time.settle_time=0.5", "--set", "time.duration=2.0",
            "--set", "sampling.window=0.2", "--set", "sampling.msd_lags=[0.1]",
            "--set", "output.checkpoint_interval=0.2", "--output", str(out), "--quiet"]
    p = subprocess.run([sys.executable, "-c", INJECT_NAN_SCRIPT, "12000", "4", *args],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 3, p.stderr
    assert "particle 4 has a non-finite" in p.stderr
    import re
    step = int(re.search(r"at step (\d+)", p.stderr).group(1))
    assert 12000 <= step <= 12000 + 1010  # caught at the first sample after the fault
    from taichi_chute.io import read_checkpoint
    arrays, meta = read_checkpoint(str(out / "checkpoint.npz"))
    assert meta["simulation"]["step_count"] < 12000
    assert np.isfinite(arrays["velocities"]).all()
    st = json.load(open(out / "status.json"))
    assert st["state"] == "failed" and "particle 4" in st["error"]
    import xarray as xr
    with xr.open_dataset(out / "profiles.nc") as ds:
        assert ds.sizes["time"] >= 1 and np.isfinite(ds.packing_fraction.values).all()
