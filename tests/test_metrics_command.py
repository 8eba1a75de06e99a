"""``hilbench metrics LOG`` through the CLI (``hilbench.cli.main``).

Two oracles: the bench's own run JSON (its ``bus`` figures come from the level frames the
run recorded, the same log ``metrics`` reads; they must agree to rounding, in every log
format python-can writes), and logs built here from a first-order response whose figures
are known in closed form (rise ``tau ln 9``, 2 % settling ``tau ln 50``, no overshoot), with
frame counts, rates, counter gaps and CRC errors put in by hand.
"""

from __future__ import annotations

import json
import math

import can
import pytest

from conftest import run_json, sender_frame
from hilbench.cli import main

TAU = 0.2  # s


def _metrics(capsys, *args):
    status = main(["metrics", *map(str, args)])
    out = capsys.readouterr()
    return status, out.out, out.err


def _json(capsys, *args):
    status, out, err = _metrics(capsys, *args, "--json")
    assert status == 0, err
    return json.loads(out)


def _run(tmp_path, name, *args):
    out = tmp_path / name
    assert main(["run", "--duration", "2.5", "--out", str(out), *args]) == 0
    return run_json(out / "run.json"), out / "virtual.log"


def _close(got, want, abs_tol):
    assert set(got) == set(want)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, abs=abs_tol), key


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["--ecu-period", "0.001", "--ecu-phase", "0"],  # the paper preset's 1 ms
        [],  # 10 ms
        ["--kp", "20", "--ki", "5", "--kd", "0", "--step", "0.5", "--step-from", "0.2"],
    ],
)
def test_agrees_with_the_runs_own_json(tmp_path, capsys, args):
    row, log = _run(tmp_path, "r", *args)
    capsys.readouterr()
    got = _json(capsys, log)
    _close(got["metrics"], row["bus"], 1e-9)
    assert got["step"]["time_s"] == pytest.approx(row["step_time_s"], abs=1e-9)
    counts = {i["name"]: i["frames"] for i in got["ids"]}
    assert counts == row["frames"]


@pytest.mark.slow
def test_with_a_wire_the_step_is_when_the_frame_arrived_and_step_at_gives_the_json(
    tmp_path, capsys
):
    """The recorder stamps a frame when the wire delivers it; the run measures from when the
    tester sent the step. ``--step-at STEP_TIME_S`` measures from there too."""
    row, log = _run(tmp_path, "w", "--bitrate", "500k", "--latency", "0.002")
    capsys.readouterr()
    got = _json(capsys, log, "--step-at", row["step_time_s"])
    _close(got["metrics"], row["bus"], 1e-9)
    plain = _json(capsys, log)
    arrived = plain["step"]["time_s"]
    assert arrived > row["step_time_s"] + 0.002  # latency plus the frame's time on the wire
    # Measured from later, the same crossings come that much sooner.
    assert plain["metrics"]["settling_time_s"] == pytest.approx(
        row["bus"]["settling_time_s"] - (arrived - row["step_time_s"]), abs=1e-9
    )
    assert plain["metrics"]["rise_time_s"] == pytest.approx(row["bus"]["rise_time_s"], abs=1e-9)


def test_with_jitter_the_agreement_is_the_logs_microsecond(tmp_path, capsys):
    row, log = _run(tmp_path, "j", "--bitrate", "500k", "--jitter", "0.001", "--seed", "3")
    capsys.readouterr()
    got = _json(capsys, log, "--step-at", row["step_time_s"])
    _close(got["metrics"], row["bus"], 2e-6)


@pytest.mark.parametrize("suffix", ["asc", "blf", "csv", "trc"])
def test_other_formats_agree(tmp_path, capsys, suffix):
    """The run's frames written by python-can's own writers: the same figures."""
    row, log = _run(tmp_path, "f")
    other = tmp_path / f"run.{suffix}"
    with can.LogReader(str(log)) as reader, can.Logger(str(other)) as writer:
        for msg in reader:
            writer.on_message_received(msg)
    capsys.readouterr()
    got = _json(capsys, other)
    _close(got["metrics"], row["bus"], 1e-9)


