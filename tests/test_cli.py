"""Bad input at the command line: one line naming the culprit, exit status 2, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import DBC
from hilbench.cli import main


def _run(args, capsys):
    """``main(args)``: (exit status, stderr). argparse's own errors exit via SystemExit."""
    try:
        status = main(args)
    except SystemExit as exit_:
        status = exit_.code
    return status, capsys.readouterr().err


def _one_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def broken_dbcs(tmp_path):
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text("this is not a DBC\nBO_ what\n")
    no_level = tmp_path / "no_level.dbc"
    no_level.write_text(
        "".join(
            line
            for line in DBC.read_text().splitlines(keepends=True)
            if not line.startswith(" SG_ Level ") and " Level " not in line
        )
    )
    empty = tmp_path / "empty.dbc"
    empty.write_text("")
    return {"garbage": garbage, "no_level": no_level, "empty": empty}


# (arguments, what the one line must name)
BAD_OPTIONS = [
    (["paper", "--ecu-period", "0"], "--ecu-period"),
    (["paper", "--ecu-period", "-0.001"], "--ecu-period"),
    (["paper", "--ecu-period", "fast"], "--ecu-period"),
    (["paper", "--ecu-period", "nan"], "--ecu-period"),
    (["paper", "--duration", "0"], "--duration"),
    (["paper", "--sensor-period", "-1"], "--sensor-period"),
    (["paper", "--sensor-period", "1e-9"], "--sensor-period"),  # would run for hours
    (["paper", "--ecu-period", "1e-9"], "--ecu-period"),
    (["paper", "--step-at", "-1"], "--step-at"),
    (["paper", "--jobs", "0"], "--jobs"),
    (["paper", "--interface", "kvaser"], "--interface"),
    (["paper", "--frobnicate"], "--frobnicate"),
    (["paper", "extra"], "extra"),
    (["frobnicate"], "frobnicate"),
    ([], "command"),
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args,culprit", BAD_OPTIONS, ids=[" ".join(a) or "none" for a, _ in BAD_OPTIONS]
)
def test_bad_option(args, culprit, capsys):
    status, err = _run(args, capsys)
    assert status == 2
    assert culprit in _one_line(err)


def test_missing_dbc(tmp_path, capsys):
    path = tmp_path / "nope.dbc"
    status, err = _run(["paper", "--dbc", str(path), "--out", str(tmp_path)], capsys)
    assert status == 2
    line = _one_line(err)
    assert str(path) in line and "no such" in line


@pytest.mark.parametrize(
    "kind,says",
    [
        ("garbage", "not a valid DBC"),
        ("empty", "missing"),
        ("no_level", "TankLevel.Level is missing"),
    ],
)
def test_broken_dbc(broken_dbcs, kind, says, tmp_path, capsys):
    status, err = _run(["paper", "--dbc", str(broken_dbcs[kind]), "--out", str(tmp_path)], capsys)
    assert status == 2
    line = _one_line(err)
    assert str(broken_dbcs[kind]) in line and says in line


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    status, err = _run(["paper", "--out", str(blocker / "sub")], capsys)
    assert status == 2
    assert "--out" in _one_line(err)


@pytest.mark.slow
def test_json_path_that_is_a_folder(tmp_path, capsys):
    folder = tmp_path / "taken"
    folder.mkdir()
    status, err = _run(
        [
            "paper",
            "--out",
            str(tmp_path / "o"),
            "--json",
            str(folder),
            "--duration",
            "0.5",
            "--jobs",
            "1",
            "--no-plot",
        ],
        capsys,
    )
    assert status == 2
    line = _one_line(err)
    assert "--json" in line and str(folder) in line


@pytest.mark.slow
def test_as_a_new_user_sees_it(tmp_path):
    """Through the installed console script, as a user types it."""
    proc = subprocess.run(
        [sys.executable, "-m", "hilbench", "paper", "--ecu-period", "-1"],
        check=False,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert _one_line(proc.stderr).startswith("hilbench paper: error: --ecu-period: ")
    assert proc.stdout == ""


def test_help_works(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["paper", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--ecu-period" in out and "--json" in out


def test_e2e_signals_in_the_wrong_place(tmp_path, capsys):
    """Profile 2 puts the CRC in byte 0: a DBC that moves it is refused, naming the signal."""
    moved = tmp_path / "moved.dbc"
    text = DBC.read_text().replace(
        ' SG_ Crc : 0|8@1+ (1,0) [0|255] "" ECU\n SG_ Counter : 8|4@1+ (1,0) [0|15] "" ECU\n'
        " SG_ Level : 16|32@1-",
        ' SG_ Crc : 56|8@1+ (1,0) [0|255] "" ECU\n SG_ Counter : 8|4@1+ (1,0) [0|15] "" ECU\n'
        " SG_ Level : 16|32@1-",
        1,
    )
    assert text != DBC.read_text()
    moved.write_text(text)
    status, err = _run(["paper", "--dbc", str(moved), "--out", str(tmp_path)], capsys)
    assert status == 2
    line = _one_line(err)
    assert str(moved) in line and "TankLevel.Crc" in line and "profile 2" in line


@pytest.mark.slow
def test_ctrl_c_stops_the_suite_and_leaves_complete_logs(tmp_path):
    """SIGINT to the process group (what Ctrl-C does) while two runs are under way: exit 130
    with one line, no further run starts, and both logs parse to their last line."""
    import signal
    import time

    import can

    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hilbench",
            "paper",
            "--out",
            str(out),
            "--duration",
            "600",
            "--jobs",
            "2",
            "--no-plot",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    runs = out / "runs"
    try:
        for _ in range(600):  # wait (up to a minute) until both runs are writing
            if runs.is_dir() and len([p for p in runs.glob("*.log") if p.stat().st_size]) == 2:
                break
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    assert "interrupted" in _one_line(err)
    logs = sorted(runs.glob("*.log"))
    assert len(logs) == 2  # the other four never started
    for log in logs:
        text = log.read_text()
        assert text.endswith("\n")
        with can.LogReader(str(log)) as reader:
            assert sum(1 for _ in reader) == text.count("\n") > 0


@pytest.mark.parametrize(
    "args,culprit",
    [
        (["run", "--step", "nan"], "LevelSetpoint.Setpoint"),
        (["run", "--step", "5000"], "LevelSetpoint.Setpoint"),
        (["run", "--step-from", "nan"], "LevelSetpoint.Setpoint"),
        (["run", "--seed", "-1"], "--seed"),
        (["run", "--kp", "inf"], "kp"),
        (["run", "--ecu-phase", "0.02"], "phase"),
        (["run", "--ecu-period", "0"], "--ecu-period"),
        (["run", "--bus", "socketcan:vcan0"], "--realtime"),
    ],
)
def test_run_bad_settings_are_one_line(args, culprit, tmp_path, capsys):
    status, err = _run([*args, "--out", str(tmp_path)], capsys)
    assert status == 2
    assert culprit in _one_line(err)
