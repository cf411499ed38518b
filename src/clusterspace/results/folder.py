"""Results folders that never destroy user files.

Every command that writes results (``run``, ``demo``, ``analyze``, ``control``, the pilot
station) writes a *results folder*: it is built in a hidden temporary folder beside its
destination and renamed into place only when complete, and it carries a marker file
(:data:`MARKER`) that says clusterspace made it. An existing destination is replaced only
when it carries that marker and the caller asked to replace it (``--force``); a regular file,
a folder clusterspace did not make, the working directory or one of its parents, the home
directory and ``/`` are refused with a one-line reason. A failed or interrupted write leaves
nothing behind.

Only the standard library is used here: every layer may import this module.

Examples
--------
>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> tmp = prepare_output(root / "res", force=False)
>>> _ = (tmp / "metrics.json").write_text("{}")
>>> commit_output(tmp, root / "res")
>>> sorted(p.name for p in (root / "res").iterdir())
['.clusterspace-results', 'metrics.json']
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["MARKER", "OutputError", "check_output", "commit_output", "discard_output",
           "discard_unfinished", "is_results_folder", "open_live_folder", "prepare_output",
           "results_folder"]

#: The file that marks a folder as one clusterspace wrote (JSON: tool, version, time).
MARKER = ".clusterspace-results"

# Temporary folders made by prepare_output and neither committed nor discarded yet: what a
# forced exit (the command line's interrupt watchdog) removes when clean-up cannot run.
_UNFINISHED: set[Path] = set()


class OutputError(ValueError):
    """A results folder cannot be written where asked; nothing was written or removed."""


def is_results_folder(path: str | os.PathLike) -> bool:
    """True if ``path`` is a folder clusterspace wrote (it holds :data:`MARKER`)."""
    p = Path(path)
    return p.is_dir() and (p / MARKER).is_file()


def _protected(out: Path) -> str | None:
    """Why ``out`` must never be replaced, or None."""
    try:
        real = out.resolve()
    except (OSError, RuntimeError) as exc:
        return f"cannot resolve the path ({exc})"
    if real == Path(real.anchor):
        return "is the file-system root"
    if real == Path.home().resolve():
        return "is your home directory"
    cwd = Path.cwd().resolve()
    if real == cwd or real in cwd.parents:
        return "is the working directory or one of its parents"
    return None


def prepare_output(out: str | os.PathLike, force: bool, *, label: str = "out",
                   tool: str = "clusterspace") -> Path:
    """Check a destination and make the hidden temporary folder to write it in.

    Parameters
    ----------
    out : str or path-like
        The results folder to write.
    force : bool
        Replace an existing results folder (one that carries :data:`MARKER`). Never replaces
        anything else.
    label : str
        How error messages name the destination (``"--out"`` on the command line).
    tool : str
        Written into the marker (which command made the folder).

    Returns
    -------
    Path
        A new, empty temporary folder beside ``out``, holding the marker already. Fill it and
        finish with :func:`commit_output`, or remove it with :func:`discard_output` on failure.

    Raises
    ------
    OutputError
        If ``out`` is a file, a folder clusterspace did not make, a protected folder, a
        results folder without ``force``, or its parent cannot be created.
    """
    out = Path(out)
    where = check_output(out, force, label=label)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    except OSError as exc:
        raise OutputError(f"{where}: cannot create it ({exc.strerror or exc})") from None
    _UNFINISHED.add(tmp)  # from now on a Ctrl-C (or a forced exit) removes it
    try:
        _write_marker(tmp, tool)
    except BaseException as exc:
        discard_output(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{where}: cannot write there ({exc.strerror or exc})") from None
        raise
    return tmp


def discard_output(tmp: str | os.PathLike) -> None:
    """Remove a temporary folder from :func:`prepare_output` that will not be committed.

    A folder already committed, or kept because its destination changed meanwhile (as
    :func:`commit_output`'s error says), is left alone: a failed run's clean-up never
    removes results the user was told are kept.
    """
    tmp = Path(tmp)
    if tmp in _UNFINISHED:
        shutil.rmtree(tmp, ignore_errors=True)
        _UNFINISHED.discard(tmp)


def discard_unfinished() -> None:
    """Remove every temporary folder of this process not yet committed or discarded.

    For a process that must exit at once (a second Ctrl-C, or clean-up that did not finish
    in time): what it was writing is not left behind as a half-written folder.
    """
    for tmp in list(_UNFINISHED):
        discard_output(tmp)


def check_output(out: str | os.PathLike, force: bool, *, label: str = "out") -> str:
    """Refuse a destination a results folder must not replace (see the module's rules).

    Returns how messages name it (``"--out 'res'"``); raises :class:`OutputError` naming
    ``label`` and why, having touched nothing.
    """
    out = Path(out)
    where = f"{label} {str(out)!r}"
    for parent in reversed(out.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{where}: {str(parent)!r} is a file, not a folder")
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise OutputError(f"{where}: is a file, not a results folder; choose another "
                              "folder (nothing was written)")
        why = _protected(out)
        if why is not None:
            raise OutputError(f"{where}: {why}; refusing to write results there")
        if any(out.iterdir()):
            if not is_results_folder(out):
                raise OutputError(f"{where}: is a folder clusterspace did not make and it is "
                                  "not empty; refusing to replace it (choose a new or empty "
                                  "folder)")
            if not force:
                raise OutputError(f"{where}: holds an earlier result; pass --force "
                                  "(force=True) to replace it")
    return where


def open_live_folder(out: str | os.PathLike, *, label: str = "out",
                     tool: str = "clusterspace") -> Path:
    """Create a folder that a live session writes into as it goes (the pilot station's audit
    trail): refused as :func:`prepare_output` refuses (never replacing anything: an existing
    folder must be empty), created with its marker.
    """
    out = Path(out)
    where = check_output(out, force=False, label=label)
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write_marker(out, tool)
    except OSError as exc:
        raise OutputError(f"{where}: cannot create it ({exc.strerror or exc})") from None
    return out


def _write_marker(folder: Path, tool: str) -> None:
    (folder / MARKER).write_text(json.dumps({
        "tool": tool, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "note": "written by clusterspace; `--force` may replace this folder"}) + "\n")


def commit_output(tmp: str | os.PathLike, out: str | os.PathLike) -> None:
    """Rename a finished temporary folder into place, replacing an old result last.

    ``out`` must have passed :func:`prepare_output`: it is missing, an empty folder, or a
    results folder. It is checked again here (a file may have appeared meanwhile).
    """
    tmp, out = Path(tmp), Path(out)
    # mkdtemp makes the folder private (0700): give it the usual permissions of a new folder.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    old = None
    if out.exists() or out.is_symlink():
        if out.is_dir() and not out.is_symlink() and not any(out.iterdir()):
            out.rmdir()
        elif is_results_folder(out) and not out.is_symlink():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            out.rename(old / "x")
        else:
            _UNFINISHED.discard(tmp)  # kept for the user, as the message says
            raise OutputError(f"out {str(out)!r}: changed while the results were written; "
                              f"they are kept in {str(tmp)!r}")
    tmp.rename(out)
    _UNFINISHED.discard(tmp)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def results_folder(out: str | os.PathLike, force: bool, *, label: str = "out",
                   tool: str = "clusterspace") -> Iterator[Path]:
    """Write a results folder atomically: ``with results_folder(out, force) as tmp: ...``.

    The body writes into ``tmp``; on success it becomes ``out``; on any exception (including
    Ctrl-C) it is removed and ``out`` is left as it was.
    """
    tmp = prepare_output(out, force, label=label, tool=tool)
    try:
        yield tmp
    except BaseException:
        discard_output(tmp)
        raise
    commit_output(tmp, out)
