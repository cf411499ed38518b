"""Vectorised rollouts of the robot models: many internal steps in one numpy pass.

:meth:`DifferentialDriveRobot.step` and :meth:`HolonomicRobot.step` integrate with a Python
loop over internal steps; a simulated plant that needs the pose after *every* internal step
(to sample its sensors there) would call them once per step, at tens of microseconds each.
:class:`Rollout` evaluates the *same* discrete recursion for ``k`` steps of length ``h`` at
once and returns every intermediate state, so a servo period of 20 internal steps costs about
as much as one call.

The recursion is the models' own (first-order velocity loop ``gap <- gap (1 - g)`` with
``g = 1 - exp(-h / tau)``, each step's change bounded by the acceleration limit, exact arcs
for the differential drive, mid-step headings for the holonomic robot). Because the command is
constant over the rollout, the velocity gap shrinks monotonically along a fixed direction: it
first closes at the acceleration limit for ``m`` steps (``m`` in closed form), then
exponentially; that is what makes the recursion vectorisable. ``tests/test_rollout.py`` checks
it against ``step`` to 1e-12.

Two backends compute it:

- ``"numba"``: the model's step recursion as a loop compiled by numba (an optional
  dependency, in the ``sim`` extra): about 3 us for 3 robots and 20 steps, against about 40 us
  for the numpy pass, whose cost is the fixed overhead of its ~40 calls on small arrays. It is
  compiled on first use and cached on disk (``numba``'s ``cache=True``), so later processes
  only load it.
- ``"numpy"``: the closed-form vectorisation above, with nothing to compile.

``"auto"`` (the default) picks numba when it is installed, unless the environment variable
``CLUSTERSPACE_JIT`` is ``0``. Both agree with ``step`` and with each other to 1e-12.
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from clusterspace.base import is_float64 as _f64
from clusterspace.base import kernel_digest, wrap_angle, wrap_angle_float

if TYPE_CHECKING:
    from clusterspace.models.robots import DifferentialDriveRobot, HolonomicRobot

__all__ = ["Rollout", "inline_when_compiled"]

# Stands in for an infinite acceleration bound: with it the saturated phase has 0 steps.
_BIG = 1e300


@dataclass(frozen=True)
class RobotState:
    """State of all robots of a cluster.

    Attributes
    ----------
    pose : ndarray, shape (n, 3)
        ``(x, y, yaw)`` per robot, ENU, yaw wrapped to (-pi, pi].
    velocity : ndarray, shape (n, 3)
        Actual body-frame velocity ``(vx, vy, omega)`` per robot (``vy = 0`` for a
        differential-drive robot).
    """

    pose: NDArray[np.float64]
    velocity: NDArray[np.float64]

    def R(self) -> NDArray[np.float64]:
        """The robot vector ``(x1, y1, th1, x2, ...)`` (paper Eq. 8)."""
        return self.pose.reshape(-1).copy()



#: The kernel of each robot model (``robot.model``).
_KERNELS = {"differential_drive": "diff_drive", "holonomic": "holonomic"}


class Rollout:
    """``k`` internal steps of length ``h`` of one robot model, vectorised.

    Parameters
    ----------
    robot : DifferentialDriveRobot or HolonomicRobot
        The model; its time constant, limits and look-ahead are read once, here.
    h : float
        Internal step, s (at most ``robot.max_step``, so that ``robot.step(state, cmd, h)`` is
        exactly one internal step of the model).
    k : int
        Number of internal steps per call.
    backend : {"auto", "numba", "numpy"}
        How to compute it (see the module docstring): ``"auto"`` is numba when it is
        installed (and ``CLUSTERSPACE_JIT`` is not ``0``), else numpy; ``"numba"`` without
        numba raises ``ValueError``. The choice made is :attr:`backend`.

    Examples
    --------
    >>> import numpy as np
    >>> from clusterspace.models import DifferentialDriveRobot
    >>> robot = DifferentialDriveRobot(1, max_step=0.01)
    >>> poses, vel, state = Rollout(robot, 0.01, 10)(robot.initial_state([0, 0, 0]), [[0.5, 0]])
    >>> poses.shape, bool(np.allclose(state.pose, robot.step(
    ...     robot.initial_state([0, 0, 0]), [[0.5, 0]], 0.1).pose))
    ((10, 1, 3), True)
    """

    def __init__(
        self,
        robot: DifferentialDriveRobot | HolonomicRobot,
        h: float,
        k: int,
        *,
        backend: str = "auto",
    ) -> None:
        model = getattr(robot, "model", None)
        if model not in _KERNELS:
            raise ValueError(f"robot: no vectorised rollout for {type(robot).__name__}")
        kernel = backend_kernel(backend, _KERNELS[model])
        if not (h > 0 and math.isfinite(h)):
            raise ValueError(f"h: expected a positive step, got {h!r}")
        if not (isinstance(k, int) and k >= 1):
            raise ValueError(f"k: expected a positive integer, got {k!r}")
        # (the model's step takes one internal step up to max_step (1 + 1e-9): so does this)
        if h > robot.max_step * (1 + 1e-9):
            raise ValueError(f"h: {h} exceeds the model's max_step {robot.max_step}")
        self.robot, self.h, self.k = robot, float(h), k
        self.diff = model == "differential_drive"
        n = robot.n
        g = 1.0 - math.exp(-h / robot.tau) if robot.tau > 0 else 1.0
        self.g = g
        if self.diff:
            self.lim = np.array([robot.max_speed, robot.max_turn_rate])
            self._neg_lim = -self.lim
            acc = np.array([robot.max_accel * h, robot.max_angular_accel * h])
            shape: tuple[int, ...] = (k, 1, 1)
        else:
            acc = np.array([robot.max_accel * h])
            shape = (k, 1)
        self.acc = np.where(np.isfinite(acc), acc, _BIG)
        self.limited = bool(np.isfinite(acc).any())
        self.j = np.arange(1, k + 1, dtype=float).reshape(shape)
        self.decay = (1.0 - g) ** self.j if g < 1.0 else np.zeros(shape)
        self.hj = (self.h * self.j).reshape(k, 1)
        # (1 - g)^i for i = 0..k, to look powers up instead of evaluating them per call (a
        # float power of ~120 elements was a third of the rollout's time)
        # indexed by j - m + k for j - m in [-k, k]: 1 up to j = m (saturated), then the power
        i = np.arange(-k, k + 1, dtype=float)
        self._powers = np.where(i > 0, (1.0 - g) ** np.maximum(i, 0.0), 1.0) if g < 1.0 else None
        self._jk = (np.arange(1, k + 1) + k).reshape(shape)  # j + k, integers
        self._ja = self.j * self.acc  # j a; min(j, m) a == min(j a, m a) (a > 0: monotone)
        self.n = n
        self._kernel = kernel
        self._cmd_shape = (n, 2 if self.diff else 3)
        self.backend = "numpy" if kernel is None else "numba"
        """The backend in use, ``"numba"`` or ``"numpy"``."""
        self._args = _kernel_args(robot, self.h, k)

    def _profile(self, mag0: NDArray[np.float64]) -> NDArray[np.float64]:
        """|gap| after steps 1..k of ``gap <- gap - clip(gap g, -a, a)``."""
        return self._signed_profile(mag0)  # |gap| is its own sign-free gap

    def _signed_profile(self, gap: NDArray[np.float64]) -> NDArray[np.float64]:
        """The signed gap after steps 1..k: ``sign(gap) * profile(|gap|)``.

        Written for speed (this runs once per servo tick on ~120 elements, where each numpy
        call costs about a microsecond, more than its arithmetic): without an acceleration-
        limited phase it is ``gap * decay`` (bit for bit ``sign * |gap| * decay``: the sign is
        exact); the saturated phase looks its powers up in a table.
        """
        if not self.limited:
            return gap * self.decay
        a, g = self.acc, self.g
        mag0 = np.abs(gap)
        if g >= 1.0:
            return np.sign(gap) * np.maximum(mag0 - self.j * a, 0.0)
        # steps spent at the acceleration limit, per entry
        m = np.maximum(0.0, np.ceil((mag0 - a / g) / a - 1e-12))
        if not m.any():
            return gap * self.decay
        # m >= k means saturated throughout; clipped so that j - m + k indexes the table
        m = np.minimum(m, float(self.k))
        lin = mag0 - np.minimum(self._ja, m * a)
        # saturated for j <= m (factor 1), then (1 - g)^(j - m), looked up
        return np.sign(gap) * (lin * self._powers[self._jk - m.astype(np.intp)])

    def __call__(
        self, state: RobotState, commands: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], RobotState]:
        """Integrate from ``state`` under constant ``commands`` (non-finite = 0, as ``step``).

        Returns
        -------
        poses : ndarray, shape (k, n, 3)
            Pose after each internal step (yaw wrapped).
        velocities : ndarray, shape (k, n, 3)
            Body velocity ``(vx, vy, omega)`` after each internal step.
        state : RobotState
            The state after the last step.
        """
        n, k, h = self.n, self.k, self.h
        cmd = np.asarray(commands, dtype=float)
        if self._kernel is not None:
            # numba does not check bounds: the kernel gets exactly (n, 2 or 3) C arrays
            pose0, vel0 = state.pose, state.velocity
            if not (cmd.shape == self._cmd_shape and cmd.flags.c_contiguous):
                cmd = np.ascontiguousarray(cmd.reshape(self._cmd_shape))
            if not (pose0.shape == vel0.shape == (n, 3) and _f64(pose0)
                    and _f64(vel0) and pose0.flags.c_contiguous
                    and vel0.flags.c_contiguous):
                pose0 = np.ascontiguousarray(pose0, dtype=float).reshape(n, 3)
                vel0 = np.ascontiguousarray(vel0, dtype=float).reshape(n, 3)
            out = np.empty((2, k, n, 3))
            self._kernel(pose0, vel0, cmd, out, *self._args)
            poses, vel = out[0], out[1]
            return poses, vel, RobotState(poses[k - 1].copy(), vel[k - 1].copy())
        if not np.isfinite(cmd).all():
            cmd = np.where(np.isfinite(cmd), cmd, 0.0)
        pose0 = state.pose
        poses = np.empty((k, n, 3))
        vel = np.zeros((k, n, 3))
        if self.diff:
            # Few numpy calls on small arrays (their per-call overhead, not the arithmetic,
            # is what costs here): the same recursion as DifferentialDriveRobot.step.
            target = np.minimum(np.maximum(cmd.reshape(n, 2), self._neg_lim), self.lim)
            vw = target - self._signed_profile(target - state.velocity[:, ::2])  # (k, n, 2)
            v, w = vw[:, :, 0], vw[:, :, 1]
            hw = h * w
            half = 0.5 * hw  # == (0.5 h) w exactly (scaling by 2 is exact)
            # Chord of the arc, h v sinc(half), by its series to half^4: |half| <= h
            # max_turn_rate / 2 is tiny at internal steps (dropped term half^6/5040, relative).
            h2 = half * half
            chord = (h * v) * (1.0 - h2 * (1.0 / 6.0 - h2 * (1.0 / 120.0)))
            th_after = pose0[:, 2] + np.cumsum(hw, axis=0)
            # x + i y: one complex exponential and one running sum for both coordinates
            z = np.cumsum(chord * np.exp(1j * (th_after - half)), axis=0)
            poses[:, :, 0] = z.real
            poses[:, :, 1] = z.imag
            poses[:, :, :2] += pose0[:, :2]
            vel[:, :, ::2] = vw
        else:
            robot = self.robot
            cmd = robot._clip(cmd.reshape(n, 3))
            gap = cmd - state.velocity
            nt = np.hypot(gap[:, 0], gap[:, 1])
            prof = self._profile(nt)  # (k, n)
            unit = gap[:, :2] / np.where(nt > 0, nt, 1.0)[:, None]
            vxy = cmd[:, :2] - prof[:, :, None] * unit
            # omega has no acceleration limit in this model: a plain first-order lag
            w = cmd[:, 2] - gap[:, 2] * self.decay
            th_after = pose0[:, 2] + np.cumsum(h * w, axis=0)
            thm = th_after - (0.5 * h) * w
            c, s = np.cos(thm), np.sin(thm)
            poses[:, :, 0] = np.cumsum(h * (c * vxy[:, :, 0] - s * vxy[:, :, 1]), axis=0)
            poses[:, :, 1] = np.cumsum(h * (s * vxy[:, :, 0] + c * vxy[:, :, 1]), axis=0)
            poses[:, :, :2] += pose0[:, :2]
            vel[:, :, :2] = vxy
            vel[:, :, 2] = w
        poses[:, :, 2] = wrap_angle(th_after)
        return poses, vel, RobotState(poses[-1].copy(), vel[-1].copy())


# ----------------------------------------------------------------------------- compiled path
# The models' own step recursions as plain loops over robots and internal steps, written in
# the subset of Python that numba compiles (floats, math, preallocated arrays; so they wrap
# angles inline, with the formula of clusterspace.base.wrap_angle). Run
# uncompiled they are a slow pure-Python reference; compiled they are the fast backend.


#: Below this half-step turn |w h / 2| (rad) the arc's sin and cos are their Taylor series to
#: the x^9 / x^8 term: the first term left out is under 1e-19 of the sum, so the series are the
#: functions to rounding, at a fraction of a libm call.
_SERIES_HALF_TURN = 0.05
_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 120.0, 1.0 / 5040.0, 1.0 / 362880.0
_C2, _C4, _C6, _C8 = 0.5, 1.0 / 24.0, 1.0 / 720.0, 1.0 / 40320.0


def _diff_drive_kernel(pose0, vel0, cmd, out, h, k, g, a_v, a_w, v_max, w_max):
    """``k`` steps of the differential drive's recursion (DifferentialDriveRobot.step).

    Writes poses to ``out[0]`` and velocities to ``out[1]``, shape (kk, n, 3) each: the last
    ``kk <= k`` steps (all of them for a rollout, the final one for a step; filled in place:
    returning arrays from compiled code costs more than computing them here).

    The heading's cosine and sine are carried from step to step by the rotation through the
    step's turn (two half-turns: to the mid-step heading the chord follows, then to the next
    heading), from ``cos`` and ``sin`` of the start heading: the same arc as the model's, to
    rounding (the rotations' error grows by about an ulp a step, over the ``k`` steps of one
    call). The heading itself is summed and wrapped as the model does, bit for bit.
    """
    n = pose0.shape[0]
    poses = out[0]
    vel = out[1]
    skip = k - poses.shape[0]  # steps not recorded
    for i in range(n):
        tv = cmd[i, 0] if math.isfinite(cmd[i, 0]) else 0.0
        tw = cmd[i, 1] if math.isfinite(cmd[i, 1]) else 0.0
        tv = min(max(tv, -v_max), v_max)
        tw = min(max(tw, -w_max), w_max)
        x, y, th = pose0[i, 0], pose0[i, 1], pose0[i, 2]
        v, w = vel0[i, 0], vel0[i, 2]
        c, s = math.cos(th), math.sin(th)
        for j in range(k):
            v = min(max(v + min(max((tv - v) * g, -a_v), a_v), -v_max), v_max)
            w = min(max(w + min(max((tw - w) * g, -a_w), a_w), -w_max), w_max)
            # exact arc for constant (v, w) over h: the chord along the mid-step heading
            half = 0.5 * h * w
            if abs(half) < _SERIES_HALF_TURN:
                q = half * half
                sinc = 1.0 - q * (_S3 - q * (_S5 - q * (_S7 - q * _S9)))  # sin(half) / half
                sh = half * sinc
                ch = 1.0 - q * (_C2 - q * (_C4 - q * (_C6 - q * _C8)))
            else:
                sh, ch = math.sin(half), math.cos(half)
                sinc = sh / half
            chord = h * v * sinc
            cm = c * ch - s * sh  # cos and sin of the mid-step heading th + half
            sm = s * ch + c * sh
            x += chord * cm
            y += chord * sm
            c = cm * ch - sm * sh  # and of the next heading th + h w
            s = sm * ch + cm * sh
            th = wrap_angle_float(th + h * w)
            if j >= skip:
                poses[j - skip, i, 0] = x
                poses[j - skip, i, 1] = y
                poses[j - skip, i, 2] = th
                vel[j - skip, i, 0] = v
                vel[j - skip, i, 1] = 0.0
                vel[j - skip, i, 2] = w


def _holonomic_kernel(pose0, vel0, cmd, out, h, k, g, a, v_max, w_max):
    """``k`` steps of the holonomic robot's recursion (HolonomicRobot.step; output as the
    differential drive's)."""
    n = pose0.shape[0]
    poses = out[0]
    vel = out[1]
    skip = k - poses.shape[0]  # steps not recorded
    # Squared bounds a hair under the true ones: a norm whose square is below them is within
    # its bound and needs no hypot (half the step's time); at or above, the exact test on the
    # hypot decides, as always, so the results are the same bit for bit.
    a2 = a * a * (1.0 - 1e-9)
    v2 = v_max * v_max * (1.0 - 1e-9)
    for i in range(n):
        cx = cmd[i, 0] if math.isfinite(cmd[i, 0]) else 0.0
        cy = cmd[i, 1] if math.isfinite(cmd[i, 1]) else 0.0
        cw = cmd[i, 2] if math.isfinite(cmd[i, 2]) else 0.0
        sp = math.hypot(cx, cy)
        if sp > v_max:
            cx *= v_max / sp
            cy *= v_max / sp
        cw = min(max(cw, -w_max), w_max)
        x, y, th = pose0[i, 0], pose0[i, 1], pose0[i, 2]
        vx, vy, w = vel0[i, 0], vel0[i, 1], vel0[i, 2]
        # the mid-step heading's cosine and sine, kept while the heading holds (a robot that
        # does not turn: the trigonometry was most of the step's time); NaN never equals
        thm_last = math.nan
        c = s = 0.0
        for j in range(k):
            dx, dy, dw = (cx - vx) * g, (cy - vy) * g, (cw - w) * g
            if not dx * dx + dy * dy < a2:
                na = math.hypot(dx, dy)
                if na > a:
                    dx *= a / na
                    dy *= a / na
            vx, vy, w = vx + dx, vy + dy, w + dw
            if not vx * vx + vy * vy < v2:
                sp = math.hypot(vx, vy)
                if sp > v_max:
                    vx *= v_max / sp
                    vy *= v_max / sp
            w = min(max(w, -w_max), w_max)
            thm = th + 0.5 * h * w
            if thm != thm_last:
                c, s = math.cos(thm), math.sin(thm)
                thm_last = thm
            elif thm == 0.0:
                s = thm  # 0.0 == -0.0: sin keeps the sign of a zero (cos is 1 for both)
            x += h * (c * vx - s * vy)
            y += h * (s * vx + c * vy)
            th = wrap_angle_float(th + h * w)
            if j >= skip:
                poses[j - skip, i, 0] = x
                poses[j - skip, i, 1] = y
                poses[j - skip, i, 2] = th
                vel[j - skip, i, 0] = vx
                vel[j - skip, i, 1] = vy
                vel[j - skip, i, 2] = w


