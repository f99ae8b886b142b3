"""Replicate groups: their steady windows, the drag c seed by seed, the RMSD's seed-to-seed noise."""
import math

import numpy as np
import pytest

from analysis import calibration, synthetic
from analysis.report.rendering import drag_spread

MAIN = {"drag": 2.69, "drag_stderr": 0.047, "case": "rho=3 f_L=0.5 theta=25 mixed",
        "steady": True}


def test_spread_of_the_replicates_fitted_on_the_same_case():
    reps = [{**MAIN, "drag": c} for c in (2.6, 2.7, 2.9)]
    doc, note = drag_spread(MAIN, reps)
    assert doc["replicates"] == [2.6, 2.7, 2.9]
    assert np.isclose(doc["replicate_spread"], np.std([2.6, 2.7, 2.9], ddof=1))
    assert "2.6, 2.7, 2.9" in note and "0.15" in note and "0.047" in note


def test_a_replicate_calibrated_on_another_case_is_no_replicate():
    # a replicate analysis that lacks the calibration case falls back to another group
    reps = [{**MAIN, "drag": 2.6}, {**MAIN, "drag": 3.4, "case": "rho=5 f_L=0.5 theta=25 mixed"}]
    assert drag_spread(MAIN, reps) == ({}, "")
    assert drag_spread({}, [MAIN, MAIN]) == ({}, "")


def test_seeds_of_one_drag_scatter_by_about_the_fit_error():
    """What the spread measures: replicates of one material (c = 2.5) fitted alone scatter by
    about their own fit error (the noise of a profile), not by zero."""
    fits = [calibration.calibrate_drag(synthetic.steady_mixture_run(
        fractions=(0.5, 0.5), drag=2.5, noise=0.02, seed=s), height=24.0) for s in range(4)]
    c = np.array([float(f.drag) for f in fits])
    se = np.array([float(f.drag_stderr) for f in fits])
    doc, _ = drag_spread({**MAIN, "drag": c[0], "drag_stderr": se[0]},
                         [{**MAIN, "drag": x} for x in c])
    assert 0.2 * se.mean() < doc["replicate_spread"] < 5 * se.mean()
    assert abs(c.mean() - 2.5) < 3 * se.mean()


# ---- the steady windows of a replicate group

from types import SimpleNamespace  # noqa: E402

from analysis.report.analyses import _own_steady_windows  # noqa: E402
from analysis.report.discovery import Group  # noqa: E402


def _replicates(n_windows, drags):
    runs = []
    for k, (n, c) in enumerate(zip(n_windows, drags)):
        ds = synthetic.steady_mixture_run(fractions=(0.5, 0.5), drag=c, noise=0.01,
                                          n_windows=n, seed=k)
        phi = ds.packing_fraction
        ds["center_of_mass_y"] = (phi * ds.y).sum("y") / phi.sum("y")
        runs.append(SimpleNamespace(ds=ds, status={"steady_state_time":
                                                   float(ds.time.values[-1]) + 10.0}))
    return Group(ratio="3", composition=(0.5, 0.5), theta=25.0, arrangement="mixed", runs=runs)


def test_replicates_stopping_at_their_own_steady_times_all_enter_the_window():
    """Two seeds that stop 40 time units apart: the group's window holds each one's own last
    steady windows, so its mean profile is the mean of the two, not the longer run's alone."""
    g = _replicates((10, 8), (2.2, 3.0))
    g.ds = g.runs[0].ds
    window, spans, seeds = _own_steady_windows(g, t_tau=None)
    k = window.sizes["time"]
    assert k == 5  # the runner's plateau: the 5 windows ending at the steady time
    a, b = (r.ds.isel(time=slice(-k, None)) for r in g.runs)
    np.testing.assert_allclose(window.packing_fraction.values,
                               0.5 * (a.packing_fraction.values + b.packing_fraction.values))
    np.testing.assert_allclose(window.time.values, a.time.values)
    assert spans[0][1] - spans[1][1] == 40.0
    for w, r in zip(seeds, g.runs):  # each seed's own windows, at its own times
        np.testing.assert_allclose(w.time.values, r.ds.time.values[-k:])
    # the drag fitted on it lies between the two seeds' own
    c = float(calibration.calibrate_drag(window, height=24.0).drag)
    assert 2.2 < c < 3.0


