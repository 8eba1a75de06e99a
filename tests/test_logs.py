"""``hilbench.logs.read_log`` against independent oracles.

The logs are built here from frames cantools encodes (``conftest.sender_frame``, with
cantools' own profile-2 CRC) and written with python-can's own writers; the expected
decoding is cantools' ``decode_message`` of the same bytes, and every count of a bad frame
or line is a hand count of what the test put in. Also here: the tools the bench's logs must
keep working with (``cantools decode``, python-can's player) read the bench's own log.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import tracemalloc

import can
import cantools
import pytest

from conftest import DBC, ROOT, sender_frame
from hilbench.dbc import load_dbc
from hilbench.errors import LogError
from hilbench.logs import read_log

DB = load_dbc()
ORACLE = cantools.database.load_file(str(DBC), strict=True)
FORMATS = ["log", "asc", "blf", "csv", "trc"]


def _frames() -> list[can.Message]:
    """A short bench-like traffic: setpoint step, level and speed with counters, status, an
    id the DBC does not know and an extended one. Times on a 1 ms grid (every format keeps
    1 us: .trc and the text formats print 6 or 3+3 decimals)."""
    frames = []
    for k in range(40):
        t = 0.010 * k
        frames.append(sender_frame("TankLevel", t, Level=0.001 * k, Counter=k % 16))
        frames.append(sender_frame("PumpSpeed", t, Speed=2.5 * k, Counter=k % 16))
        if k % 10 == 0:
            frames.append(
                sender_frame("LevelSetpoint", t, Setpoint=1.0 if k >= 20 else 0.0, Mode=1)
            )
        frames.append(sender_frame("EcuStatus", t + 0.001, State=1, Counter=k % 16))
    frames.append(
        can.Message(timestamp=0.5, arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02")
    )
    frames.append(
        can.Message(timestamp=0.6, arbitration_id=0x1234567, is_extended_id=True, data=b"\xaa" * 8)
    )
    return frames


def _write(path, frames) -> None:
    writer = can.CanutilsLogWriter(path) if path.suffix == ".log" else can.Logger(str(path))
    for msg in frames:
        writer.on_message_received(msg)
    writer.stop()


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_format_round_trips(tmp_path, suffix):
    frames = _frames()
    path = tmp_path / f"x.{suffix}"
    _write(path, frames)
    log = read_log(path, DB)
    assert len(list(log.frames())) == len(frames)
    assert log.problems() == [
        "id 01234567: 1 frame(s) not decoded: unknown id (not in the DBC)",
        "id 7FF: 1 frame(s) not decoded: unknown id (not in the DBC)",
    ]
    t0 = list(log.frames())[0].t - frames[0].timestamp  # .asc counts from its first frame
    for got, sent in zip(list(log.frames()), frames, strict=True):
        assert (got.frame_id, got.extended, got.data) == (
            sent.arbitration_id,
            sent.is_extended_id,
            bytes(sent.data),
        )
        assert got.t - t0 == pytest.approx(sent.timestamp, abs=1e-6)
        if sent.arbitration_id in (0x7FF, 0x1234567):
            assert got.values is None and got.problem == "unknown id (not in the DBC)"
        else:
            expected = ORACLE.decode_message(
                sent.arbitration_id, bytes(sent.data), decode_choices=False
            )
            assert got.values == pytest.approx(expected)
            assert got.name == ORACLE.get_message_by_frame_id(sent.arbitration_id).name
    unknown = {(k[0], n) for k, n in log.undecodable.items()}
    assert unknown == {("7FF", 1), ("01234567", 1)}
    _, level = log.series("TankLevel", "Level")
    assert level == pytest.approx([0.001 * k for k in range(40)], abs=1e-9)
    assert log.e2e["TankLevel"] == {"initial": 1, "ok": 39}


def test_candump_lines_without_rt_flag_and_other_channels(tmp_path):
    """A ``candump -L`` capture: any interface name, no R/T flag (can-utils before 2020)."""
    a = sender_frame("TankLevel", 0, Level=0.25)
    b = sender_frame("LevelSetpoint", 0, Setpoint=1.0, Mode=1)
    path = tmp_path / "capture.log"
    path.write_text(
        f"(1700000000.000100) can0 110#{bytes(a.data).hex().upper()}\n"
        f"(1700000000.100200) slcan3 200#{bytes(b.data).hex().upper()} T\n"
    )
    log = read_log(path, DB)
    assert [f.name for f in list(log.frames())] == ["TankLevel", "LevelSetpoint"]
    assert list(log.frames())[0].values["Level"] == pytest.approx(0.25)
    assert list(log.frames())[1].t - list(log.frames())[0].t == pytest.approx(0.1001, abs=1e-6)
    assert log.problems() == []


def _line(msg: can.Message) -> str:
    return f"({msg.timestamp:.6f}) vcan0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()} R"


def test_garbage_and_cut_lines_reported_by_number_good_frames_kept(tmp_path):
    good = [sender_frame("TankLevel", 0.01 * k, Level=0.1 * k, Counter=k) for k in range(6)]
    lines = [
        _line(good[0]),
        _line(good[1]),
        "this is not a candump line",
        _line(good[2]),
        "(0.030000) vcan0 110#ZZ",
        _line(good[3]),
        _line(good[4]),
        _line(good[5])[:17],
    ]
    path = tmp_path / "damaged.log"
    path.write_text("\n".join(lines))  # the last line cut off, no newline
    log = read_log(path, DB)
    assert [f.data for f in list(log.frames())] == [bytes(m.data) for m in good[:5]]
    assert log.bad_lines == [3, 5, 8] and log.bad_line_count == 3
    assert log.first_bad_line == "this is not a candump line"
    assert log.problems()[0].startswith("3 line(s) not understood and skipped: 3, 5, 8")


def test_more_bad_lines_than_reported_are_counted(tmp_path):
    ok = _line(sender_frame("TankLevel", 0, Level=0.0))
    path = tmp_path / "noisy.log"
    path.write_text("\n".join([ok] + ["garbage"] * 25 + [ok]) + "\n")
    log = read_log(path, DB)
    assert len(list(log.frames())) == 2
    assert log.bad_line_count == 25 and log.bad_lines == list(range(2, 12))
    assert "and 15 more" in log.problems()[0]


def test_truncated_blf_keeps_the_frames_before_the_cut_and_says_where(tmp_path):
    frames = _frames()
    path = tmp_path / "whole.blf"
    _write(path, frames)
    data = path.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut, DB)
    n = len(list(log.frames()))
    assert 0 < n < len(frames)
    assert [f.data for f in list(log.frames())] == [bytes(m.data) for m in frames[:n]]
    assert log.stopped is not None
    assert f"{len(data)} bytes" in log.stopped and f"{len(data) // 2} bytes" in log.stopped
    assert f"after {n} frame(s)" in log.stopped
    assert f"t = {frames[n - 1].timestamp:.6f} s" in log.stopped
    assert log.stopped in log.problems()
    assert read_log(path, DB).stopped is None  # the whole file: nothing to say


def test_bad_frames_are_counted_exactly(tmp_path):
    """Hand counts: 2 unknown-id frames (one id), 1 extended unknown, 3 of a wrong length,
    2 with a wrong CRC, and on TankLevel's counters 0 1 2 2 5 6 6 6 7 (+ the 2 bad-CRC
    frames, which a receiver ignores): 1 initial, 4 ok, 1 gap, 3 repeats."""
    frames = []
    for k, c in enumerate([0, 1, 2, 2, 5, 6, 6, 6, 7]):
        frames.append(sender_frame("TankLevel", 0.01 * k, Level=0.01 * k, Counter=c))
    for k in range(2):
        bad = sender_frame("TankLevel", 0.1 + 0.01 * k, Level=0.5, Counter=9)
        bad.data[0] ^= 0xFF  # the CRC byte
        frames.append(bad)
    for k in range(3):
        frames.append(
            can.Message(
                timestamp=0.2 + k, arbitration_id=0x120, is_extended_id=False, data=b"\x00" * 3
            )
        )
    frames += [
        can.Message(timestamp=0.3, arbitration_id=0x7F0, is_extended_id=False, data=b"\x01"),
        can.Message(timestamp=0.4, arbitration_id=0x7F0, is_extended_id=False, data=b"\x02"),
        can.Message(timestamp=0.5, arbitration_id=0x18DAF110, is_extended_id=True, data=b"\x00"),
    ]
    path = tmp_path / "bad.log"
    _write(path, frames)
    log = read_log(path, DB)
    assert len(list(log.frames())) == len(frames) == 17
    assert dict(log.undecodable) == {
        ("110", "TankLevel", "wrong E2E CRC"): 2,
        ("120", "PumpSpeed", "wrong length 3 (the DBC says 8)"): 3,
        ("7F0", None, "unknown id (not in the DBC)"): 2,
        ("18DAF110", None, "unknown id (not in the DBC)"): 1,
    }
    assert dict(log.e2e["TankLevel"]) == {
        "initial": 1,
        "ok": 4,
        "ok_some_lost": 1,
        "repeated": 3,
        "wrong_crc": 2,
    }
    assert "PumpSpeed" not in log.e2e  # a wrong length is caught before the E2E check
    problems = log.problems()
    assert "id 7F0: 2 frame(s) not decoded: unknown id (not in the DBC)" in problems
    assert "id 110 (TankLevel): 2 frame(s) not decoded: wrong E2E CRC" in problems
    assert len(log.of("TankLevel")) == 9  # repeats and gaps decode; bad CRCs do not


def test_error_and_remote_frames_are_counted_not_decoded(tmp_path):
    frames = [
        sender_frame("TankLevel", 0, Level=0.0),
        can.Message(
            timestamp=0.1, arbitration_id=0x110, is_extended_id=False, is_remote_frame=True, dlc=8
        ),
        can.Message(timestamp=0.2, is_error_frame=True),
    ]
    path = tmp_path / "x.blf"
    _write(path, frames)
    log = read_log(path, DB)
    assert len(list(log.frames())) == 1
    assert dict(log.skipped) == {"remote": 1, "error": 1}


@pytest.mark.parametrize(
    "case", ["missing", "empty", "folder", "suffix", "garbage only", "empty blf"]
)
def test_unreadable_logs_are_one_log_error_naming_the_file(tmp_path, case):
    path = (
        tmp_path
        / {
            "missing": "none.log",
            "empty": "empty.log",
            "folder": "dir.log",
            "suffix": "x.frob",
            "garbage only": "junk.log",
            "empty blf": "empty.blf",
        }[case]
    )
    if case == "empty":
        path.write_text("")
    elif case == "folder":
        path.mkdir()
    elif case == "suffix":
        path.write_text(_line(sender_frame("TankLevel", 0)) + "\n")
    elif case == "garbage only":
        path.write_text("not\na\nlog\n")
    elif case == "empty blf":
        path.write_bytes(b"")
    with pytest.raises(LogError) as err:
        read_log(path, DB)
    text = str(err.value)
    assert str(path) in text and "\n" not in text
    expected = {
        "missing": "no such log file",
        "empty": "it is empty",
        "folder": "not a file",
        "suffix": "cannot read this log format",
        "garbage only": "1, 2, 3",
        "empty blf": "not a readable .blf log",
    }[case]
    assert expected in text


# -- the tools our logs must keep working with --------------------------------------------

LINE = re.compile(r"^\((?P<t>[\d.]+)\) (?P<ch>\S+) (?P<id>[0-9A-F]+)#(?P<data>[0-9A-F]*)")


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory):
    """A short run of the bench, through the CLI, and its log."""
    from hilbench.cli import main

    out = tmp_path_factory.mktemp("run")
    assert main(["run", "--duration", "0.5", "--step-at", "0.2", "--out", str(out)]) == 0
    return out / "virtual.log"


@pytest.mark.slow
def test_cantools_decode_reads_the_bench_log(bench_log):
    """``python -m cantools decode pump.dbc < LOG``: every line decoded, to the values
    cantools' library gives for the bytes on that line (parsed from the text by hand)."""
    text = bench_log.read_text()
    proc = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input=text,
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
        timeout=60,
    )
    got = proc.stdout.splitlines()
    lines = text.splitlines()
    assert len(got) == len(lines) > 100
    for line, out in zip(lines, got, strict=True):
        m = LINE.match(line)
        assert m, line
        frame_id, data = int(m["id"], 16), bytes.fromhex(m["data"])
        assert out.startswith(line + " :: "), out
        message = ORACLE.get_message_by_frame_id(frame_id)
        expected = ORACLE.decode_message(frame_id, data)
        body = out.split(" :: ", 1)[1]
        assert body.startswith(message.name + "(") and body.endswith(")"), body
        fields = dict(part.split(": ", 1) for part in body[len(message.name) + 1 : -1].split(", "))
        assert set(fields) == set(expected)
        for name, value in expected.items():
            shown = fields[name].split(" ")[0]
            if isinstance(value, (int, float)):
                assert float(shown) == pytest.approx(float(value)), (name, out)
            else:
                assert shown == str(value), (name, out)


