"""The batch job of ``clusterspace run`` and ``clusterspace demo``.

:func:`run` simulates a scenario and writes its results folder. Results are written into a
hidden temporary folder beside the destination and renamed into place only when complete, so a
failed or interrupted run leaves no half-written result passed off as complete; a malformed
scenario fails before anything is created.

Folder contents: ``metrics.json`` (:mod:`clusterspace.results.metrics`), ``timeseries.csv``,
``log.mcap`` (:mod:`clusterspace.results.outputs`), ``overhead.png`` (3-D clusters:
``paths3d.png``), ``history.png``
(:mod:`clusterspace.results.plots`) and
``scenario.json`` (the validated scenario as run).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from clusterspace.loop.record import Recording, RecordingBuffer
from clusterspace.results.run import (
    PLOT_ROWS,
    commit_output,
    discard_output,
    prepare_output,
    score,
    write_results,
)
from clusterspace.scenario.build import as_scenario
from clusterspace.scenario.schema import Scenario
from clusterspace.sim.plant import build_session

if TYPE_CHECKING:
    from clusterspace.sim.batch import BatchPlan

__all__ = ["PAPER_FIG7_MSE", "build_session", "demo", "demo_table", "dynamic_metrics", "run",
           "simulate"]

#: The paper's published Fig. 7 "mean square errors" (Sec. VII-B), read as mean squares of the
#: sensed cluster state against the desired one, in m^2 and rad^2 (docs/design.md §4).
PAPER_FIG7_MSE = {"xc": 0.504, "yc": 0.464, "thc": 0.038, "p": 1.589, "q": 1.224, "beta": 0.031}


#: The simulation engines of :func:`simulate`.
ENGINES = ("session", "batch", "auto")
#: Batch plans kept by :func:`simulate` for its batched engine, by scenario (seed aside: a
#: plan serves every seed), most recent last.
_PLANS: dict[str, Any] = {}
_PLANS_KEPT = 8


def simulate(
    scenario: Scenario | str | Path, *, progress: bool = False, seed: int | None = None,
    logs: Path | None = None, engine: str = "session",
) -> tuple[Recording, dict[str, Any], Any]:
    """Simulate a scenario.

    Parameters
    ----------
    scenario : Scenario, str or Path
        Validated scenario, bundled name or TOML path.
    progress : bool
        Show a progress bar on stderr.
    seed : int, optional
        Override the scenario's seed.
    logs : Path, optional
        A folder to stream ``timeseries.csv`` and ``log.mcap`` into as the run goes (memory
        stays bounded by the compact recording, about 0.6 KB a tick for three robots).
    engine : {"session", "batch", "auto"}
        ``"session"`` (the reference): the servo loop of :class:`~clusterspace.loop.Session`
        tick by tick in Python. ``"batch"``: the same loop as one compiled kernel
        (:mod:`clusterspace.sim.batch`, a batch of one run), for a scenario that
        :func:`~clusterspace.sim.batch.batch_support` accepts (else ``ValueError`` saying
        why) and without ``progress`` or ``logs``; some 10x faster in the steady state of a
        process, with the same trajectory, commands and metrics (bit for bit on the machines
        tested), but each held tick's reason only in short (``"no fresh input"``, not which
        robot lacked what) and each tick's compute time the kernel's time shared over the
        ticks. A process's first batched run of a cluster loads the compiled kernel (about
        0.2 s), or compiles it on a machine's first run (tens of seconds). ``"auto"``: the
        batched engine where it applies, else the session.

    Returns
    -------
    rec : Recording
        The run, one row per servo tick.
    metrics : dict
        What ``metrics.json`` holds.
    session : Session
        The (closed) session, for its cluster and parts (the batched engine builds it and
        closes it unstepped: its parts hold their initial state).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {', '.join(map(repr, ENGINES))}, "
                         f"got {engine!r}")
    sc = as_scenario(scenario)
    if seed is not None:
        sc = sc.model_copy(update={"seed": int(seed)})
    if engine != "session":
        if progress or logs is not None:
            if engine == "batch":
                raise ValueError("engine: 'batch' runs without progress or logs; use "
                                 "'session' or 'auto' for a run that streams them")
        else:
            batched = _simulate_batched(sc, strict=engine == "batch")
            if batched is not None:
                return batched
    session = build_session(sc)
    n = sc.n_ticks
    buf = RecordingBuffer(session.cluster.size, capacity=min(n, 4096))  # grows by doubling
    writers: list[Any] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=sc.name, unit="tick", file=sys.stderr, leave=False,
                   mininterval=0.25)
    try:
        if logs is not None:
            from clusterspace.results.outputs import McapLog, TimeseriesCsv

            names = session.command_names
            writers.append(TimeseriesCsv(logs / "timeseries.csv", session.cluster, names))
            writers.append(McapLog(logs / "log.mcap", session.cluster, names,
                                   {"name": sc.name, "source": sc.source, "seed": sc.seed}))
        every = sc.log_every
        for i in range(n):
            tick = session.step()
            buf.append(tick)
            if i % every == 0:
                for w in writers:
                    w.write(tick)
            if bar is not None:
                bar.update(1)
    finally:
        for w in writers:
            w.close()
        if bar is not None:
            bar.close()
        session.close()
    rec, metrics = score(sc, buf, session)
    return rec, dynamic_metrics(sc, metrics, session.plant), session


