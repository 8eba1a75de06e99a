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

from ..dbc import write_dbc
from ..errors import ConfigError
from ..metrics import PAPER_CRITERIA, StepMetrics
from ..predict import predict_metrics, prediction_applies
from ..realtime import run_realtime
from ..scenario import RunResult, Scenario, run_scenario, scenario_database
from .options import (
    actuator_from_args,
    actuator_report,
    add_actuator_options,
    add_controller_options,
    add_output_options,
    add_quantisation_options,
    add_run_options,
    add_wire_options,
    fault_spec,
    quantisation_from_args,
    quantisation_settings,
    tank_from_args,
    wire_from_args,
)

__all__ = ["add_subparser", "criteria_line", "default_scenario", "metrics_line", "scenario_from_args"]

def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="one step test, in virtual time or --realtime",
        description="Run one step test of the pump ECU: the tester steps the setpoint once the "
        "ECU runs; the plant's level is measured from the step. Virtual time by default; "
        "--realtime runs the same nodes against the clock, each in a thread on --bus; with "
        "wire options the ECU is on a bus of its own (--ecu-bus) behind a gateway that runs "
        "the wire model.",
    )
    add_run_options(p, ecu_period_default=0.01)
    add_wire_options(p)
    add_actuator_options(p)
    add_quantisation_options(p)
    p.add_argument("--fault", type=fault_spec, action="append", default=None, metavar="SPEC",
                   help="inject a fault (repeatable, virtual time only): KIND:TARGET[:DELAY]"
                   "[:p=P,seed=N][@[step+]START-[END]] with KIND drop, delay, crc, counter, "
                   "freeze (TARGET a message) or silence, send-error (TARGET a node); e.g. "
                   "drop:TankLevel@1-1.5, drop:TankLevel:p=0.2, delay:TankLevel:0.02@1-2, "
                   "crc:MotorVoltage@2-2.1, freeze:TankLevel@1-3, silence:plant@1-2, "
                   "send-error:ecu@1-1.1 (see hilbench.faults)")
    add_controller_options(p)
    r = p.add_argument_group("real time")
    r.add_argument("--realtime", action="store_true", help="run against the clock")
    r.add_argument("--bus", default=None, metavar="SPEC",
                   help="with --realtime: INTERFACE[:CHANNEL][,KEY=VALUE...] "
                   "(default virtual:hilbench-rt)")
    r.add_argument("--ecu-bus", default=None, metavar="SPEC",
                   help="with --realtime and wire options: the ECU's own bus; a gateway here joins "
                   "it to --bus through the wire model (default on virtual buses: CHANNEL-ecu; "
                   "required on shared buses, e.g. --bus socketcan:vcan0 --ecu-bus socketcan:vcan1)")
    r.add_argument("--attach", action="store_true",
                   help="with --realtime: the plant and the ECU are already running on --bus "
                   "(python -m plant_sim, python -m firmware_sim); run only the tester and the "
                   "recorder here. The nodes' own settings apply, not the controller options")
    add_output_options(p, what="the log and JSON", json_name="run.json")
    p.set_defaults(func=_main)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    sensor = args.sensor_period or args.ecu_period
    return Scenario(
        name="attached ECU" if args.attach else f"PID {args.kp:g}/{args.ki:g}/{args.kd:g}",
        kp=args.kp, ki=args.ki, kd=args.kd,
        ecu_period_s=args.ecu_period, ecu_phase_s=args.ecu_phase,
        level_period_s=sensor, speed_period_s=sensor,
        step_at_s=args.step_at, setpoint_m=args.step, setpoint_before_m=args.step_from,
        duration_s=args.duration,
        interface=args.interface, dbc=args.dbc, wire=wire_from_args(args),
        **actuator_from_args(args),
        **tank_from_args(args),
        **quantisation_from_args(args),
        faults=tuple(getattr(args, "fault", None) or ()),
    )


def quantisation_line(result: RunResult) -> str | None:
    """One report line for the quantisation effects in use (None if there are none)."""
    s = result.scenario
    parts = [f"{name} steps {scale:g}" for name, scale in s.resolutions]
    if s.level_adc_bits is not None:
        parts.append(f"level ADC {s.level_adc_bits} bits over {s.level_full_scale_m:g} m "
                     f"({s.level_full_scale_m / 2 ** s.level_adc_bits * 1e3:.4g} mm steps)")
    if s.level_noise_m:
        parts.append(f"level noise {s.level_noise_m * 1e3:g} mm (seed {s.noise_seed})")
    if not parts:
        return None
    clipped = result.plant.get("sensor_clipped") if result.plant else None
    tail = f"; sensor samples clipped {clipped}" if clipped is not None else ""
    return f"  quantisation: {', '.join(parts)}{tail}"


