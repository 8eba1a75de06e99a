"""Bounds on work: a run's size is estimated before it starts, and one over its limit is
refused; searches stop at the values' resolution; a sweep says its size and asks past a
threshold; the DBC's frame formats (extended ids, CAN FD) are what the nodes send.

Oracles are hand counts from the DBC's cycle times (``dbc/pump.dbc``: MotorVoltage,
TankLevel, PumpSpeed, EcuStatus, EcuPidTerms1, EcuPidTerms2 every 10 ms, LevelSetpoint every
100 ms) and python-can's own bus filtering, not the code's earlier output.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import pytest

from conftest import DBC, ROOT
from hilbench.cli import main
from hilbench.errors import ConfigError
from hilbench.logs import read_log
from hilbench.margin import MAX_STEPS, PARAMETERS, find_margin
from hilbench.metrics import StepMetrics
from hilbench.scenario import build_nodes, check_scenario, run_scenario
from hilbench.settings import PRESETS, RunConfig, Scenario
from hilbench.sweep import parse_sweep, sweep_size
from nodekit import filter_to_rx_ids

#: Frames a second at the DBC's cycle times (the model's defaults): six messages every
#: 10 ms and the setpoint every 100 ms.
DEFAULT_PER_S = 6 * 100 + 10
#: The paper preset: ECU and sensors every 1 ms (voltage, level, speed), the status frames
#: at their 10 ms cycle time (never faster than the DBC says), the setpoint every 100 ms.
PAPER_PER_S = 3 * 1000 + 3 * 100 + 10


def test_a_runs_size_is_its_schedules_frames_over_its_length():
    s = Scenario(run=RunConfig(duration_s=2.5, step_at_s=0.5))
    assert check_scenario(s).frames == pytest.approx(3.0 * DEFAULT_PER_S)
    paper = Scenario().with_settings([*PRESETS["paper"], ("run.duration_s", 3600.0)])
    size = check_scenario(paper)  # an hour at the paper's 1 ms loop passes the default
    assert size.frames == pytest.approx(3600.5 * PAPER_PER_S)
    assert size.frames < paper.run.max_frames


def test_the_estimate_is_what_the_run_sends(tmp_path):
    s = Scenario(run=RunConfig(duration_s=2.5))
    result = run_scenario(s, tmp_path / "x.log")
    sent = sum(result.frames.values())
    # The estimate leaves out the wait for the ECU's RUN and the instants at both ends.
    assert abs(sent - check_scenario(s).frames) <= 10


def test_a_run_one_frame_over_the_limit_is_refused_before_it_starts(tmp_path):
    over = Scenario(run=RunConfig(duration_s=2.5, max_frames=3 * DEFAULT_PER_S - 1))
    log = tmp_path / "x.log"
    with pytest.raises(ConfigError, match=r"about 1,830 frames .*run\.max_frames = 1,829"):
        run_scenario(over, log)
    assert not log.exists()
    check_scenario(Scenario(run=RunConfig(duration_s=2.5, max_frames=3 * DEFAULT_PER_S)))


def test_huge_gains_run_without_numpy_warnings(tmp_path, capsys):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status = main(["run", "--kp", "1e300", "--duration", "1", "--out", str(tmp_path)])
    assert status == 0
    assert [str(w.message) for w in caught] == []
    out = capsys.readouterr()
    assert out.err == ""
    assert "prediction: none (the loop's response overflows a float" in out.out


# -- searches ------------------------------------------------------------------------------


@dataclass
class _Run:
    bench: StepMetrics


_GOOD = StepMetrics(0.1, 1.0, 1.0, 1.0, 1.0, 0.1, 0.0)
_BAD = StepMetrics(0.1, 3.0, 9.0, 1.0, 1.0, 0.1, 0.0)


def _stand_in(value_of, edge: float, calls: list[float]):
    """A stand-in for the bench (these tests are about the search, not the bench): the
    verdict changes at ``edge``; more than 500 runs is a runaway search."""

    def run(s, log):
        calls.append(value_of(s))
        assert len(calls) < 500, "the search does not stop"
        return _Run(_GOOD if value_of(s) < edge else _BAD)

    return run


BASE = Scenario(name="PID 12/15/3").with_settings(PRESETS["margin"])


def test_a_period_search_finer_than_a_nanosecond_stops_there_and_says_so():
    calls: list[float] = []
    r = find_margin(
        BASE,
        PARAMETERS["period"],
        tolerance=1e-300,
        verify=0,
        run=_stand_in(lambda s: s.ecu.period_s, 0.0123456789, calls),
    )
    # The runs were at whole nanoseconds (the setter rounds): the edge lies between them.
    assert round(r.passes * 1e9) * 1e-9 < 0.0123456789 <= round(r.fails * 1e9) * 1e-9
    assert r.fails - r.passes <= 1e-9
    assert "whole nanoseconds" in r.stopped
    # 1 ms doubled to 16 ms (5 runs), then a bracket of 8 ms halved to 1 ns: about 23.
    assert len(calls) <= 1 + 5 + 24


def test_a_resolution_search_finer_than_a_float_stops_at_float_resolution():
    calls: list[float] = []

    def scale(s):
        return dict(s.dbc.resolutions).get("Level", 1e-6)

    r = find_margin(
        BASE,
        PARAMETERS["resolution"],
        tolerance=1e-300,
        verify=0,
        run=_stand_in(scale, 0.0012345, calls),
    )
    assert r.passes < 0.0012345 <= r.fails
    assert math.nextafter(r.passes, 1) >= r.fails or r.stopped.startswith("the bisection")
    assert r.stopped is not None
    assert len(calls) <= 1 + MAX_STEPS + MAX_STEPS + 1


# -- sweeps --------------------------------------------------------------------------------


def test_a_sweeps_size_counts_every_run():
    data = {
        "base": {"run": {"duration_s": 2.5}},
        "grid": {"ecu.period_s": [0.01, 0.005], "wire.latency_s": [0.0, 0.001, 0.002]},
        "controller": [{"ecu": {"kp": 1.0}}],
    }
    size = sweep_size(parse_sweep(data))
    # 10 ms: the default rate; 5 ms: voltage, level, speed at 200/s, status at 10 ms.
    five_ms = 3 * 200 + 3 * 100 + 10
    assert size.runs == 6
    assert size.frames == pytest.approx(3 * 3.0 * (DEFAULT_PER_S + five_ms))


@pytest.mark.slow
def test_a_big_sweep_without_a_terminal_asks_for_yes(tmp_path):
    # 10,001 runs (one gain swept), each short: past the runs threshold.
    f = tmp_path / "big.toml"
    gains = ", ".join(str(k) for k in range(1, 10_002))
    f.write_text(f'[base]\nrun.duration_s = 0.1\n[grid]\n"ecu.kp" = [{gains}]\n\n[[controller]]\n')
    proc = subprocess.run(
        [sys.executable, "-m", "hilbench", "sweep", str(f), "--out", str(tmp_path / "o")],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "more than 10,000 runs" in lines[0] and "--yes" in lines[0]
    assert "10,001 runs to make" in proc.stdout
    assert not (tmp_path / "o" / "sweep.csv").exists()


# -- Ctrl-C while the command starts -------------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_ctrl_c_while_starting_is_one_line_and_130(tmp_path):
    """SIGINT once the command is importing its libraries (numpy mapped into the process:
    polled, no sleep): one line, exit 130, no traceback. The command imports them itself
    (its parser needs none, tests/test_startup.py), so the command says it, before it has
    written anything."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    maps = Path(f"/proc/{proc.pid}/maps")
    while proc.poll() is None and "numpy" not in maps.read_text():
        pass
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines() == ["hilbench run: interrupted; nothing written"]


