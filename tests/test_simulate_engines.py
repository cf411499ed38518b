"""``simulate``'s engines: the batched engine gives the session's run, and says when it can't."""

from __future__ import annotations

import numpy as np
import pytest

from clusterspace.sim import simulate
from clusterspace.sim.sweep import sweep_points
from metrics_helpers import assert_same_metrics


@pytest.mark.parametrize("engine", ["batch", "auto"])
def test_batched_simulate_gives_the_sessions_run(engine):
    for seed in (None, 3):  # the scenario's seed, then another one from the same kept plan
        ref_rec, ref_metrics, _ = simulate("paper-fig7", seed=seed, engine="session")
        rec, metrics, session = simulate("paper-fig7", seed=seed, engine=engine)
        assert_same_metrics(metrics, ref_metrics)
        for field in ("t", "R_true", "R_hat", "C_hat", "C_true", "C_des", "dC_des", "dR_cmd",
                      "commands", "condition"):
            np.testing.assert_allclose(getattr(rec, field), getattr(ref_rec, field),
                                       rtol=1e-9, atol=1e-12, err_msg=field)
        np.testing.assert_array_equal(rec.held, ref_rec.held)
        np.testing.assert_array_equal(rec.saturated, ref_rec.saturated)
        # reasons in short: the session's reason starts with the batched engine's
        assert rec.held[0] and rec.reasons[0] == "no fresh input"
        assert all(r.startswith(b) for r, b in zip(ref_rec.reasons, rec.reasons, strict=True))
        assert session.cluster.size == rec.R_true.shape[1]
    assert metrics["seed"] == 3
    assert metrics["variables"] != simulate("paper-fig7", engine=engine)[1]["variables"]


def test_auto_runs_an_unsupported_scenario_on_the_session_and_batch_says_why():
    sc = sweep_points("paper-fig7", {"sensors.gps.dropout": [0.2]})[0].scenario
    rec, metrics, _ = simulate(sc, engine="auto")
    ref_rec, ref_metrics, _ = simulate(sc, engine="session")
    assert_same_metrics(metrics, ref_metrics)
    assert rec.reasons == ref_rec.reasons  # the session's own reasons, in full
    with pytest.raises(ValueError, match=r"engine: the batched engine cannot run .*dropout"):
        simulate(sc, engine="batch")


def test_auto_streams_logs_and_progress_through_the_session(tmp_path):
    rec, _, _ = simulate("paper-fig7", engine="auto", logs=tmp_path)
    assert (tmp_path / "timeseries.csv").stat().st_size > 0
    assert rec.reasons[0].startswith("no fresh input: ")  # the session's reasons, in full
    with pytest.raises(ValueError, match="engine: 'batch' runs without progress or logs"):
        simulate("paper-fig7", engine="batch", logs=tmp_path / "x")


def test_an_unknown_engine_is_named_with_the_choices():
    with pytest.raises(ValueError, match=r"engine: expected one of 'session', 'batch', 'auto', "
                                         r"got 'numba'"):
        simulate("paper-fig7", engine="numba")
