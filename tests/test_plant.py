"""The plant of eq. (1), with URDF damping applied as -d dq."""

from __future__ import annotations

import numpy as np
import pytest
from _formulas import deadzone_paper, disturbance_paper

import nlinkbln as nb


def test_plant_is_eq1(paper_robot: nb.RobotModel) -> None:
    plant = nb.Plant(paper_robot)
    rng = np.random.default_rng(5)
    for _ in range(10):
        t, q, dq, tau = rng.uniform(0, 20), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-10, 30, 2)
        M, C, G = paper_robot.mass_matrix(q), paper_robot.coriolis_matrix(q, dq), paper_robot.gravity(q)
        f = disturbance_paper(t)
        D = deadzone_paper(tau)
        # M q'' + C q' + G + f_dis = D(tau)
        np.testing.assert_allclose(M @ plant.accel(t, q, dq, tau) + C @ dq + G + f, D, atol=1e-9)


def test_damping_from_urdf_is_applied(robots: dict[str, nb.RobotModel]) -> None:
    robot = robots["rpc3"]
    q, dq, tau = np.array([0.1, 0.3, -0.2]), np.array([0.5, -1.0, 2.0]), np.array([1.0, 2.0, 0.5])
    damped = nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none())
    free = nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none(), damping=False)
    M = robot.mass_matrix(q)
    diff = M @ (damped.accel(0.0, q, dq, tau) - free.accel(0.0, q, dq, tau))
    np.testing.assert_allclose(diff, -robot.damping * dq, atol=1e-10)
    assert np.any(robot.damping > 0)


def test_bad_damping(paper_robot: nb.RobotModel) -> None:
    with pytest.raises(nb.ConfigurationError, match="damping must be >= 0"):
        nb.Plant(paper_robot, damping=[-1.0, 0.0])
    with pytest.raises(nb.ConfigurationError, match="damping has 3 entries but the robot has 2 joints"):
        nb.Plant(paper_robot, damping=[1.0, 0.0, 0.0])


def _pendulum(tmp_path, *, effort: float, mass: float = 1.0, length: float = 0.5, name: str = "p.urdf"):  # noqa: ANN001, ANN202
    """One revolute joint about y with a point-like mass at ``length``: gravity torque m g l at q = 0."""
    path = tmp_path / name
    path.write_text(
        f'<robot name="pendulum"><link name="base"/><joint name="swing" type="revolute"><parent link="base"/>'
        f'<child link="bob"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="{effort}" velocity="5"/>'
        f'</joint><link name="bob"><inertial><origin xyz="{length} 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link></robot>'
    )
    return path


def test_the_joint_receives_at_most_its_effort_limit(tmp_path) -> None:  # noqa: ANN001
    """Issue 12: sat(D(tau)); dtau records what the joint receives; saturated_fraction counts it."""
    robot = nb.load_robot(_pendulum(tmp_path, effort=6.0))  # holding needs 4.9 N m
    ctrl = nb.StateFeedback(k1=50.0, K2=50.0, barrier=nb.LogBarrier(0.05))
    ref = nb.Sinusoid(amplitude=0.3, frequency=3.0)
    dz, dist = nb.NoDeadzone(), nb.Disturbance.none()
    r = nb.simulate(nb.Plant(robot, deadzone=dz, disturbance=dist), ctrl, ref, duration=0.5)
    assert np.abs(r.dtau).max() <= 6.0 + 1e-12
    assert r.saturated_fraction()[0] > 0.01 and np.abs(r.tau).max() <= 6.0 + 1e-12  # the command is clipped too
    s = r.summary()
    assert s["effort_limit"] == [6.0] and s["max_abs_dtau"][0] == pytest.approx(6.0)
    assert s["saturated_fraction"] == r.saturated_fraction().tolist()
    limited = nb.Plant(robot, deadzone=dz, disturbance=dist)
    assert limited.generalized_force(0.0, np.zeros(1), np.array([100.0]))[0] == 6.0
    free = nb.simulate(nb.Plant(robot, deadzone=dz, disturbance=dist, saturation=False), ctrl, ref, duration=0.5)
    assert np.abs(free.dtau).max() > 6.5 and free.saturated_fraction()[0] == 0.0
    assert free.summary()["effort_limit"] == [None]


def test_command_limits_are_the_deadzone_preimages_of_the_effort(tmp_path) -> None:  # noqa: ANN001
    robot = nb.load_robot(_pendulum(tmp_path, effort=10.0))
    plant = nb.Plant(robot, deadzone=nb.LinearDeadzone(b_r=1.0, b_l=-2.0, m_r=0.5, m_l=2.0))
    lo, hi = plant.command_limits()
    assert hi[0] == pytest.approx(1.0 + 10.0 / 0.5) and lo[0] == pytest.approx(-2.0 - 10.0 / 2.0)
    assert nb.Plant(robot, saturation=False).command_limits()[1][0] == np.inf


