"""Quantisation: derived variant DBCs, the committed variants, the level sensor's ADC and noise.

Oracles: cantools (loading strictly, decoding the candump log through python-can's
``LogReader``), hand-computed bit lengths and ADC codes, and the chi-square distribution of
a sample variance (scipy). Nothing here compares the code with its own earlier output.
"""

from __future__ import annotations

import argparse
import json
import math

import can
import cantools
import numpy as np
import pytest
from scipy import stats

import pump_dbc
from conftest import DBC, ROOT
from hilbench.cli import main
from hilbench.dbc import VARIANTS, dbc_text, derive_dbc, required_bits, write_dbc
from hilbench.errors import ConfigError
from hilbench.realtime import node_commands
from hilbench.scenario import Scenario, run_scenario, scenario_database
from plant_sim import LevelSensor, LevelSensorConfig, PlantNode, SensorConfig
from plant_sim import __main__ as plant_main

VARIANT_DIR = ROOT / "dbc" / "variants"
IDS = {"Voltage": 0x100, "Level": 0x110, "Speed": 0x120}


def _scenario(*settings, name="q"):
    """The model's defaults (PID 12/15/3, a 10 ms ECU, its task 1 ms after the sensors'
    sample, the sensors at its period), short: enough frames, a fraction of a second; then
    ``settings`` (dotted path, value)."""
    base = [
        ("run.step_at_s", 0.105),
        ("run.duration_s", 1.5),
    ]
    return Scenario(name=name).with_settings([*base, *settings])


def _decoded(log, dbc_path, signal):
    """(timestamps, values) of ``signal`` in the log, decoded by cantools from ``dbc_path``."""
    db = cantools.database.load_file(str(dbc_path), strict=True)
    t, v = [], []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == IDS[signal]:
                t.append(msg.timestamp)
                v.append(db.decode_message(msg.arbitration_id, msg.data)[signal])
    return np.array(t), np.array(v)


def _whole_steps(values, step, tol):
    """Whether every value is a whole number of ``step`` (to ``tol`` in physical units)."""
    k = np.round(values / step)
    return bool(np.all(np.abs(values - k * step) <= tol))


def _layout(signal):
    return (
        signal.start,
        signal.length,
        signal.byte_order,
        signal.is_signed,
        signal.scale,
        signal.offset,
        signal.minimum,
        signal.maximum,
        signal.unit,
        signal.is_float,
        tuple(signal.receivers),
    )


# -- the derivation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "scale,bits",
    [
        (0.0005, math.ceil(math.log2(4000 / 0.0005 + 1))),  # 23
        (0.001, math.ceil(math.log2(4000 / 0.001 + 1))),  # 22
        (0.005, math.ceil(math.log2(4000 / 0.005 + 1))),  # 20
        (0.01, math.ceil(math.log2(4000 / 0.01 + 1))),  # 19
        (1e-6, 32),  # pump.dbc's own: 4e9 + 1 values need all 32 bits
    ],
)
def test_derived_level_length_is_the_fewest_bits_for_its_range(scale, bits, tmp_path):
    """Level is [-2000, 2000] m, signed: ceil(log2(4000 / scale + 1)) bits. The file written
    loads strictly, passes the bench's contract check, and only Level changed."""
    db = derive_dbc({"Level": scale})
    path = write_dbc(db, tmp_path / "v.dbc")
    loaded = cantools.database.load_file(str(path), strict=True)
    pump_dbc.load(path)  # the contract check the nodes run: raises if it fails
    base = cantools.database.load_file(str(DBC), strict=True)
    for m in base.messages:
        for s in m.signals:
            got = loaded.get_message_by_name(m.name).get_signal_by_name(s.name)
            if s.name == "Level":
                assert (got.length, got.is_signed, got.scale) == (bits, True, scale)
                assert (got.start, got.minimum, got.maximum) == (16, -2000, 2000)
            else:
                assert _layout(got) == _layout(s), (m.name, s.name)
    # Two's complement at that length does carry the range at that scale, one bit fewer does not.
    raw_max = round(2000 / scale)
    assert raw_max <= 2 ** (bits - 1) - 1 and raw_max > 2 ** (bits - 2) - 1


