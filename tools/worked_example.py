"""The docs' worked example: the paper's PID 12/15/3 behind a CAN bus, six ways.

    .venv/bin/python tools/worked_example.py [--out DIR]

The cases are ``hilbench.worked_example``'s (``hilbench report`` shows the same table and
plot for a paper run's own scenario), here from the ``hilbench paper`` defaults (the paper
preset: sensors and ECU every 1 ms, the control task at the sampling instant), run in
virtual time: the continuous reference, then ``hilbench paper`` with each case's options.

Prints a Markdown table (bench figures, the analytic prediction where the loop is linear,
or why not, and the verdict against the paper's criteria) and writes
``DIR/worked_example.png`` (bench solid, prediction dashed). Not a test: a measurement.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from hilbench.cli import build_parser
from hilbench.commands.options import scenario_from_args
from hilbench.outputs import write_atomic
from hilbench.worked_example import worked_example, worked_example_png


def _f(value: float, digits: int) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("hilbench-out"))
    out = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    base = scenario_from_args(build_parser().parse_args(["paper"]), preset="paper")
    print(
        "| case | command | rise s | settling s | overshoot % | steady state | prediction "
        "(overshoot %) | paper's criteria |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | --- | --- |")
    rows = worked_example(base)
    for r in rows:
        line = "-" if r.options is None else f"`hilbench paper {r.options}`".replace(" `", "`")
        pred = f"{r.prediction.overshoot_pct:.2f}" if r.prediction else f"none: {r.why_not}"
        verdict = "met" if not r.failed else "fails " + ", ".join(r.failed)
        b = r.metrics
        print(
            f"| {r.label} | {line} | {_f(b.rise_time_s, 3)} | {_f(b.settling_time_s, 3)} | "
            f"{_f(b.overshoot_pct, 2)} | {_f(b.steady_state, 3)} | {pred} | {verdict} |"
        )
    png = write_atomic(out / "worked_example.png", worked_example_png(rows))
    print(f"\nplot: {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
