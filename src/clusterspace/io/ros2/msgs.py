"""ROS 2 message types as Cyclone DDS IDL structs, named exactly as ROS 2 names them on DDS.

ROS 2 maps a message ``pkg/msg/Name`` to the DDS type ``pkg::msg::dds_::Name_`` (rosidl's
``dds_`` sub-namespace and trailing underscore) and serialises it as plain (XCDR1) CDR with
*final* extensibility. The structs below follow the message definitions of ROS 2 Humble field
by field, in order, with the same primitive widths, so the bytes :meth:`serialize` produces are
the ones a ROS 2 node puts on (and expects from) the wire; ``tests/test_ros2_wire.py`` checks
that against the ``rosbags`` CDR serialiser.

Only the messages clusterspace needs are defined: ``builtin_interfaces/Time``,
``std_msgs`` ``Header`` and ``Bool``, ``geometry_msgs`` ``Vector3``, ``Point``, ``Quaternion``,
``Pose``, ``PoseStamped``, ``PoseWithCovariance``, ``Twist``, ``TwistStamped``,
``TwistWithCovariance``, ``Transform``, ``TransformStamped``, ``nav_msgs/Odometry``,
``sensor_msgs`` ``NavSatStatus``, ``NavSatFix``, ``Imu`` (the heading source) and
``JointState`` (named values), ``tf2_msgs/TFMessage``, and ``rmw_dds_common``'s ``Gid``,
``NodeEntitiesInfo`` and ``ParticipantEntitiesInfo`` (the ROS graph, see :mod:`.graph`).

Importing this module imports ``cyclonedds`` (the ``ros2`` extra).
"""

# No ``from __future__ import annotations`` here: cyclonedds resolves the field annotations
# at run time and cannot resolve string annotations of builtins such as ``str``.
import math
from dataclasses import dataclass, field

import cyclonedds.idl.types as t
from cyclonedds.idl import IdlStruct

__all__ = [
    "Bool",
    "Gid",
    "Header",
    "Imu",
    "JointState",
    "NavSatFix",
    "NavSatStatus",
    "NodeEntitiesInfo",
    "Odometry",
    "ParticipantEntitiesInfo",
    "Point",
    "Pose",
    "PoseStamped",
    "PoseWithCovariance",
    "Quaternion",
    "TFMessage",
    "Time",
    "Transform",
    "TransformStamped",
    "Twist",
    "TwistStamped",
    "TwistWithCovariance",
    "Vector3",
    "euler_from_quaternion",
    "quaternion_from_euler",
    "quaternion_from_yaw",
    "rotation_from_quaternion",
    "stamp_from_seconds",
    "stamp_to_seconds",
    "yaw_from_quaternion",
]


def _zeros36() -> list[float]:
    return [0.0] * 36


