"""argparse value types and the entry-point runner shared by ``swarm-agent`` and ``swarm-gcs``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def positive_int(text: str) -> int:
    """A whole number >= 1 (counts, sizes, repetitions)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """A whole number >= 0 (seeds)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` and call the chosen subcommand's ``func(args) -> exit code``.

    SIGINT (KeyboardInterrupt) ends the command cleanly with exit code 130 and one line on
    stderr instead of a traceback.
    """
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return 130
    return code
