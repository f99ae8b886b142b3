"""The README's analysis snippet gives the report's numbers: the library's defaults are the
report's (analysis.defaults), and a Dataset supplies its own mixture (analysis.mixture)."""
import contextlib
import io
import json
import os
import re
import warnings

import numpy as np
import pytest
import xarray as xr

from analysis import defaults, mixture, timescale

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STUDY = os.path.join(ROOT, "results", "study_depth")
RUN = os.path.join(STUDY, "rho3_fL0.5_theta25")
TABLES = os.path.join(ROOT, "results", "report_study_depth", "tables.json")

#: the README's analysis snippet: the first python block of its "## Analysis" section, read from
#: the README itself so that the text a user copies is the text tested
with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as _f:
    _analysis = _f.read().split("\n## Analysis\n", 1)[1]
SNIPPET = re.search(r"```python\n(.*?)```", _analysis, re.S).group(1)


def _exec_snippet(path):
    code = SNIPPET.replace("out/default/profiles.nc", path)
    scope = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(code, "README snippet", "exec"), scope)  # noqa: S102 - our own snippet
    return scope, out.getvalue()


def _report_group(dirs):
    from analysis.report.analyses import Options, analyse_timescale
    from analysis.report.discovery import ensemble, group_runs, load_run
    runs = [load_run(d, STUDY) for d in dirs]
    groups, _ = group_runs(runs)
    (g,) = groups
    g.ds, _ = ensemble(g.runs)  # as the report's _analyse does
    analyse_timescale(g, Options())
    return g


def test_readme_snippet_prints_the_reports_tau_for_the_same_run():
    scope, printed = _exec_snippet(os.path.join(RUN, "profiles.nc"))
    fit, ds = scope["fit"], scope["ds"]
    assert "fraction" not in ds.coords  # a schema-1 file: the mixture comes from its config
    g = _report_group([RUN])
    for s in ("light", "heavy"):
        assert float(fit.tau.sel(species=s)) == pytest.approx(
            float(g.tau_fit.tau.sel(species=s)), rel=1e-12)
    assert float(fit.t0) == float(g.tau_fit.t0)
    assert fit.attrs["dilation"] == "mixture-plateau" == defaults.DILATION
    shown = dict(re.findall(r"'(\w+)': ([0-9.]+)", printed))
    assert float(shown["light"]) == round(float(g.tau_fit.tau.sel(species="light")), 1)
    # the other calls of the snippet: profiles with the report's derivative and measured b
    assert scope["gdot"].attrs["method"] == defaults.DERIVATIVE
    assert np.isfinite(scope["vseg"].values).any()


@pytest.mark.slow
def test_library_defaults_reproduce_the_committed_report_table():
    """Table 1's rho = 3, f_L = 0.5, 25 degree row (three replicates averaged window by window)
    from the library called with its defaults on the report's ensemble Dataset."""
    with open(TABLES, encoding="utf-8") as fh:
        rows = json.load(fh)["tables"]["timescale"]["rows"]
    want = {r["species"]: r["tau"]["value"] for r in rows
            if r["group"] == "rho=3 f_L=0.5 theta=25 mixed"}
    g = _report_group([RUN, RUN + "_seed1001", RUN + "_seed1002"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = timescale.fit_center_of_mass(g.ds)
    for s in ("light", "heavy"):
        # the same computation as the report's, to the last bit in this process
        assert float(fit.tau.sel(species=s)) == float(g.tau_fit.tau.sel(species=s))
        # against the committed table, made on another machine: least squares converged to
        # curve_fit's relative tolerance (1e-8 in the parameters), not bit for bit
        assert float(fit.tau.sel(species=s)) == pytest.approx(want[s], rel=1e-7)
    assert float(fit.tau_mixture) == pytest.approx(want["mixture"], rel=1e-7)


def test_mixture_comes_from_coordinates_or_the_embedded_config():
    with xr.open_dataset(os.path.join(RUN, "profiles.nc")) as ds:
        old = ds.load()
    assert "fraction" not in old.coords
    filled = mixture.with_mixture(old)
    np.testing.assert_array_equal(filled["fraction"].values, [0.5, 0.5])
    np.testing.assert_array_equal(filled["density"].values, old["density"].values)
    np.testing.assert_array_equal(mixture.fractions(old), [0.5, 0.5])
    # a variable taken from the filled Dataset carries the composition, one from the old
    # file cannot, and says how to get it
    np.testing.assert_array_equal(mixture.fractions(filled["center_of_mass_y"]), [0.5, 0.5])
    with pytest.raises(ValueError, match="no fraction coordinate.*pass the Dataset"):
        mixture.fractions(old["center_of_mass_y"])
    # a schema-2 Dataset's own coordinate wins over its config
    new = old.assign_coords(fraction=("species", [0.25, 0.75]))
    np.testing.assert_array_equal(mixture.fractions(new["center_of_mass_y"]), [0.25, 0.75])
    bare = old.copy()
    bare.attrs["config"] = ""
    with pytest.raises(ValueError, match="no embedded config"):
        mixture.with_mixture(bare)


def test_library_and_report_share_one_set_of_defaults():
    import inspect

    from analysis import segregation
    from analysis.report.analyses import Options
    from analysis.report.rendering import make_options
    o = Options()
    assert (o.b, o.derivative, o.dilation) == (defaults.B, defaults.DERIVATIVE, defaults.DILATION)
    m = make_options()
    assert (m.b, m.derivative, m.dilation) == (o.b, o.derivative, o.dilation)
    sig = inspect.signature(timescale.fit_center_of_mass).parameters
    assert sig["dilation"].default == defaults.DILATION
    assert sig["max_shift"].default == defaults.MAX_SHIFT
    for fn in (segregation.segregation_velocity, segregation.diffusional_velocity,
               segregation.scaled_segregation_samples):
        p = inspect.signature(fn).parameters
        assert p["b"].default == defaults.B
        assert p["shear_rate_method"].default == p["gradient_method"].default == \
            defaults.DERIVATIVE
