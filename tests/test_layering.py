"""Layering: which of our packages may import which.

Every module of the packages is parsed with ``ast`` (so comments and docstrings do not
count) and every import is collected: ``import X`` and ``from X import y`` anywhere in the
file, inside functions too, relative imports resolved to absolute names. Each rule is its
own case and fails listing every offending ``module:line -> import``. The walker is also
run on a small package written for the purpose, so a walker that finds nothing cannot pass.

- The nodes meet only on the bus: ``firmware_sim`` and ``plant_sim`` import neither each
  other nor the harness.
- What the nodes share (``nodekit``, the contract ``pump_dbc``) imports no node and no harness.
- The harness library does not import its own command line: only ``hilbench/cli.py``,
  ``hilbench/__main__.py`` and ``hilbench/commands/`` import ``hilbench.cli`` or
  ``hilbench.commands``.
- The node cores (what would be flashed, and the model) parse no command line: no
  ``argparse``, no ``nodekit.cli``; the ``__main__`` modules do that.
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGES = ("firmware_sim", "plant_sim", "nodekit", "pump_dbc", "hilbench")


@dataclass(frozen=True)
class Import:
    """One import statement of ``module``: the names it may bring in (``from X import y``
    may import the module ``X.y``, so both ``X`` and ``X.y`` are candidates)."""

    module: str
    line: int
    names: tuple[str, ...]


def module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import ...`` in ``module``."""
    if level == 0:
        return target or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    if level - 1 > len(base) - 1:
        raise ValueError(f"{module}: relative import beyond its top-level package")
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def imports_of(root: Path, path: Path) -> list[Import]:
    module = module_name(root, path)
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.append(Import(module, node.lineno, tuple(a.name for a in node.names)))
        elif isinstance(node, ast.ImportFrom):
            base = resolve(module, is_package, node.level, node.module)
            found.append(
                Import(
                    module,
                    node.lineno,
                    (base, *(f"{base}.{a.name}" for a in node.names if a.name != "*")),
                )
            )
    return found


def walk(root: Path, packages: Iterable[str] = PACKAGES) -> list[Import]:
    """Every import of every module of ``packages`` under ``root``."""
    found = []
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            found += imports_of(root, path)
    return found


def within(name: str, prefixes: Iterable[str]) -> bool:
    """Whether module ``name`` is one of ``prefixes`` or inside one of them."""
    return any(name == p or name.startswith(p + ".") for p in prefixes)


@dataclass(frozen=True)
class Rule:
    """Modules for which ``applies`` holds must not import anything within ``forbidden``."""

    name: str
    applies: Callable[[str], bool]
    forbidden: tuple[str, ...]

    def offences(self, imports: Iterable[Import]) -> list[str]:
        out = []
        for imp in imports:
            if not self.applies(imp.module):
                continue
            hit = next((n for n in imp.names if within(n, self.forbidden)), None)
            if hit is not None:
                out.append(f"{imp.module}:{imp.line} -> {hit}")
        return out


CLI_LAYER = ("hilbench.cli", "hilbench.__main__", "hilbench.commands")
NODE_CORES = (
    "firmware_sim.ecu",
    "firmware_sim.pid",
    "firmware_sim.fixed_pid",
    "plant_sim.node",
    "plant_sim.model",
    "plant_sim.sensors",
)

RULES = (
    Rule(
        "firmware_sim imports neither plant_sim nor hilbench",
        lambda m: within(m, ["firmware_sim"]),
        ("plant_sim", "hilbench"),
    ),
    Rule(
        "plant_sim imports neither firmware_sim nor hilbench",
        lambda m: within(m, ["plant_sim"]),
        ("firmware_sim", "hilbench"),
    ),
    Rule(
        "nodekit imports no node and no harness",
        lambda m: within(m, ["nodekit"]),
        ("firmware_sim", "plant_sim", "hilbench"),
    ),
    Rule(
        "pump_dbc imports no node and no harness",
        lambda m: within(m, ["pump_dbc"]),
        ("firmware_sim", "plant_sim", "hilbench"),
    ),
    Rule(
        "only the CLI layer imports hilbench.cli or hilbench.commands",
        lambda m: within(m, ["hilbench"]) and not within(m, CLI_LAYER),
        ("hilbench.cli", "hilbench.commands"),
    ),
    Rule(
        "the node cores import neither argparse nor nodekit.cli",
        lambda m: m in NODE_CORES,
        ("argparse", "nodekit.cli"),
    ),
)


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    return walk(ROOT)


