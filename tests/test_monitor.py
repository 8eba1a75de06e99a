"""``hilbench monitor``: the model's figures from real frames, the reader's accounting, the
command in a script, and the live view in a terminal (tmux) while a log is replayed.

Oracles: frames encoded by cantools (``conftest.sender_frame``) with hand-computed counts,
rates and bus load (``55 + 10 n`` bits per classic frame with an 11-bit id, worst-case
stuffing), ``step_metrics`` on the series ``hilbench metrics`` reads from the same log, and
the run's own JSON."""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time

import can
import can.interfaces.virtual
import numpy as np
import pytest

from conftest import IN_VM, ROOT, Commander, run_json, sender_frame
from hilbench.cli import main
from hilbench.dbc import load_dbc
from hilbench.logmetrics import log_metrics
from hilbench.logs import read_log
from hilbench.metrics import last_per_instant, step_metrics
from hilbench.monitor import BusReader, MonitorModel, render, summary_line
from nodekit import open_bus

DB = load_dbc()


def _frames_of(model, frames):
    for f in frames:
        model.add(f)
    return model


# -- the model, on frames built here ---------------------------------------------------------


def test_state_mode_and_fault_bits_by_name():
    model = _frames_of(
        MonitorModel(DB),
        [
            sender_frame("EcuStatus", 0.0, State=1, Mode=1),
            sender_frame(
                "EcuStatus", 0.01, State=3, Mode=1, FaultHighHigh=1, ResetNeeded=1, RxErrorCount=4
            ),
        ],
    )
    v = model.view(0.01)
    assert v.state == "FAILSAFE" and v.mode == "AUTO"  # the DBC's choices 3 and 1
    # high-high is one of firmware_sim's latched faults (only a RESET frame clears it)
    assert v.faults == ["FaultHighHigh (latched)", "ResetNeeded"]
    assert v.rx_error_count == 4


def test_rates_and_bus_load_over_the_last_second():
    # 100 TankLevel frames 10 ms apart (t = 0.00 .. 0.99) and 10 LevelSetpoint frames
    # 100 ms apart: 8-byte frames of 135 bits each (55 + 10 x 8).
    cmd = Commander()
    frames = [sender_frame("TankLevel", k / 100, Counter=k % 16, Level=0.5) for k in range(100)]
    frames += [cmd.frame(k / 10, Setpoint=1.0, Mode=1) for k in range(10)]
    frames.sort(key=lambda m: m.timestamp)
    model = _frames_of(MonitorModel(DB, bitrate=250_000), frames)
    v = model.view(0.995)  # the window (-0.005, 0.995]: every frame
    rows = {m.name: m for m in v.messages}
    assert rows["TankLevel"].rate_hz == 100 and rows["LevelSetpoint"].rate_hz == 10
    assert v.bits_per_s == 110 * 135
    assert v.load == pytest.approx(110 * 135 / 250_000)
    assert v.level_m == 0.5 and v.setpoint_m == 1.0
    assert all(m.e2e_errors == 0 and m.not_decoded == 0 for m in v.messages)
    # half a second later only the frames of (0.495, 1.495] count: 50 levels, 5 setpoints
    later = model.view(1.495)
    rows = {m.name: m for m in later.messages}
    assert rows["TankLevel"].rate_hz == 50 and rows["LevelSetpoint"].rate_hz == 5
    assert rows["TankLevel"].frames == 100  # the totals stay
    assert later.bits_per_s == 55 * 135


def test_e2e_errors_and_bus_faults_are_counted_never_raised():
    good = [sender_frame("TankLevel", k / 100, Counter=k, Level=0.1) for k in range(3)]
    gap = sender_frame("TankLevel", 0.03, Counter=5, Level=0.1)  # counters 3, 4 lost
    repeat = sender_frame("TankLevel", 0.04, Counter=5, Level=0.1)
    bad_crc = sender_frame("TankLevel", 0.05, Counter=6, Level=0.1)
    bad_crc.data[0] ^= 0xFF
    short = can.Message(timestamp=0.06, arbitration_id=0x110, is_extended_id=False, data=b"\x01")
    unknown = can.Message(timestamp=0.07, arbitration_id=0x7AB, is_extended_id=False, data=b"")
    error = can.Message(timestamp=0.08, is_error_frame=True)
    remote = can.Message(timestamp=0.09, arbitration_id=0x110, is_remote_frame=True)
    back = sender_frame("PumpSpeed", 0.0, Counter=0, Speed=1.0)  # before the frames above
    model = _frames_of(
        MonitorModel(DB), [*good, gap, repeat, bad_crc, short, unknown, error, remote, back]
    )
    v = model.view(0.1)
    level = next(m for m in v.messages if m.name == "TankLevel")
    assert (level.counter_gaps, level.repeats, level.crc_errors) == (1, 1, 1)
    assert level.frames == 7 and level.not_decoded == 2  # the CRC error and the short one
    stranger = next(m for m in v.messages if m.name is None)
    assert (stranger.id, stranger.frames) == ("7AB", 1)
    assert v.bus_faults == {
        "unknown ids": 1,
        "not decoded": 2,
        "error frames": 1,
        "remote frames": 1,
        "stamps back": 1,
    }
    assert v.speed_rad_s is None  # the frame whose stamp went back is not used
    text = summary_line(v)
    assert "E2E errors 3" in text and "bus faults 6" in text


