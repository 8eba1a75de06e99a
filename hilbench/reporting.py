"""The text reports the commands print: one module, so a figure reads the same everywhere.

Each function returns lines (or one line) from a result object; the commands print them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from .logmetrics import LEVEL, SETPOINT, LogMetrics
from .margin import PARAMETERS, MarginResult
from .metrics import PAPER_CRITERIA, StepMetrics
from .scenario import RunResult, Scenario
from .traffic import losses

if TYPE_CHECKING:
    from .tune import TuneResult

__all__ = [
    "actuator_report",
    "criteria_line",
    "fault_lines",
    "loss_text",
    "log_metrics_report",
    "margin_table",
    "metrics_line",
    "ecu_limits_line",
    "paper_table",
    "quantisation_line",
    "run_report",
    "tune_report",
]


def quantisation_line(result: RunResult) -> str | None:
    """One report line for the quantisation effects in use (None if there are none)."""
    s = result.scenario
    sensor = s.sensors.level
    parts = [f"{name} steps {scale:g}" for name, scale in s.dbc.resolutions]
    if sensor.adc_bits is not None:
        parts.append(
            f"level ADC {sensor.adc_bits} bits over {sensor.full_scale_m:g} m "
            f"({sensor.full_scale_m / 2**sensor.adc_bits * 1e3:.4g} mm steps)"
        )
    if sensor.noise_m:
        parts.append(f"level noise {sensor.noise_m * 1e3:g} mm (seed {sensor.seed})")
    if not parts:
        return None
    clipped = result.plant.get("sensor_clipped") if result.plant else None
    tail = f"; sensor samples clipped {clipped}" if clipped is not None else ""
    return f"  quantisation: {', '.join(parts)}{tail}"


def _fmt(v: float | None, unit: str, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}{unit}"


def metrics_line(label: str, m: StepMetrics) -> str:
    """One report line of step figures (``hilbench metrics`` prints its own with it), and
    below it, for figures that do not exist, a line saying why."""
    f = m.figures()

    def fig(key: str, unit: str, digits: int = 3) -> str:
        return "none" if key in m.undefined else _fmt(f[key], unit, digits)

    line = (
        f"  {label:12} rise {fig('rise_time_s', ' s')}  settling "
        f"{fig('settling_time_s', ' s')}  overshoot "
        f"{fig('overshoot_pct', ' %', 2)}  steady state {_fmt(f['steady_state'], '')}"
    )
    by_reason: dict[str, list[str]] = {}
    for key, why in m.reasons().items():
        by_reason.setdefault(why, []).append(_SHORT.get(key, key))
    for why, names in by_reason.items():
        line += f"\n  {'':12} {', '.join(names)}: none ({why})"
    return line


#: The figures' names as the report line prints them.
_SHORT = {"rise_time_s": "rise", "settling_time_s": "settling", "overshoot_pct": "overshoot"}


def criteria_line(m: StepMetrics, target: float) -> str:
    """The paper's verdict on ``m`` for a step to ``target``, and which criteria failed
    (with the reason where the figure a criterion needs does not exist)."""
    checks = PAPER_CRITERIA.check(m, target)
    reasons = PAPER_CRITERIA.reasons(m, target)
    failed = [k for k, ok in checks.items() if not ok and k not in reasons]
    by_reason: dict[str, list[str]] = {}
    for k, why in reasons.items():
        by_reason.setdefault(why, []).append(k)
    parts = [", ".join(failed)] if failed else []
    parts += [f"{', '.join(names)}: no figure, {why}" for why, names in by_reason.items()]
    return f"  paper's criteria: {'met' if not parts else 'not met (' + '; '.join(parts) + ')'}"


def _delays(w: dict[str, Any]) -> str:
    """The gateway's measured delay against the model's, p50/p99/max in us."""

    def fmt(s: dict[str, Any]) -> str:
        return "-" if not s["n"] else f"{s['p50']:.0f}/{s['p99']:.0f}/{s['max']:.0f}"

    return (
        f"p50/p99/max {fmt(w['added_delay_us'])} us, the model's {fmt(w['model_delay_us'])} us, "
        f"lateness {fmt(w['lateness_us'])} us"
    )


def actuator_report(scenario: Any, plant: dict[str, Any], ecu: dict[str, Any]) -> str | None:
    """One line on what the supply and the fixed point did in a run (None if both are off):
    ``scenario`` a Scenario, ``plant``/``ecu`` the run's counters."""
    parts = []
    if scenario.actuator.supply_v is not None:
        lo, hi = scenario.actuator.supply_v
        parts.append(
            f"supply {lo:g}..{hi:g} V: {plant['supply_clipped_frames']} frames clipped "
            f"({plant['supply_clipped_s']:.3f} s), cut {plant['supply_cut_high_v_s']:.3f} V s "
            f"above, {plant['supply_cut_low_v_s']:.3f} V s below"
        )
    if scenario.ecu.limits_v is not None:
        lo, hi = scenario.ecu.limits_v
        parts.append(f"ECU limits {lo:g}..{hi:g} V: limited {ecu['output_limited_cycles']} cycles")
    if scenario.ecu.fixed_point is not None:
        sat = {k: v for k, v in ecu["fixed_point_saturated"].items() if v}
        parts.append(
            f"{scenario.ecu.fixed_point}: "
            + (", ".join(f"{k} saturated {v}x" for k, v in sat.items()) or "no saturation")
        )
    if scenario.tank.height_m is not None:
        parts.append(
            f"tank {scenario.tank.height_m:g} m: spilled {plant['spilled_m3']:.6f} m^3 "
            f"in {plant['overflow_s']:.3f} s"
        )
    if scenario.tank.floor:
        parts.append(f"empty floor: empty {plant['empty_s']:.3f} s")
    return "; ".join(parts) or None


