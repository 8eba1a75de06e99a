"""The frames between the nodes: ``pump.dbc`` and the codec both nodes use for it.

This package is the only contract between ``firmware_sim`` (the pump ECU) and ``plant_sim``
(the tank). It depends on cantools, python-can (the frames it builds) and (for SecOC)
cryptography alone, so each node can use it without knowing the other or the harness. The
DBC files themselves live in the top-level ``dbc/`` folder, where candump and cantools are
pointed at them; a wheel ships ``dbc/pump.dbc`` inside this package as
``pump_dbc/data/pump.dbc``.

Frames that carry ``Crc`` and ``Counter`` signals are protected by AUTOSAR E2E profile 2:
byte 0 is a CRC8H2F (polynomial 0x2F, init 0xFF, final xor 0xFF) over bytes 1..n-1 followed
by one DataID byte, and the low nibble of byte 1 is an alive counter 0..15. The DataID comes
from the message attribute ``E2EDataID``; profile 2's DataIDList has every entry equal to it.
This is exactly what ``cantools.autosar.compute_profile2_crc(payload, data_id)`` computes;
the tests check our table-driven CRC against it and against AUTOSAR's published vectors.

Frames that also carry ``Freshness`` and ``Mac`` (the ECU's commands, ``LevelSetpoint``) are
authenticated by AUTOSAR SecOC (``pump_dbc.secoc``): their E2E CRC covers the authentic PDU
(the first ``SecOCPayloadLength`` bytes), which a freshness value and a truncated AES-128
CMAC follow. A codec for such a frame needs the key.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from typing import TYPE_CHECKING

from .secoc import KEY_BYTES, SecOCLayout, aes_cmac

if TYPE_CHECKING:
    import can
    from cantools.database.can import Database, Message, Signal

# cantools and python-can are imported where they are used (``load``, ``FrameCodec``): the
# settings model and every command's ``--help`` read this module's constants (``DBC_PATH``,
# ``MAX_DBC_BYTES``) and need neither.

__all__ = [
    "ACCEPTED",
    "CLASSIC_MAX_BYTES",
    "FD_LENGTHS",
    "MAX_DBC_BYTES",
    "REQUIRED",
    "ContractError",
    "DBC_PATH",
    "E2EReceiver",
    "E2EStatus",
    "FrameCodec",
    "check",
    "crc8h2f",
    "cycle_time_s",
    "load",
    "profile2_crc",
    "secoc",
]

_HERE = Path(__file__).parent
_SHIPPED = _HERE / "data" / "pump.dbc"  # in a wheel (pyproject.toml maps pump_dbc.data to dbc/)

#: The bench's DBC: the copy a wheel ships inside the package, else (a source checkout,
#: editable or not) ``dbc/pump.dbc`` of the tree the package is in.
DBC_PATH: Path = _SHIPPED if _SHIPPED.is_file() else _HERE.parent / "dbc" / "pump.dbc"


#: What the nodes need from a DBC: message -> signals. Variants may add, not remove.
REQUIRED: dict[str, tuple[str, ...]] = {
    "MotorVoltage": ("Crc", "Counter", "Voltage"),
    "TankLevel": ("Crc", "Counter", "Level"),
    "PumpSpeed": ("Crc", "Counter", "Speed"),
    "LevelSetpoint": ("Crc", "Counter", "Setpoint", "Mode", "Freshness", "Mac"),
    "EcuStatus": (
        "State",
        "FaultRxAuth",
        "FaultRxFreshness",
        "Counter",
        "Mode",
        "RxErrorCount",
        "FaultLevelTimeout",
        "FaultLevelRange",
        "FaultLevelStuck",
        "FaultHighHigh",
        "FaultSetpointTimeout",
        "FaultSetpointRange",
        "FaultRxLength",
        "FaultLevelModel",
        "FaultSpeedTimeout",
        "ResetNeeded",
    ),
    "EcuPidTerms1": ("PTerm", "ITerm"),
    "EcuPidTerms2": ("DTerm", "Demand"),
}


#: The largest DBC file the bench reads. Its own contract is 9 kB and a whole vehicle's DBC
#: a few hundred; cantools' parser holds about 200 times a file's size in memory (a 50 MB
#: file took 83 s and 10.8 GB), so a file past this is refused before it is parsed.
MAX_DBC_BYTES = 1_000_000

#: Data bytes a classic CAN frame carries; more is CAN FD, whose lengths are these.
CLASSIC_MAX_BYTES = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class ContractError(ValueError):
    """A DBC file that is missing, malformed or not the bench's contract: one line, naming
    the file (and the message or signal)."""


def load(path: str | Path = DBC_PATH) -> Database:
    """Load a DBC strictly and check it carries the contract (``REQUIRED``, E2E layout).

    Every failure is a ``ContractError`` whose text is one line naming the file; the harness
    and the node processes show it as it is.
    """
    path = Path(path)
    if not path.is_file():
        raise ContractError(f"{path}: no such DBC file")
    size = path.stat().st_size
    if size > MAX_DBC_BYTES:
        raise ContractError(
            f"{path}: {size:,} bytes, more than the {MAX_DBC_BYTES:,} a DBC may have here "
            "(the bench's own is 9 kB; keep the messages the bench uses)"
        )
    import cantools
    from cantools.database.can import Database

    try:
        with _quiet_overwrites():
            db = cantools.database.load_file(str(path), strict=True)
    except Exception as err:  # cantools raises many kinds for a malformed file
        text = str(err).strip()
        detail = text.splitlines()[0] if text else type(err).__name__
        raise ContractError(f"{path}: not a valid DBC: {detail}") from err
    if not isinstance(db, Database):
        raise ContractError(f"{path}: not a CAN database")
    check(db, path)
    return db


class _DropOverwrites(logging.Filter):
    """cantools warns through ``logging`` of two messages with one name or id ("Overwriting
    message ..."), a second line on stderr; ``check`` refuses such a file in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Overwriting message")


