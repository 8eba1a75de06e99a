"""``hilbench dump LOG`` through the CLI: one line per frame, values as cantools decodes
the bytes (choices by name), undecodable frames shown with their data and reason, the
problems on stderr; ``| head`` ends it quietly."""

from __future__ import annotations

import subprocess
import sys

import can
import cantools
import pytest

from conftest import DBC, ROOT, sender_frame
from hilbench.cli import main

ORACLE = cantools.database.load_file(str(DBC), strict=True)


def _log(path):
    frames = [
        sender_frame("LevelSetpoint", 0.0, Setpoint=0.75, Mode=1),
        sender_frame("TankLevel", 0.01, Level=0.123456, Counter=0),
        sender_frame("EcuStatus", 0.011, State=3, Mode=2, FaultNoLevel=1, ControlError=-0.5),
        sender_frame("PumpSpeed", 0.02, Speed=-12.5, Counter=0),
        can.Message(timestamp=0.03, arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02"),
        sender_frame("TankLevel", 0.04, Level=0.2, Counter=1),
        sender_frame("TankLevel", 0.05, Level=0.2, Counter=0),  # a repeat (the bad CRC ignored)
    ]
    frames[5].data[0] ^= 1  # a wrong CRC
    with can.CanutilsLogWriter(path) as w:
        for msg in frames:
            w.on_message_received(msg)
    return path, frames


def _dump(capsys, *args):
    status = main(["dump", *map(str, args)])
    out = capsys.readouterr()
    return status, out.out.splitlines(), out.err


def test_one_line_per_frame_with_units_and_choices(tmp_path, capsys):
    path, frames = _log(tmp_path / "x.log")
    status, lines, err = _dump(capsys, path)
    assert status == 0
    assert len(lines) == len(frames)
    fields = [line.split() for line in lines]
    assert fields[0][:3] == ["0.000000", "200", "LevelSetpoint"]
    assert "Setpoint=0.7500" in fields[0] and "Mode=AUTO" in fields[0]
    assert lines[0].split("Setpoint=0.7500")[1].startswith(" m")
    assert "Level=0.123456" in fields[1]
    assert {"State=FAILSAFE", "Mode=OPEN_LOOP", "FaultNoLevel=1", "ControlError=-0.5"} <= set(
        fields[2]
    )
    assert "Speed=-12.50000" in fields[3] and "rad/s" in fields[3]
    assert lines[4].startswith("0.030000       7FF  ?")
    assert "NOT DECODED (unknown id (not in the DBC))  data=0102" in lines[4]
    assert "NOT DECODED (wrong E2E CRC)" in lines[5]
    assert f"data={bytes(frames[5].data).hex().upper()}" in lines[5]
    assert lines[6].endswith("e2e=repeated")
    # Every decoded value is what cantools decodes from those bytes.
    for line, msg in zip(lines, frames, strict=True):
        if "NOT DECODED" in line:
            continue
        decoded = ORACLE.decode_message(msg.arbitration_id, bytes(msg.data))
        shown = dict(f.split("=", 1) for f in line.split() if "=" in f and not f.startswith("e2e"))
        for name, value in decoded.items():
            if isinstance(value, (int, float)):
                assert float(shown[name]) == pytest.approx(float(value), abs=1e-6), name
            else:
                assert shown[name] == str(value), name
    summary = err.splitlines()[0]
    assert ": 7 of 7 frames shown (read in " in summary and " frames/s), " in summary
    assert summary.endswith(", 2 not decoded; problems: 2")
    assert "  id 7FF: 1 frame(s) not decoded: unknown id (not in the DBC)" in err
    assert "  id 110 (TankLevel): 1 frame(s) not decoded: wrong E2E CRC" in err


def test_name_and_undecoded_filters(tmp_path, capsys):
    path, _ = _log(tmp_path / "x.log")
    status, lines, _ = _dump(capsys, path, "--name", "TankLevel", "PumpSpeed")
    assert status == 0
    assert [line.split()[2] for line in lines] == [
        "TankLevel",
        "PumpSpeed",
        "TankLevel",
        "TankLevel",
    ]
    status, lines, err = _dump(capsys, path, "--undecoded")
    assert status == 0 and len(lines) == 2 and all("NOT DECODED" in line for line in lines)
    assert "2 of 7 frames shown" in err


def test_an_unknown_name_is_one_line(tmp_path, capsys):
    path, _ = _log(tmp_path / "x.log")
    status, lines, err = _dump(capsys, path, "--name", "Tank")
    assert status == 2 and lines == []
    assert len(err.strip().splitlines()) == 1 and "--name" in err and "'Tank'" in err


def test_bad_lines_are_in_the_summary(tmp_path, capsys):
    path, frames = _log(tmp_path / "x.log")
    path.write_text(path.read_text() + "(0.06) vcan0 110#A0\x00garbage\n")
    status, lines, err = _dump(capsys, path)
    assert status == 0 and len(lines) == len(frames)
    assert "1 line(s) not understood and skipped: 8" in err


@pytest.mark.slow
def test_a_closed_pipe_ends_it_quietly(tmp_path):
    """``hilbench dump LOG | head -1``: status 141, nothing on stderr but what came before."""
    path = tmp_path / "long.log"
    with can.CanutilsLogWriter(path) as w:
        for k in range(5000):
            w.on_message_received(sender_frame("TankLevel", 0.001 * k, Level=0.0, Counter=k % 16))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "dump", str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert first.startswith(b"0.000000       110  TankLevel")
    assert err == ""
