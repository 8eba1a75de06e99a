"""The bench's nodes as separate processes on a shared bus: python-can's back2back pattern.

The same tests run on every bus processes can share:

- ``remote``: python-can-remote's server on loopback, always (any machine);
- ``vcan``: Linux SocketCAN ``socketcan:vcan0``, where the interface exists. The machines
  here have no CAN in their kernel, so ``tests/test_vm.py`` runs the vcan tests inside
  ``tools/vm-run`` (a QEMU VM with Debian's kernel) and reports them.

On the host, real time must agree with virtual time within stated bounds (overshoot
within 1.5 points, settling within 10 %). Inside the VM the CPU is emulated, many times
slower: there the point is that it works, so the bounds are that the loop settles to the
setpoint with nothing lost or rejected.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from conftest import (
    DBC,
    HAVE_VCAN,
    IN_VM,
    STEP_AT,
    VM_STALL_ARGS,
    VM_STALL_SETTINGS,
    host_fell_behind,
    realtime_run,
    remote_bus,
    run_json,
)
from hilbench.cli import main
from hilbench.errors import ConfigError
from hilbench.fault_matrix import CONTROLLERS, TANK_HEIGHT_M, realtime_cases, run_cell_realtime
from hilbench.realtime import node_commands
from hilbench.scenario import Scenario
from nodekit import open_bus

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios

#: Seconds after the step: the emulated VM settles more slowly than the paper's loop.
DURATION = "5" if IN_VM else "2.2"
#: How long node processes may take to come up (interpreter, numpy, scipy; in the VM over 9p).
START_S = 180 if IN_VM else 30
#: The fail-safe ECU's level deadline: 5 cycle times (50 ms) on the host. The VM's emulated
#: CPU runs the plant late by more than that (one CI run: plant lateness p50/p99/max
#: 13/46/116 ms), which the ECU rightly takes for a lost sensor (FAILSAFE, 0 V: steady
#: state 0.88). These tests are about processes on a shared bus, not the monitors
#: (tests/test_failsafe.py), so in the VM the deadline is 0.5 s, said on the command line.
ECU_LEVEL_TIMEOUT_S = 0.5 if IN_VM else None
ECU_ARGS = ["--ecu-level-timeout", str(ECU_LEVEL_TIMEOUT_S), *VM_STALL_ARGS] if IN_VM else []


@pytest.fixture(
    params=[
        "remote",
        pytest.param("vcan", marks=pytest.mark.vcan),
    ]
)
def gateway_buses(request):
    """Two buses separate processes share, the plant's and the ECU's, as bus specs."""
    if request.param == "vcan":
        if not Path("/sys/class/net/vcan1").exists():
            pytest.skip("no vcan0 and vcan1 here: tests/test_vm.py runs it")
        yield "socketcan:vcan0", "socketcan:vcan1"
        return
    with remote_bus("rt-plant") as plant, remote_bus("rt-ecu") as ecu:
        yield plant, ecu


#: The real-time fault matrix's controller (one: the cells are about the faults).
RT_CONTROLLER = CONTROLLERS[0]


@pytest.mark.parametrize("case", realtime_cases(), ids=lambda c: c.key)
def test_realtime_fault_matrix_through_the_gateway(tmp_path, gateway_buses, case):
    """The virtual-time matrix's cells in real time: the plant and the ECU as processes on
    two buses, the gateway between them applying the fault in its own time. Asserted: the
    state the matrix expects is reached (and left again where it recovers), the tank does
    not spill, and the counts agree: what the gateway says it did against what the ECU or
    the plant counted and against the frames the recorder logged. No timing: the host's
    scheduling is not the model's."""
    bus, ecu_bus = gateway_buses
    # The emulated VM runs the plant tens of ms late (see ECU_LEVEL_TIMEOUT_S): there the
    # level deadline is 0.2 s (still well inside the 0.5 s window) and the run goes on 2 s
    # after the window, so that a late plant's five good frames come before the end.
    # A cold start there (interpreter, numpy, scipy over 9p) can outlast the minute a run
    # waits for the ECU to run: then one more try, on warm caches.
    vm = [
        ("ecu.monitors.level_timeout_s", 0.2),
        ("run.duration_s", case.duration_s + 2),
        *VM_STALL_SETTINGS,
    ]
    for attempt in range(2 if IN_VM else 1):
        try:
            cell = run_cell_realtime(
                RT_CONTROLLER,
                case,
                tmp_path / f"try{attempt}",
                bus=bus,
                ecu_bus=ecu_bus,
                settings=vm if IN_VM else (),
            )
            break
        except ConfigError as err:
            if "never reached RUN" not in str(err) or attempt == 1 or not IN_VM:
                raise
    r = cell.report
    detail = (cell.states_after_start, r, cell.frames_in_window)
    assert cell.reached, detail
    assert cell.recovered in (None, True), detail
    assert cell.peak_m <= TANK_HEIGHT_M, detail
    assert len(r["faults"]) == 1 and r["faults"][0]["fault"] == case.faults[0], detail
    did = r["faults"][0]
    # The recorder is on the plant's side: it logs what the plant sent, before the gateway
    # (so no more frames than it logged can have been hit), and the ECU's frames after it.
    # Which frames fall in the window is the gateway's clock, not the log's: no count here
    # depends on the two agreeing (in the VM the gateway hit 16 level frames where the log
    # had 15 from the fault's start by its own clock), so the bound is the whole run's.
    level_frames = cell.result.frames["TankLevel"]
    if case.key == "drop-level":
        assert 0 < did["dropped"] <= level_frames, detail
        assert set(cell.result.ecu["faults"]) >= {"LEVEL_TIMEOUT"}, detail
    elif case.key == "crc-level":
        assert 0 < did["corrupted"] <= level_frames, detail
        assert did["corrupted"] == r["ecu_rejected"]["TankLevel:wrong_crc"], detail
        assert "TankLevel" not in cell.failed_e2e_in_log, detail  # before the gateway
    elif case.key == "counter-level":
        assert 0 < did["corrupted"] <= level_frames, detail
        # The alive counter has 4 bits: when the window held 15, 31, ... frames, the first
        # genuine frame after it carries the stuck counter again and is refused as repeated
        # too (in the VM the window held 15; tests/test_faults.py shows it in virtual time).
        aliased = (did["corrupted"] + 1) % 16 == 0
        assert did["corrupted"] + aliased == r["ecu_rejected"]["TankLevel:repeated"], detail
    elif case.key == "freeze-level":
        # Every level frame from the fault's start is the first one's payload, re-counted
        # and re-signed: accepted by the ECU, whose model check latches FAILSAFE.
        assert did["frozen_samples"] > 0 and "TankLevel:wrong_crc" not in r["ecu_rejected"]
        assert "LEVEL_MODEL" in cell.result.ecu["faults"], detail
    elif case.key == "crc-voltage":
        # The recorder sees the ECU's frames after the gateway: each corrupted one fails the
        # CRC in the log (decoded with the run's DBC) and is rejected by the plant.
        assert did["corrupted"] == r["plant_rejected"]["wrong_crc"] > 0, detail
        assert cell.failed_e2e_in_log == {"MotorVoltage": did["corrupted"]}, detail
        assert len(r["pump_off_at_s"]) >= 1, detail  # the driver's watchdog switched off