@pytest.mark.parametrize("rule", RULES, ids=[r.name for r in RULES])
def test_layering(rule, imports):
    modules = {module_name(ROOT, p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    assert any(rule.applies(m) for m in modules), f"{rule.name}: no module it applies to"
    offences = rule.offences(imports)
    assert not offences, f"{rule.name}:\n  " + "\n  ".join(offences)


def test_node_cores_all_exist():
    """A renamed core would leave its rule checking nothing."""
    missing = [m for m in NODE_CORES if not (ROOT / (m.replace(".", "/") + ".py")).is_file()]
    assert not missing


def _write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))


def test_the_rules_catch_what_they_forbid(tmp_path):
    _write(
        tmp_path,
        {
            "firmware_sim/__init__.py": "from .ecu import Ecu\n",
            "firmware_sim/ecu.py": """\
            import can
            from pump_dbc import FrameCodec

            def parse():
                import argparse  # inside a function still counts
                from nodekit import cli
                return argparse, cli

            class Ecu:
                def peek(self):
                    from plant_sim.model import Tank
                    return Tank
            """,
            "firmware_sim/__main__.py": "import argparse\nfrom nodekit.cli import OneLineParser\n",
            "plant_sim/__init__.py": "",
            "plant_sim/model.py": "import numpy\n",
            "nodekit/__init__.py": "",
            "nodekit/cli.py": "import argparse\nimport hilbench.errors\n",
            "pump_dbc/__init__.py": "import cantools\n",
            "hilbench/__init__.py": "from .errors import BenchError\n",
            "hilbench/errors.py": "",
            "hilbench/cli.py": "from .commands import COMMANDS\n",
            "hilbench/__main__.py": "from .cli import main\n",
            "hilbench/commands/__init__.py": "from . import run\n",
            "hilbench/commands/run.py": "from ..cli import main\nfrom ..errors import BenchError\n",
            "hilbench/sweep.py": """\
            def default():
                from .commands.run import default_scenario
                return default_scenario
            """,
            "hilbench/sub/__init__.py": "from .. import cli\n",
        },
    )
    imports = walk(tmp_path)
    found = {rule.name: rule.offences(imports) for rule in RULES}
    assert found == {
        RULES[0].name: ["firmware_sim.ecu:11 -> plant_sim.model"],
        RULES[1].name: [],
        RULES[2].name: ["nodekit.cli:2 -> hilbench.errors"],
        RULES[3].name: [],
        RULES[4].name: [
            "hilbench.sub:1 -> hilbench.cli",
            "hilbench.sweep:2 -> hilbench.commands.run",
        ],
        RULES[5].name: ["firmware_sim.ecu:5 -> argparse", "firmware_sim.ecu:6 -> nodekit.cli"],
    }


@pytest.mark.parametrize(
    ("module", "is_package", "level", "target", "absolute"),
    [
        ("hilbench.sweep", False, 1, "commands.run", "hilbench.commands.run"),
        ("hilbench.commands.paper", False, 2, "plot", "hilbench.plot"),
        ("hilbench.commands", True, 1, None, "hilbench.commands"),
        ("hilbench.commands", True, 2, "cli", "hilbench.cli"),
        ("hilbench", True, 1, "errors", "hilbench.errors"),
        ("nodekit.cli", False, 0, "argparse", "argparse"),
    ],
)
def test_relative_imports_resolve_to_absolute_names(module, is_package, level, target, absolute):
    assert resolve(module, is_package, level, target) == absolute


def test_a_relative_import_beyond_the_top_is_refused():
    with pytest.raises(ValueError, match="beyond its top-level package"):
        resolve("hilbench.sweep", False, 2, "x")


def import_cycles(found: list[Import], modules: set[str]) -> list[list[str]]:
    """The groups of modules that import each other, directly or round a loop (imports for
    type checking only and inside functions count: a reader follows them all the same)."""
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for imp in found:
        edges[imp.module] |= {n for n in imp.names if n in modules and n != imp.module}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(modules):
        if v not in index:
            visit(v)
    return groups


def test_no_module_imports_itself_round_a_loop(imports):
    modules = {module_name(ROOT, p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    assert import_cycles(imports, modules) == []


def test_a_loop_is_found(tmp_path):
    _write(
        tmp_path,
        {
            "a/__init__.py": "",
            "a/x.py": "from . import y\n",
            "a/y.py": "def f():\n    from .z import g\n",
            "a/z.py": "import a.x\n",
        },
    )
    found = walk(tmp_path, ("a",))
    modules = {"a", "a.x", "a.y", "a.z"}
    assert import_cycles(found, modules) == [["a.x", "a.y", "a.z"]]
