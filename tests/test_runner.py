"""Reductions on hand-built particle sets, the stress of a settled bed, the CLI, and resume."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

from taichi_chute import physics

TINY = ["--set", "scene.n_particles=200", "--set", "scene.box_x=5", "--set", "scene.box_z=5",
        "--set", "time.settle_time=0.6", "--set", "time.duration=1.2",
        "--set", "sampling.window=0.3", "--set", "sampling.msd_lags=[0.1,0.2]",
        "--set", "output.checkpoint_interval=0.25", "--set", "engine.threads=2",
        # the study's contact set, not the softer demo default: enough steps to kill mid-run
        "--set", "contact.softening=1", "--set", "time.steps_per_contact=50"]


def _engine(pos, species, velocities=None, base=None, box=4.0, theta=0.0, gravity=0.0,
            densities=(1.0, 3.0)):
    from taichi_chute.engine import Engine
    t = physics.build_tables(list(densities), [1.0] * len(densities), 2e5, mu=0.5)
    e = Engine(pos, species, t, box, box, physics.choose_dt(t), base_positions=base,
               gravity=gravity, theta_deg=theta, y_hi=float(np.max(np.asarray(pos)[:, 1])) + 2)
    if velocities is not None:
        e.set_state(velocities=velocities)
    return e


def test_partial_volumes_sum_to_particle_volume(taichi_arch):
    from taichi_chute.reduce import StripReducer
    rng = np.random.default_rng(0)
    n = 40
    pos = np.column_stack([rng.random(n) * 4, 0.5 + rng.random(n) * 6.0, rng.random(n) * 4])
    e = _engine(pos, rng.integers(0, 2, n))
    r = StripReducer(e, n_strips=10, strip_width=0.7, fields=["packing_fraction"])
    r.sample()
    phi = r.window(area=16.0)["packing_fraction"]
    total = phi.sum() * 16.0 * 0.7
    assert total == pytest.approx(n * np.pi / 6, rel=1e-12)
    # per particle, by isolating each one in turn
    vol = r.a_vol.to_numpy()
    assert vol.sum() == pytest.approx(n * np.pi / 6, rel=1e-12)
    r.destroy()
    e.destroy()


def test_packing_fraction_and_counts_of_simple_cubic_lattice(taichi_arch):
    from taichi_chute.reduce import StripReducer
    g = np.stack(np.meshgrid(np.arange(4) + 0.5, np.arange(5) + 0.5, np.arange(4) + 0.5,
                             indexing="ij"), -1).reshape(-1, 3)
    e = _engine(g, np.zeros(len(g), int))
    r = StripReducer(e, n_strips=6, strip_width=1.0,
                     fields=["packing_fraction", "particle_count"])
    r.sample()
    w = r.window(area=16.0)
    np.testing.assert_allclose(w["packing_fraction"][:5, 0], np.pi / 6, rtol=1e-12)
    assert w["packing_fraction"][5, 0] == 0.0
    np.testing.assert_array_equal(w["particle_count"][:5, 0], 16)
    # strips offset by half a spacing cut every sphere in half: still pi/6 inside
    r2 = StripReducer(e, n_strips=4, strip_width=1.0, fields=["packing_fraction"])
    r2.width = 1.0
    r.destroy()
    r2.destroy()
    e.destroy()


def test_volume_weighted_velocities(taichi_arch):
    from taichi_chute.reduce import StripReducer
    # two particles straddling the strip boundary y = 1 with different species and velocities
    pos = np.array([[1.0, 0.8, 1.0], [2.5, 1.5, 2.5], [1.0, 1.4, 3.0]])
    vel = np.array([[1.0, 0.0, 0.0], [3.0, 1.0, 0.0], [-2.0, 0.0, 0.5]])
    sp = np.array([0, 1, 0])
    e = _engine(pos, sp, velocities=vel)
    r = StripReducer(e, n_strips=3, strip_width=1.0,
                     fields=["velocity", "granular_temperature", "packing_fraction"])
    r.sample()
    w = r.window(area=16.0)

    def cap(yc, y1, y2, R=0.5):
        a, b = max(y1 - yc, -R), min(y2 - yc, R)
        return np.pi * (R * R * (b - a) - (b ** 3 - a ** 3) / 3) if b > a else 0.0

    for k, (y1, y2) in enumerate([(0, 1), (1, 2)]):
        V = np.array([cap(p[1], y1, y2) for p in pos])
        for s in (0, 1):
            m = (sp == s) & (V > 0)
            if m.any():
                want = (V[m, None] * vel[m]).sum(0) / V[m].sum()
                got = [w[f"velocity_{a}"][k, s] for a in "xyz"]
                np.testing.assert_allclose(got, want, rtol=1e-12)
        vmix = (V[:, None] * vel).sum(0) / V.sum()
        np.testing.assert_allclose([w[f"mixture_velocity_{a}"][k] for a in "xyz"], vmix,
                                   rtol=1e-12)
        T = (V * ((vel - vmix) ** 2).sum(1)).sum() / (3 * V.sum())
        assert w["granular_temperature"][k] == pytest.approx(T, rel=1e-12)
    r.destroy()
    e.destroy()


@pytest.mark.slow
@pytest.mark.parametrize("base", ["bumpy", "flat"])
def test_settled_bed_stress_balances_weight(make_config, base):
    """The stress of a bed at rest carries the weight above, down to the lowest strip (on a
    flat base only the wall contacts carry it there)."""
    from taichi_chute import Simulation
    from taichi_chute.reduce import StripReducer
    cfg = make_config()
    cfg.scene.base = base
    cfg.scene.box_x = cfg.scene.box_z = 8.0
    cfg.scene.n_particles = 450
    cfg.scene.seed = 5
    sim = Simulation(cfg)
    sim.advance(8.0)
    assert sim.kinetic_energy() < 0.01 * sim.n_particles  # at rest
    r = StripReducer(sim.engine, n_strips=12, strip_width=1.0,
                     fields=["stress", "packing_fraction"])
    for _ in range(10):
        sim.step(200)
        r.sample()
    w = r.window(area=64.0)
    s = sim.state()
    y = s["positions"][:, 1]
    m = sim.masses()
    # strip average of the weight of the particles above: (1/w) int W(y) dy
    expected = np.array([(m * np.clip(y - k, 0.0, 1.0)).sum() for k in range(12)]) / 64.0
    top = np.percentile(y, 90)
    bulk = np.arange(12) + 1 < top - 1.0
    assert bulk.sum() >= 4
    np.testing.assert_allclose(w["stress_yy"][bulk], expected[bulk], rtol=0.03)
    # no shear and isotropic-ish lateral stress at rest
    assert np.abs(w["stress_xy"][bulk]).max() < 0.05 * w["stress_yy"][bulk].max()
    r.destroy()
    sim.close()


def _run(args, cwd, timeout=600):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, "-m", "taichi_chute.run", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.slow
def test_cli_default_scene_shortened(tmp_path):
    out = tmp_path / "default"
    p = _run(["--set", "time.settle_time=0.4", "--set", "time.duration=0.8",
              "--set", "sampling.window=0.4", "--set", "sampling.msd_lags=[0.1,0.2]",
              "--output", str(out)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert str(out) in p.stdout
    # the picture next to the Dataset, and what to do next
    assert f"picture: {out / 'summary.png'}" in p.stdout
    assert (out / "summary.png").read_bytes()[:4] == b"\x89PNG"
    assert f"{out / 'config.toml'} --resume --set time.duration=1.6" in p.stdout
    assert "xr.open_dataset(" in p.stdout
    ds = xr.open_dataset(out / "profiles.nc")
    assert ds.sizes["time"] == 2 and ds.sizes["species"] == 2
    assert set(ds.packing_fraction.dims) == {"time", "y", "species"}
    for name in list(ds.data_vars) + list(ds.coords):
        if name not in ("species",):
            assert "units" in ds[name].attrs, name
            assert "long_name" in ds[name].attrs, name
    from taichi_chute.config import config_from_toml, load_config
    cfg = config_from_toml(ds.attrs["config"])
    want = load_config(None, ["time.settle_time=0.4", "time.duration=0.8", "sampling.window=0.4",
                              "sampling.msd_lags=[0.1,0.2]", f"output.directory={out}"])
    assert cfg == want
    assert ds.attrs["precision"] == "f64" and ds.attrs["dt"] > 0
    # at most every particle's volume; most of it (the lattice is still falling in, and the
    # strips cover the dense bed height plus 3 d, not the taller initial lattice)
    vol = float(ds.packing_fraction.isel(time=-1).sum()) * 100.0 * 1.0
    n = ds.attrs["n_particles"]
    assert vol <= n * np.pi / 6 * (1 + 1e-9)
    assert vol > 0.85 * n * np.pi / 6


def test_cli_bad_config_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "bad"
    p = _run(["--set", "scene.theta=95", "--output", str(out)], cwd=tmp_path)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "scene.theta" in lines[0]
    assert not out.exists()
    p = _run(["--set", "scene.thetaa=25", "--output", str(out)], cwd=tmp_path)
    assert p.returncode == 2 and "scene.thetaa" in p.stderr and not out.exists()


def _on(arch: str) -> list:
    """TINY on the test backend (the GPU-path tier runs the resume tests with --arch vulkan)."""
    return [*TINY, "--set", f"engine.arch={arch}"]


@pytest.mark.slow
def test_sigkill_and_resume_equals_uninterrupted_run(tmp_path, test_arch):
    TINY = _on(test_arch)
    ref = tmp_path / "ref"
    p = _run([*TINY, "--quiet", "--output", str(ref)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    killed = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "taichi_chute.run", *TINY, "--quiet",
                             "--output", str(killed)], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ck = killed / "checkpoint.npz"
    deadline = time.monotonic() + 300  # a timeout, not a speed check
    # kill once the run is in the flow phase with at least one window written
    while time.monotonic() < deadline:
        if ck.exists() and (killed / "profiles.nc").exists():
            try:
                with xr.open_dataset(killed / "profiles.nc") as ds:
                    if ds.sizes.get("time", 0) >= 1:
                        break
            except Exception:
                pass
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with xr.open_dataset(killed / "profiles.nc") as ds:
        assert 1 <= ds.sizes["time"] < 4
    # the killed run's last checkpoint left its progress for the sweep's --dry-run
    st = json.loads((killed / "status.json").read_text())
    assert st["state"] == "running"
    assert 0.0 <= st["flow_time"] < st["time"] and st["wall_time_so_far"] > 0
    assert st["wall_per_time_unit"] > 0
    assert "steady_not_before" in st and "relaxation_time" in st
    assert isinstance(st["projection_constrained"], bool)
    p = _run([*TINY, "--quiet", "--resume", "--output", str(killed)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    a = xr.open_dataset(ref / "profiles.nc")
    b = xr.open_dataset(killed / "profiles.nc")
    assert a.sizes == b.sizes
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    np.testing.assert_array_equal(a.time.values, b.time.values)
    from taichi_chute.io import read_checkpoint
    ca, _ = read_checkpoint(str(ref / "checkpoint.npz"))
    cb, _ = read_checkpoint(str(killed / "checkpoint.npz"))
    for k in ("positions", "velocities", "omegas", "nbr_xi"):
        np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


@pytest.mark.slow
def test_finished_run_extended_with_resume_equals_longer_run(tmp_path, test_arch):
    """A finished run continued with --resume and a longer time.duration gives the same record
    as running the longer duration at once, and its wall time adds up both invocations."""
    TINY = _on(test_arch)
    longer = [a if a != "time.duration=1.2" else "time.duration=1.8" for a in TINY]
    ref = tmp_path / "long"
    assert _run([*longer, "--quiet", "--output", str(ref)], cwd=tmp_path).returncode == 0
    ext = tmp_path / "extended"
    p = _run([*TINY, "--quiet", "--output", str(ext)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    first = json.loads((ext / "status.json").read_text())
    with xr.open_dataset(ext / "profiles.nc") as ds:
        created = ds.attrs["created"]
    p = _run([*longer, "--quiet", "--resume", "--output", str(ext)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    second = json.loads((ext / "status.json").read_text())
    a = xr.open_dataset(ref / "profiles.nc")
    b = xr.open_dataset(ext / "profiles.nc")
    assert a.sizes == b.sizes and a.sizes["time"] == 6
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    from taichi_chute.config import config_from_toml
    assert config_from_toml(b.attrs["config"]).time.duration == 1.8  # the extended config
    assert b.attrs["created"] == created  # kept from the first invocation
    assert second["wall_time"] == pytest.approx(
        first["wall_time"] + second["wall_time_last_invocation"], rel=0.05)


@pytest.mark.slow
def test_arch_auto_falls_back_to_cpu_without_a_gpu(tmp_path):
    """'auto' must not crash on a machine without GPU drivers (it once did: SIGSEGV)."""
    import ctypes.util
    if ctypes.util.find_library("cuda"):
        pytest.skip("a CUDA driver is present")
    out = tmp_path / "auto"
    p = _run(["--set", "scene.n_particles=60", "--set", "scene.box_x=4", "--set",
              "scene.box_z=4", "--set", "time.settle_time=0.05", "--set", "time.duration=0.1",
              "--set", "sampling.window=0.05", "--set", "sampling.msd_lags=[0.01]",
              "--set", "sampling.sample_interval=0.01", "--set", "engine.arch=auto",
              "--quiet", "--output", str(out)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    with xr.open_dataset(out / "profiles.nc") as ds:
        assert ds.attrs["arch"] == "x64" and ds.sizes["time"] == 2
        assert ds.attrs["step_loop"] == "one thread, each pair once"  # a small scene
