"""One bench run in real time, all nodes in this process, each in its own thread.

The same tester, plant and ECU as in virtual time, each driven by a
``nodekit.RealTimeRunner`` on its own bus of one python-can channel (``virtual`` by
default, or any spec whose interface lets several buses in one process see each other's
frames, such as ``socketcan:vcan0``), and a recorder fed by a ``can.Notifier``. The
metrics are the same as in virtual time; timing comes from the runners (lateness) and
from the recorded frames (ECU period jitter, sensor-to-actuator latency, lost frames).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import can

from nodekit import BusSpec, RealTimeRunner, open_bus, parse_bus_spec

from .errors import BusOpenError, ConfigError
from .recorder import Recorder
from .scenario import RunResult, Scenario, build_nodes, collect_result
from .traffic import traffic_stats

__all__ = ["run_realtime"]


def _open(spec: BusSpec) -> can.BusABC:
    try:
        return open_bus(spec)
    except can.CanInitializationError as err:
        raise BusOpenError(str(err)) from err


def run_realtime(scenario: Scenario, log_path: str | Path, bus: str = "virtual:hilbench-rt") -> RunResult:
    """Run ``scenario`` in real time (about ``step_at_s + duration_s`` seconds plus up to one
    second to the aligned start), writing its candump log to ``log_path``."""
    try:
        spec = parse_bus_spec(bus)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    if spec.interface == "hilbench":
        raise ConfigError("bus hilbench is the virtual-time bus: use virtual[:CHANNEL] in real time")
    nodes = build_nodes(scenario)
    end_s = scenario.step_at_s + scenario.duration_s
    recorder = Recorder(log_path, nodes.db.get_message_by_name("TankLevel"))
    frames: list[tuple[float, int, bytes]] = []

    class _Keep(can.Listener):  # the traffic, for the timing figures
        def on_message_received(self, msg: can.Message) -> None:
            frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    buses: list[can.BusABC] = []
    notifier = None
    runners: list[RealTimeRunner] = []
    try:
        listen = _open(spec)
        buses.append(listen)
        notifier = can.Notifier(listen, [recorder, _Keep()])
        for node in nodes.in_order():
            node_bus = _open(spec)
            buses.append(node_bus)
            runners.append(RealTimeRunner(node, node_bus))
        threads = [
            threading.Thread(target=r.run, kwargs={"until_s": end_s}, name=r.node.name, daemon=True)
            for r in runners
        ]
        for thread in threads:
            thread.start()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(timeout=0.2)  # short waits, so Ctrl-C is seen at once
        finally:
            for runner in runners:
                runner.stop.set()
            for thread in threads:
                thread.join(timeout=5)
    finally:
        if notifier is not None:
            notifier.stop()
        for b in buses:
            b.shutdown()
        recorder.stop()
    tester_runner, plant_runner, ecu_runner = runners
    if nodes.tester.step_time_s is None:
        raise ConfigError(f"{scenario.name}: the ECU never reached RUN, so no step was applied")
    assert tester_runner.wall0_s is not None and plant_runner.wall0_s is not None
    # All times on the plant's axis: each runner has its own time 0 on the wall clock.
    t_step = tester_runner.wall0_s + nodes.tester.step_time_s - plant_runner.wall0_s
    timing: dict[str, Any] = {
        "bus": str(spec),
        "runners": {r.node.name: r.stats.to_dict() for r in runners},
        "ecu_overruns": nodes.ecu.counters.overruns,
        **traffic_stats(frames, nodes.db, ecu_period_s=nodes.ecu.period_s),
    }
    return collect_result(
        scenario, nodes, recorder, t_step=t_step, bus_offset_s=plant_runner.wall0_s, timing=timing
    )