def _moved_to(metrics, start, target, detail, behind=None):
    """The level went to the target: settled within 5 cm of it where the host kept up;
    in the VM, or where the run's traffic says the host fell behind (``behind``, from
    ``host_fell_behind``), the step took effect (a finite rise time). The emulated CPU
    runs the 10 ms loop at 10-30 ms, and a loaded host late by whole periods overshoots
    more and settles later (one loaded run: 21.9 % overshoot, still 0.90 m of 1 m at
    2.2 s): how far such a loop settles in a few seconds says how fast the host was, not
    what the nodes do."""
    if IN_VM or behind is not None:
        # The step took effect: the level crossed from 10 % to 90 % of the way (a finite
        # rise time), however long it then took to settle (a loaded VM: 3.7 s, still
        # swinging at 1.52 m at the end).
        rise = metrics["rise_time_s"]  # None: the level never got 90 % of the way
        assert rise is not None and 0 < rise < math.inf, (detail, behind)
    else:
        assert metrics["steady_state"] == pytest.approx(target, abs=0.05), detail


def _check_against_virtual(real, virtual):
    """The bounds against virtual time on the host; in the VM, that the loop works."""
    detail = (real["bus"], virtual["bus"], real["timing"].get("runners"))
    _moved_to(real["bus"], 0.0, 1.0, detail)
    if IN_VM:
        return
    assert abs(real["bus"]["overshoot_pct"] - virtual["bus"]["overshoot_pct"]) <= 1.5, detail
    assert real["bus"]["settling_time_s"] == pytest.approx(
        virtual["bus"]["settling_time_s"], rel=0.10
    ), detail


