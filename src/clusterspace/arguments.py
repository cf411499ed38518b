"""Value types of the subcommands' arguments (argparse ``type=``), shared by every command.

They live below every layer so that a subcommand module never imports the command line that
lists it.
"""

from __future__ import annotations

import argparse

__all__ = ["port", "seed"]


def seed(text: str) -> int:
    """argparse type of a random seed: an integer in 0 .. 2**32 - 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"expected a seed in 0 .. 2**32 - 1, got {value}")
    return value


def port(text: str) -> int:
    """argparse type of a TCP port: an integer in 0 .. 65535 (0 picks a free one)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer port, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port in 0..65535, got {value}")
    return value
