"""Durations in fixed memory: a histogram of 1 us bins with the exact extremes beside it.

A real-time run may last hours; its timing figures (lateness, period jitter, latency) must
not cost memory per sample. Every duration goes into one of ``range_us + 1`` bins (the last
holds everything longer), and the largest value is kept exactly, so p50 and p99 are good to
1 us and the maximum is exact whatever the run's length.

Percentiles follow the rank convention (the smallest value with more than ``q`` % of the
samples at or below it, ``q/100 * (n - 1)`` counted from zero), which for the values the
bins resolve is numpy's ``percentile(..., method="lower")``.
"""

from __future__ import annotations

import math

__all__ = ["Histogram"]


class Histogram:
    """Durations in nanoseconds, counted in 1 us bins (bin k holds [k, k + 1) us)."""

    def __init__(self, range_us: int = 100_000) -> None:
        if range_us < 1:
            raise ValueError(f"range_us must be at least 1, got {range_us!r}")
        self.range_us = range_us
        self.counts = [0] * (range_us + 1)  #: the last bin: longer than ``range_us``
        self.n = 0
        self.max_ns = 0
        self.min_ns = 0  #: exact, like ``max_ns`` (0 while empty)

    def add_ns(self, ns: int) -> None:
        """Count one duration; a negative one (clock skew) counts as 0."""
        ns = max(ns, 0)
        self.max_ns = max(self.max_ns, ns)
        if ns < self.min_ns or not self.n:
            self.min_ns = ns
        self.n += 1
        self.counts[min(ns // 1000, self.range_us)] += 1

    def add_s(self, seconds: float) -> None:
        self.add_ns(round(seconds * 1e9))

    def percentile_us(self, q: float) -> float:
        """The ``q``-th percentile (0-100) in us; NaN if empty; beyond the range: the max."""
        if not self.n:
            return math.nan
        rank = q / 100.0 * (self.n - 1)
        seen = 0
        for us, count in enumerate(self.counts):
            seen += count
            if seen > rank:
                return float(us) if us < self.range_us else self.max_ns / 1000.0
        return self.max_ns / 1000.0

    def count_above_us(self, limit_us: float) -> int:
        """How many durations were longer than ``limit_us`` (to the bin). Beyond the range
        the bins cannot tell: every value there counts if the max is longer (an upper bound)."""
        first = max(math.floor(limit_us) + 1, 0)
        if first <= self.range_us:
            return sum(self.counts[first:])
        return self.counts[-1] if self.max_ns > limit_us * 1000 else 0

    def folded(self, centre_us: int) -> Histogram:
        """The histogram of ``|x - centre_us|``: deviations from a nominal value (a period).

        Values beyond the range stay in the last bin; the extremes of the deviation are
        exact, from the exact extremes of ``x``."""
        out = Histogram(self.range_us)
        for us, count in enumerate(self.counts[:-1]):
            if count:
                out.counts[min(abs(us - centre_us), self.range_us)] += count
        out.counts[-1] += self.counts[-1]
        out.n = self.n
        if self.n:
            c_ns = centre_us * 1000
            out.max_ns = max(abs(self.max_ns - c_ns), abs(self.min_ns - c_ns))
            out.min_ns = (
                0
                if self.min_ns <= c_ns <= self.max_ns
                else min(abs(self.max_ns - c_ns), abs(self.min_ns - c_ns))
            )
        return out

    def summary(self) -> dict[str, float | int | None]:
        """p50, p99, max in us and n; ``None`` where there is no sample (JSON-ready)."""
        if not self.n:
            return {"p50": None, "p99": None, "max": None, "n": 0}
        return {
            "p50": self.percentile_us(50),
            "p99": self.percentile_us(99),
            "max": self.max_ns / 1000.0,
            "n": self.n,
        }
