"""Property-based test (hypothesis): no candump log breaks a log-reading command.

hypothesis writes random ``candump -L`` files: the DBC's messages (well encoded, with their
CRC and MAC, or random bytes), random standard and extended ids, lengths 0-8 and CAN FD
lengths, remote frames, with and without the R/T flag; time stamps that step forward, go
backwards, are NaN, infinite, negative, epoch seconds or huge; and garbage lines (control
characters, ``\\x1c``, U+2028, ``\\r``, bytes that are not UTF-8). Every log command runs
on each, in this process (``hilbench.cli.main``): ``metrics``, ``dump``, ``diff`` of the log
with itself, ``replay``. What must hold:

- the exit status is 0, 1 or 2 and nothing raises (a traceback would fail the test);
- ``diff`` of a log with itself says "same" (whatever its stamps: NaN is NaN);
- the problems are reported, against an oracle computed here from what was written: the
  bad lines by their number counting ``\\n`` only (the first ten), a stamp that is not a
  finite number, one that goes backwards, a negative one; ``metrics`` gives no figures
  when the time goes backwards or is not a number; ``replay`` refuses (status 2) a log
  whose time goes backwards.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import sender_frame
from hilbench.cli import main

FD_LENGTHS = [12, 16, 20, 24, 32, 48, 64]
SPECIAL_STAMPS = ["nan", "inf", "-inf", "-0.5", "1e12", "1e300", "-1e300", "NaN"]


@dataclass
class Written:
    """What a generated log holds, as the oracle sees it."""

    path: Path
    bad_lines: list[int]  #: lines python-can cannot parse (``\\n``-numbered)
    stamps: list[float]  #: of the lines that parse, in order (remote frames too)
    frames: int  #: lines that parse and are not remote frames


def _encoded(name: str, t: float, k: int):
    values = {
        "TankLevel": {"Level": 0.01 * (k % 50), "Counter": k % 15},
        "PumpSpeed": {"Speed": 1.0 * (k % 7), "Counter": k % 15},
        "LevelSetpoint": {"Setpoint": 0.5 * (k % 3), "Mode": 1, "Counter": k % 15},
        "MotorVoltage": {"Voltage": 1.0 * (k % 9), "Counter": k % 15},
    }[name]
    return sender_frame(name, t, **values)


@st.composite
def _frame_text(draw, k: int) -> str:
    """The ``ID#DATA`` part of a line that python-can parses."""
    kind = draw(st.sampled_from(["dbc", "dbc", "random", "extended", "fd", "remote"]))
    if kind == "dbc":
        name = draw(st.sampled_from(["TankLevel", "PumpSpeed", "LevelSetpoint", "MotorVoltage"]))
        msg = _encoded(name, 0.0, k)
        data = bytes(msg.data)
        if draw(st.booleans()) and draw(st.booleans()):
            data = draw(st.binary(min_size=8, max_size=8))  # (a wrong CRC, mostly)
        return f"{msg.arbitration_id:03X}#{data.hex().upper()}"
    if kind == "random":
        frame_id = draw(st.sampled_from([0x100, 0x110, 0x120, 0x200, 0x300, 0x7FF, 0x000]))
        frame_id = draw(st.one_of(st.just(frame_id), st.integers(0, 0x7FF)))
        data = draw(st.binary(min_size=0, max_size=8))
        return f"{frame_id:03X}#{data.hex().upper()}"
    if kind == "extended":
        frame_id = draw(st.integers(0, 0x1FFFFFFF))
        data = draw(st.binary(min_size=0, max_size=8))
        return f"{frame_id:08X}#{data.hex()}"
    if kind == "fd":
        frame_id = draw(st.integers(0, 0x7FF))
        data = draw(st.binary(min_size=0, max_size=0)) + bytes(draw(st.sampled_from(FD_LENGTHS)))
        return f"{frame_id:03X}##{draw(st.integers(0, 3)):X}{data.hex().upper()}"
    frame_id = draw(st.integers(0, 0x7FF))
    return f"{frame_id:03X}#R" + draw(st.sampled_from(["", "0", "8"]))