def _first_order_log(path, *, drop=(), bad_crc=(), repeat=(), speed=False):
    """Setpoint 0 until 1.0 s, then 1 m (every 100 ms, as the tester sends it); the level
    every 10 ms from 0 to 4 s, 1 - exp(-(t - 1)/TAU) after the step (0 before), with the
    Counter running; ``drop``: level samples left out, ``bad_crc``: sent with a wrong CRC,
    ``repeat``: sent twice."""
    frames = []
    for k in range(41):
        t = 0.1 * k
        frames.append(
            sender_frame("LevelSetpoint", t, Setpoint=1.0 if t >= 1.0 - 1e-9 else 0.0, Mode=1)
        )
    for k in range(401):
        t = 0.01 * k
        h = 0.0 if t <= 1.0 + 1e-9 else 1.0 - math.exp(-(t - 1.0) / TAU)
        if k in drop:
            continue
        msg = sender_frame("TankLevel", t, Level=round(h, 6), Counter=k % 16)
        if k in bad_crc:
            msg.data[0] ^= 0x5A
        frames.append(msg)
        if k in repeat:
            frames.append(sender_frame("TankLevel", t + 0.001, Level=round(h, 6), Counter=k % 16))
        if speed:
            frames.append(sender_frame("PumpSpeed", t, Speed=round(2 * h, 5), Counter=k % 16))
    frames.sort(key=lambda m: m.timestamp)
    with can.CanutilsLogWriter(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return path


def test_first_order_response_closed_form(tmp_path, capsys):
    log = _first_order_log(tmp_path / "fo.log", speed=True)
    got = _json(capsys, log)
    assert got["step"] == {"time_s": 1.0, "before": 0.0, "after": 1.0, "source": "setpoint"}
    m = got["metrics"]
    # Linear interpolation between 10 ms samples of a curve whose curvature is 1/TAU^2.
    assert m["rise_time_s"] == pytest.approx(TAU * math.log(9), abs=2e-4)
    assert m["settling_time_s"] == pytest.approx(TAU * math.log(50), abs=2e-4)
    assert m["overshoot_pct"] == 0
    assert m["steady_state"] == pytest.approx(1 - math.exp(-3 / TAU), abs=1e-6)
    assert got["meets_criteria"] is True
    speed = _json(capsys, log, "--signal", "PumpSpeed.Speed")
    assert speed["signal"] == "PumpSpeed.Speed" and speed["unit"] == "rad/s"
    assert speed["metrics"]["rise_time_s"] == pytest.approx(TAU * math.log(9), abs=2e-4)
    assert speed["metrics"]["steady_state"] == pytest.approx(2 * (1 - math.exp(-15)), abs=1e-5)
    # --step-at: from the time given, the setpoint around it for the target.
    late = _json(capsys, log, "--step-at", "1.5")
    assert late["step"] == {"time_s": 1.5, "before": 1.0, "after": 1.0, "source": "--step-at"}


def test_counts_rates_gaps_and_crc_errors(tmp_path, capsys):
    """Hand counts: 401 level slots, 3 dropped (one gap of 2 at 100-101, one of 1 at 250),
    2 with a bad CRC (after which the next good frame is a gap), 1 sent twice (a repeat)."""
    log = _first_order_log(
        tmp_path / "bad.log", drop=(100, 101, 250), bad_crc=(300, 310), repeat=(200,)
    )
    got = _json(capsys, log)
    ids = {i["name"]: i for i in got["ids"]}
    assert ids["TankLevel"]["frames"] == 401 - 3 + 1
    assert ids["LevelSetpoint"]["frames"] == 41
    assert ids["LevelSetpoint"]["rate_hz"] == pytest.approx(10.0)
    assert ids["LevelSetpoint"]["median_interval_s"] == pytest.approx(0.1)
    assert ids["TankLevel"]["median_interval_s"] == pytest.approx(0.01)
    e2e = got["e2e"]["TankLevel"]
    assert e2e["frames"] == 399
    assert (e2e["counter_gaps"], e2e["repeats"], e2e["crc_errors"]) == (4, 1, 2)
    assert "id 110 (TankLevel): 2 frame(s) not decoded: wrong E2E CRC" in got["problems"]
    status, out, _ = _metrics(capsys, log)
    assert status == 0
    e2e_line = next(
        line for line in out.splitlines() if "counter gaps" in line and "TankLevel" in line
    )
    assert e2e_line.split() == [
        "TankLevel",
        "399",
        "frames",
        "counter",
        "gaps",
        "4",
        "repeats",
        "1",
        "CRC",
        "errors",
        "2",
    ]
    assert "paper's criteria: met" in out
    assert "id 110 (TankLevel): 2 frame(s) not decoded: wrong E2E CRC" in out


def test_text_report_reuses_the_runs_lines(tmp_path, capsys):
    _, log = _run(tmp_path, "t")
    run_out = capsys.readouterr().out
    status, out, _ = _metrics(capsys, log)
    assert status == 0
    bus_line = next(line for line in run_out.splitlines() if "bus level" in line)
    assert bus_line in out.splitlines()
    assert "problems: none" in out


def _one_line_error(capsys, *args):
    status, out, err = _metrics(capsys, *args)
    assert status == 2, (out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_no_setpoint_step(tmp_path, capsys):
    path = tmp_path / "flat.log"
    with can.CanutilsLogWriter(path) as w:
        for k in range(5):
            w.on_message_received(sender_frame("LevelSetpoint", 0.1 * k, Setpoint=0.3))
            w.on_message_received(sender_frame("TankLevel", 0.1 * k, Level=0.3, Counter=k))
    err = _one_line_error(capsys, path)
    assert str(path) in err and "no step on the setpoint" in err and "in all 5 frames" in err
    assert "--step-at" in err


def test_a_log_of_another_dbc(tmp_path, capsys):
    path = tmp_path / "other.log"
    with can.CanutilsLogWriter(path) as w:
        for k in range(6):
            w.on_message_received(
                can.Message(
                    timestamp=0.1 * k,
                    arbitration_id=0x7E0 + k % 2,
                    is_extended_id=False,
                    data=b"\x02\x01\x0c",
                )
            )
    err = _one_line_error(capsys, path)
    assert (
        f"{path}: no TankLevel frames: is it a log of this bench's DBC (pump.dbc)? "
        "6 frames of 2 ids the DBC does not know"
    ) in err


@pytest.mark.parametrize(
    "signal, culprit",
    [("Level", "MESSAGE.SIGNAL"), ("Tank.Level", "'Tank'"), ("TankLevel.Height", "'Height'")],
)
def test_bad_signal(tmp_path, capsys, signal, culprit):
    log = _first_order_log(tmp_path / "fo.log")
    err = _one_line_error(capsys, log, "--signal", signal)
    assert "--signal" in err and culprit in err


def _restamp(path, change):
    """Rewrite each line's time stamp with ``change(t, line) -> text``; the 1-based number
    of every line it changed."""
    lines, changed = path.read_text().split("\n"), []
    for n, line in enumerate(lines, 1):
        if line:
            t = float(line[1 : line.index(")")])
            text = change(t, line)
            if text != f"{t:.6f}":
                changed.append(n)
            lines[n - 1] = f"({text}){line[line.index(')') + 1 :]}"
    path.write_text("\n".join(lines))
    return changed


@pytest.mark.parametrize("bad", ["backwards", "nan", "inf"])
def test_no_figures_across_time_that_goes_backwards_or_is_not_a_number(tmp_path, capsys, bad):
    """The first-order log going back 0.7 s at t = 1.3 s (0.3 s into the rise), or the
    level frame at 1.5 s stamped NaN or inf: sorted or dropped, the samples still give
    figures, with "problems: none" (for the jump back: 0.7 s of level samples from after
    1.3 s put among those of 0.6 to 1.0 s). They are refused, the reason names the line,
    the problems list it; status 0, as for any problem of a log."""
    log = _first_order_log(tmp_path / "fo.log")
    if bad == "backwards":
        changed = _restamp(log, lambda t, _: f"{t - 0.7 if t >= 1.3 - 1e-9 else t:.6f}")
        why = "its time stamps go backwards"
    else:
        changed = _restamp(
            log, lambda t, line: bad if abs(t - 1.5) < 1e-9 and " 110#" in line else f"{t:.6f}"
        )
        assert len(changed) == 1
        why = "a time stamp is not a finite number"
    line = changed[0]
    got = _json(capsys, log)
    assert got["metrics"] is None and got["all_metrics"] is None
    assert got["meets_criteria"] is None and got["criteria"] is None
    assert got["refused"].startswith(f"no figures: {why} (line {line}: ")
    assert any(f"line {line}" in p for p in got["problems"]), got["problems"]
    status, out, _ = _metrics(capsys, log)
    assert status == 0
    assert f"  bus level    no figures: {why} (line {line}: " in out
    assert "paper's criteria: not checked (no figures)" in out
    assert "problems: none" not in out and "rise" not in out
