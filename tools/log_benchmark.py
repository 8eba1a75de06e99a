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

Memory (``--rss``): each log command run once as its own process under ``/usr/bin/time
-v`` on ``--log`` (e.g. a million-frame log: ``hilbench run --ecu-period 0.001 --ecu-phase
0 --duration 303``), its peak resident set size and wall time, start-up included::

    .venv/bin/python tools/log_benchmark.py --rss --log big.log
    .venv/bin/python tools/log_benchmark.py --rss --log big.log --hilbench OTHER/bin/hilbench

(``--hilbench``: another installation's command, to measure another version the same way.)
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import subprocess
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


def _rss(hilbench: str, log: Path) -> int:
    """Each log command under ``/usr/bin/time -v``: peak RSS, wall time, frames/s."""
    frames = sum(1 for _ in log.open("rb")) if log.suffix == ".log" else None
    with tempfile.TemporaryDirectory() as tmp:
        commands = {
            "metrics": ["metrics", str(log)],
            "dump": ["dump", str(log)],
            "diff": ["diff", str(log), str(log)],
            "replay": [
                "replay",
                str(log),
                "--ecu-period",
                "0.001",
                "--ecu-phase",
                "0",
                "--out",
                tmp,
            ],
        }
        print(f"log: {log} ({log.stat().st_size / 1e6:.1f} MB, {frames} lines); {hilbench}")
        for name, argv in commands.items():
            with open(os.devnull, "w") as null:
                done = subprocess.run(
                    ["/usr/bin/time", "-v", hilbench, *argv],
                    stdout=null,
                    stderr=subprocess.PIPE,
                    text=True,
                    check=False,
                )
            rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr)
            wall = re.search(
                r"Elapsed \(wall clock\) time .*: (?:(\d+):)?(\d+):([\d.]+)", done.stderr
            )
            if rss is None or wall is None:
                print(f"  {name}: no figures (exit {done.returncode})\n{done.stderr}")
                continue
            h, m, sec = wall.groups()
            seconds = int(h or 0) * 3600 + int(m) * 60 + float(sec)
            rate = f"{frames / seconds / 1e3:6.1f}k frames/s" if frames else ""
            print(
                f"  {name:8} exit {done.returncode}  peak RSS {int(rss.group(1)) / 1024:7.1f} MB"
                f"  wall {seconds:7.2f} s  {rate}"
            )
    return 0


def main_(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="seconds after the step")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--rss", action="store_true", help="peak memory of each command on --log")
    p.add_argument("--log", type=Path, default=None, help="the log for --rss")
    p.add_argument("--hilbench", default=str(Path(sys.executable).parent / "hilbench"))
    args = p.parse_args(argv)
    if args.rss:
        if args.log is None or not args.log.is_file():
            p.error(f"--rss needs --log FILE, an existing log (got {args.log})")
        return _rss(args.hilbench, args.log)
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
