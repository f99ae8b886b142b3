"""The study's definitions as a second analysis (analysis.report ``--definitions study``): the
100-time-unit averaging of v_seg per strip, and the second column beside ours with its mark."""
import numpy as np
import pytest
import xarray as xr

from analysis.report import marks
from analysis.report.analyses import STUDY_DEFINITIONS, block_average
from analysis.report.rendering import attach_definitions, make_options
from analysis.report.tables import Table


def _windows(n=11, dt=20.0):
    t = dt * (np.arange(n) + 0.5)
    count = np.stack([np.full((2, 2), 1.0 + i % 3) for i in range(n)])  # 1, 2, 3, 1, ...
    vel = np.stack([np.full((2, 2), float(i)) for i in range(n)])
    return xr.Dataset(
        {"particle_count": (("time", "y", "species"), count),
         "velocity_y": (("time", "y", "species"), vel),
         "packing_fraction": (("time", "y", "species"), vel / 100.0)},
        coords={"time": t, "y": [0.5, 1.5], "species": ["light", "heavy"],
                "time_bounds": (("time", "bnds"), np.stack([t - dt / 2, t + dt / 2], 1))})


def test_block_average_weights_velocity_by_the_particles_there():
    w = _windows()
    b = block_average(w, 5)
    # 11 windows of 20: two blocks of 100 time units, the eleventh window dropped
    assert b.sizes["time"] == 2
    np.testing.assert_allclose(b["time_bounds"].values, [[0.0, 100.0], [100.0, 200.0]])
    # first block: velocities 0..4 with counts 1, 2, 3, 1, 2
    c, v = np.array([1, 2, 3, 1, 2.0]), np.arange(5.0)
    np.testing.assert_allclose(b["velocity_y"].values[0], (c * v).sum() / c.sum())
    # a field that is not a velocity is the plain mean of its windows
    np.testing.assert_allclose(b["packing_fraction"].values[0], v.mean() / 100.0)
    assert block_average(w, 1) is w


def test_the_study_definitions_are_the_studys():
    o = make_options(**STUDY_DEFINITIONS)
    assert (o.dilation, o.derivative, o.b, o.out_of_sample, o.vseg_average) == \
        ("sinking-maximum", "forward", 0.041, False, 100.0)
    assert "v_seg averaged over 100 time units per strip" in o.describe()
    with pytest.raises(ValueError):
        make_options(vseg_average=-1.0)


def test_the_second_column_sits_beside_ours_with_its_own_mark():
    cols = [("group", "group"), ("species", "species"), ("tau", "tau"),
            ("tau_published", "study"), ("tau_mark", "vs study"), ("t0", "t0"),
            ("notes", "notes")]
    ours = Table("timescale", "", list(cols), rows=[
        {"group": "g", "species": "light", "tau": {"value": 1000.0, "stderr": 5.0},
         "tau_published": 900.0, "t0": {"value": 290.0}},
        {"group": "h", "species": "light", "tau": {"value": 1000.0, "stderr": 5.0},
         "tau_published": None}])
    theirs = Table("timescale", "", list(cols), rows=[
        {"group": "g", "species": "light", "tau": {"value": 912.0, "stderr": 5.0},
         "t0": {"value": 60.0}}])
    marks.apply_marks({"timescale": ours}, lambda key, row: None, {})
    assert ours.rows[0]["tau_mark"]["mark"] == "differs"
    assert attach_definitions({"timescale": ours}, {"timescale": theirs}) == 1
    names = [c for c, _ in ours.columns]
    assert names.index("tau_study") < names.index("notes")
    r = ours.rows[0]
    assert r["tau_study"]["value"] == 912.0 and r["t0_study"]["value"] == 60.0
    m = r["tau_mark_study"]
    # the same rule with our cell's spreads: 12 off against 2 sqrt(5^2 + 0.5^2) = 10.05
    assert m["mark"] == "differs" and m["counted"] is False
    assert m["spread"] == r["tau_mark"]["spread"]
    theirs.rows[0]["tau"] = {"value": 905.0, "stderr": 5.0}
    attach_definitions({"timescale": ours}, {"timescale": theirs})
    assert ours.rows[0]["tau_mark_study"]["mark"] == "reproduced"
    # a row the second analysis lacks, or without a published value, gets no mark
    assert "tau_mark_study" not in ours.rows[1]


def test_an_s_d_mark_is_explained_by_the_definitions_only_where_they_reproduce():
    from analysis.report.rendering import explain_by_definitions
    cols = [("family", "family"), ("scope", "scope"), ("t_f", "t_f"),
            ("S_D_light", "L"), ("S_D_heavy", "H"), ("S_D_mean", "mean"),
            ("pub_light", "pL"), ("pub_heavy", "pH"), ("pub_mean", "pm"),
            ("mark_light", "mL"), ("mark_heavy", "mH"), ("mark_mean", "mm"), ("notes", "notes")]
    cell = lambda v: {"value": v, "stderr": 5e-4}
    key = {"family": "rho=3 theta=25 mixed", "scope": "pooled 0.2,0.5,0.8", "t_f": 2.0}
    ours = Table("segregation_length", "", list(cols), rows=[{
        **key, "S_D_light": cell(0.0176), "S_D_heavy": cell(-0.0178), "S_D_mean": cell(0.0177),
        "pub_light": 0.023, "pub_heavy": 0.023, "pub_mean": 0.023}])
    # theirs: heavy 0.0217 within 2 sqrt(0.0005^2 + 0.0005^2) = 0.0014 of 0.023, light not
    theirs = Table("segregation_length", "", list(cols), rows=[{
        **key, "S_D_light": cell(0.0195), "S_D_heavy": cell(-0.0217), "S_D_mean": cell(0.0206)}])
    marks.apply_marks({"segregation_length": ours}, lambda key, row: None, {})
    attach_definitions({"segregation_length": ours}, {"segregation_length": theirs})
    assert explain_by_definitions({"segregation_length": ours}) == 1
    r = ours.rows[0]
    assert r["mark_heavy"]["mark"] == "differs, explained"
    assert "explained by the study's definitions" in r["mark_heavy"]["text"]
    assert r["mark_light"]["mark"] == "differs"
    # the mean is derived, not counted: never explained
    assert r["mark_mean"]["counted"] is False and r["mark_mean"]["mark"] == "differs"
