"""The batched simulator: B runs of one scenario, seeds apart, advanced in one compiled loop.

:func:`~clusterspace.sim.runner.simulate_batch` gives, for each seed ``s``, the metrics that
:func:`~clusterspace.sim.simulate` ``(scenario, seed=s)`` gives (the reference path; tests
compare them run by run), at a fraction of the cost: the servo loop of
:class:`~clusterspace.loop.Session` over the :class:`~clusterspace.sim.SimulatedPlant` runs
as one numba kernel over the batch of runs and their ticks, with no Python between ticks.

One source for every model and law
----------------------------------
The kernel holds only the loop's sequencing (sense, estimate, KIN, law, adapter, command the
estimator, actuate, integrate with sensors sampled at the internal steps where they are due,
exactly as :class:`~clusterspace.loop.Session` and :class:`~clusterspace.sim.SimulatedPlant`
order them). Every model, sensor, estimator and law it calls is the compiled kernel the
per-run path calls: the sensors' sampling kernels (:mod:`clusterspace.models.sensors`), the
estimators' update, command and health kernels (:mod:`clusterspace.models.estimators`), the
cluster's compiled KIN (``Cluster._compile_forward``), the controller's compiled tick
(:func:`clusterspace.control.controller.compiled_tick`: law, J^-1, guard, limits), the
differential drive's adapter (:func:`clusterspace.models.robots.diff_drive_command_kernel`,
the twin of ``DifferentialDriveRobot.command`` tested against it) and the robot model's
step recursion (:mod:`clusterspace.models.rollout`). The fused estimator's full fault check
(rarely reached: the compiled health check decides every ordinary tick) is its own Python
method, called from the kernel on the run's state.

The same random numbers
-----------------------
Each run's ``numpy.random.Generator(PCG64(seed))`` is drawn here, in Python, in the order the
per-run path draws it: the sensors' receiver phases (``uniform``) and the noise of their
first samples, then a stream of standard normals that the kernel consumes sample by sample
in the plant's order. That is the whole of the per-run path's randomness for the supported
scenarios (no dropout, no correlated errors), so each run's trajectory and metrics equal
the per-run path's (bit for bit on the machines tested; to 1e-9 is what the tests ask).

Supported scenarios
-------------------
:func:`batch_support` says why a scenario is not supported (None when it is): differential-
drive robots on the vectorised plant; GPS and compass sensors without latency, dropout,
outages, correlated error or compass deviation (a constant bias is fine); no odometry; the
raw or the fused estimator; the plain cluster-space controller on its compiled tick (no
obstacles, avoidance, templates or shape policy); a square cluster (not a redundant one) with
a compiled KIN. Anything
else runs on the per-run path (:func:`clusterspace.sim.sweep.run_sweep` says which engine
it used). A run whose state leaves what the kernel handles (a fused estimator's history ring
full, the normal stream exhausted: neither happens in the bundled scenarios) is run again on
the per-run path, so the results never differ by engine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

# the parts' plain kernels, called by name in the batch loop (compiled: the compiled copies)
from clusterspace.models.estimators import (
    _fused_command_kernel,
    _fused_health,
    _fused_update_kernel,
    _raw_health,
    _raw_update_kernel,
)
from clusterspace.models.robots import diff_drive_command_kernel
from clusterspace.models.rollout import _diff_drive_kernel
from clusterspace.models.sensors import _compass_values, _due_robots, _gps_values
from clusterspace.scenario.build import as_scenario
from clusterspace.scenario.schema import Scenario

__all__ = ["BatchPlan", "batch_support"]

# hold reasons of a tick (what TickRecord.reason says, by code)
_OK, _NO_FRESH, _SINGULAR_ESTIMATE, _CTRL_NO_INPUT, _CTRL_SINGULAR = range(5)
_REASON_TEXT = ("", "no fresh input", "singular estimate", "controller: no input",
                "controller: singular")
_REASON_ARRAY = np.array(_REASON_TEXT, dtype=object)  # (texts of a whole batch by lookup)
# run status (kernel result per run): 0 done; else the run is redone on the per-run path
_DONE, _BAD_BATCH, _HISTORY_FULL, _NORMALS_EXHAUSTED = 0, 1, 2, 3
_STATUS_TEXT = ("", "a measurement batch named no robot", "fused history ring full",
                "random stream exhausted")
# estimator kinds
_RAW, _FUSED = 0, 1
#: History slots per robot for the fused estimator (the per-run path starts at 8 and
#: doubles; the values do not depend on the capacity, only when it runs short).
_HISTORY_SLOTS = 128


# ----------------------------------------------------------------------------- support
def batch_support(scenario: Scenario | str, session: Any = None) -> str | None:
    """None if the batched engine runs ``scenario``, else why not (one sentence).

    ``session``: the scenario's built :class:`~clusterspace.loop.Session` (built here if
    not given); the check is on its parts, so a scenario is supported exactly when every part
    it builds is one the kernel calls.
    """
    from clusterspace.control.controller import ClusterController, compiled_tick
    from clusterspace.models.estimators import FusedEstimator, RawEstimator
    from clusterspace.models.robots import DifferentialDriveRobot
    from clusterspace.models.sensors import GPS, Compass
    from clusterspace.sim.plant import SimulatedPlant

    sc = as_scenario(scenario)
    if _numba() is None:
        return "numba is not installed (or CLUSTERSPACE_JIT=0)"
    for section in ("obstacles", "avoidance", "templates", "shape_policy"):
        if getattr(sc, section, None):
            return f"{section}: not in the batched engine"
    if session is None:
        from clusterspace.sim.plant import build_session

        session = build_session(sc)
        try:
            return batch_support(sc, session)
        finally:
            session.close()
    plant, est, ctrl, cl = session.plant, session.estimator, session.controller, session.cluster
    if cl.redundant or cl.cluster_size != cl.size:
        # (the kernel's cluster vector is the robot vector's size: a square J^-1)
        return (f"cluster {cl.name}: redundant ({cl.cluster_size} cluster variables for "
                f"{cl.size} robot variables); the batched engine runs square clusters with a "
                "compiled KIN and J^-1 (e.g. triangle3, line2)")
    if type(plant) is not SimulatedPlant or not plant.vectorised:
        return "plant: only the vectorised simulated plant"
    if type(plant.robot) is not DifferentialDriveRobot:
        return f"robots.model: only differential_drive (got {type(plant.robot).__name__})"
    if getattr(session.adapter, "__func__", None) is not DifferentialDriveRobot.command:
        return "adapter: only the differential drive's own"
    for s in plant.sensors:
        name = type(s).__name__
        if type(s) not in (GPS, Compass):
            return f"sensors: only gps and compass (got {name.lower()})"
        if s.backend != "numba":
            return f"sensors.{name.lower()}: needs the compiled sampling kernels"
        if s.latency_s or s.dropout or s.outages:
            return f"sensors.{name.lower()}: latency, dropout and outages are not batched"
        if type(s) is GPS and s.correlated_sigma_m:
            return "sensors.gps: correlated error is not batched"
        if type(s) is Compass and s._deviates:
            return "sensors.compass: hard/soft iron and disturbances are not batched"
    if type(est) not in (RawEstimator, FusedEstimator) or est.backend != "numba":
        return f"estimator: only raw or fused on their compiled kernels (got {type(est).__name__})"
    if type(ctrl) is not ClusterController or ctrl._tick is None:
        return "controller: only the cluster-space controller on its compiled tick"
    if ctrl.cluster_terms or ctrl.robot_terms:
        return "controller: extra terms are not batched"
    if compiled_tick(cl) is not ctrl._tick:
        return "controller: its tick is not the cluster's compiled tick"
    if cl._conv is not None or not (cl._compiled_forward or cl._compile_forward()):
        return "cluster: needs a compiled KIN"
    return None


def _numba() -> Any:
    import os

    if os.environ.get("CLUSTERSPACE_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


# ----------------------------------------------------------------------------- the plan
@dataclass
class BatchPlan:
    """What every run of one scenario shares, built once (then :meth:`run` per seed batch).

    Attributes
    ----------
    scenario : Scenario
    cluster : Cluster
    n_ticks : int
    kernel : numba dispatcher
        The batch loop compiled for this cluster's kernels.
    """

    scenario: Scenario
    cluster: Any
    n_ticks: int
    kernel: Any
    args: dict[str, Any]
    sensors: list[Any]
    judge: Any
    normals: int

    @classmethod
    def build(cls, scenario: Scenario | str) -> BatchPlan:
        """The plan of ``scenario``; ``ValueError`` saying why when it is not supported."""
        from clusterspace.sim.plant import build_session

        sc = as_scenario(scenario)
        session = build_session(sc)
        try:
            why = batch_support(sc, session)
            if why is not None:
                raise ValueError(f"batched engine: {why}")
            return cls._from_session(sc, session)
        finally:
            session.close()

    @classmethod
    def _from_session(cls, sc: Scenario, session: Any) -> BatchPlan:
        from clusterspace.models.estimators import _COMPASS, _GPS, FusedEstimator
        from clusterspace.models.rollout import _kernel_args
        from clusterspace.models.sensors import GPS

        plant, cl, ctrl, est = session.plant, session.cluster, session.controller, session.estimator
        robot = plant.robot
        n, N, T = cl.n, cl.size, sc.n_ticks
        dt, t0 = session.dt, session.t0
        # the servo ticks' times and desired motion (the same floats as the session's)
        t_tick = np.array([t0 + k * dt for k in range(T)])
        C_des = np.empty((T, N))
        dC_des = np.empty((T, N))
        for k in range(T):
            C_des[k], dC_des[k] = session._evaluate(session.desired, float(t_tick[k]),
                                                    check_finite=False)
        # each servo period's internal steps (SimulatedPlant.advance): the poll times
        # t_start + k h, and the rollout's arguments (one rollout per step pattern, built for
        # the first h of its pattern, as the plant keeps it)
        t_adv = np.array([t0 + (k + 1) * dt for k in range(T)])
        steps = np.zeros(T, dtype=np.int64)
        h_poll = np.zeros(T)
        t_start = np.zeros(T)
        roll = np.zeros((T, 5))  # h, g, a_v, a_w of the rollout; 1 where it advances
        t_plant, key, args = t0, None, None
        for k in range(T):
            span = t_adv[k] - t_plant
            t_start[k] = t_plant
            if span <= 1e-12:
                continue  # (never at a fixed servo rate: the plant stays put)
            m = max(1, math.ceil(span / plant.internal_step - 1e-9))
            h = span / m
            if key != (round(h, 12), m):
                key = (round(h, 12), m)
                args = _kernel_args(robot, h, m)
            steps[k], h_poll[k] = m, h
            roll[k] = (args[0], args[2], args[3], args[4], 1.0)
            t_plant = float(t_adv[k])
        # sensors: kind code, period, noise sigma, constant compass offset
        sens = plant.sensors
        s_kind = np.array([_GPS if type(s) is GPS else _COMPASS for s in sens], dtype=np.int64)
        s_period = np.array([s.period for s in sens], dtype=float)
        s_sigma = np.array([s.sigma if type(s) is GPS else s.sigma_rad for s in sens])
        s_bias = np.array([0.0 if type(s) is GPS else s.bias_rad for s in sens])
        # every sample a sensor can take over the run (at most one per robot and period, and
        # one at t0), times its normals per sample
        normals = sum(n * (math.ceil(T * dt / s.period) + 2) * (2 if type(s) is GPS else 1)
                      for s in sens)
        fused = type(est) is FusedEstimator
        if fused:
            S0, F0, prm = est._S.copy(), est._F.copy(), est._prm.copy()
            est_t = np.array([est.heading_timeout, est.position_timeout,
                              est.max_position_sigma ** 2])
        else:
            S0, F0, prm = np.zeros((n, 1)), np.zeros((n, 1), dtype=bool), np.zeros(1)
            est_t = np.array([est.position_timeout, est.heading_timeout, 0.0])
        judge = est if fused else None
        args_ = dict(
            pose0=np.ascontiguousarray(plant.state.pose, dtype=float),
            t_tick=t_tick, t_adv=t_adv, t_start=t_start, h_poll=h_poll, steps=steps, roll=roll,
            v_max=float(robot.max_speed), w_max=float(robot.max_turn_rate),
            lookahead=float(session.adapter.__self__.lookahead),
            C_des=C_des, dC_des=dC_des,
            s_kind=s_kind, s_period=s_period, s_sigma=s_sigma, s_bias=s_bias,
            est_kind=_FUSED if fused else _RAW, est_t=est_t, S0=S0, F0=F0, prm=prm,
            law=ctrl.law, config=ctrl._config, layout=ctrl._layout,
            every=int(ctrl.jacobian_every), dt=float(dt),
            angles=np.array(cl._c_angles, dtype=np.int64),
        )
        kernel = _compiled_batch(cl, ctrl._tick)
        return cls(sc, cl, T, kernel, args_, list(sens), judge, int(normals))

    # ------------------------------------------------------------------ random streams
    def streams(self, seeds: list[int]) -> tuple[NDArray, NDArray]:
        """Each seed's receiver schedules ``(B, sensors, n)`` and normal stream ``(B, K)``,
        drawn from ``default_rng(seed)`` in the per-run path's order (module docstring)."""
        n = self.cluster.n
        B, ns = len(seeds), len(self.sensors)
        t0 = float(self.args["t_tick"][0])
        nxt0 = np.empty((B, ns, n))
        widths = [2 if k == 0 else 1 for k in self.args["s_kind"]]
        first = sum(n * w for w in widths)
        Z = np.empty((B, self.normals + first))
        for b, seed in enumerate(seeds):
            rng = np.random.default_rng(int(seed))
            parts = []
            for j, s in enumerate(self.sensors):
                # _Sampled.poll_batch's first call: a random phase per receiver (staggered)
                phase = rng.uniform(0.0, s.period, n) if s.stagger else np.zeros(n)
                nxt0[b, j] = t0 + phase
                m0 = int(np.count_nonzero(nxt0[b, j] <= t0 + 1e-9))  # sampled at t0
                if m0 and self.args["s_sigma"][j] > 0:
                    parts.append(rng.standard_normal(m0 * widths[j]))
            k0 = sum(p.size for p in parts)
            Z[b, :k0] = np.concatenate(parts) if parts else ()
            Z[b, k0:] = rng.standard_normal(Z.shape[1] - k0)
        return nxt0, Z

    # ------------------------------------------------------------------ runs
    def run(self, seeds: list[int]) -> dict[str, Any]:
        """Run the batch of ``seeds``; the recordings' arrays, shape ``(B, ticks, ...)``, and
        each run's ``status`` (0: done; else why it must be redone on the per-run path)."""
        seeds = _check_seeds(seeds)
        return self._call(*self.streams(seeds))

    def load(self) -> None:
        """Load the batch loop's machine code (from numba's cache, or compiled) by running it
        on no runs: what a process that forks workers does once, so that none of them loads
        it again."""
        n, ns = self.cluster.n, len(self.sensors)
        self._call(np.empty((0, ns, n)), np.empty((0, self.normals)))

    def _call(self, nxt0: NDArray, Z: NDArray) -> dict[str, Any]:
        a = self.args
        B, T, N, n = len(nxt0), self.n_ticks, self.cluster.size, self.cluster.n
        out = dict(
            R_true=np.full((B, T, N), np.nan), R_hat=np.full((B, T, N), np.nan),
            C_hat=np.full((B, T, N), np.nan), dR=np.zeros((B, T, N)),
            commands=np.zeros((B, T, n, 2)), condition=np.full((B, T), np.nan),
            reason=np.zeros((B, T), dtype=np.int64), saturated=np.zeros((B, T), dtype=np.bool_),
            status=np.zeros(B, dtype=np.int64),
        )
        _JUDGE[0] = self.judge
        c0 = time.perf_counter()
        self.kernel(
            nxt0, Z, a["pose0"], a["t_tick"], a["t_adv"], a["t_start"], a["h_poll"], a["steps"],
            a["roll"], a["v_max"], a["w_max"], a["lookahead"], a["C_des"], a["dC_des"],
            a["s_kind"], a["s_period"], a["s_sigma"], a["s_bias"],
            a["est_kind"], a["est_t"], a["S0"], a["F0"], a["prm"], _HISTORY_SLOTS,
            a["law"], a["config"], a["layout"], a["every"], a["dt"], a["angles"],
            out["R_true"], out["R_hat"], out["C_hat"], out["dR"], out["commands"],
            out["condition"], out["reason"], out["saturated"], out["status"])
        out["wall_s"] = time.perf_counter() - c0
        return out

    def true_cluster(self, out: dict[str, Any]) -> NDArray:
        """KIN of the batch's true poses, ``(B, ticks, N)``: what each run's
        :class:`~clusterspace.loop.Recording` holds as ``C_true`` (NaN for a run whose
        ``status`` says it must be redone); kept in ``out`` once computed."""
        if "C_true" not in out:
            from clusterspace.loop.record import _true_cluster

            R = out["R_true"]
            B, T = R.shape[:2]
            done = np.flatnonzero(out["status"] == _DONE)
            # one call over all the finished runs' ticks (row by row the same numbers as one
            # run's call); no copies when every run finished
            every = done.size == B
            c = _true_cluster((R if every else R[done]).reshape(done.size * T, R.shape[2]),
                              self.cluster).reshape(done.size, T, -1)
            if not every:
                C = np.full((B, T, c.shape[2]), np.nan)
                C[done] = c
                c = C
            out["C_true"] = c
        return out["C_true"]

    def compute_time(self, out: dict[str, Any]) -> NDArray:
        """The compute time of a tick, ``(ticks,)``, shared by the batch's runs: the batch's
        wall time shared over its runs' ticks."""
        if "compute_time" not in out:
            B, T = out["R_true"].shape[:2]
            out["compute_time"] = np.full(T, out["wall_s"] / max(1, B * T))
        return out["compute_time"]

    def recording(self, out: dict[str, Any], b: int) -> Any:
        """Run ``b`` of the batch as a :class:`~clusterspace.loop.Recording` (None when its
        ``status`` says it must be redone on the per-run path)."""
        from clusterspace.loop.record import Recording

        if out["status"][b] != _DONE:
            return None
        return Recording(
            t=self.args["t_tick"], R_true=out["R_true"][b], R_hat=out["R_hat"][b],
            C_true=self.true_cluster(out)[b], C_hat=out["C_hat"][b],
            C_des=self.args["C_des"], dC_des=self.args["dC_des"], dR_cmd=out["dR"][b],
            commands=out["commands"][b], condition=out["condition"][b],
            held=out["reason"][b] != _OK, reasons=_REASON_ARRAY[out["reason"][b]].tolist(),
            compute_time=self.compute_time(out), saturated=out["saturated"][b])

    def recordings(self, out: dict[str, Any]) -> list[Any]:
        """The batch's runs as :class:`~clusterspace.loop.Recording` s (None for a run whose
        ``status`` says it must be redone on the per-run path)."""
        return [self.recording(out, b) for b in range(len(out["status"]))]

    def metrics(self, out: dict[str, Any], window: tuple[float, float],
                stepped: bool, settle_band: dict[str, float]) -> list[dict[str, Any] | None]:
        """:func:`~clusterspace.results.metrics.compute_metrics` of every finished run of
        the batch at once (:func:`~clusterspace.results.metrics.batch_metrics`; None for a
        run to redo), with the scoring window and settle bands given."""
        from clusterspace.results.metrics import batch_metrics

        done = np.flatnonzero(out["status"] == _DONE)
        res: list[dict[str, Any] | None] = [None] * len(out["status"])
        if not done.size:
            return res
        rows = slice(None) if done.size == len(res) else done  # (all: views, no copies)
        got = batch_metrics(
            self.args["t_tick"], self.true_cluster(out)[rows], out["C_hat"][rows],
            self.args["C_des"], out["dR"][rows], out["reason"][rows] != _OK,
            self.compute_time(out), self.cluster, self.scenario.controlled, window,
            stepped=stepped, settle_band=settle_band)
        for b, m in zip(done.tolist(), got, strict=True):
            res[b] = m
        return res


