"""Steady-state detection: a plateau of kinetic energy and centres of mass, and, while the species
still separate, enough fitted segregation times of flow."""
import os

import numpy as np
import pytest

from taichi_chute.steady import SteadyStateDetector

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WINDOW = 20.0


def _feed(det, tau, t_end=6000.0, amp=3.0, noise=0.0, seed=0):
    """Binary mixture relaxing with segregation time tau: light rises, heavy sinks by amp/2."""
    rng = np.random.default_rng(seed)
    for t in np.arange(WINDOW, t_end + WINDOW / 2, WINDOW):
        sep = 0.5 * amp * (1.0 - np.exp(-t / tau)) if tau else 0.0
        com = np.array([12.0 + sep, 12.0 - sep]) + noise * rng.standard_normal(2)
        ke = 9.0e4 * (1.0 + noise * rng.standard_normal())
        if det.update(t, ke, com) is not None:
            return det.steady_time
    return None


@pytest.mark.parametrize("tau", [300.0, 600.0, 900.0])
def test_a_slowly_separating_mixture_is_steady_only_after_four_segregation_times(tau):
    lax = _feed(SteadyStateDetector(relaxation_times=0.0), tau)
    det = SteadyStateDetector()
    t = _feed(det, tau)
    # the plateau alone fires while a tenth or more of the separation is still to come
    assert lax < 3.0 * tau
    assert 4.0 * tau <= t <= 4.0 * tau + 2 * WINDOW
    assert det.relaxation_time == pytest.approx(tau, rel=0.02)
    assert det.regime == "steady"


def test_a_fast_one_and_a_non_separating_one_are_judged_on_the_plateau():
    fast = SteadyStateDetector()
    t_fast = _feed(fast, 40.0)
    assert t_fast == _feed(SteadyStateDetector(relaxation_times=0.0), 40.0)
    assert t_fast >= 4 * 40.0
    none = SteadyStateDetector()
    assert _feed(none, 0.0) == 5 * WINDOW  # the first full set of windows
    assert none.relaxation_time is None


def test_noise_does_not_stop_a_separating_run_early():
    for seed in range(5):
        t = _feed(SteadyStateDetector(), 600.0, noise=0.01, seed=seed)
        assert t is not None and t >= 0.95 * 4 * 600.0, (seed, t)


def test_a_checkpoint_of_the_older_rule_is_replayed_and_runs_on():
    old = SteadyStateDetector(relaxation_times=0.0)
    _feed(old, 600.0)
    d = old.to_dict()
    assert d["steady_time"] is not None
    del d["relaxation_times"]  # as the older version wrote it
    det = SteadyStateDetector.from_dict(d)
    assert det.steady_time is None  # 4 tau not reached yet: the resumed run goes on
    same = SteadyStateDetector.from_dict(SteadyStateDetector().to_dict())
    assert same.relaxation_times == 4.0 and same.steady_time is None


def test_the_29_degree_study_run_was_stopped_too_early_by_the_plateau_alone():
    """The committed 29 degree run at the study's depth: the plateau rule alone stopped it at
    t = 1918; resumed under the full rule it ran on and stopped at 2918, 4 fitted segregation
    times of 450-800 (the report's fit after the dilation: ~610; this one from the tilt: ~730)."""
    xr = pytest.importorskip("xarray")
    path = os.path.join(ROOT, "results", "study_depth", "rho3_fL0.5_theta29", "profiles.nc")
    if not os.path.exists(path):
        pytest.skip("the study_depth run is not in this checkout")
    with xr.open_dataset(path) as ds:
        t = ds.time_bounds.values[:, 1] if "time_bounds" in ds else ds.time.values
        ke = (ds.kinetic_energy_translational.sum("species")
              + ds.kinetic_energy_rotational.sum("species")).values
        com = ds.center_of_mass_y.values
    lax, det = SteadyStateDetector(relaxation_times=0.0), SteadyStateDetector()
    for a, b, c in zip(t, ke, com):
        lax.update(a, b, c)
        det.update(a, b, c)
    assert lax.steady_time == pytest.approx(1918.5, abs=1.0)
    assert det.steady_time == pytest.approx(2917.7, abs=1.0)
    assert 450.0 < det.relaxation_time < 800.0
    assert det.steady_time >= 4.0 * det.relaxation_time


def test_the_projection_says_when_the_rule_can_first_call_a_separating_run_steady():
    """Halfway through a tau = 800 relaxation the projection's tau is the fitted one and its
    earliest steady time 4 tau; the detector calls it steady no earlier than that, and asking
    changes nothing the detector decides."""
    tau = 800.0
    det, probe = SteadyStateDetector(), SteadyStateDetector()
    projections = []
    for t in np.arange(WINDOW, 6000.0 + WINDOW / 2, WINDOW):
        sep = 1.5 * (1.0 - np.exp(-t / tau))
        for d in (det, probe):
            d.update(t, 9.0e4, np.array([12.0 + sep, 12.0 - sep]))
        projections.append((t, probe.projection()))
    half = dict(projections)[1600.0]
    assert half["relaxation_time"] == pytest.approx(tau, rel=0.02)
    assert half["steady_not_before"] == pytest.approx(4 * tau, rel=0.02)
    assert probe.steady_time == det.steady_time  # asking is free of side effects
    assert det.steady_time >= half["steady_not_before"] - WINDOW
    assert probe.projection()["steady_not_before"] == det.steady_time  # once steady: when
    early = dict(projections)[80.0]  # 0.1 tau: an almost straight record, tau not pinned
    assert not SteadyStateDetector.constrained(early["relaxation_time"], 80.0)
    assert SteadyStateDetector.constrained(half["relaxation_time"], 1600.0)
    # the status a run writes says so itself
    assert not early["projection_constrained"] and half["projection_constrained"]
    # one fitted tau of record pins it; less (still near the tilt's dilation) does not
    assert not SteadyStateDetector.constrained(800.0, 700.0)
    assert SteadyStateDetector.constrained(800.0, 800.0)


