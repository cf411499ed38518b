"""Per-robot watchdog over the age of each robot's last accepted state.

States:

``waiting``
    Not every robot has reported yet (start-up). Commands are zero.
``ok``
    Every robot's last accepted state is younger than ``timeout``. Commands pass.
``tripped``
    Some robot went silent (its state is older than ``timeout``). Commands are zero for
    *every* robot; the watchdog names the silent ones. It stays tripped when they come back
    until the operator calls :meth:`Watchdog.release` (or ``auto_resume`` is set), and only
    if every robot is fresh at that moment.

The watchdog only decides; the plant applies the decision to what goes on the wire.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Watchdog", "WatchdogEvent"]


@dataclass(frozen=True)
class WatchdogEvent:
    """Something the operator must know: a robot went silent or came back, or a resume."""

    t: float
    kind: str
    """``"silent"``, ``"back"``, ``"tripped"``, ``"resumed"``, ``"all-present"``."""
    robots: tuple[int, ...] = ()
    message: str = ""

    def __str__(self) -> str:
        return f"t={self.t:.3f}s watchdog {self.kind}: {self.message}"


@dataclass
class Watchdog:
    """Parameters
    ----------
    n : int
        Number of robots.
    timeout : float
        Age (s) beyond which a robot is silent (default 0.5 s).
    auto_resume : bool
        Resume by itself once every robot is back.
    names : sequence of str, optional
        Robot names for messages (e.g. their namespaces).
    """

    n: int
    timeout: float = 0.5
    auto_resume: bool = False
    names: tuple[str, ...] = ()
    state: str = "waiting"
    events: list[WatchdogEvent] = field(default_factory=list)
    _last: np.ndarray = field(init=False, repr=False)
    _silent: set[int] = field(default_factory=set, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n: expected at least one robot, got {self.n}")
        if not self.timeout > 0:
            raise ValueError(f"timeout: expected a positive number of seconds, got {self.timeout}")
        if not self.names:
            self.names = tuple(f"robot {i}" for i in range(self.n))
        self._last = np.full(self.n, -np.inf)

    def feed(self, robot: int, t: float) -> None:
        """Robot ``robot`` delivered an accepted state at time ``t``."""
        self._last[robot] = max(self._last[robot], t)

    def shift(self, dt: float) -> None:
        """Shift every stored time by ``dt`` (when the clock's origin moves)."""
        self._last = self._last + dt

    def ages(self, t: float) -> np.ndarray:
        """Seconds since each robot's last accepted state (inf if never)."""
        return t - self._last

    def silent(self, t: float) -> tuple[int, ...]:
        """Robots whose state is older than the timeout at ``t``."""
        return tuple(int(i) for i in np.flatnonzero(self.ages(t) > self.timeout))

    @property
    def commands_allowed(self) -> bool:
        """Whether non-zero commands may go out (state ``ok``)."""
        return self.state == "ok"

    def _emit(self, t: float, kind: str, robots: tuple[int, ...], message: str) -> WatchdogEvent:
        ev = WatchdogEvent(t, kind, robots, message)
        self.events.append(ev)
        return ev

    def _named(self, robots) -> str:
        return ", ".join(self.names[i] for i in robots)

    def update(self, t: float) -> list[WatchdogEvent]:
        """Advance the state machine to time ``t``; returns the new events."""
        before = len(self.events)
        silent = set(self.silent(t))
        if self.state == "waiting":
            if not silent:
                self.state = "ok"
                self._emit(t, "all-present", (), "every robot reports; commands enabled")
            return self.events[before:]
        went = sorted(silent - self._silent)
        back = sorted(self._silent - silent)
        self._silent = silent
        if went:
            self._emit(t, "silent", tuple(went),
                       f"{self._named(went)} silent for more than {self.timeout:g} s")
        if back:
            self._emit(t, "back", tuple(back), f"{self._named(back)} reporting again")
        if self.state == "ok" and silent:
            self.state = "tripped"
            self._emit(t, "tripped", tuple(sorted(silent)),
                       f"zero velocity to every robot; silent: {self._named(sorted(silent))}")
        elif self.state == "tripped" and not silent and self.auto_resume:
            self.state = "ok"
            self._emit(t, "resumed", (), "every robot back; resumed automatically")
        return self.events[before:]

    def release(self, t: float) -> bool:
        """The operator allows resuming; effective only if every robot is fresh at ``t``."""
        if self.state != "tripped":
            return self.state == "ok"
        silent = self.silent(t)
        if silent:
            return False
        self._silent = set()
        self.state = "ok"
        self._emit(t, "resumed", (), "every robot back; resumed by the operator")
        return True
