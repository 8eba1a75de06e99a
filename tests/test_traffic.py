"""hilbench.traffic on hand-made traffic: every figure worked by hand."""

from __future__ import annotations

import pump_dbc
import pytest
from conftest import DBC

from hilbench.traffic import summary_us, traffic_stats

DB = pump_dbc.load(DBC)
LEVEL, VOLT, STATUS = 0x110, 0x100, 0x300


def _payload(counter):
    return bytes([0, counter & 0x0F, 0, 0, 0, 0, 0, 0])


def test_counts_gaps_jitter_and_latency_by_hand():
    # Level at 0, 10, 20, 30 ms with counters 0, 1, 3 (one lost), 3 (repeated);
    # voltage 0.2 ms after each level, except the third, 0.5 ms after; a status frame.
    frames = [
        (0.0000, LEVEL, _payload(0)), (0.0002, VOLT, _payload(0)),
        (0.0100, LEVEL, _payload(1)), (0.0102, VOLT, _payload(1)),
        (0.0150, STATUS, bytes(8)),
        (0.0200, LEVEL, _payload(3)), (0.0205, VOLT, _payload(2)),
        (0.0300, LEVEL, _payload(3)), (0.0302, VOLT, _payload(3)),
        (0.0310, 0x7FF, b""),
    ]
    s = traffic_stats(frames, DB, ecu_period_s=0.01)
    assert s["frames"] == {"TankLevel": 4, "MotorVoltage": 4, "EcuStatus": 1, "0x7FF": 1}
    assert s["frames_lost"] == {"TankLevel": 1}
    assert s["frames_repeated"] == {"TankLevel": 1}
    # Voltage intervals 10.0, 10.3, 9.7 ms: deviations 0, 300, 300 us.
    j = s["ecu_period_jitter_us"]
    assert j["n"] == 3 and j["max"] == pytest.approx(300, abs=1e-6)
    assert j["p50"] == pytest.approx(300, abs=1e-6)
    # Latencies 200, 200, 500, 200 us.
    lat = s["sensor_to_actuator_latency_us"]
    assert lat["n"] == 4 and lat["p50"] == pytest.approx(200) and lat["max"] == pytest.approx(500)
    assert s["stale_commands"] == 0


def test_a_command_from_an_old_sample_is_stale():
    """Level at 0 and 10 ms; the second command goes out at 9.9 ms, before the 10 ms sample:
    9.7 ms after the last level frame, more than half the 10 ms period."""
    frames = [(0.0, LEVEL, _payload(0)), (0.0002, VOLT, _payload(0)),
              (0.0099, VOLT, _payload(1)), (0.0100, LEVEL, _payload(1))]
    assert traffic_stats(frames, DB, ecu_period_s=0.01)["stale_commands"] == 1


def test_empty_series():
    assert summary_us([]) == {"p50": None, "p99": None, "max": None, "n": 0}
    assert traffic_stats([], DB)["frames"] == {}
