"""A fleet robot stops by itself when commands stop; commands are clamped at the transport."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from ros2_support import Procs, fresh_domain, loopback_env, wait_for

SCENARIO = Path(__file__).parent / "data" / "ros2-triangle.toml"


def test_robot_stops_after_command_timeout_and_commands_are_clamped(tmp_path, monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from clusterspace.io.ros2.transport import ControllerEndpoints, VelocityBounds

    domain = fresh_domain()
    log = tmp_path / "robot.jsonl"
    procs = Procs()
    ep = ControllerEndpoints(["/solo"], domain, topics=("odom",),
                             bounds=VelocityBounds(linear=0.8, angular=1.0))
    try:
        procs.start(["-m", "clusterspace.io.ros2.robot_node", str(SCENARIO), "--index", "0",
                     "--namespace", "/solo", "--domain-id", str(domain), "--duration", "90",
                     "--log", str(log)],
                    tmp_path / "robot.out")
        assert wait_for(lambda: ep.matched_robots() == [True] and ep.poll(), 40), \
            (tmp_path / "robot.out").read_text()
        t_end = time.time() + 1.5
        while time.time() < t_end:
            sent = ep.publish_cmd(0, 5.0, 0.0, -3.0)  # far beyond the bounds
            time.sleep(0.1)
        t_last = time.time()
        time.sleep(2.0)  # no more commands, and no zero command either
        entries = [json.loads(x) for x in log.read_text().splitlines()]
    finally:
        procs.close()
        ep.close()
    assert sent == (0.8, 0.0, -1.0)
    cmds = [e for e in entries if "vx" in e]
    assert cmds and all((e["vx"], e["wz"]) == (0.8, -1.0) for e in cmds)  # clamped on the wire
    timeouts = [e["wall"] for e in entries if e.get("timeout") and e["wall"] > cmds[-1]["wall"]]
    assert timeouts, entries[-5:]
    assert 0.45 <= timeouts[0] - cmds[-1]["wall"] <= 0.5 + 0.3  # stops after the 0.5 s timeout
    assert timeouts[0] >= t_last - 0.2
    moving = [e["pose"] for e in entries
              if "pose" in e and cmds[0]["wall"] <= e["wall"] <= cmds[-1]["wall"]]
    assert abs(moving[-1][0] - moving[0][0]) + abs(moving[-1][1] - moving[0][1]) > 0.3
    # ...and stands still afterwards (first-order velocity loop: settled within ~1 s).
    poses = [e["pose"] for e in entries if "pose" in e and e["wall"] > timeouts[0] + 1.0]
    assert len(poses) >= 3
    assert max(abs(p[0] - poses[0][0]) + abs(p[1] - poses[0][1]) for p in poses) < 0.01


def test_a_stalled_robot_never_integrates_its_stall_with_a_newer_or_stale_command(tmp_path,
                                                                                  monkeypatch):
    """The robot process is frozen (SIGSTOP) for 3 s while commands keep coming at 0.8 m/s:
    on waking it applies the old command only up to its 0.5 s timeout and the queued ones
    from then on, so it never jumps by the 2.4 m a stall-long step would give."""
    import os
    import signal

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from clusterspace.io.ros2.transport import ControllerEndpoints, VelocityBounds

    domain = fresh_domain()
    log = tmp_path / "robot.jsonl"
    procs = Procs()
    ep = ControllerEndpoints(["/solo"], domain, topics=("odom",),
                             bounds=VelocityBounds(linear=0.8, angular=1.0))
    try:
        robot = procs.start(["-m", "clusterspace.io.ros2.robot_node", str(SCENARIO), "--index",
                             "0", "--namespace", "/solo", "--domain-id", str(domain),
                             "--duration", "90", "--log", str(log)], tmp_path / "robot.out")
        assert wait_for(lambda: ep.matched_robots() == [True] and ep.poll(), 40), \
            (tmp_path / "robot.out").read_text()

        def drive(seconds: float) -> None:
            t_end = time.time() + seconds
            while time.time() < t_end:
                ep.publish_cmd(0, 0.8, 0.0, 0.0)
                time.sleep(0.05)

        drive(2.0)
        os.killpg(robot.pid, signal.SIGSTOP)
        t_stop = time.time()
        drive(3.0)
        os.killpg(robot.pid, signal.SIGCONT)
        t_cont = time.time()
        drive(2.0)
        assert wait_for(lambda: any(json.loads(x).get("wall", 0) > t_cont + 1.5
                                    for x in log.read_text().splitlines()), 30)
        entries = [json.loads(x) for x in log.read_text().splitlines()]
    finally:
        procs.close()
        ep.close()
    poses = [(e["wall"], e["pose"]) for e in entries if "pose" in e]
    before = [p for w, p in poses if w < t_stop]
    after = [p for w, p in poses if w > t_cont]
    assert before and after
    jump = math.hypot(after[0][0] - before[-1][0], after[0][1] - before[-1][1])
    # The old command's 0.5 s at 0.8 m/s, plus the 0.1 s between pose logs on either side and
    # the velocity loop's run-out once stopped: under 1 m, where a stall-long step gives 2.4 m.
    assert jump < 1.0, (jump, before[-3:], after[:3])
    # and it drives on with the commands that came after the stall
    assert math.hypot(after[-1][0] - after[0][0], after[-1][1] - after[0][1]) > 0.3


def test_a_fleet_robot_starts_where_the_simulator_puts_it_placement_error_included():
    import numpy as np

    from clusterspace.io.ros2.robot_node import parts_from_scenario
    from clusterspace.scenario import Scenario, load_scenario
    from clusterspace.sim import build_session

    d = load_scenario("paper-fig7").model_dump(mode="json")
    d["initial"].update(placement_sigma_m=0.05, placement_sigma_deg=2.0)
    sc = Scenario.model_validate(d)
    simulated = np.asarray(build_session(sc).plant.true_poses(), dtype=float).reshape(-1, 3)
    nominal = load_scenario("paper-fig7")
    for i in range(simulated.shape[0]):
        np.testing.assert_array_equal(parts_from_scenario(sc, i).pose0, simulated[i])
        # and not the nominal start: the placement error is there
        assert not np.allclose(parts_from_scenario(nominal, i).pose0, simulated[i], atol=1e-4)
