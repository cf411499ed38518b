"""The estimate-to-command part of a servo tick as one compiled call.

A tick of :class:`~clusterspace.loop.Session` runs, between sensing and actuating: the
estimator's update and health check, KIN (``cluster.forward``) and the controller's step (law,
J^-1, monitor, limits). Called part by part from Python, the argument checks, the objects built
per call and the copies between the parts cost several times the arithmetic on three robots.
:class:`FusedServoTick` runs them as one compiled call of :func:`servo_tick`, which composes
the parts' own compiled kernels (nothing of them is written twice):

- :func:`clusterspace.models.estimators._raw_update_stream` and ``_raw_health``: the
  paper's raw estimator (:class:`~clusterspace.models.estimators.RawEstimator`), on its own
  arrays, so that the estimator object stays current, fed the tick's batches as one row of
  their packed forms (made where each batch was made:
  :attr:`~clusterspace.models.sensors.MeasurementBatch.packed`);
- the cluster's compiled KIN (``_forward_into`` of its generated ``forward1``);
- :func:`clusterspace.control.controller.control_tick`: the controller's fused step.

The controller's state lives in one array the servo tick owns (``ControllerState`` is built
only on request, :meth:`FusedServoTick.state`), the parts' constants in two made once. It
applies where every part has its compiled form (:meth:`FusedServoTick.applies`); the session
takes the parts one by one otherwise, and for anything the fast path does not decide itself
(a fault's message, a measurement that names no robot, a pose at which KIN is undefined) it
asks the parts, which say why.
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
from clusterspace.models.estimators import RawEstimator, _stream

__all__ = ["REASONS", "FusedServoTick", "servo_tick"]

#: What :func:`servo_tick` got to (its first return value).
BAD_MEASUREMENT, NOT_READY, UNFIT, NO_KIN, HELD, CONTROLLED = range(6)
# entries of the controller's state (FusedServoTick._state, flat): ticks since the last
# reset, derivative history, held kappa, held J^-1; then e_prev, de_filtered, integral (N
# each) and the held J^-1 (N x N, row by row)
TICK, HAS_PREV, KAPPA, HAVE_JI = range(4)
E_PREV = 4
# rows of the per-tick output: R_hat, C_hat, then control_tick's rows (dR, dC_cmd, error,
# de_filtered, integral, J^-1)
R_HAT, C_HAT, CONTROL = 0, 1, 2
# entries of the float model (FusedServoTick._model): the estimator's timeouts, the period,
# the J^-1 period in ticks, the law's number of rows; then the controller's law (row by row)
# and its tick constants (``_config``)
POSITION_TIMEOUT, HEADING_TIMEOUT, DT, EVERY, LAW_ROWS, LAW = range(6)
# the integer model (FusedServoTick._index): the number of KIN's angle outputs, their
# indices, then the controller's layout (``_layout``)
N_ANGLES, ANGLES = 0, 1


def servo_tick(
    R3: NDArray[np.float64],
    tp: NDArray[np.float64],
    stream: NDArray[np.float64],
    t: float,
    C_des: NDArray[np.float64],
    dC_des: NDArray[np.float64],
    state: NDArray[np.float64],
    model: NDArray[np.float64],
    index: NDArray[np.int64],
    control: bool,
    out: NDArray[np.float64],
) -> tuple[int, int, float, float, bool, bool]:
    """Estimate, health check, KIN and controller step of one tick, in this order, each by
    its part's own kernel (globals replaced by the compiled kernels in the compiled copy).

    ``R3``, ``tp``: the raw estimator's poses and stamps (updated in place); ``stream``: the
    tick's batches, packed (``clusterspace.models.estimators._stream``). ``state``: the
    controller's state, flat (entries ``tick, has_prev, held kappa, held J^-1``, then rows
    ``e_prev, de_filtered, integral`` and the held J^-1), updated in place after a step that
    did not lose its input. ``model`` (float) and ``index`` (integer): the parts' constants,
    made once (:class:`FusedServoTick`). ``out`` (7 + N, N) receives ``R_hat``, ``C_hat`` and
    :func:`~clusterspace.control.controller.control_tick`'s rows. ``control`` False (a
    latched hold) stops before the step.

    Returns ``(stage, reason, kappa, scale, saturated, guard)``: how far the tick got
    (:data:`BAD_MEASUREMENT` ... :data:`CONTROLLED`) and, for a controlled tick, what
    ``control_tick`` returned.
    """
    if _raw_update_stream(R3, tp, stream):  # noqa: F821 (compiled kernels, replaced)
        return BAD_MEASUREMENT, 0, math.nan, 0.0, False, False
    n = R3.shape[0]
    for i in range(n):  # RawEstimator.ready
        if tp[i, 0] == -math.inf or tp[i, 1] == -math.inf:
            return NOT_READY, 0, math.nan, 0.0, False, False
    R_hat = out[R_HAT]
    for i in range(n):
        for j in range(3):
            R_hat[3 * i + j] = R3[i, j]
    if not _raw_health(  # noqa: F821 (RawEstimator.fault)
            tp, t, model[POSITION_TIMEOUT], model[HEADING_TIMEOUT]):
        return UNFIT, 0, math.nan, 0.0, False, False
    C_hat = out[C_HAT]
    n_angles = index[N_ANGLES]
    if not forward_into(  # noqa: F821 (the cluster's KIN)
            R_hat, C_hat, index[ANGLES:ANGLES + n_angles]):
        return NO_KIN, 0, math.nan, 0.0, False, False
    if not control:
        return HELD, 0, math.nan, 0.0, False, False
    N = C_hat.size
    # the constants and the state as the arrays control_tick takes (views, no copies)
    rows_law = int(model[LAW_ROWS])
    law = model[LAW:LAW + rows_law * N].reshape((rows_law, N))
    config = model[LAW + rows_law * N:]
    layout = index[ANGLES + n_angles:]
    e_prev = state[E_PREV:E_PREV + N]
    de_prev = state[E_PREV + N:E_PREV + 2 * N]
    integral = state[E_PREV + 2 * N:E_PREV + 3 * N]
    Ji = state[E_PREV + 3 * N:E_PREV + 3 * N + N * N].reshape((N, N))
    tick = int(state[TICK]) + 1
    evaluate = state[HAVE_JI] == 0.0 or (tick - 1) % int(model[EVERY]) == 0
    rows = out[CONTROL:]
    reason, kappa, scale, saturated, guard = control_tick(  # noqa: F821
        law, config, C_hat, C_des, dC_des, e_prev, de_prev, integral,
        state[HAS_PREV] != 0.0, model[DT], Ji, state[KAPPA], evaluate, layout, rows)
    if reason == NO_INPUT:
        return CONTROLLED, reason, kappa, scale, saturated, guard
    # the state ClusterController._step_fused would return
    state[TICK] = tick
    state[HAS_PREV] = 1.0
    if evaluate:
        have = kappa < math.inf
        state[HAVE_JI] = 1.0 if have else 0.0
        if have:
            for r in range(N):
                for c in range(N):
                    Ji[r, c] = rows[5 + r, c]
    state[KAPPA] = kappa
    for c in range(N):
        e_prev[c] = rows[2, c]
        de_prev[c] = rows[3, c]
        integral[c] = rows[4, c]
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
        replace = {"_raw_update_stream": raw["_raw_update_stream"],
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
        # the parts' constants, made once: one float and one integer array for the kernel
        law = np.ascontiguousarray(controller.law, dtype=float)
        self._model = np.concatenate((
            [estimator.position_timeout, estimator.heading_timeout, self.dt,
             controller.jacobian_every, law.shape[0]], law.ravel(),
            np.asarray(controller._config, dtype=float)))
        angles = np.asarray(cluster._c_angle_index, dtype=np.int64)
        self._index = np.concatenate(([angles.size], angles,
                                      np.asarray(controller._layout, dtype=np.int64)))
        # the controller's state, flat (servo_tick's layout), and views of its parts
        self._state = np.zeros(E_PREV + 3 * N + N * N)
        self._sc = self._state[:E_PREV]
        self._e_prev, self._de_prev, self._integral = (
            self._state[E_PREV + k * N:E_PREV + (k + 1) * N] for k in range(3))
        self._Ji = self._state[E_PREV + 3 * N:].reshape(N, N)
        self._out = np.empty((CONTROL + 5 + N, N))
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
        self._state[:] = 0.0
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
        arrays = [("integral", state.integral, (N,)), ("de_filtered", state.de_filtered, (N,)),
                  ("e_prev", state.e_prev, (N,)), ("inverse_jacobian", state.inverse_jacobian,
                                                   (N, N))]
        for name, a, shape in arrays:
            if a is not None and np.shape(a) != shape:
                raise ValueError(f"state.{name}: expected shape {shape}, got {np.shape(a)}")
        self._integral[:] = state.integral
        self._de_prev[:] = state.de_filtered
        self._e_prev[:] = 0.0 if state.e_prev is None else state.e_prev
        self._Ji[:] = 0.0 if state.inverse_jacobian is None else np.asarray(
            state.inverse_jacobian)
        self._sc[:] = (state.tick, state.e_prev is not None, state.condition,
                       state.inverse_jacobian is not None)

    def state(self) -> ControllerState:
        """A copy of the controller's state, as :meth:`ClusterController.step` returns it."""
        sc = self._sc
        have_prev = sc[HAS_PREV] != 0.0
        return ControllerState(
            int(sc[TICK]), self._integral.copy(), self._e_prev.copy() if have_prev else None,
            self._de_prev.copy(), self._Ji.copy() if sc[HAVE_JI] else None, float(sc[KAPPA]))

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
            The servo's own array, overwritten by the next call (copy what is kept): rows
            ``R_hat`` (UNFIT and later), ``C_hat`` (HELD and CONTROLLED), ``dR, dC_cmd,
            error, de_filtered, integral`` (CONTROLLED).
        reason, kappa, scale, saturated, guard
            The controller's (``StepInfo``), for a CONTROLLED tick.

        Raises
        ------
        ValueError
            A measurement that names no robot or has the wrong shape (the estimator's message).
        """
        est = self.estimator
        stream = _stream(measurements)
        if stream is not None:
            out = self._out
            stage, reason, kappa, scale, saturated, guard = self._kernel(
                est._R3, est._tp, stream, t, C_des, dC_des, self._state, self._model,
                self._index, control, out)
            if stage != BAD_MEASUREMENT:
                return stage, out, reason, kappa, scale, saturated, guard
        est.update(t, measurements)  # raises, saying which measurement
        raise AssertionError("unreachable: the estimator took measurements the kernel refused")
