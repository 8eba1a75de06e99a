"""Security: nothing the bench starts listens beyond loopback; no shell anywhere.

The source is scanned with ``ast`` (not grep, so comments and docstrings do not count and
an aliased call does): the packages, the tools (``tools/vm-run`` is Python without a
suffix) and the tests themselves, since the tests start servers too. Each check is also
run on a small bad example, so a scanner that finds nothing cannot pass by accident.
"""

from __future__ import annotations

import ast
import socket
from pathlib import Path

import pytest

from conftest import ROOT, remote_bus

PACKAGES = ("hilbench", "firmware_sim", "plant_sim", "nodekit", "pump_dbc")
#: The functions that run a command; the shell forms run a string through ``/bin/sh``.
SUBPROCESS = {"run", "Popen", "call", "check_call", "check_output"}
ALWAYS_SHELL = {
    ("os", "system"),
    ("os", "popen"),
    ("subprocess", "getoutput"),
    ("subprocess", "getstatusoutput"),
    ("asyncio", "create_subprocess_shell"),
}
LOOPBACK = {"127.0.0.1", "localhost", "::1"}


def _python_files() -> list[Path]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    # The tests (they start servers too), but not this file: its examples are the patterns.
    files += [p for p in sorted((ROOT / "tests").glob("*.py")) if p.name != Path(__file__).name]
    files += sorted((ROOT / "tools").glob("*.py"))
    files += [
        p
        for p in (ROOT / "tools").iterdir()
        if p.is_file()
        and p.suffix == ""
        and p.read_text(errors="replace").startswith("#!/usr/bin/env python")
    ]
    return files


def _dotted(node: ast.AST) -> tuple[str, ...]:
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return tuple(reversed(parts))


def _is_string_command(node: ast.AST) -> bool:
    """A command given as one string (a literal, an f-string, ``+``/``%`` or ``.format``
    on strings): what a shell would split, and where user input would be interpolated."""
    if isinstance(node, ast.Constant):
        return isinstance(node.value, str)
    if isinstance(node, ast.JoinedStr):
        return True
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Mod)):
        return _is_string_command(node.left) or _is_string_command(node.right)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
        return node.func.attr in {"format", "join"} and _is_string_command(node.func.value)
    return False


def shell_uses(source: str) -> list[str]:
    """Every call in ``source`` that goes through a shell or runs a string command."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        where = f"line {node.lineno}: {'.'.join(name)}"
        if name[-2:] in ALWAYS_SHELL or name == ("system",):
            found.append(f"{where} (a shell by design)")
        elif name and name[-1] in SUBPROCESS and (len(name) == 1 or name[-2] == "subprocess"):
            for kw in node.keywords:
                if kw.arg == "shell" and not (
                    isinstance(kw.value, ast.Constant) and kw.value.value is False
                ):
                    found.append(f"{where} with shell={ast.unparse(kw.value)}")
            command = (
                node.args[0]
                if node.args
                else next((kw.value for kw in node.keywords if kw.arg == "args"), None)
            )
            if command is not None and _is_string_command(command):
                found.append(f"{where} with a string command")
    return found


def listeners(source: str) -> list[str]:
    """Every python-can-remote server started, and every socket bound or served, on an
    address that is not loopback (or on none: can_remote's default is 0.0.0.0)."""
    found = []
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.List):
            items = [e.value if isinstance(e, ast.Constant) else None for e in node.elts]
            if "can_remote" in items:
                host = items[items.index("-H") + 1] if "-H" in items[:-1] else None
                if host not in LOOPBACK:
                    found.append(f"line {node.lineno}: can_remote on host {host!r}")
        if isinstance(node, ast.Constant) and node.value in ("0.0.0.0", "::"):
            found.append(f"line {node.lineno}: the any-address {node.value!r}")
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "bind"
            and node.args
            and isinstance(node.args[0], ast.Tuple)
        ):
            host = node.args[0].elts[0]
            if not (isinstance(host, ast.Constant) and host.value in LOOPBACK):
                found.append(f"line {node.lineno}: bind on {ast.unparse(host)}")
    return found


def test_the_scanners_find_what_they_look_for():
    bad_shell = """
import os, subprocess
from subprocess import run
subprocess.run("ls " + path, shell=True)
subprocess.Popen(f"candump {iface}")
run(["ls"], shell=user_flag)
os.system("ls")
subprocess.check_output("ls {}".format(x))
"""
    assert len(shell_uses(bad_shell)) == 6
    assert (
        shell_uses("import subprocess\nsubprocess.run([sys.executable, '-m', 'x'], shell=False)\n")
        == []
    )
    bad_listen = """
subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual"])
subprocess.Popen([sys.executable, "-m", "can_remote", "-H", "0.0.0.0"])
s.bind(("", 0))
"""
    assert len(listeners(bad_listen)) == 4  # no -H, -H 0.0.0.0 (and its literal), bind on ""
    assert listeners('Popen(["can_remote", "-H", "127.0.0.1"]); s.bind(("127.0.0.1", 0))') == []


@pytest.mark.parametrize("path", _python_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_shell_and_no_listener_beyond_loopback(path):
    source = path.read_text()
    assert shell_uses(source) == [], path
    assert listeners(source) == [], path


def test_the_scan_covers_the_packages_tools_and_the_servers_started():
    names = {str(p.relative_to(ROOT)) for p in _python_files()}
    assert {"hilbench/realtime.py", "tools/timing.py", "tools/vm-run", "tests/conftest.py"} <= names
    sources = "".join((ROOT / n).read_text() for n in names)
    assert sources.count('"can_remote"') >= 2  # conftest's and tools/timing.py's servers


def _listening_tcp() -> dict[int, set[str]]:
    """Port -> local addresses of the listening TCP sockets of this host (Linux /proc)."""
    ports: dict[int, set[str]] = {}
    for name, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if fields[3] != "0A":  # LISTEN
                continue
            address, port = fields[1].split(":")
            raw = bytes.fromhex(address)
            # /proc prints each 32-bit word in host (little-endian) order.
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            ports.setdefault(int(port, 16), set()).add(socket.inet_ntop(family, raw))
    return ports


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_the_remote_server_the_bench_starts_listens_on_loopback_only():
    with remote_bus("security-test") as spec:
        port = int(spec.rsplit(":", 1)[1].strip("/"))
        addresses = _listening_tcp().get(port)
    assert addresses == {"127.0.0.1"}, addresses
