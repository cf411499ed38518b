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
    the paper's Fig. 6/7 style: overhead path with the cluster's shape drawn at intervals, and
    the time history of each controlled variable against its setpoint (angles in degrees, in
    the scenario's heading convention).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.sim.record import Recording

__all__ = ["McapLog", "TimeseriesCsv", "write_csv", "write_mcap", "write_plots"]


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
        self._fh = open(path, "w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(csv_columns(cluster, command_names))

    def write(self, tick: Any) -> None:
        """One row: a :class:`~clusterspace.sim.record.TickRecord` or a ``Recording`` row."""
        n = self._size
        row = np.concatenate([
            [tick.t, float(tick.held), tick.condition],
            *(_vector(getattr(tick, k), n) for k in
              ("R_true", "R_hat", "C_true", "C_hat", "C_des", "dC_des", "dR_cmd")),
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
_VEC3 = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_COLOR = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")},
}
# Subsets of Foxglove's published JSON schemas (foxglove/schemas): the fields we fill.
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "arrows": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "pose": _POSE,
                                "shaft_length": {"type": "number"},
                                "shaft_diameter": {"type": "number"},
                                "head_length": {"type": "number"},
                                "head_diameter": {"type": "number"},
                                "color": _COLOR,
                            },
                        },
                    },
                    "lines": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer"},
                                "pose": _POSE,
                                "thickness": {"type": "number"},
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array", "items": _VEC3},
                                "color": _COLOR,
                            },
                        },
                    },
                },
            },
        },
    },
}
POSES_IN_FRAME_SCHEMA = {
    "title": "foxglove.PosesInFrame",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "poses": {"type": "array", "items": _POSE},
    },
}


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


def _stamp(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _scene(t: float, R: np.ndarray, n: int, ident: str, color: dict) -> dict[str, Any]:
    arrows, pts = [], []
    for i in range(n):
        x, y, th = (float(v) for v in R[3 * i : 3 * i + 3])
        arrows.append(
            {
                "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": _quat(th)},
                "shaft_length": 0.6,
                "shaft_diameter": 0.15,
                "head_length": 0.3,
                "head_diameter": 0.35,
                "color": color,
            }
        )
        pts.append({"x": x, "y": y, "z": 0.0})
    return {
        "timestamp": _stamp(t),
        "frame_id": "world",
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        # Every primitive list present (empty when unused), as Foxglove's schema has them.
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "triangles": [],
        "texts": [],
        "models": [],
        "arrows": arrows,
        "lines": [
            {
                "type": 1,  # LINE_LOOP: the cluster's shape
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _quat(0.0)},
                "thickness": 0.08,
                "scale_invariant": False,
                "points": pts,
                "color": color,
                "colors": [],
                "indices": [],
            }
        ],
    }


_TRUE_COLOR = {"r": 0.1, "g": 0.45, "b": 0.9, "a": 1.0}
_EST_COLOR = {"r": 0.95, "g": 0.5, "b": 0.1, "a": 0.6}


class McapLog:
    """``log.mcap`` written one tick at a time (JSON channels; log times are simulated time).

    Parameters
    ----------
    path : Path
        The file to write (closed by :meth:`close` or the ``with`` block).
    cluster : Cluster
        The run's cluster (channel schemas).
    command_names : tuple of str
        What each robot is sent.
    meta : dict
        Written as the ``scenario`` metadata record.
    """

    def __init__(self, path: Path, cluster: Any, command_names: tuple[str, ...], meta: dict):
        from mcap.writer import CompressionType, Writer

        self._cluster, self._names = cluster, command_names
        self._fh = open(path, "wb")
        w = self._w = Writer(self._fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="clusterspace")
        w.add_metadata("scenario", {k: str(v) for k, v in meta.items()})
        self._ch_state = self.channel("/cluster/state", _state_schema(cluster))
        self._ch_cmd = self.channel("/robots/command", _command_schema(cluster, command_names))
        self._ch_scene = self.channel("/scene", SCENE_UPDATE_SCHEMA)
        self._ch_poses = self.channel("/robots/poses", POSES_IN_FRAME_SCHEMA)
        self._seq = 0

    def channel(self, topic: str, schema: dict) -> int:
        """Register a JSON channel with a JSON schema (``schema["title"]`` names it)."""
        sid = self._w.register_schema(name=schema["title"], encoding="jsonschema",
                                      data=json.dumps(schema).encode())
        return self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def message(self, channel: int, t: float, payload: dict) -> None:
        """Add one JSON message at simulated time ``t`` (s)."""
        ns = round(t * 1e9)
        self._w.add_message(channel, ns, json.dumps(payload).encode(), ns, self._seq)
        self._seq += 1

    def write(self, tick: Any) -> None:
        """The messages of one tick (a ``TickRecord`` or a ``Recording`` row)."""
        cl, size, n = self._cluster, self._cluster.size, self._cluster.n
        cv, rv = cl.cluster_vars, cl.robot_vars
        t = float(tick.t)

        def block(x: Any) -> dict[str, float | None]:
            return {c: _num(v) for c, v in zip(cv, _vector(x, size).tolist(), strict=True)}

        self.message(self._ch_state, t, {
            "t": t, "held": bool(tick.held), "reason": tick.reason or "",
            "condition": _num(float(tick.condition)),
            "true": block(tick.C_true), "estimated": block(tick.C_hat),
            "desired": block(tick.C_des), "desired_rate": block(tick.dC_des)})
        commands = np.asarray(tick.commands, dtype=float).reshape(n, -1).tolist()
        self.message(self._ch_cmd, t, {
            "t": t,
            "robot_velocity": dict(zip(rv, _vector(tick.dR_cmd, size).tolist(), strict=True)),
            "robots": [dict(zip(self._names, row, strict=True)) for row in commands]})
        R_true, R_hat = _vector(tick.R_true, size), _vector(tick.R_hat, size)
        entities = []
        if np.isfinite(R_true).all():
            entities.append(_scene(t, R_true, n, "true", _TRUE_COLOR))
            self.message(self._ch_poses, t, {
                "timestamp": _stamp(t), "frame_id": "world",
                "poses": [{"position": {"x": float(R_true[3 * i]),
                                        "y": float(R_true[3 * i + 1]), "z": 0.0},
                           "orientation": _quat(float(R_true[3 * i + 2]))}
                          for i in range(n)]})
        if np.isfinite(R_hat).all():
            entities.append(_scene(t, R_hat, n, "estimated", _EST_COLOR))
        if entities:
            self.message(self._ch_scene, t, {"deletions": [], "entities": entities})

    def close(self) -> None:
        """Write the summary section and close the file."""
        self._w.finish()
        self._fh.close()

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_mcap(
    path: Path, rec: Recording, cluster: Any, command_names: tuple[str, ...], meta: dict
) -> None:
    """Write ``log.mcap`` of a whole recording (JSON channels; log times are simulated time)."""
    with McapLog(path, cluster, command_names, meta) as log:
        for row in rec.rows():
            log.write(row)


