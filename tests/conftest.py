"""Shared fixtures: one run of the paper suite for the tests that read its outputs, and a
guard that fails any test which leaves a python-can bus open (python-can's own conftest
does the same)."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can.interfaces.virtual
import can.util
import pytest

import hilbench.vbus
from hilbench.cli import main

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "pump.dbc"

#: Inside tools/vm-run: an emulated CPU, so real-time bounds are loose there (see test_back2back).
IN_VM = os.environ.get("HILBENCH_IN_VM") == "1"
#: The harness's stall detection (``run.stall_timeout_s``, 1 s) inside the VM: its single
#: emulated CPU on a loaded host can go more than a second without scheduling a node (a
#: CI-like run beside four busy processes: the plant silent 1.09 s, 34 s into a run). The
#: VM's tests are about behaviour; stalls are tested on the host (test_safety's SIGSTOP).
VM_STALL_SETTINGS = [("run.stall_timeout_s", 10.0)] if IN_VM else []
VM_STALL_ARGS = [a for k, v in VM_STALL_SETTINGS for a in ("--set", f"{k}={v:g}")]
#: Linux SocketCAN's vcan0 is here (inside tools/vm-run; not on kernels without CAN).
HAVE_VCAN = Path("/sys/class/net/vcan0").exists()


#: The key the virtual-time bench and a PumpEcu built without one use (public, by design).
BENCH_KEY = bytes.fromhex("190d8d990e431dc70285761c83517d50")


def oracle_cmac(key, data):
    """AES-CMAC straight from ``cryptography`` (checked against RFC 4493 in test_secoc)."""
    from cryptography.hazmat.primitives.ciphers import algorithms
    from cryptography.hazmat.primitives.cmac import CMAC

    c = CMAC(algorithms.AES(key))
    c.update(bytes(data))
    return c.finalize()


def sender_frame(name, t, db=None, *, key=BENCH_KEY, strict=True, **values):
    """A frame of message ``name`` as another node would send it, at ``t``: encoded by
    cantools from ``db`` (default pump.dbc), unset signals 0, and where the message has an
    E2E CRC, that CRC computed by cantools' own ``compute_profile2_crc`` (an oracle
    independent of ``pump_dbc``'s). A SecOC-secured message (``Freshness`` and ``Mac``) is
    signed here, as the DBC's comment says, with ``key``: ``Freshness`` is the whole
    freshness value (default 1, the first a sender sends), its low 8 bits go in the frame,
    and ``Mac`` (unless given) is the first 3 bytes of the CMAC over SecOCDataID (2 bytes),
    bytes 0-3 and the 32-bit freshness, big endian."""
    from cantools.autosar import compute_profile2_crc

    db = db or _db()
    m = db.get_message_by_name(name)
    secured = "Mac" in {s.name for s in m.signals}
    freshness = values.pop("Freshness", 1) if secured else None
    mac = values.pop("Mac", None) if secured else None
    signals = {s.name: 0 for s in m.signals} | values
    if secured:
        signals["Freshness"] = freshness & 0xFF
        signals["Mac"] = 0
    data = bytearray(m.encode(signals, strict=strict))
    if "Crc" in signals:
        n = m.dbc.attributes["SecOCPayloadLength"].value if secured else len(data)
        data[0] = compute_profile2_crc(bytes(data[:n]), m.dbc.attributes["E2EDataID"].value)
    if secured:
        data_id = m.dbc.attributes["SecOCDataID"].value
        auth = data_id.to_bytes(2, "big") + bytes(data[:4]) + freshness.to_bytes(4, "big")
        data[5:8] = oracle_cmac(key, auth)[:3] if mac is None else mac.to_bytes(3, "big")
    return can.Message(timestamp=t, arbitration_id=m.frame_id, is_extended_id=False, data=data)


class Commander:
    """A legitimate sender of ``LevelSetpoint`` (``sender_frame``), its alive counter and
    freshness going up by one per frame, as a tester's do."""

    def __init__(self, db=None, key=BENCH_KEY, freshness=0):
        self.db, self.key, self.freshness, self.counter = db, key, freshness, 0

    def frame(self, t, **values):
        self.freshness += 1
        frame = sender_frame(
            "LevelSetpoint",
            t,
            self.db,
            key=self.key,
            Counter=self.counter,
            Freshness=self.freshness,
            **values,
        )
        self.counter = (self.counter + 1) % 16
        return frame


_DB = None


