"""The interfaces of the servo loop's parts: what a :class:`~clusterspace.loop.Session` needs
from the plant it drives, the estimator it reads and the controller it runs.

They are :class:`typing.Protocol` s (structural types): anything with these methods is one,
no base class needed. The library's own parts satisfy them (the simulator's
:class:`~clusterspace.sim.SimulatedPlant`, the ROS 2 plant, both estimators of
:mod:`clusterspace.models.estimators`, :class:`~clusterspace.control.ClusterController` and
:class:`~clusterspace.control.templates.TemplateSwitcher`); ``tests/test_loop.py`` checks each
with :func:`check_parts`. The desired motion's interface is :class:`clusterspace.base.Motion`;
a motion that also has ``observe(t, measurements, R_hat)`` (a reactive one, such as
:class:`~clusterspace.control.navigation.FieldNavigator`) is handed each tick's measurements
and estimate (None when not fresh) before its setpoint is read. All arrays are ENU, SI,
radians.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from clusterspace.base import Motion

__all__ = [
    "CommandedEstimator",
    "ControlInfo",
    "Controller",
    "Estimator",
    "Motion",
    "Plant",
    "check_parts",
]


@runtime_checkable
class Plant(Protocol):
    """What the servo loop drives: simulated robots, robots over ROS 2, a replay.

    The session calls, once per servo tick at time ``t``::

        measurements = plant.sense(t)          # everything that arrived up to t (each once)
        R_true = plant.true_poses()            # (n, 3) or None
        plant.actuate(t, commands)             # (n, k) robot commands, held until the next
        plant.advance(t + dt)                  # sim: integrate to t + dt; real: wait until then
    """

    n: int

    def sense(self, t: float) -> list[Any]:
        """Measurements that arrived up to ``t``, each returned once, in arrival order:
        ``clusterspace.models.sensors`` records, or batches of them
        (:class:`~clusterspace.models.sensors.MeasurementBatch`, what the simulated plant
        returns); the estimators take both."""
        ...

    def actuate(self, t: float, commands: NDArray[np.float64]) -> None:
        """Send ``(n, k)`` robot commands at time ``t``; they hold until the next call."""
        ...

    def advance(self, t_next: float) -> None:
        """Simulated: integrate to ``t_next``. Real: return at (wall) time ``t_next``."""
        ...

    def true_poses(self) -> NDArray[np.float64] | None:
        """True ``(n, 3)`` poses ``(x, y, yaw)`` now, or None when unknown (real robots)."""
        ...

    def close(self) -> None:
        """Stop the robots and release resources; idempotent."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """Robot-space estimation: from measurements to estimated poses ``R_hat``."""

    @property
    def ready(self) -> bool:
        """Every robot has been seen (position and heading)."""
        ...

    def update(self, t: float, measurements: Iterable[Any]) -> NDArray[np.float64] | None:
        """Take the measurements that arrived by ``t``; the robot vector ``(x1, y1, th1,
        ...)`` at ``t`` (NaN for robots not seen yet)."""
        ...

    def fault(self, t: float) -> str | None:
        """None while the estimate is fit to control with, else why not, naming the robot.
        The session commands zero velocity while it is not None."""
        ...


@runtime_checkable
class CommandedEstimator(Estimator, Protocol):
    """An estimator that also predicts with the commanded velocities (no odometry)."""

    def command(self, t: float, commands: NDArray[np.float64]) -> None:
        """The ``(n, k)`` robot commands sent at ``t``, in the session's ``command_names``
        (the library's fused estimator reads them as body-frame ``(vx, vy, omega)`` or
        ``(v, omega)``, what the robot models' adapters give)."""
        ...


@runtime_checkable
class ControlInfo(Protocol):
    """What a controller tick did, as the session records it: the third thing
    :meth:`Controller.step` returns (a :class:`~clusterspace.control.StepInfo` for the
    library's controller; any object with these attributes for yours)."""

    condition: float
    saturated: bool
    reason: str


@runtime_checkable
class Controller(Protocol):
    """The cluster-space law: error, law, feed-forward, J^-1, guard and limits, from a state
    passed in and returned (the controller itself is fixed)."""

    def initial_state(self) -> Any:
        """A fresh state: no integral, no derivative memory, no held J^-1."""
        ...

    def step(self, state: Any, C_hat: NDArray[np.float64], C_des: NDArray[np.float64],
             dC_des: NDArray[np.float64], dt: float
             ) -> tuple[NDArray[np.float64], Any, ControlInfo]:
        """``(dR_cmd, new_state, info)``; ``info.reason`` is ``"no input"`` or ``"singular"``
        when it commanded zero."""
        ...


def check_parts(*, plant: Any = None, estimator: Any = None, controller: Any = None,
                motion: Any = None) -> None:
    """Raise ``TypeError`` naming each part that lacks a method its interface needs.

    For anyone writing their own plant, estimator, controller or desired motion: call it
    before handing the part to a :class:`~clusterspace.loop.Session`.

    Examples
    --------
    >>> from clusterspace.loop import check_parts
    >>> check_parts(plant=object())  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    TypeError: plant: missing n, sense, actuate, ... (a clusterspace.loop.Plant has n, sense, ...)
    """
    problems = []
    for name, part, proto in (("plant", plant, Plant), ("estimator", estimator, Estimator),
                              ("controller", controller, Controller),
                              ("motion", motion, Motion)):
        if part is None:
            continue
        if proto is Motion:
            if not callable(part):
                problems.append("motion: expected a callable motion(t) -> (C_des, dC_des) "
                                "(a Session also takes a constant C_des array)")
            continue
        missing = [m for m in _members(proto) if not _has(part, proto, m)]
        if missing:
            problems.append(f"{name}: missing {', '.join(missing)} (a clusterspace.loop."
                            f"{proto.__name__} has {', '.join(_members(proto))})")
    if problems:
        raise TypeError("; ".join(problems))


def _has(part: Any, proto: type, name: str) -> bool:
    """``part`` has ``name``; callable where the protocol declares a method."""
    if not hasattr(part, name):
        return False
    declared = vars(proto).get(name)
    return not callable(declared) or callable(getattr(part, name))


def _members(proto: type) -> list[str]:
    """The attributes and methods a protocol declares, in declaration order."""
    names = list(getattr(proto, "__annotations__", {}))
    names += [k for k, v in vars(proto).items()
              if not k.startswith("_") and (callable(v) or isinstance(v, property))]
    return list(dict.fromkeys(names))
