"""Shared fixtures. Taichi is initialised once per test process: ``ti.init`` is per process, so
a test needing other settings runs in a subprocess.

The backend the physics tests run on comes from ``--arch`` (or ``TAICHI_CHUTE_TEST_ARCH``):
``cpu`` (default), ``cuda``, ``vulkan`` or ``metal``; the same suite runs unchanged on a GPU
machine with ``python -m pytest --arch cuda``. Precision is f64 except on Metal (no f64), where
the tests run in f32.
"""
import os
import time

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

ARCHS = ("cpu", "cuda", "vulkan", "metal")


def pytest_addoption(parser):
    parser.addoption("--arch", default=os.environ.get("TAICHI_CHUTE_TEST_ARCH", "cpu"),
                     choices=ARCHS, help="Taichi backend for the physics tests")


def pytest_report_header(config):
    return f"taichi-chute test arch: {config.getoption('--arch')}"


@pytest.fixture(scope="session")
def test_arch(request) -> str:
    return request.config.getoption("--arch")


@pytest.fixture(scope="session")
def taichi_arch(test_arch):
    """Taichi initialised on the requested backend; the settings in force."""
    from taichi_chute import _ti
    return _ti.init(test_arch, "f32" if test_arch == "metal" else "f64")


@pytest.fixture(scope="session")
def taichi_cpu(taichi_arch):
    """Kept for tests that predate ``--arch``: the same session-wide init (the requested
    backend, CPU by default)."""
    return taichi_arch


@pytest.fixture(scope="session")
def make_config(taichi_arch, test_arch):
    """``Config()`` on the test backend (a Simulation initialises Taichi from its config)."""
    def make():
        from taichi_chute.config import Config
        cfg = Config()
        cfg.engine.arch = test_arch
        cfg.engine.precision = taichi_arch["precision"]
        return cfg
    return make


@pytest.fixture(scope="session")
def wait_for():
    """``wait_for(pred, timeout, what)``: polls ``pred`` until it returns something truthy and
    returns that, or fails the test naming ``what``; for the tests that watch a background
    process come up or go away."""
    def wait(pred, timeout, what):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            v = pred()
            if v:
                return v
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}")
    return wait
