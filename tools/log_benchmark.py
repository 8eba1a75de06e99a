"""Benchmark of the log tools: ``read_log``, ``hilbench dump`` and ``hilbench metrics`` on a
log of about 100k frames.

Run from the project root::

    .venv/bin/python tools/log_benchmark.py               # a 30 s run at 1 ms: ~101k frames
    .venv/bin/python tools/log_benchmark.py --duration 5  # a smaller log

The log is the bench's own: ``hilbench run --ecu-period 0.001 --ecu-phase 0`` (the paper's
1 ms; seven messages, most every millisecond). Then, in this process, best of ``--repeat``:
``read_log`` alone (python-can's parser, the DBC decode, the E2E check), ``hilbench dump``
through ``hilbench.cli.main`` with stdout to /dev/null (reading plus formatting and
writing), and ``hilbench metrics``. The CLI's start-up (importing the bench, about 1 s on a
shared 2-core machine) is not in these figures: add it for a command typed at a shell.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

from hilbench.cli import main
from hilbench.dbc import load_dbc
from hilbench.logs import read_log


def _best(repeat: int, fn) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main_(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="seconds after the step")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
            assert (
                main(
                    [
                        "run",
                        "--ecu-period",
                        "0.001",
                        "--ecu-phase",
                        "0",
                        "--duration",
                        str(args.duration),
                        "--out",
                        str(out),
                    ]
                )
                == 0
            )
        log = out / "virtual.log"
        db = load_dbc()
        n = read_log(log, db).frame_count
        read_s = _best(args.repeat, lambda: read_log(log, db))

        def cli(*argv: str) -> None:
            with (
                open(os.devnull, "w") as null,
                contextlib.redirect_stdout(null),
                contextlib.redirect_stderr(null),
            ):
                assert main(list(argv)) == 0

        dump_s = _best(args.repeat, lambda: cli("dump", str(log)))
        metrics_s = _best(args.repeat, lambda: cli("metrics", str(log)))
    size = n / 1000
    print(f"log: {n} frames ({args.duration:g} s after the step at 1 ms)")
    for name, s in (
        ("read_log", read_s),
        ("hilbench dump", dump_s),
        ("hilbench metrics", metrics_s),
    ):
        print(
            f"  {name:17} {s:6.2f} s  {1e3 * s / size:6.1f} ms per 1000 frames  "
            f"{n / s / 1e3:6.1f}k frames/s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main_())
