"""The bench against an ECU it did not start: ``bench.start(..., external_ecu=True)`` and
``hilbench run --realtime --external-ecu``.

The ECU under test here is the bench's own, started as a separate process
(``python -m firmware_sim``, as a colleague or a script would start it), on the buses
separate processes share: python-can-remote's server on loopback (any machine) and vcan0
(inside ``tools/vm-run``, see tests/test_vm.py). The same test body runs against the
in-process ECU and against the process, and ``hilbench run`` against the process is held to
virtual time where the host kept up (``conftest.host_fell_behind``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pytest

from conftest import (
    HAVE_VCAN,
    IN_VM,
    STEP_AT,
    VM_STALL_ARGS,
    VM_STALL_SETTINGS,
    host_fell_behind,
    readline_within,
    remote_bus,
    run_json,
)
from hilbench.cli import main
from hilbench.errors import BusOpenError, ConfigError
from hilbench.realtime import node_commands
from hilbench.scenario import Scenario
from hilbench.testing import Bench
from nodekit import open_bus

#: The key the ECU process is started with, and the harness given (``$HILBENCH_SECOC_KEY``).
KEY_HEX = "5e" * 16
#: How long an ECU process may take to print its first-step line (interpreter, numpy,
#: cantools; in the VM over 9p).
START_S = 180 if IN_VM else 60
#: The ECU's level deadline in the VM, whose emulated CPU runs the plant tens of ms late
#: (see test_back2back.ECU_LEVEL_TIMEOUT_S): these tests are about where the ECU runs.
ECU_ARGS = ["--level-timeout", "0.5"] if IN_VM else []
DURATION = "5" if IN_VM else "2.2"
#: The paper's PID 12/15/3 at the DBC's 10 ms, its task 1 ms after the sample (the
#: model's defaults, written out: the ECU process and the bench's own ECU get the same).
SCENARIO_SETTINGS = [
    ("ecu.period_s", 0.01),
    ("ecu.phase_s", 0.001),
    *([("ecu.monitors.level_timeout_s", 0.5)] if IN_VM else []),
]
SCENARIO = Scenario(name="external").with_settings(SCENARIO_SETTINGS)


@pytest.fixture
def keyed(monkeypatch, tmp_path):
    """The key in the environment, as a user's shell exports it for the ECU and the bench;
    the command freshness kept under ``tmp_path`` (not the user's ``~/.local/state``)."""
    monkeypatch.setenv("HILBENCH_SECOC_KEY", KEY_HEX)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))


class EcuProcess:
    """``python -m firmware_sim`` on ``bus``, started as a user starts it (the key in its
    environment), until ``stop``: SIGTERM, and its summary line."""

    def __init__(self, bus: str, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "HILBENCH_SECOC_KEY": KEY_HEX},
        )
        started = json.loads(readline_within(self.proc, START_S))  # its first step is done
        assert started["node"] == "ecu" and started["bus"] == bus, started
        self.summary: dict | None = None

    def stop(self) -> dict:
        """Its summary (``counters``, ``timing``), once it has stopped cleanly."""
        if self.summary is None:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGCONT)  # a test that froze it
                self.proc.send_signal(signal.SIGTERM)
            out, err = self.proc.communicate(timeout=60)
            assert self.proc.returncode == 0 and err == "", (self.proc.returncode, err)
            self.summary = json.loads(out.strip().splitlines()[-1])
        return self.summary


def _ecu_process(
    bus: str, tmp_path: Path, *, ideal: bool = False, extra: tuple[str, ...] = ()
) -> EcuProcess:
    """The ECU of ``SCENARIO`` as a process on ``bus`` (the command ``hilbench run`` would
    start it with, minus ``--supervised``: nobody here is its parent to watch), and
    ``extra`` options."""
    cmd = node_commands(SCENARIO, bus, scenario_file=tmp_path / "ecu.toml", unsafe_ideal_ecu=ideal)[
        "ecu"
    ]
    return EcuProcess(bus, [*cmd, *ECU_ARGS, *extra])


