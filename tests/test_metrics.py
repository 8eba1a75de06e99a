"""The one metrics function, against closed forms (MATLAB ``stepinfo`` conventions)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hilbench.metrics import PAPER_CRITERIA, StepMetrics, step_metrics

T = np.linspace(0.0, 20.0, 200_001)  # 0.1 ms


def test_first_order_closed_forms():
    """y = K (1 - exp(-t/tau)): rise = tau ln 9, 2 % settling = tau ln 50, no overshoot."""
    tau, k = 0.4, 2.0
    m = step_metrics(T, k * (1 - np.exp(-T / tau)), y_final=k)
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=1e-6)
    assert m.settling_time_s == pytest.approx(tau * math.log(50), abs=1e-6)
    assert m.overshoot_pct == 0.0
    assert m.steady_state == k


def test_second_order_overshoot_and_peak():
    """Underdamped: overshoot = exp(-zeta pi / sqrt(1 - zeta^2)), peak at pi / wd."""
    zeta, wn = 0.3, 5.0
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * T) * np.sin(wd * T + phi) / math.sqrt(1 - zeta**2)
    m = step_metrics(T, y, y_final=1.0)
    assert m.overshoot_pct == pytest.approx(
        100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), abs=1e-4
    )
    assert m.peak_time_s == pytest.approx(math.pi / wd, abs=1e-4)
    assert m.peak == pytest.approx(1 + m.overshoot_pct / 100, abs=1e-6)


def test_hand_computed_samples_with_interpolation():
    """Five samples, every figure worked by hand.

    t = 0, 1, 2, 3, 4;  y = 0, 0.5, 1.2, 0.99, 1.0 (final 1.0, initial 0)
    rise: 10 % at t = 0.2 (0 -> 0.5 over 1 s), 90 % at t = 1 + 0.4/0.7 = 1.5714...
    overshoot: 20 %. settling: |y - 1| > 0.02 last at t = 2 (0.2), inside at t = 3 (0.01):
    the band is crossed at 2 + (0.2 - 0.02) / (0.2 - 0.01) = 2.947368...
    """
    m = step_metrics([0, 1, 2, 3, 4], [0, 0.5, 1.2, 0.99, 1.0])
    assert m.rise_time_s == pytest.approx(1 + 0.4 / 0.7 - 0.2)
    assert m.overshoot_pct == pytest.approx(20.0)
    assert m.settling_time_s == pytest.approx(2 + 0.18 / 0.19)
    assert m.peak == 1.2 and m.peak_time_s == 2


def test_step_time_initial_value_and_negative_steps():
    """Measured from t_step; a downward step has the same figures as its mirror image."""
    t = np.linspace(0, 10, 10_001)
    up = np.where(t < 2, 0.0, 1 - np.exp(-(t - 2) / 0.5))
    m_up = step_metrics(t, 3 + up, t_step=2.0)
    m_down = step_metrics(t, 3 - up, t_step=2.0)
    assert m_up.initial == 3 and m_down.initial == 3
    assert m_up.rise_time_s == pytest.approx(0.5 * math.log(9), abs=1e-5)
    assert m_down.rise_time_s == pytest.approx(m_up.rise_time_s)
    assert m_down.settling_time_s == pytest.approx(m_up.settling_time_s)
    assert m_down.overshoot_pct == 0.0


def test_never_settles_or_never_moves_is_nan_not_a_number_we_made_up():
    t = np.linspace(0, 1, 101)
    ringing = step_metrics(t, 1 + 0.5 * np.cos(40 * t) * (t > 0), y_final=1.0, y_initial=0.0)
    assert math.isnan(ringing.settling_time_s)
    flat = step_metrics(t, np.zeros_like(t))
    assert math.isnan(flat.rise_time_s) and math.isnan(flat.overshoot_pct)
    assert flat.to_dict()["rise_time_s"] is None  # JSON has no NaN


def test_criteria_of_the_paper():
    good = StepMetrics(0.17, 0.81, 4.45, 1.0, 1.04, 0.33, 0.0)
    assert PAPER_CRITERIA.met(good, 1.0)
    assert PAPER_CRITERIA.check(StepMetrics(0.2, 2.5, 1.0, 1.0, 1.0, 1.0, 0.0), 1.0) == {
        "settling_time_s": False,
        "overshoot_pct": True,
        "steady_state_error": True,
    }
    # P 10: steady state 0.832 is a 16.8 % error.
    p10 = StepMetrics(0.228, 2.95, 47.2, 0.832, 1.22, 0.6, 0.0)
    assert p10.steady_state_error(1.0) == pytest.approx(0.168)
    assert not PAPER_CRITERIA.met(p10, 1.0)
    nan = StepMetrics(math.nan, math.nan, 0.0, 1.0, 1.0, 0.0, 0.0)
    assert not PAPER_CRITERIA.met(nan, 1.0)


@pytest.mark.parametrize(
    "t,y", [([0, 1], [0]), ([0], [0]), ([0, 0, 1], [0, 1, 2]), ([[0, 1]], [[0, 1]])]
)
def test_bad_series_raise_value_error(t, y):
    with pytest.raises(ValueError):
        step_metrics(t, y)