#: The ECU's reasons for refusing a command (``EcuCounters.rejected`` keys), as a report says them.
_COMMAND_REFUSALS = (
    ("auth_failed", "not authentic (MAC)"),
    ("stale_freshness", "replayed (stale freshness)"),
    ("wrong_crc", "E2E CRC"),
    ("repeated", "repeated counter"),
    ("wrong_length", "wrong length"),
    ("bad_mode", "unknown mode"),
    ("setpoint_range", "setpoint out of range"),
)


def commands_refused_line(ecu: dict[str, Any]) -> str | None:
    """One line on the LevelSetpoint frames the ECU refused, by reason (None: none, or the
    ECU's counters are not here: an attached run)."""
    rejected = ecu.get("rejected") or {}
    parts = [
        f"{rejected[f'LevelSetpoint:{key}']} {words}"
        for key, words in _COMMAND_REFUSALS
        if rejected.get(f"LevelSetpoint:{key}")
    ]
    if not parts:
        return None
    accepted = (ecu.get("accepted") or {}).get("LevelSetpoint", 0)
    return f"commands refused by the ECU: {', '.join(parts)}; {accepted} accepted"


def _ecu_elsewhere(result: RunResult) -> bool:
    """The run's ECU was not started by it (attached, external): its figures are its frames'."""
    return bool(result.timing.get("attached") or result.timing.get("external_ecu"))


