"""The tank's physical limits (off by default): a top with overflow, and a floor at 0.

Oracles: the paper's equations integrated independently (scipy's solve_ivp on
``L di/dt = V - R i - Ke omega``, ``J domega/dt = Kt i - b omega``,
``A dh/dt = omega / Kf - h / Rf``, to 1e-11), and the motor's closed-form step response for
the spilled volume."""

from __future__ import annotations

import hashlib
import math

import can
import cantools
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

import pump_dbc
from conftest import DBC, scenario_1ms
from hilbench.cli import main
from hilbench.errors import ConfigError
from hilbench.scenario import run_scenario
from plant_sim import PlantNode, PumpTankModel, PumpTankParams, SensorConfig, TankConfig
from plant_sim.model import (
    EMPTY,
    FREE,
    FULL,
    first_crossing_ns,
    full_tank_speed,
    hold_with_limits,
    spilled_m3,
)

DB = cantools.database.load_file(str(DBC), strict=True)
P = PumpTankParams()
PROBE_S = 0.001


@pytest.fixture(scope="module")
def db():
    return pump_dbc.load(DBC)


def voltage_frame(volts, t, counter=[0]):  # noqa: B006 - one alive counter per module
    from cantools.autosar import compute_profile2_crc

    m = DB.get_message_by_name("MotorVoltage")
    counter[0] = (counter[0] + 1) % 15
    data = bytearray(m.encode({"Crc": 0, "Counter": counter[0], "Voltage": volts}))
    data[0] = compute_profile2_crc(bytes(data), m.dbc.attributes["E2EDataID"].value)
    return can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=False, data=data)


def run_plant(db, commands, end_s, **tank):
    """Hold ``commands`` [(t, V), ...] until ``end_s``; the probe's level series and the plant."""
    batches = []
    plant = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        probe_period_s=PROBE_S,
        probe=lambda t0, rows: batches.append(rows[:, 2].copy()),
        tank=TankConfig(**tank),
    )
    for t, v in commands:
        plant.step(t, [voltage_frame(v, t)])
    plant.step(end_s, [])
    h = np.concatenate(batches)
    return np.arange(h.size) * PROBE_S, h, plant


def paper_ode(v):
    """The paper's eqs. (4), (5), (11) as an ODE in [i, omega, h] for a held voltage v."""

    def f(_t, x):
        i, w, h = x
        return [
            (v - P.R * i - P.Ke * w) / P.L,
            (P.Kt * i - P.b * w) / P.J,
            (w / P.Kf - h / P.Rf) / P.A,
        ]

    return f


def omega_step(v, t):
    """Closed form of omega(t) for v applied at t = 0 from rest: the poles of
    (J s + b)(L s + R) + Kt Ke, and the DC gain Kt / (b R + Kt Ke)."""
    p1, p2 = np.roots([P.J * P.L, P.J * P.R + P.b * P.L, P.b * P.R + P.Kt * P.Ke])
    k = P.Kt / (P.b * P.R + P.Kt * P.Ke)
    return k * v * (1 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2))


def test_a_full_tank_stays_at_its_top_and_spills_the_excess_exactly(db):
    """3 V: the steady level 0.495 x 3 = 1.485 m is above H = 1 m. The level rises as the
    unclamped level does, reaches H when it does, then stays at H; the spill from then to
    3 s is the integral of omega / Kf - H / Rf (omega monotone here: it only rises)."""
    H, V, T = 1.0, 3.0, 3.0
    t, h, plant = run_plant(db, [(0.0, V)], T, height_m=H)
    _, h_free, _ = run_plant(db, [(0.0, V)], T)
    sol = solve_ivp(paper_ode(V), (0, T), [0, 0, 0], dense_output=True, rtol=1e-11, atol=1e-13)
    t_cross = brentq(lambda s: sol.sol(s)[2] - H, 0.01, T, xtol=1e-13)
    # The unclamped run crosses at the same instant, to a probe step.
    k_free = int(np.argmax(h_free > H))
    assert t[k_free - 1] <= t_cross <= t[k_free]
    below = t < t_cross
    np.testing.assert_allclose(h[below], h_free[below], rtol=0, atol=1e-12)
    assert np.all(h[~below] == H) and h.max() == H
    # The plant left the free model within a ns of the oracle's crossing.
    assert plant.counters.overflow_s == pytest.approx(T - t_cross, abs=2e-9)
    spill, _ = quad(
        lambda s: omega_step(V, s) / P.Kf - H / P.Rf, t_cross, T, epsabs=1e-13, epsrel=1e-13
    )
    # below the steady excess, 0.990 x 3 - 2 = 0.97 m^3/s, over the whole time at the top
    assert 0.5 < spill < (0.990099 * V - H / P.Rf) * (T - t_cross)
    assert plant.counters.spilled_m3 == pytest.approx(spill, rel=1e-8)
    assert plant.x[2] == H


