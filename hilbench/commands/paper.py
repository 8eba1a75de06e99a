"""``hilbench paper``: the paper's open loop and five controllers through the bench.

For each case it prints Table I's printed figure, the continuous reference computed from
the paper's equations, and the bench's measured figure, with the verdict against the
paper's design criteria; it writes a candump log per run, a JSON result and a PNG like
the paper's Fig. 9.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..dbc import load_dbc, write_dbc
from ..errors import ConfigError
from ..outputs import claim
from . import COMMANDS
from .options import (
    CASES_GROUPS,
    add_jobs_option,
    add_output_options,
    add_scenario_options,
    preset_scenario,
    scenario_from_args,
    scenario_inputs,
    show_scenario,
)

__all__ = ["add_subparser"]

#: The preset ``hilbench paper`` (and ``hilbench margin``) start from.
PRESET = "paper"


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "paper",
        help=COMMANDS["paper"],
        description="Run the paper's open loop and its five controllers through the bench and "
        "compare each with Table I and with the continuous reference. The scenario starts "
        "from the 'paper' preset (ECU and sensors every 1 ms, the task at the sample); the "
        "gains and the step are each case's.",
    )
    add_scenario_options(
        p, base=preset_scenario(PRESET), preset=PRESET, faults=False, groups=CASES_GROUPS
    )
    add_output_options(p, what="logs, JSON and plot", json_name="paper.json")
    add_jobs_option(p, what="runs")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..metrics import PAPER_CRITERIA
    from ..paper import PAPER_CASES, log_path, paper_scenarios, run_paper
    from ..pool import process_pool, stop_workers
    from ..recorder import log_format
    from ..reference import reference_metrics, reference_response
    from ..reporting import actuator_report, ecu_limits_line, paper_table
    from ..results import RunRecord, write_json
    from ..scenario import check_scenario, scenario_database

    base = scenario_from_args(args, preset=PRESET, groups=CASES_GROUPS)
    if args.show_scenario:
        return show_scenario(base, "paper")
    load_dbc(base.dbc.file)  # a bad DBC is a one-line error before any process starts
    scenarios = paper_scenarios(base)
    check_scenario(scenarios[0])  # the six differ in gains only: one check bounds them all
    out: Path = args.out
    json_path: Path = args.json or out / "paper.json"
    logs = {f"the log of {s.label}": log_path(out, s) for s in scenarios}
    log_format(log_path(out, base), "--log-format")  # MF4 without asammdf: before any run
    claim(
        out,
        {
            "--json": json_path,
            "the variant DBC": out / "variant.dbc" if base.dbc.resolutions else None,
            "the plot": None if args.no_plot else out / "paper.png",
            **logs,
        },
        scenario_inputs(args, base),
    )
    try:
        out.mkdir(parents=True, exist_ok=True)
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    # Once per out dir, beside runs/: `cantools decode OUT/variant.dbc < OUT/runs/X.log`.
    # Deriving it here also makes a bad --resolution one line before any process starts.
    if base.dbc.resolutions:
        write_dbc(scenario_database(base), out / "variant.dbc")
    jobs = min(args.jobs, len(scenarios))
    if jobs > 1:
        pool = process_pool(jobs)
        try:
            results = run_paper(scenarios, out, executor=pool, window=jobs)
        except KeyboardInterrupt:
            stop_workers(pool)  # a signal to this process alone: stop the runs under way
            raise
        finally:
            # After Ctrl-C, the runs under way stop by themselves (see _worker_sigint).
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        results = run_paper(scenarios, out)
    refs = [reference_metrics(c.kp, c.ki, c.kd, open_loop=c.open_loop) for c in PAPER_CASES]
    records = [
        RunRecord.from_result(res, json_path.parent, paper=c.paper_dict(), reference=ref)
        for c, ref, res in zip(PAPER_CASES, refs, results, strict=True)
    ]
    write_json(
        json_path,
        base,
        records,
        criteria={
            "settling_time_s": PAPER_CRITERIA.settling_time_s,
            "overshoot_pct": PAPER_CRITERIA.overshoot_pct,
            "steady_state_error": PAPER_CRITERIA.steady_state_error,
        },
    )
    s0 = results[0].scenario
    level, _ = s0.sensor_periods_s()
    print(
        f"hilbench paper: ECU period {_ms(s0.ecu.period_s)}, sensors {_ms(level)}, "
        f"{s0.run.duration_s:g} s after the step, interface {s0.run.interface}"
    )
    print(ecu_limits_line(s0))
    print(paper_table([r.to_dict() for r in records]))
    for r in results:
        actuator = actuator_report(r.scenario, r.plant, r.ecu)
        if actuator is not None:
            print(f"{r.scenario.label:14}{actuator}")
    print(f"logs: {out / 'runs'}   json: {json_path}", end="")
    if not args.no_plot:
        png = out / "paper.png"
        curves = [
            (
                r.scenario.label,
                r.t,
                r.level_m,
                reference_response(c.kp, c.ki, c.kd, r.t, open_loop=c.open_loop),
            )
            for c, r in zip(PAPER_CASES, results, strict=True)
        ]
        from ..plot import plot_step_responses

        plot_step_responses(
            curves,
            png,
            title=f"Step responses through the bench (ECU period {_ms(s0.ecu.period_s)})",
            criteria=PAPER_CRITERIA,
        )
        print(f"   plot: {png}", end="")
    print()
    return 0


def _ms(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e3:g} ms"
