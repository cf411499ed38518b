"""Sweeps on a Ray cluster: the local engine's chunks of runs as Ray tasks.

``run_sweep(..., engine="ray", ray_address=...)`` (``clusterspace sweep --engine ray
--ray-address HOST:PORT``) connects to a running Ray cluster and ships each chunk of runs the
local engine would give one of its worker processes, as plain data: the grid point's validated
scenario as its JSON text, the point's index and the chunk's seeds. A Ray task (one CPU each)
runs the local engine's own chunk function on them, which parses the scenario again and runs
the chunk (the batched engine where it supports the point, else one ``simulate`` a run), so a
row is the same numbers whichever machine ran it; rows come back as they finish and the sweep
orders them by point and seed. Every node needs the same clusterspace (and numba) installed as
the machine that starts the sweep: Ray ships the function by its module and name, and nothing
of the driver's objects is pickled.

No cluster is ever started here: without an address (``ray_address`` or ``RAY_ADDRESS``) the
sweep is refused with how to start one. A run that raises is recorded by the local engine's
code on the node; a task that fails as a whole (its worker process died, the node was lost,
clusterspace could not be imported there) is recorded as an error on each of its runs, and the
other tasks go on.
"""

from __future__ import annotations

import ipaddress
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["START_HEAD", "RayAddressError", "cluster_cpus", "connect", "resolve_address",
           "run_on_ray"]

#: How to start a Ray head bound to this machine's loopback only (dashboard off).
START_HEAD = ("ray get-auth-token --generate; RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 ray start "
              "--head --node-ip-address 127.0.0.1 --port 6379 --include-dashboard=false "
              "--disable-usage-stats")

#: Ray reads this when imported: ``0`` keeps a loopback node's address 127.0.0.1 (Linux Ray
#: otherwise swaps 127.0.0.1 for the machine's outward address, and listens there).
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class RayAddressError(ValueError):
    """``--engine ray`` without a cluster to connect to."""


def resolve_address(address: str | None = None) -> str:
    """The Ray cluster's address: ``address``, else ``RAY_ADDRESS``.

    Raises
    ------
    RayAddressError
        Neither names a cluster (a sweep never starts one by itself); the message says how to
        start a head on this machine's loopback.

    Examples
    --------
    >>> resolve_address("127.0.0.1:6379")
    '127.0.0.1:6379'
    """
    addr = (address or os.environ.get("RAY_ADDRESS") or "").strip()
    if not addr:
        raise RayAddressError(
            "--engine ray: no Ray cluster to connect to: give --ray-address HOST:PORT (or set "
            "RAY_ADDRESS). A sweep never starts a cluster by itself. To start one on this "
            f"machine, bound to loopback with the dashboard off: `{START_HEAD}`, then "
            "--ray-address 127.0.0.1:6379")
    return addr


def _is_loopback(address: str) -> bool:
    host = address.removeprefix("ray://").rpartition(":")[0] or address
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def connect(address: str | None = None) -> tuple[str, bool]:
    """Connect this process to the Ray cluster at ``address`` (or ``RAY_ADDRESS``).

    A process already connected (``ray.init`` called by the caller) is used as it is. A
    loopback address keeps this process's own Ray endpoints on loopback too.

    Returns
    -------
    tuple of (str, bool)
        The address, and whether this call connected (the caller then disconnects with
        ``ray.shutdown()``).

    Raises
    ------
    RayAddressError
        No address, ray not installed, or no cluster reachable there.
    """
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return address or os.environ.get("RAY_ADDRESS", "") or "(connected)", False
    addr = resolve_address(address)  # (before importing ray: the error needs no ray)
    loopback = _is_loopback(addr)
    if loopback:
        os.environ.setdefault(_LOOPBACK_ENV, "0")  # (read when ray is imported)
    try:
        import ray
    except ImportError:
        raise RayAddressError("--engine ray needs the ray package: pip install "
                              "'clusterspace[ray]'") from None
    kw: dict[str, Any] = {"_node_ip_address": "127.0.0.1"} if loopback else {}
    try:
        ray.init(address=addr, logging_level="WARNING", log_to_driver=False, **kw)
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [""])[0]
        raise RayAddressError(f"--ray-address {addr}: cannot connect to a Ray cluster there "
                              f"({type(exc).__name__}: {first}). Start one with "
                              f"`{START_HEAD}` (on this machine) or check the address"
                              ) from None
    return addr, True


def cluster_cpus() -> int:
    """The CPUs of the connected cluster (each sweep task takes one)."""
    import ray

    cpus = int(ray.cluster_resources().get("CPU", 0))
    if cpus < 1:
        raise RayAddressError("--engine ray: the Ray cluster has no CPUs to run sweep tasks on")
    return cpus


_REMOTE: dict[Callable[..., Any], Any] = {}


def _remote(chunk: Callable[..., Any]) -> Any:
    """``chunk`` as a Ray remote function (made once). Ray ships it by reference, module and
    name: each node imports its own clusterspace, nothing of this process is pickled."""
    if chunk not in _REMOTE:
        import ray

        # one CPU a task, as one worker process locally; a worker that dies is retried (the
        # same seeds give the same rows), an exception in the task is not
        _REMOTE[chunk] = ray.remote(num_cpus=1, max_retries=2, retry_exceptions=False)(chunk)
    return _REMOTE[chunk]


def _task_error(exc: BaseException) -> str:
    """A failed task's error in the local engine's form, ``Type: message``."""
    cause = getattr(exc, "cause", None)  # (RayTaskError: the exception the task raised)
    if isinstance(cause, BaseException):
        exc = cause
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_on_ray(tasks: Sequence[tuple[Any, list[int]]],
               take: Callable[[list[dict[str, Any]], Any, str], None],
               chunk: Callable[..., tuple[list[dict[str, Any]], str]],
               engine: str = "auto") -> None:
    """Run the sweep's ``tasks`` (grid point, seeds) as Ray tasks of ``chunk`` (the local
    engine's ``(scenario_json, point, seeds, engine) -> (rows, engine used)``, a module-level
    function); ``take`` each chunk's rows as it finishes (a failed task: one row per seed with
    its error).

    On any exception here (Ctrl-C among them) the unfinished tasks are cancelled.
    """
    import ray

    remote = _remote(chunk)
    refs = {remote.remote(p.scenario.model_dump_json(), p.index, [int(s) for s in seeds],
                          engine): k for k, (p, seeds) in enumerate(tasks)}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in ready:
                point, seeds = tasks[refs[ref]]
                try:
                    rows, used = ray.get(ref)
                except Exception as exc:  # the task as a whole: each of its runs says why
                    err = _task_error(exc)
                    rows = [{"point": point.index, "seed": int(s), "error": err}
                            for s in seeds]
                    used = ""  # (which engine would have run them is not known)
                take(rows, point, used)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