@pytest.mark.slow
def test_ctrl_c_the_instant_it_starts_leaves_no_traceback(tmp_path):
    """SIGINT sent as soon as the process exists: before Python handles signals it dies of
    the signal (a shell's 130, nothing said); after, one line and 130."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, -signal.SIGINT), err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 1


# -- the DBC's frame formats ---------------------------------------------------------------


def _extended_dbc(tmp: Path) -> Path:
    """pump.dbc with every message's id extended (bit 31 set, as DBC files say it)."""
    text = DBC.read_text()
    db = cantools.database.load_file(str(DBC))
    for m in db.messages:
        ext = m.frame_id | 0x80000000
        for head in ("BO_", "SG_", "VAL_", "SIG_VALTYPE_"):
            text = text.replace(f"{head} {m.frame_id} ", f"{head} {ext} ")
    path = tmp / "extended.dbc"
    path.write_text(text)
    return path


def test_extended_ids_are_sent_extended_and_the_log_reads_back(tmp_path):
    dbc = _extended_dbc(tmp_path)
    s = Scenario(run=RunConfig(duration_s=1.0)).with_settings([("dbc.file", str(dbc))])
    result = run_scenario(s, tmp_path / "x.log")
    lines = (tmp_path / "x.log").read_text().splitlines()
    assert lines and all(line.split()[2].index("#") == 8 for line in lines)  # 8 hex digits
    log = read_log(tmp_path / "x.log", cantools.database.load_file(str(dbc)))
    assert not log.undecodable
    names = {f.name for f in log.frames() if f.values is not None}
    assert names == {m.name for m in cantools.database.load_file(str(dbc)).messages}
    assert result.ecu["ignored_frames"] == 0 and result.bench.steady_state == pytest.approx(
        1.0, abs=0.02
    )


