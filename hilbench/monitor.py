"""``hilbench monitor``: a live view of a bus that carries the bench's DBC.

Three parts, so that the figures can be tested without a terminal:

- ``MonitorModel`` takes one received frame at a time (``add``) and keeps what the view
  shows: the last level, setpoint, voltage and speed, the ECU's state and fault bits by
  name, frames and E2E results per message, bus faults, the frames of the last second
  (rates, bus load) and the level since the last setpoint step. ``view(now)`` computes the
  figures, the step's with ``hilbench.metrics.step_metrics`` (the bench's one metrics
  function) on the level seen so far: once against the setpoint (what the step is doing
  now) and once against the last level, as ``hilbench metrics`` measures a log, so that at
  the end of a run the figures are the run's bus figures.
- ``BusReader`` reads the bus in a thread into a bounded queue, and a second thread decodes
  every frame into the model: a slow redraw never stops the reading, and a decoder that
  falls behind by more than ``backlog`` frames drops the newest and counts them.
- ``run_monitor`` redraws at a fixed rate (rich ``Live``) and reads ``q`` from the
  terminal; ``render`` is the dashboard of one ``MonitorView``.

Frames are decoded with ``hilbench.logs.FrameDecoder`` (the log reader's: message by id,
length, E2E profile 2 with ``pump_dbc.E2EReceiver``, cantools), and a frame's bits on the
wire come from ``hilbench.wire.frame_bits``. Times are the frames' own time stamps, s.
"""

from __future__ import annotations

import math
import os
import queue
import select
import sys
import threading
import time
from array import array
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import can
import numpy as np
from cantools.database.can import Database

from firmware_sim import LATCHED, EcuState, Fault
from nodekit.kerneldrops import kernel_drops
from pump_dbc import E2EStatus

from .logs import FrameDecoder
from .metrics import StepMetrics, last_per_instant, step_metrics
from .wire import frame_bits

__all__ = [
    "DEFAULT_BITRATE",
    "BusReader",
    "MonitorModel",
    "MonitorView",
    "braille_plot",
    "render",
    "run_monitor",
    "summary_line",
]

#: The bitrate bus load is given against when the bus's options name none (-b), bit/s.
DEFAULT_BITRATE = 500_000
#: Rates and bus load are over the frames of this trailing window, s.
RATE_WINDOW_S = 1.0
#: Level points the plot keeps over its window (the plot is decimated to these, min-max).
PLOT_BINS = 512
#: Level samples since the step past which its figures are computed at most once a second
#: (``step_metrics`` is linear in them: 100,000 take a few milliseconds).
_STEP_EVERY_N = 100_000
#: EcuStatus's one-bit signals the view lists by name when set (besides the Fault* bits).
_FLAGS = ("ResetNeeded", "OutputLimited")
#: The EcuStatus fault signals a RESET frame must clear (firmware_sim's LATCHED faults).
_LATCHED_SIGNALS = frozenset(f.signal for f in Fault if f & LATCHED)


@dataclass(frozen=True)
class MessageRow:
    """One id's traffic and E2E results."""

    id: str  #: as candump prints it
    name: str | None  #: the DBC message, None for an id the DBC does not know
    frames: int
    rate_hz: float  #: frames in the last ``RATE_WINDOW_S``, per second
    counter_gaps: int  #: E2E: the alive counter skipped (frames lost before this one)
    repeats: int  #: E2E: the alive counter repeated (stale data)
    crc_errors: int  #: E2E: the CRC did not match
    not_decoded: int  #: frames not decoded for any reason (CRC, length, unknown id)

    @property
    def e2e_errors(self) -> int:
        return self.counter_gaps + self.repeats + self.crc_errors


@dataclass(frozen=True)
class StepView:
    """The last setpoint step and the level's figures since it, so far."""

    time_s: float  #: when the step's frame arrived (the frames' time base)
    after_first_s: float  #: that, after the first frame the monitor saw
    before: float | None
    after: float
    samples: int  #: level samples at or after the step
    #: ``step_metrics`` with the setpoint as the final value (None: fewer than 2 samples)
    to_setpoint: StepMetrics | None
    #: ``step_metrics`` with the last level as the final value, as ``hilbench metrics``
    to_last: StepMetrics | None

    @property
    def settled(self) -> bool:
        """Inside the settling band of the setpoint at the last sample."""
        m = self.to_setpoint
        return m is not None and math.isfinite(m.settling_time_s)