def test_the_tank_stops_spilling_when_the_pump_slows_and_the_level_falls(db):
    """3 V, then 0 V at 2 s: the spill stops when omega falls to Kf H / Rf = 2 rad/s, and
    from then on the level follows the paper's ODE started at (that instant, H)."""
    H, T = 1.0, 4.0
    t, h, plant = run_plant(db, [(0.0, 3.0), (2.0, 0.0)], T, height_m=H)
    up = solve_ivp(paper_ode(3.0), (0, 2), [0, 0, 0], rtol=1e-11, atol=1e-13)
    down = solve_ivp(paper_ode(0.0), (2, T), up.y[:, -1], dense_output=True, rtol=1e-11, atol=1e-13)
    t_leave = brentq(lambda s: down.sol(s)[1] - P.Kf * H / P.Rf, 2.0, T, xtol=1e-13)
    i_w = down.sol(t_leave)[:2]
    after = solve_ivp(
        paper_ode(0.0), (t_leave, T), [*i_w, H], dense_output=True, rtol=1e-11, atol=1e-13
    )
    spill_up, _ = quad(
        lambda s: omega_step(3.0, s) / P.Kf - H / P.Rf,
        brentq(
            lambda s: (
                solve_ivp(paper_ode(3.0), (0, s), [0, 0, 0], rtol=1e-11, atol=1e-13).y[2, -1] - H
            ),
            0.5,
            2.0,
            xtol=1e-12,
        ),
        2.0,
    )
    spill_down, _ = quad(lambda s: down.sol(s)[1] / P.Kf - H / P.Rf, 2.0, t_leave)
    assert plant.counters.spilled_m3 == pytest.approx(spill_up + spill_down, rel=1e-7)
    late = t > t_leave + PROBE_S
    np.testing.assert_allclose(h[late], after.sol(t[late])[2], rtol=0, atol=1e-8)
    assert h[late][-1] < 0.2 and np.all(h <= H)


def test_a_pump_running_backwards_empties_the_tank_to_zero_and_no_further(db):
    """3 V for 1 s fills to about 1.15 m; then -5 V: the unclamped level goes negative, the
    floored level reaches 0 at the same instant (to a probe step) and stays there."""
    cmds, T = [(0.0, 3.0), (1.0, -5.0)], 4.0
    t, h, plant = run_plant(db, cmds, T, floor=True)
    _, h_free, _ = run_plant(db, cmds, T)
    assert h_free.min() < -0.5  # the paper's model would go below an empty tank
    k = int(np.argmax(h_free < 0))
    np.testing.assert_allclose(h[:k], h_free[:k], rtol=0, atol=1e-12)
    assert np.all(h[k:] == 0.0) and h.min() == 0.0
    assert plant.counters.empty_s == pytest.approx(T - t[k], abs=PROBE_S)
    assert plant.counters.spilled_m3 == 0.0


def test_a_negative_voltage_from_rest_keeps_the_tank_empty(db):
    _, h, plant = run_plant(db, [(0.0, -2.0)], 1.0, floor=True, height_m=2.0)
    assert np.all(h == 0.0) and plant.counters.empty_s == pytest.approx(1.0, abs=1e-9)


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_limits_that_are_never_reached_leave_the_log_byte_identical(tmp_path):
    """Off by default; and a 5 m top with a floor, never reached by the PID preset (peak
    about 1.5 m, never below 0 from the start), gives the very same frames."""
    base = [("ecu.kp", 12), ("ecu.ki", 15), ("ecu.kd", 3), ("run.duration_s", 3.0)]
    a = run_scenario(scenario_1ms("PID", base), tmp_path / "a.log")
    b = run_scenario(
        scenario_1ms("PID", [*base, ("tank.height_m", 5.0), ("tank.floor", True)]),
        tmp_path / "b.log",
    )
    assert _digest(a.log) == _digest(b.log)
    np.testing.assert_array_equal(a.level_m, b.level_m)
    assert b.plant["spilled_m3"] == 0.0 and b.plant["overflow_s"] == 0.0


