"""Table S1's sensitivity to the MSD lags: the short-lag D_avg and b beside the converged ones,
MSD/(2 lag) at every stored lag, on a synthetic run whose MSD turns diffusive only after a
correlation time, and on a committed engine run."""
import json
import os

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis import report, synthetic  # noqa: E402
from analysis.report.analyses import SHORT_MSD_LAG  # noqa: E402

from test_analysis_report_study_figures import T0, _write  # noqa: E402

LAGS = (0.5, 1.0, 2.0, 4.0)
TAU_C = 0.6  # velocity correlation time of the synthetic MSD


def _factor(lag):
    """MSD / (2 D lag) of a Langevin walk: ballistic below TAU_C, diffusive above."""
    lag = np.asarray(lag, float)
    return 1.0 - TAU_C / lag * (1.0 - np.exp(-lag / TAU_C))


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    root = tmp_path_factory.mktemp("results") / "lags"
    tau = 270.0
    ds = synthetic.segregating_run(densities=(1.0, 3.0), fractions=(0.5, 0.5),
                                   segregation_length=0.021 * np.log(3.0), tau=tau, t0=T0,
                                   t_end=T0 + 5 * tau, lags=LAGS, seed=3,
                                   names=["light", "heavy"])
    ds["msd_y"] = ds["msd_y"] * ds["lag"].copy(data=_factor(ds["lag"].values))
    _write(root, "rho3_fL0.5_theta25", ds, [("light", 1.0, 0.5), ("heavy", 3.0, 0.5)], 25.0,
           "mixed", 0, {"state": "finished", "wall_time": 10.0,
                        "steady_state_time": T0 + 4 * tau, "flow_regime": "steady"})
    out = tmp_path_factory.mktemp("report")
    assert report.main([str(root), "--out", str(out)]) == 0
    return json.loads((out / "tables.json").read_text()), (out / "report.md").read_text()


def test_short_lag_columns_follow_the_msd_shape(tables):
    doc, md = tables
    row = next(r for r in doc["tables"]["diffusivity"]["rows"] if r.get("D_avg"))
    D, Ds = row["D_avg"]["value"], row["D_avg_short"]["value"]
    # Fit through the origin weights each lag by lag^2.
    lags = np.asarray(LAGS)
    w_all = np.sum(_factor(lags) * lags ** 2) / np.sum(lags ** 2)
    short = lags[lags <= SHORT_MSD_LAG]
    w_short = np.sum(_factor(short) * short ** 2) / np.sum(short ** 2)
    np.testing.assert_allclose(Ds / D, w_short / w_all, rtol=1e-6)
    np.testing.assert_allclose(row["b_short"]["value"] / row["b"]["value"], w_short / w_all,
                               rtol=1e-6)
    # MSD/(2 lag) at each lag: "value (lag)" pairs, rising with the lag as _factor does.
    pairs = [p.strip() for p in row["apparent_by_lag"].split(",")]
    vals = np.array([float(p.split()[0]) for p in pairs])
    got_lags = np.array([float(p.split("(")[1].rstrip(")")) for p in pairs])
    np.testing.assert_allclose(got_lags, lags)
    np.testing.assert_allclose(vals / vals[-1], _factor(lags) / _factor(lags[-1]), rtol=1e-3)
    assert row["D_short_mark"]["mark"] in ("reproduced", "differs")
    assert row["D_mark"]["mark"] in ("reproduced", "differs", "differs, explained")
    assert "lags <= 1" in md


def test_short_lag_marks_are_not_counted_as_comparisons(tables):
    """The coverage counts the converged D_avg once per row; b, an input of the study, is shown
    and not counted, and the short-lag marks are a sensitivity, not a second comparison."""
    doc, _ = tables
    rows = doc["tables"]["diffusivity"]["rows"]
    judged = sum(1 for r in rows if r.get("D_mark")
                 and r["D_mark"]["mark"] in ("reproduced", "differs", "differs, explained"))
    inputs = sum(1 for r in rows if r.get("b_mark") and r["b_mark"]["mark"] != "not run")
    s1 = next(c for c in doc["coverage"] if c["item"].startswith("Table S1"))
    assert judged > 0
    assert s1["marks"]["reproduced"] + s1["marks"]["differs"] + \
        s1["marks"]["differs, explained"] == judged
    assert s1["marks"]["not counted"] == inputs
    assert all(r["b_mark"]["counted"] is False for r in rows if r.get("b_mark"))


def test_committed_engine_msd_is_diffusive_by_the_longest_lag():
    """The engine's 25 degree mixture at depth: MSD/(2 lag) at lag 1 is still well short of its
    long-lag value (so a D_avg from lags <= 1 is low), and within a few per cent of it by lag 2
    (so the converged D_avg of the report is the diffusive one)."""
    import xarray as xr
    from analysis import profiles
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results",
                        "study_depth", "rho3_fL0.5_theta25", "profiles.nc")
    if not os.path.exists(path):
        pytest.skip("committed run results/study_depth/rho3_fL0.5_theta25 not present")
    with xr.open_dataset(path) as ds:
        w = ds.isel(time=slice(-20, None)).load()
    phi = profiles.total_packing_fraction(w).mean("time")
    bulk = (phi > 0.4) & (w["y"] >= 3) & (w["y"] <= 18)
    msd = (w["msd_y"] * w["particle_count"]).sum("species") / w["particle_count"].sum("species")
    app = (msd.mean("time") / (2 * w["lag"])).where(bulk).mean("y").values
    lags = w["lag"].values
    assert np.all(np.diff(app) > -0.01 * app[-1])  # MSD/(2 lag) does not fall with the lag
    r1 = app[np.argmin(abs(lags - 1.0))] / app[-1]
    r2 = app[np.argmin(abs(lags - 2.0))] / app[-1]
    assert 0.6 < r1 < 0.9, r1
    assert r2 > 0.94, r2
