"""Options the plant process no longer has (``nodekit.retired``): each fails with one line
naming the setting that replaced it, exit status 2, before any bus is opened."""

from __future__ import annotations

import argparse

import pytest

from nodekit.retired import add_retired_options, retired_message
from plant_sim.__main__ import main as plant_main


@pytest.mark.parametrize(
    "argv,line",
    [
        (
            ["--level-adc-bits", "4"],
            (
                "plant_sim: error: --level-adc-bits is now --set sensors.level.adc_bits=N "
                "(or [sensors.level] adc_bits in the --scenario file)"
            ),
        ),
        (
            ["--level-full-scale=1.5"],
            (
                "plant_sim: error: --level-full-scale is now --set "
                "sensors.level.full_scale_m=METRES "
                "(or [sensors.level] full_scale_m in the --scenario file)"
            ),
        ),
        (
            ["--bus", "virtual", "--level-noise", "0.001"],
            (
                "plant_sim: error: --level-noise is now --set sensors.level.noise_m=METRES "
                "(or [sensors.level] noise_m in the --scenario file)"
            ),
        ),
        (
            ["--noise-seed"],
            (
                "plant_sim: error: --noise-seed is now --set sensors.level.seed=N "
                "(or [sensors.level] seed in the --scenario file)"
            ),
        ),
    ],
)
def test_a_retired_plant_option_is_one_line_naming_its_new_spelling(argv, line, capsys):
    with pytest.raises(SystemExit) as stop:
        plant_main(argv)
    assert stop.value.code == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [line]
    assert captured.out == ""


def test_retired_options_are_not_in_the_help(capsys):
    with pytest.raises(SystemExit) as stop:
        plant_main(["--help"])
    assert stop.value.code == 0
    assert "--level-adc-bits" not in capsys.readouterr().out


def test_the_message_for_a_top_level_setting_and_without_a_placeholder():
    assert retired_message("--old", "period_s") == (
        "--old is now --set period_s=VALUE (or period_s in the --scenario file)"
    )
    assert retired_message("--old", "ecu.period_s=SECONDS") == (
        "--old is now --set ecu.period_s=SECONDS (or [ecu] period_s in the --scenario file)"
    )


def test_a_plain_argparse_parser_also_gets_one_line(capsys):
    """Not only ``nodekit.cli.OneLineParser``: argparse's own usage block is not printed."""
    parser = argparse.ArgumentParser(prog="node")
    add_retired_options(parser, {"--old": "a.b=N"})
    assert parser.parse_args([]) == argparse.Namespace()
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["--old", "3"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        "node: error: --old is now --set a.b=N (or [a] b in the --scenario file)"
    ]


@pytest.mark.parametrize(
    "argv,line",
    [
        (
            ["--voltage-min=-5"],
            (
                "firmware_sim: error: --voltage-min is now --set ecu.limits_v=MIN,MAX "
                "(or [ecu] limits_v in the --scenario file)"
            ),
        ),
        (
            ["--stuck-time", "3"],
            (
                "firmware_sim: error: --stuck-time is now --set "
                "ecu.monitors.stuck_time_s=SECONDS (or [ecu.monitors] stuck_time_s "
                "in the --scenario file)"
            ),
        ),
        (
            ["--tank-model", "0.5,0.5,1"],
            (
                "firmware_sim: error: --tank-model is now the "
                "[ecu.monitors.tank_model] table (area_m2, "
                "outlet_s_per_m2, kf_rad_per_m3) of the --scenario file"
            ),
        ),
    ],
)
def test_a_retired_ecu_option_is_one_line_naming_its_new_spelling(argv, line, capsys):
    from firmware_sim.__main__ import main as ecu_main

    with pytest.raises(SystemExit) as stop:
        ecu_main(argv)
    assert stop.value.code == 2
    assert capsys.readouterr().err.splitlines() == [line]


def test_every_retired_ecu_option_names_a_setting_the_model_has():
    from firmware_sim.__main__ import RETIRED, EcuSettings
    from nodekit.settings import field_at

    for setting in RETIRED.values():
        path = setting.strip("[").split("]")[0].split("=")[0]
        field_at(EcuSettings, path)  # raises for a path the model does not have