# -- one test body, any ECU -----------------------------------------------------------------


@dataclass
class EcuUnderTest:
    """Where a test's ECU is: ``bus``, whether it is ``external`` to the bench, and its own
    counters at the end (``counters(bench)``: the in-process ECU's, or the process's
    summary once it has stopped)."""

    bus: str
    external: bool
    process: EcuProcess | None = None

    def counters(self, bench: Bench) -> dict:
        if self.process is None:
            return asdict(bench.ecu.counters)
        bench.stop()
        return self.process.stop()["counters"]


@pytest.fixture(
    params=[
        "ours",
        "external-remote",
        pytest.param("external-vcan", marks=pytest.mark.vcan),
    ]
)
def ecu_under_test(request, tmp_path, keyed):
    """The bench's own ECU in this process (python-can's virtual bus), or the ECU as a
    separate process on python-can-remote's server or on vcan0."""
    if request.param == "ours":
        yield EcuUnderTest("virtual:external-ours", external=False)
        return
    if request.param == "external-vcan":
        if not HAVE_VCAN:
            pytest.skip("no vcan0 on this kernel: tests/test_vm.py runs it in tools/vm-run")
        process = _ecu_process("socketcan:vcan0", tmp_path)
        try:
            yield EcuUnderTest("socketcan:vcan0", external=True, process=process)
        finally:
            process.stop()
        return
    with remote_bus("external-ecu") as bus:
        process = _ecu_process(bus, tmp_path)
        try:
            yield EcuUnderTest(bus, external=True, process=process)
        finally:
            process.stop()


@pytest.mark.slow
def test_one_test_body_runs_against_our_ecu_and_an_external_one(bench, ecu_under_test):
    """Written once: the ECU runs, takes the bench's authenticated commands and closes the
    loop through the bench's plant. Oracles: at setpoint 0 and level 0 the PID's output is
    0 V; the step to 0.5 m kicks it to the 24 V limit (the derivative on the error alone is
    3 x 0.5 m / 10 ms = 150 V); and the ECU's own counters: every command accepted."""
    ecu = ecu_under_test
    bench.start(
        realtime=True,
        bus=ecu.bus,
        external_ecu=ecu.external,
        settings=[*SCENARIO_SETTINGS, *VM_STALL_SETTINGS],
    )
    bench.expect("EcuStatus", within=START_S, State="RUN")
    bench.expect("MotorVoltage", within=1.0, Voltage=0.0)
    bench.set_setpoint(0.5)
    kick = bench.expect("MotorVoltage", within=1.0, Voltage=24.0)
    sent = [f for f in bench.frames("LevelSetpoint") if f["Setpoint"] == 0.5]
    assert sent and sent[0]["Mode"] == "AUTO" and sent[0].t < kick.t
    bench.expect("TankLevel", within=60.0 if IN_VM else 20.0, Level=lambda h: h > 0.45)
    assert bench.signal("EcuStatus.FaultRxAuth") == 0
    assert bench.state in ("RUN", "DEGRADED") if IN_VM else bench.state == "RUN"
    counters = ecu.counters(bench)
    assert counters["accepted"]["LevelSetpoint"] > 0
    assert not any(k.startswith("LevelSetpoint:") for k in counters["rejected"]), counters


# -- the bench fixture: what an external ECU needs ------------------------------------------


def test_no_ecu_on_the_bus_is_one_line_naming_the_bus_and_the_frame(tmp_path, keyed):
    with Bench(tmp_path) as bench, pytest.raises(BusOpenError) as err:
        bench.start(
            realtime=True,
            bus="virtual:external-nobody",
            external_ecu=True,
            settings={"run.ecu_wait_s": 0.05},
        )
    assert str(err.value) == (
        "bench.start: no ECU on virtual:external-nobody: no EcuStatus frame in 0.05 s "
        "(run.ecu_wait_s): start the ECU on that bus first"
    )


