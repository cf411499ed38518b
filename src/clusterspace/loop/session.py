"""The servo loop of the paper's Fig. 2, one tick per :meth:`Session.step`.

Every tick at ``t = t0 + k / servo_rate``::

    measurements = plant.sense(t)                         # sensors, each at its own rate
    C_des, dC_des = session.desired(t)                    # regulation, trajectory or pilot
    R_hat = estimator.update(t, measurements)             # robot space
    why = estimator.fault(t)                              # None while the estimate is fit
    C_hat = KIN(R_hat)                                    # cluster space
    dR_cmd, state, info = controller.step(state, C_hat, C_des, dC_des, dt)  # law, J^-1, limits
    commands = adapter(R_hat, dR_cmd)                     # (v, omega) per diff-drive robot
    estimator.command(t, commands)                        # a CommandedEstimator hears them
    plant.actuate(t, commands); plant.advance(t + dt)

The session holds no control math: it sequences the control layer's controller, the models
layer's estimator and adapter, and a :class:`~clusterspace.loop.Plant` (the interfaces are in
:mod:`clusterspace.loop.parts`).

Safety (used by the pilot station and the ROS 2 plant)
------------------------------------------------------------------------
- ``session.hold(reason)`` latches zero robot commands from the next tick on, until
  ``session.release()``; holding twice keeps the first reason. Every :class:`TickRecord`
  says ``held`` and ``reason``.
- A controller that loses its inputs commands zero velocity: while the estimator's
  ``fault(t)`` says why its estimate is unfit (a robot not seen yet, a stale input by the
  estimator's own timeouts, the fused estimator's position uncertainty over its bound), the
  tick sends zero commands with reason ``"no fresh input: <why>"``, naming the robot (not
  latched: control resumes when the estimate is fit again). The same happens when
  the estimate is at a singular configuration (``"singular estimate"``) and when the
  controller itself returns zero (``"controller: no input"`` for a desired motion that
  turned non-finite, ``"controller: singular"`` for an undefined J^-1).
- Whenever commands are forced to zero the controller's state (integrator, derivative memory)
  is reset, so control resumes without a kick or wound-up integral.
- ``session.desired = motion`` replaces the desired motion live; ``motion`` is a callable
  ``motion(t) -> (C_des, dC_des)`` (ENU, SI, radians) or a constant ``C_des`` array. It is
  checked by evaluating it at the current time; a bad one raises ``ValueError`` and the old
  one stays.
- ``hold``, ``release`` and ``desired = ...`` may be called from another thread (a pilot
  station's event loop) while a thread runs :meth:`Session.step`: each is one attribute
  assignment, and a tick reads each attribute once, so a change takes effect from the next
  tick whole.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import Motion, SingularConfigurationError
from clusterspace.base import is_float64 as _f64
from clusterspace.loop.parts import CommandedEstimator, Controller, Estimator, Plant, check_parts
from clusterspace.loop.record import TickRecord

if TYPE_CHECKING:
    from clusterspace.kinematics import Cluster

__all__ = ["NO_FRESH_INPUT", "SINGULAR_ESTIMATE", "Session"]

_NAN = float("nan")

NO_FRESH_INPUT = "no fresh input"
SINGULAR_ESTIMATE = "singular estimate"



def _flat(a: ArrayLike) -> NDArray[np.float64]:
    """``a`` as a flat float array (a view of it when it already is a float array)."""
    if type(a) is np.ndarray and _f64(a):
        return a.reshape(-1)
    return np.asarray(a, dtype=float).reshape(-1)


def _array_copy(a: ArrayLike) -> NDArray[np.float64]:
    """A float copy of ``a`` (``ndarray.copy`` when it already is a float array)."""
    if type(a) is np.ndarray and _f64(a):
        return a.copy()
    return np.array(a, dtype=float)


def _vector_copy(a: ArrayLike) -> NDArray[np.float64]:
    """A flat float copy of ``a`` (``ndarray.copy`` when it already is a flat float array)."""
    if type(a) is np.ndarray and a.ndim == 1 and _f64(a):
        return a.copy()
    return np.array(a, dtype=float).reshape(-1)


class _Constant:
    """A constant setpoint as a motion (C_des fixed, dC_des zero)."""

    def __init__(self, C: NDArray[np.float64]) -> None:
        self.C = C
        self.dC = np.zeros_like(C)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.C, self.dC


def _check_fit(cluster: Any, controller: Any, estimator: Any, plant: Any, desired: Any,
               adapter: Any) -> None:
    """Every part given, each fitting its interface and the cluster's size, before a tick."""
    given = {"cluster": cluster, "controller": controller, "estimator": estimator,
             "plant": plant, "desired": desired, "adapter": adapter}
    none = [k for k, v in given.items() if v is None]
    if none:
        raise TypeError(f"session: missing part(s) {', '.join(none)} (None given)")
    check_parts(plant=plant, estimator=estimator, controller=controller,
                motion=desired if callable(desired) else None)
    if not callable(adapter):
        raise TypeError("adapter: expected a callable adapter(poses (n, 3), dR (n, 3)) -> "
                        "(n, k) robot commands")
    n = cluster.n
    problems = []
    if plant.n != n:
        problems.append(f"plant: drives {plant.n} robots, the cluster has {n}")
    est_n = getattr(estimator, "n", n)
    if est_n != n:
        problems.append(f"estimator: estimates {est_n} robots, the cluster has {n}")
    own = getattr(controller, "cluster", None)
    if own is not None and getattr(own, "size", cluster.size) != cluster.size:
        problems.append(f"controller: controls a cluster of {own.size} variables, the "
                        f"session's has {cluster.size}")
    if problems:
        raise ValueError("; ".join(problems))