def _db():
    global _DB
    if _DB is None:
        import cantools

        _DB = cantools.database.load_file(str(DBC), strict=True)
    return _DB


def run_json(path):
    return json.loads(path.read_text())["runs"][0]


#: A comparison with virtual time assumes the host ran the loop as virtual time does:
#:
#: - every control cycle used the sample of its own cycle. When the host wakes the plant
#:   late, the ECU acts on the previous sample (a stale command, counted from the traffic).
#:   Measured here (PID 12/15/3, 10 ms, about 220 commands): with up to 2 stale commands
#:   the overshoot stayed within 1 point of virtual time; with 70 or more (a loaded host)
#:   it was off by 1 to 26 points;
#: - the derivative kick lasted one period. The paper's D on the error makes the first
#:   command after the step 312 V, against about 12 V for the next; it is held until the
#:   next voltage frame, so the overshoot follows that one interval: measured on the
#:   remote bus, a kick 9.29 ms long (0.71 ms short) gave 3.7 points less overshoot than
#:   virtual time, one 9.98 ms long 0.1 point more, with no stale command in either. In
#:   12 runs (2026-12-13) the overshoot moved 5.7 points per ms of kick error (kicks
#:   9.93-10.16 ms, overshoot -0.27 to +0.92 points); a CI run whose kick passed a 0.2 ms
#:   gate, with 2 stale commands, was 1.50 points off. Held within 0.1 ms, the kick
#:   accounts for at most 0.6 points; 8 of those 12 runs were within it.
#:
#: The kick was also short for a reason of the bench's own: with the step at a sampling
#: instant (0.3 s), the step, level and speed frames went out at once, and the kick frame,
#: queued behind them, came 0.05-0.5 ms late (kicks 9.47-9.95 ms, overshoot 0.2 to 2.4
#: points low, in 8 runs on the remote bus). With the step 5 ms off the grid (STEP_AT),
#: 8 runs gave kicks of 9.94-10.02 ms and overshoot within 0.31 points of virtual time.
#:
#: On a shared 2-core machine the host sometimes falls behind, and the run is tried again.
STEP_AT = "0.305"
MAX_STALE = 0.01
MAX_KICK_ERROR_S = 0.0001


def kick_width_s(log, period_s=0.01):
    """How long the first voltage command after the setpoint step was held: the interval
    to the next MotorVoltage frame, from the candump log (decoded with cantools)."""
    import can
    import cantools

    db = cantools.database.load_file(str(DBC))
    setpoint = db.get_message_by_name("LevelSetpoint")
    voltage = db.get_message_by_name("MotorVoltage").frame_id
    before, stepped, times = None, False, []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == setpoint.frame_id:
                value = setpoint.decode(msg.data)["Setpoint"]
                stepped |= before is not None and value != before
                before = value
            elif stepped and msg.arbitration_id == voltage:
                times.append(msg.timestamp)
                if len(times) == 2:
                    return times[1] - times[0]
    return math.nan


def host_fell_behind(row, log, *, kick_tol_s=MAX_KICK_ERROR_S, max_overruns=0):
    """Why a real-time run is no fair comparison with virtual time, from its own traffic
    (``None`` if the host kept up): more than ``MAX_STALE`` stale commands, a derivative
    kick more than ``kick_tol_s`` off one period, more ECU overruns than ``max_overruns``,
    or, through a gateway, frames forwarded more than 1 ms late at the 99th percentile."""
    t = row["timing"]
    stale = t["stale_commands"] / max(t["sensor_to_actuator_latency_us"]["n"], 1)
    kick = kick_width_s(log)
    overruns = t.get("ecu_overruns") or 0  # None when attached: the ECU is not ours to ask
    wire = row.get("wire") or {}
    late_us = (wire.get("lateness_us") or {}).get("p99") if wire.get("gateway") else None
    why = f"{100 * stale:.1f} % stale, kick {kick * 1e3:.2f} ms, {overruns} ECU overruns"
    if late_us is not None:
        why += f", gateway p99 {late_us:.0f} us late"
    kept_up = (
        stale <= MAX_STALE
        and abs(kick - 0.01) <= kick_tol_s
        and overruns <= max_overruns
        and (late_us is None or late_us <= 1000)
    )
    return None if kept_up else why