def run_report(
    result: RunResult,
    realtime: bool,
    prediction: tuple[StepMetrics | None, str | None] = (None, None),
) -> str:
    period = result.timing.get("ecu_period_s") or result.scenario.ecu.period_s or 0
    lines = [
        f"hilbench run: {result.scenario.label}, ECU period "
        f"{period * 1e3:g} ms{' (from its frames)' if _ecu_elsewhere(result) else ''}, "
        f"{'real time on ' + result.timing['bus'] if realtime else 'virtual time'}"
    ]
    measured = [("bus level", result.bus)]
    if result.timing.get("bench_from") == "bus":
        lines.append(
            "  (the plant runs in its own process: its true level is seen only on the bus)"
        )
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
        lines.append(
            f"  wire: {rate}, latency {c.latency_s * 1e3:g} ms, jitter {c.jitter_s * 1e3:g} ms, "
            f"loss {c.loss:g}; bus load {100 * w['load']:.1f} %, frames lost {w['lost']}, "
            f"longest wait for the bus {w['max_wait_us']:.0f} us"
        )
        if w.get("offered_load", 0) > 1:
            lines.append(
                f"  warning: the bus is overloaded: the frames offered need "
                f"{100 * w['offered_load']:.0f} % of it, so they queue without bound "
                f"({w['pending']} still waiting at the end)"
            )
        if w.get("gateway"):
            lines.append(
                f"  gateway {result.timing['ecu_bus']} <-> {result.timing['bus']} (recorded "
                f"on the plant's side): added delay {_delays(w)}"
            )
    actuator = actuator_report(result.scenario, result.plant, result.ecu)
    if actuator is not None:
        lines.append(f"  {actuator}")
    refused = commands_refused_line(result.ecu)
    if refused is not None:
        lines.append(f"  {refused}")
    if result.faults is not None:
        by = " (by the gateway)" if result.faults.get("by") == "gateway" else ""
        lines += [line + by for line in fault_lines(result.faults["faults"])]
    quant = quantisation_line(result)
    if quant:
        lines.append(quant)
    lines.append(criteria_line(result.bench, result.scenario.run.setpoint_m))
    if realtime:
        t = result.timing
        lat = t["sensor_to_actuator_latency_us"]
        jit = t["ecu_period_jitter_us"]
        ecu = t["runners"].get("ecu", {}).get("lateness_us")
        if ecu:
            lines.append(
                f"  ECU lateness p50/p99/max {_fmt(ecu['p50'], '', 0)}/{_fmt(ecu['p99'], '', 0)}/"
                f"{_fmt(ecu['max'], ' us', 0)}; period jitter p99 {_fmt(jit['p99'], ' us', 0)}; "
                f"overruns {t['ecu_overruns']}"
            )
        else:  # attached: the ECU's own counters stay in its process
            lines.append(
                f"  ECU period jitter p50/p99/max {_fmt(jit['p50'], '', 0)}/"
                f"{_fmt(jit['p99'], '', 0)}/{_fmt(jit['max'], ' us', 0)} (from its frames; "
                "its lateness and overruns are in its own summary when it stops)"
            )
        lines.append(
            f"  sensor-to-actuator latency p50/p99/max {_fmt(lat['p50'], '', 0)}/"
            f"{_fmt(lat['p99'], '', 0)}/{_fmt(lat['max'], ' us', 0)}; stale commands "
            f"{t['stale_commands']}; frames lost {sum(t['frames_lost'].values())}"
        )
        lost = losses(t)
        if lost["any"]:
            lines.append("  warning: frames were lost: " + loss_text(lost))
    return "\n".join(lines)


def fault_lines(faults: list[dict[str, Any]]) -> list[str]:
    """One line per fault (``FaultPlan.report``'s dicts): what it did."""
    lines = []
    for f in faults:
        did = [
            f"{k} {f[k]}"
            for k in ("dropped", "delayed", "corrupted", "send_errors", "frozen_samples")
            if f[k]
        ]
        did += [f"down at {t:g} s" for t in f["down_at_s"]] + [
            f"up at {t:g} s" for t in f["up_at_s"]
        ]
        lines.append(f"  fault {f['fault']}: {', '.join(did) or 'no effect'}")
    return lines


def loss_text(lost: dict[str, Any]) -> str:
    """``hilbench.traffic.losses`` in words."""
    parts = []
    if lost["counter_gaps"]:
        parts.append(
            "alive-counter gaps in the log: "
            + ", ".join(f"{k} {v}" for k, v in sorted(lost["counter_gaps"].items()))
        )
    drops = {k: v for k, v in lost["kernel_drops"].items() if v}
    if drops:
        parts.append(
            "dropped by the kernel in front of "
            + ", ".join(f"{k} {v}" for k, v in sorted(drops.items()))
        )
    return "; ".join(parts)