def _virtual(args, out):
    assert main([*args, "--out", str(out)]) == 0
    return run_json(out / "run.json")


def _one_real_run(args, out):
    """Host: retried until the host kept up (see conftest.realtime_run). VM: up to three
    tries until every node ran, at the median, less than a period late; the emulated CPU
    sometimes cannot (one CI run: the plant 15.7 ms late at p50, 109 % overshoot). The
    bounds are checked on the last try either way."""
    if not IN_VM:
        return realtime_run(args, out)
    for i in range(3):  # the ideal ECU, as virtual time's (see conftest.realtime_run)
        argv = [*args, "--realtime", "--unsafe-ideal-ecu", "--out", str(out / f"try{i}")]
        assert main(argv) == 0
        row = run_json(out / f"try{i}" / "run.json")
        row["_dir"] = str(out / f"try{i}")
        late = [r["lateness_us"]["p50"] for r in row["timing"]["runners"].values() if r]
        if late and max(late) < 10_000:
            break
    return row


def test_pid_step_with_the_nodes_as_processes(tmp_path, shared_bus):
    """hilbench run --realtime --bus BUS starts python -m plant_sim and python -m
    firmware_sim, steps the setpoint and measures: the paper's PID 12/15/3 at 10 ms."""
    args = ["run", "--duration", DURATION, "--step-at", STEP_AT, *ECU_ARGS]
    virtual = _virtual(args, tmp_path / "v")
    real = _one_real_run([*args, "--bus", shared_bus], tmp_path / "r")
    assert real["timing"]["bench_from"] == "bus"  # the plant's truth is in its own process
    _check_against_virtual(real, virtual)
    assert real["ecu"]["control_cycles"] > 150 and real["plant"]["voltage_frames"] > 150
    assert real["ecu"]["rejected"] == {} and real["plant"]["rejected"] == {}
    assert real["timing"]["frames_lost"] == {}


