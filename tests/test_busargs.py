"""python-can's bus options (``-i``/``-c``/``-b``/``--bus-kwargs``) and its environment and
config file, on every command that opens a bus (``nodekit.busargs``).

The oracle for "the same bus" is python-can itself: a bus named by the options and one named
by ``--bus virtual:X`` both carry frames to another ``can.Bus`` opened on channel X. The
config file is python-can's own (``~/.canrc`` under a temporary HOME, read by
``can.util.load_config``); nothing here reads it but python-can.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import can
import can.util
import pytest

from conftest import CAN_CONFIG_FILES, ROOT
from hilbench.cli import build_parser, main
from hilbench.gateway import open_gateway_bus
from nodekit.busargs import add_bus_arguments, bus_from_args

KEY = "5e" * 16  # the ECU's SecOC key, for node processes run here


@pytest.fixture
def no_can_config(tmp_path, monkeypatch):
    """python-can's configuration empty: a HOME without config files (no CAN_* variables:
    conftest removes them).
    Returns the HOME, for a test to write ``.canrc`` into."""
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))  # python-can expands ~/.canrc, ~/.can, ~/can.conf
    # python-can's own list of files, which the suite's guard (conftest) empties
    monkeypatch.setattr(can.util, "CONFIG_FILES", CAN_CONFIG_FILES)
    return home


def write_canrc(home: Path, **values: str) -> None:
    lines = ["[default]", *(f"{k} = {v}" for k, v in values.items())]
    (home / ".canrc").write_text("\n".join(lines) + "\n")


def frame_ids(rx: can.BusABC) -> set[int]:
    """The ids of every frame waiting on ``rx`` (a virtual bus queues them all)."""
    ids = set()
    while (msg := rx.recv(0)) is not None:
        ids.add(msg.arbitration_id)
    return ids


# -- the resolver, on a parser of its own options ---------------------------------------------


def resolve(argv, *, default="socketcan:vcan0", use_config=True):
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus", default=None)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    return bus_from_args(args, args.bus, default=default, use_config=use_config)


def test_the_options_make_the_spec_the_spec_string_makes(no_can_config):
    choice = resolve(
        ["-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "500000", "--bus-kwargs", "fd=true"]
    )
    assert choice.spec == resolve(["--bus", "pcan:PCAN_USBBUS1,bitrate=500000,fd=true"]).spec
    assert choice.spec.kwargs() == {
        "interface": "pcan",
        "channel": "PCAN_USBBUS1",
        "bitrate": 500000,
        "fd": True,
    }
    assert choice.note is None  # all from the command line: nothing to say


def test_nothing_given_and_no_configuration_is_the_default(no_can_config):
    choice = resolve([])
    assert str(choice.spec) == "socketcan:vcan0"
    assert choice.note is None
    assert str(resolve(["-c", "vcan7"]).spec) == "socketcan:vcan7"  # the default's interface


def test_the_config_file_names_the_bus_and_says_so(no_can_config):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    choice = resolve([])
    assert str(choice.spec) == "virtual:cfgchan"
    assert (
        choice.note == "bus virtual:cfgchan (interface and channel from python-can's config file)"
    )


def test_the_environment_beats_the_file_key_by_key(no_can_config, monkeypatch):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    choice = resolve([])
    assert str(choice.spec) == "virtual:envchan"
    assert "channel from the environment (CAN_CHANNEL)" in choice.note
    assert "interface from python-can's config file" in choice.note
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    assert str(resolve([]).spec) == "socketcan:envchan"


def test_the_command_line_beats_environment_and_file(no_can_config, monkeypatch):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    assert str(resolve(["-c", "clichan"]).spec) == "virtual:clichan"
    assert str(resolve(["-i", "socketcan", "-c", "can1"]).spec) == "socketcan:can1"
    choice = resolve(["--bus", "socketcan:can2"])
    assert (str(choice.spec), choice.note) == ("socketcan:can2", None)


def test_without_use_config_the_file_and_environment_are_not_read(no_can_config, monkeypatch):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    choice = resolve([], default="virtual:hilbench-rt", use_config=False)
    assert (str(choice.spec), choice.note) == ("virtual:hilbench-rt", None)


def test_a_bad_interface_in_the_environment_names_the_variable(no_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "frobcan")
    with pytest.raises(ValueError, match="CAN_INTERFACE.*frobcan"):
        resolve([])


# -- hilbench gateway: two buses, each its own --from-*/--to-* options ------------------------


@pytest.mark.slow
def test_gateway_sides_from_the_options_are_the_buses_the_specs_name(no_can_config):
    from hilbench.commands.gateway import _sides

    by_options = build_parser().parse_args(
        [
            "gateway",
            "--from-interface",
            "virtual",
            "--from-channel",
            "gw-a",
            "--to-interface",
            "virtual",
            "--to-channel",
            "gw-b",
        ]
    )
    by_specs = build_parser().parse_args(
        ["gateway", "--from", "virtual:gw-a", "--to", "virtual:gw-b"]
    )
    assert _sides(by_options) == _sides(by_specs) == ["virtual:gw-a", "virtual:gw-b"]
    from nodekit import parse_bus_spec

    for channel, text in zip(("gw-a", "gw-b"), _sides(by_options)):
        bus = open_gateway_bus(parse_bus_spec(text))
        try:
            with can.Bus(interface="virtual", channel=channel) as tx:
                tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            msg = bus.recv(1.0)
            assert msg is not None and msg.arbitration_id == 0x123
        finally:
            bus.shutdown()


def test_gateway_refuses_a_virtual_side_named_by_the_options_as_by_the_spec(capsys):
    argv = ["gateway", "--to", "socketcan:vcan1"]
    assert main([*argv, "--from-interface", "virtual", "--from-channel", "gw-x"]) == 2
    by_options = capsys.readouterr().err
    assert main([*argv, "--from", "virtual:gw-x"]) == 2
    assert by_options == capsys.readouterr().err
    assert "--from virtual:gw-x: python-can's virtual bus" in by_options


# -- the node processes, run here (their bus is python-can's virtual one, in this process) ----


def _node(module: str):
    if module == "firmware_sim":
        from firmware_sim.__main__ import main as node
    else:
        from plant_sim.__main__ import main as node
    return node


@pytest.mark.slow
@pytest.mark.parametrize("module", ["firmware_sim", "plant_sim"])
def test_a_node_on_the_options_is_on_the_bus_the_spec_names(
    module, no_can_config, monkeypatch, capsys
):
    monkeypatch.setenv("HILBENCH_SECOC_KEY", KEY)
    seen = []
    for bus_args in (["-i", "virtual", "-c", "nodechan"], ["--bus", "virtual:nodechan"]):
        with can.Bus(interface="virtual", channel="nodechan") as rx:
            assert _node(module)([*bus_args, "--duration", "0.05"]) == 0
            ids = frame_ids(rx)
        summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        seen.append((summary["bus"], ids))
    (bus_1, ids_1), (bus_2, ids_2) = seen
    assert bus_1 == bus_2 == "virtual:nodechan"
    assert ids_1 and ids_1 == ids_2  # the node's frames reached channel nodechan both ways


@pytest.mark.slow
def test_a_node_takes_its_bus_from_the_config_file_and_says_so(no_can_config, capsys):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    with can.Bus(interface="virtual", channel="cfgchan") as rx:
        assert _node("plant_sim")(["--duration", "0.05"]) == 0
        assert frame_ids(rx)  # the plant's frames are on cfgchan, not on socketcan:vcan0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "plant_sim: bus virtual:cfgchan (interface and channel from python-can's config file)"
    ]


@pytest.mark.slow
def test_a_bad_interface_in_the_environment_is_one_line_exit_2(no_can_config):
    import os

    proc = subprocess.run(
        [sys.executable, "-m", "plant_sim", "--duration", "0.05"],
        env=dict(os.environ, CAN_INTERFACE="frobcan"),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        'plant_sim: error: environment CAN_INTERFACE: Unknown interface type "frobcan"'
    ]


# -- hilbench run --realtime ------------------------------------------------------------------

RUN = ["run", "--realtime", "--duration", "1", "--step-at", "0.2"]


def _run_json(out: Path) -> dict:
    return json.loads((out / "run.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize(
    ("by_options", "by_spec", "channel"),
    [
        (["-i", "virtual", "-c", "runchan"], ["--bus", "virtual:runchan"], "runchan"),
        (  # the ECU's own bus behind the gateway, named either way
            ["--latency", "0.001", "--ecu-interface", "virtual", "--ecu-channel", "ecuchan"],
            ["--latency", "0.001", "--ecu-bus", "virtual:ecuchan"],
            "ecuchan",
        ),
    ],
)
def test_run_realtime_on_the_options_is_on_the_bus_the_spec_names(
    by_options, by_spec, channel, no_can_config, tmp_path, capsys
):
    seen = []
    for i, bus_args in enumerate((by_options, by_spec)):
        out = tmp_path / f"out{i}"
        with can.Bus(interface="virtual", channel=channel) as rx:
            assert main([*RUN, *bus_args, "--out", str(out)]) == 0
            ids = frame_ids(rx)
        mode = _run_json(out)["mode"]
        seen.append((mode["bus"], mode.get("ecu_bus"), ids))
    capsys.readouterr()
    assert seen[0][:2] == seen[1][:2]
    assert seen[0][2] and seen[0][2] == seen[1][2]  # the run's frames reached the channel


@pytest.mark.slow
def test_run_realtime_takes_its_bus_from_the_config_file(no_can_config, tmp_path, capsys):
    write_canrc(no_can_config, interface="virtual", channel="cfgchan")
    with can.Bus(interface="virtual", channel="cfgchan") as rx:
        assert main([*RUN, "--out", str(tmp_path / "out")]) == 0
        assert frame_ids(rx)
    assert _run_json(tmp_path / "out")["mode"]["bus"] == "virtual:cfgchan"
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "hilbench run: bus virtual:cfgchan (interface and channel from python-can's config file)"
    ]


def test_a_virtual_time_run_stays_on_the_benchs_bus_whatever_the_config_says(
    no_can_config, tmp_path, capsys
):
    # A config file naming a bus that does not exist: virtual time never reads it.
    write_canrc(no_can_config, interface="socketcan", channel="nosuchcan0")
    assert main(["run", "--duration", "0.2", "--step-at", "0.1", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().err == ""
    assert _run_json(tmp_path)["mode"]["bus"] is None
