"""A stock rclpy unicycle robot: ``cmd_vel`` in, ``odom``, ``fix`` and ``imu`` out.

Runs with the rclpy virtualenv's Python (no clusterspace import). Usage::

    rclpy_unicycle.py NAMESPACE X Y YAW_DEG LOG [--stamped] [--timeout 0.5]

Integrates an ideal unicycle on a 50 Hz rclpy timer from the latest command (zero when none
came for the timeout, as drivers do); publishes ``nav_msgs/Odometry`` (frame ``map``, child
``<ns>/base_link``, default QoS), ``sensor_msgs/NavSatFix`` and ``sensor_msgs/Imu``
(sensor-data QoS) at 10 Hz, the fix about the origin 37.3496,
-121.9390, 20 m (clusterspace's default) on WGS-84's local radii of curvature. Writes JSON
lines to LOG: every received command (with the TwistStamped header when ``--stamped``) and
the pose at 10 Hz, with wall-clock times.
"""

import argparse
import json
import math
import time

import rclpy
import rclpy.executors
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus

LAT0, LON0, ALT0 = 37.3496, -121.9390, 20.0
A, E2 = 6378137.0, 6.69437999014e-3


def to_geodetic(x: float, y: float) -> tuple[float, float]:
    phi = math.radians(LAT0)
    s = 1.0 - E2 * math.sin(phi) ** 2
    m = A * (1.0 - E2) / s**1.5  # meridian radius
    n = A / math.sqrt(s)  # prime vertical radius
    lon = LON0 + math.degrees(x / ((n + ALT0) * math.cos(phi)))
    return LAT0 + math.degrees(y / (m + ALT0)), lon


def stamp(node, t: float):
    msg = node.get_clock().now().to_msg()
    msg.sec, msg.nanosec = int(t), int((t - int(t)) * 1e9)
    return msg


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("namespace")
    p.add_argument("x", type=float)
    p.add_argument("y", type=float)
    p.add_argument("yaw_deg", type=float)
    p.add_argument("log")
    p.add_argument("--stamped", action="store_true")
    p.add_argument("--timeout", type=float, default=0.5)
    a = p.parse_args()
    ns = a.namespace.strip("/")
    rclpy.init()
    node = Node("unicycle", namespace="/" + ns)
    x, y, th = a.x, a.y, math.radians(a.yaw_deg)
    cmd = [0.0, 0.0]
    last_cmd = -math.inf
    log = open(a.log, "a", buffering=1)

    def on_cmd(m) -> None:
        nonlocal last_cmd
        tw = m.twist if a.stamped else m
        cmd[:] = [tw.linear.x, tw.angular.z]
        last_cmd = time.monotonic()
        rec = {"wall": time.time(), "vx": tw.linear.x, "vy": tw.linear.y, "wz": tw.angular.z}
        if a.stamped:
            rec["stamp"] = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            rec["frame_id"] = m.header.frame_id
        log.write(json.dumps(rec) + "\n")

    node.create_subscription(TwistStamped if a.stamped else Twist, "cmd_vel", on_cmd, 10)
    odom = node.create_publisher(Odometry, "odom", 10)
    fix = node.create_publisher(NavSatFix, "fix", qos_profile_sensor_data)
    imu = node.create_publisher(Imu, "imu", qos_profile_sensor_data)
    state = {"k": 0, "t": time.monotonic()}

    def step() -> None:
        nonlocal x, y, th
        t = time.monotonic()
        dt, state["t"] = t - state["t"], t  # the timer's actual period (a loaded machine)
        k = state["k"]
        state["k"] += 1
        if t - last_cmd > a.timeout:
            cmd[:] = [0.0, 0.0]
        v, w = cmd
        th_mid = th + 0.5 * dt * w
        x += dt * v * math.cos(th_mid)
        y += dt * v * math.sin(th_mid)
        th = math.remainder(th + dt * w, 2 * math.pi)
        now = time.time()
        q = (0.0, 0.0, math.sin(th / 2), math.cos(th / 2))
        if k % 5 == 0:
            o = Odometry()
            o.header.stamp, o.header.frame_id = stamp(node, now), "map"
            o.child_frame_id = f"{ns}/base_link"
            o.pose.pose.position.x, o.pose.pose.position.y = x, y
            o.pose.pose.orientation.z, o.pose.pose.orientation.w = q[2], q[3]
            for i, var in enumerate((1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-4)):
                o.pose.covariance[7 * i] = var
                o.twist.covariance[7 * i] = (1e-4, 1e-9, 1e6, 1e6, 1e6, 1e-4)[i]
            o.twist.twist.linear.x, o.twist.twist.angular.z = v, w
            odom.publish(o)
            f = NavSatFix()
            f.header.stamp, f.header.frame_id = stamp(node, now), f"{ns}/gps"
            f.status.status, f.status.service = NavSatStatus.STATUS_FIX, 1
            f.latitude, f.longitude = to_geodetic(x, y)
            f.altitude = ALT0
            f.position_covariance = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 4e-4]
            f.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
            fix.publish(f)
            m = Imu()
            m.header.stamp, m.header.frame_id = stamp(node, now), f"{ns}/base_link"
            m.orientation.z, m.orientation.w = q[2], q[3]
            m.orientation_covariance = [1e6, 0.0, 0.0, 0.0, 1e6, 0.0, 0.0, 0.0, 1e-4]
            m.angular_velocity_covariance[0] = -1.0
            m.linear_acceleration_covariance[0] = -1.0
            imu.publish(m)
            log.write(json.dumps({"wall": now, "pose": [x, y, th]}) + "\n")

    node.create_timer(0.02, step)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        log.close()


if __name__ == "__main__":
    main()