@pytest.mark.vcan
@pytest.mark.skipif(not HAVE_VCAN, reason="no vcan0 on this kernel: runs inside tools/vm-run")
@pytest.mark.skipif(shutil.which("candump") is None, reason="candump (can-utils) not installed")
def test_candump_beside_the_bench_captures_what_cantools_decodes(tmp_path):
    """candump -L vcan0 (can-utils), started beside the bench, sees the same frames as the
    bench's own log, in the same order; cantools decode reads every captured frame."""
    capture = tmp_path / "candump.log"
    with _candump(capture):
        status = main(
            [
                "run",
                "--realtime",
                *ECU_ARGS,
                "--bus",
                "socketcan:vcan0",
                "--duration",
                "1",
                "--step-at",
                "0.3",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        assert status == 0
    row = run_json(tmp_path / "r" / "run.json")
    ours = _frames(tmp_path / "r" / row["log"])
    theirs = _frames(capture)
    assert len(ours) == sum(row["frames"].values()) > 100
    # The bench's log is a stretch of candump's capture (candump ran before and after).
    start = next(i for i in range(len(theirs)) if theirs[i : i + len(ours)] == ours)
    assert theirs[start : start + len(ours)] == ours
    # cantools' own command line decodes the capture with the bench's DBC.
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input=capture.read_text(),
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout.splitlines()
    assert len(decoded) == len(theirs)
    names = {"MotorVoltage", "TankLevel", "PumpSpeed", "LevelSetpoint", "EcuStatus"}
    assert all(
        any(f" {n}(" in line for n in names | {"EcuPidTerms1", "EcuPidTerms2"}) for line in decoded
    ), [x for x in decoded if "(" not in x][:3]
    assert names <= {n for line in decoded for n in names if f" {n}(" in line}
    # hilbench metrics on candump's capture agrees with the bench's own JSON: the same level
    # frames; only the step instant differs in definition (the capture's step frame as the
    # kernel stamped it, the bench's when its tester sent it), so times agree to a level
    # period, the values to what a different first sample after the step can change.
    # Under the VM's load the tester's send and the kernel's stamp of the step frame can be
    # more than a level period apart (one loaded run: settling times 0.949 s against more
    # than 10 ms off), so the capture is also held, exactly, to the bench's own log read
    # the same way: the same frames with the same kernel stamps give the same figures.
    _check_capture_metrics(capture, _log_metrics(tmp_path / "r" / row["log"]), time_tol_s=2e-6)
    if not IN_VM:
        _check_capture_metrics(capture, row["bus"], time_tol_s=0.01)


@pytest.mark.vcan
@pytest.mark.skipif(not HAVE_VCAN, reason="no vcan0 on this kernel: runs inside tools/vm-run")
@pytest.mark.skipif(
    shutil.which("canplayer") is None or shutil.which("candump") is None,
    reason="can-utils not installed",
)
def test_canplayer_plays_a_bench_log_onto_vcan(tmp_path):
    """can-utils' canplayer sends a log the bench wrote in virtual time onto vcan0 (with its
    timing) while candump -L records: the same frames in the same order, and hilbench
    metrics on the capture gives the run's bus figures (canplayer's timing on an emulated
    CPU: times to 20 ms)."""
    assert (
        main(
            [
                "run",
                "--duration",
                "1",
                "--step-at",
                "0.2",
                "--ecu-period",
                "0.01",
                "--sensor-period",
                "0.01",
                "--out",
                str(tmp_path / "v"),
            ]
        )
        == 0
    )
    row = run_json(tmp_path / "v" / "run.json")
    log = tmp_path / "v" / row["log"]
    capture = tmp_path / "played.log"
    with _candump(capture):
        subprocess.run(["canplayer", "-I", str(log)], check=True, timeout=120, capture_output=True)
    assert _frames(capture) == _frames(log)
    _check_capture_metrics(capture, row["bus"], time_tol_s=0.02)


#: Not in the DBC: the frame the tests send to see that candump is listening, and that it
#: has written everything before it.
PROBE = f" {0x7FF:03X}#"


@contextlib.contextmanager
def _candump(capture, timeout_s=60.0):
    """``candump -L vcan0`` into ``capture`` around the block. It is listening once a probe
    frame sent on vcan0 shows up in its output (waited for, with a deadline for a loaded
    host, rather than a fixed sleep); after the block, a second probe's line says every frame
    before it is written. The probes are then left out of ``capture``."""
    raw = capture.with_suffix(".raw")
    with raw.open("wb") as f:
        candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, stderr=subprocess.PIPE)

    def probe(more_than):
        """Send probes until candump has written one more than ``more_than``, last."""
        deadline = time.monotonic() + timeout_s
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            while True:
                lines = raw.read_text().splitlines()
                if lines and PROBE in lines[-1] and sum(PROBE in x for x in lines) > more_than:
                    return sum(PROBE in x for x in lines)
                assert candump.poll() is None, candump.stderr.read()
                assert time.monotonic() < deadline, f"candump wrote no probe frame in {timeout_s} s"
                bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
                time.sleep(0.05)

    try:
        seen = probe(0)
        yield
        probe(seen)
    finally:
        candump.send_signal(signal.SIGINT)
        candump.wait(timeout=10)
    lines = raw.read_text().splitlines(keepends=True)
    capture.write_text("".join(line for line in lines if PROBE not in line))


def _log_metrics(path):
    """``hilbench metrics PATH --json``'s figures."""
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["metrics", str(path), "--json"]) == 0
    return json.loads(out.getvalue())["metrics"]


def _check_capture_metrics(capture, expected, *, time_tol_s):
    got = _log_metrics(capture)
    for key in ("rise_time_s", "settling_time_s"):
        assert got[key] == pytest.approx(expected[key], abs=time_tol_s), (key, got, expected)
    assert got["overshoot_pct"] == pytest.approx(expected["overshoot_pct"], abs=0.05)
    assert got["steady_state"] == pytest.approx(expected["steady_state"], abs=1e-6)


def _frames(path):
    """(id, payload) of every frame in a candump -L file, in order."""
    with can.LogReader(str(path)) as reader:
        return [(m.arbitration_id, bytes(m.data)) for m in reader]


def _wait_for_running_ecu(bus_spec):
    """Until a running ECU's voltage frames are on the bus (its processes are up)."""
    voltage = 0x100
    deadline = time.monotonic() + START_S
    with open_bus(bus_spec) as bus:
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=1.0)
            if msg is not None and msg.arbitration_id == voltage:
                return
    raise AssertionError(f"no MotorVoltage frame on {bus_spec} within {START_S} s")


def test_attach_to_running_nodes_then_stop_them_with_sigterm(tmp_path, shared_bus, monkeypatch):
    """The vcan bench session of the README: the plant and the ECU are started by hand;
    hilbench run --attach steps them twice (0 -> 1 m, then 1 -> 0.5 m: the nodes keep
    running between sessions); SIGTERM then stops each node cleanly with its summary."""
    scenario = Scenario(name="attach").with_settings(
        [
            ("ecu.kp", 12),
            ("ecu.ki", 15),
            ("ecu.kd", 3),
            ("ecu.period_s", 0.01),
            ("ecu.phase_s", 0.001),
            ("ecu.monitors.level_timeout_s", ECU_LEVEL_TIMEOUT_S),
            ("sensors.level_period_s", 0.01),
            ("sensors.speed_period_s", 0.01),
        ]
    )
    # As a user's shell does: the key exported for the nodes they start and for the harness.
    monkeypatch.setenv("HILBENCH_SECOC_KEY", "5e" * 16)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))  # the sessions' freshness
    procs = {
        name: subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, cmd in node_commands(
            scenario, shared_bus, scenario_file=tmp_path / "nodes.toml"
        ).items()
    }
    try:
        _wait_for_running_ecu(shared_bus)
        common = ["run", "--realtime", "--attach", "--bus", shared_bus, "--duration", DURATION]
        common += VM_STALL_ARGS
        assert main([*common, "--step-at", "0.3", "--out", str(tmp_path / "up")]) == 0
        up = run_json(tmp_path / "up" / "run.json")
        assert up["timing"]["attached"] is True and up["kp"] is None
        # The period from the frames: the median interval, longer where the ECU overran
        # (in the emulated VM it overruns often: there, only never shorter than 10 ms).
        if IN_VM:
            assert up["timing"]["ecu_period_s"] >= 0.0095
        else:
            assert up["timing"]["ecu_period_s"] == pytest.approx(0.01, rel=0.02)
        behind = host_fell_behind(up, tmp_path / "up" / up["log"], kick_tol_s=0.001)
        _moved_to(up["bus"], 0.0, 1.0, up["bus"], behind)
        assert up["timing"]["frames_lost"] == {}
        # A second session on the same nodes, from where the first one left the tank.
        assert (
            main(
                [
                    *common,
                    "--step-at",
                    "0.5",
                    "--step-from",
                    "1.0",
                    "--step",
                    "0.5",
                    "--out",
                    str(tmp_path / "down"),
                ]
            )
            == 0
        )
        down = run_json(tmp_path / "down" / "run.json")
        behind = host_fell_behind(down, tmp_path / "down" / down["log"], kick_tol_s=0.001)
        _moved_to(down["bus"], 1.0, 0.5, down["bus"], behind)
        assert down["bus"]["rise_time_s"] > 0  # a step down is measured like a step up
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        results = {
            name: (*proc.communicate(timeout=60), proc.returncode) for name, proc in procs.items()
        }
    for name, (out, err, code) in results.items():
        assert code == 0 and err == "", (name, code, err)
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["node"] == name and summary["timing"]["send_errors"] == 0
        assert summary["counters"]["rejected"] == {}
    ecu = json.loads(results["ecu"][0].strip().splitlines()[-1])["counters"]
    # Two sessions' worth of 10 ms cycles: the ECU kept running between them. In the VM,
    # where it overruns and skips cycles, more than one session's worth at the median
    # interval it was measured to keep.
    if IN_VM:
        assert ecu["control_cycles"] > float(DURATION) / up["timing"]["ecu_period_s"]
    else:
        assert ecu["control_cycles"] > 2 * float(DURATION) / 0.01


