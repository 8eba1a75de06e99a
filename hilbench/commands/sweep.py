"""``hilbench sweep SCENARIO.toml``: a grid of settings for a set of controllers, in parallel.

The file format is in ``hilbench.sweep``; rows stream to ``OUT/sweep.csv`` and
``OUT/sweep.jsonl``, a summary goes to ``OUT/sweep.json``, plots to ``OUT/sweep-*.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from ..bounds import bytes_text, frames_text
from ..errors import ConfigError
from ..outputs import check_outside, claim
from . import COMMANDS
from .options import DEFAULT_OUT, add_jobs_option

if TYPE_CHECKING:
    from ..sweep import SweepSize, SweepSpec, SweepSummary

__all__ = ["ProgressBar", "add_subparser"]


#: A sweep past any of these asks before it starts (``--yes`` answers; without a terminal
#: it is refused): 10,000 runs of a second each are hours on a laptop; 100 million frames
#: are about half an hour of one core at the measured 75,000 frames/s (README,
#: *Performance*); 1 GB of logs is a disk's business, not a typo's.
CONFIRM_RUNS = 10_000
CONFIRM_FRAMES = 100e6
CONFIRM_LOG_BYTES = 1e9


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sweep",
        help=COMMANDS["sweep"],
        description="Run a grid of bench settings ([grid] in SCENARIO.toml) for each controller "
        "([[controller]], default the paper's five), in virtual time, in parallel; one row per "
        "run in OUT/sweep.csv and OUT/sweep.jsonl, plots of each metric against each swept "
        "setting with the paper's criteria, and pass/fail maps for pairs of settings.",
    )
    p.add_argument("file", type=Path, metavar="SCENARIO.toml", help="the sweep file")
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="DIR",
        help=f"where the rows, summary and plots go (default ./{DEFAULT_OUT})",
    )
    add_jobs_option(p, what="runs")
    p.add_argument(
        "--logs",
        action="store_true",
        help="keep every run's log under DIR/runs/, in the format the file's [base] "
        "log.format names (default: candump .log; not kept without --logs)",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help=f"run a sweep past the size that asks first (more than {CONFIRM_RUNS:,} runs, "
        f"{CONFIRM_FRAMES / 1e6:g} million frames, or with --logs "
        f"{CONFIRM_LOG_BYTES / 1e9:g} GB of logs) without asking",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_main)


class ProgressBar:
    """A one-line progress bar with the rate and the time left, redrawn at most ten times a
    second (a sweep of thousands of 50 ms runs would otherwise spend its time drawing).
    Twenty lines instead of a dependency (tqdm) for what a sweep needs."""

    def __init__(self, stream: TextIO, width: int = 30) -> None:
        self.stream, self.width = stream, width
        self._t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        elapsed = now - self._t0
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else 0.0
        fill = round(self.width * done / total) if total else self.width
        self.stream.write(
            f"\r[{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} "
            f"{rate:.1f} runs/s, {left:.0f} s left "
        )
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


def summary_text(spec: SweepSpec, summary: SweepSummary, jobs: int) -> str:
    """The end-of-sweep screen: counts per controller, wall time, rate, where things are."""
    head = (
        f"hilbench sweep: {spec.source}: {summary.runs} runs ({len(spec.controllers)} "
        f"controllers x {spec.points} settings), {jobs} worker{'s' if jobs > 1 else ''}"
    )
    lines = [head]
    width = max(12, *(len(c.name) for c in spec.controllers))
    lines.append(f"  {'controller':{width}}  {'runs':>6}  {'pass':>6}  {'fail':>6}")
    for c in spec.controllers:
        ran, ok = summary.ran[c.name], summary.passed[c.name]
        lines.append(f"  {c.name:{width}}  {ran:6d}  {ok:6d}  {ran - ok:6d}")
    lines.append(
        f"  errors (runs that raised): {summary.errors}; paper's criteria: settling "
        "< 2 s, overshoot < 5 %, steady-state error < 1 %"
    )
    lines.append(f"  wall {summary.wall_s:.1f} s, {summary.runs_per_s:.1f} runs/s")
    where = f"  rows: {summary.csv}, {summary.jsonl}   summary: {summary.json}"
    if summary.plots:
        where += f"   plots: {len(summary.plots)} PNGs in {summary.json.parent}"
    lines.append(where)
    return "\n".join(lines)


def size_line(spec: SweepSpec, size: SweepSize, logs: bool) -> str:
    """What the sweep is about to make: runs, frames, logs."""
    logs_size = bytes_text(size.log_bytes)
    kept = f"about {logs_size} under OUT/runs" if logs else f"not kept (--logs: {logs_size})"
    return (
        f"hilbench sweep: {spec.source}: {size.runs:,} runs to make, "
        f"{frames_text(size.frames)} in all; logs {kept}"
    )


def _confirm(spec: SweepSpec, size: SweepSize, args: argparse.Namespace) -> None:
    """Past ``CONFIRM_*``: ask on a terminal; refuse (a ``ConfigError``) without one."""
    why = [
        what
        for what, over in (
            (f"more than {CONFIRM_RUNS:,} runs", size.runs > CONFIRM_RUNS),
            (f"more than {CONFIRM_FRAMES / 1e6:g} million frames", size.frames > CONFIRM_FRAMES),
            (
                f"more than {CONFIRM_LOG_BYTES / 1e9:g} GB of logs",
                args.logs and size.log_bytes > CONFIRM_LOG_BYTES,
            ),
        )
        if over
    ]
    if not why or args.yes:
        return
    if not sys.stdin.isatty():
        raise ConfigError(
            f"{spec.source}: {size.runs:,} runs, {frames_text(size.frames)}: "
            f"{' and '.join(why)}; give --yes to run it"
        )
    answer = input(f"{' and '.join(why)}: run it? [y/N] ")
    if answer.strip().lower() not in ("y", "yes"):
        raise ConfigError(f"{spec.source}: not run (answered {answer.strip()!r})")


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..pool import process_pool
    from ..predict import predict_metrics
    from ..recorder import log_format
    from ..sweep import (
        load_sweep,
        run_sweep,
        sweep_inputs,
        sweep_size,
    )

    spec = load_sweep(args.file)  # a bad file is one line (ConfigError) before any process
    out: Path = args.out
    inputs = {"SCENARIO.toml": args.file, **sweep_inputs(spec)}
    if args.logs:
        check_outside({"the runs' logs": out / "runs"}, inputs)
        log_format(spec.base_scenario_of_file().log.path(out / "runs", "run"), "log.format")
    size = sweep_size(spec)  # a run over its bounds: one line, before any process
    print(size_line(spec, size, args.logs), flush=True)
    _confirm(spec, size, args)
    claim(
        out,
        {f"OUT/{name}": out / name for name in ("sweep.csv", "sweep.jsonl", "sweep.json")},
        inputs,
    )
    show = not args.quiet and sys.stderr.isatty()
    progress = ProgressBar(sys.stderr) if show else None
    jobs = min(args.jobs, max(1, spec.total))
    if jobs > 1:
        pool = process_pool(jobs)
        try:
            summary = run_sweep(
                spec,
                args.out,
                executor=pool,
                progress=progress,
                logs=args.logs,
                plot=not args.no_plot,
                predictor=predict_metrics,
            )
        finally:
            # After Ctrl-C, the runs under way stop by themselves (hilbench.pool).
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        summary = run_sweep(
            spec,
            args.out,
            progress=progress,
            logs=args.logs,
            plot=not args.no_plot,
            predictor=predict_metrics,
        )
    print(summary_text(spec, summary, jobs))
    return 0
