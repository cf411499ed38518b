"""clusterspace: cluster space specification and control of mobile multirobot systems.

The method is Kitts & Mas, "Cluster Space Specification and Control of Mobile Multirobot
Systems", IEEE/ASME Trans. Mechatronics, 2009. A group of robots is driven as one body: the
cluster's position, orientation, the robots' relative orientations and the cluster's shape.

Importing this package needs numpy only; sympy, the simulator, the pilot station and the
ROS 2 transport load on demand: the subpackages (``cs.control``, ``cs.loop``, ``cs.sim``, ...)
are imported when first named.

Examples
--------
>>> import clusterspace as cs
>>> cl = cs.cluster("line2")
>>> C = cl.forward([1.0, 0.0, 0.0, -1.0, 0.0, 0.0])
>>> dict(zip(cl.cluster_vars, C.round(6).tolist()))["d"]
1.0
"""

from clusterspace.base import SingularConfigurationError, compass_to_yaw, wrap_angle, yaw_to_compass
from clusterspace.kinematics import (
    DOF,
    TABLE_I,
    Cluster,
    ClusterVariable,
    ConvergenceError,
    cluster,
    cluster_names,
    compose,
    define_cluster,
    dof,
)

__version__ = "0.1.0"

__all__ = [
    "DOF",
    "TABLE_I",
    "Cluster",
    "ClusterVariable",
    "ConvergenceError",
    "SingularConfigurationError",
    "__version__",
    "cluster",
    "cluster_names",
    "compass_to_yaw",
    "compose",
    "define_cluster",
    "dof",
    "wrap_angle",
    "yaw_to_compass",
]


#: Subpackages imported on first use as attributes (``cs.sim.build_session(...)``).
_SUBPACKAGES = ("analysis", "control", "io", "kinematics", "loop", "models", "pilot", "results",
                "scenario", "sim")


def __getattr__(name: str) -> object:
    if name in _SUBPACKAGES:
        import importlib

        return importlib.import_module(f"clusterspace.{name}")
    raise AttributeError(f"module 'clusterspace' has no attribute {name!r}")
