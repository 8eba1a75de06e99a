"""Cost of a duration histogram: ``nodekit.Histogram`` against ``hdrhistogram`` (PyPI).

Run from the project root::

    .venv/bin/python tools/histogram_benchmark.py            # 200 000 adds, 5 repeats
    .venv/bin/python tools/histogram_benchmark.py --adds 50000

Both are set up for the same job: lateness in ns from 1 ns to 1000 s (1e12 ns) at 1 %
relative resolution or better (ours: 1 us bins to 1 ms, then 1/128 = 0.78 %; HDR: 2
significant digits, 1 % or better). Per histogram it prints the ns per add (the best of
``--repeats`` runs of ``--adds`` values, most of them 20-300 us with a tail to seconds, the
way a real-time runner's lateness looks), the ms of one p99 query, and the memory one
histogram takes (``tracemalloc``, after the adds). ``hdrhistogram`` is not a dependency of
the project: without it only ours is measured (``pip install hdrhistogram`` to compare).

A benchmark, not a test: the figures are one machine's, printed with the machine's line.
"""

from __future__ import annotations

import gc
import os
import platform
import random
import sys
import time
import tracemalloc
from collections.abc import Callable, Sequence
from typing import Any

from benchmark import cpu_model  # tools/benchmark.py, beside this script

from nodekit import Histogram
from nodekit.cli import OneLineParser, positive_int

TOP_NS = 10**12  #: 1000 s


def lateness_values(n: int, seed: int = 1) -> list[int]:
    """``n`` lateness values in ns: mostly 20-300 us, 1 % to 10 ms, 0.1 % to 1000 s."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        u = rng.random()
        if u < 0.989:
            out.append(int(rng.lognormvariate(11.3, 0.5)))  # about 80 us median
        elif u < 0.999:
            out.append(rng.randrange(300_000, 10_000_000))
        else:
            out.append(rng.randrange(10_000_000, TOP_NS))
    return out


def ours() -> tuple[Any, Callable[[int], None], Callable[[], float]]:
    h = Histogram(1000)
    return h, h.add_ns, lambda: h.percentile_us(99)


def hdr() -> tuple[Any, Callable[[int], None], Callable[[], float]] | None:
    try:
        from hdrh.histogram import HdrHistogram
    except ImportError:
        return None
    h = HdrHistogram(1, TOP_NS, 2)
    return h, h.record_value, lambda: h.get_value_at_percentile(99) / 1000.0


def measure(make: Callable[[], Any], values: Sequence[int], repeats: int) -> dict[str, float]:
    best = float("inf")
    for _ in range(repeats):
        _, add, _ = make()
        gc.disable()
        t0 = time.perf_counter_ns()
        for v in values:
            add(v)
        best = min(best, (time.perf_counter_ns() - t0) / len(values))
        gc.enable()
    tracemalloc.start()
    h, add, p99 = make()
    for v in values:
        add(v)
    memory = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    t0 = time.perf_counter_ns()
    value = p99()
    query_ms = (time.perf_counter_ns() - t0) / 1e6
    return {"ns_per_add": best, "p99_query_ms": query_ms, "memory_kib": memory / 1024, "p99": value}


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(
        prog="histogram_benchmark",
        description="ns per add, p99 query time and memory of nodekit.Histogram and "
        "hdrhistogram (if installed) on the same lateness values",
    )
    parser.add_argument("--adds", type=positive_int, default=200_000, metavar="N")
    parser.add_argument("--repeats", type=positive_int, default=5, metavar="N")
    args = parser.parse_args(argv)
    values = lateness_values(args.adds)
    exact = sorted(values)[int(0.99 * (len(values) - 1))] / 1000.0
    rows = [("nodekit.Histogram(1000)", ours)]
    if hdr() is not None:
        rows.append(("hdrhistogram, 2 digits", hdr))  # type: ignore[arg-type]
    print(f"{args.adds} adds, best of {args.repeats}; exact p99 {exact:.1f} us")
    print("| histogram | ns per add | p99 query ms | memory KiB | p99 us |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, make in rows:
        m = measure(make, values, args.repeats)
        print(
            f"| {name} | {m['ns_per_add']:.0f} | {m['p99_query_ms']:.2f} | "
            f"{m['memory_kib']:.0f} | {m['p99']:.1f} |"
        )
    if len(rows) == 1:
        print("hdrhistogram not installed: only ours measured (pip install hdrhistogram)")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"machine: {cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"load average (1 min) {load:.2f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