def _fixed(value: float | None, digits: int) -> str:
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


def ecu_limits_line(scenario: Scenario) -> str:
    """What the ECU of ``scenario`` is allowed to do, in one line: the ideal controller
    (Table I's, the model's defaults: no output limits but the DBC's range, no tank, no
    high-high), or its output limits, tank and high-high as set."""
    e, m = scenario.ecu, scenario.ecu.monitors
    if e.limits_v is None and m.tank_height_m is None and m.high_high_m is None:
        return (
            "ECU: the ideal controller Table I was computed for (no output limits but the "
            "DBC's, no tank, no high-high); real-time runs are limited by default "
            "(hilbench run --realtime, --preset safe)"
        )
    limits = "the DBC's" if e.limits_v is None else f"{e.limits_v[0]:g}..{e.limits_v[1]:g} V"
    tank = "none" if m.tank_height_m is None else f"{m.tank_height_m:g} m"
    high = "off" if m.high_high_m is None else f"{m.high_high_m:g} m"
    return f"ECU: output limits {limits}, tank {tank}, high-high {high}"


def paper_table(rows: list[dict[str, Any]]) -> str:
    """``hilbench paper``'s table: per case the paper's, the reference's and the bench's
    figures, and the verdicts (``rows``: paper.json's runs)."""
    head1 = f"{'':14}" + "".join(f"{title:^22}" for _, title, _ in _FIGURES) + "  criteria"
    head2 = f"{'run':14}" + "".join(f"{'paper':>7}{'ref':>7}{'bench':>8}" for _ in _FIGURES)
    head2 += "  ref/bench"
    lines = [head1, head2]
    for row in rows:
        cells = "".join(
            f"{_printed(row['paper'][k]):>7}{_fixed(row['reference'][k], d):>7}"
            f"{_fixed(row['bench'][k], d):>8}"
            for k, _, d in _FIGURES
        )
        verdict = "/".join(
            "meets" if row["meets_criteria"][w] else "fails" for w in ("reference", "bench")
        )
        lines.append(f"{row['name']:14}{cells}  {verdict}")
    return "\n".join(lines)


def _margin_cell(result: MarginResult) -> str:
    p = PARAMETERS[result.parameter]

    def show(v: float) -> str:
        return f"{v * p.scale:.4g}"

    if result.passes is None:
        return "fails at base"
    if result.fails is None:
        return f">= {show(result.passes)} (limit)"
    mark = "" if result.monotonic else " (!)"
    return f"{show(result.passes)} .. {show(result.fails)}{mark}"


def margin_table(results: list[MarginResult], parameters: list[str]) -> str:
    """``hilbench margin``'s table: per controller the bracket of each margin."""
    by_controller: dict[str, dict[str, MarginResult]] = {}
    for r in results:
        by_controller.setdefault(r.controller, {})[r.parameter] = r
    width = 30
    head = f"{'controller':14}" + "".join(
        f"{PARAMETERS[n].label + ' (' + PARAMETERS[n].unit + ')':>{width}}" for n in parameters
    )
    lines = [head + "  fails first on"]
    for name, row in by_controller.items():
        failed = sorted({c for r in row.values() for c in r.failed})
        lines.append(
            f"{name:14}"
            + "".join(f"{_margin_cell(row[n]):>{width}}" for n in parameters)
            + "  "
            + (", ".join(failed) or "-")
        )
    if "latency" in parameters:
        lines.append(
            f"{PARAMETERS['latency'].label}: {PARAMETERS['latency'].meaning.replace(', s,', ',')}"
        )
    return "\n".join(lines)


def _interval_ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.3f} ms"


def _value(v: float | None, unit: str) -> str:
    return "-" if v is None else f"{v:g}{' ' + unit if unit else ''}"


