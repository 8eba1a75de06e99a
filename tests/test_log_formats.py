"""Logs in every format python-can writes, and virtual time on the wall clock.

One virtual-time run is deterministic, so the same command line with ``--log FILE.FORMAT``
and with the default candump log gives the same frames: the candump log, decoded here
with cantools line by line (its own parser, not the bench's reader), is the oracle for
the others, read back with their own tools: asammdf (MF4, decoded with the DBC by
asammdf's ``extract_bus_logging``), python-can's ``BLFReader`` and ``ASCReader``, and the
``date`` line of an ASC header parsed by hand. ``hilbench metrics``, ``dump``, ``diff`` and
``replay`` then read every format and every time base to the same figures.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from test_outputs import _fill, _one_line, small_disk  # noqa: F401 (a fixture)

from conftest import DBC
from hilbench.cli import main

DB = cantools.database.load_file(str(DBC))
#: The wall-clock start the tests give: 2026-12-17 09:00:00 UTC.
START_ISO = "2026-12-17T09:00:00Z"
START_S = 1797498000.0
RUN = ["run", "--duration", "1"]


def _needs_asammdf() -> None:
    """MF4 is read and written through asammdf, an optional dependency (``hilbench[mf4]``:
    with it installed, ``import can`` imports it too, half a second more for every command).
    Missing: skipped, except in CI, which installs it (.ci/run)."""
    if importlib.util.find_spec("asammdf") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI: asammdf is missing, so the MF4 tests cannot run (.ci/run installs it)")
        pytest.skip("asammdf is not installed: .venv/bin/pip install -e '.[mf4]' for the MF4 tests")


@pytest.fixture
def asammdf() -> None:
    _needs_asammdf()


def _run(out: Path, *args: str) -> dict:
    assert main([*RUN, "--out", str(out), *args]) == 0
    return json.loads((out / "run.json").read_text())


@pytest.fixture(scope="module")
def candump(tmp_path_factory) -> Path:
    """The run's log as candump text, virtual time from 0."""
    out = tmp_path_factory.mktemp("candump")
    _run(out)
    return out / "virtual.log"


def _candump_frames(path: Path) -> list[tuple[float, int, bytes]]:
    """(t, id, data) of every line of a candump ``-L`` log, parsed here."""
    frames = []
    for line in path.read_text().splitlines():
        m = re.fullmatch(r"\((\d+\.\d{6})\) \S+ ([0-9A-F]+)#([0-9A-F]*)( [RT])?", line)
        assert m, line
        frames.append((float(m[1]), int(m[2], 16), bytes.fromhex(m[3])))
    return frames