def test_python_can_player_replays_the_bench_log(bench_log, monkeypatch):
    """python-can's ``can.player`` sends every frame of the log, bytes and ids unchanged.

    The virtual interface lives in one process, so the player's ``main`` runs in a thread
    of this one (argv as a user types it) while the test receives on the same channel; a
    subprocess would need a network interface (udp_multicast) the sandbox may not have."""
    import can.player

    expected = list(can.LogReader(str(bench_log)))
    channel = "hilbench-player-test"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "can.player",
            "-i",
            "virtual",
            "-c",
            channel,
            "--ignore-timestamps",
            "-g",
            "0",
            str(bench_log),
        ],
    )
    received = []
    with can.Bus(interface="virtual", channel=channel) as bus:
        player = threading.Thread(target=can.player.main, daemon=True)
        player.start()
        while len(received) < len(expected):
            msg = bus.recv(timeout=30)
            if msg is None:
                break
            received.append(msg)
        player.join(timeout=30)
    assert not player.is_alive()
    assert [(m.arbitration_id, bytes(m.data)) for m in received] == [
        (m.arbitration_id, bytes(m.data)) for m in expected
    ]


def _stamped(msg: can.Message, stamp: str) -> str:
    """A candump ``-L`` line with the time stamp written as given (python-can's writer
    never writes a stamp earlier than the one before, nor NaN)."""
    return f"({stamp}) vcan0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()} R\n"


