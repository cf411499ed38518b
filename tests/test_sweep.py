"""Monte Carlo sweeps: seeds and a parameter grid, spread over worker processes."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clusterspace.scenario.schema import ScenarioError, load_scenario
from clusterspace.sim import simulate
from clusterspace.sim.sweep import parse_seeds, parse_set, run_sweep, sweep_points, write_sweep
from signals_helpers import sigint_default

SRC = Path(__file__).resolve().parents[1] / "src"


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(SRC)}


def test_seeds_parse_like_ranges_and_lists():
    assert parse_seeds("0:5") == [0, 1, 2, 3, 4]
    assert parse_seeds("10:20:5") == [10, 15]
    assert parse_seeds(" 7, 3 ,9") == [7, 3, 9]
    for bad, what in (("a:b", "expected 'A:B'"), ("5:5", "names no seed"),
                      ("1,1", "a seed twice"), ("-1,2", "0 .. 2**32 - 1"), ("1:2:3:4", "A:B")):
        with pytest.raises(ValueError, match="seeds") as exc:
            parse_seeds(bad)
        assert what in str(exc.value)


def test_set_values_are_read_as_toml_values():
    assert parse_set("controller.kp.p=0.25,1,2.5e-1") == ("controller.kp.p", [0.25, 1, 0.25])
    assert parse_set("estimator.type=raw,\"fused\"") == ("estimator.type", ["raw", "fused"])
    assert parse_set("controller.feedforward=true,false") == ("controller.feedforward",
                                                              [True, False])
    assert parse_set("desired.center=[0, 0],[1.5, 2]") == ("desired.center",
                                                         [[0, 0], [1.5, 2]])
    for bad in ("controller.kp.p", "=1,2", "a..b=1", "x=1,,2", "x="):
        with pytest.raises(ValueError, match="--set"):
            parse_set(bad)


def test_grid_is_every_combination_validated_like_a_file():
    pts = sweep_points("paper-fig7", [("controller.kp.p", [0.3, 0.6]),
                                      ("sensors.gps.cep_m", [0.5, 1.0, 2.0])])
    assert [p.index for p in pts] == list(range(6))
    assert [tuple(p.values.values()) for p in pts] == [
        (0.3, 0.5), (0.3, 1.0), (0.3, 2.0), (0.6, 0.5), (0.6, 1.0), (0.6, 2.0)]
    for p in pts:  # each point is the scenario with exactly its values changed
        assert p.scenario.controller.kp["p"] == p.values["controller.kp.p"]
        assert p.scenario.sensors.gps.cep_m == p.values["sensors.gps.cep_m"]
        assert p.scenario.controller.kp["q"] == load_scenario("paper-fig7").controller.kp["q"]
    # fields joined by + take each value together: one parameter, not a grid
    pts = sweep_points("paper-fig7", [parse_set("controller.kp.p + controller.kp.q=0.2,0.4")])
    assert [p.values for p in pts] == [{"controller.kp.p+controller.kp.q": 0.2},
                                       {"controller.kp.p+controller.kp.q": 0.4}]
    assert [(p.scenario.controller.kp["p"], p.scenario.controller.kp["q"]) for p in pts] == [
        (0.2, 0.2), (0.4, 0.4)]
    # a section the file leaves out is created
    pts = sweep_points("paper-fig7", {"controller.law": ["PD"], "controller.kd.p": [0.1]})
    assert pts[0].scenario.controller.kd["p"] == 0.1
    with pytest.raises(ScenarioError, match=r"controller\.kpp.*unknown key"):
        sweep_points("paper-fig7", {"controller.kpp": [1.0]})
    with pytest.raises(ScenarioError, match=r"duration=.*'abc'.*duration"):
        sweep_points("paper-fig7", {"duration": ["abc"]})
    with pytest.raises(ScenarioError, match="duration is a value, not a section"):
        sweep_points("paper-fig7", {"duration.x": [1.0]})
    with pytest.raises(ScenarioError, match="--seeds"):
        sweep_points("paper-fig7", {"seed": [1, 2]})


def test_parallel_sweep_rows_equal_single_runs_of_the_same_point_and_seed():
    sets = {"duration": [8.0], "controller.kp.p": [0.3, 0.8]}
    res = run_sweep("paper-fig7", [0, 1, 2], sets, workers=2)
    assert res.workers == 2
    assert [(r["point"], r["seed"]) for r in res.rows] == [(p, s) for p in (0, 1)
                                                           for s in (0, 1, 2)]
    assert not any(r["error"] for r in res.rows)
    pts = sweep_points("paper-fig7", sets)
    for r in (res.rows[1], res.rows[5]):
        _, metrics, _ = simulate(pts[r["point"]].scenario, seed=r["seed"])
        for v, m in metrics["variables"].items():  # another process, the same numbers
            assert r[f"variables.{v}.mse_true"] == m["mse_true"]
            assert r[f"variables.{v}.mse_estimated"] == m["mse_estimated"]
        assert r["controller.kp.p"] == pts[r["point"]].values["controller.kp.p"]
    # the gain changes the shape error: the two points are not the same runs
    a = res.column("variables.p.mse_true", 0)
    b = res.column("variables.p.mse_true", 1)
    assert a.shape == b.shape == (3,) and not np.array_equal(a, b)
    s = res.summary()
    assert s["runs"] == 6 and s["failed"] == 0 and s["parameters"] == list(sets)
    st = s["points"][1]["metrics"]["variables.p.mse_true"]
    assert st["runs"] == 3
    assert math.isclose(st["mean"], b.mean()) and math.isclose(st["std"], b.std(ddof=1))
    assert st["min"] <= st["q05"] <= st["q25"] <= st["q50"] <= st["q75"] <= st["q95"] <= st["max"]
    assert math.isclose(st["q50"], float(np.median(b)))


def _same_rows(a: list[dict], b: list[dict]) -> bool:
    """Rows equal key by key and value by value (NaN equal to NaN; lists as JSON has them),
    but for the wall-clock compute times (a batched run's share of its batch's wall time)."""
    def same(x, y):
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            return True
        return json.dumps(x) == json.dumps(y)

    return len(a) == len(b) and all(
        ra.keys() == rb.keys()
        and all(same(ra[k], rb[k]) for k in ra if not k.startswith("compute_time."))
        for ra, rb in zip(a, b, strict=True))


def test_forked_and_spawned_workers_give_the_same_rows(monkeypatch):
    import threading

    sets = {"duration": [6.0], "controller.kp.p": [0.3, 0.8]}
    # a process running another thread spawns its workers (a fork would copy none of it)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        spawned = run_sweep("paper-fig7", [0, 1], sets, workers=2)
    finally:
        stop.set()
        other.join(timeout=30)
    assert spawned.start_method == "spawn"
    # a process of one thread (a fresh one: a test runner may run threads of its own) forks
    script = ("import json, sys; from clusterspace.sim.sweep import run_sweep; "
              f"r = run_sweep('paper-fig7', [0, 1], {sets!r}, workers=2); "
              "json.dump({'start': r.start_method, 'rows': r.rows}, sys.stdout)")
    done = subprocess.run([sys.executable, "-c", script], env=_env(), capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    forked = json.loads(done.stdout)
    assert forked["start"] == "fork"
    assert _same_rows(forked["rows"], spawned.rows)  # (floats through JSON: repr, exact)
    monkeypatch.setenv("CLUSTERSPACE_SWEEP_START", "spawn")
    asked = run_sweep("paper-fig7", [0, 1], sets, workers=2)
    assert asked.start_method == "spawn" and _same_rows(asked.rows, spawned.rows)
    assert run_sweep("paper-fig7", [0], sets, workers=1).start_method == ""


def test_chunks_cover_every_run_once_and_shrink_towards_the_end():
    from clusterspace.sim.sweep import _tasks

    pts = sweep_points("paper-fig7", {"duration": [6.0, 8.0]})
    seeds = list(range(7, 307))
    tasks = _tasks(pts, seeds, 2, 50)
    assert [(p.index, s) for p, c in tasks for s in c] == [(p.index, s) for p in pts
                                                           for s in seeds]
    sizes = [len(c) for _, c in tasks]
    assert max(sizes) == 50 and sizes[-1] <= 4 and sizes[-8:] == sorted(sizes[-8:], reverse=True)
    # a small sweep: one run a chunk, every worker busy
    assert [len(c) for _, c in _tasks(pts[:1], [0, 1, 2], 2, 50)] == [1, 1, 1]


def test_a_painter_started_before_the_runs_writes_the_same_folder(tmp_path):
    from plot_checks import assert_real_picture

    # (in a fresh process of one thread: the painter is forked from it)
    script = ("import sys; from clusterspace.sim.sweep import Painter, run_sweep, write_sweep; "
              "p = Painter.start(); assert p is not None; "
              "r = run_sweep('paper-fig7', [0, 1], {'duration': [6.0], "
              "'controller.kp.beta': [0.25, 0.75]}, workers=1); "
              f"write_sweep(r, {str(tmp_path / 'painted')!r}, painter=p); "
              f"write_sweep(r, {str(tmp_path / 'here')!r})")
    (tmp_path / "painted").mkdir()
    (tmp_path / "here").mkdir()
    done = subprocess.run([sys.executable, "-c", script], env=_env(), capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    a, b = tmp_path / "painted", tmp_path / "here"
    assert {p.name for p in a.iterdir()} == {p.name for p in b.iterdir()}
    for name in ("runs.csv", "summary.json", "scenario.json"):
        assert (a / name).read_text() == (b / name).read_text(), name
    import pyarrow.parquet as pq
    assert pq.read_table(a / "runs.parquet").equals(pq.read_table(b / "runs.parquet"))
    for name in ("sweep.png", "distributions.png"):
        assert_real_picture(a / name)


def test_a_failed_run_is_recorded_and_the_sweep_goes_on(monkeypatch, tmp_path):
    import clusterspace.sim.runner as runner

    real = runner.simulate

    def flaky(sc, seed=None, **kw):
        if seed == 1:
            raise RuntimeError("robot 2 fell over")
        return real(sc, seed=seed, **kw)

    monkeypatch.setattr(runner, "simulate", flaky)
    res = run_sweep("paper-fig7", [0, 1, 2], {"duration": [6.0]}, workers=1, engine="per-run")
    assert [r["error"] for r in res.rows] == ["", "RuntimeError: robot 2 fell over", ""]
    assert "variables.xc.mse_true" in res.rows[0] and "variables.xc.mse_true" not in res.rows[1]
    s = res.summary()
    assert s["failed"] == 1 and s["points"][0]["metrics"]["variables.xc.mse_true"]["runs"] == 2
    write_sweep(res, tmp_path)
    with open(tmp_path / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["error"] for r in rows] == ["", "RuntimeError: robot 2 fell over", ""]
    assert rows[1]["variables.xc.mse_true"] == ""


def test_sweep_command_writes_its_folder(tmp_path):
    from plot_checks import assert_real_picture

    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "clusterspace", "sweep", "paper-fig7", "--out", str(out),
           "--seeds", "0:2", "--set", "duration=8", "--set", "controller.kp.beta=0.25,0.75",
           "--workers", "2", "-q"]
    done = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "4 runs (0 failed)" in done.stdout and "batched engine" in done.stdout
    names = {p.name for p in out.iterdir()}
    assert {"runs.csv", "summary.json", "scenario.json", "sweep.png",
            "distributions.png"} <= names
    with open(out / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["controller.kp.beta"] for r in rows} == {"0.25", "0.75"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == "0:2" and summary["runs"] == 4 and summary["engine"] == "batched"
    for pt in summary["points"]:
        x = [float(r["variables.beta.mse_true"]) for r in rows if int(r["point"]) == pt["point"]]
        assert math.isclose(pt["metrics"]["variables.beta.mse_true"]["mean"], np.mean(x))
    assert_real_picture(out / "sweep.png")
    assert_real_picture(out / "distributions.png")
    # a bad field is refused before anything is written
    bad = subprocess.run([*cmd[:6], str(tmp_path / "bad"), "--set", "controller.kq.p=1"],
                         env=_env(), capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "controller.kq" in bad.stderr
    assert not (tmp_path / "bad").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bad")]


def _children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids = (task / "children").read_text().split()
        out |= {int(k) for k in kids}
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_ctrl_c_ends_a_sweep_its_workers_and_leaves_no_folder(tmp_path):
    out = tmp_path / "sw"
    proc = subprocess.Popen(
        [sys.executable, "-m", "clusterspace", "sweep", "paper-fig7", "--out", str(out),
         "--seeds", "0:400", "--workers", "2", "-q"],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=sigint_default)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while time.monotonic() < deadline and len(workers) < 2:
            workers = {c for c in _children(proc.pid) if _alive(c)}
            time.sleep(0.2)
        assert len(workers) >= 2, "the sweep never started its workers"
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers), "a worker outlived the interrupted sweep"
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".sw")]