def _decoded(path: Path, message: str, signal_name: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, value) of one signal in a candump log, decoded by cantools."""
    msg = DB.get_message_by_name(message)
    rows = [
        (t, float(msg.decode(data)[signal_name]))
        for t, frame_id, data in _candump_frames(path)
        if frame_id == msg.frame_id
    ]
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


@pytest.mark.slow
def test_an_mf4_log_on_the_wall_clock_decodes_in_asammdf_as_the_candump_log(
    candump, tmp_path, asammdf
):
    """The MF4 log opened with asammdf: its header starts at the start given, and every
    signal's samples and times (relative to the header, as asammdf gives them) are the
    candump log's, decoded by cantools. Before: no --log; python-can's MF4Writer put the
    start at the clock's now, the frames at -1.8e9 s."""
    from asammdf import MDF

    log = tmp_path / "run.mf4"
    data = _run(tmp_path, "--log", str(log), "--log-start", START_ISO)
    assert data["runs"][0]["log"] == "run.mf4"  # the key as before: a path
    assert data["runs"][0]["log_info"] == {
        "path": "run.mf4",
        "format": "mf4",
        "time_base": "wall-clock",
        "start_unix_s": START_S,
    }
    mdf = MDF(str(log))
    assert mdf.header.start_time == datetime(2026, 12, 17, 9, 0, 0, tzinfo=UTC)
    decoded = mdf.extract_bus_logging({"CAN": [(str(DBC), 0)]})
    for message, signal_name in [
        ("TankLevel", "Level"),
        ("MotorVoltage", "Voltage"),
        ("PumpSpeed", "Speed"),
        ("LevelSetpoint", "Setpoint"),
        ("EcuPidTerms1", "ITerm"),
    ]:
        t, value = _decoded(candump, message, signal_name)
        sig = decoded.get(signal_name)
        assert sig.samples.size == t.size > 10, signal_name
        np.testing.assert_allclose(sig.timestamps, t, rtol=0, atol=1e-9, err_msg=signal_name)
        np.testing.assert_allclose(sig.samples, value, rtol=1e-12, atol=1e-12)
    # Read back by python-can (the bench's reader), the stamps are start + t.
    with can.MF4Reader(str(log)) as reader:
        stamps = sorted(m.timestamp for m in reader)
    t_all = sorted(t for t, _, _ in _candump_frames(candump))
    np.testing.assert_allclose(np.array(stamps) - START_S, t_all, rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("start", [None, "1797498000"])
def test_a_blf_log_reads_back_as_the_candump_log(start, candump, tmp_path):
    """Every frame, in order, with its id and bytes, at start + t to within BLF's
    resolution (1 ns in the file; the double at 1.8e9 s holds 2.4e-7 s)."""
    log = tmp_path / "run.blf"
    _run(tmp_path, "--log", str(log), *(["--log-start", start] if start else []))
    with can.BLFReader(str(log)) as reader:
        got = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in reader]
    want = _candump_frames(candump)
    assert [(i, d) for _, i, d in got] == [(i, d) for _, i, d in want]
    offset = float(start) if start else 0.0
    np.testing.assert_allclose(
        [t for t, _, _ in got], [t + offset for t, _, _ in want], rtol=0, atol=1e-6
    )


@pytest.mark.slow
def test_an_asc_log_says_the_start_given_and_times_from_it(candump, tmp_path):
    """The header's ``date`` line (and ``Begin Triggerblock``) is the start given, in local
    time as python-can writes ASC dates; the frames' times are the run's, from 0."""
    log = tmp_path / "run.asc"
    _run(tmp_path, "--log", str(log), "--log-start", "1797498000")
    lines = log.read_text().splitlines()
    m = re.fullmatch(r"date (\w{3} \w{3} \d\d \d\d:\d\d:\d\d)\.(\d+) (\d{4})", lines[0])
    assert m, lines[0]
    when = datetime.strptime(f"{m[1]} {m[3]}", "%a %b %d %H:%M:%S %Y")
    assert when == datetime.fromtimestamp(START_S).replace(microsecond=0)
    assert int(m[2]) == 0
    assert lines[3].startswith("Begin Triggerblock " + lines[0].removeprefix("date "))
    with can.ASCReader(str(log)) as reader:
        got = [(round(msg.timestamp, 6), msg.arbitration_id, bytes(msg.data)) for msg in reader]
    assert got == _candump_frames(candump)


