"""A controller at a loop rate on two plants: Pinocchio's and MuJoCo's, for the same URDF.

Run: python examples/mujoco_loop.py [--duration 2] [--robots paper-2dof,ur5] (needs
``pip install "nlinkbln[mujoco]"``). For each robot it prints what the MuJoCo import changed,
how far MuJoCo's M, gravity and bias forces are from Pinocchio's at random states, and the max
|e1|/b of state feedback (the robot's defaults) run by ``Runtime.step`` at 1 kHz and 10 kHz
against each plant, beside ``simulate()``'s continuous-time run.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import nlinkbln as nb
from nlinkbln.mujoco_plant import MujocoPlant, compare_dynamics
from nlinkbln.runtime import HeldTorquePlant, Runtime, run_loop
from nlinkbln.simulate import validate_run

RATES = (1000.0, 10000.0)


def loop_table(spec: str, duration: float, controller: str = "state-feedback") -> list[dict]:
    """Rows (plant, rate, status, max |e1|/b) for one robot; prints the dynamics agreement first."""
    exp = nb.Experiment.for_robot(spec, controller=controller)
    plant, ctrl, ref = exp.build()
    _, _, _, q0, dq0, _ = validate_run(plant, ctrl, ref, duration=duration, q0=exp.q0, dq0=exp.dq0)
    b = ctrl.bound(plant.n)
    mj = MujocoPlant(plant)
    print(f"\n{spec} ({plant.n} joints): MuJoCo import: " + "; ".join(mj.changes))
    print(f"  dynamics agreement, {compare_dynamics(mj)}")
    sim = nb.simulate(plant, ctrl, ref, duration=duration, q0=q0, dq0=dq0)
    rows = [{"plant": "simulate()", "rate": "continuous", "status": sim.status,
             "e1_over_b": float(np.max(np.abs(sim.e1) / b))}]  # fmt: skip
    for rate in RATES:
        for name, target in (("pinocchio", HeldTorquePlant(plant)), ("mujoco", MujocoPlant(plant))):
            out = run_loop(Runtime(plant, ctrl, ref, dt=1.0 / rate), target, q0=q0, dq0=dq0, duration=duration)
            peak = float(np.max(np.abs(out["e1"]) / b)) if len(out["e1"]) else float("nan")
            status = out["status"] if out["status"] == "completed" else f"left b at {out['t_end']:.3f} s"
            rows.append({"plant": name, "rate": f"{rate / 1e3:g} kHz", "status": status, "e1_over_b": peak})
    print(f"  {'plant':<12}{'loop':<12}{'status':<20}max |e1|/b (recorded)")
    for r in rows:
        print(f"  {r['plant']:<12}{r['rate']:<12}{r['status']:<20}{r['e1_over_b']:.4f}")
    return rows


def main(argv: list[str] | None = None) -> dict[str, list[dict]]:
    """Print the tables; returns them by robot."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    p.add_argument("--robots", default="paper-2dof,ur5", help="robots (default paper-2dof,ur5)")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore", nb.GainWarning)
    return {spec: loop_table(spec, args.duration) for spec in args.robots.split(",")}


if __name__ == "__main__":
    main()
