"""The cluster as ROS 2 topics: watch it, command it and stop it from any ROS node.

Published each servo tick (default QoS: reliable, volatile, keep last 10), names relative
to the cluster namespace (default ``/cluster``):

=========================== ============================= ===================================
topic                       type                          content
=========================== ============================= ===================================
``cluster/estimated_pose``  ``geometry_msgs/PoseStamped`` cluster frame (xc, yc, thc; 3-D:
                                                          xc, yc, zc, yawc, pitchc, rollc) in
                                                          ``map``, from the estimated poses
``cluster/desired_pose``    ``geometry_msgs/PoseStamped`` desired cluster frame in ``map``
``cluster/estimated_state`` ``sensor_msgs/JointState``    the full cluster vector, named
``cluster/desired_state``   ``sensor_msgs/JointState``    desired vector and its rates
``/tf``                     ``tf2_msgs/TFMessage``        ``map -> cluster``,
                                                          ``map -> cluster_desired``,
                                                          ``map -> <ns>/base_link_estimate``
=========================== ============================= ===================================

Named values use ``sensor_msgs/JointState`` (a standard message every ROS tool can plot):
``name`` holds the cluster variable names (``xc, yc, thc, phi1, ..., p, q, beta``),
``position`` their values (m, rad; ENU), ``velocity`` their rates where known (desired state),
``effort`` is empty. The robots' frames are ``<ns>/base_link_estimate``, not
``<ns>/base_link``: a robot's own driver usually publishes ``odom -> <ns>/base_link`` and a
tf frame may have only one parent.

Subscribed (default QoS; a publisher with ROS's default profile matches):

==================== ============================= =========================================
topic                type                          effect
==================== ============================= =========================================
``/goal_pose``       ``geometry_msgs/PoseStamped`` move the cluster frame there (RViz's
                                                   "2D Goal Pose"), shape kept; ``frame_id``
                                                   must be ``map``; x, y and heading only
                                                   (a 3-D cluster keeps zc, pitchc, rollc)
``cluster/setpoint`` ``sensor_msgs/JointState``    the full cluster vector: every variable
                                                   once, finite, angles within +-360 deg
``cluster/estop``    ``std_msgs/Bool``             ``true``: e-stop (latched)
``cluster/resume``   ``std_msgs/Bool``             ``true``: reset the e-stop latch into a
                                                   held state
==================== ============================= =========================================

E-stop semantics are the pilot station's: an e-stop latches zero commands at once (the
plant publishes zeros from the receiving thread, not at the next tick); ``resume`` clears the
latch but the cluster stays held until a *fresh* goal or setpoint arrives after it; goals and
setpoints sent while the e-stop is latched are refused with a reason. Every refusal and every
operator action is reported (``events``).

Publishing never delays a tick: :meth:`ClusterTopics.publish_tick` only hands the latest tick
to this module's own thread (latest wins), which writes to DDS and polls the command topics.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clusterspace.io.ros2.conventions import default_qos, normalize_namespace

__all__ = ["ClusterTopics", "OperatorEvent"]


@dataclass(frozen=True)
class OperatorEvent:
    """An operator action over ROS topics, or its refusal."""

    wall: float
    kind: str
    """``"estop"``, ``"resume"``, ``"goal"``, ``"setpoint"`` or ``"refused"``."""
    message: str

    def __str__(self) -> str:
        return f"operator {self.kind}: {self.message}"


def _dds(name: str) -> str:
    return "rt" + name


class ClusterTopics:
    """Cluster state, goal, setpoint and e-stop topics on the controller's participant.

    Parameters
    ----------
    dp : cyclonedds.domain.DomainParticipant
        The controller's participant (the ``/clusterspace`` node).
    cluster : Cluster
        The cluster definition (variable names, ``forward``/``inverse``).
    namespaces : sequence of str
        The robots' namespaces (for their tf frames).
    on_estop, on_resume : callable
        Called from this module's thread when an e-stop or a resume arrives.
    namespace : str
        Namespace of the cluster topics (default ``/cluster``).
    world_frame : str
        The fixed frame of every pose (default ``map``).
    min_separation : float
        A setpoint or goal placing two robots closer than this (m) is refused.
    graph : GraphPresence, optional
        Announces this module's endpoints as part of the node.
    """

    def __init__(
        self,
        dp,
        cluster: Any,
        namespaces: Sequence[str],
        *,
        on_estop: Callable[[str], None],
        on_resume: Callable[[], None],
        namespace: str = "/cluster",
        world_frame: str = "map",
        min_separation: float = 0.5,
        graph=None,
        poll_hz: float = 50.0,
    ) -> None:
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from clusterspace.io.ros2 import msgs

        self.cluster = cluster
        self.names = tuple(cluster.cluster_vars)
        self.angle_mask = np.asarray(cluster.angle_mask, dtype=bool)
        self.world_frame = world_frame
        self.min_separation = float(min_separation)
        self.robot_frames = tuple(f"{normalize_namespace(ns).strip('/')}/base_link_estimate"
                                  for ns in namespaces)
        self._frame_index = _frame_indices(self.names)  # None: no pose topics
        self._on_estop, self._on_resume = on_estop, on_resume
        ns = normalize_namespace(namespace)
        q = default_qos()

        def writer(name, typ):
            return DataWriter(dp, Topic(dp, _dds(name), typ, qos=q), qos=q)

        def reader(name, typ):
            return DataReader(dp, Topic(dp, _dds(name), typ, qos=q), qos=q)

        self._w = {
            "estimated_pose": writer(f"{ns}/estimated_pose", msgs.PoseStamped),
            "desired_pose": writer(f"{ns}/desired_pose", msgs.PoseStamped),
            "estimated_state": writer(f"{ns}/estimated_state", msgs.JointState),
            "desired_state": writer(f"{ns}/desired_state", msgs.JointState),
            "tf": writer("/tf", msgs.TFMessage),
        }
        self._r = {
            "goal": reader("/goal_pose", msgs.PoseStamped),
            "setpoint": reader(f"{ns}/setpoint", msgs.JointState),
            "estop": reader(f"{ns}/estop", msgs.Bool),
            "resume": reader(f"{ns}/resume", msgs.Bool),
        }
        if graph is not None:
            graph.announce(readers=self._r.values(), writers=self._w.values())
        self.topic_names = {
            k: f"{ns}/{k}" for k in ("estimated_pose", "desired_pose", "estimated_state",
                                     "desired_state", "setpoint", "estop", "resume")}
        self.topic_names.update(goal="/goal_pose", tf="/tf")
        self.events: list[OperatorEvent] = []
        self.estopped = False
        self.awaiting_start = False
        """After a resume: held until a fresh goal or setpoint."""
        self._pending: list[np.ndarray] = []
        self._lock = threading.Lock()
        self._latest: tuple | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._period = 1.0 / poll_hz
        self.published_ticks = 0
        self._thread = threading.Thread(target=self._run, name="ros2-cluster-topics",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ tick side
    def publish_tick(self, rec, wall: float) -> None:
        """Hand one tick's record to the publishing thread (never blocks; latest wins)."""
        with self._lock:
            self._latest = (rec, wall)
        self._wake.set()

    def take_setpoint(self) -> np.ndarray | None:
        """The newest accepted goal or setpoint since the last call, as a cluster vector."""
        with self._lock:
            out = self._pending[-1] if self._pending else None
            self._pending = []
        return out

    @property
    def hold_reason(self) -> str | None:
        """Why the operator topics hold the cluster (None when they do not)."""
        if self.estopped:
            return "e-stop (ROS topic)"
        if self.awaiting_start:
            return "e-stop reset: waiting for a fresh goal or setpoint"
        return None

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self._period)
            self._wake.clear()
            try:
                self._poll_commands()
                with self._lock:
                    latest, self._latest = self._latest, None
                if latest is not None:
                    self._write(*latest)
            except Exception as exc:  # the operator path must never die silently
                self._event("refused", f"internal error {exc!r}")

    def _event(self, kind: str, message: str) -> None:
        self.events.append(OperatorEvent(time.time(), kind, message))

    def _take(self, name: str) -> list:
        return [s for s in self._r[name].take(N=32) if type(s).__name__ != "InvalidSample"]

    def _poll_commands(self) -> None:
        # E-stop first: a batch holding e-stop and goal must end stopped.
        for m in self._take("estop"):
            if m.data:
                if not self.estopped:
                    self.estopped = True
                    self.awaiting_start = False
                    self._on_estop("e-stop (ROS topic)")
                    self._event("estop", "e-stop latched: zero velocity to every robot")
        for m in self._take("resume"):
            if m.data:
                if self.estopped:
                    self.estopped = False
                    self.awaiting_start = True
                    self._on_resume()
                    self._event("resume", "e-stop reset; held until a fresh goal or setpoint")
                else:
                    self._on_resume()
        for m in self._take("goal"):
            self._accept("goal", self._goal_vector(m))
        for m in self._take("setpoint"):
            self._accept("setpoint", self._setpoint_vector(m))

    def _accept(self, kind: str, result: np.ndarray | str) -> None:
        if isinstance(result, str):
            self._event("refused", f"{kind}: {result}")
            return
        if self.estopped:
            self._event("refused", f"{kind}: e-stop latched; publish true on "
                        f"{self.topic_names['resume']} first")
            return
        reason = self._separation_reason(result)
        if reason:
            self._event("refused", f"{kind}: {reason}")
            return
        with self._lock:
            self._pending.append(result)
        self.awaiting_start = False
        self._event(kind, ", ".join(
            f"{n}={v:.4g}" for n, v in zip(self.names, result, strict=True)))

    def _goal_vector(self, m) -> np.ndarray | str:
        from clusterspace.io.ros2.msgs import yaw_from_quaternion

        if self._frame_index is None:
            return (f"cluster {self.cluster.name} has no cluster frame (xc, yc and thc or "
                    "yawc)")
        if m.header.frame_id.lstrip("/") != self.world_frame:
            return (f"header.frame_id {m.header.frame_id!r}: expected {self.world_frame!r}")
        p, q = m.pose.position, m.pose.orientation
        vals = (p.x, p.y, q.x, q.y, q.z, q.w)
        if not all(math.isfinite(v) for v in vals):
            return "pose not finite"
        norm = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
        if abs(norm - 1.0) > 0.1:
            return f"orientation quaternion norm {norm:.3g} (expected 1)"
        with self._lock:
            base = self._base.copy() if getattr(self, "_base", None) is not None else None
        if base is None:
            return "no desired state yet (the controller has not ticked)"
        # x, y and heading only: a 3-D cluster keeps its altitude, pitch and roll (RViz's
        # "2D Goal Pose" sends z = 0; full 3-D setpoints go through cluster/setpoint)
        ix, iy, _iz, it, _ip, _ir = self._frame_index
        base[ix], base[iy], base[it] = p.x, p.y, yaw_from_quaternion(q)
        return base

    def _setpoint_vector(self, m) -> np.ndarray | str:
        names = list(m.name)
        if len(names) != len(set(names)):
            return "name: duplicate variable names"
        missing = [n for n in self.names if n not in names]
        unknown = [n for n in names if n not in self.names]
        if missing or unknown:
            return (f"name: expected every cluster variable {list(self.names)} once"
                    + (f"; missing {missing}" if missing else "")
                    + (f"; unknown {unknown}" if unknown else ""))
        if len(m.position) != len(names):
            return f"position: expected {len(names)} values, got {len(m.position)}"
        vec = np.array([m.position[names.index(n)] for n in self.names], dtype=float)
        if not np.isfinite(vec).all():
            bad = [n for n, v in zip(self.names, vec, strict=False) if not math.isfinite(v)]
            return f"position: not finite for {bad}"
        big = [n for n, v, a in zip(self.names, vec, self.angle_mask, strict=False)
               if a and abs(v) > 2 * math.pi]
        if big:
            return f"position: angles beyond +-360 deg refused (not wrapped): {big}"
        return vec

    def _separation_reason(self, C: np.ndarray) -> str | None:
        try:
            R = np.asarray(self.cluster.inverse(C), dtype=float).reshape(self.cluster.n, -1)
        except Exception as exc:
            return f"no robot poses for this cluster state ({exc})"
        xy = R[:, :2] if R.shape[1] == 3 else R[:, :3]  # 3-D robots: (x, y, z)
        d = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1))
        d[np.diag_indices_from(d)] = np.inf
        if d.min() < self.min_separation:
            i, j = np.unravel_index(np.argmin(d), d.shape)
            return (f"robots {i + 1} and {j + 1} would be {d.min():.3g} m apart "
                    f"(minimum separation {self.min_separation:g} m)")
        return None

    # ------------------------------------------------------------------ publishing
    def _write(self, rec, wall: float) -> None:
        from clusterspace.io.ros2 import msgs

        stamp = msgs.stamp_from_seconds(wall)
        C_des = np.asarray(rec.C_des, dtype=float)
        with self._lock:
            self._base = C_des.copy()
        hdr = msgs.Header(stamp, self.world_frame)
        self._w["desired_state"].write(msgs.JointState(
            hdr, list(self.names), [float(v) for v in C_des],
            [float(v) for v in np.asarray(rec.dC_des, dtype=float)], []))
        tfs = []
        if rec.C_hat is not None:
            C_hat = np.asarray(rec.C_hat, dtype=float)
            self._w["estimated_state"].write(msgs.JointState(
                hdr, list(self.names), [float(v) for v in C_hat], [], []))
        if self._frame_index is not None:
            ix, iy, iz, it, ip, ir = self._frame_index
            for key, C, frame in (("desired_pose", C_des, "cluster_desired"),
                                  ("estimated_pose", rec.C_hat, "cluster")):
                if C is None:
                    continue
                C = np.asarray(C, dtype=float)
                z = 0.0 if iz is None else float(C[iz])
                q = _orientation(float(C[it]), None if ip is None else float(C[ip]),
                                 None if ir is None else float(C[ir]))
                self._w[key].write(msgs.PoseStamped(
                    hdr, msgs.Pose(msgs.Point(float(C[ix]), float(C[iy]), z), q)))
                tfs.append(msgs.TransformStamped(hdr, frame, msgs.Transform(
                    msgs.Vector3(float(C[ix]), float(C[iy]), z), q)))
        if rec.R_hat is not None:
            R = np.asarray(rec.R_hat, dtype=float).reshape(self.cluster.n, -1)
            for frame, pose in zip(self.robot_frames, R, strict=False):
                xyz, q = _robot_frame(pose)
                tfs.append(msgs.TransformStamped(hdr, frame, msgs.Transform(
                    msgs.Vector3(*xyz), q)))
        if tfs:
            self._w["tf"].write(msgs.TFMessage(tfs))
        self.published_ticks += 1

    def close(self) -> None:
        """Stop the thread (the participant's owner deletes the DDS entities)."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)


def _frame_indices(names: tuple[str, ...]) -> tuple | None:
    """Indices of the cluster frame's ``(xc, yc, zc, heading, pitchc, rollc)`` in the cluster
    vector (``None`` for those a cluster lacks; heading is ``thc`` or, 3-D, ``yawc``), or
    ``None`` without a cluster frame."""
    def at(v: str) -> int | None:
        return names.index(v) if v in names else None

    heading = at("thc") if "thc" in names else at("yawc")
    if at("xc") is None or at("yc") is None or heading is None:
        return None
    return at("xc"), at("yc"), at("zc"), heading, at("pitchc"), at("rollc")


def _orientation(yaw: float, pitch: float | None, roll: float | None):
    """The quaternion of a frame: yaw only (planar) or ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    from clusterspace.io.ros2 import msgs

    if pitch is None and roll is None:
        return msgs.quaternion_from_yaw(yaw)
    return msgs.quaternion_from_euler(roll or 0.0, pitch or 0.0, yaw)


def _robot_frame(pose: np.ndarray):
    """``((x, y, z), quaternion)`` of a robot's pose: ``(x, y, yaw)``, ``(x, y, z, yaw)`` or
    ``(x, y, z, roll, pitch, yaw)``."""
    p = [float(v) for v in pose]
    if len(p) == 3:
        return (p[0], p[1], 0.0), _orientation(p[2], None, None)
    if len(p) == 4:
        return (p[0], p[1], p[2]), _orientation(p[3], None, None)
    return (p[0], p[1], p[2]), _orientation(p[5], p[4], p[3])
