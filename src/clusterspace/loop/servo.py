"""The estimate-to-command part of a servo tick as one compiled call.

A tick of :class:`~clusterspace.loop.Session` runs, between sensing and actuating: the
estimator's update and health check, KIN (``cluster.forward``) and the controller's step (law,
J^-1, monitor, limits). Called part by part from Python, the argument checks, the objects built
per call and the copies between the parts cost several times the arithmetic on three robots.
:class:`FusedServoTick` runs them as one compiled call of :func:`servo_tick`, which composes
the parts' own compiled kernels (nothing of them is written twice):

- :func:`clusterspace.models.estimators._raw_update_kernel` and ``_raw_health``: the
  paper's raw estimator (:class:`~clusterspace.models.estimators.RawEstimator`), on its own
  arrays, so that the estimator object stays current;
- the cluster's compiled KIN (``_forward_into`` of its generated ``forward1``);
- :func:`clusterspace.control.controller.control_tick`: the controller's fused step.

The controller's state lives in arrays the servo tick owns (``ControllerState`` is built only
on request, :meth:`FusedServoTick.state`). It applies where every part has its compiled form
(:meth:`FusedServoTick.applies`); the session takes the parts one by one otherwise, and for
anything the fast path does not decide itself (a fault's message, a measurement that names no
robot, a pose at which KIN is undefined) it asks the parts, which say why.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clusterspace.control.controller import (
    NO_INPUT,
    REASONS,
    ClusterController,
    ControllerState,
    compiled_tick,
)
from clusterspace.kinematics.cluster import code_digest, jit_kernel
from clusterspace.models.estimators import RawEstimator, _packed_measurements

__all__ = ["REASONS", "FusedServoTick", "servo_tick"]

#: What :func:`servo_tick` got to (its first return value).
BAD_MEASUREMENT, NOT_READY, UNFIT, NO_KIN, HELD, CONTROLLED = range(6)
# entries of the scalar state: ticks since the last reset, derivative history, held kappa,
# held J^-1
TICK, HAS_PREV, KAPPA, HAVE_JI = range(4)
# rows of the per-tick output: R_hat, C_hat, then control_tick's rows (dR, dC_cmd, error,
# de_filtered, integral, J^-1)
R_HAT, C_HAT, CONTROL = 0, 1, 2
# rows of the held controller state: e_prev, de_filtered, integral, then J^-1
E_PREV, DE_PREV, INTEGRAL, JI = 0, 1, 2, 3


def servo_tick(
    R3: NDArray[np.float64],
    tp: NDArray[np.float64],
    head: NDArray[np.float64],
    body: NDArray[np.float64],
    t: float,
    timeouts: NDArray[np.float64],
    angles: NDArray[np.int64],
    law: NDArray[np.float64],
    config: NDArray[np.float64],
    C_des: NDArray[np.float64],
    dC_des: NDArray[np.float64],
    mem: NDArray[np.float64],
    sc: NDArray[np.float64],
    dt: float,
    every: int,
    layout: NDArray[np.int64],
    control: bool,
    out: NDArray[np.float64],
) -> tuple[int, int, float, float, bool, bool]:
    """Estimate, health check, KIN and controller step of one tick, in this order, each by
    its part's own kernel (globals replaced by the compiled kernels in the compiled copy).

    ``R3``, ``tp``: the raw estimator's poses and stamps (updated in place). ``mem`` (3 + N,
    N) and ``sc`` (4,): the controller's state (rows ``e_prev, de_filtered, integral, J^-1``;
    tick, has_prev, held kappa, held J^-1), updated in place after a step that did not lose
    its input. ``out`` (7 + N, N), fresh each tick, receives ``R_hat``, ``C_hat`` and
    :func:`~clusterspace.control.controller.control_tick`'s rows. ``control`` False (a
    latched hold) stops before the step.

    Returns ``(stage, reason, kappa, scale, saturated, guard)``: how far the tick got
    (:data:`BAD_MEASUREMENT` ... :data:`CONTROLLED`) and, for a controlled tick, what
    ``control_tick`` returned.
    """
    if _raw_update_kernel(R3, tp, head, body):  # noqa: F821 (compiled kernels, replaced)
        return BAD_MEASUREMENT, 0, math.nan, 0.0, False, False
    n = R3.shape[0]
    for i in range(n):  # RawEstimator.ready
        if tp[i, 0] == -math.inf or tp[i, 1] == -math.inf:
            return NOT_READY, 0, math.nan, 0.0, False, False
    R_hat = out[R_HAT]
    for i in range(n):
        for j in range(3):
            R_hat[3 * i + j] = R3[i, j]
    if not _raw_health(tp, t, timeouts[0], timeouts[1]):  # noqa: F821 (RawEstimator.fault)
        return UNFIT, 0, math.nan, 0.0, False, False
    C_hat = out[C_HAT]
    if not forward_into(R_hat, C_hat, angles):  # noqa: F821 (the cluster's KIN)
        return NO_KIN, 0, math.nan, 0.0, False, False
    if not control:
        return HELD, 0, math.nan, 0.0, False, False
    tick = int(sc[TICK]) + 1
    evaluate = sc[HAVE_JI] == 0.0 or (tick - 1) % every == 0
    N = C_hat.size
    rows = out[CONTROL:]
    reason, kappa, scale, saturated, guard = control_tick(  # noqa: F821
        law, config, C_hat, C_des, dC_des, mem[E_PREV], mem[DE_PREV], mem[INTEGRAL],
        sc[HAS_PREV] != 0.0, dt, mem[JI:], sc[KAPPA], evaluate, layout, rows)
    if reason == NO_INPUT:
        return CONTROLLED, reason, kappa, scale, saturated, guard
    # the state ClusterController._step_fused would return
    sc[TICK] = tick
    sc[HAS_PREV] = 1.0
    if evaluate:
        have = kappa < math.inf
        sc[HAVE_JI] = 1.0 if have else 0.0
        if have:
            for r in range(N):
                for c in range(N):
                    mem[JI + r, c] = rows[5 + r, c]
    sc[KAPPA] = kappa
    for c in range(N):
        mem[E_PREV, c] = rows[2, c]
        mem[DE_PREV, c] = rows[3, c]
        mem[INTEGRAL, c] = rows[4, c]
    return CONTROLLED, reason, kappa, scale, saturated, guard


_SERVO_TICKS: dict[str, Any] = {}


def _compiled_servo_tick(cluster: Any, tick: Any) -> Any:
    """:func:`servo_tick` compiled for ``cluster``'s generated kernels (shared by clusters
    with the same kernels)."""
    from clusterspace.models import estimators
    from clusterspace.models.rollout import compiled_family

    key = code_digest(cluster._forward1) + code_digest(cluster._inverse_jacobian1)
    if key not in _SERVO_TICKS:
        raw = compiled_family("raw_estimator", estimators._RAW_KERNELS)
        forward = cluster._compiled_forward
        if forward is None:
            forward = cluster._compile_forward()
        replace = {"_raw_update_kernel": raw["_raw_update_kernel"],
                   "_raw_health": raw["_raw_health"], "forward_into": forward,
                   "control_tick": tick}
        import os

        cache = os.path.isfile(cluster._forward1.__code__.co_filename) and os.path.isfile(
            cluster._inverse_jacobian1.__code__.co_filename)
        _SERVO_TICKS[key] = jit_kernel(servo_tick, replace=replace, variant=key,
                                       error_model="numpy", cache=cache)
    return _SERVO_TICKS[key]


class FusedServoTick:
    """Estimate, health check, KIN and controller step of a servo tick as one compiled call.

    Parameters
    ----------
    estimator : RawEstimator
    cluster : Cluster
    controller : ClusterController
        Parts for which :meth:`applies` is True (else ``ValueError``).
    dt : float
        Servo period, s.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> s = cs.sim.build_session("paper-fig7")
    >>> servo = FusedServoTick(s.estimator, s.cluster, s.controller, s.dt)
    >>> meas = s.plant.sense(0.0)
    >>> stage, *_ = servo(0.0, meas, *s.desired(0.0))
    >>> stage == NOT_READY   # no compass reading yet
    True
    """

    def __init__(self, estimator: RawEstimator, cluster: Any, controller: ClusterController,
                 dt: float) -> None:
        if not self.applies(estimator, cluster, controller):
            raise ValueError("FusedServoTick: expected a compiled RawEstimator, a cluster with "
                             "compiled KIN and a ClusterController with a fused tick")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: expected a positive finite period, got {dt!r}")
        self.parts = (estimator, cluster, controller)
        self.estimator, self.cluster, self.controller = estimator, cluster, controller
        self.dt = float(dt)
        N = cluster.size
        self._N = N
        self._kernel = _compiled_servo_tick(cluster, controller._tick)
        self._timeouts = np.array([estimator.position_timeout, estimator.heading_timeout])
        self._mem = np.zeros((3 + N, N))
        self._sc = np.zeros(4)
        self._out_shape = (CONTROL + 5 + N, N)
        self.reset()

    @staticmethod
    def applies(estimator: Any, cluster: Any, controller: Any) -> bool:
        """Whether these parts have the compiled forms :func:`servo_tick` composes: a
        :class:`RawEstimator` on numba, a cluster with a compiled KIN and a
        :class:`ClusterController` whose tick is one compiled call on that cluster."""
        return (type(estimator) is RawEstimator and estimator.backend == "numba"
                and isinstance(controller, ClusterController) and controller.fused
                and controller.cluster is cluster and controller._project is None
                and getattr(cluster, "_conv", None) is None
                and estimator.n == cluster.n and 3 * cluster.n == cluster.size
                and compiled_tick(cluster) is controller._tick
                and (cluster._compiled_forward or cluster._compile_forward()) is not False)

    def reset(self) -> None:
        """The controller's state back to ``controller.initial_state()``."""
        self._mem[:] = 0.0
        self._sc[:] = (0.0, 0.0, math.inf, 0.0)

    def set_state(self, state: ControllerState) -> None:
        """Go on from ``state`` (from :meth:`ClusterController.step`, :meth:`state` or
        ``initial_state()``).

        Raises
        ------
        ValueError
            An array of ``state`` without the cluster's shape, naming the field.
        """
        N = self._N
        mem, sc = self._mem, self._sc
        arrays = [("integral", state.integral, (N,)), ("de_filtered", state.de_filtered, (N,)),
                  ("e_prev", state.e_prev, (N,)), ("inverse_jacobian", state.inverse_jacobian,
                                                   (N, N))]
        for name, a, shape in arrays:
            if a is not None and np.shape(a) != shape:
                raise ValueError(f"state.{name}: expected shape {shape}, got {np.shape(a)}")
        mem[INTEGRAL] = state.integral
        mem[DE_PREV] = state.de_filtered
        mem[E_PREV] = 0.0 if state.e_prev is None else state.e_prev
        mem[JI:] = 0.0 if state.inverse_jacobian is None else np.asarray(state.inverse_jacobian)
        sc[:] = (state.tick, state.e_prev is not None, state.condition,
                 state.inverse_jacobian is not None)

    def state(self) -> ControllerState:
        """A copy of the controller's state, as :meth:`ClusterController.step` returns it."""
        mem, sc = self._mem, self._sc
        have_prev = sc[HAS_PREV] != 0.0
        return ControllerState(
            int(sc[TICK]), mem[INTEGRAL].copy(), mem[E_PREV].copy() if have_prev else None,
            mem[DE_PREV].copy(), mem[JI:].copy() if sc[HAVE_JI] else None, float(sc[KAPPA]))

    def __call__(
        self, t: float, measurements: Any, C_des: NDArray[np.float64],
        dC_des: NDArray[np.float64], control: bool = True,
    ) -> tuple[int, NDArray[np.float64], int, float, float, bool, bool]:
        """One tick's estimate and command.

        Parameters
        ----------
        t : float
            Time of the tick, s.
        measurements : list
            What arrived since the last tick (as for ``RawEstimator.update``).
        C_des, dC_des : ndarray, shape (N,)
            Desired cluster pose and velocity, float64.
        control : bool
            False: stop after KIN (a latched hold), the controller's state untouched.

        Returns
        -------
        stage : int
            How far the tick got: :data:`NOT_READY` (a robot not seen yet), :data:`UNFIT`
            (``estimator.fault(t)`` says why), :data:`NO_KIN` (``cluster.forward`` says
            why), :data:`HELD` or :data:`CONTROLLED`.
        out : ndarray, shape (7 + N, N)
            Fresh each call: rows ``R_hat`` (from NOT_READY on: UNFIT and later), ``C_hat``
            (HELD and CONTROLLED), ``dR, dC_cmd, error, de_filtered, integral`` (CONTROLLED).
        reason, kappa, scale, saturated, guard
            The controller's (``StepInfo``), for a CONTROLLED tick.

        Raises
        ------
        ValueError
            A measurement that names no robot or has the wrong shape (the estimator's message).
        """
        est = self.estimator
        packed = _packed_measurements(measurements)
        out = np.empty(self._out_shape)
        if packed is not None:
            stage, reason, kappa, scale, saturated, guard = self._kernel(
                est._R3, est._tp, packed[0], packed[1], t, self._timeouts,
                self.cluster._c_angle_index, self.controller.law, self.controller._config,
                C_des, dC_des, self._mem, self._sc, self.dt, self.controller.jacobian_every,
                self.controller._layout, control, out)
            if stage != BAD_MEASUREMENT:
                return stage, out, reason, kappa, scale, saturated, guard
        est.update(t, measurements)  # raises, saying which measurement
        raise AssertionError("unreachable: the estimator took measurements the kernel refused")
