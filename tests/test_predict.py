"""The analytic prediction (hilbench.predict) against independent oracles.

- the bench itself (``run_scenario``: frames, DBC encoding, the wire, the runtime's order
  of stepping), over a grid of ECU periods, wire latencies, phases and the paper's
  controllers: every metric within 1 %, the overshoot within 0.2 points, and the level
  within 1e-4 of its scale at every probe instant;
- python-control: the ZOH-sampled plant (from the paper's transfer functions, not from
  ``plant_sim``) in feedback with the discrete PID's transfer function, and with a delay of
  whole periods ``z^-m``, stepped by ``control.step_response``;
- the continuous reference (``hilbench.reference``) as the period goes to zero;
- hand-worked timings for the runtime's tie rules (which sample a control cycle sees, when
  a command takes effect), each then confirmed by a bench run;
- ``prediction_applies``'s reasons for what is not linear.
"""

from __future__ import annotations

import math
from pathlib import Path

import can
import control
import numpy as np
import pytest

import pump_dbc
from firmware_sim import EcuConfig
from hilbench.errors import ConfigError
from hilbench.predict import (
    LoopTiming,
    discrete_loop,
    loop_timing,
    predict,
    predict_metrics,
    prediction_applies,
)
from hilbench.reference import reference_metrics, reference_response, transfer_function
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig
from hilbench.wire import WireConfig
from plant_sim import PumpTankModel, SensorConfig

FIGURES = ("rise_time_s", "settling_time_s", "steady_state", "peak", "peak_time_s")


def _scenario(gains, period_s, latency_s=0.0, phase_s=0.0, duration_s=4.0, wire=None, settings=()):
    """The paper preset (sensors at the ECU period) plus a pure-latency wire, if any;
    ``settings``: (path, value) pairs of the settings model on top."""
    kp, ki, kd = gains
    if wire is None and latency_s:
        wire = WireConfig(bitrate=None, latency_s=latency_s)
    s = Scenario(
        name="predict",
        ecu=EcuConfig(kp=kp, ki=ki, kd=kd, period_s=period_s, phase_s=phase_s),
        run=RunConfig(duration_s=duration_s),
        wire=wire,
    )
    return s.with_settings(dict(settings).items())


def _split(case):
    """A case's latency, phase and wire, and its other settings (paths)."""
    case = dict(case)
    return (
        case.pop("latency_s", 0.0),
        case.pop("phase_s", 0.0),
        {"wire": case.pop("wire", None), "settings": case},
    )


def _assert_agrees(scenario, tmp_path):
    """The prediction is the bench's run: metrics (1 %, 0.2 points) and the whole series."""
    assert prediction_applies(scenario) is None
    pred = predict(scenario)
    bench = run_scenario(scenario, tmp_path / "run.log")
    assert pred.step_time_s == pytest.approx(bench.step_time_s, abs=1e-12)
    assert pred.t.shape == bench.t.shape
    assert np.allclose(pred.t, bench.t, rtol=0, atol=1e-9)
    scale = max(1.0, float(np.max(np.abs(bench.level_m))))
    assert np.max(np.abs(pred.level_m - bench.level_m)) < 1e-4 * scale
    p, b = pred.metrics, bench.bench
    assert p.overshoot_pct == pytest.approx(b.overshoot_pct, abs=0.2)
    for key in FIGURES:
        pv, bv = getattr(p, key), getattr(b, key)
        if math.isnan(bv):
            assert math.isnan(pv), key
        else:
            assert pv == pytest.approx(bv, rel=0.01), key
    return pred, bench


# -- against the bench ------------------------------------------------------------------------

PERIODS = (0.001, 0.005, 0.01, 0.02)
LATENCIES = (0.0, 0.003, 0.012, 0.025)  # 12 ms: more than a period at 10 ms


def _phases(period):
    return (0.0, 0.001 if period > 0.001 else 0.0005)  # a phase must be below the period


GRID = [(p, lat, ph) for p in PERIODS for lat in LATENCIES for ph in _phases(p)]