@dataclass(frozen=True)
class MonitorView:
    """Everything the dashboard shows at one instant ``now_s`` (the frames' time base)."""

    now_s: float
    frames: int
    rate_hz: float
    bits_per_s: float
    bitrate: int
    bitrate_given: bool
    level_m: float | None
    setpoint_m: float | None
    voltage_v: float | None
    speed_rad_s: float | None
    state: str | None  #: EcuStatus.State by name (the DBC's choices)
    mode: str | None
    faults: list[str]  #: the EcuStatus bits set, by signal name
    rx_error_count: int | None
    messages: list[MessageRow]
    step: StepView | None
    #: what went wrong on the bus: frames of unknown ids, error and remote frames, frames
    #: not decoded, receive errors, frames dropped behind, kernel drops, time going back
    bus_faults: dict[str, int | None]
    backlog: int  #: frames received and not yet decoded
    plot: list[tuple[float, float, float]] = field(repr=False, default_factory=list)
    setpoints: list[tuple[float, float]] = field(repr=False, default_factory=list)
    window_s: float = 10.0

    @property
    def load(self) -> float:
        """The bus's busy fraction over the last ``RATE_WINDOW_S``."""
        return self.bits_per_s / self.bitrate

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None); without the plot's points."""

        def metrics(m: StepMetrics | None) -> dict[str, Any] | None:
            return None if m is None else m.to_dict()

        step = None
        if self.step is not None:
            s = self.step
            step = {
                "time_s": s.time_s,
                "after_first_frame_s": s.after_first_s,
                "before": s.before,
                "after": s.after,
                "samples": s.samples,
                "settled": s.settled,
                "to_setpoint": metrics(s.to_setpoint),
                "to_last": metrics(s.to_last),
            }
        return {
            "now_s": self.now_s,
            "frames": self.frames,
            "rate_hz": self.rate_hz,
            "bus_load": self.load,
            "bitrate": self.bitrate,
            "bitrate_given": self.bitrate_given,
            "level_m": self.level_m,
            "setpoint_m": self.setpoint_m,
            "voltage_v": self.voltage_v,
            "speed_rad_s": self.speed_rad_s,
            "state": self.state,
            "mode": self.mode,
            "faults": self.faults,
            "rx_error_count": self.rx_error_count,
            "messages": [asdict(m) for m in self.messages],
            "step": step,
            "bus_faults": self.bus_faults,
            "backlog": self.backlog,
        }


def _choice_names(db: Database, message: str, signal: str) -> dict[int, str]:
    s = db.get_message_by_name(message).get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (s.choices or {}).items()}


class _Track:
    """One id's counts and the time stamps of its frames in the rate window."""

    __slots__ = ("e2e", "frames", "id_text", "name", "not_decoded", "recent")

    def __init__(self, id_text: str, name: str | None) -> None:
        self.id_text = id_text
        self.name = name
        self.frames = 0
        self.not_decoded = 0
        self.e2e: Counter[E2EStatus] = Counter()
        self.recent: deque[float] = deque()


