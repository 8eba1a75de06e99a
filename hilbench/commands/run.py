"""``hilbench run``: one step test of the pump ECU, in virtual time or (``--realtime``) in real
time, with the same nodes and the same metrics, so the two can be compared on one setting."""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..metrics import PAPER_CRITERIA
from ..realtime import run_realtime
from ..scenario import RunResult, Scenario, run_scenario
from .options import add_output_options, add_run_options, add_wire_options, wire_from_args

__all__ = ["add_subparser", "default_scenario"]

def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="one step test, in virtual time or --realtime",
        description="Run one step test of the pump ECU: the tester steps the setpoint once the "
        "ECU runs; the plant's level is measured from the step. Virtual time by default; "
        "--realtime runs the same nodes against the clock, each in a thread on --bus.",
    )
    add_run_options(p, ecu_period_default=0.01)
    add_wire_options(p)
    g = p.add_argument_group("controller")
    g.add_argument("--kp", type=float, default=12.0, help="proportional gain (default 12)")
    g.add_argument("--ki", type=float, default=15.0, help="integral gain (default 15)")
    g.add_argument("--kd", type=float, default=3.0, help="derivative gain (default 3)")
    g.add_argument("--ecu-phase", type=float, default=0.001, metavar="SECONDS",
                   help="when in its period the ECU's task runs, after the sensors sample "
                   "(default 0.001: in real time a sample cannot be used the instant it is "
                   "taken, so both time bases get the same 1 ms)")
    g.add_argument("--step", type=float, default=1.0, metavar="METRES",
                   help="the setpoint after the step (default 1.0)")
    g.add_argument("--step-from", type=float, default=0.0, metavar="METRES",
                   help="the setpoint until the step (default 0.0); with --attach to nodes "
                   "left at a level, that level, and a --step-at long enough to settle there")
    r = p.add_argument_group("real time")
    r.add_argument("--realtime", action="store_true", help="run against the clock")
    r.add_argument("--bus", default=None, metavar="SPEC",
                   help="with --realtime: INTERFACE[:CHANNEL][,KEY=VALUE...] "
                   "(default virtual:hilbench-rt)")
    r.add_argument("--attach", action="store_true",
                   help="with --realtime: the plant and the ECU are already running on --bus "
                   "(python -m plant_sim, python -m firmware_sim); run only the tester and the "
                   "recorder here. The nodes' own settings apply, not the controller options")
    add_output_options(p, what="the log and JSON", json_name="run.json")
    p.set_defaults(func=_main)


def _scenario(args: argparse.Namespace) -> Scenario:
    sensor = args.sensor_period or args.ecu_period
    return Scenario(
        name="attached ECU" if args.attach else f"PID {args.kp:g}/{args.ki:g}/{args.kd:g}",
        kp=args.kp, ki=args.ki, kd=args.kd,
        ecu_period_s=args.ecu_period, ecu_phase_s=args.ecu_phase,
        level_period_s=sensor, speed_period_s=sensor,
        step_at_s=args.step_at, setpoint_m=args.step, setpoint_before_m=args.step_from,
        duration_s=args.duration,
        interface=args.interface, dbc=args.dbc, wire=wire_from_args(args),
    )


def default_scenario() -> Scenario:
    """The scenario a bare ``hilbench run`` runs, from the parser's own defaults (no copy
    of them): ``hilbench sweep`` starts every run from it, so that a sweep row and a
    ``hilbench run`` with the same settings are the same run."""
    parser = argparse.ArgumentParser()
    add_subparser(parser.add_subparsers())
    return _scenario(parser.parse_args(["run"]))


def _fmt(v: float | None, unit: str, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}{unit}"


