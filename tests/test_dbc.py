"""pump.dbc: loads strictly, dumps cleanly, and no paper case clips any signal."""

from __future__ import annotations

import subprocess
import sys

import can
import cantools
import pytest

from conftest import DBC

#: Signals with a physical value (not flags, enums, counters): these must never clip.
PHYSICAL = (
    "MotorVoltage.Voltage",
    "TankLevel.Level",
    "PumpSpeed.Speed",
    "LevelSetpoint.Setpoint",
    "EcuStatus.ControlError",
    "EcuPidTerms1.PTerm",
    "EcuPidTerms1.ITerm",
    "EcuPidTerms2.DTerm",
    "EcuPidTerms2.Demand",
)
PROTECTED = {"MotorVoltage": 0x100, "TankLevel": 0x110, "PumpSpeed": 0x120}


def test_loads_strict_with_senders_units_and_cycle_times():
    db = cantools.database.load_file(str(DBC), strict=True)
    by_name = {m.name: m for m in db.messages}
    assert set(by_name) == {
        "MotorVoltage",
        "TankLevel",
        "PumpSpeed",
        "LevelSetpoint",
        "EcuStatus",
        "EcuPidTerms1",
        "EcuPidTerms2",
    }
    for name, frame_id in PROTECTED.items():
        m = by_name[name]
        assert m.frame_id == frame_id
        assert {"Crc", "Counter"} <= {s.name for s in m.signals}
        assert m.get_signal_by_name("Crc").start == 0 and m.get_signal_by_name("Crc").length == 8
        assert m.get_signal_by_name("Counter").start == 8
        assert m.get_signal_by_name("Counter").length == 4
        assert m.dbc.attributes["E2EDataID"].value > 0
    assert by_name["MotorVoltage"].senders == ["ECU"]
    assert by_name["TankLevel"].senders == ["PLANT"]
    assert by_name["LevelSetpoint"].senders == ["TESTER"]
    for m in db.messages:
        assert m.cycle_time and m.cycle_time > 0, m.name
        for s in m.signals:
            if s.name not in ("Crc", "Counter"):
                assert s.receivers, (m.name, s.name)
    assert by_name["TankLevel"].get_signal_by_name("Level").unit == "m"
    assert by_name["MotorVoltage"].get_signal_by_name("Voltage").unit == "V"
    assert by_name["PumpSpeed"].get_signal_by_name("Speed").unit == "rad/s"


@pytest.mark.slow
def test_cantools_dump_shows_it():
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    for name in ("MotorVoltage", "TankLevel", "PumpSpeed", "LevelSetpoint", "EcuStatus"):
        assert f"Name:           {name}" in out
    assert "Cycle time:     10 ms" in out


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", ["Open loop", "P 10", "PI 10/10", "PD 10/5", "PID 12/15/3", "PID 9/15/2"]
)
def test_no_signal_clips_in_any_paper_case(paper_run, case):
    """Decode the run's log (python-can reader, cantools decode) and compare to the DBC ranges.

    The paper's ideal derivative at 1 kHz asks for Kd / 1 ms volts for one cycle; the voltage
    signal must carry it, and the status floats must carry the terms.
    """
    out, data = paper_run
    run = next(r for r in data["runs"] if r["name"] == case)
    db = cantools.database.load_file(str(DBC), strict=True)
    lo = {}
    hi = {}
    with can.LogReader(str(out / run["log"])) as reader:
        for msg in reader:
            m = db.get_message_by_frame_id(msg.arbitration_id)
            for name, value in m.decode(msg.data, decode_choices=False).items():
                key = f"{m.name}.{name}"
                lo[key] = min(lo.get(key, value), value)
                hi[key] = max(hi.get(key, value), value)
    for key in PHYSICAL:
        msg_name, sig_name = key.split(".")
        sig = db.get_message_by_name(msg_name).get_signal_by_name(sig_name)
        assert sig.minimum < lo[key] <= hi[key] < sig.maximum, (key, lo[key], hi[key])
        if not sig.is_float:
            # Resolution: one step is at most 1e-4 of the largest value the run carried.
            assert sig.scale <= 1e-4 * max(abs(lo[key]), abs(hi[key])), key
    if not run["open_loop"] and run["kd"]:
        # The derivative kick really is there (and was carried): about Kd * 1 m / 1 ms.
        assert hi["MotorVoltage.Voltage"] > 0.8 * run["kd"] / 0.001
        assert hi["EcuPidTerms2.DTerm"] == pytest.approx(run["kd"] / 0.001, rel=1e-6)
