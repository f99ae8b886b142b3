"""The reproduction report (python -m analysis.report) built from synthetic run directories.

The runs look like the reduced subset in results/reduced: rho = 3 at f_L = 0.2, 0.5, 0.8 and rho = 1.5, 5
at f_L = 0.5, all at 25 degrees from a mixed start, each a run directory with profiles.nc,
config.toml and status.json, generated from known parameters (analysis.synthetic).
"""
import json
import math
import os
import re
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis import report, synthetic  # noqa: E402
from analysis.report import marks  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
C_D = 0.021
# (rho, f_L, tau): tau falls with f_L as in the study's Table 1
CASES = [(3.0, 0.2, 330.0), (3.0, 0.5, 270.0), (3.0, 0.8, 190.0), (1.5, 0.5, 270.0),
         (5.0, 0.5, 270.0)]
T0 = 40.0
TABLES = ("timescale", "segregation_length", "c_d", "quadratic", "diffusivity", "rheology",
          "rmsd")

CONFIG = """[scene]
box_x = 10.0
box_z = 10.0
n_particles = 1500
theta = 25.0
arrangement = "mixed"
seed = {seed}

[[scene.species]]
name = "light"
density = 1.0
fraction = {fL}
diameter = 1.0

[[scene.species]]
name = "heavy"
density = {rho}
fraction = {fH}
diameter = 1.0

[contact]
k_n = 20000.0
damping = "gamma"
gamma_n = 50.0

[time]
duration = {duration}

[sampling]
window = 20.0
"""


def write_run(root, name, ds, rho, fL, seed, status):
    d = root / name
    d.mkdir(parents=True)
    text = CONFIG.format(seed=seed, fL=fL, fH=round(1 - fL, 6), rho=rho,
                         duration=float(ds.time_bounds.values[-1, 1]))
    ds.attrs["config"] = text  # the runner stores the validated config in the Dataset too
    ds.to_netcdf(d / "profiles.nc")
    (d / "config.toml").write_text(text)
    (d / "status.json").write_text(json.dumps(status))
    return d


def segregating(rho, fL, tau, seed, t_end=None):
    return synthetic.segregating_run(densities=(1.0, rho), fractions=(fL, 1 - fL),
                                     segregation_length=C_D * np.log(rho), tau=tau, t0=T0,
                                     t_end=t_end if t_end is not None else T0 + 5 * tau,
                                     seed=seed)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results") / "sweep"
    truth = {}
    for k, (rho, fL, tau) in enumerate(CASES):
        ds = segregating(rho, fL, tau, seed=k)
        name = f"rho{rho:g}_fL{fL:g}_theta25"
        write_run(root, name, ds, rho, fL, k,
                  {"state": "finished", "wall_time": 100.0 + k,
                   "steady_state_time": T0 + 3.5 * tau, "flow_regime": "steady"})
        truth[f"rho={rho:g} f_L={fL:g} theta=25 mixed"] = tau
    return root, truth


@pytest.fixture(scope="module")
def built(results, tmp_path_factory):
    root, truth = results
    out = tmp_path_factory.mktemp("report")
    rc = report.main([str(root), "--out", str(out)])
    doc = json.loads((out / "tables.json").read_text())
    return rc, out, doc, truth


@pytest.mark.slow
def test_cli_entry_exits_zero_and_writes_report_and_pngs(built):
    rc, out, doc, _ = built
    assert rc == 0
    md = (out / "report.md").read_text()
    links = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(links) >= 10
    for link in links:
        p = out / link
        assert p.exists(), link
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # one figure of each kind the analysis.figures module draws
    for prefix in ("com_", "vseg_linear_", "vseg_quadratic_", "sd_vs_rho_", "profile_", "rmsd_"):
        assert any(os.path.basename(link).startswith(prefix) for link in links), prefix
    assert doc["figure_failures"] == []


@pytest.mark.slow
def test_header_states_runs_fidelity_and_wall_times(built):
    _, out, doc, _ = built
    md = (out / "report.md").read_text()
    assert "**5 run(s) found**" in md
    assert doc["n_runs"] == 5 and doc["n_groups"] == 5
    for key in ("k_n", "dt", "box", "n_particles", "duration"):
        assert f"{key} = " in md
    assert "k_n = 2.000e+04" in md and "box = 10 x 10" in md and "n_particles = 1500" in md
    assert "Wall time (status.json): 510 s in total" in md
    assert sorted(r["wall_time_s"] for r in doc["runs"]) == [100.0, 101.0, 102.0, 103.0, 104.0]


