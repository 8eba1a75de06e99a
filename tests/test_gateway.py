"""``hilbench.gateway``: the wire model in real time between two buses.

Real time on python-can ``virtual`` buses in threads, short runs, and only assertions that
a slow host cannot break: counts, orders the model decides, lower bounds on delays. The
oracles are hand-computed frame times (135 bits for an 8-byte frame with worst-case
stuffing: 270 us at 500 kbit/s) and the virtual-time ``Wire`` fed the same frames (for the
decisions the model makes from its seed).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest

from conftest import STEP_AT, host_fell_behind, remote_bus, run_json
from hilbench.cli import main
from hilbench.gateway import Gateway, open_gateway_bus
from hilbench.wire import Wire, WireConfig
from nodekit import parse_bus_spec


@contextmanager
def gateway_between(
    chan_a: str, chan_b: str, config: WireConfig | None, options: str = ""
) -> Iterator[tuple[Gateway, can.BusABC, can.BusABC, can.BusABC, can.BusABC]]:
    """A gateway thread between two virtual channels; yields it, a sender and a listener on
    each side (sender A, listener A, sender B, listener B)."""
    ga = open_gateway_bus(parse_bus_spec(f"virtual:{chan_a}{options}"))
    gb = open_gateway_bus(parse_bus_spec(f"virtual:{chan_b}{options}"))
    others = [can.Bus(interface="virtual", channel=c) for c in (chan_a, chan_a, chan_b, chan_b)]
    gateway = Gateway(ga, gb, config)
    thread = threading.Thread(target=gateway.run, daemon=True)
    thread.start()
    assert gateway.started.wait(5)
    try:
        yield (gateway, *others)  # type: ignore[misc]
    finally:
        gateway.stop.set()
        thread.join(5)
        for b in (ga, gb, *others):
            b.shutdown()


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def wait_for(cond, timeout=10.0):
    """Poll ``cond`` (real time is what is tested: the gateway delivers when it can)."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "the gateway did not deliver in time"
        time.sleep(0.01)


def frame(i: int, arbitration_id: int = 0x100) -> can.Message:
    return can.Message(
        arbitration_id=arbitration_id, is_extended_id=False, data=i.to_bytes(4, "big") + bytes(4)
    )


def index(msg: can.Message) -> int:
    return int.from_bytes(msg.data[:4], "big")


@pytest.mark.parametrize(
    "options", ["", ",receive_own_messages=true"], ids=["own-frames-off", "own-frames-echoed"]
)
def test_every_frame_crosses_once_and_never_back(options):
    """A's frames reach B exactly once, B's reach A exactly once, nothing returns to the
    side it came from, and the gateway's own sends are not forwarded again, even on a bus
    that gives it its own frames back (``receive_own_messages=true``)."""
    n_a, n_b = 60, 40
    with gateway_between("gw-once-a", "gw-once-b", WireConfig(bitrate=500_000), options) as (
        gw,
        send_a,
        listen_a,
        send_b,
        listen_b,
    ):
        for i in range(max(n_a, n_b)):
            if i < n_a:
                send_a.send(frame(i, 0x100))
            if i < n_b:
                send_b.send(frame(1000 + i, 0x110))
            time.sleep(0.0005)
        wait_for(lambda: sum(d.forwarded for d in gw.stats.directions.values()) >= n_a + n_b)
        time.sleep(0.05)  # anything extra (an echo forwarded again) would show up by now
        on_a, on_b, back_to_a, back_to_b = (drain(b) for b in (listen_a, listen_b, send_a, send_b))
    expected_a = Counter(range(n_a))
    expected_b = Counter(range(1000, 1000 + n_b))
    # Each listener: its own side's frames (from the sender) and the other side's (gateway).
    assert Counter(map(index, on_b)) == expected_a + expected_b
    assert Counter(map(index, on_a)) == expected_a + expected_b
    # The senders see only the other side's frames: nothing comes back to where it started.
    assert Counter(map(index, back_to_a)) == expected_b
    assert Counter(map(index, back_to_b)) == expected_a
    a_to_b, b_to_a = gw.stats.directions.values()
    assert (a_to_b.received, a_to_b.forwarded, b_to_a.received, b_to_a.forwarded) == (
        n_a,
        n_a,
        n_b,
        n_b,
    )
    if options:
        assert gw.stats.echoes_dropped == n_a + n_b  # one echo of each send, none forwarded


