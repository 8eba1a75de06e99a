"""Faults applied by the gateway (``hilbench.faults.GatewayFaults``), as in real time.

The unit tests drive ``GatewayFaults.apply`` with hand-made instants (no clock): which
frames a window hits, what a rewritten frame holds, decided from the seed. Oracles:
frames encoded by cantools with cantools' own profile-2 CRC (``conftest.sender_frame``),
decoded back by cantools; the seeded draws recomputed here with ``random.Random``. The
gateway test sends through a real ``Gateway`` on python-can virtual buses and counts.
"""

from __future__ import annotations

import random
import threading
import time

import can
import cantools
import pytest
from cantools.autosar import compute_profile2_crc

from conftest import DBC, sender_frame
from hilbench.faults import GatewayFaults, parse_fault
from hilbench.gateway import Gateway, open_gateway_bus
from nodekit import parse_bus_spec

DB = cantools.database.load_file(str(DBC))
LEVEL = DB.get_message_by_name("TankLevel")
VOLTAGE = DB.get_message_by_name("MotorVoltage")
DATA_ID = LEVEL.dbc.attributes["E2EDataID"].value
MS = 1_000_000


def faults(*specs: str, step=lambda: None) -> GatewayFaults:
    return GatewayFaults([parse_fault(s) for s in specs], DB, step_time=step)


def level(i: int, value: float = 0.5) -> can.Message:
    """The i-th TankLevel frame as the plant sends it (alive counter i mod 16)."""
    return sender_frame("TankLevel", 0.0, Level=value, Counter=i % 16)


def crc_ok(msg: can.Message) -> bool:
    return msg.data[0] == compute_profile2_crc(bytes(msg.data), DATA_ID)


def test_a_window_hits_the_frames_received_in_it_in_the_gateways_time():
    f = faults("drop:TankLevel@0.1-0.2")
    kept = [i for i in range(30) if f.apply(i * 10 * MS, level(i))[0] is not None]
    assert kept == [*range(10), *range(20, 30)]  # 100 ms .. 190 ms dropped: frames 10-19
    assert f.report()[0]["dropped"] == 10


def test_other_messages_pass_untouched():
    f = faults("crc:TankLevel")
    speed = sender_frame("PumpSpeed", 0.0, Speed=10)
    out, at = f.apply(5 * MS, speed)
    assert out is not None and bytes(out.data) == bytes(speed.data) and at == 5 * MS


def test_drop_with_p_draws_from_the_faults_own_seed():
    f = faults("drop:TankLevel:p=0.3,seed=7")
    rng = random.Random("7/0")  # the fault's index in the plan is 0
    expected = [i for i in range(200) if not rng.random() < 0.3]
    kept = [i for i in range(200) if f.apply(i * MS, level(i))[0] is not None]
    assert kept == expected and 0 < len(kept) < 200


def test_crc_fault_frames_fail_cantools_crc_and_counter_fault_repeats_the_last_counter():
    crc = faults("crc:TankLevel")
    out, _ = crc.apply(0, level(3))
    assert out is not None and not crc_ok(out)
    stuck = faults("counter:TankLevel@0.05-")
    counters = []
    for i in range(10):
        out, _ = stuck.apply(i * 10 * MS, level(i))
        assert out is not None and crc_ok(out)  # stale data, correctly signed
        counters.append(LEVEL.decode(out.data)["Counter"])
    assert counters == [0, 1, 2, 3, 4, 4, 4, 4, 4, 4]


def test_freeze_holds_the_first_payload_with_fresh_counters_and_crcs():
    f = faults("freeze:TankLevel@0.02-0.05")
    seen = []
    for i in range(7):
        out, _ = f.apply(i * 10 * MS, level(i, value=0.1 * i))
        assert out is not None and crc_ok(out)
        d = LEVEL.decode(out.data)
        seen.append((round(d["Level"], 3), d["Counter"]))
    assert seen == [(0.0, 0), (0.1, 1), (0.2, 2), (0.2, 3), (0.2, 4), (0.5, 5), (0.6, 6)]
    assert f.report()[0]["frozen_samples"] == 3