@contextmanager
def _quiet_overwrites() -> Iterator[None]:
    logger = logging.getLogger("cantools.database.can.database")
    drop = _DropOverwrites()
    logger.addFilter(drop)
    try:
        yield
    finally:
        logger.removeFilter(drop)


def check(db: Database, origin: str | Path) -> None:
    """Check a loaded database carries the contract (``REQUIRED``, E2E layout): a
    ``ContractError`` naming ``origin`` (a file, or what the database was derived from) if not.

    ``load`` runs it on every file; the harness runs it on a DBC it derives in memory, so a
    derived variant is held to the same contract as a file.
    """
    path = origin
    _check_unique(path, db)
    fd_bus = _bus_type(db) == "CAN FD"
    for msg in db.messages:
        _check_frame(path, msg, fd_bus)
    names = {m.name for m in db.messages}
    for message, signals in REQUIRED.items():
        if message not in names:
            raise ContractError(f"{path}: message {message} is missing")
        msg = db.get_message_by_name(message)
        have = {s.name for s in msg.signals}
        for signal in signals:
            if signal not in have:
                raise ContractError(f"{path}: signal {message}.{signal} is missing")
        _check_e2e_layout(path, msg)
        try:
            SecOCLayout.of(msg)
        except ValueError as err:
            raise ContractError(f"{path}: {err}") from None
        for sig in msg.signals:
            _check_range_fits(path, msg, sig)


def _check_unique(path: str | Path, db: Database) -> None:
    """One message per name and per id: cantools keeps only the later of two in its look-ups
    (by name, by id), so the nodes would build one and the log reader decode the other. An
    id is its number whatever its format: cantools looks messages up by the number alone."""
    by_name: dict[str, Message] = {}
    by_id: dict[int, Message] = {}
    for msg in db.messages:
        if msg.name in by_name:
            raise ContractError(
                f"{path}: two messages are named {msg.name} (ids "
                f"{_id(by_name[msg.name])} and {_id(msg)})"
            )
        if msg.frame_id in by_id:
            raise ContractError(
                f"{path}: messages {by_id[msg.frame_id].name} and {msg.name} have one id, "
                f"{_id(msg)}"
            )
        by_name[msg.name] = by_id[msg.frame_id] = msg


def _id(message: Message) -> str:
    """An id as candump writes it: 3 hex digits, or 8 for an extended one."""
    return f"0x{message.frame_id:08X}" if message.is_extended_frame else f"0x{message.frame_id:03X}"


def _bus_type(db: Database) -> str:
    """The DBC's ``BusType`` attribute (``CAN`` or ``CAN FD``); ``CAN`` where it has none."""
    attr = db.dbc.attributes.get("BusType") if db.dbc is not None else None
    return str(attr.value) if attr is not None else "CAN"


def _check_frame(path: str | Path, message: Message, fd_bus: bool) -> None:
    """A frame as long as its bus carries: 8 bytes on classic CAN; more only for a CAN FD
    message (``VFrameFormat`` ``StandardCAN_FD``/``ExtendedCAN_FD``) of a CAN FD DBC
    (``BusType`` ``CAN FD``), and then one of FD's lengths."""
    n = message.length
    if message.is_fd and not fd_bus:
        raise ContractError(
            f'{path}: message {message.name} is CAN FD, but the DBC\'s BusType is not "CAN FD"'
        )
    if message.is_fd:
        if n not in FD_LENGTHS:
            raise ContractError(
                f"{path}: message {message.name}: {n} bytes is not a CAN FD length "
                f"({', '.join(map(str, FD_LENGTHS[9:]))} past 8)"
            )
    elif n > CLASSIC_MAX_BYTES:
        raise ContractError(
            f"{path}: message {message.name}: {n} bytes, but a classic CAN frame carries "
            f"{CLASSIC_MAX_BYTES} (a longer one must be CAN FD: VFrameFormat "
            '"StandardCAN_FD" or "ExtendedCAN_FD", in a DBC whose BusType is "CAN FD")'
        )


def _check_e2e_layout(path: str | Path, message: Message) -> None:
    """Profile 2 fixes where the CRC and the counter are: byte 0, and bits 0-3 of byte 1."""
    if "Crc" not in {s.name for s in message.signals}:
        return
    for signal, start, length in (("Crc", 0, 8), ("Counter", 8, 4)):
        s = message.get_signal_by_name(signal)
        if (s.start, s.length, s.byte_order, s.is_signed) != (
            start,
            length,
            "little_endian",
            False,
        ):
            raise ContractError(
                f"{path}: signal {message.name}.{signal} must be unsigned bits {start}.."
                f"{start + length - 1} (little endian) for E2E profile 2"
            )


def _check_range_fits(path: str | Path, message: Message, signal: Signal) -> None:
    """A signal's stated range must fit its bits: the nodes check values against the range
    and then encode without cantools' strict check, so a range the bits cannot hold (a
    32-bit level cut to 8 bits, range kept) would crash a run at its first large value with
    an ``OverflowError`` instead of being refused here."""
    if signal.is_float:
        return
    if signal.is_signed:
        raw_lo, raw_hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << signal.length) - 1
    scale, offset = float(signal.scale), float(signal.offset)
    for end in (signal.minimum, signal.maximum):
        if end is None or scale == 0:
            continue
        raw = round((float(end) - offset) / scale)  # as cantools encodes it
        if not raw_lo <= raw <= raw_hi:
            lo, hi = sorted((offset + scale * raw_lo, offset + scale * raw_hi))
            sign = "signed" if signal.is_signed else "unsigned"
            stated = ", ".join(
                "-" if v is None else f"{v:g}" for v in (signal.minimum, signal.maximum)
            )
            raise ContractError(
                f"{path}: signal {message.name}.{signal.name}: its range [{stated}] does not "
                f"fit {signal.length} {sign} bits at scale {scale:g} (they hold "
                f"[{lo:g}, {hi:g}])"
            )


def cycle_time_s(message: Message) -> float | None:
    """The message's ``GenMsgCycleTime`` in seconds (DBC cycle times are in ms)."""
    return None if not message.cycle_time else message.cycle_time / 1000.0


def _crc8h2f_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8H2F = _crc8h2f_table()


def crc8h2f(data: Iterable[int]) -> int:
    """AUTOSAR CRC8H2F (SWS CRC Library): poly 0x2F, init 0xFF, xor-out 0xFF."""
    table = _CRC8H2F
    crc = 0xFF
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


class E2EStatus(enum.Enum):
    """Outcome of a profile 2 check (the subset of AUTOSAR's statuses a single frame can give)."""

    OK = "ok"
    INITIAL = "initial"  # first frame seen: nothing to compare the counter with
    OK_SOME_LOST = "ok_some_lost"  # counter skipped ahead: frames were lost, data is fresh
    REPEATED = "repeated"  # same counter as the last accepted frame: stale data
    WRONG_CRC = "wrong_crc"
    WRONG_LENGTH = "wrong_length"
    # SecOC's verification results (a secured frame whose CRC passed):
    AUTH_FAILED = "auth_failed"  # the MAC does not verify: not from a holder of the key
    STALE_FRESHNESS = "stale_freshness"  # authentic, but not newer than the last: a replay

    @property
    def accepted(self) -> bool:
        """Whether the frame's data may be used (``status in ACCEPTED`` is the fast form)."""
        return self in ACCEPTED


#: The statuses whose data may be used.
ACCEPTED = frozenset((E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST))


