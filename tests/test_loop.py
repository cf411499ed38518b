"""The servo loop package on its own: the interfaces of its parts, the checker, and a session
run on parts that are not the simulator's (a plant written here, from the loop's Protocols).
"""

from __future__ import annotations

import doctest
import importlib
import inspect

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.loop import (
    CommandedEstimator,
    Controller,
    Estimator,
    Plant,
    Session,
    check_parts,
)
from clusterspace.loop.parts import _members


class KinematicPlant:
    """Holonomic robots that move exactly as commanded and report their poses (a replay or a
    motion-capture system would look like this to the loop)."""

    def __init__(self, poses):
        self.poses = np.array(poses, dtype=float).reshape(-1, 3)
        self.n = len(self.poses)
        self.commands = np.zeros((self.n, 3))
        self.t = 0.0
        self.closed = False

    def sense(self, t):
        from clusterspace.models.sensors import PoseReading

        return [PoseReading(i, t, *p) for i, p in enumerate(self.poses)]

    def actuate(self, t, commands):
        self.commands = np.array(commands, dtype=float)

    def advance(self, t_next):
        dt = t_next - self.t
        yaw = self.poses[:, 2]
        vx, vy, w = self.commands.T  # body frame (forward, left, turn rate)
        self.poses[:, 0] += dt * (vx * np.cos(yaw) - vy * np.sin(yaw))
        self.poses[:, 1] += dt * (vx * np.sin(yaw) + vy * np.cos(yaw))
        self.poses[:, 2] += dt * w
        self.t = t_next

    def true_poses(self):
        return self.poses.copy()

    def close(self):
        self.closed = True


def _session_on(plant, cl, C_des):
    from clusterspace.control import ClusterController, CommandLimits, Gains
    from clusterspace.models import HolonomicRobot, RawEstimator

    robot = HolonomicRobot(cl.n)
    ctrl = ClusterController(cl, Gains(kp=dict.fromkeys(cl.cluster_vars, 1.0)),
                             limits=CommandLimits(robot_speed=2.0))
    return Session(cl, ctrl, RawEstimator(cl.n), plant, C_des, servo_rate_hz=20.0,
                   adapter=robot.command, command_names=robot.command_names)


def test_a_session_drives_a_plant_written_from_the_protocol_to_the_setpoint():
    cl = cs.cluster("triangle3")
    R0 = cl.inverse([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 4.0, 4.0, 1.0])
    plant = KinematicPlant(R0)
    check_parts(plant=plant)
    C_des = np.array([2.0, -1.0, 0.8, 0.1, -0.1, 0.2, 5.0, 4.5, 1.2])
    with _session_on(plant, cl, C_des) as s:
        recs = s.run(400)
    assert plant.closed
    assert not recs[-1].held
    C_end = cl.forward(plant.true_poses().reshape(-1))
    err = C_des - C_end
    err[cl.angle_mask] = cs.wrap_angle(err[cl.angle_mask])
    assert np.abs(err).max() < 1e-3
    # the loop copied the plant's truth into its records
    assert np.allclose(recs[-1].C_true, cl.forward(recs[-1].R_true))


