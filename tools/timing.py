"""Real-time timing (and, with ``--memory``, memory) of the bench, against the clock.

Run from the project root::

    .venv/bin/python tools/timing.py                          # 60 s at 100 Hz and 1 kHz
    .venv/bin/python tools/timing.py --duration 3 --buses virtual --json t.json
    .venv/bin/python tools/timing.py --memory --duration 600 --buses remote

What it measures
----------------
Every run is one step test of the ECU (PID 12/15/3, step at 0.3 s, then ``--duration``
seconds) through the project's own ``hilbench.realtime.run_realtime``, with the sensors
and the ECU at the same period (10 ms at 100 Hz, 1 ms at 1 kHz). The ECU's task runs
``min(1 ms, period / 2)`` after the sensors sample (``ecu.phase_s``): 1 ms at
100 Hz, 0.5 ms at 1 kHz, so in every period the ECU runs after the sample it should use.
For each (bus, rate) the table gives, all from ``RunResult.timing``:

- ECU period jitter p50/p99/max: ``|interval - period|`` of consecutive MotorVoltage frames
  as the recorder saw them;
- ECU overruns: control cycles the ECU skipped because it ran a period or more late;
- sensor-to-actuator latency p50/p99/max: for each MotorVoltage frame, the time since the
  TankLevel frame before it. It includes the ECU's phase by design (the task waits for it);
- stale commands (MotorVoltage sent more than the ECU's phase and half a period after the
  last TankLevel frame: computed from the sample before) and frames lost (alive-counter gaps);
- each runner's lateness p50/p99/max (tester, plant, ECU: how late their steps started after
  their deadlines), beside the same figures of a bare Python loop (``tools/bare_loop.py``)
  started as its own process for the same run at the same period: deadlines ``t0 + k *
  period`` on the monotonic clock, each waited for with ``time.sleep``, nothing else done.
  It starts just before ``run_realtime`` (so it also sees the node processes start) and is
  stopped when it returns. It suffers the same load as the bench, so each runner's figure
  is also given as a ratio to the loop's: the machine's own floor, measured in the same
  minute. With ``--memory`` there is no bare loop.

``--wait sleep,hybrid`` runs every (bus, rate) once per wait mode, back to back, so the
modes are compared under the same load: ``sleep`` sleeps in ``recv`` to each deadline,
``hybrid`` sets ``runtime.spin_s`` (``--spin``, default 0.2 ms): sleep until that long
before the deadline, then poll ``recv(timeout=0)``.

Buses: ``virtual`` (python-can's in-process bus, every node a thread here), ``remote``
(python-can-remote's server, started here on a free loopback port; plant and ECU are
processes), ``vcan`` (``socketcan:vcan0``, only where the interface exists, e.g. inside
``tools/vm-run``; plant and ECU are processes).

``--memory`` makes one long run at one rate (100 Hz by default) on one bus and samples the
resident set size (VmRSS) of this process and of its child processes (the node processes
and the remote server) every 10 s, from a thread started before the run.

It is a benchmark, not a test. The targets are ratios, since absolute microseconds depend
on the machine and its load: each runner's lateness p99 at most 1.5 times the bare loop's
p99, at 100 Hz and at 1 kHz. They are printed met/not met and the exit status is 0 whatever
the verdict (1 if a run failed, 2 for bad options, 130 if interrupted). Each configuration
runs once: the figures are one run's, not medians. The machine line says what they were
measured on.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchmark import cpu_model  # tools/benchmark.py, beside this script

from hilbench.errors import BenchError
from hilbench.realtime import last_json_line, run_realtime
from hilbench.scenario import MIN_PERIOD_S, Scenario
from nodekit.cli import OneLineParser, positive_seconds

PROG = "timing"
BUSES = ("virtual", "remote", "vcan")
VIRTUAL_SPEC = "virtual:hilbench-timing"
VCAN_SPEC = "socketcan:vcan0"
VCAN_SYSFS = Path("/sys/class/net/vcan0")
REMOTE_CHANNEL = "timing"
STEP_AT_S = 0.3
GAINS = {"kp": 12.0, "ki": 15.0, "kd": 3.0}
SAMPLE_EVERY_S = 10.0  #: --memory: RSS sampling interval
GROWTH_FROM_S = 60.0  #: --memory: growth is measured from the sample at this time

OVERRUN_RATE_HZ = 100.0  #: --memory's default rate
BARE_LOOP = Path(__file__).resolve().with_name("bare_loop.py")
#: The bare loop may run this much longer than the run's step and duration (the nodes'
#: start, the aligned start); it is stopped when the run ends.
BARE_EXTRA_S = 30.0
#: Targets: each runner's lateness p99 at most this many times the bare loop's p99, in the
#: same run, at each of these rates.
RATIO_P99_MAX = 1.5
RATIO_RATES_HZ = (100.0, 1000.0)
WAITS = ("sleep", "hybrid")
RUNNERS = ("tester", "plant", "ecu")


def phase_s(period_s: float) -> float:
    """When in its period the ECU runs: after the sensors' sample, within the period."""
    return min(0.001, period_s / 2)


