"""The compiled control tick and KIN against their numpy references.

With numba, a controller on a small generated cluster runs the whole tick as one compiled
call (:func:`clusterspace.control.controller.control_tick`), and ``cluster.forward`` runs the
generated kernel compiled. Each is checked here against the plain numpy path it replaces, on
random batches reaching every branch: PID with filtered derivative, integral bounds, rate,
speed and turn limits, the singularity guard (near-singular and singular configurations), the
dual rate, NaN/inf inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.base import SingularConfigurationError
from clusterspace.control.controller import (
    REASONS,
    ClusterController,
    CommandLimits,
    Gains,
    condition_number,
    control_tick,
    jacobi_condition,
    law_kernels,
)

GENERATED = ["line2", "line3", "triangle3", "triangle3_skew", "cross4"]


def random_fusable_controller(rng: np.random.Generator, cl, backend: str,
                              inverse: str = "exact") -> ClusterController:
    """A controller without extra terms (so the fused tick applies on numba for the exact
    inverse) reaching every branch of the law."""
    names = cl.cluster_vars

    def pick() -> dict[str, float]:
        return {nm: float(rng.uniform(0.1, 2.0)) for nm in names if rng.random() < 0.7}

    kp = pick() or {names[0]: 1.0}
    gains = Gains(
        kp=kp,
        kd=pick() if rng.random() < 0.5 else {},
        ki=pick() if rng.random() < 0.5 else {},
        i_limit=float(rng.uniform(0.05, 1.0)) if rng.random() < 0.5 else None,
        d_filter_s=float(rng.choice([0.0, 0.3])),
    )
    limits = CommandLimits(
        robot_speed=float(rng.uniform(0.2, 2.0)) if rng.random() < 0.8 else None,
        robot_turn_rate=float(rng.uniform(0.2, 2.0)) if rng.random() < 0.5 else None,
        cluster_rate={nm: float(rng.uniform(0.05, 1.0)) for nm in names if rng.random() < 0.3},
    )
    return ClusterController(
        cl, gains, feedforward=bool(rng.random() < 0.5), limits=limits,
        condition_limit=float(rng.choice([1e3, 20.0, 5.0])),
        jacobian_every=int(rng.choice([1, 1, 3])),
        uncontrolled=[nm for nm in names if rng.random() < 0.2 and nm not in kp],
        inverse=inverse, backend=backend,
    )


def random_robots(rng: np.random.Generator, cl) -> np.ndarray:
    """Robot poses: generic, or with robots 1 and 2 nearly (or exactly) on top of each other,
    the singular set of every built-in."""
    R = rng.uniform(-5, 5, cl.size)
    u = rng.random()
    if u < 0.25:
        R[3:5] = R[0:2] + rng.normal(0, 10.0 ** rng.uniform(-9, -2), 2)
    elif u < 0.3:
        R[3:5] = R[0:2]
    return R


def assert_same_tick(a, b, rtol: float = 1e-9, atol: float = 1e-11) -> None:
    (dRa, sa, ia), (dRb, sb, ib) = a, b
    if math.isfinite(ib.condition):
        # an SVD's sigma_min is accurate to about eps * sigma_max: near the singular set the
        # condition number (and the guard's factor) agree to eps * kappa only
        rtol = max(rtol, 1e-14 * ib.condition)
    assert (ia.reason, ia.saturated, ia.guard_active) == (ib.reason, ib.saturated,
                                                          ib.guard_active)
    np.testing.assert_allclose(dRa, dRb, rtol=rtol, atol=atol)
    np.testing.assert_allclose(ia.dC_cmd, ib.dC_cmd, rtol=rtol, atol=atol)
    np.testing.assert_allclose(ia.error, ib.error, rtol=0, atol=1e-12)
    assert ia.scale == pytest.approx(ib.scale, rel=rtol, abs=atol)
    if ib.condition > 1e15:  # singular to working precision: the digits are noise
        assert ia.condition > 1e15
    elif math.isfinite(ib.condition):
        assert ia.condition == pytest.approx(ib.condition, rel=rtol)
    else:
        assert ia.condition == ib.condition
    assert sa.tick == sb.tick
    np.testing.assert_allclose(sa.integral, sb.integral, rtol=rtol, atol=atol)
    np.testing.assert_allclose(sa.de_filtered, sb.de_filtered, rtol=rtol, atol=atol)
    assert (sa.e_prev is None) == (sb.e_prev is None)
    assert (sa.inverse_jacobian is None) == (sb.inverse_jacobian is None)
    if sb.inverse_jacobian is not None:
        np.testing.assert_allclose(sa.inverse_jacobian, sb.inverse_jacobian, rtol=1e-12,
                                   atol=1e-12)
    assert np.isfinite(dRa).all()


def random_tick_inputs(rng: np.random.Generator, C: np.ndarray) -> tuple:
    """A tick's estimate, setpoint, feed-forward and period near cluster pose ``C``: noisy,
    sometimes without feed-forward, now and then with a NaN estimate or an infinite
    setpoint or rate (the paths that hold)."""
    N = C.size
    C_hat = C + rng.normal(0, 0.05, N) * (rng.random() < 0.7)
    C_des = C + rng.normal(0, 2.0, N)
    dC = rng.normal(0, 0.5, N) if rng.random() < 0.8 else None
    if rng.random() < 0.05:
        C_hat[int(rng.integers(N))] = np.nan
    if rng.random() < 0.03:
        C_des[int(rng.integers(N))] = -np.inf
    if dC is not None and rng.random() < 0.05:
        dC[1] = np.inf
    return C_hat, C_des, dC, float(rng.uniform(0.01, 0.2))


@pytest.mark.parametrize("name", GENERATED)
def test_fused_tick_equals_the_numpy_controller_on_random_ticks(name):
    """Whole ticks, fused and compiled against the numpy controller step by step: random
    gains, limits, setpoints and feed-forward, near-singular and singular configurations,
    NaN and inf inputs."""
    rng = np.random.default_rng(sum(map(ord, name)))
    cl = cs.cluster(name)
    seen = dict.fromkeys(REASONS, 0) | {"saturated": 0, "held": 0}
    for _ in range(25):
        seed = int(rng.integers(1 << 30))
        a = random_fusable_controller(np.random.default_rng(seed), cl, "numba")
        b = random_fusable_controller(np.random.default_rng(seed), cl, "numpy")
        assert a.fused and not b.fused
        sa, sb = a.initial_state(), b.initial_state()
        C = cl.forward(random_robots(rng, cl))
        for _ in range(10):
            C_hat, C_des, dC, dt = random_tick_inputs(rng, C)
            held = sa.inverse_jacobian
            ra = a.step(sa, C_hat, C_des, dC, dt)
            rb = b.step(sb, C_hat, C_des, dC, dt)
            assert_same_tick(ra, rb)
            seen["held"] += held is not None and ra[1].inverse_jacobian is held
            sa, sb = ra[1], rb[1]
            seen[ra[2].reason] += 1
            seen["saturated"] += ra[2].saturated
    assert all(v > 0 for k, v in seen.items() if k != "singular"), seen


@pytest.mark.parametrize("name", ["triangle3", "line2"])
def test_fused_tick_at_and_near_the_singular_set_equals_the_numpy_controller(name):
    """Robots 1 and 2 approach each other until they coincide: the condition number grows,
    the guard fades the command and finally zeroes it; both paths agree all the way."""
    cl = cs.cluster(name)
    gains = Gains(kp={v: 0.7 for v in cl.cluster_vars})
    a = ClusterController(cl, gains, backend="numba", condition_limit=50.0)
    b = ClusterController(cl, gains, backend="numpy", condition_limit=50.0)
    assert a.fused
    R = np.random.default_rng(5).uniform(-3, 3, cl.size)
    reasons = set()
    for gap in [1.0, 0.1, 1e-2, 1e-4, 1e-7, 1e-10, 0.0]:
        R[3:5] = R[0:2] + gap * np.array([0.6, 0.8])
        C = cl.forward(R)
        C_des = C + 0.5
        ra = a.step(a.initial_state(), C, C_des, None, 0.1)
        rb = b.step(b.initial_state(), C, C_des, None, 0.1)
        if math.isfinite(rb[2].condition) and rb[2].condition > 1e6:
            # LAPACK's sigma_min is only accurate to eps * sigma_max there: compare loosely
            assert ra[2].condition == pytest.approx(rb[2].condition, rel=1e-4)
            np.testing.assert_allclose(ra[0], rb[0], rtol=1e-4, atol=1e-12)
            assert ra[2].reason == rb[2].reason
        else:
            assert_same_tick(ra, rb)
        reasons.add(ra[2].reason)
    assert "ill-conditioned" in reasons


def test_no_input_gives_zero_command_on_the_fused_tick():
    """NaN or inf in the estimate or the setpoint: zero velocity, "no input", the derivative
    history and the held J^-1 forgotten, the integral kept."""
    cl = cs.cluster("triangle3")
    ctrl = ClusterController(cl, Gains(kp={"xc": 1.0}, ki={"xc": 0.5}), backend="numba")
    assert ctrl.fused
    C = cl.forward(np.array([0, 0, 0, 10, 0, 0, 0, 10, 0.0]))
    _, state, _ = ctrl.step(ctrl.initial_state(), C, C + 1.0, None, 0.1)
    assert state.inverse_jacobian is not None and state.integral[0] != 0
    for bad in (np.nan, np.inf, -np.inf):
        for which in ("C_hat", "C_des"):
            C_hat, C_des = C.copy(), C + 1.0
            (C_hat if which == "C_hat" else C_des)[4] = bad
            dR, new, info = ctrl.step(state, C_hat, C_des, None, 0.1)
            assert np.array_equal(dR, np.zeros(9)) and info.reason == "no input"
            assert new.e_prev is None and new.inverse_jacobian is None
            assert np.array_equal(new.integral, state.integral)


def test_fused_tick_leaves_earlier_states_and_infos_unchanged():
    """States and infos are values: later ticks never write into arrays handed out before."""
    cl = cs.cluster("triangle3")
    ctrl = ClusterController(cl, Gains(kp={"xc": 1.0}, kd={"yc": 0.3}, ki={"p": 0.2}),
                             backend="numba", jacobian_every=2)
    C = cl.forward(np.array([0, 0, 0, 10, 0, 0, 0, 10, 0.0]))
    state = ctrl.initial_state()
    kept = []
    for k in range(6):
        dR, state, info = ctrl.step(state, C + 0.01 * k, C + 1.0, None, 0.1)
        kept.append((dR, state, info, [np.copy(x) for x in (dR, state.integral, state.e_prev,
                                                              state.de_filtered, info.dC_cmd,
                                                              state.inverse_jacobian)]))
    for dR, s, info, copies in kept:
        for now, then in zip((dR, s.integral, s.e_prev, s.de_filtered, info.dC_cmd,
                              s.inverse_jacobian), copies, strict=True):
            assert np.array_equal(now, then)
    # the dual rate holds one J^-1 for two ticks
    assert kept[1][1].inverse_jacobian is kept[0][1].inverse_jacobian
    assert kept[2][1].inverse_jacobian is not kept[1][1].inverse_jacobian


def test_fused_tick_takes_its_own_last_state_as_it_takes_any_other():
    """The servo loop hands back the state the fused tick returned (taken without checks);
    the same states rebuilt as new objects (checked), and an older state given again, give
    the same ticks."""
    from dataclasses import replace

    cl = cs.cluster("triangle3")
    gains = Gains(kp={"xc": 1.0, "p": 0.5}, kd={"yc": 0.3}, ki={"q": 0.2}, d_filter_s=0.3)
    a = ClusterController(cl, gains, backend="numba", jacobian_every=3)
    b = ClusterController(cl, gains, backend="numba", jacobian_every=3)
    C = cl.forward(np.array([0, 0, 0, 10, 0, 0, 0, 10, 0.0]))
    sa, sb = a.initial_state(), b.initial_state()
    states = []
    for k in range(9):
        C_hat = C + 0.02 * k
        ra = a.step(sa, C_hat, C + 1.0, None, 0.1)
        rb = b.step(replace(sb), C_hat, C + 1.0, None, 0.1)  # never b's own last state
        assert_same_tick(ra, rb)
        sa, sb = ra[1], rb[1]
        states.append(sa)
    again = a.step(states[4], C, C + 1.0, None, 0.1)  # an older state: the checked path
    assert_same_tick(again, b.step(replace(states[4]), C, C + 1.0, None, 0.1))
    assert_same_tick(a.step(sa, C, C + 1.0, None, 0.1), b.step(replace(sa), C, C + 1.0,
                                                              None, 0.1))


def test_fused_tick_accepts_what_the_general_path_accepts():
    """Lists, integer arrays and states built by hand take the checked path and give the
    same command; bad shapes are refused naming the input."""
    cl = cs.cluster("line2")
    a = ClusterController(cl, Gains(kp={"d": 1.0}, ki={"xc": 0.3}), backend="numba")
    b = ClusterController(cl, Gains(kp={"d": 1.0}, ki={"xc": 0.3}), backend="numpy")
    C = np.array([0, 0, 0, 0, 0, 1.0])
    from clusterspace.control.controller import ControllerState
    s = ControllerState(3, [0.1] * 6, [0.0] * 6, [0.0] * 6)
    ra = a.step(s, C.tolist(), (C + 1).astype(np.float32), [0] * 6, 0.1)
    rb = b.step(s, C, C + 1, np.zeros(6), 0.1)
    assert_same_tick(ra, rb)
    with pytest.raises(ValueError, match="C_des: expected shape"):
        a.step(a.initial_state(), C, C[:5], None, 0.1)
    with pytest.raises(ValueError, match="dt"):
        a.step(a.initial_state(), C, C, None, float("nan"))


def test_float64_arrays_from_numbas_cache_take_the_fused_tick(monkeypatch):
    """Arrays that numba kernels loaded from its disk cache return carry an unpickled float64
    dtype (equal to numpy's, not the same object): the servo loop's fast path still takes
    them, with the same command."""
    import pickle

    cl = cs.cluster("triangle3")
    a = ClusterController(cl, Gains(kp={v: 1.0 for v in ("xc", "yc", "p")}), backend="numba")
    f64 = pickle.loads(pickle.dumps(np.dtype(np.float64)))
    C = cl.forward(np.array([0.0, 0, 0, 5, 1, 0, 1, 5, 0]))
    odd = [np.zeros(9, dtype=f64) for _ in range(3)]
    odd[0][:], odd[1][:] = C, C + 0.1
    assert odd[0].dtype is not np.dtype(np.float64)
    calls = []
    fused = a._step_fused
    monkeypatch.setattr(a, "_step_fused", lambda *args: calls.append(1) or fused(*args))
    got = a.step(a.initial_state(), *odd, 0.1)
    assert calls == [1]
    assert_same_tick(got, a.step(a.initial_state(), C, C + 0.1, np.zeros(9), 0.1))


def test_extra_terms_other_strategies_and_planar_take_the_step_by_step_path():
    cl = cs.cluster("triangle3")
    g = Gains(kp={"xc": 1.0})
    assert ClusterController(cl, g, backend="numba").fused
    assert not ClusterController(cl, g, backend="numba", inverse="dls").fused
    assert not ClusterController(cl, g, backend="numba",
                                 extra_terms=[lambda ctx: 0 * ctx.error]).fused
    assert not ClusterController(cs.cluster("triangle3", convention="compass"), g,
                                 backend="numba").fused
    assert not ClusterController(cs.cluster("triangle3[213]"), g, backend="numba").fused
    big = cs.cluster("planar", n=40)
    ctrl = ClusterController(big, Gains(kp={"xc": 1.0, "d": 0.5}), backend="numba")
    assert not ctrl.fused
    C = big.forward(np.random.default_rng(2).uniform(-20, 20, big.size))
    dR, state, info = ctrl.step(ctrl.initial_state(), C, C + 0.5, None, 0.1)
    assert np.isfinite(dR).all() and math.isfinite(info.condition)
    assert not isinstance(state.inverse_jacobian, np.ndarray)  # the O(n) operator, no matrix


@pytest.mark.parametrize(("name", "inverse"), [("planar", "exact"), ("planar", "dls"),
                                             ("triangle3", "dls"), ("line3", "dls")])
def test_step_by_step_compiled_tick_equals_the_numpy_controller_bit_for_bit(name, inverse):
    """A tick that is not one compiled call (a planar cluster's operator J^-1, another
    strategy) runs the compiled ``_into`` law kernels step by step: whole ticks equal the
    numpy controller's bit for bit, with random gains, limits, dual rate, NaN and inf inputs;
    states and infos handed out earlier stay unchanged."""
    rng = np.random.default_rng(sum(map(ord, name + inverse)))
    cl = cs.cluster(name, n=7) if name == "planar" else cs.cluster(name)
    seen = dict.fromkeys(REASONS, 0) | {"saturated": 0, "held": 0}
    for _ in range(20):
        seed = int(rng.integers(1 << 30))
        a = random_fusable_controller(np.random.default_rng(seed), cl, "numba", inverse)
        b = random_fusable_controller(np.random.default_rng(seed), cl, "numpy", inverse)
        assert not a.fused and a._into and not b._into
        sa, sb = a.initial_state(), b.initial_state()
        C = cl.forward(random_robots(rng, cl))
        kept = []
        for _ in range(8):
            C_hat, C_des, dC, dt = random_tick_inputs(rng, C)
            held = sa.inverse_jacobian
            (dRa, sa, ia), (dRb, sb, ib) = a.step(sa, C_hat, C_des, dC, dt), b.step(
                sb, C_hat, C_des, dC, dt)
            assert (ia.reason, ia.saturated, ia.guard_active, ia.scale, ia.condition) == (
                ib.reason, ib.saturated, ib.guard_active, ib.scale, ib.condition)
            for x, y in ((dRa, dRb), (ia.dC_cmd, ib.dC_cmd), (ia.error, ib.error),
                         (sa.integral, sb.integral), (sa.de_filtered, sb.de_filtered)):
                np.testing.assert_array_equal(x, y)
            assert sa.tick == sb.tick and (sa.e_prev is None) == (sb.e_prev is None)
            kept.append([x.copy() for x in (dRa, ia.dC_cmd, sa.integral, sa.de_filtered)])
            kept[-1].append((dRa, ia.dC_cmd, sa.integral, sa.de_filtered))
            seen["held"] += held is not None and sa.inverse_jacobian is held
            seen[ia.reason] += 1
            seen["saturated"] += ia.saturated
        for *copies, arrays in kept:
            for x, y in zip(copies, arrays, strict=True):
                np.testing.assert_array_equal(x, y)
    assert all(v > 0 for k, v in seen.items() if k not in ("singular", "ill-conditioned")), seen


def test_a_user_defined_cluster_gets_the_fused_tick():
    """A cluster defined at run time (kernels compiled from generated source, no file) gets
    the fused tick too, equal to the numpy path."""
    from clusterspace.kinematics.builtins import BUILTINS

    args = BUILTINS["line2"].define_args()
    cl = cs.define_cluster(**{**args, "name": "pair_for_fused_tick"})
    assert cl.has_closed_form_inverse
    g = Gains(kp={"xc": 0.5, "thc": 0.5, "d": 0.8})
    a, b = ClusterController(cl, g, backend="numba"), ClusterController(cl, g, backend="numpy")
    assert a.fused
    C = np.array([1.0, 2.0, 0.3, 0.0, 0.0, 1.5])
    assert_same_tick(a.step(a.initial_state(), C, C + 0.4, None, 0.1),
                     b.step(b.initial_state(), C, C + 0.4, None, 0.1))


# ----------------------------------------------------------------------------- kernels
def test_jacobi_condition_equals_the_svd_condition_number():
    """The condition number compiled into the fused tick against numpy's SVD: random,
    graded, near-singular, rank-deficient and non-finite matrices, and J^-1 of every
    built-in near its singular set."""
    fast = law_kernels("numba").jacobi_condition
    rng = np.random.default_rng(8)
    mats = []
    for n in (1, 2, 3, 6, 9, 12):
        for _ in range(30):
            mats.append(rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3))
        U, _ = np.linalg.qr(rng.normal(size=(n, n)))
        V, _ = np.linalg.qr(rng.normal(size=(n, n)))
        mats.append(U @ np.diag(np.logspace(0, -8, n)) @ V.T)  # kappa 1e8, known
        mats.append(np.eye(n))
        for scale in (1e-150, 1e-100, 1e100, 1e150):  # the rotations' squares out of range
            mats.append(rng.normal(size=(n, n)) * scale)
    for name in GENERATED:
        cl = cs.cluster(name)
        for _ in range(40):
            try:
                mats.append(cl.inverse_jacobian(cl.forward(random_robots(rng, cl))))
            except SingularConfigurationError:
                pass
    for M in mats:
        ref = condition_number(M)
        got = fast(M)
        assert got == jacobi_condition(M)  # the plain function is the compiled one's source
        if ref < 1e6:
            assert got == pytest.approx(ref, rel=1e-10)
        elif ref < 1e15:  # the SVD's sigma_min is accurate to eps * sigma_max only
            assert got == pytest.approx(ref, rel=1e-16 * ref * 50)
        else:  # singular to working precision: both say so, the digits are noise
            assert got > 1e15
    singular = [np.zeros((3, 3)), np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones((4, 4))]
    for M in singular:
        assert fast(M) > 1e15 and condition_number(M) > 1e15
    for bad in (np.nan, np.inf):
        M = np.eye(4)
        M[2, 1] = bad
        assert fast(M) == math.inf


def test_singularity_guard_compiled_equals_numpy():
    plain, fast = law_kernels("numpy"), law_kernels("numba")
    rng = np.random.default_rng(4)
    for _ in range(200):
        dR = rng.normal(0, 2, 9)
        args = (dR, bool(rng.random() < 0.9), float(10 ** rng.uniform(0, 5)),
                float(rng.choice([5.0, 1e3, math.inf])))
        a, b = plain.singularity_guard(*args), fast.singularity_guard(*args)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:] == b[1:]
        if not args[1]:
            assert a[1:] == (True, REASONS.index("singular"), 0.0) and not a[0].any()


def test_control_tick_source_is_the_documented_step_order():
    """The fused tick composes the law kernels by name (each law written once)."""
    code = control_tick.__code__.co_names
    for name in ("cluster_law_into", "cluster_rate_limit_into", "inverse_jacobian1_into",
                 "condition_number", "singularity_guard_into", "robot_limits_and_windup_into"):
        assert name in code


@pytest.mark.parametrize("name", ["triangle3", "line2", "cross4"])
def test_law_kernels_into_given_arrays_equal_the_reference_kernels(name):
    """The fused tick's allocation-free forms (compiled and plain) give the reference numpy
    kernels' numbers bit for bit: no input, saturation, overflow, guard and windup reached."""
    plain, fast = law_kernels("numpy"), law_kernels("numba")
    rng = np.random.default_rng(sum(map(ord, name)) + 7)
    cl = cs.cluster(name)
    N = cl.size
    seen = {"no input": 0, "cut": 0, "scaled": 0, "frozen": 0, "guard": 0, "overflow": 0}
    for _ in range(300):
        ctrl = random_fusable_controller(np.random.default_rng(int(rng.integers(1 << 30))),
                                         cl, "numpy")
        law = ctrl.law
        C_hat, C_des = rng.normal(0, 4, N), rng.normal(0, 4, N)
        if rng.random() < 0.05:
            C_des[int(rng.integers(N))] = np.inf
        args = (law, C_hat, C_des, rng.normal(0, 1, N), rng.normal(0, 4, N),
                rng.normal(0, 1, N), rng.normal(0, 1, N), float(rng.uniform(0.01, 0.2)),
                float(rng.choice([0.0, 0.3])), bool(rng.random() < 0.8))
        ok, e, u, de_f, i_next = plain.cluster_law(*args)
        for k in (plain, fast):
            got = np.full((4, N), np.nan)
            assert k.cluster_law_into(*args, *got) == ok
            for a, b in zip((e, u, de_f, i_next), got, strict=True):
                np.testing.assert_array_equal(a, b)
        seen["no input"] += not ok
        if not ok:
            continue
        u_sat, cut = plain.cluster_rate_limit(law, u)
        seen["cut"] += cut
        for k in (plain, fast):
            got = np.empty(N)
            assert k.cluster_rate_limit_into(law, u, got) == cut
            np.testing.assert_array_equal(got, u_sat)
        dR = rng.normal(0, 2, N) * (1e300 if rng.random() < 0.05 else 1.0)
        if rng.random() < 0.05:
            dR[0] = np.nan
        g = (bool(rng.random() < 0.9), float(10 ** rng.uniform(0, 4)),
             float(rng.choice([50.0, math.inf])))
        dRg, guard, reason, scale = plain.singularity_guard(dR, *g)
        seen["guard"] += guard
        for k in (plain, fast):
            got = dR.copy()
            assert k.singularity_guard_into(got, *g) == (guard, reason, scale)
            np.testing.assert_array_equal(got, dRg)
        lim = (ctrl._layout, float(rng.choice([0.5, np.inf])), float(rng.choice([0.3, np.inf])),
               scale, cut, guard)
        ref = plain.robot_limits_and_windup(law, dRg, u_sat, u, e, args[6], i_next, *lim)
        seen["scaled"] += ref[3] < scale
        seen["frozen"] += bool((ref[2] != i_next).any())
        seen["overflow"] += bool(np.isfinite(dRg).all() and (np.abs(dRg) > 1e200).any())
        for k in (plain, fast):
            dR_got, i_got, dC_got = dRg.copy(), i_next.copy(), np.empty(N)
            rest = k.robot_limits_and_windup_into(law, dR_got, u_sat, u, e, args[6], i_got,
                                                  *lim, dC_got)
            assert rest == (ref[3], ref[4], ref[5])
            for a, b in zip((ref[0], ref[1], ref[2]), (dR_got, dC_got, i_got), strict=True):
                np.testing.assert_array_equal(a, b)
    assert all(v > 0 for v in seen.values()), seen


# ----------------------------------------------------------------------------- KIN
@pytest.mark.parametrize("name", GENERATED)
def test_compiled_forward_equals_the_batched_numpy_kernel(name):
    """``cluster.forward`` of one configuration (the compiled kernel) against the batched
    numpy kernel and the plain-Python scalar kernel, angles wrapped alike."""
    cl = cs.cluster(name)
    rng = np.random.default_rng(1)
    R = np.array([random_robots(rng, cl) for _ in range(300)])
    R[:20] *= 1e6
    batch = cl.forward(R)
    one = np.array([cl.forward(r) for r in R])
    assert cl._compiled_forward  # the compiled path ran
    np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-9)
    angles = list(cl._c_angles)
    assert (np.abs(one[:, angles]) <= math.pi).all()
    for r in R[:50]:
        py = np.array(cl._forward1(r.tolist()))
        py[angles] = math.pi - np.mod(math.pi - py[angles], 2 * math.pi)
        np.testing.assert_allclose(cl.forward(r), py, rtol=1e-13, atol=1e-13)
    # lists and other dtypes take the checked path, with the same values
    np.testing.assert_allclose(cl.forward(R[0].tolist()), one[0], rtol=1e-13, atol=1e-13)


