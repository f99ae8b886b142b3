"""python -m analysis.ingest: readers, units and axes, the windows, and the refusals.

Synthetic trajectories (tests/ingest_helpers.py) written in each format must give the same
Dataset; every refusal is exit status 2 with one line on stderr naming the file and the problem,
and leaves nothing behind. The engine's own snapshots against the runner's Dataset are in
tests/test_ingest_engine.py, the LAMMPS round trip in tests/test_ingest_lammps.py.
"""
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ingest_helpers as H  # noqa: E402

from analysis.ingest.__main__ import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPECIES = ["--species", "1=light:1.0", "2=heavy:3.0"]
# 9 strips hold every synthetic sphere whole (0.5 <= y <= 7.5)
COMMON = SPECIES + ["--theta", "25", "--window", "0.3", "--strips", "9"]


def _run(capsys, *args):
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _ingest(capsys, tmp_path, files, *extra, name="out"):
    out = tmp_path / name
    rc, o, err = _run(capsys, *files, *COMMON, "--dt", H.DT, *extra, "--out", out)
    assert rc == 0, err
    return xr.open_dataset(out / "profiles.nc").load()


def _equal(a, b, rtol=0.0):
    assert set(a.data_vars) == set(b.data_vars)
    for c in ("time", "time_bounds", "y", "y_bounds", "fraction", "density", "mass",
              "diameter"):
        np.testing.assert_array_equal(a[c].values, b[c].values)
    for v in a.data_vars:
        x, y = a[v].values, b[v].values
        assert np.array_equal(np.isnan(x), np.isnan(y)), v
        scale = np.nanmax(np.abs(x))
        np.testing.assert_allclose(np.nan_to_num(y), np.nan_to_num(x), rtol=0,
                                   atol=rtol * scale, err_msg=v)


@pytest.fixture(scope="module")
def traj():
    return H.trajectory()


def test_lammps_dump_gives_the_schema(capsys, tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "all.dump", H.lammps_text(frames))
    ds = _ingest(capsys, tmp_path, [f], "--msd-lags", "0.1", "0.2")
    # frames at steps 0..600 every 0.1: step 0 is the tilt, samples 1..6 make two windows
    np.testing.assert_array_equal(ds.time_bounds.values, [[0.0, 0.3], [0.3, 0.6]])
    np.testing.assert_array_equal(ds.time.values, [0.15, 0.45])
    assert list(ds.species.values) == ["light", "heavy"]
    np.testing.assert_array_equal(ds.fraction.values, [0.5, 0.5])
    np.testing.assert_array_equal(ds.mass.values, [1.0, 3.0])
    np.testing.assert_array_equal(ds.density.values, [1.0, 3.0])
    assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["schema_version"] == 2
    assert ds.attrs["theta_deg"] == 25.0 and ds.attrs["box_x"] == 5.0
    assert ds.attrs["sample_steps"] == 100 and ds.attrs["window_steps"] == 300
    assert ds.attrs["time_coordinates"].startswith("exact")
    for name in ds.variables:
        assert "units" in ds[name].attrs or name == "species", name
    assert "stress_yy" not in ds and "msd_y" in ds and "kinetic_energy_rotational" in ds
    # every sphere lies inside the strips: they hold its whole volume
    vol = (ds.packing_fraction.sum(("y", "species")) * 5.0 * 5.0 * ds.attrs["strip_width"])
    np.testing.assert_allclose(vol.values, len(types) * math.pi / 6, rtol=1e-12)
    # centre of mass: the mean height of each species over the window's three frames
    s1 = [fr["pos"][fr["types"] == 1, 1].mean() for fr in frames[1:4]]
    assert ds.center_of_mass_y.sel(species="light").values[0] == pytest.approx(np.mean(s1),
                                                                               rel=1e-14)
    ke = [0.5 * 3.0 * (fr["vel"][fr["types"] == 2] ** 2).sum() for fr in frames[4:7]]
    assert float(ds.kinetic_energy_translational.sel(species="heavy")[1]) == pytest.approx(
        np.mean(ke), rel=1e-13)
    kr = [0.5 * 0.4 * 0.25 * (fr["omega"][fr["types"] == 1] ** 2).sum() for fr in frames[1:4]]
    assert float(ds.kinetic_energy_rotational.sel(species="light")[0]) == pytest.approx(
        np.mean(kr), rel=1e-13)


