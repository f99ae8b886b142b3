"""``contact.tangential_history``: how the linear law carries the tangential spring into the new
tangent plane each step. "rotate" (the default) turns the stored spring keeping its length and
adds the step's slip; "project" adds the slip and drops the normal component, as LAMMPS
``gran/hooke/history`` does (the spring shrinks by cos(angle) as the normal turns)."""
import math

import numpy as np
import pytest

from taichi_chute import physics
from taichi_chute.config import Config, ConfigError
from taichi_chute.config import config_from_toml, config_to_toml
from taichi_chute.config.loading import validate


def test_bad_choice_names_the_field_and_the_choices():
    cfg = Config()
    cfg.contact.tangential_history = "shrink"
    with pytest.raises(ConfigError, match="contact.tangential_history") as exc:
        validate(cfg)
    assert "rotate" in str(exc.value) and "project" in str(exc.value)


def test_written_config_keeps_the_choice_for_the_linear_law_only():
    cfg = Config()
    cfg.contact.tangential_history = "project"
    text = config_to_toml(cfg)
    assert 'tangential_history = "project"' in text
    assert config_from_toml(text).contact.tangential_history == "project"
    cfg.contact.model = "hertz_mindlin"
    assert "tangential_history" not in config_to_toml(cfg)  # Hertz-Mindlin does not read it


def _spring_after_one_step(project, theta, xi0, vt_dt=(0.0, 0.0, 0.0), flip=False):
    """The linear law (contact/law.py) with a stored spring xi0 (tangent to the old normal x)
    and the normal turned by theta about z; returns the new spring and the force. ``flip``:
    the pair seen from j."""
    from taichi_chute import physics
    from taichi_chute._ti import FieldTree, ti
    from taichi_chute.contact import build_law

    t = physics.build_tables([1.0], [1.0], 2e5, gamma_n=50.0, mu=0.5,
                             tangential_history="project" if project else "rotate")
    fb = FieldTree()
    law = build_law(t, 1, fb, True, 0.5)
    tree = fb.finalize()
    law.load(t, 0.5)
    out = ti.Vector.field(3, ti.f64, shape=2)
    n = np.array([math.cos(theta), math.sin(theta), 0.0])
    r = 0.999
    sign = -1.0 if flip else 1.0
    dx = sign * r * n
    xi = sign * np.asarray(xi0, float)
    dt = 1e-4
    v_rel = sign * np.asarray(vt_dt, float) / dt  # a slip tangent to the new normal

    @ti.kernel
    def k():
        zero = ti.Vector([0.0, 0.0, 0.0])
        f, tq, tq_j, xi_new, dr, el = law.pair(
            ti.Vector([dx[0], dx[1], dx[2]]), r, 1.0, 0.5, 0.5,
            ti.Vector([v_rel[0], v_rel[1], v_rel[2]]), zero, zero, 0, 0,
            ti.Vector([xi[0], xi[1], xi[2]]), dt, False, False, False, False)
        out[0] = xi_new
        out[1] = f

    k()
    res = out.to_numpy()
    tree.destroy()
    return res[0], res[1]


@pytest.mark.parametrize("theta", [0.01, 0.2])
def test_project_shrinks_the_spring_by_the_cosine_rotate_keeps_its_length(taichi_cpu, theta):
    xi0 = np.array([0.0, 1e-4, 0.0])  # tangent to the old normal (x)
    rotated, _ = _spring_after_one_step(False, theta, xi0)
    projected, _ = _spring_after_one_step(True, theta, xi0)
    n = np.array([math.cos(theta), math.sin(theta), 0.0])
    for s in (rotated, projected):
        assert abs(s @ n) < 1e-18  # in the new tangent plane
    assert np.linalg.norm(rotated) == pytest.approx(1e-4, rel=1e-12)
    assert np.linalg.norm(projected) == pytest.approx(1e-4 * math.cos(theta), rel=1e-12)
    # both point along the new tangent direction closest to the old spring
    t = np.array([-math.sin(theta), math.cos(theta), 0.0])
    assert rotated @ t > 0 and projected @ t > 0


