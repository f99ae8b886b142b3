"""The report's header, comparison marks and coverage (analysis.report.marks).

The marking rule on hand-made numbers, the depth measure on Datasets with a known surface, the
error-bound lookup on a benchmark JSON and run configs written here, the coverage status of a
table with cases missing, and one report built from synthetic run directories (as in
tests/test_analysis_report.py) with two replicates of one group at half the study's depth.
"""
import json
import math
import shutil
import types

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from analysis import report, synthetic  # noqa: E402
from analysis.report import marks  # noqa: E402
from analysis.report.tables import Table  # noqa: E402

from test_analysis_report import CONFIG  # noqa: E402


# ------------------------------------------------------------------------------ the rule
def test_value_within_two_spreads_is_reproduced():
    m = marks.mark(1.05, 1.0, 0.03, "standard error")
    assert m["mark"] == "reproduced" and m["text"] == "reproduced"
    assert m["x_pct"] == pytest.approx(5.0) and m["y_pct"] == pytest.approx(3.0)
    # exactly 2 spreads away still counts as reproduced (rounding does not flip it); beyond not
    assert marks.mark(0.94, 1.0, 0.03)["mark"] == "reproduced"
    assert marks.mark(0.9399, 1.0, 0.03)["mark"] == "differs"


def test_value_outside_two_spreads_differs_with_x_and_y():
    m = marks.mark(1.10, 1.0, 0.03, "standard error")
    assert m["mark"] == "differs"
    assert m["x_pct"] == pytest.approx(10.0) and m["y_pct"] == pytest.approx(3.0)
    assert m["text"] == "differs by +10 % (spread 3.0 %)"
    # X relative to the published value (a negative one too), Y relative to its magnitude
    m = marks.mark(-0.0176, -0.054, 0.0086)
    assert m["mark"] == "differs"
    assert m["x_pct"] == pytest.approx(100 * (-0.0176 + 0.054) / -0.054)
    assert m["y_pct"] == pytest.approx(100 * 0.0086 / 0.054)
    assert m["text"] == "differs by -67 % (spread 16 %)"
    # no spread known: reproduced only if equal
    assert marks.mark(1.01, 1.0, None)["text"] == "differs by +1 % (spread unknown)"
    assert marks.mark(1.0, 1.0, None)["mark"] == "reproduced"
    # a sub-percent difference beyond a tiny spread keeps its figures (never "-0 %", "0.0 %")
    assert marks.mark(0.9998, 1.0, 1e-5)["text"] == "differs by -0.02 % (spread 0.001 %)"
    assert marks.mark(None, 1.0, 0.1)["mark"] == "not run"
    assert marks.mark(1.0, None, 0.1) is None


def test_spread_is_replicate_std_never_below_the_fit_error():
    s, src = marks.spread_of(0.05, [1.0, 1.2])
    assert s == pytest.approx(np.std([1.0, 1.2], ddof=1)) and src == "replicate std (n = 2)"
    s, src = marks.spread_of(0.05, [1.0, 1.2, 0.8])
    assert s == pytest.approx(0.2) and src == "replicate std (n = 3)"
    # seeds that happen to agree closely do not shrink the spread below the fit's own error
    s, src = marks.spread_of(0.5, [1.0, 1.2])
    assert s == 0.5 and src.startswith("standard error (above the replicate std")
    assert marks.spread_of(0.05, [1.0]) == (0.05, "standard error")
    assert marks.spread_of(float("nan"), []) == (None, "none")
    # the same value is reproduced with the wide replicate spread, differs with the fit error
    s_rep, _ = marks.spread_of(0.001, [1.0, 1.2])
    s_fit, _ = marks.spread_of(0.001, [1.0])
    assert marks.mark(1.2, 1.0, s_rep)["mark"] == "reproduced"
    assert marks.mark(1.2, 1.0, s_fit)["mark"] == "differs"


@pytest.mark.parametrize("table, column, printed, half", [
    ("timescale", "tau", "1157", 0.5),               # Table 1: whole time units
    ("segregation_length", "S_D_heavy", "0.020", 5e-4),  # Table 2: three decimals, "0.020"
    ("quadratic", "A_HL", "-0.004", 5e-4),          # Tables 3, 4
    ("diffusivity", "D_avg", "0.0121", 5e-5),       # Table S1: four decimals
    ("rmsd", "quadratic", "0.10", 5e-3),            # section 5: "0.10" is 0.095..0.105
    ("rmsd", "quadratic_own", "0.02", 5e-3),
])
def test_the_published_values_rounding_is_half_its_last_printed_digit(table, column, printed,
                                                                      half):
    assert marks.rounding_spread(table, column) == pytest.approx(half, rel=1e-12)
    # the width is the printed digit's, not the float's: "0.020" prints three decimals
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    assert marks.rounding_spread(table, column) == pytest.approx(0.5 * 10.0 ** -decimals)
    assert marks.rounding_spread("timescale", "no such column") is None


