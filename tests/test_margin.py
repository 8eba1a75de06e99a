"""``hilbench margin``: the search brackets the change of verdict, and the bench agrees.

Two kinds of test:

- the search itself, against a stand-in for the bench whose verdict changes at a known
  value (said so in each test: these are about the bisection, not the bench);
- the real bench: run it just inside and just outside a reported margin and check the
  verdicts flip (the issue's "margin results bracket a known case").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import pytest

from firmware_sim import EcuConfig
from hilbench.cli import main
from hilbench.margin import PARAMETERS, find_margin
from hilbench.metrics import PAPER_CRITERIA, StepMetrics
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig

# The paper preset: sensors follow the ECU period (unset), the task at the sampling instant.
PID = Scenario(
    name="PID 9/15/2",
    ecu=EcuConfig(kp=9, ki=15, kd=2, period_s=0.001, phase_s=0.0),
    run=RunConfig(duration_s=4.0),
)


def _periods(s):
    """(ECU, level, speed) periods of the run ``s`` describes."""
    r = s.resolved()
    return r.ecu.period_s, r.sensors.level_period_s, r.sensors.speed_period_s


@dataclass
class _Result:
    bench: StepMetrics


def _stand_in(fails_when):
    """A stand-in for ``run_scenario`` (the search is under test, not the bench): overshoot
    10 % where ``fails_when(scenario)``, else 1 %; everything else meets the criteria."""
    calls = []

    def run(scenario, log):
        calls.append(scenario)
        over = 10.0 if fails_when(scenario) else 1.0
        return _Result(StepMetrics(0.2, 1.0, over, 1.0, 1.0 + over / 100, 0.3, 0.0))

    return run, calls


@pytest.mark.parametrize("threshold", [0.0033, 0.0123, 0.0021])
def test_period_bracket_contains_the_known_threshold(threshold):
    run, calls = _stand_in(lambda s: s.ecu.period_s > threshold)
    r = find_margin(PID, PARAMETERS["period"], tolerance=0.01, run=run)
    assert r.passes <= threshold < r.fails
    assert (r.fails - r.passes) <= 0.01 * r.fails
    assert r.failed == ["overshoot_pct"] and r.monotonic
    # the sensors followed the ECU period (the paper preset samples at it)
    assert all(len(set(_periods(s))) == 1 for s in calls)
    # scan 1, 2, 4, ... ms then bisect: a handful of runs, not a grid
    assert len(calls) < 20


def test_latency_bracket_is_absolute_and_starts_from_zero():
    threshold = 0.0047
    run, calls = _stand_in(lambda s: s.wire is not None and s.wire.latency_s > threshold)
    r = find_margin(PID, PARAMETERS["latency"], tolerance=1e-5, run=run)
    assert r.base == 0.0
    assert r.passes <= threshold < r.fails and r.fails - r.passes <= 1e-5
    # a scenario without a wire gets a pure latency: no bitrate, nothing else changes
    wired = [s.wire for s in calls if s.wire is not None]
    assert wired and all(w.bitrate is None and w.jitter_s == 0 and w.loss == 0 for w in wired)


def test_a_base_that_fails_is_reported_not_searched():
    run, calls = _stand_in(lambda s: True)
    r = find_margin(PID, PARAMETERS["period"], run=run)
    assert r.passes is None and r.fails is None and r.failed == ["overshoot_pct"]
    assert len(calls) == 1


def test_no_failure_up_to_the_limit():
    run, _ = _stand_in(lambda s: False)
    r = find_margin(PID, PARAMETERS["period"], run=run)
    assert r.fails is None and r.passes == PARAMETERS["period"].limit


def test_a_verdict_that_changes_twice_is_flagged():
    # fails in a window (3-3.9 ms) that the scan (1, 2, 4, 8, 16 ms) steps over, and above
    # 9 ms: the bisection finds 9 ms; a verification run at 1 + 8k/6 ms = 3.67 ms fails, so
    # the margin moves below the window and is searched again there: 3 ms
    run, _ = _stand_in(lambda s: 0.003 < s.ecu.period_s < 0.0039 or s.ecu.period_s > 0.009)
    r = find_margin(PID, PARAMETERS["period"], tolerance=0.01, verify=5, run=run)
    assert not r.monotonic
    assert r.passes <= 0.003 < r.fails and r.fails - r.passes <= 0.01 * r.fails
    # conservative: every run tried at or below the margin passed
    assert all(t.meets for t in r.trials if t.value <= r.passes)


@pytest.mark.parametrize("tol", [0.0, -1.0, 1.5, math.nan])
def test_bad_tolerance_is_one_clear_error(tol):
    from hilbench.errors import ConfigError

    with pytest.raises(ConfigError, match="tolerance for period"):
        find_margin(PID, PARAMETERS["period"], tolerance=tol, run=_stand_in(lambda s: False)[0])


def _meets(scenario, tmp_path):
    r = run_scenario(scenario, tmp_path / "check.log")
    return PAPER_CRITERIA.met(r.bench, scenario.run.setpoint_m), r.bench


@pytest.mark.slow
@pytest.mark.parametrize("name", ["period", "latency", "resolution"])
def test_bench_verdict_flips_across_the_reported_margin(name, tmp_path):
    """The real bench, PID 9/15/2 from the paper preset: a run at the margin's passing end
    meets the criteria and a run at its failing end does not; both ends are tolerance-close."""
    p = PARAMETERS[name]
    tol = 0.05 if p.relative else 2e-5
    r = find_margin(PID, p, tolerance=tol, verify=2)
    assert r.passes is not None and r.fails is not None, r.to_dict()
    inside, bench_in = _meets(p.set(PID, r.passes), tmp_path)
    outside, bench_out = _meets(p.set(PID, r.fails), tmp_path)
    assert inside and not outside, (bench_in, bench_out)
    assert r.fails - r.passes <= (tol * r.fails if p.relative else tol)
    # what the search says failed is what failed in the run at the failing end
    missed = [k for k, ok in PAPER_CRITERIA.check(bench_out, PID.run.setpoint_m).items() if not ok]
    assert missed == r.failed
    # conservative: every run the search tried at or below the margin passed
    assert all(t.meets for t in r.trials if t.value <= r.passes)


@pytest.mark.slow
def test_margin_command_prints_the_table_and_writes_json(tmp_path, capsys):
    status = main(
        [
            "margin",
            "--controller",
            "PID 9/15/2",
            "--controller",
            "P 10",
            "--parameters",
            "period",
            "--tolerance",
            "period=0.05",
            "--verify",
            "0",
            "--duration",
            "3",
            "--jobs",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert status == 0
    out = capsys.readouterr().out
    assert "PID 9/15/2" in out and "P 10" in out and "fails at base" in out
    data = json.loads((tmp_path / "margin.json").read_text())
    rows = {m["controller"]: m for m in data["margins"]}
    assert rows["P 10"]["passes"] is None  # P alone leaves a steady-state error of 1/11
    assert "steady_state_error" in rows["P 10"]["failed"]
    pid = rows["PID 9/15/2"]
    assert pid["passes"] < pid["fails"] and data["tolerance"] == {"period": 0.05}
    # every trial is in the JSON, and the bracket's ends are among them with their verdicts
    verdict = {t["value"]: t["meets"] for t in pid["trials"]}
    assert verdict[pid["passes"]] and not verdict[pid["fails"]]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--parameters", "speed"], "--parameters: expected a comma-separated list"),
        (["--tolerance", "period"], "--tolerance: expected PARAMETER=VALUE"),
        (["--tolerance", "period=abc"], "--tolerance: expected a number"),
        (["--tolerance", "period=2"], "--tolerance period: must be in (0, 1)"),
        (["--tolerance", "latency=-1"], "--tolerance latency: must be a positive number"),
        (["--controller", "PID 1/2/3"], "--controller: invalid choice"),
        (["--verify", "-1"], "--verify: must be from 0 to 100"),
    ],
)
def test_bad_options_are_one_line(argv, needle, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        status = main(["margin", *argv, "--out", str(tmp_path)])
        raise SystemExit(status)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err, err


def test_set_period_keeps_independent_sensor_periods():
    s = PID.with_settings([("sensors.level_period_s", 0.0005), ("sensors.speed_period_s", 0.002)])
    t = PARAMETERS["period"].set(s, 0.004)
    assert _periods(t) == (0.004, 0.0005, 0.002)


@pytest.mark.slow
def test_period_margin_brackets_where_the_analytic_prediction_crosses_the_criterion():
    """A known case from an independent oracle: hilbench.predict (the exact discrete loop,
    no bench run) gives PID 12/15/3's overshoot as a function of the period; the bench's
    margin must bracket the period where that crosses the paper's 5 %."""
    from scipy.optimize import brentq

    from hilbench.predict import predict

    base = PID.with_settings(
        [("name", "PID 12/15/3"), ("ecu.kp", 12), ("ecu.ki", 15), ("ecu.kd", 3)]
    )
    p = PARAMETERS["period"]

    def overshoot_minus_5(period_s):
        return predict(p.set(base, period_s)).metrics.overshoot_pct - 5.0

    crossing = brentq(overshoot_minus_5, 0.001, 0.003, xtol=1e-7)
    r = find_margin(base, p, tolerance=0.01, verify=1)
    assert r.failed == ["overshoot_pct"]
    assert r.passes <= crossing + 1e-6 and crossing - 1e-6 <= r.fails, (r.passes, crossing, r.fails)