@pytest.mark.slow
@pytest.mark.parametrize(("period", "latency", "phase"), GRID)
def test_prediction_is_the_bench_over_the_grid(period, latency, phase, tmp_path):
    """PID 12/15/3 (the README's worked example) at every point of the grid."""
    _assert_agrees(
        _scenario((12, 15, 3), period, latency, phase, duration_s=1.5 if period < 0.005 else 3.0),
        tmp_path,
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "gains",
    [(10, 10, 0), (10, 0, 5), (9, 15, 2), (10, 0, 0)],
    ids=["PI-10-10", "PD-10-5", "PID-9-15-2", "P-10"],
)
@pytest.mark.parametrize(
    ("period", "latency", "phase"),
    [
        (0.001, 0.003, 0.0005),
        (0.005, 0.025, 0.0),
        (0.01, 0.012, 0.001),
        (0.02, 0.0, 0.0),
        (0.02, 0.025, 0.001),
    ],
)
def test_prediction_is_the_bench_for_the_other_controllers(gains, period, latency, phase, tmp_path):
    """The other four controllers of Table I on a corner of each period of the grid."""
    _assert_agrees(_scenario(gains, period, latency, phase, duration_s=3.0), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize(
    "case",
    [
        # sensors 10x the ECU rate
        {"sensors.level_period_s": 0.001, "phase_s": 0.001, "latency_s": 0.0025},
        {"sensors.level_period_s": 0.002, "phase_s": 0.0035},  # a phase between two samples
        {"ecu.derivative_on": "measurement", "latency_s": 0.004},
        {"ecu.derivative_filter_s": 0.02, "latency_s": 0.013},
        {"ecu.derivative_on": "measurement", "ecu.derivative_filter_s": 0.005, "phase_s": 0.002},
        {"run.step_at_s": 0.3055, "run.setpoint_m": 0.5},  # a step off every grid, half a metre
        {"run.step_at_s": 0.0},  # the step waits for the ECU's RUN (the tester's next tick)
        {"wire": WireConfig(bitrate=500_000)},
        {"wire": WireConfig(bitrate=1_000_000, latency_s=0.0123), "phase_s": 0.002},
        {"wire": WireConfig(bitrate=250_000, stuffing=False), "phase_s": 0.002},
    ],
    ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()),
)
def test_prediction_is_the_bench_in_the_other_settings(case, tmp_path):
    latency, phase, kw = _split(case)
    _assert_agrees(_scenario((12, 15, 3), 0.01, latency, phase, **kw), tmp_path)


@pytest.mark.slow
def test_open_loop_is_predicted(tmp_path):
    s = _scenario(
        (0, 0, 0), 0.01, 0.007, duration_s=6.0, settings={"name": "open", "run.open_loop": True}
    )
    pred, _ = _assert_agrees(s, tmp_path)
    # the paper's open loop: DC gain 0.5 m/V (eqs. (8), (13)) reached from 1 V
    num, den = transfer_function(0, 0, 0, open_loop=True)
    assert pred.metrics.steady_state == pytest.approx(num[-1] / den[-1], rel=1e-3)


# -- the runtime's tie rules, worked by hand --------------------------------------------------

