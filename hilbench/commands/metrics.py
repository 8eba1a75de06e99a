"""``hilbench metrics LOG``: the step metrics and the paper's verdict from a CAN log alone
(``hilbench.logmetrics``; the text is ``hilbench.reporting.log_metrics_report``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from nodekit.cli import parse_number

from ..dbc import load_dbc
from ..logmetrics import LEVEL, SETPOINT, log_metrics, signal_of
from . import COMMANDS
from .options import add_log_arguments

__all__ = ["add_subparser"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "metrics",
        help=COMMANDS["metrics"],
        description="Decode a CAN log (candump -L text .log, or .asc, .blf, .csv, .trc) with "
        "the DBC, find the step on the setpoint (the first LevelSetpoint frame that changes "
        "Setpoint), and print the step metrics of the level on the bus, the paper's verdict, "
        "frames and rates per id, E2E counter gaps, repeats and CRC errors, and every frame "
        "or line that could not be read and every time stamp that is wrong (going backwards, "
        "NaN, inf, negative, long gaps). A log whose time goes backwards or is not a number "
        "gets no figures (the reason and the line are printed; exit status 0).",
    )
    add_log_arguments(p)
    p.add_argument(
        "--signal",
        default=LEVEL,
        metavar="MESSAGE.SIGNAL",
        help=f"the signal to measure (default {LEVEL})",
    )
    p.add_argument(
        "--step-at",
        type=_log_time,
        default=None,
        metavar="T",
        help="measure from T (s, the log's time base) instead of the setpoint step, "
        "e.g. a run JSON's step_time_s when a wire delayed the step frame",
    )
    p.add_argument("--json", action="store_true", help="the same as JSON on stdout")
    p.set_defaults(func=_main)


def _log_time(text: str) -> float:
    return float(parse_number(text, float, "a time in seconds", lambda v: True, "finite"))


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..logs import read_log
    from ..reporting import log_metrics_report

    db = load_dbc(args.dbc)
    message, signal = signal_of(db, args.signal)  # a bad --signal before reading a large log
    log = read_log(args.log, db, signals=[(message.name, signal), SETPOINT])
    result = log_metrics(
        log, db, args.signal, args.step_at, Path(args.dbc).name if args.dbc else "pump.dbc"
    )
    if args.json:
        print(json.dumps(result.to_dict(), indent=2, allow_nan=False))
    else:
        unit = db.get_message_by_name(SETPOINT[0]).get_signal_by_name(SETPOINT[1]).unit or ""
        print(log_metrics_report(result, unit))
    return 0