def test_delay_says_when_the_frame_goes_on():
    f = faults("delay:TankLevel:0.02@0-0.1")
    assert f.apply(10 * MS, level(1))[1] == 30 * MS
    assert f.apply(200 * MS, level(2))[1] == 200 * MS
    assert f.report()[0]["delayed"] == 1


def test_after_step_windows_wait_for_the_step_on_the_gateways_clock():
    step: list[float | None] = [None]
    f = faults("drop:TankLevel@step+0.1-0.2", step=lambda: step[0])
    assert f.apply(500 * MS, level(0))[0] is not None  # no step yet: inactive
    step[0] = 1.0
    assert f.apply(1050 * MS, level(1))[0] is not None
    assert f.apply(1150 * MS, level(2))[0] is None
    assert f.apply(1250 * MS, level(3))[0] is not None


@pytest.mark.parametrize(
    "spec, says",
    [
        ("silence:plant@1-2", "cannot crash or restart node plant"),
        ("send-error:ecu", "cannot make node ecu's own send fail"),
        ("crc:EcuPidTerms1", "has no E2E CRC"),
        ("drop:Nope", "no message 'Nope'"),
    ],
)
def test_what_a_gateway_cannot_do_is_refused_naming_the_fault(spec, says):
    with pytest.raises(ValueError, match=says) as err:
        faults(spec)
    assert str(err.value).startswith(parse_fault(spec).spec())


@pytest.mark.slow
def test_the_gateway_applies_the_faults_to_what_it_forwards():
    """Through a real gateway (virtual buses, a thread): a seeded drop of TankLevel frames
    and a CRC fault on every MotorVoltage frame going the other way; the frames that come
    out are those the seed keeps, in order, and every voltage frame fails cantools' CRC."""
    plan = faults("drop:TankLevel:p=0.5,seed=3", "crc:MotorVoltage")
    ga = open_gateway_bus(parse_bus_spec("virtual:gwf-a"))
    gb = open_gateway_bus(parse_bus_spec("virtual:gwf-b"))
    send_a, recv_a, send_b, recv_b = (
        can.Bus(interface="virtual", channel=c) for c in ("gwf-a", "gwf-a", "gwf-b", "gwf-b")
    )
    gateway = Gateway(ga, gb, None, faults=plan)
    thread = threading.Thread(target=gateway.run, daemon=True)
    thread.start()
    try:
        assert gateway.started.wait(5)
        n = 60
        for i in range(n):
            send_a.send(sender_frame("TankLevel", 0.0, Level=0.01 * i, Counter=i % 16))
            send_b.send(sender_frame("MotorVoltage", 0.0, Voltage=1.0, Counter=i % 16))
        rng = random.Random("3/0")
        kept = [i for i in range(n) if not rng.random() < 0.5]
        got_b: list[can.Message] = []  # TankLevel frames out of the gateway on B
        got_a: list[can.Message] = []  # MotorVoltage frames out of it on A
        deadline = time.monotonic() + 30  # a generous bound on a loaded host, not a timing
        while (len(got_b) < len(kept) or len(got_a) < n) and time.monotonic() < deadline:
            for bus, got, want in (
                (recv_b, got_b, LEVEL.frame_id),
                (recv_a, got_a, VOLTAGE.frame_id),
            ):
                msg = bus.recv(0.01)
                while msg is not None:
                    if msg.arbitration_id == want and msg is not None:
                        got.append(msg)
                    msg = bus.recv(0.0)
        assert len(got_b) == len(kept) and len(got_a) == n, (len(got_b), len(got_a))
    finally:
        gateway.stop.set()
        thread.join(5)
        for b in (ga, gb, send_a, recv_a, send_b, recv_b):
            b.shutdown()
    levels = [round(LEVEL.decode(m.data)["Level"] * 100) for m in got_b]
    assert levels == kept
    vid = VOLTAGE.dbc.attributes["E2EDataID"].value
    assert all(m.data[0] != compute_profile2_crc(bytes(m.data), vid) for m in got_a)
    report = plan.report()
    assert report[0]["dropped"] == n - len(kept) and report[1]["corrupted"] == n
    assert gateway.stats.direction(0).fault_dropped == n - len(kept)