def test_a_replicate_without_a_steady_verdict_leaves_the_common_windows():
    g = _replicates((10, 8), (2.5, 2.5))
    g.runs[1].status = {"steady_state_time": None}
    assert _own_steady_windows(g, t_tau=None) is None
    g.runs[1].status = {"steady_state_time": 1e6}  # steady after its record ends: no windows
    assert _own_steady_windows(g, t_tau=None) is None


# ---- the RMSD's seed-to-seed noise

from analysis.report.rendering import rmsd_spread, rmsd_ties  # noqa: E402


def _pred(label, theta, seed_rmsd):
    g = SimpleNamespace(label=label, theta=theta, binary=True, light="light",
                        species=["light", "heavy"])
    return {"group": g, "seed_rmsd": {m: {"light": v, "heavy": v} for m, v in seed_rmsd.items()}}


def test_rmsd_noise_of_the_gap_between_models_is_the_seeds_spread_of_the_difference():
    # a profile's noise common to both models moves both RMSDs: the gap is steadier than either
    pf, quad = [0.010, 0.014, 0.012], [0.011, 0.0155, 0.0125]
    note, gaps = rmsd_spread({"a": _pred("g theta=25 mixed", 25.0,
                                         {"particle-force": pf, "quadratic": quad}),
                              "b": {"group": SimpleNamespace(label="single", theta=25.0,
                                                              binary=True, light="light"),
                                    "seed_rmsd": {}}})
    assert "g theta=25 mixed: particle force 0.012 ± 0.002, quadratic 0.013 ± 0.0023" in note
    assert "(n = 3)" in note and "single" not in note
    np.testing.assert_allclose(gaps[25.0]["quadratic"],
                               np.std(np.subtract(pf, quad), ddof=1))
    assert gaps[25.0]["quadratic"] < 0.5 * np.std(pf, ddof=1)
    assert rmsd_spread({"b": _pred("x", 25.0, {})}) == ("", {})


def _row(label, lin, quad, pf):
    return {"group": label, "linear": {"value": lin}, "quadratic": {"value": quad},
            "particle_force": {"value": pf}}


def test_a_gap_within_the_seed_noise_is_a_tie_and_a_wider_one_a_loss():
    rows = [_row("a theta=25 mixed", 0.10, 0.030, 0.010),   # particle force best
            _row("b theta=25 mixed", 0.10, 0.0150, 0.0160),  # gap 0.001 < 2 x 0.001
            _row("c theta=25 mixed", 0.10, 0.009, 0.024),    # gap 0.015: beaten
            _row("d theta=29 mixed", 0.10, 0.020, 0.021),    # no noise measured at 29 degrees
            _row("e theta=25 heavy_near_base", 0.1, 0.001, 0.5)]  # not a mixed start: ignored
    theta = {"a theta=25 mixed": 25.0, "b theta=25 mixed": 25.0, "c theta=25 mixed": 25.0,
             "d theta=29 mixed": 29.0, "e theta=25 heavy_near_base": 25.0}
    note = rmsd_ties(rows, theta, {25.0: {"quadratic": 0.001, "linear": 0.02}})
    assert "smallest in 1 of 4 mixed-start rows and tied with the smallest in 1 more" in note
    assert "b theta=25 mixed (quadratic by 0.001, tie below 0.002)" in note
    beaten = note.split("beaten beyond the noise in ")[1]
    assert "c theta=25 mixed" in beaten and "d theta=29 mixed (quadratic by 0.001; no seed" in beaten
    assert rmsd_ties(rows[:1], theta, {}) == ""  # nothing lost: nothing to say


def test_rmsd_cells_fitted_in_and_out_of_sample_are_not_replicates():
    from analysis.report.marks import replicate_values
    from analysis.report.tables import Table

    def doc(q, sample):
        return {"rmsd": Table("rmsd", "", [], rows=[{
            "group": "g", "species": "light", "sample": sample,
            "quadratic": {"value": q, "stderr": None}}])}

    out = "linear: out-of-sample; quadratic: out-of-sample"
    ins = "linear: out-of-sample; quadratic: in-sample"
    vals = replicate_values([doc(0.012, out), doc(0.010, ins), doc(0.011, ins)])
    got = {k[1][2]: v for k, v in vals.items() if k[0] == "rmsd"}
    assert got == {out: [0.012], ins: [0.010, 0.011]}