def test_frames_queued_at_once_win_arbitration_lowest_id_first():
    """While a 125 kbit/s frame occupies the bus (1.08 ms), three frames arrive with ids
    0x300, 0x200, 0x100: when it falls idle they arbitrate, lowest id first, whatever the
    order they came in. Real time: the three must reach the gateway within that 1 ms, so
    a host that was too slow gets another try."""
    orders = []
    for attempt in range(3):
        with gateway_between(
            f"gw-arb-a{attempt}", f"gw-arb-b{attempt}", WireConfig(bitrate=125_000)
        ) as (gw, send_a, _, _, listen_b):
            send_a.send(frame(0, 0x7FF))
            for i, arbitration_id in enumerate((0x300, 0x200, 0x100), start=1):
                send_a.send(frame(i, arbitration_id))
            wait_for(lambda: gw.stats.direction(0).forwarded >= 4)
            order = [m.arbitration_id for m in drain(listen_b)]
        orders.append(order)
        assert sorted(order) == [0x100, 0x200, 0x300, 0x7FF]  # each exactly once, always
        if order == [0x7FF, 0x100, 0x200, 0x300]:
            return
    pytest.fail(f"never delivered lowest id first in 3 tries: {orders}")


def test_added_delay_is_at_least_latency_plus_frame_time():
    """8-byte frames at 500 kbit/s: 135 bits = 270 us, plus a 2 ms latency: the model says
    2270 us for a frame that does not wait, and the gateway never delivers sooner, by its
    own clock nor by the frames' stamps on the two buses."""
    n = 20
    with gateway_between(
        "gw-delay-a", "gw-delay-b", WireConfig(bitrate=500_000, latency_s=0.002)
    ) as (gw, send_a, listen_a, _, listen_b):
        for i in range(n):
            send_a.send(frame(i))
            time.sleep(0.004)  # the bus is idle again before the next: no queueing
        wait_for(lambda: gw.stats.direction(0).forwarded >= n)
        sent = {index(m): m.timestamp for m in drain(listen_a)}
        got = {index(m): m.timestamp for m in drain(listen_b)}
    d = gw.stats.direction(0)
    assert d.model_delay.n == n
    assert d.model_delay.min_ns == d.model_delay.max_ns == 2_270_000
    assert d.added_delay.min_ns >= 2_270_000
    assert d.lateness.min_ns >= 0
    assert sorted(got) == sorted(sent) == list(range(n))
    # Wall-clock stamps of the two buses (time.time at each send); 20 us for the two clocks'
    # offset, read once at the gateway's start.
    assert min(got[i] - sent[i] for i in range(n)) >= 2.270e-3 - 20e-6
    assert gw.stats.to_dict(gw.wire)["model_delay_us"]["p50"] == 2270