def test_required_bits_by_hand():
    assert required_bits(-20000, 20000, 0.01, signed=True) == 22  # 2e6 <= 2**21 - 1
    assert required_bits(0, 2.0475, 0.0005, signed=False) == 12  # 4095 = 2**12 - 1
    assert required_bits(0, 2.048, 0.0005, signed=False) == 13  # 4096
    assert required_bits(-6.4, 6.35, 0.05, signed=True) == 8  # -128..127
    assert required_bits(-3276.8, 3276.7, 0.1, signed=True) == 16
    assert required_bits(-3276.8, 3276.8, 0.1, signed=True) == 17  # 32768 > 2**15 - 1
    assert required_bits(0, 1, 0.3, signed=False) == 3  # 1 / 0.3 = 3.33, outwards 4 = 0b100
    with pytest.raises(ValueError):
        required_bits(-1, 1, 0.1, signed=False)


def test_the_base_scale_derives_the_base_frames_and_the_same_log(tmp_path):
    """At pump.dbc's own scales the derivation gives pump.dbc's layout, so the run's log is
    byte for byte the one pump.dbc gives."""
    same = {"Level": 1e-6, "Speed": 1e-5, "Voltage": 1e-4}
    run_scenario(_scenario(("run.duration_s", 0.3)), tmp_path / "base.log")
    run_scenario(
        _scenario(("run.duration_s", 0.3), ("dbc.resolutions", same)), tmp_path / "derived.log"
    )
    assert (tmp_path / "base.log").read_bytes() == (tmp_path / "derived.log").read_bytes()


