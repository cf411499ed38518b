"""The simulated plant: the simulator's :class:`~clusterspace.loop.Plant`.

:class:`SimulatedPlant` integrates the robot models (``clusterspace.models.robots``) at a fine
internal step (zero-order hold on the commands between servo ticks) and samples every sensor
at its own rate on its own clock, from one seeded ``numpy.random.Generator``; measurements
with latency are delivered when they arrive, not when they were taken.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from clusterspace.base import is_float64 as _f64
from clusterspace.sim.faults import check_faults, stop_stopped, without_silent

if TYPE_CHECKING:
    from clusterspace.loop import Plant, Session
    from clusterspace.scenario.schema import Scenario

__all__ = ["SimulatedPlant", "build_plant"]


class SimulatedPlant:
    """Robot models integrated at a fine step, with sensors sampled at their own rates.

    Parameters
    ----------
    robot : HolonomicRobot, DifferentialDriveRobot or a 3-D model
        The robot model of all ``n`` robots (``clusterspace.models.robots``,
        ``clusterspace.models.robots3d``):
        ``initial_state(pose)``, ``step(state, commands, dt) -> RobotState``,
        ``command_names``.
    pose : array_like, shape (n, m) or (m n,)
        Initial true poses (robots at rest).
    sensors : sequence
        Sensor models (``clusterspace.models.sensors``): each has
        ``poll_batch(t, pose, velocity, rng) -> list`` (samples what is due at ``t`` for all
        robots, returns the :class:`~clusterspace.models.sensors.MeasurementBatch` es that have
        arrived by ``t``, latency included), or ``poll`` (the same as per-robot records).
    rng : numpy.random.Generator
        The one source of randomness (seeded by the scenario).
    internal_step : float
        Integration step, s; each servo period is split into equal steps no longer than this,
        and the sensors are polled after every step.
    t0 : float
        Start time, s.
    vectorised : bool
        Integrate each servo period in one vectorised pass
        (:class:`clusterspace.models.rollout.Rollout`) and poll the sensors only at internal
        steps where one has something due (``next_event()``). Same trajectory and the same
        measurements as the plain path (``False``: one ``robot.step`` and one poll of every
        sensor per internal step), many times faster. It needs a model with a rollout
        (:class:`~clusterspace.models.HolonomicRobot`,
        :class:`~clusterspace.models.DifferentialDriveRobot`) and an ``internal_step`` no
        longer than the model's ``max_step``: anything else is a ``ValueError`` here (pass
        ``vectorised=False`` for the plain path), never a silent switch of path.
    backend : {"auto", "numba", "numpy"}
        Backend of the vectorised rollout (:class:`~clusterspace.models.rollout.Rollout`):
        ``"auto"`` is the numba-compiled one when numba is installed, else numpy.
    faults : sequence of (t, robot, kind)
        Injected faults (robot 0-based): from ``t`` on, a ``"stop"`` ped robot's commands
        are ignored (taken as zero: it brakes to rest within its model's acceleration limits
        and stays there); a ``"silent"`` robot's sensors deliver nothing taken at or after
        ``t``.
    """

    def __init__(
        self,
        robot: Any,
        pose: Any,
        sensors: Sequence[Any],
        rng: np.random.Generator,
        *,
        internal_step: float = 0.005,
        t0: float = 0.0,
        vectorised: bool = True,
        backend: str = "auto",
        faults: Sequence[tuple[float, int, str]] = (),
    ) -> None:
        if backend != "auto":
            # an unknown backend, or "numba" without numba, fails here rather than at the first
            # advance ("auto" imports numba only when the first servo period is integrated)
            from clusterspace.models.rollout import backend_kernel

            backend_kernel(backend, "diff_drive")
        if not internal_step > 0:
            raise ValueError(f"internal_step: expected a positive step, got {internal_step}")
        if vectorised:
            from clusterspace.models.robots import DifferentialDriveRobot, HolonomicRobot

            if not isinstance(robot, DifferentialDriveRobot | HolonomicRobot):
                raise ValueError(
                    f"robot: no vectorised rollout for {type(robot).__name__}; pass "
                    "vectorised=False to step the model"
                )
            if internal_step > robot.max_step * (1 + 1e-9):
                raise ValueError(
                    f"internal_step: {internal_step} exceeds the robot model's max_step "
                    f"{robot.max_step} (the vectorised rollout takes one model step per "
                    "internal step); shorten it or pass vectorised=False"
                )
        self.robot = robot
        self.state = robot.initial_state(pose)
        self.n = int(self.state.pose.shape[0])
        self.sensors = list(sensors)
        self.rng = rng
        self.internal_step = float(internal_step)
        self.t = float(t0)
        self.command_names = tuple(robot.command_names)
        self._cmd = np.zeros((self.n, len(self.command_names)))
        self._inbox: list[Any] = []
        self._closed = False
        self.vectorised = bool(vectorised)
        self.backend = backend
        self._roll_key: tuple | None = None
        self._roll: Any = None
        self._next_event = -math.inf
        self._due = [-math.inf] * len(self.sensors)
        # each sensor's next_event (looked up once: it is asked after every poll)
        self._next_fns = [
            fn if callable(fn := getattr(s, "next_event", None)) else None for s in self.sensors
        ]
        # each sensor's batched poll where it has one (one call for all robots), else poll
        self._polls = [getattr(s, "poll_batch", None) or s.poll for s in self.sensors]
        self._stops, self._silences = check_faults(faults, self.n)
        self._poll()

    # -------------------------------------------------------------------- Plant API
    def sense(self, t: float) -> list[Any]:
        self._check_open()
        if t > self.t + 1e-9:
            raise ValueError(f"t: {t} is ahead of the plant's time {self.t}; advance first")
        out, self._inbox = self._inbox, []
        if self._silences:
            out = without_silent(out, self._silences)
        return out

    def actuate(self, t: float, commands: NDArray[np.float64]) -> None:
        self._check_open()
        cmd = commands
        if not (type(cmd) is np.ndarray and _f64(cmd)):
            cmd = np.asarray(commands, dtype=float)
        if cmd.shape != self._cmd.shape:
            raise ValueError(f"commands: expected shape {self._cmd.shape}, got {cmd.shape}")
        # any NaN or inf makes the sum non-finite (a finite sum that overflows is checked in
        # full)
        if not math.isfinite(cmd.sum()) and not np.isfinite(cmd).all():
            raise ValueError("commands: expected finite values")
        self._cmd = cmd.copy()
        stop_stopped(self._cmd, self._stops, t)

    def advance(self, t_next: float) -> None:
        self._check_open()
        span = t_next - self.t
        if span < -1e-9:
            raise ValueError(f"t_next: {t_next} is before the plant's time {self.t}")
        if span <= 1e-12:
            return
        steps = max(1, math.ceil(span / self.internal_step - 1e-9))
        h = span / steps
        t_start = self.t
        if not self.vectorised:
            # the plain path: one model step and one poll of every sensor per internal step
            for k in range(1, steps + 1):
                self.state = self.robot.step(self.state, self._cmd, h)
                self.t = t_start + k * h
                self._poll()
        else:
            poses, vels, final = self._rollout(h, steps)(self.state, self._cmd)
            due, polls, fns = self._due, self._polls, self._next_fns
            rng, inbox, eps = self.rng, self._inbox, 1e-9
            ne = self._next_event
            k = 1
            # Poll a sensor only at internal steps where it has a sample or an arrival due
            # (the same measurements and random draws as polling every step). For speed,
            # jump to just before the step of the next event instead of testing each step;
            # the exact test below decides, as it did step by step.
            while ne != math.inf:
                if t_start + k * h + eps < ne:
                    k = max(k, int((ne - eps - t_start) / h) - 1)
                    while k <= steps and t_start + k * h + eps < ne:
                        k += 1
                if k > steps:
                    break
                tk = t_start + k * h
                pose, vel = poses[k - 1], vels[k - 1]
                for i, poll in enumerate(polls):
                    if tk + eps >= due[i]:
                        inbox.extend(poll(tk, pose, vel, rng))
                        fn = fns[i]  # _next_event(fn), inlined: once per sensor sample
                        due[i] = float(fn()) if fn is not None else -math.inf
                ne = min(due)
                k += 1
            self._next_event = ne
            self.state = final
        self.t = float(t_next)

    def true_poses(self) -> NDArray[np.float64]:
        return self.state.pose.copy()

    def close(self) -> None:
        if not self._closed:
            self._cmd[:] = 0.0
            self._closed = True

    # -------------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("plant: closed")

    def _rollout(self, h: float, k: int) -> Any:
        """The rollout of ``k`` internal steps of length ``h`` (built once per step pattern)."""
        key = (round(h, 12), k)
        if self._roll_key != key:
            from clusterspace.models.rollout import Rollout

            self._roll = Rollout(self.robot, h, k, backend=self.backend)
            self._roll_key = key
        return self._roll

    def _poll(self, pose: NDArray | None = None, velocity: NDArray | None = None) -> None:
        if pose is None:
            pose, velocity = self.state.pose, self.state.velocity
        for i, poll in enumerate(self._polls):
            self._inbox.extend(poll(self.t, pose, velocity, self.rng))
            self._due[i] = _next_event(self._next_fns[i])
        self._next_event = min(self._due, default=math.inf)


def _next_event(fn: Any) -> float:
    """When a sensor next has a sample or an arrival due (``-inf``: unknown, poll every step).

    ``fn`` is the sensor's ``next_event`` method (``clusterspace.models.sensors`` provide
    one), or None for sensors without it, which are polled at every internal step.
    """
    return float(fn()) if fn is not None else -math.inf


def build_plant(
    scenario: Any,
    rng: np.random.Generator | None = None,
    *,
    vectorised: bool | None = None,
    backend: str = "auto",
) -> SimulatedPlant:
    """The :class:`SimulatedPlant` a scenario describes (for a scenario with ``[dynamics]``,
    the :class:`~clusterspace.sim.dynamic_plant.DynamicPlant`).

    Parameters
    ----------
    scenario : Scenario or str or Path
        Validated scenario, bundled name or TOML path.
    rng : numpy.random.Generator, optional
        Its random generator; default ``numpy.random.default_rng(scenario.seed)``.
    vectorised : bool or None
        Passed to the plant; None (default): the vectorised rollout for the planar models
        that have one, the plain path for the 3-D models
        (:mod:`clusterspace.models.robots3d`), which have none.
    backend
        Passed to the plant.
    """
    from clusterspace.scenario.build import (
        as_scenario,
        make_cluster,
        make_robot,
        make_sensors,
        placed_poses,
    )

    sc = as_scenario(scenario)
    if sc.dynamics is not None:  # rigid bodies with force inputs
        from clusterspace.sim.dynamic_plant import build_dynamic_plant

        return build_dynamic_plant(sc, rng)  # type: ignore[return-value]
    cl = make_cluster(sc)
    robot = make_robot(sc, cl.n)
    rng = np.random.default_rng(sc.seed) if rng is None else rng
    if vectorised is None:
        from clusterspace.models.robots import DifferentialDriveRobot, HolonomicRobot

        vectorised = isinstance(robot, DifferentialDriveRobot | HolonomicRobot)
    return SimulatedPlant(
        robot, placed_poses(sc, cl), make_sensors(sc), rng,
        internal_step=sc.robots.internal_step, vectorised=vectorised, backend=backend,
        faults=[(f.t, f.robot - 1, f.kind) for f in sc.faults],
    )


def build_session(scenario: Scenario | str | Path, plant: Plant | None = None) -> Session:
    """The :class:`~clusterspace.loop.Session` a scenario describes, on the simulator.

    :func:`clusterspace.scenario.build_session` with ``plant`` defaulting to the scenario's
    :class:`~clusterspace.sim.SimulatedPlant` (:func:`~clusterspace.sim.build_plant`).

    Examples
    --------
    >>> import clusterspace as cs
    >>> session = cs.sim.build_session("paper-fig7")
    >>> records = session.run(30)
    >>> records[-1].held, round(records[-1].t, 1)
    (False, 2.9)
    """
    from clusterspace.scenario.build import as_scenario
    from clusterspace.scenario.build import build_session as build

    sc = as_scenario(scenario)
    return build(sc, build_plant(sc) if plant is None else plant)
