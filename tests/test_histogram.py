"""nodekit.Histogram against numpy on the same samples, and its edges by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


def test_beyond_the_linear_range_the_log_bins_resolve_it():
    """1 us bins to 1 ms, then bins 1/128 wide: 5 ms and 7.5 ms are resolved, not "max".

    Edges by hand: 7.5e6 ns has 23 bits, so its bin is 2**15 ns wide and starts at
    (7.5e6 >> 15) << 15 = 228 * 32768 = 7 471 104 ns; 5e6 ns: 152 * 32768 = 4 980 736 ns."""
    hist = Histogram(1000)  # 1 ms
    for ns in (10_000, 20_000, 5_000_000, 7_500_000):
        hist.add_ns(ns)
    assert hist.percentile_us(50) == 20.0  # rank 1.5 -> the second value
    assert hist.percentile_us(70) == 4980.736  # rank 2.1 -> 5 ms, its bin's lower edge
    assert hist.percentile_us(99) == 4980.736  # rank 2.97 -> still the third value
    assert hist.percentile_us(100) == 7471.104  # rank 3 -> 7.5 ms
    assert hist.max_ns == 7_500_000 and hist.min_ns == 10_000
    assert hist.count_above_us(19) == 3
    assert hist.count_above_us(4000) == 2
    assert hist.count_above_us(5000) == 1  # 5 ms shares the limit's bin: not counted
    assert hist.count_above_us(8000) == 0


def test_a_stall_of_an_hour_is_resolved_and_beyond_the_top_is_the_max():
    hist = Histogram(1000)
    hist.add_s(3600.0)  # 3.6e12 ns, 42 bits: a bin 2**34 ns wide
    assert hist.percentile_us(50) == (3_600_000_000_000 >> 34 << 34) / 1000
    hist = Histogram(1000)
    hist.add_s(1e5)  # past 2**44 ns (4.9 h): the last bin, reported as the exact max
    assert hist.percentile_us(50) == 1e11 and hist.max_ns == 10**14


#: numpy's ``method="lower"`` against the histogram: the value it returns lies in the bin
#: whose lower edge the histogram returns, so it is at most 1 us (under ``range_us``) or
#: 1/128 of itself (beyond) above it.
QS = (0, 1, 10, 25, 50, 75, 90, 99, 99.9, 100)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    values=st.lists(
        st.one_of(
            st.integers(0, 10**12),
            st.integers(0, 2_000_000),  # many near the linear range and its edge
        ),
        min_size=1,
        max_size=400,
    ),
    range_us=st.sampled_from((1, 1000, 100_000)),
)
def test_percentiles_match_numpy_within_the_resolution(values, range_us):
    hist = Histogram(range_us)
    for v in values:
        hist.add_ns(v)
    arr = np.array(values, dtype=np.int64)
    assert hist.n == arr.size and hist.max_ns == arr.max() and hist.min_ns == arr.min()
    for q in QS:
        exact = int(np.percentile(arr, q, method="lower"))
        got_ns = hist.percentile_us(q) * 1000
        width = 1000 if exact < range_us * 1000 else exact / 128
        assert got_ns <= exact * (1 + 1e-12), (q, exact, got_ns)
        assert exact - got_ns < width * (1 + 1e-9), (q, exact, got_ns, width)
    for limit_ns in (0, 999, 1_000_000, 10**9, int(arr[arr.size // 2])):
        above = int((arr > limit_ns).sum())
        got = hist.count_above_us(limit_ns / 1000)
        # a lower bound, short by at most the values within one bin of the limit
        slack = 1000 if limit_ns < range_us * 1000 else limit_ns / 128 + 1
        near = int(((arr > limit_ns) & (arr <= limit_ns + slack)).sum())
        assert above - near <= got <= above, (limit_ns, got, above, near)


def test_merge_adds_counts_and_extremes():
    a, b = Histogram(1000), Histogram(1000)
    for ns in (5_000, 2_000_000):
        a.add_ns(ns)
    b.add_ns(3_000)
    a.merge(b)
    assert (a.n, a.min_ns, a.max_ns) == (3, 3_000, 2_000_000)
    assert a.percentile_us(0) == 3.0 and a.percentile_us(50) == 5.0
    with pytest.raises(ValueError, match="range_us"):
        a.merge(Histogram(10))


def test_folded_gives_deviations_from_a_period():
    """Intervals 9.7, 10.0, 10.3, 10.05 ms around 10 ms: deviations 300, 0, 300, 50 us."""
    hist = Histogram(200_000)
    for s in (0.0097, 0.0100, 0.0103, 0.01005):
        hist.add_s(s)
    dev = hist.folded(10_000)
    assert dev.n == 4
    assert dev.percentile_us(0) == 0.0 and dev.percentile_us(50) == 50.0
    assert dev.percentile_us(100) == 300.0 and dev.max_ns == 300_000


def test_folded_beyond_the_linear_range():
    """A 10 ms period in a 1 ms linear range: 10.5 ms sits in a bin 2**16 ns wide from
    (10.5e6 >> 16) << 16 = 10 485 760 ns, so its deviation is 485.760 us (to that bin)."""
    hist = Histogram(1000)
    for ns in (10_000_000, 10_500_000):
        hist.add_ns(ns)
    dev = hist.folded(10_000)
    assert dev.percentile_us(100) == 485.0  # 485 760 ns: 1 us bins again after folding
    assert dev.max_ns == 500_000 and dev.min_ns == 0


def test_empty_and_negative():
    hist = Histogram(10)
    assert math.isnan(hist.percentile_us(50))
    assert hist.summary() == {"p50": None, "p99": None, "max": None, "n": 0}
    hist.add_ns(-5)  # clock skew: counted as 0, never a crash
    assert hist.summary() == {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 1}
    with pytest.raises(ValueError, match="range_us"):
        Histogram(0)
