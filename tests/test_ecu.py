"""The pump ECU application (firmware_sim.ecu), driven frame by frame with the real DBC codec.

The frames are built in the tests with cantools straight from the DBC (not with the ECU's
own codec), so the ECU is checked against the contract, not against itself.
"""

from __future__ import annotations

import can
import cantools
import pytest

import pump_dbc
from conftest import DBC, sender_frame
from firmware_sim import EcuConfig, EcuState, Mode, PumpEcu

DB = cantools.database.load_file(str(DBC), strict=True)


def _frame(name, t, **values):
    """A frame as another node would send it (conftest.sender_frame)."""
    return sender_frame(name, t, DB, **values)


def _decode(msgs, name):
    m = DB.get_message_by_name(name)
    return [
        DB.decode_message(x.arbitration_id, x.data, decode_choices=False)
        for x in msgs
        if x.arbitration_id == m.frame_id
    ]


def _ecu(**kw):
    return PumpEcu(
        pump_dbc.load(DBC),
        EcuConfig(**({"kp": 12, "ki": 15, "kd": 3, "period_s": 0.001, "phase_s": 0.0} | kw)),
    )


def test_commands_zero_volts_until_a_level_frame_arrives():
    ecu = _ecu()
    out = ecu.step(0.0, [_frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=1)])
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == 0.0
    status = _decode(out, "EcuStatus")[0]
    assert status["State"] == EcuState.INIT and status["FaultNoLevel"] == 1


def test_runs_the_pid_on_the_level_error():
    """First cycle: e = 1 - 0.25 = 0.75; P = 9, I = 15*0.75*0.001 = 0.01125, D = 0 (first)."""
    ecu = _ecu()
    out = ecu.step(
        0.0,
        [
            _frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=1),
            _frame("TankLevel", 0.0, Counter=0, Level=0.25),
        ],
    )
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == pytest.approx(9.01125, abs=1e-4)
    status = _decode(out, "EcuStatus")[0]
    assert status["State"] == EcuState.RUN and status["Mode"] == Mode.AUTO
    assert status["ControlError"] == pytest.approx(0.75)
    terms = _decode(out, "EcuPidTerms1")[0]
    assert terms["PTerm"] == pytest.approx(9.0) and terms["ITerm"] == pytest.approx(0.01125)
    # Next cycle, level 0.35: e = 0.65; P = 7.8; I = 0.01125 + 0.00975; D = 3 * -0.1 / 0.001
    out = ecu.step(0.001, [_frame("TankLevel", 0.001, Counter=1, Level=0.35)])
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == pytest.approx(7.8 + 0.021 - 300, abs=1e-4)


def test_open_loop_and_stop_modes():
    ecu = _ecu()
    out = ecu.step(
        0.0,
        [
            _frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=2),
            _frame("TankLevel", 0.0, Counter=0, Level=0.3),
        ],
    )
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == pytest.approx(1.0)  # 1 V per m
    out = ecu.step(
        0.001, [_frame("LevelSetpoint", 0.001, Setpoint=1.0, Mode=0, Counter=1, Freshness=2)]
    )
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == 0.0


def test_control_period_and_status_cycle():
    """1 ms control: a voltage frame each ms, status frames each 10 ms (their DBC cycle)."""
    ecu = _ecu()
    sent = []
    t = 0.0
    while t <= 0.0205:
        sent += ecu.step(t, [])
        t = ecu.next_deadline()
    assert [round(m.timestamp, 6) for m in sent if m.arbitration_id == 0x100] == [
        round(k * 0.001, 6) for k in range(21)
    ]
    assert [round(m.timestamp, 6) for m in sent if m.arbitration_id == 0x300] == [0.0, 0.01, 0.02]
    counters = [
        DB.decode_message(0x100, m.data)["Counter"] for m in sent if m.arbitration_id == 0x100
    ]
    assert counters == [k % 16 for k in range(21)]
    # A 20 ms ECU sends its status every cycle (the 10 ms cycle cannot be kept).
    slow = _ecu(period_s=0.02)
    assert slow.status_period_ns == 20_000_000