def test_a_run_with_a_low_tank_overflows_and_reports_it(tmp_path, capsys):
    assert main(["run", "--duration", "2", "--tank-height", "1.05", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "tank 1.05 m: spilled" in out
    import json

    row = (
        json.loads((tmp_path / "run.json").read_text())
        if (tmp_path / "run.json").exists()
        else json.loads(next(tmp_path.glob("*.json")).read_text())
    )
    assert row["settings"]["tank"]["height_m"] == 1.05
    assert row["runs"][0]["plant"]["spilled_m3"] > 0


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_bad_tank_heights_are_one_config_error(value):
    with pytest.raises(ConfigError, match="tank.height_m"):
        scenario_1ms("x", [("tank.height_m", value)])


def test_a_bad_floor_is_one_config_error():
    with pytest.raises(ConfigError, match="tank.floor"):
        scenario_1ms("x", [("tank.floor", "yes")])


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--tank-height", "0"],
        ["run", "--tank-height", "x"],
        ["paper", "--tank-height", "-2"],
    ],
)
def test_bad_tank_height_options_are_one_line(argv, capsys):
    try:
        status = main(argv)
    except SystemExit as stop:  # argparse's own errors exit from inside main
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tank-height" in err[0]


def test_the_plant_process_rejects_a_bad_tank_height(capsys):
    from plant_sim.__main__ import main as plant_main

    with pytest.raises(SystemExit) as exc:
        plant_main(["--bus", "virtual", "--tank-height", "0"])
    assert exc.value.code == 2
    assert "--tank-height" in capsys.readouterr().err


def test_no_linear_prediction_is_claimed_for_a_run_that_overflows(tmp_path, capsys):
    assert main(["run", "--duration", "2", "--tank-height", "1.05", "--out", str(tmp_path)]) == 0
    assert "prediction: none (the tank overflows at 1.05 m" in capsys.readouterr().out


def test_a_real_time_run_gives_the_plant_process_the_same_limits(tmp_path):
    """``node_commands`` passes the limits on, and the plant process builds a node with them
    (parsed as ``python -m plant_sim`` parses them)."""
    import argparse

    from hilbench.realtime import node_commands
    from plant_sim import __main__ as plant_main

    limits = [("tank.height_m", 1.25), ("tank.floor", True), ("actuator.timeout_s", 0.05)]
    cmd = node_commands(scenario_1ms("x", limits), "virtual", scenario_file=tmp_path / "a.toml")
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus")
    parser.add_argument("--dbc", default=str(DBC))
    plant_main._arguments(parser)
    args = parser.parse_args(cmd["plant"][3:])
    node = plant_main._build(args, pump_dbc.load(args.dbc))
    assert node.tank_height_m == 1.25 and node.level_floor is True
    assert node.voltage_timeout_s == 0.05  # the driver's watchdog
    cmd = node_commands(scenario_1ms("x"), "virtual", scenario_file=tmp_path / "b.toml")
    args = parser.parse_args(cmd["plant"][3:])
    node = plant_main._build(args, pump_dbc.load(args.dbc))
    assert node.tank_height_m is None and node.level_floor is False
    assert node.voltage_timeout_s is None


# -- the limits as functions of the model (plant_sim.model), against hand-computed values ----
# A motor at its steady state for omega: Kt i = b omega (eq. 4) gives i = omega (A), and
# V = R i + Ke omega (eq. 5) = 1.01 omega (V). Its tank then follows eq. (11),
# 0.5 dh/dt = omega - 2 h: h(t) = omega / 2 + (h0 - omega / 2) exp(-4 t).


