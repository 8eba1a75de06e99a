"""The bench tester: cyclic setpoints, the step on change, and waiting for the ECU to run."""

from __future__ import annotations

import can
import cantools
import pytest

import pump_dbc
from conftest import BENCH_KEY, DBC, sender_frame
from hilbench.errors import ConfigError
from hilbench.tester import Tester as BenchTester  # not "Test*": pytest would collect it

DB = cantools.database.load_file(str(DBC), strict=True)


def _status(t, state):
    m = DB.get_message_by_name("EcuStatus")
    values = {s.name: 0 for s in m.signals} | {"State": state}
    return can.Message(
        timestamp=t, arbitration_id=m.frame_id, is_extended_id=False, data=m.encode(values)
    )


def _setpoints(frames):
    return [
        (round(f.timestamp, 6), DB.decode_message(f.arbitration_id, f.data)["Setpoint"])
        for f in frames
    ]


def _drive(tester, until, status_at):
    """Step the tester at its deadlines; feed it EcuStatus frames (time -> state)."""
    sent = []
    t = tester.next_deadline()
    while t <= until:
        inbox = [_status(ts, st) for ts, st in status_at.items() if ts <= t]
        for ts in [ts for ts in status_at if ts <= t]:
            del status_at[ts]
        sent += tester.step(t, inbox)
        t = tester.next_deadline()
    return sent


def _tester(step_at_s=0.25, setpoint_after_m=1.0, mode="AUTO"):
    """The tester of a 0 -> ``setpoint_after_m`` step, signing with the tests' key."""
    return BenchTester(
        pump_dbc.load(DBC),
        step_at_s=step_at_s,
        setpoint_before_m=0.0,
        setpoint_after_m=setpoint_after_m,
        mode=mode,
        key=BENCH_KEY,
    )


def test_cyclic_then_step_at_once_when_the_ecu_runs():
    tester = _tester()
    sent = _drive(tester, 0.45, {0.0: 1})
    # 100 ms cycle (the DBC's), the step at 0.25 s on change, then the cycle restarts from it.
    assert _setpoints(sent) == [
        (0.0, 0.0),
        (0.1, 0.0),
        (0.2, 0.0),
        (0.25, 1.0),
        (0.35, 1.0),
        (0.45, 1.0),
    ]
    assert tester.step_time_s == 0.25
    modes = {
        DB.decode_message(f.arbitration_id, f.data, decode_choices=False)["Mode"] for f in sent
    }
    assert modes == {1}  # AUTO, looked up by name in the DBC's value table
    # Every command signed with the key, its freshness 1, 2, 3, ...: the frame the DBC's
    # SecOC comment describes, built here with cantools and the CMAC (conftest.sender_frame).
    for k, f in enumerate(sent):
        values = DB.decode_message(f.arbitration_id, f.data, decode_choices=False)
        expected = sender_frame(
            "LevelSetpoint",
            f.timestamp,
            DB,
            Counter=k % 16,
            Freshness=k + 1,
            Setpoint=values["Setpoint"],
            Mode=values["Mode"],
        )
        assert bytes(f.data) == bytes(expected.data)


def test_the_step_waits_for_run():
    """An ECU still in INIT at the step time: the step goes out at the first tick after RUN."""
    tester = _tester()
    sent = _drive(tester, 0.65, {0.0: 0, 0.42: 1})
    assert tester.step_time_s == pytest.approx(0.5)
    assert [s for s in _setpoints(sent) if s[1] == 1.0][0] == (0.5, 1.0)


def test_unknown_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="FAST"):
        _tester(step_at_s=0.1, mode="FAST")


@pytest.mark.parametrize("value", [float("nan"), 5000.0, -1e9])
def test_a_setpoint_the_frame_cannot_carry_is_a_config_error(value):
    with pytest.raises(ConfigError, match="LevelSetpoint.Setpoint"):
        _tester(step_at_s=0.1, setpoint_after_m=value)