def test_the_step_so_far_against_the_setpoint_and_the_last_level():
    # A ramp to the setpoint 1.0: level k/10 at t = k/10 s (k = 0..10), then 1.05 at 1.1 s.
    # Against the setpoint: 10 % at 0.1 s, 90 % at 0.9 s (rise 0.8 s), overshoot 5 %, not
    # settled (1.05 is outside 2 % of 1.0). Against the last level (1.05): 10 % (0.105) at
    # 0.105 s and 90 % (0.945) at 0.945 s on the ramp: rise 0.84 s, no overshoot.
    cmd = Commander()
    frames = [cmd.frame(-0.1, Setpoint=0.0, Mode=1), cmd.frame(0.0, Setpoint=1.0, Mode=1)]
    for k in range(11):
        frames.append(sender_frame("TankLevel", k / 10, Counter=k % 16, Level=k / 10))
    frames.append(sender_frame("TankLevel", 1.1, Counter=11, Level=1.05))
    model = _frames_of(MonitorModel(DB), frames)
    step = model.view(1.1).step
    assert step is not None and (step.time_s, step.before, step.after) == (0.0, 0.0, 1.0)
    assert step.after_first_s == pytest.approx(0.1)
    a, b = step.to_setpoint, step.to_last
    assert a.rise_time_s == pytest.approx(0.8)
    assert a.overshoot_pct == pytest.approx(5.0)
    assert math.isnan(a.settling_time_s) and not step.settled
    assert b.rise_time_s == pytest.approx(0.84)
    assert b.overshoot_pct == 0.0 and b.steady_state == 1.05
    # back inside the band: settled, the settling time where it entered it (interpolated)
    model.add(sender_frame("TankLevel", 1.2, Counter=12, Level=1.01))
    step = model.view(1.2).step
    assert step.settled
    # |y - 1| - 0.02 goes from 0.03 (1.1 s) to -0.01 (1.2 s): zero at 1.175 s
    assert step.to_setpoint.settling_time_s == pytest.approx(1.175)


def test_the_dashboard_shows_names_and_figures():
    from rich.console import Console

    cmd = Commander()
    frames = [cmd.frame(0.0, Setpoint=0.0, Mode=1), cmd.frame(0.1, Setpoint=1.0, Mode=1)]
    frames += [sender_frame("TankLevel", 0.1 + k / 10, Counter=k, Level=k / 5) for k in range(6)]
    frames.append(sender_frame("EcuStatus", 0.7, State=2, Mode=1, FaultSetpointTimeout=1))
    model = _frames_of(MonitorModel(DB), frames)
    console = Console(width=110, height=34, record=True, file=io.StringIO())
    console.print(render(model.view(0.7), bus="virtual:x", width=110, height=34))
    text = console.export_text()
    assert "DEGRADED" in text and "FaultSetpointTimeout" in text
    assert "step at +0.100 s: 0 -> 1 m" in text
    assert "LevelSetpoint" in text and "TankLevel" in text
    assert re.search(r"level\s+1\.000 m", text)


# -- the reader ------------------------------------------------------------------------------


