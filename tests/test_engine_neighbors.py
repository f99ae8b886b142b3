"""Neighbour search against an O(N^2) brute force, with the skin, periodic images, overflow."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from taichi_chute import physics
from trajectory_digest import live_slots

BOX = 7.0
SKIN = 0.3


def brute_force_pairs(pos, base, box_x, box_z, cut):
    """Directed pairs (i, j) with |r_ij| < cut; base items are numbered n + b."""
    allp = np.concatenate([pos, base]) if len(base) else pos
    d = pos[:, None, :] - allp[None, :, :]
    d[..., 0] -= box_x * np.round(d[..., 0] / box_x)
    d[..., 2] -= box_z * np.round(d[..., 2] / box_z)
    r2 = (d ** 2).sum(-1)
    i, j = np.nonzero(r2 < cut * cut)
    keep = i != j
    return set(zip(i[keep].tolist(), j[keep].tolist())), d


def listed_pairs(engine):
    """Listed (particle, partner) pairs, by particle (the engine's slots are sorted in space)."""
    s = engine.get_state(history=True)
    out = set()
    for i in range(engine.n):
        for k in range(s["nbr_count"][i]):
            out.add((i, int(s["nbr_nbr"][i, k])))
    return out


def random_scene(rng, n, n_base):
    pos = rng.random((n, 3)) * [BOX, 6.0, BOX]
    base = rng.random((n_base, 3)) * [BOX, 1.0, BOX] - [0, 1.2, 0]
    return pos, base


@pytest.fixture(scope="module")
def tables():
    return physics.build_tables([1.0, 2.0], [1.0, 1.0], 2e5, mu=0.5)


def make_engine(pos, species, base, tables, capacity=0, gravity=0.0):
    from taichi_chute.engine import Engine
    return Engine(pos, species, tables, BOX, BOX, physics.choose_dt(tables), base_positions=base,
                  skin=SKIN, capacity=capacity, gravity=gravity, y_hi=7.0)


# what a bit-for-bit comparison of two runs compares
TRAJECTORY = ("positions", "velocities", "omegas", "forces", "nbr_count", "nbr_nbr", "nbr_xi")


def trajectory_bits(e, keys=TRAJECTORY):
    """The engine's state and its live neighbour slots (springs included)."""
    s = live_slots(e.get_state(history=True))
    return {k: s[k] for k in keys}


def assert_same_bits(states):
    for other in states[1:]:
        for k, a in states[0].items():
            assert np.array_equal(a, other[k]), k


def gas(seed, n=150):
    """A random gas over a random base, two species, and its initial velocities."""
    rng = np.random.default_rng(seed)
    pos, base = random_scene(rng, n, 60)
    return pos, rng.integers(0, 2, len(pos)), base, rng.normal(0, 1.0, (len(pos), 3))


def test_random_configuration_equals_brute_force(taichi_arch, tables):
    rng = np.random.default_rng(1)
    pos, base = random_scene(rng, 300, 60)
    e = make_engine(pos, rng.integers(0, 2, 300), base, tables)
    want, d = brute_force_pairs(e.get_state()["positions"], base, BOX, BOX, 1.0 + SKIN)
    got = listed_pairs(e)
    assert got == want
    # the scene really exercises the periodic images and the base
    across = [(i, j) for i, j in want if j < 300 and (
        abs(pos[i, 0] - pos[j, 0]) > BOX / 2 or abs(pos[i, 2] - pos[j, 2]) > BOX / 2)]
    assert len(across) > 5
    assert any(j >= 300 for _, j in want)
    e.destroy()


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), n=st.integers(1, 250))
def test_property_list_equals_brute_force(taichi_arch, tables, seed, n):
    rng = np.random.default_rng(seed)
    pos, base = random_scene(rng, n, 20)
    e = make_engine(pos, rng.integers(0, 2, n), base, tables, capacity=40)
    want, _ = brute_force_pairs(e.get_state()["positions"], base, BOX, BOX, 1.0 + SKIN)
    assert listed_pairs(e) == want
    e.destroy()