@pytest.mark.slow
def test_the_latency_margin_is_the_wires_latency_per_frame_and_says_so():
    """The latency's values are ``wire.latency_s`` as set (the base's own included), not an
    amount added to the base; every frame gets it, so the loop's sensor-to-actuator delay
    is, by hand, at a 1 ms ECU whose task runs at the sampling instant: the level frame
    arrives L after its sample and is used at the next control cycle, ceil(L / 1 ms) ms
    after it, and the voltage command arrives L after that cycle."""
    from hilbench.margin import MarginResult
    from hilbench.predict import loop_timing
    from hilbench.reporting import margin_table

    latency = PARAMETERS["latency"]
    based = latency.set(PID, 0.005)
    run, calls = _stand_in(lambda s: s.wire.latency_s > 0.008)  # the search, not the bench
    r = find_margin(based, latency, tolerance=1e-4, verify=0, run=run)
    assert r.base == 0.005 and r.passes <= 0.008 < r.fails  # absolute, not 0.003 "added"
    assert calls[0].wire.latency_s == 0.005
    for value, delay_ms in ((0.001, 1 + 1), (0.0025, 3 + 2.5), (0.004, 4 + 4)):
        timing = loop_timing(latency.set(PID, value))
        assert timing.delay_ns == round(delay_ms * 1e6), value
    # The words: the column, the table's note, the JSON's meaning.
    assert latency.label == "wire latency per frame"
    result = MarginResult("PID 9/15/2", "latency", 0.0, 1e-5, 0.0037, 0.00371, ["x"], True)
    table = margin_table([result], ["latency"])
    assert "wire latency per frame (ms)" in table.splitlines()[0]
    assert "added latency" not in table
    assert "wire.latency_s" in table and "twice" in table
    meaning = result.to_dict()["meaning"]
    assert "wire.latency_s" in meaning and "the base's included" in meaning
    assert MarginResult.from_dict(result.to_dict()).passes == 0.0037
