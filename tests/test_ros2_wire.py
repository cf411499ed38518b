"""The bytes clusterspace puts on the wire are ROS 2's CDR encoding (checked with rosbags)."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from clusterspace.io.ros2 import msgs
from clusterspace.io.ros2.conventions import dds_topic, normalize_namespace
from ros2_support import SCRIPTS, Procs, fresh_domain, loopback_env, wait_for

sys.path.insert(0, str(SCRIPTS))
from samples import odometry_sample, twist_sample

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def ros_twist(m: msgs.Twist):
    V = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](V(m.linear.x, m.linear.y, m.linear.z),
                                        V(m.angular.x, m.angular.y, m.angular.z))


def ros_odometry(m: msgs.Odometry):
    p, q = m.pose.pose.position, m.pose.pose.orientation
    return T["nav_msgs/msg/Odometry"](
        T["std_msgs/msg/Header"](
            T["builtin_interfaces/msg/Time"](m.header.stamp.sec, m.header.stamp.nanosec),
            m.header.frame_id),
        m.child_frame_id,
        T["geometry_msgs/msg/PoseWithCovariance"](
            T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](p.x, p.y, p.z),
                                        T["geometry_msgs/msg/Quaternion"](q.x, q.y, q.z, q.w)),
            np.array(m.pose.covariance, dtype=np.float64)),
        T["geometry_msgs/msg/TwistWithCovariance"](
            ros_twist(m.twist.twist), np.array(m.twist.covariance, dtype=np.float64)),
    )


def rosbags_bytes(msg, typename: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, typename))


def test_type_names_are_ros2_dds_names():
    assert msgs.Twist.__idl_typename__ == "geometry_msgs::msg::dds_::Twist_"
    assert msgs.Odometry.__idl_typename__ == "nav_msgs::msg::dds_::Odometry_"
    assert msgs.NavSatFix.__idl_typename__ == "sensor_msgs::msg::dds_::NavSatFix_"
    assert msgs.Imu.__idl_typename__ == "sensor_msgs::msg::dds_::Imu_"
    assert dds_topic("/robot1", "cmd_vel") == "rt/robot1/cmd_vel"
    assert dds_topic("fleet/r2/", "odom") == "rt/fleet/r2/odom"
    assert dds_topic("", "odom") == "rt/odom"
    with pytest.raises(ValueError, match="namespace"):
        normalize_namespace("/robot 1")
    with pytest.raises(ValueError, match="namespace"):
        normalize_namespace("/1robot")


def test_serialize_equals_rosbags_cdr_twist_and_odometry():
    tw = twist_sample()
    assert tw.serialize() == rosbags_bytes(ros_twist(tw), "geometry_msgs/msg/Twist")
    od = odometry_sample()
    assert od.serialize() == rosbags_bytes(ros_odometry(od), "nav_msgs/msg/Odometry")
    # And back: rosbags' bytes decode to the same message in clusterspace's types.
    assert msgs.Odometry.deserialize(rosbags_bytes(ros_odometry(od), "nav_msgs/msg/Odometry")) == od


def test_serialize_equals_rosbags_cdr_navsatfix_and_imu():
    fix = msgs.NavSatFix(msgs.Header(msgs.Time(5, 6), "gps"), msgs.NavSatStatus(0, 1),
                         37.3496, -121.939, 20.5, [0.81**2, 0, 0, 0, 0.81**2, 0, 0, 0, 4.0], 2)
    rfix = T["sensor_msgs/msg/NavSatFix"](
        T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](5, 6), "gps"),
        T["sensor_msgs/msg/NavSatStatus"](0, 1), 37.3496, -121.939, 20.5,
        np.array(fix.position_covariance), 2)
    assert fix.serialize() == rosbags_bytes(rfix, "sensor_msgs/msg/NavSatFix")
    q = msgs.quaternion_from_yaw(-2.0)
    imu = msgs.Imu(msgs.Header(msgs.Time(7, 8), "imu"), q, [0.01] + [0.0] * 8,
                   msgs.Vector3(), [-1.0] + [0.0] * 8, msgs.Vector3(0, 0, 9.81), [-1.0] + [0.0] * 8)
    V = T["geometry_msgs/msg/Vector3"]
    rimu = T["sensor_msgs/msg/Imu"](
        T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](7, 8), "imu"),
        T["geometry_msgs/msg/Quaternion"](q.x, q.y, q.z, q.w), np.array(imu.orientation_covariance),
        V(0.0, 0.0, 0.0), np.array(imu.angular_velocity_covariance), V(0.0, 0.0, 9.81),
        np.array(imu.linear_acceleration_covariance))
    assert imu.serialize() == rosbags_bytes(rimu, "sensor_msgs/msg/Imu")
    assert math.isclose(msgs.yaw_from_quaternion(q), -2.0, abs_tol=1e-12)


def test_bytes_received_from_another_process_equal_rosbags_cdr(tmp_path, monkeypatch):
    """A real reader receives, over loopback, exactly ROS 2's CDR bytes from a real writer."""
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from clusterspace.io.ros2.conventions import sensor_data_qos
    from clusterspace.io.ros2.transport import participant

    captured: dict[str, list[bytes]] = {"twist": [], "odom": []}
    # The reader hands the received serialized payload to the type's deserialize(): record it.
    for key, cls in (("twist", msgs.Twist), ("odom", msgs.Odometry)):
        original = cls.deserialize.__func__

        def capture(klass, data, *a, _orig=original, _key=key, **k):
            captured[_key].append(bytes(data))
            return _orig(klass, data, *a, **k)

        monkeypatch.setattr(cls, "deserialize", classmethod(capture))

    domain = fresh_domain()
    procs = Procs()
    dp = participant(domain)
    try:
        q = sensor_data_qos()
        rt = DataReader(dp, Topic(dp, dds_topic("wire", "cmd_vel"), msgs.Twist, qos=q), qos=q)
        ro = DataReader(dp, Topic(dp, dds_topic("wire", "odom"), msgs.Odometry, qos=q), qos=q)
        procs.start([str(SCRIPTS / "publish_samples.py"), str(domain)], tmp_path / "pub.log")
        got_tw, got_od = [], []

        def both():
            got_tw.extend(rt.take(N=10))
            got_od.extend(ro.take(N=10))
            return got_tw and got_od

        assert wait_for(both, 20.0), (tmp_path / "pub.log").read_text()
    finally:
        procs.close()
        del dp
    assert got_tw[0] == twist_sample() and got_od[0] == odometry_sample()
    assert captured["twist"][0] == rosbags_bytes(ros_twist(twist_sample()),
                                                 "geometry_msgs/msg/Twist")
    assert captured["odom"][0] == rosbags_bytes(ros_odometry(odometry_sample()),
                                                "nav_msgs/msg/Odometry")