def test_a_derived_resolution_is_what_the_bus_carries(tmp_path):
    """``hilbench run --resolution Level=0.005`` writes OUT/variant.dbc beside the log and
    records the resolution in the JSON's settings (derived from pump.dbc: no file given);
    decoding the log with it, every level is a whole number of 5 mm (with pump.dbc, 1 um
    steps, nearly none is)."""
    out = tmp_path / "coarse"
    assert (
        main(
            [
                "run",
                "--duration",
                "1.5",
                "--step-at",
                "0.105",
                "--resolution",
                "Level=0.005",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads((out / "run.json").read_text())
    assert data["settings"]["dbc"] == {"file": None, "resolutions": {"Level": 0.005}}
    _, coarse = _decoded(out / data["runs"][0]["log"], out / "variant.dbc", "Level")
    assert len(coarse) > 150 and coarse.max() > 1.0
    assert _whole_steps(coarse, 0.005, 1e-9)
    assert len(np.unique(coarse)) > 30  # and it is not stuck on a few values

    run_scenario(_scenario(), tmp_path / "fine.log")
    _, fine = _decoded(tmp_path / "fine.log", DBC, "Level")
    after = fine[fine > 0.01]
    off_grid = np.abs(after / 0.005 - np.round(after / 0.005)) > 1e-3
    assert off_grid.mean() > 0.9


@pytest.mark.parametrize(
    "variant,signal,step,low,high",
    [
        ("speed_8bit", "Speed", 0.05, -6.4, 6.35),
        ("voltage_100mV", "Voltage", 0.1, -3276.8, 3276.7),
    ],
)
def test_a_committed_variant_is_what_the_bus_carries(variant, signal, step, low, high, tmp_path):
    """Decoded from the log with cantools, every value is a whole number of the variant's step
    and within its range; with pump.dbc most values are not on that grid."""
    path = VARIANT_DIR / f"{variant}.dbc"
    sig = (
        cantools.database.load_file(str(path), strict=True)
        .get_message_by_frame_id(IDS[signal])
        .get_signal_by_name(signal)
    )
    assert (sig.scale, sig.minimum, sig.maximum) == (step, low, high)
    run_scenario(_scenario(("dbc.file", str(path))), tmp_path / "variant.log")
    _, coarse = _decoded(tmp_path / "variant.log", path, signal)
    moving = coarse[coarse != 0]
    assert len(moving) > 100 and len(np.unique(moving)) > 10
    assert _whole_steps(coarse, step, 1e-9 * max(1.0, float(np.abs(coarse).max())))
    assert low <= coarse.min() and coarse.max() <= high

    run_scenario(_scenario(), tmp_path / "fine.log")
    _, fine = _decoded(tmp_path / "fine.log", DBC, signal)
    fine = fine[fine != 0]
    assert (np.abs(fine / step - np.round(fine / step)) > 1e-3).mean() > 0.5


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_committed_variant_files_are_the_derivation(name):
    """The files in dbc/variants/ are exactly what the derivation writes (so they cannot
    drift from it): regenerate with ``hilbench dbc --variant NAME --out FILE``."""
    assert (VARIANT_DIR / f"{name}.dbc").read_text() == dbc_text(VARIANTS[name].derive())


def test_the_hand_written_12_bit_level_variant_has_the_derived_layout():
    """level_12bit.dbc predates the derivation; its signals are what it gives for 0.5 mm
    over [0, 2.0475] m (unsigned: the range starts at the offset)."""
    derived = derive_dbc({"Level": 0.0005}, ranges={"Level": (0, 2.0475)})
    committed = cantools.database.load_file(str(VARIANT_DIR / "level_12bit.dbc"), strict=True)
    for m in committed.messages:
        for s in m.signals:
            assert _layout(s) == _layout(
                derived.get_message_by_name(m.name).get_signal_by_name(s.name)
            ), (m.name, s.name)
    level = committed.get_message_by_name("TankLevel").get_signal_by_name("Level")
    assert (level.length, level.is_signed) == (12, False)


def test_scenario_accepts_a_dict_and_builds_every_node_on_the_derived_dbc():
    s = _scenario(("dbc.resolutions", {"Level": 0.001}))
    assert s.dbc.resolutions == (("Level", 0.001),)
    hash(s)  # still a frozen, hashable dataclass
    db = scenario_database(s)
    assert db.get_message_by_name("TankLevel").get_signal_by_name("Level").length == 22


def test_node_processes_get_the_derived_dbc_and_the_sensor(tmp_path):
    """A real-time run's node processes take ``--dbc PATH``: node_commands passes the derived
    file and the sensor's options, which the plant's command line turns into the same sensor."""
    s = _scenario(
        ("dbc.resolutions", {"Level": 0.001}),
        ("sensors.level.adc_bits", 10),
        ("sensors.level.full_scale_m", 1.5),
        ("sensors.level.noise_m", 0.002),
        ("sensors.level.seed", 7),
    )
    nodes_toml = tmp_path / "nodes.toml"
    with pytest.raises(ValueError, match="derived DBC"):
        node_commands(s, "virtual:x", scenario_file=nodes_toml)
    path = write_dbc(scenario_database(s), tmp_path / "variant.dbc")
    cmds = node_commands(s, "virtual:x", path, scenario_file=nodes_toml)
    for cmd in cmds.values():
        assert cmd[cmd.index("--dbc") + 1] == str(path)
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus")
    parser.add_argument("--dbc")
    plant_main._arguments(parser)
    args = parser.parse_args(cmds["plant"][3:])
    node = plant_main._build(args, pump_dbc.load(args.dbc))
    assert node.level_sensor == s.sensors.level
    assert node._level.message.get_signal_by_name("Level").scale == 0.001


# -- the level sensor ----------------------------------------------------------------------


def test_adc_codes_by_hand():
    lsb = 2.0 / 1024
    sensor = LevelSensor(LevelSensorConfig(adc_bits=10, full_scale_m=2.0))
    assert sensor.read(0.5) == (256 * lsb, False)
    assert sensor.read(0.5 + 0.49 * lsb) == (256 * lsb, False)
    assert sensor.read(0.5 + 0.51 * lsb) == (257 * lsb, False)
    assert sensor.read(0.0) == (0.0, False)
    assert sensor.read(-0.4 * lsb) == (0.0, False)  # rounds to code 0: not clipped
    assert sensor.read(-0.6 * lsb) == (0.0, True)
    assert sensor.read(2.0 - 0.6 * lsb) == (1023 * lsb, False)
    assert sensor.read(2.5) == (1023 * lsb, True)
    assert sensor.read(math.inf) == (1023 * lsb, True)
    assert LevelSensor(LevelSensorConfig()).read(0.123456789) == (0.123456789, False)


@pytest.mark.parametrize("bits", [10, 12])
def test_adc_levels_on_the_bus_are_whole_codes_of_the_true_level(bits, tmp_path):
    """Decoded from the log, each level is the true level at that instant rounded to a whole
    number of 2 m / 2**N (to the DBC's 1 um), and so a multiple of it."""
    lsb = 2.0 / 2**bits
    result = run_scenario(_scenario(("sensors.level.adc_bits", bits)), tmp_path / "adc.log")
    t, bus = _decoded(tmp_path / "adc.log", DBC, "Level")
    assert _whole_steps(bus, lsb, 0.5e-6 + 1e-12)
    truth = dict(zip(np.round((result.t + result.step_time_s) * 1e6).astype(int), result.level_m))
    pairs = [(truth[k], v) for k, v in zip(np.round(t * 1e6).astype(int), bus) if k in truth]
    assert len(pairs) > 140
    for h, v in pairs:
        assert abs(v - math.floor(h / lsb + 0.5) * lsb) <= 0.5e-6 + 1e-12
    # Without the ADC the same run's levels are not on that grid.
    run_scenario(_scenario(), tmp_path / "fine.log")
    _, fine = _decoded(tmp_path / "fine.log", DBC, "Level")
    assert not _whole_steps(fine, lsb, 0.5e-6 + 1e-12)


@pytest.mark.parametrize("sigma", [0.001, 0.005])
def test_noise_has_the_sigma_asked_for(sigma, tmp_path):
    """bus level - true level at the same instants is the noise: its sample variance lies
    within the chi-square bounds (p = 1e-4 each side) of sigma**2, its mean within 4
    sigma/sqrt(n)."""
    result = run_scenario(
        _scenario(
            ("sensors.level.noise_m", sigma), ("sensors.level.seed", 3), ("run.duration_s", 3.0)
        ),
        tmp_path / "noise.log",
    )
    t, bus = _decoded(tmp_path / "noise.log", DBC, "Level")
    truth = dict(zip(np.round((result.t + result.step_time_s) * 1e6).astype(int), result.level_m))
    r = np.array([v - truth[k] for k, v in zip(np.round(t * 1e6).astype(int), bus) if k in truth])
    n = len(r)
    assert n > 290
    dof = n - 1
    s2 = r.var(ddof=1)
    assert stats.chi2.ppf(1e-4, dof) <= dof * s2 / sigma**2 <= stats.chi2.ppf(1 - 1e-4, dof)
    assert abs(r.mean()) < 4 * sigma / math.sqrt(n)


def test_noise_is_seeded(tmp_path):
    """Same seed: identical log bytes; another seed: a different log."""
    logs = {}
    for name, seed in (("a", 1), ("b", 1), ("c", 2)):
        run_scenario(
            _scenario(
                ("sensors.level.noise_m", 0.001),
                ("sensors.level.seed", seed),
                ("run.duration_s", 0.5),
            ),
            tmp_path / f"{name}.log",
        )
        logs[name] = (tmp_path / f"{name}.log").read_bytes()
    assert logs["a"] == logs["b"]
    assert logs["a"] != logs["c"]


def test_adc_clipping_is_counted(tmp_path):
    """A 1 m full scale cannot read the 1 m setpoint's overshoot: those samples are counted."""
    result = run_scenario(
        _scenario(("sensors.level.adc_bits", 8), ("sensors.level.full_scale_m", 1.0)),
        tmp_path / "c.log",
    )
    _, bus = _decoded(tmp_path / "c.log", DBC, "Level")
    top = 255 / 256
    assert abs(bus.max() - top) <= 0.5e-6
    clipped = int(np.sum(np.abs(bus - top) <= 0.5e-6))
    # Samples that read the top code either rounded to it or clipped; at least most clipped.
    assert 0 < result.plant["sensor_clipped"] <= clipped


def test_plant_node_default_is_the_true_level(tmp_path):
    db = pump_dbc.load()
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01))
    assert node.level_sensor.ideal


# -- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,says",
    [
        (["--resolution", "Foo=0.001"], "Foo"),
        (["--resolution", "Level"], "--resolution"),
        (["--resolution", "Level=abc"], "--resolution"),
        (["--resolution", "Level=0"], "--resolution"),
        (["--resolution", "Level=-1e-3"], "--resolution"),
        (["--resolution", "Level=inf"], "--resolution"),
        (["--resolution", "Level=1e-12"], "Level=1e-12: needs 52 bits"),
        (["--resolution", "Setpoint=1e-7"], "overlaps LevelSetpoint.Freshness"),
        (["--resolution", "PTerm=0.1"], "PTerm"),
        (["--resolution", "Mode=1"], "ambiguous"),
        (["--resolution", "TankLevel.Crc=2"], "E2E"),
        (
            ["--resolution", "Level=0.001", "--resolution", "Level=0.002"],
            "Level given more than once",
        ),
        (["--level-adc-bits", "0"], "--level-adc-bits"),
        (["--level-adc-bits", "33"], "--level-adc-bits"),
        (["--level-adc-bits", "ten"], "--level-adc-bits"),
        (["--level-noise", "-0.001"], "--level-noise"),
        (["--level-noise", "nan"], "--level-noise"),
        (["--level-full-scale", "0"], "--level-full-scale"),
        (["--noise-seed", "-1"], "--noise-seed"),
    ],
)
@pytest.mark.parametrize("command", ["run", "paper"])
def test_bad_quantisation_input_is_one_line(command, args, says, tmp_path, capsys):
    try:
        status = main([command, *args, "--duration", "0.1", "--out", str(tmp_path)])
    except SystemExit as stop:  # argparse's own errors exit from inside main
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not list(tmp_path.glob("**/*.log"))  # refused before anything ran


