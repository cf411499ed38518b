"""The batch job of ``clusterspace run`` and ``clusterspace demo``.

:func:`run` simulates a scenario and writes its results folder. Results are written into a
hidden temporary folder beside the destination and renamed into place only when complete, so a
failed or interrupted run leaves no half-written result passed off as complete; a malformed
scenario fails before anything is created.

Folder contents: ``metrics.json`` (:mod:`clusterspace.sim.metrics`), ``timeseries.csv``,
``log.mcap`` (:mod:`clusterspace.sim.outputs`), ``overhead.png``, ``history.png``
(:mod:`clusterspace.sim.plots`) and
``scenario.json`` (the validated scenario as run).
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace import results_folder
from clusterspace.sim.record import Recording
from clusterspace.sim.scenario import RegulationConfig, Scenario, load_scenario

__all__ = ["PAPER_FIG7_MSE", "demo", "demo_table", "run", "simulate"]

#: The paper's published Fig. 7 "mean square errors" (Sec. VII-B), read as mean squares of the
#: sensed cluster state against the desired one, in m^2 and rad^2 (docs/design.md §4).
PAPER_FIG7_MSE = {"xc": 0.504, "yc": 0.464, "thc": 0.038, "p": 1.589, "q": 1.224, "beta": 0.031}


def _as_scenario(scenario: Scenario | str | Path) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def simulate(
    scenario: Scenario | str | Path, *, progress: bool = False, seed: int | None = None
) -> tuple[Recording, dict[str, Any], Any]:
    """Simulate a scenario in memory.

    Returns
    -------
    rec : Recording
        The run, one row per servo tick.
    metrics : dict
        What ``metrics.json`` holds.
    session : Session
        The (closed) session, for its cluster and parts.
    """
    from clusterspace.sim.build import build_session

    sc = _as_scenario(scenario)
    if seed is not None:
        sc = sc.model_copy(update={"seed": int(seed)})
    session = build_session(sc)
    n = sc.n_ticks
    ticks = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=sc.name, unit="tick", file=sys.stderr, leave=False,
                   mininterval=0.25)
    try:
        for _ in range(n):
            ticks.append(session.step())
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        session.close()
    rec, metrics = score(sc, ticks, session)
    return rec, metrics, session


def score(sc: Scenario, ticks: list, session: Any) -> tuple[Recording, dict[str, Any]]:
    """The recording and the metrics (what ``metrics.json`` holds) of a run's ticks.

    Parameters
    ----------
    sc : Scenario
        The scenario that was run (controlled variables, scoring window, settle bands).
    ticks : list of TickRecord
        What ``session.step()`` returned, in order.
    session : Session
        The session that ran them (for its cluster).

    Returns
    -------
    rec : Recording
    metrics : dict
    """
    from clusterspace.sim.metrics import compute_metrics

    rec = Recording.from_ticks(ticks, session.cluster.size)
    end = sc.scoring.end if sc.scoring.end is not None else float(rec.t[-1])
    band = {}
    for k, v in sc.scoring.settle_band.items():
        j = session.cluster.index(k)
        band[k] = math.radians(v) if session.cluster.angle_mask[j] else v
    metrics = compute_metrics(
        rec,
        session.cluster,
        sc.controlled,
        (sc.scoring.start, end),
        stepped=isinstance(sc.desired, RegulationConfig) and bool(sc.desired.steps),
        settle_band=band,
    )
    metrics = {
        "scenario": sc.name,
        "source": sc.source,
        "seed": sc.seed,
        "duration": sc.duration,
        "servo_rate_hz": sc.servo_rate_hz,
        "estimator": sc.estimator.type,
        "controller": sc.controller.law + ("+FF" if sc.controller.feedforward else ""),
        **metrics,
    }
    if sc.obstacles or sc.avoidance is not None or sc.templates is not None:
        from clusterspace.sim.scenario_ext import safety_metrics

        metrics["safety"] = safety_metrics(rec, sc)
    return rec, metrics


def prepare_output(out: Path, force: bool) -> Path:
    """:func:`clusterspace.results_folder.prepare_output` for a ``--out`` results folder."""
    return results_folder.prepare_output(out, force, label="--out", tool="clusterspace run")


commit_output = results_folder.commit_output


def write_results(folder: Path, sc: Scenario, rec: Recording, metrics: dict, session) -> None:
    """Write a results folder: scenario, CSV time series, MCAP log, plots, ``metrics.json``."""
    from clusterspace.sim.outputs import write_csv, write_mcap
    from clusterspace.sim.plots import write_run_plots

    cl = session.cluster
    names = session.command_names
    (folder / "scenario.json").write_text(sc.model_dump_json(indent=2))
    write_csv(folder / "timeseries.csv", rec, cl, names)
    write_mcap(folder / "log.mcap", rec, cl, names,
               {"name": sc.name, "source": sc.source, "seed": sc.seed})
    write_run_plots(folder, sc, rec, cl)
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")


def run(
    scenario: Scenario | str | Path,
    out_dir: str | Path,
    *,
    progress: bool = False,
    force: bool = False,
    seed: int | None = None,
) -> dict[str, Any]:
    """Simulate a scenario and write its results folder ``out_dir``.

    Parameters
    ----------
    scenario : Scenario, str or Path
        Validated scenario, bundled name or TOML path (validated before anything is written).
    out_dir : str or Path
        Results folder; must not exist (or be empty) unless ``force``.
    progress : bool
        Show a progress bar on stderr.
    force : bool
        Replace an existing results folder (only once the new one is complete).
    seed : int, optional
        Override the scenario's seed.

    Returns
    -------
    dict
        The metrics (as written to ``metrics.json``).
    """
    sc = _as_scenario(scenario)
    out = Path(out_dir)
    tmp = prepare_output(out, force)
    try:
        rec, metrics, session = simulate(sc, progress=progress, seed=seed)
        if seed is not None:
            sc = sc.model_copy(update={"seed": int(seed)})
        write_results(tmp, sc, rec, metrics, session)
        commit_output(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return metrics


# --------------------------------------------------------------------------------- demo
def _fmt(x: float | None) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.4f}" if x < 10 else f"{x:.3g}"


def demo_table(raw: dict, tuned: dict) -> str:
    """The demo's table: our mean squares beside the paper's Fig. 7 figures.

    ``sensed`` is ``mse_estimated`` (the estimated state against the desired one: what the
    paper measured), ``true`` is ``mse_true`` (the simulated robots' real state).
    """
    left = f"paper-fig7 ({raw['controller']}, {raw['estimator']})"
    right = f"paper-fig7-tuned ({tuned['controller']}, {tuned['estimator']})"
    head1 = f"{'':<12} {'paper':>7} | {left:<28} | {right}"
    head2 = (
        f"{'var':<5} {'unit':<6} {'sensed':>7} | {'sensed':>8} {'/paper':>7} {'true':>9}  |"
        f" {'sensed':>8} {'true':>9} {'true/paper':>10}"
    )
    lines = [
        "Paper Fig. 7 (3 robots on the 10 m circle): mean squares over the scoring window.",
        "sensed = estimated state vs desired (what the paper measured); "
        "true = the simulated robots' real state.",
        head1,
        head2,
        "-" * len(head2),
    ]
    for v, paper in PAPER_FIG7_MSE.items():
        r, u = raw["variables"].get(v, {}), tuned["variables"].get(v, {})
        re_, rt = r.get("mse_estimated"), r.get("mse_true")
        ue, ut = u.get("mse_estimated"), u.get("mse_true")
        unit = "m^2" if r.get("unit", "m") == "m" else "rad^2"
        lines.append(
            f"{v:<5} {unit:<6} {paper:>7.3f} | {_fmt(re_):>8} "
            f"{_fmt(re_ / paper if re_ is not None else None):>7} {_fmt(rt):>9}  | "
            f"{_fmt(ue):>8} {_fmt(ut):>9} {_fmt(ut / paper if ut is not None else None):>10}"
        )
    return "\n".join(lines)


def demo(out_dir: str | Path = "out/demo", *, progress: bool = False) -> tuple[str, Path]:
    """Run ``paper-fig7`` and ``paper-fig7-tuned``; write both folders, the table and
    ``history.png`` (both runs side by side on shared y-scales).

    Returns
    -------
    table : str
        The comparison table (also written to ``table.txt``; both metrics in ``summary.json``).
    folder : Path
        The demo's folder (replaced only once the new one is complete).
    """
    out = Path(out_dir)
    tmp = prepare_output(out, force=True)
    try:
        metrics = {}
        for name in ("paper-fig7", "paper-fig7-tuned"):
            metrics[name] = run(name, tmp / name, progress=progress)
        from clusterspace.sim.plots import write_comparison_history

        write_comparison_history(tmp / "history.png",  # both runs on shared y-scales
                                 [tmp / "paper-fig7", tmp / "paper-fig7-tuned"],
                                 ["paper-fig7 (faithful)", "paper-fig7-tuned"])
        table = demo_table(metrics["paper-fig7"], metrics["paper-fig7-tuned"])
        (tmp / "table.txt").write_text(table + "\n")
        (tmp / "summary.json").write_text(
            json.dumps({"paper": PAPER_FIG7_MSE, **metrics}, indent=2) + "\n"
        )
        commit_output(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return table, out.resolve()