def log_metrics_report(r: LogMetrics, setpoint_unit: str = "m") -> str:
    """The text ``hilbench metrics`` prints."""
    s = r.step
    name = f"{SETPOINT[0]}.{SETPOINT[1]}"
    how = "the first frame that changed it" if s.source == "setpoint" else "given by --step-at"
    lines = [
        f"hilbench metrics: {r.path}, {r.frames} frames of {len(r.ids)} ids",
        (
            f"  step at {s.time_s:.6f} s ({how}): {name} {_value(s.before, setpoint_unit)} -> "
            f"{_value(s.after, setpoint_unit)}"
        ),
    ]
    label = r.signal if r.signal != LEVEL else "bus level"
    if r.metrics is None:
        lines.append(f"  {label:12} {r.refused}")
        lines.append("  paper's criteria: not checked (no figures)")
    else:
        lines.append(metrics_line(label, r.metrics))
        if s.after is None:
            lines.append(f"  paper's criteria: not checked (no {SETPOINT[0]} frame: no target)")
        else:
            lines.append(criteria_line(r.metrics, s.after))
    lines.append("  frames per id:")
    for i in r.ids:
        rate = "-" if i.rate_hz is None else f"{i.rate_hz:.2f}/s"
        lines.append(
            f"    {i.id:>8} {i.name or '(not in the DBC)':16} {i.frames:8d} frames "
            f"{rate:>12}  median interval {_interval_ms(i.median_interval_s)}"
        )
    lines.append("  E2E:" + ("" if r.e2e else " no protected message in the log"))
    for msg, e in r.e2e.items():
        lines.append(
            f"    {msg:16} {e['frames']:8d} frames  counter gaps {e['counter_gaps']}  "
            f"repeats {e['repeats']}  CRC errors {e['crc_errors']}"
        )
    lines.append("  problems:" + ("" if r.problems else " none"))
    lines.extend(f"    {p}" for p in r.problems)
    return "\n".join(lines)


#: How each criterion's slack reads in a report: (label, unit of "to spare", scale).
_CRITERIA_TEXT = {
    "settling_time_s": ("settling", "s", 1.0),
    "overshoot_pct": ("overshoot", "points", 1.0),
    "steady_state_error": ("steady-state error", "% of the step", 100.0),
}


