"""I/O layer: the Dataset schema of docs/dataset.md, the kill-safe writer, checkpoints, status."""
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import xarray as xr

from taichi_chute import io
from taichi_chute.config import SAMPLING_FIELDS, config_from_toml, load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, "docs", "dataset.md")

NY, SPECIES, LAGS = 6, ["light", "heavy"], [0.5, 1.0, 2.0]


def _doc_tables():
    """name -> (dims, units) from the Coordinates and Data variables tables of dataset.md."""
    out = {}
    section = None
    with open(DOC, encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("## "):
                section = line[3:].strip()
                continue
            if not (section and (section.startswith("Coordinates")
                                 or section.startswith("Data variables"))):
                continue
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) < 3 or not cells[0].startswith("`"):
                continue
            dims = tuple(d.strip() for d in cells[1].split(","))
            for name in re.findall(r"`(\w+)`", cells[0]):
                out[name] = (dims, cells[2])
    return out


def _coords():
    y = np.arange(NY) + 0.5
    return dict(y=y, y_bounds=np.stack([y - 0.5, y + 0.5], axis=1), species=SPECIES,
                density=[1.0, 3.0], mass=[1.0, 3.0], diameter=[1.0, 1.0], lag=LAGS)


def _window(i, variables):
    """Deterministic per-window data: every element encodes (window, variable, position)."""
    sizes = {"y": NY, "species": len(SPECIES), "lag": len(LAGS)}
    data = {}
    for k, name in enumerate(variables):
        shape = tuple(sizes[d] for d in io.VARIABLES[name][0][1:])
        data[name] = 1000.0 * i + k + np.arange(np.prod(shape), dtype=float).reshape(shape) / 100
    return data


ALL_VARS = io.variables_for_fields(SAMPLING_FIELDS)


def _attrs():
    cfg = load_config(None)
    return cfg, io.global_attrs(cfg, dt=1e-4, threads=2, arch="cpu")


def test_metadata_table_matches_dataset_doc():
    doc = _doc_tables()
    table = {**io.COORDINATES, **io.VARIABLES}
    assert set(doc) == set(table)
    for name, (dims, units) in doc.items():
        assert table[name][0] == dims, name
        assert table[name][1] == units, name
        assert table[name][2], name  # a long_name
    # every sampling field maps onto documented variables, and all are covered
    assert set(io.FIELD_VARIABLES) == set(SAMPLING_FIELDS)
    assert set(ALL_VARS) == set(io.VARIABLES)
    assert io.variables_for_fields(["velocity"]) == [
        "velocity_x", "velocity_y", "velocity_z",
        "mixture_velocity_x", "mixture_velocity_y", "mixture_velocity_z"]
    with pytest.raises(ValueError):
        io.variables_for_fields(["pressure"])


def test_schema_of_written_file(tmp_path):
    cfg, attrs = _attrs()
    path = tmp_path / "out" / io.PROFILES_NAME
    w = io.ProfileWriter(path, attrs=attrs, variables=ALL_VARS, **_coords())
    w.append([0.0, 2.0], _window(0, ALL_VARS))
    w.append([2.0, 4.0], _window(1, ALL_VARS))
    with xr.open_dataset(path) as ds:
        assert dict(ds.sizes) == {"time": 2, "y": NY, "species": 2, "bnds": 2, "lag": 3}
        assert set(ds.coords) == {"time", "time_bounds", "y", "y_bounds", "species", "density",
                                  "mass", "diameter", "lag"}
        assert set(ds.data_vars) == set(ALL_VARS)
        for name, var in ds.variables.items():
            assert var.attrs.get("units") == {**io.COORDINATES, **io.VARIABLES}[name][1], name
            assert var.attrs.get("long_name"), name
            assert var.dims == {**io.COORDINATES, **io.VARIABLES}[name][0], name
        # plain floats: no unit string may be mistaken for a CF time unit on decoding
        assert ds.time.dtype == np.float64 and ds.lag.dtype == np.float64
        np.testing.assert_array_equal(ds.time.values, [1.0, 3.0])
        np.testing.assert_array_equal(ds.time_bounds.values, [[0, 2], [2, 4]])
        np.testing.assert_array_equal(ds.y_bounds.values[:, 1] - ds.y_bounds.values[:, 0], 1.0)
        assert list(ds.species.values) == SPECIES
        np.testing.assert_array_equal(ds.density.values, [1.0, 3.0])
        assert ds.time.attrs["bounds"] == "time_bounds" and ds.y.attrs["bounds"] == "y_bounds"
        assert ds.attrs["Conventions"] == "CF-1.8"
        for key in ("title", "taichi_chute_version", "config", "arch", "precision", "dt",
                    "threads", "theta_deg", "box_x", "box_z", "strip_width",
                    "damping_convention", "created", "units_note"):
            assert key in ds.attrs, key
        assert ds.attrs["dt"] == 1e-4 and ds.attrs["theta_deg"] == 25.0
        assert ds.attrs["damping_convention"] == "gamma"
        assert config_from_toml(ds.attrs["config"]) == cfg
        np.testing.assert_array_equal(ds.msd_y.isel(time=1).values, _window(1, ALL_VARS)["msd_y"])
        assert ds.msd_y.dims == ("time", "lag", "y", "species")