@pytest.mark.parametrize(
    "kwargs,says",
    [
        ({}, "an external ECU runs against the clock"),
        ({"realtime": True, "unsafe_ideal_ecu": True}, "unsafe_ideal_ecu with an external ECU"),
    ],
)
def test_what_an_external_ecu_cannot_be_given_is_refused(tmp_path, keyed, kwargs, says):
    with Bench(tmp_path) as bench, pytest.raises(ConfigError, match=says):
        bench.start(bus="virtual:external-refused", external_ecu=True, **kwargs)


def test_an_external_ecu_needs_the_key_it_was_started_with(tmp_path, monkeypatch):
    """A bench's own ECU gets a key for the run; an external one has its own, which the
    bench cannot make up: said at once, naming both ways to give it."""
    monkeypatch.delenv("HILBENCH_SECOC_KEY", raising=False)
    with Bench(tmp_path) as bench, pytest.raises(ConfigError) as err:
        bench.start(realtime=True, bus="virtual:external-nokey", external_ecu=True)
    assert str(err.value) == (
        "no SecOC key for the external ECU (run.external_ecu): give ecu.key_file "
        "(--key-file FILE) or $HILBENCH_SECOC_KEY, the key it was started with"
    )


# -- hilbench run --realtime --external-ecu -------------------------------------------------


def _run(args, out, capsys):
    """``hilbench run`` in this process: (exit status, stderr)."""
    status = main([*args, "--out", str(out)])
    return status, capsys.readouterr().err


@pytest.mark.slow
def test_hilbench_run_against_an_external_ecu_process(tmp_path, shared_bus, keyed, capsys):
    """The ECU as a process (the ideal controller, as virtual time's), the plant and the
    tester from ``hilbench run --realtime --external-ecu``: at least two sessions on the
    same ECU (the second's commands are accepted only if its freshness goes on from the
    first's), until one where the host kept up. The JSON says the ECU is external and what
    its frames showed: its period (10 ms, from their intervals) and its states."""
    args = ["run", "--duration", DURATION, "--step-at", STEP_AT]
    assert main([*args, "--out", str(tmp_path / "v")]) == 0
    virtual = run_json(tmp_path / "v" / "run.json")
    ecu = _ecu_process(shared_bus, tmp_path, ideal=True)
    rows, behind, sessions = [], None, 0
    try:
        for i in range(4):
            out = tmp_path / f"r{i}"
            real = [*args, "--realtime", "--external-ecu", "--bus", shared_bus, *VM_STALL_ARGS]
            status, err = _run(real, out, capsys)
            sessions += 1
            if IN_VM and status == 2 and "never reached RUN" in err and i == 0:
                continue  # a cold plant start in the VM: one more try, on warm caches
            assert status == 0, err
            row = run_json(out / "run.json")
            mode = json.loads((out / "run.json").read_text())["mode"]
            assert mode["ecu"] == "external" and mode["bus"] == shared_bus
            rows.append(row)
            behind = host_fell_behind(row, out / row["log"])
            if len(rows) >= 2 and (behind is None or IN_VM):
                break
    finally:
        summary = ecu.stop()
    row = rows[-1]
    assert len(rows) >= 2, [r["ecu"] for r in rows]
    for r in rows:
        observed = r["ecu"]["observed"]
        assert r["ecu"]["external"] is True and r["timing"]["external_ecu"] is True
        assert r["kp"] is None and r["prediction"] is None
        assert r["prediction_reason"] == "the ECU is external: its settings are its own"
        assert "RUN" in [s["state"] for s in observed["states"]]
        assert observed["first_frame_s"] is not None
        assert observed["period_s"] == r["timing"]["ecu_period_s"]
        if IN_VM:  # the emulated CPU overruns: never shorter than the period
            assert observed["period_s"] >= 0.0095
        else:
            assert observed["period_s"] == pytest.approx(0.01, rel=0.02)
        assert r["timing"]["frames_lost"] == {}
    # Every session's commands were the ECU's to take: none refused, a stale freshness above
    # all (a second session starting again from 0 would have been refused as replays). The
    # plant's frames: each session's plant starts its alive counters at 0, so where the
    # session before ended on 0 too (1 time in 16: CI's VM met it) the ECU refuses the new
    # plant's first TankLevel and PumpSpeed as repeated, at most once per later session.
    counters = summary["counters"]
    rejected = counters["rejected"]
    assert set(rejected) <= {"TankLevel:repeated", "PumpSpeed:repeated"}, counters
    assert all(n <= sessions - 1 for n in rejected.values()), (counters, sessions)
    setpoints = sum(r["frames"]["LevelSetpoint"] for r in rows)
    assert counters["accepted"]["LevelSetpoint"] >= setpoints - len(rows)
    if IN_VM or behind is not None:
        assert 0 < row["bus"]["rise_time_s"] < float("inf"), (row["bus"], behind)
    else:
        assert row["bus"]["steady_state"] == pytest.approx(1.0, abs=0.05)
        assert abs(row["bus"]["overshoot_pct"] - virtual["bus"]["overshoot_pct"]) <= 1.5
        assert row["bus"]["settling_time_s"] == pytest.approx(
            virtual["bus"]["settling_time_s"], rel=0.10
        )


