"""The settings model: each setting declared once, every entry point a view of it.

``nodekit.settings`` (the machinery), ``hilbench.settings.Scenario`` (the model), the
command-line flags derived from it, scenario files, and the rule that a run's JSON or its
``--show-scenario`` output reruns the run byte for byte in virtual time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import ROOT
from firmware_sim import EcuConfig, MonitorConfig
from firmware_sim.__main__ import FLAGS as ECU_FLAGS
from firmware_sim.__main__ import EcuSettings
from hilbench.cli import build_parser, main
from hilbench.commands.options import ALL_GROUPS, scenario_from_args
from hilbench.errors import ConfigError
from hilbench.scenario import run_scenario
from hilbench.settings import PRESETS, RENAMED, RunConfig, Scenario, load_scenario
from hilbench.sweep import parse_sweep
from hilbench.testing import Bench
from hilbench.wire import WireConfig
from nodekit import settings as ns
from nodekit.cli import shown_value
from plant_sim import ActuatorConfig, PumpTankParams, SensorConfig, TankConfig
from plant_sim.__main__ import FLAGS as PLANT_FLAGS
from plant_sim.__main__ import PlantSettings
from plant_sim.sensors import LevelSensorConfig

# -- the machinery ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Inner:
    rate: float = ns.setting(2.0, "a rate", check=ns.positive)
    pair: tuple[float, float] | None = ns.setting(None, "a pair")

    def __post_init__(self) -> None:
        ns.validate(self)


@dataclass(frozen=True)
class _Outer:
    count: int = ns.setting(3, "a count", check=ns.whole(1, 9))
    inner: _Inner = ns.setting(doc="a table", factory=_Inner)
    maybe: _Inner | None = ns.setting(None, "an optional table")

    def __post_init__(self) -> None:
        ns.validate(self)


def test_values_are_coerced_to_their_declared_types():
    o = _Outer(inner=_Inner(rate=5, pair=[1, 2]))
    assert o.inner.rate == 5.0 and isinstance(o.inner.rate, float)
    assert o.inner.pair == (1.0, 2.0)


@pytest.mark.parametrize(
    "data, path, reason",
    [
        ({"count": 10}, "count", "must be a whole number from 1 to 9, got 10"),
        ({"count": 2.5}, "count", "expected a whole number, got 2.5"),
        ({"count": True}, "count", "expected a whole number, got True"),
        ({"inner": {"rate": -1}}, "inner.rate", "must be a finite number > 0, got -1.0"),
        ({"inner": {"rat": 1}}, "inner.rat", "unknown setting (did you mean 'rate'?)"),
        ({"inner": {"pair": [1]}}, "inner.pair", 'expected a list of 2 numbers or "none", got [1]'),
        ({"cont": 1}, "cont", "unknown setting (did you mean 'count'?)"),
    ],
)
def test_a_wrong_setting_names_its_path_and_what_is_wrong(data, path, reason):
    with pytest.raises(ns.SettingError) as err:
        ns.from_mapping(_Outer, data)
    assert (err.value.path, err.value.reason) == (path, reason)
    assert str(err.value) == f"{path}: {reason}"


def test_mappings_round_trip_through_toml():
    o = _Outer(count=4, inner=_Inner(rate=0.1, pair=(-1.5, 2.0)), maybe=_Inner(rate=7.0))
    text = ns.dump_toml(ns.to_mapping(o))
    assert ns.from_mapping(_Outer, tomllib.loads(text)) == o
    assert ns.from_mapping(_Outer, json.loads(json.dumps(ns.to_mapping(o, json=True)))) == o


def test_an_optional_table_starts_from_its_defaults():
    o = ns.with_value(_Outer(), "maybe.pair", (0.0, 1.0))
    assert o.maybe == _Inner(rate=2.0, pair=(0.0, 1.0))


def test_locate_finds_the_line_of_a_path():
    text = "count = 3\n\n[inner]\n# a comment\nrate = -1\n\n[maybe]\npair = [1, 2]\n"
    assert ns.locate(text, "count") == 1
    assert ns.locate(text, "inner.rate") == 5
    assert ns.locate(text, "maybe.pair") == 8
    assert ns.locate(text, "inner.pair") == 3  # not written: the table that would hold it
    assert ns.locate("inner.rate = 2\n", "inner.rate") == 1  # a dotted key


@pytest.mark.parametrize(
    "hint, text, value",
    [
        (float, "0.5", 0.5),
        (int | None, "none", None),
        (bool, "false", False),
        (tuple[float, float], "-24,24", (-24.0, 24.0)),
        (str, "Q16.16", "Q16.16"),
    ],
)
def test_command_line_text_is_parsed_by_the_fields_type(hint, text, value):
    assert ns.parse_text(hint, text) == value


def test_every_setting_is_documented():
    undocumented = [p for p, _, f in ns.leaves(Scenario) if not f.metadata.get("doc")]
    assert undocumented == []


# -- one default per knob, at every entry point ------------------------------------------------


def _run_args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["run", *argv])


def test_every_entry_point_has_the_models_defaults(tmp_path):
    """The Python API, ``hilbench run``, a sweep with an empty grid, the bench fixture and
    the two node processes start from the same settings, field by field."""
    model = Scenario()
    assert scenario_from_args(_run_args()) == model
    assert parse_sweep({}).base_scenario == model
    with Bench(tmp_path) as bench:
        bench.start()
        fixture = bench.scenario
    assert dataclasses.replace(fixture, name=None, run=model.run) == model
    assert dataclasses.replace(fixture.run, channel=model.run.channel) == model.run
    assert EcuSettings().ecu == model.ecu
    plant = PlantSettings()
    assert (plant.plant, plant.tank, plant.actuator, plant.sensors) == (
        model.plant,
        model.tank,
        model.actuator,
        model.sensors,
    )
    assert plant.ecu.period_s == model.ecu.period_s


def test_the_defaults_are_the_dbc_timing_and_the_papers_pid():
    """One story: the ECU at MotorVoltage's cycle time (10 ms in pump.dbc), its task 1 ms
    after the sensors' sample, the sensors at its period, the paper's PID 12/15/3."""
    s = Scenario().resolved()
    assert (s.ecu.kp, s.ecu.ki, s.ecu.kd) == (12.0, 15.0, 3.0)
    assert (s.ecu.period_s, s.ecu.phase_s) == (0.01, 0.001)
    assert s.sensor_periods_s() == (0.01, 0.01)
    paper = Scenario().with_settings(PRESETS["paper"]).resolved()
    assert (paper.ecu.period_s, paper.ecu.phase_s, paper.sensor_periods_s()) == (
        0.001,
        0.0,
        (0.001, 0.001),
    )


def test_the_phase_follows_a_fast_period():
    """``hilbench run --ecu-period 0.001``: the default phase (1 ms) would equal the period;
    at 1 ms or faster the task runs at the sample instead."""
    s = scenario_from_args(_run_args("--ecu-period", "0.001")).resolved()
    assert (s.ecu.period_s, s.ecu.phase_s) == (0.001, 0.0)
    assert scenario_from_args(_run_args("--ecu-period", "0.02")).resolved().ecu.phase_s == 0.001


def test_sensors_follow_the_ecu_period_built_in_python_too():
    s = Scenario(ecu=EcuConfig(period_s=0.001))
    assert s.sensor_periods_s() == (0.001, 0.001)
    assert Scenario(
        ecu=EcuConfig(period_s=0.001), sensors=SensorConfig(level_period_s=0.01)
    ).sensor_periods_s() == (0.01, 0.001)


def _setting_actions():
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in subs.choices.items():
        for action in sub._actions:
            if action.dest.startswith("setting:"):
                yield name, action


def test_no_parser_holds_a_default_of_its_own():
    """A setting's option defaults to nothing (argparse.SUPPRESS): the model's default
    applies, and the help states it, so the two cannot disagree."""
    actions = list(_setting_actions())
    assert len(actions) > 40
    for command, action in actions:
        assert action.default is argparse.SUPPRESS, (command, action.option_strings)


@pytest.mark.parametrize("title, flags", ALL_GROUPS, ids=[t.split(" ")[0] for t, _ in ALL_GROUPS])
def test_each_flag_names_a_field_and_its_help_states_the_models_default(title, flags):
    model = Scenario()
    helps = {a.option_strings[0]: a.help for command, a in _setting_actions() if command == "run"}
    for f in flags:
        cls, field = ns.field_at(Scenario, f.paths[0])
        if f.help is None:
            assert field.metadata["doc"] in helps[f.flag], f.flag
        if f.metavar is not None:  # an option with a value (not a switch) states the default
            value: object = model
            for part in f.paths[0].split("."):
                value = None if value is None else getattr(value, part)
            assert helps[f.flag].endswith(f"(default: {shown_value(value)})"), f.flag


def test_the_node_processes_flags_are_views_of_the_same_fields():
    for root, flags in ((EcuSettings(), ECU_FLAGS), (PlantSettings(), PLANT_FLAGS)):
        for f in flags:
            for path in f.paths:
                ns.field_at(type(root), path)  # raises for a path the model does not have


def test_margin_help_states_its_real_duration(capsys):
    with pytest.raises(SystemExit):
        main(["margin", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "simulated time after the step, s (default: 5)" in out
    assert dict(PRESETS["margin"])["run.duration_s"] == 5.0


# -- Python and the command line give the same run ------------------------------------------


def test_a_scenario_built_in_python_is_the_one_the_command_line_builds(tmp_path):
    """One non-default value in every section, once through the nested sections and once
    through options and --set: the same scenario, and the same log to the byte."""
    python = Scenario(
        run=RunConfig(duration_s=0.3, step_at_s=0.2, setpoint_m=0.8),
        ecu=EcuConfig(
            kp=9.0,
            ki=15.0,
            kd=2.0,
            period_s=0.005,
            limits_v=(-30.0, 30.0),
            monitors=MonitorConfig(stuck_time_s=3.0),
        ),
        plant=PumpTankParams(A=0.6),
        tank=TankConfig(height_m=2.5),
        actuator=ActuatorConfig(supply_v=(0.0, 24.0)),
        sensors=SensorConfig(
            level_period_s=0.002, speed_period_s=0.002, level=LevelSensorConfig(noise_m=0.001)
        ),
        wire=WireConfig(bitrate=500_000, latency_s=0.001),
        faults=("drop:TankLevel@0.25-0.3",),
    ).with_settings([("dbc.resolutions", {"Level": 0.0005})])
    cli = scenario_from_args(
        _run_args(
            "--duration",
            "0.3",
            "--step-at",
            "0.2",
            "--step",
            "0.8",
            "--kp",
            "9",
            "--kd",
            "2",
            "--ecu-period",
            "0.005",
            "--ecu-limits=-30,30",
            "--set",
            "ecu.monitors.stuck_time_s=3",
            "--set",
            "plant.A=0.6",
            "--tank-height",
            "2.5",
            "--supply",
            "0,24",
            "--sensor-period",
            "0.002",
            "--level-noise",
            "0.001",
            "--bitrate",
            "500k",
            "--latency",
            "0.001",
            "--resolution",
            "Level=0.0005",
            "--fault",
            "drop:TankLevel@0.25-0.3",
        )
    )
    assert cli == python
    a = run_scenario(python, tmp_path / "a.log").log.read_bytes()
    b = run_scenario(cli, tmp_path / "b.log").log.read_bytes()
    assert a == b and len(a) > 10_000


# -- files ------------------------------------------------------------------------------------


def _run(tmp_path: Path, name: str, *argv: str) -> Path:
    out = tmp_path / name
    assert main(["run", *argv, "--out", str(out)]) == 0
    return out


def test_a_runs_json_and_its_show_scenario_rerun_it_byte_for_byte(tmp_path, capsys):
    args = (
        "--duration",
        "0.6",
        "--kp",
        "10",
        "--latency",
        "0.003",
        "--fault",
        "drop:TankLevel@0.7-0.75",
        "--level-adc-bits",
        "12",
        "--ecu-high-high",
        "1.8",
    )
    first = _run(tmp_path, "first", *args)
    again = _run(tmp_path, "again", "--scenario", str(first / "run.json"))
    assert (first / "virtual.log").read_bytes() == (again / "virtual.log").read_bytes()
    capsys.readouterr()
    assert main(["run", *args, "--show-scenario"]) == 0
    toml = tmp_path / "shown.toml"
    toml.write_text(capsys.readouterr().out)
    third = _run(tmp_path, "third", str(toml))
    assert (first / "virtual.log").read_bytes() == (third / "virtual.log").read_bytes()
    data = json.loads((first / "run.json").read_text())
    assert load_scenario(toml) == load_scenario(first / "run.json")
    assert data["settings"]["faults"] == ["drop:TankLevel@0.7-0.75"]
    assert data["settings"]["ecu"]["period_s"] == 0.01  # written out: the DBC's
    assert data["runs"][0]["kp"] == 10.0


def test_resolving_is_idempotent_and_reruns_the_same():
    s = scenario_from_args(_run_args("--ecu-period", "0.02", "--sensor-period", "0.05"))
    r = s.resolved()
    assert r.resolved() == r
    assert r.ecu.monitors.level_timeout_s == pytest.approx(0.25)  # 5 of the slow sensor's


@pytest.mark.parametrize(
    "text, where",
    [
        (
            "[run]\nduration_s = -1\n",
            "f.toml:2: run.duration_s: must be a finite number > 0, got -1.0",
        ),
        (
            "[ecu]\nkp = 1\nperiod = 0.01\n",
            "f.toml:3: ecu.period: unknown setting (did you mean 'period_s'?)",
        ),
        (
            "[ecu.monitors]\nenabled = 1\n",
            "f.toml:2: ecu.monitors.enabled: expected true or false, got 1",
        ),
        (
            "[sensors.level]\nadc_bits = 40\n",
            "f.toml:2: sensors.level.adc_bits: must be a whole number from 1 to 32, got 40",
        ),
        (
            "[wire]\nbitrate = 3\n",
            "f.toml:2: wire.bitrate: must be one of 125000, 250000, 500000, 1000000 bit/s, got 3",
        ),
        ("[ecuu]\nkp = 1\n", "f.toml:1: ecuu: unknown setting (did you mean 'ecu'?)"),
        (
            'faults = ["drop:NoSuch@1-", 3]\n',
            "f.toml:1: faults: [1]: expected a fault spec string, got 3",
        ),
        ("[run\n", "f.toml: not a TOML file"),
    ],
)
def test_a_bad_scenario_file_is_one_line_naming_file_line_and_field(tmp_path, capsys, text, where):
    (tmp_path / "f.toml").write_text(text)
    status = main(["run", str(tmp_path / "f.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("hilbench run: error: ")
    assert where in err.replace(str(tmp_path) + "/", "")


def test_a_bad_option_names_the_option(capsys):
    assert main(["run", "--ecu-period", "0", "--show-scenario"]) == 2
    assert capsys.readouterr().err == (
        "hilbench run: error: --ecu-period: must be at least 1e-05 s, got 0.0\n"
    )
    assert main(["run", "--set", "ecu.kpp=1", "--show-scenario"]) == 2
    assert "--set ecu.kpp: unknown setting (did you mean 'kp'?)" in capsys.readouterr().err


@pytest.mark.parametrize("old", sorted(RENAMED))
def test_an_old_sweep_key_names_its_new_path(old):
    with pytest.raises(ConfigError, match=rf"'{old}' is now '{RENAMED[old]}'"):
        parse_sweep({"base": {old: 1}})


def test_the_example_sweep_reads(tmp_path):
    for path in (ROOT / "examples").glob("*.toml"):
        from hilbench.sweep import load_sweep

        assert load_sweep(path).total > 0


# -- results read back ------------------------------------------------------------------------


def test_result_records_read_back_what_they_wrote(tmp_path):
    from hilbench.margin import PARAMETERS, MarginResult, find_margin
    from hilbench.results import RunRecord

    out = _run(tmp_path, "r", "--duration", "0.5")
    data = json.loads((out / "run.json").read_text())
    row = data["runs"][0]
    assert RunRecord.from_dict(row).to_dict() == row
    margin = find_margin(
        Scenario().with_settings([("run.duration_s", 0.5)]),
        PARAMETERS["latency"],
        tolerance=0.05,
        verify=0,
    )
    again = MarginResult.from_dict(json.loads(json.dumps(margin.to_dict())))
    assert again == margin and again.runs == margin.runs > 0


def test_the_plants_view_of_the_ecu_period_is_the_ecus_field():
    """The plant process cannot import the ECU's package, so it declares the one field of
    ``[ecu]`` it reads (its sensors follow the ECU's period); both declarations must agree."""
    _, plants = ns.field_at(PlantSettings, "ecu.period_s")
    _, ecus = ns.field_at(EcuSettings, "ecu.period_s")
    assert plants.default is ecus.default is None
    assert plants.metadata["check"] is ecus.metadata["check"] is ns.period


def test_one_signals_resolution_is_a_path_everywhere():
    """``dbc.resolutions.Level``: the same path on the command line, in Python and in a
    sweep; a wrong value names the path."""
    from hilbench.sweep import apply_setting

    cli = scenario_from_args(_run_args("--set", "dbc.resolutions.Level=0.001"))
    python = Scenario().with_settings([("dbc.resolutions.Level", 0.001)])
    assert cli == python == apply_setting(Scenario(), "dbc.resolutions.Level", 0.001)
    assert cli.dbc.resolutions == (("Level", 0.001),)
    assert ns.value_at(cli, "dbc.resolutions.Level") == 0.001
    with pytest.raises(ConfigError, match=r"^dbc\.resolutions\.Level: expected a number, got 'x'$"):
        Scenario().with_settings([("dbc.resolutions.Level", "x")])
    with pytest.raises(ConfigError, match=r"^--set dbc\.resolutions\.Level: expected a number"):
        scenario_from_args(_run_args("--set", "dbc.resolutions.Level=x"))
