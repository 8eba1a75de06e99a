"""hilbench's one exception tree (python-can's ``CanError`` tree is the model).

Anything a user can get wrong (a DBC path, an option, a log) raises a ``BenchError``
subclass whose message names the culprit in one line; the CLI prints it and exits with
status 2. Wrong arguments from code that calls the library get plain ``ValueError`` or
``TypeError``, as in the standard library.
"""

from __future__ import annotations

__all__ = [
    "BenchError",
    "BusBusyError",
    "BusOpenError",
    "ConfigError",
    "DbcError",
    "LogError",
    "NodeStalledError",
    "OutputError",
    "RuntimeFault",
]


class BenchError(Exception):
    """Root of hilbench's errors: something the user can fix, said in one line.
    ``exit_status``: the command line's exit status for it."""

    exit_status = 2


class ConfigError(BenchError):
    """A bad option or setting (names the option and what is wrong)."""


class DbcError(BenchError):
    """A DBC file that is missing, malformed, or lacks what the bench needs (names the file)."""


class LogError(BenchError):
    """A CAN log that cannot be read, or holds nothing the command needs (names the file)."""


class OutputError(BenchError):
    """An output that cannot be written: a full disk, a read-only folder, no permission, a
    folder another hilbench writes to, a symbolic link inside the output folder, or a path
    that is one of the command's inputs (names the file)."""


class BusOpenError(BenchError):
    """A bus that cannot be opened (names the interface and why)."""


class BusBusyError(BusOpenError):
    """A real-time run's bus already carries another bench's frames (names the bus)."""


class NodeStalledError(BenchError):
    """A node process stopped stepping during a run (frozen, overloaded): names the node
    and when. Not bad input: the run failed, exit status 3."""

    exit_status = 3


class RuntimeFault(BenchError):
    """A node broke the runtime's contract (for example, did not advance its deadline)."""