def test_attach_with_nobody_there_is_one_line(tmp_path, shared_bus, capsys, monkeypatch):
    """No ECU on the bus: one line naming the bus, exit 2, after ATTACH_WAIT_S."""
    monkeypatch.setenv("HILBENCH_SECOC_KEY", "5e" * 16)
    status = main(["run", "--realtime", "--attach", "--bus", shared_bus, "--out", str(tmp_path)])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no ECU on" in err[0] and shared_bus in err[0]


def test_attach_without_a_key_is_one_line(tmp_path, capsys, monkeypatch):
    """Attached nodes have a key of their own: without it the harness's commands would all
    be refused, so it says so at once (the bus is never opened)."""
    monkeypatch.delenv("HILBENCH_SECOC_KEY", raising=False)
    status = main(
        [
            "run",
            "--realtime",
            "--attach",
            "--bus",
            "remote:ws://127.0.0.1:9/",
            "--out",
            str(tmp_path),
        ]
    )
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "hilbench run: error: no SecOC key for the running nodes: give ecu.key_file "
        "(--key-file FILE) or $HILBENCH_SECOC_KEY, the key they were started with"
    ]


#: A sender of N frames of id 0x321 on vcan0 as fast as the socket takes them, in a process
#: of its own (the kernel, not this process, queues them for the reader); it prints how many
#: it sent, then waits for a line on stdin and sends one more (after the reader drained).
FLOOD = """
import select, socket, struct, sys
n, can_id = int(sys.argv[1]), int(sys.argv[2])
s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind(("vcan0",))
def send(i):
    frame = struct.pack("=IB3x8s", can_id, 8, i.to_bytes(8, "big"))
    while True:
        try:
            return s.send(frame)
        except OSError:  # ENOBUFS: the queue is full for a moment; wait until writable
            select.select([], [s], [], 1.0)
sent = sum(1 for i in range(n) if send(i))
print(sent, flush=True)
sys.stdin.readline()
send(n)
print("last", flush=True)
"""


class _Sock:
    """A raw socket where ``kernel_drops`` looks for a bus's (``bus.socket``)."""

    def __init__(self, sock):
        self.socket = sock


