"""``hilbench tune``: the PID gains that meet the design criteria on this scenario's timing,
with the largest margin; verified by a bench run (see ``hilbench.tune``)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

from nodekit.cli import Flag, add_setting_flags, apply_overrides, setting_overrides

from ..dbc import load_dbc
from ..errors import ConfigError
from ..margin import PARAMETERS, MarginResult, find_margin
from ..metrics import Criteria
from ..outputs import claim
from ..pool import process_pool, running, stop_workers
from ..settings import Scenario
from ..tune import TuneConfig, slacks, tune, with_gains
from . import COMMANDS
from .options import (
    add_jobs_option,
    add_output_options,
    add_scenario_options,
    preset_scenario,
    scenario_from_args,
    scenario_inputs,
    show_scenario,
)

__all__ = ["TUNE_FLAGS", "add_subparser"]

#: The preset a tune starts from, as ``hilbench margin``: the paper's loop, 5 s after the step.
PRESET = "margin"
#: The margins searched for the winner (``hilbench.margin``).
MARGINS = ("period", "latency")

#: The search's options: views of ``hilbench.tune.TuneConfig``'s fields.
TUNE_FLAGS = (
    Flag("--kp-bounds", ("kp_bounds",), "LO,HI"),
    Flag("--ki-bounds", ("ki_bounds",), "LO,HI"),
    Flag("--kd-bounds", ("kd_bounds",), "LO,HI"),
    Flag("--search-seed", ("seed",), "N"),
    Flag("--popsize", ("popsize",), "N"),
    Flag("--maxiter", ("maxiter",), "N"),
    Flag("--tol", ("tol",), "X"),
    Flag("--no-polish", ("polish",), const=False, help="no polish after the search"),
    Flag("--evaluate", ("evaluate",), "HOW"),
    Flag("--robust-latency", ("robust_latency_s",), "SECONDS"),
    Flag("--max-settling", ("criteria.settling_time_s",), "SECONDS"),
    Flag("--max-overshoot", ("criteria.overshoot_pct",), "PCT"),
    Flag("--max-steady-state-error", ("criteria.steady_state_error",), "FRACTION"),
)


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "tune",
        help=COMMANDS["tune"],
        description="Search the PID gains (kp, ki, kd) that meet the design criteria (the "
        "paper's by default: settling < 2 s, overshoot < 5 %, steady-state error < 1 %) "
        "with the largest margin on the scenario as given (its ECU period and phase, wire, "
        "quantisation, supply and limits), with scipy's differential evolution: each "
        "candidate by the exact discrete-time prediction where it applies, else by a bench "
        "run. The winner is verified by a bench run beside the scenario's own gains (the "
        "paper's PID 12/15/3 by default), and its period and latency margins searched. "
        "Exit status 0: the gains met the criteria on the bench; 1: no gains found did.",
    )
    add_scenario_options(p, base=preset_scenario(PRESET), preset=PRESET)
    g = p.add_argument_group(
        "search (objective: maximise the smallest of (limit - figure) / limit over the criteria)"
    )
    add_setting_flags(g, TuneConfig(), TUNE_FLAGS)
    p.add_argument(
        "--no-margin",
        action="store_true",
        help="skip the winner's period and latency margins (hilbench margin's search)",
    )
    add_jobs_option(p, what="candidates evaluated")
    add_output_options(p, what="the logs and the JSON", json_name="tune.json")
    p.set_defaults(func=_main)


def tune_config(args: argparse.Namespace) -> TuneConfig:
    """The search's settings from the options; a ``ConfigError`` naming the option."""
    try:
        config: TuneConfig = apply_overrides(TuneConfig(), setting_overrides(args, TUNE_FLAGS))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return config


def _margin_job(job: tuple[Scenario, str, Criteria]) -> MarginResult:
    base, name, criteria = job
    with running():
        return find_margin(base, PARAMETERS[name], criteria=criteria)