def _report(result: RunResult, realtime: bool) -> str:
    period = result.timing.get("ecu_period_s") or result.scenario.ecu_period_s or 0
    lines = [f"hilbench run: {result.scenario.name}, ECU period "
             f"{period * 1e3:g} ms{' (from its frames)' if result.timing.get('attached') else ''}, "
             f"{'real time on ' + result.timing['bus'] if realtime else 'virtual time'}"]
    measured = [("bus level", result.bus)]
    if result.timing.get("bench_from") == "bus":
        lines.append("  (the plant runs in its own process: its true level is seen only on the bus)")
    else:
        measured.insert(0, ("plant level", result.bench))
    for label, m in measured:
        f = m.figures()
        lines.append(f"  {label:12} rise {_fmt(f['rise_time_s'], ' s')}  settling "
                     f"{_fmt(f['settling_time_s'], ' s')}  overshoot "
                     f"{_fmt(f['overshoot_pct'], ' %', 2)}  steady state {_fmt(f['steady_state'], '')}")
    if result.wire is not None and result.scenario.wire is not None:
        w, c = result.wire, result.scenario.wire
        rate = f"{c.bitrate / 1000:g} kbit/s" if c.bitrate else "no frame time"
        lines.append(f"  wire: {rate}, latency {c.latency_s * 1e3:g} ms, jitter {c.jitter_s * 1e3:g} ms, "
                     f"loss {c.loss:g}; bus load {100 * w['load']:.1f} %, frames lost {w['lost']}, "
                     f"longest wait for the bus {w['max_wait_us']:.0f} us")
    checks = PAPER_CRITERIA.check(result.bench, result.scenario.setpoint_m)
    failed = [k for k, ok in checks.items() if not ok]
    lines.append(f"  paper's criteria: {'met' if not failed else 'not met (' + ', '.join(failed) + ')'}")
    if realtime:
        t = result.timing
        lat = t["sensor_to_actuator_latency_us"]
        jit = t["ecu_period_jitter_us"]
        ecu = t["runners"].get("ecu", {}).get("lateness_us")
        if ecu:
            lines.append(f"  ECU lateness p50/p99/max {_fmt(ecu['p50'], '', 0)}/{_fmt(ecu['p99'], '', 0)}/"
                         f"{_fmt(ecu['max'], ' us', 0)}; period jitter p99 {_fmt(jit['p99'], ' us', 0)}; "
                         f"overruns {t['ecu_overruns']}")
        else:  # attached: the ECU's own counters stay in its process
            lines.append(f"  ECU period jitter p50/p99/max {_fmt(jit['p50'], '', 0)}/"
                         f"{_fmt(jit['p99'], '', 0)}/{_fmt(jit['max'], ' us', 0)} (from its frames; "
                         "its lateness and overruns are in its own summary when it stops)")
        lines.append(f"  sensor-to-actuator latency p50/p99/max {_fmt(lat['p50'], '', 0)}/"
                     f"{_fmt(lat['p99'], '', 0)}/{_fmt(lat['max'], ' us', 0)}; stale commands "
                     f"{t['stale_commands']}; frames lost {sum(t['frames_lost'].values())}")
    return "\n".join(lines)


def _main(args: argparse.Namespace) -> int:
    if args.bus is not None and not args.realtime:
        raise ConfigError("--bus names a real-time bus: add --realtime (virtual time uses --interface)")
    if args.realtime and wire_from_args(args) is not None:
        raise ConfigError("--bitrate/--latency/--jitter/--loss model the wire in virtual time; "
                          "in real time the bus is the real one")
    if args.attach and not args.realtime:
        raise ConfigError("--attach joins nodes running against the clock: add --realtime")
    if args.attach and args.bus is None:
        raise ConfigError("--attach: name the bus the nodes run on with --bus SPEC")
    args.bus = args.bus or "virtual:hilbench-rt"
    scenario = _scenario(args)
    out: Path = args.out
    json_path: Path = args.json or out / "run.json"
    log = out / ("realtime.log" if args.realtime else "virtual.log")
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    if args.realtime:
        result = run_realtime(scenario, log, bus=args.bus, attach=args.attach)
    else:
        result = run_scenario(scenario, log)
    gains = (None, None, None) if args.attach else (scenario.kp, scenario.ki, scenario.kd)
    row = {
        "name": scenario.name, "open_loop": False,
        "kp": gains[0], "ki": gains[1], "kd": gains[2],
        "bench": result.bench.figures(), "bus": result.bus.figures(),
        "meets_criteria": {"bench": result.meets_criteria},
        "step_time_s": result.step_time_s, "frames": result.frames,
        "ecu": result.ecu, "plant": result.plant,
        "log": os.path.relpath(result.log.resolve(), json_path.parent.resolve()),
    }
    if args.realtime:
        row["timing"] = result.timing
    if result.wire is not None:
        row["wire"] = result.wire
    settings = {
        "realtime": args.realtime, "bus": args.bus if args.realtime else args.interface,
        "attach": args.attach,
        "ecu_period_s": result.timing.get("ecu_period_s") if args.attach else scenario.ecu_period_s, "ecu_phase_s": scenario.ecu_phase_s,
        "level_period_s": scenario.level_period_s, "duration_s": scenario.duration_s,
        "step_at_s": scenario.step_at_s, "setpoint_m": scenario.setpoint_m,
        "setpoint_before_m": scenario.setpoint_before_m,
        "wire": asdict(scenario.wire) if scenario.wire is not None else None,
    }
    try:
        json_path.write_text(json.dumps({"settings": settings, "runs": [row]}, indent=2) + "\n")
    except OSError as err:
        raise ConfigError(f"--json {json_path}: cannot write: {err.strerror}") from err
    print(_report(result, args.realtime))
    print(f"  log: {result.log}   json: {json_path}")
    return 0
