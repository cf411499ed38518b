"""The batched simulator against the per-run path: the same runs, seed by seed."""

from __future__ import annotations

import numpy as np
import pytest

from clusterspace.models.robots import DifferentialDriveRobot, diff_drive_command_kernel
from clusterspace.sim import simulate
from clusterspace.sim.batch import BatchPlan, batch_support
from clusterspace.sim.runner import simulate_batch
from clusterspace.sim.sweep import run_sweep, sweep_points
from metrics_helpers import assert_same_metrics


def _point(name: str, **values):
    return sweep_points(name, {k.replace("__", "."): [v] for k, v in values.items()})[0].scenario


@pytest.mark.parametrize("name", ["paper-fig7", "paper-fig6", "paper-fig7-tuned",
                                  "paper-fig6-tuned"])
def test_batched_runs_equal_simulate_seed_by_seed(name):
    seeds = [0, 5, 11]
    plan = BatchPlan.build(name)
    out = plan.run(seeds)
    assert not out["status"].any()
    recs = plan.recordings(out)
    batched = simulate_batch(name, seeds, plan=plan)
    for seed, rec, metrics in zip(seeds, recs, batched, strict=True):
        ref_rec, ref_metrics, _ = simulate(name, seed=seed)
        assert metrics["seed"] == seed
        assert_same_metrics(metrics, ref_metrics)
        # the whole trajectory, tick by tick: truth, estimate, command, holds
        for field in ("t", "R_true", "R_hat", "C_hat", "C_true", "C_des", "dR_cmd", "commands",
                      "condition"):
            np.testing.assert_allclose(getattr(rec, field), getattr(ref_rec, field),
                                       rtol=1e-9, atol=1e-12, err_msg=field)
        np.testing.assert_array_equal(rec.held, ref_rec.held)
        np.testing.assert_array_equal(rec.saturated, ref_rec.saturated)
        assert rec.held.any() and not rec.held.all()  # (the start is held: nothing seen yet)
    # different seeds are different runs
    assert batched[0]["variables"] != batched[1]["variables"]


def test_holds_mid_run_reset_the_controller_as_the_session_does():
    # GPS at 0.9 Hz against a 1 s age limit: the raw estimate goes stale every few fixes
    sc = _point("paper-fig7", sensors__gps__rate_hz=0.9, duration=30.0)
    seeds = [2, 3]
    out = BatchPlan.build(sc).run(seeds)
    held = out["reason"] != 0
    assert held[:, 20:].any()  # held again after the start
    for seed, metrics in zip(seeds, simulate_batch(sc, seeds), strict=True):
        ref = simulate(sc, seed=seed)[1]
        assert ref["held_ticks"] > 5
        assert_same_metrics(metrics, ref)


def test_fused_estimator_with_staggered_compass_and_gains_swept_equals_simulate():
    sc = _point("paper-fig7-tuned", duration=20.0, controller__kp__p=0.4,
                estimator__params__q_xy=2e-3)
    for seed, metrics in zip([1, 9], simulate_batch(sc, [1, 9]), strict=True):
        assert_same_metrics(metrics, simulate(sc, seed=seed)[1])


def test_a_run_the_kernel_cannot_finish_is_rerun_on_the_per_run_path(monkeypatch):
    import clusterspace.sim.batch as batch

    sc = _point("paper-fig7-tuned", duration=8.0)
    # a fused history ring of 4 slots runs short in the first seconds
    monkeypatch.setattr(batch, "_HISTORY_SLOTS", 4)
    plan = BatchPlan.build(sc)
    out = plan.run([4])
    assert out["status"].tolist() == [batch._HISTORY_FULL]
    assert plan.recordings(out) == [None]
    assert_same_metrics(simulate_batch(sc, [4], plan=plan)[0], simulate(sc, seed=4)[1])


def test_adapter_kernel_equals_the_differential_drive_command_on_random_batches():
    rng = np.random.default_rng(3)
    robot = DifferentialDriveRobot(5, lookahead=0.4)
    for _ in range(50):
        pose = rng.uniform(-4, 4, (5, 3))
        dR = rng.normal(0, 2, 15)
        dR[rng.integers(0, 15)] = np.inf if rng.random() < 0.3 else dR[0]
        out = np.empty((5, 2))
        diff_drive_command_kernel(pose, dR, 0.4, out)
        np.testing.assert_array_equal(out, robot.command(pose, dR))


def test_support_names_what_the_batched_engine_does_not_run():
    assert batch_support("paper-fig7") is None
    assert batch_support("paper-fig6") is None
    assert batch_support("paper-fig7-tuned") is None
    assert "dropout" in batch_support(_point("paper-fig7", sensors__gps__dropout=0.2))
    assert "latency" in batch_support(_point("paper-fig7", sensors__compass__latency_s=0.1))
    with pytest.raises(ValueError, match=r"batched engine: sensors\.gps: latency, dropout"):
        BatchPlan.build(_point("paper-fig7", sensors__gps__dropout=0.2))


