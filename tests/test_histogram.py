"""nodekit.Histogram against numpy on the same samples, and its edges by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nodekit import Histogram


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_percentiles_agree_with_numpy_on_the_binned_values(seed):
    """Rank convention = numpy's method="lower" on the values floored to 1 us."""
    rng = np.random.default_rng(seed)
    ns = rng.integers(0, 80_000_000, size=int(rng.integers(1, 3000)))
    hist = Histogram(100_000)
    for v in ns:
        hist.add_ns(int(v))
    us = ns // 1000
    for q in (0, 1, 50, 90, 99, 100):
        assert hist.percentile_us(q) == np.percentile(us, q, method="lower")
    assert hist.max_ns == ns.max() and hist.min_ns == ns.min() and hist.n == ns.size


def test_beyond_the_range_is_the_exact_max():
    hist = Histogram(1000)  # 1 ms
    for ns in (10_000, 20_000, 5_000_000, 7_500_000):
        hist.add_ns(ns)
    assert hist.percentile_us(50) == 20.0  # rank 1.5 -> the second value
    assert hist.percentile_us(99) == 7500.0  # in the overflow bin: the exact max
    assert hist.count_above_us(19) == 3 and hist.count_above_us(5000) == 2
    assert hist.count_above_us(8000) == 0  # beyond the range, but longer than the max


def test_folded_gives_deviations_from_a_period():
    """Intervals 9.7, 10.0, 10.3, 10.05 ms around 10 ms: deviations 300, 0, 300, 50 us."""
    hist = Histogram(200_000)
    for s in (0.0097, 0.0100, 0.0103, 0.01005):
        hist.add_s(s)
    dev = hist.folded(10_000)
    assert dev.n == 4
    assert dev.percentile_us(0) == 0.0 and dev.percentile_us(50) == 50.0
    assert dev.percentile_us(100) == 300.0 and dev.max_ns == 300_000


def test_empty_and_negative():
    hist = Histogram(10)
    assert math.isnan(hist.percentile_us(50))
    assert hist.summary() == {"p50": None, "p99": None, "max": None, "n": 0}
    hist.add_ns(-5)  # clock skew: counted as 0, never a crash
    assert hist.summary() == {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 1}
    with pytest.raises(ValueError, match="range_us"):
        Histogram(0)
