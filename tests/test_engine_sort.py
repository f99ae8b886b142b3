"""The engine renumbers its slots in space (engine.sort_interval): a memory order only.

States go in and come out in the particles' own order, the trajectory is the unsorted one up to
the order of the sums, springs follow their pairs, and a run re-sorting its slots is still bit
for bit independent of how its steps are batched and of a save and restore."""
import numpy as np
import pytest

from taichi_chute import physics


def _cloud(t, sort_interval, teams=1, flat=False, **kw):
    """A heap numbered x-major (the grid sorts y-major) thrown at a bumpy (or flat) base: the
    particles mix, the list is rebuilt every ~100 steps and the slots move at every re-sort."""
    from taichi_chute.engine import Engine
    nx, ny, nz = 5, 6, 5
    y0 = 0.52 if flat else 1.0  # the lowest layer just above the flat floor or on the bumps
    grid = np.stack(np.meshgrid(np.arange(nx) * 1.2 + 0.5, np.arange(ny) * 1.2 + y0,
                                np.arange(nz) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    base = np.stack(np.meshgrid(np.arange(7) + 0.5, [0.0], np.arange(7) + 0.5,
                                indexing="ij"), -1).reshape(-1, 3)
    e = Engine(grid, np.arange(len(grid)) % 2, t, 7.0, 7.0, physics.choose_dt(t),
               base_positions=None if flat else base, flat_base=flat, y_hi=9.0,
               theta_deg=20.0, skin=0.1, teams=teams, sort_interval=sort_interval, **kw)
    # on the flat floor nothing scatters the particles: faster, so that they change cells
    e.set_state(velocities=np.random.default_rng(3).normal(0.0, 2.0 if flat else 0.5,
                                                           (len(grid), 3)))
    return e


def _springs(state):
    """Each listed pair's spring, keyed by (particle, partner)."""
    out = {}
    for i, c in enumerate(state["nbr_count"]):
        for k in range(c):
            out[(i, int(state["nbr_nbr"][i, k]))] = state["nbr_xi"][i, k]
    return out


@pytest.fixture(scope="module")
def tables():
    return physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)


@pytest.mark.parametrize("mode", [{}, {"newton": False, "scatter": False},
                                  {"newton": False, "scatter": False, "slot_major": True},
                                  {"flat": True, "track_energy": True}],
                         ids=["each-pair-once", "full-list", "gpu-layout", "flat-base-energy"])
def test_resorting_keeps_the_trajectory_and_the_springs(taichi_arch, tables, mode):
    if mode.get("newton") is not False and taichi_arch["actual_arch"] not in ("x64", "arm64"):
        pytest.skip("each pair once is the CPU path")
    plain = _cloud(tables, 0, **mode)
    sorted_ = _cloud(tables, 150, **mode)
    species = np.arange(150) % 2
    loaded = wall = 0.0
    for _ in range(4):
        plain.step(750)
        sorted_.step(750)
        a, b = plain.get_state(history=True), sorted_.get_state(history=True)
        # the slots really moved: not the input numbering
        assert not np.array_equal(sorted_.order, np.arange(150))
        np.testing.assert_array_equal(b["species"], species)
        np.testing.assert_allclose(b["positions"], a["positions"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(b["velocities"], a["velocities"], rtol=0, atol=1e-7)
        sa, sb = _springs(a), _springs(b)
        assert set(sa) == set(sb)
        loaded = max([loaded] + [np.abs(v).max() for v in sa.values()])
        for key in sa:
            np.testing.assert_allclose(sb[key], sa[key], rtol=0, atol=1e-12, err_msg=str(key))
        if mode.get("flat"):
            # the flat base's springs and the energy books follow their particles too
            wall = max(wall, np.abs(a["wall_xi"]).max())
            np.testing.assert_allclose(b["wall_xi"], a["wall_xi"], rtol=0, atol=1e-12)
            ea, eb = plain.energy_balance(), sorted_.energy_balance()
            for k in ea:
                assert eb[k] == pytest.approx(ea[k], rel=1e-9, abs=1e-9), k
    assert plain.rebuilds == sorted_.rebuilds > 10
    assert sorted_.sorts >= 5
    assert loaded > 1e-4  # the springs compared were loaded
    assert wall > 1e-5 or not mode.get("flat")
    plain.destroy()
    sorted_.destroy()


def test_sort_keys_block_the_grid_in_x_and_z():
    """Within one block of ``sort_block`` x ``sort_block`` cells the keys follow the grid's own
    order (height, then z, then x), so a box no wider than a block keeps its order; a wider one
    takes its blocks one after the other (z, then x), each whole."""
    from types import SimpleNamespace
    from taichi_chute.steploop.resort import Resort
    nl = SimpleNamespace(csx=1.0, csy=1.0, csz=1.0, y_lo=0.0, nx=5, ny=3, nz=4)
    cx, cy, cz = (a.ravel() for a in np.meshgrid(np.arange(5), np.arange(3), np.arange(4),
                                                 indexing="ij"))
    p = np.stack([cx, cy, cz], 1) + 0.5
    grid = (cy * nl.nz + cz) * nl.nx + cx
    one = Resort.sort_keys(SimpleNamespace(nl=nl, sort_block=5), p)
    np.testing.assert_array_equal(np.argsort(one, kind="stable"), np.argsort(grid, kind="stable"))
    keys = Resort.sort_keys(SimpleNamespace(nl=nl, sort_block=2), p)
    assert len(np.unique(keys)) == len(keys)
    order = np.argsort(keys)
    block = (cz // 2) * 3 + cx // 2
    assert np.all(np.diff(block[order]) >= 0)  # each block whole, z-major
    for b in np.unique(block):
        inside = order[block[order] == b]
        np.testing.assert_array_equal(inside, inside[np.argsort(grid[inside], kind="stable")])


@pytest.mark.parametrize("teams", [1, 2])
def test_an_order_blocked_in_x_and_z_keeps_the_trajectory(taichi_arch, tables, teams,
                                                          monkeypatch):
    """Slots ordered in blocks of 2 x 2 cells (the 7 d box is 6 x 6 cells: the team boundary
    and the periodic wrap cut through blocks, so rows at both ends of the second team can have
    shares in the first team's sums): the unsorted trajectory up to round-off."""
    if taichi_arch["actual_arch"] not in ("x64", "arm64"):
        pytest.skip("thread teams and each pair once are the CPU path")
    if teams > 1 and int(taichi_arch.get("threads_used") or 1) < 2:
        pytest.skip("thread teams need a CPU backend with >= 2 threads")
    from taichi_chute.engine import Engine
    plain = _cloud(tables, 0, teams=teams)
    monkeypatch.setattr(Engine, "sort_block", 2)
    blocked = _cloud(tables, 150, teams=teams)
    assert blocked.nl.nx > 2 and blocked.nl.nz > 2
    for _ in range(3):
        plain.step(750)
        blocked.step(750)
        a, b = plain.get_state(history=True), blocked.get_state(history=True)
        np.testing.assert_allclose(b["positions"], a["positions"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(b["velocities"], a["velocities"], rtol=0, atol=1e-7)
    assert blocked.sorts > 1
    plain.destroy()
    blocked.destroy()


@pytest.mark.parametrize("teams", [1, 2])
def test_resorting_runs_are_bit_exact_across_batches_and_resume(taichi_arch, tables, teams):
    from taichi_chute.engine import Engine
    if taichi_arch["actual_arch"] not in ("x64", "arm64"):
        pytest.skip("batch kernels of the CPU path")
    if teams > 1 and int(taichi_arch.get("threads_used") or 1) < 2:
        pytest.skip("thread teams need a CPU backend with >= 2 threads")
    default = Engine.check_every, Engine.team_check_every
    out = {}
    try:
        for every in (1, 32):
            Engine.check_every = Engine.team_check_every = every
            e = _cloud(tables, 150, teams=teams)
            e.step(1500)
            half = e.get_state(history=True)
            e.step(1500)
            out[every] = (e.get_state(history=True), e.sorts)
            e.destroy()
    finally:
        Engine.check_every, Engine.team_check_every = default
    ref, sorts = out[1]
    assert sorts >= 5
    for k in ref:
        np.testing.assert_array_equal(out[32][0][k], ref[k], err_msg=k)
    # a fresh engine sorted its slots for its own initial state: restore puts the saved ones back
    e = _cloud(tables, 150, teams=teams)
    assert not np.array_equal(e.order, half["slot_order"])
    e.restore(half)
    e.step(1500)
    got = e.get_state(history=True)
    e.destroy()
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{k}, resumed")


def test_msd_origins_follow_the_particles(taichi_arch, tables):
    """The mean squared displacement pairs each particle with its own origin across re-sorts."""
    from taichi_chute.reduce import StripReducer
    res = []
    for interval in (0, 100):
        e = _cloud(tables, interval)
        red = StripReducer(e, 8, 1.0, ["packing_fraction", "msd"], [2, 5])
        for _ in range(12):
            e.step(100)
            red.sample()
        res.append((red.window(49.0)["msd_y"], e.sorts))
        red.destroy()
        e.destroy()
    (plain, _), (sorted_, sorts) = res
    assert sorts >= 3
    assert np.nanmax(plain) > 1e-3
    np.testing.assert_allclose(sorted_, plain, rtol=1e-9, atol=1e-12)


def test_input_arrays_and_reports_are_in_the_particles_order(taichi_arch, tables):
    e = _cloud(tables, 150)
    e.step(1000)
    assert not np.array_equal(e.order, np.arange(150))
    s = e.get_state()
    moved = s["positions"] + np.array([0.0, 0.25, 0.0])
    e.set_state(positions=moved, velocities=np.zeros((150, 3)))
    np.testing.assert_allclose(e.get_state()["positions"], moved, atol=1e-12)
    # health names the particle, not its slot: push particle 7 into particle 8
    p = e.get_state()["positions"]
    p[7] = p[8] + np.array([0.0, 0.5, 0.0])
    e.set_state(positions=p)
    assert e.health()["max_overlap_particle"] in (7, 8)
    e.destroy()


def test_sort_interval_is_validated(make_config):
    from taichi_chute.config import ConfigError, validate
    cfg = make_config()
    cfg.engine.sort_interval = -1
    with pytest.raises(ConfigError, match="engine.sort_interval"):
        validate(cfg)
