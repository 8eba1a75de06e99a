"""At a 10 ms ECU period the bench shows the sampled-data effect theory predicts.

The oracle is a discrete-time simulation written here from the paper's equations alone: the
plant discretised exactly with a zero-order hold (scipy ``cont2discrete``), the PID
difference equations of eq. (9) (backward rectangle, backward difference), the level and the
voltage quantised to the DBC's resolutions (1 um, 0.1 mV), and the voltage applied at the
sampling instant (the paper preset has no latency). Between samples the plant is continuous:
the oracle evaluates it there exactly too, so the bench's true level can be compared at
every ms.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete

from firmware_sim import EcuConfig
from hilbench.metrics import step_metrics
from hilbench.reference import reference_metrics
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig

J, b, Kt, Ke, R, L, A, Rf, Kf = 0.01, 0.1, 0.1, 0.01, 1.0, 0.5, 0.5, 0.5, 1.0
AC = np.array([[-R / L, -Ke / L, 0], [Kt / J, -b / J, 0], [0, 1 / (A * Kf), -1 / (A * Rf)]])
BC = np.array([[1 / L], [0], [0]])
LSB_M = 1e-6  # TankLevel.Level resolution
LSB_V = 1e-4  # MotorVoltage.Voltage resolution


def _oracle(kp, ki, kd, period_s, duration_s, fine_s=0.001):
    """Level every ``fine_s`` after a unit step at t = 0, for the sampled PID loop."""
    sub = round(period_s / fine_s)
    af, bf, *_ = cont2discrete((AC, BC, np.eye(3), np.zeros((3, 1))), fine_s, method="zoh")
    x = np.zeros(3)
    integral = 0.0
    e_prev = 0.0  # before the step the loop sat at rest with e = 0
    levels = []
    for _ in range(round(duration_s / period_s)):
        y = round(x[2] / LSB_M) * LSB_M  # what the level frame carries
        e = 1.0 - y
        integral += ki * e * period_s
        u = round((kp * e + integral + kd * (e - e_prev) / period_s) / LSB_V) * LSB_V
        e_prev = e
        for _ in range(sub):  # the held voltage, seen at every fine instant
            levels.append(x[2])
            x = af @ x + bf[:, 0] * u
    return np.arange(len(levels)) * fine_s, np.array(levels)


def _sampled(name, kp, ki, kd, period_s, duration_s):
    """The loop at ``period_s``, the sensors sampled at it and the task at the sampling
    instant (no phase: the oracle applies the voltage at the sample)."""
    return Scenario(
        name=name,
        ecu=EcuConfig(kp=kp, ki=ki, kd=kd, period_s=period_s, phase_s=0.0),
        run=RunConfig(duration_s=duration_s),
    )


@pytest.mark.parametrize("gains", [(12, 15, 3), (9, 15, 2), (10, 10, 0)])
def test_bench_matches_independent_sampled_data_simulation(gains, tmp_path):
    kp, ki, kd = gains
    scenario = _sampled("d", kp, ki, kd, 0.01, 4.0)
    result = run_scenario(scenario, tmp_path / "run.log")
    t, h = _oracle(kp, ki, kd, 0.01, 4.0)
    n = min(len(t), len(result.t))
    assert np.allclose(result.t[:n], t[:n], atol=1e-9)
    assert np.max(np.abs(result.level_m[:n] - h[:n])) < 1e-7


@pytest.mark.slow
def test_sampling_adds_the_lag_theory_predicts(tmp_path):
    """A ZOH at period T acts like a delay of about T/2: less phase margin, more overshoot.

    For PID 12/15/3 the overshoot must grow from the continuous 4.45 % as T grows, and the
    10 ms figure must be the oracle's (measured on the oracle's own series).
    """
    kp, ki, kd = 12, 15, 3
    cont = reference_metrics(kp, ki, kd)
    overshoot = {}
    for period in (0.001, 0.005, 0.01):
        s = _sampled("d", kp, ki, kd, period, 6.0)
        overshoot[period] = run_scenario(s, tmp_path / f"{period}.log").bench.overshoot_pct
    assert cont.overshoot_pct < overshoot[0.001] < overshoot[0.005] < overshoot[0.01]
    t, h = _oracle(kp, ki, kd, 0.01, 6.0)
    oracle = step_metrics(t, h)
    assert overshoot[0.01] == pytest.approx(oracle.overshoot_pct, abs=1e-3)
    assert overshoot[0.01] - cont.overshoot_pct > 2.0  # a visible, not a rounding, effect
