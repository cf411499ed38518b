"""Children that take Ctrl-C as they would in a terminal.

A shell without job control starts background commands with SIGINT ignored, and children
inherit that; a test that interrupts a child with SIGINT must first give it the default.
"""

from __future__ import annotations

import signal


def sigint_default() -> None:
    """``preexec_fn`` for ``subprocess.Popen``: SIGINT back to its default disposition."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
