"""Cluster-space control: control laws, guards and desired motion (paper Fig. 2).

This layer turns an estimated cluster pose ``C_hat`` and a desired motion ``(C_des, dC_des)``
into bounded robot-space velocity commands. It holds no I/O and knows nothing of robot
hardware: robot adapters, sensors and estimators live in :mod:`clusterspace.models`.

Examples
--------
>>> import numpy as np
>>> import clusterspace as cs
>>> from clusterspace.control import ClusterController, Gains, Regulation
>>> cl = cs.cluster("line2")
>>> ctrl = ClusterController(cl, gains=Gains(kp={"xc": 1.0, "yc": 1.0, "thc": 1.0, "d": 1.0}))
>>> state = ctrl.initial_state()
>>> C_hat = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
>>> C_des, dC_des = Regulation(cl, {"d": 3.0})(0.0)
>>> dR, state, info = ctrl.step(state, C_hat, C_des, dC_des, 0.1)
>>> dR.round(3).tolist()  # robots 1 and 2 move apart along x at 1 m/s
[1.0, 0.0, 0.0, -1.0, 0.0, 0.0]
"""

# Registers inverse="dls"; numpy only, so the import stays light.
from clusterspace.control import singularity as _singularity  # noqa: F401
from clusterspace.control.controller import (
    INVERSE_STRATEGIES,
    ClusterController,
    CommandLimits,
    ControllerState,
    ExactInverse,
    Gains,
    InverseStrategy,
    StepInfo,
    TermContext,
    cluster_term,
    register_inverse,
    robot_term,
)
from clusterspace.control.dynamic_control import DynamicClusterController
from clusterspace.control.trajectories import (
    AttitudeBump,
    CircleTrajectory,
    HelixTrajectory,
    Motion,
    Regulation,
    TimeTable,
    TumbleTrajectory,
    WaypointTrajectory,
)

__all__ = [
    "INVERSE_STRATEGIES",
    "AttitudeBump",
    "CircleTrajectory",
    "ClusterController",
    "CommandLimits",
    "ControllerState",
    "DynamicClusterController",
    "ExactInverse",
    "Gains",
    "HelixTrajectory",
    "InverseStrategy",
    "Motion",
    "Regulation",
    "StepInfo",
    "TermContext",
    "TimeTable",
    "TumbleTrajectory",
    "WaypointTrajectory",
    "cluster_term",
    "register_inverse",
    "robot_term",
]
