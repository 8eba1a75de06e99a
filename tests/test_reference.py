"""The continuous reference against the paper's Table I and against python-control."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from hilbench.paper import PAPER_CASES
from hilbench.reference import reference_metrics, transfer_function

# Table I as printed in the paper: (name, Kp, Ki, Kd, rise s, settling s, overshoot %, steady).
TABLE_I = [
    ("P 10", 10, 0, 0, "0.228", "2.95", "47.2", "0.832"),
    ("PI 10/10", 10, 10, 0, "0.237", "4.64", "49.2", "1.0"),
    ("PD 10/5", 10, 0, 5, "0.1", "0.537", "20.5", "0.832"),
    ("PID 12/15/3", 12, 15, 3, "0.17", "0.81", "4.45", "1.0"),
    ("PID 9/15/2", 9, 15, 2, "0.233", "1.39", "3.24", "1.0"),
]
J, b, Kt, Ke, R, L, A, Rf, Kf = 0.01, 0.1, 0.1, 0.01, 1.0, 0.5, 0.5, 0.5, 1.0


def _unit(printed: str) -> float:
    """One unit of the last printed digit: '0.228' -> 0.001, '1.0' -> 0.1."""
    return 10.0 ** -len(printed.split(".")[1])


def _control_closed_loop(kp, ki, kd):
    """The paper's loop built independently with python-control, eqs. (8), (10), (13)-(15)."""
    s = control.tf("s")
    pm = Kt / (J * L * s**2 + (J * R + b * L) * s + R * b + Kt * Ke)
    g = Rf / (Kf + s * Kf * Rf * A)
    c = kp + kd * s + (ki / s if ki else 0)
    return control.minreal(control.feedback(c * pm * g, 1), verbose=False)


@pytest.mark.parametrize("row", TABLE_I, ids=[r[0] for r in TABLE_I])
def test_reference_reproduces_table_i(row):
    """Every Table I figure, to the paper's printed precision.

    The paper's figures are truncated at times, not rounded (47.26 % is printed 47.2), so the
    bound is one unit of the last printed digit.
    """
    _, kp, ki, kd, *printed = row
    m = reference_metrics(kp, ki, kd)
    ours = (m.rise_time_s, m.settling_time_s, m.overshoot_pct, m.steady_state)
    for value, text in zip(ours, printed):
        assert abs(value - float(text)) <= _unit(text) + 1e-12, (row[0], value, text)


@pytest.mark.slow
@pytest.mark.parametrize("row", TABLE_I, ids=[r[0] for r in TABLE_I])
def test_reference_agrees_with_python_control(row):
    """Our transfer function and metrics against python-control's ``step_info`` (oracle)."""
    _, kp, ki, kd, *_ = row
    sys_ = _control_closed_loop(kp, ki, kd)
    # python-control does not interpolate crossings: its times are good to one 0.5 ms sample.
    info = control.step_info(sys_, T=np.linspace(0, 20, 40_001))
    m = reference_metrics(kp, ki, kd)
    assert m.rise_time_s == pytest.approx(info["RiseTime"], abs=6e-4)
    assert m.settling_time_s == pytest.approx(info["SettlingTime"], abs=6e-4)
    assert m.overshoot_pct == pytest.approx(info["Overshoot"], abs=1e-3)
    assert m.steady_state == pytest.approx(info["SteadyStateValue"], rel=1e-9)
    # Same poles as python-control's closed loop.
    _, den = transfer_function(kp, ki, kd)
    ours = np.sort_complex(np.roots(den))
    theirs = np.sort_complex(control.poles(sys_))
    assert ours == pytest.approx(theirs, rel=1e-6)


def test_open_loop_settles_at_half():
    """Uncontrolled: h/V at DC is Pm(0) G(0) = Kt/(R b + Kt Ke) * Rf/Kf = 0.4950..."""
    expected = Kt / (R * b + Kt * Ke) * Rf / Kf
    m = reference_metrics(0, 0, 0, open_loop=True)
    assert m.steady_state == pytest.approx(expected, rel=1e-12)
    assert round(m.steady_state, 3) == 0.495
    assert m.overshoot_pct == 0.0


def test_paper_cases_carry_table_i():
    """hilbench.paper's table is the one printed in the paper (typed twice, compared)."""
    by_name = {c.name: c for c in PAPER_CASES}
    for name, kp, ki, kd, *printed in TABLE_I:
        case = by_name[name]
        assert (case.kp, case.ki, case.kd) == (kp, ki, kd)
        assert case.paper == tuple(float(p) for p in printed)
    assert by_name["Open loop"].open_loop
    assert not math.isnan(by_name["Open loop"].paper[3])
