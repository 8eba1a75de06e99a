"""Wall time of the ``bench`` fixture's virtual time: 60 simulated seconds, median of 5.

Run from the project root::

    .venv/bin/python tools/bench_fixture_speed.py            # 60 s, 5 repeats
    .venv/bin/python tools/bench_fixture_speed.py --seconds 10 --repeats 9

Each repeat is what a user's test does (``hilbench.testing.Bench``, the fixture's class):
``start()`` (the paper's PID 12/15/3 at the DBC's cycle times: a 10 ms ECU, 10 ms sensors,
the plant probed every 1 ms), a 1 m setpoint step at t = 0.5 s, ``advance`` to
``0.5 + seconds``, ``metrics()``, ``stop()``; the log is written to a temporary directory.
It prints start, run (advance), metrics and total per repeat, and the median of each. The
tests never time anything: this script is where the fixture's speed is measured.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hilbench.testing import Bench  # noqa: E402 - after the checkout is on the path


def one(directory: Path, seconds: float) -> dict[str, float]:
    """One repeat: the phases' wall times, s."""
    t0 = time.perf_counter()
    bench = Bench(directory)
    bench.start()
    t1 = time.perf_counter()
    bench.advance(0.5)
    bench.set_setpoint(1.0)
    bench.advance(seconds)
    t2 = time.perf_counter()
    m = bench.metrics()
    t3 = time.perf_counter()
    bench.stop()
    t4 = time.perf_counter()
    assert m.steady_state > 0.99, m  # the run did what it should
    return {"start": t1 - t0, "run": t2 - t1, "metrics": t3 - t2, "total": t4 - t0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--seconds", type=float, default=60.0, help="simulated seconds after the step (default 60)"
    )
    parser.add_argument("--repeats", type=int, default=5, help="repeats (default 5)")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            rows.append(one(Path(tmp) / str(i), args.seconds))
            r = rows[-1]
            print(
                f"repeat {i + 1}: start {r['start']:.3f} s, run {r['run']:.3f} s, "
                f"metrics {r['metrics']:.3f} s, total {r['total']:.3f} s"
            )
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(
        f"median of {args.repeats} ({0.5 + args.seconds:g} simulated s): start "
        f"{med['start']:.3f} s, run {med['run']:.3f} s, metrics {med['metrics']:.3f} s, "
        f"total {med['total']:.3f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