@pytest.mark.vcan
@pytest.mark.skipif(not HAVE_VCAN, reason="no vcan0 on this kernel: runs inside tools/vm-run")
def test_kernel_drops_in_front_of_a_slow_reader_are_counted():
    """A flood onto vcan0 while two readers with a small receive buffer read nothing: the
    bench's bus (``rcvbuf=`` option) and a raw socket with ``SO_RXQ_OVFL`` set. Oracles:
    frames sent = frames received + dropped, for the bench's bus; and the drop count the
    kernel attaches to a frame received after the flood (``SO_RXQ_OVFL``) equals what
    ``kernel_drops`` (``SO_MEMINFO``) reads on that same socket. No timing: the flood is
    over when the sender says so."""
    import socket
    import struct

    from can.interfaces.socketcan.socketcan import bind_socket

    from nodekit import kernel_drops
    from nodekit.kerneldrops import SO_RXQ_OVFL

    n, can_id = 5000, 0x321
    bus = open_bus("socketcan:vcan0,rcvbuf=4096")
    bus.set_filters([{"can_id": can_id, "can_mask": 0x7FF}])
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    raw.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    bind_socket(raw, "vcan0")  # python-can's: a CAN interface, not a network listener
    flood = subprocess.Popen(
        [sys.executable, "-c", FLOOD, str(n), str(can_id)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert kernel_drops(bus) == 0 and kernel_drops(_Sock(raw)) == 0
        sent = int(flood.stdout.readline())  # the flood is over
        assert sent == n
        received = 0
        while (msg := bus.recv(timeout=0.0)) is not None:
            received += msg.arbitration_id == can_id
        drops = kernel_drops(bus)
        assert drops is not None and drops > 0
        assert received + drops == sent, (received, drops)
        raw.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            while True:
                raw.recv(16)
        raw.setblocking(True)
        raw.settimeout(60)
        flood.stdin.write("\n")
        flood.stdin.flush()
        assert flood.stdout.readline().strip() == "last"
        _, ancillary, _, _ = raw.recvmsg(16, socket.CMSG_SPACE(4))
        reported = [
            struct.unpack("=I", data[:4])[0]
            for level, kind, data in ancillary
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL
        ]
        assert reported == [kernel_drops(_Sock(raw))] and reported[0] > 0
    finally:
        flood.kill()
        flood.wait(timeout=10)
        bus.shutdown()
        raw.close()


@pytest.mark.vcan
@pytest.mark.skipif(not HAVE_VCAN, reason="no vcan0 on this kernel: runs inside tools/vm-run")
def test_a_node_process_reports_the_frames_the_kernel_dropped_in_front_of_it():
    """The ECU as a process on vcan0 with a small receive buffer, flooded with frames of an
    id it receives (TankLevel, garbage: rejected and counted, never a crash) far faster
    than its 10 ms steps read them: its summary says the kernel dropped some, and no more
    than were sent beyond what it read."""
    n, level_id = 20000, 0x110  # TankLevel
    ecu = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--bus", "socketcan:vcan0,rcvbuf=4096"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "HILBENCH_SECOC_KEY": "5a" * 16},  # the process needs a key
    )
    flood = None
    try:
        started = ecu.stdout.readline()  # its first step is done: it reads its socket
        assert '"node"' in started, ecu.stderr.read() if ecu.poll() is not None else started
        flood = subprocess.Popen(
            [sys.executable, "-c", FLOOD, str(n), str(level_id)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        sent = int(flood.stdout.readline())
        ecu.send_signal(signal.SIGTERM)
        out, err = ecu.communicate(timeout=60)
    finally:
        if flood is not None:
            flood.kill()
            flood.wait(timeout=10)
        if ecu.poll() is None:
            ecu.kill()
            ecu.wait(timeout=10)
    assert ecu.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    c = summary["counters"]
    read = c["accepted"].get("TankLevel", 0) + sum(
        v for k, v in c["rejected"].items() if k.startswith("TankLevel:")
    )
    assert summary["kernel_drops"] > 0, summary
    assert read + summary["kernel_drops"] <= sent, (read, summary["kernel_drops"], sent)