# -- options ---------------------------------------------------------------------------------


def rates_list(text: str) -> list[float]:
    """argparse type: comma-separated rates in Hz, each a period >= MIN_PERIOD_S."""
    rates: list[float] = []
    for part in text.split(","):
        try:
            hz = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected rates in Hz separated by commas, e.g. 100,1000, got {text!r}"
            ) from None
        if not (math.isfinite(hz) and 0 < hz <= 1 / MIN_PERIOD_S):
            raise argparse.ArgumentTypeError(
                f"each rate must be in (0, {1 / MIN_PERIOD_S:g}] Hz, got {part!r}"
            )
        if hz not in rates:
            rates.append(hz)
    return rates


def _names(text: str, choices: Sequence[str], what: str) -> list[str]:
    """Comma-separated names out of ``choices``, each once, in the order given."""
    names: list[str] = []
    for part in text.split(","):
        name = part.strip()
        if name not in choices:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {name!r} (choose from {', '.join(choices)})"
            )
        if name not in names:
            names.append(name)
    return names


def buses_list(text: str) -> list[str]:
    """argparse type: comma-separated bus names out of BUSES."""
    return _names(text, BUSES, "bus")


def waits_list(text: str) -> list[str]:
    """argparse type: comma-separated wait modes out of WAITS."""
    return _names(text, WAITS, "wait")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = OneLineParser(
        prog=PROG,
        description="ECU period jitter, overruns, sensor-to-actuator latency, stale commands, "
        "lost frames and runner lateness of real-time runs (hilbench.realtime.run_realtime) at "
        "each rate on each bus; or, with --memory, the RSS of this process and its children "
        "over one long run. One run per configuration; see the module docstring.",
    )
    parser.add_argument(
        "--duration",
        type=positive_seconds,
        default=60.0,
        metavar="SECONDS",
        help="seconds of each run after the step (default 60)",
    )
    parser.add_argument(
        "--rates",
        type=rates_list,
        default=None,
        metavar="HZ[,HZ...]",
        help="ECU and sensor rates (default 100,1000; with --memory 100)",
    )
    parser.add_argument(
        "--buses",
        type=buses_list,
        default=None,
        metavar="BUS[,BUS...]",
        help=f"out of {', '.join(BUSES)} (default virtual,remote; --memory needs exactly one)",
    )
    parser.add_argument(
        "--wait",
        type=waits_list,
        default=["sleep"],
        metavar="WAIT[,WAIT...]",
        help="how the runners wait for their deadlines, one run per mode, back to back: "
        "sleep (in recv, to the deadline) or hybrid (sleep, then poll recv for the last "
        "--spin seconds: runtime.spin_s); default sleep",
    )
    parser.add_argument(
        "--spin",
        type=positive_seconds,
        default=0.0002,
        metavar="SECONDS",
        help="runtime.spin_s of the hybrid wait (default 0.0002)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("hilbench-out/timing"),
        metavar="DIR",
        help="where the candump logs go (default hilbench-out/timing)",
    )
    parser.add_argument(
        "--json", type=Path, default=None, metavar="FILE", help="also write every figure to FILE"
    )
    parser.add_argument(
        "--memory",
        action="store_true",
        help="one long run on one bus at one rate, sampling RSS every "
        f"{SAMPLE_EVERY_S:g} s, instead of the timing table",
    )
    args = parser.parse_args(argv)
    if args.memory:
        if args.buses is None or len(args.buses) != 1:
            parser.error("argument --buses: --memory needs exactly one bus, e.g. --buses remote")
        if args.rates is None:
            args.rates = [OVERRUN_RATE_HZ]
        elif len(args.rates) != 1:
            parser.error("argument --rates: --memory runs at one rate, e.g. --rates 100")
        if len(args.wait) != 1:
            parser.error("argument --wait: --memory runs one wait, e.g. --wait sleep")
    args.rates = args.rates or [100.0, 1000.0]
    args.buses = args.buses or ["virtual", "remote"]
    if "hybrid" in args.wait and args.spin >= 1.0 / max(args.rates):
        parser.error(
            f"argument --spin: {args.spin:g} s is not shorter than the shortest period "
            f"({1.0 / max(args.rates):g} s): the runners would poll all the time"
        )
    return args