@pytest.mark.slow
def test_no_external_ecu_is_one_line_naming_the_bus_exit_2(tmp_path, remote_server, keyed, capsys):
    """The plant starts, the tester waits ``run.ecu_wait_s`` for the ECU's EcuStatus: none."""
    status, err = _run(
        ["run", "--realtime", "--external-ecu", "--bus", remote_server, "--ecu-wait", "0.5"],
        tmp_path,
        capsys,
    )
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(
        f"hilbench run: error: --external-ecu: no ECU on {remote_server}: no EcuStatus frame "
        "in 0.5 s (run.ecu_wait_s)"
    )


def _wait_for_frame(bus_spec: str, frame_id: int, deadline_s: float = 60.0) -> None:
    deadline = time.monotonic() + deadline_s
    with open_bus(bus_spec) as bus:
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is not None and msg.arbitration_id == frame_id:
                return
    pytest.fail(f"no frame 0x{frame_id:X} on {bus_spec} in {deadline_s} s")


class _Mailbox(threading.Thread):
    """A CAN controller whose CPU stopped: once ``frozen`` is set, it goes on sending the
    last ``MotorVoltage`` and ``EcuStatus`` frames it saw on ``bus_spec`` every 10 ms, byte
    for byte (cyclic transmission in hardware), until ``done``."""

    IDS = (0x100, 0x300)  # MotorVoltage, EcuStatus

    def __init__(self, bus_spec: str) -> None:
        super().__init__(daemon=True)
        self.bus = open_bus(bus_spec)
        self.frozen = threading.Event()
        self.done = threading.Event()
        self.sent = 0

    def run(self) -> None:
        last = {}
        try:
            while not self.frozen.is_set():
                msg = self.bus.recv(timeout=0.05)
                if msg is not None and msg.arbitration_id in self.IDS:
                    last[msg.arbitration_id] = msg
            time.sleep(0.05)  # what the ECU sent as it froze has arrived
            while True:
                msg = self.bus.recv(timeout=0)
                if msg is None:
                    break
                if msg.arbitration_id in self.IDS:
                    last[msg.arbitration_id] = msg
            while not self.done.wait(0.01):
                for msg in last.values():
                    self.bus.send(msg)
                    self.sent += 1
        finally:
            self.bus.shutdown()


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="no SIGSTOP")
@pytest.mark.parametrize("resent", [False, True], ids=["silent", "last-frames-resent"])
def test_an_external_ecu_that_stops_mid_run_is_exit_status_3(
    tmp_path, remote_server, keyed, resent
):
    """``kill -STOP`` of the external ECU once the run's plant is up: the stall watch names
    it, exit status 3, one line. Also where its controller goes on resending its last
    frames (``_Mailbox``): their alive counter no longer moves, so they are no sign of
    life (taken as life, they kept the run going until it gave up waiting for RUN a
    minute later: exit 2, the wrong diagnosis)."""
    ecu = _ecu_process(remote_server, tmp_path)
    mailbox = _Mailbox(remote_server) if resent else None
    if mailbox is not None:
        mailbox.start()
    run = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "run", "--realtime", "--external-ecu",
         "--bus", remote_server, "--duration", "300", "--out", str(tmp_path / "out")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        _wait_for_frame(remote_server, 0x110)  # TankLevel: the run's plant is stepping
        os.kill(ecu.proc.pid, signal.SIGSTOP)
        if mailbox is not None:
            mailbox.frozen.set()
        _, err = run.communicate(timeout=120)
        assert run.returncode == 3, err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith(
            "hilbench run: error: external ecu stopped stepping: no valid MotorVoltage/EcuStatus "
            "frame since "
        ), lines[0]
        if mailbox is not None:
            assert mailbox.sent > 0  # the frames went on: the run stopped all the same
    finally:
        if mailbox is not None:
            mailbox.done.set()
            mailbox.join(timeout=5)
        if run.poll() is None:
            run.kill()
            run.communicate()
        ecu.stop()


