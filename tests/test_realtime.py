"""nodekit.RealTimeRunner on its own: the lateness histogram and the stop event.

The closed loop in real time, compared with virtual time, is in test_run_command.py
(``hilbench run --realtime``, threads on python-can's virtual bus and processes on a
remote bus), where the recorded traffic says whether the host kept up.
"""

from __future__ import annotations

import threading

import pytest

import pump_dbc
from firmware_sim import EcuConfig, PumpEcu
from nodekit import RealTimeRunner, open_bus


def test_timing_stats_percentiles_by_hand():
    """Lateness 0..99 us, one step each: p50 = 49 us (rank 49.5 -> bin 49), p99 = 98 us."""
    from nodekit import TimingStats

    stats = TimingStats()
    for us in range(100):
        stats.record(us * 1000 + 500)  # 0.5 us into each 1 us bin
    stats.record(-5_000)  # early (cannot happen, but must not break): counted as 0
    assert stats.steps == 101
    assert stats.percentile_us(50) == 49.0
    assert stats.percentile_us(99) == 98.0
    assert stats.max_late_ns == 99_500
    assert stats.to_dict()["lateness_us"]["max"] == 99.5


@pytest.mark.slow
def test_stop_ends_a_run_promptly():
    """The stop event (what a SIGTERM handler sets) ends run() within a deadline or so, and
    the first-step hook fires once, after the first step."""
    import time

    db = pump_dbc.load()
    ecu = PumpEcu(db, EcuConfig(kp=1, ki=0, kd=0, period_s=0.01, phase_s=0.0))
    first = threading.Event()
    with open_bus("virtual:rt-stop") as bus:
        runner = RealTimeRunner(ecu, bus, align_s=None)
        steps_at_first: list[int] = []

        def on_first_step():
            steps_at_first.append(runner.stats.steps)
            first.set()

        runner.on_first_step = on_first_step
        thread = threading.Thread(target=runner.run)
        t0 = time.monotonic()
        thread.start()
        assert first.wait(30)  # the event, with a deadline generous to a loaded host
        time.sleep(0.3)
        runner.stop.set()
        thread.join(timeout=30)
        elapsed = time.monotonic() - t0
        assert not thread.is_alive()
    assert steps_at_first == [1]
    # A step per 10 ms of what the host gave it; a busy host runs fewer (missed cycles are
    # skipped), never more.
    assert 1 <= runner.stats.steps <= elapsed / 0.01 + 1
    assert runner.stats.frames_out >= runner.stats.steps  # a voltage frame each