def test_a_reader_that_falls_behind_drops_and_counts_never_blocks():
    """Received = decoded + dropped: the decoder is held (the model's lock taken here) while
    20 frames arrive with room for 5 in the queue."""
    channel = "monitor-drops"
    model = MonitorModel(DB)
    with (
        can.Bus(interface="virtual", channel=channel) as sender,
        can.Bus(interface="virtual", channel=channel) as bus,
    ):
        reader = BusReader(bus, model, backlog=5)
        with reader.lock:
            reader.start()
            for k in range(20):
                sender.send(sender_frame("TankLevel", 0.0, Counter=k % 16, Level=0.1))
            deadline = time.monotonic() + 30
            while reader.received < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
        assert reader.received == 20
        while model.frames + reader.dropped < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        reader.close()
    assert model.frames + reader.dropped == 20
    assert 20 - 5 - 1 - 1 <= reader.dropped <= 20 - 5  # one held by the decoder, one racing
    assert reader.view().bus_faults["dropped"] == reader.dropped


# -- on a real run's log ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A bench run in virtual time (PID 12/15/3, 10 ms): its JSON row and its log."""
    out = tmp_path_factory.mktemp("monitor-run")
    argv = ["run", "--duration", "3", "--step-at", "0.5", "--out", str(out)]
    assert main(argv) == 0
    row = run_json(out / "run.json")
    return row, out / row["log"]


@pytest.mark.slow
def test_the_model_on_a_run_log_gives_the_runs_figures(run_log):
    row, log = run_log
    frames = list(can.LogReader(str(log)))
    model = _frames_of(MonitorModel(DB), frames)
    v = model.view(frames[-1].timestamp)
    step = v.step
    assert step is not None and step.time_s == row["step_time_s"] == 0.5
    # the oracle: step_metrics on the level series hilbench metrics reads from the log
    decoded = read_log(log, DB)
    t, y = last_per_instant(*decoded.series("TankLevel", "Level"))
    oracle = step_metrics(t, y, t_step=0.5)
    assert step.to_last.to_dict() == oracle.to_dict()
    assert log_metrics(decoded, DB).metrics.to_dict() == oracle.to_dict()
    for key, value in row["bus"].items():  # and the run's own bus figures
        assert getattr(step.to_last, key) == pytest.approx(value, abs=1e-12), key
    # against the setpoint: the same function with the target as the final value
    target = step_metrics(t, y, t_step=0.5, y_final=1.0)
    assert step.to_setpoint.to_dict() == target.to_dict()
    # frames per message as counted in the file, and no error on a clean run
    counts = {}
    for f in frames:
        counts[f.arbitration_id] = counts.get(f.arbitration_id, 0) + 1
    assert {int(m.id, 16): m.frames for m in v.messages} == counts
    assert v.frames == len(frames)
    assert all(m.e2e_errors == 0 and m.not_decoded == 0 for m in v.messages)
    assert v.state == "RUN" and v.faults == []
    # the last second at 10 ms: 100 frames of each of the six cyclic messages, 10 setpoints
    assert {m.name: m.rate_hz for m in v.messages} == {
        "MotorVoltage": 100,
        "TankLevel": 100,
        "PumpSpeed": 100,
        "LevelSetpoint": 10,
        "EcuStatus": 100,
        "EcuPidTerms1": 100,
        "EcuPidTerms2": 100,
    }
    assert v.bits_per_s == 610 * 135
    assert v.level_m == pytest.approx(float(y[-1]))


@pytest.mark.slow
def test_monitor_command_in_a_script_until_the_bus_is_idle(tmp_path, capsys):
    """``hilbench monitor --until-idle`` in this process (stdout is no terminal: nothing is
    drawn) while a thread plays frames onto the same virtual channel (idle 3 s: time for
    that thread to start on a loaded host, or the monitor would end before any frame)."""
    channel = "monitor-cli"
    cmd = Commander()
    frames = [cmd.frame(0.0, Setpoint=0.0, Mode=1), cmd.frame(0.05, Setpoint=0.4, Mode=1)]
    frames += [
        sender_frame("TankLevel", 0.1 + k / 100, Counter=k % 16, Level=min(0.4, k / 100))
        for k in range(60)
    ]
    frames.append(sender_frame("EcuStatus", 0.7, State=1, Mode=1))

    def play():
        with can.Bus(interface="virtual", channel=channel) as bus:
            deadline = time.monotonic() + 30
            while len(can.interfaces.virtual.channels.get(channel, [])) < 2:
                if time.monotonic() > deadline:
                    return
                time.sleep(0.01)
            for f in frames:
                bus.send(f)

    player = threading.Thread(target=play, daemon=True)
    player.start()
    out = tmp_path / "m.json"
    status = main(
        ["monitor", "--bus", f"virtual:{channel}", "--until-idle", "3", "--json", str(out)]
    )
    player.join(timeout=30)
    assert status == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"hilbench monitor: {len(frames)} frames, state RUN, level 0.400 m")
    data = json.loads(out.read_text())
    assert data["frames"] == len(frames) and data["state"] == "RUN"
    assert data["step"]["before"] == 0.0 and data["step"]["after"] == 0.4
    assert data["bus_faults"]["dropped"] == 0


