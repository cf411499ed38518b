"""The pilot station's state machine: modes, safety interlocks, and one servo tick.

No I/O and no control math here: the station turns the page's messages into a desired-motion
source and holds for the live session (:mod:`clusterspace.pilot.live`), steps the session once
per servo tick, and describes each tick for the page. Everything runs on one thread (the
server's event loop), so nothing here locks.

Safety, evaluated on every message and before every tick (first matching reason wins):

1. ``e-stop``: latched by the e-stop button or key; only ``reset`` clears it.
2. ``no pilot``: no page has taken control yet, or the controlling page disconnected (closed);
   cleared when a page sends a control message.
3. ``pilot heartbeat lost``: the controlling page sent nothing for ``heartbeat_timeout``
   (500 ms); cleared when it is heard again.
4. ``page hidden``: the controlling page reported ``visibilitychange``/``pagehide``.
5. in pilot mode only: ``gamepad disconnected`` (the gamepad in use went away) and
   ``deadman released`` (deadman not held, or no fresh pilot input within
   ``heartbeat_timeout``). After any stop other than a released deadman, piloting resumes
   only on a fresh deadman press (released, then pressed again), never because a button
   happened to be still held.

While any of these holds, the session commands zero robot velocities (``Session.hold``); the
piloted velocity is zeroed and a running trajectory is paused (it resumes only when asked).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from clusterspace.base import SingularConfigurationError
from clusterspace.pilot.live import LiveSession, shape_edges
from clusterspace.pilot.motion import (
    PausableMotion,
    PilotedMotion,
    PilotLimits,
    Setpoint,
    check_setpoint,
)
from clusterspace.pilot.protocol import (
    EStop,
    Gamepad,
    Heartbeat,
    Mode,
    Pilot,
    Reset,
    Trajectory,
    Visibility,
)
from clusterspace.pilot.protocol import Setpoint as SetpointMsg

__all__ = ["HEARTBEAT_TIMEOUT", "PilotStation", "TickSample"]

log = logging.getLogger("clusterspace.pilot")

#: Seconds without a message from the controlling page before the robots are stopped.
HEARTBEAT_TIMEOUT = 0.5


@dataclass(frozen=True)
class TickSample:
    """What the station recorded of one servo tick (kept for tests and the link display)."""

    wall: float  # monotonic wall-clock time the tick was stepped
    t: float  # session time
    held: bool
    reason: str
    mode: str
    dR_cmd: np.ndarray
    commands: np.ndarray | None  # what went to the robots ((v, omega) per diff-drive robot)
    R_true: np.ndarray | None
    C_true: np.ndarray | None
    C_hat: np.ndarray | None
    C_des: np.ndarray


def _vec(x: Any) -> list[float] | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=float).ravel()
    return [float(v) if math.isfinite(v) else None for v in a]  # type: ignore[misc]


class PilotStation:
    """Modes, safety and ticking for one live session.

    Parameters
    ----------
    live : LiveSession
        The session to drive.
    limits : PilotLimits
        Rate and acceleration limits on piloted commands, setpoint bounds.
    heartbeat_timeout : float
        Seconds of silence from the controlling page before the robots are stopped.
    clock : callable
        Monotonic wall clock, seconds.
    history : int
        How many tick samples to keep.
    """

    def __init__(self, live: LiveSession, *, limits: PilotLimits | None = None,
                 heartbeat_timeout: float = HEARTBEAT_TIMEOUT,
                 clock: Callable[[], float] = time.monotonic, history: int = 4000):
        self.live = live
        self.cluster = live.cluster
        self.limits = limits or PilotLimits()
        self.heartbeat_timeout = float(heartbeat_timeout)
        self.clock = clock
        self.samples: deque[TickSample] = deque(maxlen=history)
        #: The audit trail: one dict per event (see :meth:`record_event`), newest last.
        self.events: deque[dict[str, Any]] = deque(maxlen=2000)
        #: Called with each event dict as it happens (the server writes them to its logs).
        self.event_sinks: list[Callable[[dict[str, Any]], None]] = []
        self.t = 0.0  # session time of the last tick
        self.ticks = 0
        self.estop = False
        self.controller: int | None = None  # client id of the page in control
        self._last_heard: float = -math.inf
        self._visible = True
        self._gamepad_lost = False
        self._deadman = False
        self._armed = False  # the deadman was seen released since the last safety stop
        self._last_pilot: float = -math.inf
        self._held_reason: str | None = None
        self._tick_walls: deque[float] = deque(maxlen=50)
        self._last_record: Any = None
        self._trajectory = PausableMotion(live.trajectory, 0.0)
        self._trajectory.pause(0.0)  # nothing moves until the operator asks
        self._pilot: PilotedMotion | None = None
        self.mode = "trajectory"
        self._C_des = np.asarray(live.trajectory(0.0)[0], dtype=float)
        self.live.session.desired = self._trajectory
        self._apply_safety()

    @property
    def last_heard(self) -> float:
        """Wall-clock time the controlling page was last heard from (monotonic seconds)."""
        return self._last_heard

    # ------------------------------------------------------------------ safety
    def hold_reason(self, now: float | None = None) -> str | None:
        """Why the robots must be stopped now, or None."""
        now = self.clock() if now is None else now
        if self.estop:
            return "e-stop"
        if self.controller is None:
            return "no pilot"
        if now - self._last_heard > self.heartbeat_timeout:
            return "pilot heartbeat lost"
        if not self._visible:
            return "page hidden"
        if self.mode == "pilot":
            if self._gamepad_lost:
                return "gamepad disconnected"
            if not self._deadman or now - self._last_pilot > self.heartbeat_timeout:
                return "deadman released"
        return None

    def _apply_safety(self, now: float | None = None) -> None:
        reason = self.hold_reason(now)
        if reason == self._held_reason:
            return
        session = self.live.session
        if reason is None:
            session.release()
            self.record_event("release")
        else:
            # A session keeps the first reason of a hold: release first so the page is told
            # the current one. Both happen between ticks, so no tick runs unheld.
            session.release()
            session.hold(reason)
            self.record_event("hold", reason=reason)
            if reason != "deadman released":
                # After any other stop, piloting resumes only on a fresh deadman press.
                self._armed = False
                self._deadman = False
            if self._pilot is not None:
                self._pilot.stop()
            self._trajectory.pause(self._now())
        self._held_reason = reason

    def _now(self) -> float:
        """Session time of the next tick (the time the next desired motion is read at)."""
        return float(getattr(self.live.session, "t", self.t))

    def record_event(self, kind: str, **fields: Any) -> None:
        """Append one event to the audit trail and hand it to every sink.

        Parameters
        ----------
        kind : str
            What happened: ``"connect"``, ``"disconnect"``, ``"hold"``, ``"release"``,
            ``"mode"``, ``"setpoint"``, ``"estop"``, ``"reset"``, ``"takeover"``,
            ``"refused"``, ...
        **fields
            JSON-serialisable details (``client``, ``reason``, ...).

        Each event carries ``wall`` (Unix time, s), ``mono`` (the station's monotonic clock,
        s), ``t`` (session time of the last tick, s) and ``kind``. A sink that raises is
        logged and skipped: the audit trail never stops the station.
        """
        ev: dict[str, Any] = {"wall": time.time(), "mono": self.clock(), "t": self.t,
                              "kind": kind, **fields}
        self.events.append(ev)
        for sink in list(self.event_sinks):
            try:
                sink(ev)
            except Exception:
                log.exception("pilot event sink failed")

    # ------------------------------------------------------------------ clients
    def connect(self, client: int) -> None:
        """A page connected: it takes control (one operator at a time)."""
        self.controller = client
        self._last_heard = self.clock()
        self._visible = True
        self._deadman = False
        self._gamepad_lost = False
        self._apply_safety()

    def disconnect(self, client: int) -> None:
        """A page went away; if it was in control, the robots stop at once."""
        if client == self.controller:
            self.controller = None
            self._deadman = False
            self._apply_safety()

    def handle(self, client: int, msg: Any) -> dict[str, Any] | None:
        """Apply one validated message; return the reply, if any.

        Raises
        ------
        ValueError
            If the message is well formed but cannot be applied (an unknown variable, a
            setpoint out of range or singular, trajectory actions outside trajectory mode);
            nothing has changed then.
        """
        now = self.clock()
        reply: dict[str, Any] | None = None
        if isinstance(msg, Heartbeat | Visibility):
            if client == self.controller:
                self._last_heard = now
                self._visible = msg.visible
            if isinstance(msg, Heartbeat):
                reply = {"type": "pong", "seq": msg.seq, "t": msg.t, "server_t": self.t}
            self._apply_safety(now)
            return reply
        # A control message; one that cannot be applied raises before anything changed.
        if isinstance(msg, Pilot):
            if self.mode != "pilot":
                return None  # sent before the page saw a mode change: stale, ignored
            self._on_pilot(msg, now)
        elif isinstance(msg, Mode):
            self._set_mode(msg.mode)
            reply = {"type": "ack", "of": "mode", "mode": self.mode}
        elif isinstance(msg, SetpointMsg):
            reply = self._on_setpoint(msg)
        elif isinstance(msg, Trajectory):
            reply = self._on_trajectory(msg)
        elif isinstance(msg, EStop):
            self.estop = True
            reply = {"type": "ack", "of": "estop"}
        elif isinstance(msg, Reset):
            self.estop = False
            self._gamepad_lost = False
            self._armed = False  # a deadman held through the reset does not move the robots
            self._deadman = False
            reply = {"type": "ack", "of": "reset"}
        elif isinstance(msg, Gamepad):
            if not msg.connected and self.mode == "pilot" and client == self.controller:
                self._gamepad_lost = True
                self._deadman = False
        if client != self.controller:  # a control action from another page takes control
            self.controller = client
            self._visible = True
        self._last_heard = now
        self._apply_safety(now)
        return reply

    # ------------------------------------------------------------------ modes
    def _set_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        C_now = self._C_des.copy()
        if mode == "pilot":
            pilot = PilotedMotion(self.cluster, C_now, self.limits, self._now())
            self.live.session.desired = pilot
            self._pilot = pilot
            self._deadman = False
            self._armed = False  # a deadman already held when entering pilot mode must re-press
        elif mode == "setpoint":
            self.live.session.desired = Setpoint(C_now)
        else:
            self._trajectory.pause(self._now())
            self.live.session.desired = self._trajectory
        if mode != "pilot":
            self._pilot = None
            self._gamepad_lost = False
        self.mode = mode
        self.record_event("mode", mode=mode)

    def _on_pilot(self, msg: Pilot, now: float) -> None:
        assert self._pilot is not None
        self._last_pilot = now
        if not msg.deadman:
            self._armed = True
            self._deadman = False
            self._pilot.stop()
        elif self._armed:
            self._deadman = True
            self._gamepad_lost = False  # a fresh deadman press re-arms after a lost gamepad
            self._pilot.demand(msg.vx, msg.vy, msg.wz, msg.grow)
        else:
            # Held since before a safety stop: the operator must let go and press again.
            self._deadman = False

    def _on_setpoint(self, msg: SetpointMsg) -> dict[str, Any]:
        cl = self.cluster
        unknown = [k for k in msg.values if k not in cl.cluster_vars]
        if unknown:
            raise ValueError(f"setpoint: unknown cluster variable {unknown[0]!r}; expected "
                             f"one of {list(cl.cluster_vars)}")
        free = [k for k in msg.values
                if self.live.controlled is not None and k not in self.live.controlled]
        if free:
            raise ValueError(f"setpoint {free[0]}: not controlled in this scenario (its "
                             f"controller regulates {list(self.live.controlled or ())})")
        C = self._C_des.copy()
        for name, value in msg.values.items():
            C[cl.index(name)] = value
        C = check_setpoint(cl, C, self.limits)
        if self.mode != "setpoint":
            self._set_mode("setpoint")
        self.live.session.desired = Setpoint(C)
        self._C_des = C
        self.record_event("setpoint")
        return {"type": "ack", "of": "setpoint",
                "values": dict(zip(cl.cluster_vars, map(float, C), strict=True))}

    def _on_trajectory(self, msg: Trajectory) -> dict[str, Any]:
        if msg.action == "start":
            self._set_mode("trajectory")
            self._trajectory = PausableMotion(self.live.trajectory, self._now())
            if self._held_reason is not None:  # a held station starts the trajectory paused
                self._trajectory.pause(self._now())
            self.live.session.desired = self._trajectory
        elif self.mode != "trajectory":
            raise ValueError(f"trajectory: cannot {msg.action} in {self.mode} mode; start the "
                             "trajectory first")
        elif msg.action == "pause":
            self._trajectory.pause(self._now())
        else:
            if self._held_reason is not None:
                raise ValueError(f"trajectory: cannot resume while held ({self._held_reason})")
            self._trajectory.resume(self._now())
        return {"type": "ack", "of": "trajectory", "action": msg.action,
                "paused": self._trajectory.paused}

    # ------------------------------------------------------------------ ticking
    def tick(self) -> dict[str, Any]:
        """Check the interlocks, step the session once, and describe the tick for the page."""
        now = self.clock()
        self._apply_safety(now)
        rec = self.live.session.step()
        self._last_record = rec
        self.ticks += 1
        self.t = float(rec.t)
        self._C_des = np.asarray(rec.C_des, dtype=float)
        self._tick_walls.append(now)
        R_true = None if rec.R_true is None else np.asarray(rec.R_true, dtype=float)
        C_true = None if getattr(rec, "C_true", None) is None else np.asarray(rec.C_true, float)
        dR = np.asarray(rec.dR_cmd, dtype=float)
        self.samples.append(TickSample(
            wall=now, t=self.t, held=bool(rec.held), reason=str(rec.reason or ""),
            mode=self.mode, dR_cmd=dR,
            commands=None if rec.commands is None else np.asarray(rec.commands, dtype=float),
            R_true=R_true, C_true=C_true,
            C_hat=None if rec.C_hat is None else np.asarray(rec.C_hat, dtype=float),
            C_des=self._C_des.copy()))
        return self.describe(rec)

    def tick_rate(self) -> float:
        """Measured servo ticks per wall-clock second over the last ~50 ticks."""
        w = self._tick_walls
        if len(w) < 2 or w[-1] <= w[0]:
            return 0.0
        return (len(w) - 1) / (w[-1] - w[0])

    def describe(self, rec: Any) -> dict[str, Any]:
        """The ``state`` message for one tick record."""
        cl = self.cluster
        try:
            R_des = _vec(cl.inverse(rec.C_des))
        except (SingularConfigurationError, ValueError):
            R_des = None
        traj_t = self._trajectory.trajectory_time(self.t) if self.mode == "trajectory" else None
        return {
            "type": "state",
            "t": self.t,
            "tick": self.ticks,
            "mode": self.mode,
            "held": bool(rec.held),
            "reason": self._held_reason or (str(rec.reason) if rec.reason else ""),
            "estop": self.estop,
            "paused": self._trajectory.paused,
            "trajectory_t": traj_t,
            "R_true": _vec(rec.R_true),
            "R_hat": _vec(rec.R_hat),
            "R_des": R_des,
            "C_true": _vec(getattr(rec, "C_true", None)),
            "C_hat": _vec(rec.C_hat),
            "C_des": _vec(rec.C_des),
            "dC_des": _vec(rec.dC_des),
            "dR_cmd": _vec(rec.dR_cmd),
            "condition": float(rec.condition) if rec.condition is not None
            and math.isfinite(float(rec.condition)) else None,
            "tick_rate": self.tick_rate(),
            "pilot_velocity": self._pilot.velocity if self._pilot is not None else None,
        }

    def init_message(self) -> dict[str, Any]:
        """The ``init`` message: everything static the page needs."""
        cl, lim = self.cluster, self.limits
        return {
            "type": "init",
            "scenario": self.live.name,
            "cluster": cl.name,
            "n": cl.n,
            "vars": list(cl.cluster_vars),
            "kinds": list(cl.kinds),
            "units": list(cl.units),
            "docs": [v.doc for v in cl.cluster_variables],
            "robot_vars": list(cl.robot_vars),
            "edges": shape_edges(cl),
            "controlled": [self.live.controlled is None or v in self.live.controlled
                           for v in cl.cluster_vars],
            "dt": self.live.dt,
            "obstacles": self.live.obstacles,
            "heartbeat_timeout": self.heartbeat_timeout,
            "limits": {"speed": lim.speed, "turn_rate": lim.turn_rate,
                       "size_rate": lim.size_rate, "min_size": lim.min_size,
                       "max_size": lim.max_size},
            "mode": self.mode,
        }