def test_the_rule_combines_both_spreads_in_quadrature():
    # 0.06 printed (0.055..0.065), ours 0.07 +- 0.002: 2 sqrt(0.002^2 + 0.005^2) = 0.01077
    m = marks.mark(0.07, 0.06, 0.002, published_spread=0.005)
    assert m["mark"] == "reproduced"
    assert m["sigma"] == pytest.approx(math.hypot(0.002, 0.005))
    # the one-sided rule (2 x 0.002 = 0.004) would have called it a difference
    assert marks.mark(0.07, 0.06, 0.002)["mark"] == "differs"
    # just beyond the combined width: differs, Y = 100 sigma/|published|
    m = marks.mark(0.0708, 0.06, 0.002, published_spread=0.005)
    assert m["mark"] == "differs"
    assert m["y_pct"] == pytest.approx(100 * math.hypot(0.002, 0.005) / 0.06)
    assert m["text"] == "differs by +18 % (spread 9.0 %)"


def test_the_published_spread_is_rounding_or_our_relative_seed_noise():
    # D_avg 0.0121 printed; ours 0.0158 with a seed spread 0.0004 (2.5 %): the study's own seed
    # noise 0.0004/0.0158 x 0.0121 = 0.000306 beats its rounding 0.00005
    s, src = marks.published_spread(0.0158, 0.0121, 0.0004, 5e-5)
    assert src == "seed noise" and s == pytest.approx(0.0004 / 0.0158 * 0.0121)
    # without a seed spread only the rounding is known
    assert marks.published_spread(0.0158, 0.0121, None, 5e-5) == (5e-5, "rounding")
    # a seed noise below the rounding leaves the rounding
    assert marks.published_spread(1376.0, 1197.0, 0.1, 0.5) == (0.5, "rounding")
    # relative to the larger magnitude: ours near zero does not inflate the study's noise
    s, _ = marks.published_spread(0.0007, -0.004, 0.0015, 5e-4)
    assert s == pytest.approx(0.0015)


def test_opposite_signs_near_zero_differ_only_beyond_both_spreads():
    """A_HL at 29 degrees: ours +0.0007, the study -0.004, a gap of 0.0047. A sign is no
    verdict by itself: with ours +- 0.0015 the two-sided 2 sqrt(0.0015^2 + 0.0015^2) = 0.00424
    falls short of the gap, and it differs; a spread relative to our near-zero value
    (0.0015/0.0007 = 214 %) would have given the study a noise of 0.0086 and passed it. With
    the report's fit error of the pooled fit, 0.0028 (above its seeds' spread / sqrt(5)), the
    gap is inside 2 sqrt(0.0028^2 + 0.0005^2) = 0.0057: our value is not known to be
    positive."""
    s_pub, _ = marks.published_spread(0.0007, -0.004, 0.0015, marks.rounding_spread(
        "quadratic", "A_HL"))
    m = marks.mark(0.0007, -0.004, 0.0015, published_spread=s_pub)
    assert m["mark"] == "differs"
    assert 2 * m["sigma"] == pytest.approx(2 * math.hypot(0.0015, 0.0015))
    assert abs(0.0007 + 0.004) > 2 * m["sigma"]
    naive = 0.0015 / 0.0007 * 0.004
    assert abs(0.0007 + 0.004) <= 2 * math.hypot(0.0015, naive)
    s_pub, src = marks.published_spread(0.0007, -0.004, 0.0028, 5e-4)
    assert src == "seed noise" and s_pub == pytest.approx(0.0028)
    # the report's case: its seeds' borrowed spread (0.0004 here) is below the rounding
    s_pub, src = marks.published_spread(0.0007, -0.004, 0.0004, 5e-4)
    assert (s_pub, src) == (5e-4, "rounding")
    m = marks.mark(0.0007, -0.004, 0.0028, published_spread=s_pub)
    assert m["mark"] == "reproduced" and 2 * m["sigma"] == pytest.approx(
        2 * math.hypot(0.0028, 0.0005))


def test_inputs_and_derived_values_are_shown_not_counted():
    assert not marks.is_counted("diffusivity", {}, "b")
    assert not marks.is_counted("c_d", {}, "c_d")
    assert not marks.is_counted("timescale", {"species": "mixture"}, "tau")
    assert not marks.is_counted("segregation_length", {}, "S_D_mean")
    assert marks.is_counted("timescale", {"species": "light"}, "tau")
    assert marks.is_counted("diffusivity", {}, "D_avg")
    assert marks.is_counted("segregation_length", {}, "S_D_heavy")
    m = marks.mark(0.030, 0.041, 0.001, counted=False)
    assert m["counted"] is False and m["text"].endswith("[not counted]")