def _metrics(log: Path, capsys) -> dict:
    capsys.readouterr()
    assert main(["metrics", str(log), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["log", "asc", "blf", "csv", "mf4", "trc"])
def test_metrics_on_every_format_and_time_base_are_the_candump_logs(fmt, candump, tmp_path, capsys):
    """``hilbench metrics`` on the run's log in FORMAT, stamped on the wall clock, gives
    the virtual-time candump log's figures (the step found at start + 0.5 s: nothing
    assumes a log starts at 0)."""
    if fmt == "mf4":
        _needs_asammdf()
    base = _metrics(candump, capsys)
    _run(tmp_path, "--log-format", fmt, "--log-start", START_ISO)
    got = _metrics(tmp_path / f"virtual.{fmt}", capsys)
    assert got["all_metrics"].keys() == base["all_metrics"].keys()
    for key, value in base["all_metrics"].items():
        if isinstance(value, float):
            assert got["all_metrics"][key] == pytest.approx(value, abs=1e-6), key
        else:
            assert got["all_metrics"][key] == value, key
    assert got["meets_criteria"] == base["meets_criteria"]
    # ASC is read as python-can reads it: seconds since the measurement's start (its date).
    offset = 0.0 if fmt == "asc" else START_S
    assert got["step"]["time_s"] == pytest.approx(offset + base["step"]["time_s"], abs=1e-6)
    assert got["problems"] == base["problems"] == []
    assert [(r["id"], r["frames"]) for r in got["ids"]] == [
        (r["id"], r["frames"]) for r in base["ids"]
    ]
    for r, b in zip(got["ids"], base["ids"], strict=True):
        assert r["median_interval_s"] == pytest.approx(b["median_interval_s"], abs=1e-6)


@pytest.mark.slow
def test_dump_diff_and_replay_read_a_wall_clock_log(candump, tmp_path, capsys, asammdf):
    """The same run logged on the wall clock as candump and as MF4: ``diff`` finds them the
    same (every value, every stamp); ``dump`` shows each frame at start + t; ``replay`` of
    the MF4 log into the run's ECU is exact (exit 0)."""
    a, b = tmp_path / "a", tmp_path / "b"
    _run(a, "--log-start", START_ISO)
    _run(b, "--log-format", "mf4", "--log-start", START_ISO)
    assert main(["diff", str(a / "virtual.log"), str(b / "virtual.mf4")]) == 0
    capsys.readouterr()
    assert main(["dump", str(b / "virtual.mf4")]) == 0
    lines = capsys.readouterr().out.splitlines()
    want = _candump_frames(candump)
    assert len(lines) == len(want)
    for line, (t, frame_id, _) in zip(lines, want, strict=True):
        stamp, shown_id = line.split()[:2]
        assert float(stamp) == pytest.approx(START_S + t, abs=1e-6)
        assert int(shown_id, 16) == frame_id
    assert (
        main(
            [
                "replay",
                str(b / "virtual.mf4"),
                "--scenario",
                str(a / "run.json"),
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 0
    )


@pytest.mark.slow
def test_the_json_says_a_virtual_time_log(tmp_path):
    data = _run(tmp_path, "--log", str(tmp_path / "x.csv"))
    assert data["runs"][0]["log"] == "x.csv"
    assert data["runs"][0]["log_info"] == {
        "path": "x.csv",
        "format": "csv",
        "time_base": "virtual",
        "start_unix_s": None,
    }
    assert data["settings"]["log"] == {"format": "csv", "start": None}


def test_now_is_the_clock_at_the_start_to_the_second(monkeypatch):
    """``log.start = now``: read in the harness, once, to the whole second at or before."""
    from hilbench import scenario as scenario_module
    from hilbench.settings import Scenario

    monkeypatch.setattr(scenario_module.time, "time", lambda: 1797498000.75)
    s = Scenario().with_settings([("log.start", "now")])
    assert scenario_module.log_start_s(s) == START_S
    assert scenario_module.log_start_s(Scenario()) is None


def test_mf4_without_asammdf_is_one_line_naming_the_package(monkeypatch, tmp_path, capsys):
    """asammdf is installed here; the import machinery is made not to find it (the test is
    about the message)."""
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "asammdf" else real(name, *a)
    )
    assert main([*RUN, "--out", str(tmp_path / "o"), "--log-format", "mf4"]) == 2
    line = _one_line(capsys)
    assert "--log-format" in line and "pip install asammdf" in line, line
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_mf4_run_leaves_a_whole_mf4_log(signum, tmp_path, asammdf):
    """Ctrl-C or SIGTERM mid-run: the MF4 file (valid only once asammdf has saved it) is
    written whole at the stop, with every frame the one line says it holds."""
    from asammdf import MDF

    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--duration", "3600", "--out", str(out)]
        + ["--log-format", "mf4", "--log-start", START_ISO],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        for _ in range(600):  # the run under way: its temporary file is there
            if list(out.glob(".virtual.mf4.*.tmp")):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the run never started its log")
        time.sleep(1.0)  # a second of frames
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == (130 if signum == signal.SIGINT else 143), err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    said = re.search(r"holds the (\d+) frames", lines[0])
    assert said, lines[0]
    log = out / "virtual.mf4"
    assert list(out.glob(".*.tmp")) == []
    with can.MF4Reader(str(log)) as reader:
        frames = list(reader)
    assert len(frames) == int(said[1]) > 100
    assert MDF(str(log)).header.start_time == datetime(2026, 12, 17, 9, 0, 0, tzinfo=UTC)


@pytest.mark.slow
def test_a_full_disk_mid_run_leaves_a_readable_blf_and_one_line(small_disk, capsys):  # noqa: F811
    """The disk fills while a BLF log streams: one line naming the log and what it holds;
    the file reads to its last whole container (python-can's reader), every frame whole."""
    out = small_disk / "o"
    log = out / "run.blf"
    assert main(["run", "--duration", "120", "--out", str(out), "--log", str(log)]) == 2
    line = _one_line(capsys)
    assert line == (
        f"hilbench run: error: {log}: cannot write the log (it ends at its last whole "
        f"container of frames): the disk is full (written: {log})"
    ), line
    with can.BLFReader(str(log)) as reader:
        frames = list(reader)
    assert len(frames) > 1000
    ids = {m.frame_id for m in DB.messages}
    assert all(f.arbitration_id in ids for f in frames)


@pytest.mark.slow
def test_a_full_disk_with_an_mf4_log_leaves_no_file(small_disk, capsys, asammdf):  # noqa: F811
    """An MF4 file is written whole when the run ends: on a full disk there is none (and
    no temporary file), and the one line says so."""
    out = small_disk / "o"
    log = out / "run.mf4"
    out.mkdir()
    _fill(small_disk, leave=16_384)  # room for the JSON, not for the log
    assert main(["run", "--duration", "30", "--out", str(out), "--log", str(log)]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"hilbench run: error: {log}: cannot write the log (an MF4"), line
    assert "the disk is full" in line
    assert not log.exists()
    assert list(out.glob(".*.tmp")) == []


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["asc", "blf"])
def test_a_real_time_run_writes_any_format_on_the_wall_clock(fmt, tmp_path, capsys):
    """``--realtime --log FILE``: the log's stamps are python-can's wall-clock ones, and
    the run's bus figures (read back from that log once the run is over) are what
    ``hilbench metrics`` measures on it from the step's wall-clock time (ASC: less its
    header's start, the time 0 python-can reads ASC times from)."""
    log = tmp_path / f"rt.{fmt}"
    data = _run(tmp_path, "--realtime", "--log", str(log))
    row = data["runs"][0]
    info = row["log_info"]
    assert info["format"] == fmt and info["time_base"] == "wall-clock"
    start = info["start_unix_s"]
    assert start == int(start) and abs(start - time.time()) < 120
    step_wall = start + row["step_time_s"]
    if fmt == "asc":
        m = re.fullmatch(
            r"date (\w{3} \w{3} \d\d \d\d:\d\d:\d\d)\.\d+ (\d{4})", log.read_text().splitlines()[0]
        )
        assert m
        zero = datetime.strptime(f"{m[1]} {m[2]}", "%a %b %d %H:%M:%S %Y").timestamp()
        step_at = step_wall - zero
    else:
        step_at = step_wall
    capsys.readouterr()
    assert main(["metrics", str(log), "--json", "--step-at", f"{step_at:.6f}"]) == 0
    got = json.loads(capsys.readouterr().out)["metrics"]
    for key, value in row["bus"].items():
        if value is None:
            assert got[key] is None, key
        else:
            assert got[key] == pytest.approx(value, abs=2e-6), key