def _kernel_args(robot: DifferentialDriveRobot | HolonomicRobot, h: float, k: int) -> tuple:
    """The scalar arguments of the model's kernel after ``(pose0, vel0, cmd, out)``."""
    g = 1.0 - math.exp(-h / robot.tau) if robot.tau > 0 else 1.0
    if robot.model == "differential_drive":
        return (h, k, g, robot.max_accel * h, robot.max_angular_accel * h, robot.max_speed,
                robot.max_turn_rate)
    return (h, k, g, robot.max_accel * h, robot.max_speed, robot.max_turn_rate)


#: Longest rollout a model step is cut into (its arrays are (k, n, 3)).
_STEP_CHUNK = 64
#: Rollouts model_step built lately, by (robot, h, k) (the plain plant steps with one h).
_STEP_ROLLOUTS: dict[tuple, Rollout] = {}


def model_step(robot: DifferentialDriveRobot | HolonomicRobot, state: RobotState,
               cmd: NDArray[np.float64], dt: float) -> RobotState:
    """``robot.step``: ``dt`` as ``k`` equal internal steps no longer than ``robot.max_step``
    of the model's one recursion, by the numpy closed form of :class:`Rollout` (in pieces of
    at most 64 steps). ``cmd`` is a float array of the model's command shape. ``dt = 0``
    changes nothing.

    Always numpy, never the compiled kernel: ``step`` is what real-time loops (a ROS robot
    node) call with their wall-clock period, and loading compiled code on a first call would
    stall such a loop; the servo-rate simulation integrates with :class:`Rollout` instead.
    """
    if dt == 0:
        return RobotState(np.array(state.pose, dtype=float), np.array(state.velocity, dtype=float))
    k = max(1, math.ceil(dt / robot.max_step - 1e-9))
    h = dt / k
    done = 0
    while done < k:
        piece = min(_STEP_CHUNK, k - done)
        key = (id(robot), h, piece)
        roll = _STEP_ROLLOUTS.get(key)
        if roll is None or roll.robot is not robot:
            if len(_STEP_ROLLOUTS) >= 8:
                del _STEP_ROLLOUTS[next(iter(_STEP_ROLLOUTS))]  # the oldest
            roll = _STEP_ROLLOUTS[key] = Rollout(robot, h, piece, backend="numpy")
        state = roll(state, cmd)[2]
        done += piece
    return state


