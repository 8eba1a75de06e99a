"""Safe by default where a real bus is involved, and supervised node processes.

The oracle for the defaults is what the README and ``hilbench scenario --fields`` promise,
written here as numbers: a 24 V pump driven one way (0..24 V), a 3 m tank, high-high at
1.9 m. The behaviour is checked from the ECU's own frames in the log: the voltage it
commands and the state and fault bits it reports.

The supervision tests start real processes on python-can-remote's bus (the kernel here has
no vcan) and wait for events with generous deadlines (a loaded 2-core host), never for a
fixed time: a node's frames on the bus, a pid that is gone, a process that exited.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import pump_dbc
from firmware_sim import __main__ as ecu_main
from hilbench.cli import main
from hilbench.logs import read_log
from hilbench.realtime import safe_scenario
from hilbench.scenario import Scenario, run_scenario, scenario_database
from hilbench.settings import PRESETS
from nodekit import open_bus

#: The documented defaults (README, *Safe defaults*): the independent oracle.
LIMITS_V = (0.0, 24.0)
TANK_M = 3.0
HIGH_HIGH_M = 1.9
FAILSAFE = 3  #: EcuStatus.State
#: How long processes may take to come up or go away on a loaded host (interpreter, numpy).
DEADLINE_S = 90.0
MOTOR_VOLTAGE, ECU_STATUS, TANK_LEVEL = 0x100, 0x300, 0x110


@pytest.fixture(autouse=True)
def secoc_key(monkeypatch):
    """The ECU process needs a key: here the environment's, which the node processes these
    tests start inherit (runs the harness starts make their own)."""
    monkeypatch.setenv("HILBENCH_SECOC_KEY", "5a" * 16)


def _process_ecu(*argv: str):
    """The ECU config ``python -m firmware_sim ARGV`` builds (its own parser and builder)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus")
    parser.add_argument("--dbc", default=str(pump_dbc.DBC_PATH))
    ecu_main._arguments(parser)
    args = parser.parse_args(list(argv))
    return ecu_main._build(args, pump_dbc.load(args.dbc)).config


def _diverging_run(ecu, tmp_path: Path, name: str):
    """The paper's PID 12/15/3 behind a 100 ms wire, stepped to 1.8 m: with the ideal ECU
    this loop diverges (tens of kV, a level of kilometres), as it did on a slow VM."""
    s = Scenario(name=name, ecu=ecu).with_settings(
        [("run.setpoint_m", 1.8), ("run.duration_s", 10.0), ("wire.latency_s", 0.1)]
    )
    result = run_scenario(s, tmp_path / f"{name}.log")
    log = read_log(result.log, scenario_database(s))
    return result, log


def test_the_ecu_process_with_no_options_clips_at_24_v_and_trips_high_high(tmp_path):
    """``python -m firmware_sim`` with no options: the diverging loop's command is clipped
    to 0..24 V (and reaches 24 V: the limit acts), the first level at or above 1.9 m trips
    high-high (FAILSAFE, latched), and from then on the ECU commands 0 V."""
    ecu = _process_ecu()
    _, log = _diverging_run(ecu, tmp_path, "safe")
    t_v, volts = log.series("MotorVoltage", "Voltage")
    assert volts.min() >= LIMITS_V[0] and volts.max() == pytest.approx(LIMITS_V[1])
    t_s, state = log.series("EcuStatus", "State")
    _, high_high = log.series("EcuStatus", "FaultHighHigh")
    assert high_high.max() == 1
    tripped = t_s[high_high == 1][0]
    assert (state[t_s >= tripped] == FAILSAFE).all()  # latched to the end
    t_l, level = log.series("TankLevel", "Level")
    # The trip came with the first level frame at or above high-high: that frame's 100 ms
    # on the wire, then at most one 10 ms control cycle and its 1 ms phase.
    first_high = t_l[level >= HIGH_HIGH_M][0]
    assert first_high + 0.1 <= tripped <= first_high + 0.1 + 0.011 + 1e-6
    assert (volts[t_v > tripped + 0.011] == 0).all()  # 0 V from the next control cycle on


