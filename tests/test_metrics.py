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


# -- figures that do not exist: reported as such, with the reason, never as a number --------


RETURNED = "returned to where it started"


def test_a_ramp_to_a_higher_final_value_has_no_rise_and_no_settling():
    """y = t on [0, 10] measured against y_final = 20: it reaches 9 of 20 (45 %), so the
    10 % point is at t = 2 but there is no 90 % point and no settling; its overshoot is 0
    (it never passes 20), and its steady state is the given 20."""
    t = np.linspace(0.0, 10.0, 1001)
    m = step_metrics(t, t.copy(), y_final=20.0)
    assert math.isnan(m.rise_time_s) and math.isnan(m.settling_time_s)
    assert m.undefined == {
        "rise_time_s": "the response never reached 90 % of the step",
        "settling_time_s": "the response is still outside the 2 % band at the last sample",
    }
    assert m.overshoot_pct == 0.0 and m.steady_state == 20.0
    assert m.figures() == {
        "rise_time_s": None,
        "settling_time_s": None,
        "overshoot_pct": 0.0,
        "steady_state": 20.0,
    }
    # The same ramp measured to its own end has every figure: 10 % at 1 s, 90 % at 9 s,
    # inside 2 % of 10 from y = 9.8 (t = 9.8 s).
    own = step_metrics(t, t.copy())
    assert own.undefined == {}
    assert own.rise_time_s == pytest.approx(8.0)
    assert own.settling_time_s == pytest.approx(9.8)


def test_a_response_that_returns_to_its_start_has_no_step_figures():
    """Up to 1 m and back down to (almost exactly) 0, as a tank drains under a latched
    FAILSAFE: y_final - y_initial is rounding noise, so rise, settling and overshoot do not
    exist (before: an overshoot of ~1e19 % and a rise of 0.000 s)."""
    t = np.linspace(0.0, 100.0, 10_001)
    y = np.where(t < 1, t, np.exp(-(t - 1)))  # 1 m at t = 1 s, e^-99 = 1e-43 at the end
    m = step_metrics(t, y)
    for name in ("rise_time_s", "settling_time_s", "overshoot_pct"):
        assert math.isnan(getattr(m, name))
        assert RETURNED in m.undefined[name]
    assert m.figures()["overshoot_pct"] is None
    assert m.steady_state == pytest.approx(math.exp(-99)) and m.initial == 0.0
    assert m.peak == 1.0 and m.peak_time_s == pytest.approx(1.0)  # these still exist
    # The verdict fails, and says why for the figures it lacked.
    assert not any(PAPER_CRITERIA.check(m, 1.0).values())
    reasons = PAPER_CRITERIA.reasons(m, 1.0)
    assert set(reasons) == {"settling_time_s", "overshoot_pct"}
    assert all(RETURNED in why for why in reasons.values())


def test_a_flat_line_and_a_zero_step():
    """A line that never moves: a step of zero. A given y_final equal to y_initial with a
    bump between: the response returned to its start. A target equal to the initial value:
    no steady-state error to compute, and the criterion says so."""
    t = np.linspace(0.0, 1.0, 101)
    flat = step_metrics(t, np.full_like(t, 0.5))
    assert set(flat.undefined) == {"rise_time_s", "settling_time_s", "overshoot_pct"}
    assert all("a step of zero" in why for why in flat.undefined.values())
    bump = step_metrics(t, np.sin(np.pi * t), y_initial=0.0, y_final=0.0)
    assert all(RETURNED in why for why in bump.undefined.values())
    assert math.isnan(flat.steady_state_error(0.5))
    assert "no step" in PAPER_CRITERIA.reasons(flat, 0.5)["steady_state_error"]


def test_a_step_is_measured_however_small_its_overshoot_is_relative_to_it():
    """The return-to-start rule is relative to the excursion (1 ppm of it): a real step with
    a big overshoot keeps its figures. Up to 3 and back to 1: overshoot 200 %."""
    t = np.linspace(0.0, 10.0, 10_001)
    y = np.where(t < 1, 3 * t, 1 + 2 * np.exp(-5 * (t - 1)))
    m = step_metrics(t, y)
    assert m.undefined == {}
    assert m.overshoot_pct == pytest.approx(200.0, abs=1e-9)


def test_blocks_meet_at_a_crossing():
    """A series longer than one block of samples (65,536), with the jump exactly where a
    block begins: the crossings interpolate from the previous block's last sample, as
    within a block. y = 0 up to sample 65,535, then 1; dt = 1 ms.
    10 % at t[65535] + 0.1 dt, 90 % at + 0.9 dt: rise 0.8 dt; the band (|y - 1| <= 0.02)
    is entered at t[65535] + 0.98 dt."""
    k, dt = 1 << 16, 1e-3
    t = np.arange(2 * k + 100) * dt
    y = (np.arange(t.size) >= k).astype(float)
    m = step_metrics(t, y)
    assert m.undefined == {}
    assert m.rise_time_s == pytest.approx(0.8 * dt, abs=1e-12)
    assert m.settling_time_s == pytest.approx((k - 1) * dt + 0.98 * dt, abs=1e-12)
    assert m.overshoot_pct == 0.0 and m.peak_time_s == pytest.approx(k * dt)


def test_the_band_left_at_the_last_sample_of_a_block():
    """The last exit from the band is the last sample of the first block: the settling
    time interpolates with the next block's first sample. y = 1 except y[65535] = 1.1:
    err 0.08 there and -0.02 after: t = t[65535] + 0.08 / 0.1 dt."""
    k, dt = 1 << 16, 1e-3
    t = np.arange(k + 10) * dt
    y = np.ones(t.size)
    y[0] = 0.0
    y[k - 1] = 1.1
    m = step_metrics(t, y)
    assert m.undefined == {}
    assert m.settling_time_s == pytest.approx((k - 1) * dt + 0.8 * dt, abs=1e-12)
    assert m.overshoot_pct == pytest.approx(10.0) and m.peak_time_s == pytest.approx((k - 1) * dt)