def test_msd_follows_ids_across_shuffled_rows(capsys, tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "all.dump", H.lammps_text(frames))
    ds = _ingest(capsys, tmp_path, [f], "--msd-lags", "0.1")
    # by hand: window 1 holds samples 4, 5, 6; lag 1 pairs each with the sample before it
    by_id = [dict(zip(fr["ids"], fr["pos"][:, 1])) for fr in frames]
    typ = dict(zip(frames[0]["ids"], frames[0]["types"]))
    num = np.zeros((ds.sizes["y"], 2))
    den = np.zeros_like(num)
    for t in (4, 5, 6):
        for i, y0 in by_id[t - 1].items():
            k = int(math.floor(y0))
            num[k, typ[i] - 1] += (by_id[t][i] - y0) ** 2
            den[k, typ[i] - 1] += 1
    with np.errstate(invalid="ignore"):
        want = np.where(den > 0, num / den, np.nan)
    np.testing.assert_allclose(ds.msd_y.isel(time=1, lag=0).values, want, rtol=1e-13)


def test_one_file_many_files_gzip_and_mercury_agree(capsys, tmp_path, traj):
    types, frames = traj
    one = _ingest(capsys, tmp_path, [H.write(tmp_path / "all.dump", H.lammps_text(frames))],
                  name="one")
    d = tmp_path / "many"
    d.mkdir()
    for fr in frames:  # unpadded names: dump.600.gz must come after dump.100.gz
        H.write(d / f"dump.{fr['step']}.gz", H.lammps_text([fr]))
    many = _ingest(capsys, tmp_path, [str(d / "dump.*.gz")], name="many")
    _equal(one, many)
    merc = H.write(tmp_path / "chute.data", H.mercury_text(frames))
    rc, _, err = _run(capsys, merc, *COMMON, "--species", "0=light:1.0", "1=heavy:3.0",
                      "--out", tmp_path / "merc")
    assert rc == 0, err
    mds = xr.open_dataset(tmp_path / "merc" / "profiles.nc").load()
    _equal(one, mds)
    assert mds.attrs["ingest_format"] == "mercury"


def test_ase_extended_xyz_agrees(capsys, tmp_path, traj):
    ase = pytest.importorskip("ase")
    import ase.io
    types, frames = traj
    path = tmp_path / "traj.extxyz"
    images = []
    for fr in frames:
        a = ase.Atoms(symbols=["H" if t == 1 else "He" for t in fr["types"]],
                      positions=fr["pos"], cell=[H.BOX[0], 12.0, H.BOX[1]],
                      pbc=[True, False, True])
        a.set_masses([H.DENSITY[t] for t in fr["types"]])
        a.set_velocities(fr["vel"])
        a.arrays["id"] = fr["ids"]
        a.arrays["radius"] = np.full(len(a), 0.5)
        a.arrays["omega"] = fr["omega"]
        a.info["Time"] = fr["step"] * H.DT
        images.append(a)
    ase.io.write(str(path), images, format="extxyz")
    rc, _, err = _run(capsys, path, "--species", "H=light:1.0", "He=heavy:3.0", "--theta", "25",
                      "--window", "0.3", "--strips", "9", "--out", tmp_path / "ase")
    assert rc == 0, err
    got = xr.open_dataset(tmp_path / "ase" / "profiles.nc").load()
    ref = _ingest(capsys, tmp_path, [H.write(tmp_path / "all.dump", H.lammps_text(frames))])
    # ASE writes 8 decimals and velocities as momenta / masses
    _equal(ref, got, rtol=1e-7)


