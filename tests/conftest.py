"""Shared fixtures. Taichi is initialised once per test process (CPU, f64): ``ti.init`` is per
process, so a test needing other settings runs in a subprocess."""
import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def taichi_cpu():
    from taichi_chute import _ti
    return _ti.init("cpu", "f64")
