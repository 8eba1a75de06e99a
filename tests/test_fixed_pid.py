"""firmware_sim.fixed_pid: the PID in integer arithmetic, against integers worked by hand and
against the float PID within a bound derived from the formats' LSBs."""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest

import pump_dbc
from conftest import DBC, sender_frame
from firmware_sim import EcuConfig, FixedPid, Pid, PumpEcu, QFormat


def test_q_format_parse_and_range():
    q = QFormat.parse("Q16.16")
    assert (q.integer_bits, q.fraction_bits, q.word_bits) == (16, 16, 32)
    assert (q.min_int, q.max_int) == (-(2**31), 2**31 - 1)
    assert q.lsb == 1 / 65536
    q8 = QFormat.parse("q8.8")
    assert str(q8) == "Q8.8" and q8.to_float(q8.max_int) == 127.99609375
    assert QFormat.parse("Q1.31").max_int == 2**31 - 1


@pytest.mark.parametrize(
    "text",
    [
        "Q16",
        "16.16",
        "Q0.16",
        "Q16.15",
        "Q8.0",
        "Q4.4",
        "Q32.0",
        "Q33.31",
        "Qa.b",
        "Q16.16.1",
        "",
        "Q-1.17",
    ],
)
def test_bad_formats_are_one_line_value_errors(text):
    with pytest.raises(ValueError) as err:
        QFormat.parse(text)
    assert "\n" not in str(err.value) and "Q" in str(err.value)


def test_a_few_cycles_in_q8_8_by_hand():
    """Q8.8 (LSB 1/256), Kp 2.5, Ki 1, Kd 0.25, dt 0.25 s: coefficients Kp = 640,
    Ki dt = 0.25 -> 64, Kd/dt = 1 -> 256. Products rounded half up: (a b + 128) >> 8."""
    pid = FixedPid(2.5, 1.0, 0.25, fmt="Q8.8", dt_s=0.25)
    assert pid.coefficients_q == (640, 64, 0, 256)
    # Cycle 1: e = 1 - 0.7 = 0.3 -> round(76.8) = 77.
    #   P = (640*77 + 128) >> 8 = 49408 >> 8 = 193   (192.5 rounds up)
    #   I = (64*77 + 128) >> 8 = 5056 >> 8 = 19       (19.25)
    #   D = 0 (first call); output 212 / 256
    t = pid.update(1.0, 0.7, 0.25)
    assert (t.error, t.p, t.i, t.d) == (77 / 256, 193 / 256, 19 / 256, 0.0)
    assert t.output == t.demand == 212 / 256 and not t.limited
    # Cycle 2: e = 1 - 1.3 = -0.3 -> -77.
    #   P = (640*-77 + 128) >> 8 = -49152 >> 8 = -192   (-192.5 rounds up, towards +inf)
    #   I = 19 + ((64*-77 + 128) >> 8) = 19 + (-4800 >> 8) = 19 - 19 = 0   (-18.75)
    #   D = (256 * (-77 - 77) + 128) >> 8 = -39296 >> 8 = -154
    t = pid.update(1.0, 1.3, 0.25)
    assert (t.error, t.p, t.i, t.d) == (-77 / 256, -192 / 256, 0.0, -154 / 256)
    assert t.output == (-192 - 154) / 256
    # Cycle 3: e = 1 - 1 = 0: P = 0, I = 0, D = (256 * (0 + 77) + 128) >> 8 = 77.
    t = pid.update(1.0, 1.0, 0.25)
    assert (t.p, t.i, t.d, t.output) == (0.0, 0.0, 77 / 256, 77 / 256)
    assert pid.saturated == 0


def test_saturation_at_the_format_limit_is_counted_not_wrapped():
    """Q8.8 holds at most 32767 / 256 = 127.996."""
    pid = FixedPid(100.0, fmt="Q8.8", dt_s=1.0)
    t = pid.update(2.0, 0.0, 1.0)  # P = 100 * 2 = 200 does not fit
    assert t.p == 32767 / 256 and t.output == 32767 / 256
    assert pid.saturations["p"] == 1 and pid.saturated == 1
    t = pid.update(-2.0, 0.0, 1.0)
    assert t.p == -128.0 and pid.saturations["p"] == 2
    # An error beyond the range: 200 m.
    pid.update(200.0, 0.0, 1.0)
    assert pid.saturations["error"] == 1

    integ = FixedPid(0.0, 100.0, fmt="Q8.8", dt_s=1.0)  # Ki dt = 100: +100 V per cycle at e = 1
    outs = [integ.update(1.0, 0.0, 1.0) for _ in range(3)]
    # 100, then 200 -> 127.996 (saturated), then held there (saturated again).
    assert [o.i for o in outs] == [100.0, 32767 / 256, 32767 / 256]
    assert integ.saturations["integral"] == 2


def test_the_derivative_kick_at_1_ms_fits_q16_16_and_not_q8_8():
    """Kd 3, dt 1 ms: Kd/dt = 3000 V/m; a 1 m step of the error asks for 3000 V."""
    pid = FixedPid(0.0, 0.0, 3.0, fmt="Q16.16", dt_s=0.001)
    pid.update(0.0, 0.0, 0.001)
    t = pid.update(1.0, 0.0, 0.001)
    assert t.d == 3000.0 and pid.saturated == 0
    assert FixedPid(0.0, 0.0, 5.0, fmt="Q16.16", dt_s=0.001).coefficients_q[3] == 5000 * 65536
    with pytest.raises(ValueError, match=r"Q8\.8.*Kd/dt = 3000"):
        FixedPid(12.0, 15.0, 3.0, fmt="Q8.8", dt_s=0.001)
    # In Q24.8 (int32, 8 fraction bits) it fits.
    q24 = FixedPid(0.0, 0.0, 3.0, fmt="Q24.8", dt_s=0.001)
    q24.update(0.0, 0.0, 0.001)
    assert q24.update(1.0, 0.0, 0.001).d == 3000.0