@pytest.mark.slow
def test_every_table_present_with_published_values(built):
    _, out, doc, _ = built
    md = (out / "report.md").read_text()
    for i, key in enumerate(TABLES, 1):
        t = doc["tables"][key]
        assert f"## {i}. {t['title']}" in md
        assert t["rows"], key
        ok = [r for r in t["rows"] if not str(r.get("notes") or "").startswith("not available")]
        assert ok, f"{key}: every row is 'not available'"
    assert "source" in doc["published"]
    tables = doc["tables"]
    # Table 1 beside the study's: rho = 3, f_L = 0.2 mixture tau = (1157 + 1237)/2
    row = next(r for r in tables["timescale"]["rows"]
               if r["group"] == "rho=3 f_L=0.2 theta=25 mixed" and r["species"] == "mixture")
    assert row["tau_published"] == pytest.approx(1197.0)
    # Table 2 beside the study's, for the pooled rho = 3 compositions, at all four t_f
    pooled = [r for r in tables["segregation_length"]["rows"]
              if r["family"] == "rho=3 theta=25 mixed" and r["scope"].startswith("pooled")]
    assert sorted(r["t_f"] for r in pooled) == [1.0, 1.5, 2.0, 2.5]
    r2 = next(r for r in pooled if r["t_f"] == 2.0)
    assert r2["pub_mean"] == 0.023
    assert r2["S_D_light"]["value"] == pytest.approx(C_D * np.log(3), rel=0.05)
    assert r2["S_D_heavy"]["value"] == pytest.approx(-C_D * np.log(3), rel=0.05)
    # C_D across rho = 1.5, 3, 5 recovers the generating value
    cd = next(r for r in tables["c_d"]["rows"] if r["t_f"] == 2.0 and r["c_d"])
    assert cd["c_d"]["value"] == pytest.approx(C_D, rel=0.03)
    assert cd["density_ratios"] == "1.5, 3, 5"
    assert cd["c_d_published"] == pytest.approx(0.023 / np.log(3), abs=1e-4)
    # rho = 3 pooled over three compositions, 1.5 and 5 at f_L = 0.5 only: flagged, and the
    # one composition all three share gives its own C_D (the generating one: S_D here does not
    # depend on the composition)
    assert cd["compositions"] == "each ratio's, pooled"
    assert "compositions differ across the ratios" in cd["notes"]
    one = [r for r in tables["c_d"]["rows"] if r["t_f"] == 2.0 and r["compositions"] != cd[
        "compositions"]]
    assert [r["compositions"] for r in one] == ["f_L=0.5"]
    assert one[0]["density_ratios"] == "1.5, 3, 5" and one[0]["c_d_published"] is None
    assert one[0]["c_d"]["value"] == pytest.approx(C_D, rel=0.03)
    quad = [r for r in tables["quadratic"]["rows"] if r.get("A_LH")]
    assert quad and all(r["B_HL"] is not None for r in quad)
    assert any(r["pub_A_LH"] == 0.082 and r["A_LH"] for r in quad)
    diff = [r for r in tables["diffusivity"]["rows"] if r.get("D_avg")]
    assert len(diff) == 5
    assert all(r["b"]["value"] == pytest.approx(0.041, rel=1e-6) for r in diff)
    rmsd = tables["rmsd"]["rows"]
    assert len(rmsd) == 5
    for r in rmsd:
        for m in ("linear", "quadratic", "particle_force"):
            assert r[m] is not None and 0 <= r[m]["value"] < 0.5, (r["group"], m)
        # data generated from the linear law with C_D: the linear prediction is close
        assert r["linear"]["value"] < 0.02


@pytest.mark.slow
def test_recovered_tau_within_its_uncertainty(built):
    _, _, doc, truth = built
    rows = [r for r in doc["tables"]["timescale"]["rows"]
            if r["species"] == "mixture" and r["group"] in truth]
    assert len(rows) == len(CASES)
    for r in rows:
        tau, se = r["tau"]["value"], r["tau"]["stderr"]
        assert 0 < se < 0.05 * tau
        assert abs(tau - truth[r["group"]]) <= 3 * se, (r["group"], tau, se)
        assert r["t0"]["value"] == pytest.approx(T0, abs=r["t0"]["stderr"] + 20.0)


