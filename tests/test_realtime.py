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


class _Steps:
    """A node stepping every 10 ms (deadlines 0, 10, 20 ms), sending nothing."""

    name = "steps"

    def __init__(self):
        self.k = 0

    def next_deadline(self):
        return self.k * 0.01

    def step(self, now, inbox):
        self.k += 1
        return []


class _ClockedBus:
    """Not a real bus: the test is about how the runner waits, against a clock it can
    step. ``recv(timeout)`` records the timeout and moves the clock on: a sleep by its
    timeout plus 0.5 ms (a wake-up that comes late, as a loaded host's does), a poll
    (``timeout=0``) by 0.1 ms. No frame ever comes."""

    def __init__(self):
        self.t_ns = 0
        self.timeouts = []

    def clock_ns(self):
        return self.t_ns

    def recv(self, timeout=None):
        self.timeouts.append(round(timeout, 9))
        self.t_ns += round(timeout * 1e9) + 500_000 if timeout > 0 else 100_000
        return None

    def send(self, msg):
        raise AssertionError("the node sends nothing")


@pytest.mark.parametrize(
    "spin_s, waits, late_us",
    [
        # Deadline 0: a poll (due already) and the drain: the step at 0.2 ms. Deadline 10 ms:
        # sleep: one recv of 9.8 ms that wakes at 10.5 ms, a poll, the drain: 0.7 ms late.
        (0.0, [0.0, 0.0, 0.0098, 0.0, 0.0], 700),
        # hybrid, 1 ms: a sleep to 1 ms before (8.8 ms, waking at 9.5 ms), polls at 9.5,
        # 9.6, ... 10.0 ms (six), the drain: the step at 10.2 ms, 0.2 ms late.
        (0.001, [0.0, 0.0, 0.0088, *[0.0] * 7], 200),
    ],
)
def test_spin_s_sleeps_to_spin_s_before_the_deadline_then_polls(spin_s, waits, late_us):
    from nodekit import RuntimeConfig

    bus = _ClockedBus()
    runner = RealTimeRunner(
        _Steps(),
        bus,
        clock_ns=bus.clock_ns,
        wall_s=lambda: 0.0,
        align_s=None,
        config=RuntimeConfig(spin_s=spin_s),
    )
    stats = runner.run(until_s=0.01)
    assert stats.steps == 2
    assert bus.timeouts == waits
    assert stats.max_late_ns == late_us * 1000
