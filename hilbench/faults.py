"""Fault injection on a time line, in virtual time: what goes wrong, when, and what it did.

A ``Fault`` names a kind, a target (a message name for frame faults, a node name for node
faults) and a window ``[start_s, end_s)`` in seconds after t = 0 (or after the step, with
``after_step``). A ``FaultPlan`` is applied by ``hilbench.runtime.VirtualRuntime`` between
the nodes and the bus: it wraps the nodes whose frames or lives it changes, and guards the
sends of the nodes that get bus errors. Every fault is counted and reported, never raised:

- ``drop``: frames of the message sent in the window are lost, each with probability ``p``
  (seeded per fault: ``Random(f"{seed}/{index}")``), or all of them (``p = 1``).
- ``delay``: frames of the message sent in the window reach the bus ``delay_s`` later (in
  the order they were sent).
- ``crc``: frames of the message sent in the window carry a wrong E2E CRC (byte 0 inverted):
  still valid CAN frames, which every receiver's ``pump_dbc.E2EReceiver`` rejects.
- ``counter``: frames of the message sent in the window carry the alive counter of the last
  frame sent before it, with a correct CRC: stale data, which receivers reject as repeated.
- ``freeze``: the plant's sensor behind the message keeps sending the value it sampled at
  the first sample in the window (counter and CRC stay right: a stuck sensor, not a bad
  frame). Done through the plant's own ``freeze_sensor`` option.
- ``silence``: the node crashes at ``start_s``: it is not stepped, sends nothing, and what it
  would have received is lost. At ``end_s`` it restarts (see ``restart`` below); with no end
  it stays down.
- ``send-error``: the node's ``send`` raises ``can.CanError`` in the window, as python-can
  does on a bus error; the runtime counts it, the frame is lost, the node goes on.

What "restart" resets: a rebooted node loses its RAM. The ECU comes back as a fresh
``PumpEcu`` (INIT, mode STOP, PID reset, counters at 0, its schedule restarting at the
restart instant; the freshness of the last command it accepted, which SecOC keeps in
non-volatile memory, is kept) from a factory the plan is given. The plant's *physics* do
not reboot (the water stays in the tank, the motor's driver holds the last voltage it
applied while the node is down, or switches it off after ``pump_timeout_s`` if the
scenario gives the driver that watchdog): ``PlantNode.reboot`` restarts its CAN node, that
is the E2E alive counters it sends, the counter it checks on voltage frames, a frozen
sensor, and the sensor schedules (from the restart instant).

Same plan, same seeds, same frames: the log bytes of a run are reproducible.
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Callable, Sequence
from copy import copy
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import pump_dbc

if TYPE_CHECKING:
    import can
    from cantools.database.can import Database

__all__ = [
    "FRAME_KINDS",
    "KINDS",
    "NODE_KINDS",
    "Fault",
    "FaultPlan",
    "GatewayFaults",
    "parse_fault",
]

#: Faults on the frames of one message (the target is a message name of the DBC).
FRAME_KINDS = ("drop", "delay", "crc", "counter", "freeze")
#: Faults on one node (the target is a node name: ``tester``, ``plant``, ``ecu``).
NODE_KINDS = ("silence", "send-error")
KINDS = FRAME_KINDS + NODE_KINDS

_NEVER_NS = 2**62
#: The latest time a fault may name (its window's ends, its delay): times are integer
#: nanoseconds on the run's clock, and a billion seconds (32 years) is far past any run
#: (``run.max_frames`` refuses one that long) while 1e300 s has no integer nanosecond.
MAX_FAULT_S = 1e9


@dataclass(frozen=True)
class Fault:
    """One fault on the time line. Times in seconds; the window is ``[start_s, end_s)``
    after t = 0, or after the step if ``after_step`` (inactive until the step)."""

    kind: str
    target: str
    start_s: float = 0.0
    end_s: float = math.inf  #: inf: until the end of the run
    after_step: bool = False
    p: float = 1.0  #: ``drop``: the probability that a frame in the window is lost
    delay_s: float = 0.0  #: ``delay``: how much later the frames reach the bus
    seed: int = 0  #: ``drop`` with ``p < 1``: the seed of its draws

    def __post_init__(self) -> None:
        # ValueError: code that builds faults gets the standard library's error; the
        # scenario and the CLI name the field or option in front of the message.
        if self.kind not in KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r} (one of {', '.join(KINDS)})")
        if not self.target:
            raise ValueError(f"{self.kind}: the target (a message or node name) is missing")
        if not (_real(self.start_s) and self.start_s >= 0):
            raise ValueError(f"{self.kind}: the window start must be >= 0 s, got {self.start_s!r}")
        if not (
            isinstance(self.end_s, (int, float))
            and not isinstance(self.end_s, bool)
            and self.end_s > self.start_s
        ):
            raise ValueError(
                f"{self.kind}: the window end must be after its start "
                f"({self.start_s:g} s), got {self.end_s!r}"
            )
        for what, value in (
            ("the window start", self.start_s),
            ("the window end", self.end_s),
            ("the delay", self.delay_s),
        ):
            if not math.isinf(value) and value > MAX_FAULT_S:
                raise ValueError(
                    f"{self.kind}: {what} must be at most {MAX_FAULT_S:g} s (times are whole "
                    f"nanoseconds of the run), got {value!r}"
                )
        if not (_real(self.p) and 0 < self.p <= 1):
            raise ValueError(f"{self.kind}: p must be a probability in (0, 1], got {self.p!r}")
        if self.p != 1 and self.kind != "drop":
            raise ValueError(f"{self.kind}: p applies to drop only")
        if self.kind == "delay":
            if not (_real(self.delay_s) and self.delay_s > 0):
                raise ValueError(
                    f"delay: the delay must be a positive number of seconds, got {self.delay_s!r}"
                )
        elif self.delay_s:
            raise ValueError(f"{self.kind}: a delay applies to delay only")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ValueError(f"{self.kind}: seed must be a whole number >= 0, got {self.seed!r}")

    def spec(self) -> str:
        """The fault in ``parse_fault``'s grammar (``parse_fault(f.spec()) == f``)."""
        head = f"{self.kind}:{self.target}"
        if self.kind == "delay":
            head += f":{self.delay_s!r}"
        params = []
        if self.p != 1:
            params.append(f"p={self.p!r}")
        if self.seed:
            params.append(f"seed={self.seed}")
        if params:
            head += ":" + ",".join(params)
        if self.start_s == 0 and math.isinf(self.end_s) and not self.after_step:
            return head
        end = "" if math.isinf(self.end_s) else f"{self.end_s!r}"
        return f"{head}@{'step+' if self.after_step else ''}{self.start_s!r}-{end}"