def test_differs_explained_only_where_the_switch_reproduces_under_the_same_rule():
    T = Table("diffusivity", "D", [("group", "group"), ("D_avg", "D_avg"),
                                   ("D_published", "study"), ("D_mark", "mark"),
                                   ("b", "b"), ("b_published", "b study"), ("b_mark", "b mark"),
                                   ("D_avg_short", "short"), ("D_short_mark", "short mark"),
                                   ("b_short", "b short"), ("b_short_mark", "b short mark"),
                                   ("notes", "notes")])
    cell = lambda v, se: {"value": v, "stderr": se}
    T.rows = [
        # 30 % high, the short lags within 1 %: explained
        {"group": "a", "D_avg": cell(0.0147, 1e-4), "D_published": 0.0113,
         "D_avg_short": cell(0.0114, 1e-4)},
        # 30 % high, the short lags 15 % high: differs, not explained
        {"group": "b", "D_avg": cell(0.0147, 1e-4), "D_published": 0.0113,
         "D_avg_short": cell(0.0130, 1e-4)},
        # reproduced already: stays reproduced
        {"group": "c", "D_avg": cell(0.0114, 1e-4), "D_published": 0.0113,
         "D_avg_short": cell(0.0100, 1e-4)}]
    marks.apply_marks({"diffusivity": T}, lambda key, row: None, {})
    a, b, c = (r["D_mark"] for r in T.rows)
    assert a["mark"] == "differs, explained" and "explained by D_avg from the MSD" in a["text"]
    assert b["mark"] == "differs" and "explained" not in b["text"]
    assert c["mark"] == "reproduced"
    # s_pub of a cell without replicates is the rounding of the printed 0.0113
    assert a["published_spread"] == pytest.approx(5e-5) and a["published_source"] == "rounding"


def test_depth_flag_only_beyond_20_percent_of_the_study_depth():
    assert marks.depth_flag(12.0) == "(H = 12 d, study 24 d)"
    assert marks.depth_flag(18.9) == "(H = 19 d, study 24 d)"   # 21 % shallower
    assert marks.depth_flag(19.5) == ""                         # 19 % shallower
    assert marks.depth_flag(24.3) == ""
    assert marks.depth_flag(29.5) == "(H = 30 d, study 24 d)"
    assert marks.depth_flag(None) == "" and marks.depth_flag(float("nan")) == ""
    m = marks.mark(1.10, 1.0, 0.03, flag=marks.depth_flag(12.0))
    assert m["text"] == "differs by +10 % (spread 3.0 %) (H = 12 d, study 24 d)"
    assert marks.mark(1.0, 1.0, 0.03, flag="(H = 12 d, study 24 d)")["text"] == \
        "reproduced (H = 12 d, study 24 d)"


# ----------------------------------------------------------------------------- the depth
def _layer(H, y_top=30, phi_bulk=0.58, width=0.6, box=10.0):
    """Two species, tanh surface of half-width ``width`` at y = H (phi = phi_bulk/2 there)."""
    y = np.arange(y_top) + 0.5
    phi = phi_bulk * 0.5 * (1 - np.tanh((y - H) / width))
    pj = np.stack([0.4 * phi, 0.6 * phi], axis=-1)[None].repeat(3, axis=0)
    n = int(round(H * box * box * phi_bulk / (math.pi / 6)))
    return xr.Dataset({"packing_fraction": (("time", "y", "species"), pj)},
                      coords={"time": [10.0, 30.0, 50.0], "y": y,
                              "species": ["light", "heavy"], "diameter": ("species", [1., 1.])},
                      attrs={"n_particles": n, "box_x": box, "box_z": box})


@pytest.mark.parametrize("H", [12.0, 13.3, 17.75, 24.4])
def test_surface_height_of_a_known_surface(H):
    out = marks.surface_height(_layer(H))
    assert abs(out["H"] - H) < 0.5
    assert out["phi_bulk"] == pytest.approx(0.58, abs=0.005)
    # the particle count of a layer of that depth gives the same depth back
    assert abs(out["H_from_count"] - H) < 0.5
    assert out["window_t"] == 50.0


def test_surface_height_uses_the_last_window_of_a_synthetic_run():
    ds = synthetic.segregating_run(height=14.0, tau=200.0, t_end=400.0, seed=3)
    assert abs(marks.surface_height(ds)["H"] - 14.0) < 0.5
    # a shallower first window does not move the measure of the last one
    ds["packing_fraction"][0, 10:] = 0.0
    assert abs(marks.surface_height(ds)["H"] - 14.0) < 0.5
    assert marks.surface_height(ds, time_index=0)["H"] < 11.0


# ---------------------------------------------------------------------- the error bound
def _contact_toml(k_n, gamma_n, softening, spc):
    return (f"[contact]\nk_n = {k_n}\ndamping = \"gamma\"\ngamma_n = {gamma_n}\n"
            f"gamma_t = 0.0\nfriction = 0.5\nsoftening = {softening}\n\n"
            f"[time]\nsteps_per_contact = {spc}\n")


