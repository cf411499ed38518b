"""The vectorised rollout integrates exactly the robot models' own recursion."""

from __future__ import annotations

import numpy as np
import pytest

from clusterspace.models import DifferentialDriveRobot, HolonomicRobot
from clusterspace.models.rollout import Rollout

ROBOTS = [
    lambda: DifferentialDriveRobot(3, lookahead=0.5, tau=0.25, max_speed=1.0, max_turn_rate=1.7,
                                   max_accel=1.0, max_angular_accel=5.0, max_step=0.005),
    lambda: DifferentialDriveRobot(3, tau=0.0, max_accel=None, max_step=0.005),
    lambda: DifferentialDriveRobot(3, tau=0.1, max_accel=0.5, max_step=0.005),
    lambda: HolonomicRobot(3, tau=0.2, max_speed=1.0, max_turn_rate=1.0, max_accel=0.8,
                           max_step=0.005),
    lambda: HolonomicRobot(3, tau=0.2, max_step=0.005),
    lambda: HolonomicRobot(3, max_step=0.005),
]


@pytest.mark.parametrize("make", ROBOTS)
def test_rollout_matches_stepping_the_model(make):
    robot = make()
    rng = np.random.default_rng(3)
    state = robot.initial_state(rng.normal(size=(3, 3)))
    roll = Rollout(robot, 0.005, 20)
    worst = 0.0
    for _ in range(25):
        # Large commands from a moving state exercise the acceleration-limited phase.
        cmd = rng.normal(size=(3, len(robot.command_names))) * 1.5
        poses, vels, final = roll(state, cmd)
        s = state
        for j in range(20):
            s = robot.step(s, cmd, 0.005)
            worst = max(worst, np.abs(s.pose - poses[j]).max(), np.abs(s.velocity - vels[j]).max())
        assert np.allclose(final.pose, s.pose, atol=1e-12)
        state = s
    assert worst < 1e-12


def test_rollout_refuses_steps_longer_than_the_model_step():
    with pytest.raises(ValueError, match="max_step"):
        Rollout(DifferentialDriveRobot(2, max_step=0.01), 0.02, 5)
