"""The predict command line: flags and CSV format."""
import io
import subprocess
import sys
from contextlib import redirect_stdout

import numpy as np
import pytest

from analysis import continuum, predict


def run_main(argv):
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert predict.main(argv) == 0
    return buf.getvalue().splitlines()


def parse(lines):
    header = lines[0].split(",")
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return header, rows


def test_cli_subprocess_particle_force():
    cmd = [sys.executable, "-m", "analysis.predict", "--model", "particle-force",
           "--densities", "1,3", "--fractions", "0.5,0.5", "--height", "24", "--points", "25",
           "--b", "0.041", "--theta", "25", "--drag", "2.5"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()
    header, rows = parse(out)
    assert header == ["y", "s0", "s1"]
    assert rows.shape == (25, 3)
    np.testing.assert_allclose(rows[:, 0], np.linspace(0, 24, 25))
    np.testing.assert_allclose(rows[:, 1:].sum(axis=1), 1.0, atol=1e-12)
    ref = continuum.particle_force_profile([1, 3], [0.5, 0.5], 24, points=25)
    np.testing.assert_allclose(rows[:, 1:], ref.concentration.values, rtol=1e-15)


def test_cli_linear_and_ternary_quadratic():
    header, rows = parse(run_main(["--model", "linear", "--densities", "1,10", "--fractions",
                                   "0.01,0.99", "--height", "24", "--points", "7", "--cd",
                                   "0.021"]))
    assert header == ["y", "s0", "s1"] and rows.shape == (7, 3)
    lr = np.log([1, 2, 3])
    coeffs = []
    for i in range(3):
        for j in range(3):
            if i != j:
                coeffs += [0.03 * (lr[j] - lr[i]), -0.01]
    header, rows = parse(run_main(["--model", "quadratic", "--densities", "1,2,3",
                                   "--fractions", "0.7,0.2,0.1", "--height", "24", "--points",
                                   "5", "--quadratic", ",".join(map(str, coeffs))]))
    assert header == ["y", "s0", "s1", "s2"] and rows.shape == (5, 4)
    A, B = continuum.coefficient_matrices(coeffs, 3)
    assert A[0, 1] == coeffs[0] and B[0, 1] == coeffs[1] and A[2, 1] == coeffs[10]


@pytest.mark.parametrize("argv,msg", [
    (["--model", "quadratic", "--densities", "1,3", "--fractions", "0.5,0.5", "--height", "24",
      "--points", "5"], "--quadratic is required"),
    (["--model", "linear", "--densities", "1,3", "--fractions", "0.5,0.6", "--height", "24",
      "--points", "5"], "sum to 1"),
    (["--model", "particle-force", "--densities", "1,3", "--fractions", "0.5,0.5", "--height",
      "24", "--points", "5", "--theta", "95"], "theta"),
])
def test_cli_errors(argv, msg, capsys):
    with pytest.raises(SystemExit) as e:
        predict.main(argv)
    assert e.value.code == 2
    assert msg in capsys.readouterr().err


def test_cli_closure_for_unbalanced_ternary_pair_fits(capsys):
    """Per-species pair fits of a 3:2:1 mixture: the study's drop-last closure fails with one
    line naming the cure (exit 2, no traceback); --closure volume-mean predicts."""
    from test_analysis_continuum import _ternary_pair_fits
    _, A, B = _ternary_pair_fits()
    coeffs = [v for i in range(3) for j in range(3) if i != j for v in (A[i, j], B[i, j])]
    argv = ["--model", "quadratic", "--densities", "1,2,3", "--fractions", "0.34,0.33,0.33",
            "--height", "24", "--points", "9", "--quadratic", ",".join(str(float(c)) for c in coeffs)]
    with np.errstate(all="ignore"), pytest.raises(SystemExit) as e:
        predict.main(argv + ["--closure", "drop-last"])
    assert e.value.code == 2
    assert "closure='volume-mean' is well posed" in capsys.readouterr().err
    header, rows = parse(run_main(argv + ["--closure", "volume-mean"]))
    assert header == ["y", "s0", "s1", "s2"] and rows.shape == (9, 4)
    np.testing.assert_allclose(rows[:, 1:].sum(axis=1), 1.0, atol=1e-12)
    assert rows[-1, 1] > 0.34 > rows[0, 1]  # light at the surface
