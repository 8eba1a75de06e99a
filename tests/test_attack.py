"""An attacker on the bus against the authenticated commands: in virtual time through the
``bench`` fixture, and in real time against the node processes on a shared bus
(python-can-remote's on loopback, and vcan0 inside ``tools/vm-run``: tests/test_vm.py).

The attacker holds no key. It sends random frames on every id the DBC has (and others),
floods the command id, forges counters (a captured command with another counter, its E2E
CRC made right again: CRC and counter are no secret) and replays captured authentic
commands. The ECU must never change its setpoint or mode, never leave FAILSAFE through a
forged RESET, never raise; it must count every frame it refused; and the legitimate tester
must keep control throughout. The attack is seeded: the same frames every run.
"""

from __future__ import annotations

import json
import random
import threading
import time
from dataclasses import dataclass

import can
import cantools
import pytest
from cantools.autosar import compute_profile2_crc

from conftest import DBC, IN_VM, VM_STALL_ARGS
from firmware_sim import EcuState, Mode
from hilbench.cli import main
from nodekit import open_bus

DB = cantools.database.load_file(str(DBC), strict=True)
SETPOINT = DB.get_message_by_name("LevelSetpoint")
IDS = [m.frame_id for m in DB.messages] + [0x000, 0x201, 0x7FF]


def _forge_counter(data: bytes, counter: int) -> bytes:
    """A captured command with another alive counter and its CRC fixed: all an attacker
    without the key can make of it."""
    out = bytearray(data)
    out[1] = (out[1] & 0xF0) | counter
    out[0] = compute_profile2_crc(bytes(out[:4]), SETPOINT.dbc.attributes["E2EDataID"].value)
    return bytes(out)


def _forge_command(rng: random.Random, mode: int) -> bytes:
    """A command with a valid E2E CRC, any setpoint, the wanted mode and a guessed MAC."""
    values = {
        "Crc": 0,
        "Counter": rng.randrange(16),
        "Mode": mode,
        "Setpoint": rng.uniform(-13, 13),
        "Freshness": rng.randrange(256),
        "Mac": rng.randrange(1 << 24),
    }
    data = bytearray(SETPOINT.encode(values))
    data[0] = compute_profile2_crc(bytes(data[:4]), SETPOINT.dbc.attributes["E2EDataID"].value)
    return bytes(data)


def _attack(rng: random.Random, captured: list[bytes]) -> list[tuple[int, bytes]]:
    """One burst: random frames on every id, a flood of forged commands (AUTO 735 m as
    cangen made, OPEN_LOOP, RESET), every captured command replayed and forged counters."""
    burst = [(i, rng.randbytes(rng.randrange(9))) for i in IDS]
    burst += [(SETPOINT.frame_id, rng.randbytes(8)) for _ in range(10)]
    burst += [(SETPOINT.frame_id, _forge_command(rng, rng.randrange(4))) for _ in range(10)]
    burst += [(SETPOINT.frame_id, data) for data in captured]
    burst += [(SETPOINT.frame_id, _forge_counter(data, rng.randrange(16))) for data in captured]
    return burst


def _msg(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)


def _command_refusals(rejected: dict[str, int]) -> int:
    return sum(v for k, v in rejected.items() if k.startswith("LevelSetpoint:"))