def test_a_plant_that_stops_reporting_gets_zero_commands_not_the_last_ones():
    cl = cs.cluster("line2")
    plant = KinematicPlant(cl.inverse([0.0, 0.0, 0.0, 0.0, 0.0, 2.0]))

    silent_after = 1.0
    sense = plant.sense
    plant.sense = lambda t: sense(t) if t < silent_after else []
    s = _session_on(plant, cl, [3.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    recs = s.run(60)
    moving = [r for r in recs if r.t < silent_after]
    assert np.abs(moving[-1].commands).max() > 0.1
    stale = [r for r in recs if r.t > silent_after + 1.5]  # past the raw estimator's 1 s
    assert stale and all(r.held and r.reason.startswith("no fresh input") for r in stale)
    assert all(np.abs(r.commands).max() == 0.0 for r in stale)
    assert np.abs(plant.commands).max() == 0.0


@pytest.mark.parametrize("part, proto", [("plant", Plant), ("estimator", Estimator),
                                         ("controller", Controller)])
def test_check_parts_names_the_part_and_every_missing_member(part, proto):
    with pytest.raises(TypeError) as exc:
        check_parts(**{part: object()})
    msg = str(exc.value)
    assert msg.startswith(f"{part}: missing ")
    for m in _members(proto):
        assert m in msg


def test_check_parts_refuses_a_motion_that_is_not_callable_and_names_every_bad_part():
    with pytest.raises(TypeError) as exc:
        check_parts(motion=[1.0, 2.0], estimator=object())
    assert "motion: expected a callable" in str(exc.value)
    assert "estimator: missing" in str(exc.value)


def test_the_session_refuses_parts_that_do_not_fit_before_it_starts():
    cl = cs.cluster("line2")
    good = KinematicPlant(cl.inverse([0.0, 0.0, 0.0, 0.0, 0.0, 2.0]))
    s = _session_on(good, cl, [0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    with pytest.raises(TypeError, match="plant: missing true_poses"):
        class NoTruth:
            n = 2

            def sense(self, t): ...
            def actuate(self, t, commands): ...
            def advance(self, t): ...
            def close(self): ...

        Session(cl, s.controller, s.estimator, NoTruth(), s.desired, servo_rate_hz=10.0,
                adapter=s.adapter, command_names=s.command_names)


@pytest.mark.parametrize("scenario, fused", [("paper-fig7", False), ("paper-fig7-tuned", True),
                                             ("narrow-passage", False)])
def test_the_library_parts_satisfy_the_loop_interfaces(scenario, fused):
    s = cs.sim.build_session(scenario)
    check_parts(plant=s.plant, estimator=s.estimator, controller=s.controller,
                motion=s.desired)
    assert isinstance(s.plant, Plant)
    assert isinstance(s.estimator, Estimator)
    assert isinstance(s.controller, Controller)
    # the fused estimator predicts with the commanded velocities (the loop feeds them); the
    # raw one passes fixes through
    assert isinstance(s.estimator, CommandedEstimator) == fused
    s.close()


def test_the_ros2_plant_has_every_method_of_the_plant_interface():
    from clusterspace.io.ros2.plant import Ros2Plant

    for name in _members(Plant):
        if name != "n":  # set per instance, from the namespaces
            assert callable(getattr(Ros2Plant, name)), name
    assert "self.n = " in inspect.getsource(Ros2Plant.__init__)


@pytest.mark.parametrize("module", ["clusterspace.loop", "clusterspace.loop.parts",
                                    "clusterspace.loop.record", "clusterspace.scenario",
                                    "clusterspace.sim", "clusterspace.sim.runner",
                                    "clusterspace.pilot.live"])
def test_docstring_examples_of_the_loop_and_its_users_run(module):
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


@pytest.mark.parametrize("obj", ["clusterspace.loop.Session", "clusterspace.loop.check_parts",
                                 "clusterspace.scenario.build.build_session",
                                 "clusterspace.sim.runner.build_session",
                                 "clusterspace.sim.plant.build_plant",
                                 "clusterspace.pilot.live.live_session"])
def test_every_argument_of_the_loop_api_is_documented(obj):
    mod, _, name = obj.rpartition(".")
    f = getattr(importlib.import_module(mod), name)
    doc = inspect.getdoc(f) or ""
    for arg in inspect.signature(f).parameters:
        if arg != "self":
            assert arg in doc, f"{obj}: argument {arg!r} is not documented"


def test_the_session_refuses_missing_parts_and_parts_of_another_size():
    from clusterspace.control import ClusterController, Gains
    from clusterspace.models import RawEstimator

    cl = cs.cluster("triangle3")
    R0 = cl.inverse([0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 4.0, 4.0, 1.0])
    s = _session_on(KinematicPlant(R0), cl, cl.forward(R0))
    kw = {"servo_rate_hz": 10.0, "adapter": s.adapter, "command_names": s.command_names}
    with pytest.raises(TypeError, match=r"session: missing part\(s\) estimator, plant"):
        Session(cl, s.controller, None, None, s.desired, **kw)
    four = KinematicPlant(np.zeros(12))
    with pytest.raises(ValueError, match="plant: drives 4 robots, the cluster has 3"):
        Session(cl, s.controller, s.estimator, four, s.desired, **kw)
    with pytest.raises(ValueError, match="estimator: estimates 4 robots, the cluster has 3"):
        Session(cl, s.controller, RawEstimator(4), s.plant, s.desired, **kw)
    line2 = ClusterController(cs.cluster("line2"), Gains(kp={"xc": 1.0}))
    with pytest.raises(ValueError, match="controller: controls a cluster of 6 variables, the "
                                         "session's has 9"):
        Session(cl, line2, s.estimator, s.plant, s.desired, **kw)
    with pytest.raises(TypeError, match="adapter: expected a callable"):
        Session(cl, s.controller, s.estimator, s.plant, s.desired, servo_rate_hz=10.0,
                adapter="body frame", command_names=s.command_names)


def test_an_adapter_that_returns_the_wrong_shape_is_named():
    cl = cs.cluster("line2")
    plant = KinematicPlant(cl.inverse([0.0, 0.0, 0.0, 0.0, 0.0, 2.0]))
    s = _session_on(plant, cl, [1.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    s.adapter = lambda poses, dR: dR.reshape(-1)  # (6,) instead of (2, 3)
    with pytest.raises(ValueError, match=r"adapter: expected robot commands of shape \(2, 3\)"):
        for _ in range(5):
            s.step()
    s.close()
    assert np.abs(plant.commands).max() == 0.0  # closing sends zero commands


def test_check_parts_wants_methods_to_be_callable():
    plant = KinematicPlant(np.zeros(6))
    plant.sense = None
    with pytest.raises(TypeError, match="plant: missing sense"):
        check_parts(plant=plant)