_GARBAGE_CHARS = st.characters(
    blacklist_categories=("Cs",), blacklist_characters="#\n"
) | st.sampled_from(["\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029", "\r", "\x0c", "\x0b"])


@st.composite
def candump_logs(draw) -> tuple[bytes, list[int], list[float], int]:
    """``(file bytes, bad line numbers, parsed stamps, frames)``."""
    n = draw(st.integers(1, 30))
    t = draw(st.sampled_from([0.0, 0.0, 1_700_000_000.0, -1.0]))
    lines: list[bytes] = []
    bad: list[int] = []
    stamps: list[float] = []
    frames = 0
    for k in range(n):
        what = draw(st.sampled_from(["frame"] * 6 + ["garbage", "bytes"]))
        if what == "garbage":
            text = draw(st.text(_GARBAGE_CHARS, max_size=40))
            lines.append(text.encode("utf-8"))
            if text.strip():
                bad.append(k + 1)
            continue
        if what == "bytes":
            raw = draw(st.binary(max_size=40)).replace(b"\n", b"").replace(b"#", b"")
            lines.append(raw)
            if raw.decode("utf-8", errors="replace").strip():
                bad.append(k + 1)
            continue
        step = draw(st.sampled_from(["forward"] * 8 + ["back", "special"]))
        if step == "forward":
            t += draw(st.sampled_from([0.0, 0.001, 0.01, 0.05]))
            stamp = f"{t:.6f}"
        elif step == "back":
            t -= draw(st.sampled_from([0.001, 0.7]))
            stamp = f"{t:.6f}"
        else:
            stamp = draw(st.sampled_from(SPECIAL_STAMPS))
        frame = draw(_frame_text(k))
        flag = draw(st.sampled_from([" R", " T", ""]))
        channel = draw(st.sampled_from(["vcan0", "can1", "0"]))
        eol = draw(st.sampled_from(["", "\r"]))
        lines.append(f"({stamp}) {channel} {frame}{flag}{eol}".encode())
        stamps.append(float(stamp))
        frames += "#R" not in frame
    return b"\n".join(lines) + draw(st.sampled_from([b"\n", b""])), bad, stamps, frames


def _run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(argv))
    assert status in (0, 1, 2), (argv, status, err.getvalue())
    assert "Traceback" not in err.getvalue()
    return status, out.getvalue(), err.getvalue()


def _expected(stamps: list[float]) -> dict[str, bool]:
    last, back, negative = math.nan, False, False
    for t in stamps:
        if not math.isfinite(t):
            continue
        back |= t < last
        negative |= t < 0
        last = t
    return {
        "not a finite number": any(not math.isfinite(t) for t in stamps),
        "time goes backwards": back,
        "negative time stamp": negative,
    }


@pytest.mark.slow
@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(candump_logs())
def test_no_candump_log_breaks_a_log_command(case):
    content, bad, stamps, frames = case
    expected = _expected(stamps)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "fuzz.log"
        log.write_bytes(content)
        status, _, err = _run("dump", str(log))
        if frames == 0:
            assert status == 2 and "no CAN frame could be read" in err
        else:
            assert status == 0
            assert f": {frames} of {frames} frames shown" in err
            for problem, present in expected.items():
                assert (problem in err) == present, (problem, err)
            if bad:
                numbers = ", ".join(map(str, bad[:10]))
                assert f"{len(bad)} line(s) not understood and skipped: {numbers}" in err
            else:
                assert "not understood" not in err
        status, out, _ = _run("metrics", str(log))
        if status == 0 and (expected["not a finite number"] or expected["time goes backwards"]):
            assert "no figures: " in out
        status, out, _ = _run("diff", str(log), str(log))
        assert status == (2 if frames == 0 else 0), out
        status, out, err = _run("replay", str(log), "--out", tmp)
        if expected["time goes backwards"]:
            assert status == 2
