"""Actuator realism: the plant's supply clips the applied voltage (and counts what it cut),
the ECU's own limits with anti-windup, and the command-line options for both and for the
fixed-point PID."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pytest

import pump_dbc
from conftest import DBC, scenario_1ms
from hilbench.cli import build_parser, main
from hilbench.commands.options import scenario_from_args
from hilbench.errors import ConfigError
from hilbench.metrics import step_metrics
from hilbench.scenario import build_nodes, run_scenario
from plant_sim import ActuatorConfig, PlantNode, PumpTankModel, SensorConfig

DB = cantools.database.load_file(str(DBC), strict=True)


@pytest.fixture(scope="module")
def db():
    return pump_dbc.load(DBC)


def voltage_frame(volts, t, counter=[0]):  # noqa: B006 - one alive counter per test module
    """A MotorVoltage frame as the ECU would send it, E2E by cantools' own helper."""
    from cantools.autosar import compute_profile2_crc

    m = DB.get_message_by_name("MotorVoltage")
    counter[0] = (counter[0] + 1) % 15
    data = bytearray(m.encode({"Crc": 0, "Counter": counter[0], "Voltage": volts}))
    data[0] = compute_profile2_crc(bytes(data), m.dbc.attributes["E2EDataID"].value)
    return can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=False, data=data)


# ---------------------------------------------------------------------- the plant's supply


@pytest.mark.parametrize("command,applied", [(100.0, 24.0), (-50.0, 0.0), (12.0, 12.0)])
def test_a_constant_command_settles_at_the_dc_gain_times_the_clipped_voltage(db, command, applied):
    """Supply 0-24 V: 100 V applies 24 V, a negative command 0 V (the pump cannot run
    backwards). After 20 s (80 tank time constants A Rf = 0.25 s) the state is
    -A^-1 B times the applied voltage."""
    plant = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        actuator=ActuatorConfig(supply_v=(0.0, 24.0)),
    )
    plant.step(0.0, [voltage_frame(command, 0.0)])
    assert plant.u_v == pytest.approx(applied, abs=1e-9)
    plant.step(20.0, [])
    expected = PumpTankModel().dc_gain * applied
    np.testing.assert_allclose(plant.x, expected, rtol=1e-9, atol=1e-12)
    assert plant.commanded_v == pytest.approx(command, abs=1e-4)
    assert plant.counters.supply_clipped_frames == (command != applied)


def test_clipped_frames_and_volt_seconds_are_counted_exactly(db):
    """Supply 0-24 V, commands (t, V): (0, 10) (0.01, 30) (0.025, -5) (0.04, 24) (0.05, 50),
    counted up to t = 0.06. By hand: 30 V is cut by 6 V for 15 ms (0.09 V s), -5 V by 5 V
    below for 15 ms (0.075 V s), 50 V by 26 V for 10 ms (0.26 V s); 24 V is not clipped."""
    plant = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.005, speed_period_s=0.005),
        actuator=ActuatorConfig(supply_v=(0.0, 24.0)),
    )
    for t, v in ((0.0, 10.0), (0.01, 30.0), (0.025, -5.0), (0.04, 24.0), (0.05, 50.0)):
        plant.step(t, [voltage_frame(v, t)])
        assert 0.0 <= plant.u_v <= 24.0
    plant.step(0.06, [])
    c = plant.counters
    assert c.supply_clipped_frames == 3
    assert c.supply_clipped_s == pytest.approx(0.040, rel=1e-12)
    assert c.supply_cut_high_v_s == pytest.approx(0.09 + 0.26, rel=1e-9)
    assert c.supply_cut_low_v_s == pytest.approx(0.075, rel=1e-9)


@pytest.mark.parametrize(
    "supply",
    [
        (24.0, 0.0),
        (0.0, 0.0),
        (float("nan"), 24.0),
        (0.0, float("inf")),
        (5.0, 24.0),
        ("a", 1),
        (1.0,),
    ],
)
def test_a_bad_supply_is_a_one_line_error(db, supply):
    with pytest.raises(ValueError, match="supply_v") as err:
        ActuatorConfig(supply_v=supply)
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="actuator.supply_v"):
        scenario_1ms("x", [("actuator.supply_v", supply)])


@pytest.mark.parametrize("limits", [(1.0, 1.0), (2.0, -2.0), (0.0, float("nan"))])
def test_bad_ecu_limits_are_a_config_error(limits):
    with pytest.raises(ConfigError, match="ecu.limits_v"):
        scenario_1ms("x", [("ecu.limits_v", limits)])


def test_ecu_limits_outside_the_dbc_range_are_a_config_error():
    with pytest.raises(ConfigError, match="DBC range"):
        build_nodes(scenario_1ms("x", [("ecu.kp", 1), ("ecu.limits_v", (0.0, 1e6))]))


def _pid_10ms(*settings):
    """The paper's PID 12/15/3 with the ECU and the sensors at 10 ms (the task at the
    sensors' sample)."""
    return scenario_1ms(
        "PID", [("ecu.kp", 12), ("ecu.ki", 15), ("ecu.kd", 3), ("ecu.period_s", 0.01), *settings]
    )


