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
