"""One CPU thread compiles the particle loops serial (no thread-pool hand-off per launch) and
evaluates each pair once. Taichi's thread count is fixed per process, so each setting runs in
its own subprocess: the serial loops give the parallel loops' trajectory bit for bit (both with
each pair once through the pair buffer), and the one-thread default (each pair once, added
straight into the partner's sums, a batch of steps per launch) agrees with the two-thread
default (full list) to round-off."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = r"""
import json, sys
import numpy as np
from taichi_chute import _ti, physics
_ti.init("cpu", "f64", threads=int(sys.argv[1]))
from taichi_chute.engine import Engine
newton, scatter = {"default": (None, None), "once": (True, False)}[sys.argv[3]]
t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
grid = np.stack(np.meshgrid(np.arange(5) * 1.2 + 0.5, np.arange(6) * 1.2 + 1.0,
                            np.arange(5) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
base = np.stack(np.meshgrid(np.arange(7) + 0.5, [0.0], np.arange(7) + 0.5,
                            indexing="ij"), -1).reshape(-1, 3)
e = Engine(grid, np.arange(len(grid)) % 2, t, 7.0, 7.0, physics.choose_dt(t),
           base_positions=base, y_hi=9.0, theta_deg=20.0, newton=newton, scatter=scatter, skin=0.1)
e.step(9000)                  # the heap falls onto the bumpy base and slides: many rebuilds
np.savez(sys.argv[2], **e.get_state(history=True))
print(json.dumps({"serial": e.serial, "list_serial": e.nl.serial, "newton": e.newton,
                  "scatter": e.scatter,
                  "rebuilds": e.rebuilds}))
"""


def _run(threads, out, newton):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", CHILD, str(threads), str(out), newton], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_one_thread_runs_serial_loops_with_the_parallel_trajectory(tmp_path):
    one = _run(1, tmp_path / "one.npz", "once")
    two = _run(2, tmp_path / "two.npz", "once")
    assert one["serial"] and one["list_serial"]
    assert not two["serial"] and not two["list_serial"]
    assert one["rebuilds"] == two["rebuilds"] > 3
    a, b = np.load(tmp_path / "one.npz"), np.load(tmp_path / "two.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
def test_thread_count_defaults_agree_to_round_off(tmp_path):
    one = _run(1, tmp_path / "one.npz", "default")
    two = _run(2, tmp_path / "two.npz", "default")
    assert one["newton"] and one["scatter"] and not two["newton"]
    a, b = np.load(tmp_path / "one.npz"), np.load(tmp_path / "two.npz")
    for k in ("nbr_nbr", "nbr_count", "nbr_half"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in ("positions", "velocities", "omegas", "nbr_xi"):
        scale = max(np.abs(b[k]).max(), 1.0)
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9 * scale, err_msg=k)
