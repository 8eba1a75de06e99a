"""``OneLineParser`` and the argparse types: the standard library only, so a command line
builds its parser (and prints ``--help``) before python-can, cantools or numpy are imported.
``nodekit.cli`` exports them too."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

__all__ = ["OneLineParser", "parse_number", "positive_int", "positive_seconds"]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (naming the option) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


# argparse types, one set for the node processes and the harness's command line alike:
# argparse puts the option's name in front of the message, so each says only what is wrong.


def parse_number(
    text: str, convert: Callable[[str], Any], what: str, ok: Callable[[Any], bool], need: str
) -> Any:
    """``convert(text)`` if it is finite and ``ok``; else ``ArgumentTypeError``: "expected
    WHAT" (not a number) or "must be NEED" (out of range)."""
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {need}, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    return parse_number(
        text, float, "a number of seconds", lambda v: v > 0, "a positive number of seconds"
    )


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    return parse_number(text, int, "a whole number", lambda v: v >= 1, "at least 1")