def test_anti_windup_holds_the_integral_as_the_float_pid_does():
    """Limits [0, 2] V, Kp 1, Ki 10, e = 5: demand 5 + 0.5 is limited and pushes further
    into the limit, so the integral stays 0 (conditional integration), in both PIDs."""
    for pid in (
        FixedPid(1.0, 10.0, fmt="Q16.16", dt_s=0.01, output_min=0, output_max=2),
        Pid(1.0, 10.0, output_min=0, output_max=2),
    ):
        for _ in range(5):
            t = pid.update(5.0, 0.0, 0.01)
        assert t.output == 2.0 and t.limited and pid.integral == 0.0


def test_output_limits_beyond_the_format_range_become_the_format_range():
    """The DBC's +-200 kV in Q16.16 (range 32768): P 30000 + D 30000 = 60000 V saturates
    at the format's end, counted as an output saturation."""
    pid = FixedPid(30000.0, 0.0, 300.0, fmt="Q16.16", dt_s=0.01, output_min=-2e5, output_max=2e5)
    pid.update(0.0, 0.0, 0.01)
    t = pid.update(1.0, 0.0, 0.01)
    assert (t.p, t.d, t.demand) == (30000.0, 30000.0, 60000.0)
    assert t.output == (2**31 - 1) / 65536 and t.limited
    assert pid.saturations == {
        "error": 0,
        "measurement": 0,
        "p": 0,
        "integral": 0,
        "d": 0,
        "output": 1,
    }


def test_long_random_sequence_stays_within_the_lsb_bound_of_the_float_pid():
    """The bound, per cycle, with h = LSB/2 and the float PID's terms as the reference:

    - the error and each coefficient are rounded to nearest: errors <= h each;
    - P = round(Kp_q e_q): |P_q - Kp e| <= |Kp_q| h + |e| h + h (the product's rounding);
    - the integral adds round(KiDt_q e_q): each increment is off by <= |KiDt_q| h + |e| h + h,
      so the integral by at most the sum of those so far;
    - D = round(c_q (x_k - x_{k-1})_q): the difference of two rounded samples is off by
      <= 2h, so |D_q - D| <= 2 |c_q| h + |de| h + h.
    """
    rng = np.random.default_rng(7)
    kp, ki, kd, dt = 12.0, 15.0, 3.0, 0.01
    fixed = FixedPid(kp, ki, kd, fmt="Q16.16", dt_s=dt)
    ref = Pid(kp, ki, kd)
    h = fixed.fmt.lsb / 2
    kp_q, kidt_q, _, c_q = (fixed.fmt.to_float(c) for c in fixed.coefficients_q)
    i_bound = 0.0
    last_e = None
    worst = 0.0
    for r, y in rng.uniform(-1.0, 1.0, size=(5000, 2)):
        f, t = fixed.update(r, y, dt), ref.update(r, y, dt)
        e = r - y
        p_bound = (abs(kp_q) + abs(e) + 1) * h
        i_bound += (abs(kidt_q) + abs(e) + 1) * h
        d_bound = 0.0 if last_e is None else (2 * abs(c_q) + abs(e - last_e) + 1) * h
        last_e = e
        slack = 1e-9  # the float PID's own rounding
        assert abs(f.p - t.p) <= p_bound + slack
        assert abs(f.i - t.i) <= i_bound + slack
        assert abs(f.d - t.d) <= d_bound + slack
        assert abs(f.output - t.output) <= p_bound + i_bound + d_bound + slack
        worst = max(worst, abs(f.output - t.output))
    assert fixed.saturated == 0
    assert worst > 0  # the two really differ: the test compares two computations


def test_bad_settings_are_value_errors():
    with pytest.raises(ValueError, match="kp"):
        FixedPid(math.inf, fmt="Q16.16", dt_s=0.01)
    with pytest.raises(ValueError, match="fixed-point format"):
        FixedPid(1.0, fmt="Q16", dt_s=0.01)
    with pytest.raises(ValueError, match="no range"):
        FixedPid(1.0, fmt="Q8.8", dt_s=0.01, output_min=0.0, output_max=0.001)


# ------------------------------------------------------------------------ in the ECU

DB = cantools.database.load_file(str(DBC), strict=True)


def _frame(name, t, **values):
    return sender_frame(name, t, DB, **values)


def test_the_ecu_runs_the_fixed_point_pid_and_sends_its_output():
    """Q8.8, Kp 2.5, Ki 1, dt 0.25 (as by hand above): level 0.7 m, setpoint 1 m ->
    (193 + 19) / 256 V on the bus (to the DBC's 0.1 mV)."""
    ecu = PumpEcu(
        pump_dbc.load(DBC),
        EcuConfig(kp=2.5, ki=1.0, kd=0.0, period_s=0.25, phase_s=0.0, fixed_point="Q8.8"),
    )
    assert isinstance(ecu.pid, FixedPid)
    out = ecu.step(
        0.0,
        [
            _frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=1),
            _frame("TankLevel", 0.0, Level=0.7, Counter=0),
        ],
    )
    v = [
        DB.decode_message(m.arbitration_id, m.data)["Voltage"]
        for m in out
        if m.arbitration_id == DB.get_message_by_name("MotorVoltage").frame_id
    ]
    assert v == [pytest.approx(212 / 256, abs=1e-4)]
    assert ecu.counters.fixed_point_saturated == dict.fromkeys(
        ("error", "measurement", "p", "integral", "d", "output"), 0
    )