def test_units_axes_and_base_convert(capsys, tmp_path, traj):
    """The same states in a z-normal chute with d = 2 length units, g = 9.81, the base's top at
    z = 3 and per-atom masses in another unit give the same Dataset."""
    types, frames = traj
    ref = _ingest(capsys, tmp_path, [H.write(tmp_path / "a.dump", H.lammps_text(frames))],
                  "--msd-lags", "0.1", name="ref")
    D, G = 2.0, 9.81
    T = math.sqrt(D / G)
    text = H.lammps_text(frames, length=D, speed=math.sqrt(G * D), spin=math.sqrt(G / D),
                         normal_z=True, base=3.0, mass_unit=2650.0, flags="pp pp mm")
    f = H.write(tmp_path / "z.dump", text)
    rc, _, err = _run(capsys, f, *COMMON, "--dt", H.DT * T, "--normal-axis", "z",
                      "--gravity", G, "--base", 3.0, "--msd-lags", "0.1", "--out",
                      tmp_path / "z")
    assert rc == 0, err
    got = xr.open_dataset(tmp_path / "z" / "profiles.nc").load()
    _equal(ref, got, rtol=1e-12)
    assert got.attrs["ingest_axes"].startswith("x (flow) = file x, y (normal) = file z")


def test_base_type_sets_the_origin_and_ignored_types_drop(capsys, tmp_path, traj):
    """Frozen base spheres (type 3) whose highest top is at 2.0 in the file's frame, and wall
    particles (type 4), dropped: the flowing particles, shifted by 2, give the same Dataset."""
    types, frames = traj
    ref = _ingest(capsys, tmp_path, [H.write(tmp_path / "a.dump", H.lammps_text(frames))],
                  name="ref")
    rng = np.random.default_rng(1)
    nb = 25
    base = np.column_stack([rng.random(nb) * 5.0, 1.5 - rng.random(nb) * 0.8,
                            rng.random(nb) * 5.0])
    base[3, 1] = 1.5  # the highest centre: its top, 2.0, is y = 0
    shifted = []
    for fr in frames:
        n = len(fr["ids"])
        shifted.append({"step": fr["step"],
                        "ids": np.concatenate([fr["ids"], n + 1 + np.arange(nb + 2)]),
                        "types": np.concatenate([fr["types"], [3] * nb, [4, 4]]),
                        "pos": np.concatenate([fr["pos"] + [0.0, 2.0, 0.0], base,
                                               [[1.0, 11.0, 1.0], [2.0, 11.0, 2.0]]]),
                        "vel": np.concatenate([fr["vel"], np.zeros((nb + 2, 3))]),
                        "omega": np.concatenate([fr["omega"], np.zeros((nb + 2, 3))])})
    f = H.write(tmp_path / "b.dump", H.lammps_text(shifted))
    got = _ingest(capsys, tmp_path, [f], "--base-type", "3", "--ignore-type", "4", name="base")
    _equal(ref, got, rtol=1e-14)
    assert got.attrs["n_base_particles"] == nb and got.attrs["ingest_base"] == 2.0
    assert got.attrs["n_particles"] == len(types)


def test_options_file_equals_command_line(capsys, tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "all.dump", H.lammps_text(frames))
    ref = _ingest(capsys, tmp_path, [f], "--msd-lags", "0.1", name="cli")
    toml = tmp_path / "ingest.toml"
    toml.write_text(f'files = ["{f}"]\ntheta = 25\nwindow = 0.3\ndt = {H.DT!r}\n'
                    'msd_lags = [0.1]\narrangement = "mixed"\nstrips = 9\n'
                    '[species]\n"1" = "light:1.0"\n"2" = { name = "heavy", density = 3.0 }\n')
    rc, _, err = _run(capsys, "--config", toml, "--out", tmp_path / "toml")
    assert rc == 0, err
    got = xr.open_dataset(tmp_path / "toml" / "profiles.nc").load()
    _equal(ref, got)
    assert got.attrs["arrangement"] == "mixed"


def test_frames_denser_than_the_sample_interval_and_a_late_start(capsys, tmp_path):
    """Frames every 0.05 are subsampled to the requested 0.1; a dump starting after the tilt
    begins with its first whole window."""
    types, frames = H.trajectory(frames=16)
    for k, fr in enumerate(frames):
        fr["step"] = 200 + k * 50
    f = H.write(tmp_path / "d.dump", H.lammps_text(frames))
    ds = _ingest(capsys, tmp_path, [f], "--sample-interval", "0.1")
    # steps 200..950: samples 2..9; the first whole window is samples 4-6 (t 0.3-0.6), then 7-9
    np.testing.assert_array_equal(ds.time_bounds.values, [[0.3, 0.6], [0.6, 0.9]])
    s = [fr["pos"][fr["types"] == 2, 1].mean() for fr in frames if fr["step"] in (700, 800, 900)]
    assert float(ds.center_of_mass_y.sel(species="heavy")[1]) == pytest.approx(np.mean(s),
                                                                               rel=1e-14)