def test_build_dataset_rejects_bad_shapes():
    c = _coords()
    with pytest.raises(ValueError, match="packing_fraction"):
        io.build_dataset(np.zeros((1, 2)), {"packing_fraction": np.zeros((1, NY, 3))}, **c)
    with pytest.raises(KeyError, match="pressure"):
        io.build_dataset(np.zeros((1, 2)), {"pressure": np.zeros((1, NY))}, **c)
    c.pop("lag")
    with pytest.raises(ValueError, match="lag"):
        io.build_dataset(np.zeros((1, 2)), {"msd_y": np.zeros((1, 3, NY, 2))}, **c)
    with pytest.raises(ValueError, match="y_bounds"):
        io.build_dataset(np.zeros((0, 2)), {}, **{**_coords(), "y_bounds": np.zeros((NY, 3))})


def test_writer_appends_and_rejects_bad_windows(tmp_path):
    path = tmp_path / "p.nc"
    variables = io.variables_for_fields(["packing_fraction", "center_of_mass"])
    w = io.ProfileWriter(path, variables=variables, **_coords())
    with xr.open_dataset(path) as ds:  # an empty but valid file exists from the start
        assert ds.sizes["time"] == 0 and set(ds.data_vars) == set(variables)
    for i in range(4):
        w.append([2.0 * i, 2.0 * i + 2], _window(i, variables))
        with xr.open_dataset(path) as ds:
            assert ds.sizes["time"] == i + 1
    before = path.read_bytes()
    bad = [
        ([6.0, 8.0], _window(4, variables)),                          # overlaps window 3
        ([8.0, 8.0], _window(4, variables)),                          # empty window
        ([8.0, 10.0], {**_window(4, variables), "stress_xx": np.zeros(NY)}),  # extra variable
        ([8.0, 10.0], {"packing_fraction": np.zeros((NY, 2))}),       # missing variable
        ([8.0, 10.0], {**_window(4, variables), "center_of_mass_y": np.zeros(3)}),  # shape
    ]
    for tb, data in bad:
        with pytest.raises(ValueError):
            w.append(tb, data)
    assert w.n_windows == 4
    assert path.read_bytes() == before
    buf = _window(4, variables)
    w.append([8.0, 10.0], buf)
    buf["packing_fraction"][:] = -1  # the writer copied; reusing a buffer must not leak in
    w.append([10.0, 12.0], _window(5, variables))
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(ds.packing_fraction.isel(time=4),
                                      _window(4, variables)["packing_fraction"])
        np.testing.assert_array_equal(ds.time.values, np.arange(6) * 2.0 + 1)
    assert not os.path.exists(str(path) + ".tmp")


def test_writer_without_variables_fixes_them_at_first_window(tmp_path):
    path = tmp_path / "p.nc"
    w = io.ProfileWriter(path, **_coords())
    assert not path.exists()
    w.append([0, 1], _window(0, ["stress_yy"]))
    with xr.open_dataset(path) as ds:
        assert list(ds.data_vars) == ["stress_yy"]
    with pytest.raises(ValueError):
        w.append([1, 2], _window(1, ["stress_yy", "stress_xy"]))


def test_nan_survives(tmp_path):
    path = tmp_path / "p.nc"
    w = io.ProfileWriter(path, variables=["velocity_x"], **_coords())
    v = np.ones((NY, 2))
    v[-1, :] = np.nan  # empty strips at the free surface
    w.append([0, 1], {"velocity_x": v})
    with xr.open_dataset(path) as ds:
        np.testing.assert_array_equal(np.isnan(ds.velocity_x.values[0]), np.isnan(v))


