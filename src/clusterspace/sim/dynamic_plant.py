"""The force-driven simulated plant: robots integrated as rigid bodies with force inputs.

:class:`DynamicPlant` is the :class:`~clusterspace.loop.Plant` of scenarios with a
``[dynamics]`` section. Every robot is a :class:`~clusterspace.models.dynamics.PlanarBody`
(Fossen's 3-DOF form: a rover or a vessel) or a
:class:`~clusterspace.models.dynamics.FourDOFBody` (surge, sway, heave, yaw: an ROV or a
blimp, poses ``(x, y, z, psi)``) integrated with classical Runge-Kutta at the
scenario's ``robots.internal_step``; the current and the wind (mean plus gusts) act on it as
disturbances; the sensors are the kinematic runs' (sampled at their own rates from the same
seeded generator, given the true pose and body velocity).

It takes one of two kinds of commands, held between servo ticks:

``"force"``
    actuator commands ``(n, k)`` (for the fully actuated presets ``(X, Y, N)``, body frame,
    N and N m), what the force laws send;
``"velocity"``
    body-frame velocities, what the velocity-level law sends to the kinematic robots:
    ``(vx, vy, omega)`` (planar), ``(vx, vy, vz, yaw_rate)`` (4-DOF, the multirotor model's
    commands) or ``(v, vz, yaw_rate)`` (a blimp: no sway command; its look-ahead adapter
    turns the requested motion into these). Each robot then runs its own velocity loop,
    as a real robot's motor
    controller or a boat's autopilot does, at the integration step: PI on the body
    velocity with the robot's own damping as feed-forward,
    ``tau = D(nu_cmd) + M (2 w e + w^2 int e)`` (plus a 4-DOF body's net weight, trimmed
    out as a depth or altitude hold does), ``e = nu_cmd - nu`` (both poles near
    ``-w``, ``w`` the ``dynamics.velocity_bandwidth``), each actuator clipped to its limit
    and the integral held while it is (a body without a sway actuator cannot follow a sway
    error: the allocation drops it). The velocity law is thus compared with the force laws
    on the same rigid bodies, in the same water.

Effort is accumulated as the run goes (:attr:`DynamicPlant.effort`): the largest command of
each actuator, the energy ``int sum_i |tau_i . nu_r,i| dt`` (J: the mechanical power of the
actuators on the body's motion through the water, ``nu_r`` the velocity relative to the
current, counted positive whether they drive or brake) and the actuator effort
``int sum_i |u_i|^2 dt``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clusterspace.sim.faults import check_faults, stop_stopped, without_silent

__all__ = ["DynamicPlant", "GustProcess", "build_dynamic_plant"]


class GustProcess:
    """Wind gusts: a first-order Gauss-Markov process per wind axis (the same for every
    robot), sampled exactly at any step, from its own generator.

    Parameters
    ----------
    sigma : float
        Stationary standard deviation per axis, m/s.
    time_constant : float
        Correlation time, s.
    rng : numpy.random.Generator
        Its own random generator (so gusts do not shift the sensors' draws).
    """

    def __init__(self, sigma: float, time_constant: float, rng: np.random.Generator) -> None:
        if not (sigma >= 0 and math.isfinite(sigma)):
            raise ValueError(f"gust_sigma: expected a finite number >= 0, got {sigma!r}")
        if not (time_constant > 0 and math.isfinite(time_constant)):
            raise ValueError(f"gust_time_s: expected a finite number > 0, got {time_constant!r}")
        self.sigma = float(sigma)
        self.time_constant = float(time_constant)
        self.rng = rng
        self.value = rng.normal(0.0, self.sigma, 2) if self.sigma > 0 else np.zeros(2)

    def advance(self, h: float) -> NDArray[np.float64]:
        """The gust ``h`` seconds later (m/s, east and north)."""
        if self.sigma > 0:
            a = math.exp(-h / self.time_constant)
            self.value = a * self.value + self.sigma * math.sqrt(1 - a * a) * self.rng.normal(
                0.0, 1.0, 2)
        return self.value


class DynamicPlant:
    """Rigid-body robots with force inputs, disturbances and sensors.

    Parameters
    ----------
    body : PlanarBody or FourDOFBody
        Every robot's dynamic model, with the mean current and wind in its environment.
    pose : array_like, shape (n, dof) or (dof n,)
        Initial true poses (robots at rest).
    sensors : sequence
        Sensor models (``clusterspace.models.sensors``), as for :class:`SimulatedPlant`.
    rng : numpy.random.Generator
        The sensors' random generator (seeded by the scenario).
    mode : {"force", "velocity"}
        What :meth:`actuate` takes (module docstring).
    velocity_commands : tuple of str, optional
        ``"velocity"`` mode: the names of the velocity commands, each one of ``vx`` (or
        ``v``), ``vy``, ``vz``, ``omega`` (or ``yaw_rate``); default ``(vx, vy, omega)`` for a
        planar body, ``(vx, vy, vz, yaw_rate)`` for a 4-DOF one.
    internal_step : float
        Runge-Kutta step, s; each servo period is split into equal steps no longer than it.
    velocity_bandwidth : float
        ``"velocity"`` mode: the robots' velocity loop, rad/s.
    max_speed, max_turn_rate : float
        ``"velocity"`` mode: on-board limits of the commanded horizontal speed (m/s) and
        turn rate (rad/s).
    gusts : GustProcess, optional
        Added to the mean wind at every step.
    t0 : float
        Start time, s.
    faults : sequence of (t, robot, kind)
        Injected faults (robot 0-based), as for :class:`~clusterspace.sim.plant.SimulatedPlant`:
        from ``t`` on, a ``"stop"`` ped robot's commands are zero (a force-driven one then
        coasts and drifts with the current; in ``"velocity"`` mode its own loop brakes it to
        rest in the water) and a ``"silent"`` one's measurements are dropped.
    """

    def __init__(self, body: Any, pose: Any, sensors: Sequence[Any], rng: np.random.Generator,
                 *, mode: str = "force", internal_step: float = 0.01,
                 velocity_bandwidth: float = 2.0, max_speed: float = math.inf,
                 max_turn_rate: float = math.inf, gusts: GustProcess | None = None,
                 t0: float = 0.0, velocity_commands: tuple[str, ...] | None = None,
                 faults: Sequence[tuple[float, int, str]] = ()) -> None:
        from clusterspace.models.dynamics import FourDOFBody, PlanarBody

        if not isinstance(body, (PlanarBody, FourDOFBody)):
            raise ValueError(f"body: expected a PlanarBody or a FourDOFBody, got {body!r}")
        if gusts is not None and isinstance(body, FourDOFBody):
            raise ValueError("gusts: a 4-DOF body has no wind load (give the air's motion as "
                             "the current)")
        if mode not in ("force", "velocity"):
            raise ValueError(f"mode: expected 'force' or 'velocity', got {mode!r}")
        if not internal_step > 0:
            raise ValueError(f"internal_step: expected a positive step, got {internal_step}")
        if not velocity_bandwidth > 0:
            raise ValueError(f"velocity_bandwidth: expected > 0, got {velocity_bandwidth}")
        k = self.dof = int(body.dof)
        P = np.array(pose, dtype=float).reshape(-1, k)
        self.n = int(P.shape[0])
        self.body = body
        self.mode = mode
        self.X = np.zeros((self.n, 2 * k))
        self.X[:, :k] = P
        if velocity_commands is None:
            velocity_commands = ("vx", "vy", "omega") if k == 3 else ("vx", "vy", "vz",
                                                                      "yaw_rate")
        axes = {"vx": 0, "v": 0, "vy": 1, "omega": k - 1, "yaw_rate": k - 1}
        if k == 4:
            axes["vz"] = 2
        bad = [c for c in velocity_commands if c not in axes]
        if bad or len(set(velocity_commands)) != len(velocity_commands):
            raise ValueError(f"velocity_commands: expected distinct names among "
                             f"{sorted(axes)}, got {tuple(velocity_commands)}")
        self._axes = [axes[c] for c in velocity_commands]
        self.sensors = list(sensors)
        self.rng = rng
        self.internal_step = float(internal_step)
        self.velocity_bandwidth = float(velocity_bandwidth)
        self.max_speed = float(max_speed)
        self.max_turn_rate = float(max_turn_rate)
        self.gusts = gusts
        self.t = float(t0)
        act = body.actuation
        self.command_names = (tuple(act.names) if mode == "force"
                              else tuple(velocity_commands))
        self._cmd = np.zeros((self.n, len(self.command_names)))
        self._e_int = np.zeros((self.n, k))
        self._inbox: list[Any] = []
        self._closed = False
        self._mean_wind = body.environment.wind.copy()
        self._body_now = body
        k = act.size
        self.effort: dict[str, Any] = {
            "peak": np.zeros(k), "energy_J": 0.0, "effort_N2s": 0.0, "names": act.names,
        }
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
        cmd = np.asarray(commands, dtype=float)
        if cmd.shape != self._cmd.shape:
            raise ValueError(f"commands: expected shape {self._cmd.shape}, got {cmd.shape}")
        if not np.isfinite(cmd).all():
            raise ValueError("commands: expected finite values")
        self._cmd = cmd.copy()
        stop_stopped(self._cmd, self._stops, t)

    def advance(self, t_next: float) -> None:
        from clusterspace.models.dynamics import step

        self._check_open()
        span = t_next - self.t
        if span < -1e-9:
            raise ValueError(f"t_next: {t_next} is before the plant's time {self.t}")
        if span <= 1e-12:
            return
        steps = max(1, math.ceil(span / self.internal_step - 1e-9))
        h = span / steps
        t_start = self.t
        for j in range(1, steps + 1):
            if self.gusts is not None and self.gusts.sigma > 0:
                self._body_now = self.body.with_(wind=self._mean_wind + self.gusts.advance(h))
            body = self._body_now
            u = self._actuators(body, h)
            X0 = self.X
            self.X = step(body, X0, u, h)
            self._account(body, X0, u, h)
            self.t = t_start + j * h
            self._poll()
        self.t = float(t_next)

    def true_poses(self) -> NDArray[np.float64]:
        k = self.dof
        P = self.X[:, :k].copy()
        P[:, k - 1] = np.mod(P[:, k - 1] + math.pi, 2 * math.pi) - math.pi
        return P

    def true_velocities(self) -> NDArray[np.float64]:
        """True body velocities ``(u, v, r)`` or ``(u, v, w, r)`` per robot, (n, dof)."""
        return self.X[:, self.dof:].copy()

    def close(self) -> None:
        if not self._closed:
            self._cmd[:] = 0.0
            self._closed = True

    # -------------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("plant: closed")

    def _actuators(self, body: Any, h: float) -> NDArray[np.float64]:
        """This step's actuator commands: the held ones, or the velocity loop's."""
        act = body.actuation
        if self.mode == "force":
            return act.saturate(self._cmd)
        from clusterspace.models.dynamics import damping

        k = self.dof
        cmd = np.zeros((self.n, k))  # the commanded body velocity
        cmd[:, self._axes] = self._cmd
        sp = np.hypot(cmd[:, 0], cmd[:, 1])
        over = sp > self.max_speed
        if over.any():
            cmd[over, :2] *= (self.max_speed / sp[over])[:, None]
        cmd[:, k - 1] = np.clip(cmd[:, k - 1], -self.max_turn_rate, self.max_turn_rate)
        nu = self.X[:, k:]
        e = cmd - nu
        w = self.velocity_bandwidth
        tau = damping(body, cmd) + (2 * w * e + w * w * self._e_int) @ body.M.T
        if k == 4:  # the autopilot trims the net weight (a depth or altitude hold's job)
            tau[:, 2] += body.net_weight
        u_req = act.allocate(tau)
        u = act.saturate(u_req)
        free = np.all(u == u_req, axis=1)  # conditional integration per robot (anti-windup)
        self._e_int[free] += e[free] * h
        return u

    def _account(self, body: Any, X0: NDArray[np.float64], u: NDArray[np.float64],
                 h: float) -> None:
        from clusterspace.models.dynamics import rotation

        k = self.dof
        eff = self.effort
        np.maximum(eff["peak"], np.abs(u).max(axis=0), out=eff["peak"])
        tau = body.actuation.forces(u)
        nu = 0.5 * (X0[:, k:] + self.X[:, k:])
        psi = 0.5 * (X0[:, k - 1] + self.X[:, k - 1])
        cur = body.environment.current
        if cur.any():  # the current in body axes
            Tt = np.swapaxes(rotation(psi), -1, -2)
            nu = nu.copy()
            nu[:, :2] -= Tt[:, :2, :2] @ cur
        eff["energy_J"] += float(np.abs(np.einsum("ij,ij->i", tau, nu)).sum()) * h
        eff["effort_N2s"] += float((u * u).sum()) * h

    def _poll(self) -> None:
        pose, vel = self.true_poses(), self.X[:, self.dof:].copy()
        for poll in self._polls:
            self._inbox.extend(poll(self.t, pose, vel, self.rng))


def build_dynamic_plant(scenario: Any, rng: np.random.Generator | None = None) -> DynamicPlant:
    """The :class:`DynamicPlant` a scenario with ``[dynamics]`` describes: force commands for
    the force laws, the robots' velocity loop for the velocity-level law.

    Parameters
    ----------
    scenario : Scenario or str or Path
        Validated scenario, bundled name or TOML path.
    rng : numpy.random.Generator, optional
        The sensors' generator; default ``numpy.random.default_rng(scenario.seed)``. The
        gusts draw from their own, seeded by ``[seed, 1]``.
    """
    from clusterspace.scenario.build import (
        as_scenario,
        make_body,
        make_cluster,
        make_robot,
        make_sensors,
        placed_poses,
    )
    from clusterspace.scenario.sections import FORCE_LAWS

    sc = as_scenario(scenario)
    if sc.dynamics is None:
        raise ValueError("dynamics: the scenario has no [dynamics] section; its robots are "
                         "kinematic (clusterspace.sim.build_plant)")
    cl = make_cluster(sc)
    rng = np.random.default_rng(sc.seed) if rng is None else rng
    e = sc.environment
    gusts = None
    if e is not None and e.gust_sigma > 0:
        gusts = GustProcess(e.gust_sigma, e.gust_time_s, np.random.default_rng([sc.seed, 1]))
    force = sc.controller.law in FORCE_LAWS
    return DynamicPlant(
        make_body(sc), placed_poses(sc, cl), make_sensors(sc), rng,
        mode="force" if force else "velocity",
        velocity_commands=None if force else tuple(make_robot(sc, cl.n).command_names),
        internal_step=sc.robots.internal_step,
        velocity_bandwidth=sc.dynamics.velocity_bandwidth,
        max_speed=sc.robots.max_speed, max_turn_rate=math.radians(sc.robots.max_turn_rate),
        gusts=gusts,
        faults=[(f.t, f.robot - 1, f.kind) for f in sc.faults],
    )
