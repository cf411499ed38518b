"""From a validated scenario to running parts: unit and convention conversion, then the
control layer's controller and desired motion, the models layer's robots, sensors, estimator
and adapter, a :class:`~clusterspace.sim.plant.SimulatedPlant` and a
:class:`~clusterspace.sim.session.Session`.

Scenario files give angles in degrees in their ``heading_convention``; everything built here is
ENU, SI, radians. A heading (``thc``, robot yaw) given as compass ``h`` becomes
``yaw = pi/2 - h``; relative orientations and signed shape angles (``phi_i``, ``beta``) change
sign; angular rates of either kind change sign.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clusterspace.base import wrap_angle
from clusterspace.sim.scenario import (
    CircleConfig,
    RegulationConfig,
    Scenario,
    TimeTableConfig,
    WaypointsConfig,
    load_scenario,
)

__all__ = [
    "build_plant",
    "build_session",
    "cluster_values",
    "cluster_rates",
    "initial_poses",
    "make_cluster",
]


def make_cluster(sc: Scenario) -> Any:
    """The scenario's cluster definition (ENU)."""
    from clusterspace.kinematics import cluster

    return cluster(sc.cluster, **sc.cluster_params)


def _var(cl: Any, name: str) -> Any:
    return cl.cluster_variables[cl.index(name)]


def cluster_values(cl: Any, values: dict[str, float], convention: str) -> dict[str, float]:
    """Cluster variable values from a scenario file (degrees, ``convention``) in ENU SI."""
    out = {}
    for name, v in values.items():
        var = _var(cl, name)
        if not var.is_angle:
            out[name] = float(v)
            continue
        a = math.radians(v)
        if convention == "compass":
            if var.compass == "heading":
                a = math.pi / 2 - a
            elif var.compass == "negate":
                a = -a
        out[name] = float(wrap_angle(a))
    return out


def cluster_rates(cl: Any, rates: dict[str, float], convention: str) -> dict[str, float]:
    """Cluster variable rates from a scenario file (deg/s, ``convention``) in ENU SI."""
    out = {}
    for name, v in rates.items():
        var = _var(cl, name)
        if not var.is_angle:
            out[name] = float(v)
            continue
        a = math.radians(v)
        if convention == "compass" and var.compass in ("heading", "negate"):
            a = -a
        out[name] = a
    return out


def heading_to_yaw(h_deg: float, convention: str) -> float:
    """A robot heading from a scenario file (degrees) as ENU yaw (rad)."""
    a = math.radians(h_deg)
    return float(wrap_angle(math.pi / 2 - a if convention == "compass" else a))


def _vector(cl: Any, values: dict[str, float], default: np.ndarray | None = None) -> np.ndarray:
    C = np.zeros(cl.size) if default is None else np.array(default, dtype=float)
    for k, v in values.items():
        C[cl.index(k)] = v
    return C


def initial_poses(sc: Scenario, cl: Any) -> np.ndarray:
    """The robots' initial poses ``R0`` (N,), ENU."""
    conv = sc.heading_convention
    if sc.initial.poses is not None:
        R = []
        for x, y, h in sc.initial.poses:
            R += [float(x), float(y), heading_to_yaw(h, conv)]
        return np.array(R)
    C0 = _vector(cl, cluster_values(cl, dict(sc.initial.cluster or {}), conv))
    try:
        return cl.inverse(C0)
    except ValueError as exc:
        raise ValueError(f"initial.cluster: {exc}") from None
