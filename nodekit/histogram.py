"""Durations in fixed memory, resolved over their whole range, with the exact extremes beside.

A real-time run may last hours; its timing figures (lateness, period jitter, latency) must
not cost memory per sample, and a run that stalls for seconds must still have a p99 that is
a measurement, not "beyond the range". Every duration goes into one bin:

- below ``range_us``: 1 us bins (bin k holds [k, k + 1) us);
- from ``range_us`` up: logarithmic bins, 128 to each doubling, so no bin is wider than
  1/128 (0.78 %) of the values in it, up to 2**44 ns (4.9 h); longer ones share a last bin.

Bin edges are whole nanoseconds found with integer arithmetic (``int.bit_length`` and a
shift), so adding a value costs a few integer operations and no float. The largest and the
smallest values are kept exactly.

Percentiles follow the rank convention (the ``q/100 * (n - 1)``-th value counted from zero),
numpy's ``percentile(..., method="lower")``, and return the lower edge of the bin that holds
that value: at most 1 us below it under ``range_us``, at most 1/128 of it beyond. Past the
last bin's edge (2**44 ns) the percentile is the exact max.
"""

from __future__ import annotations

import math

__all__ = ["Histogram"]

_SUB_BITS = 7  #: 2**7 = 128 log bins per doubling: relative width <= 1/128
_TOP_BITS = 44  #: log bins up to 2**44 ns (about 4.9 hours); longer: the last bin


def _key(ns: int) -> int:
    """A value's position among all log bins (monotonic in ``ns``; ``ns >= 2**_SUB_BITS``)."""
    e = ns.bit_length()
    return (e << _SUB_BITS) + (ns >> (e - _SUB_BITS - 1))


def _key_edge(key: int) -> int:
    """The lower edge (ns) of the log bin ``key``: the inverse of ``_key``."""
    # key = e * 128 + m with m = ns >> (e - 8) in [128, 256): divmod gives e + 1, m - 128
    e_plus_1, m = divmod(key, 1 << _SUB_BITS)
    return ((1 << _SUB_BITS) + m) << (e_plus_1 - _SUB_BITS - 2)


class Histogram:
    """Durations in nanoseconds: 1 us bins below ``range_us``, bins of at most 1/128 of
    their values (0.78 %) above it, up to 2**44 ns."""

    def __init__(self, range_us: int = 1000) -> None:
        if range_us < 1:
            raise ValueError(f"range_us must be at least 1, got {range_us!r}")
        self.range_us = range_us
        self._linear_ns = range_us * 1000
        first = _key(self._linear_ns)
        last = _key((1 << _TOP_BITS) - 1)
        #: index of a log-binned value: ``_offset + _key(ns)``
        self._offset = range_us - first
        self._top_ns = 1 << _TOP_BITS
        #: range_us linear bins, the log bins, and one for everything from 2**44 ns
        self.counts = [0] * (range_us + last - first + 2)
        self.n = 0
        self.max_ns = 0
        self.min_ns = 0  #: exact, like ``max_ns`` (0 while empty)

    def _index(self, ns: int) -> int:
        if ns < self._linear_ns:
            return ns // 1000
        if ns >= self._top_ns:
            return len(self.counts) - 1
        e = ns.bit_length()
        return self._offset + (e << _SUB_BITS) + (ns >> (e - _SUB_BITS - 1))

    def _edge_ns(self, index: int) -> int:
        """The lower edge of bin ``index`` in ns."""
        if index < self.range_us:
            return index * 1000
        if index == len(self.counts) - 1:
            return self._top_ns
        # the first log bin may start below range_us; its values do not
        return max(_key_edge(index - self._offset), self._linear_ns)

    def add_ns(self, ns: int) -> None:
        """Count one duration; a negative one (clock skew) counts as 0."""
        if ns < 0:
            ns = 0
        if ns > self.max_ns:
            self.max_ns = ns
        if ns < self.min_ns or not self.n:
            self.min_ns = ns
        self.n += 1
        if ns < self._linear_ns:
            self.counts[ns // 1000] += 1
        elif ns < self._top_ns:
            e = ns.bit_length()
            self.counts[self._offset + (e << _SUB_BITS) + (ns >> (e - _SUB_BITS - 1))] += 1
        else:
            self.counts[-1] += 1

    def add_s(self, seconds: float) -> None:
        self.add_ns(round(seconds * 1e9))

    def percentile_us(self, q: float) -> float:
        """The ``q``-th percentile (0-100) in us, the lower edge of its bin; NaN if empty."""
        if not self.n:
            return math.nan
        rank = q / 100.0 * (self.n - 1)
        seen = 0
        last = len(self.counts) - 1
        for i, count in enumerate(self.counts):
            seen += count
            if seen > rank:
                return (self._edge_ns(i) if i < last else self.max_ns) / 1000.0
        return self.max_ns / 1000.0

    def count_above_us(self, limit_us: float) -> int:
        """How many durations were longer than ``limit_us``, to the bin: those in the bin
        holding the limit are not counted, so the true count lies between this and this
        plus that bin's count (``count_above_us`` is exact when the limit is a bin edge
        less 1 ns, e.g. a whole number of us below ``range_us``)."""
        if limit_us < 0:
            return self.n
        return sum(self.counts[self._index(math.floor(limit_us * 1000)) + 1 :])

    def merge(self, other: Histogram) -> None:
        """Add ``other``'s counts and extremes to this one (same ``range_us``)."""
        if other.range_us != self.range_us:
            raise ValueError(f"cannot merge range_us {other.range_us} into {self.range_us}")
        if not other.n:
            return
        self.counts = [a + b for a, b in zip(self.counts, other.counts)]
        self.min_ns = other.min_ns if not self.n else min(self.min_ns, other.min_ns)
        self.max_ns = max(self.max_ns, other.max_ns)
        self.n += other.n

    def folded(self, centre_us: int) -> Histogram:
        """The histogram of ``|x - centre_us|``: deviations from a nominal value (a period).

        Each bin's count goes to the deviation of its lower edge, so a deviation is
        resolved as ``x`` was (1 us below ``range_us``, 1/128 of ``x`` above it); the
        extremes of the deviation are exact, from the exact extremes of ``x``."""
        out = Histogram(self.range_us)
        c_ns = centre_us * 1000
        last = len(self.counts) - 1
        for i, count in enumerate(self.counts):
            if count:
                edge = self._edge_ns(i) if i < last else self.max_ns
                out.counts[out._index(abs(edge - c_ns))] += count
        out.n = self.n
        if self.n:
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