def default_scenario() -> Scenario:
    """The scenario a bare ``hilbench run`` runs, from the parser's own defaults (no copy
    of them): ``hilbench sweep`` starts every run from it, so that a sweep row and a
    ``hilbench run`` with the same settings are the same run."""
    parser = argparse.ArgumentParser()
    add_subparser(parser.add_subparsers())
    return scenario_from_args(parser.parse_args(["run"]))


def _fmt(v: float | None, unit: str, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}{unit}"


def metrics_line(label: str, m: StepMetrics) -> str:
    """One report line of step figures (``hilbench metrics`` prints its own with it)."""
    f = m.figures()
    return (f"  {label:12} rise {_fmt(f['rise_time_s'], ' s')}  settling "
            f"{_fmt(f['settling_time_s'], ' s')}  overshoot "
            f"{_fmt(f['overshoot_pct'], ' %', 2)}  steady state {_fmt(f['steady_state'], '')}")


def criteria_line(m: StepMetrics, target: float) -> str:
    """The paper's verdict on ``m`` for a step to ``target``, and which criteria failed."""
    checks = PAPER_CRITERIA.check(m, target)
    failed = [k for k, ok in checks.items() if not ok]
    return f"  paper's criteria: {'met' if not failed else 'not met (' + ', '.join(failed) + ')'}"


def _prediction(scenario: Scenario, attach: bool) -> tuple[StepMetrics | None, str | None]:
    """The exact discrete-time prediction of the run (``hilbench.predict``) and, where it
    does not apply, why. Attached runs have no scenario of their own to predict."""
    if attach:
        return None, "attached to nodes whose settings are their own"
    if scenario.faults:
        return None, "faults are injected"
    reason = prediction_applies(scenario)
    return (None, reason) if reason else (predict_metrics(scenario), None)


def _delays(w: dict[str, Any]) -> str:
    """The gateway's measured delay against the model's, p50/p99/max in us."""
    def fmt(s: dict[str, Any]) -> str:
        return "-" if not s["n"] else f"{s['p50']:.0f}/{s['p99']:.0f}/{s['max']:.0f}"

    return (f"p50/p99/max {fmt(w['added_delay_us'])} us, the model's {fmt(w['model_delay_us'])} us, "
            f"lateness {fmt(w['lateness_us'])} us")


