"""LAMMPS peer: the parameter mapping (damping units, m_eff, frozen base, gravity direction).

Skipped when the ``lammps`` package (with GRANULAR and mpirun) is not installed.
"""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lammps", exc_type=ImportError)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.lammps_peer import lammps_available, parse_log, run_lammps_chute  # noqa: E402

if not lammps_available():
    pytest.skip("lammps installed but lmp/mpirun/GRANULAR unusable", allow_module_level=True)

K_N, GAMMA_N, DT = 2e5, 50.0, 1e-4


def _e_theory(m_eff):
    w = math.sqrt(K_N / m_eff - GAMMA_N ** 2 / 4.0)
    return math.exp(-math.pi * GAMMA_N / (2.0 * w))


def _run(base, x, v, m, tmp_path, n_steps=400, theta=0.0, gravity=False, mu=0.5):
    return run_lammps_chute(base, np.array(x, float), np.array(v, float), None, m, 10.0, 10.0,
                            theta, K_N, 2.0 / 7.0 * K_N, GAMMA_N, 0.0, mu, DT, n_steps,
                            cores=1, gravity=gravity, warmup_steps=0, workdir=tmp_path)


# Unequal masses check m_eff = m1 m2/(m1+m2), i.e. that LAMMPS's gamma_n is multiplied by
# m_eff (a per-mass gamma would give a mass-independent restitution).
@pytest.mark.parametrize("m1,m2", [(1.0, 1.0), (1.0, 3.0), (3.0, 3.0)])
def test_head_on_restitution(m1, m2, tmp_path):
    # 0.02 gap at closing speed 1: contact starts near step 200 and lasts ~50 steps.
    r = _run(None, [[5.0, 5.0, 5.0], [6.02, 5.0, 5.0]], [[0.5, 0, 0], [-0.5, 0, 0]],
             [m1, m2], tmp_path)
    vv = r["velocities"]
    e = -(vv[0, 0] - vv[1, 0]) / 1.0
    e_th = _e_theory(m1 * m2 / (m1 + m2))
    assert abs(e - e_th) / e_th < 0.01, (e, e_th)
    # Momentum is conserved exactly by the pair force.
    assert abs(m1 * vv[0, 0] + m2 * vv[1, 0] - (m1 - m2) * 0.5) < 1e-10
    assert np.allclose(vv[:, 1:], 0.0, atol=1e-12)


def test_frozen_partner_uses_moving_mass(tmp_path):
    m = 3.0
    r = _run(np.array([[5.0, 5.0, 5.0]]), [[6.01, 5.0, 5.0]], [[-1.0, 0, 0]], [m], tmp_path)
    e = r["velocities"][0, 0] / 1.0
    e_th = _e_theory(m)
    assert abs(e - e_th) / e_th < 0.01, (e, e_th)
    assert r["n_base"] == 1 and r["velocities"].shape == (1, 3)


def test_gravity_direction_and_log(tmp_path):
    theta, n = 25.0, 1000
    r = _run(None, [[5.0, 5.0, 5.0]], [[0.0, 0, 0]], [2.0], tmp_path, n_steps=n, theta=theta,
             gravity=True)
    t = n * DT
    g = np.array([math.sin(math.radians(theta)), -math.cos(math.radians(theta)), 0.0])
    np.testing.assert_allclose(r["velocities"][0], g * t, atol=1e-9)
    np.testing.assert_allclose(r["positions_unwrapped"][0], [5, 5, 5] + 0.5 * g * t * t, atol=1e-6)
    assert r["loop_time_s"] > 0 and r["steps_per_s"] > 0 and r["neighbor_builds"] >= 0
    assert r["dangerous_builds"] == 0 and r["lammps_version"]
    info = parse_log(Path(r["log"]).read_text())
    assert info["steps"] == n and set(info["timing_percent"]) >= {"Pair", "Neigh", "Comm"}
