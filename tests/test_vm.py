"""The vcan tests (marker ``vcan``) inside ``tools/vm-run``, on machines whose kernel has no
CAN: a QEMU VM with Debian's own kernel, vcan0 and vcan1 up, can-utils installed, this
checkout mounted. Skipped where QEMU is not installed, except in CI (``CI=true``), where
it must run. ``make test-vcan`` runs it (marker ``vm``)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest

from conftest import HAVE_VCAN, IN_VM, ROOT

#: The modules that hold vcan tests: only these are collected inside the VM, whose
#: emulated CPU makes every import slow. ``test_every_vcan_module_is_listed`` keeps it whole.
VCAN_MODULES = (
    "tests/test_back2back.py",
    "tests/test_attack.py",
    "tests/test_external_ecu.py",
    "tests/test_monitor.py",
)


def test_every_vcan_module_is_listed():
    """A module that marks a test ``vcan`` but is missing here would never run anywhere."""
    marked = {
        f"tests/{p.name}"
        for p in (ROOT / "tests").glob("test_*.py")
        if re.search(r"\bmark\.vcan\b", p.read_text(encoding="utf-8"))
    }
    assert marked <= set(VCAN_MODULES), sorted(marked - set(VCAN_MODULES))
    # The fixture in conftest marks its vcan parameter: a module that uses it is listed.
    users = {
        f"tests/{p.name}"
        for p in (ROOT / "tests").glob("test_*.py")
        if re.search(r"\bshared_bus\b", p.read_text(encoding="utf-8"))
    }
    assert users <= set(VCAN_MODULES), sorted(users - set(VCAN_MODULES))


@pytest.mark.vm
@pytest.mark.skipif(HAVE_VCAN or IN_VM, reason="vcan0 is here: the vcan tests run directly")
def test_vcan_tests_inside_the_vm():
    vm_run = ROOT / "tools" / "vm-run"
    if shutil.which("qemu-system-x86_64") is None:
        if os.environ.get("CI") == "true":
            pytest.fail(
                "CI: qemu-system-x86_64 is missing, so the vcan tests cannot run "
                "(.ci/run installs it)"
            )
        pytest.skip(
            "no vcan0 and no qemu-system-x86_64: install it to run the vcan tests "
            "inside tools/vm-run (see the README)"
        )
    cmd = [
        str(vm_run),
        "--vcan",
        "2",  # vcan0 and vcan1: the plant's bus and the ECU's, a gateway between
        "--timeout",
        "1500",
        "--cwd",
        str(ROOT),
        "--",
        sys.executable,
        "-m",
        "pytest",
        "-p",
        "no:cacheprovider",
        "-m",
        "vcan",
        "-v",
        *VCAN_MODULES,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=False)
    report = proc.stdout[-8000:] + proc.stderr[-3000:]
    print(report)  # shown with -s, and in the failure report below
    assert proc.returncode == 0, report
    assert " passed" in proc.stdout and " skipped" not in proc.stdout.splitlines()[-1], report
    # Every listed module ran something.
    for module in VCAN_MODULES:
        assert f"{module}::test_" in proc.stdout, (module, report)
