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
turn rate, counter-clockwise positive. :class:`VelocityBounds` clamps every command before it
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

from clusterspace.io.ros2.conventions import (
    dds_topic,
    default_qos,
    normalize_namespace,
    sensor_data_qos,
)

__all__ = ["CMD_TYPES", "ControllerEndpoints", "RobotEndpoints", "VelocityBounds", "participant"]

CMD_TYPES = ("twist", "twist_stamped")
"""``cmd_vel`` message types: ``geometry_msgs/Twist`` or ``geometry_msgs/TwistStamped``."""


@dataclass(frozen=True)
class VelocityBounds:
    """Bounds applied to every ``cmd_vel`` at the transport (m/s, rad/s)."""

    linear: float = 1.0
    """Bound on the norm of (linear.x, linear.y)."""
    angular: float = math.pi
    """Bound on |angular.z|."""

    def __post_init__(self) -> None:
        for name in ("linear", "angular"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"velocity bound {name}: expected a positive number, got {v}")

    def clamp(self, vx: float, vy: float, wz: float) -> tuple[float, float, float, bool]:
        """Bounded ``(vx, vy, wz, changed)``; any non-finite input gives a zero command."""
        if not all(math.isfinite(c) for c in (vx, vy, wz)):
            return 0.0, 0.0, 0.0, True
        changed = False
        speed = math.hypot(vx, vy)
        if speed > self.linear:
            s = self.linear / speed
            vx, vy, changed = vx * s, vy * s, True
        if abs(wz) > self.angular:
            wz, changed = math.copysign(self.angular, wz), True
        return float(vx), float(vy), float(wz), changed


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
        """Publish a body-frame command to ``robot`` after clamping; returns what was sent."""
        import time

        from clusterspace.io.ros2.msgs import (
            Header,
            Twist,
            TwistStamped,
            Vector3,
            stamp_from_seconds,
        )

        vx, vy, wz, changed = self.bounds.clamp(vx, vy, wz)
        self.sent_clamped += int(changed)
        tw = Twist(Vector3(vx, vy, 0.0), Vector3(0.0, 0.0, wz))
        if self.cmd_types[robot] == "twist_stamped":
            tw = TwistStamped(Header(stamp_from_seconds(time.time()), self._cmd_frames[robot]), tw)
        self._writers[robot].write(tw)
        return vx, vy, wz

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