@pytest.fixture
def bench_json(tmp_path):
    """A benchmark JSON in the benchmark's layout, with the configs of the runs it names."""
    settings = {"ref": (2e5, 50.0, 1.0, 50.0), "soft10_tc20": (2e5, 50.0, 10.0, 20.0)}
    for key, (k_n, g, s, spc) in settings.items():
        for seed in (101, 102):
            d = tmp_path / "results" / "segregation_error" / f"{key}_s{seed}"
            d.mkdir(parents=True)
            (d / "config.toml").write_text(_contact_toml(k_n, g, s, spc))
    q = lambda rd, within, n: {"n": n, "mean": 1.0, "std": 0.1, "relative_difference": rd,
                               "within_reference_spread": within}
    ref = {k: {"n": 2, "mean": 1.0, "std": 0.1} for k in
           ("segregation_rate", "diffusivity_avg", "segregation_length_mean", "mean_velocity_x")}
    doc = {"root": "results/segregation_error", "scene": "test scene",
           "settings": {
               "ref": {"label": "reference", "replicates": 2, "runs": ["ref_s101", "ref_s102"],
                       **ref},
               "soft10_tc20": {"label": "a label that names nothing", "replicates": 2,
                               "runs": ["soft10_tc20_s101", "soft10_tc20_s102"],
                               "segregation_rate": q(0.0936, False, 2),
                               "diffusivity_avg": q(0.288, False, 2),
                               "segregation_length_mean": q(-0.0707, True, 2),
                               "mean_velocity_x": q(0.256, False, 2)}}}
    path = tmp_path / "benchmarks" / "results" / "segregation_error.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(doc))
    return str(path)


def test_error_bound_matches_the_contact_set_by_numbers(bench_json):
    # k_n 2e4 at gamma_n 50/sqrt(10), unsoftened: the same contacts as softening 10 of the
    # stiff set, though written differently
    cs = marks.contact_set({"contact": {"k_n": 2e4, "damping": "gamma",
                                        "gamma_n": 50 / math.sqrt(10), "gamma_t": 0.0,
                                        "friction": 0.5},
                            "time": {"steps_per_contact": 20.0}}, {"dt": 1e-3})
    assert cs["softening"] == 1.0 and "softening" in cs["defaulted"]
    b = marks.error_bound(cs, bench_json)
    assert b["matched"] and b["setting"] == "soft10_tc20" and not b["is_reference"]
    assert b["replicates"] == 2 and b["reference_replicates"] == 2
    q = b["quantities"]
    assert q["segregation_rate"]["relative_difference"] == pytest.approx(0.0936)
    assert q["diffusivity_avg"]["within_reference_spread"] is False
    assert q["segregation_length_mean"]["within_reference_spread"] is True
    text = marks.describe_bound(b)
    assert "segregation rate d(y_L - y_H)/dt +9.4 % (2 vs 2 replicates, outside" in text
    assert "S_D -7.1 % (2 vs 2 replicates, within" in text
    # the reference itself
    ref = marks.contact_set({"contact": {"k_n": 2e5}}, {})
    b = marks.error_bound(ref, bench_json)
    assert b["matched"] and b["is_reference"] and b["setting"] == "ref"


def test_error_bound_absent_for_an_unmeasured_contact_set(bench_json):
    # k_n 2e4 at the stiff set's gamma_n 50 (a more dissipative material): not measured here
    cs = marks.contact_set({"contact": {"k_n": 2e4, "gamma_n": 50.0},
                            "time": {"steps_per_contact": 20.0}}, {})
    b = marks.error_bound(cs, bench_json)
    assert not b["matched"]
    assert marks.describe_bound(b) == "no measured error bound for this contact set"
    # the reference's numbers with LAMMPS's tangential spring update: another contact law
    proj = marks.contact_set({"contact": {"k_n": 2e5, "tangential_history": "project"}}, {})
    assert not marks.error_bound(proj, bench_json)["matched"]
    assert "tangential spring project" in marks.describe_contacts(proj)
    # one step count off is another contact set too
    cs = marks.contact_set({"contact": {"k_n": 2e5, "softening": 10.0},
                            "time": {"steps_per_contact": 25.0}}, {})
    assert not marks.error_bound(cs, bench_json)["matched"]
    assert not marks.error_bound(cs, bench_json + ".missing")["matched"]


def _head_on_restitution(k_n, m_eff, gamma_n):
    """Outgoing over incoming normal speed of one head-on contact, integrated numerically."""
    from scipy.integrate import solve_ivp
    hit = lambda t, u: u[0] if t > 0 else 1.0  # the overlap closes again
    hit.terminal, hit.direction = True, -1
    sol = solve_ivp(lambda t, u: [u[1], -k_n / m_eff * u[0] - gamma_n * u[1]], (0, 1.0),
                    [0.0, 1.0], events=hit, rtol=1e-10, atol=1e-12, max_step=1e-4)
    return -sol.y_events[0][0][1], sol.t_events[0][0]