def _real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


_SPEC = re.compile(r"^(?P<body>[^@]*)(?:@(?P<step>step\+)?(?P<start>[^-]*)-(?P<end>.*))?$")


def parse_fault(text: str) -> Fault:
    """``KIND:TARGET[:DELAY][:KEY=VALUE,...][@[step+]START-[END]]``, for example
    ``drop:TankLevel@1.0-1.5``, ``drop:TankLevel:p=0.2,seed=3``, ``delay:TankLevel:0.02@1-2``,
    ``crc:MotorVoltage@2-2.1``, ``counter:TankLevel@2-2.1``, ``freeze:TankLevel@1-3``,
    ``silence:plant@1-2``, ``send-error:ecu@1-1.1``, ``drop:TankLevel@step+0.5-1``. No window:
    the whole run; no END: until the end. A ``ValueError`` saying what is wrong otherwise."""
    m = _SPEC.match(text.strip())
    if m is None or "@" in (m.group("body") or ""):
        raise ValueError(f"expected KIND:TARGET[...][@START-END], got {text!r}")
    parts = m.group("body").split(":")
    kind = parts[0].strip()
    if kind not in KINDS:
        raise ValueError(f"unknown fault kind {kind!r} in {text!r} (one of {', '.join(KINDS)})")
    if len(parts) < 2 or not parts[1].strip():
        raise ValueError(f"{kind}: expected {kind}:TARGET (a message or node name), got {text!r}")
    target = parts[1].strip()
    rest = parts[2:]
    kwargs: dict[str, Any] = {}
    if kind == "delay":
        if not rest:
            raise ValueError(f"delay: expected delay:MESSAGE:SECONDS, got {text!r}")
        kwargs["delay_s"] = _float(rest.pop(0), "the delay", text)
    if len(rest) > 1:
        raise ValueError(f"{kind}: too many ':' fields in {text!r}")
    for item in rest[0].split(",") if rest else []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in ("p", "seed"):
            raise ValueError(f"{kind}: expected p=PROBABILITY or seed=N, got {item!r} in {text!r}")
        if key == "p":
            kwargs["p"] = _float(value, "p", text)
        else:
            try:
                kwargs["seed"] = int(value)
            except ValueError:
                raise ValueError(f"{kind}: seed must be a whole number, got {value!r}") from None
    if m.group("start") is not None:
        kwargs["start_s"] = _float(m.group("start"), "the window start", text)
        end = m.group("end").strip()
        kwargs["end_s"] = _float(end, "the window end", text) if end else math.inf
        kwargs["after_step"] = m.group("step") is not None
    return Fault(kind, target, **kwargs)