def _level(k: int) -> can.Message:
    return sender_frame("TankLevel", 0, Level=0.001 * k, Counter=k % 16)


def test_time_stamps_are_checked_as_they_are_read_with_their_lines(tmp_path):
    """Hand-placed: stamps every 10 ms (TankLevel's cycle), then on line 4 one back in
    time, on line 6 NaN, on line 7 inf, on line 9 a negative one (backwards too), and on
    line 11 a 0.5 s gap (50 cycles). The figures' refusal reason names the first."""
    stamps = [
        "0.000000",
        "0.010000",
        "0.020000",
        "0.015000",  # 4: backwards
        "0.030000",
        "nan",  # 6
        "inf",  # 7
        "0.040000",
        "-0.000500",  # 9: negative, and back from 0.04
        "0.050000",
        "0.550000",  # 11: a gap of 0.5 s
        "0.560000",
    ]
    path = tmp_path / "t.log"
    path.write_text("".join(_stamped(_level(k), s) for k, s in enumerate(stamps)))
    log = read_log(path, DB)
    problems = log.problems()
    assert (
        "time goes backwards 2 time(s): line 4 (0.015000 s after 0.020000 s), "
        "line 9 (-0.000500 s after 0.040000 s)"
    ) in problems
    assert "2 frame(s) with a time stamp that is not a finite number: line 6, line 7" in problems
    assert "1 frame(s) with a negative time stamp: line 9" in problems
    assert (
        "id 110 (TankLevel): 1 gap(s) longer than 10 x its 10 ms cycle, the longest "
        "0.500000 s before line 11"
    ) in problems
    assert log.clock_fault() == (
        "its time stamps go backwards (line 4: 0.015000 s after 0.020000 s); "
        "a time stamp is not a finite number (line 6: nan)"
    )
    assert [f.clock for f in log.frames()] == [
        *[None] * 3,
        "backwards",
        None,
        "not finite",
        "not finite",
        None,
        "backwards",
        None,
        None,
        None,
    ]


