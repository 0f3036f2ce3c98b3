"""Control any fixed-base URDF with the generic defaults, save and plot the run.

python examples/any_urdf.py                         # UR5 from example-robot-data
python examples/any_urdf.py path/to/robot.urdf      # your own robot
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import nlinkbln as nb
from nlinkbln.experiment import Experiment
from nlinkbln.plots import plot_error


def main(
    robot: str = "ur5", controller: str = "state-feedback", duration: float = 1.0, out: str = "urdf-example"
) -> nb.SimulationResult:
    """Simulate ``robot`` (name or URDF path) under ``controller`` with the generic defaults."""
    exp = Experiment.for_robot(robot, controller=controller)
    exp = dataclasses.replace(exp, duration=duration)
    print(exp.notes)
    result = exp.run()
    Path(out).mkdir(exist_ok=True)
    result.save(Path(out) / "result.npz")
    plot_error([result], [controller]).savefig(Path(out) / "error.png", dpi=120)
    print(f"{result.status}: max |e1| = {result.max_abs_e1().round(4).tolist()} (bound {result.bound.tolist()})")
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("robot", nargs="?", default="ur5")
    p.add_argument("--controller", default="state-feedback")
    p.add_argument("--duration", type=float, default=1.0)
    a = p.parse_args()
    main(a.robot, a.controller, a.duration)