def _steady(omega, h):
    return np.array([omega, omega, h, 1.01 * omega])


def test_a_full_tank_stays_full_from_kf_h_over_rf():
    """Kf H / Rf: 1 x 1 / 0.5 = 2 rad/s for the paper's tank; 1.3 x 0.8 / 0.4 = 2.6."""
    assert full_tank_speed(P, 1.0) == pytest.approx(2.0, rel=1e-15)
    assert full_tank_speed(PumpTankParams(Kf=1.3, Rf=0.4), 0.8) == pytest.approx(2.6, rel=1e-15)


def test_the_spill_is_the_inflow_integral_less_the_outflow_at_the_top():
    """eq. (1) at h = H: 3 rad pumped in 0.5 s is 3 m^3 in, 1 m / 0.5 x 0.5 s = 1 m^3 out."""
    assert spilled_m3(P, 3.0, 1.0, 500_000_000) == pytest.approx(2.0, rel=1e-15)


def test_the_crossing_is_found_to_the_nanosecond():
    """omega = 4 from h = 0: h = 2 (1 - exp(-4 t)) reaches 1 m at t = ln 2 / 4."""
    model = PumpTankModel()
    s = first_crossing_ns(model.hold_matrix_uncached_ns, _steady(4.0, 0.0), 10**9, 2, 1.0, None)
    assert abs(s - math.log(2) / 4 * 1e9) <= 1


def test_a_free_level_stops_at_the_top_when_it_reaches_it():
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(4.0, 0.0), 10**9, FREE, 1.0, False)
    assert abs(piece.d_ns - math.log(2) / 4 * 1e9) <= 1
    assert (piece.during, piece.after, piece.spilled_m3) == (FREE, FULL, 0.0)
    assert piece.z[2] == 1.0 and piece.z[1] == pytest.approx(4.0, rel=1e-9)


def test_a_free_level_stops_at_the_floor_when_it_reaches_it():
    """omega = -4 from 0.5 m: h = -2 + 2.5 exp(-4 t) is 0 at t = ln 1.25 / 4."""
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(-4.0, 0.5), 10**9, FREE, None, True)
    assert abs(piece.d_ns - math.log(1.25) / 4 * 1e9) <= 1
    assert (piece.during, piece.after) == (FREE, EMPTY) and piece.z[2] == 0.0


def test_a_free_level_below_its_limits_is_the_plain_hold():
    """omega = 1 from 0: h = 0.5 (1 - exp(-4 t)), 0.5 (1 - e^-2) = 0.43233 m after 0.5 s."""
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(1.0, 0.0), 500_000_000, FREE, 1.0, True)
    assert (piece.d_ns, piece.during, piece.after) == (500_000_000, FREE, FREE)
    assert piece.z[2] == pytest.approx(0.5 * (1 - math.exp(-2)), rel=1e-9)


def test_a_full_tank_above_its_holding_speed_spills_the_excess():
    """omega = 4 >= 2 for 0.5 s at H = 1 m: (4 / 1 - 1 / 0.5) x 0.5 = 1 m^3 spilled."""
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(4.0, 1.0), 500_000_000, FULL, 1.0, False)
    assert (piece.d_ns, piece.during, piece.after) == (500_000_000, FULL, FULL)
    assert piece.z[2] == 1.0 and piece.spilled_m3 == pytest.approx(1.0, rel=1e-9)


def test_a_full_tank_below_its_holding_speed_is_free_at_once():
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(1.0, 1.0), 500_000_000, FULL, 1.0, False)
    assert (piece.d_ns, piece.during, piece.after) == (1, FULL, FREE)


def test_an_empty_tank_stays_empty_while_the_pump_runs_backwards_and_not_after():
    model = PumpTankModel()
    piece = hold_with_limits(model, _steady(-4.0, 0.0), 500_000_000, EMPTY, None, True)
    assert (piece.d_ns, piece.during, piece.after, piece.z[2]) == (500_000_000, EMPTY, EMPTY, 0.0)
    piece = hold_with_limits(model, _steady(4.0, 0.0), 500_000_000, EMPTY, None, True)
    assert (piece.d_ns, piece.during, piece.after) == (1, EMPTY, FREE)
