"""The ``clusterspace`` command line.

Each subcommand lives in a module of :mod:`clusterspace.commands` that exposes
``register(subparsers)``, which adds its parser and sets ``func``; this file only lists them,
so the core import stays light (a module is imported when the command line is built, and
heavy libraries load inside the command functions).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import socket
import sys
import threading
import traceback
from collections.abc import Iterator

# Modules that provide subcommands, in the order they appear in --help.
COMMAND_MODULES = (
    "clusterspace.commands.kinematics",
    "clusterspace.commands.sim",
    "clusterspace.commands.ros2",
    "clusterspace.commands.pilot",
    "clusterspace.commands.voice",
    "clusterspace.commands.listen",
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
    with interrupt_watchdog() as interrupt:
        try:
            return int(args.func(args) or 0)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
        except Exception as exc:
            if interrupt.is_set() or _interrupted(exc):
                # Ctrl-C during a library's own work (numba interrupted while compiling
                # fails later with an error of its own) is still an interruption.
                print("interrupted", file=sys.stderr)
                return 130
            if not isinstance(exc, ValueError | OSError):
                raise
            return _user_error(args, exc)


#: Seconds a command has, after the first Ctrl-C, to clean up and exit before it is ended.
INTERRUPT_GRACE = 10.0


@contextlib.contextmanager
def interrupt_watchdog(grace: float = INTERRUPT_GRACE) -> Iterator[threading.Event]:
    """Bound the time from Ctrl-C to the end of the command.

    Python acts on Ctrl-C only between the main thread's bytecodes, so an interrupt that lands
    in a long compiled call (numba compiling a kernel for tens of seconds on a first run, a
    compiled loop) waits until it returns, and a library interrupted half-way may fail to
    unwind. Here a watcher thread also sees the signal at once (``signal.set_wakeup_fd``).
    If the command has not ended ``grace`` seconds after the first Ctrl-C, or at a second
    one, the watcher removes the results folders still being written
    (:func:`clusterspace.results.folder.discard_unfinished`), prints ``interrupted`` and ends
    the process with exit code 130. A command that installs its own SIGINT handler (the
    ROS 2 nodes stop their robots first) is left to it. The watcher needs the GIL, which
    numba's compiler releases often (gaps under 0.4 s measured over a first run's compile);
    compiled kernels that hold it run for milliseconds a call.

    Parameters
    ----------
    grace : float
        Seconds from the first Ctrl-C to the forced exit.

    Yields
    ------
    threading.Event
        Set once a Ctrl-C was seen (before the KeyboardInterrupt it raises).
    """
    seen = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield seen  # signals reach only the main thread: nothing to watch
        return
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield seen  # Ctrl-C ignored or handled by the embedding program: leave it so
        return

    def on_sigint(signum: int, frame: object) -> None:
        seen.set()
        raise KeyboardInterrupt

    receive, send = socket.socketpair()
    send.setblocking(False)
    previous = signal.set_wakeup_fd(send.fileno(), warn_on_full_buffer=False)
    signal.signal(signal.SIGINT, on_sigint)
    finished = threading.Event()

    def watch() -> None:
        interrupts = 0
        while True:
            try:
                data = receive.recv(64)
            except TimeoutError:
                break  # the grace time ran out
            except OSError:
                return
            if not data or finished.is_set():
                return
            if signal.getsignal(signal.SIGINT) is not on_sigint:
                continue  # the command handles Ctrl-C itself
            interrupts += data.count(signal.SIGINT)
            if interrupts:
                if interrupts > 1:
                    break
                receive.settimeout(grace)
        if finished.is_set():
            return
        from clusterspace.results.folder import discard_unfinished

        discard_unfinished()
        os.write(2, f"interrupted (not ended {grace:g} s after Ctrl-C: stopped)\n".encode())
        os._exit(130)

    watcher = threading.Thread(target=watch, name="clusterspace-interrupt", daemon=True)
    watcher.start()
    try:
        yield seen
    finally:
        finished.set()
        if signal.getsignal(signal.SIGINT) is on_sigint:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.set_wakeup_fd(previous)
        send.close()  # the watcher's recv returns b"" and it ends
        watcher.join(timeout=5)
        receive.close()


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