# -- the live view in a terminal -------------------------------------------------------------


def _need_tmux():
    if shutil.which("tmux") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI: tmux is missing, so the monitor's terminal test cannot run")
        pytest.skip("tmux is not installed (apt-get install tmux)")


class _Tmux:
    """A tmux server of its own (``-L``), one detached session of a set size."""

    def __init__(self, name, tmp_path):
        self.base = ["tmux", "-u", "-L", name, "-f", os.devnull]
        self.tmp = tmp_path

    def __call__(self, *args, check=True):
        return subprocess.run(
            [*self.base, *args], capture_output=True, text=True, check=check, timeout=30
        )

    def pane(self):
        return self("capture-pane", "-p", "-t", "mon").stdout

    def wait_for(self, what, timeout_s):
        deadline = time.monotonic() + timeout_s
        while True:
            text = self.pane()
            if what(text):
                return text
            if time.monotonic() > deadline:
                size = self("display", "-p", "-t", "mon", "#{window_width}x#{window_height}")
                raise AssertionError(f"the pane ({size.stdout.strip()}) never showed it:\n{text}")
            time.sleep(0.2)


def _figure(text, label):
    """The two figures of one row of the step panel (to setpoint, to last level)."""
    m = re.search(rf"{label}\s+(\S+)(?: [s%])?\s+(\S+)", text)
    assert m, (label, text)
    return m.group(1), m.group(2)


@pytest.mark.slow
def test_monitor_in_a_terminal_while_a_log_is_replayed(run_log, shared_bus, tmp_path):
    """The bench's log replayed onto a bus that processes share (python-can's player on the
    remote bus, can-utils' canplayer on vcan0) while ``hilbench monitor`` runs in a tmux
    pane: the pane shows the ECU's state, the level and the step's figures, and ``q`` quits.

    Two oracles. The run's JSON: the level and the overshoot, exactly (the level's values
    are the log's whatever the replay's timing). And, for the times, this test receives the
    replay too, on its own bus: the remote server and vcan stamp a frame once for every
    receiver, so ``step_metrics`` on what it received is what the monitor must show, to the
    digit. (The times themselves follow the player's timing on a loaded host, 21 ms off the
    run's beside five other test suites: no timed assertion on them.)"""
    _need_tmux()
    row, log = run_log
    vcan = shared_bus.startswith("socketcan:")
    if vcan and shutil.which("canplayer") is None:
        pytest.skip("can-utils not installed")
    if IN_VM:
        # The VM's one emulated CPU runs two Python receivers (the monitor, this test) and
        # canplayer: at the 10 ms loop's 610 frames/s each received about a quarter (the
        # kernel dropped the rest), at a 50 ms loop (130 frames/s) they keep up.
        out_dir = tmp_path / "run50"
        argv = ["run", "--duration", "3", "--step-at", "0.5", "--out", str(out_dir)]
        assert main([*argv, "--ecu-period", "0.05", "--sensor-period", "0.05"]) == 0
        row = run_json(out_dir / "run.json")
        log = out_dir / row["log"]
    tmux = _Tmux(f"hilbench-monitor-{os.getpid()}", tmp_path)
    rc, out = tmp_path / "rc", tmp_path / "monitor.json"
    # the VM's emulated CPU renders a screen in about half a second: fewer redraws there
    refresh = 2 if IN_VM else 10
    monitor = (
        f"{sys.executable} -m hilbench monitor --bus {shared_bus} --refresh {refresh} "
        f"--json {out}; "
        f"echo $? > {rc}; sleep 60"
    )
    env = {"PYTHONPATH": str(ROOT)}
    tmux(
        "new-session", "-d", "-s", "mon", "-x", "120", "-y", "40", "-c", str(ROOT),
        *(a for k, v in env.items() for a in ("-e", f"{k}={v}")), monitor,
    )  # fmt: skip
    total = sum(1 for line in log.read_text().splitlines() if line.startswith("("))
    received = []
    try:
        tmux.wait_for(lambda t: "q quits" in t and " 0 frames" in t, 120)
        with open_bus(shared_bus) as bus:

            def receive():
                deadline = time.monotonic() + 300
                while len(received) < total and time.monotonic() < deadline:
                    msg = bus.recv(timeout=0.5)
                    if msg is not None:
                        received.append(msg)

            receiver = threading.Thread(target=receive, daemon=True)
            receiver.start()
            if vcan:
                player = ["canplayer", "-I", str(log)]
            else:
                interface, channel = shared_bus.split(":", 1)
                player = [sys.executable, "-m", "can.player", "-i", interface, "-c", channel]
                player.append(str(log))
            subprocess.run(player, check=True, timeout=300, capture_output=True)
            receiver.join(timeout=300)
        assert len(received) == total
        # every frame read (the header) and decoded (no backlog): then the figures are final
        text = tmux.wait_for(
            lambda t: f" {total} frames" in t and re.search(r"backlog 0\b", t) is not None, 60
        )
        assert re.search(r"state\s+RUN", text), text
        bus_figures = row["bus"]
        assert re.search(rf"level\s+{bus_figures['steady_state']:.3f} m", text), text
        t, y, t_step = _seen_step(received)
        # the step 0.5 s after the first frame, as the replay's timing placed it
        assert f"step at +{t_step - received[0].timestamp:.3f} s: 0 -> 1 m" in text, text
        rise, overshoot, settling = (
            _figure(text, label) for label in ("rise time", "overshoot", "settling")
        )
        for column, final in ((0, 1.0), (1, None)):
            m = step_metrics(t, y, t_step=t_step, y_final=final)
            assert rise[column] == f"{m.rise_time_s:.3f}", text
            assert settling[column] == f"{m.settling_time_s:.3f}", text
            assert overshoot[column] == f"{m.overshoot_pct:.2f}", text
        assert overshoot[1] == f"{bus_figures['overshoot_pct']:.2f}", text
        assert re.search(r"settled\s+yes", text), text
        assert not rc.exists()
        tmux("send-keys", "-t", "mon", "q")
        deadline = time.monotonic() + 30
        while not rc.exists() or not rc.read_text().strip():
            assert time.monotonic() < deadline, tmux.pane()
            time.sleep(0.1)
        assert rc.read_text().strip() == "0"
        data = json.loads(out.read_text())
        assert data["frames"] == total and data["state"] == "RUN"
        assert data["step"]["to_last"]["overshoot_pct"] == pytest.approx(
            bus_figures["overshoot_pct"], abs=1e-9
        )
        assert data["step"]["settled"] is True
        assert "Traceback" not in tmux.pane()
    finally:
        tmux("kill-server", check=False)


