"""``hilbench margin``: per controller, how far the period, the latency and the level
resolution can go before the paper's design criteria fail (see ``hilbench.margin``)."""

from __future__ import annotations

import argparse
import math
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

from ..dbc import load_dbc
from ..errors import ConfigError
from ..margin import MAX_VERIFY, PARAMETERS, MarginResult, find_margin
from ..metrics import PAPER_CRITERIA
from ..outputs import claim
from ..paper import PAPER_CASES, paper_scenarios
from ..pool import process_pool, running, stop_workers
from ..settings import Scenario
from . import COMMANDS
from .options import (
    CASES_GROUPS,
    NO_LOG,
    add_jobs_option,
    add_output_options,
    add_scenario_options,
    preset_scenario,
    scenario_from_args,
    scenario_inputs,
    show_scenario,
    without,
)

#: The preset a margin search starts from: the paper's loop, 5 s after the step.
PRESET = "margin"

_CASES = [c.name for c in PAPER_CASES if not c.open_loop]


def _parameters(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in PARAMETERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated list of {', '.join(PARAMETERS)}, got {text!r}"
        )
    return names


def _tolerance(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or name not in PARAMETERS:
        raise argparse.ArgumentTypeError(
            f"expected PARAMETER=VALUE with PARAMETER one of {', '.join(PARAMETERS)}, got {text!r}"
        )
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number after '=', got {text!r}") from None
    return name, number


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "margin",
        help=COMMANDS["margin"],
        description="For each controller, search (scan, then bisect) the largest ECU period, "
        "the largest wire latency per frame (the base's included; the level frame and the "
        "voltage command each get it) and the coarsest level resolution for which a bench run "
        "still meets the paper's design criteria (settling < 2 s, overshoot < 5 %, steady-state "
        "error < 1 %), one setting at a time from the base scenario (the paper preset by "
        "default). Each bracket's ends are bench runs: one passed, one failed.",
    )
    add_scenario_options(
        p,
        base=preset_scenario(PRESET),
        preset=PRESET,
        faults=False,
        groups=without(CASES_GROUPS, NO_LOG),
    )
    g = p.add_argument_group("search")
    g.add_argument(
        "--controller",
        action="append",
        choices=_CASES,
        default=None,
        metavar="NAME",
        help=f"a controller of Table I (repeatable; default all: {', '.join(_CASES)})",
    )
    g.add_argument(
        "--parameters",
        type=_parameters,
        default=list(PARAMETERS),
        metavar="LIST",
        help=f"which margins, comma-separated (default {','.join(PARAMETERS)})",
    )
    g.add_argument(
        "--tolerance",
        type=_tolerance,
        action="append",
        default=[],
        metavar="PARAMETER=VALUE",
        help="bracket width: relative for period and resolution (default "
        f"{PARAMETERS['period'].default_tol:g} and "
        f"{PARAMETERS['resolution'].default_tol:g}), seconds for the wire latency (default "
        f"{PARAMETERS['latency'].default_tol:g})",
    )
    g.add_argument(
        "--verify",
        type=int,
        default=3,
        metavar="N",
        help="extra runs between the base and the margin that must pass (default 3)",
    )
    add_jobs_option(p, what="searches")
    add_output_options(p, what="the JSON", json_name="margin.json")
    p.set_defaults(func=_main)


def _search(job: tuple[Scenario, str, float | None, int]) -> MarginResult:
    base, name, tol, verify = job
    with running():
        return find_margin(base, PARAMETERS[name], tolerance=tol, verify=verify)


def run_margins(
    bases: list[Scenario],
    parameters: list[str],
    *,
    tolerances: dict[str, float] | None = None,
    verify: int = 3,
    executor: Executor | None = None,
) -> list[MarginResult]:
    """Every (controller, parameter) search, in ``executor`` if given; results in order."""
    jobs = [(b, name, (tolerances or {}).get(name), verify) for b in bases for name in parameters]
    if executor is None:
        return [_search(job) for job in jobs]
    return list(executor.map(_search, jobs))


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..reporting import margin_table
    from ..results import write_json
    from ..scenario import check_scenario

    base = scenario_from_args(args, preset=PRESET, groups=without(CASES_GROUPS, NO_LOG))
    if args.show_scenario:
        return show_scenario(base, "margin")
    load_dbc(base.dbc.file)
    tolerances = dict(args.tolerance)
    for name, tol in tolerances.items():
        p = PARAMETERS[name]
        if not (math.isfinite(tol) and tol > 0 and (tol < 1 or not p.relative)):
            need = "in (0, 1)" if p.relative else "a positive number of seconds"
            raise ConfigError(f"--tolerance {name}: must be {need}, got {tol!r}")
    if not 0 <= args.verify <= MAX_VERIFY:
        raise ConfigError(f"--verify: must be from 0 to {MAX_VERIFY}, got {args.verify}")
    wanted = args.controller or _CASES
    bases = [s for s in paper_scenarios(base) if s.label in wanted]
    # The search lengthens the period and the latency and coarsens the level: no run it
    # makes sends more frames than its base, so the base's bounds bound the search.
    check_scenario(bases[0])
    out: Path = args.out
    json_path: Path = args.json or out / "margin.json"
    claim(out, {"--json": json_path}, scenario_inputs(args, base))
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    jobs = min(args.jobs, len(bases) * len(args.parameters))
    if jobs > 1:
        pool = process_pool(jobs)
        try:
            results = run_margins(
                bases, args.parameters, tolerances=tolerances, verify=args.verify, executor=pool
            )
        except KeyboardInterrupt:
            stop_workers(pool)  # a signal to this process alone: stop the runs under way
            raise
        finally:
            # After Ctrl-C the runs under way stop by themselves (hilbench.pool); the
            # searches not yet started are cancelled.
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        results = run_margins(bases, args.parameters, tolerances=tolerances, verify=args.verify)
    b = bases[0]
    write_json(
        json_path,
        base,
        [],
        criteria={
            "settling_time_s": PAPER_CRITERIA.settling_time_s,
            "overshoot_pct": PAPER_CRITERIA.overshoot_pct,
            "steady_state_error": PAPER_CRITERIA.steady_state_error,
        },
        tolerance={n: tolerances.get(n, PARAMETERS[n].default_tol) for n in args.parameters},
        margins=[r.to_dict() for r in results],
    )
    runs = sum(r.runs for r in results)
    level, _ = b.sensor_periods_s()
    print(
        f"hilbench margin: from ECU period {(b.ecu.period_s or 0) * 1e3:g} ms, sensors "
        f"{(level or 0) * 1e3:g} ms, {b.run.duration_s:g} s after the step; "
        f"{runs} bench runs"
    )
    print(
        "each cell: a run at the first value met the paper's criteria, a run at the second did not"
    )
    print(margin_table(results, args.parameters))
    if any(not r.monotonic for r in results):
        print(
            "(!) a run between the base and the margin failed: the verdict changes more "
            "than once; see the trials in the JSON"
        )
    for r in results:
        if r.stopped is not None:
            print(f"(!) {r.controller}, {r.parameter}: {r.stopped}")
    print(f"json: {json_path}")
    return 0