def test_unsupported_point_falls_back_to_the_per_run_engine_with_its_reason(capsys):
    sets = {"sensors.gps.dropout": [0.0, 0.3], "duration": [6.0]}
    res = run_sweep("paper-fig7", [0, 1], sets, workers=1, progress=True)
    assert res.engines[0] == "batched"
    assert res.engines[1].startswith("per-run: ") and "dropout" in res.engines[1]
    assert res.engine == "mixed" and res.summary()["points"][1]["engine"] == res.engines[1]
    err = capsys.readouterr().err
    assert "point 0: batched engine" in err and "point 1: per-run engine" in err
    pts = sweep_points("paper-fig7", sets)
    for r in res.rows:
        ref = simulate(pts[r["point"]].scenario, seed=r["seed"])[1]
        for v, m in ref["variables"].items():
            assert r[f"variables.{v}.mse_true"] == pytest.approx(m["mse_true"], rel=1e-9)
    with pytest.raises(ValueError, match=r"--engine batched: batched engine: sensors\.gps"):
        run_sweep("paper-fig7", [0], sets, workers=1, engine="batched")
    with pytest.raises(ValueError, match="engine: expected one of auto, batched, per-run"):
        run_sweep("paper-fig7", [0], engine="gpu")


def test_a_redundant_cluster_sweeps_on_the_per_run_engine_saying_why():
    """A redundant shape cluster is not the batched engine's: the sweep runs it one simulate
    a run (the same rows), its note naming the cluster; ``engine="batched"`` refuses it."""
    sets = {"cluster": ["triangle3_redundant"], "duration": [3.0]}
    sc = sweep_points("triangle-through-singularity", sets)[0].scenario
    why = batch_support(sc)
    assert why.startswith("cluster triangle3_redundant: redundant (12 cluster variables for 9")
    assert "square clusters" in why
    res = run_sweep("triangle-through-singularity", [0, 1], sets, workers=1)
    assert res.engines[0] == f"per-run: batched engine: {why}"
    assert [r["error"] for r in res.rows] == ["", ""]
    for r in res.rows:
        ref = simulate(sc, seed=r["seed"])[1]
        for v, m in ref["variables"].items():
            assert r[f"variables.{v}.mse_true"] == pytest.approx(m["mse_true"], rel=1e-9)
    with pytest.raises(ValueError, match="--engine batched: batched engine: cluster "
                                         "triangle3_redundant: redundant"):
        run_sweep("triangle-through-singularity", [0], sets, workers=1, engine="batched")


def test_bad_seeds_are_refused_naming_the_seed():
    with pytest.raises(ValueError, match=r"seeds: expected integers in 0 \.\. 2\*\*32 - 1"):
        simulate_batch("paper-fig6", [1, -3])
    with pytest.raises(ValueError, match="seeds: expected at least one seed"):
        simulate_batch("paper-fig6", [])


def _same(a, b) -> bool:
    """Equal values, NaN equal to NaN, dicts key by key in the same order."""
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return type(a) is type(b) and a == b


@pytest.mark.filterwarnings("ignore:Mean of empty slice")  # (the run with no estimate)
@pytest.mark.parametrize(("name", "duration"), [("paper-fig7", 12.0), ("paper-fig6", 60.0)])
def test_batch_metrics_of_a_batch_equal_each_runs_own_metrics_exactly(name, duration):
    from clusterspace.results.metrics import compute_metrics
    from clusterspace.scenario.schema import RegulationConfig

    plan = BatchPlan.build(_point(name, duration=duration))
    sc = plan.scenario
    out = plan.run([0, 1, 2, 3])
    # gaps in one run's estimate (its finite values are averaged alone), none at all in
    # another's: rows of other counts than the rest
    out["C_hat"][1, 40:200:3] = np.nan
    var = sc.controlled[0]
    out["C_hat"][2, :, plan.cluster.index(var)] = np.nan
    stepped = isinstance(sc.desired, RegulationConfig) and bool(sc.desired.steps)
    window = (sc.scoring.start, float(plan.args["t_tick"][-1]))
    bands = {v: 0.5 for v in sc.controlled[:1]}  # (one given band, the others' default)
    got = plan.metrics(out, window, stepped, bands)
    for b, rec in enumerate(plan.recordings(out)):
        own = compute_metrics(rec, plan.cluster, sc.controlled, window, stepped=stepped,
                              settle_band=bands)
        assert _same(got[b], own), b
    assert got[2]["variables"][var]["mse_estimated"] is None
    assert got[0]["variables"] != got[1]["variables"]
    if stepped:
        assert any("settling_time" in v for v in got[0]["variables"].values())
    # a run to redo has no metrics here; the others are the same
    out["status"][3] = 2
    again = plan.metrics(out, window, stepped, bands)
    assert again[3] is None and all(_same(again[b], got[b]) for b in range(3))


def test_loading_the_batch_loop_gives_the_runs_own_machine_code():
    plan = BatchPlan.build(_point("paper-fig7", duration=8.0))
    plan.load()
    loaded = list(plan.kernel.overloads)
    assert len(loaded) == 1
    plan.run([0, 1])
    assert list(plan.kernel.overloads) == loaded  # (no second signature compiled)