FRAME_500K_NS = 135 * 2000  # an 8-byte frame, worst-case stuffing, at 500 kbit/s


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        # no wire: the plant steps before the ECU, so a sample taken at the control instant is used
        ({}, {"first_control_ns": 500_000_000, "age_ns": 0, "actuation_ns": 0}),
        # the task 1 ms after the 10 ms sample: that sample, 1 ms old
        (
            {"phase_s": 0.001},
            {"first_control_ns": 501_000_000, "age_ns": 1_000_000, "actuation_ns": 0},
        ),
        # ... but with a 1 ms sensor there is a sample at the control instant itself
        (
            {"phase_s": 0.001, "sensors.level_period_s": 0.001},
            {"first_control_ns": 501_000_000, "age_ns": 0},
        ),
        # a zero-time wire delivers after the nodes stepped: the ECU sees frames one cycle late
        (
            {"wire": WireConfig(bitrate=None)},
            {"first_control_ns": 510_000_000, "age_ns": 10_000_000, "actuation_ns": 0},
        ),
        # 3 ms of latency: the step frame lands at 503 ms, the next cycle uses it
        (
            {"latency_s": 0.003},
            {"first_control_ns": 510_000_000, "age_ns": 10_000_000, "actuation_ns": 3_000_000},
        ),
        # exactly a period: delivered at the control instant, before the ECU steps
        (
            {"latency_s": 0.01},
            {"first_control_ns": 510_000_000, "age_ns": 10_000_000, "actuation_ns": 10_000_000},
        ),
        # 500k, task at the sampling instant: MotorVoltage (0x100) wins over TankLevel (0x110),
        # which comes second, at 540 us, too late for this cycle
        (
            {"wire": WireConfig(bitrate=500_000)},
            {"first_control_ns": 510_000_000, "age_ns": 10_000_000, "actuation_ns": FRAME_500K_NS},
        ),
        # 500k, task 1 ms later: the level (alone at 0x110) is there after 270 us
        (
            {"wire": WireConfig(bitrate=500_000), "phase_s": 0.001},
            {"first_control_ns": 501_000_000, "age_ns": 1_000_000, "actuation_ns": FRAME_500K_NS},
        ),
    ],
)
def test_tie_rules_at_equal_instants(settings, expected, tmp_path):
    latency, phase, kw = _split(settings)
    s = _scenario((12, 15, 3), 0.01, latency, phase, duration_s=1.5, **kw)
    timing = loop_timing(s)
    assert isinstance(timing, LoopTiming)
    assert timing.step_ns == 500_000_000
    for key, value in expected.items():
        assert getattr(timing, key) == value, key
    _assert_agrees(s, tmp_path)  # and the bench does what the rules say


def test_a_period_late_sample_is_a_visibly_different_run():
    """The tie rules matter: a zero-time wire (the ECU one cycle late) is not the bare bus."""
    bare = predict(_scenario((12, 15, 3), 0.01, duration_s=3.0)).metrics
    late = predict(
        _scenario((12, 15, 3), 0.01, duration_s=3.0, wire=WireConfig(bitrate=None))
    ).metrics
    assert late.overshoot_pct > bare.overshoot_pct + 3


# -- against python-control -------------------------------------------------------------------


def _control_loop(kp, ki, kd, period_s, delay_periods=0):
    num, den = transfer_function(0, 0, 0, open_loop=True)  # Pm G, eqs. (8), (13)
    plant = control.sample_system(control.tf(num, den), period_s, "zoh")
    z = control.tf([1, 0], [1], period_s)
    pid = kp + ki * period_s * z / (z - 1) + kd * (z - 1) / (period_s * z)
    delay = control.tf([1], [1] + [0] * delay_periods, period_s)
    return control.feedback(pid * plant * delay, 1)


@pytest.mark.parametrize(
    ("gains", "period"),
    [((12, 15, 3), 0.01), ((9, 15, 2), 0.005), ((10, 10, 0), 0.02), ((10, 0, 5), 0.001)],
)
def test_sampled_levels_are_python_controls_discrete_loop(gains, period):
    pred = predict(_scenario(gains, period, duration_s=2.0))
    assert pred.timing.delay_ns == 0
    n = pred.sample_t.size
    t = np.arange(n) * period
    assert np.allclose(pred.sample_t, t, atol=1e-12)
    _, y = control.step_response(_control_loop(*gains, period), T=t)
    assert np.max(np.abs(pred.sample_level_m - y)) < 1e-7  # control's tf arithmetic: ~4e-9


@pytest.mark.parametrize(("latency", "periods"), [(0.01, 2), (0.02, 4), (0.025, 10)])
def test_whole_period_delays_are_python_controls_z_to_the_minus_m(latency, periods):
    # a latency L that is whole periods: the sample is L old and the command L late
    pred = predict(
        _scenario((12, 15, 3), 0.005 if latency == 0.025 else 0.01, latency, duration_s=2.0)
    )
    period = pred.timing.period_ns * 1e-9
    assert pred.timing.delay_ns == round(periods * period * 1e9)
    t = np.arange(pred.sample_t.size) * period
    _, y = control.step_response(_control_loop(12, 15, 3, period, periods), T=t)
    assert np.max(np.abs(pred.sample_level_m - y)) < 1e-7  # control's tf arithmetic: ~4e-9


