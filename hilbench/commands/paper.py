"""``hilbench paper``: the paper's open loop and five controllers through the bench.

For each case it prints Table I's printed figure, the continuous reference computed from
the paper's equations, and the bench's measured figure, with the verdict against the
paper's design criteria; it writes a candump log per run, a JSON result and a PNG like
the paper's Fig. 9.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

from nodekit.cli import positive_int

from ..dbc import load_dbc, write_dbc
from ..errors import ConfigError
from ..metrics import PAPER_CRITERIA, StepMetrics
from ..paper import PAPER_CASES, SETPOINT_M, PaperCase
from ..pool import bounded, running, worker_init
from ..reference import reference_metrics, reference_response
from ..scenario import RunResult, Scenario, run_scenario, scenario_database, slug
from ..wire import WireConfig
from .options import (
    actuator_from_args,
    actuator_report,
    add_actuator_options,
    add_output_options,
    add_quantisation_options,
    add_run_options,
    add_wire_options,
    default_jobs,
    quantisation_from_args,
    quantisation_settings,
    tank_from_args,
    wire_from_args,
)

__all__ = ["add_subparser", "paper_scenarios", "run_paper", "scenarios_from_args"]

def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's Table I through the bench",
        description="Run the paper's open loop and its five controllers through the bench and "
        "compare each with Table I and with the continuous reference.",
    )
    add_run_options(p, ecu_period_default=0.001)
    add_wire_options(p)
    add_actuator_options(p)
    add_quantisation_options(p)
    add_output_options(p, what="logs, JSON and plot", json_name="paper.json")
    p.add_argument("--jobs", type=positive_int, default=default_jobs(), metavar="N",
                   help="runs in parallel, one process each (default: the cores available)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.set_defaults(func=_main)


def paper_scenarios(
    *,
    ecu_period_s: float = 0.001,
    sensor_period_s: float | None = None,
    duration_s: float = 10.0,
    step_at_s: float = 0.5,
    interface: str = "hilbench",
    dbc: str | None = None,
    wire: WireConfig | None = None,
    **fields: Any,
) -> list[Scenario]:
    """The paper preset: sensors sample at the ECU period unless told otherwise. ``fields``:
    further ``Scenario`` fields, the same for every case (the quantisation's, the actuator's)."""
    sensor = sensor_period_s or ecu_period_s
    return [
        Scenario(
            name=case.name,
            kp=case.kp,
            ki=case.ki,
            kd=case.kd,
            open_loop=case.open_loop,
            ecu_period_s=ecu_period_s,
            level_period_s=sensor,
            speed_period_s=sensor,
            step_at_s=step_at_s,
            setpoint_m=SETPOINT_M,
            duration_s=duration_s,
            interface=interface,
            dbc=dbc,
            wire=wire,
            **fields,
        )
        for case in PAPER_CASES
    ]


def scenarios_from_args(args: argparse.Namespace) -> list[Scenario]:
    """The paper's cases as the run, wire, actuator and quantisation options ask (the
    options ``paper`` and ``margin`` share)."""
    return paper_scenarios(
        ecu_period_s=args.ecu_period,
        sensor_period_s=args.sensor_period,
        duration_s=args.duration,
        step_at_s=args.step_at,
        interface=args.interface,
        dbc=args.dbc,
        wire=wire_from_args(args),
        **actuator_from_args(args),
        **tank_from_args(args),
        **quantisation_from_args(args),
    )


def _run_one(job: tuple[Scenario, Path]) -> RunResult:
    scenario, log = job
    with running():
        return run_scenario(scenario, log)


def run_paper(
    scenarios: list[Scenario],
    out: Path,
    *,
    executor: Executor | None = None,
    window: int = 2,
) -> list[RunResult]:
    """Run the cases (in ``executor`` if given), logs under ``out/runs/``, results in order.

    At most ``window`` runs are handed to the executor at a time (``hilbench.pool.bounded``).
    """
    jobs = [(s, out / "runs" / f"{slug(s.name)}.log") for s in scenarios]
    if executor is None:
        return [_run_one(job) for job in jobs]
    results: list[RunResult | None] = [None] * len(jobs)
    for index, result in bounded(executor, _run_one, jobs, window):
        results[index] = result
    return [r for r in results if r is not None]


def _fmt(value: float | None, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _printed(value: float | None) -> str:
    """The paper's figure as the paper prints it (2.95, not 2.950)."""
    return "-" if value is None else str(value)


_FIGURES = (
    ("rise_time_s", "rise time (s)", 3),
    ("settling_time_s", "settling (s)", 3),
    ("overshoot_pct", "overshoot (%)", 2),
    ("steady_state", "steady state", 3),
)


def _table(rows: list[dict[str, Any]]) -> str:
    head1 = f"{'':14}" + "".join(f"{title:^22}" for _, title, _ in _FIGURES) + "  criteria"
    head2 = f"{'run':14}" + "".join(f"{'paper':>7}{'ref':>7}{'bench':>8}" for _ in _FIGURES)
    head2 += "  ref/bench"
    lines = [head1, head2]
    for row in rows:
        cells = "".join(
            f"{_printed(row['paper'][k]):>7}{_fmt(row['reference'][k], d):>7}"
            f"{_fmt(row['bench'][k], d):>8}"
            for k, _, d in _FIGURES
        )
        verdict = "/".join("meets" if row["meets_criteria"][w] else "fails"
                           for w in ("reference", "bench"))
        lines.append(f"{row['name']:14}{cells}  {verdict}")
    return "\n".join(lines)


