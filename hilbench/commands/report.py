"""``hilbench report RUN``: a ``hilbench paper`` run as one self-contained HTML page, and
optionally Markdown and JUnit XML (see ``hilbench.report``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..outputs import claim, write_atomic
from . import COMMANDS
from .options import DEFAULT_OUT

__all__ = ["add_subparser"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report",
        help=COMMANDS["report"],
        description="Read a hilbench paper run (its --out folder, or its JSON) and write one "
        "self-contained HTML page: Table I (the paper, the continuous reference, the bench; "
        "each value against the design criteria, the deviations), Figs. 4-9 (the bench's "
        "response from each run's log with the reference on top, the settling band and the "
        "overshoot limit), timing tables from a margin or tune JSON, the run's settings, the "
        "versions and the machine, links to the logs.",
    )
    p.add_argument(
        "run",
        type=Path,
        nargs="?",
        default=Path(DEFAULT_OUT),
        metavar="RUN",
        help=f"the paper run's --out folder (its paper.json) or its JSON (default ./{DEFAULT_OUT})",
    )
    p.add_argument(
        "--html", type=Path, default=None, metavar="FILE", help="the page (default RUN/report.html)"
    )
    p.add_argument(
        "--markdown",
        type=Path,
        default=None,
        metavar="FILE",
        help="also the same as Markdown, its figures as PNG files beside it (FILE-fig4.png ...)",
    )
    p.add_argument(
        "--junit",
        type=Path,
        default=None,
        metavar="FILE",
        help="also the bench's verdicts as JUnit XML (a testcase per run and criterion)",
    )
    for name in ("sweep", "margin", "tune"):
        p.add_argument(
            f"--{name}",
            type=Path,
            default=None,
            metavar="FILE",
            help=f"the JSON of a hilbench {name} run, shown in the report",
        )
    p.add_argument(
        "--fault-matrix",
        type=Path,
        default=None,
        metavar="FILE",
        help="the JSON of hilbench fault-matrix --json: a table of each controller under "
        "each fault (and a JUnit testcase per cell)",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..report import html, junit, load_report, markdown

    report = load_report(
        args.run,
        sweep=args.sweep,
        margin=args.margin,
        tune=args.tune,
        fault_matrix=args.fault_matrix,
    )
    folder = report.json_path.parent
    html_path: Path = args.html or folder / "report.html"
    md: Path | None = args.markdown
    pngs = {}
    worked_png: Path | None = None
    if md is not None:
        from ..report import FIGS

        pngs = {n: md.with_name(f"{md.stem}-fig{n}.png") for n, _, _ in FIGS}
        worked_png = md.with_name(f"{md.stem}-worked-example.png")
    inputs: dict[str, Path | None] = {
        "RUN": report.json_path,
        "--sweep": args.sweep,
        "--margin": args.margin,
        "--tune": args.tune,
        "--fault-matrix": args.fault_matrix,
        **{f"the log of {r['name']}": report.log_of(r) for r in report.runs},
    }
    claim(
        html_path.parent,
        {
            "--html": html_path,
            "--markdown": md,
            "--junit": args.junit,
            **{f"--markdown's Fig. {n}": path for n, path in pngs.items()},
            "--markdown's worked example": worked_png,
        },
        inputs,
        option="--html",
    )
    from ..report import figure_pngs, worked_example_of

    figures = figure_pngs(report)
    worked = worked_example_of(report)
    write_atomic(html_path, html(report, html_path, figures, worked))
    print(f"hilbench report: {html_path}", end="")
    if md is not None and worked_png is not None:
        for number, _, png in figures:
            write_atomic(pngs[number], png)
        written = {n: p for n, p in pngs.items() if n in {f[0] for f in figures}}
        write_atomic(worked_png, worked[1])
        write_atomic(md, markdown(report, md, written, (worked[0], worked_png)))
        print(f"   markdown: {md}", end="")
    if args.junit is not None:
        write_atomic(args.junit, junit(report))
        print(f"   junit: {args.junit}", end="")
    print()
    return 0
