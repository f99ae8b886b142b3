"""The step loop: rebuilds decided on the device at the step a per-step host check would make
them, two kernel launches per steady step, and the stress read from the forces the engine
applied (flat-wall contacts included)."""
import numpy as np
import pytest

from taichi_chute import physics


def _falling_scene(make_config, n=300, seed=4):
    from taichi_chute import Simulation
    cfg = make_config()
    cfg.scene.box_x = cfg.scene.box_z = 6.0
    cfg.scene.n_particles = n
    cfg.scene.seed = seed
    return Simulation(cfg)


@pytest.fixture(scope="module")
def batches(make_config):
    """The same falling bed stepped with the stale-list flag read every step, every 7 and
    every 32 steps (the default)."""
    from taichi_chute.engine import Engine
    out = {}
    default = Engine.check_every
    try:
        for every in (1, 7, 32):
            Engine.check_every = every
            sim = _falling_scene(make_config)
            sim.step(1500)  # falling onto the base: many contacts, many rebuilds
            sim.engine.set_theta(25.0)
            sim.step(700)
            out[every] = (sim.engine.get_state(history=True), sim.engine.rebuilds,
                          sim.engine.launched_steps / sim.engine.step_count)
            sim.close()
    finally:
        Engine.check_every = default
    return out


@pytest.mark.slow
def test_rebuild_schedule_does_not_depend_on_how_often_the_host_looks(batches):
    ref, rebuilds, _ = batches[1]
    assert rebuilds > 5
    for every in (7, 32):
        state, rb, _ = batches[every]
        assert rb == rebuilds, every
        for k in ref:
            np.testing.assert_array_equal(state[k], ref[k], err_msg=f"{k}, every {every}")


@pytest.mark.slow
def test_batches_follow_the_list_lifetime(make_config):
    """A fast, soft scene rebuilds every few steps; batches are cut to the last list's
    lifetime, so the held launches after a stale list stay a small fraction of the steps (a
    fixed 32-step batch would launch ~3x the steps), and the trajectory is the per-step one."""
    from taichi_chute import Simulation
    from taichi_chute.engine import Engine
    out = {}
    default = Engine.check_every
    try:
        for every in (1, 32):
            Engine.check_every = every
            cfg = make_config()
            cfg.scene.box_x = cfg.scene.box_z = 6.0
            cfg.scene.n_particles = 300
            cfg.scene.seed = 9
            cfg.scene.initial_speed = 10.0
            cfg.contact.softening = 10.0
            cfg.time.steps_per_contact = 20.0
            sim = Simulation(cfg)
            r0, l0, s0 = sim.engine.rebuilds, sim.engine.launched_steps, sim.engine.step_count
            sim.step(600)
            out[every] = (sim.engine.get_state(), (sim.engine.step_count - s0)
                          / (sim.engine.rebuilds - r0),
                          (sim.engine.launched_steps - l0) / (sim.engine.step_count - s0))
            sim.close()
    finally:
        Engine.check_every = default
    state, steps_per_rebuild, launched = out[32]
    assert steps_per_rebuild < 12, steps_per_rebuild
    assert 1.0 <= launched < 1.35, launched
    assert out[1][2] == 1.0
    for k in state:
        np.testing.assert_array_equal(state[k], out[1][0][k], err_msg=k)


@pytest.mark.slow
def test_history_copies_are_exact_negatives(batches):
    """Each pair's spring history is kept in both rows and evolves as exact negatives."""
    s = batches[32][0]
    nbr, cnt, half, xi = s["nbr_nbr"], s["nbr_count"], s["nbr_half"], s["nbr_xi"]
    n = len(cnt)
    pairs = 0
    for i in range(n):
        for k in range(half[i]):
            j = nbr[i, k]
            if j >= n:
                continue
            m = list(nbr[j, :cnt[j]]).index(i)
            assert m >= half[j]
            np.testing.assert_array_equal(xi[j, m], -xi[i, k])
            pairs += np.any(xi[i, k] != 0)
    assert pairs > 3  # contacts really carried history


@pytest.mark.parametrize("newton,scatter,kernels", [
    (False, False, ["_kick_drift", "_forces"] * 100),
    (True, False, ["_kick_drift", "_pairs", "_gather"] * 100),
    # one batch of 32 (a new engine's guess at the list's lifetime), then quarter-lifetime
    # strides of 8 past it: 32 + 8 x 8 + 4 = 100 steps in 10 launches
    (True, True, ["_scatter_steps"] * 10),
    # thread teams: batches of up to 256 steps, whatever the list's lifetime
    ("teams", True, ["_team_steps"])])
