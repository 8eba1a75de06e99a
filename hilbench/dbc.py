"""Loading the bench's DBC with errors a user can act on."""

from __future__ import annotations

from pathlib import Path

import pump_dbc
from cantools.database.can import Database

from .errors import DbcError

__all__ = ["load_dbc"]


def load_dbc(path: str | Path | None = None) -> Database:
    """Load and check a DBC (default: the bench's ``pump.dbc``); raise ``DbcError`` if unusable.

    The checks are the contract's own (``pump_dbc.load``), so a node process refuses the
    same files with the same words.
    """
    try:
        return pump_dbc.load(pump_dbc.DBC_PATH if path is None else path)
    except pump_dbc.ContractError as err:
        raise DbcError(str(err)) from err
