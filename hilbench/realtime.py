"""One bench run in real time, all nodes in this process, each in its own thread.

The same tester, plant and ECU as in virtual time, each driven by a
``nodekit.RealTimeRunner`` on its own bus of one python-can channel (``virtual`` by
default, or any spec whose interface lets several buses in one process see each other's
frames, such as ``socketcan:vcan0``), and a recorder fed by a ``can.Notifier``. The
metrics are the same as in virtual time; timing comes from the runners (lateness) and
from the recorded frames (ECU period jitter, sensor-to-actuator latency, lost frames).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from cantools.database.can import Database

from firmware_sim.safe import UNSAFE_OPTION, with_safe_defaults
from nodekit import BusSpec, RealTimeRunner, kernel_drops, parse_bus_spec, single_threaded_blas
from nodekit.settings import SettingError
from pump_dbc import ACCEPTED, E2EReceiver, FrameCodec, secoc

from .dbc import write_dbc
from .errors import BusBusyError, BusOpenError, ConfigError, NodeStalledError
from .faults import GatewayFaults
from .gateway import Gateway, gateway_specs, open_gateway_bus
from .outputs import write_atomic
from .recorder import Recorder
from .scenario import (
    BenchNodes,
    RunResult,
    Scenario,
    bench_key,
    build_nodes,
    check_scenario,
    collect_result,
    open_bench_bus,
    scenario_database,
)
from .tester import Tester
from .traffic import TrafficStats, losses

__all__ = [
    "STALL_PERIODS",
    "ecu_bus_spec",
    "node_commands",
    "run_realtime",
    "safe_scenario",
    "side_files",
]

#: A node has stopped stepping when none of its frames came for ``run.stall_timeout_s``
#: or this many of its periods, whichever is longer.
STALL_PERIODS = 5


def safe_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` with the ECU's real-bus defaults (``firmware_sim.safe``) for each of its
    output limits, tank height and high-high level left unset; ``ConfigError`` if a set
    one contradicts them (a high-high above the default tank)."""
    try:
        ecu = with_safe_defaults(scenario.ecu)
    except SettingError as err:
        raise ConfigError(str(err)) from None
    return dataclasses.replace(scenario, ecu=ecu)


def ecu_bus_spec(
    spec: BusSpec, ecu_bus: str | None, *, because: str = "--bitrate/--latency/--jitter/--loss"
) -> BusSpec:
    """The ECU's bus when a gateway stands between it and ``spec`` (the plant's): on
    python-can's ``virtual`` bus a derived channel, ``CHANNEL-ecu``, unless ``ecu_bus``
    names one; on a shared bus ``ecu_bus`` must name it. ``ConfigError`` otherwise.
    ``because``: the options that call for the gateway, as the error names them."""
    if ecu_bus is None:
        if spec.interface != "virtual":
            raise ConfigError(
                f"{because} in real time: a gateway goes "
                f"between the ECU's bus and the plant's ({spec}): name the ECU's "
                "with --ecu-bus SPEC"
            )
        return BusSpec("virtual", f"{spec.channel}-ecu", dict(spec.options))
    _, ecu = gateway_specs(str(spec), ecu_bus, options=("--bus", "--ecu-bus"))
    if (spec.interface == "virtual") != (ecu.interface == "virtual"):
        raise ConfigError(
            f"--ecu-bus {ecu} and --bus {spec}: both or neither must be python-can's "
            "virtual bus (threads in this process, or node processes on shared buses)"
        )
    return ecu


