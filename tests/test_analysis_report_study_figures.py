"""The report's rheology calibration and the study's figures that are not one table's plot
(Figs 4, 6, 8, 13, 14, S1), built from synthetic run directories (analysis.synthetic)."""
import json

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis import report, rheology, segregation as sg, synthetic  # noqa: E402
from analysis.report.analyses import analyse_rheology  # noqa: E402
from analysis.report.discovery import load_run  # noqa: E402

TRUTH = rheology.rheology_dataset(0.36, 0.62, 0.30, 0.61, 0.35)
MONO_ANGLES = (21.0, 23.0, 25.0, 27.0, 29.0)
T0 = 40.0

MIX_CONFIG = """[scene]
box_x = 10.0
box_z = 10.0
n_particles = 2500
theta = {theta}
arrangement = "{arrangement}"
seed = {seed}
{species}
[contact]
k_n = 200000.0
damping = "gamma"
gamma_n = 50.0

[time]
duration = {duration}

[sampling]
window = 20.0
"""
SPECIES = """
[[scene.species]]
name = "{name}"
density = {density}
fraction = {fraction}
diameter = 1.0
"""


def _write(root, name, ds, species, theta, arrangement, seed, status):
    d = root / name
    d.mkdir(parents=True)
    text = MIX_CONFIG.format(theta=theta, arrangement=arrangement, seed=seed,
                             duration=float(ds.time_bounds.values[-1, 1]),
                             species="".join(SPECIES.format(name=n, density=r, fraction=f)
                                             for n, r, f in species))
    ds.attrs["config"] = text
    ds.to_netcdf(d / "profiles.nc")
    (d / "config.toml").write_text(text)
    (d / "status.json").write_text(json.dumps(status))
    return d


def _binary(root, name, rho, fL, tau, theta=25.0, arrangement="mixed", seed=0, t_end=None):
    names = ("lower", "upper") if arrangement == "tagged" else ("light", "heavy")
    ds = synthetic.segregating_run(densities=(1.0, rho), fractions=(fL, 1 - fL),
                                   segregation_length=0.021 * np.log(rho), tau=tau, t0=T0,
                                   t_end=T0 + 5 * tau if t_end is None else t_end, theta=theta,
                                   seed=seed, names=list(names))
    _write(root, name, ds, [(names[0], 1.0, fL), (names[1], rho, round(1 - fL, 6))], theta,
           arrangement, seed, {"state": "finished", "wall_time": 10.0,
                               "steady_state_time": T0 + 4 * tau, "flow_regime": "steady"})


def _mono(root, theta, seed, status=None):
    ds = synthetic.rheology_run(theta, TRUTH, height=24.0, n_windows=5, seed=seed)
    t_end = float(ds.time_bounds.values[-1, 1])
    return _write(root, f"mono_theta{theta:g}", ds, [("grain", 1.0, 1.0)], theta, "mixed", seed,
                  status or {"state": "finished", "wall_time": 5.0, "steady_state_time": t_end,
                             "flow_regime": "steady"})


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("results") / "study"
    for k, (fL, tau) in enumerate(((0.2, 330.0), (0.5, 270.0), (0.8, 190.0))):
        _binary(root, f"rho3_fL{fL:g}_theta25", 3.0, fL, tau, seed=k)
    _binary(root, "rho3_fL0.5_theta29", 3.0, 0.5, 200.0, theta=29.0, seed=5)
    # the other starts relax on their own time scales (heavy near the base hardly moves), but
    # the study counts their windows in the mixed case's tau (270)
    _binary(root, "rho3_fL0.5_theta25_heavy_near_base", 3.0, 0.5, 90.0,
            arrangement="heavy_near_base", seed=6, t_end=T0 + 5 * 270.0)
    _binary(root, "rho3_fL0.5_theta25_light_near_base", 3.0, 0.5, 400.0,
            arrangement="light_near_base", seed=7, t_end=T0 + 5 * 270.0)
    _binary(root, "tagged_fL0.5_theta25", 1.0, 0.5, 270.0, arrangement="tagged", seed=8)
    for k, th in enumerate(MONO_ANGLES):
        _mono(root / "rheology", th, seed=20 + k)
    out = tmp_path_factory.mktemp("report")
    assert report.main([str(root), "--out", str(out)]) == 0
    return root, out, json.loads((out / "tables.json").read_text())


@pytest.mark.slow
def test_rheology_fitted_from_monodisperse_runs_and_used(built):
    """mu(I), phi(I) recovered within their errors from the runs found under the results
    directory, and named as what the particle force-based model used."""
    _, out, doc = built
    rows = {r["parameter"]: r["value"] for r in doc["tables"]["rheology"]["rows"]}
    for k in ("mu_s", "mu_2", "I0", "phi_c", "phi_slope"):
        v, se = rows[k]["value"], rows[k]["stderr"]
        assert se is not None and se > 0, k
        assert abs(v - float(TRUTH[k])) <= 3 * se, (k, v, se, float(TRUTH[k]))
    notes = " ".join(doc["tables"]["rmsd"]["notes"])
    assert "mu(I), phi(I) fitted to 5 monodisperse run(s) at theta = 21, 23, 25, 27, 29" in notes
    assert doc["n_monodisperse"] == 5
    assert (out / "figures" / "rheology_mu_phi_of_I.png").exists()


