"""One scenario run with several parameterizations of the same robots, compared in one table.

The bundled scenario ``triangle-through-singularity`` moves three holonomic robots through the
configuration where ``triangle3`` is singular: robots 2 and 3 keep a 16 m base, robot 1 crosses
it through its midpoint (the robots in a line with robot 1 at the centroid: ``p = q``,
``beta = pi``), while the whole cluster translates east. Its desired motion is a
``robot_path`` (robot poses at key times), which each parameterization re-expresses
(``C_des = KIN(R_des)``, ``dC_des = J(R_des) dR_des``), so every run is asked for the same
robot motion. ``clusterspace analyze CLUSTER --compare OTHER --passage SCENARIO`` runs the
scenario on each cluster definition through the project's own
:class:`~clusterspace.loop.Session` (:func:`clusterspace.sim.runner.simulate`: the scenario's
robots, sensors, estimator and controller, :func:`clusterspace.scenario.with_cluster` choosing
the parameterization); :func:`passage_row` measures each run and :func:`write_passage` writes
the table.

Measured per run (docs/redundant-shapes.md):

* robot-space tracking error: the largest robot's distance from its desired position (max,
  RMS and final over the run);
* cluster-space tracking error per variable of that parameterization (including redundant
  shape variables): RMS and max of ``C_true - C_des`` (angles wrapped), the desired state as the
  session recorded it (projected onto consistent shapes: already consistent for a robot path);
* the peak commanded robot speed and turn rate;
* the peak and median condition number the controller recorded, and the ticks on which it
  exceeded the controller's ``condition_limit`` (where its guard fades the command).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_passage", "markdown_table", "passage_row", "write_passage"]


def load_passage(spec: str | Path) -> Any:
    """The scenario of a passage comparison: a bundled name or a TOML file whose desired
    motion is a ``robot_path`` (so that every parameterization is asked for the same robot
    motion).

    Raises
    ------
    ValueError
        An unknown scenario, a bad file (the field named), or another desired motion.
    """
    from clusterspace.scenario.schema import RobotPathConfig, load_scenario

    sc = load_scenario(spec)
    if not isinstance(sc.desired, RobotPathConfig):
        raise ValueError(f"--passage {spec}: desired.type: expected 'robot_path' (the same "
                         f"robot motion for every parameterization), got {sc.desired.type!r}")
    return sc


def _wrapped(e: np.ndarray, angle: bool) -> np.ndarray:
    return (e + math.pi) % (2 * math.pi) - math.pi if angle else e


def passage_row(sc: Any, rec: Any, metrics: dict[str, Any], session: Any) -> dict[str, Any]:
    """The measured figures and the time series (``t``, ``error``, ``speed``, ``condition``)
    of one finished run: ``sc`` the scenario as run (on one parameterization), ``rec``,
    ``metrics``, ``session`` as :func:`clusterspace.sim.runner.simulate` gave them; its
    desired motion a robot path."""
    run_sc = sc
    cl = session.cluster
    n = cl.n
    R_des = np.array([session.desired.robots(float(t))[0] for t in rec.t])
    e = (rec.R_true - R_des).reshape(len(rec.t), n, 3)[:, :, :2]
    err = np.sqrt((e * e).sum(axis=2)).max(axis=1)
    v = rec.dR_cmd.reshape(len(rec.t), n, 3)
    speed = np.hypot(v[:, :, 0], v[:, :, 1]).max(axis=1)
    turn = np.abs(v[:, :, 2]).max(axis=1)
    cond = rec.condition
    seen = cond[~np.isnan(cond)]
    variables = {}
    for j, var in enumerate(cl.cluster_variables):
        ej = _wrapped(rec.C_true[:, j] - rec.C_des[:, j], var.is_angle)
        ej = ej[np.isfinite(ej)]
        scale = math.degrees(1.0) if var.is_angle else 1.0
        variables[var.name] = {
            "unit": "deg" if var.is_angle else "m",
            "rms": float(np.sqrt(np.mean(ej**2)) * scale) if ej.size else None,
            "max": float(np.abs(ej).max() * scale) if ej.size else None,
        }
    return {
        "cluster": cl.name,
        "cluster_variables": cl.cluster_size,
        "max_error_m": float(np.nanmax(err)),
        "rms_error_m": float(np.sqrt(np.nanmean(err**2))),
        "final_error_m": float(err[-1]),
        "peak_speed_mps": float(np.nanmax(speed)),
        "peak_turn_rate_degps": float(math.degrees(np.nanmax(turn))),
        "peak_condition": float(seen.max()) if seen.size else math.nan,
        "median_condition": float(np.median(seen[np.isfinite(seen)])) if seen.size else math.nan,
        "over_limit_ticks": int((seen > run_sc.controller.condition_limit).sum()),
        "condition_limit": float(run_sc.controller.condition_limit),
        "held_ticks": int(metrics["held_ticks"]),
        "variables": variables,
        "series": {"t": rec.t.tolist(), "error": err.tolist(), "speed": speed.tolist(),
                   "condition": cond.tolist()},
    }


_COLUMNS = (
    ("cluster", "parameterization", "{}"),
    ("cluster_variables", "k", "{}"),
    ("max_error_m", "max robot error [m]", "{:.3f}"),
    ("rms_error_m", "RMS robot error [m]", "{:.3f}"),
    ("final_error_m", "final robot error [m]", "{:.3f}"),
    ("peak_speed_mps", "peak speed [m/s]", "{:.3f}"),
    ("peak_turn_rate_degps", "peak turn [deg/s]", "{:.1f}"),
    ("peak_condition", "peak cond", "{:.3g}"),
    ("median_condition", "median cond", "{:.3g}"),
    ("over_limit_ticks", "ticks over cond limit", "{}"),
    ("held_ticks", "held ticks", "{}"),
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


def _variable_names(rows: list[dict[str, Any]]) -> list[str]:
    """Every cluster variable of the runs, in first-seen order."""
    return list(dict.fromkeys(k for r in rows for k in r["variables"]))


def markdown_table(sc: Any, rows: list[dict[str, Any]]) -> str:
    """``passage.md``: the summary table (one row a run) and the tracking error per cluster
    variable (one column a run; ``-`` where a parameterization has no such variable)."""
    head = "| " + " | ".join(c[1] for c in _COLUMNS) + " |"
    lines = [f"Scenario `{sc.name}` with {len(rows)} parameterizations (seed {sc.seed})", "",
             head, "|" + "---|" * len(_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(
            (f"`{r[k]}`" if k == "cluster" else fmt.format(r[k])) for k, _, fmt in _COLUMNS)
            + " |")
    lines += ["", "Tracking error per cluster variable, RMS / max of C_true - C_des "
              "(m or deg):", "",
              "| variable | " + " | ".join(f"`{r['cluster']}`" for r in rows) + " |",
              "|---|" + "---|" * len(rows)]
    for name in _variable_names(rows):
        cells = []
        for r in rows:
            v = r["variables"].get(name)
            cells.append("-" if v is None or v["rms"] is None
                         else f"{v['rms']:.3g} / {v['max']:.3g} {v['unit']}")
        lines.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_passage(sc: Any, rows: list[dict[str, Any]], out_dir: str | Path) -> dict[str, Path]:
    """Write ``passage.md`` (the tables), ``passage.csv`` (one row a run, RMS error per
    variable in ``rms_<variable>`` columns), ``passage.json`` (scenario, rows and time series)
    and ``passage.png`` (robot error and condition number over time)."""
    out = Path(out_dir)
    paths = {k: out / f"passage.{k}" for k in ("md", "csv", "json", "png")}
    paths["md"].write_text(markdown_table(sc, rows))
    names = _variable_names(rows)
    with paths["csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([c[0] for c in _COLUMNS] + [f"rms_{v}" for v in names])
        for r in rows:
            w.writerow([r[c[0]] for c in _COLUMNS]
                       + [("" if r["variables"].get(v) is None else r["variables"][v]["rms"])
                          for v in names])
    paths["json"].write_text(json.dumps(
        _finite_or_none({"scenario": sc.model_dump(mode="json"), "rows": rows}),
        allow_nan=False))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in rows:
        s = r["series"]
        ax1.plot(s["t"], s["error"], label=r["cluster"])
        c = np.array(s["condition"], dtype=float)
        ax2.semilogy(s["t"], np.where(np.isfinite(c), c, np.nan), label=r["cluster"])
    limit = rows[0]["condition_limit"] if rows else None
    if limit is not None:
        ax2.axhline(limit, color="r", ls="--", lw=1, label="guard limit")
    ax1.set_ylabel("robot-space error [m]")
    ax2.set_ylabel("cond (controller)")
    ax2.set_xlabel("t [s]")
    ax1.legend(fontsize=8)
    ax2.legend(fontsize=8)
    ax1.set_title(f"{sc.name}: the same robot motion, {len(rows)} parameterizations",
                  fontsize=10)
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths
