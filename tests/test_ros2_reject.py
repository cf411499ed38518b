"""A state message with NaN or absurd values is rejected and reported, never fed onward."""

from __future__ import annotations

import math

from clusterspace.models import PoseReading
from ros2_support import SCRIPTS, Procs, fresh_domain, loopback_env, wait_for


def test_bad_state_messages_are_rejected_and_reported(tmp_path, monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from clusterspace.io.ros2.plant import Ros2Plant, Ros2PlantConfig

    domain = fresh_domain()
    lines: list[str] = []
    plant = Ros2Plant(Ros2PlantConfig(namespaces=("/bot",), domain_id=domain, state="odom"),
                      log=lines.append)
    procs = Procs()
    received = []
    try:
        inj = procs.start([str(SCRIPTS / "inject_state.py"), str(domain), "/bot"],
                          tmp_path / "inject.log")

        def done():
            received.extend(plant.sense(plant.now()))
            return inj.poll() is not None and len(plant.rejections) >= 11 and len(received) >= 2

        ok = wait_for(done, 30.0)
        log = (tmp_path / "inject.log").read_text()
        assert ok, f"rejections={plant.rejections} received={received} log={log}"
    finally:
        procs.close()
        plant.close()
    poses = [m for m in received if isinstance(m, PoseReading)]
    # Only the two good messages reached the estimator side, unchanged.
    assert [round(m.x, 6) for m in poses] == [1.0, 1.4]
    assert all(math.isfinite(v) for m in poses for v in (m.x, m.y, m.yaw, m.t))
    reasons = [r.reason for r in plant.rejections]
    assert len(reasons) == 11, reasons
    for needle in ("position not finite", "orientation not finite", "jumped", "|v|",
                   "velocity not finite", "negative variance", "future", "nanosec", "norm",
                   "frame_id 'odom': expected the pose frame 'map'",
                   "child_frame_id 'camera_link': expected the robot's body frame"):
        assert any(needle in r for r in reasons), (needle, reasons)
    # Reported: every rejection was logged with the robot's topic and reason.
    assert sum("rejected" in s for s in lines) == 11
    assert all(r.topic == "odom" and r.robot == 0 for r in plant.rejections)
