"""The results folder of a run, simulated (``clusterspace run``) or on robots over ROS 2
(``clusterspace control``): :func:`score` turns its ticks into a recording and the metrics of
``metrics.json``; :func:`write_results` writes ``scenario.json``, ``timeseries.csv``,
``log.mcap``, the plots and ``metrics.json`` into a folder that :func:`prepare_output` made and
:func:`commit_output` renames into place once complete.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from clusterspace.loop.record import Recording, RecordingBuffer
from clusterspace.results import folder
from clusterspace.scenario.schema import RegulationConfig, Scenario

__all__ = ["PLOT_ROWS", "commit_output", "discard_output", "prepare_output", "score",
           "write_results"]


def score(sc: Scenario, ticks: list, session: Any) -> tuple[Recording, dict[str, Any]]:
    """The recording and the metrics (what ``metrics.json`` holds) of a run's ticks.

    Parameters
    ----------
    sc : Scenario
        The scenario that was run (controlled variables, scoring window, settle bands).
    ticks : list of TickRecord, RecordingBuffer or Recording
        What ``session.step()`` returned, in order.
    session : Session
        The session that ran them (for its cluster).

    Returns
    -------
    rec : Recording
    metrics : dict
    """
    from clusterspace.results.metrics import compute_metrics

    if isinstance(ticks, Recording):
        rec = ticks
    elif isinstance(ticks, RecordingBuffer):
        rec = ticks.recording()
    else:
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
    membership = getattr(session, "membership", None)
    if membership is not None:
        from clusterspace.results.metrics import membership_metrics

        metrics["membership"] = membership_metrics(rec, session.cluster, membership,
                                                   sc.controlled, (sc.scoring.start, end))
    if sc.obstacles or sc.avoidance is not None or sc.templates is not None:
        from clusterspace.results.metrics import safety_metrics

        metrics["safety"] = safety_metrics(rec, sc)
    if sc.field is not None:
        from clusterspace.results.metrics import field_metrics

        metrics["field"] = field_metrics(rec, sc)
    return rec, metrics


def prepare_output(out: Path, force: bool) -> Path:
    """:func:`clusterspace.results.folder.prepare_output` for a ``--out`` results folder."""
    return folder.prepare_output(out, force, label="--out", tool="clusterspace run")


commit_output = folder.commit_output
discard_output = folder.discard_output


#: Plots of longer runs draw every k-th tick (their memory and time stay bounded).
PLOT_ROWS = 5000


def write_results(dest: Path, sc: Scenario, rec: Recording, metrics: dict, session, *,
                  logs: bool = True, plot_rows: int = PLOT_ROWS) -> None:
    """Write a results folder: scenario, CSV time series, MCAP log, plots, ``metrics.json``.

    ``logs=False`` skips ``timeseries.csv`` and ``log.mcap`` (already streamed by
    :func:`simulate`). Plots draw at most ``plot_rows`` ticks of a longer run (evenly
    spaced); the logs and metrics always hold every tick.
    """
    from clusterspace.results.outputs import write_csv, write_mcap
    from clusterspace.results.plots import write_run_plots

    cl = session.cluster
    names = session.command_names
    (dest / "scenario.json").write_text(sc.model_dump_json(indent=2))
    if logs:
        write_csv(dest / "timeseries.csv", rec, cl, names)
        write_mcap(dest / "log.mcap", rec, cl, names,
                   {"name": sc.name, "source": sc.source, "seed": sc.seed})
    write_run_plots(dest, sc, rec.thinned(plot_rows), cl)
    if "membership" in metrics:  # robots leaving and joining: where and why
        from clusterspace.results.plots import write_membership_plot

        write_membership_plot(dest, rec.thinned(plot_rows), metrics["membership"]["events"],
                              sc.name, sc.faults)
    (dest / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