def test_a_single_runs_rmsd_mark_borrows_the_seed_spread_of_its_angle():
    from analysis.report import marks
    from analysis.report.rendering import borrowed_rmsd_spread, rmsd_level_noise
    from analysis.report.tables import Table

    quad25 = [0.011, 0.0125, 0.0135]
    pred = {"rep": _pred("rep theta=25 mixed", 25.0, {"quadratic": quad25,
                                                       "particle-force": [0.01, 0.011, 0.012]})}
    noise = rmsd_level_noise(pred)
    np.testing.assert_allclose(noise[25.0]["quadratic"][0], np.std(quad25, ddof=1))
    assert noise[25.0]["quadratic"][1].startswith("borrowed") and "(n = 3)" in \
        noise[25.0]["quadratic"][1]
    sd = float(np.std(quad25, ddof=1))
    # the study's "0.06" is 0.055..0.065: its rounding 0.005 enters beside our seed spread
    both = math.hypot(sd, 0.005)
    rows = [{"group": "near theta=25 mixed", "quadratic": {"value": 0.06 + 1.9 * both},
             "quadratic_published": 0.06},
            {"group": "far theta=25 mixed", "quadratic": {"value": 0.06 + 2.1 * both},
             "quadratic_published": 0.06},
            {"group": "steep theta=29 mixed", "quadratic": {"value": 0.06 + 2.1 * 0.005},
             "quadratic_published": 0.06}]
    T = Table("rmsd", "", [], rows=rows)
    theta = {"near theta=25 mixed": 25.0, "far theta=25 mixed": 25.0,
             "steep theta=29 mixed": 29.0}
    marks.apply_marks({"rmsd": T}, lambda key, row: None, {}, borrowed_rmsd_spread(pred, theta))
    near, far, steep = (r["quadratic_mark"] for r in rows)
    assert near["mark"] == "reproduced" and near["spread_source"].startswith("borrowed")
    assert far["mark"] == "differs" and far["text"].endswith(", borrowed)")
    np.testing.assert_allclose(far["sigma"], both)
    # no replicate group at 29 degrees: nothing to borrow, the printed value's rounding alone
    assert steep["mark"] == "differs" and steep["spread"] is None
    assert steep["published_source"] == "rounding" and steep["sigma"] == pytest.approx(0.005)


def test_a_single_runs_tau_and_d_marks_borrow_the_replicates_relative_spread():
    """A fit's standard error is not a seed-to-seed spread: a single run's tau (per species) and
    D_avg take the replicate group's relative spread at their angle, times their own value,
    where that is larger than their standard error; a replicate group keeps its own spread."""
    from analysis.report import marks
    from analysis.report.rendering import borrowed_spread, replicate_level_noise
    from analysis.report.tables import Table

    rep = SimpleNamespace(label="rep theta=25 mixed", theta=25.0)
    groups = [rep, SimpleNamespace(label="one theta=25 mixed", theta=25.0),
              SimpleNamespace(label="steep theta=29 mixed", theta=29.0)]
    theta = {g.label: g.theta for g in groups}
    tau_light, tau_mix, d_avg = [880.0, 900.0, 920.0], [850.0, 860.0, 870.0], [0.014, 0.015, 0.016]
    replicates = {("timescale", (rep.label, "light"), "tau"): tau_light,
                  ("timescale", (rep.label, "mixture"), "tau"): tau_mix,
                  ("diffusivity", (rep.label,), "D_avg"): d_avg}
    noise = replicate_level_noise(replicates, groups)
    rel_light = np.std(tau_light, ddof=1) / np.mean(tau_light)
    np.testing.assert_allclose(noise[("timescale", 25.0, "tau", "light")][0], rel_light)
    assert ("timescale", 29.0, "tau", "light") not in noise

    def tau_row(group, species, value, stderr, published):
        return {"group": group, "species": species, "tau": {"value": value, "stderr": stderr},
                "tau_published": published}
    # 2000 with a 5 % relative spread of its seeds: 100; published 2150 is 1.5 spreads away
    rows = [tau_row("one theta=25 mixed", "light", 2000.0, 10.0, 2000.0 * (1 + 3 * rel_light)),
            tau_row("one theta=25 mixed", "light", 2000.0, 10.0, 2000.0 * (1 + 1.5 * rel_light)),
            tau_row("one theta=25 mixed", "light", 2000.0, 400.0, 2000.0 * (1 + 3 * rel_light)),
            tau_row("steep theta=29 mixed", "light", 2000.0, 10.0, 2000.0 * (1 + 1.5 * rel_light)),
            tau_row(rep.label, "light", 900.0, 1.0, 900.0 * (1 + 1.5 * rel_light))]
    d_rows = [{"group": "one theta=25 mixed", "D_avg": {"value": 0.02, "stderr": 1e-5},
               "D_published": 0.021}]
    tables = {"timescale": Table("timescale", "", [], rows=rows),
              "diffusivity": Table("diffusivity", "", [], rows=d_rows)}
    marks.apply_marks(tables, lambda key, row: None, replicates,
                      borrowed_spread({}, theta, replicates, groups))
    far, near, own, steep, group = (r["tau_mark"] for r in rows)
    assert far["mark"] == "differs" and far["text"].endswith(", borrowed)")
    np.testing.assert_allclose(far["spread"], 2000.0 * rel_light)
    assert near["mark"] == "reproduced" and near["spread_source"].startswith("borrowed")
    assert "tau (light) of rep theta=25 mixed" in near["spread_source"]
    # a standard error larger than the borrowed spread stays
    assert own["spread"] == 400.0 and own["spread_source"].startswith("standard error")
    # nothing to borrow at 29 degrees: the fit's standard error, so 1.5 borrowed spreads differ
    assert steep["mark"] == "differs" and steep["spread_source"] == "standard error"
    # the replicate group's own seeds
    assert group["spread_source"] == "replicate std (n = 3)"
    rel_d = np.std(d_avg, ddof=1) / np.mean(d_avg)
    d_mark = d_rows[0]["D_mark"]
    np.testing.assert_allclose(d_mark["spread"], 0.02 * rel_d)
    assert d_mark["mark"] == "reproduced"  # 0.001 off, 2 x 0.02 x 0.067 = 0.0027 allowed