@pytest.mark.slow
def test_missing_inputs_give_not_available_rows_via_cli(tmp_path):
    """One short run that never reached steady state and has no MSD: every table is still
    there, C_D and the diffusivity say why they are missing, and the profile is flagged."""
    root = tmp_path / "results"
    ds = segregating(3.0, 0.5, 270.0, seed=7, t_end=400.0).drop_vars("msd_y")
    write_run(root, "short", ds, 3.0, 0.5, 7,
              {"state": "finished", "wall_time": 5.0, "steady_state_time": None})
    out = tmp_path / "report"
    p = subprocess.run([sys.executable, "-m", "analysis.report", str(root), "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": REPO, "MPLBACKEND": "Agg"})
    assert p.returncode == 0, p.stderr
    assert list((out / "figures").glob("*.png"))
    md = (out / "report.md").read_text()
    doc = json.loads((out / "tables.json").read_text())
    for i, key in enumerate(TABLES, 1):
        assert f"## {i}. " in md and doc["tables"][key]["rows"], key
    na = lambda key: [r["notes"] for r in doc["tables"][key]["rows"]
                      if str(r.get("notes") or "").startswith("not available")]
    assert any("C_D needs S_D at >= 2 density ratios" in n for n in na("c_d"))
    assert any("no msd_y" in n for n in na("diffusivity"))
    assert "NOT STEADY" in md
    assert not doc["groups"][0]["steady"]
    rm = doc["tables"]["rmsd"]["rows"][0]
    assert "NOT STEADY" in rm["notes"] and rm["particle_force"] is not None


def test_a_run_stopped_at_steady_state_uses_its_plateau(tmp_path):
    """The runner's steady time is the end of the plateau it judged, and a run stopped at
    steady state ends there: the report takes the plateau's windows as steady (it had asked
    for windows after the steady time, found none and flagged the run NOT STEADY)."""
    from analysis.report.published import RUNNER_PLATEAU_WINDOWS
    root = tmp_path / "results"
    tau = 270.0
    ds = segregating(3.0, 0.5, tau, seed=8, t_end=T0 + 5 * tau)
    t_stop = float(ds.time_bounds.values[-1, 1])
    write_run(root, "stopped", ds, 3.0, 0.5, 8,
              {"state": "finished", "wall_time": 5.0, "steady_state_time": t_stop,
               "flow_regime": "steady"})
    out = tmp_path / "report"
    assert report.main([str(root), "--out", str(out)]) == 0
    g = json.loads((out / "tables.json").read_text())["groups"][0]
    assert g["steady"], g["flags"]
    t = ds.time.values
    lo, hi = g["steady_windows"]
    assert hi == pytest.approx(t[-1])
    assert lo <= t[-RUNNER_PLATEAU_WINDOWS] + 1e-9
    assert lo >= t[-RUNNER_PLATEAU_WINDOWS - 1] - 1e-9 or lo >= T0 + 3 * tau - 1e-9


