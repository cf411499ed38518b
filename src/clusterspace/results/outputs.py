"""Files a run writes: CSV time series, an MCAP log for Foxglove, PNG plots.

``timeseries.csv``
    one row per servo tick, ENU, SI, radians: ``t``, ``held``, ``condition``, then
    ``true_<r>`` / ``est_<r>`` for every robot variable ``r``, ``true_<c>`` / ``est_<c>`` /
    ``des_<c>`` / ``des_rate_<c>`` for every cluster variable ``c``, ``cmd_<r>`` (robot-space
    velocity command), ``robot<i>_<k>`` (what was sent to robot i: ``v``, ``omega`` for a
    differential-drive robot).
``log.mcap``
    JSON-encoded channels with JSON schemas, opens in Foxglove:
    ``/cluster/state`` (per tick: true, estimated and desired cluster state by name, held flag),
    ``/robots/command`` (per tick), ``/scene`` (``foxglove.SceneUpdate``: each robot as an
    arrow, the cluster's shape as a line loop, true and estimated) and ``/robots/poses``
    (``foxglove.PosesInFrame``, true poses).
``overhead.png``, ``history.png``
    written by :mod:`clusterspace.results.plots` (every figure of a run lives there).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.loop.record import Recording

__all__ = ["ClusterLog", "LiveView", "McapLog", "TimeseriesCsv", "write_csv", "write_mcap"]


# ---------------------------------------------------------------------------------- CSV
def csv_columns(cluster: Any, command_names: tuple[str, ...]) -> list[str]:
    """Column names of ``timeseries.csv``."""
    rv, cv = cluster.robot_vars, cluster.cluster_vars
    cols = ["t", "held", "condition"]
    cols += [f"true_{r}" for r in rv] + [f"est_{r}" for r in rv]
    cols += [f"{p}_{c}" for p in ("true", "est", "des", "des_rate") for c in cv]
    cols += [f"cmd_{r}" for r in rv]
    cols += [f"robot{i + 1}_{k}" for i in range(cluster.n) for k in command_names]
    return cols


def _vector(x: Any, size: int) -> np.ndarray:
    return np.full(size, np.nan) if x is None else np.asarray(x, dtype=float).ravel()


class TimeseriesCsv:
    """``timeseries.csv`` written one tick at a time (a run never holds it in memory).

    Parameters
    ----------
    path : Path
        The file to write (created; closed by :meth:`close` or the ``with`` block).
    cluster : Cluster
        The run's cluster (column names).
    command_names : tuple of str
        What each robot is sent (``("v", "omega")`` for differential drive).
    """

    def __init__(self, path: Path, cluster: Any, command_names: tuple[str, ...]):
        self._size = cluster.size
        self._csize = cluster.cluster_size  # more than size for a redundant cluster
        self._fh = open(path, "w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(csv_columns(cluster, command_names))

    def write(self, tick: Any) -> None:
        """One row: a :class:`~clusterspace.loop.record.TickRecord` or a ``Recording`` row."""
        n, k = self._size, self._csize
        row = np.concatenate([
            [tick.t, float(tick.held), tick.condition],
            _vector(tick.R_true, n), _vector(tick.R_hat, n),
            *(_vector(getattr(tick, c), k) for c in ("C_true", "C_hat", "C_des", "dC_des")),
            _vector(tick.dR_cmd, n),
            np.asarray(tick.commands, dtype=float).ravel()])
        self._w.writerow(["" if not math.isfinite(x) else repr(x) for x in row.tolist()])

    def close(self) -> None:
        """Flush and close the file."""
        self._fh.close()

    def __enter__(self) -> TimeseriesCsv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_csv(path: Path, rec: Recording, cluster: Any, command_names: tuple[str, ...]) -> None:
    """Write ``timeseries.csv`` of a whole recording (one row per tick, NaN written as empty)."""
    with TimeseriesCsv(path, cluster, command_names) as out:
        for row in rec.rows():
            out.write(row)


# --------------------------------------------------------------------------------- MCAP
def _state_schema(cluster: Any) -> dict[str, Any]:
    block = {
        "type": "object",
        "properties": {c: {"type": ["number", "null"]} for c in cluster.cluster_vars},
    }
    return {
        "title": "clusterspace.ClusterState",
        "description": "Cluster state per servo tick (ENU, SI, radians).",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "held": {"type": "boolean"},
            "reason": {"type": "string"},
            "condition": {"type": ["number", "null"]},
            "true": block,
            "estimated": block,
            "desired": block,
            "desired_rate": block,
        },
    }


def _command_schema(cluster: Any, command_names: tuple[str, ...]) -> dict[str, Any]:
    return {
        "title": "clusterspace.RobotCommands",
        "description": "Robot-space velocity command and the command sent to each robot.",
        "type": "object",
        "properties": {
            "t": {"type": "number"},
            "robot_velocity": {
                "type": "object",
                "properties": {r: {"type": "number"} for r in cluster.robot_vars},
            },
            "robots": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {k: {"type": "number"} for k in command_names},
                },
            },
        },
    }


_TRUE_COLOR = (0.1, 0.45, 0.9, 1.0)
_EST_COLOR = (0.95, 0.5, 0.1, 0.6)


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class ClusterLog:
    """The run's channels, logged one tick at a time through the Foxglove SDK.

    The same channels go to every sink attached: an MCAP file (``log.mcap``), the Foxglove
    WebSocket server of a live view (:func:`start_live_view`), or both. Foxglove's own message
    types (``foxglove.SceneUpdate``, ``foxglove.PosesInFrame``) are written by the SDK with
    their published, complete schemas (protobuf); clusterspace's own records are JSON with
    JSON schemas.

    Parameters
    ----------
    cluster : Cluster
        The run's cluster (channel schemas).
    command_names : tuple of str
        What each robot is sent (``("v", "omega")`` for differential drive).
    mcap : Path, optional
        Write an MCAP file there (zstd chunks); it is complete once :meth:`close` returns.
    meta : dict, optional
        Written as the MCAP's ``scenario`` metadata record.
    context : foxglove.Context, optional
        Log into this context (to share it with a live server); a new one by default.
    wall_time : bool
        Log times are the wall clock (live views) instead of the run's time (files).

    Channels: ``/cluster/state`` (true, estimated, desired cluster state by name, held flag and
    reason, condition number), ``/robots/command`` (the robot-space command and what each
    robot was sent), ``/scene`` (each robot as an arrow, the shape as a line loop, true and
    estimated), ``/robots/poses`` (true poses) and ``/events`` (:meth:`event`).
    """

    def __init__(self, cluster: Any, command_names: tuple[str, ...], *,
                 mcap: Path | None = None, meta: dict | None = None, context: Any = None,
                 wall_time: bool = False):
        import foxglove
        from foxglove.channels import PosesInFrameChannel, SceneUpdateChannel
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._cluster, self._names, self._wall = cluster, command_names, wall_time
        ctx = self.context = context if context is not None else foxglove.Context()
        self._mcap = None
        if mcap is not None:
            self._mcap = foxglove.open_mcap(
                str(mcap), allow_overwrite=True, context=ctx,
                writer_options=MCAPWriteOptions(compression=MCAPCompression.Zstd,
                                                profile=""))
            if meta:
                self._mcap.write_metadata("scenario", {k: str(v) for k, v in meta.items()})
        self._state = foxglove.Channel("/cluster/state", schema=_state_schema(cluster),
                                       message_encoding="json", context=ctx)
        self._cmd = foxglove.Channel("/robots/command",
                                     schema=_command_schema(cluster, command_names),
                                     message_encoding="json", context=ctx)
        self._events = foxglove.Channel("/events", schema=_EVENT_SCHEMA,
                                        message_encoding="json", context=ctx)
        self._scene = SceneUpdateChannel("/scene", context=ctx)
        self._poses = PosesInFrameChannel("/robots/poses", context=ctx)

    def _ns(self, t: float) -> int:
        return time.time_ns() if self._wall else round(t * 1e9)

    def event(self, t: float, record: dict) -> None:
        """Log one audit event (a JSON object with at least ``kind``) at run time ``t``."""
        self._events.log(record, log_time=self._ns(t))

    def write(self, tick: Any) -> None:
        """The messages of one tick (a ``TickRecord`` or a ``Recording`` row)."""
        from foxglove.messages import PosesInFrame, SceneUpdate

        cl, size, n = self._cluster, self._cluster.size, self._cluster.n
        cv, rv = cl.cluster_vars, cl.robot_vars
        t = float(tick.t)
        ns = self._ns(t)

        def block(x: Any) -> dict[str, float | None]:
            return {c: _num(v) for c, v in
                    zip(cv, _vector(x, cl.cluster_size).tolist(), strict=True)}

        self._state.log({
            "t": t, "held": bool(tick.held), "reason": tick.reason or "",
            "condition": _num(float(tick.condition)),
            "true": block(tick.C_true), "estimated": block(tick.C_hat),
            "desired": block(tick.C_des), "desired_rate": block(tick.dC_des)}, log_time=ns)
        commands = np.asarray(tick.commands, dtype=float).reshape(n, -1).tolist()
        self._cmd.log({
            "t": t,
            "robot_velocity": dict(zip(rv, _vector(tick.dR_cmd, size).tolist(), strict=True)),
            "robots": [dict(zip(self._names, row, strict=True)) for row in commands]},
            log_time=ns)
        R_true, R_hat = _vector(tick.R_true, size), _vector(tick.R_hat, size)
        entities = []
        if np.isfinite(R_true).all():
            entities.append(_entity(t, R_true, n, "true", _TRUE_COLOR))
            self._poses.log(PosesInFrame(timestamp=_stamp(t), frame_id="world",
                                         poses=_robot_poses(R_true, n)), log_time=ns)
        if np.isfinite(R_hat).all():
            entities.append(_entity(t, R_hat, n, "estimated", _EST_COLOR))
        if entities:
            self._scene.log(SceneUpdate(entities=entities), log_time=ns)

    def robots(self, wall: float, R: np.ndarray) -> None:
        """Log the robots' poses alone (``/robots/poses`` and their arrows on ``/scene``) at
        Unix time ``wall``, s: a fleet whose cluster state nobody computes."""
        from foxglove.messages import PosesInFrame, SceneUpdate

        n, R = self._cluster.n, np.asarray(R, dtype=float)
        ns = round(wall * 1e9)
        stamp = _stamp(wall)
        self._poses.log(PosesInFrame(timestamp=stamp, frame_id="world",
                                     poses=_robot_poses(R, n)), log_time=ns)
        self._scene.log(SceneUpdate(entities=[_entity(wall, R, n, "true", _TRUE_COLOR)]),
                        log_time=ns)

    def close(self) -> None:
        """Close the channels and finish the MCAP file (if any)."""
        for ch in (self._state, self._cmd, self._events, self._scene, self._poses):
            ch.close()
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None

    def __enter__(self) -> ClusterLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LiveView(ClusterLog):
    """The run's channels streamed live to Foxglove over its WebSocket protocol.

    Open Foxglove, "Open connection", ``ws://127.0.0.1:PORT``. Logging never waits on a
    viewer: the SDK queues each client's messages on its own threads and drops the oldest for
    a client that does not keep up.

    Parameters
    ----------
    cluster : Cluster
        The run's cluster.
    command_names : tuple of str
        What each robot is sent.
    host : str
        Loopback only (the default ``127.0.0.1``): the Foxglove WebSocket protocol carries no
        access token, so another address is refused; forward the port instead
        (``ssh -L 8766:127.0.0.1:8766 robot-pc``).
    port : int
        TCP port; 0 picks a free one (see :attr:`port`).
    name : str
        The server's name, shown by Foxglove.

    Raises
    ------
    ValueError
        If ``host`` is not a loopback address or the port cannot be bound.
    """

    def __init__(self, cluster: Any, command_names: tuple[str, ...], *,
                 host: str = "127.0.0.1", port: int = 8766, name: str = "clusterspace"):
        import foxglove

        from clusterspace.base import is_loopback

        if not is_loopback(host):
            raise ValueError(f"foxglove: {host!r} is not a loopback address; the Foxglove "
                             "WebSocket protocol has no access token, so live views bind "
                             "loopback only (forward the port: ssh -L PORT:127.0.0.1:PORT)")
        ctx = foxglove.Context()
        super().__init__(cluster, command_names, context=ctx, wall_time=True)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port),
                                                context=ctx)
        except Exception as exc:  # the SDK raises its own error type on a bind failure
            super().close()
            raise ValueError(f"foxglove: cannot serve on {host}:{port} ({exc})") from None
        self.host = host
        self.port = int(self.server.port)

    @property
    def url(self) -> str:
        """The address to open in Foxglove."""
        return f"ws://{self.host}:{self.port}"

    def close(self) -> None:
        """Stop the server and close the channels."""
        super().close()
        self.server.stop()


class McapLog(ClusterLog):
    """``log.mcap`` written one tick at a time (log times are the run's time).

    Parameters
    ----------
    path : Path
        The file to write.
    cluster : Cluster
        The run's cluster.
    command_names : tuple of str
        What each robot is sent.
    meta : dict
        Written as the ``scenario`` metadata record.
    """

    def __init__(self, path: Path, cluster: Any, command_names: tuple[str, ...], meta: dict):
        super().__init__(cluster, command_names, mcap=path, meta=meta)


_EVENT_SCHEMA = {
    "title": "clusterspace.Event",
    "description": "One audit event: connections, control takeovers, e-stops, holds, ...",
    "type": "object",
    "properties": {"kind": {"type": "string"}, "t": {"type": "number"},
                   "wall": {"type": "number"}},
    "required": ["kind"],
}


def _stamp(t: float) -> Any:
    from foxglove.messages import Timestamp

    ns = round(t * 1e9)
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _pose(x: float, y: float, yaw: float, z: float = 0.0, roll: float = 0.0,
          pitch: float = 0.0) -> Any:
    """A Foxglove pose: position and the quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    from foxglove.messages import Pose, Quaternion, Vector3

    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)),
                orientation=Quaternion(x=sr * cp * cy - cr * sp * sy,
                                       y=cr * sp * cy + sr * cp * sy,
                                       z=cr * cp * sy - sr * sp * cy,
                                       w=cr * cp * cy + sr * sp * sy))


