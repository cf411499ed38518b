"""Robots leaving and joining a running cluster (docs/membership.md): the re-expression at a
switch, its bumpless transfer, detection (by command, silent, stuck), joining, the bundled
``five-lose-one`` scenario's convergence, and bad input.

Every run here is a real simulation (the scenario's plant, sensors, estimator and controller);
nothing waits on wall-clock time.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from importlib import resources

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.base import wrap_angle
from clusterspace.control.membership import (
    LossDetector,
    ReexpressedMotion,
    check_keep,
    map_between,
    subcluster,
    subset_gains,
)
from clusterspace.kinematics.planar import PlanarCluster
from clusterspace.loop.membership import Membership, member_fault
from clusterspace.scenario import parse_scenario
from clusterspace.scenario.schema import ScenarioError
from clusterspace.sim import build_session, simulate

#: The README's convergence tolerance: over the scoring window every controlled variable of
#: the members' cluster stays within this of its desired value (true state).
TOL_LENGTH_M = 0.3
TOL_ANGLE_RAD = math.radians(5.0)


def bundled(name: str = "five-lose-one") -> dict:
    text = (resources.files("clusterspace.scenario") / "scenarios" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def scenario(**changes):
    """five-lose-one with top-level keys replaced (None deletes one)."""
    data = copy.deepcopy(bundled())
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        else:
            data[k] = v
    return parse_scenario(data, "<test>")


def noise_free(data: dict) -> dict:
    data["sensors"] = {"gps": {"rate_hz": 5.0, "cep_m": 0.0},
                       "compass": {"rate_hz": 10.0, "sigma_deg": 0.0}}
    return data


def worst_errors(rec, session, start):
    """Largest true error over ``t >= start`` of each controlled variable the members' cluster
    has (SI; angles wrapped)."""
    cl, active = session.cluster, session.membership.cluster
    sc = session.scenario
    win = rec.t >= start - 1e-9
    out = {}
    for name in sc.controlled:
        if name not in active.cluster_vars:
            continue
        j = cl.index(name)
        e = rec.C_true[win, j] - rec.C_des[win, j]
        if cl.angle_mask[j]:
            e = wrap_angle(e)
        out[name] = float(np.nanmax(np.abs(e)))
    return out


def assert_converged(rec, session, start):
    worst = worst_errors(rec, session, start)
    assert worst, "no controlled variable scored"
    cl = session.cluster
    bad = {k: v for k, v in worst.items()
           if v > (TOL_ANGLE_RAD if cl.angle_mask[cl.index(k)] else TOL_LENGTH_M)}
    assert not bad, f"outside the tolerance: {bad}"


# ----------------------------------------------------------------------------- the scenario
def test_five_lose_one_detaches_the_stopped_robot_and_the_four_carry_on():
    rec, metrics, session = simulate("five-lose-one")
    m = session.membership
    assert m.members == (0, 1, 3, 4)
    assert isinstance(m.cluster, PlanarCluster) and m.cluster.n == 4
    (ev,) = m.events
    assert ev.robot == 3 and ev.action == "leave" and ev.why.startswith("robot 3: stuck")
    assert 30.0 < ev.t < 36.0  # found within the 5 s window after it stopped at 30 s
    assert_converged(rec, session, sc_start := session.scenario.scoring.start)
    # metrics.json says the same
    mm = metrics["membership"]
    assert mm["members"] == [1, 2, 4, 5]
    assert mm["events"][0]["robot"] == 3 and mm["events"][0]["members"] == [1, 2, 4, 5]
    assert set(mm["max_abs_error_true"]) == set(worst_errors(rec, session, sc_start))
    # robot 3 is commanded zero once detached and stays where it stopped
    after = rec.t >= ev.t - 1e-9
    assert np.all(rec.commands[after, 2] == 0.0)
    assert np.any(rec.commands[(rec.t > 20) & (rec.t < 29), 2] != 0.0)
    stopped = rec.R_true[(rec.t >= 32.0), 6:8]
    assert np.ptp(stopped, axis=0).max() < 1e-3  # at rest (its velocity loop decays)
    # the others keep driving east: the members' centroid covers 0.3 m/s
    j = session.cluster.index("xc")
    late = rec.t >= 50.0
    speed = np.polyfit(rec.t[late], rec.C_true[late, j], 1)[0]
    assert speed == pytest.approx(0.3, rel=0.05)
    # nothing held the loop after the start
    assert not rec.held[rec.t > 2.0].any()


def test_the_record_keeps_the_whole_layout_across_the_switch():
    rec, _, session = simulate(scenario(duration=40.0, scoring={"start": 35.0}))
    cl = session.cluster
    (ev,) = session.membership.events
    after = rec.t >= ev.t - 1e-9
    assert rec.C_hat.shape[1] == cl.size == 15 and rec.R_true.shape[1] == 15
    gone = [cl.index(v) for v in ("phi5", "u4", "v4")]  # planar(4) has none of them
    assert np.isnan(rec.C_des[after][:, gone]).all()
    assert np.isfinite(rec.C_des[~after][:, gone]).all()
    # C_true after the switch is planar(4) of the four members' true poses
    k = int(np.flatnonzero(after)[5])
    four = session.membership.cluster
    R = rec.R_true[k].reshape(5, 3)[[0, 1, 3, 4]].ravel()
    C4 = four.forward(R)
    for name in four.cluster_vars:
        assert rec.C_true[k, cl.index(name)] == pytest.approx(C4[four.index(name)], abs=1e-9)


# ----------------------------------------------------------------------------- bumpless
def test_the_switch_is_bumpless_for_the_robots_that_stay():
    data = noise_free(copy.deepcopy(bundled()))
    data["duration"] = 38.0
    data["scoring"] = {"start": 35.0}
    rec, _, session = simulate(parse_scenario(data, "<noise-free>"))
    (ev,) = session.membership.events
    k = int(np.searchsorted(rec.t, ev.t - 1e-9))  # the first tick on planar(4)
    keep = [0, 1, 3, 4]
    cmd = rec.commands[:, keep]
    jump = np.abs(np.diff(cmd, axis=0)).max(axis=(1, 2))  # jump[i]: tick i to i + 1
    before = jump[k - 30:k - 1].max()  # the tick-to-tick change in the 3 s before
    assert jump[k - 1] <= 1.05 * before + 1e-9
    assert jump[k - 1] < 0.02  # m/s, rad/s: no kick
    # the desired robot poses of those that stay are continuous: the base cluster's INVKIN
    # before, planar(4)'s after, apart by one tick's motion (0.3 m/s * 0.1 s)
    base, four = session.cluster, session.membership.cluster
    R_before = base.inverse(rec.C_des[k - 1]).reshape(5, 3)[keep]
    C4 = np.array([rec.C_des[k, base.index(v)] for v in four.cluster_vars])
    R_after = four.inverse(C4).reshape(4, 3)
    assert np.abs(R_after[:, :2] - R_before[:, :2]).max() < 0.3 * 0.1 + 1e-6
    # so are their robot-space errors
    e_before = rec.R_true[k - 1].reshape(5, 3)[keep, :2] - R_before[:, :2]
    e_after = rec.R_true[k].reshape(5, 3)[keep, :2] - R_after[:, :2]
    assert np.abs(e_after - e_before).max() < 0.01


def test_the_controller_state_carries_over_through_robot_space():
    from clusterspace.control.membership import carry_state

    five = cs.cluster("planar", n=5)
    R = np.array([[6.0 * np.cos(a), 6.0 * np.sin(a), 0.3 * a]
                  for a in np.linspace(0, 2 * np.pi, 6)[:-1]]).ravel()
    keep = (0, 1, 3, 4)
    four = subcluster(five, keep)
    M = map_between(five, tuple(range(5)), four, keep, R)
    # an error that is a small robot-space displacement of the kept robots maps exactly
    dR = np.zeros(15)
    dR[[0, 1, 3, 4, 9, 10, 12, 13]] = [0.01, -0.02, 0.015, 0.005, -0.01, 0.02, 0.0, -0.01]
    e5 = five.forward(R + dR) - five.forward(R)
    e4 = four.forward(R.reshape(5, 3)[list(keep)].ravel() + dR.reshape(5, 3)[list(keep)].ravel()
                      ) - four.forward(R.reshape(5, 3)[list(keep)].ravel())
    assert np.abs(M @ e5 - e4).max() < 1e-3
    ctrl5 = cs.control.ClusterController(five, gains=cs.control.Gains(kp=dict.fromkeys(
        five.cluster_vars, 0.5), ki=dict.fromkeys(five.cluster_vars, 0.1)))
    ctrl4 = cs.control.ClusterController(four, gains=cs.control.Gains(kp=dict.fromkeys(
        four.cluster_vars, 0.5), ki=dict.fromkeys(four.cluster_vars, 0.1)))
    state = ctrl5.initial_state()
    C = five.forward(R)
    for _ in range(3):
        _, state, _ = ctrl5.step(state, C, five.forward(R + dR), np.zeros(15), 0.1)
    moved = carry_state(state, ctrl4.initial_state(), M)
    assert moved.integral == pytest.approx(M @ state.integral)
    assert moved.e_prev == pytest.approx(M @ state.e_prev)
    assert moved.tick == state.tick and moved.inverse_jacobian is None
    assert carry_state(state, ctrl4.initial_state(), None).e_prev is None


# ----------------------------------------------------------------------------- detection
def test_a_robot_detached_by_command_leaves_at_that_tick():
    data = copy.deepcopy(bundled())
    data.pop("faults")
    data["duration"] = 40.0
    data["membership"]["events"] = [{"t": 12.0, "robot": 1, "action": "leave"}]
    data["scoring"] = {"start": 25.0}
    rec, _, session = simulate(parse_scenario(data, "<by command>"))
    (ev,) = session.membership.events  # no false loss of a robot that is healthy
    assert ev.t == pytest.approx(12.0) and ev.robot == 1 and ev.why == "scheduled"
    assert session.membership.members == (1, 2, 3, 4)
    assert np.all(rec.commands[rec.t >= 12.0 - 1e-9, 0] == 0.0)
    assert_converged(rec, session, 25.0)


def test_detach_from_the_session_api_takes_effect_on_the_next_tick():
    session = build_session(scenario(faults=None))
    m = session.membership
    for _ in range(50):
        session.step()
    m.detach(4, "operator")
    rec = session.step()
    assert m.members == (0, 1, 2, 3) and m.events[-1].why == "operator"
    assert m.events[-1].t == pytest.approx(5.0) and rec.commands[4].tolist() == [0.0, 0.0]
    m.detach(4)  # not a member any more: nothing happens
    session.step()
    assert len(m.events) == 1
    m.attach(4, "back")
    session.step()
    assert m.members == (0, 1, 2, 3, 4) and m.cluster is session.cluster
    assert [e.action for e in m.events] == ["leave", "join"]
    with pytest.raises(ValueError, match=re.escape("robot: expected a robot index in 0..4")):
        m.detach(5)
    session.close()


def test_a_silent_robot_holds_the_loop_then_is_detached():
    data = copy.deepcopy(bundled())
    data["faults"] = [{"t": 10.0, "robot": 2, "kind": "silent"}]
    data["duration"] = 40.0
    data["scoring"] = {"start": 25.0}
    rec, _, session = simulate(parse_scenario(data, "<silent>"))
    (ev,) = session.membership.events
    assert ev.robot == 2 and ev.why.startswith("robot 2: silent")
    assert 12.7 <= ev.t <= 13.5  # 3 s (silent_after) after its last fix, at 9.8 s
    # the estimator's 1 s timeout held the loop until the robot was detached, then not
    gap = (rec.t > 11.2) & (rec.t < ev.t - 1e-9)
    assert rec.held[gap].all()
    assert all(r.startswith("no fresh input: robot 2") for r, g in zip(rec.reasons, gap,
                                                                       strict=True) if g)
    assert not rec.held[rec.t >= ev.t - 1e-9].any()
    assert_converged(rec, session, 25.0)


def test_the_members_faults_still_hold_the_loop():
    est = cs.models.RawEstimator(3, position_timeout=1.0, heading_timeout=1.0,
                                 backend="numpy")
    from clusterspace.models.sensors import CompassReading, GPSFix

    est.update(0.0, [GPSFix(i, 0.0, float(i), 0.0) for i in range(3)]
               + [CompassReading(i, 0.0, 0.0) for i in range(3)])
    est.update(2.0, [GPSFix(i, 2.0, float(i), 0.0) for i in (1, 2)]
               + [CompassReading(i, 2.0, 0.0) for i in (1, 2)])
    why = est.fault(2.0)
    assert why.startswith("robot 1:")
    assert member_fault(est, 2.0, why, (1, 2)) is None  # robot 1 is not a member
    assert member_fault(est, 2.0, why, (0, 1)) == why
    # robot 2 stale too: still a fault, naming it
    assert member_fault(est, 3.5, est.fault(3.5), (1, 2)).startswith("robot 2:")


def test_the_stuck_detector_flags_a_robot_that_does_not_follow_its_commands():
    rng = np.random.default_rng(3)
    det = LossDetector(3, 0.1, stuck_window=5.0)
    pos = np.zeros((3, 2))
    for k in range(60):
        t = 0.1 * k
        cmd = np.array([[0.4, 0.0], [0.4, 0.0], [0.0, 0.0]])
        cmd[2] = rng.normal(0, 0.2, 2)  # robot 3: commands that only answer noise
        pos[0] += cmd[0] * 0.1           # robot 1 follows its commands
        # robot 2 is stuck at the origin
        det.observe(t, pos + rng.normal(0, 0.25, (3, 2)), cmd)
    found = det.stuck([0, 1, 2])
    assert [x.robot for x in found] == [1]
    assert found[0].why.startswith("robot 2: stuck")
    det.forget(1)
    assert det.stuck([0, 1, 2]) == []  # a fresh window is not judged before it is full
    ages = np.array([0.2, 5.0, np.inf])
    assert [x.robot for x in det.silent([0, 1, 2], ages, elapsed=2.0)] == [1]
    assert [x.robot for x in det.silent([0, 1, 2], ages, elapsed=10.0)] == [1, 2]


# ----------------------------------------------------------------------------- joining
def test_a_robot_joins_and_the_cluster_grows_back():
    data = copy.deepcopy(bundled())
    data.pop("faults")
    data["duration"] = 45.0
    data["robots"]["model"] = "holonomic"  # and the fused estimator hears the commands
    data["estimator"] = {"type": "fused", "timeout_s": 1.0}
    data["controller"]["kp"].update({f"phi{i}": 0.4 for i in range(1, 6)})
    data["membership"]["members"] = [1, 2, 3, 4]
    data["membership"]["events"] = [{"t": 15.0, "robot": 5, "action": "join"}]
    data["scoring"] = {"start": 35.0}
    rec, _, session = simulate(parse_scenario(data, "<join>"))
    m = session.membership
    (ev,) = m.events
    assert ev.action == "join" and ev.robot == 5 and ev.t == pytest.approx(15.0)
    assert m.members == (0, 1, 2, 3, 4) and m.cluster is session.cluster
    assert np.all(rec.commands[rec.t < 15.0 - 1e-9, 4] == 0.0)
    assert np.any(rec.commands[rec.t > 15.0, 4] != 0.0)
    # before the join planar(4) was recorded (no phi5, u4, v4), after it planar(5)
    j = session.cluster.index("u4")
    assert np.isnan(rec.C_des[rec.t < 15.0 - 1e-9, j]).all()
    assert np.isfinite(rec.C_des[rec.t >= 15.0, j]).all()
    assert_converged(rec, session, 35.0)


# ----------------------------------------------------------------------------- kinematics
def test_subcluster_rules():
    five = cs.cluster("planar", n=5)
    assert subcluster(five, range(5)) is five
    four = subcluster(five, [4, 0, 1, 3])
    assert isinstance(four, PlanarCluster) and four.n == 4
    assert subcluster(cs.cluster("triangle3"), (0, 2)).name == "line2"
    assert subcluster(cs.cluster("cross4"), (0, 1, 3)).name == "triangle3"
    assert subcluster(cs.cluster("triangle3").with_convention("compass"),
                      (1, 2)).convention == "compass"
    assert subcluster(cs.cluster("triangle3[213]"), (0, 1)).name == "line2"
    with pytest.raises(ValueError, match="cluster: no rule for a subset of 'triangle3_4dof'"):
        subcluster(cs.cluster("triangle3_4dof"), (0, 1))

    class Composite(PlanarCluster):  # a cluster that knows its own subsets (a composite)
        def subcluster(self, keep):
            return ("own", keep)

    assert subcluster(Composite(4), (0, 2, 3)) == ("own", (0, 2, 3))


def test_the_reexpressed_motion_is_exact_in_robot_space():
    five = cs.cluster("planar", n=5)
    traj = cs.control.CircleTrajectory(five, center=(0.0, 0.0), diameter=20.0, speed=0.5,
                                       rotation_rate=0.05, fixed={
                                           "d": 4.0, "u2": 1.2, "v2": 3.8, "u3": -3.2,
                                           "v3": 2.4, "u4": -3.2, "v4": -2.4})
    keep = (0, 2, 3, 4)
    four = subcluster(five, keep)
    motion = ReexpressedMotion(traj, five, four, keep)
    rows = np.array([3 * k + j for k in keep for j in range(3)])
    for t in (0.0, 3.7, 12.0):
        C, dC = traj(t)
        C4, dC4 = motion(t)
        assert np.allclose(four.inverse(C4), five.inverse(C)[rows], atol=1e-9)
        assert np.allclose(four.robot_velocity(C4, dC4), five.robot_velocity(C, dC)[rows],
                           atol=1e-9)
        h = 1e-5
        fd = (motion(t + h)[0] - motion(t - h)[0]) / (2 * h)
        assert np.allclose(wrap_angle(fd * 2 * h) / (2 * h), dC4, atol=1e-5)
    # a desired motion that turns non-finite stays so (the controller then commands zero)
    C4, dC4 = ReexpressedMotion(lambda t: (np.full(15, np.nan), np.zeros(15)), five, four,
                                keep)(0.0)
    assert np.isnan(C4).all() and np.isnan(dC4).all()


def test_subset_gains_map_by_name_then_by_kind():
    tri = cs.cluster("triangle3")
    line = cs.cluster("line2")
    g = subset_gains(tri, line, {"xc": 1.0, "yc": 1.0, "thc": 0.5, "p": 0.4, "q": 0.6})
    assert g == {"xc": 1.0, "yc": 1.0, "thc": 0.5, "d": pytest.approx(0.5)}


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(("change", "message"), [
    ({"membership": {"events": [{"t": 5.0, "robot": 7, "action": "leave"}]}},
     "membership.events.0.robot: robot 7 does not exist; planar has 5 robots"),
    ({"membership": {"events": [{"t": 5.0, "robot": 2, "action": "quit"}]}},
     "membership.events.0.action"),
    ({"membership": {"stuck_ratio": 1.5}}, "membership.stuck_ratio"),
    ({"membership": {"members": [1, 1, 2]}}, "membership.members: a robot appears twice"),
    ({"membership": {"members": [3]}}, "membership.members: a cluster needs at least 2"),
    ({"membership": {"silent_after": 3.0}}, "membership.silent_after: unknown key"),
    ({"faults": [{"t": 30.0, "robot": 3, "kind": "explode"}]}, "faults.0.kind"),
    ({"faults": [{"t": 30.0, "robot": 6, "kind": "stop"}]},
     "faults.0.robot: robot 6 does not exist"),
    ({"faults": [{"t": -1.0, "robot": 2, "kind": "stop"}]}, "faults.0.t"),
])
def test_bad_membership_input_names_the_field(change, message):
    with pytest.raises(ScenarioError, match=message.replace(".", r"\.")):
        scenario(**change)


def test_bad_arguments_name_the_parameter():
    with pytest.raises(ValueError, match="keep: a cluster needs at least 2 robots"):
        check_keep(5, [1])
    with pytest.raises(ValueError, match=r"keep: robot indices \[5\] out of range 0..4"):
        check_keep(5, [0, 5])
    with pytest.raises(ValueError, match="keep: a robot index appears twice"):
        check_keep(5, [0, 1, 1])
    with pytest.raises(ValueError, match="keep: expected robot indices"):
        check_keep(5, [0.5, 1])
    with pytest.raises(ValueError, match="stuck_ratio: expected a fraction"):
        LossDetector(5, 0.1, stuck_ratio=2.0)
    with pytest.raises(ValueError, match="silent_after: expected a positive time"):
        LossDetector(5, 0.1, silent_after=-1.0)
    session = build_session("paper-fig7")
    with pytest.raises(ValueError,
                       match=re.escape("schedule.0.action: expected 'leave' or 'join'")):
        Membership(session, controller_for=lambda cl, k: None, schedule=[(1.0, 0, "go")])
    with pytest.raises(ValueError,
                       match=re.escape("schedule.0.robot: expected a robot index in 0..2")):
        Membership(session, controller_for=lambda cl, k: None, schedule=[(1.0, 3, "leave")])
    with pytest.raises(TypeError, match="controller_for: expected a callable"):
        Membership(session, controller_for=None)
    with pytest.raises(ValueError, match="members: a cluster needs at least 2 robots"):
        Membership(session, controller_for=lambda cl, k: None, members=[0])
    from clusterspace.sim.plant import SimulatedPlant

    robot = cs.models.HolonomicRobot(2)
    with pytest.raises(ValueError, match=re.escape("faults.0.kind: expected 'stop' or 'silent'")
                       ):
        SimulatedPlant(robot, np.zeros((2, 3)), [], np.random.default_rng(0),
                       faults=[(1.0, 0, "melt")])
    with pytest.raises(ValueError,
                       match=re.escape("faults.0.robot: expected a robot index in 0..1")):
        SimulatedPlant(robot, np.zeros((2, 3)), [], np.random.default_rng(0),
                       faults=[(1.0, 2, "stop")])


@pytest.mark.parametrize("module", ["clusterspace.control.membership",
                                    "clusterspace.loop.membership"])
def test_docstring_examples_of_the_membership_modules_run(module):
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_clusterspace_run_writes_the_scenario_and_its_membership_plot(tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "flo"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    done = subprocess.run([sys.executable, "-m", "clusterspace", "run", "five-lose-one",
                           "--out", str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    for name in ("metrics.json", "history.png", "overhead.png", "membership.png",
                 "timeseries.csv", "log.mcap", "scenario.json"):
        assert (out / name).stat().st_size > 0, name
    mm = json.loads((out / "metrics.json").read_text())["membership"]
    assert mm["members"] == [1, 2, 4, 5]
    worst = mm["max_abs_error_true"]
    assert worst["thc"] <= TOL_ANGLE_RAD
    assert all(v <= TOL_LENGTH_M for k, v in worst.items() if k != "thc")


def test_a_robot_never_seen_does_not_hold_the_members():
    data = copy.deepcopy(bundled())
    data["faults"] = [{"t": 0.0, "robot": 5, "kind": "silent"}]  # robot 5 never reports
    data["duration"] = 30.0
    data["membership"]["members"] = [1, 2, 3, 4]
    data["scoring"] = {"start": 20.0}
    rec, _, session = simulate(parse_scenario(data, "<never seen>"))
    assert session.membership.events == []  # robot 5 is no member: not judged
    assert np.isnan(rec.R_hat[rec.t > 5.0, 12:15]).all()
    assert not rec.held[rec.t > 2.0].any()
    assert np.all(rec.commands[:, 4] == 0.0)
    assert_converged(rec, session, 20.0)


def test_a_list_of_ticks_and_the_buffer_record_the_same_run():
    from clusterspace.loop import Recording, RecordingBuffer

    session = build_session(scenario(faults=None))
    ticks = []
    for k in range(120):
        if k == 40:
            session.membership.detach(0, "operator")  # robot 1: thc and d change meaning
        if k == 80:
            session.membership.attach(0)
        ticks.append(session.step())
    session.close()
    buf = RecordingBuffer(session.cluster.size)
    for tick in ticks:
        buf.append(tick)
    a, b = Recording.from_ticks(ticks, session.cluster.size), buf.recording()
    for name in ("C_true", "C_hat", "C_des", "R_true", "commands"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    # C_true of each segment is its own cluster's: finite where the estimate was
    ok = np.isfinite(a.C_hat[:, 0])
    assert np.isfinite(a.C_true[ok, 0]).all()
    assert np.isnan(a.C_true[41:80, session.cluster.index("phi5")]).all()
    assert np.isfinite(a.C_true[81:, session.cluster.index("phi5")]).all()
    assert [tick.C_true is not None for tick in ticks[50:51]] == [True]
    assert ticks[50].C_true == pytest.approx(a.C_true[50], nan_ok=True)


# ----------------------------------------------------------------------------- composites
def test_a_composite_of_triangles_loses_robots_and_the_rest_converge():
    # triangles-12 (four triangles of three) moving east as one body; robot 5 (triangle 2's
    # second robot) leaves at 15 s, mid-move: triangle 2 goes on as line2 of robots 4 and 6;
    # robot 4 leaves at 25 s: triangle 2 is robot 6 alone, a single-robot part of the whole
    data = noise_free(copy.deepcopy(bundled("triangles-12")))
    data["duration"] = 45.0
    data["desired"]["steps"] = [{"t": 5.0, "values": {"xc": 10.0}}]
    data["membership"] = {"events": [{"t": 15.0, "robot": 5, "action": "leave"},
                                     {"t": 25.0, "robot": 4, "action": "leave"}]}
    data["scoring"] = {"start": 35.0}
    rec, metrics, session = simulate(parse_scenario(data, "<triangles-lose-two>"))
    m = session.membership
    first, second = m.events
    assert (first.robot, first.action, second.robot, second.action) == (5, "leave", 4, "leave")
    assert first.t == pytest.approx(15.0) and second.t == pytest.approx(25.0)
    keep = [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11]
    base = session.cluster
    active = subcluster(base, keep)
    assert active.tree == "(triangle3, line2, triangle3, triangle3)"
    # robot 5 is commanded zero from the switch on; it was driven before
    k = int(np.searchsorted(rec.t, first.t - 1e-9))  # the first tick of the smaller tree
    assert np.all(rec.commands[k:, 4] == 0.0)
    assert np.any(rec.commands[k - 20:k, 4] != 0.0)
    # bumpless for the robots that stay: their desired poses go on from where they were
    # (the whole's INVKIN before, the smaller tree's after, one tick's motion apart at the
    # body's 0.5 m/s), so on a body in formation their commands do not change at the switch
    C_k, _ = ReexpressedMotion(session.desired, base, active, keep)(rec.t[k])
    for name in active.cluster_vars:  # what the record holds is the smaller tree's desired
        if name in base.cluster_vars:
            assert rec.C_des[k, base.index(name)] == pytest.approx(C_k[active.index(name)],
                                                                   abs=1e-9)
    R_before = base.inverse(rec.C_des[k - 1]).reshape(12, 3)[keep]
    R_after = active.inverse(C_k).reshape(11, 3)
    assert np.abs(R_after[:, :2] - R_before[:, :2]).max() < 0.5 * 0.1 + 1e-6
    jump = np.abs(rec.commands[k, keep] - rec.commands[k - 1, keep]).max()
    assert jump < 1e-6
    # line2's d: half the separation of robots 4 and 6 (q = 3 m of their triangle), held
    rows = np.array([3 * r + j for r in keep for j in range(3)])
    mid = (rec.t >= 20.0) & (rec.t < second.t - 1e-9)
    d = active.forward(rec.R_true[mid][:, rows])[:, active.index("s2_d")]
    assert np.abs(d - 1.5).max() < TOL_LENGTH_M
    # after the second leave triangle 2 is robot 6 alone: its psi is now its heading
    # relative to the whole (kind relative), its own variables are gone
    ten = [0, 1, 2, 5, 6, 7, 8, 9, 10, 11]
    assert m.members == tuple(ten) and metrics["membership"]["members"] == [r + 1 for r in ten]
    assert m.cluster.tree == "(triangle3, robot, triangle3, triangle3)"
    assert m.cluster.cluster_variables[m.cluster.index("psi2")].kind == "relative"
    k2 = int(np.searchsorted(rec.t, second.t - 1e-9))
    assert np.all(rec.commands[k2:, 3] == 0.0)
    assert np.isnan(rec.C_des[k2:, base.index("s2_p")]).all()
    # and the rest converge: every controlled variable the last tree has
    assert_converged(rec, session, 35.0)
    assert "psi2" in worst_errors(rec, session, 35.0)
    # it moved on as one body: every member 10 m east of where it started; robot 5 was
    # left behind mid-move, and both detached robots came to rest where they were left
    x = rec.R_true[:, 0::3]
    assert np.abs(x[-1, ten] - x[0, ten] - 10.0).max() < TOL_LENGTH_M
    assert x[-1, 4] - x[0, 4] < 10.0 - 2.0
    assert np.ptp(x[rec.t >= second.t + 3.0][:, [3, 4]], axis=0).max() < 1e-3
