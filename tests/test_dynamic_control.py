"""Force-level cluster control in plain closed-loop simulations of the robot dynamics: the
partitioned law decouples the cluster variables, keeps converging with a wrong mass and an
unmodelled current, and the force limits keep the cluster-space direction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clusterspace.control.dynamic_control import (
    DynamicClusterController,
    critically_damped_gains,
    limit_forces,
)
from clusterspace.kinematics import cluster
from clusterspace.models.dynamics import (
    ClusterDynamics,
    Environment,
    otter_usv,
    rotation,
    step,
)


def closed_loop(plant, ctrl, C0, C_des, T, dt=0.05):
    """Simulate ``plant`` (a PlanarBody) under ``ctrl`` from rest at ``C0`` towards the fixed
    setpoint ``C_des``; returns times, cluster states and the applied scales."""
    cl = ctrl.model.cluster
    n = cl.n
    X = np.zeros((n, 6))
    X[:, :3] = cl.inverse(C0).reshape(n, 3)
    ts, Cs, scales = [], [], []
    zero = np.zeros(cl.size)
    for k in range(round(T / dt)):
        R = X[:, :3].ravel()
        dR = np.einsum("nij,nj->ni", rotation(X[:, 2]), X[:, 3:]).ravel()
        u = ctrl.step(R, dR, C_des, zero, zero, dt)
        ts.append(k * dt)
        Cs.append(ctrl.last["C"])
        scales.append(ctrl.last["scale"])
        X = step(plant, X, u, dt, substeps=5)
    return np.array(ts), np.array(Cs), np.array(scales)


def excursions(cl, Cs, C0, index):
    """Largest excursion of every variable but ``index`` from its start (angles wrapped)."""
    dev = Cs - C0
    dev[:, cl.angle_mask] = (dev[:, cl.angle_mask] + np.pi) % (2 * np.pi) - np.pi
    others = [i for i in range(cl.size) if i != index]
    return {cl.cluster_vars[i]: float(np.abs(dev[:, i]).max()) for i in others}


# Boats headed obliquely to the cluster's lines: a shape change needs surge and sway, whose
# masses and drags differ, so a model-free law bends the motion into the other variables.
CASES = [("line2", np.array([1.0, -2.0, 0.5, 0.8, -0.6, 5.0]), "d", 2.0),
         ("triangle3", np.array([1.0, -2.0, 0.3, 0.7, -0.5, 1.1, 8.0, 8.0, 1.2]), "p", 2.0)]


@pytest.mark.parametrize(("name", "C0", "var", "size"), CASES, ids=[c[0] for c in CASES])
def test_partitioned_law_decouples_a_shape_step_and_the_transpose_law_does_not(
        name, C0, var, size, capsys):
    cl = cluster(name)
    boat = otter_usv(fully_actuated=True)
    dyn = ClusterDynamics(cl, boat)
    k = cl.index(var)
    C_des = C0.copy()
    C_des[k] += size
    figures = {}
    for law in ("partitioned", "jacobian_transpose"):
        ctrl = DynamicClusterController(dyn, law, bandwidth=0.4)
        _ts, Cs, scales = closed_loop(boat, ctrl, C0, C_des, T=30.0)
        exc = excursions(cl, Cs, C0, k)
        figures[law] = dict(worst=max(exc.values()) / size, final_error=float(
            abs(Cs[-1, k] - C_des[k])), min_scale=float(scales.min()), excursions=exc)
    print(json.dumps({name: figures}, indent=1))
    part, jt = figures["partitioned"], figures["jacobian_transpose"]
    assert part["final_error"] < 0.01 * size  # it got there
    assert part["worst"] < 0.02  # and moved nothing else by 2 % of the step
    assert jt["worst"] > 2 * part["worst"]  # the model-free law couples more


def test_partitioned_law_converges_with_30_percent_mass_error_in_a_cross_current():
    cl = cluster("line2")
    plant = otter_usv(fully_actuated=True, environment=Environment(current=[0.0, 0.3]))
    believed = ClusterDynamics(cl, otter_usv(fully_actuated=True).with_(mass_scale=1.3))
    C0 = np.array([0, 0, 0, 0, 0, 5.0])
    C_des = np.array([0, 0, 0, 0, 0, 7.0])
    ctrl = DynamicClusterController(believed, "partitioned", bandwidth=0.4, integral=True)
    ts, Cs, scales = closed_loop(plant, ctrl, C0, C_des, T=60.0)
    err = np.abs(Cs - C_des)
    err[:, cl.angle_mask] = np.abs((Cs - C_des + np.pi) % (2 * np.pi) - np.pi)[:, cl.angle_mask]
    late = ts > 45.0
    print(f"mass +30 %, 0.3 m/s current: final errors {err[-1].round(4).tolist()}, "
          f"largest after 45 s {err[late].max():.4f}, smallest scale {scales.min():.2f}")
    assert err[late].max() < 0.02  # every variable within 2 cm / 0.02 rad for the last 15 s
    # without integral action the unmodelled current leaves a steady offset
    ctrl_pd = DynamicClusterController(believed, "partitioned", bandwidth=0.4)
    _, Cs_pd, _ = closed_loop(plant, ctrl_pd, C0, C_des, T=60.0)
    assert np.abs(Cs_pd[-1, :2] - C_des[:2]).max() > 5 * err[-1, :2].max()


def test_force_limits_scale_the_whole_force_vector():
    cl = cluster("line2")
    boat = otter_usv(fully_actuated=True)
    dyn = ClusterDynamics(cl, boat)
    C = np.array([0, 0, 0.4, 0.2, -0.1, 5.0])
    R = cl.inverse(C)
    F_c = np.array([3000.0, -500.0, 800.0, 10.0, -20.0, 1500.0])  # far beyond the limits
    u, F_applied, scale = limit_forces(dyn, R, dyn.robot_forces(C, F_c))
    assert 0 < scale < 1
    lo, hi = boat.actuation.lower, boat.actuation.upper
    assert (u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()
    assert np.isclose(np.abs(u / hi).max(), 1.0)  # one actuator exactly at its limit
    np.testing.assert_allclose(dyn.cluster_forces(C, F_applied), scale * F_c, rtol=1e-9)


def test_gains_are_critically_damped_and_bad_bandwidths_are_named():
    Kp, Kv, Ki = critically_damped_gains([0.5, 2.0], 2)
    np.testing.assert_allclose(Kv**2, 4 * Kp)  # double pole
    assert not Ki.any()
    Kp, Kv, Ki = critically_damped_gains(1.0, 3, integral=True)
    # (s + 1)^3 = s^3 + 3 s^2 + 3 s + 1
    assert (Kv.tolist(), Kp.tolist(), Ki.tolist()) == ([3.0] * 3, [3.0] * 3, [1.0] * 3)
    with pytest.raises(ValueError, match="bandwidth"):
        critically_damped_gains(-1.0, 3)
    with pytest.raises(ValueError, match="law"):
        DynamicClusterController(ClusterDynamics(cluster("line2"), otter_usv()), "pid")


def test_the_example_in_the_docs_prints_what_the_docs_say():
    import re
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "dynamics.md").read_text()
    section = text.split("## 6. Example", 1)[1].split("\n## ", 1)[0]
    code, printed = re.findall(r"```(?:python)?\n(.*?)```", section, re.S)[:2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(root / "src")}, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout == printed


def test_faults_stop_and_silence_rigid_body_robots_as_they_do_kinematic_ones():
    """``[[faults]]`` on a scenario with ``[dynamics]``: the stopped robot's commands are
    zero from its fault time on (its velocity loop brakes it to rest), the silent one's
    measurements stop coming, and the others go on as commanded."""
    from clusterspace.scenario import Scenario, load_scenario
    from clusterspace.sim import build_plant
    from clusterspace.sim.dynamic_plant import DynamicPlant

    d = load_scenario("rovers-3-dynamic").model_dump(mode="json")
    d["faults"] = [{"t": 1.0, "robot": 1, "kind": "stop"},
                   {"t": 1.0, "robot": 2, "kind": "silent"}]
    plant = build_plant(Scenario.model_validate(d))
    assert isinstance(plant, DynamicPlant) and plant.mode == "velocity"
    cmd = np.zeros((plant.n, len(plant.command_names)))
    cmd[:, 0] = 0.3  # every robot asked to drive ahead
    heard: dict[int, list[float]] = {0: [], 1: [], 2: []}
    t, dt = 0.0, 0.05
    while t < 6.0 - 1e-9:
        plant.actuate(t, cmd)
        plant.advance(t + dt)
        t += dt
        for mm in plant.sense(t):
            robots = getattr(mm, "robot", None)
            for r in np.atleast_1d(robots):
                heard[int(r)].append(float(mm.t))
    speed = np.linalg.norm(plant.true_velocities()[:, :2], axis=1)
    assert speed[0] < 0.02 and speed[1] > 0.25 and speed[2] > 0.25
    assert heard[1] and max(heard[1]) < 1.0  # silent from t = 1 s on
    assert max(heard[0]) > 5.5 and max(heard[2]) > 5.5  # the others still report
    with pytest.raises(ValueError, match=r"faults\.0\.robot: expected a robot index in 0\.\.2"):
        DynamicPlant(plant.body, plant.true_poses(), [], np.random.default_rng(0),
                     faults=[(1.0, 3, "stop")])
