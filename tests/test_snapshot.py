"""Extended XYZ snapshots, read back with ASE's extxyz reader: values, not only files."""
import os
import subprocess
import sys

import numpy as np
import pytest

import ase.io as ase_io  # noqa: E402  (a test dependency: pyproject [test])

from taichi_chute.snapshot import (OVITO_PROPERTIES, PROPERTIES, extxyz_text,  # noqa: E402
                                   snapshot_path)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _frame(rng, n=7, nb=3):
    pos = rng.random((n, 3)) * [5.0, 9.0, 4.0]
    vel = rng.normal(0, 1, (n, 3))
    om = rng.normal(0, 3, (n, 3))
    sp = rng.integers(0, 2, n)
    base = np.column_stack([rng.random(nb) * 5.0, -0.5 - rng.random(nb), rng.random(nb) * 4.0])
    return pos, vel, om, sp, base


def test_extxyz_round_trips_through_ase(tmp_path):
    rng = np.random.default_rng(11)
    pos, vel, om, sp, base = _frame(rng)
    text = extxyz_text(pos, vel, om, sp, ["light", "heavy"], radius=[0.5, 0.6], mass=[1.0, 3.0],
                       box_x=5.0, box_z=4.0, time=12.5, step=777, theta=25.0,
                       base_positions=base, base_radius=0.5)
    path = tmp_path / "f.xyz"
    path.write_text(text)
    a = ase_io.read(str(path), format="extxyz")
    n, nb = len(pos), len(base)
    assert len(a) == n + nb
    # exact: numbers are written at full (repr) precision
    np.testing.assert_array_equal(a.get_positions(), np.concatenate([pos, base]))
    np.testing.assert_array_equal(a.arrays["velo"], np.concatenate([vel, np.zeros((nb, 3))]))
    np.testing.assert_array_equal(a.arrays["omega"], np.concatenate([om, np.zeros((nb, 3))]))
    assert list(a.arrays["type"]) == [["light", "heavy"][s] for s in sp] + ["base"] * nb
    np.testing.assert_array_equal(a.arrays["id"], np.arange(n + nb))
    np.testing.assert_array_equal(a.arrays["radius"][:n], np.where(sp == 0, 0.5, 0.6))
    np.testing.assert_array_equal(a.arrays["mass"][:n], np.where(sp == 0, 1.0, 3.0))
    assert list(a.pbc) == [True, False, True]
    lengths = a.cell.lengths()
    assert lengths[0] == 5.0 and lengths[2] == 4.0
    # the non-periodic y extent of the cell holds every sphere, from its Origin upward
    y0 = a.info["Origin"][1]
    r = a.arrays["radius"]
    assert y0 == pytest.approx(np.min(a.positions[:, 1] - r))
    assert y0 + lengths[1] == pytest.approx(np.max(a.positions[:, 1] + r))
    assert a.info["Time"] == 12.5 and a.info["step"] == 777 and a.info["theta"] == 25.0
    assert f"Properties={PROPERTIES}" in text.splitlines()[1]
    # ASE's own getters: masses from `masses`, velocities = momenta / masses
    m = np.concatenate([np.where(sp == 0, 1.0, 3.0), np.ones(nb)])
    np.testing.assert_array_equal(a.get_masses(), m)
    v = np.concatenate([vel, np.zeros((nb, 3))])
    np.testing.assert_allclose(a.get_velocities(), v, rtol=2.3e-16, atol=0)  # m v / m: 1 ulp
    np.testing.assert_array_equal(a.get_momenta(), m[:, None] * v)


def _ovito_columns(text):
    """The frame as OVITO's XYZ importer maps it: each Properties column under the standard
    property its name maps to (OVITO_PROPERTIES), the rest as custom properties."""
    lines = text.splitlines()
    spec = lines[1].split("Properties=")[1].split()[0].split(":")
    rows = [ln.split() for ln in lines[2:2 + int(lines[0])]]
    out, col = {}, 0
    for name, kind, width in zip(spec[::3], spec[1::3], spec[2::3]):
        w = int(width)
        cells = [r[col:col + w] for r in rows]
        conv = str if kind == "S" else int if kind == "I" else float
        vals = np.array([[conv(c) for c in cs] for cs in cells], dtype=object if kind == "S"
                        else float)
        out[OVITO_PROPERTIES.get(name, name)] = vals[:, 0] if w == 1 else vals
        col += w
    return out