class MonitorModel:
    """What the monitor knows, one frame at a time (``add``); ``view`` for the figures.

    ``bitrate``: the bus's, for the load (None: ``DEFAULT_BITRATE``, said so in the view);
    ``window_s``: the plot's time span. Not thread-safe: ``BusReader`` holds its lock
    around ``add`` and ``view``."""

    def __init__(self, db: Database, *, bitrate: int | None = None, window_s: float = 10.0) -> None:
        self.decoder = FrameDecoder(db)
        self.bitrate = bitrate or DEFAULT_BITRATE
        self.bitrate_given = bitrate is not None
        self.window_s = window_s
        self._bin_s = window_s / PLOT_BINS
        self._states = _choice_names(db, "EcuStatus", "State") or {int(s): s.name for s in EcuState}
        self._modes = _choice_names(db, "EcuStatus", "Mode")
        status = db.get_message_by_name("EcuStatus")
        self._bits = [
            s.name
            for s in status.signals
            if s.length == 1 and (s.name.startswith("Fault") or s.name in _FLAGS)
        ]
        self.frames = 0
        self.tracks: dict[tuple[bool, int], _Track] = {}
        self.recent_bits: deque[tuple[float, int]] = deque()
        self.faults: Counter[str] = Counter()
        self.values: dict[str, float] = {}
        self.status: dict[str, Any] | None = None
        self.last_t = -math.inf
        self.first_t: float | None = None
        # the last step: (time, setpoint before, after) and the level since it
        self.setpoint: float | None = None
        self.step: tuple[float, float | None, float] | None = None
        self.step_t: array[float] = array("d")
        self.step_y: array[float] = array("d")
        self._step_cache: tuple[int, float, StepView | None] = (-1, -math.inf, None)
        # the plot: level bins (bin index, min, max), setpoint changes (t, value)
        self.bins: deque[list[float]] = deque()
        self.setpoints: deque[tuple[float, float]] = deque()

    def add(self, msg: can.Message) -> None:
        """One received frame (its ``timestamp`` on the bus's time base, s)."""
        t = float(msg.timestamp)
        if msg.is_error_frame:
            self.faults["error frames"] += 1
            return
        if msg.is_remote_frame:
            self.faults["remote frames"] += 1
            return
        if not math.isfinite(t) or t < self.last_t:
            self.faults["stamps back"] += 1
            return
        self.last_t = t
        if self.first_t is None:
            self.first_t = t
        self.frames += 1
        data = bytes(msg.data)
        key = (msg.is_extended_id, msg.arbitration_id)
        message, values, problem, status = self.decoder.decode(
            msg.arbitration_id, msg.is_extended_id, data
        )
        track = self.tracks.get(key)
        if track is None:
            text = f"{key[1]:08X}" if key[0] else f"{key[1]:03X}"
            track = self.tracks[key] = _Track(text, None if message is None else message.name)
        track.frames += 1
        track.recent.append(t)
        # classic CAN's bits; a CAN FD frame's data past 8 bytes counted unstuffed (a bound)
        bits = frame_bits(min(len(data), 8), extended=key[0]) + 8 * max(0, len(data) - 8)
        self.recent_bits.append((t, bits))
        if status is not None:
            track.e2e[status] += 1
        if problem is not None:
            track.not_decoded += 1
            self.faults["unknown ids" if message is None else "not decoded"] += 1
            return
        assert message is not None and values is not None
        self._signals(message.name, values, t)

    def _signals(self, name: str, values: dict[str, Any], t: float) -> None:
        if name == "TankLevel":
            level = float(values["Level"])
            self.values["level"] = level
            self._plot(t, level)
            if self.step is not None:
                self.step_t.append(t)
                self.step_y.append(level)
        elif name == "LevelSetpoint":
            sp = float(values["Setpoint"])
            if self.setpoint is not None and sp != self.setpoint:
                self.step = (t, self.setpoint, sp)
                self.step_t, self.step_y = array("d"), array("d")
            if sp != self.setpoint:
                self.setpoints.append((t, sp))
            self.setpoint = sp
        elif name == "MotorVoltage":
            self.values["voltage"] = float(values["Voltage"])
        elif name == "PumpSpeed":
            self.values["speed"] = float(values["Speed"])
        elif name == "EcuStatus":
            self.status = values

    def _plot(self, t: float, y: float) -> None:
        k = math.floor(t / self._bin_s)
        bins = self.bins
        if bins and bins[-1][0] == k:
            last = bins[-1]
            last[1], last[2] = min(last[1], y), max(last[2], y)
        else:
            bins.append([k, y, y])
        oldest = k - PLOT_BINS
        while bins[0][0] <= oldest:
            bins.popleft()

    def view(self, now: float, *, extra_faults: dict[str, int | None] | None = None) -> MonitorView:
        """The figures at ``now`` (s, the frames' time base: the last frame's stamp plus the
        time since it arrived)."""
        since = now - RATE_WINDOW_S
        rows = []
        total = 0
        for key in sorted(self.tracks):
            tr = self.tracks[key]
            while tr.recent and tr.recent[0] <= since:
                tr.recent.popleft()
            total += len(tr.recent)
            rows.append(
                MessageRow(
                    tr.id_text,
                    tr.name,
                    tr.frames,
                    len(tr.recent) / RATE_WINDOW_S,
                    tr.e2e[E2EStatus.OK_SOME_LOST],
                    tr.e2e[E2EStatus.REPEATED],
                    tr.e2e[E2EStatus.WRONG_CRC],
                    tr.not_decoded,
                )
            )
        recent = self.recent_bits
        while recent and recent[0][0] <= since:
            recent.popleft()
        bits = sum(b for _, b in recent)
        st = self.status
        faults = []
        if st is not None:
            for name in self._bits:
                if st.get(name):
                    faults.append(f"{name} (latched)" if name in _LATCHED_SIGNALS else name)
        keep = self.setpoints
        while len(keep) > 1 and keep[1][0] <= now - self.window_s:
            keep.popleft()
        bus_faults: dict[str, int | None] = {
            k: self.faults[k]
            for k in (
                "unknown ids",
                "not decoded",
                "error frames",
                "remote frames",
                "stamps back",
            )
        }
        bus_faults.update(extra_faults or {})
        return MonitorView(
            now_s=now,
            frames=self.frames,
            rate_hz=total / RATE_WINDOW_S,
            bits_per_s=bits / RATE_WINDOW_S,
            bitrate=self.bitrate,
            bitrate_given=self.bitrate_given,
            level_m=self.values.get("level"),
            setpoint_m=self.setpoint,
            voltage_v=self.values.get("voltage"),
            speed_rad_s=self.values.get("speed"),
            state=None if st is None else self._states.get(int(st["State"]), str(st["State"])),
            mode=None if st is None else self._modes.get(int(st["Mode"]), str(st["Mode"])),
            faults=faults,
            rx_error_count=None if st is None else int(st["RxErrorCount"]),
            messages=rows,
            step=self._step_view(now),
            bus_faults=bus_faults,
            backlog=0,
            plot=[(k * self._bin_s, lo, hi) for k, lo, hi in self.bins],
            setpoints=list(keep),
            window_s=self.window_s,
        )

    def _step_view(self, now: float) -> StepView | None:
        """The step's figures, computed again when the level has new samples (a step
        longer than ``_STEP_EVERY_N`` samples: at most once a second)."""
        if self.step is None:
            return None
        n, when, cached = self._step_cache
        fresh = n == len(self.step_t) or (n > _STEP_EVERY_N and now - when < 1.0)
        if cached is not None and cached.time_s == self.step[0] and fresh:
            return cached
        view = self._compute_step()
        self._step_cache = (len(self.step_t), now, view)
        return view

    def _compute_step(self) -> StepView | None:
        assert self.step is not None
        t_step, before, after = self.step
        t = np.frombuffer(self.step_t, dtype=np.float64).copy()
        y = np.frombuffer(self.step_y, dtype=np.float64).copy()
        t, y = last_per_instant(t, y)
        to_setpoint = to_last = None
        if t.size >= 2:
            to_setpoint = step_metrics(t, y, t_step=t_step, y_final=after)
            to_last = step_metrics(t, y, t_step=t_step)
        first = t_step if self.first_t is None else self.first_t
        return StepView(t_step, t_step - first, before, after, int(t.size), to_setpoint, to_last)