def test_the_delay_is_continuous_across_whole_periods():
    """The augmentation switches form at whole periods (m grows, f returns to 0): a delay a
    nanosecond short of a period, or a nanosecond long, must be the same loop as at it."""
    model = PumpTankModel()
    kw = {"kp": 12, "ki": 15, "kd": 3, "period_ns": 10_000_000}
    for whole in (0, 10_000_000, 30_000_000):
        at = discrete_loop(model, delay_ns=whole, **kw).response(1.0, 300)
        for near in (whole - 1, whole + 1):
            if near < 0:
                continue
            xs, _us = discrete_loop(model, delay_ns=near, **kw).response(1.0, 300)
            assert np.max(np.abs(xs[:, 2] - at[0][:, 2])) < 1e-5
    # and a fraction lands between its whole neighbours: more delay, more overshoot
    peaks = [
        float(np.max(discrete_loop(model, delay_ns=d, **kw).response(1.0, 300)[0][:, 2]))
        for d in (0, 2_500_000, 5_000_000, 7_500_000, 10_000_000)
    ]
    assert peaks == sorted(peaks)


# -- the continuous limit ---------------------------------------------------------------------


@pytest.mark.slow
def test_prediction_tends_to_the_continuous_reference_as_the_period_shrinks():
    gains = (12, 15, 3)
    periods = (0.002, 0.0005, 0.0001)
    errors = []
    for period in periods:
        pred = predict(_scenario(gains, period, duration_s=2.0))
        ref = reference_response(*gains, pred.t)
        errors.append(float(np.max(np.abs(pred.level_m - ref))))
    # first order in T (the hold is about a half-period delay): error / T about constant
    per_period = [e / p for e, p in zip(errors, periods)]
    assert max(per_period) < 1.2 * min(per_period)
    assert errors[-1] < 1e-3
    m = predict(_scenario(gains, 0.0001, duration_s=4.0)).metrics
    ref = reference_metrics(*gains)
    assert m.overshoot_pct == pytest.approx(ref.overshoot_pct, abs=0.05)
    assert m.rise_time_s == pytest.approx(ref.rise_time_s, rel=0.01)
    assert m.settling_time_s == pytest.approx(ref.settling_time_s, rel=0.01)


# -- what is not linear -----------------------------------------------------------------------

#: PID 12/15/3 with the ECU at 1 ms (its task at the sampling instant) and the sensors at
#: the DBC's 10 ms.
FAST_ECU = Scenario(
    name="x",
    ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.001, phase_s=0.0),
    sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
)


@pytest.mark.parametrize(
    ("scenario", "words"),
    [
        (_scenario((12, 15, 3), 0.01, wire=WireConfig(bitrate=500_000, jitter_s=0.001)), "jitter"),
        (_scenario((12, 15, 3), 0.01, wire=WireConfig(bitrate=500_000, loss=0.01)), "loses frames"),
        (
            _scenario((12, 15, 3), 0.01, settings={"run.setpoint_before_m": 0.2}),
            "setpoint before the step",
        ),
        (
            _scenario((12, 15, 3), 0.01, settings={"dbc.file": "dbc/variants/level_12bit.dbc"}),
            "DBC other than",
        ),
        (
            _scenario((12, 15, 3), 0.01, settings={"sensors.level_period_s": 0.003}),
            "does not divide the ECU period",
        ),
        (FAST_ECU, "does not divide the ECU period"),
        # 125 kbit/s at 1 ms: three 1.08 ms frames a millisecond, the queue only grows and the
        # ECU's status (the highest ids) never gets through
        (_scenario((12, 15, 3), 0.001, wire=WireConfig(bitrate=125_000)), "never reached RUN"),
        # the derivative kick Kd / T = 300 kV at 10 us: beyond the DBC's 200 kV
        (_scenario((12, 15, 3), 1e-5, duration_s=0.05), "output limits"),
        (
            FAST_ECU.with_settings([("ecu.period_s", 0.01), ("actuator.supply_v", (0.0, 24.0))]),
            "0-24 V supply clips",
        ),
        (FAST_ECU.with_settings([("dbc.resolutions", (("Level", 0.001),))]), "resolutions"),
        (FAST_ECU.with_settings([("sensors.level.adc_bits", 12)]), "ADC"),
        (FAST_ECU.with_settings([("sensors.level.noise_m", 1e-3)]), "noise"),
        (FAST_ECU.with_settings([("ecu.fixed_point", "Q16.16")]), "fixed point"),
    ],
    ids=lambda v: v if isinstance(v, str) else "",
)
def test_reasons_for_what_is_not_linear(scenario, words):
    reason = prediction_applies(scenario)
    assert reason is not None and words in reason
    assert "\n" not in reason
    assert predict_metrics(scenario) is None
    with pytest.raises(ConfigError, match="no linear prediction"):
        predict(scenario)