def test_saturated_joint_stops_adapting(tmp_path) -> None:  # noqa: ANN001
    """Conditional integration: while tau_i is clipped, W_i' = -Gamma sigma W_i (no gradient term)."""
    robot = nb.load_robot(_pendulum(tmp_path, effort=1.0))
    plant = nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none())
    ctrl = nb.StateFeedback(barrier=nb.LogBarrier(0.05))
    z = np.random.default_rng(2).normal(0, 0.3, ctrl.state_size(1))
    qd = nb.Sinusoid.paper()(0.2, 1)[0]
    out = nb.evaluate(plant, ctrl, t=0.2, q=qd + 0.04, dq=[0.0], z=z)  # the barrier asks for far more than 1 N m
    assert abs(out["tau"][0]) == pytest.approx(plant.command_limits()[1][0]) and abs(out["dtau"][0]) == pytest.approx(
        1.0
    )
    n1 = ctrl.network.nodes * 1
    np.testing.assert_allclose(out["zdot"][: 2 * n1], -100.0 * 0.02 * z[: 2 * n1], rtol=1e-12)
    unsat = nb.evaluate(nb.Plant(robot, deadzone=nb.NoDeadzone(), disturbance=nb.Disturbance.none(), saturation=False),
                        ctrl, t=0.2, q=qd + 0.04, dq=[0.0], z=z)  # fmt: skip
    assert np.abs(unsat["zdot"][: 2 * n1] + 100.0 * 0.02 * z[: 2 * n1]).max() > 1e-3


def test_a_start_the_joint_cannot_hold_is_refused(tmp_path) -> None:  # noqa: ANN001
    robot = nb.load_robot(_pendulum(tmp_path, effort=2.0))  # needs m g l = 4.9 N m at q = 0
    with pytest.raises(nb.ConfigurationError, match=r"joint 'swing' needs 4.9\d* N m .* effort limit is 2"):
        nb.simulate(nb.Plant(robot), nb.StateFeedback(barrier=nb.LogBarrier(0.05)), duration=0.1)
    # without saturation there is no limit to respect
    nb.validate_run(nb.Plant(robot, saturation=False), nb.StateFeedback(barrier=nb.LogBarrier(0.05)), duration=0.1)


def test_joints_without_an_effort_limit_are_named(tmp_path) -> None:  # noqa: ANN001
    robot = nb.load_robot(_pendulum(tmp_path, effort=0.0))
    plant = nb.Plant(robot)
    assert plant.unlimited_joints == ["swing"] and plant.received_limits()[0] == np.inf
    exp = nb.Experiment.for_robot(str(_pendulum(tmp_path, effort=0.0)))
    assert "no effort limit in the URDF (0 or missing), so none is applied on: swing" in exp.notes


def test_velocity_estimate_is_saturated(paper_robot: nb.RobotModel) -> None:
    """Khalil's remedy: the controller uses sat(pi_2 / eps) within +-velocity_bound."""
    plant = nb.Plant(paper_robot, saturation=False)
    obs = nb.HighGainObserver(velocity_bound=[0.5, 2.0])
    ctrl = nb.OutputFeedback(observer=obs)
    z = ctrl.initial_state(2, np.zeros(2), np.zeros(2))
    blk = ctrl.observer_block(2)
    pi = z[blk].reshape(2, 2)
    pi[:, 1] = obs.eps * np.array([3.0, -1.0])  # estimates 3 and -1 rad/s
    z[blk] = pi.ravel()
    out = nb.evaluate(plant, ctrl, t=0.0, q=[0.0, 0.0], dq=[0.0, 0.0], z=z)
    qd, dqd, _ = nb.Sinusoid.paper()(0.0, 2)
    alpha = dqd  # e1 = 0
    np.testing.assert_allclose(out["e2"], np.array([0.5, -1.0]) - alpha, rtol=1e-12)


def test_model_error_perturbs_the_plant_not_the_controller(paper_robot: nb.RobotModel) -> None:
    """Issue 13: per-link seeded mass/inertia factors in the plant; the model-based law keeps the URDF's."""
    exact = nb.Plant(paper_robot)
    wrong = nb.Plant(paper_robot, model_error=0.3, model_error_seed=4)
    again = nb.Plant(paper_robot, model_error=0.3, model_error_seed=4)
    m0 = np.array([paper_robot.model.inertias[k].mass for k in (1, 2)])
    m1 = np.array([wrong.true_robot.model.inertias[k].mass for k in (1, 2)])
    assert np.all(np.abs(m1 / m0 - 1) <= 0.3) and np.any(m1 != m0)
    np.testing.assert_array_equal(m1, [again.true_robot.model.inertias[k].mass for k in (1, 2)])
    assert paper_robot.model.inertias[1].mass == 1.0  # the nominal model is untouched
    # without a disturbance, started on the reference (q' = q_d'(0)), the model-based law cancels an
    # exact plant: e1 stays at 0 (to the integrator's tolerance); with the wrong inertias it cannot
    calm = {"disturbance": nb.Disturbance.none(), "deadzone": nb.NoDeadzone(), "saturation": False}
    run = {"duration": 1.0, "dq0": nb.Sinusoid.paper()(0.0, 2)[1]}
    a = nb.simulate(nb.Plant(paper_robot, **calm), nb.ModelBased(), **run)
    b = nb.simulate(nb.Plant(paper_robot, model_error=0.3, model_error_seed=4, **calm), nb.ModelBased(), **run)
    assert np.abs(a.e1).max() < 10 * nb.simulate.__kwdefaults__["atol"] and np.abs(b.e1).max() > 1e-5
    # evaluate() integrates the true plant: the same torque gives another q''
    qd = nb.Sinusoid.paper()(0.2, 2)[0]
    args = dict(t=0.2, q=qd + [0.001, 0.0], dq=[0.0, 0.0])
    ea, eb = nb.evaluate(exact, nb.ModelBased(), **args), nb.evaluate(wrong, nb.ModelBased(), **args)
    np.testing.assert_allclose(ea["tau"], eb["tau"], rtol=1e-14)
    assert np.abs(ea["ddq"] - eb["ddq"]).max() > 1e-3
    with pytest.raises(nb.ConfigurationError, match="model_error must be in"):
        nb.Plant(paper_robot, model_error=1.5)
