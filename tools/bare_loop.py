"""The machine's own floor: a bare Python loop waking at absolute deadlines, as a process.

Run from the project root (``tools/timing.py`` starts it beside every run)::

    .venv/bin/python tools/bare_loop.py PERIOD_S DURATION_S

Deadlines are ``t0 + k * period`` on ``time.monotonic_ns`` (``t0``: the next whole
wall-clock second, the grid the bench's runners start on), each waited for with a plain
``time.sleep(deadline - now)``; the loop does nothing but record how late it woke, in the
same histogram the runners use (``nodekit.Histogram``). A deadline passed before the loop
got to it is skipped, as a node skips a missed cycle, and counted in ``late_steps`` (a
whole period or more late). It stops after ``DURATION_S`` or at SIGTERM (at its next
deadline), whichever comes first. It prints two JSON lines: ``{"started": true}`` once it
is ready (its SIGTERM handler in place), for the caller to wait on, and at the end
``steps``, ``late_steps``, ``lateness_us`` (p50, p99, max), ``period_s``, ``duration_s``
(the time it ran).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from collections.abc import Sequence

from nodekit.cli import OneLineParser, positive_seconds
from nodekit.histogram import Histogram

_stopping = False


def _stop(signum: int, frame: object) -> None:
    global _stopping
    _stopping = True


def run(period_s: float, duration_s: float) -> dict[str, object]:
    lateness = Histogram(1000)  # as TimingStats: 1 us bins to 1 ms, log bins beyond
    period_ns = round(period_s * 1e9)
    wall = time.time()
    t0 = time.monotonic_ns() + round((math.ceil(wall) - wall) * 1e9)
    end = t0 + round(duration_s * 1e9)
    late_steps = 0
    k = 0
    while (deadline := t0 + k * period_ns) <= end and not _stopping:
        now = time.monotonic_ns()
        if deadline > now:
            time.sleep((deadline - now) * 1e-9)
            now = time.monotonic_ns()
        lateness.add_ns(now - deadline)
        k += 1
        if t0 + k * period_ns <= now:  # a period or more late: skip what has passed
            late_steps += 1
            k = (now - t0) // period_ns + 1
    return {
        "period_s": period_s,
        "duration_s": max(time.monotonic_ns() - t0, 0) * 1e-9,
        "steps": lateness.n,
        "late_steps": late_steps,
        "lateness_us": lateness.summary(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(
        prog="bare_loop",
        description="a Python loop sleeping to absolute deadlines; its lateness as JSON",
    )
    parser.add_argument("period_s", type=positive_seconds, metavar="PERIOD_S")
    parser.add_argument("duration_s", type=positive_seconds, metavar="DURATION_S")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _stop)
    print(json.dumps({"started": True}), flush=True)
    print(json.dumps(run(args.period_s, args.duration_s)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