@pytest.mark.slow
def test_an_attacker_in_virtual_time_never_takes_the_commands(bench):
    bench.start()
    bench.set_setpoint(0.5, "AUTO")
    bench.advance(1.0)
    ecu = bench.ecu
    rng = random.Random(20261216)
    sent_commands = 0
    for _ in range(100):  # 1 s of bursts, one every 10 ms
        captured = [data for _, data in bench.payloads("LevelSetpoint")][-20:]
        for frame_id, data in _attack(rng, captured):
            bench.send_frame(_msg(frame_id, data))
            sent_commands += frame_id == SETPOINT.frame_id
        bench.advance(0.01)
        assert (ecu.setpoint_m, ecu.mode) == (0.5, Mode.AUTO)
        assert ecu.counters.resets == 0
    # Every forged, replayed or random command was refused and counted; the rest (random
    # frames on the sensors' ids) are the sensors' problem, counted there.
    rejected = ecu.counters.rejected
    assert _command_refusals(rejected) == sent_commands
    assert rejected["LevelSetpoint:auth_failed"] > 0
    assert rejected["LevelSetpoint:stale_freshness"] > 0
    assert rejected["LevelSetpoint:wrong_crc"] > 0
    status = bench.frames("EcuStatus")
    assert any(f["FaultRxAuth"] == 1 for f in status)
    assert any(f["FaultRxFreshness"] == 1 for f in status)
    # The tester keeps control: a new setpoint is taken at once, attack or not.
    bench.set_setpoint(1.0)
    bench.advance(0.2)
    assert (ecu.setpoint_m, ecu.mode) == (1.0, Mode.AUTO)


@pytest.mark.slow
def test_a_forged_reset_never_leaves_a_latched_failsafe(bench):
    """OPEN_LOOP 5 V fills the tank past high-high (0.6 m): FAILSAFE, latched. Replayed and
    forged RESETs (with the legitimate RESET captured from before) never clear it; the
    tester's own RESET does."""
    bench.start(settings={"ecu.monitors.high_high_m": 0.6})
    bench.set_setpoint(0.0, "RESET")  # a RESET the attacker will capture
    bench.advance(0.2)
    bench.set_setpoint(5.0, "OPEN_LOOP")
    bench.advance(3.0)
    ecu = bench.ecu
    assert ecu.state is EcuState.FAILSAFE
    resets = ecu.counters.resets
    rng = random.Random(3)
    captured = [data for _, data in bench.payloads("LevelSetpoint")]
    for _ in range(50):
        for frame_id, data in _attack(rng, captured):
            bench.send_frame(_msg(frame_id, data))
        for _ in range(5):
            bench.send_frame(_msg(SETPOINT.frame_id, _forge_command(rng, int(Mode.RESET))))
        bench.advance(0.01)
        assert ecu.state is EcuState.FAILSAFE and ecu.counters.resets == resets
    bench.set_setpoint(0.0, "STOP")
    bench.advance(5.0)  # the tank drains below high-high at 0 V
    bench.set_setpoint(0.0, "RESET")
    bench.advance(0.1)
    assert ecu.counters.resets == resets + 1 and ecu.state is not EcuState.FAILSAFE


#: In the VM (an emulated CPU) the plant runs late by more than the fail-safe ECU's 50 ms
#: level deadline, which it rightly takes for a lost sensor; this test is about the
#: commands, so there the deadline is 0.5 s, said on the command line (as test_back2back).
VM_ARGS = ["--ecu-level-timeout", "0.5", *VM_STALL_ARGS] if IN_VM else []


STATUS_ID = DB.get_message_by_name("EcuStatus").frame_id
LEVEL_ID = DB.get_message_by_name("TankLevel").frame_id


@dataclass
class _Attacked:
    """One real-time run with the attacker on its bus: what the attacker sent."""

    status: int
    commands: int
    sent_status: set[bytes]  #: the attacker's frames on EcuStatus' id
    errors: list[BaseException]