def test_a_new_session_goes_on_from_the_last_ones_freshness_and_counter():
    """An ECU that runs on between sessions keeps the last command's freshness (it refuses
    older ones: replays) and alive counter (it refuses the same one again): a session that
    ``resume``s from the last freshness is taken whole. 21 frames, then a new codec:
    its first frame has Counter 21 mod 16 = 5 and Freshness 22 (its low 8 bits in the
    frame), decoded by cantools, and the ECU's receiver takes every frame of both."""
    import cantools

    import pump_dbc
    from conftest import DBC

    key = bytes.fromhex(KEY_HEX)
    db = pump_dbc.load(DBC)
    values = {"Setpoint": 0.5, "Mode": 1}
    first = pump_dbc.FrameCodec(db, "LevelSetpoint", key=key)
    frames = [first.encode(dict(values)) for _ in range(21)]
    second = pump_dbc.FrameCodec(db, "LevelSetpoint", key=key)
    second.resume(first.freshness)
    frames += [second.encode(dict(values)) for _ in range(3)]
    decoded = cantools.database.load_file(str(DBC)).get_message_by_name("LevelSetpoint")
    signals = decoded.decode(bytes(frames[21]), decode_choices=False)
    assert (signals["Counter"], signals["Freshness"]) == (5, 22)
    receiver = pump_dbc.E2EReceiver(pump_dbc.FrameCodec(db, "LevelSetpoint", key=key))
    statuses = [receiver.check(f) for f in frames]
    assert statuses[0] is pump_dbc.E2EStatus.INITIAL
    assert all(s is pump_dbc.E2EStatus.OK for s in statuses[1:]), statuses


# -- an ECU process restarted: its freshness kept, or not ------------------------------------

SETPOINT_ID, STATUS_ID = 0x200, 0x300


def _commands(out: Path) -> list:
    """The LevelSetpoint frames of the run in ``out``, from its log."""
    import can

    row = run_json(out / "run.json")
    with can.LogReader(str(out / row["log"])) as reader:
        return [m for m in reader if m.arbitration_id == SETPOINT_ID]