def _zeros9() -> list[float]:
    return [0.0] * 9


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/msg/Time``: seconds and nanoseconds since the Unix epoch."""

    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/msg/Header``."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/msg/Vector3``."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    """``geometry_msgs/msg/Point``."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    """``geometry_msgs/msg/Quaternion`` (default: the identity, as in ROS 2)."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    """``geometry_msgs/msg/Pose``."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    """``geometry_msgs/msg/PoseWithCovariance``: row-major 6x6 over (x, y, z, rotX, rotY, rotZ)."""

    pose: Pose = field(default_factory=Pose)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/msg/Twist``."""

    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    """``geometry_msgs/msg/TwistWithCovariance``."""

    twist: Twist = field(default_factory=Twist)
    covariance: t.array[t.float64, 36] = field(default_factory=_zeros36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    """``nav_msgs/msg/Odometry``: pose in ``header.frame_id``, twist in ``child_frame_id``."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class NavSatStatus(IdlStruct, typename="sensor_msgs::msg::dds_::NavSatStatus_"):
    """``sensor_msgs/msg/NavSatStatus`` (status -1 no fix, 0 fix, 1 SBAS, 2 GBAS)."""

    STATUS_NO_FIX = -1
    STATUS_FIX = 0
    SERVICE_GPS = 1

    status: t.int8 = 0
    service: t.uint16 = 1


@dataclass
class NavSatFix(IdlStruct, typename="sensor_msgs::msg::dds_::NavSatFix_"):
    """``sensor_msgs/msg/NavSatFix``: WGS-84 latitude/longitude (deg), altitude (m)."""

    COVARIANCE_TYPE_UNKNOWN = 0
    COVARIANCE_TYPE_APPROXIMATED = 1
    COVARIANCE_TYPE_DIAGONAL_KNOWN = 2
    COVARIANCE_TYPE_KNOWN = 3

    header: Header = field(default_factory=Header)
    status: NavSatStatus = field(default_factory=NavSatStatus)
    latitude: t.float64 = 0.0
    longitude: t.float64 = 0.0
    altitude: t.float64 = 0.0
    position_covariance: t.array[t.float64, 9] = field(default_factory=_zeros9)
    position_covariance_type: t.uint8 = 0


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    """``sensor_msgs/msg/Imu``; clusterspace reads its orientation as the heading source.

    By ROS convention a covariance whose first element is -1 means "not provided".
    """

    header: Header = field(default_factory=Header)
    orientation: Quaternion = field(default_factory=Quaternion)
    orientation_covariance: t.array[t.float64, 9] = field(default_factory=_zeros9)
    angular_velocity: Vector3 = field(default_factory=Vector3)
    angular_velocity_covariance: t.array[t.float64, 9] = field(default_factory=_zeros9)
    linear_acceleration: Vector3 = field(default_factory=Vector3)
    linear_acceleration_covariance: t.array[t.float64, 9] = field(default_factory=_zeros9)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """``geometry_msgs/msg/TwistStamped`` (``cmd_vel`` of ROS 2 Jazzy's diff_drive_controller)."""

    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    """``geometry_msgs/msg/PoseStamped`` (RViz's "2D Goal Pose" publishes one on ``/goal_pose``)."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    """``geometry_msgs/msg/Transform``."""

    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    """``geometry_msgs/msg/TransformStamped``: ``child_frame_id`` in ``header.frame_id``."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    """``tf2_msgs/msg/TFMessage``, the type of ``/tf``."""

    transforms: t.sequence[TransformStamped] = field(default_factory=list)


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    """``sensor_msgs/msg/JointState``: named values (clusterspace: the cluster vector).

    ``name[i]`` names ``position[i]`` (and ``velocity[i]``); ``effort`` stays empty.
    """

    header: Header = field(default_factory=Header)
    name: t.sequence[str] = field(default_factory=list)
    position: t.sequence[t.float64] = field(default_factory=list)
    velocity: t.sequence[t.float64] = field(default_factory=list)
    effort: t.sequence[t.float64] = field(default_factory=list)


@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    """``std_msgs/msg/Bool``."""

    data: bool = False


def _zeros16() -> list[int]:
    return [0] * 16


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    """``rmw_dds_common/msg/Gid``: a DDS GUID (12-byte prefix + 4-byte entity id)."""

    data: t.array[t.uint8, 16] = field(default_factory=_zeros16)


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    """``rmw_dds_common/msg/NodeEntitiesInfo``: one ROS node and its readers and writers."""

    node_namespace: t.bounded_str[256] = "/"
    node_name: t.bounded_str[256] = ""
    reader_gid_seq: t.sequence[Gid] = field(default_factory=list)
    writer_gid_seq: t.sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(IdlStruct,
                              typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    """``rmw_dds_common/msg/ParticipantEntitiesInfo``, the type of ``ros_discovery_info``."""

    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: t.sequence[NodeEntitiesInfo] = field(default_factory=list)


# ----------------------------------------------------------------------------- conversions
def quaternion_from_yaw(yaw: float) -> Quaternion:
    """The quaternion of a rotation by ``yaw`` (rad, counter-clockwise from +x) about +z."""
    return Quaternion(0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def yaw_from_quaternion(q: Quaternion) -> float:
    """Yaw (rad, ENU, counter-clockwise from +x) of a quaternion, in (-pi, pi].

    Uses the z-y-x (yaw-pitch-roll) decomposition, so a small roll or pitch does not leak into
    the heading.
    """
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> Quaternion:
    """The unit quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (rad; REP-103 body axes in
    the ENU world), as ``q = qz(yaw) qy(pitch) qx(roll)`` with ``w >= 0``.

    Examples
    --------
    >>> q = quaternion_from_euler(0.0, 0.0, math.pi / 2)
    >>> [round(c, 6) for c in (q.x, q.y, q.z, q.w)]
    [0.0, 0.0, 0.707107, 0.707107]
    """
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    w = cr * cp * cy + sr * sp * sy
    if w < 0.0:  # q and -q are the same rotation: one sign, so equal poses give equal bytes
        x, y, z, w = -x, -y, -z, -w
    return Quaternion(x, y, z, w)


def rotation_from_quaternion(q: Quaternion):
    """The rotation matrix (numpy ``(3, 3)``) of a quaternion, normalised first.

    Raises
    ------
    ValueError
        If the quaternion is not finite or has (near) zero norm.
    """
    import numpy as np

    v = np.array([q.w, q.x, q.y, q.z], dtype=float)
    norm = float(np.sqrt(v @ v)) if np.all(np.isfinite(v)) else math.nan
    if not (math.isfinite(norm) and norm > 1e-9):
        raise ValueError(f"orientation: expected a finite non-zero quaternion, got "
                         f"({q.x}, {q.y}, {q.z}, {q.w})")
    w, x, y, z = v / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_from_quaternion(q: Quaternion) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` (rad) of a quaternion in the Z-Y-X convention of
    :func:`quaternion_from_euler`: pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi].

    The angles come from the quaternion's rotation matrix through
    :func:`clusterspace.models.robots3d.euler_angles` (one extraction for the whole project),
    so at pitch +-90 deg (gimbal lock, where only ``roll -+ yaw`` is defined) they are still
    finite and rebuild the same rotation.

    Examples
    --------
    >>> r, p, y = euler_from_quaternion(quaternion_from_euler(0.1, -0.2, 3.0))
    >>> [round(a, 9) for a in (r, p, y)]
    [0.1, -0.2, 3.0]
    """
    from clusterspace.models.robots3d import euler_angles

    roll, pitch, yaw = (float(a) for a in euler_angles(rotation_from_quaternion(q)))
    return roll, pitch, yaw


def stamp_from_seconds(seconds: float) -> Time:
    """A ``builtin_interfaces/Time`` from seconds since the epoch."""
    sec = math.floor(seconds)
    nanosec = min(round((seconds - sec) * 1e9), 999_999_999)
    return Time(int(sec), int(nanosec))


def stamp_to_seconds(stamp: Time) -> float:
    """Seconds since the epoch of a ``builtin_interfaces/Time``."""
    return stamp.sec + 1e-9 * stamp.nanosec
