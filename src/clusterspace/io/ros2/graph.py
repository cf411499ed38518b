"""clusterspace as a node of the ROS 2 graph (``/clusterspace`` in ``ros2 node list``).

A ROS 2 node is not a DDS entity: every rmw publishes, per DDS participant, which nodes live
in it and which DDS readers and writers belong to each node, on the DDS topic
``ros_discovery_info`` (type ``rmw_dds_common/msg/ParticipantEntitiesInfo``; reliable,
transient local, keep last 1, so a late joiner gets the latest). ROS tools
(``ros2 node list``, ``ros2 topic info --verbose``, ``rclpy.Node.get_node_names_and_namespaces``)
read it and show endpoints of participants that never announce themselves under
``_CREATED_BY_BARE_DDS_APP_``. :class:`GraphPresence` makes the announcement for one
participant and one node, and repeats it whenever the node's endpoints change.

Gids are the DDS GUIDs (16 bytes: 12-byte prefix, 4-byte entity id) of the participant and
of each endpoint, as rmw_fastrtps_cpp and rmw_cyclonedds_cpp fill them.
"""

from __future__ import annotations

from collections.abc import Iterable

from clusterspace.io.ros2.conventions import normalize_namespace

__all__ = ["DISCOVERY_TOPIC", "GraphPresence", "gid_of"]

DISCOVERY_TOPIC = "ros_discovery_info"


def gid_of(entity) -> list[int]:
    """The ``rmw_dds_common/Gid`` bytes of a Cyclone DDS entity (its GUID)."""
    return list(entity.guid.bytes)


def _discovery_qos():
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.util import duration

    return Qos(
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


class GraphPresence:
    """Announce one ROS node living in a Cyclone DDS participant.

    Parameters
    ----------
    dp : cyclonedds.domain.DomainParticipant
        The participant whose readers and writers make up the node.
    name : str
        The node's name (default ``clusterspace``).
    namespace : str
        The node's namespace (default ``/``).

    Examples
    --------
    >>> presence = GraphPresence(dp)                       # doctest: +SKIP
    >>> presence.announce(readers=[r1, r2], writers=[w1])  # doctest: +SKIP
    """

    def __init__(self, dp, name: str = "clusterspace", namespace: str = "/") -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        from clusterspace.io.ros2 import msgs

        if not name or not name.replace("_", "a").isalnum() or name[0].isdigit():
            raise ValueError(f"node name: expected a ROS 2 name token, got {name!r}")
        self.name = name
        self.namespace = normalize_namespace(namespace) or "/"
        self.dp = dp
        qos = _discovery_qos()
        topic = Topic(dp, DISCOVERY_TOPIC, msgs.ParticipantEntitiesInfo, qos=qos)
        self._writer = DataWriter(dp, topic, qos=qos)
        self._readers: list = []
        self._writers: list = [self._writer]

    def announce(self, readers: Iterable = (), writers: Iterable = ()) -> None:
        """Add endpoints to the node and publish the participant's entities again."""
        from clusterspace.io.ros2 import msgs

        self._readers.extend(readers)
        self._writers.extend(writers)
        node = msgs.NodeEntitiesInfo(
            self.namespace, self.name,
            [msgs.Gid(gid_of(r)) for r in self._readers],
            [msgs.Gid(gid_of(w)) for w in self._writers])
        self._writer.write(msgs.ParticipantEntitiesInfo(msgs.Gid(gid_of(self.dp)), [node]))
