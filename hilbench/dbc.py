"""Loading the bench's DBC with errors a user can act on."""

from __future__ import annotations

from pathlib import Path

from cantools.database.can import Database

import pump_dbc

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
    return db