def run_realtime(
    scenario: Scenario,
    log_path: str | Path,
    bus: str = "virtual:hilbench-rt",
    *,
    attach: bool = False,
    dbc_file: str | Path | None = None,
    ecu_bus: str | None = None,
    unsafe_ideal_ecu: bool = False,
) -> RunResult:
    """Run ``scenario`` in real time (about ``step_at_s + duration_s`` seconds plus up to one
    second to the aligned start), writing its candump log to ``log_path``.

    On python-can's ``virtual`` bus (one process) the nodes run as threads here; on any
    other bus (``socketcan:vcan0``, ``remote:ws://...``) the plant and the ECU run as their
    own processes (``python -m plant_sim``, ``python -m firmware_sim``), as on a bench.
    ``attach``: the plant and the ECU are already running on ``bus`` (someone started
    them); only the tester and the recorder run here, and the nodes' own settings apply.
    ``scenario.run.external_ecu``: the ECU alone is already on ``bus`` (a real ECU, another
    process): the plant runs here as a process, the tester waits up to
    ``scenario.run.ecu_wait_s`` for the ECU's first EcuStatus frame, and ``result.ecu`` says
    what its frames showed (its period from their intervals, its states), not its counters.
    With ``scenario.wire`` the ECU runs on ``ecu_bus`` (see ``ecu_bus_spec``) and a gateway
    in this process joins it to ``bus`` through the wire model; ``result.wire`` has its
    stats (the virtual-time ``wire`` dict's keys, and the gateway's delays).

    With ``scenario.resolutions`` the node processes need the derived DBC as a file (they
    take ``--dbc PATH``): ``dbc_file`` if it already holds it (``hilbench run`` writes
    ``OUT/variant.dbc``), else it is written beside the log (``LOG.dbc``). Attached nodes
    must have been started with that file; only the harness's decoding follows it here.

    Safe by default: the ECU's output limits, tank height and high-high level that
    ``scenario`` leaves unset get the real-bus defaults (``safe_scenario``: 0..24 V, 3 m,
    1.9 m); ``unsafe_ideal_ecu`` runs the ideal controller as the scenario says.

    Node processes are supervised: started with ``--supervised`` and a pipe on their stdin,
    they stop when this process dies, even by ``kill -9``. Before starting them the run
    listens ``scenario.run.busy_listen_s`` on the bus (and the ECU's) and refuses, a
    ``BusBusyError``, if it hears the bench's frames (another bench's nodes; not with
    ``attach``). A node none of whose frames arrive for ``scenario.run.stall_timeout_s`` (or
    ``STALL_PERIODS`` of its periods) while the run goes on stops the run with a
    ``NodeStalledError`` naming it and when (its log is complete).

    Nothing is kept in memory per frame: the log streams to disk, timing goes into
    fixed-size histograms, and the plant's true level (threads only) into a spill file
    beside the log that is read back and removed at the end.
    """
    try:
        spec = parse_bus_spec(bus)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    if spec.interface == "hilbench":
        raise ConfigError(
            "bus hilbench is the virtual-time bus: use virtual[:CHANNEL] in real time"
        )
    single_threaded_blas()  # the node threads here: no spinning BLAS threads beside them
    external = scenario.run.external_ecu
    if attach and external:
        raise ConfigError(
            "--attach with run.external_ecu (--external-ecu): --attach expects the plant "
            "and the ECU on the bus already; --external-ecu runs the plant here: give one"
        )
    elsewhere = "--attach" if attach else "--external-ecu" if external else None
    if elsewhere is not None and spec.interface == "virtual":
        raise ConfigError(
            f"{elsewhere}: bus {spec} is python-can's virtual bus, which only this process "
            "sees; nodes started elsewhere need a shared bus (socketcan:IFACE, remote:ws://...)"
        )
    if elsewhere is not None and unsafe_ideal_ecu:
        raise ConfigError(
            f"{UNSAFE_OPTION} with {elsewhere}: the ECU on the bus has settings of its own "
            f"(start it with python -m firmware_sim {UNSAFE_OPTION})"
        )
    if scenario.log.start is not None:
        raise ConfigError(
            f"log.start (--log-start) {scenario.log.start}: a real-time run's log is on the "
            "wall clock already (python-can's receive times, epoch seconds); it is for "
            "virtual time"
        )
    if elsewhere is None and not unsafe_ideal_ecu:
        scenario = safe_scenario(scenario)
    check_scenario(scenario)  # a run over its bounds: refused before any node starts
    fd = sorted(m.name for m in scenario_database(scenario).messages if m.is_fd)
    if fd and spec.interface != "virtual" and spec.options.get("fd") is not True:
        raise ConfigError(
            f"--bus {spec}: the DBC's {', '.join(fd)} is CAN FD, which the bus sends only "
            f"when opened for it: {spec},fd=True"
        )
    if ecu_bus is not None and scenario.wire is None and not scenario.faults:
        raise ConfigError(
            "--ecu-bus: the ECU gets a bus of its own only behind the gateway: "
            "give the wire options (--bitrate, --latency, --jitter, --loss) or --fault"
        )
    ecu_spec = None
    if scenario.wire is not None or scenario.faults:
        what = "--bitrate/--latency/--jitter/--loss" if scenario.wire is not None else "--fault"
        if elsewhere is not None:
            raise ConfigError(
                f"{elsewhere} with {'wire options' if scenario.wire else '--fault'}: the "
                "ECU runs elsewhere; start "
                "`hilbench gateway --from ECU_BUS --to PLANT_BUS ...` between "
                f"them and {'attach to' if attach else 'run on'} the plant's bus"
            )
        ecu_spec = ecu_bus_spec(spec, ecu_bus, because=what)
        _gateway_faults(scenario, scenario_database(scenario))  # a bad fault: before the run
    if spec.interface != "virtual":
        return _run_with_processes(
            scenario,
            Path(log_path),
            spec,
            attach=attach,
            dbc_file=None if dbc_file is None else Path(dbc_file),
            ecu_spec=ecu_spec,
            unsafe_ideal_ecu=unsafe_ideal_ecu,
        )
    log_path = Path(log_path)
    nodes = build_nodes(
        scenario,
        truth_spill=side_files(log_path)["the true level's spill file"],
        key=bench_key(scenario, realtime=True),
    )
    try:
        return _run_threads(scenario, log_path, spec, nodes, ecu_spec)
    finally:
        nodes.truth.close()


