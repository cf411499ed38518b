"""DDS endpoints with ROS 2 conventions: the controller's side and one robot's side.

Topics per robot namespace ``ns`` (ROS 2 names; DDS names get the ``rt`` prefix):

============== ============================ ==================== =====================
topic          type                         robot (driver) side  controller side
============== ============================ ==================== =====================
``ns/cmd_vel`` ``geometry_msgs/msg/Twist``  subscribe, default   publish, default
               (or ``TwistStamped``)
``ns/odom``    ``nav_msgs/msg/Odometry``    publish, default     subscribe, sensor data
``ns/fix``     ``sensor_msgs/msg/NavSatFix`` publish, sensor data subscribe, sensor data
``ns/imu``     ``sensor_msgs/msg/Imu``      publish, sensor data subscribe, sensor data
============== ============================ ==================== =====================

("default" and "sensor data" are ROS 2's QoS profiles; see :mod:`.conventions`.)

``cmd_vel`` is in the robot's body frame (REP-103 ``base_link``: x forward, y left, z up):
``linear.x`` forward speed, ``linear.y`` lateral speed (holonomic robots only), ``angular.z``
turn rate, counter-clockwise positive; 3-D robots also get ``linear.z`` (climb rate, 4-DOF
robots in their yawed frame) and, 6-DOF robots, ``angular.x``, ``angular.y`` (body rates).
:class:`VelocityBounds` clamps every command before it
is published, whatever the caller asked for. A robot configured for
``geometry_msgs/TwistStamped`` (ROS 2 Jazzy's ``diff_drive_controller`` and Nav2 default)
gets the stamp of the publishing time and ``frame_id`` ``<ns>/base_link``.

The controller's participant is the ROS node ``/clusterspace`` (:mod:`.graph`): every
endpoint made here is announced on ``ros_discovery_info``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from clusterspace.io.ros2.conventions import (
    dds_topic,
    default_qos,
    normalize_namespace,
    sensor_data_qos,
)

__all__ = [
    "CMD_TYPES",
    "DOF_KINDS",
    "ControllerEndpoints",
    "RobotEndpoints",
    "VelocityBounds",
    "participant",
]

CMD_TYPES = ("twist", "twist_stamped")
"""``cmd_vel`` message types: ``geometry_msgs/Twist`` or ``geometry_msgs/TwistStamped``."""


DOF_KINDS = ("planar", "4dof", "6dof")
"""What a :class:`VelocityBounds` bounds: a ground robot, a 4-DOF or a 6-DOF robot."""


@dataclass(frozen=True)
class VelocityBounds:
    """Bounds applied to every ``cmd_vel`` at the transport (m/s, rad/s).

    By ``dof``:

    ``"planar"`` (ground robots)
        ``|(linear.x, linear.y)| <= linear``, ``|angular.z| <= angular``; ``linear.z``,
        ``angular.x`` and ``angular.y`` are sent as 0.
    ``"4dof"`` (multirotors, blimps, AUVs: pose ``(x, y, z, yaw)``)
        ``|(linear.x, linear.y)| <= linear``, ``-descent <= linear.z <= climb``,
        ``|angular.z| <= angular``; ``angular.x`` and ``angular.y`` (roll and pitch rates,
        which such a robot does not take) are sent as 0.
    ``"6dof"`` (rigid bodies)
        ``|(linear.x, linear.y, linear.z)| <= linear`` and ``|(angular.x, angular.y,
        angular.z)| <= angular`` (norms, as the robot model's limits).

    A vector over its norm bound is scaled down (its direction kept); a command with any
    non-finite entry becomes zero.
    """

    linear: float = 1.0
    """Bound on the horizontal speed (planar, 4dof) or on the 3-D speed (6dof)."""
    angular: float = math.pi
    """Bound on |angular.z| (planar, 4dof) or on the angular-rate norm (6dof)."""
    climb: float = 0.0
    """Bound on upward ``linear.z`` (4dof), m/s."""
    descent: float = 0.0
    """Bound on downward ``linear.z`` (4dof, a positive number), m/s."""
    dof: str = "planar"
    """``"planar"``, ``"4dof"`` or ``"6dof"``."""

    def __post_init__(self) -> None:
        if self.dof not in DOF_KINDS:
            raise ValueError(f"velocity bound dof: expected one of {DOF_KINDS}, got {self.dof!r}")
        names = ("linear", "angular") + (("climb", "descent") if self.dof == "4dof" else ())
        for name in names:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"velocity bound {name}: expected a positive number, got {v}")

    def clamp(self, vx: float, vy: float, wz: float) -> tuple[float, float, float, bool]:
        """Bounded planar ``(vx, vy, wz, changed)``; any non-finite input gives a zero command."""
        (vx, vy, _), (_, _, wz), changed = self.clamp_twist((vx, vy, 0.0), (0.0, 0.0, wz))
        return vx, vy, wz, changed

    def clamp_twist(
        self, linear: Sequence[float], angular: Sequence[float]
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], bool]:
        """Bounded ``(linear, angular, changed)`` of a body-frame twist (see the class).

        Examples
        --------
        >>> b = VelocityBounds(linear=3.0, angular=1.0, climb=2.0, descent=1.0, dof="4dof")
        >>> b.clamp_twist((3.0, 4.0, -5.0), (0.3, 0.0, 2.0))
        ((1.8, 2.4, -1.0), (0.0, 0.0, 1.0), True)
        """
        lin = [float(c) for c in linear]
        ang = [float(c) for c in angular]
        if len(lin) != 3 or len(ang) != 3:
            raise ValueError(f"twist: expected 3 linear and 3 angular components, got "
                             f"{len(lin)} and {len(ang)}")
        zero = (0.0, 0.0, 0.0)
        if not all(math.isfinite(c) for c in lin + ang):
            return zero, zero, True
        before = (tuple(lin), tuple(ang))
        if self.dof == "6dof":
            lin = _scaled(lin, self.linear)
            ang = _scaled(ang, self.angular)
        else:
            lin[:2] = _scaled(lin[:2], self.linear)
            if self.dof == "planar":
                lin[2] = 0.0
            else:
                lin[2] = min(max(lin[2], -self.descent), self.climb)
            ang = [0.0, 0.0, min(max(ang[2], -self.angular), self.angular)]
        changed = (tuple(lin), tuple(ang)) != before
        return (lin[0], lin[1], lin[2]), (ang[0], ang[1], ang[2]), changed


    def violation(self, linear: Sequence[float], angular: Sequence[float]) -> str | None:
        """Why a received twist is unacceptable (``None`` if it is within the bounds).

        Names the field and the bound: any non-finite component (``"angular.y = nan:
        expected a finite number"``), or a component over its bound. The components a robot
        of this ``dof`` does not take (planar: ``linear.z``, ``angular.x``, ``angular.y``;
        4dof: ``angular.x``, ``angular.y``) are only checked for being finite.
        """
        comps = [("linear", "xyz"[k], float(c)) for k, c in enumerate(linear)] + \
            [("angular", "xyz"[k], float(c)) for k, c in enumerate(angular)]
        for vec, axis, c in comps:
            if not math.isfinite(c):
                return f"{vec}.{axis} = {c}: expected a finite number"
        lin, ang = [c for _, _, c in comps[:3]], [c for _, _, c in comps[3:]]

        def over(value: float, bound: float) -> bool:
            return value > bound * (1.0 + 1e-9) + 1e-9

        if self.dof == "6dof":
            v, w = math.sqrt(sum(c * c for c in lin)), math.sqrt(sum(c * c for c in ang))
            if over(v, self.linear):
                return f"|linear| = {v:.3g} m/s: expected at most {self.linear:.3g} m/s"
            if over(w, self.angular):
                return f"|angular| = {w:.3g} rad/s: expected at most {self.angular:.3g} rad/s"
            return None
        v = math.hypot(lin[0], lin[1])
        if over(v, self.linear):
            return (f"|(linear.x, linear.y)| = {v:.3g} m/s: expected at most "
                    f"{self.linear:.3g} m/s")
        if self.dof == "4dof":
            if over(lin[2], self.climb):
                return f"linear.z = {lin[2]:.3g} m/s: expected a climb of at most {self.climb:.3g}"
            if over(-lin[2], self.descent):
                return (f"linear.z = {lin[2]:.3g} m/s: expected a descent of at most "
                        f"{self.descent:.3g}")
        if over(abs(ang[2]), self.angular):
            return f"angular.z = {ang[2]:.3g} rad/s: expected at most {self.angular:.3g} in size"
        return None

    @classmethod
    def for_robot_model(cls, model: Any) -> VelocityBounds:
        """The bounds of a 3-D robot model (:mod:`clusterspace.models.robots3d`): its own
        limits. A limit the model leaves unbounded (``None``) is refused: a robot driven over
        the network is bounded.

        Raises
        ------
        ValueError
            If the model is not a 3-D model, or a limit is ``None``.
        """
        def limit(name: str) -> float:
            value = getattr(model, name, None)
            if value is None:
                raise ValueError(f"robots.{name}: a robot driven over ROS 2 needs a finite "
                                 "bound")
            return float(value)

        kind = getattr(model, "model", "")
        if kind == "rigid_body":
            return cls(linear=limit("max_speed"), angular=limit("max_angular_rate"),
                       dof="6dof")
        if kind in ("multirotor", "blimp"):
            return cls(linear=limit("max_speed"), angular=limit("max_yaw_rate"),
                       climb=limit("max_climb_rate"), descent=limit("max_descent_rate"),
                       dof="4dof")
        raise ValueError(f"robot model: expected a 3-D model (multirotor, blimp, rigid_body), "
                         f"got {kind!r}")


def _scaled(v: list[float], bound: float) -> list[float]:
    norm = math.sqrt(sum(c * c for c in v))
    if norm <= bound:
        return list(v)
    return [c * bound / norm for c in v]


def participant(domain_id: int):
    """A DDS domain participant; ``CYCLONEDDS_URI`` must be set before (see :mod:`.config`)."""
    from cyclonedds.domain import DomainParticipant

    return DomainParticipant(domain_id)


def _topic(dp, ns: str, name: str, msg_type, qos):
    from cyclonedds.topic import Topic

    return Topic(dp, dds_topic(ns, name), msg_type, qos=qos)


class ControllerEndpoints:
    """The controller's DDS endpoints for ``n`` robots.

    Parameters
    ----------
    namespaces : sequence of str
        One ROS 2 namespace per robot, e.g. ``["/robot1", "/robot2"]``.
    domain_id : int
        DDS domain (ROS_DOMAIN_ID).
    topics : sequence of str
        State topics to subscribe to, among ``"odom"``, ``"fix"``, ``"imu"``.
    bounds : VelocityBounds
        Clamp applied to every published command.
    cmd_types : sequence of str, optional
        Per robot, ``"twist"`` (default) or ``"twist_stamped"``.
    node_name : str
        The ROS node the endpoints belong to in the ROS graph.
    """

    def __init__(
        self,
        namespaces: Sequence[str],
        domain_id: int,
        topics: Sequence[str] = ("odom",),
        bounds: VelocityBounds | None = None,
        cmd_types: Sequence[str] | None = None,
        node_name: str = "clusterspace",
    ):
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader

        from clusterspace.io.ros2 import msgs
        from clusterspace.io.ros2.graph import GraphPresence

        self.namespaces = tuple(normalize_namespace(ns) for ns in namespaces)
        if len(set(self.namespaces)) != len(self.namespaces):
            raise ValueError(f"namespaces: expected distinct namespaces, got {self.namespaces}")
        unknown = set(topics) - {"odom", "fix", "imu"}
        if unknown:
            raise ValueError(f"topics: unknown state topics {sorted(unknown)}")
        n = len(self.namespaces)
        self.cmd_types = tuple(cmd_types) if cmd_types is not None else ("twist",) * n
        if len(self.cmd_types) != n:
            raise ValueError(f"cmd_types: expected one per robot ({n}), got {len(self.cmd_types)}")
        for c in self.cmd_types:
            if c not in CMD_TYPES:
                raise ValueError(f"cmd_types: expected one of {CMD_TYPES}, got {c!r}")
        self.bounds = bounds or VelocityBounds()
        self.dp = participant(domain_id)
        self.graph = GraphPresence(self.dp, node_name)
        types = {"odom": msgs.Odometry, "fix": msgs.NavSatFix, "imu": msgs.Imu}
        dq, sq = default_qos(), sensor_data_qos()
        self._writers = []
        self._readers: list[tuple[int, str, object]] = []
        self._cmd_frames = tuple(f"{ns.lstrip('/')}/base_link" if ns else "base_link"
                                 for ns in self.namespaces)
        for i, ns in enumerate(self.namespaces):
            typ = msgs.TwistStamped if self.cmd_types[i] == "twist_stamped" else msgs.Twist
            cmd_topic = _topic(self.dp, ns, "cmd_vel", typ, dq)
            self._writers.append(DataWriter(self.dp, cmd_topic, qos=dq))
            for name in topics:
                tp = _topic(self.dp, ns, name, types[name], sq)
                self._readers.append((i, name, DataReader(self.dp, tp, qos=sq)))
        self.graph.announce(readers=[r for _, _, r in self._readers], writers=self._writers)
        self.sent_clamped = 0

    def publish_cmd(
        self, robot: int, vx: float, vy: float, wz: float
    ) -> tuple[float, float, float]:
        """Publish a planar body-frame command to ``robot`` after clamping; returns what was
        sent."""
        (vx, vy, _), (_, _, wz) = self.publish_twist(robot, (vx, vy, 0.0), (0.0, 0.0, wz))
        return vx, vy, wz

    def publish_twist(
        self, robot: int, linear: Sequence[float], angular: Sequence[float]
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Publish a body-frame twist to ``robot`` after clamping
        (:meth:`VelocityBounds.clamp_twist`); returns what was sent, ``(linear, angular)``."""
        import time

        from clusterspace.io.ros2.msgs import (
            Header,
            Twist,
            TwistStamped,
            Vector3,
            stamp_from_seconds,
        )

        lin, ang, changed = self.bounds.clamp_twist(linear, angular)
        self.sent_clamped += int(changed)
        tw = Twist(Vector3(*lin), Vector3(*ang))
        if self.cmd_types[robot] == "twist_stamped":
            tw = TwistStamped(Header(stamp_from_seconds(time.time()), self._cmd_frames[robot]), tw)
        self._writers[robot].write(tw)
        return lin, ang

    def poll(self) -> list[tuple[int, str, object]]:
        """Every state sample received since the last call: ``(robot, topic, message)``."""
        out = []
        for robot, name, reader in self._readers:
            for sample in reader.take(N=64):
                # take() also returns "invalid samples" (instance state changes): skip them.
                if type(sample).__name__ == "InvalidSample":
                    continue
                out.append((robot, name, sample))
        return out

    def matched_robots(self) -> list[bool]:
        """Per robot: is some subscriber matched on its ``cmd_vel``?"""
        return [bool(w.get_matched_subscriptions()) for w in self._writers]

    def close(self) -> None:
        """Delete the participant (and with it every endpoint)."""
        dp, self.dp = getattr(self, "dp", None), None
        self._writers, self._readers = [], []
        if dp is not None:
            del dp


class RobotEndpoints:
    """One robot's (driver's) DDS endpoints: subscribe ``cmd_vel``, publish state.

    Parameters
    ----------
    namespace : str
        The robot's ROS 2 namespace.
    domain_id : int
        DDS domain.
    publish : sequence of str
        State topics to publish, among ``"odom"``, ``"fix"``, ``"imu"``.
    node_name : str
        The robot's ROS node name (in its namespace) in the ROS graph.
    """

    def __init__(self, namespace: str, domain_id: int, publish: Sequence[str] = ("odom",),
                 node_name: str = "simulated_robot"):
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader

        from clusterspace.io.ros2 import msgs
        from clusterspace.io.ros2.graph import GraphPresence

        self.namespace = normalize_namespace(namespace)
        self.dp = participant(domain_id)
        dq, sq = default_qos(), sensor_data_qos()
        self._cmd = DataReader(self.dp, _topic(self.dp, self.namespace, "cmd_vel", msgs.Twist, dq),
                               qos=dq)
        # As real drivers do: odometry with the default profile, GPS and IMU with sensor data.
        spec = {"odom": (msgs.Odometry, dq), "fix": (msgs.NavSatFix, sq), "imu": (msgs.Imu, sq)}
        self._writers = {}
        for name in publish:
            if name not in spec:
                raise ValueError(f"publish: unknown state topic {name!r}")
            typ, qos = spec[name]
            self._writers[name] = DataWriter(self.dp, _topic(self.dp, self.namespace, name, typ,
                                                             qos), qos=qos)
        # In the ROS graph as <ns>/simulated_robot, like a real robot's driver node.
        self.graph = GraphPresence(self.dp, node_name, self.namespace or "/")
        self.graph.announce(readers=[self._cmd], writers=self._writers.values())

    def take_commands(self) -> list:
        """Every ``Twist`` received since the last call, oldest first."""
        return [s for s in self._cmd.take(N=64) if type(s).__name__ != "InvalidSample"]

    def publish(self, topic: str, message) -> None:
        """Publish a state message on one of this robot's topics."""
        self._writers[topic].write(message)

    def matched_controllers(self) -> bool:
        """Is some publisher matched on this robot's ``cmd_vel``?"""
        return bool(self._cmd.get_matched_publications())

    def close(self) -> None:
        dp, self.dp = getattr(self, "dp", None), None
        self._writers, self._cmd = {}, None
        if dp is not None:
            del dp
