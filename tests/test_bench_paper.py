"""``hilbench paper`` at the paper preset (1 ms ECU period) against the continuous reference."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hilbench.reference import reference_metrics

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios

CLOSED_LOOP = ["P 10", "PI 10/10", "PD 10/5", "PID 12/15/3", "PID 9/15/2"]
KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state")


def _runs(paper_run):
    return {r["name"]: r for r in paper_run[1]["runs"]}


def test_json_has_the_promised_shape(paper_run):
    out, data = paper_run
    assert data["settings"]["ecu"]["period_s"] == 0.001  # the paper preset
    assert data["settings"]["sensors"]["level_period_s"] == 0.001  # following the ECU
    assert data["settings"]["run"]["duration_s"] == 10.0
    names = [r["name"] for r in data["runs"]]
    assert names == ["Open loop", *CLOSED_LOOP]
    for run in data["runs"]:
        for block in ("paper", "reference", "bench"):
            assert set(run[block]) >= set(KEYS)
        assert set(run["meets_criteria"]) == {"reference", "bench"}
        log = out / run["log"]
        assert not Path(run["log"]).is_absolute() and log.is_file()
        if run["open_loop"]:
            assert run["kp"] is run["ki"] is run["kd"] is None
        else:
            assert all(isinstance(run[k], float) for k in ("kp", "ki", "kd"))
    assert (out / "paper.png").stat().st_size > 10_000


@pytest.mark.parametrize("name", CLOSED_LOOP)
def test_bench_agrees_with_reference_at_1ms(paper_run, name):
    """Overshoot within 1 pp, rise and settling within 5 %, steady state within 0.005."""
    run = _runs(paper_run)[name]
    # The reference recomputed here, not read back from the JSON under test.
    ref = reference_metrics(run["kp"], run["ki"], run["kd"])
    bench = run["bench"]
    assert abs(bench["overshoot_pct"] - ref.overshoot_pct) <= 1.0
    assert bench["rise_time_s"] == pytest.approx(ref.rise_time_s, rel=0.05)
    assert bench["settling_time_s"] == pytest.approx(ref.settling_time_s, rel=0.05)
    assert abs(bench["steady_state"] - ref.steady_state) <= 0.005


def test_open_loop_settles_at_0495(paper_run):
    run = _runs(paper_run)["Open loop"]
    # Pm(0) G(0) = Kt / (R b + Kt Ke) * Rf / Kf = 0.1 / 0.101 * 0.5
    assert run["bench"]["steady_state"] == pytest.approx(0.1 / 0.101 * 0.5, abs=0.001)
    assert round(run["bench"]["steady_state"], 3) == 0.495
    assert run["meets_criteria"] == {"reference": False, "bench": False}


def test_verdicts_follow_the_paper(paper_run):
    """Only the two PIDs meet settling < 2 s, overshoot < 5 %, error < 1 % (the paper's text)."""
    runs = _runs(paper_run)
    for name, run in runs.items():
        expected = name.startswith("PID")
        assert run["meets_criteria"]["bench"] is expected, name
        assert run["meets_criteria"]["reference"] is expected, name


def test_bench_counts_no_faults(paper_run):
    """A clean run: nothing rejected, nothing ignored, no output limited, no sensor clipped."""
    for run in paper_run[1]["runs"]:
        assert run["ecu"]["rejected"] == {}
        assert run["ecu"]["ignored_frames"] == 0
        assert run["ecu"]["output_limited_cycles"] == 0
        assert run["ecu"]["diagnostics_clipped"] == 0
        assert run["plant"]["rejected"] == {}
        assert run["plant"]["sensor_clipped"] == 0
        # 1 ms ECU over 10.5 s: 10501 control cycles, one voltage frame each.
        assert run["ecu"]["control_cycles"] == 10501
        assert run["frames"]["MotorVoltage"] == 10501
        assert run["frames"]["TankLevel"] == 10501
        assert not math.isnan(run["step_time_s"]) and run["step_time_s"] == 0.5
