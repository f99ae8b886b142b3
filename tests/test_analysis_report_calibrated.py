"""A second material beside the default one (analysis.report ``--calibrated RUNS_DIR``): its
values sit in their own column with their own marks, the calibration's target is shown but not
tallied, and the default material's values and counts are untouched."""
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from analysis import report  # noqa: E402
from analysis.report import calibrated  # noqa: E402
from test_analysis_report import segregating, write_run  # noqa: E402

CASES = [(3.0, 0.5, 270.0), (3.0, 0.2, 330.0)]


def _root(base, name, tau_scale, seed0):
    root = base / name
    for k, (rho, fL, tau) in enumerate(CASES):
        ds = segregating(rho, fL, tau * tau_scale, seed=seed0 + k)
        write_run(root, f"rho{rho:g}_fL{fL:g}_theta25", ds, rho, fL, seed0 + k,
                  {"state": "finished", "wall_time": 100.0,
                   "steady_state_time": 40.0 + 3.5 * tau * tau_scale, "flow_regime": "steady"})
    return root


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    base = tmp_path_factory.mktemp("cal")
    default = _root(base, "default", 1.0, 0)
    # the second material's runs segregate 30 % slower: their tau differs from the default's
    cal = _root(base, "calibrated", 1.3, 10)
    plain = report.build_report(str(default), str(base / "out_plain"))
    rc = report.main([str(default), "--out", str(base / "out_cal"), "--calibrated", str(cal)])
    doc = json.loads((base / "out_cal" / "tables.json").read_text())
    md = (base / "out_cal" / "report.md").read_text()
    return plain, rc, doc, md


@pytest.mark.slow
def test_the_calibrated_column_is_the_second_materials_own_analysis(reports):
    plain, rc, doc, md = reports
    assert rc == 0
    cal = doc["calibrated_material"]
    assert cal["n_runs"] == 2 and sorted(cal["groups"]) == sorted(plain["tables"]["diffusivity"][
        "rows"][i]["group"] for i in range(2))
    rows = {r["group"] + r["species"]: r for r in doc["tables"]["timescale"]["rows"]}
    plain_rows = {r["group"] + r["species"]: r for r in plain["tables"]["timescale"]["rows"]}
    seen = 0
    for key, r in rows.items():
        if r.get("species") not in ("light", "heavy") or r.get("tau") is None:
            continue
        ours, theirs = r["tau"]["value"], r["tau_calibrated"]["value"]
        # the default column is the default material's, bit for bit; the second is slower
        assert ours == plain_rows[key]["tau"]["value"]
        assert 1.15 < theirs / ours < 1.45
        seen += 1
    assert seen >= 4
    assert "(calibrated material)" in " ".join(doc["tables"]["timescale"]["headers"])
    assert "Column '(calibrated material)'" in md


@pytest.mark.slow
def test_the_target_is_shown_not_tallied_and_the_headline_is_the_defaults(reports):
    plain, _, doc, _ = reports
    cal = doc["calibrated_material"]
    target = [m for m in cal["marks"]["target"]]
    # D_avg of rho = 3, f_L = 0.5 at 25 degrees: the quantity the material is chosen on
    assert [(m["column"], "f_L=0.5" in m["group"]) for m in target] == [("D_avg", True)]
    row = next(r for r in doc["tables"]["diffusivity"]["rows"] if r["group"] == target[0]["group"])
    assert "calibration's target" in row["D_mark_calibrated"]["text"]
    assert row["D_mark_calibrated"]["counted"] is False
    # the tally is every other counted comparison of the second column, table by table
    n = {"reproduced": 0, "differs": 0}
    for key, specs in report.marks.MARK_SPECS.items():
        for r in doc["tables"][key]["rows"]:
            for col, _, mcol, _ in specs:
                m = r.get(mcol + calibrated.SUFFIX)
                if (m and m["mark"] in n and report.marks.is_counted(key, r, col)
                        and not calibrated.is_target(key, r, col, [target[0]["group"]])):
                    n[m["mark"]] += 1
                    assert m["text"].endswith("[calibrated tally]")
    assert cal["marks"]["total"] == n and sum(n.values()) > 0
    # the headline counts are the default material's alone
    assert doc["independent_marks"] == plain["independent_marks"]


def test_a_missing_calibrated_directory_fails_before_any_analysis(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc = report.main([str(tmp_path / "empty"), "--out", str(tmp_path / "o"),
                      "--calibrated", str(tmp_path / "nowhere")])
    assert rc == 2
    assert "nowhere" in capsys.readouterr().err