def test_resume_truncates_to_checkpoint(tmp_path):
    _, attrs = _attrs()
    path = tmp_path / "p.nc"
    w = io.ProfileWriter(path, attrs=attrs, variables=ALL_VARS, **_coords())
    for i in range(5):
        w.append([i, i + 1.0], _window(i, ALL_VARS))
    with xr.open_dataset(path) as ds:
        created = ds.attrs["created"]
    with pytest.raises(ValueError):
        io.ProfileWriter.resume(path, 6)
    r = io.ProfileWriter.resume(path, 3)
    assert r.n_windows == 3
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == 3
    r.append([3.0, 4.0], _window(33, ALL_VARS))
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == 4
        assert ds.attrs["created"] == created and ds.attrs["config"] == attrs["config"]
        for i, src in enumerate([0, 1, 2, 33]):
            for name in ALL_VARS:
                np.testing.assert_array_equal(ds[name].isel(time=i).values,
                                              _window(src, ALL_VARS)[name], err_msg=name)
        assert list(ds.species.values) == SPECIES
        np.testing.assert_array_equal(ds.lag.values, LAGS)


CHILD = textwrap.dedent("""
    import sys, numpy as np
    sys.path.insert(0, {tests!r})
    from test_io import _coords, _window, ALL_VARS
    from taichi_chute import io
    w = io.ProfileWriter({path!r}, variables=ALL_VARS, **_coords())
    print("ready", flush=True)
    for i in range(100000):
        w.append([float(i), i + 1.0], _window(i, ALL_VARS))
        print(i + 1, flush=True)
""")


@pytest.mark.parametrize("kill_after", [3, 11, 26])
def test_sigkill_leaves_every_finished_window(tmp_path, kill_after):
    path = str(tmp_path / "profiles.nc")
    code = CHILD.format(tests=os.path.dirname(os.path.abspath(__file__)), path=path)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "ready"
        done = 0
        while done < kill_after:
            line = proc.stdout.readline()
            assert line, "child died"
            done = int(line)
        # land the kill at a different point inside the next rewrite each time
        time.sleep((kill_after % 7) * 0.003)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    with xr.open_dataset(path) as ds:
        n = ds.sizes["time"]
        # the child may have finished one more window than it managed to report
        assert done <= n <= done + 1
        np.testing.assert_array_equal(ds.time_bounds.values[:, 0], np.arange(n))
        for i in range(n):
            for name in ("packing_fraction", "stress_yy", "msd_y", "center_of_mass_y"):
                np.testing.assert_array_equal(ds[name].isel(time=i).values,
                                              _window(i, ALL_VARS)[name])
    # a resumed run picks up from the file whatever the kill left behind
    r = io.ProfileWriter.resume(path, done)
    r.append([float(done), done + 1.0], _window(done, ALL_VARS))
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == done + 1
    assert not os.path.exists(path + ".tmp")


# ---- checkpoints --------------------------------------------------------------------------

def test_checkpoint_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(12345)
    x = rng.standard_normal((500, 3))
    x[0] = [np.nan, -0.0, 5e-324]  # NaN, negative zero and a subnormal must all survive
    arrays = {
        "x": x,
        "v": rng.standard_normal((500, 3)).astype(np.float32),
        "omega": rng.standard_normal((500, 3)),
        "history": rng.standard_normal((500, 16, 3)),
        "partner": rng.integers(-1, 500, (500, 16), dtype=np.int32),
        "species": rng.integers(0, 2, 500, dtype=np.int8),
        "fixed": rng.random(500) < 0.1,
        "step": np.array(2 ** 62 + 7, dtype=np.uint64),
    }
    gen = np.random.default_rng(987)
    gen.standard_normal(17)
    meta = {"step": 123456789, "time": 12.3456789012345678, "phase": "flow",
            "rng": io.rng_state(gen), "n_windows": 4, "np_int": np.int64(3),
            "np_float": np.float32(0.5)}
    path = tmp_path / io.CHECKPOINT_NAME
    io.write_checkpoint(str(path), arrays, meta)
    assert not os.path.exists(str(path) + ".tmp")
    back, meta2 = io.read_checkpoint(str(path))
    assert set(back) == set(arrays)
    for k, a in arrays.items():
        assert back[k].dtype == a.dtype and back[k].shape == a.shape, k
        assert back[k].tobytes() == a.tobytes(), k
    assert meta2["time"] == meta["time"] and meta2["step"] == meta["step"]
    assert meta2["np_int"] == 3 and meta2["np_float"] == 0.5
    assert json.loads(json.dumps(meta2)) == meta2
    # the restored generator continues the same stream
    g2 = io.rng_from_state(meta2["rng"])
    np.testing.assert_array_equal(g2.standard_normal(1000), gen.standard_normal(1000))
    # the engine's own restore path: assign the state to an existing generator
    g3 = np.random.default_rng(0)
    g3.bit_generator.state = meta2["rng"]
    assert g3.integers(0, 2 ** 63) == io.rng_from_state(meta2["rng"]).integers(0, 2 ** 63)


