"""Cross-backend equivalence: one saved state stepped on the CPU and on the test backend.

Each backend runs in its own process (``tests/cross_backend.py``: Taichi initialises once per
process). With ``--arch vulkan`` (or cuda, metal) the test backend's f64 steps are compared with
both CPU strategies, its f32 steps with its f64 ones, and a run's checkpoint is carried from
the CPU to the test backend and back. On the CPU backend the two CPU strategies are compared
(each pair once with scatter, the default; the GPU path's full list, evaluated from both sides
into slot-major rows), which is what a GPU backend must reproduce.

Measured on lavapipe (Mesa's CPU Vulkan driver), 200 steps of the four cases (docs/physics.md):
RMS position differences <= 1.7e-15 d, velocities <= 9.2e-14, spins <= 2.8e-13 sqrt(g/d),
the same size as the two CPU strategies' own differences (the order of the sums); f32 against
f64 on Vulkan: positions 1e-5 to 3e-5 d, velocities 4e-4 to 1.6e-3.
"""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cross_backend as cb

pytestmark = pytest.mark.slow

DRIVER = Path(__file__).with_name("cross_backend.py")
ROOT = Path(__file__).resolve().parents[1]
STEPS = 200
#: f64 round-off after STEPS steps, with room for other drivers' rounding (fused multiply-adds);
#: the layout fault this guards against gave 2e-3 in the velocities, and f32 gives 1e-5 d
ROUND_OFF = {"positions": 1e-11, "velocities": 1e-9, "omegas": 1e-9}