def _robot_blocks(R: np.ndarray, n: int) -> list[tuple[float, ...]]:
    """Each robot's ``(x, y, z, roll, pitch, yaw)`` from its block of the robot vector:
    planar ``(x, y, yaw)``, 4-DOF ``(x, y, z, yaw)`` or 6-DOF ``(x, y, z, roll, pitch, yaw)``."""
    m = R.size // n
    out = []
    for i in range(n):
        b = [float(v) for v in R[m * i: m * i + m]]
        if m == 3:
            out.append((b[0], b[1], 0.0, 0.0, 0.0, b[2]))
        elif m == 4:
            out.append((b[0], b[1], b[2], 0.0, 0.0, b[3]))
        else:
            out.append(tuple(b[:6]))
    return out


def _robot_poses(R: np.ndarray, n: int) -> list:
    return [_pose(x, y, yaw, z=z, roll=r, pitch=p)
            for x, y, z, r, p, yaw in _robot_blocks(R, n)]


def _entity(t: float, R: np.ndarray, n: int, ident: str, rgba: tuple) -> Any:
    from foxglove.messages import (
        ArrowPrimitive,
        Color,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
    )

    color = Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    blocks = _robot_blocks(R, n)  # full 3-D poses of 4-DOF and 6-DOF robots
    arrows = [ArrowPrimitive(pose=p, shaft_length=0.6, shaft_diameter=0.15,
                             head_length=0.3, head_diameter=0.35, color=color)
              for p in _robot_poses(R, n)]
    shape = LinePrimitive(type=LinePrimitiveLineType.LineLoop, pose=_pose(0.0, 0.0, 0.0),
                          thickness=0.08, scale_invariant=False,
                          points=[Point3(x=b[0], y=b[1], z=b[2]) for b in blocks], color=color)
    return SceneEntity(timestamp=_stamp(t), frame_id="world", id=ident, arrows=arrows,
                       lines=[shape])


def write_mcap(
    path: Path, rec: Recording, cluster: Any, command_names: tuple[str, ...], meta: dict
) -> None:
    """Write ``log.mcap`` of a whole recording (log times are the run's time)."""
    with McapLog(path, cluster, command_names, meta) as log:
        for row in rec.rows():
            log.write(row)
