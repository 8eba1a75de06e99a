"""Unit tests of firmware_sim.pid.Pid against hand-computed sequences.

Step sizes and gains are powers of two where possible so that the hand arithmetic written in
the comments is exact in binary floating point; comparisons still use a tight tolerance.
"""

import math

import numpy as np
import pytest
from scipy import signal

from firmware_sim.pid import DerivativeOn, Pid

TOL = 1e-12


def run(pid, setpoints, measurements, dt):
    return [pid.update(r, y, dt) for r, y in zip(setpoints, measurements)]


def test_p_only():
    """Kp*e for each call, nothing else (hand-computed)."""
    pid = Pid(kp=2.0)
    terms = run(pid, [1.0, 1.0, 1.0, -1.0], [0.0, 0.25, 0.5, 0.5], 0.1)
    # e = 1, 0.75, 0.5, -1.5 ; p = 2e = 2, 1.5, 1.0, -3.0
    assert [t.error for t in terms] == pytest.approx([1.0, 0.75, 0.5, -1.5], abs=TOL)
    assert [t.p for t in terms] == pytest.approx([2.0, 1.5, 1.0, -3.0], abs=TOL)
    assert [t.i for t in terms] == [0.0] * 4
    assert [t.d for t in terms] == [0.0] * 4
    assert [t.output for t in terms] == pytest.approx([2.0, 1.5, 1.0, -3.0], abs=TOL)
    assert not any(t.limited for t in terms)


def test_i_only_accumulates_backward_rectangle():
    """I_k = I_{k-1} + Ki e_k dt, the current error counted at once (hand-computed)."""
    pid = Pid(kp=0.0, ki=2.0)
    terms = run(pid, [1.0] * 4, [0.0, 0.5, 1.25, 1.0], 0.5)
    # e = 1, 0.5, -0.25, 0 ; Ki*dt = 1
    # I = 0 + 1*1 = 1 ; 1 + 0.5 = 1.5 ; 1.5 - 0.25 = 1.25 ; 1.25 + 0 = 1.25
    assert [t.i for t in terms] == pytest.approx([1.0, 1.5, 1.25, 1.25], abs=TOL)
    assert [t.output for t in terms] == pytest.approx([1.0, 1.5, 1.25, 1.25], abs=TOL)
    assert pid.integral == pytest.approx(1.25, abs=TOL)
    assert [t.p for t in terms] == [0.0] * 4
    assert [t.d for t in terms] == [0.0] * 4


def test_d_only_first_call_zero_then_backward_difference():
    """D = 0 on the first call, then Kd*(e_k - e_{k-1})/dt (hand-computed)."""
    pid = Pid(kp=0.0, kd=0.5)
    terms = run(pid, [1.0] * 4, [0.0, 0.5, 0.25, 0.25], 0.25)
    # e = 1, 0.5, 0.75, 0.75
    # D = 0 ; 0.5*(0.5-1)/0.25 = -1 ; 0.5*(0.75-0.5)/0.25 = 0.5 ; 0.5*0/0.25 = 0
    assert [t.d for t in terms] == pytest.approx([0.0, -1.0, 0.5, 0.0], abs=TOL)
    assert [t.output for t in terms] == pytest.approx([0.0, -1.0, 0.5, 0.0], abs=TOL)


def test_full_pid_sequence():
    """P + I + D over four calls, every term hand-computed."""
    pid = Pid(kp=2.0, ki=1.0, kd=0.5)
    terms = run(pid, [1.0] * 4, [0.0, 0.5, 0.75, 1.25], 0.5)
    # e = 1, 0.5, 0.25, -0.25 ; Ki*dt = 0.5 ; Kd/dt = 1
    # k1: p = 2,    I = 0.5,                d = 0                 -> 2.5
    # k2: p = 1,    I = 0.5 + 0.25 = 0.75,  d = 1*(0.5-1) = -0.5  -> 1.25
    # k3: p = 0.5,  I = 0.75 + 0.125 = 0.875, d = 1*(0.25-0.5) = -0.25 -> 1.125
    # k4: p = -0.5, I = 0.875 - 0.125 = 0.75, d = 1*(-0.25-0.25) = -0.5 -> -0.25
    assert [t.p for t in terms] == pytest.approx([2.0, 1.0, 0.5, -0.5], abs=TOL)
    assert [t.i for t in terms] == pytest.approx([0.5, 0.75, 0.875, 0.75], abs=TOL)
    assert [t.d for t in terms] == pytest.approx([0.0, -0.5, -0.25, -0.5], abs=TOL)
    assert [t.demand for t in terms] == pytest.approx([2.5, 1.25, 1.125, -0.25], abs=TOL)
    assert [t.output for t in terms] == pytest.approx([2.5, 1.25, 1.125, -0.25], abs=TOL)