class BusReader:
    """Reads ``bus`` in one thread and decodes into ``model`` in another.

    The reader only takes frames off the bus and queues them; past ``backlog`` queued
    frames it drops the newest (``dropped``), so a decoder that falls behind is counted,
    never waited for. ``view`` takes the model's figures under the lock the decoder
    holds, with the reader's own counts among the bus faults."""

    def __init__(self, bus: can.BusABC, model: MonitorModel, *, backlog: int = 100_000) -> None:
        self.bus = bus
        self.model = model
        self.limit = backlog
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self.dropped = 0
        self.received = 0
        self.recv_errors = 0
        self.decode_errors = 0
        self.last_error: str | None = None
        self.started = time.monotonic()
        #: (the last frame's stamp, monotonic time it was received), for ``now``
        self.last_seen: tuple[float, float] | None = None
        self._threads = [
            threading.Thread(target=self._read, name="monitor-read", daemon=True),
            threading.Thread(target=self._decode, name="monitor-decode", daemon=True),
        ]

    def start(self) -> BusReader:
        for th in self._threads:
            th.start()
        return self

    def close(self) -> None:
        self.stop.set()
        for th in self._threads:
            th.join(timeout=2.0)

    def _read(self) -> None:
        q, recv, stop = self.queue, self.bus.recv, self.stop
        while not stop.is_set():
            try:
                msg = recv(0.1)
            except Exception as err:  # a bus that fails is shown and counted, never a crash
                self.recv_errors += 1
                self.last_error = f"{type(err).__name__}: {err}".splitlines()[0]
                stop.wait(0.1)
                continue
            if msg is None:
                continue
            self.received += 1
            self.last_seen = (float(msg.timestamp), time.monotonic())
            if q.qsize() >= self.limit:
                self.dropped += 1
                continue
            q.put(msg)

    def _decode(self) -> None:
        q, stop, lock = self.queue, self.stop, self.lock
        while not stop.is_set():
            try:
                msg = q.get(timeout=0.1)
            except queue.Empty:
                continue
            with lock:
                self._add(msg)
                # take what is queued now under the same lock: one acquire per burst
                for _ in range(256):
                    try:
                        self._add(q.get_nowait())
                    except queue.Empty:
                        break

    def _add(self, msg: can.Message) -> None:
        try:
            self.model.add(msg)
        except Exception as err:  # a frame nothing foresaw: counted and said, never a crash
            self.decode_errors += 1
            self.last_error = f"decoding a frame: {type(err).__name__}: {err}".splitlines()[0]

    def idle_s(self) -> float:
        """Seconds since the last frame arrived (since the start, if none has)."""
        last = self.last_seen
        return time.monotonic() - (self.started if last is None else last[1])

    def now(self) -> float:
        """Now on the frames' time base: the last frame's stamp plus the time since."""
        last = self.last_seen
        if last is None:
            return 0.0
        return last[0] + time.monotonic() - last[1]

    def view(self) -> MonitorView:
        extra = {
            "recv errors": self.recv_errors,
            "decode errors": self.decode_errors,
            "dropped": self.dropped,
            "kernel drops": kernel_drops(self.bus),
        }
        with self.lock:
            v = self.model.view(self.now(), extra_faults=extra)
        return _with_backlog(v, self.queue.qsize())


