"""analysis.flow_scan: the flow of a run in numbers, checked on a synthetic Dataset whose
profiles are known (a Bagnold velocity profile, D = b shear rate in the MSD)."""
import json

import pytest

from analysis import flow_scan, profiles
from analysis.synthetic import segregating_run


def _run(tmp_path, name, surface_velocity, theta=25.0):
    ds = segregating_run(surface_velocity=surface_velocity, theta=theta, t_end=600.0)
    d = tmp_path / name
    d.mkdir()
    ds.to_netcdf(d / "profiles.nc")
    return ds, d


def test_flow_summary_reads_the_profiles_it_was_made_of(tmp_path):
    ds, _ = _run(tmp_path, "a", 6.0)
    out = flow_scan.flow_summary(ds, (200.0, 400.0))
    H = float(profiles.layer_height(ds).mean())
    assert out["height"] == pytest.approx(H)
    # Bagnold v = v_s (1 - (1 - y/H)^1.5): the top dense strip moves at nearly v_s
    assert 0.9 * 6.0 < out["surface_velocity"] <= 6.0
    # mean shear rate of the layer: v_s / H in the mean, the strips' central differences
    assert out["shear_rate"] == pytest.approx(6.0 / H, rel=0.1)
    # D = b shear rate: D_avg = b x mean shear rate over the same strips
    assert out["D_avg"] == pytest.approx(0.041 * out["shear_rate"], rel=0.05)
    assert out["D_avg_short"] == pytest.approx(out["D_avg"], rel=1e-6)


def test_scan_table_divides_by_the_reference_at_the_same_angle(tmp_path):
    _run(tmp_path, "default_theta25", 6.0)
    _run(tmp_path, "fast_theta25", 9.0)
    rows = flow_scan.scan_table(flow_scan.find_runs([str(tmp_path)]), (200.0, 400.0),
                                reference="default")
    fast = next(r for r in rows if r["name"] == "fast_theta25")
    assert fast["reference"] == "default_theta25"
    assert fast["surface_velocity_vs_reference"] == pytest.approx(1.5, rel=1e-6)
    assert fast["D_avg_vs_published"] == pytest.approx(fast["D_avg"] / 0.0113)
    assert flow_scan.main([str(tmp_path), "--reference", "default", "--out",
                           str(tmp_path / "scan")]) == 0
    assert json.loads((tmp_path / "scan.json").read_text())["rows"]
    assert "| fast_theta25 | 25 |" in (tmp_path / "scan.md").read_text()


def test_too_short_a_record_is_refused_naming_the_range(tmp_path):
    ds, _ = _run(tmp_path, "a", 6.0)
    with pytest.raises(ValueError, match="time_range"):
        flow_scan.flow_summary(ds, (5000.0, 6000.0))


def test_a_steady_estimate_scales_the_references_steady_d_avg(tmp_path):
    scan = tmp_path / "scan"
    scan.mkdir()
    _run(scan, "default_theta25", 6.0)
    _run(scan, "fast_theta25", 9.0)
    long_root = tmp_path / "long"
    long_root.mkdir()
    for name, vs in (("seed1", 5.0), ("seed2", 5.5)):
        _, d = _run(long_root, name, vs)
        (d / "status.json").write_text(json.dumps({"steady_state_time": 580.0}))
    steady = flow_scan.steady_reference(flow_scan.find_runs([str(long_root)]))
    # the runner's plateau (5 windows) ending at the steady time, the two seeds averaged
    per = [flow_scan.flow_summary(ds, (480.0, 590.0)) for ds in
           (segregating_run(surface_velocity=v, theta=25.0, t_end=600.0) for v in (5.0, 5.5))]
    assert steady[25.0]["D_avg"] == pytest.approx((per[0]["D_avg"] + per[1]["D_avg"]) / 2)
    rows = flow_scan.scan_table(flow_scan.find_runs([str(scan)]), (200.0, 400.0), "default")
    flow_scan.add_steady_estimates(rows, steady)
    fast = next(r for r in rows if r["name"] == "fast_theta25")
    default = next(r for r in rows if r["name"] == "default_theta25")
    # D = b shear rate and shear rate ~ v_s: the fast material's estimate is 1.5x the steady one
    assert default["D_avg_steady_estimate"] == pytest.approx(steady[25.0]["D_avg"])
    assert fast["D_avg_steady_estimate"] == pytest.approx(1.5 * steady[25.0]["D_avg"], rel=0.02)
    assert fast["D_avg_steady_estimate_vs_published"] == pytest.approx(
        fast["D_avg_steady_estimate"] / 0.0113)
    # a long run without a steady verdict is refused, and --steady needs --reference
    (long_root / "seed2" / "status.json").write_text("{}")
    with pytest.raises(ValueError, match="steady_state_time"):
        flow_scan.steady_reference([str(long_root / "seed2")])
    assert flow_scan.main([str(scan), "--steady", str(long_root / "seed1")]) == 2
