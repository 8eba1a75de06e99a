"""The bench tester node: holds a setpoint, applies the reference step once the ECU runs.

It speaks only through the DBC: ``LevelSetpoint`` out (cyclically at its cycle time, and at
once on a change, as ``GenMsgSendType`` says), E2E-protected and authenticated with the
bench's SecOC key (``pump_dbc.secoc``), ``EcuStatus`` in. Mode names come from the
DBC's value table, so a variant DBC with other numbers still works.
"""

from __future__ import annotations

from collections.abc import Mapping

import can
from cantools.database.can import Database

import pump_dbc

from .errors import ConfigError

__all__ = ["Tester"]

#: A step time no run reaches (``step_at_s=None``): 2**62 ns is 146 years.
_NEVER_NS = 2**62


class Tester:
    """Sends ``setpoint_before_m`` until ``step_at_s``, then ``setpoint_after_m``.

    The step waits for the ECU's status to say RUN (a step into an ECU still in INIT would
    measure its start-up, not the loop); ``step_time_s`` is when the step frame went out.

    ``step_at_s=None``: no scheduled step; whoever drives the tester (``hilbench.testing``'s
    ``Bench``) changes the setpoint and mode with ``command``, and the frame with the new
    values goes out at the instant it names, then cyclically from there.
    """

    name = "tester"

    def __init__(
        self,
        db: Database,
        *,
        step_at_s: float | None,
        setpoint_before_m: float,
        setpoint_after_m: float,
        mode: str,
        period_s: float | None = None,
        key: bytes,
    ) -> None:
        self._setpoint = pump_dbc.FrameCodec(db, "LevelSetpoint", key=key)
        status = pump_dbc.FrameCodec(db, "EcuStatus")
        self._status_id = status.frame_id
        #: what the tester receives, (id, extended) pairs (a bus filter)
        self.rx_ids = frozenset({(status.frame_id, status.extended)})
        self._status = status
        modes = {
            str(v): int(k)
            for k, v in (self._setpoint.message.get_signal_by_name("Mode").choices or {}).items()
        }
        if mode not in modes:
            raise ConfigError(
                f"mode {mode!r} is not in the DBC's LevelSetpoint.Mode values {sorted(modes)}"
            )
        self._mode = modes[mode]
        states: Mapping[int, object] = status.message.get_signal_by_name("State").choices or {}
        self._run_state = next((int(k) for k, v in states.items() if str(v) == "RUN"), None)
        if self._run_state is None:
            raise ConfigError("the DBC's EcuStatus.State has no RUN value")
        period = period_s or pump_dbc.cycle_time_s(self._setpoint.message)
        if not period or period <= 0:
            raise ConfigError(
                "LevelSetpoint has no cycle time in the DBC: give the tester a period"
            )
        self.period_ns = round(period * 1e9)
        self._modes = modes
        # No scheduled step: a step time past any run, which the deadline never reaches.
        self.step_at_ns = _NEVER_NS if step_at_s is None else round(step_at_s * 1e9)
        if self.step_at_ns < 0:
            raise ConfigError(f"step time must be >= 0 s, got {step_at_s!r}")
        for value in (setpoint_before_m, setpoint_after_m):
            self._check_setpoint(value)
        self.before = setpoint_before_m
        self.after = setpoint_after_m
        self.setpoint_m = setpoint_before_m
        self.ecu_running = False
        self.status_frames = 0  #: EcuStatus frames seen: is there an ECU on the bus at all?
        self.step_time_s: float | None = None
        self._due_ns = 0
        self._now_ns = -1  # the last instant stepped
        self._command: tuple[int, float, int] | None = None  # (at ns, setpoint, mode)
        self._outbox: list[tuple[int, can.Message]] = []  # (at ns, frame), in time order
        self.command_time_s: float | None = None  #: when the last ``command`` frame went out

    def _check_setpoint(self, value: float) -> None:
        low, high = self._setpoint.limits["Setpoint"]
        if not low <= value <= high:  # NaN too
            raise ConfigError(
                f"setpoint {value!r} m is outside LevelSetpoint.Setpoint's DBC range "
                f"[{low:g}, {high:g}] m"
            )

    def command(self, setpoint_m: float, mode: str, at_s: float | None) -> None:
        """Send ``setpoint_m`` and ``mode`` (a DBC name of LevelSetpoint.Mode) at ``at_s``,
        at once (on change), then cyclically; ``at_s`` must be after the last instant
        stepped, since that instant is over (None: at the next step, whenever it comes: a
        runner in another thread). A ``ConfigError`` naming the bad value."""
        if mode not in self._modes:
            raise ConfigError(
                f"mode {mode!r} is not in the DBC's LevelSetpoint.Mode values {sorted(self._modes)}"
            )
        self._check_setpoint(setpoint_m)
        if at_s is None:
            self._command = (0, float(setpoint_m), self._modes[mode])  # any step is after 0
            return
        at_ns = round(at_s * 1e9)
        if at_ns <= self._now_ns:
            raise ValueError(
                f"the tester already stepped t = {self._now_ns * 1e-9} s: a "
                f"command at {at_s} s is in the past"
            )
        self._command = (at_ns, float(setpoint_m), self._modes[mode])

    @property
    def mode(self) -> str:
        """The name of the mode the tester sends (the one a pending ``command`` sets)."""
        number = self._mode if self._command is None else self._command[2]
        return next(name for name, value in self._modes.items() if value == number)

    @property
    def setpoint_codec(self) -> pump_dbc.FrameCodec:
        """The codec of the tester's commands: its counter, freshness and key (a frame a test
        sends as the tester, ``Bench.send``, goes through it)."""
        return self._setpoint

    def post(self, frame: can.Message, at_s: float) -> None:
        """Send ``frame`` (any frame, as this node) at ``at_s``, after the last instant
        stepped; the cyclic setpoint is not affected."""
        at_ns = round(at_s * 1e9)
        if at_ns <= self._now_ns:
            raise ValueError(
                f"the tester already stepped t = {self._now_ns * 1e-9} s: a "
                f"frame at {at_s} s is in the past"
            )
        self._outbox.append((at_ns, frame))
        self._outbox.sort(key=lambda item: item[0])  # stable: same instant, order posted

    def next_deadline(self) -> float:
        due = self._due_ns
        # The step time is a deadline of its own only until it has passed: a step that had
        # to wait for the ECU goes out at a later cyclic tick.
        if self.step_time_s is None and self._now_ns < self.step_at_ns < due:
            due = self.step_at_ns
        if self._command is not None and self._command[0] < due:
            due = self._command[0]
        if self._outbox and self._outbox[0][0] < due:
            due = self._outbox[0][0]
        return due * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        for msg in inbox:
            if self._status.matches(msg) and len(msg.data) == self._status.length:
                self.status_frames += 1
                state = self._status.decode(msg.data)["State"]
                self.ecu_running = int(state) == self._run_state
        now_ns = self._now_ns = round(now * 1e9)
        send = now_ns >= self._due_ns
        if self.step_time_s is None and now_ns >= self.step_at_ns and self.ecu_running:
            self.step_time_s = now
            self.setpoint_m = self.after
            send = True  # on change, at once
        if self._command is not None and now_ns >= self._command[0]:
            _, self.setpoint_m, self._mode = self._command
            self._command = None
            self.command_time_s = now
            send = True  # on change, at once
        posted: list[can.Message] = []
        while self._outbox and self._outbox[0][0] <= now_ns:
            frame = self._outbox.pop(0)[1]
            frame.timestamp = now
            posted.append(frame)
        if not send:
            return posted
        self._due_ns = now_ns + self.period_ns
        # The posted frames first: a command among them was signed when it was posted, so
        # its freshness is older than this cycle's frame (the ECU takes only newer ones).
        return [
            *posted,
            self._setpoint.frame(
                self._setpoint.encode({"Setpoint": self.setpoint_m, "Mode": self._mode}), now
            ),
        ]