def test_a_bus_filter_takes_the_extended_id_and_not_the_standard_one(tmp_path):
    dbc = _extended_dbc(tmp_path)
    db = cantools.database.load_file(str(dbc))
    nodes = build_nodes(Scenario().with_settings([("dbc.file", str(dbc))]))
    nodes.truth.close()
    voltage = db.get_message_by_name("MotorVoltage").frame_id
    assert nodes.plant.rx_ids == {(voltage, True)}
    with (
        can.Bus(interface="virtual", channel="bounds-filter") as rx,
        can.Bus(interface="virtual", channel="bounds-filter") as tx,
    ):
        filter_to_rx_ids(nodes.plant, rx)
        tx.send(can.Message(arbitration_id=voltage, is_extended_id=False, data=bytes(8)))
        tx.send(can.Message(arbitration_id=voltage, is_extended_id=True, data=bytes(8)))
        tx.send(can.Message(arbitration_id=voltage | 0x800, is_extended_id=True, data=bytes(8)))
        got = [rx.recv(0.1) for _ in range(2)]
    assert got[0] is not None and got[0].is_extended_id and got[0].arbitration_id == voltage
    assert got[1] is None


def _fd_dbc(tmp: Path) -> Path:
    """pump.dbc on a CAN FD bus, TankLevel a 64-byte CAN FD frame."""
    text = DBC.read_text().replace("BO_ 272 TankLevel: 8", "BO_ 272 TankLevel: 64")
    formats = ",".join(['"StandardCAN"', '"ExtendedCAN"', *['"reserved"'] * 12])
    text = text.replace(
        'BA_DEF_  "BusType" STRING ;',
        'BA_DEF_  "BusType" STRING ;\nBA_DEF_ BO_  "VFrameFormat" ENUM  '
        f'{formats},"StandardCAN_FD","ExtendedCAN_FD";',
    )
    text = text.replace(
        'BA_DEF_DEF_  "BusType" "CAN";',
        'BA_DEF_DEF_  "BusType" "CAN";\nBA_DEF_DEF_  "VFrameFormat" "StandardCAN";',
    )
    text = text.replace(
        'BA_ "BusType" "CAN";', 'BA_ "BusType" "CAN FD";\nBA_ "VFrameFormat" BO_ 272 14;'
    )
    path = tmp / "fd.dbc"
    path.write_text(text)
    return path


def test_a_can_fd_message_is_sent_as_can_fd_and_others_stay_classic(tmp_path):
    nodes = build_nodes(Scenario().with_settings([("dbc.file", str(_fd_dbc(tmp_path)))]))
    nodes.truth.close()
    frames = {m.arbitration_id: m for m in nodes.plant.step(0.0, [])}
    level, speed = frames[0x110], frames[0x120]
    assert level.is_fd and len(level.data) == 64
    assert not speed.is_fd and len(speed.data) == 8
    # The classic wire model cannot time it: refused before the run, not a traceback.
    wired = Scenario().with_settings(
        [("dbc.file", str(tmp_path / "fd.dbc")), ("wire.bitrate", 500000)]
    )
    with pytest.raises(ConfigError, match="wire.bitrate: .*TankLevel is CAN FD"):
        check_scenario(wired)
