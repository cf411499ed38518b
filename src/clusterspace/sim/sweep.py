"""Monte Carlo sweeps: one scenario over many seeds and a grid of parameter values.

A sweep is a list of *grid points* (one value for each swept scenario field, every
combination of the ``--set`` lists) times a list of seeds. A sweep's row for ``(point,
seed)`` holds exactly the metrics that :func:`~clusterspace.sim.simulate` of the scenario with
that point's values and that seed gives (what ``clusterspace run`` with the same scenario and
``--seed`` writes).

Two engines run them. The **batched** engine (:mod:`clusterspace.sim.batch`) advances a chunk
of runs of one grid point together in one compiled loop, calling the per-run path's own
kernels, with the same random streams: the same numbers, many times faster. It covers the
scenarios :func:`~clusterspace.sim.batch.batch_support` accepts (the bundled paper scenarios
among them); any other grid point runs on the **per-run** engine (one
:func:`~clusterspace.sim.simulate` a run), with a note saying why (``engine="auto"``, the
default; :attr:`SweepResult.engines` and ``summary.json`` record which ran each point). The
chunks are spread over worker processes (one per core by default); results come back as they
finish, and a run that fails is recorded with its error instead of ending the sweep.

Outputs (:func:`write_sweep`, atomically like ``clusterspace run``): ``runs.csv`` (one row a
run: point, seed, the swept values, every scalar metric; also ``runs.parquet`` when pyarrow
is installed), ``summary.json`` (per grid point and metric: runs, mean, std, quantiles),
``sweep.png`` (each variable's true mean square error against each swept parameter: seed
mean, quartile band and every run) and ``distributions.png`` (each variable's true mean square
error over the runs, one histogram per grid point).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import signal
import sys
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.scenario.build import as_scenario
from clusterspace.scenario.schema import Scenario, ScenarioError, parse_scenario

__all__ = ["Painter", "SweepPoint", "SweepResult", "parse_seeds", "parse_set", "run_sweep",
           "sweep_points", "write_sweep"]

#: Quantiles in ``summary.json``.
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
_MAX_SEEDS = 1_000_000


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"A:B"`` (A to B - 1, like a Python range), ``"A:B:S"`` or ``"1,5,9"``.

    Examples
    --------
    >>> parse_seeds("0:4"), parse_seeds("3,1,7"), parse_seeds("0:10:5")
    ([0, 1, 2, 3], [3, 1, 7], [0, 5])
    """
    text = text.strip()
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            seeds = list(range(*parts))
        else:
            seeds = [int(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise ValueError(f"seeds: expected 'A:B' (A to B-1), 'A:B:STEP' or a comma list of "
                         f"integers, got {text!r}") from None
    if not seeds:
        raise ValueError(f"seeds: {text!r} names no seed")
    if len(seeds) > _MAX_SEEDS:
        raise ValueError(f"seeds: {len(seeds)} seeds, more than the {_MAX_SEEDS} allowed")
    bad = [s for s in seeds if not 0 <= s < 2**32]
    if bad:
        raise ValueError(f"seeds: expected seeds in 0 .. 2**32 - 1, got {bad[0]}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: {text!r} names a seed twice")
    return seeds


def _value(token: str) -> Any:
    """A ``--set`` value as TOML reads it (``0.5``, ``true``, ``"raw"``, ``[1, 2]``); a bare
    word is a string."""
    token = token.strip()
    try:
        return tomllib.loads(f"v = {token}")["v"]
    except tomllib.TOMLDecodeError:
        return token


def parse_set(text: str) -> tuple[str, list[Any]]:
    """A ``--set`` argument, ``"dotted.path=v1,v2,..."``, as the field's path and its values.

    Values are read as TOML values; commas inside brackets or quotes do not split. Fields
    joined by ``+`` take each value together (one swept parameter, not a grid).

    Examples
    --------
    >>> parse_set("controller.kp.p=0.3,0.5")
    ('controller.kp.p', [0.3, 0.5])
    >>> parse_set("estimator.type=raw,fused")
    ('estimator.type', ['raw', 'fused'])
    >>> parse_set("desired.center=[0, 0],[1, 2]")
    ('desired.center', [[0, 0], [1, 2]])
    >>> parse_set("controller.kp.p + controller.kp.q=0.5,1")
    ('controller.kp.p+controller.kp.q', [0.5, 1])
    """
    path, eq, values = text.partition("=")
    path = path.strip()
    if not eq or not path or any(not p for f in path.split("+") for p in f.strip().split(".")):
        raise ValueError(f"--set {text!r}: expected FIELD=V1,V2,... with FIELD a dotted "
                         "scenario field such as controller.kp.p (or fields joined by +)")
    path = "+".join(f.strip() for f in path.split("+"))
    tokens, depth, quote, cur = [], 0, "", ""
    for ch in values:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            tokens.append(cur)
            cur = ""
            continue
        cur += ch
    tokens.append(cur)
    if any(not t.strip() for t in tokens):
        raise ValueError(f"--set {text!r}: an empty value (expected FIELD=V1,V2,...)")
    return path, [_value(t) for t in tokens]


def _assign(data: dict[str, Any], path: str, value: Any) -> None:
    for field_ in path.split("+"):
        _assign_one(data, field_, value)


def _assign_one(data: dict[str, Any], path: str, value: Any) -> None:
    keys = path.split(".")
    node = data
    for i, k in enumerate(keys[:-1]):
        nxt = node.get(k)
        if nxt is None:
            nxt = node[k] = {}
        if not isinstance(nxt, dict):
            raise ScenarioError(f"--set {path}: {'.'.join(keys[:i + 1])} is a value, not a "
                                "section")
        node = nxt
    node[keys[-1]] = value


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep's grid: the swept fields' values and the scenario they make."""

    index: int
    values: dict[str, Any]
    scenario: Scenario


def sweep_points(scenario: Scenario | str | Path,
                 sets: Mapping[str, Sequence[Any]] | Iterable[tuple[str, Sequence[Any]]] = ()
                 ) -> list[SweepPoint]:
    """Every combination of the swept values (the first field varies slowest), each applied to
    ``scenario`` and validated like a scenario file.

    Raises
    ------
    ScenarioError
        Naming the ``--set`` field and value that make an invalid scenario.

    Examples
    --------
    >>> pts = sweep_points("paper-fig7", {"controller.kp.p": [0.3, 0.6], "duration": [20.0]})
    >>> [(p.index, p.values["controller.kp.p"], p.scenario.controller.kp["p"]) for p in pts]
    [(0, 0.3, 0.3), (1, 0.6, 0.6)]
    """
    sc = as_scenario(scenario)
    items = list(sets.items() if isinstance(sets, Mapping) else sets)
    paths = [p for p, _ in items]
    if "seed" in {f for p in paths for f in p.split("+")}:
        raise ScenarioError("--set seed: the seeds of a sweep are given by --seeds")
    if len(set(paths)) != len(paths):
        raise ScenarioError(f"--set: a field is swept twice ({paths})")
    base = sc.model_dump(mode="json")
    out = []
    for k, combo in enumerate(itertools.product(*[list(v) for _, v in items])):
        data = json.loads(json.dumps(base))
        values = dict(zip(paths, combo, strict=True))
        for path, v in values.items():
            _assign(data, path, v)
        try:
            point = parse_scenario(data, sc.source)
        except ScenarioError as exc:
            what = ", ".join(f"{p}={v!r}" for p, v in values.items())
            raise ScenarioError(f"--set {what}: {exc}") from None
        out.append(SweepPoint(k, values, point))
    return out


def _flatten(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, float]:
    """The scalar numbers of a metrics dict as ``{"variables.xc.mse_true": ...}``."""
    out: dict[str, float] = {}
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        elif isinstance(v, bool):
            out[key] = float(v)
        elif isinstance(v, int | float) and key != "seed":
            out[key] = float(v)
        elif v is None and key.startswith("variables."):
            out[key] = math.nan  # (a metric without a value this run, e.g. no settling)
    return out


#: The engines of :func:`run_sweep` (``"ray"``: the ``"auto"`` engine's chunks on a Ray
#: cluster, :mod:`clusterspace.sim.ray_engine`).
ENGINES = ("auto", "batched", "per-run", "ray")

#: Batched plans built in this process, by scenario JSON (a worker builds each point's once).
_PLANS: dict[str, Any] = {}
#: Grid points' scenarios parsed in this process, by scenario JSON.
_SCENARIOS: dict[str, Scenario] = {}


def _plan(scenario_json: str, sc: Scenario) -> tuple[Any, str]:
    """The batched plan of a grid point, or None and why the batched engine cannot run it."""
    if scenario_json not in _PLANS:
        from clusterspace.sim.batch import BatchPlan

        try:
            _PLANS[scenario_json] = (BatchPlan.build(sc), "")
        except ValueError as exc:
            _PLANS[scenario_json] = (None, str(exc))
    return _PLANS[scenario_json]


def _run_chunk(scenario_json: str, point: int, seeds: Sequence[int], engine: str = "auto"
               ) -> tuple[list[dict[str, Any]], str]:
    """Simulate one grid point for ``seeds`` (in a worker process): one row per run, and the
    engine that ran them (``"batched"``, or ``"per-run"`` with why, after a colon)."""
    from clusterspace.sim.runner import simulate

    sc = _SCENARIOS.get(scenario_json)
    if sc is None:  # (validated once a process, not once a chunk)
        sc = _SCENARIOS[scenario_json] = parse_scenario(json.loads(scenario_json), "<sweep>")
    used = "per-run"
    if engine in ("auto", "batched"):
        plan, why = _plan(scenario_json, sc)
        if plan is None:
            if engine == "batched":
                raise ValueError(f"--engine batched: {why}")
            used = f"per-run: {why}"
        else:
            from clusterspace.sim.runner import simulate_batch

            try:
                results = simulate_batch(sc, [int(s) for s in seeds], plan=plan)
            except Exception as exc:  # the runs one by one say which failed, and why
                used = f"per-run: the batch failed ({type(exc).__name__}: {exc})"
            else:
                rows = []
                for s, metrics in zip(seeds, results, strict=True):
                    row: dict[str, Any] = {"point": point, "seed": int(s), "error": ""}
                    row.update(_flatten(metrics))
                    rows.append(row)
                return rows, "batched"
    rows = []
    for s in seeds:
        row = {"point": point, "seed": int(s), "error": ""}
        try:
            _, metrics, _ = simulate(sc, seed=int(s))
            row.update(_flatten(metrics))
        except Exception as exc:  # recorded, and the sweep goes on (KeyboardInterrupt ends it)
            row["error"] = f"{type(exc).__name__}: {exc}"
        rows.append(row)
    return rows, used


@dataclass
class SweepResult:
    """A sweep's runs and what they were: :func:`run_sweep`'s result.

    ``rows`` holds one dict a run (``point``, ``seed``, ``error``, the swept values, every
    scalar metric), ordered by point then seed.
    """

    scenario: Scenario
    points: list[SweepPoint]
    seeds: list[int]
    rows: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 1
    engines: dict[int, str] = field(default_factory=dict)
    """The engine that ran each grid point: ``"batched"``, or ``"per-run"`` (with why the
    batched engine did not, after a colon)."""
    ray_address: str = ""
    """The Ray cluster that ran the chunks (``engine="ray"``); empty: local processes."""
    start_method: str = ""
    """How the local worker processes were started: ``"fork"`` (from this process, once it
    had loaded the engines), ``"spawn"`` (fresh processes) or empty (no worker processes)."""

    @property
    def parameters(self) -> list[str]:
        """The swept fields, in grid order."""
        return list(self.points[0].values) if self.points else []

    def column(self, name: str, point: int | None = None) -> np.ndarray:
        """One metric (or swept value) over the runs (of one grid point), NaN where absent."""
        return np.array([float(r.get(name, math.nan)) for r in self.rows
                         if point is None or r["point"] == point], dtype=float)

    def summary(self) -> dict[str, Any]:
        """What ``summary.json`` holds: per grid point and metric, the count of runs with a
        value, mean, std (ddof 1), min, max and :data:`QUANTILES`."""
        metrics = sorted({k for r in self.rows for k in r
                          if k not in ("point", "seed", "error") and k not in self.parameters})
        points = []
        for p in self.points:
            rows = [r for r in self.rows if r["point"] == p.index]
            stats = {}
            for m in metrics:
                x = np.array([r.get(m, math.nan) for r in rows], dtype=float)
                x = x[np.isfinite(x)]
                if not x.size:
                    stats[m] = {"runs": 0}
                    continue
                q = np.quantile(x, QUANTILES)
                stats[m] = {"runs": int(x.size), "mean": float(x.mean()),
                            "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
                            "min": float(x.min()), "max": float(x.max()),
                            **{f"q{round(100 * a):02d}": float(v)
                               for a, v in zip(QUANTILES, q, strict=True)}}
            points.append({"point": p.index, "parameters": p.values, "runs": len(rows),
                           "failed": sum(1 for r in rows if r["error"]),
                           "engine": self.engines.get(p.index, ""), "metrics": stats})
        return {"scenario": self.scenario.name, "source": self.scenario.source,
                "parameters": self.parameters, "seeds": _seed_text(self.seeds),
                "runs": len(self.rows), "failed": sum(1 for r in self.rows if r["error"]),
                "workers": self.workers, "wall_s": self.wall_s, "engine": self.engine,
                "ray_address": self.ray_address, "points": points}

    @property
    def engine(self) -> str:
        """The engine of the whole sweep: ``"batched"``, ``"per-run"`` or ``"mixed"``."""
        kinds = {e.partition(":")[0] for e in self.engines.values()}
        return kinds.pop() if len(kinds) == 1 else ("mixed" if kinds else "")


def _seed_text(seeds: list[int]) -> str | list[int]:
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}:{seeds[-1] + 1}"
    return seeds


def _tasks(points: list[SweepPoint], seeds: list[int], workers: int, most: int
           ) -> list[tuple[SweepPoint, list[int]]]:
    """The sweep's chunks of runs, ``(point, seeds)`` in order: each a quarter of the runs
    left per worker, at most ``most`` and at least a few, so that they shrink towards the
    end and the workers finish together (the last chunks a few runs, not one worker's last
    ``most`` runs while the others wait)."""
    left = len(points) * len(seeds)
    least = min(4, math.ceil(left / (4 * workers)))  # (a few runs: a chunk's own cost)
    tasks = []
    for p in points:
        i = 0
        while i < len(seeds):
            size = max(least, min(most, math.ceil(left / (4 * workers))))
            tasks.append((p, seeds[i:i + size]))
            i += size
            left -= len(tasks[-1][1])
    return tasks


def run_sweep(
    scenario: Scenario | str | Path,
    seeds: Sequence[int] | None = None,
    sets: Mapping[str, Sequence[Any]] | Iterable[tuple[str, Sequence[Any]]] = (),
    *,
    workers: int | None = None,
    progress: bool = False,
    on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
    engine: str = "auto",
    ray_address: str | None = None,
) -> SweepResult:
    """Run every grid point of ``sets`` for every seed.

    Parameters
    ----------
    scenario : Scenario, str or Path
        Validated scenario, bundled name or TOML path.
    seeds : sequence of int, optional
        The seeds of each grid point (default: the scenario's own seed only).
    sets : mapping or pairs of (dotted field, values)
        The swept fields (:func:`sweep_points`); none: one grid point, the scenario as it is.
    workers : int, optional
        Worker processes (default: one per core, at most one per chunk of runs); 1 runs
        everything in this process. With ``engine="ray"``: the tasks in flight that the
        chunk size is made for (default: the cluster's CPUs).
    progress : bool
        A progress bar on stderr (runs done, rate, time left).
    on_rows : callable, optional
        Called in this process with each batch of finished rows as they arrive.
    engine : {"auto", "batched", "per-run", "ray"}
        ``"auto"``: the batched engine where it supports the grid point, else the per-run
        engine (a note on stderr with ``progress`` says why); ``"batched"``: a point it does
        not support is a ``ValueError``; ``"per-run"``: one ``simulate`` a run; ``"ray"``:
        ``"auto"``'s chunks as tasks on the Ray cluster at ``ray_address``
        (:mod:`clusterspace.sim.ray_engine`), the same rows.
    ray_address : str, optional
        The Ray cluster of ``engine="ray"`` (``HOST:PORT``; default: ``RAY_ADDRESS``). None
        and no ``RAY_ADDRESS`` is a :class:`~clusterspace.sim.ray_engine.RayAddressError`
        (a sweep never starts a cluster); a process already connected by ``ray.init`` uses
        its cluster.

    Returns
    -------
    SweepResult

    Examples
    --------
    >>> res = run_sweep("paper-fig7", seeds=[0, 1], sets={"duration": [6.0]}, workers=1,
    ...                 engine="per-run")  # (the batched engine's rows are the same)
    >>> [(r["point"], r["seed"], r["duration"], r["error"]) for r in res.rows]
    [(0, 0, 6.0, ''), (0, 1, 6.0, '')]
    """
    sc = as_scenario(scenario)
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    seeds = [sc.seed] if seeds is None else [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    points = sweep_points(sc, sets)
    n_runs = len(points) * len(seeds)
    on_ray, connected = engine == "ray", False
    if on_ray:
        from clusterspace.sim import ray_engine

        ray_address, connected = ray_engine.connect(ray_address)
        engine = "auto"  # (what each task runs; the rows are the local engine's)
    try:
        return _sweep(sc, points, seeds, n_runs, workers, progress, on_rows, engine,
                      ray_address if on_ray else None)
    finally:
        if connected:
            import ray

            ray.shutdown()


def _sweep(sc: Scenario, points: list[SweepPoint], seeds: list[int], n_runs: int,
           workers: int | None, progress: bool,
           on_rows: Callable[[list[dict[str, Any]]], None] | None, engine: str,
           ray_address: str | None) -> SweepResult:
    """:func:`run_sweep` once its arguments are checked (and a Ray cluster connected)."""
    import time

    # chunks small enough to keep every worker busy and the bar moving, large enough that a
    # worker's process start-up is paid once per many runs
    if workers is None:
        if ray_address is not None:
            from clusterspace.sim.ray_engine import cluster_cpus

            workers = cluster_cpus()
        else:
            workers = os.cpu_count() or 1
    workers = int(workers)
    if workers < 1:
        raise ValueError(f"workers: expected at least 1, got {workers}")
    # (a batched chunk of 50 paper-fig7 runs takes about a second: the bar still moves)
    tasks = _tasks(points, seeds, workers, 25 if engine == "per-run" else 50)
    workers = min(workers, len(tasks))
    result = SweepResult(sc, points, seeds, workers=workers, ray_address=ray_address or "")
    t0 = time.perf_counter()
    # local workers start before the progress bar: forked ones must not inherit its thread
    pool = _Workers(tasks, workers, engine) if ray_address is None and workers > 1 else None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_runs, desc=f"sweep {sc.name}", unit="run", file=sys.stderr,
                   mininterval=0.25)
        if ray_address is not None:
            bar.write(f"sweep {sc.name}: {len(tasks)} task(s) on the Ray cluster at "
                      f"{ray_address}", file=sys.stderr)
    rows: list[dict[str, Any]] = []

    def take(got: list[dict[str, Any]], point: SweepPoint, used: str) -> None:
        before = result.engines.get(point.index)
        if used and (before is None or (used != before and used != "batched")):
            # (a per-run chunk of a batched point, its batch having failed, says why)
            result.engines[point.index] = used
            if progress:
                what = f"point {point.index}" if len(points) > 1 else sc.name
                note = ("batched engine (runs advanced together, compiled)" if used == "batched"
                        else f"per-run engine ({used.partition(': ')[2] or 'asked for'})")
                (bar.write if bar is not None else print)(f"sweep {what}: {note}",
                                                          file=sys.stderr)
        for r in got:
            r.update({k: v for k, v in point.values.items()})
        rows.extend(got)
        if on_rows is not None:
            on_rows(got)
        if bar is not None:
            bar.update(len(got))

    try:
        if ray_address is not None:
            from clusterspace.sim.ray_engine import run_on_ray

            run_on_ray(tasks, take, _run_chunk, engine)
        elif workers == 1:
            for p, chunk in tasks:
                got, used = _run_chunk(p.scenario.model_dump_json(), p.index, chunk, engine)
                take(got, p, used)
        else:
            result.start_method = pool.start_method
            pool.collect(take)
    finally:
        if pool is not None:
            pool.close()
        if bar is not None:
            bar.close()
    result.wall_s = time.perf_counter() - t0
    order = {s: i for i, s in enumerate(seeds)}
    result.rows = sorted(rows, key=lambda r: (r["point"], order[r["seed"]]))
    return result


#: Threads a fork may leave behind: the command line's Ctrl-C watchdog
#: (:func:`clusterspace.cli.interrupt_watchdog`) waits on its own socket and holds no lock
#: a worker takes.
_FORK_SAFE_THREADS = frozenset({"clusterspace-interrupt"})


def _fork_ok() -> bool:
    """Whether workers may be forked from this process: a platform with ``fork`` and no
    thread running here but the main one (and :data:`_FORK_SAFE_THREADS`): a fork copies no
    other thread, nor frees the locks they hold, so a process with other threads gets
    spawned workers instead."""
    import multiprocessing
    import threading

    others = [t for t in threading.enumerate()
              if t is not threading.main_thread() and t.name not in _FORK_SAFE_THREADS]
    return ("fork" in multiprocessing.get_all_start_methods()
            and threading.current_thread() is threading.main_thread() and not others
            and os.environ.get("CLUSTERSPACE_SWEEP_START", "") != "spawn")


def _warm(tasks: list[tuple[SweepPoint, list[int]]], engine: str) -> None:
    """Load in this process what every forked worker needs: the modules of both engines and
    the first grid point's batched plan with its batch loop's machine code (numba's compiled
    kernels load once here, not once per worker; the other points' plans are built by the
    workers, in parallel)."""
    import clusterspace.sim.runner  # noqa: F401 (the per-run engine's modules)

    if engine in ("auto", "batched") and tasks:
        p = tasks[0][0]
        plan, _ = _plan(p.scenario.model_dump_json(), p.scenario)
        if plan is not None:
            plan.load()  # (its machine code: loaded at its first call, else in each worker)


class _Workers:
    """The tasks on ``workers`` local processes that take them from one queue; results are
    taken as they finish (:meth:`collect`).

    The workers are forked once this process has loaded the engines and the first grid
    point's plan (:func:`_warm`), so they start at once, sharing its compiled kernels; when
    forking is not safe (:func:`_fork_ok`) they are spawned, fresh processes that load
    everything themselves. ``CLUSTERSPACE_SWEEP_START=spawn`` asks for spawned ones.

    A plain pool of processes and queues rather than ``ProcessPoolExecutor``: on Ctrl-C (or
    any exception here) the workers are terminated and the queues abandoned at once, where an
    executor's shutdown can wait forever on workers killed half way.
    """

    def __init__(self, tasks: list[tuple[SweepPoint, list[int]]], workers: int,
                 engine: str = "auto") -> None:
        import multiprocessing

        self.tasks = tasks
        self.finished = False  # (every task's rows taken: the queues are drained)
        self.procs: list[Any] = []
        forked = _fork_ok()
        if forked:
            _warm(tasks, engine)
        self.start_method = "fork" if forked else "spawn"
        ctx = multiprocessing.get_context(self.start_method)
        self.todo: Any = ctx.Queue()
        self.done: Any = ctx.Queue()
        self.procs = [ctx.Process(target=_worker, args=(self.todo, self.done), daemon=True,
                                  name=f"clusterspace-sweep-{w}") for w in range(workers)]
        # the workers start with SIGINT blocked (inherited through fork and exec), so a
        # Ctrl-C during their start-up cannot interrupt their imports half way; here it waits
        # and is delivered after (they ignore it once started: the sweep's own process ends
        # them)
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            for proc in self.procs:
                proc.start()
        except BaseException:
            self.close(terminate=True)
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        # (queued once the workers are started: the queue's feeder thread starts with the
        # first item, and a fork must not find it running)
        for k, (p, chunk) in enumerate(tasks):
            self.todo.put((k, p.scenario.model_dump_json(), p.index, chunk, engine))
        for _ in range(workers):
            self.todo.put(None)  # one stop sign each

    def collect(self, take: Callable[[list[dict[str, Any]], SweepPoint, str], None]) -> None:
        """Every task's rows, given to ``take`` as they arrive."""
        import queue as queues

        try:
            remaining = len(self.tasks)
            while remaining:
                try:
                    k, rows, used = self.done.get(timeout=0.5)
                except queues.Empty:
                    if not any(proc.is_alive() for proc in self.procs):
                        codes = [proc.exitcode for proc in self.procs]
                        raise RuntimeError(
                            f"sweep: every worker process ended with {remaining} chunk(s) of "
                            f"runs not done (exit codes {codes})") from None
                    continue
                if isinstance(rows, BaseException):
                    raise rows  # (an engine asked for that cannot run a point)
                take(rows, self.tasks[k][0], used)
                remaining -= 1
            self.finished = True
        except BaseException:
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        """End the workers (at once with ``terminate``, or when their tasks are not all
        done) and close the queues."""
        terminate = terminate or not self.finished
        for proc in self.procs:
            if terminate and proc.pid is not None:
                proc.terminate()
        for proc in self.procs:
            if proc.pid is None:
                continue
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
        for q in (self.todo, self.done):
            q.close()
            if terminate:
                q.cancel_join_thread()  # (never wait at exit to flush what no one will read)
            else:
                q.join_thread()  # (every item was read: its feeder thread ends at once)
        self.procs = []


def _worker(todo: Any, done: Any) -> None:
    """A sweep worker: runs chunks from ``todo`` until its stop sign, results to ``done``."""
    _ignore_interrupts()
    while True:
        item = todo.get()
        if item is None:
            return
        k, scenario_json, point, seeds, engine = item
        try:
            done.put((k, *_run_chunk(scenario_json, point, seeds, engine)))
        except ValueError as exc:  # --engine batched on a point it does not support
            done.put((k, exc, ""))


def _ignore_interrupts() -> None:
    """A worker's start: Ctrl-C in a terminal reaches the whole process group, and the
    sweep's own process ends the workers (no traceback from each of them)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.set_wakeup_fd(-1)  # (a forked worker's signals are not the command's watchdog's)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # (now ignored, not held)


def write_sweep(result: SweepResult, folder: str | Path, painter: Painter | None = None
                ) -> None:
    """Write a sweep's ``runs.csv`` (and ``runs.parquet`` with pyarrow), ``summary.json``,
    ``sweep.png`` and ``distributions.png`` into ``folder`` (which must exist).

    With a ``painter`` (:class:`Painter`, started before the sweep ran), its process writes
    the plots and ``runs.parquet`` while this one writes the rest; else the plots are drawn
    in processes forked here, where forking is safe (:func:`_fork_ok`), or one after the
    other, here."""
    folder = Path(folder)
    if painter is not None:
        painter.draw(result, folder)
        try:
            _write_tables(result, folder, parquet=False)
            painter.wait()
        finally:
            painter.close()
        return
    plots = [(_plot_sweep, folder / "sweep.png"),
             (_plot_distributions, folder / "distributions.png")]
    painters = _start_plots(result, plots) if _fork_ok() else []
    try:
        _write_tables(result, folder)
        if not painters:
            for plot, path in plots:
                plot(result, path)
        for proc, (_, path) in zip(painters, plots, strict=False):
            proc.join()
            if proc.exitcode:
                raise RuntimeError(f"sweep: drawing {path.name} failed (its process ended "
                                   f"with exit code {proc.exitcode}; its error is above)")
    finally:
        for proc in painters:
            if proc.is_alive():
                proc.terminate()
                proc.join()


class Painter:
    """A process, forked before a sweep runs, that draws its plots and writes its
    ``runs.parquet`` once given the result (:func:`write_sweep`).

    It imports matplotlib and pyarrow (a second or more) on the core that this process
    leaves idle while it loads the engines, instead of after the runs; given the result, it
    draws ``distributions.png`` in a process forked from it (sharing those imports) and
    ``sweep.png`` and ``runs.parquet`` itself, while this process writes the other tables.
    Use :meth:`start` (None where forking is not safe: :func:`_fork_ok`) and always
    :meth:`close` (a ``try``/``finally``), which ends the process if it still runs.
    """

    def __init__(self) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        self._conn, theirs = ctx.Pipe()
        # (not a daemon: a daemon may not start the process of its second plot; ended by
        # close, or on its own when this process dies)
        self.proc = ctx.Process(target=_paint, args=(theirs, os.getpid()), daemon=False,
                                name="clusterspace-sweep-plots")
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # (as the workers: see there)
        try:
            self.proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
            theirs.close()

    @classmethod
    def start(cls) -> Painter | None:
        """A painter, or None where forking is not safe here (then :func:`write_sweep` draws
        the plots itself)."""
        return cls() if _fork_ok() else None

    def draw(self, result: SweepResult, folder: Path) -> None:
        """Send the result and the folder to draw into."""
        self._conn.send((result, str(folder)))

    def wait(self) -> None:
        """Wait until the plots and ``runs.parquet`` are written; ``RuntimeError`` if they
        failed (their error is above, on stderr)."""
        self.proc.join()
        if self.proc.exitcode:
            raise RuntimeError("sweep: drawing its plots failed (their process ended with exit "
                               f"code {self.proc.exitcode}; its error is above)")

    def close(self) -> None:
        """End the process if it still runs, and close its pipe."""
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self._conn.close()


def _paint(conn: Any, parent: int) -> None:
    """The painter's process (:class:`Painter`) of the sweep's process ``parent``."""
    import multiprocessing

    _ignore_interrupts()
    # (imported here, while the sweep's process loads the engines)
    import matplotlib.figure
    import matplotlib.ticker  # noqa: F401

    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        pass
    try:
        while not conn.poll(0.5):
            if os.getppid() != parent:  # (the sweep's process died: no result will come)
                return
        got = conn.recv()
    except EOFError:  # (the sweep ended before its result)
        return
    result, folder = got
    folder = Path(folder)
    ctx = multiprocessing.get_context("fork")
    other = ctx.Process(target=_draw, args=(_plot_distributions, result,
                                            folder / "distributions.png"), daemon=True,
                        name="clusterspace-sweep-distributions")
    other.start()
    try:
        _plot_sweep(result, folder / "sweep.png")
        _write_parquet(result, folder)
    finally:
        other.join()
    if other.exitcode:
        raise RuntimeError(f"sweep: drawing distributions.png failed (exit code "
                           f"{other.exitcode}; its error is above)")


def _start_plots(result: SweepResult, plots: list[tuple[Callable[..., None], Path]]
                 ) -> list[Any]:
    """Each plot drawn in a process forked from this one (they share ``result`` and the
    imported matplotlib: its figure module, not pyplot, which a file's plot does not need),
    while this one writes the tables: on two cores the plots take the time of the longer
    one, not of both."""
    import multiprocessing

    # (imported once here, not in each plot's process)
    import matplotlib.figure
    import matplotlib.ticker  # noqa: F401

    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_draw, args=(plot, result, path), daemon=True,
                         name=f"clusterspace-sweep-{path.stem}") for plot, path in plots]
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # (as the workers: see there)
    try:
        for proc in procs:
            proc.start()
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    return procs


def _draw(plot: Callable[..., None], result: SweepResult, path: Path) -> None:
    """A plot's process: draw it (a Ctrl-C ends it through the sweep's own process)."""
    _ignore_interrupts()
    plot(result, path)


def _columns(result: SweepResult) -> list[str]:
    """The tables' columns: point, seed, the swept fields, error, then every metric."""
    head = ["point", "seed", *result.parameters, "error"]
    return head + sorted({k for r in result.rows for k in r} - set(head))


def _write_tables(result: SweepResult, folder: Path, parquet: bool = True) -> None:
    """``runs.csv`` (and ``runs.parquet``, with ``parquet``), ``summary.json`` and
    ``scenario.json``."""
    cols = _columns(result)
    with open(folder / "runs.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in result.rows:
            w.writerow([_cell(r.get(c, "")) for c in cols])
    if parquet:
        _write_parquet(result, folder)
    (folder / "summary.json").write_text(json.dumps(result.summary(), indent=2) + "\n")
    (folder / "scenario.json").write_text(result.scenario.model_dump_json(indent=2))


def _write_parquet(result: SweepResult, folder: Path) -> None:
    """``runs.parquet``, the rows of ``runs.csv``, where pyarrow is installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    cols = _columns(result)
    table = pa.table({c: [_cell(r.get(c)) for r in result.rows] for c in cols})
    pq.write_table(table, folder / "runs.parquet")


def _cell(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, list | dict) else v


def _variables(result: SweepResult) -> list[str]:
    keys = {k for r in result.rows for k in r}
    names = []
    for k in sorted(keys):
        if k.startswith("variables.") and k.endswith(".mse_true"):
            names.append(k[len("variables."):-len(".mse_true")])
    order = {v: i for i, v in enumerate(result.scenario.controlled or [])}
    return sorted(names, key=lambda v: (order.get(v, len(order)), v))


def _label(path: str) -> str:
    """A swept field's axis label: joined fields with their common section once
    (``controller.kp.{p,q,beta}``)."""
    fields = path.split("+")
    if len(fields) == 1:
        return path
    heads = {f.rpartition(".")[0] for f in fields}
    if len(heads) == 1 and "" not in heads:
        return f"{heads.pop()}.{{{','.join(f.rpartition('.')[2] for f in fields)}}}"
    return " + ".join(fields)


def _plain_log_labels(axis: Any, values: np.ndarray) -> None:
    """A log axis labelled in plain numbers (``0.02``, ``1e-05``) rather than matplotlib's
    default ``10^k`` mathtext: the same ticks, without the mathtext parser, which took most
    of the time of writing a sweep's plots (seconds per plot). Over ``values`` spanning a
    decade or more, minor ticks at 2 and 5 times each power of ten only, not at every digit:
    each tick is its own line and text, and they were most of the time of drawing a plot of
    many runs."""
    from matplotlib.ticker import LogFormatter, LogLocator

    class PlainLog(LogFormatter):  # LogFormatter's choice of ticks to label, written %.3g
        def __call__(self, x: float, pos: int | None = None) -> str:
            return f"{x:.3g}" if super().__call__(x, pos) else ""

    axis.set_major_formatter(PlainLog(labelOnlyBase=False))
    axis.set_minor_formatter(PlainLog(labelOnlyBase=False, minor_thresholds=(1, 0.4)))
    v = values[np.isfinite(values) & (values > 0)]
    if v.size and v.max() >= 10 * v.min():
        axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))


def _margins(fig: Any) -> None:
    """Fixed margins in inches around a figure's grid of axes (room for the tick labels, axis
    labels and title at the plots' font sizes) instead of ``tight_layout``, which measures
    every label's text, two-thirds of the time of drawing a sweep's plot."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.8 / w, right=1 - 0.15 / w, bottom=0.5 / h, top=1 - 0.6 / h,
                        wspace=0.35, hspace=0.6)


def _plot_sweep(result: SweepResult, path: Path) -> None:
    """Each variable's true MSE against each swept numeric parameter: every run, and the seed
    mean (with its quartile band when nothing else is swept) of each combination of the other
    swept values, one line each; with nothing numeric swept, against the seed."""
    from matplotlib.figure import Figure

    variables = _variables(result)
    params = [p for p in result.parameters  # numeric and swept over more than one value
              if all(isinstance(pt.values[p], int | float) and not isinstance(pt.values[p], bool)
                     for pt in result.points)
              and len({pt.values[p] for pt in result.points}) > 1] or ["seed"]
    fig = Figure(figsize=(4.6 * len(params), 2.4 * max(1, len(variables))))
    axes = fig.subplots(len(variables) or 1, len(params), squeeze=False)
    for i, v in enumerate(variables):
        for j, p in enumerate(params):
            ax = axes[i][j]
            y = result.column(f"variables.{v}.mse_true")
            x = result.column(p)
            ax.plot(x, y, ".", color="0.7", ms=2.5, label="runs")
            if p != "seed":
                others = [o for o in result.parameters if o != p]
                groups: dict[tuple, list[SweepPoint]] = {}
                for pt in result.points:
                    groups.setdefault(tuple(repr(pt.values[o]) for o in others), []).append(pt)
                for g, (key, pts) in enumerate(list(groups.items())[:6]):
                    xs = np.array([pt.values[p] for pt in pts], dtype=float)
                    ys = [result.column(f"variables.{v}.mse_true", pt.index) for pt in pts]
                    ys = [q[np.isfinite(q)] for q in ys]
                    keep = [k for k, q in enumerate(ys) if q.size]
                    xs, ys = xs[keep], [ys[k] for k in keep]
                    order = np.argsort(xs)
                    xs, ys = xs[order], [ys[k] for k in order]
                    if not ys:
                        continue
                    if len(groups) == 1:
                        ax.fill_between(xs, [np.quantile(q, 0.25) for q in ys],
                                        [np.quantile(q, 0.75) for q in ys], color="C0",
                                        alpha=0.25, label="quartiles")
                    label = ", ".join(f"{_label(o)}={k}" for o, k in zip(others, key,
                                                                          strict=True))
                    ax.plot(xs, [q.mean() for q in ys], "-o", color=f"C{g}", ms=3.5,
                            label=f"seed mean{': ' + label if label else ''}")
                xv = x[np.isfinite(x)]
                if xv.size and xv.min() > 0 and xv.max() / xv.min() >= 10:
                    ax.set_xscale("log")  # (values spread over decades, as gains and noises)
                    _plain_log_labels(ax.xaxis, xv)
            if np.nanmin(y, initial=np.inf) > 0:
                ax.set_yscale("log")
                _plain_log_labels(ax.yaxis, y)
            ax.set_xlabel(_label(p))
            ax.set_ylabel(f"{v} MSE true")
            ax.grid(alpha=0.3)
    if variables:
        for j in range(len(params)):
            axes[0][j].legend(fontsize=6)
    fig.suptitle(f"sweep of {result.scenario.name}: {len(result.rows)} runs")
    _margins(fig)
    fig.savefig(path, dpi=90)


def _plot_distributions(result: SweepResult, path: Path) -> None:
    """Each variable's true MSE over the runs, a histogram per grid point."""
    from matplotlib.figure import Figure

    variables = _variables(result)
    cols = min(3, max(1, len(variables)))
    rows = max(1, math.ceil(len(variables) / cols))
    fig = Figure(figsize=(4.2 * cols, 2.6 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for k, v in enumerate(variables):
        ax = axes[k // cols][k % cols]
        for p in result.points[:8]:  # (more than 8 overlaid histograms read as noise)
            y = result.column(f"variables.{v}.mse_true", p.index)
            y = y[np.isfinite(y)]
            if y.size:
                label = ", ".join(f"{a}={b}" for a, b in p.values.items()) or "all runs"
                # (one filled outline a histogram: drawn as one patch, not one a bin)
                ax.hist(y, bins=min(30, max(5, y.size // 4)), histtype="stepfilled",
                        alpha=0.5, label=label)
        ax.set_xlabel(f"{v} MSE true")
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    for k in range(len(variables), rows * cols):
        axes[k // cols][k % cols].axis("off")
    if variables:
        axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{result.scenario.name}: distribution over {len(result.seeds)} seeds")
    _margins(fig)
    fig.savefig(path, dpi=90)