def test_unsafe_ideal_ecu_keeps_the_ideal_controller(tmp_path):
    """``--unsafe-ideal-ecu``: the same loop as above is not stopped: kilovolts, no trip."""
    ecu = _process_ecu("--unsafe-ideal-ecu")
    assert ecu.limits_v is None and ecu.monitors.high_high_m is None
    _, log = _diverging_run(ecu, tmp_path, "ideal")
    _, volts = log.series("MotorVoltage", "Voltage")
    assert volts.max() > 1000 and volts.min() < -1000
    _, high_high = log.series("EcuStatus", "FaultHighHigh")
    assert high_high.max() == 0


def test_set_values_win_over_the_safe_defaults():
    """Only what is left unset gets the default; high-high follows a lower tank."""
    ecu = _process_ecu("--tank-height", "1.2", "--set", "ecu.limits_v=-12,12")
    assert ecu.limits_v == (-12.0, 12.0)
    assert ecu.monitors.tank_height_m == 1.2 and ecu.monitors.high_high_m == 1.2
    ecu = _process_ecu("--high-high", "1.5")
    assert ecu.monitors.high_high_m == 1.5 and ecu.monitors.tank_height_m == TANK_M


def test_the_safe_preset_is_the_real_time_default():
    """``--preset safe`` in virtual time runs the ECU a real-time run gets by default."""
    safe = Scenario().with_settings(PRESETS["safe"])
    assert safe == safe_scenario(Scenario())
    assert safe.ecu.limits_v == LIMITS_V
    assert (safe.ecu.monitors.tank_height_m, safe.ecu.monitors.high_high_m) == (
        TANK_M,
        HIGH_HIGH_M,
    )


def test_run_realtime_shows_the_safe_ecu_and_the_unsafe_option_the_ideal_one(capsys):
    """What a real-time run would run (``--show-scenario``): the defaults filled in; with
    ``--unsafe-ideal-ecu`` the model's (none); in virtual time the model's too."""
    import tomllib

    def shown(*argv: str) -> dict:
        assert main(["run", *argv, "--show-scenario"]) == 0
        return tomllib.loads(capsys.readouterr().out)["ecu"]

    real = shown("--realtime")
    assert real["limits_v"] == list(LIMITS_V)
    assert real["monitors"]["tank_height_m"] == TANK_M
    assert real["monitors"]["high_high_m"] == HIGH_HIGH_M
    for ideal in (shown("--realtime", "--unsafe-ideal-ecu"), shown()):
        # (a file leaves out a setting that is none)
        assert "limits_v" not in ideal and "high_high_m" not in ideal.get("monitors", {})


