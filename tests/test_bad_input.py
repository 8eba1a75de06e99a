"""Bad input everywhere a user gives it: ONE table, every case exit status 2, exactly one
line on stderr that names the file, field or option, and no traceback.

What a user gives the bench: DBC files, sweep files, bus specs, and the options of every
``hilbench`` subcommand and of the node processes (``python -m firmware_sim``, ``python -m
plant_sim``), and CAN logs: ``hilbench metrics`` and ``hilbench dump`` read a user's log
(through ``hilbench.logs.read_log``; its damaged-but-readable cases, which are not errors,
are in ``tests/test_logs.py``), so each has a row per unusable log here: missing, empty,
garbage only, a folder, an unknown suffix, and for ``metrics`` a log of another DBC and
one without a setpoint step.

``hilbench`` runs in-process (``hilbench.cli.main``); the node processes run as
subprocesses, as a user starts them. Sweep files have their own, longer table in
``tests/test_sweep.py`` (``BAD_FILES``: unknown keys and tables, wrong types, impossible
values, duplicate grid values, ...); the rows here are what that table does not cover:
the file itself (a folder, binary) and keys that name other files.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import DBC, ROOT
from hilbench.cli import main

#: A placeholder for the row's temporary directory.
TMP = "{tmp}"


def _dbc_without(tmp: Path, name: str, drop: str) -> Path:
    path = tmp / name
    path.write_text(
        "".join(
            line for line in DBC.read_text().splitlines(keepends=True) if not line.startswith(drop)
        )
    )
    return path


def _dbc_replacing(tmp: Path, name: str, old: str, new: str) -> Path:
    text = DBC.read_text()
    assert old in text, old
    path = tmp / name
    path.write_text(text.replace(old, new, 1))
    return path


def _fault_json(cell: str) -> str:
    """A ``hilbench fault-matrix --json`` file with the one cell ``cell`` (JSON text)."""
    return (
        '{"settings": {}, "fault_matrix": {"controllers": ["P 10"], '
        '"faults": [{"fault": "drop-level"}], "cells": [' + cell + "]}}"
    )


def _paper_json(log: str) -> str:
    """A paper JSON of one run (P 10) whose log is ``log``, the rest of its record empty."""
    import dataclasses
    import json

    from hilbench.results import RunRecord

    fields = {f.name: {} for f in dataclasses.fields(RunRecord)}
    run = {**fields, "name": "P 10", "open_loop": False, "log": log, "step_time_s": 0.5}
    return json.dumps({"settings": {}, "criteria": {}, "runs": [run]})


#: Files a row can name as ``{tmp}/NAME``: made fresh for each row.
FILES = {
    "garbage.dbc": lambda t: (t / "garbage.dbc").write_text("this is not a DBC\nBO_ what\n"),
    "empty.dbc": lambda t: (t / "empty.dbc").write_text(""),
    "binary.dbc": lambda t: (t / "binary.dbc").write_bytes(bytes(range(256)) * 4),
    "folder.dbc": lambda t: (t / "folder.dbc").mkdir(),
    "no_level.dbc": lambda t: _dbc_without(t, "no_level.dbc", " SG_ Level "),
    "no_setpoint_msg.dbc": lambda t: _dbc_replacing(
        t, "no_setpoint_msg.dbc", "BO_ 512 LevelSetpoint:", "BO_ 512 Setpoint:"
    ),
    # A signal too small for its range: 8 bits cannot carry [-2000, 2000] m at 1 um.
    "level_8bit.dbc": lambda t: _dbc_replacing(
        t, "level_8bit.dbc", " SG_ Level : 16|32@1-", " SG_ Level : 16|8@1-"
    ),
    # A signal that does not fit its frame.
    "level_64bit.dbc": lambda t: _dbc_replacing(
        t, "level_64bit.dbc", " SG_ Level : 16|32@1-", " SG_ Level : 16|64@1-"
    ),
    # A frame shorter than the E2E layout needs.
    "short_frame.dbc": lambda t: _dbc_replacing(
        t, "short_frame.dbc", "BO_ 272 TankLevel: 8", "BO_ 272 TankLevel: 1"
    ),
    # Past the size a DBC may have (1 MB), refused before cantools parses it.
    "huge.dbc": lambda t: (t / "huge.dbc").write_text(
        DBC.read_text() + 'CM_ "' + "x" * 1_000_000 + '";\n'
    ),
    # Two messages with one id; two with one name; a classic frame of 64 bytes.
    "dup_id.dbc": lambda t: _dbc_replacing(
        t, "dup_id.dbc", "BO_ 272 TankLevel: 8", "BO_ 256 TankLevel: 8"
    ),
    "dup_name.dbc": lambda t: _dbc_replacing(
        t, "dup_name.dbc", "BO_ 770 EcuPidTerms2: 8", "BO_ 770 EcuPidTerms1: 8"
    ),
    "classic_64.dbc": lambda t: _dbc_replacing(
        t, "classic_64.dbc", "BO_ 272 TankLevel: 8", "BO_ 272 TankLevel: 64"
    ),
    # Nested thousands of levels deep (tomllib and json parse nesting recursively).
    "deep.toml": lambda t: (t / "deep.toml").write_text("a = " + "{b = " * 3000 + "1" + "}" * 3000),
    "deep.json": lambda t: (t / "deep.json").write_text("[" * 100_000 + "]" * 100_000),
    "sweep_deep.toml": lambda t: (t / "sweep_deep.toml").write_text(
        "[base]\n" + ".".join(["a"] * 3000) + " = 1\n"
    ),
    # A sweep whose runs would fill the disk.
    "sweep_long.toml": lambda t: (t / "sweep_long.toml").write_text(
        "[base]\nrun.duration_s = 1e8\n"
    ),
    "sweep_huge.toml": lambda t: (t / "sweep_huge.toml").write_text(
        "[base]\nrun.duration_s = 1e12\n"
    ),
    # A log whose frames are 50 s apart (each gap a replay takes): with run.max_frames =
    # 1000 the ECU's 5,000 frames and more to its end are refused before it runs. (A far
    # jump, 1e12 s at once, is jump.log's row.)
    "far.log": lambda t: (t / "far.log").write_text(
        "(0.000000) vcan0 110#A000000000000000 R\n(50.000000) vcan0 110#A000000000000000 R\n"
    ),
    "empty.log": lambda t: (t / "empty.log").write_text(""),
    "garbage.log": lambda t: (t / "garbage.log").write_text("not a log\n\x00\xff\n"),
    "folder.log": lambda t: (t / "folder.log").mkdir(),
    "capture.frob": lambda t: (t / "capture.frob").write_text("(0.0) vcan0 110#00\n"),
    # Another DBC's traffic (OBD-II requests): no id of pump.dbc.
    "other_dbc.log": lambda t: (t / "other_dbc.log").write_text(
        "(0.000000) can0 7DF#02010C0000000000\n(0.100000) can0 7E8#04410C1AF8000000\n"
    ),
    # The bench's frames, the setpoint never changing.
    "no_step.log": lambda t: (t / "no_step.log").write_text(
        "(0.000000) vcan0 200#A010E803019A9FEA R\n(0.000000) vcan0 110#A000000000000000 R\n"
        "(0.100000) vcan0 200#1511E80302B0CF39 R\n"
    ),
    # A level frame whose time goes back, and one 1e12 s after the one before it: no
    # replay (it would run every instant between them).
    "backwards.log": lambda t: (t / "backwards.log").write_text(
        "(0.100000) vcan0 110#A000000000000000 R\n(0.050000) vcan0 110#A000000000000000 R\n"
    ),
    # The same where the frame that goes back is one the replay would skip (remote).
    "backwards_remote.log": lambda t: (t / "backwards_remote.log").write_text(
        "(0.100000) vcan0 110#A000000000000000 R\n(0.050000) vcan0 000#R R\n"
    ),
    "jump.log": lambda t: (t / "jump.log").write_text(
        "(0.000000) vcan0 110#A000000000000000 R\n(1e12) vcan0 110#A000000000000000 R\n"
    ),
    # SecOC key files: two hex digits short of 16 bytes, and not hex.
    "copy.dbc": lambda t: (t / "copy.dbc").write_bytes(DBC.read_bytes()),
    "out/replay.log": lambda t: (
        (t / "out").mkdir(),
        (t / "out" / "replay.log").write_text("(0.000000) vcan0 110#A000000000000000 R\n"),
    ),
    "good.key": lambda t: (t / "good.key").write_text("00112233445566778899aabbccddeeff\n"),
    "short.key": lambda t: (t / "short.key").write_text("00112233445566778899aabbccddee\n"),
    "nothex.key": lambda t: (t / "nothex.key").write_text("this is not a key, it is a sentence"),
    "scenario_key.toml": lambda t: (t / "scenario_key.toml").write_text(
        '[ecu]\nkey_file = "/nonexistent/secoc.key"\n'
    ),
    "sweep_folder.toml": lambda t: (t / "sweep_folder.toml").mkdir(),
    "sweep_binary.toml": lambda t: (t / "sweep_binary.toml").write_bytes(b"\xff\xfe\x00[base]"),
    "sweep_bad_dbc.toml": lambda t: (t / "sweep_bad_dbc.toml").write_text(
        '[base]\ndbc.file = "/nonexistent/pump.dbc"\n'
    ),
    "sweep_bad_interface.toml": lambda t: (t / "sweep_bad_interface.toml").write_text(
        '[base]\nrun.interface = "kvaser"\n'
    ),
    "sweep_impossible.toml": lambda t: (t / "sweep_impossible.toml").write_text(
        "[base]\necu.period_s = 0.01\nsensors.level_period_s = 1e-12\n"
    ),
    # Scenario files: unknown key (with the nearest), wrong type, out of range, not TOML.
    "scenario_unknown.toml": lambda t: (t / "scenario_unknown.toml").write_text(
        "[run]\nduration_s = 2\n\n[ecu]\nperod_s = 0.01\n"
    ),
    "scenario_type.toml": lambda t: (t / "scenario_type.toml").write_text(
        '[ecu.monitors]\nenabled = "yes"\n'
    ),
    "scenario_range.toml": lambda t: (t / "scenario_range.toml").write_text("[wire]\nloss = 1.5\n"),
    "scenario_plant.toml": lambda t: (t / "scenario_plant.toml").write_text("[plant]\nA = -0.5\n"),
    "scenario_garbage.toml": lambda t: (t / "scenario_garbage.toml").write_text("[run\n"),
    "scenario.json": lambda t: (t / "scenario.json").write_text('{"settings": {"run": 3}}'),
    # ECU scenario files with a tank model short of a field, and one with a bad field.
    "tank_model_short.toml": lambda t: (t / "tank_model_short.toml").write_text(
        "[ecu.monitors.tank_model]\narea_m2 = 0.5\noutlet_s_per_m2 = 0.5\n"
    ),
    "tank_model_bad.toml": lambda t: (t / "tank_model_bad.toml").write_text(
        "[ecu.monitors.tank_model]\narea_m2 = 0.5\noutlet_s_per_m2 = -1\nkf_rad_per_m3 = 1\n"
    ),
    # hilbench report's inputs: a folder with no paper run, other commands' JSON.
    "no_paper": lambda t: (t / "no_paper").mkdir(),
    "margin.json": lambda t: (t / "margin.json").write_text('{"settings": {}, "margins": []}'),
    "paper_nolog.json": lambda t: (t / "paper_nolog.json").write_text(_paper_json("runs/x.log")),
    # hilbench fault-matrix --json, damaged: a cell short of a field, a verdict it never writes.
    "fault_short.json": lambda t: (t / "fault_short.json").write_text(
        _fault_json('{"controller": "P 10", "fault": "drop-level", "verdict": "pass"}')
    ),
    "fault_verdict.json": lambda t: (t / "fault_verdict.json").write_text(
        _fault_json(
            '{"controller": "P 10", "fault": "drop-level", "verdict": "maybe", "did": "",'
            ' "deadline_s": 0.06, "reaction_s": 0.05, "recovery_deadline_s": null,'
            ' "recovery_s": null}'
        )
    ),
    "paper_short.json": lambda t: (t / "paper_short.json").write_text(
        '{"settings": {}, "criteria": {}, "runs": [{"name": "P 10", "paper": {}}]}'
    ),
}

HB = "hilbench"  # the row runs ``hilbench.cli.main`` in-process
ECU = "firmware_sim"  # ... ``python -m firmware_sim`` as a subprocess
PLANT = "plant_sim"

#: ``hilbench gateway`` between two remote buses (never opened: the options fail first).
GATEWAY = ["gateway", "--from", "remote:ws://a/", "--to", "remote:ws://b/"]

#: (who, arguments, what the one line must name). ``{tmp}`` is the row's directory.
CASES: list[tuple[str, list[str], str]] = [
    # -- DBC files, through every command that takes one ------------------------------
    (HB, ["run", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (HB, ["paper", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    # -- hilbench report's inputs -------------------------------------------------------
    (HB, ["report", "{tmp}/missing"], "{tmp}/missing: no such folder or file"),
    (HB, ["report", "{tmp}/no_paper"], "{tmp}/no_paper: no paper.json"),
    (HB, ["report", "{tmp}/garbage.log"], "RUN {tmp}/garbage.log: not JSON"),
    (HB, ["report", "{tmp}/margin.json"], "is the JSON of hilbench margin, not of hilbench paper"),
    (HB, ["report", "{tmp}/scenario.json"], "{tmp}/scenario.json: is the JSON of hilbench run"),
    (HB, ["report", "{tmp}/paper_short.json"], "{tmp}/paper_short.json: runs[0]: not a run"),
    (HB, ["report", "{tmp}/paper_nolog.json"], "{tmp}/runs/x.log: no such log"),
    (
        HB,
        ["report", "{tmp}/paper_nolog.json", "--tune", "{tmp}/margin.json"],
        "--tune {tmp}/margin.json: is the JSON of hilbench margin, not of hilbench tune",
    ),
    (
        HB,
        ["report", "{tmp}/paper_nolog.json", "--margin", "{tmp}/folder.log"],
        "--margin {tmp}/folder.log: is a folder",
    ),
    (
        HB,
        ["report", "{tmp}/paper_nolog.json", "--fault-matrix", "{tmp}/margin.json"],
        "--fault-matrix {tmp}/margin.json: is the JSON of hilbench margin, not of hilbench "
        "fault-matrix",
    ),
    (
        HB,
        ["report", "{tmp}/paper_nolog.json", "--fault-matrix", "{tmp}/fault_short.json"],
        "--fault-matrix {tmp}/fault_short.json: fault_matrix.cells[0]: no 'did'",
    ),
    (
        HB,
        ["report", "{tmp}/paper_nolog.json", "--fault-matrix", "{tmp}/fault_verdict.json"],
        "fault_matrix.cells[0].verdict: expected one of pass, fail, not reachable, got 'maybe'",
    ),
    (HB, ["margin", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (
        HB,
        [
            "dbc",
            "--dbc",
            "{tmp}/missing.dbc",
            "--resolution",
            "Level=0.001",
            "--out",
            "{tmp}/o.dbc",
        ],
        "{tmp}/missing.dbc",
    ),
    (HB, ["run", "--dbc", "{tmp}/garbage.dbc"], "{tmp}/garbage.dbc"),
    (HB, ["run", "--dbc", "{tmp}/empty.dbc"], "{tmp}/empty.dbc"),
    (HB, ["run", "--dbc", "{tmp}/binary.dbc"], "{tmp}/binary.dbc"),
    (HB, ["run", "--dbc", "{tmp}/folder.dbc"], "{tmp}/folder.dbc"),
    (HB, ["run", "--dbc", "{tmp}/no_level.dbc"], "TankLevel.Level"),
    (HB, ["run", "--dbc", "{tmp}/no_setpoint_msg.dbc"], "LevelSetpoint"),
    (HB, ["run", "--dbc", "{tmp}/level_8bit.dbc"], "TankLevel.Level"),
    (HB, ["run", "--dbc", "{tmp}/level_64bit.dbc"], "{tmp}/level_64bit.dbc"),
    (HB, ["run", "--dbc", "{tmp}/short_frame.dbc"], "TankLevel"),
    (HB, ["run", "--dbc", "{tmp}/huge.dbc"], "{tmp}/huge.dbc: 1,"),
    (HB, ["run", "--dbc", "{tmp}/dup_id.dbc"], "{tmp}/dup_id.dbc: messages MotorVoltage and "),
    (HB, ["paper", "--dbc", "{tmp}/dup_name.dbc"], "{tmp}/dup_name.dbc: two messages are named"),
    (HB, ["run", "--dbc", "{tmp}/classic_64.dbc"], "{tmp}/classic_64.dbc: message TankLevel: 64"),
    (ECU, ["--bus", "virtual", "--dbc", "{tmp}/dup_id.dbc"], "{tmp}/dup_id.dbc: messages"),
    (PLANT, ["--bus", "virtual", "--dbc", "{tmp}/classic_64.dbc"], "{tmp}/classic_64.dbc"),
    (
        HB,
        [
            "dbc",
            "--dbc",
            "{tmp}/garbage.dbc",
            "--resolution",
            "Level=0.001",
            "--out",
            "{tmp}/o.dbc",
        ],
        "{tmp}/garbage.dbc",
    ),
    (ECU, ["--bus", "virtual", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (ECU, ["--bus", "virtual", "--dbc", "{tmp}/binary.dbc"], "{tmp}/binary.dbc"),
    (ECU, ["--bus", "virtual", "--dbc", "{tmp}/folder.dbc"], "{tmp}/folder.dbc"),
    (PLANT, ["--bus", "virtual", "--dbc", "{tmp}/no_level.dbc"], "TankLevel.Level"),
    (PLANT, ["--bus", "virtual", "--dbc", "{tmp}/level_8bit.dbc"], "TankLevel.Level"),
    # -- sweep files (the rest: tests/test_sweep.py BAD_FILES) ------------------------
    (HB, ["sweep", "{tmp}/missing.toml"], "{tmp}/missing.toml"),
    (HB, ["sweep", "{tmp}/sweep_folder.toml"], "{tmp}/sweep_folder.toml"),
    (HB, ["sweep", "{tmp}/sweep_binary.toml"], "{tmp}/sweep_binary.toml"),
    (HB, ["sweep", "{tmp}/sweep_bad_dbc.toml"], "/nonexistent/pump.dbc"),
    (HB, ["sweep", "{tmp}/sweep_bad_interface.toml"], "interface"),
    (HB, ["sweep", "{tmp}/sweep_impossible.toml"], "level_period_s"),
    (HB, ["sweep", "{tmp}/sweep_long.toml"], "run.max_frames = 50,000,000"),
    (HB, ["sweep", "{tmp}/sweep_huge.toml"], "run.duration_s: must be at most 1e+09 s"),
    (HB, ["sweep", "{tmp}/sweep_deep.toml"], "{tmp}/sweep_deep.toml: nests"),
    (HB, ["run", "{tmp}/deep.toml"], "{tmp}/deep.toml: nests tables or arrays more than 32"),
    (HB, ["run", "{tmp}/deep.json"], "{tmp}/deep.json: nests"),
    # -- scenario files, through every command that reads one ----------------------------
    (
        HB,
        ["run", "{tmp}/scenario_unknown.toml"],
        "{tmp}/scenario_unknown.toml:5: ecu.perod_s: unknown setting (did you mean 'period_s'?)",
    ),
    (HB, ["run", "--scenario", "{tmp}/missing.toml"], "{tmp}/missing.toml"),
    (
        HB,
        ["run", "{tmp}/scenario_type.toml"],
        "{tmp}/scenario_type.toml:2: ecu.monitors.enabled: expected true or false",
    ),
    (
        HB,
        ["run", "{tmp}/scenario_range.toml"],
        "{tmp}/scenario_range.toml:2: wire.loss: must be a probability in [0, 1)",
    ),
    (HB, ["run", "{tmp}/scenario_garbage.toml"], "{tmp}/scenario_garbage.toml: not a TOML file"),
    (HB, ["run", "{tmp}/scenario.json"], "{tmp}/scenario.json: run: expected a table"),
    (HB, ["scenario", "{tmp}/scenario_unknown.toml"], "{tmp}/scenario_unknown.toml:5"),
    (
        HB,
        ["paper", "--scenario", "{tmp}/scenario_plant.toml"],
        "{tmp}/scenario_plant.toml:2: plant.A: must be a finite number > 0",
    ),
    (HB, ["margin", "--scenario", "{tmp}/scenario_range.toml"], "{tmp}/scenario_range.toml:2"),
    (
        HB,
        ["replay", "{tmp}/no_step.log", "--scenario", "{tmp}/scenario_type.toml"],
        "{tmp}/scenario_type.toml:2",
    ),
    (
        HB,
        [
            "gateway",
            "--from",
            "socketcan:vcan0",
            "--to",
            "socketcan:vcan1",
            "--scenario",
            "{tmp}/scenario_range.toml",
        ],
        "{tmp}/scenario_range.toml:2: wire.loss",
    ),
    (HB, ["run", "--set", "ecu.period=0.01"], "--set ecu.period: unknown setting"),
    (HB, ["run", "--set", "ecu.kp"], "--set"),
    (
        ECU,
        ["--bus", "virtual", "--scenario", "{tmp}/scenario_type.toml"],
        "{tmp}/scenario_type.toml:2: ecu.monitors.enabled",
    ),
    (
        PLANT,
        ["--bus", "virtual", "--scenario", "{tmp}/scenario_plant.toml"],
        "{tmp}/scenario_plant.toml:2: plant.A",
    ),
    (ECU, ["--bus", "virtual", "--scenario", "{tmp}/missing.toml"], "{tmp}/missing.toml"),
    # -- SecOC keys (a file or the environment, never a value on the command line) ---------
    (HB, ["run", "--key-file", "{tmp}/missing.key"], "--key-file: {tmp}/missing.key: no such"),
    (HB, ["run", "--key-file", "{tmp}/short.key"], "{tmp}/short.key: the SecOC key must be 16"),
    (HB, ["run", "--key-file", "{tmp}/nothex.key"], "{tmp}/nothex.key: the SecOC key must be hex"),
    (HB, ["paper", "--key-file", "{tmp}/short.key"], "--key-file: {tmp}/short.key"),
    (HB, ["run", "--set", "ecu.key_file={tmp}/nothex.key"], "--set ecu.key_file: {tmp}/nothex"),
    (
        HB,
        ["run", "{tmp}/scenario_key.toml"],
        "{tmp}/scenario_key.toml:2: ecu.key_file: /nonexistent/secoc.key: no such key file",
    ),
    (ECU, ["--bus", "virtual", "--key-file", "{tmp}/missing.key"], "{tmp}/missing.key: no such"),
    (ECU, ["--bus", "virtual", "--key-file", "{tmp}/short.key"], "{tmp}/short.key: the SecOC"),
    (ECU, ["--bus", "virtual", "--key-file", "{tmp}/nothex.key"], "{tmp}/nothex.key: the SecOC"),
    (ECU, ["--bus", "virtual", "--scenario", "{tmp}/scenario_key.toml"], "ecu.key_file"),
    # -- CAN logs -------------------------------------------------------------------------
    (HB, ["metrics", "{tmp}/missing.log"], "{tmp}/missing.log"),
    (HB, ["metrics", "{tmp}/empty.log"], "{tmp}/empty.log"),
    (HB, ["metrics", "{tmp}/garbage.log"], "{tmp}/garbage.log"),
    (HB, ["metrics", "{tmp}/folder.log"], "{tmp}/folder.log"),
    (HB, ["metrics", "{tmp}/capture.frob"], "{tmp}/capture.frob"),
    (HB, ["metrics", "{tmp}/other_dbc.log"], "is it a log of this bench's DBC"),
    (HB, ["metrics", "{tmp}/no_step.log"], "{tmp}/no_step.log: no step on the setpoint"),
    (HB, ["metrics", "{tmp}/other_dbc.log", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (HB, ["metrics", "{tmp}/no_step.log", "--signal", "Level"], "--signal"),
    (HB, ["metrics", "{tmp}/no_step.log", "--step-at", "soon"], "--step-at"),
    (HB, ["dump", "{tmp}/missing.log"], "{tmp}/missing.log"),
    (HB, ["dump", "{tmp}/empty.log"], "{tmp}/empty.log"),
    (HB, ["dump", "{tmp}/garbage.log"], "{tmp}/garbage.log"),
    (HB, ["dump", "{tmp}/folder.log"], "{tmp}/folder.log"),
    (HB, ["dump", "{tmp}/capture.frob"], "{tmp}/capture.frob"),
    (HB, ["dump", "{tmp}/no_step.log", "--name", "Nope"], "--name"),
    # -- outputs over inputs (the rest: tests/test_outputs.py) ---------------------------
    (HB, ["run", "--key-file", "{tmp}/good.key", "--json", "{tmp}/good.key"], "{tmp}/good.key"),
    (
        HB,
        [
            "dbc",
            "--dbc",
            "{tmp}/copy.dbc",
            "--resolution",
            "Level=0.001",
            "--out",
            "{tmp}/copy.dbc",
        ],
        "{tmp}/copy.dbc",
    ),
    (HB, ["replay", "{tmp}/out/replay.log", "--out", "{tmp}/out"], "{tmp}/out/replay.log"),
    (
        HB,
        ["replay", "{tmp}/backwards.log", "--out", "{tmp}/r"],
        "{tmp}/backwards.log: line 2: time goes backwards (0.050000 s after 0.100000 s)",
    ),
    (
        HB,
        ["replay", "{tmp}/backwards_remote.log", "--out", "{tmp}/r"],
        "{tmp}/backwards_remote.log: line 2: time goes backwards (0.050000 s after 0.100000 s)",
    ),
    (HB, ["replay", "{tmp}/jump.log", "--out", "{tmp}/r"], "{tmp}/jump.log: line 2: "),
    # -- bus specs ------------------------------------------------------------------------
    (HB, ["run", "--realtime", "--bus", "frobcan:0"], "frobcan"),
    (HB, ["run", "--realtime", "--bus", "virtual,bitrate"], "bitrate"),
    (HB, ["run", "--realtime", "--bus", ""], "bus"),
    (HB, ["run", "--realtime", "--bus", "remote"], "remote"),
    (HB, ["run", "--realtime", "--duration", "0.2", "--bus", "socketcan:nosuchcan0"], "nosuchcan0"),
    (HB, ["gateway", "--from", "frobcan:0", "--to", "socketcan:vcan1"], "frobcan"),
    (HB, ["gateway", "--from", "socketcan:vcan0", "--to", "socketcan:vcan0,x"], "--to"),
    (
        HB,
        [
            "gateway",
            "--from",
            "socketcan:nosuchcan0",
            "--to",
            "socketcan:nosuchcan1",
            "--duration",
            "0.1",
        ],
        "nosuchcan0",
    ),
    (HB, ["monitor", "--bus", "frobcan:0"], "frobcan"),
    (HB, ["monitor", "--bus", "socketcan:nosuchcan0", "--duration", "0.1"], "nosuchcan0"),
    (HB, ["monitor", "--bus", "virtual:m", "-c", "x"], "--bus and -c/--channel"),
    (HB, ["monitor", "--bus", "virtual:m,bitrate=fast"], "bitrate"),
    (HB, ["monitor", "--bus", "virtual:m", "--json", "{tmp}/no/such/m.json"], "--json"),
    (HB, ["monitor", "--bus", "virtual:m", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (HB, ["monitor", "--bus", "virtual:m", "--refresh", "0"], "--refresh"),
    (ECU, ["--bus", "frobcan:0"], "frobcan"),
    (ECU, ["--bus", "virtual,=1"], "--bus"),
    (PLANT, ["--bus", "socketcan:nosuchcan0"], "nosuchcan0"),
    (ECU, ["--bus", "virtual:x,rcvbuf=4096", "--key-file", "{tmp}/good.key"], "rcvbuf applies"),
    (PLANT, ["--bus", "socketcan:vcan0,rcvbuf=abc"], "rcvbuf must be a whole number"),
    (PLANT, ["--bus", "socketcan:vcan0,rcvbuf=0"], "rcvbuf"),
    (HB, ["run", "--realtime", "--bus", "virtual:x,rcvbuf=4096"], "rcvbuf"),
    # -- python-can's bus options (nodekit.busargs) ---------------------------------------
    (HB, ["run", "--realtime", "-i", "frobcan"], "-i/--bus-interface: invalid choice"),
    (ECU, ["-i", "frobcan"], "-i/--interface: invalid choice"),
    (PLANT, ["-i", "virtual", "--bus-kwargs", "fd"], "--bus-kwargs: option 'fd' is not KEY=VALUE"),
    (HB, ["run", "--realtime", "--bus-kwargs", "=1"], "--bus-kwargs: option '=1'"),
    (PLANT, ["-i", "virtual", "-b", "fast"], "-b/--bitrate: expected a bitrate"),
    (
        HB,
        ["run", "--realtime", "--bus", "virtual:x", "-i", "virtual"],
        "--bus and -i/--bus-interface: name the bus once",
    ),
    (ECU, ["--bus", "virtual:x", "-c", "y"], "--bus and -c/--channel: name the bus once"),
    (HB, ["run", "-c", "x"], "-c/--bus-channel names a real-time bus: add --realtime"),
    (HB, ["run", "--ecu-channel", "x"], "--ecu-channel names a real-time bus"),
    (
        HB,
        ["run", "--realtime", "--latency", "0.001", "--ecu-channel", "e"],
        "--ecu-channel: give the bus's interface too (--ecu-interface)",
    ),
    (
        HB,
        ["gateway", "--from", "socketcan:vcan0", "--from-channel", "vcan2", "--to", "x"],
        "--from and --from-channel: name the bus once",
    ),
    (HB, ["gateway", "--from-channel", "vcan0", "--to", "socketcan:vcan1"], "--from-interface"),
    # -- options of every subcommand --------------------------------------------------
    (HB, ["paper", "--loss", "1.5"], "--loss"),
    (HB, ["paper", "--bitrate", "123"], "--bitrate"),
    (HB, ["paper", "--resolution", "Level=abc"], "--resolution"),
    (HB, ["run", "--jitter", "-1"], "--jitter"),
    (HB, ["run", "--supply", "5"], "--supply"),
    (HB, ["run", "--ecu-limits", "3,1"], "--ecu-limits"),
    (HB, ["run", "--fixed-point", "Q0.0"], "--fixed-point"),
    (HB, ["run", "--level-adc-bits", "0"], "--level-adc-bits"),
    (HB, ["run", "--level-noise", "-0.1"], "--level-noise"),
    (HB, ["run", "--resolution", "Levl=0.001"], "Levl"),
    (HB, ["run", "--kd", "nan"], "kd"),
    (HB, ["run", "--attach"], "--attach"),
    # -- an ECU already on the bus (--external-ecu) ------------------------------------
    (HB, ["run", "--external-ecu"], "--external-ecu (run.external_ecu)"),
    (HB, ["run", "--set", "run.external_ecu=true"], "the ECU on the bus runs against the clock"),
    (HB, ["run", "--realtime", "--external-ecu"], "--external-ecu: name the bus"),
    (HB, ["run", "--realtime", "--external-ecu", "--bus", "virtual:x"], "virtual bus"),
    (HB, ["run", "--ecu-wait", "0"], "--ecu-wait: must be"),
    (HB, ["run", "--set", "run.ecu_wait_s=soon"], "run.ecu_wait_s: expected a number"),
    (
        HB,
        ["run", "--realtime", "--external-ecu", "--attach", "--bus", "remote:ws://x/"],
        "--attach with run.external_ecu",
    ),
    (
        HB,
        ["run", "--realtime", "--external-ecu", "--unsafe-ideal-ecu", "--bus", "remote:ws://x/"],
        "--unsafe-ideal-ecu with --external-ecu",
    ),
    (
        HB,
        ["run", "--realtime", "--external-ecu", "--latency", "0.01", "--bus", "remote:ws://x/"],
        "--external-ecu with wire options",
    ),
    (HB, ["run", "--ecu-bus", "virtual:x"], "--ecu-bus"),
    (HB, ["run", "--ecu-model-check", "0"], "--ecu-model-check"),
    (HB, ["run", "--pump-timeout", "never"], "--pump-timeout"),
    (HB, ["paper", "--ecu-high-high", "2", "--ecu-tank-height", "1"], "--ecu-high-high"),
    (HB, ["sweep"], "SCENARIO.toml"),
    (HB, ["sweep", "{tmp}/x.toml", "--jobs", "0"], "--jobs"),
    (HB, ["margin", "--controller", "PID 1/2/3"], "--controller"),
    (HB, ["margin", "--parameters", "frob"], "--parameters"),
    (HB, ["margin", "--tolerance", "overshoot"], "--tolerance"),
    (HB, ["margin", "--jobs", "-1"], "--jobs"),
    (HB, ["tune", "--dbc", "{tmp}/missing.dbc"], "{tmp}/missing.dbc"),
    (HB, ["tune", "--kp-bounds", "5,1"], "--kp-bounds"),
    (HB, ["tune", "--kd-bounds=-1,2"], "--kd-bounds"),
    (HB, ["tune", "--ki-bounds", "fast"], "--ki-bounds"),
    (HB, ["tune", "--maxiter", "0"], "--maxiter"),
    (HB, ["tune", "--popsize", "1.5"], "--popsize"),
    (HB, ["tune", "--tol", "-0.1"], "--tol"),
    (HB, ["tune", "--search-seed", "-1"], "--search-seed"),
    (HB, ["tune", "--evaluate", "guess"], "--evaluate"),
    (HB, ["tune", "--max-overshoot", "0"], "--max-overshoot"),
    (HB, ["tune", "--max-settling", "nan"], "--max-settling"),
    (HB, ["tune", "--jobs", "0"], "--jobs"),
    (HB, ["tune", "--ecu-period", "0"], "--ecu-period"),
    (HB, ["gateway", "--from", "socketcan:vcan0"], "--to"),
    (HB, ["gateway", "--from", "a", "--to", "b", "--duration", "0"], "--duration"),
    (HB, [*GATEWAY, "--duration", "1e308"], "--duration: must be at most 1e+09 s"),
    # -- runs that would never end, or end unmeasured: refused up front (hilbench.bounds)
    (HB, ["run", "--duration", "1e308"], "--duration: must be at most 1e+09 s"),
    (HB, ["run", "--duration", "1e8"], "about 6.1e+10 frames (a log of about 2.75 TB)"),
    (HB, ["run", "--step-at", "1e9"], "run.step_at_s: a run of 1e+09 s"),
    (HB, ["paper", "--duration", "1e8"], "run.max_frames = 50,000,000"),
    (HB, ["margin", "--duration", "1e8"], "run.max_frames = 50,000,000"),
    (HB, ["run", "--realtime", "--duration", "1e8"], "run.max_frames = 50,000,000"),
    (HB, ["run", "--pump-timeout", "1e308"], "--pump-timeout: must be at most 1e+09 s"),
    (HB, ["run", "--latency", "1e308"], "--latency: must be at most 1e+09 s"),
    (HB, ["run", "--set", "run.probe_period_s=1e9"], "samples of the true level"),
    (ECU, ["--bus", "virtual", "--period", "1e308"], "--period: must be at most 1e+09 s"),
    (HB, ["run", "--ecu-period", "20", "--duration", "1"], "run.duration_s: 1 s after the step"),
    (HB, ["run", "--sensor-period", "5", "--duration", "1"], "the level sensor's period is 5 s"),
    (HB, ["run", "--fault", "delay:TankLevel:1e300@0.6-0.7"], "the delay must be at most"),
    (HB, ["run", "--fault", "drop:TankLevel@1e300-"], "the window start must be at most"),
    (HB, ["margin", "--verify", "1000000000"], "--verify: must be from 0 to 100"),
    (
        HB,
        ["replay", "{tmp}/far.log", "--out", "{tmp}/o", "--set", "run.max_frames=1000"],
        "{tmp}/far.log: replayed to its last",
    ),
    # --fault in real time: the gateway applies it; what a gateway cannot do is refused
    (HB, ["run", "--realtime", "--fault", "silence:plant@1-2"], "silence:plant"),
    (HB, ["run", "--realtime", "--fault", "send-error:ecu@1-1.1"], "send-error:ecu"),
    (HB, ["run", "--realtime", "--fault", "drop:Nope"], "--fault drop:Nope"),
    (HB, ["run", "--realtime", "--fault", "crc:PumpSped"], "PumpSped"),
    (
        HB,
        ["run", "--realtime", "--fault", "drop:TankLevel", "--bus", "remote:ws://x/"],
        "--ecu-bus",
    ),
    (
        HB,
        ["run", "--realtime", "--fault", "drop:TankLevel", "--attach", "--bus", "remote:ws://x/"],
        "--attach",
    ),
    (
        HB,
        [*GATEWAY, "--fault", "silence:ecu"],
        "silence:ecu",
    ),
    (
        HB,
        [*GATEWAY, "--fault", "drop:TankLevel@step+1-2"],
        "step+",
    ),
    (
        HB,
        [*GATEWAY, "--fault", "frob:TankLevel"],
        "--fault",
    ),
    (HB, ["dbc", "--resolution", "Level=0.001"], "--out"),
    (HB, ["dbc", "--variant", "nope", "--out", "{tmp}/o.dbc"], "--variant"),
    (HB, ["dbc", "--range", "Level=5:1", "--out", "{tmp}/o.dbc"], "--range"),
    (HB, ["dbc", "--resolution", "Nope=0.001", "--out", "{tmp}/o.dbc"], "Nope"),
    (HB, ["dbc", "--resolution", "Level=0.001", "--out", "{tmp}/folder.dbc"], "{tmp}/folder.dbc"),
    # -- the node processes' options --------------------------------------------------
    (ECU, ["--bus", "virtual", "--kp", "fast"], "--kp"),
    (ECU, ["--bus", "virtual", "--kp", "inf"], "kp"),
    (ECU, ["--bus", "virtual", "--period", "0"], "--period"),
    (ECU, ["--bus", "virtual", "--period", "0.01", "--phase", "0.02"], "phase"),
    (ECU, ["--bus", "virtual", "--set", "ecu.limits_v=5,1"], "ecu.limits_v"),
    (ECU, ["--bus", "virtual", "--fixed-point", "Q99"], "--fixed-point"),
    (ECU, ["--bus", "virtual", "--fixed-point", "Q4.4"], "--fixed-point"),
    (ECU, ["--bus", "virtual", "--set", "ecu.derivative_filter_s=-1"], "ecu.derivative_filter_s"),
    (ECU, ["--bus", "virtual", "--duration", "-1"], "--duration"),
    (ECU, ["--frobnicate"], "--frobnicate"),
    # the safe defaults and the supervision (README, *Safe defaults*)
    (ECU, ["--bus", "virtual", "--unsafe-ideal-ecu=yes"], "--unsafe-ideal-ecu"),
    (ECU, ["--bus", "virtual", "--supervised=1"], "--supervised"),
    (ECU, ["--bus", "virtual", "--high-high", "5"], "ecu.monitors.high_high_m"),
    (HB, ["run", "--unsafe-ideal-ecu"], "--unsafe-ideal-ecu"),
    (
        HB,
        [
            "run",
            "--realtime",
            "--attach",
            "--bus",
            "remote:ws://127.0.0.1:9/",
            "--unsafe-ideal-ecu",
        ],
        "--unsafe-ideal-ecu",
    ),
    (HB, ["run", "--realtime", "--ecu-high-high", "5"], "ecu.monitors.high_high_m"),
    (HB, ["run", "--set", "run.busy_listen_s=0"], "run.busy_listen_s"),
    (HB, ["run", "--set", "run.busy_listen_s=soon"], "run.busy_listen_s"),
    (HB, ["run", "--set", "run.stall_timeout_s=-1"], "run.stall_timeout_s"),
    (HB, ["run", "--set", "run.stall_timeout_s=inf"], "run.stall_timeout_s"),
    (HB, ["run", "--set", "runtime.spin_s=-1"], "runtime.spin_s: must be a finite number >= 0"),
    (HB, ["run", "--set", "runtime.spin_s=soon"], "runtime.spin_s: expected a number"),
    (ECU, ["--bus", "virtual", "--set", "runtime.spin_s=-0.001"], "runtime.spin_s: must be"),
    (PLANT, ["--bus", "virtual", "--set", "runtime.spin_s=nan"], "runtime.spin_s: must be"),
    (ECU, ["--bus", "virtual", "--scenario", "{tmp}/tank_model_short.toml"], "tank_model"),
    (ECU, ["--bus", "virtual", "--scenario", "{tmp}/tank_model_bad.toml"], "outlet_s_per_m2"),
    (ECU, ["--bus", "virtual", "--set", "ecu.monitors.model_tolerance_m=nan"], "model_tolerance_m"),
    (ECU, ["--bus", "virtual", "--set", "ecu.monitors.speed_timeout_s=0"], "speed_timeout_s"),
    (PLANT, ["--bus", "virtual", "--supply", "1"], "--supply"),
    (PLANT, ["--bus", "virtual", "--set", "sensors.level.adc_bits=0"], "sensors.level.adc_bits"),
    (PLANT, ["--bus", "virtual", "--set", "sensors.level.noise_m=-1"], "sensors.level.noise_m"),
    (PLANT, ["--bus", "virtual", "--level-period", "nan"], "--level-period"),
    (PLANT, ["--bus", "virtual", "--voltage-timeout", "0"], "--voltage-timeout"),
    (PLANT, ["--bus", "virtual", "--voltage-timeout", "soon"], "--voltage-timeout"),
    (PLANT, ["--bus", "virtual", "--voltage-timeout", "1e-12"], "--voltage-timeout"),
    # -- the log's format and time stamps (tests/test_log_formats.py) ---------------------
    (HB, ["run", "--log", "{tmp}/run.xyz"], "--log {tmp}/run.xyz: cannot write a log with"),
    (HB, ["run", "--log", "{tmp}/run"], "--log {tmp}/run: give the log a suffix"),
    (HB, ["run", "--log", "{tmp}/run.blf", "--log-format", "mf4"], "--log {tmp}/run.blf"),
    (HB, ["run", "--log-format", "xyz"], "--log-format: must be one of log, asc, blf"),
    (HB, ["paper", "--log-format", "txt"], "--log-format: must be one of"),
    (HB, ["run", "--set", "log.format=db"], "log.format: must be one of"),
    (HB, ["run", "--log-start", "yesterday"], "--log-start: must be now, epoch seconds"),
    (HB, ["run", "--log-start", "2026-12-17T09:00:00.5Z"], "--log-start: must be a whole second"),
    (HB, ["run", "--log-start", "-5"], "--log-start: must be a time from 1970 to 9999"),
    (HB, ["run", "--realtime", "--log-start", "now"], "log.start (--log-start) now"),
]


def _row_id(case: tuple[str, list[str], str]) -> str:
    who, args, _ = case
    return " ".join([who, *args]).replace("{tmp}/", "")


def _materialise(tmp: Path, args: list[str]) -> list[str]:
    out = []
    for arg in args:
        for name, make in FILES.items():
            if f"{TMP}/{name}" in arg and not (tmp / name).exists():
                make(tmp)
        out.append(arg.replace(TMP, str(tmp)))
    return out


# A node process's case starts an interpreter (about half a second): slow.
PARAMS = [
    pytest.param(c, id=_row_id(c), marks=() if c[0] == HB else pytest.mark.slow) for c in CASES
]


@pytest.mark.parametrize("case", PARAMS)
def test_bad_input_is_one_line_exit_2_no_traceback(case, tmp_path, capsys):
    who, args, culprit = case
    args = _materialise(tmp_path, args)
    culprit = culprit.replace(TMP, str(tmp_path))
    if who == HB:
        if args[0] in ("run", "paper", "margin", "tune", "sweep"):
            args = [*args, "--out", str(tmp_path / "out")]
        try:
            status = main(args)
        except SystemExit as exit_:  # argparse's own errors
            status = exit_.code
        captured = capsys.readouterr()
        err = captured.err
    else:
        proc = subprocess.run(
            [sys.executable, "-m", who, *args],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
            check=False,
        )
        status, err = proc.returncode, proc.stderr
    lines = err.strip().splitlines()
    assert status == 2, (status, err)
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert culprit in lines[0], lines[0]
    # Nothing was run: no output folder left behind by a refused command.
    assert not (tmp_path / "out" / "runs").exists()