def _float(value: str, what: str, text: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise ValueError(
            f"expected a number of seconds for {what}, got {value!r} in {text!r}"
        ) from None
    if not math.isfinite(number):
        raise ValueError(f"{what} must be finite, got {value!r} in {text!r}")
    return number


@dataclass
class FaultReport:
    """What one fault did."""

    spec: str
    dropped: int = 0
    delayed: int = 0
    corrupted: int = 0
    send_errors: int = 0
    frozen_samples: int = 0
    down_at_s: list[float] = field(default_factory=list)
    up_at_s: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "fault": self.spec,
            "dropped": self.dropped,
            "delayed": self.delayed,
            "corrupted": self.corrupted,
            "send_errors": self.send_errors,
            "frozen_samples": self.frozen_samples,
            "down_at_s": self.down_at_s,
            "up_at_s": self.up_at_s,
        }


class _Active:
    """One fault, resolved against the DBC: its window in ns, its draws, its report."""

    def __init__(self, index: int, fault: Fault, step_time: Callable[[], float | None]) -> None:
        self.fault = fault
        self.report = FaultReport(fault.spec())
        self._step_time = step_time
        self._rng = random.Random(f"{fault.seed}/{index}")
        self.frame_id = -1
        self.data_id = 0
        self.protected = False  #: the message has an E2E CRC and counter
        self.stuck_counter: int | None = None

    def window_ns(self) -> tuple[int, int] | None:
        """``[start, end)`` in ns, or None while an after-step window has no step yet."""
        f = self.fault
        origin = 0.0
        if f.after_step:
            step = self._step_time()
            if step is None:
                return None
            origin = step
        end = _NEVER_NS if math.isinf(f.end_s) else round((origin + f.end_s) * 1e9)
        return round((origin + f.start_s) * 1e9), end

    def active(self, now_ns: int) -> bool:
        w = self.window_ns()
        return w is not None and w[0] <= now_ns < w[1]

    def draw(self) -> bool:
        """Whether a frame in the window is hit (always, unless ``p < 1``)."""
        return self.fault.p >= 1 or self._rng.random() < self.fault.p