def test_derivative_on_measurement_no_kick_on_setpoint_step():
    """A setpoint step with a still measurement: on-error D kicks Kd*1/dt, on-measurement D = 0."""
    sp, y, dt = [0.0, 1.0, 1.0], [0.0, 0.0, 0.0], 0.25
    on_err = run(Pid(0.0, kd=0.5), sp, y, dt)
    on_meas = run(Pid(0.0, kd=0.5, derivative_on=DerivativeOn.MEASUREMENT), sp, y, dt)
    # on error: e = 0, 1, 1 -> D = 0, 0.5*1/0.25 = 2, 0
    assert [t.d for t in on_err] == pytest.approx([0.0, 2.0, 0.0], abs=TOL)
    # on measurement: -y = 0, 0, 0 -> D = 0, 0, 0
    assert [t.d for t in on_meas] == [0.0, 0.0, 0.0]


def test_derivative_on_measurement_equals_on_error_for_constant_setpoint():
    """With a constant setpoint, d(-y)/dt = de/dt: both modes give the same hand-computed D."""
    sp, y, dt = [1.0] * 4, [0.0, 0.5, 0.75, 1.25], 0.5
    on_err = run(Pid(0.0, kd=0.5), sp, y, dt)
    on_meas = run(Pid(0.0, kd=0.5, derivative_on="measurement"), sp, y, dt)
    # D = Kd*(-(y_k - y_{k-1}))/dt = 0, -0.5, -0.25, -0.5
    expected = [0.0, -0.5, -0.25, -0.5]
    assert [t.d for t in on_err] == pytest.approx(expected, abs=TOL)
    assert [t.d for t in on_meas] == pytest.approx(expected, abs=TOL)


def test_derivative_filter_first_values():
    """D_k = (Tf D_{k-1} + Kd (e_k - e_{k-1}))/(Tf + dt) with Tf = dt = 0.5 (hand-computed)."""
    pid = Pid(0.0, kd=1.0, derivative_filter_s=0.5)
    terms = run(pid, [0.0, 1.0, 1.0, 1.0], [0.0] * 4, 0.5)
    # e = 0, 1, 1, 1 ; Tf + dt = 1
    # D1 = 0 (first call) ; D2 = (0.5*0 + 1*(1-0))/1 = 1 ; D3 = (0.5*1 + 0)/1 = 0.5
    # D4 = (0.5*0.5 + 0)/1 = 0.25
    assert [t.d for t in terms] == pytest.approx([0.0, 1.0, 0.5, 0.25], abs=TOL)


def test_derivative_filter_matches_backward_euler_transfer_function():
    """Against scipy.signal.lfilter of Kd s/(Tf s + 1) with s = (1 - z^-1)/dt.

    H(z) = Kd (1 - z^-1) / ((Tf + dt) - Tf z^-1). lfilter assumes e_{-1} = 0, which equals the
    PID's 'first call gives 0' when e_0 = 0, so the error sequence starts at 0.
    """
    kd, tf, dt = 0.3, 0.02, 0.005
    rng = np.random.default_rng(1234)
    e = np.concatenate([[0.0], rng.normal(size=40)])
    expected = signal.lfilter([kd, -kd], [tf + dt, -tf], e)
    pid = Pid(0.0, kd=kd, derivative_filter_s=tf)
    got = [pid.update(float(ek), 0.0, dt).d for ek in e]
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)


def test_output_limits_clip_and_flag():
    """Output clipped to [min, max] with limited=True; demand reports the unclipped value."""
    pid = Pid(kp=10.0, output_min=-1.0, output_max=2.0)
    hi = pid.update(0.5, 0.0, 0.01)  # demand 10*0.5 = 5 -> 2
    lo = pid.update(-0.5, 0.0, 0.01)  # demand 10*-0.5 = -5 -> -1
    mid = pid.update(0.1, 0.0, 0.01)  # demand 10*0.1 = 1 inside
    edge = pid.update(0.2, 0.0, 0.01)  # demand 10*0.2 = 2 exactly at the limit: not limited
    assert (hi.demand, hi.output, hi.limited) == (pytest.approx(5.0), 2.0, True)
    assert (lo.demand, lo.output, lo.limited) == (pytest.approx(-5.0), -1.0, True)
    assert (mid.output, mid.limited) == (pytest.approx(1.0), False)
    assert (edge.output, edge.limited) == (2.0, False)