def _gateway_faults(
    scenario: Scenario, db: Database, step_time: Callable[[], float | None] = lambda: None
) -> GatewayFaults | None:
    """The scenario's faults as the gateway applies them; a fault it cannot do (or a bad
    one) is a ``ConfigError`` naming it."""
    if not scenario.faults:
        return None
    try:
        return GatewayFaults(scenario.faults, db, step_time=step_time)
    except ValueError as err:
        raise ConfigError(f"--fault {err}") from None


class _GatewayThread:
    """A gateway between the ECU's bus and the plant's, in a thread of this run; it
    applies the scenario's faults. ``step_wall_s()``: the tester's step, wall-clock
    seconds (``None`` until the step), for the faults' after-step windows."""

    def __init__(
        self,
        ecu_spec: BusSpec,
        plant_spec: BusSpec,
        scenario: Scenario,
        db: Database,
        step_wall_s: Callable[[], float | None] = lambda: None,
    ) -> None:
        def step_time() -> float | None:  # the step on the gateway's clock, s
            step, wall0 = step_wall_s(), self.gateway.wall0_s
            return None if step is None or wall0 is None else step - wall0

        faults = _gateway_faults(scenario, db, step_time)
        self.buses: list[can.BusABC] = [open_gateway_bus(ecu_spec)]
        try:
            self.buses.append(open_gateway_bus(plant_spec))
        except BaseException:
            self.buses[0].shutdown()
            raise
        self.gateway = Gateway(
            self.buses[0], self.buses[1], scenario.wire, names=("ecu", "plant"), faults=faults
        )
        self.thread = threading.Thread(target=self.gateway.run, name="gateway", daemon=True)
        self.thread.start()
        self.gateway.started.wait(timeout=5)

    def stop(self) -> dict[str, Any]:
        """Stop it and shut its buses down; its stats as the run JSON's ``wire``."""
        self.gateway.stop.set()
        self.thread.join(timeout=5)
        for b in self.buses:
            b.shutdown()
        return {**self.gateway.stats.to_dict(self.gateway.wire), "recorded_side": "plant"}

    def faults(self) -> dict[str, Any] | None:
        """What the faults did, as the run JSON's ``faults`` (virtual time's form)."""
        f = self.gateway.faults
        return None if f is None else {"send_errors": 0, "faults": f.report(), "by": "gateway"}


def _run_threads(
    scenario: Scenario,
    log_path: Path,
    spec: BusSpec,
    nodes: BenchNodes,
    ecu_spec: BusSpec | None = None,
) -> RunResult:
    end_s = scenario.run.step_at_s + scenario.run.duration_s
    traffic = TrafficStats(
        nodes.db, ecu_period_s=nodes.ecu.period_s, ecu_phase_s=nodes.scenario.ecu.phase_s
    )
    recorder = _recorder(log_path, nodes, traffic)

    buses: list[can.BusABC] = []
    notifier = None
    runners: list[RealTimeRunner] = []
    gateway: _GatewayThread | None = None
    wire: dict[str, Any] | None = None
    faults: dict[str, Any] | None = None
    try:
        listen = open_bench_bus(spec)
        buses.append(listen)
        notifier = can.Notifier(listen, [recorder])
        if ecu_spec is not None:

            def step_wall() -> float | None:
                step, wall0 = nodes.tester.step_time_s, runners[0].wall0_s if runners else None
                return None if step is None or wall0 is None else wall0 + step

            gateway = _GatewayThread(ecu_spec, spec, scenario, nodes.db, step_wall)
        for node in nodes.in_order():
            node_bus = open_bench_bus(
                ecu_spec if ecu_spec is not None and node is nodes.ecu else spec
            )
            buses.append(node_bus)
            runners.append(RealTimeRunner(node, node_bus, config=scenario.runtime))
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
        if gateway is not None:
            wire = gateway.stop()
            faults = gateway.faults()
        if notifier is not None:
            notifier.stop()
        drops = _bus_drops({"recorder": buses[0]} if buses else {}, wire)
        for b in buses:
            b.shutdown()
        recorder.stop()
    recorder.check()
    tester_runner, plant_runner, _ = runners
    if nodes.tester.step_time_s is None:
        raise ConfigError(f"{scenario.label}: the ECU never reached RUN, so no step was applied")
    assert tester_runner.wall0_s is not None and plant_runner.wall0_s is not None
    # All times on the plant's axis: each runner has its own time 0 on the wall clock.
    t_step = tester_runner.wall0_s + nodes.tester.step_time_s - plant_runner.wall0_s
    timing: dict[str, Any] = {
        "bus": str(spec),
        **({"ecu_bus": str(ecu_spec), "recorded_side": "plant"} if ecu_spec is not None else {}),
        "runners": {r.node.name: r.stats.to_dict() for r in runners},
        "ecu_overruns": nodes.ecu.counters.overruns,
        **traffic.result(),
        "kernel_drops": drops,
    }
    timing["losses"] = losses(timing)
    result = collect_result(
        nodes.scenario,
        nodes,
        recorder,
        t_step=t_step,
        bus_offset_s=plant_runner.wall0_s,
        timing=timing,
    )
    result.wire = wire
    result.faults = faults
    result.log_time_base, result.log_start_unix_s = "wall-clock", plant_runner.wall0_s
    return result


