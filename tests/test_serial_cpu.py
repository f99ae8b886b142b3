"""The CPU backend's step loops at one and two threads. Taichi's thread count is fixed per
process, so each setting runs in its own subprocess: serial loops give the parallel loops'
trajectory bit for bit (both with each pair once through the pair buffer); the default (each
pair once, added straight into the partner's sums, a batch of steps per launch) is the same
bit for bit at one and two threads for a scene too small for thread teams; two thread teams
agree with one thread and with the full list to round-off."""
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
newton, scatter, teams = {"default": (None, None, None), "once": (True, False, 1),
                          "full": (False, False, 1), "teams": (True, True, 2)}[sys.argv[3]]
t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
grid = np.stack(np.meshgrid(np.arange(5) * 1.2 + 0.5, np.arange(6) * 1.2 + 1.0,
                            np.arange(5) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
base = np.stack(np.meshgrid(np.arange(7) + 0.5, [0.0], np.arange(7) + 0.5,
                            indexing="ij"), -1).reshape(-1, 3)
e = Engine(grid, np.arange(len(grid)) % 2, t, 7.0, 7.0, physics.choose_dt(t),
           base_positions=base, y_hi=9.0, theta_deg=20.0, newton=newton, scatter=scatter, skin=0.1,
           teams=teams)
e.step(9000)                  # the heap falls onto the bumpy base and slides: many rebuilds
np.savez(sys.argv[2], **e.get_state(history=True))
print(json.dumps({"serial": e.serial, "list_serial": e.nl.serial, "newton": e.newton,
                  "scatter": e.scatter, "teams": e.teams,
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
def test_thread_count_defaults_agree(tmp_path):
    one = _run(1, tmp_path / "one.npz", "default")
    two = _run(2, tmp_path / "two.npz", "default")
    for r in (one, two):
        assert r["newton"] and r["scatter"] and r["teams"] == 1  # 150 particles: no teams
    a, b = np.load(tmp_path / "one.npz"), np.load(tmp_path / "two.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
def test_two_thread_teams_agree_to_round_off(tmp_path):
    one = _run(1, tmp_path / "one.npz", "default")
    teams = _run(2, tmp_path / "teams.npz", "teams")
    full = _run(2, tmp_path / "full.npz", "full")
    assert teams["teams"] == 2 and not full["newton"]
    assert one["rebuilds"] == teams["rebuilds"] == full["rebuilds"] > 3
    a = np.load(tmp_path / "one.npz")
    for other in ("teams.npz", "full.npz"):
        b = np.load(tmp_path / other)
        for k in ("nbr_nbr", "nbr_count", "nbr_half"):
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{k} {other}")
        for k in ("positions", "velocities", "omegas", "nbr_xi"):
            scale = max(np.abs(b[k]).max(), 1.0)
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9 * scale,
                                       err_msg=f"{k} {other}")
