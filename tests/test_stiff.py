"""Stiff URDF damping (issue 33.4): the additive pair ARK4(3)6L[2]SA with the velocity implicit.

The tableau is checked against the order conditions written out here; a finger-like joint (a
light link behind heavy URDF damping) runs with a fraction of the explicit stability bound's
steps and gives the tight-tolerance Dormand-Prince run's numbers; undamped robots keep
Dormand-Prince.
"""

from __future__ import annotations

import dataclasses
import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
import nlinkbln._cost as cost
from nlinkbln import _integrate as K
from nlinkbln.simulate import _integrator_code

FINGER_URDF = """<?xml version="1.0"?>
<robot name="finger2">
  <link name="base"/>
  <joint name="knuckle" type="revolute">
    <parent link="base"/><child link="proximal"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="2" velocity="3"/>
    <dynamics damping="0.05"/>
  </joint>
  <link name="proximal">
    <inertial><origin xyz="0.02 0 0"/><mass value="0.05"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="4e-6" iyz="0" izz="4e-6"/></inertial>
  </link>
  <joint name="tip" type="revolute">
    <parent link="proximal"/><child link="distal"/>
    <origin xyz="0.04 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="3"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="distal">
    <inertial><origin xyz="0.01 0 0"/><mass value="0.01"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="5e-7" iyz="0" izz="5e-7"/></inertial>
  </link>
</robot>
"""


def _tableau() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(AE, AI, b, b_hat, c) as full 6 x 6 matrices from the package's rows."""
    AE, AI = np.zeros((6, 6)), np.zeros((6, 6))
    e, i = iter(K.ARK_AE), iter(K.ARK_AI)
    for s in range(1, 6):
        AE[s, :s] = [next(e) for _ in range(s)]
        AI[s, : s + 1] = [next(i) for _ in range(s + 1)]
    b = np.array(K.ARK_B[:6])
    return AE, AI, b, b - np.array(K.ARK_E[:6]), np.array(K.ARK_C[:6])


def test_the_additive_pair_has_order_4_and_its_embedding_order_3() -> None:
    """Every order condition of an additive RK up to order 4 (the coupled ones too: each A in a
    product may be either tableau) for b, up to order 3 for the embedded weights; ESDIRK diagonal
    GAMMA, stiffly accurate (b = the implicit tableau's last row), both tableaux with nodes c."""
    AE, AI, b, bh, c = _tableau()
    assert np.allclose(AE.sum(1), c, atol=1e-15) and np.allclose(AI.sum(1), c, atol=1e-15)
    assert np.allclose(np.diag(AI)[1:], K.ARK_GAMMA) and np.array_equal(AI[5], b)
    for w, order in ((b, 4), (bh, 3)):
        assert w.sum() == pytest.approx(1.0, abs=1e-14)
        assert w @ c == pytest.approx(1 / 2, abs=1e-14)
        if order >= 3:
            assert w @ c**2 == pytest.approx(1 / 3, abs=1e-14)
            for A in (AE, AI):
                assert w @ A @ c == pytest.approx(1 / 6, abs=1e-14)
        if order >= 4:
            assert w @ c**3 == pytest.approx(1 / 4, abs=1e-14)
            for A in (AE, AI):
                assert w @ (c * (A @ c)) == pytest.approx(1 / 8, abs=1e-14)
                assert w @ A @ c**2 == pytest.approx(1 / 12, abs=1e-14)
            for A1, A2 in itertools.product((AE, AI), repeat=2):
                assert w @ A1 @ A2 @ c == pytest.approx(1 / 24, abs=1e-14)
    assert bh @ c**3 != pytest.approx(1 / 4, abs=1e-6)  # a genuine 3rd-order embedding: it estimates


