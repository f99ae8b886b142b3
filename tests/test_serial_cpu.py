"""One CPU thread compiles the particle loops serial (no thread-pool hand-off per launch): the
same trajectory, bit for bit, as the parallel loops. Taichi's thread count is fixed per
process, so each setting runs in its own subprocess."""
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
from taichi_chute import Simulation
from taichi_chute.config import Config
cfg = Config()
cfg.engine.threads = int(sys.argv[1])
cfg.scene.box_x = cfg.scene.box_z = 6.0
cfg.scene.n_particles = 300
cfg.scene.seed = 4
sim = Simulation(cfg)
sim.step(1200)                 # falling onto the bumpy base: contacts and rebuilds
sim.engine.set_theta(25.0)
sim.step(600)
st = sim.engine.get_state(history=True)
np.savez(sys.argv[2], **st)
print(json.dumps({"serial": sim.engine.serial, "list_serial": sim.engine.nl.serial,
                  "rebuilds": sim.engine.rebuilds}))
"""


def _run(threads, out):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", CHILD, str(threads), str(out)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_one_thread_runs_serial_loops_with_the_parallel_trajectory(tmp_path):
    one = _run(1, tmp_path / "one.npz")
    two = _run(2, tmp_path / "two.npz")
    assert one["serial"] and one["list_serial"]
    assert not two["serial"] and not two["list_serial"]
    assert one["rebuilds"] == two["rebuilds"] > 3
    a, b = np.load(tmp_path / "one.npz"), np.load(tmp_path / "two.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