def test_rheology_needs_three_angles_and_leaves_out_accelerating_runs(tmp_path):
    root = tmp_path / "mono"
    runs = [load_run(str(_mono(root, th, seed=k)), str(root), {})
            for k, th in enumerate((23.0, 27.0))]
    res = analyse_rheology(runs)
    assert res["rheology"] is None
    assert "2 usable monodisperse run(s) at 2 angle(s) are too few" in res["note"]
    acc = load_run(str(_mono(root, 29.0, seed=9, status={
        "state": "finished", "steady_state_time": None, "flow_regime": "accelerating"})),
        str(root), {})
    res = analyse_rheology(runs + [acc])
    assert res["rheology"] is None  # the accelerating third angle does not count
    assert "ACCELERATING" in [r for r in res["runs"] if r["run"] == acc.name][0]["notes"]
    ok = load_run(str(_mono(root, 25.0, seed=10)), str(root), {})
    res = analyse_rheology(runs + [acc, ok])
    assert res["rheology"] is not None and res["rheology"].attrs["n_runs"] == 3


@pytest.mark.slow
def test_the_studys_figures_are_drawn_and_covered(built):
    _, out, doc = built
    cover = {c["item"]: c["status"] for c in doc["coverage"]}
    for item in ("Fig. 4", "Fig. 6", "Fig. 8", "Fig. S1"):
        assert cover[item].startswith("drawn"), (item, cover[item])
    figs = {p.name for p in (out / "figures").glob("*.png")}
    for name in ("vseg_windows_rho_3_theta_25_mixed.png",
                 "vdiff_rho3_fL0.5_theta25_mixed.png",
                 "vdiff_rho1_fL0.5_theta25_tagged.png",  # tau from the rho = 3 mixed case
                 "vdiff_rho3_fL0.5_theta25_heavy_near_base.png",
                 "initial_rho3_fL0.5_theta25_heavy_near_base.png",
                 "initial_rho3_fL0.5_theta25_light_near_base.png",
                 "constant_diffusivity_rho3_theta25.png", "constant_diffusivity_rho3_theta29.png",
                 "vseg_heavy_by_composition_rho_3_theta_25_mixed.png"):
        assert name in figs, (name, sorted(figs))
    assert not doc["figure_failures"], doc["figure_failures"]
    # the tagged control's windows are the rho = 3 mixed case's (its own relaxation is mixing)
    mixed = next(r["tau"]["value"] for r in doc["tables"]["timescale"]["rows"]
                 if r["group"] == "rho=3 f_L=0.5 theta=25 mixed" and r["species"] == "mixture")
    assert abs(mixed - 270.0) < 10
    assert (f"Fig. 6, rho=1 f_L=0.5 theta=25 tagged: no segregation time of its own; windows in "
            f"units of the mixed case's tau = {mixed:.0f}") in " ".join(
                doc["tables"]["quadratic"]["notes"])
    # the heavy- and light-near-base starts: their own tau in Table 1, the mixed case's for
    # every window (Figs 6, 8, their S_D and quadratic rows, their steady state)
    own = {r["group"]: r["tau"]["value"] for r in doc["tables"]["timescale"]["rows"]
           if r["species"] == "mixture" and r["tau"]}
    assert abs(own["rho=3 f_L=0.5 theta=25 heavy_near_base"] - 90.0) < 10
    assert abs(own["rho=3 f_L=0.5 theta=25 light_near_base"] - 400.0) < 20
    notes = {g["label"]: " ".join(g["notes"]) for g in doc["groups"]}
    for start in ("heavy_near_base", "light_near_base"):
        label = f"rho=3 f_L=0.5 theta=25 {start}"
        assert (f"windows in units of the mixed case's tau = {mixed:.0f} "
                "(t0 = ") in notes[label], notes[label]
        assert (f"Fig. 6, {label}: the study's windows for this start; windows in units of the "
                f"mixed case's tau = {mixed:.0f}") in " ".join(doc["tables"]["quadratic"]["notes"]) \
            or start == "light_near_base"  # Fig. 6 shows heavy near the base only
        st = next(g for g in doc["groups"] if g["label"] == label)
        assert st["steady_windows"][0] >= T0 + 3 * mixed - 20  # steady after 3 mixed taus
    # Fig. S1's RMSD lines: each rho = 3 mixture with D = b shear_rate d^2 and both constant Ds
    s1 = [n for n in doc["tables"]["rmsd"]["notes"] if n.startswith("Fig. S1")]
    assert len(s1) == 4 and all("25 deg 50/50" in n and "29 deg 50/50" in n for n in s1)