def _check_seeds(seeds: Any) -> list[int]:
    """``seeds`` as a list of ints, each a valid ``default_rng`` seed; else ``ValueError``."""
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int | np.integer)
           or not 0 <= s < 2**32]
    if bad:
        raise ValueError(f"seeds: expected integers in 0 .. 2**32 - 1, got {bad[0]!r}")
    return [int(s) for s in seeds]


# ----------------------------------------------------------------------------- the kernel
#: The fused estimator that judges a run's state when the compiled health check fails
#: (:func:`_fused_fit`); set by :meth:`BatchPlan.run` (one plan runs at a time per process).
_JUDGE: list[Any] = [None]


def _fused_fit(S: NDArray, F: NDArray, t: float) -> bool:
    """Whether ``FusedEstimator.fault(t)`` is None on the packed state ``S``, ``F`` of one
    run (the estimator's own method, on that run's rows)."""
    est = _JUDGE[0]
    est._bind_state(S, F)
    est._seen_all = False
    return est.fault(t) is None


def _batch_loop(nxt0, Z, pose0, t_tick, t_adv, t_start, h_poll, steps, roll, v_max, w_max,
                lookahead, C_des, dC_des, s_kind, s_period, s_sigma, s_bias,
                est_kind, est_t, S0, F0, prm, slots, law, config, layout, every, dt, angles,
                o_R_true, o_R_hat, o_C_hat, o_dR, o_cmd, o_cond, o_reason, o_sat, o_status):
    """Every run of the batch, tick by tick: Session.step over SimulatedPlant (module
    docstring), the parts being the compiled kernels named in the module globals."""
    B = nxt0.shape[0]
    ns = nxt0.shape[1]
    n = pose0.shape[0]
    N = 3 * n
    T = t_tick.shape[0]
    K = Z.shape[1]
    max_rows = 4 * ns * (int(np.max(steps)) + 2)
    mmax = 0
    for j in range(ns):
        mmax = max(mmax, n * (2 if s_kind[j] == 0 else 1))
    for b in range(B):
        pose = pose0.copy()
        vel = np.zeros((n, 3))
        nxt = nxt0[b].copy()
        nxt_min = np.empty(ns)
        due = np.empty(ns)
        for j in range(ns):
            nxt_min[j] = -math.inf  # first poll: the schedule starts there
        zc = 0
        head = np.zeros((max_rows, 3))
        body = np.zeros(max_rows * (n + mmax))
        nb = 0
        nbody = 0
        idx = np.empty(n, dtype=np.intp)
        zg = np.empty((n, 2))
        zc1 = np.empty(n)
        vals = np.empty((n, 2))
        cvals = np.empty((n, 1))
        offset = np.empty(n)
        # estimators' state
        R = np.full((n, 3), np.nan)
        tp = np.full((n, 2), -math.inf)
        S = S0.copy()
        F = F0.copy()
        H = np.zeros((slots, n, 4))  # slot-major, as FusedEstimator._H
        Rhat = np.empty(N)
        # controller state (ControllerState)
        tick_c = 0
        integral = np.zeros(N)
        e_prev = np.zeros(N)
        de_prev = np.zeros(N)
        has_prev = False
        Ji = np.zeros((N, N))
        have_Ji = False
        kappa_held = math.inf
        no_matrix = np.zeros((N, N))
        zeros_N = np.zeros(N)
        outbuf = np.empty((N + 5, N))
        Chat = np.empty(N)
        cmd = np.zeros((n, 2))
        V = np.zeros((n, 3))
        status = 0
        t_cur = t_tick[0]
        rout = np.empty((2, 1, n, 3))
        m_steps = 0
        # the plant's first poll, at t0, of every sensor (at rest)
        for k in range(-1, T):
            if k >= 0:
                # ---------------------------------------------------------- Session.step
                t = t_tick[k]
                for i in range(N):
                    o_R_true[b, k, i] = pose[i // 3, i % 3]
                if est_kind == 0:
                    if _raw_update_kernel(R, tp, head[:nb], body[:nbody]):
                        status = 1
                        break
                    for i in range(n):
                        Rhat[3 * i] = R[i, 0]
                        Rhat[3 * i + 1] = R[i, 1]
                        Rhat[3 * i + 2] = R[i, 2]
                    ready = True
                    for i in range(n):
                        if tp[i, 0] == -math.inf or tp[i, 1] == -math.inf:
                            ready = False
                    fit = _raw_health(tp, t, est_t[0], est_t[1])
                else:
                    st = _fused_update_kernel(S, F, H, head[:nb], body[:nbody], t, prm, Rhat)
                    if st:
                        status = 2 if st == 1 else 1
                        break
                    ready = True
                    for i in range(n):
                        if not (F[i, 0] and F[i, 1]):  # _HAS_X, _HAS_YAW
                            ready = False
                    fit = _fused_health(S, F, t, est_t[0], est_t[1], est_t[2])
                    if not fit:
                        with numba.objmode(fit="boolean"):  # noqa: F821 (module global)
                            fit = _fused_fit(S, F, t)
                nb = 0
                nbody = 0
                reason = 0
                cond = math.nan
                sat = False
                if ready:
                    for i in range(N):
                        o_R_hat[b, k, i] = Rhat[i]
                if fit and ready:
                    if forward_into(Rhat, Chat, angles):  # noqa: F821 (the cluster's KIN)
                        for i in range(N):
                            o_C_hat[b, k, i] = Chat[i]
                    else:
                        reason = 2
                else:
                    reason = 1
                for i in range(n):
                    cmd[i, 0] = 0.0
                    cmd[i, 1] = 0.0
                if reason == 0:
                    tick_c += 1
                    evaluate = (not have_Ji) or (tick_c - 1) % every == 0
                    rc, kappa, _scale, saturated, _guard = control_tick(  # noqa: F821
                        law, config, Chat, C_des[k], dC_des[k],
                        e_prev if has_prev else zeros_N, de_prev, integral, has_prev, dt,
                        no_matrix if evaluate else Ji, kappa_held, evaluate, layout, outbuf)
                    if rc == 1:  # NO_INPUT: ClusterController._no_input
                        reason = 3
                        cond = math.inf
                    else:
                        if evaluate:
                            have_Ji = kappa < math.inf
                            if have_Ji and every > 1:  # (held for the next ticks)
                                Ji[:, :] = outbuf[5:]
                        kappa_held = kappa
                        e_prev[:] = outbuf[2]
                        de_prev[:] = outbuf[3]
                        integral[:] = outbuf[4]
                        has_prev = True
                        cond = kappa
                        sat = saturated
                        if rc == 2:  # SINGULAR
                            reason = 4
                        else:
                            for i in range(N):
                                o_dR[b, k, i] = outbuf[0, i]
                            diff_drive_command_kernel(Rhat.reshape((n, 3)), outbuf[0],
                                                      lookahead, cmd)
                if reason != 0:  # zero commands; the controller restarts from rest
                    tick_c = 0
                    integral[:] = 0.0
                    de_prev[:] = 0.0
                    has_prev = False
                    have_Ji = False
                    kappa_held = math.inf
                o_reason[b, k] = reason
                o_cond[b, k] = cond
                o_sat[b, k] = sat
                for i in range(n):
                    o_cmd[b, k, i, 0] = cmd[i, 0]
                    o_cmd[b, k, i, 1] = cmd[i, 1]
                if est_kind == 1:  # a commanded estimator hears the commands
                    for i in range(n):
                        V[i, 0] = cmd[i, 0]
                        V[i, 1] = 0.0
                        V[i, 2] = cmd[i, 1]
                    _fused_command_kernel(S, F, t, V, prm)
                # ---------------------------------------------------- SimulatedPlant.advance
                m_steps = steps[k]
                if m_steps == 0:
                    continue
                if rout.shape[1] != m_steps:  # (a fixed servo rate: made once a run)
                    rout = np.empty((2, m_steps, n, 3))
                _diff_drive_kernel(pose, vel, cmd, rout, roll[k, 0], m_steps, roll[k, 1],
                                   roll[k, 2], roll[k, 3], v_max, w_max)
                first, last, h, ts = 1, m_steps, h_poll[k], t_start[k]
            else:
                first, last, h, ts = 0, 0, 0.0, t_cur
            for q in range(first, last + 1):
                tq = ts + q * h
                if k >= 0:
                    polled = False  # (most internal steps poll no sensor)
                    for j in range(ns):
                        polled = polled or tq + 1e-9 >= due[j]
                    if not polled:
                        continue
                    P = rout[0, q - 1]
                else:
                    P = pose
                for j in range(ns):
                    if k >= 0 and not tq + 1e-9 >= due[j]:
                        continue
                    # _Sampled.poll_batch at tq
                    dq = tq + 1e-9
                    if nxt_min[j] <= dq:
                        m, nxt_min[j] = _due_robots(nxt[j], dq, s_period[j], idx)
                        if m:
                            w = 2 if s_kind[j] == 0 else 1
                            if s_sigma[j] > 0:
                                if zc + m * w > K:
                                    status = 3
                                    break
                                for r in range(m):
                                    if w == 2:
                                        zg[r, 0] = Z[b, zc + 2 * r]
                                        zg[r, 1] = Z[b, zc + 2 * r + 1]
                                    else:
                                        zc1[r] = Z[b, zc + r]
                                zc += m * w
                            if s_kind[j] == 0:
                                _gps_values(P, idx[:m], s_sigma[j], zg[:m], vals[:m])
                            else:
                                for r in range(m):
                                    offset[r] = s_bias[j]
                                _compass_values(P, idx[:m], s_sigma[j], offset[:m], zc1[:m],
                                                cvals[:m])
                            # the batch, packed as the estimators take it (estimators._packed)
                            head[nb, 0] = s_kind[j]
                            head[nb, 1] = tq
                            head[nb, 2] = m
                            nb += 1
                            for r in range(m):
                                body[nbody + r] = idx[r]
                            nbody += m
                            for r in range(m):
                                if w == 2:
                                    body[nbody] = vals[r, 0]
                                    body[nbody + 1] = vals[r, 1]
                                else:
                                    body[nbody] = cvals[r, 0]
                                nbody += w
                    due[j] = nxt_min[j]  # next_event (no latency: nothing in flight)
                if status:
                    break
            if status:
                break
            if k >= 0:
                pose[:, :] = rout[0, m_steps - 1]
                vel[:, :] = rout[1, m_steps - 1]
        o_status[b] = status


_BATCH_KERNELS: dict[Any, Any] = {}


def _compiled_batch(cluster: Any, tick: Any) -> Any:
    """:func:`_batch_loop` compiled with the parts' compiled kernels for ``cluster``."""
    import os

    import numba

    from clusterspace.base import wrap_angle_float
    from clusterspace.kinematics.cluster import code_digest, jit_kernel
    from clusterspace.models import estimators, sensors
    from clusterspace.models.rollout import compiled_family, compiled_kernel

    key = code_digest(cluster._forward1)
    if key in _BATCH_KERNELS:
        return _BATCH_KERNELS[key]
    sens = compiled_family("sensors", sensors._SENSOR_KERNELS)
    raw = compiled_family("raw_estimator", estimators._RAW_KERNELS)
    fused = compiled_family("fused_estimator", estimators._FUSED_KERNELS)
    replace = {
        "numba": numba,
        "forward_into": cluster._compiled_forward or cluster._compile_forward(),
        "control_tick": tick,
        "_diff_drive_kernel": compiled_kernel("diff_drive"),
        "diff_drive_command_kernel": jit_kernel(diff_drive_command_kernel, error_model="numpy"),
        "_due_robots": sens["_due_robots"],
        "_gps_values": sens["_gps_values"],
        "_compass_values": sens["_compass_values"],
        "_raw_update_kernel": raw["_raw_update_kernel"],
        "_raw_health": raw["_raw_health"],
        "_fused_update_kernel": fused["_fused_update_kernel"],
        "_fused_command_kernel": fused["_fused_command_kernel"],
        "_fused_health": fused["_fused_health"],
        "wrap_angle_float": wrap_angle_float,
    }
    cache = os.path.isfile(cluster._forward1.__code__.co_filename)
    kernel = jit_kernel(_batch_loop, replace=replace, variant=key, error_model="numpy",
                        cache=cache)
    _BATCH_KERNELS[key] = kernel
    return kernel
