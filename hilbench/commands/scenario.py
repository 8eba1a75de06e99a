"""``hilbench scenario``: the effective scenario as a file, and every setting's reference.

``hilbench scenario [FILE] [options]`` prints the scenario that ``hilbench run`` with the
same arguments runs, every derived rule written out: the file reruns it. ``--fields``
lists every setting of the model: its path, type, default and what it means (made from the
declarations, so it cannot drift from them).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any, get_type_hints

from nodekit.settings import NONE, describe, leaves

from ..settings import Scenario
from . import COMMANDS
from .options import add_scenario_options, preset_scenario, scenario_from_args, show_scenario

__all__ = ["FieldRow", "add_subparser", "field_rows", "fields_reference"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "scenario",
        help=COMMANDS["scenario"],
        description="Print the scenario the options (and SCENARIO, a TOML file or a run's "
        "JSON) give, with every derived rule written out, as TOML: `hilbench run FILE` "
        "reruns it. --fields lists every setting: path, type, default, meaning.",
    )
    p.add_argument(
        "--fields",
        action="store_true",
        help="list every setting of the model (path, type, default, meaning)",
    )
    add_scenario_options(p, base=Scenario(), positional=True)
    p.set_defaults(func=_main)


_REQUIRED = object()


@dataclasses.dataclass(frozen=True)
class FieldRow:
    """One setting as ``--fields`` and the docs' settings reference show it."""

    path: str  #: dotted path, ``ecu.period_s``
    type: str  #: what a value looks like (``nodekit.settings.describe``)
    default: str  #: ``default 0.001``, or ``required in the table``
    doc: str  #: the field's documentation


def field_rows(base: Scenario | None = None) -> list[FieldRow]:
    """Every setting of the model, in order, with ``base``'s value as its default."""
    base = Scenario() if base is None else base
    rows = []
    for path, cls, f in leaves(Scenario):
        value: Any = base
        for part in path.split("."):
            if value is None:  # inside an optional section that is off: its own default
                value = (
                    f.default
                    if f.default is not dataclasses.MISSING
                    else f.default_factory()
                    if f.default_factory is not dataclasses.MISSING
                    else _REQUIRED
                )
                break
            value = getattr(value, part)
        shown = (
            "required in the table"
            if value is _REQUIRED
            else f"default {NONE if value is None else getattr(value, 'value', value)!r}"
        )
        rows.append(
            FieldRow(path, describe(get_type_hints(cls)[f.name]), shown, f.metadata.get("doc", ""))
        )
    return rows


def fields_reference(base: Scenario | None = None) -> str:
    """One line per setting: ``path  type  (default X)  meaning``."""
    return "".join(f"{r.path}: {r.type} ({r.default})\n    {r.doc}\n" for r in field_rows(base))


def _main(args: argparse.Namespace) -> int:
    if args.fields:
        sys.stdout.write(fields_reference(preset_scenario(args.preset)))
        return 0
    return show_scenario(scenario_from_args(args), "run")