def test_diffusional_samples_are_the_correction_itself():
    """v_diff/shear_rate samples = corrected minus uncorrected v_seg/shear_rate, sample by
    sample, with the same floor."""
    ds = synthetic.segregating_run(tau=300.0, t_end=1000.0, seed=2)
    w = sg.select_window(ds, 300.0, 600.0)
    kw = dict(b=0.041, min_particles=2.0)
    raw = sg.scaled_segregation_samples(w, diffusion_correction=False, **kw)
    cor = sg.scaled_segregation_samples(w, diffusion_correction=True, **kw)
    dif = sg.scaled_segregation_samples(w, quantity="diffusional", **kw)
    assert dif.sizes["sample"] == cor.sizes["sample"]
    np.testing.assert_array_equal(dif["dropped"].values, cor["dropped"].values)
    key = lambda s: list(zip(s["species"].values, s["time"].values, s["y"].values))
    assert key(dif) == key(cor)
    by = {k: v for k, v in zip(key(raw), raw["scaled_segregation_velocity"].values)}
    c = cor["scaled_segregation_velocity"].values
    d = dif["scaled_segregation_velocity"].values
    r = np.array([by.get(k, np.nan) for k in key(cor)])
    m = np.isfinite(c) & np.isfinite(r)
    assert m.sum() > 100 and np.nanmax(np.abs(d[m])) > 1e-4
    np.testing.assert_allclose(d[m], c[m] - r[m], rtol=1e-10, atol=1e-12)
    assert dif["scaled_segregation_velocity"].attrs["definition"] == "v_diff,i / shear_rate"
    with pytest.raises(ValueError, match="quantity"):
        sg.scaled_segregation_samples(w, quantity="drift")


def test_friction_coefficient_of_a_committed_engine_run_is_tan_theta():
    """On the engine's own Dataset (compressive-positive stress, flow down +x) the local
    friction coefficient of a steady monodisperse chute is tan(theta) in the bulk, and I > 0."""
    import os
    import xarray as xr
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results",
                        "study_depth", "rheology", "mono_theta22", "profiles.nc")
    if not os.path.exists(path):
        pytest.skip("committed run results/study_depth/rheology/mono_theta22 not present")
    with xr.open_dataset(path) as ds:
        w = ds.isel(time=slice(-5, None)).mean("time", keep_attrs=True).load()
    loc = rheology.local_rheology(w.expand_dims("time")).isel(time=0)
    bulk = (loc["y"] >= 3) & (loc["pressure"] > 3.0)
    mu = loc["friction_coefficient"].where(bulk)
    assert int(bulk.sum()) >= 10
    np.testing.assert_allclose(mu.dropna("y").values, np.tan(np.radians(22.0)), rtol=0.02)
    assert float(loc["inertial_number"].where(bulk).min()) > 0


@pytest.mark.slow
def test_a_calibrated_material_brings_its_own_rheology(built, tmp_path):
    """A second material's monodisperse runs give its own mu(I), phi(I), shown beside the
    default's, and its particle force-based RMSDs (with the linear model's) sit in its column."""
    root, _, _ = built
    other = rheology.rheology_dataset(0.33, 0.70, 0.35, 0.59, 0.20)
    cal = tmp_path / "calibrated"
    for k, (fL, tau) in enumerate(((0.2, 430.0), (0.5, 350.0), (0.8, 250.0))):
        _binary(cal, f"rho3_fL{fL:g}_theta25", 3.0, fL, tau, seed=30 + k)
    for k, th in enumerate(MONO_ANGLES):
        ds = synthetic.rheology_run(th, other, height=24.0, n_windows=5, seed=40 + k)
        t_end = float(ds.time_bounds.values[-1, 1])
        _write(cal / "rheology", f"mono_theta{th:g}", ds, [("grain", 1.0, 1.0)], th, "mixed",
               40 + k, {"state": "finished", "wall_time": 5.0, "steady_state_time": t_end,
                        "flow_regime": "steady"})
    out = tmp_path / "out"
    assert report.main([str(root), "--out", str(out), "--calibrated", str(cal)]) == 0
    doc = json.loads((out / "tables.json").read_text())
    rheo = doc["tables"]["rheology"]
    assert "value (calibrated material)" in rheo["headers"]
    for r in rheo["rows"]:
        k = r["parameter"]
        mine, theirs = r["value"], r["value_calibrated"]
        assert abs(mine["value"] - float(TRUTH[k])) <= 3 * mine["stderr"], k
        assert abs(theirs["value"] - float(other[k])) <= 3 * theirs["stderr"], k
    assert any("monodisperse runs under" in n and "calibrated" in n for n in rheo["notes"])
    assert "No monodisperse run of this material" not in doc["calibrated_material"]["note"]
    rows = [r for r in doc["tables"]["rmsd"]["rows"]
            if r.get("group") == "rho=3 f_L=0.5 theta=25 mixed" and r.get("species") == "light"]
    assert rows and all(k in rows[0] for k in ("particle_force_calibrated", "linear_calibrated"))
    pfb = rows[0]["particle_force_calibrated"]
    assert pfb is not None and (pfb["value"] if isinstance(pfb, dict) else pfb) > 0
