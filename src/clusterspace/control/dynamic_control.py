"""Force-level cluster-space control: the Jacobian-transpose and the partitioned laws.

Both laws compute a cluster-space force ``F_c`` and apply ``F_r = J^T F_c`` to the robots
(Mas & Kitts, IEEE Access 2014; Craig's partitioned control of manipulators):

- **Jacobian transpose** (:func:`jacobian_transpose_force`): a PD law in cluster space,
  ``F_c = K_p e + K_v e_dot``, no model. Simple and robust, but each variable's response
  depends on the configuration-dependent ``M_c`` and the coupling terms ``V_c``, ``G_c``.
- **Partitioned, model-based** (:func:`partitioned_force`):
  ``F_c = M_c^ (C_ddot_des + K_v e_dot + K_p e [+ K_i int e]) + V_c^ + G_c^`` with the
  controller's own model ``^`` (which may be wrong: mass, drag, current). With the exact model
  each variable obeys ``e_ddot + K_v e_dot + K_p e = 0``: decoupled and critically damped for
  :func:`critically_damped_gains`.

:func:`limit_forces` scales the *whole* robot force vector so that every actuator is within
its limits: the applied ``F_c`` keeps its direction in cluster space (a saturated actuator
would otherwise bend it and couple the variables). The laws are plain functions over a
:class:`~clusterspace.models.dynamics.ClusterDynamics` (the model) and arrays (the data);
:class:`DynamicClusterController` holds the integral state on top.

The laws assume actuators that make any ``F_r`` (fully actuated robots, for example
:func:`~clusterspace.models.dynamics.otter_usv` with ``fully_actuated=True``, or the 4-DOF
:func:`~clusterspace.models.dynamics.bluerov2_heavy`, whose net weight the partitioned law
holds through ``G_c``): with two propellers or wheels, or a blimp's missing sideways
thrust, the sway component of each robot's force is dropped by the allocation.

Examples
--------
>>> import numpy as np
>>> from clusterspace.kinematics import cluster
>>> from clusterspace.models.dynamics import ClusterDynamics, otter_usv
>>> dyn = ClusterDynamics(cluster("line2"), otter_usv(fully_actuated=True))
>>> ctrl = DynamicClusterController(dyn, "partitioned", bandwidth=0.5)
>>> R, dR = dyn.cluster.inverse(np.array([0, 0, 0, 0, 0, 5.0])), np.zeros(6)
>>> u = ctrl.step(R, dR, np.array([0, 0, 0, 0, 0, 6.0]), np.zeros(6), np.zeros(6), 0.05)
>>> bool(u[0, 0] > 0 > u[1, 0])  # the boats (both facing +x) push apart along x
True
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import wrap_angle_array
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "LAWS",
    "ClusterModel",
    "DynamicClusterController",
    "ForceLawController",
    "ForceLawState",
    "ForceStepInfo",
    "cluster_error",
    "critically_damped_gains",
    "jacobian_transpose_force",
    "limit_forces",
    "partitioned_force",
]

LAWS = ("jacobian_transpose", "partitioned")


class ClusterModel(Protocol):
    """What the laws need of a cluster-space dynamic model: the interface of
    :class:`clusterspace.models.dynamics.ClusterDynamics` (the control layer does not import
    the models layer)."""

    cluster: Cluster
    model: Any  # the robots' parameters: ``model.actuation`` has ``lower``, ``upper``

    @property
    def n(self) -> int: ...

    def terms(self, C: ArrayLike, dC: ArrayLike) -> tuple[NDArray, NDArray, NDArray]: ...

    def robot_forces(self, C: ArrayLike, F_c: ArrayLike) -> NDArray: ...

    def actuator_commands(self, R: ArrayLike, F_r: ArrayLike) -> NDArray: ...

    def world_forces(self, R: ArrayLike, u: ArrayLike) -> NDArray: ...


def critically_damped_gains(bandwidth: ArrayLike, size: int, *, integral: bool = False
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                       NDArray[np.float64]]:
    """Per-variable gains of ``e_ddot + K_v e_dot + K_p e (+ K_i int e) = 0`` with every pole
    at ``-bandwidth`` (rad/s).

    Without integral action ``(s + w)^2``: ``K_p = w^2``, ``K_v = 2 w``; with it
    ``(s + w)^3``: ``K_p = 3 w^2``, ``K_v = 3 w``, ``K_i = w^3``.

    Returns
    -------
    Kp, Kv, Ki : ndarray, shape (size,)
    """
    w = np.broadcast_to(np.asarray(bandwidth, dtype=float), (size,)).copy()
    if not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"bandwidth: expected finite values > 0 (rad/s), got {w.tolist()}")
    if integral:
        return 3 * w**2, 3 * w, w**3
    return w**2, 2 * w, np.zeros(size)


def cluster_error(dyn: ClusterModel, C: ArrayLike, C_des: ArrayLike) -> NDArray[np.float64]:
    """``C_des - C`` with angle variables wrapped to (-pi, pi].

    Parameters
    ----------
    dyn : ClusterModel
        The controller's model of the cluster (a ``ClusterDynamics``).
    C, C_des : array, (..., N)
        Cluster pose and desired pose.
    """
    e = np.asarray(C_des, dtype=float) - np.asarray(C, dtype=float)
    mask = dyn.cluster.angle_mask
    e[..., mask] = wrap_angle_array(e[..., mask])
    return e


def jacobian_transpose_force(dyn: ClusterModel, C: ArrayLike, dC: ArrayLike,
                             C_des: ArrayLike, dC_des: ArrayLike, Kp: ArrayLike,
                             Kv: ArrayLike) -> NDArray[np.float64]:
    """``F_c = K_p e + K_v e_dot``, (..., N).

    Parameters
    ----------
    dyn : ClusterModel
        The controller's model of the cluster (a ``ClusterDynamics``).
    C, dC : array, (..., N)
        Cluster pose and velocity.
    C_des, dC_des : array, (..., N)
        Desired pose and velocity.
    Kp, Kv : array, (N,)
        Stiffness and damping per variable (N/m, N s/m, N m/rad, ...).
    """
    e = cluster_error(dyn, C, C_des)
    return np.asarray(Kp) * e + np.asarray(Kv) * (np.asarray(dC_des, float) - np.asarray(dC))


def partitioned_force(dyn: ClusterModel, C: ArrayLike, dC: ArrayLike, C_des: ArrayLike,
                      dC_des: ArrayLike, ddC_des: ArrayLike, Kp: ArrayLike, Kv: ArrayLike,
                      Ki: ArrayLike = 0.0, e_int: ArrayLike = 0.0) -> NDArray[np.float64]:
    """``F_c = M_c^ (C_ddot_des + K_v e_dot + K_p e + K_i int e) + V_c^ + G_c^``, with
    ``dyn`` the controller's model, (..., N).

    Parameters
    ----------
    dyn : ClusterModel
        The controller's model of the cluster (a ``ClusterDynamics``).
    C, dC : array, (..., N)
        Cluster pose and velocity.
    C_des, dC_des, ddC_des : array, (..., N)
        Desired pose, velocity and acceleration.
    Kp, Kv, Ki : array, (N,)
        Gains per variable (1/s^2, 1/s, 1/s^3): :func:`critically_damped_gains`.
    e_int : array, (..., N)
        Integral of the error.
    """
    e = cluster_error(dyn, C, C_des)
    ed = np.asarray(dC_des, dtype=float) - np.asarray(dC, dtype=float)
    a = (np.asarray(ddC_des, dtype=float) + np.asarray(Kv) * ed + np.asarray(Kp) * e
         + np.asarray(Ki) * np.asarray(e_int))
    M_c, V_c, G_c = dyn.terms(C, dC)
    return (M_c @ a[..., None])[..., 0] + V_c + G_c


def limit_forces(dyn: ClusterModel, R: ArrayLike, F_r: ArrayLike
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Actuator commands for ``F_r``, scaled as one vector into the actuator limits.

    Parameters
    ----------
    dyn : ClusterModel
        Gives the robots' actuators (a ``ClusterDynamics``).
    R : array, (N,)
        Robot poses.
    F_r : array, (N,)
        Requested world-frame robot forces.

    Returns
    -------
    u : ndarray, (n, k)
        Actuator commands, every one within its limits.
    F_r : ndarray, (N,)
        The robot forces those commands make (``scale`` times the request, less any part the
        actuators cannot make).
    scale : float
        In (0, 1]: 1 when nothing saturates.
    """
    act = dyn.model.actuation
    u = dyn.actuator_commands(R, F_r)
    lo, hi = act.lower, act.upper
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(u > hi, hi / u, np.where(u < lo, lo / u, 1.0))
    scale = float(min(1.0, ratio.min()))
    u = np.clip(u * scale, lo, hi)  # a no-op up to rounding
    return u, dyn.world_forces(R, u), scale