def test_the_paper_report_says_its_ecu_is_the_ideal_one(capsys, tmp_path):
    assert main(["paper", "--out", str(tmp_path), "--jobs", "1", "--no-plot"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("ECU: the ideal controller Table I was computed for")


@pytest.mark.slow
def test_the_real_time_bench_fixture_is_limited(bench):
    """The ``bench`` fixture in real time: a setpoint at high-high is refused; a 1.8 m step
    (PID 12/15/30: it overshoots) is clipped at 24 V and trips high-high, 0 V after;
    ``unsafe_ideal_ecu=True`` keeps the ideal ECU (its kick is hundreds of volts)."""
    bench.start(realtime=True, bus="virtual:safety-rt", settings={"ecu.ki": 30})
    bench.expect("EcuStatus", State="RUN", within=30)
    bench.set_setpoint(HIGH_HIGH_M)
    bench.expect("EcuStatus", FaultSetpointRange=1, within=30)
    bench.set_setpoint(1.8)
    trip = bench.expect("EcuStatus", FaultHighHigh=1, State="FAILSAFE", within=60)
    bench.advance(0.2)
    t, volts = bench.series("MotorVoltage.Voltage")
    _, demand = bench.series("EcuPidTerms2.Demand")  # the PID's output before the limits
    # Never outside 0..24 V. How far the demand goes before high-high trips is the host's
    # timing in real time (a loaded host skips control cycles, and integrates less: 23.04 V
    # beside stress-ng); where it went past 24 V (always, on a quiet host), 24 V was sent.
    assert volts.max() <= LIMITS_V[1] and volts.min() >= LIMITS_V[0]
    if demand.max() > LIMITS_V[1]:
        assert volts.max() == pytest.approx(LIMITS_V[1])
    assert (volts[t > trip.t + 0.05] == 0).all()
    bench.start(realtime=True, bus="virtual:safety-rt", unsafe_ideal_ecu=True)
    assert bench.scenario.ecu.limits_v is None
    bench.expect("EcuStatus", State="RUN", within=30)
    bench.set_setpoint(1.8)
    bench.advance(0.5)
    assert bench.series("MotorVoltage.Voltage")[1].max() > 100


# -- supervised node processes ---------------------------------------------------------------


def _children(pid: int) -> dict[int, str]:
    """pid -> command line of the processes whose parent is ``pid`` (Linux /proc)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(entry.name)] = (
                    (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                )
        except (OSError, ValueError, IndexError):
            continue
    return out


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill_9_then_wait_gone(parent, pids):
    """``kill -9`` of ``parent``, then wait until every pid in ``pids`` is gone: the seconds
    that took."""
    killed = time.monotonic()
    parent.kill()
    parent.wait(timeout=DEADLINE_S)
    _wait_gone(pids)
    return time.monotonic() - killed


def _wait_gone(pids, deadline_s=DEADLINE_S) -> float:
    """Poll until none of ``pids`` is alive; how long that took. Fail at the deadline."""
    start = time.monotonic()
    while any(_alive(p) for p in pids):
        if time.monotonic() - start > deadline_s:
            pytest.fail(f"still running after {deadline_s} s: {[p for p in pids if _alive(p)]}")
        time.sleep(0.05)
    return time.monotonic() - start


def _wait_for_frames(bus_spec: str, ids, deadline_s=DEADLINE_S) -> None:
    """Until a frame of each of ``ids`` was on the bus (the nodes are stepping)."""
    missing = set(ids)
    deadline = time.monotonic() + deadline_s
    with open_bus(bus_spec) as bus:
        while missing and time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is not None:
                missing.discard(msg.arbitration_id)
    assert not missing, f"no frames {sorted(map(hex, missing))} on {bus_spec} in {deadline_s} s"


def _wait_children(pid: int, names, deadline_s=DEADLINE_S) -> dict[str, int]:
    """name -> pid of ``pid``'s children running ``python -m NAME``, once all are there."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        found = {
            n: p for p, cmd in _children(pid).items() for n in names if f"-m {n} " in cmd + " "
        }
        if len(found) == len(names):
            return found
        time.sleep(0.05)
    pytest.fail(f"{names} not started by {pid} in {deadline_s} s: {_children(pid)}")


def _kill_all(pids) -> None:
    for p in pids:
        if _alive(p):
            os.kill(p, signal.SIGCONT)
            os.kill(p, signal.SIGKILL)


linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


@pytest.mark.slow
@linux_only
def test_kill_9_of_the_harness_stops_its_node_processes(tmp_path, remote_server):
    """``kill -9`` of ``hilbench run --realtime`` while its plant and ECU run: both are gone
    within the deadline, and the bus falls silent (no orphan beside the next run)."""
    run = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--realtime", "--bus", remote_server,
         "--duration", "300", "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip
    nodes: dict[str, int] = {}
    try:
        nodes = _wait_children(run.pid, ("plant_sim", "firmware_sim"))
        _wait_for_frames(remote_server, (MOTOR_VOLTAGE, TANK_LEVEL))
        took = _kill_9_then_wait_gone(run, nodes.values())
        print(f"node processes gone {took:.3f} s after kill -9 of the harness")
    finally:
        if run.poll() is None:
            run.kill()
        _kill_all(nodes.values())


@pytest.mark.slow
@linux_only
def test_the_parent_death_signal_alone_stops_a_supervised_node(tmp_path, remote_server):
    """A parent script starts ``python -m plant_sim --supervised`` with the node's stdin a
    pipe that this test holds open: after ``kill -9`` of the parent only the kernel's
    parent-death signal (``PR_SET_PDEATHSIG``) can stop the node, and it does."""
    read_end, write_end = os.pipe()
    parent = tmp_path / "parent.py"
    parent.write_text(
        textwrap.dedent(
            f"""
            import subprocess, sys, time
            subprocess.Popen([sys.executable, "-m", "plant_sim", "--bus", {remote_server!r},
                              "--supervised"], stdin={read_end}, stdout=subprocess.DEVNULL)
            while True:
                time.sleep(60)
            """
        )
    )
    proc = subprocess.Popen([sys.executable, str(parent)], pass_fds=(read_end,))
    os.close(read_end)
    nodes: dict[str, int] = {}
    try:
        nodes = _wait_children(proc.pid, ("plant_sim",))
        _wait_for_frames(remote_server, (TANK_LEVEL,))
        took = _kill_9_then_wait_gone(proc, nodes.values())
        print(f"supervised node gone {took:.3f} s after kill -9 of its parent (stdin open)")
    finally:
        os.close(write_end)
        if proc.poll() is None:
            proc.kill()
        _kill_all(nodes.values())


@pytest.mark.slow
def test_eof_on_stdin_stops_a_supervised_node_cleanly(remote_server):
    """The portable half: a supervised node stops at EOF on its stdin, cleanly (exit 0,
    its summary line), while its parent (this test) lives on."""
    import json

    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--bus", remote_server, "--supervised"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_frames(remote_server, (MOTOR_VOLTAGE,))
        out, err = proc.communicate(timeout=DEADLINE_S)  # closes its stdin: EOF
        assert proc.returncode == 0, err
        assert json.loads(out.strip().splitlines()[-1])["node"] == "ecu"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.slow
def test_a_run_refuses_a_bus_with_another_benchs_nodes_on_it(tmp_path, remote_server):
    """Nodes already on the bus (started by hand): ``hilbench run --realtime`` refuses in one
    line, exit 2, before starting its own; the same nodes under ``--attach`` are fine."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", module, "--bus", remote_server],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for module in ("plant_sim", "firmware_sim")
    ]
    try:
        _wait_for_frames(remote_server, (MOTOR_VOLTAGE, ECU_STATUS, TANK_LEVEL))
        run = subprocess.run(
            [sys.executable, "-m", "hilbench", "run", "--realtime", "--bus", remote_server,
             "--duration", "1", "--out", str(tmp_path)],
            capture_output=True, text=True, timeout=DEADLINE_S * 2, check=False,
        )  # fmt: skip
        assert run.returncode == 2, run.stderr
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
        assert remote_server in lines[0] and "in use" in lines[0] and "EcuStatus" in lines[0]
        assert "--attach" in lines[0]
        assert not (tmp_path / "run.json").exists()
        attached = subprocess.run(
            [sys.executable, "-m", "hilbench", "run", "--realtime", "--attach", "--bus",
             remote_server, "--duration", "0.5", "--step", "0.5", "--out", str(tmp_path / "a")],
            capture_output=True, text=True, timeout=DEADLINE_S * 2, check=False,
        )  # fmt: skip
        assert attached.returncode == 0, attached.stderr
    finally:
        for p in procs:
            p.kill()
            p.wait()


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="no SIGSTOP")
def test_a_frozen_ecu_is_reported_by_name_with_exit_status_3(tmp_path, remote_server):
    """``kill -STOP`` of the ECU process mid-run: the run stops, names the ECU, its pid
    and when its frames stopped, exits with status 3 (not 0 with an empty summary); the log
    is complete, and no node is left behind."""
    run = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--realtime", "--bus", remote_server,
         "--duration", "300", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    nodes: dict[str, int] = {}
    try:
        nodes = _wait_children(run.pid, ("plant_sim", "firmware_sim"))
        _wait_for_frames(remote_server, (MOTOR_VOLTAGE, ECU_STATUS))
        os.kill(nodes["firmware_sim"], signal.SIGSTOP)
        stopped = time.monotonic()
        out, err = run.communicate(timeout=DEADLINE_S * 2)
        print(f"the run exited {time.monotonic() - stopped:.3f} s after kill -STOP of the ECU")
        assert run.returncode == 3, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        line = lines[0]
        assert f"ecu process (pid {nodes['firmware_sim']}) stopped stepping" in line
        assert "s into the run" in line and "realtime.log" in line
        log = tmp_path / "realtime.log"
        db = pump_dbc.load(pump_dbc.DBC_PATH)
        decoded = read_log(log, db)
        # Complete: every line reads; the plant's frames go on after the ECU's stopped.
        assert decoded.problems() == [] and decoded.of("MotorVoltage")
        assert decoded.of("TankLevel")[-1].t > decoded.of("MotorVoltage")[-1].t + 0.5
        _wait_gone(nodes.values())  # SIGTERM, then SIGCONT: the frozen ECU stops too
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
        _kill_all(nodes.values())


def test_the_stall_watch_takes_only_valid_frames_as_signs_of_life():
    """The watch of a real-time run on its own clock (a list of instants here, no sleep).
    The ECU's frames, encoded by the DBC's codec, keep it alive. Resent byte for byte (the
    alive counter stands still: a controller whose CPU stopped), or with a broken CRC, they
    do not: past the 1 s stall timeout it is named. EcuStatus (a counter, no CRC) with its
    counter moving keeps it alive on its own (a fault on MotorVoltage is not a frozen
    ECU). The plant, silent from the start, is never said to have stalled."""
    from hilbench.realtime import _FrameWatch
    from hilbench.scenario import build_nodes

    scenario = Scenario()
    nodes = build_nodes(scenario)
    now = [100.0]
    watch = _FrameWatch(nodes, scenario, attach=False, clock=lambda: now[0])
    voltage = pump_dbc.FrameCodec(nodes.db, "MotorVoltage")
    status = pump_dbc.FrameCodec(nodes.db, "EcuStatus")
    status_values = {s.name: 0 for s in status.message.signals if s.name != "Counter"}

    def at(t, data, codec=voltage):
        now[0] = 100.0 + t
        watch.on_message_received(codec.frame(data))

    for k in range(10):  # 0.00 .. 0.09 s: the ECU steps
        at(k * 0.01, voltage.encode({"Voltage": 1.0}))
        at(k * 0.01, status.encode(dict(status_values)), status)
    last_voltage = voltage.encode({"Voltage": 1.0})
    last_status = status.encode(dict(status_values))
    at(0.10, last_voltage)
    at(0.10, last_status, status)
    bad = voltage.encode({"Voltage": 1.0})
    bad[0] ^= 0xFF
    for k in range(11, 300):  # 0.11 .. 2.99 s: the last frames again, and a garbled one
        at(k * 0.01, bad if k == 150 else last_voltage)
        at(k * 0.01, last_status, status)
    assert watch.timeout_s["ecu"] == 1.0  # run.stall_timeout_s: more than 5 ECU periods
    assert watch.stalled() == ("ecu", pytest.approx(0.10), pytest.approx(2.89))
    assert watch.frames["ecu"] == "valid MotorVoltage/EcuStatus"
    at(3.0, voltage.encode({"Voltage": 1.0}))  # the counter moves on: alive again
    assert watch.stalled() is None
    for k in range(301, 600):  # 3.01 .. 5.99 s: MotorVoltage lost, EcuStatus counting
        at(k * 0.01, status.encode(dict(status_values)), status)
    assert watch.stalled() is None
    assert "plant" not in watch.first