def _simulate_batched(
    sc: Scenario, *, strict: bool,
) -> tuple[Recording, dict[str, Any], Any] | None:
    """:func:`simulate` of ``sc`` on the batched engine, or None for the session to run it:
    a scenario the engine does not support (``ValueError`` when ``strict``), or a run it
    could not finish (its state left what the kernel handles)."""
    from clusterspace.sim.batch import BatchPlan, batch_support

    key = sc.model_copy(update={"seed": 0}).model_dump_json()
    plan = _PLANS.pop(key, None)
    session = build_session(sc)
    session.close()
    if plan is None:
        why = batch_support(sc, session)
        if why is not None:
            if strict:
                raise ValueError(f"engine: the batched engine cannot run {sc.name!r}: {why}")
            return None
        plan = BatchPlan.build(sc)
    _PLANS[key] = plan  # (re)inserted last: the most recently used
    while len(_PLANS) > _PLANS_KEPT:
        del _PLANS[next(iter(_PLANS))]
    out = plan.run([sc.seed])
    rec = plan.recordings(out)[0]
    if rec is None:
        return None
    rec, metrics = score(sc, rec, session)
    return rec, metrics, session


def dynamic_metrics(sc: Scenario, metrics: dict[str, Any], plant: Any) -> dict[str, Any]:
    """``metrics`` of a run on rigid-body robots (``[dynamics]``), with the actuators' effort
    (:attr:`~clusterspace.sim.dynamic_plant.DynamicPlant.effort`); under a force law the
    robot-space output is a force (``dR_cmd`` holds ``F_r``), so its largest planar size is
    ``max_robot_force_commanded`` (N), not a speed. Other runs' metrics are returned as
    they are."""
    effort = getattr(plant, "effort", None)
    if sc.dynamics is None or effort is None:
        return metrics
    from clusterspace.scenario.sections import FORCE_LAWS

    out = dict(metrics)
    if sc.controller.law in FORCE_LAWS:
        out["max_robot_force_commanded"] = out.pop("max_robot_speed_commanded")
    out["effort"] = {
        "peak": {k: float(v) for k, v in zip(effort["names"], effort["peak"], strict=True)},
        "energy_J": float(effort["energy_J"]),
        "effort_N2s": float(effort["effort_N2s"]),
    }
    return out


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
    sc = as_scenario(scenario)
    out = Path(out_dir)
    tmp = prepare_output(out, force)
    try:
        rec, metrics, session = simulate(sc, progress=progress, seed=seed, logs=tmp)
        if seed is not None:
            sc = sc.model_copy(update={"seed": int(seed)})
        if progress:
            print(f"{sc.name}: plotting", file=sys.stderr, flush=True)
        write_results(tmp, sc, rec, metrics, session, logs=False, plot_rows=PLOT_ROWS)
    except BaseException:
        discard_output(tmp)
        raise
    commit_output(tmp, out)  # outside: a destination that changed meanwhile keeps tmp
    return metrics