def _replay_until(bus_spec: str, frames: list, status: str, deadline_s: float = 60.0) -> None:
    """Send ``frames`` (an attacker who recorded them) and wait for the ECU's EcuStatus to
    show ``status`` (``"FaultRxFreshness"``: it refused one as a replay; ``"AUTO"``: it
    took one): the ECU has seen them before it is stopped."""
    import can
    import cantools

    from conftest import DBC

    decode = cantools.database.load_file(str(DBC)).get_message_by_name("EcuStatus").decode
    with open_bus(bus_spec) as bus:
        for msg in frames:
            bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                 is_extended_id=False))  # fmt: skip
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is None or msg.arbitration_id != STATUS_ID:
                continue
            signals = decode(msg.data, decode_choices=False)
            if (status == "AUTO" and signals["Mode"] == 1) or signals.get(status) == 1:
                return
    pytest.fail(f"the ECU's EcuStatus never showed {status} in {deadline_s} s")


@pytest.mark.slow
@pytest.mark.skipif(IN_VM, reason="about the ECU process's file, not the bus: the host's")
def test_an_ecu_restarted_with_its_freshness_file_refuses_replays_and_takes_the_bench(
    tmp_path, remote_server, keyed, capsys
):
    """``python -m firmware_sim --freshness-file FILE``, as a real ECU keeps its freshness in
    non-volatile memory. A session of the bench; the ECU stops; FILE holds the freshness of
    the last command, the same the bench kept on its side (an independent record: the
    tester's). Restarted with FILE, the ECU refuses session one's commands played again by
    an attacker (stale freshness) and takes every command of the bench's next session.
    Restarted without it (the contrast), it takes the attacker's replay."""
    from hilbench.realtime import freshness_state_path
    from pump_dbc import secoc

    kept = tmp_path / "ecu-freshness"
    option = ("--freshness-file", str(kept))
    run = ["run", "--realtime", "--external-ecu", "--bus", remote_server,
           "--duration", DURATION, "--step-at", STEP_AT]  # fmt: skip
    ecu = _ecu_process(remote_server, tmp_path, extra=option)
    try:
        status, err = _run(run, tmp_path / "s1", capsys)
        assert status == 0, err
    finally:
        first = ecu.stop()["counters"]
    recorded = _commands(tmp_path / "s1")
    bench_side = secoc.read_freshness(freshness_state_path(bytes.fromhex(KEY_HEX)))
    assert first["rejected"] == {} and first["accepted"]["LevelSetpoint"] > 5, first
    assert secoc.read_freshness(kept) == bench_side > 5

    ecu = _ecu_process(remote_server, tmp_path, extra=option)
    try:
        _replay_until(remote_server, recorded[:5], "FaultRxFreshness")
        status, err = _run(run, tmp_path / "s2", capsys)
        assert status == 0, err
    finally:
        second = ecu.stop()["counters"]
    assert second["rejected"] == {"LevelSetpoint:stale_freshness": 5}, second
    sent = len(_commands(tmp_path / "s2"))
    assert sent - 1 <= second["accepted"]["LevelSetpoint"] <= sent, (second, sent)
    assert secoc.read_freshness(kept) == secoc.read_freshness(
        freshness_state_path(bytes.fromhex(KEY_HEX))
    )

    ecu = _ecu_process(remote_server, tmp_path)  # no file: it starts from 0
    try:
        _replay_until(remote_server, recorded[:5], "AUTO")
    finally:
        contrast = ecu.stop()["counters"]
    # Stopped once its status says it took one (how many of the five it had read by then
    # is the host's scheduling: all of them here, one in CI under load): none refused.
    assert contrast["rejected"] == {} and contrast["accepted"]["LevelSetpoint"] >= 1, contrast


def test_a_freshness_file_that_holds_something_else_is_one_line(tmp_path):
    """``--freshness-file`` naming a file of another kind: exit status 2, one line naming
    the option and the file, before the process opens a bus."""
    bad = tmp_path / "fresh"
    bad.write_text("not a number\n")
    proc = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--bus", "virtual:x", "--freshness-file", str(bad)],
        capture_output=True,
        text=True,
        env={**os.environ, "HILBENCH_SECOC_KEY": KEY_HEX},
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"firmware_sim: error: --freshness-file {bad}: not a freshness value "
        "(delete it to start from 0)"
    ]