def _report(result: RunResult, realtime: bool,
            prediction: tuple[StepMetrics | None, str | None] = (None, None)) -> str:
    period = result.timing.get("ecu_period_s") or result.scenario.ecu_period_s or 0
    lines = [f"hilbench run: {result.scenario.name}, ECU period "
             f"{period * 1e3:g} ms{' (from its frames)' if result.timing.get('attached') else ''}, "
             f"{'real time on ' + result.timing['bus'] if realtime else 'virtual time'}"]
    measured = [("bus level", result.bus)]
    if result.timing.get("bench_from") == "bus":
        lines.append("  (the plant runs in its own process: its true level is seen only on the bus)")
    else:
        measured.insert(0, ("plant level", result.bench))
    predicted, why_not = prediction
    if predicted is not None:
        measured.append(("prediction", predicted))
    for label, m in measured:
        lines.append(metrics_line(label, m))
    if why_not is not None:
        lines.append(f"  prediction: none ({why_not})")
    if result.wire is not None and result.scenario.wire is not None:
        w, c = result.wire, result.scenario.wire
        rate = f"{c.bitrate / 1000:g} kbit/s" if c.bitrate else "no frame time"
        lines.append(f"  wire: {rate}, latency {c.latency_s * 1e3:g} ms, jitter {c.jitter_s * 1e3:g} ms, "
                     f"loss {c.loss:g}; bus load {100 * w['load']:.1f} %, frames lost {w['lost']}, "
                     f"longest wait for the bus {w['max_wait_us']:.0f} us")
        if w.get("offered_load", 0) > 1:
            lines.append(f"  warning: the bus is overloaded: the frames offered need "
                         f"{100 * w['offered_load']:.0f} % of it, so they queue without bound "
                         f"({w['pending']} still waiting at the end)")
        if w.get("gateway"):
            lines.append(f"  gateway {result.timing['ecu_bus']} <-> {result.timing['bus']} (recorded "
                         f"on the plant's side): added delay {_delays(w)}")
    actuator = actuator_report(result.scenario, result.plant, result.ecu)
    if actuator is not None:
        lines.append(f"  {actuator}")
    if result.faults is not None:
        for f in result.faults["faults"]:
            did = [f"{k} {f[k]}" for k in ("dropped", "delayed", "corrupted", "send_errors",
                                           "frozen_samples") if f[k]]
            did += [f"down at {t:g} s" for t in f["down_at_s"]] + [f"up at {t:g} s" for t in f["up_at_s"]]
            lines.append(f"  fault {f['fault']}: {', '.join(did) or 'no effect'}")
    quant = quantisation_line(result)
    if quant:
        lines.append(quant)
    lines.append(criteria_line(result.bench, result.scenario.setpoint_m))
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
    if args.ecu_bus is not None and not args.realtime:
        raise ConfigError("--ecu-bus names a real-time bus: add --realtime (in virtual time the "
                          "wire options alone put the wire between the nodes)")
    if args.attach and not args.realtime:
        raise ConfigError("--attach joins nodes running against the clock: add --realtime")
    if args.attach and args.bus is None:
        raise ConfigError("--attach: name the bus the nodes run on with --bus SPEC")
    if args.fault and args.realtime:
        raise ConfigError("--fault: fault injection runs in virtual time only (drop --realtime)")
    if args.bus is None:  # (an empty --bus "" is the realtime runner's one-line error)
        args.bus = "virtual:hilbench-rt"
    scenario = scenario_from_args(args)
    out: Path = args.out
    json_path: Path = args.json or out / "run.json"
    log = out / ("realtime.log" if args.realtime else "virtual.log")
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    # A derived DBC goes beside the log, so `cantools decode OUT/variant.dbc < LOG` reads it
    # (and node processes get it as --dbc); a bad --resolution fails here, before any run.
    variant = (write_dbc(scenario_database(scenario), out / "variant.dbc")
               if scenario.resolutions else None)
    if args.realtime:
        result = run_realtime(scenario, log, bus=args.bus, attach=args.attach, dbc_file=variant,
                              ecu_bus=args.ecu_bus)
    else:
        result = run_scenario(scenario, log)
    gains = (None, None, None) if args.attach else (scenario.kp, scenario.ki, scenario.kd)
    predicted, why_not = prediction = _prediction(scenario, args.attach)
    row = {
        "name": scenario.name, "open_loop": False,
        "kp": gains[0], "ki": gains[1], "kd": gains[2],
        "bench": result.bench.figures(), "bus": result.bus.figures(),
        "prediction": None if predicted is None else predicted.figures(),
        "prediction_reason": why_not,
        "meets_criteria": {"bench": result.meets_criteria},
        "step_time_s": result.step_time_s, "frames": result.frames,
        "ecu": result.ecu, "plant": result.plant,
        "log": os.path.relpath(result.log.resolve(), json_path.parent.resolve()),
    }
    if args.realtime:
        row["timing"] = result.timing
    if result.wire is not None:
        row["wire"] = result.wire
    if result.faults is not None:
        row["faults"] = result.faults
    settings = {
        "realtime": args.realtime, "bus": args.bus if args.realtime else args.interface,
        **({"ecu_bus": result.timing["ecu_bus"]} if "ecu_bus" in result.timing else {}),
        "attach": args.attach,
        "ecu_period_s": result.timing.get("ecu_period_s") if args.attach else scenario.ecu_period_s, "ecu_phase_s": scenario.ecu_phase_s,
        "level_period_s": scenario.level_period_s, "duration_s": scenario.duration_s,
        "step_at_s": scenario.step_at_s, "setpoint_m": scenario.setpoint_m,
        "setpoint_before_m": scenario.setpoint_before_m,
        "wire": asdict(scenario.wire) if scenario.wire is not None else None,
        "supply_v": scenario.supply_v, "ecu_limits_v": scenario.ecu_limits_v,
        "fixed_point": scenario.fixed_point,
        "tank_height_m": scenario.tank_height_m, "level_floor": scenario.level_floor,
        **quantisation_settings(scenario, variant, json_path.parent),
    }
    try:
        json_path.write_text(json.dumps({"settings": settings, "runs": [row]}, indent=2) + "\n")
    except OSError as err:
        raise ConfigError(f"--json {json_path}: cannot write: {err.strerror}") from err
    print(_report(result, args.realtime, prediction))
    print(f"  log: {result.log}   json: {json_path}")
    return 0