def _cell(v: float | None, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def tune_report(
    result: TuneResult,
    *,
    given: RunResult,
    tuned: RunResult,
    predicted: dict[str, tuple[StepMetrics | None, str | None]],
    margins: list[MarginResult],
    search_s: float,
    margin_skipped: bool = False,
) -> str:
    """``hilbench tune``'s text: the search, the given and the new gains' figures
    (predicted and on the bench), each criterion's slack, the new gains' margins."""
    # Here, not at the top: .tune brings scipy.optimize (a quarter of a second), which
    # every other command importing this module (run, paper, ...) does not use.
    from .tune import CRITERIA, figures, slacks

    s = tuned.scenario
    c = result.config.criteria
    target = s.run.setpoint_m
    level, _ = s.sensor_periods_s()
    ms = 1e3
    lines = [
        f"hilbench tune: ECU period {(s.ecu.period_s or 0) * ms:g} ms, task "
        f"{(s.ecu.phase_s or 0) * ms:g} ms after the sample, sensors {(level or 0) * ms:g} ms, "
        f"{s.run.duration_s:g} s after a {s.run.setpoint_before_m:g} -> {target:g} m step",
        f"  criteria: settling < {c.settling_time_s:g} s, overshoot < {c.overshoot_pct:g} %, "
        f"steady-state error < {c.steady_state_error * 100:g} % of the step",
        "  objective: maximise the smallest normalised slack, (limit - figure) / limit, "
        "over the criteria"
        + (
            f", each the worse of the nominal timing and {result.config.robust_latency_s * ms:g}"
            " ms more wire latency per frame"
            if result.config.robust_latency_s > 0
            else ""
        )
        + " (failing slacks graded: -log(1 - slack))",
    ]
    cfg = result.config
    how = (
        "by prediction (the exact discrete-time loop; a bench run where it does not apply)"
        if result.mode == "prediction"
        else f"by bench runs ({result.mode_reason}; the prediction where it applies)"
    )
    lines.append(
        f"  search {how}: differential evolution, seed {cfg.seed}, popsize "
        f"{result.popsize}, maxiter {result.maxiter}, tol {cfg.tol:g}"
        + (", then Nelder-Mead" if cfg.polish else "")
        + f"; kp {cfg.kp_bounds[0]:g}..{cfg.kp_bounds[1]:g}, ki {cfg.ki_bounds[0]:g}.."
        f"{cfg.ki_bounds[1]:g}, kd {cfg.kd_bounds[0]:g}..{cfg.kd_bounds[1]:g}"
    )
    n = result.evaluations
    refused = f", {n['refused']} refused by the ECU" if n["refused"] else ""
    lines.append(
        f"  evaluated {sum(n.values())} candidates ({n['prediction']} by prediction, "
        f"{n['bench']} by bench runs{refused}"
        + (", each at both timings" if result.config.robust_latency_s > 0 else "")
        + f") in {result.generations} generations, "
        f"{search_s:.1f} s: {result.message}"
    )
    head = f"  {'gains':30}{'':11}{'settling s':>12}{'overshoot %':>13}{'ss error %':>12}  criteria"
    lines += ["", head]
    for key, run, label in (
        ("given", given, f"{given.scenario.label} (given)"),
        ("tuned", tuned, f"{tuned.scenario.label} ({'new' if result.meets else 'best found'})"),
    ):
        pred, why_not = predicted[key]
        rows = [("predicted", pred)] if pred is not None else []
        rows.append(("bench", run.bench))
        for i, (what, m) in enumerate(rows):
            f = figures(m, target)
            sse = None if f["steady_state_error"] is None else 100 * f["steady_state_error"]
            verdict = ""
            if what == "bench":
                failed = [k for k, v in slacks(m, target, c).items() if not v > 0]
                verdict = "met" if not failed else "fails " + ", ".join(failed)
            lines.append(
                f"  {label if i == 0 else '':30}{what:11}{_cell(f['settling_time_s'], 3):>12}"
                f"{_cell(f['overshoot_pct'], 3):>13}{_cell(sse, 4):>12}  {verdict}"
            )
        if pred is None:
            lines.append(f"  {'':30}(no prediction: {why_not})")
    measured = slacks(tuned.bench, target, c)
    limits = {k: getattr(c, k) for k in CRITERIA}
    parts = []
    for k in CRITERIA:
        label, unit, scale = _CRITERIA_TEXT[k]
        v = measured[k]
        amount = abs(v * limits[k] * scale)
        spare = (
            ""
            if not math.isfinite(v)
            else f" ({amount:.3g} {unit} {'to spare' if v > 0 else 'over'})"
        )
        parts.append(f"{label} {v:.3f}{spare}")
    meets = min(measured.values()) > 0
    whose = "the new gains" if meets else "the best found"
    lines += ["", f"  slack of {whose} on the bench: " + ", ".join(parts)]
    robust = result.best.robust
    if robust is not None:
        lines.append(
            f"  slack as the search judged it (the worse of the nominal timing and "
            f"{result.config.robust_latency_s * ms:g} ms more latency): "
            + ", ".join(f"{_CRITERIA_TEXT[k][0]} {robust[k]:.3f}" for k in CRITERIA)
        )
    binding = min(CRITERIA, key=lambda k: measured[k])
    if meets:
        lines.append(f"  nearest to failing: {binding}")
        if margins:
            lines += ["  margin of the new gains (bench runs, hilbench margin's search):"]
            lines += [
                "  " + line
                for line in margin_table(margins, [m.parameter for m in margins]).splitlines()
            ]
        elif margin_skipped:
            lines.append("  margins: not searched (--no-margin)")
    else:
        value = figures(tuned.bench, target)[binding]
        shown = "none" if value is None else f"{value:.4g}"
        lines.append(
            f"  no gains within the bounds met the criteria: {binding} binds (the best found "
            f"has {shown}, the criterion is < {limits[binding]:g})"
        )
    return "\n".join(lines)
