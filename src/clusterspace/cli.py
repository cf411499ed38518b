"""The ``clusterspace`` command line.

Each subcommand lives in the module that owns its job and exposes ``register(subparsers)``,
which adds its parser and sets ``func``; this file only lists them, so the core import stays
light (a module is imported when the command line is built, and heavy libraries load inside
the command functions).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that provide subcommands, in the order they appear in --help.
COMMAND_MODULES = (
    "clusterspace.kinematics.commands",
    "clusterspace.sim.commands",
    "clusterspace.io.ros2.commands",
    "clusterspace.pilot.commands",
    "clusterspace.analysis.commands",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="clusterspace",
        description="Cluster space specification and control of mobile multirobot systems.",
    )
    from clusterspace import __version__

    parser.add_argument("--version", action="version", version=f"clusterspace {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f"clusterspace {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