def _row(case: PaperCase, ref: StepMetrics, result: RunResult, json_dir: Path) -> dict[str, Any]:
    pick = StepMetrics.figures
    target = result.scenario.setpoint_m
    return {
        "name": case.name,
        "open_loop": case.open_loop,
        **case.gains_dict(),
        "paper": case.paper_dict(),
        "reference": pick(ref),
        "bench": pick(result.bench),
        "bus": pick(result.bus),
        "meets_criteria": {
            "reference": PAPER_CRITERIA.met(ref, target),
            "bench": result.meets_criteria,
        },
        "criteria_detail": {"bench": PAPER_CRITERIA.check(result.bench, target)},
        "steady_state_error": {
            "reference": ref.steady_state_error(target),
            "bench": result.bench.steady_state_error(target),
        },
        "peak": {"bench": result.bench.peak, "reference": ref.peak},
        "step_time_s": result.step_time_s,
        "frames": result.frames,
        "ecu": result.ecu,
        "plant": result.plant,
        "log": os.path.relpath(result.log, json_dir),
        **({"wire": result.wire} if result.wire is not None else {}),
    }


def _main(args: argparse.Namespace) -> int:
    load_dbc(args.dbc)  # a bad DBC is a one-line error before any process starts
    scenarios = scenarios_from_args(args)
    out: Path = args.out
    json_path: Path = args.json or out / "paper.json"
    try:
        out.mkdir(parents=True, exist_ok=True)
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    # Once per out dir, beside runs/: `cantools decode OUT/variant.dbc < OUT/runs/X.log`.
    # Deriving it here also makes a bad --resolution one line before any process starts.
    variant = (write_dbc(scenario_database(scenarios[0]), out / "variant.dbc")
               if scenarios[0].resolutions else None)
    jobs = min(args.jobs, len(scenarios))
    if jobs > 1:
        pool = ProcessPoolExecutor(max_workers=jobs, initializer=worker_init)
        try:
            results = run_paper(scenarios, out, executor=pool, window=jobs)
        finally:
            # After Ctrl-C, the runs under way stop by themselves (see _worker_sigint).
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        results = run_paper(scenarios, out)
    refs = [reference_metrics(c.kp, c.ki, c.kd, open_loop=c.open_loop) for c in PAPER_CASES]
    rows = [_row(c, ref, res, json_path.parent) for c, ref, res in zip(PAPER_CASES, refs, results)]
    s0 = scenarios[0]
    settings = {
        "ecu_period_s": s0.ecu_period_s,
        "level_period_s": s0.level_period_s,
        "speed_period_s": s0.speed_period_s,
        "truth_period_s": s0.probe_period_s,
        "duration_s": s0.duration_s,
        "step_at_s": s0.step_at_s,
        "setpoint_m": s0.setpoint_m,
        "interface": s0.interface,
        "wire": asdict(s0.wire) if s0.wire is not None else None,
        "supply_v": s0.supply_v,
        "ecu_limits_v": s0.ecu_limits_v,
        "fixed_point": s0.fixed_point,
        "tank_height_m": s0.tank_height_m,
        "level_floor": s0.level_floor,
        **quantisation_settings(s0, variant, json_path.parent),
        "criteria": {
            "settling_time_s": PAPER_CRITERIA.settling_time_s,
            "overshoot_pct": PAPER_CRITERIA.overshoot_pct,
            "steady_state_error": PAPER_CRITERIA.steady_state_error,
        },
    }
    try:
        json_path.write_text(json.dumps({"settings": settings, "runs": rows}, indent=2) + "\n")
    except OSError as err:
        raise ConfigError(f"--json {json_path}: cannot write: {err.strerror}") from err
    print(f"hilbench paper: ECU period {_ms(s0.ecu_period_s)}, sensors {_ms(s0.level_period_s)}, "
          f"{s0.duration_s:g} s after the step, interface {s0.interface}")
    print(_table(rows))
    for r in results:
        actuator = actuator_report(r.scenario, r.plant, r.ecu)
        if actuator is not None:
            print(f"{r.scenario.name:14}{actuator}")
    print(f"logs: {out / 'runs'}   json: {json_path}", end="")
    if not args.no_plot:
        png = out / "paper.png"
        curves = [
            (r.scenario.name, r.t, r.level_m,
             reference_response(c.kp, c.ki, c.kd, r.t, open_loop=c.open_loop))
            for c, r in zip(PAPER_CASES, results)
        ]
        from ..plot import plot_step_responses

        plot_step_responses(
            curves, png,
            title=f"Step responses through the bench (ECU period {_ms(s0.ecu_period_s)})",
        )
        print(f"   plot: {png}", end="")
    print()
    return 0


def _ms(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds * 1e3:g} ms"

