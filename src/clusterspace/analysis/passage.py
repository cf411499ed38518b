"""Drive a triangle through ``triangle3``'s singular configuration with two parameterizations.

The bundled experiment ``triangle-through-singularity`` (``passages/*.toml`` beside this
module) moves three holonomic robots through the configuration where ``triangle3`` is singular:
robots 2 and 3 keep a base of length ``base_m``, robot 1 starts ``height_m`` to one side of the
base's midpoint and crosses to the same distance on the other side, through the midpoint (the
robots in a line with robot 1 at the centroid: ``p = q``, ``beta = pi``), while the whole
cluster translates east. The desired motion is given once, in robot space, and re-expressed in
each parameterization (``C_des = KIN(R_des)``, ``dC_des = J(R_des) dR_des``; no feed-forward
where J is undefined), so both controllers are asked for exactly the same robot motion. Each
runs the project's :class:`~clusterspace.control.ClusterController` (the same P gain on every
variable, feed-forward, the exact inverse with its guard, the same robot speed limit) on ideal
holonomic robots (the command integrated exactly) with the same seeded sensor noise.

Measured per run (:func:`passage_table`): robot-space tracking error (the largest robot's
distance from its desired position: max and RMS over the run, and its max inside the crossing
window), the peak commanded robot speed and turn rate, the peak condition number the
controller saw (at its estimate) and along the desired path, and the ticks on which the guard
cut or zeroed the command.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clusterspace.base import SingularConfigurationError
from clusterspace.kinematics.cluster import Cluster

__all__ = ["PASSAGES", "PassageSettings", "load_passage", "passage_table", "run_passage",
           "write_passage"]

_DIR = Path(__file__).with_name("passages")
#: Bundled passage experiments, by name.
PASSAGES: tuple[str, ...] = tuple(sorted(p.stem for p in _DIR.glob("*.toml")))


@dataclass(frozen=True)
class PassageSettings:
    """One passage experiment (the TOML file's keys; lengths m, times s, angles deg).

    Attributes
    ----------
    name : str
    clusters : tuple of str
        The parameterizations compared (cluster names).
    duration, servo_rate_hz : float
    base_m : float
        Distance between robots 2 and 3 (held).
    height_m : float
        Robot 1's distance from the base's midpoint at the start and the end.
    cross_start, cross_end : float
        Robot 1 moves from ``+height_m`` to ``-height_m`` between these times, at constant
        speed: it passes the midpoint (the singular configuration) half way.
    heading_deg : float
        Direction of the base's normal toward robot 1's start side (``thc``), ENU.
    speed_east : float
        The whole cluster's translation, m/s.
    kp : float
        P gain on every cluster variable, 1/s.
    robot_speed : float
        Bound on every robot's commanded speed, m/s.
    condition_limit : float
        The controller's guard: command faded above this condition number.
    gps_sigma : tuple of float
        Position noise per axis, m, one run per value (0: ideal sensing).
    compass_sigma_deg : float
        Heading noise (only where ``gps_sigma > 0``).
    seed : int
    window : tuple of float
        ``(before, after)``, s: the crossing window around the midpoint crossing.
    """

    name: str = "passage"
    clusters: tuple[str, ...] = ("triangle3", "triangle3_redundant")
    duration: float = 60.0
    servo_rate_hz: float = 10.0
    base_m: float = 16.0
    height_m: float = 6.0
    cross_start: float = 5.0
    cross_end: float = 45.0
    heading_deg: float = 90.0
    speed_east: float = 0.2
    kp: float = 0.5
    robot_speed: float = 1.0
    condition_limit: float = 1e3
    gps_sigma: tuple[float, ...] = (0.0,)
    compass_sigma_deg: float = 2.0
    seed: int = 0
    window: tuple[float, float] = (5.0, 15.0)

    def __post_init__(self) -> None:
        for f in ("duration", "servo_rate_hz", "base_m", "height_m", "kp", "robot_speed"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{self.name}: {f}: expected a finite number > 0, got {v!r}")
        if not 0 <= self.cross_start < self.cross_end <= self.duration:
            raise ValueError(f"{self.name}: cross_start, cross_end: expected 0 <= cross_start "
                             f"< cross_end <= duration, got {self.cross_start}, "
                             f"{self.cross_end}")
        if not self.condition_limit > 1:
            raise ValueError(f"{self.name}: condition_limit: expected > 1, got "
                             f"{self.condition_limit!r}")
        if any(not (s >= 0 and math.isfinite(s)) for s in self.gps_sigma) or not self.gps_sigma:
            raise ValueError(f"{self.name}: gps_sigma: expected a list of numbers >= 0, got "
                             f"{self.gps_sigma!r}")

    @property
    def t_cross(self) -> float:
        """When robot 1 passes the base's midpoint (the singular configuration of triangle3)."""
        return 0.5 * (self.cross_start + self.cross_end)


def load_passage(name_or_path: str | Path) -> PassageSettings:
    """A bundled passage by name (:data:`PASSAGES`) or a TOML file of
    :class:`PassageSettings` keys.

    Raises
    ------
    ValueError
        Unknown name, unknown keys or bad values (named).
    """
    path = Path(name_or_path)
    if str(name_or_path) in PASSAGES:
        path = _DIR / f"{name_or_path}.toml"
    elif not path.is_file():
        raise ValueError(f"passage: expected one of {list(PASSAGES)} or a TOML file, got "
                         f"{str(name_or_path)!r}")
    data = tomllib.loads(path.read_text())
    known = {f.name for f in fields(PassageSettings)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{path.name}: unknown keys {sorted(unknown)}; expected some of "
                         f"{sorted(known)}")
    for key in ("clusters", "gps_sigma", "window"):
        if key in data:
            if not isinstance(data[key], list):
                raise ValueError(f"{path.name}: {key}: expected a list, got {data[key]!r}")
            data[key] = tuple(data[key])
    return PassageSettings(**data)


def desired_robots(s: PassageSettings, t: float) -> tuple[NDArray[np.float64],
                                                          NDArray[np.float64]]:
    """``(R_des, dR_des)`` at time ``t``: the robot-space desired motion (ENU)."""
    th = math.radians(s.heading_deg)
    en = np.array([math.cos(th), math.sin(th)])   # base normal, toward robot 1's start side
    et = np.array([-math.sin(th), math.cos(th)])  # along the base, robot 3 to robot 2
    T = s.cross_end - s.cross_start
    rate = 2.0 * s.height_m / T
    if t <= s.cross_start:
        h, dh = s.height_m, 0.0
    elif t >= s.cross_end:
        h, dh = -s.height_m, 0.0
    else:
        h, dh = s.height_m - rate * (t - s.cross_start), -rate
    # centroid at (speed_east t, 0): the base's midpoint sits h/3 behind it along en
    c = np.array([s.speed_east * t, 0.0])
    M = c - en * h / 3.0
    v = np.array([s.speed_east, 0.0])
    dM = v - en * dh / 3.0
    R = np.concatenate([M + h * en, [th], M + s.base_m / 2 * et, [th], M - s.base_m / 2 * et, [th]])
    dR = np.concatenate([dM + dh * en, [0.0], dM, [0.0], dM, [0.0]])
    return R, dR


def run_passage(s: PassageSettings, cluster_name: str, gps_sigma: float = 0.0
                ) -> dict[str, Any]:
    """One closed-loop run of ``s`` with one parameterization; the measured figures and the
    time series (``t``, ``error``, ``speed``, ``condition``)."""
    from clusterspace.control.controller import ClusterController, CommandLimits, Gains
    from clusterspace.kinematics import cluster

    cl: Cluster = cluster(cluster_name)
    ctrl = ClusterController(
        cl, Gains.uniform(cl.cluster_vars, kp=s.kp), feedforward=True,
        limits=CommandLimits(robot_speed=s.robot_speed), condition_limit=s.condition_limit,
        inverse="exact")
    dt = 1.0 / s.servo_rate_hz
    n_ticks = round(s.duration * s.servo_rate_hz)
    rng = np.random.default_rng(s.seed)
    R, _ = desired_robots(s, 0.0)
    R = R.copy()
    state = ctrl.initial_state()
    sig = np.tile([gps_sigma, gps_sigma, math.radians(s.compass_sigma_deg) if gps_sigma else 0.0],
                  3)
    rows: dict[str, list[float]] = {k: [] for k in
                                    ("t", "error", "speed", "turn", "condition",
                                     "condition_desired")}
    guard_ticks = singular_ticks = 0
    for k in range(n_ticks):
        t = k * dt
        R_des, dR_des = desired_robots(s, t)
        C_des = cl.forward(R_des)
        try:
            dC_des = cl.cluster_velocity(R_des, dR_des)
        except SingularConfigurationError:
            dC_des = np.full(cl.cluster_size, np.nan)  # no feed-forward where J is undefined
        noise = rng.standard_normal(9) * sig  # drawn on every run alike: the same noise
        C_hat = cl.forward(R + noise)
        dR, state, info = ctrl.step(state, C_hat, C_des, dC_des, dt)
        guard_ticks += bool(info.guard_active)
        singular_ticks += info.reason in ("singular", "no input")
        v = dR.reshape(3, 3)
        rows["t"].append(t)
        e = (R - R_des).reshape(3, 3)[:, :2]
        rows["error"].append(float(np.sqrt((e * e).sum(axis=1)).max()))
        rows["speed"].append(float(np.hypot(v[:, 0], v[:, 1]).max()))
        rows["turn"].append(float(np.abs(v[:, 2]).max()))
        rows["condition"].append(float(info.condition))
        rows["condition_desired"].append(float(cl.condition(C_des)))
        R = R + dR * dt
    t = np.array(rows["t"])
    err = np.array(rows["error"])
    win = (t >= s.t_cross - s.window[0]) & (t <= s.t_cross + s.window[1])
    cond = np.array(rows["condition"])
    cond_des = np.array(rows["condition_desired"])
    return {
        "cluster": cl.name,
        "cluster_variables": cl.cluster_size,
        "gps_sigma_m": gps_sigma,
        "max_error_m": float(err.max()),
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "max_error_crossing_m": float(err[win].max()),
        "final_error_m": float(err[-1]),
        "peak_speed_mps": float(max(rows["speed"])),
        "peak_turn_rate_degps": float(math.degrees(max(rows["turn"]))),
        "peak_condition": float(cond.max()),
        "peak_condition_desired": float(cond_des.max()),
        "median_condition": float(np.median(cond[np.isfinite(cond)])),
        "guard_ticks": guard_ticks,
        "singular_ticks": singular_ticks,
        "series": rows,
    }


def passage_table(s: PassageSettings) -> list[dict[str, Any]]:
    """Every parameterization of ``s`` at every ``gps_sigma``: one row each."""
    return [run_passage(s, name, g) for g in s.gps_sigma for name in s.clusters]


_COLUMNS = (
    ("cluster", "parameterization", "{}"),
    ("cluster_variables", "k", "{}"),
    ("gps_sigma_m", "GPS sigma [m]", "{:g}"),
    ("max_error_m", "max error [m]", "{:.3f}"),
    ("rms_error_m", "RMS error [m]", "{:.3f}"),
    ("max_error_crossing_m", "max error, crossing [m]", "{:.3f}"),
    ("final_error_m", "final error [m]", "{:.3f}"),
    ("peak_speed_mps", "peak speed [m/s]", "{:.3f}"),
    ("peak_turn_rate_degps", "peak turn [deg/s]", "{:.1f}"),
    ("peak_condition", "peak cond (estimate)", "{:.3g}"),
    ("peak_condition_desired", "peak cond (desired)", "{:.3g}"),
    ("median_condition", "median cond", "{:.3g}"),
    ("guard_ticks", "guard ticks", "{}"),
)


def _finite_or_none(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None (strict JSON: inf is "singular")."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    return x


def write_passage(s: PassageSettings, rows: list[dict[str, Any]], out_dir: str | Path
                  ) -> dict[str, Path]:
    """Write ``passage.md`` (the table), ``passage.csv``, ``passage.json`` (settings, rows and
    time series) and ``passage.png`` (error and condition number over time)."""
    out = Path(out_dir)
    paths = {k: out / f"passage.{k}" for k in ("md", "csv", "json", "png")}
    head = "| " + " | ".join(c[1] for c in _COLUMNS) + " |"
    lines = [f"Passage `{s.name}`: robot 1 through the base's midpoint at t = {s.t_cross:g} s",
             "", head, "|" + "---|" * len(_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(
            (f"`{r[k]}`" if k == "cluster" else fmt.format(r[k])) for k, _, fmt in _COLUMNS)
            + " |")
    paths["md"].write_text("\n".join(lines) + "\n")
    with paths["csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([c[0] for c in _COLUMNS])
        for r in rows:
            w.writerow([r[c[0]] for c in _COLUMNS])
    paths["json"].write_text(json.dumps(
        _finite_or_none({"settings": asdict(s), "t_cross": s.t_cross, "rows": rows}),
        allow_nan=False))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in rows:
        lab = f"{r['cluster']} (GPS {r['gps_sigma_m']:g} m)"
        ax1.plot(r["series"]["t"], r["series"]["error"], label=lab)
        c = np.array(r["series"]["condition"])
        ax2.semilogy(r["series"]["t"], np.where(np.isfinite(c), c, np.nan), label=lab)
    for ax in (ax1, ax2):
        ax.axvline(s.t_cross, color="0.5", ls=":", lw=1)
    ax2.axhline(s.condition_limit, color="r", ls="--", lw=1, label="guard limit")
    ax1.set_ylabel("robot-space error [m]")
    ax2.set_ylabel("cond (controller)")
    ax2.set_xlabel("t [s]")
    ax1.legend(fontsize=8)
    ax2.legend(fontsize=8)
    ax1.set_title(f"{s.name}: robot 1 passes the centroid at t = {s.t_cross:g} s", fontsize=10)
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths
