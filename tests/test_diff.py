"""``hilbench diff``: hand-made logs with known differences, and what the report says.

The logs are written frame by frame from frames cantools encodes (``conftest.sender_frame``),
so every expected instant, value and count below is set by hand, not taken from a run."""

from __future__ import annotations

import math

import can
import pytest

from conftest import sender_frame
from hilbench.cli import main
from hilbench.dbc import load_dbc
from hilbench.diff import diff_logs


def write_log(path, frames):
    writer = can.CanutilsLogWriter(str(path))
    for f in frames:
        writer.on_message_received(f)
    writer.stop()
    return path


def voltages(values, times=None, counter0=0):
    times = times or [0.01 * i for i in range(len(values))]
    return [
        sender_frame("MotorVoltage", t, Voltage=v, Counter=(counter0 + i) % 15)
        for i, (t, v) in enumerate(zip(times, values))
    ]


def levels(n):
    return [
        sender_frame("TankLevel", 0.01 * i + 0.005, Level=0.1 * i, Counter=i % 15) for i in range(n)
    ]


@pytest.fixture
def db():
    return load_dbc()


def test_same_logs_are_the_same(tmp_path, db, capsys):
    a = write_log(tmp_path / "a.log", voltages([1, 2, 3, 4]) + levels(4))
    b = write_log(tmp_path / "b.log", voltages([1, 2, 3, 4]) + levels(4))
    report = diff_logs(a, b, db)
    assert report.same
    assert [(m.name, m.frames_a, m.frames_b) for m in report.messages] == [
        ("MotorVoltage", 4, 4),
        ("TankLevel", 4, 4),
    ]
    assert main(["diff", str(a), str(b)]) == 0
    assert "verdict: same: 2 message(s), 8 frame pair(s), tolerance 0" in capsys.readouterr().out


def test_first_divergence_max_deviation_and_timing(tmp_path, db, capsys):
    a = write_log(tmp_path / "a.log", voltages([1.0, 2.0, 3.0, 4.0, 5.0]))
    # B: 3rd frame 0.5 V off, 5th 2 V off; the 4th 1 ms late.
    b = write_log(
        tmp_path / "b.log",
        voltages([1.0, 2.0, 3.5, 4.0, 7.0], times=[0.0, 0.01, 0.02, 0.031, 0.04]),
    )
    report = diff_logs(a, b, db)
    assert not report.same
    (m,) = report.messages
    v = next(s for s in m.signals if s.signal == "Voltage")
    assert (v.first_s, v.first_a, v.first_b) == (0.02, 3.0, 3.5)
    assert v.max_deviation == pytest.approx(2.0) and v.max_at_s == 0.04
    assert v.diverging == 2 and v.pairs == 5
    assert m.max_timing_s == pytest.approx(0.001) and m.max_timing_at_s == 0.03
    assert m.timing_diverging == 1
    text = report.text()
    assert "Voltage: first divergence at t = 0.020000 s (A 3, B 3.5); 2 of 5 frames differ" in text
    assert "max deviation 2 at t = 0.040000 s" in text
    assert "largest timing difference 1000 us at t = 0.030000 s" in text
    assert "first at t = 0.020000 s: MotorVoltage.Voltage;" in text
    assert [s.signal for s in m.signals] == ["Counter", "Voltage"]  # (the E2E CRC follows)
    # The tolerance: 0.5 V is within 0.5, 2 V is not; with 2 and a 1 ms time tolerance, same.
    assert (
        diff_logs(a, b, db, tolerance=0.5, time_tolerance_s=0.001).messages[0].signals[1].first_s
        == 0.04
    )
    assert diff_logs(a, b, db, tolerance=2.0, time_tolerance_s=0.001).same
    assert main(["diff", str(a), str(b)]) == 1
    assert main(["diff", str(a), str(b), "--tolerance", "2", "--time-tolerance", "0.001"]) == 0


def test_frame_counts_and_frames_that_do_not_decode(tmp_path, db):
    a = write_log(tmp_path / "a.log", voltages([1, 2, 3]) + levels(3))
    junk = can.Message(timestamp=0.5, arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)
    bad_crc = sender_frame("TankLevel", 0.6, Level=1.0, Counter=3)
    bad_crc.data[0] ^= 0xFF
    b = write_log(tmp_path / "b.log", voltages([1, 2]) + levels(3) + [junk, junk, bad_crc])
    report = diff_logs(a, b, db)
    assert not report.same
    counts = {m.name: (m.frames_a, m.frames_b) for m in report.messages}
    assert counts == {"MotorVoltage": (3, 2), "TankLevel": (3, 3)}
    text = report.text()
    assert "frames 3/2 (DIFFERENT: 1 more in A)" in text
    assert "not decoded in B: id 7FF: 2 frame(s): unknown id" in text
    assert "not decoded in B: id 110 (TankLevel): 1 frame(s): wrong E2E CRC" in text
    assert "frame counts differ: MotorVoltage" in text
    assert "the frames that do not decode differ" in text