def test_seeded_loss_drops_the_frames_the_virtual_time_wire_drops():
    """The same frames in the same order through the virtual-time ``Wire`` with the same
    seed: the same ones are lost (jitter draws too, so the draws must stay in step). The
    count is also within 5 standard deviations of the binomial mean."""
    n, p = 400, 0.2
    config = WireConfig(bitrate=None, jitter_s=0.0005, loss=p, seed=7)
    oracle = Wire(config)
    for i in range(n):
        oracle.submit(frame(i), i * 1_000_000)
    expected = {index(m) for m in oracle.advance(10**12)}
    with gateway_between("gw-loss-a", "gw-loss-b", config) as (gw, send_a, _, _, listen_b):
        for i in range(n):
            send_a.send(frame(i))
            if i % 20 == 19:
                time.sleep(0.001)
        wait_for(lambda: gw.stats.direction(0).received >= n)
        wait_for(lambda: gw.stats.direction(0).forwarded >= len(expected))
        time.sleep(0.01)
        got = [index(m) for m in drain(listen_b)]
    assert len(got) == len(set(got))
    assert set(got) == expected
    lost = n - len(got)
    assert gw.stats.direction(0).lost == lost == oracle.stats.lost
    assert abs(lost - n * p) <= 5 * math.sqrt(n * p * (1 - p))


@pytest.mark.slow
def test_realtime_run_with_latency_overshoots_as_virtual_time_says(tmp_path, capsys):
    """``hilbench run --realtime --latency 0.02`` on threads: the ECU on its own bus behind
    the gateway. Virtual time says about 32 % overshoot with 20 ms each way against about
    9 % with none (README, *The wire*); real time must be far above the no-latency run
    (generously: above 20 %, and above the no-latency virtual run by 10 points).

    The overshoot follows the width of the derivative kick, about 5 points per ms
    (conftest), and the host's own delays add to the wire's: a run is tried again when its
    traffic says the host fell behind (``host_fell_behind``: the kick more than 1 ms off,
    more than 10 of the ECU's 230 cycles skipped, more than 1 % stale commands, or the
    gateway more than 1 ms late at p99), and a host that never keeps up is a skip that says
    so. On a host loaded with 4-5 runnable processes on 2 cores, 3 runs gave 2.5 % to 50.7 %;
    one whose kick was in range but whose stale commands and gateway lateness were not
    checked gave 18.6 %.

    Real time runs the ideal ECU (``--unsafe-ideal-ecu``), as virtual time does: the
    figures above are the ideal loop's, and the kick a 24 V limit (the real-time default)
    clips is what makes the overshoot."""
    args = ["run", "--duration", "2", "--step-at", STEP_AT]
    assert main([*args, "--out", str(tmp_path / "v")]) == 0
    plain = run_json(tmp_path / "v" / "run.json")["bench"]["overshoot_pct"]
    why = []
    for attempt in range(3):
        out = tmp_path / f"r{attempt}"
        argv = [*args, "--realtime", "--unsafe-ideal-ecu", "--latency", "0.02", "--out", str(out)]
        assert main(argv) == 0
        data = json.loads((out / "run.json").read_text())
        row = data["runs"][0]
        w = row["wire"]
        assert w["gateway"] and w["recorded_side"] == "plant" and w["lost"] == 0
        assert w["model_delay_us"]["p50"] == 20000 and w["model_delay_us"]["max"] == 20000
        assert w["added_delay_us"]["p50"] >= 20000
        dirs = w["directions"]
        assert dirs["ecu->plant"]["forwarded"] > 100 and dirs["plant->ecu"]["forwarded"] > 100
        assert data["mode"]["ecu_bus"] == "virtual:hilbench-rt-ecu"
        assert row["timing"]["recorded_side"] == "plant"
        printed = capsys.readouterr().out
        assert "recorded on the plant's side" in printed
        assert "the model's 20000/20000/20000 us" in printed
        behind = host_fell_behind(row, out / row["log"], kick_tol_s=0.001, max_overruns=10)
        if behind is None:
            assert row["bench"]["overshoot_pct"] > max(20.0, plain + 10.0), (row["bench"], plain)
            return
        why.append(f"{behind}, overshoot {row['bench']['overshoot_pct']:.1f} %")
    pytest.skip(f"host too busy for the real-time latency run in 3 tries: {'; '.join(why)}")