class DynamicClusterController:
    """A force-level cluster controller: one of :data:`LAWS` with its gains and state.

    Parameters
    ----------
    model : ClusterModel
        The *controller's* model, a :class:`~clusterspace.models.dynamics.ClusterDynamics`
        (cluster and robot dynamics, possibly mismatched with the plant: see
        :meth:`~clusterspace.models.dynamics.PlanarBody.with_`).
    law : {"partitioned", "jacobian_transpose"}
    bandwidth : float or array
        Closed-loop bandwidth per cluster variable (rad/s), critically damped.
    integral : bool
        Add integral action (partitioned law): removes steady errors from an unmodelled
        current or drag.
    stiffness, damping : array, optional
        Jacobian-transpose law: ``K_p`` (N/m, N m/rad, ...) and ``K_v`` (N s/m, ...) per
        variable. By default, from ``m = diag(M_c)`` at the first step,
        ``K_p = m bandwidth^2`` and ``K_v = 2 sqrt(K_p m)``: both laws then start with the same
        nominal response.
    """

    def __init__(self, model: ClusterModel, law: str = "partitioned", *,
                 bandwidth: ArrayLike = 0.5, integral: bool = False,
                 stiffness: ArrayLike | None = None, damping: ArrayLike | None = None
                 ) -> None:
        if law not in LAWS:
            raise ValueError(f"law: expected one of {LAWS}, got {law!r}")
        missing = [a for a in ("cluster", "model", "terms", "robot_forces",
                               "actuator_commands", "world_forces") if not hasattr(model, a)]
        if missing:
            raise ValueError(f"model: expected a ClusterDynamics, got {model!r} (no "
                             f"{', '.join(missing)})")
        self.model = model
        self.law = law
        N = model.cluster.size
        self.Kp, self.Kv, self.Ki = critically_damped_gains(bandwidth, N, integral=integral)
        self.bandwidth = np.broadcast_to(np.asarray(bandwidth, float), (N,)).copy()
        self._stiffness = None if stiffness is None else np.asarray(stiffness, dtype=float)
        self._damping = None if damping is None else np.asarray(damping, dtype=float)
        self.e_int = np.zeros(N)
        self.last: dict[str, Any] = {}

    def reset(self) -> None:
        """Forget the integral state."""
        self.e_int[:] = 0.0

    def step(self, R: ArrayLike, dR: ArrayLike, C_des: ArrayLike, dC_des: ArrayLike,
             ddC_des: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Actuator commands ``(n, k)`` for measured robot poses and velocities ``R, dR``
        ``(N,)`` and the desired cluster motion; ``dt`` advances the integral state.
        ``self.last`` holds ``C``, ``F_c`` (requested), ``F_r`` (applied) and ``scale``."""
        cl = self.model.cluster
        R = np.asarray(R, dtype=float)
        C = cl.forward(R)
        dC = cl.cluster_velocity(R, dR)
        if self.law == "partitioned":
            F_c = partitioned_force(self.model, C, dC, C_des, dC_des, ddC_des, self.Kp,
                                    self.Kv, self.Ki, self.e_int)
        else:
            if self._stiffness is None or self._damping is None:
                M_c, _, _ = self.model.terms(C, np.zeros_like(C))
                m = np.diag(M_c)
                if self._stiffness is None:
                    self._stiffness = m * self.bandwidth**2
                if self._damping is None:
                    self._damping = 2 * np.sqrt(self._stiffness * m)
            F_c = jacobian_transpose_force(self.model, C, dC, C_des, dC_des, self._stiffness,
                                           self._damping)
        F_r = self.model.robot_forces(C, F_c)
        u, applied, scale = limit_forces(self.model, R, F_r)
        if self.Ki.any() and scale >= 1.0:  # conditional integration: no wind-up when limited
            self.e_int += cluster_error(self.model, C, C_des) * float(dt)
        self.last = dict(C=C, dC=dC, F_c=F_c, F_r=applied, scale=scale)
        return u


# ---------------------------------------------------------------------------- in the loop
class ForceLawState:
    """The changing state of a :class:`ForceLawController`: the velocity observer, the
    integral of the error and the last desired velocity (for ``C_ddot_des``).

    Attributes
    ----------
    C, dC : ndarray or None
        The observer's cluster pose and velocity (None before the first estimate).
    ddC : ndarray
        The acceleration the model predicts for the forces applied last tick.
    e_int : ndarray
        Integral of the error (partitioned law with integral action).
    dC_des : ndarray or None
        The desired velocity of the previous tick.

    Parameters
    ----------
    size : int
        Number of cluster variables.
    """

    __slots__ = ("C", "dC", "dC_des", "ddC", "e_int")

    def __init__(self, size: int) -> None:
        self.C: NDArray[np.float64] | None = None
        self.dC: NDArray[np.float64] | None = None
        self.ddC = np.zeros(size)
        self.e_int = np.zeros(size)
        self.dC_des: NDArray[np.float64] | None = None


class ForceStepInfo:
    """What a :class:`ForceLawController` tick did (the session's ``ControlInfo``).

    Parameters
    ----------
    condition : float
        Condition number of J^-1 at the estimate.
    saturated : bool
        True if the force limits scaled the command down.
    reason : str
        Why the tick commanded zero force ("" when it did not).
    scale : float
        The factor the force limits applied (1: none).
    F_c : ndarray or None
        The cluster-space force commanded (None when none was).
    """

    __slots__ = ("F_c", "condition", "reason", "saturated", "scale")

    def __init__(self, condition: float, saturated: bool, reason: str, scale: float,
                 F_c: NDArray[np.float64] | None) -> None:
        self.condition = condition
        self.saturated = saturated
        self.reason = reason
        self.scale = scale
        self.F_c = F_c


class ForceLawController:
    """A force-level law as a servo-loop controller (``clusterspace.loop.Controller``).

    The session hands a controller the estimated cluster pose only; the force laws also need
    its velocity. A second-order Luenberger observer per cluster variable gives it, driven
    by the acceleration the controller's model predicts for the forces it applied,
    ``C_ddot_m = M_c^-1 (F_c - V_c - G_c)`` (so it does not lag while the cluster
    accelerates), both poles at ``-observer_bandwidth``::

        C_o' = dC_o + 2 w_o (C_hat - C_o),   dC_o' = C_ddot_m + w_o^2 (C_hat - C_o)

    integrated once per tick. Its output takes the place of the velocity-level law's
    ``dR_cmd``: the applied world-frame robot forces ``F_r = J^T F_c`` (N, N m), already
    scaled as one vector into the actuator limits (:func:`limit_forces`);
    :meth:`actuator_commands` is the matching adapter (the session's ``adapter``), which
    allocates them to the actuators. ``C_ddot_des`` is the difference of successive desired
    velocities.

    Parameters
    ----------
    model : ClusterModel
        The controller's model (a ``ClusterDynamics``, possibly mismatched with the plant).
    law : {"partitioned", "jacobian_transpose"}
    C0 : array, (N,)
        The cluster pose the Jacobian-transpose gains are taken at (its ``diag(M_c)``).
    bandwidth : float or array
        Closed-loop bandwidth per variable, rad/s (critically damped).
    integral : bool
        Integral action (partitioned law), ``(s + w)^3``.
    observer_bandwidth : float
        Bandwidth of the velocity observer, rad/s.
    condition_limit : float
        Above this condition number of ``J^-1`` the tick commands zero ("singular").
    """

    def __init__(self, model: ClusterModel, law: str, C0: ArrayLike, *,
                 bandwidth: ArrayLike = 0.5, integral: bool = False,
                 observer_bandwidth: float = 4.0, condition_limit: float = 1e3) -> None:
        if law not in LAWS:
            raise ValueError(f"law: expected one of {LAWS}, got {law!r}")
        if not (np.isfinite(observer_bandwidth) and observer_bandwidth > 0):
            raise ValueError(f"observer_bandwidth: expected a number > 0 (rad/s), got "
                             f"{observer_bandwidth!r}")
        self.model = model
        self.cluster = model.cluster
        self.law = law
        N = self.cluster.size
        self.Kp, self.Kv, self.Ki = critically_damped_gains(bandwidth, N, integral=integral)
        if law == "jacobian_transpose":
            # the same nominal response as the partitioned law at C0 (DynamicClusterController)
            M_c, _, _ = model.terms(np.asarray(C0, dtype=float), np.zeros(N))
            m = np.diag(M_c)
            self.stiffness = m * self.Kp
            self.damping = 2 * np.sqrt(self.stiffness * m)
        self.observer_bandwidth = float(observer_bandwidth)
        self.condition_limit = float(condition_limit)

    def initial_state(self) -> ForceLawState:
        """A fresh state: no observer estimate, no integral."""
        return ForceLawState(self.cluster.size)

    def _observe(self, state: ForceLawState, C_hat: NDArray[np.float64], dt: float) -> None:
        if state.C is None:
            state.C, state.dC = C_hat.copy(), np.zeros_like(C_hat)
            return
        w = self.observer_bandwidth
        C_p = state.C + state.dC * dt + 0.5 * state.ddC * dt * dt  # predicted by the model
        dC_p = state.dC + state.ddC * dt
        r = cluster_error(self.model, C_p, C_hat)  # wrapped residual
        state.C = C_p + 2 * w * dt * r
        state.dC = dC_p + w * w * dt * r
        mask = self.cluster.angle_mask
        state.C[mask] = wrap_angle_array(state.C[mask])

    def step(self, state: ForceLawState, C_hat: NDArray[np.float64], C_des: NDArray[np.float64],
             dC_des: NDArray[np.float64], dt: float
             ) -> tuple[NDArray[np.float64], ForceLawState, ForceStepInfo]:
        """``(F_r, state, info)``: the applied robot forces (N,) for this tick."""
        N = self.cluster.size
        zero = np.zeros(N)
        if not (np.isfinite(C_des).all() and np.isfinite(dC_des).all()):
            return zero, self.initial_state(), ForceStepInfo(float("nan"), False, "no input",
                                                             0.0, None)
        C_hat = np.asarray(C_hat, dtype=float)
        cond = float(self.cluster.condition(C_hat))  # inf where J^-1 is undefined
        if not cond <= self.condition_limit:
            return zero, self.initial_state(), ForceStepInfo(cond, False, "singular", 0.0, None)
        self._observe(state, C_hat, dt)
        C, dC = state.C, state.dC
        ddC_des = zero if state.dC_des is None else (dC_des - state.dC_des) / dt
        state.dC_des = np.array(dC_des, dtype=float)
        if self.law == "partitioned":
            F_c = partitioned_force(self.model, C, dC, C_des, dC_des, ddC_des, self.Kp,
                                    self.Kv, self.Ki, state.e_int)
        else:
            F_c = jacobian_transpose_force(self.model, C, dC, C_des, dC_des, self.stiffness,
                                           self.damping)
        R = self.cluster.inverse(C)
        _, F_r, scale = limit_forces(self.model, R, self.model.robot_forces(C, F_c))
        M_c, V_c, G_c = self.model.terms(C, dC)
        # the model's acceleration under the applied forces (fully actuated: scale F_c)
        state.ddC = np.linalg.solve(M_c, scale * F_c - V_c - G_c)
        if self.Ki.any() and scale >= 1.0:  # conditional integration: no wind-up
            state.e_int = state.e_int + cluster_error(self.model, C, C_des) * float(dt)
        return F_r, state, ForceStepInfo(cond, scale < 1.0, "", scale, F_c)

    def actuator_commands(self, poses: ArrayLike, F_r: ArrayLike) -> NDArray[np.float64]:
        """The adapter: actuator commands ``(n, k)`` for robot forces ``F_r`` at ``poses``
        (``(n, 3)``; ``F_r`` as ``(n, 3)`` or ``(N,)``); zero forces give zero commands."""
        R = np.asarray(poses, dtype=float).reshape(-1)
        u = self.model.actuator_commands(R, np.asarray(F_r, dtype=float).reshape(-1))
        act = self.model.model.actuation
        return np.clip(u, act.lower, act.upper)  # rounding of the limited forces
