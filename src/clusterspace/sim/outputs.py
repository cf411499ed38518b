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
    written by :mod:`clusterspace.sim.plots` (every figure of a run lives there;
    :func:`write_plots` is re-exported here).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.sim.plots import write_plots
from clusterspace.sim.record import Recording

__all__ = ["write_csv", "write_mcap", "write_plots"]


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


def write_csv(path: Path, rec: Recording, cluster: Any, command_names: tuple[str, ...]) -> None:
    """Write ``timeseries.csv`` (one row per tick, NaN written as empty)."""
    cols = csv_columns(cluster, command_names)
    data = np.column_stack(
        [
            rec.t,
            rec.held.astype(float),
            rec.condition,
            rec.R_true,
            rec.R_hat,
            rec.C_true,
            rec.C_hat,
            rec.C_des,
            rec.dC_des,
            rec.dR_cmd,
            rec.commands.reshape(len(rec), -1),
        ]
    )
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in data:
            w.writerow(["" if not math.isfinite(x) else repr(float(x)) for x in row])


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


def write_mcap(
    path: Path, rec: Recording, cluster: Any, command_names: tuple[str, ...], meta: dict
) -> None:
    """Write ``log.mcap`` (JSON channels; log times are simulated time in ns)."""
    from mcap.writer import CompressionType, Writer

    cv, rv, n = cluster.cluster_vars, cluster.robot_vars, cluster.n
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="clusterspace")
        w.add_metadata("scenario", {k: str(v) for k, v in meta.items()})

        def channel(topic: str, schema: dict) -> int:
            sid = w.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            return w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

        ch_state = channel("/cluster/state", _state_schema(cluster))
        ch_cmd = channel("/robots/command", _command_schema(cluster, command_names))
        ch_scene = channel("/scene", SCENE_UPDATE_SCHEMA)
        ch_poses = channel("/robots/poses", POSES_IN_FRAME_SCHEMA)
        true_c = {"r": 0.1, "g": 0.45, "b": 0.9, "a": 1.0}
        est_c = {"r": 0.95, "g": 0.5, "b": 0.1, "a": 0.6}
        for k in range(len(rec)):
            t = float(rec.t[k])
            ns = round(t * 1e9)
            state = {
                "t": t,
                "held": bool(rec.held[k]),
                "reason": rec.reasons[k] if rec.reasons else "",
                "condition": _num(rec.condition[k]),
                "true": {c: _num(v) for c, v in zip(cv, rec.C_true[k], strict=True)},
                "estimated": {c: _num(v) for c, v in zip(cv, rec.C_hat[k], strict=True)},
                "desired": {c: _num(v) for c, v in zip(cv, rec.C_des[k], strict=True)},
                "desired_rate": {c: _num(v) for c, v in zip(cv, rec.dC_des[k], strict=True)},
            }
            w.add_message(ch_state, ns, json.dumps(state).encode(), ns, k)
            cmd = {
                "t": t,
                "robot_velocity": {r: float(v) for r, v in zip(rv, rec.dR_cmd[k], strict=True)},
                "robots": [
                    {nm: float(v) for nm, v in zip(command_names, row, strict=True)}
                    for row in rec.commands[k]
                ],
            }
            w.add_message(ch_cmd, ns, json.dumps(cmd).encode(), ns, k)
            entities = []
            if np.isfinite(rec.R_true[k]).all():
                entities.append(_scene(t, rec.R_true[k], n, "true", true_c))
                poses = {
                    "timestamp": _stamp(t),
                    "frame_id": "world",
                    "poses": [
                        {
                            "position": {
                                "x": float(rec.R_true[k, 3 * i]),
                                "y": float(rec.R_true[k, 3 * i + 1]),
                                "z": 0.0,
                            },
                            "orientation": _quat(float(rec.R_true[k, 3 * i + 2])),
                        }
                        for i in range(n)
                    ],
                }
                w.add_message(ch_poses, ns, json.dumps(poses).encode(), ns, k)
            if np.isfinite(rec.R_hat[k]).all():
                entities.append(_scene(t, rec.R_hat[k], n, "estimated", est_c))
            if entities:
                scene = {"deletions": [], "entities": entities}
                w.add_message(ch_scene, ns, json.dumps(scene).encode(), ns, k)
        w.finish()
