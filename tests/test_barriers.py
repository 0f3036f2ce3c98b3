"""The barriers' kernels against their formulas, and the tan-type barrier in the paper case."""

from __future__ import annotations

import math

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.paper import paper_controller, paper_plant


def test_tan_barrier_term_and_value_are_the_formulas() -> None:
    b, kappa = np.array([0.005, 0.02]), np.array([1.0, 3.0])
    bar = nb.TanBarrier(tuple(b), tuple(kappa))
    e = np.array([[0.001, -0.015], [-0.00499, 0.0]])
    theta = math.pi * e**2 / (2 * b**2)
    np.testing.assert_allclose(bar.term(e), kappa * e / np.cos(theta) ** 2, rtol=1e-14)
    np.testing.assert_allclose(bar.value(e), np.sum(kappa * b**2 / math.pi * np.tan(theta), axis=1), rtol=1e-13)
    with pytest.raises(nb.ConfigurationError, match="outside the barrier's domain"):
        bar.term([0.005, 0.0])
    assert bar.value([0.005, 0.0]) == math.inf


def test_tan_barrier_tends_to_the_quadratic_as_b_grows() -> None:
    e = np.array([0.01, -0.02])
    quad = nb.Quadratic(1.0, 2.0)
    errs = [np.max(np.abs(nb.TanBarrier(b, 2.0).term(e) / quad.term(e) - 1)) for b in (0.05, 0.5, 5.0)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-8
    np.testing.assert_allclose(nb.TanBarrier(50.0, 2.0).value(e), quad.value(e), rtol=1e-9)


def test_log_and_quadratic_terms_are_the_formulas() -> None:
    e = np.array([0.003, -0.001])
    np.testing.assert_allclose(nb.LogBarrier(0.005, 2.0).term(e), 2.0 * e / (0.005**2 - e**2), rtol=1e-15)
    np.testing.assert_allclose(
        nb.LogBarrier(0.005, 2.0).value(e), np.sum(np.log(0.005**2 / (0.005**2 - e**2))), rtol=1e-14
    )
    np.testing.assert_allclose(nb.Quadratic(0.005, 2.0).term(e), 2.0 * e, rtol=1e-15)


def test_swapping_barriers_keeps_the_small_error_action() -> None:
    exp = nb.Experiment.for_robot("paper-2dof", controller="state-feedback")
    log = exp.controller.barrier
    tan = exp.with_barrier("tan").controller.barrier
    assert isinstance(tan, nb.TanBarrier) and tan.b == log.b
    e = np.full(2, 1e-7)
    np.testing.assert_allclose(tan.term(e), log.term(e), rtol=1e-6)
    assert exp.with_barrier("tan").with_barrier("log").controller.barrier == log
    assert exp.with_barrier("quadratic").controller == exp.with_bound(constrained=False).controller


@pytest.mark.parametrize("kind", ["state-feedback", "output-feedback", "model-based"])
def test_paper_case_stays_inside_b_with_the_tan_barrier(kind: str) -> None:
    """The gain-5 paper case: unconstrained it leaves b at 0.036 s; with the tan barrier it stays
    inside, close to the log barrier (both act alike on small errors)."""
    plant = paper_plant()
    log = paper_controller(kind, gain=5.0)
    tan = log.with_barrier(nb.TanBarrier.from_log_weight(0.005, 1.0))
    free = paper_controller(kind, gain=5.0, constrained=False)
    kw = {"duration": 0.3, "integrator": "rk4", "dt": 1e-4}
    peak = {name: np.abs(nb.simulate(plant, c, nb.Sinusoid.paper(), **kw).e1).max() for name, c in
            (("log", log), ("tan", tan), ("free", free))}  # fmt: skip
    b = 0.005
    assert peak["free"] > b  # Fig. 12: the quadratic leaves the bound
    assert peak["tan"] < b and peak["log"] < b  # Theorem 1 holds for either barrier
    # "alike on small errors": over the errors reached, the two laws' terms differ by less than
    # (e/b)^2 relative, from the formulas kappa e / cos^2(pi r / 2) and kappa e / (b^2 (1 - r)), r = e^2/b^2
    e = np.linspace(1e-6, max(peak["tan"], peak["log"]), 200)
    r = e**2 / b**2
    rel = np.abs((1 - r) / np.cos(0.5 * np.pi * r) ** 2 - 1)
    assert np.all(rel < r) and rel.max() < 0.25
    terms = tan.barrier.term(e[:, None]) / log.barrier.term(e[:, None])
    np.testing.assert_allclose(terms[:, 0] - 1, (1 - r) / np.cos(0.5 * np.pi * r) ** 2 - 1, atol=1e-12)


def test_tan_barrier_in_toml_and_on_the_cli(tmp_path) -> None:
    from nlinkbln.cli import main

    exp = nb.Experiment.for_robot("paper-2dof", controller="output-feedback").with_barrier("tan")
    again = nb.Experiment.from_toml(exp.to_toml())
    assert again.controller.barrier == exp.controller.barrier
    out = tmp_path / "run"
    assert main(["simulate", "--barrier", "tan", "--duration", "0.05", "--out", str(out), "--quiet"]) == 0
    res = nb.SimulationResult.load(out / "result.npz")
    assert res.config["controller"]["barrier"]["type"] == "TanBarrier"
