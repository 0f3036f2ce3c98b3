"""Issue 19.6-9: every entry point runs the experiment it was asked for (sweep axes on top of the
base, a switched controller kind, a re-run from a saved result), on ur5 as on paper-2dof."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln.cli import main
from nlinkbln.experiment import generic_defaults
from nlinkbln.paper import paper_controller
from nlinkbln.sweep import Sweep

ROBOTS = ["paper-2dof", "ur5"]


def _design(robot: str, kind: str) -> nb.Controller:
    """The design the defaults give (independently of Experiment.design)."""
    if robot == "paper-2dof":
        return paper_controller(kind) if kind != "pd" else nb.Experiment.for_robot(robot, controller=kind).controller
    return generic_defaults(nb.load_robot(robot), controller=kind).controller


def _noisy_base(robot: str) -> nb.Experiment:
    """A base a TOML could give: no deadzone, 20 % model error, noise, a short run."""
    exp = nb.Experiment.for_robot(robot)
    return dataclasses.replace(
        exp, deadzone=nb.NoDeadzone(), model_error=0.2, model_error_seed=3, duration=0.05,
        disturbance=dataclasses.replace(exp.disturbance, noise_std=0.3),
    )  # fmt: skip


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize(("old", "new"), [("state-feedback", "model-based"), ("pd", "model-based"),
                                          ("model-based", "output-feedback")])  # fmt: skip
def test_a_switched_kind_is_the_design_for_that_kind(robot: str, old: str, new: str) -> None:
    """Issue 19.8: with_controller_kind gives the robot's design for the new kind (on ur5 it brought
    back the paper's Gamma 100, e2_gain 1 and unscaled network; PD -> model-based got weight 1); the
    plant, reference, disturbance and integrator stay."""
    base = dataclasses.replace(_noisy_base(robot), controller=nb.Experiment.for_robot(robot, controller=old).controller)
    switched = base.with_controller_kind(new)
    assert switched.controller == _design(robot, new)
    for f in ("deadzone", "disturbance", "reference", "integrator", "model_error", "duration", "dq0"):
        assert getattr(switched, f) == getattr(base, f), f


def test_the_cli_switches_a_config_to_the_design(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 19.8: simulate --config ur5.toml --controller state-feedback."""
    cfg = tmp_path / "ur5.toml"
    cfg.write_text(nb.Experiment.for_robot("ur5", controller="model-based").to_toml())
    assert main(["simulate", "--config", str(cfg), "--controller", "state-feedback", "--print-config"]) == 0
    got = nb.Experiment.from_toml(capsys.readouterr().out)
    assert got.controller == _design("ur5", "state-feedback")


@pytest.mark.parametrize("robot", ROBOTS)
def test_sweep_axes_apply_on_top_of_the_base(robot: str) -> None:
    """Issue 19.6: the controller and robot axes kept neither the deadzone, the model error nor the
    noise of the base, so a sweep over seeds repeated one noiseless run."""
    base = _noisy_base(robot)
    other = "ur5" if robot == "paper-2dof" else "paper-2dof"
    s = Sweep(base=base.to_plain(), grid={"controller": ["model-based"], "robot": [robot, other]}, seeds=2)
    pts = s.points()
    assert len(pts) == 4
    for p in pts:
        e = nb.Experiment.from_plain(p["experiment"])
        assert isinstance(e.deadzone, nb.NoDeadzone) and e.model_error == 0.2 and e.model_error_seed == 3
        assert e.disturbance.noise_std == 0.3 and e.disturbance.seed == p["seed"] and e.duration == 0.05
        assert e.controller == _design(p["values"]["robot"], "model-based")
    same = nb.Experiment.from_plain(pts[0]["experiment"])
    assert same == dataclasses.replace(base.with_controller_kind("model-based"), disturbance=same.disturbance)
    assert s.rederived[other][:3] == ["robot", "locked_joints", "controller"]
    assert "model_error" not in s.rederived[other] and "deadzone" not in s.rederived[other]  # none stays none
    r0, r1 = (nb.Experiment.from_plain(p["experiment"]).run() for p in pts[:2])
    assert np.abs(r0.fdis - r1.fdis).max() > 0.01  # two seeds, two noise sequences


def test_a_barrier_axis_keeps_the_log_barriers_action_at_each_b() -> None:
    """Issue 19.7: at every b the tan barrier acts on small errors as the log barrier at that b
    (kappa = w / b^2), so the two are compared at the same gains."""
    base = nb.Experiment.for_robot("paper-2dof").to_plain()
    s = Sweep(base=base, grid={"barrier": ["log", "tan"], "controller.barrier.b": [0.005, 0.02]})
    bars = {(p["values"]["barrier"], p["values"]["controller.barrier.b"]): p["experiment"]["controller"]["barrier"]
            for p in s.points()}  # fmt: skip
    for b in (0.005, 0.02):
        log, tan = nb.LogBarrier(**_fields(bars["log", b])), nb.TanBarrier(**_fields(bars["tan", b]))
        e = np.array([1e-4 * b])
        np.testing.assert_allclose(tan.term(e) / e, log.term(e) / e, rtol=1e-6)  # the same spring near 0


def _fields(d: dict) -> dict:
    return {k: v for k, v in d.items() if k != "type"}


@pytest.mark.parametrize("robot", ROBOTS)
def test_a_rerun_from_a_saved_result_is_exact(robot: str, tmp_path: Path) -> None:
    """Issue 19.9: stop_on_violation, min_step and max_steps are restored (a run that ended
    constraint_violated at 0.036 s re-ran as completed at 0.1 s)."""
    exp = nb.Experiment.for_robot(robot)
    plant, ctrl, ref = exp.build()
    ctrl = ctrl.unconstrained().with_barrier(nb.Quadratic(ctrl.bound(plant.n) * 0.02, ctrl.barrier.log_weight()))
    first = nb.simulate(plant, ctrl, ref, duration=0.1, stop_on_violation=True, q0=exp.q0, dq0=exp.dq0,
                        min_step=1e-8, max_steps=100_000)  # fmt: skip
    assert first.status == "constraint_violated" and first.t_end < 0.1
    path = first.save(tmp_path / "r.npz")
    again = nb.Experiment.from_result(nb.SimulationResult.load(path))
    assert (again.stop_on_violation, again.min_step, again.max_steps) == (True, 1e-8, 100_000)
    second = again.run()
    assert second.status == first.status and second.t_end == first.t_end
    np.testing.assert_array_equal(second.q, first.q)
    short = nb.simulate(plant, ctrl, ref, duration=0.1, q0=exp.q0, dq0=exp.dq0, max_steps=7)
    rerun = nb.Experiment.from_result(short).run()
    assert short.status == rerun.status == "max_steps_reached" and rerun.steps + rerun.rejected_steps == 7
    # through an Experiment and its TOML too
    via = dataclasses.replace(exp, stop_on_violation=True, max_steps=123_456, duration=0.05)
    back = nb.Experiment.from_result(via.run())
    assert back.stop_on_violation is True and back.max_steps == 123_456
    assert nb.Experiment.from_toml(via.to_toml()) == via