@pytest.fixture(scope="module")
def finger(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The two-joint finger: its tip's damping d/M decays at about 1e6 1/s."""
    path = tmp_path_factory.mktemp("urdf") / "finger2.urdf"
    path.write_text(FINGER_URDF)
    return path


def _run(path: Path, monkeypatch: pytest.MonkeyPatch, *, explicit: bool, **kw: float) -> nb.SimulationResult:
    if explicit:  # the damping no longer counts as stiff: Dormand-Prince
        monkeypatch.setattr(cost, "STIFF_DAMPING_RATE", np.inf)
    exp = dataclasses.replace(nb.Experiment.for_robot(str(path), controller="state-feedback"), duration=0.05, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = exp.run()
    monkeypatch.undo()
    return r


def test_stiff_damping_is_integrated_implicitly_and_matches_a_tight_explicit_run(
    finger: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The finger's damping mode (about 1e6 1/s) takes the additive pair: under a fifth of the steps the
    explicit stability bound alone needs, and q, e1 within 1e-8 of Dormand-Prince at rtol 1e-10."""
    exp = nb.Experiment.for_robot(str(finger), controller="state-feedback")
    plant, _, ref = exp.build()
    q0 = ref(0.0, plant.n)[0]
    M = plant.robot.mass_matrix(q0)
    rate = float(np.linalg.eigvals(np.linalg.solve(M, np.diag(plant.damping_vector))).real.max())
    assert rate > 1e5 and cost.stiff_damping(plant, q0)
    assert _integrator_code(plant, "adaptive", q0) == K.INTEG_ARK
    implicit = _run(finger, monkeypatch, explicit=False)
    tight = _run(finger, monkeypatch, explicit=True, rtol=1e-10, atol=1e-12)
    assert implicit.status == tight.status == "completed"
    assert implicit.versions["tableau"] == "ark4(3)6l[2]sa" and tight.versions["tableau"] == "dopri5"
    bound = 0.05 * rate / cost.DOPRI5_STABILITY
    assert tight.steps > 0.9 * bound  # the explicit run is held at its stability limit
    assert implicit.steps < 0.2 * bound
    assert np.array_equal(implicit.t, tight.t)
    assert np.max(np.abs(implicit.q - tight.q)) < 1e-8
    assert np.max(np.abs(implicit.e1 - tight.e1)) < 1e-8
    assert np.max(np.abs(implicit.dq - tight.dq)) < 1e-5 * max(1.0, float(np.max(np.abs(tight.dq))))


def test_the_cost_estimate_follows_the_implicit_velocity(finger: Path) -> None:
    """The estimate no longer counts the damping's mode once it is implicit: its rate is the gains'."""
    plant, ctrl, ref = nb.Experiment.for_robot(str(finger), controller="state-feedback").build()
    q0 = ref(0.0, plant.n)[0]
    M = plant.robot.mass_matrix(q0)
    est = cost.run_cost(plant, ctrl, q0, 2.0)
    gains, _ = cost.velocity_rate(M, np.zeros(plant.n), ctrl)
    assert est.rate == pytest.approx(max(gains, ctrl.fastest_mode()[0]))
    assert est.rate < 1e-2 * cost.velocity_rate(M, plant.damping_vector, None)[0]


@pytest.mark.parametrize("robot", ["paper-2dof", "ur5"])
def test_an_undamped_robot_keeps_dormand_prince(robot: str) -> None:
    """No URDF damping (the paper arm, ur5): the adaptive run's tableau is Dormand-Prince's, as before."""
    plant, _, ref = nb.Experiment.for_robot(robot, controller="state-feedback").build()
    q0 = ref(0.0, plant.n)[0]
    assert not cost.stiff_damping(plant, q0)
    assert _integrator_code(plant, "adaptive", q0) == K.INTEG_DOPRI5
    assert _integrator_code(plant, "rk4", q0) == K.INTEG_RK4


def test_a_law_that_cancels_the_damping_keeps_dormand_prince(finger: Path) -> None:
    """The model-based law compensates the plant's damping (its model knows d): the closed loop's
    velocity Jacobian is not stiff, so the run stays explicit; state feedback's is (d/M ~ 1e6 1/s)."""
    for kind, tableau in (("model-based", "dopri5"), ("state-feedback", "ark4(3)6l[2]sa")):
        exp = dataclasses.replace(nb.Experiment.for_robot(str(finger), controller=kind), duration=0.01)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = exp.run()
        assert r.status == "completed" and r.versions["tableau"] == tableau, kind