@pytest.mark.parametrize(
    "args,says",
    [
        (
            ["run", "--realtime", "--bus", "socketcan:vcan0", "--bitrate", "500k"],
            "name the ECU's with --ecu-bus",
        ),
        (
            ["run", "--realtime", "--attach", "--bus", "socketcan:vcan0", "--latency", "0.01"],
            "--attach with wire options",
        ),
        (
            ["run", "--realtime", "--ecu-bus", "virtual:x"],
            "--ecu-bus: the ECU gets a bus of its own",
        ),
        (["run", "--ecu-bus", "virtual:x", "--latency", "0.01"], "--ecu-bus names a real-time bus"),
        (
            ["run", "--realtime", "--latency", "0.01", "--ecu-bus", "virtual:hilbench-rt"],
            "name the same bus",
        ),
        (
            ["run", "--realtime", "--latency", "0.01", "--ecu-bus", "socketcan:vcan1"],
            "both or neither must be python-can's virtual bus",
        ),
        (
            ["run", "--realtime", "--latency", "0.01", "--ecu-bus", "kvasr:0"],
            "--ecu-bus: bus spec 'kvasr:0': unknown interface",
        ),
        (["gateway", "--from", "virtual:a", "--to", "virtual:b"], "seen only inside one process"),
        (["gateway", "--from", "socketcan:vcan0", "--to", "socketcan:vcan0"], "name the same bus"),
        (["gateway", "--from", "kvasr:0", "--to", "socketcan:vcan0"], "--from: bus spec 'kvasr:0'"),
        (["gateway", "--from", "hilbench", "--to", "socketcan:vcan0"], "virtual-time bus"),
        (
            ["gateway", "--from", "socketcan:hb-none0", "--to", "socketcan:hb-none1"],
            "cannot open bus socketcan:hb-none0",
        ),
        (
            ["gateway", "--from", "socketcan:vcan0", "--to", "socketcan:vcan1", "--loss", "1"],
            "--loss",
        ),
        (["gateway", "--to", "socketcan:vcan1"], "--from"),
    ],
)
def test_bad_combinations_are_one_line(args, says, tmp_path, capsys):
    try:
        status = main([*args, *(["--out", str(tmp_path)] if args[0] == "run" else [])])
    except SystemExit as stop:  # argparse's own errors exit from inside main
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


@pytest.mark.slow
def test_gateway_process_between_two_shared_buses_stops_cleanly_on_sigterm(tmp_path):
    """``python -m hilbench gateway`` between two python-can-remote buses (separate
    servers, so separate buses): frames cross, SIGTERM stops it with its summary, exit 0."""
    with remote_bus("gw-a") as a, remote_bus("gw-b") as b:
        summary = tmp_path / "gateway.json"
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hilbench",
                "gateway",
                "--from",
                a,
                "--to",
                b,
                "--bitrate",
                "500k",
                "--latency",
                "0.001",
                "--json",
                str(summary),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        bus_a, bus_b = (parse_and_open(s) for s in (a, b))
        try:
            got: list[can.Message] = []
            deadline = time.monotonic() + 30
            while len(got) < 10 and time.monotonic() < deadline and proc.poll() is None:
                bus_a.send(frame(len(got)))  # until the gateway is up and forwarding
                msg = bus_b.recv(timeout=0.2)
                while msg is not None:
                    got.append(msg)
                    msg = bus_b.recv(timeout=0.0)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=20)
            back = drain(bus_a)
        finally:
            bus_a.shutdown()
            bus_b.shutdown()
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    assert len(got) >= 10 and len({index(m) for m in got}) == len(got)  # each once
    assert back == []  # nothing came back to A (the only sender)
    assert "gateway remote:ws://" in out and "added delay" in out
    data = json.loads(summary.read_text())["gateway"]
    direction = data["directions"][f"{parse_bus_spec(a)}->{parse_bus_spec(b)}"]
    assert direction["forwarded"] >= len(got) and data["model_delay_us"]["max"] >= 1000 + 270


def parse_and_open(spec: str) -> can.BusABC:
    return open_gateway_bus(parse_bus_spec(spec))