# --------------------------------------------------------------------------------- demo
def _fmt(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    if abs(x) < 1e-3 and x != 0:
        return f"{x:.2e}"  # (four decimals would print a small error as 0.0000)
    return f"{x:.4f}" if x < 10 else f"{x:.3g}"


def demo_table(raw: dict, tuned: dict) -> str:
    """The demo's table: like against like.

    ``sensed`` (``mse_estimated`` of the faithful run: raw GPS and compass fixes against the
    desired state) is what the paper measured, so only it is set against the paper's figures.
    ``true`` (``mse_true``: the simulated robots' real state) is set against the faithful
    rerun's true error, the only true error there is to compare with. The tuned run's own
    estimate error is left out: its filter's estimate is not the paper's sensed state, and it
    understates the true error.
    """
    left = f"faithful: paper-fig7 ({raw['controller']}, {raw['estimator']})"
    right = f"tuned: paper-fig7-tuned ({tuned['controller']}, {tuned['estimator']})"
    head1 = f"{'':<12} {'sensed (raw fixes)':^28} | {'true (robots)':^31}"
    head2 = (f"{'var':<5} {'unit':<6} {'paper':>7} {'faithful':>9} {'/paper':>9} |"
             f" {'faithful':>9} {'tuned':>9} {'gain':>9}")
    lines = [
        "Paper Fig. 7 (3 robots on the 10 m circle): mean squares over the scoring window.",
        f"{left}; {right}.",
        "sensed: raw fixes vs desired (as the paper measured); true: the robots vs desired; "
        "gain: faithful/tuned true.",
        head1,
        head2,
        "-" * len(head2),
    ]
    for v, paper in PAPER_FIG7_MSE.items():
        r, u = raw["variables"].get(v, {}), tuned["variables"].get(v, {})
        re_, rt, ut = r.get("mse_estimated"), r.get("mse_true"), u.get("mse_true")
        unit = "m^2" if r.get("unit", "m") == "m" else "rad^2"
        gain = rt / ut if rt is not None and ut else None
        lines.append(
            f"{v:<5} {unit:<6} {paper:>7.3f} {_fmt(re_):>9} "
            f"{_fmt(re_ / paper if re_ is not None else None):>9} | "
            f"{_fmt(rt):>9} {_fmt(ut):>9} {_fmt_gain(gain):>9}"
        )
    return "\n".join(lines)


def _fmt_gain(x: float | None) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.1f}x"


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
        from clusterspace.results.plots import write_comparison_history

        write_comparison_history(tmp / "history.png",  # both runs on shared y-scales
                                 [tmp / "paper-fig7", tmp / "paper-fig7-tuned"],
                                 ["paper-fig7 (faithful)", "paper-fig7-tuned"])
        table = demo_table(metrics["paper-fig7"], metrics["paper-fig7-tuned"])
        (tmp / "table.txt").write_text(table + "\n")
        (tmp / "summary.json").write_text(
            json.dumps({"paper": PAPER_FIG7_MSE, **metrics}, indent=2) + "\n"
        )
    except BaseException:
        discard_output(tmp)
        raise
    commit_output(tmp, out)
    return table, out.resolve()


def simulate_batch(
    scenario: Scenario | str, seeds: list[int], *, plan: BatchPlan | None = None,
) -> list[dict[str, Any]]:
    """The metrics of ``simulate(scenario, seed=s)`` for every seed, batched.

    Parameters
    ----------
    scenario : Scenario or str
        A scenario the batched engine supports
        (:func:`~clusterspace.sim.batch.batch_support`; else ``ValueError``).
    seeds : list of int
        One run each.
    plan : BatchPlan, optional
        The scenario's plan, when the caller keeps one for several batches.

    Returns
    -------
    list of dict
        Each run's metrics, as ``metrics.json`` holds them, in seed order (a run the kernel
        could not finish, see :mod:`clusterspace.sim.batch`, is run on the per-run path).

    Examples
    --------
    >>> from clusterspace.sim import simulate
    >>> m = simulate_batch("paper-fig6", [3, 4])
    >>> m[1]["variables"]["d"]["mse_true"] == simulate("paper-fig6", seed=4)[1][
    ...     "variables"]["d"]["mse_true"]
    True
    """
    from clusterspace.results.run import score
    from clusterspace.sim.batch import BatchPlan, _check_seeds

    seeds = _check_seeds(seeds)
    plan = plan or BatchPlan.build(scenario)
    out = plan.run(seeds)
    ns = SimpleNamespace(cluster=plan.cluster)
    scenarios = [plan.scenario.model_copy(update={"seed": seed}) for seed in seeds]
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    done = [b for b, st in enumerate(out["status"].tolist()) if st == 0]
    if done:
        # the first finished run scored as simulate scores it; the others' metrics in one
        # pass over the batch with the scoring window and settle bands that score took
        first = done[0]
        results[first] = score(scenarios[first], plan.recording(out, first), ns)[1]
        rest = _batch_scores(plan, out, results[first])
        for b in done[1:]:
            results[b] = ({**results[first], "seed": seeds[b], **rest[b]} if rest is not None
                          else score(scenarios[b], plan.recording(out, b), ns)[1])
    for b, sc in enumerate(scenarios):
        if results[b] is None:  # (a run the kernel could not finish)
            results[b] = simulate(sc)[1]
    return results  # type: ignore[return-value]


def _batch_scores(plan: BatchPlan, out: dict[str, Any], first: dict[str, Any]
                  ) -> list[dict[str, Any] | None] | None:
    """The metrics part of :func:`~clusterspace.results.run.score` of every finished run of
    a batch at once, with the scoring arguments read off ``first`` (a finished run's
    ``score``: its scoring window, and the settle band of each variable with a step); None
    when ``first`` holds sections the batch does not compute, or the batch's metrics of
    that run differ from its own (then each run is scored alone)."""
    variables = first.get("variables", {})
    bands = {k: v["settle_band"] for k, v in variables.items() if "step_time" in v}
    window = tuple(first.get("scoring_window", ()))
    if len(window) != 2:
        return None
    rest = plan.metrics(out, window, bool(bands), bands)
    b0 = next(b for b, m in enumerate(rest) if m is not None)
    body = rest[b0]
    if (any(k not in body and isinstance(v, dict | list) for k, v in first.items())
            or json.dumps(body) != json.dumps({k: first.get(k) for k in body})):
        return None
    return rest
