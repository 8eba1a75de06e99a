"""``hilbench fault-matrix``: the paper's five controllers under every fault (see
``hilbench.fault_matrix``), as a Markdown table and, with ``--json``, the cells that
``hilbench report --fault-matrix`` shows."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from . import COMMANDS

__all__ = ["add_subparser"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fault-matrix",
        help=COMMANDS["fault-matrix"],
        description="Run each of the paper's closed-loop controllers under every fault of the "
        "matrix (lost, corrupted, frozen and silent level frames, a lost or out-of-range "
        "setpoint, high-high, the ECU's own output lost or corrupted) in virtual time, and "
        "measure from each run's log when the ECU reacted and recovered, against the "
        "deadlines of the ECU the run builds. Prints the table (one row per fault); with "
        "--json, writes every cell for hilbench report --fault-matrix. Exit status 0: every "
        "cell passed; 1: a cell missed its deadline or the tank overflowed.",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write every cell (controller x fault: verdict, what the ECU did, the "
        "times) as JSON, for hilbench report --fault-matrix",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from ..fault_matrix import markdown_table, run_matrix, write_matrix_json

    json_path: Path | None = args.json
    cells = run_matrix()
    if json_path is not None:
        write_matrix_json(cells, json_path)
    print(markdown_table(cells))
    failed = [c for c in cells if c.verdict == "fail"]
    for c in failed:
        print(f"(!) {c.case.key} / {c.controller}: {c.did()}")
    print(
        f"hilbench fault-matrix: {len(cells)} cells, {len(failed)} failed"
        + (f"   json: {json_path}" if json_path is not None else "")
    )
    return 1 if failed else 0
