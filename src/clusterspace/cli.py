"""The ``clusterspace`` command line.

Each subcommand lives in a module of :mod:`clusterspace.commands` that exposes
``register(subparsers)``, which adds its parser and sets ``func``; this file only lists them,
so the core import stays light (a module is imported when the command line is built, and
heavy libraries load inside the command functions).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

# Modules that provide subcommands, in the order they appear in --help.
COMMAND_MODULES = (
    "clusterspace.commands.kinematics",
    "clusterspace.commands.sim",
    "clusterspace.commands.ros2",
    "clusterspace.commands.pilot",
    "clusterspace.commands.analysis",
)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``clusterspace run: error: argument --seed: ...``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = _Parser(
        prog="clusterspace",
        description="Cluster space specification and control of mobile multirobot systems.",
    )
    from clusterspace import __version__

    parser.add_argument("--version", action="version", version=f"clusterspace {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error (for bug reports)")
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
    except Exception as exc:
        if not _interrupted(exc):
            if not isinstance(exc, ValueError | OSError):
                raise
            return _user_error(args, exc)
        # Ctrl-C during a library's own clean-up (numba interrupted while compiling raises
        # its own error on the way out) is still an interruption.
        print("interrupted", file=sys.stderr)
        return 130


def _interrupted(exc: BaseException) -> bool:
    """True when a KeyboardInterrupt is among ``exc``'s causes or contexts."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def _user_error(args: argparse.Namespace, exc: ValueError | OSError) -> int:
    """One line naming what is wrong (bad values, files that cannot be read or written);
    ``--debug`` shows where."""
    if args.debug:
        traceback.print_exception(exc)
    if isinstance(exc, OSError) and not isinstance(exc, ValueError):
        what = f"{exc.filename!r}: " if exc.filename else ""
        msg = f"{what}{exc.strerror or exc}"
    else:
        msg = str(exc).replace("\n", " ")
    print(f"clusterspace {args.command}: error: {msg}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