def _seen_step(frames):
    """``(t, y)`` and the step time of the level in received frames, decoded by cantools:
    the step is the first LevelSetpoint frame whose Setpoint changes."""
    setpoint = DB.get_message_by_name("LevelSetpoint")
    level = DB.get_message_by_name("TankLevel")
    step, before, t, y = None, None, [], []
    for f in frames:
        if f.arbitration_id == setpoint.frame_id:
            value = setpoint.decode(f.data)["Setpoint"]
            if step is None and before is not None and value != before:
                step = f.timestamp
            before = value
        elif f.arbitration_id == level.frame_id and step is not None:
            t.append(f.timestamp)
            y.append(level.decode(f.data)["Level"])
    assert step is not None
    return (*last_per_instant(np.array(t), np.array(y)), step)


@pytest.mark.slow
def test_ctrl_c_quits_the_live_view_cleanly(tmp_path):
    """Ctrl-C in the terminal: the screen is left, the summary line printed, status 0,
    no traceback (a bus with no frames on it: python-can's virtual bus of its own)."""
    _need_tmux()
    tmux = _Tmux(f"hilbench-monitor-c-{os.getpid()}", tmp_path)
    rc = tmp_path / "rc"
    monitor = f"{sys.executable} -m hilbench monitor --bus virtual:alone; echo $? > {rc}; sleep 60"
    tmux("new-session", "-d", "-s", "mon", "-x", "120", "-y", "40", "-c", str(ROOT), monitor)
    try:
        tmux.wait_for(lambda t: "q quits" in t, 120)
        tmux("send-keys", "-t", "mon", "C-c")
        deadline = time.monotonic() + 30
        while not rc.exists() or not rc.read_text().strip():
            assert time.monotonic() < deadline, tmux.pane()
            time.sleep(0.1)
        assert rc.read_text().strip() == "0"
        text = tmux.pane()
        assert "hilbench monitor: 0 frames, state -" in text and "(Ctrl-C)" in text, text
        assert "Traceback" not in text, text
    finally:
        tmux("kill-server", check=False)