def test_empty_results_dir_is_a_clear_error(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    p = subprocess.run([sys.executable, "-m", "analysis.report", str(empty), "--out",
                        str(tmp_path / "out")], cwd=REPO, capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": REPO})
    assert p.returncode != 0
    assert "no run directory" in p.stderr and str(empty) in p.stderr
    assert not (tmp_path / "out" / "report.md").exists()
    with pytest.raises(report.ReportError, match="does not exist"):
        report.build_report(str(tmp_path / "missing"), str(tmp_path / "out2"))


@pytest.mark.slow
def test_analysis_choices_are_stated_and_predictions_labelled(built):
    _, out, doc, _ = built
    opts = doc["options"]
    assert opts["b"] == "measured" and opts["derivative"] == "central"
    assert opts["dilation"] == "mixture-plateau" and opts["out_of_sample"] is True
    md = (out / "report.md").read_text()
    assert "Analysis choices: b measured on each run" in md
    # The synthetic runs carry D = 0.041 shear_rate d^2: the measured b is that b.
    for r in doc["tables"]["diffusivity"]["rows"]:
        if r["b"] is not None:
            assert abs(r["b"]["value"] - 0.041) < 1e-3
            assert r["b_used"].endswith("(measured)")
    rows = [r for r in doc["tables"]["rmsd"]["rows"] if r["sample"]]
    assert rows
    by_group = {r["group"]: r["sample"] for r in rows}
    for group, label in by_group.items():
        # linear C_D always comes from the other compositions or density ratios
        assert "linear: out-of-sample" in label, (group, label)
    # a density ratio with several compositions predicts each one out of sample
    multi = [g for g in by_group if g.startswith("rho=3 ")]
    assert len(multi) >= 2
    for g in multi:
        assert "quadratic: out-of-sample" in by_group[g]
    assert any("particle-force: in-sample" in v for v in by_group.values())


@pytest.mark.slow
def test_in_sample_and_study_b_on_request(results, tmp_path):
    root, _ = results
    doc = report.build_report(str(root), str(tmp_path), b=0.041, out_of_sample=False,
                              derivative="forward", dilation="sinking-maximum")
    assert doc["options"]["b"] == 0.041
    for r in doc["tables"]["rmsd"]["rows"]:
        if r["sample"]:
            assert "linear: in-sample" in r["sample"]
            assert r["b"].startswith("0.041 (study)")
    with pytest.raises(ValueError, match="derivative"):
        report.build_report(str(root), str(tmp_path), derivative="backward")


@pytest.mark.slow
def test_effects_table_follows_the_reports_it_summarises(results, tmp_path):
    from analysis.report import effects
    root, _ = results
    steps = [("study's b", dict(b=0.041, out_of_sample=False)), ("measured b", dict(b="measured"))]
    res = effects.run(str(root), str(tmp_path), steps=steps)
    assert [label for label, _ in res] == ["study's b", "measured b"]
    doc = report.build_report(str(root), str(tmp_path / "again"), b=0.041, out_of_sample=False)
    assert res[0][1] == effects.summarise(doc)
    md = (tmp_path / "effects.md").read_text()
    assert "| study's b |" in md and "| measured b |" in md
    assert json.loads((tmp_path / "effects.json").read_text())[1]["step"] == "measured b"


@pytest.mark.parametrize("args,name", [(["--min-particles", "-1"], "min_particles"),
                                       (["--bin-width", "2"], "bin_width")])
def test_bad_option_is_one_line_and_exit_2(results, tmp_path, capsys, args, name):
    root, _ = results
    assert report.main([str(root), "--out", str(tmp_path / "r"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("analysis.report: " + name) and "\n" not in err
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_every_published_value_is_marked_and_no_depth_flag_at_the_study_depth(built):
    _, out, doc, _ = built
    # the synthetic layers are 24 d deep, the study's depth: no comparison is flagged
    assert abs(doc["header"]["depth"]["H_mean"] - 24.0) < 0.5
    assert doc["header"]["depth_flags"] == []
    n = 0
    for key, pub_col, mark_col, col in (("timescale", "tau_published", "tau_mark", "tau"),
                                        ("c_d", "c_d_published", "c_d_mark", "c_d"),
                                        ("diffusivity", "D_published", "D_mark", "D_avg")):
        for r in doc["tables"][key]["rows"]:
            if r[pub_col] is None:
                assert r[mark_col] is None
                continue
            m = r[mark_col]
            if r[col] is None:
                assert m["mark"] == "not run", r
                continue
            n += 1
            assert m["mark"] in ("reproduced", "differs", "differs, explained")
            assert m["depth_flag"] is None
            assert m["x_pct"] == pytest.approx(100 * (r[col]["value"] - r[pub_col])
                                               / r[pub_col])
            # one run per group: the spread is the quantity's own standard error
            assert m["spread_source"] == "standard error"
            assert m["spread"] == pytest.approx(r[col]["stderr"])
            # no seeds: the published value's spread is its printed rounding alone
            assert m["published_source"] == "rounding"
            assert m["published_spread"] == pytest.approx(marks.rounding_spread(key, col))
            assert (m["mark"] == "reproduced") == (abs(r[col]["value"] - r[pub_col])
                                                   <= 2 * math.hypot(r[col]["stderr"],
                                                                     m["published_spread"]))
    assert n >= 3 + 4 + 3
    md = (out / "report.md").read_text()
    assert "study 24 d)" not in md.split("## Runs")[1]
    assert {c["item"] for c in doc["coverage"]} >= {"Table 1", "Table S1", "Fig. 2", "Fig. S1"}


def test_the_run_table_names_the_code_of_every_window():
    from analysis.report.header import _revision
    a, b = "a5eb62dff7d5af894292703a680ff24506ae7e42", "83be2d611e37daa4f09c822ac3795fafa4f47b46"
    assert _revision({}) is None
    assert _revision({"git_revision": a + "-dirty"}) == "a5eb62d-dirty"
    assert _revision({"git_revision": b, "git_revision_history":
                      f"{a}-dirty from window 0; {b} from window 240"}) == \
        "a5eb62d-dirty (windows 0..), 83be2d6 (windows 240..)"


def _drift_run(tmp_path, ramp_end_tau, rise=0.4):
    """A run whose light centre of mass climbs ``rise`` d at a constant rate from the runner's
    steady time (3.5 tau) to ``ramp_end_tau`` tau after t0: 0.4 d over 2.5 tau is a slow tail
    that the runner's 5-window plateau passes (0.03 d per 5 windows)."""
    tau = 270.0
    ds = segregating(3.0, 0.5, tau, seed=9, t_end=T0 + 8 * tau)
    t = ds.time.values
    t_s, t_k = T0 + 3.5 * tau, T0 + ramp_end_tau * tau
    ramp = -rise * np.clip((t_k - t) / (t_k - t_s), 0.0, 1.0)
    light = ds.species.values[0]
    com = ds["center_of_mass_y"].copy()
    com.loc[{"species": light}] = com.sel(species=light) + ramp
    ds["center_of_mass_y"] = com
    write_run(tmp_path / "results", "tail", ds, 3.0, 0.5, 9,
              {"state": "finished", "wall_time": 5.0, "steady_state_time": t_s,
               "flow_regime": "steady"})
    out = tmp_path / "report"
    assert report.main([str(tmp_path / "results"), "--out", str(out)]) == 0
    g = json.loads((out / "tables.json").read_text())["groups"][0]
    return ds, g, t_s, t_k


def _drift(ds, lo):
    w = ds["center_of_mass_y"].sel(time=slice(lo, None))
    t = w.time.values
    slopes = np.polyfit(t - t.mean(), w.transpose("time", ...).values, 1)[0]
    return float(np.max(np.abs(slopes)) * (t[-1] - t[0]))


def test_the_steady_window_skips_a_slow_tail_of_the_centres_of_mass(tmp_path):
    """The steady window starts where no centre of mass drifts more than STEADY_DRIFT_ATOL to
    the end of the record, not at the runner's plateau, when a slow tail follows it."""
    from analysis.report.published import STEADY_DRIFT_ATOL
    ds, g, t_s, t_k = _drift_run(tmp_path, ramp_end_tau=6.0)
    assert g["steady"], g["flags"]
    lo, hi = g["steady_windows"]
    t = ds.time.values
    assert t_s + 200.0 < lo <= t_k and hi == pytest.approx(t[-1])
    assert any("steady window starts at" in f for f in g["flags"])
    assert _drift(ds, lo) <= STEADY_DRIFT_ATOL
    earlier = t[np.searchsorted(t, lo) - 1]
    assert _drift(ds, earlier) > STEADY_DRIFT_ATOL


def test_centres_of_mass_drifting_to_the_end_are_not_steady(tmp_path):
    """1.2 d over the last 4.5 tau: 0.08 d over every span of 5 windows or more."""
    ds, g, _, _ = _drift_run(tmp_path, ramp_end_tau=8.0, rise=1.2)
    assert not g["steady"]
    assert any("still drifting" in f for f in g["flags"])


def test_tagged_identical_particles_give_a_second_diffusivity(tmp_path):
    """The tagged control's diffusivity row carries D from the mixing of its halves: a
    separation built from a layer diffusing with a known D is read back through the report."""
    from analysis import profiles
    from test_analysis_fits import _tagged_mixing
    ds = synthetic.segregating_run(densities=(1.0, 1.0), fractions=(0.5, 0.5),
                                   segregation_length=0.0, tau=270.0, t0=T0,
                                   t_end=T0 + 5 * 270.0, seed=11)
    H = float(profiles.layer_height(ds.mean("time", keep_attrs=True).expand_dims("time"))
              .isel(time=0))
    D = 0.0146
    sep = _tagged_mixing(D, H=H, t_end=float(ds.time.values[-1]) + 20.0)
    sep = sep.interp(time=ds.time.values)
    com = ds["center_of_mass_y"].copy()
    a, b = ds.species.values
    com.loc[{"species": a}] = H / 2 - sep.values / 2
    com.loc[{"species": b}] = H / 2 + sep.values / 2
    ds["center_of_mass_y"] = com
    write_run(tmp_path / "results", "tagged", ds, 1.0, 0.5, 11,
              {"state": "finished", "wall_time": 5.0, "steady_state_time": None})
    out = tmp_path / "report"
    assert report.main([str(tmp_path / "results"), "--out", str(out)]) == 0
    rows = json.loads((out / "tables.json").read_text())["tables"]["diffusivity"]["rows"]
    note = next(r["notes"] for r in rows if "tagged halves mix" in str(r.get("notes")))
    got = float(re.search(r"H\^2/\(pi\^2 tau_mix\) = ([0-9.e-]+)", note).group(1))
    assert got == pytest.approx(D, rel=0.03), note
    # Equal densities still name two species: the separation fitted is the halves' (it starts
    # at -H/2 and decays with the species' own tau), not y_lower - y_lower = 0.
    ts = json.loads((out / "tables.json").read_text())["tables"]["timescale"]["rows"]
    tagged = [r for r in ts if r["group"].startswith("rho=1 ")]
    mixture = next(r for r in tagged if r["species"] == "mixture")
    species_tau = [r["tau"]["value"] for r in tagged if r["species"] != "mixture"]
    sep = mixture["tau_separation"]
    assert sep is not None and sep["stderr"] > 0
    assert sep["value"] == pytest.approx(np.mean(species_tau), rel=0.02)


def _pair_law(r):
    """Quadratic law of a binary at density ratio r, flux-consistent, growing with ln r."""
    a, b = 0.06 * np.log(r) / np.log(3.0), -0.03 * np.log(r) / np.log(3.0)
    return a, b, -(a + b), b  # A_LH, B_LH, A_HL, B_HL


@pytest.mark.slow
def test_ternary_quadratic_prediction_assembles_each_pairs_binary_fit(tmp_path):
    """A 3:2:1 mixture predicted with A_ij, B_ij from the binaries at rho = 1.5, 2, 3 (the
    study's way): the profile the same pair laws produce is recovered, and the linear model
    takes the binaries' C_D."""
    root = tmp_path / "results"
    for k, r in enumerate((1.5, 2.0, 3.0)):
        aLH, bLH, aHL, bHL = _pair_law(r)
        A, B = np.array([[0, aLH], [aHL, 0]]), np.array([[0, bLH], [bHL, 0]])
        ds = synthetic.segregating_run(densities=(1.0, r), fractions=(0.5, 0.5), model="quadratic",
                                       quadratic=(A, B), tau=270.0, t0=T0, t_end=T0 + 5 * 270.0,
                                       seed=20 + k)
        write_run(root, f"rho{r:g}_fL0.5_theta25", ds, r, 0.5, 20 + k,
                  {"state": "finished", "wall_time": 5.0, "steady_state_time": T0 + 3.5 * 270.0})
    rho = np.array([1.0, 2.0, 3.0])
    A, B = np.zeros((3, 3)), np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            if i != j:
                aLH, bLH, aHL, bHL = _pair_law(max(rho[i], rho[j]) / min(rho[i], rho[j]))
                A[i, j], B[i, j] = (aLH, bLH) if rho[i] < rho[j] else (aHL, bHL)
    fT = (0.2, 0.1, 0.7)
    names = ["light", "medium", "heavy"]
    ds = synthetic.segregating_run(densities=rho, fractions=fT, model="quadratic",
                                   quadratic=(A, B), tau=270.0, t0=T0, t_end=T0 + 5 * 270.0,
                                   names=names, seed=30, closure="volume-mean")
    head, tail = CONFIG.split("[[scene.species]]", 1)
    species = "".join(f'[[scene.species]]\nname = "{n}"\ndensity = {r}\nfraction = {f}\n'
                      f"diameter = 1.0\n\n" for n, r, f in zip(names, rho, fT))
    text = (head.format(seed=30) + species + "[contact]" + tail.split("[contact]", 1)[1]
            .format(duration=float(ds.time_bounds.values[-1, 1])))
    d = root / "ternary" / "L0.2_M0.1_H0.7_theta25"
    d.mkdir(parents=True)
    ds.attrs["config"] = text
    ds.to_netcdf(d / "profiles.nc")
    (d / "config.toml").write_text(text)
    (d / "status.json").write_text(json.dumps({"state": "finished", "wall_time": 5.0,
                                               "steady_state_time": T0 + 3.5 * 270.0}))
    out = tmp_path / "report"
    assert report.main([str(root), "--out", str(out)]) == 0
    rows = [r for r in json.loads((out / "tables.json").read_text())["tables"]["rmsd"]["rows"]
            if r["group"].startswith("rho=3:2:1")]
    assert [r["species"] for r in rows] == names
    for r in rows:
        assert r["quadratic"]["value"] < 0.01, r
        assert "quadratic: out-of-sample" in r["sample"] and "linear: out-of-sample" in r["sample"]
        for ratio in ("rho=1.5 (ours", "rho=2 (ours", "rho=3 (ours"):
            assert ratio in r["notes"], r["notes"]
        assert "binary mixtures at rho = 1.5, 2, 3" in r["notes"]
        assert "closure volume-mean" in r["notes"]
        # the study's own closure is tried too and its outcome named (these pair laws are
        # flux-consistent pair by pair, so it has a solution; the solver's tests cover the
        # per-species fits for which it has none)
        assert ("the study's closure (drop-last: f_heavy = 1 - the others) with these fits: "
                "RMSD light ") in r["notes"], r["notes"]
        assert "with our flux-consistent pair fits: RMSD light " in r["notes"], r["notes"]
    # The recovery is not automatic: the rho = 3 law for every pair misses the profile.
    from analysis import continuum
    wrong = np.where(rho[:, None] < rho[None, :], 1, 0)
    a3 = _pair_law(3.0)
    Aw = np.where(wrong == 1, a3[0], a3[2]) * (1 - np.eye(3))
    Bw = np.where(wrong == 1, a3[1], a3[3]) * (1 - np.eye(3))
    H = rows[0]["height"]
    kw = dict(points=4 * int(H) + 1, closure="volume-mean")
    good = continuum.quadratic_profile(rho, fT, H, A=A, B=B, **kw)
    bad = continuum.quadratic_profile(rho, fT, H, A=Aw, B=Bw, **kw)
    gap = float(np.sqrt(((good["concentration"] - bad["concentration"]) ** 2).mean("y")).max())
    assert gap > 0.02, gap


@pytest.mark.slow
def test_a_tau_set_by_noise_is_flagged(tmp_path):
    """A bed that starts near its end state (heavy near the base) moves its centres of mass by
    ~0.1 d: its fitted tau is noise, and the time-scale row says so; a segregating run is not
    flagged."""
    root = tmp_path / "results"
    for name, S, seed in (("rho3_fL0.5_theta25", C_D * np.log(3.0), 1),
                          ("rho3_fL0.5_theta25_seed7", 0.0003, 7)):
        ds = synthetic.segregating_run(densities=(1.0, 3.0), fractions=(0.5, 0.5),
                                       segregation_length=S, tau=270.0, t0=T0, noise_com=0.05,
                                       t_end=T0 + 5 * 270.0, seed=seed)
        d = write_run(root, name, ds, 3.0, 0.5, seed,
                      {"state": "finished", "wall_time": 5.0, "steady_state_time": None})
        if S < 0.001:  # another start, so that the two runs are not one replicate group
            cfg = (d / "config.toml").read_text().replace('arrangement = "mixed"',
                                                           'arrangement = "heavy_near_base"')
            (d / "config.toml").write_text(cfg)
            ds.attrs["config"] = cfg
            ds.to_netcdf(d / "profiles2.nc")
            (d / "profiles2.nc").replace(d / "profiles.nc")
    out = tmp_path / "report"
    assert report.main([str(root), "--out", str(out)]) == 0
    rows = json.loads((out / "tables.json").read_text())["tables"]["timescale"]["rows"]
    notes = {r["group"]: r["notes"] for r in rows if r["species"] == "mixture" and r["tau"]}
    flagged = {g for g, n in notes.items() if "tau poorly constrained" in n}
    assert flagged == {"rho=3 f_L=0.5 theta=25 heavy_near_base"}, notes
