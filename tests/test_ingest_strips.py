"""One partial-volume definition for the runner (Taichi) and analysis.ingest (numpy):
taichi_chute/strips.py, compiled by taichi_chute/reduce.py as a ti.func."""
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_chute.strips import slab_volume, strip_of

ROOT = Path(__file__).resolve().parents[1]


def test_strips_of_a_sphere_add_up_to_it():
    rng = np.random.default_rng(3)
    for w in (0.3, 0.7, 1.0, 2.5):
        yc = rng.random(200) * 10
        R = 0.2 + rng.random(200)
        k = np.arange(-5, 60)[:, None]
        V = slab_volume(yc[None], R[None], k * w, k * w + w)
        np.testing.assert_allclose(V.sum(0), 4.0 / 3.0 * math.pi * R ** 3, rtol=1e-13)
        assert (V >= 0).all()
    # a strip from the centre up holds half the sphere; one clear of it holds nothing
    assert slab_volume(2.0, 0.5, 2.0, 9.0) == pytest.approx(2.0 / 3.0 * math.pi / 8, rel=1e-15)
    assert slab_volume(2.0, 0.5, 2.5, 3.5) == 0.0 and slab_volume(2.0, 0.5, 0.0, 1.5) == 0.0
    np.testing.assert_array_equal(strip_of([-0.2, 0.0, 0.99, 5.0, 99.0], 1.0, 6),
                                  [-1, 0, 0, 5, 6])


def test_reduce_has_no_formula_of_its_own():
    text = (ROOT / "taichi_chute" / "reduce.py").read_text()
    assert "ti.func(slab_volume_function(ti.max, ti.min, ti.select))" in text
    assert "b * b * b" not in text and "a * a * a" not in text


def test_taichi_and_numpy_partial_volumes_agree(taichi_arch):
    if taichi_arch["precision"] != "f64":
        pytest.skip("compared in f64")
    from taichi_chute import reduce
    from taichi_chute._ti import ti

    @ti.kernel
    def volumes(yc: ti.types.ndarray(), R: ti.types.ndarray(), y1: ti.types.ndarray(),
                w: ti.f64, out: ti.types.ndarray()):
        for i in range(yc.shape[0]):
            out[i] = reduce._slab_volume(yc[i], R[i], y1[i], y1[i] + w)

    rng = np.random.default_rng(8)
    n = 4000
    yc = rng.random(n) * 6.0
    R = 0.25 + rng.random(n) * 0.5
    y1 = np.floor(rng.random(n) * 7.0) - 0.5
    out = np.zeros(n)
    volumes(yc, R, y1, 0.9, out)
    want = slab_volume(yc, R, y1, y1 + 0.9)
    assert (want == 0).sum() > 100 and (want > 0).sum() > 100
    np.testing.assert_array_equal(out == 0, want == 0)
    # the same formula, compiled with fast math: they differ by round-off of the sphere's own
    # volume (a thin cap's R^2 (b - a) - (b^3 - a^3)/3 cancels, so not of the cap's)
    err = np.abs(out - want) / (4.0 / 3.0 * math.pi * R ** 3)
    assert err.max() <= 1e-14, err.max()