@pytest.mark.slow
def test_overflow_grows_and_never_drops(taichi_arch, tables):
    rng = np.random.default_rng(2)
    pos, base = random_scene(rng, 300, 60)
    e = make_engine(pos, rng.integers(0, 2, 300), base, tables, capacity=2)
    assert e.list_grows >= 1 and e.nl.capacity > 2
    want, _ = brute_force_pairs(e.get_state()["positions"], base, BOX, BOX, 1.0 + SKIN)
    assert listed_pairs(e) == want
    e.destroy()


@pytest.mark.slow
def test_skin_list_stays_complete_while_moving(taichi_arch, tables):
    """Every touching pair is listed at every step; each rebuild equals the brute force."""
    rng = np.random.default_rng(3)
    # a dense gas: lattice with small random shifts and fast random velocities
    g = np.stack(np.meshgrid(np.arange(6) * 1.16 + 0.4, np.arange(5) * 1.16 + 0.6,
                             np.arange(6) * 1.16 + 0.4, indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    base = random_scene(rng, 0, 60)[1]
    e = make_engine(g, rng.integers(0, 2, n), base, tables, gravity=1.0)
    e.set_state(velocities=rng.normal(0, 2.0, (n, 3)))
    rebuilds = e.rebuilds
    checked = 0
    for _ in range(600):
        e.step(1)
        s = e.get_state()
        listed = listed_pairs(e)
        touching, _ = brute_force_pairs(s["positions"], base, BOX, BOX, 1.0)
        assert touching <= listed
        if e.rebuilds != rebuilds:
            rebuilds = e.rebuilds
            want, _ = brute_force_pairs(s["positions"], base, BOX, BOX, 1.0 + SKIN)
            assert listed == want
            checked += 1
    assert checked >= 3
    e.destroy()


def test_particle_far_above_surface_is_safe(taichi_arch, tables):
    rng = np.random.default_rng(4)
    pos, base = random_scene(rng, 100, 30)
    pos[0] = [1.0, 1e4, 1.0]   # ejected far above the grid
    pos[1] = [1.2, 1e4 + 0.5, 1.1]  # with a close neighbour up there
    pos[2] = [1.0, -50.0, 1.0]  # and one far below
    e = make_engine(pos, rng.integers(0, 2, 100), base, tables)
    want, _ = brute_force_pairs(e.get_state()["positions"], base, BOX, BOX, 1.0 + SKIN)
    assert listed_pairs(e) == want
    assert (0, 1) in want
    e.destroy()


@pytest.mark.slow
def test_spring_history_survives_rebuilds(taichi_arch):
    """A sphere held by static friction on a base sphere: forced rebuilds change nothing."""
    from taichi_chute.engine import Engine
    t = physics.build_tables([1.0], [1.0], 2e5, mu=0.5)
    runs = []
    for forced in (False, True):
        e = Engine([[3.05, 0.999, 3.0]], [0], t, BOX, BOX, physics.choose_dt(t),
                   base_positions=[[3.0, 0.0, 3.0]], theta_deg=5.0, skin=SKIN)
        traj = []
        for k in range(3000):
            e.step(1)
            if forced and k % 7 == 0:
                e.rebuild()
            traj.append(e.get_state()["positions"][0].copy())
        runs.append(np.array(traj))
        e.destroy()
    # static friction held it: moved far less than a sliding sphere would
    assert np.abs(runs[0][-1] - runs[0][0]).max() < 0.05
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.slow
def test_row_length_changes_no_bit_of_the_trajectory(taichi_arch, tables):
    """The row length is a layout choice (the hot loops' stride): the default rows, rows of
    40 slots, and rows too short for the scene (which grow at the first build and again as
    the gas is compressed by gravity) step the same trajectory bit for bit, spring history
    included."""
    rng = np.random.default_rng(5)
    g = np.stack(np.meshgrid(np.arange(6) * 1.16 + 0.4, np.arange(5) * 1.16 + 0.6,
                             np.arange(6) * 1.16 + 0.4, indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    base = random_scene(rng, 0, 60)[1]
    species = rng.integers(0, 2, n)
    v0 = rng.normal(0, 2.0, (n, 3))
    states, grows = [], []
    for capacity in (0, 40, 3):
        e = make_engine(g, species, base, tables, capacity=capacity, gravity=1.0)
        e.set_state(velocities=v0)
        e.step(400)
        assert e.rebuilds >= 3
        states.append(trajectory_bits(e))
        grows.append(e.list_grows)
        e.destroy()
    assert grows[1] == 0 and grows[2] >= 1
    assert np.abs(states[0]["nbr_xi"]).max() > 0  # springs were carried, not all zero
    assert_same_bits(states)


@pytest.mark.slow
def test_packed_rows_repack_and_grow_without_changing_a_bit(taichi_arch, tables):
    """The scatter passes walk packed rows (each row's higher partners and springs end to end)
    and update the springs there: packing them again mid-run, into storage too small so that
    it grows, continues the same trajectory bit for bit, and the rows the state exports carry
    the springs the packed rows hold."""
    pos, species, base, v0 = gas(7)
    states = []
    for repack in (False, True):
        e = make_engine(pos, species, base, tables, gravity=1.0)
        if not e.nl.packed:
            e.destroy()
            pytest.skip("packed rows are the scatter passes' (CPU backend)")
        e.set_state(velocities=v0)
        e.step(150)
        if repack:
            e.nl.unpack()
            e.nl._allocate_packed(1)
            e.nl.pack()
            half = e.nl.half.to_numpy()[: e.n]
            assert e.nl.packed_capacity >= half.sum() > 1
        e.step(250)
        states.append(trajectory_bits(e))
        e.destroy()
    assert np.abs(states[0]["nbr_xi"]).max() > 0  # springs were carried, not all zero
    assert_same_bits(states)


@pytest.mark.slow
def test_list_moved_mid_run_to_one_with_force_slots_changes_no_bit(taichi_arch, tables):
    """Asking for the contact forces mid-run (the stress) moves the rows to a new list with a
    force slot per entry, the previous list included (with packed rows, the packed rows are
    the previous list the next build carries the springs from): the trajectory goes on bit for
    bit as the one that never asked, through the rebuilds after the move."""
    pos, species, base, v0 = gas(11)
    states = []
    for record in (False, True):
        e = make_engine(pos, species, base, tables, gravity=1.0)
        e.set_state(velocities=v0)
        e.step(150)
        built = e.rebuilds
        if record:
            e.enable_contact_force_record()
        e.step(250)
        assert e.rebuilds > built  # the springs were carried from the moved list
        states.append(trajectory_bits(e))
        e.destroy()
    assert np.abs(states[0]["nbr_xi"]).max() > 0
    assert_same_bits(states)


@pytest.mark.slow
def test_overflow_with_live_springs_carries_them_to_the_grown_list(taichi_arch, tables):
    """A build whose rows overflow (made to, once, in a packed bed under gravity, where many
    springs are live) hands the previous list to a longer one, which builds again and carries
    the springs from it: the trajectory goes on bit for bit as the one that never overflowed.
    (With packed rows the previous list is the packed rows; without, the rows' copy of it.)"""
    rng = np.random.default_rng(13)
    g = np.stack(np.meshgrid(np.arange(6) * 1.02 + 0.4, np.arange(4) * 1.02 + 0.6,
                             np.arange(6) * 1.02 + 0.4, indexing="ij"), -1).reshape(-1, 3)
    base = random_scene(rng, 0, 60)[1]
    species = rng.integers(0, 2, len(g))
    v0 = rng.normal(0, 0.5, (len(g), 3))
    states, live = [], []
    for overflow in (False, True):
        e = make_engine(g, species, base, tables, gravity=1.0)
        e.set_state(velocities=v0)
        e.step(300)
        nl = e.nl
        live.append(int((np.abs(trajectory_bits(e, ["nbr_xi"])["nbr_xi"]) > 0).sum()))
        if overflow:
            def build_once(*args, nl=nl, kernel=nl._build):
                kernel(*args)
                nl.max_count[None] = nl.capacity + 1  # as a row that did not fit
                del nl._build
            nl._build = build_once
        built = e.rebuilds
        e.step(300)
        assert e.rebuilds > built
        if overflow:
            assert e.list_grows == 1 and e.nl is not nl
        states.append(trajectory_bits(e))
        e.destroy()
    assert min(live) > 20  # the overflow came with springs to carry
    assert_same_bits(states)