def test_project_adds_the_slip_and_keeps_the_pair_antisymmetric(taichi_cpu):
    theta = 0.05
    xi0 = np.array([0.0, 2e-4, 3e-5])
    t = np.array([-math.sin(theta), math.cos(theta), 0.0])
    slip = 1e-5 * t + 2e-6 * np.array([0.0, 0.0, 1.0])
    s_i, f_i = _spring_after_one_step(True, theta, xi0, slip)
    s_j, f_j = _spring_after_one_step(True, theta, xi0, slip, flip=True)
    n = np.array([math.cos(theta), math.sin(theta), 0.0])
    want = xi0 + slip - ((xi0 + slip) @ n) * n
    np.testing.assert_allclose(s_i, want, rtol=1e-12, atol=1e-20)
    # evaluated from the partner's side: exactly the negated spring and force (the engine
    # relies on it to keep both rows' copies equal and opposite)
    np.testing.assert_array_equal(s_j, -s_i)
    np.testing.assert_array_equal(f_j, -f_i)


def _oblique_collision(project):
    """Two spinning spheres in a grazing frictional collision (the normal turns by ~0.3 rad
    while they touch); final velocities and spins."""
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0, 1.0], [1.0, 1.0], 2e5, mu=0.5,
                             tangential_history="project" if project else "rotate")
    x = np.array([[4.0, 5.0, 5.0], [4.95, 5.7, 5.0]])
    e = Engine(x, [0, 1], t, 10.0, 10.0, 1e-4, gravity=0.0, y_hi=9.0, newton=False)
    e.set_state(velocities=np.array([[0.5, 0.2, 0.0], [-0.5, -0.2, 0.0]]),
                omegas=np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -1.0]]))
    e.step(6000)
    s = e.get_state()
    e.destroy()
    return s


def test_the_two_updates_differ_only_where_the_normal_turns(taichi_cpu):
    rot, proj = _oblique_collision(False), _oblique_collision(True)
    dv = np.abs(rot["velocities"] - proj["velocities"]).max()
    # a real but small difference: second order in the normal's turn per step
    assert 1e-9 < dv < 1e-3, dv
    # momentum is conserved either way
    np.testing.assert_allclose(proj["velocities"].sum(0), [0.0, 0.0, 0.0], atol=1e-12)


def test_project_follows_lammps_gran_hooke_history(taichi_cpu, tmp_path):
    """The same grazing collision in LAMMPS (skipped without it): with "project" the two engines
    agree to round-off, with "rotate" they differ by the spring update alone."""
    pytest.importorskip("lammps", exc_type=ImportError)
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.lammps_peer import lammps_available, run_lammps_chute
    if not lammps_available():
        pytest.skip("lammps installed but lmp/mpirun/GRANULAR unusable")
    x = np.array([[4.0, 5.0, 5.0], [4.95, 5.7, 5.0]])
    v = np.array([[0.5, 0.2, 0.0], [-0.5, -0.2, 0.0]])
    w = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -1.0]])
    r = run_lammps_chute(None, x, v, w, np.array([1.0, 1.0]), 10.0, 10.0, 0.0, 2e5,
                         2.0 / 7.0 * 2e5, 50.0, 0.0, 0.5, 1e-4, 6000, cores=1, gravity=False,
                         warmup_steps=0, workdir=tmp_path)
    proj, rot = _oblique_collision(True), _oblique_collision(False)
    d_proj = np.abs(proj["velocities"] - r["velocities"]).max()
    d_rot = np.abs(rot["velocities"] - r["velocities"]).max()
    assert d_proj < 1e-9, (d_proj, d_rot)
    assert d_rot > 100 * d_proj