def _margins(winner: Scenario, criteria: Criteria, executor: Executor | None) -> list[MarginResult]:
    """The winner's period and latency margins, from its own period (made explicit, so the
    period margin has a base)."""
    if winner.ecu.period_s is None:
        winner = winner.with_settings([("ecu.period_s", winner.resolved().ecu.period_s)])
    jobs = [(winner, name, criteria) for name in MARGINS]
    if executor is None:
        return [_margin_job(j) for j in jobs]
    return list(executor.map(_margin_job, jobs))


def _prediction(s: Scenario) -> tuple[Any, str | None]:
    """The predicted figures of ``s``, or why there are none."""
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..predict import predict_metrics, prediction_applies

    reason = prediction_applies(s)
    return (None, reason) if reason else (predict_metrics(s), None)


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..reporting import tune_report
    from ..results import RunRecord, write_json
    from ..scenario import run_scenario, slug

    base = scenario_from_args(args, preset=PRESET)
    config = tune_config(args)
    if args.show_scenario:
        return show_scenario(base, "tune")
    load_dbc(base.dbc.file)
    out: Path = args.out
    json_path: Path = args.json or out / "tune.json"
    runs_dir = out / "runs"
    claim(out, {"--json": json_path}, scenario_inputs(args, base))
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        runs_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    say = _progress if sys.stderr.isatty() else None
    # The scenario's own gains first: a scenario the bench cannot run is refused here, in
    # one line, before any search.
    given = run_scenario(base, base.log.path(runs_dir, f"given-{slug(base.label)}"))
    started = time.perf_counter()
    pool = process_pool(args.jobs) if args.jobs > 1 else None
    try:
        result = tune(base, config, executor=pool, workers=args.jobs, progress=say)
        search_s = time.perf_counter() - started
        winner = with_gains(base, result.best.gains)
        if say:
            say(f"verifying {winner.label} on the bench")
        verified = run_scenario(winner, winner.log.path(runs_dir, f"tuned-{slug(winner.label)}"))
        target = base.run.setpoint_m
        measured = slacks(verified.bench, target, config.criteria)
        meets = min(measured.values()) > 0
        margins: list[MarginResult] = []
        if meets and not args.no_margin:
            if say:
                say(f"searching the margins of {winner.label}: {', '.join(MARGINS)}")
            margins = _margins(winner, config.criteria, pool)
    except KeyboardInterrupt:
        if pool is not None:
            stop_workers(pool)  # a signal to this process alone: stop the runs under way
        raise
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    predicted = {"given": _prediction(base), "tuned": _prediction(winner)}
    records = [
        RunRecord.from_result(
            r, json_path.parent, prediction=predicted[k][0], prediction_reason=predicted[k][1]
        )
        for k, r in (("given", given), ("tuned", verified))
    ]
    c = config.criteria
    write_json(
        json_path,
        base,
        records,
        mode={"search": result.mode, "search_s": round(search_s, 3)},
        criteria={
            k: getattr(c, k) for k in ("settling_time_s", "overshoot_pct", "steady_state_error")
        },
        tune={
            **result.to_dict(),
            "verified": {
                "meets": meets,
                "slack": _json(measured),
                "given_slack": _json(slacks(given.bench, target, c)),
            },
        },
        margins=[m.to_dict() for m in margins],
    )
    print(
        tune_report(
            result,
            given=given,
            tuned=verified,
            predicted=predicted,
            margins=margins,
            search_s=search_s,
            margin_skipped=args.no_margin,
        )
    )
    print(f"  logs: {runs_dir}   json: {json_path}")
    return 0 if meets else 1


def _json(slack: dict[str, float]) -> dict[str, float | None]:
    """Slacks for JSON, which has no infinity: a figure that does not exist is null."""
    return {k: (v if math.isfinite(v) else None) for k, v in slack.items()}


def _progress(line: str) -> None:
    print(f"hilbench tune: {line}", file=sys.stderr, flush=True)
