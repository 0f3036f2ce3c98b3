"""RBF networks (eq. 7) and reference trajectories."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.rbf import _factorisation


def test_paper_network() -> None:
    net = nb.RBFNetwork.paper()
    c, eta2, _ = net.arrays()
    assert net.nodes == 16 and net.dim == 4
    assert {tuple(r) for r in c} == set(itertools.product((-0.5, 0.5), repeat=4))
    np.testing.assert_array_equal(eta2, 100.0)
    x = np.array([0.1, -0.2, 0.3, 0.0])
    np.testing.assert_allclose(net.basis(x), np.exp(-np.sum((x - c) ** 2, axis=1) / 100.0), rtol=1e-15)


def test_factorised_basis_equals_direct() -> None:
    net = nb.RBFNetwork.grid(4, 3, -1.0, 2.0, eta=1.3, scale=[1.0, 2.0, 0.5, 1.0])
    c, eta2, sc = net.arrays()
    x = np.array([0.3, -0.7, 1.1, 0.2])
    # a full grid in product order: the outer product of the per-input factors
    values, dims, marker = _factorisation(c, eta2)
    assert values.size == 12 < net.nodes == 81 and marker.tolist() == [-1, 3, 3, 3, 3]
    d = dims.astype(int)
    factors = np.exp(-(((x[d] - values) / sc[d]) ** 2) / eta2[0])
    S = factors[0:3]
    for j in range(1, 4):
        S = np.multiply.outer(S, factors[3 * j : 3 * j + 3]).ravel()
    np.testing.assert_allclose(S, net.basis(x), rtol=1e-13)
    # the same centres shuffled: an index table instead
    perm = np.random.default_rng(0).permutation(81)
    values, dims, idx = _factorisation(c[perm], eta2)
    S = np.prod(factors[idx.astype(int)], axis=1)
    np.testing.assert_allclose(S, net.basis(x)[perm], rtol=1e-13)
    # random centres: no saving, no factorisation
    r = nb.RBFNetwork.random(4, 16, -1, 1, seed=0)
    assert _factorisation(*r.arrays()[:2]) is None


def test_kernel_basis_paths_agree(paper_robot: nb.RobotModel) -> None:
    # grid (outer products), shuffled grid (index table) and per-node widths (direct) give one law
    plant = nb.Plant(paper_robot)
    grid = nb.RBFNetwork.grid(4, 2, -0.5, 0.5, eta=2.0)
    perm = np.random.default_rng(1).permutation(16)
    c = np.asarray(grid.centres)
    shuffled = nb.RBFNetwork(centres=c[perm], eta=2.0)
    direct = nb.RBFNetwork(centres=c, eta=np.full(16, 2.0) * (1 + 1e-15 * np.arange(16)))
    rng = np.random.default_rng(2)
    W = rng.normal(size=(16, 2))
    q, dq = np.array([0.001, -0.002]), np.array([0.3, -0.1])
    outs = []
    for net, Wn in ((grid, W), (shuffled, W[perm]), (direct, W)):
        ctrl = nb.StateFeedback(network=net, deadzone_network=None)
        outs.append(nb.evaluate(plant, ctrl, t=0.0, q=q, dq=dq, z=Wn.ravel())["tau"])
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-12)
    np.testing.assert_allclose(outs[2], outs[0], rtol=1e-12)


def test_random_and_latin_centres_are_seeded() -> None:
    a = nb.RBFNetwork.random(3, 10, [-1, 0, 0], [1, 1, 5], seed=4)
    b = nb.RBFNetwork.random(3, 10, [-1, 0, 0], [1, 1, 5], seed=4)
    assert a == b
    c = np.asarray(a.centres)
    assert np.all(c >= [-1, 0, 0]) and np.all(c <= [1, 1, 5])
    # Latin hypercube: one centre in each of the 10 strata of every input
    strata = np.floor((c - [-1, 0, 0]) / (np.array([2, 1, 5]) / 10)).astype(int)
    for j in range(3):
        assert sorted(strata[:, j]) == list(range(10))


def test_bad_networks() -> None:
    with pytest.raises(nb.ConfigurationError, match=r"\(N, d\) array"):
        nb.RBFNetwork(centres=[1.0, 2.0])
    with pytest.raises(nb.ConfigurationError, match="eta must be > 0"):
        nb.RBFNetwork(centres=[[0.0]], eta=0.0)
    with pytest.raises(nb.ConfigurationError, match="method must be"):
        nb.RBFNetwork.random(2, 3, 0, 1, method="sobol")


def test_sinusoid_and_finite_differences() -> None:
    ref = nb.Sinusoid(amplitude=[0.1, 0.2], frequency=[0.5, 2.0], phase=[0.0, 1.0], offset=[0.3, -0.1])
    t, h = 1.7, 1e-5
    qd, dqd, ddqd = ref(t, 2)
    np.testing.assert_allclose(qd, [0.3 + 0.1 * np.sin(0.5 * t), -0.1 + 0.2 * np.sin(2 * t + 1)])
    np.testing.assert_allclose(dqd, (ref(t + h, 2)[0] - ref(t - h, 2)[0]) / (2 * h), rtol=1e-8)
    np.testing.assert_allclose(ddqd, (ref(t + h, 2)[1] - ref(t - h, 2)[1]) / (2 * h), rtol=1e-7)
    assert nb.Sinusoid.paper()(0.0, 3)[1].tolist() == [0.05, 0.05, 0.05]


def test_quintic_through_waypoints() -> None:
    ref = nb.Quintic(times=[0.0, 1.0, 3.0], waypoints=[[0.0, 1.0], [0.5, 0.0], [0.2, 0.4]])
    for t, wp in ((0.0, [0.0, 1.0]), (1.0, [0.5, 0.0]), (3.0, [0.2, 0.4]), (5.0, [0.2, 0.4]), (-1.0, [0.0, 1.0])):
        qd, dqd, ddqd = ref(t, 2)
        np.testing.assert_allclose(qd, wp, atol=1e-14)
        np.testing.assert_allclose(dqd, 0.0, atol=1e-12)
        np.testing.assert_allclose(ddqd, 0.0, atol=1e-10)
    h = 1e-5
    for t in (0.3, 1.5, 2.9):
        np.testing.assert_allclose(ref(t, 2)[1], (ref(t + h, 2)[0] - ref(t - h, 2)[0]) / (2 * h), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(ref(t, 2)[2], (ref(t + h, 2)[1] - ref(t - h, 2)[1]) / (2 * h), rtol=1e-6, atol=1e-7)


def test_bad_quintic() -> None:
    with pytest.raises(nb.ConfigurationError, match="increasing"):
        nb.Quintic(times=[0.0, 0.0], waypoints=[[0.0], [1.0]])
    with pytest.raises(nb.ConfigurationError, match="one row per time"):
        nb.Quintic(times=[0.0, 1.0], waypoints=[[0.0]])
    with pytest.raises(nb.ConfigurationError, match="2 columns but the robot has 3 joints"):
        nb.Quintic(times=[0.0, 1.0], waypoints=[[0.0, 0.0], [1.0, 1.0]])(0.5, 3)
