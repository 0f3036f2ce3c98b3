"""The plant of eq. (1), with URDF damping applied as -d dq."""

from __future__ import annotations

import numpy as np
import pytest

import nlinkbln as nb


def test_plant_is_eq1(paper_robot: nb.RobotModel) -> None:
    plant = nb.Plant(paper_robot)
    rng = np.random.default_rng(5)
    for _ in range(10):
        t, q, dq, tau = rng.uniform(0, 20), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-10, 30, 2)
        M, C, G = paper_robot.mass_matrix(q), paper_robot.coriolis_matrix(q, dq), paper_robot.gravity(q)
        f = nb.Disturbance.paper()(t, 2)
        D = nb.NonlinearDeadzone()(tau)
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