def _recorder(log_path: Path, nodes: BenchNodes, traffic: TrafficStats) -> Recorder:
    """The real-time recorder: the frames' stamps are python-can's (wall-clock, epoch
    seconds) and logged as they are; the log's header time 0 (ASC, BLF, MF4) is the whole
    second at or before its opening."""
    return Recorder(
        log_path,
        nodes.db.get_message_by_name("TankLevel"),
        traffic=traffic,
        zero_s=float(int(time.time())),
    )


def side_files(log_path: Path) -> dict[str, Path]:
    """The files a real-time run writes beside its log, by what they are: the node
    processes' scenario, and the plant's true level spilled while the run goes on."""
    return {
        "the node processes' scenario": log_path.with_suffix(".scenario.toml"),
        "the true level's spill file": log_path.with_name(log_path.name + ".truth"),
    }


def node_commands(
    scenario: Scenario,
    bus: str,
    dbc: str | Path | None = None,
    *,
    scenario_file: str | Path,
    unsafe_ideal_ecu: bool = False,
) -> dict[str, list[str]]:
    """The command lines that run the plant and the ECU of ``scenario`` as processes.

    Both read ``scenario_file``, which this writes: the resolved scenario (every derived
    rule written out, ``Scenario.resolved``), so the processes' nodes are the ones
    ``build_nodes`` makes. ``dbc``: the DBC file both use (default ``scenario.dbc.file``);
    with resolutions it must be given, the derived variant written to a file (a process
    cannot share the harness's database in memory). ``unsafe_ideal_ecu``: the ECU's command
    has ``--unsafe-ideal-ecu`` (else the ECU process fills in its safe defaults)."""
    if scenario.dbc.resolutions and dbc is None:
        raise ValueError("node_commands: a scenario with resolutions needs the derived DBC's file")
    resolved = scenario.resolved()
    write_atomic(
        scenario_file,
        resolved.to_toml(
            header="the scenario of a real-time run's node processes (written by hilbench)"
        ),
    )
    py = [sys.executable, "-m"]
    path = dbc if dbc is not None else scenario.dbc.file
    common = [
        "--bus",
        bus,
        *(["--dbc", str(path)] if path else []),
        "--scenario",
        str(scenario_file),
    ]
    ecu = [*py, "firmware_sim", *common, *([UNSAFE_OPTION] if unsafe_ideal_ecu else [])]
    return {"plant": [*py, "plant_sim", *common], "ecu": ecu}


def _start_processes(
    commands: dict[str, list[str]], key: bytes, procs: dict[str, subprocess.Popen[str]]
) -> None:
    """Start each node's command into ``procs``, the SecOC key in its environment (never on
    its command line) and its stdin a pipe it watches (``--supervised``): EOF when this
    process dies."""
    env = {**os.environ, secoc.KEY_ENV: key.hex()}
    for name, cmd in commands.items():
        procs[name] = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )


def _run_with_processes(
    scenario: Scenario,
    log_path: Path,
    spec: BusSpec,
    *,
    attach: bool,
    dbc_file: Path | None = None,
    ecu_spec: BusSpec | None = None,
    unsafe_ideal_ecu: bool = False,
) -> RunResult:
    """Plant and ECU as processes (started here, or already running with ``attach``; with
    ``scenario.run.external_ecu`` the plant only, the ECU already on the bus); tester and
    recorder here. The plant's true level is in another process, so the metrics are those
    of the level on the bus. ``ecu_spec``: the ECU's process on that bus, joined to
    ``spec`` by a gateway thread here."""
    external = scenario.run.external_ecu
    ecu_here = not attach and not external
    # The SecOC key: the one given (file, environment), else one for this run only, which
    # the node processes get through their environment (never a command line). An ECU not
    # started here has a key of its own: the harness must be given the same one.
    key = bench_key(scenario, realtime=True, generate=ecu_here)
    nodes = build_nodes(scenario, key=key)  # checks the settings; the tester runs here
    if scenario.dbc.resolutions and dbc_file is None and not attach:
        dbc_file = write_dbc(nodes.db, log_path.with_suffix(".dbc"))
    tester = nodes.tester
    # An ECU not started here outlives a session: the commands go on from the last
    # session's freshness (the ECU refuses any not newer than the last it took, as replays).
    freshness_file = None if ecu_here else freshness_state_path(key)
    if freshness_file is not None:
        tester.setpoint_codec.resume(load_freshness(freshness_file))
    # An ECU not started here has a period of its own: the traffic's median interval
    # stands for it.
    traffic = (
        TrafficStats(nodes.db)
        if not ecu_here
        else TrafficStats(
            nodes.db, ecu_period_s=nodes.ecu.period_s, ecu_phase_s=nodes.scenario.ecu.phase_s
        )
    )
    recorder = _recorder(log_path, nodes, traffic)

    procs: dict[str, subprocess.Popen[str]] = {}
    buses: list[can.BusABC] = []
    notifier = None
    runner = None
    gateway: _GatewayThread | None = None
    wire: dict[str, Any] | None = None
    faults: dict[str, Any] | None = None
    commands = _process_commands(
        scenario,
        spec,
        ecu_spec,
        dbc_file,
        attach=attach,
        scenario_file=side_files(log_path)["the node processes' scenario"],
        unsafe_ideal_ecu=unsafe_ideal_ecu,
    )
    watch = _FrameWatch(nodes, scenario, attach=attach)
    try:
        if not attach:  # another bench's nodes on the bus: refuse, before starting ours
            for s in (spec, *([ecu_spec] if ecu_spec is not None else [])):
                _refuse_busy_bus(s, nodes, scenario.run.busy_listen_s, ecu_expected=external)
        listen = open_bench_bus(spec)
        buses.append(listen)
        notifier = can.Notifier(listen, [recorder, watch])
        tester_bus = open_bench_bus(spec)
        buses.append(tester_bus)
        if ecu_spec is not None:

            def step_wall() -> float | None:
                step, wall0 = tester.step_time_s, runner.wall0_s if runner else None
                return None if step is None or wall0 is None else wall0 + step

            gateway = _GatewayThread(ecu_spec, spec, scenario, nodes.db, step_wall)
        _start_processes(commands, key, procs)
        _wait_for_node_processes(procs, watch, spec)
        runner = RealTimeRunner(tester, tester_bus, config=scenario.runtime)
        _drive_tester(runner, tester, scenario, procs, spec, attach=attach, watch=watch)
    except NodeStalledError as err:
        raise NodeStalledError(f"{err}; the log is complete: {log_path}") from None
    finally:
        if runner is not None:
            runner.stop.set()
        if freshness_file is not None:
            save_freshness(freshness_file, tester.setpoint_codec.freshness)
        summaries = _stop_processes(procs)
        if gateway is not None:
            wire = gateway.stop()
            faults = gateway.faults()
        if notifier is not None:
            notifier.stop()
        drops = _bus_drops(dict(zip(("recorder", "tester"), buses)), wire, summaries)
        for b in buses:
            b.shutdown()
        recorder.stop()
    recorder.check()
    assert runner is not None
    result = _process_run_result(
        scenario,
        nodes,
        recorder,
        traffic,
        runner,
        summaries,
        wire,
        spec,
        ecu_spec,
        attach=attach,
        watch=watch,
    )
    result.faults = faults
    result.timing["kernel_drops"] = drops
    result.timing["losses"] = losses(result.timing)
    return result


def _bus_drops(
    buses: dict[str, can.BusABC],
    wire: dict[str, Any] | None,
    summaries: dict[str, dict[str, Any]] | None = None,
) -> dict[str, int]:
    """Per reader (the recorder, the tester, the gateway's sides as ``gateway:SIDE``, the
    node processes by their summaries): the frames the kernel dropped in front of it; only
    buses that tell (socketcan)."""
    drops = {name: n for name, bus in buses.items() if (n := kernel_drops(bus)) is not None}
    for side, n in ((wire or {}).get("kernel_drops") or {}).items():
        drops[f"gateway:{side}"] = n
    for name, summary in (summaries or {}).items():
        if summary.get("kernel_drops") is not None:
            drops[name] = summary["kernel_drops"]
    return drops