def _observer(motion: Motion) -> Callable[[float, list, NDArray | None], None] | None:
    """A reactive motion's ``observe(t, measurements, R_hat)``, or None."""
    fn = getattr(motion, "observe", None)
    return fn if callable(fn) else None


class Session:
    """One closed loop: controller, estimator, adapter and plant at a fixed servo rate.

    Parameters
    ----------
    cluster : Cluster
        The cluster definition (ENU).
    controller : Controller
        ``controller.initial_state()`` and
        ``controller.step(state, C_hat, C_des, dC_des, dt) -> (dR_cmd, state, info)``
        (:class:`~clusterspace.loop.Controller`).
    estimator : Estimator
        ``update(t, measurements) -> R_hat``, ``ready`` and ``fault(t) -> str or None`` (the
        estimator judges its inputs by its own settings; :class:`~clusterspace.loop.Estimator`).
        One with ``command(t, commands)`` also hears the commands each tick.
    plant : Plant
        What the commands drive (:class:`~clusterspace.loop.Plant`).
    desired : callable or array_like
        Desired motion ``motion(t) -> (C_des, dC_des)`` or a constant ``C_des``, each of
        ``cluster.cluster_size`` entries (``cluster.size`` for a minimal cluster; more for a
        redundant one, whose setpoints the session projects onto consistent shapes with
        ``cluster.project_setpoint`` before the controller and the record see them).
    servo_rate_hz : float
        Fixed rate of the loop.
    adapter : callable
        ``adapter(poses (n, 3), dR (n, 3)) -> (n, k)`` robot commands (the models layer's
        robot adapter); zero ``dR`` must give zero commands.
    command_names : sequence of str
        Names of one robot's command entries (``("v", "omega")`` for differential drive).
    t0 : float
        Time of the first tick.
    """

    def __init__(
        self,
        cluster: Cluster,
        controller: Controller,
        estimator: Estimator,
        plant: Plant,
        desired: Motion | ArrayLike,
        *,
        servo_rate_hz: float,
        adapter: Callable[[NDArray, NDArray], NDArray],
        command_names: tuple[str, ...] | list[str],
        t0: float = 0.0,
    ) -> None:
        if not servo_rate_hz > 0:
            raise ValueError(f"servo_rate_hz: expected a positive rate, got {servo_rate_hz}")
        _check_fit(cluster, controller, estimator, plant, desired, adapter)
        self.cluster = cluster
        self.controller = controller
        self.estimator = estimator
        self.plant = plant
        self.adapter = adapter
        self.command_names = tuple(command_names)
        self.command_size = len(self.command_names)
        self.servo_rate_hz = float(servo_rate_hz)
        self.dt = 1.0 / self.servo_rate_hz
        self.t0 = float(t0)
        self.tick = 0
        # the estimate-to-command part as one compiled call where the parts allow it
        # (FusedServoTick), rebuilt when a part is replaced; it holds the controller's state
        # while it is active (``_state`` reads it there)
        self._servo: Any = None
        self._servo_parts: tuple = ()
        self._state = controller.initial_state()
        self._hold_reason: str | None = None
        self._closed = False
        self._zero_cmd = np.zeros((cluster.n, self.command_size))
        self._zero_dR = np.zeros(cluster.size)
        # A redundant cluster (more cluster variables than DOF) has its setpoints projected
        # onto consistent shapes here, so the record holds what the controller tracks.
        self._project_setpoint = (getattr(cluster, "project_setpoint", None)
                                  if getattr(cluster, "redundant", False) else None)
        self._desired: Motion = self._check_motion(desired)
        self._observe = _observer(self._desired)
        # Estimators that predict with the commanded velocities (no odometry) hear them.
        self._commanded = estimator if isinstance(estimator, CommandedEstimator) else None
        self.scenario: Any = None
        self.membership: Any = None
        """A :class:`~clusterspace.loop.membership.Membership` (robots leaving and joining),
        or None: every robot of the plant is in the cluster."""

    @property
    def _state(self) -> Any:
        """The controller's state (a copy while the fused servo tick holds it)."""
        servo = self._servo
        return self._parts_state if servo is None else servo.state()

    @_state.setter
    def _state(self, state: Any) -> None:
        # (a fused servo tick is rebuilt from it on the next tick: the state given may be
        # for the next tick's parts, a member cluster's controller)
        self._parts_state = state
        if self._servo is not None:
            self._servo, self._servo_parts = None, ()

    # ---------------------------------------------------------------------- time
    @property
    def t(self) -> float:
        """Time of the next tick, s."""
        return self.t0 + self.tick * self.dt

    # ------------------------------------------------------------------- desired
    @property
    def desired(self) -> Motion:
        """The desired motion, ``motion(t) -> (C_des, dC_des)``; assign to replace it live."""
        return self._desired

    @desired.setter
    def desired(self, motion: Motion | ArrayLike) -> None:
        self._desired = self._check_motion(motion)
        self._observe = _observer(self._desired)

    def _check_motion(self, motion: Motion | ArrayLike) -> Motion:
        N = self.cluster.cluster_size
        if not callable(motion):
            C = np.asarray(motion, dtype=float)
            if C.shape != (N,) or not np.isfinite(C).all():
                raise ValueError(f"desired: expected a callable or {N} finite values")
            motion = _Constant(C.copy())
        self._evaluate(motion, self.t)
        return motion

    def _evaluate(
        self, motion: Motion, t: float, check_finite: bool = True
    ) -> tuple[NDArray, NDArray]:
        N = self.cluster.cluster_size
        C_des, dC_des = motion(t)
        # (N,) float arrays, what every motion of the control layer returns, need no conversion
        if not (type(C_des) is np.ndarray and _f64(C_des)):
            C_des = np.asarray(C_des, dtype=float)
        if not (type(dC_des) is np.ndarray and _f64(dC_des)):
            dC_des = np.asarray(dC_des, dtype=float)
        if C_des.shape != (N,) or dC_des.shape != (N,):
            raise ValueError(
                f"desired: motion(t) must return two arrays of shape ({N},), got "
                f"{C_des.shape} and {dC_des.shape}"
            )
        if check_finite and not (np.isfinite(C_des).all() and np.isfinite(dC_des).all()):
            raise ValueError(f"desired: motion({t:g}) returned non-finite values")
        if self._project_setpoint is not None:
            C_des, dC_des = self._project_setpoint(C_des, dC_des)
        return C_des, dC_des

    # ---------------------------------------------------------------------- hold
    def hold(self, reason: str = "hold") -> None:
        """Latch zero robot commands until :meth:`release` (e-stop, lost link, pilot)."""
        if self._hold_reason is None:
            self._hold_reason = str(reason) or "hold"

    def release(self) -> None:
        """Clear a latched :meth:`hold`; control resumes from a reset controller state."""
        self._hold_reason = None

    @property
    def held(self) -> bool:
        """True while a :meth:`hold` is latched."""
        return self._hold_reason is not None

    @property
    def hold_reason(self) -> str | None:
        """The latched reason, or None."""
        return self._hold_reason

    # ---------------------------------------------------------------------- loop
    def step(self) -> TickRecord:
        """Run one servo tick and advance the plant to the next; returns its record."""
        if self.membership is not None:  # the tick on the member robots' cluster
            return self.membership.step(self, self._tick)
        return self._tick()

    def _tick(self) -> TickRecord:
        """:meth:`step` on the session's own parts."""
        if self._closed:
            raise RuntimeError("session: closed")
        t = self.t0 + self.tick * self.dt  # self.t, inlined
        cl = self.cluster
        plant = self.plant
        measurements = plant.sense(t)
        true = plant.true_poses()
        R_true = None if true is None else _flat(true)

        c0 = time.perf_counter()
        servo = self._fused_servo()
        if servo is not None:
            R_hat, C_hat, C_des, dC_des, reason, dR, condition, saturated = self._fused_part(
                servo, t, measurements)
        else:
            R_hat, C_hat, C_des, dC_des, reason, dR, condition, saturated = self._parts(
                t, measurements)
        commands = self._zero_cmd
        if not reason:
            poses = R_hat.reshape(cl.n, -1)
            dR_robot = np.asarray(dR).reshape(cl.n, -1)
            commands = np.asarray(self.adapter(poses, dR_robot), float)
            if commands.shape != self._zero_cmd.shape:
                raise ValueError(
                    f"adapter: expected robot commands of shape {self._zero_cmd.shape} "
                    f"(n, len(command_names)), got {commands.shape}")
        if reason:
            # Zero commands; reset the controller so it resumes without a kick.
            if servo is not None:
                servo.reset()
            else:
                self._state = self.controller.initial_state()
        compute = time.perf_counter() - c0
        if self._commanded is not None:
            self._commanded.command(t, commands)

        plant.actuate(t, commands)
        self.tick += 1
        plant.advance(self.t0 + self.tick * self.dt)
        # The record owns its arrays: copies of anything the loop's parts may reuse or mutate
        # (constant setpoints, the zero buffers).
        return TickRecord._of(
            t, R_true, R_hat, C_hat, C_des.copy(), dC_des.copy(), _vector_copy(dR),
            _array_copy(commands), condition, bool(reason), reason, compute,
            saturated, cl,
        )

    def _fused_servo(self) -> Any:
        """The :class:`~clusterspace.loop.servo.FusedServoTick` of the current parts, or None
        where they (or a reactive motion, which must see each estimate) need the parts' path.
        The controller's state passes between the two paths when that changes."""
        parts = (self.estimator, self.cluster, self.controller, self._observe)
        held = self._servo_parts
        if len(held) == 4 and all(a is b for a, b in zip(parts, held, strict=True)):
            return self._servo
        from clusterspace.loop.servo import FusedServoTick

        state = self._state  # the state goes on where the ticks go on
        servo = None
        if self._observe is None and FusedServoTick.applies(*parts[:3]):
            servo = FusedServoTick(*parts[:3], self.dt)
            servo.set_state(state)
        self._servo, self._servo_parts, self._parts_state = servo, parts, state
        return servo

    def _fused_part(self, servo: Any, t: float, measurements: Any) -> tuple:
        """:meth:`_parts` as one compiled call (:class:`~clusterspace.loop.servo.FusedServoTick`),
        the same results; the parts say why where the tick stops early."""
        from clusterspace.loop import servo as sv

        C_des, dC_des = self._evaluate(self._desired, t, check_finite=False)
        latched = self._hold_reason  # read once: hold() may come from another thread
        stage, out, code, kappa, _scale, sat, _guard = servo(
            t, measurements, C_des, dC_des, latched is None)
        R_hat = C_hat = None
        reason = ""
        condition = _NAN
        saturated = False
        dR = self._zero_dR
        if stage >= sv.UNFIT:
            R_hat = out[sv.R_HAT].copy()  # the record's own (not a view of the whole output)
        if stage <= sv.UNFIT:
            why = self.estimator.fault(t)
            reason = NO_FRESH_INPUT if why is None else f"{NO_FRESH_INPUT}: {why}"
        elif stage == sv.NO_KIN:
            try:
                self.cluster.forward(R_hat)  # raises, saying why
                raise AssertionError("unreachable: KIN refused a pose cluster.forward took")
            except SingularConfigurationError:
                reason = SINGULAR_ESTIMATE
        else:
            C_hat = out[sv.C_HAT].copy()
        if latched is not None:
            reason = latched
        elif stage == sv.CONTROLLED:
            condition = float(kappa)
            saturated = bool(sat)
            why = sv.REASONS[code]
            if why in ("no input", "singular"):
                reason = f"controller: {why}"
            else:
                # a copy: the servo tick overwrites its output next tick, and the adapter and
                # plant may keep what they are handed
                dR = out[sv.CONTROL].copy()
        return R_hat, C_hat, C_des, dC_des, reason, dR, condition, saturated

    def _parts(self, t: float, measurements: Any) -> tuple:
        """Estimate, KIN and controller step of a tick, part by part: ``(R_hat, C_hat, C_des,
        dC_des, reason, dR, condition, saturated)``."""
        cl = self.cluster
        estimator = self.estimator
        R_hat = estimator.update(t, measurements)
        reason = ""
        C_hat = None
        condition = _NAN
        saturated = False
        dR = self._zero_dR
        ready = bool(estimator.ready)
        why = estimator.fault(t)
        fresh = why is None and ready and R_hat is not None
        if R_hat is not None and ready:
            # the record's own copy (an estimator may hand out its internal buffer)
            R_hat = _vector_copy(R_hat)
        else:
            R_hat = None
        if self._observe is not None:
            # a motion that reacts to what the robots measure (a field-seeking cluster) sees
            # this tick's measurements and estimate before it is asked for the setpoint
            self._observe(t, measurements, R_hat if fresh else None)
        # Checked in full when set; per tick only the shape (a non-finite C_des later on makes
        # the controller command zero velocity, reason "no input").
        C_des, dC_des = self._evaluate(self._desired, t, check_finite=False)
        if fresh:
            try:
                C_hat = cl.forward(R_hat)
            except SingularConfigurationError:
                reason = SINGULAR_ESTIMATE
        else:
            reason = NO_FRESH_INPUT if why is None else f"{NO_FRESH_INPUT}: {why}"
        latched = self._hold_reason  # read once: hold() may come from another thread
        if latched is not None:
            reason = latched
        if not reason:
            dR, self._state, info = self.controller.step(self._state, C_hat, C_des, dC_des, self.dt)
            condition = float(info.condition)
            saturated = bool(info.saturated)
            why = info.reason
            if why in ("no input", "singular"):
                # The controller itself commanded zero (non-finite desired state, singular
                # J^-1): report it like any other forced stop.
                reason = f"controller: {why}"
                dR = self._zero_dR
        return R_hat, C_hat, C_des, dC_des, reason, dR, condition, saturated

    def run(self, ticks: int, callback: Callable[[TickRecord], None] | None = None) -> list:
        """Run ``ticks`` servo ticks; returns their records (``callback`` sees each one)."""
        out = []
        for _ in range(int(ticks)):
            rec = self.step()
            out.append(rec)
            if callback is not None:
                callback(rec)
        return out

    def close(self) -> None:
        """Send zero commands and close the plant; idempotent."""
        if self._closed:
            return
        try:
            self.plant.actuate(self.t, self._zero_cmd)
        finally:
            self.plant.close()
            self._closed = True

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
