"""``clusterspace compare``: the control laws side by side on one scenario and seed.

For each law (``velocity``: the velocity-level law the scenario's gains make, with each
robot's own velocity loop on the rigid body; ``jacobian_transpose`` and ``partitioned``: the
force laws of :mod:`clusterspace.control.dynamic_control`) :func:`compare` runs

1. **the scenario** as a file gives it (same seed, sensors, disturbances), scored as
   ``clusterspace run`` scores it: the tracking error per controlled variable (``mse_true``,
   the mean square of the true cluster state against the desired one over the scoring
   window), the largest command of each actuator (N, N m; for the velocity law, what the
   robots' own velocity loops commanded), the energy ``int sum_i |tau_i . nu_r,i| dt`` (J;
   the actuators' mechanical power on the motion through the water, driving and braking both
   counted) and the actuator effort ``int sum_i |u_i|^2 dt``
   (:class:`~clusterspace.sim.dynamic_plant.DynamicPlant`);
2. **a decoupling experiment**: the robots hold the scenario's initial configuration, and at
   ``step_time`` one variable's setpoint steps by ``size``; the run is repeated without the
   step, with the same seed (the same sensor noise and gusts), and the largest difference of
   every other variable between the two runs after the step is its excursion. The
   decoupling figure of a variable is that excursion as a fraction of the step, in SI units
   (an angle in radians against a step in metres). Differencing the two runs removes what
   noise and disturbances do on their own, leaving what the step itself couples in.

:func:`write_comparison` writes one table (``compare.csv``, ``compare.md``,
``compare.json``) and one plot (``compare.png``).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.scenario.build import as_scenario
from clusterspace.scenario.schema import Scenario, parse_scenario

__all__ = ["COMPARE_LAWS", "Comparison", "compare", "parse_laws", "parse_step",
           "with_law", "write_comparison"]

#: The laws ``clusterspace compare`` knows.
COMPARE_LAWS = ("velocity", "jacobian_transpose", "partitioned")


@dataclass
class Comparison:
    """What :func:`compare` measured.

    Attributes
    ----------
    scenario : str
        The scenario's name.
    laws : list of str
    step : tuple
        ``(variable, size in SI, size in the file's units, step_time, duration)``.
    rows : list of dict
        One per law: the table's columns.
    metrics : dict
        Per law, the scenario run's full metrics (``metrics.json``).
    excursion : dict
        Per law, ``(t, delta)``: time after the step and the difference of every cluster
        variable between the stepped and the unstepped run (for the plot).
    variables : list of str
        The cluster's variables.
    controlled : list of str
        The variables scored.
    """

    scenario: str
    laws: list[str]
    step: tuple[str, float, float, float, float]
    rows: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    excursion: dict[str, Any] = field(default_factory=dict)
    variables: list[str] = field(default_factory=list)
    controlled: list[str] = field(default_factory=list)


def parse_laws(text: str) -> list[str]:
    """``"velocity,partitioned"`` -> a list of known laws (ValueError naming the bad one)."""
    laws = [s.strip() for s in str(text).split(",") if s.strip()]
    if not laws:
        raise ValueError(f"--laws: expected a comma-separated list of {', '.join(COMPARE_LAWS)}")
    for law in laws:
        if law not in COMPARE_LAWS:
            raise ValueError(f"--laws: unknown law {law!r}; expected some of "
                             f"{', '.join(COMPARE_LAWS)}")
    if len(set(laws)) != len(laws):
        raise ValueError(f"--laws: {text!r} names a law twice")
    return laws


def parse_step(text: str) -> tuple[str, float]:
    """``"d=10"`` -> ``("d", 10.0)`` (the size in the scenario file's units: m or deg)."""
    name, sep, value = str(text).partition("=")
    try:
        size = float(value)
    except ValueError:
        size = math.nan
    if not sep or not name.strip() or not math.isfinite(size) or size == 0:
        raise ValueError(f"--step: expected VARIABLE=SIZE with a finite non-zero SIZE "
                         f"(m, or deg for angles), got {text!r}")
    return name.strip(), size


def with_law(sc: Scenario, law: str) -> Scenario:
    """``sc`` run with ``law`` (``"velocity"``: the scenario's velocity-level law, the one its
    gains make); validated again, so a force law on kinematic robots fails naming the field."""
    if law not in COMPARE_LAWS:
        raise ValueError(f"law: expected one of {COMPARE_LAWS}, got {law!r}")
    own = sc.controller.law
    if law == "velocity" and own in ("P", "PD", "PID", "velocity"):
        return sc
    data = sc.model_dump()
    data["controller"]["law"] = law
    return parse_scenario(data, sc.source or sc.name)


def _set(sc: Scenario, **changes: Any) -> Scenario:
    data = sc.model_dump()
    data.update(changes)
    return parse_scenario(data, sc.source or sc.name)


def _simulate(sc: Scenario, desired: Any = None) -> tuple[Any, dict[str, Any], Any]:
    """One run: the recording, its metrics (with effort) and the session."""
    from clusterspace.loop.record import RecordingBuffer
    from clusterspace.results.run import score
    from clusterspace.scenario.build import build_session
    from clusterspace.sim.plant import build_plant
    from clusterspace.sim.runner import dynamic_metrics

    session = build_session(sc, build_plant(sc))
    if desired is not None:
        session.desired = desired
    buf = RecordingBuffer(session.cluster.size, capacity=min(sc.n_ticks, 4096))
    try:
        for _ in range(sc.n_ticks):
            buf.append(session.step())
    finally:
        session.close()
    rec, metrics = score(sc, buf, session)
    return rec, dynamic_metrics(sc, metrics, session.plant), session


def _default_step(cl: Any, C0: np.ndarray) -> tuple[str, float]:
    """The first shape length, stepped by a fifth of its initial value (file units: m)."""
    for v in cl.cluster_variables:
        if v.kind == "shape" and not v.is_angle:
            return v.name, round(0.2 * float(C0[cl.index(v.name)]), 6)
    raise ValueError("--step: the cluster has no shape length; name the step (VAR=SIZE)")


def compare(scenario: Scenario | str | Path, laws: list[str] | tuple[str, ...] = COMPARE_LAWS,
            *, step: tuple[str, float] | None = None, step_time: float = 15.0,
            step_duration: float = 40.0, duration: float | None = None,
            progress: bool = False) -> Comparison:
    """Run every law on ``scenario`` and its decoupling experiment (module docstring).

    Parameters
    ----------
    scenario : Scenario, str or Path
        Validated scenario, bundled name or TOML path (force laws need ``[dynamics]``).
    laws : sequence of str
        Some of :data:`COMPARE_LAWS`.
    step : (str, float), optional
        The decoupling step: variable and size in the file's units (m, or degrees). Default:
        the cluster's first shape length, by a fifth of its initial value (``d`` 5 -> 6 m:
        small enough that the actuators do not saturate, which would couple the variables
        through the disturbance compensation that :func:`limit_forces` scales with the
        rest).
    step_time, step_duration : float
        When the step comes (s; by then the integrators and the robots' velocity loops have
        settled against the current) and how long the experiment runs after it (s).
    duration : float, optional
        Shorten (or lengthen) the scenario run, s.
    progress : bool
        Say on stderr which run is going.
    """
    from clusterspace.scenario.build import cluster_rates, initial_poses, make_cluster

    sc = as_scenario(scenario)
    laws = list(laws)
    for law in laws:
        if law not in COMPARE_LAWS:
            raise ValueError(f"laws: unknown law {law!r}; expected some of {COMPARE_LAWS}")
    if not (step_time > 0 and step_duration > 0):
        raise ValueError("step_time, step_duration: expected positive times (s)")
    variants = {law: with_law(sc, law) for law in laws}  # fail before anything runs
    if duration is not None:
        T = float(duration)
        sco = sc.scoring
        scoring = {"start": sco.start if sco.start < T else 0.0,
                   "end": sco.end if sco.end is not None and sco.end <= T else None,
                   "settle_band": dict(sco.settle_band)}
        variants = {k: _set(v, duration=T, scoring=scoring) for k, v in variants.items()}
    cl = make_cluster(sc)
    C0 = cl.forward(initial_poses(sc, cl))
    name, size_file = step if step is not None else _default_step(cl, C0)
    if name not in cl.cluster_vars:
        raise ValueError(f"--step: unknown cluster variable {name!r}; {sc.cluster} has "
                         f"{list(cl.cluster_vars)}")
    j = cl.index(name)
    # a step is a difference: converted like a rate (degrees, sign of the convention)
    size = cluster_rates(cl, {name: size_file}, sc.heading_convention)[name]
    out = Comparison(sc.name, laws, (name, size, size_file, step_time, step_duration),
                     variables=list(cl.cluster_vars), controlled=list(sc.controlled))
    from clusterspace.control import Regulation

    exp_T = step_time + step_duration
    for law in laws:
        v = variants[law]
        if progress:
            print(f"compare {sc.name}: {law}: the scenario", file=sys.stderr, flush=True)
        _, metrics, _ = _simulate(v)
        out.metrics[law] = metrics
        vexp = _set(v, duration=exp_T,
                    scoring={"start": 0.0, "end": None, "settle_band": {}})
        if progress:
            print(f"compare {sc.name}: {law}: the {name} step and its baseline",
                  file=sys.stderr, flush=True)
        stepped = Regulation(cl, C0, [(step_time, {name: float(C0[j] + size)})])
        rec_s, _, _ = _simulate(vexp, stepped)
        rec_b, _, _ = _simulate(vexp, Regulation(cl, C0, []))
        t = np.asarray(rec_s.t)
        after = t >= step_time
        delta = np.asarray(rec_s.C_true, float) - np.asarray(rec_b.C_true, float)
        mask = cl.angle_mask
        delta[:, mask] = np.mod(delta[:, mask] + math.pi, 2 * math.pi) - math.pi
        out.excursion[law] = (t[after] - step_time, delta[after])
        exc = np.nanmax(np.abs(delta[after]), axis=0)
        tail = delta[after][-max(1, int(after.sum()) // 10):, j]
        row: dict[str, Any] = {"law": law}
        for var in out.controlled:
            row[f"mse_{var}"] = metrics["variables"][var]["mse_true"]
        eff = metrics.get("effort")
        if eff is not None:
            for k, val in eff["peak"].items():
                row[f"peak_{k}"] = val
            row["energy_J"] = eff["energy_J"]
            row["effort_N2s"] = eff["effort_N2s"]
        for i, var in enumerate(cl.cluster_vars):
            if i != j:
                row[f"coupling_{var}"] = float(exc[i] / abs(size))
        row["coupling_max"] = max(row[f"coupling_{var}"] for i, var in
                                  enumerate(cl.cluster_vars) if i != j)
        row["step_reached"] = float(np.nanmean(tail) / size)
        out.rows.append(row)
    return out


def _fmt(x: Any) -> str:
    if isinstance(x, str):
        return x
    if x is None or not np.isfinite(x):
        return "-"
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e5):
        return f"{x:.2e}"
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def markdown_table(cmp: Comparison) -> str:
    """The comparison as one markdown table (law per row)."""
    cols = list(cmp.rows[0]) if cmp.rows else ["law"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in cmp.rows:
        lines.append("| " + " | ".join(_fmt(row.get(c)) for c in cols) + " |")
    return "\n".join(lines)


def write_comparison(cmp: Comparison, out_dir: str | Path) -> None:
    """Write ``compare.csv``, ``compare.md``, ``compare.json`` and ``compare.png`` into
    ``out_dir`` (an existing folder)."""
    out = Path(out_dir)
    cols = list(dict.fromkeys(k for row in cmp.rows for k in row))
    with open(out / "compare.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for row in cmp.rows:
            w.writerow(row)
    name, size, size_file, t_step, t_dur = cmp.step
    caption = (
        f"clusterspace compare {cmp.scenario}: mse_* = mean square true error over the "
        "scoring window (m^2, rad^2); peak_* = largest actuator command (N, N m); energy_J = "
        "int sum |tau . nu_r| dt; effort_N2s = int sum |u|^2 dt; coupling_* = largest "
        f"excursion after a step of {size_file:g} (m, or deg for an angle) in {name} (at "
        f"t = {t_step:g} s, "
        f"{t_dur:g} s run) as a fraction of the step (SI units); step_reached = the stepped "
        "variable's final change over the step.")
    (out / "compare.md").write_text(caption + "\n\n" + markdown_table(cmp) + "\n")
    (out / "compare.json").write_text(json.dumps({
        "scenario": cmp.scenario, "laws": cmp.laws,
        "step": {"variable": name, "size": size, "size_file_units": size_file,
                 "time_s": t_step, "duration_s": t_dur},
        "rows": cmp.rows, "metrics": cmp.metrics,
    }, indent=1, allow_nan=True) + "\n")
    _plot(cmp, out / "compare.png")


def _plot(cmp: Comparison, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laws = cmp.laws
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    width = 0.8 / max(1, len(laws))

    def bars(a: Any, keys: list[str], labels: list[str], title: str, log: bool) -> None:
        x = np.arange(len(keys))
        for i, (law, row) in enumerate(zip(laws, cmp.rows, strict=True)):
            vals = [row.get(k, np.nan) for k in keys]
            vals = [v if v is not None and np.isfinite(v) else np.nan for v in vals]
            a.bar(x + i * width, vals, width, label=law)
        a.set_xticks(x + width * (len(laws) - 1) / 2, labels)
        a.set_title(title)
        if log:
            a.set_yscale("log")
        a.grid(True, axis="y", alpha=0.3)

    bars(ax[0, 0], [f"mse_{v}" for v in cmp.controlled], cmp.controlled,
         "tracking error: MSE true (m^2, rad^2)", True)
    peaks = [k for k in cmp.rows[0] if k.startswith("peak_")] if cmp.rows else []
    bars(ax[0, 1], peaks + ["energy_J"], [k[5:] for k in peaks] + ["energy (J)"],
         "peak actuator commands (N, N m) and energy (J)", True)
    a = ax[1, 0]
    name = cmp.step[0]
    j = cmp.variables.index(name)
    size = abs(cmp.step[1])
    for law in laws:
        t, delta = cmp.excursion[law]
        frac = np.abs(np.delete(delta, j, axis=1)).max(axis=1) / size
        a.plot(t, frac, label=law)
    a.axhline(0.02, color="k", ls=":", lw=1, label="2 %")
    a.set_yscale("log")
    a.set_xlabel(f"time after the {cmp.step[2]:g} step in {name} (s)")
    a.set_title("largest excursion of the other variables / step")
    a.grid(True, alpha=0.3)
    a.legend()
    others = [v for v in cmp.variables if v != name]
    bars(ax[1, 1], [f"coupling_{v}" for v in others], others,
         f"decoupling: peak excursion / step in {name}", True)
    ax[1, 1].axhline(0.02, color="k", ls=":", lw=1)
    ax[0, 0].legend()
    fig.suptitle(f"clusterspace compare {cmp.scenario}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
