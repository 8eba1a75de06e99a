"""Loading the bench's DBC with errors a user can act on."""

from __future__ import annotations

from pathlib import Path

import pump_dbc
from cantools.database.can import Database, Message

from .errors import DbcError

__all__ = ["REQUIRED", "load_dbc"]

#: What the nodes need from a DBC: message -> signals. Variants may add, not remove.
REQUIRED: dict[str, tuple[str, ...]] = {
    "MotorVoltage": ("Crc", "Counter", "Voltage"),
    "TankLevel": ("Crc", "Counter", "Level"),
    "PumpSpeed": ("Crc", "Counter", "Speed"),
    "LevelSetpoint": ("Setpoint", "Mode"),
    "EcuStatus": ("State", "Counter", "Mode"),
    "EcuPidTerms1": ("PTerm", "ITerm"),
    "EcuPidTerms2": ("DTerm", "Demand"),
}


def load_dbc(path: str | Path | None = None) -> Database:
    """Load and check a DBC (default: the bench's ``pump.dbc``); raise ``DbcError`` if unusable."""
    path = Path(path) if path is not None else pump_dbc.DBC_PATH
    if not path.is_file():
        raise DbcError(f"{path}: no such DBC file")
    try:
        db = pump_dbc.load(path)
    except Exception as err:  # cantools raises many kinds for a malformed file
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DbcError(f"{path}: not a valid DBC: {detail}") from err
    names = {m.name for m in db.messages}
    for message, signals in REQUIRED.items():
        if message not in names:
            raise DbcError(f"{path}: message {message} is missing")
        have = {s.name for s in db.get_message_by_name(message).signals}
        for signal in signals:
            if signal not in have:
                raise DbcError(f"{path}: signal {message}.{signal} is missing")
        _check_e2e_layout(path, db.get_message_by_name(message))
    return db


def _check_e2e_layout(path: Path, message: Message) -> None:
    """Profile 2 fixes where the CRC and the counter are: byte 0, and bits 0-3 of byte 1."""
    names = {s.name for s in message.signals}
    for signal, start, length in (("Crc", 0, 8), ("Counter", 8, 4)):
        if signal not in names or "Crc" not in names:
            continue
        s = message.get_signal_by_name(signal)
        if (s.start, s.length, s.byte_order, s.is_signed) != (start, length, "little_endian", False):
            raise DbcError(
                f"{path}: signal {message.name}.{signal} must be unsigned bits {start}.."
                f"{start + length - 1} (little endian) for E2E profile 2"
            )
