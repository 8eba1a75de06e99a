"""One module per CLI subcommand, each with ``add_subparser(subparsers)`` (cantools' pattern).

The list is explicit (no discovery by directory listing): to add a command, add its name and
one-line help to ``COMMANDS`` and write ``hilbench/commands/NAME.py`` (a hyphen in NAME is
an underscore in the module's name) with
``add_subparser(subparsers)``, whose ``add_parser`` takes ``help=COMMANDS["NAME"]``.

Lazy: ``hilbench --help`` lists the commands from this table alone, and a command's module is
imported only when that command is named (its ``--help`` or its run, ``load``), so
``hilbench --help`` imports no numpy, scipy, matplotlib or cantools (tests/test_startup.py).
Import nothing here but the standard library.

A command's module is imported for its own ``--help`` too: keep what ``add_subparser`` needs
light (argparse types from ``nodekit.oneline``; the settings model, which imports no numerics)
and import the implementation inside ``_main``, as every command does; then ``hilbench NAME
--help`` loads no numpy, scipy, matplotlib, cantools or python-can either (tests/test_startup.py
checks every command).
"""

from importlib import import_module
from types import ModuleType

#: Each command's name and its line in ``hilbench --help``, in that listing's order.
COMMANDS = {
    "paper": "reproduce the paper's Table I through the bench",
    "run": "one step test, in virtual time or --realtime",
    "scenario": "print the effective scenario (a file that reproduces the run), or every setting",
    "sweep": "a grid of settings for a set of controllers, in parallel",
    "margin": "per controller: the largest period, latency and level resolution that still "
    "meet the paper's criteria",
    "tune": "PID gains that meet the criteria on this scenario's timing, verified on the bench",
    "gateway": "the wire model in real time, between two buses",
    "dbc": "write a variant DBC (new resolutions) derived from the bench's",
    "metrics": "step metrics, the paper's verdict and traffic from any CAN log",
    "dump": "every frame of a CAN log, decoded, one line each",
    "replay": "replay a log's ECU inputs into the ECU and diff its output",
    "diff": "compare two logs signal by signal",
    "monitor": "a live terminal view of a bus: level, ECU state, E2E, bus load, step figures",
    "report": "a paper run as one HTML page: Table I and Figs. 4-9 beside the bench's",
    "fault-matrix": "the paper's controllers under every fault: what the ECU did, against "
    "its deadlines",
}


def load(name: str) -> ModuleType:
    """The module of command ``name`` (``add_subparser``, ``_main``), imported now; a
    command named with a hyphen (``fault-matrix``) is the module with an underscore."""
    return import_module(f".{name.replace('-', '_')}", __name__)


__all__ = ["COMMANDS", "load"]