def test_pair_material_matches_an_integrated_collision():
    cs = marks.contact_set({"contact": {"k_n": 2e5, "gamma_n": 50.0}}, {})
    rows = {r["pair"]: r for r in marks.pair_material(
        cs, [{"name": "light", "density": 1.0}, {"name": "heavy", "density": 3.0}])}
    assert list(rows) == ["light-light", "light-heavy", "heavy-heavy", "light-base",
                          "heavy-base"]
    assert rows["light-heavy"]["m_eff"] == pytest.approx(0.75)
    assert rows["heavy-base"]["m_eff"] == pytest.approx(3.0)  # the flowing particle's mass
    for r in rows.values():
        e, t_c = _head_on_restitution(2e5, r["m_eff"], 50.0)
        assert r["restitution"] == pytest.approx(e, rel=1e-4)
        assert r["contact_time"] == pytest.approx(t_c, rel=1e-4)
    # a fixed gamma_n: the heavier the pair, the less it restitutes
    e = [rows[k]["restitution"] for k in ("light-light", "light-heavy", "heavy-heavy",
                                          "heavy-base")]
    assert e == sorted(e, reverse=True)
    assert "light-light 0.883" in marks.describe_material(
        cs, [{"name": "light", "density": 1.0}, {"name": "heavy", "density": 3.0}])


def test_softening_keeps_every_restitution_and_stretches_contacts():
    species = [{"name": "a", "density": 1.0}, {"name": "b", "density": 2.0},
               {"name": "c", "density": 3.0}]
    stiff = marks.pair_material(marks.contact_set({"contact": {"k_n": 2e5}}, {}), species)
    soft = marks.pair_material(marks.contact_set({"contact": {"k_n": 2e5, "softening": 10.0}},
                                                 {}), species)
    assert len(stiff) == 3 * 4 // 2 + 3
    for a, b in zip(stiff, soft):
        assert b["restitution"] == pytest.approx(a["restitution"], rel=1e-12)
        assert b["contact_time"] == pytest.approx(math.sqrt(10) * a["contact_time"], rel=1e-12)
    # k_n lowered alone at the same gamma_n is another material
    lowered = marks.pair_material(marks.contact_set({"contact": {"k_n": 2e4}}, {}), species)
    assert lowered[0]["restitution"] < stiff[0]["restitution"] - 0.1
    # the restitution convention gives every pair the same e
    rest = marks.contact_set({"contact": {"damping": "restitution", "restitution": 0.7}}, {})
    assert [r["restitution"] for r in marks.pair_material(rest, species)] == \
        pytest.approx([0.7] * 9)
    assert marks.pair_material(marks.contact_set({"contact": {"model": "hertz_mindlin"}}, {}),
                               species) == []


def test_contact_set_lists_only_defaults_its_damping_reads_and_compares_k_t():
    gamma = marks.contact_set({"contact": {"k_n": 2e5, "damping": "gamma"}}, {})
    assert "restitution" not in gamma["defaulted"] and "gamma_n" in gamma["defaulted"]
    rest = marks.contact_set({"contact": {"k_n": 2e5, "damping": "restitution"}}, {})
    assert "gamma_n" not in rest["defaulted"] and "restitution" in rest["defaulted"]
    assert gamma["k_t"] == pytest.approx(2e5 * 2 / 7) and "k_t 2/7 k_n" in \
        marks.describe_contacts(gamma)
    stiff_t = marks.contact_set({"contact": {"k_n": 2e5, "damping": "gamma", "k_t": 2e5}}, {})
    assert "k_t 200000" in marks.describe_contacts(stiff_t)
    assert not marks.same_contacts(gamma, stiff_t)
    written = marks.contact_set({"contact": {"k_n": 2e5, "damping": "gamma",
                                             "k_t": 2e5 * 2 / 7}}, {})
    assert marks.same_contacts(gamma, written)


# ------------------------------------------------------------------------------ coverage
def _group(rho, fL, theta=25.0):
    return types.SimpleNamespace(binary=True, ratio=f"{rho:g}", f_light=fL, theta=theta,
                                 arrangement="mixed", composition=(fL, 1 - fL))


def _tau_table(rows):
    T = Table("timescale", "t", [("group", "group"), ("species", "species"), ("tau", "tau"),
                                 ("tau_published", "study"), ("tau_mark", "vs study"),
                                 ("notes", "notes")])
    T.rows = rows
    return T


