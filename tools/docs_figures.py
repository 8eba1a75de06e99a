"""Rebuild every generated table and figure the docs include (``make docs-figures``).

    .venv/bin/python tools/docs_figures.py [--only NAME ...]

Each entry of ``FIGURES`` is a script of ``tools/`` run as a user runs it; its standard
output (a Markdown table) goes to ``docs/generated/NAME.md`` under a line that says which
command wrote it, when, on what machine and with which versions, and any PNG it writes
into ``docs/`` gets the same provenance in its text chunks (``Source``, ``Creation Time``,
``Comment``: ``identify -verbose`` or any PNG reader shows them). Nothing here is a test:
the figures are measurements and simulations, written down with where they came from.
"""

from __future__ import annotations

import argparse
import datetime
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
OUT = DOCS / "generated"

#: name -> (the tool's arguments, PNGs it writes under docs/, what the table is, whether
#: its output is Markdown already: otherwise it is included as a block of text).
FIGURES: dict[str, tuple[list[str], list[str], str, bool]] = {
    "worked_example": (
        ["tools/worked_example.py", "--out", "docs"],
        ["worked_example.png"],
        "PID 12/15/3 five ways, virtual time (exact and repeatable)",
        True,
    ),
    "predict_compare": (
        ["tools/predict_compare.py"],
        [],
        "the analytic prediction against the bench, virtual time",
        False,
    ),
    "fault_matrix": (
        ["tools/fault_matrix.py"],
        [],
        "the paper's controllers under every fault, virtual time",
        True,
    ),
    "benchmark": (
        ["tools/benchmark.py", "--quick"],
        [],
        "virtual-time speed, one repetition: a measurement of this machine at this time",
        False,
    ),
}


def provenance(command: list[str]) -> str:
    """One line: the command, the date, the machine (with its load) and the versions."""
    from benchmark import cpu_model  # tools/benchmark.py, beside this script

    from hilbench.report import machine, versions

    m = dict(machine())
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    libs = ", ".join(f"{k} {v}" for k, v in versions())
    return (
        f"Written by `python {' '.join(command)}` on {when}; machine: {m['platform']}, "
        f"{cpu_model()}, {m['cores']} cores, load average {load:.1f}; {libs}."
    )


def stamp_png(path: Path, command: list[str], source: str) -> None:
    """Put the command and ``source`` into the PNG's text chunks (Pillow: matplotlib's)."""
    from PIL import Image, PngImagePlugin

    with Image.open(path) as img:
        img.load()
        info = PngImagePlugin.PngInfo()
        info.add_text("Source", "python " + " ".join(command))
        info.add_text("Creation Time", datetime.datetime.now(datetime.UTC).isoformat())
        info.add_text("Comment", source)
        img.save(path, pnginfo=info)


def build(name: str) -> Path:
    command, pngs, what, markdown = FIGURES[name]
    done = subprocess.run(
        [sys.executable, *command], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)}: exit status {done.returncode}\n{done.stderr}")
    line = provenance(command)
    table = "\n".join(t for t in done.stdout.rstrip().splitlines() if not t.startswith("plot: "))
    if not markdown:
        table = f"```text\n{table}\n```"
    OUT.mkdir(exist_ok=True)
    target = OUT / f"{name}.md"
    target.write_text(f"{table}\n\n*{what[:1].upper() + what[1:]}. {line}*\n")
    for png in pngs:
        stamp_png(DOCS / png, command, line)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(FIGURES), help="just these")
    names = parser.parse_args(argv).only or list(FIGURES)
    for name in names:
        print(f"{name}: {build(name).relative_to(ROOT)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
