"""Cluster topics over real DDS (one process, loopback) and the control loop's log sink."""

from __future__ import annotations

import math
import os
import threading

import numpy as np
import pytest

import clusterspace as cs
from ros2_support import fresh_domain, loopback_env, wait_for


def test_a_log_sink_nobody_reads_never_blocks_the_caller_and_counts_what_it_dropped():
    from clusterspace.commands.ros2 import AsyncLog

    r, w = os.pipe()  # a pipe whose reader never reads: writes block once it is full
    stream = os.fdopen(w, "w")
    sink = AsyncLog(stream, maxsize=100)
    done = threading.Event()

    def flood():
        for i in range(20_000):
            sink(f"line {i} " + "x" * 200)
        done.set()

    threading.Thread(target=flood, daemon=True).start()
    # 4 MB of lines into a 64 KB pipe: returns only because nothing waits on the sink.
    assert done.wait(30), "logging blocked on a stalled sink"
    assert sink.dropped > 10_000
    sink.close(timeout=0.5)  # gives up on the stalled sink instead of hanging
    os.close(r)


@pytest.fixture
def topics(monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from cyclonedds.domain import DomainParticipant

    from clusterspace.io.ros2.cluster_topics import ClusterTopics

    dp = DomainParticipant(fresh_domain())
    calls: list[str] = []
    ct = ClusterTopics(dp, cs.cluster("triangle3"), ["/robot1", "/robot2", "/robot3"],
                       on_estop=lambda reason: calls.append("estop"),
                       on_resume=lambda: calls.append("resume"))
    yield ct, dp, calls
    ct.close()


def _writer(dp, name, typ):
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from clusterspace.io.ros2.conventions import default_qos

    q = default_qos()
    w = DataWriter(dp, Topic(dp, "rt" + name, typ, qos=q), qos=q)
    assert wait_for(lambda: bool(w.get_matched_subscriptions()), 20)
    return w


def test_setpoints_and_goals_are_checked_and_estop_latches_until_a_fresh_start(topics):
    from clusterspace.io.ros2 import msgs

    ct, dp, calls = topics
    names = list(cs.cluster("triangle3").cluster_vars)
    good = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 6.0, 6.0, math.pi / 2]
    sp = _writer(dp, "/cluster/setpoint", msgs.JointState)
    goal = _writer(dp, "/goal_pose", msgs.PoseStamped)
    estop = _writer(dp, "/cluster/estop", msgs.Bool)
    resume = _writer(dp, "/cluster/resume", msgs.Bool)

    def refused() -> list[str]:
        return [e.message for e in ct.events if e.kind == "refused"]

    bad = [
        (names[:-1], good[:-1], "missing ['beta']"),
        ([*names, "zz"], [*good, 1.0], "unknown ['zz']"),
        (names, good[:-1] + [math.nan], "not finite for ['beta']"),
        (names, good[:-1] + [7.0], "angles beyond +-360 deg refused"),
        (names, good[:6] + [0.1, 0.1, math.pi / 2], "robots 1 and 2 would be"),
    ]
    for n, v, _ in bad:
        sp.write(msgs.JointState(msgs.Header(frame_id="map"), n, v, [], []))
    assert wait_for(lambda: len(refused()) == len(bad), 20), ct.events
    for (_, _, needle), msg in zip(bad, refused(), strict=True):
        assert needle in msg, (needle, msg)
    assert ct.take_setpoint() is None  # nothing refused reaches the controller

    # Reordered names are fine: the vector comes back in the cluster's order.
    sp.write(msgs.JointState(msgs.Header(frame_id="map"), names[::-1], good[::-1], [], []))
    assert wait_for(lambda: any(e.kind == "setpoint" for e in ct.events), 20), ct.events
    np.testing.assert_allclose(ct.take_setpoint(), good)

    # A goal before any tick has no shape to keep: refused, with the reason.
    goal.write(msgs.PoseStamped(msgs.Header(frame_id="map"), msgs.Pose(msgs.Point(1, 2, 0))))
    assert wait_for(lambda: any("no desired state yet" in m for m in refused()), 20)

    # E-stop: latched; goals refused while latched; resume holds until a fresh setpoint.
    estop.write(msgs.Bool(True))
    assert wait_for(lambda: ct.estopped, 20)
    assert calls == ["estop"] and ct.hold_reason == "e-stop (ROS topic)"
    estop.write(msgs.Bool(False))  # a released button restarts nothing
    sp.write(msgs.JointState(msgs.Header(frame_id="map"), names, good, [], []))
    assert wait_for(lambda: any("e-stop latched" in m for m in refused()), 20), ct.events
    assert ct.estopped and ct.take_setpoint() is None
    resume.write(msgs.Bool(True))
    assert wait_for(lambda: not ct.estopped, 20)
    assert ct.hold_reason == "e-stop reset: waiting for a fresh goal or setpoint"
    assert calls == ["estop", "resume"]
    sp.write(msgs.JointState(msgs.Header(frame_id="map"), names, good, [], []))
    assert wait_for(lambda: ct.hold_reason is None, 20), ct.events
    np.testing.assert_allclose(ct.take_setpoint(), good)
