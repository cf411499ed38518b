"""ROS 2 naming and QoS conventions on DDS, so clusterspace interoperates with ROS 2 nodes.

Topic names
    A ROS 2 topic ``/robot1/cmd_vel`` is the DDS topic ``rt/robot1/cmd_vel`` (``rt`` = ROS
    topic prefix, leading slash dropped). :func:`dds_topic` forms it from a namespace and a
    relative name, following ROS 2's name rules.

QoS (as rmw_cyclonedds sets them)
    :func:`default_qos` is ROS 2's default profile (``rmw_qos_profile_default``): reliable,
    volatile, keep last 10. :func:`sensor_data_qos` is ``rmw_qos_profile_sensor_data``: best
    effort, volatile, keep last 5. Both announce XCDR1 (plain CDR), the representation ROS 2
    uses. A best-effort reader matches a reliable writer, not the other way round, so
    clusterspace *publishes* with the default profile (a ROS subscriber with either profile
    receives it) and *subscribes to state* with the sensor-data profile (it then receives state
    from drivers that publish with either profile, as many GPS and IMU drivers use the
    sensor-data profile).
"""

from __future__ import annotations

import re

__all__ = [
    "dds_topic",
    "default_qos",
    "normalize_namespace",
    "ros_topic",
    "sensor_data_qos",
]

_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def normalize_namespace(ns: str) -> str:
    """A ROS 2 namespace in canonical form: ``""`` (root) or ``"/a/b"``.

    Raises
    ------
    ValueError
        If ``ns`` is not a valid ROS 2 namespace (tokens of letters, digits and underscores,
        not starting with a digit, separated by single slashes).
    """
    if not isinstance(ns, str):
        raise ValueError(f"namespace: expected a string, got {type(ns).__name__}")
    stripped = ns.strip().strip("/")
    if not stripped:
        return ""
    tokens = stripped.split("/")
    for tok in tokens:
        if not _TOKEN.match(tok) or "__" in tok:
            raise ValueError(
                f"namespace {ns!r}: token {tok!r} is not a valid ROS 2 name token "
                "(letters, digits, single underscores, not starting with a digit)"
            )
    return "/" + "/".join(tokens)


def ros_topic(namespace: str, name: str) -> str:
    """The fully qualified ROS 2 topic name, e.g. ``ros_topic("robot1", "cmd_vel")``."""
    if not _TOKEN.match(name):
        raise ValueError(f"topic name {name!r}: expected one ROS 2 name token")
    return f"{normalize_namespace(namespace)}/{name}"


def dds_topic(namespace: str, name: str) -> str:
    """The DDS topic name ROS 2 uses for ``namespace/name``: ``rt/robot1/cmd_vel``."""
    return "rt" + ros_topic(namespace, name)


def default_qos():
    """ROS 2's default QoS profile: reliable, volatile, keep last 10, XCDR1."""
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(10),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


def sensor_data_qos():
    """ROS 2's sensor-data QoS profile: best effort, volatile, keep last 5, XCDR1."""
    from cyclonedds.qos import Policy, Qos

    return Qos(
        Policy.Reliability.BestEffort,
        Policy.Durability.Volatile,
        Policy.History.KeepLast(5),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