def _attacked_run(spec: str, out) -> _Attacked:
    stop = threading.Event()
    done = _Attacked(status=-1, commands=0, sent_status=set(), errors=[])

    def attacker() -> None:
        """Listens; from the ECU's first status frame and the plant's first level frame (both
        up), attacks every 100 ms for 1 s: inside the run, which lasts 1.5 s after the step
        (3 s in the VM)."""
        rng = random.Random(99)
        try:
            with open_bus(spec) as bus:
                captured: list[bytes] = []
                until = None
                heard: set[int] = set()
                while not stop.is_set():
                    while (msg := bus.recv(0)) is not None:
                        if msg.arbitration_id == SETPOINT.frame_id and len(msg.data) == 8:
                            captured.append(bytes(msg.data))
                        heard.add(msg.arbitration_id)
                    # Both nodes up before the first forged frame (in the VM the plant may
                    # start seconds after the ECU): the harness tells a silent node by its
                    # frames' ids, and the attacker's frames on the plant's ids would stand
                    # in for a plant that has not sent yet.
                    if {STATUS_ID, LEVEL_ID} <= heard and captured and until is None:
                        until = time.monotonic() + 1.0
                    if until is not None and time.monotonic() < until:
                        for frame_id, data in _attack(rng, captured[-5:]):
                            bus.send(_msg(frame_id, data))
                            done.commands += frame_id == SETPOINT.frame_id
                            if frame_id == STATUS_ID:
                                done.sent_status.add(data)
                    time.sleep(0.1)
        except BaseException as err:  # reported by the test
            done.errors.append(err)

    thread = threading.Thread(target=attacker, daemon=True)
    thread.start()
    try:
        done.status = main(
            [
                "run",
                "--realtime",
                "--bus",
                spec,
                "--duration",
                "3" if IN_VM else "1.5",
                "--step-at",
                "0.5",
                "--out",
                str(out),
                *VM_ARGS,
            ]
        )
    finally:
        stop.set()
        thread.join(timeout=10)
    return done


@pytest.mark.slow
def test_an_attacker_on_a_shared_bus_in_real_time(tmp_path, shared_bus, capsys):
    """The bench's real-time run with the plant and the ECU as processes on a shared bus,
    a key of the run's own; the attacker is one more node on that bus. What the ECU
    refused is in its process's counters, in the run's JSON. In the VM a cold start
    (interpreter, numpy, scipy over 9p, a loaded host) can outlast the minute a run waits
    for the ECU to run: then one more try, on warm caches (as test_back2back does)."""
    for attempt in range(2 if IN_VM else 1):
        out = tmp_path / f"try{attempt}"
        done = _attacked_run(shared_bus, out)
        if done.status != 2 or "never reached RUN" not in capsys.readouterr().err:
            break
    assert not done.errors, done.errors
    assert done.status == 0
    row = json.loads((out / "run.json").read_text())["runs"][0]
    ecu = row["ecu"]
    assert done.commands > 0
    assert ecu["resets"] == 0
    assert ecu["rejected"].get("LevelSetpoint:auth_failed", 0) > 0
    assert ecu["rejected"].get("LevelSetpoint:stale_freshness", 0) > 0
    # Each command on the bus was either the attacker's (every one refused) or the
    # tester's: taken once the ECU was up (the tester starts before the node processes; the
    # ECU may take some queued before its first status frame; one may go out as it stops).
    with can.LogReader(str(out / row["log"])) as reader:
        frames = list(reader)
    assert _command_refusals(ecu["rejected"]) == done.commands
    ecu_up = next(m.timestamp for m in frames if m.arbitration_id == STATUS_ID)
    tester_frames = sum(1 for m in frames if m.arbitration_id == SETPOINT.frame_id) - done.commands
    before = sum(
        1 for m in frames if m.arbitration_id == SETPOINT.frame_id and m.timestamp < ecu_up
    )
    assert tester_frames - before - 1 <= ecu["accepted"]["LevelSetpoint"] <= tester_frames
    # The ECU's own status frames: AUTO from its first command on, never a RESET's STOP.
    modes = [
        DB.decode_message(STATUS_ID, m.data, decode_choices=False)["Mode"]
        for m in frames
        if m.arbitration_id == STATUS_ID and bytes(m.data) not in done.sent_status
    ]
    first = modes.index(int(Mode.AUTO))
    assert set(modes[first:]) == {int(Mode.AUTO)}
    if not IN_VM:  # the emulated CPU cannot hold the loop: behaviour there, not the level
        assert row["bus"]["steady_state"] == pytest.approx(1.0, abs=0.2)