def test_shrink_wrapped_normal_axis_may_move(capsys, tmp_path, traj):
    types, frames = traj

    def grow(fr, lo, hi):
        return lo, [hi[0], hi[1] + 0.01 * fr["step"], hi[2]]

    f = H.write(tmp_path / "mm.dump", H.lammps_text(frames, box=grow, flags="pp mm pp"))
    _ingest(capsys, tmp_path, [f])


def test_import_and_run_do_not_import_taichi(tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "all.dump.gz", H.lammps_text(frames))
    code = (
        "import sys, runpy\n"
        "import analysis.ingest\n"
        "assert 'taichi' not in sys.modules, 'import'\n"
        f"sys.argv = ['analysis.ingest', {str(f)!r}, '--species', '1=light:1', '2=heavy:3',"
        f" '--theta', '25', '--window', '0.3', '--dt', '0.001', '--msd-lags', '0.1',"
        f" '--out', {str(tmp_path / 'o')!r}]\n"
        "try:\n"
        "    runpy.run_module('analysis.ingest', run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        "bad = sorted(m for m in sys.modules if m == 'taichi' or m.startswith('taichi.'))\n"
        "assert not bad, bad\n"
        "print('ok')\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=300)
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), p.stderr[-2000:]
    assert (tmp_path / "o" / "profiles.nc").exists()


# ---- refusals -------------------------------------------------------------------------------

def _refused(capsys, tmp_path, files, *extra, expect, name=None):
    out = tmp_path / "out"
    rc, o, err = _run(capsys, *files, *COMMON, "--dt", H.DT, *extra, "--out", out)
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    for e in expect:
        assert e in lines[0], lines[0]
    if name is not None:
        assert name in lines[0], lines[0]
    assert not out.exists()
    assert not [p for p in tmp_path.rglob("*.tmp")]
    return lines[0]


def _cut_block(text, step, keep):
    """The text with the ATOMS block of ``step`` cut to ``keep`` lines."""
    lines = text.splitlines(keepends=True)
    i = lines.index(f"{step}\n")
    a = next(j for j in range(i, len(lines)) if lines[j].startswith("ITEM: ATOMS")) + 1
    n = int(lines[i + 2])
    return "".join(lines[:a + keep] + lines[a + n:])


def test_refuses_a_block_shorter_than_its_header(capsys, tmp_path, traj):
    types, frames = traj
    text = _cut_block(H.lammps_text(frames), 300, 59)
    f = H.write(tmp_path / "short.dump", text)
    _refused(capsys, tmp_path, [f], expect=["truncated", "step 300", "59 atom lines",
                                            "says 60"], name="short.dump")


def test_refuses_a_file_cut_at_a_line_end_or_mid_line(capsys, tmp_path, traj):
    types, frames = traj
    text = H.lammps_text(frames)
    f = H.write(tmp_path / "end.dump", "".join(text.splitlines(keepends=True)[:-20]))
    _refused(capsys, tmp_path, [f], expect=["truncated", "step 600 has 40 atom lines"],
             name="end.dump")
    cut = text[:-25]  # the last atom line loses its end and its newline
    g = H.write(tmp_path / "mid.dump", cut)
    _refused(capsys, tmp_path, [g], expect=["truncated", "cut off"], name="mid.dump")


