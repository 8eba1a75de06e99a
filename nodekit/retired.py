"""Options a node process no longer has: each one given fails with one line naming the
setting that replaced it, exit status 2 (``--level-adc-bits is now --set
sensors.level.adc_bits=N (or [sensors.level] adc_bits in the --scenario file)``)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["add_retired_options", "retired_message"]


def retired_message(flag: str, setting: str) -> str:
    """What replaced ``flag``: ``setting`` is the path and what its value looks like,
    ``"sensors.level.adc_bits=N"`` (without ``=``: ``VALUE``), or a table that only a
    file can give (``"[ecu.monitors.tank_model] table (...)"``)."""
    if setting.startswith("["):  # a whole table, which only a file can give
        return f"{flag} is now the {setting} of the --scenario file"
    path, _, value = setting.partition("=")
    section, _, key = path.rpartition(".")
    in_file = f"[{section}] {key}" if section else key
    return f"{flag} is now --set {path}={value or 'VALUE'} (or {in_file} in the --scenario file)"


class _Retired(argparse.Action):
    def __init__(
        self, option_strings: Sequence[str], dest: str, *, setting: str, **kwargs: Any
    ) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.setting = setting

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        flag = self.option_strings[0]
        parser.exit(2, f"{parser.prog}: error: {retired_message(flag, self.setting)}\n")


def add_retired_options(parser: argparse.ArgumentParser, retired: Mapping[str, str]) -> None:
    """Add each retired option of ``retired`` (flag -> ``"path=VALUE"``, as
    ``retired_message`` takes it) to ``parser``, hidden from ``--help``: given, with or
    without a value, it stops the parse with one line and exit status 2."""
    for flag, setting in retired.items():
        parser.add_argument(
            flag,
            action=_Retired,
            setting=setting,
            nargs="?",
            default=argparse.SUPPRESS,
            help=argparse.SUPPRESS,
            dest="retired:" + flag.lstrip("-"),
        )
