"""The vectorised rollout integrates exactly the robot models' own recursion, on both
backends (numba-compiled loops and the numpy closed form)."""

from __future__ import annotations

import numpy as np
import pytest

from clusterspace.models import DifferentialDriveRobot, HolonomicRobot
from clusterspace.models import rollout as rollout_module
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


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("make", ROBOTS)
def test_rollout_matches_stepping_the_model(make, backend, jit_on):
    robot = make()
    rng = np.random.default_rng(3)
    state = robot.initial_state(rng.normal(size=(3, 3)))
    roll = Rollout(robot, 0.005, 20, backend=backend)
    assert roll.backend == backend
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


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_fast_turns_follow_the_model_on_both_arc_forms(backend, jit_on):
    """Turn rates whose half-step turn is above and below the kernel's series bound (its sin
    and cos from libm, or from their Taylor series), and a zero one, against the model."""
    bound = 2.0 * rollout_module._SERIES_HALF_TURN / 0.005  # rad/s
    robot = DifferentialDriveRobot(3, tau=0.05, max_accel=None, max_turn_rate=4.0 * bound,
                                   max_step=0.005)
    state = robot.initial_state(np.array([[0.0, 0.0, 3.0], [1.0, -2.0, -0.5], [2.0, 1.0, 0.0]]))
    roll = Rollout(robot, 0.005, 20, backend=backend)
    worst = 0.0
    for w in (3.0 * bound, 1.01 * bound, 0.99 * bound, -2.0 * bound, 0.0):
        cmd = np.array([[0.8, w], [0.5, -w], [1.0, 0.5 * w]])
        poses, vels, final = roll(state, cmd)
        s = state
        for j in range(20):
            s = robot.step(s, cmd, 0.005)
            worst = max(worst, np.abs(s.pose - poses[j]).max(), np.abs(s.velocity - vels[j]).max())
        assert np.abs(vels[-1, 0, 2]) > bound or abs(w) < bound  # (the libm form ran)
        state = final
    # (the numpy closed form sums these fast arcs' steps in another order: the kernel before
    # the series form was 1.1e-11 from it here too; a wrong arc is off by millimetres)
    assert worst < 1e-10


def test_rollout_refuses_steps_longer_than_the_model_step():
    with pytest.raises(ValueError, match="max_step"):
        Rollout(DifferentialDriveRobot(2, max_step=0.01), 0.02, 5)


@pytest.mark.parametrize("make", ROBOTS)
def test_the_backends_agree_and_the_kernels_run_uncompiled_too(make, jit_on):
    """numba and numpy agree; the kernels' Python source (what numba compiles) is itself right."""
    robot = make()
    rng = np.random.default_rng(5)
    state = robot.initial_state(rng.normal(size=(3, 3)))
    fast, ref = Rollout(robot, 0.005, 7, backend="numba"), Rollout(robot, 0.005, 7, backend="numpy")
    py = rollout_module._diff_drive_kernel if fast.diff else rollout_module._holonomic_kernel
    for _ in range(10):
        cmd = rng.normal(size=(3, len(robot.command_names))) * 2.0
        cmd[0, 0] = np.nan  # non-finite commands are zero, on every path
        pa, va, sa = fast(state, cmd)
        pb, vb, _ = ref(state, cmd)
        out = np.full((2, 7, 3, 3), np.nan)
        py(state.pose, state.velocity, cmd, out, *fast._args)  # the kernel zeroes the NaN itself
        pc, vc = out
        for x, y in ((pa, pb), (va, vb), (pa, pc), (va, vc)):
            assert np.allclose(x, y, atol=1e-12, rtol=0)
        assert np.array_equal(sa.pose, pa[-1]) and np.array_equal(sa.velocity, va[-1])
        # the new state does not alias the returned arrays
        assert not np.shares_memory(sa.pose, pa) and not np.shares_memory(sa.velocity, va)
        state = sa


def test_rollout_accepts_non_contiguous_input_and_rejects_a_wrong_command_shape(jit_on):
    robot = DifferentialDriveRobot(2, max_step=0.005)
    roll = Rollout(robot, 0.005, 4, backend="numba")
    state = robot.initial_state(np.zeros((2, 3)))
    wide = np.zeros((2, 4))
    wide[:, ::2] = [[0.5, 0.1], [0.2, -0.1]]
    a = roll(state, wide[:, ::2])  # a strided view of the same commands
    b = roll(state, [[0.5, 0.1], [0.2, -0.1]])
    assert np.array_equal(a[0], b[0])
    with pytest.raises(ValueError):
        roll(state, np.zeros((2, 3)))


def test_backend_choice(jit_on, jit_off):
    robot = HolonomicRobot(2, max_step=0.005)
    with pytest.raises(ValueError, match="backend"):
        Rollout(robot, 0.005, 4, backend="fortran")
    assert Rollout(robot, 0.005, 4).backend == "numba"  # auto, with numba installed
    # CLUSTERSPACE_JIT=0 turns the compiled backend off: auto falls back, "numba" says why
    jit_off()
    assert Rollout(robot, 0.005, 4).backend == "numpy"
    with pytest.raises(ValueError, match="numba"):
        Rollout(robot, 0.005, 4, backend="numba")


def test_holonomic_kernel_gives_the_same_bits_over_many_steps_as_one_step_at_a_time(jit_on):
    """The compiled holonomic rollout keeps the mid-step heading's cosine and sine while the
    heading holds: robots that do not turn (a zero or a -0.0 heading among them) and robots
    that do, over 12 steps in one call, end bit for bit where 12 one-step calls (each
    evaluating its trigonometry afresh) take them."""
    robot = HolonomicRobot(6, tau=0.2, max_speed=1.0, max_turn_rate=1.0, max_accel=0.8,
                           max_step=0.005)
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -0.0], [3.0, -1.0, 2.5], [-2.0, 1.0, -3.0],
                     [0.5, 0.5, 1.0], [4.0, 4.0, -1.2]])
    state = robot.initial_state(pose)
    cmd = np.array([[0.5, 0.2, 0.0], [0.3, -0.4, 0.0], [0.8, 0.1, 0.0], [-0.6, 0.6, 0.7],
                    [0.2, 0.9, -0.4], [0.0, 0.0, 0.0]])
    many = Rollout(robot, 0.005, 12, backend="numba")
    one = Rollout(robot, 0.005, 1, backend="numba")
    poses, vels, final = many(state, cmd)
    s = state
    for j in range(12):
        p, v, s = one(s, cmd)
        assert np.array_equal(p[0], poses[j]) and np.array_equal(v[0], vels[j])
    assert np.array_equal(s.pose, final.pose) and np.array_equal(s.velocity, final.velocity)
    assert (final.pose[[0, 1, 2, 5], 2] == pose[[0, 1, 2, 5], 2]).all()  # headings held
    assert (final.pose[[3, 4], 2] != pose[[3, 4], 2]).all()  # and turned