def test_bad_frames_are_counted_not_used():
    ecu = _ecu()
    good = _frame("TankLevel", 0.0, Counter=0, Level=0.5)
    corrupt = can.Message(
        timestamp=0.0,
        arbitration_id=0x110,
        is_extended_id=False,
        data=bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:]),
    )
    short = can.Message(timestamp=0.0, arbitration_id=0x110, is_extended_id=False, data=b"\x00")
    stranger = can.Message(timestamp=0.0, arbitration_id=0x7FF, is_extended_id=False, data=b"")
    out = ecu.step(
        0.0, [corrupt, short, stranger, _frame("LevelSetpoint", 0.0, Setpoint=0.1, Mode=1)]
    )
    assert ecu.level_m is None and ecu.state is EcuState.INIT  # nothing valid yet
    assert ecu.counters.rejected == {"TankLevel:wrong_crc": 1, "TankLevel:wrong_length": 1}
    assert ecu.counters.ignored_frames == 1
    status = _decode(out, "EcuStatus")[0]
    assert status["FaultRxCrc"] == 1 and status["RxErrorCount"] == 2
    ecu.step(0.001, [good, good])  # the second is a repeat: stale
    assert ecu.level_m == pytest.approx(0.5)
    assert ecu.counters.rejected["TankLevel:repeated"] == 1


def test_voltage_limits_clip_and_flag():
    ecu = _ecu(limits_v=(0.0, 24.0))
    out = ecu.step(
        0.0,
        [
            _frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=1),
            _frame("TankLevel", 0.0, Counter=0, Level=0.0),
        ],
    )
    out = ecu.step(0.001, [_frame("TankLevel", 0.001, Counter=1, Level=-0.01)])
    assert _decode(out, "MotorVoltage")[0]["Voltage"] == 24.0
    assert ecu.counters.output_limited_cycles == 1


@pytest.mark.parametrize("period", [0.0, -0.01])
def test_bad_period_is_a_value_error(period):
    with pytest.raises(ValueError, match="period"):
        _ecu(period_s=period)


def test_a_setpoint_with_an_unknown_mode_is_refused_and_counted():
    """pump.dbc's 2-bit Mode carries only the four modes; a variant with a 3-bit Mode can
    carry 7, which fits the signal but is no mode: refused, counted, ignored."""
    text = DBC.read_text()
    for a, b in (
        (" SG_ Mode : 12|2@1+ (1,0) [0|3]", " SG_ Mode : 12|3@1+ (1,0) [0|7]"),
        (
            ' SG_ Setpoint : 14|18@1- (0.0001,0) [-13|13] "m"',
            ' SG_ Setpoint : 15|17@1- (0.0001,0) [-6|6] "m"',
        ),
    ):
        assert a in text
        text = text.replace(a, b)
    db = cantools.database.load_string(text, strict=True)
    bad = sender_frame("LevelSetpoint", 0.0, db, Setpoint=0.7, Mode=7, Counter=1, Freshness=2)
    ecu = PumpEcu(db, EcuConfig(kp=12, ki=15, kd=3, period_s=0.001, phase_s=0.0))
    ecu.step(0.0, [sender_frame("LevelSetpoint", 0.0, db, Setpoint=0.2, Mode=1), bad])
    assert ecu.counters.rejected == {"LevelSetpoint:bad_mode": 1}
    assert ecu.mode is Mode.AUTO and ecu.setpoint_m == pytest.approx(0.2)
    assert ecu.counters.accepted["LevelSetpoint"] == 1


def test_a_late_control_task_skips_missed_cycles_and_counts_them():
    """Real time on a busy machine: the 0.01 s cycle runs at 0.045 s, once; the 0.02, 0.03
    and 0.04 s cycles are skipped and counted (no burst), and the grid stays the same."""
    ecu = _ecu(period_s=0.01)
    ecu.step(0.0, [_frame("TankLevel", 0.0, Counter=0, Level=0.0)])
    out = ecu.step(0.045, [])
    assert len(_decode(out, "MotorVoltage")) == 1
    assert ecu.counters.overruns == 3
    assert ecu.next_deadline() == pytest.approx(0.05)
    assert ecu.counters.control_cycles == 2


def test_phase_moves_the_control_task_within_its_period():
    ecu = _ecu(period_s=0.01, phase_s=0.001)
    assert ecu.next_deadline() == pytest.approx(0.001)
    assert ecu.step(0.0, [_frame("TankLevel", 0.0, Counter=0, Level=0.1)]) == []  # not due
    out = ecu.step(0.001, [])
    assert [round(m.timestamp, 6) for m in out if m.arbitration_id == 0x100] == [0.001]
    assert ecu.next_deadline() == pytest.approx(0.011)


@pytest.mark.parametrize("phase", [-0.001, 0.01, float("nan")])
def test_phase_outside_the_period_is_a_value_error(phase):
    with pytest.raises(ValueError, match="phase"):
        _ecu(period_s=0.01, phase_s=phase)
