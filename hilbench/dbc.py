"""Loading the bench's DBC with errors a user can act on, and deriving variants of it.

A signal's resolution and range on the bus are the DBC's: a quantisation variant is a DBC
whose signals have another scale (and a bit length to match). ``derive_dbc`` makes one from
the base DBC and ``{signal: new scale}``, keeping each signal's range and signedness and
choosing the shortest length that still carries the range, so a variant differs from its
base only where it says so. It is written with cantools (``as_dbc_string``) and read back
strictly and through the contract check, so what the nodes use is exactly what a file
would give them, and ``cantools decode`` reads a log with the file the run wrote.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import TYPE_CHECKING

import pump_dbc

from .errors import ConfigError, DbcError
from .outputs import write_atomic

if TYPE_CHECKING:
    from cantools.database.can import Database, Message, Signal

__all__ = [
    "VARIANTS",
    "Variant",
    "dbc_text",
    "derive_dbc",
    "load_dbc",
    "message_named",
    "normalise_resolutions",
    "qualified_signal",
    "required_bits",
    "signal_named",
    "write_dbc",
]

#: A resolution override: ``{signal: scale}`` or ``((signal, scale), ...)``. A signal is
#: named ``Signal`` if that name is unique in the DBC, else ``Message.Signal``.
Resolutions = Mapping[str, float] | Iterable[tuple[str, float]]


def load_dbc(path: str | Path | None = None) -> Database:
    """Load and check a DBC (default: the bench's ``pump.dbc``); raise ``DbcError`` if unusable.

    The checks are the contract's own (``pump_dbc.load``), so a node process refuses the
    same files with the same words.
    """
    try:
        return pump_dbc.load(pump_dbc.DBC_PATH if path is None else path)
    except pump_dbc.ContractError as err:
        raise DbcError(str(err)) from err


def normalise_resolutions(resolutions: Resolutions) -> tuple[tuple[str, float], ...]:
    """``((signal, scale), ...)`` from a mapping or pairs; each scale finite and positive.

    A ``ConfigError`` naming the signal otherwise (a Scenario field and the CLI share it).
    """
    pairs = resolutions.items() if isinstance(resolutions, Mapping) else resolutions
    out: list[tuple[str, float]] = []
    for pair in pairs:
        try:
            name, scale = pair
        except (TypeError, ValueError):
            raise ConfigError(
                f"resolutions: expected (signal, scale) pairs, got {pair!r}"
            ) from None
        if not isinstance(name, str) or not name:
            raise ConfigError(f"resolutions: a signal name must be a string, got {name!r}")
        ok = isinstance(scale, (int, float)) and not isinstance(scale, bool)
        if not (ok and math.isfinite(scale) and scale > 0):
            raise ConfigError(
                f"resolution {name}: the scale must be a finite number > 0, got {scale!r}"
            )
        if name in (n for n, _ in out):
            raise ConfigError(f"resolution {name}: given twice")
        out.append((name, float(scale)))
    return tuple(out)


def required_bits(
    minimum: float, maximum: float, scale: float, offset: float = 0.0, *, signed: bool
) -> int:
    """The fewest bits whose raw range holds ``[minimum, maximum]`` at ``scale``.

    Raw values are ``(physical - offset) / scale``, computed in decimal from the numbers'
    shortest repr (so 2000 / 0.0005 is exactly 4e6, not 4000000.0000000005) and rounded
    outwards. Signed: two's complement ``[-2**(n-1), 2**(n-1) - 1]``; unsigned:
    ``[0, 2**n - 1]`` (a negative raw minimum is a ``ValueError``).
    """
    d_scale, d_offset = Decimal(repr(float(scale))), Decimal(repr(float(offset)))
    low = math.floor((Decimal(repr(float(minimum))) - d_offset) / d_scale)
    high = math.ceil((Decimal(repr(float(maximum))) - d_offset) / d_scale)
    if signed:
        n = 1
        while not (-(1 << (n - 1)) <= low and high <= (1 << (n - 1)) - 1):
            n += 1
        return n
    if low < 0:
        raise ValueError(f"an unsigned signal cannot carry {minimum!r} at offset {offset!r}")
    return max(1, int(high).bit_length())


def _bits(signal: Signal) -> set[int]:
    """The payload bits a signal occupies (cantools' numbering: bit 0 is byte 0's LSB)."""
    if signal.byte_order == "little_endian":
        return set(range(signal.start, signal.start + signal.length))
    bits, pos = set(), signal.start  # Motorola: from the MSB down, then on to the next byte
    for _ in range(signal.length):
        bits.add(pos)
        pos = pos + 15 if pos % 8 == 0 else pos - 1
    return bits


def _find(db: Database, name: str, origin: str) -> tuple[Message, Signal]:
    if "." in name:
        message_name, signal_name = name.split(".", 1)
        found = [
            (m, s)
            for m in db.messages
            if m.name == message_name
            for s in m.signals
            if s.name == signal_name
        ]
    else:
        found = [(m, s) for m in db.messages for s in m.signals if s.name == name]
    if not found:
        raise ConfigError(f"resolution {name}: no signal {name} in {origin}")
    if len(found) > 1:
        where = ", ".join(f"{m.name}.{s.name}" for m, s in found)
        raise ConfigError(
            f"resolution {name}: ambiguous in {origin} ({where}): name it Message.Signal"
        )
    return found[0]


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def derive_dbc(
    resolutions: Resolutions,
    base: str | Path | None = None,
    *,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    notes: Mapping[str, str] | None = None,
) -> Database:
    """The base DBC (default ``pump.dbc``) with the named signals at new scales.

    Each named signal keeps its start bit, byte order, offset, unit, receivers and (unless
    ``ranges`` gives a new ``(minimum, maximum)`` for it) its range and signedness; its
    length becomes the fewest bits that carry the range at the new scale. With a range
    given, the signal is signed exactly if the range goes below the offset (an ADC reading
    0..2 m is unsigned). ``notes`` adds a sentence to a signal's comment, which otherwise
    says what changed. A ``ConfigError`` naming the signal for an unknown or ambiguous
    name, a float, enumerated or E2E signal, a bad scale, a length over 64 bits, or one
    that leaves the frame or overlaps another signal (the CRC and counter included).

    The result went through ``as_dbc_string`` and back (strictly) and through
    ``pump_dbc.check``: it is what ``write_dbc`` puts in a file, loaded.
    """
    pairs = normalise_resolutions(resolutions)
    origin = str(pump_dbc.DBC_PATH if base is None else base)
    db = load_dbc(base)
    origin = Path(origin).name
    ranges = dict(ranges or {})
    notes = dict(notes or {})
    for key in (*ranges, *notes):
        if key not in (n for n, _ in pairs):
            raise ConfigError(f"resolution {key}: a range or note for a signal with no new scale")
    for name, scale in pairs:
        message, signal = _find(db, name, origin)
        _rescale(message, signal, name, scale, origin, ranges.get(name), notes.get(name))
    return _reloaded(db, origin, pairs)


def _rescale(
    message: Message,
    signal: Signal,
    name: str,
    scale: float,
    origin: str,
    new_range: tuple[float, float] | None,
    note: str | None,
) -> None:
    """Give ``signal`` (named ``name`` by the caller) the new ``scale`` in place: its range
    (``new_range`` or the one it has), the fewest bits that carry it, and a comment saying
    what changed (plus ``note``); a ``ConfigError`` if the signal cannot take it."""
    what = f"resolution {name}={scale:g}"
    _check_rescalable(message, signal, what)
    low, high, signed = _target_range(message, signal, what, origin, new_range)
    bits = required_bits(low, high, scale, float(signal.offset), signed=signed)
    if bits > 64:
        raise ConfigError(
            f"{what}: [{_fmt(low)}, {_fmt(high)}] at that scale needs {bits} bits, more than 64"
        )
    old = (signal.length, float(signal.scale), signal.is_signed)
    signal.length, signal.is_signed, signal.scale = bits, signed, scale
    signal.minimum, signal.maximum = low, high
    _check_fits(message, signal, what, bits)
    unit = f" {signal.unit}" if signal.unit else ""
    said = (
        f"Variant: {_fmt(scale)}{unit} steps, {bits}-bit "
        f"{'signed' if signed else 'unsigned'}, [{_fmt(low)}, {_fmt(high)}]{unit} "
        f"({origin}: {old[0]}-bit {'signed' if old[2] else 'unsigned'}, "
        f"{_fmt(old[1])}{unit} steps)."
    )
    if note is not None:
        said += " " + note
    signal.comment = f"{signal.comment} {said}" if signal.comment else said


def _check_rescalable(message: Message, signal: Signal, what: str) -> None:
    """A ``ConfigError`` (prefixed ``what``) unless the signal is a scaled integer: float,
    enumerated and E2E signals (a frame's Crc and Counter) have no scale to change."""
    if signal.is_float:
        raise ConfigError(
            f"{what}: {message.name}.{signal.name} is a float signal; it has no scale to change"
        )
    if signal.choices:
        raise ConfigError(f"{what}: {message.name}.{signal.name} is an enumeration")
    if signal.name in ("Crc", "Counter") and {"Crc", "Counter"} <= {
        s.name for s in message.signals
    }:
        raise ConfigError(
            f"{what}: {message.name}.{signal.name} is part of the frame's E2E protection"
        )


def _target_range(
    message: Message, signal: Signal, what: str, origin: str, new_range: tuple[float, float] | None
) -> tuple[float, float, bool]:
    """``(minimum, maximum, signed)`` the rescaled signal carries, in its physical unit:
    ``new_range`` (signed exactly if it goes below the offset) or, with none, the signal's
    own range and signedness; a ``ConfigError`` for a bad range or none to keep."""
    if new_range is not None:
        low, high = (float(v) for v in new_range)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ConfigError(
                f"{what}: the range must be finite with minimum < maximum, got [{low!r}, {high!r}]"
            )
        return low, high, low < float(signal.offset)
    if signal.minimum is None or signal.maximum is None:
        raise ConfigError(f"{what}: {message.name}.{signal.name} has no range in {origin} to keep")
    return float(signal.minimum), float(signal.maximum), signal.is_signed


def _check_fits(message: Message, signal: Signal, what: str, bits: int) -> None:
    """A ``ConfigError`` if the resized signal's bits leave the frame or overlap another
    signal of it (the CRC and counter included)."""
    occupied = _bits(signal)
    if max(occupied) >= 8 * message.length or min(occupied) < 0:
        raise ConfigError(
            f"{what}: needs {bits} bits from bit {signal.start}, past the end "
            f"of {message.name}'s {message.length} bytes"
        )
    for other in message.signals:
        if other is not signal and occupied & _bits(other):
            raise ConfigError(
                f"{what}: needs {bits} bits from bit {signal.start}, which "
                f"overlaps {message.name}.{other.name}"
            )


def _reloaded(db: Database, origin: str, pairs: tuple[tuple[str, float], ...]) -> Database:
    """``db`` written as DBC text and loaded back strictly, then ``pump_dbc.check``-ed: what
    ``write_dbc`` would put in a file; a ``DbcError`` if cantools or the contract rejects it."""
    import cantools
    from cantools.database.can import Database

    text = dbc_text(db)
    try:
        derived = cantools.database.load_string(text, database_format="dbc", strict=True)
        assert isinstance(derived, Database)
        pump_dbc.check(derived, f"{origin} with {_describe(pairs)}")
    except pump_dbc.ContractError as err:
        raise DbcError(str(err)) from err
    except Exception as err:  # cantools' strict checks raise several kinds
        raise DbcError(
            f"{origin} with {_describe(pairs)}: not a valid DBC: "
            f"{str(err).strip().splitlines()[0] if str(err).strip() else err!r}"
        ) from err
    return derived


def _describe(pairs: tuple[tuple[str, float], ...]) -> str:
    return ", ".join(f"{n}={s:g}" for n, s in pairs)


def dbc_text(db: Database) -> str:
    """The database as DBC text (cantools' writer), with LF line ends like the repo's files."""
    return db.as_dbc_string().replace("\r\n", "\n")


def write_dbc(db: Database, path: str | Path) -> Path:
    """Write ``db`` to ``path`` as DBC text, whole or not at all; an ``OutputError``
    naming the file if it cannot."""
    return write_atomic(path, dbc_text(db), what="the DBC")


@dataclass(frozen=True)
class Variant:
    """A committed variant under ``dbc/variants/``: how it is derived from ``pump.dbc``."""

    resolutions: tuple[tuple[str, float], ...]
    ranges: tuple[tuple[str, tuple[float, float]], ...] = ()
    notes: tuple[tuple[str, str], ...] = ()

    def derive(self, base: str | Path | None = None) -> Database:
        return derive_dbc(self.resolutions, base, ranges=dict(self.ranges), notes=dict(self.notes))


#: The committed variants that are derived (``tools/make_variants.py`` writes them, a test
#: checks the files are exactly this). ``level_12bit.dbc`` predates the derivation and
#: is checked to have the layout ``Variant((("Level", 0.0005),), (("Level", (0, 2.0475)),))``
#: gives.
VARIANTS: dict[str, Variant] = {
    "speed_8bit": Variant(
        resolutions=(("Speed", 0.05),),
        ranges=(("Speed", (-6.4, 6.35)),),
        notes=(
            (
                "Speed",
                (
                    "An 8-bit tachometer: the bench's runs peak at 4.7 rad/s (PD 10/5 at "
                    "1 ms), 2 rad/s holds 1 m; a step of more than about 1.5 m clips at 6.35 "
                    "rad/s (counted in the plant's sensor_clipped)."
                ),
            ),
        ),
    ),
    "voltage_100mV": Variant(
        resolutions=(("Voltage", 0.1),),
        ranges=(("Voltage", (-3276.8, 3276.7)),),
        notes=(
            (
                "Voltage",
                (
                    "An int16 of 0.1 V, as a pump MCU would send it. The ECU limits "
                    "its output to this range: at 10 ms nothing clips (the kick of PID 12/15/3 "
                    "is 312 V); at the paper's 1 ms the kick of PD 10/5 (5010 V) does, while "
                    "those of PID 12/15/3 (3012 V) and PID 9/15/2 (2009 V) fit."
                ),
            ),
        ),
    ),
}


# Names a user gives (``--signal``, ``bench.signal(...)``): one ``ConfigError`` line naming
# the place (``where``: an option or a call) and what the DBC has.


def message_named(db: Database, name: str, where: str) -> Message:
    """The message ``name`` of ``db``."""
    try:
        return db.get_message_by_name(name)
    except KeyError:
        names = ", ".join(sorted(m.name for m in db.messages))
        raise ConfigError(f"{where}: no message {name!r} in the DBC (one of {names})") from None


def signal_named(message: Message, name: str, where: str) -> Signal:
    """The signal ``name`` of ``message``."""
    try:
        return message.get_signal_by_name(name)
    except KeyError:
        names = ", ".join(s.name for s in message.signals)
        raise ConfigError(
            f"{where}: {message.name} has no signal {name!r} (one of {names})"
        ) from None


def qualified_signal(db: Database, spec: str, where: str) -> tuple[Message, Signal]:
    """The message and signal ``"Message.Signal"`` names."""
    message, dot, signal = spec.partition(".")
    if not dot or not message or not signal:
        raise ConfigError(
            f"{where}: expected 'Message.Signal', got {spec!r} (write it as "
            "MESSAGE.SIGNAL, e.g. TankLevel.Level)"
        )
    msg = message_named(db, message, where)
    return msg, signal_named(msg, signal, where)
