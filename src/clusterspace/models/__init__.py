"""Robot plants and adapters, sensors and estimators (the ``models`` layer).

- :mod:`~clusterspace.models.robots`: :class:`HolonomicRobot`, :class:`DifferentialDriveRobot`
  (with the look-ahead adapter from J^-1's world-frame velocities to ``(v, omega)``).
- :mod:`~clusterspace.models.sensors`: :class:`GPS`, :class:`Compass`, :class:`Odometry` and
  the measurement records.
- :mod:`~clusterspace.models.estimators`: :class:`RawEstimator` (the paper's pass-through)
  and :class:`FusedEstimator` (per-robot EKF).
- :mod:`~clusterspace.models.cluster_estimator`: :class:`ClusterEstimator` (one EKF of the
  whole cluster vector, with process noise per kind of variable).
- 3-D: :mod:`~clusterspace.models.robots3d` (:class:`MultirotorRobot`, :class:`BlimpRobot`,
  :class:`RigidBodyRobot`), :mod:`~clusterspace.models.sensors3d` (:class:`GPS3D`,
  :class:`Barometer`, :class:`AttitudeSensor`), :mod:`~clusterspace.models.estimator3d`
  (:class:`RawEstimator3D`, :class:`FusedEstimator3D`).
- :mod:`~clusterspace.models.fields`: scalar fields in the world (:class:`GaussianPlume`,
  :class:`Ridge`, :class:`Saddle`, :class:`GridField`) and :class:`FieldSensor`, their
  per-robot sampler.
- :mod:`~clusterspace.models.dynamics`: force-driven robots (:func:`amigobot`, :func:`otter_usv`,
  :class:`PlanarBody`) and the cluster-space dynamic model :class:`ClusterDynamics`
  (docs/dynamics.md).

Examples
--------
>>> import numpy as np
>>> from clusterspace.models import GPS, RawEstimator
>>> rng = np.random.default_rng(7)
>>> gps, est = GPS(cep_m=0.0, stagger=False), RawEstimator(2)
>>> R = est.update(0.0, gps.poll(0.0, [[1, 2, 0], [3, 4, 0]], None, rng))
>>> R.tolist()
[1.0, 2.0, nan, 3.0, 4.0, nan]
"""

from clusterspace.models.cluster_estimator import ClusterEstimator
from clusterspace.models.dynamics import ClusterDynamics, PlanarBody, amigobot, otter_usv
from clusterspace.models.estimator3d import FusedEstimator3D, RawEstimator3D
from clusterspace.models.estimators import FusedEstimator, RawEstimator
from clusterspace.models.fields import (
    FieldSensor,
    FieldSum,
    GaussianPlume,
    GridField,
    Ridge,
    Saddle,
)
from clusterspace.models.robots import (
    DifferentialDriveRobot,
    HolonomicRobot,
    RobotState,
    uncontrollable_variables,
)
from clusterspace.models.robots3d import (
    BlimpRobot,
    MultirotorRobot,
    RigidBodyRobot,
    RigidBodyState,
)
from clusterspace.models.sensors import (
    CEP_TO_SIGMA,
    GPS,
    Compass,
    CompassReading,
    FieldSample,
    GaussMarkov,
    GPSFix,
    Measurement,
    MeasurementBatch,
    Odometry,
    OdometryReading,
    PoseReading,
    cep_to_sigma,
)
from clusterspace.models.sensors3d import (
    GPS3D,
    AttitudeReading,
    AttitudeSensor,
    Barometer,
    BarometerReading,
    GPSFix3D,
)

__all__ = [
    "CEP_TO_SIGMA",
    "GPS",
    "GPS3D",
    "AttitudeReading",
    "AttitudeSensor",
    "Barometer",
    "BarometerReading",
    "BlimpRobot",
    "ClusterDynamics",
    "ClusterEstimator",
    "Compass",
    "CompassReading",
    "DifferentialDriveRobot",
    "FieldSample",
    "FieldSensor",
    "FieldSum",
    "FusedEstimator",
    "FusedEstimator3D",
    "GPSFix",
    "GPSFix3D",
    "GaussMarkov",
    "GaussianPlume",
    "GridField",
    "HolonomicRobot",
    "Measurement",
    "MeasurementBatch",
    "MultirotorRobot",
    "Odometry",
    "OdometryReading",
    "PlanarBody",
    "PoseReading",
    "RawEstimator",
    "RawEstimator3D",
    "Ridge",
    "RigidBodyRobot",
    "RigidBodyState",
    "RobotState",
    "Saddle",
    "amigobot",
    "cep_to_sigma",
    "otter_usv",
    "uncontrollable_variables",
]
