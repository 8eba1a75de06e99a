"""The docs' worked example: the paper's PID 12/15/3 behind a CAN bus, five ways.

    .venv/bin/python tools/worked_example.py [--out DIR]

Each case is a ``hilbench paper`` command line, parsed by hilbench's own parser into the
scenario that command runs for PID 12/15/3 (the paper preset: sensors sample at the ECU
period, the control task at the sampling instant), run in virtual time:

1. ``hilbench paper`` (1 ms, the paper's idealised controller);
2. ``--ecu-period 0.01``;
3. ``--ecu-period 0.01 --latency 0.02``;
4. ``--ecu-period 0.01 --dbc dbc/variants/level_12bit.dbc`` (a 12-bit level sensor);
5. ``--ecu-period 0.01 --supply 0,24`` (a 0-24 V pump supply).

Prints a Markdown table (bench figures, the analytic prediction where the loop is linear,
or why not, and the verdict against the paper's criteria) and writes
``DIR/worked_example.png`` (bench solid, prediction dashed). Not a test: a measurement.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from hilbench.cli import build_parser
from hilbench.commands.options import scenario_from_args
from hilbench.metrics import PAPER_CRITERIA
from hilbench.paper import paper_scenarios
from hilbench.plot import plot_step_responses
from hilbench.predict import predict, prediction_applies
from hilbench.scenario import Scenario, run_scenario

CASES = (
    ("1 ms (paper preset)", "hilbench paper"),
    ("10 ms", "hilbench paper --ecu-period 0.01"),
    ("10 ms + 20 ms latency", "hilbench paper --ecu-period 0.01 --latency 0.02"),
    ("10 ms, 12-bit level", "hilbench paper --ecu-period 0.01 --dbc dbc/variants/level_12bit.dbc"),
    ("10 ms, 0-24 V supply", "hilbench paper --ecu-period 0.01 --supply 0,24"),
)


def case_scenario(line: str) -> Scenario:
    """PID 12/15/3 as the ``hilbench paper`` command ``line`` runs it."""
    args = build_parser().parse_args(line.split()[1:])
    (pid,) = [
        s
        for s in paper_scenarios(scenario_from_args(args, preset="paper"))
        if s.name == "PID 12/15/3"
    ]
    return pid


def _f(value: float, digits: int) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("hilbench-out"))
    out = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    print(
        "| case | command | rise s | settling s | overshoot % | steady state | prediction "
        "(overshoot %) | paper's criteria |"
    )
    print("| --- | --- | ---: | ---: | ---: | ---: | --- | --- |")
    curves = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, line in CASES:
            s = case_scenario(line)
            r = run_scenario(s, Path(tmp) / "run.log")
            why = prediction_applies(s)
            if why is None:
                p = predict(s)
                pred = f"{p.metrics.overshoot_pct:.2f}"
                curves.append((label, r.t, r.level_m, p.level_m[: r.t.size]))
            else:
                pred = f"none: {why}"
                curves.append((label, r.t, r.level_m, None))
            checks = PAPER_CRITERIA.check(r.bench, s.run.setpoint_m)
            failed = [k for k, ok in checks.items() if not ok]
            verdict = "met" if not failed else "fails " + ", ".join(failed)
            b = r.bench
            print(
                f"| {label} | `{line}` | {_f(b.rise_time_s, 3)} | {_f(b.settling_time_s, 3)} | "
                f"{_f(b.overshoot_pct, 2)} | {_f(b.steady_state, 3)} | {pred} | {verdict} |"
            )
    png = plot_step_responses(
        curves,
        out / "worked_example.png",
        title="PID 12/15/3 behind a CAN bus (hilbench, virtual time)",
        legend_title="coloured: bench, black dashed: analytic prediction",
        t_max_s=3.0,
        criteria=PAPER_CRITERIA,
    )
    print(f"\nplot: {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