def _with_backlog(v: MonitorView, backlog: int) -> MonitorView:
    return replace(v, backlog=backlog)


# ---------------------------------------------------------------------------- rendering

_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))  # [row][col] of a cell


def braille_plot(
    view: MonitorView, width: int, height: int
) -> tuple[list[list[int]], list[list[int]], float, float]:
    """The level (min-max per column) and the setpoint in force over the last
    ``view.window_s``, as ``height`` rows of ``width`` braille cells: two masks (level,
    setpoint) of dot bits per cell and the y range (low, high)."""
    t1 = view.now_s
    t0 = t1 - view.window_s
    pts = [p for p in view.plot if p[0] >= t0]
    ys = [v for _, lo, hi in pts for v in (lo, hi)] + [v for _, v in view.setpoints]
    level = [[0] * width for _ in range(height)]
    sp = [[0] * width for _ in range(height)]
    if not ys:
        return level, sp, 0.0, 1.0
    low, high = min(ys), max(ys)
    pad = (high - low) * 0.05 or max(abs(high) * 0.05, 0.01)
    low, high = low - pad, high + pad
    cols, rows = 2 * width, 4 * height

    def row_of(y: float) -> int:
        return min(rows - 1, max(0, round((high - y) / (high - low) * (rows - 1))))

    def col_of(t: float) -> int:
        return min(cols - 1, max(0, int((t - t0) / view.window_s * cols)))

    def dot(mask: list[list[int]], c: int, r: int) -> None:
        mask[r // 4][c // 2] |= _DOTS[r % 4][c % 2]

    for t, lo, hi in pts:
        c = col_of(t)
        for r in range(row_of(hi), row_of(lo) + 1):
            dot(level, c, r)
    changes = view.setpoints
    for c in range(cols):
        t = t0 + (c + 0.5) * view.window_s / cols
        value = None
        for ts, v in changes:
            if ts <= t:
                value = v
        if value is not None and (not changes or t >= changes[0][0]):
            dot(sp, c, row_of(value))
    return level, sp, low, high


def _fmt(value: float | None, digits: int = 3, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}{unit}"


def _step_rows(step: StepView | None) -> list[tuple[str, str, str]]:
    if step is None:
        return [("step", "no setpoint step seen yet", "")]
    a, b = step.to_setpoint, step.to_last

    def fig(m: StepMetrics | None, key: str, digits: int, unit: str) -> str:
        if m is None:
            return "-"
        v = getattr(m, key)
        return _fmt(v, digits, unit) if math.isfinite(v) else "-"

    settled = "-" if a is None else ("yes" if step.settled else "no")
    return [
        ("rise time", fig(a, "rise_time_s", 3, " s"), fig(b, "rise_time_s", 3, " s")),
        ("overshoot", fig(a, "overshoot_pct", 2, " %"), fig(b, "overshoot_pct", 2, " %")),
        ("settling", fig(a, "settling_time_s", 3, " s"), fig(b, "settling_time_s", 3, " s")),
        ("settled", settled, ""),
        ("steady state", "", fig(b, "steady_state", 3, " m")),
    ]


def render(view: MonitorView, *, bus: str = "", width: int = 100, height: int = 30) -> Any:
    """The dashboard of ``view`` as a rich renderable, for a terminal of that size."""
    from rich.console import Group
    from rich.layout import Layout
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text

    load = f"{100 * view.load:.1f} % of {view.bitrate // 1000} kbit/s" + (
        "" if view.bitrate_given else " (assumed)"
    )
    head = Text.assemble(
        ("hilbench monitor ", "bold"),
        f"{bus}  {view.frames} frames  {view.rate_hz:.0f}/s  load {load}  ",
        ("q quits", "dim"),
    )

    signals = Table.grid(padding=(0, 1))
    signals.add_column(style="bold")
    signals.add_column(justify="right")
    signals.add_row("level", _fmt(view.level_m, 3, " m"))
    signals.add_row("setpoint", _fmt(view.setpoint_m, 3, " m"))
    signals.add_row("voltage", _fmt(view.voltage_v, 2, " V"))
    signals.add_row("speed", _fmt(view.speed_rad_s, 1, " rad/s"))
    signals.add_row("state", Text(view.state or "-", style=_state_style(view.state)))
    signals.add_row("mode", view.mode or "-")
    signals.add_row("rx errors", "-" if view.rx_error_count is None else str(view.rx_error_count))
    signals.columns[1].min_width = 12
    faults = Text(", ".join(view.faults) or "none", style="red" if view.faults else "green")

    step = Table(box=None, padding=(0, 1), show_edge=False, header_style="bold")
    step.add_column("")
    step.add_column("to setpoint", justify="right")
    step.add_column("to last level", justify="right")
    for row in _step_rows(view.step):
        step.add_row(*row)

    msgs = Table(box=None, padding=(0, 1), show_edge=False, header_style="bold")
    for col in ("id", "message", "frames", "Hz", "gaps", "repeats", "crc", "not decoded"):
        msgs.add_column(col, justify="left" if col in ("id", "message") else "right")
    for m in view.messages:
        bad = m.e2e_errors or m.not_decoded
        msgs.add_row(
            m.id,
            m.name or "?",
            str(m.frames),
            f"{m.rate_hz:.0f}",
            str(m.counter_gaps),
            str(m.repeats),
            str(m.crc_errors),
            str(m.not_decoded),
            style="red" if bad else None,
        )
    bf = "  ".join(f"{k} {'-' if v is None else v}" for k, v in view.bus_faults.items())
    bus_faults = Text(f"bus faults: {bf}  backlog {view.backlog}")

    bottom_h = len(view.messages) + 1 + 2  # header, rows, the faults line (two if narrow)
    top_h = max(17, height - 1 - bottom_h)
    side_w = 46
    plot_w = max(24, width - side_w)
    plot = _plot_text(view, plot_w - 13, max(3, top_h - 2))
    title = "step" if view.step is None else f"step {_step_title(view.step)}"
    side = Layout()
    side.split_column(
        Layout(Panel(Group(signals, Text("faults ", style="bold") + faults), title="ECU"), size=10),
        Layout(Panel(step, title=title)),
    )
    layout = Layout()
    layout.split_column(
        Layout(head, size=1),
        Layout(name="top", size=top_h),
        Layout(Group(msgs, bus_faults), name="bottom"),
    )
    layout["top"].split_row(
        Layout(Panel(plot, title=f"level and setpoint, last {view.window_s:g} s"), size=plot_w),
        side,
    )
    return layout


def _step_title(step: StepView) -> str:
    before = "?" if step.before is None else f"{step.before:g}"
    return f"at +{step.after_first_s:.3f} s: {before} -> {step.after:g} m"


def _state_style(state: str | None) -> str:
    return {"RUN": "green", "DEGRADED": "yellow", "FAILSAFE": "bold red"}.get(state or "", "")


def _plot_text(view: MonitorView, width: int, height: int) -> Any:
    from rich.text import Text

    level, sp, low, high = braille_plot(view, max(1, width), height)
    out = Text()
    for r in range(height):
        label = f"{high:8.3f} " if r == 0 else f"{low:8.3f} " if r == height - 1 else " " * 9
        out.append(label, style="dim")
        run: list[str] = []
        run_style = ""
        for c in range(width):  # one append per run of one style, not per cell
            bits = level[r][c] | sp[r][c]
            style = "cyan" if level[r][c] else "yellow" if sp[r][c] else ""
            if style != run_style and run:
                out.append("".join(run), style=run_style)
                run = []
            run_style = style
            run.append(chr(0x2800 + bits) if bits else " ")
        if run:
            out.append("".join(run), style=run_style)
        if r < height - 1:
            out.append("\n")
    return out


# ---------------------------------------------------------------------------- the loop


def summary_line(view: MonitorView) -> str:
    """One line of what the monitor last showed."""
    step = view.step
    figures = "no step seen"
    if step is not None and step.to_last is not None:
        m = step.to_last
        figures = (
            f"step at +{step.after_first_s:.3f} s: rise {_fmt(m.rise_time_s, 3)} s, overshoot "
            f"{_fmt(m.overshoot_pct, 2)} %, settling {_fmt(m.settling_time_s, 3)} s, "
            f"settled {'yes' if step.settled else 'no'}"
        )
    e2e = sum(m.e2e_errors for m in view.messages)
    faults = sum(v or 0 for v in view.bus_faults.values())
    return (
        f"hilbench monitor: {view.frames} frames, state {view.state or '-'}, level "
        f"{_fmt(view.level_m, 3)} m, setpoint {_fmt(view.setpoint_m, 3)} m; {figures}; "
        f"E2E errors {e2e}, bus faults {faults}"
    )


def run_monitor(
    reader: BusReader,
    *,
    draw: Callable[[MonitorView], None] | None,
    keys: int | None,
    refresh_hz: float = 10.0,
    until_idle_s: float | None = None,
    duration_s: float | None = None,
) -> MonitorView:
    """Redraw (``draw``) every ``1/refresh_hz`` s on absolute deadlines until ``q`` is read
    from the file descriptor ``keys`` (a terminal, None: no keys), ``duration_s`` has
    passed, or no frame came for ``until_idle_s``; the last view. Ctrl-C ends it too (the
    ``KeyboardInterrupt`` is the caller's to take).

    The reader must never wait for a redraw: while one runs, the GIL is handed over every
    ``_SWITCH_S`` (Python's default, 5 ms, would let the reader take one frame per 5 ms
    while the main thread renders), and a redraw that takes more than ``_DRAW_SHARE`` of
    its period stretches the period (a slow host, an emulated CPU) rather than the
    decoder's backlog."""
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, _SWITCH_S))
    try:
        return _loop(reader, draw, keys, 1.0 / refresh_hz, until_idle_s, duration_s)
    finally:
        sys.setswitchinterval(switch)


#: The GIL's switch interval while the monitor runs, s.
_SWITCH_S = 0.0005
#: The most of the time a redraw may take; a slower one waits longer before the next.
_DRAW_SHARE = 0.25


def _loop(
    reader: BusReader,
    draw: Callable[[MonitorView], None] | None,
    keys: int | None,
    period: float,
    until_idle_s: float | None,
    duration_s: float | None,
) -> MonitorView:
    start = due = time.monotonic()
    while True:
        began = time.monotonic()
        view = reader.view()
        if draw is not None:
            draw(view)
        took = time.monotonic() - began
        if duration_s is not None and time.monotonic() - start >= duration_s:
            return view
        if until_idle_s is not None and reader.idle_s() >= until_idle_s:
            return reader.view()
        due += max(period, took / _DRAW_SHARE)
        wait = due - time.monotonic()
        if wait < 0:  # a redraw overran: skip the missed ones rather than catch up
            due = time.monotonic()
            wait = 0.0
        if keys is None:
            time.sleep(wait)
            continue
        ready, _, _ = select.select([keys], [], [], wait)
        if ready:
            typed = os.read(keys, 64)
            if b"q" in typed or b"Q" in typed:
                return reader.view()
            time.sleep(max(0.0, due - time.monotonic()))