def freshness_state_path(key: bytes) -> Path:
    """Where the harness keeps its command freshness for ``key`` between sessions attached
    to the same nodes (SecOC's sender keeps it in non-volatile memory): in
    ``$XDG_STATE_HOME/hilbench`` (default ``~/.local/state/hilbench``), named by a hash of
    the key (the key itself is never written)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    digest = hashlib.sha256(b"hilbench freshness " + key).hexdigest()[:16]
    return Path(base) / "hilbench" / f"secoc-freshness-{digest}"


def load_freshness(path: Path) -> int:
    """The freshness the last session ended at (0: none, or unreadable: said as a
    ``ConfigError`` naming the file)."""
    try:
        return secoc.read_freshness(path)
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the command freshness: {err.strerror}") from None
    except ValueError as err:
        raise ConfigError(str(err)) from None


def save_freshness(path: Path, value: int) -> None:
    write_atomic(path, f"{value}\n", what="the command freshness")


def _process_commands(
    scenario: Scenario,
    spec: BusSpec,
    ecu_spec: BusSpec | None,
    dbc_file: Path | None,
    *,
    attach: bool,
    scenario_file: Path,
    unsafe_ideal_ecu: bool = False,
) -> dict[str, list[str]]:
    """The node processes to start, by name: the plant and the ECU on ``spec`` (none when
    attached: they run already; the plant only with ``scenario.run.external_ecu``), the ECU
    on ``ecu_spec`` instead when a gateway joins it.
    Each ``--supervised``: it stops when this process dies."""

    def on(bus: BusSpec) -> dict[str, list[str]]:
        return node_commands(
            scenario,
            str(bus),
            dbc_file,
            scenario_file=scenario_file,
            unsafe_ideal_ecu=unsafe_ideal_ecu,
        )

    commands = {} if attach else on(spec)
    if scenario.run.external_ecu:
        commands.pop("ecu", None)  # it is on the bus already
    elif ecu_spec is not None:
        commands["ecu"] = on(ecu_spec)["ecu"]
    return {name: [*cmd, "--supervised"] for name, cmd in commands.items()}


def _refuse_busy_bus(
    spec: BusSpec, nodes: BenchNodes, listen_s: float, *, ecu_expected: bool = False
) -> None:
    """Listen ``listen_s`` on ``spec``; a ``BusBusyError`` naming the frames heard if any
    is one of the bench's DBC (another bench's nodes run there: a second ECU and plant
    beside this run's would double every frame and fight over the tank). ``ecu_expected``:
    the ECU's own frames are the ECU under test (``run.external_ecu``), not refused."""
    ids = {
        m.frame_id: m.name
        for m in nodes.db.messages
        if not (ecu_expected and m.senders and all(s == "ECU" for s in m.senders))
    }
    heard: dict[str, int] = {}
    bus = open_bench_bus(spec)
    try:
        deadline = time.monotonic() + listen_s
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(timeout=left)
            if msg is not None and msg.arbitration_id in ids:
                name = ids[msg.arbitration_id]
                heard[name] = heard.get(name, 0) + 1
    finally:
        bus.shutdown()
    if heard:
        frames = ", ".join(f"{n} x{c}" for n, c in sorted(heard.items()))
        raise BusBusyError(
            f"bus {spec} is in use: another bench's nodes are on it ({frames} in "
            f"{listen_s:g} s, run.busy_listen_s): stop them, or test them with --attach"
            + (" (--external-ecu expects only the ECU's frames)" if ecu_expected else "")
        )


class _Alive:
    """Whether a frame of one message with an alive counter is a sign that its sender
    steps: the E2E check (length, CRC, a counter that moved) where the message is protected,
    else a counter (the DBC's ``Counter`` signal) other than the id's last frame's."""

    __slots__ = ("_e2e", "_last", "_message")

    def __init__(self, codec: FrameCodec) -> None:
        self._e2e = E2EReceiver(codec, authenticate=False) if codec.protected else None
        self._message = codec.message
        self._last: object = None

    def check(self, data: bytes | bytearray) -> bool:
        if self._e2e is not None:
            return self._e2e.check(data) in ACCEPTED
        try:
            signals = self._message.decode(bytes(data), decode_choices=False)
            counter = signals["Counter"]  # type: ignore[call-overload]
        except Exception:  # a garbled frame (cantools raises several kinds)
            return False
        moved, self._last = counter != self._last, counter
        return moved