# -- buses -----------------------------------------------------------------------------------


class Skipped(Exception):
    """A bus that is not available here; the message says why."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def remote_server(timeout_s: float = 15.0) -> Iterator[str]:
    """python-can-remote's server on a free loopback port (never 0.0.0.0); its bus spec.

    Its own session, so a Ctrl-C at the terminal stops the nodes first and the server here,
    in the ``finally``."""
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "can_remote",
            "-i",
            "virtual",
            "-c",
            REMOTE_CHANNEL,
            "-H",
            "127.0.0.1",
            "-p",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                raise BenchError(
                    f"python-can-remote server exited at start (status {proc.returncode})"
                )
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise BenchError(
                        f"python-can-remote server: port {port} did not accept "
                        f"within {timeout_s:g} s"
                    ) from None
                time.sleep(0.1)
        yield f"remote:ws://127.0.0.1:{port}/"
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextmanager
def open_spec(bus: str) -> Iterator[str]:
    """The bus spec for a bus name, with whatever it needs running for the block."""
    if bus == "virtual":
        yield VIRTUAL_SPEC
    elif bus == "remote":
        with remote_server() as spec:
            yield spec
    elif bus == "vcan":
        if not VCAN_SYSFS.exists():
            raise Skipped(
                f"vcan skipped: {VCAN_SYSFS} does not exist (no vcan0 here; "
                "run `sudo tools/vcan-up vcan0` or use tools/vm-run)"
            )
        yield VCAN_SPEC
    else:
        raise ValueError(bus)


# -- one run ---------------------------------------------------------------------------------


@dataclass
class Row:
    """One (bus, rate, wait) run and what it measured, with the bare loop run beside it."""

    bus: str
    rate_hz: float
    wait: str = "sleep"
    spin_s: float = 0.0  #: runtime.spin_s of the run (0 with wait "sleep")
    #: the bare loop's JSON line (``tools/bare_loop.py``), or {} if it gave none
    floor: dict[str, Any] = field(default_factory=dict)
    spec: str = ""
    wall_s: float | None = None
    after_step_s: float | None = None  #: measured: the last level frame after the step
    timing: dict[str, Any] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)
    log: str = ""
    error: str | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def phase_s(self) -> float:
        return phase_s(self.period_s)

    def get(self, *keys: str) -> Any:
        value: Any = self.timing
        for key in keys:
            if not isinstance(value, dict) or key not in value:
                return None
            value = value[key]
        return value

    @property
    def lost(self) -> int | None:
        lost = self.get("frames_lost")
        return None if lost is None else int(sum(lost.values()))

    def lateness(self) -> dict[str, dict[str, float | None]]:
        """Each runner's lateness p50/p99/max in us, tester, plant, ECU first."""
        runners = self.get("runners") or {}
        names = sorted(runners, key=lambda n: ([*RUNNERS, n]).index(n))
        return {
            name: {k: _num((runners[name].get("lateness_us") or {}).get(k)) for k in STATS}
            for name in names
        }

    def floor_lateness(self) -> dict[str, float | None]:
        """The bare loop's lateness p50/p99/max in us (None: no figure)."""
        s = self.floor.get("lateness_us") or {}
        return {k: _num(s.get(k)) for k in STATS}

    def ratios(self) -> dict[str, dict[str, float | None]]:
        """Each runner's lateness p50/p99/max over the bare loop's same statistic (None
        where either is missing or the loop's is 0)."""
        floor = self.floor_lateness()
        return {
            name: {k: _ratio(s[k], floor[k]) for k in STATS} for name, s in self.lateness().items()
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "bus": self.bus,
            "spec": self.spec,
            "rate_hz": self.rate_hz,
            "ecu_period_s": self.period_s,
            "ecu_phase_s": self.phase_s,
            "wall_s": self.wall_s,
            "after_step_s": self.after_step_s,
            "error": self.error,
            "ecu_period_jitter_us": self.get("ecu_period_jitter_us"),
            "ecu_overruns": self.get("ecu_overruns"),
            "sensor_to_actuator_latency_us": self.get("sensor_to_actuator_latency_us"),
            "stale_commands": self.get("stale_commands"),
            "frames_lost": self.lost,
            "wait": self.wait,
            "spin_s": self.spin_s,
            "runner_lateness_us": self.lateness(),
            "bare_loop": self.floor,
            "lateness_over_bare_loop": self.ratios(),
            "frames": self.frames,
            "log": self.log,
            "timing": self.timing,
        }