def profile2_crc(raw: bytes | bytearray, data_id: int) -> int:
    """E2E profile 2 CRC of a frame: CRC8H2F over bytes 1..n-1, then the DataID byte."""
    # crc8h2f's loop, written out over a view of the payload: this runs twice per frame,
    # and chaining the DataID onto an iterator costs more than the CRC itself.
    table = _CRC8H2F
    crc = 0xFF
    for byte in islice(raw, 1, None):
        crc = table[crc ^ byte]
    return table[crc ^ data_id] ^ 0xFF


class FrameCodec:
    """Encode and decode one DBC message, with E2E profile 2 where the message has it.

    Everything that can be looked up once is looked up here, so the per-frame work is the
    cantools encode or decode and, for protected frames, one CRC over eight bytes.
    The sender's alive counter lives here: one codec per sending node and message.
    """

    __slots__ = (
        "_counter",
        "_frame_type",
        "counted",
        "data_id",
        "e2e_length",
        "extended",
        "fd",
        "frame_id",
        "freshness",
        "key",
        "length",
        "limits",
        "managed",
        "message",
        "protected",
        "secoc",
    )

    def __init__(self, db: Database, name: str, *, key: bytes | None = None) -> None:
        import can

        #: ``can.Message``, kept here: python-can is imported by the first codec, not by
        #: ``import pump_dbc`` (see the imports above).
        self._frame_type = can.Message
        self.message: Message = db.get_message_by_name(name)
        self.frame_id: int = self.message.frame_id
        #: The frame's format as the DBC says: an extended (29-bit) id, CAN FD.
        self.extended: bool = self.message.is_extended_frame
        self.fd: bool = self.message.is_fd
        self.length: int = self.message.length
        names = {s.name for s in self.message.signals}
        #: E2E profile 2 (CRC in byte 0, counter in byte 1); ``counted``: an alive counter.
        self.protected: bool = {"Crc", "Counter"} <= names
        self.counted: bool = "Counter" in names
        attr = self.message.dbc.attributes.get("E2EDataID") if self.message.dbc else None
        self.data_id: int = int(attr.value) if attr is not None else 0
        #: Physical (minimum, maximum) of each signal, as the DBC states them.
        self.limits: dict[str, tuple[float, float]] = {
            s.name: (
                float(s.minimum) if s.minimum is not None else float("-inf"),
                float(s.maximum) if s.maximum is not None else float("inf"),
            )
            for s in self.message.signals
        }
        self._counter = 0
        #: SecOC (``pump_dbc.secoc``), where the message has Freshness and Mac; its key
        #: (a sender's codec needs it to encode, a receiver's to check).
        self.secoc: SecOCLayout | None = SecOCLayout.of(self.message)
        self.key = key
        if self.secoc is not None:
            # One CMAC now, with the codec: the cipher is imported (and OpenSSL set up) here,
            # not at the first authenticated frame, which a real-time run must not delay.
            aes_cmac(bytes(KEY_BYTES), b"")
        #: The sender's whole freshness value: the last one sent (the next is one more).
        self.freshness = 0
        #: The bytes the E2E CRC covers (the authentic PDU of a secured frame).
        self.e2e_length: int = self.length if self.secoc is None else self.secoc.payload_length
        #: The signals the codec sets itself (``encode`` must not be given them).
        self.managed: frozenset[str] = frozenset(
            (("Crc", "Counter") if self.protected else ("Counter",) if self.counted else ())
            + (("Freshness", "Mac") if self.secoc is not None else ())
        )

    def resume(self, freshness: int) -> None:
        """Go on as the sender whose last frame had ``freshness`` (a new session of a
        sender whose receiver runs on: the harness against an ECU it did not start). The
        next frame's freshness is one more, and its alive counter one after the last one's:
        each frame moves both by one from 0, so a receiver sees neither a replay nor a
        repeated counter."""
        self.freshness = freshness
        self._counter = freshness & 0x0F

    def clip(self, signal: str, value: float) -> tuple[float, bool]:
        """``value`` limited to the signal's DBC range, and whether it had to be limited.

        NaN is returned unchanged (not clipped): callers decide what a NaN means.
        """
        low, high = self.limits[signal]
        if value < low:
            return low, True
        if value > high:
            return high, True
        return value, False

    def encode(self, values: dict[str, float]) -> bytearray:
        """Encode physical values, adding the alive counter and the CRC if the frame has them.

        Every signal must be given (but ``Counter`` and ``Crc``) and lie within its DBC range,
        or ``cantools`` ``EncodeError`` is raised: the check cantools' ``strict=True`` makes,
        done here from the precomputed ``limits`` at a fraction of the cost (the nodes call
        this once per frame). ``values`` is updated in place with ``Counter`` and ``Crc``
        (it saves a copy per frame); pass a dict you own.
        """
        limits = self.limits
        for name, value in values.items():
            low, high = limits[name]
            if not low <= value <= high:  # also rejects NaN
                from cantools.database.errors import EncodeError

                raise EncodeError(
                    f"{self.message.name}.{name} = {value!r} is outside [{low}, {high}]"
                )
        if self.counted:
            values["Counter"] = self._counter
            self._counter = (self._counter + 1) & 0x0F
            if self.protected:
                values["Crc"] = 0
        secoc = self.secoc
        if secoc is not None:
            if self.key is None:
                raise ValueError(f"{self.message.name} is authenticated (SecOC): no key given")
            values["Freshness"] = values["Mac"] = 0
        # A bytearray, because can.Message keeps one as it is (it copies anything else).
        raw = bytearray(self.message.encode(values, strict=False))
        if secoc is not None:
            assert self.key is not None
            raw[0] = profile2_crc(raw[: self.e2e_length], self.data_id)
            self.freshness += 1
            secoc.sign(self.key, raw, self.freshness)
        elif self.protected:
            raw[0] = profile2_crc(raw, self.data_id)
        return raw

    def frame(self, data: bytearray, timestamp: float = 0.0) -> can.Message:
        """The frame that carries ``data`` (``encode``'s), in the DBC's format: its id
        extended or standard, CAN FD or classic. Every node builds its frames here."""
        return self._frame_type(
            timestamp=timestamp,
            arbitration_id=self.frame_id,
            is_extended_id=self.extended,
            is_fd=self.fd,
            data=data,
        )

    def matches(self, msg: can.Message) -> bool:
        """Whether a received frame is this message's: its id and id format (a standard
        0x110 and an extended 0x110 are different frames)."""
        return msg.arbitration_id == self.frame_id and msg.is_extended_id == self.extended

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Physical values of a frame (choices as their numbers, not their names)."""
        # cantools takes a bytearray (can.Message.data) as it is; its hint says bytes.
        return self.message.decode(  # type: ignore[return-value]
            data,  # type: ignore[arg-type]
            decode_choices=False,
            scaling=True,
        )


class E2EReceiver:
    """Receiver side of profile 2 for one message: length, CRC and alive counter; for a
    secured message (``codec.secoc``) also SecOC's MAC and freshness, checked after the CRC
    and before the counter, so that only an authentic frame moves the counter on.

    ``last_freshness`` starts at 0: a sender's first freshness value is 1.
    ``authenticate=False``: E2E only (a log reader, which has no key), the MAC and the
    freshness unchecked."""

    __slots__ = ("_secoc", "codec", "last_counter", "last_freshness")

    def __init__(self, codec: FrameCodec, *, authenticate: bool = True) -> None:
        if authenticate and codec.secoc is not None and codec.key is None:
            raise ValueError(f"{codec.message.name} is authenticated (SecOC): no key given")
        self.codec = codec
        self._secoc = codec.secoc if authenticate else None
        self.last_counter: int | None = None
        self.last_freshness = 0

    def check(self, data: bytes | bytearray) -> E2EStatus:
        """Check one received payload and, if it is accepted, remember its counter (and
        freshness)."""
        codec = self.codec
        if len(data) != codec.length:
            return E2EStatus.WRONG_LENGTH
        if not codec.protected:
            return E2EStatus.OK
        if codec.secoc is None:
            if data[0] != profile2_crc(data, codec.data_id):
                return E2EStatus.WRONG_CRC
        elif data[0] != profile2_crc(data[: codec.e2e_length], codec.data_id):
            return E2EStatus.WRONG_CRC
        secoc = self._secoc
        freshness = 0
        if secoc is not None:
            assert codec.key is not None
            fresh, stale = secoc.verify(codec.key, data, self.last_freshness)
            if fresh is None:
                return E2EStatus.STALE_FRESHNESS if stale else E2EStatus.AUTH_FAILED
            freshness = fresh
        counter = data[1] & 0x0F
        last = self.last_counter
        if last is not None and counter == last:
            return E2EStatus.REPEATED
        self.last_counter = counter
        if secoc is not None:
            self.last_freshness = freshness
        if last is None:
            return E2EStatus.INITIAL
        return E2EStatus.OK if (counter - last) & 0x0F == 1 else E2EStatus.OK_SOME_LOST