_COMPILED: dict[str, Any] = {}
BACKENDS = ("auto", "numba", "numpy")

_F = TypeVar("_F", bound=Callable[..., Any])


def inline_when_compiled(fn: _F) -> _F:
    """Mark a kernel helper of a :func:`compiled_family` to be inlined into the compiled
    kernels that call it (numba's ``inline="always"``); the plain function is unchanged.

    For small helpers called once per robot in a kernel's loop: a compiled call passing
    arrays costs about as much as the helper's own arithmetic (each array argument's
    reference count is taken and dropped), about 60 ns a call.
    """
    fn._inline_when_compiled = True  # type: ignore[attr-defined]
    return fn


def backend_kernel(backend: str, name: str) -> Callable[..., Any] | None:
    """The compiled kernel ``name`` that ``backend`` asks for, or None for the numpy path.

    ``"numpy"`` gives None; ``"auto"`` the compiled kernel if numba is available, else None;
    ``"numba"`` the compiled kernel, or ``ValueError`` saying why there is none. An unknown
    ``backend`` is a ``ValueError`` too.

    Parameters
    ----------
    backend : {"auto", "numba", "numpy"}
        As :class:`Rollout`'s.
    name : {"diff_drive", "holonomic"}
        As :func:`compiled_kernel`'s.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numpy":
        return None
    kernel = compiled_kernel(name)
    if kernel is None and backend == "numba":
        raise ValueError("backend: 'numba' needs numba (pip install numba), "
                         "and CLUSTERSPACE_JIT not set to 0")
    return kernel


def compiled_kernel(name: str) -> Callable[..., Any] | None:
    """The numba-compiled kernel ``"diff_drive"`` or ``"holonomic"``, or None without numba.

    Built on its first call in a process: compiled on a machine's first run (about 1.5 s) and
    written to numba's on-disk cache, loaded from there afterwards (with numba's import, about
    0.5 s a process). ``CLUSTERSPACE_JIT=0`` in the environment disables it.
    """
    if name not in ("diff_drive", "holonomic"):
        raise ValueError(f"name: expected 'diff_drive' or 'holonomic', got {name!r}")
    py = _diff_drive_kernel if name == "diff_drive" else _holonomic_kernel
    family = compiled_family(name, (wrap_angle_float, py))
    return None if family is None else family[py.__name__]


def compiled_family(name: str, functions: tuple[Callable[..., Any], ...]
                    ) -> dict[str, Callable[..., Any]] | None:
    """Plain-Python kernels compiled by numba, as ``{function name: compiled function}``, or
    None without numba (or with ``CLUSTERSPACE_JIT=0``).

    ``functions`` are written in the subset of Python that numba compiles and may call one
    another by their module-global names: each is compiled with those names bound to the
    compiled others (so a kernel's helpers are compiled once, and the plain functions stay
    plain Python, the uncompiled reference). Built once per process under ``name``;
    compilation itself is lazy (numba compiles a function on its first call) and cached on
    disk (``cache=True``), so later processes only load it. Float arithmetic follows numpy's
    rules (``error_model="numpy"``: a division by zero gives inf or NaN, as in the numpy
    reference, rather than raising).
    """
    if name not in _COMPILED:
        _COMPILED[name] = _jit_family(functions)
    return _COMPILED[name]


def family_backend(backend: str, name: str, functions: tuple[Callable[..., Any], ...]
                   ) -> dict[str, Callable[..., Any]] | None:
    """:func:`backend_kernel` for a family of kernels (:func:`compiled_family`): the compiled
    family that ``backend`` asks for, or None for the numpy (reference) path."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numpy":
        return None
    family = compiled_family(name, functions)
    if family is None and backend == "numba":
        raise ValueError("backend: 'numba' needs numba (pip install numba), "
                         "and CLUSTERSPACE_JIT not set to 0")
    return family


def _jit_family(functions: tuple[Callable[..., Any], ...]) -> dict[str, Any] | None:
    if os.environ.get("CLUSTERSPACE_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None

    out: dict[str, Any] = {}
    namespaces = []
    for fn in functions:
        g = dict(fn.__globals__)
        clone = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__)
        # named by its code and its helpers' (numba's cache sees only the function's file)
        clone.__qualname__ = f"{fn.__qualname__}_{kernel_digest(fn)}"
        clone.__module__ = fn.__module__
        opts: dict[str, Any] = {"error_model": "numpy"}
        if getattr(fn, "_inline_when_compiled", False):
            opts["inline"] = "always"
        try:
            out[fn.__name__] = numba.njit(cache=True, **opts)(clone)
        except RuntimeError:  # no writable cache directory: compile in every process
            out[fn.__name__] = numba.njit(**opts)(clone)
        namespaces.append(g)
    for g in namespaces:  # each clone calls the compiled others by name
        g.update(out)
    return out