STATS = ("p50", "p99", "max")


def _ratio(value: float | None, floor: float | None) -> float | None:
    return None if value is None or floor is None or floor <= 0 else value / floor


def scenario(rate_hz: float, duration_s: float, spin_s: float = 0.0) -> Scenario:
    period = 1.0 / rate_hz
    return Scenario(name=f"timing {rate_hz:g} Hz").with_settings(
        [
            ("ecu.kp", GAINS["kp"]),
            ("ecu.ki", GAINS["ki"]),
            ("ecu.kd", GAINS["kd"]),
            ("ecu.period_s", period),
            ("ecu.phase_s", phase_s(period)),
            ("sensors.level_period_s", period),
            ("sensors.speed_period_s", period),
            ("run.step_at_s", STEP_AT_S),
            ("run.duration_s", duration_s),
            ("runtime.spin_s", spin_s),
        ]
    )


@contextmanager
def bare_loop(row: Row, duration_s: float) -> Iterator[None]:
    """``tools/bare_loop.py`` as its own process for the block, at the row's period (at
    most ``duration_s``), the block entered once it says it has started; SIGTERM at the
    block's end stops it, and its last JSON line goes into ``row.floor``. Killed if the
    block ends with an exception (a failure, Ctrl-C)."""
    proc = subprocess.Popen(
        [sys.executable, str(BARE_LOOP), repr(row.period_s), repr(duration_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    ok = False
    try:
        assert proc.stdout is not None
        proc.stdout.readline()  # its "started" line: ready, and SIGTERM is a clean stop
        yield
        ok = True
    finally:
        if ok:
            proc.terminate()  # a clean stop at its next deadline, with its summary
        else:
            proc.kill()
        row.floor = last_json_line(proc)


def run_one(row: Row, spec: str, duration_s: float, out: Path, *, floor: bool = True) -> None:
    """Run ``row``'s configuration on ``spec``, with the bare loop beside it if ``floor``;
    fills the row in (``error`` on a failure)."""
    row.spec = spec
    log = out / f"{row.bus}-{row.rate_hz:g}hz-{row.wait}.log"
    t0 = time.monotonic()
    try:
        with bare_loop(row, STEP_AT_S + duration_s + BARE_EXTRA_S) if floor else nullcontext():
            result = run_realtime(scenario(row.rate_hz, duration_s, row.spin_s), log, bus=spec)
    except BenchError as err:
        row.error = str(err)
        return
    finally:
        row.wall_s = time.monotonic() - t0
    row.timing = result.timing
    row.frames = dict(result.frames)
    row.after_step_s = float(result.bus_t[-1]) if result.bus_t.size else 0.0
    row.log = str(result.log)


# -- memory ----------------------------------------------------------------------------------


def rss_kib(pid: int) -> int | None:
    """VmRSS of ``pid`` in KiB, or None if it is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def children(pid: int) -> list[int]:
    """Child processes of ``pid``: /proc/PID/task/*/children where the kernel has it, else a
    scan of every /proc/*/stat for the parent."""
    task_dir = Path(f"/proc/{pid}/task")
    found: list[int] = []
    have_children_files = False
    try:
        for task in task_dir.iterdir():
            try:
                found += [int(p) for p in (task / "children").read_text().split()]
                have_children_files = True
            except OSError:
                pass
    except OSError:
        pass
    if have_children_files:
        return sorted(set(found))
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()  # the name may hold spaces and ')'
        if len(fields) > 1 and fields[1] == str(pid):
            found.append(int(entry.name))
    return sorted(found)


def process_label(pid: int) -> str:
    """``plant_sim``, ``firmware_sim``, ``can_remote``: the module a child runs, else its name."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return f"pid {pid}"
    words = [a.decode(errors="replace") for a in argv if a]
    if "-m" in words[:-1]:
        return words[words.index("-m") + 1]
    return Path(words[0]).name if words else f"pid {pid}"


class RssSampler(threading.Thread):
    """Samples the RSS of this process and its children every ``every_s`` seconds."""

    def __init__(self, every_s: float = SAMPLE_EVERY_S) -> None:
        super().__init__(name="rss-sampler", daemon=True)
        self.every_s = every_s
        self.samples: list[dict[str, Any]] = []
        self.done = threading.Event()
        self._t0 = time.monotonic()

    def sample(self, during_run: bool = True) -> None:
        me = os.getpid()
        rss: dict[str, int] = {}
        own = rss_kib(me)
        if own is not None:
            rss["this process"] = own
        for pid in children(me):
            value = rss_kib(pid)
            if value is not None:
                label = process_label(pid)
                rss[label if label not in rss else f"{label} ({pid})"] = value
        self.samples.append(
            {"t_s": time.monotonic() - self._t0, "during_run": during_run, "rss_kib": rss}
        )

    def run(self) -> None:
        k = 0
        while True:
            self.sample()
            k += 1
            if self.done.wait(max(0.0, self._t0 + k * self.every_s - time.monotonic())):
                return


def growth(samples: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per process: its last sample during the run minus the one at GROWTH_FROM_S (or, in a
    shorter run, the first one after the first interval), in MiB and MiB per minute, with the
    times used. The sample after the run (results computed) is not used."""
    out: dict[str, dict[str, Any]] = {}
    samples = [s for s in samples if s.get("during_run", True)]
    labels = sorted({k for s in samples for k in s["rss_kib"]})
    for label in labels:
        seen = [(s["t_s"], s["rss_kib"][label]) for s in samples if label in s["rss_kib"]]
        if len(seen) < 2:
            continue
        last_t, last = seen[-1]
        base = next(((t, v) for t, v in seen if t >= GROWTH_FROM_S - 1.0 and t < last_t), None)
        if base is None:  # a short run: from the first sample after warm-up
            base = next(
                ((t, v) for t, v in seen if t >= SAMPLE_EVERY_S - 1.0 and t < last_t), seen[0]
            )
        base_t, base_v = base
        mib = (last - base_v) / 1024.0
        minutes = (last_t - base_t) / 60.0
        out[label] = {
            "from_s": base_t,
            "to_s": last_t,
            "growth_mib": mib,
            "mib_per_min": mib / minutes if minutes > 0 else None,
        }
    return out


# -- the machine -----------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "kernel": platform.release(),
        "in_vm": os.environ.get("HILBENCH_IN_VM") == "1",
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def machine_line(m: dict[str, Any]) -> str:
    start, end = m.get("loadavg_start"), m.get("loadavg_end")
    loads = (
        ""
        if start is None or end is None
        else (f"; load average (1 min) {start[0]:.2f} at start, {end[0]:.2f} at end")
    )
    return (
        f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, kernel "
        f"{m['kernel']}, {'inside the VM (HILBENCH_IN_VM=1)' if m['in_vm'] else 'not in the VM'}"
        f"{loads}"
    )


# -- the report ------------------------------------------------------------------------------


def _num(v: Any) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def _us(v: Any) -> str:
    v = _num(v)
    return "-" if v is None else f"{v:.0f}"


def _int(v: Any) -> str:
    return "-" if v is None else str(v)


def _rate(hz: float) -> str:
    return f"{hz / 1000:g} kHz" if hz >= 1000 else f"{hz:g} Hz"


TABLE_HEAD = (
    "bus",
    "rate",
    "wait",
    "duration s",
    "jitter p50 us",
    "jitter p99 us",
    "jitter max us",
    "overruns",
    "latency p50 us",
    "latency p99 us",
    "latency max us",
    "stale",
    "lost",
)


def _md(head: Sequence[str], rows: Sequence[Sequence[str]], right_from: int = 2) -> list[str]:
    lines = [
        "| " + " | ".join(head) + " |",
        "| " + " | ".join("---" if i < right_from else "---:" for i in range(len(head))) + " |",
    ]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def timing_table(rows: Sequence[Row]) -> list[str]:
    cells = []
    for r in rows:
        if r.error is not None:
            cells.append(
                [r.bus, _rate(r.rate_hz), r.wait, "failed", *["-"] * (len(TABLE_HEAD) - 4)]
            )
            continue
        jit = r.get("ecu_period_jitter_us") or {}
        lat = r.get("sensor_to_actuator_latency_us") or {}
        cells.append(
            [
                r.bus,
                _rate(r.rate_hz),
                r.wait,
                "-" if r.after_step_s is None else f"{r.after_step_s:.1f}",
                _us(jit.get("p50")),
                _us(jit.get("p99")),
                _us(jit.get("max")),
                _int(r.get("ecu_overruns")),
                _us(lat.get("p50")),
                _us(lat.get("p99")),
                _us(lat.get("max")),
                _int(r.get("stale_commands")),
                _int(r.lost),
            ]
        )
    return _md(TABLE_HEAD, cells, right_from=3)


def _x(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def lateness_table(rows: Sequence[Row]) -> list[str]:
    """Per run: the bare loop's lateness, then each runner's with its ratios to the loop's."""
    cells = []
    for r in rows:
        if r.error is not None:
            continue
        floor = r.floor_lateness()
        head = [r.bus, _rate(r.rate_hz), r.wait]
        cells.append([*head, "bare loop", *[_us(floor[k]) for k in STATS], "1", "1", "1"])
        ratios = r.ratios()
        for name, s in r.lateness().items():
            cells.append(
                [*head, name, *[_us(s[k]) for k in STATS], *[_x(ratios[name][k]) for k in STATS]]
            )
    if not cells:
        return []
    return _md(
        [
            "bus",
            "rate",
            "wait",
            "runner",
            "lateness p50 us",
            "p99 us",
            "max us",
            "x loop p50",
            "x loop p99",
            "x loop max",
        ],
        cells,
        right_from=4,
    )


def targets(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """The targets, per run and runner: lateness p99 <= RATIO_P99_MAX times the bare loop's
    p99 of the same run, at each of RATIO_RATES_HZ; met / not met (None: not measured)."""
    out: list[dict[str, Any]] = []
    target = f"runner lateness p99 <= {RATIO_P99_MAX:g}x the bare loop's p99"
    for hz in RATIO_RATES_HZ:
        judged = [r for r in rows if r.error is None and r.rate_hz == hz]
        for r in judged:
            ratios = r.ratios()
            if not ratios:
                out.append(
                    {
                        "target": target,
                        "bus": r.bus,
                        "rate_hz": hz,
                        "wait": r.wait,
                        "runner": None,
                        "ratio": None,
                        "met": None,
                        "note": "no runner reported its lateness",
                    }
                )
            for name, ratio in ratios.items():
                v = ratio["p99"]
                out.append(
                    {
                        "target": target,
                        "bus": r.bus,
                        "rate_hz": hz,
                        "wait": r.wait,
                        "runner": name,
                        "ratio": v,
                        "met": None if v is None else v <= RATIO_P99_MAX,
                        "note": "" if v is not None else "no bare-loop figure",
                    }
                )
        if not judged:
            out.append(
                {
                    "target": target,
                    "bus": None,
                    "rate_hz": hz,
                    "wait": None,
                    "runner": None,
                    "ratio": None,
                    "met": None,
                    "note": f"no {_rate(hz)} run",
                }
            )
    return out


def target_lines(items: Sequence[dict[str, Any]]) -> list[str]:
    """One line per run: each runner's p99 ratio and the verdict (met when all are)."""
    verdict = {True: "met", False: "not met", None: "not measured"}
    lines = [
        f"Targets: each runner's lateness p99 <= {RATIO_P99_MAX:g}x the bare loop's p99 in "
        f"the same run, at {' and '.join(_rate(hz) for hz in RATIO_RATES_HZ)}:"
    ]
    runs: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for item in items:
        runs.setdefault((item["bus"], item["rate_hz"], item["wait"]), []).append(item)
    for (bus, hz, wait), group in runs.items():
        if bus is None:
            lines.append(f"- {_rate(hz)}: not measured ({group[0]['note']})")
            continue
        mets = [g["met"] for g in group]
        overall = None if None in mets else all(mets)
        shown = ", ".join(
            f"{g['runner']} {_x(g['ratio'])}x" for g in group if g["runner"] is not None
        )
        lines.append(
            f"- {bus} {_rate(hz)} ({wait}): {shown or group[0]['note']}: {verdict[overall]}"
        )
    return lines


def memory_lines(samples: Sequence[dict[str, Any]], grown: dict[str, dict[str, Any]]) -> list[str]:
    labels = sorted(
        {k for s in samples for k in s["rss_kib"]}, key=lambda k: (k != "this process", k)
    )
    cells = [
        [
            f"{s['t_s']:.0f}" + ("" if s.get("during_run", True) else " (after the run)"),
            *["-" if k not in s["rss_kib"] else f"{s['rss_kib'][k] / 1024:.1f}" for k in labels],
        ]
        for s in samples
    ]
    lines = _md(["t s", *[f"{k} RSS MiB" for k in labels]], cells, right_from=0)
    lines.append("")
    for label in labels:
        g = grown.get(label)
        if g is None:
            lines.append(f"growth {label}: not measurable (fewer than two samples)")
            continue
        per_min = "-" if g["mib_per_min"] is None else f"{g['mib_per_min']:+.2f}"
        lines.append(
            f"growth {label}: {g['growth_mib']:+.2f} MiB from {g['from_s']:.0f} s to "
            f"{g['to_s']:.0f} s, {per_min} MiB/min"
        )
    return lines


def _clean(value: Any) -> Any:
    """JSON without NaN: NaN (a percentile of nothing) becomes null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


# -- main ------------------------------------------------------------------------------------


def _progress(text: str) -> None:
    print(f"[{PROG}] {text}", file=sys.stderr, flush=True)


def _sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # run_realtime and the server's finally clean up as for Ctrl-C


def measure(
    args: argparse.Namespace,
    rows: list[Row],
    notes: list[str],
    on_spec: Callable[[Row], None] | None = None,
) -> None:
    """Every (bus, rate, wait) run, into ``rows``; skipped buses and failures into
    ``notes``. The waits of one (bus, rate) run back to back, so they share the load."""
    for bus in args.buses:
        try:
            for hz in args.rates:
                for wait in args.wait:
                    row = Row(bus, hz, wait, args.spin if wait == "hybrid" else 0.0)
                    try:
                        with open_spec(bus) as spec:
                            if on_spec is not None:
                                on_spec(row)
                            _progress(
                                f"{bus} ({spec}) at {_rate(hz)}, wait {wait}: {STEP_AT_S:g} s "
                                f"+ {args.duration:g} s after the step"
                            )
                            run_one(row, spec, args.duration, args.out, floor=not args.memory)
                    except BenchError as err:
                        row.error = str(err)
                    if row.error is not None:
                        notes.append(f"note: {bus} {_rate(hz)} {wait} failed: {row.error}")
                    rows.append(row)
        except Skipped as why:
            notes.append(f"note: {why}")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(
            f"{PROG}: error: argument --out: cannot create {args.out}: {err.strerror}",
            file=sys.stderr,
        )
        return 2
    previous = signal.signal(signal.SIGTERM, _sigterm)
    machine = machine_info()
    rows: list[Row] = []
    notes: list[str] = []
    sampler: RssSampler | None = None
    interrupted = False
    try:
        if args.memory:
            sampler = RssSampler()

            def start_sampler(row: Row) -> None:  # the bus is up: the server is a child
                assert sampler is not None
                sampler.start()

            measure(args, rows, notes, on_spec=start_sampler)
        else:
            measure(args, rows, notes)
    except KeyboardInterrupt:
        interrupted = True
        notes.append("note: interrupted: the figures are of the runs that finished")
    finally:
        signal.signal(signal.SIGTERM, previous)
        if sampler is not None and sampler.is_alive():
            sampler.done.set()
            sampler.join()
            sampler.sample(during_run=False)  # the nodes have stopped; results computed
    machine["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None

    finished = [r for r in rows if r.error is None]
    settings = {
        "duration_s": args.duration,
        "step_at_s": STEP_AT_S,
        **GAINS,
        "rates_hz": args.rates,
        "buses": args.buses,
        "memory": args.memory,
        "waits": args.wait,
        "spin_s": args.spin if "hybrid" in args.wait else None,
        "runs_per_configuration": 1,
        "statistic": "one run each (no medians)",
    }
    data: dict[str, Any] = {
        "machine": machine,
        "settings": settings,
        "rows": [r.to_dict() for r in rows],
        "notes": notes,
    }
    what = "memory" if args.memory else "timing"
    print(
        f"hilbench real-time {what}: PID {GAINS['kp']:g}/{GAINS['ki']:g}/{GAINS['kd']:g}; "
        f"sensors and ECU at {', '.join(_rate(hz) for hz in args.rates)}, the ECU's task "
        f"min(1 ms, period/2) after the sample; step at {STEP_AT_S:g} s, then "
        f"{args.duration:g} s; one run per row (no medians)"
    )
    if args.memory:
        samples = sampler.samples if sampler is not None else []
        grown = growth(samples)
        data["memory"] = {
            "every_s": SAMPLE_EVERY_S,
            "growth_from_s": GROWTH_FROM_S,
            "samples": samples,
            "growth": grown,
        }
        print()
        print("\n".join(memory_lines(samples, grown)))
        for r in finished:
            print(
                f"run: {r.bus} {_rate(r.rate_hz)}, {r.after_step_s:.1f} s after the step; "
                f"overruns {_int(r.get('ecu_overruns'))}, stale {_int(r.get('stale_commands'))},"
                f" lost {_int(r.lost)}, jitter p99 "
                f"{_us(r.get('ecu_period_jitter_us', 'p99'))} us"
            )
    else:
        verdicts = targets(rows)
        data["targets"] = verdicts
        print()
        print("\n".join(timing_table(rows)))
        late = lateness_table(rows)
        if late:
            print()
            print("\n".join(late))
        print()
        print("\n".join(target_lines(verdicts)))
    print()
    print(machine_line(machine))
    for note in notes:
        print(note)
    if args.json is not None:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(_clean(data), indent=2) + "\n")
            print(f"json: {args.json}")
        except OSError as err:
            print(f"{PROG}: cannot write {args.json}: {err.strerror}", file=sys.stderr)
            return 1
    if interrupted:
        return 130
    if not finished or len(finished) < len(rows):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
