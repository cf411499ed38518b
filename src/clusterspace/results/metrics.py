"""``metrics.json``: how well a run held its desired cluster motion.

For every controlled cluster variable (named in a gain dict), in SI units (m^2, rad^2), over
the scenario's scoring window:

``mse_true``
    mean of ``(C_true - C_des)^2``: what the robots really did (simulation only);
``mse_estimated``
    mean of ``(C_hat - C_des)^2``: what the controller saw. The paper's published "mean square
    errors" are of this kind (its only measurement was the sensed state: docs/design.md §4).

``final_error``
    signed ``C_true - C_des`` at the last tick whose true state is known (SI, the variable's
    ``unit``; positive: the variable ended above its setpoint): where the run left the
    cluster. ``null`` without a true state (a run on real robots).

Angle errors are wrapped to (-pi, pi] before squaring. Variables with a step change in a
regulation scenario also get

``settling_time``
    seconds from the (last) step until the true error enters the settle band and stays inside
    it to the end of that segment; ``null`` if it never does;
``steady_state_error``
    signed mean of ``C_true - C_des`` (SI) over the last quarter of that segment
    (positive: the variable rests above its setpoint); ``steady_state_error_estimated`` the
    same for ``C_hat``.

Run-wide: ``max_robot_speed_commanded`` (largest world-frame speed ``hypot(xdot, ydot)`` of any
robot command, m/s; 3-D clusters: the norm of ``(xdot, ydot, zdot)``), ``compute_time``
(per-tick wall time of estimate, KIN, law, J^-1, limits and adapters: ``median`` and ``p99``
in s), ``held_ticks``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clusterspace.base import wrap_angle
from clusterspace.loop.record import Recording

__all__ = ["batch_metrics", "compute_metrics", "step_changes"]


def _err(a: np.ndarray, b: np.ndarray, is_angle: bool) -> np.ndarray:
    e = a - b
    return np.asarray(wrap_angle(e)) if is_angle else e


def step_changes(C_des: np.ndarray, t: np.ndarray, j: int, is_angle: bool) -> list[int]:
    """Tick indices where the desired value of variable ``j`` jumps (regulation steps)."""
    d = np.abs(_err(C_des[1:, j], C_des[:-1, j], is_angle))
    return [int(i) + 1 for i in np.flatnonzero(d > 1e-9)]


def _final(e: np.ndarray) -> list[float | None]:
    """The last finite value of each row of error series ``(runs, ticks)`` (the end of each
    run), or None."""
    if not e.shape[1]:
        return [None] * len(e)
    ok = np.isfinite(e)
    last = e.shape[1] - 1 - np.argmax(ok[:, ::-1], axis=1)
    have = ok.any(axis=1)
    vals = e[np.arange(len(e)), last].tolist()
    return [v if h else None for v, h in zip(vals, have.tolist(), strict=True)]


def _mse(e: np.ndarray) -> list[float | None]:
    """The mean of the squares of each row's finite values of ``e`` ``(runs, ticks)``, or
    None for a row without one.

    Each row is summed as one contiguous row of its finite values (those of a row with a gap
    packed to its front, in order, and rows of one count reduced together): the numbers of a
    row do not depend on the other rows of the batch, a run's metrics being the same alone or
    in a sweep."""
    B, W = e.shape
    ok = np.isfinite(e)
    count = ok.sum(axis=1)
    out = np.full(B, np.nan)
    if W and count.min() == W:  # (every value finite: the usual case, no packing)
        out = np.mean(np.ascontiguousarray(e) ** 2, axis=1)
    else:
        packed = np.take_along_axis(e, np.argsort(~ok, axis=1, kind="stable"), axis=1)
        for k in np.unique(count[count > 0]).tolist():
            rows = count == k
            out[rows] = np.mean(np.ascontiguousarray(packed[rows, :k]) ** 2, axis=1)
    return [v if k else None for v, k in zip(out.tolist(), count.tolist(), strict=True)]


def compute_metrics(
    rec: Recording,
    cluster: Any,
    controlled: tuple[str, ...],
    window: tuple[float, float],
    *,
    stepped: bool = False,
    settle_band: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Compute the metrics dict written to ``metrics.json``.

    Parameters
    ----------
    rec : Recording
        The run.
    cluster : Cluster
        Its cluster definition (names, units).
    controlled : tuple of str
        Controlled variables.
    window : (float, float)
        Scoring window ``[start, end]``, s.
    stepped : bool
        True for regulation scenarios: variables whose setpoint jumps get settling metrics.
    settle_band : dict, optional
        Settle band per variable in SI (m or rad); default 5% of the step, at least 0.05 m or
        2 deg.
    """
    return batch_metrics(rec.t, rec.C_true[None], rec.C_hat[None], rec.C_des, rec.dR_cmd[None],
                         rec.held[None], rec.compute_time, cluster, controlled, window,
                         stepped=stepped, settle_band=settle_band)[0]


