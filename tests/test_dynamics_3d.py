"""4-DOF rigid bodies (surge, sway, heave, yaw) and the cluster-space dynamics of 4-DOF
clusters: the BlueROV2 and blimp presets, net weight, the cluster-space model integrated
against the robots simulated directly, the dynamic plant and the force laws in 3-D."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clusterspace.base import wrap_angle
from clusterspace.control.dynamic_control import (
    DynamicClusterController,
    partitioned_force,
)
from clusterspace.kinematics import cluster
from clusterspace.kinematics.cluster_dynamics import inverse_jacobian_rate
from clusterspace.models.dynamics import (
    ClusterDynamics,
    Environment,
    G,
    bluerov2_heavy,
    body_rotation,
    derivative,
    four_dof_actuation,
    indoor_blimp,
    kinetic_energy,
    otter_usv,
    step,
    world_coriolis_matrix,
    world_forces,
    world_terms,
)
from clusterspace.scenario.schema import load_scenario, parse_scenario
from clusterspace.sim.dynamic_plant import DynamicPlant


def _spread_4dof(cl, rng, spread=3.0):
    """4-DOF robots well apart, yaws anywhere (far from the clusters' singularities)."""
    while True:
        R = rng.uniform(-spread, spread, cl.size)
        R[3::4] = rng.uniform(-math.pi, math.pi, cl.n)
        if cl.condition(cl.forward(R)) < 50:
            return R


def _inputs(model, n, seed):
    """Smooth random actuator commands u(t) (n, k), about a third of the limits."""
    rng = np.random.default_rng(seed)
    k = model.actuation.size
    half = model.actuation.upper
    a = rng.uniform(-0.2, 0.2, (3, n, k))
    w = rng.uniform(0.3, 2.0, (3, n, k))
    ph = rng.uniform(0, 2 * np.pi, (3, n, k))
    base = rng.uniform(-0.3, 0.3, (n, k))

    def u(t):
        return half * (base + (a * np.sin(w * t + ph)).sum(axis=0))

    return u


# ---------------------------------------------------------------------------- the bodies
def test_presets_are_4dof_bodies_with_their_published_or_stated_figures():
    rov = bluerov2_heavy()
    assert rov.dof == 4 and rov.M.shape == (4, 4)
    np.testing.assert_allclose(np.diag(rov.M), [13.5 + 6.36, 13.5 + 7.12, 13.5 + 18.68,
                                                0.37 + 0.222])
    assert rov.net_weight == pytest.approx((13.5 - 13.4) * G)  # slightly heavy
    assert rov.actuation.names == ("X", "Y", "Z", "N")
    blimp = indoor_blimp()
    assert blimp.actuation.names == ("X", "Z", "N")  # no sideways thrust
    assert blimp.net_weight == pytest.approx(0.02 * G)
    assert 0 < blimp.mass < 2  # about the air it displaces: 1.28 kg for 2 m x 1 m


def test_bad_4dof_parameters_are_rejected_naming_the_field():
    rov = bluerov2_heavy()
    with pytest.raises(ValueError, match="added_mass: expected 4 numbers"):
        rov.with_(added_mass=np.ones(3))
    with pytest.raises(ValueError, match="net_weight"):
        rov.with_(net_weight=float("nan"))
    with pytest.raises(ValueError, match=r"environment\.wind"):
        rov.with_(wind=[1.0, 0.0])
    with pytest.raises(ValueError, match="actuation: expected an Actuation with 4 body axes"):
        rov.with_(actuation=otter_usv(fully_actuated=True).actuation)
    with pytest.raises(ValueError, match="x_max"):
        four_dof_actuation(0.0, 1.0, 1.0, 1.0)


def test_a_heavy_rov_sinks_at_the_speed_where_drag_balances_its_net_weight():
    rov = bluerov2_heavy().with_(net_weight=10.0)
    X = np.zeros(8)
    for _ in range(300):  # 30 s, no thrust
        X = step(rov, X, np.zeros(4), 0.1)
    lin, quad = rov.linear_damping[2], rov.quadratic_damping[2]
    w_terminal = -(-lin + math.sqrt(lin * lin + 4 * quad * 10.0)) / (2 * quad)
    assert X[6] == pytest.approx(w_terminal, rel=1e-6)
    assert X[2] < -4.0 and abs(X[4]) < 1e-12 and abs(X[5]) < 1e-12  # straight down


def test_heave_is_decoupled_and_a_coasting_neutral_body_loses_energy():
    rov = bluerov2_heavy().with_(net_weight=0.0)
    X = np.array([0, 0, 0, 0.3, 0.5, -0.2, 0.3, 0.4])  # surging, swaying, sinking, turning
    E = [float(kinetic_energy(rov, X[4:]))]
    for _ in range(50):
        X = step(rov, X, np.zeros(4), 0.05)
        E.append(float(kinetic_energy(rov, X[4:])))
    assert np.all(np.diff(E) < 0)  # passive: Coriolis does no work, damping takes energy
    # the same start without the vertical motion has the same horizontal motion
    Y = np.array([0, 0, 0, 0.3, 0.5, -0.2, 0.0, 0.4])
    for _ in range(50):
        Y = step(rov, Y, np.zeros(4), 0.05)
    np.testing.assert_allclose(X[[0, 1, 3, 4, 5, 7]], Y[[0, 1, 3, 4, 5, 7]], atol=1e-12)


def test_robot_space_terms_of_a_4dof_body():
    rov = bluerov2_heavy(environment=Environment(current=[0.2, -0.1]))
    rng = np.random.default_rng(4)
    R, dR = rng.normal(size=4), rng.normal(size=4) * 0.3
    Mr, Vr, Gr = world_terms(rov, R, dR)
    T = body_rotation(rov, R[3])
    np.testing.assert_allclose(Mr, T @ rov.M @ T.T, atol=1e-12)
    assert Mr[2, 2] == rov.M[2, 2] and Mr[2, :2].tolist() == [0.0, 0.0]  # heave apart
    # at rest in still water only the net weight is left: a constant vertical force
    calm = rov.with_(current=[0.0, 0.0])
    _, V0, G0 = world_terms(calm, R, np.zeros(4))
    np.testing.assert_allclose(V0, 0.0, atol=1e-12)
    np.testing.assert_allclose(G0, [0, 0, rov.net_weight, 0], atol=1e-12)
    # R_ddot from the robot-space terms is the body equations' acceleration, rotated
    u = np.array([20.0, -10.0, 5.0, 1.0])
    Xd = derivative(rov, np.concatenate([R, T.T @ dR]), u)
    Sdot = np.zeros((4, 4))
    Sdot[0, 1], Sdot[1, 0] = -dR[3], dR[3]
    Rdd = T @ Xd[4:] + Sdot @ dR  # d/dt (T nu) = T nu_dot + T_dot nu
    F_r = world_forces(rov, R, u)
    np.testing.assert_allclose(Mr @ Rdd + Vr + Gr, F_r, atol=1e-9)
    # dM_r/dt - 2 C_r is skew-symmetric
    Mdot = Sdot @ Mr - Mr @ Sdot
    A = Mdot - 2 * world_coriolis_matrix(rov, R, dR)
    np.testing.assert_allclose(A, -A.T, atol=1e-12)


# ---------------------------------------------------------------------------- cluster space
def test_4dof_inverse_jacobian_rates_match_finite_differences():
    for name in ("line2_4dof", "triangle3_4dof"):
        cl = cluster(name)
        rate = inverse_jacobian_rate(cl)
        assert rate.source == "stored"
        rng = np.random.default_rng(8)
        C0 = cl.forward(_spread_4dof(cl, rng))
        dC, ddC, h = rng.normal(size=cl.size), rng.normal(size=cl.size) * 0.3, 1e-5
        for t in (0.0, 0.5, 1.0):
            C, v = C0 + dC * t + 0.5 * ddC * t * t, dC + ddC * t
            fd = (cl.inverse_jacobian(C0 + dC * (t + h) + 0.5 * ddC * (t + h) ** 2)
                  - cl.inverse_jacobian(C0 + dC * (t - h) + 0.5 * ddC * (t - h) ** 2)) / (2 * h)
            A = rate.rate(C, v)
            assert np.abs(A - fd).max() <= 1e-7 * max(1.0, np.abs(fd).max()), name
            np.testing.assert_allclose(rate.bias(C, v), A @ v, atol=1e-10)


def test_triangle3_4dof_cluster_acceleration_is_the_robots_acceleration():
    """``J^-1 C_ddot + (d/dt J^-1) C_dot`` from the cluster-space model is the robots'
    own acceleration under the same forces, at random states (the blimp: sway unforced)."""
    cl = cluster("triangle3_4dof")
    for model in (bluerov2_heavy(environment=Environment(current=[0.1, 0.2])), indoor_blimp()):
        dyn = ClusterDynamics(cl, model)
        rng = np.random.default_rng(9)
        for _ in range(3):
            R = _spread_4dof(cl, rng)
            nu = rng.normal(size=12) * 0.3
            u = _inputs(model, 3, 1)(rng.uniform(0, 10))
            P = R.reshape(3, 4)
            T = body_rotation(model, P[:, 3])
            dR = np.einsum("nij,nj->ni", T, nu.reshape(3, 4)).ravel()
            C, dC = cl.forward(R), cl.cluster_velocity(R, dR)
            F_r = world_forces(model, P, u).ravel()
            ddC = dyn.acceleration(C, dC, dyn.cluster_forces(C, F_r))
            Rdd = cl.inverse_jacobian(C) @ ddC + dyn.rate.bias(C, dC)
            X = np.concatenate([P, nu.reshape(3, 4)], axis=1)
            nud = derivative(model, X, u)[:, 4:]
            r = nu.reshape(3, 4)[:, 3]
            Tdot_nu = np.zeros((3, 4))  # d/dt T = T S(r): (-r v, r u) rotated
            Tdot_nu[:, :2] = np.einsum("nij,nj->ni", T[:, :2, :2],
                                       np.stack([-r * nu.reshape(3, 4)[:, 1],
                                                 r * nu.reshape(3, 4)[:, 0]], axis=1))
            want = (np.einsum("nij,nj->ni", T, nud) + Tdot_nu).ravel()
            np.testing.assert_allclose(Rdd, want, atol=1e-8 * max(1.0, np.abs(want).max()))


def _cluster_space(dyn, R0, nu0, u, T):
    cl, model, n = dyn.cluster, dyn.model, dyn.n
    P0 = R0.reshape(n, 4)
    dR0 = np.einsum("nij,nj->ni", body_rotation(model, P0[:, 3]), nu0.reshape(n, 4)).ravel()
    C0, N = cl.forward(R0), cl.size
    dC0 = cl.cluster_velocity(R0, dR0)

    def f(t, Y):
        C, dC = Y[:N], Y[N:]
        F_r = world_forces(model, cl.inverse(C).reshape(n, 4), u(t)).ravel()
        return np.concatenate([dC, dyn.acceleration(C, dC, dyn.cluster_forces(C, F_r))])

    return solve_ivp(f, (0, T), np.concatenate([C0, dC0]), method="DOP853", rtol=1e-11,
                     atol=1e-11, dense_output=True)


def test_4dof_cluster_space_model_integrated_forward_matches_the_robot_space_simulation():
    """line2_4dof of two BlueROV2s in a current, with their net weight (G_c is not zero):
    the cluster-space model integrated over 10 s under random forces stays within 1e-6 of
    the robots simulated one by one."""
    cl = cluster("line2_4dof")
    model = bluerov2_heavy(environment=Environment(current=[0.2, -0.1]))
    dyn = ClusterDynamics(cl, model)
    rng = np.random.default_rng(1)
    R0 = _spread_4dof(cl, rng)
    nu0 = rng.normal(size=cl.size) * 0.2
    u = _inputs(model, cl.n, seed=7)
    T = 10.0
    X0 = np.concatenate([R0.reshape(2, 4), nu0.reshape(2, 4)], axis=1).ravel()
    robot = solve_ivp(lambda t, X: derivative(model, X.reshape(2, 8), u(t)).ravel(), (0, T),
                      X0, method="DOP853", rtol=1e-11, atol=1e-11, dense_output=True)
    clus = _cluster_space(dyn, R0, nu0, u, T)
    assert robot.success and clus.success
    worst = moved = 0.0
    for t in np.linspace(0, T, 41):
        P = robot.sol(t).reshape(2, 8)[:, :4]
        Q = cl.inverse(clus.sol(t)[: cl.size]).reshape(2, 4)
        err = np.concatenate([(P - Q)[:, :3].ravel(), wrap_angle(P[:, 3] - Q[:, 3])])
        worst = max(worst, float(np.abs(err).max()))
        moved = max(moved, float(np.abs(P[:, :3] - R0.reshape(2, 4)[:, :3]).max()))
    print(f"line2_4dof BlueROV2: largest robot-pose difference over {T} s: {worst:.2e} "
          f"(robots moved up to {moved:.1f} m)")
    assert moved > 0.5
    assert worst < 1e-6


def test_the_partitioned_law_compensates_the_net_weight_through_G_c():
    cl = cluster("line2_4dof")
    rov = bluerov2_heavy().with_(net_weight=5.0)
    dyn = ClusterDynamics(cl, rov)
    C = np.array([1.0, 2.0, -5.0, 0.3, 0.2, 0.1, -0.4, 2.0])
    N = cl.size
    F_c = partitioned_force(dyn, C, np.zeros(N), C, np.zeros(N), np.zeros(N), np.ones(N),
                            np.ones(N))
    F_r = dyn.robot_forces(C, F_c).reshape(2, 4)  # at the setpoint: hold against the weight
    np.testing.assert_allclose(F_r, [[0, 0, 5.0, 0], [0, 0, 5.0, 0]], atol=1e-9)
    ctrl = DynamicClusterController(dyn, "partitioned", bandwidth=0.5)
    u = ctrl.step(cl.inverse(C), np.zeros(N), C, np.zeros(N), np.zeros(N), 0.1)
    np.testing.assert_allclose(u, [[0, 0, 5.0, 0], [0, 0, 5.0, 0]], atol=1e-9)


def test_the_cluster_model_rejects_a_body_of_the_wrong_dimension():
    with pytest.raises(ValueError, match="cluster: expected a 4-DOF Cluster"):
        ClusterDynamics(cluster("line2"), bluerov2_heavy())
    with pytest.raises(ValueError, match="cluster: expected a planar Cluster"):
        ClusterDynamics(cluster("line2_4dof"), otter_usv())


# ---------------------------------------------------------------------------- the plant
def test_the_dynamic_plant_integrates_4dof_bodies_in_force_mode():
    rov = bluerov2_heavy()
    plant = DynamicPlant(rov, [[0, 0, -5, 0], [4, 0, -5, math.pi / 2]], [],
                         np.random.default_rng(0), internal_step=0.05)
    assert plant.command_names == ("X", "Y", "Z", "N")
    plant.actuate(0.0, np.array([[30.0, 0, rov.net_weight, 0], [0, 0, rov.net_weight, 0]]))
    plant.advance(10.0)
    P = plant.true_poses()
    assert P[0, 0] > 2.0 and abs(P[0, 1]) < 1e-9  # surging east at constant depth
    np.testing.assert_allclose(P[:, 2], -5.0, atol=1e-9)  # the thrust holds the weight
    np.testing.assert_allclose(P[1], [4, 0, -5, math.pi / 2], atol=1e-9)
    assert plant.effort["peak"][0] == 30.0


def test_a_blimp_follows_forward_climb_and_yaw_commands_but_has_no_sway():
    blimp = indoor_blimp()
    plant = DynamicPlant(blimp, [0, 0, 5, 0], [], np.random.default_rng(0), mode="velocity",
                         velocity_commands=("v", "vz", "yaw_rate"), internal_step=0.1,
                         velocity_bandwidth=1.0)
    assert plant.command_names == ("v", "vz", "yaw_rate")
    plant.actuate(0.0, np.array([[0.5, 0.2, 0.0]]))
    plant.advance(20.0)
    nu = plant.true_velocities()[0]
    np.testing.assert_allclose(nu, [0.5, 0.0, 0.2, 0.0], atol=2e-3)  # weight trimmed out
    plant.actuate(20.0, np.array([[0.5, 0.0, 0.2]]))  # a turn: the blimp skids outwards
    plant.advance(40.0)
    nu = plant.true_velocities()[0]
    assert nu[3] == pytest.approx(0.2, abs=5e-3) and abs(nu[1]) > 1e-3
    with pytest.raises(ValueError, match="velocity_commands"):
        DynamicPlant(blimp, [0, 0, 5, 0], [], np.random.default_rng(0), mode="velocity",
                     velocity_commands=("v", "vside"))


# ---------------------------------------------------------------------------- scenarios
def _auvs() -> dict:
    return load_scenario("auvs-2").model_dump()


@pytest.mark.parametrize(("change", "field"), [
    (lambda d: d["robots"].update(model="blimp"), "robots.model"),
    (lambda d: d["dynamics"].update(preset="blimp"), "controller.law"),
    (lambda d: d["dynamics"].update(mass=10.0), "dynamics.mass"),
    (lambda d: d["environment"].update(wind=[1.0, 0.0]), "environment.wind"),
])
def test_4dof_dynamics_sections_are_checked_naming_the_field(change, field):
    data = _auvs()
    change(data)
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        parse_scenario(data, "auvs-2 changed")


def test_a_blimp_scenario_validates_with_the_velocity_law_only():
    data = _auvs()
    data["dynamics"]["preset"] = "blimp"
    data["robots"]["model"] = "blimp"
    data["robots"]["look_ahead"] = 1.0
    data["environment"] = None
    data["controller"]["law"] = "P"
    for k in ("phi1", "phi2"):  # a blimp's heading follows its motion
        data["controller"]["kp"].pop(k)
    sc = parse_scenario(data, "blimps")
    assert sc.dynamics.kind_of_preset == "4dof"


def test_compare_runs_every_law_on_the_4dof_auv_scenario():
    """``clusterspace compare auvs-2``, shortened: every law runs on the ROVs, the table has
    the 4-DOF cluster's variables and the ROVs' four actuators, and the partitioned law
    follows a 0.4 m step in ``d`` while the other variables stay within a few percent."""
    from clusterspace.sim.compare import compare

    cmp = compare("auvs-2", ["velocity", "jacobian_transpose", "partitioned"],
                  step=("d", 0.4), step_time=3.0, step_duration=10.0, duration=2.0)
    rows = {r["law"]: r for r in cmp.rows}
    assert set(rows) == {"velocity", "jacobian_transpose", "partitioned"}
    for row in rows.values():
        assert {f"peak_{a}" for a in "XYZN"} <= set(row)
        assert {f"coupling_{v}" for v in ("xc", "yc", "zc", "yawc", "pitchc")} <= set(row)
        assert np.isfinite(row["coupling_max"]) and row["energy_J"] > 0
    part = rows["partitioned"]
    print("auvs-2 partitioned, 0.4 m step in d: reached", round(part["step_reached"], 3),
          "largest coupling", round(part["coupling_max"], 4))
    assert part["step_reached"] > 0.8
    assert part["coupling_max"] < 0.05