def test_anti_windup_holds_then_unwinds():
    """Integral held while saturated in the error's direction, integrates again on sign change.

    Kp = 1, Ki = 0.5, dt = 1, limits [-1, 1] (hand-computed):
      k1 e = 0.5:  p = 0.5, I = 0.25, demand 0.75, not limited
      k2 e = 2:    I would be 1.25 -> demand 3.25 > 1, (3.25-1)*2 > 0 -> hold I = 0.25,
                   demand = 2 + 0.25 = 2.25, output 1, limited
      k3 e = 2:    same, I stays 0.25
      k4 e = -0.5: p = -0.5, I = 0.25 - 0.25 = 0, demand -0.5, output -0.5 (unwound)
    Without anti-windup I would be 2.0 at k4 and the output would still be saturated at 1.
    """
    pid = Pid(kp=1.0, ki=0.5, output_min=-1.0, output_max=1.0)
    terms = run(pid, [0.5, 2.0, 2.0, -0.5], [0.0] * 4, 1.0)
    assert [t.i for t in terms] == pytest.approx([0.25, 0.25, 0.25, 0.0], abs=TOL)
    assert [t.demand for t in terms] == pytest.approx([0.75, 2.25, 2.25, -0.5], abs=TOL)
    assert [t.output for t in terms] == pytest.approx([0.75, 1.0, 1.0, -0.5], abs=TOL)
    assert [t.limited for t in terms] == [False, True, True, False]
    assert pid.integral == pytest.approx(0.0, abs=TOL)


def test_anti_windup_lower_limit_symmetric():
    """Same as above mirrored at the lower limit: I held at -0.25, then unwinds to 0."""
    pid = Pid(kp=1.0, ki=0.5, output_min=-1.0, output_max=1.0)
    terms = run(pid, [-0.5, -2.0, -2.0, 0.5], [0.0] * 4, 1.0)
    assert [t.i for t in terms] == pytest.approx([-0.25, -0.25, -0.25, 0.0], abs=TOL)
    assert [t.output for t in terms] == pytest.approx([-0.75, -1.0, -1.0, 0.5], abs=TOL)
    assert [t.limited for t in terms] == [False, True, True, False]


def test_anti_windup_integrates_when_error_opposes_saturation():
    """Saturated high by D while e < 0: (demand - output)*e < 0, so the integral is NOT held.

    Kp = 0, Ki = 1, Kd = 4, dt = 1, limits [-1, 1]:
      k1 e = -1:    I = -1, D = 0, demand -1 (at the limit, not limited)
      k2 e = -0.25: I = -1 - 0.25 = -1.25, D = 4*(-0.25 + 1) = 3, demand 1.75 -> 1, limited;
                    (1.75 - 1)*(-0.25) < 0 -> integrate: I = -1.25
    """
    pid = Pid(kp=0.0, ki=1.0, kd=4.0, output_min=-1.0, output_max=1.0)
    t1, t2 = run(pid, [-1.0, -0.25], [0.0, 0.0], 1.0)
    assert (t1.i, t1.output, t1.limited) == (pytest.approx(-1.0), -1.0, False)
    assert t2.i == pytest.approx(-1.25, abs=TOL)
    assert t2.d == pytest.approx(3.0, abs=TOL)
    assert t2.demand == pytest.approx(1.75, abs=TOL)
    assert (t2.output, t2.limited) == (1.0, True)
    assert pid.integral == pytest.approx(-1.25, abs=TOL)


def test_reset_forgets_integral_and_derivative_memory():
    """After reset() the controller behaves like a new one: I restarts, D is 0 on the next call."""
    pid = Pid(kp=1.0, ki=1.0, kd=1.0, derivative_filter_s=0.1)
    run(pid, [1.0, 1.0, 1.0], [0.0, 0.5, 0.2], 0.5)
    pid.reset()
    assert pid.integral == 0.0 and pid.d_term == 0.0
    t = pid.update(1.0, 0.75, 0.5)
    # e = 0.25: p = 0.25, I = 1*0.25*0.5 = 0.125, D = 0 (first call after reset) -> 0.375
    assert t.d == 0.0
    assert t.i == pytest.approx(0.125, abs=TOL)
    assert t.output == pytest.approx(0.375, abs=TOL)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan])
def test_invalid_dt_raises(dt):
    """update() with dt <= 0 (or NaN) raises ValueError."""
    with pytest.raises(ValueError):
        Pid(1.0).update(1.0, 0.0, dt)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kp": math.nan},
        {"kp": 1.0, "ki": math.inf},
        {"kp": 1.0, "kd": -math.inf},
        {"kp": 1.0, "output_min": 1.0, "output_max": 1.0},
        {"kp": 1.0, "output_min": 2.0, "output_max": -2.0},
        {"kp": 1.0, "output_min": math.nan, "output_max": 1.0},
        {"kp": 1.0, "derivative_filter_s": -0.001},
        {"kp": 1.0, "derivative_filter_s": math.nan},
        {"kp": 1.0, "derivative_filter_s": math.inf},
    ],
)
def test_invalid_construction_raises(kwargs):
    """Non-finite gains, min >= max and a negative/non-finite filter raise ValueError."""
    with pytest.raises(ValueError):
        Pid(**kwargs)


def test_invalid_derivative_on_raises():
    """An unknown derivative_on string is rejected (ValueError from the enum)."""
    with pytest.raises(ValueError):
        Pid(1.0, derivative_on="setpoint")