def batch_metrics(
    t: np.ndarray,
    C_true: np.ndarray,
    C_hat: np.ndarray,
    C_des: np.ndarray,
    dR_cmd: np.ndarray,
    held: np.ndarray,
    compute_time: np.ndarray,
    cluster: Any,
    controlled: tuple[str, ...],
    window: tuple[float, float],
    *,
    stepped: bool = False,
    settle_band: dict[str, float] | None = None,
) -> list[dict[str, Any]]:
    """:func:`compute_metrics` of a batch of runs of one scenario at once: one metrics dict
    per run, each equal to the run's own :func:`compute_metrics` (the batch of one that
    function is), in numpy operations over the whole batch.

    Parameters
    ----------
    t : ndarray, shape (ticks,)
        The ticks' times, shared by the runs.
    C_true, C_hat : ndarray, shape (runs, ticks, cluster variables)
        True and estimated cluster states.
    C_des : ndarray, shape (ticks, cluster variables)
        The desired cluster state, shared by the runs.
    dR_cmd : ndarray, shape (runs, ticks, robot variables)
        Commanded robot velocities.
    held : ndarray of bool, shape (runs, ticks)
    compute_time : ndarray, shape (ticks,) or (runs, ticks)
        Per-tick compute time, s (shared by the runs, or each run's own).
    cluster, controlled, window, stepped, settle_band
        As :func:`compute_metrics`.

    Returns
    -------
    list of dict
        The runs' metrics, in batch order.
    """
    settle_band = settle_band or {}
    B = len(C_true)
    in_win: slice | np.ndarray = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    ticks = np.flatnonzero(in_win)
    if ticks.size and ticks[-1] - ticks[0] + 1 == ticks.size:  # (as a slice: no copies)
        in_win = slice(int(ticks[0]), int(ticks[-1]) + 1)
    outs: list[dict[str, Any]] = [{"variables": {}} for _ in range(B)]
    for name in controlled:
        j = cluster.index(name)
        ang = bool(cluster.angle_mask[j])
        e_true = _err(C_true[:, :, j], C_des[:, j], ang)
        cols: dict[str, list[Any]] = {
            "mse_true": _mse(e_true[:, in_win]),
            "mse_estimated": _mse(_err(C_hat[:, in_win, j], C_des[in_win, j], ang)),
            "final_error": _final(e_true),
        }
        steps = step_changes(C_des, t, j, ang) if stepped else []
        extra: dict[str, Any] = {}
        if steps:
            k0 = steps[-1]
            size = abs(float(_err(C_des[k0, j], C_des[k0 - 1, j], ang)))
            band = settle_band.get(name, max(0.05 * size, math.radians(2.0) if ang else 0.05))
            et = e_true[:, k0:]
            L = et.shape[1]
            outside = ~(np.abs(et) <= band)
            last = L - 1 - np.argmax(outside[:, ::-1], axis=1)  # (the last tick outside)
            settle: list[float | None] = []
            for any_out, k in zip(outside.any(axis=1).tolist(), last.tolist(), strict=True):
                if not any_out:
                    settle.append(0.0)
                elif k == L - 1:
                    settle.append(None)
                else:
                    settle.append(float(t[k0 + k + 1] - t[k0]))
            q = max(1, L // 4)
            extra = dict(step_time=float(t[k0]), settle_band=band)
            cols["settling_time"] = settle
            cols["steady_state_error"] = np.nanmean(et[:, -q:], axis=1).tolist()
            e_hat = _err(C_hat[:, k0:, j], C_des[k0:, j], ang)
            cols["steady_state_error_estimated"] = np.nanmean(e_hat[:, -q:], axis=1).tolist()
        unit = "rad" if ang else "m"
        order = ("mse_true", "mse_estimated", "final_error", "step_time", "settle_band",
                 "settling_time", "steady_state_error", "steady_state_error_estimated")
        for b, out in enumerate(outs):
            v: dict[str, Any] = {"unit": unit}
            for key in order:
                if key in cols:
                    v[key] = cols[key][b]
                elif key in extra:
                    v[key] = extra[key]
            out["variables"][name] = v
    n = cluster.n
    if cluster.p == 2:
        speeds = np.hypot(dR_cmd[:, :, 0::3][:, :, :n], dR_cmd[:, :, 1::3][:, :, :n])
    else:  # 3-D robots: the norm of (xdot, ydot, zdot), the first three of each block
        blocks = dR_cmd.reshape(B, dR_cmd.shape[1], n, cluster.m)
        speeds = np.linalg.norm(blocks[:, :, :, :3], axis=3)
    fastest = (np.nanmax(speeds.reshape(B, -1), axis=1).tolist() if speeds[0].size
               else [0.0] * B)
    held_ticks = held.sum(axis=1).tolist()
    cts = [compute_time] * B if compute_time.ndim == 1 else list(compute_time)
    times: dict[int, dict[str, Any]] = {}
    for b, out in enumerate(outs):
        key = id(cts[b])  # (a compute time shared by the runs: its statistics once)
        if key not in times:
            ct = cts[b][np.isfinite(cts[b])]
            times[key] = {"median": float(np.median(ct)) if ct.size else None,
                          "p99": float(np.percentile(ct, 99)) if ct.size else None,
                          "unit": "s"}
        out.update(
            scoring_window=[float(window[0]), float(window[1])],
            ticks=len(t),
            held_ticks=int(held_ticks[b]),
            max_robot_speed_commanded=float(fastest[b]),
            compute_time=dict(times[key]),
        )
    return outs


def membership_metrics(rec: Recording, cluster: Any, membership: Any,
                       controlled: tuple[str, ...], window: tuple[float, float]
                       ) -> dict[str, Any]:
    """Robots leaving and joining (:class:`clusterspace.loop.membership.Membership`): the
    members at the end (1-based), every change, and ``max_abs_error_true``: the largest
    ``|C_true - C_des|`` (m or rad, angles wrapped) over the scoring window of each controlled
    variable the members' cluster has at the end (the README's convergence figure)."""
    out = membership.report()
    t = rec.t
    in_win = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    worst: dict[str, float | None] = {}
    for name in controlled:
        if name not in membership.cluster.cluster_vars:
            continue
        j = cluster.index(name)
        e = np.abs(_err(rec.C_true[in_win, j], rec.C_des[in_win, j],
                        bool(cluster.angle_mask[j])))
        e = e[np.isfinite(e)]
        worst[name] = float(e.max()) if e.size else None
    out["max_abs_error_true"] = worst
    return out


def safety_metrics(rec: Any, sc: Any) -> dict[str, Any]:
    """Smallest robot-robot distance and obstacle clearance over a run (true poses)."""
    from clusterspace.control.avoidance import clearances
    from clusterspace.scenario.build import make_obstacles

    obstacles = make_obstacles(sc)
    radius = sc.avoidance.robot_radius if sc.avoidance is not None else 0.0
    dmin, hmin, t_d, t_h = math.inf, math.inf, None, None
    for t, R in zip(rec.t, rec.R_true, strict=True):
        if not np.isfinite(R).all():
            continue
        d, h = clearances(R, obstacles, radius)
        if d < dmin:
            dmin, t_d = d, float(t)
        if h < hmin:
            hmin, t_h = h, float(t)
    out: dict[str, Any] = {
        "min_robot_distance_m": dmin, "at_s": t_d,
        "min_distance_required_m": sc.avoidance.min_distance if sc.avoidance else None,
        "min_obstacle_clearance_m": hmin if obstacles else None,
        "clearance_at_s": t_h if obstacles else None,
        "robot_radius_m": radius,
    }
    if sc.templates is not None:
        dR = np.asarray(rec.dR_cmd, dtype=float)
        dt = 1.0 / sc.servo_rate_hz
        acc = np.zeros(len(dR))
        if len(dR) > 1:
            d = np.diff(dR, axis=0).reshape(len(dR) - 1, -1, 3)[:, :, :2]
            acc[1:] = np.hypot(d[..., 0], d[..., 1]).max(axis=1) / dt
        out["max_command_accel_mps2"] = float(acc.max()) if len(acc) else 0.0
        out["accel_limit_mps2"] = sc.templates.accel_limit
        out["switches"] = [{"t": s.at, "to": s.name} for s in sc.templates.switch]
    return out


def field_metrics(rec: Any, sc: Any, *, near_m: float = 2.0) -> dict[str, Any]:
    """How a run in a scalar field went, scored on the robots' true centroid (the centre of
    the sampling array): its distance to the field's peak (plumes) at the end, at its
    closest and when it first came within ``near_m``; for a contour run the relative error
    ``|f(c) - level| / |level|`` over the scoring window (mean and max); in a ridge field the
    distance from the crest line over the scoring window (mean and max)."""
    from clusterspace.scenario.navigation import field_landmarks

    marks = field_landmarks(sc)
    field = marks["field"]
    t = np.asarray(rec.t, dtype=float)
    R = np.asarray(rec.R_true, dtype=float)
    ok = np.isfinite(R).all(axis=1)
    t, R = t[ok], R[ok]
    if not len(t):
        return {}
    m = 3
    c = R.reshape(len(R), -1, m)[:, :, :2].mean(axis=1)
    values = field.value(c)
    out: dict[str, Any] = {"value_final": float(values[-1]),
                           "centroid_final_m": c[-1].round(6).tolist()}
    if "peak" in marks:
        dist = np.hypot(*(c - marks["peak"]).T)
        near = np.flatnonzero(dist <= near_m)
        out.update({
            "peak_m": marks["peak"].round(6).tolist(),
            "peak_distance_final_m": float(dist[-1]),
            "peak_distance_min_m": float(dist.min()),
            f"within_{near_m:g}m_at_s": float(t[near[0]]) if len(near) else None,
        })
    if hasattr(field, "coordinates"):  # a ridge: how far off its crest line
        end = sc.scoring.end if sc.scoring.end is not None else math.inf
        w = (t >= sc.scoring.start) & (t <= end)
        offset = np.abs(field.coordinates(c)[1][w])
        out.update({"crest_offset_mean_m": float(offset.mean()) if offset.size else None,
                    "crest_offset_max_m": float(offset.max()) if offset.size else None})
    if "level" in marks:
        level = marks["level"]
        end = sc.scoring.end if sc.scoring.end is not None else math.inf
        w = (t >= sc.scoring.start) & (t <= end)
        err = np.abs(values[w] - level) / max(abs(level), 1e-12)
        out.update({"level": level,
                    "level_error_mean": float(err.mean()) if err.size else None,
                    "level_error_max": float(err.max()) if err.size else None})
    return out
