"""The pilot station's state machine: operator control, modes, safety interlocks, one tick.

No I/O and no control math here: the station turns the pages' messages into a desired-motion
source and holds for the live session (:mod:`clusterspace.pilot.live`), steps the session once
per servo tick, and describes each tick for the pages. Everything runs on one thread (the
server's event loop), so nothing here locks.

One operator at a time
----------------------
Every connected page is a client with an id. At most one client is *in control*; every other
one is a *viewer*. Nobody is in control until a page sends ``take_control`` (the page's "Take
control" button; the page asks for confirmation when another page holds control). Taking
control is always explicit: no page gets it by connecting, and none gets it back by
reconnecting. A takeover tells the previous holder (through the ``state`` message) and holds
the robots until the new operator's fresh start action. From a viewer, ``pilot``, ``mode``,
``setpoint``, ``trajectory`` and ``reset`` change nothing and raise :class:`ValueError` saying
why (the server answers it as an ``error``). Any page may press E-STOP; only the page in
control may reset it. ``state`` names the page in control and counts the connected pages.

Safety, evaluated on every message and before every tick (first matching reason wins):

1. ``e-stop``: latched by the e-stop button or key from any page; only ``reset`` from the page
   in control clears it.
2. ``no pilot``: no page is in control (none took control yet, or it disconnected).
3. ``pilot heartbeat lost``: the page in control sent nothing for ``heartbeat_timeout``
   (500 ms); cleared when it is heard again.
4. ``page hidden``: the page in control reported ``visibilitychange``/``pagehide``.
5. in pilot mode: ``gamepad disconnected`` (the gamepad in use went away) and ``deadman
   released`` (deadman not held, not pressed afresh since the last stop, or no fresh pilot
   input within ``heartbeat_timeout``).
6. in setpoint and trajectory mode: ``awaiting start``: nothing has started the motion since
   the last stop (or mode change).

Re-arming (ISO 13850: a reset must not start motion). Any hold other than a released deadman
(e-stop, no pilot, heartbeat loss, hidden page, gamepad loss, a takeover), a reset and a mode
change leave the station held and armed: nothing moves until the operator gives a fresh start
action: a fresh deadman press in pilot mode (the deadman seen released, then pressed), Apply
(a ``setpoint`` message) in setpoint mode, Start or Resume in trajectory mode. A gamepad that
(re)connects must show its deadman released before a press counts, so a pad that comes back
with the deadman held stays held. A fresh deadman press re-anchors the piloted position and
heading at the current estimate, so the cluster moves from where it is rather than towards
where the piloted setpoint had got to while the robots were held.

While any of these holds, the session commands zero robot velocities (``Session.hold``); the
piloted velocity is zeroed and a running trajectory is paused (it resumes only when asked).
Takeovers, e-stops, resets, refused viewer actions, holds and releases are recorded with
:meth:`PilotStation.record_event`.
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
from clusterspace.pilot.live import DEFAULT_ROBOT_RADIUS, LiveSession, shape_edges
from clusterspace.pilot.motion import (
    PILOT_AXES,
    PausableMotion,
    PilotedMotion,
    PilotLimits,
    Setpoint,
    check_setpoint,
    heading_variable,
    pilot_axes,
)
from clusterspace.pilot.protocol import (
    EStop,
    Gamepad,
    Heartbeat,
    Mode,
    Pilot,
    Reset,
    SetpointMessage,
    TakeControl,
    Trajectory,
    Visibility,
)

__all__ = ["HEARTBEAT_TIMEOUT", "PilotStation", "TickSample", "robot_layout"]

log = logging.getLogger("clusterspace.pilot")

#: Seconds without a message from the controlling page before the robots are stopped.
HEARTBEAT_TIMEOUT = 0.5

#: Holds that do not disarm: a released deadman (pressing it afresh is the start) and the
#: disarmed state itself. Every other hold asks for a fresh start action once it clears.
_TRANSIENT = ("deadman released", "awaiting start")

#: What the operator does next, per hold reason (the page shows it beside the reason).
_HINTS = {
    "e-stop": "E-STOP latched: the page in control presses Reset, then starts again",
    "no pilot": "no page is in control: press Take control",
    "pilot heartbeat lost": "the page in control went silent: check its connection",
    "page hidden": "the page in control is hidden: bring it to the front",
    "gamepad disconnected": "reconnect the gamepad (or use the keyboard), then release and "
                            "press the deadman",
}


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


def robot_layout(cl: Any) -> dict[str, Any]:
    """Where each robot's pose sits in a robot vector, for the page to draw it.

    ``stride`` is the number of variables per robot (3 planar, 4 or 6 in 3-D); ``x``, ``y``,
    ``z``, ``yaw``, ``pitch``, ``roll`` are offsets within a robot's block (None where the
    robot has no such variable; a planar robot's heading is its ``yaw``).

    Examples
    --------
    >>> import clusterspace
    >>> robot_layout(clusterspace.cluster("triangle3_6dof"))
    {'stride': 6, 'x': 0, 'y': 1, 'z': 2, 'yaw': 5, 'pitch': 4, 'roll': 3}
    >>> robot_layout(clusterspace.cluster("triangle3"))["yaw"]
    2
    """
    first = [str(v) for v in cl.robot_vars[: cl.m]]
    stems = [v[:-1] if v.endswith("1") else v for v in first]

    def at(*names: str) -> int | None:
        return next((stems.index(n) for n in names if n in stems), None)

    yaw = at("yaw", "theta", "th", "psi")
    if yaw is None and cl.p == 2:
        yaw = 2  # a planar robot is (x, y, heading)
    return {"stride": int(cl.m), "x": 0, "y": 1, "z": at("z") if cl.p == 3 else None,
            "yaw": yaw, "pitch": at("pitch"), "roll": at("roll")}


class PilotStation:
    """Operator control, modes, safety and ticking for one live session.

    Parameters
    ----------
    live : LiveSession
        The session to drive.
    limits : PilotLimits
        Rate and acceleration limits on piloted commands, setpoint bounds. Its
        ``min_separation`` defaults to twice the scenario's robot radius.
    heartbeat_timeout : float
        Seconds of silence from the controlling page before the robots are stopped.
    clock : callable
        Monotonic wall clock, seconds.
    history : int
        How many tick samples to keep.

    Examples
    --------
    >>> from clusterspace.pilot.live import live_session
    >>> from clusterspace.pilot.protocol import parse_message
    >>> from clusterspace.sim import build_session
    >>> st = PilotStation(live_session(build_session("paper-fig7")))
    >>> st.connect(1); st.connect(2)
    >>> st.hold_reason()
    'no pilot'
    >>> st.handle(1, parse_message('{"type": "take_control"}'))["controller"]
    1
    >>> st.hold_reason()  # in control, but nothing has started the motion yet
    'awaiting start'
    >>> st.handle(2, parse_message('{"type": "reset"}'))
    Traceback (most recent call last):
    ...
    ValueError: reset: refused: this page is a viewer (page 1 is in control); take control first
    """

    def __init__(self, live: LiveSession, *, limits: PilotLimits | None = None,
                 heartbeat_timeout: float = HEARTBEAT_TIMEOUT,
                 clock: Callable[[], float] = time.monotonic, history: int = 4000):
        self.live = live
        self.cluster = live.cluster
        self.limits = limits or PilotLimits()
        if self.limits.min_separation is not None:
            self.min_separation = float(self.limits.min_separation)
        else:
            self.min_separation = 2.0 * float(getattr(live, "robot_radius", DEFAULT_ROBOT_RADIUS))
        if not (math.isfinite(heartbeat_timeout) and heartbeat_timeout > 0):
            raise ValueError(f"heartbeat_timeout: expected a positive number of seconds, got "
                             f"{heartbeat_timeout!r}")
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
        #: Connected clients, id -> label, in the order they connected.
        self.clients: dict[int, str] = {}
        self._last_heard: float = -math.inf
        self._visible = True
        self._gamepad_lost = False
        self._deadman = False  # piloting: the deadman counts as held
        self._armed = False  # the deadman was seen released since the last stop
        self._await_start = True  # setpoint/trajectory: held until a fresh start action
        self._last_pilot: float = -math.inf
        self._held_reason: str | None = None
        self._refused_at: dict[tuple[int, str, str], float] = {}
        self._tick_walls: deque[float] = deque(maxlen=50)
        self._last_record: Any = None
        self._trajectory = PausableMotion(live.trajectory, 0.0)
        self._trajectory.pause(0.0)  # nothing moves until the operator asks
        self._pilot: PilotedMotion | None = None
        #: The demand axes this cluster can be piloted along (3-D clusters add vz, pitch, roll).
        self.pilot_axes = pilot_axes(self.cluster)
        self.mode = "trajectory"
        self._C_des = np.asarray(live.trajectory(0.0)[0], dtype=float)
        self.live.session.desired = self._trajectory
        self._apply_safety()

    @property
    def last_heard(self) -> float:
        """Wall-clock time the controlling page was last heard from (monotonic seconds)."""
        return self._last_heard

    def label(self, client: int | None) -> str:
        """How pages name a client: its label, or ``"page <id>"``."""
        if client is None:
            return "nobody"
        return self.clients.get(client, f"page {client}")

    # ------------------------------------------------------------------ safety
    def _safety_reason(self, now: float) -> str | None:
        """The holds that no start action can lift (items 1-4 of the module's list)."""
        if self.estop:
            return "e-stop"
        if self.controller is None:
            return "no pilot"
        if now - self._last_heard > self.heartbeat_timeout:
            return "pilot heartbeat lost"
        if not self._visible:
            return "page hidden"
        return None

    def hold_reason(self, now: float | None = None) -> str | None:
        """Why the robots must be stopped now, or None."""
        now = self.clock() if now is None else now
        reason = self._safety_reason(now)
        if reason is not None:
            return reason
        if self.mode == "pilot":
            if self._gamepad_lost:
                return "gamepad disconnected"
            if not self._deadman or now - self._last_pilot > self.heartbeat_timeout:
                return "deadman released"
            return None
        if self._await_start:
            return "awaiting start"
        return None

    def hint(self, reason: str | None = None) -> str:
        """What the operator does next to move the robots, for a hold reason ("" if none)."""
        reason = self._held_reason if reason is None else reason
        if not reason:
            return ""
        if reason == "deadman released":
            if not self._armed:
                return "release and press the deadman (Space, or LB/RB on the gamepad)"
            return "press and hold the deadman (Space, or LB/RB on the gamepad) to move"
        if reason == "awaiting start":
            if self.mode == "setpoint":
                return "press Apply to move to the setpoints"
            return "press Start or Resume to run the trajectory"
        return _HINTS.get(reason, "")

    def _disarm(self) -> None:
        """After a stop: motion needs a fresh start action (a fresh deadman press)."""
        self._armed = False
        self._deadman = False
        self._await_start = True

    def _apply_safety(self, now: float | None = None) -> None:
        reason = self.hold_reason(now)
        if reason == self._held_reason:
            return
        session = self.live.session
        if reason is None:
            if self.mode == "pilot" and self._pilot is not None:
                self._reanchor_pilot()
            session.release()
            self.record_event("release")
        else:
            # A session keeps the first reason of a hold: release first so the page is told
            # the current one. Both happen between ticks, so no tick runs unheld.
            session.release()
            session.hold(reason)
            self.record_event("hold", reason=reason, last_heard=self._last_heard)
            if reason not in _TRANSIENT:
                self._disarm()
            if self._pilot is not None:
                self._pilot.stop()
            self._trajectory.pause(self._now())
        self._held_reason = reason

    def _reanchor_pilot(self) -> None:
        rec = self._last_record
        C_hat = None if rec is None else getattr(rec, "C_hat", None)
        if C_hat is not None and self._pilot is not None:
            self._pilot.reanchor(C_hat)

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
    def connect(self, client: int, label: str | None = None) -> None:
        """A page connected: it is a viewer until it takes control.

        Parameters
        ----------
        client : int
            The server's id for the connection.
        label : str, optional
            How other pages name it (default ``"page <id>"``).
        """
        self.clients[client] = str(label) if label else f"page {client}"

    def disconnect(self, client: int) -> None:
        """A page went away; if it was in control, the robots stop at once."""
        self.clients.pop(client, None)
        self._refused_at = {k: v for k, v in self._refused_at.items() if k[0] != client}
        if client == self.controller:
            self.controller = None
            self._deadman = False
            self._apply_safety()

    def _refuse(self, client: int, of: str, why: str) -> ValueError:
        """Record a refused viewer action (at most once a second per client, message and reason)
        and return the error to raise."""
        now = self.clock()
        key = (client, of, why)
        if now - self._refused_at.get(key, -math.inf) >= 1.0:
            self._refused_at[key] = now
            self.record_event("refused", client=client, of=of, reason=why)
        return ValueError(f"{of}: refused: {why}")

    def _viewer_reason(self) -> str:
        if self.controller is None:
            return "no page is in control; take control first"
        return f"this page is a viewer ({self.label(self.controller)} is in control); take " \
               "control first"

    def handle(self, client: int, msg: Any) -> dict[str, Any] | None:
        """Apply one validated message from ``client``; return the reply, if any.

        Raises
        ------
        ValueError
            If the message is well formed but cannot be applied (sent by a viewer, an unknown
            variable, a setpoint out of range, singular or with robots too close, trajectory
            actions outside trajectory mode); nothing has changed then.
        """
        now = self.clock()
        reply: dict[str, Any] | None = None
        in_control = client == self.controller
        if isinstance(msg, Heartbeat | Visibility):
            if in_control:
                self._last_heard = now
                self._visible = msg.visible
            if isinstance(msg, Heartbeat):
                reply = {"type": "pong", "seq": msg.seq, "t": msg.t, "server_t": self.t}
            self._apply_safety(now)
            return reply
        if isinstance(msg, EStop):  # from any page
            if not self.estop:
                self.record_event("estop", client=client)
            self.estop = True
            if in_control:
                self._last_heard = now
            self._apply_safety(now)
            return {"type": "ack", "of": "estop"}
        if isinstance(msg, TakeControl):
            return self._take_control(client, now)
        if not in_control:
            if isinstance(msg, Gamepad):
                return None  # a viewer's gamepad coming and going is no action
            raise self._refuse(client, msg.type, self._viewer_reason())
        # A control message from the page in control; one that cannot be applied raises
        # before anything changed. Any message is a sign of life: heard first, so that a start
        # action judges the heartbeat by this very message.
        self._last_heard = now
        if isinstance(msg, Pilot):
            if self.mode != "pilot":
                return None  # sent before the page saw a mode change: stale, ignored
            self._on_pilot(msg, now)
        elif isinstance(msg, Mode):
            self._set_mode(msg.mode)
            reply = {"type": "ack", "of": "mode", "mode": self.mode}
        elif isinstance(msg, SetpointMessage):
            reply = self._on_setpoint(msg)
        elif isinstance(msg, Trajectory):
            reply = self._on_trajectory(msg)
        elif isinstance(msg, Reset):
            self.record_event("reset", client=client, latched=self.estop)
            self.estop = False
            self._gamepad_lost = False
            self._disarm()  # a reset never starts motion: a fresh start action must follow
            reply = {"type": "ack", "of": "reset"}
        elif isinstance(msg, Gamepad):
            if self.mode == "pilot":
                if not msg.connected:
                    self._gamepad_lost = True
                # A pad that comes (back) must show its deadman released before a press
                # counts: a pad reconnecting with the deadman held stays held.
                self._armed = False
                self._deadman = False
        self._apply_safety(now)
        return reply

    def _take_control(self, client: int, now: float) -> dict[str, Any]:
        previous = self.controller
        if client != previous:
            self.controller = client
            self._visible = True
            self._gamepad_lost = False
            self._last_pilot = -math.inf
            self._disarm()  # the new operator starts the motion afresh
            self.record_event("takeover", client=client, previous=previous)
            # The hold check below stops the robots at once: the new operator is not armed.
        self._last_heard = now
        self._apply_safety(now)
        return {"type": "ack", "of": "take_control", "controller": client,
                "previous": previous}

    # ------------------------------------------------------------------ modes
    def _set_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        C_now = self._C_des.copy()
        if mode == "pilot":
            pilot = PilotedMotion(self.cluster, C_now, self.limits, self._now())
            self.live.session.desired = pilot
            self._pilot = pilot
        elif mode == "setpoint":
            self.live.session.desired = Setpoint(C_now)
        else:
            self._trajectory.pause(self._now())
            self.live.session.desired = self._trajectory
        if mode != "pilot":
            self._pilot = None
            self._gamepad_lost = False
        # A new mode starts held: its own start action (a fresh deadman press, Apply, Start or
        # Resume) moves the robots; a deadman already held must be let go and pressed again.
        self._disarm()
        self.mode = mode
        self.record_event("mode", mode=mode)

    def _check_pilot_axes(self, msg: Pilot) -> None:
        """Refuse a demand along an axis this cluster does not have (nothing changes)."""
        for axis in PILOT_AXES:
            if axis not in self.pilot_axes and getattr(msg, axis) != 0.0:
                raise ValueError(
                    f"pilot {axis}: this cluster ({self.cluster.name}) cannot be piloted along "
                    f"{axis}; expected 0 (its axes: {', '.join(self.pilot_axes)})")

    def _on_pilot(self, msg: Pilot, now: float) -> None:
        assert self._pilot is not None
        self._check_pilot_axes(msg)
        self._last_pilot = now
        if not msg.deadman:
            self._armed = True
            self._deadman = False
            self._pilot.stop()
        elif self._armed:
            self._deadman = True
            self._gamepad_lost = False  # a fresh deadman press re-arms after a lost gamepad
            self._await_start = False
            self._pilot.demand(msg.vx, msg.vy, msg.wz, msg.grow, msg.vz, msg.pitch, msg.roll)
        else:
            # Held since before a safety stop: the operator must let go and press again.
            self._deadman = False

    def _startable(self) -> bool:
        """Whether a start action may start the motion now (no safety hold in the way)."""
        return self._safety_reason(self.clock()) is None

    def _on_setpoint(self, msg: SetpointMessage) -> dict[str, Any]:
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
        C = check_setpoint(cl, C, self.limits, min_separation=self.min_separation)
        if self.mode != "setpoint":
            self._set_mode("setpoint")
        self.live.session.desired = Setpoint(C)
        self._C_des = C
        started = self._startable()
        if started:
            self._await_start = False  # Apply is setpoint mode's start action
        self.record_event("setpoint", values=dict(zip(cl.cluster_vars, map(float, C),
                                                      strict=True)))
        return {"type": "ack", "of": "setpoint", "started": started,
                "values": dict(zip(cl.cluster_vars, map(float, C), strict=True))}

    def _on_trajectory(self, msg: Trajectory) -> dict[str, Any]:
        if msg.action == "start":
            self._set_mode("trajectory")
            self._trajectory = PausableMotion(self.live.trajectory, self._now())
            self.live.session.desired = self._trajectory
            if self._startable():
                self._await_start = False
            else:  # a held station starts the trajectory paused
                self._trajectory.pause(self._now())
        elif self.mode != "trajectory":
            raise ValueError(f"trajectory: cannot {msg.action} in {self.mode} mode; start the "
                             "trajectory first")
        elif msg.action == "pause":
            self._trajectory.pause(self._now())
        else:
            if not self._startable():
                raise ValueError(f"trajectory: cannot resume while held "
                                 f"({self._safety_reason(self.clock())})")
            self._trajectory.resume(self._now())
            self._await_start = False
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
            "pilot_rates": self._pilot.rates if self._pilot is not None else None,
            "hint": self.hint(),
            "controller": self.controller,
            "controller_label": None if self.controller is None else self.label(self.controller),
            "clients": len(self.clients),
        }

    def init_message(self, client: int | None = None) -> dict[str, Any]:
        """The ``init`` message: everything static the page needs, and its own client id.

        Parameters
        ----------
        client : int, optional
            The id of the page it goes to (``state`` names the page in control by id).
        """
        cl, lim = self.cluster, self.limits
        return {
            "type": "init",
            "client": client,
            "label": None if client is None else self.label(client),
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
                       "max_size": lim.max_size, "climb_rate": lim.climb_rate,
                       "tilt_rate": lim.tilt_rate, "max_tilt": lim.max_tilt,
                       "min_altitude": lim.min_altitude},
            "spatial": cl.p == 3,
            "pilot_axes": list(self.pilot_axes),
            "heading": heading_variable(cl),
            "robot_layout": robot_layout(cl),
            "min_separation": self.min_separation,
            "mode": self.mode,
        }