# -------------------------------------------------------------------------------- plots
def _display(cluster: Any, convention: str, j: int, values: np.ndarray) -> np.ndarray:
    """A cluster variable for display: degrees in the scenario's convention for angles."""
    if not cluster.angle_mask[j]:
        return values
    rule = cluster.cluster_variables[j].compass
    v = values
    if convention == "compass":
        if rule == "heading":
            v = np.pi / 2 - values
        elif rule == "negate":
            v = -values
    # Unwrap so a heading crossing +-180 deg draws as a continuous line.
    out = np.full_like(v, np.nan)
    ok = np.isfinite(v)
    if ok.any():
        out[ok] = np.degrees(np.unwrap(v[ok]))
    return out


def write_plots(
    folder: Path,
    rec: Recording,
    cluster: Any,
    controlled: tuple[str, ...],
    convention: str,
    title: str,
    shapes: int = 8,
) -> list[Path]:
    """Write ``overhead.png`` and ``history.png``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = cluster.n
    paths = []
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(n):
        ax.plot(rec.R_true[:, 3 * i], rec.R_true[:, 3 * i + 1], color=colors[i % 10], lw=1.2,
                label=f"robot {i + 1} (true)")
        ax.plot(rec.R_hat[:, 3 * i], rec.R_hat[:, 3 * i + 1], ".", color=colors[i % 10],
                ms=1.5, alpha=0.25)
    ix, iy = cluster.index("xc"), cluster.index("yc")
    ax.plot(rec.C_des[:, ix], rec.C_des[:, iy], "k--", lw=1.0, label="desired centroid")
    ax.plot(rec.C_true[:, ix], rec.C_true[:, iy], "k-", lw=1.0, alpha=0.7, label="centroid (true)")
    for k in np.linspace(0, len(rec) - 1, shapes).astype(int):
        R = rec.R_true[k]
        if not np.isfinite(R).all():
            continue
        xs = [*list(R[0::3][:n]), R[0]]
        ys = [*list(R[1::3][:n]), R[1]]
        ax.plot(xs, ys, "-", color="0.35", lw=0.8)
        for i in range(n):
            x, y, th = R[3 * i : 3 * i + 3]
            ax.annotate("", xy=(x + 0.8 * math.cos(th), y + 0.8 * math.sin(th)), xytext=(x, y),
                        arrowprops={"arrowstyle": "->", "color": colors[i % 10], "lw": 0.8})
        ax.text(R[0], R[1], f" {rec.t[k]:.0f}s", fontsize=7, color="0.3")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"{title}: overhead view of the path")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    p = folder / "overhead.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    k = len(controlled)
    fig, axes = plt.subplots(k, 1, figsize=(7.5, 1.9 * k + 0.6), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], controlled, strict=True):
        j = cluster.index(name)
        ang = bool(cluster.angle_mask[j])
        unit = "deg" if ang else "m"
        ax.plot(rec.t, _display(cluster, convention, j, rec.C_hat[:, j]), color="tab:orange",
                lw=0.6, alpha=0.6, label="estimated")
        ax.plot(rec.t, _display(cluster, convention, j, rec.C_true[:, j]), color="tab:blue",
                lw=1.2, label="true")
        ax.plot(rec.t, _display(cluster, convention, j, rec.C_des[:, j]), "k--", lw=1.0,
                label="desired")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="best", ncol=3)
    axes[0, 0].set_title(f"{title}: controlled variables ({convention} angles)")
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    p = folder / "history.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