def test_a_supply_wide_enough_does_not_clip():
    s = _scenario(
        (12, 15, 3),
        0.01,
        duration_s=2.0,
        settings={"name": "x", "actuator.supply_v": (-400.0, 400.0)},
    )
    assert prediction_applies(s) is None  # the 312 V kick fits
    assert float(np.max(predict(s).voltage_v)) == pytest.approx(312, abs=1)


@pytest.mark.slow
def test_contention_that_varies_is_refused_and_the_bench_shows_why(tmp_path):
    """250 kbit/s without stuff bits: 111 bits, 444 us a frame. At each 10 ms sample the
    level and speed frames take the bus for 888 us; every 100 ms the tester's frame (0x200,
    also due then) follows them, until 1332 us, so the voltage frame sent at 1 ms waits
    332 us behind it: its delay is 444 us in nine cycles of ten and 776 us in the tenth."""
    s = _scenario(
        (12, 15, 3),
        0.01,
        0.0,
        0.001,
        duration_s=1.0,
        wire=WireConfig(bitrate=250_000, stuffing=False),
    )
    reason = prediction_applies(s)
    assert reason is not None and "contention" in reason and "444-776 us" in reason
    run_scenario(s, tmp_path / "run.log")
    with can.LogReader(tmp_path / "run.log") as log:
        stamps = [round(m.timestamp * 1e9) for m in log if m.arbitration_id == 0x100]
    delays = {(t - 1_000_000) % 10_000_000 for t in stamps}  # after each 1 ms + k 10 ms
    assert delays == {444_000, 776_000}


# -- what the remaining difference is ---------------------------------------------------------


def _fine_dbc(tmp_path):
    """pump.dbc with the level in 1 pm and the voltage in 1 nV steps (48-bit signals, the
    same frames otherwise): a bench whose quantisation is a million times finer."""
    text = Path(pump_dbc.DBC_PATH).read_text()
    for old, new in (
        (
            "SG_ Voltage : 16|32@1- (0.0001,0) [-200000|200000]",
            "SG_ Voltage : 16|48@1- (1E-009,0) [-100000|100000]",
        ),
        (
            "SG_ Level : 16|32@1- (1E-006,0) [-2000|2000]",
            "SG_ Level : 16|48@1- (1E-012,0) [-100|100]",
        ),
    ):
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "fine.dbc"
    path.write_text(text)
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("gains", "period", "latency"), [((12, 15, 3), 0.01, 0.0), ((10, 10, 0), 0.02, 0.025)]
)
def test_the_difference_left_is_the_dbcs_quantisation(gains, period, latency, tmp_path):
    """Against pump.dbc (1 um, 0.1 mV) the level differs by about a micrometre; against the
    same bench with a million times finer signals, by about a picometre: nothing else in
    the bench differs from the prediction."""
    s = _scenario(gains, period, latency, duration_s=4.0)
    pred = predict(s)
    coarse = run_scenario(s, tmp_path / "coarse.log")
    fine = run_scenario(s.with_settings([("dbc.file", _fine_dbc(tmp_path))]), tmp_path / "fine.log")
    coarse_err = float(np.max(np.abs(pred.level_m - coarse.level_m)))
    fine_err = float(np.max(np.abs(pred.level_m - fine.level_m)))
    assert 1e-7 < coarse_err < 1e-4
    assert fine_err < 1e-9
    assert fine.bench.overshoot_pct == pytest.approx(pred.metrics.overshoot_pct, abs=1e-6)
