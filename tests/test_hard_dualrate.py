"""Dual-rate control: J^-1 at one fifth of the servo rate on paper-fig7."""

from __future__ import annotations

import numpy as np

import clusterspace as cs
from clusterspace.control import ClusterController, Gains


def fig7(k: int):
    from clusterspace.scenario.schema import load_scenario
    from clusterspace.sim.runner import simulate

    sc = load_scenario("paper-fig7")
    sc = sc.model_copy(update={"controller": sc.controller.model_copy(
        update={"jacobian_every": k})})
    _, metrics, session = simulate(sc)
    return metrics["variables"], session


def test_dual_rate_one_fifth_keeps_fig7_errors_within_10_percent():
    full, s1 = fig7(1)
    fifth, s5 = fig7(5)
    assert s5.controller.jacobian_every == 5 and s1.controller.jacobian_every == 1
    for v in ("xc", "yc", "thc", "p", "q", "beta"):
        # the paper's figure of merit: mean squares of the sensed state against the desired
        est = fifth[v]["mse_estimated"] / full[v]["mse_estimated"]
        assert abs(est - 1) <= 0.10, (v, est)
        # the true state, one seed (benchmarks/dual_rate.py averages seeds: within 10%)
        true = fifth[v]["mse_true"] / full[v]["mse_true"]
        assert abs(true - 1) <= 0.15, (v, true)


def test_held_inverse_is_reused_between_updates():
    cl = cs.cluster("triangle3")
    calls = []

    class Counting:
        name = "counting"

        def evaluate(self, cluster, C):
            calls.append(C.copy())
            return cluster.inverse_jacobian(C), float(cluster.condition(C))

    ctrl = ClusterController(cl, gains=Gains(kp={"xc": 1.0}), inverse=Counting(),
                             jacobian_every=5)
    st = ctrl.initial_state()
    C = np.array([0, 0, 0, 0, 0, 0, 10, 10, 1.5])
    east = np.eye(9)[0]
    for k in range(12):
        C[0] = 0.1 * k
        _, st, _ = ctrl.step(st, C, C + east, None, 0.1)
    assert len(calls) == 3 and [c[0] for c in calls] == [0.0, 0.5, 1.0]
