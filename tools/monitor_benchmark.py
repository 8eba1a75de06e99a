#!/usr/bin/env python3
"""How much of a 1 kHz bench loop ``hilbench monitor`` keeps up with: a figure, not a test.

A bench run at a 1 ms ECU and sensor period (virtual time, to a log) is sent onto a bus at
its own pace (absolute deadlines on ``perf_counter``: each frame at its log time) while
``hilbench.monitor``'s ``BusReader`` reads and decodes it and the dashboard is rendered
at ``--refresh`` Hz into a 120 x 40 off-screen console, as the live view draws it. Printed:
frames sent and the rate achieved, frames received, decoded and dropped, the decoder's
cost per frame (the model fed the same frames directly) and the cost of one redraw.

    .venv/bin/python tools/monitor_benchmark.py                    # python-can virtual bus
    .venv/bin/python tools/monitor_benchmark.py --bus socketcan:vcan0
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import threading
import time
from pathlib import Path

import can

from hilbench.cli import main as hilbench
from hilbench.dbc import load_dbc
from hilbench.monitor import BusReader, MonitorModel, render
from nodekit import open_bus


def _log(duration_s: float, out: Path) -> list[can.Message]:
    argv = ["run", "--ecu-period", "0.001", "--sensor-period", "0.001"]
    argv += ["--duration", str(duration_s), "--step-at", "0.5", "--out", str(out)]
    assert hilbench(argv) == 0
    return list(can.LogReader(str(out / "virtual.log")))


def _send(bus: can.BusABC, frames: list[can.Message]) -> float:
    """Send ``frames`` at their log times; the seconds it took."""
    start = time.perf_counter()
    t0 = frames[0].timestamp
    for f in frames:
        due = start + (f.timestamp - t0)
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        bus.send(can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=f.data))
    return time.perf_counter() - start


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bus", default="virtual:monitor-benchmark", help="a bus spec")
    p.add_argument("--duration", type=float, default=10.0, help="the run's length, s")
    p.add_argument("--refresh", type=float, default=10.0, help="redraws per second")
    args = p.parse_args()
    db = load_dbc()
    with tempfile.TemporaryDirectory() as tmp:
        frames = _log(args.duration, Path(tmp))
    span = frames[-1].timestamp - frames[0].timestamp
    print(f"log: {len(frames)} frames over {span:.3f} s ({len(frames) / span:.0f} frames/s)")

    model = MonitorModel(db)
    started = time.perf_counter()
    for f in frames:
        model.add(f)
    per_frame = (time.perf_counter() - started) / len(frames)
    view = model.view(frames[-1].timestamp)
    started = time.perf_counter()
    for _ in range(20):
        from rich.console import Console

        Console(file=io.StringIO(), width=120, height=40).print(
            render(model.view(frames[-1].timestamp), width=120, height=40)
        )
    redraw = (time.perf_counter() - started) / 20
    print(f"decode: {per_frame * 1e6:.1f} us per frame (model fed directly)")
    print(f"redraw: {redraw * 1e3:.1f} ms per view + render at 120 x 40")

    rx, tx = open_bus(args.bus), open_bus(args.bus)
    try:
        model = MonitorModel(db)
        reader = BusReader(rx, model).start()
        stop = threading.Event()
        renders = [0]

        def draw() -> None:
            from rich.console import Console

            due = time.perf_counter()
            while not stop.is_set():
                v = reader.view()
                Console(file=io.StringIO(), width=120, height=40).print(
                    render(v, width=120, height=40)
                )
                renders[0] += 1
                due += 1.0 / args.refresh
                stop.wait(max(0.0, due - time.perf_counter()))

        drawer = threading.Thread(target=draw, daemon=True)
        drawer.start()
        cpu0 = time.process_time()
        took = _send(tx, frames)
        deadline = time.monotonic() + 30
        while model.frames + reader.dropped < len(frames) and time.monotonic() < deadline:
            time.sleep(0.05)
        cpu = time.process_time() - cpu0
        stop.set()
        drawer.join()
        reader.close()
        view = reader.view()
    finally:
        rx.shutdown()
        tx.shutdown()
    print(
        f"bus {args.bus}: sent {len(frames)} frames in {took:.3f} s "
        f"({len(frames) / took:.0f} frames/s); received {reader.received}, decoded "
        f"{model.frames}, dropped {reader.dropped}; {renders[0]} redraws; "
        f"process CPU {cpu:.2f} s ({100 * cpu / took:.0f} % of one core)"
    )
    e2e = sum(m.e2e_errors for m in view.messages)
    print(f"E2E errors seen: {e2e}; state {view.state}")
    return 0 if model.frames == len(frames) else 1


if __name__ == "__main__":
    sys.exit(main())