def test_a_supply_that_clips_nothing_leaves_the_log_byte_identical(tmp_path):
    """Off by default; a supply wider than every command changes no frame."""
    a = run_scenario(_pid_10ms(("run.duration_s", 1.0)), tmp_path / "a.log")
    b = run_scenario(
        _pid_10ms(("run.duration_s", 1.0), ("actuator.supply_v", (-1000.0, 1000.0))),
        tmp_path / "b.log",
    )
    assert a.log.read_bytes() == b.log.read_bytes()
    assert b.plant["supply_clipped_frames"] == 0 and b.plant["supply_cut_high_v_s"] == 0.0


# --------------------------------------------------------------- windup and anti-windup


def _iterms(log):
    """ITerm of every EcuPidTerms1 frame in the log, decoded by cantools."""
    m = DB.get_message_by_name("EcuPidTerms1")
    return np.array(
        [
            DB.decode_message(x.arbitration_id, x.data)["ITerm"]
            for x in can.LogReader(str(log))
            if x.arbitration_id == m.frame_id
        ]
    )


@pytest.fixture(scope="module")
def big_step(tmp_path_factory):
    """PID 12/15/3 at 10 ms, a 10 m step (20.2 V in steady state: 10 m / 0.495 m/V), so
    a 0-24 V supply clips for most of the rise; the ECU told of the supply or not."""
    out = tmp_path_factory.mktemp("windup")
    big = [("run.setpoint_m", 10.0), ("run.duration_s", 6.0), ("actuator.supply_v", (0.0, 24.0))]
    return {
        "unaware": run_scenario(_pid_10ms(*big), out / "unaware.log"),
        "limited": run_scenario(
            _pid_10ms(*big, ("ecu.limits_v", (0.0, 24.0))), out / "limited.log"
        ),
    }


def test_an_ecu_unaware_of_the_supply_winds_its_integral_up(big_step):
    """The ECU's limits are the DBC's: its integral alone grows past the 24 V the supply
    can ever apply, while the supply cuts what the ECU asks beyond 24 V."""
    r = big_step["unaware"]
    assert _iterms(r.log).max() > 24.0
    assert r.plant["supply_clipped_frames"] > 0 and r.plant["supply_cut_high_v_s"] > 1.0


def test_an_ecu_with_the_supply_limits_holds_its_integral_and_overshoots_less(big_step):
    """With the ECU's limits at 0-24 V, conditional integration holds the integral while the
    output is limited: it never exceeds what 24 V delivers, the supply has nothing left to
    clip, and the level overshoots less and settles sooner (measured from the true level)."""
    unaware, limited = big_step["unaware"], big_step["limited"]
    assert _iterms(limited.log).max() <= 24.0
    assert limited.plant["supply_clipped_frames"] == 0
    assert limited.ecu["output_limited_cycles"] > 0
    m_unaware = step_metrics(unaware.t, unaware.level_m, t_step=0.0)
    m_limited = step_metrics(limited.t, limited.level_m, t_step=0.0)
    assert m_limited.overshoot_pct < m_unaware.overshoot_pct
    assert m_limited.settling_time_s < m_unaware.settling_time_s


# ---------------------------------------------------------------------- the options


def _actuator_settings(s):
    return {
        "supply_v": s.actuator.supply_v,
        "ecu_limits_v": s.ecu.limits_v,
        "fixed_point": s.ecu.fixed_point,
        "pump_timeout_s": s.actuator.timeout_s,
    }


def test_options_give_the_scenario_fields():
    args = build_parser().parse_args(
        [
            "run",
            "--supply",
            "0,24",
            "--ecu-limits=-5,24",
            "--fixed-point",
            "q16.16",
            "--pump-timeout",
            "0.05",
        ]
    )
    assert _actuator_settings(scenario_from_args(args)) == {
        "supply_v": (0.0, 24.0),
        "ecu_limits_v": (-5.0, 24.0),
        "fixed_point": "Q16.16",
        "pump_timeout_s": 0.05,
    }
    args = build_parser().parse_args(["paper"])
    assert _actuator_settings(scenario_from_args(args)) == {
        "supply_v": None,
        "ecu_limits_v": None,
        "fixed_point": None,
        "pump_timeout_s": None,
    }


BAD = [
    (["--supply", "24,0"], "--supply"),
    (["--supply", "0"], "--supply"),
    (["--supply", "0,24,48"], "--supply"),
    (["--supply", "a,b"], "--supply"),
    (["--supply", "5,24"], "--supply"),
    (["--supply", "0,inf"], "--supply"),
    (["--ecu-limits", "1,1"], "--ecu-limits"),
    (["--ecu-limits", "0,nan"], "--ecu-limits"),
    (["--ecu-limits", "0,1e9"], "limits"),  # beyond the DBC's range: found once it is loaded
    (["--fixed-point", "Q16"], "--fixed-point"),
    (["--fixed-point", "Q8.0"], "--fixed-point"),
    (["--fixed-point", "Q8.8"], "Q8.8"),  # Kd/dt = 300 V/m at 10 ms does not fit
]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "paper"])
@pytest.mark.parametrize("args,culprit", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_actuator_options_are_one_line(command, args, culprit, tmp_path, capsys):
    extra = ["--ecu-period", "0.01", "--duration", "0.5", "--jobs", "1", "--no-plot"]
    argv = [
        command,
        *args,
        "--out",
        str(tmp_path),
        *(extra if command == "paper" else ["--duration", "0.5"]),
    ]
    try:
        status = main(argv)
    except SystemExit as exit_:
        status = exit_.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert culprit in lines[0]
