"""Shared helpers for the pilot-station tests: a live server in a thread, a real Chromium."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
SCENARIO = "paper-fig7"
#: The simulated cluster runs this many times faster than real time in the tests (the
#: heartbeat timeout and the e-stop are wall-clock and unaffected).
SPEED = 4.0


def open_live(scenario: str = SCENARIO):
    """The scenario as a live session on the simulated plant."""
    from clusterspace.pilot.live import live_session
    from clusterspace.sim import build_session

    return live_session(build_session(scenario))


@contextmanager
def running_server(scenario: str = SCENARIO, live: Any = None, **kwargs: Any) -> Iterator[Any]:
    """A :class:`PilotServer` on port 0 in a daemon thread, stopped afterwards."""
    from clusterspace.pilot.server import PilotServer

    kwargs.setdefault("speed", SPEED)
    server = PilotServer(live if live is not None else open_live(scenario), port=0, **kwargs)
    server.start_in_thread()
    try:
        yield server
    finally:
        server.stop_thread()


def wait_until(pred: Callable[[], Any], timeout: float = 10.0, interval: float = 0.02,
               what: str = "condition") -> Any:
    """Poll ``pred`` until it returns something truthy; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def samples(server: Any) -> list[Any]:
    """A consistent copy of the station's tick samples (taken on the server's thread)."""
    return server.call(lambda: list(server.station.samples))


def events(server: Any) -> list[tuple[float, str]]:
    """The station's audit trail as ``(monotonic time, label)``: ``"hold: e-stop"``, ..."""

    def label(ev: dict[str, Any]) -> str:
        detail = ev.get("reason", ev.get("mode"))
        return ev["kind"] if detail is None else f"{ev['kind']}: {detail}"

    return [(ev["mono"], label(ev)) for ev in server.call(lambda: list(server.station.events))]


def settled(server: Any, names: list[str], which: str = "C_des", ticks: int = 3,
            timeout: float = 10.0) -> list[float]:
    """Cluster variables read from one tick sample, once they have stopped changing.

    A key released in the page still has its last commands in flight: waiting until the last
    ``ticks`` samples agree, and reading every variable from the same sample, makes the
    readings one consistent state.
    """
    idx = [server.station.cluster.index(n) for n in names]

    def still() -> list[float] | None:
        last = samples(server)[-ticks:]
        rows = [[float(getattr(s, which)[i]) for i in idx] for s in last]
        return rows[-1] if len(rows) == ticks and all(r == rows[-1] for r in rows) else None

    return wait_until(still, timeout=timeout, what=f"{names} settling")


def var(server: Any, name: str, which: str = "C_true") -> float:
    """The latest value of one cluster variable (true state by default)."""
    s = samples(server)[-1]
    vec = getattr(s, which)
    if vec is None:
        vec = s.C_hat
    return float(vec[server.station.cluster.index(name)])