def test_name_restricts_the_messages(tmp_path, db):
    a = write_log(tmp_path / "a.log", voltages([1, 2]) + levels(2))
    b = write_log(tmp_path / "b.log", voltages([1, 9]) + levels(2))
    assert not diff_logs(a, b, db).same
    only = diff_logs(a, b, db, names=["TankLevel"])
    assert only.same and [m.name for m in only.messages] == ["TankLevel"]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--name", "Nope"], "--name: no message 'Nope' in the DBC"),
        (["--tolerance", "-1"], "--tolerance: must be 0 or more"),
        (["--dbc", "missing.dbc"], "missing.dbc"),
    ],
)
def test_bad_input_is_status_2_and_one_line(tmp_path, capsys, args, says):
    a = write_log(tmp_path / "a.log", voltages([1]))
    try:
        status = main(["diff", str(a), str(a), *args])
    except SystemExit as exit_:  # an option argparse refuses
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1


def test_a_garbage_log_is_status_2(tmp_path, capsys):
    a = write_log(tmp_path / "a.log", voltages([1]))
    g = tmp_path / "g.log"
    g.write_text("this is not a log\n")
    assert main(["diff", str(a), str(g)]) == 2
    assert "no CAN frame could be read" in capsys.readouterr().err


def _stamped(path, frames, stamps):
    """candump lines with the stamps written as given (python-can's writer clamps a stamp
    that goes back, and never writes NaN)."""
    path.write_text(
        "".join(
            f"({s}) vcan0 {f.arbitration_id:03X}#{bytes(f.data).hex().upper()} R\n"
            for f, s in zip(frames, stamps, strict=True)
        )
    )
    return path


def test_nan_inf_and_huge_time_stamps_are_compared_not_a_traceback(tmp_path, db, capsys):
    """Pairs by hand: NaN with NaN and 1e300 with 1e300 are on time; inf (read as NaN: not
    a time) against 0.04 s is infinitely late; the stamps going back at the 4th frame and
    the ones that are not numbers are reported, by line."""
    frames = voltages([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    a = _stamped(tmp_path / "a.log", frames, ["0.0", "nan", "0.02", "0.01", "inf", "1e300"])
    b = _stamped(tmp_path / "b.log", frames, ["0.0", "nan", "0.02", "0.01", "0.04", "1e300"])
    report = diff_logs(a, b, db)
    (m,) = report.messages
    assert (m.max_timing_s, m.timing_diverging) == (math.inf, 1)
    assert math.isnan(m.max_timing_at_s) and math.isnan(m.first_timing_s)
    assert all(s.same for s in m.signals)
    assert "time goes backwards 1 time(s): line 4 (0.010000 s after 0.020000 s)" in (
        report.problems_a
    )
    assert (
        "2 frame(s) with a time stamp that is not a finite number: line 2, line 5"
        in report.problems_a
    )
    assert "1 frame(s) with a time stamp that is not a finite number: line 2" in report.problems_b
    assert main(["diff", str(a), str(b)]) == 1
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "frame timing differs: MotorVoltage" in out.out
    assert main(["diff", str(a), str(a)]) == 0
    assert "verdict: same" in capsys.readouterr().out


def test_align_start_compares_a_wall_clock_log_with_a_virtual_one(tmp_path, db, capsys):
    """The same frames, once from t = 0 (virtual time) and once from 1765900800.25 s (the
    wall clock, as ``--log-start`` or a candump capture writes them), the second with one
    voltage frame 1 ms late and one level 0.2 m off. Without ``--align-start`` every pair
    is late by the start's difference; with it only the two hand-made changes remain, at
    A's times counted from its first frame (set by hand here)."""
    start = 1765900800.25
    a = write_log(tmp_path / "virtual.log", voltages([1, 2, 3, 4]) + levels(4))
    times = [start + 0.01 * i for i in range(4)]
    times[2] += 0.001
    wall = voltages([1, 2, 3, 4], times=times)
    wall += [
        sender_frame("TankLevel", start + 0.01 * i + 0.005, Level=0.1 * i + (0.2 if i == 3 else 0),
                     Counter=i % 15)
        for i in range(4)
    ]  # fmt: skip
    b = write_log(tmp_path / "wall.log", sorted(wall, key=lambda m: m.timestamp))
    assert diff_logs(a, b, db).messages[0].timing_diverging == 4  # each 1.7e9 s late
    report = diff_logs(a, b, db, align_start=True)
    assert report.origins == (0.0, start)
    voltage, level = report.messages
    assert voltage.timing_diverging == 1 and voltage.max_timing_s == pytest.approx(0.001)
    assert voltage.max_timing_at_s == pytest.approx(0.02)
    assert [s.diverging for s in voltage.signals if s.signal == "Voltage"] == [0]
    assert level.timing_diverging == 0
    (diverged,) = [s for s in level.signals if s.diverging]
    assert (diverged.signal, diverged.first_s) == ("Level", pytest.approx(0.035))
    assert diverged.max_deviation == pytest.approx(0.2)
    assert main(["diff", str(a), str(b), "--align-start", "--time-tolerance", "0.002",
                 "--tolerance", "0.25"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert (
        f"times are A's from its first frame at 0.000000 s, B's from its first at {start:.6f} s"
        in out
    )