def test_compiled_forward_rejects_non_finite_robot_poses_naming_them():
    cl = cs.cluster("triangle3")
    R = np.array([0, 0, 0, 10, 0, 0, 0, 10, 0.0])
    cl.forward(R)
    for bad in (np.nan, np.inf):
        R2 = R.copy()
        R2[4] = bad
        with pytest.raises(ValueError, match="R: expected finite values"):
            cl.forward(R2)


@pytest.mark.parametrize("name", GENERATED)
def test_reduced_condition_of_the_fused_tick_equals_the_svd(name):
    """Every built-in's J^-1 has headings ``theta_i = thc + phi_i``: the fused tick takes the
    condition number from the smaller block (heading_reduced_condition), equal to numpy's
    SVD of the whole J^-1, near the singular set too."""
    from clusterspace.control.controller import compiled_condition, heading_structure

    cl = cs.cluster(name)
    structure = heading_structure(cl)
    assert structure is not None and structure["PHI"].size == cl.n
    # the centroid's columns are orthogonal to the rest (J J^-1 = I): left out of the rotations
    centroid = [cl.index(v) for v in cl.cluster_vars[:2]]
    assert set(centroid) <= set(structure["REST"]) - set(structure["KEEP"])
    assert structure["ORTHO"].size == structure["REST"].size - structure["KEEP"].size
    fast = compiled_condition(cl)
    full = law_kernels("numba").jacobi_condition
    assert fast is not full
    rng = np.random.default_rng(6)
    for _ in range(200):
        try:
            M = cl.inverse_jacobian(cl.forward(random_robots(rng, cl)))
        except SingularConfigurationError:
            continue
        ref = condition_number(M)
        for got in (fast(M), full(M)):
            if ref > 1e15:  # singular to working precision: both say so, digits are noise
                assert got > 1e15
            else:
                assert got == pytest.approx(ref, rel=max(1e-10, 1e-14 * ref))
    M[4, 0] = np.nan
    assert fast(M) == math.inf