def test_steady_steps_launch_only_the_step_kernels(taichi_arch, newton, scatter, kernels):
    """Steady stepping (no rebuild due) is two launches per step and nothing else with the
    full list; each pair once through a pair buffer adds the gather pass; the scatter mode (one
    CPU thread, or thread teams) is one launch per batch of steps."""
    from taichi_chute.engine import Engine
    teams = None
    if newton == "teams":
        _need_two_threads(taichi_arch)
        newton, teams = True, 2
    t = physics.build_tables([1.0], [1.0], 2e5, mu=0.5)
    grid = np.stack(np.meshgrid(np.arange(4) * 1.5 + 0.5, np.arange(3) * 1.5 + 1.0,
                                np.arange(4) * 1.5 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    e = Engine(grid, np.zeros(len(grid), int), t, 6.0, 6.0, physics.choose_dt(t),
               gravity=0.0, y_hi=6.0, newton=newton, scatter=scatter, teams=teams)
    assert e.check_every == 32 and e.team_check_every >= 100 and e.teams == (teams or 1)
    e.set_state(velocities=np.full((len(grid), 3), 0.01))
    launches = []

    def counting(name, fn):
        def call(*a, **k):
            launches.append(name)
            return fn(*a, **k)
        return call

    for obj in (e, e.nl):
        for name in dir(type(obj)):
            attr = getattr(type(obj), name, None)
            if getattr(attr, "_is_wrapped_kernel", False):
                setattr(obj, name, counting(name, getattr(obj, name)))
    rb0 = e.rebuilds
    e.step(100)
    assert e.rebuilds == rb0  # 100 steps at speed 0.017 stay inside skin/2
    assert launches == kernels
    e.destroy()


def test_stress_reads_the_applied_wall_force(taichi_arch):
    """A sphere rolling on the flat wall: the strip stress is the wall force the engine
    applied times the branch from the contact point, (0, y, 0)."""
    from taichi_chute.engine import Engine
    from taichi_chute.reduce import StripReducer
    t = physics.build_tables([1.0], [1.0], 2e5, gamma_n=50.0, mu=0.5)
    e = Engine([[3.0, 0.5, 3.0]], [0], t, 8.0, 8.0, physics.choose_dt(t), flat_base=True,
               theta_deg=20.0)
    r = StripReducer(e, n_strips=3, strip_width=1.0, fields=["stress"])
    with pytest.raises(RuntimeError, match="step the engine"):
        r.sample()
    e.step(3000)  # on the wall, rolling
    r.sample()
    w = r.window(area=64.0)
    s = e.get_state(history=True)
    m = t.mass[0]
    g = e.gravity.to_numpy()
    wall = s["forces"][0] - m * g
    y = s["positions"][0, 1]
    assert wall[1] == pytest.approx(m * np.cos(np.radians(20.0)), rel=1e-3)
    # rolling down the slope: friction F_t = (2/7) m g sin(theta) (up to the spring's ringing)
    assert abs(wall[0]) == pytest.approx(2.0 / 7.0 * m * np.sin(np.radians(20.0)), rel=0.2)
    # (no kinetic part: a lone particle moves with its strip's mixture velocity)
    np.testing.assert_allclose(w["stress_yy"][0] * 64.0, wall[1] * y, rtol=1e-9)
    np.testing.assert_allclose(w["stress_xy"][0] * 64.0, wall[0] * y, rtol=1e-9)
    assert w["stress_yy"][1] == 0.0
    r.destroy()
    e.destroy()


@pytest.mark.slow
def test_gpu_slot_layout_gives_the_same_trajectory(taichi_arch):
    """The slot-major neighbour layout (GPUs: coalesced loads of slot k across particles)
    changes where entries live, not what is computed."""
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(np.arange(4) * 1.2 + 0.5, np.arange(5) * 1.2 + 1.0,
                                np.arange(4) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    base = np.stack(np.meshgrid(np.arange(6) + 0.5, [0.0], np.arange(6) + 0.5,
                                indexing="ij"), -1).reshape(-1, 3)
    out = []
    for slot_major in (False, True):
        e = Engine(grid, rng.integers(0, 2, len(grid)) * 0 + np.arange(len(grid)) % 2, t,
                   6.0, 6.0, physics.choose_dt(t), base_positions=base, y_hi=8.0,
                   slot_major=slot_major)
        assert e.nl.slot_major == slot_major
        e.step(2500)
        out.append(e.get_state(history=True))
        e.destroy()
    assert out[0]["nbr_count"].sum() > 0
    for k in out[0]:
        np.testing.assert_array_equal(out[0][k], out[1][k], err_msg=k)


@pytest.mark.parametrize("flat_base,track_energy,mu", [(False, False, 0.5), (True, True, 0.5),
                                                       (False, False, 0.0)])
def test_each_pair_once_follows_the_full_list(taichi_arch, flat_base, track_energy, mu):
    """Newton's third law (each pair evaluated by its lower index; the partner gathers the
    negated force from a pair buffer, or the lower row adds it straight into the partner's sums
    in one serial pass, the default with one CPU thread) against the full list, where both
    rows evaluate the pair: the same trajectory up to round-off (the compiler may contract the two rows' arithmetic
    differently, so the full list's two evaluations are negatives only to round-off), the same
    spring history in both rows of every saved state, and the same energy books."""
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=mu)
    grid = np.stack(np.meshgrid(np.arange(4) * 1.2 + 0.5, np.arange(5) * 1.2 + 1.0,
                                np.arange(4) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    base = None if flat_base else np.stack(np.meshgrid(
        np.arange(6) + 0.5, [0.0], np.arange(6) + 0.5, indexing="ij"), -1).reshape(-1, 3)
    out = []
    modes = [(False, False, 1), (True, False, 1), (True, True, 1)]
    if _threads(taichi_arch) >= 2:
        modes.append((True, True, 2))
    for newton, scatter, teams in modes:
        e = Engine(grid, np.arange(len(grid)) % 2, t, 6.0, 6.0, physics.choose_dt(t),
                   base_positions=base, flat_base=flat_base, y_hi=8.0, theta_deg=20.0,
                   newton=newton, scatter=scatter, track_energy=track_energy, teams=teams)
        assert (e.newton, e.scatter, e.teams) == (newton, scatter, teams)
        e.step(1000)
        e.step(1500)  # a second call: the batch boundaries move
        st = e.get_state(history=True)
        if track_energy:
            st["energy"] = np.array(list(e.energy_balance().values()))
        out.append(st)
        e.destroy()
    full = out[0]
    assert full["nbr_count"].sum() > 100  # a settled heap: many contacts, many listed pairs
    for once in out[1:]:
        assert set(full) == set(once)
        for k in ("species", "nbr_nbr", "nbr_count", "nbr_half"):
            np.testing.assert_array_equal(once[k], full[k], err_msg=k)
        for k in ("positions", "velocities", "omegas", "forces", "torques") + (
                ("nbr_xi",) if mu > 0 else ()) + (("energy",) if track_energy else ()):
            scale = max(np.abs(full[k]).max(), 1.0)
            np.testing.assert_allclose(once[k], full[k], rtol=0, atol=1e-9 * scale, err_msg=k)


def test_the_cpu_evaluates_each_pair_once(taichi_arch):
    """The CPU backend evaluates each pair once, added straight into the partner's sums, at any
    thread count, with serial loops unless thread teams run the steps (a scene this small gets
    none); GPUs keep the full list (see tests/test_serial_cpu.py for one- and two-thread
    processes)."""
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0], [1.0], 2e5)
    e = Engine([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]], [0, 0], t, 6.0, 6.0, 1e-4, y_hi=4.0)
    cpu = taichi_arch["actual_arch"] in ("x64", "arm64")
    assert e.newton == e.scatter == e.serial_loops == cpu
    assert e.teams == 1
    e.destroy()


def _threads(taichi_arch):
    cpu = taichi_arch["actual_arch"] in ("x64", "arm64")
    return int(taichi_arch.get("threads_used") or 1) if cpu else 0


def _need_two_threads(taichi_arch):
    if _threads(taichi_arch) < 2:
        pytest.skip("thread teams need a CPU backend with >= 2 threads")


@pytest.mark.parametrize("sort_block", [None, 2], ids=["grid-order", "blocks-of-2-cells"])
def test_teams_split_the_rows_by_work(taichi_arch, sort_block, monkeypatch):
    """Team row ranges cover every row once, in order, with nearly equal force-pass work
    (listed pairs, touching ones weighted, + 1 per row) at every rebuild; the sweeps over
    particles split the rows evenly; the rows whose private sums are added up are exactly
    those that a lower team's row has as a partner, ascending, each in its sweep range's part
    of the list; a team that cannot start makes the engine step on one thread."""
    _need_two_threads(taichi_arch)
    from taichi_chute.engine import Engine
    if sort_block:
        monkeypatch.setattr(Engine, "sort_block", sort_block)
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
    e = _heap(t, True, teams=2)
    w = e.team_contact_weight
    contacts = []
    for _ in range(3):
        e.step(6000)  # the heap falls onto the base: contacts by the last rebuilds
        lo = e.team_lo.to_numpy()
        half = e.nl.half.to_numpy()[: e.n]
        touching = e.nl.touching.to_numpy()[: e.n]
        assert lo[0] == 0 and lo[-1] == e.n and np.all(np.diff(lo) >= 0)
        assert touching.sum() <= half.sum()
        contacts.append(int(touching.sum()))
        row = half + w * touching + 1
        work = [int(row[a:b].sum()) for a, b in zip(lo[:-1], lo[1:])]
        assert max(work) - min(work) <= 2 * int(row.max()), work
        assert list(e.team_row_lo.to_numpy()) == [c * e.n // e.teams for c in range(e.teams + 1)]
        nbr = e.nl.nbr.to_numpy()[: e.n]
        team = np.searchsorted(lo, np.arange(e.n), side="right") - 1
        received = sorted({int(j) for i in range(e.n) for j in nbr[i, : half[i]]
                           if j < e.n and team[j] > team[i]})
        split = e.team_recv_lo.to_numpy()
        listed = e.team_recv.to_numpy()[: split[-1]]
        assert list(listed) == received
        row_lo = e.team_row_lo.to_numpy()
        for c in range(e.teams):
            part = listed[split[c]:split[c + 1]]
            assert np.all((part >= row_lo[c]) & (part < row_lo[c + 1])), c
    assert contacts[-1] > max(contacts[0], 5), contacts  # landing: the weights count contacts
    e.destroy()
    probe = Engine._team_probe
    try:
        Engine._team_probe = lambda self: 1
        with pytest.warns(RuntimeWarning, match="one thread"):
            e = _heap(t, True, teams=2)
        assert e.teams == 1
        e.step(100)
        e.destroy()
    finally:
        Engine._team_probe = probe


def test_teams_retry_a_batch_that_did_not_start(taichi_arch):
    """A team that gives up waiting at one of the first two meetings leaves the state as it
    was: the host warns and launches the batch again (the trajectory is the clean one); a team
    that gives up later raises, since that batch's state is lost."""
    _need_two_threads(taichi_arch)
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
    clean = _heap(t, True, teams=2)
    clean.step(300)
    ref = clean.get_state(history=True)
    clean.destroy()
    for where, fails in ((1, False), (2, False), (5, True)):
        e = _heap(t, True, teams=2)
        real = e._team_steps
        calls = []

        def flaky(*a, **k):
            calls.append(1)
            if len(calls) == 2:  # the second launch: a team gave up at meeting `where`
                e.team_abort[e.SYNC] = where * e.teams
                return None
            return real(*a, **k)

        e._team_steps = flaky
        if fails:
            with pytest.raises(RuntimeError, match="patience"):
                e.step(300)
        else:
            with pytest.warns(RuntimeWarning, match="launching again"):
                e.step(300)
            got = e.get_state(history=True)
            for k in ref:
                np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{k}, where {where}")
        e.destroy()


def _heap(t, scatter, seed_grid=(5, 6, 5), teams=1):
    from taichi_chute.engine import Engine
    nx, ny, nz = seed_grid
    grid = np.stack(np.meshgrid(np.arange(nx) * 1.2 + 0.5, np.arange(ny) * 1.2 + 1.0,
                                np.arange(nz) * 1.2 + 0.5, indexing="ij"), -1).reshape(-1, 3)
    base = np.stack(np.meshgrid(np.arange(7) + 0.5, [0.0], np.arange(7) + 0.5,
                                indexing="ij"), -1).reshape(-1, 3)
    return Engine(grid, np.arange(len(grid)) % 2, t, 7.0, 7.0, physics.choose_dt(t),
                  base_positions=base, y_hi=9.0, theta_deg=20.0, newton=True,
                  scatter=scatter, skin=0.1, teams=teams)


@pytest.mark.slow
@pytest.mark.parametrize("teams", [1, 2])
def test_scatter_batches_and_resume_are_bit_exact(taichi_arch, teams):
    """The scatter mode's batch kernel decides rebuilds inside the launch: the trajectory is the
    same bit for bit however often the host looks (1, 7 or 32 steps per launch), and a state
    saved mid-way and restored into a new engine continues it bit for bit; with one thread and
    with two thread teams."""
    from taichi_chute.engine import Engine
    if teams > 1:
        _need_two_threads(taichi_arch)
    t = physics.build_tables([1.0, 3.0], [1.0, 1.0], 2e5, mu=0.5)
    default = Engine.check_every, Engine.team_check_every
    out = {}
    try:
        for every in (1, 7, 32):
            Engine.check_every = Engine.team_check_every = every
            e = _heap(t, True, teams=teams)
            e.step(3000)
            half = e.get_state(history=True)
            e.step(3000)  # the heap lands on the bumpy base and slides: many rebuilds
            out[every] = (e.get_state(history=True), e.rebuilds)
            e.destroy()
    finally:
        Engine.check_every, Engine.team_check_every = default
    ref, rebuilds = out[1]
    assert rebuilds > 3
    for every in (7, 32):
        state, rb = out[every]
        assert rb == rebuilds, every
        for k in ref:
            np.testing.assert_array_equal(state[k], ref[k], err_msg=f"{k}, every {every}")
    e = _heap(t, True, teams=teams)
    e.restore(half)
    e.step(3000)
    resumed = e.get_state(history=True)
    e.destroy()
    for k in ref:
        np.testing.assert_array_equal(resumed[k], ref[k], err_msg=f"{k}, resumed")