def _counter_gaps_in_log(log) -> dict[str, int]:
    """Frames missing by the alive counters, per message, from the log decoded by cantools."""
    last: dict[str, int] = {}
    gaps: dict[str, int] = {}
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            try:
                m = DB.get_message_by_frame_id(msg.arbitration_id)
            except KeyError:
                continue
            if "Counter" not in [s.name for s in m.signals]:
                continue
            c = int(m.decode(msg.data, decode_choices=False)["Counter"])
            if m.name in last:
                delta = (c - last[m.name]) % 16
                if delta > 1:
                    gaps[m.name] = gaps.get(m.name, 0) + delta - 1
            last[m.name] = c
    return gaps


@pytest.mark.slow
def test_a_realtime_run_with_losses_says_so(tmp_path, capsys):
    """The gateway drops the ECU's MotorVoltage frames for 0.1 s after the step, before the
    recorder (on the plant's side) sees them: the run's JSON and summary report the alive-
    counter gaps per message, equal to what the test counts in the log with cantools and
    to what the fault dropped (ten 10 ms frames: fewer than 16, so a 4-bit counter shows
    every one)."""
    from conftest import run_json
    from hilbench.cli import main

    args = ["run", "--realtime", "--duration", "0.5", "--ecu-period", "0.01"]
    assert main([*args, "--fault", "drop:MotorVoltage@step+0.1-0.2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    row = run_json(tmp_path / "run.json")
    dropped = row["faults"]["faults"][0]["dropped"]
    gaps = _counter_gaps_in_log(tmp_path / row["log"])
    assert 0 < dropped < 16
    assert gaps == {"MotorVoltage": dropped}
    lost = row["timing"]["losses"]
    assert lost["any"] and lost["counter_gaps"] == gaps
    assert f"alive-counter gaps in the log: MotorVoltage {dropped}" in out


@pytest.mark.slow
def test_the_gateway_command_applies_faults_between_two_shared_buses(tmp_path):
    """``python -m hilbench gateway --fault crc:TankLevel`` between two python-can-remote
    buses: every TankLevel frame that crosses fails cantools' CRC, the summary and the JSON
    count exactly the frames that crossed, and a PumpSpeed frame crosses untouched."""
    import json
    import signal
    import subprocess
    import sys

    from conftest import remote_bus

    with remote_bus("gwf-cmd-a") as a, remote_bus("gwf-cmd-b") as b:
        summary = tmp_path / "gateway.json"
        proc = subprocess.Popen(
            [sys.executable, "-m", "hilbench", "gateway", "--from", a, "--to", b]
            + ["--fault", "crc:TankLevel", "--json", str(summary)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        bus_a, bus_b = (open_gateway_bus(parse_bus_spec(s)) for s in (a, b))
        try:
            got: list[can.Message] = []
            deadline = time.monotonic() + 60
            i = 0
            while len(got) < 10 and time.monotonic() < deadline and proc.poll() is None:
                bus_a.send(level(i))  # until the gateway is up and forwarding
                i += 1
                msg = bus_b.recv(timeout=0.2)
                while msg is not None:
                    got.append(msg)
                    msg = bus_b.recv(timeout=0.0)
            speed = sender_frame("PumpSpeed", 0.0, Speed=10)
            bus_a.send(speed)
            while (msg := bus_b.recv(timeout=10)) is not None:
                if msg.arbitration_id == speed.arbitration_id:
                    break
                got.append(msg)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
        finally:
            bus_a.shutdown()
            bus_b.shutdown()
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    assert msg is not None and bytes(msg.data) == bytes(speed.data)
    assert len(got) >= 10 and not any(crc_ok(m) for m in got)
    data = json.loads(summary.read_text())
    assert data["faults"][0]["corrupted"] == len(got)
    assert f"fault crc:TankLevel: corrupted {len(got)}" in out