class _FrameWatch(can.Listener):
    """When each node's frames last arrived (the harness's monotonic clock), to tell a node
    that stopped stepping (frozen by SIGSTOP, starved) from one that runs: by the DBC's
    senders, ECU (MotorVoltage, EcuStatus, ...) and PLANT (TankLevel, PumpSpeed). It also
    keeps the ECU's states as its EcuStatus frames said them (``ecu_observed``): what the
    run knows of an ECU it did not start.

    Where a node sends messages with an alive counter, only their valid frames are signs of
    life: the counter moved on since the id's last frame, and the E2E CRC passes where the
    message has one (``_Alive``). A CAN controller that goes on resending its last frames
    after its CPU stopped (cyclic transmission in hardware), or a garbled frame, is not a
    node that steps; a fault that drops or corrupts one of its messages leaves it the
    others. ``clock``: the harness's monotonic clock (a test gives its own)."""

    #: The most state changes kept (an ECU flapping between states all run long).
    MAX_STATES = 64

    def __init__(
        self,
        nodes: BenchNodes,
        scenario: Scenario,
        *,
        attach: bool,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.sender = {
            m.frame_id: s.lower() for m in nodes.db.messages for s in m.senders if s != "TESTER"
        }
        self.names = {m.frame_id: m.name for m in nodes.db.messages}
        #: The validity check of each message with an alive counter a watched node sends;
        #: a node with one shows life only through them (``life``: the ids that count).
        self._alive = {
            i: _Alive(codec)
            for i in self.sender
            if (codec := FrameCodec(nodes.db, self.names[i])).counted
        }
        counted_nodes = {self.sender[i] for i in self._alive}
        self.life = {
            i for i, n in self.sender.items() if i in self._alive or n not in counted_nodes
        }
        self._clock = clock
        self.first: dict[str, float] = {}
        self.last: dict[str, float] = {}
        self.started = clock()
        resolved = nodes.scenario
        levels = [p for p in resolved.sensor_periods_s() if p is not None]
        ecu_here = not attach and not scenario.run.external_ecu
        periods = {
            "ecu": nodes.ecu.period_s if ecu_here else None,
            "plant": None if attach or not levels else min(levels),
        }
        self._status = nodes.db.get_message_by_name("EcuStatus")
        #: Decoded only for an ECU not started here (its counters say the rest of ours).
        self._observe = not ecu_here
        #: (state, s from the watch's start) at each change of EcuStatus.State
        self.states: list[tuple[str, float]] = []
        floor = scenario.run.stall_timeout_s
        self.timeout_s = {
            n: max(floor, STALL_PERIODS * p) if p is not None else floor for n, p in periods.items()
        }
        #: What a node's signs of life are, for the messages that say it stopped.
        self.frames = {
            n: ("valid " if any(self.sender[i] == n for i in self._alive) else "")
            + "/".join(self.names[i] for i in self.life if self.sender[i] == n)
            for n in periods
        }

    def on_message_received(self, msg: can.Message) -> None:
        i = msg.arbitration_id
        node = self.sender.get(i)
        if node is None:
            return
        now = self._clock()
        if self._observe and i == self._status.frame_id:
            self._note_state(msg, now)
        alive = self._alive.get(i)
        if i in self.life and (alive is None or alive.check(msg.data)):
            self.first.setdefault(node, now)
            self.last[node] = now

    def _note_state(self, msg: can.Message, now: float) -> None:
        try:
            state = str(self._status.decode(msg.data, decode_choices=True)["State"])
        except Exception:  # a garbled frame says no state
            return
        if (not self.states or self.states[-1][0] != state) and len(self.states) < self.MAX_STATES:
            self.states.append((state, round(now - self.started, 6)))

    def ecu_observed(self) -> dict[str, Any]:
        """What the bus showed of the ECU, JSON-ready: when its first frame came (s from
        the watch's start, None: never), and each state its EcuStatus frames said, with
        when it was first said."""
        first = self.first.get("ecu")
        return {
            "first_frame_s": None if first is None else round(first - self.started, 6),
            "states": [{"state": st, "at_s": t} for st, t in self.states],
        }

    def stalled(self) -> tuple[str, float, float] | None:
        """(node, when its last frame came, how long ago) of a node that has sent before
        and has been silent past its timeout, in s from the watch's start; else None."""
        now = self._clock()
        for node, last in self.last.items():
            if now - last > self.timeout_s.get(node, float("inf")):
                return node, last - self.started, now - last
        return None


#: How long a node process started here may take to send its first frame (its interpreter
#: and imports: 47 s for the plant on tools/vm-run's emulated CPU) before the run says so.
NODE_START_S = 300.0
#: How many tester steps (100 ms each: a minute) a run waits for the ECU to reach RUN; the
#: tester starts once the node processes started here are all on the bus.
RUN_WAIT_STEPS = 600


def _stopped(name: str, proc: subprocess.Popen[str]) -> BusOpenError:
    """The error for node process ``name``, which has exited: its status, its last line."""
    err = (proc.stderr.read() if proc.stderr else "").strip().splitlines()
    return BusOpenError(
        f"{name} process stopped (exit {proc.returncode}): {err[-1] if err else 'no message'}"
    )


def _wait_for_node_processes(
    procs: dict[str, subprocess.Popen[str]], watch: _FrameWatch, spec: BusSpec
) -> None:
    """Until every node process started here has sent a frame on ``spec``: the tester's
    commands start only then. A cold start (an interpreter, numpy, scipy) takes most of a
    minute on a slow machine (47 s for the plant on tools/vm-run's emulated CPU), and a
    command sent before the ECU listens is worse than late: SecOC carries only the low 8
    bits of its freshness, so an ECU that first hears the tester after 256 commands cannot
    place them and refuses every one as a failed MAC. A ``BusOpenError`` if a process
    stops, or sends nothing in ``NODE_START_S``."""
    here = [n for n in procs if n in watch.timeout_s]
    give_up = time.monotonic() + NODE_START_S
    while not all(n in watch.first for n in here):
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise _stopped(name, proc)
        if time.monotonic() > give_up:
            silent = ", ".join(n for n in here if n not in watch.first)
            raise BusOpenError(
                f"the {silent} process sent no frame on {spec} in {NODE_START_S:g} s "
                "of starting: it is running, but not on that bus, or not stepping"
            )
        time.sleep(0.05)


def _drive_tester(
    runner: RealTimeRunner,
    tester: Tester,
    scenario: Scenario,
    procs: dict[str, subprocess.Popen[str]],
    spec: BusSpec,
    *,
    attach: bool,
    watch: _FrameWatch | None = None,
) -> None:
    """Run the tester's runner in a thread until the step plus the run's duration, looking
    every 0.2 s at the node processes: a ``BusOpenError`` if one stopped, or (an ECU not
    started here: attached, external) if no ECU answered within ``run.ecu_wait_s``; a
    ``NodeStalledError`` if ``watch`` says a node's frames stopped; the run gives up after
    a minute without the ECU running."""

    def end() -> float:  # the step may wait for the ECU to come up and run
        start = tester.step_time_s if tester.step_time_s is not None else 1e9
        return start + scenario.run.duration_s

    external = scenario.run.external_ecu
    thread = threading.Thread(target=runner.run, kwargs={"until_s": end}, daemon=True)
    thread.start()

    def check_processes() -> None:
        for name, proc in procs.items():
            if proc.poll() is not None:  # a node that died: say so, not hang
                runner.stop.set()
                thread.join(timeout=5)
                raise _stopped(name, proc)
        stalled = watch.stalled() if watch is not None else None
        if watch is not None and stalled is not None:
            node, last_s, silent_s = stalled
            runner.stop.set()
            thread.join(timeout=5)
            frozen = procs.get(node)
            who = (
                f"{node} process (pid {frozen.pid})"
                if frozen
                else f"{'attached' if attach else 'external'} {node}"
            )
            raise NodeStalledError(
                f"{who} stopped stepping: no {watch.frames[node]} frame since "
                f"{last_s:.2f} s into the run, {silent_s:.2f} s ago (limit "
                f"{watch.timeout_s[node]:g} s, run.stall_timeout_s): frozen or overloaded"
            )

    while thread.is_alive():
        thread.join(timeout=0.2)
        check_processes()
        elsewhere = "--attach" if attach else "--external-ecu" if external else None
        wait_s = scenario.run.ecu_wait_s
        if (
            elsewhere is not None
            and tester.status_frames == 0
            and runner.stats.steps * tester.period_ns > wait_s * 1e9
        ):
            runner.stop.set()
            thread.join(timeout=5)
            raise BusOpenError(
                f"{elsewhere}: no ECU on {spec}: no EcuStatus frame in {wait_s:g} s "
                f"(run.ecu_wait_s): start the ECU on it first (the bench's: python -m "
                f"firmware_sim --bus {spec}), or leave out {elsewhere}"
            )
        if tester.step_time_s is None and runner.stats.steps > RUN_WAIT_STEPS:
            runner.stop.set()  # a minute without the ECU running
    # A node that died after the last look (in the run's last 0.2 s) is a crash too,
    # not a run whose node summary is merely empty.
    check_processes()


def _process_run_result(
    scenario: Scenario,
    nodes: BenchNodes,
    recorder: Recorder,
    traffic: TrafficStats,
    runner: RealTimeRunner,
    summaries: dict[str, dict[str, Any]],
    wire: dict[str, Any] | None,
    spec: BusSpec,
    ecu_spec: BusSpec | None,
    *,
    attach: bool,
    watch: _FrameWatch,
) -> RunResult:
    """The result of a run with node processes: the step's time on the tester's wall clock,
    the tester's timing and the processes' own (from their summaries), their counters. An
    external ECU's counters are its own: ``result.ecu`` says what its frames showed."""
    external = scenario.run.external_ecu
    tester = nodes.tester
    if tester.step_time_s is None:
        raise ConfigError(f"{scenario.label}: the ECU never reached RUN, so no step was applied")
    assert runner.wall0_s is not None
    t_step_wall = runner.wall0_s + tester.step_time_s
    timing: dict[str, Any] = {
        "bus": str(spec),
        **({"ecu_bus": str(ecu_spec), "recorded_side": "plant"} if ecu_spec is not None else {}),
        "attached": attach,
        **({"external_ecu": True} if external else {}),
        "runners": {
            "tester": runner.stats.to_dict(),
            **{k: v.get("timing", {}) for k, v in summaries.items()},
        },
        # Attached, the ECU's counters stay in its process (its summary goes to its own stdout).
        "ecu_overruns": summaries.get("ecu", {}).get("counters", {}).get("overruns"),
        **traffic.result(),
    }
    result = collect_result(nodes.scenario, nodes, recorder, t_step=t_step_wall, timing=timing)
    result.log_time_base, result.log_start_unix_s = "wall-clock", runner.wall0_s
    result.ecu = summaries.get("ecu", {}).get("counters") or {}
    if external:
        observed = {"period_s": timing["ecu_period_s"], **watch.ecu_observed()}
        result.ecu = {"external": True, "observed": observed}
    result.plant = summaries.get("plant", {}).get("counters") or {}
    result.wire = wire
    return result


def _stop_processes(procs: dict[str, subprocess.Popen[str]]) -> dict[str, dict[str, Any]]:
    """SIGTERM each node (a clean stop; SIGCONT after it, so that a node someone froze with
    SIGSTOP takes it too) and read the summary line it prints."""
    summaries: dict[str, dict[str, Any]] = {}
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            if hasattr(signal, "SIGCONT"):
                os.kill(proc.pid, signal.SIGCONT)
    for name, proc in procs.items():
        summaries[name] = last_json_line(proc)
    return summaries


def last_json_line(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> dict[str, Any]:
    """The summary a stopping process prints as its last line of stdout ({} if it printed
    none, or not JSON), once it has ended; killed if it takes longer than ``timeout_s``."""
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    lines = (out or "").strip().splitlines()
    try:
        summary = json.loads(lines[-1]) if lines else {}
    except json.JSONDecodeError:
        return {}
    return summary if isinstance(summary, dict) else {}
