"""``hilbench diff A.log B.log``: two runs compared signal by signal (see ``hilbench.diff``);
exit status as diff(1)'s: 0 the same, 1 different, 2 trouble."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from nodekit.oneline import parse_number

from . import COMMANDS

__all__ = ["add_subparser"]


def _tolerance(text: str) -> float:
    return parse_number(text, float, "a number", lambda v: v >= 0, "0 or more")


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "diff",
        help=COMMANDS["diff"],
        description="Compare two runs' logs: the frames of each message paired in order; per "
        "signal the first divergence (A's time), the largest deviation and when; per message "
        "the frame counts and the largest timing difference; the frames that did not decode; "
        "a verdict. Exit status 0: the same, 1: different, 2: trouble (a bad log or option).",
    )
    p.add_argument("a", type=Path, metavar="A.log", help="the reference log")
    p.add_argument("b", type=Path, metavar="B.log", help="the log compared with it")
    p.add_argument(
        "--dbc", default=None, metavar="FILE", help="DBC file (default: the bench's dbc/pump.dbc)"
    )
    p.add_argument(
        "--tolerance",
        type=_tolerance,
        default=0.0,
        metavar="X",
        help="values differing by at most X are the same (default 0: exact)",
    )
    p.add_argument(
        "--time-tolerance",
        type=_tolerance,
        default=0.0,
        metavar="SECONDS",
        help="paired frames at most this far apart in time are on time (default 0)",
    )
    p.add_argument(
        "--align-start",
        action="store_true",
        help="count each log's times from its own first frame: a run logged on the wall "
        "clock (a candump capture, --log-start) against one in virtual time",
    )
    p.add_argument(
        "--name",
        action="append",
        default=None,
        metavar="MESSAGE",
        help="compare only this message (repeatable; default: every message of the "
        "DBC either log holds)",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    # Here, not at the top: they bring cantools and numpy, which `hilbench diff --help`
    # does not need (hilbench/commands/__init__.py).
    from ..dbc import load_dbc
    from ..diff import diff_logs

    report = diff_logs(
        args.a,
        args.b,
        load_dbc(args.dbc),
        tolerance=args.tolerance,
        time_tolerance_s=args.time_tolerance,
        names=args.name,
        align_start=args.align_start,
    )
    print(report.text())
    return 0 if report.same else 1
