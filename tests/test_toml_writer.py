"""config.toml_value (the one-line literals of ``key=value`` overrides and sweep listings) reads
back to the value it was given, exactly, through the same parser the overrides use."""
import math

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from taichi_chute.config import toml_value

# no subnormal floats in this process: once Taichi has run a kernel on the main thread it leaves
# the CPU flushing subnormals to zero (float("2.2e-313") then reads 0.0); they are checked in a
# clean process below
scalars = (st.booleans() | st.integers(-2 ** 63, 2 ** 63 - 1)
           | st.floats(allow_nan=False, allow_subnormal=False) | st.text())
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=12)


def _read(text):
    return tomllib.loads(f"v = {text}")["v"]


@settings(max_examples=50, deadline=None)
@given(values)
def test_literal_reads_back_exactly(v):
    text = toml_value(v)
    assert "\n" not in text
    back = _read(text)
    assert back == v and type(back) is type(v)


def test_float_spellings():
    assert toml_value(3.0) == "3.0" and toml_value(1e16) == "1e+16"
    assert toml_value(0.1 + 0.2) == "0.30000000000000004"
    assert toml_value(float("inf")) == "inf" and toml_value(-float("inf")) == "-inf"
    assert math.isnan(_read(toml_value(float("nan"))))
    assert toml_value([0.5, [1, "a"]]) == '[0.5, [1, "a"]]'


def test_unwritable_value_is_a_type_error():
    with pytest.raises(TypeError):
        toml_value(None)
    with pytest.raises(TypeError):
        toml_value(object())


def test_subnormal_floats_read_back_in_a_clean_process():
    import os
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = ("import sys\n"
            "try:\n    import tomllib\nexcept ModuleNotFoundError:\n    import tomli as tomllib\n"
            "from taichi_chute.config import toml_value\n"
            "for v in (5e-324, 2.2250738585e-313, -1.5e-310):\n"
            "    assert tomllib.loads('v = ' + toml_value(v))['v'] == v, v\n")
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