@pytest.mark.parametrize(
    "setting,says",
    [
        (("sensors.level.adc_bits", 0), "sensors.level.adc_bits"),
        (("sensors.level.adc_bits", 2.5), "sensors.level.adc_bits"),
        (("sensors.level.noise_m", -1.0), "sensors.level.noise_m"),
        (("sensors.level.full_scale_m", math.inf), "sensors.level.full_scale_m"),
        (("sensors.level.seed", -3), "sensors.level.seed"),
        (("dbc.resolutions", {"Level": -0.001}), "dbc.resolutions: .*Level"),
        (("dbc.resolutions", (("Level",),)), "dbc.resolutions"),
    ],
)
def test_bad_scenario_fields_name_the_field(setting, says):
    with pytest.raises(ConfigError, match=says):
        _scenario(setting)


def test_bad_plant_process_option_is_one_line(capsys):
    with pytest.raises(SystemExit) as stop:
        plant_main.main(["--bus", "virtual:bad", "--set", "sensors.level.adc_bits=0"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensors.level.adc_bits" in err[0]


def test_hilbench_dbc_writes_a_file_cantools_loads(tmp_path, capsys):
    out = tmp_path / "l.dbc"
    assert (
        main(
            ["dbc", "--resolution", "Level=0.0005", "--range", "Level=0:2.0475", "--out", str(out)]
        )
        == 0
    )
    assert "TankLevel.Level: 0.0005 m steps, 12-bit unsigned" in capsys.readouterr().out
    sig = (
        cantools.database.load_file(str(out), strict=True)
        .get_message_by_name("TankLevel")
        .get_signal_by_name("Level")
    )
    assert (sig.length, sig.is_signed, sig.minimum, sig.maximum) == (12, False, 0, 2.0475)
