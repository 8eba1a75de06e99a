"""hilbench.traffic on hand-made traffic: every figure worked by hand."""

from __future__ import annotations

import pytest

import pump_dbc
from conftest import DBC
from hilbench.traffic import TrafficStats, traffic_stats

DB = pump_dbc.load(DBC)
LEVEL, VOLT, STATUS = 0x110, 0x100, 0x300


def _payload(counter):
    return bytes([0, counter & 0x0F, 0, 0, 0, 0, 0, 0])


def test_counts_gaps_jitter_and_latency_by_hand():
    # Level at 0, 10, 20, 30 ms with counters 0, 1, 3 (one lost), 3 (repeated);
    # voltage 0.2 ms after each level, except the third, 0.5 ms after; a status frame.
    frames = [
        (0.0000, LEVEL, _payload(0)),
        (0.0002, VOLT, _payload(0)),
        (0.0100, LEVEL, _payload(1)),
        (0.0102, VOLT, _payload(1)),
        (0.0150, STATUS, bytes(8)),
        (0.0200, LEVEL, _payload(3)),
        (0.0205, VOLT, _payload(2)),
        (0.0300, LEVEL, _payload(3)),
        (0.0302, VOLT, _payload(3)),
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
    frames = [
        (0.0, LEVEL, _payload(0)),
        (0.0002, VOLT, _payload(0)),
        (0.0099, VOLT, _payload(1)),
        (0.0100, LEVEL, _payload(1)),
    ]
    assert traffic_stats(frames, DB, ecu_period_s=0.01)["stale_commands"] == 1


def test_empty_traffic():
    s = traffic_stats([], DB)
    assert s["frames"] == {} and s["stale_commands"] is None and s["ecu_period_s"] is None
    assert s["sensor_to_actuator_latency_us"] == {"p50": None, "p99": None, "max": None, "n": 0}


def test_an_unknown_period_is_the_median_interval():
    """Nodes someone else started: intervals 10, 10, 12, 10 ms -> period 10 ms; deviations
    0, 0, 2000, 0 us; the 12 ms one is 2 ms late (max), and no command is stale."""
    times = [0.0, 0.010, 0.020, 0.032, 0.042]
    frames = []
    for k, t in enumerate(times):
        frames += [(t, LEVEL, _payload(k)), (t + 0.001, VOLT, _payload(k))]
    s = traffic_stats(frames, DB)
    assert s["ecu_period_s"] == pytest.approx(0.010)
    j = s["ecu_period_jitter_us"]
    assert (j["n"], j["p50"], j["max"]) == (4, 0.0, pytest.approx(2000))
    assert s["stale_commands"] == 0 and s["sensor_to_actuator_latency_us"]["p50"] == 1000.0


def test_streamed_frames_keep_no_memory_per_frame():
    """A long run: 100 000 frames leave the same state as 1 000 (fixed-size histograms)."""
    import sys

    def size(n):
        stats = TrafficStats(DB, ecu_period_s=0.01)
        for k in range(n):
            t = k * 0.005
            stats.add(t, LEVEL if k % 2 == 0 else VOLT, _payload(k // 2))
        return sum(sys.getsizeof(v) for v in vars(stats).values()), stats.result()

    small, _ = size(1_000)
    large, r = size(100_000)
    assert large == small
    assert r["frames"] == {"TankLevel": 50_000, "MotorVoltage": 50_000}
    assert r["ecu_period_jitter_us"]["max"] == pytest.approx(0, abs=1)


def test_stale_is_judged_beyond_the_ecus_phase():
    """1 kHz, the ECU's task 0.5 ms after the sample: commands 0.55 ms after their sample
    are fresh (a little late), one 1.55 ms after it was computed from the sample before."""
    frames = []
    for k in range(4):
        t = k * 0.001
        frames.append((t, LEVEL, _payload(k)))
        if k != 2:
            frames.append((t + 0.00055, VOLT, _payload(k)))
    frames.append((0.00355 + 0.001, VOLT, _payload(4)))  # 1.55 ms after the last sample
    s = traffic_stats(frames, DB, ecu_period_s=0.001, ecu_phase_s=0.0005)
    assert s["stale_commands"] == 1
    assert s["sensor_to_actuator_latency_us"]["p50"] == 550.0