def test_refuses_a_truncated_gzip_file(capsys, tmp_path, traj):
    types, frames = traj
    d = tmp_path / "gz"
    d.mkdir()
    for fr in frames:
        H.write(d / f"dump.{fr['step']}.gz", H.lammps_text([fr]))
    raw = (d / "dump.500.gz").read_bytes()
    (d / "dump.500.gz").write_bytes(raw[:len(raw) // 2])
    _refused(capsys, tmp_path, [str(d / "dump.*.gz")], expect=["gzip"], name="dump.500.gz")


def test_refuses_missing_velocity_columns(capsys, tmp_path, traj):
    types, frames = traj
    cols = ("id", "type", "x", "y", "z", "vy", "vz", "radius")
    f = H.write(tmp_path / "novx.dump", H.lammps_text(frames, columns=cols))
    _refused(capsys, tmp_path, [f], expect=["no vx column", "step 0"], name="novx.dump")


def test_refuses_a_box_that_changes(capsys, tmp_path, traj):
    types, frames = traj

    def wobble(fr, lo, hi):
        return lo, ([hi[0] + 0.5, hi[1], hi[2]] if fr["step"] == 400 else hi)

    f = H.write(tmp_path / "box.dump", H.lammps_text(frames, box=wobble))
    line = _refused(capsys, tmp_path, [f], expect=["box changes between timesteps",
                                                   "assumes a fixed box", "step 400"],
                    name="box.dump")
    assert "x: [0.0, 5.0]" in line

    def grow(fr, lo, hi):  # a periodic normal axis may not move either
        return lo, [hi[0], hi[1] + 0.01 * fr["step"], hi[2]]

    g = H.write(tmp_path / "pp.dump", H.lammps_text(frames, box=grow, flags="pp pp pp"))
    _refused(capsys, tmp_path, [g], expect=["box changes", "y: "], name="pp.dump")


def test_refuses_timesteps_out_of_order(capsys, tmp_path, traj):
    types, frames = traj
    swapped = frames[:2] + [frames[3], frames[2]] + frames[4:]
    f = H.write(tmp_path / "order.dump", H.lammps_text(swapped))
    _refused(capsys, tmp_path, [f], expect=["out of order", "step 200 follows step 300"],
             name="order.dump")
    dup = frames[:3] + [frames[2]] + frames[3:]
    g = H.write(tmp_path / "dup.dump", H.lammps_text(dup))
    _refused(capsys, tmp_path, [g], expect=["out of order", "step 200 follows step 200"])


def test_refuses_unknown_types(capsys, tmp_path, traj):
    types, frames = traj
    frames = [dict(fr) for fr in frames]
    t = frames[3]["types"].copy()
    t[5] = 3
    frames[3]["types"] = t
    f = H.write(tmp_path / "type.dump", H.lammps_text(frames))
    _refused(capsys, tmp_path, [f], expect=["type 3 is not in the species mapping",
                                            "step 300", "--ignore-type 3"], name="type.dump")


def test_refuses_a_missing_sample(capsys, tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "gap.dump", H.lammps_text(frames[:3] + frames[4:]))
    _refused(capsys, tmp_path, [f], expect=["no frame for sample 3"], name="gap.dump")


def test_refuses_inconsistent_masses_and_bad_options(capsys, tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "all.dump", H.lammps_text(frames))
    out = tmp_path / "out"
    rc, _, err = _run(capsys, f, "--species", "1=light:1.0", "2=heavy:2.0", "--theta", "25",
                      "--window", "0.3", "--dt", H.DT, "--out", out)
    assert rc == 2 and "mass column" in err and "all.dump" in err and not out.exists()
    for args, text in ((["--theta", "95"], "--theta: 95.0 is out of range; allowed: 0 <= "),
                       (["--window", "0.25"], "not a whole number of sample intervals"),
                       (["--fields", "stress"], "contact forces"),
                       (["--fields", "msd"], "msd needs --msd-lags"),
                       (["--msd-lags", "0.5"], "--msd-lags[0]: 0.5 is out of range"),
                       (["--normal-axis", "x"], "also the flow axis")):
        rc, _, err = _run(capsys, f, *COMMON, "--dt", H.DT, *args, "--out", out)
        assert rc == 2 and text in err and len(err.strip().splitlines()) == 1, (args, err)
        assert not out.exists()


def test_exit_status_from_the_command_line(tmp_path, traj):
    types, frames = traj
    f = H.write(tmp_path / "novx.dump", H.lammps_text(
        frames, columns=("id", "type", "x", "y", "z", "vy", "vz")))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-m", "analysis.ingest", str(f), *COMMON, "--dt", "0.001",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        f"error: {f}: step 0: no vx column (velocities are needed for every profile but the "
        "packing fraction); the dump has: id type x y z vy vz"]
    assert not (tmp_path / "o").exists()
