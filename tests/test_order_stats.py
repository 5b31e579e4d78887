"""hdtf3d.order_stats: numpy's median and percentile, bit for bit, without importing numpy.ma."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hdtf3d.order_stats import median, percentile


def _same(a: float, b: float) -> bool:
    return a == b or (np.isnan(a) and np.isnan(b))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_equals_numpy_bit_for_bit(dtype: type) -> None:
    rng = np.random.default_rng(7)
    for trial in range(600):
        n = int(rng.integers(1, 200))
        x = (rng.normal(size=n) * 10 ** rng.uniform(-3, 3)).astype(dtype)
        if trial % 5 == 0:
            x = np.round(x, 1)  # ties
        assert _same(median(x), float(np.median(x))), (trial, n)
        for q in (0, 1, 5, 10, 25, 50, 75, 90, 95, 99, 100, float(rng.uniform(0, 100))):
            assert _same(percentile(x, q), float(np.percentile(x, q))), (trial, n, q)


def test_known_values_nan_and_bad_input() -> None:
    assert median(np.array([3.0, 1.0, 2.0])) == 2.0 and median(np.array([4.0, 1.0, 2.0, 3.0])) == 2.5
    assert percentile(np.arange(11.0), 95) == 9.5 and percentile(np.array([5.0]), 95) == 5.0
    assert np.isnan(median(np.array([1.0, np.nan]))) and np.isnan(percentile(np.array([np.nan, 1.0]), 50))
    for bad in (np.array([]), np.arange(3), np.ones((2, 2))):
        with pytest.raises(ValueError, match="non-empty 1-D float"):
            median(bad)
    with pytest.raises(ValueError, match=r"\[0, 100\]"):
        percentile(np.ones(3), 101)


def test_does_not_import_numpy_ma() -> None:
    code = ("import sys, numpy as np\nfrom hdtf3d.order_stats import median, percentile\n"
            "median(np.arange(5.0)); percentile(np.arange(5.0), 95)\nprint('numpy.ma' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_distinct_equals_np_unique() -> None:
    from hdtf3d.order_stats import distinct

    rng = np.random.default_rng(3)
    for n in range(0, 60):
        x = rng.integers(-5, 6, size=n)
        assert np.array_equal(distinct(x), np.unique(x)) and distinct(x).dtype == np.unique(x).dtype
    spread = np.linspace(0, 9, 16).round().astype(int)  # the fit's even subsets: non-decreasing, repeats
    assert distinct(spread).tolist() == list(range(10))
