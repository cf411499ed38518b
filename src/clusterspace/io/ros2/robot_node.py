"""One simulated robot as a ROS 2 driver over DDS: a process of ``clusterspace fleet``.

It behaves like a real robot driver:

- subscribes ``<ns>/cmd_vel`` (``geometry_msgs/Twist``, body frame, ROS 2 default QoS) and
  applies the latest command to the robot model; if no command arrives for ``timeout`` s
  (default 0.5 s) it stops (zero command), as real drivers do;
- integrates the *same* robot model as the simulator (``clusterspace.models.robots``) in
  wall-clock time at ``rate_hz`` (default 50 Hz; the model subdivides internally);
- samples the *same* sensor models (``clusterspace.models.sensors``) and publishes
  ``<ns>/fix`` (``sensor_msgs/NavSatFix``, geodetic about the configured origin, sensor-data
  QoS), ``<ns>/imu`` (``sensor_msgs/Imu``, orientation = compass heading as an ENU yaw,
  sensor-data QoS) and ``<ns>/odom`` (``nav_msgs/Odometry``, default QoS) at ``odom_hz``.

The odometry's twist is the odometry sensor's reading if the scenario has one (else the true
body velocity); its pose is dead-reckoned from those speeds if the scenario has an odometry
sensor, else the true pose (a simulator's "perfect odometry"). Header stamps are wall-clock
times (ROS time) of the measurement; frames follow REP-105: the odometry's ``frame_id`` is
``map`` for the true pose (the world ENU frame) or ``odom`` for a dead-reckoned one, its
``child_frame_id`` ``<ns>/base_link``.

Covariances follow ``diff_drive_controller``'s planar convention: 1e6 on the variables a
ground robot does not estimate (z, roll, pitch; ``linear.z``, ``angular.x``, ``angular.y``),
the model's variances elsewhere: for a true pose (1 cm)^2 and (0.01 rad)^2; for a
dead-reckoned pose (1 cm)^2 plus (2 % of the distance travelled)^2 and (0.01 rad)^2 plus
(1 % of it)^2 rad^2; for the twist the odometry sensor's sigma_v^2 and sigma_omega^2 (or
(1 cm/s)^2 and (0.01 rad/s)^2 for the true velocity), and 1e-9 on ``linear.y`` of a
differential-drive robot, which cannot slide sideways.

3-D robots (4-DOF multirotors and blimps, 6-DOF rigid bodies; :mod:`clusterspace.models.
robots3d`) take ``linear.x, y, z`` and ``angular.z`` (4-DOF; roll and pitch rates are
ignored, a blimp also ignores ``linear.y``) or the whole twist (6-DOF) in the body frame,
refuse a twist with a non-finite component or one beyond their limits (zero command, the
reason on stderr and in the log), and publish ``odom`` with the true 3-D pose (frame ``map``,
quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)``) and body twist, ``fix`` with the GPS3D fix's
altitude and ``imu`` with the AHRS attitude; barometer readings are not published.

Optionally the robot writes a JSON-lines log (``--log``): every received command, every
command timeout, and its true pose at 10 Hz (the ground truth a real robot lacks), with
wall-clock times (3-D robots: also ``vz, wx, wy`` of each command, ``"rejected"`` with the
reason of a refused one, and their body velocity beside the pose); the tests read it to see
what the robot received and did.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["RobotParts", "SimulatedRobotNode", "main"]


@dataclass
class RobotParts:
    """What one simulated robot is made of (from a scenario)."""

    robot: Any
    """A ``clusterspace.models.robots`` (or ``robots3d``) model with ``n = 1``."""
    sensors: list[Any]
    """``clusterspace.models.sensors`` models (GPS, Compass, Odometry), or
    ``clusterspace.models.sensors3d`` models (GPS3D, Barometer, AttitudeSensor)."""
    pose0: np.ndarray
    """Initial pose, ENU: (x, y, yaw); 4-DOF (x, y, z, yaw); 6-DOF (x, y, z, roll, pitch,
    yaw)."""
    rng: np.random.Generator
    gps_sigma: float = 0.0
    compass_sigma: float = 0.0
    """Heading sigma (planar compass; the AHRS yaw of a 3-D robot), rad."""
    gps_vertical_sigma: float = 0.0
    tilt_sigma: float = 0.0
    """The AHRS roll and pitch sigma of a 3-D robot, rad."""

    @property
    def dof(self) -> int:
        """Degrees of freedom of the pose: 3 (planar), 4 or 6."""
        return int(self.pose0.size)


def parts_from_scenario(scenario: Any, index: int) -> RobotParts:
    """The robot model, sensors and start pose of robot ``index`` of a scenario.

    Built by the scenario's own builders (``clusterspace.scenario.build.make_robot`` and
    ``make_sensors``), as the simulator builds them, so a fleet robot is the simulator's
    robot, one per process.
    """
    from clusterspace.scenario import build

    sc = build.as_scenario(scenario)
    cl = build.make_cluster(sc)
    if not 0 <= index < cl.n:
        raise ValueError(f"robot index: expected 0..{cl.n - 1}, got {index}")
    robot = build.make_robot(sc, 1)
    width = len(getattr(robot, "pose_names", ("x", "y", "yaw")))
    # where the simulator puts its robots: the nominal start off by [initial]'s placement error
    R0 = np.asarray(build.placed_poses(sc, cl), dtype=float).reshape(cl.n, width)
    sensors = build.make_sensors(sc)
    rng = np.random.default_rng(np.random.SeedSequence([int(sc.seed), 1000 + index]))
    kinds = {type(s).__name__: s for s in sensors}
    gps = kinds.get("GPS") or kinds.get("GPS3D")
    gps_sigma = float(getattr(gps, "sigma", getattr(gps, "sigma_m", 0.0))) if gps else 0.0
    gps_vertical = float(getattr(gps, "vertical_sigma_m", 0.0)) if gps else 0.0
    if "AttitudeSensor" in kinds:
        heading = float(kinds["AttitudeSensor"].sigma_yaw_rad)
        tilt = float(kinds["AttitudeSensor"].sigma_roll_pitch_rad)
    else:
        heading = float(getattr(kinds.get("Compass"), "sigma_rad", 0.0))
        tilt = 0.0
    return RobotParts(robot, list(sensors), R0[index].copy(), rng, gps_sigma, heading,
                      gps_vertical, tilt)


def _diagonal_covariance(variances) -> list[float]:
    """Row-major 6x6 diagonal over (x, y, z, rotX, rotY, rotZ)."""
    cov = [0.0] * 36
    for i, v in enumerate(variances):
        cov[7 * i] = float(v)
    return cov


def _planar_covariance(x_var: float, y_var: float, yaw_var: float) -> list[float]:
    """Row-major 6x6 diagonal over (x, y, z, rotX, rotY, rotZ); 1e6 where a ground robot
    estimates nothing (z, roll, pitch)."""
    return _diagonal_covariance((x_var, y_var, 1e6, 1e6, 1e6, yaw_var))


def _spatial_covariance(dof: int, lin_var: float, ang_var: float,
                        no_sideways: bool = False) -> list[float]:
    """6x6 diagonal of a 3-D robot's pose or twist: 1e6 on roll and pitch of a 4-DOF robot
    (not estimated), 1e-9 on the lateral speed of one without sideways thrust (a blimp)."""
    tilt = ang_var if dof == 6 else 1e6
    lateral = 1e-9 if no_sideways else lin_var
    return _diagonal_covariance((lin_var, lateral, lin_var, tilt, tilt, ang_var))


class SimulatedRobotNode:
    """A simulated robot behind ROS 2 topics (see the module docstring).

    Parameters
    ----------
    parts : RobotParts
    endpoints : RobotEndpoints
    origin : GeoOrigin
    timeout : float
        Stop when no command arrived for this long, s.
    rate_hz, odom_hz : float
        Integration loop rate and odometry publishing rate.
    log : file-like, optional
        Receives one JSON line per received command.
    frame_prefix : str
        Prefix of the robot's frames (its namespace without the leading slash).
    """

    def __init__(self, parts: RobotParts, endpoints, origin, *, timeout: float = 0.5,
                 rate_hz: float = 50.0, odom_hz: float = 20.0, log=None,
                 frame_prefix: str = "") -> None:
        self.parts = parts
        self.ep = endpoints
        self.origin = origin
        self.timeout = float(timeout)
        self.rate_hz = float(rate_hz)
        self.odom_period = 1.0 / float(odom_hz)
        self.log = log
        self.base_frame = f"{frame_prefix}/base_link" if frame_prefix else "base_link"
        self.dof = parts.dof
        self.state = parts.robot.initial_state(parts.pose0.reshape(1, self.dof))
        self.k = len(parts.robot.command_names)
        self.command_names = tuple(parts.robot.command_names)
        if self.dof == 3:
            self.bounds = None  # planar models apply their own limits (the controller clamps)
        else:
            from clusterspace.io.ros2.transport import VelocityBounds

            self.bounds = VelocityBounds.for_robot_model(parts.robot)
        self.rejected_commands = 0
        self.cmd = np.zeros((1, self.k))
        self.last_cmd_time = -math.inf
        self.stopped_by_timeout = True
        self.has_odometry_sensor = any(type(s).__name__ == "Odometry" for s in parts.sensors)
        self.dr_pose = parts.pose0.astype(float).copy()  # dead-reckoned pose
        self.odo_twist = np.zeros(3)  # (vx, vy, omega) latest odometry reading
        self.distance = 0.0  # travelled by the dead-reckoned pose, m (its uncertainty grows)
        odo = next((s for s in parts.sensors if type(s).__name__ == "Odometry"), None)
        sv = float(getattr(odo, "sigma_v", 0.01) or 0.01)
        sw = float(getattr(odo, "sigma_omega", 0.01) or 0.01)
        vy_var = sv**2 if self.k == 3 else 1e-9
        self.twist_covariance = _planar_covariance(sv**2, vy_var, sw**2)
        if self.dof != 3:  # the true body velocity
            self.twist_covariance = _spatial_covariance(
                self.dof, 1e-4, 1e-4, no_sideways="vy" not in self.command_names)
        self.next_odom = 0.0
        self.next_pose_log = 0.0
        self.running = True
        self.exit_with_parent = False

    # ------------------------------------------------------------------ commands
    def twist_to_command(self, tw) -> tuple[np.ndarray, str | None]:
        """The robot model's command for a received ``Twist``, and why it was rejected.

        A planar robot takes ``linear.x`` (``linear.y`` if holonomic) and ``angular.z``. A
        4-DOF robot takes ``linear.x``, ``linear.y`` (not a blimp, which has no sideways
        thrust), ``linear.z`` and ``angular.z``; it ignores roll and pitch rates
        (``angular.x``, ``angular.y``), which its autopilot keeps at zero. A 6-DOF robot
        takes all six. A twist with any non-finite component, or (3-D robots) a component
        beyond the robot's limits, is rejected: the command is zero (the robot stops) and
        the reason names the field and the bound.
        """
        lin = (float(tw.linear.x), float(tw.linear.y), float(tw.linear.z))
        ang = (float(tw.angular.x), float(tw.angular.y), float(tw.angular.z))
        if self.bounds is not None:
            reason = self.bounds.violation(lin, ang)
        else:
            bad = next((f"{v}.{a} = {c}" for v, vec in (("linear", lin), ("angular", ang))
                        for a, c in zip("xyz", vec, strict=True) if not math.isfinite(c)), None)
            reason = None if bad is None else f"{bad}: expected a finite number"
        if reason is not None:
            return np.zeros((1, self.k)), reason  # a driver refuses garbage: stop
        from clusterspace.io.ros2.plant import TWIST_FIELDS

        vec = {"linear": lin, "angular": ang}
        row = [vec[which][k] for which, k in (TWIST_FIELDS[c] for c in self.command_names)]
        return np.array([row]), None

    def _receive(self, wall: float, now: float) -> None:
        # ``now`` is the loop's clock (monotonic s) at the step just taken, not the clock when
        # the message is read: a process frozen between the two would otherwise date a command
        # after its stall and let the next step integrate the whole stall with it.
        for tw in self.ep.take_commands():
            self.cmd, reason = self.twist_to_command(tw)
            self.last_cmd_time = now
            self.stopped_by_timeout = False
            if reason is not None:
                self.rejected_commands += 1
                print(f"robot {self.base_frame}: cmd_vel rejected ({reason}); stopping",
                      file=sys.stderr, flush=True)
            if self.log is not None:
                entry = {"wall": wall, "vx": tw.linear.x, "vy": tw.linear.y, "wz": tw.angular.z}
                if self.dof != 3:
                    entry.update(vz=tw.linear.z, wx=tw.angular.x, wy=tw.angular.y)
                if reason is not None:
                    entry["rejected"] = reason
                self.log.write(json.dumps(entry) + "\n")
        if now - self.last_cmd_time > self.timeout and not self.stopped_by_timeout:
            self.cmd = np.zeros((1, self.k))
            self.stopped_by_timeout = True
            if self.log is not None:
                self.log.write(json.dumps({"wall": wall, "timeout": True}) + "\n")

    # ------------------------------------------------------------------ publishing
    def _header(self, t_wall: float, frame: str):
        from clusterspace.io.ros2.msgs import Header, stamp_from_seconds

        return Header(stamp_from_seconds(t_wall), frame)

    def _publish(self, m, wall0: float) -> None:
        from clusterspace.io.ros2 import msgs
        from clusterspace.models import sensors as S

        t_wall = wall0 + m.t
        if isinstance(m, S.GPSFix):
            lat, lon, alt = self.origin.to_geodetic(m.x, m.y, 0.0)
            var = self.parts.gps_sigma**2
            self.ep.publish("fix", msgs.NavSatFix(
                self._header(t_wall, "gps"), msgs.NavSatStatus(0, 1), lat, lon, alt,
                [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 4.0 * var],
                msgs.NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN))
        elif isinstance(m, S.CompassReading):
            var = self.parts.compass_sigma**2
            self.ep.publish("imu", msgs.Imu(
                self._header(t_wall, self.base_frame), msgs.quaternion_from_yaw(m.yaw),
                [1e6, 0.0, 0.0, 0.0, 1e6, 0.0, 0.0, 0.0, var],
                msgs.Vector3(), [-1.0] + [0.0] * 8, msgs.Vector3(), [-1.0] + [0.0] * 8))
        elif isinstance(m, S.OdometryReading):
            self.odo_twist = np.array([m.v, getattr(m, "vy", 0.0), m.omega])
        else:
            self._publish_3d(m, t_wall)

    def _publish_3d(self, m, t_wall: float) -> None:
        """A 3-D sensor reading on ``fix`` (GPS3D: altitude = ENU up about the origin) or
        ``imu`` (AHRS: the quaternion of roll, pitch, yaw); barometer readings have no topic."""
        from clusterspace.io.ros2 import msgs
        from clusterspace.models import sensors3d as S3

        if isinstance(m, S3.GPSFix3D):
            lat, lon, alt = self.origin.to_geodetic(m.x, m.y, m.z)
            h, v = self.parts.gps_sigma**2, self.parts.gps_vertical_sigma**2
            self.ep.publish("fix", msgs.NavSatFix(
                self._header(t_wall, "gps"), msgs.NavSatStatus(0, 1), lat, lon, alt,
                [h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v],
                msgs.NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN))
        elif isinstance(m, S3.AttitudeReading):
            t, yv = self.parts.tilt_sigma**2, self.parts.compass_sigma**2
            self.ep.publish("imu", msgs.Imu(
                self._header(t_wall, self.base_frame),
                msgs.quaternion_from_euler(m.roll, m.pitch, m.yaw),
                [t, 0.0, 0.0, 0.0, t, 0.0, 0.0, 0.0, yv],
                msgs.Vector3(), [-1.0] + [0.0] * 8, msgs.Vector3(), [-1.0] + [0.0] * 8))

    def _publish_odom_3d(self, t_wall: float) -> None:
        """The true 3-D pose (frame ``map``) and body-frame twist (a simulator's perfect
        odometry; 3-D robots have no odometry sensor model)."""
        from clusterspace.io.ros2 import msgs

        pose = [float(c) for c in self.state.pose[0]]
        vel = [float(c) for c in self.state.velocity[0]]
        if self.dof == 4:  # (x, y, z, yaw); velocity (vx, vy, vz, yaw_rate) in the yawed
            # frame, which is the body frame of a level robot
            roll = pitch = 0.0
            yaw = pose[3]
            lin, ang = vel[:3], [0.0, 0.0, vel[3]]
        else:
            roll, pitch, yaw = pose[3:]
            lin, ang = vel[:3], vel[3:]
        self.ep.publish("odom", msgs.Odometry(
            self._header(t_wall, "map"), self.base_frame,
            msgs.PoseWithCovariance(
                msgs.Pose(msgs.Point(*pose[:3]), msgs.quaternion_from_euler(roll, pitch, yaw)),
                _spatial_covariance(self.dof, 1e-4, 1e-4)),
            msgs.TwistWithCovariance(msgs.Twist(msgs.Vector3(*lin), msgs.Vector3(*ang)),
                                     self.twist_covariance)))

    def _publish_odom(self, t_wall: float, dt: float) -> None:
        from clusterspace.io.ros2 import msgs

        if self.dof != 3:
            self._publish_odom_3d(t_wall)
            return
        if self.has_odometry_sensor:
            vx, vy, w = self.odo_twist
            # Dead reckoning from the odometry readings, as a wheel-odometry driver does.
            th = self.dr_pose[2] + 0.5 * dt * w
            self.dr_pose[0] += dt * (math.cos(th) * vx - math.sin(th) * vy)
            self.dr_pose[1] += dt * (math.sin(th) * vx + math.cos(th) * vy)
            self.dr_pose[2] = math.remainder(self.dr_pose[2] + dt * w, 2 * math.pi)
            self.distance += dt * math.hypot(vx, vy)
            x, y, yaw = self.dr_pose
            xy_var = 1e-4 + (0.02 * self.distance) ** 2
            pose_cov = _planar_covariance(xy_var, xy_var, 1e-4 + (0.01 * self.distance) ** 2)
            frame = "odom"  # dead reckoning: drifts from the world frame it started in
        else:
            x, y, yaw = (float(c) for c in self.state.pose[0])
            vx, vy, w = (float(c) for c in self.state.velocity[0])
            frame = "map"  # the simulator's ground truth, in the world (ENU) frame
            pose_cov = _planar_covariance(1e-4, 1e-4, 1e-4)
        self.ep.publish("odom", msgs.Odometry(
            self._header(t_wall, frame), self.base_frame,
            msgs.PoseWithCovariance(msgs.Pose(msgs.Point(x, y, 0.0), msgs.quaternion_from_yaw(yaw)),
                                    pose_cov),
            msgs.TwistWithCovariance(msgs.Twist(msgs.Vector3(vx, vy, 0.0),
                                                msgs.Vector3(0.0, 0.0, w)),
                                     self.twist_covariance)))

    # ------------------------------------------------------------------ loop
    def run(self, duration: float | None = None) -> None:
        """Run until :attr:`running` is cleared (a signal) or ``duration`` s pass."""
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        wall0 = time.time()
        t_prev = 0.0
        last_odom = 0.0
        tick = 0
        parent = os.getppid() if self.exit_with_parent else None
        while self.running:
            t = time.monotonic() - t0
            if duration is not None and t >= duration:
                break
            if parent is not None and tick % 25 == 0 and os.getppid() != parent:
                break  # the fleet that started us is gone: do not run on as an orphan
            dt = t - t_prev
            if dt > 0:
                # The command in force since the last step holds until its timeout, then the
                # robot is commanded to stop; commands that arrived meanwhile act from now on.
                # So a stalled loop (a loaded machine) never integrates its stall with a
                # newer command, nor with an old one past its timeout.
                deadline = self.last_cmd_time - t0 + self.timeout
                held = min(dt, max(0.0, deadline - t_prev))
                if held > 0:
                    self.state = self.parts.robot.step(self.state, self.cmd, held)
                if dt - held > 0:
                    self.state = self.parts.robot.step(self.state, 0.0 * self.cmd, dt - held)
            t_prev = t
            self._receive(wall0 + t, t0 + t)
            for sensor in self.parts.sensors:
                for m in sensor.poll(t, self.state.pose, self.state.velocity, self.parts.rng):
                    self._publish(m, wall0)
            if t >= self.next_odom:
                self._publish_odom(wall0 + t, t - last_odom)
                last_odom = t
                self.next_odom += self.odom_period
                if self.next_odom < t:
                    self.next_odom = t + self.odom_period
            if self.log is not None and t >= self.next_pose_log:
                pose = [float(c) for c in self.state.pose[0]]
                entry = {"wall": wall0 + t, "pose": pose}
                if self.dof != 3:
                    entry["velocity"] = [float(c) for c in self.state.velocity[0]]
                self.log.write(json.dumps(entry) + "\n")
                self.next_pose_log = max(self.next_pose_log + 0.1, t)
            tick += 1
            delay = t0 + tick * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                tick = int((time.monotonic() - t0) / period)  # fell behind: skip, don't burst


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m clusterspace.io.ros2.robot_node",
                                description="One simulated robot speaking ROS 2 over DDS.")
    p.add_argument("scenario", help="bundled scenario name or TOML path")
    p.add_argument("--index", type=int, required=True, help="robot index (0-based)")
    p.add_argument("--namespace", required=True, help="ROS 2 namespace, e.g. /robot1")
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--origin", default=None, help="LAT,LON[,ALT] of the local ENU origin")
    p.add_argument("--timeout", type=float, default=0.5, help="command timeout, s")
    p.add_argument("--rate", type=float, default=50.0, help="integration loop rate, Hz")
    p.add_argument("--odom-rate", type=float, default=20.0, help="odometry rate, Hz")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop when the parent process (the fleet) goes away")
    p.add_argument("--log", default=None,
                   help="JSON-lines log: received commands, timeouts, true pose at 10 Hz")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from clusterspace.io.ros2.config import ensure_dds_config, resolve_domain_id
    from clusterspace.io.ros2.conventions import normalize_namespace
    from clusterspace.io.ros2.geo import parse_origin
    from clusterspace.io.ros2.transport import RobotEndpoints

    ensure_dds_config()
    ns = normalize_namespace(args.namespace)
    parts = parts_from_scenario(args.scenario, args.index)
    kinds = {type(s).__name__ for s in parts.sensors}
    topics = ["odom"] + (["fix"] if kinds & {"GPS", "GPS3D"} else []) \
        + (["imu"] if kinds & {"Compass", "AttitudeSensor"} else [])
    ep = RobotEndpoints(ns, resolve_domain_id(args.domain_id), publish=topics)
    log = open(args.log, "a", buffering=1) if args.log else None
    node = SimulatedRobotNode(parts, ep, parse_origin(args.origin), timeout=args.timeout,
                              rate_hz=args.rate, odom_hz=args.odom_rate, log=log,
                              frame_prefix=ns.lstrip("/"))
    node.exit_with_parent = args.exit_with_parent

    def stop(signum, frame):
        node.running = False

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    print(f"robot {args.index} on {ns}: publishing {topics}, domain {args.domain_id}",
          file=sys.stderr, flush=True)
    try:
        node.run(args.duration)
    finally:
        ep.close()
        if log is not None:
            log.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