def test_reduced_condition_needs_the_structure_in_the_source():
    """A cluster defined at run time has no source file to read the structure from: the
    full Jacobi condition runs (and a structure that does not hold is refused)."""
    from clusterspace.control.controller import compiled_condition, heading_structure
    from clusterspace.kinematics.builtins import BUILTINS

    cl = cs.define_cluster(**{**BUILTINS["line2"].define_args(), "name": "pair_no_source"})
    assert heading_structure(cl) is None
    assert compiled_condition(cl) is law_kernels("numba").jacobi_condition
    assert heading_structure(cs.cluster("planar", n=5)) is None


def test_compiled_select_equals_numpy_where():
    """The law's element choice: compiled as a loop, numpy.where in the reference."""
    fast = law_kernels("numba").select
    rng = np.random.default_rng(9)
    for n in (1, 6, 9, 300):
        mask = rng.random(n) < 0.5
        a, b = rng.normal(size=n), rng.normal(size=n)
        a[0], b[-1] = np.nan, -np.inf
        np.testing.assert_array_equal(fast(mask, a, b), np.where(mask, a, b))


@pytest.mark.parametrize("name", GENERATED + ["triangle3_4dof"])
def test_the_generated_inverse_jacobian_into_an_array_equals_its_list_form(name):
    """The ``_into`` form of a generated J^-1 (what the fused tick calls) and the list
    form (what its ``_list_into`` fallback copies) give the list form's numbers bit for bit,
    compiled, entries row by row."""
    from clusterspace.control.controller import _compiled_inverse_jacobian_into

    cl = cs.cluster(name)
    k1 = cl._inverse_jacobian1
    N = cl.size
    into = _compiled_inverse_jacobian_into(k1, "test", cache=False)
    bare = type(k1)(k1.__code__, {**k1.__globals__}, k1.__name__)  # no _into beside it
    del bare.__globals__[k1.__name__ + "_into"]
    fallback = _compiled_inverse_jacobian_into(bare, "test_fallback", cache=False)
    rng = np.random.default_rng(N)
    for _ in range(20):
        C = rng.normal(0.0, 3.0, N)
        ref = np.array(k1(C), dtype=float)
        for f in (into, fallback):
            out = np.full(N * N, np.nan)
            f(C, out)
            assert np.array_equal(out, ref, equal_nan=True)