def test_checkpoint_replace_is_atomic(tmp_path, monkeypatch):
    path = str(tmp_path / "checkpoint.npz")
    io.write_checkpoint(path, {"x": np.arange(10.0)}, {"step": 1})
    real = np.savez

    def dies_halfway(fh, **arrays):
        fh.write(b"PK\x03\x04 partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", dies_halfway)
    with pytest.raises(OSError):
        io.write_checkpoint(path, {"x": np.arange(20.0)}, {"step": 2})
    monkeypatch.setattr(np, "savez", real)
    arrays, meta = io.read_checkpoint(path)
    assert meta == {"step": 1} and arrays["x"].size == 10
    assert os.listdir(tmp_path) == ["checkpoint.npz"]
    with pytest.raises(ValueError):
        io.write_checkpoint(path, {"__meta__": np.zeros(1)}, {})
    with pytest.raises(TypeError):
        io.write_checkpoint(path, {"o": np.array([{}], dtype=object)}, {})
    assert io.read_checkpoint(path)[1] == {"step": 1}


def test_profiles_replace_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "p.nc"
    w = io.ProfileWriter(path, variables=["stress_yy"], **_coords())
    w.append([0, 1], _window(0, ["stress_yy"]))
    before = path.read_bytes()

    def broken(self, target, *a, **k):
        with open(target, "wb") as fh:  # a half-written file wherever the writer aimed
            fh.write(b"\x89HDF\r\n partial")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError):
        w.append([1, 2], _window(1, ["stress_yy"]))
    monkeypatch.undo()
    assert path.read_bytes() == before and w.n_windows == 1
    assert sorted(os.listdir(tmp_path)) == ["p.nc"]
    w.append([1, 2], _window(1, ["stress_yy"]))
    with xr.open_dataset(path) as ds:
        assert ds.sizes["time"] == 2


# ---- status.json --------------------------------------------------------------------------

def test_status(tmp_path):
    d = str(tmp_path / "run")
    assert io.read_status(d) is None
    io.write_status(d, "running", wall_time=1.5, sim_time=3.0, eta=float("inf"),
                    step=np.int64(10))
    s = io.read_status(d)
    assert s["state"] == "running" and s["error"] is None and s["wall_time"] == 1.5
    assert s["sim_time"] == 3.0 and s["eta"] is None and s["step"] == 10 and "updated" in s
    io.write_status(d, "failed", error="ConfigError: scene.theta: bad", wall_time=2.0)
    s = io.read_status(d)
    assert s["state"] == "failed" and s["error"].startswith("ConfigError")
    with open(os.path.join(d, io.STATUS_NAME)) as fh:
        json.loads(fh.read())  # strict JSON
    with pytest.raises(ValueError):
        io.write_status(d, "done")
    assert os.listdir(d) == [io.STATUS_NAME]


def test_run_paths():
    p = io.run_paths("out/x")
    assert p.profiles == os.path.join("out/x", "profiles.nc")
    assert p.checkpoint.endswith("checkpoint.npz") and p.status.endswith("status.json")
    assert p.config.endswith("config.toml")


def test_a_run_resumed_under_another_revision_records_where_it_took_over(tmp_path, monkeypatch):
    _, attrs = _attrs()
    path = tmp_path / "p.nc"
    monkeypatch.setattr(io, "git_revision", lambda: "aaa")
    w = io.ProfileWriter(path, attrs=attrs, variables=ALL_VARS, **_coords())
    for i in range(4):
        w.append([i, i + 1.0], _window(i, ALL_VARS))
    io.ProfileWriter.resume(path, 4).append([4.0, 5.0], _window(4, ALL_VARS))
    with xr.open_dataset(path) as ds:  # same revision: nothing to record
        assert ds.attrs["git_revision"] == "aaa" and "git_revision_history" not in ds.attrs
    monkeypatch.setattr(io, "git_revision", lambda: "bbb")
    io.ProfileWriter.resume(path, 3).append([3.0, 4.0], _window(3, ALL_VARS))
    monkeypatch.setattr(io, "git_revision", lambda: "ccc")
    io.ProfileWriter.resume(path, 4)
    with xr.open_dataset(path) as ds:
        assert ds.attrs["git_revision"] == "ccc"
        assert ds.attrs["git_revision_history"] == ("aaa from window 0; bbb from window 3; "
                                                    "ccc from window 4")