def test_coverage_of_a_table_with_cases_missing():
    tables = {"timescale": _tau_table([
        {"tau_mark": marks.mark(1000.0, 1000.0, 10.0)},
        {"tau_mark": marks.mark(500.0, 1000.0, 10.0)},
        {"tau_mark": {"mark": "not run", "text": "not run"}}])}
    groups = [_group(3, 0.2), _group(3, 0.5), _group(1.5, 0.5)]
    cover = {c["item"]: c for c in marks.coverage(tables, groups, [])}
    t1 = cover["Table 1"]
    assert (t1["cases_run"], t1["cases"]) == (2, 3)
    assert t1["status"] == "partial (2 of 3 cases run); 1 of 2 independent values reproduced"
    assert t1["marks"] == {"reproduced": 1, "differs, explained": 0, "differs": 1,
                           "not run": 1, "not measured": 0, "not counted": 0}
    # every case run: the status is the marks' verdict
    groups.append(_group(3, 0.8))
    t1 = {c["item"]: c for c in marks.coverage(tables, groups, [])}["Table 1"]
    assert t1["status"] == ("differs: of 2 independent values 1 reproduced, 0 differ "
                            "explained, 1 differ")
    # a derived value (the mixture tau) is shown, not counted
    tables["timescale"].rows.append({"species": "mixture", "tau_mark": marks.mark(
        500.0, 1000.0, 10.0, counted=False)})
    t1 = {c["item"]: c for c in marks.coverage(tables, groups, [])}["Table 1"]
    assert t1["marks"]["differs"] == 1 and t1["marks"]["not counted"] == 1
    assert t1["status"].endswith("(1 more shown, not counted)")
    tables["timescale"].rows = tables["timescale"].rows[:1]
    t1 = {c["item"]: c for c in marks.coverage(tables, groups, [])}["Table 1"]
    assert t1["status"] == "reproduced (1 independent values)"
    # no case of Table 4 (rho = 1.5 per composition) but f_L = 0.5; none of Fig. 8
    cover = {c["item"]: c for c in marks.coverage(tables, groups, [])}
    assert cover["Table 4"]["status"].startswith("partial (1 of 5 cases run)")
    assert cover["Fig. 8"]["status"] == "not run"
    assert len(cover) == 5 + 14 + 1  # Tables 1-4, S1; Figs. 2-14, S1; section 5's RMSDs
    # a figure the report drew from one of its cases (Fig. 2: centres of mass, rho = 3 at
    # f_L = 0.2, 0.5, 0.8, all three run); a drawing of another content does not count
    drawn = [("com_rho3_fL0.2", [(3.0, 0.2, 25.0, "mixed")])]
    cover = {c["item"]: c for c in marks.coverage(tables, groups, drawn)}
    assert cover["Fig. 2"]["status"] == "drawn"
    assert cover["Fig. 3"]["status"] == "not drawn (3 of 5 cases run)"
    assert {c["item"]: c for c in marks.coverage(tables, groups, [])}["Fig. 2"]["status"] \
        == "not drawn"
    assert cover["Fig. 4"]["status"] == "not drawn (3 of 5 cases run)"
    drawn.append(("vseg_windows_rho_3_theta_25_mixed", [(3.0, 0.5, 25.0, "mixed")]))
    cover = {c["item"]: c for c in marks.coverage(tables, groups, drawn)}
    assert cover["Fig. 4"]["status"] == "drawn (3 of 5 cases run)"


# ------------------------------------------------------------------ a report end to end
def _write(root, name, ds, rho, fL, seed):
    d = root / name
    d.mkdir(parents=True)
    text = CONFIG.format(seed=seed, fL=fL, fH=round(1 - fL, 6), rho=rho,
                         duration=float(ds.time_bounds.values[-1, 1]))
    ds.attrs["config"] = text
    ds.to_netcdf(d / "profiles.nc")
    (d / "config.toml").write_text(text)
    (d / "status.json").write_text(json.dumps({"state": "finished", "wall_time": 10.0,
                                               "steady_state_time": 900.0}))


@pytest.fixture(scope="module")
def replicated(tmp_path_factory):
    """rho = 3: f_L = 0.5 twice (seeds 1, 2), f_L = 0.2 once; H = 12 d (half the study's)."""
    root = tmp_path_factory.mktemp("replicated")
    runs = [("rho3_fL0.5_s1", 0.5, 1), ("rho3_fL0.5_s2", 0.5, 2), ("rho3_fL0.2_s1", 0.2, 1)]
    for name, fL, seed in runs:
        ds = synthetic.segregating_run(densities=(1.0, 3.0), fractions=(fL, 1 - fL),
                                       segregation_length=0.021 * np.log(3), tau=270.0,
                                       t0=40.0, t_end=40.0 + 5 * 270.0, height=12,
                                       noise_com=0.05, seed=seed)
        _write(root, name, ds, 3.0, fL, seed)
    out = tmp_path_factory.mktemp("replicated_report")
    doc = report.build_report(str(root), str(out))
    return root, out, doc


def _row(doc, group, species="mixture"):
    return next(r for r in doc["tables"]["timescale"]["rows"]
                if r["group"] == group and r["species"] == species)