def test_no_projection_where_the_plateau_alone_decides():
    """One species, a mixture that does not separate, or too short a record: no projection."""
    from taichi_chute.steady import project

    t = np.arange(1, 50) * WINDOW
    none = {"relaxation_time": None, "steady_not_before": None, "projection_constrained": False}
    assert project(t, np.full((t.size, 1), 12.0)) == none
    assert project(t, np.column_stack([np.full(t.size, 12.0), np.full(t.size, 12.01)])) == none
    assert project(t[:3], np.array([[12.0, 12.0], [12.5, 11.5], [12.8, 11.2]])) == none
    sep = 1.5 * (1.0 - np.exp(-t / 300.0))
    p = project(t, np.column_stack([12.0 + sep, 12.0 - sep]))
    assert p["relaxation_time"] == pytest.approx(300.0, rel=0.02)
    assert p["steady_not_before"] == pytest.approx(1200.0, rel=0.02)


def test_a_ternary_waits_for_its_slowest_species_not_only_the_outer_pair():
    """In a ternary the middle species can settle long after the light and heavy ones have
    separated (3:2:1 at 70/20/10: tau 1599 for the medium species, 759 for the light-heavy
    separation at the stop): the rule takes the slowest of the separation and the middle
    species' offset from the mean centre of mass."""
    fast, slow = 300.0, 900.0
    det = SteadyStateDetector()
    outer = SteadyStateDetector()
    for t in np.arange(WINDOW, 6000.0 + WINDOW / 2, WINDOW):
        light = 12.4 + 1.5 * (1.0 - np.exp(-t / fast))
        heavy = 12.4 - 1.5 * (1.0 - np.exp(-t / fast))
        # the medium species ends between the others, after them; every species shares a
        # dilation of the bed
        dilation = 0.4 * (1.0 - np.exp(-t / 80.0))
        medium = 12.4 - 1.0 * (1.0 - np.exp(-t / slow))
        det.update(t, 9.0e4, np.array([light, medium, heavy]) + dilation)
        # the same record with the medium species left out: the light-heavy pair alone
        outer.update(t, 9.0e4, np.array([light, heavy]) + dilation)
    assert outer.steady_time <= 4.0 * fast + 2 * WINDOW
    assert 4.0 * slow <= det.steady_time <= 4.0 * slow + 2 * WINDOW
    assert det.relaxation_time == pytest.approx(slow, rel=0.02)


def test_a_ternarys_middle_species_is_judged_against_the_mixtures_centre():
    """The plain mean of the three centres of mass moves with the light and heavy species' own
    approach, so the medium species' offset from it mixes their tau with its own, and the stop
    lands wherever that mix puts it: here (a fast heavy minority) at a third of the medium
    species' 4 tau; on the real 70/20/10 record, at twice the stop needed. Weighted by the
    number fractions, the reference is the mixture's centre, which the bed's dilation alone
    moves."""
    f = np.array([0.7, 0.2, 0.1])
    fast, slow = 300.0, 600.0
    t = np.arange(WINDOW, 8000.0 + WINDOW / 2, WINDOW)
    # the medium and heavy sink and the light rises so that the mixture's centre stays put
    medium = -2.0 * (1.0 - np.exp(-t / slow))
    heavy = -6.0 * (1.0 - np.exp(-t / fast))
    light = -(f[1] * medium + f[2] * heavy) / f[0]
    dilation = 0.4 * (1.0 - np.exp(-t / 80.0))
    com = np.column_stack([light, medium, heavy]) + 12.0 + dilation[:, None]
    weighted = SteadyStateDetector(fractions=f)
    plain = SteadyStateDetector()
    for ti, c in zip(t, com):
        weighted.update(ti, 9.0e4, c)
        plain.update(ti, 9.0e4, c)
    assert weighted.relaxation_time == pytest.approx(slow, rel=0.02)
    assert 4.0 * slow <= weighted.steady_time <= 4.0 * slow + 2 * WINDOW
    # the plain mean mixes the heavy species' fast tau into the medium's offset: it fits 313
    # and stops at 1260, before the medium species has settled
    assert plain.steady_time < 0.6 * 4.0 * slow
    # the fractions travel with a checkpoint, and an older checkpoint takes the config's
    again = SteadyStateDetector.from_dict(weighted.to_dict())
    assert again.fractions == pytest.approx(list(f)) and again.steady_time == weighted.steady_time
    old = weighted.to_dict()
    del old["fractions"]
    assert SteadyStateDetector.from_dict(old, fractions=f).steady_time == weighted.steady_time
    with pytest.raises(ValueError, match="fractions"):
        SteadyStateDetector(fractions=[0.5, -0.1, 0.6])
