"""``hilbench replay LOG``: the recorded inputs of a run into the ECU, in virtual time, and
the diff of what the ECU sends now against what it sent then (see ``hilbench.replay``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..outputs import claim
from ..settings import LOG_FORMATS, Scenario
from . import COMMANDS
from .options import (
    ALL_GROUPS,
    DEFAULT_OUT,
    NO_LOG,
    add_scenario_options,
    scenario_from_args,
    scenario_inputs,
    show_scenario,
    without,
)

__all__ = ["add_subparser"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay",
        help=COMMANDS["replay"],
        description="Software-in-the-loop: send the frames of LOG the ECU receives (TankLevel, "
        "PumpSpeed, LevelSetpoint) at their recorded times into the ECU, built from the same "
        "options as `hilbench run` builds it, in virtual time; record the inputs and what the "
        "ECU sends to OUT/replay.FORMAT (LOG's format); print the diff of the ECU's messages "
        "against LOG. Exit status 0: the ECU sent the same frames at the same times, 1: it "
        "did not, 2: bad input. Give the options the run was made with (the plant and "
        "tester options are accepted and unused: the log is the plant and the tester).",
    )
    p.add_argument(
        "log",
        type=Path,
        metavar="LOG",
        help="the recorded run (candump -L text, or any format python-can reads)",
    )
    add_scenario_options(p, base=Scenario(), faults=False, groups=without(ALL_GROUPS, NO_LOG))
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="DIR",
        help=f"where replay.FORMAT goes (default ./{DEFAULT_OUT})",
    )
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=None,
        metavar="FORMAT",
        help=f"the replay log's format, one of {', '.join(LOG_FORMATS)} (default: LOG's own, "
        "by its suffix; candump -L text, log, for any other)",
    )
    p.set_defaults(func=_main, attach=False)


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..diff import diff_logs
    from ..recorder import log_format
    from ..replay import ecu_messages, replay
    from ..scenario import scenario_database

    scenario = scenario_from_args(args, groups=without(ALL_GROUPS, NO_LOG))
    if args.show_scenario:
        return show_scenario(scenario, "replay")
    own = args.log.suffix.lower().removeprefix(".")
    fmt = args.log_format or (own if own in LOG_FORMATS else "log")
    out_log = args.out / f"replay.{fmt}"
    log_format(out_log, "--log-format")  # MF4 without asammdf: one line, before the replay
    claim(
        args.out, {"the replay log": out_log}, {"LOG": args.log, **scenario_inputs(args, scenario)}
    )
    db = scenario_database(scenario)
    result = replay(args.log, scenario, out_log)
    report = diff_logs(args.log, result.log, db, names=ecu_messages(db))
    print(
        f"hilbench replay: {result.inputs} recorded frames into the ECU "
        f"({scenario.label}, period {result.ecu.period_s * 1e3:g} ms) from t = "
        f"{result.start_s:.6f} s up to t = {result.end_s:.6f} s; log: {result.log}"
    )
    if result.note:
        print(f"  note: {result.note}")
    print(report.text())
    return 0 if report.same else 1