@pytest.mark.slow
def test_report_marks_use_the_replicate_spread_and_the_depth_flag(replicated, tmp_path):
    root, out, doc = replicated
    two = _row(doc, "rho=3 f_L=0.5 theta=25 mixed")
    one = _row(doc, "rho=3 f_L=0.2 theta=25 mixed")
    assert "replicate std (n = 2)" in two["tau_mark"]["spread_source"]
    assert one["tau_mark"]["spread_source"].startswith("standard error")
    assert one["tau_mark"]["spread"] == pytest.approx(one["tau"]["stderr"])
    # the replicate spread is the std of each replicate's own report
    taus = []
    for seed in (1, 2):
        sub = tmp_path / f"s{seed}"
        sub.mkdir()
        shutil.copytree(root / f"rho3_fL0.5_s{seed}", sub / "run")
        d = report.build_report(str(sub), str(tmp_path / f"out{seed}"))
        taus.append(_row(d, "rho=3 f_L=0.5 theta=25 mixed")["tau"]["value"])
    assert taus[0] != taus[1]
    # never below the averaged group's own fit error
    assert two["tau_mark"]["spread"] == pytest.approx(
        max(np.std(taus, ddof=1), two["tau"]["stderr"]), rel=1e-9)
    # synthetic tau = 270 against the study's 858: differs, X as defined, flagged (H = 12 d)
    m = two["tau_mark"]
    assert m["mark"] == "differs" and m["published"] == pytest.approx(857.5)
    assert m["x_pct"] == pytest.approx(100 * (two["tau"]["value"] - 857.5) / 857.5)
    assert m["text"].endswith("(H = 12 d, study 24 d)")
    md = (out / "report.md").read_text()
    assert "(H = 12 d, study 24 d)" in md and "## Coverage of the study's tables" in md


@pytest.mark.slow
def test_report_header_states_depth_contacts_and_bound(replicated):
    _, out, doc = replicated
    h = doc["header"]
    assert abs(h["depth"]["H_mean"] - 12.0) < 0.5
    assert [abs(r["H"] - 12.0) < 0.5 for r in h["depth"]["per_run"]] == [True] * 3
    assert h["depth_flags"] == ["(H = 12 d, study 24 d)"]
    assert h["study_depth"]["H"] == 24.0 and h["study_depth"]["n_particles"] == 10000
    assert h["box"] == ["10 x 10"]
    (cs,) = h["contact_sets"]
    assert cs["contacts"]["k_n"] == 2e4 and cs["contacts"]["gamma_n"] == 50.0
    assert cs["contacts"]["preset"] == "custom" and len(cs["runs"]) == 3
    # one species set (the replicates'), every pair's restitution stated
    (mat,) = cs["material"]
    assert [p["pair"] for p in mat["pairs"]][-1].endswith("-base")
    assert all(0 < p["restitution"] < 1 for p in mat["pairs"])
    # the test config leaves steps_per_contact at the runner's 50: no bench_json setting has it
    assert cs["error_bound"]["matched"] is False
    md = (out / "report.md").read_text()
    assert md.index("## Header") < md.index("## Coverage") < md.index("## Runs")
    assert "no measured error bound for this contact set" in md
    assert "**Restitution per pair**" in md and mat["text"] in md
    cover = {c["item"]: c for c in doc["coverage"]}
    assert cover["Table 1"]["cases_run"] == 2
    assert cover["Table 1"]["status"].startswith("partial (2 of 3 cases run)")


def test_a_pooled_s_d_outside_its_compositions_own_range_is_explained():
    """One proportional law per composition puts the pooled slope between the compositions'
    own; a pooled value outside that range gets a note naming the range, one inside none."""
    from analysis.report.tables import _outside_own_range
    own = [{"S": {"light": 0.0141, "heavy": -0.0056}}, {"S": {"light": 0.0086, "heavy": -0.0216}}]
    notes = _outside_own_range({"S": {"light": 0.0176, "heavy": -0.0175}}, own, ("light", "heavy"))
    assert len(notes) == 1
    assert notes[0].startswith("|S_D| of light pooled (0.0176) is above every composition's own "
                               "(0.0086..0.0141)")
    assert _outside_own_range({"S": {"light": 0.012, "heavy": -0.01}}, own, ("light", "heavy")) == []
    assert _outside_own_range({"S": {"light": 0.5, "heavy": 0.5}}, own[:1], ("light",)) == []