def test_a_pooled_s_d_borrows_its_familys_seed_spread_over_the_square_root_of_the_pool():
    """A pooled S_D or A, B has no replicate of its own (the replicate analyses pool other sets
    of compositions): it takes the absolute seed spread of the family's replicated composition,
    divided by sqrt(n) for the n independent runs pooled; another family lends nothing."""
    from analysis.report import marks
    from analysis.report.rendering import family_level_noise
    from analysis.report.tables import Table

    fam = "rho=3 theta=25 mixed"
    heavy = [-0.019, -0.021, -0.023]  # signed as the analysis gives them; |S_D| is compared
    replicates = {("segregation_length", (fam, "f_L=0.5", "1.0"), "S_D_heavy"): heavy,
                  ("segregation_length", ("rho=5 theta=25 mixed", "f_L=0.5", "1.0"),
                   "S_D_heavy"): [-0.01, -0.05]}
    borrowed = family_level_noise(replicates)
    sd = float(np.std(np.abs(heavy), ddof=1))
    pooled = {"family": fam, "scope": "pooled 0.2,0.4,0.5,0.6,0.8", "t_f": 1.0}
    got, src = borrowed("segregation_length", pooled, "S_D_heavy")
    np.testing.assert_allclose(got, sd / math.sqrt(5))
    assert src.startswith("borrowed") and "sqrt(5)" in src
    single = {"family": fam, "scope": "f_L=0.2", "t_f": 1.0}
    np.testing.assert_allclose(borrowed("segregation_length", single, "S_D_heavy")[0], sd)
    assert borrowed("segregation_length", {**pooled, "t_f": 2.0}, "S_D_heavy") is None
    assert borrowed("segregation_length", {**pooled, "family": "rho=2 theta=25 mixed"},
                    "S_D_heavy") is None
    # in a mark: the borrowed spread beats the smaller fit error, and sets the study's noise
    rows = [{**pooled, "S_D_heavy": {"value": -0.0208, "stderr": 1e-4}, "pub_heavy": 0.031}]
    T = Table("segregation_length", "", [], rows=rows)
    marks.apply_marks({"segregation_length": T}, lambda key, row: None, replicates,
                      lambda key, row, col: borrowed(key, row, col))
    m = rows[0]["mark_heavy"]
    np.testing.assert_allclose(m["spread"], sd / math.sqrt(5))
    np.testing.assert_allclose(m["published_spread"],
                               max(5e-4, sd / math.sqrt(5) / 0.031 * 0.031))
    assert m["mark"] == "differs"