class _FaultyNode:
    """A node behind its faults: decides when it is stepped, changes what it sends.

    Its deadline is the inner node's, the next delayed frame's release, or (while down) its
    restart. When stepped for a release alone, the inbox is kept for the inner node's step.
    """

    def __init__(
        self,
        node: Any,
        plan: FaultPlan,
        frame_faults: list[_Active],
        silences: list[_Active],
        freezes: list[_Active],
        factory: Callable[[], Any] | None,
    ) -> None:
        self.inner = node
        self.name = node.name
        self.rx_ids = getattr(node, "rx_ids", None)
        self._plan = plan
        self._frame = frame_faults
        self._silences = silences
        self._freezes = freezes
        self._factory = factory
        self._offset_ns = 0  # a restarted fresh node's clock starts at its restart
        self._inbox: list[can.Message] = []
        self._delayed: list[tuple[int, can.Message]] = []  # (release ns, frame), in order
        self._down: _Active | None = None
        self._last_counter: dict[int, int] = {}

    def _inner_ns(self) -> int:
        return round(self.inner.next_deadline() * 1e9) + self._offset_ns

    def next_deadline(self) -> float:
        if self._down is not None:
            w = self._down.window_ns()
            due = _NEVER_NS if w is None else w[1]
        else:
            due = self._inner_ns()
        if self._delayed:
            due = min(due, self._delayed[0][0])
        return due * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        now_ns = round(now * 1e9)
        if self._down is not None:
            w = self._down.window_ns()
            if w is not None and now_ns >= w[1]:
                self._restart(now, now_ns)
                # The runtime does not step a node while it is down, so what arrived in the
                # meantime comes now: a rebooted controller's receive buffer starts empty.
                inbox = [m for m in inbox if round(m.timestamp * 1e9) >= w[1]]
        if self._down is None:
            for active in self._silences:
                if active.active(now_ns):
                    self._down = active
                    active.report.down_at_s.append(now)
                    self._inbox = []
                    break
        # Frames whose delay ends now were queued before anything the node sends now.
        out: list[can.Message] = []
        while self._delayed and self._delayed[0][0] <= now_ns:
            release, msg = self._delayed.pop(0)
            msg.timestamp = release * 1e-9
            out.append(msg)
        if self._down is None:
            self._inbox.extend(inbox)
            if self._inner_ns() <= now_ns:
                for active in self._freezes:
                    self.inner.freeze_sensor(active.fault.target, active.active(now_ns))
                inner_inbox, self._inbox = self._inbox, []
                if self._offset_ns:
                    inner_now = (now_ns - self._offset_ns) * 1e-9
                    produced = self.inner.step(inner_now, inner_inbox)
                    for msg in produced:
                        msg.timestamp = now
                else:
                    produced = self.inner.step(now, inner_inbox)
                out.extend(self._apply(now_ns, produced))
        # else: a crashed node receives nothing; what arrived is lost.
        return out

    def _restart(self, now: float, now_ns: int) -> None:
        assert self._down is not None
        self._down.report.up_at_s.append(now)
        self._down = None
        if self._factory is not None:
            self.inner = self._factory()
            self._offset_ns = now_ns
        else:
            self.inner.reboot(now)

    def _apply(self, now_ns: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for msg in frames:
            keep, release = _hit(self._frame, now_ns, msg, self._last_counter)
            if not keep:
                continue
            if msg.arbitration_id in self._plan.counted_ids and len(msg.data) > 1:
                self._last_counter[msg.arbitration_id] = msg.data[1] & 0x0F
            if release is None:
                out.append(msg)
            else:
                self._delayed.append((release, msg))
        return out


def _hit(
    frame_faults: Sequence[_Active], now_ns: int, msg: can.Message, last_counter: dict[int, int]
) -> tuple[bool, int | None]:
    """Apply the frame faults active at ``now_ns`` to ``msg`` (in place: its data may be
    rewritten): whether it is kept, and the instant it is released if delayed. ``freeze`` is
    not applied here (the plant's sensor does it in virtual time, ``_freeze`` in a gateway).
    ``last_counter``: the alive counter of the last frame kept, per id, for ``counter``."""
    release = None
    for active in frame_faults:
        if msg.arbitration_id != active.frame_id or active.fault.kind == "freeze":
            continue
        if not active.active(now_ns):
            if active.fault.kind == "counter":
                active.stuck_counter = None
            continue
        kind = active.fault.kind
        if kind == "drop":
            if active.draw():
                active.report.dropped += 1
                return False, None
        elif kind == "delay":
            release = now_ns + round(active.fault.delay_s * 1e9)
            active.report.delayed += 1
        elif kind == "crc":
            data = bytearray(msg.data)
            data[0] ^= 0xFF
            msg.data = data
            active.report.corrupted += 1
        elif kind == "counter":
            if active.stuck_counter is None:
                last = last_counter.get(msg.arbitration_id)
                active.stuck_counter = msg.data[1] & 0x0F if last is None else last
            data = bytearray(msg.data)
            data[1] = (data[1] & 0xF0) | active.stuck_counter
            data[0] = pump_dbc.profile2_crc(data, active.data_id)
            msg.data = data
            active.report.corrupted += 1
    return True, release


class FaultPlan:
    """``faults`` resolved against ``db`` and the node names, applied by the runtime.

    ``step_time()`` gives the step's instant once there is one (after-step windows);
    ``factories`` maps a node name to a function that builds that node afresh, which is how
    it restarts after a ``silence`` (a node without one must have ``reboot(now)``).
    """

    def __init__(
        self,
        faults: Sequence[Fault],
        db: Database,
        *,
        step_time: Callable[[], float | None] = lambda: None,
        factories: dict[str, Callable[[], Any]] | None = None,
    ) -> None:
        self.faults = tuple(faults)
        self._factories = dict(factories or {})
        self._active = [_Active(i, f, step_time) for i, f in enumerate(self.faults)]
        names = {m.name: m for m in db.messages}
        self.counted_ids: set[int] = set()
        for active in self._active:
            f = active.fault
            if f.kind not in FRAME_KINDS:
                continue
            message = names.get(f.target)
            if message is None:
                raise ValueError(
                    f"{f.spec()}: no message {f.target!r} in the DBC (one of "
                    f"{', '.join(sorted(names))})"
                )
            codec = pump_dbc.FrameCodec(db, f.target)
            if f.kind in ("crc", "counter") and not codec.protected:
                raise ValueError(f"{f.spec()}: {f.target} has no E2E CRC and counter")
            active.frame_id = codec.frame_id
            active.data_id = codec.data_id
            active.protected = codec.protected
            if f.kind == "counter":
                self.counted_ids.add(codec.frame_id)

    def check(self, nodes: Sequence[Any]) -> None:
        """A ``ValueError`` if a fault cannot apply to ``nodes`` (``wrap`` checks it too)."""
        self.wrap(nodes)

    def wrap(self, nodes: Sequence[Any]) -> list[Any]:
        """The nodes as the runtime steps them: each one a fault touches, wrapped."""
        by_name = {n.name for n in nodes}
        for active in self._active:
            f = active.fault
            if f.kind in NODE_KINDS and f.target not in by_name:
                raise ValueError(
                    f"{f.spec()}: no node {f.target!r} (one of {', '.join(sorted(by_name))})"
                )
        frame = [a for a in self._active if a.fault.kind in FRAME_KINDS]
        out = []
        for node in nodes:
            silences = [
                a for a in self._active if a.fault.kind == "silence" and a.fault.target == node.name
            ]
            freezes = [
                a
                for a in frame
                if a.fault.kind == "freeze"
                and hasattr(node, "freeze_sensor")
                and node.sends(a.fault.target)
            ]
            factory = self._factories.get(node.name)
            for a in silences:
                if (
                    not math.isinf(a.fault.end_s)
                    and factory is None
                    and not hasattr(node, "reboot")
                ):
                    raise ValueError(
                        f"{a.fault.spec()}: node {node.name} cannot be restarted "
                        "(give no window end: it stays down)"
                    )
            if not (frame or silences):
                out.append(node)
                continue
            out.append(_FaultyNode(node, self, frame, silences, freezes, factory))
        for a in frame:
            if a.fault.kind == "freeze" and not any(
                isinstance(n, _FaultyNode) and a in n._freezes for n in out
            ):
                raise ValueError(
                    f"{a.fault.spec()}: no node samples {a.fault.target} "
                    "(freeze applies to the plant's sensor messages)"
                )
        return out

    def guard(
        self, name: str, send: Callable[[can.Message], None], clock: Callable[[], float]
    ) -> Callable[[can.Message], None]:
        """``send`` for node ``name``, raising ``can.CanError`` in its send-error windows."""
        errors = [
            a for a in self._active if a.fault.kind == "send-error" and a.fault.target == name
        ]
        if not errors:
            return send

        def guarded(msg: can.Message) -> None:
            now_ns = round(clock() * 1e9)
            for active in errors:
                if active.active(now_ns):
                    active.report.send_errors += 1
                    from can import CanError

                    raise CanError(f"injected bus error on {name}'s send")
            send(msg)

        return guarded

    def node_of(self, node: Any) -> Any:
        """The node as it is now (a restarted ECU is a new object)."""
        return node.inner if isinstance(node, _FaultyNode) else node

    def freeze_counts(self, samples: dict[str, int]) -> None:
        """Copy the plant's frozen-sample counts (message -> samples) into the reports."""
        for active in self._active:
            if active.fault.kind == "freeze":
                active.report.frozen_samples = samples.get(active.fault.target, 0)

    def report(self) -> list[dict[str, Any]]:
        """Per fault, in the order given: what it did (JSON-ready)."""
        return [a.report.to_dict() for a in self._active]


#: What a gateway cannot do to a node, by fault kind: it sees frames, not the node.
_NOT_IN_A_GATEWAY = {
    "silence": "a gateway cannot crash or restart node {target} (it only sees frames); "
    "cut the node's frames instead (drop:MESSAGE for each message it sends)",
    "send-error": "a gateway cannot make node {target}'s own send fail (it only sees "
    "the frames that were sent); drop:MESSAGE loses them instead",
}


class GatewayFaults:
    """The frame faults of ``faults`` as a gateway applies them, in its own time: to each
    frame it forwards (either way), at the instant it received it, in ns since the
    gateway's start; after-step windows from ``step_time()``, the step in the gateway's
    seconds (``None`` until there is one). Same seeds, same decisions as in virtual time
    for the same sequence of frames (the draws are per fault, ``Random(f"{seed}/{index}")``).

    ``freeze`` is done on the frames: from the first frame of the message in the window,
    the gateway forwards that frame's payload with each new frame's alive counter and a
    correct CRC (a stuck sensor as the receiver sees it). Node faults (``silence``,
    ``send-error``) are a ``ValueError`` naming the fault: a gateway cannot do them."""

    def __init__(
        self,
        faults: Sequence[Fault],
        db: Database,
        *,
        step_time: Callable[[], float | None] = lambda: None,
    ) -> None:
        for f in faults:
            if f.kind in _NOT_IN_A_GATEWAY:
                raise ValueError(f"{f.spec()}: {_NOT_IN_A_GATEWAY[f.kind].format(target=f.target)}")
        self.plan = FaultPlan(faults, db, step_time=step_time)
        self._frame = self.plan._active
        self._freezes = [a for a in self._frame if a.fault.kind == "freeze"]
        self._frozen: dict[int, bytes] = {}  # fault index -> the payload it holds
        self._last_counter: dict[int, int] = {}

    def apply(self, now_ns: int, msg: can.Message) -> tuple[can.Message | None, int]:
        """``msg`` as the faults active at ``now_ns`` leave it: a copy (possibly rewritten),
        or ``None`` if dropped; and the instant (ns) it is to be sent on, ``now_ns`` unless
        delayed."""
        out = copy(msg)
        out.data = bytearray(msg.data)
        for i, active in enumerate(self._freezes):
            if out.arbitration_id != active.frame_id:
                continue
            if not active.active(now_ns):
                self._frozen.pop(i, None)
                continue
            held = self._frozen.setdefault(i, bytes(out.data))
            data = bytearray(held)
            if active.protected and len(data) > 1 and len(out.data) > 1:
                data[1] = (held[1] & 0xF0) | (out.data[1] & 0x0F)
                data[0] = pump_dbc.profile2_crc(data, active.data_id)
            out.data = data
            active.report.frozen_samples += 1
        keep, release = _hit(self._frame, now_ns, out, self._last_counter)
        if not keep:
            return None, now_ns
        if out.arbitration_id in self.plan.counted_ids and len(out.data) > 1:
            self._last_counter[out.arbitration_id] = out.data[1] & 0x0F
        return out, now_ns if release is None else release

    def report(self) -> list[dict[str, Any]]:
        """Per fault, in the order given: what it did (``FaultPlan.report``'s form)."""
        return self.plan.report()