def test_the_studys_rmsd_statements_are_checked_on_ours():
    """Fig. 10's trends (linear RMSD falls with f_L, quadratic rises) per family over the
    study's compositions, and 'particle force smallest' over every case, each species of an
    N-species group; a case without all three models does not count."""
    from types import SimpleNamespace as NS
    from analysis.report.tables import rmsd_claims

    def grp(ratio, fL, species=("light", "heavy"), theta=25.0, arr="mixed"):
        return NS(ratio=ratio, f_light=fL, theta=theta, arrangement=arr, binary=len(species) == 2,
                  light=species[0], species=list(species), label=f"rho={ratio} f_L={fL:g}")

    def res(g, lin, quad, pf, sample="out-of-sample"):
        vals = {"linear": lin, "quadratic": quad, "particle-force": pf}
        return {"group": g, "rmsd": {m: {s: v[k] if isinstance(v, tuple) else v
                                         for k, s in enumerate(g.species)}
                                     for m, v in vals.items()},
                "sample": {"quadratic": sample}}

    pred = {f"r3_{f}": res(grp("3", f), lin, quad, pf) for f, lin, quad, pf in
            ((0.2, 0.13, 0.01, 0.005), (0.5, 0.09, 0.02, 0.006), (0.8, 0.06, 0.03, 0.007))}
    pred["r5_0.2"] = res(grp("5", 0.2), 0.05, 0.06, 0.02)
    pred["r5_0.5"] = res(grp("5", 0.5), 0.07, 0.01, 0.02, sample="in-sample")
    pred["r5_0.4"] = res(grp("5", 0.4), 0.5, 0.5, 0.5)  # not one of Fig. 10's compositions
    pred["tern"] = res(grp("3:2:1", 0.33, ("light", "medium", "heavy")),
                       (0.1, 0.1, 0.1), (0.05, 0.05, 0.05), (0.01, 0.06, 0.01))
    del pred["tern"]["rmsd"]["linear"]["heavy"], pred["r5_0.4"]["rmsd"]["quadratic"]
    pred["tern"]["rmsd"]["linear"]["heavy"] = 0.1
    notes = rmsd_claims(pred)
    assert ("Study: linear-model RMSD falls with f_L. rho = 3, f_L = 0.2, 0.5, 0.8: 0.13, 0.09, "
            "0.06: holds") in notes
    assert ("Study: quadratic-model RMSD rises with f_L. rho = 3, f_L = 0.2, 0.5, 0.8: 0.01, "
            "0.02, 0.03: holds") in notes
    assert ("Study: linear-model RMSD falls with f_L. rho = 5, f_L = 0.2, 0.5: 0.05, 0.07: does "
            "not hold (only 2 of Fig. 10's 3 compositions run)") in notes
    pf = [n for n in notes if n.startswith("Study: particle force")]
    assert len(pf) == 1 and "Ours: in 6 of 8 mixed-start cases" in pf[0], pf
    assert "rho=5 f_L=0.5 (particle force 0.02, linear 0.07, quadratic 0.01, in-sample)" in pf[0]
    assert "rho=3:2:1 f_L=0.33 medium (particle force 0.06" in pf[0]
    assert "f_L=0.4" not in pf[0]


def test_a_pooled_quadratic_fit_short_of_the_studys_compositions_is_provisional():
    """The study's rho = 1.5 runs span f_L = 0.2-0.8 (its Table 4); a pool of two of them is
    set beside its Table 3 with the missing ones named, a complete pool without a note, and a
    ratio whose compositions the study does not list one by one (rho = 5) without one too."""
    from analysis.report.tables import _partial_pool_note
    unit = [types.SimpleNamespace(f_light=f) for f in (0.2, 0.4)]
    note = _partial_pool_note(("1.5", 25.0, "mixed"), unit)
    assert note == ("partial pool: f_L = 0.2, 0.4 of the study's 0.2, 0.4, 0.5, 0.6, 0.8 at "
                    "this rho and theta (no run yet at 0.5, 0.6, 0.8): its marks are "
                    "provisional")
    full = [types.SimpleNamespace(f_light=f) for f in (0.8, 0.6, 0.5, 0.4, 0.2)]
    assert _partial_pool_note(("3", 29.0, "mixed"), full) is None
    assert _partial_pool_note(("3", 29.0, "mixed"), full[:4]).endswith(
        "(no run yet at 0.2): its marks are provisional")
    assert _partial_pool_note(("5", 25.0, "mixed"), unit) is None
    assert _partial_pool_note(("1.5", 25.0, "mixed"), unit[:1]) is None  # not a pool


def test_table_4_compositions_without_a_run_are_listed_as_not_run():
    """With no quadratic fits at all, the table still lists every published row: Table 3's
    three pooled cases and Table 4's five compositions, each marked not run."""
    from analysis.report.tables import table_quadratic
    T = table_quadratic({})
    marks.apply_marks({"quadratic": T}, lambda key, row: None)
    t4 = [r for r in T.rows if r["scope"] and r["scope"].startswith("f_L=")]
    assert [r["scope"] for r in t4] == ["f_L=0.2", "f_L=0.4", "f_L=0.5", "f_L=0.6", "f_L=0.8"]
    assert all(r["mark_A_HL"]["mark"] == "not run" and r["mark_B_HL"]["mark"] == "not run"
               for r in t4)
    assert all(r["mark_A_LH"] is None for r in t4)  # Table 4 gives the heavy species only
    assert t4[2]["pub_B_HL"] == -0.101
    assert sum(r["scope"] == "pooled" for r in T.rows) == 3
