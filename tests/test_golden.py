"""Golden logs: each scenario of tests/golden/manifest.json run now against the log it wrote
when the golden files were made (``python tools/regen_golden.py``, on purpose only).

A failure's message is the ``hilbench diff`` report: which signal changed, from when, by
how much. If the change is intended, regenerate and commit the files with the reason."""

from __future__ import annotations

import json
import sys

import pytest

from conftest import ROOT
from hilbench.dbc import load_dbc
from hilbench.diff import diff_logs
from hilbench.scenario import run_scenario

sys.path.insert(0, str(ROOT / "tools"))
from regen_golden import GOLDEN, GOLDEN_DIR, MANIFEST, golden_scenario

ENTRIES = json.loads(MANIFEST.read_text())["logs"]


def test_the_manifest_is_the_tools_list():
    assert [(e["file"], e["hilbench_run"]) for e in ENTRIES] == [(f, a) for f, _, a in GOLDEN]
    for e in ENTRIES:
        assert (GOLDEN_DIR / e["file"]).stat().st_size < 64_000  # small text, reviewable


@pytest.mark.parametrize("entry", ENTRIES, ids=[e["file"] for e in ENTRIES])
def test_scenario_reproduces_its_golden_log(tmp_path, entry):
    log = run_scenario(golden_scenario(entry["hilbench_run"]), tmp_path / "now.log").log
    report = diff_logs(GOLDEN_DIR / entry["file"], log, load_dbc())
    assert report.same, report.text()


def test_a_changed_derivative_filter_fails_with_the_signal_and_the_instant(tmp_path):
    """PID 12/15/3 with a 10 ms derivative filter instead of none. Until the step the error
    is 0 (setpoint 0, level 0), so every term is 0 with or without a filter. The step goes
    out at 0.5 s; the ECU's first control cycle after it is at 0.501 s (period 10 ms, phase
    1 ms): e = 1 m. Unfiltered D = Kd e / T = 300 V; filtered (backward Euler of
    Kd s / (Tf s + 1)) D = Kd e / (Tf + T) = 150 V; both add Kp e = 12 V and Ki e T = 0.15 V."""
    entry = next(e for e in ENTRIES if e["file"] == "pid-12-15-3.log")
    scenario = golden_scenario(entry["hilbench_run"]).with_settings(
        [("ecu.derivative_filter_s", 0.01)]
    )
    log = run_scenario(scenario, tmp_path / "changed.log").log
    report = diff_logs(GOLDEN_DIR / entry["file"], log, load_dbc())
    assert not report.same
    text = report.text()
    voltage = next(
        s for m in report.messages for s in m.signals if s.qualified == "MotorVoltage.Voltage"
    )
    assert voltage.first_s == pytest.approx(0.501, abs=1e-9)
    assert voltage.first_a == pytest.approx(312.15, abs=1e-4)
    assert voltage.first_b == pytest.approx(162.15, abs=1e-4)
    assert "MotorVoltage.Voltage" in text and "first at t = 0.501000 s" in text
    assert "Voltage: first divergence at t = 0.501000 s (A 312.15, B 162.15)" in text
    # And the golden test's assertion would carry exactly this report:
    with pytest.raises(AssertionError, match=r"MotorVoltage\.Voltage"):
        assert report.same, text


def test_a_changed_gain_fails_too(tmp_path):
    """Kp 12 -> 13 on PID 12/15/3: the same first instant (error 0 before the step), the
    voltage 1 V higher there (Kp e, e = 1 m)."""
    entry = next(e for e in ENTRIES if e["file"] == "pid-12-15-3.log")
    scenario = golden_scenario(entry["hilbench_run"]).with_settings([("ecu.kp", 13.0)])
    report = diff_logs(
        GOLDEN_DIR / entry["file"], run_scenario(scenario, tmp_path / "k.log").log, load_dbc()
    )
    first = report.diverging_signals()[0]
    assert first.first_s == pytest.approx(0.501, abs=1e-9)
    voltage = next(s for s in report.diverging_signals() if s.qualified == "MotorVoltage.Voltage")
    assert voltage.first_b - voltage.first_a == pytest.approx(1.0, abs=1e-4)