def _run(args, timeout=900):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("XDG_RUNTIME_DIR", "/tmp")  # lavapipe warns without one
    out = subprocess.run([sys.executable, *map(str, args)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{args} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


@pytest.fixture(scope="module")
def stepped(tmp_path_factory, test_arch):
    """The saved states and every backend's stepped ones: {label: directory}."""
    root = tmp_path_factory.mktemp("cross_backend")
    _run([DRIVER, "prepare", root / "saved"])
    runs = {"cpu": ["cpu", "f64"], "cpu-gpu-path": ["cpu", "f64", "--gpu-path"]}
    if test_arch != "cpu":
        if test_arch != "metal":
            runs[test_arch] = [test_arch, "f64"]
        runs[test_arch + "-f32"] = [test_arch, "f32"]
    out = {}
    for label, (arch, precision, *flags) in runs.items():
        _run([DRIVER, "advance", root / "saved", arch, precision, STEPS, root / label, *flags])
        out[label] = root / label
    return out


def _load(directory, case):
    return dict(np.load(Path(directory) / f"{case}.npz"))


def _rms(a, b, key):
    return float(np.sqrt(np.mean((a["state_" + key] - b["state_" + key]) ** 2)))


def _pairs(stepped, test_arch):
    """(reference, compared) labels held to f64 round-off."""
    if test_arch == "cpu":
        return [("cpu", "cpu-gpu-path")]
    if test_arch == "metal":
        return []
    return [("cpu", test_arch), ("cpu-gpu-path", test_arch)]


@pytest.mark.parametrize("case", list(cb.CASES))
def test_scene_built_from_a_config_is_the_same_on_every_backend(stepped, case):
    """The scene is made on the host (numpy's generator), never with a backend's RNG."""
    ref = _load(stepped["cpu"], case)
    for label, d in stepped.items():
        other = _load(d, case)
        for key in ("scene_positions", "scene_species", "scene_velocities",
                    "scene_base_positions"):
            assert np.array_equal(ref[key], other[key]), (label, key)


@pytest.mark.parametrize("case", list(cb.CASES))
def test_steps_agree_to_round_off(stepped, test_arch, case):
    pairs = _pairs(stepped, test_arch)
    if not pairs:
        pytest.skip("metal has no f64: its f32 steps are compared with the CPU's below")
    for ref_label, label in pairs:
        ref, other = _load(stepped[ref_label], case), _load(stepped[label], case)
        # the compared steps rebuild the list and re-sort the slots, at the same steps
        assert ref["rebuilds"] >= 2 and ref["sorts"] >= 1
        assert (other["rebuilds"], other["sorts"]) == (ref["rebuilds"], ref["sorts"])
        assert np.array_equal(ref["state_species"], other["state_species"])
        assert np.array_equal(ref["state_slot_order"], other["state_slot_order"])
        for key, bound in ROUND_OFF.items():
            assert _rms(ref, other, key) < bound, (ref_label, label, key, _rms(ref, other, key))
        # still in flow: a frozen or exploded state would agree too
        speed = np.sqrt(np.mean(ref["state_velocities"] ** 2))
        assert 0.05 < speed < 10.0


@pytest.mark.parametrize("case", list(cb.CASES))
def test_f32_on_the_device_follows_f64(stepped, test_arch, case):
    """The f32 path (Metal has no f64) on a real GPU API: within f32's own spread of f64."""
    if test_arch == "cpu":
        pytest.skip("f32 on a GPU API: run with --arch vulkan (or cuda, metal)")
    f64 = _load(stepped["cpu" if test_arch == "metal" else test_arch], case)
    f32 = _load(stepped[test_arch + "-f32"], case)
    dx = _rms(f64, f32, "positions")
    dv = _rms(f64, f32, "velocities")
    # measured 1e-5..3e-5 d and 4e-4..1.6e-3 after 200 steps on lavapipe; an f32 run that
    # silently ran f64 would be at round-off, one with a wrong force far off
    assert 1e-9 < dx < 1e-3, dx
    assert dv < 2e-2, dv
    assert f32["rebuilds"] == f64["rebuilds"]


def _runner(out, *sets, resume=False):
    args = ["-m", "taichi_chute.run", "runs/default.toml", "--quiet", "--no-plot",
            "--output", out]
    small = {"scene.n_particles": 240, "scene.box_x": 6.0, "scene.box_z": 6.0,
             "time.settle_time": 0.1, "sampling.sample_interval": 0.02,
             "sampling.window": 0.1, "output.checkpoint_interval": 0.1,
             "output.snapshot_interval": 0, "sampling.msd_lags": "[0.02]"}
    for k, v in small.items():
        args += ["--set", f"{k}={v}"]
    for s in sets:
        args += ["--set", s]
    if resume:
        args.append("--resume")
    return _run(args)


def test_a_checkpoint_moves_between_backends(tmp_path, test_arch):
    """Start on the CPU and go on on the device, and the other way round: the Dataset is the
    one-backend run's to round-off."""
    if test_arch == "cpu":
        pytest.skip("moves a checkpoint to a GPU backend: run with --arch vulkan (or cuda)")
    if test_arch == "metal":
        pytest.skip("metal has no f64, and a resume keeps the checkpoint's precision")
    import xarray as xr
    ref = tmp_path / "ref"
    _runner(ref, "time.duration=0.3", "engine.arch=cpu")
    for first, then in (("cpu", test_arch), (test_arch, "cpu")):
        out = tmp_path / f"{first}_{then}"
        _runner(out, "time.duration=0.2", f"engine.arch={first}")
        _runner(out, "time.duration=0.3", f"engine.arch={then}", resume=True)
        with xr.open_dataset(ref / "profiles.nc") as a, xr.open_dataset(out / "profiles.nc") as b:
            assert a.sizes == b.sizes and a.sizes["time"] == 3
            for name, var in a.data_vars.items():
                x, y = var.values, b[name].values
                if not np.issubdtype(x.dtype, np.floating):
                    assert np.array_equal(x, y), name
                    continue
                scale = max(float(np.nanmax(np.abs(x))), 1e-300)
                assert np.allclose(x, y, rtol=0, atol=1e-9 * scale, equal_nan=True), (
                    name, float(np.nanmax(np.abs(x - y))) / scale)
            assert then in b.attrs.get("history", ""), b.attrs.get("history")