def test_ovito_and_ase_read_the_same_particles(tmp_path):
    """OVITO's documented column names (its XYZ importer: `velo` -> Velocity, `mass` -> Mass,
    `radius` -> Radius, `omega` -> Angular Velocity, `type` -> Particle Type, `pos` -> Position,
    `id` -> Particle Identifier) and ASE's reserved ones (`pos`, `masses`, `momenta`) give the
    same positions, velocities, masses, radii, species and spins."""
    assert OVITO_PROPERTIES == {"id": "Particle Identifier", "type": "Particle Type",
                                "pos": "Position", "velo": "Velocity",
                                "omega": "Angular Velocity", "radius": "Radius", "mass": "Mass"}
    names = PROPERTIES.split(":")[::3]
    assert set(OVITO_PROPERTIES) <= set(names) and {"pos", "masses", "momenta"} <= set(names)
    rng = np.random.default_rng(5)
    pos, vel, om, sp, base = _frame(rng)
    text = extxyz_text(pos, vel, om, sp, ["light", "heavy"], radius=[0.5, 0.6], mass=[1.0, 3.0],
                       box_x=5.0, box_z=4.0, time=1.0, step=10, theta=25.0,
                       base_positions=base)
    path = tmp_path / "f.xyz"
    path.write_text(text)
    a = ase_io.read(str(path), format="extxyz")
    o = _ovito_columns(text)
    np.testing.assert_array_equal(o["Position"], a.get_positions())
    np.testing.assert_allclose(o["Velocity"], a.get_velocities(), rtol=2.3e-16, atol=0)
    np.testing.assert_array_equal(o["Mass"], a.get_masses())
    np.testing.assert_array_equal(o["Radius"], a.arrays["radius"])
    np.testing.assert_array_equal(o["Angular Velocity"], a.arrays["omega"])
    assert list(o["Particle Type"]) == list(a.arrays["type"])
    np.testing.assert_array_equal(o["Particle Identifier"], a.arrays["id"])


def test_extxyz_refuses_names_it_cannot_write():
    rng = np.random.default_rng(0)
    pos, vel, om, sp, _ = _frame(rng)
    for bad in (["light one", "heavy"], ["base", "heavy"]):
        with pytest.raises(ValueError, match="species name"):
            extxyz_text(pos, vel, om, sp, bad, [0.5, 0.5], [1, 3], 5.0, 4.0, time=0, step=0,
                        theta=0)


@pytest.mark.slow
def test_run_writes_snapshots_matching_the_final_state(tmp_path):
    """Snapshots every 0.4 of a 1.2-long flow: four files, the last one is the run's final
    state (compared with the checkpoint written at the same step), base particles included."""
    out = tmp_path / "snap"
    args = ["--set", "scene.n_particles=200", "--set", "scene.box_x=5", "--set", "scene.box_z=5",
            "--set", "time.settle_time=0.6", "--set", "time.duration=1.2",
            "--set", "sampling.window=0.3", "--set", "sampling.msd_lags=[0.1,0.2]",
            "--set", "output.checkpoint_interval=0.5", "--set", "engine.threads=2",
            "--set", "output.snapshot_interval=0.4", "--set", "output.snapshot_base=true",
            "--quiet", "--no-plot", "--output", str(out)]
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-m", "taichi_chute.run", *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    files = sorted(os.listdir(out / "snapshots"))
    assert files == [os.path.basename(snapshot_path(str(out), k)) for k in range(4)]
    assert not (out / "summary.png").exists()  # --no-plot
    from taichi_chute.io import read_checkpoint
    ck, meta = read_checkpoint(str(out / "checkpoint.npz"))
    import xarray as xr
    with xr.open_dataset(out / "profiles.nc") as ds:
        n, nb = ds.attrs["n_particles"], ds.attrs["n_base_particles"]
        sample = ds.attrs["sample_interval"]  # a whole number of steps, so ~0.1
    frames = [ase_io.read(str(out / "snapshots" / f), format="extxyz") for f in files]
    times = [f.info["Time"] for f in frames]
    # every 4th sample of the flow, from the moment of tilting
    np.testing.assert_allclose(times, [4 * k * sample for k in range(4)], rtol=1e-12, atol=1e-12)
    last = frames[-1]
    assert len(last) == n + nb
    assert last.info["step"] == meta["simulation"]["step_count"]
    np.testing.assert_array_equal(last.positions[:n], ck["positions"])
    np.testing.assert_array_equal(last.arrays["velo"][:n], ck["velocities"])
    np.testing.assert_allclose(last.get_velocities()[:n], ck["velocities"], rtol=2.3e-16, atol=0)
    np.testing.assert_array_equal(last.arrays["omega"][:n], ck["omegas"])
    assert list(last.arrays["type"][:n]) == [["light", "heavy"][s] for s in ck["species"]]
    assert set(last.arrays["type"][n:]) == {"base"}
    assert (last.positions[n:, 1] < 0).all() and not last.arrays["velo"][n:].any()
    # the bed moved between snapshots: particles flow downslope (x) after tilting
    assert (frames[-1].arrays["velo"][:n, 0].mean() > frames[0].arrays["velo"][:n, 0].mean())
    # every particle inside the periodic box in x and z
    assert (last.positions[:, 0] >= 0).all() and (last.positions[:, 0] < 5.0).all()
    assert not [f for f in os.listdir(out / "snapshots") if f.endswith(".tmp")]


def test_snapshot_interval_is_validated():
    from taichi_chute.config import ConfigError, load_config
    with pytest.raises(ConfigError, match="output.snapshot_interval.*multiple of sampling"):
        load_config(None, ["output.snapshot_interval=0.15"])
    with pytest.raises(ConfigError, match="output.snapshot_interval"):
        load_config(None, ["output.snapshot_interval=-1"])
    assert load_config(None, ["output.snapshot_interval=0"]).output.snapshot_interval == 0.0
