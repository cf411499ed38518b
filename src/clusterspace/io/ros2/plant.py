"""``Ros2Plant``: robots over ROS 2 / DDS behind the sim layer's ``Plant`` interface.

The session drives it like the simulated plant, in wall-clock time:
``sense(t)`` returns the measurements that arrived, ``actuate(t, commands)`` publishes
``cmd_vel``, ``advance(t_next)`` sleeps until ``t_next``, ``true_poses()`` is ``None``.

Safety lives here, in the transport layer, so it holds whatever the session does:

- a background thread polls DDS at ``poll_hz`` (default 50 Hz), validates every state message
  (:class:`.validate.StateValidator`; rejected ones are reported and dropped) and feeds the
  per-robot :class:`.watchdog.Watchdog` with the *arrival* time of accepted state (robust to
  clock skew between machines); a robot counts as reporting while every topic of its pose
  source is fresh (``odom``; or both ``fix`` and ``imu``);
- when the watchdog trips (some robot silent for more than ``timeout``) the same thread
  immediately publishes zero velocity to every robot, and from then on :meth:`actuate`
  publishes zeros whatever it is given, until every robot is back and the operator calls
  :meth:`release` (or ``auto_resume``);
- every command is clamped to :class:`.transport.VelocityBounds` before publishing.

Time: the plant's clock ``t`` is ``time.monotonic()`` minus its start. A measurement is dated
by its header stamp mapped onto that clock (wall-clock offset taken at start), capped at its
arrival time so that a robot whose clock leads cannot date measurements in the future.

Robot commands are what the models layer's adapters produce, mapped onto the body-frame
``Twist`` by their names (:data:`TWIST_FIELDS`): ``(n, 2)`` ``(v, omega)`` for differential
drive (``linear.x``, ``angular.z``), ``(n, 3)`` ``(vx, vy, omega)`` for holonomic robots
(``linear.x``, ``linear.y``, ``angular.z``); 3-D robots (:mod:`clusterspace.models.robots3d`)
``(vx, vy, vz, yaw_rate)`` (multirotor, in its yawed frame), ``(v, vz, yaw_rate)`` (blimp) and
``(vx, vy, vz, wx, wy, wz)`` (rigid body, body frame).

3-D robots (``dof`` 4 or 6) report their state as 3-D: a ``nav_msgs/Odometry`` pose becomes a
:class:`~clusterspace.models.sensors3d.GPSFix3D` ``(x, y, z)`` and an
:class:`~clusterspace.models.sensors3d.AttitudeReading` (roll, pitch, yaw of the quaternion,
Z-Y-X); a ``NavSatFix`` a ``GPSFix3D`` (its altitude is ENU up about the origin), an ``Imu``
an ``AttitudeReading``: what the 3-D estimators take.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from clusterspace.io.ros2.geo import DEFAULT_ORIGIN, GeoOrigin
from clusterspace.io.ros2.transport import ControllerEndpoints, VelocityBounds
from clusterspace.io.ros2.validate import PlausibilityLimits, Rejection, StateValidator
from clusterspace.io.ros2.watchdog import Watchdog, WatchdogEvent

__all__ = ["DEFAULT_ORIGIN", "TWIST_FIELDS", "Ros2Plant", "Ros2PlantConfig"]

TWIST_FIELDS: dict[str, tuple[str, int]] = {
    "v": ("linear", 0), "vx": ("linear", 0), "vy": ("linear", 1), "vz": ("linear", 2),
    "wx": ("angular", 0), "wy": ("angular", 1), "wz": ("angular", 2),
    "omega": ("angular", 2), "yaw_rate": ("angular", 2),
}
"""Where each robot command (by the robot model's ``command_names``) goes in the body-frame
``geometry_msgs/Twist``: ``(vector, index)``, index 0, 1, 2 = x, y, z."""



@dataclass(frozen=True)
class Ros2PlantConfig:
    """How the controller reaches its robots."""

    namespaces: tuple[str, ...]
    domain_id: int = 0
    state: str = "odom"
    """``"odom"``: poses from ``nav_msgs/Odometry``; ``"gps"``: positions from
    ``sensor_msgs/NavSatFix`` and heading from ``sensor_msgs/Imu`` (and speeds from odometry)."""
    use_odometry_twist: bool = False
    """Also report odometry speeds (``OdometryReading``) to the estimator."""
    origin: GeoOrigin = DEFAULT_ORIGIN
    timeout: float = 0.5
    auto_resume: bool = False
    bounds: VelocityBounds = field(default_factory=VelocityBounds)
    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    poll_hz: float = 50.0
    cmd_types: tuple[str, ...] | str = "twist"
    """``cmd_vel`` type, one for every robot or one per robot: ``"twist"``
    (``geometry_msgs/Twist``) or ``"twist_stamped"`` (``geometry_msgs/TwistStamped``)."""
    pose_frame: str = "map"
    """The frame every robot's ``Odometry`` pose must be in when it is the pose source
    (``state="odom"``): the common world (ENU) frame, REP-105's ``map``."""
    body_frames: tuple[str, ...] = ("base_link", "base_footprint")
    """Accepted ``Odometry.child_frame_id`` (the twist's frame), bare or prefixed by the
    robot's namespace (``robot1/base_link``)."""
    dof: int = 3
    """Degrees of freedom of each robot's pose: 3 planar ``(x, y, yaw)``, 4 ``(x, y, z,
    yaw)`` or 6 ``(x, y, z, roll, pitch, yaw)``; 4 and 6 report 3-D measurements."""
    command_names: tuple[str, ...] = ()
    """The robot model's command names (keys of :data:`TWIST_FIELDS`); empty: planar, by the
    width of the commands (2: ``(v, omega)``, 3: ``(vx, vy, omega)``)."""

    def __post_init__(self) -> None:
        from clusterspace.io.ros2.transport import CMD_TYPES

        if self.dof not in (3, 4, 6):
            raise ValueError(f"dof: expected 3 (planar), 4 or 6, got {self.dof!r}")
        unknown = [c for c in self.command_names if c not in TWIST_FIELDS]
        if unknown:
            raise ValueError(f"command_names: {unknown} have no Twist field; expected names "
                             f"among {sorted(TWIST_FIELDS)}")
        if self.dof != 3 and not self.command_names:
            raise ValueError(f"command_names: {self.dof}-DOF robots need the robot model's "
                             "command names")
        want = {3: "planar", 4: "4dof", 6: "6dof"}[self.dof]
        if self.bounds.dof != want:
            raise ValueError(f"bounds: {self.dof}-DOF robots need VelocityBounds(dof={want!r}), "
                             f"got dof={self.bounds.dof!r}")

        if self.state not in ("odom", "gps"):
            raise ValueError(f"state: expected 'odom' or 'gps', got {self.state!r}")
        n = len(self.namespaces)
        types = (self.cmd_types,) * n if isinstance(self.cmd_types, str) else self.cmd_types
        if len(types) != n or any(c not in CMD_TYPES for c in types):
            raise ValueError(f"cmd_types: expected {n} of {CMD_TYPES} (or one for all), "
                             f"got {self.cmd_types!r}")
        object.__setattr__(self, "cmd_types", tuple(types))
        if not self.pose_frame.strip("/"):
            raise ValueError("pose_frame: expected a frame name such as 'map', got ''")
        if not self.timeout > 0:
            raise ValueError(f"timeout: expected a positive number of seconds, got {self.timeout}")

    @classmethod
    def from_scenario(
        cls,
        scenario: Any,
        namespaces: Sequence[str] | None = None,
        *,
        state: str = "auto",
        **options: Any,
    ) -> Ros2PlantConfig:
        """The configuration for a scenario's robots (what ``clusterspace control`` uses).

        Parameters
        ----------
        scenario : Scenario
            A validated scenario (``clusterspace.sim.load_scenario``); read for its number
            of robots, sensors and robot limits.
        namespaces : sequence of str, optional
            One per robot; default ``/robot1``, ``/robot2``, ...
        state : str
            ``"odom"``, ``"gps"`` or ``"auto"`` (gps when the scenario has GPS and compass).
        **options
            Any other field (``domain_id``, ``origin``, ``timeout``, ``auto_resume``, ...).
            Default velocity bounds are the robots' speed and turn-rate limits; the
            plausibility limits are twice those plus a margin.
        """
        from clusterspace.kinematics import cluster
        from clusterspace.scenario.build import make_robot
        from clusterspace.scenario.sections3d import ATTITUDE_MODELS

        n = cluster(scenario.cluster, **scenario.cluster_params).n
        names = tuple(namespaces) if namespaces is not None else tuple(
            f"/robot{i + 1}" for i in range(n))
        if len(names) != n:
            raise ValueError(f"namespaces: the scenario has {n} robots, got {len(names)}")
        s = scenario.sensors
        dof = ATTITUDE_MODELS.get(scenario.robots.model, 3)
        if state == "auto":
            heading = s.compass if dof == 3 else getattr(s, "attitude", None)
            state = "gps" if (s.gps is not None and heading is not None) else "odom"
        model = make_robot(scenario, 1)
        options.setdefault("command_names", tuple(model.command_names))
        if dof == 3:
            speed = float(scenario.robots.max_speed)
            turn = math.radians(float(scenario.robots.max_turn_rate))
            options.setdefault("bounds", VelocityBounds(linear=speed, angular=turn))
            plausible_speed = speed
        else:
            options.setdefault("bounds", VelocityBounds.for_robot_model(model))
            b = options["bounds"]
            speed, turn = b.linear, b.angular
            plausible_speed = speed if dof == 6 else math.hypot(speed, max(b.climb, b.descent))
        options.setdefault("limits", PlausibilityLimits(max_speed=2.0 * plausible_speed + 0.5,
                                                        max_turn_rate=2.0 * turn + 1.0))
        options.setdefault("use_odometry_twist", getattr(s, "odometry", None) is not None)
        return cls(namespaces=names, state=state, dof=dof, **options)

    @property
    def topics(self) -> tuple[str, ...]:
        if self.state == "odom":
            return ("odom",)
        return ("fix", "imu", "odom") if self.use_odometry_twist else ("fix", "imu")


class Ros2Plant:
    """Robots over DDS with ROS 2 conventions, as a :class:`clusterspace.loop.Plant`.

    Parameters
    ----------
    config : Ros2PlantConfig
    log : callable, optional
        Called with every report line (rejections, watchdog events); default: stderr.
    """

    def __init__(self, config: Ros2PlantConfig, log: Callable[[str], None] | None = None):
        self.config = config
        self.n = len(config.namespaces)
        self._log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.endpoints = ControllerEndpoints(config.namespaces, config.domain_id,
                                             topics=config.topics, bounds=config.bounds,
                                             cmd_types=config.cmd_types)
        self._body_frames = [
            {f for b in config.body_frames for f in (b, f"{ns.strip('/')}/{b}")}
            for ns in self.endpoints.namespaces]
        self.validator = StateValidator(config.limits)
        self.watchdog = Watchdog(self.n, config.timeout, config.auto_resume,
                                 names=self.endpoints.namespaces)
        self.rejections: list[Rejection] = []
        self._lock = threading.RLock()
        self._queue: list = []
        self._last_cmd = np.zeros((self.n, 6))  # (linear xyz, angular xyz) as sent
        self._pose_topics = ("odom",) if config.state == "odom" else ("fix", "imu")
        self._arrival = np.full((self.n, len(self._pose_topics)), -np.inf)
        self._t0_mono = time.monotonic()
        self._t0_wall = time.time()
        self.n_accepted = 0
        self.overruns = 0
        self._aligned = False
        self._estop_reason: str | None = None
        self.io_times: list[float] = []
        """Per tick, the wall time spent in :meth:`sense` plus :meth:`actuate` (DDS calls), s."""
        self._io_t = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ros2plant-watchdog", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """The plant's clock (s since the plant started, monotonic)."""
        return time.monotonic() - self._t0_mono

    def restart_clock(self, t: float = 0.0) -> None:
        """Make ``now()`` equal ``t``.

        Called by the first :meth:`sense` with the session's time, so the session's clock and
        the plant's agree however long the start-up (waiting for the robots) took.
        """
        with self._lock:
            self._aligned = True
            shift = time.monotonic() - self._t0_mono - t
            self._t0_mono += shift
            self._t0_wall = time.time() - t
            self.watchdog.shift(-shift)  # keep ages consistent across the shift
            self._arrival -= shift
            # Reports made before the start keep their place in time (negative t).
            self.watchdog.events[:] = [replace(e, t=e.t - shift) for e in self.watchdog.events]
            self.rejections[:] = [replace(r, t=r.t - shift) for r in self.rejections]
            self._queue = []

    @property
    def t0_wall(self) -> float:
        """Wall-clock time (s since the epoch) of the plant's ``t = 0``."""
        return self._t0_wall

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        period = 1.0 / self.config.poll_hz
        while not self._stop.is_set():
            try:
                self._poll_once()
            except Exception as exc:  # the watchdog thread must never die silently
                self._log(f"ros2 plant: poll error: {exc!r}")
            self._stop.wait(period)

    def _poll_once(self) -> None:
        # One lock around take() and ingest: the watchdog thread and sense() both poll, and
        # samples taken by one must not be ingested after later ones taken by the other.
        with self._lock:
            samples = self.endpoints.poll()
            t = self.now()
            wall = time.time()
            for robot, topic, msg in samples:
                self._ingest(robot, topic, msg, t, wall)
            was_ok = self.watchdog.commands_allowed
            self._update_watchdog(t)
            if was_ok and not self.watchdog.commands_allowed:
                # Tripped between ticks: stop everyone now, not at the next tick.
                self._publish_zero()

    def _update_watchdog(self, t: float) -> None:
        for ev in self.watchdog.update(t):
            self._log(str(ev))

    @property
    def events(self) -> list[WatchdogEvent]:
        """Every watchdog event so far (silent, back, tripped, resumed...)."""
        return self.watchdog.events

    def _report(self, rej: Rejection) -> None:
        self.rejections.append(rej)
        self._log(str(rej))

    def _ingest(self, robot: int, topic: str, msg, t: float, wall: float) -> None:
        from clusterspace.io.ros2.msgs import yaw_from_quaternion
        from clusterspace.models import sensors as S

        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        spatial = self.config.dof != 3
        out = []
        if topic == "odom":
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            tw = msg.twist.twist
            reason = self._odom_frames_reason(robot, msg)
            if reason is not None:
                self._report(Rejection(robot, topic, t, reason))
                return
            if self.config.state != "odom":
                position = None
            else:
                position = (p.x, p.y, p.z) if spatial else (p.x, p.y)
            reason = self.validator.check(
                robot, topic, now_wall=wall, stamp=stamp, position=position,
                quaternion=(q.x, q.y, q.z, q.w), speeds=self._speeds(tw),
                covariances=((msg.pose.covariance, 6, False), (msg.twist.covariance, 6, False)),
            )
            if reason is None:
                tm = self._meas_time(stamp, t)
                if self.config.state == "odom":
                    if spatial:
                        out.extend(self._spatial_pose(robot, tm, (p.x, p.y, p.z), q))
                    else:
                        yaw = yaw_from_quaternion(q)
                        out.append(S.PoseReading(robot=robot, t=tm, x=p.x, y=p.y, yaw=yaw))
                if self.config.use_odometry_twist and not spatial:
                    out.append(S.OdometryReading(robot=robot, t=tm, v=tw.linear.x,
                                                 omega=tw.angular.z, vy=tw.linear.y))
        elif topic == "fix":
            ll = (msg.latitude, msg.longitude)
            reason = None
            pos = None
            if all(math.isfinite(c) for c in (*ll, msg.altitude)) and abs(ll[0]) <= 90 \
                    and abs(ll[1]) <= 180:
                e, nn, u = self.config.origin.to_enu(msg.latitude, msg.longitude, msg.altitude)
                pos = (e, nn, u) if spatial else (e, nn)
            reason = self.validator.check(
                robot, topic, now_wall=wall, stamp=stamp, latlon=ll,
                fix_status=int(msg.status.status), position=pos,
                covariances=((msg.position_covariance, 3, False),),
            )
            if reason is None and pos is None:
                reason = "altitude not finite"
            if reason is None:
                tm = self._meas_time(stamp, t)
                if spatial:
                    from clusterspace.models.sensors3d import GPSFix3D

                    out.append(GPSFix3D(robot=robot, t=tm, x=pos[0], y=pos[1], z=pos[2]))
                else:
                    out.append(S.GPSFix(robot=robot, t=tm, x=pos[0], y=pos[1]))
        elif topic == "imu":
            q = msg.orientation
            reason = self.validator.check(
                robot, topic, now_wall=wall, stamp=stamp, quaternion=(q.x, q.y, q.z, q.w),
                covariances=((msg.orientation_covariance, 3, True),),
            )
            if reason is None:
                tm = self._meas_time(stamp, t)
                if spatial:
                    out.append(self._attitude(robot, tm, q))
                else:
                    yaw = yaw_from_quaternion(q)
                    out.append(S.CompassReading(robot=robot, t=tm, yaw=yaw))
        else:  # pragma: no cover - endpoints only subscribe to known topics
            reason = f"unknown topic {topic}"
        if reason is not None:
            self._report(Rejection(robot, topic, t, reason))
            return
        self.n_accepted += 1
        self._queue.extend(out)
        # A robot is present while *every* topic of its pose source is fresh (odom; or fix
        # and imu): the watchdog is fed with the oldest of their last arrivals.
        if topic in self._pose_topics:
            self._arrival[robot, self._pose_topics.index(topic)] = t
            self.watchdog.feed(robot, float(self._arrival[robot].min()))

    def _speeds(self, tw) -> tuple[float, float]:
        """``(speed, turn rate)`` of a reported twist, as the validator bounds them: planar
        ``|(x, y)|`` and ``|angular.z|``; 4-DOF ``|(x, y, z)|`` and ``|angular.z|``; 6-DOF
        the norms of the linear and angular velocity."""
        lin, ang = tw.linear, tw.angular
        if self.config.dof == 3:
            return math.hypot(lin.x, lin.y), ang.z
        speed = math.sqrt(lin.x * lin.x + lin.y * lin.y + lin.z * lin.z)
        if self.config.dof == 4:
            return speed, ang.z
        return speed, math.sqrt(ang.x * ang.x + ang.y * ang.y + ang.z * ang.z)

    def _attitude(self, robot: int, tm: float, q):
        from clusterspace.io.ros2.msgs import euler_from_quaternion
        from clusterspace.models.sensors3d import AttitudeReading

        roll, pitch, yaw = euler_from_quaternion(q)
        return AttitudeReading(robot=robot, t=tm, roll=roll, pitch=pitch, yaw=yaw)

    def _spatial_pose(self, robot: int, tm: float, xyz, q) -> list:
        from clusterspace.models.sensors3d import GPSFix3D

        return [GPSFix3D(robot=robot, t=tm, x=xyz[0], y=xyz[1], z=xyz[2]),
                self._attitude(robot, tm, q)]

    def _odom_frames_reason(self, robot: int, msg) -> str | None:
        """Why an Odometry's frames do not fit the configuration (None if they do)."""
        fid, cid = msg.header.frame_id.lstrip("/"), msg.child_frame_id.lstrip("/")
        if self.config.state == "odom" and fid != self.config.pose_frame.strip("/"):
            return (f"frame_id {msg.header.frame_id!r}: expected the pose frame "
                    f"{self.config.pose_frame!r} (poses must be in the common world frame; "
                    "set --pose-frame)")
        if cid not in self._body_frames[robot]:
            return (f"child_frame_id {msg.child_frame_id!r}: expected the robot's body frame, "
                    f"one of {sorted(self._body_frames[robot])}")
        return None

    def _meas_time(self, stamp: tuple[int, int], t_arrival: float) -> float:
        t_stamp = stamp[0] + 1e-9 * stamp[1] - self._t0_wall
        return min(t_stamp, t_arrival)

    def _publish_zero(self) -> None:
        for i in range(self.n):
            self.endpoints.publish_twist(i, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._last_cmd[:] = 0.0

    @property
    def command_names(self) -> tuple[str, ...]:
        """What :meth:`actuate` takes per robot (the robot model's command names)."""
        return self.config.command_names

    def _twist(self, row: np.ndarray) -> tuple[list[float], list[float]]:
        """The body-frame ``(linear, angular)`` of one robot's command row."""
        names = self.config.command_names or (("v", "omega") if row.size == 2
                                              else ("vx", "vy", "omega"))
        vec = {"linear": [0.0, 0.0, 0.0], "angular": [0.0, 0.0, 0.0]}
        for name, value in zip(names, row, strict=True):
            which, k = TWIST_FIELDS[name]
            vec[which][k] = float(value)
        return vec["linear"], vec["angular"]

    # ------------------------------------------------------------------ Plant interface
    def sense(self, t: float) -> list:
        """Measurements that arrived (and were accepted) up to now, oldest first."""
        if not self._aligned:
            self.restart_clock(t)
        c0 = time.perf_counter()
        self._poll_once()
        with self._lock:
            out, self._queue = self._queue, []
        out.sort(key=lambda m: m.t)
        self._io_t = time.perf_counter() - c0
        return out

    def actuate(self, t: float, commands: np.ndarray) -> None:
        """Publish one command per robot (zeros while the watchdog is not ``ok``)."""
        cmd = np.asarray(commands, dtype=float)
        names = self.config.command_names
        widths = (len(names),) if names else (2, 3)
        if cmd.ndim != 2 or cmd.shape[0] != self.n or cmd.shape[1] not in widths:
            want = " or ".join(f"({self.n}, {w})" for w in widths)
            what = f" ({', '.join(names)})" if names else ""
            raise ValueError(f"commands: expected shape {want}{what}, got {cmd.shape}")
        c0 = time.perf_counter()
        try:
            self._actuate(cmd)
        finally:
            self.io_times.append(self._io_t + time.perf_counter() - c0)
            self._io_t = 0.0

    def _actuate(self, cmd: np.ndarray) -> None:
        with self._lock:
            self._update_watchdog(self.now())
            if self._estop_reason is not None or not self.watchdog.commands_allowed:
                self._publish_zero()
                return
            for i in range(self.n):
                lin, ang = self.endpoints.publish_twist(i, *self._twist(cmd[i]))
                self._last_cmd[i] = (*lin, *ang)

    def advance(self, t_next: float) -> None:
        """Wait (wall clock) until the plant's clock reaches ``t_next``."""
        delay = t_next - self.now()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.5 * self.config.timeout:
            # The loop is late by a sizeable part of the timeout (a loaded machine): count it;
            # the session catches up with short ticks.
            self.overruns += 1

    def true_poses(self) -> None:
        """Robots over the network: the true poses are unknown."""
        return None

    def close(self) -> None:
        """Command zero to every robot, stop the thread, delete the DDS entities."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            with self._lock:
                self._publish_zero()
            time.sleep(0.05)  # let the zeros leave before the writers go
        finally:
            self.endpoints.close()

    # ------------------------------------------------------------------ operator
    def estop(self, reason: str = "e-stop") -> None:
        """Latch zero velocity to every robot, at once (from any thread)."""
        with self._lock:
            self._estop_reason = str(reason) or "e-stop"
            self._publish_zero()
        self._log(f"{reason}: zero velocity to every robot (latched)")

    def reset_estop(self) -> None:
        """Clear the e-stop latch (the caller decides when motion may start again)."""
        with self._lock:
            self._estop_reason = None

    @property
    def estopped(self) -> bool:
        """Whether an e-stop is latched."""
        return self._estop_reason is not None

    @property
    def held(self) -> bool:
        """Whether the watchdog is holding every robot at zero."""
        return not self.watchdog.commands_allowed

    @property
    def hold_reason(self) -> str:
        wd = self.watchdog
        if wd.state == "waiting":
            missing = wd.silent(self.now())
            return "waiting for " + ", ".join(wd.names[i] for i in missing)
        if wd.state == "tripped":
            silent = wd.silent(self.now())
            if silent:
                return "watchdog: silent " + ", ".join(wd.names[i] for i in silent)
            return "watchdog: every robot back; waiting for the operator to resume"
        return ""

    def release(self) -> bool:
        """The operator allows resuming; effective only once every robot is back."""
        with self._lock:
            before = len(self.watchdog.events)
            ok = self.watchdog.release(self.now())
            for ev in self.watchdog.events[before:]:
                self._log(str(ev))
            return ok

    def wait_for_robots(self, timeout: float) -> bool:
        """Block until every robot reports (watchdog ``ok``) or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.watchdog.state == "ok":
                return True
            time.sleep(0.02)
        return self.watchdog.state == "ok"

    def silent_robots(self) -> Sequence[int]:
        """Robots currently older than the timeout."""
        return self.watchdog.silent(self.now())
