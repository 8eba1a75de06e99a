"""Sphinx directives whose content is generated from the code, so the reference cannot drift.

- ``hilbench-cli``: every ``hilbench`` subcommand, in ``hilbench.commands.COMMANDS`` order,
  each rendered by sphinx-argparse from the parser the command itself builds (a command
  added to that table appears here with all its options, without editing a page);
- ``hilbench-node-cli``: the node processes' command lines (``python -m firmware_sim``,
  ``python -m plant_sim``), from their own parser builders;
- ``hilbench-settings``: every setting of the scenario model (``hilbench.settings.Scenario``,
  its sections from ``nodekit.settings``), one table per section: path, type, default,
  unit, meaning;
- ``hilbench-dbc``: the messages and signals of ``dbc/pump.dbc`` (or the file given), read
  with cantools.

Each builds reStructuredText and parses it in place (``nested_parse_with_titles``), so
sphinx-argparse's own directive does the CLI and the tables are ordinary list-tables.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

ROOT = Path(__file__).resolve().parents[2]

#: A field name's unit, from its suffix (the settings model puts units in names).
UNITS = (
    ("_s_per_m2", "s/m^2"),
    ("_rad_per_m3", "rad/m^3"),
    ("_m2", "m^2"),
    ("_m3", "m^3"),
    ("_pct", "%"),
    ("_s", "s"),
    ("_m", "m"),
    ("_v", "V"),
)


def unit_of(path: str) -> str:
    """The unit a setting's name carries (``ecu.period_s``: s), or '' if it names none."""
    name = path.rsplit(".", 1)[-1]
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


class Literal(str):
    """A cell shown as code (``ecu.period_s``)."""


def _cell(text: Any) -> str:
    """One list-table cell: the text on one line, with reST's markup characters made literal."""
    if isinstance(text, Literal):
        return f"``{text}``"
    text = " ".join(str(text).split())
    for ch in "\\`*_|":
        text = text.replace(ch, "\\" + ch)
    return text or "\\-"


def _list_table(header: list[str], rows: list[list[Any]], widths: str = "auto") -> list[str]:
    lines = [".. list-table::", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        for i, value in enumerate(row):
            lines.append(("   * - " if i == 0 else "     - ") + _cell(value))
    lines.append("")
    return lines


class _Generated(SphinxDirective):
    """A directive whose reST comes from ``lines()``."""

    def lines(self) -> list[str]:  # pragma: no cover - overridden
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        node = nodes.section() if self.has_titles else nodes.container()
        nested_parse_with_titles(
            self.state, StringList(self.lines(), source=f"<{self.name}>"), node
        )
        return node.children

    has_titles = True


class CliDirective(_Generated):
    """Every ``hilbench`` subcommand, from ``COMMANDS`` and each command's own parser."""

    def lines(self) -> list[str]:
        from hilbench.commands import COMMANDS

        out: list[str] = []
        for name, help_line in COMMANDS.items():
            title = f"hilbench {name}"
            out += [title, "-" * len(title), "", _cell(help_line[:1].upper() + help_line[1:]), ""]
            out += [
                ".. argparse::",
                "   :module: hilbench.cli",
                "   :func: build_parser",
                "   :prog: hilbench",
                f"   :path: {name}",
                # Each help text states its default (from the settings model where it is a
                # setting); argparse's own default would show this machine's (--jobs).
                "   :nodefault:",
                "",
            ]
        return out


class NodeCliDirective(_Generated):
    """The node processes' command lines."""

    def lines(self) -> list[str]:
        out: list[str] = []
        for module in ("firmware_sim", "plant_sim"):
            title = f"python -m {module}"
            out += [title, "-" * len(title), ""]
            out += [
                ".. argparse::",
                f"   :module: {module}.__main__",
                "   :func: build_parser",
                f"   :prog: python -m {module}",
                "   :nodefault:",
                "",
            ]
        return out


def setting_rows() -> list[tuple[str, list[list[Any]]]]:
    """(section path, rows of path, type, default, unit, meaning) of every setting, in the
    model's order, from ``hilbench.commands.scenario.field_rows`` (what ``hilbench scenario
    --fields`` prints)."""
    from hilbench.commands.scenario import field_rows

    sections: dict[str, list[list[Any]]] = {}
    for row in field_rows():
        section = row.path.rpartition(".")[0] or "(top level)"
        sections.setdefault(section, []).append(
            [
                Literal(row.path),
                row.type,
                row.default.removeprefix("default "),
                unit_of(row.path),
                row.doc,
            ]
        )
    return list(sections.items())


class SettingsDirective(_Generated):
    """Every setting of the scenario model, a table per section."""

    def lines(self) -> list[str]:
        out: list[str] = []
        for section, rows in setting_rows():
            title = section if section.startswith("(") else f"[{section}]"
            out += [title, "-" * len(title), ""]
            out += _list_table(["setting", "type", "default", "unit", "meaning"], rows)
        return out


class DbcDirective(_Generated):
    """The messages and signals of a DBC file (default ``dbc/pump.dbc``), read by cantools."""

    optional_arguments = 1
    option_spec = {"file": directives.unchanged}

    def lines(self) -> list[str]:
        import cantools

        path = ROOT / self.options.get("file", "dbc/pump.dbc")
        self.env.note_dependency(str(path))
        db = cantools.database.load_file(str(path), strict=True)
        out: list[str] = []
        for m in db.messages:
            title = f"0x{m.frame_id:03X} {m.name}"
            out += [title, "-" * len(title), ""]
            cycle = f"{m.cycle_time} ms" if m.cycle_time else "on event"
            receivers = sorted({r for s in m.signals for r in s.receivers})
            out += [
                _cell(
                    f"{m.length} bytes, sent by {', '.join(m.senders) or '-'} to "
                    f"{', '.join(receivers) or '-'}, cycle {cycle}."
                    + (f" {m.comment}" if m.comment else "")
                ),
                "",
            ]
            rows = []
            for s in sorted(m.signals, key=lambda s: s.start):
                kind = "float" if s.is_float else ("signed" if s.is_signed else "unsigned")
                rng = "" if s.minimum is None else f"{s.minimum:g} .. {s.maximum:g}"
                choices = ", ".join(f"{k} {v}" for k, v in (s.choices or {}).items())
                rows.append(
                    [
                        Literal(s.name),
                        f"{s.start}|{s.length}",
                        kind,
                        f"{s.scale:g}",
                        f"{s.offset:g}",
                        rng,
                        s.unit or "",
                        " ".join(x for x in (choices and f"values: {choices}.", s.comment) if x),
                    ]
                )
            out += _list_table(
                ["signal", "start|bits", "type", "scale", "offset", "range", "unit", "meaning"],
                rows,
            )
        return out


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("hilbench-cli", CliDirective)
    app.add_directive("hilbench-node-cli", NodeCliDirective)
    app.add_directive("hilbench-settings", SettingsDirective)
    app.add_directive("hilbench-dbc", DbcDirective)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