def realtime_run(args, out, tries=5):
    """Run the real-time leg until the host kept up (``host_fell_behind``: at most 1 % stale
    commands, the kick within 0.1 ms of a period, no control cycle skipped), up to
    ``tries`` times; skip, saying why, if it never did. The caller then checks the bounds.

    The real-time leg runs the ideal ECU (``--unsafe-ideal-ecu``): the callers compare it
    with virtual time's, which is the model's ideal controller, on bounds and a derivative
    kick (its width, above) measured for that controller; the safe default's 24 V limit
    clips the kick and would make it another loop (tests/test_safety.py tests that one)."""
    why = []
    for i in range(tries):
        argv = [*args, "--realtime", "--unsafe-ideal-ecu", "--out", str(out / f"try{i}")]
        assert main(argv) == 0
        row = run_json(out / f"try{i}" / "run.json")
        behind = host_fell_behind(row, out / f"try{i}" / row["log"])
        if behind is None:
            row["_dir"] = str(out / f"try{i}")
            return row
        why.append(behind)
    pytest.skip(f"host too busy for a real-time comparison in {tries} tries: {'; '.join(why)}")


#: The config files python-can reads (``~/.canrc``, ...), for the tests that write one.
CAN_CONFIG_FILES = list(can.util.CONFIG_FILES)


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch):
    """No python-can configuration of the person running the tests (their ``~/.canrc``,
    their ``CAN_INTERFACE``): a real-time run without ``--bus`` would take its bus from it."""
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(autouse=True)
def no_leaked_buses():
    yield
    leaked = dict(hilbench.vbus._channels)
    leaked_virtual = {k: v for k, v in can.interfaces.virtual.channels.items() if v}
    hilbench.vbus._channels.clear()
    assert not leaked, f"test left hilbench buses open: {leaked}"
    assert not leaked_virtual, f"test left python-can virtual buses open: {leaked_virtual}"


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """``hilbench paper`` at the paper preset (1 ms), run once through the CLI."""
    out = tmp_path_factory.mktemp("paper")
    status = main(["paper", "--out", str(out), "--jobs", "2"])
    assert status == 0
    data = json.loads((out / "paper.json").read_text())
    return out, data


@contextmanager
def remote_bus(channel: str) -> Iterator[str]:
    """python-can-remote's server on a free loopback port (nothing listens beyond
    127.0.0.1: its default is 0.0.0.0), for as long as the block lasts; yields the
    ``remote:`` bus spec."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "can_remote",
            "-i",
            "virtual",
            "-c",
            channel,
            "-H",
            "127.0.0.1",
            "-p",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("python-can-remote's server did not come up") from None
                time.sleep(0.1)
        yield f"remote:ws://127.0.0.1:{port}/"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture
def remote_server():
    with remote_bus("remote-test") as spec:
        yield spec


def scenario_1ms(name, settings=()):
    """A bench run named ``name`` with no gains, the ECU at 1 ms with its task at the
    sensors' sample and the sensors at the DBC's 10 ms (the tests' common loop), then
    ``settings`` (dotted path, value) on top."""
    from hilbench.scenario import Scenario

    return Scenario(name=name).with_settings(
        [
            ("ecu.kp", 0.0),
            ("ecu.ki", 0.0),
            ("ecu.kd", 0.0),
            ("ecu.period_s", 0.001),
            ("ecu.phase_s", 0.0),
            ("sensors.level_period_s", 0.01),
            ("sensors.speed_period_s", 0.01),
            *settings,
        ]
    )


@pytest.fixture(
    params=[
        "remote",
        pytest.param("vcan", marks=pytest.mark.vcan),
    ]
)
def shared_bus(request):
    """A bus that separate processes share, as a bus spec: python-can-remote's server on
    loopback (any machine), or vcan0 where it exists (tests/test_vm.py runs these inside
    tools/vm-run)."""
    if request.param == "vcan":
        if not HAVE_VCAN:
            pytest.skip("no vcan0 on this kernel: tests/test_vm.py runs it in tools/vm-run")
        yield "socketcan:vcan0"
        return
    with remote_bus(request.node.module.__name__.removeprefix("test_")) as spec:
        yield spec


def readline_within(proc, timeout_s: float) -> str:
    """The process's next stdout line, or fail (having killed it, with its stderr) after
    ``timeout_s``: ``readline`` alone blocks as long as the process lives."""
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not lines or not lines[0]:
        proc.kill()
        pytest.fail(f"no line from {proc.args[:3]} within {timeout_s} s: {proc.stderr.read()}")
    return lines[0]
