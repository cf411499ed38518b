"""Robot plants and adapters: holonomic and differential-drive robots, stepped together.

A robot model is a *type* of robot for a whole cluster: every array has shape ``(n, ...)``,
one row per robot, and the state is explicit (:class:`RobotState`, returned by ``step``).
Each model has

- ``command(pose, dR)``: the **adapter** from the controller's world-frame robot velocities
  ``dR = (xdot1, ydot1, thdot1, ...)`` (the output of J^-1) to the robot's own commands;
- ``step(state, commands, dt)``: the plant, integrated over ``dt`` with small internal steps;
- ``command_names`` and ``uncontrollable_kinds`` (which cluster-variable kinds the robot type
  cannot hold independently; see :func:`uncontrollable_variables`).

Poses are ``(x, y, yaw)``, ENU, radians; body velocities are ``(vx, vy, omega)`` in the robot
frame (x forward, y left), like a ROS ``geometry_msgs/Twist``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import is_float64 as _f64
from clusterspace.kinematics.cluster import Cluster
from clusterspace.models.rollout import RobotState, model_step

__all__ = [
    "DifferentialDriveRobot",
    "HolonomicRobot",
    "RobotState",
    "uncontrollable_variables",
]

_PI = math.pi


def _poses(value: ArrayLike, n: int, name: str = "pose") -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (3 * n,):
        arr = arr.reshape(n, 3)
    if arr.shape != (n, 3):
        raise ValueError(f"{name}: expected shape ({n}, 3) or ({3 * n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values")
    return arr


def _adapter_inputs(pose: ArrayLike, dR: ArrayLike, n: int
                    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """The adapters' inputs as columns: headings ``th`` (checked poses) and the world-frame
    velocities ``xdot, ydot, thdot`` of ``dR`` ((N,) or (n, 3)), each shape (n,)."""
    P = pose
    if not (type(P) is np.ndarray and _f64(P) and P.shape == (n, 3)
            and math.isfinite(P.sum())):  # a finite sum: no NaN or inf (else checked in full)
        P = _poses(pose, n)
    V = np.asarray(dR, dtype=float).reshape(n, 3)
    return P[:, 2], V[:, 0], V[:, 1], V[:, 2]


def _limit(value: float | None, name: str) -> float:
    if value is None:
        return math.inf
    if not (value > 0):
        raise ValueError(f"{name}: expected a positive number or None, got {value!r}")
    return float(value)


def uncontrollable_variables(cluster: Cluster, robot: HolonomicRobot | DifferentialDriveRobot
                             ) -> tuple[str, ...]:
    """Cluster variables a robot type cannot hold independently.

    Pass the result as ``ClusterController(..., uncontrolled=...)``. For differential-drive
    robots these are the relative orientations ``phi_i``: the robot's heading is set by the
    direction it must travel in, so ``phi_i = th_i - thc`` follows from the motion.

    Examples
    --------
    >>> import clusterspace as cs
    >>> uncontrollable_variables(cs.cluster("triangle3"), DifferentialDriveRobot(3))
    ('phi1', 'phi2', 'phi3')
    >>> uncontrollable_variables(cs.cluster("triangle3"), HolonomicRobot(3))
    ()
    """
    kinds = set(robot.uncontrollable_kinds)
    return tuple(v for v, k in zip(cluster.cluster_vars, cluster.kinds, strict=True) if k in kinds)


class HolonomicRobot:
    """A planar holonomic robot (omni wheels, a hovering vehicle): any ``(vx, vy, omega)``.

    Commands are body-frame ``(vx, vy, omega)`` (ROS Twist). The adapter rotates the world-frame
    ``(xdot, ydot)`` into the body frame and passes ``thdot`` through, so a holonomic cluster
    can hold every cluster variable, the relative orientations included.

    Parameters
    ----------
    n : int
        Number of robots.
    tau : float
        Time constant (s) of the on-board first-order velocity loop; 0 = ideal (the velocity
        equals the command).
    max_speed, max_turn_rate, max_accel : float or None
        Bounds on the translational speed (m/s), ``|omega|`` (rad/s) and translational
        acceleration (m/s^2); ``None`` = unbounded.
    max_step : float
        Largest internal integration step, s.

    Examples
    --------
    >>> import numpy as np
    >>> robot = HolonomicRobot(1)
    >>> s = robot.initial_state([[0.0, 0.0, np.pi / 2]])
    >>> cmd = robot.command(s.pose, [1.0, 0.0, 0.0])   # world east = body -y when facing north
    >>> cmd.round(6).tolist()
    [[0.0, -1.0, 0.0]]
    >>> robot.step(s, cmd, 1.0).pose.round(6).tolist()
    [[1.0, 0.0, 1.570796]]
    """

    #: The model's name (a scenario's ``robots.model``), which picks its recursion.
    model = "holonomic"
    command_names = ("vx", "vy", "omega")
    uncontrollable_kinds: tuple[str, ...] = ()

    def __init__(
        self,
        n: int,
        *,
        tau: float = 0.0,
        max_speed: float | None = None,
        max_turn_rate: float | None = None,
        max_accel: float | None = None,
        max_step: float = 0.01,
    ) -> None:
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"n: expected a positive integer, got {n!r}")
        if tau < 0:
            raise ValueError(f"tau: expected >= 0, got {tau!r}")
        if not (max_step > 0):
            raise ValueError(f"max_step: expected > 0, got {max_step!r}")
        self.n = n
        self.tau = float(tau)
        self.max_speed = _limit(max_speed, "max_speed")
        self.max_turn_rate = _limit(max_turn_rate, "max_turn_rate")
        self.max_accel = _limit(max_accel, "max_accel")
        self.max_step = float(max_step)
        _warm_up(self, 3)

    def initial_state(self, pose: ArrayLike) -> RobotState:
        """Robots at ``pose`` ((n, 3) or the robot vector), at rest."""
        return RobotState(_poses(pose, self.n).copy(), np.zeros((self.n, 3)))

    def command(self, pose: ArrayLike, dR: ArrayLike) -> NDArray[np.float64]:
        """Adapter: world-frame ``dR`` (N,) to body-frame commands ``(n, 3)``.

        Float64 arrays (the servo loop's) take the compiled loop
        (:func:`holonomic_command_kernel`) where numba is available; this numpy code is its
        reference.
        """
        out = _compiled_command(self.n, pose, dR, 3, "holonomic")
        if out is not None:
            return out
        th, xd, yd, thd = _adapter_inputs(pose, dR, self.n)
        c, s = np.cos(th), np.sin(th)
        out = np.column_stack([c * xd + s * yd, -s * xd + c * yd, thd])
        return np.where(np.isfinite(out), out, 0.0)

    def _clip(self, cmd: NDArray[np.float64]) -> NDArray[np.float64]:
        out = cmd.copy()
        sp = np.hypot(out[:, 0], out[:, 1])
        over = sp > self.max_speed
        if over.any():
            out[over, :2] *= (self.max_speed / sp[over])[:, None]
        out[:, 2] = np.clip(out[:, 2], -self.max_turn_rate, self.max_turn_rate)
        return out

    def step(self, state: RobotState, commands: ArrayLike, dt: float) -> RobotState:
        """Integrate all robots over ``dt`` under constant commands ``(n, 3)``.

        Non-finite commands are treated as zero (stop), never integrated. ``dt`` is split into
        equal internal steps no longer than ``max_step``; each one is a step of the model's
        recursion: the velocity moves by ``(cmd - vel) g``, ``g = 1 - exp(-h / tau)``, its
        translational part bounded by ``max_accel h``, then by the limits; the pose moves
        with that velocity at the mid-step heading. The recursion is written once, in
        :mod:`clusterspace.models.rollout` (:func:`~clusterspace.models.rollout.model_step`,
        its numpy closed form).
        """
        cmd = np.asarray(commands, dtype=float).reshape(self.n, 3)
        if not (dt >= 0):
            raise ValueError(f"dt: expected >= 0, got {dt!r}")
        return model_step(self, state, cmd, float(dt))


class DifferentialDriveRobot:
    """A differential-drive (unicycle, nonholonomic) robot commanded with ``(v, omega)``.

    Like the paper's Amigobots: an on-board closed-loop velocity controller, modelled as a
    first-order lag with time constant ``tau`` towards the (clipped) command, then bounded
    by the acceleration limits, then by the speed and turn-rate limits. The robot never
    moves sideways: its body-frame lateral velocity is exactly zero and each internal step
    moves it along a circular arc tangent to its heading.

    **Adapter (look-ahead point).** J^-1 gives each robot a world-frame velocity
    ``(xdot, ydot, thdot)``, but a unicycle can only move along its heading. The adapter
    drives a point ``L`` (``lookahead``) ahead of the robot's centre with the translational
    part of that velocity::

        v     =  xdot cos(th) + ydot sin(th)
        omega = (-xdot sin(th) + ydot cos(th)) / L

    For the look-ahead point ``(x + L cos th, y + L sin th)`` this is exact (its velocity is
    then ``(xdot, ydot)``: feedback linearisation). For the centre, ``v`` is the part of the
    requested velocity along the heading, and the heading turns towards the requested
    direction at a rate set by ``L``: small ``L`` turns fast (and amplifies noise into
    ``omega``), large ``L`` turns slowly. The position controller closes around the centre,
    so the residual lag is corrected like any other error.

    **What becomes of the relative orientations phi_i.** ``thdot`` is ignored: the heading of
    a unicycle is slaved to its direction of travel, so the relative orientations
    ``phi_i = th_i - thc`` cannot be held independently of the cluster's motion; they are
    whatever the motion makes them (and they drift freely while the cluster is at rest).
    Leave them uncontrolled: :func:`uncontrollable_variables` returns them for this robot type
    (``uncontrollable_kinds = ("relative",)``), for ``ClusterController(uncontrolled=...)``.

    Parameters
    ----------
    n : int
        Number of robots.
    lookahead : float
        Look-ahead distance ``L``, m (> 0).
    tau : float
        Time constant of the on-board velocity loop, s (0 = ideal).
    max_speed : float
        ``|v|`` bound, m/s (Amigobot: 1 m/s).
    max_turn_rate : float
        ``|omega|`` bound, rad/s.
    max_accel : float or None
        ``|dv/dt|`` bound, m/s^2.
    max_angular_accel : float or None
        ``|domega/dt|`` bound, rad/s^2.
    max_step : float
        Largest internal integration step, s.

    Examples
    --------
    >>> import numpy as np
    >>> robot = DifferentialDriveRobot(1, lookahead=0.5, tau=0.0, max_accel=None)
    >>> s = robot.initial_state([0.0, 0.0, 0.0])
    >>> robot.command(s.pose, [0.5, 0.5, 0.0]).tolist()   # ahead and to the left
    [[0.5, 1.0]]
    >>> s2 = robot.step(s, [[0.5, 0.0]], 2.0)
    >>> s2.pose.round(6).tolist(), s2.velocity.tolist()
    ([[1.0, 0.0, 0.0]], [[0.5, 0.0, 0.0]])
    """

    #: The model's name (a scenario's ``robots.model``), which picks its recursion.
    model = "differential_drive"
    command_names = ("v", "omega")
    uncontrollable_kinds: tuple[str, ...] = ("relative",)

    def __init__(
        self,
        n: int,
        *,
        lookahead: float = 0.3,
        tau: float = 0.15,
        max_speed: float = 1.0,
        max_turn_rate: float = 2.0,
        max_accel: float | None = 1.5,
        max_angular_accel: float | None = None,
        max_step: float = 0.01,
    ) -> None:
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"n: expected a positive integer, got {n!r}")
        if not (lookahead > 0 and math.isfinite(lookahead)):
            raise ValueError(f"lookahead: expected a positive distance, got {lookahead!r}")
        if tau < 0:
            raise ValueError(f"tau: expected >= 0, got {tau!r}")
        if not (max_step > 0):
            raise ValueError(f"max_step: expected > 0, got {max_step!r}")
        self.n = n
        self.lookahead = float(lookahead)
        self.tau = float(tau)
        self.max_speed = _limit(max_speed, "max_speed")
        self.max_turn_rate = _limit(max_turn_rate, "max_turn_rate")
        self.max_accel = _limit(max_accel, "max_accel")
        self.max_angular_accel = _limit(max_angular_accel, "max_angular_accel")
        self.max_step = float(max_step)
        _warm_up(self, 2)

    def initial_state(self, pose: ArrayLike) -> RobotState:
        """Robots at ``pose`` ((n, 3) or the robot vector), at rest."""
        return RobotState(_poses(pose, self.n).copy(), np.zeros((self.n, 3)))

    def lookahead_points(self, pose: ArrayLike) -> NDArray[np.float64]:
        """The look-ahead points ``(x + L cos th, y + L sin th)``, shape (n, 2)."""
        P = _poses(pose, self.n)
        L = self.lookahead
        return np.column_stack([P[:, 0] + L * np.cos(P[:, 2]), P[:, 1] + L * np.sin(P[:, 2])])

    def command(self, pose: ArrayLike, dR: ArrayLike) -> NDArray[np.float64]:
        """Adapter: world-frame ``dR`` (N,) to ``(v, omega)`` commands, shape ``(n, 2)``.

        ``thdot`` entries are ignored (see the class docstring). Not clipped here: the
        robot's own limits apply in :meth:`step`. Float64 arrays (the servo loop's) take the
        compiled loop (:func:`diff_drive_command_kernel`) where numba is available; this numpy
        code is its reference.
        """
        out = _compiled_command(self.n, pose, dR, 2, "diff_drive", self.lookahead)
        if out is not None:
            return out
        th, xd, yd, _ = _adapter_inputs(pose, dR, self.n)
        c, s = np.cos(th), np.sin(th)
        out = np.column_stack([c * xd + s * yd, (-s * xd + c * yd) / self.lookahead])
        return np.where(np.isfinite(out), out, 0.0)

    def step(self, state: RobotState, commands: ArrayLike, dt: float) -> RobotState:
        """Integrate all robots over ``dt`` under constant ``(v, omega)`` commands ``(n, 2)``.

        Non-finite commands are treated as zero (stop), never integrated. ``dt`` is split into
        equal internal steps no longer than ``max_step``; each one is a step of the model's
        recursion: ``(v, omega)`` move towards the clipped command by the first-order lag
        (``g = 1 - exp(-h / tau)``), bounded by the acceleration limits, then by the speed and
        turn-rate limits; the robot moves along the exact arc of that ``(v, omega)``. The
        recursion is written once, in :mod:`clusterspace.models.rollout`
        (:func:`~clusterspace.models.rollout.model_step`, its numpy closed form).
        """
        cmd = np.asarray(commands, dtype=float).reshape(self.n, 2)
        if not (dt >= 0):
            raise ValueError(f"dt: expected >= 0, got {dt!r}")
        return model_step(self, state, cmd, float(dt))


def diff_drive_command_kernel(pose, dR, lookahead, out):
    """:meth:`DifferentialDriveRobot.command` as a loop over robots, in the subset of Python
    that numba compiles (the batched simulator, :mod:`clusterspace.sim.batch`, runs it
    compiled inside its tick; the numpy method is the reference it is tested against).

    ``pose`` (n, 3), ``dR`` (3 n,) world-frame robot velocities; writes the ``(v, omega)``
    commands to ``out`` (n, 2), non-finite entries as 0.
    """
    for i in range(pose.shape[0]):
        th = pose[i, 2]
        xd = dR[3 * i]
        yd = dR[3 * i + 1]
        c = math.cos(th)
        s = math.sin(th)
        v = c * xd + s * yd
        w = (-s * xd + c * yd) / lookahead
        out[i, 0] = v if math.isfinite(v) else 0.0
        out[i, 1] = w if math.isfinite(w) else 0.0


def holonomic_command_kernel(pose, dR, out):
    """:meth:`HolonomicRobot.command` as a loop over robots, in the subset of Python that
    numba compiles (the numpy method is the reference it is tested against).

    ``pose`` (n, 3), ``dR`` (3 n,) world-frame robot velocities; writes the body-frame
    ``(vx, vy, omega)`` commands to ``out`` (n, 3), non-finite entries as 0.
    """
    for i in range(pose.shape[0]):
        th = pose[i, 2]
        xd = dR[3 * i]
        yd = dR[3 * i + 1]
        wd = dR[3 * i + 2]
        c = math.cos(th)
        s = math.sin(th)
        vx = c * xd + s * yd
        vy = -s * xd + c * yd
        out[i, 0] = vx if math.isfinite(vx) else 0.0
        out[i, 1] = vy if math.isfinite(vy) else 0.0
        out[i, 2] = wd if math.isfinite(wd) else 0.0


#: The adapters' compiled loops, by model: None until first used, False without numba.
_COMMAND_KERNELS: dict[str, Any] = {}


def _command_kernel(model: str) -> Any:
    kernel = _COMMAND_KERNELS.get(model)
    if kernel is None:
        from clusterspace.kinematics.cluster import jit_kernel

        py = holonomic_command_kernel if model == "holonomic" else diff_drive_command_kernel
        kernel = jit_kernel(py, error_model="numpy") or False
        _COMMAND_KERNELS[model] = kernel
    return kernel


def _warm_up(robot: Any, k: int) -> None:
    """Compile (or load from numba's cache) the robot's adapter loop now, not in a servo
    loop's first tick."""
    model = "holonomic" if k == 3 else "diff_drive"
    if model not in _COMMAND_KERNELS and _command_kernel(model):
        args = () if k == 3 else (1.0,)
        _COMMAND_KERNELS[model](np.zeros((1, 3)), np.zeros(3), *args, np.empty((1, k)))


def _compiled_command(n: int, pose: Any, dR: Any, k: int, model: str,
                      *args: float) -> NDArray[np.float64] | None:
    """The adapter's commands ``(n, k)`` by its compiled loop, or None where the numpy path
    must run: no numba, or inputs other than C-contiguous float64 arrays of finite poses
    ``(n, 3)`` and ``3 n`` velocities (that path checks them and says what is wrong)."""
    if not (type(pose) is np.ndarray and type(dR) is np.ndarray and pose.shape == (n, 3)
            and dR.size == 3 * n and _f64(pose) and _f64(dR) and pose.flags.c_contiguous
            and dR.flags.c_contiguous and math.isfinite(pose.sum())):
        return None
    kernel = _command_kernel(model)
    if not kernel:
        return None
    out = np.empty((n, k))
    kernel(pose, dR.reshape(3 * n), *args, out)
    return out