def test_a_gap_is_measured_against_the_ids_own_interval_when_it_is_longer(tmp_path):
    """TankLevel every 0.2 s (20 DBC cycles, as with a slow sensor period): no gap at 0.2
    s, one at 2.2 s (11 of its median interval); an unknown id (no DBC cycle) likewise."""
    times = [0.2 * k for k in range(10)] + [1.8 + 2.2, 4.2]
    unknown = can.Message(arbitration_id=0x7F0, is_extended_id=False, data=b"\x01")
    lines = []
    for k, t in enumerate(times):
        lines += [_stamped(_level(k), f"{t:.6f}"), _stamped(unknown, f"{t + 0.001:.6f}")]
    path = tmp_path / "slow.log"
    path.write_text("".join(lines))
    gaps = [p for p in read_log(path, DB).problems() if "gap" in p]
    assert gaps == [
        "id 110 (TankLevel): 1 gap(s) longer than 10 x its 200 ms cycle, the longest "
        "2.200000 s before line 21",
        "id 7F0: 1 gap(s) longer than 10 x its 200 ms cycle, the longest 2.200000 s before line 22",
    ]


def test_line_numbers_count_newlines_only(tmp_path):
    """``\\x1c``, ``\\x1d``, ``\\x85``, U+2028, a form feed and a lone ``\\r`` inside lines
    (each a line break to ``str.splitlines``), and a line of 100k characters: the bad
    lines are reported by their number as ``grep -n`` counts them (``\\n`` only), and the
    good frames between them are kept."""
    good = [_stamped(_level(k), f"{0.01 * k:.6f}") for k in range(8)]
    text = "".join(
        [
            good[0],
            "junk\x1cmore\u2028junk\x85x\n",  # 2
            good[1],
            "(0.015000) vcan0 110#00\rjunk\x1d\x0c\n",  # 4
            good[2],
            good[3].replace("vcan0", "vcan0\u2028x"),  # 6: one token too many
            "y" * 100_000 + "\n",  # 7
            good[4],
            "\u2028\x1c\n",  # 9: blank to python-can (all white space): skipped quietly
            good[5],
        ]
    )
    path = tmp_path / "ctl.log"
    path.write_text(text, encoding="utf-8")
    assert [n for n, line in enumerate(text.split("\n"), 1) if "junk" in line] == [2, 4]
    log = read_log(path, DB)
    assert log.bad_lines == [2, 4, 6, 7] and log.bad_line_count == 4
    assert [f.position for f in log.frames()] == [1, 3, 5, 8, 10]
    assert [f.data for f in log.frames()] == [bytes(_level(k).data) for k in (0, 1, 2, 4, 5)]


@pytest.mark.slow
def test_reading_keeps_no_object_per_frame(tmp_path):
    """A 5,000-frame log: what reading it allocates at its peak (tracemalloc: Python's own
    heap) is a few dozen bytes a frame (the per-id arrays; measured: about 67 with the
    constant), not the frames (a ``LogFrame`` with its message is about 1 KB)."""
    n = 5_000
    frames = "".join(_stamped(_level(k), f"{0.001 * k:.6f}") for k in range(n))
    path = tmp_path / "big.log"
    path.write_text(frames)
    read_log(path, DB)  # (the codecs' caches, once)
    tracemalloc.start()
    try:
        log = read_log(path, DB)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 40 * n + 1_000_000, peak  # per frame: its id's t and line (16 B)
    assert log.problems() == []
