"""The docs: the tutorial's commands print what the page shows, every option and setting is
documented, the README stays a door, and the pages speak to users.

The tutorial (docs/tutorial.md) is run as a user would: each ```console block's ``$ ``
lines in an empty folder (with the repository's dbc/ beside it), and each output line the
page shows must appear, in order, in what the command printed (spaces collapsed; ``...``
stands for lines left out). The oracle is the page: a change to the bench that moves a
figure fails here until the page says the new one.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from hilbench.cli import build_parser, main
from hilbench.commands import COMMANDS

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
TUTORIAL = DOCS / "tutorial.md"


def console_blocks(text: str) -> list[tuple[str, list[str]]]:
    """(command, shown output lines) of each ``$ `` line of the ```console blocks."""
    blocks = re.findall(r"^```console\n(.*?)^```", text, flags=re.S | re.M)
    out: list[tuple[str, list[str]]] = []
    for block in blocks:
        for line in block.splitlines():
            if line.startswith("$ "):
                out.append((line[2:], []))
            elif out:
                out[-1][1].append(line)
    return out


def _squash(line: str) -> str:
    return " ".join(line.split())


def shown_in(shown: list[str], printed: list[str]) -> str | None:
    """None if the ``shown`` lines appear in ``printed`` in order (``...``: any lines in
    between; otherwise each follows the one before directly); else what is missing."""
    printed = [_squash(p) for p in printed]
    at, gap = 0, False
    for line in shown:
        if line.strip() == "...":
            gap = True
            continue
        want = _squash(line)
        if gap:
            try:
                at = printed.index(want, at) + 1
            except ValueError:
                return f"not printed (after line {at}): {line!r}"
        elif at < len(printed) and printed[at] == want:
            at += 1
        else:
            got = printed[at] if at < len(printed) else "(end of output)"
            return f"line {at + 1}: expected {line!r}, printed {got!r}"
        gap = False
    return None


def test_shown_in_is_strict_about_order_and_gaps():
    printed = ["a  1", "b 2", "c 3"]
    assert shown_in(["a 1", "b   2"], printed) is None
    assert shown_in(["...", "c 3"], printed) is None
    assert shown_in(["a 1", "c 3"], printed) is not None  # no "..." between: must be next
    assert shown_in(["...", "c 3", "a 1"], printed) is not None
    assert shown_in(["...", "d 4"], printed) is not None


def test_the_tutorial_has_its_commands():
    commands = [c for c, _ in console_blocks(TUTORIAL.read_text())]
    assert len(commands) >= 8
    assert all(c.startswith("hilbench ") for c in commands), commands


@pytest.mark.slow
@pytest.mark.parametrize(
    "command, shown",
    console_blocks(TUTORIAL.read_text()),
    ids=[c for c, _ in console_blocks(TUTORIAL.read_text())],
)
def test_tutorial_command_prints_what_the_page_shows(command, shown, tmp_path, monkeypatch, capsys):
    (tmp_path / "dbc").symlink_to(ROOT / "dbc")
    monkeypatch.chdir(tmp_path)
    status = main(shlex.split(command)[1:])
    printed = capsys.readouterr().out.splitlines()
    assert status in (0, 1), f"{command}: exit status {status}"
    problem = shown_in(shown, printed)
    assert problem is None, f"{command}: {problem}\n--- printed:\n" + "\n".join(printed)


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _undocumented(parser: argparse.ArgumentParser) -> list[str]:
    return [
        "/".join(a.option_strings) or a.dest
        for a in parser._actions
        if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)
        and a.help is not argparse.SUPPRESS
        and not (a.help or "").strip()
    ]


def test_every_option_of_every_command_has_help():
    commands = _subparsers(build_parser())
    assert list(commands) == list(COMMANDS)  # the reference renders exactly these
    missing = {name: _undocumented(p) for name, p in commands.items()}
    assert not {k: v for k, v in missing.items() if v}, missing


def test_every_option_of_the_node_processes_has_help():
    from firmware_sim.__main__ import build_parser as ecu_parser
    from plant_sim.__main__ import build_parser as plant_parser

    for parser in (ecu_parser(), plant_parser()):
        assert _undocumented(parser) == [], parser.prog


def test_a_flag_without_help_is_caught():
    parser = argparse.ArgumentParser()
    parser.add_argument("--documented", help="says what it does")
    parser.add_argument("--bare")
    assert _undocumented(parser) == ["--bare"]


def test_every_setting_has_documentation():
    from hilbench.commands.scenario import field_rows

    rows = field_rows()
    assert len(rows) > 50
    assert [r.path for r in rows if not r.doc.strip()] == []


def test_the_readme_is_a_door():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 250
    assert "make paper" in readme and "make test" in readme and "make test-vcan" in readme
    for name in COMMANDS:  # the table of subcommands names every command
        assert re.search(rf"^\| `{name}` \|", readme, flags=re.M), name


#: Words about how the project is made, not about the bench.
PROCESS_WORDS = re.compile(r"\b(issues?|briefs?|sessions?|DESIGN\.md|the lead)\b", re.I)


def _user_pages() -> list[Path]:
    pages = [ROOT / "README.md", *DOCS.rglob("*.md"), *DOCS.rglob("*.rst")]
    return [p for p in pages if "_build" not in p.parts]


def test_the_pages_speak_to_users():
    found = {
        str(p.relative_to(ROOT)): sorted(
            {m.group(0) for m in PROCESS_WORDS.finditer(p.read_text())}
        )
        for p in _user_pages()
    }
    assert {k: v for k, v in found.items() if v} == {}


def test_process_words_are_caught():
    assert PROCESS_WORDS.search("see the issue tracker")
    assert PROCESS_WORDS.search("as DESIGN.md says")
    assert not PROCESS_WORDS.search("the leader of the bus; sessionless")


def _first_column(table: Path) -> list[str]:
    """The first cell of each body row of the Markdown table that opens ``table``."""
    rows = [line for line in table.read_text().splitlines() if line.startswith("|")]
    return [row.split("|")[1].strip() for row in rows[2:]]


def test_the_generated_tables_have_the_rows_of_the_current_code():
    """``make docs-figures`` writes docs/generated/; a case added to or renamed in the code
    fails here until the tables are written again (their numbers are measurements, so
    only their rows are checked)."""
    from hilbench import fault_matrix, worked_example

    worked = _first_column(DOCS / "generated" / "worked_example.md")
    assert worked == [worked_example.CONTINUOUS, *(c[0] for c in worked_example.CASES)]
    faults = _first_column(DOCS / "generated" / "fault_matrix.md")
    assert len(faults) == len(fault_matrix.CASES)
