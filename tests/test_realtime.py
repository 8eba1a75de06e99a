"""Real time: the same nodes, each in its own thread on python-can's virtual bus.

These tests run in real seconds because real time is what they are about (the loop test
takes about 3.5 s: up to 1 s to the aligned start, then 2.6 s). Bounds follow the issue:
overshoot within 1.5 points and settling within 10 % of the same scenario in virtual time,
with the ECU 1 ms after the sensors in both (in real time a sample cannot be used at the
instant it is taken; without the phase, threads race for the same instant and the ECU
often gets the previous sample, a full period old).
"""

from __future__ import annotations

import threading

import numpy as np
import pump_dbc
import pytest

from firmware_sim import EcuConfig, PumpEcu
from hilbench.metrics import step_metrics
from hilbench.scenario import Scenario, run_scenario
from hilbench.tester import Tester as BenchTester  # not "Test*": pytest would collect it
from nodekit import RealTimeRunner, open_bus
from plant_sim import PlantNode

PERIOD = 0.01
PHASE = 0.001  # the ECU runs 1 ms after the sensors sample, in both time bases
STEP_AT = 0.3
END = 2.6


def _attempt():
    """One real-time run of tester, plant and ECU in threads; (metrics, runners, ecu, plant)."""
    db = pump_dbc.load()
    rows = []
    plant = PlantNode(db, level_period_s=PERIOD, speed_period_s=PERIOD, probe_period_s=0.001,
                      probe=lambda t, r: rows.append((t, r.copy())))
    ecu = PumpEcu(db, EcuConfig(kp=12, ki=15, kd=3, period_s=PERIOD, phase_s=PHASE))
    tester = BenchTester(db, step_at_s=STEP_AT)
    buses = [open_bus("virtual:rt-test") for _ in range(3)]
    runners = [RealTimeRunner(n, b) for n, b in zip((tester, plant, ecu), buses)]
    threads = [threading.Thread(target=r.run, kwargs={"until_s": END}) for r in runners]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
    finally:
        for r in runners:
            r.stop.set()
        for b in buses:
            b.shutdown()
    assert not any(t.is_alive() for t in threads)
    assert tester.step_time_s is not None
    # Put the plant's time and the tester's step on one axis through their wall clocks.
    t_step = runners[0].wall0_s + tester.step_time_s - runners[1].wall0_s
    t = np.concatenate([first + 0.001 * np.arange(len(r)) for first, r in rows])
    h = np.concatenate([r[:, 2] for _, r in rows])
    return step_metrics(t, h, t_step=t_step), runners, ecu, plant


def test_pid_step_in_real_time_agrees_with_virtual_time(tmp_path):
    for _ in range(3):  # the comparison assumes the host woke every node within the phase
        real, runners, ecu, plant = _attempt()
        worst_p99 = max(r.stats.percentile_us(99) for r in runners)
        if worst_p99 < PHASE * 1e6:
            break
    else:
        pytest.skip(f"host too busy for a real-time comparison: lateness p99 {worst_p99:.0f} us")
    virtual = run_scenario(
        Scenario("rt", kp=12, ki=15, kd=3, ecu_period_s=PERIOD, ecu_phase_s=PHASE,
                 level_period_s=PERIOD, speed_period_s=PERIOD, step_at_s=STEP_AT,
                 duration_s=END - STEP_AT),
        tmp_path / "virtual.log",
    ).bench
    assert abs(real.overshoot_pct - virtual.overshoot_pct) <= 1.5
    assert real.settling_time_s == pytest.approx(virtual.settling_time_s, rel=0.10)
    assert real.steady_state == pytest.approx(1.0, abs=0.02)
    # Every node ran, and the ECU kept its period.
    for runner in runners:
        assert runner.stats.steps > 0 and runner.stats.send_errors == 0
    assert ecu.counters.control_cycles >= 0.9 * END / PERIOD
    assert ecu.counters.rejected == {} and plant.counters.rejected == {}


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


def test_stop_ends_a_run_promptly():
    """The stop event (what a SIGTERM handler sets) ends run() within a deadline or so."""
    import time

    db = pump_dbc.load()
    ecu = PumpEcu(db, EcuConfig(kp=1, period_s=0.01))
    with open_bus("virtual:rt-stop") as bus:
        runner = RealTimeRunner(ecu, bus, align_s=None)
        thread = threading.Thread(target=runner.run)
        thread.start()
        time.sleep(0.3)
        runner.stop.set()
        thread.join(timeout=2)
        assert not thread.is_alive()
    assert 20 <= runner.stats.steps <= 40  # about 30 control cycles in 0.3 s
    assert runner.stats.frames_out >= runner.stats.steps  # a voltage frame each
